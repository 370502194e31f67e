"""``loopdiff.repair_mesh``: one test per kind of repair, then the real meshes of ../shared/data.

Oracles are independent of the repair code: areas and signed volumes from numpy, edge counts and
bow-ties from the helpers of ``test_topology``, validity from ``MeshTopology`` (which the repair
must satisfy, not imitate), and the known meshes of ``meshes.py`` as the expected answers.
"""

from __future__ import annotations

import doctest
from pathlib import Path

import numpy as np
import pytest
import trimesh
from meshes import icosahedron, orient_outward, signed_volume, tetrahedron

import loopdiff
import loopdiff.repair
from loopdiff import MeshTopology
from loopdiff.repair import repair_mesh

MESH_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes"


# ----------------------------------------------------------------------------- helpers


def area(vertices: np.ndarray, faces: np.ndarray) -> float:
    p = np.asarray(vertices)[np.asarray(faces)]
    return float(np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum() / 2)


def edge_face_counts(faces: np.ndarray) -> np.ndarray:
    f = np.asarray(faces)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)[1]


def oriented_faces(faces: np.ndarray) -> set[tuple[int, int, int]]:
    """Faces as rotation-normalised triples (smallest vertex first), so orientation counts."""
    out = set()
    for tri in np.asarray(faces).tolist():
        k = tri.index(min(tri))
        out.add(tuple(tri[k:] + tri[:k]))
    return out


def assert_manifold(fixed) -> MeshTopology:
    """The repaired mesh is manifold and consistently oriented (boundaries allowed)."""
    assert fixed.report.problem is None, fixed.report.problem
    assert (edge_face_counts(fixed.faces) <= 2).all()
    assert np.isfinite(fixed.vertices).all()
    return MeshTopology.from_faces(fixed.faces, len(fixed.vertices), allow_boundary=True)


