"""Outputs of a silhouette fit: meshes, metrics and pictures, each written atomically."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from kornia.geometry.camera import PinholeCamera

from .outputs import headless_matplotlib, save_fit_meshes
from .raster import hard_silhouettes

if TYPE_CHECKING:
    from .silhouettes import SilhouetteResult

__all__ = ["overlay", "save_silhouette_fit"]


def overlay(target: np.ndarray, fitted: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` float RGB comparing two masks: both white, target only (missed) red,
    fitted only (spilled) blue, neither dark grey."""
    t, f = target.astype(bool), fitted.astype(bool)
    img = np.full((*t.shape, 3), 0.15)
    img[t & f] = (1.0, 1.0, 1.0)
    img[t & ~f] = (0.9, 0.15, 0.1)
    img[~t & f] = (0.15, 0.35, 0.95)
    return img


def save_silhouette_fit(
    result: SilhouetteResult,
    outdir: str | os.PathLike[str],
    masks: torch.Tensor,
    cameras: PinholeCamera,
    *,
    level: int = 3,
    pictures: bool = True,
) -> dict[str, Path]:
    """Write ``control.obj``/``.ply``, ``limit.ply`` (level-``level`` tessellation with exact
    normals), ``metrics.json`` (metrics and history) and, with matplotlib, ``overlays.png``
    (target vs fitted silhouette per view) and ``convergence.png`` (loss and IoU per step)."""
    out = Path(outdir)
    written, pts, tris = save_fit_meshes(
        result.vertices, result.faces, result.surface, result.metrics, result.history, out, level
    )
    if not pictures or not headless_matplotlib():
        return written
    import matplotlib.pyplot as plt

    from loopdiff.plot import save_figure

    hard = hard_silhouettes(pts, tris, cameras).numpy()
    target = masks.detach().cpu().numpy() >= 0.5
    n = len(target)
    cols = min(n, 6)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.4 * cols, 2.6 * rows), dpi=110, squeeze=False)
    per_view = result.metrics.get("iou_per_view", [None] * n)
    for i, ax in enumerate(axes.ravel()):
        ax.axis("off")
        if i < n:
            ax.imshow(overlay(target[i], hard[i]), interpolation="nearest")
            score = per_view[i] if i < len(per_view) else None
            ax.set_title(
                f"view {i}" + (f": IoU {score:.3f}" if score is not None else ""), fontsize=8
            )
    fig.suptitle(
        "target vs fitted limit-surface silhouette: white both, red missed, blue spilled",
        fontsize=10,
    )
    fig.tight_layout()
    written["overlays.png"] = save_figure(fig, out / "overlays.png")

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    steps = [h["iteration"] for h in result.history]
    ax.semilogy(steps, [h["loss"] for h in result.history], lw=1.0, label="loss")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax2 = ax.twinx()
    ev = [(h["iteration"], h["iou"]) for h in result.history if "iou" in h]
    if ev:
        ax2.plot(*zip(*ev, strict=True), "o-", color="C1", ms=3, label="IoU (training views)")
    ax2.plot(
        steps,
        [h["soft_iou"] for h in result.history],
        color="C2",
        lw=0.8,
        alpha=0.7,
        label="soft IoU (stage resolution)",
    )
    ax2.set_ylabel("IoU")
    for s in sorted({h["stage"] for h in result.history})[1:]:
        first = next(h["iteration"] for h in result.history if h["stage"] == s)
        ax.axvline(first, color="grey", ls=":", lw=0.8)
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="center right", fontsize=8)
    ax.set_title(f"fit_silhouettes ({result.method}): {len(result.faces)} control faces")
    fig.tight_layout()
    written["convergence.png"] = save_figure(fig, out / "convergence.png")
    return written
