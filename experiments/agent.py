"""The paper's online actor-critic: one transition, one update (docs/algorithm.md).

`init_agent` builds one agent's state; `look_ahead` evaluates the target networks at the
next state before the update (the baseline and the next action, carried to the next step
as the authors' loop does); `agent_step` runs one online step on one transition and
updates both target networks through `tsoft_jax`. All are pure and written for a single
agent, so a study vmaps them over agents (methods x seeds).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

import tsoft_jax
from experiments import distributions, traces
from experiments.config import (
  AgentConfig,
  AgentSpec,
  NetworkConfig,
  OptimizerConfig,
  TargetNetworks,
)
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
  """TLaProp with `config`'s (possibly traced) settings: the one place the optimiser is built."""
  return tlaprop(
    learning_rate=config.learning_rate,
    b1=config.b1,
    b2=config.b2,
    eps=config.eps,
    k_dof=config.k_dof,
    amsgrad_decay=config.amsgrad_decay,
  )


def init_agent(
  key: jax.Array, networks: Networks, spec: AgentSpec, observation_size: int
) -> AgentState:
  """Fresh networks from `key`, targets equal to them (Alg. 1 l. 2), zero traces.

  The t-soft statistics start at the spec's tau, the optimiser's state is TLaProp's under
  the spec's optimiser settings (`make_optimizer`).
  """
  key_value, key_policy = jax.random.split(key)
  obs = jnp.zeros((observation_size,))
  params = {
    "value": networks.value.init(key_value, obs)["params"],
    "policy": networks.policy.init(key_policy, obs)["params"],
  }
  return AgentState(
    params=params,
    target=params,
    tsoft=tsoft_jax.init_tsoft_state(params, spec.method.tau),
    opt_state=make_optimizer(spec.optimizer).init(params),
    traces=traces.init_traces(params),
    updates=jnp.zeros((), jnp.int32),
  )


class Transition(NamedTuple):
  """One environment step as the learner sees it."""

  obs: jax.Array  # s_t
  action: jax.Array  # a_t, unbounded (before the sigmoid map)
  reward: jax.Array  # r_t
  next_value: jax.Array  # V_phi(s_{t+1}) at the true next state, before step t's update
  terminated: jax.Array  # 1.0 for a real termination (no bootstrap)
  episode_end: jax.Array  # 1.0 if the episode ended (terminated or truncated)


class Baseline(NamedTuple):
  """The target networks' outputs at the state an action is taken in (the "past" networks).

  Computed when the state is first seen, *before* the update of the step that produced it,
  and carried to the next step (the authors' timing; docs/algorithm.md, "Timing"). So with
  `none` (the target copies the online net after every update) the baseline is the network
  of the previous update, never the one being updated.
  """

  policy: distributions.StudentTParams  # pi_zeta(.|s)
  value: jax.Array  # V_phi(s)


class Lookahead(NamedTuple):
  """What step t computes at s_{t+1} with the targets before its own update."""

  next_value: jax.Array  # V_phi at the true next state (the bootstrap of step t)
  baseline: Baseline  # at the state the next action is taken in (a new episode's first)
  action: jax.Array  # a_{t+1} ~ pi_zeta(.|that state)


class StepInfo(NamedTuple):
  """Per-step diagnostics."""

  td_error: jax.Array  # the regularised delta
  ratio: jax.Array  # rho = pi_eta(a|s) / pi_zeta(a|s), zeta the carried baseline
  trace_decay: jax.Array  # d_t
  divergence: jax.Array  # mean|theta - phi| + mean|eta - zeta| after the update
  value_rate: dict  # tsoft_statistics of the value target
  policy_rate: dict  # tsoft_statistics of the policy target


def baseline(networks: Networks, target: Any, obs: jax.Array) -> Baseline:
  """The target networks' outputs at `obs`."""
  return Baseline(
    policy=networks.policy.apply({"params": target["policy"]}, obs),
    value=networks.value.apply({"params": target["value"]}, obs),
  )


def look_ahead(
  networks: Networks, target: Any, final_obs: jax.Array, obs: jax.Array, key: jax.Array
) -> Lookahead:
  """The target outputs at s_{t+1} before step t's update, and the next action.

  `final_obs` is the true next observation (the bootstrap); `obs` the one the next action
  is taken in: the same state, or the new episode's first after an episode end. The value
  net runs once on both (a batch of 2), the policy once.
  """
  values = networks.value.apply({"params": target["value"]}, jnp.stack([final_obs, obs]))
  dist = networks.policy.apply({"params": target["policy"]}, obs)
  return Lookahead(
    next_value=values[0],
    baseline=Baseline(policy=dist, value=values[1]),
    action=distributions.sample(key, dist),
  )


