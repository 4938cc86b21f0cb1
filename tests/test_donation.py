"""Every state the library returns can be donated to a jitted step (distinct buffers)."""

from typing import Any

import jax
import jax.numpy as jnp
import optax
import pytest

import tsoft_jax

train_state = pytest.importorskip("flax.training.train_state")


def params_tree():
  return {
    "a": {"kernel": jnp.ones((3, 4)), "bias": jnp.zeros(4)},
    "b": {"kernel": jnp.ones((4, 2)), "bias": jnp.zeros(2)},
    "c": None,
  }


def buffer_ids(tree) -> list[int]:
  return [x.unsafe_buffer_pointer() for x in jax.tree.leaves(tree)]


def assert_distinct(tree):
  ids = buffer_ids(tree)
  assert len(ids) == len(set(ids)), "two leaves share one buffer"


@jax.jit
def _drift(params):
  return jax.tree.map(lambda x: x + 0.01, params)


def donated_step():
  def step(online, target, state):
    return tsoft_jax.tsoft_incremental_update(online, target, state, 0.5, 1.0)

  return jax.jit(step, donate_argnums=(1, 2))


def test_fresh_state_has_distinct_buffers_and_can_be_donated():
  online = params_tree()
  target = jax.tree.map(jnp.copy, online)
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  assert_distinct(state)
  step = donated_step()
  for _ in range(4):  # the first call donates the fresh state, later ones returned states
    online = _drift(online)
    target, state = step(online, target, state)
    assert_distinct((target, state))
  assert float(tsoft_jax.tsoft_statistics(state)["rate_mean"]) > 0


def test_vmapped_init_can_be_donated():
  online = jax.vmap(lambda _: params_tree())(jnp.arange(3))
  target = jax.tree.map(jnp.copy, online)
  state = jax.vmap(lambda t: tsoft_jax.init_tsoft_state(t, 0.5))(target)
  assert_distinct(state)
  step = jax.jit(
    jax.vmap(lambda o, t, s: tsoft_jax.tsoft_incremental_update(o, t, s, 0.5, 1.0)),
    donate_argnums=(1, 2),
  )
  for _ in range(3):
    online = _drift(online)
    target, state = step(online, target, state)


def test_periodic_update_and_packed_state_can_be_donated():
  online = params_tree()
  target = jax.tree.map(jnp.copy, online)
  state = tsoft_jax.init_tsoft_state(target, 1.0)
  periodic = jax.jit(
    lambda o, t, s, i: tsoft_jax.tsoft_periodic_update(o, t, s, i, 3, 1.0, 1.0),
    donate_argnums=(1, 2),
  )
  for i in range(5):
    online = _drift(online)
    target, state = periodic(online, target, state, i)

  packed_online = tsoft_jax.pack(online)
  packed = packed_online.layout.pack(target)
  packed_state = tsoft_jax.init_tsoft_state(packed, 0.5)
  assert_distinct(packed_state)
  step = donated_step()
  for _ in range(3):
    packed, packed_state = step(packed_online, packed, packed_state)


def test_flax_train_state_with_target_can_be_donated():
  class TargetTrainState(train_state.TrainState):
    target_params: Any
    tsoft: tsoft_jax.TSoftState

  params = {"w": jnp.ones((3, 2)), "b": jnp.zeros(2)}
  state = TargetTrainState.create(
    apply_fn=lambda p, x: x @ p["w"] + p["b"],
    params=params,
    tx=optax.adam(1e-2),
    target_params=jax.tree.map(jnp.copy, params),
    tsoft=tsoft_jax.init_tsoft_state(params, 0.5),
  )

  @jax.jit
  def _step(state, x):
    grads = jax.grad(lambda p: jnp.sum(state.apply_fn(p, x) ** 2))(state.params)
    state = state.apply_gradients(grads=grads)
    target, tsoft = tsoft_jax.tsoft_incremental_update(
      state.params, state.target_params, state.tsoft, 0.5, 1.0
    )
    return state.replace(target_params=target, tsoft=tsoft)

  step = jax.jit(_step, donate_argnums=0)
  for _ in range(4):
    state = step(state, jnp.ones((5, 3)))
  assert int(state.step) == 4
