"""``loopdiff.subdivide`` on open meshes and with sharp creases and corners.

Oracles: masks computed by hand on tiny meshes, the cubic B-spline of the boundary polygon
(evaluated directly), invariance of the limit masks under subdivision, and OpenSubdiv 3.5's own
uniform refinement (benchmarks/opensubdiv; skipped when the harness cannot be built).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from meshes import TOP_LOOP, cube, octahedron, random_closed_mesh, triangle
from oracles import locate_dyadic

import loopdiff
from loopdiff import MeshTopology, TopologyError, rules, subdivide
from loopdiff.creases import SharpnessTags
from loopdiff.refine import refine
from loopdiff.refine_sharp import dart_limit_weights, limit_stencils, refine_sharp
from loopdiff.rules import VertexRule

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "opensubdiv"))
import oracle

MESH_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes"
needs_osd = pytest.mark.skipif(not oracle.available(), reason="OpenSubdiv (libosd-dev) missing")


def strip() -> tuple[np.ndarray, np.ndarray]:
    """Three quads in a row, split along one diagonal: bottom row 0..3, top row 4..7."""
    v = np.array([[x, y, 0.1 * x * y] for y in (0, 1) for x in range(4)], dtype=np.float64)
    f = np.array([t for i in range(3) for t in ((i, i + 1, i + 5), (i, i + 5, i + 4))])
    return v, f


def open_fan(k: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Boundary vertex 0 with ``k`` faces, ring 1 .. k+1 on a bumpy half circle."""
    a = np.pi * np.arange(k + 1) / k
    ring = np.stack([np.cos(a), np.sin(a), 0.2 * np.cos(3 * a)], axis=1)
    v = np.vstack([[0.0, 0.0, 0.3], ring])
    return v, np.array([[0, i, i + 1] for i in range(1, k + 1)])


