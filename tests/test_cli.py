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

MESH_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes"
COMMANDS = ["info", "repair", "tessellate", "evaluate", "fit-points", "fit-silhouettes", "demo"]


def run(*args: object, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "loopdiff", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


def run_mains(
    calls: list[list[str]], cwd: Path
) -> tuple[list[int], subprocess.CompletedProcess[str]]:
    """Run ``main(call)`` for every call in one fresh interpreter (faster than one process per
    command); returns the exit codes and the process, whose stdout no longer holds the codes."""
    code = (
        "import json, sys; from loopdiff.cli import main; "
        f"codes = [main(c) for c in {calls!r}]; print(json.dumps(codes))"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, res.stderr
    out, _, last = res.stdout.rstrip("\n").rpartition("\n")
    res.stdout = out + "\n" if out else ""
    return json.loads(last), res


@pytest.fixture
def ico(tmp_path: Path) -> Path:
    m = trimesh.creation.icosphere(subdivisions=1)
    return loopdiff.save_mesh(loopdiff.to_trimesh(m.vertices, m.faces), tmp_path / "ico.obj")


def test_help_subprocess(tmp_path: Path) -> None:
    res = run("--help", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    for cmd in COMMANDS:
        assert cmd in res.stdout


@pytest.mark.parametrize("cmd", COMMANDS)
def test_subcommand_help(cmd: str, capsys: pytest.CaptureFixture[str]) -> None:
    # In-process (same code path as the console script) to keep the suite fast.
    assert main([cmd, "--help"]) == 0
    text = capsys.readouterr().out
    assert f"loopdiff {cmd}" in text and "--quiet" in text


def test_usage_error_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tessellate", "mesh.obj"]) == 2  # -o missing
    assert "required" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["-3", "many", "1.5"])
def test_fit_points_bad_sample_exits_2(bad: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fit-points", "cloud.xyz", "--sample", bad, "-o", "out"]) == 2
    err = capsys.readouterr().err
    assert "--sample" in err and bad in err


def test_info(ico: Path) -> None:
    res = run("info", ico.name, cwd=ico.parent)
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert "valence histogram" in out
    assert "     5: 12" in out and "     6: 30" in out
    assert "vertices: 42" in out and "faces: 80" in out and "components: 1" in out
    assert "extraordinary vertices (valence != 6, on a boundary != 4): 12" in out
    assert "boundary edges: 0 (in 0 loops)" in out and "non-manifold edges: 0" in out
    assert "faces with >= 2 extraordinary vertices (isolated): 0" in out
    assert "valid: yes" in out


def test_info_open_mesh_is_valid_and_counts_its_loops(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m = trimesh.creation.icosphere(subdivisions=1)
    keep = np.ones(len(m.faces), dtype=bool)
    keep[[0, 40]] = False  # two holes far apart
    loopdiff.save_mesh(loopdiff.to_trimesh(m.vertices, m.faces[keep]), tmp_path / "open.ply")
    assert main(["info", str(tmp_path / "open.ply")]) == 0
    out = capsys.readouterr().out
    assert "boundary edges: 6 (in 2 loops)" in out
    # The 6 rim vertices keep their valence (5 or 6) but are boundary vertices now, irregular
    # unless of valence 4; 10 of the icosphere's 12 valence-5 vertices are interior: 16.
    assert "extraordinary vertices (valence != 6, on a boundary != 4): 16" in out
    assert out.rstrip().endswith(
        "valid: yes (open: 2 boundary loops; manifold, consistently oriented)"
    )
    # repair keeps the holes and says the same (LoopSurface evaluates open meshes).
    fixed, report = tmp_path / "fixed.obj", tmp_path / "report.json"
    assert (
        main(["repair", str(tmp_path / "open.ply"), "-o", str(fixed), "--json", str(report)]) == 0
    )
    out = capsys.readouterr().out
    assert "\nvalid: yes (open: 2 boundary loops; manifold, consistently oriented)\n" in out
    assert "closed meshes only" not in out
    assert json.loads(report.read_text())["loop_surface_ready"] is True


def test_info_non_manifold_and_missing(tmp_path: Path) -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1.0]])
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])  # three faces on edge (0, 1)
    loopdiff.save_mesh(loopdiff.to_trimesh(v, f), tmp_path / "bad.obj")
    codes, res = run_mains(
        [
            ["info", "bad.obj"],
            ["info", "missing.obj"],
            ["tessellate", "nope.obj", "-l", "1", "-o", "out.ply"],
        ],
        tmp_path,
    )
    assert codes == [2, 2, 2], res.stderr
    lines = res.stderr.splitlines()
    assert "loopdiff: error: bad.obj: non-manifold edge (0, 1)" in lines[0]
    # An open mesh, but the non-manifold edge is what makes it invalid.
    assert "boundary edges: 6 (in 1 loop)" in res.stdout
    assert "valid: no: non-manifold edge (0, 1)" in res.stdout
    assert "valid: yes" not in res.stdout
    assert lines[1] == "loopdiff: error: missing.obj: no such file"
    assert lines[2] == "loopdiff: error: nope.obj: no such file"
    assert not (tmp_path / "out.ply").exists()


