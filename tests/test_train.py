"""The vmapped (method x seed) program: equality with separate runs, masking, learning."""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.config import NetworkConfig, OptimizerConfig, TaskConfig
from experiments.train import LOG_FIELDS, StudyConfig, make_train

TINY_NET = NetworkConfig(hidden_layers=1, hidden_units=8)


@functools.cache
def cartpole_trainer():
  # Cart-pole terminates at different times for different agents: good for masking.
  config = StudyConfig(
    task=TaskConfig("cartpole", "generalized", episode_length=50, episodes=3),
    methods=("none", "t-soft"),
    seeds=2,
    network=TINY_NET,
    chunk_steps=40,
    test_episodes=2,
  )
  trainer = make_train(config)
  return config, trainer, jax.jit(trainer.init), jax.jit(trainer.run_chunk)


def test_grid_equals_separate_per_agent_runs():
  config, _trainer, init, run_chunk = cartpole_trainer()
  seeds, methods = config.agent_inputs()
  grid = run_chunk(init(seeds, methods), methods)
  for i in range(len(config.grid)):
    one = lambda x, i=i: x[i : i + 1]
    single = run_chunk(
      init(seeds[i : i + 1], jax.tree.map(one, methods)), jax.tree.map(one, methods)
    )
    chex.assert_trees_all_close(jax.tree.map(one, grid), single, rtol=1e-4, atol=1e-5)
  # Trial k is seeded with k: the same seed gives the same initial networks for every method.
  carry = init(seeds, methods)
  chex.assert_trees_all_equal(
    jax.tree.map(lambda x: x[0], carry.agent.params),
    jax.tree.map(lambda x: x[2], carry.agent.params),
  )


def test_finished_agents_stop_learning_and_counting():
  config, _trainer, init, run_chunk = cartpole_trainer()
  seeds, methods = config.agent_inputs()
  budget = config.task.episode_budget
  carry = init(seeds, methods)
  frozen = {}
  for _ in range(30):
    carry = run_chunk(carry, methods)
    episodes = np.asarray(carry.episodes)
    assert np.all(episodes <= budget)
    for i in np.flatnonzero(episodes >= budget):
      snapshot = jax.tree.map(lambda x, i=i: np.asarray(x[i]), carry)
      if i in frozen:  # once finished, nothing about the agent changes any more
        chex.assert_trees_all_equal(snapshot, frozen[i])
      frozen[i] = snapshot
    if len(frozen) == len(config.grid) and len(set(np.asarray(carry.steps))) > 1:
      break
  assert len(frozen) == len(config.grid)
  steps = np.asarray(carry.steps)
  lengths = np.asarray(carry.log[..., LOG_FIELDS.index("length")])
  np.testing.assert_array_equal(lengths.sum(1), steps)  # every counted step is in some episode
  assert np.all(lengths >= 1) and np.all(lengths <= 50)
  rates = np.asarray(carry.log[..., LOG_FIELDS.index("value_rate_mean")])
  np.testing.assert_allclose(rates[:2], 1.0)  # "none": tau = 1, a copy every step
  assert np.all((rates[2:] > 0) & (rates[2:] <= 1))


def test_whole_train_equals_chunks():
  config, trainer, init, run_chunk = cartpole_trainer()
  seeds, methods = config.agent_inputs()
  whole = jax.jit(trainer.train)(seeds, methods)  # one jit over the whole budget
  carry = init(seeds, methods)
  for _ in range(-(-trainer.max_steps // config.chunk_steps)):
    carry = run_chunk(carry, methods)
  np.testing.assert_array_equal(whole.episodes, carry.episodes)
  np.testing.assert_allclose(whole.log, carry.log, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_returns_clearly_improve_over_a_random_policy():
  config = StudyConfig(
    task=TaskConfig("cartpole", "generalized", episode_length=200, episodes=300),
    methods=("t-soft",),
    seeds=1,
    network=NetworkConfig(hidden_layers=2, hidden_units=32),
    optimizer=OptimizerConfig(learning_rate=1e-3),
    chunk_steps=4000,
    test_episodes=10,
  )
  trainer = make_train(config)
  seeds, methods = config.agent_inputs()
  carry = jax.jit(trainer.init)(seeds, methods)
  run_chunk = jax.jit(trainer.run_chunk)
  for _ in range(-(-trainer.max_steps // config.chunk_steps)):
    carry = run_chunk(carry, methods)
    if int(carry.episodes[0]) >= 300:
      break
  trained = float(np.mean(jax.jit(trainer.evaluate)(carry, seeds)))

  env = trainer.env

  def random_return(key):
    state = env.reset(key)

    def body(c, k):
      state, total, alive = c
      state = env.step(state, jax.random.uniform(k, (1,), minval=-1, maxval=1))
      total = total + alive * state.reward
      return (state, total, alive * (1 - jnp.maximum(state.terminated, state.truncated))), None

    (_, total, _), _ = jax.lax.scan(body, (state, 0.0, 1.0), jax.random.split(key, 200))
    return total

  random = float(
    jnp.mean(jax.jit(jax.vmap(random_return))(jax.random.split(jax.random.PRNGKey(9), 32)))
  )
  early = float(np.mean(np.asarray(carry.log[0, :20, LOG_FIELDS.index("return")])))
  assert trained > 3 * random and trained > 3 * early, (trained, random, early)
