"""`jax.random.gamma` under `vmap` that never returns (jax/jaxlib 0.10.2, XLA:CPU).

    python docs/repro/gamma_vmap_hang.py vmap   # hangs (kill it)
    python docs/repro/gamma_vmap_hang.py map    # the same draws one by one: returns at once
    python docs/repro/gamma_vmap_hang.py one    # each lane alone under vmap: returns at once

The three (key, alpha) pairs are the chi-square draws of t-soft's Ant study (seeds 0-3 x
hard / soft / t-soft at the paper's 1,500 episodes) at agent step 751,882: the Student-t
policy's df / 2 for agents 0-2 and their keys. Each pair alone, any two of them, and all
twelve agents of that step return; these three (and the six of one device's shard) loop
forever, on one device as on two. `lax.map` gives the same values as the single-lane calls.
Found 2026-12-18; `docs/reproduction.md` ("Ant at the paper's 1,500 episodes") tells the story.
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

KEYS = [[2029723651, 2997692401], [3910436234, 1733559205], [4221247950, 2506567163]]
ALPHA = [4.628553867340088, 5.079048156738281, 5.280472278594971]

if __name__ == "__main__":
  mode = sys.argv[1] if len(sys.argv) > 1 else "vmap"
  keys, alpha = jnp.asarray(KEYS, jnp.uint32), jnp.asarray(ALPHA, jnp.float32)
  if mode == "vmap":
    draws = jax.jit(jax.vmap(jax.random.gamma))(keys, alpha)
  elif mode == "map":
    draws = jax.jit(lambda k, a: jax.lax.map(lambda x: jax.random.gamma(*x), (k, a)))(keys, alpha)
  else:
    draws = jnp.concatenate(
      [jax.vmap(jax.random.gamma)(keys[i : i + 1], alpha[i : i + 1]) for i in range(3)]
    )
  print(mode, jax.__version__, np.asarray(draws))
