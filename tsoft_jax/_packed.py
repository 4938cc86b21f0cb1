"""A packed parameter layout: one contiguous buffer per tree, and t-soft on it.

XLA:CPU runs each leaf's reduction as its own small kernel, so on a pytree of many
small leaves the per-leaf statistic of t-soft costs far more than the blend. Packed,
a whole tree is one `(rows, width)` buffer in which every leaf starts on a row
boundary and its padding is zero: one row reduction and one segment sum give every
leaf's Delta^2_i, and one elementwise pass applies every leaf's tau_i.

`PackedTree` is a pytree whose only child is the buffer (the layout is static
auxiliary data), so `jax.jit`, `jax.vmap`, `jax.tree.map`, `optax.apply_updates` and
checkpointing treat it as one array.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np

from tsoft_jax import _rule, _tree, _validation
from tsoft_jax._rule import STAT_DTYPE
from tsoft_jax._types import LeafDiagnostics, PackedTSoftState, TSoftState

DEFAULT_WIDTH = 128  # SIMD- and cache-line-friendly, and the TPU lane width.


@dataclasses.dataclass(frozen=True, eq=True)
class PackedLayout:
  """Where each leaf of a parameter tree lives in a packed `(rows, width)` buffer.

  Static (hashable): built once from a tree by `PackedLayout.from_tree` or `pack`,
  then shared by every tree of the same structure (online, target, gradients,
  optimizer moments). Leaf k occupies rows `row_starts[k] : row_starts[k] +
  row_counts[k]`, filled in C order; the rest of its last row is zero padding.
  `None` leaves take no rows and unpack to `None`; zero-size leaves take no rows.

  Attributes:
    treedef: the tree's structure (None counted as a leaf).
    paths: `jax.tree_util.keystr` path of every packed (non-None) leaf.
    shapes: the shape of every packed leaf.
    dtypes: the dtype name of every packed leaf in the tree it was built from.
    none_mask: for every leaf of `treedef`, whether it is None.
    row_starts, row_counts: each packed leaf's first row and number of rows.
    width: the buffer's row length.
    rows: the buffer's number of rows.
  """

  treedef: Any
  paths: tuple[str, ...]
  shapes: tuple[tuple[int, ...], ...]
  dtypes: tuple[str, ...]
  none_mask: tuple[bool, ...]
  row_starts: tuple[int, ...]
  row_counts: tuple[int, ...]
  width: int
  rows: int

  @classmethod
  def from_tree(cls, tree: chex.ArrayTree, *, width: int = DEFAULT_WIDTH) -> PackedLayout:
    """The layout of `tree` (only its structure, shapes and dtypes are read).

    Raises:
      ValueError: if `width` is not a positive integer.
      TypeError: if a leaf is not of a floating dtype.
    """
    if int(width) != width or width < 1:
      raise ValueError(f"width must be a positive integer, got {width}")
    width = int(width)
    flat, treedef = jax.tree.flatten(tree, is_leaf=_tree.is_none)
    paths, shapes, dtypes, starts, counts, none_mask = [], [], [], [], [], []
    row = 0
    for (path, _), leaf in zip(_tree.leaves_with_paths(tree), flat, strict=True):
      none_mask.append(leaf is None)
      if leaf is None:
        continue
      _validation.check_float_leaf(path, "tree", leaf)
      shape = tuple(int(d) for d in np.shape(leaf))
      size = math.prod(shape)
      paths.append(path)
      shapes.append(shape)
      dtypes.append(jnp.dtype(jnp.result_type(leaf)).name)
      starts.append(row)
      counts.append(-(-size // width))
      row += counts[-1]
    return cls(
      treedef=treedef,
      paths=tuple(paths),
      shapes=tuple(shapes),
      dtypes=tuple(dtypes),
      none_mask=tuple(none_mask),
      row_starts=tuple(starts),
      row_counts=tuple(counts),
      width=width,
      rows=row,
    )

  @property
  def num_leaves(self) -> int:
    """Packed (non-None) leaves, zero-size ones included: the length of the statistics."""
    return len(self.paths)

  @property
  def sizes(self) -> tuple[int, ...]:
    """Elements of each packed leaf."""
    return tuple(math.prod(s) for s in self.shapes)

  @property
  def shape(self) -> tuple[int, int]:
    """The buffer's shape, `(rows, width)`."""
    return (self.rows, self.width)

  def row_leaf(self) -> np.ndarray:
    """The packed leaf each buffer row belongs to, int32 of shape `(rows,)`."""
    return np.repeat(np.arange(self.num_leaves, dtype=np.int32), self.row_counts)

  def leaf_index(self, path: str) -> int:
    """The index of the leaf with `keystr` path `path` in the statistics."""
    try:
      return self.paths.index(path)
    except ValueError:
      raise ValueError(f"no packed leaf {path}; leaves: {', '.join(self.paths)}") from None

  def pack(self, tree: chex.ArrayTree, dtype: Any = None) -> PackedTree:
    """Packs a tree of this layout's structure and shapes into one buffer.

    One copy of every element (a concatenation); padding is zero.

    Args:
      tree: a tree with this layout's structure and leaf shapes.
      dtype: the buffer's dtype; by default the common dtype of the leaves (they
        must agree: pack a mixed-precision tree with an explicit `dtype`).

    Returns:
      A `PackedTree`.

    Raises:
      ValueError: if the structure or a leaf's shape differs, or the leaves' dtypes
        differ and no `dtype` is given.
    """
    flat = self._packed_leaves(tree)
    if dtype is None:
      kinds = {jnp.dtype(jnp.result_type(leaf)) for leaf in flat}
      if len(kinds) > 1:
        raise ValueError(
          f"leaves have different dtypes ({', '.join(sorted(k.name for k in kinds))}); "
          "pass dtype= to pack them into one buffer"
        )
      dtype = kinds.pop() if kinds else jnp.dtype(jnp.float32)
    pieces = []
    for leaf, count in zip(flat, self.row_counts, strict=True):
      flat_leaf = jnp.ravel(jnp.asarray(leaf, dtype))
      pad = count * self.width - flat_leaf.size
      pieces.append(jnp.pad(flat_leaf, (0, pad)) if pad else flat_leaf)
    if not pieces:
      return PackedTree(jnp.zeros(self.shape, dtype), self)
    return PackedTree(jnp.concatenate(pieces).reshape(self.shape), self)

  def unpack(self, buffer: jax.Array) -> chex.ArrayTree:
    """The tree held by a `(rows, width)` buffer (leaves in the buffer's dtype).

    Each leaf is a slice and a reshape of the buffer: under `jit` XLA fuses them
    into whatever reads the leaf, or writes a copy of that leaf (on CPU a matmul
    operand taken from a slice usually becomes a copy of its bytes); called
    eagerly, every leaf is a copy. `benchmarks/bench_update.py` measures it.
    """
    buffer = jnp.asarray(buffer)
    if buffer.shape != self.shape:
      raise ValueError(
        f"buffer shape {buffer.shape} does not match the layout's {self.shape}; "
        "jax.vmap over leading (batch) axes"
      )
    flat = buffer.reshape(-1)
    leaves = []
    for start, shape, size in zip(self.row_starts, self.shapes, self.sizes, strict=True):
      offset = start * self.width
      leaves.append(flat[offset : offset + size].reshape(shape))
    it = iter(leaves)
    return jax.tree.unflatten(self.treedef, [None if n else next(it) for n in self.none_mask])

  def _packed_leaves(self, tree: chex.ArrayTree) -> list[Any]:
    treedef = jax.tree.structure(tree, is_leaf=_tree.is_none)
    if treedef != self.treedef:
      raise ValueError(f"tree structure {treedef} does not match the layout's {self.treedef}")
    flat = [x for x in jax.tree.leaves(tree, is_leaf=_tree.is_none) if x is not None]
    for path, leaf, shape in zip(self.paths, flat, self.shapes, strict=True):
      if tuple(np.shape(leaf)) != shape:
        raise ValueError(
          f"leaf {path}: shape {tuple(np.shape(leaf))} differs from the layout's {shape}"
        )
      _validation.check_float_leaf(path, "tree", leaf)
    return flat

  def state_to_tree(self, state: PackedTSoftState) -> Any:
    """A `PackedTSoftState` as the pytree `TSoftState` (same numbers, leaf by leaf).

    Batched states (leading axes before the leaf axis) convert leaf by leaf too.
    """

    def to_tree(values: jax.Array) -> Any:
      it = iter(values[..., k] for k in range(self.num_leaves))
      return jax.tree.unflatten(self.treedef, [None if n else next(it) for n in self.none_mask])

    return TSoftState(*(to_tree(jnp.asarray(f)) for f in state))

  def state_from_tree(self, state: Any) -> PackedTSoftState:
    """The pytree `TSoftState` of a tree of this layout as a `PackedTSoftState`."""

    def from_tree(field: Any) -> jax.Array:
      leaves = [x for x in jax.tree.leaves(field, is_leaf=_tree.is_none) if x is not None]
      if len(leaves) != self.num_leaves:
        raise ValueError(f"state has {len(leaves)} leaves, the layout {self.num_leaves}")
      return jnp.stack([jnp.asarray(x) for x in leaves], axis=-1)

    return PackedTSoftState(*(from_tree(f) for f in state))


