"""The rules of t-soft on synthetic streams (tests/streams.py): the default (the paper's eq. 8
with the sigma^2 warm start) follows at off-policy rates from the first update, rejects jumps
at the paper's step sizes and spreads tau_i as the paper's Fig. 6; the MDRL code's epsilon in
the ratio reproduces tsoft_jax 0.3's trajectory exactly.

Every property runs on the pytree and on the packed form, with the library's defaults.
"""

import json
import math
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tsoft_jax
from tests.streams import Stream, follow

DEFAULT = {"eps": 0.0, "warm_start": True}  # what the library does without arguments
FORMS = [False, True]  # pytree, packed
HERE = Path(__file__).parent


def run(stream, tau, steps, packed, nu=1.0, rule=DEFAULT):
  trace = follow(stream, tau, nu, rule["eps"], rule["warm_start"], steps=steps, packed=packed)
  trace = jax.tree.map(np.asarray, trace)
  for leaf in jax.tree.leaves(trace):
    assert np.all(np.isfinite(leaf)), "a non-finite value"
  return trace


def test_the_defaults_are_the_papers_rule_with_the_warm_start():
  assert tsoft_jax.RULES["paper"] == DEFAULT
  assert tsoft_jax.RULES["mdrl"] == {"eps": 1e-8, "warm_start": False}
  online, target = {"w": jnp.arange(3.0)}, {"w": jnp.zeros(3)}
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  implicit = tsoft_jax.tsoft_incremental_update(online, target, state, 0.5, 1.0)
  explicit = tsoft_jax.tsoft_incremental_update(online, target, state, 0.5, 1.0, **DEFAULT)
  chex.assert_trees_all_equal(implicit, explicit)


@pytest.mark.parametrize("packed", FORMS)
@pytest.mark.parametrize("tau", [0.005, 0.05])
def test_a_drifting_leaf_is_followed_from_the_start_at_off_policy_rates(tau, packed):
  trace = run(Stream(), tau, 3000, packed)
  ratio = trace.lag["a"] / trace.soft_lag["a"]
  assert ratio[99:].max() <= 1.5, ratio[99:].max()
  mean_rate = trace.rate["a"][int(2 / tau) :].mean()
  assert 0.5 * tau <= mean_rate <= 2 * tau, mean_rate / tau


def test_alg1_literally_freezes_that_leaf_at_sac_rates():
  # The failure the warm start removes (and the figure of benchmarks/tsoft_rules.py shows).
  for rule in ("alg1", "mdrl"):
    trace = run(Stream(), 0.005, 3000, False, rule=tsoft_jax.RULES[rule])
    assert (trace.lag["a"] / trace.soft_lag["a"])[99:].max() > 3, rule


@pytest.mark.parametrize("packed", FORMS)
@pytest.mark.parametrize("tau", [0.05, 0.5])
def test_a_leaf_still_for_thousands_of_updates_is_followed_when_it_moves(tau, packed):
  start = 3000
  trace = run(Stream(start=start), tau, start + 1000, packed)
  assert np.all(trace.lag["a"][: start - 1] == 0)  # still: theta = phi throughout
  after = start + int(2 / tau)
  ratio = trace.lag["a"][after:] / trace.soft_lag["a"][after:]
  assert ratio.max() <= 2, ratio.max()


@pytest.mark.parametrize("packed", FORMS)
def test_heavy_tailed_steps_at_the_papers_step_size_spread_tau_i(packed):
  tau = 0.5
  trace = run(Stream(lr=3e-7, drift=0.0, heavy=True), tau, 2000, packed)
  rates = trace.rate["a"][100:]
  low, high = np.quantile(rates, [0.05, 0.95])
  assert high - low >= 0.1, (low, high)
  assert 0.4 <= rates.mean() < tau, rates.mean()


@pytest.mark.parametrize("packed", FORMS)
@pytest.mark.parametrize("scale", [3e-7, 3e-4])
def test_a_jump_of_100x_is_rejected_while_the_leaf_beside_follows(scale, packed):
  jump_at = 300
  trace = run(Stream(lr=scale, drift=0.0, jump_at=jump_at), 0.5, jump_at + 5, packed)
  i = jump_at - 1  # the update that sees the jump
  assert trace.move["a"][i] <= 0.05 * trace.soft_move["a"][i]
  beside = trace.move["b"][i] / trace.soft_move["b"][i]
  assert 0.5 <= beside <= 2.0, beside


