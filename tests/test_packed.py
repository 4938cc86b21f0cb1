"""The packed layout: pack/unpack, and the packed t-soft update against the pytree update."""

import dataclasses
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tsoft_jax

nn = pytest.importorskip("flax.linen")
nnx = pytest.importorskip("flax.nnx")

RTOL, ATOL = 1e-6, 1e-7


def small_tree(key, dtype=jnp.float32):
  k1, k2, k3 = jax.random.split(key, 3)
  return {
    "dense": {
      "kernel": jax.random.normal(k1, (5, 7)).astype(dtype),
      "bias": jax.random.normal(k2, (7,)).astype(dtype),
    },
    "none": None,
    "empty": jnp.zeros((0, 3), dtype),
    "scale": jax.random.normal(k3, ()).astype(dtype),
  }


def drift(tree, key, scale=0.1):
  leaves, treedef = jax.tree.flatten(tree, is_leaf=lambda x: x is None)
  keys = jax.random.split(key, len(leaves))
  return jax.tree.unflatten(
    treedef,
    [
      None if x is None else (x + scale * jax.random.normal(k, x.shape)).astype(x.dtype)
      for x, k in zip(leaves, keys, strict=True)
    ],
  )


def assert_packed_matches(layout, packed_target, packed_state, target, state):
  unpacked = packed_target.unpack()
  chex.assert_trees_all_close(unpacked, target, rtol=RTOL, atol=ATOL)
  jax.tree.map(lambda a, b: np.testing.assert_equal(a.dtype, b.dtype), unpacked, target)
  as_tree = layout.state_to_tree(packed_state)
  for field in ("weight_sum", "sigma2", "rate"):
    chex.assert_trees_all_close(
      getattr(as_tree, field), getattr(state, field), rtol=RTOL, atol=1e-12
    )
  chex.assert_trees_all_equal(as_tree.skipped, state.skipped)


update = jax.jit(tsoft_jax.tsoft_incremental_update)
update_measured = jax.jit(tsoft_jax.tsoft_incremental_update_with_diagnostics)


def run_both(online_seq, target, tau, nu, width=8):
  """The pytree and packed updates over a sequence of online trees, compared each step."""
  state = tsoft_jax.init_tsoft_state(target, tau)
  packed = tsoft_jax.pack(target, width=width)
  layout = packed.layout
  packed_state = tsoft_jax.init_tsoft_state(packed, tau)
  for online in online_seq:
    target, state, diag = update_measured(online, target, state, tau, nu)
    packed, packed_state, packed_diag = update_measured(
      layout.pack(online), packed, packed_state, tau, nu
    )
    assert_packed_matches(layout, packed, packed_state, target, state)
    for mine, theirs in zip(packed_diag, diag, strict=True):
      leaves = [x for x in jax.tree.leaves(theirs) if x is not None]
      np.testing.assert_allclose(mine, jnp.stack(leaves), rtol=RTOL, atol=1e-12)
  return target, state, packed, packed_state


def test_pack_unpack_round_trip_is_exact():
  tree = small_tree(jax.random.PRNGKey(0))
  packed = tsoft_jax.pack(tree, width=4)
  layout = packed.layout
  assert layout.paths == ("['dense']['bias']", "['dense']['kernel']", "['empty']", "['scale']")
  assert layout.row_counts == (2, 9, 0, 1)
  assert layout.row_starts == (0, 2, 11, 11)
  assert packed.buffer.shape == (12, 4) == layout.shape
  chex.assert_trees_all_equal(packed.unpack(), tree)
  # Padding is zero: the kernel's 35 values leave one zero in its last row.
  np.testing.assert_array_equal(packed.buffer[10, 3:], 0.0)
  np.testing.assert_array_equal(packed.buffer[1, 3:], 0.0)
  # Under jit too, and a second tree with the same layout.
  other = drift(tree, jax.random.PRNGKey(1))
  chex.assert_trees_all_equal(jax.jit(lambda t: layout.pack(t).unpack())(other), other)


