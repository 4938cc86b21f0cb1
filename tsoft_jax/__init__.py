"""tsoft_jax: the t-soft update of target networks in JAX.

A pure, jit- and vmap-friendly replacement of `optax.incremental_update`
(Polyak averaging) that is robust to outlier jumps of the online network
(Kobayashi & Ilboudo, Neural Networks 2021).
"""

from tsoft_jax._packed import (
  PackedLayout,
  PackedTree,
  init_packed_tsoft_state,
  network_divergence,
  pack,
)
from tsoft_jax._presets import PRESETS, TargetUpdateConfig, preset, stack_configs
from tsoft_jax._rule import RULES
from tsoft_jax._types import LeafDiagnostics, PackedTSoftState, TSoftState
from tsoft_jax._update import (
  init_tsoft_state,
  tsoft_incremental_update,
  tsoft_incremental_update_with_diagnostics,
  tsoft_periodic_update,
  tsoft_periodic_update_with_diagnostics,
  tsoft_statistics,
)

__version__ = "0.5.0.dev0"

__all__ = [
  "PRESETS",
  "RULES",
  "LeafDiagnostics",
  "PackedLayout",
  "PackedTSoftState",
  "PackedTree",
  "TSoftState",
  "TargetUpdateConfig",
  "__version__",
  "init_packed_tsoft_state",
  "init_tsoft_state",
  "network_divergence",
  "pack",
  "preset",
  "stack_configs",
  "tsoft_incremental_update",
  "tsoft_incremental_update_with_diagnostics",
  "tsoft_periodic_update",
  "tsoft_periodic_update_with_diagnostics",
  "tsoft_statistics",
]
