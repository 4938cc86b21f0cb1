"""One study on one process with two CPU devices against two processes of one device each.

  python -m benchmarks.bench_distributed [--task swingup --seeds 2 --episodes 3]

Both run `python -m experiments run` (the paper's four methods x seeds, the CLI's defaults
otherwise) from fresh output folders, one after the other, and each records its own timing in
config.json (compile, wall, agent-steps/s over the chunks, compile excluded). The table gives
the agent-steps/s of each and their ratio, and the extra time per chunk of the two-process run:
what its cross-process traffic costs beyond the one-process run. A second table splits each
run's chunk into its parts (the engine's timing): running the chunk's program (on two
processes: with the step's "did any episode end" through gloo), writing the checkpoint (on two
processes: each its own shards, a file each) and gathering the progress counters. The CSVs
of the two runs are compared byte for byte.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _command(args, out: Path, *extra: str) -> list[str]:
  return [
    sys.executable, "-m", "experiments", "run", "--task", args.task, "--seeds", str(args.seeds),
    "--episodes", str(args.episodes), "--chunk-steps", str(args.chunk_steps), "--quiet",
    "--out", str(out), *extra,
  ]  # fmt: skip


def _env() -> dict:
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  env.pop("XLA_FLAGS", None)
  return env


def _timing(out: Path) -> dict:
  written = json.loads((out / "config.json").read_text())
  return {**written["timing"], "agents": len(written["agents"])}


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--task", default="swingup")
  parser.add_argument("--seeds", type=int, default=2)
  parser.add_argument("--episodes", type=int, default=3)
  parser.add_argument("--chunk-steps", type=int, default=1000)
  args = parser.parse_args()
  with tempfile.TemporaryDirectory() as tmp:
    one, two = Path(tmp) / "one", Path(tmp) / "two"
    subprocess.run(_command(args, one, "--cpu-devices", "2"), env=_env(), cwd=ROOT, check=True)
    with socket.socket() as s:
      s.bind(("localhost", 0))
      port = s.getsockname()[1]
    topology = ["--cpu-devices", "1", "--coordinator", f"localhost:{port}", "--num-processes", "2"]
    processes = [
      subprocess.Popen(_command(args, two, *topology, "--process-id", str(i)), env=_env(), cwd=ROOT)
      for i in (1, 0)
    ]
    if any(p.wait() != 0 for p in processes):
      sys.exit("the two-process run failed")
    same = all(
      (one / f).read_bytes() == (two / f).read_bytes() for f in ("episodes.csv", "scores.csv")
    )
    a, b = _timing(one), _timing(two)
    per_agent: dict[tuple[str, str], int] = {}
    with open(one / "episodes.csv", newline="") as f:
      for r in csv.DictReader(f):
        key = (r["method"], r["seed"])
        per_agent[key] = per_agent.get(key, 0) + int(float(r["length"]))
  steps = sum(per_agent.values())  # every agent's learning steps
  chunks = -(-max(per_agent.values()) // args.chunk_steps)  # the longest agent's
  loop_a, loop_b = steps / a["agent_steps_per_s"], steps / b["agent_steps_per_s"]
  print(
    f"{args.task}: {a['agents']} agents x {args.episodes} episodes, chunks of {args.chunk_steps}"
    f" steps ({chunks} chunks); {platform.processor() or platform.machine()},"
    f" {datetime.date.today()}"
  )
  print("| run | compile (s) | agent-steps/s | ratio |")
  print("|---|---:|---:|---:|")
  print(f"| 1 process x 2 devices | {a['compile_s']} | {a['agent_steps_per_s']:,} | 1.00 |")
  ratio = b["agent_steps_per_s"] / a["agent_steps_per_s"]
  print(f"| 2 processes x 1 device | {b['compile_s']} | {b['agent_steps_per_s']:,} | {ratio:.2f} |")
  print(f"extra time per chunk on two processes: {(loop_b - loop_a) / chunks * 1000:.0f} ms")
  print()
  print("| per chunk (ms) | running the chunk | writing the checkpoint | gathering the counters |")
  print("|---|---:|---:|---:|")
  for name, t in (("1 process x 2 devices", a), ("2 processes x 1 device", b)):
    parts = [t[k] / t["chunks"] * 1000 for k in ("chunks_s", "checkpoints_s", "progress_s")]
    print(f"| {name} | " + " | ".join(f"{x:,.0f}" for x in parts) + " |")
  print(f"CSVs byte for byte the same: {same}")


if __name__ == "__main__":
  main()
