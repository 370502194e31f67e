"""Initial control meshes of *open* surfaces: one side of the thin shell around a sheet of points.

A single range scan, a terrain patch, a face or a garment samples a surface with a boundary; it
encloses no volume, so :func:`fitting.init.initial_mesh`'s inside / outside partition has nothing
to partition.  This module builds an open, manifold, consistently oriented mesh instead:

1. **Shell**: marching cubes of the unsigned distance to the points at a small radius ``t`` (the
   same band radius as the closed pipeline's) gives a closed surface that wraps the sheet: two
   layers, one on either side, joined by a half-tube around the sheet's boundary (the rim).
2. **One side**: the sheet's normals, consistently oriented (Hoppe's propagation), tell on
   which side of the sheet each shell face lies; the largest edge-connected set of faces on one
   side is that side, consistently oriented because it is part of a closed oriented surface.
3. **Onto the sheet**: bow-tie vertices are split (:func:`loopdiff.repair_mesh`), the vertices
   projected onto the PCA planes of their nearest points, and the faces that overhang the data
   (one side reaches up to ``t`` past the sheet's boundary) peeled off the boundary
   (:func:`peel_overhang`, measured against the data's own gaps).  Separate parts closest to at
   least 0.2 % of the points are kept (:func:`major_components`).
4. **Holes**: boundary loops other than the longest of each part whose length is at most
   ``2π r`` (a circle of radius ``r``, default an eighth of the diagonal) are holes in the data
   — a range scan's occlusions — and are bridged by a fan around their centroid; longer loops
   are kept.
5. **Decimation and refinement** as for closed meshes (:func:`fitting.init._decimate`, which
   keeps the Euler characteristic and the number of boundary loops — ``fast_simplification`` to
   1.5 times the faces, then the careful decimator, which closes each boundary loop with a
   virtual vertex — then the valence flips of :mod:`fitting.flips`, and
   :func:`fitting.init._refine`).

The result's boundary is a polyline near the data's boundary; the limit surface of
:class:`loopdiff.LoopSurface` ends at the cubic B-spline of that polyline.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = [
    "boundary_loops",
    "boundary_vertices",
    "bowtie_fans",
    "edge_components",
    "fill_holes",
    "major_components",
    "one_side",
    "open_mesh",
    "peel_overhang",
    "sheet_shell",
    "without_bowties",
]

#: Points (a regular subset of larger clouds) whose oriented normals tell the sides apart.
_ORIENT_POINTS = 50_000
#: Boundary faces farther than this fraction of the band radius from the points overhang.
_OVERHANG = 0.5
#: Peeling rounds for the overhang.
_PEEL_ROUNDS = 6
#: Separate parts are kept down to this fraction of the points (the closest to them).
_MIN_PART = 0.002


def sheet_shell(
    points: np.ndarray, tree: cKDTree, lo: np.ndarray, hi: np.ndarray, h: float, t: float
) -> tuple[np.ndarray, np.ndarray]:
    """Closed shell ``{x : dist(x, points) = t}`` (marching cubes on a grid of voxel ``h``),
    its parts of at least 20 faces that explain enough points (:func:`major_components`):
    ``(V, 3)`` vertices and ``(F, 3)`` faces, outward oriented."""
    from skimage.measure import marching_cubes

    from .init import _Grid

    grid = _Grid(lo, hi, h, int(np.ceil(t / h)) + 3)
    dist = ndi.distance_transform_edt(~grid.occupancy(points)) * h
    # Exact distances (to the points, not to voxel centres) where the level set is decided.
    band = np.flatnonzero(np.abs(dist - t) < 1.5 * h)
    exact, _ = tree.query(grid.centres(band), distance_upper_bound=t + 2.0 * h, workers=-1)
    dist.flat[band] = np.where(np.isfinite(exact), exact, dist.flat[band])
    field = ndi.gaussian_filter(dist, 0.7)
    verts, tris, _, _ = marching_cubes(field, t, spacing=(h, h, h), allow_degenerate=False)
    verts = verts + grid.origin + 0.5 * h
    return major_components(verts, tris.astype(np.int64), points, least=20)


def major_components(
    verts: np.ndarray,
    tris: np.ndarray,
    points: np.ndarray | None = None,
    least: int = 4,
    count: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The connected components with at least ``least`` faces and, given ``points``, closest to
    at least ``_MIN_PART`` of them (or the ``count`` largest): a scan may hold separate sheets
    (a single view of the bunny sees an ear and a paw apart from the head), and cutting a mesh
    may leave stray faces."""
    from .init import _compact

    comp = edge_components(tris)
    sizes = np.bincount(comp)
    keep = sizes >= least
    if count is not None:
        keep &= sizes >= np.sort(sizes)[::-1][min(count, len(sizes)) - 1]
    if points is not None:
        nearest = cKDTree(verts).query(points, workers=-1)[1]
        part = np.full(len(verts), -1, dtype=np.int64)
        part[tris.ravel()] = np.repeat(comp, 3)
        share = np.bincount(part[nearest][part[nearest] >= 0], minlength=len(keep))
        keep &= share >= max(_MIN_PART * len(points), 10)
    return _compact(verts, tris[keep[comp]])


