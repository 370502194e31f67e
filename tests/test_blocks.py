"""Rows in blocks of shared support (:mod:`fitting.blocks`) against a scipy CSR matrix of the
same rows."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from fitting import blocks as blocks_module
from fitting.blocks import BLOCK_OVERHEAD, block_rows, take_rows


def _patch_rows(rng, rows=700, supports=40, width=28, columns=90):
    """ELL rows as the objective makes them: each row belongs to one of ``supports`` patches
    (its ``index`` row is the patch's, padding included), nonzeros first, patches of 10 to
    ``width`` control points, a few patches with many rows and some with none."""
    nonzeros = rng.integers(10, width + 1, size=supports)
    patch_index = np.zeros((supports, width), dtype=np.int64)
    for s in range(supports):
        patch_index[s, : nonzeros[s]] = np.sort(rng.choice(columns, nonzeros[s], replace=False))
    owner = np.minimum(rng.geometric(0.08, size=rows) - 1, supports - 1)
    index = patch_index[owner]
    value = rng.standard_normal((rows, width)) * (np.arange(width) < nonzeros[owner, None])
    csr = sp.csr_matrix(
        (value.ravel(), index.ravel(), np.arange(0, value.size + 1, width)),
        shape=(rows, columns),
    )
    return index, value, csr


def _products(b, x):
    """``A X`` in block layout ``(B, P, 3)`` and ``Aᵀ C`` for ``C`` given in block layout."""
    return np.einsum("bpk,bkc->bpc", b.value, x[b.support])


@pytest.mark.parametrize("rows_per_block", [1, 5, 16, (8, 12, 16)])
def test_blocks_give_the_products_of_the_rows_and_their_transpose(rows_per_block):
    rng = np.random.default_rng(5)
    index, value, csr = _patch_rows(rng)
    x = rng.standard_normal((csr.shape[1], 3))
    c = rng.standard_normal((csr.shape[0], 3))
    b = block_rows(index, value, rows_per_block)
    used = b.row[b.row >= 0]
    assert sorted(used.tolist()) == list(range(len(index)))  # every row once
    # every block's rows share the block's support
    for blk in range(b.num_blocks):
        for r in b.row[blk][b.row[blk] >= 0]:
            assert np.array_equal(index[r], b.support[blk])
    np.testing.assert_allclose(_products(b, x), b.take(csr @ x), atol=1e-12)
    # Aᵀ C: the dense blocks' transposes, scatter-added over the supports
    cs = b.take(c)
    atc = np.zeros_like(x)
    np.add.at(atc, b.support.ravel(), np.einsum("bpk,bpc->bkc", b.value, cs).reshape(-1, 3))
    np.testing.assert_allclose(atc, csr.T @ c, atol=1e-12)


def test_the_rows_per_block_with_the_least_work_is_chosen():
    # 30 supports of 12 rows each: P = 12 fills every block, P = 8 or 16 pad.
    index = np.repeat(np.arange(30)[:, None] * np.ones((1, 12), np.int64), 12, axis=0)
    value = np.ones(index.shape)
    assert block_rows(index, value, (8, 12, 16)).value.shape[1] == 12
    # P = 8: 60 blocks, work 60 * (8 + 5); P = 16: 30 blocks, work 30 * (16 + 5).
    assert BLOCK_OVERHEAD == 5
    assert block_rows(index, value, (8, 16)).value.shape[1] == 16
    # Rows that each have a support of their own (the proximal rows) fill blocks of one.
    own = np.arange(40)[:, None] + np.array([[0, 40, 80, 120]])
    assert block_rows(own, np.ones(own.shape), (1, 4, 8, 12, 16)).value.shape[1] == 1


def test_padding_and_width_buckets_keep_the_products():
    rng = np.random.default_rng(6)
    index, value, csr = _patch_rows(rng)
    x = rng.standard_normal((csr.shape[1], 3))
    b = block_rows(index, value, 8)
    padded = b.padded(b.num_blocks + 13)
    assert padded.num_blocks == b.num_blocks + 13
    assert np.all(padded.row[b.num_blocks :] == -1) and not padded.value[b.num_blocks :].any()
    np.testing.assert_allclose(_products(padded, x), padded.take(csr @ x), atol=1e-12)
    with pytest.raises(ValueError, match="do not fit"):
        b.padded(b.num_blocks - 1)
    # bucketed by nonzero width and cut to it: the same products, block by block
    buckets = b.split((12, 16, 20, 28))
    assert sum(part.num_blocks for part in buckets) == b.num_blocks
    low = -1
    for width, part in zip((12, 16, 20, 28), buckets, strict=True):
        assert part.value.shape[2] == width
        assert np.all((part.widths() > low) & (part.widths() <= width))
        low = width
        np.testing.assert_allclose(_products(part, x), part.take(csr @ x), atol=1e-12)
    rows = np.concatenate([part.row for part in buckets])
    np.testing.assert_array_equal(np.sort(rows[rows >= 0]), np.arange(len(index)))
    with pytest.raises(ValueError, match="wide"):
        b.split((12, 16))


def test_rows_that_share_a_key_but_differ_fall_back_to_exact_grouping(monkeypatch):
    # Multipliers all 1: a row's key is its sum, so different supports with one sum collide.
    monkeypatch.setattr(blocks_module, "_KEY", np.ones(256, dtype=np.uint64))
    index = np.array([[1, 2, 0], [0, 3, 0], [1, 2, 0], [3, 0, 0]])
    value = np.ones((4, 3))
    b = block_rows(index, value, 2)
    assert b.num_blocks == 3  # supports (1, 2, 0) twice, (0, 3, 0) and (3, 0, 0) apart
    for blk in range(b.num_blocks):
        for r in b.row[blk][b.row[blk] >= 0]:
            assert np.array_equal(index[r], b.support[blk])


def test_take_rows_puts_zeros_in_padded_rows():
    row = np.array([[2, 0], [1, -1]])
    per_row = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    np.testing.assert_array_equal(take_rows(row, per_row), [[[3, 3], [1, 1]], [[2, 2], [0, 0]]])
    with pytest.raises(ValueError, match=">= 1"):
        block_rows(np.zeros((2, 3), np.int64), np.ones((2, 3)), 0)
