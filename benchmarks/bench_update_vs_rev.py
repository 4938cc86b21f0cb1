"""The pytree t-soft update of this checkout against the one of an earlier git revision.

Loads the `tsoft_jax` package as it was at REV (default: ce749e9, before the packed layout)
under another name and times both updates (each with its default rule), in-scan (200 updates
in one `lax.scan`), interleaved in one process, `--runs` times each, on the trees of
`bench_update.py`. It checks that a change did not slow the pytree path (the machine is
noisy: compare the spread of the runs).

  python -m benchmarks.bench_update_vs_rev [--rev REV] [--runs 4]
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

import tsoft_jax
from benchmarks import bench_update as bench


def load_revision(rev: str):
  """The `tsoft_jax` package as it was at `rev`, imported as a package of another name.

  Revisions up to 0.2 kept the update in one module; from 0.3 it imports the package's
  other modules, so the whole package is taken (`git archive`) and its imports renamed.
  """
  root = Path(tempfile.mkdtemp())
  archive = subprocess.run(
    ["git", "archive", rev, "tsoft_jax"],
    check=True,
    capture_output=True,
    cwd=Path(__file__).resolve().parent.parent,
  ).stdout
  subprocess.run(["tar", "-x", "-C", str(root)], input=archive, check=True)
  name = "tsoft_jax_at_rev"
  (root / "tsoft_jax").rename(root / name)
  for path in (root / name).glob("*.py"):
    text = path.read_text().replace("from tsoft_jax", f"from {name}")
    path.write_text(text.replace("import tsoft_jax", f"import {name}"))
  spec = importlib.util.spec_from_file_location(
    name, root / name / "__init__.py", submodule_search_locations=[str(root / name)]
  )
  module = importlib.util.module_from_spec(spec)
  sys.modules[name] = module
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
    wrap = jax.vmap if agents else (lambda f: f)
    times = {"old": [], "new": []}
    for _ in range(args.runs):
      for label, module in (("old", old), ("new", tsoft_jax)):

        def update(o, t, s, module=module):
          return module.tsoft_incremental_update(o, t, s, bench.TAU, bench.NU)

        compiled = jax.jit(wrap(bench.in_scan(update, 2)))
        carry_state = module.init_tsoft_state(target, bench.TAU)  # each revision's own state
        if agents:
          carry_state = jax.tree.map(lambda x, n=agents: jnp.broadcast_to(x, (n,)), carry_state)
        seconds = bench.timed(compiled, (tree, target, carry_state), 7, bench.SCAN_STEPS)
        times[label].append(f"{seconds * 1e6:.1f}")
    print(f"| {name} | {' / '.join(times['old'])} | {' / '.join(times['new'])} |", flush=True)


if __name__ == "__main__":
  main()
