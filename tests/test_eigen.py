"""Per-valence eigenstructure against explicit matrix powers and Loop's known spectrum."""

from __future__ import annotations

import numpy as np
import pytest

import loopdiff
from loopdiff import boxspline, rules
from loopdiff.eigen import divided_power, eigenstructure

VALENCES = [3, 4, 5, 7, 8, 9, 10, 11, 12, 16, 20, 33, 50, 64, 100]


@pytest.mark.parametrize("n", VALENCES)
def test_powers_match_explicit_matrix_powers(n):
    es = eigenstructure(n)
    a = es.subdivision_matrix
    p = np.eye(es.size)
    for m in range(1, 41):
        p = p @ a
        assert np.abs(es.power(m) - p).max() <= 1e-13, m


@pytest.mark.parametrize("n", VALENCES)
def test_spectrum_is_loops(n):
    es = eigenstructure(n)
    c = np.cos(2 * np.pi * np.arange(1, n) / n)
    expect_ring = np.sort(np.r_[1.0, (3 / 8 + np.cos(2 * np.pi / n) / 4) ** 2, 3 / 8 + c / 4])
    assert np.allclose(np.sort(es.ring_eigenvalues), expect_ring, atol=1e-13)
    assert np.allclose(np.sort(es.outer_eigenvalues), [1 / 16, 1 / 16, 1 / 8, 1 / 8, 1 / 8])
    assert es.subdominant == pytest.approx(3 / 8 + np.cos(2 * np.pi / n) / 4, abs=1e-15)


def test_valence_three_has_a_jordan_block_at_one_sixteenth():
    es = eigenstructure(3)
    a = es.subdivision_matrix
    shifted = a - np.eye(es.size) / 16
    algebraic = int(np.sum(np.abs(es.eigenvalues - 1 / 16) < 1e-12))
    geometric = es.size - np.linalg.matrix_rank(shifted, tol=1e-10)
    assert (algebraic, geometric) == (3, 2)
    assert es.is_defective
    j = es.jordan
    v, vi = es.eigenvectors, es.inverse_eigenvectors
    assert np.abs(a @ v - v @ j).max() < 1e-14
    assert np.abs(vi @ v - np.eye(es.size)).max() < 1e-13


def test_ignoring_or_misindexing_the_jordan_term_is_detectably_wrong():
    """The traps of DESIGN.md §2.4: (n-2) instead of (n-1), or no Jordan term at all."""
    es = eigenstructure(3)
    v, vi, j = es.eigenvectors, es.inverse_eigenvectors, es.jordan
    lam = np.diag(np.diag(j))
    nil = j - lam
    exact = np.linalg.matrix_power(es.subdivision_matrix, 2)  # tile n = 3: A^(n-1)
    d = np.diag(lam)

    def with_factor(c: float) -> np.ndarray:
        return v @ (np.diag(d**2) + c * np.diag(d) @ nil) @ vi  # J^2 = Λ² + 2 Λ N

    assert np.abs(with_factor(2.0) - exact).max() < 1e-14
    assert np.abs(with_factor(1.0) - exact).max() > 1e-4  # (n - 2) λ^(n-2)
    assert np.abs(with_factor(0.0) - exact).max() > 1e-3  # block ignored


@pytest.mark.parametrize("n", [4, 6, 8, 100])
def test_even_valences_are_not_defective_despite_the_singular_extension(n):
    es = eigenstructure(n)
    # an eigenvalue 1/8 of the ring block coincides with the outer block's
    assert np.any(np.abs(es.ring_eigenvalues - 1 / 8) < 1e-14)
    assert not es.is_defective
    v, vi = es.eigenvectors, es.inverse_eigenvectors
    assert np.abs(es.subdivision_matrix @ v - v @ es.jordan).max() < 1e-13
    assert np.abs(vi @ v - np.eye(es.size)).max() < 1e-12


@pytest.mark.parametrize("n", [3, 5, 6, 12])
def test_stam_coefficients_reproduce_the_tiles(n):
    es = eigenstructure(n)
    phi = es.coefficients  # (3, K, 12)
    rng = np.random.default_rng(n)
    for m in [0, 1, 2, 5]:
        jm = np.linalg.matrix_power(es.jordan, m)
        for k in range(3):
            st = rng.dirichlet([1, 1, 1])[1:]
            b = boxspline.evaluate_numpy(st[0], st[1])
            stam = b @ phi[k].T @ jm @ es.inverse_eigenvectors
            direct = b @ es.picking[k] @ np.linalg.matrix_power(es.subdivision_matrix, m)
            assert np.abs(stam - direct).max() < 1e-12


@pytest.mark.parametrize("n", [3, 5, 7, 20, 100])
def test_dominant_left_eigenvector_is_the_limit_mask(n):
    es = eigenstructure(n)
    c, chi = rules.limit_weights(n)
    assert np.allclose(es.ring_inverse[0], np.r_[c, np.full(n, chi)], atol=1e-15)
    assert np.allclose(es.ring_eigenvectors[:, 0], 1.0)
    lim = es.power(2000)
    assert np.allclose(lim[0, : n + 1], es.ring_inverse[0], atol=1e-13)


def test_valence_six_reproduces_the_regular_box_spline():
    es = eigenstructure(6)
    # On a regular patch the tiles are the box spline itself: level-1 sub-patch k of the
    # 12-vertex neighbourhood equals the box spline at the corresponding point of the face.
    rng = np.random.default_rng(0)
    for _ in range(20):
        st = rng.dirichlet([1, 1, 1])[1:] * 0.5 + np.array([0.5, 0.0])  # in tile k = 0, n = 1
        s, t = st
        if s + t > 1:
            continue
        local = (2 * s - 1, 2 * t)
        coarse = boxspline.evaluate_numpy(s, t)
        fine = boxspline.evaluate_numpy(*local) @ es.picking[0]
        assert np.abs(coarse - fine).max() < 1e-14


def test_divided_power_limits():
    assert divided_power(0.5, 0.5, 3) == pytest.approx(3 * 0.25)
    assert divided_power(0.5, 0.25, 3) == pytest.approx(0.25 + 0.125 + 0.0625)
    assert divided_power(0.125, 0.125 + 1e-15, 50) == pytest.approx(50 * 0.125**49, rel=1e-12)


def test_eigenstructure_is_cached_and_public():
    assert loopdiff.eigenstructure(7) is loopdiff.eigenstructure(7)
    with pytest.raises(ValueError):
        loopdiff.eigenstructure(2)
