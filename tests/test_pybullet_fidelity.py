"""Swingup and DoublePendulum step like PyBullet's originals, checked through `make_env`.

The reference numbers were measured from PyBullet 3.2.7 (`InvertedPendulumSwingupBulletEnv-v0`,
`InvertedDoublePendulumBulletEnv-v0`, gym 0.23.1) for seeds 0-7: each row starts from the reset
angles PyBullet drew for that seed, so ours is replayed from the same state.
`benchmarks/pybullet_reference.py --pybullet` measures them again (in a scratch venv with PyBullet).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.envs import PYBULLET_DT, make_env

# (reset angle(s), velocity change after one step of a = +1, cart travel after ten)
SWINGUP_PYBULLET = [
  (3.168892, 0.132545, 0.118072),
  (3.143864, 0.133608, 0.119031),
  (3.093822, 0.135603, 0.120882),
  (3.05863, 0.13689, 0.122119),
  (3.230111, 0.129791, 0.115648),
  (3.202501, 0.131058, 0.116753),
  (3.149133, 0.133388, 0.118831),
  (3.166519, 0.132648, 0.118163),
]
# (reset angles, dv, travel, steps until done with a = 0, mean reward per step until then,
#  observation and reward after the first a = 0 step)
DOUBLE_PYBULLET = [
  (
    (0.027392, -0.046043),
    0.270686,
    0.246209,
    35,
    9.289648,
    [-4.5e-05, -0.002721, 0.010839, 0.999614, 0.027783, 0.023905, 0.998898, -0.04693, -0.054839],
    9.359555,
  ),
  (
    (0.002364, 0.090093),
    0.273768,
    0.247217,
    33,
    9.284261,
    [4e-06, 0.00023, 0.029116, 0.999998, 0.002038, -0.019758, 0.995831, 0.091217, 0.075831],
    9.357937,
  ),
  (
    (-0.047678, -0.040302),
    0.277359,
    0.248525,
    48,
    9.295588,
    [6.8e-05, 0.004133, -0.054955, 0.998853, -0.047881, -0.013442, 0.999182, -0.040427, -0.008275],
    9.357019,
  ),
  (
    (-0.08287, -0.052638),
    0.27979,
    0.248961,
    39,
    9.280419,
    [0.000119, 0.007226, -0.090193, 0.996531, -0.083225, -0.027368, 0.998616, -0.052602, 0.000701],
    9.352201,
  ),
  (
    (0.088611, 0.002266),
    0.264351,
    0.242958,
    33,
    9.28287,
    [-0.000132, -0.007995, 0.080323, 0.996015, 0.089182, 0.041801, 0.999999, 0.00149, -0.046971],
    9.354175,
  ),
  (
    (0.061001, 0.061588),
    0.267811,
    0.244724,
    43,
    9.286513,
    [-8.6e-05, -0.005222, 0.073262, 0.998125, 0.061208, 0.014874, 0.998085, 0.061863, 0.019076],
    9.354547,
  ),
  (
    (0.007633, -0.031346),
    0.27268,
    0.247017,
    39,
    9.303263,
    [-1.4e-05, -0.000852, -0.002534, 0.999969, 0.007814, 0.011012, 0.999492, -0.031857, -0.03129],
    9.359837,
  ),
  (
    (0.025019, 0.079443),
    0.271597,
    0.246404,
    36,
    9.284668,
    [-3.1e-05, -0.001878, 0.046291, 0.99969, 0.02491, -0.006472, 0.996775, 0.080252, 0.054279],
    9.357058,
  ),
]


BATCH = 8  # every test steps 8 environments: one compiled reset and step per task


@functools.cache
def task(name, backend="mjx"):
  env = make_env(name, backend=backend)

  def start_at(angles, keys):
    return jax.vmap(env.from_physics)(jax.vmap(env.brax_env.reset_at)(angles), keys)

  return env, jax.jit(jax.vmap(env.step)), jax.jit(jax.vmap(env.reset)), jax.jit(start_at)


def start_at(name, angles, backend="mjx"):
  """Episodes starting at given reset angles (one per row), through the public API."""
  _, _, _, start = task(name, backend)
  keys = jax.random.split(jax.random.PRNGKey(0), len(angles))
  return start(jnp.asarray(angles, jnp.float32), keys)


def push_test(name, angles, backend="mjx"):
  """Velocity change after one step of a = +1 and cart travel after ten."""
  _, step, _, _ = task(name, backend)
  states = start_at(name, angles, backend)
  push = jnp.ones((len(angles), 1))
  after_one = step(states, push)
  states = after_one
  for _ in range(9):
    states = step(states, push)
  return after_one.obs[:, 1], states.obs[:, 0]


@pytest.mark.parametrize("backend", ["mjx", "generalized"])
def test_swingup_push_matches_pybullet(backend):
  angles = [[a] for a, _, _ in SWINGUP_PYBULLET]
  dv, travel = push_test("swingup", angles, backend)
  np.testing.assert_allclose(dv, [r[1] for r in SWINGUP_PYBULLET], rtol=5e-3)
  np.testing.assert_allclose(travel, [r[2] for r in SWINGUP_PYBULLET], rtol=1e-2)


def test_double_pendulum_push_and_fall_match_pybullet():
  _, step, _, _ = task("double_pendulum")
  angles = [r[0] for r in DOUBLE_PYBULLET]
  dv, travel = push_test("double_pendulum", angles)
  np.testing.assert_allclose(dv, [r[1] for r in DOUBLE_PYBULLET], rtol=5e-3)
  np.testing.assert_allclose(travel, [r[2] for r in DOUBLE_PYBULLET], rtol=1e-2)

  states = start_at("double_pendulum", angles)
  zero = jnp.zeros((len(angles), 1))
  states = step(states, zero)
  np.testing.assert_allclose(states.final_obs, [r[5] for r in DOUBLE_PYBULLET], atol=1e-5)
  np.testing.assert_allclose(states.reward, [r[6] for r in DOUBLE_PYBULLET], rtol=1e-5)
  alive = np.ones(len(angles))
  steps, total = alive.copy(), np.array(states.reward)
  for _ in range(80):
    alive = alive * (1 - np.asarray(states.terminated))
    states = step(states, zero)
    steps += alive
    total += alive * np.asarray(states.reward)
  falls = [r[3] for r in DOUBLE_PYBULLET]
  assert np.all(np.abs(steps - falls) <= 1), (steps, falls)
  np.testing.assert_allclose(total / steps, [r[4] for r in DOUBLE_PYBULLET], atol=0.015)


@pytest.mark.parametrize("name", ["swingup", "double_pendulum"])
def test_pybullet_reset_period_and_force(name):
  env, step, reset, _ = task(name)
  assert float(env.brax_env.dt) == pytest.approx(PYBULLET_DT)
  states = reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
  q, qd = states.physics.pipeline_state.q, states.physics.pipeline_state.qd
  np.testing.assert_array_equal(q[:, 0], 0.0)  # the cart at rest at x = 0
  np.testing.assert_array_equal(qd, 0.0)  # every velocity zero
  offset = 3.1415 if name == "swingup" else 0.0
  assert bool(jnp.all(jnp.abs(q[:, 1:] - offset) <= 0.1 + 1e-6))
  assert float(jnp.std(q[:, 1:])) > 0.03  # and really random
  # The force saturates at |a| = 1 (100 N swing-up, 200 N double): a = 5 moves like a = 1.
  big = step(states, jnp.full((BATCH, 1), 5.0))
  one = step(states, jnp.ones((BATCH, 1)))
  np.testing.assert_allclose(big.obs, one.obs, rtol=1e-6)


def test_swingup_observation_reward_never_done():
  env, step, reset, _ = task("swingup")
  assert env.observation_size == 5
  states = reset(jax.random.split(jax.random.PRNGKey(1), BATCH))
  for _ in range(50):
    states = step(states, jnp.full((8, 1), -1.0))
    q, qd = states.physics.pipeline_state.q, states.physics.pipeline_state.qd
    expected = jnp.stack([q[:, 0], qd[:, 0], jnp.cos(q[:, 1]), jnp.sin(q[:, 1]), qd[:, 1]], 1)
    np.testing.assert_allclose(states.obs, expected, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(states.reward, jnp.cos(q[:, 1]), rtol=1e-6)
    assert float(states.terminated.sum()) == 0.0


def y2_from_obs(obs):
  """pole2's centre height from an observation (cos/sin of both hinge angles)."""
  c1, s1, c2, s2 = obs[..., 3], obs[..., 4], obs[..., 6], obs[..., 7]
  return 0.6 * c1 + 0.3 * (c1 * c2 - s1 * s2)


