"""The paper's tasks as Brax environments, with episodes, truncation and auto-reset.

`make_env(task, backend=...)` returns an `EpisodicEnv`: pure `reset(key)` and
`step(state, action)` functions over an `EnvState` pytree, safe to `jax.vmap` over
many agents. Episodes last at most `episode_length` steps; a real termination
(`terminated`) and a time limit (`truncated`) are kept apart, and the true last
observation of an episode is in `final_obs` (the learner bootstraps from it at
truncation), while `obs` already holds the first observation of the next episode.

Tasks (PyBullet originals -> Brax analogues):
  swingup          InvertedPendulumSwingupBulletEnv, rebuilt as PyBullet steps it on Brax's
                   inverted_pendulum model (`SwingUp`).
  double_pendulum  InvertedDoublePendulumBulletEnv, rebuilt as PyBullet steps it on Brax's
                   inverted_double_pendulum model (`DoublePendulum`).
  halfcheetah      HalfCheetahBulletEnv -> `halfcheetah`.
  ant              AntBulletEnv -> `ant`.
  cartpole         CartPoleContinuousBulletEnv (appendix), rebuilt from PyBullet's
                   cartpole.urdf and stepped as PyBullet steps it (`CartPole`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
from brax import envs as brax_envs
from brax import math as brax_math
from brax.envs import base as brax_base
from brax.io import mjcf
from etils import epath
from flax import struct

from experiments import compat
from experiments.config import ANALYTIC_BACKEND, BACKENDS, task_spec

__all__ = [
  "CARTPOLE_DT",
  "PYBULLET_BACKENDS",
  "PYBULLET_DT",
  "REBUILT_ENVS",
  "AnalyticCartPole",
  "CartPole",
  "DoublePendulum",
  "EnvState",
  "EpisodicEnv",
  "SwingUp",
  "make_env",
]

# PyBullet's pendulum scenes (pybullet_envs.gym_pendulum_envs): gravity 9.8, one physics
# step of 0.0165 s per env step.
PYBULLET_DT = 0.0165
PYBULLET_GRAVITY = 9.8


def _edit(xml: str, old: str, new: str, model: str) -> str:
  if old not in xml:
    raise RuntimeError(f"Brax's {model} changed; update the edit of {old!r}")
  return xml.replace(old, new)


# PyBullet's MJCF importer (pybullet 3.2.7, read with getDynamicsInfo / getJointInfo) keeps
# the geoms' masses but gives the poles other inertias than MuJoCo computes from the capsules,
# and ignores the joints' damping. The models are edited to PyBullet's values: explicit
# <inertial> elements for the poles (which needs inertiafromgeom="auto") and no damping.
_PYBULLET_DYNAMICS_EDITS = [
  ('inertiafromgeom="true"', 'inertiafromgeom="auto"'),
]


def _pybullet_system(model: str, edits: list[tuple[str, str]], timestep: float):
  """Brax's MJCF `model` with `edits`, PyBullet's gravity and the given physics step."""
  path = epath.resource_path("brax") / f"envs/assets/{model}"
  xml = path.read_text()
  for old, new in edits:
    xml = _edit(xml, old, new, model)
  sys = mjcf.loads(xml, asset_path=path.parent)
  return sys.tree_replace(
    {"opt.timestep": timestep, "opt.gravity": jnp.array([0.0, 0.0, -PYBULLET_GRAVITY])}
  )


# The backends on which the rebuilt pendulums reproduce PyBullet's numbers at one physics step
# of 0.0165 s (semi-implicit Euler, as PyBullet). Brax's spring and positional backends
# integrate differently and did not reproduce PyBullet's push test when tried during
# development (that check is not kept as a script), so they are refused for these tasks.
PYBULLET_BACKENDS = ("mjx", "generalized")


def _check_pybullet_backend(task: str, backend: str) -> None:
  if backend not in PYBULLET_BACKENDS:
    raise ValueError(
      f"{task} reproduces PyBullet's dynamics on the {' and '.join(PYBULLET_BACKENDS)} "
      f"backends only, got {backend!r}"
    )


class SwingUp(brax_base.PipelineEnv):
  """PyBullet's InvertedPendulumSwingupBulletEnv on Brax's inverted_pendulum model.

  As PyBullet (`pybullet_envs`, `robot_pendula.InvertedPendulumSwingup`): the same MJCF
  model (PyBullet's copy already has an unlimited hinge; Brax's is edited to match), gravity
  9.8, a control period of 0.0165 s with one physics step, a force of 100 clip(a, -1, 1) N
  on the slider, reset with the cart at rest at x = 0 and the pole hanging at
  3.1415 + U(-0.1, 0.1) rad (PyBullet's constant) with zero velocities, reward cos(angle)
  every step, no termination, observation [x, x_dot, cos, sin, angle_dot]. The slider keeps
  the model's range [-1, 1] m as joint limits (the rail's ends), as in PyBullet.
  """

  FORCE = 100  # N per unit action: the motor's gear in the model (ctrl = clip(a, -1, 1))

  def __init__(self, backend: str = "mjx", **kwargs: Any):
    edits = [
      *_PYBULLET_DYNAMICS_EDITS,
      ('<joint armature="0" damping="1" limited="true"/>', '<joint armature="0" limited="true"/>'),
      (
        '<geom fromto="0 0 0 0.001 0 0.6" name="cpole" size="0.049 0.3" type="capsule"/>',
        '<inertial pos="0.0005 0 0.3" mass="5.0186" diaginertia="0.26639 0.26654 0.02665"/>'
        '<geom fromto="0 0 0 0.001 0 0.6" name="cpole" size="0.049 0.3" type="capsule"/>',
      ),
      (
        '<joint axis="0 1 0" name="hinge" pos="0 0 0" range="-90 90" type="hinge"/>',
        '<joint axis="0 1 0" name="hinge" pos="0 0 0" limited="false" type="hinge"/>',
      ),
      (
        '<motor ctrllimited="true" ctrlrange="-3 3" gear="100" joint="slider" name="slide"/>',
        f'<motor ctrllimited="true" ctrlrange="-1 1" gear="{self.FORCE}" joint="slider"'
        ' name="slide"/>',
      ),
    ]
    _check_pybullet_backend("swingup", backend)
    sys = _pybullet_system("inverted_pendulum.xml", edits, PYBULLET_DT)
    super().__init__(sys=sys, backend=backend, n_frames=1, **kwargs)

  def reset(self, rng: jax.Array) -> brax_base.State:
    return self.reset_at(3.1415 + jax.random.uniform(rng, (1,), minval=-0.1, maxval=0.1))

  def reset_at(self, angles: jax.Array) -> brax_base.State:
    """The state with the cart at rest at x = 0 and the hinge at `angles` (shape (1,))."""
    q = jnp.concatenate([jnp.zeros(1), jnp.asarray(angles, jnp.float32)])
    pipeline_state = self.pipeline_init(q, jnp.zeros_like(q))
    obs = self._get_obs(pipeline_state)
    zero = jnp.zeros(())
    return brax_base.State(pipeline_state, obs, zero, zero, {}, {"time_out": zero})

  def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
    pipeline_state = self.pipeline_step(state.pipeline_state, jnp.clip(action, -1.0, 1.0))
    obs = self._get_obs(pipeline_state)
    reward = jnp.cos(pipeline_state.q[1])
    return state.replace(pipeline_state=pipeline_state, obs=obs, reward=reward)

  @property
  def observation_size(self) -> int:
    return 5

  def _get_obs(self, pipeline_state) -> jax.Array:
    x, angle = pipeline_state.q[0], pipeline_state.q[1]
    x_dot, angle_dot = pipeline_state.qd[0], pipeline_state.qd[1]
    return jnp.stack([x, x_dot, jnp.cos(angle), jnp.sin(angle), angle_dot])


class DoublePendulum(brax_base.PipelineEnv):
  """PyBullet's InvertedDoublePendulumBulletEnv on Brax's inverted_double_pendulum model.

  As PyBullet (`robot_pendula.InvertedDoublePendulum`, `gym_pendulum_envs`): the same MJCF
  model, gravity 9.8 (Brax's copy has 1e-5 sideways), a control period of 0.0165 s with one
  physics step, a force of 200 clip(a, -1, 1) N on the slider, reset with the cart at rest
  at x = 0 and both hinge angles U(-0.1, 0.1) rad with zero velocities. (x2, y2) is the
  position of the second pole's centre of mass (PyBullet's link position: the middle of
  that pole, so y2 + 0.3 is its tip's height). Observation [x, x_dot, x2, cos theta,
  sin theta, theta_dot, cos gamma, sin gamma, gamma_dot]; reward
  10 - 0.01 x2^2 - (y2 + 0.3 - 2)^2; the episode terminates when y2 + 0.3 <= 1.
  """

  FORCE = 200  # N per unit action: the motor's gear in the model (Brax's copy has 500)

  def __init__(self, backend: str = "mjx", **kwargs: Any):
    pole_inertia = '<inertial pos="0 0 0.3" mass="4.1987" diaginertia="0.21756 0.21756 0.02022"/>'
    edits = [
      *_PYBULLET_DYNAMICS_EDITS,
      ('<joint damping="0.05"/>', "<joint/>"),
      (
        '<geom fromto="0 0 0 0 0 0.6" name="cpole" size="0.045 0.3" type="capsule"/>',
        pole_inertia
        + '<geom fromto="0 0 0 0 0 0.6" name="cpole" size="0.045 0.3" type="capsule"/>',
      ),
      (
        '<geom fromto="0 0 0 0 0 0.6" name="cpole2"  size="0.045 0.3" type="capsule"/>',
        pole_inertia
        + '<geom fromto="0 0 0 0 0 0.6" name="cpole2"  size="0.045 0.3" type="capsule"/>',
      ),
      (
        '<motor ctrllimited="true" ctrlrange="-1 1" gear="500" joint="slider" name="slide"/>',
        f'<motor ctrllimited="true" ctrlrange="-1 1" gear="{self.FORCE}" joint="slider"'
        ' name="slide"/>',
      ),
    ]
    _check_pybullet_backend("double_pendulum", backend)
    sys = _pybullet_system("inverted_double_pendulum.xml", edits, PYBULLET_DT)
    super().__init__(sys=sys, backend=backend, n_frames=1, **kwargs)
    # pole2's centre of mass in its own frame (the body's inertial frame).
    self._pole2_com = jnp.asarray(self.sys.body_ipos[3])

  def reset(self, rng: jax.Array) -> brax_base.State:
    return self.reset_at(jax.random.uniform(rng, (2,), minval=-0.1, maxval=0.1))

  def reset_at(self, angles: jax.Array) -> brax_base.State:
    """The state with the cart at rest at x = 0 and the hinges at `angles` (shape (2,))."""
    q = jnp.concatenate([jnp.zeros(1), jnp.asarray(angles, jnp.float32)])
    pipeline_state = self.pipeline_init(q, jnp.zeros_like(q))
    obs, _, _ = self._observe(pipeline_state)
    zero = jnp.zeros(())
    return brax_base.State(pipeline_state, obs, zero, zero, {}, {"time_out": zero})

  def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
    pipeline_state = self.pipeline_step(state.pipeline_state, jnp.clip(action, -1.0, 1.0))
    obs, x2, y2 = self._observe(pipeline_state)
    reward = 10.0 - 0.01 * x2**2 - (y2 + 0.3 - 2.0) ** 2
    done = (y2 + 0.3 <= 1.0).astype(jnp.float32)
    return state.replace(pipeline_state=pipeline_state, obs=obs, reward=reward, done=done)

  @property
  def observation_size(self) -> int:
    return 9

  def pole2_position(self, pipeline_state) -> tuple[jax.Array, jax.Array]:
    """(x2, y2): the world x and height of the second pole's centre of mass.

    From the backend's link frame of pole2, which (like PyBullet's `getLinkState`, read
    by `pole2.pose()`) is computed at the start of the physics step, before the joints
    are integrated: one step behind the joint angles in the observation. PyBullet's
    observation, reward and termination use it so; matching it reproduces PyBullet's
    first observations to 1e-6 and its falls to a step
    (`benchmarks/pybullet_reference.py --compare`).
    """
    frame_pos, frame_rot = pipeline_state.x.pos[2], pipeline_state.x.rot[2]
    com = frame_pos + brax_math.rotate(self._pole2_com, frame_rot)
    return com[0], com[2]

  def _observe(self, pipeline_state):
    x, theta, gamma = pipeline_state.q[0], pipeline_state.q[1], pipeline_state.q[2]
    x_dot, theta_dot, gamma_dot = pipeline_state.qd[0], pipeline_state.qd[1], pipeline_state.qd[2]
    x2, y2 = self.pole2_position(pipeline_state)
    obs = jnp.stack(
      [
        x,
        x_dot,
        x2,
        jnp.cos(theta),
        jnp.sin(theta),
        theta_dot,
        jnp.cos(gamma),
        jnp.sin(gamma),
        gamma_dot,
      ]
    )
    return obs, x2, y2


# PyBullet's CartPoleBulletEnv (pybullet_envs/bullet/cartpole_bullet.py): p.setTimeStep(0.02),
# one physics step per env step.
CARTPOLE_DT = 0.02
CARTPOLE_FORCE = 10  # N per unit action: PyBullet's force_mag, the bound of its action space

# pybullet_data/cartpole.urdf as MJCF: a massless rail, a 1 kg cart on a prismatic joint
# (limits +-15 m) and a 0.1 kg pole on a hinge about y whose centre of mass is 0.5 m above the
# hinge. The URDF writes an inertia of 1.0 about every axis, but PyBullet's loadURDF (without
# URDF_USE_INERTIA_FROM_FILE) computes it from the collision boxes, and that is what it
# simulates (measured: one 10 N step changes theta_dot by -0.29 rad/s, as the box's inertia
# gives, not -0.009): the boxes' inertias are written here. No damping (the env sets the
# links' damping to 0), no contacts (PyBullet does not collide a body's own links and the scene
# has no ground). A 10 N motor: the action space is [-10, 10] N, the policy's [-1, 1] scaled.
_CARTPOLE_MJCF = f"""
<mujoco model="pybullet cartpole">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option gravity="0 0 -{PYBULLET_GRAVITY}" timestep="{CARTPOLE_DT}"/>
  <default><geom contype="0" conaffinity="0"/><joint armature="0" damping="0"/></default>
  <worldbody>
    <body name="cart" pos="0 0 0">
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-15 15"/>
      <inertial pos="0 0 0" mass="1"
                diaginertia="0.0241667 0.0241667 0.0416667"/>
      <geom name="cart" type="box" size="0.25 0.25 0.1"/>
      <body name="pole" pos="0 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0" limited="false"/>
        <inertial pos="0 0 0.5" mass="0.1" diaginertia="0.00835417 0.00835417 4.16667e-05"/>
        <geom name="pole" type="box" pos="0 0 0.5" size="0.025 0.025 0.5"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="slider" gear="{CARTPOLE_FORCE}" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


