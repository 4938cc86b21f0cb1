"""Swingup, DoublePendulum and CartPole step like PyBullet's originals, checked through `make_env`.

The reference numbers were measured from PyBullet 3.2.7 (`InvertedPendulumSwingupBulletEnv-v0`,
`InvertedDoublePendulumBulletEnv-v0`, `CartPoleContinuousBulletEnv-v0`, gym 0.23.1) for seeds
0-7: each row starts from the reset state PyBullet drew for that seed, so ours is replayed from
the same state.
`benchmarks/pybullet_reference.py --pybullet` measures them again (in a scratch venv with PyBullet).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.envs import CARTPOLE_DT, PYBULLET_DT, make_env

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

# (reset (theta, theta_dot, x, x_dot); the observation after one step of +10 N; steps until
#  done under 10 sin(0.2 t) N and the 10th observation then; steps until done at 0 N; at +10 N)
CARTPOLE_PYBULLET = [
  ([0.013696, -0.023021, -0.045903, -0.048347], [0.007473, -0.311158, -0.042971, 0.146567],
   12, [-0.149724, -2.019014, 0.049899, 1.242193], 50, 9),
  ([0.001182, 0.045046, -0.035584, 0.044865], [-0.003759, -0.247067, -0.030785, 0.239961],
   12, [-0.151741, -1.974058, 0.079001, 1.336448], 45, 9),
  ([-0.023839, -0.020151, 0.031423, -0.040808], [-0.030240, -0.320058, 0.034515, 0.154638],
   11, [-0.200064, -2.139325, 0.129310, 1.254660], 34, 8),
  ([-0.041435, -0.026319, 0.030127, 0.008216], [-0.048067, -0.331577, 0.034205, 0.203898],
   10, [-0.225191, -2.203502, 0.138085, 1.305873], 27, 7),
  ([0.044306, 0.001133, 0.047624, -0.041916], [0.038764, -0.277062, 0.050675, 0.152535],
   13, [-0.102563, -1.883291, 0.144192, 1.243940], 28, 9),
  ([0.030500, 0.030794, 0.001533, -0.021420], [0.025462, -0.251922, 0.004997, 0.173243],
   13, [-0.114891, -1.892769, 0.102400, 1.266139], 30, 9),
  ([0.003816, -0.015673, -0.013093, -0.012550], [-0.002323, -0.306954, -0.009443, 0.182508],
   12, [-0.161553, -2.042734, 0.090018, 1.279272], 124, 8),
  ([0.012510, 0.039721, 0.027569, -0.027479], [0.007534, -0.248795, 0.030918, 0.167452],
   12, [-0.137485, -1.942716, 0.127508, 1.262576], 37, 9),
]  # fmt: skip


BATCH = 8  # every test steps 8 environments: one compiled reset and step per task
# Actions are float32 arrays throughout: a weakly typed Python float (jnp.full(s, 0.3))
# is another input type to jit, which would compile the step a second time.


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
  big = step(states, jnp.full((BATCH, 1), 5.0, jnp.float32))
  one = step(states, jnp.ones((BATCH, 1)))
  np.testing.assert_allclose(big.obs, one.obs, rtol=1e-6)


def test_swingup_observation_reward_never_done():
  env, step, reset, _ = task("swingup")
  assert env.observation_size == 5
  states = reset(jax.random.split(jax.random.PRNGKey(1), BATCH))
  for _ in range(50):
    states = step(states, jnp.full((8, 1), -1.0, jnp.float32))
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
    states = step(states, jnp.full((8, 1), 0.3, jnp.float32))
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


def cartpole_rollout(backend, force):
  """Steps until the first termination (per row) and every observation, under `force(t)` N."""
  _, step, _, _ = task("cartpole", backend)
  states = start_at("cartpole", [r[0] for r in CARTPOLE_PYBULLET], backend)
  ended, first_end, observations = np.zeros(BATCH, bool), np.zeros(BATCH, int), []
  for t in range(200):
    states = step(states, jnp.full((BATCH, 1), force(t) / 10.0, jnp.float32))  # in [-1, 1]
    observations.append(np.asarray(states.final_obs))
    done = np.asarray(states.terminated) > 0
    first_end[done & ~ended] = t + 1
    ended |= done
    if ended.all():
      break
  return first_end, np.array(observations)


# mjx, and the closed form the training loop's tests run on; not generalized, to keep the
# suite short: it reproduces the same numbers
# (`benchmarks/pybullet_reference.py --compare ... --backend generalized`).
@pytest.mark.parametrize("backend", ["mjx", "analytic"])
def test_cartpole_matches_pybullet(backend):
  env, step, _, _ = task("cartpole", backend)
  assert float(env.brax_env.dt) == pytest.approx(CARTPOLE_DT)
  states = step(start_at("cartpole", [r[0] for r in CARTPOLE_PYBULLET], backend), jnp.ones((8, 1)))
  np.testing.assert_allclose(states.obs, [r[1] for r in CARTPOLE_PYBULLET], atol=1e-5)
  steps, obs = cartpole_rollout(backend, lambda t: 10.0 * np.sin(0.2 * t))
  np.testing.assert_array_equal(steps, [r[2] for r in CARTPOLE_PYBULLET])
  np.testing.assert_allclose(obs[9], [r[3] for r in CARTPOLE_PYBULLET], atol=1e-4)
  steps, _ = cartpole_rollout(backend, lambda t: 0.0)  # the pole falls on its own
  assert np.all(np.abs(steps - [r[4] for r in CARTPOLE_PYBULLET]) <= 1), steps
  steps, _ = cartpole_rollout(backend, lambda t: 10.0)  # the cart leaves the track
  np.testing.assert_array_equal(steps, [r[5] for r in CARTPOLE_PYBULLET])


def test_the_closed_form_cartpole_steps_as_the_brax_pipeline():
  # The same bodies and the same semi-implicit Euler step: the same states to float32
  # rounding, over whole episodes (the pole falls well past 12 degrees in most of them).
  for force in (lambda t: 10.0 * np.sin(0.2 * t), lambda t: 0.0, lambda t: 10.0):
    mjx_steps, mjx_obs = cartpole_rollout("mjx", force)
    steps, obs = cartpole_rollout("analytic", force)
    np.testing.assert_array_equal(steps, mjx_steps)
    np.testing.assert_allclose(obs, mjx_obs, atol=1e-5)


@pytest.mark.parametrize("backend", ["mjx", "analytic"])
def test_cartpole_reset_reward_limits_and_force(backend):
  env, step, reset, _ = task("cartpole", backend)
  assert env.episode_length == 200 and env.observation_size == 4
  states = reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
  assert bool(jnp.all(jnp.abs(states.obs) <= 0.05 + 1e-7))
  assert float(jnp.std(states.obs)) > 0.015  # all four drawn, and really random
  # The force saturates at |a| = 1 (10 N): a = 5 moves like a = 1.
  big = step(states, jnp.full((BATCH, 1), 5.0, jnp.float32))
  one = step(states, jnp.ones((BATCH, 1)))
  np.testing.assert_allclose(big.obs, one.obs, rtol=1e-6)
  np.testing.assert_array_equal(one.reward, 1.0)
  # Done exactly past |x| = 0.4 m or |theta| = 12 degrees, from the stepped state.
  for _ in range(20):
    states = step(
      states, jnp.where(jnp.arange(BATCH)[:, None] % 2 == 0, 1.0, -0.3).astype(jnp.float32)
    )
    obs = np.asarray(states.final_obs)
    beyond = (np.abs(obs[:, 2]) > 0.4) | (np.abs(obs[:, 0]) > 12 * 2 * np.pi / 360)
    np.testing.assert_array_equal(np.asarray(states.terminated) > 0, beyond)
