"""The quartic three-direction box spline: Loop's regular triangular patch.

A face whose three corners have valence 6 is a quartic polynomial patch over its 12-vertex
neighbourhood.  Stam (1998, appendix) lists the 12 basis functions in barycentric ``(u, v, w)``
with ``u = 1 - v - w``; his ``(v, w)`` are our local ``(s, t)`` (the public face parameters of
DESIGN.md §2.5), so the patch's corner ``c0`` is at ``(0, 0)``, ``c1`` at ``(1, 0)``, ``c2`` at
``(0, 1)``.

Here the functions are expanded once into the monomial basis ``s^p t^q`` (``p + q <= 4``, 15
monomials, :data:`MONOMIALS`), together with the coefficient tables of all their partial
derivatives, so a patch and its derivatives are a single monomial evaluation and one matrix
product.  Numpy, float64; the tables are exact rationals times 1/12.

Control-vertex order: we list the 12 vertices in the *ring order* used for every patch in this
package (see :func:`loopdiff.patches.patch_ring`): ``[c0, r_0 .. r_5, o_a1, o_a2, o_ab, o_b1,
o_b2]`` where ``r_i`` is the one-ring of ``c0`` counter-clockwise from ``c1`` and the ``o`` are the
outer vertices around ``c1`` and ``c2``.  In Stam's numbering that is
``[4, 7, 8, 5, 2, 1, 3, 6, 10, 11, 12, 9]`` (:data:`STAM_LABELS`).
"""

from __future__ import annotations

from math import comb, factorial

import numpy as np

__all__ = [
    "DERIVATIVES",
    "MONOMIALS",
    "STAM_LABELS",
    "coefficients",
    "derivative_matrix",
    "evaluate_numpy",
    "monomials_numpy",
]

#: Exponents ``(p, q)`` of the monomials ``s^p t^q`` of total degree <= 4.
MONOMIALS: tuple[tuple[int, int], ...] = tuple(
    (p, d - p) for d in range(5) for p in range(d, -1, -1)
)

#: Partial derivatives ``(a, b)`` = ∂^a/∂s^a ∂^b/∂t^b in the order used for stacked outputs:
#: position, du, dv, duu, duv, dvv.
DERIVATIVES: tuple[tuple[int, int], ...] = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))

#: Stam's label (1..12) of each vertex in our ring order.
STAM_LABELS: tuple[int, ...] = (4, 7, 8, 5, 2, 1, 3, 6, 10, 11, 12, 9)

# Stam's basis functions as {(i, j, k): c} meaning c * u^i v^j w^k, each to be divided by 12.
_STAM_BASIS: tuple[dict[tuple[int, int, int], int], ...] = (
    {(4, 0, 0): 1, (3, 1, 0): 2},
    {(4, 0, 0): 1, (3, 0, 1): 2},
    {
        (4, 0, 0): 1,
        (3, 0, 1): 2,
        (3, 1, 0): 6,
        (2, 1, 1): 6,
        (2, 2, 0): 12,
        (1, 2, 1): 6,
        (1, 3, 0): 6,
        (0, 3, 1): 2,
        (0, 4, 0): 1,
    },
    {
        (4, 0, 0): 6,
        (3, 0, 1): 24,
        (2, 0, 2): 24,
        (1, 0, 3): 8,
        (0, 0, 4): 1,
        (3, 1, 0): 24,
        (2, 1, 1): 60,
        (1, 1, 2): 36,
        (0, 1, 3): 6,
        (2, 2, 0): 24,
        (1, 2, 1): 36,
        (0, 2, 2): 12,
        (1, 3, 0): 8,
        (0, 3, 1): 6,
        (0, 4, 0): 1,
    },
    {
        (4, 0, 0): 1,
        (3, 0, 1): 6,
        (2, 0, 2): 12,
        (1, 0, 3): 6,
        (0, 0, 4): 1,
        (3, 1, 0): 2,
        (2, 1, 1): 6,
        (1, 1, 2): 6,
        (0, 1, 3): 2,
    },
    {(1, 3, 0): 2, (0, 4, 0): 1},
    {
        (4, 0, 0): 1,
        (3, 0, 1): 6,
        (2, 0, 2): 12,
        (1, 0, 3): 6,
        (0, 0, 4): 1,
        (3, 1, 0): 8,
        (2, 1, 1): 36,
        (1, 1, 2): 36,
        (0, 1, 3): 8,
        (2, 2, 0): 24,
        (1, 2, 1): 60,
        (0, 2, 2): 24,
        (1, 3, 0): 24,
        (0, 3, 1): 24,
        (0, 4, 0): 6,
    },
    {
        (4, 0, 0): 1,
        (3, 0, 1): 8,
        (2, 0, 2): 24,
        (1, 0, 3): 24,
        (0, 0, 4): 6,
        (3, 1, 0): 6,
        (2, 1, 1): 36,
        (1, 1, 2): 60,
        (0, 1, 3): 24,
        (2, 2, 0): 12,
        (1, 2, 1): 36,
        (0, 2, 2): 24,
        (1, 3, 0): 6,
        (0, 3, 1): 8,
        (0, 4, 0): 1,
    },
    {(1, 0, 3): 2, (0, 0, 4): 1},
    {(0, 3, 1): 2, (0, 4, 0): 1},
    {
        (1, 0, 3): 2,
        (0, 0, 4): 1,
        (1, 1, 2): 6,
        (0, 1, 3): 6,
        (1, 2, 1): 6,
        (0, 2, 2): 12,
        (1, 3, 0): 2,
        (0, 3, 1): 6,
        (0, 4, 0): 1,
    },
    {(0, 0, 4): 1, (0, 1, 3): 2},
)

