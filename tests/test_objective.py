"""The fitting objective: its gradient against finite differences, its two implementations
(torch for Adam / L-BFGS, JAX for Gauss–Newton) against each other, and its robust weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

import loopdiff
from fitting.lm import _jax, _residual, pack_terms
from fitting.objective import (
    FitWeights,
    build_terms,
    distance_normals,
    laplacian_rows,
    robust_weights,
    thin_plate_rows,
)
from fitting.projection import foot_points


@pytest.fixture(scope="module")
def scene():
    """Every term on: point-to-plane, point, two-sided, thin plate, Laplacian; points with 3 %
    outliers so that the robust weights vary."""
    mesh = trimesh.creation.icosphere(subdivisions=1)
    rng = np.random.default_rng(21)
    v = np.asarray(mesh.vertices) * [1.0, 0.8, 0.6]
    f = np.asarray(mesh.faces)
    surf = loopdiff.LoopSurface(f)
    face = torch.from_numpy(rng.integers(len(f), size=600))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], 600)[:, 1:])
    pts = surf(torch.from_numpy(v), face, uv).numpy() + 0.01 * rng.standard_normal((600, 3))
    pts[:18] += rng.uniform(-0.5, 0.5, (18, 3))
    x = torch.from_numpy(v + 0.03 * rng.standard_normal(v.shape))
    foot = foot_points(surf, x, torch.from_numpy(pts))
    grid = surf.tessellation(1)
    weights = FitWeights(two_sided=0.1, thin_plate=1e-4, laplacian=1e-3)
    terms = build_terms(
        surf,
        x,
        pts,
        foot,
        weights,
        2.0,
        data_tree=cKDTree(pts),
        smooth_rows=thin_plate_rows(surf),
        laplacian=laplacian_rows(surf),
        samples=(grid.face, grid.uv),
    )
    return terms, x


def test_all_terms_are_present(scene):
    terms, _ = scene
    # point-to-plane, point, two-sided, thin plate, Laplacian
    assert len(terms.terms) == 5
    assert sum("normal" in t for t in terms.terms) == 1


def test_objective_gradient_matches_finite_differences(scene):
    terms, x = scene
    x = x.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(terms.torch_loss, (x,), eps=1e-6, atol=1e-8, rtol=1e-5)


def test_jax_residual_is_the_torch_objective(scene):
    # Gauss–Newton minimizes |r(X)|² with r in JAX; Adam / L-BFGS the torch loss: the same
    # function, and the same gradient (JAX's transpose of the residual's linearization).
    terms, x = scene
    jax, jnp, _, _ = _jax()
    packed, _ = pack_terms(terms)  # rows padded with zero weight: the same sum of squares
    assert len(packed) == 4  # tangent and point terms share their rows

    def loss(y):
        r = _residual(y, (packed, terms.diag))
        return jnp.sum(r * r)

    y = jnp.asarray(x.numpy())
    xt = x.clone().requires_grad_(True)
    torch_value = terms.torch_loss(xt)
    torch_value.backward()
    assert float(loss(y)) == pytest.approx(float(torch_value.detach()), rel=1e-12)
    np.testing.assert_allclose(
        np.asarray(jax.grad(loss)(y)), xt.grad.numpy(), rtol=1e-9, atol=1e-15
    )


def test_jax_residual_transpose_is_that_of_its_jacobian(scene):
    # The linear solves use the residual's linearization and its transpose, which is written
    # by hand (fitting.lm._patch_rows): against the dense Jacobian from forward mode alone,
    # one column per unit vector.
    terms, x = scene
    jax, jnp, _, _ = _jax()
    packed, _ = pack_terms(terms)
    y = jnp.asarray(x.numpy())

    def residual(z):
        return _residual(z, (packed, terms.diag))

    r, linear = jax.linearize(residual, y)
    eye = np.eye(y.size)
    jacobian = np.stack([np.asarray(linear(jnp.asarray(e.reshape(y.shape)))) for e in eye], 1)
    cotangent = np.random.default_rng(3).standard_normal(len(r))
    (transposed,) = jax.linear_transpose(linear, y)(jnp.asarray(cotangent))
    np.testing.assert_allclose(
        np.asarray(transposed).ravel(), jacobian.T @ cotangent, rtol=1e-10, atol=1e-12
    )
    assert np.abs(jacobian).max() > 0


def test_jax_residual_keeps_a_given_layout_and_grows_one_too_small(scene):
    # Gauss-Newton passes each solve's layout to the next, so that the compiled solve is
    # reused: a layout with room is kept as it is (zero blocks appended), one too small grows.
    terms, x = scene
    _, jnp, _, _ = _jax()
    y = jnp.asarray(x.numpy())
    expected = float(terms.torch_loss(x.detach()))

    def loss(packed):
        r = _residual(y, (packed, terms.diag))
        return float(jnp.sum(r * r))

    _, layout = pack_terms(terms)
    assert pack_terms(terms, layout)[1] == layout
    roomy = tuple((p, tuple((w, b + 64) for w, b in buckets)) for p, buckets in layout)
    packed, kept = pack_terms(terms, roomy)
    assert kept == roomy
    assert loss(packed) == pytest.approx(expected, rel=1e-12)
    tight = tuple((p, tuple((w, 0) for w, _ in buckets)) for p, buckets in layout)
    packed, grown = pack_terms(terms, tight)
    assert grown == layout  # the same headroom over what the rows need
    assert loss(packed) == pytest.approx(expected, rel=1e-12)


def test_robust_weights_cauchy_huber_and_floor():
    d = np.array([0.0, 1.0, 2.0, 3.0, 100.0])  # median 2
    cauchy = robust_weights(d, "cauchy", 1.5)  # c = 3
    np.testing.assert_allclose(cauchy[[0, 3]], [1.0, 0.5])
    assert cauchy[-1] < 1e-3  # an outlier has almost no say
    huber = robust_weights(d, "huber", 1.5)
    np.testing.assert_allclose(huber, [1.0, 1.0, 1.0, 1.0, 0.03])
    # The floor raises the threshold when the median is small (clean data): c = 30.
    floored = robust_weights(d, "cauchy", 1.5, floor=30.0)
    np.testing.assert_allclose(floored[3], 1.0 / (1.0 + 0.01))
    assert robust_weights(d, "cauchy", 1.5, floor=1.0)[3] == cauchy[3]  # below c: no effect
    np.testing.assert_array_equal(robust_weights(d, None, 1.5), np.ones(5))
    # Geman-McClure: the square of Cauchy's weight, so an outlier's pull (weight x distance)
    # falls off as 1 / distance³ instead of 1 / distance.
    gm = robust_weights(d, "geman-mcclure", 1.5)
    np.testing.assert_allclose(gm, cauchy**2)
    assert gm[-1] * d[-1] < 1e-3 * cauchy[-1] * d[-1]
    with pytest.raises(ValueError, match="robust must be"):
        robust_weights(d, "tukey", 1.5)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"robust": "tukey"}, "robust must be one of 'cauchy'"),
        ({"point": -1e-3}, "FitWeights.point must be finite and >= 0"),
        ({"thin_plate": float("nan")}, "FitWeights.thin_plate must be finite"),
        ({"robust_scale": 0.0}, "FitWeights.robust_scale must be > 0"),
    ],
)
def test_fit_weights_name_a_bad_value(change, message):
    with pytest.raises(ValueError, match=message):
        FitWeights(**change)


def test_two_sided_weights_vanish_across_a_hole():
    # Data only on the upper half of a sphere: surface samples on the lower half have their
    # nearest data point far away, so the two-sided term does not pull them across the hole.
    mesh = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(22)
    face = torch.from_numpy(rng.integers(len(f), size=40_000))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], 40_000)[:, 1:])
    on = surf(torch.from_numpy(v), face, uv).numpy() + 0.002 * rng.standard_normal((40_000, 3))
    pts = on[on[:, 2] > 0]
    x = torch.from_numpy(v)
    foot = foot_points(surf, x, torch.from_numpy(pts))
    grid = surf.tessellation(1)
    terms = build_terms(
        surf,
        x,
        pts,
        foot,
        FitWeights(two_sided=1.0, thin_plate=0.0),
        2.0,
        data_tree=cKDTree(pts),
        samples=(grid.face, grid.uv),
    )
    two = terms.terms[2]
    height = surf(x, torch.from_numpy(grid.face), torch.from_numpy(grid.uv)).numpy()[:, 2]
    w = two["weight"] * len(grid.face)  # undo the 1/samples normalization
    # Covered samples keep weights of the order of one (their nearest data point is within the
    # sampling spacing); samples across the hole have none.
    assert np.median(w[height > 0.1]) > 0.3
    assert w[height < -0.6].max() < 1e-3 * np.median(w[height > 0.1])


def test_distance_is_linearized_along_the_residual_beyond_a_boundary():
    # An open, planar patch (a hexagon fan around one vertex, z = 0).  A point above its
    # middle keeps the normal; a point beside it, beyond the boundary, has its foot point on
    # the boundary curve and a residual in the plane: that direction, not the normal, is the
    # gradient of its distance.  A point on the surface keeps the normal.
    t = np.linspace(0.0, 2.0 * np.pi, 7)[:-1]
    v = np.r_[[[0.0, 0.0, 0.0]], np.c_[np.cos(t), np.sin(t), np.zeros(6)]]
    f = np.array([[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)])
    surf = loopdiff.LoopSurface(f)
    pts = np.array([[0.1, 0.05, 0.3], [2.0, 0.1, 0.0], [0.05, 0.02, 0.0]])
    foot = foot_points(surf, torch.from_numpy(v), torch.from_numpy(pts), tolerance=1e-12)
    n = distance_normals(foot, pts, reach=1e-6)
    assert np.allclose(np.abs(n[0]), [0, 0, 1], atol=1e-9)
    res = foot.position.numpy()[1] - pts[1]
    assert np.linalg.norm(res) > 0.5 and abs(res[2]) < 1e-12
    assert np.allclose(np.abs(n[1] @ res), np.linalg.norm(res))
    assert abs(n[1][2]) < 1e-9
    assert np.allclose(np.abs(n[2]), [0, 0, 1], atol=1e-9)


def test_points_beyond_a_boundary_are_robust_weighted_by_their_height_off_the_surface():
    # The planar hexagon fan again, 400 points on it with noise 0.01 (the robust threshold's
    # scale), and three more: one 0.5 above its middle (an outlier: weighted down), one 0.5
    # beyond its boundary in its plane (the boundary falls short of it: weighted fully, so that
    # it pulls the boundary out) and one beyond it and 0.5 above (an outlier again).
    t = np.linspace(0.0, 2.0 * np.pi, 7)[:-1]
    v = np.r_[[[0.0, 0.0, 0.0]], np.c_[np.cos(t), np.sin(t), np.zeros(6)]]
    f = np.array([[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)])
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(5)
    r, a = 0.5 * np.sqrt(rng.random(400)), 2.0 * np.pi * rng.random(400)
    on = np.c_[r * np.cos(a), r * np.sin(a), 0.01 * rng.standard_normal(400)]
    edge = float(surf(torch.from_numpy(v), torch.tensor([0]), torch.tensor([[0.5, 0.5]]))[0, 0])
    special = np.array([[0.1, 0.0, 0.5], [edge + 0.5, 0.0, 0.0], [edge + 0.5, 0.0, 0.5]])
    pts = np.r_[on, special]
    x = torch.from_numpy(v)
    foot = foot_points(surf, x, torch.from_numpy(pts), tolerance=1e-12)
    weights = FitWeights(robust="cauchy", robust_floor=0.0)
    terms = build_terms(surf, x, pts, foot, weights, 1.0)
    w = terms.terms[0]["weight"] * len(pts)  # the tangent term, 1/points undone
    assert np.median(w[:400]) > 0.9
    above, beyond, beyond_above = w[400:]
    assert above < 0.05
    assert beyond > 0.99
    assert beyond_above < 0.05
