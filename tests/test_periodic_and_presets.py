"""Tests of the update interval, the presets (Table 3) and the statistics."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tsoft_jax


def test_presets_are_table_3():
  paper = (0.0, True)  # the presets run the paper's rule
  assert tsoft_jax.preset("none") == (1, 1.0, math.inf, *paper)
  assert tsoft_jax.preset("hard") == (3, 1.0, math.inf, *paper)
  assert tsoft_jax.preset("soft") == (1, 0.5, math.inf, *paper)
  assert tsoft_jax.preset("t-soft") == (1, 0.5, 1.0, *paper)
  assert list(tsoft_jax.PRESETS) == ["none", "hard", "soft", "t-soft"]


def test_unknown_preset_lists_the_valid_ones():
  with pytest.raises(ValueError, match="none, hard, soft, t-soft"):
    tsoft_jax.preset("polyak")


def test_stack_configs():
  batch = tsoft_jax.stack_configs(["soft", tsoft_jax.TargetUpdateConfig(5, 0.1, 10.0)])
  assert batch.period.dtype == jnp.int32 and batch.tau.dtype == jnp.float32
  np.testing.assert_array_equal(batch.period, [1, 5])
  np.testing.assert_allclose(batch.nu, [math.inf, 10.0])
  with pytest.raises(ValueError):
    tsoft_jax.stack_configs([])


def test_the_config_carries_the_rule():
  config = tsoft_jax.preset("t-soft")
  assert config.rule_name() == "paper"
  for name, rule in tsoft_jax.RULES.items():
    named = config.with_rule(name)
    assert (named.eps, named.warm_start) == (rule["eps"], rule["warm_start"])
    assert named.rule_name() == name and named[:3] == config[:3]
  assert config._replace(eps=1e-20).rule_name() is None
  with pytest.raises(ValueError, match="paper, alg1, mdrl"):
    config.with_rule("code")
  batch = tsoft_jax.stack_configs([config, config.with_rule("mdrl"), config.with_rule("alg1")])
  assert batch.eps.dtype == jnp.float32 and batch.warm_start.dtype == jnp.bool_
  np.testing.assert_array_equal(batch.warm_start, [True, False, False])
  np.testing.assert_allclose(batch.eps, [0.0, 1e-8, 0.0])


@pytest.mark.parametrize(
  "bad, match",
  [((1, 0.0, 1.0), "tau"), ((1, 0.5, -1.0), "nu"), ((0, 0.5, 1.0), "period"),
   ((1, 0.5, 1.0, -1e-8), "eps")],
)  # fmt: skip
def test_stack_configs_rejects_out_of_range_values(bad, match):
  with pytest.raises(ValueError, match=match):
    tsoft_jax.stack_configs(["soft", tsoft_jax.TargetUpdateConfig(*bad)])


def test_one_vmap_over_two_rules_equals_each_rule_alone():
  """The rule is data: one compiled update runs the paper's and the MDRL rule side by side."""
  key = jax.random.PRNGKey(0)
  target = {"w": jax.random.normal(key, (5,)), "b": jnp.zeros(3)}
  configs = [tsoft_jax.preset("t-soft"), tsoft_jax.preset("t-soft").with_rule("mdrl")]
  batch = tsoft_jax.stack_configs(configs)

  def run(config, target):
    state = tsoft_jax.init_tsoft_state(target, config.tau)
    for step in range(1, 6):
      online = jax.tree.map(lambda x, s=step: x + 1e-3 * s * jnp.ones_like(x), target)
      target, state = config.periodic_update(online, target, state, step)
    return target, state

  both = jax.vmap(run, in_axes=(0, None))(batch, target)
  for k, config in enumerate(configs):
    alone = run(config, target)
    chex.assert_trees_all_close(jax.tree.map(lambda x, k=k: x[k], both), alone, rtol=1e-6)
  # The two rules do differ here (the MDRL epsilon pins w_i at (nu + 1) / nu).
  assert not np.allclose(both[1].rate["w"][0], both[1].rate["w"][1])


def test_periodic_update_updates_only_on_multiples_of_the_period():
  online = {"w": jnp.ones(3)}
  target = {"w": jnp.zeros(3)}
  state = tsoft_jax.init_tsoft_state(target, 1.0)
  update = jax.jit(tsoft_jax.tsoft_periodic_update)
  updated = []
  for step in range(7):
    new_target, new_state = update(online, target, state, step, 3, 1.0, math.inf)
    updated.append(bool(new_target["w"][0] == 1.0))
    if not updated[-1]:
      chex.assert_trees_all_equal(new_state, state)
  assert updated == [True, False, False, True, False, False, True]


def test_period_is_traceable_under_vmap():
  online = {"w": jnp.ones(2)}
  target = {"w": jnp.zeros(2)}
  state = tsoft_jax.init_tsoft_state(target, 1.0)
  periods = jnp.array([1, 2, 3])
  new_target, _ = jax.vmap(
    lambda p: tsoft_jax.tsoft_periodic_update(online, target, state, 4, p, 1.0, math.inf)
  )(periods)
  np.testing.assert_array_equal(new_target["w"][:, 0], [1.0, 1.0, 0.0])


def test_statistics():
  target = {"a": jnp.zeros(2), "b": jnp.zeros(3), "c": None}
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  state = state._replace(
    rate={"a": jnp.float32(0.2), "b": jnp.float32(0.6), "c": None},
    sigma2={"a": jnp.float32(1.0), "b": jnp.float32(3.0), "c": None},
    skipped={"a": jnp.int32(2), "b": jnp.int32(1), "c": None},
  )
  stats = jax.jit(tsoft_jax.tsoft_statistics)(state)
  np.testing.assert_allclose(stats["rate_mean"], 0.4, rtol=1e-6)
  np.testing.assert_allclose(stats["rate_min"], 0.2)
  np.testing.assert_allclose(stats["rate_max"], 0.6)
  np.testing.assert_allclose(stats["sigma2_mean"], 2.0)
  np.testing.assert_allclose(stats["sigma2_min"], 1.0)
  np.testing.assert_allclose(stats["sigma2_max"], 3.0)
  assert int(stats["skipped"]) == 3
  batched = jax.tree.map(lambda x: jnp.stack([x, 2 * x]), state)
  np.testing.assert_allclose(tsoft_jax.tsoft_statistics(batched)["rate_max"], [0.6, 1.2])