def one_side(verts: np.ndarray, tris: np.ndarray, points: np.ndarray, tree: cKDTree) -> np.ndarray:
    """Faces of one side of a sheet's shell: in each separate part of the shell, the largest
    edge-connected set of faces on one side of the sheet.

    The side of a shell face is the sign of ``n · (c − p)``: ``c`` its centroid, ``p`` the
    nearest data point and ``n`` that point's normal, consistently oriented over the sheet
    (:func:`fitting.scans.estimate_normals`, Hoppe's propagation; its global sign does not
    matter).  A sign, not a threshold on the angle between the face and the sheet: the rim
    that joins the two layers around the sheet's boundary is a half-tube of radius ``t``, only
    a few marching-cubes faces wide, and thresholds left bridges across it.

    Raises:
        ValueError: when the largest part has no separate side (closed data, or a sheet whose
            normals cannot be oriented consistently: non-orientable, or folded tighter than
            the neighbourhoods).
    """
    from .scans import estimate_normals

    stride = -(-len(points) // _ORIENT_POINTS)
    sub = points[::stride]
    normals = estimate_normals(sub, k=min(16, len(sub)), orient="outward")
    centroid = verts[tris].mean(axis=1)
    _, nearest = cKDTree(sub).query(centroid, workers=-1)
    positive = np.einsum("ij,ij->i", normals[nearest], centroid - sub[nearest]) > 0
    part = edge_components(tris)  # separate sheets, each with its own shell
    part_faces = np.bincount(part)
    sides = []
    for p in np.unique(part):
        best = np.zeros(0, dtype=np.int64)
        for sign in (True, False):
            faces = np.flatnonzero((part == p) & (positive == sign))
            if len(faces) == 0:
                continue
            comp = edge_components(tris[faces])
            side = faces[comp == int(np.argmax(np.bincount(comp)))]
            best = side if len(side) > len(best) else best
        # The two sides hold about half of the shell each; one that holds nearly all of it
        # did not separate from the other.
        if 0.1 * part_faces[p] <= len(best) <= 0.75 * part_faces[p]:
            sides.append(best)
        elif part_faces[p] == part_faces.max():
            raise ValueError(
                f"the points do not look like an open sheet: one side of their shell would hold "
                f"{len(best)} of its {part_faces[p]} faces (two separate sides hold about half "
                "each); pass your own control mesh as init (fit_points) or --init (command line)"
            )
    return np.sort(np.concatenate(sides))


def edge_components(tris: np.ndarray) -> np.ndarray:
    """Component label ``(F,)`` of each face, faces joined where they share an edge."""
    edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    edges.sort(axis=1)
    key = edges[:, 0] * (int(tris.max()) + 1) + edges[:, 1]
    owner = np.tile(np.arange(len(tris)), 3)
    order = np.argsort(key, kind="stable")
    same = key[order][1:] == key[order][:-1]
    a, b = owner[order][:-1][same], owner[order][1:][same]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(len(tris), len(tris)))
    return connected_components(graph, directed=False)[1]


