"""Input checks shared by the public functions.

Every check here runs at trace time on static information (tree structure,
shapes, dtypes) or on concrete hyper-parameters. Traced values cannot be
inspected without a host round trip, so they are let through unchecked.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from tsoft_jax._tree import is_none, leaves_with_paths


def check_same_structure(reference: Any, other: Any, ref_name: str, other_name: str) -> None:
  """Raises a ValueError naming the first path where two trees differ."""
  ref_def = jax.tree.structure(reference, is_leaf=is_none)
  other_def = jax.tree.structure(other, is_leaf=is_none)
  if ref_def == other_def:
    return
  ref_paths = [p for p, _ in leaves_with_paths(reference)]
  other_paths = [p for p, _ in leaves_with_paths(other)]
  only_ref = [p for p in ref_paths if p not in set(other_paths)]
  only_other = [p for p in other_paths if p not in set(ref_paths)]
  details = []
  if only_ref:
    details.append(f"leaf {only_ref[0]} is in `{ref_name}` but not in `{other_name}`")
  if only_other:
    details.append(f"leaf {only_other[0]} is in `{other_name}` but not in `{ref_name}`")
  if not details:
    # Same leaf paths, different containers or None placement.
    for (path, a), (_, b) in zip(
      leaves_with_paths(reference), leaves_with_paths(other), strict=False
    ):
      if (a is None) != (b is None):
        details.append(f"leaf {path} is None in only one of them")
        break
  if not details:
    details.append(f"{ref_def} != {other_def}")
  raise ValueError(
    f"`{ref_name}` and `{other_name}` must have the same tree structure: " + "; ".join(details)
  )


def check_float_leaf(path: str, name: str, leaf: Any) -> None:
  dtype = jnp.result_type(leaf)
  if not jnp.issubdtype(dtype, jnp.floating):
    raise TypeError(
      f"leaf {path} of `{name}` has dtype {dtype}; target-network updates need"
      " floating-point leaves (integer and bool leaves have no meaningful average)"
    )


def check_leaf_pair(path: str, online: Any, target: Any) -> None:
  if (online is None) != (target is None):
    raise ValueError(
      f"leaf {path} is None in only one of `online` and `target`; None leaves must match"
    )
  if online is None:
    return
  check_float_leaf(path, "online", online)
  check_float_leaf(path, "target", target)
  if np.shape(online) != np.shape(target):
    raise ValueError(
      f"leaf {path}: online shape {np.shape(online)} differs from target shape {np.shape(target)}"
    )


def _concrete_value(x: Any) -> float | None:
  """The Python float of a concrete scalar, or None for a traced value."""
  if isinstance(x, jax.core.Tracer):
    return None
  arr = np.asarray(x)
  if arr.ndim != 0:
    raise ValueError(
      f"expected a scalar, got an array of shape {arr.shape}; to sweep values, jax.vmap over them"
    )
  if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
    raise TypeError(f"expected a real scalar, got dtype {arr.dtype}")
  return float(arr)


def check_tau(tau: Any) -> None:
  value = _concrete_value(tau)
  if value is not None and not (0.0 < value <= 1.0):
    raise ValueError(f"tau must be in (0, 1], got {value}")


def check_nu(nu: Any) -> None:
  value = _concrete_value(nu)
  if value is not None and (math.isnan(value) or value <= 0.0):
    raise ValueError(f"nu must be > 0 (math.inf for the soft update), got {value}")


def check_period(period: Any) -> None:
  value = _concrete_value(period)
  if value is not None and (math.isnan(value) or value < 1 or value != int(value)):
    raise ValueError(f"period must be a positive integer, got {value}")


def check_eps(eps: Any) -> None:
  value = _concrete_value(eps)
  if value is not None and not (math.isfinite(value) and value >= 0.0):
    raise ValueError(f"eps must be a finite number >= 0 (0: the paper's rule), got {value}")


def check_warm_start(warm_start: Any) -> None:
  if isinstance(warm_start, jax.core.Tracer):
    return
  arr = np.asarray(warm_start)
  if arr.ndim != 0:
    raise ValueError(f"warm_start must be a scalar (a bool), got shape {arr.shape}")
  if not (arr.dtype == bool or np.issubdtype(arr.dtype, np.number)):
    raise TypeError(f"warm_start must be a bool, got dtype {arr.dtype}")
