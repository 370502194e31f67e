"""Mesh topology from faces alone: validation, half-edges, valences and ordered one-rings.

Half-edge ``h = 3 f + i`` runs from ``faces[f, i]`` to ``faces[f, (i + 1) % 3]`` inside face ``f``.
Faces are counter-clockwise seen from outside, so the next outgoing half-edge counter-clockwise
around the origin of ``h`` is ``twin(prev(h))``; following it lists a vertex's one-ring in
counter-clockwise order.

Everything here is numpy and depends on the faces only; positions never enter.  Each check raises
:class:`~loopdiff.errors.TopologyError` naming the first offending face, edge or vertex.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .errors import TopologyError, UnsupportedTopologyError

__all__ = ["MeshTopology", "as_faces"]


def _first_bad_face(faces: object) -> tuple[int, object] | None:
    """First face of a nested sequence that is not three integers (for error messages)."""
    try:
        for f, face in enumerate(faces):  # type: ignore[arg-type,var-annotated]
            items = list(face)
            if len(items) != 3 or not all(
                (isinstance(i, (int, np.integer)) and not isinstance(i, bool))
                or (isinstance(i, (float, np.floating)) and float(i).is_integer())
                for i in items
            ):
                return f, face
    except TypeError:
        return None
    return None


def as_faces(faces: object, num_vertices: int | None = None) -> np.ndarray:
    """Check and convert face indices to an ``(F, 3)`` int64 array.

    Accepts integer arrays, nested sequences, torch tensors, and float arrays whose values are
    exact integers.  Raises :class:`TopologyError` for anything else (naming the face).
    """
    if hasattr(faces, "detach"):  # torch tensor, without importing torch here
        faces = faces.detach().cpu().numpy()  # type: ignore[attr-defined]
    try:
        arr = np.asarray(faces)
    except ValueError:  # ragged nested lists
        bad = _first_bad_face(faces)
        where = f": face {bad[0]} is {bad[1]!r}" if bad else ""
        raise TopologyError(f"faces must be an (F, 3) array of vertex indices{where}") from None
    if arr.dtype == object:
        bad = _first_bad_face(faces)
        where = f"face {bad[0]} is {bad[1]!r}" if bad else "got a ragged sequence"
        raise TopologyError(f"faces must be an (F, 3) array of integer vertex indices: {where}")
    if arr.size == 0:
        raise TopologyError("faces is empty: a surface needs at least one face")
    if arr.ndim != 2:
        raise TopologyError(f"faces must be a 2-d (F, 3) array, got shape {arr.shape}")
    if arr.shape[1] != 3:
        raise TopologyError(
            f"faces must be triangles (F, 3); got {arr.shape[1]} vertices per face "
            f"(Loop subdivision is defined on triangle meshes only)"
        )
    if arr.dtype.kind == "b" or arr.dtype.kind not in "iuf":
        bad = _first_bad_face(faces)
        f, face = bad if bad else (0, arr[0].tolist())
        raise TopologyError(
            f"face indices must be integers, got dtype {arr.dtype}: face {f} is {face!r}"
        )
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr) | (arr != np.round(arr))
        if bad.any():
            f = int(np.argwhere(bad)[0, 0])
            raise TopologyError(f"face {f} has a non-integer vertex index: {arr[f].tolist()}")
    if arr.dtype.kind in "f" or arr.dtype == np.uint64:
        # Check the range before the cast to int64, which would wrap huge values around.
        huge = arr > 2**62
        if huge.any():
            f = int(np.argwhere(huge)[0, 0])
            raise TopologyError(f"face {f} = {arr[f].tolist()} has an out-of-range vertex index")
    arr = arr.astype(np.int64)
    if (arr < 0).any():
        f = int(np.argwhere(arr < 0)[0, 0])
        raise TopologyError(f"face {f} has a negative vertex index: {arr[f].tolist()}")
    if num_vertices is not None and (arr >= num_vertices).any():
        f = int(np.argwhere(arr >= num_vertices)[0, 0])
        raise TopologyError(
            f"face {f} = {arr[f].tolist()} indexes a vertex >= num_vertices = {num_vertices}"
        )
    rep = (arr[:, 0] == arr[:, 1]) | (arr[:, 1] == arr[:, 2]) | (arr[:, 2] == arr[:, 0])
    if rep.any():
        f = int(np.argmax(rep))
        raise TopologyError(f"face {f} = {arr[f].tolist()} is degenerate: it repeats a vertex")
    return arr


@dataclass(frozen=True, eq=False)
class MeshTopology:
    """Validated connectivity of a manifold, consistently oriented triangle mesh.

    Attributes:
        faces: ``(F, 3)`` int64 vertex indices, counter-clockwise.
        num_vertices: ``V``; vertices not used by any face are allowed (valence 0).
        twin: ``(3F,)`` opposite half-edge, ``-1`` on a boundary edge.
        edges: ``(E, 2)`` undirected edges, ``edges[e, 0] < edges[e, 1]``.
        halfedge_edge: ``(3F,)`` undirected edge id of each half-edge.
        valence: ``(V,)`` number of one-ring neighbours.
        ring_offsets: ``(V + 1,)`` CSR offsets into ``ring``.
        ring: one-ring neighbours of every vertex, counter-clockwise.  For a boundary vertex the
            ring starts and ends on its two boundary neighbours.
        ring_halfedge: outgoing half-edge towards each ``ring`` entry (``-1`` for the last entry
            of a boundary vertex, which is reached through an incoming boundary half-edge).
        halfedge_ring_position: ``(3F,)`` position of each half-edge's destination in the ring of
            its origin.
        boundary_vertex: ``(V,)`` bool.
    """

    faces: np.ndarray
    num_vertices: int
    twin: np.ndarray
    edges: np.ndarray
    halfedge_edge: np.ndarray
    valence: np.ndarray
    ring_offsets: np.ndarray
    ring: np.ndarray
    ring_halfedge: np.ndarray
    halfedge_ring_position: np.ndarray
    boundary_vertex: np.ndarray

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_faces(
        cls,
        faces: object,
        num_vertices: int | None = None,
        *,
        allow_boundary: bool = False,
        min_valence: int = 3,
    ) -> MeshTopology:
        """Validate ``faces`` and build the half-edge structure.

        Args:
            faces: ``(F, 3)`` vertex indices.
            num_vertices: number of control vertices ``V``; default ``faces.max() + 1``.
            allow_boundary: if False (closed meshes only), boundary edges raise
                :class:`UnsupportedTopologyError`.
            min_valence: interior vertices of lower valence are rejected.

        Raises:
            TopologyError: bad indices, degenerate faces, non-manifold edges or vertices,
                inconsistent orientation, valence below ``min_valence``.
        """
        f = as_faces(faces, num_vertices)
        nv = int(f.max()) + 1 if num_vertices is None else int(num_vertices)
        nf = f.shape[0]
        origin = f.reshape(-1)
        dest = np.roll(f, -1, axis=1).reshape(-1)

        lo = np.minimum(origin, dest)
        hi = np.maximum(origin, dest)
        ukey = lo * nv + hi
        edge_keys, halfedge_edge, counts = np.unique(ukey, return_inverse=True, return_counts=True)
        if (counts > 2).any():
            e = int(np.argmax(counts > 2))
            hs = np.flatnonzero(halfedge_edge == e)
            a, b = int(lo[hs[0]]), int(hi[hs[0]])
            raise TopologyError(
                f"non-manifold edge ({a}, {b}): shared by {counts[e]} faces "
                f"{sorted((hs // 3).tolist())}"
            )
        # Pair the two half-edges of each interior edge.
        order = np.argsort(halfedge_edge, kind="stable")
        sorted_edge = halfedge_edge[order]
        twin = np.full(3 * nf, -1, dtype=np.int64)
        pair = np.flatnonzero(sorted_edge[1:] == sorted_edge[:-1])
        h0, h1 = order[pair], order[pair + 1]
        same_dir = origin[h0] == origin[h1]
        if same_dir.any():
            k = int(np.argmax(same_dir))
            a, b = int(origin[h0[k]]), int(dest[h0[k]])
            raise TopologyError(
                f"inconsistent orientation: faces {int(h0[k] // 3)} and {int(h1[k] // 3)} both "
                f"traverse edge {a} -> {b} in the same direction (flip one of them; a "
                f"non-orientable mesh cannot be fixed this way)"
            )
        twin[h0], twin[h1] = h1, h0
        edges = np.stack([edge_keys // nv, edge_keys % nv], axis=1)

        # Fans: half-edges linked by the rotation h -> twin(prev(h)) around their origin.
        hid = np.arange(3 * nf)
        prev = hid - hid % 3 + (hid + 2) % 3
        rot = twin[prev]  # -1 where prev(h) is a boundary half-edge: the fan ends there
        has = rot >= 0
        graph = coo_matrix((np.ones(int(has.sum())), (hid[has], rot[has])), shape=(3 * nf, 3 * nf))
        _, fan = connected_components(graph, directed=True, connection="weak")
        fan_vertex = np.zeros(fan.max() + 1, dtype=np.int64)
        fan_vertex[fan] = origin
        fans_per_vertex = np.bincount(fan_vertex, minlength=nv)
        if (fans_per_vertex > 1).any():
            v = int(np.argmax(fans_per_vertex > 1))
            raise TopologyError(
                f"non-manifold vertex {v}: its faces form {fans_per_vertex[v]} separate fans "
                f"(a bow-tie); split the vertex into one copy per fan"
            )

        boundary_h = np.flatnonzero(twin < 0)
        if boundary_h.size and not allow_boundary:
            h = int(boundary_h[0])
            raise UnsupportedTopologyError(
                f"the mesh has {boundary_h.size} boundary edges (e.g. edge "
                f"({int(origin[h])}, {int(dest[h])}) of face {h // 3}) and this topology was "
                f"asked for a closed mesh (allow_boundary=True accepts open ones)"
            )

        # Order each fan.  A fan starts at an outgoing boundary half-edge (it has no
        # predecessor) or, when closed, at its smallest half-edge.
        is_pred = np.zeros(3 * nf, dtype=bool)
        is_pred[rot[has]] = True
        start = np.full(nv, -1, dtype=np.int64)
        closed_start = np.full(nv, np.iinfo(np.int64).max, dtype=np.int64)
        np.minimum.at(closed_start, origin, hid)
        used = closed_start != np.iinfo(np.int64).max
        start[used] = closed_start[used]
        open_start = hid[~is_pred]
        start[origin[open_start]] = open_start
        boundary_vertex = np.zeros(nv, dtype=bool)
        boundary_vertex[origin[open_start]] = True

        outgoing = np.bincount(origin, minlength=nv)
        valence = outgoing + boundary_vertex  # a boundary fan of k faces has k + 1 neighbours
        ring_offsets = np.zeros(nv + 1, dtype=np.int64)
        np.cumsum(valence, out=ring_offsets[1:])
        ring = np.empty(ring_offsets[-1], dtype=np.int64)
        ring_halfedge = np.full(ring_offsets[-1], -1, dtype=np.int64)
        halfedge_ring_position = np.empty(3 * nf, dtype=np.int64)
        cur = start.copy()
        verts = np.flatnonzero(used)
        cur = cur[verts]
        for j in range(int(outgoing.max())):
            live = outgoing[verts] > j
            verts, cur = verts[live], cur[live]
            slot = ring_offsets[verts] + j
            ring[slot] = dest[cur]
            ring_halfedge[slot] = cur
            halfedge_ring_position[cur] = j
            last = cur
            cur = rot[cur]
            # A boundary fan ends: its last neighbour is the origin of the incoming boundary
            # half-edge prev(last).
            ends = cur < 0
            if ends.any():
                ring[ring_offsets[verts[ends]] + j + 1] = origin[prev[last[ends]]]
        bad = (valence < min_valence) & (valence > 0) & ~boundary_vertex
        if bad.any():
            v = int(np.argmax(bad))
            raise TopologyError(
                f"vertex {v} has valence {valence[v]}; Loop evaluation needs interior vertices "
                f"of valence >= {min_valence}"
            )
        return cls(
            faces=f,
            num_vertices=nv,
            twin=twin,
            edges=edges,
            halfedge_edge=halfedge_edge,
            valence=valence,
            ring_offsets=ring_offsets,
            ring=ring,
            ring_halfedge=ring_halfedge,
            halfedge_ring_position=halfedge_ring_position,
            boundary_vertex=boundary_vertex,
        )

    # ------------------------------------------------------------------ queries
    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def num_edges(self) -> int:
        return int(self.edges.shape[0])

    def origin(self, h: np.ndarray) -> np.ndarray:
        """Origin vertex of half-edges ``h``."""
        return self.faces.reshape(-1)[h]

    def dest(self, h: np.ndarray) -> np.ndarray:
        """Destination vertex of half-edges ``h``."""
        return self.faces.reshape(-1)[h - h % 3 + (h + 1) % 3]

    @staticmethod
    def next(h: np.ndarray) -> np.ndarray:
        return h - h % 3 + (h + 1) % 3

    @staticmethod
    def prev(h: np.ndarray) -> np.ndarray:
        return h - h % 3 + (h + 2) % 3

    def one_ring(self, v: int) -> np.ndarray:
        """Counter-clockwise one-ring of vertex ``v``."""
        return self.ring[self.ring_offsets[v] : self.ring_offsets[v + 1]]

    def ring_from(self, h: np.ndarray, count: int) -> np.ndarray:
        """One-ring of ``origin(h)`` counter-clockwise, starting at ``dest(h)``.

        Args:
            h: ``(M,)`` half-edges whose origins are interior vertices.
            count: number of ring entries to return (wraps around).

        Returns:
            ``(M, count)`` vertex ids.
        """
        h = np.asarray(h)
        v = self.origin(h)
        n = self.valence[v]
        pos = self.halfedge_ring_position[h][:, None] + np.arange(count)[None, :]
        return self.ring[self.ring_offsets[v][:, None] + pos % n[:, None]]

    def patch_ring(self, h: np.ndarray) -> np.ndarray:
        """Control vertices of the patch of face ``h // 3`` seen from corner ``origin(h)``.

        The face is ``(c0, c1, c2) = (origin(h), dest(h), third)``; ``c1`` and ``c2`` must be
        interior vertices of valence 6, ``c0`` an interior vertex of valence ``N`` (the same for
        all ``h`` passed).  The ``N + 6`` vertices are, in this order::

            c0, r_0 .. r_{N-1}, o_a1, o_a2, o_ab, o_b1, o_b2

        with ``r`` the one-ring of ``c0`` counter-clockwise from ``r_0 = c1`` (so ``r_1 = c2``),
        ``o_a1, o_a2, o_ab`` the ring of ``c1`` after ``r_{N-1}`` and ``o_ab, o_b1, o_b2`` the
        ring of ``c2`` after ``c1``; ``o_ab`` is the vertex across edge ``(c1, c2)``.  For
        ``N = 6`` this is the 12-vertex box-spline neighbourhood (Stam's labels
        ``4, 7, 8, 5, 2, 1, 3, 6, 10, 11, 12, 9``).  Vertices may repeat on small meshes; the
        patch is still right because subdivision is linear.

        Returns:
            ``(M, N + 6)`` vertex ids.
        """
        h = np.asarray(h, dtype=np.int64)
        n = self.valence[self.origin(h)]
        if h.size and (n != n[0]).any():
            raise ValueError("patch_ring needs corners of one valence per call")
        count = int(n[0]) if h.size else 0
        ring0 = self.ring_from(h, count)
        ring1 = self.ring_from(self.twin[h], 6)  # around c1, from c0: c0, r_{N-1}, o_a1, ...
        ring2 = self.ring_from(self.prev(h), 6)  # around c2, from c0: c0, c1, o_ab, o_b1, ...
        return np.concatenate(
            [self.origin(h)[:, None], ring0, ring1[:, 2:5], ring2[:, 3:5]], axis=1
        )

    def extraordinary(self) -> np.ndarray:
        """``(V,)`` bool: interior vertices whose valence is not 6."""
        return (self.valence != 6) & (self.valence > 0) & ~self.boundary_vertex
