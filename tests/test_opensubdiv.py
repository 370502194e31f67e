"""Agreement with OpenSubdiv 3.5 where its Loop patches are exact (regular box-spline patches).

Skipped where the OpenSubdiv harness (benchmarks/opensubdiv, needs Debian's libosd-dev) cannot
be built.  OpenSubdiv is an independent implementation: its exact patches must agree with ours
to rounding; its end caps near extraordinary vertices are approximations and are not compared.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from meshes import high_valence_mesh, random_closed_mesh

import loopdiff

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "opensubdiv"))
oracle = pytest.importorskip("oracle")

pytestmark = pytest.mark.skipif(not oracle.available(), reason="OpenSubdiv (libosd-dev) missing")

CASES = {
    "random": lambda: random_closed_mesh(seed=3, flips=40),
    "valence9": lambda: high_valence_mesh(9),
}


@pytest.mark.parametrize("name", list(CASES))
def test_positions_and_derivatives_agree_with_opensubdiv_where_it_is_exact(name):
    v, f = CASES[name]()
    rng = np.random.default_rng(0)
    count = 4000
    face = rng.integers(len(f), size=count)
    uv = rng.dirichlet([1, 1, 1], size=count)[:, 1:]
    ref = oracle.evaluate(v, f, face, uv, isolation=6)
    exact = ref["exact"]
    assert exact.sum() > count // 4
    surf = loopdiff.LoopSurface(f)
    res = surf.evaluate(torch.from_numpy(v), torch.from_numpy(face), torch.from_numpy(uv), order=2)
    diag = np.linalg.norm(v.max(0) - v.min(0))
    pos = res.position.numpy()[exact]
    assert np.abs(pos - ref["position"][exact]).max() <= 1e-12 * diag
    for field in ("du", "dv"):
        got, want = getattr(res, field).numpy()[exact], ref[field][exact]
        assert np.abs(got - want).max() <= 1e-11 * np.abs(want).max()
    # OpenSubdiv 3.5 negates second derivatives on its rotated sub-triangles (DESIGN.md §2.4).
    plain = exact & ~ref["rotated"]
    for field in ("duu", "duv", "dvv"):
        got, want = getattr(res, field).numpy()[plain], ref[field][plain]
        assert np.abs(got - want).max() <= 1e-10 * np.abs(want).max()


def test_opensubdiv_end_caps_are_approximate_near_extraordinary_vertices():
    """Where OpenSubdiv is not exact we are: the exact dyadic oracle decides (documented gap)."""
    from oracles import dyadic_limit

    v, f = high_valence_mesh(9)
    den = 1 << 5
    faces0 = np.flatnonzero((f == 0).any(1))[:4]
    pts = [(int(fi), 1, 1) for fi in faces0]
    pos, _ = dyadic_limit(v, f, pts, 5)
    corner_uv = np.array([[1 / den, 1 / den]] * len(pts))
    ref = oracle.evaluate(v, f, np.array([p[0] for p in pts]), corner_uv, isolation=3)
    surf = loopdiff.LoopSurface(f)
    ours = surf(torch.from_numpy(v), torch.tensor([p[0] for p in pts]), torch.from_numpy(corner_uv))
    diag = np.linalg.norm(v.max(0) - v.min(0))
    assert np.abs(ours.numpy() - pos).max() <= 1e-12 * diag
    approx = ~ref["exact"]
    if approx.any():
        assert np.abs(ref["position"][approx] - pos[approx]).max() > 1e-9 * diag
