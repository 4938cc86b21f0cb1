"""The paper's figures as PNGs: a study's four, and Figs. 4-7 over a folder of studies."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.config import EPISODES_FILE, FIGURE_FILES
from experiments.results.files import per_seed_curves, read_csv, task_dirs
from experiments.results.stats import (
  mean_ci,
  mean_ci_along,
  scores_by_method,
  smooth,
  smoothing_window,
)

# One colour per method in every figure.
METHOD_COLORS = {"none": "tab:blue", "hard": "tab:orange", "soft": "tab:green", "t-soft": "tab:red"}


def _band(
  ax, curves: list[np.ndarray], label: str, window: int = 1, color=None, style: str = "-"
) -> None:
  curves = [smooth(c, window) for c in curves]
  length = min(len(c) for c in curves)
  if length == 0:
    return
  mean, half = mean_ci_along(np.stack([c[:length] for c in curves]))
  x = np.arange(length) + (window - 1)  # the episode that ends each window
  color = color or METHOD_COLORS.get(label)
  ax.plot(x, mean, style, label=label, color=color)
  if len(curves) > 1:
    ax.fill_between(x, mean - half, mean + half, alpha=0.25, color=color)


def write_figures(out_dir: Path) -> list[Path]:
  """The paper's figures as PNGs: learning curves, normalised scores, tau_i, divergence."""
  out_dir = Path(out_dir)
  return [_save(fig, out_dir / name) for name, fig in study_figures(out_dir).items()]


def study_figures(out_dir: Path) -> dict:
  """A study's four figures as matplotlib figures, by file name (`FIGURE_FILES`):
  learning curves (a line and a 95% band per method), normalised test scores (a bar per
  method and a dot per agent), tau_i of both targets (mean / max / min; the methods that
  copy, tau = 1, left out) and the divergence (a line and a band per method)."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  out_dir = Path(out_dir)
  rows = read_csv(out_dir / EPISODES_FILE)
  task, _, normalised = scores_by_method(out_dir)
  figures = {}

  window = smoothing_window(rows)
  smoothed = f", moving average of {window}" if window > 1 else ""
  fig, ax = plt.subplots(figsize=(6, 4))
  for method, curves in per_seed_curves(rows, "return").items():
    _band(ax, curves, method, window)
  ax.set(
    xlabel="episode", ylabel="return", title=f"{task}: learning curves\n(mean, 95% CI{smoothed})"
  )
  ax.legend()
  figures[FIGURE_FILES[0]] = fig

  fig, ax = plt.subplots(figsize=(5, 4))
  methods = list(normalised)
  means, halves = zip(*(mean_ci(normalised[m]) for m in methods), strict=True)
  ax.bar(methods, means, yerr=np.nan_to_num(halves), capsize=6, color="tab:blue", alpha=0.8)
  for i, m in enumerate(methods):
    ax.scatter(np.full(len(normalised[m]), i), normalised[m], color="k", s=10, zorder=3)
  ax.set(ylabel="normalised test score", title=f"{task}: test scores (mean, 95% CI)")
  ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]))
  figures[FIGURE_FILES[1]] = fig

  # Methods with tau = 1 (none, hard) copy: their tau_i is 1 throughout and would squash
  # the scale on which t-soft's tau_i moves around tau; they are named in the title instead.
  copying = sorted({r["method"] for r in rows if float(r["value_rate_max"]) == 1.0})
  fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
  for r, network in enumerate(("value", "policy")):
    for c, stat in enumerate(("mean", "max", "min")):
      ax = axes[r, c]
      for method, curves in per_seed_curves(rows, f"{network}_rate_{stat}").items():
        if method not in copying:
          _band(ax, curves, method)
      ax.set(title=f"{stat} of tau_i, {network} target", xlabel="episode")
  if axes[0, 0].get_legend_handles_labels()[0]:
    axes[0, 0].legend()
  note = f" ({', '.join(copying)}: tau_i = 1, not drawn)" if copying else ""
  fig.suptitle(f"{task}: update rates tau_i over learning (episode means){note}")
  figures[FIGURE_FILES[2]] = fig

  fig, ax = plt.subplots(figsize=(6, 4))
  for method, curves in per_seed_curves(rows, "divergence").items():
    _band(ax, curves, method, window)
  ax.set(
    xlabel="episode",
    ylabel="mean|theta - phi| + mean|eta - zeta|",
    title=f"{task}: divergence of the targets\n(episode means{smoothed})",
  )
  ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
  ax.legend()
  figures[FIGURE_FILES[3]] = fig
  return figures


def _figure_width(columns: int) -> float:
  """A panel per task; one panel alone is widened so that the figure's title fits."""
  return max(4.2 * columns, 7.0)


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


def write_collection_figures(root: Path) -> list[Path]:
  """`collection_figures`, saved as PNGs in `root` (`COLLECTION_FIGURE_FILES`)."""
  root = Path(root)
  return [_save(fig, root / name) for name, fig in collection_figures(root).items()]


