"""fit_points on single range scans (open sheets), against decimations of the scans' own meshes.

Each of the ten Cyberware views of the Stanford bunny (``../shared/data/bunny-scans``) is one
open sheet, often in several parts (a view sees an ear or a paw apart from the head), with
holes where the scanner was occluded.  ``fit_points`` meshes it automatically as an open
surface (:mod:`fitting.sheet`) and fits it.  The baseline is the scan's own mesh: its range grid
triangulated (neighbouring samples joined, cells with an edge longer than four times the median
grid spacing left open, as range-scan meshing does), decimated with quadric collapses
(``fast_simplification``) to the same face count, in the scan's units (metres) and at a
well-conditioned scale (``_cases.quadric_decimations``).  All are scored by the RMS distance of
every 10th point of the scan to the surface, relative to the scan's bounding-box diagonal; the
scan's full-resolution grid mesh is scored too (it leaves isolated samples out, so it is not a
lower bound).  The other direction is scored too (``*_reverse_rms``): 20,000 area-uniform samples
of each surface (the fit's limit surface tessellated at level 2) to the nearest scan point, which
sees surface where there is no data (a boundary overhanging the scan's).

``python benchmarks/fit_scans.py [--quick]`` prints a table and writes
``benchmarks/results/fit_scans.json`` (``--quick``: bun000 only, ``fit_scans_quick.json``).
Each case runs in a fresh interpreter.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from _cases import (
    limit_mesh,
    machine,
    main_or_child,
    peak_rss_mb,
    quadric_decimations,
    relative_rms,
    reverse_distances,
    run_case,
    save_report,
    score_decimations,
)
from scipy.spatial import cKDTree

HERE = Path(__file__).resolve().parent
SCANS = HERE.parents[1] / "shared" / "data" / "bunny-scans"
FACES = (500, 2000)
#: Cells of the range grid with an edge longer than this many median grid spacings stay open.
_MAX_EDGE = 4.0


def read_range_grid(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(N, 3)`` and the triangulated range grid ``(F, 3)`` of a Stanford range scan
    (ASCII PLY with ``num_cols``/``num_rows`` and a ``range_grid`` element)."""
    lines = path.read_text().splitlines()
    head = lines.index("end_header")
    info = {}
    counts = {}
    for line in lines[:head]:
        words = line.split()
        if words[:1] == ["obj_info"] and len(words) == 3:
            info[words[1]] = words[2]
        if words[:1] == ["element"]:
            counts[words[1]] = int(words[2])
    cols, rows = int(info["num_cols"]), int(info["num_rows"])
    n = counts["vertex"]
    pts = np.array([ln.split()[:3] for ln in lines[head + 1 : head + 1 + n]], dtype=np.float64)
    cells = lines[head + 1 + n : head + 1 + n + counts["range_grid"]]
    index = np.array([int(c.split()[1]) if c.split()[0] != "0" else -1 for c in cells])
    grid = index.reshape(rows, cols)
    a, b = grid[:-1, :-1], grid[:-1, 1:]
    c, d = grid[1:, :-1], grid[1:, 1:]
    tris = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    tris = tris[(tris >= 0).all(axis=1)]
    horizontal = np.stack([a.ravel(), b.ravel()], 1)
    horizontal = horizontal[(horizontal >= 0).all(axis=1)]
    spacing = float(
        np.median(np.linalg.norm(pts[horizontal[:, 0]] - pts[horizontal[:, 1]], axis=1))
    )
    edge = np.max(
        [np.linalg.norm(pts[tris[:, i]] - pts[tris[:, (i + 1) % 3]], axis=1) for i in range(3)],
        axis=0,
    )
    return pts, tris[edge <= _MAX_EDGE * spacing]


