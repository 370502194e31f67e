"""fit_points on analytic ground truth: points sampled from a known limit surface."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import torch
import trimesh

import fitting
import loopdiff
from fitting import points as points_module
from fitting.sharp_features import AUTO_CREASE_ANGLE


@pytest.fixture(scope="module")
def truth():
    mesh = trimesh.creation.icosphere(subdivisions=1)
    rng = np.random.default_rng(0)
    v = np.asarray(mesh.vertices) * [1.0, 0.8, 0.6] + 0.05 * rng.standard_normal((42, 3))
    f = np.asarray(mesh.faces)
    surf = loopdiff.LoopSurface(f)
    n = 1500
    face = torch.from_numpy(rng.integers(len(f), size=n))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], n)[:, 1:])
    clean = surf(torch.from_numpy(v), face, uv).numpy()
    diag = float(np.linalg.norm(clean.max(0) - clean.min(0)))
    noise = 1e-3 * diag
    pts = clean + noise * rng.standard_normal(clean.shape)
    start = v * 1.08 + 0.01 * diag * rng.standard_normal(v.shape)
    return v, f, pts, start, diag, noise


def _rms_to_truth(res, v, diag):
    """RMS distance from the fitted limit surface to the true one, relative to the diagonal."""
    surf = loopdiff.LoopSurface(res.faces)
    pts, _ = surf.tessellate(torch.from_numpy(res.vertices), 2)
    fp = fitting.foot_points(loopdiff.LoopSurface(res.faces), torch.from_numpy(v), pts)
    return float(fp.distance.pow(2).mean().sqrt()) / diag


def test_gauss_newton_recovers_the_surface_within_the_noise(truth):
    v, f, pts, start, diag, noise = truth
    res = fitting.fit_points(pts, init=(start, f), method="lm", iterations=8, sample=None)
    # distances to the noisy points: the noise's normal component, ~noise
    assert res.metrics["rms"] <= 1.15 * noise / diag
    assert _rms_to_truth(res, v, diag) <= 0.5 * noise / diag
    assert res.history[0]["rms"] > 5 * res.history[-1]["rms"]
    for key in ("rms", "max", "p95", "seconds", "status"):
        assert key in res.metrics


@pytest.mark.parametrize("method", ["adam", "lbfgs"])
def test_torch_optimizers_reduce_the_error(truth, method):
    _, f, pts, start, _diag, _noise = truth
    res = fitting.fit_points(pts, init=(start, f), method=method, iterations=4, sample=None)
    assert res.history[-1]["rms"] < 0.5 * res.history[0]["rms"]
    assert res.metrics["rms"] < res.history[0]["rms"]


def test_outliers_do_not_wreck_the_fit(truth):
    v, f, pts, start, diag, noise = truth
    rng = np.random.default_rng(1)
    lo, hi = pts.min(0), pts.max(0)
    outliers = rng.uniform(lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo), size=(75, 3))
    data = np.vstack([pts, outliers])
    res = fitting.fit_points(data, init=(start, f), iterations=8, sample=None)
    plain = fitting.fit_points(
        data, init=(start, f), iterations=8, sample=None, weights=fitting.FitWeights(robust=None)
    )
    robust_err, plain_err = _rms_to_truth(res, v, diag), _rms_to_truth(plain, v, diag)
    assert robust_err <= 4.0 * noise / diag  # 5% outliers: within a few noise levels
    assert robust_err < 0.5 * plain_err


def test_outputs_are_written(truth, tmp_path):
    _, f, pts, start, _, _ = truth
    fitting.fit_points(pts, init=(start, f), iterations=2, sample=None, outdir=tmp_path)
    for name in (
        "control.obj",
        "control.ply",
        "limit.ply",
        "metrics.json",
        "checkpoint.npz",
        "convergence.png",
        "error.png",
    ):
        assert (tmp_path / name).stat().st_size > 0, name
    data = json.loads((tmp_path / "metrics.json").read_text())
    # One entry per control mesh: the initial one and one after each of the two solves.
    assert [h["iteration"] for h in data["history"]] == [0, 1, 2]
    assert data["metrics"]["points"] == len(pts)
    limit = trimesh.load(tmp_path / "limit.ply", process=False)
    assert limit.is_watertight


def test_interrupt_keeps_the_best_mesh_and_resume_continues(truth, tmp_path, monkeypatch):
    _, f, pts, start, _, _ = truth
    calls = {"n": 0}
    real = points_module.foot_points

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(points_module, "foot_points", flaky)
    res = fitting.fit_points(pts, init=(start, f), iterations=6, sample=None, outdir=tmp_path)
    monkeypatch.setattr(points_module, "foot_points", real)
    assert res.metrics["status"] == "interrupted"
    assert len(res.history) == 2
    saved = np.load(tmp_path / "checkpoint.npz")
    assert np.array_equal(saved["vertices"], res.vertices)
    resumed = fitting.fit_points(pts, iterations=5, sample=None, resume=tmp_path / "checkpoint.npz")
    assert len(resumed.history) > 2
    assert resumed.metrics["rms"] <= res.metrics["rms"] * 1.001


@pytest.mark.parametrize("method", ["lm", "adam", "lbfgs"])
def test_resume_continues_the_same_fit(truth, tmp_path, method):
    # Two iterations, then resumed to four: the same meshes as four in one go (Adam's moments,
    # L-BFGS's history and the subset's foot points travel in the checkpoint; Adam restarted
    # from zero moments threw the resumed fit back, and foot points restarted from tessellation
    # seeds left it ~1e-5 away).
    _, f, pts, start, _, _ = truth
    kw = {"init": (start, f), "sample": 800, "method": method, "tolerance": 0.0}
    fitting.fit_points(pts, iterations=2, outdir=tmp_path, **kw)
    saved = np.load(tmp_path / "checkpoint.npz")
    key = {"lm": None, "adam": "adam_exp_avg", "lbfgs": "lbfgs_state"}[method]
    if key is not None:
        assert key in saved.files
    assert saved["foot_face"].shape == (800,) and saved["foot_uv"].shape == (800, 2)
    resumed = fitting.fit_points(
        pts, iterations=4, resume=tmp_path / "checkpoint.npz", **{**kw, "init": None}
    )
    direct = fitting.fit_points(pts, iterations=4, **kw)
    assert [h["iteration"] for h in resumed.history] == [0, 1, 2, 3, 4]
    np.testing.assert_allclose(
        [h["rms"] for h in resumed.history], [h["rms"] for h in direct.history], rtol=1e-12
    )
    np.testing.assert_allclose(resumed.vertices, direct.vertices, rtol=0, atol=1e-12)

    # They belong to the subset they were found for: another one (another seed) starts its
    # foot points from tessellation seeds.
    def digest(seed):
        return points_module._subset_digest(points_module._fit_subset(pts, 800, seed))

    assert points_module._restored_foot(saved, digest(0)) is not None
    assert points_module._restored_foot(saved, digest(1)) is None


def test_seed_makes_runs_reproducible(truth):
    _, f, pts, start, _, _ = truth
    a = fitting.fit_points(pts, init=(start, f), iterations=2, sample=1000, seed=3)
    b = fitting.fit_points(pts, init=(start, f), iterations=2, sample=1000, seed=3)
    assert np.array_equal(a.vertices, b.vertices)


def test_callback_sees_every_mesh_and_can_stop_the_fit(truth):
    _, f, pts, start, _, _ = truth
    seen = []

    def watch(entry, vertices):
        seen.append((entry["iteration"], entry["rms"], vertices))
        return entry["iteration"] >= 2

    res = fitting.fit_points(
        pts, init=(start, f), method="adam", iterations=6, sample=None, callback=watch
    )
    assert [s[0] for s in seen] == [0, 1, 2]
    assert res.metrics["status"] == "stopped" and res.metrics["iterations"] == 2
    assert [s[1] for s in seen] == [h["rms"] for h in res.history]
    np.testing.assert_array_equal(seen[0][2], start)  # the initial control mesh
    assert seen[2][2].shape == start.shape and not np.array_equal(seen[2][2], start)
    # a stop in a coarse stage of coarse to fine ends the whole fit there
    stages = []
    res = fitting.fit_points(
        pts,
        init=(start, f),
        method="adam",
        iterations=2,
        sample=None,
        coarse_to_fine=1,
        callback=lambda e, v: stages.append(len(v)) or len(stages) == 2,
    )
    assert res.metrics["status"] == "stopped" and stages == [len(start)] * 2
    assert len(res.faces) == len(f)


def test_auto_sample_grows_with_the_control_mesh(truth, monkeypatch):
    # Scaled down: at least 600 points, 12 per face; the 80-face truth mesh needs 960 of 1,500.
    _, f, pts, start, _, _ = truth
    monkeypatch.setattr(points_module, "_MIN_SAMPLE", 600)
    res = fitting.fit_points(pts, init=(start, f), iterations=1)
    assert res.metrics["fit_points"] == 12 * len(f) == 960
    monkeypatch.setattr(points_module, "_MIN_SAMPLE", 1200)
    assert fitting.fit_points(pts, init=(start, f), iterations=1).metrics["fit_points"] == 1200
    both = fitting.fit_points(pts, init=(start, f), iterations=1, sample=1200)
    assert both.metrics["fit_points"] == 1200


def test_auto_sample_of_coarse_to_fine_follows_the_last_stage(truth, monkeypatch):
    # 80 faces subdivided once: 320; at 3 points per face the last stage fits 960 points.
    _, f, pts, start, _, _ = truth
    monkeypatch.setattr(points_module, "_MIN_SAMPLE", 100)
    monkeypatch.setattr(points_module, "_POINTS_PER_FACE", 3)
    res = fitting.fit_points(pts, init=(start, f), iterations=1, coarse_to_fine=1, method="adam")
    assert [s["faces"] for s in res.metrics["stages"]] == [len(f), 4 * len(f)]
    assert res.metrics["fit_points"] == 3 * 4 * len(f) == 960


@pytest.mark.parametrize("bad", [0, -5, 2.5, "all", True])
def test_bad_sample_is_rejected(truth, bad):
    _, f, pts, start, _, _ = truth
    with pytest.raises(ValueError, match="sample must be 'auto', a positive integer or None"):
        fitting.fit_points(pts, init=(start, f), sample=bad)


@pytest.mark.parametrize(
    ("bad", "needle"),
    [(np.zeros((0, 3)), "empty"), (np.full((10, 3), np.nan), "NaN"), (np.zeros((10, 2)), "3")],
)
def test_bad_points_are_rejected(bad, needle):
    with pytest.raises(ValueError, match=needle):
        fitting.fit_points(bad, init=trimesh.creation.icosphere(1).vertices)


def test_init_may_be_a_mesh_object_or_a_file(truth, tmp_path):
    _, f, pts, start, _, _ = truth
    mesh = trimesh.Trimesh(start, f, process=False)
    mesh.export(tmp_path / "start.obj")
    ref = fitting.fit_points(pts, init=(start, f), iterations=1, sample=500, method="adam")
    for init in (mesh, tmp_path / "start.obj", str(tmp_path / "start.obj"), [start, f]):
        res = fitting.fit_points(pts, init=init, iterations=1, sample=500, method="adam")
        np.testing.assert_allclose(res.vertices, ref.vertices, atol=1e-6)  # OBJ: 8 digits
    for bad, needle in (((start, f, 3), "of length 3"), (5, "got int")):
        with pytest.raises(ValueError, match=needle):
            fitting.fit_points(pts, init=bad)


def test_unknown_method_is_rejected(truth):
    _, f, pts, start, _, _ = truth
    with pytest.raises(ValueError, match="method"):
        fitting.fit_points(pts, init=(start, f), method="newton")


def _height_field_patch(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """An open, regular grid control mesh over the unit square with a wavy height."""
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    f = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i, j + 1], idx[i + 1, j + 1]
            f += [(a, b, d), (a, d, c)]
    g = np.stack(np.meshgrid(*[np.linspace(0, 1, n + 1)] * 2, indexing="ij"), -1).reshape(-1, 2)
    return np.c_[g, 0.15 * np.sin(3 * g[:, 0]) * np.cos(2 * g[:, 1])], np.array(f)


def _patch_samples(surf, vertices, count: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(face, uv, points)``: ``count`` uniform random parameters and their limit points."""
    face = rng.integers(0, surf.num_faces, count)
    uv = rng.random((count, 2))
    uv[uv.sum(1) > 1] = 1 - uv[uv.sum(1) > 1]
    points = surf(torch.from_numpy(vertices), torch.from_numpy(face), torch.from_numpy(uv))
    return face, uv, points.numpy()


