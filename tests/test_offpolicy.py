"""The off-policy study: the outlier model, one tiny run of the whole program, its report."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("rejax")

from experiments import offpolicy
from experiments.results import offpolicy as report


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


def test_a_tiny_study_runs_and_reports(tmp_path):
  out = tmp_path / "sac_pendulum"
  path = offpolicy.run(
    "sac", "pendulum", out, steps=512, eval_every=256, seeds=2, prob=0.01, scale=100.0,
    tau=0.01, rule="mdrl",
  )  # fmt: skip
  # config.json records what ran: tau, the rule, rejax's learning_starts, commit and machine.
  written = json.loads((out / "config.json").read_text())
  assert (written["tau"], written["rule"], written["learning_starts"]) == (0.01, "mdrl", 2048)
  assert set(written["source"]) == {"git_commit", "git_dirty"} and written["machine"]["cpu"]
  rows = report.read_csv(path)
  # soft / t-soft x clean / corrupted x 2 seeds, 3 evaluations each (before, 256, 512).
  assert len(rows) == 2 * 2 * 2 * 3
  assert {r["method"] for r in rows} == {"soft", "t-soft"}
  assert {float(r["corruption"]) for r in rows} == {0.0, 0.01}
  soft_rates = {float(r["rate_mean"]) for r in rows if r["method"] == "soft"}
  assert soft_rates == {0.01}  # nu = inf: tau itself (written with 6 digits)
  summary = report.write_report(tmp_path).read_text()
  # Each row's final scores: per seed the mean clean return of the last evaluations (here
  # the last 2 of 3), then the mean and 95% CI over seeds, as the report prints them.
  for corruption, label in ((0.0, "clean"), (0.01, "corrupted (0.01)")):
    cells = []
    for method in ("soft", "t-soft"):
      per_seed = [
        np.mean([float(r["return"]) for r in rows if r["method"] == method
                 and float(r["corruption"]) == corruption and r["seed"] == str(s)
                 and int(r["eval"]) >= 1])
        for s in range(2)
      ]  # fmt: skip
      mean, half = report.mean_ci(per_seed)
      cells.append(f"{mean:.1f} ± {half:.1f}")
    assert f"| sac | pendulum | {label} | {cells[0]} | {cells[1]} |" in summary, label
  assert (tmp_path / "offpolicy_sac_pendulum.png").exists()
  assert "| return drop | sac | pendulum |" in summary
  assert "| target Q shift | sac | pendulum |" in summary
  # No update before rejax's fill_buffer (2,048 steps): no tau_i to report after it.
  assert "| sac | pendulum | clean | — | — | — |" in summary
  assert "| sac | pendulum | 512 | 256 | 8 |" in summary  # the run's budget, from config.json
  # The heading's tau and nu come from the runs' config.json, not from the report's text.
  assert summary.startswith("# Soft vs t-soft in rejax's SAC and TD3 (tau = 0.01, nu = 1),")
  configs = {
    ("sac", "a"): {"tau": 0.005, "nu_tsoft": 1.0},
    ("td3", "b"): {"tau": 0.01, "nu_tsoft": 1.0},
  }
  assert report._settings(configs) == "tau = 0.005, 0.01, nu = 1"
  assert report._settings({}) == "tau and nu not recorded"
  # Hand-written corrections to the folder's and the run's config.json are printed.
  (tmp_path / "PROVENANCE.md").write_text("# Notes\n\n- Ran on the Intel VM.\n")
  (out / "PROVENANCE.md").write_text("- No commit was recorded.\n")
  summary = report.write_report(tmp_path).read_text()
  assert "\n\n- Correction (PROVENANCE.md): Ran on the Intel VM.\n" in summary
  assert "- Correction (sac_pendulum/PROVENANCE.md): No commit was recorded.\n" in summary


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
  return {("sac", "pendulum"): rows}


def test_robustness_verdicts_follow_which_method_stays_closer_to_clean():
  closer = {r["measure"]: r for r in report.robustness(_synthetic_rows(shift_tsoft=10.0))}
  assert closer["return drop"]["verdict"] == "holds"
  assert closer["target Q shift"]["verdict"] == "holds"
  assert closer["return drop"]["diff"] == pytest.approx(90.0, abs=2.0)
  farther = {r["measure"]: r for r in report.robustness(_synthetic_rows(shift_tsoft=300.0))}
  assert farther["return drop"]["verdict"] == "does not hold"
  same = {r["measure"]: r for r in report.robustness(_synthetic_rows(shift_tsoft=100.0))}
  assert same["return drop"]["verdict"] == "inconclusive"
