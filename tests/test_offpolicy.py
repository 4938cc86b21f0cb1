"""The off-policy study: the outlier model, one tiny run of the whole program, its report."""

import csv
import json
import re
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("rejax")

from experiments import offpolicy
from experiments.results import offpolicy as report
from experiments.results.stats import holm


def _rollout(env, params, steps=50):
  key = jax.random.PRNGKey(0)
  obs, state = env.reset(key, params)
  rewards, observations = [], []
  for t in range(steps):
    key_t = jax.random.fold_in(key, t)
    obs, state, reward, _, _ = env.step(key_t, state, jnp.array([0.5]), params)
    rewards.append(float(reward))
    observations.append(np.asarray(obs))
  return np.asarray(rewards), np.asarray(observations)


def test_corruption_zero_is_the_clean_task_and_one_scales_every_reward():
  import gymnax

  clean, clean_params = gymnax.make("Pendulum-v1")
  wrapped = offpolicy.CorruptedRewards(clean)
  rewards, obs = _rollout(clean, clean_params)
  same_r, same_obs = _rollout(wrapped, offpolicy.CorruptedParams(clean_params, prob=0.0))
  all_r, all_obs = _rollout(wrapped, offpolicy.CorruptedParams(clean_params, prob=1.0, scale=100))
  np.testing.assert_array_equal(same_r, rewards)
  np.testing.assert_array_equal(same_obs, obs)
  np.testing.assert_array_equal(all_obs, obs)  # the task itself is untouched
  np.testing.assert_allclose(all_r, 100 * rewards, rtol=1e-6)


def test_corruption_rate_is_the_probability():
  import gymnax

  clean, clean_params = gymnax.make("Pendulum-v1")
  wrapped = offpolicy.CorruptedRewards(clean)
  params = offpolicy.CorruptedParams(clean_params, prob=0.01, scale=100.0)
  _, state = wrapped.reset(jax.random.PRNGKey(0), params)

  def hit(key):
    _, _, r, _, _ = wrapped.step(key, state, jnp.array([0.5]), params)
    _, _, r0, _, _ = clean.step(key, state, jnp.array([0.5]), clean_params)
    return jnp.abs(r - r0) > 1e-3 * jnp.abs(r0)

  hits = jax.jit(jax.vmap(hit))(jax.random.split(jax.random.PRNGKey(1), 20000))
  assert 0.008 < float(hits.mean()) < 0.012


@pytest.mark.parametrize("model", ["sign", "cauchy", "obs-glitch"])
def test_each_outlier_model_is_the_clean_task_at_zero_and_what_it_says_at_one(model):
  """prob = 0 is the clean task exactly; at prob = 1 the sign model adds +-scale with mean
  0, the Cauchy model adds scale x standard Cauchy (median 0, quartiles +-scale), and the
  observation glitch scales the observation and leaves the reward alone."""
  import gymnax

  clean, clean_params = gymnax.make("Pendulum-v1")
  wrapped = offpolicy.CorruptedRewards(clean, model)
  _, state = clean.reset(jax.random.PRNGKey(0), clean_params)
  action = jnp.array([0.5])

  def both(key, prob):
    params = offpolicy.CorruptedParams(clean_params, prob=prob, scale=10.0)
    obs, _, reward, _, _ = wrapped.step(key, state, action, params)
    obs0, _, reward0, _, _ = clean.step(key, state, action, clean_params)
    return obs, reward, obs0, reward0

  step = jax.jit(jax.vmap(both, in_axes=(0, None)))
  keys = jax.random.split(jax.random.PRNGKey(1), 4000)
  obs, reward, obs0, reward0 = (np.asarray(x) for x in step(keys, 0.0))
  np.testing.assert_array_equal(obs, obs0)
  np.testing.assert_array_equal(reward, reward0)
  obs, reward, obs0, reward0 = (np.asarray(x) for x in step(keys, 1.0))
  added = reward - reward0
  if model == "obs-glitch":
    np.testing.assert_allclose(obs, 10.0 * obs0, rtol=1e-6)
    np.testing.assert_array_equal(reward, reward0)
    return
  np.testing.assert_array_equal(obs, obs0)
  if model == "sign":
    np.testing.assert_allclose(np.abs(added), 10.0, rtol=1e-4)
    assert abs(float(np.mean(np.sign(added)))) < 0.05
  else:
    assert abs(float(np.median(added))) < 0.5
    assert 8.5 < float(np.quantile(added, 0.75)) < 11.5


