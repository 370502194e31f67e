"""Mesh repair: from a triangle soup to a manifold, consistently oriented control mesh.

:func:`repair_mesh` runs five stages in this order; each records what it changed in a
:class:`RepairReport`.

1. **Merge vertices** that coincide: exactly, then within ``merge_tolerance`` times the
   bounding-box diagonal (single linkage, so a chain of close vertices becomes one).  A merged
   vertex keeps the position of its lowest id, so exact merges move nothing.  Merging looks at
   positions only: vertices that a file splits at texture or normal seams (OBJ ``v/vt`` pairs,
   which trimesh loads as separate vertices) are joined.
2. **Clean faces.**  Faces with a non-finite vertex or a repeated vertex are dropped.  A face
   and a reversed copy of it cancel, as oriented chains do (a two-sided sheet or a wall between
   two closed parts bounds nothing); the remaining copies of a face collapse to one.  A face of
   zero area (a *cap*: one vertex on the opposite edge, up to the merge distance) is removed by
   flipping that edge with the face beyond it, which keeps the surface closed and its area; where
   that flip is impossible the cap is dropped.
3. **Non-manifold edges and vertices.**  Every edge decides which of its faces are *glued*
   across it: two faces are glued; on an edge with more than two faces, faces are glued in pairs
   only within one *sheet* (faces connected through edges with two faces) and only when they
   traverse the edge in opposite directions.  Pairs that close a fan come first (the two faces
   end the same fan of corners at an end of the edge, as when two parts of one surface touch
   along the edge), then the smoothest joins (largest normal dot product).  Every vertex then
   gets one copy per *fan* (per set of its corners connected through glued edges), which splits
   bow-ties and peels the unglued faces off a non-manifold edge.  Repeated until nothing
   changes; faces that still sit on an edge with more than two faces, other than one glued
   pair, are dropped (not seen on real meshes; random vertex identifications need it rarely).
4. **Orient** each connected component consistently by a breadth-first search over its faces;
   a closed component is then turned so that its signed volume is positive (outward normals), an
   open one so that most of its faces keep their input orientation.  A non-orientable component
   (a Möbius strip) is reported and left with some edges inconsistent.
5. **Remove unreferenced vertices**, keeping the order of the others.

The result is a manifold mesh, possibly with boundary: it passes
``MeshTopology.from_faces(faces, allow_boundary=True)``, and a closed result is accepted by
:class:`~loopdiff.LoopSurface`, unless the report names a non-orientable component.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components
from scipy.spatial import cKDTree

from .errors import TopologyError
from .topology import MeshTopology

__all__ = ["RepairReport", "RepairedMesh", "boundary_loops", "repair_mesh", "validity"]

# A face is flat to rounding when its height is below this multiple of its longest edge.
_FLAT_TO_ROUNDING = 8 * float(np.finfo(np.float64).eps)
# Glue-and-split rounds; two suffice for every case seen, the rest is a safety margin.
_MAX_ROUNDS = 8
DROP_REASONS = (
    "non_finite",
    "repeated_vertex",
    "duplicate",
    "reversed_pair",
    "zero_area",
    "non_manifold",
)


def validity(boundary_loops: int) -> str:
    """What a valid control mesh is, for ``valid: yes (...)`` lines: closed, or open with its
    number of boundary loops (:class:`~loopdiff.LoopSurface` evaluates both)."""
    if boundary_loops == 0:
        return "closed, manifold, consistently oriented"
    plural = "s" if boundary_loops != 1 else ""
    return f"open: {boundary_loops} boundary loop{plural}; manifold, consistently oriented"


@dataclass
class RepairReport:
    """What :func:`repair_mesh` changed, and what the result is.

    Vertex and face ids refer to the input arrays (for a file: the mesh as
    :func:`loopdiff.load_mesh` reads it).

    Attributes:
        vertices_in: number of input vertices.
        faces_in: number of input faces.
        vertices_out: number of vertices of the result.
        faces_out: number of faces of the result.
        merge_distance: absolute merge distance used (relative tolerance × bbox diagonal).
        merged: ``(vertex, into)`` pairs: ``vertex`` was merged into ``into``.
        max_merge_distance: largest distance between a merged vertex and the one it joined.
        dropped_faces: input ids of dropped faces, by reason (:data:`DROP_REASONS`).
        flipped_edges: ``(cap, neighbour)`` input face ids: a zero-area face removed by flipping
            its longest edge with the neighbouring face.
        non_manifold_edges: ``(a, b)`` input vertex ids of edges found with more than two faces.
        split_vertices: input ids of vertices split into one copy per fan.
        vertex_copies: number of vertices added by splitting.
        unreferenced_vertices: input ids of vertices removed because no face uses them.
        flipped_faces: input ids of faces whose orientation was reversed.
        non_orientable_components: one input face id per component that cannot be oriented.
        components: edge-connected components of the result.
        boundary_edges: boundary edges of the result.
        boundary_loops: boundary loops of the result.
        problem: ``None`` when the result is a manifold, consistently oriented mesh (with or
            without boundary); otherwise the :class:`~loopdiff.TopologyError` message.
    """

    vertices_in: int
    faces_in: int
    vertices_out: int = 0
    faces_out: int = 0
    merge_distance: float = 0.0
    merged: list[tuple[int, int]] = field(default_factory=list)
    max_merge_distance: float = 0.0
    dropped_faces: dict[str, list[int]] = field(
        default_factory=lambda: {reason: [] for reason in DROP_REASONS}
    )
    flipped_edges: list[tuple[int, int]] = field(default_factory=list)
    non_manifold_edges: list[tuple[int, int]] = field(default_factory=list)
    split_vertices: list[int] = field(default_factory=list)
    vertex_copies: int = 0
    unreferenced_vertices: list[int] = field(default_factory=list)
    flipped_faces: list[int] = field(default_factory=list)
    non_orientable_components: list[int] = field(default_factory=list)
    components: int = 0
    boundary_edges: int = 0
    boundary_loops: int = 0
    problem: str | None = None

    @property
    def closed(self) -> bool:
        """The result has no boundary edge."""
        return self.boundary_edges == 0

    @property
    def loop_surface_ready(self) -> bool:
        """:class:`~loopdiff.LoopSurface` accepts the result (manifold, consistently oriented;
        boundaries are fine)."""
        return self.problem is None and self.faces_out > 0

    def counts(self) -> dict[str, int]:
        """How many elements each stage changed."""
        c = {
            "merged_vertices": len(self.merged),
            **{f"dropped_{r}_faces": len(ids) for r, ids in self.dropped_faces.items()},
            "flipped_edges": len(self.flipped_edges),
            "non_manifold_edges": len(self.non_manifold_edges),
            "split_vertices": len(self.split_vertices),
            "vertex_copies": self.vertex_copies,
            "unreferenced_vertices": len(self.unreferenced_vertices),
            "flipped_faces": len(self.flipped_faces),
            "non_orientable_components": len(self.non_orientable_components),
        }
        return c

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: sizes, the result's state, :meth:`counts` and the changed elements."""
        return {
            "vertices_in": self.vertices_in,
            "faces_in": self.faces_in,
            "vertices_out": self.vertices_out,
            "faces_out": self.faces_out,
            "merge_distance": self.merge_distance,
            "max_merge_distance": self.max_merge_distance,
            "components": self.components,
            "boundary_edges": self.boundary_edges,
            "boundary_loops": self.boundary_loops,
            "closed": self.closed,
            "problem": self.problem,
            "loop_surface_ready": self.loop_surface_ready,
            "counts": self.counts(),
            "changes": {
                "merged": [list(p) for p in self.merged],
                "dropped_faces": {r: list(ids) for r, ids in self.dropped_faces.items()},
                "flipped_edges": [list(p) for p in self.flipped_edges],
                "non_manifold_edges": [list(e) for e in self.non_manifold_edges],
                "split_vertices": list(self.split_vertices),
                "unreferenced_vertices": list(self.unreferenced_vertices),
                "flipped_faces": list(self.flipped_faces),
                "non_orientable_components": list(self.non_orientable_components),
            },
        }

    def summary(self, examples: int = 0) -> str:
        """Human-readable lines; ``examples > 0`` adds up to that many ids per change."""

        def ids(items: list[Any]) -> str:
            if examples <= 0 or not items:
                return ""
            shown = ", ".join(
                str(tuple(i) if isinstance(i, tuple) else i) for i in items[:examples]
            )
            return f" [{shown}{', ...' if len(items) > examples else ''}]"

        d = self.dropped_faces
        lines = [
            f"vertices: {self.vertices_in} -> {self.vertices_out}",
            f"faces: {self.faces_in} -> {self.faces_out}",
            f"merged vertices: {len(self.merged)} (tolerance {self.merge_distance:.3g}, "
            f"largest distance {self.max_merge_distance:.3g}){ids(self.merged)}",
            f"dropped faces with a non-finite vertex: {len(d['non_finite'])}{ids(d['non_finite'])}",
            f"dropped faces with a repeated vertex: {len(d['repeated_vertex'])}"
            f"{ids(d['repeated_vertex'])}",
            f"dropped duplicate faces: {len(d['duplicate'])}{ids(d['duplicate'])}",
            f"dropped face/reversed-face pairs (faces): {len(d['reversed_pair'])}"
            f"{ids(d['reversed_pair'])}",
            f"zero-area faces removed by an edge flip: {len(self.flipped_edges)}"
            f"{ids(self.flipped_edges)}",
            f"dropped zero-area faces: {len(d['zero_area'])}{ids(d['zero_area'])}",
            f"non-manifold edges: {len(self.non_manifold_edges)}{ids(self.non_manifold_edges)}",
            f"dropped faces on non-manifold edges: {len(d['non_manifold'])}"
            f"{ids(d['non_manifold'])}",
            f"split non-manifold vertices: {len(self.split_vertices)} "
            f"(+{self.vertex_copies} copies){ids(self.split_vertices)}",
            f"removed unreferenced vertices: {len(self.unreferenced_vertices)}"
            f"{ids(self.unreferenced_vertices)}",
            f"flipped faces: {len(self.flipped_faces)}{ids(self.flipped_faces)}",
            f"non-orientable components: {len(self.non_orientable_components)}"
            f"{ids(self.non_orientable_components)}",
            f"result: {self.components} components, {self.boundary_edges} boundary edges in "
            f"{self.boundary_loops} loops",
        ]
        if self.loop_surface_ready:
            lines.append(f"valid: yes ({validity(self.boundary_loops)})")
        elif self.problem is not None:
            lines.append(f"valid: no: {self.problem}")
        else:
            lines.append("valid: no: no faces left")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


