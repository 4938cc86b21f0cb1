"""The claims table: each verdict follows from numbers built to give it, and its p-values
are Holm's over the claim's family across tasks."""

from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from experiments import __main__ as cli
from experiments.config import LOG_FIELDS
from experiments.results import curve_ranks
from experiments.results.claims import claims, format_p
from experiments.results.stats import holm
from tests import fake_studies

REPO = Path(__file__).resolve().parents[1]
# The reproduction's claims table (docs/reproduction.md, "Verdicts"), written by `claims`.
PAPER_BUDGETS = Path("results/2026-12-19/paper_budgets")
EPISODES = 20  # a moving average of 1 episode (1/20 of the episodes)
SEEDS = 10
# DoublePendulum's hard: 6 of 10 agents at the optimum (9,000), a tight spread about it.
DP_HARD = [8990.0, 8995.0, 8998.0, 8999.0, 9001.0, 9002.0, 9003.0, 9004.0, 9005.0, 9010.0]


def write_study(path, task, scores, returns=None, divergence=None):
  """A study with known scores; learning returns by `returns(method, seed, episode)` (10 by
  default); t-soft's value target tau_i 0.48 / 0.6 / 0.4 (mean / max / min), its policy
  target's 0.49 / 0.51 / 0.49; the other methods' tau_i their tau (1 for none)."""

  def row(m_index, method, seed, episode, rng):
    rate = {"none": 1.0, "hard": 1.0}.get(method, 0.5)
    values = dict.fromkeys(LOG_FIELDS, rate)
    if method == "t-soft":
      values |= {"value_rate_mean": 0.48, "value_rate_max": 0.6, "value_rate_min": 0.4}
      values |= {"policy_rate_mean": 0.49, "policy_rate_max": 0.51, "policy_rate_min": 0.49}
    scale = (divergence or {}).get(method, 1.0)
    return values | {
      "return": 10.0 if returns is None else returns(method, seed, episode),
      "length": 10,
      "divergence": scale * (1 + 0.1 * seed),
    }

  fake_studies.write_study(path, task, scores, lambda seed: EPISODES, row)


def spread(center, width=1.0):
  return [center + width * (s - (SEEDS - 1) / 2) for s in range(SEEDS)]


@pytest.fixture(scope="module")
def table(tmp_path_factory):
  root = tmp_path_factory.mktemp("claims")
  # DoublePendulum: none far below, t-soft significantly best with the narrowest CI; soft
  # never at the optimum.
  write_study(
    root / "double_pendulum",
    "double_pendulum",
    {"none": spread(100), "hard": DP_HARD, "soft": spread(500), "t-soft": spread(9500, 0.5)},
    divergence={"soft": 1.0, "hard": 1.0, "t-soft": 1.5},
  )

  # Ant: hard rises to 200 and falls back to 100; the others stay at 100; none not lowest,
  # significantly above t-soft, with the narrowest CI (t-soft's the narrowest of the rest).
  def ant_returns(method, seed, episode):
    return 200.0 if method == "hard" and episode == 10 else 100.0 + seed

  write_study(
    root / "ant",
    "ant",
    {
      "none": spread(1000, 0.5),
      "hard": spread(900),
      "soft": spread(950),
      "t-soft": spread(990, 0.8),
    },
    returns=ant_returns,
    divergence={"soft": 1.1, "hard": 1.0, "t-soft": 1.0},
  )
  # Swingup: none lowest by a hair; hard's mean above t-soft's, not significantly.
  write_study(
    root / "swingup",
    "swingup",
    {
      "none": spread(99, 30),
      "hard": spread(102, 30),
      "soft": spread(100, 30),
      "t-soft": spread(101, 30),
    },
  )
  folders = [root / "swingup", root / "double_pendulum", root / "ant"]
  return root, folders, claims(folders)


def verdicts(text):
  return {
    line.split(" | ")[0].strip("| "): line.split(" | ")[1].rstrip(" |")
    for line in text.splitlines()
    if line.startswith("| (")
  }


def test_each_verdict_follows_from_the_numbers_built_for_it(table):
  _, _, text = table
  found = verdicts(text)
  claim_a, claim_b, claim_c, claim_d, claim_e = found.values()
  assert claim_a == "swingup: lowest, not significantly; double_pendulum: holds; ant: does not hold"
  assert claim_b == "double_pendulum, soft at the optimum: holds; ant, hard's late drop: holds"
  assert claim_c == (
    "swingup: tied, not the narrowest CI (none's); double_pendulum: significantly best, the"
    " narrowest CI; ant: worse, the narrowest CI of the methods with a target (none's is"
    " narrower)"
  )
  # t-soft's value target: 0.1 above and below tau; its policy target's 0.01: not in size.
  assert claim_d.count("value holds, in size") == 3
  assert claim_d.count("policy holds, not in size") == 3
  assert (
    "double_pendulum: against soft larger, significantly; against hard larger, significantly"
    in claim_e
  )
  assert "ant: against soft not larger; against hard not larger" in claim_e
  assert "swingup: against soft not larger; against hard not larger" in claim_e  # equal
  # Where t-soft catches up, per tenth of the 20 episodes: never on DoublePendulum (1.5x),
  # always on Ant (at most soft's and hard's in every episode).
  assert f"- double_pendulum: soft {', '.join(['0%'] * 10)}; hard {', '.join(['0%'] * 10)}" in text
  assert f"- ant: soft {', '.join(['100%'] * 10)}; hard {', '.join(['100%'] * 10)}" in text


