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
  z = 2.0 * jax.random.gamma(key_gamma, dist.df / 2.0, dtype=dist.loc.dtype)
  return dist.loc + dist.scale * x / jnp.sqrt(z / dist.df)[..., None]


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
