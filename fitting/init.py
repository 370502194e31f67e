"""Initial Loop control meshes: from a point cloud (:func:`initial_mesh`) or from the user.

:func:`initial_mesh` builds a closed, manifold, outward-oriented triangle mesh of about the
requested number of faces from unorganised points alone (no normals), robust to what real range
scans have: holes (the bottom of the Stanford bunny), noise, misregistered overlaps and outliers.
The pipeline, all on voxel grids:

1. **Hole bridging, coarse** (voxel ``diag / 75``): for growing radii ``r`` the free space
   ``{x : dist(x, points) > r}`` is split into the part connected to the grid border (outside)
   and the enclosed rest (cavities).  Below the radius that bridges the holes of the data there
   are at most small pockets; the smallest ``r`` whose largest cavity has half the volume of the
   largest cavity of any radius is taken (``closing=`` fixes ``r`` instead).  That cavity and
   that outside, each shrunk by one voxel, become *seeds*; the Euler characteristic of the
   closing of the points with radius ``r`` is the topology to expect.  With no cavity at all (a
   thin object) the search is repeated on the fine grid; still none gives a thin closed object
   (the closing of the points) or, for an open surface, a ValueError.
2. **Inside / outside, fine** (voxel ``resolution``, default ``diag / 150``): the free space
   ``{dist > r_s}`` with a small ``r_s`` (1.5 voxels, or more for sparse points) is split between
   the two seeds (plus regions enclosed at ``1.5 r_s`` and ``2 r_s``: the inside of parts too
   thin for the coarse grid) by a watershed of the distance to the points, only where the
   outside reaches the inside at all.  Fronts meet at the narrowest passages, i.e. across the
   holes, while concavities of the shape stay outside (a plain morphological closing with the
   hole-sized radius would web them).
3. **Surface**: marching cubes (Lewiner) of a lightly smoothed field whose zero set is the middle
   of the band of the points where it separates inside from outside, the inside/outside
   interface across holes and gaps, and the morphological closing of the points (radius
   ``r_s``) in thin parts; every component with at least 1 % of the largest one's area is kept
   (separate objects and parts; smaller ones are the closings of outlier clusters).  Where
   sparse data at the rims of holes makes the voxel topology fragile (a tunnel under a strip
   of data between two holes), the Euler characteristic of the largest component differs from
   the coarse closing's; the surface is then rebuilt on a shifted grid and with a wider band,
   and the first that agrees is kept.
4. **Onto the data**: every vertex with scan points nearby is projected onto the PCA plane of its
   24 nearest points (iteratively reweighted against outliers), which removes the grid's bias
   and steps and flattens the bumps that outliers close to the surface leave.
5. **Decimation** to the requested face count with quadric edge collapses
   (``fast_simplification`` at a well-conditioned scale, :mod:`fitting.decimation`), then repair:
   the collapses leave a few back-to-back face pairs (valence-2 vertices, non-manifold edges);
   those are removed, the result is validated with :class:`loopdiff.MeshTopology` and its Euler
   characteristic compared with the dense surface's, and the decimation is retried with a
   slightly different target where needed.  At a few hundred faces ``fast_simplification`` can
   leave non-manifold edges that no retry avoids; then a careful quadric decimator with the link
   condition finishes from the smallest valid result. Edge flips then break up the fans that
   collapses leave in flat regions (valence above 8, away from feature lines;
   :mod:`fitting.flips`).
6. **Refinement** (``refine`` iterations, default 3): robust (Cauchy-weighted) point-to-plane
   least squares of the vertex positions against (up to 50,000 of) the points, regularised by
   the membrane energy of the displacement, so that the piecewise-linear mesh itself
   approximates the points (on the bunny scan it lowers the RMS distance by about a third).

Loop's limit surface lies slightly inside its control mesh where the mesh is convex (it
interpolates nothing); a fit started from this mesh moves the vertices outwards by about that
shrinkage in its first iterations.  This module only provides the control mesh.

:func:`mesh_from_user` validates and cleans a control mesh given by the user.

Dependencies beyond ``loopdiff``'s own (NumPy, SciPy, trimesh): ``scikit-image`` (marching cubes,
watershed) and ``fast-simplification`` (quadric decimation), imported when first needed.
"""

from __future__ import annotations

import warnings
from typing import Any, NamedTuple

import numpy as np
from scipy import ndimage as ndi
from scipy.sparse import coo_matrix, csr_matrix, diags, identity, kron
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import cg
from scipy.spatial import cKDTree

from loopdiff import MeshTopology, TopologyError
from loopdiff.topology import as_faces

from .flips import equalize_valence
from .outliers import describe_far, far_points

__all__ = ["initial_mesh", "mesh_from_user"]

#: Fine voxels per bounding-box diagonal for up to ``_FACES_AT_DEFAULT`` faces.
_DEFAULT_DIVISIONS = 150
_FACES_AT_DEFAULT = 6000
#: Finest default grid (voxels per diagonal) when many faces are requested.
_MAX_DIVISIONS = 400
#: Coarse voxels per diagonal, for finding the radius that bridges the holes.
_COARSE_DIVISIONS = 75
#: Bridging radii tried, in coarse voxels (the last is a quarter of the diagonal).
_CLOSING_SCHEDULE = (1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.5, 15.0, 18.75)
#: Coarse voxels an enclosed cavity needs to count as the inside of the shape.
_MIN_CAVITY = 8
#: ... and at least this fraction of the points' bounding box (in voxels): an open shell (a car
#: body with open windows and floor) encloses a few pockets between its parts at some radius
#: (14 voxels in Sutherland's beetle, whose box holds 42,000), which are not the inside of the
#: shape; the bunny's bridged interior has 7,400, a sphere with a hole of 0.7 times its radius
#: 220 (of a box of 80,000).
_MIN_CAVITY_FRACTION = 1e-3
#: Nearest points used for the PCA plane of a vertex.
_MLS_NEIGHBOURS = 24
#: Points used by the refinement (a random subset of larger clouds).
_REFINE_POINTS = 50_000
_FACE_TOLERANCE = 0.05
#: (band growth, grid shift in voxels) of the fine surface's tries when its topology is fragile.
_TOPOLOGY_RETRIES = ((1.0, 0.0), (1.0, 0.37), (1.3, 0.0), (1.3, 0.61))
#: Largest fine grid (voxels); a few float64 arrays of this size are alive at once.
_MAX_VOXELS = 3e7
#: Finer grids tried (each half the last) for a closed object too thin for the default one,
#: down to this many point spacings: a rod of radius 0.05 and length 10 (60k points, spacing
#: 0.007) has no inside at the default 0.067 and is meshed at a quarter of it.
_THIN_RETRIES = 3
_THIN_MIN_SPACINGS = 1.0
#: Fraction of the points that should lie within 3 voxels of the initial mesh; fewer warns
#: (outliers and bridged holes leave a few percent out: 5 % uniform outliers around a sphere
#: leave 3 %, the bunny scan 0 %; Sutherland's beetle, 33 separate parts, leaves most out).
_MIN_COVERAGE = 0.9
#: Closed components of the voxel surface smaller than this fraction of the largest one's area
#: are dropped: the closings of outlier clusters are blobs of a few voxels (~0.05 % of the
#: bunny's area at the default resolution), while separate parts of real data (a second object
#: in the scan, Suzanne's eyes: 4 % of the head) are far larger.
_MIN_PART_AREA = 0.01