def collection_figures(root: Path) -> dict:
  """The paper's Figs. 4-7 over the studies named after their tasks (`task_dirs`), as
  matplotlib figures by file name.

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
  figures = {}

  fig, axes = plt.subplots(1, n, figsize=(_figure_width(n), 3.6), squeeze=False)
  for ax, path in zip(axes[0], dirs, strict=True):
    window = smoothing_window(rows[path.name])
    for method, curves in per_seed_curves(rows[path.name], "return").items():
      _band(ax, curves, method, window)
    ax.set(title=f"{path.name} (moving average of {window})", xlabel="episode", ylabel="return")
  axes[0, 0].legend()
  fig.suptitle("Learning curves (mean over seeds, 95% CI)")
  figures[COLLECTION_FIGURE_FILES[0]] = fig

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
  figures[COLLECTION_FIGURE_FILES[1]] = fig

  fig, axes = plt.subplots(3, n, figsize=(_figure_width(n), 9), squeeze=False, sharex="col")
  import tsoft_jax

  for c, path in enumerate(dirs):
    window = smoothing_window(rows[path.name])
    for r, stat in enumerate(("mean", "max", "min")):
      ax = axes[r, c]
      for network, style in (("value", "-"), ("policy", "--")):
        for method, curves in per_seed_curves(rows[path.name], f"{network}_rate_{stat}").items():
          if method in ("soft", "t-soft"):
            label = f"{method}, {network}"
            _band(ax, curves, label, window, color=METHOD_COLORS[method], style=style)
      ax.axhline(tsoft_jax.preset("t-soft").tau, color="k", lw=0.8, ls=":")
      ax.set_title(f"{path.name}: {stat} of tau_i\n(moving average of {window})", fontsize=9)
      ax.ticklabel_format(axis="y", useOffset=False)
    axes[-1, c].set(xlabel="episode")
  axes[0, 0].legend(fontsize=8)
  fig.suptitle("Update rates tau_i of the targets (episode means; mean over seeds, 95% CI)")
  figures[COLLECTION_FIGURE_FILES[2]] = fig

  fig, axes = plt.subplots(1, n, figsize=(_figure_width(n), 3.6), squeeze=False)
  for ax, path in zip(axes[0], dirs, strict=True):
    window = smoothing_window(rows[path.name])
    for method, curves in per_seed_curves(rows[path.name], "divergence").items():
      _band(ax, curves, method, window)
    ax.set(title=f"{path.name} (moving average of {window})", xlabel="episode")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
  axes[0, 0].set(ylabel="mean|theta - phi| + mean|eta - zeta|")
  axes[0, 0].legend()
  fig.suptitle("Divergence of the targets from the online networks (episode means)")
  figures[COLLECTION_FIGURE_FILES[3]] = fig
  return figures


# Two (or more) folders of studies of the same tasks, e.g. one study under two rules.
RUN_COLORS = ("tab:gray", "tab:red", "tab:purple", "tab:brown")


def write_comparison_figure(roots: list[Path], labels: list[str], out: Path) -> Path:
  """`comparison_figure`, saved as `out` (a PNG)."""
  return _save(comparison_figure(roots, labels), Path(out))


def comparison_figure(roots: list[Path], labels: list[str]):
  """Folders of studies side by side, per task they share (one column each):

  raw test scores per method (mean and 95% CI; one bar per folder), t-soft's value-target
  tau_i (mean solid, max dashed, min dotted, each in the legend) and the divergence of soft
  (dashed) and t-soft (solid), one colour per folder. Raw scores, since normalised ones are
  per study. Returns the matplotlib figure (rows: scores, tau_i, divergence).
  """
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  if len(roots) != len(labels) or not 2 <= len(roots) <= len(RUN_COLORS):
    raise ValueError(f"give 2 to {len(RUN_COLORS)} folders, one label each")
  folders = [{p.name: p for p in task_dirs(Path(root))} for root in roots]
  tasks = [t for t in folders[0] if all(t in f for f in folders[1:])]
  if not tasks:
    raise ValueError("the folders share no study named after its task")
  n = len(tasks)
  fig, axes = plt.subplots(3, n, figsize=(_figure_width(n), 10), squeeze=False)
  for c, task in enumerate(tasks):
    dirs = [f[task] for f in folders]
    scores = [scores_by_method(d)[1] for d in dirs]
    methods = list(dict.fromkeys(m for s in scores for m in s))
    width = 0.8 / len(dirs)
    ax = axes[0, c]
    for j, (raw, label) in enumerate(zip(scores, labels, strict=True)):
      x = np.arange(len(methods)) + (j - (len(dirs) - 1) / 2) * width
      cis = [mean_ci(raw[m]) if m in raw else (np.nan, np.nan) for m in methods]
      means, halves = (np.asarray(v) for v in zip(*cis, strict=True))
      ax.bar(x, means, width, yerr=np.nan_to_num(halves), capsize=3, label=label,
             color=RUN_COLORS[j], error_kw={"ecolor": "k"})  # fmt: skip
    ax.set_xticks(np.arange(len(methods)), methods)
    ax.set(title=f"{task}: test score", ylabel="raw test score" if c == 0 else None)
    for j, (d, label) in enumerate(zip(dirs, labels, strict=True)):
      rows = read_csv(d / EPISODES_FILE)
      window = smoothing_window(rows)
      for stat, style in (("mean", "-"), ("max", "--"), ("min", ":")):
        curves = per_seed_curves(rows, f"value_rate_{stat}").get("t-soft")
        if curves:
          name = f"{label}: t-soft {stat}"
          _band(axes[1, c], curves, name, window, color=RUN_COLORS[j], style=style)
      divergence = per_seed_curves(rows, "divergence")
      for method, style in (("soft", "--"), ("t-soft", "-")):
        curves = divergence.get(method)
        if curves:
          _band(axes[2, c], curves, f"{label}: {method}", window, color=RUN_COLORS[j], style=style)
    axes[1, c].set(title=f"{task}: t-soft's value-target tau_i", xlabel="episode")
    axes[1, c].ticklabel_format(axis="y", useOffset=False)
    axes[2, c].set(title=f"{task}: divergence", xlabel="episode")
    axes[2, c].ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
  for r in range(3):
    axes[r, 0].legend(fontsize=7)
  fig.suptitle(" vs ".join(labels) + " (mean over seeds, 95% CI; curves: moving averages)")
  return fig
