"""Formulations of t-soft's per-leaf statistic, timed on the paper's trees in one run.

Each variant computes Delta^2_i = sum((theta_i - phi_i)^2) for the 24 leaves of the
paper's two networks, then blends phi_i towards theta_i with a rate from it, 200 times in
one jitted `lax.scan` (the in-scan case of bench_update.py). The soft update is the
baseline. It also prints how many fusions the compiled scan body of the shipped
`tsoft_incremental_update` has, against the soft update's.

  python -m benchmarks.bench_reductions
  XLA_FLAGS=--xla_cpu_experimental_ynn_fusion_type= python -m benchmarks.bench_reductions
  taskset -c 0 python -m benchmarks.bench_reductions      # one core
"""

from __future__ import annotations

import collections
import datetime
import os
import platform
import re

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import lax

import tsoft_jax
from benchmarks.bench_update import SCAN_STEPS, TAU, paper_tree, timed


def per_leaf(diffs):
  return jnp.stack([jnp.sum(d) for d in diffs])


def per_leaf_variadic(diffs):
  # A two-operand reduce is not taken by YNNPACK: XLA's own emitter runs it.
  def one(d):
    total, _ = lax.reduce(
      (d, d), (np.float32(0), np.float32(-np.inf)),
      lambda a, b: (a[0] + b[0], lax.max(a[1], b[1])), tuple(range(d.ndim)),
    )  # fmt: skip
    return total

  return jnp.stack([one(d) for d in diffs])


def _groups(diffs):
  groups = collections.defaultdict(list)
  for i, d in enumerate(diffs):
    groups[d.shape].append(i)
  return groups


def shape_groups_stacked(diffs):
  out = [None] * len(diffs)
  for _, idx in _groups(diffs).items():
    sums = jnp.sum(jnp.stack([diffs[i] for i in idx]).reshape(len(idx), -1), axis=1)
    for k, i in enumerate(idx):
      out[i] = sums[k]
  return jnp.stack(out)


def shape_groups_variadic(diffs):
  out = [None] * len(diffs)
  for shape, idx in _groups(diffs).items():
    sums = lax.reduce(
      tuple(diffs[i] for i in idx), tuple(np.float32(0) for _ in idx),
      lambda a, b: tuple(x + y for x, y in zip(a, b, strict=True)), tuple(range(len(shape))),
    )  # fmt: skip
    for k, i in enumerate(idx):
      out[i] = sums[k]
  return jnp.stack(out)


