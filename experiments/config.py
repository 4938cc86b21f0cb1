"""Configuration of the experiment stack: one frozen dataclass per part.

Defaults are the paper's (Tables 1-2) and SPEC.md's. Each config is a
`flax.struct.dataclass`: static fields (sizes, counts, names; `pytree_node=False`)
are part of the compiled program, while float fields are pytree leaves and stay
traceable, so one compiled program can sweep them with `jax.vmap`.
"""

from __future__ import annotations

import math

from flax import struct

# Table 1's episode budgets. The appendix's cart-pole budget is not stated in the paper;
# 150 (the Swingup budget) is our choice.
TASK_EPISODES: dict[str, int] = {
  "swingup": 150,
  "double_pendulum": 2000,
  "halfcheetah": 1500,
  "ant": 1500,
  "cartpole": 150,
}


@struct.dataclass
class TaskConfig:
  """Which environment, on which Brax backend, for how long.

  Attributes:
    task: one of `TASK_EPISODES` (swingup, double_pendulum, halfcheetah, ant, cartpole).
    backend: a Brax physics backend, or None for the task's measured default
      (`experiments.envs.DEFAULT_BACKENDS`).
    episode_length: steps before an episode is truncated (the paper: 1000).
    episodes: the learning budget in episodes (Table 1); None for the task's default.
  """

  task: str = struct.field(pytree_node=False, default="swingup")
  backend: str | None = struct.field(pytree_node=False, default=None)
  episode_length: int = struct.field(pytree_node=False, default=1000)
  episodes: int | None = struct.field(pytree_node=False, default=None)

  @property
  def episode_budget(self) -> int:
    return TASK_EPISODES[self.task] if self.episodes is None else self.episodes


@struct.dataclass
class NetworkConfig:
  """The value and policy networks (SPEC §2; the paper's N = 100, L = 5).

  Attributes:
    hidden_layers: L, blocks of Dense -> LayerNorm (no scale/bias) -> Swish.
    hidden_units: N, the width of every block.
    layer_norm_eps: LayerNorm's epsilon.
    min_scale: added to softplus for the policy scale sigma.
    min_df: added to softplus for the policy degrees of freedom nu_pi.
  """

  hidden_layers: int = struct.field(pytree_node=False, default=5)
  hidden_units: int = struct.field(pytree_node=False, default=100)
  layer_norm_eps: float = struct.field(pytree_node=False, default=1e-5)
  min_scale: float = struct.field(pytree_node=False, default=1e-8)
  min_df: float = struct.field(pytree_node=False, default=2.0)


@struct.dataclass
class OptimizerConfig:
  """TLaProp: LaProp + t-momentum + d-AmsGrad (SPEC §5).

  Attributes:
    learning_rate: alpha (the paper: 3e-4).
    b1, b2: the momentum and second-moment decays.
    eps: added to the normaliser.
    k_dof: t-momentum's degrees of freedom per element (inf: plain momentum).
    amsgrad_decay: the decay of d-AmsGrad's running max (0: no AmsGrad).
  """

  learning_rate: float = 3e-4
  b1: float = 0.9
  b2: float = 0.999
  eps: float = 1e-8
  k_dof: float = 1.0
  amsgrad_decay: float = 0.99999


@struct.dataclass
class AgentConfig:
  """The online actor-critic's hyper-parameters (Table 2, SPEC §4).

  Attributes:
    gamma: discount factor.
    lambda1, lambda2: the accumulating and replacing traces' decays (lambda_max^1, ^2).
    kappa: the adaptive decay's gain, d_t = exp(-kappa S).
    ppo_epsilon: the policy regulariser's threshold.
    beta_de: the entropy regularisation gain.
    beta_td: the TD regularisation gain (on |delta|).
    policy_regularizer: "ppo-rpe" (SPEC §4.4, a reconstruction) or "signed-clip"
      (the co-author's code).
  """

  gamma: float = 0.99
  lambda1: float = 0.5
  lambda2: float = 0.95
  kappa: float = 10.0
  ppo_epsilon: float = 0.1
  beta_de: float = 0.01
  beta_td: float = 0.01
  policy_regularizer: str = struct.field(pytree_node=False, default="ppo-rpe")


POLICY_REGULARIZERS = ("ppo-rpe", "signed-clip")


def validate_agent_config(config: AgentConfig) -> None:
  """Raises ValueError for an unknown regulariser or out-of-range concrete values."""
  if config.policy_regularizer not in POLICY_REGULARIZERS:
    raise ValueError(
      f"unknown policy_regularizer {config.policy_regularizer!r}; valid: "
      + ", ".join(POLICY_REGULARIZERS)
    )
  for name in ("gamma", "lambda1", "lambda2"):
    value = getattr(config, name)
    if isinstance(value, int | float) and not 0.0 <= value <= 1.0:
      raise ValueError(f"{name} must be in [0, 1], got {value}")
  if isinstance(config.kappa, int | float) and (math.isnan(config.kappa) or config.kappa < 0):
    raise ValueError(f"kappa must be >= 0, got {config.kappa}")
