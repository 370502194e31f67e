"""Silhouettes of triangle meshes: soft (SoftRas, differentiable) and hard (binary) rasterizers.

Soft silhouette (Liu et al., *Soft Rasterizer*, ICCV 2019).  Face ``j`` covers the pixel centre
``p`` softly with

    D_j(p) = sigmoid(x_j(p)),   x_j(p) = δ_j(p) d_j(p)² / σ,

where ``d_j(p)`` is the distance in pixels from ``p`` to the boundary of the projected triangle
and ``δ_j = +1`` inside it, ``-1`` outside (``x`` is continuous, even C¹, across the boundary).
Faces are combined as a union, which needs no depth order:

    S(p) = 1 - P(p),   P(p) = Π_j (1 - D_j(p)) = Π_j sigmoid(-x_j(p)),

``P`` being the probability that no face covers ``p``.  The gradient is formed as
``∂S/∂x_j = P D_j`` rather than SoftRas's ``(1 - S) D_j / (1 - D_j)``, which is 0/0 deep inside a
face where ``1 - D_j`` underflows.  The culled kernels multiply ``P`` in float64 (one ``exp`` per
pair); ``P`` underflows to 0 only beyond ``-log P > 745``, where ``P D_j`` is 0 in float64 anyway.

Culling (:func:`soft_silhouettes`).  Outside a face, ``D_j ≤ ε`` once ``d ≥ r`` with
``r = √(σ ln(1/ε - 1))``.  Each face is visited only over its pixel bounding box grown by ``r``,
and pairs outside the face farther than ``r`` are dropped, so the cost grows with the pixels each
face touches, not pixels × faces.  A dropped pair would multiply ``P`` by ``1 - D ≥ 1 - ε``, so
``S`` is too small by at most ``P m ε`` where ``m`` counts the faces within a few ``r`` of the
pixel (``D`` decays like ``exp(-d²/σ)`` beyond); forward and backward drop exactly the same pairs,
so the gradient is the exact gradient of the culled image.  :func:`dense_soft_silhouettes` is the
unculled reference (pure torch, autograd gradients, written as ``S = 1 - exp(-Σ_j
softplus(x_j))``, the same formula since ``1 - sigmoid(x) = exp(-softplus(x))``).

Units and defaults.  Coordinates are pixels (conventions of :mod:`fitting.cameras`: integer
coordinates are pixel centres, ``x`` = column, ``y`` = row), so ``σ`` is in pixels².  The default
``σ = 1 px²`` equals SoftRas's default ``1e-4`` (in NDC units, where the image spans ``[-1, 1]``)
for a 200-pixel-wide image; ``D`` falls from 0.5 on an edge to ``ε = 1e-4`` at ``r = 3.03 px``.
Scale ``σ`` with the image (SoftRas's ``1e-4`` at width ``W`` is ``σ = 1e-4 (W/2)²``).

Back faces.  ``backface="keep"`` (default) uses every face, as SoftRas does.  ``S`` is then
continuous in the vertices, and on a closed surface every pixel inside the silhouette lies in a
front and a back face, so interior edges cost little: ``S ≥ 1 - 1/16`` there (interior mean
0.98 on the benchmark spheres).  At the contour the front and the back face both cover a pixel
partly, so the level set ``S = 1/2`` lies ``0.94 √σ`` px outside the contour (where
``1 - (1 - D)² = 1/2``); anneal ``σ`` for accuracy.  ``"cull"`` keeps only faces clockwise in
the image (``x`` right, ``y`` down), i.e. faces counter-clockwise seen from outside that face
the camera (loopdiff's and trimesh's orientation).  The union of those is the silhouette of a
closed surface, at half the cost, but with two defects inherent to SoftRas without back faces:
``S`` jumps where a face flips at the contour (it enters as a sliver with ``D ≈ 1/2`` along the
silhouette boundary; up to 0.25 between camera poses 0.05° apart in the tests), and inside the
silhouette ``S`` dips to ``3/4`` on every edge shared by two front faces (interior mean 0.84 to
0.91 for 1k to 20k triangles at 256² and ``σ`` = 0.1 to 1 px²).

Implementation: the culled kernels are numba (``parallel=True``, ``cache=True``) with a
hand-written backward in a :class:`torch.autograd.Function`; they run in float64 whatever the
input dtype (the output follows the input dtype) and use ``torch.get_num_threads()`` threads.
Every pixel sums its faces in face order and every face sums its pixels in raster order, each in
one thread, so the kernels are bitwise reproducible for any thread count.  CPU tensors only.  The
first call compiles the kernels (about 10 s) into ``__pycache__``; later processes load them.
With numba's ``workqueue`` threading layer, do not render from several Python threads at once.

Examples:
    >>> import trimesh
    >>> from fitting.cameras import camera_ring
    >>> ico = trimesh.creation.icosphere(subdivisions=2)
    >>> v = torch.tensor(ico.vertices, requires_grad=True)
    >>> f = torch.tensor(ico.faces)
    >>> cams = camera_ring(2, radius=4.0, image_size=(48, 64))
    >>> sil = soft_silhouettes(v, f, cams)
    >>> tuple(sil.shape), bool((sil >= 0).all() and (sil <= 1).all())
    ((2, 48, 64), True)
    >>> sil.sum().backward()
    >>> tuple(v.grad.shape)
    (162, 3)
"""

