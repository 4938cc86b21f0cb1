"""Tree utilities shared by the update, the packed layout and the checks."""

from __future__ import annotations

from typing import Any

import jax


def is_none(x: Any) -> bool:
  """`is_leaf` for `jax.tree` functions: None counts as a leaf (it has a path)."""
  return x is None


def leaves_with_paths(tree: Any) -> list[tuple[str, Any]]:
  """Leaves of `tree` (None counts as a leaf) with their `keystr` paths."""
  flat, _ = jax.tree_util.tree_flatten_with_path(tree, is_leaf=is_none)
  return [(jax.tree_util.keystr(path), leaf) for path, leaf in flat]
