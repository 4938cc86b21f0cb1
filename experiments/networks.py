"""The value and policy networks of the paper (docs/algorithm.md §2), in Flax linen.

Separate trunks, nothing shared: L blocks of Dense(N) -> LayerNorm (no learnable
scale or bias) -> Swish. The value head is Dense(1); the policy heads give the
location mu, the scale sigma = softplus(.) + min_scale and one degrees-of-freedom
nu_pi = softplus(.) + min_df shared by all action dimensions. Every Dense layer is
initialised as PyTorch's `nn.Linear`: kernel and bias uniform in +-1/sqrt(fan_in).
Parameter trees are plain pytrees, so agents can be vmapped.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from experiments.config import NetworkConfig
from experiments.distributions import StudentTParams


def torch_uniform(fan_in: int):
  """PyTorch's Linear default: uniform in [-1/sqrt(fan_in), 1/sqrt(fan_in)]."""
  bound = 1.0 / jnp.sqrt(jnp.asarray(fan_in, jnp.float32))

  def init(key, shape, dtype=jnp.float32):
    return jax.random.uniform(key, shape, dtype, minval=-bound, maxval=bound)

  return init


class TorchDense(nn.Module):
  """Dense with PyTorch's default initialisation of kernel *and* bias."""

  features: int

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    fan_in = x.shape[-1]
    kernel = self.param("kernel", torch_uniform(fan_in), (fan_in, self.features))
    bias = self.param("bias", torch_uniform(fan_in), (self.features,))
    return dense(x, kernel, bias)


@jax.custom_vjp
def dense(x: jax.Array, kernel: jax.Array, bias: jax.Array) -> jax.Array:
  """x @ kernel + bias, whose kernel gradient for one input is an outer product.

  The same numbers as autodiff's; but where autodiff computes the kernel gradient of a
  single input as a transposed product (an (out, in) array that XLA:CPU then copies
  into the kernel's layout on every step), this writes x_i * g_j in the kernel's own
  layout, which XLA fuses into the kernels that consume it.
  """
  return x @ kernel + bias


def _dense_fwd(x, kernel, bias):
  return x @ kernel + bias, (x, kernel)


def _dense_bwd(residuals, g):
  x, kernel = residuals
  if x.ndim == 1:
    kernel_grad = x[:, None] * g[None, :]
    bias_grad = g
  else:
    batch = x.reshape(-1, x.shape[-1])
    grads = g.reshape(-1, g.shape[-1])
    kernel_grad = batch.T @ grads
    bias_grad = jnp.sum(grads, axis=0)
  return g @ kernel.T, kernel_grad, bias_grad


dense.defvjp(_dense_fwd, _dense_bwd)


class Trunk(nn.Module):
  """L x [Dense(N) -> LayerNorm(no scale, no bias) -> Swish]."""

  config: NetworkConfig

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    for i in range(self.config.hidden_layers):
      x = TorchDense(self.config.hidden_units, name=f"dense_{i}")(x)
      x = nn.LayerNorm(
        epsilon=self.config.layer_norm_eps, use_scale=False, use_bias=False, name=f"norm_{i}"
      )(x)
      x = nn.swish(x)
    return x


class ValueNetwork(nn.Module):
  """V(s): the trunk and a Dense(1) head, no activation. Returns shape `batch`."""

  config: NetworkConfig = NetworkConfig()

  @nn.compact
  def __call__(self, obs: jax.Array) -> jax.Array:
    return TorchDense(1, name="value")(Trunk(self.config, name="trunk")(obs))[..., 0]


class PolicyNetwork(nn.Module):
  """pi(.|s): the trunk and three heads (mu, sigma, nu_pi)."""

  action_size: int
  config: NetworkConfig = NetworkConfig()

  @nn.compact
  def __call__(self, obs: jax.Array) -> StudentTParams:
    h = Trunk(self.config, name="trunk")(obs)
    loc = TorchDense(self.action_size, name="loc")(h)
    scale = nn.softplus(TorchDense(self.action_size, name="scale")(h)) + self.config.min_scale
    df = nn.softplus(TorchDense(1, name="df")(h))[..., 0] + self.config.min_df
    return StudentTParams(loc, scale, df)