def soup(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every face with its own three vertices (what an STL file holds)."""
    return vertices[faces].reshape(-1, 3), np.arange(3 * len(faces)).reshape(-1, 3)


@pytest.fixture
def ico() -> tuple[np.ndarray, np.ndarray]:
    return icosahedron()


# ----------------------------------------------------------------------------- a valid mesh


def test_valid_mesh_is_left_alone(ico):
    v, f = ico
    fixed = repair_mesh(v, f)
    np.testing.assert_array_equal(fixed.vertices, v)
    np.testing.assert_array_equal(fixed.faces, f)
    assert not any(fixed.report.counts().values())
    assert fixed.report.loop_surface_ready


def test_repair_is_idempotent(ico):
    v, f = soup(*ico)
    once = repair_mesh(v, f)
    twice = repair_mesh(once.vertices, once.faces)
    np.testing.assert_array_equal(twice.faces, once.faces)
    assert not any(twice.report.counts().values())


# ----------------------------------------------------------------------------- vertices


def test_exact_duplicate_vertices_are_merged_and_area_is_kept(ico):
    v, f = ico
    sv, sf = soup(v, f)
    fixed = repair_mesh(sv, sf)
    assert fixed.report.counts()["merged_vertices"] == len(sv) - len(v)
    assert len(fixed.vertices) == len(v)
    assert fixed.report.max_merge_distance == 0.0
    assert area(fixed.vertices, fixed.faces) == pytest.approx(area(v, f), rel=1e-12)
    assert fixed.report.loop_surface_ready
    loopdiff.LoopSurface(fixed.faces)


def test_near_duplicates_merge_within_the_tolerance_only(ico):
    v, f = ico
    sv, sf = soup(v, f)
    diag = np.linalg.norm(v.max(0) - v.min(0))
    rng = np.random.default_rng(0)
    noisy = sv + rng.uniform(-1, 1, sv.shape) * 1e-12 * diag
    merged = repair_mesh(noisy, sf, merge_tolerance=1e-9)
    assert len(merged.vertices) == len(v) and merged.report.loop_surface_ready
    assert 0 < merged.report.max_merge_distance < 1e-9 * diag
    exact = repair_mesh(noisy, sf, merge_tolerance=0.0)  # the soup stays a soup
    assert len(exact.vertices) == len(sv)
    assert exact.report.components == len(f) and exact.report.boundary_edges == 3 * len(f)


def test_merge_keeps_the_lowest_id_and_its_position():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 1e-14]])
    fixed = repair_mesh(v, [[0, 3, 2]])
    assert fixed.report.merged == [(3, 1)]
    np.testing.assert_array_equal(fixed.vertices, v[:3])
    np.testing.assert_array_equal(fixed.vertex_source, [0, 1, 2])


def test_texture_seams_of_an_obj_are_merged_by_position(tmp_path, ico):
    v, f = ico
    # Every face corner gets its own texture coordinate, so trimesh splits every vertex.
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in v]
    lines += [f"vt {(k % 7) / 7:.3f} {(k % 5) / 5:.3f}" for k in range(3 * len(f))]
    lines += [
        "f " + " ".join(f"{f[i, j] + 1}/{3 * i + j + 1}" for j in range(3)) for i in range(len(f))
    ]
    (tmp_path / "seams.obj").write_text("\n".join(lines) + "\n")
    lv, lf = loopdiff.load_mesh(tmp_path / "seams.obj")
    assert len(lv) > len(v)  # the loader did split at the seams
    fixed = repair_mesh(lv, lf)
    assert len(fixed.vertices) == len(v) and fixed.report.loop_surface_ready


def test_unreferenced_vertices_are_removed(ico):
    v, f = ico
    extra = np.concatenate([v[:3] + 5.0, v])  # three unused vertices in front
    fixed = repair_mesh(extra, f + 3)
    assert fixed.report.unreferenced_vertices == [0, 1, 2]
    np.testing.assert_array_equal(fixed.faces, f)
    np.testing.assert_array_equal(fixed.vertex_source, np.arange(3, len(extra)))


# ----------------------------------------------------------------------------- faces


def test_face_with_a_repeated_vertex_is_dropped(ico):
    v, f = ico
    fixed = repair_mesh(v, np.concatenate([f, [[4, 4, 7]]]))
    assert fixed.report.dropped_faces["repeated_vertex"] == [len(f)]
    np.testing.assert_array_equal(fixed.faces, f)


def test_needle_collapsed_by_merging_is_dropped(ico):
    v, f = ico
    # Face 0's corner 1 gets a coincident copy: the face (a, b', c) with b' = b is a needle
    # once merged, and the neighbours keep the original b.
    v2 = np.concatenate([v, v[f[0, 1]][None]])
    f2 = np.concatenate([f, [[f[0, 0], f[0, 1], len(v)]]])
    fixed = repair_mesh(v2, f2)
    assert fixed.report.dropped_faces["repeated_vertex"] == [len(f)]
    assert fixed.report.loop_surface_ready


def test_face_with_a_non_finite_vertex_is_dropped():
    v, f = tetrahedron()
    v2 = np.concatenate([v, [[np.nan, 0, 0]]])
    fixed = repair_mesh(v2, np.concatenate([f, [[0, 1, 4]]]))
    assert fixed.report.dropped_faces["non_finite"] == [len(f)]
    assert fixed.report.unreferenced_vertices == [4]
    assert np.isfinite(fixed.vertices).all() and fixed.report.loop_surface_ready


def test_duplicate_faces_collapse_to_one(ico):
    v, f = ico
    rotated = f[[3, 3, 9]][:, [1, 2, 0]]  # same orientation, other starting corner
    fixed = repair_mesh(v, np.concatenate([f, rotated]))
    assert sorted(fixed.report.dropped_faces["duplicate"]) == [len(f), len(f) + 1, len(f) + 2]
    np.testing.assert_array_equal(fixed.faces, f)


def test_face_and_its_reverse_cancel_when_they_bound_nothing(ico):
    v, f = ico
    # A two-sided flap hanging off edge (f0[0], f0[1]): both sides cancel.
    a, b = f[0, 0], f[0, 1]
    tip = v[a] + v[b]  # outside the icosahedron
    v2 = np.concatenate([v, tip[None]])
    flap = [[a, b, len(v)], [b, a, len(v)]]
    fixed = repair_mesh(v2, np.concatenate([f, flap]))
    assert fixed.report.dropped_faces["reversed_pair"] == [len(f), len(f) + 1]
    assert fixed.report.unreferenced_vertices == [len(v)]
    np.testing.assert_array_equal(fixed.faces, f)


def test_stray_reversed_copy_on_a_closed_mesh_keeps_the_consistent_face(ico):
    v, f = ico
    fixed = repair_mesh(v, np.concatenate([f, f[[5]][:, ::-1]]))
    assert fixed.report.dropped_faces["duplicate"] == [len(f)]
    assert fixed.report.dropped_faces["reversed_pair"] == []
    np.testing.assert_array_equal(fixed.faces, f)
    assert fixed.report.loop_surface_ready


def test_wall_between_two_closed_parts_cancels_into_one_closed_surface():
    # Two unit cubes sharing the square x = 1; each is closed, so the wall appears twice.
    left = trimesh.creation.box(extents=(1, 1, 1))
    left.apply_translation((0.5, 0.5, 0.5))
    # The mirror image through x = 1, so both copies of the wall have the same triangles.
    right_vertices = left.vertices * [-1, 1, 1] + [2, 0, 0]
    v = np.concatenate([left.vertices, right_vertices])
    f = np.concatenate([left.faces, left.faces[:, ::-1] + len(left.vertices)])
    fixed = repair_mesh(v, f)
    assert len(fixed.report.dropped_faces["reversed_pair"]) == 4  # 2 wall triangles, twice
    assert fixed.report.loop_surface_ready
    assert area(fixed.vertices, fixed.faces) == pytest.approx(10.0, rel=1e-12)  # a 2x1x1 box
    assert signed_volume(fixed.vertices, fixed.faces) == pytest.approx(2.0, rel=1e-12)


def test_zero_area_cap_is_flipped_away(ico):
    v, f = ico
    # Split edge (a, b) of face 0 at its midpoint m on face 0's side only and close the slit
    # with the cap (b, m, a): a closed mesh with a zero-area face.
    a, b, x = f[0]
    m = len(v)
    v2 = np.concatenate([v, ((v[a] + v[b]) / 2)[None]])
    f2 = np.concatenate([f[1:], [[a, m, x], [m, b, x], [b, m, a]]])
    assert area(v2, f2[-1:]) < 1e-15
    fixed = repair_mesh(v2, f2)
    assert len(fixed.report.flipped_edges) == 1 and fixed.report.flipped_edges[0][0] == len(f2) - 1
    assert fixed.report.dropped_faces["zero_area"] == []
    assert len(fixed.faces) == len(f2) and fixed.report.loop_surface_ready
    assert area(fixed.vertices, fixed.faces) == pytest.approx(area(v, f), rel=1e-12)
    p = fixed.vertices[fixed.faces]
    twice_area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    assert twice_area.min() > 1e-3  # no flat face left
    loopdiff.LoopSurface(fixed.faces)


def test_zero_area_cap_on_a_boundary_edge_is_dropped():
    # Triangle (0, 1, 2) split at the midpoint 3 of edge (0, 1); the cap (0, 1, 3) has the
    # boundary edge (0, 1) as its longest edge, so there is nothing to flip with.
    v = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [1, 0, 0.0]])
    f = np.array([[0, 3, 2], [3, 1, 2], [0, 1, 3]])
    fixed = repair_mesh(v, f)
    assert fixed.report.dropped_faces["zero_area"] == [2]
    np.testing.assert_array_equal(fixed.faces, f[:2])
    assert fixed.report.boundary_edges == 4 and fixed.report.boundary_loops == 1
    assert_manifold(fixed)


# ----------------------------------------------------------------------------- non-manifold


def two_tetrahedra(shared: int) -> tuple[np.ndarray, np.ndarray]:
    """Two tetrahedra touching in ``shared`` (1 or 2) vertices, each with its own copies."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0.3], [0.4, 0.3, 1.0]])
    f = orient_outward(v, np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]))
    # A point reflection through vertex 0 touches only there; a half turn about the x axis
    # touches along edge (0, 1).  Both keep the coordinates of the fixed vertices exact.
    other = -v if shared == 1 else v * [1, -1, -1]
    return np.concatenate([v, other]), np.concatenate([f, f + len(v)])


