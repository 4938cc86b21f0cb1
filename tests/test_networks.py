"""The value and policy networks (docs/algorithm.md §2)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from experiments.config import NetworkConfig
from experiments.networks import PolicyNetwork, ValueNetwork


def test_value_network_structure_and_init():
  net = ValueNetwork(NetworkConfig())
  params = net.init(jax.random.PRNGKey(0), jnp.zeros((1, 28)))["params"]
  assert set(params) == {"trunk", "value"}
  assert set(params["trunk"]) == {f"dense_{i}" for i in range(5)}  # LayerNorm has no params
  assert params["trunk"]["dense_0"]["kernel"].shape == (28, 100)
  assert params["trunk"]["dense_4"]["kernel"].shape == (100, 100)
  assert params["value"]["kernel"].shape == (100, 1)
  assert sum(x.size for x in jax.tree.leaves(params)) == 28 * 100 + 100 + 4 * 10100 + 101
  for layer, fan_in in [(params["trunk"]["dense_0"], 28), (params["trunk"]["dense_3"], 100)]:
    bound = 1 / np.sqrt(fan_in)
    for leaf in (layer["kernel"], layer["bias"]):  # PyTorch: bias uniform too, same bound
      assert float(jnp.max(jnp.abs(leaf))) <= bound
      assert float(jnp.max(jnp.abs(leaf))) > 0.8 * bound
  assert net.apply({"params": params}, jnp.ones((7, 28))).shape == (7,)


def test_policy_network_heads():
  net = PolicyNetwork(action_size=3, config=NetworkConfig(hidden_layers=2, hidden_units=16))
  params = net.init(jax.random.PRNGKey(0), jnp.zeros((1, 5)))["params"]
  assert set(params) == {"trunk", "loc", "scale", "df"}
  assert set(params["trunk"]) == {"dense_0", "dense_1"}
  dist = net.apply({"params": params}, 100 * jax.random.normal(jax.random.PRNGKey(1), (64, 5)))
  assert dist.loc.shape == (64, 3) and dist.scale.shape == (64, 3) and dist.df.shape == (64,)
  assert bool(jnp.all(dist.scale >= 1e-8)) and bool(jnp.all(dist.df >= 2.0))
  again = net.init(jax.random.PRNGKey(0), jnp.zeros((1, 5)))["params"]
  assert all(
    bool(jnp.all(a == b))
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(again), strict=True)
  )


def test_trunk_is_layer_normed_swish():
  # After LayerNorm without scale/bias, each pre-activation row has mean 0 and variance 1.
  config = NetworkConfig(hidden_layers=1, hidden_units=32)
  net = ValueNetwork(config)
  params = net.init(jax.random.PRNGKey(0), jnp.zeros((1, 4)))["params"]
  x = jax.random.normal(jax.random.PRNGKey(1), (10, 4))
  dense = params["trunk"]["dense_0"]
  pre = x @ dense["kernel"] + dense["bias"]
  normed = (pre - pre.mean(-1, keepdims=True)) / jnp.sqrt(pre.var(-1, keepdims=True) + 1e-5)
  expected = jax.nn.swish(normed) @ params["value"]["kernel"][:, 0] + params["value"]["bias"][0]
  np.testing.assert_allclose(net.apply({"params": params}, x), expected, rtol=1e-4, atol=1e-5)


def test_parameter_trees_vmap_over_agents():
  net = ValueNetwork(NetworkConfig(hidden_layers=2, hidden_units=8))
  init = jax.vmap(lambda k: net.init(k, jnp.zeros((1, 3)))["params"])
  params = init(jax.random.split(jax.random.PRNGKey(0), 4))
  assert params["trunk"]["dense_0"]["kernel"].shape == (4, 3, 8)
  out = jax.vmap(lambda p: net.apply({"params": p}, jnp.ones((2, 3))))(params)
  assert out.shape == (4, 2)
  assert float(jnp.std(out[:, 0])) > 0  # different seeds, different networks


def test_dense_gradients_are_autodiffs_for_one_input_and_for_a_batch():
  from experiments.networks import dense

  key_x, key_w, key_b, key_g = jax.random.split(jax.random.PRNGKey(3), 4)
  kernel = jax.random.normal(key_w, (5, 3))
  bias = jax.random.normal(key_b, (3,))
  for shape in [(5,), (4, 5), (2, 3, 5)]:
    x = jax.random.normal(key_x, shape)
    probe = jax.random.normal(key_g, (*shape[:-1], 3))
    loss = lambda f, x, w, b, probe=probe: jnp.sum(jnp.sin(f(x, w, b)) * probe)
    ours = jax.grad(functools.partial(loss, dense), argnums=(0, 1, 2))(x, kernel, bias)
    plain = jax.grad(functools.partial(loss, lambda x, w, b: x @ w + b), argnums=(0, 1, 2))(
      x, kernel, bias
    )
    for a, b in zip(ours, plain, strict=True):
      np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(dense(x, kernel, bias), x @ kernel + bias, rtol=1e-6)
  # Under vmap (the trainer's agents) the one-input rule is batched as it should be.
  xs = jax.random.normal(key_x, (6, 5))
  per = jax.vmap(jax.grad(lambda x: jnp.sum(dense(x, kernel, bias) ** 2)))(xs)
  ref = jax.vmap(jax.grad(lambda x: jnp.sum((x @ kernel + bias) ** 2)))(xs)
  np.testing.assert_allclose(per, ref, rtol=1e-5)
