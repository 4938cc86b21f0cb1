"""The statistics of the reports and figures: CIs, Welch's test, normalised scores."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments.config import SCORES_FILE
from experiments.results.files import read_csv


def mean_ci(values) -> tuple[float, float]:
  """Mean and the half-width of its 95% CI (Student-t over the values)."""
  from scipy import stats

  values = np.asarray(values, float)
  n = len(values)
  if n < 2:
    return float(values.mean()), float("nan")
  half = stats.t.ppf(0.975, n - 1) * values.std(ddof=1) / math.sqrt(n)
  return float(values.mean()), float(half)


def mean_ci_along(stack: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
  """`mean_ci` of every column of `stack` at once: the means along `axis` and the
  half-widths of their 95% CIs (NaN with a single sample), as the learning curves' bands."""
  from scipy import stats

  stack = np.asarray(stack, float)
  n = stack.shape[axis]
  mean = stack.mean(axis)
  if n < 2:
    return mean, np.full_like(mean, np.nan)
  half = stats.t.ppf(0.975, n - 1) * stack.std(axis, ddof=1) / math.sqrt(n)
  return mean, half


def welch_p_value(a, b) -> float:
  """Two-sided p-value of Welch's t-test that two sets of scores have the same mean."""
  from scipy import stats

  a, b = np.asarray(a, float), np.asarray(b, float)
  if len(a) < 2 or len(b) < 2 or (a.std() == 0 and b.std() == 0):
    return float("nan")
  return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def welch_ci(a, b) -> tuple[float, float]:
  """mean(a) - mean(b) and the half-width of its 95% CI (Welch-Satterthwaite degrees of
  freedom: the interval that goes with `welch_p_value`); NaN half-width when undefined."""
  from scipy import stats

  a, b = np.asarray(a, float), np.asarray(b, float)
  diff = float(a.mean() - b.mean())
  if len(a) < 2 or len(b) < 2:
    return diff, float("nan")
  va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
  if va + vb == 0:
    return diff, float("nan")
  dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
  return diff, float(stats.t.ppf(0.975, dof) * math.sqrt(va + vb))


def holm(p_values: list[float]) -> list[float]:
  """Holm's step-down adjustment of p-values for multiple comparisons (NaN stays NaN and is
  not counted among the tests)."""
  finite = sorted((p, i) for i, p in enumerate(p_values) if not math.isnan(p))
  adjusted, running = [math.nan] * len(p_values), 0.0
  for rank, (p, i) in enumerate(finite):
    running = max(running, min(1.0, (len(finite) - rank) * p))
    adjusted[i] = running
  return adjusted


def scores_by_method(out_dir: Path) -> tuple[str, dict[str, np.ndarray], dict[str, np.ndarray]]:
  """Test scores per method, raw and normalised per task by the min and max over agents."""
  rows = read_csv(Path(out_dir) / SCORES_FILE)
  task = rows[0]["task"]
  raw = defaultdict(list)
  for row in rows:
    raw[row["method"]].append(float(row["test_median"]))
  every = np.concatenate([np.asarray(v) for v in raw.values()])
  low, high = every.min(), every.max()
  span = high - low if high > low else 1.0
  raw = {m: np.asarray(v) for m, v in raw.items()}
  normalised = {m: (v - low) / span for m, v in raw.items()}
  return task, raw, normalised


def smoothing_window(rows: list[dict]) -> int:
  """A moving-average window for the learning curves: 1/20 of the episodes, at least 1."""
  episodes = max((int(r["episode"]) for r in rows), default=0) + 1
  return max(1, episodes // 20)


def smooth(curve: np.ndarray, window: int) -> np.ndarray:
  """The moving average of `curve` over `window` episodes (the curve itself for 1)."""
  if window <= 1 or len(curve) < window:
    return curve
  return np.convolve(curve, np.ones(window) / window, mode="valid")
