"""``loopdiff.subdivide`` against independent oracles.

Oracles: trimesh's own Loop subdivision (same original β), masks worked out by hand below, and
combinatorial facts (face counts, Euler characteristic, orientation).  Odd vertices are matched
to their coarse edge without using either library's numbering: the odd vertex of edge ``(a, b)``
is the one vertex adjacent to both ``a`` and ``b`` in the refined mesh.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from meshes import (
    high_valence_mesh,
    icosahedron,
    octahedron,
    random_closed_mesh,
    regular_torus,
    signed_volume,
    tetrahedron,
    torus_neighbours,
    undirected_edges,
)
from scipy.spatial import cKDTree

import loopdiff
from loopdiff import MeshTopology, TopologyError, subdivide

MESHES = {
    "tetrahedron": tetrahedron,
    "octahedron": octahedron,
    "icosahedron": icosahedron,
    "torus": lambda: regular_torus(5, 6),
    "random": lambda: random_closed_mesh(3, 150, subdivisions=1),
    "valence30": lambda: high_valence_mesh(30),
}


@pytest.fixture(params=sorted(MESHES))
def mesh(request):
    return MESHES[request.param]()


def odd_vertex_of_edge(coarse_faces: np.ndarray, fine_faces: np.ndarray) -> dict:
    """``{(a, b): id}`` for every coarse edge ``a < b``: the fine vertex adjacent to both."""
    adj: dict[int, set[int]] = {}
    for a, b in undirected_edges(fine_faces).tolist():
        adj.setdefault(a, set()).add(b)
        adj.setdefault(b, set()).add(a)
    out = {}
    for a, b in undirected_edges(coarse_faces).tolist():
        common = adj[a] & adj[b]
        assert len(common) == 1, f"edge ({a}, {b}) has midpoints {common}"
        out[(a, b)] = common.pop()
    return out


def oriented_face_set(faces: np.ndarray) -> set[tuple[int, int, int]]:
    """Faces with their smallest index first (rotation only: orientation is kept)."""
    out = set()
    for tri in np.asarray(faces).tolist():
        k = tri.index(min(tri))
        out.add(tuple(tri[k:] + tri[:k]))
    return out


def euler_characteristic(num_vertices: int, faces: np.ndarray) -> int:
    return num_vertices - len(undirected_edges(faces)) + len(faces)


# ----------------------------------------------------------------------------- (a) trimesh


def test_even_vertices_match_trimesh(mesh):
    v, f = mesh
    ours, _ = subdivide(v, f)
    theirs, _ = trimesh.remesh.subdivide_loop(v, f, iterations=1)
    np.testing.assert_allclose(ours[: len(v)], theirs[: len(v)], rtol=0, atol=1e-13)


def test_odd_vertices_match_trimesh(mesh):
    v, f = mesh
    ours, of = subdivide(v, f)
    theirs, tf = trimesh.remesh.subdivide_loop(v, f, iterations=1)
    mine, other = odd_vertex_of_edge(f, of), odd_vertex_of_edge(f, tf)
    keys = sorted(mine)
    np.testing.assert_allclose(
        ours[[mine[k] for k in keys]], theirs[[other[k] for k in keys]], rtol=0, atol=1e-13
    )


def test_refined_faces_match_trimesh_up_to_relabelling(mesh):
    v, f = mesh
    _, of = subdivide(v, f)
    _, tf = trimesh.remesh.subdivide_loop(v, f, iterations=1)
    mine, other = odd_vertex_of_edge(f, of), odd_vertex_of_edge(f, tf)
    relabel = np.arange(len(v) + len(mine))
    for k, i in mine.items():
        relabel[i] = other[k]
    assert oriented_face_set(relabel[of]) == oriented_face_set(tf)


@pytest.mark.parametrize("name", ["icosahedron", "random", "torus"])
def test_two_levels_match_trimesh_as_point_sets(name):
    v, f = MESHES[name]()
    ours, _ = subdivide(v, f, levels=2)
    theirs, _ = trimesh.remesh.subdivide_loop(v, f, iterations=2)
    assert ours.shape == theirs.shape
    dist, idx = cKDTree(theirs).query(ours)
    assert dist.max() < 1e-12
    assert len(np.unique(idx)) == len(ours)  # a bijection, not many-to-one


# ----------------------------------------------------------------------------- (b) masks by hand


def _impulse_response(v: np.ndarray, f: np.ndarray, vertex: int, scale: float):
    x = np.zeros_like(v)
    x[vertex, 0] = scale
    fine, ff = subdivide(x, f)
    return fine[:, 0], odd_vertex_of_edge(f, ff), fine[:, 1:]


# (mesh, centre weight, neighbour weight) with Loop's β worked out by hand:
#   n = 3: β = (5/8 − (3/8 − 1/8)²)/3 = 3/16, centre 7/16
#   n = 4: β = (5/8 − (3/8)²)/4 = 31/256, centre 132/256
#   n = 5: cos 72° = (√5 − 1)/4, β = (13 − √5)/128, centre (63 + 5√5)/128
#   n = 6: β = (5/8 − (1/2)²)/6 = 1/16, centre 10/16
HAND_EVEN = {
    "tetrahedron": (tetrahedron, 7 / 16, 3 / 16),
    "octahedron": (octahedron, 132 / 256, 31 / 256),
    "icosahedron": (icosahedron, (63 + 5 * math.sqrt(5)) / 128, (13 - math.sqrt(5)) / 128),
    "torus": (lambda: regular_torus(5, 6), 10 / 16, 1 / 16),
}


@pytest.mark.parametrize("name", sorted(HAND_EVEN))
def test_even_rule_impulse_response_is_loops_mask(name):
    make, centre, nbr = HAND_EVEN[name]
    v, f = make()
    k = 1
    ring = {b if a == k else a for a, b in undirected_edges(f).tolist() if k in (a, b)}
    resp, _, _ = _impulse_response(v, f, k, 1.0)
    expected = np.zeros(len(v))
    expected[k] = centre
    expected[list(ring)] = nbr
    np.testing.assert_allclose(resp[: len(v)], expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("name", sorted(HAND_EVEN))
def test_odd_rule_impulse_response_is_three_eighths_and_one_eighth(name):
    v, f = HAND_EVEN[name][0]()
    k = 1
    resp, odd, _ = _impulse_response(v, f, k, 1.0)
    opposite = set()  # edges of the faces at k that do not touch k
    for tri in f.tolist():
        if k in tri:
            a, b = (x for x in tri if x != k)
            opposite.add((min(a, b), max(a, b)))
    for (a, b), i in odd.items():
        want = 3 / 8 if k in (a, b) else 1 / 8 if (a, b) in opposite else 0.0
        assert resp[i] == pytest.approx(want, abs=1e-15), (a, b)


def test_impulse_does_not_leak_into_other_coordinates():
    v, f = icosahedron()
    _, _, rest = _impulse_response(v, f, 3, 1.0)
    assert (rest == 0).all()


def test_torus_valence_six_masks_by_hand():
    m, n = 5, 7
    v, f = regular_torus(m, n)
    k = 12
    x = np.zeros_like(v)
    x[k] = [16.0, 32.0, -16.0]
    fine, _ = subdivide(x, f)
    nbrs = torus_neighbours(m, n, k)
    np.testing.assert_allclose(fine[k], [10.0, 20.0, -10.0], atol=1e-13)
    np.testing.assert_allclose(fine[nbrs], np.tile([1.0, 2.0, -1.0], (6, 1)), atol=1e-13)
    others = np.setdiff1d(np.arange(m * n), [k, *nbrs])
    assert np.abs(fine[others]).max() == 0


def test_tetrahedron_positions_by_hand():
    _, f = tetrahedron()
    x = np.array([[0, 0, 0], [16, 0, 0], [0, 16, 0], [0, 0, 16]], dtype=np.float64)
    fine, ff = subdivide(x, f)
    odd = odd_vertex_of_edge(f, ff)
    # even: 7/16 p + 3/16 (sum of the other three)
    np.testing.assert_allclose(fine[:4], [[3, 3, 3], [7, 3, 3], [3, 7, 3], [3, 3, 7]], atol=1e-13)
    # odd: 3/8 (a + b) + 1/8 (c + d)
    np.testing.assert_allclose(fine[odd[(0, 1)]], [6, 2, 2], atol=1e-13)
    np.testing.assert_allclose(fine[odd[(2, 3)]], [2, 6, 6], atol=1e-13)
    np.testing.assert_allclose(fine[odd[(1, 3)]], [6, 2, 6], atol=1e-13)


def _loop_beta(n: int) -> float:
    c = 3 / 8 + math.cos(2 * math.pi / n) / 4
    return (5 / 8 - c * c) / n


def _limit_positions(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Loop's limit mask (1 − nχ) p + χ Σ p_i, χ = 1/(n + 3/(8β)), from DESIGN.md §2.1."""
    nbrs: dict[int, set[int]] = {}
    for a, b in undirected_edges(f).tolist():
        nbrs.setdefault(a, set()).add(b)
        nbrs.setdefault(b, set()).add(a)
    out = np.empty_like(v)
    for i in range(len(v)):
        n = len(nbrs[i])
        chi = 1 / (n + 3 / (8 * _loop_beta(n)))
        out[i] = (1 - n * chi) * v[i] + chi * v[list(nbrs[i])].sum(0)
    return out


