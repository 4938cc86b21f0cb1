"""The training program computes what it computed before its speed work, on one device and
sharded over two (tests/reference_run.py says how the reference was recorded)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments.xla_flags import apply_cpu_flags, cpu_flags
from tests import reference_run

HERE = Path(__file__).parent
RECORDED = json.loads((HERE / "data" / "reference_run.json").read_text())


# The CPU's vector width changes XLA:CPU's rounding: the recording machine's one-device run
# is bit-for-bit the program's own on that machine, but on a 2-core Intel Xeon with AVX-512
# (2026-12-16, the versions of constraints.txt) one agent's parameter sum differs by 1.8e-6
# relative after 300 steps. A change of rule moves them by more: the paper's rule instead of
# the recorded MDRL one moved the t-soft agents' sums by 1.4e-5 and 1.9e-3 (same machine).
ONE_DEVICE_RTOL = 5e-6


def _assert_matches_recorded(run: dict, rtol: float = ONE_DEVICE_RTOL) -> None:
  # The log's divergence column is computed another way than when recorded ((1 - tau_i)
  # |theta - phi| from the update's diagnostics), which differs by float rounding.
  assert run["episodes"] == RECORDED["episodes"]
  for name in ("params_abs_sum", "target_abs_sum"):
    np.testing.assert_allclose(run[name], RECORDED[name], rtol=rtol, err_msg=name)
  np.testing.assert_allclose(run["obs"], RECORDED["obs"], rtol=100 * rtol, atol=100 * rtol)
  np.testing.assert_allclose(run["log_sum"], RECORDED["log_sum"], rtol=max(1e-5, 100 * rtol))


def test_one_device_matches_the_recorded_run():
  run = reference_run.run()
  _assert_matches_recorded(run)


def test_agents_sharded_over_two_cpu_devices_match_the_recorded_run():
  # The CLI's CPU flags (two devices, region-analysis copy insertion) added to the suite's
  # (tests/conftest.py, faster compiles). With LLVM's expensive passes off alone this run
  # printed the same JSON, byte for byte, as with the CLI's flags alone (2026-12-21).
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  apply_cpu_flags(env, cores=2)
  out = subprocess.run(
    [sys.executable, "-m", "tests.reference_run", "--sharded"],
    capture_output=True,
    text=True,
    env=env,
    cwd=HERE.parent,
    timeout=600,
  )
  if out.returncode != 0:
    pytest.fail(out.stderr[-3000:])
  run = json.loads(out.stdout.strip().splitlines()[-1])
  assert run["devices"] == 2
  # Partitioned, XLA fuses and orders some float operations differently: rounding-level
  # differences (measured: 1.8e-6 relative in one agent's parameters after 300 steps).
  _assert_matches_recorded(run, rtol=1e-5)


def test_cpu_flags_keep_what_the_caller_set():
  env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=8 --xla_dump_to=/tmp/x"}
  flags = apply_cpu_flags(env, cores=2)
  assert "--xla_force_host_platform_device_count=8" in flags
  assert "device_count=2" not in flags
  assert "--xla_dump_to=/tmp/x" in flags
  assert "--xla_cpu_copy_insertion_use_region_analysis=true" in flags
  assert apply_cpu_flags({}, cores=3).split() == [f"--{k}={v}" for k, v in cpu_flags(3).items()]


def test_agent_sharding_on_one_device_and_a_bad_count():
  import jax

  from experiments.engine import agent_sharding

  one = jax.devices()[:1]
  sharding = agent_sharding(7, devices=one)
  assert sharding.mesh.devices.size == 1
  assert sharding.spec == jax.sharding.PartitionSpec("agents")
  with pytest.raises(ValueError, match="at least one agent"):
    agent_sharding(0, devices=one)
