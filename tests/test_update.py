"""Tests of tsoft_incremental_update and its state."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import tsoft_jax

INF = math.inf


def random_tree(key, scale=1.0):
  k1, k2, k3 = jax.random.split(key, 3)
  return {
    "dense_0": {
      "kernel": scale * jax.random.normal(k1, (3, 4)),
      "bias": scale * jax.random.normal(k2, (4,)),
    },
    "head": [scale * jax.random.normal(k3, ()), None],
  }


def perturbed(tree, key, scale):
  leaves, treedef = jax.tree.flatten(tree)
  keys = jax.random.split(key, len(leaves))
  return jax.tree.unflatten(
    treedef, [x + scale * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
  )


def test_one_step_by_hand():
  # theta = [1, 3], phi = [0, 1], tau = 0.5, nu = 1, W = (1 - tau) / tau = 1, sigma^2 = 0.25:
  #   Delta^2 = (1^2 + 2^2) / 2 = 2.5,  x = Delta^2 / sigma^2 = 10
  #   w = (nu + 1) / (nu + x) = 2 / 11,  tau_i = w / (W + w) = 2 / 13
  #   phi' = phi + tau_i (theta - phi) = [2/13, 1 + 4/13]
  #   tau_sigma = tau w nu / (nu + 1) = 1/22,  sigma^2' = (21/22) 0.25 + (1/22) 2.5 = 7.75 / 22
  #   W' = (1 - tau)(W + w) = 0.5 * 13/11 = 13/22
  online = {"a": jnp.array([1.0, 3.0])}
  target = {"a": jnp.array([0.0, 1.0])}
  state = tsoft_jax.init_tsoft_state(target, 0.5, sigma2_init=0.25)
  new_target, new_state = tsoft_jax.tsoft_incremental_update(
    online, target, state, 0.5, 1.0, **tsoft_jax.RULES["alg1"]
  )
  np.testing.assert_allclose(new_target["a"], [2 / 13, 1 + 4 / 13], rtol=1e-6)
  np.testing.assert_allclose(new_state.rate["a"], 2 / 13, rtol=1e-6)
  np.testing.assert_allclose(new_state.sigma2["a"], 7.75 / 22, rtol=1e-6)
  np.testing.assert_allclose(new_state.weight_sum["a"], 13 / 22, rtol=1e-6)
  assert int(new_state.skipped["a"]) == 0
  chex.assert_trees_all_equal_dtypes(new_state, state)


def test_init_state_values_and_dtypes():
  params = {"w": jnp.zeros((2, 2), jnp.bfloat16), "none": None}
  state = tsoft_jax.init_tsoft_state(params, 0.2)
  np.testing.assert_allclose(state.weight_sum["w"], 4.0, rtol=1e-6)
  np.testing.assert_allclose(state.sigma2["w"], 1e-8, rtol=1e-6)
  np.testing.assert_allclose(state.rate["w"], 0.2, rtol=1e-6)
  assert state.weight_sum["w"].dtype == jnp.float32
  assert state.skipped["w"].dtype == jnp.int32
  assert state.rate["none"] is None
  assert state.weight_sum["w"].shape == ()


@pytest.mark.parametrize("tau", [0.02, 0.005, 0.003, 0.5])
def test_nu_inf_rate_is_tau_itself_and_the_target_optax_to_an_ulp(tau):
  # tau_i is tau itself at nu = inf (1 / (W + 1) is an ulp off it at tau = 0.02 and 0.003),
  # and the blend is optax's expression: compiled in two programs, XLA may round one
  # element of thousands differently (fused multiply-adds), never by more than an ulp.
  n = 4000
  online = jax.random.normal(jax.random.PRNGKey(0), (n,))
  target_t = target_soft = online + 1e-3 * jax.random.normal(jax.random.PRNGKey(1), (n,))
  state = tsoft_jax.init_tsoft_state({"w": target_t}, tau)
  update = jax.jit(
    lambda o, t, s: tsoft_jax.tsoft_incremental_update({"w": o}, {"w": t}, s, tau, INF)
  )
  soft = jax.jit(lambda o, t: optax.incremental_update(o, t, tau))
  for step in range(30):
    online = online + 1e-3 * jax.random.normal(jax.random.PRNGKey(10 + step), (n,))
    new, state = update(online, target_t, state)
    target_t, target_soft = new["w"], soft(online, target_soft)
  np.testing.assert_array_max_ulp(target_t, target_soft, maxulp=1)
  assert np.mean(target_t == target_soft) > 0.99
  assert float(state.rate["w"]) == float(np.float32(tau))


def random_walk(n_steps, scale, nu=1.0, tau=0.5, size=1000, seed=0):
  """Online leaf in a random walk of step `scale`; returns the final params/target/state."""
  key = jax.random.PRNGKey(seed)
  online = {"w": jax.random.normal(key, (size,))}
  target = online
  state = tsoft_jax.init_tsoft_state(target, tau)
  update = jax.jit(tsoft_jax.tsoft_incremental_update)
  rates = []
  for step in range(n_steps):
    step_key = jax.random.fold_in(key, step)
    online = {"w": online["w"] + scale * jax.random.normal(step_key, (size,))}
    target, state = update(online, target, state, tau, nu)
    rates.append(float(state.rate["w"]))
  return online, target, state, np.array(rates), update


def test_rates_adapt_like_the_papers_figure_3():
  tau = 0.5
  online, target, state, rates, update = random_walk(200, 0.01, tau=tau)
  steady = rates[50:]
  assert np.all((steady > 0) & (steady <= 1))
  # Macro behaviour: close to the soft update's tau ...
  assert abs(steady.mean() - tau) < 0.05 * tau
  # ... micro behaviour: accelerated (tau_i > tau) whenever the online net moves at or
  # below its usual scale relative to the target.
  assert np.mean(steady > tau) > 0.25
  calm = {"w": online["w"] + 0.005 * jax.random.normal(jax.random.PRNGKey(7), (1000,))}
  _, calm_state = update(calm, target, state, tau, 1.0)
  assert float(calm_state.rate["w"]) > tau
  # A jump of 100x the usual scale is suppressed.
  jump = {"w": online["w"] + 1.0 * jax.random.normal(jax.random.PRNGKey(8), (1000,))}
  jumped_target, jump_state = update(jump, target, state, tau, 1.0)
  assert 0 < float(jump_state.rate["w"]) < 0.01 * tau
  # The soft update follows the same jump at rate tau.
  soft_target = optax.incremental_update(jump, target, tau)
  soft_err = float(jnp.abs(soft_target["w"] - target["w"]).mean())
  tsoft_err = float(jnp.abs(jumped_target["w"] - target["w"]).mean())
  assert tsoft_err < 0.01 * soft_err


def test_target_converges_to_a_fixed_online_net():
  online = random_tree(jax.random.PRNGKey(0))
  target = perturbed(online, jax.random.PRNGKey(1), 1.0)
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  update = jax.jit(tsoft_jax.tsoft_incremental_update)
  for _ in range(300):
    target, state = update(online, target, state, 0.5, 1.0)
    for rate in jax.tree.leaves(state.rate):
      assert 0.0 < float(rate) <= 1.0
  chex.assert_trees_all_close(target, online, atol=1e-4)


def test_jit_equals_no_jit():
  online = random_tree(jax.random.PRNGKey(0))
  target = perturbed(online, jax.random.PRNGKey(1), 0.1)
  state = tsoft_jax.init_tsoft_state(target, 0.3, sigma2_init=0.01)
  eager = tsoft_jax.tsoft_incremental_update(online, target, state, 0.3, 2.0)
  jitted = jax.jit(tsoft_jax.tsoft_incremental_update)(online, target, state, 0.3, 2.0)
  chex.assert_trees_all_close(eager, jitted, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("packed", [False, True])
def test_the_diagnostics_siblings_update_as_the_plain_functions_do(packed):
  """One return type each: the plain updates give (target, state), the siblings add the
  measurements, and the target and state agree bit for bit (jitted, as users run them)."""
  online = random_tree(jax.random.PRNGKey(0))
  target = perturbed(online, jax.random.PRNGKey(1), 0.1)
  if packed:
    target = tsoft_jax.pack(target, width=4)
    online = target.layout.pack(online)
  state = tsoft_jax.init_tsoft_state(target, 0.3)
  plain = jax.jit(tsoft_jax.tsoft_incremental_update)(online, target, state, 0.3, 2.0)
  measured = jax.jit(tsoft_jax.tsoft_incremental_update_with_diagnostics)(
    online, target, state, 0.3, 2.0
  )
  assert len(plain) == 2 and len(measured) == 3
  assert isinstance(measured[2], tsoft_jax.LeafDiagnostics)
  chex.assert_trees_all_equal(plain, measured[:2])
  for step, updates in ((0, True), (1, False)):
    periodic = tsoft_jax.tsoft_periodic_update(online, target, state, step, 2, 0.3, 2.0)
    periodic_measured = tsoft_jax.tsoft_periodic_update_with_diagnostics(
      online, target, state, step, 2, 0.3, 2.0
    )
    assert len(periodic) == 2 and len(periodic_measured) == 3
    chex.assert_trees_all_equal(periodic, periodic_measured[:2])
    chex.assert_trees_all_equal(periodic, plain if updates else (target, state))
    # What was measured does not depend on whether the step updates; the rate applied does.
    chex.assert_trees_all_equal(periodic_measured[2].delta2, measured[2].delta2)
    rates = jax.tree.leaves(periodic_measured[2].rate)
    assert all(bool(jnp.all(r > 0)) == updates for r in rates if jnp.size(r))


def test_vmap_over_seeds_equals_a_loop():
  seeds = jnp.arange(5)

  def run(seed):
    key = jax.random.PRNGKey(seed)
    online = random_tree(key)
    target = perturbed(online, jax.random.fold_in(key, 1), 0.1)
    state = tsoft_jax.init_tsoft_state(target, 0.5, sigma2_init=0.01)
    for step in range(3):
      online = perturbed(online, jax.random.fold_in(key, 10 + step), 0.1)
      target, state = tsoft_jax.tsoft_incremental_update(online, target, state, 0.5, 1.0)
    return target, state

  batched = jax.jit(jax.vmap(run))(seeds)
  for i, seed in enumerate(seeds):
    single = run(seed)
    chex.assert_trees_all_close(jax.tree.map(lambda x, i=i: x[i], batched), single, rtol=1e-5)


def test_one_vmap_over_the_four_presets_equals_four_calls():
  names = ["none", "hard", "soft", "t-soft"]
  configs = tsoft_jax.stack_configs(names)
  key = jax.random.PRNGKey(3)
  online0 = random_tree(key)
  target0 = perturbed(online0, jax.random.fold_in(key, 1), 0.1)

  def run(config):
    state = tsoft_jax.init_tsoft_state(target0, config.tau, sigma2_init=0.01)
    online, target = online0, target0
    for step in range(4):
      online = perturbed(online, jax.random.fold_in(key, 10 + step), 0.1)
      target, state = tsoft_jax.tsoft_periodic_update(
        online, target, state, step, config.period, config.tau, config.nu
      )
    return target, state

  batched = jax.jit(jax.vmap(run))(configs)
  for i, name in enumerate(names):
    single = jax.jit(run)(tsoft_jax.preset(name))
    chex.assert_trees_all_close(jax.tree.map(lambda x, i=i: x[i], batched), single, rtol=1e-6)
  # "none" and "hard" (tau = 1) copy; "hard" only every third step (steps 0 and 3).
  none_target = jax.tree.map(lambda x: x[0], batched[0])
  online_last = online0
  for step in range(4):
    online_last = perturbed(online_last, jax.random.fold_in(key, 10 + step), 0.1)
  chex.assert_trees_all_close(none_target, online_last, rtol=1e-6)
  hard_target = jax.tree.map(lambda x: x[1], batched[0])
  chex.assert_trees_all_close(hard_target, online_last, rtol=1e-6)


def test_new_values_do_not_retrace():
  @jax.jit
  @chex.assert_max_traces(n=1)
  def update(online, target, state, tau, nu):
    return tsoft_jax.tsoft_incremental_update(online, target, state, tau, nu)

  online = random_tree(jax.random.PRNGKey(0))
  target = perturbed(online, jax.random.PRNGKey(1), 0.1)
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  for tau, nu in [(0.5, 1.0), (0.1, INF), (1.0, 0.3), (0.7, 10.0)]:
    target, state = update(online, target, state, jnp.float32(tau), jnp.float32(nu))
  chex.clear_trace_counter()


@pytest.mark.parametrize("dtype", [jnp.bfloat16, jnp.float16])
def test_low_precision_targets_keep_their_dtype(dtype):
  online = {"w": jnp.linspace(-1.0, 1.0, 64).reshape(8, 8)}  # float32 online
  target = {"w": jnp.zeros((8, 8), dtype)}
  state = tsoft_jax.init_tsoft_state(target, 0.5, sigma2_init=1.0)
  new_target, new_state = jax.jit(tsoft_jax.tsoft_incremental_update)(
    online, target, state, 0.5, INF
  )
  assert new_target["w"].dtype == dtype
  assert new_state.sigma2["w"].dtype == jnp.float32
  np.testing.assert_allclose(
    np.asarray(new_target["w"], np.float32), 0.5 * np.asarray(online["w"]), atol=1e-2
  )


def test_none_and_zero_size_leaves_pass_through():
  online = {"w": jnp.ones(3), "none": None, "empty": jnp.zeros((0, 4))}
  target = {"w": jnp.zeros(3), "none": None, "empty": jnp.zeros((0, 4))}
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  new_target, new_state = jax.jit(tsoft_jax.tsoft_incremental_update)(
    online, target, state, 0.5, INF
  )
  assert new_target["none"] is None
  assert new_state.rate["none"] is None
  assert new_target["empty"].shape == (0, 4)
  np.testing.assert_allclose(new_target["w"], 0.5)
  np.testing.assert_allclose(new_state.weight_sum["empty"], state.weight_sum["empty"])


def test_only_empty_and_none_leaves():
  target = {"none": None, "empty": jnp.zeros((0,))}
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  new_target, new_state = tsoft_jax.tsoft_incremental_update(target, target, state, 0.5, 1.0)
  chex.assert_trees_all_equal(new_target, target)
  chex.assert_trees_all_equal(new_state, state)


@pytest.mark.parametrize("bad", [jnp.nan, jnp.inf, -jnp.inf])
def test_non_finite_online_leaf_is_skipped(bad):
  target = {"bad": jnp.arange(4.0), "good": jnp.zeros(3)}
  online = {"bad": jnp.arange(4.0).at[2].set(bad) + 1.0, "good": jnp.ones(3)}
  state = tsoft_jax.init_tsoft_state(target, 0.5, sigma2_init=1.0)
  update = jax.jit(tsoft_jax.tsoft_incremental_update)
  new_target, new_state = update(online, target, state, 0.5, 1.0)
  chex.assert_trees_all_equal(new_target["bad"], target["bad"])
  for field in ("weight_sum", "sigma2", "rate"):
    chex.assert_trees_all_equal(getattr(new_state, field)["bad"], getattr(state, field)["bad"])
  assert int(new_state.skipped["bad"]) == 1
  assert int(new_state.skipped["good"]) == 0
  # The good leaf updates exactly as it would alone.
  alone_target, alone_state = update(
      {"good": online["good"]}, {"good": target["good"]},
      jax.tree.map(lambda f: {"good": f["good"]}, state, is_leaf=lambda x: isinstance(x, dict)),
      0.5, 1.0,
  )  # fmt: skip
  chex.assert_trees_all_equal(new_target["good"], alone_target["good"])
  chex.assert_trees_all_equal(new_state.sigma2["good"], alone_state.sigma2["good"])
  # Skips accumulate, and the target never becomes non-finite.
  for _ in range(3):
    new_target, new_state = update(online, new_target, new_state, 0.5, 1.0)
  assert int(new_state.skipped["bad"]) == 4
  assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(new_target))


def test_overflowing_difference_is_skipped_not_propagated():
  big = jnp.finfo(jnp.float32).max
  target = {"w": jnp.full((2,), -big)}
  online = {"w": jnp.full((2,), big)}  # finite, but theta - phi overflows
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  new_target, new_state = tsoft_jax.tsoft_incremental_update(online, target, state, 0.5, 1.0)
  assert bool(jnp.all(jnp.isfinite(new_target["w"])))
  assert int(new_state.skipped["w"]) == 1


# --- bad input --------------------------------------------------------------------------


def _small():
  online = {"dense_1": {"kernel": jnp.ones((2, 3)), "bias": jnp.ones(3)}}
  target = jax.tree.map(jnp.zeros_like, online)
  return online, target, tsoft_jax.init_tsoft_state(target, 0.5)


def test_structure_mismatch_names_the_leaf():
  online, target, state = _small()
  other = {"dense_1": {"kernel": jnp.ones((2, 3)), "scale": jnp.ones(3)}}
  with pytest.raises(ValueError, match=r"\['dense_1'\]\['bias'\]"):
    tsoft_jax.tsoft_incremental_update(other, target, state, 0.5, 1.0)
  wrong_state = tsoft_jax.init_tsoft_state({"x": jnp.ones(1)}, 0.5)
  with pytest.raises(ValueError, match=r"state\.weight_sum"):
    tsoft_jax.tsoft_incremental_update(online, target, wrong_state, 0.5, 1.0)
  with pytest.raises(ValueError, match="None in only one"):
    tsoft_jax.tsoft_incremental_update(
        {"dense_1": {"kernel": online["dense_1"]["kernel"], "bias": None}},
        target, state, 0.5, 1.0,
    )  # fmt: skip


def test_shape_mismatch_names_the_leaf():
  online, target, state = _small()
  online["dense_1"]["kernel"] = jnp.ones((3, 2))
  with pytest.raises(ValueError, match=r"\['dense_1'\]\['kernel'\].*\(3, 2\)"):
    tsoft_jax.tsoft_incremental_update(online, target, state, 0.5, 1.0)


@pytest.mark.parametrize("dtype", [jnp.int32, jnp.bool_])
def test_integer_and_bool_leaves_are_rejected(dtype):
  online, target, state = _small()
  online["dense_1"]["bias"] = jnp.ones(3, dtype)
  with pytest.raises(TypeError, match=r"\['dense_1'\]\['bias'\]"):
    tsoft_jax.tsoft_incremental_update(online, target, state, 0.5, 1.0)
  with pytest.raises(TypeError, match=r"\['dense_1'\]\['bias'\]"):
    tsoft_jax.init_tsoft_state(online, 0.5)


@pytest.mark.parametrize("tau", [0.0, -0.1, 1.5, math.nan, jnp.float32(2.0)])
def test_bad_tau(tau):
  online, target, state = _small()
  with pytest.raises(ValueError, match="tau"):
    tsoft_jax.tsoft_incremental_update(online, target, state, tau, 1.0)
  with pytest.raises(ValueError, match="tau"):
    tsoft_jax.init_tsoft_state(target, tau)


@pytest.mark.parametrize("nu", [0.0, -1.0, math.nan, jnp.float32(-3.0)])
def test_bad_nu(nu):
  online, target, state = _small()
  with pytest.raises(ValueError, match="nu"):
    tsoft_jax.tsoft_incremental_update(online, target, state, 0.5, nu)


def test_non_scalar_hyperparameter_is_rejected():
  online, target, state = _small()
  with pytest.raises(ValueError, match="scalar"):
    tsoft_jax.tsoft_incremental_update(online, target, state, jnp.array([0.5, 0.5]), 1.0)


@pytest.mark.parametrize("period", [0, -3, 1.5])
def test_bad_period(period):
  online, target, state = _small()
  with pytest.raises(ValueError, match="period"):
    tsoft_jax.tsoft_periodic_update(online, target, state, 0, period, 0.5, 1.0)