class CartPole(brax_base.PipelineEnv):
  """PyBullet's CartPoleContinuousBulletEnv-v0 on PyBullet's own cart-pole model.

  As PyBullet 3.2.7 (`pybullet_envs.bullet.cartpole_bullet`, `cartpole.urdf`, registered
  with 200 steps per episode): gravity 9.8, one physics step of 0.02 s per env step, a
  force of 10 clip(a, -1, 1) N on the cart (PyBullet's action space is [-10, 10] N and its
  env applies the action as the force unclipped: the scaling from the policy's [-1, 1] is
  ours), reward 1 every step, termination when |x| > 0.4 m or |theta| > 12 degrees, reset of
  (theta, theta_dot, x, x_dot) each U(-0.05, 0.05), observation (theta, theta_dot, x, x_dot).
  The 200-step time limit is the task's `episode_length` (`TaskSpec`).
  """

  FORCE = CARTPOLE_FORCE
  X_LIMIT = 0.4  # m
  THETA_LIMIT = 12 * 2 * 3.141592653589793 / 360  # rad, as PyBullet writes it

  def __init__(self, backend: str = "mjx", **kwargs: Any):
    _check_pybullet_backend("cartpole", backend)
    sys = mjcf.loads(_CARTPOLE_MJCF)
    super().__init__(sys=sys, backend=backend, n_frames=1, **kwargs)

  def reset(self, rng: jax.Array) -> brax_base.State:
    return self.reset_at(jax.random.uniform(rng, (4,), minval=-0.05, maxval=0.05))

  def reset_at(self, start: jax.Array) -> brax_base.State:
    """The state at `start` = (theta, theta_dot, x, x_dot), PyBullet's order."""
    theta, theta_dot, x, x_dot = jnp.asarray(start, jnp.float32)
    q, qd = jnp.stack([x, theta]), jnp.stack([x_dot, theta_dot])
    pipeline_state = self.pipeline_init(q, qd)
    zero = jnp.zeros(())
    obs = self._get_obs(pipeline_state)
    return brax_base.State(pipeline_state, obs, zero, zero, {}, {"time_out": zero})

  def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
    pipeline_state = self.pipeline_step(state.pipeline_state, jnp.clip(action, -1.0, 1.0))
    obs = self._get_obs(pipeline_state)
    theta, x = pipeline_state.q[1], pipeline_state.q[0]
    done = ((jnp.abs(x) > self.X_LIMIT) | (jnp.abs(theta) > self.THETA_LIMIT)).astype(jnp.float32)
    return state.replace(pipeline_state=pipeline_state, obs=obs, reward=jnp.ones(()), done=done)

  @property
  def observation_size(self) -> int:
    return 4

  def _get_obs(self, pipeline_state) -> jax.Array:
    q, qd = pipeline_state.q, pipeline_state.qd
    return jnp.stack([q[1], qd[1], q[0], qd[0]])