@pytest.mark.parametrize(
  ("change", "message"),
  [
    ({"agent": "ppo"}, "unknown agent 'ppo'; valid: sac, td3, dqn"),
    (
      {"agent": "dqn"},
      "dqn does not run pendulum (its actions are continuous); valid tasks for"
      " dqn: cartpole_v1, acrobot_v1, breakout_minatar",
    ),
    (
      {"task": "cartpole_v1"},
      "sac does not run cartpole_v1 (its actions are discrete); valid"
      " tasks for sac: halfcheetah, ant, pendulum",
    ),
    ({"target_every": 0}, "target_every must be a positive integer"),
    ({"nus": ()}, "nus must be distinct values > 0 (inf: soft), got ()"),
    ({"nus": (1.0, 1.0)}, "nus must be distinct values > 0"),
    ({"nus": (float("inf"), 0.0)}, "nus must be distinct values > 0"),
    ({"task": "hopper"}, "unknown task 'hopper'; valid:"),
    ({"rule": "mine"}, "unknown rule 'mine'; valid: paper"),
    ({"steps": 0}, "steps must be a positive integer"),
    ({"seeds": 1.5}, "seeds must be a positive integer"),
    ({"first_seed": -1}, "first_seed and learning_starts must be integers >= 0"),
    ({"prob": 1.5}, "prob must be a probability in [0, 1]"),
    ({"tau": 0.0}, "tau must be in (0, 1]"),
    ({"outlier": "spike"}, "unknown outlier model 'spike'; valid: scale, sign, cauchy, obs-glitch"),
  ],
)
def test_a_study_that_cannot_run_is_refused_before_anything_is_written(change, message, tmp_path):
  study = offpolicy.ReplayStudy("sac", "pendulum", 768, 256)._replace(**change)
  with pytest.raises(ValueError, match=re.escape(message)):
    offpolicy.run(study, tmp_path / "study")
  assert not (tmp_path / "study").exists()
  offpolicy.ReplayStudy("sac", "pendulum", 768, 256).check()  # the defaults are valid


# One tiny study shape for every test here (one compiled program): 2 seeds x 4 conditions,
# 3 chunks of 256 steps, learning from step 256.
TINY = dict(steps=768, eval_every=256, seeds=2, prob=0.01, scale=100.0, tau=0.01, rule="mdrl",
            learning_starts=256)  # fmt: skip


def _tiny(out, **kw):
  return offpolicy.run(offpolicy.ReplayStudy("sac", "pendulum", **{**TINY, **kw}), out)


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
  """The tiny study run once, uninterrupted: `<tmp>/runs/sac_pendulum/evals.csv`."""
  return _tiny(tmp_path_factory.mktemp("runs") / "sac_pendulum")


