"""Training speed of the whole study program against its two floors, in one run.

On one task (default Ant) with 40 agents (4 methods x 10 seeds), it measures:
  training      agent-steps/s of the compiled chunk (act, physics, learn, both targets),
                with the agents sharded over all devices (`engine.agent_sharding`) and, in
                the same process, on one device;
  physics-only  env steps/s of the same environments at the same batch and sharding,
                random actions, stepped as the training program steps them
                (`EpisodicEnv.step_many`: a reset only when an episode ends);
  memory floor  the bytes one agent step must move at the least -- parameters, targets,
                traces (e, r) and optimizer state (m, v, v_max) read and written once --
                over a copy bandwidth measured in the same run, as agent-steps/s;
  compile       seconds to compile the chunk;
and where one step's time goes (each part alone, one device).

  python -m benchmarks.bench_train [--task ant] [--seeds 10] [--steps 200] [--cpu-devices N]
  python -m benchmarks.bench_train --scaling 8,40,160,640   # cost against the agent count
  python -m benchmarks.bench_train --grid                   # the paper's full grid, per task
  python -m benchmarks.bench_train --partitions             # per-device programs against one
                                                            # partitioned program
  python -m benchmarks.bench_train --packed-state           # learning passes: pytree vs packed
  python -m benchmarks.bench_train --gamma --seeds 4        # the policy's chi-square draw:
                                                            # standard_gamma vs jax.random.gamma

Before JAX starts it sets the CPU flags the CLI sets (experiments/xla_flags.py), with
`--cpu-devices` (default: the number of cores) XLA's host device count; a flag that
`XLA_FLAGS` already names is left as the caller set it.
"""

from __future__ import annotations

import sys


def _early_cpu_flags(argv: list[str]) -> None:
  # Before jax is imported: the CPU device count is fixed when the backend starts.
  from experiments.xla_flags import apply_cpu_flags

  cores = None
  for i, arg in enumerate(argv):
    if arg == "--cpu-devices" and i + 1 < len(argv):
      cores = int(argv[i + 1])
    elif arg.startswith("--cpu-devices="):
      cores = int(arg.split("=", 1)[1])
  apply_cpu_flags(cores=cores)


if __name__ == "__main__":
  _early_cpu_flags(sys.argv[1:])

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.bench_update import timed, timed_chunk  # noqa: E402
from experiments.compat import exit_if_unsupported  # noqa: E402
from experiments.config import TASK_EPISODES, StudyConfig, TaskConfig  # noqa: E402
from experiments.engine import agent_sharding, per_device  # noqa: E402
from experiments.study import resolved  # noqa: E402
from experiments.train import make_train  # noqa: E402


def copy_bandwidth(n_floats: int) -> float:
  """Bytes/s of an elementwise negate of a carried float32 array (read + write)."""
  x = jnp.ones((n_floats,), jnp.float32)
  steps = 20
  run = jax.jit(lambda x: jax.lax.scan(lambda c, _: (-c, None), x, None, length=steps)[0])
  return 2 * 4 * n_floats / timed(run, (x,), 5, steps)


def physics_rate(env, n_envs: int, steps: int, sharding, reset_every_step: bool = False) -> float:
  """Env steps/s of `n_envs` environments under random actions, sharded like the agents.

  `reset_every_step` steps them as a vmapped `EpisodicEnv.step` (a fresh initial state
  computed for every environment on every step: the program before `step_many`).
  """
  step = jax.vmap(env.step) if reset_every_step else env.step_many

  def run(keys):
    states = jax.vmap(env.reset)(keys)

    def body(states, k):
      actions = jax.random.uniform(k, (n_envs, env.action_size), minval=-1, maxval=1)
      return step(states, actions), None

    return jax.lax.scan(body, states, jax.random.split(keys[0], steps))[0].obs

  compiled = jax.jit(run, in_shardings=sharding, out_shardings=sharding)
  keys = jax.device_put(jax.random.split(jax.random.PRNGKey(0), n_envs), sharding)
  jax.block_until_ready(compiled(keys))
  times = []
  for _ in range(3):
    start = time.perf_counter()
    jax.block_until_ready(compiled(keys))
    times.append(time.perf_counter() - start)
  return n_envs * steps / float(np.median(times))


