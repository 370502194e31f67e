"""Open initial meshes (fitting.sheet): sheets of points get one side of their shell.

Oracles are the analytic surfaces the points are sampled from (hemisphere, planes) and the
topology they must have (Euler characteristic, boundary loops), never the mesher itself.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import fitting
from fitting.init import initial_mesh
from fitting.sheet import boundary_loops, bowtie_fans, fill_holes
from loopdiff import LoopSurface, MeshTopology

SCAN = Path(__file__).resolve().parents[2] / "shared" / "data" / "bunny-scans" / "bun000.ply"


def euler(faces: np.ndarray) -> int:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return int(np.unique(faces).size - len(np.unique(np.sort(e, axis=1), axis=0)) + len(faces))


def hemisphere(n: int, seed: int, noise: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p[:, 2] = np.abs(p[:, 2])
    return p * (1.0 + noise * rng.normal(size=(n, 1)))


def square(n: int, seed: int, hole: float = 0.0) -> np.ndarray:
    """Points on the square [-1, 1]² (z = 0), without a disk of radius ``hole`` at the centre."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1.0, 1.0, (2 * n, 2))
    p = p[np.hypot(p[:, 0], p[:, 1]) >= hole][:n]
    return np.c_[p, np.zeros(len(p))]


def open_mesh(pts: np.ndarray, faces: int, **kw) -> tuple[np.ndarray, np.ndarray]:
    with pytest.warns(RuntimeWarning, match="open surface"):
        v, f = initial_mesh(pts, faces, **kw)
    MeshTopology.from_faces(f, len(v), allow_boundary=True)  # manifold, oriented
    LoopSurface(f, num_vertices=len(v))
    assert abs(len(f) - faces) <= 0.05 * faces
    assert np.array_equal(np.unique(f), np.arange(len(v))), "unused vertices"
    return v, f


def test_hemisphere_gives_one_consistently_oriented_disk_on_the_sphere():
    pts = hemisphere(20_000, 1)
    v, f = open_mesh(pts, 800)
    assert euler(f) == 1
    loops = boundary_loops(f)
    assert len(loops) == 1
    assert np.abs(np.linalg.norm(v, axis=1) - 1.0).max() < 0.02
    # One side: every face normal points the same way across the sphere (all out or all in).
    a, b, c = (v[f[:, k]] for k in range(3))
    radial = np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c)
    assert (radial > 0).all() or (radial < 0).all()
    # The boundary follows the rim (z = 0, radius 1), not the voxel shell around it.
    rim = v[loops[0]]
    assert np.abs(rim[:, 2]).max() < 0.06
    # Every point has the mesh near it: the boundary reaches the data's edge.
    _, dist, _ = trimesh.proximity.closest_point(trimesh.Trimesh(v, f, process=False), pts[::4])
    assert dist.max() < 0.05


def test_fit_of_a_hemisphere_recovers_it():
    # The open limit surface, fitted to noisy points, lies on the unit sphere within the noise
    # and covers the points up to its boundary.
    pts = hemisphere(20_000, 2, noise=1e-3)
    with pytest.warns(RuntimeWarning, match="open surface"):
        res = fitting.fit_points(pts, faces=500, write_outputs=False)
    assert res.surface.topology.boundary_vertex.any()
    grid = res.surface.tessellation(2)
    x = res.surface(torch.from_numpy(res.vertices), grid.face, grid.uv).numpy()
    assert np.abs(np.linalg.norm(x, axis=1) - 1.0).max() < 0.01
    assert res.metrics["rms"] < 2e-3
    assert res.metrics["p99"] < 1e-2


def test_small_hole_is_bridged_and_a_large_one_kept():
    pts = square(20_000, 3, hole=0.15)
    v, f = open_mesh(pts, 600)  # holes up to an eighth of the diagonal (0.35) are bridged
    assert euler(f) == 1 and len(boundary_loops(f)) == 1
    assert np.abs(v[:, 2]).max() < 1e-6  # a plane stays planar
    v, f = open_mesh(pts, 600, closing=0.05)  # bridge only holes up to radius 0.05
    assert euler(f) == 0 and len(boundary_loops(f)) == 2
    inner = min(boundary_loops(f), key=len)
    r = np.hypot(v[inner, 0], v[inner, 1])
    # At 600 faces (edges ~0.1 long) the decimated hole may keep only three vertices around the
    # circle of radius 0.15.
    assert len(inner) >= 3 and r.min() > 0.05 and r.max() < 0.3


def test_separate_sheets_are_all_kept():
    a = square(10_000, 4)
    b = square(5_000, 5) * 0.5 + [3.0, 0.0, 1.0]
    v, f = open_mesh(np.concatenate([a, b]), 600)
    assert euler(f) == 2 and len(boundary_loops(f)) == 2
    assert (v[:, 0] > 2.0).any() and (v[:, 0] < 1.5).any()


def test_closed_data_is_not_a_sheet():
    # Dense enough that the shell has no gaps: its outer and inner layers are separate parts,
    # each all on one side of the sphere.  (Sparser random points leave gaps wider than the
    # band radius, through which the layers join: surface="open" then cuts a hole there.)
    p = np.random.default_rng(6).normal(size=(40_000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    with pytest.raises(ValueError, match="do not look like an open sheet"):
        initial_mesh(p, 500, surface="open")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # auto: closed, no open-surface warning
        v, f = initial_mesh(p[:10_000], 500)
    MeshTopology.from_faces(f, len(v))


def test_bowtie_fans_keep_the_largest_fan():
    # Vertex 0 is shared by a fan of two faces and a single face: the single one goes.
    tris = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 5]])
    assert bowtie_fans(tris).tolist() == [2]
    assert bowtie_fans(tris[:2]).size == 0


def test_boundary_loops_follow_the_faces_and_holes_fill():
    # An annulus of 8 quads: outer ring 0..7, inner ring 8..15.
    n = 8
    t = 2 * np.pi * np.arange(n) / n
    v = np.r_[np.c_[2 * np.cos(t), 2 * np.sin(t), 0 * t], np.c_[np.cos(t), np.sin(t), 0 * t]]
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[i, j, n + j], [i, n + j, n + i]]
    f = np.array(f)
    loops = boundary_loops(f)
    assert sorted(len(lp) for lp in loops) == [8, 8]
    outer = next(lp for lp in loops if lp[0] < n)
    # The outer loop runs in the faces' direction: counter-clockwise seen from +z.
    assert (np.diff(np.unwrap(t[outer])) > 0).all()
    v2, f2, filled = fill_holes(v, f, radius=2.0)  # inner loop: length 6.1 <= 2π·2
    assert filled == 1 and len(boundary_loops(f2)) == 1 and euler(f2) == 1
    MeshTopology.from_faces(f2, len(v2), allow_boundary=True)
    assert fill_holes(v, f, radius=0.5)[2] == 0  # the hole is larger than that


@pytest.mark.data
def test_single_range_scan_gives_an_open_mesh_of_its_parts():
    # One Cyberware view of the bunny (bun000): an open sheet with a separate ear and paw.
    if not SCAN.exists():
        pytest.skip(f"{SCAN} not found (see ../shared/data)")
    pts = fitting.load_points(SCAN)
    v, f = open_mesh(pts, 2000)
    loops = boundary_loops(f)
    assert len(loops) >= 2  # at least the head and the far ear are separate sheets
    _, dist, _ = trimesh.proximity.closest_point(trimesh.Trimesh(v, f, process=False), pts[::5])
    diag = np.linalg.norm(pts.max(0) - pts.min(0))
    assert np.mean(dist < 0.01 * diag) > 0.995