def test_limit_positions_of_even_vertices_are_preserved(mesh):
    v, f = mesh
    fine, ff = subdivide(v, f)
    np.testing.assert_allclose(
        _limit_positions(fine, ff)[: len(v)], _limit_positions(v, f), rtol=0, atol=1e-12
    )


# ----------------------------------------------------------------------------- (c) combinatorics


@pytest.mark.parametrize("levels", [1, 2, 3])
def test_face_count_is_four_to_the_levels(levels):
    v, f = random_closed_mesh(7, 100, subdivisions=1)
    _, ff = subdivide(v, f, levels=levels)
    assert ff.shape == (4**levels * len(f), 3)
    assert ff.dtype == np.int64


def test_vertex_count_is_vertices_plus_edges(mesh):
    v, f = mesh
    fine, _ = subdivide(v, f)
    assert fine.shape == (len(v) + len(undirected_edges(f)), 3)


@pytest.mark.parametrize("name, chi", [("icosahedron", 2), ("torus", 0), ("random", 2), ("two", 4)])
def test_euler_characteristic_is_preserved(name, chi):
    if name == "two":
        v1, f1 = icosahedron()
        v2, f2 = tetrahedron()
        v, f = np.concatenate([v1, v2 + 3]), np.concatenate([f1, f2 + 12])
    else:
        v, f = MESHES[name]()
    assert euler_characteristic(len(v), f) == chi
    for levels in (1, 2):
        fine, ff = subdivide(v, f, levels=levels)
        assert euler_characteristic(len(fine), ff) == chi


