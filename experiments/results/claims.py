"""The claims table: a verdict for each claim of the paper's §4.4, from one study per task.

    python -m experiments claims results/2026-12-16/swingup \\
        results/2026-12-19/paper_budgets/double_pendulum ... --out claims.md
    python -m experiments claims FOLDER   # a folder of studies (its studies.txt, or subfolders)

Every number comes from the studies' scores.csv and episodes.csv, and every verdict from the
numbers beside it by the rules below (`RULES`, printed with the table), so the table can be
written again from the committed folders and checked. Each claim is one family of tests:
Holm's adjustment runs over that claim's comparisons on every task given, no wider.

The claims (the paper's §4.4; their figures are not in our copy of the paper, so each is a
direction read from its text):
  (a) without a target network (`none`) learning often fails;
  (b) soft misses DoublePendulum's global optimum that hard and t-soft find, and hard
      overfits late on Ant;
  (c) t-soft outperforms the others in the test, with a remarkably smaller variance;
  (d) t-soft's mean tau_i is slightly below tau, its max and min about 0.1 from it;
  (e) t-soft's targets diverge from the online networks slightly more than the others'.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments.config import EPISODES_FILE, SCORES_FILE, TASK_TABLE
from experiments.results.audit import studies_under
from experiments.results.files import method_specs, per_seed_curves, read_corrections, read_csv
from experiments.results.report import late_learning
from experiments.results.stats import holm, mean_ci, scores_by_method, welch_p_value

ALPHA = 0.05  # the level of every verdict's test, after Holm's adjustment within its claim
# Claim (d)'s size: the paper's "about 0.1" from tau, read as within a factor of 3.
SIZE_RANGE = (0.1 / 3, 0.1 * 3)
# Claim (d)'s direction: the max above tau and the min below it in nearly every episode.
EVERY_EPISODE = 0.99

RULES = (
  f"Significant: a Holm-adjusted p below {ALPHA:g}, Holm over the claim's comparisons on"
  " every task of the table (its family); Welch's t-test for means, Fisher's exact test for"
  " counts.",
  "(a) per task: *holds* where `none` has the lowest mean test score and is significantly"
  " below every other method; *lowest, not significantly* where it is lowest, not"
  " significantly below all; *does not hold* where another method's mean is lower.",
  "(b) DoublePendulum: *holds* where soft has fewer agents at the optimum in the test than"
  " hard and than t-soft, significantly both; *direction, not significant* where fewer than"
  " both, not significantly; *does not hold* otherwise. Ant: the same for hard's drop from"
  " the peak of its learning curve against soft's and t-soft's (larger, significantly). The"
  " two halves are two claims: a family of two tests each.",
  "(c) per task: *significantly best* where t-soft's mean test score is significantly above"
  " every other method's; *highest mean, not significantly* where it is the highest but not"
  " significantly above all; *tied* where a method's mean is higher,"
  " none significantly; *worse* where one is significantly higher. The CI part holds where"
  " t-soft's 95% CI is the narrowest of all methods' (`none`'s can be narrower where it"
  " fails alike on every seed: the table says so).",
  "(d) per task and target: *holds* where the episode-mean tau_i is below tau in most"
  f" episodes (over half) and the max above tau and the min below it in ≥ {EVERY_EPISODE:.0%}"
  f" of them; *in size* where the mean distances of max and min from tau both lie within"
  f" {SIZE_RANGE[0]:.3g} to {SIZE_RANGE[1]:.3g} (the paper's 'about 0.1', within a factor of 3).",
  "(e) per task and method: *larger, significantly* where t-soft's mean divergence over its"
  " agents is above the method's (ratio > 1) with a significant difference; *larger* where"
  " above, not significantly; *not larger* otherwise. Where it catches up (the paper's"
  " 'sometimes'): the share of episodes in which t-soft's seed-mean divergence is at most the"
  " method's, printed, no verdict.",
)


@dataclass(frozen=True)
class Study:
  """One task's study: its test scores and learning episodes per method."""

  path: Path
  task: str
  scores: dict[str, np.ndarray]
  rows: list[dict]

  @classmethod
  def read(cls, path: Path) -> Study:
    path = Path(path)
    if not (path / SCORES_FILE).exists() or not (path / EPISODES_FILE).exists():
      raise ValueError(f"{path} is not a finished study (no scores.csv or episodes.csv)")
    task, scores, _ = scores_by_method(path)
    return cls(path, task, scores, read_csv(path / EPISODES_FILE))

  def episodes(self) -> str:
    """'E episodes, S seeds per method': the most episodes an agent logged, the seeds."""
    episodes = max(int(r["episode"]) for r in self.rows) + 1
    seeds = sorted({len(v) for v in self.scores.values()})
    return f"{episodes:,} episodes, {'/'.join(map(str, seeds))} seeds per method"


