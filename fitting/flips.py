"""Valence-equalizing edge flips for control meshes.

Quadric decimation ignores connectivity: where the data is flat every collapse costs nothing,
and the survivors of a planar region end up as fans around a few vertices (on the alligator at
2,000 faces, 13 vertices of valence above 12, up to 51).  Loop's limit surface maps the ``n``
60° corners of a vertex's faces onto one turn, squeezing angles there by ``6/n``; in one face
at a vertex of 52 faces the Jacobian determinant of the limit parametrization varied by a
factor of 3·10⁵, and foot-point iterations crawled (3,000 of 30,000 points unconverged after 16
rounds).  The fit suffers too: a Loop surface's curvature diverges at a vertex of valence
above 6, and the faces of a fan are slivers.

The flips here swap the diagonal of two faces ``(a, b, c)`` and ``(b, a, d)`` to ``(c, d)`` where
that lowers ``Σ (valence − ideal)²`` over the four corners (ideal 6 inside, 4 on a boundary,
valence counted in edges), as in isotropic remeshing (Botsch & Kobbelt 2004).  They are limited
to fans: one end of the edge must have more than ``ideal + 2`` edges.  They are made only where
the two faces are close to coplanar and stay so after the flip, so that the piecewise-linear
shape changes little (the refinement that follows the decimation fits the vertices to the data
again); only away from feature lines; and never where the flip would duplicate an edge, turn a
face over or leave a vertex with fewer than three edges.
"""

from __future__ import annotations

import numpy as np

__all__ = ["equalize_valence"]


def equalize_valence(
    verts: np.ndarray,
    tris: np.ndarray,
    *,
    max_angle: float = 30.0,
    excess: int = 2,
    passes: int = 20,
) -> np.ndarray:
    """Flip edges of a consistently oriented manifold triangle mesh towards regular valence.

    Args:
        verts: ``(V, 3)`` vertex positions (unchanged: flips only change connectivity).
        tris: ``(F, 3)`` int faces, consistently oriented, edge-manifold, open or closed.
        max_angle: degrees; an edge flips only if the normals of its two faces, before and
            after the flip, differ by at most this much, and the new faces' normals by at
            most this much from the old pair's mean normal.
        excess: an edge flips only if one of its ends has more than ``ideal + excess`` edges
            (and neither new end gets as many more as that end had): the flips remove fans
            without reconnecting the rest of the mesh (on the teapot at 2,000 faces, flipping
            every edge that lowered the energy cost 10 % of the fit's accuracy).
        passes: sweeps over all edges at most (each sweep flips every edge that improves).

    Returns:
        ``(F, 3)`` int64 faces with the same vertices, orientation, boundary and topology.
    """
    tris = np.array(tris, dtype=np.int64, copy=True)
    verts = np.asarray(verts, dtype=np.float64)
    cos_max = float(np.cos(np.radians(max_angle)))
    # half-edge (a, b) -> face; an edge with one half-edge lies on the boundary
    face_of: dict[tuple[int, int], int] = {}
    for f, (i, j, k) in enumerate(tris.tolist()):
        face_of[(i, j)], face_of[(j, k)], face_of[(k, i)] = f, f, f
    valence = np.zeros(len(verts), dtype=np.int64)
    boundary = np.zeros(len(verts), dtype=bool)
    for a, b in face_of:
        if a < b or (b, a) not in face_of:
            valence[a] += 1
            valence[b] += 1
        if (b, a) not in face_of:
            boundary[a] = boundary[b] = True
    ideal = np.where(boundary, 4, 6)

    def unit_normal(i: int, j: int, k: int) -> np.ndarray:
        n = np.cross(verts[j] - verts[i], verts[k] - verts[i])
        return n / max(float(np.linalg.norm(n)), 1e-300)

    def third(f: int, a: int, b: int) -> int:
        return int(next(v for v in tris[f].tolist() if v != a and v != b))

    for _ in range(passes):
        flipped = 0
        for a, b in list(face_of):
            if a > b or (a, b) not in face_of or (b, a) not in face_of:
                continue
            f1, f2 = face_of[(a, b)], face_of[(b, a)]
            c, d = third(f1, a, b), third(f2, b, a)
            if c == d or (c, d) in face_of or (d, c) in face_of:
                continue
            if valence[a] <= 3 or valence[b] <= 3:
                continue
            corners = np.array([a, b, c, d])
            now = valence[corners] - ideal[corners]
            after = now + np.array([-1, -1, 1, 1])
            if int((after**2).sum()) >= int((now**2).sum()):
                continue
            # Only towards a vertex of excess valence, and never making c or d the new worst.
            worst = max(int(now[0]), int(now[1]))
            if worst <= excess or int(after[2:].max()) >= worst:
                continue
            n1, n2 = unit_normal(a, b, c), unit_normal(b, a, d)
            m1, m2 = unit_normal(a, d, c), unit_normal(d, b, c)
            if float(n1 @ n2) < cos_max or float(m1 @ m2) < cos_max:
                continue
            # ... and the new faces lie along the old pair, not across it (on a thin closed
            # part the flipped diagonal could otherwise run through the inside).
            mean = (n1 + n2) / max(float(np.linalg.norm(n1 + n2)), 1e-300)
            if float(m1 @ mean) < cos_max or float(m2 @ mean) < cos_max:
                continue
            # Next to a feature line the flip would change which face meets it and so its
            # dihedral angle (a crease detected on the control mesh could break up): only
            # where all four neighbours across the quad's sides are smooth too.
            if any(
                float(normal @ unit_normal(*tris[face_of[(y, x)]])) < cos_max
                for normal, (x, y) in ((n1, (b, c)), (n1, (c, a)), (n2, (a, d)), (n2, (d, b)))
                if (y, x) in face_of
            ):
                continue
            # (a, b, c), (b, a, d) -> (a, d, c), (d, b, c): the quad a -> d -> b -> c keeps its
            # orientation.
            tris[f1] = (a, d, c)
            tris[f2] = (d, b, c)
            for edge in ((a, b), (b, a), (b, c), (c, a), (a, d), (d, b)):
                face_of.pop(edge, None)
            face_of[(a, d)], face_of[(d, c)], face_of[(c, a)] = f1, f1, f1
            face_of[(d, b)], face_of[(b, c)], face_of[(c, d)] = f2, f2, f2
            valence[[a, b]] -= 1
            valence[[c, d]] += 1
            flipped += 1
        if not flipped:
            break
    return tris
