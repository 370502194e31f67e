"""Outliers (fitting.outliers): far clumps found by clustering, left out of the scale and the
mesh; isolated strays found by their neighbour distances, left out of the fit."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

import fitting
from fitting.init import initial_mesh
from fitting.outliers import _unique_cells, data_diagonal, far_points, sparse_points


def _sphere(n: int = 20_000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.standard_normal((n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def _scattered(n: int, seed: int = 1) -> np.ndarray:
    """``n`` points 6 to 10 radii from the origin in random directions (beyond the margin)."""
    rng = np.random.default_rng(seed)
    d = _sphere(n, seed + 10)
    return d * rng.uniform(6.0, 10.0, (n, 1))


def test_clean_data_has_no_far_points():
    assert not far_points(_sphere()).any()
    mesh = trimesh.creation.torus(1.0, 0.2)
    assert not far_points(np.asarray(trimesh.sample.sample_surface(mesh, 20_000, seed=0)[0])).any()


def test_scattered_points_far_away_are_found():
    pts = np.vstack([_sphere(), _scattered(30)])
    far = far_points(pts)
    assert far[-30:].all() and not far[:-30].any()


def test_a_small_far_clump_is_found():
    rng = np.random.default_rng(2)
    clump = np.array([6.0, 0.0, 0.0]) + 0.02 * rng.standard_normal((40, 3))
    far = far_points(np.vstack([_sphere(), clump]))
    assert far[-40:].all() and not far[:-40].any()


@pytest.mark.parametrize("case", ["near outliers", "second object", "thin spike", "near clump"])
def test_what_is_data_or_near_is_kept(case):
    rng = np.random.default_rng(3)
    sphere = _sphere()
    if case == "near outliers":  # 5 % uniform in a box 30 % larger: the fit's robust loss's job
        extra = rng.uniform(-1.6, 1.6, (1000, 3))
    elif case == "second object":  # as large as the first, far away
        extra = _sphere(20_000, 4) + np.array([8.0, 0.0, 0.0])
    elif case == "thin spike":  # few points, far out of the percentile box, but connected
        extra = np.outer(np.linspace(1.0, 3.0, 150), [0.0, 0.0, 1.0])
    else:  # a clump a quarter of the data's size away: a part of its own, kept
        extra = np.array([0.0, 0.0, 1.6]) + 0.02 * rng.standard_normal((40, 3))
    assert not far_points(np.vstack([sphere, extra])).any()


def test_absurdly_far_points_are_far():
    pts = np.vstack([_sphere(), [[1e25, 0.0, 0.0], [0.0, -1e300, 0.0]]])
    far = far_points(pts)
    assert far[-2:].all() and not far[:-2].any()


def test_data_diagonal_ignores_far_points():
    sphere = _sphere()
    clean = data_diagonal(sphere)
    assert clean == pytest.approx(np.linalg.norm(sphere.max(0) - sphere.min(0)))
    assert data_diagonal(np.vstack([sphere, _scattered(30)])) == clean


def test_unique_cells_match_numpy_also_for_huge_extents():
    rng = np.random.default_rng(5)
    ijk = rng.integers(-4, 6, (500, 3))
    ijk[0] = [10**7, -(10**7), 3]
    for case in range(2):
        if case:
            ijk[1] = [2**40, -(2**40), 2**40]  # the single-key encoding would overflow
        cells, index = _unique_cells(ijk)
        assert np.array_equal(cells[index], ijk)
        assert len(cells) == len(np.unique(ijk, axis=0))


def test_initial_mesh_leaves_far_points_out():
    sphere = _sphere()
    pts = np.vstack([sphere, _scattered(30)])
    with pytest.warns(RuntimeWarning, match=r"30 of 20030 points lie far .* row 20000"):
        v, _ = initial_mesh(pts, faces=500)
    assert np.abs(v).max() < 1.1  # the sphere's mesh, no part around the stray points
    ref, _ = initial_mesh(sphere, faces=500)
    assert np.abs(np.linalg.norm(v, axis=1) - 1.0).max() < 0.05
    assert len(v) == len(ref)


def test_fit_points_scales_by_the_data_and_fits_without_far_points():
    sphere = _sphere(6000)
    pts = np.vstack([sphere, _scattered(20)])
    with pytest.warns(RuntimeWarning, match="far outside"):
        res = fitting.fit_points(pts, faces=200, iterations=3, progress=False)
    assert res.metrics["far_points"] == 20
    assert res.metrics["diagonal"] == pytest.approx(data_diagonal(sphere))
    assert res.metrics["fit_points"] == 6000  # the far ones are measured, not fitted
    assert res.distances is not None and res.distances[-20:].min() > 1.5  # and measured
    near = res.distances[:-20] / res.metrics["diagonal"]
    assert np.sqrt(np.mean(near**2)) < 2e-3


# ---------------------------------------------------------------------------- isolated points
def _box_outliers(n: int, seed: int = 5) -> np.ndarray:
    """``n`` points uniform in the cube [-1.5, 1.5]³ around the unit sphere."""
    return np.random.default_rng(seed).uniform(-1.5, 1.5, (n, 3))


def _isolated(pts: np.ndarray) -> np.ndarray:
    return np.abs(np.linalg.norm(pts, axis=1) - 1.0) > 0.02


@pytest.mark.parametrize("fraction", [0.02, 0.1, 0.2])
def test_uniform_outliers_are_isolated_and_the_surface_is_not(fraction):
    sphere = _sphere(50_000)  # the outliers' share of a bounding box: 2-20 % of the points
    pts = np.vstack([sphere, _box_outliers(int(fraction * len(sphere)))])
    sparse = sparse_points(pts)
    assert not sparse[: len(sphere)].any()
    off = _isolated(pts[len(sphere) :])  # the few that fell onto the sphere are not strays
    assert sparse[len(sphere) :][off].mean() > 0.85


def test_clean_and_unevenly_sampled_surfaces_have_no_isolated_points():
    mesh = trimesh.creation.torus(1.0, 0.2)
    torus = np.asarray(trimesh.sample.sample_surface(mesh, 20_000, seed=0)[0])
    assert not sparse_points(torus).any()
    # A plane sampled 10 and 100 times more thinly on one half (spacings ~3x and ~10x the
    # dense half's, past the distance test): the sparse half lies on its neighbours' plane and
    # is kept.  The distance test alone flagged 94 % of the 100x half.
    rng = np.random.default_rng(3)
    dense = np.c_[rng.uniform(-1, 0, 20_000), rng.uniform(-1, 1, 20_000), np.zeros(20_000)]
    for n in (2_000, 200):
        thin = np.c_[rng.uniform(0, 1, n), rng.uniform(-1, 1, n), rng.normal(0, 1e-3, n)]
        assert not sparse_points(np.vstack([dense, thin])).any()
    # ... and so does a sphere sampled thinly on one side (curved, noisy neighbourhoods).
    sphere = _sphere(40_000, seed=8)
    thin_side = sphere[(sphere[:, 2] < 0) | (rng.random(len(sphere)) < 0.04)]
    thin_side = thin_side * (1.0 + rng.normal(0, 1e-3, (len(thin_side), 1)))
    assert not sparse_points(thin_side).any()
    # A small separate clump (a fragment of the room behind the object) is not isolated.
    clump = rng.normal(scale=0.02, size=(40, 3)) + np.array([0.0, 0.0, 2.0])
    assert not sparse_points(np.vstack([torus, clump]))[-40:].any()


def test_isolated_points_against_a_reference_sample():
    # Above the reference size the distances are taken to a random sample: the same verdict.
    sphere = _sphere(150_000, seed=4)
    pts = np.vstack([sphere, _box_outliers(3_000)])
    sparse = sparse_points(pts)
    assert not sparse[: len(sphere)].any()
    assert sparse[len(sphere) :][_isolated(pts[len(sphere) :])].mean() > 0.85
    tiny = _sphere(20)
    assert not sparse_points(tiny).any()  # too few points to judge


def test_fit_points_is_not_wrecked_by_ten_percent_uniform_outliers():
    # 10 % of the points uniform in the sphere's bounding box.  Fitted with them (Cauchy
    # weights, whose influence decays only as 1 / distance), control vertices that few points
    # see were pulled off the sphere: this very fit, with every point fitted, ended with a
    # radial deviation of 0.24 RMS and 1.19 at most.  The isolated ones are measured, not fitted.
    sphere = _sphere(50_000, seed=6)
    pts = np.vstack([sphere, _box_outliers(5_000, seed=7)])
    with pytest.warns(RuntimeWarning, match=r"points \(\d+\.\d %\) are isolated"):
        res = fitting.fit_points(pts, faces=2000, iterations=3, progress=False)
    assert res.metrics["sparse_points"] > 0.85 * _isolated(pts[50_000:]).sum()
    assert res.metrics["fit_points"] == 30_000  # the default subset: enough points are left
    grid = res.surface.tessellation(2)
    face, uv = torch.from_numpy(grid.face), torch.from_numpy(grid.uv)
    radius = np.linalg.norm(res.surface(torch.from_numpy(res.vertices), face, uv).numpy(), axis=1)
    assert np.sqrt(np.mean((radius - 1.0) ** 2)) < 2e-3  # 8.6e-5 measured
    assert np.abs(radius - 1.0).max() < 0.1  # 1e-3
