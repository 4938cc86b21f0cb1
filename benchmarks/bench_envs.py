"""Physics throughput and stability of each task on each Brax backend, on this CPU.

For every task x backend x batch (1, 16, 40, 128 environments, vmapped) it runs a jitted
`lax.scan` of random uniform actions through `experiments.envs.make_env` (auto-reset
included) and prints env steps/s, the compile time, and two stability figures over the
rollout: the fraction of steps with a non-finite observation and the largest |observation|.
It also runs the zero action on 16 envs and reports how often episodes terminate then
(a physics glitch shows up as terminations with nothing pushing the system).

  python -m benchmarks.bench_envs                      # everything (~30 min on 2 cores)
  python -m benchmarks.bench_envs --tasks swingup --backends generalized,spring
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.compat import exit_if_unsupported
from experiments.config import BACKENDS, TASKS
from experiments.envs import make_env

BATCHES = (1, 16, 40, 128)


def rollout_fn(env, n_envs: int, steps: int, zero_action: bool = False):
  def run(key):
    keys = jax.random.split(key, n_envs + 1)
    states = jax.vmap(env.reset)(keys[1:])

    def body(carry, step_key):
      states = carry
      if zero_action:
        actions = jnp.zeros((n_envs, env.action_size))
      else:
        actions = jax.random.uniform(step_key, (n_envs, env.action_size), minval=-1, maxval=1)
      states = jax.vmap(env.step)(states, actions)
      finite = jnp.all(jnp.isfinite(states.final_obs), axis=-1)
      biggest = jnp.max(jnp.where(jnp.isfinite(states.final_obs), jnp.abs(states.final_obs), 0))
      return states, (jnp.mean(1.0 - finite), biggest, jnp.mean(states.terminated))

    _, (nonfinite, biggest, terminated) = jax.lax.scan(
      body, states, jax.random.split(keys[0], steps)
    )
    return jnp.mean(nonfinite), jnp.max(biggest), jnp.mean(terminated)

  return jax.jit(run)


def measure(task: str, backend: str, n_envs: int) -> dict:
  env = make_env(task, backend)
  steps = max(100, min(1000, 16000 // n_envs))
  run = rollout_fn(env, n_envs, steps)
  start = time.perf_counter()
  compiled = run.lower(jax.random.PRNGKey(0)).compile()
  compile_s = time.perf_counter() - start
  jax.block_until_ready(compiled(jax.random.PRNGKey(1)))
  times = []
  for rep in range(3):
    start = time.perf_counter()
    nonfinite, biggest, terminated = jax.block_until_ready(compiled(jax.random.PRNGKey(2 + rep)))
    times.append(time.perf_counter() - start)
  return {
    "task": task,
    "backend": backend,
    "envs": n_envs,
    "steps_per_s": n_envs * steps / float(np.median(times)),
    "compile_s": compile_s,
    "nonfinite": float(nonfinite),
    "max_abs_obs": float(biggest),
    "terminated": float(terminated),
  }


def zero_action_terminations(task: str, backend: str) -> float:
  env = make_env(task, backend)
  _, _, terminated = rollout_fn(env, 16, 300, zero_action=True)(jax.random.PRNGKey(0))
  return float(terminated)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--tasks", default=",".join(TASKS))
  parser.add_argument("--backends", default=",".join(BACKENDS))
  parser.add_argument("--batches", default=",".join(map(str, BATCHES)))
  args = parser.parse_args()
  exit_if_unsupported()  # one line, not a traceback from inside Brax
  print(
    f"# bench_envs  {datetime.date.today()}  {platform.node()}  jax {jax.__version__}"
    f"  devices {jax.devices()}"
  )
  print(
    "| task | backend | envs | env steps/s | compile s | non-finite steps | max abs obs"
    " | terminations/step (random) | terminations/step (zero action) |"
  )
  print("|---|---|---:|---:|---:|---:|---:|---:|---:|", flush=True)
  for task in args.tasks.split(","):
    for backend in args.backends.split(","):
      try:
        zero = zero_action_terminations(task, backend)
      except ValueError as e:  # a pairing make_env rejects (a rebuild on another pipeline)
        print(f"| {task} | {backend} | not run: {e} |||||||", flush=True)
        continue
      for n_envs in map(int, args.batches.split(",")):
        r = measure(task, backend, n_envs)
        print(
          f"| {task} | {backend} | {n_envs} | {r['steps_per_s']:,.0f} | {r['compile_s']:.1f} |"
          f" {r['nonfinite']:.4f} | {r['max_abs_obs']:.3g} | {r['terminated']:.4f} |"
          f" {zero:.4f} |",
          flush=True,
        )


if __name__ == "__main__":
  main()
