"""One compiled program for a whole study: every (method x seed) agent, vmapped.

`make_train(config)` returns a `Trainer` whose functions are pure and jittable:

  carry = trainer.init(seeds, methods)        # seeds: int32 (A,), methods: stacked (A,)
  carry = trainer.run_chunk(carry, methods)   # `chunk_steps` env steps for all agents
  carry = trainer.train(seeds, methods)       # init + the whole budget in one jit
  returns = trainer.evaluate(carry, seeds)    # (A, test_episodes) test returns

The four methods of the paper differ only in traced (n, tau, nu), so they share one
program. Each agent learns for the task's episode budget; an agent that has finished
stops learning and counting (its carry is frozen) while the others go on. Per agent
and episode, fixed-size buffers in the carry keep the return, the length, the
mean/max/min of tau_i over the leaves of the value and the policy target, the
divergence |theta - phi| + |eta - zeta| and the trace decay d_t (episode means).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

import tsoft_jax
from experiments import agent as agent_lib
from experiments import distributions
from experiments.config import (
  AgentConfig,
  NetworkConfig,
  OptimizerConfig,
  TaskConfig,
  validate_agent_config,
)
from experiments.envs import EnvState, EpisodicEnv, make_env

# Episode-log columns kept per agent and episode (episode means of per-step values).
LOG_FIELDS = (
  "return",
  "length",
  "value_rate_mean",
  "value_rate_max",
  "value_rate_min",
  "policy_rate_mean",
  "policy_rate_max",
  "policy_rate_min",
  "divergence",
  "trace_decay",
)


@dataclasses.dataclass(frozen=True)
class StudyConfig:
  """A whole study: one task, a grid of methods x seeds, and every part's settings.

  Attributes:
    task: the environment and its episode budget.
    methods: names from `tsoft_jax.PRESETS` (none, hard, soft, t-soft).
    seeds: trials per method; trial k is seeded with k.
    network, agent, optimizer: the parts' settings (the paper's by default).
    chunk_steps: env steps per compiled chunk (the host checkpoints between chunks).
    test_episodes: episodes of the deterministic test policy per agent (the paper: 50).
  """

  task: TaskConfig = dataclasses.field(default_factory=TaskConfig)
  methods: tuple[str, ...] = ("none", "hard", "soft", "t-soft")
  seeds: int = 10
  network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
  agent: AgentConfig = dataclasses.field(default_factory=AgentConfig)
  optimizer: OptimizerConfig = dataclasses.field(default_factory=OptimizerConfig)
  chunk_steps: int = 5000
  test_episodes: int = 50

  def __post_init__(self):
    for name in self.methods:
      tsoft_jax.preset(name)  # raises ValueError listing the valid names
    if not self.methods:
      raise ValueError("at least one method is needed")
    if len(set(self.methods)) != len(self.methods):
      raise ValueError(f"methods repeat: {self.methods}")
    for name in ("seeds", "chunk_steps", "test_episodes"):
      if int(getattr(self, name)) < 1:
        raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
    if self.task.episode_budget < 1:
      raise ValueError(f"episodes must be a positive integer, got {self.task.episode_budget}")
    validate_agent_config(self.agent)

  @property
  def grid(self) -> list[tuple[str, int]]:
    """The agents, in order: (method, seed) for each method, seeds 0..seeds-1."""
    return [(m, s) for m in self.methods for s in range(self.seeds)]

  def agent_inputs(self) -> tuple[jax.Array, tsoft_jax.TargetUpdateConfig]:
    """The traced per-agent inputs of `Trainer.init`: seeds and stacked methods."""
    grid = self.grid
    seeds = jnp.array([s for _, s in grid], jnp.int32)
    return seeds, tsoft_jax.stack_configs([m for m, _ in grid])


@struct.dataclass
class AgentCarry:
  """One agent's learning carry (the trainer vmaps it over agents)."""

  agent: agent_lib.AgentState
  env: EnvState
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


