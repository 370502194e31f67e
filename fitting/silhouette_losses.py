"""Losses and image pyramids for fitting silhouettes.

- :func:`soft_iou_loss`: ``1 − Σ S T / Σ (S + T − S T)`` per view, the overlap term; its gradient
  lives where the soft silhouette ``S`` changes, i.e. within a few ``√σ`` of its contour.
- :func:`distance_loss`: ``Σ S · dist_out(T)`` (pixels of ``S`` outside the target, weighted by
  how far outside), plus ``Σ (1 − S) · dist_in(T)`` (target pixels not covered, weighted by how
  deep inside the target they are).  Unlike IoU it still pulls a contour that is far from the
  target's, with a force that grows with the distance.  The distance transforms of the target
  are fixed, so they are computed once (``scipy.ndimage.distance_transform_edt``, exact and fast
  on the CPU; kornia's is iterative and slow there).
- :func:`hull_loss`: surface points that project outside a target silhouette, by the distance
  transform at their pixels.  The image terms only see the fitted silhouette's contour, so a
  sheet of surface spanning a concavity (between two legs) projects *inside* the fitted
  silhouette, where they have no gradient; this term pushes each such point back towards the
  target from every view that sees the gap, and is zero at the truth.
- :func:`normal_consistency`: ``1 − cos`` of the angle between the normals of every two
  triangles sharing an edge of the rendered tessellation (:func:`adjacent_triangles`), a
  regularizer against creases and folds of the rendered mesh.
- :func:`mask_pyramid`: the targets at coarser resolutions (kornia ``build_pyramid``: Gaussian
  blur then a factor-2 bilinear resampling), and :func:`scale_cameras`, the cameras that see the
  same scene at that resolution, for coarse-to-fine fitting.

Pixel convention: that of :mod:`fitting.cameras` (integer coordinates are pixel centres), under
which a factor-2 reduction maps ``x`` to ``(x + 0.5) / 2 − 0.5`` — what ``build_pyramid`` (with
``align_corners=False``) does to the images and :func:`scale_cameras` to the intrinsics.
"""

from __future__ import annotations

import numpy as np
import torch
from kornia.geometry.camera import PinholeCamera

__all__ = [
    "adjacent_triangles",
    "distance_loss",
    "distance_transforms",
    "hull_loss",
    "mask_pyramid",
    "normal_consistency",
    "scale_cameras",
    "sigma_schedule",
    "soft_iou_loss",
]


def soft_iou_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over views of ``1 − soft IoU``; ``pred`` and ``target`` ``(N, H, W)`` in ``[0, 1]``."""
    inter = (pred * target).sum((1, 2))
    union = (pred + target - pred * target).sum((1, 2)).clamp_min(1e-12)
    return (1.0 - inter / union).mean()


def distance_transforms(target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(outside, inside)`` distance maps in pixels of ``(N, H, W)`` masks (thresholded at 0.5).

    ``outside`` is the distance of every pixel to the nearest target pixel (0 on the target);
    ``inside`` the distance of every target pixel to the nearest background pixel (0 outside).
    """
    from scipy.ndimage import distance_transform_edt

    m = (target.detach().cpu().numpy() >= 0.5).astype(bool)
    out = np.stack([distance_transform_edt(~v) for v in m])
    ins = np.stack([distance_transform_edt(v) for v in m])
    return (
        torch.from_numpy(out).to(target.dtype),
        torch.from_numpy(ins).to(target.dtype),
    )


def distance_loss(
    pred: torch.Tensor, outside: torch.Tensor, inside: torch.Tensor, scale: float
) -> torch.Tensor:
    """``mean(S · outside + (1 − S) · inside) / scale`` over pixels and views.

    ``scale`` (pixels) makes the term independent of the resolution: pass the image width.
    """
    return ((pred * outside + (1.0 - pred) * inside).mean()) / scale