def test_a_tiny_study_runs_and_reports(whole, tmp_path):
  out = tmp_path / "sac_pendulum"
  shutil.copytree(whole.parent, out)
  path = out / "evals.csv"
  # config.json records what ran: tau, the rule, learning_starts, commit, machine, timing.
  written = json.loads((out / "config.json").read_text())
  ran = written["study"]
  assert (ran["tau"], ran["rule"], ran["learning_starts"], ran["agents"]) == (0.01, "mdrl", 256, 8)
  assert set(written["source"]) == {"git_commit", "git_dirty"} and written["machine"]["cpu"]
  assert written["versions"]["rejax"] and written["rerun"].endswith(f"--out {whole.parent}")
  assert written["timing"]["agent_steps_per_s"] > 0
  rows = report.read_csv(path)
  # soft / t-soft x clean / corrupted x 2 seeds, 4 evaluations each (before, 256, 512, 768).
  assert len(rows) == 2 * 2 * 2 * 4
  assert {r["method"] for r in rows} == {"soft", "t-soft"}
  assert {float(r["corruption"]) for r in rows} == {0.0, 0.01}
  soft_rates = {float(r["rate_mean"]) for r in rows if r["method"] == "soft"}
  assert soft_rates == {0.01}  # nu = inf: tau itself (written with 6 digits)
  summary = report.write_report(tmp_path).read_text()
  # Each row's final scores: per seed the mean clean return of the last two evaluations (of
  # 4), then the mean and 95% CI over seeds, as the report prints them.
  for corruption, label in ((0.0, "clean"), (0.01, "r → 100 r at 0.01")):
    cells = []
    for method in ("soft", "t-soft"):
      per_seed = [
        np.mean([float(r["return"]) for r in rows if r["method"] == method
                 and float(r["corruption"]) == corruption and r["seed"] == str(s)
                 and int(r["eval"]) >= 2])
        for s in range(2)
      ]  # fmt: skip
      mean, half = report.mean_ci(per_seed)
      cells.append(f"{mean:.1f} ± {half:.1f}")
    assert f"| sac | pendulum | {label} | soft | t-soft | {cells[0]} | {cells[1]} |" in summary
  assert (tmp_path / "offpolicy_sac_pendulum_r_100_r_at_0_01.png").exists()
  assert "| return drop | sac | pendulum | r → 100 r at 0.01 | t-soft |" in summary
  assert "| target Q shift | sac | pendulum | r → 100 r at 0.01 | t-soft |" in summary
  # tau_i after learning starts (steps 512 and 768): t-soft's, clean, from the CSV.
  after = [r for r in rows if r["method"] == "t-soft" and float(r["corruption"]) == 0.0
           and int(r["step"]) > 256]  # fmt: skip
  mean_rate = np.mean([float(r["rate_mean"]) for r in after])
  assert f"| sac | pendulum | t-soft | clean | {mean_rate:.5f} |" in summary
  # The run's budget and methods, from config.json.
  assert "| sac_pendulum | sac | pendulum | soft, t-soft | 0.01 | 1 | 768 | 256 | 8 |" in summary
  # The heading's tau and nu come from the runs' config.json, not from the report's text.
  assert summary.startswith("# Soft vs t-soft in rejax's SAC (tau = 0.01; nu = inf, 1),")
  rows = [{"agent": "sac", "task": "a"}]
  studies = [
    report.Study(tmp_path, rows, {"tau": 0.005, "nu_tsoft": 1.0}),
    report.Study(tmp_path, rows, {"tau": 1.0, "methods": ["soft", "t-soft nu=0.2"]}),
  ]
  assert report._settings(studies) == "tau = 0.005, 1; nu = inf, 1, 0.2"
  assert report._settings([report.Study(tmp_path, rows, {})]) == "tau and nu not recorded"
  # Hand-written corrections to the folder's and the run's config.json are printed.
  (tmp_path / "PROVENANCE.md").write_text("# Notes\n\n- Ran on the Intel VM.\n")
  (out / "PROVENANCE.md").write_text("- No commit was recorded.\n")
  summary = report.write_report(tmp_path).read_text()
  assert "\n\n- Correction (PROVENANCE.md): Ran on the Intel VM.\n" in summary
  assert "- Correction (sac_pendulum/PROVENANCE.md): No commit was recorded.\n" in summary


def test_an_interrupted_study_resumes_to_the_same_csv(whole, tmp_path, monkeypatch, capsys):
  from experiments import engine

  real_save = engine.save_checkpoint
  saved = []

  def interrupting_save(out_dir, carry, chunks):
    real_save(out_dir, carry, chunks)
    saved.append(carry)
    if len(saved) == 2:
      raise KeyboardInterrupt

  monkeypatch.setattr(engine, "save_checkpoint", interrupting_save)
  argv = ["run", "--agent", "sac", "--task", "pendulum", "--out", str(tmp_path / "cut")]
  for name, value in TINY.items():
    argv += [f"--{name.replace('_', '-')}", str(value)]
  assert offpolicy.main(argv) == 130
  assert "run the same command again to resume" in capsys.readouterr().err
  # The checkpoint keeps only the replay rows filled so far (512 of rejax's 131,072).
  buffer = saved[-1].train_state["replay_buffer"]
  assert buffer.data.obs.shape[:2] == (8, 512) and int(np.max(buffer.index)) == 512
  monkeypatch.setattr(engine, "save_checkpoint", real_save)
  assert offpolicy.main([*argv, "--quiet"]) == 0
  assert (tmp_path / "cut" / "evals.csv").read_bytes() == whole.read_bytes()
  # Another study in the folder is refused, untouched.
  before = (tmp_path / "cut" / "evals.csv").read_bytes()
  assert offpolicy.main([*argv[:-2], "--tau", "0.02", "--out", str(tmp_path / "cut")]) == 2
  assert "different study" in capsys.readouterr().err
  assert (tmp_path / "cut" / "evals.csv").read_bytes() == before


