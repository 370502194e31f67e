"""Far outliers: the few points of a scan that lie far away from everything else.

Scanners leave stray returns (reflections, the room behind the object, a misfired frame) that
can lie many object sizes away.  Near the object the robust loss of the fit discounts them; far
away they set the *scale*: the bounding box, the voxel size of :func:`fitting.init.initial_mesh`
(its diagonal / 150) and every weight and threshold relative to the diagonal.  On the bunny
scan thirty points scattered over a box ten times the object's size (0.008 % of the points)
made the voxel grid so coarse that the surface had 376 faces where 2,000 were asked for.

:func:`far_points` finds them by clustering at a coarse scale.  The box between the 2nd and
98th percentile of every coordinate holds the bulk of the data however far a few per cent of
the points lie; cells of a twentieth of its diagonal are occupied by the points, and occupied
cells that touch (26-neighbourhood) form clusters.  A cluster is *far* when none of its points
lies within :data:`FAR_MARGIN` times the box's diagonal of the box and it holds fewer than
:data:`FAR_FRACTION` of the points.  So a thin part of the object that reaches out of the box
(an ear, an antenna) is kept because it is connected to the bulk, a second object of comparable
size because it is large, and stray clumps near the object because they are near: the single
range scans of the bunny have clumps of 14–160 points 5–14 % of the diagonal away from the
rest, which the open meshes of :mod:`fitting.sheet` cover with parts of their own.  What is
flagged are points that would stretch the scale by more than a factor of about two.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["FAR_FRACTION", "FAR_MARGIN", "data_diagonal", "describe_far", "far_points"]

#: A far cluster holds fewer than this fraction of the points (more is a part of the data).
FAR_FRACTION = 0.01
#: How far from the bulk box a far cluster starts, as a multiple of the box's diagonal.
FAR_MARGIN = 0.5
#: Percentiles of each coordinate that bound the bulk of the data.
_BULK_PERCENTILES = (2.0, 98.0)
#: Cluster cell size, as a fraction of the bulk box's diagonal.
_CELL = 1.0 / 20.0


def far_points(points: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: the points of small clusters far outside the bulk of ``points`` ``(N, 3)``.

    See the module docstring for the rule.  Clean data, and outliers among or near the object,
    give no far points; the cost is a few sorts of ``N`` rows (0.1 s for 362k points).
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n < 10:
        return np.zeros(n, dtype=bool)
    lo, hi = np.percentile(pts, _BULK_PERCENTILES, axis=0)
    size = float(np.linalg.norm(hi - lo))
    if not size > 0:  # more than 96 % of the points coincide: there is no scale to judge by
        return np.zeros(n, dtype=bool)
    cell = _CELL * size
    # Cell coordinates relative to the bulk box, so they stay small near the data; far points
    # can have large ones, clipped to what int64 holds (beyond ~1e18 cells all are far anyway).
    ijk = np.floor(np.clip((pts - lo) / cell, -(2.0**60), 2.0**60)).astype(np.int64)
    cells, of_point = _unique_cells(ijk)
    if len(cells) == 1:
        return np.zeros(n, dtype=bool)
    # Touching cells are at most √3 apart in cell units (integer coordinates).
    pairs = cKDTree(cells.astype(np.float64)).query_pairs(
        np.sqrt(3.0) + 1e-6, output_type="ndarray"
    )
    m = len(cells)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    _, label = connected_components(graph, directed=False)
    point_label = label[of_point]
    count = np.bincount(point_label)
    margin = FAR_MARGIN * size
    inside = np.all((pts >= lo - margin) & (pts <= hi + margin), axis=1)
    central = np.zeros(len(count), dtype=bool)
    central[point_label[inside]] = True
    far_cluster = ~central & (count < FAR_FRACTION * n)
    return far_cluster[point_label]


def _unique_cells(ijk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(cells (M, 3), index (N,))``: the distinct rows of ``ijk`` and each row's cell.

    One int64 key per row where the extent allows it: ``np.unique`` on rows sorts
    lexicographically, ~10× slower (0.4 s for the bunny scan's 362k points)."""
    base = ijk.min(axis=0)
    span = ijk.max(axis=0) - base + 1
    if float(np.prod(span.astype(np.float64))) < 2.0**62:
        rel = ijk - base
        key = (rel[:, 0] * span[1] + rel[:, 1]) * span[2] + rel[:, 2]
        uniq, of_point = np.unique(key, return_inverse=True)
        k2, k1 = uniq % span[2], (uniq // span[2]) % span[1]
        cells = np.stack([uniq // (span[1] * span[2]), k1, k2], axis=1) + base
        return cells, of_point.reshape(-1)
    cells, of_point = np.unique(ijk, axis=0, return_inverse=True)
    return cells, of_point.reshape(-1)


def data_diagonal(points: np.ndarray, far: np.ndarray | None = None) -> float:
    """Bounding-box diagonal of ``points`` ``(N, 3)`` without their far points (``far``, or
    :func:`far_points`): the scale that relative tolerances and weights of a fit refer to."""
    pts = np.asarray(points, dtype=np.float64)
    keep = ~(far_points(pts) if far is None else far)
    core = pts[keep] if keep.any() else pts
    return float(np.linalg.norm(core.max(axis=0) - core.min(axis=0)))


def describe_far(points: np.ndarray, far: np.ndarray) -> str:
    """A sentence naming how many points are far and the first of them (row and position)."""
    rows = np.flatnonzero(far)
    first = int(rows[0])
    return (
        f"{len(rows)} of {len(far)} points lie far outside the rest of the data (small clusters "
        f"more than half its size away; the first is row {first}: "
        f"{np.asarray(points)[first].tolist()})"
    )
