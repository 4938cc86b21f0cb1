"""The t-soft statistics of a study's final agents, leaf by leaf, from its checkpoint.

python -m experiments leaf-stats DIR [--out DIR/leaf_stats.md]

Per parameter leaf i and method (over the method's agents, medians with the range): the mean
|theta_i - phi_i| between online and target network, Delta^2_i = mean (theta_i - phi_i)^2,
the running scale sigma^2_i, x_i = Delta^2_i / (sigma^2_i + eps) and the Student-t weight
w_i = (nu + 1) / (nu + x_i) it gives (eq. 8), and tau_i of the last update (eq. 11). It says
whether t-soft's weights can move at all: when Delta^2_i << eps, x_i ~ 0 and w_i is pinned
at (nu + 1) / nu, so tau_i = tau (the soft update). Needs the study's checkpoint (not kept in
the repository's results): run it before deleting one.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import jax
import numpy as np

if __name__ == "__main__":  # the old entry point: one line naming the command
  sys.exit("python -m experiments.leaf_stats is now: python -m experiments leaf-stats DIR")

from experiments import results, study
from experiments.config import CHECKPOINT_FILE, LEAF_STATS_FILE


def leaf_table(out_dir: Path) -> str:
  """The Markdown table of the docstring for the study in `out_dir`."""
  config, _trainer, carry, (_seeds, specs) = study.load_final_agents(out_dir)
  agent = jax.device_get(carry.agent)
  eps = np.asarray(specs.method.eps)
  warm = np.asarray(specs.method.warm_start) != 0
  paths = [
    jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(agent.params)[0]
  ]
  online, target = jax.tree.leaves(agent.params), jax.tree.leaves(agent.target)
  sigma2, rate = jax.tree.leaves(agent.tsoft.sigma2), jax.tree.leaves(agent.tsoft.rate)
  opt = agent.opt_state
  momentum, v, v_max = (jax.tree.leaves(t) for t in (opt.momentum, opt.second_moment,
                                                      opt.second_moment_max))  # fmt: skip
  skipped = sum(int(np.sum(x)) for x in jax.tree.leaves(agent.tsoft.skipped))
  finite = all(bool(np.all(np.isfinite(x))) for x in jax.tree.leaves((agent.params, agent.target)))
  lines = [
    f"# {out_dir.name}: t-soft statistics per leaf after learning",
    "",
    f"Checks: every online and target parameter finite: {finite}; target-leaf updates skipped"
    f" for a non-finite online leaf (all agents): {skipped}; non-finite values in the CSVs:"
    f" {_non_finite_csv_values(out_dir)}.",
    "",
    "Medians over the method's agents [min, max]; x = Delta^2 / (sigma^2 + eps), w = (nu + 1)"
    " / (nu + x) (eq. 8), tau_i of the last update. The optimizer's side: mean |m| is TLaProp's"
    " last step over the learning rate (about 1 for a normalised step), and sqrt(v / v_max)"
    " (median over the leaf's elements) how far d-AmsGrad's running max holds the normaliser"
    " above the current gradient scale.",
    "",
  ]
  for method in dict.fromkeys(m for m, _ in config.grid):
    preset = config.method_specs[method].update
    if preset.tau >= 1:
      continue
    agents = [i for i, (m, _) in enumerate(config.grid) if m == method]
    nu = preset.nu
    lines += [
      f"## {method} (tau = {preset.tau:g}, nu = {nu:g}, eps = {float(eps[agents[0]]):g},"
      f" warm start: {'on' if warm[agents[0]] else 'off'})",
      "",
      "| leaf | size | mean abs(theta - phi) | Delta^2 | sigma^2 | x | w | tau_i | mean abs(m)"
      " | sqrt(v / v_max) |",
      "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    leaves = zip(paths, online, target, sigma2, rate, momentum, v, v_max, strict=True)
    for path, th, ph, s2, r, m, vi, vm in leaves:
      diff = np.asarray(th[agents], np.float64) - np.asarray(ph[agents], np.float64)
      flat = diff.reshape(len(agents), -1)
      mad, d2 = np.abs(flat).mean(1), np.square(flat).mean(1)
      x = d2 / (np.asarray(s2[agents], np.float64) + eps[agents])
      w = np.full_like(x, 1.0) if math.isinf(nu) else (nu + 1) / (nu + x)
      cells = [_median_range(v) for v in (mad, d2, np.asarray(s2[agents]), x, w)]
      cells.append(_median_range(np.asarray(r[agents]), fmt=".6f"))
      step = np.abs(np.asarray(m[agents], np.float64).reshape(len(agents), -1)).mean(1)
      ratio = np.sqrt(np.asarray(vi[agents], np.float64) / np.maximum(vm[agents], 1e-300))
      cells += [_median_range(step), _median_range(np.median(ratio.reshape(len(agents), -1), 1))]
      lines.append(f"| `{path}` | {flat.shape[1]} | " + " | ".join(cells) + " |")
    lines.append("")
  return "\n".join(lines)


def _non_finite_csv_values(out_dir: Path) -> int:
  count = 0
  for name in ("episodes.csv", "scores.csv"):
    if (out_dir / name).exists():
      for row in results.read_csv(out_dir / name):
        for key, value in row.items():
          if key not in ("task", "method", "seed"):
            count += sum(not math.isfinite(float(x)) for x in value.split(";"))
  return count


def _median_range(values: np.ndarray, fmt: str = ".2e") -> str:
  values = np.asarray(values, np.float64)
  return f"{np.median(values):{fmt}} [{values.min():{fmt}}, {values.max():{fmt}}]"


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(prog="python -m experiments leaf-stats", description=__doc__)
  parser.add_argument("dir", type=Path)
  parser.add_argument("--out", type=Path, default=None, help="default: DIR/leaf_stats.md")
  args = parser.parse_args(argv)
  if not (args.dir / CHECKPOINT_FILE).exists():
    print(f"error: {args.dir} holds no checkpoint", file=sys.stderr)
    return 2
  out = args.out or args.dir / LEAF_STATS_FILE
  out.write_text(leaf_table(args.dir))
  print(out)
  return 0
