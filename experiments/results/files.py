"""A study's files: the tidy CSVs it writes, reading them back, and folders of studies.

episodes.csv  task, method, seed, episode, return, length, tau_i statistics of the value
              and policy targets, divergence, trace decay (one row per learning episode)
scores.csv    task, method, seed, test_median, the test returns (';'-separated)
config.json   the study, its agents, the git commit, the package versions and (since 0.5)
              the machine and start time that ran it
PROVENANCE.md (optional, written by hand) corrections to the files beside it: where a
              config.json is wrong or silent (a stale version, the machine), its bullet
              points say so, and the reports print them under the code line
studies.txt   (optional, a folder of studies; written by hand) the studies its reports join,
              one path a line relative to the folder, in place of its own subfolders
"""

from __future__ import annotations

import csv
import json
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments.config import (
  CONFIG_FILE,
  CORRECTIONS_FILE,
  EPISODES_FILE,
  LOG_FIELDS,
  SCORES_FILE,
  STUDIES_FILE,
  TASKS,
  MethodSpec,
  StudyConfig,
  config_from_dict,
  method_spec,
)

EPISODE_COLUMNS = ("task", "method", "seed", "episode", *LOG_FIELDS)


def write_csvs(
  out_dir: Path,
  config: StudyConfig,
  log: np.ndarray,
  episodes: np.ndarray,
  test_returns: np.ndarray,
) -> None:
  """episodes.csv and scores.csv from the final carry's log, episode counts and test returns."""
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


def read_csv(path: Path) -> list[dict]:
  with open(path, newline="") as f:
    return list(csv.DictReader(f))


def method_specs(out_dir: Path, names) -> dict[str, MethodSpec]:
  """The `MethodSpec` of each method label in `names`, as the study ran it.

  A study's config.json parses its methods once, under its own rule
  (`StudyConfig.method_specs`); a label it does not list, or a folder whose config.json
  holds no study (or that has none), is parsed from the label with the paper's rule.
  """
  path = Path(out_dir) / CONFIG_FILE
  written = json.loads(path.read_text()) if path.exists() else {}
  ran = config_from_dict(written["study"]).method_specs if "study" in written else {}
  return {name: ran[name] if name in ran else method_spec(name) for name in names}


def read_provenance(out_dir: Path) -> dict | None:
  """What a study's config.json says about the code that ran it, or None without one.

  Returns:
    {"git_commit", "git_dirty", "tsoft_jax", "machine", "started", "earlier", "parts"}; a
    folder written before v0.3 recorded no commit (None) and its tsoft_jax version from
    installed metadata (possibly stale), one before 0.5 no machine or start (None).
    "earlier" lists the same dicts (without "earlier" and "parts") for the code that ran
    the earlier chunks of a resumed study. "parts" is None but for a merged study
    (`experiments.results.merge`), which has no commit of its own: then one such dict per
    part, with its "seeds" ("seeds 0-3").
  """
  path = Path(out_dir) / CONFIG_FILE
  if not path.exists():
    return None
  written = json.loads(path.read_text())
  found = _code_of(written)
  parts = written.get("parts")
  found["parts"] = None if parts is None else [{"seeds": p["seeds"], **_code_of(p)} for p in parts]
  return found


def _code_of(written: dict, earlier: bool = True) -> dict:
  source = written.get("source", {})
  found = {
    "git_commit": source.get("git_commit"),
    "git_dirty": source.get("git_dirty"),
    "tsoft_jax": written.get("versions", {}).get("tsoft_jax"),
    "machine": written.get("machine"),
    "started": written.get("started"),
  }
  if earlier:
    found["earlier"] = [_code_of(e, earlier=False) for e in written.get("earlier_runs", [])]
  return found


def read_corrections(folder: Path) -> list[str]:
  """The bullet points of a folder's PROVENANCE.md (its corrections), [] without one.

  Each item is one bullet ("- " or "* " at the start of a line) with its continuation
  lines joined, so a wrapped bullet comes back as one line.
  """
  path = Path(folder) / CORRECTIONS_FILE
  if not path.exists():
    return []
  items: list[str] = []
  inside = False
  for line in path.read_text().splitlines():
    stripped = line.strip()
    if line.startswith(("- ", "* ")):
      items.append(stripped[2:].strip())
      inside = True
    elif inside and stripped and line[:1].isspace():
      items[-1] += " " + stripped
    else:
      inside = False
  return items


def per_seed_curves(rows: list[dict], column: str) -> dict[str, list[np.ndarray]]:
  """Per method, one array per seed of `column` over its episodes (episodes.csv rows)."""
  per = defaultdict(lambda: defaultdict(list))
  for row in rows:
    per[row["method"]][int(row["seed"])].append((int(row["episode"]), float(row[column])))
  out = {}
  for method, seeds in per.items():
    out[method] = [np.asarray([v for _, v in sorted(points)]) for points in seeds.values()]
  return out


def study_dirs(root: Path) -> list[Path]:
  """The finished studies of the folder `root`, the paper's tasks first: those its
  studies.txt lists (`listed_studies`) where it has one, else its subfolders with a
  scores.csv."""
  root = Path(root)
  if (root / STUDIES_FILE).exists():
    found = listed_studies(root)
  else:
    found = [p for p in root.iterdir() if (p / SCORES_FILE).exists()]
  order = {task: i for i, task in enumerate(TASKS)}
  return sorted(found, key=lambda p: (order.get(p.name, len(order)), p.name))


def listed_studies(root: Path) -> list[Path]:
  """The studies `root`/studies.txt names: one path a line, relative to `root` (a sibling
  folder's study as `../other/ant`); blank lines and lines from '#' on are skipped.

  Raises:
    ValueError: a line that names no finished study (a folder with a scores.csv), or two
      studies of the same folder name (the reports head each study with its name).
  """
  root = Path(root)
  found = []
  for number, line in enumerate((root / STUDIES_FILE).read_text().splitlines(), 1):
    entry = line.partition("#")[0].strip()
    if not entry:
      continue
    path = Path(os.path.normpath(root / entry))
    if not (path / SCORES_FILE).exists():
      raise ValueError(f"{root / STUDIES_FILE}, line {number}: {entry} is no finished study")
    found.append(path)
  names = [p.name for p in found]
  twice = sorted({n for n in names if names.count(n) > 1})
  if twice:
    raise ValueError(f"{root / STUDIES_FILE} lists two studies named {', '.join(twice)}")
  return found


def task_dirs(root: Path) -> list[Path]:
  """The studies of `root` named after their task: the ones the grid figures draw."""
  return [p for p in study_dirs(root) if p.name in TASKS]
