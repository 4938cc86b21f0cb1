"""Running a study for real: chunks driven from the host, progress, checkpoints, resume.

`run_study(config, out_dir)` runs the compiled chunks of `experiments.train` until every
agent has finished its budget, printing a progress line after each chunk and writing
a checkpoint of the whole carry (atomically) after each chunk. Started again with the
same output folder it resumes from the latest checkpoint, and ends with results
identical to an uninterrupted run. Ctrl-C leaves the last checkpoint usable. Then it
runs the test protocol (each agent's deterministic policy, `test_episodes` episodes,
score = median return) and writes the results (`experiments.results`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import functools
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

import tsoft_jax
from experiments import results
from experiments.compat import installed_versions
from experiments.config import (
  CHECKPOINT_FILE,
  CONFIG_FILE,
  DEFAULT_BACKENDS,
  StudyConfig,
  config_from_dict,
  config_to_dict,
)
from experiments.train import AgentCarry, agent_sharding, make_train


class StudyMismatchError(ValueError):
  """The output folder holds a different study's checkpoint."""


def package_versions() -> dict:
  """The versions that ran: tsoft_jax's from the imported code, the rest from metadata.

  (Installed metadata can be stale for an editable install: one of the 2026-12-14 studies
  recorded tsoft_jax 0.1.0 while the code was 0.2.0.)
  """
  names = ("jax", "jaxlib", "optax", "chex", "flax", "brax", "mujoco", "mujoco-mjx", "numpy")
  return {"tsoft_jax": tsoft_jax.__version__, **installed_versions(names)}


