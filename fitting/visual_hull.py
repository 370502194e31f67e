"""Visual hulls: the largest shape consistent with a set of silhouettes, as an initial mesh.

Carving (Laurentini 1994): a voxel belongs to the hull when its centre projects inside the mask
in every view.  The hull contains the object, is exact where the object is convex from some
view, and fills concavities no silhouette can see.  Meshed by marching cubes and decimated to the
requested face count (the decimation of :mod:`fitting.init`, which keeps a closed manifold of the
same Euler characteristic), it is a good start for :func:`fitting.fit_silhouettes`: every
silhouette is already nearly right.
"""

from __future__ import annotations

import numpy as np
import torch
from kornia.geometry.camera import PinholeCamera

from .cameras import camera_image_size, project

__all__ = ["scene_bounds", "visual_hull", "visual_hull_mesh"]


def scene_bounds(masks: torch.Tensor, cameras: PinholeCamera) -> tuple[np.ndarray, float]:
    """``(centre (3,), half_size)`` of a cube that holds the object seen by all views.

    The centre is the least-squares meeting point of the rays through the masks' centroids;
    the half size is the largest back-projected mask radius at that depth, plus a margin.
    """
    m = masks.detach().cpu().numpy() >= 0.5
    K = cameras.intrinsics[:, :3, :3].detach().cpu().numpy().astype(np.float64)
    E = cameras.extrinsics.detach().cpu().numpy().astype(np.float64)
    R, t = E[:, :3, :3], E[:, :3, 3]
    centres = -np.einsum("nji,nj->ni", R, t)
    a = np.zeros((3, 3))
    b = np.zeros(3)
    radii = []
    for i in range(len(m)):
        rows, cols = np.nonzero(m[i])
        pix = np.array([cols.mean(), rows.mean(), 1.0])
        ray = R[i].T @ np.linalg.solve(K[i], pix)
        ray /= np.linalg.norm(ray)
        proj = np.eye(3) - np.outer(ray, ray)  # distance to the ray: |proj (x − c)|
        a += proj
        b += proj @ centres[i]
        radii.append((rows, cols))
    centre = np.linalg.solve(a, b)
    half = 0.0
    for i, (rows, cols) in enumerate(radii):
        depth = float((R[i] @ centre + t[i])[2])
        if depth <= 0:
            raise ValueError(
                f"camera {i}: the object (near {np.round(centre, 4).tolist()}) lies behind it"
            )
        extent_px = np.hypot(cols - cols.mean(), rows - rows.mean()).max() + 2.0
        half = max(half, extent_px * depth / min(K[i, 0, 0], K[i, 1, 1]))
    return centre, 1.25 * half


def visual_hull(
    masks: torch.Tensor, cameras: PinholeCamera, resolution: int = 96
) -> tuple[np.ndarray, np.ndarray, float]:
    """Carved occupancy ``(R, R, R)`` bool, the grid origin ``(3,)`` and the voxel size.

    A voxel survives when its centre lands on a mask pixel (or within one pixel of one: the
    masks are pixel-quantized) in every view; landing outside an image carves it.
    """
    from scipy.ndimage import binary_dilation

    centre, half = scene_bounds(masks, cameras)
    h = 2.0 * half / resolution
    origin = centre - half + 0.5 * h
    axis = np.arange(resolution) * h
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3) + origin
    pts = torch.from_numpy(grid).to(cameras.intrinsics.dtype)
    height, width = camera_image_size(cameras)
    keep = np.ones(len(grid), dtype=bool)
    m = masks.detach().cpu().numpy() >= 0.5
    pix, depth = project(cameras, pts)
    pix_np, depth_np = pix.detach().cpu().numpy(), depth.detach().cpu().numpy()
    for i in range(len(m)):
        grown = binary_dilation(m[i], iterations=1)
        col = np.rint(pix_np[i, :, 0]).astype(np.int64)
        row = np.rint(pix_np[i, :, 1]).astype(np.int64)
        inside = (col >= 0) & (col < width) & (row >= 0) & (row < height) & (depth_np[i] > 0)
        hit = np.zeros(len(grid), dtype=bool)
        hit[inside] = grown[row[inside], col[inside]]
        keep &= hit
    return keep.reshape(resolution, resolution, resolution), origin, h


def visual_hull_mesh(
    masks: torch.Tensor, cameras: PinholeCamera, faces: int = 1280, resolution: int = 96
) -> tuple[np.ndarray, np.ndarray]:
    """The visual hull as a closed, manifold, outward-oriented mesh of about ``faces`` faces.

    Raises:
        ValueError: when the carved hull is empty (masks and cameras disagree, e.g. a wrong
            camera file or masks in another order).
    """
    from scipy import ndimage as ndi
    from skimage.measure import marching_cubes

    from loopdiff import MeshTopology

    from .init import _decimate, _euler, _largest_component, _signed_volume

    occ, origin, h = visual_hull(masks, cameras, resolution)
    if occ.sum() < 8:
        raise ValueError(
            "the visual hull of the masks is empty: the back-projected silhouettes do not "
            "intersect (do the cameras belong to these masks, in this order?)"
        )
    field = ndi.gaussian_filter(np.pad(occ, 2).astype(np.float64), 1.0)
    verts, tris, _, _ = marching_cubes(field, 0.5, spacing=(h, h, h), allow_degenerate=False)
    verts = verts + origin - 2 * h
    verts, tris = _largest_component(verts, tris.astype(np.int64))
    if len(tris) > faces:
        verts, tris = _decimate(verts, tris, faces, _euler(tris))
    if _signed_volume(verts, tris) < 0:
        tris = tris[:, ::-1].copy()
    MeshTopology.from_faces(tris, len(verts))
    return np.ascontiguousarray(verts, dtype=np.float64), np.ascontiguousarray(tris, np.int64)
