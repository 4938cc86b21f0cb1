"""One compiled program for a whole study: every (method x seed) agent, vmapped.

`make_train(config)` returns a `Trainer` whose functions are pure and jittable:

  seeds, specs = config.agent_inputs()        # int32 (A,), an AgentSpec with (A,) leaves
  carry = trainer.init(seeds, specs)
  carry = trainer.run_chunk(carry, specs)     # `chunk_steps` env steps for all agents
  carry = trainer.train(seeds, specs)         # init + the whole budget in one jit
  returns = trainer.evaluate(carry, seeds)    # (A, test_episodes) test returns

The four methods of the paper differ only in traced (n, tau, nu), and the agents' float
hyper-parameters are traced too (`AgentSpec`), so they all share one program. The step
follows the authors' timing: the target outputs at s_{t+1} (the baseline of step t+1) and
a_{t+1} are computed before step t's update and carried (`agent.look_ahead`).

Each agent learns for the task's episode budget; an agent that has finished stops learning
and counting (its carry is frozen) while the others go on. Per agent and episode, fixed-
size buffers in the carry keep the return, the length, the mean/max/min of tau_i over the
leaves of the value and the policy target, the divergence |theta - phi| + |eta - zeta| and
the trace decay d_t (episode means).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from experiments import agent as agent_lib
from experiments import distributions
from experiments.config import LOG_FIELDS, SUMMED_LOG_FIELDS, AgentSpec, StudyConfig
from experiments.envs import EnvState, EpisodicEnv, make_env

__all__ = ["AgentCarry", "Trainer", "make_train"]


@struct.dataclass
class AgentCarry:
  """One agent's learning carry (the trainer vmaps it over agents)."""

  agent: agent_lib.AgentState
  env: EnvState
  action: jax.Array  # a_t for the current observation, sampled before the last update
  baseline: agent_lib.Baseline  # the targets' outputs at the current observation, likewise
  key: jax.Array
  episodes: jax.Array  # episodes completed
  steps: jax.Array  # learning steps taken
  current: jax.Array  # (len(LOG_FIELDS),) running sums of the episode in progress
  log: jax.Array  # (budget, len(LOG_FIELDS)) per finished episode


class Trainer(NamedTuple):
  config: StudyConfig
  env: EpisodicEnv
  networks: agent_lib.Networks
  init: Any
  run_chunk: Any
  train: Any
  evaluate: Any
  max_steps: int


_FIELD = {name: i for i, name in enumerate(LOG_FIELDS)}
_MEAN_FIELDS = np.array([name not in SUMMED_LOG_FIELDS for name in LOG_FIELDS])


def log_row(values: dict[str, jax.Array]) -> jax.Array:
  """One step's episode-log row, from a dict keyed by `LOG_FIELDS` (every name once)."""
  if set(values) != set(LOG_FIELDS):
    raise ValueError(f"log row needs exactly {LOG_FIELDS}, got {tuple(values)}")
  return jnp.stack([jnp.asarray(values[name], jnp.float32) for name in LOG_FIELDS])


def init_agent_carry(
  env: EpisodicEnv, networks: agent_lib.Networks, budget: int, seed: jax.Array, spec: AgentSpec
) -> AgentCarry:
  """One agent's fresh carry: networks and targets from `seed`, its first state and action."""
  key = jax.random.PRNGKey(seed)
  key_net, key_env, key_run = jax.random.split(key, 3)
  key_run, key_act = jax.random.split(key_run)
  agent = agent_lib.init_agent(key_net, networks, spec, env.observation_size)
  env_state = env.reset(key_env)
  first = agent_lib.baseline(networks, agent.target, env_state.obs)
  n_fields = len(LOG_FIELDS)
  return AgentCarry(
    agent=agent,
    env=env_state,
    action=distributions.sample(key_act, first.policy),
    baseline=first,
    key=key_run,
    episodes=jnp.zeros((), jnp.int32),
    steps=jnp.zeros((), jnp.int32),
    current=jnp.zeros((n_fields,)),
    log=jnp.zeros((budget, n_fields)),
  )


