"""The Brax tasks: swing-up, episodes, termination vs truncation, auto-reset, vmap."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.config import BACKENDS, DEFAULT_BACKENDS, TASKS
from experiments.envs import make_env


def test_unknown_task_or_backend_lists_the_valid_ones():
  with pytest.raises(ValueError, match="swingup, double_pendulum, halfcheetah, ant, cartpole"):
    make_env("hopper")
  with pytest.raises(ValueError, match="generalized, positional, spring, mjx"):
    make_env("swingup", backend="pybullet")
  with pytest.raises(ValueError, match="episode_length"):
    make_env("swingup", episode_length=0)
  with pytest.raises(ValueError, match="closed-form physics; swingup runs on a Brax backend"):
    make_env("swingup", backend="analytic")
  assert set(DEFAULT_BACKENDS) == set(TASKS)
  assert all(b in BACKENDS for b in DEFAULT_BACKENDS.values())


def test_every_task_of_the_table_names_an_environment():
  from brax import envs as brax_envs

  from experiments.config import TASK_TABLE
  from experiments.envs import REBUILT_ENVS

  for spec in TASK_TABLE.values():
    if not spec.online:  # the replay agents' own tasks (gymnax's Pendulum)
      assert spec.replay is not None, spec
      continue
    assert spec.env in REBUILT_ENVS or spec.env in brax_envs._envs, spec
    assert spec.backend in BACKENDS and spec.episodes > 0, spec


@functools.cache
def swingup():
  """Swingup with episodes of 5 steps, and its reset and step over a batch. Every test here
  steps batches of `BATCH`, so that one compiled reset and step serve them all."""
  env = make_env("swingup", backend="generalized", episode_length=5)
  return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


BATCH = 8


def test_swingup_starts_hanging_down_and_rewards_cos_theta():
  env, reset, step = swingup()
  assert env.observation_size == 5 and env.action_size == 1
  states = reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
  x, _, cos, sin, _ = states.obs.T
  assert bool(jnp.all(cos < -0.99))  # hanging down, small perturbation
  np.testing.assert_array_equal(x, 0.0)  # PyBullet: the cart starts at rest at x = 0
  np.testing.assert_allclose(cos**2 + sin**2, 1.0, rtol=1e-5)
  states = step(states, jnp.zeros((BATCH, 1)))
  angle = states.physics.pipeline_state.q[:, 1]
  np.testing.assert_allclose(states.reward, jnp.cos(angle), rtol=1e-5)
  assert float(states.terminated.sum()) == 0.0


def test_truncation_keeps_the_true_last_observation_and_resets():
  _env, reset, step = swingup()
  states = reset(jax.random.split(jax.random.PRNGKey(1), BATCH))
  push = jnp.ones((BATCH, 1))
  for t in range(1, 6):
    prev = states
    states = step(states, push)
    if t < 5:
      assert bool(jnp.all(states.truncated == 0)) and bool(jnp.all(states.episode_step == t))
      np.testing.assert_array_equal(states.obs, states.final_obs)
  del prev
  assert bool(jnp.all(states.truncated == 1)) and bool(jnp.all(states.terminated == 0))
  assert bool(jnp.all(states.episode_step == 0))
  # final_obs is where the pushed cart got to; obs is a fresh hanging start.
  assert bool(jnp.all(states.final_obs[:, 0] > 0.02))
  assert bool(jnp.all(states.obs[:, 0] == 0)) and bool(jnp.all(states.obs[:, 2] < -0.99))
  # Each env got its own fresh random start (the hanging angle).
  assert len(np.unique(np.asarray(states.obs[:, 3]))) == BATCH
  states = step(states, push)
  assert bool(jnp.all(states.truncated == 0)) and bool(jnp.all(states.episode_step == 1))


def test_termination_is_not_truncation():
  # The episode logic is the physics' wrapper's: the closed-form cart-pole, which compiles in
  # a fraction of a second, serves (it steps as the Brax pipeline, tests/test_pybullet_fidelity.py).
  env = make_env("cartpole", backend="analytic", episode_length=1000)
  step = jax.jit(env.step)
  state = jax.jit(env.reset)(jax.random.PRNGKey(0))  # eager, its ops would compile one by one
  ended = None
  for t in range(1, 50):
    state = step(state, jnp.ones(1))  # full push: the pole tips back past 12 degrees
    if float(state.terminated) == 1.0:
      ended = t
      break
  assert ended is not None and ended < 1000
  assert float(state.truncated) == 0.0
  assert abs(float(state.final_obs[0])) > 0.2  # the true last angle, past the limit
  assert abs(float(state.obs[0])) <= 0.05  # the next episode's start
  assert int(state.episode_step) == 0


def test_same_key_same_rollout():
  _env, reset, step = swingup()
  a = reset(jax.random.split(jax.random.PRNGKey(3), BATCH))
  b = reset(jax.random.split(jax.random.PRNGKey(3), BATCH))
  for _ in range(3):
    push = jnp.full((BATCH, 1), 0.3, jnp.float32)
    a, b = step(a, push), step(b, push)
  np.testing.assert_array_equal(a.obs, b.obs)


def test_step_many_is_the_vmapped_step_with_resets_only_when_an_episode_ends():
  # Cart-pole under full pushes: terminations at different times (7-9 steps) and
  # truncations at 12 (the gentle pushes).
  env = make_env("cartpole", backend="analytic", episode_length=12)
  states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(5), 6))
  actions = jnp.array([-1.0, -0.05, 0.0, 0.0, 0.05, 1.0])[:, None]

  def roll(step):
    def body(s, _):
      s = step(s, actions)
      return s, (s.obs, s.final_obs, s.reward, s.terminated, s.truncated, s.episode_step)

    return jax.lax.scan(body, states, None, length=40)[1]

  many = jax.jit(lambda: roll(env.step_many))()
  vmapped = jax.jit(lambda: roll(jax.vmap(env.step)))()
  assert float(many[3].sum()) > 0 and float(many[4].sum()) > 0  # both kinds of ending
  for a, b in zip(many, vmapped, strict=True):
    np.testing.assert_array_equal(a, b)
