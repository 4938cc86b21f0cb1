"""The diagonal Student-t policy against scipy and theory."""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from experiments import distributions as D
from tests.gamma_vmap_hang import ALPHA, KEYS


def make(loc, scale, df):
  return D.StudentTParams(jnp.asarray(loc), jnp.asarray(scale), jnp.asarray(df))


@pytest.mark.parametrize("d,df", [(1, 2.5), (3, 4.0), (8, 30.0)])
def test_log_prob_and_entropy_match_scipy(d, df):
  rng = np.random.default_rng(d)
  loc = rng.normal(size=d)
  scale = rng.uniform(0.2, 2.0, size=d)
  dist = make(loc, scale, df)
  ref = stats.multivariate_t(loc=loc, shape=np.diag(scale**2), df=df)
  actions = rng.normal(size=(5, d)) * 3
  got = jax.vmap(lambda a: D.log_prob(dist, a))(jnp.asarray(actions))
  np.testing.assert_allclose(got, ref.logpdf(actions), rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(D.entropy(dist), ref.entropy(), rtol=1e-5)


def test_log_prob_batches_over_leading_axes():
  dist = make(jnp.zeros((4, 2)), jnp.ones((4, 2)), jnp.full((4,), 3.0))
  assert D.log_prob(dist, jnp.ones((4, 2))).shape == (4,)
  assert D.entropy(dist).shape == (4,)


def test_sampling_moments_and_one_chi2_draw_per_sample():
  df, n = 10.0, 400_000
  loc, scale = jnp.array([1.0, -2.0]), jnp.array([0.5, 2.0])
  dist = D.StudentTParams(
    jnp.broadcast_to(loc, (n, 2)), jnp.broadcast_to(scale, (n, 2)), jnp.full((n,), df)
  )
  x = np.asarray(D.sample(jax.random.PRNGKey(0), dist))
  np.testing.assert_allclose(x.mean(0), loc, atol=0.01)
  np.testing.assert_allclose(x.var(0), np.asarray(scale) ** 2 * df / (df - 2), rtol=0.02)
  # A shared chi2 makes the dimensions dependent though uncorrelated:
  # E[x1^2 x2^2] / (E[x1^2] E[x2^2]) = (nu - 2) / (nu - 4) = 4/3 for nu = 10.
  z = (x - np.asarray(loc)) / np.asarray(scale)
  assert abs(np.corrcoef(z[:, 0], z[:, 1])[0, 1]) < 0.01
  ratio = np.mean(z[:, 0] ** 2 * z[:, 1] ** 2) / (np.mean(z[:, 0] ** 2) * np.mean(z[:, 1] ** 2))
  assert abs(ratio - 4 / 3) < 0.06


def test_kl_is_zero_on_itself_and_nonnegative():
  rng = np.random.default_rng(0)
  for _ in range(50):
    d = rng.integers(1, 6)
    p = make(rng.normal(size=d), rng.uniform(0.1, 3, size=d), rng.uniform(2, 50))
    q = make(rng.normal(size=d), rng.uniform(0.1, 3, size=d), rng.uniform(2, 50))
    assert float(D.kl(p, q)) >= -1e-6
    np.testing.assert_allclose(D.kl(p, p), 0.0, atol=1e-5)
  # It grows with the location gap, as a divergence should.
  base = make([0.0], [1.0], 5.0)
  assert float(D.kl(make([0.5], [1.0], 5.0), base)) < float(D.kl(make([2.0], [1.0], 5.0), base))


def test_env_action_map():
  a = jnp.linspace(-10, 10, 11)
  low, high = -jnp.ones(11), jnp.ones(11)
  mapped = D.to_env_action(a, low, high)
  assert bool(jnp.all((mapped >= -1) & (mapped <= 1)))
  np.testing.assert_allclose(mapped, jnp.tanh(a / 2), atol=1e-6)
  np.testing.assert_allclose(D.to_env_action(jnp.zeros(1), jnp.array([2.0]), jnp.array([4.0])), 3.0)


def test_gamma_draws_end_where_jax_random_gammas_batched_loop_does_not():
  # Three (key, alpha) pairs of Ant's study on which `vmap(jax.random.gamma)` never returns
  # (XLA:CPU, jax 0.10.2; tests/gamma_vmap_hang.py). In a subprocess with a time limit,
  # so that a regression fails instead of hanging the suite.
  code = (
    "import jax, jax.numpy as jnp, numpy as np;"
    "from tests.gamma_vmap_hang import KEYS, ALPHA;"
    "from experiments.distributions import standard_gamma;"
    "k, a = jnp.asarray(KEYS, jnp.uint32), jnp.asarray(ALPHA, jnp.float32);"
    "print(np.asarray(jax.jit(jax.vmap(standard_gamma))(k, a)).tolist())"
  )
  root = Path(__file__).resolve().parent.parent
  done = subprocess.run(
    [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120
  )
  assert done.returncode == 0, done.stderr
  # The same draws as jax.random.gamma's, lane by lane (where it returns).
  expected = [
    float(jax.random.gamma(jnp.asarray(k, jnp.uint32), a)) for k, a in zip(KEYS, ALPHA, strict=True)
  ]
  np.testing.assert_array_equal(eval(done.stdout.strip().splitlines()[-1]), np.float32(expected))


def test_gamma_draws_are_jax_random_gammas_under_nested_vmap():
  keys = jax.random.split(jax.random.PRNGKey(0), 6).reshape(2, 3, 2)
  alpha = jnp.linspace(0.3, 20.0, 6).reshape(2, 3)
  got = jax.jit(jax.vmap(jax.vmap(D.standard_gamma)))(keys, alpha)
  want = [[jax.random.gamma(keys[i, j], alpha[i, j]) for j in range(3)] for i in range(2)]
  np.testing.assert_array_equal(got, np.asarray(want))
  # One key for an array of alphas: one draw per element, positive, of the right shape.
  draws = D.standard_gamma(jax.random.PRNGKey(1), alpha)
  assert draws.shape == (2, 3) and bool(jnp.all(draws > 0))