@jax.tree_util.register_pytree_node_class
class PackedTree:
  """A parameter tree packed into one `(rows, width)` buffer by a `PackedLayout`.

  A pytree with one child, `buffer`; `layout` is static. `unpack()` gives the tree.

  Examples:
    >>> import jax.numpy as jnp
    >>> import tsoft_jax
    >>> params = {"w": jnp.ones((2, 3)), "b": jnp.zeros(3)}
    >>> packed = tsoft_jax.pack(params, width=4)
    >>> packed.buffer.shape  # b: 1 row, w: 2 rows (6 values + 2 zeros of padding)
    (3, 4)
    >>> packed.unpack()["w"].tolist()
    [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]
  """

  __slots__ = ("buffer", "layout")

  def __init__(self, buffer: jax.Array, layout: PackedLayout):
    self.buffer = buffer
    self.layout = layout

  def unpack(self) -> chex.ArrayTree:
    """The tree (see `PackedLayout.unpack` for what it costs)."""
    return self.layout.unpack(self.buffer)

  @property
  def dtype(self):
    return self.buffer.dtype

  def tree_flatten(self):
    return (self.buffer,), self.layout

  @classmethod
  def tree_unflatten(cls, layout, children):
    return cls(children[0], layout)

  def __repr__(self) -> str:
    return (
      f"PackedTree(shape={getattr(self.buffer, 'shape', None)}, "
      f"dtype={getattr(self.buffer, 'dtype', None)}, leaves={self.layout.num_leaves})"
    )