def test_open_control_mesh_recovers_an_open_limit_surface_within_the_noise():
    """A single range scan is open: fit an open control mesh (boundary = cubic B-spline)."""
    v_true, f = _height_field_patch()
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(0)
    face, uv, clean = _patch_samples(surf, v_true, 20_000, rng)
    diag = float(np.linalg.norm(clean.max(0) - clean.min(0)))
    noisy = clean + 1e-3 * diag * rng.standard_normal(clean.shape)
    flat = v_true.copy()
    flat[:, 2] = 0.0
    res = fitting.fit_points(noisy, init=(flat, f), iterations=6)
    fitted = res.surface(
        torch.from_numpy(res.vertices), torch.from_numpy(face), torch.from_numpy(uv)
    )
    # Same topology, so the surfaces compare at equal parameters: far inside the noise.
    err = np.sqrt(((fitted.numpy() - clean) ** 2).sum(1).mean()) / diag
    assert err < 3e-4, err
    assert res.metrics["rms"] < 1.5e-3


def test_foot_points_beyond_an_open_boundary_land_on_the_boundary_curve():
    from fitting.projection import foot_points

    v, f = _height_field_patch()
    v[:, 2] = 0.0  # flat: the limit is the unit square region inside the B-spline boundary
    surf = loopdiff.LoopSurface(f)
    x = torch.from_numpy(v)
    pts = np.array([[0.44, -0.3, 0.05], [1.4, 0.57, -0.02], [0.5, 0.5, 0.1], [0.5, -0.2, 0.0]])
    foot = foot_points(surf, x, torch.from_numpy(pts))
    at = surf.evaluate(x, foot.face, foot.uv, order=1)
    p = at.position.numpy()
    assert np.abs(p[:, 2]).max() < 1e-12
    # Inside: straight below.  Outside: on the boundary (a flat grid's boundary B-spline is the
    # square's edge itself), at the same coordinate along it.
    np.testing.assert_allclose(p[2, :2], [0.5, 0.5], atol=1e-7)
    np.testing.assert_allclose(p[0, :2], [0.44, 0.0], atol=1e-7)
    np.testing.assert_allclose(p[1, :2], [1.0, 0.57], atol=1e-7)
    np.testing.assert_allclose(p[3, :2], [0.5, 0.0], atol=1e-7)  # past a boundary vertex


