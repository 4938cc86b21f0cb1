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
from experiments.config import AgentConfig, AgentSpec, NetworkConfig, OptimizerConfig
from experiments.optim import tlaprop

NET = NetworkConfig(hidden_layers=1, hidden_units=4)
OBS, ACT = 3, 2


S0 = jnp.array([0.3, -0.2, 0.5])
S1 = jnp.array([0.1, 0.0, -0.4])


def setup(method="t-soft", perturb=0.05):
  networks = A.make_networks(ACT, NET)
  config = tsoft_jax.preset(method)
  spec = AgentSpec(config, AgentConfig(), OptimizerConfig(learning_rate=1e-2))
  state = A.init_agent(jax.random.PRNGKey(0), networks, spec, OBS)
  # Targets a little away from the online nets, so every term of the step is non-trivial.
  noisy = jax.tree.map(
    lambda x: x + perturb * jax.random.normal(jax.random.PRNGKey(1), x.shape), state.target
  )
  tsoft = state.tsoft._replace(sigma2=jax.tree.map(lambda s: s * 0 + 1e-3, state.tsoft.sigma2))
  state = state.replace(target=noisy, tsoft=tsoft)
  base = A.baseline(networks, state.target, S0)
  transition = A.Transition(
    obs=S0,
    action=jnp.array([0.4, -1.0]),
    reward=jnp.float32(0.7),
    next_value=networks.value.apply({"params": state.target["value"]}, S1),
    terminated=jnp.float32(0.0),
    episode_end=jnp.float32(0.0),
  )
  return networks, spec, config, state, transition, base


def reference_step(networks, agent_cfg, config, state, obs, action, reward, terminated,
                   base_pi, base_v, next_v, n_update=1):  # fmt: skip
  """docs/algorithm.md §4 written out directly (independently of experiments.agent).

  `base_pi`, `base_v` (the baseline at s_t) and `next_v` (the bootstrap at s_{t+1}) are
  what the authors' loop computed with the target networks before this step's update.
  """
  gamma, eps = agent_cfg.gamma, agent_cfg.ppo_epsilon
  v_fn = lambda p, s: networks.value.apply({"params": p}, s)
  pi_fn = lambda p, s: networks.policy.apply({"params": p}, s)
  theta, eta = state.params["value"], state.params["policy"]
  v = float(v_fn(theta, obs))
  delta0 = (1 - gamma) * float(reward) + gamma * (1 - float(terminated)) * float(next_v) - v
  logp = float(D.log_prob(pi_fn(eta, obs), action))
  logp_target = float(D.log_prob(base_pi, action))
  delta = delta0 - agent_cfg.beta_td * abs(delta0) - (1 - gamma) * agent_cfg.beta_de * logp
  rho = math.exp(logp - logp_target)
  s = 1.0 if delta >= 0 else -1.0
  w_v = s * min(s * rho, s * min(max(rho, 1 - eps), 1 + eps))
  r = 2 * rho / (1 + rho)
  w_pi = rho * (1 - (r - 1) * (3 - r) / (s * eps * (2 - s * eps)))
  g = {
    "value": jax.tree.map(lambda x: -w_v * x, jax.grad(v_fn)(theta, obs)),
    "policy": jax.tree.map(
      lambda x: -w_pi * x, jax.grad(lambda p: D.log_prob(pi_fn(p, obs), action))(eta)
    ),
  }
  kl = float(D.kl(pi_fn(eta, obs), base_pi))
  div = max(kl, 0.0) + 0.5 * (v - float(base_v)) ** 2
  big_s = float(state.traces.divergence_sum) + div
  d = math.exp(-agent_cfg.kappa * big_s)
  e = jax.tree.map(
    lambda e0, gi: gamma * agent_cfg.lambda1 * d * e0 + gi, state.traces.accumulating, g
  )
  r_dec = jax.tree.map(lambda r0: gamma * agent_cfg.lambda2 * d * r0, state.traces.replacing)
  r_new = jax.tree.map(lambda ei, ri: jnp.where((ei - ri) * jnp.sign(ei) >= 0, ei, ri), e, r_dec)
  opt = tlaprop(1e-2)
  updates, opt_state = opt.update(jax.tree.map(lambda x: delta * x, r_new), state.opt_state)
  params = jax.tree.map(lambda p, u: p + u, state.params, updates)
  target, tsoft = tsoft_jax.tsoft_periodic_update(
    params, state.target, state.tsoft, n_update, config.period, config.tau, config.nu
  )
  return {
    "delta": delta, "decay": d, "rho": rho, "e": e, "r": r_new, "params": params,
    "target": target, "tsoft": tsoft, "opt_state": opt_state, "S": d * big_s,
  }  # fmt: skip