def test_info_counts_crease_candidates_and_suggests_repair(tmp_path: Path) -> None:
    fandisk, teapot = MESH_DIR / "fandisk.obj", MESH_DIR / "teapot.obj"
    if not (fandisk.exists() and teapot.exists()):
        pytest.skip(f"{MESH_DIR} not found (see ../shared/data)")
    res = run("info", fandisk, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "crease candidates (dihedral angle > 30 deg, loopdiff.tag_creases): 722 edges" in (
        res.stdout
    )
    res = run("tessellate", teapot, "--level", "1", "-o", "t.ply", cwd=tmp_path)
    assert res.returncode == 2
    assert "loopdiff repair" in res.stderr and not (tmp_path / "t.ply").exists()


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


def open_cap(path: Path) -> Path:
    """An icosphere with the faces of its top cap (centroid z > 0.7) removed: one hole."""
    m = trimesh.creation.icosphere(subdivisions=2)
    keep = m.vertices[m.faces].mean(axis=1)[:, 2] < 0.7
    return loopdiff.save_mesh(loopdiff.to_trimesh(m.vertices, m.faces[keep]), path)


def test_tessellate_and_evaluate_open_mesh(tmp_path: Path) -> None:
    open_cap(tmp_path / "open.obj")
    v, f = loopdiff.load_mesh(tmp_path / "open.obj")
    (tmp_path / "params.csv").write_text("face,u,v\n0,0.2,0.3\n7,0,0\n")
    level = 2
    res = run("tessellate", "open.obj", "--level", level, "-o", "limit.ply", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    res2 = run(
        *("evaluate", "open.obj", "-p", "params.csv", "-o", "eval.npz"),
        *("--boundary", "edge_and_corner"),
        cwd=tmp_path,
    )
    assert res2.returncode == 0, res2.stderr
    res3 = run("info", "open.obj", cwd=tmp_path)
    assert res3.returncode == 0, res3.stderr
    assert "valid: yes (open: 1 boundary loop; manifold, consistently oriented)" in res3.stdout

    limit = trimesh.load(tmp_path / "limit.ply", process=False)
    assert isinstance(limit, trimesh.Trimesh)
    assert len(limit.faces) == 4**level * len(f)
    assert np.isfinite(limit.vertices).all() and np.isfinite(limit.vertex_normals).all()
    assert not limit.is_watertight
    # Each control boundary edge becomes 2**level boundary edges of the limit mesh.
    _, counts = np.unique(np.sort(limit.edges, axis=1), axis=0, return_counts=True)
    c_edges, c_counts = np.unique(
        np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1),
        axis=0,
        return_counts=True,
    )
    boundary = c_edges[c_counts == 1]
    assert (counts == 1).sum() == 2**level * len(boundary) > 0
    # Independent oracle: a smooth boundary vertex's limit point is (p_prev + 4 p + p_next) / 6
    # of its two boundary neighbours (the cubic B-spline of the boundary polygon).
    for i in np.unique(boundary):
        a, b = boundary[(boundary == i).any(axis=1)].sum(axis=1) - i
        want = (v[a] + 4 * v[i] + v[b]) / 6
        assert np.linalg.norm(limit.vertices - want, axis=1).min() < 1e-6, i
    surf = loopdiff.LoopSurface(f, num_vertices=len(v))
    pts, _ = surf.tessellate(torch.from_numpy(v), level)
    np.testing.assert_allclose(limit.vertices, pts.numpy(), atol=1e-6)

    corner = loopdiff.LoopSurface(f, num_vertices=len(v), boundary="edge_and_corner")
    ref = corner.evaluate(
        torch.from_numpy(v),
        torch.tensor([0, 7]),
        torch.tensor([[0.2, 0.3], [0.0, 0.0]], dtype=torch.float64),
        order=2,
    )
    with np.load(tmp_path / "eval.npz") as d:
        for name in ("position", "du", "dv", "normal"):
            np.testing.assert_allclose(d[name], getattr(ref, name).numpy(), rtol=1e-13, atol=1e-14)
        assert np.isfinite(d["mean_curvature"]).all()


def subdivided_box(path: Path) -> Path:
    """A unit cube (corners at +-0.5) with 32 coplanar triangles per side."""
    box = trimesh.creation.box().subdivide().subdivide()
    return loopdiff.save_mesh(loopdiff.to_trimesh(box.vertices, box.faces), path)


def test_tessellate_creases_make_a_box_sharp(tmp_path: Path) -> None:
    subdivided_box(tmp_path / "box.obj")
    v, f = loopdiff.load_mesh(tmp_path / "box.obj")
    edges, _ = loopdiff.creases.tag_creases(v, f, 30.0)
    assert len(edges) == 48  # the cube's 12 edges, 4 control edges each
    lines = ["# the cube's edges, as tag_creases finds them", "a,b,sharpness"]
    lines += [f"{a} {b}" if i % 2 else f"{a},{b},inf" for i, (a, b) in enumerate(edges)]
    (tmp_path / "creases.txt").write_text("\n".join(lines) + "\n")
    tess = ["tessellate", "box.obj", "-l", "2"]
    codes, res = run_mains(
        [
            [*tess, "-o", "smooth.ply"],
            [*tess, "--crease-angle", "30", "-o", "a.ply"],
            [*tess, "--creases", "creases.txt", "-o", "f.ply"],
        ],
        tmp_path,
    )
    assert codes == [0, 0, 0], res.stderr
    assert "48 crease edges" in res.stdout
    smooth, by_angle, by_file = (
        loopdiff.load_mesh(tmp_path / name)[0] for name in ("smooth.ply", "a.ply", "f.ply")
    )
    assert len(smooth) == len(by_angle) == len(by_file)
    # Every side is flat and bounded by infinitely sharp creases meeting in corners, so the
    # sharp limit surface is the cube itself; the smooth one is rounded at edges and corners.
    np.testing.assert_allclose(np.abs(by_angle).max(axis=1), 0.5, atol=1e-6)
    assert np.abs(smooth).max(axis=1).min() < 0.45
    assert np.abs(by_angle - smooth).max() > 0.05
    for corner in np.array(np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [-0.5, 0.5])).reshape(3, -1).T:
        assert np.linalg.norm(by_angle - corner, axis=1).min() < 1e-6  # interpolated
        assert np.linalg.norm(smooth - corner, axis=1).min() > 0.05  # cut off
    np.testing.assert_allclose(by_file, by_angle, atol=1e-12)  # the same tags, from a file