def test_coarse_to_fine_subdivides_and_refits(truth):
    v, f, pts, start, diag, noise = truth
    res = fitting.fit_points(pts, init=(start, f), iterations=6, sample=None, coarse_to_fine=1)
    assert len(res.faces) == 4 * len(f)
    stages = res.metrics["stages"]
    assert [s["faces"] for s in stages] == [len(f), 4 * len(f)]
    assert [h["iteration"] for h in res.history] == list(range(len(res.history)))
    seconds = [h["seconds"] for h in res.history]
    assert seconds == sorted(seconds)
    # Subdivision keeps the limit surface, so the history does not jump at the stage boundary:
    # the refit starts from the coarse stage's last RMS and only improves on it.
    rms = [h["rms"] for h in res.history]
    assert all(b <= a * (1 + 1e-9) for a, b in itertools.pairwise(rms))
    assert res.metrics["rms"] <= 1.15 * noise / diag
    fitted, _ = res.surface.tessellate(torch.from_numpy(res.vertices), 2)
    to_truth = fitting.foot_points(loopdiff.LoopSurface(f), torch.from_numpy(v), fitted).distance
    # With four times the freedom on 1,500 points the refit follows part of the noise (its RMS
    # to the points is ~0.83 of the noise): 0.71 of the noise from the truth (0.675 with the
    # robust threshold unfloored, which down-weighted the noisiest points; the direct fit: 0.27).
    assert float(to_truth.pow(2).mean().sqrt()) / diag <= 0.75 * noise / diag