def test_bowtie_vertex_is_split_into_one_copy_per_fan():
    v, f = two_tetrahedra(shared=1)
    fixed = repair_mesh(v, f)
    assert fixed.report.merged == [(4, 0)]  # the two copies of the shared vertex
    assert fixed.report.split_vertices == [0] and fixed.report.vertex_copies == 1
    assert len(fixed.vertices) == 8 and fixed.report.components == 2
    assert fixed.report.loop_surface_ready
    np.testing.assert_array_equal(fixed.vertices, v[fixed.vertex_source])
    loopdiff.LoopSurface(fixed.faces)


def test_non_manifold_edge_between_two_closed_parts_separates_them():
    v, f = two_tetrahedra(shared=2)
    before = repair_mesh(v, f, merge_tolerance=0)  # the merge makes edge (0, 1) non-manifold
    assert before.report.merged == [(4, 0), (5, 1)]
    assert before.report.non_manifold_edges == [(0, 1)]
    assert sorted(before.report.split_vertices) == [0, 1]
    assert before.report.components == 2 and before.report.loop_surface_ready
    assert area(before.vertices, before.faces) == pytest.approx(area(v, f), rel=1e-12)
    assert signed_volume(before.vertices, before.faces) == pytest.approx(
        signed_volume(v, f), rel=1e-12
    )