def test_the_p_values_are_holm_over_the_claims_family_across_tasks(table):
  _, _, text = table
  none = np.array(spread(99, 30))
  others = [np.array(spread(c, 30)) for c in (102, 100, 101)]
  swingup = [stats.ttest_ind(none, o, equal_var=False).pvalue for o in others]
  dp_none = np.array(spread(100))
  dp_others = [np.array(DP_HARD), np.array(spread(500)), np.array(spread(9500, 0.5))]
  dp = [stats.ttest_ind(dp_none, o, equal_var=False).pvalue for o in dp_others]
  ant_none = np.array(spread(1000, 0.5))
  ant_others = [np.array(spread(900)), np.array(spread(950)), np.array(spread(990, 0.8))]
  ant = [stats.ttest_ind(ant_none, o, equal_var=False).pvalue for o in ant_others]
  adjusted = holm([*swingup, *dp, *ant])
  assert f"hard {format_p(swingup[0])} ({format_p(adjusted[0])})" in text
  assert f"soft {format_p(ant[1])} ({format_p(adjusted[7])})" in text
  # Claim (b)'s Fisher tests: soft 0 of 10 at the optimum against hard's 6 and t-soft's 10.
  p_hard = stats.fisher_exact([[0, 10], [6, 4]]).pvalue
  p_tsoft = stats.fisher_exact([[0, 10], [10, 0]]).pvalue
  assert "hard 6 of 10, soft 0 of 10, t-soft 10 of 10" in text
  holm_hard = max(holm([p_hard, p_tsoft]))
  assert f"Fisher soft against hard p = {format_p(p_hard)} (Holm {format_p(holm_hard)})" in text


def test_the_cli_writes_the_table_and_refuses_two_studies_of_one_task(table, tmp_path, capsys):
  root, folders, text = table
  out = tmp_path / "claims.md"
  assert cli.main(["claims", *map(str, folders), "--out", str(out)]) == 0
  assert out.read_text() == text
  assert cli.main(["claims", str(folders[0]), str(folders[0])]) == 2
  assert "one study per task" in capsys.readouterr().err
  assert cli.main(["claims", str(root / "nothing")]) == 2
  assert "is not a folder" in capsys.readouterr().err
  # A folder of studies gives the same table as its studies named one by one.
  (root / "studies.txt").write_text("swingup\ndouble_pendulum\nant\n")
  assert claims([root]) == text


def test_a_task_without_none_says_so(tmp_path):
  write_study(tmp_path / "ant", "ant", {"hard": spread(1), "soft": spread(2), "t-soft": spread(3)})
  text = claims([tmp_path / "ant"])
  found = verdicts(text)
  assert found["(a) Without a target network (`none`) learning often fails"] == "ant: not run"
  # t-soft's mean is the highest, one point above soft's with a spread of 3: not significant.
  claim_c = found["(c) t-soft: the best test score, with a remarkably smaller variance"]
  assert claim_c.startswith("ant: highest mean, not significantly, ")


def test_the_committed_claims_table_is_what_claims_writes_from_the_committed_studies(monkeypatch):
  # The docs quote this file: it must be the command's output on the committed studies, not
  # a hand-edited table. Rewrite it with `python -m experiments claims PAPER_BUDGETS --out
  # PAPER_BUDGETS/claims.md` from the repository root.
  monkeypatch.chdir(REPO)
  assert claims([PAPER_BUDGETS]) == (PAPER_BUDGETS / "claims.md").read_text()


def test_the_docs_verdicts_table_has_the_committed_claims_rows_word_for_word():
  rows = [
    line
    for line in (REPO / PAPER_BUDGETS / "claims.md").read_text().splitlines()
    if line.startswith("| (")
  ]
  docs = (REPO / "docs" / "reproduction.md").read_text().splitlines()
  assert len(rows) == 5
  assert [row for row in rows if row not in docs] == []


def test_curve_ranks_find_the_lowest_curve_episode_by_episode_after_smoothing(capsys, tmp_path):
  # 40 episodes (a moving average of 2): `none` flat at 0; hard climbs through it near episode
  # 20 (below before, above after; no ties); soft flat at 5, the highest until hard passes it.
  def returns(method, seed, episode):
    return {"none": 0.0, "hard": episode - 20.25 + seed % 2, "soft": 5.0}[method]

  rows = [
    {"method": m, "seed": s, "episode": e, "return": returns(m, s, e)}
    for m in ("none", "hard", "soft")
    for s in range(2)
    for e in range(40)
  ]
  means, first = curve_ranks.smoothed_means(rows)
  assert first == 1 and {len(c) for c in means.values()} == {39}
  np.testing.assert_allclose(means["hard"], np.arange(39) - 19.25)  # episode e = index + 1
  shares = curve_ranks.rank_shares(means)
  # hard's smoothed curve is below 0 for its first 20 values and above 5 for its last 14.
  assert shares["hard"] == pytest.approx((20 / 39, 14 / 39))
  assert shares["none"] == pytest.approx((19 / 39, 0.0))
  assert shares["soft"] == pytest.approx((0.0, 25 / 39))