# ------------------------------------------------------------------------------------- checks
def _check_points(points: Any) -> np.ndarray:
    if hasattr(points, "detach") and hasattr(points, "cpu"):  # torch tensor
        points = points.detach().cpu().numpy()
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"points must be an (N, 3) array of numbers: {exc}") from exc
    if arr.size == 0:
        raise ValueError(f"points is empty (shape {arr.shape}); expected an (N, 3) array")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {arr.shape}")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        row = int(np.argmax(bad))
        raise ValueError(
            f"points has {int(bad.sum())} row(s) with NaN or Inf; the first is row {row}: "
            f"{arr[row].tolist()}"
        )
    if arr.shape[0] < 10:
        raise ValueError(f"initial_mesh needs at least 10 points, got {arr.shape[0]}")
    extent = arr.max(axis=0) - arr.min(axis=0)
    diag = float(np.linalg.norm(extent))
    if not diag > 0 or diag < 1e-12 * float(np.abs(arr).max()):
        raise ValueError("all points are identical: they span no surface")
    return np.ascontiguousarray(arr)


def _check_count(faces: Any) -> int:
    if isinstance(faces, bool) or not isinstance(faces, (int, np.integer)):
        raise ValueError(f"faces must be an integer face count, got {faces!r}")
    if faces < 20:
        raise ValueError(f"faces must be at least 20, got {faces}")
    return int(faces)


def _check_length(value: Any, name: str) -> float | None:
    if value is None:
        return None
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive length, got {value!r}")
    return v


# --------------------------------------------------------------------------------------- grids
class _Grid:
    """Axis-aligned voxel grid; voxel ``i`` has its centre at ``origin + (i + 0.5) h``."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, h: float, pad: int) -> None:
        self.h = float(h)
        self.origin = lo - pad * h
        self.shape = tuple(int(n) for n in np.ceil((hi - lo) / h).astype(np.int64) + 2 * pad + 1)

    def index(self, points: np.ndarray) -> np.ndarray:
        ijk = np.floor((points - self.origin) / self.h).astype(np.int64)
        return np.clip(ijk, 0, np.array(self.shape) - 1)

    def occupancy(self, points: np.ndarray) -> np.ndarray:
        occ = np.zeros(self.shape, dtype=bool)
        occ[tuple(self.index(points).T)] = True
        return occ

    def centres(self, flat: np.ndarray) -> np.ndarray:
        ijk = np.stack(np.unravel_index(flat, self.shape), axis=1)
        return self.origin + self.h * (ijk + 0.5)


_NO_VOLUME = (
    "the points enclose no volume: they may not sample a closed surface, or its holes are larger "
    "than a quarter of the bounding-box diagonal; pass closing= (a length larger than the holes' "
    "radius) to bridge them, or, for an open surface, your own open control mesh as init "
    "(fit_points) or --init (command line)"
)


class _NoVolumeError(ValueError):
    """The points enclose no volume (``initial_mesh(surface="auto")`` then meshes a sheet)."""


#: Default radius up to which holes in an open sheet are bridged, as a fraction of the diagonal.
_SHEET_FILL = 1.0 / 8.0
SURFACES = ("auto", "closed", "open")


def _voxels(lo: np.ndarray, hi: np.ndarray, h: float) -> float:
    """Voxels of a fine grid of size h over [lo, hi] with its padding (about)."""
    return float(np.prod(np.ceil((hi - lo) / h) + 12))


def _border_labels(lab: np.ndarray) -> np.ndarray:
    faces = [lab[0], lab[-1], lab[:, 0], lab[:, -1], lab[:, :, 0], lab[:, :, -1]]
    ids = np.unique(np.concatenate([f.ravel() for f in faces]))
    return ids[ids > 0]


class _Seeds(NamedTuple):
    grid: _Grid
    outside: np.ndarray
    inside: np.ndarray
    radius: float
    euler: int | None


def _coarse_seeds(
    points: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    hc: float,
    closing: float | None,
    schedule: tuple[float, ...] = _CLOSING_SCHEDULE,
) -> _Seeds:
    """Outside and inside seeds on a coarse grid, and the bridging radius used.

    For each radius ``r`` tried, the free space ``dist > r`` splits into the part that reaches
    the grid border (outside) and enclosed cavities.  Below the radius that bridges the holes of
    the data there are at most small pockets; from it on, the interior of the shape is enclosed
    (and shrinks as ``r`` grows).  The radius chosen is the smallest whose largest cavity has at
    least half the volume of the largest cavity of any radius.

    Returns the grid, the outside and inside seed masks, the radius (length units) and the Euler
    characteristic of the closing; the inside mask is empty (and the Euler characteristic None)
    where no radius encloses a cavity (a thin object, or holes too large).
    """
    radii = [closing / hc] if closing is not None else list(schedule)
    grid = _Grid(lo, hi, hc, int(np.ceil(max(radii))) + 3)
    dist = ndi.distance_transform_edt(~grid.occupancy(points))

    def cavities(r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lab, _ = ndi.label(dist > r)
        outside_ids = _border_labels(lab)
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        sizes[outside_ids] = 0
        return lab, outside_ids, sizes

    least = max(_MIN_CAVITY, _MIN_CAVITY_FRACTION * float(np.prod((hi - lo) / hc)))
    pick = 0
    if closing is None:
        biggest: list[int] = []
        for r in radii:
            biggest.append(int(cavities(r)[2].max()))
            if max(biggest) >= least and biggest[-1] < 0.25 * max(biggest):
                break  # the cavity only shrinks from here on
        if max(biggest) >= least:
            pick = next(i for i, b in enumerate(biggest) if b >= 0.5 * max(biggest))
    r = radii[pick]
    lab, outside_ids, sizes = cavities(r)
    deep = dist > r + 1.0  # one voxel in, so that no seed voxel straddles the data
    outside_r = np.isin(lab, outside_ids)
    outside = outside_r & deep
    if sizes.max() < least:  # a thin object, or holes too large: no inside seeds
        return _Seeds(grid, outside, np.zeros_like(outside), r * hc, None)
    keep = sizes >= max(_MIN_CAVITY, 0.01 * int(sizes.max()))
    inside = keep[lab]
    if (inside & deep).any():
        inside &= deep
    # Euler characteristic of the closing of the points with radius r (its largest component):
    # the topology to expect, up to handles smaller than r.
    from skimage.measure import marching_cubes

    field = ndi.gaussian_filter(ndi.distance_transform_edt(~outside_r) - r, 0.7)
    euler = None
    if field.max() > 0:
        v, f, _, _ = marching_cubes(field, 0.0, allow_degenerate=False)
        euler = _euler(_largest_component(v, f.astype(np.int64))[1])
    return _Seeds(grid, outside, inside, r * hc, euler)


def _solid_surface(
    points: np.ndarray,
    tree: cKDTree,
    lo: np.ndarray,
    hi: np.ndarray,
    h: float,
    rs: float,
    seeds: _Seeds,
) -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes surface of the closed, hole-bridged solid on the fine grid."""
    from skimage.measure import marching_cubes
    from skimage.segmentation import watershed

    grid = _Grid(lo, hi, h, int(np.ceil(rs / h)) + 3)
    dist = ndi.distance_transform_edt(~grid.occupancy(points)) * h
    # Exact distances (to the points, not to voxel centres) wherever they decide anything.
    band = np.flatnonzero(np.abs(dist - rs) < h)
    exact, _ = tree.query(grid.centres(band), distance_upper_bound=rs + 2.0 * h, workers=-1)
    dist.flat[band] = np.where(np.isfinite(exact), exact, dist.flat[band])
    free = dist > rs

    cgrid, outside_c, inside_c, cgrid_r, _ = seeds
    axes = []
    for a in range(3):
        centre = grid.origin[a] + h * (np.arange(grid.shape[a]) + 0.5)
        idx = np.floor((centre - cgrid.origin[a]) / cgrid.h).astype(np.int64)
        axes.append(np.clip(idx, 0, cgrid.shape[a] - 1))
    sel = np.ix_(*axes)
    markers = np.zeros(grid.shape, dtype=np.int32)
    markers[outside_c[sel]] = 2
    markers[inside_c[sel]] = 1
    for a in range(3):  # the grid border is outside
        sl: list[Any] = [slice(None)] * 3
        for end in (0, -1):
            sl[a] = end
            markers[tuple(sl)] = 2
    # Enclosed parts of the free space at a slightly larger radius than rs are inside too: the
    # inside of parts too thin for the coarse grid, behind gaps of sparse data.
    for r in (1.5 * rs, 2.0 * rs):
        if r > max(cgrid_r, rs):
            break
        lab, _ = ndi.label(dist > r)
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        sizes[_border_labels(lab)] = 0
        enclosed = (sizes >= 27)[lab]
        markers[enclosed & (markers == 0)] = 1
    markers[~free] = 0
    # Components of the free space that hold one kind of seed (or none: pockets, inside) need
    # no watershed; it runs only where the outside leaks in through holes or gaps.
    comp, ncomp = ndi.label(free)
    kinds = np.zeros((ncomp + 1, 3), dtype=bool)
    kinds[comp.ravel(), markers.ravel()] = True
    contested = kinds[:, 1] & kinds[:, 2]
    contested[0] = False
    outside = kinds[:, 2][comp] & ~contested[comp]
    outside[comp == 0] = False
    if contested.any():
        region = contested[comp]
        open_ = region & (markers == 0)  # only seeds next to unseeded voxels can spread
        region &= ndi.binary_dilation(open_)
        box = tuple(slice(int(i.min()), int(i.max()) + 1) for i in np.nonzero(region))
        labels = watershed(-dist[box], markers[box] * region[box], mask=region[box])
        outside[box] |= labels == 2
        outside |= contested[comp] & (markers == 2)
    inside = free & ~outside

    # Where the band of the points separates inside from outside, the surface is its middle,
    # where the distances to both sides agree; where the inside meets the outside directly (a
    # gap between sparse points, a bridged hole), it is their interface.  Without inside voxels
    # nearby (thin parts) it is the closing of the points with radius rs: the points farther than
    # rs from the outside.  (Distances to voxel centres overestimate those to the regions by
    # about h / 2, the same on both sides.)
    d_out = ndi.distance_transform_edt(~outside) * h
    d_in = ndi.distance_transform_edt(~inside) * h if inside.any() else np.inf
    field = d_out - np.minimum(d_in, rs + 0.5 * h)
    field = ndi.gaussian_filter(field, 0.7)
    if not field.max() > 0:
        raise _NoVolumeError(_NO_VOLUME)
    verts, tris, _, _ = marching_cubes(field, 0.0, spacing=(h, h, h), allow_degenerate=False)
    verts = verts + grid.origin + 0.5 * h
    return _major_components(verts, tris.astype(np.int64), _MIN_PART_AREA)


