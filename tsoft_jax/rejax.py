"""t-soft target networks for rejax's SAC, TD3, DQN and IQN (the optional extra `tsoft_jax[rejax]`).

rejax (https://github.com/keraJLi/rejax) updates every target network through one hook,
`TargetNetworkMixin.maybe_update_target_params`: Polyak averaging,
`phi <- polyak phi + (1 - polyak) theta`, every `target_update_freq` environment steps.
`TSoftSAC`, `TSoftTD3`, `TSoftDQN` and `TSoftIQN` are rejax's own agents with that step
replaced by the t-soft update (`tsoft_jax.tsoft_incremental_update`): the train state
carries a `TSoftState` beside each target (`critic_target_tsoft`, for TD3 also
`actor_target_tsoft`, for DQN and IQN `q_target_tsoft`), and everything else -- networks,
losses, replay, exploration, evaluation -- is rejax's.

DQN's (and IQN's) periodic hard copy is rejax's `polyak = 0` every `target_update_freq` steps:
tau = 1, where the t-soft update is the same copy for any `nu` (W_i = 0, tau_i = 1). A t-soft
DQN therefore takes a tau below 1 (`polyak > 0`), every step or every n steps.

The default rate is rejax's, tau = 1 - polyak, and the update runs when rejax's hook would
(the last step of `train_iteration` in every one of these agents). `nu`, `target_eps` and
`target_warm_start` are pytree fields, so they may be traced and vmapped like `polyak`:
one compiled program can run soft (`nu=inf`) and t-soft agents over seeds. With
`nu = inf` the agent is rejax's, number for number.

Examples:
  >>> import jax
  >>> from tsoft_jax import tsoft_statistics
  >>> from tsoft_jax.rejax import TSoftSAC
  >>> algo = TSoftSAC.create(env="Pendulum-v1", nu=1.0, polyak=0.995)
  >>> train_state = algo.init_state(jax.random.PRNGKey(0))
  >>> stats = tsoft_statistics(train_state.critic_target_tsoft)  # beside the critic target
  >>> round(float(stats["rate_mean"]), 6)  # tau_i start at tau = 1 - polyak
  0.005

  `algo.train(key)` is rejax's: `jax.jit(algo.train)(key)` trains, and vmapping it over
  `nu` and seeds runs soft and t-soft agents in one program (docs/usage.md, "In rejax's SAC,
  TD3 and DQN", whose blocks tests/test_rejax.py runs).

Needs rejax 0.1.3 with gymnax < 1 (gymnax 1.x's `step` returns one more value than
rejax 0.1.3's evaluation unpacks); `pip install "tsoft_jax[rejax]"` installs both.
"""

from __future__ import annotations

from typing import Any, ClassVar

import chex
import jax
import jax.numpy as jnp
from flax import struct
from rejax.algos.algorithm import register_init
from rejax.algos.dqn import DQN
from rejax.algos.iqn import IQN
from rejax.algos.mixins import TargetNetworkMixin
from rejax.algos.sac import SAC
from rejax.algos.td3 import TD3

from tsoft_jax._rule import RULES
from tsoft_jax._types import TSoftState
from tsoft_jax._update import init_tsoft_state, tsoft_incremental_update

__all__ = ["TSoftDQN", "TSoftIQN", "TSoftSAC", "TSoftTD3", "TSoftTargetMixin"]


