"""The neighbourhood of a feature patch: the control vertices its limit depends on, in a canonical
order, and a key that identifies patches whose limit is the same linear map of them.

A face's limit patch depends on the one-rings of its three corners and on the rules that
subdivision applies there, at this level and every later one.  Those rules are fixed by the
sharpness of the edges incident to the corners and by the corners' own tags (DESIGN.md §2.1);
nothing further away matters.  Two faces whose neighbourhoods are the same small mesh, with the
same tags, in the same canonical vertex order, have the same patch: :class:`Neighbourhood`'s
``key`` says when, so per-configuration tables are computed once and shared.

Canonical order: the corners ``c0, c1, c2`` (``c0`` the designated corner, at the patch's local
``(0, 0)``), then the one-ring of ``c0`` counter-clockwise from ``c1``, of ``c1`` from ``c2`` and
of ``c2`` from ``c0``, each vertex at its first appearance.  On a boundary vertex the ring is the
counter-clockwise chain from one boundary neighbour to the other, rotated the same way; the gap
is visible in the key's face list.

Everything is numpy and topology only.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .creases import SharpnessTags
from .rules import VertexRule
from .topology import MeshTopology

__all__ = [
    "LocalMesh",
    "Neighbourhood",
    "NotADisk",
    "face_neighbourhood",
    "local_mesh",
    "split_fans",
]


class NotADisk(ValueError):
    """The faces around a patch's corners do not form a disk (a vertex is reached through two
    separate fans, as on very small meshes): refine once more and look again."""


@dataclass(frozen=True, eq=False)
class Neighbourhood:
    """Canonical neighbourhood of one face seen from one of its corners.

    Attributes:
        vertices: ``(K,)`` vertex ids of the level, corners first (see the module docstring).
        key: hashable description of the local mesh and its tags in local ids; equal keys
            mean equal patches (as linear maps of ``vertices``).
        resolved: False if a semi-sharp feature still acts here (refine further first).
        irregular: ``(3,)`` bool, corners whose patch is not polynomial near them.
    """

    vertices: np.ndarray
    key: tuple
    resolved: bool
    irregular: np.ndarray


@dataclass(frozen=True)
class _Level:
    """One mesh level as plain Python lists: neighbourhoods are built one face at a time, where
    list indexing is an order of magnitude cheaper than numpy scalar access."""

    topology: MeshTopology
    tags: SharpnessTags
    faces: list[int]  # (3F,) flattened
    twin: list[int]
    halfedge_edge: list[int]
    ring: list[int]
    ring_offsets: list[int]
    ring_halfedge: list[int]
    ring_position: list[int]
    valence: list[int]
    boundary_vertex: list[bool]
    rule: list[int]
    edge_sharpness: list[float]
    vertex_sharpness: list[float]
    edge_lookup: dict[tuple[int, int], int]


def _prev(h: int) -> int:
    return h - h % 3 + (h + 2) % 3


def _next(h: int) -> int:
    return h - h % 3 + (h + 1) % 3


def _sector_faces(level: _Level, h: int) -> int:
    """Faces around the origin of ``h`` reachable from face ``h // 3`` without crossing a sharp
    edge; ``-1`` for a smooth closed fan (no sharp edge around the vertex)."""
    sharp, twin, hedge = level.edge_sharpness, level.twin, level.halfedge_edge
    count, cur = 1, h
    while True:  # counter-clockwise: cross edge prev(cur)
        p = _prev(cur)
        if sharp[hedge[p]] > 0 or twin[p] < 0:
            break
        cur = twin[p]
        if cur == h:
            return -1
        count += 1
    cur = h
    while sharp[hedge[cur]] <= 0 and twin[cur] >= 0:  # clockwise: cross edge cur
        cur = _next(twin[cur])
        count += 1
    return count


def _corner_irregular(level: _Level, h: int) -> bool:
    """Is the corner ``origin(h)`` of face ``h // 3`` one near which the patch is not polynomial?

    Regular corners are those of a regular triangle grid cut along a straight feature line: a
    smooth interior vertex of valence 6, or a crease (or boundary) vertex whose sector holding
    the face has 3 faces.  Corners and darts never are (a corner's two crease curves both end
    there).  :mod:`loopdiff.feature_tables` checks numerically that regular patches are
    polynomial.
    """
    v = level.faces[h]
    rule = level.rule[v]
    if rule == VertexRule.SMOOTH:
        return level.boundary_vertex[v] or level.valence[v] != 6
    if rule != VertexRule.CREASE:
        return True
    return _sector_faces(level, h) != 3


def prepare_level(tags: SharpnessTags) -> _Level:
    """Per-level data shared by all neighbourhood queries of that level."""
    topo = tags.topology
    rule, _ = tags.classify()
    lookup = {(a, b): e for e, (a, b) in enumerate(topo.edges.tolist())}
    return _Level(
        topology=topo,
        tags=tags,
        faces=topo.faces.reshape(-1).tolist(),
        twin=topo.twin.tolist(),
        halfedge_edge=topo.halfedge_edge.tolist(),
        ring=topo.ring.tolist(),
        ring_offsets=topo.ring_offsets.tolist(),
        ring_halfedge=topo.ring_halfedge.tolist(),
        ring_position=topo.halfedge_ring_position.tolist(),
        valence=topo.valence.tolist(),
        boundary_vertex=topo.boundary_vertex.tolist(),
        rule=rule.tolist(),
        edge_sharpness=tags.edge.tolist(),
        vertex_sharpness=tags.vertex.tolist(),
        edge_lookup=lookup,
    )


def face_neighbourhood(level: _Level, face: int, rot: int) -> Neighbourhood:
    """Neighbourhood of ``face`` with designated corner ``faces[face, rot]``."""
    fl = level.faces
    hs = [3 * face + (rot + i) % 3 for i in range(3)]
    corners = [fl[h] for h in hs]
    local: dict[int, int] = {}
    for c in corners:
        local.setdefault(c, len(local))
    face_set: set[int] = set()
    rings = []
    for i, c in enumerate(corners):
        lo, hi = level.ring_offsets[c], level.ring_offsets[c + 1]
        ring = level.ring[lo:hi]
        rings.append(ring)
        start = level.ring_position[hs[i]]
        for x in ring[start:] + ring[:start]:
            local.setdefault(x, len(local))
        face_set.update(x // 3 for x in level.ring_halfedge[lo:hi] if x >= 0)
    faces = []
    for f in face_set:
        tri = [local[fl[3 * f]], local[fl[3 * f + 1]], local[fl[3 * f + 2]]]
        r = tri.index(min(tri))
        faces.append(tuple(tri[r:] + tri[:r]))
    faces.sort()

    resolved = True
    sharp_set = set()
    for c, ring in zip(corners, rings, strict=True):
        for x in ring:
            s = level.edge_sharpness[level.edge_lookup[(c, x) if c < x else (x, c)]]
            if s > 0:
                infinite = s == float("inf")
                resolved = resolved and infinite
                la, lb = local[c], local[x]
                sharp_set.add((la, lb, infinite) if la < lb else (lb, la, infinite))
    corner_tags = []
    for c in corners:
        s = level.vertex_sharpness[c]
        resolved = resolved and (s == 0 or s == float("inf"))
        corner_tags.append(s > 0)
    rules = tuple(level.rule[c] for c in corners)
    irregular = np.array([_corner_irregular(level, h) for h in hs])
    key = (
        len(local),
        tuple(faces),
        tuple(sorted(sharp_set)),
        tuple(corner_tags),
        rules,
        level.tags.boundary,
    )
    vertices = np.empty(len(local), dtype=np.int64)
    vertices[list(local.values())] = list(local.keys())
    return Neighbourhood(vertices, key, resolved, irregular)


def split_fans(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Give every fan of faces around a vertex its own vertex (undo bow-ties of a face subset).

    A subset of a manifold mesh's faces can touch a vertex in several separate fans; as a mesh
    of its own that vertex would be non-manifold.  Splitting it leaves every vertex whose fan
    is complete untouched in meaning, which is all the local refinements here need.

    Returns:
        ``(faces, origin)``: faces over the split vertices and ``(V',)`` the original vertex of
        each.
    """
    f = np.asarray(faces, dtype=np.int64)
    nf = f.shape[0]
    origin = f.reshape(-1)
    dest = np.roll(f, -1, axis=1).reshape(-1)
    h = np.arange(3 * nf)
    nxt = h - h % 3 + (h + 1) % 3
    # Pair h = (a -> b) with its twin t = (b -> a): the corner at a in face(h) (node h) and the
    # corner at a in face(t) (node next(t)) belong to one fan, and likewise at b.
    key_fwd = origin * num_vertices + dest
    key_rev = dest * num_vertices + origin
    order = np.argsort(key_fwd)
    pos = np.searchsorted(key_fwd[order], key_rev)
    pos = np.minimum(pos, 3 * nf - 1)
    t = order[pos]
    has = key_fwd[t] == key_rev
    hh, tt = h[has], t[has]
    rows = np.concatenate([hh, nxt[hh]])
    cols = np.concatenate([nxt[tt], tt])
    graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(3 * nf, 3 * nf))
    n_comp, comp = connected_components(graph, directed=False)
    vert_origin = np.zeros(n_comp, dtype=np.int64)
    vert_origin[comp] = origin
    return comp.reshape(nf, 3), vert_origin