from __future__ import annotations

import math
from typing import Literal

import numba
import numpy as np
import torch
from kornia.geometry.camera import PinholeCamera
from numba import njit, prange
from torch import nn
from torch.utils.checkpoint import checkpoint

from .cameras import camera_image_size, check_depths, project

__all__ = [
    "Backface",
    "SoftSilhouetteRenderer",
    "cull_radius",
    "dense_soft_silhouettes",
    "hard_silhouettes",
    "iou",
    "soft_silhouettes",
]

Backface = Literal["cull", "keep", "contour"]

#: Rows per forward task: small enough to balance threads, large enough that the per-task loop
#: over all faces (to find those that overlap the band) stays negligible.
_BAND = 16
#: Faces per backward task (each face's gradient is summed by one thread).
_FACES_PER_TASK = 64


def cull_radius(sigma: float, eps: float) -> float:
    """Distance ``r = √(σ ln(1/ε - 1))`` in pixels beyond which a face's coverage is ``≤ ε``."""
    if not sigma > 0:
        raise ValueError(f"sigma must be positive (pixels²), got {sigma}")
    if not 0 < eps < 0.5:
        raise ValueError(f"eps must lie in (0, 0.5), got {eps}")
    return math.sqrt(sigma * math.log(1.0 / eps - 1.0))


# --------------------------------------------------------------------------------------------
# input checks and projection (shared by all rasterizers)
# --------------------------------------------------------------------------------------------


def _check_faces(faces: torch.Tensor | np.ndarray, n_vertices: int) -> torch.Tensor:
    f = torch.as_tensor(faces)
    if f.dim() != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {tuple(f.shape)}")
    if f.is_floating_point() or f.dtype == torch.bool:
        raise ValueError(f"faces must be an integer tensor, got {f.dtype}")
    f = f.to(torch.int64)
    if len(f) and (int(f.min()) < 0 or int(f.max()) >= n_vertices):
        raise ValueError(
            f"faces index vertices 0..{n_vertices - 1}, got indices in "
            f"[{int(f.min())}, {int(f.max())}]"
        )
    return f


def _projected_triangles(
    vertices: torch.Tensor, faces: torch.Tensor | np.ndarray, cameras: PinholeCamera
) -> tuple[torch.Tensor, torch.Tensor, tuple[int, int]]:
    """Checked inputs → ``(xy (N, V, 2), faces (F, 3) int64, (H, W))``, differentiable in xy."""
    if not isinstance(vertices, torch.Tensor) or not vertices.is_floating_point():
        raise ValueError(
            "vertices must be a floating-point torch tensor of shape (V, 3) or (N, V, 3)"
        )
    if vertices.dim() not in (2, 3) or vertices.shape[-1] != 3:
        raise ValueError(
            f"vertices must have shape (V, 3) or (N, V, 3), got {tuple(vertices.shape)}"
        )
    size = camera_image_size(cameras)
    f = _check_faces(faces, vertices.shape[-2]).to(vertices.device)
    xy, depth = project(cameras, vertices)
    check_depths(depth)
    return xy, f, size


def _front_facing(tri: torch.Tensor) -> torch.Tensor:
    """``(N, F)`` bool: projected triangle ``(N, F, 3, 2)`` is clockwise in the image.

    With ``y`` pointing down, a face counter-clockwise seen from outside that faces the camera
    projects clockwise: twice its signed area ``(b - a) × (c - a)`` is negative.
    """
    e1 = tri[:, :, 1] - tri[:, :, 0]
    e2 = tri[:, :, 2] - tri[:, :, 0]
    return e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0] < 0


def _cull(backface: Backface) -> bool:
    if backface not in ("cull", "keep", "contour"):
        raise ValueError(f"backface must be 'cull', 'keep' or 'contour', got {backface!r}")
    return backface != "keep"


