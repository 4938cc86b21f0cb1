"""Markdown reports: a study's summary.md, and a folder of studies' combined summary.md."""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments.config import EPISODES_FILE, STUDIES_FILE, SUMMARY_FILE, TASK_TABLE
from experiments.results.files import (
  method_specs,
  per_seed_curves,
  read_corrections,
  read_csv,
  read_provenance,
  study_dirs,
)
from experiments.results.stats import (
  holm,
  mean_ci,
  scores_by_method,
  smooth,
  smoothing_window,
  welch_p_value,
)


def provenance_line(out_dir: Path) -> str:
  """'Code: commit C (no uncommitted changes), tsoft_jax V.' from the study's config.json.

  A resumed study names the code of its earlier chunks too ('earlier chunks: ...'), a
  study written by 0.5 or later the machine and its start; a merged study names each
  part's code: 'Code, by part: seeds 0-3 commit C (...), ...'.
  """
  found = read_provenance(out_dir)
  if found is None:
    return "Code: not recorded (no config.json)."
  if found["parts"] is not None:
    return "Code, by part: " + "; ".join(f"{p['seeds']} {_code(p)}" for p in found["parts"]) + "."
  return f"Code: {_code(found)}."


def provenance_lines(out_dir: Path) -> list[str]:
  """The code line, then each correction of the folder's PROVENANCE.md on a line of its own."""
  corrections = [f"- Correction (PROVENANCE.md): {c}" for c in read_corrections(out_dir)]
  return [provenance_line(out_dir), *(["", *corrections] if corrections else [])]


def _code(found: dict) -> str:
  text = _commit(found)
  machine = found.get("machine")
  if machine:
    cpu = machine.get("cpu", "an unnamed CPU")
    if "family" in machine:
      cpu += f" (family {machine['family']}, model {machine.get('model', '?')})"
    text += f", on {cpu}"
  if found.get("started"):
    text += f", started {found['started']}"
  earlier = found.get("earlier") or []
  if earlier:
    text += "; earlier chunks: " + "; ".join(_commit(e) for e in earlier)
  return text


def _commit(found: dict) -> str:
  if found["git_commit"] is None:
    commit = "commit not recorded (written before v0.3, or run outside a git checkout)"
  else:
    state = {True: "with uncommitted changes", False: "no uncommitted changes"}
    commit = f"commit {found['git_commit']} ({state.get(found['git_dirty'], 'tree state unknown')})"
  return f"{commit}, tsoft_jax {found['tsoft_jax']}"


