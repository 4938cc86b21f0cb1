"""Shared test fixtures."""

import pytest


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
