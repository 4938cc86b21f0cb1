"""`jax.random.gamma` under `vmap` that never returns (jax/jaxlib 0.10.2, XLA:CPU).

    python -m tests.gamma_vmap_hang vmap   # hangs (kill it)
    python -m tests.gamma_vmap_hang map    # the same draws one by one: returns at once
    python -m tests.gamma_vmap_hang one    # each lane alone under vmap: returns at once
    python -m tests.gamma_vmap_hang capped 0,0,0   # capped at 2 iterations: still hangs
    XLA_FLAGS=--xla_cpu_use_fusion_emitters=false python -m tests.gamma_vmap_hang vmap
                                                 # returns, with map's values

The three (key, alpha) pairs are the chi-square draws of t-soft's Ant study (seeds 0-3 x
hard / soft / t-soft at the paper's 1,500 episodes) at agent step 751,882: the Student-t
policy's df / 2 for agents 0-2 and their keys. Each pair alone, any two of them, and all
twelve agents of that step return; these three (and the six of one device's shard) loop
forever, on one device as on two. `lax.map` gives the same values as the single-lane calls.
Found 2026-12-18; `docs/reproduction.md` ("Ant at the paper's 1,500 episodes") tells the story.

Narrowed down (2026-12-18, later): it is XLA:CPU's code generation, not the algorithm.
- With `XLA_FLAGS=--xla_cpu_use_fusion_emitters=false` the `vmap` mode returns at once, with the
  `map` mode's values (8.309124, 4.7475967, 5.6690044).
- `capped` runs a copy of the rejection loop (same keys, same draws, without the inner v > 0
  loop) whose predicate also requires `i < 2`: its batched form cannot iterate more than twice,
  yet it never returns for the lanes 0,0,0 / 0,1,2 / 1,2,0 / 0,1,1 / 0,0,0,0,0 / 0,1,2,0,1,2,
  while 0 / 0,1 / 0,2 / 1,2 / 1,1,1 / 0,1,2,0 return at once, with `lax.map`'s counts (for
  0,1,2: [2, 1, 1]). So batches of 3, 5 and 6 lanes with a lane that needs a second iteration
  hang; batches of 1, 2 and 4 do not. A plain counting loop with the same trip counts
  ([2, 1, 1] under `vmap`) returns: the hang needs the loop's body (threefry, normal, log).
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

KEYS = [[2029723651, 2997692401], [3910436234, 1733559205], [4221247950, 2506567163]]
ALPHA = [4.628553867340088, 5.079048156738281, 5.280472278594971]


def capped_loop(key, alpha, cap=2):
  """`jax.random.gamma`'s Marsaglia-Tsang loop for alpha >= 1 (the same keys and draws, no
  inner v > 0 loop), stopped after at most `cap` iterations; returns the iteration count."""
  d = alpha - 1.0 / 3.0
  c = (1.0 / 3.0) / jnp.sqrt(d)

  def cond(state):
    i, _, x2, v, u = state
    reject = (u >= 1.0 - 0.0331 * (x2 * x2)) & (
      jnp.log(u) >= x2 * 0.5 + d * ((1.0 - v) + jnp.log(v))
    )
    return reject & (i < cap)

  def body(state):
    i, key, _, _, _ = state
    key, x_key, u_key = jax.random.split(key, 3)
    x = jax.random.normal(jax.random.split(x_key)[1], (), jnp.float32)
    v = 1.0 + x * c
    return i + 1, key, x * x, v * v * v, jax.random.uniform(u_key, (), jnp.float32)

  key = jax.random.split(jax.random.split(key, 1)[0])[0]  # as jax.random.gamma splits it
  init = (0, key, jnp.float32(0), jnp.float32(1), jnp.float32(2))
  return jax.lax.while_loop(cond, body, init)[0]


if __name__ == "__main__":
  mode = sys.argv[1] if len(sys.argv) > 1 else "vmap"
  keys, alpha = jnp.asarray(KEYS, jnp.uint32), jnp.asarray(ALPHA, jnp.float32)
  if mode == "vmap":
    draws = jax.jit(jax.vmap(jax.random.gamma))(keys, alpha)
  elif mode == "map":
    draws = jax.jit(lambda k, a: jax.lax.map(lambda x: jax.random.gamma(*x), (k, a)))(keys, alpha)
  elif mode == "capped":
    lanes = jnp.asarray(
      [int(i) for i in (sys.argv[2] if len(sys.argv) > 2 else "0,1,2").split(",")]
    )
    typed = jax.random.wrap_key_data(keys[lanes])
    print(
      "map ",
      np.asarray(
        jax.jit(lambda k, a: jax.lax.map(lambda x: capped_loop(*x), (k, a)))(typed, alpha[lanes])
      ),
      flush=True,
    )
    draws = jax.jit(jax.vmap(capped_loop))(typed, alpha[lanes])
  else:
    draws = jnp.concatenate(
      [jax.vmap(jax.random.gamma)(keys[i : i + 1], alpha[i : i + 1]) for i in range(3)]
    )
  print(mode, jax.__version__, np.asarray(draws))
