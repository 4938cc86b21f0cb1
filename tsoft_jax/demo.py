"""Demo: t-soft rejects an outlier jump of the online network that the soft update follows.

An online "network" (a small parameter tree) drifts slowly, as under SGD. At one step a bad
gradient throws it far away, and it recovers on the next step. Both a soft-updated and a
t-soft-updated target follow it; the table prints each target's distance to the clean
online trajectory (the drift without the outlier).

  python -m tsoft_jax.demo
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import optax

import tsoft_jax

TAU, NU = 0.5, 1.0
STEPS, JUMP_AT, DRIFT, JUMP = 60, 40, 0.01, 1.0


def _rms(a, b) -> float:
  leaves = jax.tree.leaves(jax.tree.map(lambda x, y: jnp.mean(jnp.square(x - y)), a, b))
  return math.sqrt(float(sum(leaves)) / len(leaves))


def main() -> None:
  key = jax.random.PRNGKey(0)
  k_w, k_b = jax.random.split(key)
  clean = {"dense": {"kernel": jax.random.normal(k_w, (64, 64)), "bias": jnp.zeros(64)}}
  soft_target = tsoft_target = clean
  state = tsoft_jax.init_tsoft_state(clean, TAU)
  update = jax.jit(tsoft_jax.tsoft_incremental_update)
  soft_update = jax.jit(optax.incremental_update)

  print(
    f"tau = {TAU}, nu = {NU}; an outlier jump of {JUMP / DRIFT:.0f}x the usual step at step"
    f" {JUMP_AT}"
  )
  print(f"{'step':>5} {'soft error':>11} {'t-soft error':>13} {'t-soft mean tau_i':>18}")
  for step in range(STEPS):
    noise = jax.tree.map(
      lambda x, i=step: DRIFT * jax.random.normal(jax.random.fold_in(k_b, i), x.shape), clean
    )
    clean = jax.tree.map(jnp.add, clean, noise)
    online = clean
    if step == JUMP_AT:  # one bad update, undone at the next step
      online = jax.tree.map(
        lambda x: x + JUMP * jax.random.normal(jax.random.fold_in(key, 999), x.shape), clean
      )
    soft_target = soft_update(online, soft_target, TAU)
    tsoft_target, state = update(online, tsoft_target, state, TAU, NU)
    if step % 10 == 9 or JUMP_AT <= step <= JUMP_AT + 2:
      rate = float(tsoft_jax.tsoft_statistics(state)["rate_mean"])
      print(
        f"{step:5d} {_rms(soft_target, clean):11.5f} {_rms(tsoft_target, clean):13.5f} {rate:18.4f}"
      )
  print("The soft target jumps with the outlier and needs several steps to recover; the t-soft")
  print("target barely moves (tau_i drops towards 0 for that step), then keeps tracking.")


if __name__ == "__main__":
  main()