def test_a_study_extended_to_a_longer_budget_is_the_study_run_to_it(whole, tmp_path, capsys):
  """`--extend`: the tiny study at 512 steps, continued from its checkpoint to 768, writes
  the evals.csv of the study run to 768 at once (its agents go on where they stopped); the
  shorter budget's CSV is kept and config.json names it. Without --extend the folder is
  refused, untouched, with the flag named; another study (tau) is refused even with it."""

  def argv(**changed):
    out = ["run", "--agent", "sac", "--task", "pendulum", "--out", str(tmp_path / "x"), "--quiet"]
    for name, value in {**TINY, **changed}.items():
      out += [f"--{name.replace('_', '-')}", str(value)]
    return out

  assert offpolicy.main(argv(steps=512)) == 0
  folder = tmp_path / "x"
  short = (folder / "evals.csv").read_bytes()
  assert offpolicy.main(argv()) == 2
  assert "add --extend to continue its agents to 768" in capsys.readouterr().err
  assert (folder / "evals.csv").read_bytes() == short
  assert offpolicy.main([*argv(tau=0.02), "--extend"]) == 2
  assert "different study" in capsys.readouterr().err
  assert offpolicy.main([*argv(), "--extend"]) == 0
  assert (folder / "evals.csv").read_bytes() == whole.read_bytes()
  assert (folder / "evals_512_steps.csv").read_bytes() == short
  written = json.loads((folder / "config.json").read_text())
  assert written["study"]["steps"] == 768
  assert [s["steps"] for s in written["extended_from"]] == [512]
  assert offpolicy.main([*argv(), "--extend"]) == 0  # the same command again: nothing to do
  assert (folder / "evals.csv").read_bytes() == whole.read_bytes()
  dqn = offpolicy.ReplayStudy("dqn", "cartpole_v1", 1024, 512, seeds=1)
  with pytest.raises(ValueError, match="exploration schedule spans its budget"):
    offpolicy.run(dqn, tmp_path / "dqn", extend=True)


def test_the_engine_runs_rejax_own_steps_in_chunks(whole, tmp_path):
  """Chunked on the engine, the study is rejax's one-call `train`: every evaluation before
  the first update is the same to 6 digits (the replay buffer's contents included, through
  the target Q of a sample); a part of the same width (`--first-seed`) repeats the whole
  study's agents; after learning starts the numbers are the same study's, not the same
  bits (another XLA program, or another batch width, rounds otherwise, and Pendulum's
  returns amplify it: docs/offpolicy.md, "The study engine")."""
  whole_dir = whole.parent
  whole = report.read_csv(whole)
  shifted = report.read_csv(_tiny(tmp_path / "seeds1-2", first_seed=1))
  assert [r for r in shifted if r["seed"] == "1"] == [r for r in whole if r["seed"] == "1"]
  # Seeds 0-1 and 2-3 as two parts merge into one evals.csv in the whole study's row order
  # (condition, then seed, then evaluation), and config.json keeps both parts' provenance.
  later = report.read_csv(_tiny(tmp_path / "seeds2-3", first_seed=2))
  merged = tmp_path / "merged"
  assert offpolicy.main(["merge", str(tmp_path / "seeds2-3"), str(whole_dir),
                         "--out", str(merged)]) == 0  # fmt: skip
  key = lambda r: (r["method"], r["corruption"])
  expected = [r for c in dict.fromkeys(map(key, whole)) for part in (whole, later)
              for r in part if key(r) == c]  # fmt: skip
  assert report.read_csv(merged / "evals.csv") == expected
  written = json.loads((merged / "config.json").read_text())
  assert (written["study"]["seeds"], written["study"]["agents"], len(written["parts"])) == (
    4,
    16,
    2,
  )
  # The report's runs table shows each part's timing.
  flat = report._flat(written)
  assert len(flat["wall_s"].split(" / ")) == 2 and flat["seeds"] == 4
  overlapping = [str(whole_dir), str(tmp_path / "seeds1-2")]
  assert offpolicy.main(["merge", *overlapping, "--out", str(tmp_path / "x")]) == 2
  study = offpolicy.ReplayStudy("sac", "pendulum", **TINY)
  algo, train = offpolicy.make_study(study)
  evals = jax.jit(jax.vmap(train))(*study.agent_inputs())
  one_call = np.stack([np.asarray(evals[f]) for f in offpolicy.EVAL_FIELDS], axis=-1)
  chunked = np.array([[float(r[f]) for f in offpolicy.EVAL_FIELDS] for r in whole])
  chunked = chunked.reshape(one_call.shape)
  # Before the first update: the returns and tau_i as rejax's own run writes them (6 digits);
  # the soft target's Polyak step phi * polyak + theta * (1 - polyak), with phi = theta,
  # rounds to theta in one program and an ulp off in the other, which moves the divergence
  # from 0 to ~1e-9 and the target Q in its 6th digit.
  before = np.s_[:, :2]
  np.testing.assert_allclose(chunked[before][..., :4], one_call[before][..., :4], rtol=5e-6)
  np.testing.assert_allclose(chunked[before][..., 4], one_call[before][..., 4], atol=1e-7)
  np.testing.assert_allclose(chunked[before][..., 5], one_call[before][..., 5], rtol=2e-5)
  assert np.all(np.isfinite(chunked))
  assert algo.fill_buffer == 256 and offpolicy._iterations_per_eval(algo) == 256


