"""Property-based evaluation tests over random closed meshes (valences 3 … 20)."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from meshes import random_closed_mesh
from oracles import dyadic_limit

import loopdiff

SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _angle(a, b):
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(-1))


@SETTINGS
@given(seed=st.integers(0, 10_000), flips=st.integers(0, 300))
def test_random_mesh_matches_oracle_and_is_finite_and_continuous(seed, flips):
    v, f = random_closed_mesh(seed=seed, flips=flips, subdivisions=1)
    surf = loopdiff.LoopSurface(f)
    diag = np.linalg.norm(v.max(0) - v.min(0))
    rng = np.random.default_rng(seed)
    x = torch.from_numpy(v)

    # exact at dyadic points
    level = 2
    pts = [
        (int(rng.integers(len(f))), int(i), int(j))
        for i, j in rng.integers(0, 3, size=(20, 2))
        if i + j <= 4
    ]
    pos, nrm = dyadic_limit(v, f, pts, level)
    res = surf.evaluate(
        x,
        torch.tensor([p[0] for p in pts]),
        torch.tensor([[p[1] / 4, p[2] / 4] for p in pts], dtype=torch.float64),
    )
    assert np.abs(res.position.numpy() - pos).max() <= 1e-12 * diag
    assert _angle(res.normal.numpy(), nrm).max() <= 1e-9

    # finite everywhere, including corners, edges and deep tiles
    count = 400
    uv = rng.dirichlet([1, 1, 1], count)[:, 1:]
    uv[:20] = [[0, 0], [1, 0], [0, 1]] * 6 + [[0.5, 0.5], [0.5, 0]]
    uv[20:40] = 2.0 ** -rng.integers(1, 200, size=(20, 1)) * rng.dirichlet([1, 1], 20)
    face = torch.from_numpy(rng.integers(len(f), size=count))
    res = surf.evaluate(x, face, torch.from_numpy(uv), order=2)
    for field in ("position", "du", "dv", "duu", "duv", "dvv", "normal"):
        assert torch.isfinite(getattr(res, field)).all()

    # edges agree from both faces
    topo = surf.topology
    h = rng.integers(3 * len(f), size=50)
    t = topo.twin[h]
    s = rng.random(50)
    corner = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])

    def edge_point(hh, ss):
        a, b = corner[hh % 3], corner[(hh % 3 + 1) % 3]
        return a + ss[:, None] * (b - a)

    pa = surf(x, torch.from_numpy(h // 3), torch.from_numpy(edge_point(h, s)))
    pb = surf(x, torch.from_numpy(t // 3), torch.from_numpy(edge_point(t, 1 - s)))
    assert (pa - pb).abs().max() <= 1e-12 * diag

    # affine reproduction: rows of W sum to one
    w = surf.basis(face, torch.from_numpy(uv))
    assert torch.allclose(
        torch.sparse.sum(w, 1).to_dense(), torch.ones(count, dtype=w.dtype), atol=1e-12
    )
