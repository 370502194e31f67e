"""The main job on data the project makes itself, and on the real bunny scan where present.

``make demo`` (or ``loopdiff demo``) runs this module.  It writes, under ``--out``
(default ``out/demo``):

- ``surface/``: the exact-evaluation demo of :mod:`loopdiff.demo` (a control mesh with
  extraordinary vertices of valences 3–8, its limit surface, isoparameter lines, curvature from
  exact second derivatives, the eigenbasis functions of valence 5);
- ``synthetic/``: a fit of a 1,000-face control mesh to a synthetic scan of a known genus-1
  surface (:func:`fitting.synthetic.synthetic_scan`: noise, holes and stray points), with the
  distance of the fitted surface to the *true* one, which no real scan can tell;
- ``bunny/``: where ``../shared/data/bunny-scans/bun.conf`` (or ``$LOOPDIFF_DATA``) is present,
  the 2,000-face fit of the merged Stanford bunny scan (362,272 points) with its metrics
  relative to the bounding-box diagonal of Stanford's reconstruction.

Each fit folder holds ``scan.ply`` (the points), ``control.obj``/``.ply``, ``limit.ply`` (limit
tessellation with exact normals), ``metrics.json``, ``convergence.png`` and ``error.png``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import loopdiff
from loopdiff.io import save_json

from .points import fit_points
from .scans import load_scan
from .synthetic import synthetic_scan

__all__ = ["bunny_conf", "main"]

#: Bounding-box diagonal of Stanford's reconstruction (``shared/data/README.md``).
BUNNY_DIAGONAL = 0.2502


def bunny_conf() -> Path | None:
    """``bun.conf`` of the Stanford range scans, from ``$LOOPDIFF_DATA`` or ``../shared/data``."""
    roots = [Path(os.environ["LOOPDIFF_DATA"])] if os.environ.get("LOOPDIFF_DATA") else []
    roots.append(Path(__file__).resolve().parents[2] / "shared" / "data")
    for root in roots:
        conf = root / "bunny-scans" / "bun.conf"
        if conf.is_file():
            return conf
    return None


def _save_points(points: np.ndarray, path: Path) -> None:
    import trimesh

    cloud = trimesh.PointCloud(points)
    loopdiff.io.write_atomic(path, lambda tmp: cloud.export(tmp, file_type="ply"))


def _synthetic(out: Path, quick: bool, progress: bool) -> dict[str, Any]:
    scan = synthetic_scan(8_000 if quick else 40_000, shape="torus", seed=1)
    out.mkdir(parents=True, exist_ok=True)
    _save_points(scan.points, out / "scan.ply")
    res = fit_points(
        scan.points, faces=400 if quick else 1000, iterations=8, outdir=out, progress=progress
    )
    # Distance of the fitted limit surface to the true one, from a dense sample of the fit.
    truth = loopdiff.LoopSurface(scan.faces)
    sample, _ = res.surface.tessellate(torch.from_numpy(res.vertices), 2)
    from .projection import foot_points

    to_truth = foot_points(truth, torch.from_numpy(scan.vertices), sample).distance.numpy()
    summary = {
        "points": len(scan.points),
        "outliers": int(scan.outlier.sum()),
        "noise_relative": scan.noise / scan.diagonal,
        "control_faces": len(res.faces),
        "rms_to_points_relative": res.metrics["rms"],
        "rms_to_true_surface_relative": float(np.sqrt(np.mean(to_truth**2)) / scan.diagonal),
        "max_to_true_surface_relative": float(to_truth.max() / scan.diagonal),
        "seconds": res.metrics["seconds"],
        "status": res.metrics["status"],
    }
    save_json(summary, out / "truth.json")
    return summary


def _bunny(conf: Path, out: Path, progress: bool) -> dict[str, Any]:
    pts = load_scan(conf=conf)
    out.mkdir(parents=True, exist_ok=True)
    _save_points(pts, out / "scan.ply")
    t0 = time.perf_counter()
    res = fit_points(pts, faces=2000, outdir=out, progress=progress)
    assert res.distances is not None
    return {
        "points": len(pts),
        "control_faces": len(res.faces),
        "rms_relative_to_reference_diagonal": float(
            np.sqrt(np.mean(res.distances**2)) / BUNNY_DIAGONAL
        ),
        "rms_every_10th_point": float(np.sqrt(np.mean(res.distances[::10] ** 2)) / BUNNY_DIAGONAL),
        "seconds_with_initial_mesh": time.perf_counter() - t0,
        "status": res.metrics["status"],
    }


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m fitting.demo",
        description="loopdiff's main job: fit Loop control meshes to scans (synthetic, and the "
        "Stanford bunny where ../shared/data has it), plus the exact-evaluation pictures.",
    )
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--quick", action="store_true", help="smaller synthetic fit, no bunny")
    p.add_argument("--no-bunny", action="store_true", help="skip the bunny scan fit")
    p.add_argument("--quiet", action="store_true", help="print nothing, no progress bars")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the demo; returns the exit status."""
    args = _parser().parse_args(argv)
    out = Path(args.out)
    say = (lambda *a: None) if args.quiet else print
    progress = not args.quiet
    t_start = time.perf_counter()

    from loopdiff import demo as surface_demo

    say("1/3 exact limit surface, curvature and eigenbasis pictures ...")
    surface_demo.main(
        ["--out", str(out / "surface"), "--quiet", *(["--level", "3"] if args.quick else [])]
    )
    say("2/3 fit to a synthetic scan of a known surface ...")
    report: dict[str, Any] = {"synthetic": _synthetic(out / "synthetic", args.quick, progress)}
    conf = None if (args.quick or args.no_bunny) else bunny_conf()
    if conf is not None:
        say(f"3/3 fit to the Stanford bunny scan ({conf.parent}) ...")
        report["bunny"] = _bunny(conf, out / "bunny", progress)
    else:
        say("3/3 bunny scan: skipped (no ../shared/data/bunny-scans, or --quick/--no-bunny)")
    report["seconds"] = time.perf_counter() - t_start
    save_json(report, out / "summary.json")

    syn = report["synthetic"]
    say(f"\nloopdiff demo: outputs in {out.resolve()}  ({report['seconds']:.0f} s)")
    say("  surface/    exact evaluation: limit_over_control.png, isolines.png, curvature.png,")
    say("              eigenbasis.png, limit.ply, summary.json (checks against subdivision)")
    say(
        f"  synthetic/  {syn['control_faces']}-face fit of a noisy, holey scan of a known torus: "
        f"{syn['rms_to_true_surface_relative']:.1e} RMS from the true surface (noise "
        f"{syn['noise_relative']:.0e}) — error.png, convergence.png, limit.ply, truth.json"
    )
    if "bunny" in report:
        b = report["bunny"]
        say(
            f"  bunny/      {b['control_faces']}-face fit of {b['points']} scan points: RMS "
            f"{b['rms_every_10th_point']:.2e} of the diagonal (every 10th point; Stanford's "
            f"2k/5k-face decimations: 1.93e-3/1.08e-3) in {b['seconds_with_initial_mesh']:.0f} s "
            "— error.png, convergence.png, control.obj, limit.ply"
        )
    say("  summary.json  all numbers above")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