@dataclass(frozen=True, eq=False)
class RepairedMesh:
    """Result of :func:`repair_mesh`.

    Attributes:
        vertices: ``(V', 3)`` float64 positions.
        faces: ``(F', 3)`` int64 vertex indices, counter-clockwise seen from outside.
        vertex_source: ``(V',)`` input vertex id of each output vertex (copies of a split vertex
            share it).
        face_source: ``(F',)`` input face id of each output face.
        report: what changed (:class:`RepairReport`).
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_source: np.ndarray
    face_source: np.ndarray
    report: RepairReport


def repair_mesh(vertices: object, faces: object, *, merge_tolerance: float = 1e-9) -> RepairedMesh:
    """Repair a triangle mesh into a manifold, consistently oriented one (module docstring).

    Args:
        vertices: ``(V, 3)`` positions (array-like, converted to float64).
        faces: ``(F, 3)`` vertex indices; degenerate, duplicate, non-manifold and mis-oriented
            faces are all accepted.
        merge_tolerance: vertices closer than this times the bounding-box diagonal (of the
            vertices used by faces) are merged; 0 merges exact duplicates only.

    Returns:
        :class:`RepairedMesh` with the new vertices, faces, their sources and the report.

    Raises:
        ValueError: arrays of the wrong shape, indices out of range, negative tolerance.

    Example:
        >>> import numpy as np
        >>> square = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
        >>> fixed = repair_mesh(square, [[0, 1, 2], [3, 4, 5]])  # two triangles, no shared ids
        >>> fixed.faces.tolist(), fixed.report.merged
        ([[0, 1, 2], [1, 3, 2]], [(3, 1), (5, 2)])
        >>> fixed.report.boundary_loops, fixed.report.loop_surface_ready
        (1, True)
    """
    verts = np.array(vertices, dtype=np.float64)
    f = np.array(faces)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3), got shape {verts.shape}")
    if f.size == 0:
        raise ValueError("faces is empty: a surface needs at least one face")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must be triangles (F, 3), got shape {f.shape}")
    if f.dtype.kind not in "iu":
        raise ValueError(f"face indices must be integers, got dtype {f.dtype}")
    f = f.astype(np.int64)
    bad = (f < 0) | (f >= len(verts))
    if bad.any():
        i = int(np.argwhere(bad)[0, 0])
        raise ValueError(f"face {i} = {f[i].tolist()} indexes a vertex outside 0..{len(verts) - 1}")
    if not (np.isfinite(merge_tolerance) and merge_tolerance >= 0):
        raise ValueError(f"merge_tolerance must be finite and >= 0, got {merge_tolerance}")

    report = RepairReport(vertices_in=len(verts), faces_in=len(f))
    finite = np.asarray(np.isfinite(verts).all(axis=1), dtype=bool)
    used = np.zeros(len(verts), dtype=bool)
    used[f.reshape(-1)] = True
    report.merge_distance = float(merge_tolerance) * _diagonal(verts[used & finite])

    # 1. merge
    rep = _merge_vertices(verts, finite, report.merge_distance)
    moved = np.flatnonzero(rep != np.arange(len(verts)))
    report.merged = [(int(a), int(b)) for a, b in zip(moved, rep[moved], strict=True)]
    if moved.size:
        report.max_merge_distance = float(
            np.linalg.norm(verts[moved] - verts[rep[moved]], axis=1).max()
        )
    f = rep[f]
    face_src = np.arange(len(f))

    # 2. faces
    keep = finite[f].all(axis=1)
    report.dropped_faces["non_finite"] = face_src[~keep].tolist()
    f, face_src = f[keep], face_src[keep]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    report.dropped_faces["repeated_vertex"] = face_src[~keep].tolist()
    f, face_src = f[keep], face_src[keep]
    keep = _cancel_duplicates(f, face_src, report)
    f, face_src = f[keep], face_src[keep]
    keep = _remove_caps(verts, f, face_src, report)
    f, face_src = f[keep], face_src[keep]

    # 3. non-manifold edges and vertices; vertex ids may grow past len(verts) (copies)
    vert_src = np.arange(len(verts))
    if len(f):  # every face may have been degenerate
        f, vert_src, face_src = _make_manifold(verts, f, vert_src, face_src, report)

        # 4. orientation
        flipped = _orient(verts[vert_src], f, face_src, report)
        f[flipped] = f[flipped][:, [0, 2, 1]]
        report.flipped_faces = sorted(face_src[flipped].tolist())

    # 5. unreferenced vertices
    referenced = np.zeros(len(vert_src), dtype=bool)
    referenced[f.reshape(-1)] = True
    survivors = np.zeros(len(verts), dtype=bool)
    survivors[vert_src[referenced]] = True
    report.unreferenced_vertices = np.flatnonzero(
        ~survivors & (rep == np.arange(len(verts)))
    ).tolist()
    new_id = np.cumsum(referenced) - 1
    f = new_id[f]
    vert_src = vert_src[referenced]

    out_verts = verts[vert_src]
    report.vertices_out, report.faces_out = len(out_verts), len(f)
    _describe_result(f, len(out_verts), report)
    return RepairedMesh(out_verts, f, vert_src, face_src, report)


# ---------------------------------------------------------------------------------- stages
def _diagonal(points: np.ndarray) -> float:
    if len(points) == 0:
        return 0.0
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def _merge_vertices(verts: np.ndarray, finite: np.ndarray, distance: float) -> np.ndarray:
    """``(V,)`` id each vertex merges into: the lowest id among the vertices it coincides with."""
    rep = np.arange(len(verts))
    idx = np.flatnonzero(finite)
    if idx.size == 0:
        return rep
    # + 0.0 turns -0.0 into 0.0, so both signs of zero are one position.
    uniq, first, inverse = np.unique(
        verts[idx] + 0.0, axis=0, return_index=True, return_inverse=True
    )
    owner = idx[first]  # np.unique reports first occurrences: the lowest id per position
    if distance > 0 and len(uniq) > 1:
        pairs = cKDTree(uniq).query_pairs(distance, output_type="ndarray")
        if len(pairs):
            n = len(uniq)
            graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
            _, cluster = connected_components(graph, directed=False)
            lowest = np.full(cluster.max() + 1, len(verts))
            np.minimum.at(lowest, cluster, owner)
            owner = lowest[cluster]
    rep[idx] = owner[inverse.reshape(-1)]
    return rep


def _cancel_duplicates(f: np.ndarray, face_src: np.ndarray, report: RepairReport) -> np.ndarray:
    """Keep-mask after cancelling reversed pairs and collapsing repeated copies of a face.

    A face and its reverse cancel unless that would leave one of their edges on an odd number
    of faces (a stray reversed copy on a closed surface would open a hole): then the copy whose
    orientation agrees with the other faces on that edge stays.
    """
    s = np.sort(f, axis=1)
    # A face is a cyclic rotation of its sorted vertices iff it has the "positive" orientation.
    positive = (
        (f == s).all(axis=1)
        | (f == s[:, [1, 2, 0]]).all(axis=1)
        | (f == s[:, [2, 0, 1]]).all(axis=1)
    )
    _, group, counts = np.unique(s, axis=0, return_inverse=True, return_counts=True)
    group = group.reshape(-1)
    keep = np.ones(len(f), dtype=bool)
    multi = np.flatnonzero(counts[group] > 1)
    if multi.size == 0:
        return keep
    multi = multi[np.argsort(group[multi], kind="stable")]
    cuts = np.flatnonzero(np.diff(group[multi])) + 1
    duplicate: list[int] = []
    cancelled: list[list[int]] = []  # per group: the faces that cancel, "+" copies first
    for members in np.split(multi, cuts):
        plus = members[positive[members]].tolist()
        minus = members[~positive[members]].tolist()
        more, fewer = (plus, minus) if len(plus) >= len(minus) else (minus, plus)
        rest = more[len(fewer) :]
        duplicate += rest[1:]  # rest[0], if any, is the one copy that stays
        if fewer:
            cancelled.append(more[: len(fewer)] + fewer)
    keep[duplicate] = False
    for faces in cancelled:
        keep[faces] = False
    nv = int(f.max()) + 1
    kept = f[keep]
    directed = np.sort((kept * nv + np.roll(kept, -1, axis=1)).reshape(-1))

    def traversals(a: int, b: int) -> int:
        lo, hi = np.searchsorted(directed, [a * nv + b, a * nv + b + 1])
        return int(hi - lo)

    dropped_pairs: list[int] = []
    for faces in cancelled:
        restore = -1
        a0 = f[faces[0]]
        for i in range(3):
            a, b = int(a0[i]), int(a0[(i + 1) % 3])
            forward, backward = traversals(a, b), traversals(b, a)
            if (forward + backward) % 2:
                # Keep the copy that runs against the majority of the other faces on (a, b).
                restore = faces[0] if backward >= forward else faces[-1]
                break
        if restore >= 0:
            keep[restore] = True
            duplicate += [g for g in faces if g != restore]
        else:
            dropped_pairs += faces
    report.dropped_faces["duplicate"] = sorted(face_src[duplicate].tolist())
    report.dropped_faces["reversed_pair"] = sorted(face_src[dropped_pairs].tolist())
    return keep


def _heights(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Height over the longest edge, that edge's length and its corner index, for ``(F, 3, 3)``."""
    edge = np.roll(p, -1, axis=1) - p  # edge i runs from corner i to corner i + 1
    length = np.linalg.norm(edge, axis=2)
    longest = np.argmax(length, axis=1)
    lmax = length[np.arange(len(p)), longest]
    twice_area = np.linalg.norm(np.cross(edge[:, 0], edge[:, 1]), axis=1)
    height = np.divide(twice_area, lmax, out=np.zeros_like(lmax), where=lmax > 0)
    return height, lmax, longest


