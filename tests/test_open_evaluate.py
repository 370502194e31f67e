"""``LoopSurface`` on open meshes and with sharp creases and corners (OpenSubdiv 3.5's rules).

Oracles, none of which calls the evaluator (tests/oracles.py): ``dyadic_limit_sharp`` (feature
aware refinement with ``refine_sharp``, exact ``limit_stencils``, tangent masks and local
eigenvectors), the uniform cubic B-spline of boundary and crease polygons, finite differences,
and OpenSubdiv 3.5 (benchmarks/opensubdiv) where its patches are exact.  The first section checks
the oracles themselves on cases whose answer is known by hand.
"""

from __future__ import annotations

import functools
import itertools
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from meshes import TOP_LOOP, cube, octahedron, random_closed_mesh, tetrahedron, triangle
from oracles import (
    boundary_loops,
    cubic_bspline,
    dyadic_limit_sharp,
    limit_normal,
    local_eigen_limit,
    refine_tagged,
    vertex_limits_sharp,
    vertex_sector,
)

import loopdiff
from loopdiff import MeshTopology, TopologyError, rules
from loopdiff.creases import SharpnessTags
from loopdiff.refine_sharp import limit_stencils
from loopdiff.rules import VertexRule

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "opensubdiv"))
import oracle

needs_osd = pytest.mark.skipif(not oracle.available(), reason="OpenSubdiv (libosd-dev) missing")

F64 = torch.float64
DEPTH = 6  # level of the dyadic reference points


# ----------------------------------------------------------------------------- meshes


