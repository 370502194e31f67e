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
   back faces culled (``"cull"``, about half the pairs), and in ``"contour"`` mode (front faces,
   distance to the silhouette contour; what ``fit_silhouettes`` renders);
2. ``hard_silhouettes`` (binary coverage, used for masks and IoU);
3. for the small cases only, ``dense_soft_silhouettes`` (every face at every pixel, pure torch,
   autograd) forward + backward, its ratio to the culled time and the largest difference between
   the two images (the culling error, bounded by ε).

Timings are wall-clock medians and minima over repeats after one warm-up call.  The machine
may be shared: the JSON records the load average before and after, and minima are the better
estimate of the unloaded time.

4. the fit table (:func:`fit_table`): ``fit_silhouettes`` on ``spot`` and ``stanford-bunny``
   (``../shared/data/meshes``; skipped where absent) from 12 hard-silhouette views at 256², its
   time, IoU on the training views and on 12 held-out views, and the Chamfer distance to the
   true mesh in both directions (truth → fit is large where silhouettes cannot see a concavity).

Usage: ``python benchmarks/silhouettes.py [--quick]``.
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
    contour = _times(lambda: forward_backward("contour"), repeats)
    hard = _times(lambda: hard_silhouettes(x.detach(), triangles, cams), repeats)
    row: dict[str, object] = {
        "forward_backward_contour_s": {"median": contour[0], "min": contour[1]},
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
    f"{'(min)':>7} | {'cull ms':>7} | {'contour':>7} | {'hard ms':>7} | "
    f"{'dense s':>7} {'ratio':>6} {'max|Δ|':>8}"
)


def _print_row(row: dict[str, object]) -> None:
    fb, cull = row["forward_backward_s"], row["cull_forward_backward_s"]
    contour = row["forward_backward_contour_s"]
    assert isinstance(fb, dict) and isinstance(cull, dict) and isinstance(contour, dict)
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
        f"{1e3 * contour['median']:7.1f} | "
        f"{1e3 * row['hard_s']['median']:7.1f} | {dense}",  # type: ignore[index]
        flush=True,
    )


# --------------------------------------------------------------------------------------------
# fit table: fit_silhouettes on real meshes, scored on held-out views and by Chamfer distance
# --------------------------------------------------------------------------------------------
MESHES = HERE.parents[1] / "shared" / "data" / "meshes"


def _reference(name: str) -> tuple[np.ndarray, np.ndarray] | None:
    """The mesh, seams merged, centred, scaled to a unit bounding-box diagonal (y up)."""
    import trimesh

    path = MESHES / f"{name}.obj"
    if not path.exists():
        return None
    mesh = trimesh.load(path, process=False, force="mesh")
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    lo, hi = v.min(0), v.max(0)
    return (v - (lo + hi) / 2) / np.linalg.norm(hi - lo), np.asarray(mesh.faces, dtype=np.int64)


def _chamfer(a_v, a_f, b_v, b_f, n: int = 30_000) -> tuple[float, float]:
    """Mean distances ``truth → fit`` and ``fit → truth`` between area-uniform samples."""
    import trimesh
    from scipy.spatial import cKDTree

    a, _ = trimesh.sample.sample_surface(trimesh.Trimesh(a_v, a_f, process=False), n, seed=0)
    b, _ = trimesh.sample.sample_surface(trimesh.Trimesh(b_v, b_f, process=False), n, seed=1)
    return float(cKDTree(b).query(a)[0].mean()), float(cKDTree(a).query(b)[0].mean())