def disk(seed: int = 0, n: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Interior vertex 0 of valence ``n`` with an open ring 1..n (all boundary)."""
    rng = np.random.default_rng(seed)
    a = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(a), np.sin(a), 0.3 * rng.standard_normal(n)], axis=1)
    v = np.vstack([[0.0, 0.0, 0.5], ring])
    return v, np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)])


def open_mesh(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """An irregular mesh with two holes (faces around two vertices removed)."""
    v, f = random_closed_mesh(seed=seed, flips=30)
    return v, f[~np.isin(f, [0, 5]).any(axis=1)]


def refine_levels(v, f, levels, creases=None, corners=None, boundary="edge_only"):
    """Positions and tags after ``levels`` feature-aware steps."""
    tags = SharpnessTags.from_tags(
        MeshTopology.from_faces(f, len(v), allow_boundary=True), creases, corners, boundary
    )
    x = np.asarray(v, dtype=np.float64)
    for _ in range(levels):
        step = refine_sharp(tags)
        x, tags = step.matrix @ x, step.tags
    return x, tags


# ----------------------------------------------------------------------------- hand masks


def test_single_triangle_level_one():
    v, f = triangle()
    fine, ff = subdivide(v, f)
    # Corners: 3/4 p + 1/8 of the two boundary neighbours; edges: midpoints.
    expect = np.array(
        [[1, 1, 0], [6, 1, 0], [1, 6, 0], [4, 0, 0], [0, 4, 0], [4, 4, 0]], dtype=np.float64
    )
    np.testing.assert_allclose(fine, expect / 8, atol=1e-15)
    assert ff.shape == (4, 3)


def test_single_triangle_with_edge_and_corner_keeps_its_corners():
    v, f = triangle()
    fine, _ = subdivide(v, f, levels=3, boundary="edge_and_corner")
    np.testing.assert_array_equal(fine[:3], v)


def test_strip_boundary_and_interior_masks():
    v, f = strip()
    fine, _ = subdivide(v, f)
    topo = MeshTopology.from_faces(f, allow_boundary=True)
    edge = {tuple(e): len(v) + i for i, e in enumerate(topo.edges.tolist())}
    # Boundary vertex 1 (bottom row): 3/4 p + 1/8 (p0 + p2), interior neighbours ignored.
    np.testing.assert_allclose(fine[1], 0.75 * v[1] + 0.125 * (v[0] + v[2]), atol=1e-15)
    # Boundary edge (1, 2): midpoint.
    np.testing.assert_allclose(fine[edge[(1, 2)]], 0.5 * (v[1] + v[2]), atol=1e-15)
    # Interior edge (1, 6) between faces (1, 2, 6) and (1, 6, 5): 3/8, 3/8, 1/8, 1/8.
    expect = 3 / 8 * (v[1] + v[6]) + 1 / 8 * (v[2] + v[5])
    np.testing.assert_allclose(fine[edge[(1, 6)]], expect, atol=1e-15)


def test_fan_centre_on_the_boundary_uses_only_its_boundary_neighbours():
    v, f = open_fan(4)
    fine, _ = subdivide(v, f)
    np.testing.assert_allclose(fine[0], 0.75 * v[0] + 0.125 * (v[1] + v[5]), atol=1e-15)


def test_disk_centre_is_smooth_and_its_ring_is_a_boundary():
    v, f = disk(n=7)
    fine, _ = subdivide(v, f)
    centre, nbr = rules.even_weights(7)
    np.testing.assert_allclose(fine[0], centre * v[0] + nbr * v[1:].sum(0), atol=1e-15)
    np.testing.assert_allclose(fine[1], 0.75 * v[1] + 0.125 * (v[2] + v[7]), atol=1e-15)


def test_cube_crease_loop_moves_along_the_loop_only():
    v, f = cube()
    fine, _ = subdivide(v, f, creases=(TOP_LOOP, np.inf))
    plain, _ = subdivide(v, f)
    topo = MeshTopology.from_faces(f)
    edge = {tuple(e): len(v) + i for i, e in enumerate(topo.edges.tolist())}
    np.testing.assert_allclose(fine[4], 0.75 * v[4] + 0.125 * (v[5] + v[7]), atol=1e-15)
    np.testing.assert_allclose(fine[edge[(4, 5)]], 0.5 * (v[4] + v[5]), atol=1e-15)
    # Off the loop: the smooth rules (the top diagonal (4, 6) is not tagged).
    np.testing.assert_allclose(fine[:4], plain[:4], atol=1e-15)
    np.testing.assert_allclose(fine[edge[(4, 6)]], plain[edge[(4, 6)]], atol=1e-15)


def test_fractional_edge_blends_midpoint_and_smooth_rule():
    v, f = strip()
    fine, _ = subdivide(v, f, creases=([[1, 6]], 0.25))
    topo = MeshTopology.from_faces(f, allow_boundary=True)
    e = len(v) + int(np.flatnonzero((topo.edges == [1, 6]).all(1))[0])
    smooth = 3 / 8 * (v[1] + v[6]) + 1 / 8 * (v[2] + v[5])
    np.testing.assert_allclose(fine[e], 0.25 * 0.5 * (v[1] + v[6]) + 0.75 * smooth, atol=1e-15)


def test_semi_sharp_crease_vertex_blends_crease_and_smooth_masks():
    v, f = cube()
    topo = MeshTopology.from_faces(f)
    ring = topo.one_ring(4)
    centre, nbr = rules.even_weights(ring.size)
    smooth = centre * v[4] + nbr * v[ring].sum(0)
    crease = 0.75 * v[4] + 0.125 * (v[5] + v[7])
    # Edges (4,5) = 0.5 and (7,4) = 1.0 both turn smooth: weight (0.5 + 1.0) / 2.
    fine, _ = subdivide(v, f, creases=(TOP_LOOP, [0.5, 3.0, 3.0, 1.0]))
    np.testing.assert_allclose(fine[4], 0.75 * crease + 0.25 * smooth, atol=1e-15)
    # Integer sharpness 2: two crease steps, then smooth; at level 1 it is still a crease.
    two, _ = subdivide(v, f, creases=(TOP_LOOP, 2.0))
    np.testing.assert_allclose(two[4], crease, atol=1e-15)


def test_tagged_corner_stays_put_while_sharp_and_blends_when_fractional():
    v, f = octahedron()
    fine, _ = subdivide(v, f, levels=2, corners=([0], 2.0))
    np.testing.assert_array_equal(fine[0], v[0])
    half, _ = subdivide(v, f, corners=([0], 0.5))
    plain, _ = subdivide(v, f)
    np.testing.assert_allclose(half[0], 0.5 * v[0] + 0.5 * plain[0], atol=1e-15)


# ----------------------------------------------------------------------------- limits


def _boundary_loop(topo: MeshTopology, start: int) -> np.ndarray:
    """Boundary vertices of the loop through ``start``, in the direction of the half-edges."""
    h = np.flatnonzero(topo.twin < 0)
    nxt = dict(zip(topo.origin(h).tolist(), topo.dest(h).tolist(), strict=True))
    loop = [start]
    while nxt[loop[-1]] != start:
        loop.append(nxt[loop[-1]])
    return np.array(loop)


def _cubic_bspline(control: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Closed uniform cubic B-spline of ``control`` (n, 3) at parameters ``t`` (knots 0..n)."""
    n = len(control)
    i = np.floor(t).astype(int)
    s = (t - i)[:, None]
    b = [(1 - s) ** 3, 3 * s**3 - 6 * s**2 + 4, -3 * s**3 + 3 * s**2 + 3 * s + 1, s**3]
    return sum(bk * control[(i - 1 + k) % n] for k, bk in enumerate(b)) / 6


@pytest.mark.parametrize(("mesh", "levels"), [(disk, (3, 5, 7)), (open_mesh, (1, 3, 5))])
def test_boundary_curve_converges_to_the_cubic_bspline_of_the_boundary_polygon(mesh, levels):
    v, f = mesh(0)
    topo = MeshTopology.from_faces(f, len(v), allow_boundary=True)
    loop0 = _boundary_loop(topo, int(np.flatnonzero(topo.boundary_vertex)[0]))
    errors = []
    for level in levels:
        x, tags = refine_levels(v, f, level)
        loop = _boundary_loop(tags.topology, int(loop0[0]))
        assert len(loop) == len(loop0) << level
        t = np.arange(len(loop)) / 2.0**level
        curve = _cubic_bspline(v[loop0], t)
        # The exact limit of the level-L boundary vertices is the B-spline at their knots ...
        np.testing.assert_allclose((limit_stencils(tags) @ x)[loop], curve, atol=1e-13)
        errors.append(np.abs(x[loop] - curve).max())
    # ... and the vertices themselves converge to it (O(4^-L)).
    assert errors[1] < errors[0] / 10 and errors[2] < errors[1] / 10


CASES = {
    "open": (open_mesh(1), {}),
    "open_edge_and_corner": (open_mesh(2), {"boundary": "edge_and_corner"}),
    "cube_loop": (cube(), {"creases": (TOP_LOOP, np.inf)}),
    "cube_darts_and_corners": (
        cube(),
        {"creases": (np.vstack([TOP_LOOP, [[0, 4], [1, 2]]]), np.inf), "corners": ([3], np.inf)},
    ),
    "fan": (open_fan(5), {}),
}


@pytest.mark.parametrize("name", list(CASES))
def test_limit_masks_are_invariant_under_subdivision(name):
    (v, f), kw = CASES[name]
    x0, tags0 = refine_levels(v, f, 0, **kw)
    limit0 = limit_stencils(tags0) @ x0
    for level in (1, 3):
        x, tags = refine_levels(v, f, level, **kw)
        np.testing.assert_allclose((limit_stencils(tags) @ x)[: len(v)], limit0, atol=1e-13)


def test_limit_masks_agree_with_many_levels_of_subdivision():
    v, f = open_fan(3)
    x0, tags0 = refine_levels(v, f, 0, creases=([[0, 2]], np.inf))
    limit0 = limit_stencils(tags0) @ x0
    fine, _ = subdivide(v, f, levels=9, creases=([[0, 2]], np.inf))
    np.testing.assert_allclose(fine[: len(v)], limit0, atol=2e-4)


def test_dart_limit_is_not_the_smooth_mask():
    # The midpoint rule on a dart's sharp edge moves the eigenvalue-1 eigenvector: OpenSubdiv's
    # smooth mask at darts is only approached as the level grows.
    centre, ring = dart_limit_weights(6)
    smooth_centre, _ = rules.limit_weights(6)
    assert abs(centre - smooth_centre) > 1e-3 and ring.sum() + centre == pytest.approx(1.0)


def test_limit_stencils_refuse_semi_sharp_levels():
    v, f = cube()
    _, tags = refine_levels(v, f, 1, creases=(TOP_LOOP, 2.0))
    with pytest.raises(ValueError, match="semi-sharp"):
        limit_stencils(tags)
    _, tags = refine_levels(v, f, 2, creases=(TOP_LOOP, 2.0))
    limit_stencils(tags)


@pytest.mark.parametrize("k", [2, 3, 4, 5])
def test_boundary_tangent_masks_scale_by_their_eigenvalues_under_subdivision(k):
    v, f = open_fan(k)
    masks = []
    for level in (2, 3):
        x, tags = refine_levels(v, f, level)
        centre, ring = rules.crease_tangent_weights(k)
        masks.append(centre[:, None] * x[0] + ring @ x[tags.topology.one_ring(0)])
    lam = 3 / 8 + np.cos(np.pi / k) / 4
    np.testing.assert_allclose(masks[1][0], 0.5 * masks[0][0], atol=1e-14)
    np.testing.assert_allclose(masks[1][1], lam * masks[0][1], atol=1e-14)


# ----------------------------------------------------------------------------- closed path


def test_untagged_closed_mesh_takes_the_interior_path_unchanged():
    v, f = random_closed_mesh(seed=4, flips=30)
    ours, ff = subdivide(v, f, levels=2)
    topo = MeshTopology.from_faces(f)
    x = v
    for _ in range(2):
        ref = refine(topo)
        x = ref.matrix @ x
        topo = MeshTopology.from_faces(ref.faces, ref.num_vertices)
    np.testing.assert_allclose(ours, x, rtol=0, atol=1e-15)  # torch CSR vs scipy: rounding only
    np.testing.assert_array_equal(ff, topo.faces)


def test_feature_path_with_zero_sharpness_matches_the_interior_path():
    v, f = random_closed_mesh(seed=4, flips=30)
    plain, _ = subdivide(v, f, levels=2)
    x, _ = refine_levels(v, f, 2)
    np.testing.assert_allclose(x, plain, atol=1e-14)


def test_torch_batch_dtype_and_gradients_follow_the_input():
    v, f = open_mesh(3)
    x = torch.tensor(np.stack([v, 2 * v]), dtype=torch.float32, requires_grad=True)
    fine, _ = subdivide(x, f, levels=2, creases=([f[0, :2]], 1.0))
    assert fine.dtype == torch.float32 and fine.shape[0] == 2
    fine.sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()
    ref, _ = subdivide(v, f, levels=2, creases=([f[0, :2]], 1.0))
    np.testing.assert_allclose(fine[1].detach().numpy(), 2 * ref, rtol=1e-5, atol=1e-5)


def test_bad_tags_are_reported_through_subdivide():
    v, f = strip()
    with pytest.raises(TopologyError, match=r"crease 0 = \(0, 6\) is not an edge"):
        subdivide(v, f, creases=([[0, 6]], 1.0))
    with pytest.raises(ValueError, match="boundary must be one of"):
        subdivide(v, f, boundary="none")


@pytest.mark.data
@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("suzanne", "non-manifold edge"),
        ("teapot", "non-manifold vertex"),
        ("beetle", "non-manifold edge"),
    ],
)
def test_real_non_manifold_meshes_still_raise_through_loopsurface(name, message):
    path = MESH_DIR / f"{name}.obj"
    if not path.exists():
        pytest.skip(f"{path} not available")
    mesh = trimesh.load(path, process=False, force="mesh")
    mesh.merge_vertices()
    with pytest.raises(TopologyError, match=message):
        loopdiff.LoopSurface(np.asarray(mesh.faces), len(mesh.vertices))
    with pytest.raises(TopologyError, match=message):
        subdivide(np.asarray(mesh.vertices), np.asarray(mesh.faces))


