"""The demo runs headless, writes every output, and the outputs are what they claim."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg
import trimesh

from loopdiff import LoopSurface
from loopdiff.demo import blob_mesh, face_coloring, main

LEVEL = 2
PICTURES = ("limit_over_control.png", "isolines.png", "curvature.png", "eigenbasis.png")


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("demo")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["--out", str(out), "--level", str(LEVEL), "--check-level", "3"])
    assert rc == 0
    return out, buf.getvalue()


@pytest.fixture(scope="module")
def demo_out(demo_run: tuple[Path, str]) -> Path:
    return demo_run[0]


def test_report_names_every_output(demo_run: tuple[Path, str]) -> None:
    out, text = demo_run
    assert str(out.resolve()) in text
    for name in ("control.obj", "limit.ply", "summary.json", *PICTURES):
        assert name in text


def test_control_mesh_has_varied_extraordinary_vertices() -> None:
    verts, faces = blob_mesh(0)
    surf = LoopSurface(faces)  # closed, manifold, oriented, or this raises
    assert verts.shape == (surf.num_vertices, 3)
    assert {3, 4, 5, 7, 8} <= set(surf.valence.tolist())
    ev = surf.extraordinary[faces].sum(axis=1)
    assert (ev >= 2).any()
    colour = face_coloring(faces)
    ef = {(int(t[k]), int(t[(k + 1) % 3])): f for f, t in enumerate(faces) for k in range(3)}
    for (a, b), f in ef.items():
        assert colour[f] != colour[ef[(b, a)]]


def test_blob_is_deterministic() -> None:
    v1, f1 = blob_mesh(3)
    v2, f2 = blob_mesh(3)
    np.testing.assert_array_equal(v1, v2)
    np.testing.assert_array_equal(f1, f2)


def test_outputs_exist(demo_out: Path) -> None:
    for name in ("control.obj", "limit.ply", "summary.json", *PICTURES):
        assert (demo_out / name).is_file(), name
    assert not [p.name for p in demo_out.iterdir() if p.name.startswith(".")]  # no temp files


@pytest.mark.parametrize("name", PICTURES)
def test_pictures_are_real_images(demo_out: Path, name: str) -> None:
    img = mpimg.imread(demo_out / name)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    h, w = img.shape[:2]
    assert min(h, w) >= 600 and max(h, w) >= 900, img.shape
    rgb = img[..., :3]
    assert rgb.std() > 0.05, f"{name} looks blank"
    # Not just a title on white: a good share of the pixels are drawn.
    assert (rgb.min(axis=2) < 0.9).mean() > 0.05


def test_limit_mesh(demo_out: Path) -> None:
    mesh = trimesh.load(demo_out / "limit.ply", process=False, force="mesh")
    _, faces = blob_mesh(0)
    assert len(mesh.faces) == 4**LEVEL * len(faces)
    assert mesh.is_watertight
    control = trimesh.load(demo_out / "control.obj", process=False, force="mesh")
    assert len(control.faces) == len(faces)


def test_summary(demo_out: Path) -> None:
    s = json.loads((demo_out / "summary.json").read_text())
    assert set(s) >= {"control_mesh", "limit_mesh", "checks", "eigenbasis", "curvature", "timings"}
    cm = s["control_mesh"]
    assert cm["vertices"] == 42 and cm["faces"] == 80
    assert sum(cm["valence_histogram"].values()) == cm["vertices"]
    assert cm["faces_with_2plus_extraordinary_vertices"] >= 1
    lm = s["limit_mesh"]
    assert lm["level"] == LEVEL and lm["faces"] == 4**LEVEL * cm["faces"] and lm["watertight"]
    checks = s["checks"]
    assert checks["limit_mask_vs_evaluator_at_control_vertices"] < 1e-12
    assert checks[f"limit_mask_of_level{LEVEL}_subdivision_vs_tessellation"] < 1e-12
    assert checks[f"level{LEVEL}_matching_is_one_to_one"]
    assert 0 < checks["level3_subdivision_to_own_limit_point_max"] < 0.1
    assert s["eigenbasis"]["ring_eigenvalues_match"] < 1e-10
    assert s["eigenbasis"]["eigenvalues"][0] == pytest.approx(1.0)
    assert all(v >= 0 for v in s["timings"].values())
