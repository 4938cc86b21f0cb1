"""A fixed-seed training run whose numbers tests/data/reference_run.json records.

Double pendulum (terminations and truncations, so the auto-reset, the trace resets and the
episode log are all exercised), the four methods x 2 seeds, a small network, one chunk of
300 steps. The JSON was written by this script at commit eec8112 -- the formulation before
the speed work of `bench_train.py` (per-agent auto-reset on every step, the divergence as
its own pass over the networks and targets, autodiff's kernel gradients) -- with

  python -m tests.reference_run > tests/data/reference_run.json   (from the checkout's root)

`test_reference_run.py` runs it again in-process (one device) and in a subprocess with the
agents sharded over two CPU devices, and compares both with the recorded numbers.
"""

from __future__ import annotations

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.config import NetworkConfig, StudyConfig, TaskConfig
from experiments.study import resolved
from experiments.train import make_train

STEPS = 300


def reference_config(rule: str = "mdrl") -> StudyConfig:
  # The recording ran tsoft_jax's only rule of its day, the MDRL code's ("mdrl").
  return resolved(
    StudyConfig(
      task=TaskConfig("double_pendulum", None, episode_length=100, episodes=50),
      seeds=2,
      network=NetworkConfig(hidden_layers=2, hidden_units=16),
      chunk_steps=STEPS,
      target_rule=rule,
    )
  )


def per_agent_abs_sum(tree) -> np.ndarray:
  return np.asarray(
    sum(jnp.sum(jnp.abs(x), axis=tuple(range(1, x.ndim))) for x in jax.tree.leaves(tree))
  )


def run(sharded: bool = False, rule: str = "mdrl") -> dict:
  """The run's numbers; `sharded` places the agents with `agent_sharding` (all devices) and
  runs each device's agents on it (`engine.per_device`), as studies do."""
  config = reference_config(rule)
  trainer = make_train(config)
  seeds, specs = config.agent_inputs()
  init, run_chunk = jax.jit(trainer.init), jax.jit(trainer.run_chunk)
  devices = 1
  if sharded:  # as the study engine compiles it: each device its own agents
    from experiments.engine import agent_sharding, per_device

    sharding = agent_sharding(len(config.grid))
    devices = len(sharding.mesh.devices.flat)
    seeds, specs = jax.device_put((seeds, specs), sharding)
    kw = {"in_shardings": sharding, "out_shardings": sharding}
    init = jax.jit(per_device(trainer.init, sharding, 2), **kw)
    run_chunk = jax.jit(per_device(trainer.run_chunk, sharding, 2), **kw)
  carry = run_chunk(init(seeds, specs), specs)
  return {
    "devices": devices,
    "episodes": np.asarray(carry.episodes).tolist(),
    "params_abs_sum": per_agent_abs_sum(carry.agent.params).tolist(),
    "target_abs_sum": per_agent_abs_sum(carry.agent.target).tolist(),
    "log_sum": np.asarray(jnp.sum(carry.log, axis=1)).tolist(),
    "obs": np.asarray(carry.env.obs).tolist(),
  }


if __name__ == "__main__":
  print(json.dumps(run(sharded="--sharded" in sys.argv)))