def test_creases_file_errors_name_the_file_and_line(tmp_path: Path) -> None:
    subdivided_box(tmp_path / "box.obj")
    v, f = loopdiff.load_mesh(tmp_path / "box.obj")
    a, b, c = (int(x) for x in f[0])
    far = int(np.argmax(np.linalg.norm(v - v[a], axis=1)))  # the opposite corner: no edge
    files = {
        "words.txt": f"{a} {b}\n{b},{c},2\n{c} oops\n",  # line 3
        "negative.txt": f"# creases\n{a} {b} -1\n",  # line 2
        "range.csv": f"a,b\n{a} {b}\n{a} {len(v)}\n",  # line 3: no such vertex
        "no_edge.txt": f"{a} {far} inf\n",
        "twice.txt": f"{a} {b}\n\n{b} {a} 3\n",  # line 3 repeats line 1
        "columns.txt": f"{a} {b} 1 2\n",
    }
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    cases = [["tessellate", "box.obj", "--creases", n, "-o", "out.ply"] for n in files]
    cases.append(["evaluate", "box.obj", "--creases", "missing.txt", "-p", "p.csv", "-o", "e.csv"])
    codes, res = run_mains(cases, tmp_path)
    assert codes == [2] * len(cases), res.stdout + res.stderr
    errors = res.stderr.splitlines()
    assert len(errors) == len(cases), res.stderr
    assert errors[0].startswith("loopdiff: error: words.txt: line 3: vertex ids must be integers")
    assert errors[1].startswith("loopdiff: error: negative.txt: line 2: sharpness must be >= 0")
    assert errors[2] == (
        f"loopdiff: error: range.csv: line 3: vertex {len(v)} is not in the mesh (V = {len(v)})"
    )
    assert (
        errors[3]
        == f"loopdiff: error: no_edge.txt: line 1: ({a}, {far}) is not an edge of the mesh"
    )
    assert errors[4] == (
        f"loopdiff: error: twice.txt: line 3: edge {(min(a, b), max(a, b))} is already on line 1"
    )
    assert errors[5].startswith("loopdiff: error: columns.txt: line 1: expected 'a b [sharpness]'")
    assert errors[6] == "loopdiff: error: missing.txt: no such file"
    assert not (tmp_path / "out.ply").exists() and not (tmp_path / "e.csv").exists()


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
    # --coarse-to-fine: the init is the coarse mesh, fitted, subdivided once, refitted
    args = "fit-points cloud.xyz --init ico.obj --iterations 1 --sample 2000 --method adam"
    res = run(*args.split(), "--coarse-to-fine", 1, "-o", "fit2", cwd=tmp)
    assert res.returncode == 0, res.stderr
    metrics = json.loads((tmp / "fit2" / "metrics.json").read_text())["metrics"]
    assert metrics["control_faces"] == 4 * len(f)
    assert [s["faces"] for s in metrics["stages"]] == [len(f), 4 * len(f)]


