"""Where each method's learning curve ranks, episode by episode: what claim (a) reads from Fig. 4.

    python -m experiments.results.curve_ranks results/2026-12-19/paper_budgets/ant

(from the checkout's root: `experiments/` runs from the checkout and is not installed.)

From the study's episodes.csv: each method's seed-mean return smoothed as the learning-curve
figure smooths it (`stats.smoothing_window`, a moving average of 1/20 of the episodes), its
value every tenth of the episodes, and the share of smoothed episodes in which each method's
curve is the lowest and the highest of all methods, over the whole run and per tenth. The
report's verdicts use test scores; this says how the curves themselves lie (the paper's
"failed learning" is read from its learning curves).
"""

import sys
from pathlib import Path

import numpy as np

from experiments.config import EPISODES_FILE
from experiments.results.files import per_seed_curves, read_csv
from experiments.results.stats import smooth, smoothing_window


def smoothed_means(rows: list[dict]) -> tuple[dict[str, np.ndarray], int]:
  """Per method, the smoothed seed-mean return over the episodes all its seeds logged, and the
  episode the first smoothed value ends on (the moving average's window less one)."""
  window = smoothing_window(rows)
  curves = per_seed_curves(rows, "return")
  length = min(len(c) for cs in curves.values() for c in cs)
  means = {m: smooth(np.mean([c[:length] for c in cs], axis=0), window) for m, cs in curves.items()}
  return means, (window - 1 if length >= window else 0)


def rank_shares(means: dict[str, np.ndarray]) -> dict[str, tuple[float, float]]:
  """Per method, the share of episodes in which its curve is the lowest, and the highest."""
  methods = list(means)
  stacked = np.stack([means[m] for m in methods])
  lowest, highest = stacked.argmin(axis=0), stacked.argmax(axis=0)
  return {
    m: (float(np.mean(lowest == i)), float(np.mean(highest == i))) for i, m in enumerate(methods)
  }


def main(study: Path) -> None:
  means, first = smoothed_means(read_csv(study / EPISODES_FILE))
  length = len(next(iter(means.values())))
  tenths = np.array_split(np.arange(length), 10)
  ends = [first + int(t[-1]) for t in tenths]
  print(f"smoothed seed-mean return at the end of each tenth, episodes {ends}:")
  for method, curve in means.items():
    print(f"  {method}: {[round(float(curve[t[-1]])) for t in tenths]}")
  per_tenth = [rank_shares({m: c[t] for m, c in means.items()}) for t in tenths]
  for method, (low, high) in rank_shares(means).items():
    print(
      f"{method}: lowest in {low:.0%} of episodes, highest in {high:.0%};"
      f" lowest per tenth {', '.join(f'{shares[method][0]:.0%}' for shares in per_tenth)}"
    )


if __name__ == "__main__":
  main(Path(sys.argv[1]))