def hull_loss(
    pixels: torch.Tensor,
    outside: torch.Tensor,
    scale: float,
    margin: float = 0.5,
    delta: float = 1.0,
) -> torch.Tensor:
    """Mean over views and points of ``ρ(max(d − margin, 0)) / scale²``: surface points that
    project clearly outside a target silhouette, by how far outside.

    ``d`` is the ``outside`` distance map (pixels to the nearest target pixel) sampled bilinearly
    at ``pixels`` ``(N, P, 2)`` (``(column, row)``, integer pixel centres; points off the image
    take the value at its border).  The mask's edge lies half a pixel beyond its outermost pixel
    centres and the true contour within another half pixel of that (the mask is quantized), so
    the true surface has ``d ≤ 1``.  Points within ``margin`` pixels cost nothing; with the
    default ½ px, true contour points cost at most ~¼ px², small against the image terms that
    place the contour, but a slight inward pull all the same — against carving concave notches
    a few pixels deep that a wider margin leaves nearly free (the trade-off, measured, is in
    :class:`fitting.silhouettes.SilhouetteWeights`).
    ``ρ`` is the
    pseudo-Huber penalty ``2 δ² (√(1 + (r/δ)²) − 1)`` (pixels²): ``r²`` within a pixel or so,
    ``2 δ r`` beyond, so that a start far outside the target does not flood Adam's gradient
    statistics with forces that grow with the distance.

    Every point of the true surface projects inside every silhouette (the object lies inside its
    visual hull), so this term vanishes at the truth and adds no bias; unlike the image terms it
    also acts on surface that projects *inside* the fitted silhouette, e.g. a sheet bridging the
    gap between two legs, whose pixels the soft silhouette saturates (no gradient there).
    """
    h, w = outside.shape[-2:]
    grid = torch.stack(
        (2.0 * pixels[..., 0] / (w - 1) - 1.0, 2.0 * pixels[..., 1] / (h - 1) - 1.0), dim=-1
    )
    d = torch.nn.functional.grid_sample(
        outside[:, None].to(pixels.dtype),
        grid[:, None],
        mode="bilinear",
        padding_mode="border",
        align_corners=True,
    )[:, 0, 0]
    r = torch.relu(d - margin) / delta
    return (2.0 * delta * delta * (torch.sqrt(1.0 + r * r) - 1.0)).mean() / (scale * scale)


def adjacent_triangles(triangles: np.ndarray) -> np.ndarray:
    """``(E, 2)`` indices of the triangle pairs that share an edge (each interior edge once).

    Args:
        triangles: ``(T, 3)`` vertex indices of a manifold triangle mesh (edges on a boundary,
            with one triangle, are left out).
    """
    tris = np.asarray(triangles, dtype=np.int64)
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(len(tris)), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    edges, owner = edges[order], owner[order]
    same = np.all(edges[1:] == edges[:-1], axis=1)
    return np.stack([owner[:-1][same], owner[1:][same]], axis=1)


def normal_consistency(
    points: torch.Tensor, triangles: torch.Tensor, pairs: torch.Tensor
) -> torch.Tensor:
    """Mean of ``1 − n_a · n_b`` over the adjacent triangle ``pairs`` (:func:`adjacent_triangles`)
    of the mesh ``(points (V, 3), triangles (T, 3))``: 0 for a plane, 2 for a pair folded flat
    onto itself.  Scale-free; differentiable in ``points``."""
    a, b, c = (points[triangles[:, k]] for k in range(3))
    n = torch.linalg.cross(b - a, c - a, dim=-1)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(points.dtype).tiny)
    return (1.0 - (n[pairs[:, 0]] * n[pairs[:, 1]]).sum(-1)).mean()


def mask_pyramid(masks: torch.Tensor, levels: int) -> list[torch.Tensor]:
    """``[masks, masks/2, masks/4, ...]`` (``levels + 1`` entries, finest first), ``(N, H', W')``
    float images in ``[0, 1]``, each a Gaussian-blurred factor-2 reduction of the previous."""
    from kornia.geometry.transform import build_pyramid

    # build_pyramid's max_level counts the input itself.
    pyr = build_pyramid(masks[:, None].to(torch.float64), levels + 1, align_corners=False)
    return [p[:, 0].clamp(0.0, 1.0) for p in pyr]


def scale_cameras(cameras: PinholeCamera, height: int, width: int) -> PinholeCamera:
    """The same cameras imaging onto an ``(height, width)`` grid covering the same field.

    With integer pixel centres, scaling an image by ``s`` maps ``x`` to ``s (x + 0.5) − 0.5``,
    so ``f' = s f`` and ``c' = s (c + 0.5) − 0.5`` (per axis).
    """
    from .cameras import camera_image_size, pinhole_cameras

    h0, w0 = camera_image_size(cameras)
    sy, sx = height / h0, width / w0
    K = cameras.intrinsics[:, :3, :3].clone()
    K[:, 0, 0] *= sx
    K[:, 0, 1] *= sx
    K[:, 0, 2] = sx * (K[:, 0, 2] + 0.5) - 0.5
    K[:, 1, 1] *= sy
    K[:, 1, 2] = sy * (K[:, 1, 2] + 0.5) - 0.5
    ext = cameras.extrinsics
    return pinhole_cameras(K, ext[:, :3, :3], ext[:, :3, 3], height, width)


def sigma_schedule(
    step: int, steps: int, start: float = 4.0, end: float = 0.5, hold: float = 0.2
) -> float:
    """Softness σ (pixels²) at ``step`` of ``steps``: geometric from ``start`` to ``end``, then
    held at ``end`` for the last ``hold`` fraction.  Wide early (gradients reach far), sharp late
    (the soft silhouette approaches the hard one)."""
    if steps <= 1:
        return end
    t = min(1.0, step / max(1.0, (1.0 - hold) * (steps - 1)))
    return float(start * (end / start) ** t)
