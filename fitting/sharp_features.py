"""Does the data have sharp feature lines?  The test behind ``fit_points(creases="auto")``.

A coarse control mesh has large dihedral angles wherever the shape bends quickly, so the angle
alone cannot tell a CAD part's feature lines from a smooth object's tight curves (tagging every
edge sharper than 40° helps fandisk and hurts Spot and the teapot; see the README).  The data
can: near a true feature line the points lie on two surfaces meeting at a kink, and near a tight
smooth bend on one surface with a continuous normal.

For each candidate edge (dihedral angle of the control mesh above :data:`CANDIDATE_ANGLE`) the
data points around it are written as heights ``h(a, b)`` over the plane of the edge (``a``
along it, ``b`` across it, in units of the edge length) and fitted by least squares twice: by
a quadric ``1, a, b, a², ab, b²``, and by the same quadric plus a kink ``|b − b₀|`` (``b₀`` the
best of a few offsets, as the data's feature line need not run exactly along the control
edge).  The edge is *kinked* when the kink lowers the residual RMS by more than
:data:`KINK_RATIO`: a smooth bend is a quadric to third order, a crease is not one at any
order, and noise raises both residuals alike.  The data is *sharp* when more than
:data:`SHARP_FRACTION` of the tested candidates are kinked.

Measured with the initial meshes as :func:`fitting.initial_mesh` now builds them (decimated at
a fixed scale, :mod:`fitting.decimation`), on 50k samples of meshes (no noise) and on the merged
bunny scan, at 200–5,000 control faces, and on the fit subsets of ``benchmarks/fit_meshes.py``
(100k samples).  The kinked fraction of the tested candidates was:

* 0.50–0.93 on CAD-like shapes: fandisk at 500 / 2,000 / 5,000 faces 0.66–0.72 / 0.72–0.89 /
  0.65–0.74, and a box, a cylinder and a cone at 200 and 1,000 faces.  The lowest, 0.50, is the
  cone at 1,000.
* 0.00–0.149 on smooth ones: Spot, the Stanford bunny mesh, the teapot, suzanne at 500 faces, the
  beetle, a sphere, a capsule, a torus, and the merged bunny scan.  The highest are the bunny mesh
  at 5,000 faces (0.127–0.149) and Spot at 2,000 (0.07–0.12).

With the meshes decimated in the data's units, as before, the smooth shapes reached 0.081 and the
CAD ones went down to 0.35, and the threshold was 0.15.

A fit with as many control faces as the data's own mesh has (Spot's 5,856 faces at 5,000: 0.19;
suzanne's 968 at 2,000: 0.30, and 0.20 before) sees that mesh's facets as kinks, which they are.

Gaussian noise of 3e-4 of the diagonal left fandisk at 0.63 (with the earlier initial meshes).
With 1e-3 its kinks drown (0.07 at 500 faces): such data is taken as smooth, although creases
would still pay there (README, Known limits).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from loopdiff.creases import edge_face_normals

__all__ = [
    "AUTO_CREASE_ANGLE",
    "CANDIDATE_ANGLE",
    "KINK_RATIO",
    "SHARP_FRACTION",
    "SharpFeatures",
    "kink_ratios",
    "sharp_features",
]

#: Control edges with a dihedral angle above this (degrees) are tested for a kink in the data.
CANDIDATE_ANGLE = 25.0
#: The crease angle used where the data is sharp: every control edge whose dihedral angle
#: exceeds it becomes an infinitely sharp crease (fandisk at 500 / 2,000 / 5,000 faces: RMS
#: 0.55 / 0.79 / 1.86 of the decimation's, against 1.43 / 0.87 / 1.94 smooth; 35° gave 1.71e-4
#: against 40°'s 1.66e-4 at 500 faces, 40° plus every kinked edge 2.18e-4).
AUTO_CREASE_ANGLE = 40.0
#: An edge is kinked when the kink lowers the residual RMS of the data around it by this factor.
KINK_RATIO = 3.0
#: The data is sharp when more than this fraction of the tested candidate edges are kinked
#: (about the geometric mean of the highest smooth shape's 0.149 and the lowest CAD shape's
#: 0.50 measured, module docstring; it was 0.15 for the initial meshes decimated in the data's
#: units, whose smooth fractions reached 0.081 and CAD ones went down to 0.35).
SHARP_FRACTION = 0.27
#: At least this many candidate edges must be testable for the data to be called sharp.
MIN_TESTED = 12
#: At most this many candidates (a random choice) are tested: the fraction needs no more.
MAX_TESTED = 400
#: At most this many data points (a random choice) are used: enough for 12 per face of a
#: 5,000-face mesh, and a fit on all of a million-point scan does not need more.
MAX_POINTS = 100_000
#: Points needed on either side of an edge (beyond a tenth of its length) to test it.
_MIN_SIDE = 8
#: Points used lie within this many edge lengths of the edge's midpoint along the edge: not
#: the ends, where a third face meets the edge at a corner (a cube's edge has one at each).
_ALONG = 0.3
#: Points farther than this (in edge lengths) from both faces' planes are not used.
_NEAR_PLANE = 0.25
#: Offsets ``b₀`` of the kink from the control edge tried, in edge lengths.
_OFFSETS = np.linspace(-0.3, 0.3, 13)


@dataclass(frozen=True)
class SharpFeatures:
    """The outcome of :func:`sharp_features`.

    Attributes:
        sharp: the data has sharp feature lines (kinked fraction above :data:`SHARP_FRACTION`,
            from at least :data:`MIN_TESTED` tested edges).
        candidates: control edges with a dihedral angle above :data:`CANDIDATE_ANGLE`.
        tested: candidates tested (enough data on both sides; at most :data:`MAX_TESTED`).
        kinked: tested candidates whose data has a kink.
    """

    sharp: bool
    candidates: int
    tested: int
    kinked: int

    @property
    def fraction(self) -> float:
        """Kinked fraction of the tested candidates (0 when none was tested)."""
        return self.kinked / self.tested if self.tested else 0.0

    def as_dict(self) -> dict[str, object]:
        """For the fit's metrics (JSON)."""
        return {
            "sharp": self.sharp,
            "candidates": self.candidates,
            "tested": self.tested,
            "kinked": self.kinked,
            "fraction": self.fraction,
        }