@pytest.mark.parametrize("method", ["t-soft", "hard"])
def test_one_step_matches_the_reference(method):
  networks, spec, config, state, tr, base = setup(method)
  agent_cfg = spec.agent
  new, info = jax.jit(lambda s, t, b: A.agent_step(networks, spec, s, t, b))(state, tr, base)
  ref = reference_step(networks, agent_cfg, config, state, tr.obs, tr.action, tr.reward,
                       tr.terminated, base.policy, base.value, tr.next_value)  # fmt: skip
  np.testing.assert_allclose(info.td_error, ref["delta"], rtol=1e-5)
  np.testing.assert_allclose(info.ratio, ref["rho"], rtol=1e-5)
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


def authors_loop(networks, agent_cfg, config, state, observations, actions_noise, rewards):
  """The authors' training loop (kbys-t/test_et, test.py), written out with the reference step:

    a_0, base_0 = target(s_0)
    loop t: s_{t+1}, r_t = env(a_t)
            a_{t+1}, base_{t+1} = target(s_{t+1})       # before this step's update
            update with (base_t, bootstrap V_target(s_{t+1}))
  Returns the per-step (rho, d_t) and the final online parameters.
  """
  v_fn = lambda p, s: networks.value.apply({"params": p}, s)
  pi_fn = lambda p, s: networks.policy.apply({"params": p}, s)
  base_pi = pi_fn(state.target["policy"], observations[0])
  base_v = v_fn(state.target["value"], observations[0])
  action = base_pi.loc + actions_noise[0]
  rhos, decays = [], []
  for t in range(len(rewards)):
    s_t, s_next = observations[t], observations[t + 1]
    next_pi, next_v = pi_fn(state.target["policy"], s_next), v_fn(state.target["value"], s_next)
    ref = reference_step(networks, agent_cfg, config, state, s_t, action, rewards[t], 0.0,
                         base_pi, base_v, next_v, n_update=t + 1)  # fmt: skip
    rhos.append(ref["rho"])
    decays.append(ref["decay"])
    traces = state.traces._replace(
      accumulating=ref["e"], replacing=ref["r"], divergence_sum=jnp.float32(ref["S"])
    )
    state = state.replace(
      params=ref["params"],
      target=ref["target"],
      tsoft=ref["tsoft"],
      opt_state=ref["opt_state"],
      traces=traces,
      updates=state.updates + 1,
    )
    base_pi, base_v = next_pi, next_v
    action = next_pi.loc + actions_noise[t + 1]
  return np.array(rhos), np.array(decays), state


