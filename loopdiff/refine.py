"""One step of Loop refinement: the refined topology and the subdivision matrix.

Vertex numbering of the refined mesh: even vertices keep their ids ``0 .. V-1``; the odd vertex
of undirected edge ``e`` gets id ``V + e``.  Face ``f = (c0, c1, c2)`` with edge midpoints
``m01, m12, m20`` becomes four faces, in this order:

====  =================  ========================================
 j     sub-face           its (s, t) in terms of the parent (u, v)
====  =================  ========================================
 0     (c0, m01, m20)     (2u, 2v)
 1     (m01, c1, m12)     (2u - 1, 2v)
 2     (m20, m12, c2)     (2u, 2v - 1)
 3     (m12, m20, m01)    (1 - 2u, 1 - 2v)
====  =================  ========================================

so refined face ``4 f + j`` is sub-face ``j`` of face ``f``.  The rules come from
:mod:`loopdiff.rules`; rows of the subdivision matrix for boundary elements are marked invalid
(boundaries, creases and corners are refined by :mod:`loopdiff.refine_sharp`), which is also
what the local templates of :mod:`loopdiff.eigen` rely on: there only interior rows are ever
used.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from . import rules
from .topology import MeshTopology

__all__ = ["SUBFACE_MAPS", "Refinement", "refine", "refine_faces", "ring_masks"]

#: Affine maps from a parent face's (u, v) to sub-face j's local (s, t): ``st = M @ uv + c``.
SUBFACE_MAPS: tuple[
    tuple[tuple[tuple[float, float], tuple[float, float]], tuple[float, float]], ...
] = (
    (((2.0, 0.0), (0.0, 2.0)), (0.0, 0.0)),
    (((2.0, 0.0), (0.0, 2.0)), (-1.0, 0.0)),
    (((2.0, 0.0), (0.0, 2.0)), (0.0, -1.0)),
    (((-2.0, 0.0), (0.0, -2.0)), (1.0, 1.0)),
)


@dataclass(frozen=True, eq=False)
class Refinement:
    """Result of one refinement step.

    Attributes:
        coarse: topology of the coarse mesh.
        faces: ``(4F, 3)`` refined faces (see the module docstring for the order).
        matrix: ``(V + E, V)`` scipy CSR subdivision matrix: ``fine = matrix @ coarse``.
        valid: ``(V + E,)`` bool, False for rows whose rule needs a boundary treatment that this
            step did not apply (their rows are zero).
    """

    coarse: MeshTopology
    faces: np.ndarray
    matrix: sp.csr_matrix
    valid: np.ndarray

    @property
    def num_vertices(self) -> int:
        return int(self.matrix.shape[0])


def ring_masks(
    topo: MeshTopology, select: np.ndarray, weights: Callable[[int], tuple[float, float]]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """COO entries of masks ``centre · p + neighbour · Σ ring`` for the vertices ``select``.

    ``weights(n)`` gives ``(centre, neighbour)`` for valence ``n`` (e.g. Loop's even rule or
    its limit mask); vertices used by no face get an identity row.

    Returns:
        ``(rows, cols, vals)`` over vertex ids.
    """
    rows = [np.flatnonzero(topo.valence == 0)]
    cols = [rows[0]]
    vals = [np.ones(rows[0].size)]
    for n in np.unique(topo.valence[select & (topo.valence > 0)]):
        vs = np.flatnonzero(select & (topo.valence == n))
        centre, nbr = weights(int(n))
        ring = topo.ring[topo.ring_offsets[vs][:, None] + np.arange(n)[None, :]]
        rows += [vs, np.repeat(vs, n)]
        cols += [vs, ring.reshape(-1)]
        vals += [np.full(vs.size, centre), np.full(vs.size * n, nbr)]
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


def refine_faces(topo: MeshTopology) -> np.ndarray:
    """``(4F, 3)`` faces of the refined mesh, in the order of the module docstring."""
    f = topo.faces
    nv, nf = topo.num_vertices, topo.num_faces
    he = topo.halfedge_edge.reshape(nf, 3) + nv  # odd vertex id on edge (c_i, c_{i+1})
    m01, m12, m20 = he[:, 0], he[:, 1], he[:, 2]
    c0, c1, c2 = f[:, 0], f[:, 1], f[:, 2]
    return np.stack(
        [
            np.stack([c0, m01, m20], 1),
            np.stack([m01, c1, m12], 1),
            np.stack([m20, m12, c2], 1),
            np.stack([m12, m20, m01], 1),
        ],
        axis=1,
    ).reshape(-1, 3)


def refine(topo: MeshTopology) -> Refinement:
    """Refine ``topo`` once with Loop's rules (interior rules only).

    Boundaries, creases and corners: :func:`loopdiff.refine_sharp.refine_sharp`.
    """
    nv = topo.num_vertices
    faces = refine_faces(topo)

    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    vals: list[np.ndarray] = []

    # Even vertices: (1 - n beta) p + beta * sum of the ring, for interior vertices; vertices
    # used by no face are carried along unchanged.
    interior_v = (topo.valence > 0) & ~topo.boundary_vertex
    unused = np.flatnonzero(topo.valence == 0)
    r, c, w = ring_masks(topo, interior_v, rules.even_weights)
    rows.append(r)
    cols.append(c)
    vals.append(w)

    # Odd vertices: 3/8 on the edge's endpoints, 1/8 on the two opposite vertices.
    h = np.flatnonzero(topo.twin >= 0)
    h = h[h < topo.twin[h]]  # one half-edge per interior edge
    t = topo.twin[h]
    e = topo.halfedge_edge[h] + nv
    opposite_h = topo.dest(topo.next(h))
    opposite_t = topo.dest(topo.next(t))
    rows += [e, e, e, e]
    cols += [topo.origin(h), topo.dest(h), opposite_h, opposite_t]
    vals += [np.full(e.size, rules.ODD_NEAR)] * 2 + [np.full(e.size, rules.ODD_FAR)] * 2

    n_fine = nv + topo.num_edges
    matrix = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_fine, nv)
    )
    valid = np.zeros(n_fine, dtype=bool)
    valid[np.flatnonzero(interior_v)] = True
    valid[unused] = True
    valid[e] = True
    return Refinement(coarse=topo, faces=faces, matrix=matrix, valid=valid)
