"""The states and diagnostics of the t-soft update, shared by the pytree and packed forms."""

from __future__ import annotations

from typing import Any, NamedTuple

import chex
import jax


class TSoftState(NamedTuple):
  """Per-leaf statistics of the t-soft update.

  Each field is a pytree with the structure of the parameters holding one
  float32 (or int32) scalar per leaf (None where the parameters have None).

  Attributes:
    weight_sum: W_i, the decayed sum of past Student-t weights (eq. 10).
    sigma2: sigma^2_i, the running scale of Delta^2_i (eq. 12).
    rate: tau_i applied at the last update (eq. 11), for diagnostics; it holds
      tau before the first update.
    skipped: how many updates of the leaf were rejected because the online
      leaf was not finite.
    count: k_i, the updates of sigma^2_i since it (re)started, for the warm start:
      sigma^2_i starts from the first non-zero Delta^2_i (k_i = 0) and its rate has
      a floor of 1 / (k_i + 1); k_i starts again while the leaf stands still
      (Delta^2_i = 0). Counted, but not read, without the warm start.
  """

  weight_sum: chex.ArrayTree
  sigma2: chex.ArrayTree
  rate: chex.ArrayTree
  skipped: chex.ArrayTree
  count: chex.ArrayTree


class PackedTSoftState(NamedTuple):
  """`TSoftState` for a `PackedTree`: each field is a vector over the packed leaves.

  Field k of each vector belongs to `layout.paths[k]`; the meanings are those of
  `TSoftState` (W_i, sigma^2_i, the last tau_i, the skipped count, k_i).
  `PackedLayout.state_to_tree` / `state_from_tree` convert to and from it.
  """

  weight_sum: jax.Array
  sigma2: jax.Array
  rate: jax.Array
  skipped: jax.Array
  count: jax.Array


class LeafDiagnostics(NamedTuple):
  """What an update measured on its inputs, per leaf (the `..._with_diagnostics` updates).

  For the pytree update each field has the parameters' structure (one scalar per
  leaf); for the packed update it is a vector over the packed leaves. Delta^2_i is
  the update's own reduction; mean |theta_i - phi_i| is a second reduction over the
  same inputs, computed only when diagnostics are asked for (XLA:CPU does not fuse
  the two into one pass; benchmarks/RESULTS.md measures it).

  Attributes:
    delta2: Delta^2_i = mean((theta_i - phi_i)^2) before the update (eq. 9).
    mean_abs_diff: mean |theta_i - phi_i| before the update (the divergence of the
      paper's Fig. 7, per leaf).
    rate: tau_i as applied on this call: 0 for a leaf whose update was skipped (not
      finite) and on a step that `tsoft_periodic_update` does not update, so
      theta_i - phi_i' = (1 - rate) (theta_i - phi_i) on every call.
  """

  delta2: Any
  mean_abs_diff: Any
  rate: Any