def test_damping_halves_after_a_better_step_and_grows_after_a_worse_one():
    adapt = points_module._adapt_damping
    assert adapt(1e-3, True, 1e-3) == pytest.approx(5e-4)
    assert adapt(1e-3, False, 1e-3) == pytest.approx(4e-3)
    low, high = points_module._DAMPING_RANGE
    assert adapt(1e-3 * low, True, 1e-3) == pytest.approx(1e-3 * low)  # floor
    assert adapt(1e-3 * high, False, 1e-3) == pytest.approx(1e-3 * high)  # ceiling


def test_gauss_newton_adapts_its_tangential_damping_and_resumes_it(truth, tmp_path):
    _, f, pts, start, _, _ = truth
    base = fitting.FitWeights().point
    res = fitting.fit_points(
        pts, init=(start, f), iterations=4, tolerance=0.0, sample=None, outdir=tmp_path
    )
    used = [h["point_weight"] for h in res.history]
    rms = [h["rms"] for h in res.history]
    # Each solve's weight follows from whether the solve before it lowered the RMS.
    expected = [base, base]
    for i in range(2, len(res.history)):
        expected.append(points_module._adapt_damping(expected[-1], rms[i - 1] < rms[i - 2], base))
    assert used == pytest.approx(expected)
    assert used[-1] < base  # this fit improves at every step, so the damping went down
    fixed = fitting.fit_points(
        pts, init=(start, f), iterations=4, tolerance=0.0, sample=None, adaptive_damping=False
    )
    assert {h["point_weight"] for h in fixed.history} == {base}
    adam = fitting.fit_points(pts, init=(start, f), method="adam", iterations=2, sample=None)
    assert {h["point_weight"] for h in adam.history} == {base}
    # A resumed fit takes up the damping where the checkpoint left it.
    more = fitting.fit_points(
        pts, iterations=5, tolerance=0.0, sample=None, resume=tmp_path / "checkpoint.npz"
    )
    nxt = points_module._adapt_damping(used[-1], rms[-1] < rms[-2], base)
    assert more.history[len(res.history)]["point_weight"] == pytest.approx(nxt)


