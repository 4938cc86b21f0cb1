"""The paper's online actor-critic: one transition, one update (SPEC §4).

`init_agent` builds one agent's state; `agent_step` runs one online step on one
transition: act with the target policy, learn from the result, update both target
networks through `tsoft_jax`. Both are pure and written for a single agent, so a study
vmaps them over agents (methods x seeds).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

import tsoft_jax
from experiments import distributions, traces
from experiments.config import AgentConfig, NetworkConfig, OptimizerConfig
from experiments.networks import PolicyNetwork, ValueNetwork
from experiments.optim import tlaprop


@struct.dataclass
class AgentState:
  """Everything one agent carries from step to step.

  Attributes:
    params: the online networks, {"value": theta, "policy": eta}.
    target: the target networks, {"value": phi, "policy": zeta}.
    tsoft: the t-soft statistics of `target` (one `TSoftState` over both networks).
    opt_state: TLaProp's state over `params`.
    traces: the eligibility traces over `params` and the divergence accumulator S.
    updates: how many online updates were made (drives the target-update interval n).
  """

  params: Any
  target: Any
  tsoft: tsoft_jax.TSoftState
  opt_state: Any
  traces: traces.TraceState
  updates: jax.Array


class Networks(NamedTuple):
  """The two Flax modules; static, shared by all agents."""

  value: ValueNetwork
  policy: PolicyNetwork


def make_networks(action_size: int, config: NetworkConfig) -> Networks:
  return Networks(ValueNetwork(config), PolicyNetwork(action_size, config))


def make_optimizer(config: OptimizerConfig) -> optax.GradientTransformation:
  return tlaprop(
    learning_rate=config.learning_rate,
    b1=config.b1,
    b2=config.b2,
    eps=config.eps,
    k_dof=config.k_dof,
    amsgrad_decay=config.amsgrad_decay,
  )


def init_agent(
  key: jax.Array,
  networks: Networks,
  optimizer: optax.GradientTransformation,
  observation_size: int,
  tau: jax.Array,
) -> AgentState:
  """Fresh networks from `key`, targets equal to them (Alg. 1 l. 2), zero traces."""
  key_value, key_policy = jax.random.split(key)
  obs = jnp.zeros((observation_size,))
  params = {
    "value": networks.value.init(key_value, obs)["params"],
    "policy": networks.policy.init(key_policy, obs)["params"],
  }
  return AgentState(
    params=params,
    target=params,
    tsoft=tsoft_jax.init_tsoft_state(params, tau),
    opt_state=optimizer.init(params),
    traces=traces.init_traces(params),
    updates=jnp.zeros((), jnp.int32),
  )


class Transition(NamedTuple):
  """One environment step as the learner sees it."""

  obs: jax.Array  # s_t
  action: jax.Array  # a_t, unbounded (before the sigmoid map)
  reward: jax.Array  # r_t
  next_obs: jax.Array  # s_{t+1}: the true next observation, also at truncation
  terminated: jax.Array  # 1.0 for a real termination (no bootstrap)
  episode_end: jax.Array  # 1.0 if the episode ended (terminated or truncated)


class StepInfo(NamedTuple):
  """Per-step diagnostics."""

  td_error: jax.Array  # the regularised delta
  trace_decay: jax.Array  # d_t
  divergence: jax.Array  # mean|theta - phi| + mean|eta - zeta| after the update
  value_rate: dict  # tsoft_statistics of the value target
  policy_rate: dict  # tsoft_statistics of the policy target


def act(networks: Networks, state: AgentState, obs: jax.Array, key: jax.Array) -> jax.Array:
  """Samples an (unbounded) action from the target policy zeta (paper, appendix A)."""
  dist = networks.policy.apply({"params": state.target["policy"]}, obs)
  return distributions.sample(key, dist)


def act_deterministic(networks: Networks, params: Any, obs: jax.Array) -> jax.Array:
  """The test policy: the location mu of the main policy eta."""
  return networks.policy.apply({"params": params["policy"]}, obs).loc


def importance_weights(
  td_error: jax.Array, ratio: jax.Array, epsilon: jax.Array, regularizer: str
) -> tuple[jax.Array, jax.Array]:
  """The critic and policy weights w_V, w_pi (SPEC §4.4), treated as constants.

  w_V is the signed clip of the authors' code; w_pi is PPO-RPE's (a reconstruction,
  "ppo-rpe") or the same signed clip ("signed-clip").
  """
  sign = jnp.where(td_error >= 0, 1.0, -1.0)  # sign(0) is irrelevant: all is times delta
  w_value = sign * jnp.minimum(sign * ratio, sign * jnp.clip(ratio, 1 - epsilon, 1 + epsilon))
  if regularizer == "signed-clip":
    w_policy = w_value
  else:
    relative = 2.0 * ratio / (1.0 + ratio)
    gain = (relative - 1.0) * (3.0 - relative) / (sign * epsilon * (2.0 - sign * epsilon))
    w_policy = ratio * (1.0 - gain)
  return jax.lax.stop_gradient(w_value), jax.lax.stop_gradient(w_policy)


def _mean_abs_difference(a: Any, b: Any) -> jax.Array:
  total = sum(
    jnp.sum(jnp.abs(x - y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
  )
  return total / sum(x.size for x in jax.tree.leaves(a))


def agent_step(
  networks: Networks,
  optimizer: optax.GradientTransformation,
  agent: AgentConfig,
  method: tsoft_jax.TargetUpdateConfig,
  state: AgentState,
  transition: Transition,
  learning: jax.Array | None = None,
) -> tuple[AgentState, StepInfo]:
  """One online update on one transition (SPEC §4, steps 1-10).

  Args:
    networks: the value and policy modules.
    optimizer: TLaProp (or any optax transformation) over {"value", "policy"}.
    agent: the hyper-parameters; floats may be traced.
    method: the target update (n, tau, nu); may be traced.
    state: the agent before the step.
    transition: s_t, a_t (sampled from the target policy), r_t, s_{t+1} and flags.
    learning: optional boolean scalar; where false, the networks and their targets are
      left unchanged (an agent that finished its budget). The select sits right after
      each update, where XLA can fuse it into the update's own kernel.

  Returns:
    The agent after the step (traces reset if the episode ended) and diagnostics.
  """
  gamma = agent.gamma
  value_apply = lambda p, s: networks.value.apply({"params": p}, s)
  policy_apply = lambda p, s: networks.policy.apply({"params": p}, s)
  obs, action = transition.obs, transition.action

  # 1. TD error with the target value net; bootstrap unless the episode really terminated.
  value, value_grad = jax.value_and_grad(value_apply)(state.params["value"], obs)
  target_values = value_apply(state.target["value"], jnp.stack([obs, transition.next_obs]))
  target_value_now, next_value = target_values[0], target_values[1]
  td0 = (1 - gamma) * transition.reward + gamma * (1 - transition.terminated) * next_value - value

  # 2. Regularised TD error: |delta| (TD regularisation) and entropy folded into the reward.
  def log_prob_fn(p):
    dist = policy_apply(p, obs)
    return distributions.log_prob(dist, action), dist

  (log_prob, dist), log_prob_grad = jax.value_and_grad(log_prob_fn, has_aux=True)(
    state.params["policy"]
  )
  td = td0 - agent.beta_td * jnp.abs(td0) - (1 - gamma) * agent.beta_de * log_prob
  td = jax.lax.stop_gradient(td)

  # 3.-4. Importance ratio to the baseline (target) policy, and the weights.
  target_dist = policy_apply(state.target["policy"], obs)
  ratio = jnp.exp(log_prob - distributions.log_prob(target_dist, action))
  w_value, w_policy = importance_weights(td, ratio, agent.ppo_epsilon, agent.policy_regularizer)

  # 5. The delta-free gradient g; the step's loss gradient is delta * g.
  grads = {
    "value": jax.tree.map(lambda g: -w_value * g, value_grad),
    "policy": jax.tree.map(lambda g: -w_policy * g, log_prob_grad),
  }

  # 6. Adaptive decay from the divergence to the targets ("past" networks).
  divergence = traces.trace_divergence(distributions.kl(dist, target_dist), value, target_value_now)

  # 7. Two time-scale traces; 10. (in the same pass) if the episode ends here, the state
  # carried to the next step, which starts a new episode, has e = r = 0 and S = 0.
  trace_state, replacing, decay = traces.update_traces(
    state.traces,
    grads,
    jax.lax.stop_gradient(divergence),
    gamma=gamma,
    lambda1=agent.lambda1,
    lambda2=agent.lambda2,
    kappa=agent.kappa,
    reset=transition.episode_end > 0,
  )

  # 8. delta * r (the replacing trace) to the optimizer.
  step_grads = jax.tree.map(lambda r: td * r, replacing)
  updates, opt_state = optimizer.update(step_grads, state.opt_state, state.params)
  params = optax.apply_updates(state.params, updates)
  if learning is not None:
    params = jax.tree.map(lambda new, old: jnp.where(learning, new, old), params, state.params)

  # 9. Both targets follow through tsoft_jax with the method's (n, tau, nu).
  n_updates = state.updates + 1
  target, tsoft = tsoft_jax.tsoft_periodic_update(
    params, state.target, state.tsoft, n_updates, method.period, method.tau, method.nu
  )
  if learning is not None:
    target = jax.tree.map(lambda new, old: jnp.where(learning, new, old), target, state.target)
    tsoft = jax.tree.map(lambda new, old: jnp.where(learning, new, old), tsoft, state.tsoft)
    n_updates = jnp.where(learning, n_updates, state.updates)

  new_state = AgentState(
    params=params,
    target=target,
    tsoft=tsoft,
    opt_state=opt_state,
    traces=trace_state,
    updates=n_updates,
  )
  info = StepInfo(
    td_error=td,
    trace_decay=decay,
    divergence=_mean_abs_difference(params["value"], target["value"])
    + _mean_abs_difference(params["policy"], target["policy"]),
    value_rate=tsoft_jax.tsoft_statistics(_sub(tsoft, "value")),
    policy_rate=tsoft_jax.tsoft_statistics(_sub(tsoft, "policy")),
  )
  return new_state, info


def _sub(tsoft: tsoft_jax.TSoftState, network: str) -> tsoft_jax.TSoftState:
  """The t-soft statistics of one of the two networks."""
  return tsoft_jax.TSoftState(*(field[network] for field in tsoft))
