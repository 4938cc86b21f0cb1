"""Joining the parts of one study: the same study run on disjoint seeds (`--first-seed`).

A study too long for one sitting (Ant at the paper's 1,500 episodes: ~1.5M steps per agent)
runs as parts that each finish on their own, e.g. seeds 0-3, then 4-6, then 7-9. Each
agent's run depends only on its own seed, so the parts' agents are the whole study's.
`merge_studies` checks that the parts are one study, writes its CSVs in the study's agent
order, a config.json that records each part's code, and the summary and figures.
"""

from __future__ import annotations

import csv
import itertools
import json
import shutil
from pathlib import Path

from experiments.config import CHECKPOINT_FILE, CONFIG_FILE, EPISODES_FILE, SCORES_FILE
from experiments.results.figures import write_figures
from experiments.results.report import write_report

LEAF_STATS_FILE = "leaf_stats.md"


def _seed_range(study: dict) -> tuple[int, int]:
  first = int(study.get("first_seed", 0))
  return first, first + int(study["seeds"])


def _without_seeds(study: dict) -> dict:
  return {k: v for k, v in study.items() if k not in ("seeds", "first_seed")}


def _part_label(first: int, end: int) -> str:
  return f"seeds {first}-{end - 1}" if end - first > 1 else f"seed {first}"


def read_part(part: Path) -> dict:
  """A finished part's config.json, or ValueError saying what is missing."""
  part = Path(part)
  for name in (CONFIG_FILE, EPISODES_FILE, SCORES_FILE):
    if not (part / name).exists():
      raise ValueError(f"{part} is not a finished study: it has no {name}")
  written = json.loads((part / CONFIG_FILE).read_text())
  if "parts" in written:
    raise ValueError(f"{part} is itself a merge; merge its parts instead")
  return written


def merge_studies(parts: list[Path], out_dir: Path) -> list[Path]:
  """Joins finished parts of one study into `out_dir`. Returns the files written.

  The parts must be the same study (task, methods, budgets, networks, agent, optimizer,
  protocol) on seed ranges that together are contiguous and do not overlap. Each part's
  `leaf_stats.md`, where it has one, is copied as `leaf_stats_seeds_A-B.md` (the statistics
  need a part's checkpoint, which the merge does not read).

  Raises:
    ValueError: fewer than two parts, a part that is not a finished study, parts of
      different studies, overlapping or missing seeds, or `out_dir` being a part or holding
      a checkpoint.
  """
  parts = [Path(p) for p in parts]
  out_dir = Path(out_dir)
  if len(parts) < 2:
    raise ValueError("give at least two parts to merge")
  if any(out_dir.resolve() == p.resolve() for p in parts):
    raise ValueError(f"{out_dir} is one of the parts; write the merge to a new folder")
  if (out_dir / CHECKPOINT_FILE).exists():
    raise ValueError(f"{out_dir} holds a study's checkpoint; write the merge to a new folder")
  written = {p: read_part(p) for p in parts}
  parts.sort(key=lambda p: _seed_range(written[p]["study"]))
  first = written[parts[0]]["study"]
  for part in parts[1:]:
    study = written[part]["study"]
    if _without_seeds(study) != _without_seeds(first):
      differ = sorted(
        k for k in {*study, *first} - {"seeds", "first_seed"} if study.get(k) != first.get(k)
      )
      raise ValueError(f"{part} is another study than {parts[0]}: {', '.join(differ)} differ")
  ranges = [_seed_range(written[p]["study"]) for p in parts]
  for (before, (_, end)), (after, (start, _)) in itertools.pairwise(
    zip(parts, ranges, strict=True)
  ):
    if start < end:
      raise ValueError(f"{before} and {after} overlap: both run seed {start}")
    if start > end:
      raise ValueError(f"no part runs {_part_label(end, start)} (between {before} and {after})")
  start, end = ranges[0][0], ranges[-1][1]
  merged = {**first, "seeds": end - start, "first_seed": start}
  out_dir.mkdir(parents=True, exist_ok=True)

  order = {m: i for i, m in enumerate(first["methods"])}
  agent_key = lambda row: (order[row["method"]], int(row["seed"]))
  for name, key in (
    (EPISODES_FILE, lambda r: (*agent_key(r), int(r["episode"]))),
    (SCORES_FILE, agent_key),
  ):
    rows, columns = [], None
    for part in parts:
      with open(part / name, newline="") as f:
        reader = csv.DictReader(f)
        if columns is not None and reader.fieldnames != columns:
          raise ValueError(f"{part / name} has other columns than {parts[0] / name}")
        columns = reader.fieldnames
        rows += list(reader)
    with open(out_dir / name, "w", newline="") as f:
      writer = csv.DictWriter(f, fieldnames=columns)
      writer.writeheader()
      writer.writerows(sorted(rows, key=key))  # values copied as written, not re-rounded

  records = []
  for part in parts:
    label = _part_label(*_seed_range(written[part]["study"]))
    record = {"seeds": label, "folder": part.name}
    record |= {
      k: written[part][k] for k in ("source", "versions", "earlier_runs") if k in written[part]
    }
    records.append(record)
    if (part / LEAF_STATS_FILE).exists():
      target = out_dir / f"leaf_stats_{label.replace(' ', '_')}.md"
      shutil.copyfile(part / LEAF_STATS_FILE, target)
  payload = {
    "study": merged,
    "agents": [{"method": m, "seed": s} for m in merged["methods"] for s in range(start, end)],
    # The code that ran each part (a merged study has no single commit).
    "parts": records,
    "merged": "python -m experiments merge "
    + " ".join(str(p) for p in parts)
    + f" --out {out_dir}",
  }
  (out_dir / CONFIG_FILE).write_text(json.dumps(payload, indent=2))
  return [out_dir / CONFIG_FILE, out_dir / EPISODES_FILE, out_dir / SCORES_FILE,
          write_report(out_dir), *write_figures(out_dir)]  # fmt: skip
