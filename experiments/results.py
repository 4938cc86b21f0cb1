"""A study's results: tidy CSVs, a Markdown summary and the paper's figures.

Files in the output folder:
  episodes.csv  task, method, seed, episode, return, length, tau_i statistics of the value
                and policy targets, divergence, trace decay (one row per learning episode)
  scores.csv    task, method, seed, test_median, the test returns (';'-separated)
  summary.md    per method: mean test score with its 95% CI, and the normalised score
  figures       learning_curves.png, scores.png, tau.png, divergence.png

A folder of studies (one subfolder each, `reproduce`'s output) gets a combined summary.md
(`write_collection_report`: scores, Welch's t-tests, tau_i and divergence tables) and the
paper's Figs. 4-7 over the subfolders named after their task (`write_collection_figures`).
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


def _band(
  ax, curves: list[np.ndarray], label: str, window: int = 1, color=None, style: str = "-"
) -> None:
  curves = [_smooth(c, window) for c in curves]
  length = min(len(c) for c in curves)
  if length == 0:
    return
  stack = np.stack([c[:length] for c in curves])
  mean = stack.mean(0)
  x = np.arange(length) + (window - 1)  # the episode that ends each window
  color = color or METHOD_COLORS.get(label)
  ax.plot(x, mean, style, label=label, color=color)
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
    xlabel="episode", ylabel="return", title=f"{task}: learning curves\n(mean, 95% CI{smoothed})"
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
    title=f"{task}: divergence of the targets\n(episode means{smoothed})",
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


# A folder of studies (`reproduce`'s output): one subfolder per study.
COLLECTION_FIGURE_FILES = (
  "fig4_learning_curves.png",
  "fig5_scores.png",
  "fig6_tau.png",
  "fig7_divergence.png",
)


def study_dirs(root: Path) -> list[Path]:
  """The finished studies (subfolders with a scores.csv) of `root`, the paper's tasks first."""
  from experiments.config import TASKS

  found = [p for p in Path(root).iterdir() if (p / SCORES_FILE).exists()]
  order = {task: i for i, task in enumerate(TASKS)}
  return sorted(found, key=lambda p: (order.get(p.name, len(order)), p.name))


def task_dirs(root: Path) -> list[Path]:
  """The studies of `root` named after their task: the ones the grid figures draw."""
  from experiments.config import TASKS

  return [p for p in study_dirs(root) if p.name in TASKS]


