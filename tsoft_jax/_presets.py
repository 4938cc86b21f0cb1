"""The paper's target-update methods (Table 3) and the t-soft rule, as sweepable data."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from tsoft_jax import _validation
from tsoft_jax._rule import RULES
from tsoft_jax._update import tsoft_periodic_update


class TargetUpdateConfig(NamedTuple):
  """A target-update method: the paper's (n, tau, nu) of Table 3 and t-soft's rule.

  A pytree of five scalars, so configs can be stacked with `stack_configs` and swept
  with one `jax.vmap`: methods and rules differ only in traced values and share one
  compiled program. `eps` and `warm_start` default to the paper's rule
  (`RULES["paper"]`); `with_rule` sets a named one.

  Examples:
    >>> import tsoft_jax
    >>> config = tsoft_jax.preset("t-soft").with_rule("mdrl")
    >>> config.eps, config.warm_start
    (1e-08, False)

  Attributes:
    period: the update interval n (update when `step % n == 0`).
    tau: the default update rate, in (0, 1].
    nu: the degrees of freedom of the t-soft update (inf: soft update).
    eps: the epsilon in eq. 8's ratio, >= 0 (0: the paper's rule; 1e-8: the MDRL code's).
    warm_start: the sigma^2 warm start (True: the paper's rule) or Alg. 1's
      initialisation (False).
  """

  period: chex.Numeric
  tau: chex.Numeric
  nu: chex.Numeric
  eps: chex.Numeric = RULES["paper"]["eps"]
  warm_start: chex.Numeric = RULES["paper"]["warm_start"]

  def with_rule(self, name: str) -> TargetUpdateConfig:
    """This method under the named rule of `RULES` (paper, alg1, mdrl).

    Raises:
      ValueError: for an unknown rule (the message lists the valid ones).
    """
    if name not in RULES:
      raise ValueError(f"unknown t-soft rule {name!r}; valid: {', '.join(RULES)}")
    return self._replace(**RULES[name])

  def rule_name(self) -> str | None:
    """The name of this config's (concrete) rule in `RULES`, or None if it has none."""
    for name, rule in RULES.items():
      if float(self.eps) == rule["eps"] and bool(self.warm_start) == rule["warm_start"]:
        return name
    return None

  def periodic_update(self, online, target, state, step):
    """`tsoft_periodic_update` with this config's (n, tau, nu, eps, warm start).

    Examples:
      >>> import jax.numpy as jnp
      >>> import tsoft_jax
      >>> online, target = {"w": jnp.ones(2)}, {"w": jnp.zeros(2)}
      >>> config = tsoft_jax.preset("soft")
      >>> state = tsoft_jax.init_tsoft_state(target, config.tau)
      >>> new, _ = config.periodic_update(online, target, state, step=1)
      >>> new["w"].tolist()
      [0.5, 0.5]
    """
    return tsoft_periodic_update(
      online, target, state, step, self.period, self.tau, self.nu,
      eps=self.eps, warm_start=self.warm_start,
    )  # fmt: skip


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
    TargetUpdateConfig(period=1, tau=0.5, nu=1.0, eps=0.0, warm_start=True)

  Args:
    name: one of `PRESETS`.

  Returns:
    The `TargetUpdateConfig` of that method under the paper's rule, with Python scalars.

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
    >>> mixed = tsoft_jax.stack_configs(["t-soft", tsoft_jax.preset("t-soft").with_rule("mdrl")])
    >>> mixed.eps.tolist(), mixed.warm_start.tolist()  # two rules in one batch
    ([0.0, 1e-08], [True, False])

  Args:
    configs: a non-empty sequence of `TargetUpdateConfig` or preset names.

  Returns:
    A `TargetUpdateConfig` whose fields are 1-d arrays: int32 periods, float32
    tau, nu and eps, and bool warm starts.

  Raises:
    ValueError: for an empty sequence, an unknown preset, or a concrete value out of
      range (tau outside (0, 1], nu <= 0, eps < 0, period < 1).
  """
  if len(configs) == 0:
    raise ValueError("stack_configs needs at least one config")
  resolved = [preset(c) if isinstance(c, str) else TargetUpdateConfig(*c) for c in configs]
  for config in resolved:
    _validation.check_period(config.period)
    _validation.check_tau(config.tau)
    _validation.check_nu(config.nu)
    _validation.check_eps(config.eps)
    _validation.check_warm_start(config.warm_start)
  stacked = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *resolved)
  return TargetUpdateConfig(
    period=stacked.period.astype(jnp.int32),
    tau=stacked.tau.astype(jnp.float32),
    nu=stacked.nu.astype(jnp.float32),
    eps=stacked.eps.astype(jnp.float32),
    warm_start=stacked.warm_start.astype(bool),
  )
