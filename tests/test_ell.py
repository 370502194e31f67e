"""Bucketed ELL rows (:mod:`fitting.ell`) against a scipy CSR matrix of the same rows."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from fitting.ell import BUCKET_WIDTHS, bucket_rows


def _random_rows(rng, rows=500, width=28, columns=60):
    """Padded rows with 0..width nonzeros each, zeros anywhere in the row (not only at its
    end), and a few rows without any."""
    count = rng.integers(0, width + 1, size=rows)
    count[:3] = 0
    index = rng.integers(0, columns, size=(rows, width))
    value = rng.standard_normal((rows, width))
    for r in range(rows):
        value[r, rng.permutation(width)[count[r] :]] = 0.0
    return index, value, count


def test_buckets_give_the_same_products_and_group_rows_by_count():
    rng = np.random.default_rng(3)
    index, value, count = _random_rows(rng)
    csr = sp.csr_matrix(
        (value.ravel(), index.ravel(), np.arange(0, value.size + 1, value.shape[1])),
        shape=(len(index), 60),
    )
    x = rng.standard_normal((60, 3))
    c = rng.standard_normal((len(index), 3))
    b = bucket_rows(index, value)
    assert sorted(b.order.tolist()) == list(range(len(index)))  # a permutation, no padding
    assert [v.shape[1] for v in b.value] == [*BUCKET_WIDTHS, 28]
    start = 0
    low = -1
    for idx, val in zip(b.index, b.value, strict=True):
        rows = b.order[start : start + len(idx)]
        start += len(idx)
        assert np.all((count[rows] > low) & (count[rows] <= val.shape[1]))
        low = val.shape[1]
    ax = np.concatenate(
        [np.einsum("rk,rkc->rc", v, x[i]) for i, v in zip(b.index, b.value, strict=True)]
    )
    np.testing.assert_allclose(ax, b.take(csr @ x), atol=1e-12)
    # the transpose: Aᵀ C from the buckets (scatter-add) equals the CSR transpose
    atc = np.zeros((60, 3))
    cs = b.take(c)
    start = 0
    for i, v in zip(b.index, b.value, strict=True):
        contribution = v[..., None] * cs[start : start + len(i), None, :]
        np.add.at(atc, i.ravel(), contribution.reshape(-1, 3))
        start += len(i)
    np.testing.assert_allclose(atc, csr.T @ c, atol=1e-12)


def test_take_permutes_per_row_arrays_with_the_rows():
    rng = np.random.default_rng(4)
    index, value, _ = _random_rows(rng, rows=100, width=16)
    b = bucket_rows(index, value)
    weights = rng.random((100, 3))
    np.testing.assert_array_equal(b.take(weights), weights[b.order])
    # a block no wider than the smallest bucket is one bucket, in the original order
    narrow = bucket_rows(index[:, :12] * 0, value[:, :12])
    assert len(narrow.value) == 1 and np.array_equal(narrow.order, np.arange(100))
