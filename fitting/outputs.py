"""Outputs of a fit: meshes, metrics and pictures, each written atomically."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

import loopdiff
from loopdiff.io import save_json, write_atomic

if TYPE_CHECKING:
    from .points import FitResult

__all__ = ["headless_matplotlib", "save_fit", "save_fit_meshes"]


def headless_matplotlib() -> bool:
    """Select matplotlib's file-only Agg backend; False when matplotlib (optional) is absent."""
    try:
        import matplotlib
    except ImportError:
        return False
    matplotlib.use("Agg")
    return True


def save_fit_meshes(
    vertices: np.ndarray,
    faces: np.ndarray,
    surface: loopdiff.LoopSurface,
    metrics: dict,
    history: list,
    out: Path,
    level: int,
) -> tuple[dict[str, Path], torch.Tensor, torch.Tensor]:
    """``control.obj``/``.ply``, ``limit.ply`` (level-``level`` limit tessellation with exact
    normals) and ``metrics.json`` (metrics and history) of any fit, each written atomically.

    Returns the paths written and the limit tessellation ``(points (P, 3), triangles (T, 3))``.
    """
    written: dict[str, Path] = {}
    control = loopdiff.to_trimesh(vertices, faces)
    written["control.obj"] = loopdiff.save_mesh(control, out / "control.obj")
    written["control.ply"] = loopdiff.save_mesh(control, out / "control.ply")
    pts, tris, nrm = surface.tessellate(torch.from_numpy(vertices), level, return_normals=True)
    written["limit.ply"] = loopdiff.save_mesh(
        loopdiff.to_trimesh(pts, tris, nrm), out / "limit.ply"
    )
    written["metrics.json"] = save_json(
        {"metrics": metrics, "history": history}, out / "metrics.json"
    )
    return written, pts, tris


def save_creases(edges: np.ndarray, sharpness: np.ndarray, path: Path) -> Path:
    """``a b sharpness`` per crease edge (vertex ids of ``control.obj``), written atomically:
    the format of the command line's ``--creases FILE``."""
    lines = ["# a b sharpness (inf: infinitely sharp); vertex ids of control.obj"]
    lines += [
        f"{a} {b} {s:g}" for (a, b), s in zip(edges.tolist(), sharpness.tolist(), strict=True)
    ]
    text = "\n".join(lines) + "\n"
    return write_atomic(path, lambda tmp: Path(tmp).write_text(text))


def save_fit(
    result: FitResult,
    outdir: str | os.PathLike[str],
    *,
    points: np.ndarray | None = None,
    level: int = 3,
    pictures: bool = True,
) -> dict[str, Path]:
    """Write ``control.obj``, ``control.ply``, ``limit.ply`` (level-``level`` tessellation with
    exact normals), ``metrics.json`` (final metrics and per-iteration history), ``creases.txt``
    for a creased fit (:func:`save_creases`), and, with
    matplotlib, ``convergence.png`` and ``error.png`` (the limit surface coloured by the distance
    of the nearest data points, relative to the bounding-box diagonal)."""
    out = Path(outdir)
    written, pts, tris = save_fit_meshes(
        result.vertices, result.faces, result.surface, result.metrics, result.history, out, level
    )
    if result.creases is not None:
        written["creases.txt"] = save_creases(*result.creases, out / "creases.txt")
    if not pictures or not headless_matplotlib():
        return written
    written["convergence.png"] = _convergence(result, out / "convergence.png")
    if points is not None and result.distances is not None:
        written["error.png"] = _error_map(
            result, pts.numpy(), tris.numpy(), points, out / "error.png"
        )
    return written


def _convergence(result: FitResult, path: Path) -> Path:
    import matplotlib.pyplot as plt

    from loopdiff.plot import save_figure

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    t = [h["seconds"] for h in result.history]
    ax.semilogy(t, [h["rms"] for h in result.history], "o-", label="RMS distance")
    if all("rms_trimmed" in h for h in result.history):
        ax.semilogy(
            t,
            [h["rms_trimmed"] for h in result.history],
            "^-",
            label="RMS of the closest 99 % (stray points left out)",
        )
    ax.semilogy(t, [h["max"] for h in result.history], "s--", alpha=0.6, label="max distance")
    ax.axhline(
        float(result.metrics["rms"]),
        color="k",
        lw=0.8,
        ls=":",  # type: ignore[arg-type]
        label=f"final RMS (all points) {float(result.metrics['rms']):.2e}",
    )  # type: ignore[arg-type]
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("distance / bounding-box diagonal")
    ax.set_title(f"fit_points, method={result.method}: {len(result.faces)} control faces")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, path)


def _error_map(
    result: FitResult, pts: np.ndarray, tris: np.ndarray, data: np.ndarray, path: Path
) -> Path:
    from scipy.spatial import cKDTree

    from loopdiff.plot import new_figure, plot_limit_surface, save_figure

    diag = float(result.metrics["diagonal"])  # type: ignore[arg-type]
    # Colour each limit-mesh vertex by the mean distance of the data points nearest to it.
    _, nearest = cKDTree(pts).query(data, workers=-1)
    assert result.distances is not None
    total = np.bincount(nearest, weights=result.distances, minlength=len(pts))
    count = np.bincount(nearest, minlength=len(pts))
    err = np.where(count > 0, total / np.maximum(count, 1), np.nan) / diag
    vmax = float(np.nanpercentile(err, 99)) if np.isfinite(err).any() else 1.0
    fig, axes = new_figure(ncols=2, size=(14, 7))
    for ax, view in zip(axes, [(20.0, -60.0), (20.0, 120.0)], strict=True):
        plot_limit_surface(
            pts,
            tris,
            ax=ax,
            color_by=np.nan_to_num(err, nan=0.0),
            cmap="viridis",
            vmin=0.0,
            vmax=vmax,
            view=view,
            colorbar_label="distance / diagonal (no data: 0)",
        )
    fig.suptitle(
        f"fit error: RMS {float(result.metrics['rms']):.2e} of the diagonal, "  # type: ignore[arg-type]
        f"{int(result.metrics['points'])} points"
    )  # type: ignore[call-overload]
    return save_figure(fig, path)