def test_refined_mesh_is_closed_and_consistently_oriented(mesh):
    v, f = mesh
    fine, ff = subdivide(v, f, levels=2)
    directed = np.concatenate([ff[:, [0, 1]], ff[:, [1, 2]], ff[:, [2, 0]]])
    as_set = {tuple(e) for e in directed.tolist()}
    assert len(as_set) == len(directed)  # no directed edge twice: consistent orientation
    assert all((b, a) in as_set for a, b in as_set)  # every edge has its twin: closed
    MeshTopology.from_faces(ff, len(fine))  # and loopdiff itself accepts it


def test_refined_mesh_keeps_outward_orientation(mesh):
    v, f = mesh
    fine, ff = subdivide(v, f, levels=2)
    assert signed_volume(fine, ff) > 0


def test_refined_mesh_is_regular_away_from_old_vertices(mesh):
    v, f = mesh
    fine, ff = subdivide(v, f, levels=1)
    val = np.bincount(undirected_edges(ff).reshape(-1), minlength=len(fine))
    assert (val[len(v) :] == 6).all()


def test_odd_ids_follow_documented_edge_order():
    # Docstring: odd vertex of edge e gets V + e, edges in MeshTopology.edges order.
    v, f = random_closed_mesh(11, 80, subdivisions=1)
    _, ff = subdivide(v, f)
    odd = odd_vertex_of_edge(f, ff)
    edges = MeshTopology.from_faces(f).edges
    assert [odd[(int(a), int(b))] for a, b in edges] == list(range(len(v), len(v) + len(edges)))


def test_face_f_becomes_faces_4f_to_4f_plus_3():
    v, f = icosahedron()
    _, ff = subdivide(v, f)
    for fi, (a, b, c) in enumerate(f.tolist()):
        children = ff[4 * fi : 4 * fi + 4]
        corners = {x for x in children.reshape(-1).tolist() if x < len(v)}
        assert corners == {a, b, c}


# ----------------------------------------------------------------------------- (d) affine


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_subdivision_commutes_with_affine_maps(seed):
    rng = np.random.default_rng(seed)
    v, f = random_closed_mesh(seed % 1000, 120, subdivisions=1)
    a = rng.normal(size=(3, 3)) + 2 * np.eye(3)
    b = rng.normal(size=3) * 5
    left, _ = subdivide(v @ a.T + b, f, levels=2)
    right, _ = subdivide(v, f, levels=2)
    np.testing.assert_allclose(left, right @ a.T + b, rtol=0, atol=1e-11)


# ----------------------------------------------------------------------------- (e) types, grads


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_torch_input_keeps_dtype(dtype):
    v, f = octahedron()
    out, ff = subdivide(torch.tensor(v, dtype=dtype), f, levels=2)
    assert isinstance(out, torch.Tensor)
    assert out.dtype == dtype
    assert isinstance(ff, np.ndarray) and ff.dtype == np.int64


