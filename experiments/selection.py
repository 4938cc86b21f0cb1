"""The appendix's selection study on CartPole: one factor of the target update at a time.

The paper (§4.3 and its appendix) chose its comparison methods (Table 3) on
CartPoleContinuousBulletEnv-v0 by varying the object of the target network (value, policy,
all), the interval n in {1, 3, 5}, tau in {0.1, ..., 1.0} and nu in {0.1, 1, 10, inf}. Here each
factor varies around a base, the others at the paper's choices:

  object  soft (n = 1, tau = 0.5, nu = inf) with a target on the value net, the policy, or both
  n       hard (tau = 1, nu = inf) with n = 1 (that is "none"), 3 (the paper's hard), 5
  tau     soft (n = 1, nu = inf, both networks) at tau = 0.1, ..., 1.0 (tau = 1 is "none")
  nu      tau = 0.5, n = 1, both networks, nu = 0.1, 1 (the paper's t-soft), 10, inf (soft)

The paper's figure crosses object, n and nu with every tau (80 conditions); one factor at a
time is 17 conditions, 170 agents at 10 seeds, which one compiled program runs (the conditions
are traced per-agent values: `experiments.config.method_spec`).

  python -m experiments selection run --out DIR [--episodes 150] [--max-steps N]
  python -m experiments selection report DIR       # DIR/selection.md and selection.png
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

if __name__ == "__main__":  # the old entry point: one line naming the command
  sys.exit("python -m experiments.selection is now: python -m experiments selection ...")

import numpy as np

from experiments.config import TASK_EPISODES, StudyConfig, TaskConfig, task_spec
from experiments.results.stats import holm, mean_ci, scores_by_method, welch_p_value

# factor -> [(level, method name)]; the paper's choice of each factor is marked in PAPER_CHOICE.
FACTORS: dict[str, list[tuple[str, str]]] = {
  "object": [("value", "soft[object=value]"), ("policy", "soft[object=policy]"), ("all", "soft")],
  "n": [("1", "none"), ("3", "hard"), ("5", "hard[n=5]")],
  "tau": [
    (f"{t / 10:g}", "soft" if t == 5 else "none" if t == 10 else f"soft[tau={t / 10:g}]")
    for t in range(1, 11)
  ],
  "nu": [("0.1", "t-soft[nu=0.1]"), ("1", "t-soft"), ("10", "t-soft[nu=10]"), ("inf", "soft")],
}
# Table 3 and §4.3: both networks, n = 3 for hard, tau = 0.5, nu = 1.
PAPER_CHOICE = {"object": "all", "n": "3", "tau": "0.5", "nu": "1"}
SELECTION_FILE = "selection.md"
SELECTION_FIGURE = "selection.png"


def selection_methods() -> tuple[str, ...]:
  """Every condition once, in the order of FACTORS (17 methods)."""
  names: list[str] = []
  for levels in FACTORS.values():
    names += [name for _, name in levels if name not in names]
  return tuple(names)


def factor_table(normalised: dict[str, np.ndarray]) -> list[dict]:
  """Per factor and level: mean normalised score, its 95% CI, and the test of the paper's
  choice against each other level (Welch; Holm over all of them)."""
  rows = []
  for factor, levels in FACTORS.items():
    choice = dict(levels)[PAPER_CHOICE[factor]]
    for level, name in levels:
      mean, half = mean_ci(normalised[name])
      p = math.nan if name == choice else welch_p_value(normalised[choice], normalised[name])
      rows.append(
        dict(
          factor=factor,
          level=level,
          method=name,
          mean=mean,
          ci=half,
          p=p,
          paper=level == PAPER_CHOICE[factor],
        )
      )
  for row, adjusted in zip(rows, holm([r["p"] for r in rows]), strict=True):
    row["p_holm"] = adjusted
  return rows


def verdicts(rows: list[dict]) -> dict[str, str]:
  """Per factor: whether the paper's choice is best, tied with the best, or beaten."""
  out = {}
  for factor in FACTORS:
    levels = [r for r in rows if r["factor"] == factor]
    best = max(levels, key=lambda r: r["mean"])
    chosen = next(r for r in levels if r["paper"])
    if best is chosen:
      out[factor] = f"the paper's choice ({chosen['level']}) is best"
    elif not best["p_holm"] < 0.05:
      out[factor] = (
        f"tied: {best['level']} scores highest ({best['mean']:.2f} vs {chosen['mean']:.2f}), "
        f"Holm-adjusted p = {best['p_holm']:.2g}"
      )
    else:
      out[factor] = (
        f"beaten: {best['level']} ({best['mean']:.2f}) over {chosen['level']} "
        f"({chosen['mean']:.2f}), Holm-adjusted p = {best['p_holm']:.2g}"
      )
  return out


