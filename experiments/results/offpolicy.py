"""The off-policy studies' report: soft, t-soft and the hard copy in rejax's replay agents.

Reads every study folder under a root (`python -m experiments offpolicy run` writes one per
(agent, task, outlier model, target schedule): `evals.csv` and `config.json`) and every
`offpolicy jumps` folder (`jumps.csv`, `jumps.md`), and writes `offpolicy.md` and one figure
per comparison group.

A *group* is the studies of one agent, task, outlier model and budget; its *methods* are
every (nu, tau, target interval) its studies ran. Each method is compared with the group's
baseline, rejax's soft update (nu = inf) at the group's most common tau, every step if a
study ran it so.
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from pathlib import Path
from typing import NamedTuple

import numpy as np

from experiments.results.files import read_corrections, read_csv
from experiments.results.stats import holm, mean_ci, welch_ci, welch_p_value

REPORT_FILE = "offpolicy.md"
# A run's final score: the mean clean return over its last FINAL_EVALS evaluations.
FINAL_EVALS = 2
# rejax's `fill_buffer` default: no update before this step (a run's config.json may say).
LEARNING_STARTS = 2048
ALPHA = 0.05  # the verdicts' level, on Holm-adjusted p-values
JUMP_QUANTILE = "q99"  # the jumps table's quantile of Delta^2 over the clean run's median
CLEAN_ONLY = "none (clean only)"  # a budget probe's group (`--prob 0`)
LEVELS_FILE = "levels.json"  # `offpolicy levels`: a task's random and zero-action returns


class Study(NamedTuple):
  """One study folder: its evals.csv rows and its config.json (flat; {} when missing)."""

  folder: Path
  rows: list[dict]
  config: dict

  @property
  def agent(self) -> str:
    return self.rows[0]["agent"]

  @property
  def task(self) -> str:
    return self.rows[0]["task"]

  @property
  def tau(self) -> float | None:
    return self.config.get("tau")

  @property
  def target_every(self) -> int:
    return int(self.config.get("target_every", 1))

  @property
  def learning_starts(self) -> int:
    return int(self.config.get("learning_starts", LEARNING_STARTS))

  @property
  def outliers(self) -> str:
    """The outlier model as the report names it, e.g. 'sign ±100 at 1%'."""
    corruption = self.config.get("corruption")
    if not corruption:
      return "corrupted (model not recorded)"
    if float(corruption["prob"]) == 0:  # a budget probe: `--prob 0` runs the clean task only
      return CLEAN_ONLY
    return outlier_label(
      corruption.get("name", "scale"), float(corruption["prob"]), float(corruption["scale"])
    )

  def method_label(self, method: str, common_tau: float | None = None) -> str:
    """evals.csv's method with this study's target schedule: 'soft', 't-soft nu=0.5 τ=0.01'
    (tau named when it is not `common_tau`, its group's), 'hard copy every 500' (soft at
    tau = 1 every N steps: DQN's classic target)."""
    tau, every = self.tau, self.target_every
    if tau == 1.0 and method == "soft":
      return f"hard copy every {every}" if every > 1 else "no target (tau = 1)"
    label = method
    if tau is not None and tau != common_tau:
      label += f" τ={tau:g}"
    if every > 1:
      label += f" every {every}"
    return label


def outlier_label(name: str, prob: float, scale: float) -> str:
  size = {"scale": f"x{scale:g}", "sign": f"±{scale:g}", "cauchy": f"{scale:g}·Cauchy"}.get(
    name, f"x{scale:g}"
  )
  return f"{name} {size} at {prob:.3g}" if name != "scale" else f"r → {scale:g} r at {prob:.3g}"


def _shown(value: float | str | None) -> str:
  """A timing cell: "—" when not recorded, a number with thousands separators, text as is."""
  return "—" if value is None else value if isinstance(value, str) else f"{value:,}"


def _flat(config: dict) -> dict:
  """A study engine run keeps the study under "study" and its last stretch's timing under
  "timing"; the one-call runner before it (2026-12-16) wrote both flat. Either reads as one
  flat dict. A merged study's timing and date are its parts', joined by " / "."""
  if not isinstance(config.get("study"), dict):
    return config
  parts = config.get("parts")
  if parts:  # a merged study (`offpolicy merge`): each part's timing, in the parts' order
    fields = ("compile_s", "wall_s", "agent_steps_per_s")
    timing = {f: " / ".join(_shown(p.get("timing", {}).get(f)) for p in parts) for f in fields}
    started = sorted(str(p.get("started", ""))[:10] for p in parts)
    return {**config["study"], **timing, "date": " / ".join(dict.fromkeys(started))}
  return {
    **config["study"],
    **config.get("timing", {}),
    "date": str(config.get("started", ""))[:10],
  }


def load_studies(root: Path) -> list[Study]:
  """Every study folder under `root` (an evals.csv, with its config.json where there is one)."""
  studies = []
  for path in sorted(Path(root).rglob("evals.csv")):
    rows = read_csv(path)
    if not rows:
      continue
    config_path = path.parent / "config.json"
    config = _flat(json.loads(config_path.read_text())) if config_path.exists() else {}
    studies.append(Study(path.parent, rows, config))
  if not studies:
    raise ValueError(f"no evals.csv under {root}")
  return studies


class Group(NamedTuple):
  """The studies of one (agent, task, outlier model, budget), their rows relabelled by method."""

  agent: str
  task: str
  outliers: str
  steps: int
  rows: list[dict]  # every study's rows, "method" = `Study.method_label`, "tau" the study's
  studies: list[Study]
  baseline: str

  @property
  def name(self) -> str:
    return f"{self.agent}_{self.task}_{_slug(self.outliers)}"


def _slug(text: str) -> str:
  keep = [c if c.isalnum() else "_" for c in text]
  return "_".join(filter(None, "".join(keep).split("_")))


def groups(studies: list[Study]) -> list[Group]:
  """The studies by (agent, task, outlier model, steps), in that order."""
  by_key = defaultdict(list)
  for study in studies:
    steps = int(study.config.get("steps", max(int(r["step"]) for r in study.rows)))
    by_key[(study.agent, study.task, study.outliers, steps)].append(study)
  out = []
  for (agent, task, outliers, steps), members in sorted(by_key.items()):
    taus = Counter(s.tau for s in members if s.tau is not None and s.tau < 1)
    common = taus.most_common(1)[0][0] if taus else None
    rows = [
      {**r, "method": s.method_label(r["method"], common), "tau": s.tau}
      for s in members
      for r in s.rows
    ]
    labels = list(dict.fromkeys(r["method"] for r in rows))
    soft = [
      s.method_label("soft", common) for s in members if s.tau == common and s.target_every == 1
    ]
    baseline = next((label for label in soft if label in labels), labels[0])
    out.append(Group(agent, task, outliers, steps, rows, members, baseline))
  return out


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


def verdict(diff: float, p_holm: float, higher_is_better: bool = True) -> str:
  """helps / hurts on a Holm-adjusted p below `ALPHA` (by the sign of `diff`), else ties."""
  if not p_holm < ALPHA:
    return "ties"
  return "helps" if (diff > 0) == higher_is_better else "hurts"


def _compare(a: np.ndarray, b: np.ndarray) -> dict:
  diff, half = welch_ci(a, b)
  return dict(a=mean_ci(a), b=mean_ci(b), diff=diff, diff_half=half, p=welch_p_value(a, b))


def _holm_verdicts(rows: list[dict], higher_is_better: bool = True) -> None:
  """Holm over each group's rows: a family is one study's questions (one agent, task,
  outlier model and budget), so a study's adjusted p-values do not move as others join."""
  by_group = defaultdict(list)
  for row in rows:
    by_group[row["group"].name, row["group"].steps].append(row)
  for family in by_group.values():
    for row, adjusted in zip(family, holm([r["p"] for r in family]), strict=True):
      row["p_holm"] = adjusted
      row["verdict"] = verdict(row["diff"], adjusted, higher_is_better)


def comparisons(all_groups: list[Group]) -> list[dict]:
  """Per group, rewards (clean, outliers) and method other than the baseline: the final
  return against the baseline's (Welch), Holm over the group's rows."""
  rows = []
  for group in all_groups:
    scores = final_scores(group.rows)
    for corruption in sorted({c for _, c in scores}):
      base = scores.get((group.baseline, corruption))
      for method in dict.fromkeys(m for m, c in scores if c == corruption):
        if method == group.baseline or base is None:
          continue
        rows.append(dict(group=group, corruption=corruption, method=method,
                         seeds=len(scores[(method, corruption)]),
                         **_compare(scores[(method, corruption)], base)))  # fmt: skip
  _holm_verdicts(rows)
  return rows


def robustness(all_groups: list[Group]) -> list[dict]:
  """Does a method stay closer to its clean runs than the baseline? Per seed (a seed's clean
  and outlier runs start from the same key), the return's drop (clean final score - with
  outliers) and the target critic's shift |Q outliers - Q clean| at the end; Welch against
  the baseline's and Holm over the group's rows, per measure. `diff` > 0: the method drops (shifts)
  more; its verdict "helps" when it is significantly closer to clean."""
  drops, shifts = [], []
  for group in all_groups:
    scores = final_scores(group.rows)
    q = {k: v[:, -1] for k, v in curves(group.rows, "q_target").items()}
    corrupted = sorted({c for _, c in scores if c > 0})
    if not corrupted or (group.baseline, 0.0) not in scores:
      continue
    c = corrupted[-1]
    methods = [m for m in dict.fromkeys(m for m, _ in scores) if (m, 0.0) in scores]
    drop = {m: scores[(m, 0.0)] - scores[(m, c)] for m in methods if (m, c) in scores}
    shift = {m: np.abs(q[(m, c)] - q[(m, 0.0)]) for m in drop}
    for method in drop:
      if method == group.baseline:
        continue
      for out, values in ((drops, drop), (shifts, shift)):
        out.append(dict(group=group, corruption=c, method=method,
                        q_clean=float(q[(method, 0.0)].mean()),
                        q_corrupted=float(q[(method, c)].mean()),
                        **_compare(values[method], values[group.baseline])))  # fmt: skip
  for rows in (drops, shifts):
    _holm_verdicts(rows, higher_is_better=False)
  return [dict(measure="return drop", **r) for r in drops] + [
    dict(measure="target Q shift", **r) for r in shifts
  ]


def load_jumps(root: Path) -> list[dict]:
  """Every `offpolicy jumps` folder under `root`: its study (from the command in jumps.md)
  and its jumps.csv rows, keyed by (measure, condition)."""
  out = []
  for path in sorted(Path(root).rglob("jumps.csv")):
    command = next(
      (line for line in (path.parent / "jumps.md").read_text().splitlines()
       if line.startswith("Command: `")), None,
    )  # fmt: skip
    if command is None:
      continue
    argv = command.removeprefix("Command: `").rstrip("`").split()
    flags = {argv[i]: argv[i + 1] for i in range(len(argv) - 1) if argv[i].startswith("--")}
    rows = {(r["measure"], r["condition"]): r for r in read_csv(path)}
    out.append(dict(
      folder=path.parent, agent=flags["--agent"], task=flags["--task"],
      outliers=outlier_label(flags["--outlier"], float(flags["--prob"]), float(flags["--scale"])),
      steps=int(flags["--steps"]), seeds=int(flags["--seeds"]), rows=rows,
    ))  # fmt: skip
  return out


def load_levels(root: Path) -> dict[str, dict]:
  """Every `offpolicy levels` file under `root`, by task (the last one found wins)."""
  return {
    (measured := json.loads(path.read_text()))["task"]: measured
    for path in sorted(Path(root).rglob(LEVELS_FILE))
  }


def baseline_learns(group: Group, levels: dict) -> dict | None:
  """Does the group's baseline learn its task? Its clean final score (mean, 95% CI half)
  against the highest of the task's floors (`offpolicy levels`); `learns` when the CI's lower
  end is above it. None when the group has no clean run of its baseline."""
  base = final_scores(group.rows).get((group.baseline, 0.0))
  if base is None:
    return None
  name, level = max(levels["levels"].items(), key=lambda item: item[1]["mean"])
  mean, half = mean_ci(base)
  lower = mean - (0.0 if math.isnan(half) else half)
  return dict(final=(mean, half), floor=(name, float(level["mean"])), learns=lower > level["mean"])


def probe_summary(group: Group, levels: dict | None = None) -> list[dict]:
  """A budget probe (clean runs only) per method: the return at every evaluation (mean and
  95% CI over seeds), the final score against the task's highest floor (`levels`: random or
  standing still), and the change over the budget's last quarter (per seed, the last
  evaluation minus the one nearest 3/4 of the steps): does the curve still rise?"""
  steps = sorted({int(r["step"]) for r in group.rows})
  floor = None
  if levels:
    name, level = max(levels["levels"].items(), key=lambda item: item[1]["mean"])
    floor = (name, float(level["mean"]))
  out = []
  for (method, corruption), values in curves(group.rows, "return").items():
    if corruption != 0:
      continue
    done = values.shape[1]
    quarter = int(np.argmin([abs(s - 0.75 * steps[done - 1]) for s in steps[:done]]))
    final = values[:, -FINAL_EVALS:].mean(axis=1)
    mean, half = mean_ci(final)
    out.append(dict(
      method=method, seeds=values.shape[0], steps=steps[:done],
      curve=[mean_ci(values[:, k]) for k in range(done)], final=(mean, half),
      floor=floor, clears=None if floor is None else bool(mean - half > floor[1]),
      last_quarter=(steps[quarter], mean_ci(values[:, -1] - values[:, quarter])),
    ))  # fmt: skip
  return out


def _nu_of(method: str) -> str:
  """evals.csv's method -> its nu as text: soft is inf, t-soft the paper's 1."""
  return {"soft": "inf", "t-soft": "1"}.get(method, method.removeprefix("t-soft nu="))


def _settings(studies: list[Study]) -> str:
  """'tau = 0.005, 1; nu = inf, 1' from the studies' config.json files (each value once);
  'tau and nu not recorded' without them."""
  taus = dict.fromkeys(f"{s.tau:g}" for s in studies if s.tau is not None)
  nus = {}
  for s in studies:
    if "nu_tsoft" in s.config:  # the first study's methods: soft and t-soft at nu_tsoft
      nus.update(dict.fromkeys(["inf", f"{s.config['nu_tsoft']:g}"]))
    nus.update(dict.fromkeys(_nu_of(m) for m in s.config.get("methods", [])))
  if not taus or not nus:
    return "tau and nu not recorded"
  return f"tau = {', '.join(taus)}; nu = {', '.join(nus)}"


def _rewards(group: Group, corruption: float) -> str:
  return "clean" if corruption == 0 else group.outliers


def _ci(pair: tuple[float, float], digits: int = 1) -> str:
  mean, half = pair
  return f"{mean:.{digits}f}" if math.isnan(half) else f"{mean:.{digits}f} ± {half:.{digits}f}"


def _p(value: float) -> str:
  return "—" if math.isnan(value) else f"{value:.2g}"


def write_report(root: Path) -> Path:
  root = Path(root)
  studies = load_studies(root)
  all_groups = groups(studies)
  agents = ", ".join(dict.fromkeys(s.agent.upper() for s in studies))
  lines = [
    f"# Soft vs t-soft in rejax's {agents} ({_settings(studies)}), clean and with outliers",
    "",
    f"Final score: the mean clean return over the last {FINAL_EVALS} evaluations of a run;"
    " mean ± 95% CI over seeds. Each method is compared with its group's baseline (rejax's"
    " soft update, nu = inf): the difference ± its 95% CI (Welch), Welch's p and Holm's"
    " adjustment over its group's rows of the table (a family is one group: agent, task,"
    " outlier model, budget; so a group's values do not move as other studies join)."
    f" Verdict on the Holm-adjusted p: below {ALPHA:g},"
    " **helps** or **hurts** by the sign; otherwise **ties** (no difference this many seeds"
    " detect; the CI says how large one could be). Q: the target critic's mean Q on a replay"
    " sample at the end.",
    "",
  ]
  # Corrections written by hand (PROVENANCE.md) to the folder's and each run's config.json.
  notes = [f"- Correction (PROVENANCE.md): {c}" for c in read_corrections(root)]
  for study in studies:
    notes += [
      f"- Correction ({study.folder.relative_to(root)}/PROVENANCE.md): {c}"
      for c in read_corrections(study.folder)
    ]
  if notes:
    lines += [*notes, ""]
  lines += [
    "## Final return against the baseline",
    "",
    "| agent | task | rewards | baseline | method | baseline's | method's | method - baseline"
    " | p | Holm | verdict |",
    "|---|---|---|---|---|---:|---:|---:|---:|---:|---|",
  ]
  for r in comparisons(all_groups):
    g = r["group"]
    lines.append(
      f"| {g.agent} | {g.task} | {_rewards(g, r['corruption'])} | {g.baseline} | {r['method']} "
      f"| {_ci(r['b'])} | {_ci(r['a'])} | {_ci((r['diff'], r['diff_half']))} | {_p(r['p'])} "
      f"| {_p(r['p_holm'])} | {r['verdict']} |"
    )
  lines += [
    "",
    "## Closer to the clean run? (with outliers against clean)",
    "",
    "Per seed (its clean and outlier runs start from the same key): the return's drop (clean"
    " final score - with outliers) and the target critic's shift |Q outliers - Q clean| at the"
    ' end, the method against the baseline. Verdict "helps" when the method drops (shifts)'
    " significantly less.",
    "",
    "| measure | agent | task | outliers | method | baseline's | method's | method - baseline"
    " | p | Holm | verdict | method's Q clean → outliers |",
    "|---|---|---|---|---|---:|---:|---:|---:|---:|---|---|",
  ]
  for r in robustness(all_groups):
    g = r["group"]
    lines.append(
      f"| {r['measure']} | {g.agent} | {g.task} | {g.outliers} | {r['method']} | {_ci(r['b'])} "
      f"| {_ci(r['a'])} | {_ci((r['diff'], r['diff_half']))} | {_p(r['p'])} "
      f"| {_p(r['p_holm'])} | {r['verdict']} | {r['q_clean']:.3g} → {r['q_corrupted']:.3g} |"
    )
  lines += [
    "",
    "## t-soft's tau_i of the critic target (over the evaluations after learning starts)",
    "",
    "Before the first update (rejax's `fill_buffer` steps) the critic equals its target and"
    " tau_i sits at its ceiling; those evaluations are left out.",
    "",
    "| agent | task | method | rewards | mean tau_i | lowest min | highest max |",
    "|---|---|---|---|---:|---:|---:|",
  ]
  for g in all_groups:
    starts = max(s.learning_starts for s in g.studies)
    after = learning_steps(g.rows, starts)
    means, mins, maxs = (curves(g.rows, f) for f in ("rate_mean", "rate_min", "rate_max"))
    for key in (k for k in means if k[0].startswith("t-soft")):
      cells = "— | — | —"
      if after:
        cells = (
          f"{means[key][:, after].mean():.5f} | {mins[key][:, after].min():.5f} "
          f"| {maxs[key][:, after].max():.5f}"
        )
      lines.append(f"| {g.agent} | {g.task} | {key[0]} | {_rewards(g, key[1])} | {cells} |")
  jumps = load_jumps(root)
  if jumps:
    lines += [
      "",
      "## Do the outliers make the online critic jump? (soft agents, `offpolicy jumps`)",
      "",
      "Each update's Delta^2 = mean((theta - phi)^2) of a critic leaf (what t-soft's weights"
      " read, eq. 9) over the clean run's median for the same seed, leaf and window of"
      " updates; the share of updates at 10x or more, and the 99th percentile, clean →"
      " with outliers. step^2: the same of the update itself.",
      "",
      "| agent | task | outliers | steps | seeds | Delta^2 ≥ 10x | Delta^2 q99 | step^2 ≥ 10x"
      " | folder |",
      "|---|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for j in jumps:
      rows = j["rows"]

      def pair(measure: str, field: str, percent: bool, rows=rows) -> str:
        a, b = (float(rows[(measure, c)][field]) for c in ("clean", "outliers"))
        return f"{a:.2%} → {b:.2%}" if percent else f"{a:.3g} → {b:.3g}"

      lines.append(
        f"| {j['agent']} | {j['task']} | {j['outliers']} | {j['steps']:,} | {j['seeds']} "
        f"| {pair('delta2', 'share_jumps', True)} | {pair('delta2', JUMP_QUANTILE, False)} "
        f"| {pair('step2', 'share_jumps', True)} | {j['folder'].relative_to(root)} |"
      )
  levels = load_levels(root)
  learns = [(g, levels[g.task]) for g in all_groups if g.task in levels]
  if learns:
    lines += [
      "",
      "## Does the baseline learn? (its clean final score against the task's floors)",
      "",
      "The floors: `offpolicy levels`, the return of uniform random actions and of the zero"
      " action (standing still) on the clean task. *Learns*: the CI's lower end of the"
      " baseline's clean final score is above the highest floor; a comparison where it does"
      " not compares agents that have not learnt the task.",
      "",
      "| agent | task | the group's outliers | steps | baseline | its clean final score"
      " | highest floor | learns? |",
      "|---|---|---|---:|---|---:|---:|---|",
    ]
    for g, task_levels in learns:
      if (learnt := baseline_learns(g, task_levels)) is None:
        continue
      name, value = learnt["floor"]
      lines.append(
        f"| {g.agent} | {g.task} | {g.outliers} | {g.steps:,} | {g.baseline}"
        f" | {_ci(learnt['final'])} | {name} {value:.1f}"
        f" | {'yes' if learnt['learns'] else '**no**'} |"
      )
  probes = [g for g in all_groups if g.outliers == CLEAN_ONLY]
  if probes:
    lines += [
      "",
      "## Budget probes (clean runs only): does the baseline learn at this budget?",
      "",
      "The clean return per evaluation, mean ± 95% CI over seeds; the task's floors"
      " (`offpolicy levels`: uniform random actions, the zero action); the final score"
      f" (last {FINAL_EVALS} evaluations) against the highest floor (*clears* when its CI's"
      " lower end is above it); the change over the budget's last quarter, per seed"
      " (still rising when its CI is above 0).",
    ]
    for g in probes:
      task_levels = levels.get(g.task)
      for probe in probe_summary(g, task_levels):
        at, change = probe["last_quarter"]
        lines += ["", f"### {g.agent.upper()} on {g.task}, {probe['method']}: {probe['seeds']}"
                  f" seeds, {probe['steps'][-1]:,} steps", ""]  # fmt: skip
        if task_levels:
          floors = ", ".join(
            f"{name} {_ci((lv['mean'], lv['ci95']))}" for name, lv in task_levels["levels"].items()
          )
          lines.append(f"Floors ({task_levels['episodes']} episodes): {floors}.")
        else:
          lines.append(f"Floors: not measured (no {LEVELS_FILE} for {g.task} under the folder).")
        verdict_text = ""
        if probe["floor"] is not None:
          name, value = probe["floor"]
          verdict_text = (
            f": {'clears' if probe['clears'] else 'does not clear'} the {name} floor ({value:.1f})"
          )
        lines += [
          f"Final score {_ci(probe['final'])}{verdict_text}. Change from step {at:,} to the"
          f" end: {_ci(change)}.",
          "",
          "| step | return |",
          "|---:|---:|",
          *(f"| {step:,} | {_ci(c)} |" for step, c in zip(probe["steps"], probe["curve"],
                                                         strict=True)),
        ]  # fmt: skip
  lines += [
    "",
    "## Runs",
    "",
    "| folder | agent | task | methods | tau | target every | steps per agent"
    " | evaluations every | agents | compile (s) | wall (s) | agent-steps/s | date |",
    "|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
  ]
  for s in studies:
    c = s.config
    rate = c.get("agent_steps_per_s")
    methods = ", ".join(dict.fromkeys(r["method"] for r in s.rows))
    lines.append(
      f"| {s.folder.relative_to(root)} | {s.agent} | {s.task} | {methods} "
      f"| {'—' if s.tau is None else f'{s.tau:g}'} | {s.target_every} "
      f"| {c.get('steps', 0):,} | {c.get('eval_every', 0):,} | {c.get('agents', '—')} "
      f"| {c.get('compile_s', '—')} | {c.get('wall_s', '—')} "
      f"| {_shown(rate)} | {c.get('date', '—')} |"
    )
  for g, name in zip(all_groups, figure_names(all_groups), strict=True):
    figure = root / name
    _figure(g, figure, levels.get(g.task))
    lines += ["", f"![{g.agent} on {g.task}, {g.outliers}]({figure.name})"]
  path = root / REPORT_FILE
  path.write_text("\n".join(lines) + "\n")
  return path


def figure_names(all_groups: list[Group]) -> list[str]:
  """Each group's figure file: `offpolicy_<name>.png`; groups of one name at other budgets
  (a probe lengthened by `--extend`) add theirs, `_<steps>_steps`, all but the shortest."""
  shortest = {}
  for g in all_groups:
    shortest[g.name] = min(shortest.get(g.name, g.steps), g.steps)
  return [
    f"offpolicy_{g.name}{'' if g.steps == shortest[g.name] else f'_{g.steps}_steps'}.png"
    for g in all_groups
  ]


def _figure(group: Group, path: Path, levels: dict | None = None) -> None:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  from matplotlib.ticker import FuncFormatter

  steps = sorted({int(r["step"]) for r in group.rows})
  fields = [
    ("return", "clean return"),
    ("rate_mean", "mean τ_i / τ (critic)"),
    ("divergence", "mean |θ - φ| (critic)"),
    ("q_target", "target Q"),
  ]
  methods = list(dict.fromkeys(r["method"] for r in group.rows))
  colors = dict(zip(methods, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
  fig, axes = plt.subplots(1, len(fields), figsize=(4.0 * len(fields), 3.2))
  # 300000 -> 300k: long budgets' tick labels run into one another otherwise.
  _thousands = FuncFormatter(lambda x, _: f"{x / 1000:g}k" if x else "0")
  for ax, (field, label) in zip(axes, fields, strict=True):
    for (method, corruption), values in curves(group.rows, field).items():
      if field == "rate_mean":  # each method over its own tau: the hard copy's 1 is its tau
        values = values / float(next(r["tau"] or 1.0 for r in group.rows if r["method"] == method))
      mean = values.mean(axis=0)
      half = np.asarray([mean_ci(values[:, k])[1] for k in range(values.shape[1])])
      style = "-" if corruption == 0 else "--"
      name = f"{method}, {'clean' if corruption == 0 else 'outliers'}"
      color = colors.get(method, "black")
      ax.plot(steps[: len(mean)], mean, style, color=color, label=name)
      if values.shape[0] > 1:
        ax.fill_between(steps[: len(mean)], mean - half, mean + half, color=color, alpha=0.12)
    if field == "return" and levels:
      for (name, level), style in zip(levels["levels"].items(), (":", "-."), strict=False):
        ax.axhline(level["mean"], color="gray", linestyle=style, linewidth=1, label=name)
    ax.set_title(label, fontsize=9)
    ax.set_xlabel("environment steps")
    ax.xaxis.set_major_formatter(_thousands)
  axes[0].legend(fontsize=7)
  fig.suptitle(
    f"{group.agent.upper()} on {group.task}, outliers {group.outliers}: mean and 95% CI over seeds",
    fontsize=10,
  )
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)