_INDEX = {pq: i for i, pq in enumerate(MONOMIALS)}


def _expand(term: dict[tuple[int, int, int], int]) -> np.ndarray:
    """Monomial coefficients of ``Σ c u^i v^j w^k`` with ``u = 1 - v - w``, ``v = s``, ``w = t``."""
    out = np.zeros(len(MONOMIALS))
    for (i, j, k), c in term.items():
        # (1 - s - t)^i = Σ_{a+b<=i} i!/(a! b! (i-a-b)!) (-s)^a (-t)^b
        for a in range(i + 1):
            for b in range(i - a + 1):
                mult = comb(i, a) * comb(i - a, b) * (-1) ** (a + b)
                out[_INDEX[(j + a, k + b)]] += c * mult
    return out / 12.0


def derivative_matrix(a: int, b: int) -> np.ndarray:
    """``(15, 15)`` matrix ``D``: ``coef(∂^a_s ∂^b_t f) = D @ coef(f)`` in the monomial basis."""
    d = np.zeros((len(MONOMIALS), len(MONOMIALS)))
    for col, (p, q) in enumerate(MONOMIALS):
        if p >= a and q >= b:
            scale = factorial(p) // factorial(p - a) * (factorial(q) // factorial(q - b))
            d[_INDEX[(p - a, q - b)], col] = scale
    return d


def _basis_table() -> np.ndarray:
    stam = np.stack([_expand(t) for t in _STAM_BASIS], axis=1)  # (15, 12), Stam's order
    return stam[:, [label - 1 for label in STAM_LABELS]]


_BASE = _basis_table()


def coefficients(derivatives: tuple[tuple[int, int], ...] = DERIVATIVES) -> np.ndarray:
    """Monomial coefficients of the basis functions and their derivatives.

    Returns:
        ``(len(derivatives), 15, 12)`` array ``C`` such that the weight of control vertex ``j``
        in derivative ``d`` at ``(s, t)`` is ``Σ_i C[d, i, j] s^p_i t^q_i``.
    """
    return np.stack([derivative_matrix(a, b) @ _BASE for a, b in derivatives])


def evaluate_numpy(
    s: np.ndarray, t: np.ndarray, derivative: tuple[int, int] = (0, 0)
) -> np.ndarray:
    """Basis weights ``(..., 12)`` at local parameters ``(s, t)`` (reference implementation)."""
    return monomials_numpy(s, t) @ (derivative_matrix(*derivative) @ _BASE)


def monomials_numpy(s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(..., 15)`` values of the :data:`MONOMIALS` ``s^p t^q`` at ``(s, t)``."""
    s, t = np.asarray(s, dtype=float), np.asarray(t, dtype=float)
    return np.stack([s**p * t**q for p, q in MONOMIALS], axis=-1)
