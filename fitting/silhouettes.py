"""``fit_silhouettes``: the Loop control mesh whose limit surface explains multi-view masks.

Every iteration renders the limit surface's tessellation (a fixed sparse map of the control
vertices, :meth:`loopdiff.LoopSurface.basis_map`) into every training view with the CPU soft
rasterizer (:func:`fitting.raster.soft_silhouettes`) and takes an optimizer step on

    loss = w_iou (1 − soft IoU) + w_dist (distance-transform term)
           + w_hull (surface points projecting outside a target silhouette)
           + w_tp (thin-plate energy of the limit surface) + w_lap (control-mesh Laplacian),

coarse to fine: the first stages see the masks reduced by 4 and 2 (a kornia pyramid, with the
cameras scaled to match), where a step costs a fraction of a full-resolution one and the wide
softness reaches far; each stage narrows σ geometrically (:func:`sigma_schedule`).  Optionally
the control mesh is subdivided between stages (Loop subdivision leaves the limit surface as it
is, so the fit continues from the same shape with four times the freedom).

Without ``init`` the start is the visual hull of the masks (:mod:`fitting.visual_hull`),
decimated to ``faces`` faces, or an icosphere around it (``init="icosphere"``).

With ``outdir`` a checkpoint is written atomically every ``checkpoint_every`` steps; Ctrl-C ends
the fit with the best control mesh so far (by hard IoU on the training views) on disk, and
``resume=`` continues from a checkpoint.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from kornia.geometry.camera import PinholeCamera

import loopdiff
from loopdiff import LoopSurface

from .cameras import camera_image_size, check_cameras_match, check_in_front, project
from .raster import hard_silhouettes, iou, soft_silhouettes
from .silhouette_losses import (
    adjacent_triangles,
    distance_loss,
    distance_transforms,
    hull_loss,
    mask_pyramid,
    normal_consistency,
    scale_cameras,
    sigma_schedule,
    soft_iou_loss,
)

__all__ = ["SilhouetteResult", "SilhouetteWeights", "fit_silhouettes", "load_masks"]

METHODS = ("adam", "lbfgs")
#: (reduction factor, steps) of the default coarse-to-fine schedule.
DEFAULT_STAGES = ((1, 150),)
#: A schedule for starts far from the target (an icosphere): coarse levels first, larger steps
#: (use with ``learning_rate=6e-3``; Spot from an icosphere, 12 views at 256²: held-out IoU
#: 0.975 in these 540 steps, 65 s (bunny 0.973, 59 s), against 0.976 (bunny 0.979) from the
#: visual hull in 150.  With 250 final steps instead of 400 the bunny reached 0.9696–0.9705 (with
#: or without the hull term's finer samples).
FAR_STAGES = ((4, 60), (2, 80), (1, 400))
#: Training-view IoU of the start above which the near schedule is used by default.
_NEAR_IOU = 0.9
#: Steps over which Adam's rate ramps up at the start of every stage.
_WARMUP = 15
#: Fraction of every stage over which the hull term's weight ramps up from zero.
_HULL_RAMP = 0.5


@dataclass
class SilhouetteWeights:
    """Weights of the silhouette objective (all terms are dimensionless).

    Attributes:
        iou: ``1 − soft IoU`` (mean over views).
        distance: distance-transform term (pixels of the wrong side, weighted by their distance
            to the target contour, per image width).
        thin_plate: thin-plate energy of the limit surface, relative to that of the start.
        laplacian: squared umbrella Laplacian of the control mesh, relative to the start's
            mean squared edge length.
        hull: rendered surface points projecting more than ``hull_margin`` outside a target
            silhouette, by how far (pseudo-Huber, in image widths squared, hence the large
            weight; :func:`fitting.silhouette_losses.hull_loss`).  Near zero at the truth (see
            ``hull_margin``); it carves surface
            that bridges a concavity seen from some view (between legs, under a chin), where
            the image terms have no gradient.  From icospheres (12 views, 256²): held-out IoU
            0.967 → 0.970 on Spot (2 px margin).  A ramp-in over each stage keeps it from
            stalling fits that start far outside (a sphere a third too large: IoU 0.975 after
            80 steps, 0.989 without the term).
        hull_margin: pixels outside a target silhouette that the hull term leaves free
            (:func:`fitting.silhouette_losses.hull_loss`).  ½ px carves concave notches a few
            pixels deep that a 2 px margin left bridged (training views too): from icospheres,
            12 views at 256², 390 steps, held-out IoU 2 → ½ px: Stanford bunny 0.968 → 0.970,
            Spot 0.970 → 0.975 (Chamfer 0.0083 → 0.0078 and 0.0059 → 0.0053 of the diagonal),
            and on meshes not used to choose it teapot 0.954 → 0.957, fandisk 0.972 → 0.978,
            suzanne 0.969 → 0.972, beetle 0.878 → 0.881.  The price is a sub-pixel inward
            pull where the fit is right: quantized masks put true contour points up to 1 px
            beyond the outermost mask pixels, and a sphere fitted at 96² came out 1.2 % (0.4
            px) small with ½ px (IoU 0.983), 0.6 % with 1 px (0.989), within 0.3 % with 2 px.
            Use 1 for near-convex objects.
        normal_consistency: ``1 − cos`` between the normals of adjacent rendered triangles
            (:func:`fitting.silhouette_losses.normal_consistency`).  Off by default: the limit
            surface is smooth by construction, and its thin-plate energy already penalizes
            bending (what this term sees of it at the rendered resolution).
    """

    iou: float = 1.0
    distance: float = 1.0
    thin_plate: float = 0.002
    laplacian: float = 0.0
    hull: float = 1e4
    hull_margin: float = 0.5
    normal_consistency: float = 0.0


@dataclass
class SilhouetteResult:
    """Outcome of :func:`fit_silhouettes`.

    Attributes:
        vertices: ``(V, 3)`` fitted control points.
        faces: ``(F, 3)`` control faces.
        surface: the :class:`loopdiff.LoopSurface` of ``faces``.
        history: one dict per step: ``iteration, stage, seconds, sigma, loss, soft_iou`` and,
            every ``eval_every`` steps, ``iou`` (hard IoU on the training views, full size).
        metrics: final ``iou`` (mean and per view, training views), time, status
            (``"done"``, ``"time"``, ``"interrupted"``), counts.
        method: the optimizer used.
    """

    vertices: np.ndarray
    faces: np.ndarray
    surface: LoopSurface
    history: list[dict[str, float]] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)
    method: str = "adam"


# --------------------------------------------------------------------------------- inputs
def load_masks(masks: Any) -> torch.Tensor:
    """Masks as a ``(N, H, W)`` float64 tensor of 0/1.

    Accepts an ``(N, H, W)`` array or tensor (bool, or numbers: > 0.5 of the maximum is inside),
    a folder of image files (sorted by name), or a list of image paths.  Images: the alpha
    channel where there is one, else the mean of the colour channels, thresholded at half.

    Raises:
        ValueError: no masks, masks of different sizes, an empty mask (naming it), an unreadable
            image (naming the file).
    """
    names: list[str] | None = None
    if isinstance(masks, (str, os.PathLike)) and Path(masks).is_dir():
        files = sorted(
            p for p in Path(masks).iterdir() if p.suffix.lower() in (".png", ".jpg", ".bmp")
        )
        if not files:
            raise ValueError(f"{masks}: no mask images (.png, .jpg, .bmp) in this folder")
        masks = files
    if isinstance(masks, (list, tuple)) and masks and isinstance(masks[0], (str, os.PathLike)):
        names = [str(p) for p in masks]
        arrays = [_read_mask(Path(p)) for p in masks]
    elif isinstance(masks, (list, tuple)):
        names = None
        arrays = [np.asarray(m) for m in masks]
    else:
        arr = masks.detach().cpu().numpy() if isinstance(masks, torch.Tensor) else np.asarray(masks)
        if arr.ndim != 3:
            raise ValueError(f"masks must be (N, H, W), got shape {arr.shape}")
        arrays = list(arr)
    if not arrays:
        raise ValueError("no masks given")
    shape = arrays[0].shape
    out = []
    for i, a in enumerate(arrays):
        what = names[i] if names else f"mask {i}"
        if a.ndim != 2:
            raise ValueError(f"{what}: expected a 2-d mask, got shape {a.shape}")
        if a.shape != shape:
            raise ValueError(
                f"{what} has size {a.shape[0]}x{a.shape[1]} (H x W), the first mask "
                f"{shape[0]}x{shape[1]}: all masks must have one size"
            )
        if not np.isfinite(a).all():
            raise ValueError(f"{what}: has NaN or Inf values")
        top = float(a.max()) if a.size else 0.0
        m = a > 0.5 * top if top > 0 else np.zeros(a.shape, dtype=bool)
        if not m.any():
            raise ValueError(f"{what} is empty: no object pixels to fit")
        out.append(m)
    return torch.from_numpy(np.stack(out).astype(np.float64))


def _read_mask(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            if im.mode in ("RGBA", "LA") or "transparency" in im.info:
                return np.asarray(im.convert("RGBA"))[..., 3].astype(np.float64)
            return np.asarray(im.convert("L")).astype(np.float64)
    except (OSError, UnidentifiedImageError) as exc:
        raise ValueError(f"{path}: cannot read the mask image ({exc})") from exc


def _initial(
    init: Any, masks: torch.Tensor, cameras: PinholeCamera, faces: int
) -> tuple[np.ndarray, np.ndarray]:
    from .init import mesh_from_user
    from .visual_hull import scene_bounds, visual_hull_mesh

    if init is None or init == "visual_hull":
        return visual_hull_mesh(masks, cameras, faces=faces)
    if isinstance(init, str) and init == "icosphere":
        import trimesh

        centre, half = scene_bounds(masks, cameras)
        level = max(1, round(np.log(max(faces, 20) / 20) / np.log(4)))
        ico = trimesh.creation.icosphere(subdivisions=level, radius=0.8 * half)
        return np.asarray(ico.vertices) + centre, np.asarray(ico.faces, dtype=np.int64)
    if isinstance(init, str):
        raise ValueError(f"init must be None, 'visual_hull', 'icosphere' or (V, F), got {init!r}")
    return mesh_from_user(*init)


def _check_closed(faces: np.ndarray) -> None:
    """Reject open control meshes: the rasterizer's ``"contour"`` silhouette takes the contour
    between front- and back-facing triangles, which an open surface seen into does not close
    (a bowl seen from above: soft-vs-hard IoU 0.28), so its fit would chase a wrong image."""
    topo = loopdiff.MeshTopology.from_faces(faces, allow_boundary=True)
    open_h = np.flatnonzero(topo.twin < 0)
    if open_h.size:
        h = int(open_h[0])
        a, b = int(faces[h // 3, h % 3]), int(faces[h // 3, (h + 1) % 3])
        raise ValueError(
            f"fit_silhouettes needs a closed control mesh: edge ({a}, {b}) of face {h // 3} is "
            f"on a boundary ({open_h.size} boundary edges); close the holes first"
        )


# ------------------------------------------------------------------------------ the fit
class _Stage:
    """Targets, distance maps and cameras of one pyramid level."""

    def __init__(self, target: torch.Tensor, cameras: PinholeCamera) -> None:
        self.target = target
        self.cameras = cameras
        self.outside, self.inside = distance_transforms(target)
        self.width = float(target.shape[-1])


class _Objective:
    """The regularizers, fixed once per control-mesh topology."""

    def __init__(self, surf: LoopSurface, x0: torch.Tensor, level: int) -> None:
        grid = surf.tessellation(level)
        face, uv = torch.from_numpy(grid.face), torch.from_numpy(grid.uv)
        self.points = surf.basis_map(face, uv)
        # The hull term samples the surface one level finer than it is rendered: a rendered
        # triangle can span a concave notch of a silhouette with all three corners inside the
        # mask, and only points inside the triangle see the notch.
        hull = surf.tessellation(level + 1)
        self.hull_points = surf.basis_map(torch.from_numpy(hull.face), torch.from_numpy(hull.uv))
        self.triangles = torch.from_numpy(grid.triangles)
        self.pairs = torch.from_numpy(adjacent_triangles(grid.triangles))
        centroid = loopdiff.tessellate.face_centroids(1)
        qf = torch.from_numpy(np.repeat(np.arange(surf.num_faces), len(centroid)))
        quv = torch.from_numpy(np.tile(centroid, (surf.num_faces, 1)))
        self.second = [surf.basis_map(qf, quv, d) for d in ("duu", "duv", "dvv")]
        topo = surf.topology
        self.ring_rows = torch.from_numpy(np.repeat(np.arange(topo.num_vertices), topo.valence))
        self.ring_cols = torch.from_numpy(topo.ring.astype(np.int64))
        self.valence = torch.from_numpy(topo.valence.astype(np.float64))
        with torch.no_grad():
            self.tp0 = float(self.thin_plate(x0)) or 1.0
            e = x0[topo.edges[:, 0]] - x0[topo.edges[:, 1]]
            self.edge2 = float((e * e).sum(1).mean())

    def thin_plate(self, x: torch.Tensor) -> torch.Tensor:
        uu, uv, vv = (m @ x for m in self.second)
        return ((uu * uu).sum(1) + 2 * (uv * uv).sum(1) + (vv * vv).sum(1)).mean()

    def laplacian(self, x: torch.Tensor) -> torch.Tensor:
        mean = torch.zeros_like(x).index_add_(0, self.ring_rows, x[self.ring_cols])
        lap = x - mean / self.valence[:, None]
        return (lap * lap).sum(1).mean() / self.edge2


def fit_silhouettes(
    masks: Any,
    cameras: PinholeCamera,
    init: Any = None,
    *,
    faces: int = 1280,
    level: int = 1,
    method: str = "adam",
    stages: Sequence[tuple[int, int]] | None = None,
    weights: SilhouetteWeights | None = None,
    learning_rate: float | None = None,
    sigma: tuple[float, float] = (4.0, 0.5),
    subdivide_before: Sequence[int] = (),
    eval_every: int = 25,
    checkpoint_every: int = 25,
    time_limit: float | None = None,
    seed: int = 0,
    outdir: str | os.PathLike[str] | None = None,
    resume: str | os.PathLike[str] | None = None,
    progress: bool = False,
) -> SilhouetteResult:
    """Fit a Loop control mesh to silhouettes seen by calibrated cameras.

    Args:
        masks: ``(N, H, W)`` masks, a folder of mask images or a list of paths
            (:func:`load_masks`).
        cameras: ``N`` kornia pinhole cameras of size ``(H, W)`` (:mod:`fitting.cameras`).
        init: ``None`` / ``"visual_hull"`` (default), ``"icosphere"``, or a control mesh
            ``(vertices, faces)`` (closed, manifold).
        faces: face count of the automatic initial mesh.
        level: tessellation level rendered (``4**level`` triangles per control face).
        method: ``"adam"`` (default) or ``"lbfgs"``.
        stages: ``(reduction, steps)`` per stage, coarse to fine (reduction 1: full size).
            Default: :data:`DEFAULT_STAGES` when the start already has a training IoU of at
            least 0.9 (the visual hull), else :data:`FAR_STAGES` (an icosphere).
        weights: :class:`SilhouetteWeights`.
        learning_rate: Adam's step relative to the object's size (the visual hull's cube);
            default 1e-3 for near starts, 6e-3 for far ones (see ``stages``).
        sigma: softness σ (pixels² of each stage's grid) at the start and end of every stage.
        subdivide_before: stage indices before which the control mesh is Loop-subdivided.
        eval_every: steps between hard-IoU evaluations (training views, full size).
        checkpoint_every: steps between checkpoints (with ``outdir``).
        time_limit: stop after this many seconds.
        seed: seeds torch (the fit itself is deterministic).
        outdir: write checkpoints and, at the end, the outputs (:func:`save_silhouette_fit`).
        resume: a ``checkpoint.npz`` to continue from.
        progress: tqdm progress bar with the current IoU.

    Returns:
        :class:`SilhouetteResult`.

    Raises:
        ValueError: bad masks (sizes, empty), cameras that do not match the masks in number or
            size, an object behind a camera, an open control mesh (naming a boundary edge), a
            bad argument.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if stages is not None and (not stages or any(int(r) < 1 or int(s) < 0 for r, s in stages)):
        raise ValueError(f"stages must be (reduction >= 1, steps >= 0) pairs, got {stages!r}")
    weights = weights or SilhouetteWeights()
    target = load_masks(masks)
    check_cameras_match(cameras, tuple(target.shape))
    cameras = PinholeCamera(
        cameras.intrinsics.to(torch.float64),
        cameras.extrinsics.to(torch.float64),
        cameras.height,
        cameras.width,
    )
    torch.manual_seed(seed)
    height, width = camera_image_size(cameras)

    history: list[dict[str, float]] = []
    done_steps = 0
    if resume is not None:
        ck = np.load(resume)
        v0, f0 = ck["vertices"], ck["faces"]
        history = json.loads(str(ck["history"]))
        done_steps = int(ck["steps"])
        if "schedule" in ck.files:  # continue with the schedule the fit started with
            saved = json.loads(str(ck["schedule"]))
            stages = stages if stages is not None else [tuple(x) for x in saved["stages"]]
            learning_rate = learning_rate if learning_rate is not None else saved["learning_rate"]
    else:
        v0, f0 = _initial(init, target, cameras, faces)
    _check_closed(np.asarray(f0, dtype=np.int64))
    check_in_front(cameras, torch.from_numpy(np.asarray(v0, dtype=np.float64)))
    from .visual_hull import scene_bounds

    _, half = scene_bounds(target, cameras)
    size = 2.0 * half
    if stages is None or learning_rate is None:
        # Near starts (the visual hull) want small full-size steps; far ones (an icosphere)
        # the coarse-to-fine schedule with larger steps.  Decided by the start's IoU.
        with torch.no_grad():
            s0 = LoopSurface(np.asarray(f0, dtype=np.int64))
            p0, t0_ = s0.tessellate(torch.from_numpy(np.asarray(v0, dtype=np.float64)), 1)
            start_iou = float(iou(hard_silhouettes(p0, t0_, cameras), target >= 0.5).mean())
        near = start_iou >= _NEAR_IOU
        stages = stages if stages is not None else (DEFAULT_STAGES if near else FAR_STAGES)
        learning_rate = learning_rate if learning_rate is not None else (1e-3 if near else 6e-3)

    schedule = {"stages": [list(map(int, st)) for st in stages], "learning_rate": learning_rate}
    pyramid = mask_pyramid(target, max(int(np.log2(max(r for r, _ in stages))), 0))
    levels = {1 << k: p for k, p in enumerate(pyramid)}

    x = torch.tensor(np.asarray(v0, dtype=np.float64), requires_grad=True)
    f_cur = np.asarray(f0, dtype=np.int64)
    surf = LoopSurface(f_cur)
    obj = _Objective(surf, x.detach(), level)
    best: tuple[float, np.ndarray, np.ndarray] = (-1.0, x.detach().numpy().copy(), f_cur)
    status = "done"
    t0 = time.perf_counter() - (history[-1]["seconds"] if history else 0.0)
    total = sum(int(s) for _, s in stages)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, initial=done_steps, desc="fit-silhouettes", unit="step")

    def measure() -> tuple[float, torch.Tensor]:
        with torch.no_grad():
            pts = obj.points @ x.detach()
            hard = hard_silhouettes(pts, obj.triangles, cameras)
            per_view = iou(hard, target >= 0.5)
        return float(per_view.mean()), per_view

    step = 0
    try:
        for si, (reduction, steps) in enumerate(stages):
            if si in subdivide_before and step >= done_steps:
                v1, f1 = loopdiff.subdivide(x.detach().numpy(), f_cur, levels=1)
                f_cur = np.asarray(f1, dtype=np.int64)
                x = torch.tensor(np.asarray(v1), requires_grad=True)
                surf = LoopSurface(f_cur)
                obj = _Objective(surf, x.detach(), level)
            if step + steps <= done_steps:
                step += steps
                continue
            stage = _Stage(
                levels.get(int(reduction), pyramid[-1]),
                scale_cameras(cameras, height // int(reduction), width // int(reduction))
                if reduction > 1
                else cameras,
            )
            optimizer = _optimizer(method, x, learning_rate * size)
            if method == "adam":
                # Adam divides every coordinate's step by its own gradient scale, so vertices that
                # no silhouette sees (tiny gradients from the regularizers) would move as far as
                # contour vertices and crumple the start.  An eps at a tenth of the typical
                # contour gradient keeps small gradients' steps proportionally small.  (The
                # contour gradient of the image terms alone: the hull term's is large while the
                # start sticks far out, and an eps from it would stall the fit once it is in.)
                optimizer.zero_grad()
                loss0, _ = _loss(x, obj, stage, sigma[0], replace(weights, hull=0.0))
                loss0.backward()
                assert x.grad is not None
                g = x.grad.abs()
                big = g[g > 0]
                if big.numel():
                    eps = 0.1 * float(torch.quantile(big, 0.9))
                    for group in optimizer.param_groups:
                        group["eps"] = eps
            for k in range(steps):
                if step < done_steps:
                    step += 1
                    continue
                s = sigma_schedule(k, steps, sigma[0], sigma[1])
                if method == "adam":
                    # Each finer stage halves the step; within a stage it decays to a fifth, so
                    # the end of a stage settles instead of oscillating about the contour.
                    # A short warm-up: Adam's first steps are sign-like (every coordinate moves
                    # by the full rate) and would scramble a start that is already close.
                    frac = k / max(steps - 1, 1)
                    warm = min(1.0, (k + 1) / _WARMUP)
                    for group in optimizer.param_groups:
                        group["lr"] = learning_rate * size * 0.5**si * (1.0 - 0.8 * frac) * warm

                # The hull term ramps in over the first half of a stage: while the start sticks
                # far out its forces are large, and Adam's second moments would remember them
                # long after (a sphere started a third too large then crawled to its size).
                ramp = min(1.0, k / max(1.0, _HULL_RAMP * steps))
                w_k = replace(weights, hull=weights.hull * ramp) if weights.hull else weights
                loss, soft = _step(method, optimizer, x, obj, stage, s, w_k)
                step += 1
                entry = {
                    "iteration": step,
                    "stage": si,
                    "seconds": time.perf_counter() - t0,
                    "sigma": s,
                    "loss": float(loss),
                    "soft_iou": soft,
                }
                if step % eval_every == 0 or k == steps - 1:
                    m, _ = measure()
                    entry["iou"] = m
                    if m > best[0]:
                        best = (m, x.detach().numpy().copy(), f_cur)
                    if bar is not None:
                        bar.set_postfix(iou=f"{m:.4f}", stage=si)
                history.append(entry)
                if bar is not None:
                    bar.update(1)
                if outdir is not None and step % checkpoint_every == 0:
                    _checkpoint(Path(outdir), best[1], best[2], history, step, schedule)
                if time_limit is not None and time.perf_counter() - t0 > time_limit:
                    status = "time"
                    raise _Stop
    except _Stop:
        pass
    except KeyboardInterrupt:
        status = "interrupted"
    finally:
        if bar is not None:
            bar.close()

    m, _ = measure()
    if m >= best[0]:
        best = (m, x.detach().numpy().copy(), f_cur)
    v_best, f_best = best[1], best[2]
    surf_best = LoopSurface(f_best)
    obj_best = _Objective(surf_best, torch.from_numpy(v_best), level)
    with torch.no_grad():
        hard = hard_silhouettes(
            obj_best.points @ torch.from_numpy(v_best), obj_best.triangles, cameras
        )
        per_view = iou(hard, target >= 0.5)
    metrics: dict[str, Any] = {
        "iou": float(per_view.mean()),
        "iou_per_view": [float(v) for v in per_view],
        "views": len(target),
        "image_size": [height, width],
        "control_vertices": len(v_best),
        "control_faces": len(f_best),
        "rendered_triangles": len(f_best) * 4**level,
        "steps": step,
        "seconds": time.perf_counter() - t0,
        "status": status,
        "method": method,
    }
    result = SilhouetteResult(v_best, f_best, surf_best, history, metrics, method)
    if outdir is not None:
        _checkpoint(Path(outdir), v_best, f_best, history, step, schedule)
        from .silhouette_outputs import save_silhouette_fit

        save_silhouette_fit(result, outdir, target, cameras)
    return result


class _Stop(Exception):
    """Internal: leave the stage loops (time limit)."""


def _optimizer(method: str, x: torch.Tensor, lr: float) -> torch.optim.Optimizer:
    if method == "adam":
        return torch.optim.Adam([x], lr=lr)
    return torch.optim.LBFGS(
        [x], lr=1.0, max_iter=5, history_size=10, line_search_fn="strong_wolfe"
    )


def _step(
    method: str,
    optimizer: torch.optim.Optimizer,
    x: torch.Tensor,
    obj: _Objective,
    stage: _Stage,
    sigma: float,
    weights: SilhouetteWeights,
) -> tuple[torch.Tensor, float]:
    """One optimizer step; returns the loss and soft IoU (of the state before an Adam step,
    after an L-BFGS step)."""
    if method == "lbfgs":

        def closure() -> torch.Tensor:
            optimizer.zero_grad()
            loss, _ = _loss(x, obj, stage, sigma, weights)
            loss.backward()
            return loss

        optimizer.step(closure)  # type: ignore[arg-type]
        with torch.no_grad():
            return _loss(x, obj, stage, sigma, weights)
    optimizer.zero_grad()
    loss, soft = _loss(x, obj, stage, sigma, weights)
    loss.backward()
    optimizer.step()
    return loss.detach(), soft


def _loss(
    x: torch.Tensor, obj: _Objective, stage: _Stage, sigma: float, w: SilhouetteWeights
) -> tuple[torch.Tensor, float]:
    pts = obj.points @ x
    # "contour": S = 1 inside the silhouette and the sigmoid of the signed squared distance to
    # its contour near it.  SoftRas's product over faces dips along every interior edge and its
    # many small-face tails push the soft edge outwards; both would bias the fitted contour.
    sil = soft_silhouettes(pts, obj.triangles, stage.cameras, sigma=sigma, backface="contour")
    iou_term = soft_iou_loss(sil, stage.target)
    loss = w.iou * iou_term
    if w.distance:
        loss = loss + w.distance * distance_loss(sil, stage.outside, stage.inside, stage.width)
    if w.hull:
        pix, _ = project(stage.cameras, obj.hull_points @ x)
        loss = loss + w.hull * hull_loss(pix, stage.outside, stage.width, margin=w.hull_margin)
    if w.thin_plate:
        loss = loss + w.thin_plate * obj.thin_plate(x) / obj.tp0
    if w.laplacian:
        loss = loss + w.laplacian * obj.laplacian(x)
    if w.normal_consistency:
        loss = loss + w.normal_consistency * normal_consistency(pts, obj.triangles, obj.pairs)
    return loss, 1.0 - float(iou_term.detach())


def _checkpoint(
    outdir: Path,
    vertices: np.ndarray,
    faces: np.ndarray,
    history: list[dict[str, float]],
    steps: int,
    schedule: dict[str, Any],
) -> None:
    """``checkpoint.npz`` (vertices, faces, history, steps done, the schedule) and
    ``control.obj``, written atomically."""
    outdir.mkdir(parents=True, exist_ok=True)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                vertices=vertices,
                faces=faces,
                history=json.dumps(history),
                steps=steps,
                schedule=json.dumps(schedule),
            )

    loopdiff.io.write_atomic(outdir / "checkpoint.npz", write)
    loopdiff.save_mesh(loopdiff.to_trimesh(vertices, faces), outdir / "control.obj")