def bowtie_fans(tris: np.ndarray) -> np.ndarray:
    """Faces to drop so that no vertex is a bow-tie: ``(K,)`` face indices, all fans of each
    non-manifold vertex but its largest (the corners of a vertex's faces are joined where two
    faces share an edge through it; a manifold vertex has one fan)."""
    nf = len(tris)
    corner_vertex = tris.ravel()  # corner c = 3 f + j
    # Every interior edge (a, b) joins the corners at a and at b of its two faces.
    edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    slot = np.concatenate(
        [np.c_[3 * np.arange(nf) + i, 3 * np.arange(nf) + (i + 1) % 3] for i in range(3)]
    )
    lo_first = edges[:, 0] < edges[:, 1]
    key_edges = np.where(lo_first[:, None], edges, edges[:, ::-1])
    key_slots = np.where(lo_first[:, None], slot, slot[:, ::-1])
    key = key_edges[:, 0] * (int(tris.max()) + 1) + key_edges[:, 1]
    order = np.argsort(key, kind="stable")
    same = np.flatnonzero(key[order][1:] == key[order][:-1])
    first, second = key_slots[order][same], key_slots[order][same + 1]
    a = np.concatenate([first[:, 0], first[:, 1]])
    b = np.concatenate([second[:, 0], second[:, 1]])
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(3 * nf, 3 * nf))
    _, fan = connected_components(graph, directed=False)
    # Fans per vertex; keep each vertex's largest fan.
    pairs, size = np.unique(np.c_[corner_vertex, fan], axis=0, return_counts=True)
    fans_per_vertex = np.bincount(pairs[:, 0])
    bad = fans_per_vertex[pairs[:, 0]] > 1
    if not bad.any():
        return np.zeros(0, dtype=np.int64)
    pairs, size = pairs[bad], size[bad]
    order = np.lexsort((-size, pairs[:, 0]))  # per vertex, largest fan first
    pairs = pairs[order]
    first_of_vertex = np.r_[True, pairs[1:, 0] != pairs[:-1, 0]]
    drop_fans = pairs[~first_of_vertex, 1]
    return np.unique(np.flatnonzero(np.isin(fan, drop_fans)) // 3)


def without_bowties(tris: np.ndarray) -> np.ndarray:
    """Indices of the faces kept when bow-tie fans (:func:`bowtie_fans`) are dropped until no
    vertex is a bow-tie (dropping a fan can leave another vertex one)."""
    keep = np.arange(len(tris))
    for _cascade in range(10):
        fans = bowtie_fans(tris[keep]) if len(keep) else np.zeros(0, dtype=np.int64)
        if not fans.size:
            break
        keep = np.delete(keep, fans)
    return keep


def boundary_vertices(tris: np.ndarray, num_vertices: int) -> np.ndarray:
    """``(V,)`` bool: the vertices on a boundary loop (:func:`boundary_loops`)."""
    on = np.zeros(num_vertices, dtype=bool)
    for loop in boundary_loops(tris):
        on[loop] = True
    return on


def boundary_loops(tris: np.ndarray) -> list[np.ndarray]:
    """Boundary loops of a consistently oriented mesh, each ``(L,)`` vertex indices in the
    order of the faces' boundary edges.

    Every boundary edge belongs to exactly one loop.  Where two loops touch at a vertex (a
    bow-tie) the walk may pass through it twice; the result then has a repeated vertex.
    """
    edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    n = int(tris.max()) + 1
    key = edges[:, 0] * n + edges[:, 1]
    reverse = edges[:, 1] * n + edges[:, 0]
    boundary = edges[~np.isin(key, reverse)]
    outgoing: dict[int, list[int]] = {}
    for a, b in boundary.tolist():
        outgoing.setdefault(a, []).append(b)
    loops = []
    for start in boundary[:, 0].tolist():
        if not outgoing.get(start):
            continue
        loop, v = [start], outgoing[start].pop()
        while v != start and outgoing.get(v):
            loop.append(v)
            v = outgoing[v].pop()
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def fill_holes(
    verts: np.ndarray, tris: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Bridge every boundary loop but the longest of each part whose length is at most
    ``2π radius`` with a fan around its centroid.  Returns the vertices, faces and the number
    of holes filled."""
    loops = boundary_loops(tris)
    part_of_face = edge_components(tris)
    part = np.zeros(len(verts), dtype=np.int64)
    part[tris.ravel()] = np.repeat(part_of_face, 3)
    length = np.array(
        [np.linalg.norm(verts[lp] - verts[np.roll(lp, -1)], axis=1).sum() for lp in loops]
    )
    loop_part = np.array([part[lp[0]] for lp in loops], dtype=np.int64)
    new_verts, new_tris = [verts], [tris]
    nv, filled = len(verts), 0
    for i, loop in enumerate(loops):
        longest = length[i] >= length[loop_part == loop_part[i]].max()
        if longest or length[i] > 2.0 * np.pi * radius:
            continue
        new_verts.append(verts[loop].mean(axis=0)[None])
        # Boundary edges run a -> b in their face; the filling face runs b -> a.
        new_tris.append(np.stack([np.roll(loop, -1), loop, np.full(len(loop), nv)], axis=1))
        nv += 1
        filled += 1
    return np.concatenate(new_verts), np.concatenate(new_tris), filled


def peel_overhang(verts: np.ndarray, tris: np.ndarray, tree: cKDTree, reach: float) -> np.ndarray:
    """Faces that remain once the boundary faces that overhang the data are peeled off, round
    by round (one side of the shell reaches past the data's boundary by up to the band radius).

    A boundary face overhangs when its centroid is farther from the points than ``reach`` and
    than 99 % of the faces that do not touch the boundary are: those measure how far from the
    nearest point a face over the data itself may be (randomly sampled data has gaps of a few
    times its median spacing), so the peel does not eat into sparse data.
    """
    far = tree.query(verts[tris].mean(axis=1), workers=-1)[0]
    on_boundary = boundary_vertices(tris, len(verts))
    inner = ~on_boundary[tris].any(axis=1)
    if inner.any():
        reach = max(reach, float(np.quantile(far[inner], 0.99)))
    for _ in range(_PEEL_ROUNDS):
        drop = on_boundary[tris].any(axis=1) & (far > reach)
        if not drop.any():
            break
        tris, far = tris[~drop], far[~drop]
        keep = without_bowties(tris)
        tris, far = tris[keep], far[keep]
        on_boundary = boundary_vertices(tris, len(verts))
    return tris


def open_mesh(
    points: np.ndarray,
    tree: cKDTree,
    h: float,
    t: float,
    target: int,
    fill_radius: float,
    rng: np.random.Generator,
    refine: int,
) -> tuple[np.ndarray, np.ndarray]:
    """An open control mesh of about ``target`` faces for a sheet of ``points`` (module
    docstring): fine voxel ``h``, band radius ``t``; holes up to ``fill_radius`` are bridged."""
    import loopdiff

    from .flips import equalize_valence
    from .init import (
        _MAX_VOXELS,
        _decimate,
        _euler,
        _project_to_points,
        _refine_on_sample,
        _voxels,
    )

    lo, hi = points.min(axis=0), points.max(axis=0)
    for _pass in range(3):
        verts, tris = sheet_shell(points, tree, lo, hi, h, t)
        side = tris[one_side(verts, tris, points, tree)]
        if len(side) >= 4 * target:
            break
        finer = h * np.sqrt(len(side) / (6.0 * target))
        if _voxels(lo, hi, finer) > _MAX_VOXELS:
            break
        h, t = finer, t * finer / h
    if len(side) < target:
        raise RuntimeError(
            f"one side of the sheet's shell has only {len(side)} faces, fewer than the {target} "
            f"requested; pass a finer resolution (now {h:g})"
        )
    fixed = loopdiff.repair_mesh(verts, side, merge_tolerance=0.0)  # splits bow-ties
    verts, tris = major_components(fixed.vertices, fixed.faces, points)
    verts = _project_to_points(verts, points, tree, reach=3.0 * h)
    tris = peel_overhang(verts, tris, tree, _OVERHANG * t)
    verts, tris = major_components(verts, tris, points)
    verts, tris, _ = fill_holes(verts, tris, fill_radius)
    loops = len(boundary_loops(tris))
    verts, tris = _decimate(verts, tris, target, _euler(tris), boundary_loops=loops)
    tris = equalize_valence(verts, tris)
    return _refine_on_sample(verts, tris, points, refine, rng), tris