def welch_p_value(a, b) -> float:
  """Two-sided p-value of Welch's t-test that two sets of scores have the same mean."""
  from scipy import stats

  a, b = np.asarray(a, float), np.asarray(b, float)
  if len(a) < 2 or len(b) < 2 or (a.std() == 0 and b.std() == 0):
    return float("nan")
  return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def write_collection_report(root: Path, reference: str = "t-soft") -> Path:
  """root/summary.md: every study's test scores, and each method against `reference`.

  Per study: the mean test score with its 95% CI, raw and normalised (per study by the
  min and max over its agents, the paper's Fig. 5), the number of seeds, and the p-value
  of Welch's t-test of the method's raw scores against the reference method's.
  """
  root = Path(root)
  lines = [
    "# Test scores of every study",
    "",
    "Score of an agent: the median return of its deterministic policy over the test episodes.",
    "Mean over seeds with the 95% CI (Student-t); normalised per study by the min and max",
    f"score over its agents; p: Welch's t-test of the raw scores against {reference}'s.",
    "",
  ]
  for path in study_dirs(root):
    _, raw, normalised = scores_by_method(path)
    rows = read_csv(path / EPISODES_FILE)
    lines += [
      f"## {path.name}",
      "",
      f"Learning per agent: {_learning_steps(rows)}.",
      "",
      f"| method | seeds | mean score | 95% CI | normalised | 95% CI | below 0.5 |"
      f" p vs {reference} |",
      "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for method in raw:
      mean, half = mean_ci(raw[method])
      n_mean, n_half = mean_ci(normalised[method])
      below = int(np.sum(normalised[method] < 0.5))
      p = welch_p_value(raw[method], raw[reference]) if reference in raw else float("nan")
      p_text = "" if method == reference or not np.isfinite(p) else f"{p:.3g}"
      lines.append(
        f"| {method} | {len(raw[method])} | {mean:.2f} | ±{half:.2f} | {n_mean:.3f}"
        f" | ±{n_half:.3f} | {below} | {p_text} |"
      )
    lines += ["", *_rate_table(rows), "", *_divergence_table(rows, reference), ""]
  path = root / SUMMARY_FILE
  path.write_text("\n".join(lines))
  return path


def _learning_steps(rows: list[dict]) -> str:
  """'E logged episodes, S steps in them (means over agents)' from episodes.csv rows."""
  agents = {(r["method"], r["seed"]) for r in rows}
  if not agents:
    return "no episodes logged"
  episodes = len(rows) / len(agents)
  steps = sum(float(r["length"]) for r in rows) / len(agents)
  return f"{episodes:.0f} logged episodes, {steps:,.0f} steps in them (means over agents)"


def _rate_table(rows: list[dict]) -> list[str]:
  """tau_i of the methods whose targets blend (tau < 1): the evidence of the paper's Fig. 6."""
  import tsoft_jax

  lines = [
    "tau_i over the leaves of each target: the episode means of their mean / max / min,",
    "averaged over agents and episodes, [lowest, highest episode]; then the share of episodes",
    "in which the mean is below the design tau, the max above it, the min below it. Methods",
    "with tau = 1 copy (tau_i = 1) and are left out.",
    "",
    "| method | tau | network | mean tau_i | max tau_i | min tau_i | mean < tau | max > tau"
    " | min < tau |",
    "|---|---:|---|---:|---:|---:|---:|---:|---:|",
  ]
  by_method = defaultdict(list)
  for r in rows:
    by_method[r["method"]].append(r)
  for method, method_rows in by_method.items():
    tau = tsoft_jax.preset(method).tau
    if tau >= 1:
      continue
    for network in ("value", "policy"):
      stats = {
        stat: np.asarray([float(r[f"{network}_rate_{stat}"]) for r in method_rows])
        for stat in ("mean", "max", "min")
      }
      cells = [f"{v.mean():.6f} [{v.min():.6f}, {v.max():.6f}]" for v in stats.values()]
      shares = [
        np.mean(stats["mean"] < tau),
        np.mean(stats["max"] > tau),
        np.mean(stats["min"] < tau),
      ]
      lines.append(
        f"| {method} | {tau:g} | {network} | {' | '.join(cells)} | "
        + " | ".join(f"{x:.3f}" for x in shares)
        + " |"
      )
  return lines


def _divergence_table(rows: list[dict], reference: str) -> list[str]:
  """The divergence of the targets per method (the paper's Fig. 7), against `reference`'s."""
  curves = _curves(rows, "divergence")
  lines = [
    "Divergence mean|theta - phi| + mean|eta - zeta| (per agent: its mean over episodes;",
    "mean over seeds with the 95% CI); 'episodes <= ref' is the share of episodes in which",
    f"the seed-mean divergence of {reference} is at most the method's (over the episodes every",
    "seed logged).",
    "",
    f"| method | divergence | 95% CI | {reference} / method | episodes <= ref |",
    "|---|---:|---:|---:|---:|",
  ]
  ref = curves.get(reference)
  ref_mean = None
  if ref:
    length = min(len(c) for c in ref)
    ref_mean = np.stack([c[:length] for c in ref]).mean(0)
  for method, method_curves in curves.items():
    per_agent = [float(np.mean(c)) for c in method_curves if len(c)]
    mean, half = mean_ci(per_agent)
    ratio = share = ""
    if ref_mean is not None and method != reference and mean > 0:
      ratio = f"{mean_ci([float(np.mean(c)) for c in ref if len(c)])[0] / mean:.3f}"
      length = min(len(ref_mean), *(len(c) for c in method_curves))
      curve = np.stack([c[:length] for c in method_curves]).mean(0)
      share = f"{float(np.mean(ref_mean[:length] <= curve)):.3f}"
    lines.append(f"| {method} | {mean:.4g} | ±{half:.2g} | {ratio} | {share} |")
  return lines


def write_collection_figures(root: Path) -> list[Path]:
  """The paper's Figs. 4-7 over the studies named after their tasks (`task_dirs`).

  fig4: learning curves, one panel per task; fig5: normalised test scores of every method
  on every task, one bar chart with 95% CIs; fig6: mean / max / min of tau_i of the value
  and policy targets (soft and t-soft); fig7: the divergence of the targets.
  """
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  root = Path(root)
  dirs = task_dirs(root)
  if not dirs:
    raise ValueError(f"{root} holds no finished study named after its task")
  rows = {p.name: read_csv(p / EPISODES_FILE) for p in dirs}
  n = len(dirs)
  paths = []

  fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False)
  for ax, path in zip(axes[0], dirs, strict=True):
    window = smoothing_window(rows[path.name])
    for method, curves in _curves(rows[path.name], "return").items():
      _band(ax, curves, method, window)
    ax.set(title=f"{path.name} (moving average of {window})", xlabel="episode", ylabel="return")
  axes[0, 0].legend()
  fig.suptitle("Learning curves (mean over seeds, 95% CI)")
  paths.append(_save(fig, root / COLLECTION_FIGURE_FILES[0]))

  fig, ax = plt.subplots(figsize=(2.2 + 1.8 * n, 4))
  scores = [scores_by_method(p)[2] for p in dirs]
  methods = list(dict.fromkeys(m for s in scores for m in s))
  width = 0.8 / len(methods)
  for j, method in enumerate(methods):
    x = np.arange(n) + (j - (len(methods) - 1) / 2) * width
    stats = [mean_ci(s[method]) if method in s else (np.nan, np.nan) for s in scores]
    means, halves = (np.asarray(v) for v in zip(*stats, strict=True))
    ax.bar(x, means, width, yerr=np.nan_to_num(halves), capsize=3, label=method,
           color=METHOD_COLORS.get(method), error_kw={"ecolor": "k"})  # fmt: skip
  ax.set_xticks(np.arange(n), [p.name for p in dirs])
  ax.set(ylabel="normalised test score", title="Test scores (mean over seeds, 95% CI)")
  ax.set_ylim(0, 1.05)
  ax.legend(ncols=len(methods), loc="upper center", bbox_to_anchor=(0.5, -0.1))
  paths.append(_save(fig, root / COLLECTION_FIGURE_FILES[1]))

  fig, axes = plt.subplots(3, n, figsize=(4.2 * n, 9), squeeze=False, sharex="col")
  import tsoft_jax

  for c, path in enumerate(dirs):
    window = smoothing_window(rows[path.name])
    for r, stat in enumerate(("mean", "max", "min")):
      ax = axes[r, c]
      for network, style in (("value", "-"), ("policy", "--")):
        for method, curves in _curves(rows[path.name], f"{network}_rate_{stat}").items():
          if method in ("soft", "t-soft"):
            label = f"{method}, {network}"
            _band(ax, curves, label, window, color=METHOD_COLORS[method], style=style)
      ax.axhline(tsoft_jax.preset("t-soft").tau, color="k", lw=0.8, ls=":")
      ax.set_title(f"{path.name}: {stat} of tau_i\n(moving average of {window})", fontsize=9)
      ax.ticklabel_format(axis="y", useOffset=False)
    axes[-1, c].set(xlabel="episode")
  axes[0, 0].legend(fontsize=8)
  fig.suptitle("Update rates tau_i of the targets (episode means; mean over seeds, 95% CI)")
  paths.append(_save(fig, root / COLLECTION_FIGURE_FILES[2]))

  fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False)
  for ax, path in zip(axes[0], dirs, strict=True):
    window = smoothing_window(rows[path.name])
    for method, curves in _curves(rows[path.name], "divergence").items():
      _band(ax, curves, method, window)
    ax.set(title=f"{path.name} (moving average of {window})", xlabel="episode")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
  axes[0, 0].set(ylabel="mean|theta - phi| + mean|eta - zeta|")
  axes[0, 0].legend()
  fig.suptitle("Divergence of the targets from the online networks (episode means)")
  paths.append(_save(fig, root / COLLECTION_FIGURE_FILES[3]))
  return paths
