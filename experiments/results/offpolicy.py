"""The off-policy study's report: soft vs t-soft in rejax's SAC and TD3, clean and corrupted.

Reads every `evals.csv` under a folder (`python -m experiments offpolicy run` writes one per
agent and task) and writes `offpolicy.md` and one figure per (agent, task).
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments.results.files import read_corrections, read_csv
from experiments.results.stats import holm, mean_ci, welch_p_value

REPORT_FILE = "offpolicy.md"
# A run's final score: the mean clean return over its last FINAL_EVALS evaluations.
FINAL_EVALS = 2
METHODS = ("soft", "t-soft")
# rejax's `fill_buffer` default: no update before this step (a run's config.json may say).
LEARNING_STARTS = 2048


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


def load_configs(root: Path) -> dict[tuple[str, str], dict]:
  """(agent, task) -> its run's config.json (budgets, throughput), where there is one.

  A run of the study engine keeps the study under "study" and its last stretch's timing
  under "timing"; the one-call runner before it (2026-12-16) wrote both flat. Either reads
  as one flat dict."""
  configs = {}
  for path in sorted(Path(root).rglob("config.json")):
    config = _flat(json.loads(path.read_text()))
    if "agent" in config and "task" in config:
      configs[(config["agent"], config["task"])] = config
  return configs


def _flat(config: dict) -> dict:
  if not isinstance(config.get("study"), dict):
    return config
  return {
    **config["study"],
    **config.get("timing", {}),
    "date": str(config.get("started", ""))[:10],
  }


def learning_steps(rows: list[dict], learning_starts: int = LEARNING_STARTS) -> list[int]:
  """The evaluations' indices after the first update (before it the critic has not moved)."""
  return sorted({int(r["eval"]) for r in rows if int(r["step"]) > learning_starts})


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
  over all rows)."""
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
  _holm_verdicts(rows)
  return rows


def _holm_verdicts(rows: list[dict]) -> None:
  """Holm over the rows' p; the verdict of "t-soft better" by the sign of `diff`."""
  for row, adjusted in zip(rows, holm([r["p"] for r in rows]), strict=True):
    row["p_holm"] = adjusted
    row["verdict"] = _verdict(row["diff"], adjusted)


def robustness(runs) -> list[dict]:
  """Per (agent, task) with corrupted runs: does t-soft stay closer to its clean runs?

  Per seed, the return's drop (clean final score - corrupted) and the target critic's shift
  |Q corrupted - Q clean| at the end, for each method; Welch's test of t-soft against
  soft and Holm over the rows, per measure. `diff` > 0 means t-soft closer to clean.
  """
  drops, shifts = [], []
  for (agent, task), data in sorted(runs.items()):
    scores = final_scores(data)
    q = {k: v[:, -1] for k, v in curves(data, "q_target").items()}
    corrupted = sorted({c for _, c in scores if c > 0})
    if not corrupted:
      continue
    c = corrupted[-1]
    # Paired by seed (a seed's clean and corrupted runs start from the same key), so the
    # clean runs' spread is in the drop's.
    drop = {m: scores[(m, 0.0)] - scores[(m, c)] for m in METHODS}
    shift = {m: np.abs(q[(m, c)] - q[(m, 0.0)]) for m in METHODS}
    for out, values in ((drops, drop), (shifts, shift)):
      out.append(
        dict(
          agent=agent,
          task=task,
          corruption=c,
          soft=mean_ci(values["soft"]),
          tsoft=mean_ci(values["t-soft"]),
          p=welch_p_value(values["t-soft"], values["soft"]),
          diff=float(values["soft"].mean() - values["t-soft"].mean()),
          q_clean={m: float(q[(m, 0.0)].mean()) for m in METHODS},
          q_corrupted={m: float(q[(m, c)].mean()) for m in METHODS},
        )
      )
  for rows in (drops, shifts):
    _holm_verdicts(rows)
  return [dict(measure="return drop", **r) for r in drops] + [
    dict(measure="target Q shift", **r) for r in shifts
  ]


def _settings(configs: dict) -> str:
  """'tau = 0.005, nu = 1' from the runs' config.json files (each value once, in order);
  'tau and nu not recorded' without them."""
  taus = dict.fromkeys(f"{c['tau']:g}" for c in configs.values() if "tau" in c)
  nus = dict.fromkeys(f"{c['nu_tsoft']:g}" for c in configs.values() if "nu_tsoft" in c)
  if not taus or not nus:
    return "tau and nu not recorded"
  return f"tau = {', '.join(taus)}, nu = {', '.join(nus)}"


