"""Soft vs t-soft in replay agents: rejax's SAC and TD3, clean and with corrupted rewards.

One compiled program per (agent, task) runs every condition: nu in {inf (soft: rejax's own
agent), 1 (t-soft)} x reward corruption probability in {0, p} x seeds, all traced per agent
(`tsoft_jax.rejax`). tau = 0.005 (polyak 0.995); rejax's defaults otherwise.

The outlier model (`CorruptedRewards`): with probability p (default 1%) the reward an agent
learns from is multiplied by `scale` (default 100); the agent is evaluated on the clean task.

  python -m experiments offpolicy run --agent sac --task pendulum --steps 20000 --out DIR
  python -m experiments offpolicy report DIR    # DIR/offpolicy.md and figures, all subfolders
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

if __name__ == "__main__":  # the old entry point: one line naming the command
  sys.exit("python -m experiments.offpolicy is now: python -m experiments offpolicy ...")

import chex
import jax
import jax.numpy as jnp
from flax import struct

import tsoft_jax
from experiments.config import REPLAY_TASKS, task_spec

# task -> (rejax environment name, its keyword arguments, evaluation episodes)
AGENTS = ("sac", "td3")
EVALS_FILE = "evals.csv"
EVAL_FIELDS = ("return", "rate_mean", "rate_min", "rate_max", "divergence", "q_target")


@struct.dataclass
class CorruptedParams:
  """The wrapped task's parameters and the outlier model's (both traced)."""

  inner: Any
  prob: chex.Scalar = 0.0
  scale: chex.Scalar = 100.0


class CorruptedRewards:
  """A gymnax-style task whose rewards are outliers with probability `params.prob`:
  r -> scale * r. The draw uses a key folded from the step's, so the task itself sees the
  key it would see unwrapped, and prob = 0 is the clean task exactly."""

  def __init__(self, env):
    self.env = env

  @property
  def default_params(self) -> CorruptedParams:
    return CorruptedParams(inner=self.env.default_params)

  def reset(self, key, params: CorruptedParams):
    return self.env.reset(key, params.inner)

  def step(self, key, state, action, params: CorruptedParams):
    obs, state, reward, done, info = self.env.step(key, state, action, params.inner)
    hit = jax.random.bernoulli(jax.random.fold_in(key, 0x5EED), params.prob)
    return obs, state, jnp.where(hit, params.scale * reward, reward), done, info

  def action_space(self, params: CorruptedParams):
    return self.env.action_space(params.inner)

  def observation_space(self, params: CorruptedParams):
    return self.env.observation_space(params.inner)


def make_study(
  agent: str,
  task: str,
  steps: int,
  eval_every: int,
  *,
  tau: float = 0.005,
  rule: str = "paper",
  scale: float = 100.0,
):
  """The agent configured for the task, and `train(nu, prob, key) -> evaluations`.

  Evaluations (one before learning and one every `eval_every` steps): the mean clean return
  over the task's evaluation episodes, the critic target's mean / min / max tau_i, the
  divergence of the critic from its target (the unweighted mean over the critic's leaves of
  each leaf's mean |theta - phi|, not the mean over all parameters), and the target critic's
  mean Q on a replay sample (what the corrupted rewards inflate).
  """
  from rejax.compat import create
  from rejax.evaluate import evaluate

  from tsoft_jax.rejax import TSoftSAC, TSoftTD3

  if agent not in AGENTS:
    raise ValueError(f"unknown agent {agent!r}; valid: {', '.join(AGENTS)}")
  env_name, backend, eval_episodes = task_spec(task, replay=True).replay  # ValueError: valid
  clean_env, clean_params = create(env_name, **({"backend": backend} if backend else {}))
  env = CorruptedRewards(clean_env)
  rule_kw = tsoft_jax.RULES[rule]
  cls = {"sac": TSoftSAC, "td3": TSoftTD3}[agent]
  algo = cls.create(
    env=env,
    env_params=CorruptedParams(inner=clean_params, scale=scale),
    polyak=1.0 - tau,
    total_timesteps=steps,
    eval_freq=eval_every,
    target_eps=rule_kw["eps"],
    target_warm_start=rule_kw["warm_start"],
  )
  max_steps = int(clean_params.max_steps_in_episode)

  def eval_callback(algo, ts, rng):
    rng_eval, rng_sample = jax.random.split(rng)
    _, returns = evaluate(
      algo.make_act(ts), rng_eval, clean_env, clean_params, eval_episodes, max_steps
    )
    stats = tsoft_jax.tsoft_statistics(ts.critic_target_tsoft)
    online, target = ts.critic_ts.params, ts.critic_target_params
    diffs = [
      jnp.mean(jnp.abs(p - t))
      for p, t in zip(jax.tree.leaves(online), jax.tree.leaves(target), strict=True)
    ]
    batch = ts.replay_buffer.sample(256, rng_sample)
    if agent == "sac":
      action, _ = algo.actor.apply(
        ts.actor_ts.params, batch.obs, rng_sample, method="action_log_prob"
      )
    else:
      action = algo.actor.apply(ts.actor_ts.params, batch.obs)
    q = algo.vmap_critic(target, batch.obs, action)
    return {
      "return": returns.mean(),
      "rate_mean": stats["rate_mean"],
      "rate_min": stats["rate_min"],
      "rate_max": stats["rate_max"],
      "divergence": jnp.mean(jnp.stack(diffs)),
      "q_target": jnp.mean(q),
    }

  algo = algo.replace(eval_callback=eval_callback)

  def train(nu, prob, key):
    variant = algo.replace(nu=nu, env_params=algo.env_params.replace(prob=prob))
    return variant.train(key)[1]

  return algo, train


def run(
  agent: str,
  task: str,
  out_dir: Path,
  *,
  steps: int,
  eval_every: int,
  seeds: int,
  prob: float,
  scale: float,
  tau: float = 0.005,
  rule: str = "paper",
) -> Path:
  """Runs soft and t-soft x clean and corrupted x seeds in one program; writes evals.csv
  and a config.json with what ran (tau, rule, learning_starts, commit, machine)."""
  from experiments.engine import machine_description, source_revision

  out_dir = Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  algo, train = make_study(agent, task, steps, eval_every, tau=tau, rule=rule, scale=scale)
  conditions = [(nu, p) for nu in (math.inf, 1.0) for p in (0.0, prob)]
  grid = [(nu, p, s) for nu, p in conditions for s in range(seeds)]
  nus = jnp.array([g[0] for g in grid], jnp.float32)
  probs = jnp.array([g[1] for g in grid], jnp.float32)
  keys = jax.vmap(jax.random.PRNGKey)(jnp.array([g[2] for g in grid]))

  program = jax.jit(jax.vmap(train))
  started = time.perf_counter()
  compiled = program.lower(nus, probs, keys).compile()
  compile_s = time.perf_counter() - started
  evals = jax.device_get(compiled(nus, probs, keys))
  wall_s = time.perf_counter() - started
  n_evals = len(evals["return"][0])
  with open(out_dir / EVALS_FILE, "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(["agent", "task", "method", "corruption", "seed", "eval", "step", *EVAL_FIELDS])
    for i, (nu, p, seed) in enumerate(grid):
      method = "soft" if math.isinf(nu) else "t-soft"
      for k in range(n_evals):
        row = [float(evals[name][i][k]) for name in EVAL_FIELDS]
        writer.writerow(
          [agent, task, method, p, seed, k, k * eval_every, *(f"{v:.6g}" for v in row)]
        )
  config = dict(
    agent=agent,
    task=task,
    steps=steps,
    eval_every=eval_every,
    seeds=seeds,
    tau=tau,
    nu_tsoft=1.0,
    rule=rule,
    corruption=dict(
      prob=prob,
      scale=scale,
      model="with probability prob the learning reward r is replaced by scale * r",
    ),
    rejax_defaults_otherwise=True,
    learning_starts=int(algo.fill_buffer),
    agents=len(grid),
    compile_s=round(compile_s, 1),
    wall_s=round(wall_s, 1),
    agent_steps_per_s=round(len(grid) * steps / (wall_s - compile_s)),
    versions=_versions(),
    source=source_revision(),
    machine=machine_description(),
    date=time.strftime("%Y-%m-%d"),
  )
  (out_dir / "config.json").write_text(json.dumps(config, indent=2) + "\n")
  return out_dir / EVALS_FILE


def _versions() -> dict[str, str | None]:
  from experiments.compat import installed_versions

  names = ("jax", "jaxlib", "flax", "optax", "rejax", "gymnax", "brax", "mujoco")
  return {**installed_versions(names), "tsoft_jax": tsoft_jax.__version__}


def _rate(text: str) -> float:
  try:
    value = float(text)
  except ValueError:
    value = math.nan
  if not 0.0 < value <= 1.0:
    raise argparse.ArgumentTypeError(f"expected a rate in (0, 1], got {text!r}")
  return value


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(
    prog="python -m experiments offpolicy",
    description=__doc__,
    formatter_class=argparse.RawDescriptionHelpFormatter,
  )
  sub = parser.add_subparsers(dest="command", required=True)
  r = sub.add_parser("run", help="one (agent, task): soft/t-soft x clean/corrupted x seeds")
  r.add_argument("--agent", choices=AGENTS, required=True)
  r.add_argument("--task", choices=REPLAY_TASKS, required=True)
  r.add_argument("--steps", type=int, required=True, help="environment steps per agent")
  r.add_argument("--eval-every", type=int, default=None, help="default: steps / 10")
  r.add_argument("--seeds", type=int, default=10)
  r.add_argument("--prob", type=float, default=0.01, help="outlier probability (default 1%%)")
  r.add_argument("--scale", type=float, default=100.0, help="outlier factor (default 100)")
  r.add_argument("--tau", type=_rate, default=0.005, help="target rate, in (0, 1] (default 0.005)")
  r.add_argument("--rule", choices=tuple(tsoft_jax.RULES), default="paper",
                 help="t-soft's rule (default: the paper's)")  # fmt: skip
  r.add_argument("--out", type=Path, required=True)
  rep = sub.add_parser("report", help="offpolicy.md and figures over a folder of runs")
  rep.add_argument("dir", type=Path)
  args = parser.parse_args(argv)
  if args.command == "report":
    from experiments.results.offpolicy import write_report

    print(write_report(args.dir))
    return 0
  from experiments import noise

  noise.silence()  # the known third-party messages a user cannot act on (experiments/noise.py)
  path = run(
    args.agent,
    args.task,
    args.out,
    steps=args.steps,
    eval_every=args.eval_every or max(1, args.steps // 10),
    seeds=args.seeds,
    prob=args.prob,
    scale=args.scale,
    tau=args.tau,
    rule=args.rule,
  )
  print(path)
  return 0
