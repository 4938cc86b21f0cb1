"""A study's files: the tidy CSVs it writes, reading them back, and folders of studies.

episodes.csv  task, method, seed, episode, return, length, tau_i statistics of the value
              and policy targets, divergence, trace decay (one row per learning episode)
scores.csv    task, method, seed, test_median, the test returns (';'-separated)
config.json   the study, its agents, the git commit and the package versions that ran
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments.config import (
  CONFIG_FILE,
  EPISODES_FILE,
  LOG_FIELDS,
  SCORES_FILE,
  TASKS,
  StudyConfig,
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


def read_provenance(out_dir: Path) -> dict | None:
  """What a study's config.json says about the code that ran it, or None without one.

  Returns:
    {"git_commit", "git_dirty", "tsoft_jax", "parts"}; a folder written before v0.3
    recorded no commit (None) and its tsoft_jax version from installed metadata (possibly
    stale). "parts" is None but for a merged study (`experiments.results.merge`), which has
    no commit of its own: then one such dict per part, with its "seeds" ("seeds 0-3").
  """
  path = Path(out_dir) / CONFIG_FILE
  if not path.exists():
    return None
  written = json.loads(path.read_text())
  found = _code_of(written)
  parts = written.get("parts")
  found["parts"] = None if parts is None else [{"seeds": p["seeds"], **_code_of(p)} for p in parts]
  return found


def _code_of(written: dict) -> dict:
  source = written.get("source", {})
  return {
    "git_commit": source.get("git_commit"),
    "git_dirty": source.get("git_dirty"),
    "tsoft_jax": written.get("versions", {}).get("tsoft_jax"),
  }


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
  """The finished studies (subfolders with a scores.csv) of `root`, the paper's tasks first."""
  found = [p for p in Path(root).iterdir() if (p / SCORES_FILE).exists()]
  order = {task: i for i, task in enumerate(TASKS)}
  return sorted(found, key=lambda p: (order.get(p.name, len(order)), p.name))


def task_dirs(root: Path) -> list[Path]:
  """The studies of `root` named after their task: the ones the grid figures draw."""
  return [p for p in study_dirs(root) if p.name in TASKS]