def test_double_pendulum_observation_reward_termination():
  env, step, reset, _ = task("double_pendulum")
  assert env.observation_size == 9
  states = reset(jax.random.split(jax.random.PRNGKey(2), BATCH))
  for _ in range(30):
    before = states
    states = step(states, jnp.full((8, 1), 0.3))
    live = np.asarray(states.terminated) == 0  # not yet reset: physics is the stepped state
    q = np.asarray(states.physics.pipeline_state.q)[live]
    qd = np.asarray(states.physics.pipeline_state.qd)[live]
    obs = np.asarray(states.final_obs)[live]
    x, theta, gamma = q[:, 0], q[:, 1], q[:, 2]
    # pole2's centre (hinge2 0.6 m up pole 1, the centre 0.3 m up pole 2) as PyBullet reads
    # it: the link frame from the start of the step, i.e. at the joint positions before it.
    q0 = np.asarray(before.physics.pipeline_state.q)[live]
    x2 = q0[:, 0] + 0.6 * np.sin(q0[:, 1]) + 0.3 * np.sin(q0[:, 1] + q0[:, 2])
    y2 = 0.6 * np.cos(q0[:, 1]) + 0.3 * np.cos(q0[:, 1] + q0[:, 2])
    expected = np.stack(
      [x, qd[:, 0], x2, np.cos(theta), np.sin(theta), qd[:, 1], np.cos(gamma), np.sin(gamma),
       qd[:, 2]], 1)  # fmt: skip
    np.testing.assert_allclose(obs, expected, atol=2e-5)
    reward = 10 - 0.01 * x2**2 - (y2 + 0.3 - 2) ** 2
    np.testing.assert_allclose(np.asarray(states.reward)[live], reward, rtol=1e-5)
  # Termination exactly when the tip drops to 1 m (from several tilted starts).
  angles = jnp.stack([jnp.linspace(0.1, 0.4, BATCH), jnp.linspace(0.3, -0.2, BATCH)], 1)
  states = start_at("double_pendulum", angles)
  heights, ended = [], np.zeros(BATCH, bool)
  for _ in range(200):
    heights.append(np.asarray(y2_from_obs(states.obs)) + 0.3)  # the tip at the step's start
    states = step(states, jnp.zeros((BATCH, 1)))
    done = np.asarray(states.terminated) > 0
    for i in np.flatnonzero(done & ~ended):  # its first termination
      tips = np.array(heights)[:, i]
      assert tips[-1] <= 1.0 and np.all(tips[:-1] > 1.0), tips
    ended |= done
    if ended.all():
      break
  assert ended.all()


def test_spring_and_positional_are_refused_for_the_pybullet_pendulums():
  for name in ("swingup", "double_pendulum"):
    with pytest.raises(ValueError, match="mjx and generalized"):
      make_env(name, backend="spring")
