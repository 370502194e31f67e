"""Pinhole cameras for silhouette fitting: construction, camera rigs, projection, JSON files.

Cameras are :class:`kornia.geometry.camera.PinholeCamera` objects (a batch of ``N`` views with
``(N, 4, 4)`` intrinsics and extrinsics); this module adds what kornia lacks: a look-at helper,
rings and spheres of cameras around an object, a JSON file format and checks with clear errors.

Convention (OpenCV / COLMAP, the same as kornia's):
    - camera frame: ``x`` right, ``y`` down, ``z`` forward (the viewing direction); depth is the
      camera-frame ``z``.
    - world → camera: ``X_c = R X_w + t`` (``R`` a rotation whose rows are the camera's ``x``,
      ``y``, ``z`` axes in world coordinates; the camera centre is ``C = -Rᵀ t``).
    - intrinsics ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``; pixel coordinates are
      ``(x, y) = (column, row)`` with ``(x, y) = (fx X_c/Z_c + cx, fy Y_c/Z_c + cy)``.
    - integer coordinates are pixel centres: pixel ``(row i, col j)`` of an ``(H, W)`` image is
      centred at ``x = j, y = i``, so the image spans ``[-0.5, W - 0.5] × [-0.5, H - 0.5]`` and a
      centred principal point is ``cx = (W - 1) / 2, cy = (H - 1) / 2``.
    - all views of one :class:`PinholeCamera` used for rendering share one image size.

Examples:
    >>> cams = camera_ring(4, radius=3.0, image_size=(64, 48))
    >>> pixels, depth = project(cams, torch.zeros(1, 3, dtype=torch.float64))
    >>> pixels[0, 0].tolist(), round(float(depth[0, 0]), 6)   # the target lands on the centre
    ([23.5, 31.5], 3.0)
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from kornia.geometry.camera import PinholeCamera

from loopdiff.io import save_json

__all__ = [
    "camera_image_size",
    "camera_ring",
    "camera_sphere",
    "check_cameras_match",
    "check_depths",
    "check_in_front",
    "intrinsics_from_fov",
    "load_cameras",
    "look_at",
    "pinhole_cameras",
    "project",
    "save_cameras",
]

PathLike = str | os.PathLike[str]
ArrayLike = torch.Tensor | np.ndarray | Sequence[float] | Sequence[Sequence[float]]

#: Written into every camera file; :func:`load_cameras` refuses files that state another one.
CONVENTION = "opencv: x right, y down, z forward; X_c = R X_w + t; integer pixel centres"
_FORMAT = "loopdiff-cameras"
_VERSION = 1


def _tensor(x: ArrayLike, dtype: torch.dtype | None = None) -> torch.Tensor:
    """``x`` as a floating tensor: tensors keep their dtype/device, anything else is float64."""
    if isinstance(x, torch.Tensor):
        if dtype is not None:
            return x.to(dtype)
        return x if x.is_floating_point() else x.to(torch.float64)
    return torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=dtype or torch.float64)


# --------------------------------------------------------------------------------------------
# poses and intrinsics
# --------------------------------------------------------------------------------------------


def look_at(
    eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)
) -> tuple[torch.Tensor, torch.Tensor]:
    """World-to-camera pose of a camera at ``eye`` looking at ``target`` with ``up`` up.

    The camera's ``z`` axis points from ``eye`` to ``target``, its ``x`` axis (image right) is
    ``z × up`` normalized, and its ``y`` axis (image down) is ``z × x``, so ``up`` projects to
    the upward image direction.

    Args:
        eye: ``(..., 3)`` camera centres.
        target: ``(..., 3)`` points looked at (broadcast against ``eye``).
        up: ``(..., 3)`` world up direction (any length; broadcast).

    Returns:
        ``(R, t)``: ``R`` ``(..., 3, 3)`` rotations (rows: camera x, y, z in world coordinates)
        and ``t`` ``(..., 3)`` with ``X_c = R X_w + t``; torch tensors, float64 unless ``eye`` is
        a floating tensor (then its dtype and device).

    Raises:
        ValueError: if ``eye`` equals ``target`` or ``up`` is parallel to the viewing direction
            (the roll is then undefined), naming the first offending index.

    Examples:
        >>> R, t = look_at((0.0, -3.0, 0.0), (0.0, 0.0, 0.0))
        >>> R.tolist()
        [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
        >>> t.tolist() == [0.0, 0.0, 3.0]
        True
    """
    eye_t = _tensor(eye)
    target_t = _tensor(target, eye_t.dtype).to(eye_t.device)
    up_t = _tensor(up, eye_t.dtype).to(eye_t.device)
    for name, v in (("eye", eye_t), ("target", target_t), ("up", up_t)):
        if v.shape[-1:] != (3,):
            raise ValueError(f"look_at: {name} must have shape (..., 3), got {tuple(v.shape)}")
    eye_t, target_t, up_t = torch.broadcast_tensors(eye_t, target_t, up_t)
    forward = target_t - eye_t
    dist = forward.norm(dim=-1)
    scale = torch.maximum(eye_t.norm(dim=-1), target_t.norm(dim=-1)).clamp_min(1.0)
    bad = dist <= 1e-12 * scale
    if bool(bad.any()):
        idx = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise ValueError(
            f"look_at: eye equals target at index {idx}; the view direction is undefined"
        )
    z = forward / dist[..., None]
    up_n = up_t / up_t.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(up_t.dtype).tiny)
    x = torch.linalg.cross(z, up_n, dim=-1)
    sin = x.norm(dim=-1)
    bad = ~(sin > 1e-6)  # also catches up = 0 and NaN
    if bool(bad.any()):
        idx = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise ValueError(
            f"look_at: up is parallel to the view direction at index {idx} "
            f"(sin of the angle {float(sin[idx]):.2e}); the camera roll is undefined"
        )
    x = x / sin[..., None]
    y = torch.linalg.cross(z, x, dim=-1)
    R = torch.stack([x, y, z], dim=-2)
    t = -(R @ eye_t[..., None])[..., 0]
    return R, t


def intrinsics_from_fov(
    fov_deg: float, height: int, width: int, *, dtype: torch.dtype = torch.float64
) -> torch.Tensor:
    """``K`` ``(3, 3)`` of square pixels whose *horizontal* field of view is ``fov_deg``.

    The field of view spans the image's full width ``W`` (edge to edge, ``[-0.5, W - 0.5]``),
    so ``fx = fy = W / (2 tan(fov / 2))``; the principal point is the image centre
    ``((W - 1) / 2, (H - 1) / 2)``.

    Examples:
        >>> intrinsics_from_fov(90.0, 4, 6).tolist()
        [[3.0000000000000004, 0.0, 2.5], [0.0, 3.0000000000000004, 1.5], [0.0, 0.0, 1.0]]
    """
    if not 0.0 < fov_deg < 180.0:
        raise ValueError(f"intrinsics_from_fov: fov_deg must lie in (0, 180), got {fov_deg}")
    if height < 1 or width < 1:
        raise ValueError(f"intrinsics_from_fov: image size must be positive, got {(height, width)}")
    f = width / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
    return torch.tensor(
        [[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]], dtype=dtype
    )


def pinhole_cameras(
    K: ArrayLike, R: ArrayLike, t: ArrayLike, height: int, width: int
) -> PinholeCamera:
    """A batch of kornia pinhole cameras from ``K``, ``R``, ``t`` and one image size.

    Args:
        K: ``(3, 3)`` shared or ``(N, 3, 3)`` per-view intrinsics.
        R: ``(3, 3)`` or ``(N, 3, 3)`` world-to-camera rotations.
        t: ``(3,)`` or ``(N, 3)`` translations (``X_c = R X_w + t``).
        height, width: image size in pixels, the same for every view.

    Returns:
        :class:`PinholeCamera` with ``(N, 4, 4)`` intrinsics (``K`` embedded) and extrinsics
        ``[[R, t], [0, 1]]``; the dtype and device of the first floating tensor among the inputs
        (float64 for NumPy / lists).

    Examples:
        >>> R, t = look_at((0.0, -3.0, 0.0), (0.0, 0.0, 0.0))
        >>> cams = pinhole_cameras(intrinsics_from_fov(40.0, 32, 32), R, t, 32, 32)
        >>> cams.batch_size, tuple(cams.intrinsics.shape)
        (1, (1, 4, 4))
    """
    ref = next(
        (x for x in (K, R, t) if isinstance(x, torch.Tensor) and x.is_floating_point()), None
    )
    dtype = ref.dtype if ref is not None else torch.float64
    device = ref.device if ref is not None else torch.device("cpu")
    Kt, Rt, tt = (_tensor(x, dtype).to(device) for x in (K, R, t))
    Kt = Kt[None] if Kt.dim() == 2 else Kt
    Rt = Rt[None] if Rt.dim() == 2 else Rt
    tt = tt[None] if tt.dim() == 1 else tt
    if Kt.shape[-2:] != (3, 3) or Kt.dim() != 3:
        raise ValueError(f"pinhole_cameras: K must be (3, 3) or (N, 3, 3), got {tuple(Kt.shape)}")
    if Rt.shape[-2:] != (3, 3) or Rt.dim() != 3:
        raise ValueError(f"pinhole_cameras: R must be (3, 3) or (N, 3, 3), got {tuple(Rt.shape)}")
    if tt.shape[-1:] != (3,) or tt.dim() != 2:
        raise ValueError(f"pinhole_cameras: t must be (3,) or (N, 3), got {tuple(tt.shape)}")
    n = max(len(Kt), len(Rt), len(tt))
    for name, x in (("K", Kt), ("R", Rt), ("t", tt)):
        if len(x) not in (1, n):
            raise ValueError(
                f"pinhole_cameras: {name} holds {len(x)} cameras, expected 1 or {n} "
                "(the largest count among K, R, t)"
            )
    if int(height) < 1 or int(width) < 1:
        raise ValueError(f"pinhole_cameras: image size must be positive, got {(height, width)}")
    intrinsics = torch.eye(4, dtype=dtype, device=device).repeat(n, 1, 1)
    intrinsics[:, :3, :3] = Kt.expand(n, 3, 3)
    extrinsics = torch.eye(4, dtype=dtype, device=device).repeat(n, 1, 1)
    extrinsics[:, :3, :3] = Rt.expand(n, 3, 3)
    extrinsics[:, :3, 3] = tt.expand(n, 3)
    h = torch.full((n,), int(height), dtype=dtype, device=device)
    w = torch.full((n,), int(width), dtype=dtype, device=device)
    return PinholeCamera(intrinsics, extrinsics, h, w)


def _rig(
    eyes: torch.Tensor,
    target: ArrayLike,
    up: ArrayLike,
    fov_deg: float,
    image_size: tuple[int, int],
) -> PinholeCamera:
    height, width = image_size
    R, t = look_at(eyes, target, up)
    return pinhole_cameras(intrinsics_from_fov(fov_deg, height, width), R, t, height, width)


def _frame(up: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Orthonormal ``(e1, e2, u)`` with ``u`` along ``up``; ``e1`` is world x projected off
    ``up`` (world y if ``up`` is along x), so rigs start on the +x side for ``up = z``."""
    u = up / up.norm()
    ref = torch.tensor([1.0, 0.0, 0.0], dtype=up.dtype)
    if float(torch.linalg.cross(u, ref, dim=0).norm()) < 0.1:
        ref = torch.tensor([0.0, 1.0, 0.0], dtype=up.dtype)
    e1 = ref - (ref @ u) * u
    e1 = e1 / e1.norm()
    return e1, torch.linalg.cross(u, e1, dim=0), u


def camera_ring(
    n: int,
    radius: float,
    *,
    elevation_deg: float = 20.0,
    target: ArrayLike = (0.0, 0.0, 0.0),
    up: ArrayLike = (0.0, 0.0, 1.0),
    fov_deg: float = 40.0,
    image_size: tuple[int, int] = (256, 256),
    phase_deg: float = 0.0,
) -> PinholeCamera:
    """``n`` cameras evenly spaced on a circle around ``target``, all looking at it.

    Camera ``k`` sits at azimuth ``phase_deg + 360 k / n`` (counter-clockwise about ``up``,
    azimuth 0 on the world-x side for ``up = z``) and elevation ``elevation_deg`` above the
    plane through ``target`` orthogonal to ``up``, at distance ``radius`` from ``target``.

    Args:
        image_size: ``(height, width)``.
        fov_deg: horizontal field of view (:func:`intrinsics_from_fov`).

    Examples:
        >>> cams = camera_ring(8, 3.0)
        >>> cams.batch_size, int(cams.height[0]), int(cams.width[0])
        (8, 256, 256)
    """
    if n < 1:
        raise ValueError(f"camera_ring: n must be >= 1, got {n}")
    if not abs(elevation_deg) < 90.0:
        raise ValueError(f"camera_ring: elevation_deg must lie in (-90, 90), got {elevation_deg}")
    e1, e2, u = _frame(_tensor(up))
    az = torch.deg2rad(phase_deg + 360.0 * torch.arange(n, dtype=torch.float64) / n)
    el = math.radians(elevation_deg)
    dirs = math.cos(el) * (torch.cos(az)[:, None] * e1 + torch.sin(az)[:, None] * e2)
    dirs = dirs + math.sin(el) * u
    eyes = _tensor(target) + radius * dirs
    return _rig(eyes, target, up, fov_deg, image_size)


def camera_sphere(
    n: int,
    radius: float,
    *,
    target: ArrayLike = (0.0, 0.0, 0.0),
    up: ArrayLike = (0.0, 0.0, 1.0),
    fov_deg: float = 40.0,
    image_size: tuple[int, int] = (256, 256),
    seed: int | None = None,
) -> PinholeCamera:
    """``n`` cameras on a Fibonacci sphere of ``radius`` around ``target``, looking at it.

    Point ``k`` has height ``1 - (2k + 1)/n`` along ``up`` (never exactly ±1, so ``up`` is
    never parallel to a view direction and :func:`look_at` is defined) and azimuth ``k`` times
    the golden angle; the lattice is nearly uniform in area.  ``seed=None`` gives the fixed
    lattice; an integer rotates it about ``up`` by an angle drawn from
    ``numpy.random.default_rng(seed)`` (deterministic per seed).

    Examples:
        >>> camera_sphere(20, 4.0, image_size=(32, 32)).batch_size
        20
    """
    if n < 1:
        raise ValueError(f"camera_sphere: n must be >= 1, got {n}")
    e1, e2, u = _frame(_tensor(up))
    k = torch.arange(n, dtype=torch.float64)
    h = 1.0 - (2.0 * k + 1.0) / n
    golden = math.pi * (3.0 - math.sqrt(5.0))
    phase = 0.0 if seed is None else float(np.random.default_rng(seed).uniform(0.0, 2 * math.pi))
    az = golden * k + phase
    ring = torch.sqrt((1.0 - h * h).clamp_min(0.0))
    dirs = (ring * torch.cos(az))[:, None] * e1 + (ring * torch.sin(az))[:, None] * e2
    dirs = dirs + h[:, None] * u
    eyes = _tensor(target) + radius * dirs
    return _rig(eyes, target, up, fov_deg, image_size)


# --------------------------------------------------------------------------------------------
# projection and checks
# --------------------------------------------------------------------------------------------


def _world_points(cameras: PinholeCamera, points: torch.Tensor) -> torch.Tensor:
    """Validate ``points`` ``(P, 3)`` or ``(N, P, 3)`` against ``N`` cameras."""
    n = cameras.batch_size
    if points.dim() == 2 and points.shape[-1] == 3:
        return points
    if points.dim() == 3 and points.shape[-1] == 3 and points.shape[0] == n:
        return points
    raise ValueError(
        f"points must have shape (P, 3) or (N, P, 3) with N = {n} cameras, "
        f"got {tuple(points.shape)}"
    )


def project(cameras: PinholeCamera, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels and depths of world points in every view; differentiable in both arguments.

    Args:
        cameras: ``N`` views.
        points: ``(P, 3)`` world points seen by every view, or ``(N, P, 3)`` one set per view.

    Returns:
        ``(pixels, depth)``: ``pixels`` ``(N, P, 2)`` as ``(x, y) = (column, row)`` with integer
        pixel centres, equal to ``cameras.project`` (kornia); ``depth`` ``(N, P)`` the
        camera-frame ``z``.  Points at ``z <= 0`` give meaningless pixels: check them with
        :func:`check_in_front`.
    """
    pts = _world_points(cameras, points)
    E = cameras.extrinsics.to(pts.dtype)
    K = cameras.intrinsics[:, :3, :3].to(pts.dtype)
    spec = "nij,pj->npi" if pts.dim() == 2 else "nij,npj->npi"
    cam = torch.einsum(spec, E[:, :3, :3], pts) + E[:, None, :3, 3]
    depth = cam[..., 2]
    img = torch.einsum("nij,npj->npi", K, cam)
    return img[..., :2] / img[..., 2:3], depth


def check_in_front(cameras: PinholeCamera, points: torch.Tensor, *, min_depth: float = 0.0) -> None:
    """Raise ``ValueError`` unless every point has camera-frame depth ``> min_depth`` in every
    view; the message names the first offending camera and how many points fail there.

    Args:
        points: ``(P, 3)`` or ``(N, P, 3)`` world points (as for :func:`project`).
    """
    pts = _world_points(cameras, points).detach()
    _, depth = project(cameras, pts)
    check_depths(depth, min_depth=min_depth)


def check_depths(depth: torch.Tensor, *, min_depth: float = 0.0) -> None:
    """:func:`check_in_front` for depths ``(N, P)`` already computed by :func:`project`."""
    depth = depth.detach()
    bad = ~(depth > min_depth)  # NaN depths fail too
    if bool(bad.any()):
        cam = int(torch.nonzero(bad.any(dim=1))[0])
        raise ValueError(
            f"camera {cam}: {int(bad[cam].sum())} of {depth.shape[1]} points are not in front "
            f"of the camera (depth <= {min_depth}; smallest depth {float(depth[cam].min()):.4g})"
        )


def camera_image_size(cameras: PinholeCamera) -> tuple[int, int]:
    """The ``(height, width)`` shared by all views; ``ValueError`` if the views differ."""
    h = {int(v) for v in cameras.height.reshape(-1).tolist()}
    w = {int(v) for v in cameras.width.reshape(-1).tolist()}
    if len(h) != 1 or len(w) != 1:
        raise ValueError(
            f"all cameras must share one image size, got heights {sorted(h)} and widths {sorted(w)}"
        )
    return h.pop(), w.pop()


def check_cameras_match(cameras: PinholeCamera, masks_shape: Sequence[int]) -> None:
    """Raise ``ValueError`` unless ``masks_shape`` is ``(N, H, W)`` for these ``N`` cameras of
    size ``(H, W)``; the message states what was expected and what was got."""
    shape = tuple(int(s) for s in masks_shape)
    n = cameras.batch_size
    height, width = camera_image_size(cameras)
    if len(shape) != 3:
        raise ValueError(f"masks must have shape (N, H, W) = {(n, height, width)}, got {shape}")
    if shape[0] != n:
        raise ValueError(f"expected {n} masks (one per camera), got {shape[0]} (shape {shape})")
    if shape[1:] != (height, width):
        raise ValueError(
            f"mask size {shape[1:]} does not match the camera image size (H, W) = {(height, width)}"
        )


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------


def save_cameras(cameras: PinholeCamera, path: PathLike) -> Path:
    """Write ``cameras`` to a JSON file atomically (:func:`loopdiff.io.save_json`).

    The file holds ``format``, ``version``, ``convention`` and a list ``cameras`` of
    ``{"K": 3×3, "R": 3×3, "t": [3], "height": int, "width": int}`` in float64 (exact round
    trip: JSON floats are written with ``repr``).
    """
    n = cameras.batch_size
    K = cameras.intrinsics[:, :3, :3].detach().double().cpu().tolist()
    E = cameras.extrinsics.detach().double().cpu()
    hs = cameras.height.reshape(-1).tolist()
    ws = cameras.width.reshape(-1).tolist()
    entries = [
        {
            "K": K[i],
            "R": E[i, :3, :3].tolist(),
            "t": E[i, :3, 3].tolist(),
            "height": int(hs[i]),
            "width": int(ws[i]),
        }
        for i in range(n)
    ]
    doc = {"format": _FORMAT, "version": _VERSION, "convention": CONVENTION, "cameras": entries}
    return save_json(doc, path)


def _field(path: Path, where: str, entry: dict[str, Any], key: str, shape: tuple[int, ...]):
    if key not in entry:
        raise ValueError(f"{path}: {where}.{key}: missing")
    try:
        arr = np.asarray(entry[key], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {where}.{key}: not numeric ({exc})") from exc
    if arr.shape != shape:
        raise ValueError(f"{path}: {where}.{key}: expected shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{path}: {where}.{key}: contains non-finite values")
    return arr


def load_cameras(path: PathLike) -> PinholeCamera:
    """Read a file written by :func:`save_cameras` into float64 CPU cameras.

    Raises:
        FileNotFoundError: no such file.
        ValueError: malformed JSON, another format or convention, or a bad field; the message
            names the file and the field (e.g. ``cams.json: cameras[2].R: not a rotation``).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
        raise ValueError(f"{path}: format: expected {_FORMAT!r}")
    if doc.get("version") != _VERSION:
        raise ValueError(f"{path}: version: expected {_VERSION}, got {doc.get('version')!r}")
    if doc.get("convention", CONVENTION) != CONVENTION:
        raise ValueError(f"{path}: convention: expected {CONVENTION!r}, got {doc['convention']!r}")
    entries = doc.get("cameras")
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"{path}: cameras: expected a non-empty list")
    Ks, Rs, ts, sizes = [], [], [], []
    for i, entry in enumerate(entries):
        where = f"cameras[{i}]"
        if not isinstance(entry, dict):
            raise ValueError(f"{path}: {where}: expected an object")
        K = _field(path, where, entry, "K", (3, 3))
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise ValueError(f"{path}: {where}.K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise ValueError(f"{path}: {where}.K: focal lengths must be positive")
        R = _field(path, where, entry, "R", (3, 3))
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
            raise ValueError(f"{path}: {where}.R: not a rotation (orthonormal, det +1)")
        t = _field(path, where, entry, "t", (3,))
        size = []
        for key in ("height", "width"):
            v = entry.get(key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{path}: {where}.{key}: expected a positive integer, got {v!r}")
            size.append(v)
        Ks.append(K)
        Rs.append(R)
        ts.append(t)
        sizes.append(tuple(size))
    if len(set(sizes)) != 1:
        raise ValueError(f"{path}: height/width: all cameras must share one size, got {set(sizes)}")
    height, width = sizes[0]
    return pinhole_cameras(np.stack(Ks), np.stack(Rs), np.stack(ts), height, width)