def test_convergence_waits_out_one_failed_damped_step():
    conv = points_module._converged
    falling, rose = [1.0, 0.5, 0.4], [1.0, 0.5, 0.6]
    assert not conv(falling, 1e-3, 1) and not conv(falling, 1e-3, 2)
    assert conv(rose, 1e-3, 1)  # Adam, L-BFGS, fixed damping: one step that did not help
    assert not conv(rose, 1e-3, 2)  # adaptive damping retries it, more damped
    assert conv([1.0, 0.5, 0.6, 0.55], 1e-3, 2)  # two steps without a new best
    assert not conv([1.0, 0.5, 0.6, 0.45], 1e-3, 2)
    assert not conv([1.0], 0.0, 1)


def test_auto_iterations_go_on_while_the_fit_is_still_fast(truth, monkeypatch):
    # iterations="auto" (the default): the base count, then one more at a time while the last
    # iteration lowered the RMS by more than 5 %, up to the cap.  Scaled down (base 1, cap 4)
    # on the noisy sphere from its far start, whose first iterations gain far more than 5 %.
    _, f, pts, start, _, _ = truth
    monkeypatch.setattr(points_module, "_AUTO_ITERATIONS", 1)
    monkeypatch.setattr(points_module, "_AUTO_MAX_ITERATIONS", 4)
    res = fitting.fit_points(pts, init=(start, f), sample=None, tolerance=0.0)
    rms = [h["rms"] for h in res.history]
    assert len(rms) > 2  # went past the base count ...
    assert len(rms) <= 5  # ... but not past the cap
    for i in range(2, len(rms)):  # each extra iteration followed one that gained > 5 %
        assert rms[i - 1] < 0.95 * rms[i - 2]
    if len(rms) < 5:  # it stopped early: the last one gained less
        assert rms[-1] >= 0.95 * rms[-2]
    once = fitting.fit_points(pts, init=(start, f), sample=None, iterations=1)
    assert [h["iteration"] for h in once.history] == [0, 1]  # an int is a hard limit
    still = points_module._still_fast
    assert still([1.0, 0.9]) and not still([1.0, 0.96]) and not still([1.0])
    for bad in (-1, 2.5, "many", True):
        with pytest.raises(ValueError, match="iterations must be 'auto' or an integer"):
            fitting.fit_points(pts, init=(start, f), iterations=bad)


