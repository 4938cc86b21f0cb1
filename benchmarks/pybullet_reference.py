"""The PyBullet numbers that tests/test_pybullet_fidelity.py records, and ours beside them.

Run with `--pybullet` in a scratch virtual environment that has PyBullet (not a project
dependency):

  python3 -m venv /tmp/pyb && /tmp/pyb/bin/pip install pybullet==3.2.7 gym==0.23.1 "setuptools<70"
  /tmp/pyb/bin/python -m benchmarks.pybullet_reference --pybullet /tmp/pybullet.json

It records, for seeds 0-7 of InvertedPendulumSwingupBulletEnv-v0 and
InvertedDoublePendulumBulletEnv-v0: the reset angles PyBullet drew, the velocity change after
one step of a = +1, the cart travel after ten, and for the double pendulum the steps until
done with a = 0, the mean reward per step until then, and the first observation and reward.
For CartPoleContinuousBulletEnv-v0: the reset state, the observation after one step of +10 N,
and the steps until done (and the 10th observation) under 10 sin(0.2 t) N, 0 N and +10 N.
Then, in the project's environment,

  python -m benchmarks.pybullet_reference --compare /tmp/pybullet.json [--backend generalized]

replays the same starts through `experiments.envs.make_env` and prints both side by side.
"""

from __future__ import annotations

import argparse
import json
import math

SWINGUP, DOUBLE = "InvertedPendulumSwingupBulletEnv-v0", "InvertedDoublePendulumBulletEnv-v0"
CARTPOLE = "CartPoleContinuousBulletEnv-v0"
# The cart-pole's test forces in N, by step t (PyBullet's action is the force).
CARTPOLE_FORCES = {
  "sine": lambda t: 10.0 * math.sin(0.2 * t),
  "zero": lambda t: 0.0,
  "push": lambda t: 10.0,
}


def measure_pybullet(seeds: int = 8) -> dict:
  import gym
  import numpy as np
  import pybullet_envs  # noqa: F401  (registers the environments)

  out = {}
  for name in (SWINGUP, DOUBLE):
    env = gym.make(name)
    rows = []
    for seed in range(seeds):
      env.seed(seed)
      obs = env.reset()
      robot = env.unwrapped.robot
      angles = [robot.j1.current_position()[0]]
      if hasattr(robot, "j2"):
        angles.append(robot.j2.current_position()[0])
      after, *_ = env.step(np.array([1.0]))
      row = {"q": angles, "dv": float(after[1] - obs[1])}
      for _ in range(9):
        after, *_ = env.step(np.array([1.0]))
      row["travel"] = float(after[0] - obs[0])
      if name == DOUBLE:
        env.seed(seed)
        env.reset()
        steps, total, first = 0, 0.0, None
        while True:
          obs, reward, done, _ = env.step(np.array([0.0]))
          steps, total = steps + 1, total + reward
          first = first or (obs.tolist(), float(reward))
          if done or steps >= 1000:
            break
        row.update(fall=steps, rps=total / steps, first_obs=first[0], first_reward=first[1])
      rows.append(row)
    out[name] = rows
  env = gym.make(CARTPOLE)
  rows = []
  for seed in range(seeds):
    env.seed(seed)
    start = env.reset()
    after, *_ = env.step(np.array([10.0]))
    row = {"start": start.tolist(), "push1": after.tolist()}
    for name, force in CARTPOLE_FORCES.items():
      env.seed(seed)
      env.reset()
      observations, done = [], False
      while not done:
        obs, _, done, _ = env.step(np.array([force(len(observations))]))
        observations.append(obs.tolist())
      row[name] = {"steps": len(observations), "obs10": observations[min(9, len(observations) - 1)]}
    rows.append(row)
  out[CARTPOLE] = rows
  return out


def compare(reference: dict, backend: str) -> None:
  import jax
  import jax.numpy as jnp
  import numpy as np

  from experiments.envs import make_env

  for task, name in (("swingup", SWINGUP), ("double_pendulum", DOUBLE)):
    env = make_env(task, backend=backend)
    step = jax.jit(env.step)
    print(f"\n{task} ({backend}): ours vs PyBullet")
    for row in reference[name]:
      start = env.from_physics(env.brax_env.reset_at(jnp.asarray(row["q"])), jax.random.key(0))
      state = step(start, jnp.ones(1))
      dv = float(state.obs[1])
      for _ in range(9):
        state = step(state, jnp.ones(1))
      line = (
        f"  q={np.round(row['q'], 3)}  dv {dv:.4f} / {row['dv']:.4f}"
        f"  travel {float(state.obs[0]):.4f} / {row['travel']:.4f}"
      )
      if task == "double_pendulum":
        state, steps, total = start, 0, 0.0
        while True:
          state = step(state, jnp.zeros(1))
          steps, total = steps + 1, total + float(state.reward)
          if steps == 1:
            diff = np.max(np.abs(np.asarray(state.final_obs) - np.array(row["first_obs"])))
          if float(state.terminated) or steps >= 1000:
            break
        line += (
          f"  fall {steps} / {row['fall']}  reward/step {total / steps:.3f} / {row['rps']:.3f}"
          f"  first obs max diff {diff:.1e}"
        )
      print(line, flush=True)

  env = make_env("cartpole", backend=backend)
  step = jax.jit(env.step)
  print(f"\ncartpole ({backend}): ours vs PyBullet (steps until done under each force)")
  for row in reference[CARTPOLE]:
    start = env.from_physics(env.brax_env.reset_at(jnp.asarray(row["start"])), jax.random.key(0))
    diff = np.max(np.abs(np.asarray(step(start, jnp.ones(1)).obs) - np.array(row["push1"])))
    line = f"  start {np.round(row['start'], 3)}  one push: max diff {diff:.1e}"
    for name, force in CARTPOLE_FORCES.items():
      state, observations = start, []
      while not (observations and (float(state.terminated) or float(state.truncated))):
        state = step(state, jnp.array([force(len(observations)) / 10.0]))
        observations.append(np.asarray(state.final_obs))
      obs10 = observations[min(9, len(observations) - 1)]
      line += (
        f"  {name} {len(observations)} / {row[name]['steps']}"
        f" (obs10 diff {np.max(np.abs(obs10 - np.array(row[name]['obs10']))):.1e})"
      )
    print(line, flush=True)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  group = parser.add_mutually_exclusive_group(required=True)
  group.add_argument("--pybullet", metavar="JSON", help="measure PyBullet, write JSON there")
  group.add_argument("--compare", metavar="JSON", help="replay a --pybullet output here")
  parser.add_argument("--backend", default="mjx", choices=("mjx", "generalized"))
  args = parser.parse_args()
  if args.pybullet:
    # A file, not stdout: PyBullet's native code prints to stdout.
    with open(args.pybullet, "w") as f:
      json.dump(measure_pybullet(), f, indent=1)
  else:
    from experiments.compat import exit_if_unsupported

    exit_if_unsupported()
    with open(args.compare) as f:
      compare(json.load(f), args.backend)


if __name__ == "__main__":
  main()
