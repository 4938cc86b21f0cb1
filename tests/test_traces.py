"""Adaptive two time-scale eligibility traces (docs/algorithm.md §4.6-4.7)."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from experiments import traces as T

HP = {"gamma": 0.99, "lambda1": 0.5, "lambda2": 0.95, "kappa": 10.0}


def test_hand_computed_steps():
  state = T.init_traces({"w": jnp.zeros(2)})
  # Step 1: D = 0.01, S = 0.01, d = exp(-0.1); e = g; r = 0 then replaced by e (e - r same sign).
  g1 = {"w": jnp.array([1.0, -2.0])}
  state, _, d1 = T.update_traces(state, g1, jnp.float32(0.01), **HP)
  np.testing.assert_allclose(d1, math.exp(-0.1), rtol=1e-6)
  np.testing.assert_allclose(state.divergence_sum, 0.01 * math.exp(-0.1), rtol=1e-6)
  np.testing.assert_allclose(state.accumulating["w"], [1.0, -2.0])
  np.testing.assert_allclose(state.replacing["w"], [1.0, -2.0])
  # Step 2: D = 0, S = 0.01 e^-0.1, d = exp(-10 S).
  g2 = {"w": jnp.array([0.1, 3.0])}
  s1 = 0.01 * math.exp(-0.1)
  d2_ref = math.exp(-10 * s1)
  state, _, d2 = T.update_traces(state, g2, jnp.float32(0.0), **HP)
  np.testing.assert_allclose(d2, d2_ref, rtol=1e-6)
  e_ref = 0.99 * 0.5 * d2_ref * np.array([1.0, -2.0]) + np.array([0.1, 3.0])
  r_dec = 0.99 * 0.95 * d2_ref * np.array([1.0, -2.0])
  # Element 0: e = 0.59.. < r_dec = 0.93.. with sign(e) = + -> (e - r) sign(e) < 0: keep r.
  # Element 1: e = 2.02.. , r_dec = -1.86.. -> (e - r) sign(e) > 0: r <- e.
  np.testing.assert_allclose(state.accumulating["w"], e_ref, rtol=1e-6)
  np.testing.assert_allclose(state.replacing["w"], [r_dec[0], e_ref[1]], rtol=1e-6)
  np.testing.assert_allclose(state.divergence_sum, d2_ref * s1, rtol=1e-6)


def test_replacement_rule_on_crafted_vectors():
  # Decay-free: gamma = 1, kappa = 0, lambda1 = 0 (e = g), lambda2 = 1 (r kept unless replaced).
  hp = {"gamma": 1.0, "lambda1": 0.0, "lambda2": 1.0, "kappa": 0.0}
  r0 = jnp.array([1.0, 1.0, -1.0, -1.0, 2.0, 0.5])
  g = jnp.array([2.0, 0.5, -2.0, -0.5, -1.0, 0.0])
  state = T.TraceState({"w": jnp.zeros(6)}, {"w": r0}, jnp.float32(0.0))
  state, _, _ = T.update_traces(state, {"w": g}, jnp.float32(0.0), **hp)
  # Replaced where e reaches past r in e's own direction (and where e = 0).
  np.testing.assert_allclose(state.replacing["w"], [2.0, 1.0, -2.0, -1.0, -1.0, 0.0])


def test_kappa_zero_means_no_adaptive_decay():
  decay, s = T.adaptive_decay(jnp.float32(3.0), jnp.float32(5.0), 0.0)
  assert float(decay) == 1.0 and float(s) == 8.0


def test_divergence_and_reset():
  np.testing.assert_allclose(T.trace_divergence(jnp.float32(-0.5), 1.0, 3.0), 2.0)
  np.testing.assert_allclose(T.trace_divergence(jnp.float32(0.5), 1.0, 1.0), 0.5)
  state = T.TraceState({"w": jnp.ones(2)}, {"w": jnp.full(2, jnp.inf)}, jnp.float32(4.0))
  kept = T.reset_traces(state, False)
  np.testing.assert_allclose(kept.replacing["w"], jnp.inf)
  cleared = T.reset_traces(state, jnp.bool_(True))
  for leaf in (cleared.accumulating["w"], cleared.replacing["w"], cleared.divergence_sum):
    np.testing.assert_array_equal(leaf, 0.0)


def test_fresh_traces_do_not_share_buffers():
  state = T.init_traces({"w": jnp.ones((2, 2)), "b": jnp.ones(2)})
  ids = [x.unsafe_buffer_pointer() for x in jax.tree.leaves(state)]
  assert len(ids) == len(set(ids))