class AnalyticCartPole(brax_base.Env):
  """`CartPole` in closed form: the same cart-pole, stepped by its equations of motion.

  The bodies of `CartPole`'s model (a 1 kg cart; a 0.1 kg pole whose centre of mass is
  l = 0.5 m above the hinge, inertia I = 0.00835417 kg m^2 about it), its force, termination,
  reset and observation, but the physics is the Lagrangian of that two-body system solved
  for the accelerations,

    M x'' + m l cos(theta) theta'' = F + m l sin(theta) theta'^2
    m l cos(theta) x'' + (I + m l^2) theta'' = m g l sin(theta),

  with M = 1.1 kg, integrated by semi-implicit Euler over one 0.02 s step, as MuJoCo and
  PyBullet integrate (the slider's +-15 m limit is left out: episodes end at 0.4 m).
  `tests/test_pybullet_fidelity.py` checks it against the Brax pipeline's steps and
  PyBullet's numbers. Its
  program is a few dozen operations, where a Brax pipeline's step is thousands: the tests of
  the training loop run on it (`--backend analytic`), so they compile in seconds. Its
  `pipeline_state` is (x, theta, x_dot, theta_dot).
  """

  CART_MASS = 1.0  # kg
  POLE_MASS = 0.1  # kg
  POLE_COM = 0.5  # m from the hinge
  POLE_INERTIA = 0.00835417  # kg m^2 about the centre of mass (the MJCF's, PyBullet's)

  def reset(self, rng: jax.Array) -> brax_base.State:
    return self.reset_at(jax.random.uniform(rng, (4,), minval=-0.05, maxval=0.05))

  def reset_at(self, start: jax.Array) -> brax_base.State:
    """The state at `start` = (theta, theta_dot, x, x_dot), PyBullet's order."""
    theta, theta_dot, x, x_dot = jnp.asarray(start, jnp.float32)
    physics = jnp.stack([x, theta, x_dot, theta_dot])
    zero = jnp.zeros(())
    return brax_base.State(physics, self._get_obs(physics), zero, zero, {}, {"time_out": zero})

  def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
    x, theta, x_dot, theta_dot = state.pipeline_state
    force = CARTPOLE_FORCE * jnp.clip(action[0], -1.0, 1.0)
    m, ml = self.POLE_MASS, self.POLE_MASS * self.POLE_COM
    total, hinge_inertia = self.CART_MASS + m, self.POLE_INERTIA + ml * self.POLE_COM
    sin, cos = jnp.sin(theta), jnp.cos(theta)
    b_x = force + ml * sin * theta_dot**2
    b_theta = ml * PYBULLET_GRAVITY * sin
    det = total * hinge_inertia - (ml * cos) ** 2
    x_acc = (hinge_inertia * b_x - ml * cos * b_theta) / det
    theta_acc = (total * b_theta - ml * cos * b_x) / det
    # Semi-implicit Euler: the velocities first, then the positions with the new velocities.
    x_dot, theta_dot = x_dot + CARTPOLE_DT * x_acc, theta_dot + CARTPOLE_DT * theta_acc
    x, theta = x + CARTPOLE_DT * x_dot, theta + CARTPOLE_DT * theta_dot
    physics = jnp.stack([x, theta, x_dot, theta_dot])
    done = ((jnp.abs(x) > CartPole.X_LIMIT) | (jnp.abs(theta) > CartPole.THETA_LIMIT)).astype(
      jnp.float32
    )
    return state.replace(
      pipeline_state=physics, obs=self._get_obs(physics), reward=jnp.ones(()), done=done
    )

  @property
  def observation_size(self) -> int:
    return 4

  @property
  def action_size(self) -> int:
    return 1

  @property
  def backend(self) -> str:
    return ANALYTIC_BACKEND

  @property
  def dt(self) -> float:
    """Seconds per step."""
    return CARTPOLE_DT

  def _get_obs(self, physics: jax.Array) -> jax.Array:
    x, theta, x_dot, theta_dot = physics
    return jnp.stack([theta, theta_dot, x, x_dot])