def packed_buffer(diffs, chunk: int = 128):
  parts, rows = [], []
  for d in diffs:
    flat = d.ravel()
    r = -(-flat.size // chunk)
    parts.append(jnp.pad(flat, (0, r * chunk - flat.size)))
    rows.append(r)
  row_sums = jnp.concatenate(parts).reshape(-1, chunk).sum(axis=1)
  segments = np.zeros((sum(rows), len(diffs)), np.float32)
  start = 0
  for i, r in enumerate(rows):
    segments[start : start + r, i] = 1
    start += r
  return row_sums @ segments


def matvec_with_ones(diffs):
  out = []
  for d in diffs:
    if d.ndim == 2 and d.shape[1] > 1:
      out.append(jnp.sum(d @ jnp.ones((d.shape[1],), d.dtype)))
    else:
      out.append(jnp.sum(d))
  return jnp.stack(out)


def slice_sums(diffs, k: int = 16):
  # The leading k-way split summed by an elementwise loop, then a short reduction.
  out = []
  for d in diffs:
    flat = d.ravel()
    m = flat.size // k
    if m == 0:
      out.append(jnp.sum(flat))
      continue
    blocks = flat[: m * k].reshape(k, m)
    acc = blocks[0]
    for j in range(1, k):
      acc = acc + blocks[j]
    out.append(jnp.sum(acc) + jnp.sum(flat[m * k :]))
  return jnp.stack(out)


VARIANTS = {
  "per-leaf jnp.sum (the shipped form)": per_leaf,
  "per-leaf variadic lax.reduce (not YNN)": per_leaf_variadic,
  "equal shapes stacked, one reduction per group": shape_groups_stacked,
  "one variadic lax.reduce per shape group": shape_groups_variadic,
  "one packed buffer (pad + concat, row sums, one-hot matmul)": packed_buffer,
  "matrix-vector product with ones": matvec_with_ones,
  "sum of 16 slices (elementwise loop) + short reduction": slice_sums,
}


def blend_with(statistic):
  def run(online, target):
    leaves_on, treedef = jax.tree.flatten(online)

    def body(t, _):
      leaves_t = jax.tree.leaves(t)
      sums = statistic([jnp.square(a - b) for a, b in zip(leaves_on, leaves_t, strict=True)])
      rate = 1.0 / (1.0 + sums)
      blended = [r * a + (1 - r) * b for r, a, b in zip(rate, leaves_on, leaves_t, strict=True)]
      return jax.tree.unflatten(treedef, blended), None

    return jax.lax.scan(body, target, None, length=SCAN_STEPS)[0]

  return run


def fusions(fn, *args) -> int:
  return len(re.findall(r"= \S+ fusion\(", jax.jit(fn).lower(*args).compile().as_text()))


def main() -> None:
  print(
    f"# bench_reductions  {datetime.date.today()}  {platform.node()}  jax {jax.__version__}"
    f"  XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}  cores {len(os.sched_getaffinity(0))}"
  )
  online = paper_tree(jax.random.PRNGKey(0))
  target = jax.tree.map(lambda x: x + 0.01, online)

  def soft(online, target):
    def body(t, _):
      return optax.incremental_update(online, t, TAU), None

    return jax.lax.scan(body, target, None, length=SCAN_STEPS)[0]

  def tsoft(online, target, state):
    def body(c, _):
      return tsoft_jax.tsoft_incremental_update(online, *c, TAU, 1.0), None

    return jax.lax.scan(body, (target, state), None, length=SCAN_STEPS)[0]

  state = tsoft_jax.init_tsoft_state(target, TAU)
  print("| formulation (24 leaves, in-scan) | µs per update |\n|---|---:|")
  soft_us = timed(jax.jit(soft), (online, target), 7, SCAN_STEPS) * 1e6
  print(f"| soft update (baseline) | {soft_us:.1f} |")
  for name, statistic in VARIANTS.items():
    sec = timed(jax.jit(blend_with(statistic)), (online, target), 7, SCAN_STEPS)
    print(f"| {name} | {sec * 1e6:.1f} |", flush=True)
  tsoft_us = timed(jax.jit(tsoft), (online, target, state), 7, SCAN_STEPS) * 1e6
  print(f"| tsoft_incremental_update | {tsoft_us:.1f} |")
  packed_online = tsoft_jax.pack(online)
  packed_target = packed_online.layout.pack(target)
  packed_state = tsoft_jax.init_tsoft_state(packed_target, TAU)
  packed_soft_us = timed(jax.jit(soft), (packed_online, packed_target), 7, SCAN_STEPS) * 1e6
  print(f"| soft update on the packed buffer | {packed_soft_us:.1f} |")
  packed_us = timed(jax.jit(tsoft), (packed_online, packed_target, packed_state), 7, SCAN_STEPS)
  print(f"| tsoft_incremental_update, packed | {packed_us * 1e6:.1f} |")
  print(
    f"\nfusions in the compiled scan: soft {fusions(soft, online, target)},"
    f" tsoft_incremental_update {fusions(tsoft, online, target, state)},"
    f" packed soft {fusions(soft, packed_online, packed_target)},"
    f" packed tsoft_incremental_update"
    f" {fusions(tsoft, packed_online, packed_target, packed_state)}"
  )
  print("\nthe compiled packed scan body's kernels (name: output shape):")
  text = jax.jit(tsoft).lower(packed_online, packed_target, packed_state).compile().as_text()
  for match in re.finditer(r"%(\S+) = (\S+) fusion\(", text):
    print(f"  {match.group(1)}: {match.group(2)}")


if __name__ == "__main__":
  main()
