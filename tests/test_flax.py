"""The update on Flax parameter trees: linen `params` and NNX `nnx.state(model, nnx.Param)`."""

import chex
import jax
import jax.numpy as jnp
import optax
import pytest

import tsoft_jax

nn = pytest.importorskip("flax.linen")
nnx = pytest.importorskip("flax.nnx")


class MLP(nn.Module):
  @nn.compact
  def __call__(self, x):
    x = nn.Dense(8, name="dense_0")(x)
    x = nn.LayerNorm(use_scale=False, use_bias=False)(x)
    return nn.Dense(1, name="dense_1")(nn.swish(x))


def test_linen_params_tree():
  model = MLP()
  online = model.init(jax.random.PRNGKey(0), jnp.ones((1, 3)))["params"]
  target = model.init(jax.random.PRNGKey(1), jnp.ones((1, 3)))["params"]
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  new_target, new_state = jax.jit(tsoft_jax.tsoft_incremental_update)(
    online, target, state, 0.5, float("inf")
  )
  chex.assert_trees_all_close(new_target, optax.incremental_update(online, target, 0.5))
  assert set(new_state.rate) == {"dense_0", "dense_1"}
  model.apply({"params": new_target}, jnp.ones((2, 3)))  # still a valid params tree
  with pytest.raises(ValueError, match=r"\['dense_1'\]\['kernel'\]"):
    bad = jax.tree.map(lambda x: x, online)
    bad["dense_1"]["kernel"] = jnp.ones((3, 3))
    tsoft_jax.tsoft_incremental_update(bad, target, state, 0.5, 1.0)


def test_nnx_param_state(make_nnx_net):
  online_model = make_nnx_net(0)
  target_model = make_nnx_net(1)
  online = nnx.state(online_model, nnx.Param)
  target = nnx.state(target_model, nnx.Param)
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  new_target, new_state = jax.jit(tsoft_jax.tsoft_incremental_update)(
    online, target, state, 0.5, 1.0
  )
  nnx.update(target_model, new_target)
  assert target_model(jnp.ones((2, 3))).shape == (2, 1)
  stats = tsoft_jax.tsoft_statistics(new_state)
  assert 0.0 < float(stats["rate_min"]) <= float(stats["rate_max"]) <= 1.0


def test_flax_train_state_quick_start():
  # The TrainState example of docs/usage.md, on a tiny linen model.
  from typing import Any

  from flax.training import train_state

  class TargetTrainState(train_state.TrainState):
    target_params: Any
    tsoft: tsoft_jax.TSoftState

  model = MLP()
  params = model.init(jax.random.PRNGKey(0), jnp.ones((1, 3)))["params"]
  state = TargetTrainState.create(
    apply_fn=model.apply,
    params=params,
    tx=optax.adam(1e-2),
    target_params=params,
    tsoft=tsoft_jax.init_tsoft_state(params, 0.5),
  )

  def update_target(state, tau=0.5, nu=1.0):
    target, tsoft = tsoft_jax.tsoft_incremental_update(
      state.params, state.target_params, state.tsoft, tau, nu
    )
    return state.replace(target_params=target, tsoft=tsoft)

  @jax.jit
  def train_step(state, x):
    loss = lambda p: jnp.mean((state.apply_fn({"params": p}, x) - 1.0) ** 2)
    state = state.apply_gradients(grads=jax.grad(loss)(state.params))
    return update_target(state)

  for _ in range(20):
    state = train_step(state, jnp.ones((4, 3)))
  moved = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), state.target_params, params)
  assert max(jax.tree.leaves(moved)) > 0.0  # the target followed the online net
  assert int(tsoft_jax.tsoft_statistics(state.tsoft)["skipped"]) == 0