def _synthetic_rows(shift_tsoft, seeds=8):
  """evals.csv rows: soft's corrupted runs lose 100 and gain 50 in Q, t-soft's `shift_tsoft`."""
  rng = np.random.default_rng(0)
  rows = []
  for method, shift in (("soft", 100.0), ("t-soft", shift_tsoft)):
    for corruption in (0.0, 0.01):
      for seed in range(seeds):
        for k, step in enumerate((0, 2048, 4096, 8192)):
          score = 10.0 * k + rng.normal() - (shift if corruption and k else 0.0)
          q = -50.0 + rng.normal() + (shift / 2 if corruption and k else 0.0)
          rows.append(
            dict(agent="sac", task="pendulum", method=method, corruption=corruption, seed=seed,
                 eval=k, step=step, **{"return": score}, rate_mean=0.005, rate_min=0.004,
                 rate_max=0.006, divergence=0.01, q_target=q)
          )  # fmt: skip
  return report.groups([report.Study(Path("synthetic"), rows, {"tau": 0.005})])


def test_robustness_verdicts_follow_which_method_stays_closer_to_clean():
  closer = {r["measure"]: r for r in report.robustness(_synthetic_rows(shift_tsoft=10.0))}
  assert closer["return drop"]["verdict"] == "helps"
  assert closer["target Q shift"]["verdict"] == "helps"
  assert closer["return drop"]["diff"] == pytest.approx(-90.0, abs=2.0)
  farther = {r["measure"]: r for r in report.robustness(_synthetic_rows(shift_tsoft=300.0))}
  assert farther["return drop"]["verdict"] == "hurts"
  same = {r["measure"]: r for r in report.robustness(_synthetic_rows(shift_tsoft=100.0))}
  assert same["return drop"]["verdict"] == "ties"


def test_holm_families_are_groups_so_a_joining_study_moves_no_other_groups_values():
  """Holm adjusts over one group's rows (agent, task, outlier model, budget): adding a study of
  another task leaves the first group's adjusted p-values and verdicts as they were."""
  alone = _synthetic_rows(shift_tsoft=10.0)
  other = report.groups([report.Study(Path("other"), [
    {**r, "task": "halfcheetah"} for r in alone[0].rows], {"tau": 0.005})])  # fmt: skip
  both = alone + other
  for measure_rows in (report.comparisons, report.robustness):
    first = measure_rows(alone)
    joined = [r for r in measure_rows(both) if r["group"].task == "pendulum"]
    assert [r["p_holm"] for r in joined] == [r["p_holm"] for r in first]
    assert [r["verdict"] for r in joined] == [r["verdict"] for r in first]
  longer_config = {"tau": 0.005, "steps": 16384}
  longer = report.groups([report.Study(Path("longer"), alone[0].rows, longer_config)])
  assert report.figure_names(alone + longer + other) == [
    "offpolicy_sac_pendulum_corrupted_model_not_recorded.png",
    "offpolicy_sac_pendulum_corrupted_model_not_recorded_16384_steps.png",  # a longer budget
    "offpolicy_sac_halfcheetah_corrupted_model_not_recorded.png",
  ]
  compared = report.comparisons(both)
  family = [r for r in compared if r["group"].task == "halfcheetah"]
  assert [r["p_holm"] for r in family] == pytest.approx(holm([r["p"] for r in family]))
  assert len(compared) == 2 * len(family)  # the whole table would be a family twice as large