# The PyBullet rebuilds, by the name `TaskSpec.env` gives them (every other task is one of
# Brax's own environments, by its registry name).
REBUILT_ENVS: dict[str, type[brax_base.PipelineEnv]] = {
  "SwingUp": SwingUp,
  "DoublePendulum": DoublePendulum,
  "CartPole": CartPole,
}


@struct.dataclass
class EnvState:
  """One environment's state between steps.

  Attributes:
    physics: the Brax state of the current episode.
    obs: the observation to act on (after an auto-reset: the new episode's first).
    reward: the reward of the last step.
    terminated: 1.0 if the last step ended the episode for real (no bootstrap).
    truncated: 1.0 if the last step hit the time limit without terminating.
    final_obs: the true observation after the last step (differs from `obs` only when
      the episode ended and was reset).
    episode_step: steps taken in the current episode (0 right after a reset).
    key: the PRNG key for the next reset.
  """

  physics: brax_base.State
  obs: jax.Array
  reward: jax.Array
  terminated: jax.Array
  truncated: jax.Array
  final_obs: jax.Array
  episode_step: jax.Array
  key: jax.Array


@dataclasses.dataclass(frozen=True)
class EpisodicEnv:
  """A Brax environment with episodes of at most `episode_length` steps and auto-reset."""

  task: str
  backend: str
  episode_length: int
  brax_env: brax_base.Env

  @property
  def observation_size(self) -> int:
    return int(self.brax_env.observation_size)

  @property
  def action_size(self) -> int:
    return int(self.brax_env.action_size)

  @property
  def action_low(self) -> jax.Array:
    return -jnp.ones(self.action_size)

  @property
  def action_high(self) -> jax.Array:
    return jnp.ones(self.action_size)

  def reset(self, key: jax.Array) -> EnvState:
    key, reset_key = jax.random.split(key)
    return self.from_physics(self.brax_env.reset(reset_key), key)

  def from_physics(self, physics: brax_base.State, key: jax.Array) -> EnvState:
    """An episode starting from a given Brax state (e.g. `brax_env.reset_at(angles)`)."""
    zero = jnp.zeros(())
    return EnvState(
      physics=physics,
      obs=physics.obs,
      reward=zero,
      terminated=zero,
      truncated=zero,
      final_obs=physics.obs,
      episode_step=jnp.zeros((), jnp.int32),
      key=key,
    )

  def step(self, state: EnvState, action: jax.Array) -> EnvState:
    """One step; an episode that ends is reset at once (a fresh random initial state)."""
    stepped, done, reset_key = self._advance(state, action)
    return self._restart(stepped, done, self._fresh(reset_key, state.physics.done))

  def step_many(self, states: EnvState, actions: jax.Array) -> EnvState:
    """`jax.vmap(step)` over a leading batch axis, resetting only when an episode ends.

    The same numbers as the vmapped `step` (the same keys draw the same initial states),
    but the fresh initial states are computed only on steps where some episode ended:
    under `vmap`, `step` computes a reset for every environment on every step.
    """
    stepped, done, reset_keys = jax.vmap(self._advance)(states, actions)

    def restart(stepped):
      fresh = jax.vmap(self._fresh)(reset_keys, states.physics.done)
      return jax.vmap(self._restart)(stepped, done, fresh)

    return jax.lax.cond(jnp.any(done), restart, lambda stepped: stepped, stepped)

  def _advance(self, state: EnvState, action: jax.Array) -> tuple[EnvState, jax.Array, jax.Array]:
    """The physics step and the episode's flags, before any reset."""
    physics = self.brax_env.step(state.physics, action)
    episode_step = state.episode_step + 1
    terminated = (physics.done > 0).astype(jnp.float32)
    truncated = ((episode_step >= self.episode_length) & (terminated == 0)).astype(jnp.float32)
    done = (terminated + truncated) > 0
    key, reset_key = jax.random.split(state.key)
    stepped = EnvState(
      physics=physics,
      obs=physics.obs,
      reward=physics.reward,
      terminated=terminated,
      truncated=truncated,
      final_obs=physics.obs,
      episode_step=episode_step.astype(jnp.int32),
      key=key,
    )
    return stepped, done, reset_key

  def _fresh(self, reset_key: jax.Array, done_like: jax.Array) -> brax_base.State:
    fresh = self.brax_env.reset(reset_key)
    # Brax's done flag belongs to the finished episode: the next one starts not-done.
    return fresh.replace(done=jnp.zeros_like(done_like))

  def _restart(self, stepped: EnvState, done: jax.Array, fresh: brax_base.State) -> EnvState:
    """Where `done`, the next episode starts from `fresh`; the flags stay this step's."""
    physics = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, stepped.physics)
    return stepped.replace(
      physics=physics,
      obs=physics.obs,
      episode_step=jnp.where(done, 0, stepped.episode_step).astype(jnp.int32),
    )


