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


def simulate(jump: float = JUMP, steps: int = STEPS, jump_at: int = JUMP_AT) -> list[dict]:
  """Per step: the soft and t-soft targets' RMS errors to the clean online trajectory."""
  key = jax.random.PRNGKey(0)
  k_w, k_b = jax.random.split(key)
  clean = {"dense": {"kernel": jax.random.normal(k_w, (64, 64)), "bias": jnp.zeros(64)}}
  soft_target = tsoft_target = clean
  state = tsoft_jax.init_tsoft_state(clean, TAU)
  update = jax.jit(tsoft_jax.tsoft_incremental_update)
  soft_update = jax.jit(optax.incremental_update)
  records = []
  for step in range(steps):
    noise = jax.tree.map(
      lambda x, i=step: DRIFT * jax.random.normal(jax.random.fold_in(k_b, i), x.shape), clean
    )
    clean = jax.tree.map(jnp.add, clean, noise)
    online = clean
    if step == jump_at:  # one bad update, undone at the next step
      online = jax.tree.map(
        lambda x: x + jump * jax.random.normal(jax.random.fold_in(key, 999), x.shape), clean
      )
    soft_target = soft_update(online, soft_target, TAU)
    tsoft_target, state = update(online, tsoft_target, state, TAU, NU)
    records.append(
      {
        "step": step,
        "soft": _rms(soft_target, clean),
        "tsoft": _rms(tsoft_target, clean),
        "rate": float(tsoft_jax.tsoft_statistics(state)["rate_mean"]),
      }
    )
  return records


def conclusion(records: list[dict], jump_at: int = JUMP_AT) -> str:
  """What the numbers show about the step `jump_at`, in words (derived, not fixed)."""
  before, at = records[jump_at - 1], records[jump_at]
  soft_growth = at["soft"] / before["soft"]
  tsoft_growth = at["tsoft"] / before["tsoft"]
  recovered = next(
    (r["step"] - jump_at for r in records[jump_at:] if r["soft"] <= 2 * before["soft"]), None
  )
  lines = [
    f"At step {jump_at} the soft target's error grew {soft_growth:.1f}x and the t-soft"
    f" target's {tsoft_growth:.1f}x (mean tau_i {at['rate']:.4f}, against tau = {TAU})."
  ]
  if soft_growth < 2 and tsoft_growth < 2:
    lines.append("Neither target was thrown off: there was no outlier to reject.")
  elif tsoft_growth < soft_growth / 2:
    when = (
      f"needed {recovered} steps to get back within 2x its earlier error"
      if recovered is not None
      else "had not recovered by the end"
    )
    lines.append(f"t-soft rejected the outlier; the soft target followed it and {when}.")
  else:
    lines.append("t-soft did not reject the jump better than the soft update here.")
  return " ".join(lines)


def main() -> None:
  records = simulate()
  print(
    f"tau = {TAU}, nu = {NU}; an outlier jump of {JUMP / DRIFT:.0f}x the usual step at step"
    f" {JUMP_AT}"
  )
  print(f"{'step':>5} {'soft error':>11} {'t-soft error':>13} {'t-soft mean tau_i':>18}")
  for r in records:
    if r["step"] % 10 == 9 or JUMP_AT <= r["step"] <= JUMP_AT + 2:
      print(f"{r['step']:5d} {r['soft']:11.5f} {r['tsoft']:13.5f} {r['rate']:18.4f}")
  print(conclusion(records))


if __name__ == "__main__":
  main()
