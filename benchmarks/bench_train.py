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
from bench_update import timed

from experiments.config import StudyConfig, TaskConfig
from experiments.study import resolved
from experiments.train import make_train


def copy_bandwidth(n_floats: int) -> float:
  """Bytes/s of an elementwise negate of a carried float32 array (read + write)."""
  x = jnp.ones((n_floats,), jnp.float32)
  steps = 20
  run = jax.jit(lambda x: jax.lax.scan(lambda c, _: (-c, None), x, None, length=steps)[0])
  return 2 * 4 * n_floats / timed(run, (x,), 5, steps)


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


def breakdown(trainer, n_agents: int, steps: int = 50) -> list[tuple[str, float]]:
  """ms per step of the agent step's parts, each alone in a scan over `n_agents` agents."""
  import optax

  import tsoft_jax
  from experiments import agent as agent_lib
  from experiments import distributions
  from experiments import traces as traces_lib

  config = trainer.config
  networks = trainer.networks
  optimizer = agent_lib.make_optimizer(config.optimizer)
  obs_size, act_size = trainer.env.observation_size, trainer.env.action_size
  keys = jax.random.split(jax.random.PRNGKey(0), n_agents)
  states = jax.vmap(lambda k: agent_lib.init_agent(k, networks, optimizer, obs_size, 0.5))(keys)
  tr = agent_lib.Transition(
    obs=jnp.full((n_agents, obs_size), 0.1),
    action=jnp.full((n_agents, act_size), 0.2),
    reward=jnp.ones(n_agents),
    next_value=jnp.full((n_agents,), 0.2),
    terminated=jnp.zeros(n_agents),
    episode_end=jnp.zeros(n_agents),
  )
  method = tsoft_jax.preset("t-soft")

  def full(s):
    def one(a, t):
      # The whole per-step learning work: look-ahead at s_{t+1} and the update at s_t.
      ahead = agent_lib.look_ahead(networks, a.target, t.obs, t.obs, jax.random.PRNGKey(0))
      return agent_lib.agent_step(networks, optimizer, config.agent, method, a, t, ahead.baseline)[
        0
      ]

    return jax.vmap(one)(s, tr)

  def grads(s):
    def one(a, t):
      value_fn = lambda p: networks.value.apply({"params": p}, t.obs)
      gv = jax.grad(value_fn)(a.params["value"])
      gp = jax.grad(
        lambda p: distributions.log_prob(networks.policy.apply({"params": p}, t.obs), t.action)
      )(a.params["policy"])
      params = jax.tree.map(lambda p, g: p + 1e-6 * g, a.params, {"value": gv, "policy": gp})
      return a.replace(params=params)

    return jax.vmap(one)(s, tr)

  def optimizer_step(s):
    def one(a):
      updates, opt_state = optimizer.update(a.params, a.opt_state, a.params)
      return a.replace(params=optax.apply_updates(a.params, updates), opt_state=opt_state)

    return jax.vmap(one)(s)

  def target_update(s):
    def one(a):
      target, tsoft = tsoft_jax.tsoft_incremental_update(a.params, a.target, a.tsoft, 0.5, 1.0)
      return a.replace(target=target, tsoft=tsoft)

    return jax.vmap(one)(s)

  def trace_update(s):
    def one(a):
      new, _, _ = traces_lib.update_traces(
        a.traces, a.params, jnp.float32(0.01), gamma=0.99, lambda1=0.5, lambda2=0.95, kappa=10.0
      )
      return a.replace(traces=new)

    return jax.vmap(one)(s)

  rows = []
  for name, fn in (
    ("whole agent step (no physics)", full),
    ("forward + backward of both networks", grads),
    ("TLaProp step + apply", optimizer_step),
    ("t-soft update of both targets", target_update),
    ("eligibility traces", trace_update),
  ):
    run = jax.jit(
      lambda c, fn=fn: jax.lax.scan(lambda c, _: (fn(c), None), c, None, length=steps)[0]
    )
    rows.append((name, timed(run, (states,), 3, steps) * 1e3))
  return rows


def print_profile(run_chunk, carry, methods, steps: int, top: int = 12) -> None:
  """Traces one chunk and prints each op kind's share of the traced op time.

  The tracer slows every op down, so read the shares, not the absolute times.
  """
  import collections
  import gzip
  import json
  import re
  import tempfile
  from pathlib import Path

  with tempfile.TemporaryDirectory() as trace_dir:
    jax.profiler.start_trace(trace_dir)
    jax.block_until_ready(run_chunk(carry, methods))
    jax.profiler.stop_trace()
    trace_file = sorted(Path(trace_dir).rglob("*.trace.json.gz"))[-1]
    with gzip.open(trace_file) as f:
      events = json.load(f)["traceEvents"]
  totals = collections.defaultdict(float)
  for event in events:
    name = event.get("name", "")
    if event.get("ph") == "X" and not name.startswith(("Thunk", "$", "Pjit", "Common", "while")):
      totals[re.sub(r"\.\d+$", "", name)] += event["dur"]
  whole = sum(totals.values())
  print(f"\njax.profiler, one chunk of {steps} steps: op kinds by share of traced op time")
  print("| op kind | share |\n|---|---:|")
  for name, dur in sorted(totals.items(), key=lambda kv: -kv[1])[:top]:
    print(f"| {name} | {dur / whole:.1%} |")


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--task", default="ant")
  parser.add_argument("--backend", default=None)
  parser.add_argument("--seeds", type=int, default=10)
  parser.add_argument("--steps", type=int, default=200, help="env steps per timed chunk")
  parser.add_argument(
    "--profile", action="store_true",
    help="also trace one chunk with jax.profiler and print the ops that take the most time",
  )  # fmt: skip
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
  step_ms = 1e3 * n_agents / train_rate
  physics_ms = 1e3 * n_agents / physics
  print(f"\nwhere one step of all {n_agents} agents goes (each part alone, same batch):")
  print("| part | ms per step |\n|---|---:|")
  print(f"| the whole training step (measured above) | {step_ms:.1f} |")
  print(f"| physics only (measured above) | {physics_ms:.1f} |")
  for name, ms in breakdown(trainer, n_agents):
    print(f"| {name} | {ms:.1f} |")
  print(f"| memory floor (measured above) | {1e3 * n_agents / floor_rate:.1f} |")
  if args.profile:
    print_profile(run_chunk, carry, methods, args.steps)


if __name__ == "__main__":
  main()