def _remove_caps(
    verts: np.ndarray, f: np.ndarray, face_src: np.ndarray, report: RepairReport
) -> np.ndarray:
    """Flip away or mark for dropping the zero-area faces; edits ``f`` in place, returns keep."""
    keep = np.ones(len(f), dtype=bool)
    height, lmax, longest = _heights(verts[f])
    flat = height <= np.maximum(report.merge_distance, _FLAT_TO_ROUNDING * lmax)
    caps = np.flatnonzero(flat)
    if caps.size == 0:
        return keep
    # Every edge a flip looks at or creates touches a cap vertex, so the faces around cap
    # vertices are all the adjacency needed.
    near = np.flatnonzero(np.isin(f, np.unique(f[caps])).any(axis=1))
    edge_faces: dict[tuple[int, int], set[int]] = {}

    def link(face: int, on: bool) -> None:
        for i in range(3):
            a, b = int(f[face, i]), int(f[face, (i + 1) % 3])
            key = (min(a, b), max(a, b))
            if on:
                edge_faces.setdefault(key, set()).add(face)
            else:
                edge_faces[key].discard(face)

    for face in near:
        link(int(face), True)
    for t in caps.tolist():
        i = int(longest[t])
        a, b, c = (int(f[t, (i + k) % 3]) for k in range(3))
        others = edge_faces[(min(a, b), max(a, b))] - {t}
        n = others.pop() if len(others) == 1 else -1
        if n >= 0 and not flat[n]:
            j = [k for k in range(3) if f[n, k] == b and f[n, (k + 1) % 3] == a]
            d = int(f[n, (j[0] + 2) % 3]) if j else -1
            if d >= 0 and d != c and (min(c, d), max(c, d)) not in edge_faces:
                # Quad a-d-b-c with c on the diagonal a-b: the other diagonal c-d gives two faces
                # of positive area whose union is the neighbour (the cap has no area).
                link(t, False)
                link(n, False)
                f[t], f[n] = (a, d, c), (d, b, c)
                link(t, True)
                link(n, True)
                report.flipped_edges.append((int(face_src[t]), int(face_src[n])))
                continue
        link(t, False)
        keep[t] = False
        report.dropped_faces["zero_area"].append(int(face_src[t]))
    return keep