def _log_row_of(reward: jax.Array, info) -> jax.Array:
  return log_row(
    {
      "return": reward,
      "length": jnp.ones(()),
      "value_rate_mean": info.value_rate["rate_mean"],
      "value_rate_max": info.value_rate["rate_max"],
      "value_rate_min": info.value_rate["rate_min"],
      "policy_rate_mean": info.policy_rate["rate_mean"],
      "policy_rate_max": info.policy_rate["rate_max"],
      "policy_rate_min": info.policy_rate["rate_min"],
      "divergence": info.divergence,
      "trace_decay": info.trace_decay,
    }
  )


def step_agents(
  env: EpisodicEnv,
  networks: agent_lib.Networks,
  budget: int,
  max_steps: int,
  carry: AgentCarry,
  specs: AgentSpec,
) -> AgentCarry:
  """One env step and one online update of every agent (batched over the agents).

  Per agent it is `agent.agent_step` after one env step; the environments are stepped as
  a batch so that fresh initial states are drawn only on steps where an episode ended
  (`EpisodicEnv.step_many`), not for every agent on every step.
  """
  # A finished agent is frozen: its networks, targets, counters, log and environment stop
  # changing. Its optimiser and trace buffers, never read again, are not masked: a select
  # over them would cost a pass over the whole state on every step.
  cap = max_steps if specs.step_cap is None else specs.step_cap  # traced: any cap, one program
  active = (carry.episodes < budget) & (carry.steps < cap)
  key, key_act = jax.vmap(jax.random.split, out_axes=1)(carry.key)
  low, high = env.action_low, env.action_high
  env_state = env.step_many(carry.env, distributions.to_env_action(carry.action, low, high))
  end = jnp.maximum(env_state.terminated, env_state.truncated)
  # The authors' timing: the targets' outputs at s_{t+1} before this step's update.
  ahead = jax.vmap(functools.partial(agent_lib.look_ahead, networks))(
    carry.agent.target, env_state.final_obs, env_state.obs, key_act
  )
  transition = agent_lib.Transition(
    obs=carry.env.obs,
    action=carry.action,
    reward=env_state.reward,
    next_value=ahead.next_value,
    terminated=env_state.terminated,
    episode_end=end,
  )
  agent_state, info = jax.vmap(functools.partial(agent_lib.agent_step, networks))(
    specs, carry.agent, transition, carry.baseline, active
  )
  row = jax.vmap(_log_row_of)(env_state.reward, info)
  bookkeep = functools.partial(bookkeep_one, budget)
  return jax.vmap(bookkeep)(carry, agent_state, env_state, ahead, key, row, end, active)


def bookkeep_one(budget: int, carry, agent_state, env_state, ahead, key, row, end, active):
  """One agent's carry after its step: the episode log, counters, and freezing when done."""
  current = carry.current + row
  length = current[_FIELD["length"]]
  # Episode means of the per-step diagnostics; the return and length stay sums.
  finished = jnp.where(_MEAN_FIELDS, current / length, current)
  write = (end > 0) & active
  index = jnp.minimum(carry.episodes, budget - 1)
  # Touch one row of the log, not all of it, on every step.
  log = carry.log.at[index].set(jnp.where(write, finished, carry.log[index]))

  def keep(new, old):
    return jax.tree.map(lambda a, b: jnp.where(active, a, b), new, old)

  return AgentCarry(
    agent=agent_state,
    env=keep(env_state, carry.env),
    action=keep(ahead.action, carry.action),
    baseline=keep(ahead.baseline, carry.baseline),
    key=keep(key, carry.key),
    episodes=carry.episodes + write.astype(jnp.int32),
    steps=carry.steps + active.astype(jnp.int32),
    current=keep(jnp.where(end > 0, jnp.zeros_like(current), current), carry.current),
    log=log,
  )


class PolicyOutputs(NamedTuple):
  """What a policy output along an episode, means over its steps: |mu|, the share of
  mu's entries beyond the action bounds (|mu| > 1: clipped), sigma, and nu_pi."""

  abs_loc: jax.Array
  loc_beyond_bounds: jax.Array
  scale: jax.Array
  df: jax.Array


