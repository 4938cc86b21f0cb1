"""Finished study folders written from known values, for the tests of reports and figures."""

import csv

import numpy as np

from experiments import results
from experiments.config import LOG_FIELDS


def write_study(path, task, scores, episodes, row):
  """A finished study's scores.csv and episodes.csv (no config.json).

  Args:
    scores: method -> the test score of each seed (0, 1, ...).
    episodes: seed -> how many episodes that seed's agents log.
    row: (method index, method, seed, episode, rng) -> a dict of every `LOG_FIELDS` value;
      `rng` is one NumPy generator for the whole file, seeded with 0.
  """
  path.mkdir(parents=True)
  with open(path / "scores.csv", "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(["task", "method", "seed", "test_median", "test_returns"])
    for method, values in scores.items():
      for seed, v in enumerate(values):
        writer.writerow([task, method, seed, v, f"{v};{v}"])
  rng = np.random.default_rng(0)
  with open(path / "episodes.csv", "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(results.EPISODE_COLUMNS)
    for m_index, (method, values) in enumerate(scores.items()):
      for seed in range(len(values)):
        for e in range(episodes(seed)):
          logged = row(m_index, method, seed, e, rng)
          writer.writerow([task, method, seed, e, *(logged[n] for n in LOG_FIELDS)])
