"""One step of Loop refinement with boundaries, sharp creases and corners; limit stencils.

The refined topology and vertex numbering are those of :mod:`loopdiff.refine` (even vertices
keep their ids, the odd vertex of edge ``e`` is ``V + e``, face ``f`` becomes ``4f .. 4f+3``);
only the rows of the subdivision matrix differ, and the step also carries the sharpness tags to
the next level.  The closed, untagged path (:func:`loopdiff.refine.refine`) stays separate: it is
what the per-valence eigenstructure and the smooth evaluator use, and it needs no tags.

Rows (weights from :mod:`loopdiff.rules`, rule choice from :mod:`loopdiff.creases`):

* odd vertex of edge ``e`` of sharpness ``s``: ``w · midpoint + (1 − w) · (3/8, 3/8, 1/8, 1/8)``
  with ``w = min(s, 1)`` (boundary edges: ``s = inf``, the midpoint);
* even vertex: the mask of its rule at this level (smooth/dart: Loop's β; crease:
  ``3/4, 1/8, 1/8``; corner: itself), blended with the mask of its rule one level down when
  that rule is smoother (OpenSubdiv's transition rule,
  :func:`~loopdiff.creases.vertex_transition_weights`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from . import rules
from .creases import SharpnessTags, vertex_transition_weights
from .refine import Refinement, refine_faces, ring_masks
from .rules import VertexRule
from .topology import MeshTopology

__all__ = ["SharpRefinement", "dart_limit_weights", "limit_stencils", "refine_sharp"]

_COO = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True, eq=False)
class SharpRefinement(Refinement):
    """A :class:`~loopdiff.refine.Refinement` (all rows valid) plus the child level.

    Attributes:
        fine: topology of the refined mesh (open meshes allowed).
        tags: :class:`~loopdiff.creases.SharpnessTags` of the refined mesh (child sharpness
            ``max(s − 1, 0)`` on both halves of every coarse edge, 0 on new interior edges).
    """

    fine: MeshTopology
    tags: SharpnessTags


def _even_masks(
    topo: MeshTopology, rule: np.ndarray, nbrs: np.ndarray, select: np.ndarray, scale: np.ndarray
) -> _COO:
    """Even masks of the vertices ``select`` for the given rules, each scaled by ``scale[v]``."""
    used = select & (topo.valence > 0)
    smooth = used & (rule <= VertexRule.DART)
    r0, c0, w0 = ring_masks(topo, smooth, rules.even_weights)
    keep = topo.valence[r0] > 0  # ring_masks also emits identity rows for unused vertices
    r0, c0, w0 = r0[keep], c0[keep], w0[keep]
    crease = np.flatnonzero(used & (rule == VertexRule.CREASE))
    centre, nbr = rules.crease_even_weights()
    corner = np.flatnonzero(used & (rule == VertexRule.CORNER))
    rows = np.concatenate([r0, crease, crease, crease, corner])
    cols = np.concatenate([c0, crease, nbrs[crease, 0], nbrs[crease, 1], corner])
    vals = np.concatenate(
        [
            w0,
            np.full(crease.size, centre),
            np.full(2 * crease.size, nbr),
            np.ones(corner.size),
        ]
    )
    return rows, cols, vals * scale[rows]


def refine_sharp(tags: SharpnessTags) -> SharpRefinement:
    """Refine the mesh of ``tags`` once with Loop's rules for boundaries, creases and corners.

    Args:
        tags: sharpness of the coarse level (its ``topology`` may have boundaries).

    Returns:
        The refinement; ``matrix`` is ``(V + E, V)`` and every row is valid.
    """
    topo = tags.topology
    nv, ne = topo.num_vertices, topo.num_edges
    faces = refine_faces(topo)

    # Odd vertices.  Every half-edge gives the smooth far weight to the vertex opposite it.
    w = rules.transition_weight(tags.edge)
    smooth_near = (1.0 - w) * rules.ODD_NEAR + w * rules.CREASE_ODD
    odd = nv + np.arange(ne)
    h = np.arange(3 * topo.num_faces)
    far_h = topo.halfedge_edge[h]
    far = (1.0 - w[far_h]) * rules.ODD_FAR
    rows = [odd, odd, nv + far_h]
    cols = [topo.edges[:, 0], topo.edges[:, 1], topo.dest(topo.next(h))]
    vals = [smooth_near, smooth_near, far]

    # Even vertices: the rule at this level, blended with the child's where that is smoother.
    child_edge, child_vertex = tags.child_sharpness()
    rule_p, nbrs_p = tags.classify()
    rule_c, nbrs_c = SharpnessTags(topo, child_edge, child_vertex, tags.boundary).classify()
    blend = (rule_c != rule_p) & (rule_p > VertexRule.DART)
    weight = vertex_transition_weights(topo, (tags.edge, tags.vertex), (child_edge, child_vertex))
    scale_p = np.where(blend, weight, 1.0)
    for r, c, v in (
        _even_masks(topo, rule_p, nbrs_p, np.ones(nv, dtype=bool), scale_p),
        _even_masks(topo, rule_c, nbrs_c, blend, 1.0 - scale_p),
    ):
        rows.append(r)
        cols.append(c)
        vals.append(v)
    unused = np.flatnonzero(topo.valence == 0)
    rows.append(unused)
    cols.append(unused)
    vals.append(np.ones(unused.size))

    n_fine = nv + ne
    matrix = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_fine, nv)
    )
    matrix.eliminate_zeros()

    fine = MeshTopology.from_faces(faces, n_fine, allow_boundary=True)
    edge = np.zeros(fine.num_edges)
    keys = fine.edges[:, 0] * n_fine + fine.edges[:, 1]  # sorted (np.unique order)
    for end in (0, 1):  # child edges (a, V + e) and (b, V + e); V + e exceeds both ends
        edge[np.searchsorted(keys, topo.edges[:, end] * n_fine + odd)] = child_edge
    vertex = np.zeros(n_fine)
    vertex[:nv] = child_vertex
    child = SharpnessTags.from_arrays(fine, edge, vertex, tags.boundary)
    valid = np.ones(n_fine, dtype=bool)
    return SharpRefinement(topo, faces, matrix, valid, fine=fine, tags=child)


def limit_stencils(tags: SharpnessTags) -> sp.csr_matrix:
    """``(V, V)`` exact limit positions of the vertices of a level without semi-sharp features.

    Smooth vertices: Loop's limit mask; crease (and boundary) vertices: ``(q_0 + 4p + q_k)/6``
    of their crease neighbours; corners: themselves; vertices used by no face: themselves.

    A dart uses its own exact mask, not the smooth one (the midpoint rule on its sharp edge
    changes the eigenvector of eigenvalue 1): see :func:`dart_limit_weights`.

    Raises:
        ValueError: a feature is semi-sharp (finite positive sharpness) at this level; refine
            until it has decayed (``ceil(max sharpness)`` levels) first.
    """
    topo = tags.topology
    if tags.semi_sharp:
        raise ValueError(
            "limit stencils need every feature smooth or infinitely sharp; this level still "
            "has semi-sharp edges or vertices (refine further first)"
        )
    nv = topo.num_vertices
    rule, nbrs = tags.classify()
    used = topo.valence > 0
    r0, c0, w0 = ring_masks(topo, used & (rule == VertexRule.SMOOTH), rules.limit_weights)
    crease = np.flatnonzero(used & (rule == VertexRule.CREASE))
    centre, nbr = rules.crease_limit_weights()
    corner = np.flatnonzero(used & (rule == VertexRule.CORNER))
    rows = [r0, crease, crease, crease, corner]
    cols = [c0, crease, nbrs[crease, 0], nbrs[crease, 1], corner]
    vals = [w0, np.full(crease.size, centre), np.full(2 * crease.size, nbr), np.ones(corner.size)]
    dart = np.flatnonzero(used & (rule == VertexRule.DART))
    if dart.size:
        sharp_h = tags.edge[topo.halfedge_edge] > 0
        for v in dart:  # darts are rare: one small eigenproblem per valence, cached
            ring = topo.one_ring(int(v))
            n = ring.size
            out_h = topo.ring_halfedge[topo.ring_offsets[v] : topo.ring_offsets[v + 1]]
            s = int(np.flatnonzero(sharp_h[out_h])[0])
            centre_w, ring_w = dart_limit_weights(n)
            rows += [np.array([v]), np.full(n, v)]
            cols += [np.array([v]), np.roll(ring, -s)]
            vals += [np.array([centre_w]), ring_w]
    return sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nv, nv)
    )


_DART_CACHE: dict[int, tuple[float, np.ndarray]] = {}


def dart_limit_weights(n: int) -> tuple[float, np.ndarray]:
    """Exact limit mask of an interior dart of valence ``n``, sharp edge towards ``p_0``.

    The one-ring of a dart subdivides by itself: the centre with Loop's β, the odd vertex of the
    sharp edge as a midpoint, the others with ``3/8, 1/8``.  The limit position is the left
    eigenvector of that ``(n+1) × (n+1)`` matrix for eigenvalue 1, normalized to sum 1.

    Returns:
        ``(centre, ring)``: weight of the dart and ``(n,)`` weights of ``p_0 .. p_{n-1}``.
    """
    if n not in _DART_CACHE:
        m = np.zeros((n + 1, n + 1))
        c, b = rules.even_weights(n)
        m[0, 0], m[0, 1:] = c, b
        for i in range(n):
            m[1 + i, 0] = m[1 + i, 1 + i] = rules.ODD_NEAR
            m[1 + i, 1 + (i - 1) % n] += rules.ODD_FAR
            m[1 + i, 1 + (i + 1) % n] += rules.ODD_FAR
        m[1, :] = 0.0
        m[1, 0] = m[1, 1] = rules.CREASE_ODD
        vals, vecs = np.linalg.eig(m.T)
        left = np.real(vecs[:, int(np.argmin(np.abs(vals - 1.0)))])
        left /= left.sum()
        _DART_CACHE[n] = (float(left[0]), left[1:].copy())
    centre, ring = _DART_CACHE[n]
    return centre, ring.copy()
