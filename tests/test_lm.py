"""The optimistix inner solve against a dense least-squares oracle (numpy ``lstsq``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

import loopdiff
from fitting.lm import _block_jacobi, _residual, load_solver, pack_terms, solve_lm
from fitting.objective import FitWeights, LinearTerms, build_terms, thin_plate_rows
from fitting.projection import foot_points


def _dense(terms, num_vertices):
    """``(J, r0)`` with ``residual(X) = J vec(X) − r0`` (``vec`` row-major over ``(V, 3)``)."""
    rows, rhs = [], []
    for t in terms.terms:
        s = np.sqrt(t["weight"]) / terms.diag
        for r in range(len(t["index"])):
            a = np.zeros((num_vertices, 3))
            if "normal" in t:
                for k, val in zip(t["index"][r], t["value"][r], strict=True):
                    a[k] += s[r] * val * t["normal"][r]
                rows.append(a.ravel())
                rhs.append(s[r] * t["normal"][r] @ t["target"][r])
            else:
                for c in range(3):
                    a = np.zeros((num_vertices, 3))
                    for k, val in zip(t["index"][r], t["value"][r], strict=True):
                        a[k, c] += s[r] * val
                    rows.append(a.ravel())
                    rhs.append(s[r] * t["target"][r, c])
    return np.array(rows), np.array(rhs)


def _sphere_terms(seed: int, count: int = 300):
    """``(v, x, terms)``: a perturbed icosphere's control points ``x`` (``v`` unperturbed) and
    the terms of ``count`` noisy points around it at their foot points."""
    mesh = trimesh.creation.icosphere(subdivisions=1)
    rng = np.random.default_rng(seed)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    surf = loopdiff.LoopSurface(f)
    x = torch.from_numpy(v + 0.05 * rng.standard_normal(v.shape))
    pts = v[rng.integers(len(v), size=count)] * 1.1 + 0.02 * rng.standard_normal((count, 3))
    foot = foot_points(surf, x, torch.from_numpy(pts))
    terms = build_terms(surf, x, pts, foot, FitWeights(), 2.0, smooth_rows=thin_plate_rows(surf))
    return v, x, terms


@pytest.mark.parametrize("point_weight", [1e-3, 1e-5])
def test_inner_solve_reaches_the_least_squares_minimum(point_weight):
    # Point-to-plane rows with a small point-to-point weight: each vertex is stiff along the
    # surface normal and soft along the surface (condition ~ 1/point_weight), the case that
    # truncated Krylov solves with scalar column scaling used to stop short on.
    mesh = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(3)
    v = np.asarray(mesh.vertices) * [1.0, 0.7, 0.5]
    f = np.asarray(mesh.faces)
    surf = loopdiff.LoopSurface(f)
    x = torch.from_numpy(v + 0.02 * rng.standard_normal(v.shape))
    face = torch.from_numpy(rng.integers(len(f), size=1200))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], 1200)[:, 1:])
    pts = surf(torch.from_numpy(v), face, uv).numpy() + 0.01 * rng.standard_normal((1200, 3))
    foot = foot_points(surf, x, torch.from_numpy(pts))
    weights = FitWeights(point=point_weight, thin_plate=1e-5)
    terms = build_terms(surf, x, pts, foot, weights, 2.0, smooth_rows=thin_plate_rows(surf))
    jac, rhs = _dense(terms, len(v))
    exact = np.linalg.lstsq(jac, rhs, rcond=None)[0].reshape(-1, 3)
    best = float(terms.torch_loss(torch.from_numpy(exact)))
    # Solved to convergence, the scaled JAX residual has the oracle's minimizer ...
    tight = solve_lm(terms, x.numpy(), lsmr_tol=1e-12, lsmr_steps=5000)
    assert np.abs(tight.vertices - exact).max() <= 1e-7 * np.abs(exact).max()
    # ... and with the default (truncated) solve the loss is within 1e-5 of the minimum (the
    # earlier scalar scaling stopped 7e-5 and 5e-4 above it for these two weights).
    sol = solve_lm(terms, x.numpy())
    assert best <= sol.loss <= best * (1 + 1e-5)
    # The loss the solve reports is the objective's at the vertices it returns.
    at_solution = float(terms.torch_loss(torch.from_numpy(sol.vertices)))
    assert sol.loss == pytest.approx(at_solution, rel=1e-9)


def test_packing_the_terms_compiles_nothing(caplog):
    # The packed arrays are copied to the device as they are: jnp.asarray staged a dtype
    # conversion that XLA compiled for every new shape, ~24 times (0.5-0.7 s) in a fit's first
    # solve on the bunny scan.
    import jax

    load_solver()
    _, _, terms = _sphere_terms(5)
    jax.clear_caches()  # so that a conversion compiled by an earlier test would compile again
    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level("DEBUG", logger="jax"):
            packed, _ = pack_terms(terms)
    finally:
        jax.config.update("jax_log_compiles", False)
    assert packed and packed[0]["value"]
    compiled = [r.getMessage() for r in caplog.records if r.getMessage().startswith("Compiling")]
    assert not compiled, compiled[:3]


def test_packing_reuses_the_blocks_of_the_same_rows_only():
    # A fit passes its thin-plate rows (the same arrays) to every solve: they are blocked
    # once; the foot points' rows, new arrays every iteration, are blocked anew.
    v, _, terms = _sphere_terms(6)
    _, layout = pack_terms(terms)
    again, _ = pack_terms(terms, layout)
    same, _ = pack_terms(terms, layout)
    assert all(a is b for a, b in zip(again[1]["value"], same[1]["value"], strict=True))
    copies: dict[int, np.ndarray] = {}  # one copy per array: terms sharing rows still do
    copied = LinearTerms(
        terms=[
            {**t, **{k: copies.setdefault(id(t[k]), t[k].copy()) for k in ("index", "value")}}
            for t in terms.terms
        ],
        diag=terms.diag,
    )
    assert [len(g) for g in copied.groups()] == [len(g) for g in terms.groups()]
    fresh, _ = pack_terms(copied, layout)
    for a, b in zip(fresh[1]["value"], same[1]["value"], strict=True):
        assert a is not b and np.array_equal(np.asarray(a), np.asarray(b))
    # Reused or not, the solve's residual is the same.
    x = np.random.default_rng(0).standard_normal(v.shape)
    np.testing.assert_array_equal(
        np.asarray(_residual(x, (same, terms.diag))), np.asarray(_residual(x, (fresh, terms.diag)))
    )


def test_block_jacobi_whitens_the_diagonal_blocks_of_the_normal_matrix():
    # M_v = the 3×3 diagonal blocks of JᵀJ, from the dense Jacobian; root = M^½, inverse = M^-½.
    v, _, terms = _sphere_terms(5)
    jac, _ = _dense(terms, len(v))
    normal = jac.T @ jac
    blocks = np.stack([normal[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(len(v))])
    root, inverse = _block_jacobi(terms, len(v))
    assert np.allclose(root @ root, blocks, rtol=1e-10, atol=1e-12 * np.abs(blocks).max())
    assert np.allclose(root @ inverse, np.eye(3), atol=1e-8)


def test_compilation_cache_directory_follows_the_environment(monkeypatch, tmp_path):
    from fitting.lm import CACHE_ENV, compilation_cache_dir

    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "jax"))
    assert compilation_cache_dir() == tmp_path / "jax"
    for off in ("", "off", "OFF "):
        monkeypatch.setenv(CACHE_ENV, off)
        assert compilation_cache_dir() is None
    monkeypatch.delenv(CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compilation_cache_dir() == tmp_path / "xdg" / "loopdiff" / "jax"


@pytest.mark.parametrize("setting", ["dir", "off"])
def test_load_solver_turns_the_persistent_cache_on_or_off(tmp_path, setting):
    # JAX's configuration is global to a process, so each case runs in a fresh interpreter.
    import os
    import subprocess
    import sys

    from fitting.lm import CACHE_ENV

    cache = tmp_path / "cache"
    env = {**os.environ, CACHE_ENV: str(cache) if setting == "dir" else "off"}
    code = (
        "import jax, fitting.lm as lm; lm.load_solver(); "
        "print(jax.config.jax_compilation_cache_dir)"
    )
    out = (
        subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
        .stdout.strip()
        .splitlines()[-1]
    )
    if setting == "dir":
        assert out == str(cache) and cache.is_dir()
    else:
        assert out == "None" and not cache.exists()


def test_exported_solve_is_written_once_and_loaded_after(monkeypatch, tmp_path):
    # A new process deserializes the traced solve instead of tracing it again (fitting.lm's
    # _run_solve): the loaded program gives what the plain jitted solve gives, a file that
    # cannot be read is exported anew, and other shapes get a file of their own.
    from jax import export

    import fitting.lm as lm

    _, x, terms = _sphere_terms(8)

    monkeypatch.setattr(lm, "_SOLVES", {})
    monkeypatch.setenv(lm.CACHE_ENV, "off")
    plain = solve_lm(terms, x.numpy())
    assert plain.result == "max_steps_reached" and plain.steps == 1  # Gauss–Newton's one step

    monkeypatch.setenv(lm.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(lm, "_SOLVES", {})
    first = solve_lm(terms, x.numpy())
    (path,) = (tmp_path / "exported").glob("*.bin")
    np.testing.assert_allclose(first.vertices, plain.vertices, rtol=0, atol=1e-12)

    def no_export(*args, **kwargs):
        raise AssertionError("traced again instead of loaded")

    monkeypatch.setattr(lm, "_SOLVES", {})  # as in a new process
    with monkeypatch.context() as m:
        m.setattr(export, "export", no_export)
        loaded = solve_lm(terms, x.numpy())
    np.testing.assert_allclose(loaded.vertices, plain.vertices, rtol=0, atol=1e-12)

    path.write_bytes(b"not an exported program")
    monkeypatch.setattr(lm, "_SOLVES", {})
    again = solve_lm(terms, x.numpy())
    np.testing.assert_allclose(again.vertices, plain.vertices, rtol=0, atol=1e-12)
    assert export.deserialize(bytearray(path.read_bytes())) is not None

    monkeypatch.setattr(lm, "_SOLVES", {})
    other = solve_lm(terms, x.numpy(), lsmr_steps=50)
    assert len(list((tmp_path / "exported").glob("*.bin"))) == 2
    assert np.isfinite(other.vertices).all()