def test_float32_agrees_with_float64():
    v, f = random_closed_mesh(5, 100, subdivisions=1)
    out32, _ = subdivide(torch.tensor(v, dtype=torch.float32), f, levels=2)
    out64, _ = subdivide(v, f, levels=2)
    np.testing.assert_allclose(out32.numpy(), out64, rtol=0, atol=1e-5)


def test_numpy_input_returns_numpy():
    v, f = icosahedron()
    out, ff = subdivide(v, f)
    assert isinstance(out, np.ndarray) and not isinstance(out, torch.Tensor)
    assert out.dtype == np.float64
    assert isinstance(ff, np.ndarray) and ff.dtype == np.int64


def test_batched_input_equals_each_item():
    v, f = random_closed_mesh(2, 60, subdivisions=1)
    rng = np.random.default_rng(0)
    batch = torch.tensor(v[None] + 0.1 * rng.normal(size=(3, *v.shape)))
    out, _ = subdivide(batch, f, levels=2)
    assert out.shape[0] == 3
    for i in range(3):
        single, _ = subdivide(batch[i], f, levels=2)
        torch.testing.assert_close(out[i], single, rtol=0, atol=1e-14)


def test_batched_numpy_input_works():
    v, f = tetrahedron()
    out, _ = subdivide(np.stack([v, 2 * v]), f)
    assert out.shape == (2, 10, 3)
    np.testing.assert_allclose(out[1], 2 * out[0], atol=1e-14)


@pytest.mark.parametrize("name, levels, fast", [("tetrahedron", 1, False), ("octahedron", 2, True)])
def test_gradcheck_float64(name, levels, fast):
    v, f = MESHES[name]()
    x = torch.tensor(v, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda y: subdivide(y, f, levels=levels)[0], (x,), fast_mode=fast
    )


def test_gradcheck_batched_float64():
    v, f = tetrahedron()
    x = torch.tensor(np.stack([v, -v]), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda y: subdivide(y, f)[0], (x,), fast_mode=True)


def test_gradient_of_sum_is_column_sums():
    # d(sum)/dx_j is the sum of column j of the subdivision matrix.  Tetrahedron, by hand:
    # even rows 7/16 + 3 * 3/16 = 1; odd rows: 3 incident edges * 3/8 + 3 opposite edges * 1/8.
    v, f = tetrahedron()
    x = torch.tensor(v, requires_grad=True)
    subdivide(x, f)[0].sum().backward()
    expected = 7 / 16 + 3 * 3 / 16 + 3 * 3 / 8 + 3 * 1 / 8
    torch.testing.assert_close(x.grad, torch.full_like(x, expected), rtol=0, atol=1e-14)


# ----------------------------------------------------------------------------- (f) levels


def test_levels_zero_is_the_identity():
    v, f = random_closed_mesh(1, 50, subdivisions=1)
    out, ff = subdivide(v, f, levels=0)
    np.testing.assert_array_equal(out, v)
    np.testing.assert_array_equal(ff, f)


def test_levels_zero_is_the_identity_for_torch():
    v, f = icosahedron()
    x = torch.tensor(v)
    out, ff = subdivide(x, f, levels=0)
    torch.testing.assert_close(out, x, rtol=0, atol=0)
    np.testing.assert_array_equal(ff, f)


@pytest.mark.parametrize("levels", [-1, -3])
def test_negative_levels_raise(levels):
    v, f = icosahedron()
    with pytest.raises(ValueError, match="levels"):
        subdivide(v, f, levels=levels)


# ----------------------------------------------------------------------------- input checks


def test_open_mesh_is_subdivided_with_boundary_rules():
    # Boundaries are supported since the creases issue (tests/test_subdivision_open.py).
    v, f = octahedron()
    fine, ff = subdivide(v, f[1:])
    assert ff.shape == (28, 3) and np.isfinite(fine).all()


def test_faces_indexing_missing_vertices_are_rejected():
    v, f = octahedron()
    with pytest.raises(TopologyError, match="num_vertices"):
        subdivide(v[:5], f)


def test_wrong_vertex_shape_is_rejected():
    v, f = octahedron()
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        subdivide(v[:, :2], f)


def test_unreferenced_vertices_pass_through_unchanged():
    v, f = icosahedron()
    extra = np.array([[9.0, 8.0, 7.0]])
    out, _ = subdivide(np.concatenate([v, extra]), f)
    np.testing.assert_array_equal(out[12], extra[0])


def test_subdivide_is_reachable_from_package():
    assert loopdiff.subdivide is subdivide