def test_a_study_of_other_nus_names_its_methods_and_shares_the_program(whole, tmp_path):
  """`--nu inf,0.5`: soft and t-soft at nu = 0.5, in evals.csv's method column, config.json
  and its rerun command; of the same width as the tiny study, it runs the same program, so
  its soft agents are the tiny study's, bit for bit."""
  out = tmp_path / "nus"
  argv = ["run", "--agent", "sac", "--task", "pendulum", "--steps", "768", "--eval-every",
          "256", "--seeds", "2", "--prob", "0.01", "--scale", "100", "--tau", "0.01", "--rule",
          "mdrl", "--learning-starts", "256", "--nu", "inf,0.5", "--quiet",
          "--out", str(out)]  # fmt: skip
  assert offpolicy.main(argv) == 0
  rows = report.read_csv(out / "evals.csv")
  assert [m for m in dict.fromkeys(r["method"] for r in rows)] == ["soft", "t-soft nu=0.5"]
  soft = [r for r in report.read_csv(whole) if r["method"] == "soft"]
  assert [r for r in rows if r["method"] == "soft"] == soft
  ran = json.loads((out / "config.json").read_text())
  assert ran["study"]["methods"] == ["soft", "t-soft nu=0.5"] and "nu_tsoft" not in ran["study"]
  assert "--nu inf,0.5" in ran["rerun"]
  assert offpolicy.parse_nus("inf,1") == (float("inf"), 1.0)
  # A budget probe: --nu inf --prob 0 runs soft's clean agents once each.
  probe = offpolicy.ReplayStudy("sac", "ant", 100, 50, seeds=3, prob=0.0, nus=(float("inf"),))
  assert probe.grid == [(float("inf"), 0.0, s) for s in range(3)]
  for bad in ("1,x", "0.5,0.5", "-1"):
    with pytest.raises(ValueError, match="nu must be"):
      offpolicy.parse_nus(bad)


def test_jumps_measures_the_online_critic_against_the_clean_run(tmp_path):
  """`offpolicy jumps`: the quantiles of Delta^2 and of the update's size, over the clean
  run's median per seed and leaf, for the clean and the outlier runs, in a CSV and a table
  that names its command."""
  out = tmp_path / "jumps"
  argv = ["jumps", "--agent", "sac", "--task", "pendulum", "--steps", "512", "--seeds", "1",
          "--learning-starts", "256", "--outlier", "sign", "--prob", "0.05",
          "--out", str(out)]  # fmt: skip
  assert offpolicy.main(argv) == 0
  with open(out / offpolicy.JUMPS_FILE) as f:
    rows = list(csv.DictReader(f))
  assert [(r["measure"], r["condition"]) for r in rows] == [
    ("delta2", "clean"), ("delta2", "outliers"), ("step2", "clean"), ("step2", "outliers")
  ]  # fmt: skip
  for row in rows:
    assert int(row["updates"]) == 512 - 256
    quantiles = [float(row[f"q{q * 100:g}"]) for q in offpolicy.JUMP_QUANTILES]
    assert quantiles == sorted(quantiles) and quantiles[0] > 0
  # The clean run against its own median: its median leaf is 1.
  assert 0.5 < float(rows[0]["q50"]) < 2 and 0.5 < float(rows[2]["q50"]) < 2
  table = (out / "jumps.md").read_text()
  assert "python -m experiments offpolicy jumps --agent sac" in table
  assert "| delta2 | clean |" in table