@pytest.mark.parametrize("method", ["none", "t-soft"])
def test_lagged_baseline_in_the_authors_order(method):
  """A random transition sequence through look_ahead + agent_step, against the authors' loop.

  With `none` the baseline is the previous update's network: rho != 1 and d_t < 1.
  """
  networks, spec, config, state, _, _ = setup(method, perturb=0.0)  # target = online
  agent_cfg = AgentConfig()
  steps = 5
  key = jax.random.PRNGKey(7)
  observations = jax.random.normal(key, (steps + 1, OBS))
  noise = 0.3 * jax.random.normal(jax.random.fold_in(key, 1), (steps + 1, ACT))
  rewards = jax.random.normal(jax.random.fold_in(key, 2), (steps,))
  ref_rho, ref_decay, ref_state = authors_loop(networks, agent_cfg, config, state, observations,
                                               noise, rewards)  # fmt: skip

  spec = spec._replace(agent=agent_cfg)
  step = jax.jit(lambda s, t, b: A.agent_step(networks, spec, s, t, b))
  look = jax.jit(lambda tgt, o: A.look_ahead(networks, tgt, o, o, jax.random.PRNGKey(0)))
  base = A.baseline(networks, state.target, observations[0])
  action = base.policy.loc + noise[0]
  rhos, decays = [], []
  for t in range(steps):
    ahead = look(state.target, observations[t + 1])  # before this step's update
    tr = A.Transition(observations[t], action, rewards[t], ahead.next_value, jnp.float32(0.0),
                      jnp.float32(0.0))  # fmt: skip
    state, info = step(state, tr, base)
    rhos.append(float(info.ratio))
    decays.append(float(info.trace_decay))
    base, action = ahead.baseline, ahead.baseline.policy.loc + noise[t + 1]
  np.testing.assert_allclose(rhos, ref_rho, rtol=1e-4)
  np.testing.assert_allclose(decays, ref_decay, rtol=1e-4)
  chex.assert_trees_all_close(state.params, ref_state.params, rtol=1e-4, atol=1e-6)
  # The first step's baseline is the initial target (= the online net); every later one lags.
  assert abs(rhos[0] - 1.0) < 1e-5
  assert all(abs(r - 1.0) > 1e-4 for r in rhos[1:]), rhos
  assert all(d < 1.0 for d in decays[1:]), decays


def test_look_ahead_bootstraps_at_the_true_last_state_and_acts_at_the_new_first():
  networks, _, _, state, _, _ = setup()
  last, first = jnp.array([1.0, 2.0, 3.0]), jnp.array([-0.5, 0.0, 0.5])
  ahead = A.look_ahead(networks, state.target, last, first, jax.random.PRNGKey(3))
  v = lambda s: float(networks.value.apply({"params": state.target["value"]}, s))
  np.testing.assert_allclose(ahead.next_value, v(last), rtol=1e-6)
  np.testing.assert_allclose(ahead.baseline.value, v(first), rtol=1e-6)
  expected = networks.policy.apply({"params": state.target["policy"]}, first)
  chex.assert_trees_all_close(ahead.baseline.policy, expected, rtol=1e-6)
  chex.assert_trees_all_close(ahead.action, D.sample(jax.random.PRNGKey(3), expected))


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
  networks, spec, _config, state, tr, base = setup()
  agent_cfg = AgentConfig(beta_td=0.0, beta_de=0.0)  # delta = delta0
  spec = spec._replace(agent=agent_cfg)
  step = jax.jit(lambda s, t, b: A.agent_step(networks, spec, s, t, b))
  v = float(networks.value.apply({"params": state.params["value"]}, tr.obs))
  v_next = float(tr.next_value)
  truncated = tr._replace(episode_end=jnp.float32(1.0))
  terminated = tr._replace(terminated=jnp.float32(1.0), episode_end=jnp.float32(1.0))
  _, info_trunc = step(state, truncated, base)
  new_term, info_term = step(state, terminated, base)
  np.testing.assert_allclose(info_trunc.td_error, 0.01 * 0.7 + 0.99 * v_next - v, rtol=1e-5)
  np.testing.assert_allclose(info_term.td_error, 0.01 * 0.7 - v, rtol=1e-5)
  # Either way the episode ended: the traces and S start the next episode at zero.
  for leaf in jax.tree.leaves(new_term.traces):
    np.testing.assert_array_equal(leaf, 0.0)
