"""The configuration dataclasses: the paper's defaults, static vs traceable fields."""

import jax
import pytest

from experiments.config import (
  TASK_EPISODES,
  AgentConfig,
  NetworkConfig,
  OptimizerConfig,
  StudyConfig,
  TaskConfig,
  target_rule,
  validate_agent_config,
)


def test_paper_defaults():
  agent, net, opt = AgentConfig(), NetworkConfig(), OptimizerConfig()
  assert (net.hidden_units, net.hidden_layers) == (100, 5)  # Table 2: N, L
  assert agent.gamma == 0.99 and opt.learning_rate == 3e-4
  assert (agent.lambda1, agent.lambda2, agent.kappa) == (0.5, 0.95, 10.0)
  assert (agent.ppo_epsilon, agent.beta_de, agent.beta_td) == (0.1, 0.01, 0.01)
  assert (opt.b1, opt.b2, opt.eps, opt.k_dof, opt.amsgrad_decay) == (0.9, 0.999, 1e-8, 1.0, 0.99999)
  assert TASK_EPISODES["swingup"] == 150 and TASK_EPISODES["double_pendulum"] == 2000
  assert TASK_EPISODES["halfcheetah"] == 1500 and TASK_EPISODES["ant"] == 1500
  assert TaskConfig().episode_budget == 150 and TaskConfig(task="ant").episode_budget == 1500
  assert TaskConfig(episodes=3).episode_budget == 3
  # Episodes of at most 1000 steps (the paper), 200 on the cart-pole (PyBullet registers it so).
  assert TaskConfig().max_episode_steps == 1000 and TaskConfig("ant").step_budget == 1_500_000
  assert TaskConfig("cartpole").max_episode_steps == 200
  assert TaskConfig("cartpole").step_budget == 150 * 200
  assert TaskConfig("cartpole", episode_length=50).max_episode_steps == 50
  # t-soft's rule: the library's default, the paper's (no epsilon, the sigma^2 warm start).
  assert (agent.target_eps, agent.target_warm_start) == (0.0, True)
  assert target_rule("mdrl") == {"target_eps": 1e-8, "target_warm_start": False}
  with pytest.raises(ValueError, match="paper, alg1, mdrl"):
    target_rule("code")


def test_static_fields_are_not_leaves_and_floats_are():
  assert jax.tree.leaves(NetworkConfig()) == [] and jax.tree.leaves(TaskConfig()) == []
  assert len(jax.tree.leaves(AgentConfig())) == 9  # the regulariser's name is static
  assert len(jax.tree.leaves(OptimizerConfig())) == 6
  # Sweepable floats trace under vmap while the static fields stay Python values.
  lrs = jax.numpy.array([1e-4, 3e-4])
  out = jax.vmap(lambda lr: OptimizerConfig(learning_rate=lr).learning_rate * 2)(lrs)
  assert out.shape == (2,)


def test_validation():
  validate_agent_config(AgentConfig())
  with pytest.raises(ValueError, match="ppo-rpe, signed-clip"):
    validate_agent_config(AgentConfig(policy_regularizer="trpo"))
  with pytest.raises(ValueError, match="gamma"):
    validate_agent_config(AgentConfig(gamma=1.5))
  with pytest.raises(ValueError, match="kappa"):
    validate_agent_config(AgentConfig(kappa=-1.0))
  with pytest.raises(ValueError, match="target_eps"):
    validate_agent_config(AgentConfig(target_eps=-1e-8))
  with pytest.raises(AttributeError):
    AgentConfig().gamma = 0.5  # frozen


def test_a_part_of_a_study_runs_its_own_seeds():
  # A study split into parts (`--first-seed`): each part's agents are the whole study's with
  # those seeds, in the same method-major order, so the parts merge into the whole.
  whole = StudyConfig(methods=("hard", "soft"), seeds=5)
  part = StudyConfig(methods=("hard", "soft"), seeds=2, first_seed=3)
  assert part.grid == [("hard", 3), ("hard", 4), ("soft", 3), ("soft", 4)]
  assert set(part.grid) <= set(whole.grid)
  seeds, _ = part.agent_inputs()
  assert seeds.tolist() == [3, 4, 3, 4]
  with pytest.raises(ValueError, match="first_seed"):
    StudyConfig(first_seed=-1)
