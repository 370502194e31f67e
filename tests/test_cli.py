"""The command line (``python -m loopdiff ...``) on real files in a temporary folder."""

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
from loopdiff.cli import main


def run(*args: object, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "loopdiff", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture
def ico(tmp_path: Path) -> Path:
    m = trimesh.creation.icosphere(subdivisions=1)
    return loopdiff.save_mesh(loopdiff.to_trimesh(m.vertices, m.faces), tmp_path / "ico.obj")


def test_help_subprocess(tmp_path: Path) -> None:
    res = run("--help", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    for cmd in ("info", "tessellate", "evaluate", "fit-points", "demo"):
        assert cmd in res.stdout


@pytest.mark.parametrize("cmd", ["info", "tessellate", "evaluate", "fit-points", "demo"])
def test_subcommand_help(cmd: str, capsys: pytest.CaptureFixture[str]) -> None:
    # In-process (same code path as the console script) to keep the suite fast.
    assert main([cmd, "--help"]) == 0
    text = capsys.readouterr().out
    assert f"loopdiff {cmd}" in text and "--quiet" in text


def test_usage_error_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tessellate", "mesh.obj"]) == 2  # -o missing
    assert "required" in capsys.readouterr().err


def test_info(ico: Path) -> None:
    res = run("info", ico.name, cwd=ico.parent)
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert "valence histogram" in out
    assert "     5: 12" in out and "     6: 30" in out
    assert "vertices: 42" in out and "faces: 80" in out and "components: 1" in out
    assert "extraordinary vertices (valence != 6): 12" in out
    assert "boundary edges: 0" in out
    assert "valid: yes" in out


def test_info_non_manifold_and_missing(tmp_path: Path) -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1.0]])
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])  # three faces on edge (0, 1)
    loopdiff.save_mesh(loopdiff.to_trimesh(v, f), tmp_path / "bad.obj")
    # One interpreter for both files keeps the test fast; the exit codes are main()'s.
    code = (
        "import sys; from loopdiff.cli import main; "
        "a = main(['info', 'bad.obj']); b = main(['info', 'missing.obj']); "
        "c = main(['tessellate', 'nope.obj', '-l', '1', '-o', 'out.ply']); "
        "sys.exit(100 * a + 10 * b + c)"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 222, res.stderr
    lines = res.stderr.splitlines()
    assert "loopdiff: error: bad.obj: non-manifold edge (0, 1)" in lines[0]
    assert "valid: no" in res.stdout
    assert lines[1] == "loopdiff: error: missing.obj: no such file"
    assert lines[2] == "loopdiff: error: nope.obj: no such file"
    assert not (tmp_path / "out.ply").exists()


def test_tessellate_and_evaluate(ico: Path) -> None:
    tmp = ico.parent
    level = 2
    lines = ["face,u,v", "0,0.2,0.3", "5,0,0", "79,0.5,0.5", "17 0.1 0.0"]
    (tmp / "params.csv").write_text("\n".join(lines) + "\n")
    res = run("tessellate", ico.name, "--level", level, "-o", "limit.ply", cwd=tmp)
    assert res.returncode == 0, res.stderr
    res2 = run("evaluate", ico.name, "--params", "params.csv", "-o", "eval.csv", cwd=tmp)
    assert res2.returncode == 0, res2.stderr

    limit = trimesh.load(tmp / "limit.ply", process=False)  # load_mesh drops the normals
    assert isinstance(limit, trimesh.Trimesh)
    assert len(limit.faces) == 4**level * 80
    assert limit.is_watertight
    v, f = loopdiff.load_mesh(ico)
    surf = loopdiff.LoopSurface(f)
    pts, _, nrm = surf.tessellate(torch.from_numpy(v), level, return_normals=True)
    np.testing.assert_allclose(limit.vertices, pts.numpy(), atol=1e-6)
    np.testing.assert_allclose(limit.vertex_normals, nrm.numpy(), atol=1e-5)

    with open(tmp / "eval.csv") as fh:
        header = fh.readline().strip().split(",")
    table = np.loadtxt(tmp / "eval.csv", delimiter=",", skiprows=1)
    assert table.shape == (4, len(header))
    col = {name: i for i, name in enumerate(header)}
    face = torch.tensor([0, 5, 79, 17])
    uv = torch.tensor([[0.2, 0.3], [0, 0], [0.5, 0.5], [0.1, 0]], dtype=torch.float64)
    ref = surf.evaluate(torch.from_numpy(v), face, uv, order=2)
    np.testing.assert_array_equal(table[:, col["face"]], face.numpy())
    for name in ("position", "du", "dv", "duu", "duv", "dvv", "normal"):
        got = table[:, [col[f"{name}_{c}"] for c in "xyz"]]
        np.testing.assert_allclose(got, getattr(ref, name).numpy(), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(table[:, col["mean_curvature"]], ref.mean_curvature.numpy())
    np.testing.assert_allclose(table[:, col["gaussian_curvature"]], ref.gaussian_curvature.numpy())


def test_evaluate_npz_and_bad_params(ico: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tmp = ico.parent
    np.savez(tmp / "p.npz", face=np.array([1, 2]), uv=np.array([[0.1, 0.2], [0.3, 0.3]]))
    assert (
        main(["-q", "evaluate", str(ico), "-p", str(tmp / "p.npz"), "-o", str(tmp / "e.npz")]) == 0
    )
    with np.load(tmp / "e.npz") as d:
        assert d["position"].shape == (2, 3) and d["gaussian_curvature"].shape == (2,)
    (tmp / "bad.csv").write_text("0,0.8,0.8\n")  # outside the triangle
    assert main(["evaluate", str(ico), "-p", str(tmp / "bad.csv"), "-o", str(tmp / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert f"loopdiff: error: {tmp / 'bad.csv'}: " in err and "outside the triangle" in err
    assert not (tmp / "x.csv").exists()


def test_fit_points(ico: Path) -> None:
    tmp = ico.parent
    v, f = loopdiff.load_mesh(ico)
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(0)
    face = torch.from_numpy(rng.integers(0, len(f), 3000))
    uv = torch.from_numpy(rng.dirichlet(np.ones(3), 3000)[:, 1:])
    pts = surf(torch.from_numpy(v * 1.05), face, uv).numpy()  # a slightly larger limit surface
    np.savetxt(tmp / "cloud.xyz", pts)
    # adam: the default lm spends ~10 s compiling with jax, too long for this suite.
    args = "fit-points cloud.xyz --init ico.obj --iterations 2 --sample 2000 --method adam"
    res = run(*args.split(), "--seed", 1, "-o", "fit", cwd=tmp)
    assert res.returncode == 0, res.stderr
    assert "RMS" in res.stdout and "outputs in" in res.stdout
    for name in ("control.obj", "limit.ply", "metrics.json"):
        assert (tmp / "fit" / name).is_file(), name
    metrics = json.loads((tmp / "fit" / "metrics.json").read_text())["metrics"]
    assert metrics["points"] == 3000 and metrics["fit_points"] == 2000
    assert metrics["rms"] < 1e-2
