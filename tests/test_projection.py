"""Foot points against brute force on a dense limit tessellation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from meshes import random_closed_mesh
from scipy.spatial import cKDTree

import loopdiff
from fitting.projection import foot_points


@pytest.fixture(scope="module")
def scene():
    v, f = random_closed_mesh(seed=1, flips=100, subdivisions=2)
    surf = loopdiff.LoopSurface(f)
    x = torch.from_numpy(v)
    rng = np.random.default_rng(0)
    n = 20_000
    face = torch.from_numpy(rng.integers(len(f), size=n))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], n)[:, 1:])
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    pts = surf(x, face, uv) + 0.002 * diag * torch.from_numpy(rng.standard_normal((n, 3)))
    dense = surf.tessellate(x, 6)[0].numpy()
    brute, _ = cKDTree(dense).query(pts.numpy())
    return surf, x, pts, brute, diag


def test_foot_points_are_as_close_as_brute_force(scene):
    surf, x, pts, brute, diag = scene
    fp = foot_points(surf, x, pts)
    d = fp.distance.numpy()
    # Brute force over ~1.3M surface samples is an upper bound of the true distance.
    assert np.mean(d <= brute + 1e-9 * diag) >= 0.999
    assert (d - brute).max() <= 5e-3 * diag  # rare other local minima stay close
    assert fp.converged.float().mean() >= 0.999  # (0.98 before the Newton rounds)


def test_residual_is_normal_to_the_surface_at_converged_foot_points(scene):
    surf, x, pts, _, diag = scene
    fp = foot_points(surf, x, pts)
    r = surf.evaluate(x, fp.face, fp.uv)
    res = pts - r.position
    interior = fp.converged & (fp.uv.min(1).values > 1e-6) & (fp.uv.sum(1) < 1 - 1e-6)
    # The residual's tangential part, against 1e-5 of the residual — or, for the rare points
    # lying almost on the surface (|r| ~ 1e-7 here), where that angle is meaningless, against
    # what the stopping step (1e-9 in parameters) leaves: a position error of ~1e-9 |x_u|.
    tan_u = (res * r.du).sum(1).abs() / r.du.norm(dim=1)
    tan_v = (res * r.dv).sum(1).abs() / r.dv.norm(dim=1)
    bound = torch.maximum(1e-5 * res.norm(dim=1), torch.full_like(tan_u, 1e-8 * diag))
    assert interior.float().mean() > 0.9
    assert (tan_u[interior] < bound[interior]).all() and (tan_v[interior] < bound[interior]).all()
    assert torch.allclose(fp.position, r.position) and torch.allclose(fp.normal, r.normal)
    sd = fp.signed_distance(pts)
    assert torch.allclose(sd.abs()[interior], fp.distance[interior], rtol=1e-6)


def test_warm_start_from_previous_foot_points(scene):
    surf, x, pts, _, _ = scene
    first = foot_points(surf, x, pts)
    moved = x * 1.001
    again = foot_points(surf, moved, pts, previous=first)
    cold = foot_points(surf, moved, pts)
    assert np.mean(again.distance.numpy() <= cold.distance.numpy() + 1e-12) >= 0.999


def test_warm_start_from_the_previous_basis_finds_the_same_foot_points(scene):
    # The previous foot points' positions on the moved surface from their basis rows (one
    # sparse product) and their old derivatives as the first round's Jacobian: the same foot
    # points as a warm start that evaluates them, and normals of the moved surface.
    surf, x, pts, _, diag = scene
    first = foot_points(surf, x, pts)
    assert first.du is not None and first.dv is not None
    moved = x + 0.003 * diag * torch.sin(3.0 * x / diag)  # not a similarity: feet move
    basis = surf.basis_csr(first.face, first.uv)
    reused = foot_points(surf, moved, pts, previous=first, previous_basis=basis)
    evaluated = foot_points(surf, moved, pts, previous=first)
    gap = (reused.distance - evaluated.distance).abs() / diag
    # (one point of the 20,000 ends 1e-8 of the diagonal apart, on the neighbouring face)
    assert (gap < 1e-10).float().mean() > 0.999 and float(gap.max()) < 1e-6
    assert (reused.face == evaluated.face).float().mean() > 0.999
    r = surf.evaluate(moved, reused.face, reused.uv)
    assert torch.allclose(reused.du, r.du) and torch.allclose(reused.dv, r.dv)
    assert torch.allclose(reused.normal, r.normal, atol=1e-9)
    # The old derivatives were not those of the moved surface: the reuse is a real one.
    assert not torch.allclose(first.du, surf.evaluate(moved, first.face, first.uv).du)


def test_a_previous_basis_of_other_points_is_rejected(scene):
    surf, x, pts, _, _ = scene
    first = foot_points(surf, x, pts)
    basis = surf.basis_csr(first.face[:10], first.uv[:10])
    with pytest.raises(ValueError, match=r"previous_basis must be \(points, vertices\)"):
        foot_points(surf, x, pts, previous=first, previous_basis=basis)


def test_refinement_can_leave_the_last_few_points_where_they_are(scene):
    # Points left unconverged keep the closest parameters found so far: never closer than the
    # true foot point, and all the others are the fully refined ones.
    surf, x, pts, _, diag = scene
    full = foot_points(surf, x, pts, tolerance=1e-9)
    part = foot_points(surf, x, pts, tolerance=1e-9, unconverged=0.01)
    left = ~part.converged
    assert 0 < int(left.sum()) <= 0.01 * len(pts)
    assert (part.distance >= full.distance - 1e-9 * diag).float().mean() > 0.999
    done = part.converged & full.converged
    assert torch.allclose(part.distance[done], full.distance[done], rtol=0, atol=1e-9 * diag)


def test_points_far_inside_a_curved_surface_converge():
    # Gauss–Newton converges linearly, at a rate of about the distance over the radius of
    # curvature: points halfway to the centre of a sphere-like surface take ~30 rounds to reach
    # 1e-9 (2 % of them converged within the 16 allowed); the Newton rounds (exact second
    # derivatives) that follow the first ones converge quadratically.
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=2)
    surf = loopdiff.LoopSurface(np.asarray(ico.faces))
    x = torch.from_numpy(np.asarray(ico.vertices, dtype=np.float64))
    rng = np.random.default_rng(0)
    d = rng.standard_normal((2000, 3))
    pts = torch.from_numpy(0.45 * d / np.linalg.norm(d, axis=1, keepdims=True))
    fp = foot_points(surf, x, pts, tolerance=1e-9)
    brute, _ = cKDTree(surf.tessellate(x, 6)[0].numpy()).query(pts.numpy())
    assert fp.converged.float().mean() >= 0.99
    assert np.all(fp.distance.numpy() <= brute + 1e-12)


def test_bad_points_are_rejected(scene):
    surf, x, _, _, _ = scene
    with pytest.raises(ValueError, match="points"):
        foot_points(surf, x, torch.zeros((0, 3), dtype=x.dtype))


def _l_shape_points(rng: np.random.Generator) -> np.ndarray:
    """Points on the surface of the union of a 2×1×1 and a 1×1×2 box (an L with a concave
    edge along x = 0, z = 0.5)."""
    import trimesh

    a = trimesh.creation.box(extents=[2, 1, 1])
    b = trimesh.creation.box(extents=[1, 1, 2])
    b.apply_translation([0.5, 0, 0.5])
    pa = trimesh.sample.sample_surface(a, 60_000, seed=1)[0]
    pb = trimesh.sample.sample_surface(b, 60_000, seed=2)[0]
    return np.concatenate([pa[~b.contains(pa)], pb[~a.contains(pb)]])


@pytest.mark.parametrize("rivals", [True, False])
def test_points_near_a_concave_edge_find_the_closer_sheet(rivals, monkeypatch):
    # Points in the concave quadrant next to the L's inner edge are close to two sheets (the
    # top of one box, the side of the other); the nearest tessellation seed is sometimes on
    # the farther one, whose local minimum the refinement then finds.  Oracle: the nearest
    # sample of a level-6 tessellation (4,096 per face), an upper bound on the distance.
    from fitting import projection
    from fitting.init import initial_mesh

    rng = np.random.default_rng(0)
    pts = _l_shape_points(rng)
    n = 4000
    q = np.stack(
        [-rng.uniform(0.0, 0.25, n), rng.uniform(-0.4, 0.4, n), 0.5 + rng.uniform(0.0, 0.25, n)],
        axis=1,
    )
    if not rivals:
        monkeypatch.setattr(projection, "_RIVAL_SEEDS", 1)
    wrong = 0
    for faces in (150, 300):
        v, f = initial_mesh(pts, faces=faces)
        surf = loopdiff.LoopSurface(f)
        x = torch.from_numpy(v)
        grid = surf.tessellation(6)
        dense = surf(x, torch.from_numpy(grid.face), torch.from_numpy(grid.uv)).numpy()
        bound, _ = cKDTree(dense).query(q)
        fp = foot_points(surf, x, torch.from_numpy(q), tolerance=1e-9)
        wrong += int((fp.distance.numpy() > bound + 1e-6).sum())
    # Measured: 6 of the 8,000 points with rival seeds (three of them inside the right face, in
    # a face that wraps around the edge at 150 faces), 15 without: the test tells them apart.
    if rivals:
        assert wrong <= 8
    else:
        assert wrong >= 12