def _error_depth(v, f, fit_v, fit_f, masks, cameras) -> dict[str, float]:
    """Where the error sits: truth → fit distance against the depth of each true point below the
    visual hull of the training masks (no silhouette sees a point deep below it)."""
    import trimesh
    from scipy.spatial import cKDTree

    from fitting.visual_hull import visual_hull_mesh

    a, _ = trimesh.sample.sample_surface(trimesh.Trimesh(v, f, process=False), 30_000, seed=0)
    b, _ = trimesh.sample.sample_surface(
        trimesh.Trimesh(fit_v, fit_f, process=False), 60_000, seed=1
    )
    err = cKDTree(b).query(a)[0]
    hv, hf = visual_hull_mesh(masks, cameras, faces=20_000, resolution=160)
    hull, _ = trimesh.sample.sample_surface(trimesh.Trimesh(hv, hf, process=False), 100_000, seed=2)
    depth = cKDTree(hull).query(a)[0]
    top = err > np.quantile(err, 0.95)
    return {
        "error_depth_correlation": float(np.corrcoef(err, depth)[0, 1]),
        "top5_error_share_deeper_than_1pct": float(np.mean(depth[top] > 0.01)),
        "all_points_share_deeper_than_1pct": float(np.mean(depth > 0.01)),
    }


def fit_table(quick: bool = False) -> list[dict[str, object]]:
    """Fit 12 training views (256², Fibonacci sphere), score 12 held-out views (rotated lattice)."""
    from fitting.cameras import camera_sphere
    from fitting.raster import iou
    from fitting.silhouettes import FAR_STAGES, fit_silhouettes

    size = 128 if quick else 256
    plans = [("spot", None, {}), ("stanford-bunny", None, {})]
    if not quick:
        far = {"stages": FAR_STAGES, "learning_rate": 6e-3, "faces": 1280}
        plans += [("spot", "icosphere", far), ("stanford-bunny", "icosphere", far)]
    rows: list[dict[str, object]] = []
    for name, init, kw in plans:
        ref = _reference(name)
        if ref is None:
            print(f"{name}: not found in {MESHES}, skipped")
            continue
        v, f = ref
        vt, ft = torch.from_numpy(v), torch.from_numpy(f)
        common = {"up": (0.0, 1.0, 0.0), "fov_deg": 35.0, "image_size": (size, size)}
        train = camera_sphere(12, 2.2, **common)
        held = camera_sphere(12, 2.2, seed=7, **common)
        masks = hard_silhouettes(vt, ft, train)
        t0 = time.perf_counter()
        res = fit_silhouettes(masks, train, init=init, **kw)
        seconds = time.perf_counter() - t0
        pts, tris = res.surface.tessellate(torch.from_numpy(res.vertices), 2)
        scores = iou(hard_silhouettes(pts, tris, held), hard_silhouettes(vt, ft, held))
        to_fit, to_truth = _chamfer(v, f, pts.numpy(), tris.numpy())
        where = _error_depth(v, f, pts.numpy(), tris.numpy(), masks, train)
        row = {
            "mesh": name,
            "init": init or "visual_hull",
            "image": size,
            "control_faces": len(res.faces),
            "steps": res.metrics["steps"],
            "seconds": seconds,
            "train_iou": res.metrics["iou"],
            "held_out_iou_mean": float(scores.mean()),
            "held_out_iou_min": float(scores.min()),
            "chamfer_truth_to_fit": to_fit,
            "chamfer_fit_to_truth": to_truth,
            "chamfer_symmetric": 0.5 * (to_fit + to_truth),
            **where,
        }
        rows.append(row)
        print(
            f"{name:15s} {row['init']:11s} {size:4d}² {len(res.faces):5d} faces "
            f"{res.metrics['steps']:4d} steps {seconds:6.1f} s | "
            f"train IoU {res.metrics['iou']:.4f} "
            f"| held-out {row['held_out_iou_mean']:.4f} (min {row['held_out_iou_min']:.4f}) "
            f"| Chamfer {row['chamfer_symmetric']:.4f} (truth→fit {to_fit:.4f}, "
            f"fit→truth {to_truth:.4f}) of the diagonal | corr(error, depth below the visual "
            f"hull) {where['error_depth_correlation']:.2f}",
            flush=True,
        )
    return rows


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
    print("\nfit_silhouettes: 12 training views, 12 held-out views (12 other directions)")
    results["fit"] = fit_table(quick=args.quick)
    save_json(results, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