@pytest.fixture(scope="module")
def cube():
    """Points on the unit cube's surface and a 48-face control mesh of the cube."""
    rng = np.random.default_rng(12)
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    pts = np.asarray(trimesh.sample.sample_surface(box, 6000, seed=12)[0])
    pts = pts + 1e-4 * rng.standard_normal(pts.shape)
    v, f = box.vertices, box.faces
    v, f = trimesh.remesh.subdivide(v, f)
    return pts, np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)


def test_creases_let_the_fit_follow_sharp_edges(cube):
    pts, v, f = cube
    smooth = fitting.fit_points(pts, init=(v, f), iterations=6, sample=None, creases=None)
    sharp = fitting.fit_points(pts, init=(v, f), iterations=6, sample=None, creases=30.0)
    # The cube's 12 edges, 2 control edges each; the flat face diagonals are not creases.
    assert sharp.metrics["creases"] == 24 and smooth.metrics["creases"] == 0
    assert sharp.metrics["rms"] < 0.3 * smooth.metrics["rms"]
    # Explicit (edges, sharpness) is the same surface.
    edges, _ = loopdiff.tag_creases(v, f, 30.0)
    same = fitting.fit_points(pts, init=(v, f), iterations=6, sample=None, creases=(edges, np.inf))
    assert np.allclose(same.vertices, sharp.vertices)


def test_creases_auto_tags_sharp_data_only(cube, truth):
    # The default, "auto": the cube's points kink along its edges, so the edges of the control
    # mesh sharper than 40° (the cube's 12, 2 control edges each) become creases.
    pts, v, f = cube
    auto = fitting.fit_points(pts, init=(v, f), iterations=1, sample=None)
    found = auto.metrics["sharp_features"]
    assert found["sharp"] and found["kinked"] == found["tested"] == 24
    edges, _ = loopdiff.tag_creases(v, f, AUTO_CREASE_ANGLE)
    assert auto.metrics["creases"] == len(edges) == 24
    assert {tuple(e) for e in auto.creases[0].tolist()} == {tuple(e) for e in edges.tolist()}
    # With coarse_to_fine the coarse mesh is tested and tagged, and its creases subdivided.
    c2f = fitting.fit_points(pts, init=(v, f), iterations=1, sample=None, coarse_to_fine=1)
    assert c2f.metrics["sharp_features"]["sharp"] and c2f.metrics["creases"] == 48
    # Points of a smooth limit surface (with noise) stay smooth.
    _, f_true, pts_true, start, _, _ = truth
    smooth = fitting.fit_points(pts_true, init=(start, f_true), iterations=1)
    found = smooth.metrics["sharp_features"]
    assert not found["sharp"] and found["kinked"] == 0 and smooth.metrics["creases"] == 0
    # None and an angle are not tested.
    off = fitting.fit_points(pts, init=(v, f), iterations=1, sample=None, creases=None)
    assert off.metrics["sharp_features"] is None and off.metrics["creases"] == 0
    with pytest.raises(ValueError, match="creases must be 'auto', None, an angle"):
        fitting.fit_points(pts, init=(v, f), creases="sharp")


def test_a_bad_creases_word_fails_before_the_initial_mesh(cube, monkeypatch):
    def built(*args, **kwargs):
        raise AssertionError("the initial mesh was built")

    monkeypatch.setattr(fitting.init, "initial_mesh", built)
    for c2f in (0, 1):
        with pytest.raises(ValueError, match="got 'sharp'"):
            fitting.fit_points(cube[0], creases="sharp", coarse_to_fine=c2f)


