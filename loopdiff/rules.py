"""Loop's subdivision rules and limit masks: smooth, crease (incl. boundary), corner.

This is the only place where Loop's weights live; refinement, the per-valence eigenstructure and
the limit masks all read them from here.  Plain numpy, float64.

Conventions: a vertex of valence ``n`` has its one-ring ``p_0 .. p_{n-1}`` in counter-clockwise
order (seen from outside, faces oriented counter-clockwise).  A *crease* vertex (a boundary
vertex, or one with exactly two sharp edges) sees one sector of ``k`` faces between its two crease
neighbours at a time: the ring ``q_0 .. q_k`` of that sector runs counter-clockwise from one crease
neighbour ``q_0`` to the other, ``q_k`` (for a boundary vertex that is its whole one-ring).

Sharp features follow OpenSubdiv's Sdc rules for the Loop scheme (which vertex gets which rule is
decided in :mod:`loopdiff.creases`): a sharp edge's odd vertex is its midpoint, a crease vertex
moves along the crease curve only (``3/4 p + 1/8 (q_0 + q_k)``), a corner stays where it is, and a
dart (one sharp edge) uses the smooth rule.  Semi-sharp features blend a sharp and a smooth mask
with :func:`transition_weight`.

References: C. Loop, *Smooth subdivision surfaces based on triangles* (1987); J. Stam,
*Evaluation of Loop subdivision surfaces* (1998), whose β this is (not Warren's 3/(8n)).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

__all__ = [
    "CREASE_EVEN_CENTRE",
    "CREASE_EVEN_NEIGHBOUR",
    "CREASE_LIMIT_CENTRE",
    "CREASE_LIMIT_NEIGHBOUR",
    "CREASE_ODD",
    "ODD_FAR",
    "ODD_NEAR",
    "VertexRule",
    "beta",
    "crease_even_weights",
    "crease_limit_weights",
    "crease_tangent_weights",
    "even_weights",
    "limit_chi",
    "limit_weights",
    "tangent_weights",
    "transition_weight",
]

#: Weight of the two endpoints of an interior edge in its odd (edge) vertex.
ODD_NEAR = 3.0 / 8.0
#: Weight of the two vertices opposite an interior edge in its odd vertex.
ODD_FAR = 1.0 / 8.0

#: Weight of each endpoint of a sharp (or boundary) edge in its odd vertex: the midpoint.
CREASE_ODD = 1.0 / 2.0
#: Crease vertex, even rule: ``3/4 p + 1/8 (q_0 + q_k)`` -- the cubic B-spline's vertex rule.
CREASE_EVEN_CENTRE = 3.0 / 4.0
CREASE_EVEN_NEIGHBOUR = 1.0 / 8.0
#: Crease vertex, limit position: ``(q_0 + 4 p + q_k) / 6`` -- the cubic B-spline at a knot.
CREASE_LIMIT_CENTRE = 4.0 / 6.0
CREASE_LIMIT_NEIGHBOUR = 1.0 / 6.0


class VertexRule(IntEnum):
    """OpenSubdiv's vertex rules (``Sdc::Crease::Rule``), ordered from smooth to sharp.

    ``SMOOTH``: no sharp edge.  ``DART``: one sharp edge; the vertex itself is smooth.
    ``CREASE``: two sharp edges (boundary edges count as infinitely sharp).  ``CORNER``: three or
    more sharp edges, or a sharp vertex (tagged corner).
    """

    SMOOTH = 0
    DART = 1
    CREASE = 2
    CORNER = 3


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


def crease_even_weights() -> tuple[float, float]:
    """``(centre, neighbour)`` of the crease even rule ``3/4 p + 1/8 (q_0 + q_k)``."""
    return CREASE_EVEN_CENTRE, CREASE_EVEN_NEIGHBOUR


def crease_limit_weights() -> tuple[float, float]:
    """``(centre, neighbour)`` of the crease limit position ``(q_0 + 4 p + q_k) / 6``.

    The crease (or boundary) curve subdivides by itself with the cubic B-spline rules, so its
    limit is that B-spline; a corner's limit is the corner itself and a dart's is the smooth mask
    of :func:`limit_weights`.
    """
    return CREASE_LIMIT_CENTRE, CREASE_LIMIT_NEIGHBOUR


def crease_tangent_weights(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Limit tangent masks at a crease vertex, for one sector of ``k >= 1`` faces.

    The sector ring is ``q_0 .. q_k`` (``q_0``, ``q_k`` the crease neighbours, counter-clockwise
    from ``q_0``).  Row 0 is the tangent *along* the crease, ``(q_0 − q_k) / 2`` (the derivative
    of the crease B-spline, pointing from ``q_k`` to ``q_0``); row 1 points *across*, into the
    sector, up to scale.  ``along × across`` is the outward normal of the sector.

    Why these weights: a tangent mask is a left eigenvector of the local subdivision matrix of the
    vertex and its sector ring.  With OpenSubdiv's rules (plain ``3/8, 1/8`` for every smooth
    edge, also next to a crease) the interior neighbours decouple from the crease and the
    across eigenvector is ``sin(iπ/k)`` on ``q_i`` (``0 < i < k``), eigenvalue
    ``3/8 + cos(π/k)/4``; the crease neighbours get ``a = (sin θ − Σ sin iθ) / (1 + 2 cos θ)``,
    ``θ = π/k``, and the centre ``(2 cos θ − 1) a − sin θ`` (so that the mask sums to 0).
    ``k = 1`` has no interior neighbour: the across direction is the eigenvalue-1/4 mode
    ``q_0 + q_1 − 2 p``; ``k = 2`` gives ``q_1 − p``.

    For ``k >= 7`` two across modes decay more slowly than the crease itself (their eigenvalues
    exceed 1/2): OpenSubdiv's Loop rules are then not tangent-plane continuous at the crease
    vertex and the mask gives the dominant across direction only.

    Returns:
        ``(centre, ring)``: ``(2,)`` weights of the vertex itself and ``(2, k + 1)`` of
        ``q_0 .. q_k``.
    """
    if k < 1:
        raise ValueError(f"a crease sector needs at least one face, got k = {k}")
    centre = np.zeros(2)
    ring = np.zeros((2, k + 1))
    ring[0, 0], ring[0, k] = 0.5, -0.5
    if k == 1:
        ring[1] = 1.0
        centre[1] = -2.0
        return centre, ring
    theta = np.pi / k
    i = np.arange(1, k)
    ring[1, 1:k] = np.sin(i * theta)
    a = (np.sin(theta) - ring[1, 1:k].sum()) / (1.0 + 2.0 * np.cos(theta))
    ring[1, 0] = ring[1, k] = a
    centre[1] = (2.0 * np.cos(theta) - 1.0) * a - np.sin(theta)
    return centre, ring


def transition_weight(parent: np.ndarray) -> np.ndarray:
    """Weight of the sharp mask for features that become smooth in this step.

    OpenSubdiv's transition rule: an edge of sharpness ``s`` in ``(0, 1)`` gets the odd vertex
    ``s · midpoint + (1 − s) · smooth``; a vertex whose rule gets less sharp from parent to child
    blends the parent and child masks with the mean parent sharpness of the features (edges and
    the vertex itself) that turn smooth, clamped to 1.  This is that clamp, ``min(s, 1)``;
    the mean is taken by the caller.  Integer sharpness gives weights 0 or 1.
    """
    return np.minimum(np.asarray(parent, dtype=np.float64), 1.0)
