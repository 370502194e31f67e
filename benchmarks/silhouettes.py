"""Silhouette benchmark: the culled soft rasterizer against the dense reference.

Prints a table and writes ``benchmarks/results/silhouettes.json``.

Scene: the Loop limit surface of an icosphere control mesh (80 faces, radius 1), tessellated by
``loopdiff.LoopSurface.tessellate`` at levels 2, 3, 4 (1,280 / 5,120 / 20,480 triangles),
float32, seen by a ring of 1 or 8 cameras (radius 3.5, 40° field of view, the object fills
about 70 % of the image width) at 128² and 256² pixels.

Measured per case, with ``torch.set_num_threads(t)`` for t = 1 and 2 (numba kernels follow
torch's thread count):

1. ``soft_silhouettes`` forward, and forward + backward of ``(S * w).sum()`` to the tessellation
   points (σ = 1 px², ε = 1e-4), with every face (``backface="keep"``, the default) and with
   back faces culled (``"cull"``, about half the pairs);
2. ``hard_silhouettes`` (binary coverage, used for masks and IoU);
3. for the small cases only, ``dense_soft_silhouettes`` (every face at every pixel, pure torch,
   autograd) forward + backward, its ratio to the culled time and the largest difference between
   the two images (the culling error, bounded by ε).

Timings are wall-clock medians and minima over repeats after one warm-up call.  The machine
may be shared: the JSON records the load average before and after, and minima are the better
estimate of the unloaded time.

Usage: ``python benchmarks/silhouettes.py [--quick]``.  :func:`rasterizer_table` returns the
rows; a fit table can be added next to it in :func:`main` under its own key.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "silhouettes.json"
sys.path.insert(0, str(HERE.parent))  # run from a checkout without installing

import loopdiff  # noqa: E402
from fitting.cameras import camera_ring  # noqa: E402
from fitting.raster import (  # noqa: E402
    Backface,
    dense_soft_silhouettes,
    hard_silhouettes,
    soft_silhouettes,
)
from loopdiff.io import save_json  # noqa: E402

SIGMA, EPS = 1.0, 1e-4


def machine_info() -> dict[str, object]:
    import kornia
    import numba

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "numba": numba.__version__,
        "numba_threading_layer": _threading_layer(),
        "kornia": kornia.__version__,
        "numpy": np.__version__,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "load_average": list(os.getloadavg()),
    }


def _threading_layer() -> str:
    import numba

    try:
        return numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet
        return "not initialised"


def _times(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(median, min) wall-clock seconds of ``fn`` after one warm-up call."""
    fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples), min(samples)


def _scene(level: int, n_views: int, size: int):
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=1)
    surf = loopdiff.LoopSurface(torch.from_numpy(np.asarray(ico.faces, dtype=np.int64)))
    control = torch.tensor(ico.vertices, dtype=torch.float32)
    points, triangles = surf.tessellate(control, level)
    cams = camera_ring(n_views, 3.5, elevation_deg=20.0, fov_deg=40.0, image_size=(size, size))
    return points.detach(), triangles, cams


def rasterizer_table(quick: bool = False) -> list[dict[str, object]]:
    """One row per (views, resolution, triangles, threads); see the module docstring."""
    levels = [2, 3] if quick else [2, 3, 4]
    views = [1, 8]
    sizes = [128, 256]
    threads = [1, 2] if (os.cpu_count() or 1) >= 2 else [1]
    dense_cases = {(1, 128, 2)}  # about half a minute each: pixels × faces
    rows = []
    saved_threads = torch.get_num_threads()
    try:
        for level in levels:
            for n_views in views:
                for size in sizes:
                    points, triangles, cams = _scene(level, n_views, size)
                    weights = torch.rand(
                        n_views, size, size, generator=torch.Generator().manual_seed(0)
                    )
                    for n_threads in threads:
                        torch.set_num_threads(n_threads)
                        dense = (n_views, size, level) in dense_cases and n_threads == threads[-1]
                        rows.append(_case(points, triangles, cams, weights, n_threads, dense))
                        _print_row(rows[-1])
    finally:
        torch.set_num_threads(saved_threads)
    return rows


