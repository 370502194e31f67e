"""Rows of the fitting objective in dense blocks: rows that share their support, stacked.

A row of ``A`` holds the limit-surface weights of one foot point (or quadrature point) over the
control vertices of its patch, and all the points of one patch share that support.  Stacking
up to ``P`` such rows into a block turns ``A X`` into one small gather of the block's control
points ``(K, 3)`` and a dense ``(P, K) @ (K, 3)`` product, and its transpose into the dense
product's transpose and a scatter-add of ``K`` rows per block — instead of a gather and a
scatter of ``K`` control points per *row* (the ELL layout of :mod:`fitting.ell`).  On the bunny
scan (30,000 foot points on 2,000 control faces, rows 28 wide) the tangent term's
Jacobian-vector product in JAX took 1.2 ms instead of 5.9 ms, its transpose 2.7 ms instead of
7.4 ms.

The block order permutes the rows and pads every block to ``P`` rows; a least-squares residual
does not care, as long as every per-row array (targets, normals, weights) is permuted with it
(:meth:`RowBlocks.take`) and padded rows carry zero weight.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["BLOCK_OVERHEAD", "RowBlocks", "block_rows", "take_rows"]

#: The cost of a block beyond its rows, in rows' worth (:func:`block_rows`' choice of ``P``):
#: gathering its support and scatter-adding into it, and the per-block share of a batched
#: product.  Bunny scan, 2,000 faces, one LSMR step of the Gauss–Newton solve (JAX, this
#: project's 2-core machine; the foot points' rows ~15 per support, the thin plate's 12, the
#: proximal rows 1): with 2 the foot points took blocks of 8 (5,632 of them) and a step 4.6–5.2
#: ms; 4 to 6 chose blocks of 12 (3,968; the proximal rows blocks of 1) and 3.7–4.1 ms; 8 chose
#: 16 (3,392) and 4.8–5.5 ms.
BLOCK_OVERHEAD = 5


@dataclass
class RowBlocks:
    """Rows of ``A`` (``R × V``) stacked into ``B`` blocks of ``P`` rows sharing a support.

    Attributes:
        support: ``(B, K)`` int64 vertex (column) indices of each block.
        value: ``(B, P, K)`` values of the block's rows on its support (zero in padded rows).
        row: ``(B, P)`` int64 original row of each block row, ``-1`` for padding.
    """

    support: np.ndarray
    value: np.ndarray
    row: np.ndarray

    @property
    def num_blocks(self) -> int:
        return len(self.support)

    def padded(self, num_blocks: int) -> RowBlocks:
        """The same rows with zero blocks (on vertex 0) appended up to ``num_blocks``."""
        extra = int(num_blocks) - self.num_blocks
        if extra < 0:
            raise ValueError(f"{self.num_blocks} blocks do not fit in num_blocks={num_blocks}")
        if extra == 0:
            return self
        p, k = self.value.shape[1:]
        return RowBlocks(
            support=np.concatenate([self.support, np.zeros((extra, k), np.int64)]),
            value=np.concatenate([self.value, np.zeros((extra, p, k), self.value.dtype)]),
            row=np.concatenate([self.row, np.full((extra, p), -1, np.int64)]),
        )

    def widths(self) -> np.ndarray:
        """``(B,)`` nonzero width of each block: one past its last column holding a nonzero in
        any of its rows (rows from :func:`fitting.objective.build_terms` keep their nonzeros
        first)."""
        used = (self.value != 0).any(axis=1)  # (B, K)
        k = used.shape[1]
        return np.where(used.any(axis=1), k - np.argmax(used[:, ::-1], axis=1), 0)

    def split(self, widths: tuple[int, ...]) -> list[RowBlocks]:
        """The blocks bucketed by nonzero width: bucket ``i`` holds the blocks wider than
        ``widths[i - 1]`` and at most ``widths[i]`` wide, cut to ``widths[i]`` columns;
        ValueError if a block is wider than the last width."""
        w = self.widths()
        if len(w) and w.max() > widths[-1]:
            raise ValueError(f"a block is {w.max()} wide, the widest bucket {widths[-1]}")
        out, low = [], -1
        for width in widths:
            sel = np.flatnonzero((w > low) & (w <= width))
            low = width
            out.append(
                RowBlocks(
                    support=np.ascontiguousarray(self.support[sel, :width]),
                    value=np.ascontiguousarray(self.value[sel, :, :width]),
                    row=self.row[sel],
                )
            )
        return out

    def take(self, per_row: np.ndarray) -> np.ndarray:
        """A per-row array ``(R, ...)`` in block layout ``(B, P, ...)``, zero in padded rows."""
        return take_rows(self.row, per_row)


def take_rows(row: np.ndarray, per_row: np.ndarray) -> np.ndarray:
    """``per_row (R, ...)`` at the block rows ``row (B, P)`` (:attr:`RowBlocks.row`, or several
    concatenated), zero where ``row`` is -1."""
    per_row = np.asarray(per_row)
    out = np.zeros(row.shape + per_row.shape[1:], dtype=per_row.dtype)
    used = row >= 0
    out[used] = per_row[row[used]]
    return out


def block_rows(
    index: np.ndarray,
    value: np.ndarray,
    rows_per_block: int | Sequence[int] = 16,
) -> RowBlocks:
    """Stack the ELL rows ``(index, value)`` (each ``(R, K)``) into blocks of shared support.

    Args:
        index, value: padded rows, as :func:`fitting.objective.build_terms` makes them (rows of
            one patch have the same ``index`` row, padding included).
        rows_per_block: ``P``; a support with more rows spans several blocks.  Several: the
            one with the least work, counted as ``B (P + BLOCK_OVERHEAD)`` (a block's ``P``
            rows of products and what gathering and scattering its support costs, in rows).

    Returns:
        :class:`RowBlocks`, rows of a support in their order.
    """
    index, value = np.asarray(index), np.asarray(value)
    options = [int(rows_per_block)] if np.isscalar(rows_per_block) else list(rows_per_block)
    if not options or min(options) < 1:
        raise ValueError(f"rows_per_block must be >= 1, got {rows_per_block}")
    supports, owner = _unique_rows(index)
    order = np.argsort(owner, kind="stable")
    counts = np.bincount(owner, minlength=len(supports))
    p = min(options, key=lambda q: int((-(-counts // q)).sum()) * (q + BLOCK_OVERHEAD))
    per_support = -(-counts // p)  # blocks of each support
    total = int(per_support.sum())
    first_row = np.r_[0, np.cumsum(counts)[:-1]]
    rank = np.arange(len(order)) - first_row[owner[order]]  # rank of a row within its support
    first_block = np.r_[0, np.cumsum(per_support)[:-1]]
    block = first_block[owner[order]] + rank // p
    slot = rank % p
    support = np.repeat(supports, per_support, axis=0)
    vals = np.zeros((total, p, index.shape[1]), dtype=value.dtype)
    vals[block, slot] = value[order]
    row = np.full((total, p), -1, dtype=np.int64)
    row[block, slot] = order
    return RowBlocks(support=support, value=vals, row=row)


#: Odd 64-bit multipliers of :func:`_unique_rows`' row keys (fixed: reproducible layouts).
_KEY = np.random.default_rng(20261222).integers(1, 2**63, size=256, dtype=np.uint64) | 1


def _unique_rows(index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(unique rows (U, K), owner (R,))`` of an int array ``(R, K)``.

    Rows are grouped by a 64-bit key (a wrapping dot product with odd multipliers): one 1-D
    ``np.unique`` (30,000 rows 28 wide: a few ms, against 0.14 s for ``np.unique(axis=0)``).
    Rows that share a key are then checked to be equal; a collision falls back to the exact
    row-wise ``np.unique``."""
    k = index.shape[1]
    mult = np.resize(_KEY, k)
    with np.errstate(over="ignore"):
        keys = (index.astype(np.uint64) * mult).sum(axis=1, dtype=np.uint64)
    _, first, owner = np.unique(keys, return_index=True, return_inverse=True)
    owner = owner.ravel()
    supports = index[first]
    if np.array_equal(supports[owner], index):
        return supports, owner
    supports, owner = np.unique(index, axis=0, return_inverse=True)
    return supports, owner.ravel()
