"""TLaProp against a plain NumPy transcription of docs/algorithm.md §5."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from experiments.optim import tlaprop


def numpy_tlaprop(grads_seq, lr, b1=0.9, b2=0.999, eps=1e-8, k_dof=1.0, decay=0.99999):
  """docs/algorithm.md §5 line by line, for one leaf; returns the parameter trajectory from 0."""
  theta = np.zeros_like(grads_seq[0], dtype=np.float64)
  m = np.zeros_like(theta)
  v = np.zeros_like(theta)
  v_hat = np.zeros_like(theta)
  big_w = b1 / (1 - b1)
  size = theta.size
  out = []
  for t, g in enumerate(grads_seq, start=1):
    v = b2 * v + (1 - b2) * g**2
    v_hat = np.maximum(decay * v_hat, v)
    g_hat = g / (np.sqrt(v_hat / (1 - b2**t)) + eps)
    nu_m = k_dof * size
    w = 1.0 if math.isinf(nu_m) else (size + nu_m) / (nu_m + np.sum((g_hat - m) ** 2))
    beta_w = big_w / (big_w + w)
    big_w = (2 - 1 / b1) * big_w + w
    m = beta_w * m + (1 - beta_w) * g_hat
    theta = theta - lr * m / (1 - b1**t)
    out.append(theta.copy())
  return out


def numpy_laprop(grads_seq, lr, b1=0.9, b2=0.999, eps=1e-8):
  """LaProp (Ziyin et al. 2020): normalise by the bias-corrected v, then momentum."""
  theta = np.zeros_like(grads_seq[0], dtype=np.float64)
  m = np.zeros_like(theta)
  v = np.zeros_like(theta)
  out = []
  for t, g in enumerate(grads_seq, start=1):
    v = b2 * v + (1 - b2) * g**2
    m = b1 * m + (1 - b1) * g / (np.sqrt(v / (1 - b2**t)) + eps)
    theta = theta - lr * m / (1 - b1**t)
    out.append(theta.copy())
  return out


def grad_sequence(steps, shape, seed=0, outlier_at=5):
  rng = np.random.default_rng(seed)
  seq = [rng.normal(size=shape) for _ in range(steps)]
  seq[outlier_at] = seq[outlier_at] * 50  # t-momentum should resist this one
  return seq


def run_optax(opt, seqs):
  params = {k: jnp.zeros(s[0].shape) for k, s in seqs.items()}
  state = opt.init(params)
  update = jax.jit(opt.update)
  out = []
  for t in range(len(next(iter(seqs.values())))):
    grads = {k: jnp.asarray(s[t], jnp.float32) for k, s in seqs.items()}
    updates, state = update(grads, state, params)
    params = optax.apply_updates(params, updates)
    out.append(params)
  return out, state


@pytest.mark.parametrize("k_dof", [1.0, 0.1, math.inf])
def test_matches_numpy_transcription(k_dof):
  seqs = {"w": grad_sequence(12, (3, 4)), "b": grad_sequence(12, (4,), seed=1)}
  got, _ = run_optax(tlaprop(1e-2, k_dof=k_dof), seqs)
  for key, seq in seqs.items():
    ref = numpy_tlaprop(seq, 1e-2, k_dof=k_dof)
    for t in range(len(seq)):
      np.testing.assert_allclose(got[t][key], ref[t], rtol=2e-5, atol=1e-6)


def test_infinite_dof_and_no_amsgrad_is_laprop():
  seqs = {"w": grad_sequence(15, (5,))}
  got, _ = run_optax(tlaprop(1e-2, k_dof=math.inf, amsgrad_decay=0.0), seqs)
  ref = numpy_laprop(seqs["w"], 1e-2)
  for t in range(15):
    np.testing.assert_allclose(got[t]["w"], ref[t], rtol=2e-5, atol=1e-6)


def test_t_momentum_damps_an_outlier_gradient():
  seqs = {"w": grad_sequence(8, (50,))}
  robust, _ = run_optax(tlaprop(1e-2, k_dof=1.0, amsgrad_decay=0.0), seqs)
  plain, _ = run_optax(tlaprop(1e-2, k_dof=math.inf, amsgrad_decay=0.0), seqs)
  jump = lambda out: float(jnp.linalg.norm(out[5]["w"] - out[4]["w"]))
  assert jump(robust) < jump(plain)


def test_state_and_jit_vmap():
  opt = tlaprop(1e-3)
  params = {"w": jnp.ones((2, 2)), "b": jnp.ones(2)}
  state = opt.init(params)
  assert state.count.dtype == jnp.int32 and state.weight_sum["w"].shape == ()
  np.testing.assert_allclose(state.weight_sum["b"], 9.0, rtol=1e-6)  # b1 / (1 - b1)
  grads = jax.tree.map(jnp.ones_like, params)
  eager = opt.update(grads, state)
  chex.assert_trees_all_close(jax.jit(opt.update)(grads, state), eager, rtol=1e-6)

  def one(lr, g):
    o = tlaprop(lr)
    return o.update({"w": g}, o.init({"w": g}))[0]["w"]

  lrs = jnp.array([1e-3, 1e-2])
  gs = jnp.stack([jnp.ones(3), -jnp.ones(3)])
  batched = jax.jit(jax.vmap(one))(lrs, gs)
  for i in range(2):
    np.testing.assert_allclose(batched[i], one(lrs[i], gs[i]), rtol=1e-6)
