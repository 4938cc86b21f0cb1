"""The t-soft rule's per-leaf algebra and its blend, shared by the pytree and packed updates.

The pytree update (`_update.py`) and the packed one (`_packed.py`) differ only in
how they reduce Delta^2_i and lay the leaves out; what they do with the numbers is here.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

STAT_DTYPE = jnp.float32
_TINY = float(jnp.finfo(STAT_DTYPE).tiny)  # the smallest normal float32
_HUGE = float(jnp.finfo(STAT_DTYPE).max)
_COUNT_CAP = 2**30  # k_i stops counting there (its floor 1/(k+1) is long gone)


# The rules, by name: keyword arguments of `tsoft_incremental_update`.
RULES: dict[str, dict[str, Any]] = {
  # The paper's eq. 8 (no epsilon in the ratio) with the sigma^2 warm start: the default.
  "paper": {"eps": 0.0, "warm_start": True},
  # The paper's eq. 8 and Alg. 1 literally: sigma^2 starts at `sigma2_init`.
  "alg1": {"eps": 0.0, "warm_start": False},
  # The MDRL code's epsilon in the ratio, w = (nu + 1) / (nu + Delta^2 / (sigma^2 + 1e-8)),
  # sigma^2 from 1e-8: tsoft_jax 0.3's rule (and the 2026-12-14 studies').
  "mdrl": {"eps": 1e-8, "warm_start": False},
}


class Rule(NamedTuple):
  """The traced scalars of one update's rule."""

  tau: jax.Array
  inv_nu: jax.Array
  eps: jax.Array
  warm: jax.Array


def make_rule(tau: Any, nu: Any, eps: Any, warm_start: Any) -> Rule:
  """The rule's scalars in the statistics' dtype (1/nu: 0 at nu = inf)."""
  return Rule(
    tau=jnp.asarray(tau, STAT_DTYPE),
    inv_nu=1.0 / jnp.asarray(nu, STAT_DTYPE),
    eps=jnp.asarray(eps, STAT_DTYPE),
    warm=jnp.asarray(warm_start).astype(bool),
  )


def rates(
  delta2: jax.Array,
  weight_sum: jax.Array,
  sigma2: jax.Array,
  count: jax.Array,
  tau: jax.Array,
  inv_nu: jax.Array,
  eps: jax.Array,
  warm: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
  """tau_i and the new sigma^2_i, W_i and k_i from Delta^2_i (eqs. 8, 10-12).

  w_i = (nu + 1) / (nu + x) is written as (1 + 1/nu) / (1 + x/nu), which is
  finite at nu = inf and gives w_i = 1 exactly there. x = Delta^2 / (sigma^2 + eps)
  is kept finite: its divisor is at least the smallest normal float and x at most
  the largest float, so 0/0, an underflowed sigma^2 and Inf give no NaN.

  The warm start (`warm`): sigma^2_i restarts from Delta^2_i when k_i = 0 (the first
  move of the leaf) or when it has underflowed, and its rate has a floor of
  1 / (k_i + 1), so over its first updates it is the running mean of Delta^2_i
  rather than an average that only grows by (1 + tau nu) per update while the
  weights reject. A leaf that does not move (Delta^2_i = 0) gives no evidence of its
  scale: W_i and sigma^2_i stay, and k_i starts again.
  """
  moved = delta2 > 0
  restart = warm & moved & ((count == 0) | (sigma2 < _TINY))
  sigma2 = jnp.where(restart, delta2, sigma2)
  count = jnp.where(restart, 0, count)
  x = jnp.minimum(delta2 / jnp.maximum(sigma2 + eps, _TINY), _HUGE)
  weight = (1.0 + inv_nu) / (1.0 + x * inv_nu)
  # W_i = 0 only when tau = 1: the hard update, whatever w_i (even w_i = 0).
  rate = jnp.where(weight_sum > 0, weight / (weight_sum + weight), 1.0)
  # At nu = inf, tau itself: w / (W + w) = 1 / (W + 1) can be an ulp off it (tau = 0.02,
  # say), and then the soft update would not be Polyak averaging at tau to the bit.
  rate = jnp.where(inv_nu == 0, tau, rate)
  rate_sigma = tau * weight / (1.0 + inv_nu)
  rate_sigma = jnp.where(warm, jnp.maximum(rate_sigma, 1.0 / (count + 1.0)), rate_sigma)
  new_sigma2 = (1.0 - rate_sigma) * sigma2 + rate_sigma * delta2
  new_weight_sum = (1.0 - tau) * (weight_sum + weight)
  still = warm & ~moved
  new_sigma2 = jnp.where(still, sigma2, new_sigma2)
  new_weight_sum = jnp.where(still, weight_sum, new_weight_sum)
  new_count = jnp.where(still, 0, jnp.minimum(count + 1, _COUNT_CAP))
  return rate, new_sigma2, new_weight_sum, new_count


def leaf_rule(delta2, stats, rule: Rule, updatable):
  """The per-leaf scalar algebra on stacked vectors; `updatable` masks leaves out.

  Returns the applied rates (0 where a leaf is skipped or masked), the new
  statistics and whether each leaf's Delta^2 was finite.
  """
  weight_sum, sigma2, old_rate, skipped, count = stats
  finite = jnp.isfinite(delta2)
  take = finite & updatable
  rate, sigma2_next, weight_sum_next, count_next = rates(
    jnp.where(finite, delta2, 0.0), weight_sum, sigma2, count, *rule
  )
  applied = jnp.where(take, rate, 0.0)
  new_stats = (
    jnp.where(take, weight_sum_next, weight_sum),
    jnp.where(take, sigma2_next, sigma2),
    jnp.where(take, rate, old_rate),
    skipped + (~finite).astype(jnp.int32),
    jnp.where(take, count_next, count),
  )
  return applied, new_stats, take


def blend(theta: jax.Array, phi: jax.Array, rate: jax.Array, take: jax.Array, rule: Rule, dtype):
  """phi' = (1 - rate) phi + rate theta (eq. 11), elementwise, cast to `dtype`.

  `rate` and `take` broadcast against the leaf (a scalar per leaf, or a column per
  packed row). The expression is optax.incremental_update's, so nu = inf matches it to
  rounding. The select keeps phi where the leaf is not taken (it masks theta's NaN/Inf
  on a skipped leaf) and, under the warm start, where an element has not moved: r theta
  + (1 - r) theta can round off theta. Without the warm start it is the formula of
  tsoft_jax 0.3 as it was.
  """
  rate = rate.astype(theta.dtype)
  moved = take & ((theta != phi) | ~rule.warm)
  return jnp.where(moved, rate * theta + (1.0 - rate) * phi, phi).astype(dtype)