@dataclass
class _Incidence:
    """Half-edges ``h = 3 f + i`` grouped by undirected edge."""

    origin: np.ndarray  # (3F,)
    dest: np.ndarray  # (3F,)
    order: np.ndarray  # (3F,) half-edges sorted by edge
    start: np.ndarray  # (E,) offset of each edge's half-edges in ``order``
    count: np.ndarray  # (E,) faces per edge

    @classmethod
    def of(cls, f: np.ndarray, nv: int) -> _Incidence:
        origin = f.reshape(-1)
        dest = f[:, [1, 2, 0]].reshape(-1)
        key = np.minimum(origin, dest) * nv + np.maximum(origin, dest)
        order = np.argsort(key, kind="stable")
        sk = key[order]
        start = np.flatnonzero(np.r_[True, sk[1:] != sk[:-1]]) if sk.size else sk
        count = np.diff(np.r_[start, sk.size])
        return cls(origin, dest, order, start, count)

    def halfedges(self, e: int) -> np.ndarray:
        return self.order[self.start[e] : self.start[e] + self.count[e]]


def _next(h: np.ndarray) -> np.ndarray:
    return h - h % 3 + (h + 1) % 3


def _corner_fans(f: np.ndarray, pairs: np.ndarray) -> tuple[int, np.ndarray]:
    """Fans: connected sets of corners through the glued half-edge ``pairs`` ``(P, 2)``.

    Corners are numbered like half-edges: corner ``h`` sits at ``origin(h)``.  Returns the
    number of fans and the fan of every corner; labels follow the lowest corner.
    """
    origin = f.reshape(-1)
    h1, h2 = pairs[:, 0], pairs[:, 1]
    n1, n2 = _next(h1), _next(h2)
    same = origin[h1] == origin[h2]
    # Across a glued edge (u, w) the corners at u are joined, and so are those at w.
    a = np.r_[h1, n1]
    b = np.r_[np.where(same, h2, n2), np.where(same, n2, h2)]
    graph = coo_matrix((np.ones(a.size), (a, b)), shape=(f.size, f.size))
    nfan, fan = connected_components(graph, directed=False)
    return int(nfan), fan