def soup_obj(path: Path, flip: tuple[int, ...] = ()) -> Path:
    """An icosphere as an OBJ 'soup' (three vertices per face), some faces reversed."""
    m = trimesh.creation.icosphere(subdivisions=1)
    faces = np.arange(3 * len(m.faces)).reshape(-1, 3)
    faces[list(flip)] = faces[list(flip)][:, ::-1]
    return loopdiff.save_mesh(loopdiff.to_trimesh(m.vertices[m.faces].reshape(-1, 3), faces), path)


def test_repair_makes_a_soup_one_closed_mesh(tmp_path: Path) -> None:
    soup_obj(tmp_path / "soup.obj", flip=(3, 7))
    codes, res = run_mains(
        [
            ["info", "soup.obj"],
            ["repair", "soup.obj", "-o", "fixed.ply", "--json", "report.json"],
            ["info", "fixed.ply"],
        ],
        tmp_path,
    )
    assert codes == [0, 0, 0], res.stderr
    before, after = res.stdout.split("repaired soup.obj -> ")
    # A soup is valid as it is (80 separate open triangles), just not one surface.
    assert "components: 80" in before and "boundary edges: 240 (in 80 loops)" in before
    assert "valid: yes (open: 80 boundary loops; manifold, consistently oriented)" in before
    assert "merged vertices: 198" in after and "flipped faces: 2" in after
    repaired, info = after.split("mesh: fixed.ply")
    assert "\nvalid: yes (closed, manifold, consistently oriented)\nwrote report.json" in repaired
    assert "components: 1" in info
    assert info.rstrip().endswith("valid: yes (closed, manifold, consistently oriented)")
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["loop_surface_ready"] and report["vertices_out"] == 42
    assert report["changes"]["flipped_faces"] == [3, 7]
    v, f = loopdiff.load_mesh(tmp_path / "fixed.ply")
    assert len(v) == 42 and len(f) == 80
    loopdiff.LoopSurface(f)


