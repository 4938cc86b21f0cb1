"""What t-soft costs in a whole replay-agent training step: rejax's agent against t-soft's.

For SAC and TD3 (gymnax Pendulum-v1) and DQN (CartPole-v1), 10 seeds vmapped in one program,
it times rejax's `train_iteration` (one environment step and one update, rejax's defaults)
after learning has started, for three agents in the same process, interleaved:

  rejax    rejax's own agent (Polyak averaging at tau = 1 - polyak = 0.005);
  t-soft   `tsoft_jax.rejax.TSoft*` at nu = 1 (the paper's);
  soft     the same class at nu = inf (rejax's numbers; both updates computed and one kept).

The table gives agent-steps/s (the median of the repeats) and each t-soft agent's cost
against rejax's: (its step time / rejax's) - 1. Gymnax's Pendulum and CartPole are cheap
environments, so the update's share of a step, and the cost, are as large as they get; on a
Brax task the environment dilutes it.

  python -m benchmarks.bench_rejax_cost [--seeds 10] [--steps 500] [--repeats 5]
"""

from __future__ import annotations

import argparse
import datetime
import platform
import statistics
import time

import jax
import rejax

from tsoft_jax.rejax import TSoftDQN, TSoftSAC, TSoftTD3

AGENTS = {
  "sac": (rejax.SAC, TSoftSAC, "Pendulum-v1"),
  "td3": (rejax.TD3, TSoftTD3, "Pendulum-v1"),
  "dqn": (rejax.DQN, TSoftDQN, "CartPole-v1"),
}
FILL = 256  # rejax's random steps before the first update, fewer than the warm-up's steps


def _program(algo, steps: int):
  """`steps` training iterations of every seed's agent, as one jitted function."""

  def run(ts):
    return jax.lax.fori_loop(0, steps, lambda _, t: algo.train_iteration(t), ts)

  return jax.jit(jax.vmap(run)), jax.jit(jax.vmap(algo.init_state))


def _timed(run, ts) -> tuple[float, object]:
  start = time.perf_counter()
  ts = jax.block_until_ready(run(ts))
  return time.perf_counter() - start, ts


def measure(agent: str, seeds: int, steps: int, repeats: int) -> dict[str, float]:
  """agent-steps/s of rejax's agent and of the t-soft class at nu = 1 and nu = inf."""
  theirs, ours, env = AGENTS[agent]
  config = dict(env=env, polyak=0.995, fill_buffer=FILL, total_timesteps=10**7)
  variants = {
    "rejax": theirs.create(**config),
    "t-soft": ours.create(nu=1.0, **config),
    "soft": ours.create(nu=float("inf"), **config),
  }
  keys = jax.random.split(jax.random.PRNGKey(0), seeds)
  runs, states = {}, {}
  for name, algo in variants.items():
    run, init = _program(algo, steps)
    _, states[name] = _timed(run, init(keys))  # compiles; fills the buffer and learns
    runs[name] = run
  times = {name: [] for name in variants}
  for _ in range(repeats):  # interleaved: the machine's drift falls on all three alike
    for name, run in runs.items():
      seconds, states[name] = _timed(run, states[name])
      times[name].append(seconds)
  return {name: seeds * steps / statistics.median(t) for name, t in times.items()}


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--agents", default="sac,td3,dqn")
  parser.add_argument("--seeds", type=int, default=10)
  parser.add_argument("--steps", type=int, default=500)
  parser.add_argument("--repeats", type=int, default=5)
  args = parser.parse_args()
  print(
    f"{args.seeds} seeds vmapped, {args.steps} iterations per timing, median of"
    f" {args.repeats}; {platform.machine()}, {jax.device_count()} device(s),"
    f" {datetime.date.today()}"
  )
  print("| agent | task | rejax (agent-steps/s) | t-soft nu=1 | cost | soft nu=inf | cost |")
  print("|---|---|---:|---:|---:|---:|---:|")
  for agent in args.agents.split(","):
    rates = measure(agent, args.seeds, args.steps, args.repeats)
    cost = {name: rates["rejax"] / rates[name] - 1.0 for name in ("t-soft", "soft")}
    print(
      f"| {agent} | {AGENTS[agent][2]} | {rates['rejax']:,.0f} | {rates['t-soft']:,.0f} |"
      f" {cost['t-soft']:+.1%} | {rates['soft']:,.0f} | {cost['soft']:+.1%} |",
      flush=True,
    )


if __name__ == "__main__":
  main()