def _edge_twins(faces: np.ndarray) -> np.ndarray:
    """``(F, 3)``: the face across edge ``k`` of face ``f`` (edge 0 is ``ab``, 1 ``bc``, 2
    ``ca``), or -1 on a boundary or non-manifold edge."""
    f = np.asarray(faces, dtype=np.int64)
    a = f.reshape(-1)
    b = np.roll(f, -1, axis=1).reshape(-1)
    n = int(f.max()) + 1 if f.size else 1
    key = a * n + b
    rev = b * n + a
    order = np.argsort(key, kind="stable")
    sk = key[order]
    lo, hi = np.searchsorted(sk, rev, "left"), np.searchsorted(sk, rev, "right")
    once = np.searchsorted(sk, key, "right") - np.searchsorted(sk, key, "left") == 1
    # Manifold edges only: the reversed half-edge exists exactly once, and this one is unique.
    ok = (hi - lo == 1) & once
    twin = np.where(ok, order[np.minimum(lo, len(sk) - 1)] // 3, -1)
    return twin.reshape(-1, 3)


def _opened_edges(tri: np.ndarray, faces: np.ndarray, contour: bool) -> np.ndarray:
    """``(N, F, 3)`` float flags: the edges that bound each face for inside distances.

    SoftRas: all three.  ``contour``: the silhouette edges only — those whose neighbouring
    face is back-facing in that view, or missing — so that a pixel inside the silhouette is
    covered fully unless it is near the silhouette's own contour (no dips along edges between
    two front faces, and the ``S = 1/2`` line on the contour itself).
    """
    n_views, n_faces = tri.shape[0], tri.shape[1]
    if not contour:
        return np.ones((n_views, n_faces, 3))
    area2 = (tri[:, :, 2] - tri[:, :, 0]) * (tri[:, :, 5] - tri[:, :, 1]) - (
        tri[:, :, 3] - tri[:, :, 1]
    ) * (tri[:, :, 4] - tri[:, :, 0])
    front = area2 < 0.0
    twin = _edge_twins(faces)
    across = np.where(twin >= 0, twin, 0)
    other_front = front[:, across] & (twin >= 0)[None]
    return np.ascontiguousarray((~other_front).astype(np.float64))


# --------------------------------------------------------------------------------------------
# numba kernels (float64; trust their inputs)
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def _uncovered(x):
    """``1 - sigmoid(x) = sigmoid(-x)`` without overflow."""
    if x >= 0.0:
        e = math.exp(-x)
        return e / (1.0 + e)
    return 1.0 / (1.0 + math.exp(x))


@njit(cache=True)
def _sigmoid(x):
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


@njit(cache=True)
def _bbox(tri, n, f, r, height, width):
    """Pixel rows ``i0..i1`` and columns ``j0..j1`` of face ``f``'s bounding box grown by ``r``."""
    xmin = min(tri[n, f, 0], tri[n, f, 2], tri[n, f, 4]) - r
    xmax = max(tri[n, f, 0], tri[n, f, 2], tri[n, f, 4]) + r
    ymin = min(tri[n, f, 1], tri[n, f, 3], tri[n, f, 5]) - r
    ymax = max(tri[n, f, 1], tri[n, f, 3], tri[n, f, 5]) + r
    # Clamp in floating point first: far-off (near-plane) vertices must not overflow int64.
    i0 = math.ceil(min(max(ymin, 0.0), float(height)))
    i1 = math.floor(max(min(ymax, height - 1.0), -1.0))
    j0 = math.ceil(min(max(xmin, 0.0), float(width)))
    j1 = math.floor(max(min(xmax, width - 1.0), -1.0))
    return i0, i1, j0, j1


@njit(cache=True)
def _inv_length2(ax, ay, bx, by):
    l2 = (bx - ax) ** 2 + (by - ay) ** 2
    return 1.0 / l2 if l2 > 0.0 else 0.0


@njit(cache=True)
def _face(tri, n, f, cull):
    """Face ``f`` of view ``n``: ``(used, (ax, ay, bx, by, cx, cy, il0, il1, il2, sgn))`` with
    the inverse squared edge lengths and the sign of twice the area ``(b - a) × (c - a)``.

    With ``cull``, only faces clockwise in the image (negative area) are used: with ``y`` down,
    a face counter-clockwise seen from outside that faces the camera projects clockwise.
    """
    ax, ay, bx, by, cx, cy = tri[n, f, 0:6]
    area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    il0 = _inv_length2(ax, ay, bx, by)
    il1 = _inv_length2(bx, by, cx, cy)
    il2 = _inv_length2(cx, cy, ax, ay)
    sgn = 1.0 if area2 >= 0.0 else -1.0
    return (not cull or area2 < 0.0), (ax, ay, bx, by, cx, cy, il0, il1, il2, sgn)


@njit(cache=True)
def _row(py, j0, m, face, opened, edges_only, r2, full, xs, es, ts, qxs, qys):
    """The pairs of pixel centres ``(j0 + k, py)``, ``k < m``, with one face (see :func:`_face`).

    ``xs[k] = ±d²`` (``+`` inside) with ``d`` the distance to the face's boundary, or NaN where
    the pair is dropped (outside, farther than ``r``: coverage ``≤ ε``).  With ``full``, also the
    nearest point ``q = s + t (e - s)``: its edge ``es[k]`` (0: ab, 1: bc, 2: ca; the first on
    ties), ``ts[k] = t`` and ``p - q``.  The loop has no branches, so it vectorizes; forward and
    backward both call it, so they keep the same pairs with the same ``x``.
    """
    ax, ay, bx, by, cx, cy, il0, il1, il2, sgn = face
    o0, o1, o2 = opened[0] > 0.0, opened[1] > 0.0, opened[2] > 0.0
    e0x, e0y = bx - ax, by - ay
    e1x, e1y = cx - bx, cy - by
    e2x, e2y = ax - cx, ay - cy
    w0y, w1y, w2y = py - ay, py - by, py - cy
    for k in range(m):
        px = float(j0 + k)
        w0x, w1x, w2x = px - ax, px - bx, px - cx
        # Edge functions e × w, signed to be >= 0 on the inner side of every edge.
        inside = (
            (sgn * (e0x * w0y - e0y * w0x) >= 0.0)
            & (sgn * (e1x * w1y - e1y * w1x) >= 0.0)
            & (sgn * (e2x * w2y - e2y * w2x) >= 0.0)
        )
        t0 = min(max((w0x * e0x + w0y * e0y) * il0, 0.0), 1.0)
        t1 = min(max((w1x * e1x + w1y * e1y) * il1, 0.0), 1.0)
        t2 = min(max((w2x * e2x + w2y * e2y) * il2, 0.0), 1.0)
        q0x, q0y = w0x - t0 * e0x, w0y - t0 * e0y
        q1x, q1y = w1x - t1 * e1x, w1y - t1 * e1y
        q2x, q2y = w2x - t2 * e2x, w2y - t2 * e2y
        # Inside, only the edges in ``opened`` bound the face (all three for SoftRas; for
        # backface="contour" the silhouette edges only); outside, the triangle's distance.
        # With ``edges_only`` every pixel gets minus its squared distance to the ``opened``
        # edges (its side of the silhouette is decided by the caller).
        inner = inside and not edges_only
        d0 = q0x * q0x + q0y * q0y if (o0 or not (inside or edges_only)) else np.inf
        d1 = q1x * q1x + q1y * q1y if (o1 or not (inside or edges_only)) else np.inf
        d2 = q2x * q2x + q2y * q2y if (o2 or not (inside or edges_only)) else np.inf
        d = min(d0, min(d1, d2))
        x = d if inner else -d
        xs[k] = x if (inner | (d < r2)) else np.nan
        if full:  # loop-invariant: the compiler makes two loops
            pick0 = (d0 <= d1) & (d0 <= d2)
            pick1 = (d1 <= d2) & ~pick0
            es[k] = 0 if pick0 else (1 if pick1 else 2)
            ts[k] = t0 if pick0 else (t1 if pick1 else t2)
            qxs[k] = q0x if pick0 else (q1x if pick1 else q2x)
            qys[k] = q0y if pick0 else (q1y if pick1 else q2y)


@njit(cache=True, parallel=True)
def _coverage_forward(
    tri, opened, cull, maxagg, height, width, inv_sigma, r2, out, ties
):  # pragma: no cover
    """``out[n, i, j] *= Π_f (1 - D_f)`` over the culled pairs (``out`` starts at 1); with
    ``maxagg``, ``out[n, i, j] = max_f x_f`` instead (``out`` starts at ``-inf``) and ``ties``
    counts the faces that attain it (faces sharing the nearest contour vertex tie exactly).

    ``tri`` ``(N, F, 6)`` holds ``ax, ay, bx, by, cx, cy``.  One task per (view, band of rows):
    each pixel is written by one task, which multiplies its faces in face order.  Each row of a
    face's box is done in two passes: the geometry (vectorized), then one ``exp`` per kept pair.
    """
    n_views, n_faces = tri.shape[0], tri.shape[1]
    r = math.sqrt(r2)
    n_bands = (height + _BAND - 1) // _BAND
    for task in prange(n_views * n_bands):
        n = task // n_bands
        r0 = (task % n_bands) * _BAND
        r1 = min(height, r0 + _BAND) - 1
        xs = np.empty(width)
        no_edges, no_floats = np.empty(0, dtype=np.int64), np.empty(0)
        for f in range(n_faces):
            i0, i1, j0, j1 = _bbox(tri, n, f, r, height, width)
            i0 = max(i0, r0)
            i1 = min(i1, r1)
            if i0 > i1 or j0 > j1:
                continue
            used, face = _face(tri, n, f, cull)
            if not used:
                continue
            m = j1 - j0 + 1
            for i in range(i0, i1 + 1):
                _row(
                    float(i),
                    j0,
                    m,
                    face,
                    opened[n, f],
                    maxagg,
                    r2,
                    False,
                    xs,
                    no_edges,
                    no_floats,
                    no_floats,
                    no_floats,
                )
                for k in range(m):
                    x = xs[k]
                    if x == x:  # kept
                        if maxagg:
                            if x > out[n, i, j0 + k]:
                                out[n, i, j0 + k] = x
                                ties[n, i, j0 + k] = 1.0
                            elif x == out[n, i, j0 + k]:
                                ties[n, i, j0 + k] += 1.0
                        else:
                            out[n, i, j0 + k] *= _uncovered(x * inv_sigma)


@njit(cache=True, parallel=True)
def _coverage_backward(
    tri, opened, cull, maxagg, xmax, ties, cover, grad, inv_sigma, r2, gtri
):  # pragma: no cover
    """``gtri[n, f] = -Σ_p grad[n, p] D_f(p) ∂x_f(p)/∂tri[n, f]`` over the same pairs.

    With ``grad = (∂L/∂P) P`` this is ``∂L/∂tri``, since ``∂P/∂x_f = -P D_f``.  Further
    ``∂x/∂d² = ±1/σ`` and, at the closest point ``q = s + t (e - s)`` of the nearest edge ``se``
    (envelope theorem: ``t`` is optimal or clamped), ``∂d²/∂s = -2 (p - q)(1 - t)`` and
    ``∂d²/∂e = -2 (p - q) t``.  One task per (view, run of faces); each face sums its pixels in
    raster order.
    """
    n_views, n_faces = tri.shape[0], tri.shape[1]
    height, width = grad.shape[1], grad.shape[2]
    r = math.sqrt(r2)
    n_chunks = (n_faces + _FACES_PER_TASK - 1) // _FACES_PER_TASK
    for task in prange(n_views * n_chunks):
        n = task // n_chunks
        xs, ts, qxs, qys = np.empty(width), np.empty(width), np.empty(width), np.empty(width)
        es = np.empty(width, dtype=np.int64)
        first = (task % n_chunks) * _FACES_PER_TASK
        for f in range(first, min(n_faces, first + _FACES_PER_TASK)):
            used, face = _face(tri, n, f, cull)
            if not used:
                continue
            i0, i1, j0, j1 = _bbox(tri, n, f, r, height, width)
            m = max(j1 - j0 + 1, 0)
            g0 = g1 = g2 = g3 = g4 = g5 = 0.0
            for i in range(i0, i1 + 1):
                _row(float(i), j0, m, face, opened[n, f], maxagg, r2, True, xs, es, ts, qxs, qys)
                for k in range(m):
                    w = grad[n, i, j0 + k]
                    x = xs[k]
                    if w == 0.0 or x != x or x == np.inf:  # dropped, or no bounding edge
                        continue
                    s = inv_sigma if x >= 0.0 else -inv_sigma  # ±0 has q = p: no contribution
                    if maxagg:
                        # S = sigmoid(max_f x_f / σ): only the winning face(s) move it; w is
                        # ∂L/∂S · S (1 - S) here.
                        if x != xmax[n, i, j0 + k]:
                            continue
                        # The covered side has +d²: the sign comes from the hard coverage.
                        s = inv_sigma if cover[n, i, j0 + k] else -inv_sigma
                        c = -2.0 * w * s / ties[n, i, j0 + k]  # tied edges share the step
                    else:
                        c = 2.0 * w * _sigmoid(x * inv_sigma) * s  # -2 ∂L/∂(d²)
                    start, end = c * (1.0 - ts[k]), c * ts[k]
                    # Edge 0 is (a, b), 1 is (b, c), 2 is (c, a); 0/1 factors keep sums exact.
                    e = es[k]
                    f0 = 1.0 if e == 0 else 0.0
                    f1 = 1.0 if e == 1 else 0.0
                    f2 = 1.0 if e == 2 else 0.0
                    ca = start * f0 + end * f2
                    cb = end * f0 + start * f1
                    cc = end * f1 + start * f2
                    g0 += ca * qxs[k]
                    g1 += ca * qys[k]
                    g2 += cb * qxs[k]
                    g3 += cb * qys[k]
                    g4 += cc * qxs[k]
                    g5 += cc * qys[k]
            gtri[n, f, 0] = g0
            gtri[n, f, 1] = g1
            gtri[n, f, 2] = g2
            gtri[n, f, 3] = g3
            gtri[n, f, 4] = g4
            gtri[n, f, 5] = g5


@njit(cache=True, parallel=True)
def _scatter_to_vertices(gtri, faces, out):  # pragma: no cover
    """``out[n, v] += gtri[n, f, k]`` for ``faces[f, k] = v``; one task per view, face order."""
    for n in prange(gtri.shape[0]):
        for f in range(gtri.shape[1]):
            for k in range(3):
                v = faces[f, k]
                out[n, v, 0] += gtri[n, f, 2 * k]
                out[n, v, 1] += gtri[n, f, 2 * k + 1]


@njit(cache=True, parallel=True)
def _hard_coverage(tri, cull, out):  # pragma: no cover
    """``out[n, i, j] = True`` where a pixel centre lies in a closed, non-degenerate face."""
    n_views, n_faces = tri.shape[0], tri.shape[1]
    height, width = out.shape[1], out.shape[2]
    n_bands = (height + _BAND - 1) // _BAND
    for task in prange(n_views * n_bands):
        n = task // n_bands
        r0 = (task % n_bands) * _BAND
        r1 = min(height, r0 + _BAND) - 1
        for f in range(n_faces):
            i0, i1, j0, j1 = _bbox(tri, n, f, 0.0, height, width)
            i0 = max(i0, r0)
            i1 = min(i1, r1)
            used, face = _face(tri, n, f, cull)
            ax, ay, bx, by, cx, cy, _, _, _, sgn = face
            if not used or i0 > i1 or (bx - ax) * (cy - ay) == (by - ay) * (cx - ax):
                continue  # degenerate faces cover nothing
            for i in range(i0, i1 + 1):
                py = float(i)
                for j in range(j0, j1 + 1):
                    px = float(j)
                    if (
                        sgn * ((bx - ax) * (py - ay) - (by - ay) * (px - ax)) >= 0.0
                        and sgn * ((cx - bx) * (py - by) - (cy - by) * (px - bx)) >= 0.0
                        and sgn * ((ax - cx) * (py - cy) - (ay - cy) * (px - cx)) >= 0.0
                    ):
                        out[n, i, j] = True


def _set_threads() -> None:
    # numba's thread count is thread-local; follow torch's so one knob controls both.
    most = int(getattr(numba.config, "NUMBA_NUM_THREADS", 1))
    numba.set_num_threads(max(1, min(torch.get_num_threads(), most)))


class _SoftSilhouette(torch.autograd.Function):
    """``S (N, H, W) = 1 - Π_f (1 - D_f)`` of projected vertices ``xy (N, V, 2)``, culled.

    The glue is NumPy, not torch: a torch op on a whole image would start torch's OpenMP team,
    whose threads keep spinning while the numba kernel runs and slow it on a busy machine.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx,
        xy: torch.Tensor,
        faces: torch.Tensor,
        cull: bool,
        contour: bool,
        height: int,
        width: int,
        sigma: float,
        r2: float,
    ) -> torch.Tensor:
        faces_np = faces.numpy()
        tri = np.asarray(xy.detach().numpy(), dtype=np.float64)[:, faces_np]
        tri = np.ascontiguousarray(tri.reshape(xy.shape[0], len(faces_np), 6))
        uncovered = np.ones((xy.shape[0], height, width))
        _set_threads()
        opened = _opened_edges(tri, faces_np, contour)
        if contour:
            # The union's own soft edge: S = sigmoid(max_f x_f / σ), the sigmoid of the signed
            # squared distance to the silhouette, instead of 1 - Π (1 - D_f), whose tails of
            # the many small faces near the contour add up and push S = 1/2 outwards.
            xmax = np.full((xy.shape[0], height, width), -np.inf)
            ties = np.zeros((xy.shape[0], height, width))
            _coverage_forward(tri, opened, cull, True, height, width, 1.0 / sigma, r2, xmax, ties)
            cover = np.zeros((xy.shape[0], height, width), dtype=np.bool_)
            _hard_coverage(tri, True, cover)
            signed = np.where(cover, -xmax, xmax)  # ± squared distance to the contour
            with np.errstate(over="ignore"):
                uncovered = 1.0 / (1.0 + np.exp(signed / sigma))  # 1 - S
            ctx.xmax, ctx.ties, ctx.cover = xmax, ties, cover
        else:
            _coverage_forward(
                tri, opened, cull, False, height, width, 1.0 / sigma, r2, uncovered, uncovered
            )
            ctx.xmax = ctx.ties = np.zeros((1, 1, 1))
            ctx.cover = np.zeros((1, 1, 1), dtype=np.bool_)
        ctx.contour = contour
        ctx.faces = np.ascontiguousarray(faces_np)
        ctx.opened = opened
        ctx.tri = tri
        ctx.uncovered = uncovered
        ctx.consts = (xy.shape[1], cull, sigma, r2)
        dtype = torch.empty((), dtype=xy.dtype).numpy().dtype
        return torch.from_numpy((1.0 - uncovered).astype(dtype))

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        n_vertices, cull, sigma, r2 = ctx.consts
        # ∂L/∂P = -∂L/∂S; the kernel takes (∂L/∂P) P.
        g = np.asarray(grad.detach().numpy(), dtype=np.float64)
        # SoftRas: the kernel takes (∂L/∂P) P; max aggregation: ∂L/∂S · S (1 - S).
        g = g * (1.0 - ctx.uncovered) * ctx.uncovered if ctx.contour else g * -ctx.uncovered
        gtri = np.zeros(ctx.tri.shape)
        _set_threads()
        _coverage_backward(
            ctx.tri,
            ctx.opened,
            cull,
            ctx.contour,
            ctx.xmax,
            ctx.ties,
            ctx.cover,
            g,
            1.0 / sigma,
            r2,
            gtri,
        )
        gxy = np.zeros((g.shape[0], n_vertices, 2))
        _scatter_to_vertices(gtri, ctx.faces, gxy)
        dtype = torch.empty((), dtype=grad.dtype).numpy().dtype
        return torch.from_numpy(gxy.astype(dtype)), None, None, None, None, None, None, None


# --------------------------------------------------------------------------------------------
# public rasterizers
# --------------------------------------------------------------------------------------------


def soft_silhouettes(
    vertices: torch.Tensor,
    faces: torch.Tensor | np.ndarray,
    cameras: PinholeCamera,
    *,
    sigma: float = 1.0,
    eps: float = 1e-4,
    backface: Backface = "keep",
) -> torch.Tensor:
    """SoftRas silhouettes ``S = 1 - Π_j (1 - sigmoid(δ d_j²/σ))``, culled to ``ε``.

    Args:
        vertices: ``(V, 3)`` world points seen by every view, or ``(N, V, 3)`` one mesh per view;
            float32 or float64, CPU; e.g. ``LoopSurface(faces).tessellate(x, level)[0]``.
        faces: ``(F, 3)`` integer vertex indices (counter-clockwise seen from outside, which
            matters for ``backface="cull"`` only).
        cameras: ``N`` views sharing one ``(H, W)`` image size.
        sigma: softness ``σ`` in pixels² (see the module docstring; ``1`` = SoftRas's default at
            200 px).
        eps: coverage below which a face-pixel pair is dropped (error bound, module docstring).
        backface: ``"keep"`` uses every face (continuous; the default), ``"cull"`` front faces
            only (half the cost; see the module docstring for its defects), ``"contour"`` front
            faces whose inside is bounded by the silhouette edges only (closed, consistently
            oriented meshes: ``S = 1`` inside except within the softness band of the contour,
            ``S = 1/2`` on the contour; the choice of edges, like culling, has no gradient).

    Returns:
        ``(N, H, W)`` in ``[0, 1]``, the dtype of ``vertices``, differentiable in ``vertices``
        (hand-written backward).

    Raises:
        ValueError: bad shapes or parameters, cameras of different sizes, or a vertex not in
            front of a camera (the message names the camera).
    """
    r = cull_radius(sigma, eps)
    xy, f, (height, width) = _projected_triangles(vertices, faces, cameras)
    if xy.device.type != "cpu":
        raise ValueError(
            f"soft_silhouettes runs on CPU tensors (numba kernels), got {xy.device}; "
            "dense_soft_silhouettes runs on any device"
        )
    cull = _cull(backface)
    contour = backface == "contour"
    return _SoftSilhouette.apply(xy, f, cull, contour, height, width, float(sigma), r * r)


def _dense_chunk(
    tri: torch.Tensor, active: torch.Tensor, pix: torch.Tensor, sigma: float
) -> torch.Tensor:
    """``A (N, C)`` for pixel centres ``pix (C, 2)``: every face, pure torch, autograd."""
    p = pix[None, :, None, :]  # (1, C, 1, 2)
    a = tri[:, None, :, 0]  # (N, 1, F, 2)
    b = tri[:, None, :, 1]
    c = tri[:, None, :, 2]
    d2s, crosses = [], []
    for s, e in ((a, b), (b, c), (c, a)):
        edge = e - s
        w = p - s
        length2 = (edge * edge).sum(-1)
        t = ((w * edge).sum(-1) / length2.clamp_min(torch.finfo(tri.dtype).tiny)).clamp(0, 1)
        q = w - t[..., None] * edge
        d2s.append((q * q).sum(-1))
        crosses.append(edge[..., 0] * w[..., 1] - edge[..., 1] * w[..., 0])
    d2 = torch.stack(d2s).min(0).values
    e1, e2 = b - a, c - a
    area2 = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
    sgn = torch.where(area2 >= 0, 1.0, -1.0).to(tri.dtype)  # inside: all edge functions >= 0
    inside = (torch.stack(crosses) * sgn >= 0).all(0)
    x = torch.where(inside, d2, -d2) / sigma
    terms = torch.nn.functional.softplus(x, threshold=50.0)
    return torch.where(active[:, None, :], terms, torch.zeros_like(terms)).sum(-1)


def dense_soft_silhouettes(
    vertices: torch.Tensor,
    faces: torch.Tensor | np.ndarray,
    cameras: PinholeCamera,
    *,
    sigma: float = 1.0,
    backface: Backface = "keep",
    chunk_pairs: int = 1 << 22,
) -> torch.Tensor:
    """Reference for :func:`soft_silhouettes`: every face at every pixel, no culling.

    Pure torch with autograd gradients (an oracle independent of the hand-written backward), on
    any device.  Pixels are processed in chunks of about ``chunk_pairs`` (pixel, face) pairs per
    view, each under activation checkpointing, so memory stays bounded during backward too.
    Cost is pixels × faces: use it for small cases.

    Returns:
        ``(N, H, W)`` in ``[0, 1]``, the dtype and device of ``vertices``.
    """
    if not sigma > 0:
        raise ValueError(f"sigma must be positive (pixels²), got {sigma}")
    xy, f, (height, width) = _projected_triangles(vertices, faces, cameras)
    tri = xy[:, f]  # (N, F, 3, 2)
    active = (
        _front_facing(tri.detach())
        if _cull(backface)
        else torch.ones_like(tri[..., 0, 0], dtype=torch.bool)
    )
    rows, cols = torch.meshgrid(
        torch.arange(height, dtype=xy.dtype, device=xy.device),
        torch.arange(width, dtype=xy.dtype, device=xy.device),
        indexing="ij",
    )
    pix = torch.stack([cols.reshape(-1), rows.reshape(-1)], dim=1)  # (x, y) = (col, row)
    step = max(1, chunk_pairs // max(1, f.shape[0]))
    parts = []
    for start in range(0, len(pix), step):
        chunk = pix[start : start + step]
        if tri.requires_grad:
            parts.append(checkpoint(_dense_chunk, tri, active, chunk, sigma, use_reentrant=False))
        else:
            parts.append(_dense_chunk(tri, active, chunk, sigma))
    A = torch.cat(parts, dim=1).reshape(-1, height, width)
    return -torch.expm1(-A)


def hard_silhouettes(
    vertices: torch.Tensor | np.ndarray,
    faces: torch.Tensor | np.ndarray,
    cameras: PinholeCamera,
    *,
    backface: Backface = "keep",
) -> torch.Tensor:
    """Binary silhouettes: which pixel centres lie in (or on the edge of) a projected face.

    Exact point-in-triangle tests (closed triangles: centres on an edge count) at the pixel
    centres, no anti-aliasing, in float64 over each face's pixel bounding box (a numba kernel
    with the soft rasterizer's edge functions, so with the same ``backface`` the soft image is
    ``≥ 1/2`` wherever this one is True).  The default ``backface="keep"`` tests every face:
    for a closed mesh the result equals the union of front faces, and it does not depend on the
    orientation.  Degenerate (zero-area) faces cover nothing.

    Args:
        vertices: ``(V, 3)`` or ``(N, V, 3)`` world points (no gradient is kept).
        faces: ``(F, 3)`` integer indices.
        cameras: ``N`` views sharing one ``(H, W)``.

    Returns:
        ``(N, H, W)`` bool tensor on the CPU.
    """
    v = torch.as_tensor(vertices).detach().to("cpu", torch.float64)
    xy, f, (height, width) = _projected_triangles(v, torch.as_tensor(faces).cpu(), cameras)
    cull = _cull(backface)
    tri = np.ascontiguousarray(xy[:, f].reshape(len(xy), len(f), 6).numpy())
    out = np.zeros((len(xy), height, width), dtype=np.bool_)
    _set_threads()
    _hard_coverage(tri, cull, out)
    return torch.from_numpy(out)


def iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Intersection over union per view of ``(N, H, W)`` masks.

    Bool masks give the usual IoU; values in ``[0, 1]`` give the soft IoU
    ``Σ ab / Σ (a + b - ab)`` (differentiable).  Two empty masks have IoU 1.

    Returns:
        ``(N,)``, float (float32 for bool inputs, else the floating dtype of the inputs).
    """
    if a.shape != b.shape or a.dim() != 3:
        raise ValueError(
            f"iou needs two (N, H, W) masks of one shape, got {tuple(a.shape)} and {tuple(b.shape)}"
        )
    dtype = torch.promote_types(
        a.dtype if a.is_floating_point() else torch.float32,
        b.dtype if b.is_floating_point() else torch.float32,
    )
    a, b = a.to(dtype), b.to(dtype)
    inter = (a * b).sum((1, 2))
    union = (a + b - a * b).sum((1, 2))
    return torch.where(union > 0, inter / union.clamp_min(torch.finfo(dtype).tiny), 1.0)


