"""What ``loopdiff fit-points MESH`` fits: a mesh file's vertices and samples of its faces.

For every mesh of ``shared/data/meshes``: the command line's default data (the file's vertices
and ``fitting.scans.AUTO_MESH_SAMPLES`` area-uniform samples of its faces,
``fitting.load_scan(path, mesh_samples="auto")``) against its vertices alone
(``--mesh-samples 0``), each fitted by ``fit_points`` with its defaults at 2,000 faces (500
where 2,000 would be more than 60 % of the mesh's own, as in ``fit_meshes.py``), against the
quadric decimation of the mesh to the same face count (in the mesh's own units, and at a
well-conditioned scale: ``fit_meshes.decimations``).  Fits and decimations are scored twice,
relative to the diagonal of the mesh's vertices: at the mesh's vertices (exact foot points on
the limit surface, exact point-to-triangle distances for the decimation) and on 50,000 other
area samples of its surface (seed 7), which see the surface between the vertices.

Prints a table and writes ``benchmarks/results/fit_mesh_files.json``.  Each fit runs in a fresh
subprocess.  Skips (with a message) when ``shared/data/meshes`` is absent.

Usage: ``python benchmarks/fit_mesh_files.py [--quick]`` (``--quick``: Spot and fandisk).
"""

from __future__ import annotations

import time

import numpy as np
from _cases import machine, main_or_child, relative_rms, run_case, save_report
from fit_meshes import _MAX_FRACTION, MESHES, _mesh, decimations, mesh_names

from fitting.scans import AUTO_MESH_SAMPLES

#: Samples of each surface that score the fits between the vertices.
SCORE_SAMPLES = 50_000


def _face_count(mesh_faces: int) -> int:
    """2,000, or 500 where 2,000 is more than ``_MAX_FRACTION`` of the mesh's faces."""
    return 2000 if _MAX_FRACTION * mesh_faces >= 2000 else 500


def case(spec: dict) -> dict:
    """One mesh, one choice of data (``mesh_samples``: "auto" or 0), fitted and scored."""
    import torch
    import trimesh

    import fitting

    mesh = _mesh(spec["name"])
    pts = fitting.load_scan(MESHES / f"{spec['name']}.obj", mesh_samples=spec["mesh_samples"])
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    other = trimesh.sample.sample_surface(mesh, SCORE_SAMPLES, seed=7)[0]
    other = np.asarray(other, dtype=np.float64)
    diag = float(np.linalg.norm(verts.max(0) - verts.min(0)))
    decs = decimations(mesh, spec["faces"])
    t0 = time.perf_counter()
    res = fitting.fit_points(pts, faces=spec["faces"])
    seconds = time.perf_counter() - t0
    x = torch.from_numpy(res.vertices)

    def fit_rms(q: np.ndarray) -> float:
        foot = fitting.foot_points(res.surface, x, torch.from_numpy(q))
        return relative_rms(foot.distance.numpy(), diag)

    def decimation_rms(kind: str, q: np.ndarray) -> float:
        return relative_rms(trimesh.proximity.closest_point(decs[kind], q)[1], diag)

    return {
        "mesh_samples": spec["mesh_samples"],
        "points": len(pts),
        "vertices": len(verts),
        "faces": spec["faces"],
        "fit_faces": len(res.faces),
        "decimation_faces": len(decs["native"].faces),
        "scaled_decimation_faces": len(decs["scaled"].faces),
        "seconds": seconds,
        # "decimation_*": in the mesh's own units; "scaled_decimation_*": well-conditioned.
        "decimation_rms_vertices": decimation_rms("native", verts),
        "decimation_rms_surface": decimation_rms("native", other),
        "scaled_decimation_rms_vertices": decimation_rms("scaled", verts),
        "scaled_decimation_rms_surface": decimation_rms("scaled", other),
        "fit_rms_vertices": fit_rms(verts),
        "fit_rms_surface": fit_rms(other),
        "creases": res.metrics["creases"],
        "sharp_features": res.metrics["sharp_features"],
    }


def main() -> None:
    args = main_or_child(__doc__.splitlines()[0], "Spot and fandisk only", case)
    if args is None:
        return
    names = mesh_names(args.quick)
    if names is None:
        return
    report: dict = {
        "auto_mesh_samples": AUTO_MESH_SAMPLES,
        "score_samples": SCORE_SAMPLES,
        "machine": machine(),
        "meshes": {},
    }
    print(
        f"RMS at the mesh's vertices / on {SCORE_SAMPLES} other samples of its surface; "
        f"'auto': vertices + {AUTO_MESH_SAMPLES} area samples (the command line's default)\n"
        f"{'mesh':15s} {'faces':>5s}  {'decimation':>19s}  {'fit, auto':>19s}  "
        f"{'fit/dec':>11s}  {'fit, vertices':>19s}  {'fit/dec':>11s}  {'time':>11s}  "
        f"{'scaled decimation':>19s}  {'fit/scaled, auto':>16s}"
    )
    for name in names:
        if not (MESHES / f"{name}.obj").exists():
            print(f"{name}: not found, skipped")
            continue
        faces = _face_count(len(_mesh(name).faces))
        rows = {
            key: run_case(
                __file__,
                "--child",
                spec := {"name": name, "faces": faces, "mesh_samples": samples},
                str(spec),
            )
            for key, samples in (("auto", "auto"), ("vertices", 0))
        }
        report["meshes"][name] = rows
        d = rows["auto"]
        line = f"{name:15s} {faces:5d}  "
        line += f"{d['decimation_rms_vertices']:.2e} / {d['decimation_rms_surface']:.2e}"
        for r in rows.values():
            rv = r["fit_rms_vertices"] / r["decimation_rms_vertices"]
            rs = r["fit_rms_surface"] / r["decimation_rms_surface"]
            line += f"  {r['fit_rms_vertices']:.2e} / {r['fit_rms_surface']:.2e}"
            line += f"  {rv:5.2f} / {rs:5.2f}"
        line += f"  {rows['auto']['seconds']:4.0f} / {rows['vertices']['seconds']:3.0f} s"
        line += f"  {d['scaled_decimation_rms_vertices']:.2e} / "
        line += f"{d['scaled_decimation_rms_surface']:.2e}"
        line += f"  {d['fit_rms_vertices'] / d['scaled_decimation_rms_vertices']:5.2f} / "
        line += f"{d['fit_rms_surface'] / d['scaled_decimation_rms_surface']:5.2f}"
        print(line, flush=True)
    out = save_report(report, __file__, args.quick)
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