def test_dqn_periodic_hard_copy_study_runs_with_both_methods_the_same(tmp_path):
  """DQN on gymnax's CartPole-v1 from the command line, with the periodic hard copy (tau = 1
  every 64 steps) and the sign outliers: at tau = 1 the t-soft update is the copy, so the
  soft and t-soft rows are the same numbers, and config.json says what ran."""
  out = tmp_path / "dqn_cartpole"
  argv = ["run", "--agent", "dqn", "--task", "cartpole_v1", "--steps", "512", "--eval-every",
          "256", "--seeds", "1", "--learning-starts", "256", "--tau", "1", "--target-every",
          "64", "--outlier", "sign", "--prob", "0.05", "--quiet", "--out", str(out)]  # fmt: skip
  assert offpolicy.main(argv) == 0
  rows = report.read_csv(out / "evals.csv")
  assert len(rows) == 2 * 2 * 3  # soft / t-soft x clean / outliers x 3 evaluations
  key = lambda r: (r["corruption"], r["eval"])
  soft = {key(r): r for r in rows if r["method"] == "soft"}
  tsoft = {key(r): r for r in rows if r["method"] == "t-soft"}
  for k, row in soft.items():
    for field in ("return", "rate_mean", "divergence", "q_target"):
      assert row[field] == tsoft[k][field], (k, field)
  assert {float(r["rate_mean"]) for r in rows} == {1.0}
  ran = json.loads((out / "config.json").read_text())
  assert ran["study"]["target_every"] == 64 and ran["study"]["corruption"]["name"] == "sign"
  assert "--target-every 64" in ran["rerun"] and "--outlier sign" in ran["rerun"]