@dataclass(frozen=True, eq=False)
class LocalMesh:
    """The small mesh of a neighbourhood key, with its tags, ready to refine.

    Attributes:
        tags: tags of the local mesh (its own topology inside); the local mesh's outer ring is an
            artificial boundary, which only changes rules of vertices the patch never uses.
        fold: ``(V_local,)`` local id (``0 .. K-1`` of the key) of each vertex of the local mesh
            (fans split by :func:`split_fans` share their local id).
        tile: the face of the local mesh that is the patch, with ``c0`` at its vertex 0.
        size: ``K``.
    """

    tags: SharpnessTags
    fold: np.ndarray
    tile: int
    size: int


@cache
def local_mesh(key: tuple) -> LocalMesh:
    """Rebuild the local mesh described by a :class:`Neighbourhood` key."""
    size, faces, sharp_pairs, corner_tags, _rules, boundary = key
    f = np.array(faces, dtype=np.int64)
    split, fold = split_fans(f, size)
    if fold.size != size:
        raise NotADisk(f"neighbourhood with {size} vertices splits into {fold.size}")
    topo = MeshTopology.from_faces(split, fold.size, allow_boundary=True, min_valence=1)
    edge = np.zeros(topo.num_edges)
    lookup: dict[tuple[int, int], list[int]] = {}
    for e, (a, b) in enumerate(topo.edges):
        lookup.setdefault((int(fold[a]), int(fold[b])), []).append(e)
        lookup.setdefault((int(fold[b]), int(fold[a])), []).append(e)
    for la, lb, infinite in sharp_pairs:
        for e in lookup.get((la, lb), []):
            edge[e] = np.inf if infinite else 1.0
    vertex = np.zeros(fold.size)
    for i, tagged in enumerate(corner_tags):
        vertex[fold == i] = np.inf if tagged else 0.0
    tags = SharpnessTags.from_arrays(topo, edge, vertex, boundary)
    tile = faces.index((0, 1, 2))
    # The tile's corners are never split (their fans are complete); check the face order.
    assert tuple(fold[split[tile]]) == (0, 1, 2)
    return LocalMesh(tags, fold, tile, size)