def format_p(value: float) -> str:
  """A p-value as the table prints it: two significant digits below 0.01, else two decimals."""
  return "n/a" if not np.isfinite(value) else f"{value:.2g}" if value < 0.01 else f"{value:.2f}"


def _ci(values) -> str:
  mean, half = mean_ci(values)
  return f"{mean:,.0f} ± {half:,.0f}"


def _welch_family(pairs: list[tuple[str, str, np.ndarray, np.ndarray]]) -> dict:
  """(key, other) -> (p, Holm-adjusted p) over the family `pairs` (key, other, a, b)."""
  raw = [welch_p_value(a, b) for *_, a, b in pairs]
  return {(k, o): (p, h) for (k, o, *_), p, h in zip(pairs, raw, holm(raw), strict=True)}


def _against_the_others(studies: list[Study], method: str) -> dict:
  """(task, other) -> (p, Holm-adjusted p): Welch's test of `method`'s test scores against
  every other method's, on every task that ran it; one Holm family."""
  return _welch_family(
    [
      (s.task, m, s.scores[method], s.scores[m])
      for s in studies
      if method in s.scores
      for m in s.scores
      if m != method
    ]
  )


def _p_cell(tests: dict, task: str, others: list[str]) -> str:
  """'method p (Holm p)' for each of `others`, from `_against_the_others`'s tests."""
  return "; ".join(
    f"{m} {format_p(tests[task, m][0])} ({format_p(tests[task, m][1])})" for m in others
  )


def claim_a(studies: list[Study]) -> tuple[list[str], list[str]]:
  """`none` against every other method, per task: (the detail lines, a verdict per task)."""
  from scipy import stats

  tests = _against_the_others(studies, "none")
  lines = [
    "| task | none | the others (mean ± 95% CI) | none's rank | p (Holm) against each |"
    " successes: none / the others | final learning return: none / the others |",
    "|---|---:|---|---:|---|---|---|",
  ]
  verdicts = []
  for s in studies:
    if "none" not in s.scores:
      lines.append(f"| {s.task} | not run | | | | | |")
      verdicts.append(f"{s.task}: not run")
      continue
    others = [m for m in s.scores if m != "none"]
    means = {m: float(v.mean()) for m, v in s.scores.items()}
    rank = sorted(means, key=means.get, reverse=True).index("none") + 1
    threshold = TASK_TABLE[s.task].success_score if s.task in TASK_TABLE else None
    wins = {m: int(np.sum(v >= threshold)) if threshold else 0 for m, v in s.scores.items()}
    finals = {m: a[:, 2] for m, a in late_learning(s.rows).items()}
    fisher = [
      stats.fisher_exact(
        [
          [wins["none"], len(s.scores["none"]) - wins["none"]],
          [wins[m], len(s.scores[m]) - wins[m]],
        ]
      ).pvalue
      for m in others
    ]
    lines.append(
      f"| {s.task} | {_ci(s.scores['none'])} | "
      + "; ".join(f"{m} {_ci(s.scores[m])}" for m in others)
      + f" | {rank} of {len(means)} | "
      + _p_cell(tests, s.task, others)
      + f" | {wins['none']} / "
      + ", ".join(
        f"{m} {wins[m]} (Fisher {format_p(f)})" for m, f in zip(others, fisher, strict=True)
      )
      + f" | {_ci(finals['none'])} / "
      + ", ".join(f"{m} {_ci(finals[m])}" for m in others)
      + " |"
    )
    lowest = rank == len(means)
    significant = all(tests[s.task, m][1] < ALPHA and means[m] > means["none"] for m in others)
    verdicts.append(
      f"{s.task}: "
      + (
        "holds"
        if lowest and significant
        else "lowest, not significantly"
        if lowest
        else "does not hold"
      )
    )
  return lines, verdicts


