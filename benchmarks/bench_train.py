"""Training speed of the whole study program against its two floors, in one run.

On one task (default Ant) with 40 agents (4 methods x 10 seeds), it measures:
  training      agent-steps/s of the compiled chunk (act, physics, learn, both targets);
  physics-only  env steps/s of the same environments at the same batch, random actions;
  memory floor  the bytes one agent step must move at the least -- parameters, targets,
                traces (e, r) and optimizer state (m, v, v_max) read and written once --
                over a copy bandwidth measured in the same run, as agent-steps/s;
  compile       seconds to compile the chunk.

  python benchmarks/bench_train.py [--task ant] [--seeds 10] [--steps 200]
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.config import TaskConfig
from experiments.study import resolved
from experiments.train import StudyConfig, make_train


def copy_bandwidth(n_floats: int) -> float:
  """Bytes/s of an elementwise negate of a carried float32 array (read + write)."""
  x = jnp.ones((n_floats,), jnp.float32)
  steps = 20
  run = jax.jit(lambda x: jax.lax.scan(lambda c, _: (-c, None), x, None, length=steps)[0])
  jax.block_until_ready(run(x))
  times = []
  for _ in range(5):
    start = time.perf_counter()
    jax.block_until_ready(run(x))
    times.append(time.perf_counter() - start)
  return 2 * 4 * n_floats * steps / float(np.median(times))


def physics_rate(env, n_envs: int, steps: int) -> float:
  def run(key):
    states = jax.vmap(env.reset)(jax.random.split(key, n_envs))

    def body(states, k):
      actions = jax.random.uniform(k, (n_envs, env.action_size), minval=-1, maxval=1)
      return jax.vmap(env.step)(states, actions), None

    return jax.lax.scan(body, states, jax.random.split(key, steps))[0].obs

  compiled = jax.jit(run)
  jax.block_until_ready(compiled(jax.random.PRNGKey(0)))
  times = []
  for rep in range(3):
    start = time.perf_counter()
    jax.block_until_ready(compiled(jax.random.PRNGKey(rep + 1)))
    times.append(time.perf_counter() - start)
  return n_envs * steps / float(np.median(times))


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--task", default="ant")
  parser.add_argument("--backend", default=None)
  parser.add_argument("--seeds", type=int, default=10)
  parser.add_argument("--steps", type=int, default=200, help="env steps per timed chunk")
  args = parser.parse_args()

  config = resolved(
    StudyConfig(
      task=TaskConfig(args.task, args.backend, episodes=10_000),
      seeds=args.seeds,
      chunk_steps=args.steps,
    )
  )
  trainer = make_train(config)
  seeds, methods = config.agent_inputs()
  n_agents = len(config.grid)
  carry = jax.jit(trainer.init)(seeds, methods)

  start = time.perf_counter()
  run_chunk = jax.jit(trainer.run_chunk, donate_argnums=0).lower(carry, methods).compile()
  compile_s = time.perf_counter() - start
  carry = run_chunk(carry, methods)
  jax.block_until_ready(carry)
  times = []
  for _ in range(3):
    start = time.perf_counter()
    carry = run_chunk(carry, methods)
    jax.block_until_ready(carry)
    times.append(time.perf_counter() - start)
  train_rate = n_agents * args.steps / float(np.median(times))

  physics = physics_rate(trainer.env, n_agents, args.steps)

  one = jax.tree.map(lambda x: x[0], carry.agent)
  n_params = sum(x.size for x in jax.tree.leaves(one.params))
  # params, targets, e, r, m, v, v_max: 7 float32 arrays of n_params, read and written once.
  floor_bytes = 7 * 2 * 4 * n_params
  bandwidth = copy_bandwidth(max(n_agents * n_params * 7, 1 << 22))
  floor_rate = bandwidth / floor_bytes

  print(
    f"# bench_train  {datetime.date.today()}  {platform.node()}  jax {jax.__version__}"
    f"  devices {jax.devices()}"
  )
  print(f"task {config.task.task}, backend {config.task.backend}, {n_agents} agents, "
        f"{n_params:,} parameters per agent (value + policy)")  # fmt: skip
  print("| quantity | value |\n|---|---:|")
  print(f"| training agent-steps/s | {train_rate:,.0f} |")
  print(f"| physics-only env steps/s (same batch) | {physics:,.0f} |")
  print(f"| training / physics-only | {train_rate / physics:.1%} |")
  print(f"| memory floor: bytes per agent step | {floor_bytes / 1e6:.2f} MB |")
  print(f"| copy bandwidth | {bandwidth / 1e9:.1f} GB/s |")
  print(f"| memory-floor agent-steps/s | {floor_rate:,.0f} |")
  print(f"| training / memory floor | {train_rate / floor_rate:.1%} |")
  print(f"| compile (chunk) | {compile_s:.1f} s |")


if __name__ == "__main__":
  main()
