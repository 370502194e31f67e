"""Sharpness tags, vertex rules and the crease masks of :mod:`loopdiff.rules`.

Rules are OpenSubdiv's (Sdc, Loop scheme); the masks are checked by hand on tiny meshes and
against the eigenvectors of explicit local subdivision matrices built here from Loop's rules.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from meshes import TOP_LOOP, cube, octahedron, triangle
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from loopdiff import MeshTopology, TopologyError, rules
from loopdiff.creases import (
    SharpnessTags,
    classify_vertices,
    tag_creases,
    vertex_transition_weights,
)
from loopdiff.rules import VertexRule

MESH_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes"


# ----------------------------------------------------------------------------- validation


def test_crease_that_is_not_an_edge_is_named():
    _, f = octahedron()
    topo = MeshTopology.from_faces(f)
    # Vertices 0 and 1 are the octahedron's opposite poles.
    with pytest.raises(TopologyError, match=r"crease 1 = \(1, 0\) is not an edge"):
        SharpnessTags.from_tags(topo, creases=([[0, 5], [1, 0]], [1.0, 2.0]))


@pytest.mark.parametrize("bad", [-1.0, np.nan])
def test_negative_or_nan_crease_sharpness_is_named(bad):
    _, f = octahedron()
    topo = MeshTopology.from_faces(f)
    with pytest.raises(ValueError, match=r"crease sharpness 2 is"):
        SharpnessTags.from_tags(topo, creases=(topo.edges[:3], [1.0, 0.0, bad]))


@pytest.mark.parametrize("bad", [-0.5, np.nan])
def test_negative_or_nan_corner_sharpness_is_named(bad):
    _, f = octahedron()
    topo = MeshTopology.from_faces(f)
    with pytest.raises(ValueError, match=r"corner sharpness 1 is"):
        SharpnessTags.from_tags(topo, corners=([0, 1], [1.0, bad]))


def test_corner_outside_the_mesh_is_named():
    _, f = octahedron()
    topo = MeshTopology.from_faces(f)
    with pytest.raises(TopologyError, match=r"corner 1 = vertex 6 is not a vertex"):
        SharpnessTags.from_tags(topo, corners=([0, 6], 1.0))


def test_an_edge_tagged_twice_is_rejected():
    _, f = octahedron()
    topo = MeshTopology.from_faces(f)
    a, b = topo.edges[0]
    with pytest.raises(TopologyError, match=r"creases 0 and 2 both tag edge"):
        SharpnessTags.from_tags(topo, creases=([[a, b], topo.edges[1], [b, a]], 1.0))


def test_crease_direction_is_free_and_sharpness_broadcasts():
    _, f = octahedron()
    topo = MeshTopology.from_faces(f)
    tags = SharpnessTags.from_tags(topo, creases=(topo.edges[:2, ::-1], 2.0))
    np.testing.assert_array_equal(tags.edge[:2], [2.0, 2.0])
    assert (tags.edge[2:] == 0).all()


def test_sharpness_ten_or_more_is_infinite_as_in_opensubdiv():
    _, f = octahedron()
    topo = MeshTopology.from_faces(f)
    tags = SharpnessTags.from_tags(topo, creases=(topo.edges[:2], [9.5, 10.0]), corners=([0], 12))
    assert tags.edge[0] == 9.5 and np.isinf(tags.edge[1]) and np.isinf(tags.vertex[0])


def test_boundary_edges_are_infinitely_sharp():
    _, f = octahedron()
    topo = MeshTopology.from_faces(f[1:], allow_boundary=True)
    tags = SharpnessTags.from_tags(topo)
    boundary = topo.halfedge_edge[topo.twin < 0]
    assert np.isinf(tags.edge[boundary]).all() and (np.delete(tags.edge, boundary) == 0).all()


def test_unknown_boundary_option_is_rejected():
    _, f = triangle()
    with pytest.raises(ValueError, match="edge_and_corner"):
        SharpnessTags.from_tags(MeshTopology.from_faces(f, allow_boundary=True), boundary="none")


# ----------------------------------------------------------------------------- vertex rules


def test_single_triangle_is_all_crease_with_edge_only():
    _, f = triangle()
    tags = SharpnessTags.from_tags(MeshTopology.from_faces(f, allow_boundary=True))
    rule, nbrs = tags.classify()
    assert (rule == VertexRule.CREASE).all()
    assert sorted(nbrs[0]) == [1, 2]


def test_single_face_boundary_vertex_is_a_corner_with_edge_and_corner():
    # A strip of two triangles: vertices 0 and 2 have one face each, 1 and 3 two.
    f = np.array([[0, 1, 3], [1, 2, 3]])
    topo = MeshTopology.from_faces(f, allow_boundary=True)
    rule, _ = SharpnessTags.from_tags(topo, boundary="edge_and_corner").classify()
    np.testing.assert_array_equal(
        rule, [VertexRule.CORNER, VertexRule.CREASE, VertexRule.CORNER, VertexRule.CREASE]
    )


def test_boundary_crease_neighbours_follow_the_ring():
    # Fan around boundary vertex 0 with ring 1..5: its crease neighbours are q_0 = 1, q_k = 5.
    f = np.array([[0, i, i + 1] for i in range(1, 5)])
    topo = MeshTopology.from_faces(f, allow_boundary=True)
    _, nbrs = SharpnessTags.from_tags(topo).classify()
    np.testing.assert_array_equal(nbrs[0], [topo.one_ring(0)[0], topo.one_ring(0)[-1]])
    np.testing.assert_array_equal(nbrs[0], [1, 5])


def test_cube_crease_loop_makes_creases_darts_and_corners():
    _, f = cube()
    topo = MeshTopology.from_faces(f)
    loop = SharpnessTags.from_tags(topo, creases=(TOP_LOOP, np.inf))
    rule, nbrs = loop.classify()
    assert (rule[4:] == VertexRule.CREASE).all() and (rule[:4] == VertexRule.SMOOTH).all()
    assert sorted(nbrs[4]) == [5, 7]
    # One vertical edge more: its top end has three sharp edges, its bottom end one.
    more = SharpnessTags.from_tags(topo, creases=(np.vstack([TOP_LOOP, [[0, 4]]]), np.inf))
    rule, _ = more.classify()
    assert rule[4] == VertexRule.CORNER and rule[0] == VertexRule.DART
    tagged = SharpnessTags.from_tags(topo, corners=([2], 1.0))
    assert tagged.classify()[0][2] == VertexRule.CORNER


def test_semi_sharp_edges_count_as_sharp_until_they_decay():
    _, f = cube()
    topo = MeshTopology.from_faces(f)
    tags = SharpnessTags.from_tags(topo, creases=(TOP_LOOP, 1.5))
    edge, vertex = tags.child_sharpness()
    assert (classify_vertices(topo, edge, vertex)[0][4:] == VertexRule.CREASE).all()
    edge, vertex = SharpnessTags(topo, edge, vertex).child_sharpness()
    assert (classify_vertices(topo, edge, vertex)[0] == VertexRule.SMOOTH).all()


def test_transition_weight_is_mean_parent_sharpness_of_features_turning_smooth():
    _, f = cube()
    topo = MeshTopology.from_faces(f)
    ids = [int(np.flatnonzero((topo.edges == sorted(e)).all(1))[0]) for e in TOP_LOOP]
    edge = np.zeros(topo.num_edges)
    edge[ids] = [0.5, 1.0, 3.0, 0.25]  # edges (4,5), (5,6), (6,7), (7,4)
    vertex = np.zeros(8)
    vertex[2] = 0.75
    parent = SharpnessTags(topo, edge, vertex)
    w = vertex_transition_weights(topo, (edge, vertex), parent.child_sharpness())
    # 4: (4,5) and (7,4) turn smooth -> (0.5 + 0.25) / 2; 5: (4,5), (5,6) -> 0.75;
    # 6: only (5,6) turns smooth -> 1.0; 7: only (7,4) -> 0.25; 2: the corner itself.
    np.testing.assert_allclose(w[[4, 5, 6, 7, 2]], [0.375, 0.75, 1.0, 0.25, 0.75])
    assert w[[0, 1, 3]].tolist() == [0, 0, 0]


# ----------------------------------------------------------------------------- tag_creases


def test_tag_creases_finds_all_edges_of_a_tetrahedron_and_none_of_a_flat_patch():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    edges, sharp = tag_creases(v, f)
    assert len(edges) == 6 and np.isinf(sharp).all()
    flat = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
    edges, _ = tag_creases(flat, np.array([[0, 1, 2], [0, 2, 3]]))
    assert edges.shape == (0, 2)


def test_tag_creases_threshold_is_the_dihedral_angle():
    # Two triangles folded by 40 degrees about the x axis.
    a = np.deg2rad(40)
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -np.cos(a), np.sin(a)]])
    f = np.array([[0, 1, 2], [1, 0, 3]])
    assert len(tag_creases(v, f, angle_deg=39)[0]) == 1
    assert len(tag_creases(v, f, angle_deg=41)[0]) == 0


def _chains(edges: np.ndarray, nv: int) -> np.ndarray:
    """Edge count of each chain: maximal runs of tagged edges joined at degree-2 vertices."""
    deg = np.bincount(edges.reshape(-1), minlength=nv)
    k = len(edges)
    ends = edges.reshape(-1)
    order = np.argsort(ends, kind="stable")
    ids = np.repeat(np.arange(k), 2)[order]
    sv = ends[order]
    pair = np.flatnonzero((sv[1:] == sv[:-1]) & (deg[sv[1:]] == 2))
    g = coo_matrix((np.ones(pair.size), (ids[pair], ids[pair + 1])), shape=(k, k))
    _, label = connected_components(g, directed=False)
    return np.bincount(label)


@pytest.mark.data
def test_fandisk_feature_lines_come_out_as_chains():
    path = MESH_DIR / "fandisk.obj"
    if not path.exists():
        pytest.skip(f"{path} not available")
    mesh = trimesh.load(path, process=False, force="mesh")
    mesh.merge_vertices()
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    edges, sharp = tag_creases(v, f, angle_deg=30.0)
    assert len(edges) == 722 and np.isinf(sharp).all()
    deg = np.bincount(edges.reshape(-1), minlength=len(v))
    # Feature lines meet at 22 three-way junctions and fade out in two loose ends; no edge is
    # tagged on its own.
    assert np.bincount(deg)[1:].tolist() == [2, 688, 22]
    chains = _chains(edges, len(v))
    assert len(chains) == 34 and chains.min() >= 2
    # The result is accepted as creases of that mesh.
    SharpnessTags.from_tags(MeshTopology.from_faces(f, len(v)), creases=(edges, sharp))


# ----------------------------------------------------------------------------- crease masks


def _boundary_sector_matrix(k: int) -> np.ndarray:
    """Local subdivision matrix of a boundary vertex and its ring q_0 .. q_k (k faces)."""
    n = k + 2  # index 0 is the vertex, 1 + i is q_i
    m = np.zeros((n, n))
    centre, nbr = rules.crease_even_weights()
    m[0, 0], m[0, 1], m[0, n - 1] = centre, nbr, nbr
    for end in (1, n - 1):
        m[end, 0] = m[end, end] = rules.CREASE_ODD
    for i in range(1, k):
        m[1 + i, 0] = m[1 + i, 1 + i] = rules.ODD_NEAR
        m[1 + i, i] = m[1 + i, 2 + i] = rules.ODD_FAR
    return m


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5, 6, 9])
def test_crease_limit_mask_is_the_fixed_point_of_the_sector(k):
    m = _boundary_sector_matrix(k)
    centre, nbr = rules.crease_limit_weights()
    mask = np.zeros(k + 2)
    mask[0], mask[1], mask[-1] = centre, nbr, nbr
    np.testing.assert_allclose(mask @ m, mask, atol=1e-15)
    assert mask.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5, 6, 9])
def test_crease_tangent_masks_are_left_eigenvectors_of_the_sector(k):
    m = _boundary_sector_matrix(k)
    centre, ring = rules.crease_tangent_weights(k)
    masks = np.concatenate([centre[:, None], ring], axis=1)
    along, across = masks
    np.testing.assert_allclose(along @ m, 0.5 * along, atol=1e-15)
    lam = 0.25 if k == 1 else 3 / 8 + np.cos(np.pi / k) / 4
    np.testing.assert_allclose(across @ m, lam * across, atol=1e-15)
    np.testing.assert_allclose(masks.sum(1), 0.0, atol=1e-15)


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5])
def test_crease_tangents_give_the_outward_normal_of_a_flat_sector(k):
    # Boundary vertex at the origin, ring on the upper half circle counter-clockwise from +x.
    angles = np.pi * np.arange(k + 1) / k if k > 1 else np.array([0.0, np.pi / 3])
    q = np.stack([np.cos(angles), np.sin(angles), np.zeros(k + 1)], axis=1)
    _, ring = rules.crease_tangent_weights(k)
    t1, t2 = ring @ q  # the centre is at the origin
    normal = np.cross(t1, t2)
    assert normal[2] > 0 and abs(normal[0]) + abs(normal[1]) < 1e-12


def test_transition_weight_is_the_sharpness_clamped_to_one():
    np.testing.assert_allclose(
        rules.transition_weight([0.0, 0.25, 1.0, 3.0, np.inf]), [0.0, 0.25, 1.0, 1.0, 1.0]
    )
