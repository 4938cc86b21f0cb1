"""tsoft_jax.rejax: rejax's SAC, TD3, DQN and IQN with t-soft targets.

nu = inf is rejax's own agent to the bit (DQN's periodic hard copy, where soft and t-soft
are the same numbers, is tested in tests/test_offpolicy.py); the t-soft statistics survive
rejax's vmap over seeds and over nu; and tau_i follow from the start of learning at a replay
agent's tau = 0.005.
A vmapped lane is not compared with a single run: vmap reorders float work, and over a
learning run that grows (rejax's own SAC: 0.045 between a vmapped lane's first critic bias and
the single run's after 2,048 steps).
"""

import functools
from pathlib import Path

import chex
import jax
import numpy as np
import pytest

rejax = pytest.importorskip("rejax")

import tsoft_jax  # noqa: E402
from tsoft_jax.rejax import TSoftDQN, TSoftIQN, TSoftSAC, TSoftTD3  # noqa: E402

# Short runs on gymnax's Pendulum (CartPole for the discrete agents): learning starts after
# 128 steps; two evaluations (before and after), 128 episodes each, are most of a run.
SHORT = dict(env="Pendulum-v1", total_timesteps=512, eval_freq=512, fill_buffer=128, polyak=0.995)
DISCRETE = {**SHORT, "env": "CartPole-v1"}
# IQN with 8 quantile samples (rejax's default: 64 each), so that its test costs a DQN's.
QUANTILES = {**DISCRETE, "num_tau_samples": 8, "num_tau_prime_samples": 8}
AGENTS = {
  "sac": (TSoftSAC, rejax.SAC, SHORT, {"critic_target_tsoft"}),
  "td3": (TSoftTD3, rejax.TD3, SHORT, {"critic_target_tsoft", "actor_target_tsoft"}),
  "dqn": (TSoftDQN, rejax.DQN, DISCRETE, {"q_target_tsoft"}),
  "iqn": (TSoftIQN, rejax.IQN, QUANTILES, {"q_target_tsoft"}),
}


def _same_numbers(mine, theirs):
  """Every field of rejax's train state holds the same numbers in `mine`."""
  for name in theirs.__dataclass_fields__:
    # Leaves only: the optimizers' functions (static parts of a TrainState) are other objects.
    ours_, rejax_ = jax.tree.leaves(getattr(mine, name)), jax.tree.leaves(getattr(theirs, name))
    assert len(ours_) == len(rejax_), name
    for a, b in zip(ours_, rejax_, strict=True):
      np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("agent", AGENTS)
def test_nu_inf_is_rejax_number_for_number(agent):
  ours, theirs, short, extra_fields = AGENTS[agent]
  key = jax.random.PRNGKey(3)
  mine, my_eval = jax.jit(ours.create(nu=float("inf"), **short).train)(key)
  their, their_eval = jax.jit(theirs.create(**short).train)(key)
  _same_numbers(mine, their)
  chex.assert_trees_all_equal(my_eval, their_eval)
  # Learning happened, and the targets moved with it.
  assert int(mine.global_step) == short["total_timesteps"]
  initial = ours.create(nu=float("inf"), **short).init_state(key)
  target = ours.TARGETS[0][1]
  assert not np.array_equal(
    jax.tree.leaves(getattr(mine, target))[0], jax.tree.leaves(getattr(initial, target))[0]
  )
  assert set(mine.__dataclass_fields__) - set(their.__dataclass_fields__) == extra_fields


@functools.cache
def _usage_block(name: str = "rejax"):
  """A block of docs/usage.md, run as written (`rejax`: soft and t-soft SAC, 3 seeds, one
  program); tests/test_docs.py runs the page's other blocks."""
  page = (Path(__file__).resolve().parent.parent / "docs" / "usage.md").read_text()
  block = page.split(f"<!-- snippet: {name} -->\n```python\n", 1)[1].split("```", 1)[0]
  scope: dict = {}
  exec(compile(block, "docs/usage.md", "exec"), scope)
  return scope


def test_the_usage_pages_dqn_block_runs():
  """The usage page's DQN block: soft and t-soft DQN on CartPole, 2 seeds, one program."""
  scope = _usage_block("rejax-dqn")
  returns, ts = scope["returns"], scope["ts"]
  assert returns.shape == (2, 2, 2, 128)  # (nu, seed, evaluation, episode)
  assert np.all(np.isfinite(returns))
  rate = np.asarray(tsoft_jax.tsoft_statistics(ts.q_target_tsoft)["rate_mean"])
  np.testing.assert_array_equal(rate[0], np.float32(0.005))  # nu = inf: tau itself
  assert np.all((rate[1] > 0.0025) & (rate[1] < 0.01))  # nu = 1: near tau, not frozen


def test_the_usage_pages_sac_block_runs():
  scope = _usage_block()
  returns, ts = scope["returns"], scope["ts"]
  assert returns.shape == (2, 3, 3, 128)  # (nu, seed, evaluation, episode)
  assert np.all(np.isfinite(returns))
  rate = np.asarray(tsoft_jax.tsoft_statistics(ts.critic_target_tsoft)["rate_mean"])
  np.testing.assert_array_equal(rate[0], np.float32(0.005))  # nu = inf: tau itself
  assert np.all((rate[1] > 0.0025) & (rate[1] < 0.01))  # nu = 1: near tau, not frozen


def test_tsoft_state_survives_vmap_over_seeds_and_nu():
  ts = _usage_block()["ts"]
  state = ts.critic_target_tsoft
  assert isinstance(state, tsoft_jax.TSoftState)
  for leaf in jax.tree.leaves(state):
    assert leaf.shape == (2, 3)
  rates = np.stack([np.asarray(r) for r in jax.tree.leaves(state.rate)])  # (leaves, nu, seed)
  # nu = inf: every tau_i is tau; nu = 1: the tau_i differ between leaves and seeds.
  np.testing.assert_array_equal(rates[:, 0], np.float32(0.005))
  assert np.ptp(rates[:, 1]) > 0
  assert np.all(np.isfinite(rates)) and np.all(rates > 0)
  # The seeds are different runs.
  first = np.asarray(jax.tree.leaves(ts.critic_target_params)[0])
  assert not np.array_equal(first[0, 0], first[0, 1])


def test_tau_i_follow_from_the_start_of_learning():
  """Over the first 1,000 updates of learning, the mean tau_i stays within [tau/2, 2 tau]."""
  tau, fill, updates = 0.005, 256, 1000
  algo = TSoftSAC.create(
    env="Pendulum-v1", polyak=1.0 - tau, nu=1.0, fill_buffer=fill, total_timesteps=fill + updates
  )

  def run(key):
    def step(ts, _):
      ts = algo.train_iteration(ts)
      stats = tsoft_jax.tsoft_statistics(ts.critic_target_tsoft)
      return ts, (ts.global_step > fill, stats["rate_mean"])

    _, (learning, rate) = jax.lax.scan(step, algo.init_state(key), None, fill + updates)
    return learning, rate

  learning, rate = jax.jit(run)(jax.random.PRNGKey(0))
  learning, rate = np.asarray(learning), np.asarray(rate)
  assert learning.sum() == updates
  mean_rate = float(rate[learning].mean())
  assert 0.5 * tau <= mean_rate <= 2.0 * tau, mean_rate
  # Not frozen at any point: the lowest mean tau_i of an update stays within a factor of 10.
  assert float(rate[learning].min()) > 0.1 * tau
