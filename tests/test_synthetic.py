"""Synthetic scans: what they promise (noise level, holes, stray points, a valid true surface)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

import fitting
import loopdiff
from fitting.synthetic import synthetic_scan, torus_mesh


def test_torus_control_mesh_is_closed_genus_one_with_extraordinary_vertices():
    v, f = torus_mesh()
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.euler_number == 0  # genus 1
    assert mesh.volume > 0  # outward orientation
    surf = loopdiff.LoopSurface(f)
    assert {5, 7} <= set(surf.valence.tolist())


@pytest.mark.parametrize("shape", ["torus", "blob"])
def test_clean_points_lie_on_the_true_surface_within_the_noise(shape):
    scan = synthetic_scan(3000, shape=shape, noise=1e-3, outliers=0.01, seed=2)
    surf = loopdiff.LoopSurface(scan.faces)
    fp = fitting.foot_points(surf, torch.from_numpy(scan.vertices), torch.from_numpy(scan.points))
    d = fp.distance.numpy() / scan.diagonal
    clean = d[~scan.outlier]
    # Gaussian noise of σ per axis: the normal component has RMS σ.
    assert 0.7e-3 < np.sqrt(np.mean(clean**2)) < 1.3e-3
    assert np.isclose(scan.outlier.mean(), 0.01, atol=0.002)
    assert np.median(d[scan.outlier]) > 10 * np.median(clean)


def test_holes_remove_points_and_seed_reproduces():
    full = synthetic_scan(5000, holes=0, outliers=0.0, seed=4)
    holey = synthetic_scan(5000, holes=4, hole_radius=0.05, outliers=0.0, seed=4)
    assert len(holey.points) < len(full.points) - 100
    again = synthetic_scan(5000, holes=4, hole_radius=0.05, outliers=0.0, seed=4)
    assert np.array_equal(holey.points, again.points)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="shape"):
        synthetic_scan(1000, shape="cube")
    with pytest.raises(ValueError, match="points"):
        synthetic_scan(10)
