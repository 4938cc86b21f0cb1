"""tsoft_incremental_update against optax.incremental_update, same pytree, same process.

Two ways of running an update:
  per-call  one jitted call per update, target (and t-soft state) donated;
  in-scan   200 updates inside one jitted `lax.scan`, as inside a training step.
On four parameter trees:
  paper     the paper's two networks (5 x 100 MLPs, Ant-sized input 28, 12 leaves, ~43k
            parameters each);
  paper@40  the same, `jax.vmap`-ed over 40 agents (4 methods x 10 seeds);
  1M, 64M   float32 parameters over 8 leaves.

For each it prints the median time per update, the t-soft / soft ratio, and the effective
bandwidth (the least bytes each must move: soft 3 array passes, t-soft 5) next to a copy
bandwidth (an elementwise negate of the carried tree, 2 passes) measured in the same run.

  python -m benchmarks.bench_update            # all cases
  python -m benchmarks.bench_update --quick    # small cases only, fewer repetitions
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import tsoft_jax

SCAN_STEPS = 200
TAU, NU = 0.5, 1.0


def mlp_params(key: jax.Array, in_dim: int = 28, width: int = 100, layers: int = 5) -> dict:
  shapes, d = [], in_dim
  for _ in range(layers):
    shapes.append((d, width))
    d = width
  shapes.append((width, 1))
  params = {}
  for i, (k, (fan_in, fan_out)) in enumerate(
    zip(jax.random.split(key, len(shapes)), shapes, strict=True)
  ):
    kw, kb = jax.random.split(k)
    bound = 1.0 / np.sqrt(fan_in)
    params[f"dense_{i}"] = {
      "kernel": jax.random.uniform(kw, (fan_in, fan_out), minval=-bound, maxval=bound),
      "bias": jax.random.uniform(kb, (fan_out,), minval=-bound, maxval=bound),
    }
  return params


def paper_tree(key: jax.Array, agents: int | None = None) -> dict:
  def one(k):
    kv, kp = jax.random.split(k)
    return {"value": mlp_params(kv), "policy": mlp_params(kp)}

  if agents is None:
    return one(key)
  return jax.vmap(one)(jax.random.split(key, agents))


def flat_tree(key: jax.Array, total: int, leaves: int = 8) -> dict:
  per = total // leaves
  keys = jax.random.split(key, leaves)
  return {f"leaf_{i}": jax.random.normal(keys[i], (per // 1024, 1024)) for i in range(leaves)}


def tree_bytes(tree) -> int:
  return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))


# --- the three programs, written once over one agent and vmapped when batched -------------


def soft_update(online, target):
  return optax.incremental_update(online, target, TAU)


def tsoft_update(online, target, state):
  return tsoft_jax.tsoft_incremental_update(online, target, state, TAU, NU)


def copy_update(online, target):
  # Reads and writes the carried target (2 passes); reading `online` instead would be
  # loop-invariant and hoisted out of the scan.
  del online
  return jax.tree.map(jnp.negative, target)


def in_scan(step_fn, n_carry):
  def run(online, *carry):
    def body(c, _):
      out = step_fn(online, *c)
      return (out if n_carry > 1 else (out,)), None

    final, _ = jax.lax.scan(body, tuple(carry), None, length=SCAN_STEPS)
    return final

  return run


def timed(fn, args, reps: int, per: int) -> float:
  """Median seconds per update over `reps` calls, after one warm-up (compile) call."""
  out = fn(*args)
  jax.block_until_ready(out)
  times = []
  for _ in range(reps):
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    times.append((time.perf_counter() - start) / per)
  return float(np.median(times))


def timed_donated(fn, online, carry, reps: int) -> float:
  """Median seconds of one donated call; the carry is threaded through the calls."""
  carry = fn(online, *carry)
  carry = carry if isinstance(carry, tuple) else (carry,)
  jax.block_until_ready(carry)
  times = []
  for _ in range(reps):
    start = time.perf_counter()
    carry = fn(online, *carry)
    carry = carry if isinstance(carry, tuple) else (carry,)
    jax.block_until_ready(carry)
    times.append(time.perf_counter() - start)
  return float(np.median(times))


def timed_chunk(compiled, carry, specs, reps: int = 3):
  """Median seconds of a compiled, donating `compiled(carry, specs) -> carry`, after a warm-up.

  The carry is threaded through the calls (it is donated). Returns `(seconds, carry)`.
  """
  carry = compiled(carry, specs)
  jax.block_until_ready(carry)
  times = []
  for _ in range(reps):
    start = time.perf_counter()
    carry = compiled(carry, specs)
    jax.block_until_ready(carry)
    times.append(time.perf_counter() - start)
  return float(np.median(times)), carry


def run_case(name: str, online, agents: int | None, reps: int) -> list[dict]:
  target = jax.tree.map(lambda x: x + 0.01, online)
  state = tsoft_jax.init_tsoft_state(target, TAU)
  wrap = (lambda f: jax.vmap(f)) if agents is not None else (lambda f: f)
  # The packed form: one (rows, 128) buffer per tree (per agent when batched).
  pack = wrap(lambda tree: tsoft_jax.pack(tree))
  online_packed, target_packed = pack(online), pack(target)
  layout = target_packed.layout
  packed_state = wrap(lambda t: tsoft_jax.init_tsoft_state(t, TAU))(target_packed)
  if agents is not None:
    state = jax.tree.map(lambda x: jnp.broadcast_to(x, (agents,)), state)
  nbytes = tree_bytes(online)
  rows = []
  for mode in ("per-call", "in-scan"):
    results = {}
    for label, fn, n_carry, args in (
      ("copy", copy_update, 1, (online, target)),
      ("soft", soft_update, 1, (online, target)),
      ("t-soft", tsoft_update, 2, (online, target, state)),
      ("soft packed", soft_update, 1, (online_packed, target_packed)),
      ("t-soft packed", tsoft_update, 2, (online_packed, target_packed, packed_state)),
    ):
      carry = jax.tree.map(jnp.copy, args[1:])  # fresh buffers: donation consumes them
      if mode == "per-call":
        compiled = jax.jit(wrap(fn), donate_argnums=tuple(range(1, 1 + n_carry)))
        results[label] = timed_donated(compiled, args[0], carry, reps * 5)
      else:
        compiled = jax.jit(wrap(in_scan(fn, n_carry)))
        results[label] = timed(compiled, (args[0], *carry), reps, SCAN_STEPS)
    copy_bw = 2 * nbytes / results["copy"]
    rows.append(
      {
        "case": name,
        "mode": mode,
        "params": sum(x.size for x in jax.tree.leaves(online)),
        "leaves": len(jax.tree.leaves(online)),
        "soft_us": results["soft"] * 1e6,
        "tsoft_us": results["t-soft"] * 1e6,
        "ratio": results["t-soft"] / results["soft"],
        "psoft_us": results["soft packed"] * 1e6,
        "ptsoft_us": results["t-soft packed"] * 1e6,
        "pratio": results["t-soft packed"] / results["soft packed"],
        "pratio_tree": results["t-soft packed"] / results["soft"],
        "soft_gbs": 3 * nbytes / results["soft"] / 1e9,
        "ptsoft_gbs": 5 * nbytes / results["t-soft packed"] / 1e9,
        "copy_gbs": copy_bw / 1e9,
        "padding": layout.rows * layout.width / max(1, sum(layout.sizes)) - 1,
      }
    )
    print(format_row(rows[-1]), flush=True)
  return rows


HEADER = (
  "| case | mode | params | leaves | soft µs | t-soft µs | ratio | packed soft µs"
  " | packed t-soft µs | packed ratio | packed t-soft / soft | soft GB/s | packed t-soft GB/s"
  " | copy GB/s |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
)


def format_row(r: dict) -> str:
  return (
    f"| {r['case']} | {r['mode']} | {r['params']:,} | {r['leaves']} | {r['soft_us']:.1f} |"
    f" {r['tsoft_us']:.1f} | {r['ratio']:.2f} | {r['psoft_us']:.1f} | {r['ptsoft_us']:.1f} |"
    f" {r['pratio']:.2f} | {r['pratio_tree']:.2f} | {r['soft_gbs']:.1f} |"
    f" {r['ptsoft_gbs']:.1f} | {r['copy_gbs']:.1f} |"
  )


def kernel_rates(reps: int) -> None:
  """Why the goals are hard on XLA:CPU: a reduction streams slower than an elementwise loop.

  Each kernel runs inside a scan with a carried scalar, so nothing is loop-invariant.
  """
  print("\n| kernel (in-scan) | elements | µs | GB/s |\n|---|---:|---:|---:|")
  key = jax.random.PRNGKey(1)
  for shape in ((1 << 16, 1024), (100, 100)):
    a = jax.random.normal(key, shape)
    b = a + 0.01
    nbytes = a.size * 4
    kernels = {
      "sum((a - c*b)^2) [t-soft's statistic]": (
        lambda c, a, b: c + 1e-9 * jnp.sum(jnp.square(a - c * b)),
        jnp.zeros(()),
        2,
      ),
      "sum(c*a) [one-array reduction]": (
        lambda c, a, b: c + 1e-9 * jnp.sum(c * a),
        jnp.zeros(()),
        1,
      ),
      "-c [elementwise, carried]": (lambda c, a, b: -c, a, 2),
      "0.5*a + 0.5*c [the soft update]": (lambda c, a, b: 0.5 * a + 0.5 * c, b, 3),
    }
    for label, (fn, carry, passes) in kernels.items():
      steps = 20 if a.size > 1e6 else SCAN_STEPS
      run = jax.jit(
        lambda c, a, b, fn=fn, steps=steps: jax.lax.scan(
          lambda c, _: (fn(c, a, b), None), c, None, length=steps
        )[0]
      )
      sec = timed(run, (carry, a, b), reps, steps)
      print(
        f"| {label} | {a.size:,} | {sec * 1e6:.1f} | {passes * nbytes / sec / 1e9:.1f} |",
        flush=True,
      )


def mlp_forward(params: dict, x: jax.Array) -> jax.Array:
  for i in range(len(params)):
    layer = params[f"dense_{i}"]
    x = x @ layer["kernel"] + layer["bias"]
    x = jax.nn.swish(x) if i < len(params) - 1 else x
  return x


def unpack_cost(reps: int) -> None:
  """What reading parameters through `unpack` costs: one forward pass of the paper's
  value network (batch 1, as in the online actor-critic) from the pytree and from the
  packed buffer, in-scan (the input is carried, so nothing is hoisted)."""
  print("\n| forward pass (in-scan) | pytree µs | from packed µs | ratio |\n|---|---:|---:|---:|")
  key = jax.random.PRNGKey(2)
  for agents in (None, 40):
    params = paper_tree(key, agents)
    wrap = (lambda f: jax.vmap(f)) if agents is not None else (lambda f: f)
    packed = wrap(lambda t: tsoft_jax.pack(t["value"]))(params)
    x = jnp.ones((28,)) if agents is None else jnp.ones((agents, 28))

    def scan_forward(read, wrap=wrap):
      def one(p, x0):
        def body(c, _):
          return c + 1e-6 * mlp_forward(read(p), c)[..., :1], None

        return jax.lax.scan(body, x0, None, length=SCAN_STEPS)[0]

      return jax.jit(wrap(one))

    tree_time = timed(scan_forward(lambda p: p["value"]), (params, x), reps, SCAN_STEPS)
    packed_time = timed(scan_forward(lambda p: p.unpack()), (packed, x), reps, SCAN_STEPS)
    label = "paper value net" + ("" if agents is None else f" x {agents}")
    print(
      f"| {label} | {tree_time * 1e6:.1f} | {packed_time * 1e6:.1f} |"
      f" {packed_time / tree_time:.2f} |",
      flush=True,
    )


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--quick", action="store_true", help="small cases, fewer repetitions")
  args = parser.parse_args()
  key = jax.random.PRNGKey(0)
  print(
    f"# bench_update  {datetime.date.today()}  {platform.node()}  {platform.processor()}"
    f"  jax {jax.__version__}  devices {jax.devices()}"
  )
  print(HEADER, flush=True)
  reps = 3 if args.quick else 7
  run_case("paper", paper_tree(key), None, reps)
  run_case("paper@40", paper_tree(key, agents=40), 40, reps)
  run_case("1M", flat_tree(key, 1 << 20), None, reps)
  unpack_cost(reps)
  if not args.quick:
    run_case("64M", flat_tree(key, 64 << 20), None, 3)
    kernel_rates(3)


if __name__ == "__main__":
  main()