def write_report(out_dir: Path) -> Path:
  """summary.md: per method, the mean test score with its 95% CI and the normalised score."""
  out_dir = Path(out_dir)
  task, raw, normalised = scores_by_method(out_dir)
  lines = [
    f"# {task}: test scores",
    "",
    *provenance_lines(out_dir),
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
    per = per_seed_curves(episodes, "return")
    for method, curves in per.items():
      finals = [np.mean(c[-max(1, len(c) // 10) :]) for c in curves]
      mean, half = mean_ci(finals)
      lines.append(f"| {method} | {mean:.2f} | ±{half:.2f} |")
  path = out_dir / SUMMARY_FILE
  path.write_text("\n".join(lines) + "\n")
  return path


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
  studies = [(path, *scores_by_method(path)) for path in study_dirs(root)]
  # Holm's correction over every comparison against the reference in the collection.
  tests = [
    (path.name, method, welch_p_value(raw[method], raw[reference]))
    for path, _, raw, _ in studies
    if reference in raw
    for method in raw
    if method != reference
  ]
  adjusted = {(s, m): a for (s, m, _), a in zip(tests, holm([p for *_, p in tests]), strict=True)}
  lines[-1:-1] = [
    f"Holm: the p-values adjusted by Holm's method over all {len(tests)} comparisons with",
    f"{reference} in this folder. Successes: agents whose score reaches the task's threshold",
    "(`experiments.config.TASK_TABLE`, with its reason).",
  ]
  if (root / STUDIES_FILE).exists():
    listed = ", ".join(f"{p.name} `{os.path.relpath(p, root)}`" for p, *_ in studies)
    lines += [f"The studies, as {STUDIES_FILE} lists them: {listed}.", ""]
  corrections = read_corrections(root)
  if corrections:
    lines += [f"- Correction (PROVENANCE.md): {c}" for c in corrections] + [""]
  for path, task, raw, normalised in studies:
    rows = read_csv(path / EPISODES_FILE)
    threshold = TASK_TABLE[task].success_score if task in TASK_TABLE else None
    lines += [
      f"## {path.name}",
      "",
      *provenance_lines(path),
      "",
      f"Learning per agent: {_learning_steps(rows)}.",
      "",
      f"| method | seeds | mean score | 95% CI | normalised | 95% CI | below 0.5 |"
      f" successes (≥ {threshold:g}) | p vs {reference} | Holm |"
      if threshold is not None
      else f"| method | seeds | mean score | 95% CI | normalised | 95% CI | below 0.5 |"
      f" successes | p vs {reference} | Holm |",
      "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for method in raw:
      mean, half = mean_ci(raw[method])
      n_mean, n_half = mean_ci(normalised[method])
      below = int(np.sum(normalised[method] < 0.5))
      wins = "" if threshold is None else f"{int(np.sum(raw[method] >= threshold))}"
      p = welch_p_value(raw[method], raw[reference]) if reference in raw else float("nan")
      p_text = "" if method == reference or not np.isfinite(p) else f"{p:.3g}"
      holm_p = adjusted.get((path.name, method), float("nan"))
      holm_text = "" if not np.isfinite(holm_p) else f"{holm_p:.3g}"
      lines.append(
        f"| {method} | {len(raw[method])} | {mean:.2f} | ±{half:.2f} | {n_mean:.3f}"
        f" | ±{n_half:.3f} | {below} | {wins} | {p_text} | {holm_text} |"
      )
    if task in TASK_TABLE and TASK_TABLE[task].optimum_score is not None:
      lines += ["", *_optimum_table(raw, rows, TASK_TABLE[task].optimum_score, reference)]
    lines += ["", *_late_table(rows, reference), ""]
    specs = method_specs(path, dict.fromkeys(r["method"] for r in rows))
    lines += [*_rate_table(rows, specs), "", *_divergence_table(rows, reference), ""]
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


def _optimum_table(
  raw: dict[str, np.ndarray], rows: list[dict], optimum: float, reference: str
) -> list[str]:
  """The agents that reach the task's global optimum, in the test (`raw`: test scores per
  method) and while learning (`rows`: episodes.csv)."""
  from scipy import stats

  learnt = defaultdict(dict)  # method -> seed -> first episode at the optimum (or None)
  for r in sorted(rows, key=lambda r: int(r["episode"])):
    seeds = learnt[r["method"]]
    if seeds.get(r["seed"]) is None:
      seeds[r["seed"]] = int(r["episode"]) if float(r["return"]) >= optimum else None
  lines = [
    f"At the optimum (return ≥ {optimum:g}): per method, the agents whose test score reaches",
    "it, the agents with at least one learning episode at it (and the median episode of the",
    f"first), and Fisher's exact test of the test counts against {reference}'s.",
    "",
    "| method | agents | test score at the optimum | a learning episode at it | first at"
    f" | p vs {reference} |",
    "|---|---:|---:|---:|---:|---:|",
  ]
  ref = raw.get(reference)
  for method, scores in raw.items():
    hits = int(np.sum(scores >= optimum))
    firsts = [e for e in learnt[method].values() if e is not None]
    first = f"{np.median(firsts):.0f}" if firsts else ""
    p = ""
    if ref is not None and method != reference:
      ref_hits = int(np.sum(ref >= optimum))
      table = [[hits, len(scores) - hits], [ref_hits, len(ref) - ref_hits]]
      p = f"{stats.fisher_exact(table).pvalue:.3g}"
    lines.append(f"| {method} | {len(scores)} | {hits} | {len(firsts)} | {first} | {p} |")
  return lines


def late_learning(rows: list[dict]) -> dict[str, np.ndarray]:
  """Per method, one row per agent: the peak of its smoothed learning curve, the episode that
  ends the best window, and its final return (the mean over its last 10% of episodes)."""
  window = smoothing_window(rows)
  per_method = {}
  for method, curves in per_seed_curves(rows, "return").items():
    agents = []
    for curve in (c for c in curves if len(c)):
      smoothed = smooth(curve, window)
      # The episode that ends the best window; a curve shorter than the window is its own.
      last = int(np.argmax(smoothed)) + (len(curve) - len(smoothed))
      final = float(np.mean(curve[-max(1, len(curve) // 10) :]))
      agents.append((float(smoothed.max()), last, final))
    per_method[method] = np.asarray(agents, float).reshape(-1, 3)
  return per_method


def _late_table(rows: list[dict], reference: str) -> list[str]:
  """Late learning (the paper's claim b): each agent's peak learning return and how far it
  fell from it by the end, per method; a method that overfits late drops more."""
  window = smoothing_window(rows)
  per_method = late_learning(rows)
  lines = [
    f"Late learning: per agent, the peak of its learning curve (moving average of {window}",
    "episodes; 'at' is the episode that ends the best window, median over agents), its final",
    "return (the mean over its last 10% of episodes) and the drop (peak - final; mean over",
    "seeds with the 95% CI); p: Welch's t-test of the finals and of the drops against",
    f"{reference}'s. The peak of a noisy curve sits above its level, so every method drops",
    "somewhat: what tells late overfitting is a drop larger than the other methods'.",
    "",
    "| method | peak | 95% CI | at | final | 95% CI | drop | 95% CI | p final vs ref"
    " | p drop vs ref |",
    "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
  ]
  ref = per_method.get(reference)
  for method, agents in per_method.items():
    peak, at, final = agents.T
    drop = peak - final
    cells = []
    for values in (peak, final, drop):
      mean, half = mean_ci(values)
      cells.append(f"{mean:.2f} | ±{half:.2f}")
    p_values = [float("nan")] * 2
    if ref is not None and method != reference:
      p_values = [welch_p_value(final, ref[:, 2]), welch_p_value(drop, ref[:, 0] - ref[:, 2])]
    p_text = " | ".join(f"{p:.3g}" if np.isfinite(p) else "" for p in p_values)
    lines.append(
      f"| {method} | {cells[0]} | {np.median(at):.0f} | {cells[1]} | {cells[2]} | {p_text} |"
    )
  return lines


def _rate_table(rows: list[dict], specs: dict) -> list[str]:
  """tau_i of the methods whose targets blend (tau < 1): the evidence of the paper's Fig. 6."""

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
    tau = specs[method].update.tau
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
  curves = per_seed_curves(rows, "divergence")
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