def write_report(out_dir: Path) -> Path:
  """selection.md (the table and the verdicts) and selection.png (one panel per factor)."""
  out_dir = Path(out_dir)
  task, raw, normalised = scores_by_method(out_dir)
  missing = [m for m in selection_methods() if m not in normalised]
  if missing:
    raise ValueError(f"{out_dir} lacks the selection study's methods {missing}")
  rows = factor_table(normalised)
  success = task_spec(task).success_score
  lines = [
    f"# Selection study ({task}): one factor of the target update at a time",
    "",
    "Normalised test scores (by the min and max over all agents of the study), mean and 95% CI",
    "over the seeds; p: Welch's test of the paper's choice (*) against each level; Holm: the",
    "same, Holm-adjusted over all of the table's tests. Raw: the test score (median return of",
    "the test episodes), mean ± 95% CI; successes: agents scoring at least "
    + (f"{success:g}." if success is not None else "(no threshold for this task)."),
    "",
    "| factor | level | method | normalised score | raw score | successes | p | Holm |",
    "|---|---|---|---:|---:|---:|---:|---:|",
  ]
  for r in rows:
    mark = " *" if r["paper"] else ""
    p = "" if math.isnan(r["p"]) else f"{r['p']:.2g}"
    ph = "" if math.isnan(r["p_holm"]) else f"{r['p_holm']:.2g}"
    scores = raw[r["method"]]
    raw_mean, raw_ci = mean_ci(scores)
    wins = "—" if success is None else f"{int(np.sum(scores >= success))}/{len(scores)}"
    lines.append(
      f"| {r['factor']} | {r['level']}{mark} | `{r['method']}` | {r['mean']:.2f} ± {r['ci']:.2f}"
      f" | {raw_mean:.1f} ± {raw_ci:.1f} | {wins} | {p} | {ph} |"
    )
  lines += ["", "## Verdicts", ""]
  lines += [f"- **{factor}**: {text}" for factor, text in verdicts(rows).items()]
  path = out_dir / SELECTION_FILE
  path.write_text("\n".join(lines) + "\n")
  _figure(rows, out_dir / SELECTION_FIGURE, task)
  return path


def _figure(rows: list[dict], path: Path, task: str) -> None:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, axes = plt.subplots(1, len(FACTORS), figsize=(3.2 * len(FACTORS), 3.0), sharey=True)
  for ax, factor in zip(axes, FACTORS, strict=True):
    levels = [r for r in rows if r["factor"] == factor]
    x = np.arange(len(levels))
    colors = ["tab:red" if r["paper"] else "tab:blue" for r in levels]
    ax.bar(x, [r["mean"] for r in levels], yerr=[r["ci"] for r in levels], color=colors, capsize=2)
    ax.set_xticks(x, [r["level"] for r in levels])
    ax.set_title(factor)
  axes[0].set_ylabel("normalised test score")
  fig.suptitle(f"{task}: one factor at a time (red: the paper's choice)", fontsize=10)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(
    prog="python -m experiments selection",
    description=__doc__,
    formatter_class=argparse.RawDescriptionHelpFormatter,
  )
  sub = parser.add_subparsers(dest="command", required=True)
  run = sub.add_parser("run", help="run the study (cartpole, 17 conditions x seeds)")
  run.add_argument("--out", type=Path, required=True)
  run.add_argument(
    "--episodes",
    default=str(TASK_EPISODES["cartpole"]),
    help="learning episodes per agent (default: the cart-pole's budget, 150)",
  )
  run.add_argument("--max-steps", default=None)
  run.add_argument("--seeds", default="10")
  run.add_argument("--quiet", action="store_true", help="no progress line")
  from experiments import distributed

  distributed.add_arguments(run)
  report = sub.add_parser("report", help="selection.md and selection.png of a finished study")
  report.add_argument("dir", type=Path)
  args = parser.parse_args(argv)
  if args.command == "report":
    print(write_report(args.dir))
    return 0
  rest = sys.argv[2:] if argv is None else list(argv)
  if (status := distributed.start(args, ["selection", *rest])) is not None:
    return status
  status = run_selection(
    args.out, int(args.episodes), _optional_int(args.max_steps), int(args.seeds),
    progress=not args.quiet,
  )  # fmt: skip
  if status == 0 and distributed.is_primary():
    print(write_report(args.out))
  return status


def selection_study(episodes: int, max_steps: int | None, seeds: int) -> StudyConfig:
  """The selection study: the cart-pole, the 17 conditions of `selection_methods`."""
  task = TaskConfig("cartpole", episodes=episodes, max_steps=max_steps)
  return StudyConfig(task=task, methods=selection_methods(), seeds=seeds)


def run_selection(
  out: Path, episodes: int, max_steps: int | None, seeds: int, progress: bool = True
) -> int:
  """Runs (or resumes) the selection study into `out`, as `python -m experiments run` runs
  a study (progress, checkpoints, config.json). Returns the exit status."""
  from experiments import compat, noise, study

  noise.silence()  # the known third-party messages a user cannot act on (experiments/noise.py)
  try:
    compat.check_physics()
    study.run_study(selection_study(episodes, max_steps, seeds), out, progress=progress)
  except (ValueError, compat.UnsupportedPhysicsError) as error:
    # Bad input, a folder holding another study or in use by another run (`engine.exclusive`).
    print(f"error: {error}", file=sys.stderr)
    return 2
  except KeyboardInterrupt:  # the engine has said where the checkpoint is
    return 130
  return 0


def _optional_int(text: str | None) -> int | None:
  return None if text is None else int(text)
