"""Independent oracles: repeated subdivision plus exact limit masks.

None of this calls the evaluator.  A dyadic parameter ``(i, j) / 2^L`` of a face is a vertex of
the ``L``-times subdivided mesh; its exact limit position is Loop's limit-position mask there and
its exact normal is ``t1 × t2`` of the tangent masks (DESIGN.md §2.1).
"""

from __future__ import annotations

import numpy as np

from loopdiff import rules, subdivide
from loopdiff.topology import MeshTopology


def locate_dyadic(face: int, i: int, j: int, level: int) -> tuple[int, int]:
    """Face of the ``level``-times refined mesh and its corner (0, 1, 2) at ``(i, j) / 2^level``.

    Uses the refinement order of :mod:`loopdiff.refine` (sub-face ``j`` of face ``f`` is
    ``4 f + j``), with integer arithmetic only.
    """
    den = 1 << level
    f, a, b = face, i, j  # point = (a, b) / den in the current face
    for _ in range(level):
        half = den // 2
        if a + b <= half:
            sub, a, b = 0, 2 * a, 2 * b
        elif a >= half:
            sub, a, b = 1, 2 * a - den, 2 * b
        elif b >= half:
            sub, a, b = 2, 2 * a, 2 * b - den
        else:
            sub, a, b = 3, den - 2 * a, den - 2 * b
        f = 4 * f + sub
    corner = {(0, 0): 0, (den, 0): 1, (0, den): 2}[(a, b)]
    return f, corner


def dyadic_limit(
    vertices: np.ndarray, faces: np.ndarray, points: list[tuple[int, int, int]], level: int
) -> tuple[np.ndarray, np.ndarray]:
    """Exact limit positions and unit normals at dyadic points ``(face, i, j)`` / ``2^level``."""
    fine_v, fine_f = subdivide(np.asarray(vertices, dtype=np.float64), faces, levels=level)
    topo = MeshTopology.from_faces(fine_f, fine_v.shape[0])
    pos, nrm = [], []
    for f, i, j in points:
        ff, corner = locate_dyadic(f, i, j, level)
        vid = int(fine_f[ff, corner])
        ring = topo.one_ring(vid)
        n = ring.size
        centre, chi = rules.limit_weights(n)
        pos.append(centre * fine_v[vid] + chi * fine_v[ring].sum(0))
        tw = rules.tangent_weights(n)
        t1, t2 = tw @ fine_v[ring]
        c = np.cross(t1, t2)
        nrm.append(c / np.linalg.norm(c))
    return np.array(pos), np.array(nrm)
