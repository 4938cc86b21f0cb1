"""Synthetic online-parameter streams for the t-soft rules' property tests and figure.

`follow(...)` runs one compiled `lax.scan`: an online tree of two leaves moves step by step,
a t-soft target (the rule given) and a soft target follow it, and per update it returns both
targets' lag mean |theta - phi|, their movement mean |phi_t - phi_{t-1}| and t-soft's tau_i,
per leaf. Leaf "a" (10,000 parameters) follows the stream described by `Stream`; leaf "b"
(1,000) is a plain random walk of the same step scale beside it.

Every stream value is traced, so all scenarios share one compiled program per tree kind
(pytree or packed).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

import tsoft_jax

SIZES = {"a": 10_000, "b": 1_000}


class Stream(NamedTuple):
  """Leaf a's steps: lr * (drift * sign + noise), zero before `start`, x `jump` at `jump_at`.

  noise is N(0, 1), or with `heavy` a Student-t(2) draw per element times the |t(2)| of the
  step (heavy-tailed step sizes). The sign per element is fixed (a drift, as of a learning
  parameter with a consistent gradient).
  """

  lr: float = 3e-4
  drift: float = 0.3
  start: int = 0
  jump_at: int = -1
  jump: float = 100.0
  heavy: bool = False


class Trace(NamedTuple):
  """Per update (leading axis) and leaf (dict): what `follow` measures."""

  rate: dict
  lag: dict
  soft_lag: dict
  move: dict
  soft_move: dict


def _t2(key, normal):
  """Student-t(2) draws from normal ones: chi^2(2) / 2 is an Exp(1), -log U (cheap to draw)."""
  uniform = jax.random.uniform(key, jnp.shape(normal), minval=1e-12, maxval=1.0)
  return normal / jnp.sqrt(-jnp.log(uniform))


@functools.partial(jax.jit, static_argnames=("steps", "packed"))
def follow(
  stream: Stream, tau, nu, eps, warm_start, *, steps: int, packed: bool = False, seed: int = 0
) -> Trace:
  key = jax.random.PRNGKey(seed)
  k_init, k_sign, k_run = jax.random.split(key, 3)
  online = {name: jax.random.normal(jax.random.fold_in(k_init, i), (n,))
            for i, (name, n) in enumerate(SIZES.items())}  # fmt: skip
  sign = jnp.where(jax.random.bernoulli(k_sign, 0.5, (SIZES["a"],)), 1.0, -1.0)
  layout = tsoft_jax.pack(online).layout if packed else None
  wrap = (lambda tree: layout.pack(tree)) if packed else (lambda tree: tree)
  state = tsoft_jax.init_tsoft_state(wrap(online), tau)

  def body(carry, t):
    theta, phi, soft, state = carry
    ka, kb, kh, ks = jax.random.split(jax.random.fold_in(k_run, t), 4)
    normal = jax.random.normal(ka, (SIZES["a"],))
    step_scale = jnp.abs(_t2(ks, jax.random.normal(kh, ())))
    noise = jnp.where(stream.heavy, _t2(kh, normal) * step_scale, normal)
    step_a = stream.lr * (stream.drift * sign + noise)
    step_a = jnp.where(t >= stream.start, step_a, 0.0)
    step_a = jnp.where(t == stream.jump_at, stream.jump * step_a, step_a)
    step_b = stream.lr * jax.random.normal(kb, (SIZES["b"],))
    theta = {"a": theta["a"] + step_a, "b": theta["b"] + step_b}
    new_phi, state = tsoft_jax.tsoft_incremental_update(
      wrap(theta), wrap(phi), state, tau, nu, eps=eps, warm_start=warm_start
    )
    new_phi = new_phi.unpack() if packed else new_phi
    new_soft = jax.tree.map(lambda s, x: (1 - tau) * s + tau * x, soft, theta)
    rates = state.rate
    if packed:
      rates = layout.state_to_tree(state).rate
    mean_abs = lambda x, y: jax.tree.map(lambda u, v: jnp.mean(jnp.abs(u - v)), x, y)
    out = Trace(
      rate=rates,
      lag=mean_abs(theta, new_phi),
      soft_lag=mean_abs(theta, new_soft),
      move=mean_abs(new_phi, phi),
      soft_move=mean_abs(new_soft, soft),
    )
    return (theta, new_phi, new_soft, state), out

  start = (online, online, online, state)  # phi = theta at the start, as in Alg. 1
  return jax.lax.scan(body, start, jnp.arange(1, steps + 1))[1]