def pack(tree: chex.ArrayTree, *, width: int = DEFAULT_WIDTH, dtype: Any = None) -> PackedTree:
  """Packs a parameter tree into one buffer, building its layout.

  Pack further trees of the same structure with `packed.layout.pack(tree)`.

  Args:
    tree: a pytree of floating-point arrays (None leaves allowed).
    width: the buffer's row length; every leaf starts on a row.
    dtype: the buffer's dtype (default: the leaves' common dtype).

  Returns:
    A `PackedTree`.
  """
  return PackedLayout.from_tree(tree, width=width).pack(tree, dtype)


def network_divergence(layout: PackedLayout, diagnostics: LeafDiagnostics) -> jax.Array:
  """mean |theta - phi| over every element of the packed tree, from the diagnostics."""
  sizes = jnp.asarray(layout.sizes, jnp.float32)
  total = jnp.maximum(jnp.sum(sizes), 1.0)
  per_leaf = jnp.where(sizes > 0, diagnostics.mean_abs_diff, 0.0)
  return jnp.sum(per_leaf * sizes, axis=-1) / total


def init_packed_tsoft_state(
  layout: PackedLayout, tau: chex.Numeric, *, sigma2_init: float = 1e-8
) -> PackedTSoftState:
  """`init_tsoft_state` for a packed tree: vectors over `layout`'s leaves."""
  _validation.check_tau(tau)
  tau = jnp.asarray(tau, STAT_DTYPE)
  n = layout.num_leaves
  return PackedTSoftState(
    weight_sum=jnp.full((n,), (1.0 - tau) / tau, STAT_DTYPE),
    sigma2=jnp.full((n,), sigma2_init, STAT_DTYPE),
    rate=jnp.full((n,), tau, STAT_DTYPE),
    skipped=jnp.zeros((n,), jnp.int32),
    count=jnp.zeros((n,), jnp.int32),
  )