def claim_b(studies: list[Study]) -> tuple[list[str], list[str]]:
  """Soft at DoublePendulum's optimum; hard's late drop on Ant."""
  from scipy import stats

  lines, verdicts = [], []
  for s in studies:
    optimum = TASK_TABLE[s.task].optimum_score if s.task in TASK_TABLE else None
    if optimum is None or not {"soft", "hard", "t-soft"} <= set(s.scores):
      continue
    hits = {m: int(np.sum(v >= optimum)) for m, v in s.scores.items()}
    learnt = {}
    for r in s.rows:
      if float(r["return"]) >= optimum:
        learnt.setdefault(r["method"], set()).add(r["seed"])
    raw = [
      stats.fisher_exact(
        [
          [hits["soft"], len(s.scores["soft"]) - hits["soft"]],
          [hits[m], len(s.scores[m]) - hits[m]],
        ]
      ).pvalue
      for m in ("hard", "t-soft")
    ]
    adjusted = holm(raw)
    lines += [
      f"{s.task}, agents whose test score reaches the optimum (≥ {optimum:g}): "
      + ", ".join(f"{m} {hits[m]} of {len(s.scores[m])}" for m in s.scores)
      + "; with at least one learning episode at it: "
      + ", ".join(f"{m} {len(learnt.get(m, ()))}" for m in s.scores)
      + f"; Fisher soft against hard p = {format_p(raw[0])} (Holm {format_p(adjusted[0])}), against"
      f" t-soft {format_p(raw[1])} ({format_p(adjusted[1])}).",
      "",
    ]
    fewer = hits["soft"] < hits["hard"] and hits["soft"] < hits["t-soft"]
    verdicts.append(
      f"{s.task}, soft at the optimum: "
      + (
        "holds"
        if fewer and max(adjusted) < ALPHA
        else "direction, not significant"
        if fewer
        else "does not hold"
      )
    )
  for s in studies:
    if s.task != "ant" or not {"soft", "hard", "t-soft"} <= set(s.scores):
      continue
    drops = {m: a[:, 0] - a[:, 2] for m, a in late_learning(s.rows).items()}
    raw = [welch_p_value(drops["hard"], drops[m]) for m in ("soft", "t-soft")]
    adjusted = holm(raw)
    lines += [
      f"{s.task}, drop from the peak of each agent's learning curve (its moving average) to"
      " its final return (the mean over its last 10% of episodes): "
      + ", ".join(f"{m} {_ci(d)}" for m, d in drops.items())
      + f"; Welch hard against soft p = {format_p(raw[0])} (Holm {format_p(adjusted[0])}),"
      f" against t-soft {format_p(raw[1])} ({format_p(adjusted[1])}).",
      "",
    ]
    mean = {m: float(d.mean()) for m, d in drops.items()}
    larger = mean["hard"] > mean["soft"] and mean["hard"] > mean["t-soft"]
    verdicts.append(
      f"{s.task}, hard's late drop: "
      + (
        "holds"
        if larger and max(adjusted) < ALPHA
        else "direction, not significant"
        if larger
        else "does not hold"
      )
    )
  return lines, verdicts