def test_coarse_to_fine_carries_the_creases(cube):
    pts, v, f = cube
    res = fitting.fit_points(
        pts, init=(v, f), iterations=3, sample=None, creases=30.0, coarse_to_fine=1
    )
    assert [s["faces"] for s in res.metrics["stages"]] == [len(f), 4 * len(f)]
    # Each of the 24 crease edges of the coarse mesh splits in two, still infinitely sharp.
    assert res.metrics["creases"] == 48 and np.isinf(res.creases[1]).all()
    # The subdivided creases are the cube's edges: both ends of each on two of its planes.
    ends = res.vertices[res.creases[0]]  # (48, 2, 3)
    on_planes = (np.abs(np.abs(ends) - 0.5) < 0.05).sum(axis=2)
    assert (on_planes >= 2).all()
    # Subdividing with the creases' rules keeps the limit surface: no jump at the stage
    # boundary, and the refit ends far below a smooth fit's 1.1e-3.  (A converged stage may
    # wobble by rounding: one platform's coarse stage rose by 2e-7 relative in its last step.)
    rms = [h["rms"] for h in res.history]
    assert all(b <= a * (1 + 1e-6) for a, b in itertools.pairwise(rms))
    assert res.metrics["rms"] < 3e-4


def test_explicit_creases_follow_the_cleaning_of_the_user_mesh(cube):
    pts, v, f = cube
    edges, _ = loopdiff.tag_creases(v, f, 30.0)
    # The same mesh with a seam: vertex 0 duplicated (a new last vertex) in half of its faces.
    seam = np.vstack([v, v[:1]])
    g = f.copy()
    uses = np.flatnonzero((g == 0).any(1))[::2]
    g[uses] = np.where(g[uses] == 0, len(v), g[uses])
    user_edges = edges.copy()
    at0 = np.flatnonzero((edges == 0).any(1))[0]
    user_edges[at0] = np.where(edges[at0] == 0, len(v), edges[at0])  # named via the duplicate
    # mesh_from_user merges the duplicate back (and renumbers nothing else here): the creases
    # must come out as the cube's own.
    res = fitting.fit_points(
        pts, init=(seam, g), iterations=1, sample=None, creases=(user_edges, np.inf)
    )
    got = {tuple(sorted(e)) for e in res.creases[0].tolist()}
    assert got == {tuple(sorted(e)) for e in edges.tolist()}


def test_resume_keeps_the_creases(cube, tmp_path):
    pts, v, f = cube
    first = fitting.fit_points(
        pts, init=(v, f), iterations=2, sample=None, creases=30.0, outdir=tmp_path
    )
    # The outputs carry the creases in the command line's --creases format.
    written = np.loadtxt(tmp_path / "creases.txt", ndmin=2)
    assert np.array_equal(written[:, :2].astype(np.int64), first.creases[0])
    assert np.isinf(written[:, 2]).all()
    resumed = fitting.fit_points(pts, iterations=4, sample=None, resume=tmp_path / "checkpoint.npz")
    assert resumed.metrics["creases"] == 24
    # The fit it continues, in one go: the checkpoint's foot points take the resumed fit on
    # from where the first one stopped (foot points started again from tessellation seeds and
    # their rivals had found others for some points: a different fit).
    direct = fitting.fit_points(pts, init=(v, f), iterations=4, sample=None, creases=30.0)
    assert resumed.metrics["rms"] == pytest.approx(direct.metrics["rms"], rel=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"creases": 200.0}, "180"),
        ({"creases": "sharp"}, "creases must be"),
    ],
)
def test_bad_creases_are_rejected(cube, kwargs, needle):
    pts, v, f = cube
    with pytest.raises(ValueError, match=needle):
        fitting.fit_points(pts, init=(v, f), iterations=1, sample=None, **kwargs)


def _half_covered_patch():
    """``(surf, v_true, x, pts, terms)``: the height-field patch, data on its left half only
    (x < 0.45), the start flat, and the objective's terms at the start's foot points."""
    from fitting.objective import FitWeights, build_terms, thin_plate_rows
    from fitting.projection import foot_points

    v_true, f = _height_field_patch()
    surf = loopdiff.LoopSurface(f)
    _, _, clean = _patch_samples(surf, v_true, 8_000, np.random.default_rng(3))
    pts = clean[clean[:, 0] < 0.45]
    x = v_true.copy()
    x[:, 2] = 0.0
    xt = torch.from_numpy(x)
    foot = foot_points(surf, xt, torch.from_numpy(pts))
    terms = build_terms(surf, xt, pts, foot, FitWeights(), 1.5, smooth_rows=thin_plate_rows(surf))
    return surf, v_true, x, pts, terms