def _case(points, triangles, cams, weights, n_threads, dense: bool) -> dict[str, object]:
    n_views, size = cams.batch_size, int(cams.height[0])
    x = points.clone().requires_grad_(True)
    repeats = 7 if len(triangles) * n_views * size * size <= 5120 * 8 * 256 * 256 else 5

    def forward() -> None:
        with torch.no_grad():
            soft_silhouettes(x, triangles, cams, sigma=SIGMA, eps=EPS)

    def forward_backward(backface: Backface = "keep") -> None:
        x.grad = None
        soft = soft_silhouettes(x, triangles, cams, sigma=SIGMA, eps=EPS, backface=backface)
        (soft * weights).sum().backward()

    fwd = _times(forward, repeats)
    fwd_bwd = _times(forward_backward, repeats)
    cull = _times(lambda: forward_backward("cull"), repeats)
    hard = _times(lambda: hard_silhouettes(x.detach(), triangles, cams), repeats)
    row: dict[str, object] = {
        "views": n_views,
        "resolution": size,
        "triangles": len(triangles),
        "threads": n_threads,
        "forward_s": {"median": fwd[0], "min": fwd[1]},
        "forward_backward_s": {"median": fwd_bwd[0], "min": fwd_bwd[1]},
        "cull_forward_backward_s": {"median": cull[0], "min": cull[1]},
        "hard_s": {"median": hard[0], "min": hard[1]},
        "repeats": repeats,
    }
    if dense:
        # One run: it takes seconds.  Same dtype as the culled timing (float32); the culling
        # error is measured in float64 so that rounding does not hide it.
        xd = points.clone().requires_grad_(True)
        t0 = time.perf_counter()
        (dense_soft_silhouettes(xd, triangles, cams, sigma=SIGMA) * weights).sum().backward()
        dense_s = time.perf_counter() - t0
        with torch.no_grad():
            p64 = points.double()
            reference = dense_soft_silhouettes(p64, triangles, cams, sigma=SIGMA)
            culled = soft_silhouettes(p64, triangles, cams, sigma=SIGMA, eps=EPS)
        row["dense_forward_backward_s"] = dense_s
        row["dense_over_culled"] = dense_s / fwd_bwd[0]
        row["max_abs_difference_vs_dense"] = float((culled - reference).abs().max())
    return row


_HEADER = (
    f"{'views':>5} {'res':>4} {'tris':>6} {'thr':>3} | {'fwd ms':>7} | {'fwd+bwd ms':>10} "
    f"{'(min)':>7} | {'cull ms':>7} | {'hard ms':>7} | {'dense s':>7} {'ratio':>6} {'max|Δ|':>8}"
)


def _print_row(row: dict[str, object]) -> None:
    fb, cull = row["forward_backward_s"], row["cull_forward_backward_s"]
    assert isinstance(fb, dict) and isinstance(cull, dict)
    dense = (
        f"{row['dense_forward_backward_s']:7.2f} {row['dense_over_culled']:6.0f} "
        f"{row['max_abs_difference_vs_dense']:8.1e}"
        if "dense_forward_backward_s" in row
        else f"{'':7} {'':6} {'':8}"
    )
    print(
        f"{row['views']:>5} {row['resolution']:>4} {row['triangles']:>6} {row['threads']:>3} | "
        f"{1e3 * row['forward_s']['median']:7.1f} | "  # type: ignore[index]
        f"{1e3 * fb['median']:10.1f} {1e3 * fb['min']:7.1f} | {1e3 * cull['median']:7.1f} | "
        f"{1e3 * row['hard_s']['median']:7.1f} | {dense}",  # type: ignore[index]
        flush=True,
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer sizes, no 256² dense case")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON output path")
    args = parser.parse_args(argv)

    results: dict[str, object] = {"machine": machine_info()}
    print("Soft silhouettes (SoftRas, σ = 1 px², ε = 1e-4, float32): forward, forward + backward")
    print("with every face (default) and with back faces culled, hard silhouettes, and the dense")
    print("reference (one run).  Wall-clock medians (and minima) over repeats; a shared machine.")
    print(_HEADER)
    print("-" * len(_HEADER))
    results["rasterizer"] = rasterizer_table(quick=args.quick)
    results["settings"] = {"sigma_px2": SIGMA, "eps": EPS, "backface": "keep", "dtype": "float32"}
    machine = results["machine"]
    assert isinstance(machine, dict)
    machine["numba_threading_layer"] = _threading_layer()
    machine["load_average_after"] = list(os.getloadavg())
    # A fit table (fit_silhouettes on the same scenes) belongs here: results["fit"] = ...
    save_json(results, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
