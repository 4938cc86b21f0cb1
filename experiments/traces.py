"""Adaptive two time-scale eligibility traces (docs/algorithm.md §4.6-4.7; arXiv 2008.10040).

Pure functions over pytrees. The decay of both traces adapts to how far the networks
have moved from their targets: a divergence D_t accumulates in S, and the traces decay
by d_t = exp(-kappa S), after which S is discounted by d_t too:

  S <- S + D_t;  d_t = exp(-kappa S);  S <- d_t S

The accumulating trace e (lambda_1) and the replacing trace r (lambda_2), elementwise:

  e <- gamma lambda_1 d_t e + g
  r <- gamma lambda_2 d_t r;  where (e - r) sign(e) >= 0:  r <- e

At every episode start e = r = 0 and S = 0.
"""

from __future__ import annotations

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp


class TraceState(NamedTuple):
  """The two traces (pytrees like the parameters) and the divergence accumulator S."""

  accumulating: chex.ArrayTree  # e
  replacing: chex.ArrayTree  # r
  divergence_sum: chex.Array  # S, a float32 scalar


def init_traces(params: chex.ArrayTree) -> TraceState:
  """Zero traces shaped like `params`, and S = 0 (e and r in buffers of their own)."""
  zeros = lambda: jax.tree.map(lambda p: jnp.zeros_like(p, dtype=jnp.float32), params)
  return TraceState(zeros(), zeros(), jnp.zeros((), jnp.float32))


def trace_divergence(
  kl_policy: chex.Array, value: chex.Array, value_target: chex.Array
) -> chex.Array:
  """D_t = relu(KL(pi_eta || pi_zeta)) + 1/2 (V_theta(s) - V_phi(s))^2 (docs/algorithm.md §4.6)."""
  return jax.nn.relu(kl_policy) + 0.5 * jnp.square(value - value_target)


def adaptive_decay(
  divergence_sum: chex.Array, divergence: chex.Array, kappa: chex.Numeric
) -> tuple[chex.Array, chex.Array]:
  """One step of the adaptive decay: returns (d_t, the new S). kappa = 0 gives d_t = 1."""
  total = divergence_sum + divergence
  decay = jnp.exp(-kappa * total)
  return decay, decay * total


def update_traces(
  state: TraceState,
  grads: chex.ArrayTree,
  divergence: chex.Array,
  *,
  gamma: chex.Numeric,
  lambda1: chex.Numeric,
  lambda2: chex.Numeric,
  kappa: chex.Numeric,
  reset: chex.Array | bool = False,
) -> tuple[TraceState, chex.ArrayTree, chex.Array]:
  """Decays both traces adaptively, accumulates `grads` into e and applies the replacement.

  Args:
    state: the traces and S.
    grads: this step's (delta-free) gradient g, shaped like the traces.
    divergence: D_t (see `trace_divergence`).
    gamma: the discount factor.
    lambda1: the accumulating trace's decay lambda_1.
    lambda2: the replacing trace's decay lambda_2.
    kappa: the adaptive decay's gain.
    reset: the episode ends with this step: the returned state is cleared for the next one
      (as `reset_traces`) in the same pass over the traces. Traceable.

  Returns:
    The state for the next step, this step's replacing trace r (before any reset: the one
    to use as the gradient) and d_t.
  """
  decay, divergence_sum = adaptive_decay(state.divergence_sum, divergence, kappa)
  clear = jnp.asarray(reset, bool)

  def leaf(e, r, g):
    e = gamma * lambda1 * decay * e + g
    r = gamma * lambda2 * decay * r
    r = jnp.where((e - r) * jnp.sign(e) >= 0, e, r)
    return jnp.where(clear, 0.0, e), jnp.where(clear, 0.0, r), r

  out = jax.tree.map(leaf, state.accumulating, state.replacing, grads)
  treedef = jax.tree.structure(state.accumulating)
  e, r_next, r = (
    jax.tree.unflatten(treedef, f) for f in zip(*treedef.flatten_up_to(out), strict=True)
  )
  next_state = TraceState(e, r_next, jnp.where(clear, 0.0, divergence_sum))
  return next_state, r, decay


def reset_traces(state: TraceState, reset: chex.Array | bool = True) -> TraceState:
  """Zeroes e, r and S where `reset` is true (an episode starts); traceable."""
  reset = jnp.asarray(reset, bool)
  return jax.tree.map(lambda x: jnp.where(reset, jnp.zeros_like(x), x), state)