def claim_c(studies: list[Study]) -> tuple[list[str], list[str]]:
  """t-soft's test score against every other method's, and its CI, per task."""
  tests = _against_the_others(studies, "t-soft")
  lines = [
    "| task | t-soft (mean ± 95% CI) | t-soft's rank by mean | p (Holm) against each |"
    " narrowest CI | narrowest of the methods with a target |",
    "|---|---:|---:|---|---|---|",
  ]
  verdicts = []
  for s in (s for s in studies if "t-soft" in s.scores):
    means = {m: float(v.mean()) for m, v in s.scores.items()}
    halves = {m: mean_ci(v)[1] for m, v in s.scores.items()}
    others = [m for m in s.scores if m != "t-soft"]
    rank = sorted(means, key=means.get, reverse=True).index("t-soft") + 1
    narrowest = min(halves, key=halves.get)
    targets = [m for m in halves if m != "none"]  # none: a copy every step, no target
    narrowest_target = min(targets, key=halves.get)
    lines.append(
      f"| {s.task} | {_ci(s.scores['t-soft'])} | {rank} of {len(means)} | "
      + _p_cell(tests, s.task, others)
      + f" | {narrowest} (±{halves[narrowest]:,.0f})"
      + f" | {narrowest_target} (±{halves[narrowest_target]:,.0f}) |"
    )
    above = [m for m in others if means[m] > means["t-soft"] and tests[s.task, m][1] < ALPHA]
    below = all(means[m] < means["t-soft"] and tests[s.task, m][1] < ALPHA for m in others)
    word = (
      "worse"
      if above
      else ("significantly best" if below else "highest mean, not significantly")
      if rank == 1
      else "tied"
    )
    ci = (
      "the narrowest CI"
      if narrowest == "t-soft"
      else f"the narrowest CI of the methods with a target ({narrowest}'s is narrower)"
      if narrowest_target == "t-soft"
      else f"not the narrowest CI ({narrowest}'s)"
    )
    verdicts.append(f"{s.task}: {word}, {ci}")
  return lines, verdicts


def claim_d(studies: list[Study]) -> tuple[list[str], list[str]]:
  """t-soft's tau_i over the leaves of each target, against its design tau."""
  lines = [
    "| task | target | tau | mean tau_i | episodes with mean < tau | max > tau | min < tau |"
    " max - tau | tau - min |",
    "|---|---|---:|---:|---:|---:|---:|---:|---:|",
  ]
  verdicts = []
  for s in (s for s in studies if "t-soft" in s.scores):
    tau = method_specs(s.path, ["t-soft"])["t-soft"].update.tau
    rows = [r for r in s.rows if r["method"] == "t-soft"]
    words = []
    for network in ("value", "policy"):
      mean, high, low = (
        np.asarray([float(r[f"{network}_rate_{stat}"]) for r in rows])
        for stat in ("mean", "max", "min")
      )
      shares = (np.mean(mean < tau), np.mean(high > tau), np.mean(low < tau))
      above, under = float(high.mean() - tau), float(tau - low.mean())
      lines.append(
        f"| {s.task} | {network} | {tau:g} | {mean.mean():.4f} | "
        + " | ".join(f"{x:.2%}" for x in shares)
        + f" | {above:.3f} | {under:.3f} |"
      )
      holds = shares[0] > 0.5 and min(shares[1:]) >= EVERY_EPISODE
      sized = all(SIZE_RANGE[0] <= d <= SIZE_RANGE[1] for d in (above, under))
      words.append(
        f"{network} "
        + ("holds" if holds else "does not hold")
        + (", in size" if sized else ", not in size")
      )
    verdicts.append(f"{s.task}: " + "; ".join(words))
  return lines, verdicts


