"""Quadric decimation at a well-conditioned scale (fitting.decimation): the result does not depend
on the input's units, and is closer to the input than fast_simplification at a small scale."""

import numpy as np
import pytest
import trimesh

import fitting.decimation as decimation
from fitting.decimation import quadric_decimation


def _bumpy_sphere(diagonal: float) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere (20,480 faces) with bumps of varied size, scaled to a bounding-box diagonal of
    about ``diagonal``: its quadric errors differ from place to place, as a real mesh's do."""
    s = trimesh.creation.icosphere(subdivisions=5)
    v = np.asarray(s.vertices)
    r = 1.0 + 0.15 * np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1]) + 0.05 * np.sin(9 * v[:, 2])
    v = v * r[:, None]
    v = v * diagonal / np.linalg.norm(v.max(0) - v.min(0))
    return v, np.asarray(s.faces)


def _rms_to(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> float:
    """RMS distance from ``points`` to the mesh (exact point-to-triangle distances)."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    _, d, _ = trimesh.proximity.closest_point(mesh, points)
    return float(np.sqrt(np.mean(d**2)))


def test_result_does_not_depend_on_units_or_position():
    v, f = _bumpy_sphere(1.0)
    va, fa = quadric_decimation(v, f, 1000)
    moved = v * 1e-3 + np.array([5e3, -2e3, 7e2])  # millimetres to metres, far from the origin
    vb, fb = quadric_decimation(moved, f, 1000)
    assert 995 <= len(fa) <= 1000
    # Identical collapses; the vertices agree to rounding (the offset costs ~1e-13 relative).
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_allclose((vb - np.array([5e3, -2e3, 7e2])) * 1e3, va, atol=1e-6)


def test_closer_to_the_input_than_fast_simplification_at_a_small_scale():
    import fast_simplification

    v, f = _bumpy_sphere(0.25)  # the Stanford bunny's size in metres
    samples = np.asarray(trimesh.Trimesh(v, f).sample(20_000, seed=1))
    ours = _rms_to(*quadric_decimation(v, f, 1000), samples)
    vr, fr = fast_simplification.simplify(v, f, target_count=1000)
    raw = _rms_to(vr, fr, samples)
    assert ours < 0.7 * raw, (ours, raw)


def test_a_scale_too_large_for_the_thresholds_still_reaches_the_target(monkeypatch):
    v, f = _bumpy_sphere(1.0)
    monkeypatch.setattr(decimation, "DIAGONAL", 1e7)  # errors above every threshold at first
    vd, fd = quadric_decimation(v, f, 500)
    assert len(fd) <= 505
    assert np.isfinite(vd).all()


@pytest.mark.parametrize("target", [20_480, 30_000])
def test_a_target_at_or_above_the_face_count_returns_the_mesh(target):
    v, f = _bumpy_sphere(1.0)
    vd, fd = quadric_decimation(v, f, target)
    np.testing.assert_array_equal(fd, f)
    np.testing.assert_array_equal(vd, v)


def test_a_diagonal_that_is_not_positive_is_refused():
    v, f = _bumpy_sphere(1.0)
    with pytest.raises(ValueError, match="diagonal must be positive, got 0"):
        quadric_decimation(v, f, 500, diagonal=0.0)
