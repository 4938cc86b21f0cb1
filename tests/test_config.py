"""The configuration dataclasses: the paper's defaults, static vs traceable fields."""

import jax
import numpy as np
import pytest

from experiments.config import (
  TASK_EPISODES,
  AgentConfig,
  NetworkConfig,
  OptimizerConfig,
  StudyConfig,
  TaskConfig,
  method_spec,
  parse_rule,
  rule_text,
  split_methods,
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
  assert StudyConfig().target_rule == "paper"
  assert parse_rule("paper") == {"eps": 0.0, "warm_start": True}
  assert not any(name.startswith("target") for name in AgentConfig.__dataclass_fields__)


def test_the_rule_grammar():
  assert parse_rule("mdrl") == parse_rule("rule=mdrl") == {"eps": 1e-8, "warm_start": False}
  assert parse_rule("eps=1e-20,warm=0") == {"eps": 1e-20, "warm_start": False}
  assert parse_rule("mdrl;warm=1") == {"eps": 1e-8, "warm_start": True}  # in order
  assert parse_rule("") == parse_rule("paper")
  for text in ("paper", "alg1", "mdrl", "eps=1e-20,warm=0", "eps=1e-08,warm=1"):
    rule = parse_rule(text)
    assert parse_rule(rule_text(**rule)) == rule, text
  assert rule_text(1e-8, False) == "mdrl" and rule_text(1e-20, False) == "eps=1e-20,warm=0"
  for bad, message in (("code", "paper, alg1, mdrl"), ("eps=-1", "eps='-1'"),
                       ("warm=2", "warm='2'"), ("nu=2", "valid: rule, eps, warm")):  # fmt: skip
    with pytest.raises(ValueError, match=message):
      parse_rule(bad)
  with pytest.raises(ValueError, match="alg1"):
    StudyConfig(target_rule="code")


def test_a_method_carries_its_rule_over_the_studys():
  assert method_spec("t-soft").update == (1, 0.5, 1.0, 0.0, True)
  assert method_spec("t-soft", "mdrl").update == (1, 0.5, 1.0, 1e-8, False)
  # The method's own items come after the study's rule, and after each other.
  assert method_spec("t-soft[rule=paper]", "mdrl").update == (1, 0.5, 1.0, 0.0, True)
  assert method_spec("t-soft[nu=2,tau=0.3,rule=mdrl]").update == (1, 0.3, 2.0, 1e-8, False)
  assert method_spec("t-soft[rule=alg1;eps=1e-20]").update[3:] == (1e-20, False)
  assert split_methods("soft, t-soft[nu=2,tau=0.3],hard") == (
    "soft",
    "t-soft[nu=2,tau=0.3]",
    "hard",
  )
  with pytest.raises(ValueError, match="in method 't-soft\\[rule=code\\]'"):
    method_spec("t-soft[rule=code]")
  # Two rules side by side in one study: per-agent values of one program.
  config = StudyConfig(methods=("t-soft[rule=paper]", "t-soft[rule=mdrl]"), seeds=2)
  _, specs = config.agent_inputs()
  np.testing.assert_array_equal(specs.method.eps, np.float32([0.0, 0.0, 1e-8, 1e-8]))
  assert specs.method.warm_start.tolist() == [True, True, False, False]
  assert set(config.method_specs) == set(config.methods)


def test_static_fields_are_not_leaves_and_floats_are():
  assert jax.tree.leaves(NetworkConfig()) == [] and jax.tree.leaves(TaskConfig()) == []
  assert len(jax.tree.leaves(AgentConfig())) == 7  # the regulariser's name is static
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


def test_one_task_table_serves_both_agent_families():
  from experiments.config import REPLAY_TASKS, TASK_TABLE, TASKS, task_spec

  assert TASKS == ("swingup", "double_pendulum", "halfcheetah", "ant", "cartpole")
  replay = ("halfcheetah", "ant", "pendulum", "cartpole_v1", "acrobot_v1", "breakout_minatar")
  assert replay == REPLAY_TASKS
  assert set(TASK_TABLE) == set(TASKS) | set(REPLAY_TASKS)
  assert task_spec("halfcheetah") is task_spec("halfcheetah", replay=True)
  assert task_spec("pendulum", replay=True).replay == ("Pendulum-v1", None, 16, False)
  assert task_spec("ant", replay=True).replay == ("brax/ant", "spring", 4, False)
  assert task_spec("cartpole_v1", replay=True).replay == ("CartPole-v1", None, 16, True)
  with pytest.raises(ValueError, match="valid: swingup, double_pendulum"):
    task_spec("pendulum")  # the online actor-critic does not run it
  with pytest.raises(ValueError, match="valid: halfcheetah, ant, pendulum"):
    task_spec("swingup", replay=True)
  with pytest.raises(ValueError, match="unknown task 'pendulum'"):
    StudyConfig(task=TaskConfig("pendulum"))