def make_env(
  task: str, backend: str | None = None, episode_length: int | None = None
) -> EpisodicEnv:
  """The named task on a Brax backend, with episodes and auto-reset.

  Args:
    task: one of `TASKS`: swingup, double_pendulum, halfcheetah, ant, cartpole.
    backend: one of `BACKENDS` (generalized, positional, spring, mjx; analytic: the
      cart-pole's closed-form physics, `AnalyticCartPole`), or None for the task's measured
      default (`DEFAULT_BACKENDS`).
    episode_length: the time limit, in steps, or None for the task's
      (`TaskSpec.episode_length`: 1000 as the paper, 200 for the cart-pole).

  Returns:
    An `EpisodicEnv`.

  Raises:
    ValueError: for an unknown task or backend, or a non-positive episode length; the
      message lists the valid values.
    compat.UnsupportedPhysicsError: if the installed MuJoCo and Brax do not work together
      (one line naming the versions installed and supported).
  """
  spec = task_spec(task)
  backend = spec.backend if backend is None else backend
  episode_length = spec.episode_length if episode_length is None else episode_length
  if backend not in BACKENDS:
    raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
  if int(episode_length) != episode_length or episode_length < 1:
    raise ValueError(f"episode_length must be a positive integer, got {episode_length}")
  if backend == ANALYTIC_BACKEND:
    if spec.env != "CartPole":
      raise ValueError(
        f"the {ANALYTIC_BACKEND!r} backend is the cart-pole's closed-form physics; "
        f"{task} runs on a Brax backend: {', '.join(b for b in BACKENDS if b != ANALYTIC_BACKEND)}"
      )
    return EpisodicEnv(task, backend, int(episode_length), AnalyticCartPole())
  compat.check_physics()
  with _mjx_models_on_a_local_device():
    if spec.env in REBUILT_ENVS:
      brax_env = REBUILT_ENVS[spec.env](backend=backend)
    else:
      brax_env = brax_envs.get_environment(spec.env, backend=backend)
  return EpisodicEnv(task, backend, int(episode_length), brax_env)


@contextlib.contextmanager
def _mjx_models_on_a_local_device():
  """Brax builds MJX's model with `mjx.put_model(mj)`, which places it on `jax.devices()[0]`:
  with several processes (`jax.distributed`) that is process 0's device, which the others
  cannot read, and their programs could not close over it. While an environment is built,
  the model goes to this process's first device instead (one process: the same device)."""
  if jax.process_count() == 1:
    yield
    return
  from mujoco import mjx

  put_model = mjx.put_model
  mjx.put_model = functools.partial(put_model, device=jax.local_devices()[0])
  try:
    yield
  finally:
    mjx.put_model = put_model
