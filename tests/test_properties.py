"""Hypothesis property tests over random pytrees (depth, scalar and n-d leaves, dtypes)."""

import dataclasses
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
from hypothesis import given, settings
from hypothesis import strategies as st

import tsoft_jax

DTYPES = [jnp.float32, jnp.bfloat16, jnp.float16]
SHAPES = st.lists(st.integers(0, 4), min_size=0, max_size=3).map(tuple)


@dataclasses.dataclass(frozen=True)
class LeafSpec:
  """Not a pytree node, so `jax.tree.flatten` sees it as one leaf."""

  shape: tuple
  dtype: object


def leaf_specs():
  return st.builds(LeafSpec, SHAPES, st.sampled_from(DTYPES))


def nested(leaf):
  return st.recursive(
    leaf,
    lambda children: st.one_of(
      st.dictionaries(st.sampled_from("abcdef"), children, min_size=1, max_size=3),
      st.lists(children, min_size=1, max_size=3),
      st.lists(children, min_size=1, max_size=3).map(tuple),
    ),
    max_leaves=6,
  )


@st.composite
def tree_pairs(draw):
  """(online, target) with the same structure; target leaves in random float dtypes."""
  spec = draw(nested(leaf_specs()))
  seed = draw(st.integers(0, 2**16))
  scale = draw(st.sampled_from([1e-3, 1.0, 10.0]))
  specs, treedef = jax.tree.flatten(spec)
  # NumPy draws the values: jax.random would compile a sampler for every new leaf shape.
  rng = np.random.default_rng(seed)
  online, target = [], []
  for leaf in specs:
    phi = jnp.asarray(rng.standard_normal(leaf.shape, np.float32)).astype(leaf.dtype)
    noise = scale * rng.standard_normal(leaf.shape, np.float32)
    target.append(phi)
    online.append(jnp.asarray(np.asarray(phi, np.float32) + noise))
  return jax.tree.unflatten(treedef, online), jax.tree.unflatten(treedef, target)


TAUS = st.floats(0.01, 1.0)
NUS = st.one_of(st.sampled_from([0.1, 1.0, 10.0, math.inf]), st.floats(0.05, 100.0))


@settings(max_examples=40, deadline=None)
@given(tree_pairs(), TAUS, NUS, st.integers(1, 3))
def test_update_invariants(pair, tau, nu, steps):
  online, target = pair
  state = tsoft_jax.init_tsoft_state(target, tau)
  new_target = target
  for _ in range(steps):
    new_target, state = tsoft_jax.tsoft_incremental_update(online, new_target, state, tau, nu)
  # Structure, shapes and dtypes are kept; everything stays finite.
  chex.assert_trees_all_equal_shapes_and_dtypes(new_target, target)
  chex.assert_tree_all_finite(new_target)
  for rate in jax.tree.leaves(state.rate):
    assert 0.0 <= float(rate) <= 1.0
  for w, s in zip(jax.tree.leaves(state.weight_sum), jax.tree.leaves(state.sigma2), strict=True):
    assert float(w) >= 0.0 and float(s) >= 0.0
  # The target moves on the segment between the old target and the online net.
  for phi0, phi1, theta in zip(
    jax.tree.leaves(target), jax.tree.leaves(new_target), jax.tree.leaves(online), strict=True
  ):
    lo = np.minimum(np.asarray(phi0, np.float32), np.asarray(theta, np.float32))
    hi = np.maximum(np.asarray(phi0, np.float32), np.asarray(theta, np.float32))
    tol = 1e-2 * (np.abs(lo) + np.abs(hi) + 1e-3) if phi0.dtype != jnp.float32 else 1e-6
    got = np.asarray(phi1, np.float32)
    assert np.all(got >= lo - tol) and np.all(got <= hi + tol)


@settings(max_examples=30, deadline=None)
@given(tree_pairs(), TAUS, st.integers(1, 3))
def test_nu_inf_is_the_soft_update(pair, tau, steps):
  # Step after step, with a jump of 100x the pair's difference on the second, t-soft at
  # nu = inf is optax's soft update, and tau_i = tau on every leaf.
  online, target = pair
  target = jax.tree.map(lambda x: x.astype(jnp.float32), target)
  soft, state = target, tsoft_jax.init_tsoft_state(target, tau)
  for step in range(steps):
    if step == 1:
      online = jax.tree.map(lambda o, t: t + 100.0 * (o - t), online, target)
    target, state = tsoft_jax.tsoft_incremental_update(online, target, state, tau, math.inf)
    soft = optax.incremental_update(online, soft, tau)
    chex.assert_trees_all_close(target, soft, rtol=1e-5, atol=1e-5)
  for rate in jax.tree.leaves(state.rate):
    np.testing.assert_allclose(rate, tau, rtol=1e-6)


@settings(max_examples=30, deadline=None)
@given(tree_pairs(), NUS, st.integers(1, 3))
def test_tau_one_is_the_hard_update(pair, nu, steps):
  # A copy at every step, whatever nu and a jump (100x the online values on the second step);
  # the weight sums W_i stay 0.
  online, target = pair
  state = tsoft_jax.init_tsoft_state(target, 1.0)
  for step in range(steps):
    if step == 1:
      online = jax.tree.map(lambda o: 100.0 * o, online)
    target, state = tsoft_jax.tsoft_incremental_update(online, target, state, 1.0, nu)
    chex.assert_trees_all_equal(
      target, jax.tree.map(lambda o, t: o.astype(t.dtype), online, target)
    )
  for w in jax.tree.leaves(state.weight_sum):
    assert float(w) == 0.0
