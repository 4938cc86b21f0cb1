"""The numbers docs/reproduction.md quotes that `report` does not print, from the CSVs alone.

    python -m experiments audit results/2026-12-16 results/2026-12-16/paper_budgets

For every finished study under the folders given (a study folder, or a folder of studies):
the test scores at full precision with each method's rank and the smallest CI, the
divergence of each method against t-soft's (ratio and Welch's test) with one Holm family
over all of them, the shares of episodes behind the tau_i claims at four decimals, and,
for two studies of the same task, how far their agents share a start (identical returns
and lengths over the shorter study's episodes). The report's tables round these; the
verdicts in the docs are read from here.
"""

from __future__ import annotations

from itertools import combinations
from pathlib import Path

import numpy as np

from experiments.config import EPISODES_FILE, SCORES_FILE
from experiments.results.files import method_specs, per_seed_curves, read_csv, study_dirs
from experiments.results.stats import holm, mean_ci, scores_by_method, welch_p_value

REFERENCE = "t-soft"
_STATS = ("mean", "max", "min")


def studies_under(folders: list[Path]) -> list[Path]:
  """The finished studies named by `folders`: each a study itself or a folder of studies."""
  found = []
  for folder in map(Path, folders):
    if (folder / SCORES_FILE).exists():
      found.append(folder)
    elif folder.is_dir():
      found += study_dirs(folder)
    else:
      raise ValueError(f"{folder} is not a folder")
  if not found:
    names = ", ".join(map(str, folders))
    raise ValueError(f"no finished study (a folder with scores.csv) under {names}")
  return found


def score_lines(study: Path) -> list[str]:
  """Per method: mean test score, its 95% CI, its rank by mean (1 = highest)."""
  _, raw, _ = scores_by_method(study)
  means = {m: float(v.mean()) for m, v in raw.items()}
  halves = {m: mean_ci(v)[1] for m, v in raw.items()}
  ranked = sorted(means, key=means.get, reverse=True)
  lines = ["| method | seeds | mean score | 95% CI | rank by mean |", "|---|---:|---:|---:|---:|"]
  for m in raw:
    lines.append(
      f"| {m} | {len(raw[m])} | {means[m]:.2f} | ±{halves[m]:.2f} | {ranked.index(m) + 1} |"
    )
  # "none": a copy every step (n = 1, tau = 1), i.e. no target network.
  specs = method_specs(study, raw)
  targets = [m for m in raw if tuple(specs[m].update[:2]) != (1, 1.0)]
  lines += [
    "",
    f"Highest mean: {ranked[0]}; lowest: {ranked[-1]}. Smallest CI: {min(halves, key=halves.get)}"
    + (
      f" (of the methods with a target: {min(targets, key=halves.get)})."
      if targets and len(targets) < len(raw)
      else "."
    ),
  ]
  return lines


def divergence_tests(study: Path) -> dict[str, tuple[float, float]]:
  """Per method but t-soft: (t-soft's mean divergence / the method's, Welch's p of the
  per-agent means). Empty where the study has no t-soft."""
  curves = per_seed_curves(read_csv(study / EPISODES_FILE), "divergence")
  if REFERENCE not in curves:
    return {}
  per_agent = {m: np.array([c.mean() for c in cs if len(c)]) for m, cs in curves.items()}
  ref = per_agent[REFERENCE]
  return {
    m: (float(ref.mean() / v.mean()), welch_p_value(ref, v))
    for m, v in per_agent.items()
    if m != REFERENCE and v.mean() > 0
  }


def rate_share_lines(study: Path) -> list[str]:
  """For each method whose targets blend (tau < 1): the shares of episodes in which the
  episode's mean tau_i is below tau, its max above, its min below (four decimals)."""
  rows = read_csv(study / EPISODES_FILE)
  lines = []
  specs = method_specs(study, dict.fromkeys(r["method"] for r in rows))
  for method, spec in specs.items():
    tau = spec.update.tau
    if tau >= 1 or spec.update.nu == float("inf"):
      continue
    mine = [r for r in rows if r["method"] == method]
    for network in ("value", "policy"):
      stat = {k: np.array([float(r[f"{network}_rate_{k}"]) for r in mine]) for k in _STATS}
      counts = [
        int(np.sum(stat["mean"] < tau)),
        int(np.sum(stat["max"] > tau)),
        int(np.sum(stat["min"] < tau)),
      ]
      cells = [f"{c:,} ({c / len(mine):.2%})" for c in counts]
      lines.append(
        f"- {method}, {network} target, of {len(mine):,} episodes: mean < tau in {cells[0]},"
        f" max > tau in {cells[1]}, min < tau in {cells[2]}"
      )
  return lines