# ----------------------------------------------------------------------------- OpenSubdiv


def _at_oracle_points(ref: dict, fine_faces: np.ndarray, level: int) -> np.ndarray:
    """Our vertex id of each (base face, u, v) that the oracle reports."""
    ids = []
    for face, (u, v) in zip(ref["face_ids"], ref["uv"], strict=True):
        fine, corner = locate_dyadic(int(face), round(u * 2**level), round(v * 2**level), level)
        ids.append(fine_faces[fine, corner])
    return np.array(ids)


def _random_tags(v, f, seed, sharpness):
    topo = MeshTopology.from_faces(f, len(v), allow_boundary=True)
    rng = np.random.default_rng(seed)
    edges = topo.edges[rng.choice(topo.num_edges, 40, replace=False)]
    corners = rng.choice(topo.num_vertices, 6, replace=False)
    if sharpness == "mixed":  # multiples of 1/4: exact in OpenSubdiv's float32 sharpness
        es = rng.integers(0, 17, edges.shape[0]) / 4
        es[::3] = np.inf
        return {"creases": (edges, es), "corners": (corners, rng.integers(0, 13, 6) / 4)}
    return {"creases": (edges, sharpness), "corners": (corners[:2], sharpness)}


OSD_CASES = {
    "open_edge_only": lambda: (open_mesh(1), {}),
    "open_edge_and_corner": lambda: (open_mesh(2), {"boundary": "edge_and_corner"}),
    "triangle_edge_and_corner": lambda: (triangle(), {"boundary": "edge_and_corner"}),
    "closed_inf": lambda: (m := random_closed_mesh(seed=2, flips=30), _random_tags(*m, 0, np.inf)),
    "closed_sharp1": lambda: (m := random_closed_mesh(seed=2, flips=30), _random_tags(*m, 1, 1.0)),
    "closed_sharp2": lambda: (m := random_closed_mesh(seed=5, flips=30), _random_tags(*m, 2, 2.0)),
    "closed_sharp3": lambda: (m := random_closed_mesh(seed=6, flips=30), _random_tags(*m, 3, 3.0)),
    "closed_mixed": lambda: (
        m := random_closed_mesh(seed=7, flips=30),
        _random_tags(*m, 4, "mixed"),
    ),
    "open_mixed": lambda: (m := open_mesh(3), _random_tags(*m, 5, "mixed")),
}