def time_training(
  config: StudyConfig, steps: int, devices=None, reps: int = 3, per_device_program: bool = True
) -> dict:
  """Compiles one chunk of `steps` env steps and times it; agents sharded over `devices`.

  `per_device_program`: each device runs its own agents' program, as studies do
  (`engine.per_device`); False partitions the whole program instead (plain `jit` with
  shardings, the engine before 2026-12-20)."""
  config = resolved(dataclasses.replace(config, chunk_steps=steps))
  trainer = make_train(config)
  n_agents = len(config.grid)
  sharding = agent_sharding(n_agents, devices)
  seeds, specs = jax.device_put(config.agent_inputs(), sharding)
  kw = {"in_shardings": sharding, "out_shardings": sharding}
  local = (lambda f: per_device(f, sharding, 2)) if per_device_program else (lambda f: f)
  carry = jax.jit(local(trainer.init), **kw)(seeds, specs)
  start = time.perf_counter()
  compiled = jax.jit(local(trainer.run_chunk), donate_argnums=0, **kw)
  compiled = compiled.lower(carry, specs).compile()
  compile_s = time.perf_counter() - start
  seconds, carry = timed_chunk(compiled, carry, specs, reps)
  memory = compiled.memory_analysis()
  carry_bytes = sum(x.nbytes for x in jax.tree.leaves(carry))
  return {
    "trainer": trainer,
    "config": config,
    "carry": carry,
    "specs": specs,
    "compiled": compiled,
    "sharding": sharding,
    "devices": len(sharding.mesh.devices.flat),
    "rate": n_agents * steps / seconds,
    "compile_s": compile_s,
    "carry_bytes": carry_bytes,
    # Per device: its share of the arguments (the carry, donated: the outputs reuse them)
    # plus XLA's temporaries.
    "peak_bytes": (memory.argument_size_in_bytes + memory.temp_size_in_bytes)
    if memory is not None
    else float("nan"),
  }