class TSoftTargetMixin(TargetNetworkMixin):
  """rejax's target-network hook with the t-soft update (Alg. 1 of Kobayashi & Ilboudo, 2021).

  Put it before the rejax agent in the bases (`class TSoftSAC(TSoftTargetMixin, SAC)`) and
  name its targets in `TARGETS`.

  Attributes:
    nu: t-soft's degrees of freedom (eq. 8), > 0; inf is rejax's Polyak averaging. The
      paper's value is 1.
    target_eps: the epsilon in eq. 8's ratio (0: the paper's rule; `tsoft_jax.RULES`).
    target_warm_start: the sigma^2 warm start (the paper's rule) or Alg. 1's initialisation.
    polyak, target_update_freq: rejax's: tau = 1 - polyak, the interval in env steps.
    TARGETS: (online train state, target params) field names of the train state; the
      t-soft statistics of each target are kept in `<target without _params>_tsoft`.
  """

  nu: chex.Scalar = struct.field(pytree_node=True, default=1.0)
  target_eps: chex.Scalar = struct.field(pytree_node=True, default=RULES["paper"]["eps"])
  target_warm_start: chex.Scalar = struct.field(
    pytree_node=True, default=RULES["paper"]["warm_start"]
  )

  TARGETS: ClassVar[tuple[tuple[str, str], ...]] = ()

  @property
  def tau(self) -> chex.Numeric:
    """t-soft's default rate: rejax's 1 - polyak."""
    return 1.0 - self.polyak

  @staticmethod
  def tsoft_field(target_field: str) -> str:
    """The train-state field of a target's `TSoftState`: critic_target_params -> _tsoft."""
    return target_field.removesuffix("_params") + "_tsoft"

  # The name sorts after every rejax initialiser: rejax's init_state calls them in name
  # order, splitting its key once per call, so this one leaves rejax's keys as they were.
  @register_init
  def initialize_tsoft_states(self, rng: chex.PRNGKey) -> dict[str, TSoftState]:
    del rng
    params = jax.eval_shape(self.initialize_network_params, jax.random.PRNGKey(0))
    states = {}
    for _, target_field in self.TARGETS:
      zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), params[target_field])
      states[self.tsoft_field(target_field)] = init_tsoft_state(zeros, self.tau)
    return states

  def maybe_update_target_params(self, params, target_params, step, previous_step):
    # rejax's Polyak step is off: `train_iteration` runs the t-soft step in its place.
    del params, step, previous_step
    return target_params

  def train_iteration(self, ts: Any) -> Any:
    """rejax's iteration, then the t-soft update of every target where rejax updates."""
    previous_step = ts.global_step
    ts = super().train_iteration(ts)
    due = (ts.global_step // self.target_update_freq) > (previous_step // self.target_update_freq)
    replaced = {}
    for online_field, target_field in self.TARGETS:
      state_field = self.tsoft_field(target_field)
      online = getattr(ts, online_field).params
      target, state = getattr(ts, target_field), getattr(ts, state_field)

      def update(online=online, target=target, state=state):
        return tsoft_incremental_update(
          online,
          target,
          state,
          self.tau,
          self.nu,
          eps=self.target_eps,
          warm_start=self.target_warm_start,
        )

      tsoft_target, replaced[state_field] = jax.lax.cond(
        due, update, lambda target=target, state=state: (target, state)
      )
      # At nu = inf the t-soft update is Polyak averaging at tau = 1 - polyak; there the
      # target is rejax's own step, so that such an agent is rejax's to the bit (XLA rounds
      # tp * polyak + p * (1 - polyak) differently from the library's blend).
      polyak_target = TargetNetworkMixin.maybe_update_target_params(
        self, online, target, ts.global_step, previous_step
      )
      soft = jnp.isinf(jnp.asarray(self.nu))
      replaced[target_field] = jax.tree.map(
        lambda t, p, soft=soft: jnp.where(soft, p, t), tsoft_target, polyak_target
      )
    return ts.replace(**replaced)


class TSoftSAC(TSoftTargetMixin, SAC):
  """rejax's SAC with a t-soft target of its critics (`critic_target_tsoft`)."""

  TARGETS: ClassVar[tuple[tuple[str, str], ...]] = (("critic_ts", "critic_target_params"),)


class TSoftTD3(TSoftTargetMixin, TD3):
  """rejax's TD3 with t-soft targets of its critics and its actor."""

  TARGETS: ClassVar[tuple[tuple[str, str], ...]] = (
    ("critic_ts", "critic_target_params"),
    ("actor_ts", "actor_target_params"),
  )


class TSoftDQN(TSoftTargetMixin, DQN):
  """rejax's DQN (double DQN by default, `ddqn`) with a t-soft target of its Q-network."""

  TARGETS: ClassVar[tuple[tuple[str, str], ...]] = (("q_ts", "q_target_params"),)


class TSoftIQN(TSoftTargetMixin, IQN):
  """rejax's IQN (implicit quantile networks) with a t-soft target of its quantile network."""

  TARGETS: ClassVar[tuple[tuple[str, str], ...]] = (("q_ts", "q_target_params"),)
