"""Closed triangle meshes for the tests (generators only, no tests here).

Everything is built from first principles or with trimesh, never with loopdiff, so that tests
can use these meshes as independent inputs.  Every generator returns ``(vertices, faces)``:
``float64 (V, 3)`` and ``int64 (F, 3)``, faces counter-clockwise seen from outside.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import trimesh

__all__ = [
    "bipyramid",
    "high_valence_mesh",
    "icosahedron",
    "octahedron",
    "orient_outward",
    "random_closed_mesh",
    "regular_torus",
    "signed_volume",
    "tetrahedron",
    "torus_neighbours",
    "undirected_edges",
    "valences",
]


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume enclosed by a closed mesh (positive for outward orientation)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def undirected_edges(faces: np.ndarray) -> np.ndarray:
    """``(E, 2)`` sorted unique undirected edges of ``faces``."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def valences(faces: np.ndarray, num_vertices: int | None = None) -> np.ndarray:
    """Number of distinct edge neighbours of every vertex."""
    e = undirected_edges(faces)
    n = int(np.max(faces)) + 1 if num_vertices is None else num_vertices
    return np.bincount(e.reshape(-1), minlength=n)


def orient_outward(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces re-oriented consistently, each closed component with outward normals.

    Orientation is propagated across edges by breadth-first search over the faces of each
    edge-connected component; a component whose signed volume is then negative is flipped.
    The input must be an orientable edge-manifold mesh.
    """
    f = np.array(faces, dtype=np.int64, copy=True)
    v = np.asarray(vertices, dtype=np.float64)
    edge_faces: dict[tuple[int, int], list[int]] = {}
    for i, tri in enumerate(f.tolist()):
        for k in range(3):
            a, b = tri[k], tri[(k + 1) % 3]
            edge_faces.setdefault((min(a, b), max(a, b)), []).append(i)
    seen = np.zeros(len(f), dtype=bool)
    for seed in range(len(f)):
        if seen[seed]:
            continue
        component = [seed]
        seen[seed] = True
        queue = deque([seed])
        while queue:
            i = queue.popleft()
            tri = f[i].tolist()
            directed = {(tri[k], tri[(k + 1) % 3]) for k in range(3)}
            for a, b in directed:
                for j in edge_faces[(min(a, b), max(a, b))]:
                    if seen[j]:
                        continue
                    other = f[j].tolist()
                    other_directed = {(other[k], other[(k + 1) % 3]) for k in range(3)}
                    if (a, b) in other_directed:  # same direction: flip the neighbour
                        f[j] = f[j, ::-1]
                    seen[j] = True
                    component.append(j)
                    queue.append(j)
        comp = np.array(component)
        if signed_volume(v, f[comp]) < 0:
            f[comp] = f[comp, ::-1]
    return f


def _finish(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    return v, orient_outward(v, np.asarray(faces, dtype=np.int64))


def tetrahedron() -> tuple[np.ndarray, np.ndarray]:
    """Regular tetrahedron centred at the origin; every vertex has valence 3."""
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    return _finish(v, f)


def octahedron() -> tuple[np.ndarray, np.ndarray]:
    """Regular octahedron centred at the origin; every vertex has valence 4."""
    v = np.array(
        [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64
    )
    f = []
    for x in (0, 1):
        for y in (2, 3):
            for z in (4, 5):
                f.append([x, y, z])
    return _finish(v, np.array(f))


def icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """Regular icosahedron centred at the origin; every vertex has valence 5."""
    m = trimesh.creation.icosahedron()
    return _finish(np.asarray(m.vertices), np.asarray(m.faces))


def regular_torus(
    m: int, n: int, major: float = 2.0, minor: float = 0.7
) -> tuple[np.ndarray, np.ndarray]:
    """Torus from an ``m × n`` grid, every quad split along the same diagonal: all valence 6.

    Vertex ``i * n + j`` sits at angle ``2π i / m`` around the axis and ``2π j / n`` around the
    tube; it is adjacent to ``(i ± 1, j)``, ``(i, j ± 1)``, ``(i + 1, j + 1)`` and
    ``(i - 1, j - 1)`` (indices modulo ``m`` and ``n``).  Needs ``m, n >= 3``.
    """
    if m < 3 or n < 3:
        raise ValueError("regular_torus needs m, n >= 3")
    i, j = np.meshgrid(np.arange(m), np.arange(n), indexing="ij")
    a, b = 2 * np.pi * i.ravel() / m, 2 * np.pi * j.ravel() / n
    ring = major + minor * np.cos(b)
    v = np.stack([ring * np.cos(a), ring * np.sin(a), minor * np.sin(b)], axis=1)

    def vid(ii: np.ndarray, jj: np.ndarray) -> np.ndarray:
        return (ii % m) * n + (jj % n)

    ii, jj = i.ravel(), j.ravel()
    p00, p10, p11, p01 = vid(ii, jj), vid(ii + 1, jj), vid(ii + 1, jj + 1), vid(ii, jj + 1)
    f = np.concatenate([np.stack([p00, p10, p11], 1), np.stack([p00, p11, p01], 1)])
    return _finish(v, f)


def torus_neighbours(m: int, n: int, vertex: int) -> list[int]:
    """The six neighbours of ``vertex`` in :func:`regular_torus` ``(m, n)``, from its grid."""
    i, j = divmod(vertex, n)
    offsets = [(1, 0), (1, 1), (0, 1), (-1, 0), (-1, -1), (0, -1)]
    return [((i + di) % m) * n + (j + dj) % n for di, dj in offsets]


def bipyramid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Double cone over an ``n``-gon: two apices of valence ``n``, ``n`` ring vertices of
    valence 4."""
    if n < 3:
        raise ValueError("bipyramid needs n >= 3")
    t = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(t), np.sin(t), np.zeros(n)], axis=1)
    v = np.concatenate([ring, [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]])
    k = np.arange(n)
    top = np.stack([np.full(n, n), k, (k + 1) % n], 1)
    bottom = np.stack([np.full(n, n + 1), (k + 1) % n, k], 1)
    return _finish(v, np.concatenate([top, bottom]))