def sharp_features(
    points: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    seed: int = 0,
    tree: cKDTree | None = None,
) -> SharpFeatures:
    """Whether ``points`` show sharp feature lines along the control mesh's sharp edges.

    Args:
        points: ``(N, 3)`` data.
        vertices: ``(V, 3)`` control mesh near the data (an initial mesh), with ``faces``
            ``(F, 3)`` (manifold, consistently oriented; open meshes allowed: only interior
            edges are candidates).
        seed: chooses the tested candidates where there are more than :data:`MAX_TESTED`,
            and the points used where there are more than :data:`MAX_POINTS`.
        tree: a KD-tree of ``points`` (built here if not given, or if ``points`` are thinned).

    Returns:
        :class:`SharpFeatures`.
    """
    x = np.asarray(vertices, dtype=np.float64)
    edges, n1, n2 = _candidates(x, np.asarray(faces, dtype=np.int64))
    chosen = np.arange(len(edges))
    if len(edges) > MAX_TESTED:
        chosen = np.sort(np.random.default_rng(seed).choice(len(edges), MAX_TESTED, replace=False))
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > MAX_POINTS:
        pts = pts[np.random.default_rng(seed).choice(len(pts), MAX_POINTS, replace=False)]
        tree = None
    ratio = kink_ratios(pts, tree or cKDTree(pts), x, edges[chosen], n1[chosen], n2[chosen])
    tested = np.isfinite(ratio)
    kinked = int((ratio[tested] > KINK_RATIO).sum())
    n_tested = int(tested.sum())
    sharp = n_tested >= MIN_TESTED and kinked > SHARP_FRACTION * n_tested
    return SharpFeatures(sharp=sharp, candidates=len(edges), tested=n_tested, kinked=kinked)


