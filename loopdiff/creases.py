"""Sharp features of a control mesh: crease and corner sharpness, and the rule of every vertex.

A :class:`SharpnessTags` holds one sharpness per edge and per vertex of one mesh level
(``0`` smooth, ``inf`` infinitely sharp, anything between semi-sharp), validated against a
:class:`~loopdiff.topology.MeshTopology`.  Boundary edges are infinitely sharp (OpenSubdiv's
``VTX_BOUNDARY_EDGE_ONLY``); with ``boundary="edge_and_corner"`` a boundary vertex with a single
face is also an infinitely sharp corner.  As in OpenSubdiv, a sharpness of 10 or more is infinite.

Which mask a vertex gets follows OpenSubdiv's Sdc rules (:class:`~loopdiff.rules.VertexRule`):
count its sharp edges (sharpness > 0) -- 0 smooth, 1 dart, 2 crease, 3+ corner -- and a sharp
vertex is a corner.  Each refinement step lowers every finite sharpness by 1 (Sdc's uniform
creasing); a vertex whose rule gets smoother in that step blends its parent and child masks
(:func:`vertex_transition_weights`).

Everything here is numpy and depends on faces and tags only, except :func:`tag_creases`, which
reads positions once to find feature lines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import TopologyError
from .rules import VertexRule
from .topology import MeshTopology

__all__ = [
    "BOUNDARY_OPTIONS",
    "SHARPNESS_INFINITE",
    "SharpnessTags",
    "classify_vertices",
    "edge_face_normals",
    "tag_creases",
    "vertex_transition_weights",
]

#: Sharpness at and above which a feature is infinitely sharp (OpenSubdiv's ``SHARPNESS_INFINITE``).
SHARPNESS_INFINITE = 10.0
#: Boundary interpolation options (OpenSubdiv's ``VTX_BOUNDARY_EDGE_ONLY`` / ``_EDGE_AND_CORNER``).
BOUNDARY_OPTIONS = ("edge_only", "edge_and_corner")


def _sharpness_values(values: object, count: int, what: str) -> np.ndarray:
    """``(count,)`` float64 sharpness from a scalar or a sequence; negative or NaN raise."""
    s = np.asarray(values, dtype=np.float64)
    if s.ndim == 0:
        s = np.full(count, float(s))
    if s.shape != (count,):
        raise ValueError(f"{what} sharpness must be a scalar or ({count},), got shape {s.shape}")
    bad = np.isnan(s) | (s < 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(
            f"{what} sharpness {i} is {s[i]}: sharpness must be >= 0 (inf for infinitely sharp)"
        )
    return np.where(s >= SHARPNESS_INFINITE, np.inf, s)


def _edge_ids(topo: MeshTopology, pairs: np.ndarray) -> np.ndarray:
    """Edge id of each vertex pair ``(K, 2)`` in ``topo.edges``, ``-1`` where it is no edge."""
    nv = topo.num_vertices
    lo, hi = pairs.min(axis=1), pairs.max(axis=1)
    keys = topo.edges[:, 0] * nv + topo.edges[:, 1]  # sorted: edges come from np.unique
    valid = (lo >= 0) & (hi < nv) & (lo != hi)
    want = np.where(valid, lo * nv + hi, -1)
    pos = np.minimum(np.searchsorted(keys, want), max(keys.size - 1, 0))
    found = valid & (keys.size > 0) & (keys[pos] == want)
    return np.where(found, pos, -1)


@dataclass(frozen=True, eq=False)
class SharpnessTags:
    """Sharpness of every edge and vertex of one mesh level.

    Attributes:
        topology: the mesh level these tags belong to.
        edge: ``(E,)`` float64 sharpness per edge of ``topology.edges``; boundary edges are
            ``inf``.
        vertex: ``(V,)`` float64 sharpness per vertex (tagged corners).
        boundary: ``"edge_only"`` or ``"edge_and_corner"``.
    """

    topology: MeshTopology
    edge: np.ndarray
    vertex: np.ndarray
    boundary: str = "edge_only"

    @classmethod
    def from_tags(
        cls,
        topology: MeshTopology,
        creases: tuple[object, object] | None = None,
        corners: tuple[object, object] | None = None,
        boundary: str = "edge_only",
    ) -> SharpnessTags:
        """Validate user tags against ``topology``.

        Args:
            topology: the control mesh (open meshes allowed).
            creases: ``(edges (K, 2) int, sharpness (K,) or scalar)``; edge direction is free.
            corners: ``(vertices (C,) int, sharpness (C,) or scalar)``.
            boundary: ``"edge_only"`` (default) or ``"edge_and_corner"``.

        Raises:
            TopologyError: a crease that is not an edge of the mesh, a corner that is not one of
                its vertices, or a feature tagged twice (each named by its index).
            ValueError: negative or NaN sharpness (named by its index), bad shapes.
        """
        if boundary not in BOUNDARY_OPTIONS:
            raise ValueError(f"boundary must be one of {BOUNDARY_OPTIONS}, got {boundary!r}")
        edge = np.zeros(topology.num_edges)
        vertex = np.zeros(topology.num_vertices)
        if creases is not None:
            raw = np.asarray(creases[0])
            if raw.size and (raw.ndim != 2 or raw.shape[1] != 2):
                raise ValueError(f"crease edges must be (K, 2), got shape {raw.shape}")
            pairs = _index_array(raw, "crease edges").reshape(-1, 2)
            ids = _edge_ids(topology, pairs)
            if (ids < 0).any():
                i = int(np.argmax(ids < 0))
                raise TopologyError(
                    f"crease {i} = ({int(pairs[i, 0])}, {int(pairs[i, 1])}) is not an edge of "
                    f"the mesh"
                )
            _reject_duplicates(ids, "crease", lambda e: f"edge {tuple(topology.edges[e])}")
            edge[ids] = _sharpness_values(creases[1], ids.size, "crease")
        if corners is not None:
            ids = _index_array(corners[0], "corner vertices").reshape(-1)
            bad = (ids < 0) | (ids >= topology.num_vertices)
            if bad.any():
                i = int(np.argmax(bad))
                raise TopologyError(
                    f"corner {i} = vertex {int(ids[i])} is not a vertex of the mesh "
                    f"(V = {topology.num_vertices})"
                )
            _reject_duplicates(ids, "corner", lambda v: f"vertex {v}")
            vertex[ids] = _sharpness_values(corners[1], ids.size, "corner")
        return cls.from_arrays(topology, edge, vertex, boundary)

    @classmethod
    def from_arrays(
        cls,
        topology: MeshTopology,
        edge: np.ndarray,
        vertex: np.ndarray,
        boundary: str = "edge_only",
    ) -> SharpnessTags:
        """Tags from per-edge and per-vertex sharpness, adding the boundary's own sharpness.

        The inputs are trusted (this is what each refinement step calls).
        """
        edge = np.where(edge >= SHARPNESS_INFINITE, np.inf, np.asarray(edge, dtype=np.float64))
        vertex = np.where(
            vertex >= SHARPNESS_INFINITE, np.inf, np.asarray(vertex, dtype=np.float64)
        )
        edge[topology.halfedge_edge[topology.twin < 0]] = np.inf
        if boundary == "edge_and_corner":
            # A boundary vertex with a single face has valence 2.
            vertex[topology.boundary_vertex & (topology.valence == 2)] = np.inf
        return cls(topology=topology, edge=edge, vertex=vertex, boundary=boundary)

    @property
    def has_features(self) -> bool:
        """True if any edge or vertex is sharp (a closed untagged mesh has none)."""
        return bool((self.edge > 0).any() or (self.vertex > 0).any())

    @property
    def semi_sharp(self) -> bool:
        """True if some feature is sharp but not infinitely (it decays with refinement)."""
        return bool(np.isfinite(self.edge[self.edge > 0]).any()) or bool(
            np.isfinite(self.vertex[self.vertex > 0]).any()
        )

    def child_sharpness(self) -> tuple[np.ndarray, np.ndarray]:
        """Sharpness one level down, on this level's edges and vertices: ``max(s − 1, 0)``.

        Both halves of an edge inherit this value (Sdc's uniform creasing; ``inf`` stays).
        """
        return np.maximum(self.edge - 1.0, 0.0), np.maximum(self.vertex - 1.0, 0.0)

    def classify(self) -> tuple[np.ndarray, np.ndarray]:
        """Rule of every vertex at this level; see :func:`classify_vertices`."""
        return classify_vertices(self.topology, self.edge, self.vertex)


def _index_array(values: object, what: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if arr.dtype.kind not in "iu" and not (
        arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr))
    ):
        raise ValueError(f"{what} must be integer vertex indices, got dtype {arr.dtype}")
    return arr.astype(np.int64)


def _reject_duplicates(ids: np.ndarray, what: str, name: object) -> None:
    order = np.argsort(ids, kind="stable")
    dup = np.flatnonzero(ids[order][1:] == ids[order][:-1])
    if dup.size:
        i, j = sorted((int(order[dup[0]]), int(order[dup[0] + 1])))
        raise TopologyError(f"{what}s {i} and {j} both tag {name(int(ids[i]))}")  # type: ignore[operator]


def classify_vertices(
    topology: MeshTopology, edge: np.ndarray, vertex: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """OpenSubdiv's rule for every vertex, given edge and vertex sharpness.

    Args:
        topology: the mesh level.
        edge: ``(E,)`` edge sharpness (boundary edges already ``inf``).
        vertex: ``(V,)`` vertex sharpness.

    Returns:
        ``(rule, crease_neighbours)``: ``(V,)`` int8 :class:`~loopdiff.rules.VertexRule` values
        and ``(V, 2)`` int64, the far ends of the two sharp edges of each ``CREASE`` vertex
        (``-1`` elsewhere), ordered so that a boundary vertex's are its first and last ring
        entries.
    """
    nv = topology.num_vertices
    sharp = np.flatnonzero(edge > 0)
    ends = topology.edges[sharp]
    count = np.bincount(ends.reshape(-1), minlength=nv)
    rule = np.full(nv, VertexRule.SMOOTH, dtype=np.int8)
    rule[count == 1] = VertexRule.DART
    rule[count == 2] = VertexRule.CREASE
    rule[(count >= 3) | (vertex > 0)] = VertexRule.CORNER

    # Far ends of the sharp edges of each crease vertex, grouped by vertex.
    centre = ends.reshape(-1)
    other = ends[:, ::-1].reshape(-1)
    keep = rule[centre] == VertexRule.CREASE
    centre, other = centre[keep], other[keep]
    order = np.argsort(centre, kind="stable")
    centre, other = centre[order], other[order]
    nbrs = np.full((nv, 2), -1, dtype=np.int64)
    nbrs[centre[0::2], 0] = other[0::2]
    nbrs[centre[1::2], 1] = other[1::2]
    # A boundary crease vertex lists its boundary neighbours in ring order (q_0 first), which
    # the sector masks of the evaluator rely on.
    bnd = np.flatnonzero(topology.boundary_vertex & (rule == VertexRule.CREASE))
    first = topology.ring[topology.ring_offsets[bnd]]
    last = topology.ring[topology.ring_offsets[bnd + 1] - 1]
    both_boundary = ((nbrs[bnd, 0] == first) & (nbrs[bnd, 1] == last)) | (
        (nbrs[bnd, 0] == last) & (nbrs[bnd, 1] == first)
    )
    nbrs[bnd[both_boundary], 0] = first[both_boundary]
    nbrs[bnd[both_boundary], 1] = last[both_boundary]
    return rule, nbrs


def vertex_transition_weights(
    topology: MeshTopology,
    parent: tuple[np.ndarray, np.ndarray],
    child: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """Weight of the parent mask for each vertex whose rule gets smoother in this step.

    OpenSubdiv's transition rule: the mean parent sharpness of the features around the vertex
    (its incident edges and the vertex itself) that are sharp in the parent and smooth in the
    child, clamped to 1.  Where nothing turns smooth the weight is 0 (the caller only uses it
    where the parent and child rules differ).

    Args:
        topology: the parent level.
        parent: ``(edge (E,), vertex (V,))`` sharpness before the step.
        child: the same after the step, on the parent's edges and vertices.

    Returns:
        ``(V,)`` float64 in ``[0, 1]``.
    """
    nv = topology.num_vertices
    pe, pv = parent
    ce, cv = child
    turning = (pe > 0) & (ce <= 0)
    ends = topology.edges[turning]
    weights = np.repeat(pe[turning], 2)
    total = np.bincount(ends.reshape(-1), weights=weights, minlength=nv).astype(np.float64)
    count = np.bincount(ends.reshape(-1), minlength=nv).astype(np.float64)
    corner = (pv > 0) & (cv <= 0)
    total += np.where(corner, pv, 0.0)
    count += corner
    mean = np.divide(total, count, out=np.zeros(nv), where=count > 0)
    return np.minimum(mean, 1.0)


def tag_creases(
    vertices: object, faces: object, angle_deg: float = 30.0
) -> tuple[np.ndarray, np.ndarray]:
    """Infinitely sharp creases on the edges whose dihedral angle exceeds ``angle_deg``.

    The dihedral angle of an interior edge is the angle between the normals of its two faces
    (0 for a flat edge).  Boundary edges are never returned (they are sharp anyway), nor are
    edges of zero-area faces (their angle is undefined).

    Args:
        vertices: ``(V, 3)`` positions (numpy array or tensor).
        faces: ``(F, 3)`` manifold, consistently oriented triangles (open meshes allowed).
        angle_deg: threshold in degrees.

    Returns:
        ``(edges, sharpness)``: ``(K, 2)`` int64 (sorted pairs, in edge order) and ``(K,)``
        ``inf``, ready to pass as ``creases=``.

    Examples:
        >>> import numpy as np
        >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
        >>> f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
        >>> edges, sharpness = tag_creases(v, f)
        >>> len(edges), bool(np.isinf(sharpness).all())
        (6, True)
    """
    edges, normal_a, normal_b = edge_face_normals(vertices, faces)
    cos = np.einsum("ij,ij->i", normal_a, normal_b)
    with np.errstate(invalid="ignore"):
        sharp = edges[cos < np.cos(np.deg2rad(angle_deg))]
    # Edge ids are in sorted (lo, hi) order (MeshTopology), so this is edge order.
    sharp = sharp[np.lexsort((sharp[:, 1], sharp[:, 0]))]
    return sharp, np.full(len(sharp), np.inf)


def edge_face_normals(vertices: object, faces: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The interior edges and the unit normals of the face on either side.

    Args:
        vertices: ``(V, 3)`` positions (numpy array or tensor).
        faces: ``(F, 3)`` manifold, consistently oriented triangles (open meshes allowed).

    Returns:
        ``(edges, normal_a, normal_b)``: ``(E, 2)`` int64 sorted pairs (boundary edges left
        out), in the order of their first half-edge, and ``(E, 3)`` each; NaN rows for
        zero-area faces, whose normal is undefined.
    """
    if hasattr(vertices, "detach"):
        vertices = vertices.detach().cpu().numpy()  # type: ignore[attr-defined]
    x = np.asarray(vertices, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3), got {x.shape}")
    topo = MeshTopology.from_faces(faces, x.shape[0], allow_boundary=True)
    f = topo.faces
    n = np.cross(x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]])
    length = np.linalg.norm(n, axis=1)
    n = np.divide(n, length[:, None], out=np.full_like(n, np.nan), where=length[:, None] > 0)
    h = np.flatnonzero(topo.twin >= 0)
    h = h[h < topo.twin[h]]
    return topo.edges[topo.halfedge_edge[h]].copy(), n[h // 3], n[topo.twin[h] // 3]
