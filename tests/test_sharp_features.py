"""The sharp-feature test behind fit_points(creases="auto"), against analytic surfaces."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from fitting.init import initial_mesh
from fitting.sharp_features import (
    KINK_RATIO,
    MIN_TESTED,
    SHARP_FRACTION,
    kink_ratios,
    sharp_features,
)

# One control edge, (-0.5, 0, 0) -> (0.5, 0, 0), of length 1; the data around it is a height
# field z(y) across it, sampled on [-1, 1]², with the two control faces' normals.
_EDGE = np.array([[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]])


def _ratio(height, slope: float, noise: float = 0.0, keep=None) -> float:
    """Kink ratio of the data ``z = height(y)`` (where ``keep(y)``) around the edge, faces
    sloping by ``±slope``."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1.0, 1.0, (4000, 2))
    if keep is not None:
        xy = xy[keep(xy[:, 1])]
    pts = np.column_stack([xy, height(xy[:, 1]) + noise * rng.standard_normal(len(xy))])
    na = np.array([0.0, slope, 1.0]) / np.hypot(slope, 1.0)  # face on the y > 0 side
    nb = np.array([0.0, -slope, 1.0]) / np.hypot(slope, 1.0)
    ratio = kink_ratios(pts, cKDTree(pts), _EDGE, np.array([[0, 1]]), na[None], nb[None])
    return float(ratio[0])


@pytest.mark.parametrize("noise", [0.0, 1e-3])
def test_a_ridge_is_kinked(noise: float) -> None:
    # Two planes meeting at 60° along the edge, then the ridge moved a fifth of the edge across
    # it (the data's feature line need not run along the control edge).
    slope = np.tan(np.radians(30.0))
    assert _ratio(lambda y: -slope * np.abs(y), slope, noise) > 5 * KINK_RATIO
    assert _ratio(lambda y: -slope * np.abs(y - 0.2), slope, noise) > 5 * KINK_RATIO


@pytest.mark.parametrize("noise", [0.0, 1e-3])
def test_a_tight_smooth_bend_is_not_kinked(noise: float) -> None:
    # A circular cylinder of radius 0.8 across the edge turns the normal by 56° over the
    # tested width (±0.75), more than the ridge above, and is smooth: the kink helps little
    # (its residual is the arc's departure from a quadric, ~1.5x smaller).
    radius = 0.8

    def arc(y: np.ndarray) -> np.ndarray:
        return np.sqrt(np.maximum(radius**2 - y**2, 0.0)) - radius

    ratio = _ratio(arc, np.tan(np.radians(28.0)), noise)
    assert 1.0 <= ratio < KINK_RATIO / 1.5


def test_noise_drowns_a_shallow_kink() -> None:
    # A 10° kink is clear in clean data and hidden by noise of 2 % of the edge length, which
    # raises both residuals alike.
    slope = np.tan(np.radians(5.0))
    assert _ratio(lambda y: -slope * np.abs(y), slope) > 20 * KINK_RATIO
    assert _ratio(lambda y: -slope * np.abs(y), slope, noise=0.02) < KINK_RATIO


def test_an_edge_with_data_on_one_side_only_is_not_tested() -> None:
    ratio = _ratio(lambda y: -np.abs(y), 1.0, keep=lambda y: y > 0.05)
    assert np.isnan(ratio)


def _sampled(mesh: trimesh.Trimesh, faces: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pts = np.asarray(trimesh.sample.sample_surface(mesh, 20_000, seed=3)[0], dtype=np.float64)
    v, f = initial_mesh(pts, faces=faces)
    return pts, v, f


def test_cad_shapes_are_sharp_and_smooth_ones_are_not() -> None:
    # Initial meshes built from samples of each shape, as fit_points builds them.
    box = sharp_features(*_sampled(trimesh.creation.box((1.0, 0.7, 0.4)), 200))
    cylinder = sharp_features(*_sampled(trimesh.creation.cylinder(0.5, 1.0, sections=96), 300))
    torus = sharp_features(*_sampled(trimesh.creation.torus(1.0, 0.3), 300))
    capsule = sharp_features(*_sampled(trimesh.creation.capsule(1.0, 0.4), 300))
    assert box.sharp and box.fraction > 0.6 and box.tested >= MIN_TESTED
    assert cylinder.sharp and cylinder.fraction > 0.3
    assert not torus.sharp and torus.fraction < 0.05 and torus.tested >= MIN_TESTED
    assert not capsule.sharp and capsule.fraction < 0.05
    assert box.as_dict()["kinked"] == box.kinked


def test_too_few_candidates_are_no_evidence() -> None:
    # A coarse sphere has no edge sharper than the candidate angle.  A triangular prism has
    # nine, fewer than MIN_TESTED: not called sharp, although more than SHARP_FRACTION of them
    # are kinked (its edges are as long as the prism, so other faces crowd the neighbourhoods
    # of some).  The box's 12 edges, all kinked, are enough.
    sphere = trimesh.creation.icosphere(2)
    pts = np.asarray(trimesh.sample.sample_surface(sphere, 5000, seed=1)[0])
    found = sharp_features(pts, sphere.vertices, sphere.faces)
    assert found.candidates == 0 and not found.sharp and found.fraction == 0.0
    prism = trimesh.creation.cylinder(0.6, 1.0, sections=3)
    pts = np.asarray(trimesh.sample.sample_surface(prism, 20_000, seed=1)[0])
    found = sharp_features(pts, prism.vertices, prism.faces)
    assert found.tested == 9 < MIN_TESTED and found.kinked > SHARP_FRACTION * 9
    assert not found.sharp
    box = trimesh.creation.box()
    pts = np.asarray(trimesh.sample.sample_surface(box, 20_000, seed=1)[0])
    found = sharp_features(pts, box.vertices, box.faces)
    assert found.tested == found.kinked == MIN_TESTED == 12 and found.sharp


def test_many_points_are_thinned_to_the_same_answer(monkeypatch) -> None:
    # Above MAX_POINTS a random choice of points is tested (with a tree of its own).
    from fitting import sharp_features as module

    box = trimesh.creation.box()
    pts = np.asarray(trimesh.sample.sample_surface(box, 20_000, seed=1)[0])
    full = sharp_features(pts, box.vertices, box.faces, tree=cKDTree(pts))
    monkeypatch.setattr(module, "MAX_POINTS", 5_000)
    thin = sharp_features(pts, box.vertices, box.faces, tree=cKDTree(pts))
    assert full.sharp and thin.sharp and thin.tested == full.tested == 12