def write_report(root: Path) -> Path:
  root = Path(root)
  runs = load_runs(root)
  rows = comparisons(runs)
  lines = [
    f"# Soft vs t-soft in rejax's SAC and TD3 ({_settings(load_configs(root))}), clean and"
    " corrupted rewards",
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
  # Corrections written by hand (PROVENANCE.md) to the folder's and each run's config.json.
  notes = [f"- Correction (PROVENANCE.md): {c}" for c in read_corrections(root)]
  for run_dir in sorted({p.parent for p in root.rglob("evals.csv")}):
    notes += [
      f"- Correction ({run_dir.name}/PROVENANCE.md): {c}" for c in read_corrections(run_dir)
    ]
  if notes:
    lines[1:1] = ["", *notes]
  for r in rows:
    rewards = "clean" if r["corruption"] == 0 else f"corrupted ({r['corruption']:g})"
    lines.append(
      f"| {r['agent']} | {r['task']} | {rewards} | {r['soft'][0]:.1f} ± {r['soft'][1]:.1f} "
      f"| {r['tsoft'][0]:.1f} ± {r['tsoft'][1]:.1f} | {r['diff']:+.1f} | {r['p']:.2g} "
      f"| {r['p_holm']:.2g} | {r['verdict']} | {r['q_soft']:.3g} | {r['q_tsoft']:.3g} |"
    )
  lines += [
    "",
    "## Does t-soft stay closer to the clean run? (corrupted against clean)",
    "",
    "Per seed (its clean and corrupted runs start from the same key): the return's drop (clean",
    "final score - corrupted) and the target critic's shift |Q corrupted - Q clean| at the end.",
    'Verdict of "t-soft closer to clean than soft" on the Holm-adjusted p (over the rows of',
    "each measure).",
    "",
    "| measure | agent | task | soft | t-soft | soft - t-soft | p | Holm | verdict"
    " | Q clean → corrupted, soft | t-soft |",
    "|---|---|---|---:|---:|---:|---:|---:|---|---:|---:|",
  ]
  for r in robustness(runs):
    qc, qx = r["q_clean"], r["q_corrupted"]
    lines.append(
      f"| {r['measure']} | {r['agent']} | {r['task']} | {r['soft'][0]:.1f} ± {r['soft'][1]:.1f} "
      f"| {r['tsoft'][0]:.1f} ± {r['tsoft'][1]:.1f} | {r['diff']:+.1f} | {r['p']:.2g} "
      f"| {r['p_holm']:.2g} | {r['verdict']} | {qc['soft']:.3g} → {qx['soft']:.3g} "
      f"| {qc['t-soft']:.3g} → {qx['t-soft']:.3g} |"
    )
  configs = load_configs(root)
  lines += [
    "",
    "## t-soft's tau_i of the critic target (over the evaluations after learning starts)",
    "",
    "Before the first update (rejax's `fill_buffer` steps) the critic equals its target and",
    "tau_i sits at its ceiling; those evaluations are left out.",
    "",
    "| agent | task | rewards | mean tau_i | lowest min | highest max |",
    "|---|---|---|---:|---:|---:|",
  ]
  for key, data in sorted(runs.items()):
    starts = configs.get(key, {}).get("learning_starts", LEARNING_STARTS)
    after = learning_steps(data, starts)
    means, mins, maxs = (curves(data, f) for f in ("rate_mean", "rate_min", "rate_max"))
    for method_key in sorted(k for k in means if k[0] == "t-soft"):
      rewards = "clean" if method_key[1] == 0 else f"corrupted ({method_key[1]:g})"
      if not after:
        lines.append(f"| {key[0]} | {key[1]} | {rewards} | — | — | — |")
        continue
      lines.append(
        f"| {key[0]} | {key[1]} | {rewards} | {means[method_key][:, after].mean():.5f} "
        f"| {mins[method_key][:, after].min():.5f} | {maxs[method_key][:, after].max():.5f} |"
      )
  if configs:
    lines += [
      "",
      "## Runs",
      "",
      "| agent | task | steps per agent | evaluations every | agents | compile (s) | wall (s)"
      " | agent-steps/s | date |",
      "|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for (agent, task), c in sorted(configs.items()):
      rate = c.get("agent_steps_per_s")
      lines.append(
        f"| {agent} | {task} | {c['steps']:,} | {c['eval_every']:,} | {c['agents']} "
        f"| {c.get('compile_s', '—')} | {c.get('wall_s', '—')} "
        f"| {'—' if rate is None else f'{rate:,}'} | {c['date']} |"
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
