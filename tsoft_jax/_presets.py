"""The paper's target-update methods (Table 3) as sweepable data."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp


class TargetUpdateConfig(NamedTuple):
  """A target-update method as the triple (n, tau, nu) of the paper's Table 3.

  A pytree of three scalars, so configs can be stacked with
  `stack_configs` and swept with one `jax.vmap`: the methods differ only in
  traced values and share one compiled program.

  Attributes:
    period: the update interval n (update when `step % n == 0`).
    tau: the default update rate, in (0, 1].
    nu: the degrees of freedom of the t-soft update (inf: soft update).
  """

  period: chex.Numeric
  tau: chex.Numeric
  nu: chex.Numeric


PRESETS: dict[str, TargetUpdateConfig] = {
  # No target network: the target is a copy of the online net after every step.
  "none": TargetUpdateConfig(period=1, tau=1.0, nu=math.inf),
  "hard": TargetUpdateConfig(period=3, tau=1.0, nu=math.inf),
  "soft": TargetUpdateConfig(period=1, tau=0.5, nu=math.inf),
  "t-soft": TargetUpdateConfig(period=1, tau=0.5, nu=1.0),
}


def preset(name: str) -> TargetUpdateConfig:
  """The named method of the paper's Table 3: none, hard, soft or t-soft.

  Examples:
    >>> import tsoft_jax
    >>> tsoft_jax.preset("t-soft")
    TargetUpdateConfig(period=1, tau=0.5, nu=1.0)

  Args:
    name: one of `PRESETS`.

  Returns:
    The `TargetUpdateConfig` of that method, with Python scalars.

  Raises:
    ValueError: for an unknown name (the message lists the valid ones).
  """
  try:
    return PRESETS[name]
  except KeyError:
    raise ValueError(
      f"unknown target-update method {name!r}; valid: {', '.join(PRESETS)}"
    ) from None


def stack_configs(configs: Sequence[TargetUpdateConfig | str]) -> TargetUpdateConfig:
  """Stacks methods (configs or preset names) into one batched config for `vmap`.

  Examples:
    >>> import tsoft_jax
    >>> batch = tsoft_jax.stack_configs(["none", "hard", "soft", "t-soft"])
    >>> batch.period.tolist(), batch.tau.tolist()
    ([1, 3, 1, 1], [1.0, 1.0, 0.5, 0.5])

  Args:
    configs: a non-empty sequence of `TargetUpdateConfig` or preset names.

  Returns:
    A `TargetUpdateConfig` whose fields are 1-d arrays: int32 periods and
    float32 tau and nu.
  """
  if len(configs) == 0:
    raise ValueError("stack_configs needs at least one config")
  resolved = [preset(c) if isinstance(c, str) else c for c in configs]
  stacked = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *resolved)
  return TargetUpdateConfig(
    period=stacked.period.astype(jnp.int32),
    tau=stacked.tau.astype(jnp.float32),
    nu=stacked.nu.astype(jnp.float32),
  )
