"""The merged evaluation of many patch groups (``loopdiff.merged_eval``).

Layouts with at least ``MERGE_MIN_GROUPS`` groups (open and creased meshes with many distinct
feature neighbourhoods) evaluate all groups' table products at once, in calls of fewer than
``MERGE_POINTS_PER_GROUP`` points per group.  Here it is forced on every
feature case of tests/test_open_evaluate.py and checked against the same independent oracle
(feature-aware refinement with exact limit stencils), then against the group-by-group path on
points that exercise each of its branches: table products, tiled patches' corners, tiles
deeper than the tables, refined leaves, and the sparse ``basis`` export.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from meshes import random_closed_mesh
from test_open_evaluate import CASES, _angle, _case, _diag, reference

import loopdiff
import loopdiff.module as module

F64 = torch.float64
CPU = torch.device("cpu")


@pytest.fixture(autouse=True)
def _merged_for_any_call_size(monkeypatch):
    """Merged evaluation whatever the number of points per group (where the tables exist)."""
    monkeypatch.setattr(module, "MERGE_POINTS_PER_GROUP", 10**9)


def _surface(v, f, merged: bool, **kw) -> loopdiff.LoopSurface:
    """A fresh LoopSurface evaluating its groups merged or one by one."""
    old = module.MERGE_MIN_GROUPS
    module.MERGE_MIN_GROUPS = 1 if merged else 10**9
    try:
        surf = loopdiff.LoopSurface(f, len(v), **kw)
        tables = surf._tables_for(F64, CPU)
    finally:
        module.MERGE_MIN_GROUPS = old
    assert (tables.merged is not None) == merged
    return surf


@pytest.mark.parametrize("name", CASES)
def test_merged_positions_and_normals_match_the_oracle(name):
    v, f, kw = _case(name)
    face, uv, pos, nrm = reference(name)
    res = _surface(v, f, True, **kw).evaluate(
        torch.from_numpy(v), torch.from_numpy(face), torch.from_numpy(uv), order=1
    )
    assert np.abs(res.position.numpy() - pos).max() <= 1e-12 * _diag(v)
    finite = np.isfinite(nrm).all(1)
    assert _angle(res.normal.numpy()[finite], nrm[finite]).max() <= 1e-9


@pytest.fixture(scope="module")
def creased():
    """A random closed mesh with its sharper edges creased and a few corners: many groups."""
    v, f = random_closed_mesh(3)
    edges, _ = loopdiff.tag_creases(v, f, 25.0)
    corners = np.unique(edges[: len(edges) // 8].ravel())[:6]
    kw = {"creases": (edges, np.inf), "corners": (corners, np.inf)}
    return v, f, kw


def _probe_points(num_faces: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random points plus corners, edges and points on tiles deeper than the tables."""
    n = 6000
    face = rng.integers(num_faces, size=n)
    uv = rng.dirichlet([1, 1, 1], n)[:, 1:]
    uv[:300] = 0.0
    uv[300:600] = [1.0, 0.0]
    uv[600:900] = [0.0, 1.0]
    uv[900:1200] *= 10.0 ** rng.uniform(-9, -3, (300, 1))  # deep tiles near the corner
    uv[1200:1500, 1] = 0.0  # on an edge
    return face, uv


def test_layout_with_many_groups_is_merged_by_default(creased):
    v, f, kw = creased
    surf = loopdiff.LoopSurface(f, len(v), **kw)
    assert len(surf.layout.valences) >= module.MERGE_MIN_GROUPS
    assert surf._tables_for(F64, CPU).merged is not None


def test_calls_of_many_points_per_group_go_group_by_group(creased, monkeypatch):
    v, f, kw = creased
    surf = _surface(v, f, True, **kw)
    tables = surf._tables_for(F64, CPU)
    face, uv = _probe_points(len(f), np.random.default_rng(2))
    args = (tables, torch.from_numpy(face), torch.from_numpy(uv), [0])
    assert all(c.leaves is not None or c.group >= 0 for c in surf._leaf_weights(*args))
    assert any(c.leaves is not None for c in surf._leaf_weights(*args))
    monkeypatch.setattr(module, "MERGE_POINTS_PER_GROUP", len(face) // len(tables.groups))
    assert all(c.leaves is None for c in surf._leaf_weights(*args))


@pytest.mark.parametrize("order", [0, 1, 2])
def test_merged_evaluation_equals_group_by_group(creased, order):
    v, f, kw = creased
    face, uv = _probe_points(len(f), np.random.default_rng(order))
    x = torch.from_numpy(v)
    args = (x, torch.from_numpy(face), torch.from_numpy(uv))
    one = _surface(v, f, False, **kw).evaluate(*args, order=order)
    all_ = _surface(v, f, True, **kw).evaluate(*args, order=order)
    scale = _diag(v)
    for field in ("position", "du", "dv", "duu", "duv", "dvv", "normal"):
        a, b = getattr(one, field), getattr(all_, field)
        assert (a is None) == (b is None)
        if a is None:
            continue
        # Rounding near irregular corners is amplified like the derivatives themselves.  Second
        # derivatives at the corners themselves are sums of large weights that cancel to
        # ~1e-9: there the two summation orders differed by up to 5e-11 on one platform.
        floor = 1e-9 if field in ("duu", "duv", "dvv") else 1e-12
        tol = floor * torch.clamp(a.abs().amax(1, keepdim=True), min=1.0) * max(scale, 1.0)
        assert bool(((a - b).abs() <= tol).all()), field


@pytest.mark.parametrize("derivative", ["position", "du", "dvv"])
def test_merged_basis_has_the_same_entries(creased, derivative):
    v, f, kw = creased
    face, uv = _probe_points(len(f), np.random.default_rng(7))
    args = (torch.from_numpy(face), torch.from_numpy(uv))
    a = _surface(v, f, False, **kw).basis(*args, derivative=derivative).coalesce()
    b = _surface(v, f, True, **kw).basis(*args, derivative=derivative).coalesce()
    assert a._nnz() == b._nnz()  # padding columns of the merged tables are dropped
    assert torch.equal(a.indices(), b.indices())
    # Second-derivative weights at corners cancel to ~1e-6 .. 1e-8 (deep tiles' weights reach
    # ~1e11); the two summation orders differed there by up to 3e-11 on one platform.
    atol = 1e-9 if derivative == "dvv" else 1e-12
    assert torch.allclose(a.values(), b.values(), rtol=1e-11, atol=atol)


def test_merged_gradients_pass_gradcheck(creased):
    v, f, kw = creased
    surf = _surface(v, f, True, **kw)
    rng = np.random.default_rng(5)
    face = torch.from_numpy(rng.integers(len(f), size=40))
    uv = torch.from_numpy(0.05 + 0.9 * rng.dirichlet([1, 1, 1], 40)[:, 1:]).requires_grad_(True)
    x = torch.from_numpy(v).requires_grad_(True)

    def fn(xx, uu):
        e = surf.evaluate(xx, face, uu, order=1)
        return e.position, e.du, e.normal

    assert torch.autograd.gradcheck(fn, (x, uv), eps=1e-6, atol=1e-6, rtol=1e-5)
    few = slice(0, 8)

    def fn2(uu):
        return surf.evaluate(x.detach(), face[few], uu, order=1).normal

    assert torch.autograd.gradgradcheck(
        fn2, (uv[few].detach().requires_grad_(True),), eps=1e-6, atol=1e-5, rtol=1e-4
    )