def make_train(config: StudyConfig) -> Trainer:
  """Builds the study's pure functions (see the module docstring)."""
  env = make_env(config.task.task, config.task.backend, config.task.episode_length)
  networks = agent_lib.make_networks(env.action_size, config.network)
  optimizer = agent_lib.make_optimizer(config.optimizer)
  budget = config.task.episode_budget
  n_fields = len(LOG_FIELDS)
  low, high = env.action_low, env.action_high

  def init_one(seed: jax.Array, method: tsoft_jax.TargetUpdateConfig) -> AgentCarry:
    key = jax.random.PRNGKey(seed)
    key_net, key_env, key_run = jax.random.split(key, 3)
    return AgentCarry(
      agent=agent_lib.init_agent(key_net, networks, optimizer, env.observation_size, method.tau),
      env=env.reset(key_env),
      key=key_run,
      episodes=jnp.zeros((), jnp.int32),
      steps=jnp.zeros((), jnp.int32),
      current=jnp.zeros((n_fields,)),
      log=jnp.zeros((budget, n_fields)),
    )

  def step_one(carry: AgentCarry, method: tsoft_jax.TargetUpdateConfig) -> AgentCarry:
    # A finished agent is frozen: its networks, targets, counters, log and environment stop
    # changing. Its optimiser and trace buffers, never read again, are not masked: a select
    # over them would cost a pass over the whole state on every step.
    active = carry.episodes < budget
    key, key_act = jax.random.split(carry.key)
    action = agent_lib.act(networks, carry.agent, carry.env.obs, key_act)
    env_state = env.step(carry.env, distributions.to_env_action(action, low, high))
    end = jnp.maximum(env_state.terminated, env_state.truncated)
    transition = agent_lib.Transition(
      obs=carry.env.obs,
      action=action,
      reward=env_state.reward,
      next_obs=env_state.final_obs,
      terminated=env_state.terminated,
      episode_end=end,
    )
    agent_state, info = agent_lib.agent_step(
      networks, optimizer, config.agent, method, carry.agent, transition, learning=active
    )
    row = jnp.stack(
      [
        env_state.reward,
        jnp.ones(()),
        info.value_rate["rate_mean"],
        info.value_rate["rate_max"],
        info.value_rate["rate_min"],
        info.policy_rate["rate_mean"],
        info.policy_rate["rate_max"],
        info.policy_rate["rate_min"],
        info.divergence,
        info.trace_decay,
      ]
    )
    current = carry.current + row
    length = current[1]
    # Episode means of the per-step diagnostics; the return and length stay sums.
    finished = current.at[2:].set(current[2:] / length)
    write = (end > 0) & active
    index = jnp.minimum(carry.episodes, budget - 1)
    # Touch one row of the log, not all of it, on every step.
    log = carry.log.at[index].set(jnp.where(write, finished, carry.log[index]))

    def keep(new, old):
      return jax.tree.map(lambda a, b: jnp.where(active, a, b), new, old)

    return AgentCarry(
      agent=agent_state,
      env=keep(env_state, carry.env),
      key=keep(key, carry.key),
      episodes=carry.episodes + write.astype(jnp.int32),
      steps=carry.steps + active.astype(jnp.int32),
      current=keep(jnp.where(end > 0, jnp.zeros_like(current), current), carry.current),
      log=log,
    )

  init = jax.vmap(init_one)
  step_all = jax.vmap(step_one)

  def scan_steps(carry: AgentCarry, methods, n_steps: int) -> AgentCarry:
    def body(c, _):
      return step_all(c, methods), None

    return jax.lax.scan(body, carry, None, length=n_steps)[0]

  max_steps = budget * config.task.episode_length

  def run_chunk(carry: AgentCarry, methods) -> AgentCarry:
    return scan_steps(carry, methods, config.chunk_steps)

  def train(seeds: jax.Array, methods) -> AgentCarry:
    return scan_steps(init(seeds, methods), methods, max_steps)

  def evaluate_one(params: Any, seed: jax.Array) -> jax.Array:
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 1_000_003),
                            config.test_episodes)  # fmt: skip
    states = jax.vmap(env.reset)(keys)

    def body(c, _):
      states, returns, alive = c
      action = jax.vmap(lambda o: agent_lib.act_deterministic(networks, params, o))(states.obs)
      states = jax.vmap(env.step)(states, distributions.to_env_action(action, low, high))
      returns = returns + alive * states.reward
      ended = jnp.maximum(states.terminated, states.truncated)
      return (states, returns, alive * (1.0 - ended)), None

    zeros = jnp.zeros((config.test_episodes,))
    (_, returns, _), _ = jax.lax.scan(
      body, (states, zeros, jnp.ones_like(zeros)), None, length=config.task.episode_length
    )
    return returns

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
