"""MeshTopology / LoopSurface construction: valences, one-rings, patch rings, and rejections.

Oracles are independent of loopdiff: valences come from counting unique edges, ring order from
geometry (outward normals of the known meshes) or from the face list itself, and non-manifold
elements from a separate edge count / fan search written here.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from meshes import (
    high_valence_mesh,
    icosahedron,
    octahedron,
    random_closed_mesh,
    regular_torus,
    tetrahedron,
    torus_neighbours,
    undirected_edges,
    valences,
)

import loopdiff
from loopdiff import MeshTopology, TopologyError, UnsupportedTopologyError

MESH_DIR = Path(__file__).parents[2] / "shared" / "data" / "meshes"

BUILDERS = {
    "topology": lambda faces, nv=None: MeshTopology.from_faces(faces, nv),
    "surface": lambda faces, nv=None: loopdiff.LoopSurface(faces, nv),
}


@pytest.fixture(params=sorted(BUILDERS))
def build(request):
    """Both public constructors: they must validate identically."""
    return BUILDERS[request.param]


# ----------------------------------------------------------------------------- helpers


def names(msg: str, word: str, value: int) -> bool:
    """``msg`` contains ``word`` followed (within a few characters) by the number ``value``."""
    return re.search(rf"\b{word}s?\b[^0-9]{{0,4}}{value}\b", msg) is not None


def names_edge(msg: str, a: int, b: int) -> bool:
    """``msg`` names the undirected edge ``{a, b}`` as ``(a, b)`` or ``a -> b`` (any order)."""
    for x, y in ((a, b), (b, a)):
        if re.search(rf"\(\s*{x}\s*,\s*{y}\s*\)|\b{x}\s*->\s*{y}\b", msg):
            return True
    return False


def raise_invalid(build, faces, nv=None) -> str:
    """Construct, expecting a TopologyError that is *not* 'unsupported'; return its message."""
    with pytest.raises(TopologyError) as info:
        build(faces, nv)
    assert not isinstance(info.value, UnsupportedTopologyError), str(info.value)
    return str(info.value)


def face_triples(faces: np.ndarray) -> set[tuple[int, int, int]]:
    """Every face as its three cyclic rotations, so oriented membership is a set lookup."""
    out = set()
    for a, b, c in np.asarray(faces).tolist():
        out |= {(a, b, c), (b, c, a), (c, a, b)}
    return out


def bowtie_vertices(faces: np.ndarray) -> set[int]:
    """Vertices whose incident faces fall into more than one edge-connected fan."""
    incident: dict[int, list[int]] = {}
    for fi, tri in enumerate(np.asarray(faces).tolist()):
        for v in tri:
            incident.setdefault(v, []).append(fi)
    out = set()
    for v, fs in incident.items():
        parent = {f: f for f in fs}

        def find(x, parent=parent):
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        by_edge: dict[int, list[int]] = {}
        for f in fs:
            for w in faces[f]:
                if w != v:
                    by_edge.setdefault(int(w), []).append(f)
        for group in by_edge.values():
            for f in group[1:]:
                parent[find(f)] = find(group[0])
        if len({find(f) for f in fs}) > 1:
            out.add(v)
    return out


def edge_face_counts(faces: np.ndarray) -> dict[tuple[int, int], int]:
    f = np.asarray(faces)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    keys, counts = np.unique(e, axis=0, return_counts=True)
    return {(int(a), int(b)): int(c) for (a, b), c in zip(keys, counts, strict=True)}


def load_real(name: str) -> np.ndarray:
    path = MESH_DIR / f"{name}.obj"
    if not path.exists():
        pytest.skip(f"{path} not available")
    mesh = trimesh.load(path, process=False, force="mesh")
    mesh.merge_vertices()
    return np.asarray(mesh.faces), len(mesh.vertices)


# ----------------------------------------------------------------------------- valences


def test_icosahedron_has_valence_five_everywhere():
    _v, f = icosahedron()
    assert np.array_equal(MeshTopology.from_faces(f).valence, np.full(12, 5))


def test_torus_has_valence_six_everywhere():
    _v, f = regular_torus(5, 7)
    assert np.array_equal(MeshTopology.from_faces(f).valence, np.full(35, 6))


def test_tetrahedron_and_octahedron_valences():
    assert np.array_equal(MeshTopology.from_faces(tetrahedron()[1]).valence, [3] * 4)
    assert np.array_equal(MeshTopology.from_faces(octahedron()[1]).valence, [4] * 6)


def test_high_valence_apex_has_valence_n():
    _v, f = high_valence_mesh(100)
    val = MeshTopology.from_faces(f).valence
    assert val[0] == 100
    assert np.array_equal(val, valences(f))


@pytest.mark.parametrize("n", [3, 4, 20, 100])
def test_loopsurface_accepts_a_vertex_of_valence_n(n):
    _v, f = high_valence_mesh(n)
    surf = loopdiff.LoopSurface(f)
    assert surf.valence[0] == n
    assert np.array_equal(surf.extraordinary, valences(f) != 6)


def test_loopsurface_exposes_valence_and_extraordinary():
    _v, f = icosahedron()
    surf = loopdiff.LoopSurface(f)
    assert np.array_equal(surf.valence, np.full(12, 5))
    assert surf.extraordinary.all()
    assert not loopdiff.LoopSurface(regular_torus(4, 4)[1]).extraordinary.any()


def test_torus_one_ring_is_the_grid_neighbourhood():
    m, n = 5, 7
    _v, f = regular_torus(m, n)
    topo = MeshTopology.from_faces(f)
    for vid in range(m * n):
        assert sorted(topo.one_ring(vid).tolist()) == sorted(torus_neighbours(m, n, vid))


# ----------------------------------------------------------------------------- ring order


def _outward_torus(p: np.ndarray, major: float = 2.0) -> np.ndarray:
    centre = np.concatenate([p[:2] / np.linalg.norm(p[:2]) * major, [0.0]])
    return p - centre


@pytest.mark.parametrize(
    "mesh",
    [
        pytest.param(lambda: (*icosahedron(), lambda p: p), id="icosahedron"),
        pytest.param(lambda: (*octahedron(), lambda p: p), id="octahedron"),
        pytest.param(lambda: (*tetrahedron(), lambda p: p), id="tetrahedron"),
        pytest.param(lambda: (*high_valence_mesh(9, False), lambda p: p), id="bipyramid9"),
        pytest.param(lambda: (*regular_torus(6, 8), _outward_torus), id="torus"),
    ],
)
def test_one_rings_are_counter_clockwise_seen_from_outside(mesh):
    v, f, outward = mesh()
    topo = MeshTopology.from_faces(f)
    for vid in range(len(v)):
        ring = topo.one_ring(vid)
        e = v[ring] - v[vid]
        cross = np.cross(e, np.roll(e, -1, axis=0))
        assert (cross @ outward(v[vid]) > 0).all(), f"ring of vertex {vid} is not CCW: {ring}"


def test_ring_halfedges_point_to_ring_entries():
    _v, f = icosahedron()
    topo = MeshTopology.from_faces(f)
    flat = f.reshape(-1)
    dest = np.roll(f, -1, axis=1).reshape(-1)
    for vid in range(12):
        s, e = topo.ring_offsets[vid], topo.ring_offsets[vid + 1]
        hs = topo.ring_halfedge[s:e]
        assert (flat[hs] == vid).all()
        assert np.array_equal(dest[hs], topo.ring[s:e])


# ----------------------------------------------------------------------------- patch_ring

# Positions in patch_ring's output (docstring of MeshTopology.patch_ring, N = 6).
C0, R0, R1, R2, R3, R4, R5, OA1, OA2, OAB, OB1, OB2 = range(12)


def _torus_patches():
    """patch_ring of every half-edge of a 6 × 8 torus: ``(faces, (3F, 12) rings)``."""
    _v, f = regular_torus(6, 8)
    topo = MeshTopology.from_faces(f)
    return f, topo.patch_ring(np.arange(3 * len(f)))


def test_patch_ring_has_twelve_distinct_vertices_on_torus():
    f, p = _torus_patches()
    assert p.shape == (3 * len(f), 12)
    assert all(len(set(row)) == 12 for row in p.tolist())


def test_patch_ring_starts_with_the_face_corners():
    f, p = _torus_patches()
    for h, row in enumerate(p.tolist()):
        fi, k = divmod(h, 3)
        assert row[C0] == f[fi, k]
        assert row[R0] == f[fi, (k + 1) % 3]
        assert row[R1] == f[fi, (k + 2) % 3]


def test_patch_ring_one_ring_of_c0_is_ordered_ccw():
    f, p = _torus_patches()
    tris = face_triples(f)
    for row in p.tolist():
        r = row[R0 : R5 + 1]
        assert all((row[C0], r[i], r[(i + 1) % 6]) in tris for i in range(6)), row


def test_patch_ring_outer_vertices_follow_the_ring_of_c1():
    f, p = _torus_patches()
    tris = face_triples(f)
    for row in p.tolist():
        c1 = row[R0]
        ring = [row[C0], row[R5], row[OA1], row[OA2], row[OAB], row[R1]]  # CCW from c0
        assert all((c1, ring[i], ring[(i + 1) % 6]) in tris for i in range(6)), row


def test_patch_ring_outer_vertices_follow_the_ring_of_c2():
    f, p = _torus_patches()
    tris = face_triples(f)
    for row in p.tolist():
        c2 = row[R1]
        ring = [row[C0], row[R0], row[OAB], row[OB1], row[OB2], row[R2]]  # CCW from c0
        assert all((c2, ring[i], ring[(i + 1) % 6]) in tris for i in range(6)), row


def test_patch_ring_o_ab_is_across_edge_c1_c2():
    f, p = _torus_patches()
    edges = {tuple(e) for e in undirected_edges(f).tolist()}
    tris = face_triples(f)
    for row in p.tolist():
        oab, c0, c1, c2 = row[OAB], row[C0], row[R0], row[R1]
        assert (min(oab, c1), max(oab, c1)) in edges
        assert (min(oab, c2), max(oab, c2)) in edges
        assert (min(oab, c0), max(oab, c0)) not in edges
        assert (c2, c1, oab) in tris


def test_patch_ring_matches_stam_labels_of_design():
    # DESIGN.md §2.2: corners 4, 7, 8 with rings {1,2,3,5,7,8}, {3,4,6,8,10,11}, {4,5,7,9,11,12};
    # patch_ring lists Stam's labels 4, 7, 8, 5, 2, 1, 3, 6, 10, 11, 12, 9.
    f, p = _torus_patches()
    topo = MeshTopology.from_faces(f)
    rings = {4: {1, 2, 3, 5, 7, 8}, 7: {3, 4, 6, 8, 10, 11}, 8: {4, 5, 7, 9, 11, 12}}
    for row in p.tolist():
        label = dict(zip([4, 7, 8, 5, 2, 1, 3, 6, 10, 11, 12, 9], row, strict=True))
        for corner, ring in rings.items():
            assert set(topo.one_ring(label[corner]).tolist()) == {label[i] for i in ring}


@pytest.mark.parametrize("n", [3, 5, 7, 12])
def test_patch_ring_of_extraordinary_corner_has_n_plus_6_distinct_vertices(n):
    _v, f = high_valence_mesh(n)
    topo = MeshTopology.from_faces(f)
    hs = np.flatnonzero(f.reshape(-1) == 0)  # half-edges leaving the valence-n apex
    p = topo.patch_ring(hs)
    assert p.shape == (n, n + 6)
    assert all(len(set(row)) == n + 6 for row in p.tolist())
    tris = face_triples(f)
    for row in p.tolist():
        r = row[1 : n + 1]
        assert all((0, r[i], r[(i + 1) % n]) in tris for i in range(n))
        c1, c2, oa1, oa2, oab, ob1, ob2 = r[0], r[1], *row[n + 1 :]
        ring1 = [0, r[-1], oa1, oa2, oab, c2]
        ring2 = [0, c1, oab, ob1, ob2, r[2]]
        assert all((c1, ring1[i], ring1[(i + 1) % 6]) in tris for i in range(6))
        assert all((c2, ring2[i], ring2[(i + 1) % 6]) in tris for i in range(6))


def test_patch_ring_rejects_corners_of_different_valences():
    _v, f = high_valence_mesh(5)
    topo = MeshTopology.from_faces(f)
    h_apex = int(np.flatnonzero(f.reshape(-1) == 0)[0])
    h_regular = int(np.flatnonzero(topo.valence[f.reshape(-1)] == 6)[0])
    with pytest.raises(ValueError, match="valence"):
        topo.patch_ring(np.array([h_apex, h_regular]))


# ----------------------------------------------------------------------------- accepted inputs


def test_several_components_are_accepted(build):
    _, f1 = icosahedron()
    _, f2 = regular_torus(4, 5)
    _, f3 = tetrahedron()
    faces = np.concatenate([f1, f2 + 12, f3 + 32])
    build(faces)
    topo = MeshTopology.from_faces(faces)
    assert np.array_equal(topo.valence, [5] * 12 + [6] * 20 + [3] * 4)


def test_unreferenced_vertices_are_allowed(build):
    _, f = icosahedron()
    spread = 2 * f + 1  # vertices 0, 2, 4, ... and the trailing ones are used by no face
    obj = build(spread, 30)
    assert obj.num_vertices == 30
    val = MeshTopology.from_faces(spread, 30).valence
    assert np.array_equal(val[1:25:2], np.full(12, 5))
    assert (np.delete(val, np.arange(1, 25, 2)) == 0).all()


def test_torch_and_list_faces_are_accepted(build):
    _, f = octahedron()
    for faces in (torch.from_numpy(f), f.tolist(), f.astype(np.int32), f.astype(np.float64)):
        assert np.array_equal(MeshTopology.from_faces(faces).faces, f)
        build(faces)


# ----------------------------------------------------------------------------- rejections


def test_non_integer_float_index_names_the_face(build):
    msg = raise_invalid(build, [[0, 1, 2], [0, 1.5, 3], [0, 3, 1], [1, 3, 2]])
    assert names(msg, "face", 1), msg


def test_nan_index_names_the_face(build):
    msg = raise_invalid(build, [[0, 1, 2], [0, 2, 3], [0, np.nan, 1], [1, 3, 2]])
    assert names(msg, "face", 2), msg


def test_string_index_is_rejected(build):
    raise_invalid(build, [[0, 1, 2], [0, "x", 3], [0, 3, 1], [1, 3, 2]])


def test_string_index_names_the_face(build):
    msg = raise_invalid(build, [[0, 1, 2], [0, "x", 3], [0, 3, 1], [1, 3, 2]])
    assert names(msg, "face", 1), msg


def test_none_index_is_rejected(build):
    raise_invalid(build, [[0, 1, 2], [0, None, 3], [0, 3, 1], [1, 3, 2]])


def test_none_index_names_the_face_and_is_not_called_ragged(build):
    msg = raise_invalid(build, [[0, 1, 2], [0, None, 3], [0, 3, 1], [1, 3, 2]])
    assert "ragged" not in msg, msg
    assert names(msg, "face", 1), msg


def test_negative_index_names_the_face(build):
    _, f = octahedron()
    f = f.copy()
    f[5, 2] = -1
    msg = raise_invalid(build, f)
    assert names(msg, "face", 5), msg
    assert "-1" in msg and "negative" in msg, msg


def test_out_of_range_index_names_the_face_and_num_vertices(build):
    _, f = octahedron()
    f = f.copy()
    f[6, 0] = 6
    msg = raise_invalid(build, f, 6)
    assert names(msg, "face", 6), msg
    assert re.search(r"\b6\b.*num_vertices|num_vertices\D*6\b", msg), msg


@pytest.mark.filterwarnings("ignore:invalid value encountered in cast:RuntimeWarning")
@pytest.mark.parametrize(
    "faces",
    [
        np.array([[0, 1, 2], [0, 1e20, 3]], dtype=np.float64),
        np.array([[0, 1, 2], [0, 2**64 - 1, 3]], dtype=np.uint64),
    ],
    ids=["float1e20", "uint64max"],
)
def test_huge_index_is_reported_out_of_range_not_negative(faces):
    with pytest.raises(TopologyError) as info:
        MeshTopology.from_faces(faces, 4)
    msg = str(info.value)
    assert names(msg, "face", 1), msg
    assert "negative" not in msg, msg


def test_quad_faces_are_rejected_as_non_triangles(build):
    msg = raise_invalid(build, np.array([[0, 1, 2, 3], [3, 2, 1, 0]]))
    assert "triangle" in msg and "4" in msg, msg


def test_ragged_face_list_is_rejected(build):
    raise_invalid(build, [[0, 1, 2], [0, 2, 3, 4], [0, 3, 1], [1, 3, 2]])


def test_ragged_face_list_names_the_face(build):
    msg = raise_invalid(build, [[0, 1, 2], [0, 2, 3, 4], [0, 3, 1], [1, 3, 2]])
    assert names(msg, "face", 1), msg


@pytest.mark.parametrize(
    "faces", [[], np.zeros((0, 3), dtype=np.int64)], ids=["empty-list", "empty-array"]
)
def test_empty_faces_are_rejected(build, faces):
    raise_invalid(build, faces)


def test_empty_face_array_says_empty(build):
    msg = raise_invalid(build, np.zeros((0, 3), dtype=np.int64))
    assert "empty" in msg, msg


def test_degenerate_face_is_named(build):
    _, f = octahedron()
    f = f.copy()
    f[3] = [f[3, 0], f[3, 1], f[3, 0]]
    msg = raise_invalid(build, f)
    assert names(msg, "face", 3) and "degenerate" in msg, msg


def test_nonmanifold_edge_is_named(build):
    _, f = tetrahedron()
    a, b = int(f[0, 0]), int(f[0, 1])
    faces = np.concatenate([f, [[a, b, 4]]])  # a third face on edge (a, b)
    msg = raise_invalid(build, faces)
    assert "non-manifold edge" in msg and names_edge(msg, a, b), msg


def test_nonmanifold_edge_of_closed_sheets_is_named(build):
    # Three closed tetrahedra sharing edge (0, 1): a "book" without any boundary edge.
    faces = []
    for k in range(3):
        p, q = 2 + 2 * k, 3 + 2 * k
        faces += [[0, 1, p], [1, 0, q], [0, p, q], [1, q, p]]
    msg = raise_invalid(build, np.array(faces))
    assert "non-manifold edge" in msg and names_edge(msg, 0, 1), msg


def test_bowtie_vertex_is_named(build):
    _, f = tetrahedron()
    other = f + 4
    other[other == 4] = 0  # second tetrahedron glued at vertex 0
    msg = raise_invalid(build, np.concatenate([f, other]))
    assert "non-manifold vertex" in msg and names(msg, "vertex", 0), msg


def test_open_bowtie_vertex_is_named_before_boundary(build):
    msg = raise_invalid(build, np.array([[0, 1, 2], [0, 3, 4]]))
    assert "non-manifold vertex" in msg and names(msg, "vertex", 0), msg


def test_inconsistent_orientation_names_the_flipped_face(build):
    _, f = octahedron()
    f = f.copy()
    f[3] = f[3, ::-1]
    msg = raise_invalid(build, f)
    assert "orientation" in msg, msg
    assert re.search(r"faces?\b[^.;]*\b3\b", msg), msg


def test_closed_topology_rejects_a_boundary_and_names_a_boundary_edge():
    """``MeshTopology`` is closed-only unless asked; ``LoopSurface`` evaluates open meshes."""
    _, f = octahedron()
    removed = f[2]
    with pytest.raises(UnsupportedTopologyError) as info:
        MeshTopology.from_faces(np.delete(f, 2, axis=0))
    msg = str(info.value)
    assert "boundar" in msg, msg
    assert any(names_edge(msg, int(removed[i]), int(removed[(i + 1) % 3])) for i in range(3)), msg


def test_valence_two_vertex_is_named(build):
    _, ico = icosahedron()
    pillow = np.array([[12, 13, 14], [12, 14, 13]])  # two triangles back to back
    msg = raise_invalid(build, np.concatenate([ico, pillow]))
    assert "valence 2" in msg, msg
    assert any(names(msg, "vertex", v) for v in (12, 13, 14)), msg


def test_errors_are_value_errors():
    assert issubclass(TopologyError, ValueError)
    assert issubclass(UnsupportedTopologyError, TopologyError)


# ----------------------------------------------------------------------------- property-based

MESH_SETTINGS = settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


@MESH_SETTINGS
@given(seed=st.integers(0, 2**31 - 1), flips=st.integers(0, 250))
def test_random_closed_mesh_is_accepted_with_edge_count_valences(seed, flips):
    v, f = random_closed_mesh(seed, flips)
    surf = loopdiff.LoopSurface(f, len(v))
    assert np.array_equal(surf.valence, valences(f, len(v)))


@MESH_SETTINGS
@given(seed=st.integers(0, 2**31 - 1), flips=st.integers(0, 250))
def test_random_closed_mesh_rings_are_ccw_face_fans(seed, flips):
    v, f = random_closed_mesh(seed, flips)
    topo = MeshTopology.from_faces(f, len(v))
    tris = face_triples(f)
    for vid in range(len(v)):
        r = topo.one_ring(vid).tolist()
        assert all((vid, r[i], r[(i + 1) % len(r)]) in tris for i in range(len(r)))


def test_random_closed_mesh_reaches_valences_3_to_20():
    # Guards the generator the property tests rely on.
    seen = set()
    for seed in range(4):
        seen |= set(valences(random_closed_mesh(seed, 250)[1]).tolist())
    assert {3, 20} <= seen


CORRUPTIONS = ["duplicate", "flip", "delete", "out_of_range", "degenerate", "glue"]


def corrupt(kind: str, faces: np.ndarray, nv: int, fi: int, vi: int):
    """Apply one corruption; return (faces, num_vertices, expected class, message check)."""
    f = faces.copy()
    tri = [int(x) for x in f[fi]]
    if kind == "duplicate":
        f = np.concatenate([f, f[fi : fi + 1]])
        return (
            f,
            nv,
            TopologyError,
            lambda m: (
                "non-manifold edge" in m
                and any(names_edge(m, tri[i], tri[(i + 1) % 3]) for i in range(3))
            ),
        )
    if kind == "flip":
        f[fi] = f[fi, ::-1]
        return (
            f,
            nv,
            TopologyError,
            lambda m: "orientation" in m and bool(re.search(rf"faces?\b[^.;]*\b{fi}\b", m)),
        )
    if kind == "delete":
        f = np.delete(f, fi, axis=0)
        return f, nv, UnsupportedTopologyError, lambda m: "boundar" in m
    if kind == "out_of_range":
        f[fi, vi % 3] = nv + vi
        return f, nv, TopologyError, lambda m: names(m, "face", fi)
    if kind == "degenerate":
        f[fi, 1] = f[fi, 0]
        return f, nv, TopologyError, lambda m: "degenerate" in m and names(m, "face", fi)
    if kind == "glue":
        g = vi % nv
        other = f + nv
        other[other == g + nv] = g
        return (
            np.concatenate([f, other]),
            2 * nv,
            TopologyError,
            lambda m: "non-manifold vertex" in m and names(m, "vertex", g),
        )
    raise AssertionError(kind)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    flips=st.integers(0, 200),
    kind=st.sampled_from(CORRUPTIONS),
    pick=st.integers(0, 10**6),
    vi=st.integers(0, 10**6),
)
def test_corrupted_mesh_raises_the_error_of_its_corruption(seed, flips, kind, pick, vi):
    v, f = random_closed_mesh(seed, flips, subdivisions=1)
    faces, nv, expected, message_ok = corrupt(kind, f, len(v), pick % len(f), vi)
    for name, construct in BUILDERS.items():
        if kind == "delete" and name == "surface":
            construct(faces, nv)  # an open mesh: evaluated, not rejected
            continue
        with pytest.raises(TopologyError) as info:
            construct(faces, nv)
        err = info.value
        if expected is UnsupportedTopologyError:
            assert isinstance(err, UnsupportedTopologyError), f"{kind}: {err}"
        else:
            assert not isinstance(err, UnsupportedTopologyError), f"{kind}: {err}"
        assert message_ok(str(err)), f"{kind}: {err}"


# ----------------------------------------------------------------------------- real data


@pytest.mark.data
@pytest.mark.parametrize("name", ["suzanne", "beetle"])
def test_real_mesh_with_nonmanifold_edge_reports_that_edge(name):
    faces, nv = load_real(name)
    counts = edge_face_counts(faces)
    with pytest.raises(TopologyError) as info:
        loopdiff.LoopSurface(faces, nv)
    msg = str(info.value)
    assert not isinstance(info.value, UnsupportedTopologyError), msg
    assert "non-manifold edge" in msg, msg
    bad = [e for e, c in counts.items() if c > 2 and names_edge(msg, *e)]
    assert bad, f"{name}: named edge is not shared by > 2 faces: {msg}"


@pytest.mark.data
def test_teapot_reports_a_bowtie_vertex_before_its_boundary():
    faces, nv = load_real("teapot")
    with pytest.raises(TopologyError) as info:
        loopdiff.LoopSurface(faces, nv)
    msg = str(info.value)
    assert not isinstance(info.value, UnsupportedTopologyError), msg
    m = re.search(r"non-manifold vertex (\d+)", msg)
    assert m and int(m.group(1)) in bowtie_vertices(faces), msg


@pytest.mark.data
def test_teapot_bowtie_vertex_is_named_when_boundaries_are_allowed():
    faces, nv = load_real("teapot")
    with pytest.raises(TopologyError) as info:
        MeshTopology.from_faces(faces, nv, allow_boundary=True)
    msg = str(info.value)
    m = re.search(r"non-manifold vertex (\d+)", msg)
    assert m and int(m.group(1)) in bowtie_vertices(faces), msg
