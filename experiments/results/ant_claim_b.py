"""The numbers of claim (b) on Ant that `python -m experiments report` does not print.

    python -m experiments.results.ant_claim_b results/2026-12-16/paper_budgets/ant

(from the checkout's root: `experiments/` runs from the checkout and is not installed.)

From the study's episodes.csv: each agent's drop from the peak of its learning curve
(`experiments.results.report.late_learning`, as the report's late-learning table), the pairwise
Welch and Mann-Whitney tests of the drops, the seed-mean return per 150-episode window, the
per-agent divergence tested against t-soft's, and the learning steps per agent.
"""

import sys
from itertools import combinations
from pathlib import Path

import numpy as np
from scipy import stats

from experiments.config import EPISODES_FILE
from experiments.results.files import per_seed_curves, read_csv
from experiments.results.report import late_learning
from experiments.results.stats import welch_p_value

WINDOW = 150  # episodes: a tenth of the paper's 1,500


def main(study: Path) -> None:
  rows = read_csv(study / EPISODES_FILE)
  drops = {}
  for method, agents in late_learning(rows).items():
    peak, at, final = agents.T
    drops[method] = peak - final
    print(f"{method}: drops {np.round(drops[method]).astype(int).tolist()}")
    print(f"  peaks at {at.astype(int).tolist()}, {int(np.sum(drops[method] > 400))} drops > 400")
  for a, b in combinations(drops, 2):
    print(
      f"drop {a} vs {b}: Welch p = {welch_p_value(drops[a], drops[b]):.3g},"
      f" Mann-Whitney p = {stats.mannwhitneyu(drops[a], drops[b]).pvalue:.3g}"
    )
  print(f"seed-mean return per {WINDOW}-episode window:")
  for method, curves in per_seed_curves(rows, "return").items():
    length = min(len(c) for c in curves)
    mean = np.mean([c[:length] for c in curves], axis=0)
    print(
      f"  {method}: {[round(float(mean[k : k + WINDOW].mean())) for k in range(0, length, WINDOW)]}"
    )
  divergence = {
    m: np.array([c.mean() for c in cs]) for m, cs in per_seed_curves(rows, "divergence").items()
  }
  for method in (m for m in divergence if m != "t-soft"):
    p = welch_p_value(divergence["t-soft"], divergence[method])
    ratio = divergence["t-soft"].mean() / divergence[method].mean()
    print(f"divergence t-soft / {method}: {ratio:.3f}, Welch p = {p:.3g}")
  steps = np.array([c.sum() for cs in per_seed_curves(rows, "length").values() for c in cs])
  print(f"steps per agent: mean {steps.mean():,.0f}, range {steps.min():,.0f}-{steps.max():,.0f}")


if __name__ == "__main__":
  main(Path(sys.argv[1]))
