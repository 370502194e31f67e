"""Fitting benchmark on meshes: ``fitting.fit_points`` against quadric decimation, same faces.

For every mesh of ``shared/data/meshes`` (Spot with its texture seams merged): 100,000 points
sampled uniformly on its surface (trimesh, seed 0, no added noise), the initial control mesh
built from the points (``fitting.initial_mesh``) with 500, 2,000 and 5,000 faces (those up to
60 % of the mesh's own), ``fit_points`` with its defaults, against
the quadric decimation (trimesh + fast-simplification) of the mesh itself to the same face count,
twice (``_cases.quadric_decimations``): in the mesh's own units (``decimation_*``, the protocol
of ``../shared/data/README.md``) and at a well-conditioned scale (``scaled_decimation_*``,
``fitting.decimation``; fast-simplification's error thresholds are absolute, so the first is
worse for small meshes).  All are scored on the same every-10th point: RMS point-to-surface
distance (exact foot points on the limit surface; exact point-to-triangle distances for the
decimation), relative to the points' bounding-box diagonal.  The decimation sees the true mesh,
the fit only the points. The other direction is scored too (``*_reverse_rms``): 20,000
area-uniform samples of each surface (the fit's limit surface tessellated at level 2) to the true
mesh, which sees surface where there is none (an open fit's boundary overhanging the data's).
``fit_points``' default ``creases="auto"`` tests the points for sharp feature lines
(``fitting.sharp_features``) and, where it finds them, makes the initial mesh's edges sharper
than 40° creases; each fit where it did (fandisk, a CAD part) is also run smooth
(``creases=None``), to show what the creases gave.  Meshes whose points enclose no volume (one
open sheet, an open shell of many parts) get ``fitting.initial_mesh``'s error; that is
reported, not hidden.

Prints a table and writes ``benchmarks/results/fit_meshes.json``.  Each fit runs in a fresh
subprocess.  Skips (with a message) when ``shared/data/meshes`` is absent.

Usage: ``python benchmarks/fit_meshes.py [--quick]`` (``--quick``: Spot and fandisk, 2,000
faces).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from _cases import (
    limit_mesh,
    machine,
    main_or_child,
    quadric_decimations,
    relative_rms,
    reverse_distances,
    run_case,
    save_report,
    score_decimations,
)

HERE = Path(__file__).resolve().parent
MESHES = HERE.parents[1] / "shared" / "data" / "meshes"
NAMES = ("spot", "fandisk", "teapot", "suzanne", "stanford-bunny", "beetle", "alligator")
FACES = (500, 2000, 5000)
#: A face count is run only up to this fraction of the mesh's own faces (a "decimation" to
#: more faces than the mesh has is the mesh itself).
_MAX_FRACTION = 0.6
POINTS = 100_000


def mesh_names(quick: bool) -> tuple[str, ...] | None:
    """The meshes a run covers (Spot and fandisk with ``--quick``); None, after saying so,
    where ``shared/data/meshes`` is absent."""
    if not MESHES.exists():
        print(f"skipped: {MESHES} not found (see ../shared/data)")
        return None
    return ("spot", "fandisk") if quick else NAMES


def _mesh(name: str):
    import trimesh

    mesh = trimesh.load(MESHES / f"{name}.obj", process=False, force="mesh")
    if name == "spot":
        mesh.merge_vertices(merge_tex=True)  # texture seams, ../shared/data/README.md
    return mesh


def decimations(mesh, faces: int) -> dict:
    """The baselines (:func:`_cases.quadric_decimations`: ``"native"`` and ``"scaled"``) of
    ``mesh`` (a ``trimesh.Trimesh``, merged and cleaned by trimesh first) to about ``faces``
    faces."""
    import trimesh

    clean = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    return quadric_decimations(clean.vertices, clean.faces, faces)


def case(spec: dict) -> dict:
    """One mesh at one face count: decimation and fit, scored on the same points."""
    import warnings

    import trimesh

    import fitting

    mesh = _mesh(spec["name"])
    pts = np.asarray(trimesh.sample.sample_surface(mesh, POINTS, seed=0)[0], dtype=np.float64)
    diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    probe = pts[::10]
    truth = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)

    def to_truth(x: np.ndarray) -> np.ndarray:
        return trimesh.proximity.closest_point(truth, x)[1]

    out: dict = {"mesh_faces": len(mesh.faces), "faces": spec["faces"]}
    out.update(score_decimations(decimations(mesh, spec["faces"]), probe, diag, to_truth))
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            res = fitting.fit_points(pts, faces=spec["faces"], creases=spec["creases"])
        except (ValueError, RuntimeError) as err:
            out.update(
                {"error": f"{type(err).__name__}: {err}", "seconds": time.perf_counter() - t0}
            )
            return out
    assert res.distances is not None
    out.update(
        {
            "fit_faces": len(res.faces),
            "fit_rms": float(np.sqrt(np.mean(res.distances[::10] ** 2)) / diag),
            "seconds": time.perf_counter() - t0,
            "fit_reverse_rms": relative_rms(reverse_distances(*limit_mesh(res), to_truth), diag),
            "init_seconds": res.metrics["init_seconds"],
            "iterations": res.metrics["iterations"],
            "creases": res.metrics["creases"],
            "sharp_features": res.metrics["sharp_features"],
            "warnings": sorted(
                {str(w.message)[:160] for w in caught if w.category is RuntimeWarning}
            ),
        }
    )
    return out


def _print_row(label: str, faces: int, r: dict) -> None:
    dec = f"{r['decimation_rms']:10.3e} {r['scaled_decimation_rms']:10.3e}"
    if "error" in r:
        print(f"{label:15s} {faces:5d}  {dec}  error  {r['seconds']:5.1f}s  {r['error'][:70]}")
        return
    ratio = r["fit_rms"] / r["decimation_rms"]
    scaled = r["fit_rms"] / r["scaled_decimation_rms"]
    print(
        f"{label:15s} {faces:5d}  {dec}  {r['fit_rms']:9.3e}  {ratio:5.2f} {scaled:6.2f}  "
        f"{r['seconds']:5.1f}s  {r['decimation_reverse_rms']:9.3e} / "
        f"{r['scaled_decimation_reverse_rms']:9.3e} / {r['fit_reverse_rms']:9.3e}"
    )


def main() -> None:
    args = main_or_child(__doc__.splitlines()[0], "Spot and fandisk at 2,000 faces", case)
    if args is None:
        return
    names = mesh_names(args.quick)
    if names is None:
        return
    counts = (2000,) if args.quick else FACES
    report: dict = {
        "points": POINTS,
        "machine": machine(),
        "meshes": {},
    }
    print(
        f"{'mesh':15s} {'faces':>5s}  {'decimation':>10s} {'scaled':>10s}  {'fit':>9s}  "
        f"{'ratio':>5s} {'scaled':>6s}  {'time':>6s}  surface to data: decimation / scaled / fit"
    )
    for name in names:
        if not (MESHES / f"{name}.obj").exists():
            print(f"{name}: not found, skipped")
            continue
        mesh_faces = len(_mesh(name).faces)
        rows = {}
        for n in counts:
            if n > _MAX_FRACTION * mesh_faces:
                continue
            spec = {"name": name, "faces": n, "creases": "auto"}
            r = rows[str(n)] = run_case(__file__, "--child", spec, str(spec))
            _print_row(name + (" (creased)" if r.get("creases") else ""), n, r)
            if r.get("creases"):  # sharp features found: what a smooth fit would have scored
                spec = {"name": name, "faces": n, "creases": None}
                r = rows[f"{n}_smooth"] = run_case(__file__, "--child", spec, str(spec))
                _print_row(f"{name} smooth", n, r)
        report["meshes"][name] = rows
    out = save_report(report, __file__, args.quick)
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
