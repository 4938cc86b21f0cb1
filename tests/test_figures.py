"""The figures draw what the CSVs hold: lines, bands and bars read back from matplotlib."""

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import PathCollection

from experiments import results
from experiments.config import FIGURE_FILES, LOG_FIELDS
from experiments.results.figures import collection_figures, study_figures
from experiments.results.stats import mean_ci, mean_ci_along
from tests import fake_studies

SCORES = {"none": [0.0, 1.0, 2.0], "soft": [5.0, 6.0, 7.5], "t-soft": [8.0, 9.0, 9.5]}
EPISODES = 40  # a moving average of 2 episodes (1/20 of the episodes)


def write_study(path, task, scores=SCORES):
  """A study whose curves are known: return = 10 * seed + episode; divergence by method;
  t-soft's tau_i about 0.5, soft's 0.5, none's 1 (a copy)."""

  def row(m_index, method, seed, episode, rng):
    rate = {"none": 1.0, "soft": 0.5}.get(method)
    values = {n: rate if rate is not None else rng.uniform(0.4, 0.6) for n in LOG_FIELDS}
    return values | {
      "return": 10 * seed + episode,
      "length": 10,
      "divergence": (m_index + 1) * 1e-6,
    }

  fake_studies.write_study(path, task, scores, lambda seed: EPISODES, row)


def curves(path, column):
  return results.per_seed_curves(results.read_csv(path / "episodes.csv"), column)


def lines_by_label(ax):
  return {line.get_label(): line for line in ax.get_lines() if not line.get_label().startswith("_")}


@pytest.fixture
def study(tmp_path):
  write_study(tmp_path / "ant", "ant")
  return tmp_path / "ant"


def test_a_studys_figures_draw_its_curves_bars_and_rates(study):
  figures = study_figures(study)
  assert list(figures) == list(FIGURE_FILES)
  # Learning curves: one line per method, the seed mean of the 2-episode moving average, and
  # a band around it (seeds 0, 1, 2: return 10 * seed + e, smoothed to e + 0.5 + 10).
  ax = figures["learning_curves.png"].axes[0]
  lines = lines_by_label(ax)
  assert set(lines) == set(SCORES)
  x, y = lines["soft"].get_data()
  np.testing.assert_allclose(x, np.arange(1, EPISODES))
  np.testing.assert_allclose(y, np.arange(EPISODES - 1) + 0.5 + 10.0)
  assert len(ax.collections) == len(SCORES)  # one 95% band per method
  band = ax.collections[0].get_paths()[0].vertices[:, 1]
  _, half = mean_ci([0.0, 10.0, 20.0])
  assert band.max() == pytest.approx(EPISODES - 2 + 0.5 + 10.0 + half)
  # Scores: a bar per method at its mean normalised score, a dot per agent.
  ax = figures["scores.png"].axes[0]
  heights = [bar.get_height() for bar in ax.patches]
  _, _, normalised = results.scores_by_method(study)
  np.testing.assert_allclose(heights, [normalised[m].mean() for m in SCORES])
  dots = [c for c in ax.collections if isinstance(c, PathCollection)]
  assert sum(len(c.get_offsets()) for c in dots) == 9
  # tau_i: six panels; none copies (tau_i = 1) and is left out and named in the title.
  fig = figures["tau.png"]
  assert len(fig.axes) == 6 and "none: tau_i = 1, not drawn" in fig._suptitle.get_text()
  for ax in fig.axes:
    assert set(lines_by_label(ax)) <= {"soft", "t-soft"}
  soft = lines_by_label(fig.axes[0])["soft"].get_ydata()
  np.testing.assert_allclose(soft, 0.5)
  t_max = lines_by_label(fig.axes[1])["t-soft"].get_ydata()  # value target's max
  drawn = np.mean([c for c in curves(study, "value_rate_max")["t-soft"]], axis=0)
  np.testing.assert_allclose(t_max, drawn, rtol=1e-5)
  # Divergence: each method's constant level.
  lines = lines_by_label(figures["divergence.png"].axes[0])
  for i, method in enumerate(SCORES):
    np.testing.assert_allclose(lines[method].get_ydata(), (i + 1) * 1e-6, rtol=1e-5)
  for fig in figures.values():
    plt.close(fig)


def test_the_collection_figures_draw_every_task_study(tmp_path, study):
  write_study(tmp_path / "swingup", "swingup", {"soft": [1.0, 2.0], "t-soft": [3.0, 5.0]})
  write_study(tmp_path / "swingup_ablation", "swingup")  # not named after a task: not drawn
  figures = collection_figures(tmp_path)
  # Fig. 4: a panel per task study, in the paper's order, a line per method each.
  axes = figures["fig4_learning_curves.png"].axes
  assert [ax.get_title().split(" ")[0] for ax in axes] == ["swingup", "ant"]
  assert set(lines_by_label(axes[0])) == {"soft", "t-soft"}
  assert set(lines_by_label(axes[1])) == set(SCORES)
  # Fig. 5: a bar per (method, task) with the normalised mean, the methods in order of
  # appearance (soft, t-soft, none); swingup has no none (NaN).
  ax = figures["fig5_scores.png"].axes[0]
  assert [t.get_text() for t in ax.get_xticklabels()] == ["swingup", "ant"]
  heights = np.array([bar.get_height() for bar in ax.patches]).reshape(3, 2)  # method x task
  assert np.isnan(heights[2, 0]) and not np.isnan(heights[:2]).any()
  np.testing.assert_allclose(heights[1], [(0.5 + 1.0) / 2, (8.0 + 9.0 + 9.5) / 3 / 9.5])
  # Fig. 6: mean / max / min rows x a column per task; soft and t-soft, value and policy,
  # and tau's line.
  axes = np.asarray(figures["fig6_tau.png"].axes).reshape(3, 2)
  assert set(lines_by_label(axes[0, 1])) == {f"{m}, {n}" for m in ("soft", "t-soft")
                                            for n in ("value", "policy")}  # fmt: skip
  assert any(np.allclose(line.get_ydata(), 0.5) for line in axes[2, 1].get_lines())
  # Fig. 7: the divergence levels, per method.
  lines = lines_by_label(figures["fig7_divergence.png"].axes[1])
  np.testing.assert_allclose(lines["t-soft"].get_ydata(), 3e-6, rtol=1e-5)
  for fig in figures.values():
    plt.close(fig)


def test_the_bands_are_the_cis_of_mean_ci():
  stack = np.array([[0.0, 1.0, 4.0], [2.0, 3.0, 4.0], [4.0, 8.0, 4.0]])
  mean, half = mean_ci_along(stack)
  for k in range(3):
    assert (mean[k], half[k]) == pytest.approx(mean_ci(stack[:, k]))
  mean, half = mean_ci_along(stack[:1])
  assert np.isnan(half).all() and np.isnan(mean_ci([1.0])[1])
