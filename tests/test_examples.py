"""Every example runs and does what it says."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import loopdiff
from loopdiff.demo import blob_mesh

ROOT = Path(__file__).resolve().parents[1]


def run_example(name: str, cwd: Path, *args: str) -> str:
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / name), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.mark.parametrize("name", ["quickstart.py", "nn_module.py"])
def test_example_runs(name, tmp_path):
    stdout = run_example(name, tmp_path)
    if name == "quickstart.py":
        assert (tmp_path / "out" / "examples" / "limit.ply").stat().st_size > 0
    else:
        last = float(stdout.strip().splitlines()[-1].split()[-1])
        assert last < 1e-3  # the model reached the target surface


def test_shape_optimization_reaches_a_sphere(tmp_path):
    stdout = run_example("shape_optimization.py", tmp_path)
    before, after = (float(t) for t in stdout.strip().splitlines()[-1].split()[-3::2])
    assert before < 0.7 and after > 0.999  # isoperimetric quotient: 1 only for a sphere
    change = float(stdout.split("quadrature of the constraint: ")[1].split()[0])
    assert abs(change) < 1e-9
    out = tmp_path / "out" / "examples" / "shape_optimization"
    for name in ("shape_optimization.png", "control_after.obj", "limit_after.ply"):
        assert (out / name).stat().st_size > 0, name


def load_single_mesh(path: Path) -> trimesh.Trimesh:
    """The one mesh in ``path``, with its stored normals (``force="mesh"`` would drop them)."""
    loaded = trimesh.load(path, process=False)
    if isinstance(loaded, trimesh.Scene):
        (loaded,) = loaded.geometry.values()
    return loaded


def test_export_for_rendering_writes_normals_and_colours(tmp_path):
    run_example("export_for_rendering.py", tmp_path, "--level", "2")
    out = tmp_path / "out" / "examples" / "render"
    meshes = {s: load_single_mesh(out / f"limit.{s}") for s in ("obj", "ply", "glb")}
    ply = meshes["ply"]
    assert ply.is_watertight and len(ply.faces) == 80 * 16  # the blob has 80 control faces
    assert "mean_curvature" in ply.metadata["_ply_raw"]["vertex"]["data"].dtype.names
    # The exact limit normals are stored, not ones recomputed from the facets.
    vertices, faces = blob_mesh()
    points, _, normals = loopdiff.LoopSurface(faces).tessellate(
        torch.from_numpy(vertices), 2, return_normals=True
    )
    for suffix, mesh in meshes.items():
        np.testing.assert_allclose(mesh.vertices, points.numpy(), atol=1e-6, err_msg=suffix)
        np.testing.assert_allclose(mesh.vertex_normals, normals.numpy(), atol=1e-6, err_msg=suffix)
        colours = mesh.visual.vertex_colors
        assert colours.shape == (len(points), 4) and len(np.unique(colours, axis=0)) > 10


def test_fit_bunny_scan_falls_back_to_a_synthetic_scan(tmp_path):
    # An empty --data folder takes the fallback wherever ../shared/data exists.
    stdout = run_example("fit_bunny_scan.py", tmp_path, "--quick", "--data", str(tmp_path))
    assert "not found: fitting a synthetic scan" in stdout
    rms = float(stdout.split("RMS distance ")[1].split()[0])
    assert rms < 0.02  # of the scan's diagonal, after two quick iterations
    out = tmp_path / "out" / "examples" / "fit_bunny_scan"
    for name in ("control.obj", "limit.ply", "metrics.json", "convergence.png", "error.png"):
        assert (out / name).stat().st_size > 0, name


def held_out_numbers(stdout: str) -> tuple[float, float]:
    held = float(stdout.split("held-out IoU ")[1].split()[0])
    chamfer = float(stdout.split("Chamfer distance ")[1].split()[0])
    return held, chamfer


def test_silhouettes_held_out_on_the_synthetic_shape(tmp_path):
    stdout = run_example("silhouettes_held_out.py", tmp_path, "--quick", "--data", str(tmp_path))
    assert "not found: fitting the limit surface of loopdiff.demo.blob_mesh()" in stdout
    held, chamfer = held_out_numbers(stdout)
    assert held > 0.8 and chamfer < 0.03  # 10 steps at 48 x 48 from the visual hull
    out = tmp_path / "out" / "examples" / "silhouettes_held_out"
    for name in ("overlays.png", "held_out_overlays.png", "control.obj", "limit.ply"):
        assert (out / name).stat().st_size > 0, name
    report = json.loads((out / "held_out.json").read_text())
    assert len(report["held_out_iou"]) == 12
    assert report["chamfer_relative"] == pytest.approx(chamfer, rel=1e-2)  # printed to 3 digits


@pytest.mark.data
def test_silhouettes_held_out_on_spot(tmp_path):
    data = ROOT.parent / "shared" / "data"
    if not (data / "meshes" / "spot.obj").exists():
        pytest.skip(f"{data / 'meshes' / 'spot.obj'} not found")
    stdout = run_example("silhouettes_held_out.py", tmp_path, "--quick", "--data", str(data))
    assert "target: Spot" in stdout
    held, chamfer = held_out_numbers(stdout)
    assert held > 0.75 and chamfer < 0.03


def test_creases_and_boundaries_keeps_the_creases_on_their_bsplines(tmp_path):
    stdout = run_example("creases_and_boundaries.py", tmp_path, "--level", "2")
    line = next(s for s in stdout.splitlines() if "B-spline mask" in s)
    assert float(line.split("=")[-1].split()[0]) < 1e-12
    for name in ("smooth", "creased", "open"):
        assert (tmp_path / "out" / "examples" / "creases" / f"{name}.ply").stat().st_size > 0
    creased = trimesh.load(tmp_path / "out" / "examples" / "creases" / "creased.ply")
    smooth = trimesh.load(tmp_path / "out" / "examples" / "creases" / "smooth.ply")
    # Sharp: the creased limit of the split box is the box itself; the smooth one is rounder.
    assert np.abs(creased.vertices).max(axis=1).min() > 0.5 - 1e-9
    assert np.abs(smooth.vertices).max(axis=1).min() < 0.45