def shared_start(a: Path, b: Path) -> str:
  """How far two studies' agents (same method and seed) run alike: identical returns and
  lengths in every episode of the shorter run, identical first episodes, and for the agents
  alike in returns and lengths the range of episodes whose other columns differ (rounding)."""

  def runs(study):
    out = {}
    for r in read_csv(study / EPISODES_FILE):
      out.setdefault((r["method"], r["seed"]), []).append(r)
    return {k: sorted(x, key=lambda r: int(r["episode"])) for k, x in out.items()}

  ra, rb = runs(a), runs(b)
  common = sorted(set(ra) & set(rb))
  if not common:
    return f"{a} and {b} share no agent (method, seed)."
  key = lambda r: (r["return"], r["length"])
  alike, others = [], []
  for agent in common:
    x, y = ra[agent], rb[agent]
    n = min(len(x), len(y))
    if [key(r) for r in x[:n]] == [key(r) for r in y[:n]]:
      alike.append(agent)
      columns = [c for c in x[0] if c not in ("task", "return", "length")]
      others.append(
        sum(any(p[c] != q[c] for c in columns) for p, q in zip(x[:n], y[:n], strict=True))
      )
  first = sum(key(ra[k][0]) == key(rb[k][0]) for k in common)
  method, seed = common[0]
  text = (
    f"{a} and {b}: of {len(common)} common agents, {len(alike)} have identical returns and"
    f" lengths over every episode of the shorter run, {first} an identical first episode"
    f" ({method}, seed {seed}: first returns {ra[common[0]][0]['return']} and"
    f" {rb[common[0]][0]['return']})."
  )
  if alike:
    text += (
      f" In those {len(alike)}, {min(others)}-{max(others)} episodes differ in another column"
      " (divergence, tau_i or the trace decay)."
    )
  return text


def audit(folders: list[Path]) -> str:
  """The whole audit as Markdown (see the module's docstring)."""
  studies = studies_under(folders)
  lines = ["# Audit: the numbers the reports round or do not print", ""]
  tests = []
  for study in studies:
    lines += [f"## {study}", "", *score_lines(study), ""]
    for method, (ratio, p) in divergence_tests(study).items():
      tests.append((study, method, ratio, p))
    lines += [*rate_share_lines(study), ""]
  lines += [
    "## Divergence: t-soft against each method",
    "",
    "Per agent its mean divergence over episodes; ratio of the seed means; Welch's p; Holm",
    f"over the {sum(np.isfinite(t[3]) for t in tests)} tests of this table, and over the"
    f" tests against soft alone.",
    "",
    "| study | method | t-soft / method | p | Holm (all) | Holm (vs soft) |",
    "|---|---|---:|---:|---:|---:|",
  ]
  every = holm([t[3] for t in tests])
  soft = [i for i, t in enumerate(tests) if t[1] == "soft"]
  by_soft = dict(zip(soft, holm([tests[i][3] for i in soft]), strict=True))
  for i, (study, method, ratio, p) in enumerate(tests):
    soft_holm = f"{by_soft[i]:.3g}" if i in by_soft else ""
    lines.append(f"| {study} | {method} | {ratio:.4f} | {p:.3g} | {every[i]:.3g} | {soft_holm} |")
  by_task = {}
  for study in studies:
    rows = read_csv(study / SCORES_FILE)
    by_task.setdefault(rows[0]["task"], []).append(study)
  pairs = [pair for group in by_task.values() for pair in combinations(group, 2)]
  if pairs:
    lines += ["", "## Studies of one task: a shared start?", ""]
    lines += [f"- {shared_start(a, b)}" for a, b in pairs]
  return "\n".join(lines) + "\n"