def case(spec: dict) -> dict:
    """One scan at one face count: decimation of its range-grid mesh and the fit."""
    import warnings

    import trimesh

    import fitting

    pts, tris = read_range_grid(SCANS / spec["scan"])
    diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    probe = pts[::10]
    scan_tree = cKDTree(pts)

    def to_scan(x: np.ndarray) -> np.ndarray:
        return scan_tree.query(x, workers=-1)[0]

    decs = quadric_decimations(pts, tris, spec["faces"])
    # The scan's full-resolution mesh scores this: isolated samples (no neighbour within the
    # edge limit) are in no cell, and decimation erodes the ragged boundaries further.
    d_grid = trimesh.proximity.closest_point(trimesh.Trimesh(pts, tris, process=False), probe)[1]
    out: dict = {
        "points": len(pts),
        "grid_faces": len(tris),
        "grid_rms": float(np.sqrt(np.mean(d_grid**2)) / diag),
    }
    out.update(score_decimations(decs, probe, diag, to_scan, median=True))
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            res = fitting.fit_points(pts, faces=spec["faces"])
        except (ValueError, RuntimeError) as err:
            out.update({"error": f"{type(err).__name__}: {err}"})
            return out
    assert res.distances is not None
    loops = fitting.sheet.boundary_loops(res.faces)
    parts = int(fitting.sheet.edge_components(res.faces).max()) + 1
    out.update(
        {
            "fit_faces": len(res.faces),
            "fit_rms": float(np.sqrt(np.mean(res.distances[::10] ** 2)) / diag),
            "fit_p99": float(np.percentile(res.distances, 99) / diag),
            "fit_median": float(np.median(res.distances[::10]) / diag),
            "fit_reverse_rms": relative_rms(reverse_distances(*limit_mesh(res), to_scan), diag),
            "seconds": time.perf_counter() - t0,
            "init_seconds": res.metrics["init_seconds"],
            "iterations": res.metrics["iterations"],
            "sharp_features": res.metrics["sharp_features"],
            "parts": parts,
            "boundary_loops": len(loops),
            "peak_mb": peak_rss_mb(),
            "warnings": sorted(
                {str(w.message)[:120] for w in caught if w.category is RuntimeWarning}
            ),
        }
    )
    return out


def main() -> None:
    args = main_or_child(__doc__.splitlines()[0], "bun000 at 2,000 faces only", case)
    if args is None:
        return
    if not SCANS.exists():
        print(f"skipped: {SCANS} not found (see ../shared/data)")
        return
    scans = ["bun000.ply"] if args.quick else sorted(p.name for p in SCANS.glob("*.ply"))
    counts = (2000,) if args.quick else FACES
    report: dict = {
        "machine": machine(),
        "scans": {},
    }
    print(
        f"{'scan':12s} {'faces':>5s}  {'grid mesh':>9s}  {'decimation':>10s} {'scaled':>10s}  "
        f"{'fit':>9s}  {'ratio':>5s} {'scaled':>6s}  {'time':>6s}  parts/loops  "
        "surface to data: decimation / scaled / fit"
    )
    for scan in scans:
        rows = {}
        for n in counts:
            spec = {"scan": scan, "faces": n}
            r = rows[str(n)] = run_case(__file__, "--child", spec, str(spec))
            if "error" in r:
                print(f"{scan:12s} {n:5d}  {r['decimation_rms']:10.3e}  {r['error'][:60]}")
                continue
            print(
                f"{scan:12s} {n:5d}  {r['grid_rms']:9.3e}  {r['decimation_rms']:10.3e} "
                f"{r['scaled_decimation_rms']:10.3e}  {r['fit_rms']:9.3e}  "
                f"{r['fit_rms'] / r['decimation_rms']:5.2f} "
                f"{r['fit_rms'] / r['scaled_decimation_rms']:6.2f}  {r['seconds']:5.1f}s  "
                f"{r['parts']}/{r['boundary_loops']}  {r['decimation_reverse_rms']:9.3e} / "
                f"{r['scaled_decimation_reverse_rms']:9.3e} / {r['fit_reverse_rms']:9.3e}"
            )
        report["scans"][scan] = rows
    out = save_report(report, __file__, args.quick)
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
