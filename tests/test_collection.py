"""A folder of studies: the combined summary and the paper's Figs. 4-7, from CSVs alone."""

import csv
import json
from collections import defaultdict

import numpy as np
import pytest
from scipy import stats

from experiments import __main__ as cli
from experiments import results
from experiments.config import LOG_FIELDS
from tests.fake_studies import write_study

SCORES = {"none": [0.0, 1.0, 2.0], "soft": [5.0, 6.0, 7.5], "t-soft": [8.0, 9.0, 9.5]}


def fake_study(path, task, scores=SCORES, episodes=6, length=10):
  """Agents log different numbers of episodes (seed k: episodes - k), tau_i and the rest
  uniform in (0.4, 0.6), every episode `length` steps."""

  def row(m_index, method, seed, episode, rng):
    return {**{name: rng.uniform(0.4, 0.6) for name in LOG_FIELDS}, "length": length}

  write_study(path, task, scores, lambda seed: episodes - seed, row)


def ant_text(text):
  return text[text.index("## ant") : text.index("## swingup_ablation")]


def test_combined_summary_gives_each_study_its_scores_and_welch_p_values(tmp_path):
  fake_study(tmp_path / "ant", "ant")
  (tmp_path / "ant" / "config.json").write_text(
    json.dumps(
      {"source": {"git_commit": "abc123", "git_dirty": False}, "versions": {"tsoft_jax": "0.3.0"}}
    )
  )
  fake_study(tmp_path / "swingup", "swingup")
  fake_study(tmp_path / "swingup_ablation", "swingup", {"none": [1.0, 2.0], "t-soft": [1.0, 2.0]})
  assert [p.name for p in results.study_dirs(tmp_path)] == ["swingup", "ant", "swingup_ablation"]
  assert [p.name for p in results.task_dirs(tmp_path)] == ["swingup", "ant"]
  assert cli.main(["report", str(tmp_path)]) == 0
  text = (tmp_path / "summary.md").read_text()
  assert text.index("## swingup\n") < text.index("## ant\n") < text.index("## swingup_ablation")
  p = stats.ttest_ind(SCORES["soft"], SCORES["t-soft"], equal_var=False).pvalue
  mean, half = results.mean_ci(SCORES["soft"])
  row = f"| soft | 3 | {mean:.2f} | ±{half:.2f} | {(mean - 0.0) / 9.5:.3f} |"
  assert row in text and f"| {p:.3g} |" in text
  # Identical scores: no difference at all, p = 1 (not a division by zero). The whole row:
  # mean 1.5, normalised (1, 2) -> (0, 1), one seed below 0.5.
  _, half = results.mean_ci([1.0, 2.0])
  _, n_half = results.mean_ci([0.0, 1.0])
  ablation = text[text.index("## swingup_ablation") :]
  # Successes: no score reaches swingup's threshold (500); p = 1 stays 1 after Holm.
  assert f"| none | 2 | 1.50 | ±{half:.2f} | 0.500 | ±{n_half:.3f} | 1 | 0 | 1 | 1 |" in ablation
  # Holm over the folder's comparisons with t-soft: 2 (ant) + 2 (swingup) + 1 (ablation);
  # the smallest p (none's, twice) is multiplied by 5.
  assert "over all 5 comparisons" in text
  p_none = stats.ttest_ind(SCORES["none"], SCORES["t-soft"], equal_var=False).pvalue
  assert f"| {p_none:.3g} | {5 * p_none:.3g} |" in text
  # Provenance: what each study's config.json recorded, or that it recorded none.
  assert "Code: commit abc123 (no uncommitted changes), tsoft_jax 0.3.0." in ant_text(text)
  assert "Code: not recorded (no config.json)." in ablation
  assert "5 logged episodes, 50 steps in them" in text  # (6 + 5 + 4) / 3 episodes of 10 steps
  # tau_i only for the blending methods; the divergence against t-soft's, agent by agent.
  assert "| t-soft | 0.5 | policy |" in text and "| soft | 0.5 | value |" in text
  assert "| none | 1 |" not in text
  rows = results.read_csv(tmp_path / "ant" / "episodes.csv")
  per_agent = defaultdict(list)
  for r in rows:
    per_agent[r["method"], r["seed"]].append(float(r["divergence"]))
  mean = {m: np.mean([np.mean(v) for (k, _), v in per_agent.items() if k == m]) for m in SCORES}
  ant = ant_text(text)
  assert f"| soft | {mean['soft']:.4g} |" in ant
  assert f"| {mean['t-soft'] / mean['soft']:.3f} |" in ant
  for name in results.COLLECTION_FIGURE_FILES:
    data = (tmp_path / name).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name


