"""The pytree t-soft update of this checkout against the one of an earlier git revision.

Loads `tsoft_jax/_update.py` as it was at REV (default: ce749e9, before the packed layout)
into a module of its own and times both, in-scan (200 updates in one `lax.scan`), interleaved
in one process, `--runs` times each, on the trees of `bench_update.py`. It checks that a
change did not slow the pytree path (the machine is noisy: compare the spread of the runs).

  python benchmarks/bench_update_vs_rev.py [--rev REV] [--runs 4]
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).parent))
import bench_update as bench

import tsoft_jax


def load_revision(rev: str):
  source = subprocess.run(
    ["git", "show", f"{rev}:tsoft_jax/_update.py"],
    check=True,
    capture_output=True,
    text=True,
    cwd=Path(__file__).parent,
  ).stdout
  path = Path(tempfile.mkdtemp()) / "update_at_rev.py"
  path.write_text(source)
  spec = importlib.util.spec_from_file_location("update_at_rev", path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--rev", default="ce749e9")
  parser.add_argument("--runs", type=int, default=4)
  args = parser.parse_args()
  old = load_revision(args.rev)
  key = jax.random.PRNGKey(0)
  print(f"| case | {args.rev} µs (runs) | this checkout µs (runs) |\n|---|---|---|")
  for name, tree, agents in (
    ("paper", bench.paper_tree(key), None),
    ("paper@40", bench.paper_tree(key, 40), 40),
    ("1M", bench.flat_tree(key, 1 << 20), None),
  ):
    target = jax.tree.map(lambda x: x + 0.01, tree)
    state = tsoft_jax.init_tsoft_state(target, bench.TAU)
    if agents:
      state = jax.tree.map(lambda x, n=agents: jnp.broadcast_to(x, (n,)), state)
    wrap = jax.vmap if agents else (lambda f: f)
    times = {"old": [], "new": []}
    for _ in range(args.runs):
      for label, module in (("old", old), ("new", tsoft_jax)):

        def update(o, t, s, module=module):
          return module.tsoft_incremental_update(o, t, s, bench.TAU, bench.NU)

        compiled = jax.jit(wrap(bench.in_scan(update, 2)))
        carry_state = module.TSoftState(*state)
        seconds = bench.timed(compiled, (tree, target, carry_state), 7, bench.SCAN_STEPS)
        times[label].append(f"{seconds * 1e6:.1f}")
    print(f"| {name} | {' / '.join(times['old'])} | {' / '.join(times['new'])} |", flush=True)


if __name__ == "__main__":
  main()