def packed_update(
  online: PackedTree,
  target: PackedTree,
  state: PackedTSoftState,
  rule: _rule.Rule,
  with_diagnostics: bool,
) -> tuple[PackedTree, PackedTSoftState, LeafDiagnostics | None]:
  """The t-soft update of packed trees: one reduction and one elementwise pass.

  The kernel behind `tsoft_incremental_update` on `PackedTree`s (the checks of its
  inputs are here; the rule's scalars are checked by the caller).
  """
  if not (isinstance(online, PackedTree) and isinstance(target, PackedTree)):
    raise TypeError(
      "online and target must both be PackedTree or both be ordinary pytrees, got "
      f"{type(online).__name__} and {type(target).__name__}"
    )
  if online.layout != target.layout:
    raise ValueError("online and target are packed with different layouts")
  if not isinstance(state, PackedTSoftState):
    raise TypeError(
      f"a packed update needs a PackedTSoftState (init_tsoft_state(packed, tau)), "
      f"got {type(state).__name__}"
    )
  layout = target.layout
  n = layout.num_leaves
  for name, buf in (("online", online.buffer), ("target", target.buffer)):
    if jnp.shape(buf) != layout.shape:
      raise ValueError(
        f"{name} buffer has shape {jnp.shape(buf)}, the layout {layout.shape}; "
        "jax.vmap over leading (batch) axes"
      )
    _validation.check_float_leaf("(packed buffer)", name, buf)
  for name, field in zip(PackedTSoftState._fields, state, strict=True):
    if jnp.shape(field) != (n,):
      raise ValueError(
        f"state.{name} has shape {jnp.shape(field)}, expected ({n},) for this layout; "
        "jax.vmap over leading (batch) axes"
      )

  target_dtype = jnp.result_type(target.buffer)
  compute = jnp.promote_types(target_dtype, STAT_DTYPE)
  theta = jnp.asarray(online.buffer).astype(compute)
  phi = jnp.asarray(target.buffer).astype(compute)
  sizes = np.asarray(layout.sizes, np.float64)
  row_leaf = layout.row_leaf()
  inv_size = jnp.asarray(1.0 / np.maximum(sizes, 1.0), compute)

  def leaf_means(elementwise):
    # One reduction over both buffers gives every row's sum (padding is zero in
    # both, so it adds nothing); a segment sum over the rows gives every leaf's.
    if not layout.rows:
      return jnp.zeros((n,), STAT_DTYPE)
    row_sums = jnp.sum(elementwise(theta - phi), axis=1)
    leaf_sums = jax.ops.segment_sum(row_sums, row_leaf, n, indices_are_sorted=True)
    return (leaf_sums * inv_size).astype(STAT_DTYPE)

  delta2 = leaf_means(jnp.square)
  # A second reduction over the same inputs, only when asked for (XLA:CPU does not
  # fuse two reductions into one pass; RESULTS.md measures it).
  mean_abs = leaf_means(jnp.abs) if with_diagnostics else None
  applied, new_stats, take = _rule.leaf_rule(delta2, tuple(state), rule, jnp.asarray(sizes > 0))
  if layout.rows:
    # Each row takes its leaf's rate: the pytree update's blend, one column per row.
    rate, keep = applied[row_leaf][:, None], take[row_leaf][:, None]
    blended = _rule.blend(theta, phi, rate, keep, rule, target_dtype)
  else:
    blended = target.buffer
  return (
    PackedTree(blended, layout),
    PackedTSoftState(*new_stats),
    LeafDiagnostics(delta2, mean_abs, applied) if with_diagnostics else None,
  )