def test_plot_draws_the_figures_of_a_folder_of_studies(tmp_path, capsys):
  fake_study(tmp_path / "double_pendulum", "double_pendulum")
  assert cli.main(["plot", str(tmp_path)]) == 0
  printed = capsys.readouterr().out
  assert "fig5_scores.png" in printed and not (tmp_path / "summary.md").exists()


def test_welch_p_value_edge_cases():
  assert np.isnan(results.welch_p_value([1.0], [2.0, 3.0]))
  assert np.isnan(results.welch_p_value([1.0, 1.0], [1.0, 1.0]))
  assert results.welch_p_value([0.0, 0.1, 0.2], [10.0, 10.1, 10.3]) < 1e-3


def test_a_folder_without_studies_is_an_error(tmp_path, capsys):
  (tmp_path / "empty").mkdir()
  assert cli.main(["report", str(tmp_path)]) == 2
  assert "no finished study" in capsys.readouterr().err
  with pytest.raises(ValueError, match="no finished study named after its task"):
    fake_study(tmp_path / "other", "swingup")
    results.write_collection_figures(tmp_path)


def test_late_learning_table_measures_the_drop_from_each_agents_peak():
  # hard rises to 10 by episode 20 and falls back to 0 (it overfits late); t-soft rises and
  # holds. 40 episodes: a moving average of 2 episodes, the last 4 episodes are the final 10%.
  rise = list(np.linspace(0.0, 10.0, 21))
  curves = {
    "hard": rise + list(np.linspace(10.0, 0.0, 21))[1:],
    "t-soft": rise + [10.0] * 19,
  }
  rows = [
    {"method": m, "seed": str(s), "episode": str(e), "return": str(v + s)}
    for m, curve in curves.items()
    for s in range(3)
    for e, v in enumerate(curve)
  ]
  from experiments.results.report import _late_table

  text = "\n".join(_late_table(rows, "t-soft"))
  assert "moving average of 2" in text
  hard = next(line for line in text.splitlines() if line.startswith("| hard |"))
  cells = [c.strip() for c in hard.strip("|").split("|")]
  # Peak: the window (9.5, 10) ends at episode 20 for seed 0: mean 9.75 + seed (mean 1).
  assert float(cells[1]) == pytest.approx(10.75) and cells[3] == "20"
  # Final: the mean of the last 4 episodes (1.5, 1, 0.5, 0) + seed; the drop is the same per seed.
  assert float(cells[4]) == pytest.approx(1.75) and float(cells[6]) == pytest.approx(9.0)
  tsoft = next(line for line in text.splitlines() if line.startswith("| t-soft |"))
  t_cells = [c.strip() for c in tsoft.strip("|").split("|")]
  assert float(t_cells[6]) == pytest.approx(0.0) and t_cells[-2:] == ["", ""]  # not itself
  # The finals differ (0.75 + seed against 10 + seed): Welch's test of them.
  assert float(cells[8]) == pytest.approx(
    stats.ttest_ind([0.75, 1.75, 2.75], [10.0, 11.0, 12.0], equal_var=False).pvalue, rel=1e-2
  )
  # Equal drops in every seed (std 0 for both methods): p is NaN and left blank, never 'nan'.
  assert cells[9] == "" and "nan" not in text


