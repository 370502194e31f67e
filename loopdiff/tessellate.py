"""Uniform tessellation of the limit surface: ``4**level`` triangles per control face.

Sample points are the dyadic parameters ``(i, j) / 2**level`` of every face.  Points on a corner
or an edge are shared between the faces that meet there (one id per control vertex, ``2**level
- 1`` per undirected edge, the rest per face), so the mesh is watertight by construction — and
since the evaluator is exact and continuous, shared points would agree anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .topology import MeshTopology

__all__ = ["TessellationGrid", "face_centroids", "local_grid", "tessellation_grid"]


@dataclass(frozen=True, eq=False)
class TessellationGrid:
    """Topology-only part of a tessellation.

    Attributes:
        face: ``(P,)`` face used to evaluate each sample point.
        uv: ``(P, 2)`` float64 parameters of each sample point in that face.
        triangles: ``(4**level F, 3)`` indices into the sample points, counter-clockwise; the
            triangles of control face ``f`` are rows ``f * 4**level ...``.
        vertex_point: ``(V,)`` sample point of each control vertex's limit point (-1 if unused).
    """

    face: np.ndarray
    uv: np.ndarray
    triangles: np.ndarray
    vertex_point: np.ndarray


def local_grid(level: int) -> tuple[np.ndarray, np.ndarray]:
    """The sample grid of one face: ``(ij, triangles)``.

    ``ij`` ``(n, 2)`` are the integer points ``(i, j)``, ``i + j <= 2**level`` (``uv = ij /
    2**level``, ``i`` along u), ``triangles`` ``(4**level, 3)`` index them counter-clockwise,
    upward triangle ``(i, j), (i+1, j), (i, j+1)`` then downward one per grid cell.
    """
    den = 1 << level
    ii, jj = np.meshgrid(np.arange(den + 1), np.arange(den + 1), indexing="ij")
    keep = ii + jj <= den
    index = -np.ones((den + 1, den + 1), dtype=np.int64)
    index[ii[keep], jj[keep]] = np.arange(int(keep.sum()))
    tris = []
    for i in range(den):
        for j in range(den - i):
            tris.append((index[i, j], index[i + 1, j], index[i, j + 1]))
            if i + j + 1 < den:
                tris.append((index[i + 1, j], index[i + 1, j + 1], index[i, j + 1]))
    return np.stack([ii[keep], jj[keep]], axis=1), np.array(tris, dtype=np.int64)


def face_centroids(level: int) -> np.ndarray:
    """``(4**level, 2)`` parameters of the centroids of :func:`local_grid`'s triangles."""
    ij, tris = local_grid(level)
    return ij[tris].mean(axis=1) / (1 << level)


def tessellation_grid(topo: MeshTopology, level: int) -> TessellationGrid:
    """Sample points and triangles of the ``level`` tessellation (``level >= 0``)."""
    if level < 0:
        raise ValueError(f"level must be >= 0, got {level}")
    den = 1 << level
    faces = topo.faces
    nf, nv, ne = topo.num_faces, topo.num_vertices, topo.num_edges
    ij, tris_arr = local_grid(level)
    ii, jj = ij[:, 0], ij[:, 1]
    n_local = ii.size
    interior = (ii > 0) & (jj > 0) & (ii + jj < den)
    n_int = int(interior.sum())
    int_rank = np.cumsum(interior) - 1

    # Global id of each (face, local point).
    ids = np.empty((nf, n_local), dtype=np.int64)
    base_e, base_f = nv, nv + ne * max(den - 1, 0)
    for corner, mask in ((0, (ii == 0) & (jj == 0)), (1, ii == den), (2, jj == den)):
        ids[:, mask] = faces[:, corner][:, None]
    he = topo.halfedge_edge.reshape(nf, 3)
    # Edge points: half-edge 0 runs c0 -> c1 (param i), 1 runs c1 -> c2 (param j), 2 runs
    # c2 -> c0 (param den - j).
    edge_sets = (
        (0, (jj == 0) & (ii > 0) & (ii < den), ii),
        (1, (ii + jj == den) & (ii > 0) & (jj > 0), jj),
        (2, (ii == 0) & (jj > 0) & (jj < den), den - jj),
    )
    for k, mask, param in edge_sets:
        if not mask.any():
            continue
        a, b = faces[:, k], faces[:, (k + 1) % 3]
        t = param[mask][None, :]
        along = np.where((a < b)[:, None], t, den - t)  # measured from the smaller vertex id
        ids[:, mask] = base_e + he[:, k][:, None] * (den - 1) + along - 1
    ids[:, interior] = base_f + np.arange(nf)[:, None] * n_int + int_rank[interior][None, :]

    # One representative (face, uv) per global id.
    total = base_f + nf * n_int
    rep_face = np.full(total, -1, dtype=np.int64)
    rep_local = np.zeros(total, dtype=np.int64)
    rep_face[ids.reshape(-1)] = np.repeat(np.arange(nf), n_local)
    rep_local[ids.reshape(-1)] = np.tile(np.arange(n_local), nf)
    used = rep_face >= 0
    remap = np.full(total, -1, dtype=np.int64)
    remap[used] = np.arange(int(used.sum()))
    face = rep_face[used]
    uv = np.stack([ii[rep_local[used]], jj[rep_local[used]]], axis=1) / den

    triangles = remap[ids[:, tris_arr]].reshape(-1, 3)
    vertex_point = np.full(nv, -1, dtype=np.int64)
    vertex_point[used[:nv]] = remap[:nv][used[:nv]]
    return TessellationGrid(face=face, uv=uv, triangles=triangles, vertex_point=vertex_point)