def _candidates(x: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interior edges ``(K, 2)`` with a dihedral angle above :data:`CANDIDATE_ANGLE`, and the
    unit normals ``(K, 3)`` of the face on either side (zero-area faces are skipped)."""
    edges, na, nb = edge_face_normals(x, faces)
    with np.errstate(invalid="ignore"):
        keep = np.einsum("ij,ij->i", na, nb) < np.cos(np.deg2rad(CANDIDATE_ANGLE))
    return edges[keep], na[keep], nb[keep]


def kink_ratios(
    points: np.ndarray,
    tree: cKDTree,
    vertices: np.ndarray,
    edges: np.ndarray,
    normals_a: np.ndarray,
    normals_b: np.ndarray,
) -> np.ndarray:
    """``(K,)`` residual RMS of the data around each edge without / with a kink (module
    docstring); NaN where an edge has fewer than ``_MIN_SIDE`` points on a side.

    The points used lie within 0.9 edge lengths of the edge's midpoint, within 0.3 of it along
    the edge, within three quarters of a length across it and within a quarter of a length of
    either face's plane, in the frame of the edge (``t`` along it, ``n`` the
    mean of the two face normals made orthogonal to ``t``, ``s = n × t``).
    """
    out = np.full(len(edges), np.nan)
    if len(edges) == 0:
        return out
    a, b = vertices[edges[:, 0]], vertices[edges[:, 1]]
    mid, length = 0.5 * (a + b), np.linalg.norm(b - a, axis=1)
    near = tree.query_ball_point(mid, 0.9 * length, workers=-1)
    for k, idx in enumerate(near):
        if len(idx) < 2 * _MIN_SIDE or length[k] <= 0:
            continue
        t = (b[k] - a[k]) / length[k]
        n = normals_a[k] + normals_b[k]
        n = n - t * (n @ t)
        norm = np.linalg.norm(n)
        if not norm > 0:
            continue  # a fold: the two faces face opposite ways
        n = n / norm
        q = (points[idx] - mid[k]) / length[k]
        along, across, height = q @ t, q @ np.cross(n, t), q @ n
        # Only points near either face's plane: not the other side of a part thinner than
        # the neighbourhood, nor other faces of a small one.
        planar = np.minimum(np.abs(q @ normals_a[k]), np.abs(q @ normals_b[k])) < _NEAR_PLANE
        box = (np.abs(along) < _ALONG) & (np.abs(across) < 0.75) & planar
        along, across, height = along[box], across[box], height[box]
        if (across > 0.1).sum() < _MIN_SIDE or (across < -0.1).sum() < _MIN_SIDE:
            continue
        quadric = _quadric_design(along, across)
        out[k] = _residual_rms(quadric, height) / max(_kinked_rms(quadric, across, height), 1e-12)
    return out


def _quadric_design(along: np.ndarray, across: np.ndarray) -> np.ndarray:
    """``(P, 6)`` columns ``1, a, b, a², ab, b²`` of the quadric height field."""
    return np.stack(
        [np.ones_like(along), along, across, along**2, along * across, across**2], axis=1
    )


def _residual_rms(design: np.ndarray, height: np.ndarray) -> float:
    """Residual RMS of the least-squares fit of ``height`` by the columns of ``design``
    (computed, not read from ``lstsq``, which returns no residual for a rank-deficient design:
    one-sided data makes ``|b − b₀|`` a linear column)."""
    coef = np.linalg.lstsq(design, height, rcond=None)[0]
    return float(np.sqrt(np.mean((design @ coef - height) ** 2)))


def _kinked_rms(quadric: np.ndarray, across: np.ndarray, height: np.ndarray) -> float:
    """Residual RMS of the ``quadric`` columns plus ``|across − b₀|``, the best over
    ``_OFFSETS``."""
    return min(
        _residual_rms(np.concatenate([quadric, np.abs(across - b0)[:, None]], axis=1), height)
        for b0 in _OFFSETS
    )
