"""The t-soft update of target networks (Kobayashi & Ilboudo, 2021).

A robust, Student-t replacement of Polyak averaging
(`optax.incremental_update`): each parameter leaf i of the target moves
towards the online network at its own rate tau_i, which shrinks when the
online leaf jumps far from the target (relative to the leaf's running
scale sigma_i) and grows when it stays close.
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp

from tsoft_jax import _rule, _tree, _validation
from tsoft_jax._packed import PackedTree, init_packed_tsoft_state, packed_update
from tsoft_jax._rule import STAT_DTYPE
from tsoft_jax._types import LeafDiagnostics, PackedTSoftState, TSoftState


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
  for path, leaf in _tree.leaves_with_paths(params):
    if leaf is not None:
      _validation.check_float_leaf(path, "params", leaf)
  tau = jnp.asarray(tau, STAT_DTYPE)

  def per_leaf(value):
    # A copy per leaf: leaves sharing one buffer could not be donated
    # ("Attempt to donate the same buffer twice").
    def make(leaf):
      return None if leaf is None else jnp.array(value, copy=True)

    return jax.tree.map(make, params, is_leaf=_tree.is_none)

  return TSoftState(
    weight_sum=per_leaf((1.0 - tau) / tau),
    sigma2=per_leaf(jnp.asarray(sigma2_init, STAT_DTYPE)),
    rate=per_leaf(tau),
    skipped=per_leaf(jnp.zeros((), jnp.int32)),
    count=per_leaf(jnp.zeros((), jnp.int32)),
  )


def tsoft_incremental_update(
  online: chex.ArrayTree,
  target: chex.ArrayTree,
  state: TSoftState | PackedTSoftState,
  tau: chex.Numeric,
  nu: chex.Numeric,
  *,
  eps: chex.Numeric = 0.0,
  warm_start: chex.Numeric = True,
) -> tuple[chex.ArrayTree, TSoftState | PackedTSoftState]:
  """One t-soft update of a target network (Alg. 1, l. 9-16).

  For every leaf i (a weight or a bias of a layer):

  ```text
  Delta^2_i = mean((theta_i - phi_i)^2)                       (eq. 9)
  w_i       = (nu + 1) / (nu + Delta^2_i / (sigma^2_i + eps)) (eq. 8)
  tau_i     = w_i / (W_i + w_i)                               (eq. 11)
  phi_i    <- (1 - tau_i) phi_i + tau_i theta_i               (eq. 11)
  sigma^2_i <- (1 - r_i) sigma^2_i + r_i Delta^2_i,
               r_i = tau w_i nu/(nu+1)                        (eq. 12)
  W_i      <- (1 - tau) (W_i + w_i)                           (eq. 10)
  ```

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

  It always returns `(new_target, new_state)`, as `optax.incremental_update` returns
  one tree; `tsoft_incremental_update_with_diagnostics` is the same update that also
  returns what it measured (tsoft_jax 0.4's `return_diagnostics=True`).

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

  Returns:
    `(new_target, new_state)`. A leaf whose online value is not finite keeps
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
  return _update(online, target, state, tau, nu, eps, warm_start, with_diagnostics=False)[:2]


def tsoft_incremental_update_with_diagnostics(
  online: chex.ArrayTree,
  target: chex.ArrayTree,
  state: TSoftState | PackedTSoftState,
  tau: chex.Numeric,
  nu: chex.Numeric,
  *,
  eps: chex.Numeric = 0.0,
  warm_start: chex.Numeric = True,
) -> tuple[chex.ArrayTree, TSoftState | PackedTSoftState, LeafDiagnostics]:
  """`tsoft_incremental_update`, which also returns what it measured.

  Examples:
    >>> import jax.numpy as jnp
    >>> import tsoft_jax
    >>> online, target = {"w": jnp.ones(4)}, {"w": jnp.zeros(4)}
    >>> state = tsoft_jax.init_tsoft_state(target, tau=0.5)
    >>> _, _, measured = tsoft_jax.tsoft_incremental_update_with_diagnostics(
    ...     online, target, state, tau=0.5, nu=float("inf"))
    >>> float(measured.delta2["w"]), float(measured.rate["w"])
    (1.0, 0.5)

  Its arguments (`online`, `target`, `state`, `tau`, `nu`, `eps`, `warm_start`) are
  those of `tsoft_incremental_update`.

  Returns:
    `(new_target, new_state, diagnostics)`: the first two are those of
    `tsoft_incremental_update` on the same inputs, bit for bit; `diagnostics` is a
    `LeafDiagnostics` (Delta^2_i and mean |theta_i - phi_i| before the update, the
    tau_i applied). Delta^2_i is the update's own reduction, mean |theta_i - phi_i| a
    second one over the same inputs.
  """
  return _update(online, target, state, tau, nu, eps, warm_start, with_diagnostics=True)


def _update(online, target, state, tau, nu, eps, warm_start, *, with_diagnostics):
  _validation.check_tau(tau)
  _validation.check_nu(nu)
  _validation.check_eps(eps)
  _validation.check_warm_start(warm_start)
  rule = _rule.make_rule(tau, nu, eps, warm_start)
  if isinstance(online, PackedTree) or isinstance(target, PackedTree):
    return packed_update(online, target, state, rule, with_diagnostics)
  return _tree_update(online, target, state, rule, with_diagnostics)


def _tree_update(online, target, state, rule, with_diagnostics):
  if not isinstance(state, TSoftState):
    raise TypeError(f"a pytree update needs a TSoftState, got {type(state).__name__}")
  _validation.check_same_structure(online, target, "online", "target")
  for field, name in zip(state, TSoftState._fields, strict=True):
    _validation.check_same_structure(target, field, "target", f"state.{name}")

  paths = [p for p, _ in _tree.leaves_with_paths(target)]
  online_leaves = jax.tree.leaves(online, is_leaf=_tree.is_none)
  target_leaves, treedef = jax.tree.flatten(target, is_leaf=_tree.is_none)
  stat_leaves = [jax.tree.leaves(f, is_leaf=_tree.is_none) for f in state]
  for path, theta, phi in zip(paths, online_leaves, target_leaves, strict=True):
    _validation.check_leaf_pair(path, theta, phi)

  # None and zero-size leaves pass through with their statistics.
  active = [i for i, phi in enumerate(target_leaves) if phi is not None and jnp.size(phi) > 0]
  new_target = list(target_leaves)
  new_stats = [list(f) for f in stat_leaves]
  delta2_leaves = [None if phi is None else jnp.zeros((), STAT_DTYPE) for phi in target_leaves]
  abs_leaves = list(delta2_leaves)
  rate_leaves = list(delta2_leaves)
  if active:
    thetas = [_compute_view(online_leaves[i], target_leaves[i]) for i in active]
    phis = [_compute_view(target_leaves[i], target_leaves[i]) for i in active]
    # The per-leaf scalar algebra runs on stacked vectors: one small fused
    # kernel for all leaves instead of a dozen scalar kernels per leaf.
    delta2 = jnp.stack(
      [jnp.mean(jnp.square(t - p)).astype(STAT_DTYPE) for t, p in zip(thetas, phis, strict=True)]
    )
    stats = tuple(jnp.stack([jnp.asarray(f[i]) for i in active]) for f in stat_leaves)
    applied, updated_stats, take = _rule.leaf_rule(
      delta2, stats, rule, jnp.ones(delta2.shape, bool)
    )
    for k, i in enumerate(active):
      theta, phi = thetas[k], phis[k]
      dtype = jnp.result_type(target_leaves[i])
      new_target[i] = _rule.blend(theta, phi, applied[k], take[k], rule, dtype)
      for field, values in zip(new_stats, updated_stats, strict=True):
        field[i] = values[k]
      delta2_leaves[i] = delta2[k]
      rate_leaves[i] = applied[k]
      if with_diagnostics:
        abs_leaves[i] = jnp.mean(jnp.abs(theta - phi)).astype(STAT_DTYPE)

  unflatten = lambda leaves: jax.tree.unflatten(treedef, leaves)
  diagnostics = None
  if with_diagnostics:
    diagnostics = LeafDiagnostics(
      unflatten(delta2_leaves), unflatten(abs_leaves), unflatten(rate_leaves)
    )
  return unflatten(new_target), TSoftState(*(unflatten(f) for f in new_stats)), diagnostics


def _compute_view(leaf: Any, target_leaf: Any) -> jax.Array:
  """`leaf` in the dtype the update is computed in: float32 or wider."""
  dtype = jnp.promote_types(jnp.result_type(target_leaf), STAT_DTYPE)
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
) -> tuple[chex.ArrayTree, TSoftState | PackedTSoftState]:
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

  Returns:
    `(new_target, new_state)`. Works on `PackedTree`s as `tsoft_incremental_update`
    does; `tsoft_periodic_update_with_diagnostics` also returns the measurements.
  """
  args = (online, target, state, step, period, tau, nu, eps, warm_start)
  return _periodic(*args, with_diagnostics=False)


def tsoft_periodic_update_with_diagnostics(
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
) -> tuple[chex.ArrayTree, TSoftState | PackedTSoftState, LeafDiagnostics]:
  """`tsoft_periodic_update`, which also returns what it measured.

  Its arguments (`online`, `target`, `state`, `step`, `period`, `tau`, `nu`, `eps`,
  `warm_start`) are those of `tsoft_periodic_update`.

  Returns:
    `(new_target, new_state, diagnostics)`: the `LeafDiagnostics` of `online`
    against `target` are measured on every step (also those that do not update);
    their `rate` is the tau_i applied, 0 on a step that does not update.
  """
  args = (online, target, state, step, period, tau, nu, eps, warm_start)
  return _periodic(*args, with_diagnostics=True)


def _periodic(online, target, state, step, period, tau, nu, eps, warm_start, *, with_diagnostics):
  _validation.check_period(period)

  def update():
    result = _update(
      online, target, state, tau, nu, eps, warm_start, with_diagnostics=with_diagnostics
    )
    return result if with_diagnostics else result[:2]

  def keep():
    if not with_diagnostics:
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
