"""Configuration of the experiment stack: one frozen dataclass per part, and the study.

Defaults are the paper's (Tables 1-2) and docs/algorithm.md's. Each part's config is a
`flax.struct.dataclass`: static fields (sizes, counts, names; `pytree_node=False`) are
part of the compiled program, while the float fields of `AgentConfig` and
`OptimizerConfig` are pytree leaves that the trainer receives per agent, traced
(`AgentSpec`), so one compiled program runs agents with different values (a sweep over
beta_TD or the learning rate, say) as it runs different target-update methods.

This module imports no physics engine: `experiments.results` and the CLI's `plot` and `report`
use `StudyConfig`, `LOG_FIELDS` and the output file names from here.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import re
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
from flax import struct

import tsoft_jax

# Brax's physics pipelines, and "analytic": the cart-pole's equations of motion in closed form
# (`experiments.envs.AnalyticCartPole`), a program small enough for the tests of the training
# loop to compile in seconds.
ANALYTIC_BACKEND = "analytic"
BACKENDS = ("generalized", "positional", "spring", "mjx", ANALYTIC_BACKEND)


class ReplayTask(NamedTuple):
  """How the replay agents (rejax's SAC, TD3 and DQN, `python -m experiments offpolicy`)
  make a task: `rejax.compat.create(env, backend=...)`, evaluated over `eval_episodes`
  episodes. `discrete`: its actions are discrete (DQN's tasks) or continuous (SAC's, TD3's)."""

  env: str
  backend: str | None = None
  eval_episodes: int = 4
  discrete: bool = False


@dataclasses.dataclass(frozen=True)
class TaskSpec:
  """One task: everything every layer (environments, config, CLI, reports) reads about it.

  Adding a task is one row of `TASK_TABLE` (plus its environment class in
  `experiments.envs` if it is a rebuild rather than one of Brax's own environments). The
  table serves every agent family: the paper's online actor-critic runs the `online` tasks
  (`TASKS`), the replay agents those with a `replay` entry (`REPLAY_TASKS`).

  Attributes:
    name: the task's name in configs, the CLI and results folders.
    env: the environment: a class of `experiments.envs.REBUILT_ENVS` (the PyBullet
      rebuilds) or a Brax registry name (`brax.envs.get_environment`).
    episodes: the learning budget in episodes (the paper's Table 1).
    backend: the default Brax backend, chosen by measuring physics throughput and
      stability on the 2-core CPU (benchmarks/bench_envs.py, benchmarks/RESULTS.md): the
      fastest at 40 envs whose rollouts stay bounded with no spurious terminations (for the
      PyBullet rebuilds: of the backends that reproduce PyBullet's numbers).
    in_paper: one of the paper's four tasks (`reproduce` runs these).
    success_score: the test score at or above which an agent counts as a success in the
      reports' success counts (our threshold, stated with its reason in `TASK_TABLE`).
    episode_length: the time limit in steps (the paper: 1000; PyBullet's cart-pole is
      registered with 200).
    optimum_score: where a task has a known global optimum, the return at or above which
      an episode reached it (the reports count the agents that get there, the paper's
      claim about DoublePendulum); None where it is not known.
    online: whether the online actor-critic (`python -m experiments run`) runs it.
    replay: how the replay agents make it, or None where they do not run it.
  """

  name: str
  env: str
  episodes: int
  backend: str
  in_paper: bool = True
  success_score: float | None = None
  episode_length: int = 1000
  optimum_score: float | None = None
  online: bool = True
  replay: ReplayTask | None = None


TASK_TABLE: dict[str, TaskSpec] = {
  spec.name: spec
  for spec in (
    # Success thresholds: swingup 500, the pole swung up and held for most of the episode
    # (held: ~+890 per 1000 steps, hanging: ~-1000); double_pendulum 1000, balanced for about
    # a tenth of an episode (~9.3 per step alive); halfcheetah 500, a mean forward speed of
    # 0.5 m/s; ant 1000, more than standing (the alive bonus alone gives ~950).
    # double_pendulum's optimum 9000: balanced upright for the whole 1000-step episode (the
    # most measured is 9,360, ~9.36 per step; an episode that ends before step ~960 is below).
    TaskSpec("swingup", env="SwingUp", episodes=150, backend="mjx", success_score=500.0),
    TaskSpec(
      "double_pendulum",
      env="DoublePendulum",
      episodes=2000,
      backend="mjx",
      success_score=1000.0,
      optimum_score=9000.0,
    ),
    TaskSpec(
      "halfcheetah",
      env="halfcheetah",
      episodes=1500,
      backend="spring",
      success_score=500.0,
      replay=ReplayTask("brax/halfcheetah", backend="spring", eval_episodes=4),
    ),
    TaskSpec(
      "ant",
      env="ant",
      episodes=1500,
      backend="spring",
      success_score=1000.0,
      replay=ReplayTask("brax/ant", backend="spring", eval_episodes=4),
    ),
    # The appendix's cart-pole (PyBullet's CartPoleContinuousBulletEnv-v0, 200-step episodes);
    # its budget is not stated in the paper: 150 episodes (the Swingup budget) is our choice.
    # Success 190: the registration's reward_threshold.
    TaskSpec(
      "cartpole",
      env="CartPole",
      episodes=150,
      backend="mjx",
      in_paper=False,
      success_score=190.0,
      episode_length=200,
    ),
    # gymnax's Pendulum-v1, for the replay agents only (200-step episodes; 60 episodes are
    # the 12,000 steps of the committed off-policy study).
    TaskSpec(
      "pendulum",
      env="Pendulum-v1",
      episodes=60,
      backend="gymnax",
      in_paper=False,
      episode_length=200,
      online=False,
      replay=ReplayTask("Pendulum-v1", eval_episodes=16),
    ),
    # gymnax's CartPole-v1 (500-step episodes, success: gym's reward threshold 475) and
    # MinAtar Breakout (1000-step limit), for DQN only: discrete actions. Their `episodes`
    # is not a budget anyone reads (the replay agents' budgets are in steps).
    TaskSpec(
      "cartpole_v1",
      env="CartPole-v1",
      episodes=100,
      backend="gymnax",
      in_paper=False,
      success_score=475.0,
      episode_length=500,
      online=False,
      replay=ReplayTask("CartPole-v1", eval_episodes=16, discrete=True),
    ),
    # gymnax's Acrobot-v1 (500-step episodes, -1 per step until the tip swings above the
    # bar; success: gym's reward threshold -100), DQN only.
    TaskSpec(
      "acrobot_v1",
      env="Acrobot-v1",
      episodes=100,
      backend="gymnax",
      in_paper=False,
      success_score=-100.0,
      episode_length=500,
      online=False,
      replay=ReplayTask("Acrobot-v1", eval_episodes=16, discrete=True),
    ),
    TaskSpec(
      "breakout_minatar",
      env="Breakout-MinAtar",
      episodes=100,
      backend="gymnax",
      in_paper=False,
      online=False,
      replay=ReplayTask("Breakout-MinAtar", eval_episodes=16, discrete=True),
    ),
  )
}
TASKS = tuple(name for name, spec in TASK_TABLE.items() if spec.online)
REPLAY_TASKS = tuple(name for name, spec in TASK_TABLE.items() if spec.replay is not None)
PAPER_TASKS = tuple(name for name, spec in TASK_TABLE.items() if spec.in_paper)
DEFAULT_BACKENDS: dict[str, str] = {name: TASK_TABLE[name].backend for name in TASKS}
TASK_EPISODES: dict[str, int] = {name: TASK_TABLE[name].episodes for name in TASKS}


def task_spec(name: str, *, replay: bool = False) -> TaskSpec:
  """The `TaskSpec` of a task the online actor-critic runs (`replay=True`: one the replay
  agents run); ValueError listing the valid names for any other."""
  valid = REPLAY_TASKS if replay else TASKS
  if name not in valid:
    raise ValueError(f"unknown task {name!r}; valid: {', '.join(valid)}")
  return TASK_TABLE[name]


@struct.dataclass
class TaskConfig:
  """Which environment, on which Brax backend, for how long.

  Attributes:
    task: one of `TASKS` (swingup, double_pendulum, halfcheetah, ant, cartpole).
    backend: a Brax physics backend, or None for the task's measured default
      (`TaskSpec.backend`).
    episode_length: steps before an episode is truncated; None for the task's
      (`TaskSpec.episode_length`: 1000 as the paper, 200 for the cart-pole).
    episodes: the learning budget in episodes (Table 1); None for the task's default.
    max_steps: an optional cap on each agent's learning steps: an agent stops learning
      after `episodes` episodes or `max_steps` steps, whichever comes first (an episode
      cut by the cap is not logged). None: no cap. For budgets that must fit a time
      (the paper's budgets are in episodes; episode lengths vary with terminations).
  """

  task: str = struct.field(pytree_node=False, default="swingup")
  backend: str | None = struct.field(pytree_node=False, default=None)
  episode_length: int | None = struct.field(pytree_node=False, default=None)
  episodes: int | None = struct.field(pytree_node=False, default=None)
  max_steps: int | None = struct.field(pytree_node=False, default=None)

  @property
  def episode_budget(self) -> int:
    return task_spec(self.task).episodes if self.episodes is None else self.episodes

  @property
  def max_episode_steps(self) -> int:
    """The time limit in steps: `episode_length`, or the task's when that is None."""
    if self.episode_length is None:
      return task_spec(self.task).episode_length
    return self.episode_length

  @property
  def step_budget(self) -> int:
    """Learning steps per agent at most: the cap, or the episodes at full length."""
    full = self.episode_budget * self.max_episode_steps
    return full if self.max_steps is None else min(full, self.max_steps)


@struct.dataclass
class NetworkConfig:
  """The value and policy networks (docs/algorithm.md §2; the paper's N = 100, L = 5).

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
  """TLaProp: LaProp + t-momentum + d-AmsGrad (docs/algorithm.md §5).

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
  """The online actor-critic's hyper-parameters (Table 2, docs/algorithm.md §4).

  Attributes:
    gamma: discount factor.
    lambda1, lambda2: the accumulating and replacing traces' decays (lambda_max^1, ^2).
    kappa: the adaptive decay's gain, d_t = exp(-kappa S).
    ppo_epsilon: the policy regulariser's threshold.
    beta_de: the entropy regularisation gain.
    beta_td: the TD regularisation gain (on |delta|).
    policy_regularizer: "ppo-rpe" (docs/algorithm.md §4.4, a reconstruction) or "signed-clip"
      (the co-author's code).

  The target update's rule is not here: it is part of each method
  (`method_spec`, `StudyConfig.target_rule`).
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
# The t-soft rules by name (`tsoft_jax.RULES`): "paper" (the default), "alg1" (no warm start),
# "mdrl" (the MDRL code's epsilon in the ratio, as the 2026-12-14 studies ran).
TARGET_RULES = tuple(tsoft_jax.RULES)
_RULE_KEYS = ("rule", "eps", "warm")


def _items(text: str) -> list[tuple[str, str]]:
  """`key=value` items separated by `;` or `,` (a bare word is `rule=word`)."""
  items = []
  for item in filter(None, (i.strip() for i in re.split(r"[;,]", text))):
    key, sep, value = item.partition("=")
    items.append((key.strip(), value.strip()) if sep else ("rule", key.strip()))
  return items


def _apply_rule_item(update: tsoft_jax.TargetUpdateConfig, key: str, value: str, where: str):
  """`update` with one rule item applied: rule=NAME, eps=X (>= 0) or warm=0/1."""
  if key == "rule":
    if value not in tsoft_jax.RULES:
      raise ValueError(
        f"unknown t-soft rule {value!r} in {where}; valid: {', '.join(TARGET_RULES)}"
      )
    return update.with_rule(value)
  if key == "eps":
    try:
      eps = float(value)
    except ValueError:
      eps = math.nan
    if not (math.isfinite(eps) and eps >= 0.0):
      raise ValueError(f"bad eps={value!r} in {where}: a finite number >= 0")
    return update._replace(eps=eps)
  warm = {"1": True, "true": True, "on": True, "0": False, "false": False, "off": False}
  if value.lower() not in warm:
    raise ValueError(f"bad warm={value!r} in {where}: 1 (warm start) or 0 (Alg. 1's)")
  return update._replace(warm_start=warm[value.lower()])


def parse_rule(text: str) -> dict:
  """A study's default t-soft rule: `{"eps": ..., "warm_start": ...}` from its text.

  The text names a rule of `tsoft_jax.RULES` (`paper`, `alg1`, `mdrl`) and may change its
  parts: `mdrl`, `rule=alg1`, `paper;eps=1e-8`, `eps=1e-20,warm=0`. Items apply in order,
  from the paper's rule.

  Raises:
    ValueError: for an unknown rule or key, or a value out of range.
  """
  update = tsoft_jax.preset("t-soft")
  for key, value in _items(text):
    if key not in _RULE_KEYS:
      raise ValueError(f"unknown key {key!r} in rule {text!r}; valid: {', '.join(_RULE_KEYS)}")
    update = _apply_rule_item(update, key, value, f"rule {text!r}")
  return {"eps": update.eps, "warm_start": update.warm_start}


def rule_text(eps: float, warm_start: bool) -> str:
  """The shortest text of `parse_rule` for a rule: its name, else its parts."""
  for name, rule in tsoft_jax.RULES.items():
    if (float(eps), bool(warm_start)) == (rule["eps"], rule["warm_start"]):
      return name
  return f"eps={float(eps)!r},warm={int(bool(warm_start))}"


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


# Which networks have a target network (the appendix's "object of the target network"):
# (value, policy); a network without one uses its online parameters as its target.
TARGET_OBJECTS: dict[str, tuple[float, float]] = {
  "all": (1.0, 1.0),
  "value": (1.0, 0.0),
  "policy": (0.0, 1.0),
}


class TargetNetworks(NamedTuple):
  """Per network, 1.0 if it has a target network and 0.0 if its target is its online
  network (updated after every step, as the method "none"). Traced per agent."""

  value: chex.Numeric = 1.0
  policy: chex.Numeric = 1.0


class MethodSpec(NamedTuple):
  """A target-update method: (n, tau, nu) with its rule (eps, warm start), and the
  networks it gives a target."""

  update: tsoft_jax.TargetUpdateConfig
  targets: TargetNetworks


_METHOD_NAME = re.compile(r"(?P<base>[a-z-]+)(?:\[(?P<overrides>[^\]]*)\])?")
_OVERRIDE_KEYS = ("n", "tau", "nu", "object", *_RULE_KEYS)


def split_methods(text: str) -> tuple[str, ...]:
  """Method names from a comma-separated list; commas inside brackets stay in the name.

  Examples:
    >>> split_methods("soft, t-soft[nu=2,tau=0.3],hard")
    ('soft', 't-soft[nu=2,tau=0.3]', 'hard')
  """
  return tuple(m.strip() for m in re.split(r",(?![^\[]*\])", text) if m.strip())


def method_spec(name: str, rule: str = "paper") -> MethodSpec:
  """A method by name: a preset of the paper's Table 3, optionally with overrides.

  `soft` is the preset; `soft[tau=0.1]`, `hard[n=5]`, `t-soft[nu=10]`, `soft[object=value]`
  or `soft[tau=0.2,object=policy]` change its interval n, its tau, its nu or the networks
  with a target network (all, value, policy; the presets give both networks one).
  `t-soft[rule=mdrl]`, `t-soft[eps=1e-8]` or `t-soft[warm=0]` change its t-soft rule, so
  one study can run two rules side by side. Items are separated by `,` or `;`.

  Args:
    name: the method's name (it labels the method in every output).
    rule: the study's default rule (`parse_rule`), applied before the method's own items.

  Raises:
    ValueError: for an unknown preset or key, or a value out of range (the message says
      which and lists the valid ones).
  """
  match = _METHOD_NAME.fullmatch(name.strip())
  if match is None:
    raise ValueError(f"bad method {name!r}: write a preset name, e.g. soft or soft[tau=0.1]")
  update = tsoft_jax.preset(match["base"])._replace(**parse_rule(rule))  # ValueError: presets
  targets = TargetNetworks()
  for key, value in _items(match["overrides"] or ""):
    if key not in _OVERRIDE_KEYS:
      valid = ", ".join(_OVERRIDE_KEYS)
      raise ValueError(f"unknown key {key!r} in method {name!r}; valid: {valid}")
    if key in _RULE_KEYS:
      update = _apply_rule_item(update, key, value, f"method {name!r}")
      continue
    try:
      if key == "n":
        if int(value) != float(value) or int(value) < 1:
          raise ValueError
        update = update._replace(period=int(value))
      elif key == "tau":
        if not 0.0 < float(value) <= 1.0:
          raise ValueError
        update = update._replace(tau=float(value))
      elif key == "nu":
        if not float(value) > 0.0:
          raise ValueError
        update = update._replace(nu=float(value))
      else:
        targets = TargetNetworks(*TARGET_OBJECTS[value])
    except (ValueError, KeyError):
      valid = {"n": "an integer >= 1", "tau": "in (0, 1]", "nu": "> 0 (inf: soft)"}
      want = valid.get(key, "one of " + ", ".join(TARGET_OBJECTS))
      raise ValueError(f"bad {key}={value!r} in method {name!r}: {want}") from None
  return MethodSpec(update, targets)


class AgentSpec(NamedTuple):
  """Everything that differs between the agents of one compiled program, per agent.

  A pytree whose leaves get a leading agent axis (`StudyConfig.agent_inputs`): the target
  update (n, tau, nu, and the rule's eps and warm start), the networks it applies to, and
  the float hyper-parameters of the agent and the optimizer, and the step cap. The static
  fields (`AgentConfig.policy_regularizer`) are shared by all agents.

  `step_cap` is the agent's learning steps at most (int32; `TaskConfig.step_budget`): traced,
  so studies that differ only in `TaskConfig.max_steps` compile the same program. None stands
  for the compiled budget (`make_train`'s), for specs built by hand.
  """

  method: tsoft_jax.TargetUpdateConfig
  agent: AgentConfig
  optimizer: OptimizerConfig
  targets: TargetNetworks = TargetNetworks()
  step_cap: jax.Array | None = None


# Episode-log columns kept per agent and episode (episode means of per-step values, except
# the return and the length, which are sums).
LOG_FIELDS = (
  "return",
  "length",
  "value_rate_mean",
  "value_rate_max",
  "value_rate_min",
  "policy_rate_mean",
  "policy_rate_max",
  "policy_rate_min",
  "divergence",
  "trace_decay",
)
SUMMED_LOG_FIELDS = ("return", "length")

# A study's output folder.
CONFIG_FILE = "config.json"
CORRECTIONS_FILE = "PROVENANCE.md"
CHECKPOINT_FILE = "checkpoint.msgpack"
EPISODES_FILE = "episodes.csv"
SCORES_FILE = "scores.csv"
SUMMARY_FILE = "summary.md"
# Written from a study's checkpoint by `leaf-stats` and `policies` (a merge copies them).
LEAF_STATS_FILE = "leaf_stats.md"
POLICIES_FILE = "policies.md"
# A folder of studies that lists its studies (paths relative to it, one a line): the folder's
# reports join exactly these, e.g. a sibling folder's study beside its own.
STUDIES_FILE = "studies.txt"
FIGURE_FILES = ("learning_curves.png", "scores.png", "tau.png", "divergence.png")


@dataclasses.dataclass(frozen=True)
class StudyConfig:
  """A whole study: one task, a grid of methods x seeds, and every part's settings.

  Attributes:
    task: the environment and its episode budget.
    methods: names from `tsoft_jax.PRESETS` (none, hard, soft, t-soft), each optionally
      with overrides (`method_spec`: `soft[tau=0.1]`, `soft[object=value]`,
      `t-soft[rule=mdrl]`, ...).
    seeds: trials per method; trial k is seeded with first_seed + k.
    network, agent, optimizer: the parts' settings (the paper's by default).
    chunk_steps: env steps per compiled chunk (the host checkpoints between chunks).
    test_episodes: episodes of the deterministic test policy per agent (the paper: 50).
    first_seed: the first trial's seed. A study too long for one sitting runs as parts with
      disjoint seeds (`--first-seed 0 --seeds 4`, then `--first-seed 4 ...`), each finished
      on its own; `python -m experiments merge` joins them into the whole study.
    target_rule: the t-soft rule of the methods that do not name their own (`parse_rule`:
      paper, alg1, mdrl, or parts such as `eps=1e-20,warm=0`).
  """

  task: TaskConfig = dataclasses.field(default_factory=TaskConfig)
  methods: tuple[str, ...] = ("none", "hard", "soft", "t-soft")
  seeds: int = 10
  network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
  agent: AgentConfig = dataclasses.field(default_factory=AgentConfig)
  optimizer: OptimizerConfig = dataclasses.field(default_factory=OptimizerConfig)
  chunk_steps: int = 5000
  test_episodes: int = 50
  first_seed: int = 0
  target_rule: str = "paper"

  def __post_init__(self):
    parse_rule(self.target_rule)  # raises ValueError listing the valid rules
    for name in self.methods:
      method_spec(name, self.target_rule)  # raises ValueError listing the valid names
    if not self.methods:
      raise ValueError("at least one method is needed")
    if len(set(self.methods)) != len(self.methods):
      raise ValueError(f"methods repeat: {self.methods}")
    for name in ("seeds", "chunk_steps", "test_episodes"):
      if int(getattr(self, name)) < 1:
        raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
    if int(self.first_seed) < 0:
      raise ValueError(f"first_seed must be a non-negative integer, got {self.first_seed}")
    if self.task.episode_budget < 1:
      raise ValueError(f"episodes must be a positive integer, got {self.task.episode_budget}")
    if self.task.max_steps is not None and int(self.task.max_steps) < 1:
      raise ValueError(f"max_steps must be a positive integer or None, got {self.task.max_steps}")
    validate_agent_config(self.agent)

  @functools.cached_property
  def method_specs(self) -> dict[str, MethodSpec]:
    """Each method's `MethodSpec` under this study's default rule, parsed once."""
    return {name: method_spec(name, self.target_rule) for name in self.methods}

  @property
  def grid(self) -> list[tuple[str, int]]:
    """The agents, in order: (method, seed) for each method, seeds first_seed.. (seeds of them)."""
    seeds = range(self.first_seed, self.first_seed + self.seeds)
    return [(m, s) for m in self.methods for s in seeds]

  def agent_inputs(self) -> tuple[jax.Array, AgentSpec]:
    """The traced per-agent inputs of `Trainer.init` / `run_chunk`: seeds and `AgentSpec`s.

    Every agent gets this study's agent and optimizer values; to sweep one of them, replace
    its leaf with a vector over the agents (see `AgentSpec`).
    """
    grid = self.grid
    seeds = jnp.array([s for _, s in grid], jnp.int32)
    per_agent = lambda x: jnp.full((len(grid),), x, jnp.float32)
    methods = [self.method_specs[m] for m, _ in grid]
    spec = AgentSpec(
      method=tsoft_jax.stack_configs([m.update for m in methods]),
      agent=jax.tree.map(per_agent, self.agent),
      optimizer=jax.tree.map(per_agent, self.optimizer),
      targets=TargetNetworks(
        *(
          jnp.array([getattr(m.targets, net) for m in methods], jnp.float32)
          for net in TargetNetworks._fields
        )
      ),
      step_cap=jnp.full((len(grid),), self.task.step_budget, jnp.int32),
    )
    return seeds, spec


def config_to_dict(config: StudyConfig) -> dict:
  """A `StudyConfig` as the JSON-ready dict of config.json's "study"."""
  return json.loads(json.dumps(dataclasses.asdict(config), default=str))


def _legacy_rule(agent: dict) -> str:
  """The rule of a folder written before `StudyConfig.target_rule` (experiments <= 0.4).

  tsoft_jax 0.4's folders keep it in the agent's `target_eps` / `target_warm_start`; folders
  written before those fields existed ran the code of their day: the MDRL rule (tsoft_jax
  <= 0.3; the 2026-12-14 studies), not today's default.
  """
  mdrl = tsoft_jax.RULES["mdrl"]
  eps = agent.pop("target_eps", mdrl["eps"])
  warm_start = agent.pop("target_warm_start", mdrl["warm_start"])
  return rule_text(eps, warm_start)


def config_from_dict(data: dict) -> StudyConfig:
  """The `StudyConfig` of a config.json's "study" (any version's; see `_legacy_rule`).

  The task, methods and seeds are required; a missing section or field takes its default.
  """
  agent = dict(data.get("agent", {}))
  rule = data["target_rule"] if "target_rule" in data else _legacy_rule(agent)
  defaults = StudyConfig()
  return StudyConfig(
    task=TaskConfig(**data["task"]),
    methods=tuple(data["methods"]),
    seeds=int(data["seeds"]),
    network=NetworkConfig(**data.get("network", {})),
    agent=AgentConfig(**agent),
    optimizer=OptimizerConfig(**data.get("optimizer", {})),
    chunk_steps=int(data.get("chunk_steps", defaults.chunk_steps)),
    test_episodes=int(data.get("test_episodes", defaults.test_episodes)),
    first_seed=int(data.get("first_seed", 0)),
    target_rule=rule,
  )
