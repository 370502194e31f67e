"""Table-driven weights of every patch group at once, without a loop over the groups.

A layout with features (boundaries, creases, corners, darts) has one patch group per distinct
feature neighbourhood: hundreds on a creased CAD part.  Evaluated group by group, each costs a
few dozen small torch operations whatever its number of points; on 30,000 points of fandisk
(500 faces, 205 crease edges, 342 groups) that made a call 10× slower than on the same mesh
without creases, and foot points of creased or open meshes spent most of their time there.

Almost every point needs only one table product, ``monomials(st) @ T``: a polynomial patch has
one table, an irregular or power patch one per shallow tile (sub-triangle ``k``, tile
``n <= TABLE_TILES``; :mod:`loopdiff.evaluate`, :mod:`loopdiff.feature_eval`).  Here all those
tables are stacked, one stack per number of control points, and the points' products are a
*segmented* matrix product per stack: points sorted by table, long runs of one table one
product each, shorter runs bucketed by length (powers of two), each bucket one batched ``bmm``.
Points *at* the corner of a tiled patch take precomputed rows (they do not depend on ``st``);
points on deeper tiles (``s + t < 2^-TABLE_TILES``, rare) are handed back to their group's own
code.  :class:`loopdiff.LoopSurface` uses this for layouts of many groups and calls of few
points per group (``loopdiff.module.MERGE_MIN_GROUPS``, ``MERGE_POINTS_PER_GROUP``; measured in
``benchmarks/small_calls.py``); large calls stream well group by group.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .evaluate import TABLE_TILES, GroupTables, leaf_weights
from .feature_eval import PowerTables, power_weights
from .feature_tables import TILE_TABLES

__all__ = ["MergedTables", "merge_groups", "segmented_weights", "tile_tables"]

# Irregular smooth tables and power tables share the tiling of :func:`~loopdiff.evaluate.
# tile_split`; the stacked layout assumes the same number of tabulated tiles.
assert TABLE_TILES == TILE_TABLES

_ALL_ROWS = [0, 1, 2, 3, 4, 5]


@dataclass(eq=False)
class MergedTables:
    """Stacked tables of a layout's groups for one dtype and device.

    Groups are stacked by their number of controls ``K`` (one *class* per distinct ``K``, so
    nothing is padded), a group's tables at ``offset`` in its class's stack.

    Attributes:
        sizes: ``K`` of each class.
        tables: per class ``(T_c, 25, 6, K_c)`` monomial tables.
        group_class: ``(G,)`` class of each group.
        offset: ``(G,)`` first table of each group in its class's stack.
        tiled: ``(G,)`` bool, the group has per-tile tables (irregular or power patch).
        sub_table: ``(G, 3)`` tile block of each sub-triangle of :func:`tile_split` (irregular
            smooth patches order their blocks differently from power patches).
        corner: ``(G, 8, K_max)`` weights at the corner ``s = t = 0`` of tiled groups: the six
            rows, then the scaled tangent pair used for normals (zero-padded to the widest).
        controls: ``(L, K_max)`` control vertex ids of each leaf (padded with 0).
    """

    sizes: list[int]
    tables: list[torch.Tensor]
    group_class: torch.Tensor
    offset: torch.Tensor
    tiled: torch.Tensor
    sub_table: torch.Tensor
    corner: torch.Tensor
    controls: torch.Tensor


def merge_groups(
    groups: list[GroupTables | PowerTables],
    controls: list[np.ndarray],
    leaf_group: np.ndarray,
    leaf_row: np.ndarray,
) -> MergedTables:
    """Stack the groups' tables by width.

    Power tables are per surface: their ``tiles`` become views of the stack, so merging adds no
    memory for them (they are most of a feature layout's tables).  Smooth valence tables are
    shared between surfaces (:func:`loopdiff.evaluate.group_tables`) and are copied.
    """
    sizes = sorted({g.size for g in groups})
    klass = [sizes.index(g.size) for g in groups]
    counts = [3 * TABLE_TILES if _is_tiled(g) else 1 for g in groups]
    offset = np.zeros(len(groups), dtype=np.int64)
    per_class = [0] * len(sizes)
    for i, c in enumerate(klass):
        offset[i] = per_class[c]
        per_class[c] += counts[i]
    first = groups[0]
    ref = first.tiles if isinstance(first, PowerTables) else first.coeff
    assert ref is not None
    dtype, device = ref.dtype, ref.device
    tables = [
        torch.zeros((n, 25, 6, k), dtype=dtype, device=device)
        for n, k in zip(per_class, sizes, strict=True)
    ]
    k_max = sizes[-1]
    corner = torch.zeros((len(groups), 8, k_max), dtype=dtype, device=device)
    sub_table = torch.zeros((len(groups), 3), dtype=torch.int64)
    origin = torch.zeros((1, 2), dtype=dtype, device=device)
    w: torch.Tensor | None
    s: torch.Tensor | None
    for i, g in enumerate(groups):
        size, block = g.size, tables[klass[i]][offset[i] : offset[i] + counts[i]]
        if isinstance(g, PowerTables):
            block.copy_(g.tiles.reshape(-1, 25, 6, size))
            g.tiles = block.view(g.tiles.shape)
            sub_table[i] = torch.tensor([0, 1, 2])
            w, s = power_weights(g, origin, _ALL_ROWS, scaled=True)
        elif g.regular:
            block[0] = g.coeff.permute(1, 0, 2)
            w = s = None
        else:
            assert g.tiles is not None
            block.copy_(g.tiles.reshape(-1, 25, 6, size))
            sub_table[i] = torch.tensor([0, 2, 1])  # evaluate.py's own sub-tile order
            w, s = leaf_weights(g, origin, _ALL_ROWS, scaled=True)
        if w is not None:
            assert s is not None
            corner[i, :6, :size] = w[0]
            corner[i, 6:, :size] = s[0]
    ctrl = np.zeros((len(leaf_group), k_max), dtype=np.int64)
    for gi, table in enumerate(controls):
        leaves = np.flatnonzero(leaf_group == gi)
        ctrl[leaves, : table.shape[1]] = table[leaf_row[leaves]]
    return MergedTables(
        sizes=sizes,
        tables=tables,
        group_class=torch.tensor(klass, dtype=torch.int64, device=device),
        offset=torch.from_numpy(offset).to(device),
        tiled=torch.tensor([_is_tiled(g) for g in groups], device=device),
        sub_table=sub_table.to(device),
        corner=corner,
        controls=torch.from_numpy(ctrl).to(device),
    )


def _is_tiled(g: GroupTables | PowerTables) -> bool:
    return isinstance(g, PowerTables) or not g.regular


#: Runs of at least this many points on one table are multiplied on their own (no padding,
#: no gather); shorter ones go into the bucketed batched products.
_LONG_RUN = 512


def segmented_weights(
    tables: torch.Tensor, table: torch.Tensor, mono: torch.Tensor, rows: list[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """``W[i] = mono[i] @ tables[table[i]][:, rows]`` for ``table`` sorted (ascending).

    Each run of one table is a row block of a product.  Long runs are one matrix product each;
    the others are bucketed by length rounded up to a power of two (padded lanes repeat the
    run's first point and are dropped) and each bucket is one batched ``bmm``, so the number of
    products stays small whatever the number of tables, and each table is read once per run.

    Returns:
        ``(index, W)``: ``W`` ``(P, len(rows), K)`` in an order of its own, ``index`` ``(P,)``
        the position in the input of each of its rows (no permutation back is needed: callers
        carry the points' ids along).
    """
    p = table.shape[0]
    nrow, size = len(rows), tables.shape[-1]
    if p == 0:
        return table, mono.new_zeros((0, nrow, size))
    uniq, counts = torch.unique_consecutive(table, return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    index, parts = [], []
    long = torch.nonzero(counts >= _LONG_RUN).squeeze(1)
    for i, s0, c0 in zip(long.tolist(), starts[long].tolist(), counts[long].tolist(), strict=True):
        tab = tables[uniq[i]][:, rows].reshape(25, -1)
        parts.append((mono[s0 : s0 + c0] @ tab).view(c0, nrow, size))
        index.append(torch.arange(s0, s0 + c0, device=table.device))
    short = counts < _LONG_RUN
    bucket = torch.ceil(torch.log2(counts.to(torch.float64))).to(torch.int64)
    for b in torch.unique(bucket[short]).tolist():
        segs = torch.nonzero(short & (bucket == b)).squeeze(1)
        lane = torch.arange(1 << b, device=table.device)
        valid = lane[None, :] < counts[segs][:, None]  # (S, L)
        at = starts[segs][:, None] + torch.where(valid, lane[None, :], 0)  # (S, L)
        tab = tables.index_select(0, uniq[segs])[:, :, rows].reshape(segs.numel(), 25, -1)
        out = torch.bmm(mono[at], tab)  # (S, L, len(rows) * K)
        index.append(at[valid])
        parts.append(out[valid].view(-1, nrow, size))
    return torch.cat(index), torch.cat(parts)


def tile_tables(
    merged: MergedTables, group: torch.Tensor, sub: torch.Tensor, n: torch.Tensor
) -> torch.Tensor:
    """``(P,)`` table of each point in its class's stack: its group's only table, or the tile
    ``(sub, n)`` one."""
    tiled = merged.tiled[group]
    local = merged.sub_table[group, sub] * TABLE_TILES + (n - 1)
    return merged.offset[group] + torch.where(tiled, local, torch.zeros_like(local))
