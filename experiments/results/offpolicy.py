"""The off-policy study's report: soft vs t-soft in rejax's SAC and TD3, clean and corrupted.

Reads every `evals.csv` under a folder (`python -m experiments.offpolicy run` writes one per
agent and task) and writes `offpolicy.md` and one figure per (agent, task).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments.results.files import read_csv
from experiments.results.stats import holm, mean_ci, welch_p_value

REPORT_FILE = "offpolicy.md"
# A run's final score: the mean clean return over its last FINAL_EVALS evaluations.
FINAL_EVALS = 2
METHODS = ("soft", "t-soft")


def load_runs(root: Path) -> dict[tuple[str, str], list[dict]]:
  """(agent, task) -> the rows of its evals.csv, for every evals.csv under `root`."""
  runs = {}
  for path in sorted(Path(root).rglob("evals.csv")):
    rows = read_csv(path)
    if rows:
      runs[(rows[0]["agent"], rows[0]["task"])] = rows
  if not runs:
    raise ValueError(f"no evals.csv under {root}")
  return runs


def curves(rows: list[dict], field: str) -> dict[tuple[str, float], np.ndarray]:
  """(method, corruption) -> array (seeds, evaluations) of `field`."""
  grouped = defaultdict(lambda: defaultdict(list))
  for r in rows:
    grouped[(r["method"], float(r["corruption"]))][int(r["seed"])].append(
      (int(r["eval"]), float(r[field]))
    )
  out = {}
  for key, seeds in grouped.items():
    out[key] = np.asarray([[v for _, v in sorted(evals)] for _, evals in sorted(seeds.items())])
  return out


def final_scores(rows: list[dict]) -> dict[tuple[str, float], np.ndarray]:
  """(method, corruption) -> per seed, the mean clean return of the last evaluations."""
  return {k: v[:, -FINAL_EVALS:].mean(axis=1) for k, v in curves(rows, "return").items()}


def _verdict(diff: float, p: float) -> str:
  if not p < 0.05:
    return "inconclusive"
  return "holds" if diff > 0 else "does not hold"


def comparisons(runs) -> list[dict]:
  """Per (agent, task, corruption): t-soft's final score against soft's (Welch, then Holm
  over all rows); per (agent, task): the drop from clean to corrupted of each method."""
  rows = []
  for (agent, task), data in sorted(runs.items()):
    scores = final_scores(data)
    q = {k: v[:, -1] for k, v in curves(data, "q_target").items()}
    for corruption in sorted({c for _, c in scores}):
      soft, tsoft = scores[("soft", corruption)], scores[("t-soft", corruption)]
      rows.append(
        dict(
          agent=agent,
          task=task,
          corruption=corruption,
          soft=mean_ci(soft),
          tsoft=mean_ci(tsoft),
          p=welch_p_value(tsoft, soft),
          diff=float(tsoft.mean() - soft.mean()),
          q_soft=float(np.mean(q[("soft", corruption)])),
          q_tsoft=float(np.mean(q[("t-soft", corruption)])),
          seeds=len(soft),
        )
      )
  for row, adjusted in zip(rows, holm([r["p"] for r in rows]), strict=True):
    row["p_holm"] = adjusted
    row["verdict"] = _verdict(row["diff"], adjusted)
  return rows


def write_report(root: Path) -> Path:
  root = Path(root)
  runs = load_runs(root)
  rows = comparisons(runs)
  lines = [
    "# Soft vs t-soft in rejax's SAC and TD3 (tau = 0.005, nu = 1), clean and corrupted rewards",
    "",
    f"Final score: the mean clean return over the last {FINAL_EVALS} evaluations of a run; mean",
    "± 95% CI over seeds. p: Welch's test of t-soft against soft; Holm: adjusted over the",
    'table\'s rows. Verdict of "t-soft scores higher than soft" on the Holm-adjusted p',
    "(< 0.05: holds or does not hold by the sign; otherwise inconclusive). Q: the target",
    "critic's mean Q on a replay sample at the end (corrupted rewards inflate it).",
    "",
    "| agent | task | rewards | soft | t-soft | t-soft - soft | p | Holm | verdict | Q soft"
    " | Q t-soft |",
    "|---|---|---|---:|---:|---:|---:|---:|---|---:|---:|",
  ]
  for r in rows:
    rewards = "clean" if r["corruption"] == 0 else f"corrupted ({r['corruption']:g})"
    lines.append(
      f"| {r['agent']} | {r['task']} | {rewards} | {r['soft'][0]:.1f} ± {r['soft'][1]:.1f} "
      f"| {r['tsoft'][0]:.1f} ± {r['tsoft'][1]:.1f} | {r['diff']:+.1f} | {r['p']:.2g} "
      f"| {r['p_holm']:.2g} | {r['verdict']} | {r['q_soft']:.3g} | {r['q_tsoft']:.3g} |"
    )
  lines += ["", "## Drop from clean to corrupted rewards (clean - corrupted final score)", ""]
  lines += ["| agent | task | soft | t-soft | p (drops differ) |", "|---|---|---:|---:|---:|"]
  for (agent, task), data in sorted(runs.items()):
    scores = final_scores(data)
    corrupted = [c for _, c in scores if c > 0]
    if not corrupted:
      continue
    c = max(corrupted)
    drops = {m: scores[(m, 0.0)] - scores[(m, c)] for m in METHODS}
    soft, tsoft = mean_ci(drops["soft"]), mean_ci(drops["t-soft"])
    p = welch_p_value(drops["t-soft"], drops["soft"])
    lines.append(
      f"| {agent} | {task} | {soft[0]:.1f} ± {soft[1]:.1f} | {tsoft[0]:.1f} ± {tsoft[1]:.1f} "
      f"| {p:.2g} |"
    )
  lines += [
    "",
    "## t-soft's tau_i of the critic target (mean over evaluations after the first)",
    "",
  ]
  lines += [
    "| agent | task | rewards | mean tau_i | lowest min | highest max |",
    "|---|---|---|---:|---:|---:|",
  ]
  for (agent, task), data in sorted(runs.items()):
    means, mins, maxs = (curves(data, f) for f in ("rate_mean", "rate_min", "rate_max"))
    for key in sorted(k for k in means if k[0] == "t-soft"):
      rewards = "clean" if key[1] == 0 else f"corrupted ({key[1]:g})"
      lines.append(
        f"| {agent} | {task} | {rewards} | {means[key][:, 1:].mean():.5f} "
        f"| {mins[key][:, 1:].min():.5f} | {maxs[key][:, 1:].max():.5f} |"
      )
  for key, data in sorted(runs.items()):
    figure = root / f"offpolicy_{key[0]}_{key[1]}.png"
    _figure(data, figure, key)
    lines += ["", f"![{key[0]} on {key[1]}]({figure.name})"]
  path = root / REPORT_FILE
  path.write_text("\n".join(lines) + "\n")
  return path


def _figure(rows: list[dict], path: Path, key: tuple[str, str]) -> None:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  steps = sorted({int(r["step"]) for r in rows})
  fields = [
    ("return", "clean return"),
    ("rate_mean", "mean τ_i (critic)"),
    ("divergence", "mean |θ - φ| (critic)"),
    ("q_target", "target Q"),
  ]
  fig, axes = plt.subplots(1, len(fields), figsize=(4.0 * len(fields), 3.2))
  for ax, (field, label) in zip(axes, fields, strict=True):
    for (method, corruption), values in sorted(curves(rows, field).items()):
      mean = values.mean(axis=0)
      half = np.asarray([mean_ci(values[:, k])[1] for k in range(values.shape[1])])
      style = "-" if corruption == 0 else "--"
      color = "tab:blue" if method == "soft" else "tab:red"
      name = f"{method}, {'clean' if corruption == 0 else f'corrupted {corruption:g}'}"
      ax.plot(steps, mean, style, color=color, label=name)
      if values.shape[0] > 1:
        ax.fill_between(steps, mean - half, mean + half, color=color, alpha=0.12)
    ax.set_title(label, fontsize=9)
    ax.set_xlabel("environment steps")
  axes[0].legend(fontsize=7)
  fig.suptitle(f"{key[0].upper()} on {key[1]}: mean and 95% CI over seeds", fontsize=10)
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)
