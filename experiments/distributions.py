"""The policy distribution: a multivariate diagonal Student-t (docs/algorithm.md §3).

One chi-square draw per sample (not per dimension): a = mu + sigma * x / sqrt(z / nu),
x ~ N(0, I_d), z ~ chi2(nu). The distribution lives in an unbounded space; the
environment gets a_env = low + (high - low) * sigmoid(a), with no Jacobian term in
log pi (as in the authors' code). No maintained JAX library has this distribution.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import digamma, gammaln


class StudentTParams(NamedTuple):
  """A diagonal Student-t: location (..., d), scale (..., d) > 0, one df (...) > 0."""

  loc: jax.Array
  scale: jax.Array
  df: jax.Array


def sample(key: jax.Array, dist: StudentTParams) -> jax.Array:
  """One sample per batch entry, shape (..., d), with one chi2(df) draw shared by all d."""
  key_normal, key_gamma = jax.random.split(key)
  x = jax.random.normal(key_normal, dist.loc.shape, dist.loc.dtype)
  # chi2(nu) = 2 Gamma(nu / 2).
  z = 2.0 * standard_gamma(key_gamma, (dist.df / 2.0).astype(dist.loc.dtype))
  return dist.loc + dist.scale * x / jnp.sqrt(z / dist.df)[..., None]


def standard_gamma(key: jax.Array, alpha: jax.Array) -> jax.Array:
  """Gamma(alpha, 1) draws of alpha's shape, each in a rejection loop of its own.

  `jax.random.gamma` lowers a batch of draws (an array alpha, or any call under `vmap`) as
  one vectorised Marsaglia-Tsang loop, and on XLA:CPU (jax 0.10.2) that loop can run
  forever: it stopped Ant's 1,500-episode study at agent step 751,882, and three of that
  step's (key, alpha) pairs reproduce it (`tests/gamma_vmap_hang.py`). Here every draw
  runs the unbatched loop (`lax.map`, also under `vmap`). For a scalar alpha the draw is
  `jax.random.gamma(key, alpha)`'s, bit for bit, batched or not; for an array alpha the key
  is split into one key per element first (other values than `jax.random.gamma`'s, from the
  same distribution).
  """
  alpha = jnp.asarray(alpha)
  if alpha.ndim == 0:
    return _scalar_gamma(key, alpha)
  keys = jax.random.split(key, alpha.size)
  return jax.lax.map(lambda ka: _scalar_gamma(*ka), (keys, alpha.reshape(-1))).reshape(alpha.shape)


@jax.custom_batching.custom_vmap
def _scalar_gamma(key: jax.Array, alpha: jax.Array) -> jax.Array:
  return jax.random.gamma(key, alpha)


@_scalar_gamma.def_vmap
def _scalar_gamma_vmap(axis_size, in_batched, key, alpha):
  key_batched, alpha_batched = in_batched
  if not key_batched:
    key = jnp.broadcast_to(key, (axis_size, *jnp.shape(key)))
  if not alpha_batched:
    alpha = jnp.broadcast_to(alpha, (axis_size, *jnp.shape(alpha)))
  return jax.lax.map(lambda ka: _scalar_gamma(*ka), (key, alpha)), True


def log_prob(dist: StudentTParams, action: jax.Array) -> jax.Array:
  """log pi(a): the multivariate t density with shape matrix diag(scale^2).

  log pi = -(nu + d)/2 log(1 + |(a - mu)/sigma|^2 / nu) - sum log sigma
           - d/2 log(nu pi) - lgamma(nu/2) + lgamma((nu + d)/2)
  """
  d = dist.loc.shape[-1]
  nu = dist.df
  maha = jnp.sum(jnp.square((action - dist.loc) / dist.scale), axis=-1)
  return (
    -0.5 * (nu + d) * jnp.log1p(maha / nu)
    - jnp.sum(jnp.log(dist.scale), axis=-1)
    - 0.5 * d * jnp.log(nu * jnp.pi)
    - gammaln(0.5 * nu)
    + gammaln(0.5 * (nu + d))
  )


def entropy(dist: StudentTParams) -> jax.Array:
  """The differential entropy of the multivariate t with shape diag(scale^2)."""
  d = dist.loc.shape[-1]
  nu = dist.df
  return (
    jnp.sum(jnp.log(dist.scale), axis=-1)
    + 0.5 * d * jnp.log(nu * jnp.pi)
    + gammaln(0.5 * nu)
    - gammaln(0.5 * (nu + d))
    + 0.5 * (nu + d) * (digamma(0.5 * (nu + d)) - digamma(0.5 * nu))
  )


def kl(p: StudentTParams, q: StudentTParams) -> jax.Array:
  """KL(p || q), the normal-gamma approximation of the authors' code (docs/algorithm.md §4.6).

  The Gaussian KL of the locations and scales plus the KL of the Gamma(nu/2, nu/2)
  mixing distributions; both are >= 0 and vanish for p = q:

    1/2 sum_k [q_k + (mu_p - mu_q)^2 / sigma_q^2 - 1 - log q_k],  q_k = sigma_p^2 / sigma_q^2
    + 1/2 [nu_q log(nu_p/nu_q) - 2 (lgamma(nu_p/2) - lgamma(nu_q/2))
           + (nu_p - nu_q)(digamma(nu_p/2) - 1)]
  """
  ratio = jnp.square(p.scale / q.scale)
  gaussian = 0.5 * jnp.sum(
    ratio + jnp.square((p.loc - q.loc) / q.scale) - 1.0 - jnp.log(ratio), axis=-1
  )
  nu_p, nu_q = p.df, q.df
  mixing = 0.5 * (
    nu_q * jnp.log(nu_p / nu_q)
    - 2.0 * (gammaln(0.5 * nu_p) - gammaln(0.5 * nu_q))
    + (nu_p - nu_q) * (digamma(0.5 * nu_p) - 1.0)
  )
  return gaussian + mixing


def to_env_action(action: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
  """Maps an unbounded action into [low, high]: low + (high - low) * sigmoid(a)."""
  return low + (high - low) * jax.nn.sigmoid(action)
