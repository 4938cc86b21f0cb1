"""Results' provenance (PROVENANCE.md corrections, earlier runs, the machine), the merge of
parts on disjoint methods, and the audit of the numbers the reports round: CSVs only."""

import csv
import json

import numpy as np
import pytest
from scipy import stats

from experiments import __main__ as cli
from experiments import results
from experiments.config import LOG_FIELDS
from experiments.results.audit import audit
from experiments.results.stats import holm

SOURCE = {"git_commit": "a" * 40, "git_dirty": False}
VERSIONS = {"tsoft_jax": "0.4.1"}


def fake_part(path, methods, first_seed, seeds, task="ant", offset=0.0, divergence=None):
  """A finished study folder: config.json, scores.csv and episodes.csv (3 episodes each)."""
  path.mkdir(parents=True)
  study = {"task": {"task": task}, "methods": methods, "seeds": seeds, "first_seed": first_seed}
  config = {"study": study, "source": SOURCE, "versions": VERSIONS}
  (path / "config.json").write_text(json.dumps(config))
  rng = np.random.default_rng(first_seed)
  with open(path / "scores.csv", "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(["task", "method", "seed", "test_median", "test_returns"])
    for m in methods:
      for s in range(first_seed, first_seed + seeds):
        writer.writerow([task, m, s, 10 * s + offset, f"{10 * s + offset}"])
  with open(path / "episodes.csv", "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(results.EPISODE_COLUMNS)
    for m in methods:
      for s in range(first_seed, first_seed + seeds):
        for e in range(3):
          row = {n: round(float(rng.uniform(0.4, 0.6)), 4) for n in LOG_FIELDS}
          row["return"], row["length"] = 100 * s + e, 10
          if divergence is not None:
            row["divergence"] = divergence[m] * (1 + 0.1 * s)
          writer.writerow([task, m, s, e, *(row[n] for n in LOG_FIELDS)])


def test_corrections_and_earlier_runs_are_printed_by_both_reports(tmp_path):
  study = tmp_path / "ant"
  fake_part(study, ["none", "t-soft"], 0, 2)
  written = json.loads((study / "config.json").read_text())
  written["machine"] = {"cpu": "AMD EPYC", "cores": 2}
  written["started"] = "2026-12-19T20:00:00+00:00"
  written["earlier_runs"] = [{"source": {"git_commit": "b" * 40, "git_dirty": True}}]
  (study / "config.json").write_text(json.dumps(written))
  (study / "PROVENANCE.md").write_text(
    "# Provenance\n\nSome prose that is not a correction.\n\n"
    "- It ran on the AMD EPYC VM,\n  not the Intel Xeon.\n- tsoft_jax was 0.2.0.\n"
  )
  (tmp_path / "PROVENANCE.md").write_text("- The folder's own note.\n")
  assert results.read_corrections(study) == [
    "It ran on the AMD EPYC VM, not the Intel Xeon.",
    "tsoft_jax was 0.2.0.",
  ]
  code = (
    f"Code: commit {'a' * 40} (no uncommitted changes), tsoft_jax 0.4.1, on AMD EPYC, started"
    f" 2026-12-19T20:00:00+00:00; earlier chunks: commit {'b' * 40} (with uncommitted"
    " changes), tsoft_jax None."
  )
  assert results.provenance_line(study) == code
  assert cli.main(["report", str(study)]) == 0
  summary = (study / "summary.md").read_text()
  assert code in summary
  assert "- Correction (PROVENANCE.md): It ran on the AMD EPYC VM, not the Intel Xeon.\n" in summary
  assert "- Correction (PROVENANCE.md): tsoft_jax was 0.2.0.\n" in summary
  assert "prose" not in summary
  assert cli.main(["report", str(tmp_path)]) == 0
  combined = (tmp_path / "summary.md").read_text()
  assert combined.index("The folder's own note") < combined.index("## ant")
  assert "tsoft_jax was 0.2.0." in combined[combined.index("## ant") :]


def _with_study(path, **fields):
  written = json.loads((path / "config.json").read_text())
  written["study"].update(fields)
  (path / "config.json").write_text(json.dumps(written))


def test_parts_on_disjoint_methods_merge_and_carry_their_corrections(tmp_path):
  # hard and t-soft on seeds 0-1 and 2, none on seeds 0-2: one study of 3 methods x 3 seeds.
  fake_part(tmp_path / "first", ["hard", "t-soft"], 0, 2)
  fake_part(tmp_path / "second", ["hard", "t-soft"], 2, 1)
  fake_part(tmp_path / "none", ["none"], 0, 3, offset=0.5)
  # Parts written by two versions of the code, one rule: experiments 0.4 kept it in the
  # agent's fields, today's in the study's target_rule. They merge; another rule does not.
  _with_study(tmp_path / "first", agent={"target_eps": 0.0, "target_warm_start": True})
  _with_study(tmp_path / "second", target_rule="paper")
  _with_study(tmp_path / "none", target_rule="paper")
  (tmp_path / "none" / "PROVENANCE.md").write_text("- Ran later, on another machine.\n")
  (tmp_path / "none" / "leaf_stats.md").write_text("stats")
  (tmp_path / "first" / "policies.md").write_text("policies")
  merged = tmp_path / "merged"
  parts = [str(tmp_path / name) for name in ("second", "none", "first")]
  assert cli.main(["merge", *parts, "--out", str(merged)]) == 0
  config = json.loads((merged / "config.json").read_text())
  assert config["study"]["methods"] == ["none", "hard", "t-soft"]  # the paper's order
  assert (config["study"]["first_seed"], config["study"]["seeds"]) == (0, 3)
  assert config["study"]["target_rule"] == "paper" and "target_eps" not in config["study"]["agent"]
  assert [p["seeds"] for p in config["parts"]] == [
    "none: seeds 0-2",
    "hard, t-soft: seeds 0-1",
    "hard, t-soft: seed 2",
  ]
  scores = results.read_csv(merged / "scores.csv")
  assert [(r["method"], int(r["seed"])) for r in scores] == [
    (m, s) for m in ("none", "hard", "t-soft") for s in range(3)
  ]
  assert [r["test_median"] for r in scores[:3]] == ["0.5", "10.5", "20.5"]  # as written
  episodes = results.read_csv(merged / "episodes.csv")
  assert len(episodes) == 27 and episodes[0]["method"] == "none"
  assert results.read_corrections(merged) == [
    "none: seeds 0-2 (none): Ran later, on another machine."
  ]
  assert (merged / "leaf_stats_none_seeds_0-2.md").read_text() == "stats"
  assert (merged / "policies_hard_t-soft_seeds_0-1.md").read_text() == "policies"
  summary = (merged / "summary.md").read_text()
  assert "Code, by part: none: seeds 0-2 commit" in summary
  assert "Correction (PROVENANCE.md): none: seeds 0-2 (none): Ran later" in summary
  _with_study(tmp_path / "none", target_rule="mdrl")
  assert cli.main(["merge", *parts, "--out", str(tmp_path / "again")]) == 2


@pytest.mark.parametrize(
  ("parts", "message"),
  [
    ([(["hard"], 0, 2), (["hard", "none"], 1, 2)], "overlap: both run hard seed 1"),
    ([(["hard"], 0, 2), (["none"], 0, 1)], "no part runs none seed 1"),
    ([(["hard"], 0, 1), (["hard"], 2, 1)], "no part runs seed 1"),
  ],
)
def test_merges_that_miss_or_repeat_an_agent_are_refused(tmp_path, capsys, parts, message):
  folders = []
  for i, (methods, first, seeds) in enumerate(parts):
    fake_part(tmp_path / f"p{i}", methods, first, seeds)
    folders.append(str(tmp_path / f"p{i}"))
  assert cli.main(["merge", *folders, "--out", str(tmp_path / "out")]) == 2
  assert message in capsys.readouterr().err
  assert not (tmp_path / "out").exists()


def test_audit_gives_ranks_divergence_holm_shares_and_shared_starts(tmp_path, capsys):
  divergence = {"none": 1.0, "soft": 2.0, "t-soft": 2.2}
  fake_part(tmp_path / "runs" / "ant", ["none", "soft", "t-soft"], 0, 3, divergence=divergence)
  fake_part(tmp_path / "longer" / "ant", ["soft", "t-soft"], 0, 3, divergence=divergence)
  fake_part(
    tmp_path / "runs" / "swingup", ["soft", "t-soft"], 0, 3, "swingup", divergence=divergence
  )
  text = audit([tmp_path / "runs", tmp_path / "longer" / "ant"])
  # Scores: 10 * seed (+ 0 for every method): equal means, ranked in the order written.
  assert "| none | 3 | 10.00 | ±24.84 | 1 |" in text
  assert "Smallest CI: none (of the methods with a target: soft)." in text
  # Divergence: t-soft / soft = 1.1 in every study; Holm over all 5 tests and the 3 vs soft.
  per_agent = lambda m: np.array([divergence[m] * (1 + 0.1 * s) for s in range(3)])
  p_soft = stats.ttest_ind(per_agent("t-soft"), per_agent("soft"), equal_var=False).pvalue
  p_none = stats.ttest_ind(per_agent("t-soft"), per_agent("none"), equal_var=False).pvalue
  every = holm([p_none, p_soft, p_soft, p_soft])
  assert "over the 5 tests" not in text and "over the 4 tests" in text
  assert f"| {tmp_path / 'runs' / 'ant'} | soft | 1.1000 | {p_soft:.3g} | {every[1]:.3g} |" in text
  assert f"| {holm([p_soft] * 3)[0]:.3g} |" in text
  # tau_i shares: t-soft's uniform(0.4, 0.6) draws against tau = 0.5, with counts.
  rows = results.read_csv(tmp_path / "runs" / "ant" / "episodes.csv")
  below = sum(float(r["value_rate_mean"]) < 0.5 for r in rows if r["method"] == "t-soft")
  assert f"t-soft, value target, of 9 episodes: mean < tau in {below:,} ({below / 9:.2%})" in text
  assert "soft, value" not in text.replace("t-soft, value", "")  # soft's tau_i are tau
  # The two ant studies: the same returns and lengths for their common agents.
  assert "of 6 common agents, 6 have identical returns and lengths" in text
  assert cli.main(["audit", str(tmp_path / "nothing")]) == 2
  assert "is not a folder" in capsys.readouterr().err