def claim_e(studies: list[Study]) -> tuple[list[str], list[str]]:
  """t-soft's mean divergence over its agents against soft's and hard's, per task."""
  curves = {s.task: per_seed_curves(s.rows, "divergence") for s in studies}
  per_agent = {
    task: {m: np.array([c.mean() for c in cs if len(c)]) for m, cs in by_method.items()}
    for task, by_method in curves.items()
  }
  pairs = [
    (s.task, m, per_agent[s.task]["t-soft"], per_agent[s.task][m])
    for s in studies
    if "t-soft" in per_agent[s.task]
    for m in ("soft", "hard")
    if m in per_agent[s.task]
  ]
  tests = _welch_family(pairs)
  lines = [
    "| task | t-soft / soft | p (Holm) | episodes t-soft ≤ soft | t-soft / hard | p (Holm) |"
    " episodes t-soft ≤ hard |",
    "|---|---:|---|---:|---:|---|---:|",
  ]
  verdicts = []
  windows = []
  for s in studies:
    cells, words, tenths = [], [], []
    for m in ("soft", "hard"):
      if (s.task, m) not in tests:
        cells.append(" | | ")
        continue
      ratio = float(per_agent[s.task]["t-soft"].mean() / per_agent[s.task][m].mean())
      p, adjusted = tests[s.task, m]
      caught = catching_up(curves[s.task], m)
      cells.append(f"{ratio:.3f} | {format_p(p)} ({format_p(adjusted)}) | {caught.mean():.1%}")
      tenths.append(f"{m} " + ", ".join(f"{x:.0%}" for x in _tenths(caught)))
      words.append(
        f"against {m} "
        + (
          "larger, significantly"
          if ratio > 1 and adjusted < ALPHA
          else "larger"
          if ratio > 1
          else "not larger"
        )
      )
    if words:
      lines.append(f"| {s.task} | {' | '.join(cells)} |")
      verdicts.append(f"{s.task}: " + "; ".join(words))
      windows.append(f"- {s.task}: " + "; ".join(tenths))
  if windows:
    lines += [
      "",
      "Where t-soft catches up: the share of episodes in which its seed-mean divergence is at"
      " most the method's, per tenth of the episodes (first to last):",
      "",
      *windows,
    ]
  return lines, verdicts


def catching_up(curves: dict[str, list[np.ndarray]], method: str) -> np.ndarray:
  """Per episode (over those every agent of t-soft and `method` logged): whether t-soft's
  seed-mean divergence is at most `method`'s, where t-soft "catches up" (the paper's §4.4).
  `curves`: per method, each agent's divergence per episode (`per_seed_curves`)."""
  length = min(len(c) for m in ("t-soft", method) for c in curves[m])
  mean = {m: np.mean([c[:length] for c in curves[m]], axis=0) for m in ("t-soft", method)}
  return mean["t-soft"] <= mean[method]


def _tenths(flags: np.ndarray) -> list[float]:
  """The mean of `flags` over each tenth of its length (fewer parts for under 10 values)."""
  return [float(part.mean()) for part in np.array_split(flags, min(10, len(flags)))]


CLAIMS = (
  ("(a) Without a target network (`none`) learning often fails", claim_a),
  ("(b) Soft misses DoublePendulum's global optimum; hard overfits late on Ant", claim_b),
  ("(c) t-soft: the best test score, with a remarkably smaller variance", claim_c),
  ("(d) t-soft's mean tau_i slightly below tau; max and min about 0.1 from it", claim_d),
  ("(e) t-soft's divergence slightly larger than the others'", claim_e),
)


def claims(folders: list[Path]) -> str:
  """The claims table and the numbers behind each verdict, as Markdown.

  Args:
    folders: studies, or folders of studies (`experiments.results.files.study_dirs`: their
      subfolders, or what their studies.txt lists), one study per task in all.
  """
  studies = [Study.read(f) for f in studies_under(folders)]
  tasks = [s.task for s in studies]
  if len(set(tasks)) != len(tasks):
    raise ValueError(f"one study per task: got the tasks {tasks}")
  sections, table = [], ["| claim (paper §4.4) | verdict per task |", "|---|---|"]
  for title, claim in CLAIMS:
    lines, verdicts = claim(studies)
    table.append(f"| {title} | " + ("; ".join(verdicts) or "no study to test it") + " |")
    sections += [f"## {title}", "", *lines, ""]
  head = ["# The paper's claims, one verdict per task", "", "The studies (one per task):", ""]
  for s in studies:
    head.append(f"- {s.task}: `{s.path}` ({s.episodes()})")
    corrections = read_corrections(s.path)
    if corrections:
      head[-1] += f"; its PROVENANCE.md has {len(corrections)} corrections, printed by `report`"
  rules = ["## How each verdict follows from its numbers", "", *(f"- {r}" for r in RULES), ""]
  return "\n".join([*head, "", *table, "", *rules, *sections])
