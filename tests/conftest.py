"""Shared test fixtures, and the physics check that runs before any test."""

import sys
from pathlib import Path

import pytest

# The helper modules beside the tests (streams.py, record_mdrl_trajectory.py) import by name
# (pytest's importlib mode puts no test folder on sys.path).
sys.path.insert(0, str(Path(__file__).resolve().parent))


def pytest_configure(config):
  """Stop the session with one line if the installed MuJoCo and Brax do not work together.

  Without it, every test that builds an environment fails deep inside Brax with the same
  traceback (MuJoCo 4.1 with brax 0.14.2: `no attribute 'geom_solmix'`).
  """
  from experiments import compat

  try:
    compat.check_physics()
  except compat.UnsupportedPhysicsError as error:
    raise pytest.UsageError(str(error)) from None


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