def test_fin_on_an_edge_is_peeled_off_a_closed_surface(ico):
    v, f = ico
    a, b = f[0, 0], f[0, 1]
    v2 = np.concatenate([v, (2 * (v[a] + v[b]))[None]])
    fixed = repair_mesh(v2, np.concatenate([f, [[a, b, len(v)]]]))
    assert fixed.report.non_manifold_edges == [tuple(sorted((int(a), int(b))))]
    assert fixed.report.dropped_faces["non_manifold"] == []
    assert_manifold(fixed)
    # The icosahedron stays closed and whole; the fin is a triangle of its own.
    assert fixed.report.components == 2
    assert fixed.report.boundary_edges == 3 and fixed.report.boundary_loops == 1
    body = fixed.faces[fixed.face_source < len(f)]
    assert (edge_face_counts(body) == 2).all() and len(body) == len(f)


def test_three_sheets_on_one_edge_all_become_manifold():
    # Three triangles of three different sheets sharing edge (0, 1): none is glued.
    v = np.array(
        [[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -0.5, 0.8], [0.5, -0.5, -0.8]], dtype=float
    )
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    fixed = repair_mesh(v, f)
    assert fixed.report.non_manifold_edges == [(0, 1)]
    assert_manifold(fixed)
    assert fixed.report.faces_out + len(fixed.report.dropped_faces["non_manifold"]) == 3