# ------------------------------------------------------------------------------ mesh helpers
def _compact(verts: np.ndarray, tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used, inverse = np.unique(tris, return_inverse=True)
    return verts[used], inverse.reshape(tris.shape).astype(np.int64)


def _face_components(nv: int, tris: np.ndarray) -> np.ndarray:
    """``(F,)`` connected-component label of every face (components joined by vertices)."""
    edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(nv, nv))
    _, comp = connected_components(graph, directed=False)
    return comp[tris[:, 0]]


def _largest_component(verts: np.ndarray, tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    face_comp = _face_components(len(verts), tris)
    keep = face_comp == np.argmax(np.bincount(face_comp))
    return _compact(verts, tris[keep])


def _major_components(
    verts: np.ndarray, tris: np.ndarray, least: float
) -> tuple[np.ndarray, np.ndarray]:
    """The components whose area is at least ``least`` times the largest one's."""
    face_comp = _face_components(len(verts), tris)
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    area = np.bincount(face_comp, 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1))
    return _compact(verts, tris[(area >= least * area.max())[face_comp]])


def _orient_outward(verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """``tris`` with every closed component that encloses a negative volume flipped."""
    face_comp = _face_components(len(verts), tris)
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    volume = np.bincount(face_comp, np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0)
    flip = (volume < 0)[face_comp]
    out = tris.copy()
    out[flip] = out[flip][:, ::-1]
    return out


def _coverage(
    verts: np.ndarray, tris: np.ndarray, pts: np.ndarray, radius: float, rng: np.random.Generator
) -> float:
    """Fraction of (up to 20,000 of) ``pts`` within ``radius`` of the mesh (closest points on
    its triangles, :func:`_foot_points`)."""
    probe = pts if len(pts) <= 20_000 else pts[rng.choice(len(pts), 20_000, replace=False)]
    face, bary = _foot_points(probe, verts, tris)
    foot = np.einsum("nk,nkd->nd", bary, verts[tris[face]])
    return float(np.mean(np.linalg.norm(foot - probe, axis=1) <= radius))


def _signed_volume(verts: np.ndarray, tris: np.ndarray) -> float:
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


def _edges(tris: np.ndarray) -> np.ndarray:
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    e.sort(axis=1)
    n = int(tris.max()) + 1
    key = np.unique(e[:, 0] * n + e[:, 1])
    return np.stack([key // n, key % n], axis=1)


def _euler(tris: np.ndarray) -> int:
    return int(np.unique(tris).size - len(_edges(tris)) + len(tris))


def _face_normals(verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    n = np.cross(b - a, c - a)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def _remove_face_pairs(tris: np.ndarray) -> np.ndarray:
    """Drop degenerate faces and every copy of a face whose vertex set repeats, until none."""
    while True:
        rep = (tris[:, 0] == tris[:, 1]) | (tris[:, 1] == tris[:, 2]) | (tris[:, 2] == tris[:, 0])
        key = np.sort(tris, axis=1)
        _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        dup = counts[inv.ravel()] > 1
        drop = rep | dup
        if not drop.any():
            return tris
        tris = tris[~drop]


def _is_valid(verts: np.ndarray, tris: np.ndarray, allow_boundary: bool = False) -> bool:
    try:
        MeshTopology.from_faces(tris, len(verts), allow_boundary=allow_boundary)
    except TopologyError:
        return False
    return True


# ----------------------------------------------------------------------------- data projection
def _project_to_points(
    verts: np.ndarray, points: np.ndarray, tree: cKDTree, reach: float
) -> np.ndarray:
    """Move each vertex with points within ``reach`` onto the PCA plane of its nearest points."""
    k = min(_MLS_NEIGHBOURS, len(points))
    dist, idx = tree.query(verts, k=k, workers=-1)
    near = points[idx]
    weight = np.ones(dist.shape)
    for _ in range(3):  # iteratively reweighted: outliers among the neighbours count little
        wsum = weight.sum(axis=1, keepdims=True)
        centre = np.matmul(weight[:, None, :], near)[:, 0, :] / wsum
        x = near - centre[:, None, :]
        _, vecs = np.linalg.eigh(np.matmul((weight[:, :, None] * x).transpose(0, 2, 1), x))
        normal = vecs[:, :, 0]
        res = np.matmul(x, normal[:, :, None])[:, :, 0]
        scale = 2.5 * 1.4826 * np.median(np.abs(res), axis=1, keepdims=True) + 1e-12
        weight = 1.0 / (1.0 + (res / scale) ** 2)
    offset = np.einsum("ni,ni->n", verts - centre, normal)
    offset = np.clip(offset, -reach, reach)
    ok = dist[:, 0] < reach
    out = verts.copy()
    out[ok] -= offset[ok, None] * normal[ok]
    return out


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric coordinates ``(M, 3)`` of the closest point of triangles abc to points p.

    Ericson, *Real-Time Collision Detection*, §5.1.5, vectorised.
    """
    ab, ac = b - a, c - a
    d1 = np.einsum("ij,ij->i", ab, p - a)
    d2 = np.einsum("ij,ij->i", ac, p - a)
    d3 = np.einsum("ij,ij->i", ab, p - b)
    d4 = np.einsum("ij,ij->i", ac, p - b)
    d5 = np.einsum("ij,ij->i", ab, p - c)
    d6 = np.einsum("ij,ij->i", ac, p - c)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    tiny = 1e-300
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(np.abs(denom) > tiny, vb / denom, 1.0 / 3.0)
        w = np.where(np.abs(denom) > tiny, vc / denom, 1.0 / 3.0)
        bary = np.stack([1.0 - v - w, v, w], axis=1)
        t_bc = (d4 - d3) / np.where(np.abs(d4 - d3 + d5 - d6) > tiny, d4 - d3 + d5 - d6, 1.0)
        t_ac = d2 / np.where(np.abs(d2 - d6) > tiny, d2 - d6, 1.0)
        t_ab = d1 / np.where(np.abs(d1 - d3) > tiny, d1 - d3, 1.0)
    zero = np.zeros_like(d1)
    # Regions in reverse order of precedence, so that the first matching region wins.
    cases = [
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), np.stack([zero, 1 - t_bc, t_bc], 1)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - t_ac, zero, t_ac], 1)),
        ((d6 >= 0) & (d5 <= d6), np.stack([zero, zero, zero + 1], 1)),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - t_ab, t_ab, zero], 1)),
        ((d3 >= 0) & (d4 <= d3), np.stack([zero, zero + 1, zero], 1)),
        ((d1 <= 0) & (d2 <= 0), np.stack([zero + 1, zero, zero], 1)),
    ]
    for mask, value in cases:
        bary[mask] = value[mask]
    return bary


def _foot_points(
    points: np.ndarray, verts: np.ndarray, tris: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest face and barycentric coordinates on the mesh of every point (candidates: the
    faces of the 4 nearest of 15 lattice samples per face)."""
    lattice = (
        np.array([(i, j, 4 - i - j) for i in range(5) for j in range(5 - i)], dtype=np.float64)
        / 4.0
    )
    samples = np.einsum("sk,fkd->fsd", lattice, verts[tris]).reshape(-1, 3)
    k = 4
    _, idx = cKDTree(samples).query(points, k=k, workers=-1)
    cand = idx // len(lattice)  # (M, k) face ids
    m = len(points)
    pf = np.repeat(points, k, axis=0)
    cf = cand.ravel()
    tri = verts[tris[cf]]
    bary = _closest_on_triangles(pf, tri[:, 0], tri[:, 1], tri[:, 2])
    foot = np.einsum("nk,nkd->nd", bary, tri)
    d2 = np.einsum("ij,ij->i", foot - pf, foot - pf).reshape(m, k)
    best = np.argmin(d2, axis=1)
    pick = np.arange(m) * k + best
    return cf[pick], bary[pick]


def _graph_laplacian(tris: np.ndarray, nv: int) -> csr_matrix:
    """``D - A`` of the edge graph: ``x^T (D - A) x`` sums ``|x_i - x_j|^2`` over the edges."""
    e = _edges(tris)
    adj = coo_matrix(
        (np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(nv, nv)
    ).tocsr()
    return (diags(np.asarray(adj.sum(axis=1)).ravel()) - adj).tocsr()


def _refine(
    verts: np.ndarray, tris: np.ndarray, points: np.ndarray, iterations: int, smooth: float = 0.03
) -> np.ndarray:
    """Robust point-to-plane least squares of the vertices against ``points``.

    Each iteration finds every point's closest point on the mesh (face and barycentric
    coordinates), then solves for the vertex displacement ``d`` that minimises the
    Cauchy-weighted squared distances of the points to the planes of their faces plus
    ``smooth`` times the membrane energy of ``d`` (sum over edges of ``|d_i - d_j|^2``, which
    keeps the vertices from sliding along the surface) with conjugate gradients.  Vertices whose
    move would turn a face over are held.
    """
    nv = len(verts)
    reg = kron(_graph_laplacian(tris, nv), identity(3), format="csr")
    for _ in range(iterations):
        face, bary = _foot_points(points, verts, tris)
        normal = _face_normals(verts, tris)[face]
        foot = np.einsum("nk,nkd->nd", bary, verts[tris[face]])
        res = np.einsum("ij,ij->i", foot - points, normal)
        scale = max(2.5 * 1.4826 * float(np.median(np.abs(res))), 1e-12)
        weight = 1.0 / (1.0 + (res / scale) ** 2)  # Cauchy: outliers count little
        m = len(points)
        rows = np.repeat(np.arange(m), 9)
        cols = (3 * tris[face][:, :, None] + np.arange(3)[None, None, :]).reshape(m, 9).ravel()
        vals = (bary[:, :, None] * normal[:, None, :]).reshape(-1)
        a = csr_matrix((vals, (rows, cols)), shape=(m, 3 * nv))
        aw = a.T.multiply(weight[None, :]).tocsr()
        lhs = aw @ a
        level = float(lhs.diagonal().mean())
        lhs = lhs + (smooth * level) * reg + (1e-3 * level) * identity(3 * nv)
        jacobi = diags(1.0 / lhs.diagonal())
        step = cg(lhs, -(aw @ res), rtol=1e-4, maxiter=1000, M=jacobi)[0].reshape(nv, 3)
        before = _face_normals(verts, tris)
        for _ in range(10):  # no face may turn over: hold the vertices of those that would
            trial = verts + step
            turned = np.einsum("ij,ij->i", _face_normals(trial, tris), before) < 0.2
            if not turned.any():
                break
            step[tris[turned].ravel()] = 0.0
        else:
            break
        verts = trial
    return verts


def _refine_on_sample(
    verts: np.ndarray, tris: np.ndarray, pts: np.ndarray, refine: int, rng: np.random.Generator
) -> np.ndarray:
    """:func:`_refine` for ``refine`` iterations against (a random subset of up to
    ``_REFINE_POINTS`` of) ``pts``; the vertices unchanged for ``refine=0``."""
    if not refine:
        return verts
    sub = pts
    if len(pts) > _REFINE_POINTS:
        sub = pts[rng.choice(len(pts), _REFINE_POINTS, replace=False)]
    return _refine(verts, tris, sub, int(refine))


# ----------------------------------------------------------------------------------- decimation
def _quadric_collapse(
    verts: np.ndarray, tris: np.ndarray, target: int
) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge collapses (Garland & Heckbert) that keep a manifold manifold.

    A slow, careful decimator for the collapses that ``fast_simplification`` (which checks no
    link condition) cannot be trusted with: an edge ``(a, b)`` collapses only if ``a`` and ``b``
    share exactly the two neighbours opposite it (the link condition, so the topology is kept),
    those keep valence >= 3, and no other face turns over.

    An open mesh is closed first by one virtual vertex per boundary loop, joined to every edge
    of the loop.  The closed link condition then covers boundaries too: a boundary edge may
    collapse (its two neighbours are the face's third vertex and the virtual one), an inner
    edge between two boundary vertices may not (three common neighbours: it would pinch the
    mesh into a bow-tie); neither may an edge between vertices of two different loops, which
    the link condition lets through (each loop has its own virtual vertex).  The virtual
    vertices and faces take no part in costs or turn-over tests and are dropped at the end.
    A plane through each boundary edge, perpendicular to its face, is added to the quadrics of
    its ends (Garland & Heckbert's boundary constraint, weighted by the edge's squared length),
    so that the boundary keeps its place and shape.
    """
    import heapq

    from .sheet import boundary_loops

    verts = verts.astype(np.float64).copy()
    tris = tris.copy()
    real_faces = len(tris)
    a0, b0, c0 = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    n = np.cross(b0 - a0, c0 - a0)
    area = 0.5 * np.linalg.norm(n, axis=1)
    unit = n / np.maximum(2.0 * area, 1e-300)[:, None]
    plane = np.concatenate([unit, -np.einsum("ij,ij->i", unit, a0)[:, None]], axis=1)
    loops = boundary_loops(tris)
    nv = len(verts) + len(loops)
    quad = np.zeros((nv, 4, 4))
    kf = area[:, None, None] * plane[:, :, None] * plane[:, None, :]
    for k in range(3):
        np.add.at(quad, tris[:, k], kf)
    if loops:
        starts = np.concatenate(loops)
        ends = np.concatenate([np.roll(lp, -1) for lp in loops])
        # The face of each boundary edge a -> b (boundary edges run as in their face).
        half = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
        key = half[:, 0] * nv + half[:, 1]
        order = np.argsort(key)
        where = order[np.searchsorted(key[order], starts * nv + ends)]
        face = where % len(tris)
        edge = verts[ends] - verts[starts]
        side = np.cross(edge, unit[face])
        side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-300)
        bplane = np.concatenate([side, -np.einsum("ij,ij->i", side, verts[starts])[:, None]], 1)
        kb = np.einsum("e,ei,ej->eij", np.einsum("ij,ij->i", edge, edge), bplane, bplane)
        np.add.at(quad, starts, kb)
        np.add.at(quad, ends, kb)
        virtual = np.concatenate(
            [np.full(len(lp), len(verts) + i, dtype=np.int64) for i, lp in enumerate(loops)]
        )
        centres = np.array([verts[lp].mean(axis=0) for lp in loops])
        verts = np.concatenate([verts, centres])
        tris = np.concatenate([tris, np.stack([ends, starts, virtual], axis=1)])
    is_virtual = np.zeros(nv, dtype=bool)
    is_virtual[nv - len(loops) :] = True
    virtual_face = np.arange(len(tris)) >= real_faces
    vfaces: list[set[int]] = [set() for _ in range(nv)]
    for f, tri in enumerate(tris.tolist()):
        for v in tri:
            vfaces[v].add(f)
    alive = np.ones(len(tris), dtype=bool)
    version = [0] * nv

    def neighbours(v: int) -> set[int]:
        return set(tris[list(vfaces[v])].ravel().tolist()) - {v}

    def best(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Quadric cost and position of collapsing edges (a, b): the quadric's minimiser where it
        is well conditioned, else the better of the end points and the midpoint."""
        q = quad[a] + quad[b]
        m, g = q[:, :3, :3], q[:, :3, 3]
        cands = [verts[a], verts[b], 0.5 * (verts[a] + verts[b])]
        scale = np.abs(m).max(axis=(1, 2)) + 1e-300
        good = np.abs(np.linalg.det(m)) > 1e-12 * scale**3
        opt = cands[2].copy()
        if good.any():
            opt[good] = np.linalg.solve(m[good], -g[good][:, :, None])[:, :, 0]
        cands.append(opt)
        x = np.stack(cands, axis=1)  # (E, 4, 3)
        costs = np.einsum("eki,eij,ekj->ek", x, m, x) + 2.0 * np.einsum("eki,ei->ek", x, g)
        costs += q[:, 3, 3][:, None]
        costs[~good, 3] = np.inf
        i = np.argmin(costs, axis=1)
        e = np.arange(len(a))
        return costs[e, i], x[e, i]

    def push(a: np.ndarray, b: np.ndarray) -> None:
        real = ~is_virtual[a] & ~is_virtual[b]
        a, b = a[real], b[real]
        if len(a) == 0:
            return
        for c, i, j in zip(best(a, b)[0].tolist(), a.tolist(), b.tolist(), strict=True):
            heapq.heappush(heap, (c, i, j, version[i], version[j]))

    heap: list[tuple[float, int, int, int, int]] = []
    edges = _edges(tris)
    push(edges[:, 0], edges[:, 1])
    count = real_faces
    vertices_left = len(np.unique(tris))
    while count > target and heap and vertices_left > 4:
        _, a, b, sa, sb = heapq.heappop(heap)
        if version[a] != sa or version[b] != sb or not vfaces[a] or not vfaces[b]:
            continue
        na, nb = neighbours(a), neighbours(b)
        common = na & nb
        shared = vfaces[a] & vfaces[b]
        if b not in na or len(common) != 2 or len(shared) != 2:
            continue
        if any(len(neighbours(c)) <= 3 for c in common) or len(na | nb) - 2 < 3:
            continue
        loops_a = {c for c in na if is_virtual[c]}
        loops_b = {c for c in nb if is_virtual[c]}
        if loops_a and loops_b and not loops_a & loops_b:
            # Boundary vertices of two different loops: the link condition holds (each loop
            # has its own virtual vertex), but the collapse would join the loops at a bow-tie.
            continue
        x = best(np.array([a]), np.array([b]))[1][0]
        ring = np.array(sorted(f for f in (vfaces[a] | vfaces[b]) - shared if not virtual_face[f]))
        if len(ring):
            p = verts[tris[ring]]
            old = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
            p[(tris[ring] == a) | (tris[ring] == b)] = x
            new = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
            lim = 0.05 * np.linalg.norm(old, axis=1) * np.linalg.norm(new, axis=1)
            if (np.einsum("ij,ij->i", old, new) <= lim).any():
                continue
        for f in shared:
            alive[f] = False
            count -= int(not virtual_face[f])
            for v in tris[f].tolist():
                vfaces[v].discard(f)
        for f in vfaces[b]:
            tris[f][tris[f] == b] = a
            vfaces[a].add(f)
        vfaces[b] = set()
        verts[a] = x
        quad[a] += quad[b]
        version[a] += 1
        version[b] += 1
        vertices_left -= 1
        ring_v = np.array(sorted(neighbours(a)))
        push(np.minimum(ring_v, a), np.maximum(ring_v, a))
    return _compact(verts, tris[alive & ~virtual_face])


def _decimate(
    verts: np.ndarray, tris: np.ndarray, target: int, euler: int, boundary_loops: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Decimate to ``target`` faces, keeping a valid mesh of Euler characteristic ``euler``
    (closed, or with ``boundary_loops`` boundary loops).

    ``fast_simplification`` does the work (:func:`fitting.decimation.quadric_decimation`: at a
    scale where its absolute error thresholds order the collapses); its results are repaired
    (back-to-back face pairs removed; on open meshes also the smaller fans of bow-tie vertices,
    which its collapses of edges between two boundary vertices leave) and validated, with a few
    slightly different targets.  If none is valid, the smallest valid result of a larger target is
    finished by :func:`_quadric_collapse`.
    """
    from .decimation import quadric_decimation
    from .sheet import boundary_loops as loops_of
    from .sheet import edge_components, major_components, without_bowties

    lo, hi = (1 - _FACE_TOLERANCE) * target, (1 + _FACE_TOLERANCE) * target
    open_ = boundary_loops > 0
    parts = int(edge_components(tris).max()) + 1 if open_ else 0

    def valid(vd: np.ndarray, fd: np.ndarray) -> bool:
        if not _is_valid(vd, fd, allow_boundary=open_) or _euler(fd) != euler:
            return False
        return not open_ or len(loops_of(fd)) == boundary_loops

    def attempt(count: int) -> tuple[np.ndarray, np.ndarray] | None:
        if count >= len(tris):
            return verts, tris
        # At the decimation's own best scale (a diagonal of 1,000): the mesh no longer depends
        # on the data's units.  Fits follow their initial mesh chaotically (the quick demo's torus
        # from diagonals 3 / 10 / 30 / 100 / 1,000: 4.7e-4 / 1.07e-3 / 8.4e-4 / 5.1e-4 / 4.8e-4 of
        # the diagonal from the true surface, noise 1e-3), so the choice rests on the
        # decimation's quality, not on a sweep of fits.
        vd, fd = quadric_decimation(verts, tris, count)
        fd = _remove_face_pairs(np.asarray(fd, dtype=np.int64))
        if open_:
            fd = fd[without_bowties(fd)]
        if len(fd) == 0:
            return None
        vd, fd = _compact(np.asarray(vd, dtype=np.float64), fd)
        if open_:  # faces cut off by removing bow-tie fans: keep as many parts as there were
            vd, fd = major_components(vd, fd, least=1, count=parts)
        return (vd, fd) if valid(vd, fd) else None

    target_even = target + target % 2
    # On open meshes the bow-tie repair cuts notches into the boundary as deep as a face: the
    # careful decimator, which keeps boundaries manifold, does the last third of the collapses
    # (from 1.5 times the faces; from 4 times it took 32 s for the alligator at 2,000 faces,
    # Python collapses being ~100 times slower than fast_simplification's).
    for shift in () if open_ else (0, 2, -2, 4, -4):
        result = attempt(target_even + shift)
        if result is not None and lo <= len(result[1]) <= hi:
            return result
    count = float(1.5 * target_even if open_ else target_even)
    while True:  # a valid coarser start for the careful decimator
        count *= 1.3
        result = attempt(int(count) + int(count) % 2)
        if result is not None:
            break
    vd, fd = _quadric_collapse(result[0], result[1], target_even)
    if not lo <= len(fd) <= hi or not valid(vd, fd):
        raise RuntimeError(
            f"could not decimate to {target} faces without changing the topology (the closest "
            f"valid mesh has {len(fd)} faces); ask for more faces"
        )
    return vd, fd


# ------------------------------------------------------------------------------------ public
def initial_mesh(
    points: Any,
    faces: int = 2000,
    *,
    resolution: float | None = None,
    closing: float | None = None,
    seed: int = 0,
    refine: int = 3,
    surface: str = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """A manifold triangle mesh of about ``faces`` faces near ``points``: closed and
    outward-oriented, or open where the points sample a sheet.

    Meant as the initial control mesh of a Loop-surface fit.  Works from the points alone (no
    normals) and tolerates holes in the data (they are bridged by a smooth cap), noise,
    misregistered overlaps and outliers.  The mesh is closed, one component per separate part of
    the data (parts with less than 1 % of the largest one's area are dropped), with the
    genus of the data as far as the voxel resolution resolves it; every vertex has valence >= 3,
    so :class:`loopdiff.LoopSurface` accepts it.  The module docstring describes the method.
    Points that enclose no volume even with holes bridged (a single range scan, a terrain, a
    plane) get an open mesh instead (:mod:`fitting.sheet`): one side of the thin shell around
    them, its boundary near the data's, its holes up to ``closing`` (default an eighth of the
    diagonal) bridged.  Points that enclose nothing at the default resolution and do not look
    like a sheet either (a closed rod thinner than about two voxels) are meshed closed on a
    grid up to 8 times finer (:data:`_THIN_RETRIES`), down to the point spacing.

    Args:
        points: ``(N, 3)`` scan points (at least 10; NumPy array, sequence or torch tensor).
        faces: requested face count (>= 20); the result has it within 5 %.
        resolution: fine voxel size (length units).  Default: the bounding-box diagonal / 150,
            finer when more than 6000 faces are requested.  Details smaller than about two
            voxels (gaps, thin slots, handles) are closed.
        closing: radius (length units) up to which holes in the data are bridged.  Default:
            chosen from the data (up to a quarter of the bounding-box diagonal), see the module
            docstring.
        seed: seed of the random subsets of points used for estimates and refinement.
        refine: iterations of the final point-to-plane least-squares of the vertex positions
            (0: keep the decimated positions).
        surface: ``"auto"`` (default: closed if the points enclose a volume, else open),
            ``"closed"`` (raise instead of meshing a sheet) or ``"open"`` (mesh a sheet
            directly: for a single range scan of a closed object, whose hole bridging might
            otherwise close it).

    Returns:
        ``(vertices, faces)``: ``(V, 3)`` float64 and ``(F, 3)`` int64; a closed mesh is
        counter-clockwise seen from outside (positive signed volume), an open one consistently
        oriented.

    Raises:
        ValueError: bad points (empty, wrong shape, NaN / Inf, fewer than 10, all identical),
            bad arguments, points that enclose no volume with ``surface="closed"``, or points
            that look neither closed nor like a sheet.
        RuntimeError: when no valid mesh of that size could be made (e.g. far too few faces for
            the genus of the data).

    Warns:
        RuntimeWarning: when the points enclose no cavity and are meshed as a thin closed
            object, or when the mesh's topology differs from that of the hole-bridging closing
            (a small handle, or a tunnel through sparse data), and when some points lie far
            outside the rest (:func:`fitting.outliers.far_points`: small clumps more than half
            the data's size away), which are left out so that they do not set the voxel size.

    Timing: about 3-4 s for the 362,272 points of the bunny scan at 2000 faces on 2 CPU cores,
    16 s at 20,000 faces.
    """
    pts = _check_points(points)
    target = _check_count(faces)
    h_user = _check_length(resolution, "resolution")
    closing = _check_length(closing, "closing")
    if not isinstance(refine, (int, np.integer)) or isinstance(refine, bool) or refine < 0:
        raise ValueError(f"refine must be a non-negative integer, got {refine!r}")
    if surface not in SURFACES:
        raise ValueError(f"surface must be one of {SURFACES}, got {surface!r}")
    rng = np.random.default_rng(seed)
    far = far_points(pts)
    if far.any():
        warnings.warn(describe_far(pts, far) + ": left out", RuntimeWarning, stacklevel=2)
        pts = pts[~far]

    lo, hi = pts.min(axis=0), pts.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    tree = cKDTree(pts)
    sample = pts[rng.choice(len(pts), min(len(pts), 20_000), replace=False)]
    spacing = float(np.median(tree.query(sample, k=2, workers=-1)[0][:, 1]))

    if h_user is not None:
        h = h_user
        if _voxels(lo, hi, h) > _MAX_VOXELS:
            raise ValueError(
                f"resolution {h:g} is too fine for points spanning {(hi - lo).tolist()}: the grid "
                f"would have {_voxels(lo, hi, h):.3g} voxels (at most {_MAX_VOXELS:.0e})"
            )
    else:
        divisions = _DEFAULT_DIVISIONS * max(1.0, np.sqrt(target / _FACES_AT_DEFAULT))
        h = diag / min(divisions, _MAX_DIVISIONS)

    def sheet(h: float) -> tuple[np.ndarray, np.ndarray]:
        from .sheet import open_mesh

        radius = closing if closing is not None else _SHEET_FILL * diag
        t = max(1.5 * h, 2.5 * spacing)  # the closed surface's band radius
        return open_mesh(pts, tree, h, t, target, radius, rng, int(refine))

    if surface == "open":
        return _finish(*sheet(h), pts, h, rng, closed=False)
    hc = max(diag / _COARSE_DIVISIONS, 2.0 * h)
    seeds = _coarse_seeds(pts, lo, hi, hc, closing)
    if not seeds.inside.any() and closing is None and hc > h:
        # No cavity at the coarse scale: maybe a thin object, whose inside shows at the fine one.
        fine = _coarse_seeds(pts, lo, hi, h, None, schedule=_CLOSING_SCHEDULE[:7])
        if fine.inside.any():
            seeds = fine
    hollow = bool(seeds.inside.any())

    def fine_surface(h: float) -> tuple[np.ndarray, np.ndarray, float]:
        """The fine surface.  Where the voxel topology is fragile (sparse data at the rims of
        holes can leave a tunnel), its Euler characteristic differs from that of the coarse
        closing: then retry on a shifted grid and with a larger band, and keep the first that
        agrees (else the first, with a warning)."""
        results = []
        for grow, shift in _TOPOLOGY_RETRIES:
            rs = grow * max(1.5 * h, 2.5 * spacing)
            v, t = _solid_surface(pts, tree, lo - shift * h, hi, h, rs, seeds)
            # The coarse closing's Euler characteristic is that of its largest component.
            if seeds.euler is None or _euler(_largest_component(v, t)[1]) == seeds.euler:
                return v, t, rs
            results.append((v, t, rs))
        warnings.warn(
            f"the mesh has Euler characteristic {_euler(_largest_component(*results[0][:2])[1])}"
            ", the closing of the points "
            f"at the hole-bridging radius {seeds.radius:g} has {seeds.euler}: a handle smaller "
            "than that radius, or a tunnel through sparsely sampled data (a finer or coarser "
            "resolution=, or closing=, may change it)",
            RuntimeWarning,
            stacklevel=3,
        )
        return results[0]

    def closed_surface(h: float) -> tuple[np.ndarray, np.ndarray, float, float]:
        """``(verts, tris, rs, h)`` of the closed surface, the grid refined until it has
        enough faces; _NoVolumeError where the points enclose nothing at this resolution."""
        for _pass in range(3):
            verts, tris, rs = fine_surface(h)
            if not hollow:
                # No enclosed cavity: the closing of the points.  A thin closed object gives a
                # solid of some thickness; an open surface gives a sliver.
                a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
                area = 0.5 * float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
                if abs(_signed_volume(verts, tris)) < 0.25 * h * area:
                    raise _NoVolumeError(_NO_VOLUME)
            if len(tris) >= 4 * target or h_user is not None:
                break
            finer = h * np.sqrt(len(tris) / (6.0 * target))  # for the requested count
            if _voxels(lo, hi, finer) > _MAX_VOXELS:
                break
            h = finer
        return verts, tris, rs, h

    def thin_closed_surface(h: float) -> tuple[np.ndarray, np.ndarray, float, float] | None:
        """The closed surface on finer grids, for a closed object thinner than about two
        voxels (a rod: its closing vanishes at the default resolution), or None.  Tried only
        where neither a closed nor an open surface works at ``h``: a sheet's sliver, resolved
        finely, would pass the volume test by its noise."""
        if h_user is not None:
            return None
        for _ in range(_THIN_RETRIES):
            h = 0.5 * h
            if h < _THIN_MIN_SPACINGS * spacing or _voxels(lo, hi, h) > _MAX_VOXELS:
                return None
            try:
                verts, tris, rs, h = closed_surface(h)
            except _NoVolumeError:
                continue
            # Open parts that merely enclose a sliver somewhere (the beetle's 33 panels) give
            # a small closed surface far from most points: not a thin object.
            if len(tris) >= target and _coverage(verts, tris, pts, 3.0 * h, rng) >= _MIN_COVERAGE:
                return verts, tris, rs, h
            return None
        return None

    h_sheet = h
    try:
        verts, tris, rs, h = closed_surface(h)
    except _NoVolumeError as no_volume:
        not_sheet: ValueError | None = None
        try:
            # The grid before any refinement for the closed surface.
            open_mesh = sheet(h_sheet)
        except ValueError as exc:
            not_sheet = exc
        if not_sheet is None and surface != "closed":
            warnings.warn(
                "the points enclose no volume even with holes bridged: meshed as an open "
                "surface (surface='closed' refuses instead)",
                RuntimeWarning,
                stacklevel=2,
            )
            return _finish(*open_mesh, pts, h_sheet, rng, closed=False)
        # Nothing enclosed at this resolution, and no sheet (or none wanted): maybe a closed
        # object too thin for the grid (a rod; with surface="closed" also a coin).
        thin = thin_closed_surface(h_sheet)
        if thin is None:
            chosen = not_sheet if not_sheet is not None and surface != "closed" else no_volume
            raise chosen from None
        verts, tris, rs, h = thin
    if not hollow:
        warnings.warn(
            "the points enclose no cavity even with holes bridged up to "
            + (f"closing={closing:g}" if closing is not None else "a quarter of the diagonal")
            + ": meshed as a thin closed object (if the data has larger holes, pass a larger "
            "closing=)",
            RuntimeWarning,
            stacklevel=2,
        )
    if len(tris) < target:
        raise RuntimeError(
            f"the voxel surface has only {len(tris)} faces, fewer than the {target} requested; "
            f"pass a finer resolution (now {h:g})"
        )
    euler = _euler(tris)
    verts = _project_to_points(verts, pts, tree, reach=max(3.0 * h, rs + h))
    verts, tris = _decimate(verts, tris, target, euler)
    tris = equalize_valence(verts, tris)
    verts = _refine_on_sample(verts, tris, pts, refine, rng)
    tris = _orient_outward(verts, tris)
    return _finish(verts, tris, pts, h, rng, closed=True)


def _finish(
    verts: np.ndarray,
    tris: np.ndarray,
    pts: np.ndarray,
    h: float,
    rng: np.random.Generator,
    closed: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Validate the initial mesh, warn where it leaves many points far away, return it."""
    # The final guarantee; raises if anything slipped.
    MeshTopology.from_faces(tris, len(verts), allow_boundary=not closed)
    covered = _coverage(verts, tris, pts, 3.0 * h, rng)
    if covered < _MIN_COVERAGE:
        what = (
            "closed surfaces of the parts with at least 1% of the largest one's area"
            if closed
            else "one side of the largest sheet"
        )
        warnings.warn(
            f"the initial mesh ({what}) is within {3.0 * h:g} (3 voxels) of only {covered:.0%} "
            "of the points: the data has small separate parts (not meshed) or open "
            "sheets, and a fit from this mesh leaves the rest unexplained (fit the parts "
            "separately, or pass your own control mesh as init)",
            RuntimeWarning,
            stacklevel=3,
        )
    return np.ascontiguousarray(verts, dtype=np.float64), np.ascontiguousarray(tris, np.int64)


def mesh_from_user(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate and clean a user's control mesh for Loop evaluation.

    Vertices at the same position are merged (``trimesh``'s ``merge_vertices``: coordinates
    equal to 8 decimals), faces that become degenerate (a repeated vertex) are dropped, unused
    vertices removed, and the result is checked with :class:`loopdiff.MeshTopology` (closed,
    manifold, consistently oriented, valence >= 3).  A consistently oriented mesh that is inside
    out (negative signed volume) is flipped so that its faces are counter-clockwise from outside.
    Open meshes (a single range scan's patch, a face, a garment) are accepted as they are: their
    boundary is the cubic B-spline boundary of :class:`loopdiff.LoopSurface`.

    Returns:
        ``(vertices, faces)``: ``(V, 3)`` float64 and ``(F, 3)`` int64.

    Raises:
        ValueError: bad vertex array (shape, NaN / Inf).
        loopdiff.TopologyError: (a ValueError) bad face indices, or a mesh that is
            non-manifold, inconsistently oriented or has a vertex of valence < 3; the message
            names the offending element (in the cleaned mesh's numbering).
    """
    import trimesh

    if hasattr(vertices, "detach") and hasattr(vertices, "cpu"):
        vertices = vertices.detach().cpu().numpy()
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"vertices must be a (V, 3) array of numbers: {exc}") from exc
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise ValueError(f"vertices must have shape (V, 3) with V > 0, got {v.shape}")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        row = int(np.argmax(bad))
        raise ValueError(f"vertex {row} is not finite: {v[row].tolist()}")
    if hasattr(faces, "detach") and hasattr(faces, "cpu"):
        faces = faces.detach().cpu().numpy()
    try:
        arr = np.asarray(faces)
    except ValueError:  # ragged: as_faces names the bad face
        arr = np.zeros((0, 0))
    if arr.ndim == 2 and arr.shape[1] == 3 and arr.dtype.kind in "iuf" and len(arr):
        same = (arr[:, 0] == arr[:, 1]) | (arr[:, 1] == arr[:, 2]) | (arr[:, 2] == arr[:, 0])
        if same.all():
            raise TopologyError("every face is degenerate (repeats a vertex index)")
        faces = arr[~same]
    f = as_faces(faces, len(v))

    mesh = trimesh.Trimesh(v, f, process=False)
    mesh.merge_vertices()
    f = np.asarray(mesh.faces, dtype=np.int64)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    f = f[~rep]
    if len(f) == 0:
        raise TopologyError("every face is degenerate once vertices at equal positions merge")
    v, f = _compact(v, f)
    topo = MeshTopology.from_faces(f, len(v), allow_boundary=True)
    # Outward orientation is only defined for closed meshes; an open mesh keeps its own.
    if not topo.boundary_vertex.any() and _signed_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    return np.ascontiguousarray(v), np.ascontiguousarray(f)