def test_pack_errors_are_clear():
  tree = small_tree(jax.random.PRNGKey(0))
  layout = tsoft_jax.pack(tree).layout
  with pytest.raises(ValueError, match=r"\['dense'\]\['kernel'\]"):
    bad = dict(tree, dense={"kernel": jnp.zeros((2, 2)), "bias": tree["dense"]["bias"]})
    layout.pack(bad)
  with pytest.raises(ValueError, match="structure"):
    layout.pack({"a": jnp.zeros(3)})
  with pytest.raises(ValueError, match="dtype="):
    tsoft_jax.pack({"a": jnp.zeros(3), "b": jnp.zeros(3, jnp.bfloat16)})
  with pytest.raises(TypeError, match="floating"):
    tsoft_jax.pack({"a": jnp.zeros(3, jnp.int32)})
  with pytest.raises(ValueError, match="width"):
    tsoft_jax.pack(tree, width=0)
  with pytest.raises(ValueError, match="vmap"):
    layout.unpack(jnp.zeros((2, *layout.shape)))
  mixed = tsoft_jax.pack({"a": jnp.zeros(3), "b": jnp.zeros(3, jnp.bfloat16)}, dtype=jnp.float32)
  assert mixed.dtype == jnp.float32


def test_packed_agrees_with_pytree_over_many_steps_tsoft_and_soft():
  key = jax.random.PRNGKey(0)
  target = small_tree(key)
  seq = [drift(target, jax.random.fold_in(key, i), 0.1 * (1 + i % 3)) for i in range(40)]
  for nu in (1.0, math.inf, 0.1):
    run_both(seq, target, 0.5, nu)
  run_both(seq[:5], target, 1.0, 1.0)  # hard: a copy


def test_packed_bf16_target_keeps_dtype():
  key = jax.random.PRNGKey(3)
  target = small_tree(key, jnp.bfloat16)
  seq = [drift(jax.tree.map(lambda x: x, small_tree(key)), jax.random.fold_in(key, i))
         for i in range(10)]  # fmt: skip
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  packed = tsoft_jax.pack(target, width=8)
  packed_state = tsoft_jax.init_tsoft_state(packed, 0.5)
  for online in seq:
    target, state = update(online, target, state, 0.5, 1.0)
    packed, packed_state = update(packed.layout.pack(online), packed, packed_state, 0.5, 1.0)
    assert packed.dtype == jnp.bfloat16 and packed.layout.pack(online).dtype == jnp.float32
    chex.assert_trees_all_close(packed.unpack(), target, rtol=1e-2)  # bf16 rounding
    chex.assert_trees_all_close(
      packed.layout.state_to_tree(packed_state).rate, state.rate, rtol=1e-6
    )


def test_packed_nan_leaf_is_skipped_like_the_pytree():
  key = jax.random.PRNGKey(4)
  target = small_tree(key)
  bad = drift(target, key)
  bad["dense"]["kernel"] = bad["dense"]["kernel"].at[0, 0].set(jnp.nan)
  bad["scale"] = jnp.asarray(jnp.inf)
  _, _, packed, packed_state = run_both([drift(target, key), bad, drift(target, key)], target,
                                            0.5, 1.0)  # fmt: skip
  assert int(tsoft_jax.tsoft_statistics(packed_state)["skipped"]) == 2
  assert bool(jnp.all(jnp.isfinite(packed.buffer)))


