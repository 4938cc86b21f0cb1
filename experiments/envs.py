"""The paper's tasks as Brax environments, with episodes, truncation and auto-reset.

`make_env(task, backend=...)` returns an `EpisodicEnv`: pure `reset(key)` and
`step(state, action)` functions over an `EnvState` pytree, safe to `jax.vmap` over
many agents. Episodes last at most `episode_length` steps; a real termination
(`terminated`) and a time limit (`truncated`) are kept apart, and the true last
observation of an episode is in `final_obs` (the learner bootstraps from it at
truncation), while `obs` already holds the first observation of the next episode.

Tasks (PyBullet originals -> Brax analogues):
  swingup          InvertedPendulumSwingupBulletEnv: cart-pole swing-up built here on
                   Brax's inverted_pendulum model (see `SwingUp`).
  double_pendulum  InvertedDoublePendulumBulletEnv -> `inverted_double_pendulum`.
  halfcheetah      HalfCheetahBulletEnv -> `halfcheetah`.
  ant              AntBulletEnv -> `ant`.
  cartpole         CartPoleContinuousBulletEnv (appendix) -> `inverted_pendulum`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
from brax import envs as brax_envs
from brax.envs import base as brax_base
from brax.envs import inverted_pendulum
from brax.io import mjcf
from etils import epath
from flax import struct

BACKENDS = ("generalized", "positional", "spring", "mjx")

# Chosen by measuring physics throughput and stability on the 2-core CPU
# (benchmarks/bench_envs.py; table and reasoning in benchmarks/RESULTS.md): the fastest
# backend at 40 envs whose rollouts stay bounded and show no spurious terminations.
DEFAULT_BACKENDS: dict[str, str] = {
  "swingup": "mjx",
  "double_pendulum": "mjx",
  "halfcheetah": "spring",
  "ant": "spring",
  "cartpole": "mjx",
}


class SwingUp(inverted_pendulum.InvertedPendulum):
  """Cart-pole swing-up on Brax's inverted_pendulum model.

  As PyBullet's InvertedPendulumSwingupBulletEnv: the pole starts hanging down
  (angle pi, plus uniform noise of +-0.1 rad on the angle and +-0.1 m on the cart, and
  +-0.01 on the velocities), the reward is cos(angle) every step (1 upright, -1 hanging),
  there is no termination, and the observation is [x, x_dot, cos, sin, angle_dot].

  Choices (documented in the README): the pole's hinge is unlimited (the model's
  +-90 degree range would forbid hanging down); the cart keeps the model's slider
  range of [-1, 1] m, so the rail's ends are joint limits of the physics backend and
  the cart cannot leave the rail; the action in [-1, 1] is scaled to the motor's
  control range [-3, 3] (gear 100), as in Brax's inverted_pendulum.
  """

  def __init__(self, backend: str = "generalized", **kwargs: Any):
    path = epath.resource_path("brax") / "envs/assets/inverted_pendulum.xml"
    xml = path.read_text()
    hinge = '<joint axis="0 1 0" name="hinge" pos="0 0 0" range="-90 90" type="hinge"/>'
    if hinge not in xml:
      raise RuntimeError("Brax's inverted_pendulum.xml changed; update SwingUp's hinge edit")
    xml = xml.replace(
      hinge, '<joint axis="0 1 0" name="hinge" pos="0 0 0" limited="false" type="hinge"/>'
    )
    sys = mjcf.loads(xml, asset_path=path.parent)
    # dt = 0.04 s on every backend. Brax's own inverted_pendulum steps the generalized
    # backend at 0.02 s x 2, which blows up here once the free-spinning pole and the
    # cart's hard rail limits meet at speed (benchmarks/bench_envs.py: 77% non-finite
    # steps under random actions); 0.01 s x 4 stays finite.
    timestep, n_frames = {"generalized": (0.01, 4), "mjx": (0.02, 2)}.get(backend, (0.005, 8))
    sys = sys.tree_replace({"opt.timestep": timestep})
    kwargs["n_frames"] = kwargs.get("n_frames", n_frames)
    brax_base.PipelineEnv.__init__(self, sys=sys, backend=backend, **kwargs)

  def reset(self, rng: jax.Array) -> brax_base.State:
    rng_q, rng_qd = jax.random.split(rng)
    noise = jax.random.uniform(rng_q, (2,), minval=-0.1, maxval=0.1)
    q = jnp.array([0.0, math.pi]) + noise
    qd = jax.random.uniform(rng_qd, (2,), minval=-0.01, maxval=0.01)
    pipeline_state = self.pipeline_init(q, qd)
    obs = self._get_obs(pipeline_state)
    zero = jnp.zeros(())
    return brax_base.State(pipeline_state, obs, zero, zero, {}, {"time_out": zero})

  def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
    low = self.sys.actuator.ctrl_range[:, 0]
    high = self.sys.actuator.ctrl_range[:, 1]
    ctrl = (action + 1) * (high - low) * 0.5 + low
    pipeline_state = self.pipeline_step(state.pipeline_state, ctrl)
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


_BRAX_NAMES = {
  "double_pendulum": "inverted_double_pendulum",
  "halfcheetah": "halfcheetah",
  "ant": "ant",
  "cartpole": "inverted_pendulum",
}
TASKS = ("swingup", *_BRAX_NAMES)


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
  brax_env: brax_base.PipelineEnv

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
    physics = self.brax_env.reset(reset_key)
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
    physics = self.brax_env.step(state.physics, action)
    episode_step = state.episode_step + 1
    terminated = (physics.done > 0).astype(jnp.float32)
    truncated = ((episode_step >= self.episode_length) & (terminated == 0)).astype(jnp.float32)
    done = (terminated + truncated) > 0
    key, reset_key = jax.random.split(state.key)
    fresh = self.brax_env.reset(reset_key)
    # Brax's done flag belongs to the finished episode: the next one starts not-done.
    fresh = fresh.replace(done=jnp.zeros_like(physics.done))
    next_physics = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, physics)
    return EnvState(
      physics=next_physics,
      obs=next_physics.obs,
      reward=physics.reward,
      terminated=terminated,
      truncated=truncated,
      final_obs=physics.obs,
      episode_step=jnp.where(done, 0, episode_step).astype(jnp.int32),
      key=key,
    )


def make_env(task: str, backend: str | None = None, episode_length: int = 1000) -> EpisodicEnv:
  """The named task on a Brax backend, with episodes and auto-reset.

  Args:
    task: one of `TASKS`: swingup, double_pendulum, halfcheetah, ant, cartpole.
    backend: one of `BACKENDS` (generalized, positional, spring, mjx), or None for
      the task's measured default (`DEFAULT_BACKENDS`).
    episode_length: the time limit, in steps (the paper: 1000).

  Returns:
    An `EpisodicEnv`.

  Raises:
    ValueError: for an unknown task or backend, or a non-positive episode length; the
      message lists the valid values.
  """
  if task not in TASKS:
    raise ValueError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
  backend = DEFAULT_BACKENDS[task] if backend is None else backend
  if backend not in BACKENDS:
    raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
  if int(episode_length) != episode_length or episode_length < 1:
    raise ValueError(f"episode_length must be a positive integer, got {episode_length}")
  if task == "swingup":
    brax_env = SwingUp(backend=backend)
  else:
    brax_env = brax_envs.get_environment(_BRAX_NAMES[task], backend=backend)
  return EpisodicEnv(task, backend, int(episode_length), brax_env)
