"""What the compiled training step does: ms per step, full-size copies, the largest kernels.

Compiles one chunk of the study program (Ant, 40 agents by default; agents sharded over the
devices), times it, and reads its HLO: how many copies of 40 x 100 x 100 arrays (the trunk
kernels and their traces and moments) a step makes, and how many HLO ops the largest
elementwise kernels over such arrays hold (ops beyond a handful are recomputed inputs).
It sets the CLI's CPU flags (experiments/xla_flags.py) unless XLA_FLAGS names them, so the
variants of benchmarks/RESULTS.md are, e.g.:

  NO_REGION=--xla_cpu_copy_insertion_use_region_analysis=false
  XLA_FLAGS="--xla_force_host_platform_device_count=1 $NO_REGION" python -m benchmarks.profile_train
  XLA_FLAGS="$NO_REGION" python -m benchmarks.profile_train      # one device per core
  python -m benchmarks.profile_train                             # the CLI's flags

and for an older revision, from a worktree of it: `python /path/to/this/profile_train.py`.
"""

from __future__ import annotations

import os
import re
import sys
import time

# Run as `python -m benchmarks.profile_train` from another worktree's root, that worktree's
# experiments/ is what it profiles (the current folder comes first on the path).

if __name__ == "__main__":
  try:
    from experiments.xla_flags import apply_cpu_flags
  except ImportError:  # a revision before experiments/xla_flags.py: no flags of its own
    pass
  else:
    apply_cpu_flags()

import jax

from benchmarks.bench_update import timed_chunk
from experiments.compat import exit_if_unsupported
from experiments.config import StudyConfig, TaskConfig
from experiments.study import resolved
from experiments.train import make_train


def main() -> None:
  exit_if_unsupported()  # one line, not a traceback from inside Brax
  task = sys.argv[1] if len(sys.argv) > 1 else "ant"
  steps = 100
  config = resolved(
    StudyConfig(task=TaskConfig(task, None, episodes=10_000), seeds=10, chunk_steps=steps)
  )
  trainer = make_train(config)
  seeds, specs = config.agent_inputs()
  n_agents = len(config.grid)
  kw = {}
  devices = 1
  try:
    from experiments.engine import agent_sharding
  except ImportError:  # a revision without sharding
    pass
  else:
    sharding = agent_sharding(n_agents)
    devices = sharding.mesh.devices.size
    seeds, specs = jax.device_put((seeds, specs), sharding)
    kw = {"in_shardings": sharding, "out_shardings": sharding}
  carry = jax.jit(trainer.init, **kw)(seeds, specs)
  start = time.perf_counter()
  run = jax.jit(trainer.run_chunk, donate_argnums=0, **kw).lower(carry, specs).compile()
  compile_s = time.perf_counter() - start
  seconds, _ = timed_chunk(run, carry, specs)
  hlo = run.as_text()
  per = n_agents // devices
  big = rf"f32\[{per},100,100\]"
  copies = len(re.findall(rf"= {big}\{{[\d,]+\}} copy\(", hlo))
  copies += len(re.findall(rf"= {big}\{{[\d,]+\}} fusion\([^\n]*calls=%wrapped_copy", hlo))
  sizes = []
  for match in re.finditer(
    rf"= {big}\{{[\d,]+\}} fusion\([^\n]*kind=kLoop, calls=(%[\w.\-]+)", hlo
  ):
    body = re.search(re.escape(match.group(1)) + r" \([^\n]*\{\n(.*?)\n\}", hlo, re.S)
    if body:
      sizes.append(len(body.group(1).splitlines()))
  sizes.sort(reverse=True)
  multi_output = len(re.findall(r"= \([^\n]*?\) fusion\(", hlo))
  print(f"# profile_train  {task}, {n_agents} agents on {devices} device(s)  "
        f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")  # fmt: skip
  rate = n_agents * steps / seconds
  print(f"ms per step: {1e3 * seconds / steps:.1f}  ({rate:,.0f} agent-steps/s)"
        f"  compile {compile_s:.1f} s")  # fmt: skip
  print(f"full-size ({per} x 100 x 100) copies per step: {copies}")
  print(f"HLO ops in the largest elementwise kernels over such arrays: {sizes[:5]}"
        f" (of {len(sizes)} kernels)")  # fmt: skip
  print(f"fusions with more than one output: {multi_output}")


if __name__ == "__main__":
  main()