def source_revision() -> dict:
  """The git commit of the code that runs, and whether its tree had uncommitted changes.

  Both None outside a git checkout (or without git). `dirty` counts tracked and untracked
  files alike, except the ignored ones (runs/, checkpoints).
  """
  import subprocess

  root = Path(__file__).resolve().parent.parent
  try:
    commit = subprocess.run(
      ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
    ).stdout.strip()
    status = subprocess.run(
      ["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, check=True
    ).stdout
  except (OSError, subprocess.CalledProcessError):
    return {"git_commit": None, "git_dirty": None}
  return {"git_commit": commit, "git_dirty": bool(status.strip())}


def machine_description() -> dict:
  """The machine that runs: its CPU (model name, family / model / stepping, vector
  instruction sets), core count and operating system.

  Results are deterministic for a machine, a program and a device count, and XLA:CPU rounds
  differently on another CPU — two VMs that both call themselves "AMD EPYC" gave Ant other
  trajectories from the first episode (docs/reproduction.md, "Provenance") — so a study
  records where it ran, with the details that tell such CPUs apart.
  """
  import platform

  first = {}  # the first processor's block of /proc/cpuinfo: a VM's cores are alike
  with contextlib.suppress(OSError):
    for line in Path("/proc/cpuinfo").read_text().splitlines():
      if not line.strip():
        break
      key, _, value = line.partition(":")
      first[key.strip()] = value.strip()
  found = {"cpu": first.get("model name") or platform.processor() or platform.machine()}
  for key, name in (("cpu family", "family"), ("model", "model"), ("stepping", "stepping")):
    if key in first:
      found[name] = first[key]
  if "flags" in first:
    found["simd"] = sorted(f for f in first["flags"].split() if f.startswith(("avx", "fma", "amx")))
  return {**found, "cores": os.cpu_count(), "system": platform.platform()}


def resolved(config: StudyConfig) -> StudyConfig:
  """The config with the task's default backend filled in (what actually runs)."""
  if config.task.backend is not None:
    return config
  task = config.task.replace(backend=DEFAULT_BACKENDS.get(config.task.task))
  return dataclasses.replace(config, task=task)


def prepare_out_dir(config: StudyConfig, out_dir: Path) -> bool:
  """Checks `out_dir` against `config` and writes config.json. Returns: resume?

  Raises StudyMismatchError, touching nothing, if the folder holds another study.
  """
  out_dir.mkdir(parents=True, exist_ok=True)
  wanted = config_to_dict(config)
  config_path = out_dir / CONFIG_FILE
  has_checkpoint = (out_dir / CHECKPOINT_FILE).exists()
  earlier_runs = []
  if config_path.exists():
    written = json.loads(config_path.read_text())
    existing = written.get("study")
    # Fields added since the folder was written take their defaults.
    with contextlib.suppress(KeyError, TypeError, ValueError):
      existing = config_to_dict(config_from_dict(existing))
    if existing != wanted and (has_checkpoint or (out_dir / "scores.csv").exists()):
      raise StudyMismatchError(
        f"{out_dir} holds a different study (its {CONFIG_FILE} differs from this one); "
        "use another --out folder or delete that one"
      )
    if has_checkpoint:
      # A resumed study keeps the provenance of the code that ran its earlier chunks.
      earlier_runs = [*written.get("earlier_runs", []), *_provenance_of(written)]
  elif has_checkpoint:
    raise StudyMismatchError(
      f"{out_dir} has a checkpoint but no {CONFIG_FILE}; refusing to reuse it"
    )
  provenance = {
    "source": source_revision(),
    "versions": package_versions(),
    "machine": machine_description(),
    # This stretch's start (UTC); a resumed study keeps its earlier stretches' below.
    "started": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
  }
  distinct = []
  for entry in earlier_runs:
    if entry != provenance and entry not in distinct:
      distinct.append(entry)
  payload = {
    "study": wanted,
    "agents": [{"method": m, "seed": s} for m, s in config.grid],
    **provenance,
    # Other code or versions that ran earlier chunks of this study (resumed), oldest first.
    "earlier_runs": distinct,
    "rerun": "python -m experiments run --config " + str(config_path),
  }
  _atomic_write(config_path, json.dumps(payload, indent=2).encode())
  return has_checkpoint


def _provenance_of(written: dict) -> list[dict]:
  """The source, versions, machine and start an existing config.json recorded (none if it
  has none of them)."""
  entry = {k: written[k] for k in ("source", "versions", "machine", "started") if k in written}
  return [entry] if entry else []


def _atomic_write(path: Path, data: bytes) -> None:
  tmp = path.with_suffix(path.suffix + ".tmp")
  with open(tmp, "wb") as f:
    f.write(data)
    f.flush()
    os.fsync(f.fileno())
  os.replace(tmp, path)


def save_checkpoint(out_dir: Path, carry: AgentCarry, chunks: int) -> None:
  """Writes the carry's leaves (any pytree: Brax and MJX states included) atomically."""
  leaves = jax.tree.leaves(jax.device_get(carry))
  state = {
    "leaves": {str(i): np.asarray(leaf) for i, leaf in enumerate(leaves)},
    "paths": _leaf_paths(carry),
    "chunks": chunks,
  }
  _atomic_write(out_dir / CHECKPOINT_FILE, serialization.msgpack_serialize(state))


def _leaf_paths(tree) -> str:
  """The leaves' key paths: a structure fingerprint that is the same in every process
  (a treedef's repr can hold object addresses)."""
  flat, _ = jax.tree_util.tree_flatten_with_path(tree)
  return ";".join(jax.tree_util.keystr(path) for path, _ in flat)


def load_checkpoint(out_dir: Path, template: AgentCarry) -> tuple[AgentCarry, int]:
  """Restores a carry shaped like `template`; a checkpoint of another shape is refused."""
  state = serialization.msgpack_restore((out_dir / CHECKPOINT_FILE).read_bytes())
  leaves, treedef = jax.tree.flatten(template)
  stored = [state["leaves"][str(i)] for i in range(len(state["leaves"]))]
  shapes_match = len(stored) == len(leaves) and all(
    np.shape(a) == np.shape(b) and np.asarray(a).dtype == np.dtype(b.dtype)
    for a, b in zip(stored, leaves, strict=False)
  )
  if state.get("paths") != _leaf_paths(template) or not shapes_match:
    raise StudyMismatchError(f"the checkpoint in {out_dir} does not fit this study")
  carry = jax.tree.unflatten(treedef, [jnp.asarray(leaf) for leaf in stored])
  return carry, int(state["chunks"])


def _format_seconds(seconds: float) -> str:
  seconds = max(0, int(seconds))
  return f"{seconds // 3600:d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class Progress:
  """A one-line progress bar: share of the budget done, episodes, agent-steps/s, times.

  The time remaining extrapolates the slowest agent's progress, since the study ends with it
  (the mean share runs ahead when the agents' episodes lengthen at different times: at the
  paper's DoublePendulum budget the mean's estimate said 5 minutes with 45 to go).
  """

  def __init__(self, stream=sys.stderr, enabled: bool = True):
    self.stream = stream
    self.enabled = enabled
    self.start = time.perf_counter()
    self.tty = hasattr(stream, "isatty") and stream.isatty()

  def update(
    self,
    done: float,
    episodes: int,
    steps: int,
    start_done: float,
    start_steps: int,
    slowest: float | None = None,
    start_slowest: float | None = None,
  ) -> None:
    """`done`: the mean share of the agents' budgets done (0..1), now and at the start;
    `slowest`: the smallest agent's share, now and at the start (default: `done`'s)."""
    if not self.enabled:
      return
    elapsed = time.perf_counter() - self.start
    rate = (steps - start_steps) / elapsed if elapsed > 0 else 0.0
    slowest = done if slowest is None else slowest
    start_slowest = start_done if start_slowest is None else start_slowest
    done_now = slowest - start_slowest
    remaining = elapsed / done_now * (1.0 - slowest) if done_now > 0 else float("nan")
    width = 30
    filled = int(width * min(1.0, done))
    bar = "#" * filled + "-" * (width - filled)
    eta = _format_seconds(remaining) if np.isfinite(remaining) else "?"
    line = (
      f"[{bar}] {100 * done:.0f}% | {episodes} episodes | {rate:,.0f} agent-steps/s |"
      f" elapsed {_format_seconds(elapsed)} | remaining {eta}"
    )
    self.stream.write(("\r" + line) if self.tty else (line + "\n"))
    self.stream.flush()

  def close(self) -> None:
    if self.enabled and self.tty:
      self.stream.write("\n")


@functools.lru_cache(maxsize=4)
def compiled_study(config: StudyConfig):
  """The trainer, the agents' sharding and the compiled init / chunk / evaluate.

  Cached: one compile per config. The agents are sharded over the devices
  (`train.agent_sharding`); pass arrays placed with the returned sharding.
  """
  trainer = make_train(config)
  sharding = agent_sharding(len(config.grid))
  jit = functools.partial(jax.jit, in_shardings=sharding, out_shardings=sharding)
  seeds, methods = jax.device_put(config.agent_inputs(), sharding)
  init = jit(trainer.init).lower(seeds, methods).compile()
  carry = jax.eval_shape(trainer.init, seeds, methods)
  run_chunk = jit(trainer.run_chunk, donate_argnums=0).lower(carry, methods).compile()
  evaluate = jit(trainer.evaluate).lower(carry, seeds).compile()
  return trainer, sharding, init, run_chunk, evaluate


def run_study(
  config: StudyConfig,
  out_dir: str | os.PathLike,
  *,
  progress: bool = True,
  max_chunks: int | None = None,
) -> dict[str, Any]:
  """Runs (or resumes) a study into `out_dir` and writes its results.

  Args:
    config: the study.
    out_dir: the output folder; a checkpoint of the same study there is resumed.
    progress: print a progress line to stderr after each chunk.
    max_chunks: stop after this many chunks in this call (for tests of resume);
      the study is then left resumable and no results are written.

  Returns:
    A dict with "finished" (bool), "out_dir", and when finished "scores" (A, tests).
  """
  config = resolved(config)
  out_dir = Path(out_dir)
  resume = prepare_out_dir(config, out_dir)
  start = time.perf_counter()
  # The seeds are traced inputs: the parts of a study (`first_seed`) share one program.
  trainer, sharding, init, run_chunk, evaluate = compiled_study(
    dataclasses.replace(config, first_seed=0)
  )
  if progress:
    devices = len(sharding.mesh.devices.flat)
    print(
      f"compiled the study in {time.perf_counter() - start:.1f} s"
      f" ({len(config.grid)} agents on {devices} device{'s' if devices > 1 else ''})",
      file=sys.stderr,
    )
  seeds, methods = jax.device_put(config.agent_inputs(), sharding)
  carry = init(seeds, methods)
  chunks = 0
  if resume:
    carry, chunks = load_checkpoint(out_dir, carry)
    carry = jax.device_put(carry, sharding)
  budget = config.task.episode_budget
  max_steps = config.task.step_budget
  max_total_chunks = -(-trainer.max_steps // config.chunk_steps)

  def counts(c):
    # An agent is done after its episode budget or its step cap, whichever comes first.
    episodes = np.minimum(np.asarray(c.episodes), budget)
    steps = np.asarray(c.steps)
    share = np.maximum(episodes / budget, np.minimum(steps, max_steps) / max_steps)
    finished = (episodes >= budget) | (steps >= max_steps)
    return (
      float(share.mean()),
      float(share.min()),
      int(episodes.sum()),
      int(steps.sum()),
      bool(finished.all()),
    )

  share, slowest, episodes, steps, done = counts(carry)
  bar = Progress(enabled=progress)
  start_share, start_slowest, start_steps = share, slowest, steps
  calls = 0
  try:
    while not done and chunks < max_total_chunks:
      if max_chunks is not None and calls >= max_chunks:
        break
      carry = run_chunk(carry, methods)
      chunks += 1
      calls += 1
      save_checkpoint(out_dir, carry, chunks)
      share, slowest, episodes, steps, done = counts(carry)
      bar.update(share, episodes, steps, start_share, start_steps, slowest, start_slowest)
  except KeyboardInterrupt:
    bar.close()
    print(
      f"\ninterrupted: the checkpoint after chunk {chunks} is in {out_dir}; run the same"
      " command again to resume",
      file=sys.stderr,
    )
    raise
  bar.close()
  if not done:
    return {"finished": False, "out_dir": str(out_dir)}
  scores = np.asarray(evaluate(carry, seeds))
  results.write_results(out_dir, config, np.asarray(carry.log), np.asarray(carry.episodes), scores)
  return {"finished": True, "out_dir": str(out_dir), "scores": scores}