def test_proximal_rows_weigh_the_median_stiffness_and_vanish_at_the_anchor():
    from fitting.objective import proximal_term

    _, _, x, _, terms = _half_covered_patch()
    # The stiffness Σ w a² of each vertex over the foot points' rows, accumulated row by row.
    stiffness = np.zeros(len(x))
    for t in terms.groups()[0]:
        for r in range(len(t["index"])):
            for k, a in zip(t["index"][r], t["value"][r], strict=True):
                stiffness[k] += t["weight"][r] * a * a
    term = proximal_term(terms, x, 0.03)
    np.testing.assert_allclose(term["weight"], 0.03 * np.median(stiffness[stiffness > 0]))
    assert (stiffness == 0).sum() > 10  # the right half: vertices no point sees
    # Row v is x_v itself (one entry, the rest padding), its target the anchor.
    np.testing.assert_array_equal(term["index"][:, 0], np.arange(len(x)))
    np.testing.assert_array_equal(term["value"][:, 0], 1.0)
    assert not term["value"][:, 1:].any()
    np.testing.assert_array_equal(term["target"], x)


def test_proximal_rows_hold_the_vertices_that_no_data_sees():
    from fitting.lm import solve_lm
    from fitting.objective import LinearTerms, proximal_term

    _, _, x, _, terms = _half_covered_patch()
    group = terms.groups()[0]
    index = group[0]["index"]
    coef = sum(t["value"] ** 2 * t["weight"][:, None] for t in group)
    stiffness = np.bincount(index.ravel(), coef.ravel(), minlength=len(x))
    seen = stiffness > 0
    well_seen = stiffness >= np.median(stiffness[seen])
    free = solve_lm(terms, x).vertices
    damped_terms = LinearTerms(terms=[*terms.terms, proximal_term(terms, x, 1e-2)], diag=1.5)
    damped = solve_lm(damped_terms, x).vertices
    moved = np.linalg.norm(free - x, axis=1)
    held = np.linalg.norm(damped - x, axis=1)
    # Only the thin plate holds the unseen vertices: undamped they move as far as the seen
    # ones; the proximal rows keep them near where they were ...
    assert held[~seen].max() < 0.1 * moved[~seen].max()
    # ... while the vertices that many points see still move to the data (from the flat start
    # to the true heights), the same as without.
    step = np.abs(free[well_seen, 2] - x[well_seen, 2]).max()
    assert np.abs(damped[well_seen, 2] - free[well_seen, 2]).max() < 0.05 * step, step


@pytest.mark.data
def test_an_open_range_scan_fits_without_its_boundary_swinging():
    """One range scan of the bunny (bun180, 40k points, open) at 1,000 faces.  Before the
    steps' proximal rows the flaps of the surface beyond the scan's edge swung from one
    iteration to the next (RMS of the fit subset, 1e-4 of the diagonal: 26.4, 16.7, 11.1,
    19.6, 7.8, 14.4, 9.5; the fit stopped there, 7.79e-4 on all points); with them it fell to
    5.46e-4 in 9 iterations."""
    from pathlib import Path

    scan = Path(__file__).resolve().parents[2] / "shared" / "data" / "bunny-scans" / "bun180.ply"
    if not scan.is_file():
        pytest.skip(f"bunny scan not found at {scan}")
    pts = fitting.load_scan(scan)
    with pytest.warns(RuntimeWarning, match="open surface"):
        res = fitting.fit_points(pts, faces=1000)
    assert res.metrics["rms"] < 6.5e-4, res.metrics["rms"]
    rms = [h["rms"] for h in res.history]
    # At most one iteration raised the RMS (the fit keeps its best mesh), by at most a tenth.
    rises = [b / a for a, b in itertools.pairwise(rms) if b > a]
    assert len(rises) <= 1 and max(rises, default=1.0) < 1.1, rms