def test_two_parts_of_one_surface_touching_along_an_edge_come_apart():
    # Move the antipodal copy of an edge onto the edge: four faces of one sheet share it, and
    # only the pairing that closes each vertex's fan separates the two parts again.
    m = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.array(m.vertices), np.array(m.faces)
    a, b = f[0, :2]
    far = [int(np.argmin(np.linalg.norm(v + v[i], axis=1))) for i in (a, b)]
    v[far] = v[[a, b]]
    fixed = repair_mesh(v, f)
    merged = sorted((min(int(a), far[0]), min(int(b), far[1])))  # the lower id survives
    assert fixed.report.non_manifold_edges == [tuple(merged)]
    assert sorted(fixed.report.split_vertices) == merged
    assert not any(fixed.report.dropped_faces.values())
    assert len(fixed.vertices) == len(v) and fixed.report.loop_surface_ready


@pytest.mark.parametrize("seed", [*range(12), 93])  # 93 ends in the drop fallback
def test_random_vertex_identifications_always_end_manifold(seed):
    # Glue random vertex pairs of a sphere by position (bow-ties, non-manifold edges, needles,
    # duplicate faces) and reverse a few faces: the result must be a valid (open) manifold.
    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(subdivisions=1)
    v, f = np.array(m.vertices), np.array(m.faces)
    for i, j in rng.integers(0, len(v), (int(rng.integers(1, 8)), 2)):
        v[j] = v[i]
    flip = rng.random(len(f)) < 0.1
    f[flip] = f[flip][:, ::-1]
    fixed = repair_mesh(v, f)
    if fixed.report.non_orientable_components:
        assert "orientation" in fixed.report.problem
    else:
        assert_manifold(fixed)
    assert bool(fixed.report.dropped_faces["non_manifold"]) == (seed == 93)


# ----------------------------------------------------------------------------- orientation


def test_flipped_face_is_turned_back(ico):
    v, f = ico
    bad = f.copy()
    bad[[5, 17]] = bad[[5, 17]][:, ::-1]
    fixed = repair_mesh(v, bad)
    assert fixed.report.flipped_faces == [5, 17]
    assert oriented_faces(fixed.faces) == oriented_faces(f)
    loopdiff.LoopSurface(fixed.faces)


def test_inward_closed_mesh_is_turned_outward(ico):
    v, f = ico
    fixed = repair_mesh(v, f[:, ::-1])
    assert len(fixed.report.flipped_faces) == len(f)
    assert signed_volume(fixed.vertices, fixed.faces) > 0


def test_soup_with_random_orientation_becomes_the_closed_mesh(ico):
    v, f = ico
    rng = np.random.default_rng(3)
    sv, sf = soup(v, f)
    flip = rng.random(len(sf)) < 0.4
    sf[flip] = sf[flip][:, ::-1]
    perm = rng.permutation(len(sf))
    fixed = repair_mesh(sv, sf[perm])
    assert fixed.report.loop_surface_ready and len(fixed.vertices) == len(v)
    assert signed_volume(fixed.vertices, fixed.faces) == pytest.approx(signed_volume(v, f))
    assert sorted(fixed.report.flipped_faces) == sorted(np.flatnonzero(flip[perm]).tolist())


def test_open_component_keeps_the_majority_orientation():
    # A fan of four triangles around vertex 0, one of them reversed.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.0]])
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 3], [0, 4, 1]])
    fixed = repair_mesh(v, f)
    assert fixed.report.flipped_faces == [2]
    assert_manifold(fixed)


