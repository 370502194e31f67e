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

:func:`sparse_points` finds the other kind: stray points scattered *among and around* the
object, too close to be far and too many for the robust loss.  Such a point has no neighbours:
its :data:`SPARSE_NEIGHBOURS`-th nearest neighbour lies more than :data:`SPARSE_RATIO` times
the median of that distance away, and it does not lie on the surface through those neighbours
(:data:`_FLAT`, :data:`_ON_PLANE`).  The second condition keeps regions that are merely sampled
more thinly (a range scanner's far side, grazing angles): a plane sampled 25 / 100 times more
thinly on one half lost 43 % / 94 % of that half to the distance test alone, and loses nothing
with both.  Clumps of stray points (a fragment of the room) are not isolated; they stay for the
robust loss and the initial mesh's part selection.  Measured (points flagged):

* one point of the merged bunny scan (a stray return 7.9 cm from its nearest neighbour); 0–5
  points of each of the ten single range scans; none of the sphere-on-a-table scene, a noisy
  terrain, or the data ``loopdiff fit-points`` makes of the meshes in ``../shared/data``
  (vertices and 30k face samples);
* 88–89 % of 2–20 % uniform outliers in the bounding box of 50k points on a unit sphere (the
  rest lie near the sphere or near each other), and none of the sphere's points.

Without it 10 % of such outliers wrecked the fit: a valence-3 control vertex with small faces,
seen by few points, was pulled 2 units off the sphere by the outliers' Cauchy weights (whose
influence falls off only as ``1/distance``), and with 20 % the outliers were meshed into the
initial surface.  Sixteen neighbours caught fewer outliers at the same ratio; looser surface
conditions (2 % flatness, a quarter of the distance) let more of the strays near the sphere
through, and that fit deviated 5.5e-3 RMS from the sphere instead of 8.6e-5.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = [
    "FAR_FRACTION",
    "FAR_MARGIN",
    "SPARSE_NEIGHBOURS",
    "SPARSE_RATIO",
    "data_diagonal",
    "describe_far",
    "describe_sparse",
    "far_points",
    "sparse_points",
]

#: A far cluster holds fewer than this fraction of the points (more is a part of the data).
FAR_FRACTION = 0.01
#: How far from the bulk box a far cluster starts, as a multiple of the box's diagonal.
FAR_MARGIN = 0.5
#: The neighbour whose distance measures how isolated a point is (:func:`sparse_points`).
SPARSE_NEIGHBOURS = 8
#: A point is isolated when that distance exceeds this multiple of its median over the data.
SPARSE_RATIO = 5.0
#: Points of the reference sample the neighbour distances are measured in (a random subset of
#: larger clouds: the ratio is scale-free, and 3M queries against the full cloud took 14 s).
_SPARSE_REFERENCE = 100_000
#: A candidate's neighbours are a surface when their smallest PCA variance is at most this
#: fraction of the total ...
_FLAT = 0.01
#: ... and the candidate lies on it when it is within this fraction of its neighbour distance
#: of their plane.
_ON_PLANE = 0.1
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


def sparse_points(points: np.ndarray, seed: int = 0) -> np.ndarray:
    """``(N,)`` bool: the isolated points of ``points`` ``(N, 3)`` (module docstring).

    Distances are measured to a random reference sample of at most ``_SPARSE_REFERENCE``
    points (``seed``), not counting the point itself; the cost is one k-nearest-neighbour query
    per point (0.6 s for 362k points, 4.7 s for 3M).  Fewer than ``4 · SPARSE_NEIGHBOURS``
    points, or data where most points coincide, give none.
    """
    pts = np.asarray(points, dtype=np.float64)
    n, k = len(pts), SPARSE_NEIGHBOURS
    if n < 4 * k:
        return np.zeros(n, dtype=bool)
    rng = np.random.default_rng(seed)
    ref = (
        np.sort(rng.choice(n, _SPARSE_REFERENCE, replace=False)) if n > _SPARSE_REFERENCE else None
    )
    ref_pts = pts if ref is None else pts[ref]
    dist, idx = cKDTree(ref_pts).query(pts, k=k + 1, workers=-1)
    # A point of the reference sample finds itself first (distance 0): skip that one.  So does
    # an exact duplicate, which is not isolated either way.
    self_first = dist[:, 0] == 0.0
    d = np.where(self_first, dist[:, k], dist[:, k - 1])
    scale = float(np.median(d))
    if not scale > 0:
        return np.zeros(n, dtype=bool)
    sparse = d > SPARSE_RATIO * scale
    cand = np.flatnonzero(sparse)
    if cand.size:
        sparse[cand[_on_a_surface(pts[cand], ref_pts, idx[cand], self_first[cand], d[cand])]] = (
            False
        )
    return sparse


def _on_a_surface(
    p: np.ndarray, ref: np.ndarray, idx: np.ndarray, self_first: np.ndarray, reach: np.ndarray
) -> np.ndarray:
    """``(C,)`` bool: candidates ``p`` ``(C, 3)`` that lie on the surface through their
    neighbours (``ref[idx]``, the first column skipped where it is the point itself): those
    neighbours are flat (smallest PCA variance below :data:`_FLAT` of the total) and the point
    is within :data:`_ON_PLANE` of its distance ``reach`` to their plane.  A region sampled
    much more thinly than the rest is such; a stray point in space is not."""
    k = idx.shape[1] - 1
    nb = ref[np.where(self_first[:, None], idx[:, 1:], idx[:, :k])]  # (C, k, 3)
    centre = nb.mean(axis=1)
    x = nb - centre[:, None]
    lam, vec = np.linalg.eigh(np.einsum("cki,ckj->cij", x, x))
    flat = lam[:, 0] <= _FLAT * lam.sum(axis=1)
    off = np.abs(np.einsum("ci,ci->c", vec[:, :, 0], p - centre))
    return flat & (off <= _ON_PLANE * reach)


def describe_sparse(sparse: np.ndarray) -> str:
    """A sentence naming how many points :func:`sparse_points` found isolated."""
    count = int(sparse.sum())
    return (
        f"{count} of {len(sparse)} points ({100.0 * count / len(sparse):.1f} %) are isolated "
        f"(their {SPARSE_NEIGHBOURS}th nearest neighbour is over {SPARSE_RATIO:g} times the "
        "median such distance away): stray points, measured but not fitted"
    )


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