def high_valence_mesh(n: int, subdivide: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Closed mesh whose vertex 0 has valence ``n`` (``n >= 3``; e.g. up to 100).

    A bipyramid over an ``n``-gon (apices at ids ``n`` and ``n + 1`` before renumbering), then,
    with ``subdivide``, one step of trimesh's Loop subdivision so that the apex is surrounded by
    regular (valence-6) vertices.  The high-valence apex is renumbered to vertex 0.
    """
    v, f = bipyramid(n)
    if subdivide:
        v, f = trimesh.remesh.subdivide_loop(v, f, iterations=1)
    perm = np.arange(len(v))
    perm[[0, n]] = perm[[n, 0]]  # swap vertex 0 with the top apex
    inv = np.argsort(perm)
    return _finish(np.asarray(v)[perm], inv[np.asarray(f)])


def random_closed_mesh(
    seed: int, flips: int = 200, subdivisions: int = 2, max_valence: int = 20, jitter: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """A closed genus-0 mesh with irregular valences from 3 to ``max_valence``.

    Start from trimesh's icosphere and perform up to ``flips`` random valid edge flips (the mesh
    stays manifold and consistently oriented, no edge is duplicated, no valence drops below 3 or
    exceeds ``max_valence``).  Some flips are steered towards a few "hub" vertices (raising their
    valence) and "sink" vertices (lowering it) so that both ends of the range occur.  Positions
    are jittered by ``jitter`` (relative to the unit sphere).
    """
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    verts = np.asarray(sphere.vertices, dtype=np.float64).copy()
    faces = orient_outward(verts, np.asarray(sphere.faces, dtype=np.int64))
    nv = len(verts)
    # Directed half-edge -> face, and vertex adjacency.
    half: dict[tuple[int, int], int] = {}
    adj: list[set[int]] = [set() for _ in range(nv)]
    for fi, (a, b, c) in enumerate(faces.tolist()):
        for x, y in ((a, b), (b, c), (c, a)):
            half[(x, y)] = fi
            adj[x].add(y)
    hubs = rng.choice(nv, size=2, replace=False).tolist()
    sinks = rng.choice(nv, size=3, replace=False).tolist()

    def third(fi: int, x: int, y: int) -> int:
        return next(z for z in faces[fi].tolist() if z != x and z != y)

    done = 0
    for _ in range(20 * flips):
        if done >= flips:
            break
        r = rng.random()
        if r < 0.35:  # raise a hub's valence: flip an edge opposite it
            c = hubs[rng.integers(len(hubs))]
            b = sorted(adj[c])[rng.integers(len(adj[c]))]
            a = third(half[(b, c)], b, c)  # face (a, b, c) contains directed edge b -> c
        elif r < 0.55:  # lower a sink's valence: flip an edge at it
            a = sinks[rng.integers(len(sinks))]
            b = sorted(adj[a])[rng.integers(len(adj[a]))]
        else:
            fi = int(rng.integers(len(faces)))
            k = int(rng.integers(3))
            a, b = int(faces[fi, k]), int(faces[fi, (k + 1) % 3])
        f1, f2 = half[(a, b)], half[(b, a)]
        c, d = third(f1, a, b), third(f2, b, a)  # f1 = (a, b, c), f2 = (b, a, d)
        if c == d or d in adj[c]:
            continue
        if len(adj[a]) <= 3 or len(adj[b]) <= 3:
            continue
        if len(adj[c]) >= max_valence or len(adj[d]) >= max_valence:
            continue
        for fi in (f1, f2):
            x, y, z = faces[fi].tolist()
            for p, q in ((x, y), (y, z), (z, x)):
                del half[(p, q)]
        faces[f1] = [c, a, d]
        faces[f2] = [d, b, c]
        for fi in (f1, f2):
            x, y, z = faces[fi].tolist()
            for p, q in ((x, y), (y, z), (z, x)):
                half[(p, q)] = fi
        adj[a].discard(b)
        adj[b].discard(a)
        adj[c].add(d)
        adj[d].add(c)
        done += 1
    verts = verts + jitter * rng.normal(size=verts.shape)
    return verts, faces


def triangle() -> tuple[np.ndarray, np.ndarray]:
    """A single open triangle in the xy plane."""
    return np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]])


def cube() -> tuple[np.ndarray, np.ndarray]:
    """Triangulated unit cube; vertices 4..7 are the top square (z = 1), counter-clockwise."""
    v = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
        dtype=np.float64,
    )
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return v, f


#: The four edges of :func:`cube`'s top square, a closed crease loop.
TOP_LOOP = np.array([[4, 5], [5, 6], [6, 7], [7, 4]])