def importance_weights(
  td_error: jax.Array, ratio: jax.Array, epsilon: jax.Array, regularizer: str
) -> tuple[jax.Array, jax.Array]:
  """The critic and policy weights w_V, w_pi (docs/algorithm.md §4.4), treated as constants.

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


def _tree_mean(leaf_means: Any, tree: Any) -> jax.Array:
  """The mean over every element of `tree`, from per-leaf means."""
  sizes = [x.size for x in jax.tree.leaves(tree)]
  total = sum(m * n for m, n in zip(jax.tree.leaves(leaf_means), sizes, strict=True))
  return total / sum(sizes)


class Gradients(NamedTuple):
  """What the first half of a step (`online_gradients`) hands to the second (`learn`).

  The raw gradients and the per-agent scalars that scale them: `learn` reads nothing else
  of the networks' forward passes, so the halves can be run, replaced or timed apart.
  """

  value_grad: Any  # dV_theta(s)/dtheta
  log_prob_grad: Any  # d log pi_eta(a|s)/deta
  w_value: jax.Array  # the critic's importance weight (a constant)
  w_policy: jax.Array  # the policy's importance weight (a constant)
  td_error: jax.Array  # the regularised delta
  ratio: jax.Array  # rho = pi_eta(a|s) / pi_zeta(a|s)
  divergence: jax.Array  # D_t, the trace divergence to the targets


def online_gradients(
  networks: Networks,
  agent: AgentConfig,
  state: AgentState,
  transition: Transition,
  baseline: Baseline,
) -> Gradients:
  """Steps 1-6 of an online update: TD error, weights, gradients, trace divergence.

  Args: as `agent_step`.
  """
  gamma = agent.gamma
  value_apply = lambda p, s: networks.value.apply({"params": p}, s)
  policy_apply = lambda p, s: networks.policy.apply({"params": p}, s)
  obs, action = transition.obs, transition.action

  # 1. TD error with the target value net; bootstrap unless the episode really terminated.
  value, value_grad = jax.value_and_grad(value_apply)(state.params["value"], obs)
  next_value = transition.next_value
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
  target_dist = baseline.policy
  ratio = jnp.exp(log_prob - distributions.log_prob(target_dist, action))
  w_value, w_policy = importance_weights(td, ratio, agent.ppo_epsilon, agent.policy_regularizer)

  # 6. The divergence to the targets ("past" networks) that drives the traces' decay.
  divergence = traces.trace_divergence(distributions.kl(dist, target_dist), value, baseline.value)
  return Gradients(
    value_grad=value_grad,
    log_prob_grad=log_prob_grad,
    w_value=w_value,
    w_policy=w_policy,
    td_error=td,
    ratio=jax.lax.stop_gradient(ratio),
    divergence=jax.lax.stop_gradient(divergence),
  )


def _frozen(learning: jax.Array | None, new: Any, old: Any) -> Any:
  """`new` where the agent learns, `old` where it has finished (or `new` if no mask).

  The select sits right after each update, where XLA can fuse it into the update's kernel.
  """
  if learning is None:
    return new
  return jax.tree.map(lambda a, b: jnp.where(learning, a, b), new, old)


def optimiser_step(
  spec: AgentSpec,
  state: AgentState,
  gradients: Gradients,
  episode_end: jax.Array,
  learning: jax.Array | None = None,
) -> tuple[Any, Any, traces.TraceState, jax.Array]:
  """Steps 5, 7, 8 and 10: the traces, then TLaProp on delta * r.

  Returns:
    The new online parameters (kept where `learning` is false), TLaProp's state, the
    traces (reset if the episode ended here) and the trace decay d_t.
  """
  agent = spec.agent
  # 5. The delta-free gradient g; the step's loss gradient is delta * g.
  grads = {
    "value": jax.tree.map(lambda g: -gradients.w_value * g, gradients.value_grad),
    "policy": jax.tree.map(lambda g: -gradients.w_policy * g, gradients.log_prob_grad),
  }

  # 7. Two time-scale traces; 10. (in the same pass) if the episode ends here, the state
  # carried to the next step, which starts a new episode, has e = r = 0 and S = 0.
  trace_state, replacing, decay = traces.update_traces(
    state.traces,
    grads,
    gradients.divergence,
    gamma=agent.gamma,
    lambda1=agent.lambda1,
    lambda2=agent.lambda2,
    kappa=agent.kappa,
    reset=episode_end > 0,
  )

  # 8. delta * r (the replacing trace) to the optimizer.
  td = gradients.td_error
  step_grads = jax.tree.map(lambda r: td * r, replacing)
  updates, opt_state = make_optimizer(spec.optimizer).update(
    step_grads, state.opt_state, state.params
  )
  params = _frozen(learning, optax.apply_updates(state.params, updates), state.params)
  return params, opt_state, trace_state, decay


def update_targets(
  method: tsoft_jax.TargetUpdateConfig,
  targets: TargetNetworks | None,
  params: Any,
  state: AgentState,
  learning: jax.Array | None = None,
) -> tuple[Any, tsoft_jax.TSoftState, jax.Array, Any]:
  """Step 9: both targets follow `params` through tsoft_jax, with the method's rule.

  Args:
    method: (n, tau, nu, eps, warm start); may be traced.
    targets: which networks have a target network; one without takes its online
      parameters as its target (as "none"). None: both have one.
    params: the online parameters after this step's optimiser update.
    state: the agent before the step (its targets, t-soft statistics and update count).
    learning: optional; where false, the targets, statistics and count stay.

  Returns:
    The new targets, their t-soft statistics, the update count, and per leaf the mean
    |theta - phi| after the update (0 for a network without a target).
  """
  n_updates = state.updates + 1
  target, tsoft, measured = tsoft_jax.tsoft_periodic_update_with_diagnostics(
    params,
    state.target,
    state.tsoft,
    n_updates,
    method.period,
    method.tau,
    method.nu,
    eps=method.eps,
    warm_start=method.warm_start,
  )
  # The divergence after the update, from the update's diagnostics (on its inputs): per leaf,
  # theta - phi' = (1 - tau_i)(theta - phi), with the tau_i applied (0 on a step that does
  # not update). (Reading phi' again would be another pass, and makes XLA copy phi.)
  after = jax.tree.map(lambda mad, rate: mad * (1.0 - rate), measured.mean_abs_diff, measured.rate)
  if targets is not None:
    has = {net: getattr(targets, net) > 0 for net in target}
    target = {
      net: jax.tree.map(lambda t, p, h=has[net]: jnp.where(h, t, p), target[net], params[net])
      for net in target
    }
    after = {
      net: jax.tree.map(lambda a, h=has[net]: jnp.where(h, a, 0.0), after[net]) for net in after
    }
  target = _frozen(learning, target, state.target)
  tsoft = _frozen(learning, tsoft, state.tsoft)
  n_updates = n_updates if learning is None else jnp.where(learning, n_updates, state.updates)
  return target, tsoft, n_updates, after


def learn(
  spec: AgentSpec,
  state: AgentState,
  gradients: Gradients,
  episode_end: jax.Array,
  learning: jax.Array | None = None,
) -> tuple[AgentState, StepInfo]:
  """Steps 5 and 7-10 of an online update: `optimiser_step`, then `update_targets`.

  Args:
    spec, state, learning: as `agent_step`.
    gradients: `online_gradients` of this step.
    episode_end: 1.0 if the episode ended with this step (the traces are reset).
  """
  params, opt_state, trace_state, decay = optimiser_step(
    spec, state, gradients, episode_end, learning
  )
  target, tsoft, n_updates, after = update_targets(
    spec.method, spec.targets, params, state, learning
  )
  new_state = AgentState(
    params=params,
    target=target,
    tsoft=tsoft,
    opt_state=opt_state,
    traces=trace_state,
    updates=n_updates,
  )
  info = StepInfo(
    td_error=gradients.td_error,
    ratio=gradients.ratio,
    trace_decay=decay,
    divergence=_tree_mean(after["value"], params["value"])
    + _tree_mean(after["policy"], params["policy"]),
    value_rate=tsoft_jax.tsoft_statistics(_sub(tsoft, "value")),
    policy_rate=tsoft_jax.tsoft_statistics(_sub(tsoft, "policy")),
  )
  return new_state, info


def agent_step(
  networks: Networks,
  spec: AgentSpec,
  state: AgentState,
  transition: Transition,
  baseline: Baseline,
  learning: jax.Array | None = None,
) -> tuple[AgentState, StepInfo]:
  """One online update on one transition (docs/algorithm.md, steps 1-10).

  `learn(spec, online_gradients(...), ...)`: the two halves in one function, for one agent.

  Args:
    networks: the value and policy modules.
    spec: the agent's `AgentSpec`: its hyper-parameters (`agent`), TLaProp's settings
      (`optimizer`), the target update with its rule (`method`) and which networks have a
      target (`targets`); every float may be traced.
    state: the agent before the step.
    transition: s_t, a_t (sampled from the target policy), r_t, the bootstrap value at
      s_{t+1} (from `look_ahead`) and flags.
    baseline: the target outputs at s_t, carried from the previous step's `look_ahead`
      (`baseline(networks, target, s_0)` at the first state of the run).
    learning: optional boolean scalar; where false, the networks and their targets are
      left unchanged (an agent that finished its budget).

  Returns:
    The agent after the step (traces reset if the episode ended) and diagnostics.
  """
  gradients = online_gradients(networks, spec.agent, state, transition, baseline)
  return learn(spec, state, gradients, transition.episode_end, learning=learning)


def _sub(tsoft: tsoft_jax.TSoftState, network: str) -> tsoft_jax.TSoftState:
  """The t-soft statistics of one of the two networks."""
  return tsoft_jax.TSoftState(*(field[network] for field in tsoft))
