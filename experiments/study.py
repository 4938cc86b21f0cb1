"""The paper's actor-critic on the study engine: its `Family`, and `run_study`.

`run_study(config, out_dir)` runs the compiled chunks of `experiments.train` on the engine
(`experiments.engine`) until every agent has finished its budget, with a progress line and
an atomic checkpoint of the whole carry after each chunk. Started again with the same
output folder it resumes from the latest checkpoint, and ends with results identical to an
uninterrupted run. Ctrl-C leaves the last checkpoint usable. Then it runs the test protocol
(each agent's deterministic policy, `test_episodes` episodes, score = median return) and
writes the results (`experiments.results`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from pathlib import Path
from typing import Any

import jax
import numpy as np

from experiments import engine, results
from experiments.config import (
  CONFIG_FILE,
  DEFAULT_BACKENDS,
  StudyConfig,
  config_from_dict,
  config_to_dict,
)
from experiments.train import Trainer, make_train


def resolved(config: StudyConfig) -> StudyConfig:
  """The config with the task's default backend filled in (what actually runs)."""
  if config.task.backend is not None:
    return config
  task = config.task.replace(backend=DEFAULT_BACKENDS.get(config.task.task))
  return dataclasses.replace(config, task=task)


def program_config(config: StudyConfig) -> StudyConfig:
  """The part of `config` that the compiled program depends on: the task (environment,
  budget, step cap), the network, the chunk length and the test episodes. Everything else
  is a traced per-agent input (`StudyConfig.agent_inputs`: the methods and their rule, the
  seeds, the agent's and the optimiser's values) and is left at its default here."""
  return StudyConfig(
    task=config.task,
    network=config.network,
    chunk_steps=config.chunk_steps,
    test_episodes=config.test_episodes,
  )


def actor_critic_family(config: StudyConfig) -> engine.Family:
  """The study's `engine.Family`; its inputs are `config.agent_inputs()` (seeds, specs).

  One family per `program_config`: studies that differ only in traced values (other
  methods, rules, seeds or parts, agent or optimiser values) share it, hence share one
  compiled program per agent count (`engine.compiled_program`).
  """
  return _family(program_config(resolved(config)))


@functools.lru_cache(maxsize=4)
def _family(config: StudyConfig) -> engine.Family:
  trainer = make_train(config)
  budget = config.task.episode_budget
  max_steps = config.task.step_budget

  def counts(progress) -> engine.Counts:
    # An agent is done after its episode budget or its step cap, whichever comes first.
    episodes, steps = progress
    episodes = np.minimum(episodes, budget)
    share = np.maximum(episodes / budget, np.minimum(steps, max_steps) / max_steps)
    finished = (episodes >= budget) | (steps >= max_steps)
    return engine.Counts(
      float(share.mean()), float(share.min()), int(episodes.sum()), int(steps.sum()),
      bool(finished.all()),
    )  # fmt: skip

  return engine.Family(
    name="actor-critic",
    init=lambda inputs: trainer.init(*inputs),
    run_chunk=lambda carry, inputs: trainer.run_chunk(carry, inputs[1]),
    evaluate=lambda carry, inputs: trainer.evaluate(carry, inputs[0]),
    progress=lambda carry: (carry.episodes, carry.steps),
    counts=counts,
    max_chunks=-(-trainer.max_steps // config.chunk_steps),
    outputs=lambda carry: (carry.log, carry.episodes),
  )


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

  Raises:
    engine.StudyMismatchError: the folder holds another study (nothing is touched).
  """
  config = resolved(config)
  out_dir = Path(out_dir)

  def normalise(existing: dict) -> dict:  # fields added since take their defaults
    return config_to_dict(config_from_dict(existing))

  def write(out_dir: Path, outputs, scores) -> None:  # this part's seeds label the rows
    log, episodes = outputs
    results.write_results(out_dir, config, log, episodes, np.asarray(scores))

  family = actor_critic_family(config)  # a task or backend that cannot run stops here
  with engine.exclusive(out_dir):  # one writer per folder
    engine.prepare_out_dir(
      out_dir,
      config_to_dict(config),
      agents=[{"method": m, "seed": s} for m, s in config.grid],
      rerun="python -m experiments run --config " + str(out_dir / CONFIG_FILE),
      normalise=normalise,
    )
    outcome = engine.run(
      family, config.agent_inputs(), out_dir, write, progress=progress,
      max_chunks=max_chunks,
    )  # fmt: skip
    if outcome["finished"]:
      engine.record_timing(out_dir, outcome.pop("timing"))  # this stretch's compile, wall, rate
  if outcome["finished"]:
    outcome["scores"] = np.asarray(outcome["scores"])
  return outcome


def load_final_agents(out_dir: str | os.PathLike) -> tuple[StudyConfig, Trainer, Any, Any]:
  """A study's config, its `Trainer`, its checkpointed carry and its (seeds, specs), read from
  `out_dir` (config.json and the checkpoint), for the tools that look at its agents
  (`experiments.leaf_stats`, `experiments.policies`)."""
  out_dir = Path(out_dir)
  config = resolved(config_from_dict(json.loads((out_dir / CONFIG_FILE).read_text())["study"]))
  trainer = make_train(config)
  seeds, specs = config.agent_inputs()
  carry, _ = engine.load_checkpoint(out_dir, jax.eval_shape(trainer.init, seeds, specs))
  return config, trainer, carry, (seeds, specs)
