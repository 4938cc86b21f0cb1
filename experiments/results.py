"""A study's results: tidy CSVs, a Markdown summary and the paper's figures.

Files in the output folder:
  episodes.csv  task, method, seed, episode, return, length, tau_i statistics of the value
                and policy targets, divergence, trace decay (one row per learning episode)
  scores.csv    task, method, seed, test_median, the test returns (';'-separated)
  summary.md    per method: mean test score with its 95% CI, and the normalised score
  figures       learning_curves.png, scores.png, tau.png, divergence.png
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments.config import (
  EPISODES_FILE,
  FIGURE_FILES,
  LOG_FIELDS,
  SCORES_FILE,
  SUMMARY_FILE,
  StudyConfig,
)

EPISODE_COLUMNS = ("task", "method", "seed", "episode", *LOG_FIELDS)


def write_results(
  out_dir: Path,
  config: StudyConfig,
  log: np.ndarray,
  episodes: np.ndarray,
  test_returns: np.ndarray,
) -> None:
  """Writes episodes.csv and scores.csv from the final carry, then summary and figures."""
  task = config.task.task
  with open(out_dir / EPISODES_FILE, "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(EPISODE_COLUMNS)
    for i, (method, seed) in enumerate(config.grid):
      for e in range(min(int(episodes[i]), log.shape[1])):
        writer.writerow([task, method, seed, e, *(f"{v:.6g}" for v in log[i, e])])
  with open(out_dir / SCORES_FILE, "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(["task", "method", "seed", "test_median", "test_returns"])
    for i, (method, seed) in enumerate(config.grid):
      returns = test_returns[i]
      writer.writerow(
        [task, method, seed, f"{np.median(returns):.6g}", ";".join(f"{r:.6g}" for r in returns)]
      )
  write_report(out_dir)
  write_figures(out_dir)


def read_csv(path: Path) -> list[dict]:
  with open(path, newline="") as f:
    return list(csv.DictReader(f))


def mean_ci(values) -> tuple[float, float]:
  """Mean and the half-width of its 95% CI (Student-t over the values)."""
  from scipy import stats

  values = np.asarray(values, float)
  n = len(values)
  if n < 2:
    return float(values.mean()), float("nan")
  half = stats.t.ppf(0.975, n - 1) * values.std(ddof=1) / math.sqrt(n)
  return float(values.mean()), float(half)


def scores_by_method(out_dir: Path) -> tuple[str, dict[str, np.ndarray], dict[str, np.ndarray]]:
  """Test scores per method, raw and normalised per task by the min and max over agents."""
  rows = read_csv(out_dir / SCORES_FILE)
  task = rows[0]["task"]
  raw = defaultdict(list)
  for row in rows:
    raw[row["method"]].append(float(row["test_median"]))
  every = np.concatenate([np.asarray(v) for v in raw.values()])
  low, high = every.min(), every.max()
  span = high - low if high > low else 1.0
  raw = {m: np.asarray(v) for m, v in raw.items()}
  normalised = {m: (v - low) / span for m, v in raw.items()}
  return task, raw, normalised


def write_report(out_dir: Path) -> Path:
  """summary.md: per method, the mean test score with its 95% CI and the normalised score."""
  out_dir = Path(out_dir)
  task, raw, normalised = scores_by_method(out_dir)
  lines = [
    f"# {task}: test scores",
    "",
    "Score of an agent: the median return of its deterministic policy over the test",
    "episodes. Mean over seeds with the 95% CI (Student-t); normalised per task by the min",
    "and max score over all agents.",
    "",
    "| method | seeds | mean score | 95% CI | normalised | 95% CI |",
    "|---|---:|---:|---:|---:|---:|",
  ]
  for method in raw:
    mean, half = mean_ci(raw[method])
    n_mean, n_half = mean_ci(normalised[method])
    lines.append(
      f"| {method} | {len(raw[method])} | {mean:.2f} | ±{half:.2f} | {n_mean:.3f} | ±{n_half:.3f} |"
    )
  episodes = read_csv(out_dir / EPISODES_FILE)
  if episodes:
    lines += ["", "Learning: mean return over the last 10% of each agent's episodes.", ""]
    lines += ["| method | mean final return | 95% CI |", "|---|---:|---:|"]
    per = _curves(episodes, "return")
    for method, curves in per.items():
      finals = [np.mean(c[-max(1, len(c) // 10) :]) for c in curves]
      mean, half = mean_ci(finals)
      lines.append(f"| {method} | {mean:.2f} | ±{half:.2f} |")
  path = out_dir / SUMMARY_FILE
  path.write_text("\n".join(lines) + "\n")
  return path


def _curves(rows: list[dict], column: str) -> dict[str, list[np.ndarray]]:
  per = defaultdict(lambda: defaultdict(list))
  for row in rows:
    per[row["method"]][int(row["seed"])].append((int(row["episode"]), float(row[column])))
  out = {}
  for method, seeds in per.items():
    out[method] = [np.asarray([v for _, v in sorted(points)]) for points in seeds.values()]
  return out


def smoothing_window(rows: list[dict]) -> int:
  """A moving-average window for the learning curves: 1/20 of the episodes, at least 1."""
  episodes = max((int(r["episode"]) for r in rows), default=0) + 1
  return max(1, episodes // 20)


def _smooth(curve: np.ndarray, window: int) -> np.ndarray:
  if window <= 1 or len(curve) < window:
    return curve
  return np.convolve(curve, np.ones(window) / window, mode="valid")


# One colour per method in every figure.
METHOD_COLORS = {"none": "tab:blue", "hard": "tab:orange", "soft": "tab:green", "t-soft": "tab:red"}


def _band(ax, curves: list[np.ndarray], label: str, window: int = 1) -> None:
  curves = [_smooth(c, window) for c in curves]
  length = min(len(c) for c in curves)
  if length == 0:
    return
  stack = np.stack([c[:length] for c in curves])
  mean = stack.mean(0)
  x = np.arange(length) + (window - 1)  # the episode that ends each window
  color = METHOD_COLORS.get(label)
  ax.plot(x, mean, label=label, color=color)
  if len(curves) > 1:
    from scipy import stats

    half = stats.t.ppf(0.975, len(curves) - 1) * stack.std(0, ddof=1) / math.sqrt(len(curves))
    ax.fill_between(x, mean - half, mean + half, alpha=0.25, color=color)


def write_figures(out_dir: Path) -> list[Path]:
  """The paper's figures as PNGs: learning curves, normalised scores, tau_i, divergence."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  out_dir = Path(out_dir)
  rows = read_csv(out_dir / EPISODES_FILE)
  task, _, normalised = scores_by_method(out_dir)
  paths = []

  window = smoothing_window(rows)
  smoothed = f", moving average of {window}" if window > 1 else ""
  fig, ax = plt.subplots(figsize=(6, 4))
  for method, curves in _curves(rows, "return").items():
    _band(ax, curves, method, window)
  ax.set(
    xlabel="episode", ylabel="return", title=f"{task}: learning curves (mean, 95% CI{smoothed})"
  )
  ax.legend()
  paths.append(_save(fig, out_dir / FIGURE_FILES[0]))

  fig, ax = plt.subplots(figsize=(5, 4))
  methods = list(normalised)
  means, halves = zip(*(mean_ci(normalised[m]) for m in methods), strict=True)
  ax.bar(methods, means, yerr=np.nan_to_num(halves), capsize=6, color="tab:blue", alpha=0.8)
  for i, m in enumerate(methods):
    ax.scatter(np.full(len(normalised[m]), i), normalised[m], color="k", s=10, zorder=3)
  ax.set(ylabel="normalised test score", title=f"{task}: test scores (mean, 95% CI)")
  ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]))
  paths.append(_save(fig, out_dir / FIGURE_FILES[1]))

  # Methods with tau = 1 (none, hard) copy: their tau_i is 1 throughout and would squash
  # the scale on which t-soft's tau_i moves around tau; they are named in the title instead.
  copying = sorted({r["method"] for r in rows if float(r["value_rate_max"]) == 1.0})
  fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
  for r, network in enumerate(("value", "policy")):
    for c, stat in enumerate(("mean", "max", "min")):
      ax = axes[r, c]
      for method, curves in _curves(rows, f"{network}_rate_{stat}").items():
        if method not in copying:
          _band(ax, curves, method)
      ax.set(title=f"{stat} of tau_i, {network} target", xlabel="episode")
  if axes[0, 0].get_legend_handles_labels()[0]:
    axes[0, 0].legend()
  note = f" ({', '.join(copying)}: tau_i = 1, not drawn)" if copying else ""
  fig.suptitle(f"{task}: update rates tau_i over learning (episode means){note}")
  paths.append(_save(fig, out_dir / FIGURE_FILES[2]))

  fig, ax = plt.subplots(figsize=(6, 4))
  for method, curves in _curves(rows, "divergence").items():
    _band(ax, curves, method, window)
  ax.set(
    xlabel="episode",
    ylabel="mean|theta - phi| + mean|eta - zeta|",
    title=f"{task}: divergence of the targets (episode means{smoothed})",
  )
  ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
  ax.legend()
  paths.append(_save(fig, out_dir / FIGURE_FILES[3]))
  return paths


def _save(fig, path: Path) -> Path:
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  import matplotlib.pyplot as plt

  plt.close(fig)
  return path