def moebius_strip(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    t = 2 * np.pi * np.arange(n) / n
    top, bottom = [], []
    for s, out in ((0.3, top), (-0.3, bottom)):
        out.extend(
            np.stack(
                [
                    (1 + s * np.cos(t / 2)) * np.cos(t),
                    (1 + s * np.cos(t / 2)) * np.sin(t),
                    s * np.sin(t / 2),
                ],
                axis=1,
            )
        )
    v = np.concatenate([top, bottom])
    faces = []
    for i in range(n):
        j = (i + 1) % n
        ti, bi = i, n + i
        tj, bj = (j, n + j) if j else (n, 0)  # the half twist swaps the two sides
        faces += [[ti, bi, bj], [ti, bj, tj]]
    return v, np.array(faces)


def test_moebius_strip_is_reported_non_orientable():
    v, f = moebius_strip()
    fixed = repair_mesh(v, f)
    assert len(fixed.report.non_orientable_components) == 1
    assert fixed.report.problem is not None and "orientation" in fixed.report.problem
    assert not fixed.report.loop_surface_ready
    assert "non-orientable components: 1" in fixed.report.summary()


def test_mesh_of_degenerate_faces_only_leaves_nothing():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]])  # collinear: zero area, nothing to flip
    fixed = repair_mesh(v, [[0, 1, 2], [0, 0, 1]])
    assert fixed.faces.shape == (0, 3) and fixed.vertices.shape == (0, 3)
    assert fixed.report.problem == "no faces left" and not fixed.report.loop_surface_ready


# ----------------------------------------------------------------------------- report


def test_report_counts_add_up(ico):
    v, f = soup(*ico)
    v = np.concatenate([v, [[9.0, 9, 9]]])
    fixed = repair_mesh(v, np.concatenate([f, f[:2]]))
    r = fixed.report
    c = r.counts()
    assert r.vertices_out == (
        r.vertices_in - c["merged_vertices"] - c["unreferenced_vertices"] + c["vertex_copies"]
    )
    dropped = sum(v for k, v in c.items() if k.startswith("dropped_"))
    assert r.faces_out == r.faces_in - dropped
    d = r.to_dict()
    assert d["counts"] == c and d["changes"]["dropped_faces"]["duplicate"] == [len(f), len(f) + 1]
    assert "dropped duplicate faces: 2" in r.summary()


def test_docstring_examples_run():
    assert doctest.testmod(loopdiff.repair).failed == 0


@pytest.mark.parametrize(
    ("faces", "match"),
    [
        (np.zeros((0, 3), dtype=int), "empty"),
        (np.array([[0, 1]]), "triangles"),
        (np.array([[0, 1, 9]]), "face 0"),
        (np.array([[0.0, 1, 2]]), "integers"),
    ],
)
def test_bad_input_is_a_value_error(faces, match):
    v = np.eye(3)
    with pytest.raises(ValueError, match=match):
        repair_mesh(v, faces)


def test_negative_tolerance_is_rejected(ico):
    with pytest.raises(ValueError, match="merge_tolerance"):
        repair_mesh(*ico, merge_tolerance=-1)


# ----------------------------------------------------------------------------- real meshes

# name: whether the repaired mesh is closed
REAL = {
    "spot": True,
    "teapot": False,
    "beetle": False,
    "suzanne": False,
}


@pytest.mark.data
@pytest.mark.parametrize("name", sorted(REAL))
def test_real_mesh_becomes_manifold_with_its_geometry(name):
    path = MESH_DIR / f"{name}.obj"
    if not path.exists():
        pytest.skip(f"{path} not found (see ../shared/data)")
    v, f = loopdiff.load_mesh(path)
    fixed = repair_mesh(v, f)
    r = fixed.report
    topo = assert_manifold(fixed)
    assert r.non_orientable_components == []
    assert r.closed == REAL[name] and r.loop_surface_ready
    loopdiff.LoopSurface(fixed.faces, len(fixed.vertices))  # open results evaluate too
    if not r.closed:
        assert topo.boundary_vertex.any() and r.boundary_loops > 0
    # Positions are input positions; the faces that stay cover the same surface.
    np.testing.assert_array_equal(fixed.vertices, v[fixed.vertex_source])
    kept = area(v, f[fixed.face_source])
    assert area(fixed.vertices, fixed.faces) == pytest.approx(kept, rel=1e-9)
    dropped = sorted(i for ids in r.dropped_faces.values() for i in ids)
    if not dropped:
        assert area(fixed.vertices, fixed.faces) == pytest.approx(area(v, f), rel=1e-9)