def test_the_agents_at_double_pendulums_optimum_are_counted_in_test_and_learning(tmp_path):
  scores = {
    "hard": [9359.0, 9358.0, 700.0],
    "soft": [900.0, 800.0, 700.0],
    "t-soft": [9359.0, 1.0, 2.0],
  }
  fake_study(tmp_path / "double_pendulum", "double_pendulum", scores)
  path = tmp_path / "double_pendulum" / "episodes.csv"
  rows = results.read_csv(path)
  for r in rows:  # soft's seed 1 balances in its learning episodes 2 and 4 (the first is 2)
    if (r["method"], r["seed"], r["episode"]) in {("soft", "1", "2"), ("soft", "1", "4")}:
      r["return"] = "9360"
  with open(path, "w", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=results.EPISODE_COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
  assert cli.main(["report", str(tmp_path)]) == 0
  text = (tmp_path / "summary.md").read_text()
  assert "At the optimum (return ≥ 9000)" in text
  p_hard = stats.fisher_exact([[2, 1], [1, 2]]).pvalue
  assert f"| hard | 3 | 2 | 0 |  | {p_hard:.3g} |" in text
  assert "| soft | 3 | 0 | 1 | 2 |" in text and "| t-soft | 3 | 1 | 0 |  |  |" in text
  # Tasks without a known optimum get no such table.
  fake_study(tmp_path / "ant", "ant")
  assert cli.main(["report", str(tmp_path)]) == 0
  assert (tmp_path / "summary.md").read_text().count("At the optimum") == 1


def test_compare_draws_two_folders_side_by_side_on_the_tasks_they_share(tmp_path, capsys):
  fake_study(tmp_path / "a" / "swingup", "swingup")
  fake_study(tmp_path / "a" / "ant", "ant")
  fake_study(tmp_path / "b" / "ant", "ant")
  out = tmp_path / "compare.png"
  argv = ["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]
  assert cli.main([*argv, "--labels", "code's eps", "paper's rule"]) == 0
  data = out.read_bytes()
  assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
  # What it draws: the task both folders share; t-soft's tau_i mean, max and min of each
  # folder, each line in the legend and the min dotted; soft's and t-soft's divergence.
  import matplotlib.pyplot as plt

  from experiments.results.figures import comparison_figure

  fig = comparison_figure([tmp_path / "a", tmp_path / "b"], ["code's eps", "paper's rule"])
  axes = np.asarray(fig.axes).reshape(3, -1)
  assert axes.shape[1] == 1 and axes[0, 0].get_title() == "ant: test score"
  tau_lines = {line.get_label(): line for line in axes[1, 0].get_lines()}
  assert set(tau_lines) == {f"{r}: t-soft {s}" for r in ("code's eps", "paper's rule")
                            for s in ("mean", "max", "min")}  # fmt: skip
  legend = {t.get_text() for t in axes[1, 0].get_legend().get_texts()}
  assert legend == set(tau_lines)
  assert tau_lines["paper's rule: t-soft min"].get_linestyle() == ":"
  rows = results.read_csv(tmp_path / "b" / "ant" / "episodes.csv")
  mins = [float(r["value_rate_min"]) for r in rows if r["method"] == "t-soft"]
  drawn = tau_lines["paper's rule: t-soft min"].get_ydata()
  assert min(mins) <= drawn.min() and drawn.max() <= max(mins)
  divergence = {line.get_label() for line in axes[2, 0].get_lines()}
  assert divergence == {f"{r}: {m}" for r in ("code's eps", "paper's rule")
                        for m in ("soft", "t-soft")}  # fmt: skip
  plt.close(fig)
  # One label per folder; folders with no task in common: a clear error, no traceback.
  assert cli.main([*argv, "--labels", "only one"]) == 2
  assert "one label each" in capsys.readouterr().err
  fake_study(tmp_path / "c" / "halfcheetah", "halfcheetah")
  argv[2] = str(tmp_path / "c")
  assert cli.main([*argv, "--labels", "a", "c"]) == 2
  assert "share no study" in capsys.readouterr().err


def test_a_studies_txt_names_the_folders_studies_a_sibling_folders_included(tmp_path, capsys):
  folder, sibling = tmp_path / "final", tmp_path / "older"
  fake_study(sibling / "swingup", "swingup")
  fake_study(folder / "ant", "ant")
  fake_study(folder / "ant_none", "ant", {"none": [0.0, 1.0, 2.0]})  # a part: not listed
  (folder / "studies.txt").write_text("# the paper's budgets\nant\n\n../older/swingup  # 150 eps\n")
  assert [p.name for p in results.study_dirs(folder)] == ["swingup", "ant"]
  assert results.study_dirs(folder)[0] == sibling / "swingup"  # normalised, not final/../
  assert cli.main(["report", str(folder)]) == 0
  text = (folder / "summary.md").read_text()
  assert "The studies, as studies.txt lists them: swingup `../older/swingup`, ant `ant`." in text
  assert "## ant_none" not in text and "over all 4 comparisons" in text
  assert (folder / "fig5_scores.png").exists()
  # A line that names no study, and two studies of one name, are refused with the line.
  (folder / "studies.txt").write_text("ant\n../older/nothing\n")
  assert cli.main(["report", str(folder)]) == 2
  assert "studies.txt, line 2: ../older/nothing is no finished study" in capsys.readouterr().err
  fake_study(sibling / "ant", "ant")
  (folder / "studies.txt").write_text("ant\n../older/ant\n")
  assert cli.main(["plot", str(folder)]) == 2
  assert "lists two studies named ant" in capsys.readouterr().err