def _glue(
    verts: np.ndarray, f: np.ndarray, inc: _Incidence
) -> tuple[np.ndarray, dict[int, list[tuple[int, int]]]]:
    """Glued half-edge pairs ``(P, 2)``, and the pairs glued on each non-manifold edge."""
    two = inc.start[inc.count == 2]
    pairs = np.stack([inc.order[two], inc.order[two + 1]], axis=1)
    glued_on: dict[int, list[tuple[int, int]]] = {}
    nm = np.flatnonzero(inc.count > 2)
    if nm.size == 0:
        return pairs, glued_on
    nf = len(f)
    faces_of = pairs // 3
    graph = coo_matrix((np.ones(len(pairs)), (faces_of[:, 0], faces_of[:, 1])), shape=(nf, nf))
    _, sheet = connected_components(graph, directed=False)
    # Partial fans through manifold edges only: two faces of a non-manifold edge that end the
    # same partial fan at an end of the edge close that fan when glued.
    _, fan = _corner_fans(f, pairs)
    p = verts[f]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    extra: list[tuple[int, int]] = []
    for e in nm.tolist():
        glued_on[e] = []
        by_sheet: dict[int, list[int]] = {}
        for h in inc.halfedges(e).tolist():
            by_sheet.setdefault(int(sheet[h // 3]), []).append(h)
        for hs in by_sheet.values():
            fwd = [h for h in hs if inc.origin[h] < inc.dest[h]]
            bwd = [h for h in hs if inc.origin[h] > inc.dest[h]]
            # Opposite traversal directions mean consistent orientation.  Faces closing a fan
            # come first, then aligned normals (a smooth join) before opposed ones (a fold).
            cand = []
            for a in fwd:
                for b in bwd:
                    na, nb = a - a % 3 + (a + 1) % 3, b - b % 3 + (b + 1) % 3
                    closes = int(fan[a] == fan[nb]) + int(fan[na] == fan[b])
                    cand.append((-closes, -float(normal[a // 3] @ normal[b // 3]), a, b))
            taken: set[int] = set()
            for *_, a, b in sorted(cand):
                if a not in taken and b not in taken:
                    taken |= {a, b}
                    extra.append((a, b))
                    glued_on[e].append((a, b))
    if extra:
        pairs = np.concatenate([pairs, np.array(extra, dtype=np.int64)])
    return pairs, glued_on


def _split_fans(
    f: np.ndarray, pairs: np.ndarray, vert_src: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One vertex per fan: ``(faces, vertex sources, ids of the split vertices)``."""
    origin = f.reshape(-1)
    nfan, fan = _corner_fans(f, pairs)
    fan_vertex = np.zeros(nfan, dtype=np.int64)
    fan_vertex[fan] = origin
    # Labels follow the lowest corner, so a vertex keeps its id for its first fan.
    order = np.lexsort((np.arange(nfan), fan_vertex))
    fv = fan_vertex[order]
    first = np.r_[True, fv[1:] != fv[:-1]]
    new_id = np.empty(nfan, dtype=np.int64)
    new_id[order[first]] = fv[first]
    copies = order[~first]
    new_id[copies] = len(vert_src) + np.arange(copies.size)
    split = np.unique(fan_vertex[copies])
    return new_id[fan].reshape(-1, 3), np.r_[vert_src, vert_src[fan_vertex[copies]]], split


def _make_manifold(
    verts: np.ndarray,
    f: np.ndarray,
    vert_src: np.ndarray,
    face_src: np.ndarray,
    report: RepairReport,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Glue and split until every edge has at most two faces and every vertex one fan."""
    split: set[int] = set()
    seen: set[tuple[int, int]] = set()
    dropped = False
    for _ in range(_MAX_ROUNDS):
        inc = _Incidence.of(f, len(vert_src))
        pairs, glued_on = _glue(verts[vert_src], f, inc)
        for e in glued_on:
            h = int(inc.halfedges(e)[0])
            a, b = sorted((int(vert_src[inc.origin[h]]), int(vert_src[inc.dest[h]])))
            seen.add((a, b))
        nv_before = len(vert_src)
        f, vert_src, new_split = _split_fans(f, pairs, vert_src)
        split.update(vert_src[new_split].tolist())
        if len(vert_src) > nv_before:
            continue
        if not glued_on or dropped:
            break
        # Nothing split, yet edges still have more than two faces: their glue could not
        # separate them.  Keep one glued pair per such edge, drop the other faces, split again.
        drop = np.zeros(len(f), dtype=bool)
        for e, glued in glued_on.items():
            kept = set(glued[0]) if glued else set()
            for h in inc.halfedges(e).tolist():
                if h not in kept:
                    drop[h // 3] = True
        report.dropped_faces["non_manifold"] = sorted(face_src[drop].tolist())
        f, face_src = f[~drop], face_src[~drop]
        dropped = True
    if dropped:  # the ends of the cleared edges may be bow-ties now, also after the last round
        inc = _Incidence.of(f, len(vert_src))
        f, vert_src, new_split = _split_fans(f, _glue(verts[vert_src], f, inc)[0], vert_src)
        split.update(vert_src[new_split].tolist())
    report.non_manifold_edges = sorted(seen)
    report.split_vertices = sorted(split)
    report.vertex_copies = len(vert_src) - len(verts)
    return f, vert_src, face_src


def _orient(
    verts: np.ndarray, f: np.ndarray, face_src: np.ndarray, report: RepairReport
) -> np.ndarray:
    """``(F,)`` bool: the faces to flip for consistent, outward (closed) orientation."""
    nf = len(f)
    inc = _Incidence.of(f, len(verts))
    two = inc.start[inc.count == 2]
    h1, h2 = inc.order[two], inc.order[two + 1]
    f1, f2 = h1 // 3, h2 // 3
    same = (inc.origin[h1] == inc.origin[h2]).astype(np.int64)  # 1: inconsistent pair
    ncomp, comp = connected_components(
        coo_matrix((np.ones(f1.size), (f1, f2)), shape=(nf, nf)), directed=False
    )
    # Breadth-first tree from a virtual root (node nf) linked to one face per component.
    roots = np.unique(comp, return_index=True)[1]
    rows = np.r_[f1, f2, np.full(roots.size, nf)]
    cols = np.r_[f2, f1, roots]
    tree_graph = csr_matrix((np.ones(rows.size), (rows, cols)), shape=(nf + 1, nf + 1))
    _, pred = breadth_first_order(tree_graph, nf, directed=True, return_predecessors=True)
    pred[nf] = nf
    # Stored as same + 1 so that consistent pairs are not dropped as explicit zeros.
    relation = csr_matrix((np.r_[same, same] + 1, (np.r_[f1, f2], np.r_[f2, f1])), shape=(nf, nf))
    child = np.flatnonzero(pred[:nf] != nf)
    parity = np.zeros(nf + 1, dtype=np.int64)
    if child.size:
        parity[child] = np.asarray(relation[child, pred[child]]).reshape(-1) - 1
    # Pointer jumping: parity becomes the XOR of tree-edge flips up to the root.
    up = pred.copy()
    while (up != nf).any():
        parity ^= parity[up]
        up = up[up]
    flip = parity[:nf].astype(bool)
    conflict = (same ^ flip[f1] ^ flip[f2]).astype(bool)
    bad_comp = np.unique(comp[f1[conflict]])
    report.non_orientable_components = sorted(int(face_src[roots[c]]) for c in bad_comp)

    # Whole components: outward when closed, else the orientation most input faces had.
    p = verts[f]
    signed = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])) * np.where(flip, -1, 1)
    volume = np.bincount(comp, weights=signed, minlength=ncomp)
    open_comp = np.zeros(ncomp, dtype=bool)
    open_comp[comp[inc.order[inc.start[inc.count == 1]] // 3]] = True
    flipped_share = np.bincount(comp, weights=flip, minlength=ncomp) / np.bincount(comp)
    turn = np.where(open_comp | (volume == 0), flipped_share > 0.5, volume < 0)
    return flip ^ turn[comp]


def boundary_loops(faces: np.ndarray, num_vertices: int | None = None) -> int:
    """Number of boundary loops: connected sets of edges used by exactly one face.

    Works on any triangle mesh (on a non-manifold one, loops that touch count once).
    """
    f = np.asarray(faces, dtype=np.int64)
    if f.size == 0:
        return 0
    nv = int(f.max()) + 1 if num_vertices is None else int(num_vertices)
    inc = _Incidence.of(f, nv)
    h = inc.order[inc.start[inc.count == 1]]
    if h.size == 0:
        return 0
    a, b = inc.origin[h], inc.dest[h]
    graph = coo_matrix((np.ones(h.size), (a, b)), shape=(nv, nv))
    _, label = connected_components(graph, directed=False)
    return int(np.unique(label[np.r_[a, b]]).size)


def _describe_result(f: np.ndarray, nv: int, report: RepairReport) -> None:
    if len(f) == 0:
        report.problem = "no faces left"
        return
    inc = _Incidence.of(f, nv)
    report.boundary_edges = int((inc.count == 1).sum())
    report.boundary_loops = boundary_loops(f, nv)
    two = inc.start[inc.count == 2]
    f1, f2 = inc.order[two] // 3, inc.order[two + 1] // 3
    nf = len(f)
    report.components = connected_components(
        coo_matrix((np.ones(f1.size), (f1, f2)), shape=(nf, nf)), directed=False
    )[0]
    try:
        MeshTopology.from_faces(f, nv, allow_boundary=True)
    except TopologyError as exc:
        report.problem = str(exc)