def _bump(xy: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x, y = xy[:, 0], xy[:, 1]
    return 0.2 * np.cos(1.3 * x + 0.4) * np.sin(0.9 * y + 0.2) + 0.03 * rng.standard_normal(len(x))


def lattice_wedge(k: int, radius: int = 2, flat: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``k`` of the six 60° sectors of a regular lattice disk around vertex 0.

    Vertex 0 is a boundary vertex with ``k`` faces (valence ``k + 1``); ``k = 6`` is the whole
    disk slit open along the ray from vertex 0 in the +x direction (its copies are lifted in z).
    ``k = 1`` is an affine lattice triangle of ``radius`` rows.
    """
    ids = {(0, 0, 0): 0}
    faces = []
    for a in range(-radius, radius + 1):
        for b in range(-radius, radius + 1):
            up = ((a, b), (a + 1, b), (a, b + 1))
            down = ((a + 1, b), (a + 1, b + 1), (a, b + 1))
            for tri in (up, down):
                if max(max(abs(p), abs(q), abs(p + q)) for p, q in tri) > radius:
                    continue
                ca, cb = (sum(p[i] for p in tri) / 3 for i in (0, 1))
                sector = int(
                    (np.arctan2(cb * np.sqrt(3) / 2, ca + cb / 2) % (2 * np.pi)) // (np.pi / 3)
                )
                if sector >= k:
                    continue
                slit = k == 6 and sector == 5
                faces.append(
                    [
                        ids.setdefault((p, q, int(slit and q == 0 and p > 0)), len(ids))
                        for p, q in tri
                    ]
                )
    keys = sorted(ids, key=ids.__getitem__)
    ab = np.array([key[:2] for key in keys], dtype=np.float64)
    xy = np.stack([ab[:, 0] + ab[:, 1] / 2, ab[:, 1] * np.sqrt(3) / 2], axis=1)
    copy = np.array([key[2] for key in keys])
    z = np.zeros(len(xy)) if flat else _bump(xy, k) + 0.3 * copy * ab[:, 0] / radius
    return np.column_stack([xy, z]), np.array(faces)


def cylinder(n: int = 6, rings: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Open cylinder: ``rings`` circles of ``n`` vertices, every quad split the same way."""
    t = 2 * np.pi * np.arange(n) / n
    v = np.array(
        [[np.cos(a + 0.3 * r), np.sin(a + 0.3 * r), 0.8 * r] for r in range(rings) for a in t]
    )
    v += 0.03 * np.random.default_rng(1).standard_normal(v.shape)
    f = []
    for r in range(rings - 1):
        for i in range(n):
            a, b = r * n + i, r * n + (i + 1) % n
            f += [(a, b, b + n), (a, b + n, a + n)]
    return v, np.array(f)


def strip() -> tuple[np.ndarray, np.ndarray]:
    """Two triangles: each face has a boundary vertex with one face and two with two."""
    v = np.array([[0.0, 0, 0], [1, 0, 0.3], [2, 0.2, -0.1], [1.1, 1, 0.2]])
    return v, np.array([[0, 1, 3], [1, 2, 3]])


def hexagon_fan() -> tuple[np.ndarray, np.ndarray]:
    """Interior vertex 0 of valence 6 inside an open hexagon: six boundary vertices of valence 3."""
    a = 2 * np.pi * np.arange(6) / 6
    ring = np.stack([np.cos(a), np.sin(a), 0.3 * np.cos(2 * a) + 0.1 * np.sin(a)], axis=1)
    return np.vstack([[0.0, 0, 0.4], ring]), np.array(
        [[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)]
    )


def open_tetrahedron() -> tuple[np.ndarray, np.ndarray]:
    """Tetrahedron minus a face: an interior vertex of valence 3, three boundary corners."""
    v, f = tetrahedron()
    return v, f[1:]


def open_mesh() -> tuple[np.ndarray, np.ndarray]:
    """An irregular sphere with two holes: boundary vertices of several valences."""
    v, f = random_closed_mesh(seed=2, flips=12, subdivisions=1)
    far = int(np.argmin(v @ v[0]))  # the vertex opposite vertex 0
    return v, f[~np.isin(f, [0, far]).any(axis=1)]


def fine_octahedron() -> tuple[np.ndarray, np.ndarray]:
    """Octahedron split once at edge midpoints (valences 4 and 6), slightly jittered."""
    v, f = octahedron()
    v, f = trimesh.remesh.subdivide(v, f)
    v = np.asarray(v) + 0.02 * np.random.default_rng(3).standard_normal((len(v), 3))
    return v, np.asarray(f)


def _equator_chain(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Three consecutive edges of :func:`fine_octahedron`'s equator (z = 0 before jitter)."""
    base, _ = trimesh.remesh.subdivide(*octahedron())
    on = np.abs(np.asarray(base)[:, 2]) < 1e-9
    edges = np.unique(
        np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1), axis=0
    )
    eq = edges[on[edges].all(1)]
    chain = [int(eq[0, 0]), int(eq[0, 1])]
    while len(chain) < 4:
        nxt = [int(b if a == chain[-1] else a) for a, b in eq if chain[-1] in (a, b)]
        chain.append(next(x for x in nxt if x not in chain))
    return np.array([chain[:-1], chain[1:]]).T


def _cube_edges() -> np.ndarray:
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    return np.unique(np.sort([(q[i], q[(i + 1) % 4]) for q in quads for i in range(4)], 1), axis=0)


OCTA_EQUATOR = np.array([[0, 2], [2, 1], [1, 3], [3, 0]])


def _case(name: str):
    """``(vertices, faces, tags)`` of a named test case; ``tags`` are LoopSurface keywords."""
    inf = np.inf
    if name == "triangle":
        return (*triangle(), {})
    if name == "triangle_corners":
        return (*triangle(), {"boundary": "edge_and_corner"})
    if name == "strip":
        return (*strip(), {})
    if name == "strip_corners":
        return (*strip(), {"boundary": "edge_and_corner"})
    if name == "hexagon_fan":
        return (*hexagon_fan(), {})
    if name == "open_tetrahedron":
        return (*open_tetrahedron(), {})
    if name.startswith("wedge") and name[5:].isdigit():
        return (*lattice_wedge(int(name[5:])), {})
    if name == "wedge3_corner":  # a tagged corner on a regular boundary vertex
        v, f = lattice_wedge(3)
        return v, f, {"corners": ([int(np.argmin(np.abs(v[:, :2] - [-1.0, 0]).sum(1)))], inf)}
    if name == "wedge4_semi":  # an interior edge of sharpness 2 ending at the boundary vertex 0
        v, f = lattice_wedge(4)
        ring = MeshTopology.from_faces(f, len(v), allow_boundary=True).one_ring(0)
        return v, f, {"creases": ([[0, int(ring[2])]], 2.0)}
    if name == "cylinder":
        return (*cylinder(), {})
    if name == "open_mesh":
        return (*open_mesh(), {})
    if name == "wedge2_corners":
        return (*lattice_wedge(2), {"boundary": "edge_and_corner"})
    if name == "octa_loop":
        return (*octahedron(), {"creases": (OCTA_EQUATOR, inf)})
    if name == "octa_loop_sharp2":
        return (*octahedron(), {"creases": (OCTA_EQUATOR, 2.0)})
    if name == "cube_loop":
        return (*cube(), {"creases": (TOP_LOOP, inf)})
    if name == "cube_loop_sharp1":
        return (*cube(), {"creases": (TOP_LOOP, 1.0)})
    if name == "cube_edges":
        return (*cube(), {"creases": (_cube_edges(), inf)})
    if name == "chain_darts":
        v, f = fine_octahedron()
        return v, f, {"creases": (_equator_chain(v, f), inf)}
    if name == "chain_corners":
        v, f = fine_octahedron()
        chain = _equator_chain(v, f)
        return v, f, {"creases": (chain, inf), "corners": ([chain[0, 0], chain[-1, 1]], inf)}
    if name == "octa_cone":
        return (*octahedron(), {"corners": ([0], inf)})
    if name == "octa_corner_sharp1":
        return (*octahedron(), {"corners": ([0], 1.0)})
    raise KeyError(name)


CASES = [
    "triangle",
    "triangle_corners",
    "strip",
    "strip_corners",
    "hexagon_fan",
    "open_tetrahedron",
    "wedge1",
    "wedge2",
    "wedge4",
    "wedge5",
    "wedge6",
    "wedge3_corner",
    "wedge4_semi",
    "cylinder",
    "open_mesh",
    "wedge2_corners",
    "octa_loop",
    "octa_loop_sharp2",
    "cube_loop",
    "cube_loop_sharp1",
    "cube_edges",
    "chain_darts",
    "chain_corners",
    "octa_cone",
    "octa_corner_sharp1",
]

BOUNDARY_CASES = [  # boundary curves are plain cubic B-splines (no corner on them)
    "triangle",
    "strip",
    "hexagon_fan",
    "open_tetrahedron",
    "wedge1",
    "wedge2",
    "wedge4",
    "wedge5",
    "wedge6",
    "cylinder",
    "open_mesh",
]
CHAIN_CASES = ["triangle_corners", "strip_corners", "wedge2_corners", "wedge3_corner"]
SMALL_CASES = ["strip", "open_tetrahedron", "wedge4_semi", "cube_loop", "chain_darts"]


# ----------------------------------------------------------------------------- helpers


def _diag(v: np.ndarray) -> float:
    return float(np.linalg.norm(v.max(0) - v.min(0)))


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between rows of ``a`` and ``b`` (accurate also for tiny angles)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(-1))


def _tags(name: str) -> SharpnessTags:
    v, f, kw = _case(name)
    topo = MeshTopology.from_faces(f, len(v), allow_boundary=True)
    return SharpnessTags.from_tags(
        topo, kw.get("creases"), kw.get("corners"), kw.get("boundary", "edge_only")
    )


_RANDOM_PER_LEVEL = 12
_NUM_RANDOM = 4 * _RANDOM_PER_LEVEL  # the first reference points; then 4 per face corner

# Corner c of a face, the lattice steps (level DEPTH) towards its two other corners: ``(i, j)``
# of the corner and of its three neighbours along the two edges and in between.
_DEN = 1 << DEPTH
_CORNER_IJ = [(0, 0), (_DEN, 0), (0, _DEN)]
_CORNER_STEPS = [((1, 0), (0, 1)), ((-1, 1), (-1, 0)), ((0, -1), (1, -1))]


def _near_corner(c: int, scale: float) -> np.ndarray:
    """``(3, 2)`` uv of the points ``scale`` away from corner ``c`` (two edges, diagonal)."""
    base = np.array(_CORNER_IJ[c], dtype=np.float64) / _DEN
    d1, d2 = (np.array(d, dtype=np.float64) for d in _CORNER_STEPS[c])
    return base + scale * np.stack([d1, d2, d1 + d2])


def _reference_points(num_faces: int, seed: int = 0) -> list[tuple[int, int, int]]:
    """Dyadic points at level DEPTH: random ones of levels 1..4, every face corner, and the
    three lattice points next to every face corner (e.g. ``(1, 0) / 2^6``)."""
    rng = np.random.default_rng(seed)
    pts = []
    for level in range(1, 5):
        den, shift = 1 << level, DEPTH - level
        for _ in range(_RANDOM_PER_LEVEL):
            f = int(rng.integers(num_faces))
            i = int(rng.integers(den + 1))
            j = int(rng.integers(den + 1 - i))
            pts.append((f, i << shift, j << shift))
    for f in range(num_faces):
        for c in range(3):
            (ci, cj), (d1, d2) = _CORNER_IJ[c], _CORNER_STEPS[c]
            pts.append((f, ci, cj))
            for di, dj in (d1, d2, (d1[0] + d2[0], d1[1] + d2[1])):
                pts.append((f, ci + di, cj + dj))
    return pts


@functools.cache
def reference(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(face, uv, position, normal)`` of the oracle at :func:`_reference_points`."""
    v, f, kw = _case(name)
    pts = _reference_points(len(f))
    pos, nrm = dyadic_limit_sharp(v, f, pts, DEPTH, **kw)
    face = np.array([p[0] for p in pts])
    uv = np.array([[p[1], p[2]] for p in pts], dtype=np.float64) / _DEN
    return face, uv, pos, nrm


@functools.cache
def surface(name: str) -> loopdiff.LoopSurface:
    v, f, kw = _case(name)
    return loopdiff.LoopSurface(f, len(v), **kw)


def evaluate(name: str, face: np.ndarray, uv: np.ndarray, order: int = 1, dtype=F64):
    v, _, _ = _case(name)
    x = torch.as_tensor(v, dtype=dtype)
    return surface(name).evaluate(
        x, torch.as_tensor(face, dtype=torch.int64), torch.as_tensor(uv, dtype=dtype), order=order
    )


def _edge_uv(tri: np.ndarray, a: int, b: int, t: np.ndarray) -> np.ndarray:
    """uv in face ``tri`` of the points a fraction ``t`` of the way from vertex ``a`` to ``b``."""
    corner = {int(c): np.eye(3)[k] for k, c in enumerate(tri)}
    bary = (1 - t)[:, None] * corner[a] + t[:, None] * corner[b]
    return bary[:, 1:]


def _edge_faces(f: np.ndarray) -> dict[tuple[int, int], list[int]]:
    """Faces of every undirected edge ``(lo, hi)``."""
    out: dict[tuple[int, int], list[int]] = {}
    for i, tri in enumerate(f.tolist()):
        for k in range(3):
            a, b = tri[k], tri[(k + 1) % 3]
            out.setdefault((min(a, b), max(a, b)), []).append(i)
    return out


def _random_uv(count: int, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
    """Uniform points of the triangle shrunk by ``margin`` towards its centroid."""
    bary = rng.dirichlet([1, 1, 1], count)
    bary = (1 - 3 * margin) * bary + margin
    return bary[:, 1:]


def _boundary_chains(name: str) -> list[tuple[np.ndarray, bool]]:
    """Boundary polygons of a case as ``(vertices, closed)``, split at boundary corners."""
    v, f, kw = _case(name)
    corners = set(np.asarray(kw.get("corners", ([], 0))[0]).tolist())
    if kw.get("boundary") == "edge_and_corner":
        count = np.bincount(f.reshape(-1), minlength=len(v))
        corners |= set(np.flatnonzero(count == 1).tolist())
    out = []
    for loop in boundary_loops(f):
        at = [i for i, p in enumerate(loop) if int(p) in corners]
        if not at:
            out.append((loop, True))
            continue
        loop = np.roll(loop, -at[0])
        at = [i - at[0] for i in at] + [len(loop)]
        ext = np.append(loop, loop[0])
        out += [(ext[s : e + 1], False) for s, e in itertools.pairwise(at)]
    return out


# ============================================================================= the oracles


def test_cubic_bspline_at_knots_is_the_boundary_limit_mask():
    rng = np.random.default_rng(0)
    c = rng.standard_normal((5, 3))
    got = cubic_bspline(c, np.arange(5.0))
    expect = (np.roll(c, 1, 0) + 4 * c + np.roll(c, -1, 0)) / 6
    np.testing.assert_allclose(got, expect, atol=1e-15)
    np.testing.assert_allclose(
        cubic_bspline(c, np.array([5.0, 7.5])), cubic_bspline(c, np.array([0.0, 2.5])), atol=1e-15
    )


def test_cubic_bspline_reproduces_lines_and_open_chains_interpolate_their_ends():
    a, b = np.array([1.0, -2, 0.5]), np.array([0.3, 0.7, -1.1])
    line = a + np.arange(6.0)[:, None] * b
    t = np.linspace(0, 5, 23)
    np.testing.assert_allclose(cubic_bspline(line, t, closed=False), a + t[:, None] * b, atol=1e-14)
    c = np.random.default_rng(1).standard_normal((4, 3))
    ends = cubic_bspline(c, np.array([0.0, 3.0]), closed=False)
    np.testing.assert_allclose(ends, c[[0, 3]], atol=1e-15)


def test_boundary_loops_follow_the_half_edges():
    (loop,) = boundary_loops(np.array([[0, 1, 2]]))
    assert loop.tolist() == [0, 1, 2]
    loops = boundary_loops(cylinder()[1])
    assert sorted(len(lp) for lp in loops) == [6, 6]


@pytest.mark.parametrize(
    "name", ["triangle", "strip", "hexagon_fan", "wedge4", "cylinder", "open_mesh"]
)
def test_oracle_at_boundary_vertices_is_the_bspline_mask(name):
    """Level-0 boundary vertex: ``(p_prev + 4 p + p_next) / 6``; interior: Loop's limit mask."""
    v, f, _ = _case(name)
    topo = MeshTopology.from_faces(f, len(v), allow_boundary=True)
    used = np.flatnonzero(topo.valence > 0)
    face = np.array([int(np.flatnonzero((f == p).any(1))[0]) for p in used])
    corner = np.argmax(f[face] == used[:, None], axis=1)
    ij = np.array(_CORNER_IJ)[corner] // _DEN
    pos, _ = dyadic_limit_sharp(
        v, f, [(int(a), int(i), int(j)) for a, (i, j) in zip(face, ij, strict=True)], 0
    )
    for p, x in zip(used, pos, strict=True):
        ring = topo.one_ring(p)
        if topo.boundary_vertex[p]:
            expect = (v[ring[0]] + 4 * v[p] + v[ring[-1]]) / 6
        else:
            centre, chi = rules.limit_weights(ring.size)
            expect = centre * v[p] + chi * v[ring].sum(0)
        np.testing.assert_allclose(x, expect, atol=1e-15)


@pytest.mark.parametrize("name", BOUNDARY_CASES + CHAIN_CASES)
def test_oracle_boundary_points_lie_on_the_bspline_of_the_boundary_polygon(name):
    v, f, kw = _case(name)
    level = 3
    den = 1 << level
    pts, expect = [], []
    for chain, closed in _boundary_chains(name):
        ring = np.append(chain, chain[0]) if closed else chain
        for k, (a, b) in enumerate(itertools.pairwise(ring)):
            fi = int(np.flatnonzero((f == a).any(1) & (f == b).any(1))[0])
            for s in range(den):
                uv = _edge_uv(f[fi], int(a), int(b), np.array([s / den]))[0]
                pts.append((fi, round(uv[0] * den), round(uv[1] * den)))
                expect.append(cubic_bspline(v[chain], np.array([k + s / den]), closed=closed)[0])
    pos, _ = dyadic_limit_sharp(v, f, pts, level, **kw)
    np.testing.assert_allclose(pos, np.array(expect), atol=1e-14 * _diag(v))


def test_oracle_single_triangle_with_edge_and_corner_is_the_flat_linear_triangle():
    v = np.array([[0.3, -0.2, 0.5], [1.4, 0.1, 0.2], [0.2, 1.1, 0.9]])
    f = np.array([[0, 1, 2]])
    pts = [(0, i, j) for i in range(9) for j in range(9 - i)]
    pos, nrm = dyadic_limit_sharp(v, f, pts, 3, boundary="edge_and_corner")
    bary = np.array([[1 - (i + j) / 8, i / 8, j / 8] for _, i, j in pts])
    np.testing.assert_allclose(pos, bary @ v, atol=1e-15)
    n = np.cross(v[1] - v[0], v[2] - v[0])
    assert _angle(nrm, n[None]).max() <= 1e-12


@pytest.mark.parametrize("k", [1, 2, 4, 5, 6])
def test_oracle_keeps_planar_meshes_planar(k):
    v, f = lattice_wedge(k, flat=True)
    pts = _reference_points(len(f))
    pos, nrm = dyadic_limit_sharp(
        v, f, [(a, i >> 2, j >> 2) for a, i, j in pts if i % 4 == 0 and j % 4 == 0], 4
    )
    assert np.abs(pos[:, 2]).max() <= 1e-15
    finite = np.isfinite(nrm).all(1)
    assert finite.mean() > 0.9
    np.testing.assert_allclose(nrm[finite], np.tile([0.0, 0, 1], (finite.sum(), 1)), atol=1e-12)


def _lattice_triangle(rows: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat affine lattice triangle (``lattice_wedge(1)``) and the faces touching its corners."""
    v, f = lattice_wedge(1, radius=rows, flat=True)
    count = np.bincount(f.reshape(-1), minlength=len(v))
    return v, f, np.isin(f, np.flatnonzero(count == 1)).any(1)


def test_oracle_reproduces_linear_functions_on_a_regular_lattice_away_from_its_corners():
    """Straight boundaries with regular (3-face) vertices and regular interiors keep an affine
    lattice affine; only the faces at the three 1-face corners are cut."""
    v, f, at_corner = _lattice_triangle()
    pts = [(a, i, j) for a in range(len(f)) for i in range(5) for j in range(5 - i)]
    pos, _ = dyadic_limit_sharp(v, f, pts, 2)
    bary = np.array([[1 - (i + j) / 4, i / 4, j / 4] for _, i, j in pts])
    linear = np.einsum("pk,pkc->pc", bary, v[f[[p[0] for p in pts]]])
    err = np.abs(pos - linear).max(1)
    away = ~at_corner[[p[0] for p in pts]]
    assert err[away].max() <= 1e-14
    assert err[~away].max() > 1e-2  # the test can tell


@pytest.mark.parametrize(
    "name",
    [
        "strip",
        "wedge5",
        "cylinder",
        "open_mesh",
        "octa_loop",
        "chain_darts",
        "cube_edges",
        "wedge3_corner",
    ],
)
def test_oracle_closed_form_tangent_masks_are_local_eigenvectors(name):
    """Loop's and the crease tangent masks against the eigenvectors of refine_sharp's local
    matrix; the eigenvalue-1 vector against limit_stencils."""
    v, f, kw = _case(name)
    x, tags = refine_tagged(v, f, 1, **kw)
    topo = tags.topology
    rule, _ = tags.classify()
    lim = limit_stencils(tags) @ x
    checked = 0
    for face in range(min(topo.num_faces, 60)):
        for c in range(3):
            p = int(topo.faces[face, c])
            ring = topo.one_ring(p)
            first = int(np.flatnonzero(ring == topo.faces[face, (c + 1) % 3])[0])
            sector, closed = vertex_sector(tags, p, first)
            pos, eig_normal = local_eigen_limit(x, tags, p, sector, closed)
            np.testing.assert_allclose(pos, lim[p], atol=1e-14)
            normal = limit_normal(x, tags, rule, p, face)
            if rule[p] in (VertexRule.SMOOTH, VertexRule.CREASE):
                assert np.isnan(normal).any() == np.isnan(eig_normal).any()
            if np.isfinite(normal).all():
                assert _angle(normal, eig_normal) <= 1e-12
                checked += 1
    assert checked > 0


def _vertex_normal(name: str, vertex: int) -> np.ndarray:
    """The oracle's normal at a control vertex, seen from its first face."""
    v, f, kw = _case(name)
    fi = int(np.flatnonzero((f == vertex).any(1))[0])
    i, j = np.array(_CORNER_IJ[int(np.flatnonzero(f[fi] == vertex)[0])]) // _DEN
    return dyadic_limit_sharp(v, f, [(fi, int(i), int(j))], 0, **kw)[1][0]


def test_oracle_has_no_normal_where_the_limit_normal_depends_on_the_direction():
    """Crease sector of 6 faces (a Jordan block at eigenvalue 1/2), corner with 3 faces
    (eigenvalue 1/2 three times), cone (tagged corner with no sharp edge)."""
    assert np.isnan(_vertex_normal("wedge6", 0)).all()
    assert np.isnan(_vertex_normal("octa_cone", 0)).all()
    assert np.isnan(
        _vertex_normal("wedge3_corner", int(_case("wedge3_corner")[2]["corners"][0][0]))
    ).all()
    assert np.isfinite(_vertex_normal("wedge5", 0)).all()


@pytest.mark.parametrize(
    "name",
    [
        "strip",
        "open_tetrahedron",
        "wedge1",
        "wedge4",
        "hexagon_fan",
        "octa_loop",
        "cube_loop",
        "chain_darts",
        "octa_corner_sharp1",
        "cylinder",
    ],
)
def test_oracle_vertex_normals_are_the_limit_of_nearby_normals(name):
    """Normals at the lattice points next to every face corner (levels 3 and 6) approach the
    vertex normal seen from that face: tangent-plane continuity, and the right sign."""
    v, f, kw = _case(name)
    angles = []
    for level in (3, 6):
        den = 1 << level
        pts = []
        for a in range(len(f)):
            for c in range(3):
                base = np.array(_CORNER_IJ[c]) // _DEN * den
                pts.append((a, *base))
                pts += [(a, *(base + np.array(d))) for d in _CORNER_STEPS[c]]
        _, nrm = dyadic_limit_sharp(v, f, pts, level, **kw)
        nrm = nrm.reshape(-1, 3, 3)
        angles.append(np.stack([_angle(nrm[:, 0], nrm[:, k]) for k in (1, 2)], 1))
    coarse, fine = angles
    assert np.isfinite(fine).all()
    assert (fine <= 0.6 * coarse + 1e-12).all()
    assert fine.max() < 0.15


@needs_osd
@pytest.mark.parametrize("name", CASES)
def test_oracle_agrees_with_opensubdiv_where_its_patches_are_exact(name):
    v, f, kw = _case(name)
    face, uv, pos, _ = reference(name)
    ref = oracle.evaluate(v, f, face, uv, isolation=8, derivatives=0, **kw)
    exact = ref["exact"]
    assert exact.mean() > 0.3
    assert np.abs(pos[exact] - ref["position"][exact]).max() <= 1e-12 * _diag(v)


# ============================================================================= LoopSurface


@pytest.mark.parametrize("name", CASES)
def test_positions_at_dyadic_points_match_the_oracle(name):
    v, _, _ = _case(name)
    face, uv, pos, _ = reference(name)
    res = evaluate(name, face, uv, order=0)
    assert np.abs(res.position.numpy() - pos).max() <= 1e-12 * _diag(v)


@pytest.mark.parametrize("name", CASES)
def test_normals_at_dyadic_points_match_the_oracle(name):
    face, uv, _, nrm = reference(name)
    finite = np.isfinite(nrm).all(1)
    res = evaluate(name, face[finite], uv[finite], order=1)
    assert _angle(res.normal.numpy(), nrm[finite]).max() <= 1e-9


@pytest.mark.parametrize("name", CASES)
def test_limit_points_are_the_oracle_vertex_limits(name):
    v, f, kw = _case(name)
    got = surface(name).limit_points(torch.from_numpy(v)).numpy()
    np.testing.assert_allclose(got, vertex_limits_sharp(v, f, **kw), rtol=0, atol=1e-12 * _diag(v))


@needs_osd
@pytest.mark.parametrize("name", CASES)
def test_positions_and_first_derivatives_agree_with_opensubdiv_where_it_is_exact(name):
    v, f, kw = _case(name)
    rng = np.random.default_rng(1)
    face = rng.integers(len(f), size=400)
    uv = _random_uv(400, rng)
    ref = oracle.evaluate(v, f, face, uv, isolation=6, derivatives=1, **kw)
    exact = ref["exact"]
    assert exact.mean() > 0.3
    res = evaluate(name, face, uv, order=1)
    assert np.abs(res.position.numpy()[exact] - ref["position"][exact]).max() <= 1e-12 * _diag(v)
    for field in ("du", "dv"):
        got, want = getattr(res, field).numpy()[exact], ref[field][exact]
        assert np.abs(got - want).max() <= 1e-10 * np.abs(want).max()


@pytest.mark.parametrize("name", BOUNDARY_CASES + CHAIN_CASES)
def test_tessellation_boundary_lies_on_the_bspline_of_the_boundary_polygon(name):
    v, _, _ = _case(name)
    level = 3
    pts, tris = surface(name).tessellate(torch.from_numpy(v), level)
    pts = pts.numpy()
    loops = boundary_loops(tris.numpy())
    on_loop = {int(p): k for k, lp in enumerate(loops) for p in lp}
    chains = _boundary_chains(name)
    total = sum(len(c) if closed else len(c) - 1 for c, closed in chains)
    assert sum(len(lp) for lp in loops) == total << level
    for chain, closed in chains:
        m = len(chain) if closed else len(chain) - 1
        curve = cubic_bspline(
            v[chain], np.arange((m << level) + (0 if closed else 1)) / (1 << level), closed=closed
        )
        start = int(np.argmin(np.linalg.norm(pts - curve[0], axis=1)))
        loop = loops[on_loop[start]]
        loop = np.roll(loop, -int(np.flatnonzero(loop == start)[0]))
        got = pts[np.append(loop, loop[0])[: len(curve)]]
        assert np.abs(got - curve).max() <= 1e-12 * _diag(v)


@pytest.mark.parametrize("name", BOUNDARY_CASES + CHAIN_CASES)
def test_boundary_edges_at_any_parameter_lie_on_the_bspline(name):
    v, f, _ = _case(name)
    rng = np.random.default_rng(2)
    faces, uvs, expect = [], [], []
    for chain, closed in _boundary_chains(name):
        ring = np.append(chain, chain[0]) if closed else chain
        for k, (a, b) in enumerate(itertools.pairwise(ring)):
            fi = int(np.flatnonzero((f == a).any(1) & (f == b).any(1))[0])
            t = np.concatenate([rng.random(3), [0.0, 1e-9, 0.5]])
            faces.append(np.full(t.size, fi))
            uvs.append(_edge_uv(f[fi], int(a), int(b), t))
            expect.append(cubic_bspline(v[chain], k + t, closed=closed))
    res = evaluate(name, np.concatenate(faces), np.concatenate(uvs), order=0)
    assert np.abs(res.position.numpy() - np.concatenate(expect)).max() <= 1e-12 * _diag(v)


CREASE_CURVES = {  # closed crease loops, and chains whose ends are corners
    "octa_loop": lambda v, f: [(np.array([0, 2, 1, 3]), True)],
    "cube_loop": lambda v, f: [(np.array([4, 5, 6, 7]), True)],
    "cube_edges": lambda v, f: [(e, False) for e in _cube_edges()],
    "chain_corners": lambda v, f: [
        (np.append(_equator_chain(v, f)[:, 0], _equator_chain(v, f)[-1, 1]), False)
    ],
}


@pytest.mark.parametrize("name", list(CREASE_CURVES))
def test_infinitely_sharp_creases_are_the_bsplines_of_their_polygons(name):
    """From both sides; a chain between corners interpolates them (cube edges stay straight)."""
    v, f, _ = _case(name)
    by_edge = _edge_faces(f)
    rng = np.random.default_rng(3)
    faces, uvs, expect = [], [], []
    for chain, closed in CREASE_CURVES[name](v, f):
        ring = np.append(chain, chain[0]) if closed else chain
        for k, (a, b) in enumerate(itertools.pairwise(ring)):
            t = np.concatenate([rng.random(3), [0.0, 0.25, 1e-9]])
            for fi in by_edge[(min(a, b), max(a, b))]:
                faces.append(np.full(t.size, fi))
                uvs.append(_edge_uv(f[fi], int(a), int(b), t))
                expect.append(cubic_bspline(v[chain], k + t, closed=closed))
    res = evaluate(name, np.concatenate(faces), np.concatenate(uvs), order=0)
    assert np.abs(res.position.numpy() - np.concatenate(expect)).max() <= 1e-12 * _diag(v)


def _shared_edge_points(name: str, rng: np.random.Generator, smooth_only: bool):
    """Points of every interior edge, as ``(face, uv)`` from each of its two faces."""
    _, f, _ = _case(name)
    tags = _tags(name)
    topo = tags.topology
    t = np.concatenate([np.arange(1, 8) / 8, rng.random(3)])
    fa, ua, fb, ub = [], [], [], []
    for (a, b), fs in _edge_faces(f).items():
        if len(fs) != 2:
            continue
        e = int(np.flatnonzero((topo.edges == [a, b]).all(1))[0])
        if smooth_only and np.isinf(tags.edge[e]):
            continue
        fa.append(np.full(t.size, fs[0]))
        fb.append(np.full(t.size, fs[1]))
        ua.append(_edge_uv(f[fs[0]], a, b, t))
        ub.append(_edge_uv(f[fs[1]], a, b, t))
    return (np.concatenate(x) for x in (fa, ua, fb, ub))


INTERIOR_EDGE_CASES = [c for c in CASES if c not in ("triangle", "triangle_corners")]


@pytest.mark.parametrize("name", INTERIOR_EDGE_CASES)
def test_positions_agree_from_both_faces_of_every_edge(name):
    v, _, _ = _case(name)
    fa, ua, fb, ub = _shared_edge_points(name, np.random.default_rng(4), smooth_only=False)
    a, b = evaluate(name, fa, ua, order=0), evaluate(name, fb, ub, order=0)
    assert np.abs(a.position.numpy() - b.position.numpy()).max() <= 1e-12 * _diag(v)


@pytest.mark.parametrize("name", [c for c in INTERIOR_EDGE_CASES if c != "cube_edges"])
def test_normals_agree_from_both_faces_of_every_smooth_or_semi_sharp_edge(name):
    fa, ua, fb, ub = _shared_edge_points(name, np.random.default_rng(5), smooth_only=True)
    a, b = evaluate(name, fa, ua), evaluate(name, fb, ub)
    assert _angle(a.normal.numpy(), b.normal.numpy()).max() <= 1e-9


def test_normals_differ_across_an_infinitely_sharp_crease():
    fa, ua, fb, ub = _shared_edge_points("octa_loop", np.random.default_rng(6), smooth_only=False)
    a, b = evaluate("octa_loop", fa, ua), evaluate("octa_loop", fb, ub)
    assert _angle(a.normal.numpy(), b.normal.numpy()).max() > 0.5


@pytest.mark.parametrize(
    "name",
    [
        "strip",
        "wedge5",
        "wedge6",
        "open_tetrahedron",
        "cube_loop",
        "chain_darts",
        "octa_loop_sharp2",
        "wedge4_semi",
        "open_mesh",
    ],
)
def test_first_derivatives_match_central_differences_inside_faces(name):
    _, f, _ = _case(name)
    rng = np.random.default_rng(7)
    face = np.repeat(np.arange(len(f)), 2)
    uv = _random_uv(face.size, rng, margin=0.1)
    res = evaluate(name, face, uv, order=1)
    h = 1e-6
    for k, field in enumerate(("du", "dv")):
        step = np.zeros(2)
        step[k] = h
        fd = (
            evaluate(name, face, uv + step, order=0).position
            - evaluate(name, face, uv - step, order=0).position
        ) / (2 * h)
        got = getattr(res, field).numpy()
        assert np.abs(got - fd.numpy()).max() <= 1e-7 * np.abs(got).max()


@pytest.mark.parametrize(
    "name", ["strip", "wedge5", "open_tetrahedron", "cube_loop", "chain_darts", "octa_loop_sharp2"]
)
def test_second_derivatives_match_central_differences_inside_faces(name):
    _, f, _ = _case(name)
    rng = np.random.default_rng(8)
    face = np.repeat(np.arange(len(f)), 2)
    uv = _random_uv(face.size, rng, margin=0.1)
    res = evaluate(name, face, uv, order=2)
    h = 1e-5
    plus = [evaluate(name, face, uv + h * np.eye(2)[k], order=1) for k in (0, 1)]
    minus = [evaluate(name, face, uv - h * np.eye(2)[k], order=1) for k in (0, 1)]
    fd = {
        "duu": (plus[0].du - minus[0].du) / (2 * h),
        "duv": (plus[1].du - minus[1].du) / (2 * h),
        "dvv": (plus[1].dv - minus[1].dv) / (2 * h),
    }
    fd_vu = (plus[0].dv - minus[0].dv) / (2 * h)
    scale = max(np.abs(getattr(res, k).numpy()).max() for k in fd)
    for k, want in fd.items():
        assert np.abs(getattr(res, k).numpy() - want.numpy()).max() <= 1e-6 * scale, k
    assert np.abs(res.duv.numpy() - fd_vu.numpy()).max() <= 1e-6 * scale


def _grad_points(name: str):
    _, f, _ = _case(name)
    rng = np.random.default_rng(9)
    face = torch.from_numpy(rng.integers(len(f), size=5))
    uv = _random_uv(5, rng, margin=0.05)
    uv[0] = [0.013, 0.004]  # deep tiles next to a corner
    return face, torch.from_numpy(uv)


@pytest.mark.parametrize("name", SMALL_CASES)
def test_gradcheck_to_vertices(name):
    v, _, _ = _case(name)
    surf = surface(name)
    face, uv = _grad_points(name)
    x = torch.from_numpy(v).requires_grad_()

    def fn(x):
        r = surf.evaluate(x, face, uv, order=1)
        return r.position, r.du, r.normal

    assert torch.autograd.gradcheck(fn, (x,), eps=1e-7, atol=1e-6, fast_mode=True)


@pytest.mark.parametrize("name", ["strip", "wedge4_semi", "chain_darts"])
def test_gradcheck_to_uv(name):
    v, _, _ = _case(name)
    surf = surface(name)
    face, uv = _grad_points(name)
    x = torch.from_numpy(v)

    def fn(uv):
        r = surf.evaluate(x, face, uv, order=2)
        return r.position, r.du, r.dv, r.normal

    assert torch.autograd.gradcheck(fn, (uv.requires_grad_(),), eps=1e-7, atol=1e-6, fast_mode=True)


@pytest.mark.parametrize("name", ["wedge5", "cube_loop", "chain_corners", "wedge4_semi"])
def test_float32_runs_and_agrees_with_float64(name):
    v, _, _ = _case(name)
    face, uv, _, _ = reference(name)
    r64 = evaluate(name, face, uv, order=1)
    r32 = evaluate(name, face, uv, order=1, dtype=torch.float32)
    assert r32.position.dtype == torch.float32 and r32.normal.dtype == torch.float32
    assert np.abs(r32.position.double().numpy() - r64.position.numpy()).max() <= 1e-5 * _diag(v)
    n32 = r32.normal.double().numpy()
    np.testing.assert_allclose(np.linalg.norm(n32, axis=1), 1.0, atol=1e-6)
    assert _angle(n32, r64.normal.numpy()).max() <= 1e-4


@pytest.mark.parametrize("name", ["wedge5", "octa_loop_sharp2", "chain_darts", "wedge2_corners"])
def test_basis_times_vertices_equals_evaluation(name):
    v, f, _ = _case(name)
    rng = np.random.default_rng(10)
    face = rng.integers(len(f), size=100)
    uv = _random_uv(100, rng)
    res = evaluate(name, face, uv, order=2)
    x = torch.from_numpy(v)
    for field in ("position", "du", "dv", "duu", "duv", "dvv"):
        w = surface(name).basis(torch.from_numpy(face), torch.from_numpy(uv), derivative=field)
        assert w.is_sparse and w.shape == (100, len(v))
        got = torch.sparse.mm(w, x)
        want = getattr(res, field)
        assert (got - want).abs().max() <= 1e-12 * max(1.0, want.abs().max().item()), field
        # The SciPy assembly (virtual vertices folded by a CSR product) gives the same map.
        csr = surface(name).basis_csr(torch.from_numpy(face), torch.from_numpy(uv), field)
        assert csr.has_sorted_indices and csr.shape == (100, len(v))
        got = torch.from_numpy(csr @ v)
        assert (got - want).abs().max() <= 1e-12 * max(1.0, want.abs().max().item()), field


@pytest.mark.parametrize("name", CASES)
def test_normals_next_to_every_vertex_are_finite_unit_and_tend_to_the_vertex_normal(name):
    """At ``1e-9`` and ``2^-40`` from every face corner, along both edges and in between: closer
    to the oracle's vertex normal (where it exists) than half the angle at ``2^-6``."""
    _, f, _ = _case(name)
    _, _, _, nrm = reference(name)
    near6 = nrm[_NUM_RANDOM:].reshape(len(f), 3, 4, 3)  # face, corner, (vertex, d1, d2, d1 + d2)
    vertex = near6[:, :, :1]
    has_normal = np.isfinite(vertex).all(-1)
    bound = 0.5 * _angle(near6[:, :, 1:], vertex) + 1e-7
    for scale in (1e-9, 2.0**-40):
        fid = np.repeat(np.arange(len(f)), 9)
        uv = np.concatenate([_near_corner(c, scale) for _ in range(len(f)) for c in range(3)])
        n = evaluate(name, fid, uv).normal.numpy().reshape(len(f), 3, 3, 3)
        assert np.isfinite(n).all()
        np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)
        ok = np.broadcast_to(has_normal, bound.shape)
        assert (_angle(n, vertex)[ok] <= bound[ok]).all(), scale


def _lone_triangle(uv: np.ndarray):
    """A lone non-planar-placed triangle with ``edge_and_corner``: its limit is the flat face."""
    v = np.array([[0.3, -0.2, 0.5], [1.4, 0.1, 0.2], [0.2, 1.1, 0.9]])
    surf = loopdiff.LoopSurface([[0, 1, 2]], boundary="edge_and_corner")
    face = torch.zeros(len(uv), dtype=torch.int64)
    return v, surf.evaluate(torch.from_numpy(v), face, torch.from_numpy(uv), order=2)


def test_single_triangle_with_edge_and_corner_is_its_flat_linear_face():
    uv = _random_uv(50, np.random.default_rng(11))
    v, r = _lone_triangle(uv)
    bary = np.column_stack([1 - uv.sum(1), uv])
    np.testing.assert_allclose(r.position.numpy(), bary @ v, atol=1e-14)
    np.testing.assert_allclose(r.du.numpy(), np.tile(v[1] - v[0], (50, 1)), atol=1e-13)
    np.testing.assert_allclose(r.dv.numpy(), np.tile(v[2] - v[0], (50, 1)), atol=1e-13)
    for field in ("duu", "duv", "dvv"):
        assert np.abs(getattr(r, field).numpy()).max() <= 1e-9, field
    n = np.cross(v[1] - v[0], v[2] - v[0])
    assert _angle(r.normal.numpy(), n[None]).max() <= 1e-12


def test_single_triangle_with_edge_and_corner_is_linear_next_to_its_corners():
    uv = np.concatenate([_near_corner(c, s) for s in (1e-9, 2.0**-40) for c in range(3)])
    v, r = _lone_triangle(uv)
    bary = np.column_stack([1 - uv.sum(1), uv])
    np.testing.assert_allclose(r.position.numpy(), bary @ v, atol=1e-14)
    np.testing.assert_allclose(r.du.numpy(), np.tile(v[1] - v[0], (len(uv), 1)), atol=1e-12)
    np.testing.assert_allclose(r.dv.numpy(), np.tile(v[2] - v[0], (len(uv), 1)), atol=1e-12)
    n = np.cross(v[1] - v[0], v[2] - v[0])
    assert _angle(r.normal.numpy(), n[None]).max() <= 1e-12


def test_single_triangle_with_edge_and_corner_has_its_derivatives_at_its_corners():
    """At the corners the derivatives exist (the patch is linear): du, dv exact, second
    derivatives 0 (up to a loose 1e-6: they are limits of tile derivatives)."""
    uv = np.array([[0.0, 0], [1, 0], [0, 1]])
    v, r = _lone_triangle(uv)
    np.testing.assert_allclose(r.position.numpy(), v, atol=1e-14)
    np.testing.assert_allclose(r.du.numpy(), np.tile(v[1] - v[0], (3, 1)), atol=1e-12)
    np.testing.assert_allclose(r.dv.numpy(), np.tile(v[2] - v[0], (3, 1)), atol=1e-12)
    for field in ("duu", "duv", "dvv"):
        assert np.abs(getattr(r, field).numpy()).max() <= 1e-6, field


def test_flat_face_bounded_by_creases_has_its_plane_normal_up_to_its_corners():
    """The cube's top square, bounded by an infinitely sharp loop, refines by itself: its limit
    is flat, so the normal is exactly +z at, and 1e-9 and 2^-40 from, its corners."""
    top = np.array([2, 3])  # faces (4, 5, 6), (4, 6, 7)
    uv = np.concatenate(
        [np.array(_CORNER_IJ, dtype=np.float64) / _DEN]
        + [_near_corner(c, s) for s in (1e-9, 2.0**-40) for c in range(3)]
    )
    face = np.repeat(top, len(uv))
    res = evaluate("cube_loop", face, np.tile(uv, (2, 1)))
    assert np.abs(res.position.numpy()[:, 2] - 1.0).max() <= 1e-15
    np.testing.assert_allclose(res.normal.numpy(), np.tile([0.0, 0, 1], (len(face), 1)), atol=1e-12)


def test_regular_lattice_reproduces_linear_functions_away_from_its_corners():
    v, f, at_corner = _lattice_triangle()
    away = np.flatnonzero(~at_corner)
    rng = np.random.default_rng(12)
    face = np.repeat(away, 4)
    uv = _random_uv(face.size, rng)
    r = loopdiff.LoopSurface(f, len(v)).evaluate(
        torch.from_numpy(v), torch.from_numpy(face), torch.from_numpy(uv), order=2
    )
    c = v[f[face]]
    bary = np.column_stack([1 - uv.sum(1), uv])
    np.testing.assert_allclose(r.position.numpy(), np.einsum("pk,pkc->pc", bary, c), atol=1e-13)
    np.testing.assert_allclose(r.du.numpy(), c[:, 1] - c[:, 0], atol=1e-12)
    np.testing.assert_allclose(r.dv.numpy(), c[:, 2] - c[:, 0], atol=1e-12)
    for field in ("duu", "duv", "dvv"):
        assert np.abs(getattr(r, field).numpy()).max() <= 1e-11


@pytest.mark.parametrize("k", [2, 4, 5])
def test_planar_open_mesh_stays_planar_with_constant_normal(k):
    v, f = lattice_wedge(k, flat=True)
    rng = np.random.default_rng(13)
    face = np.repeat(np.arange(len(f)), 4)
    uv = _random_uv(face.size, rng)
    r = loopdiff.LoopSurface(f, len(v)).evaluate(
        torch.from_numpy(v), torch.from_numpy(face), torch.from_numpy(uv), order=2
    )
    for field in ("position", "du", "dv", "duu", "duv", "dvv"):
        assert np.abs(getattr(r, field).numpy()[:, 2]).max() <= 1e-14, field
    np.testing.assert_allclose(r.normal.numpy(), np.tile([0.0, 0, 1], (face.size, 1)), atol=1e-12)


def test_batched_vertices_evaluate_each_mesh():
    v, f, _ = _case("wedge4_semi")
    surf = surface("wedge4_semi")
    rng = np.random.default_rng(14)
    face = torch.from_numpy(rng.integers(len(f), size=30))
    uv = torch.from_numpy(_random_uv(30, rng))
    x = torch.from_numpy(np.stack([v, 2 * v + 1]))
    batch = surf.evaluate(x, face, uv, order=1)
    assert batch.position.shape == (2, 30, 3)
    for b in range(2):
        single = surf.evaluate(x[b], face, uv, order=1)
        assert torch.allclose(batch.position[b], single.position, atol=1e-14)
        assert torch.allclose(batch.normal[b], single.normal, atol=1e-14)


def test_sharpness_ten_or_more_is_infinite():
    v, f, _ = _case("cube_loop")
    rng = np.random.default_rng(15)
    face = torch.from_numpy(rng.integers(len(f), size=40))
    uv = torch.from_numpy(_random_uv(40, rng))
    x = torch.from_numpy(v)
    ten = loopdiff.LoopSurface(f, creases=(TOP_LOOP, 10.0))(x, face, uv)
    inf = loopdiff.LoopSurface(f, creases=(TOP_LOOP, np.inf))(x, face, uv)
    assert torch.allclose(ten, inf, atol=1e-15)


def test_zero_sharpness_is_the_untagged_surface():
    v, f = octahedron()
    v = v + 0.05 * np.random.default_rng(16).standard_normal(v.shape)
    rng = np.random.default_rng(17)
    face = torch.from_numpy(rng.integers(len(f), size=40))
    uv = torch.from_numpy(_random_uv(40, rng))
    x = torch.from_numpy(v)
    zero = loopdiff.LoopSurface(f, creases=(OCTA_EQUATOR, 0.0), corners=([1], 0.0))(x, face, uv)
    plain = loopdiff.LoopSurface(f)(x, face, uv)
    assert torch.allclose(zero, plain, atol=1e-14)


def test_unused_vertices_keep_their_limit_and_do_not_move_the_surface():
    v, f, _ = _case("open_mesh")
    unused = np.setdiff1d(np.arange(len(v)), f)
    assert unused.size
    surf = surface("open_mesh")
    x = torch.from_numpy(v)
    np.testing.assert_array_equal(surf.limit_points(x).numpy()[unused], v[unused])
    moved = x.clone()
    moved[unused] += 10.0
    face, uv, _, _ = reference("open_mesh")
    a, b = (
        evaluate("open_mesh", face, uv, order=0),
        surf.evaluate(moved, torch.from_numpy(face), torch.from_numpy(uv)),
    )
    assert torch.equal(a.position, b.position)


# ----------------------------------------------------------------------------- errors


def test_non_manifold_edge_is_named():
    with pytest.raises(TopologyError, match=r"non-manifold edge \(0, 1\)"):
        loopdiff.LoopSurface([[0, 1, 2], [1, 0, 3], [0, 1, 4]])


def test_bow_tie_vertex_is_named():
    with pytest.raises(TopologyError, match=r"non-manifold vertex 0"):
        loopdiff.LoopSurface([[0, 1, 2], [0, 3, 4]])


def test_inconsistent_orientation_names_the_faces_and_the_edge():
    with pytest.raises(TopologyError, match=r"faces 0 and 1 both traverse edge 0 -> 1"):
        loopdiff.LoopSurface([[0, 1, 2], [0, 1, 3]])


def test_crease_that_is_not_an_edge_is_named():
    _, f = strip()
    with pytest.raises(TopologyError, match=r"crease 1 = \(0, 2\) is not an edge"):
        loopdiff.LoopSurface(f, creases=([[1, 3], [0, 2]], np.inf))


def test_corner_that_is_not_a_vertex_is_named():
    _, f = strip()
    with pytest.raises(TopologyError, match=r"corner 0 = vertex 9 is not a vertex"):
        loopdiff.LoopSurface(f, corners=([9], np.inf))
