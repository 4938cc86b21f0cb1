"""Soft vs t-soft in replay agents: rejax's SAC and TD3, clean and with corrupted rewards.

One compiled program per (agent, task) runs every condition: nu in {inf (soft: rejax's own
agent), 1 (t-soft)} x reward corruption probability in {0, p} x seeds, all traced per agent
(`tsoft_jax.rejax`). tau = 0.005 (polyak 0.995); rejax's defaults otherwise. It runs on the
study engine (`experiments.engine`): one chunk per evaluation, a progress line and an atomic
checkpoint after each, a resume with the same command, the agents sharded over the devices.

The outlier models (`CorruptedRewards`, `--outlier`): with probability p (default 1%) the
reward an agent learns from is multiplied by `scale` (`scale`, the default and the first
study's), gets +-scale added (`sign`) or scale x Cauchy noise (`cauchy`), or the observation
it receives is scaled (`obs-glitch`); the agent is evaluated on the clean task.
`OUTLIER_EFFECTS` states what each does to the expected target. `jumps` measures what they do
to the online critic (`critic_jumps`).

  python -m experiments offpolicy run --agent sac --task pendulum --steps 20000 --out DIR
  python -m experiments offpolicy merge PART... --out DIR   # seed parts (--first-seed)
  python -m experiments offpolicy jumps --agent sac --task pendulum --steps 20000 \\
      --outlier sign --out DIR                  # what outliers do to the online critic
  python -m experiments offpolicy levels --task halfcheetah --out DIR  # a probe's floor
  python -m experiments offpolicy report DIR    # DIR/offpolicy.md and figures, all subfolders
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import functools
import itertools
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

if __name__ == "__main__":  # the old entry point: one line naming the command
  sys.exit("python -m experiments.offpolicy is now: python -m experiments offpolicy ...")

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

import tsoft_jax
from experiments import engine
from experiments.config import REPLAY_TASKS, task_spec

AGENTS = ("sac", "td3", "dqn")
DISCRETE_AGENTS = ("dqn",)  # the agents of tasks with discrete actions
EXTENDABLE_AGENTS = ("sac", "td3")  # nothing in them depends on the budget (`run`, extend)
# Per agent: the train state's online network and its target (and the target's TSoftState
# beside it, `TSoftTargetMixin.tsoft_field`): the one that the evaluations and jumps read.
CRITICS = {
  "sac": ("critic_ts", "critic_target_params"),
  "td3": ("critic_ts", "critic_target_params"),
  "dqn": ("q_ts", "q_target_params"),
}
EVALS_FILE = "evals.csv"
EVAL_FIELDS = ("return", "rate_mean", "rate_min", "rate_max", "divergence", "q_target")
LEARNING_STARTS = 2048  # rejax's `fill_buffer` default: no update before this step
NU_TSOFT = 1.0  # t-soft's nu (the paper's); soft is nu = inf


@struct.dataclass
class CorruptedParams:
  """The wrapped task's parameters and the outlier model's (both traced)."""

  inner: Any
  prob: chex.Scalar = 0.0
  scale: chex.Scalar = 100.0


OUTLIERS = {
  "scale": "with probability prob the learning reward r is replaced by scale * r",
  "sign": "with probability prob the learning reward r gets scale * (+1 or -1, at random) added",
  "cauchy": "with probability prob the learning reward r gets scale * (standard Cauchy) added",
  "obs-glitch": "with probability prob the observation the agent receives is scaled by scale",
}
# What each model does to the expected TD target r + gamma Q(s', a') (docs/offpolicy.md).
OUTLIER_EFFECTS = {
  "scale": "E[r] becomes (1 + prob (scale - 1)) E[r]: another task (x 1.99 at 1% x 100)",
  "sign": "none: the added noise has mean 0 (its variance is prob * scale^2)",
  "cauchy": "none in the median (symmetric about 0); the mean is undefined (Cauchy tails)",
  "obs-glitch": "a bias of prob * gamma * (Q(glitched s') - Q(s')) from the glitched states;"
  " the task's physics is untouched",
}


class CorruptedRewards:
  """A gymnax-style task whose learning signal holds outliers with probability
  `params.prob`, by one of the `OUTLIERS` models (static: `model`). The draws use keys
  folded from the step's, so the task itself sees the key it would see unwrapped, and
  prob = 0 is the clean task exactly. The agents are evaluated on the clean task."""

  def __init__(self, env, model: str = "scale"):
    if model not in OUTLIERS:
      raise ValueError(f"unknown outlier model {model!r}; valid: {', '.join(OUTLIERS)}")
    self.env = env
    self.model = model

  @property
  def default_params(self) -> CorruptedParams:
    return CorruptedParams(inner=self.env.default_params)

  def reset(self, key, params: CorruptedParams):
    return self.env.reset(key, params.inner)

  def step(self, key, state, action, params: CorruptedParams):
    obs, state, reward, done, info = self.env.step(key, state, action, params.inner)
    hit = jax.random.bernoulli(jax.random.fold_in(key, 0x5EED), params.prob)
    draw = jax.random.fold_in(key, 0x5EEE)
    if self.model == "scale":
      reward = jnp.where(hit, params.scale * reward, reward)
    elif self.model == "sign":
      sign = jnp.where(jax.random.bernoulli(draw), 1.0, -1.0)
      reward = jnp.where(hit, reward + params.scale * sign, reward)
    elif self.model == "cauchy":
      reward = jnp.where(hit, reward + params.scale * jax.random.cauchy(draw), reward)
    else:  # obs-glitch
      obs = jnp.where(hit, params.scale * obs, obs)
    return obs, state, reward, done, info

  def action_space(self, params: CorruptedParams):
    return self.env.action_space(params.inner)

  def observation_space(self, params: CorruptedParams):
    return self.env.observation_space(params.inner)


def method_name(nu: float) -> str:
  """A study's name for the method of t-soft's `nu`: soft (inf), t-soft (the paper's nu = 1)
  or t-soft at another nu (evals.csv's "method" column)."""
  if math.isinf(nu):
    return "soft"
  return "t-soft" if nu == NU_TSOFT else f"t-soft nu={nu:g}"


def parse_nus(text: str) -> tuple[float, ...]:
  """'inf,1,0.3' -> (inf, 1.0, 0.3); ValueError for anything else."""
  try:
    nus = tuple(float(part) for part in text.split(","))
  except ValueError:
    raise ValueError(f"nu must be comma-separated numbers or inf, got {text!r}") from None
  if not all(nu > 0 for nu in nus) or len(set(nus)) != len(nus):
    raise ValueError(f"nu must be distinct values > 0 (inf: soft), got {text!r}")
  return nus


class ReplayStudy(NamedTuple):
  """One replay-agent study: soft and t-soft x clean and corrupted x seeds of one
  (agent, task). Hashable: the engine compiles one program per study without its seeds."""

  agent: str
  task: str
  steps: int
  eval_every: int
  seeds: int = 10
  first_seed: int = 0
  prob: float = 0.01
  scale: float = 100.0
  tau: float = 0.005
  rule: str = "paper"
  learning_starts: int = LEARNING_STARTS
  outlier: str = "scale"
  target_every: int = 1  # rejax's target_update_freq: DQN's hard copy is tau = 1 every N
  nus: tuple[float, ...] = (math.inf, NU_TSOFT)  # the methods: inf is soft, the rest t-soft

  def check(self) -> None:
    """Raises ValueError, naming the field and the valid values, for a study that cannot run."""
    if self.agent not in AGENTS:
      raise ValueError(f"unknown agent {self.agent!r}; valid: {', '.join(AGENTS)}")
    discrete = task_spec(self.task, replay=True).replay.discrete  # ValueError: valid tasks
    if discrete != (self.agent in DISCRETE_AGENTS):
      actions = "discrete" if discrete else "continuous"
      valid = [t for t in REPLAY_TASKS if task_spec(t, replay=True).replay.discrete != discrete]
      raise ValueError(
        f"{self.agent} does not run {self.task} (its actions are {actions}); valid tasks for"
        f" {self.agent}: {', '.join(valid)}"
      )
    if self.target_every < 1 or int(self.target_every) != self.target_every:
      raise ValueError(f"target_every must be a positive integer, got {self.target_every!r}")
    if self.rule not in tsoft_jax.RULES:
      raise ValueError(f"unknown rule {self.rule!r}; valid: {', '.join(tsoft_jax.RULES)}")
    if self.outlier not in OUTLIERS:
      raise ValueError(f"unknown outlier model {self.outlier!r}; valid: {', '.join(OUTLIERS)}")
    positive = {"steps": self.steps, "eval_every": self.eval_every, "seeds": self.seeds}
    for name, value in positive.items():
      if int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if self.first_seed < 0 or self.learning_starts < 0:
      raise ValueError("first_seed and learning_starts must be integers >= 0")
    if not 0.0 <= self.prob <= 1.0:
      raise ValueError(f"prob must be a probability in [0, 1], got {self.prob!r}")
    if not 0.0 < self.tau <= 1.0:
      raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
    nus = tuple(self.nus)
    if not nus or len(set(nus)) != len(nus) or not all(nu > 0 for nu in nus):
      raise ValueError(f"nus must be distinct values > 0 (inf: soft), got {self.nus!r}")

  @property
  def grid(self) -> list[tuple[float, float, int]]:
    """(nu, corruption probability, seed) per agent, in the carry's order."""
    # prob = 0: clean runs only (a budget probe), not the clean runs twice.
    probs = (0.0, self.prob) if self.prob > 0 else (0.0,)
    conditions = [(nu, p) for nu in self.nus for p in probs]
    seeds = range(self.first_seed, self.first_seed + self.seeds)
    return [(nu, p, s) for nu, p in conditions for s in seeds]

  def agent_inputs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The traced per-agent inputs: nu, the corruption probability, the PRNG key."""
    grid = self.grid
    nus = np.array([g[0] for g in grid], np.float32)
    probs = np.array([g[1] for g in grid], np.float32)
    keys = np.asarray(jax.vmap(jax.random.PRNGKey)(jnp.array([g[2] for g in grid])))
    return nus, probs, keys

  def describe(self) -> dict:
    """config.json's "study": what runs (the report reads tau, nu and the budget here)."""
    return dict(
      agent=self.agent,
      task=self.task,
      steps=self.steps,
      eval_every=self.eval_every,
      seeds=self.seeds,
      first_seed=self.first_seed,
      tau=self.tau,
      # The first study's methods (soft, t-soft at the paper's nu) are described as they were.
      **(
        {"nu_tsoft": NU_TSOFT}
        if tuple(self.nus) == (math.inf, NU_TSOFT)
        else {"methods": [method_name(nu) for nu in self.nus]}
      ),
      rule=self.rule,
      corruption=dict(
        prob=self.prob,
        scale=self.scale,
        model=OUTLIERS[self.outlier],
        # The first study's (scale) is described as it was, so that its folders resume.
        **(
          {}
          if self.outlier == "scale"
          else {"name": self.outlier, "effect_on_target": OUTLIER_EFFECTS[self.outlier]}
        ),
      ),
      rejax_defaults_otherwise=True,
      learning_starts=self.learning_starts,
      **({"target_every": self.target_every} if self.target_every != 1 else {}),
      agents=len(self.grid),
    )


def make_study(study: ReplayStudy):
  """The study's agent configured for its task, and `train(nu, prob, key) -> evaluations`.

  Evaluations (one before learning and one every `eval_every` steps): the mean clean return
  over the task's evaluation episodes, the critic target's mean / min / max tau_i, the
  divergence of the critic from its target (the unweighted mean over the critic's leaves of
  each leaf's mean |theta - phi|, not the mean over all parameters), and the target critic's
  mean Q on a replay sample (what the corrupted rewards inflate). `train` is rejax's whole
  run in one call (`Algorithm.train`); the study engine runs the same steps in chunks
  (`replay_family`).
  """
  from rejax.compat import create
  from rejax.evaluate import evaluate

  from tsoft_jax.rejax import TSoftDQN, TSoftSAC, TSoftTargetMixin, TSoftTD3

  study.check()
  agent = study.agent
  env_name, backend, eval_episodes, _ = task_spec(study.task, replay=True).replay
  clean_env, clean_params = create(env_name, **({"backend": backend} if backend else {}))
  env = CorruptedRewards(clean_env, study.outlier)
  rule_kw = tsoft_jax.RULES[study.rule]
  cls = {"sac": TSoftSAC, "td3": TSoftTD3, "dqn": TSoftDQN}[agent]
  online_field, target_field = CRITICS[agent]
  algo = cls.create(
    env=env,
    env_params=CorruptedParams(inner=clean_params, scale=study.scale),
    polyak=1.0 - study.tau,
    total_timesteps=study.steps,
    eval_freq=study.eval_every,
    fill_buffer=study.learning_starts,
    target_update_freq=study.target_every,
    target_eps=rule_kw["eps"],
    target_warm_start=rule_kw["warm_start"],
  )
  max_steps = int(clean_params.max_steps_in_episode)

  def eval_callback(algo, ts, rng):
    rng_eval, rng_sample = jax.random.split(rng)
    _, returns = evaluate(
      algo.make_act(ts), rng_eval, clean_env, clean_params, eval_episodes, max_steps
    )
    stats = tsoft_jax.tsoft_statistics(getattr(ts, TSoftTargetMixin.tsoft_field(target_field)))
    online, target = getattr(ts, online_field).params, getattr(ts, target_field)
    diffs = [
      jnp.mean(jnp.abs(p - t))
      for p, t in zip(jax.tree.leaves(online), jax.tree.leaves(target), strict=True)
    ]
    batch = ts.replay_buffer.sample(256, rng_sample)
    if agent == "dqn":  # the target's value of the greedy action
      q = jnp.max(algo.agent.apply(target, batch.obs), axis=-1)
    else:
      if agent == "sac":
        action, _ = algo.actor.apply(
          ts.actor_ts.params, batch.obs, rng_sample, method="action_log_prob"
        )
      else:
        action = algo.actor.apply(ts.actor_ts.params, batch.obs)
      q = algo.vmap_critic(target, batch.obs, action)
    return {
      "return": returns.mean(),
      "rate_mean": stats["rate_mean"],
      "rate_min": stats["rate_min"],
      "rate_max": stats["rate_max"],
      "divergence": jnp.mean(jnp.stack(diffs)),
      "q_target": jnp.mean(q),
    }

  algo = algo.replace(eval_callback=eval_callback)

  def train(nu, prob, key):
    variant = algo.replace(nu=nu, env_params=algo.env_params.replace(prob=prob))
    return variant.train(key)[1]

  return algo, train


@struct.dataclass
class ReplayCarry:
  """One agent's carry on the engine: rejax's train state (as a dict of its fields: rejax
  builds its state class anew at every trace), the evaluations so far and their count."""

  train_state: dict
  evals: jax.Array  # (evaluations, len(EVAL_FIELDS)): one before learning, one per chunk
  evaluated: jax.Array  # evaluations written


def _lockstep(train_state: dict) -> tuple:
  """The fields every agent of a study shares: the step count, the buffer's write position."""
  buffer = train_state["replay_buffer"]
  return train_state["global_step"], buffer.index, buffer.full


def _with_lockstep(train_state: dict, lockstep: tuple) -> dict:
  step, index, full = lockstep
  buffer = train_state["replay_buffer"].replace(index=index, full=full)
  return {**train_state, "global_step": step, "replay_buffer": buffer}


def _with_buffer(carry: ReplayCarry, buffer) -> ReplayCarry:
  return carry.replace(train_state={**carry.train_state, "replay_buffer": buffer})


def _steps_per_iteration(algo) -> int:
  """Environment steps in one rejax `train_iteration` (TD3's is `policy_delay` steps)."""
  from rejax.algos.td3 import TD3

  return algo.num_envs * (algo.policy_delay if isinstance(algo, TD3) else 1)


def _iterations_per_eval(algo) -> int:
  """rejax's `train_iteration`s between two evaluations (as `Algorithm.train` counts them)."""
  return int(np.ceil(algo.eval_freq / _steps_per_iteration(algo)))


@functools.lru_cache(maxsize=4)
def replay_family(study: ReplayStudy) -> engine.Family:
  """The study's `engine.Family`: one chunk is rejax's `eval_iteration` (the steps between
  two evaluations, then the evaluation), so a chunked run is rejax's one-call `train`.

  Build it from a study with `seeds=1, first_seed=0, nus=(inf,)`: the keys and nu are
  traced inputs, so every seed count, part and set of nu shares the family (the program is
  compiled per agent count).
  """
  algo, _ = make_study(study)
  chunks = int(np.ceil(algo.total_timesteps / algo.eval_freq))
  iterations = _iterations_per_eval(algo)
  state_class = type(jax.eval_shape(algo.init_state, jax.random.PRNGKey(0)))

  def variant(nu, prob):
    return algo.replace(nu=nu, env_params=algo.env_params.replace(prob=prob))

  def as_dict(ts) -> dict:
    return {f.name: getattr(ts, f.name) for f in dataclasses.fields(ts)}

  def row(evaluation: dict) -> jax.Array:
    return jnp.stack([jnp.asarray(evaluation[name], jnp.float32) for name in EVAL_FIELDS])

  def init_one(nu, prob, key) -> ReplayCarry:
    algo_i = variant(nu, prob)
    ts = algo_i.init_state(key)
    evals = jnp.zeros((chunks + 1, len(EVAL_FIELDS)), jnp.float32)
    first = row(algo_i.eval_callback(algo_i, ts, ts.rng))
    return ReplayCarry(as_dict(ts), evals.at[0].set(first), jnp.ones((), jnp.int32))

  def chunk_one(carry: ReplayCarry, nu, prob, lockstep) -> ReplayCarry:
    algo_i = variant(nu, prob)
    ts = state_class(**_with_lockstep(carry.train_state, lockstep))
    ts = jax.lax.fori_loop(0, iterations, lambda _, ts: algo_i.train_iteration(ts), ts)
    evaluation = row(algo_i.eval_callback(algo_i, ts, ts.rng))
    return ReplayCarry(
      as_dict(ts), carry.evals.at[carry.evaluated].set(evaluation), carry.evaluated + 1
    )

  def run_chunk(carry: ReplayCarry, inputs) -> ReplayCarry:
    # The agents step in lockstep: the step count and the replay buffer's write position
    # are one value for all (agent 0's), unbatched, as in rejax's own vmapped `train`. A
    # batched step count would turn rejax's `lax.cond`s (no update before learning starts,
    # the target's interval) into selects that run both branches, and a batched write
    # position the buffer's in-place writes into scatters: 0.43x the one-call runner
    # (docs/offpolicy.md).
    lockstep = _lockstep(jax.tree.map(lambda x: x[0], carry.train_state))
    return jax.vmap(chunk_one, in_axes=(0, 0, 0, None))(carry, inputs[0], inputs[1], lockstep)

  def counts(progress) -> engine.Counts:
    evaluated, steps = progress
    done = (evaluated - 1) / chunks
    return engine.Counts(
      float(done.mean()), float(done.min()), int(evaluated.min()), int(steps.sum()),
      bool((done >= 1).all()),
    )  # fmt: skip

  def to_checkpoint(carry: ReplayCarry) -> ReplayCarry:
    # The replay buffers are most of the carry, and rejax fills them from row 0 (its
    # `jnp.empty` rows are zeros): keep the filled rows only.
    buffer = carry.train_state["replay_buffer"]
    filled = int(np.max(np.where(np.asarray(buffer.full), buffer.size, np.asarray(buffer.index))))
    data = jax.tree.map(lambda x: x[:, :filled], buffer.data)
    return carry.replace(
      train_state={**carry.train_state, "replay_buffer": buffer.replace(data=data)}
    )

  def from_checkpoint(stored: ReplayCarry, template: ReplayCarry) -> ReplayCarry:
    buffer = stored.train_state["replay_buffer"]

    def pad(x, like):
      rows = like.shape[1] - np.shape(x)[1]
      if rows < 0:
        raise ValueError("more buffer rows than the buffer holds")
      return np.concatenate([x, np.zeros((x.shape[0], rows, *x.shape[2:]), x.dtype)], axis=1)

    like = template.train_state["replay_buffer"].data
    data = jax.tree.map(pad, buffer.data, like)
    # A study extended to a longer budget (`run(..., extend=True)`) has room for more
    # evaluations than its checkpoint holds: the rows to come start as zeros.
    evals = pad(stored.evals, template.evals)
    return stored.replace(
      train_state={**stored.train_state, "replay_buffer": buffer.replace(data=data)},
      evals=evals,
    )

  return engine.Family(
    name=study.agent,
    init=lambda inputs: jax.vmap(init_one)(*inputs),
    run_chunk=run_chunk,
    evaluate=lambda carry, inputs: carry.evals,
    progress=lambda carry: (carry.evaluated, carry.train_state["global_step"]),
    counts=counts,
    max_chunks=chunks,
    unit="evaluations",
    to_checkpoint=to_checkpoint,
    from_checkpoint=from_checkpoint,
  )


def write_evals(path: Path, study: ReplayStudy, evals: np.ndarray) -> Path:
  """evals.csv: one row per agent and evaluation (the values with 6 significant digits)."""
  with open(path, "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(["agent", "task", "method", "corruption", "seed", "eval", "step", *EVAL_FIELDS])
    for i, (nu, p, seed) in enumerate(study.grid):
      method = method_name(nu)
      for k in range(evals.shape[1]):
        row = [float(v) for v in evals[i, k]]
        writer.writerow(
          [study.agent, study.task, method, p, seed, k, k * study.eval_every,
           *(f"{v:.6g}" for v in row)]
        )  # fmt: skip
  return path


def shorter_budget_of(study: ReplayStudy) -> Callable[[dict], bool]:
  """`existing study -> bool`: whether a folder's study (config.json's "study") is `study`
  at a shorter budget that ends on an evaluation, so that `study` may continue its agents.
  Only SAC and TD3: nothing in them depends on the budget, while DQN's ε decays over it."""
  wanted = study.describe()

  def shorter(existing: dict) -> bool:
    if study.agent not in EXTENDABLE_AGENTS or not isinstance(existing, dict):
      return False
    steps = existing.get("steps")
    return (
      isinstance(steps, int)
      and 0 < steps < study.steps
      and steps % study.eval_every == 0
      and {**existing, "steps": study.steps} == wanted
    )

  return shorter


def _written_study(out_dir: Path) -> dict | None:
  path = out_dir / engine.CONFIG_FILE
  return json.loads(path.read_text()).get("study") if path.exists() else None


def run(
  study: ReplayStudy,
  out_dir: str | Path,
  *,
  progress: bool = False,
  max_chunks: int | None = None,
  extend: bool = False,
) -> Path | None:
  """Runs (or resumes) `study` (soft and t-soft x clean and corrupted x seeds) into `out_dir`
  on the study engine: one chunk per evaluation, a checkpoint after each, the agents sharded
  over the devices. Writes evals.csv and config.json (what ran: tau, rule, learning_starts,
  budget, commit, versions, machine, and this stretch's timing). Returns evals.csv's path,
  or None when `max_chunks` stopped it early (resumable).

  `extend`: the folder may hold this study at a shorter budget, finished or not
  (`shorter_budget_of`); its agents go on from their checkpoint to `study.steps`, the
  shorter budget's evals.csv is kept as `evals_<steps>_steps.csv` and config.json records
  the shorter study in "extended_from". In one process (a sharded checkpoint is refused).

  Raises:
    ValueError: a study that cannot run (`ReplayStudy.check`), or `extend` for DQN.
    engine.StudyMismatchError: the folder holds another study (nothing is touched).
  """
  out_dir = Path(out_dir)
  study.check()
  if extend and study.agent not in EXTENDABLE_AGENTS:
    raise ValueError(
      f"--extend continues {' and '.join(a.upper() for a in EXTENDABLE_AGENTS)} studies only:"
      f" {study.agent.upper()}'s exploration schedule spans its budget, so a longer budget"
      " is another run"
    )
  shorter = shorter_budget_of(study)

  def write(out_dir: Path, outputs, evals) -> None:
    write_evals(out_dir / EVALS_FILE, study, np.asarray(evals))

  with engine.exclusive(out_dir):  # one writer per folder
    existing = _written_study(out_dir)
    extending = shorter(existing) and engine.has_checkpoint(out_dir)
    if extending and not extend:
      raise engine.StudyMismatchError(
        f"{out_dir} holds this study at {existing['steps']:,} steps: add --extend to continue"
        f" its agents to {study.steps:,}, or use another --out folder"
      )
    engine.prepare_out_dir(
      out_dir,
      study.describe(),
      agents=[{"nu": nu, "corruption": p, "seed": s} for nu, p, s in study.grid],
      rerun=" ".join(_rerun_argv(study, out_dir)),
      versions=("rejax", "gymnax"),
      results_file=EVALS_FILE,
      extends=shorter if extend else None,
    )
    if extending and (out_dir / EVALS_FILE).exists():
      (out_dir / EVALS_FILE).rename(out_dir / f"evals_{existing['steps']}_steps.csv")
    family = replay_family(study._replace(seeds=1, first_seed=0, nus=(math.inf,)))
    outcome = engine.run(
      family, study.agent_inputs(), out_dir, write, progress=progress, max_chunks=max_chunks
    )
    if not outcome["finished"]:
      return None
    engine.record_timing(out_dir, outcome["timing"])
  return out_dir / EVALS_FILE


def merge_parts(parts: list[Path], out_dir: Path) -> Path:
  """Joins seed parts of one study (`--first-seed`) into the whole study's evals.csv, its
  rows in the order one run of all the seeds writes them, and a config.json whose "parts"
  keep each part's provenance. Raises ValueError for parts of different studies, parts
  whose seeds overlap or leave a gap, and unfinished parts."""
  configs, rows = [], []
  for part in map(Path, parts):
    if not (part / EVALS_FILE).exists():
      raise ValueError(f"{part} has no {EVALS_FILE} (unfinished, or not a study folder)")
    configs.append(json.loads((part / engine.CONFIG_FILE).read_text()))
    with open(part / EVALS_FILE, newline="") as f:
      rows.append(list(csv.reader(f)))
  studies = [c["study"] for c in configs]
  grid_free = [{k: v for k, v in st.items() if k not in ("seeds", "first_seed", "agents")}
               for st in studies]  # fmt: skip
  if any(g != grid_free[0] for g in grid_free):
    raise ValueError("the parts are of different studies (their config.json differ)")
  spans = sorted((st["first_seed"], st["first_seed"] + st["seeds"]) for st in studies)
  if any(a[1] != b[0] for a, b in itertools.pairwise(spans)):
    raise ValueError(f"the parts' seeds must follow one another without a gap: {spans}")
  header = rows[0][0]
  if any(r[0] != header for r in rows):
    raise ValueError(f"the parts' {EVALS_FILE} have different columns")
  body = [row for part_rows in rows for row in part_rows[1:]]
  method, corruption, seed, evaluation = (header.index(k) for k in
                                          ("method", "corruption", "seed", "eval"))  # fmt: skip
  conditions = list(dict.fromkeys((r[method], r[corruption]) for r in rows[0][1:]))
  body.sort(key=lambda r: (conditions.index((r[method], r[corruption])), int(r[seed]),
                           int(r[evaluation])))  # fmt: skip
  out_dir = Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  with open(out_dir / EVALS_FILE, "w", newline="") as f:
    csv.writer(f).writerows([header, *body])
  whole = {**studies[0], "first_seed": spans[0][0], "seeds": spans[-1][1] - spans[0][0]}
  whole["agents"] = sum(st["agents"] for st in studies)
  merged = {
    "study": whole,
    "parts": [
      {"folder": str(part), **{k: c[k] for k in c if k not in ("study", "agents")}}
      for part, c in zip(parts, configs, strict=True)
    ],
  }
  (out_dir / engine.CONFIG_FILE).write_text(json.dumps(merged, indent=2) + "\n")
  return out_dir / EVALS_FILE


# --- the levels a budget probe must clear ------------------------------------------------

LEVELS_FILE = "levels.json"
LEVEL_POLICIES = {
  "random": "uniform random actions",
  "zero": "the zero action every step (standing still; continuous actions only)",
}


def reference_levels(task: str, episodes: int = 16, seed: int = 0) -> dict:
  """The returns a budget probe's learning is measured against (issue: soft's mean return
  must clearly leave the random and standing-still levels): `LEVEL_POLICIES` on the clean
  task, over `episodes` episodes of at most the task's length, with rejax's `evaluate` (what
  the studies' evaluations run). Per policy: the mean return, its 95% CI half-width, the
  lowest and highest episode return and the mean episode length."""
  from rejax.compat import create
  from rejax.evaluate import evaluate

  from experiments.results.stats import mean_ci

  if int(episodes) != episodes or episodes < 2:
    raise ValueError(f"episodes must be an integer >= 2, got {episodes!r}")
  env_name, backend, _, discrete = task_spec(task, replay=True).replay
  env, params = create(env_name, **({"backend": backend} if backend else {}))
  space = env.action_space(params)
  policies = {"random": lambda obs, rng: space.sample(rng)}
  if not discrete:
    policies["zero"] = lambda obs, rng: jnp.zeros(space.shape, jnp.float32)
  levels = {}
  for name, act in policies.items():
    lengths, returns = evaluate(
      act, jax.random.PRNGKey(seed), env, params, episodes, int(params.max_steps_in_episode)
    )
    returns = np.asarray(returns, np.float64)
    mean, half = mean_ci(returns)
    levels[name] = {
      "policy": LEVEL_POLICIES[name],
      "mean": round(float(mean), 2),
      "ci95": round(float(half), 2),
      "min": round(float(returns.min()), 2),
      "max": round(float(returns.max()), 2),
      "episode_length": round(float(np.mean(lengths)), 1),
    }
  return {"task": task, "env": env_name, "episodes": episodes, "seed": seed, "levels": levels}


def write_levels(task: str, out_dir: Path, episodes: int = 16, seed: int = 0) -> Path:
  """`reference_levels` into `out_dir`/levels.json, with the command and commit (the report
  draws each level into its task's return panel)."""
  measured = reference_levels(task, episodes, seed)
  out_dir = Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  revision = engine.source_revision()
  measured["command"] = (
    f"python -m experiments offpolicy levels --task {task} --episodes {episodes}"
    f" --seed {seed} --out {out_dir}"
  )
  measured["commit"] = revision["git_commit"]
  measured["date"] = datetime.date.today().isoformat()
  path = out_dir / LEVELS_FILE
  path.write_text(json.dumps(measured, indent=2) + "\n")
  return path


# --- the online critic's jumps ---------------------------------------------------------

JUMPS_FILE = "jumps.csv"
JUMP_QUANTILES = (0.5, 0.9, 0.99, 0.999, 1.0)
JUMP_THRESHOLD = 10.0  # "a jump": ten times the clean run's median for that seed and leaf


def critic_jumps(study: ReplayStudy) -> dict[str, np.ndarray]:
  """What the outliers do to the online critic, measured on soft agents (nu = inf: rejax's
  numbers) clean and with outliers, over `study.seeds` seeds, at every update.

  Returns `delta2`, each critic leaf's Delta^2 = mean((theta - phi)^2) between the online
  critic after its update and the target before its own (eq. 9: what t-soft's weights read),
  and `step2`, each leaf's mean((theta_after - theta_before)^2), the update itself, both of
  shape (2 conditions: clean, outliers; seeds; updates; leaves), and `learning`, which
  iterations updated (after `learning_starts`).
  """
  algo, _ = make_study(study)
  iterations = int(np.ceil(study.steps / _steps_per_iteration(algo)))

  def run(prob, key):
    agent = algo.replace(nu=jnp.inf, env_params=algo.env_params.replace(prob=prob))

    online_field, target_field = CRITICS[study.agent]

    def body(ts, _):
      before, target = getattr(ts, online_field).params, getattr(ts, target_field)
      ts = agent.train_iteration(ts)
      after = getattr(ts, online_field).params

      def mean_square(a, b):
        return jnp.stack(
          [
            jnp.mean(jnp.square(x - y))
            for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
          ]
        )

      learning = ts.global_step > study.learning_starts
      return ts, (mean_square(after, target), mean_square(after, before), learning)

    _, out = jax.lax.scan(body, agent.init_state(key), None, iterations)
    return out

  seeds = jnp.arange(study.first_seed, study.first_seed + study.seeds)
  keys = jax.vmap(jax.random.PRNGKey)(seeds)
  grid = jax.vmap(jax.vmap(run, in_axes=(None, 0)), in_axes=(0, None))
  delta2, step2, learning = jax.jit(grid)(jnp.array([0.0, study.prob]), keys)
  return {
    "delta2": np.asarray(delta2),
    "step2": np.asarray(step2),
    "learning": np.asarray(learning[0, 0]),
  }


JUMP_WINDOW = 500  # updates: the clean run's median is taken per window (Delta^2 trends)


def jump_summary(measured: dict[str, np.ndarray]) -> list[dict]:
  """Per measure and condition: the quantiles of every update's value over the clean run's
  median for the same seed, leaf and window of `JUMP_WINDOW` updates (updates after learning
  starts, pooled over seeds, leaves and windows; a window's median follows the slow trend
  of Delta^2 over training, so that what stands out is a jump), and the share of updates at
  or above `JUMP_THRESHOLD` times it."""
  rows = []
  for measure in ("delta2", "step2"):
    values = measured[measure][:, :, measured["learning"], :]  # (condition, seed, update, leaf)
    windows = max(1, values.shape[2] // JUMP_WINDOW)
    values = values[:, :, : windows * (values.shape[2] // windows)]
    shaped = values.reshape(*values.shape[:2], windows, -1, values.shape[-1])
    scale = np.median(shaped[0], axis=2, keepdims=True)  # the clean run's, per seed, window, leaf
    relative = shaped / np.maximum(scale[None], np.finfo(np.float32).tiny)
    for condition, name in enumerate(("clean", "outliers")):
      pooled = relative[condition].ravel()
      rows.append({
        "measure": measure,
        "condition": name,
        **{f"q{q * 100:g}": float(np.quantile(pooled, q)) for q in JUMP_QUANTILES},
        "share_jumps": float(np.mean(pooled >= JUMP_THRESHOLD)),
        "updates": int(values.shape[2]),
        "window": int(values.shape[2] // windows),
      })  # fmt: skip
  return rows


def write_jumps(study: ReplayStudy, out_dir: Path) -> Path:
  """Measures `critic_jumps` and writes jumps.csv and jumps.md (with the command and the
  code that ran) in `out_dir`."""
  study.check()
  out_dir = Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  rows = jump_summary(critic_jumps(study))
  path = out_dir / JUMPS_FILE
  with open(path, "w", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
  quantiles = [f"q{q * 100:g}" for q in JUMP_QUANTILES]
  lines = [
    f"# The online critic's jumps: {study.agent} on {study.task}, {study.outlier} outliers",
    "",
    f"Soft agents (nu = inf: rejax's), {study.seeds} seeds, {study.steps:,} steps, learning"
    f" from step {study.learning_starts:,}; outliers: {OUTLIERS[study.outlier]} (prob"
    f" {study.prob:g}, scale {study.scale:g}). Effect on the expected target:"
    f" {OUTLIER_EFFECTS[study.outlier]}.",
    "",
    "Each update's value over the clean run's median for the same seed, critic leaf and"
    f" window of {JUMP_WINDOW} updates, pooled; `jumps`: the share at or above"
    f" {JUMP_THRESHOLD:g} times it. `delta2`:"
    " mean((theta - phi)^2), online after its update against the target (eq. 9, what"
    " t-soft reads); `step2`: mean((theta_after - theta_before)^2), the update itself.",
    "",
    "| measure | condition | " + " | ".join(quantiles) + " | jumps |",
    "|---|---|" + "---:|" * (len(quantiles) + 1),
  ]
  for row in rows:
    cells = " | ".join(f"{row[q]:.3g}" for q in quantiles)
    lines.append(f"| {row['measure']} | {row['condition']} | {cells} | {row['share_jumps']:.2%} |")
  revision = engine.source_revision()
  lines += [
    "",
    "Command: `" + " ".join(_jumps_argv(study, out_dir)) + "`",
    f"Code: commit {revision['git_commit']} (uncommitted changes: {revision['git_dirty']}).",
  ]
  (out_dir / "jumps.md").write_text("\n".join(lines) + "\n")
  return path


def _jumps_argv(study: ReplayStudy, out_dir: Path) -> list[str]:
  return [
    "python", "-m", "experiments", "offpolicy", "jumps", "--agent", study.agent,
    "--task", study.task, "--steps", str(study.steps), "--seeds", str(study.seeds),
    "--prob", f"{study.prob:g}", "--scale", f"{study.scale:g}", "--outlier", study.outlier,
    "--learning-starts", str(study.learning_starts), "--out", str(out_dir),
  ]  # fmt: skip


def _rerun_argv(study: ReplayStudy, out_dir: Path) -> list[str]:
  return [
    "python", "-m", "experiments", "offpolicy", "run", "--agent", study.agent,
    "--task", study.task, "--steps", str(study.steps), "--eval-every", str(study.eval_every),
    "--seeds", str(study.seeds), "--first-seed", str(study.first_seed),
    "--prob", f"{study.prob:g}", "--scale", f"{study.scale:g}", "--tau", f"{study.tau:g}",
    "--rule", study.rule, "--learning-starts", str(study.learning_starts),
    *(["--outlier", study.outlier] if study.outlier != "scale" else []),
    *(["--target-every", str(study.target_every)] if study.target_every != 1 else []),
    *(["--nu", ",".join(f"{nu:g}" for nu in study.nus)]
      if tuple(study.nus) != (math.inf, NU_TSOFT) else []),
    "--out", str(out_dir),
  ]  # fmt: skip


def _rate(text: str) -> float:
  try:
    value = float(text)
  except ValueError:
    value = math.nan
  if not 0.0 < value <= 1.0:
    raise argparse.ArgumentTypeError(f"expected a rate in (0, 1], got {text!r}")
  return value


def _nus(text: str) -> tuple[float, ...]:
  try:
    return parse_nus(text)
  except ValueError as error:
    raise argparse.ArgumentTypeError(str(error)) from None


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(
    prog="python -m experiments offpolicy",
    description=__doc__,
    formatter_class=argparse.RawDescriptionHelpFormatter,
  )
  sub = parser.add_subparsers(dest="command", required=True)
  r = sub.add_parser("run", help="one (agent, task): soft/t-soft x clean/corrupted x seeds")
  r.add_argument("--agent", choices=AGENTS, required=True)
  r.add_argument("--task", choices=REPLAY_TASKS, required=True)
  r.add_argument("--steps", type=int, required=True, help="environment steps per agent")
  r.add_argument("--eval-every", type=int, default=None, help="default: steps / 10")
  r.add_argument("--seeds", type=int, default=10)
  r.add_argument("--first-seed", type=int, default=0,
                 help="the first seed: a study may run as seed parts (default 0)")  # fmt: skip
  r.add_argument("--prob", type=float, default=0.01,
                 help="outlier probability (default 1%%; 0: clean runs only)")  # fmt: skip
  r.add_argument(
    "--scale",
    type=float,
    default=100.0,
    help="the outlier's size: a factor, or the added noise's scale (default 100)",
  )
  r.add_argument("--outlier", choices=tuple(OUTLIERS), default="scale",
                 help="the outlier model (default scale: r -> scale * r); " + "; ".join(
                   f"{name}: {text}" for name, text in OUTLIERS.items()))  # fmt: skip
  r.add_argument("--tau", type=_rate, default=0.005, help="target rate, in (0, 1] (default 0.005)")
  r.add_argument("--target-every", type=int, default=1, metavar="N",
                 help="update the target every N steps (rejax's target_update_freq; DQN's"
                 " periodic hard copy: --tau 1 --target-every N); default 1")  # fmt: skip
  r.add_argument("--rule", choices=tuple(tsoft_jax.RULES), default="paper",
                 help="t-soft's rule (default: the paper's)")  # fmt: skip
  r.add_argument("--nu", type=_nus, default=(math.inf, NU_TSOFT), dest="nus",
                 help="the methods, by t-soft's nu, comma-separated: inf is soft (rejax's"
                 " agent), any other value t-soft (default inf,1: soft and the paper's"
                 " t-soft)")  # fmt: skip
  r.add_argument("--learning-starts", type=int, default=LEARNING_STARTS,
                 help="environment steps before the first update (rejax's fill_buffer;"
                 " default 2048)")  # fmt: skip
  r.add_argument("--out", type=Path, required=True)
  r.add_argument("--extend", action="store_true",
                 help="--out may hold this study at fewer --steps (SAC, TD3): continue its"
                 " agents from their checkpoint to --steps")  # fmt: skip
  r.add_argument("--quiet", action="store_true", help="no progress line")
  from experiments import distributed

  distributed.add_arguments(r)
  j = sub.add_parser("jumps", help="the outliers' effect on the online critic (soft agents)")
  j.add_argument("--agent", choices=AGENTS, required=True)
  j.add_argument("--task", choices=REPLAY_TASKS, required=True)
  j.add_argument("--steps", type=int, required=True, help="environment steps per agent")
  j.add_argument("--seeds", type=int, default=3)
  j.add_argument("--prob", type=float, default=0.01, help="outlier probability (default 1%%)")
  j.add_argument("--scale", type=float, default=100.0, help="the outlier's size (default 100)")
  j.add_argument("--outlier", choices=tuple(OUTLIERS), default="sign",
                 help="the outlier model (default sign)")  # fmt: skip
  j.add_argument("--learning-starts", type=int, default=LEARNING_STARTS)
  j.add_argument("--out", type=Path, required=True)
  lv = sub.add_parser("levels", help="random and zero-action returns: a probe's floor")
  lv.add_argument("--task", choices=REPLAY_TASKS, required=True)
  lv.add_argument("--episodes", type=int, default=16)
  lv.add_argument("--seed", type=int, default=0)
  lv.add_argument("--out", type=Path, required=True)
  m = sub.add_parser("merge", help="join seed parts (--first-seed) into the whole study")
  m.add_argument("parts", type=Path, nargs="+")
  m.add_argument("--out", type=Path, required=True)
  rep = sub.add_parser("report", help="offpolicy.md and figures over a folder of runs")
  rep.add_argument("dir", type=Path)
  args = parser.parse_args(argv)
  if args.command == "report":
    from experiments.results.offpolicy import write_report

    try:
      print(write_report(args.dir))
    except ValueError as error:  # no study under the folder
      print(f"error: {error}", file=sys.stderr)
      return 2
    return 0
  if args.command == "jumps":
    from experiments import noise

    noise.silence()
    fields = ("agent", "task", "steps", "seeds", "prob", "scale", "outlier", "learning_starts")
    study = ReplayStudy(eval_every=args.steps, **{f: getattr(args, f) for f in fields})
    try:
      print(write_jumps(study, args.out).with_suffix(".md"))
    except ValueError as error:
      print(f"error: {error}", file=sys.stderr)
      return 2
    return 0
  if args.command == "levels":
    from experiments import noise

    noise.silence()
    try:
      path = write_levels(args.task, args.out, args.episodes, args.seed)
    except ValueError as error:
      print(f"error: {error}", file=sys.stderr)
      return 2
    for name, level in json.loads(path.read_text())["levels"].items():
      print(
        f"{name}: {level['mean']:.1f} ± {level['ci95']:.1f}"
        f" (episode length {level['episode_length']:g})"
      )
    print(path)
    return 0
  if args.command == "merge":
    try:
      print(merge_parts(args.parts, args.out))
    except ValueError as error:
      print(f"error: {error}", file=sys.stderr)
      return 2
    return 0
  from experiments import distributed, noise

  rest = sys.argv[2:] if argv is None else list(argv)
  if (status := distributed.start(args, ["offpolicy", *rest])) is not None:
    return status
  noise.silence()  # the known third-party messages a user cannot act on (experiments/noise.py)
  study = ReplayStudy(
    **{field: getattr(args, field) for field in ReplayStudy._fields if field != "eval_every"},
    eval_every=args.eval_every or max(1, args.steps // 10),
  )
  try:
    path = run(study, args.out, progress=not args.quiet, extend=args.extend)
  except ValueError as error:  # bad input, or a folder holding another study
    print(f"error: {error}", file=sys.stderr)
    return 2
  except KeyboardInterrupt:  # the engine has said where the checkpoint is
    return 130
  print(path)
  return 0
