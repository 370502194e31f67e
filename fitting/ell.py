"""Sparse rows of the fitting objective in ELL buckets: rows grouped by their count of nonzeros.

A row of ``A`` holds the limit-surface weights of one foot point (or quadrature point) over the
control vertices: 12 nonzeros in a regular patch, more near extraordinary vertices, and a
padded (ELL) layout of the widest row spends most of its gathers on zeros.  On the bunny scan
with 2,000 control faces the 30,000 foot-point rows have 14 nonzeros on average in a width of
28.  Bucketed by width 12 / 16 / 20 / full, the torch objective's forward + backward took 23 ms
instead of 50 ms (2 threads, this project's 2-core machine; with the tangent and point terms
sharing one gather).  The JAX residual of :mod:`fitting.lm` stacks rows of one patch into
dense blocks instead (:mod:`fitting.blocks`), bucketed by the same widths.

The bucket order permutes the rows; a least-squares objective does not care, as long as every
per-row array (targets, normals, weights) is permuted with it (:meth:`EllBuckets.take`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BUCKET_WIDTHS", "EllBuckets", "bucket_rows"]

#: Widths of the buckets below a row block's own width (which is the last bucket's).
BUCKET_WIDTHS = (12, 16, 20)


@dataclass
class EllBuckets:
    """Rows of ``A`` (``R × V``) bucketed by nonzero count.

    Attributes:
        order: ``(R,)`` int64, the original row of each bucketed row (bucket after bucket).
        index: per bucket, ``(R_b, w_b)`` int64 column (vertex) indices, nonzeros first.
        value: per bucket, ``(R_b, w_b)`` float values (zero past a row's nonzeros).
    """

    order: np.ndarray
    index: list[np.ndarray]
    value: list[np.ndarray]

    def take(self, rows: np.ndarray) -> np.ndarray:
        """A per-row array ``(R, ...)`` in bucket order."""
        return np.ascontiguousarray(np.asarray(rows)[self.order])


def bucket_rows(index: np.ndarray, value: np.ndarray) -> EllBuckets:
    """Group the ELL rows ``(index, value)`` (each ``(R, K)``) by their count of nonzeros.

    Args:
        index, value: padded rows; entries with ``value == 0`` are padding wherever they are.

    Returns:
        :class:`EllBuckets` with one bucket per width of :data:`BUCKET_WIDTHS` below ``K`` and
        one of width ``K``; rows keep their relative order inside a bucket.
    """
    index, value = np.asarray(index), np.asarray(value)
    width = value.shape[1]
    nonzero = value != 0
    # Nonzeros to the front of every row (stable: their order is kept).
    front = np.argsort(~nonzero, axis=1, kind="stable")
    index = np.take_along_axis(index, front, axis=1)
    value = np.take_along_axis(value, front, axis=1)
    count = nonzero.sum(axis=1)
    order, indices, values = [], [], []
    low = -1  # rows without nonzeros go to the first bucket
    for w in [w for w in BUCKET_WIDTHS if w < width] + [width]:
        rows = np.flatnonzero((count > low) & (count <= w))
        low = w
        order.append(rows)
        indices.append(np.ascontiguousarray(index[rows, :w]))
        values.append(np.ascontiguousarray(value[rows, :w]))
    return EllBuckets(order=np.concatenate(order), index=indices, value=values)