def test_the_mdrl_rule_still_gives_tsoft_jax_0_3s_trajectory():
  # Recorded with tsoft_jax 0.3.0 (eps = 1e-8 in the ratio, sigma^2 from 1e-8) by
  # tests/record_mdrl_trajectory.py; the same stream through RULES["mdrl"] today.
  from tests.record_mdrl_trajectory import trajectory

  # Recorded on an Intel Xeon VM; XLA:CPU rounds a little differently on other CPUs (the AMD
  # EPYC VM of 2026-12-18: 32% of the values differ, by at most 3.9e-5 relative, after 300
  # updates), so the comparison allows 1e-3 relative. The paper's rule, which differs from the
  # MDRL rule only in epsilon and the warm start, misses that by far (checked below).
  recorded = json.loads((HERE / "data" / "mdrl_trajectory.json").read_text())
  now = trajectory(**tsoft_jax.RULES["mdrl"])
  assert now.keys() == recorded.keys()
  for name in recorded:
    np.testing.assert_allclose(
      np.float32(now[name]), np.float32(recorded[name]), rtol=1e-3, atol=0, err_msg=name
    )
  other = trajectory(**tsoft_jax.RULES["paper"])
  assert not all(
    np.allclose(np.float32(other[n]), np.float32(recorded[n]), rtol=1e-3, atol=0) for n in recorded
  )


def test_guards_keep_every_value_finite_and_no_leaf_stuck():
  # 0/0 (a leaf that never moves), a Delta^2 that underflows sigma^2, then huge steps.
  online = {"still": jnp.ones(4), "tiny": jnp.ones(4), "huge": jnp.ones(4)}
  target = jax.tree.map(jnp.copy, online)
  update = jax.jit(tsoft_jax.tsoft_incremental_update)
  for rule in ("paper", "alg1", "mdrl"):
    state = tsoft_jax.init_tsoft_state(target, 0.5)
    phi = target
    for step in range(60):
      theta = {
        "still": online["still"],
        "tiny": online["tiny"] + 1e-30 * step,
        "huge": online["huge"] + (1e18 if step > 40 else 1e-3) * step,
      }
      phi, state = update(theta, phi, state, 0.5, 1.0, **tsoft_jax.RULES[rule])
      for leaf in jax.tree.leaves((phi, state)):
        assert np.all(np.isfinite(np.asarray(leaf))), rule
    # The huge leaf's target is moving again after its scale jumped (not stuck for good).
    assert float(state.rate["huge"]) > 1e-3, rule
  assert math.isfinite(float(state.sigma2["tiny"]))


@pytest.mark.parametrize("packed", FORMS)
def test_the_applied_rate_is_in_the_diagnostics_and_zero_when_skipped(packed):
  online = {"w": jnp.arange(4.0), "nan": jnp.full(3, jnp.nan)}
  target = {"w": jnp.zeros(4), "nan": jnp.zeros(3)}
  if packed:
    online, target = tsoft_jax.pack(online), tsoft_jax.pack(target)
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  _, new_state, diag = tsoft_jax.tsoft_periodic_update_with_diagnostics(
    online, target, state, 0, 2, 0.5, 1.0
  )
  _, _, kept = tsoft_jax.tsoft_periodic_update_with_diagnostics(
    online, target, state, 1, 2, 0.5, 1.0
  )
  if packed:
    layout = online.layout
    rate = dict(zip(layout.paths, np.asarray(diag.rate), strict=True))
    rate = {"w": rate["['w']"], "nan": rate["['nan']"]}
    state_rate = float(layout.state_to_tree(new_state).rate["w"])
    kept_rate = np.asarray(kept.rate)
  else:
    rate = {k: float(v) for k, v in diag.rate.items()}
    state_rate = float(new_state.rate["w"])
    kept_rate = np.asarray(jax.tree.leaves(kept.rate))
  assert rate["w"] == state_rate > 0  # the first move: sigma^2 = Delta^2, tau_i = tau
  np.testing.assert_allclose(rate["w"], 0.5, rtol=1e-6)
  assert rate["nan"] == 0.0  # skipped (not finite)
  assert np.all(kept_rate == 0.0)  # a step the periodic update does not take