def _write_study(folder: Path, rows: list[dict], study: dict) -> None:
  folder.mkdir(parents=True)
  with open(folder / "evals.csv", "w", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
  (folder / "config.json").write_text(json.dumps({"study": study, "started": "2026-12-21"}))


def test_report_compares_every_method_of_a_group_with_rejax_soft_update(tmp_path):
  """Studies of one (agent, task, outliers, budget) form one group: the hard copy (tau = 1
  every N), soft and t-soft at tau = 0.005 and t-soft at another nu are each compared with
  soft at tau = 0.005; the jumps table reads `offpolicy jumps` folders by their command."""
  corruption = {"prob": 0.01, "scale": 100.0, "name": "sign"}
  base = dict(agent="dqn", task="cartpole_v1", steps=4096, eval_every=2048,
              learning_starts=2048, corruption=corruption)  # fmt: skip

  def rows(methods: dict[str, float]) -> list[dict]:
    out = []
    for method, level in methods.items():
      for c in (0.0, 0.01):
        for seed in range(6):
          for k in range(3):
            score = level * k + seed - (50.0 * k if c else 0.0)
            out.append(dict(agent="dqn", task="cartpole_v1", method=method, corruption=c,
                            seed=seed, eval=k, step=2048 * k, **{"return": score},
                            rate_mean=0.005, rate_min=0.004, rate_max=0.006, divergence=0.01,
                            q_target=float(k)))  # fmt: skip
    return out

  _write_study(tmp_path / "hard", rows({"soft": 100.0}),
               {**base, "tau": 1.0, "target_every": 500, "methods": ["soft"]})  # fmt: skip
  _write_study(tmp_path / "soft", rows({"soft": 60.0, "t-soft": 60.0, "t-soft nu=0.2": 20.0}),
               {**base, "tau": 0.005, "methods": ["soft", "t-soft", "t-soft nu=0.2"]})  # fmt: skip
  study = offpolicy.ReplayStudy("dqn", "cartpole_v1", 4096, 4096, seeds=2, outlier="sign")
  jumps = tmp_path / "jumps"
  jumps.mkdir()
  (jumps / "jumps.csv").write_text(
    "measure,condition,q50,q90,q99,q99.9,q100,share_jumps,updates,window\n"
    "delta2,clean,1,1.2,2,4,11,0.0,2000,500\ndelta2,outliers,0.8,3,16,48,67,0.0227,2000,500\n"
    "step2,clean,1,2,5,8,16,0.0005,2000,500\nstep2,outliers,1,3,12,58,146,0.0135,2000,500\n"
  )
  (jumps / "jumps.md").write_text(
    "# jumps\n\nCommand: `" + " ".join(offpolicy._jumps_argv(study, jumps)) + "`\n"
  )
  summary = report.write_report(tmp_path).read_text()
  compared = {(r["method"], r["corruption"]): r for r in report.comparisons(
    report.groups(report.load_studies(tmp_path)))}  # fmt: skip
  assert set(compared) == {(m, c) for m in ("hard copy every 500", "t-soft", "t-soft nu=0.2")
                           for c in (0.0, 0.01)}  # fmt: skip
  assert compared[("hard copy every 500", 0.0)]["verdict"] == "helps"  # +40 per evaluation
  assert compared[("t-soft nu=0.2", 0.0)]["verdict"] == "hurts"
  assert compared[("t-soft", 0.0)]["verdict"] == "ties"  # the same numbers: no test
  assert compared[("hard copy every 500", 0.0)]["diff"] == pytest.approx(60.0)
  assert "| dqn | cartpole_v1 | sign ±100 at 0.01 | soft | hard copy every 500 |" in summary
  assert "| dqn | cartpole_v1 | sign ±100 at 0.01 | 4,096 | 2 | 0.00% → 2.27% | 2 → 16 |" in summary
  assert "| hard | dqn | cartpole_v1 | soft | 1 | 500 | 4,096 |" in summary
  assert (tmp_path / "offpolicy_dqn_cartpole_v1_sign_100_at_0_01.png").exists()
  assert offpolicy.main(["report", str(tmp_path / "empty")]) == 2  # one line, no traceback


def test_levels_are_the_random_and_zero_action_returns_and_the_report_measures_a_probe(tmp_path):
  """`offpolicy levels` writes a task's floors; a `--prob 0` study is a budget probe: the
  report gives its curve, its final score against the highest floor and its last quarter."""
  assert offpolicy.main(["levels", "--task", "cartpole_v1", "--episodes", "8",
                         "--out", str(tmp_path / "levels")]) == 0  # fmt: skip
  measured = json.loads((tmp_path / "levels" / "levels.json").read_text())
  random = measured["levels"]["random"]
  assert set(measured["levels"]) == {"random"}  # no zero action in a discrete task
  # CartPole pays 1 per step: every return is its episode's length; random falls in ~22.
  assert random["mean"] == pytest.approx(random["episode_length"], abs=0.01)
  assert 8 < random["mean"] < 60 and random["min"] <= random["mean"] <= random["max"]
  assert measured["command"].startswith("python -m experiments offpolicy levels --task cartpole")
  with pytest.raises(ValueError, match="episodes"):
    offpolicy.reference_levels("cartpole_v1", episodes=1)
  corruption = {"prob": 0.0, "scale": 100.0, "name": "sign"}
  study = dict(agent="dqn", task="cartpole_v1", steps=4000, eval_every=1000, tau=0.005,
               learning_starts=500, corruption=corruption, methods=["soft"])  # fmt: skip
  rows = [
    dict(agent="dqn", task="cartpole_v1", method="soft", corruption=0.0, seed=seed, eval=k,
         step=1000 * k, **{"return": 20.0 + k * (30.0 + seed)}, rate_mean=0.005,
         rate_min=0.005, rate_max=0.005, divergence=0.01, q_target=1.0)
    for seed in range(3) for k in range(5)
  ]  # fmt: skip
  _write_study(tmp_path / "probe", rows, study)
  summary = report.write_report(tmp_path).read_text()
  # Final score: the mean of steps 3,000 and 4,000 per seed (125, 128.5, 132); the floor is
  # the random level; the last quarter runs from step 3,000 (the nearest to 3/4 of 4,000).
  final = report.mean_ci([125.0, 128.5, 132.0])
  floor = random["mean"]
  assert "### DQN on cartpole_v1, soft: 3 seeds, 4,000 steps" in summary
  assert f"Final score {final[0]:.1f} ± {final[1]:.1f}: clears the random floor ({floor:.1f})" in (
    summary
  )
  learns = (
    f"| dqn | cartpole_v1 | none (clean only) | 4,000 | soft | {final[0]:.1f} ± {final[1]:.1f}"
  )
  assert f"{learns} | random {floor:.1f} | yes |" in summary
  (probe,) = report.groups(report.load_studies(tmp_path))
  higher = {"levels": {"random": {"mean": 26.0}, "zero": {"mean": final[0] - final[1] + 0.1}}}
  assert report.baseline_learns(probe, higher)["learns"] is False
  assert report.baseline_learns(probe, higher)["floor"][0] == "zero"
  change = report.mean_ci([30.0, 31.0, 32.0])
  assert f"Change from step 3,000 to the end: {change[0]:.1f} ± {change[1]:.1f}." in summary
  assert "| 2,000 | 82.0 ± " in summary and "| 0 | 20.0 ± 0.0 |" in summary
  assert "| probe | dqn | cartpole_v1 | soft |" in summary  # the runs table
  assert (tmp_path / "offpolicy_dqn_cartpole_v1_none_clean_only.png").exists()
