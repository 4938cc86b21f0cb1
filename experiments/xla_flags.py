"""XLA flags for running studies on a CPU, set before JAX starts (imports no JAX).

Measured on the 2-core CPU (benchmarks/bench_train.py, benchmarks/RESULTS.md):

- `--xla_force_host_platform_device_count=<cores>`: one XLA CPU device per core. A study
  shards its agents over the devices (`experiments.engine.agent_sharding`), so each core runs
  its share of the agents as its own program, which is faster than one device's threads
  splitting every kernel.
- `--xla_cpu_copy_insertion_use_region_analysis=true`: a finer analysis of which
  loop-carried buffers a step may update in place; without it XLA:CPU copies the traces
  and a target's kernels on every step.

Neither changes a number beyond float rounding per step (tests/test_reference_run.py); on
one device the results are bit-for-bit those without the flags, on several they are another
sample of the same study over a long run (benchmarks/RESULTS.md). Flags that XLA_FLAGS already
names are left as the caller set them.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping


def cpu_flags(cores: int | None = None) -> dict[str, str]:
  """The flags and their values, for `cores` devices (default: this machine's cores)."""
  count = cores if cores is not None else (os.cpu_count() or 1)
  return {
    "xla_force_host_platform_device_count": str(int(count)),
    "xla_cpu_copy_insertion_use_region_analysis": "true",
  }


def apply_cpu_flags(
  environ: MutableMapping[str, str] = os.environ, cores: int | None = None
) -> str:
  """Adds `cpu_flags(cores)` to `environ["XLA_FLAGS"]`, keeping any flag already there.

  Only effective before JAX initialises its backends (call it before importing jax).
  Returns the new XLA_FLAGS.
  """
  flags = environ.get("XLA_FLAGS", "")
  extra = [f"--{name}={value}" for name, value in cpu_flags(cores).items() if name not in flags]
  environ["XLA_FLAGS"] = " ".join([flags, *extra]).strip()
  return environ["XLA_FLAGS"]


def cpu_devices_from_argv(argv: list[str]) -> int | None:
  """The value of a `--cpu-devices N` (or `--cpu-devices=N`) on a command line, or None
  (also for a malformed one: the argument parser reports it)."""
  for i, arg in enumerate(argv):
    value = None
    if arg == "--cpu-devices" and i + 1 < len(argv):
      value = argv[i + 1]
    elif arg.startswith("--cpu-devices="):
      value = arg.partition("=")[2]
    if value is not None:
      return int(value) if value.isdigit() and int(value) > 0 else None
  return None