def test_packed_linen_and_nnx_trees(make_nnx_net):
  class MLP(nn.Module):
    @nn.compact
    def __call__(self, x):
      x = nn.Dense(8)(x)
      x = nn.LayerNorm()(x)
      return nn.Dense(1)(nn.swish(x))

  model = MLP()
  target = model.init(jax.random.PRNGKey(0), jnp.ones((1, 3)))["params"]
  seq = [drift(target, jax.random.PRNGKey(i)) for i in range(10)]
  *_, packed, _ = run_both(seq, target, 0.5, 1.0, width=16)
  model.apply({"params": packed.unpack()}, jnp.ones((2, 3)))

  net = make_nnx_net(0)
  target = nnx.state(net, nnx.Param)
  seq = [drift(target, jax.random.PRNGKey(i)) for i in range(10)]
  *_, packed, _ = run_both(seq, target, 0.5, 1.0)
  nnx.update(net, packed.unpack())
  assert net(jnp.ones((2, 3))).shape == (2, 1)


def test_packed_presets_in_one_vmap_match_pytree():
  key = jax.random.PRNGKey(5)
  target = small_tree(key)
  layout = tsoft_jax.pack(target, width=8).layout
  methods = tsoft_jax.stack_configs(["none", "hard", "soft", "t-soft"])
  seq = [drift(target, jax.random.fold_in(key, i)) for i in range(7)]

  def run(method, packed):
    def body(carry, online):
      tgt, st = carry
      step = jnp.asarray(online[1], jnp.int32)
      tgt, st = tsoft_jax.tsoft_periodic_update(
        online[0], tgt, st, step, method.period, method.tau, method.nu
      )
      return (tgt, st), None

    state = tsoft_jax.init_tsoft_state(target, method.tau)
    tree_online = jax.tree.map(
      lambda *x: None if x[0] is None else jnp.stack(x), *seq, is_leaf=lambda x: x is None
    )
    if packed:
      state = layout.state_from_tree(state)
      tree_online = jax.vmap(lambda t: layout.pack(t))(tree_online)
      start = layout.pack(target)
    else:
      start = target
    steps = jnp.arange(1, len(seq) + 1)
    return jax.lax.scan(body, (start, state), (tree_online, steps))[0]

  tree_t, tree_s = jax.jit(jax.vmap(lambda m: run(m, False)))(methods)
  packed_t, packed_s = jax.jit(jax.vmap(lambda m: run(m, True)))(methods)
  unpacked = jax.vmap(lambda b: layout.unpack(b))(packed_t.buffer)
  chex.assert_trees_all_close(unpacked, tree_t, rtol=RTOL, atol=ATOL)
  chex.assert_trees_all_close(
    layout.state_to_tree(packed_s).rate, tree_s.rate, rtol=RTOL, atol=1e-12
  )
  # hard (index 1) copies at steps 3 and 6 only: the target is online step 6.
  chex.assert_trees_all_close(jax.tree.map(lambda x: x[1], unpacked), seq[5], rtol=1e-6)


def test_packed_periodic_diagnostics_every_step():
  key = jax.random.PRNGKey(6)
  target = small_tree(key)
  packed = tsoft_jax.pack(target, width=8)
  online = packed.layout.pack(drift(target, key))
  state = tsoft_jax.init_tsoft_state(packed, 1.0)
  kept, _, diag = tsoft_jax.tsoft_periodic_update_with_diagnostics(
    online, packed, state, 1, 3, 1.0, math.inf
  )
  chex.assert_trees_all_equal(kept.buffer, packed.buffer)
  expected = jnp.mean(jnp.abs(online.unpack()["dense"]["kernel"] - target["dense"]["kernel"]))
  np.testing.assert_allclose(diag.mean_abs_diff[packed.layout.leaf_index("['dense']['kernel']")],
                             expected, rtol=1e-6)  # fmt: skip
  divergence = tsoft_jax.network_divergence(packed.layout, diag)
  flat = lambda t: jnp.concatenate([jnp.ravel(x) for x in jax.tree.leaves(t) if x is not None])
  np.testing.assert_allclose(
    divergence, jnp.mean(jnp.abs(flat(online.unpack()) - flat(target))), rtol=1e-6
  )