def test_repair_bad_input_exits_2_and_writes_nothing(
    ico: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tmp = ico.parent
    assert main(["repair", str(tmp / "missing.obj"), "-o", str(tmp / "a.obj")]) == 2
    assert main(["repair", str(ico), "-o", str(tmp / "a.xyz")]) == 2
    assert main(["repair", str(ico), "-o", str(tmp / "a.obj"), "--merge-tolerance", "-1"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0] == f"loopdiff: error: {tmp / 'missing.obj'}: no such file"
    assert "unsupported output format 'xyz'" in err[1]
    assert "--merge-tolerance must be finite and >= 0" in err[2]
    assert not (tmp / "a.obj").exists() and not (tmp / "a.xyz").exists()


@pytest.mark.data
@pytest.mark.parametrize(
    ("name", "before", "after"),
    [
        ("spot", "non-manifold vertex", "valid: yes (closed, manifold"),
        ("teapot", "non-manifold vertex", "valid: yes (open: 6 boundary loops; manifold"),
        # The beetle is open but otherwise valid as it is; repair merges two of its loops.
        ("beetle", None, "valid: yes (open: 54 boundary loops; manifold"),
        ("suzanne", "non-manifold edge", "valid: yes (open: 4 boundary loops; manifold"),
    ],
)
def test_repair_real_meshes_info_before_and_after(
    name: str, before: str | None, after: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = MESH_DIR / f"{name}.obj"
    if not path.exists():
        pytest.skip(f"{path} not found (see ../shared/data)")
    if before is None:
        assert main(["info", str(path)]) == 0
        assert "valid: yes (open: 55 boundary loops;" in capsys.readouterr().out
    else:
        assert main(["info", str(path)]) == 2
        assert before in capsys.readouterr().err
    out = tmp_path / f"{name}.obj"
    assert main(["-q", "repair", str(path), "-o", str(out)]) == 0
    assert capsys.readouterr().out == ""
    assert main(["repair", str(path), "-o", str(out)]) == 0
    assert capsys.readouterr().out.rstrip().endswith(after + ", consistently oriented)")
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert after in text and "non-manifold edges: 0" in text


def save_masks(masks: np.ndarray, folder: Path) -> Path:
    """``(N, H, W)`` bool masks as ``folder/view_XX.png`` (names sort in view order)."""
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    for i, m in enumerate(masks):
        Image.fromarray(m.astype(np.uint8) * 255).save(folder / f"view_{i:02d}.png")
    return folder


@pytest.fixture
def silhouette_scene(tmp_path: Path) -> Path:
    """``masks/`` and ``cams.json``: an icosphere of radius 1 seen by 6 cameras at 48x48."""
    from fitting.cameras import camera_sphere, save_cameras
    from fitting.raster import hard_silhouettes

    sphere = trimesh.creation.icosphere(subdivisions=2)
    cams = camera_sphere(6, 3.0, image_size=(48, 48))
    masks = hard_silhouettes(torch.tensor(sphere.vertices), torch.tensor(sphere.faces), cams)
    save_masks(masks.numpy(), tmp_path / "masks")
    save_cameras(cams, tmp_path / "cams.json")
    return tmp_path


def test_fit_silhouettes_writes_meshes_metrics_and_pictures(silhouette_scene: Path) -> None:
    tmp = silhouette_scene
    args = "fit-silhouettes --masks masks --cameras cams.json --faces 200 --stages 1:10"
    res = run(*args.split(), "-o", "fit", cwd=tmp)
    assert res.returncode == 0, res.stderr
    assert "IoU mean" in res.stdout and "outputs in fit/" in res.stdout
    for name in ("control.obj", "limit.ply", "metrics.json", "overlays.png", "convergence.png"):
        assert (tmp / "fit" / name).stat().st_size > 0, name
    metrics = json.loads((tmp / "fit" / "metrics.json").read_text())["metrics"]
    assert metrics["views"] == 6 and metrics["steps"] == 10 and metrics["status"] == "done"
    assert metrics["iou"] > 0.8  # the visual hull of a sphere is already close
    _, f = loopdiff.load_mesh(tmp / "fit" / "control.obj")
    loopdiff.LoopSurface(f)  # a valid control mesh


def test_fit_silhouettes_bad_input_exits_2_names_the_file_and_writes_nothing(
    silhouette_scene: Path,
) -> None:
    from PIL import Image

    tmp = silhouette_scene
    masks = np.stack([np.asarray(Image.open(p)) > 0 for p in sorted((tmp / "masks").iterdir())])
    save_masks(masks[:5], tmp / "five")  # one mask fewer than cameras
    save_masks(masks[:, :40, :40], tmp / "small")  # every mask smaller than the cameras' image
    odd = save_masks(masks, tmp / "odd")
    Image.fromarray(np.full((40, 48), 255, np.uint8)).save(odd / "view_03.png")
    empty = save_masks(masks, tmp / "empty")
    Image.fromarray(np.zeros((48, 48), np.uint8)).save(empty / "view_02.png")
    # The same camera centres turned round (180° about their y axis): the object is behind.
    from fitting.cameras import load_cameras, pinhole_cameras, save_cameras

    cams = load_cameras(tmp / "cams.json")
    turn = torch.diag(torch.tensor([-1.0, 1.0, -1.0], dtype=torch.float64))
    E = turn @ cams.extrinsics[:, :3]
    K = cams.intrinsics[:, :3, :3]
    save_cameras(pinhole_cameras(K, E[:, :, :3], E[:, :, 3], 48, 48), tmp / "away.json")
    cases = [
        ["--masks", "five", "--cameras", "cams.json"],
        ["--masks", "small", "--cameras", "cams.json"],
        ["--masks", "odd", "--cameras", "cams.json"],
        ["--masks", "empty", "--cameras", "cams.json"],
        ["--masks", "masks", "--cameras", "missing.json"],
        ["--masks", "masks", "--cameras", "away.json"],
    ]
    codes, res = run_mains([["fit-silhouettes", *c, "-o", "fit"] for c in cases], tmp)
    assert codes == [2] * len(cases), res.stdout + res.stderr
    lines = [line for line in res.stderr.splitlines() if line.startswith("loopdiff: error:")]
    assert len(lines) == len(cases), res.stderr
    assert lines[0].startswith("loopdiff: error: cams.json: expected 6 masks (one per camera)")
    assert "got 5" in lines[0] and "five" in lines[0]
    assert (
        lines[1].startswith("loopdiff: error: cams.json: mask size (40, 40)")
        and "small" in lines[1]
    )
    assert lines[2].startswith(
        f"loopdiff: error: {Path('odd', 'view_03.png')}: mask has size 40x48"
    )
    assert lines[3] == (
        f"loopdiff: error: {Path('empty', 'view_02.png')}: mask is empty: no object pixels to fit"
    )
    assert lines[4] == "loopdiff: error: missing.json: no such file"
    assert lines[5].startswith("loopdiff: error: away.json: camera 0: ") and "behind" in lines[5]
    assert not (tmp / "fit").exists()


def test_demo_quick_runs_the_main_job(tmp_path: Path) -> None:
    res = run("demo", "--quick", "--out", "demo", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    out = tmp_path / "demo"
    assert str(out.resolve()) in res.stdout
    assert (out / "surface" / "curvature.png").stat().st_size > 0  # loopdiff.demo's pictures
    for name in ("control.obj", "limit.ply", "metrics.json", "truth.json"):
        assert (out / "synthetic" / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert "synthetic" in summary and "bunny" not in summary  # --quick skips the bunny


def test_fit_points_fixed_damping_reaches_fit_points(ico: Path, monkeypatch) -> None:
    # The flag only changes an argument of fitting.fit_points: checked in-process, without
    # paying for JAX's compilation of the lm solve.
    import fitting

    seen = []

    def fake(points, **kwargs):
        seen.append(kwargs["adaptive_damping"])
        raise ValueError("stop here")

    monkeypatch.setattr(fitting, "fit_points", fake)
    np.savetxt(ico.parent / "few.xyz", np.random.default_rng(1).normal(size=(50, 3)))
    from loopdiff.cli import main

    for extra in ([], ["--fixed-damping"]):
        code = main(
            ["fit-points", str(ico.parent / "few.xyz"), "-o", str(ico.parent / "o"), *extra]
        )
        assert code != 0  # the fake's ValueError becomes an input error
    assert seen == [True, False]


def test_fit_points_robust_reaches_fit_points(ico: Path, monkeypatch) -> None:
    # --robust chooses FitWeights.robust (in-process, with a fake fit_points, as above).
    import fitting

    seen = []

    def fake(points, **kwargs):
        seen.append(kwargs["weights"].robust)
        raise ValueError("stop here")

    monkeypatch.setattr(fitting, "fit_points", fake)
    np.savetxt(ico.parent / "few.xyz", np.random.default_rng(1).normal(size=(50, 3)))
    from loopdiff.cli import main

    for extra in ([], ["--robust", "geman-mcclure"], ["--robust", "none"]):
        code = main(
            ["fit-points", str(ico.parent / "few.xyz"), "-o", str(ico.parent / "o"), *extra]
        )
        assert code != 0  # the fake's ValueError becomes an input error
    assert seen == ["cauchy", "geman-mcclure", None]
    assert main(["fit-points", str(ico.parent / "few.xyz"), "-o", "x", "--robust", "tukey"]) == 2


def test_fit_points_robust_choices_are_the_objectives_losses() -> None:
    # The parser spells the losses out (it does not import fitting): they must stay the same.
    from fitting.objective import ROBUST_LOSSES
    from loopdiff.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    robust = next(a for a in sub.choices["fit-points"]._actions if a.dest == "robust")
    assert sorted(robust.choices) == sorted((*ROBUST_LOSSES, "none"))


def test_fit_points_mesh_samples(ico: Path, monkeypatch, capsys) -> None:
    # A mesh file's data is its vertices and area samples of its faces: 30,000 by default,
    # --mesh-samples N or 0 (vertices only).  In-process, with a fake fit_points, as above.  A
    # point file has no faces: by default its points only, with an explicit count exit 2.
    import fitting

    seen = []

    def fake(points, **kwargs):
        seen.append(len(points))
        raise ValueError("stop here")

    monkeypatch.setattr(fitting, "fit_points", fake)
    from loopdiff.cli import main

    out = str(ico.parent / "o")
    v, _ = loopdiff.load_mesh(ico)
    capsys.readouterr()
    assert main(["fit-points", str(ico), "-o", out]) == 2
    said = capsys.readouterr().out
    assert f"fitting {len(v)} points / vertices and 30000 area samples" in said
    assert "--mesh-samples 0: vertices only" in said
    assert main(["fit-points", str(ico), "--mesh-samples", "500", "-o", out]) == 2
    assert main(["fit-points", str(ico), "--mesh-samples", "0", "-o", out]) == 2
    assert seen == [len(v) + fitting.scans.AUTO_MESH_SAMPLES, len(v) + 500, len(v)]
    np.savetxt(ico.parent / "few.xyz", np.random.default_rng(1).normal(size=(50, 3)))
    assert main(["fit-points", str(ico.parent / "few.xyz"), "-o", out]) == 2
    assert seen[-1] == 50
    capsys.readouterr()
    assert main(["fit-points", str(ico.parent / "few.xyz"), "--mesh-samples", "5", "-o", out]) == 2
    assert "no file has faces" in capsys.readouterr().err
    assert len(seen) == 4
    for bad in ("-3", "many"):
        assert main(["fit-points", str(ico), "--mesh-samples", bad, "-o", out]) == 2
        assert "'auto' or a count" in capsys.readouterr().err
    assert len(seen) == 4


def test_fit_points_voxel_downsampling(ico: Path, monkeypatch, capsys) -> None:
    import fitting

    seen = []

    def fake(points, **kwargs):
        seen.append(np.asarray(points))
        raise ValueError("stop here")

    monkeypatch.setattr(fitting, "fit_points", fake)
    from loopdiff.cli import main

    pts = np.random.default_rng(2).uniform(0.0, 1.0, (5000, 3))
    np.savetxt(ico.parent / "cube.xyz", pts)
    out = str(ico.parent / "o")
    assert main(["fit-points", str(ico.parent / "cube.xyz"), "--voxel", "0.25", "-o", out]) == 2
    np.testing.assert_allclose(seen[0], fitting.voxel_downsample(pts, 0.25))
    assert len(seen[0]) == 64 and "5000 points -> 64" in capsys.readouterr().out
    assert main(["fit-points", str(ico.parent / "cube.xyz"), "--voxel", "0", "-o", out]) == 2
    assert "--voxel must be a positive length" in capsys.readouterr().err
    assert len(seen) == 1


def test_fit_points_reports_far_outliers(tmp_path: Path, capsys) -> None:
    rng = np.random.default_rng(5)
    sphere = rng.normal(size=(3000, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    far = rng.normal(size=(20, 3))
    far *= 8.0 / np.linalg.norm(far, axis=1, keepdims=True)
    np.savetxt(tmp_path / "scan.xyz", np.vstack([sphere, far]))
    from loopdiff.cli import main

    args = ["fit-points", str(tmp_path / "scan.xyz"), "--faces", "100", "--iterations", "1"]
    with pytest.warns(RuntimeWarning, match="20 of 3020 points lie far"):
        assert main([*args, "--method", "adam", "-o", str(tmp_path / "fit")]) == 0
    assert "20 far outliers measured, not fitted" in capsys.readouterr().out


def test_fit_points_surface_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A plane of points: --surface closed refuses it with the initial mesh's reason (exit 2);
    # the default reaches fit_points as "auto" (checked in-process by a fake, as above).
    rng = np.random.default_rng(2)
    np.savetxt(tmp_path / "plane.xyz", np.c_[rng.uniform(-1, 1, (3000, 2)), np.zeros(3000)])
    from loopdiff.cli import main

    common = ["fit-points", str(tmp_path / "plane.xyz"), "-o", str(tmp_path / "o")]
    assert main([*common, "--surface", "closed", "--faces", "200"]) == 2
    assert "enclose no volume" in capsys.readouterr().err
    import fitting

    seen = []

    def fake(points, **kwargs):
        seen.append(kwargs["surface"])
        raise ValueError("stop here")

    monkeypatch = pytest.MonkeyPatch()
    monkeypatch.setattr(fitting, "fit_points", fake)
    try:
        assert main(common) == 2 and main([*common, "--surface", "open"]) == 2
    finally:
        monkeypatch.undo()
    assert seen == ["auto", "open"]


def test_fit_points_crease_angle(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A coarse cube fitted to points on a cube with --crease-angle: its 12 edges (2 control
    # edges each) become creases; a bad angle is an input error naming the value.
    box = trimesh.creation.box().subdivide()
    loopdiff.save_mesh(loopdiff.to_trimesh(box.vertices, box.faces), tmp_path / "box.obj")
    pts = np.asarray(trimesh.sample.sample_surface(trimesh.creation.box(), 3000, seed=2)[0])
    np.savetxt(tmp_path / "cube.xyz", pts)
    from loopdiff.cli import main

    common = ["fit-points", str(tmp_path / "cube.xyz"), "--init", str(tmp_path / "box.obj")]
    common += ["--iterations", "2", "--method", "adam", "--sample", "0"]
    assert main([*common, "--crease-angle", "30", "-o", str(tmp_path / "fit")]) == 0
    assert "24 crease edges" in capsys.readouterr().out
    metrics = json.loads((tmp_path / "fit" / "metrics.json").read_text())["metrics"]
    assert metrics["creases"] == 24
    # The fit's creases.txt is what tessellate --creases reads: the fitted surface, creased.
    fit = tmp_path / "fit"
    tess = ["tessellate", str(fit / "control.obj"), "-l", "1", "-o", str(tmp_path / "t.ply")]
    assert main([*tess, "--creases", str(fit / "creases.txt")]) == 0
    assert "24 crease edges" in capsys.readouterr().out
    assert main([*common, "--crease-angle", "190", "-o", str(tmp_path / "bad")]) == 2
    assert "--crease-angle must be in [0, 180) degrees, got 190" in capsys.readouterr().err
    # By default (auto) the cube's points are found sharp: creases at 40 degrees, the same 24.
    assert main([*common, "-o", str(tmp_path / "auto")]) == 0
    said = capsys.readouterr().out
    assert "24 crease edges" in said
    assert (
        "sharp features (24 of 24 sharp control edges tested kink in the data): yes, 24 crease "
        "edges (dihedral angle > 40 deg)" in said
    )
    # none: smooth, and no test.
    assert main([*common, "--crease-angle", "none", "-o", str(tmp_path / "none")]) == 0
    said = capsys.readouterr().out
    assert "crease edges" not in said and "sharp features" not in said
    assert main([*common, "--crease-angle", "sharp", "-o", str(tmp_path / "word")]) == 2
    assert "expected 'auto', 'none' or an angle in degrees, got 'sharp'" in capsys.readouterr().err
