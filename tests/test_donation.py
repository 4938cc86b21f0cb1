"""Every state the library returns can be donated to a jitted step (distinct buffers)."""

from typing import Any

import chex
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


def assert_donated_run_matches_plain(step, online, target, state, steps=3, **args):
  """Runs `step` donating (target, state) and, on copies, without; same numbers, inputs freed."""
  plain = jax.jit(step)
  donated = jax.jit(step, donate_argnums=(1, 2))
  copy = lambda tree: jax.tree.map(jnp.copy, tree)
  ref_target, ref_state = copy(target), copy(state)
  for i in range(steps):
    online = _drift(online)
    extra = {k: v(i) for k, v in args.items()}
    ref_target, ref_state = plain(online, ref_target, ref_state, **extra)
    given = jax.tree.leaves((target, state))
    target, state = donated(online, target, state, **extra)
    assert all(x.is_deleted() for x in given), "an input was not donated"
    chex.assert_trees_all_equal((target, state), (ref_target, ref_state))
  return target, state


def test_vmapped_init_can_be_donated():
  online = jax.vmap(lambda _: params_tree())(jnp.arange(3))
  target = jax.tree.map(jnp.copy, online)
  state = jax.vmap(lambda t: tsoft_jax.init_tsoft_state(t, 0.5))(target)
  assert_distinct(state)
  step = jax.vmap(lambda o, t, s: tsoft_jax.tsoft_incremental_update(o, t, s, 0.5, 1.0))
  target, state = assert_donated_run_matches_plain(step, online, target, state)
  assert jax.tree.leaves(state.rate)[0].shape == (3,)


def test_periodic_update_and_packed_state_can_be_donated():
  online = params_tree()
  target = jax.tree.map(jnp.copy, online)
  state = tsoft_jax.init_tsoft_state(target, 1.0)

  def periodic(o, t, s, i):
    return tsoft_jax.tsoft_periodic_update(o, t, s, i, 3, 1.0, 1.0)

  target, state = assert_donated_run_matches_plain(
    periodic, online, target, state, steps=5, i=lambda i: i
  )
  # Hard updates at steps 0 and 3 only: the target is the online tree of step 3.
  expected = jax.tree.map(lambda x: x + 0.04, online)
  chex.assert_trees_all_close(target, expected, rtol=1e-6)

  packed_online = tsoft_jax.pack(_drift(online))
  packed = packed_online.layout.pack(target)
  packed_state = tsoft_jax.init_tsoft_state(packed, 0.5)
  assert_distinct(packed_state)

  def packed_step(o, t, s):
    return tsoft_jax.tsoft_incremental_update(o, t, s, 0.5, 1.0)

  assert_donated_run_matches_plain(packed_step, packed_online, packed, packed_state)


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
  plain = jax.tree.map(jnp.copy, state)
  for _ in range(4):
    given = [x for x in jax.tree.leaves(state) if isinstance(x, jax.Array)]
    state = step(state, jnp.ones((5, 3)))
    assert given and all(x.is_deleted() for x in given)
    plain = _step(plain, jnp.ones((5, 3)))
  assert int(state.step) == 4
  chex.assert_trees_all_equal(state.target_params, plain.target_params)
