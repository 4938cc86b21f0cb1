"""A study's results: tidy CSVs, a Markdown summary and the paper's figures.

By concern: `files` (the CSVs and config.json, folders of studies), `stats` (CIs, Welch's
test, normalised scores), `report` (summary.md) and `figures` (matplotlib).

Files in a study's output folder:
  episodes.csv  task, method, seed, episode, return, length, tau_i statistics of the value
                and policy targets, divergence, trace decay (one row per learning episode)
  scores.csv    task, method, seed, test_median, the test returns (';'-separated)
  summary.md    the code that ran (commit, tsoft_jax version); per method the mean test
                score with its 95% CI, and the normalised score
  figures       learning_curves.png, scores.png, tau.png, divergence.png

A folder of studies (one subfolder each, `reproduce`'s output) gets a combined summary.md
(`write_collection_report`: scores, Welch's t-tests, tau_i and divergence tables) and the
paper's Figs. 4-7 over the subfolders named after their task (`write_collection_figures`).
`merge_studies` joins the finished parts of one study run on disjoint seeds or methods;
`audit` prints the numbers the reports round or do not print. A folder's PROVENANCE.md
(bullets written by hand) corrects its config.json where that is wrong or silent, and every
report prints its bullets under the code line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.config import StudyConfig
from experiments.results.figures import (
  COLLECTION_FIGURE_FILES,
  METHOD_COLORS,
  write_collection_figures,
  write_comparison_figure,
  write_figures,
)
from experiments.results.files import (
  EPISODE_COLUMNS,
  per_seed_curves,
  read_corrections,
  read_csv,
  read_provenance,
  study_dirs,
  task_dirs,
  write_csvs,
)
from experiments.results.merge import merge_studies
from experiments.results.report import (
  provenance_line,
  provenance_lines,
  write_collection_report,
  write_report,
)
from experiments.results.stats import mean_ci, scores_by_method, smoothing_window, welch_p_value

__all__ = [
  "COLLECTION_FIGURE_FILES",
  "EPISODE_COLUMNS",
  "METHOD_COLORS",
  "mean_ci",
  "merge_studies",
  "per_seed_curves",
  "provenance_line",
  "provenance_lines",
  "read_corrections",
  "read_csv",
  "read_provenance",
  "scores_by_method",
  "smoothing_window",
  "study_dirs",
  "task_dirs",
  "welch_p_value",
  "write_collection_figures",
  "write_collection_report",
  "write_comparison_figure",
  "write_csvs",
  "write_figures",
  "write_report",
  "write_results",
]


def write_results(
  out_dir: Path,
  config: StudyConfig,
  log: np.ndarray,
  episodes: np.ndarray,
  test_returns: np.ndarray,
) -> None:
  """Writes episodes.csv and scores.csv from the final carry, then summary and figures."""
  write_csvs(out_dir, config, log, episodes, test_returns)
  write_report(out_dir)
  write_figures(out_dir)
