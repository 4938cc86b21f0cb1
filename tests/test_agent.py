"""One online step of the actor-critic against a reference written out in the test."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tsoft_jax
from experiments import agent as A
from experiments import distributions as D
from experiments.config import AgentConfig, NetworkConfig, OptimizerConfig
from experiments.optim import tlaprop

NET = NetworkConfig(hidden_layers=1, hidden_units=4)
OBS, ACT = 3, 2


def setup(method="t-soft", perturb=0.05):
  networks = A.make_networks(ACT, NET)
  optimizer = A.make_optimizer(OptimizerConfig(learning_rate=1e-2))
  config = tsoft_jax.preset(method)
  state = A.init_agent(jax.random.PRNGKey(0), networks, optimizer, OBS, config.tau)
  # Targets a little away from the online nets, so every term of the step is non-trivial.
  noisy = jax.tree.map(
    lambda x: x + perturb * jax.random.normal(jax.random.PRNGKey(1), x.shape), state.target
  )
  tsoft = state.tsoft._replace(sigma2=jax.tree.map(lambda s: s * 0 + 1e-3, state.tsoft.sigma2))
  state = state.replace(target=noisy, tsoft=tsoft)
  transition = A.Transition(
    obs=jnp.array([0.3, -0.2, 0.5]),
    action=jnp.array([0.4, -1.0]),
    reward=jnp.float32(0.7),
    next_obs=jnp.array([0.1, 0.0, -0.4]),
    terminated=jnp.float32(0.0),
    episode_end=jnp.float32(0.0),
  )
  return networks, optimizer, config, state, transition


def reference_step(networks, agent_cfg, config, state, tr):
  """SPEC §4 written out directly (independently of experiments.agent)."""
  gamma, eps = agent_cfg.gamma, agent_cfg.ppo_epsilon
  v_fn = lambda p, s: networks.value.apply({"params": p}, s)
  pi_fn = lambda p, s: networks.policy.apply({"params": p}, s)
  theta, eta = state.params["value"], state.params["policy"]
  phi, zeta = state.target["value"], state.target["policy"]
  v = float(v_fn(theta, tr.obs))
  delta0 = (
    (1 - gamma) * float(tr.reward)
    + gamma * (1 - float(tr.terminated)) * float(v_fn(phi, tr.next_obs))
    - v
  )
  logp = float(D.log_prob(pi_fn(eta, tr.obs), tr.action))
  logp_target = float(D.log_prob(pi_fn(zeta, tr.obs), tr.action))
  delta = delta0 - agent_cfg.beta_td * abs(delta0) - (1 - gamma) * agent_cfg.beta_de * logp
  rho = math.exp(logp - logp_target)
  s = 1.0 if delta >= 0 else -1.0
  w_v = s * min(s * rho, s * min(max(rho, 1 - eps), 1 + eps))
  r = 2 * rho / (1 + rho)
  w_pi = rho * (1 - (r - 1) * (3 - r) / (s * eps * (2 - s * eps)))
  g = {
    "value": jax.tree.map(lambda x: -w_v * x, jax.grad(v_fn)(theta, tr.obs)),
    "policy": jax.tree.map(
      lambda x: -w_pi * x, jax.grad(lambda p: D.log_prob(pi_fn(p, tr.obs), tr.action))(eta)
    ),
  }
  kl = float(D.kl(pi_fn(eta, tr.obs), pi_fn(zeta, tr.obs)))
  div = max(kl, 0.0) + 0.5 * (v - float(v_fn(phi, tr.obs))) ** 2
  big_s = float(state.traces.divergence_sum) + div
  d = math.exp(-agent_cfg.kappa * big_s)
  e = jax.tree.map(
    lambda e0, gi: gamma * agent_cfg.lambda1 * d * e0 + gi, state.traces.accumulating, g
  )
  r_dec = jax.tree.map(lambda r0: gamma * agent_cfg.lambda2 * d * r0, state.traces.replacing)
  r_new = jax.tree.map(lambda ei, ri: jnp.where((ei - ri) * jnp.sign(ei) >= 0, ei, ri), e, r_dec)
  opt = tlaprop(1e-2)
  updates, _ = opt.update(jax.tree.map(lambda x: delta * x, r_new), state.opt_state)
  params = jax.tree.map(lambda p, u: p + u, state.params, updates)
  target, _ = tsoft_jax.tsoft_periodic_update(
    params, state.target, state.tsoft, 1, config.period, config.tau, config.nu
  )
  return {"delta": delta, "decay": d, "e": e, "r": r_new, "params": params, "target": target}


@pytest.mark.parametrize("method", ["t-soft", "hard"])
def test_one_step_matches_the_reference(method):
  networks, optimizer, config, state, tr = setup(method)
  agent_cfg = AgentConfig()
  new, info = jax.jit(lambda s, t: A.agent_step(networks, optimizer, agent_cfg, config, s, t))(
    state, tr
  )
  ref = reference_step(networks, agent_cfg, config, state, tr)
  np.testing.assert_allclose(info.td_error, ref["delta"], rtol=1e-5)
  np.testing.assert_allclose(info.trace_decay, ref["decay"], rtol=1e-5)
  chex.assert_trees_all_close(new.traces.accumulating, ref["e"], rtol=1e-4, atol=1e-7)
  chex.assert_trees_all_close(new.traces.replacing, ref["r"], rtol=1e-4, atol=1e-7)
  chex.assert_trees_all_close(new.params, ref["params"], rtol=1e-5, atol=1e-7)
  chex.assert_trees_all_close(new.target, ref["target"], rtol=1e-5, atol=1e-7)
  assert int(new.updates) == 1
  # The step moved the online nets, and (hard, n = 3) left the target alone at update 1.
  assert not np.allclose(jax.tree.leaves(new.params)[0], jax.tree.leaves(state.params)[0])
  if method == "hard":
    chex.assert_trees_all_equal(new.target, state.target)


def test_importance_weights_on_crafted_values():
  eps = 0.1
  w = lambda td, rho, reg="ppo-rpe": [
    float(x) for x in A.importance_weights(jnp.float32(td), jnp.float32(rho), eps, reg)
  ]
  assert w(1.0, 1.0) == pytest.approx([1.0, 1.0])
  assert w(1.0, 1.5)[0] == pytest.approx(1.1)  # clipped from above when delta > 0
  assert w(1.0, 0.5)[0] == pytest.approx(0.5)
  assert w(-1.0, 1.5)[0] == pytest.approx(1.5)  # ... but not when delta < 0
  assert w(-1.0, 0.5)[0] == pytest.approx(0.9)
  # PPO-RPE: the policy weight vanishes where the relative ratio reaches 1 + s eps.
  rho_star = 1.1 / 0.9
  assert w(1.0, rho_star)[1] == pytest.approx(0.0, abs=1e-5)
  assert w(1.0, 1.5)[1] < 0 < w(1.0, 1.05)[1]
  assert w(-1.0, 0.9 / 1.1)[1] == pytest.approx(0.0, abs=1e-5)
  td, rho = 1.0, 1.7
  assert w(td, rho, "signed-clip")[1] == w(td, rho, "signed-clip")[0]


def test_truncation_bootstraps_and_termination_does_not():
  networks, optimizer, config, state, tr = setup()
  agent_cfg = AgentConfig(beta_td=0.0, beta_de=0.0)  # delta = delta0
  step = jax.jit(lambda s, t: A.agent_step(networks, optimizer, agent_cfg, config, s, t))
  v = float(networks.value.apply({"params": state.params["value"]}, tr.obs))
  v_next = float(networks.value.apply({"params": state.target["value"]}, tr.next_obs))
  truncated = tr._replace(episode_end=jnp.float32(1.0))
  terminated = tr._replace(terminated=jnp.float32(1.0), episode_end=jnp.float32(1.0))
  _, info_trunc = step(state, truncated)
  new_term, info_term = step(state, terminated)
  np.testing.assert_allclose(info_trunc.td_error, 0.01 * 0.7 + 0.99 * v_next - v, rtol=1e-5)
  np.testing.assert_allclose(info_term.td_error, 0.01 * 0.7 - v, rtol=1e-5)
  # Either way the episode ended: the traces and S start the next episode at zero.
  for leaf in jax.tree.leaves(new_term.traces):
    np.testing.assert_array_equal(leaf, 0.0)