@needs_osd
@pytest.mark.parametrize("name", list(OSD_CASES))
def test_refined_positions_agree_with_opensubdiv(name):
    (v, f), kw = OSD_CASES[name]()
    scale = np.abs(v).max()
    for level in (1, 2, 4):
        ref = oracle.uniform_refined_points(v, f, level, **kw)
        ours, ff = subdivide(v, f, levels=level, **kw)
        ids = _at_oracle_points(ref, ff, level)
        assert len(np.unique(ids)) == len(np.unique(ff))  # every vertex used by a face
        np.testing.assert_allclose(ours[ids], ref["position"], rtol=0, atol=1e-12 * scale)


@needs_osd
@pytest.mark.parametrize("name", list(OSD_CASES))
def test_limit_positions_agree_with_opensubdiv_except_at_darts(name):
    (v, f), kw = OSD_CASES[name]()
    level = 4  # past every finite sharpness used here
    ref = oracle.uniform_limit_points(v, f, level, **kw)
    x, tags = refine_levels(v, f, level, **kw)
    ids = _at_oracle_points(ref, tags.topology.faces, level)
    rule, _ = tags.classify()
    # OpenSubdiv applies the smooth limit mask at darts, which is not their limit (see
    # test_dart_limit_is_not_the_smooth_mask); everywhere else the masks must agree.
    keep = rule[ids] != VertexRule.DART
    assert keep.mean() > 0.5
    lim = limit_stencils(tags) @ x
    np.testing.assert_allclose(
        lim[ids][keep], ref["position"][keep], rtol=0, atol=1e-12 * np.abs(v).max()
    )