def breakdown(trainer, n_agents: int, steps: int = 50) -> list[tuple[str, float]]:
  """ms per step of the agent step's parts, each alone in a scan over `n_agents` agents."""
  import optax

  import tsoft_jax
  from experiments import agent as agent_lib
  from experiments import distributions
  from experiments import traces as traces_lib
  from experiments.config import AgentSpec

  config = trainer.config
  networks = trainer.networks
  optimizer = agent_lib.make_optimizer(config.optimizer)
  obs_size, act_size = trainer.env.observation_size, trainer.env.action_size
  keys = jax.random.split(jax.random.PRNGKey(0), n_agents)
  spec = AgentSpec(tsoft_jax.preset("t-soft"), config.agent, config.optimizer)
  states = jax.vmap(lambda k: agent_lib.init_agent(k, networks, spec, obs_size))(keys)
  tr = agent_lib.Transition(
    obs=jnp.full((n_agents, obs_size), 0.1),
    action=jnp.full((n_agents, act_size), 0.2),
    reward=jnp.ones(n_agents),
    next_value=jnp.full((n_agents,), 0.2),
    terminated=jnp.zeros(n_agents),
    episode_end=jnp.zeros(n_agents),
  )

  def full(s):
    def one(a, t):
      # The whole per-step learning work: look-ahead at s_{t+1} and the update at s_t.
      ahead = agent_lib.look_ahead(networks, a.target, t.obs, t.obs, jax.random.PRNGKey(0))
      return agent_lib.agent_step(networks, spec, a, t, ahead.baseline)[0]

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

  def action_sample(s):
    def one(a, t, k):
      dist = networks.policy.apply({"params": a.target["policy"]}, t.obs)
      return distributions.sample(k, dist)

    action = jax.vmap(one)(s, tr, jax.random.split(jax.random.PRNGKey(1), n_agents))
    return s.replace(updates=s.updates + jnp.sum(action).astype(jnp.int32))

  rows = []
  for name, fn in (
    ("whole agent step (no physics)", full),
    ("forward + backward of both networks", grads),
    ("TLaProp step + apply", optimizer_step),
    ("t-soft update of both targets", target_update),
    ("eligibility traces", trace_update),
    ("target policy forward + Student-t sample (chi2 rejection loop)", action_sample),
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


def header() -> str:
  return (
    f"# bench_train  {datetime.date.today()}  {platform.node()}  jax {jax.__version__}"
    f"  {len(jax.devices())} x {jax.devices()[0].device_kind}"
  )


def study(task: str, backend: str | None, seeds: int) -> StudyConfig:
  return StudyConfig(task=TaskConfig(task, backend, episodes=10_000), seeds=seeds)


def main_gamma(args) -> None:
  """Training with the policy's chi-square draw as `distributions.standard_gamma` (one loop
  per draw, the default since the vmap hang) against `jax.random.gamma`'s batched loop.

  The paper-budget Ant part's agents (hard, soft, t-soft x `--seeds`), sharded over all
  devices, the two programs timed in turn so that the machine's noise falls on both.
  """
  from experiments import distributions

  config = dataclasses.replace(
    study(args.task, args.backend, args.seeds), methods=("hard", "soft", "t-soft")
  )
  fixed = time_training(config, args.steps)
  original = distributions.standard_gamma
  distributions.standard_gamma = jax.random.gamma  # traced into the second program only
  try:
    batched = time_training(config, args.steps)
  finally:
    distributions.standard_gamma = original
  # Interleaved repetitions (time_training's own medians ran one program after the other).
  times = {"standard_gamma": [], "jax.random.gamma": []}
  runs = {"standard_gamma": fixed, "jax.random.gamma": batched}
  for _ in range(5):
    for name, run in runs.items():
      seconds, run["carry"] = timed_chunk(run["compiled"], run["carry"], run["specs"], 1)
      times[name].append(seconds)
  n_agents = len(fixed["config"].grid)
  rates = {k: n_agents * args.steps / float(np.median(v)) for k, v in times.items()}
  print(header())
  print(
    f"task {fixed['config'].task.task}, {n_agents} agents (hard, soft, t-soft x {args.seeds}),"
    f" {args.steps}-step chunks, agents over {fixed['devices']} devices"
  )
  print("| chi-square draw | agent-steps/s (median of 5, interleaved) | compile |\n|---|---:|---:|")
  for name, run in runs.items():
    print(f"| {name} | {rates[name]:,.0f} | {run['compile_s']:.1f} s |")
  ratio = rates["standard_gamma"] / rates["jax.random.gamma"]
  print(f"| standard_gamma / jax.random.gamma | {ratio:.3f} | |")


def main_report(args) -> None:
  """Ant (or --task) at one batch: the goals' table, the breakdown, optionally a profile."""
  config = study(args.task, args.backend, args.seeds)
  one_device = time_training(config, args.steps, devices=jax.devices()[:1])
  sharded = time_training(config, args.steps)
  trainer, n_agents = sharded["trainer"], len(config.grid)
  physics = physics_rate(trainer.env, n_agents, args.steps, sharded["sharding"])
  physics_reset = physics_rate(
    trainer.env, n_agents, args.steps, sharded["sharding"], reset_every_step=True
  )
  physics_one = physics_rate(trainer.env, n_agents, args.steps, one_device["sharding"])

  one = jax.tree.map(lambda x: x[0], sharded["carry"].agent)
  n_params = sum(x.size for x in jax.tree.leaves(one.params))
  # params, targets, e, r, m, v, v_max: 7 float32 arrays of n_params, read and written once.
  floor_bytes = 7 * 2 * 4 * n_params
  bandwidth = copy_bandwidth(max(n_agents * n_params * 7, 1 << 22))
  floor_rate = bandwidth / floor_bytes
  rate = sharded["rate"]

  print(header())
  print(f"task {sharded['config'].task.task}, backend {sharded['config'].task.backend}, "
        f"{n_agents} agents, {n_params:,} parameters per agent (value + policy), "
        f"agents over {sharded['devices']} devices")  # fmt: skip
  print("| quantity | value |\n|---|---:|")
  print(f"| training agent-steps/s ({sharded['devices']} devices) | {rate:,.0f} |")
  print(f"| training agent-steps/s (1 device) | {one_device['rate']:,.0f} |")
  print(f"| physics-only env steps/s (same batch, {sharded['devices']} devices) | {physics:,.0f} |")
  print(f"| physics-only, 1 device | {physics_one:,.0f} |")
  print(f"| physics-only, a reset computed every step (the old env step) | {physics_reset:,.0f} |")
  print(f"| training / physics-only | {rate / physics:.1%} |")
  print(f"| memory floor: bytes per agent step | {floor_bytes / 1e6:.2f} MB |")
  print(f"| copy bandwidth | {bandwidth / 1e9:.1f} GB/s |")
  print(f"| memory-floor agent-steps/s | {floor_rate:,.0f} |")
  print(f"| training / memory floor | {rate / floor_rate:.1%} |")
  print(f"| compile (chunk, {sharded['devices']} devices) | {sharded['compile_s']:.1f} s |")
  print(f"| compile (chunk, 1 device) | {one_device['compile_s']:.1f} s |")
  step_ms = 1e3 * n_agents / one_device["rate"]
  physics_ms = 1e3 * n_agents / physics_one
  print(f"\nwhere one step of all {n_agents} agents goes (1 device; each part alone, same batch):")
  print("| part | ms per step |\n|---|---:|")
  print(f"| the whole training step (measured above, 1 device) | {step_ms:.1f} |")
  print(f"| physics only (measured above, 1 device) | {physics_ms:.1f} |")
  for name, ms in breakdown(trainer, n_agents):
    print(f"| {name} | {ms:.1f} |")
  print(f"| memory floor (measured above) | {1e3 * n_agents / floor_rate:.1f} |")
  if args.profile:
    print_profile(one_device["compiled"], one_device["carry"], one_device["specs"], args.steps)


def main_partitions(args) -> None:
  """The agents over every device: each device its own agents' program (`engine.per_device`,
  what studies run) against XLA partitioning the whole program, in one process."""
  config = study(args.task, args.backend, args.seeds)
  print(header())
  print("| program | devices | compile (s) | agent-steps/s | ratio |\n|---|---:|---:|---:|---:|")
  rows = [("one device", time_training(config, args.steps, devices=jax.devices()[:1]))]
  rows.append(("partitioned (before)", time_training(config, args.steps, per_device_program=False)))
  rows.append(("per device (now)", time_training(config, args.steps)))
  base = rows[1][1]["rate"]
  for name, row in rows:
    print(f"| {name} | {row['devices']} | {row['compile_s']:.1f} | {row['rate']:,.0f} |"
          f" {row['rate'] / base:.2f} |")  # fmt: skip


def main_scaling(args) -> None:
  """Agent-steps/s and memory against the number of agents (methods x seeds)."""
  counts = [int(c) for c in args.scaling.split(",")]
  rows = []
  for n in counts:
    if n % 4:
      raise SystemExit(f"--scaling counts must be multiples of 4 (the four methods), got {n}")
    steps = max(20, args.steps * 40 // n)  # about the same agent-steps per timed call
    result = time_training(study(args.task, args.backend, n // 4), steps)
    rows.append((n, steps, result))
    print(f"  {n} agents: {result['rate']:,.0f} agent-steps/s", file=sys.stderr, flush=True)
  print(header())
  print(f"task {rows[0][2]['config'].task.task}, agents over up to {len(jax.devices())} devices")
  print("| agents | devices | steps per call | agent-steps/s | ms per step | carry MB |"
        " peak MB per device (its arguments + XLA temporaries) | compile s |")  # fmt: skip
  print("|---:|---:|---:|---:|---:|---:|---:|---:|")
  for n, steps, r in rows:
    print(f"| {n} | {r['devices']} | {steps} | {r['rate']:,.0f} | {1e3 * n / r['rate']:.1f} |"
          f" {r['carry_bytes'] / 1e6:,.0f} | {r['peak_bytes'] / 1e6:,.0f} |"
          f" {r['compile_s']:.1f} |")  # fmt: skip
  if args.plot:
    csv = Path(args.plot).with_suffix(".csv")
    lines = ["agents,devices,steps_per_call,agent_steps_per_s,carry_bytes,peak_bytes_per_device"]
    lines += [
      f"{n},{r['devices']},{steps},{r['rate']:.1f},{r['carry_bytes']},{r['peak_bytes']}"
      for n, steps, r in rows
    ]
    csv.write_text("\n".join(lines) + "\n")
    plot_scaling(csv, Path(args.plot), rows[0][2]["config"].task.task)


def plot_scaling(csv: Path, out: Path, task: str) -> None:
  """Draws `--scaling`'s figure from the CSV it wrote (`--replot CSV` redraws it)."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  table = np.genfromtxt(csv, delimiter=",", names=True)
  agents = table["agents"].astype(int)
  fig, (ax_rate, ax_mem) = plt.subplots(1, 2, figsize=(9, 3.4))
  ax_rate.plot(agents, table["agent_steps_per_s"], "o-")
  ax_rate.set(xscale="log", xlabel="agents", ylabel="agent-steps/s", title="throughput")
  ax_rate.set_ylim(bottom=0)
  ax_mem.plot(agents, table["peak_bytes_per_device"] / 1e9, "o-", label="peak per device")
  ax_mem.plot(agents, table["carry_bytes"] / 1e9, "s--", label="carry (all agents)")
  ax_mem.set(xscale="log", yscale="log", xlabel="agents", ylabel="GB", title="memory")
  ax_mem.legend()
  for ax in (ax_rate, ax_mem):
    ax.set_xticks(agents, [str(a) for a in agents])
    ax.grid(alpha=0.3)
  devices = int(table["devices"].max())
  fig.suptitle(f"bench_train --scaling, {task}, {devices} CPU devices")
  fig.tight_layout()
  fig.savefig(out, dpi=120)
  print(f"wrote {out}", file=sys.stderr)


def main_grid(args) -> None:
  """The paper's full grid (4 tasks x 4 methods x 10 seeds): measured rate x its steps."""
  tasks = ("swingup", "double_pendulum", "halfcheetah", "ant")
  rows = []
  for task in tasks:
    result = time_training(study(task, None, 10), args.steps)
    rows.append((task, result))
    print(f"  {task}: {result['rate']:,.0f} agent-steps/s", file=sys.stderr, flush=True)
  print(header())
  print("| task | backend | agent-steps/s (40 agents) | paper's episodes | agent-steps (at most) |"
        " wall time at most |")  # fmt: skip
  print("|---|---|---:|---:|---:|---:|")
  total = 0.0
  for task, r in rows:
    episodes = TASK_EPISODES[task]
    steps = 40 * episodes * 1000  # episodes end at 1000 steps or earlier (terminations)
    seconds = steps / r["rate"]
    total += seconds
    print(f"| {task} | {r['config'].task.backend} | {r['rate']:,.0f} | {episodes:,} |"
          f" {steps:,.0f} | {seconds / 3600:.1f} h |")  # fmt: skip
  print(f"| all four | | | | | {total / 3600:.1f} h |")


def main_packed_state(args) -> None:
  """Traces + TLaProp + apply over pytree leaves against over one packed buffer per agent.

  The work of the packed agent state: both traces, the three TLaProp moments and the
  parameters as `tsoft_jax.PackedTree`s (every elementwise pass one kernel over the
  buffer instead of one per leaf). On a packed buffer TLaProp sees one leaf, so its
  t-momentum sum runs over the whole buffer instead of per leaf: the same passes, a
  timing proxy. Also times what the networks would pay to read packed parameters
  (`unpack`, then `pack` of the gradients) per step.
  """
  import optax

  import tsoft_jax
  from experiments import agent as agent_lib
  from experiments import traces as traces_lib
  from experiments.config import AgentSpec

  config = resolved(study(args.task, args.backend, args.seeds))
  trainer = make_train(config)
  networks, n_agents = trainer.networks, len(config.grid)
  optimizer = agent_lib.make_optimizer(config.optimizer)
  keys = jax.random.split(jax.random.PRNGKey(0), n_agents)
  obs_size = trainer.env.observation_size
  spec = AgentSpec(tsoft_jax.preset("t-soft"), config.agent, config.optimizer)
  params = jax.vmap(lambda k: agent_lib.init_agent(k, networks, spec, obs_size).params)(keys)
  layout = tsoft_jax.PackedLayout.from_tree(jax.tree.map(lambda x: x[0], params))
  packed = jax.vmap(layout.pack)(params)

  def learn(state):
    params, opt_state, traces = state
    grads = jax.tree.map(lambda p: 1e-3 * p, params)  # a stand-in gradient
    traces, replacing, _ = traces_lib.update_traces(
      traces, grads, jnp.float32(0.01), gamma=0.99, lambda1=0.5, lambda2=0.95, kappa=10.0
    )
    step = jax.tree.map(lambda r: 0.3 * r, replacing)
    updates, opt_state = optimizer.update(step, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, traces

  def in_scan(fn, steps=50):
    return jax.jit(lambda c: jax.lax.scan(lambda c, _: (fn(c), None), c, None, length=steps)[0])

  def start(p):
    return jax.vmap(lambda q: (q, optimizer.init(q), traces_lib.init_traces(q)))(p)

  pytree_ms = timed(in_scan(jax.vmap(learn)), (start(params),), 5, 50) * 1e3
  packed_ms = timed(in_scan(jax.vmap(learn)), (start(packed),), 5, 50) * 1e3
  round_trip = jax.vmap(lambda b: layout.pack(layout.unpack(b.buffer)).buffer * 1.0)
  unpack_ms = timed(
    in_scan(lambda b: tsoft_jax.PackedTree(round_trip(b), layout)), (packed,), 5, 50
  ) * 1e3  # fmt: skip
  print(header())
  print(f"task {config.task.task}, {n_agents} agents, {layout.num_leaves} leaves per agent, "
        f"{layout.rows} rows of {layout.width}")  # fmt: skip
  print("| traces + TLaProp + apply, in a scan | ms per step |\n|---|---:|")
  print(f"| over the pytree's leaves | {pytree_ms:.2f} |")
  print(f"| over one packed buffer per agent | {packed_ms:.2f} |")
  print(f"| reading packed parameters: unpack + pack per step | {unpack_ms:.2f} |")


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--task", default="ant")
  parser.add_argument("--backend", default=None)
  parser.add_argument("--seeds", type=int, default=10)
  parser.add_argument("--steps", type=int, default=200, help="env steps per timed chunk")
  parser.add_argument(
    "--cpu-devices",
    type=int,
    default=None,
    help="XLA host devices (read before JAX starts; default: the cores)",
  )
  parser.add_argument("--scaling", default=None, help="agent counts, e.g. 8,40,160,640")
  parser.add_argument(
    "--plot", default=None, help="with --scaling: save a figure here (and its numbers as .csv)"
  )
  parser.add_argument("--replot", default=None, help="redraw --plot from a --scaling CSV")
  parser.add_argument("--grid", action="store_true", help="time the four tasks at 40 agents")
  parser.add_argument(
    "--partitions", action="store_true",
    help="each device its own agents' program against one partitioned program",
  )  # fmt: skip
  parser.add_argument(
    "--packed-state",
    action="store_true",
    help="the learning passes over pytree leaves against a packed buffer",
  )
  parser.add_argument(
    "--gamma",
    action="store_true",
    help="the chi-square draw: standard_gamma against jax.random.gamma's batched loop",
  )
  parser.add_argument(
    "--profile", action="store_true",
    help="also trace one chunk with jax.profiler and print the ops that take the most time",
  )  # fmt: skip
  args = parser.parse_args()
  if not args.replot:
    exit_if_unsupported()  # one line, not a traceback from inside Brax
  if args.replot:
    plot_scaling(Path(args.replot), Path(args.plot or Path(args.replot).with_suffix(".png")),
                 args.task)  # fmt: skip
  elif args.scaling:
    main_scaling(args)
  elif args.grid:
    main_grid(args)
  elif args.partitions:
    main_partitions(args)
  elif args.packed_state:
    main_packed_state(args)
  elif args.gamma:
    main_gamma(args)
  else:
    main_report(args)


if __name__ == "__main__":
  main()
