"""Replay agents: the study engine against the one-call runner it replaced, in one run.

On one (agent, task) with soft / t-soft x clean / corrupted x seeds agents, it measures
agent-steps/s (compile excluded) of
  one call   `jax.jit(jax.vmap(train))`: rejax's whole `train` in one program, unsharded
             (the runner of the 2026-12-16 study: on the first device only);
  engine     `experiments.engine` as `python -m experiments offpolicy run` drives it: one
             chunk per evaluation, the agents sharded over all devices, an atomic
             checkpoint after every chunk (its size and write time are reported);
and the largest difference of the two runs' evaluations before learning starts (they must
agree: the same steps), after it (another program rounds otherwise).

  python -m benchmarks.bench_offpolicy [--agent sac] [--task pendulum] [--seeds 10]
                                       [--steps 4000] [--eval-every 1000] [--cpu-devices N]

Before JAX starts it sets the CLI's CPU flags (experiments/xla_flags.py); `--cpu-devices`
sets XLA's host device count (default: the number of cores).
"""

from __future__ import annotations

import sys

if __name__ == "__main__":
  from benchmarks.bench_train import _early_cpu_flags

  _early_cpu_flags(sys.argv[1:])

import argparse
import datetime
import platform
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from experiments import engine, noise, offpolicy
from experiments.results.offpolicy import read_csv


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--agent", default="sac", choices=offpolicy.AGENTS)
  parser.add_argument("--task", default="pendulum")
  parser.add_argument("--seeds", type=int, default=10)
  parser.add_argument("--steps", type=int, default=4000)
  parser.add_argument("--eval-every", type=int, default=1000)
  parser.add_argument("--learning-starts", type=int, default=offpolicy.LEARNING_STARTS)
  parser.add_argument("--cpu-devices", type=int, default=None, help="set before JAX starts")
  args = parser.parse_args()
  noise.silence()
  study = offpolicy.ReplayStudy(
    args.agent, args.task, args.steps, args.eval_every, seeds=args.seeds,
    learning_starts=args.learning_starts,
  )  # fmt: skip
  n_agents = len(study.grid)
  agent_steps = n_agents * args.steps

  _, train = offpolicy.make_study(study)
  inputs = study.agent_inputs()
  started = time.perf_counter()
  program = jax.jit(jax.vmap(train)).lower(*inputs).compile()
  one_compile = time.perf_counter() - started
  started = time.perf_counter()
  evals = jax.block_until_ready(program(*inputs))
  one_s = time.perf_counter() - started
  one_call = np.stack([np.asarray(evals[f]) for f in offpolicy.EVAL_FIELDS], axis=-1)

  with tempfile.TemporaryDirectory() as tmp:
    out = Path(tmp) / "study"
    writes = []
    real_save = engine.save_checkpoint

    def timed_save(out_dir, carry, chunks):
      t = time.perf_counter()
      real_save(out_dir, carry, chunks)
      writes.append((time.perf_counter() - t, (out_dir / engine.CHECKPOINT_FILE).stat().st_size))

    engine.save_checkpoint = timed_save
    try:
      path = offpolicy.run(study, out)
    finally:
      engine.save_checkpoint = real_save
    timing = __import__("json").loads((out / "config.json").read_text())["timing"]
    rows = read_csv(path)
  chunked = np.array([[float(r[f]) for f in offpolicy.EVAL_FIELDS] for r in rows])
  chunked = chunked.reshape(one_call.shape)
  steps = np.arange(one_call.shape[1]) * args.eval_every
  before = steps <= args.learning_starts
  rel = np.abs(chunked - one_call) / np.maximum(np.abs(one_call), 1e-6)
  devices = len(engine.agent_sharding(n_agents).mesh.devices.flat)
  engine_rate = timing["agent_steps_per_s"]
  save_s = sum(w[0] for w in writes)
  print(
    f"{args.agent} on {args.task}: {n_agents} agents x {args.steps:,} steps, evaluations every"
    f" {args.eval_every:,}; {platform.processor() or platform.machine()},"
    f" {datetime.date.today()}"
  )
  print("| runner | devices | compile (s) | agent-steps/s | ratio |")
  print("|---|---:|---:|---:|---:|")
  one_rate = agent_steps / one_s
  print(f"| one call (jit(vmap(train))) | 1 | {one_compile:.1f} | {one_rate:,.0f} | 1.00 |")
  print(
    f"| engine (chunks, checkpoints) | {devices} | {timing['compile_s']} | {engine_rate:,}"
    f" | {engine_rate / one_rate:.2f} |"
  )
  print(
    f"checkpoints: {len(writes)}, last {writes[-1][1] / 2**20:.1f} MiB, {save_s:.1f} s in all"
    f" ({100 * save_s / (agent_steps / engine_rate):.1f}% of the engine's loop)"
  )
  print(
    f"evaluations before learning starts: max relative difference {rel[:, before].max():.2g};"
    f" after: {rel[:, ~before].max():.2g} (return: {rel[:, ~before, 0].max():.2g})"
  )


if __name__ == "__main__":
  main()
