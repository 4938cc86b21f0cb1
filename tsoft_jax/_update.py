"""The t-soft update of target networks (Kobayashi & Ilboudo, 2021).

A robust, Student-t replacement of Polyak averaging
(`optax.incremental_update`): each parameter leaf i of the target moves
towards the online network at its own rate tau_i, which shrinks when the
online leaf jumps far from the target (relative to the leaf's running
scale sigma_i) and grows when it stays close.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

from tsoft_jax import _validation
from tsoft_jax._packed import PackedLayout, PackedTree
from tsoft_jax._types import LeafDiagnostics, PackedTSoftState, TSoftState

_STAT_DTYPE = jnp.float32
_TINY = float(jnp.finfo(_STAT_DTYPE).tiny)  # the smallest normal float32
_HUGE = float(jnp.finfo(_STAT_DTYPE).max)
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


def init_tsoft_state(
  params: chex.ArrayTree,
  tau: chex.Numeric,
  *,
  sigma2_init: float = 1e-8,
) -> TSoftState:
  """Initialises the t-soft statistics for a parameter tree (Alg. 1, l. 4-5).

  Examples:
    >>> import jax.numpy as jnp
    >>> import tsoft_jax
    >>> params = {"w": jnp.zeros((2, 3)), "b": jnp.zeros(3)}
    >>> state = tsoft_jax.init_tsoft_state(params, tau=0.5)
    >>> float(state.weight_sum["w"])  # (1 - tau) / tau
    1.0

  Args:
    params: the (online or target) parameters; only their structure is used.
      A `PackedTree` gives a `PackedTSoftState`.
    tau: the default update rate, in (0, 1]. May be traced (a concrete value
      is checked; a traced one cannot be).
    sigma2_init: initial sigma^2_i (the paper's "sigma_i = epsilon << 1"). Read
      only without the warm start (`warm_start=False`): with it, sigma^2_i starts
      from the leaf's first non-zero Delta^2_i.

  Returns:
    A `TSoftState` with W_i = (1 - tau) / tau, sigma^2_i = sigma2_init,
    tau_i = tau, no skipped updates and k_i = 0 for every leaf. Every leaf is a buffer
    of its own, so the state can be donated to a jitted step.
  """
  _validation.check_tau(tau)
  if isinstance(params, PackedTree):
    return init_packed_tsoft_state(params.layout, tau, sigma2_init=sigma2_init)
  for path, leaf in _validation.leaves_with_paths(params):
    if leaf is not None:
      _validation.check_float_leaf(path, "params", leaf)
  tau = jnp.asarray(tau, _STAT_DTYPE)

  def per_leaf(value):
    # A copy per leaf: leaves sharing one buffer could not be donated
    # ("Attempt to donate the same buffer twice").
    def make(leaf):
      return None if leaf is None else jnp.array(value, copy=True)

    return jax.tree.map(make, params, is_leaf=_validation.is_none)

  return TSoftState(
    weight_sum=per_leaf((1.0 - tau) / tau),
    sigma2=per_leaf(jnp.asarray(sigma2_init, _STAT_DTYPE)),
    rate=per_leaf(tau),
    skipped=per_leaf(jnp.zeros((), jnp.int32)),
    count=per_leaf(jnp.zeros((), jnp.int32)),
  )


def _rates(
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


def tsoft_incremental_update(
  online: chex.ArrayTree,
  target: chex.ArrayTree,
  state: TSoftState | PackedTSoftState,
  tau: chex.Numeric,
  nu: chex.Numeric,
  *,
  eps: chex.Numeric = 0.0,
  warm_start: chex.Numeric = True,
  return_diagnostics: bool = False,
) -> tuple[chex.ArrayTree, TSoftState] | tuple[chex.ArrayTree, TSoftState, LeafDiagnostics]:
  """One t-soft update of a target network (Alg. 1, l. 9-16).

  For every leaf i (a weight or a bias of a layer)::

    Delta^2_i = mean((theta_i - phi_i)^2)                       (eq. 9)
    w_i       = (nu + 1) / (nu + Delta^2_i / (sigma^2_i + eps)) (eq. 8)
    tau_i     = w_i / (W_i + w_i)                               (eq. 11)
    phi_i    <- (1 - tau_i) phi_i + tau_i theta_i               (eq. 11)
    sigma^2_i <- (1 - r_i) sigma^2_i + r_i Delta^2_i,
                 r_i = tau w_i nu/(nu+1)                        (eq. 12)
    W_i      <- (1 - tau) (W_i + w_i)                           (eq. 10)

  The paper's rule has no epsilon in the ratio (`eps=0`, the default): w_i =
  (nu + 1) / (nu + Delta^2_i / sigma^2_i). The MDRL code's epsilon in the ratio
  (`eps=1e-8`) is a floor under sigma^2_i: once a leaf's Delta^2_i is far below it,
  as at an actor-critic's step sizes, w_i is pinned at (nu + 1) / nu and t-soft is
  the soft update. `RULES` names the three variants (`**tsoft_jax.RULES["mdrl"]`).

  With the warm start (`warm_start=True`, the default) sigma^2_i starts from the
  leaf's first non-zero Delta^2_i, and r_i has a floor of 1 / (k_i + 1) over the
  k_i updates since then, so the target follows from the first update at any tau
  instead of freezing until sigma^2_i has grown to the leaf's scale (by a factor
  1 + tau nu per update, Alg. 1 taken literally: `warm_start=False`). A leaf that
  does not move (Delta^2_i = 0) keeps its W_i and sigma^2_i, and starts its
  warm start again when it moves. The guards keep 0/0, an underflowed sigma^2_i
  and Inf from producing a non-finite value or a leaf stuck for good.

  With `nu = inf` every w_i is 1 and tau_i = tau: the soft update
  (`optax.incremental_update`). With `tau = 1`, W_i = 0 and tau_i = 1: the
  hard update (a copy), for any `nu`.

  `online` and `target` may also be `PackedTree`s of one layout (with a
  `PackedTSoftState`): the same rule, computed by one reduction and one
  elementwise pass over the packed buffers.

  Examples:
    >>> import jax.numpy as jnp
    >>> import tsoft_jax
    >>> online = {"w": jnp.ones(4)}
    >>> target = {"w": jnp.zeros(4)}
    >>> state = tsoft_jax.init_tsoft_state(target, tau=0.5)
    >>> soft, _ = tsoft_jax.tsoft_incremental_update(
    ...     online, target, state, tau=0.5, nu=float("inf"))
    >>> soft["w"].tolist()
    [0.5, 0.5, 0.5, 0.5]
    >>> for step in range(1, 11):  # steps of 0.01: the target follows at about tau
    ...     online = {"w": online["w"] + 0.01}
    ...     target, state = tsoft_jax.tsoft_incremental_update(
    ...         online, target, state, tau=0.5, nu=1.0)
    >>> jump = {"w": online["w"] + 1.0}  # one step 100x the others
    >>> robust, _ = tsoft_jax.tsoft_incremental_update(jump, target, state, tau=0.5, nu=1.0)
    >>> bool(jnp.all(robust["w"] - target["w"] < 0.01))  # soft would move it by 0.5
    True

  Args:
    online: the online (main) parameters theta. Leaves may be of any float
      dtype, or None. Or a `PackedTree`.
    target: the target parameters phi, with the structure and shapes of
      `online`. Each new target leaf keeps the dtype of the old one. A
      `PackedTree` of the same layout when `online` is one.
    state: the `TSoftState` (a `PackedTSoftState` for packed trees) from
      `init_tsoft_state` or a previous call.
    tau: the default update rate, in (0, 1]. A Python float or a JAX scalar;
      it may be traced (under `jit` or `vmap`), and then it cannot be checked.
    nu: the degrees of freedom, > 0; `math.inf` gives the soft update. May be
      traced, and then it cannot be checked.
    eps: the epsilon in the ratio of eq. 8, >= 0: 0 is the paper's rule, 1e-8
      the MDRL code's. May be traced.
    warm_start: the sigma^2 warm start (True) or Alg. 1's initialisation, sigma^2
      from `init_tsoft_state`'s `sigma2_init` (False). May be traced (a bool or
      a number, non-zero for True), so one program can run both.
    return_diagnostics: also return the `LeafDiagnostics` (Delta^2_i and
      mean |theta_i - phi_i| before the update, and the tau_i applied):
      Delta^2_i is the update's own reduction, mean |theta_i - phi_i| a second
      one over the same inputs.

  Returns:
    `(new_target, new_state)`, or `(new_target, new_state, diagnostics)` with
    `return_diagnostics=True`. A leaf whose online value is not finite keeps
    its target and statistics, and its `skipped` count grows by one.

  Raises:
    ValueError: if the trees' structures or a leaf's shapes differ (for packed
      trees: their layouts or buffer shapes), or if a concrete `tau` is outside
      (0, 1], a concrete `nu` is not > 0 or a concrete `eps` is not >= 0.
    TypeError: if a leaf is not of a floating dtype, or only one of `online`
      and `target` is packed.

  References:
    Kobayashi & Ilboudo, "t-Soft Update of Target Network for Deep
    Reinforcement Learning", Neural Networks 136, 2021
    (https://arxiv.org/abs/2008.10861).
  """
  _validation.check_tau(tau)
  _validation.check_nu(nu)
  _validation.check_eps(eps)
  _validation.check_warm_start(warm_start)
  rule = _Rule(
    tau=jnp.asarray(tau, _STAT_DTYPE),
    inv_nu=1.0 / jnp.asarray(nu, _STAT_DTYPE),
    eps=jnp.asarray(eps, _STAT_DTYPE),
    warm=jnp.asarray(warm_start).astype(bool),
  )
  if isinstance(online, PackedTree) or isinstance(target, PackedTree):
    result = _packed_update(online, target, state, rule, return_diagnostics)
  else:
    result = _tree_update(online, target, state, rule, return_diagnostics)
  return result if return_diagnostics else result[:2]


class _Rule(NamedTuple):
  """The traced scalars of one update's rule."""

  tau: jax.Array
  inv_nu: jax.Array
  eps: jax.Array
  warm: jax.Array


def _leaf_rule(delta2, stats, rule: _Rule, updatable):
  """The per-leaf scalar algebra on stacked vectors; `updatable` masks leaves out.

  Returns the applied rates (0 where a leaf is skipped or masked), the new
  statistics and whether each leaf's Delta^2 was finite.
  """
  weight_sum, sigma2, old_rate, skipped, count = stats
  finite = jnp.isfinite(delta2)
  take = finite & updatable
  rate, sigma2_next, weight_sum_next, count_next = _rates(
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


def _tree_update(online, target, state, rule, with_diagnostics):
  if not isinstance(state, TSoftState):
    raise TypeError(f"a pytree update needs a TSoftState, got {type(state).__name__}")
  _validation.check_same_structure(online, target, "online", "target")
  for field, name in zip(state, TSoftState._fields, strict=True):
    _validation.check_same_structure(target, field, "target", f"state.{name}")

  paths = [p for p, _ in _validation.leaves_with_paths(target)]
  online_leaves = jax.tree.leaves(online, is_leaf=_validation.is_none)
  target_leaves, treedef = jax.tree.flatten(target, is_leaf=_validation.is_none)
  stat_leaves = [jax.tree.leaves(f, is_leaf=_validation.is_none) for f in state]
  for path, theta, phi in zip(paths, online_leaves, target_leaves, strict=True):
    _validation.check_leaf_pair(path, theta, phi)

  # None and zero-size leaves pass through with their statistics.
  active = [i for i, phi in enumerate(target_leaves) if phi is not None and jnp.size(phi) > 0]
  new_target = list(target_leaves)
  new_stats = [list(f) for f in stat_leaves]
  delta2_leaves = [None if phi is None else jnp.zeros((), _STAT_DTYPE) for phi in target_leaves]
  abs_leaves = list(delta2_leaves)
  rate_leaves = list(delta2_leaves)
  if active:
    thetas = [_compute_view(online_leaves[i], target_leaves[i]) for i in active]
    phis = [_compute_view(target_leaves[i], target_leaves[i]) for i in active]
    # The per-leaf scalar algebra runs on stacked vectors: one small fused
    # kernel for all leaves instead of a dozen scalar kernels per leaf.
    delta2 = jnp.stack(
      [jnp.mean(jnp.square(t - p)).astype(_STAT_DTYPE) for t, p in zip(thetas, phis, strict=True)]
    )
    stats = tuple(jnp.stack([jnp.asarray(f[i]) for i in active]) for f in stat_leaves)
    applied, updated_stats, take = _leaf_rule(delta2, stats, rule, jnp.ones(delta2.shape, bool))
    for k, i in enumerate(active):
      theta, phi = thetas[k], phis[k]
      r = applied[k].astype(phi.dtype)
      # The expression of optax.incremental_update, so nu = inf matches it to
      # rounding; the select masks theta's NaN/Inf on a skipped leaf and, under the
      # warm start, keeps an element that has not moved exactly (r theta + (1 - r)
      # theta can round off theta; without it, the formula of tsoft_jax 0.3 as it was).
      moved = take[k] & ((theta != phi) | ~rule.warm)
      blended = jnp.where(moved, r * theta + (1.0 - r) * phi, phi)
      new_target[i] = blended.astype(jnp.result_type(target_leaves[i]))
      for field, values in zip(new_stats, updated_stats, strict=True):
        field[i] = values[k]
      delta2_leaves[i] = delta2[k]
      rate_leaves[i] = applied[k]
      if with_diagnostics:
        abs_leaves[i] = jnp.mean(jnp.abs(theta - phi)).astype(_STAT_DTYPE)

  unflatten = lambda leaves: jax.tree.unflatten(treedef, leaves)
  diagnostics = None
  if with_diagnostics:
    diagnostics = LeafDiagnostics(
      unflatten(delta2_leaves), unflatten(abs_leaves), unflatten(rate_leaves)
    )
  return unflatten(new_target), TSoftState(*(unflatten(f) for f in new_stats)), diagnostics


def _packed_update(online, target, state, rule, with_diagnostics):
  if not (isinstance(online, PackedTree) and isinstance(target, PackedTree)):
    raise TypeError(
      "online and target must both be PackedTree or both be ordinary pytrees, got "
      f"{type(online).__name__} and {type(target).__name__}"
    )
  if online.layout != target.layout:
    raise ValueError("online and target are packed with different layouts")
  if not isinstance(state, PackedTSoftState):
    raise TypeError(
      f"a packed update needs a PackedTSoftState (init_tsoft_state(packed, tau)), "
      f"got {type(state).__name__}"
    )
  layout = target.layout
  n = layout.num_leaves
  for name, buf in (("online", online.buffer), ("target", target.buffer)):
    if jnp.shape(buf) != layout.shape:
      raise ValueError(
        f"{name} buffer has shape {jnp.shape(buf)}, the layout {layout.shape}; "
        "jax.vmap over leading (batch) axes"
      )
    _validation.check_float_leaf("(packed buffer)", name, buf)
  for name, field in zip(PackedTSoftState._fields, state, strict=True):
    if jnp.shape(field) != (n,):
      raise ValueError(
        f"state.{name} has shape {jnp.shape(field)}, expected ({n},) for this layout; "
        "jax.vmap over leading (batch) axes"
      )

  target_dtype = jnp.result_type(target.buffer)
  compute = jnp.promote_types(target_dtype, _STAT_DTYPE)
  theta = jnp.asarray(online.buffer).astype(compute)
  phi = jnp.asarray(target.buffer).astype(compute)
  sizes = np.asarray(layout.sizes, np.float64)
  row_leaf = layout.row_leaf()
  inv_size = jnp.asarray(1.0 / np.maximum(sizes, 1.0), compute)

  def leaf_means(elementwise):
    # One reduction over both buffers gives every row's sum (padding is zero in
    # both, so it adds nothing); a segment sum over the rows gives every leaf's.
    if not layout.rows:
      return jnp.zeros((n,), _STAT_DTYPE)
    row_sums = jnp.sum(elementwise(theta - phi), axis=1)
    leaf_sums = jax.ops.segment_sum(row_sums, row_leaf, n, indices_are_sorted=True)
    return (leaf_sums * inv_size).astype(_STAT_DTYPE)

  delta2 = leaf_means(jnp.square)
  # A second reduction over the same inputs, only when asked for (XLA:CPU does not
  # fuse two reductions into one pass; RESULTS.md measures it).
  mean_abs = leaf_means(jnp.abs) if with_diagnostics else None
  applied, new_stats, take = _leaf_rule(delta2, tuple(state), rule, jnp.asarray(sizes > 0))
  if layout.rows:
    r = applied.astype(compute)[row_leaf][:, None]
    keep = take[row_leaf][:, None]
    # As the pytree update: under the warm start an unmoved element stays exact.
    moved = keep & ((theta != phi) | ~rule.warm)
    blended = jnp.where(moved, r * theta + (1.0 - r) * phi, phi).astype(target_dtype)
  else:
    blended = target.buffer
  return (
    PackedTree(blended, layout),
    PackedTSoftState(*new_stats),
    LeafDiagnostics(delta2, mean_abs, applied) if with_diagnostics else None,
  )


def init_packed_tsoft_state(
  layout: PackedLayout, tau: chex.Numeric, *, sigma2_init: float = 1e-8
) -> PackedTSoftState:
  """`init_tsoft_state` for a packed tree: vectors over `layout`'s leaves."""
  _validation.check_tau(tau)
  tau = jnp.asarray(tau, _STAT_DTYPE)
  n = layout.num_leaves
  return PackedTSoftState(
    weight_sum=jnp.full((n,), (1.0 - tau) / tau, _STAT_DTYPE),
    sigma2=jnp.full((n,), sigma2_init, _STAT_DTYPE),
    rate=jnp.full((n,), tau, _STAT_DTYPE),
    skipped=jnp.zeros((n,), jnp.int32),
    count=jnp.zeros((n,), jnp.int32),
  )


def _compute_view(leaf: Any, target_leaf: Any) -> jax.Array:
  """`leaf` in the dtype the update is computed in: float32 or wider."""
  dtype = jnp.promote_types(jnp.result_type(target_leaf), _STAT_DTYPE)
  return jnp.asarray(leaf).astype(dtype)


def tsoft_periodic_update(
  online: chex.ArrayTree,
  target: chex.ArrayTree,
  state: TSoftState | PackedTSoftState,
  step: chex.Numeric,
  period: chex.Numeric,
  tau: chex.Numeric,
  nu: chex.Numeric,
  *,
  eps: chex.Numeric = 0.0,
  warm_start: chex.Numeric = True,
  return_diagnostics: bool = False,
) -> tuple[chex.ArrayTree, TSoftState] | tuple[chex.ArrayTree, TSoftState, LeafDiagnostics]:
  """The t-soft update applied every `period` steps (the interval n, Alg. 1 l. 8).

  Updates when `step % period == 0` and otherwise returns `target` and
  `state` unchanged, like `optax.periodic_update`. All of `step`, `period`,
  `tau` and `nu` may be traced; under `vmap` over `period` both branches run
  and the result is selected.

  Examples:
    >>> import jax.numpy as jnp
    >>> import tsoft_jax
    >>> online, target = {"w": jnp.ones(2)}, {"w": jnp.zeros(2)}
    >>> state = tsoft_jax.init_tsoft_state(target, tau=1.0)
    >>> kept, _ = tsoft_jax.tsoft_periodic_update(
    ...     online, target, state, step=1, period=3, tau=1.0, nu=float("inf"))
    >>> kept["w"].tolist()
    [0.0, 0.0]

  Args:
    online: the online parameters.
    target: the target parameters.
    state: the `TSoftState`.
    step: the number of online updates so far (an integer).
    period: update every `period` steps, >= 1.
    tau: the default update rate, in (0, 1].
    nu: the degrees of freedom, > 0 (inf: soft update).
    eps: the epsilon in eq. 8's ratio (0: the paper's rule; see
      `tsoft_incremental_update`).
    warm_start: the sigma^2 warm start (see `tsoft_incremental_update`).
    return_diagnostics: also return the `LeafDiagnostics` of `online` against
      `target`, measured on every step (also those that do not update); their
      `rate` is the tau_i applied, 0 on a step that does not update.

  Returns:
    `(new_target, new_state)`, or `(new_target, new_state, diagnostics)`.
    Works on `PackedTree`s as `tsoft_incremental_update` does.
  """
  _validation.check_period(period)

  def update():
    return tsoft_incremental_update(
      online,
      target,
      state,
      tau,
      nu,
      eps=eps,
      warm_start=warm_start,
      return_diagnostics=return_diagnostics,
    )

  def keep():
    if not return_diagnostics:
      return target, state
    # The update itself, for its measurements only (XLA drops the unused blend); nothing
    # is applied on this step.
    measured = update()[2]
    return target, state, measured._replace(rate=jax.tree.map(jnp.zeros_like, measured.rate))

  return jax.lax.cond(jnp.mod(step, period) == 0, update, keep)


def tsoft_statistics(state: TSoftState) -> dict[str, jax.Array]:
  """Mean / min / max over leaves of tau_i and sigma^2_i (the paper's Fig. 6).

  None leaves are not counted; a zero-size leaf keeps its initial statistics
  (rate tau). Works under `jit` and `vmap`, and on a state batched along a
  leading axis (the statistics are then per batch entry).

  Examples:
    >>> import jax.numpy as jnp
    >>> import tsoft_jax
    >>> state = tsoft_jax.init_tsoft_state({"w": jnp.zeros(3)}, tau=0.25)
    >>> float(tsoft_jax.tsoft_statistics(state)["rate_mean"])
    0.25

  Args:
    state: a `TSoftState` or a `PackedTSoftState`.

  Returns:
    A dict with `rate_mean`, `rate_min`, `rate_max`, `sigma2_mean`,
    `sigma2_min`, `sigma2_max` (float32 scalars) and `skipped` (the total of
    skipped leaf updates, int32).
  """
  if isinstance(state, PackedTSoftState):
    # Vectors over the packed leaves, possibly with leading batch axes.
    rates, sigma2 = jnp.moveaxis(state.rate, -1, 0), jnp.moveaxis(state.sigma2, -1, 0)
    skipped = jnp.moveaxis(state.skipped, -1, 0)
  else:
    rates = jnp.stack(jax.tree.leaves(state.rate))
    sigma2 = jnp.stack(jax.tree.leaves(state.sigma2))
    skipped = jnp.stack(jax.tree.leaves(state.skipped))
  return {
    "rate_mean": jnp.mean(rates, axis=0),
    "rate_min": jnp.min(rates, axis=0),
    "rate_max": jnp.max(rates, axis=0),
    "sigma2_mean": jnp.mean(sigma2, axis=0),
    "sigma2_min": jnp.min(sigma2, axis=0),
    "sigma2_max": jnp.max(sigma2, axis=0),
    "skipped": jnp.sum(skipped, axis=0),
  }
