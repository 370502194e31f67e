"""Quadric edge-collapse decimation at a well-conditioned scale.

``fast_simplification`` (Forstmann's fast quadric mesh simplification, which trimesh's
``simplify_quadric_decimation`` also calls) does not order its collapses by a priority queue.
In up to 100 sweeps it collapses every edge whose quadric error lies below a threshold
``1e-9 · (sweep + 3) ** 7``.  That threshold is in absolute squared length units, while the
errors scale with the square of the mesh's size (the quadrics are built from unit normals). The
result therefore depends on the units the mesh happens to be in:

* In a small mesh (the Stanford bunny in metres, diagonal 0.25), almost every error is below the
  first thresholds, so the early sweeps collapse edges in mesh order rather than by error.
* In a large mesh, the errors of the last collapses are above the largest threshold (1.1e5), so
  the target is never reached.

Relative RMS distance from 20,000 samples of the original to the decimation, against the size of
the mesh's bounding-box diagonal when decimated:

==========================  ======  ======  ======  ======  ===================
mesh → faces                0.25    1       10      1000    10⁴
==========================  ======  ======  ======  ======  ===================
stanford-bunny.obj → 2,000  1.8e-3  1.6e-3  8.4e-4  7.9e-4  7.5e-4
stanford-bunny.obj → 500    5.7e-3  3.9e-3  2.6e-3  2.7e-3  missed: 1,717 faces
fandisk.obj → 5,000         8.3e-5  5.5e-5  2.1e-5  1.2e-6  9.7e-7
teapot.obj → 2,000          1.3e-3  7.1e-4  3.9e-4  3.5e-4  3.1e-4
==========================  ======  ======  ======  ======  ===================

:func:`quadric_decimation` centres and scales the mesh to a diagonal of :data:`DIAGONAL` (or
``diagonal``). If a pass misses the target, it runs further passes from where the last one
stopped, at a scale ten times smaller each time.  It then maps the result back, so the output no
longer depends on the input's units or position.

Started at a diagonal of 10⁴, the bunny's first pass to 500 faces stops at 1,717; the next, at
10³, reaches 500 (2.5e-3).
"""

from __future__ import annotations

import numpy as np

__all__ = ["DIAGONAL", "quadric_decimation"]

#: The bounding-box diagonal the mesh is scaled to for the first pass. Between 10² and 10³ the
#: quality in the table above is flat, and at 10⁴ small targets are missed.
DIAGONAL = 1000.0

#: Passes at most; each pass after a missed target runs at a scale ten times smaller.
_PASSES = 6


def quadric_decimation(
    vertices: np.ndarray, faces: np.ndarray, target: int, *, diagonal: float = DIAGONAL
) -> tuple[np.ndarray, np.ndarray]:
    """Decimate a triangle mesh to about ``target`` faces, independently of its units.

    Args:
        vertices: ``(V, 3)`` float vertex positions.
        faces: ``(F, 3)`` integer vertex indices.
        target: the face count wanted; ``fast_simplification`` may stop a face or two below.
        diagonal: the bounding-box diagonal of the first pass (> 0).

    Returns:
        ``(vertices (V', 3) float64, faces (F', 3) int64)``: the decimated mesh in the input's
        coordinates.  It is not cleaned: unreferenced vertices may remain, and its topology is
        whatever the collapses left.  Where even the last pass misses the target, ``F'`` is
        above it.
    """
    import fast_simplification

    if not diagonal > 0:
        raise ValueError(f"diagonal must be positive, got {diagonal!r}")
    verts = np.asarray(vertices, dtype=np.float64)
    tris = np.asarray(faces, dtype=np.int64)
    if len(tris) <= target or len(verts) == 0:
        return verts, tris
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    centre = 0.5 * (lo + hi)
    diag = float(np.linalg.norm(hi - lo))
    if not diag > 0:
        return verts, tris
    scale = diagonal / diag
    work = (verts - centre) * scale
    for _ in range(_PASSES):
        work, tris = fast_simplification.simplify(work, tris, target_count=target)
        tris = np.asarray(tris, dtype=np.int64)
        if len(tris) <= target + max(2, target // 100):
            break
        # The errors of the collapses still to come exceed the largest threshold: go on
        # from here at a scale ten times smaller (errors 100 times smaller).
        work = np.asarray(work, dtype=np.float64) * 0.1
        scale *= 0.1
    return np.asarray(work, dtype=np.float64) / scale + centre, tris