class SoftSilhouetteRenderer(nn.Module):
    """:func:`soft_silhouettes` with fixed cameras and parameters (kornia's module habit).

    Examples:
        >>> from fitting.cameras import camera_ring
        >>> render = SoftSilhouetteRenderer(camera_ring(3, 4.0, image_size=(32, 32)), sigma=0.5)
        >>> v = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 0, 1]])
        >>> tuple(render(v, torch.tensor([[0, 1, 2]])).shape)
        (3, 32, 32)
    """

    def __init__(
        self,
        cameras: PinholeCamera,
        sigma: float = 1.0,
        eps: float = 1e-4,
        backface: Backface = "keep",
    ) -> None:
        super().__init__()
        cull_radius(sigma, eps)  # validate early
        self.cameras = cameras
        self.sigma = sigma
        self.eps = eps
        self.backface: Backface = backface

    def forward(self, vertices: torch.Tensor, faces: torch.Tensor | np.ndarray) -> torch.Tensor:
        """``(N, H, W)`` soft silhouettes of ``vertices (V, 3)`` / ``(N, V, 3)`` and ``faces``."""
        return soft_silhouettes(
            vertices,
            faces,
            self.cameras,
            sigma=self.sigma,
            eps=self.eps,
            backface=self.backface,
        )

    def extra_repr(self) -> str:
        return (
            f"views={self.cameras.batch_size}, sigma={self.sigma}, eps={self.eps}, "
            f"backface={self.backface!r}"
        )