def test_packed_errors():
  target = small_tree(jax.random.PRNGKey(0))
  packed = tsoft_jax.pack(target, width=8)
  state = tsoft_jax.init_tsoft_state(packed, 0.5)
  with pytest.raises(TypeError, match="both"):
    tsoft_jax.tsoft_incremental_update(target, packed, state, 0.5, 1.0)
  with pytest.raises(TypeError, match="PackedTSoftState"):
    tsoft_jax.tsoft_incremental_update(
      packed, packed, tsoft_jax.init_tsoft_state(target, 0.5), 0.5, 1.0
    )
  with pytest.raises(ValueError, match="different layouts"):
    tsoft_jax.tsoft_incremental_update(tsoft_jax.pack(target, width=4), packed, state, 0.5, 1.0)
  with pytest.raises(TypeError, match="TSoftState"):
    tsoft_jax.tsoft_incremental_update(target, target, state, 0.5, 1.0)
  with pytest.raises(ValueError, match="tau"):
    tsoft_jax.tsoft_incremental_update(packed, packed, state, 1.5, 1.0)


def test_packed_with_optax_and_state_round_trip():
  """An optax optimiser runs on the packed buffer directly; padding stays zero."""
  key = jax.random.PRNGKey(7)
  params = tsoft_jax.pack(small_tree(key), width=8)
  target = params
  opt = optax.adam(1e-2)
  opt_state = opt.init(params)
  tstate = tsoft_jax.init_tsoft_state(target, 0.5)

  def loss(p):
    tree = p.unpack()
    return jnp.sum(tree["dense"]["kernel"] ** 2) + jnp.sum(tree["scale"] ** 2)

  @jax.jit
  def step(params, target, opt_state, tstate):
    grads = jax.grad(loss)(params)
    updates, opt_state = opt.update(grads, opt_state, params)
    params = optax.apply_updates(params, updates)
    target, tstate = tsoft_jax.tsoft_incremental_update(params, target, tstate, 0.5, 1.0)
    return params, target, opt_state, tstate

  for _ in range(5):
    params, target, opt_state, tstate = step(params, target, opt_state, tstate)
  repacked = params.layout.pack(params.unpack())
  chex.assert_trees_all_equal(repacked.buffer, params.buffer)  # padding is still zero
  layout = params.layout
  back = layout.state_from_tree(layout.state_to_tree(tstate))
  chex.assert_trees_all_equal(back, tstate)


@dataclasses.dataclass(frozen=True)
class LeafSpec:
  shape: tuple


@settings(max_examples=25, deadline=None)
@given(
  st.lists(
    st.one_of(st.none(), st.lists(st.integers(0, 9), max_size=3).map(tuple).map(LeafSpec)),
    min_size=1,
    max_size=5,
  ),
  st.sampled_from([1, 3, 16]),
  st.integers(0, 2**31 - 1),
)
def test_property_packed_matches_pytree(specs, width, seed):
  # NumPy draws the values: jax.random would compile a sampler for every new leaf shape.
  rng = np.random.default_rng(seed)
  normal = lambda shape: jnp.asarray(rng.standard_normal(shape, np.float32))
  target = {
    f"leaf_{i}": None if spec is None else normal(spec.shape) for i, spec in enumerate(specs)
  }
  packed = tsoft_jax.pack(target, width=width)
  chex.assert_trees_all_equal(packed.unpack(), target)
  online = jax.tree.map(lambda x: x + 0.1 * normal(x.shape), target)
  state = tsoft_jax.init_tsoft_state(target, 0.5)
  new_target, new_state = tsoft_jax.tsoft_incremental_update(online, target, state, 0.5, 1.0)
  new_packed, new_packed_state = tsoft_jax.tsoft_incremental_update(
    packed.layout.pack(online), packed, tsoft_jax.init_tsoft_state(packed, 0.5), 0.5, 1.0
  )
  assert_packed_matches(packed.layout, new_packed, new_packed_state, new_target, new_state)
