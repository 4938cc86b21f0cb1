"""A fixed t-soft trajectory under the MDRL code's rule, recorded from tsoft_jax 0.3.0.

tsoft_jax 0.3 computed w_i = (nu + 1) / (nu + Delta^2_i / (sigma^2_i + 1e-8)) with sigma^2
from 1e-8 (its only rule); 0.4 names it `RULES["mdrl"]`. `trajectory(**rule)` runs a tree of
three leaves of different scales (a random walk with occasional jumps) through 300 updates at
tau 0.5 and 0.05, nu 1, as a pytree and packed, and returns every update's tau_i, sigma^2_i,
W_i and the targets' sums. The JSON was written at the 0.3.0 commit (which took no rule
argument), from a worktree of it (then as `python tests/record_mdrl_trajectory.py`; from the
root of a checkout today, `python -m` puts that checkout's tsoft_jax first):

  python -m tests.record_mdrl_trajectory > tests/data/mdrl_trajectory.json
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp

import tsoft_jax

STEPS = 300


def _walk(key, tree, step):
  keys = jax.random.split(jax.random.fold_in(key, step), 3)
  jump = jnp.where(step % 50 == 25, 100.0, 1.0)
  scales = {"big": 3e-4, "small": 3e-7, "bias": 1e-5}
  return {
    name: tree[name] + jump * scales[name] * jax.random.normal(k, tree[name].shape)
    for k, name in zip(keys, ("big", "small", "bias"), strict=True)
  }


def trajectory(**rule) -> dict[str, list]:
  key = jax.random.PRNGKey(7)
  start = {"big": jnp.ones((20, 30)), "small": jnp.zeros(50), "bias": jnp.full(7, 0.5)}
  out = {}
  for tau in (0.5, 0.05):
    for packed in (False, True):
      online = start
      layout = tsoft_jax.pack(start).layout if packed else None
      wrap = layout.pack if packed else (lambda tree: tree)
      target = wrap(start)
      state = tsoft_jax.init_tsoft_state(target, tau)
      update = jax.jit(lambda o, t, s, tau=tau: tsoft_jax.tsoft_incremental_update(
        o, t, s, tau, 1.0, **rule))  # fmt: skip
      rows = []
      for step in range(STEPS):
        online = _walk(key, online, step)
        target, state = update(wrap(online), target, state)
        tree_state = layout.state_to_tree(state) if packed else state
        tree_target = target.unpack() if packed else target
        for name in ("big", "small", "bias"):
          rows.append(float(tree_state.rate[name]))
          rows.append(float(tree_state.sigma2[name]))
          rows.append(float(tree_state.weight_sum[name]))
          rows.append(float(jnp.sum(tree_target[name])))
      out[f"tau{tau:g}_{'packed' if packed else 'pytree'}"] = rows
  return out


if __name__ == "__main__":
  print(json.dumps(trajectory()))
