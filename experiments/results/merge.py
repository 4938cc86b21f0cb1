"""Joining the parts of one study: the same study run on disjoint seeds or methods.

A study too long for one sitting (Ant at the paper's 1,500 episodes: ~1.5M steps per agent)
runs as parts that each finish on their own: seeds 0-3, then 4-6, then 7-9
(`--first-seed`), and a method added later runs as a part of its own (`--methods none`
over the same seeds). Each agent's run depends only on its own method and seed, so the
parts' agents are the whole study's. `merge_studies` checks that the parts are one study
whose agents they cover once each, writes its CSVs in the study's agent order, a
config.json that records each part's code, and the summary and figures.
"""

from __future__ import annotations

import csv
import json
import re
import shutil
from pathlib import Path

import tsoft_jax
from experiments.config import (
  CHECKPOINT_FILE,
  CONFIG_FILE,
  CORRECTIONS_FILE,
  EPISODES_FILE,
  LEAF_STATS_FILE,
  POLICIES_FILE,
  SCORES_FILE,
  config_from_dict,
  config_to_dict,
)
from experiments.results.figures import write_figures
from experiments.results.files import read_corrections
from experiments.results.report import write_report

# What a part's checkpoint gave (the merge reads no checkpoint): copied per part.
CHECKPOINT_NOTES = (LEAF_STATS_FILE, POLICIES_FILE)
_GRID_KEYS = ("methods", "seeds", "first_seed")


def _seed_range(study: dict) -> tuple[int, int]:
  first = int(study.get("first_seed", 0))
  return first, first + int(study["seeds"])


def _without_grid(study: dict) -> dict:
  return {k: v for k, v in study.items() if k not in _GRID_KEYS}


def _seeds_label(first: int, end: int) -> str:
  return f"seeds {first}-{end - 1}" if end - first > 1 else f"seed {first}"


def _agents(study: dict) -> set[tuple[str, int]]:
  return {(m, s) for m in study["methods"] for s in range(*_seed_range(study))}


def _method_order(method: str) -> int:
  """The paper's order (none, hard, soft, t-soft) for the presets, then the others."""
  base = method.partition("[")[0]
  presets = list(tsoft_jax.PRESETS)
  return presets.index(base) if base in presets else len(presets)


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

  The parts must be the same study (task, budgets, networks, agent, optimizer, protocol)
  on disjoint sets of agents, and together run every method on every seed of one
  contiguous range: parts on disjoint seed ranges with the same methods, parts on the same
  seeds with disjoint methods, or a mix. Each part's `leaf_stats.md` and `policies.md`, where
  it has them, are copied as `leaf_stats_LABEL.md` and `policies_LABEL.md` (LABEL: the
  part's seeds, and its methods where they are not all of the study's; both need a part's
  checkpoint, which the merge does not read), and the bullets of its PROVENANCE.md go into
  the merged folder's, labelled with the part.

  Raises:
    ValueError: fewer than two parts, a part that is not a finished study, parts of
      different studies, overlapping or missing agents, or `out_dir` being a part or
      holding a checkpoint.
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
  # Each part's study as today's code reads it: parts written by different versions (the
  # rule in the agent's fields, or in the study's target_rule) compare by what they ran.
  studies = {p: config_to_dict(config_from_dict(written[p]["study"])) for p in parts}
  study_of = lambda p: studies[p]
  parts.sort(
    key=lambda p: (min(map(_method_order, study_of(p)["methods"])), _seed_range(study_of(p)))
  )
  first = study_of(parts[0])
  for part in parts[1:]:
    study = study_of(part)
    if _without_grid(study) != _without_grid(first):
      differ = sorted(k for k in {*study, *first} - set(_GRID_KEYS) if study.get(k) != first.get(k))
      raise ValueError(f"{part} is another study than {parts[0]}: {', '.join(differ)} differ")
  for i, before in enumerate(parts):
    for after in parts[i + 1 :]:
      both = _agents(study_of(before)) & _agents(study_of(after))
      if both:
        method, seed = min(both, key=lambda a: (_method_order(a[0]), a[1]))
        who = "" if study_of(before)["methods"] == study_of(after)["methods"] else f"{method} "
        raise ValueError(f"{before} and {after} overlap: both run {who}seed {seed}")
  methods = sorted(
    dict.fromkeys(m for p in parts for m in study_of(p)["methods"]), key=_method_order
  )
  start = min(_seed_range(study_of(p))[0] for p in parts)
  end = max(_seed_range(study_of(p))[1] for p in parts)
  missing = {(m, s) for m in methods for s in range(start, end)}
  for part in parts:
    missing -= _agents(study_of(part))
  if missing:
    seeds = sorted({s for _, s in missing})
    if all((m, s) in missing for m in methods for s in seeds):  # whole seeds: a gap
      gap_end = next((s for s in range(seeds[0], end) if s not in seeds), end)
      raise ValueError(f"no part runs {_seeds_label(seeds[0], gap_end)}")
    method, seed = min(missing, key=lambda a: (_method_order(a[0]), a[1]))
    raise ValueError(f"no part runs {method} seed {seed}")
  merged = {**first, "methods": methods, "seeds": end - start, "first_seed": start}
  out_dir.mkdir(parents=True, exist_ok=True)

  order = {m: i for i, m in enumerate(methods)}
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

  records, corrections = [], []
  for part in parts:
    study = study_of(part)
    label = _seeds_label(*_seed_range(study))
    if list(study["methods"]) != methods:
      label = f"{', '.join(study['methods'])}: {label}"
    record = {"seeds": label, "folder": part.name}
    record |= {
      k: written[part][k]
      for k in ("source", "versions", "machine", "started", "earlier_runs")
      if k in written[part]
    }
    records.append(record)
    corrections += [f"{label} ({part.name}): {c}" for c in read_corrections(part)]
    for name in (n for n in CHECKPOINT_NOTES if (part / n).exists()):
      stem = Path(name).stem
      shutil.copyfile(part / name, out_dir / f"{stem}_{re.sub(r'[^A-Za-z0-9.-]+', '_', label)}.md")
  payload = {
    "study": merged,
    "agents": [{"method": m, "seed": s} for m in methods for s in range(start, end)],
    # The code that ran each part (a merged study has no single commit).
    "parts": records,
    "merged": "python -m experiments merge "
    + " ".join(str(p) for p in parts)
    + f" --out {out_dir}",
  }
  (out_dir / CONFIG_FILE).write_text(json.dumps(payload, indent=2))
  extra = []
  if corrections:
    # The parts' corrections hold for their agents here too (the reports print them).
    text = "# Provenance: corrections carried over from the parts\n\n"
    text += "".join(f"- {c}\n" for c in corrections)
    (out_dir / CORRECTIONS_FILE).write_text(text)
    extra = [out_dir / CORRECTIONS_FILE]
  return [*extra, out_dir / CONFIG_FILE, out_dir / EPISODES_FILE, out_dir / SCORES_FILE,
          write_report(out_dir), *write_figures(out_dir)]  # fmt: skip