# ----------------------------------------------------------------------- subdivide_tagged


@pytest.fixture(scope="module")
def tagged_mesh():
    """A random closed mesh with infinitely sharp and semi-sharp creases and two corners."""
    v, f = random_closed_mesh(5)
    edges, _ = loopdiff.tag_creases(v, f, 25.0)
    sharpness = np.where(np.arange(len(edges)) % 3 == 0, 1.5, np.inf)
    corners = (np.unique(edges[:4].ravel())[:2], np.inf)
    return v, f, (edges, sharpness), corners


def test_subdivide_tagged_twice_equals_two_levels_at_once(tagged_mesh):
    v, f, creases, corners = tagged_mesh
    v2, f2 = subdivide(v, f, 2, creases=creases, corners=corners)
    v1, f1, c1, k1 = loopdiff.subdivide_tagged(v, f, 1, creases=creases, corners=corners)
    w2, g2, c2, _ = loopdiff.subdivide_tagged(v1, f1, 1, creases=c1, corners=k1)
    np.testing.assert_array_equal(g2, f2)
    np.testing.assert_allclose(w2, v2, rtol=0, atol=1e-14)
    # Sharpness 1.5 drops to 0.5 and then out; infinite creases double their edges each level.
    assert c1 is not None and c2 is not None
    assert sorted(set(c1[1].tolist())) == [0.5, np.inf]
    assert set(c2[1].tolist()) == {np.inf}
    assert len(c2[0]) == 2 * int(np.isinf(c1[1]).sum())
    assert k1 is not None and np.array_equal(k1[0], corners[0])  # even vertices keep their ids


