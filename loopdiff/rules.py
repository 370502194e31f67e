"""Loop's subdivision rules and limit masks (closed meshes).

This is the only place where Loop's weights live; refinement, the per-valence eigenstructure and
the limit masks all read them from here.  Plain numpy, float64.

Conventions: a vertex of valence ``n`` has its one-ring ``p_0 .. p_{n-1}`` in counter-clockwise
order (seen from outside, faces oriented counter-clockwise).

References: C. Loop, *Smooth subdivision surfaces based on triangles* (1987); J. Stam,
*Evaluation of Loop subdivision surfaces* (1998), whose β this is (not Warren's 3/(8n)).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ODD_FAR",
    "ODD_NEAR",
    "beta",
    "even_weights",
    "limit_chi",
    "limit_weights",
    "tangent_weights",
]

#: Weight of the two endpoints of an interior edge in its odd (edge) vertex.
ODD_NEAR = 3.0 / 8.0
#: Weight of the two vertices opposite an interior edge in its odd vertex.
ODD_FAR = 1.0 / 8.0


def beta(n: int) -> float:
    """Loop's neighbour weight for an even vertex of valence ``n``.

    ``β(n) = (5/8 − (3/8 + cos(2π/n)/4)²) / n``; ``β(6) = 1/16``.
    """
    if n < 3:
        raise ValueError(f"Loop's rules need valence >= 3, got {n}")
    c = 3.0 / 8.0 + np.cos(2.0 * np.pi / n) / 4.0
    return float((5.0 / 8.0 - c * c) / n)


def even_weights(n: int) -> tuple[float, float]:
    """``(centre, neighbour)`` weights of the even-vertex rule: ``(1 − nβ) p + β Σ p_i``."""
    b = beta(n)
    return 1.0 - n * b, b


def limit_chi(n: int) -> float:
    """Neighbour weight of the limit-position mask, ``χ = 1 / (n + 3 / (8β))``."""
    return 1.0 / (n + 3.0 / (8.0 * beta(n)))


def limit_weights(n: int) -> tuple[float, float]:
    """``(centre, neighbour)`` weights of the limit position ``(1 − nχ) p + χ Σ p_i``."""
    chi = limit_chi(n)
    return 1.0 - n * chi, chi


def tangent_weights(n: int) -> np.ndarray:
    """Weights ``(2, n)`` of the two limit tangent masks over the ordered one-ring.

    Row 0 is ``cos(2πi/n)``, row 1 is ``sin(2πi/n)``; ``t1 × t2`` points along the outward
    normal for a counter-clockwise ring.  The centre vertex has weight 0 in both.
    """
    i = np.arange(n)
    return np.stack([np.cos(2.0 * np.pi * i / n), np.sin(2.0 * np.pi * i / n)])
