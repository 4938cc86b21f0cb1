"""Shared test fixtures, and the physics check that runs before any test."""

import os
import shutil
import tempfile

import pytest

_SESSION_CACHE: list[str] = []

# XLA:CPU compiles faster in the tests; compiling is most of the suite's time.
# - LLVM's expensive optimisation passes off: 1.5x faster compiles (the one-device reference
#   run: 38 s against 57.5 s, compile included), bit-for-bit the default's numbers (every
#   field of tests/reference_run.py's 300 steps, 2026-12-20; the sharded run's too).
# - XLA:CPU's loop emitters instead of its fusion emitters: the CLI's tiny study (TINY in
#   test_study.py) compiles in 23-24 s against 29-30 s (`timing.compile_s` in config.json,
#   two runs each), and five of the largest tests took 125 s against 178 s, their run time
#   unchanged (2026-12-21). Not bit-for-bit the default's: the
#   reference run's sums move by up to 5.6e-6 relative (its tests allow 5e-6 against the
#   recording; they pass). Every comparison within the suite runs under the same flags.
# The subprocesses the tests start inherit them, beside the CLI's own flags.
# TSOFT_TEST_XLA_DEFAULTS=1 runs the whole suite with XLA's defaults.
# Not used, measured (2026-12-21, the whole suite): XLA's optimisation level 0 as well
# (--xla_backend_optimization_level=0) compiles the reference run 2.1x faster, but its
# programs run 3x slower, the rejax and off-policy tests (which run more than they compile)
# took 2x to 6x longer, the suite 1,207 s against 857 s, and six exact-equality tests failed
# (programs that rounded alike no longer do).
TEST_XLA_FLAGS = ("--xla_llvm_disable_expensive_passes=true", "--xla_cpu_use_fusion_emitters=false")


def pytest_configure(config):
  """Faster XLA compiles (`TEST_XLA_FLAGS`), a compilation cache for the session, then the
  physics check.

  Many tests compile the same programs (the CLI's tiny study, the same agent at other
  budgets): JAX's persistent cache, in a fresh folder per session (and shared with the
  subprocesses the tests start), compiles each once. A folder the caller set is used as is.

  The session stops with one line if the installed MuJoCo and Brax do not work together.
  Without it, every test that builds an environment fails deep inside Brax with the same
  traceback (MuJoCo 4.1 with brax 0.14.2: `no attribute 'geom_solmix'`).
  """
  flags = os.environ.get("XLA_FLAGS", "")
  if os.environ.get("TSOFT_TEST_XLA_DEFAULTS") != "1":
    missing = [flag for flag in TEST_XLA_FLAGS if flag.split("=")[0] not in flags]
    os.environ["XLA_FLAGS"] = " ".join([flags, *missing]).strip()  # before JAX's backend starts
  if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _SESSION_CACHE.append(tempfile.mkdtemp(prefix="tsoft-jax-test-cache-"))
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _SESSION_CACHE[0]
  import jax

  # Every program: the tests' are small, and most compile in under JAX's default of 1 s.
  # Through the environment too, for the subprocesses the tests start.
  os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
  jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
  jax.config.update(
    "jax_persistent_cache_min_compile_time_secs",
    float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]),
  )

  from experiments import compat

  try:
    compat.check_physics()
  except compat.UnsupportedPhysicsError as error:
    raise pytest.UsageError(str(error)) from None


# The files that take longest (`--durations`, 2026-12-20), in that order, before the rest:
# with `--dist loadfile` a long file that a worker starts last keeps it busy after the other
# worker has run out of files (the first CI with test_distributed.py: 4 minutes of that).
# xdist keeps this order only with `--no-loadscope-reorder` (pyproject's addopts): by
# default it sends the files with the most tests first, and test_distributed.py (5 tests)
# started 11 minutes into a CI of 14 min 25 s (2026-12-21).
SLOW_FIRST = (
  "test_distributed.py", "test_study.py", "test_train.py", "test_pybullet_fidelity.py",
  "test_reference_run.py", "test_rejax.py", "test_offpolicy.py", "test_envs.py", "test_wheel.py",
)  # fmt: skip


def pytest_collection_modifyitems(config, items):
  """The slow files first (`SLOW_FIRST`); the order within a file is kept."""
  rank = {name: i for i, name in enumerate(SLOW_FIRST)}
  items.sort(key=lambda item: rank.get(item.path.name, len(SLOW_FIRST)))


def pytest_xdist_auto_num_workers(config):
  """`-n auto` (pyproject's addopts): one worker per core, at most four.

  Most of the suite's time is XLA compiling, which leaves a core idle part of the time: on a
  2-core VM two workers ran the suite in 735 to 966 s against 1,038 s in one process
  (2026-12-18; the VM's runs vary).
  Each worker holds its own compiled programs (a few GiB), hence the cap; `-n 0` runs the
  suite in one process. `--dist loadfile` keeps a file's tests on one worker, so the programs
  a file compiles once (`functools.cache`) serve all its tests.
  """
  return max(1, min(os.cpu_count() or 1, 4))


def pytest_unconfigure(config):
  for folder in _SESSION_CACHE:
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def make_nnx_net():
  """A factory of small two-layer Flax NNX networks: `make_nnx_net(seed)`."""
  nnx = pytest.importorskip("flax.nnx", reason="flax is in the dev extras")

  class Net(nnx.Module):
    def __init__(self, rngs):
      self.l1 = nnx.Linear(3, 4, rngs=rngs)
      self.l2 = nnx.Linear(4, 1, rngs=rngs)

    def __call__(self, x):
      return self.l2(nnx.relu(self.l1(x)))

  return lambda seed: Net(nnx.Rngs(seed))