def test_rollouts(
  env: EpisodicEnv,
  networks: agent_lib.Networks,
  test_episodes: int,
  params: Any,
  seed: jax.Array,
  noise_key: jax.Array | None = None,
) -> tuple[jax.Array, PolicyOutputs]:
  """`test_episodes` episodes of one agent's policy from the test protocol's starts.

  Without `noise_key`, the protocol's deterministic policy (the location mu of eta);
  with it, the same starts with actions sampled from the policy, as it acts while
  learning. Returns each episode's return and its `PolicyOutputs`.
  """
  keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 1_000_003), test_episodes)
  states = jax.vmap(env.reset)(keys)
  low, high = env.action_low, env.action_high

  def body(c, step_key):
    states, returns, alive, sums = c
    dist = jax.vmap(lambda o: networks.policy.apply({"params": params["policy"]}, o))(states.obs)
    action = dist.loc if step_key is None else distributions.sample(step_key, dist)
    states = jax.vmap(env.step)(states, distributions.to_env_action(action, low, high))
    returns = returns + alive * states.reward
    outputs = PolicyOutputs(
      abs_loc=jnp.mean(jnp.abs(dist.loc), -1),
      loc_beyond_bounds=jnp.mean(jnp.abs(dist.loc) > 1, -1),
      scale=jnp.mean(dist.scale, -1),
      df=dist.df,
    )
    sums = jax.tree.map(lambda total, x: total + alive * x, sums, (1.0, *outputs))
    ended = jnp.maximum(states.terminated, states.truncated)
    return (states, returns, alive * (1.0 - ended), sums), None

  zeros = jnp.zeros((test_episodes,))
  step_keys = None if noise_key is None else jax.random.split(noise_key, env.episode_length)
  (_, returns, _, sums), _ = jax.lax.scan(
    body,
    (states, zeros, jnp.ones_like(zeros), (zeros,) * 5),
    step_keys,
    length=env.episode_length,
  )
  steps, *means = sums
  return returns, PolicyOutputs(*(m / steps for m in means))


def evaluate_agent(
  env: EpisodicEnv,
  networks: agent_lib.Networks,
  test_episodes: int,
  params: Any,
  seed: jax.Array,
) -> jax.Array:
  """The test protocol for one agent: `test_episodes` returns of its deterministic policy."""
  return test_rollouts(env, networks, test_episodes, params, seed)[0]


def make_train(config: StudyConfig) -> Trainer:
  """Builds the study's pure functions (see the module docstring)."""
  env = make_env(config.task.task, config.task.backend, config.task.max_episode_steps)
  networks = agent_lib.make_networks(env.action_size, config.network)
  budget = config.task.episode_budget
  max_steps = config.task.step_budget
  init = jax.vmap(functools.partial(init_agent_carry, env, networks, budget))
  step_all = functools.partial(step_agents, env, networks, budget, max_steps)

  def scan_steps(carry: AgentCarry, specs: AgentSpec, n_steps: int) -> AgentCarry:
    def body(c, _):
      return step_all(c, specs), None

    return jax.lax.scan(body, carry, None, length=n_steps)[0]

  def run_chunk(carry: AgentCarry, specs: AgentSpec) -> AgentCarry:
    return scan_steps(carry, specs, config.chunk_steps)

  def train(seeds: jax.Array, specs: AgentSpec) -> AgentCarry:
    return scan_steps(init(seeds, specs), specs, max_steps)

  evaluate_one = functools.partial(evaluate_agent, env, networks, config.test_episodes)

  def evaluate(carry: AgentCarry, seeds: jax.Array) -> jax.Array:
    return jax.vmap(evaluate_one)(carry.agent.params, seeds)

  return Trainer(
    config=config,
    env=env,
    networks=networks,
    init=init,
    run_chunk=run_chunk,
    train=train,
    evaluate=evaluate,
    max_steps=max_steps,
  )
