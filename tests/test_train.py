"""The vmapped (method x seed) program: equality with separate runs, masking, learning."""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.config import LOG_FIELDS, NetworkConfig, OptimizerConfig, StudyConfig, TaskConfig
from experiments.train import make_train

TINY_NET = NetworkConfig(hidden_layers=1, hidden_units=8)


@functools.cache
def cartpole_trainer():
  # Cart-pole terminates at different times for different agents: good for masking.
  config = StudyConfig(
    task=TaskConfig("cartpole", "analytic", episode_length=50, episodes=3),
    methods=("none", "t-soft"),
    seeds=2,
    network=TINY_NET,
    chunk_steps=40,
    test_episodes=2,
  )
  trainer = make_train(config)
  return config, trainer, jax.jit(trainer.init), jax.jit(trainer.run_chunk)


def test_grid_equals_separate_per_agent_runs():
  # Each agent run apart from the others: a batch holding only copies of it, so no other
  # agent can reach its numbers, and every copy (at every position of the batch) must equal
  # the agent's row of the grid. The batch keeps the grid's size, so the program compiled
  # once for the file serves (a batch of one would compile another: ~30 s of the suite).
  config, _trainer, init, run_chunk = cartpole_trainer()
  seeds, methods = config.agent_inputs()
  grid = run_chunk(init(seeds, methods), methods)
  n = len(config.grid)
  for i in range(n):
    copies = lambda x, i=i: jnp.repeat(x[i : i + 1], n, axis=0)
    alone = run_chunk(
      init(copies(seeds), jax.tree.map(copies, methods)), jax.tree.map(copies, methods)
    )
    row_in_every_slot = jax.tree.map(lambda x, i=i: jnp.broadcast_to(x[i], x.shape), grid)
    chex.assert_trees_all_close(row_in_every_slot, alone, rtol=1e-4, atol=1e-5)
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
    # The optimiser's state and the traces are never read again and not masked (train.py).
    kept = carry.replace(agent=carry.agent.replace(opt_state=None, traces=None))
    for i in np.flatnonzero(episodes >= budget):
      snapshot = jax.tree.map(lambda x, i=i: np.asarray(x[i]), kept)
      if i in frozen:  # once finished, nothing else about the agent changes any more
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
  """Within a budget of 300 episodes, the test policy's returns reach three times a random
  policy's and three times the agent's own first 20 episodes'. The test stops at the first
  chunk that shows it (the check after each chunk is deterministic: one seed, one program)."""
  config = StudyConfig(
    task=TaskConfig("cartpole", "analytic", episode_length=200, episodes=300),
    methods=("t-soft",),
    seeds=1,
    network=NetworkConfig(hidden_layers=2, hidden_units=32),
    optimizer=OptimizerConfig(learning_rate=1e-3),
    chunk_steps=2000,
    test_episodes=10,
  )
  trainer = make_train(config)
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
  seeds, methods = config.agent_inputs()
  carry = jax.jit(trainer.init)(seeds, methods)
  run_chunk, evaluate = jax.jit(trainer.run_chunk), jax.jit(trainer.evaluate)
  returns = LOG_FIELDS.index("return")
  for _ in range(-(-trainer.max_steps // config.chunk_steps)):
    carry = run_chunk(carry, methods)
    episodes = int(carry.episodes[0])
    if episodes < 20:
      continue
    early = float(np.mean(np.asarray(carry.log[0, :20, returns])))
    trained = float(np.mean(evaluate(carry, seeds)))
    if (trained > 3 * random and trained > 3 * early) or episodes >= 300:
      break
  assert episodes <= 300 and trained > 3 * random and trained > 3 * early, (
    trained, random, early, episodes
  )  # fmt: skip


def test_none_learns_against_a_lagged_baseline():
  """With `none` the carried baseline is the previous update's network: d_t < 1."""
  config, _trainer, init, run_chunk = cartpole_trainer()
  seeds, specs = config.agent_inputs()
  carry = init(seeds, specs)
  for _ in range(3):
    carry = run_chunk(carry, specs)
  finished = np.asarray(carry.episodes)
  decay = np.asarray(carry.log[..., LOG_FIELDS.index("trace_decay")])
  for agent in (0, 1):  # the two `none` agents
    assert config.grid[agent][0] == "none" and finished[agent] >= 1
    # d_t = exp(-kappa S) < 1 needs D_t > 0: a baseline that is not the network itself (it
    # would be exactly 1 with the baseline evaluated after the copy).
    assert np.all(decay[agent, : finished[agent]] < 1.0), decay[agent]


def test_agent_hyperparameters_are_traced_per_agent():
  """A sweep over beta_TD and the learning rate runs in the same compiled program."""
  config, trainer, init, _run_chunk = cartpole_trainer()
  seeds, specs = config.agent_inputs()
  learning_rates = jnp.array([3e-4, 3e-4, 1e-2, 3e-4])
  beta_td = jnp.array([0.01, 0.5, 0.01, 0.01])
  swept = specs._replace(
    agent=specs.agent.replace(beta_td=beta_td),
    optimizer=specs.optimizer.replace(learning_rate=learning_rates),
  )
  compiled = jax.jit(trainer.run_chunk)
  start, swept_start = init(seeds, specs), init(seeds, swept)
  # One program for both: the same compiled text, with the values as inputs.
  assert compiled.lower(start, specs).as_text() == compiled.lower(swept_start, swept).as_text()
  default_run = compiled(start, specs)
  swept_run = compiled(swept_start, swept)
  changed = [
    not np.allclose(jax.tree.leaves(swept_run.agent.params)[0][i],
                    jax.tree.leaves(default_run.agent.params)[0][i])
    for i in range(4)
  ]  # fmt: skip
  assert changed == [False, True, True, False]
  # The swept agent 2 equals a study configured with that learning rate.
  other = StudyConfig(
    task=config.task,
    methods=config.methods,
    seeds=config.seeds,
    network=config.network,
    optimizer=OptimizerConfig(learning_rate=1e-2),
    chunk_steps=config.chunk_steps,
    test_episodes=config.test_episodes,
  )
  other_trainer = make_train(other)
  other_seeds, other_specs = other.agent_inputs()
  reference = jax.jit(other_trainer.run_chunk)(
    jax.jit(other_trainer.init)(other_seeds, other_specs), other_specs
  )
  chex.assert_trees_all_close(
    jax.tree.map(lambda x: x[2], swept_run.agent.params),
    jax.tree.map(lambda x: x[2], reference.agent.params),
    rtol=1e-5,
    atol=1e-7,
  )


def test_the_target_rule_reaches_the_tsoft_update():
  # The MDRL code's epsilon is a floor under sigma^2: far above the leaves' Delta^2 it pins
  # w_i at (nu + 1) / nu and tau_i at tau; the paper's rule (the default) lets tau_i move
  # with Delta^2 / sigma^2. Both are traced per agent: one program runs both.
  config, _trainer, init, run_chunk = cartpole_trainer()
  seeds, specs = config.agent_inputs()
  assert config.grid[3] == ("t-soft", 1)
  # float32 eps, not Python's weakly typed floats: the same input types as the default's,
  # so the program compiled for the file runs both (a weak type would compile another).
  mdrl = specs._replace(
    method=specs.method._replace(eps=jnp.full(4, 1e-8, jnp.float32), warm_start=jnp.zeros(4, bool))
  )
  paper_at_3 = mdrl._replace(
    method=mdrl.method._replace(
      eps=jnp.array([1e-8, 1e-8, 1e-8, 0.0], jnp.float32),
      warm_start=jnp.array([False, False, False, True]),
    )
  )
  mdrl_run = run_chunk(init(seeds, mdrl), mdrl)
  mixed_run = run_chunk(init(seeds, paper_at_3), paper_at_3)
  same = lambda tree, i: jax.tree.map(lambda x: x[i], tree)
  chex.assert_trees_all_equal(same(mixed_run.agent, 2), same(mdrl_run.agent, 2))

  def spread(run):  # mean |tau_i - tau| over agent 3's leaves
    return float(np.mean([np.abs(r[3] - 0.5) for r in jax.tree.leaves(run.agent.tsoft.rate)]))

  assert spread(mixed_run) > 2 * spread(mdrl_run)
  # The default config is the paper's rule.
  assert float(specs.method.eps[3]) == 0.0 and bool(specs.method.warm_start[3])


def test_test_rollouts_are_the_protocol_without_noise_and_sampled_with_it():
  from experiments.train import test_rollouts

  config, trainer, init, run_chunk = cartpole_trainer()
  seeds, specs = config.agent_inputs()
  carry = run_chunk(init(seeds, specs), specs)
  params = jax.tree.map(lambda x: x[1], carry.agent.params)
  rollouts = jax.jit(
    lambda key: test_rollouts(trainer.env, trainer.networks, 16, params, seeds[1], key)
  )
  plain, outputs = jax.jit(
    lambda: test_rollouts(trainer.env, trainer.networks, 16, params, seeds[1])
  )()
  np.testing.assert_array_equal(plain[:2], trainer.evaluate(carry, seeds)[1])  # the protocol
  sampled, _ = rollouts(jax.random.PRNGKey(0))
  again, _ = rollouts(jax.random.PRNGKey(0))
  np.testing.assert_array_equal(sampled, again)  # the noise is the key's alone
  assert not np.array_equal(sampled, plain)  # the untrained policy's noise matters
  assert np.all((outputs.loc_beyond_bounds >= 0) & (outputs.loc_beyond_bounds <= 1))
  assert np.all(outputs.df >= config.network.min_df) and np.all(outputs.scale > 0)


def test_log_row_is_built_by_name():
  from experiments.train import log_row

  values = {name: float(i) for i, name in enumerate(LOG_FIELDS)}
  row = log_row(values)
  assert row[LOG_FIELDS.index("divergence")] == LOG_FIELDS.index("divergence")
  with pytest.raises(ValueError, match="log row"):
    log_row({"return": 1.0})


def test_plot_and_report_import_no_physics_engine():
  import subprocess
  import sys

  code = (
    "import sys, experiments.__main__ as cli, experiments.results, experiments.config;"
    "cli.build_parser();"
    "bad = [m for m in ('brax', 'mujoco', 'experiments.envs') if m in sys.modules];"
    "print(bad); sys.exit(1 if bad else 0)"
  )
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
  assert out.returncode == 0, out.stdout + out.stderr