def test_subdivide_tagged_keeps_the_limit_surface(tagged_mesh):
    v, f, creases, corners = tagged_mesh
    v1, f1, c1, k1 = loopdiff.subdivide_tagged(v, f, 1, creases=creases, corners=corners)
    before = loopdiff.LoopSurface(f, len(v), creases=creases, corners=corners)
    after = loopdiff.LoopSurface(f1, len(v1), creases=c1, corners=k1)
    lim0 = before.limit_points(torch.from_numpy(v)).numpy()
    lim1 = after.limit_points(torch.from_numpy(v1)).numpy()
    np.testing.assert_allclose(lim1[: len(v)], lim0, rtol=0, atol=1e-12)
    # Odd vertex of edge e sits at V + e: its limit is the limit surface at that edge's midpoint.
    topo = loopdiff.MeshTopology.from_faces(f)
    e = np.arange(0, topo.num_edges, 7)
    a, b = topo.edges[e, 0], topo.edges[e, 1]
    face, uv = _edge_midpoints(f, a, b)
    mid = before(torch.from_numpy(v), torch.from_numpy(face), torch.from_numpy(uv)).numpy()
    np.testing.assert_allclose(lim1[len(v) + e], mid, rtol=0, atol=1e-11)


def _edge_midpoints(f: np.ndarray, a: np.ndarray, b: np.ndarray):
    """``(face, uv)`` of the midpoint of each edge ``(a_i, b_i)`` in one face containing it."""
    corner_uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    face, uv = [], []
    for p, q in zip(a, b, strict=True):
        i = int(np.flatnonzero((f == p).any(1) & (f == q).any(1))[0])
        cp, cq = int(np.flatnonzero(f[i] == p)[0]), int(np.flatnonzero(f[i] == q)[0])
        face.append(i)
        uv.append((corner_uv[cp] + corner_uv[cq]) / 2)
    return np.array(face), np.array(uv)


def test_subdivide_tagged_of_an_untagged_closed_mesh_has_no_tags():
    v, f = octahedron()
    v1, f1, creases, corners = loopdiff.subdivide_tagged(v, f, 1)
    assert creases is None and corners is None
    w1, g1 = subdivide(v, f, 1)
    np.testing.assert_array_equal(v1, w1)
    np.testing.assert_array_equal(f1, g1)
