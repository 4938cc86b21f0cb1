"""TLaProp: LaProp + t-momentum + d-AmsGrad as an optax transformation (docs/algorithm.md §5).

Per parameter leaf with gradient g, element count D and step t:

  v     <- b2 v + (1 - b2) g^2
  v_max <- max(amsgrad_decay * v_max, v)                    d-AmsGrad: a decaying max
  g_hat  = g / (sqrt(v_max / (1 - b2^t)) + eps)             LaProp: normalise first
  w      = (D + nu_m) / (nu_m + sum (g_hat - m)^2),  nu_m = k_dof D    t-momentum weight
  beta_w = W / (W + w);  W <- (2 - 1/b1) W + w;  m <- beta_w m + (1 - beta_w) g_hat
  update = -lr m / (1 - b1^t)                               (W_0 = b1 / (1 - b1))

With k_dof = inf, w = 1 and beta_w = b1 for ever (LaProp with d-AmsGrad); with
amsgrad_decay = 0 as well, it is plain LaProp (Ziyin et al., 2020).

References:
  Ziyin, Wang & Ueda, "LaProp: Separating Momentum and Adaptivity in Adam", 2020.
  Ilboudo, Kobayashi & Sugimoto, "Robust Stochastic Gradient Descent with Student-t
  Distribution based First-order Momentum" (t-momentum), 2020.
  Kobayashi, "Towards Deep Robot Learning with Optimizer applicable to Non-stationary
  Problems" (d-AmsGrad), 2020.
"""

from __future__ import annotations

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import optax


class TLaPropState(NamedTuple):
  """State of `tlaprop`: a step count, three moments per element, W per leaf."""

  count: chex.Array  # int32 scalar
  momentum: optax.Updates  # m
  second_moment: optax.Updates  # v
  second_moment_max: optax.Updates  # v_max (d-AmsGrad)
  weight_sum: optax.Updates  # W, one float32 scalar per leaf


def tlaprop(
  learning_rate: float | jax.Array = 3e-4,
  b1: float | jax.Array = 0.9,
  b2: float | jax.Array = 0.999,
  eps: float | jax.Array = 1e-8,
  k_dof: float | jax.Array = 1.0,
  amsgrad_decay: float | jax.Array = 0.99999,
) -> optax.GradientTransformation:
  """LaProp with t-momentum and d-AmsGrad (the paper's optimizer, docs/algorithm.md §5).

  All hyper-parameters may be traced (e.g. vmapped learning rates).

  Args:
    learning_rate: the step size alpha.
    b1: momentum decay (beta_1).
    b2: second-moment decay (beta_2).
    eps: added to the normaliser sqrt(v_hat).
    k_dof: t-momentum degrees of freedom per element (nu_m = k_dof * D); inf turns
      t-momentum into plain momentum.
    amsgrad_decay: decay of the running max of v; 0 turns d-AmsGrad off.

  Returns:
    An `optax.GradientTransformation` whose state is a `TLaPropState`.
  """

  def init_fn(params: optax.Params) -> TLaPropState:
    zeros = lambda p: jnp.zeros_like(p, dtype=jnp.float32)
    w0 = jnp.asarray(b1, jnp.float32) / (1.0 - jnp.asarray(b1, jnp.float32))
    return TLaPropState(
      count=jnp.zeros((), jnp.int32),
      momentum=jax.tree.map(zeros, params),
      second_moment=jax.tree.map(zeros, params),
      second_moment_max=jax.tree.map(zeros, params),
      weight_sum=jax.tree.map(lambda _: w0, params),
    )

  def update_fn(updates, state: TLaPropState, params=None):
    del params
    count = state.count + 1
    t = count.astype(jnp.float32)
    bias2 = 1.0 - jnp.power(b2, t)
    bias1 = 1.0 - jnp.power(b1, t)
    grads, treedef = jax.tree.flatten(updates)
    if not grads:
      return updates, state._replace(count=count)
    momentum, v, v_max, w_sum = (
      treedef.flatten_up_to(x)
      for x in (state.momentum, state.second_moment, state.second_moment_max, state.weight_sum)
    )
    grads32 = [g.astype(jnp.float32) for g in grads]
    v = [b2 * vi + (1.0 - b2) * jnp.square(g) for g, vi in zip(grads32, v, strict=True)]
    v_max = [jnp.maximum(amsgrad_decay * vm, vi) for vm, vi in zip(v_max, v, strict=True)]
    g_hat = [g / (jnp.sqrt(vm / bias2) + eps) for g, vm in zip(grads32, v_max, strict=True)]
    # The per-leaf scalars (w, beta_w, W) on stacked vectors: one small kernel for all
    # leaves instead of a handful per leaf.
    sums = jnp.stack([jnp.sum(jnp.square(gh - m)) for gh, m in zip(g_hat, momentum, strict=True)])
    sizes = jnp.array([g.size for g in grads], jnp.float32)
    # w = (D + nu_m) / (nu_m + s) with nu_m = k_dof D, written finite at k_dof = inf.
    inv_nu = 1.0 / (k_dof * sizes)
    w = (sizes * inv_nu + 1.0) / (1.0 + sums * inv_nu)
    w_old = jnp.stack(w_sum)
    beta_w = w_old / (w_old + w)
    w_new = (2.0 - 1.0 / b1) * w_old + w
    momentum = [
      beta_w[i] * m + (1.0 - beta_w[i]) * gh
      for i, (m, gh) in enumerate(zip(momentum, g_hat, strict=True))
    ]
    new_updates = [
      (-learning_rate * m / bias1).astype(g.dtype) for m, g in zip(momentum, grads, strict=True)
    ]
    unflatten = lambda leaves: jax.tree.unflatten(treedef, leaves)
    return unflatten(new_updates), TLaPropState(
      count,
      unflatten(momentum),
      unflatten(v),
      unflatten(v_max),
      unflatten([w_new[i] for i in range(len(grads))]),
    )

  return optax.GradientTransformation(init_fn, update_fn)
