"""What the benchmark scripts share: one case in a fresh interpreter, and its peak memory.

Each case runs in its own Python process so that its peak resident memory (``getrusage``) is its
own and no cache (JIT, tables) carries over from an earlier case.  Not a benchmark itself:
``make bench`` skips files whose names start with ``_``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

#: Where the benchmarks write their JSON and pictures.
RESULTS = Path(__file__).resolve().parent / "results"


def run_case(script: str, flag: str, spec: dict, label: str) -> object:
    """Run ``script flag JSON(spec)`` in a fresh interpreter; its result is the JSON on the last
    line of its stdout.  A failing case prints its stderr and raises RuntimeError."""
    cmd = [sys.executable, script, flag, json.dumps(spec)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        raise RuntimeError(f"case {label} failed (exit {proc.returncode}), see above")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MB (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main_or_child(
    description: str, quick_help: str, case: Callable[[dict], object]
) -> argparse.Namespace | None:
    """Parse ``--quick`` and the hidden ``--child JSON``.  A child runs ``case(spec)``, prints
    its JSON result (what :func:`run_case` reads) and gets None; the parent gets its args."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--quick", action="store_true", help=quick_help)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(case(json.loads(args.child))))
        return None
    return args


def save_report(report: dict, script: str, quick: bool) -> Path:
    """Write ``report`` atomically to ``results/<script's name>.json`` (``..._quick.json`` for
    ``--quick``, so that a quick run keeps the full results) and return the path."""
    from loopdiff.io import save_json

    out = RESULTS / f"{Path(script).stem}{'_quick' if quick else ''}.json"
    save_json(report, out)  # atomic; makes the folder
    return out


def machine() -> dict[str, object]:
    """The machine a benchmark ran on, for its JSON (the load average tells how busy it was)."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "load_average_at_start": os.getloadavg(),
    }


#: Area-uniform samples per surface for the reverse (surface-to-data) distance.
REVERSE_SAMPLES = 20_000


def reverse_distances(vertices, faces, to_data: Callable, seed: int = 0):
    """``(REVERSE_SAMPLES,)`` distances from area-uniform samples of the triangle mesh
    ``(vertices, faces)`` to the data (``to_data(points) -> distances``).

    The data-to-surface RMS that the benchmarks report cannot see surface where there is no data
    (an open fit whose boundary overhangs the data's, a bridged hole): this direction can.
    """
    import numpy as np
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices), np.asarray(faces), process=False)
    pts = trimesh.sample.sample_surface(mesh, REVERSE_SAMPLES, seed=seed)[0]
    return np.asarray(to_data(np.asarray(pts)))


def relative_rms(distances, diag: float) -> float:
    """RMS of ``distances`` relative to the diagonal ``diag``."""
    import numpy as np

    return float(np.sqrt(np.mean(np.asarray(distances) ** 2)) / diag)


def limit_mesh(result, level: int = 2):
    """``(points, triangles)`` of a fit's limit surface, ``4**level`` triangles per face."""
    import torch

    pts, tris = result.surface.tessellate(torch.from_numpy(result.vertices), level)
    return pts.numpy(), tris.numpy()


def score_decimations(decs: dict, probe, diag: float, to_data: Callable, median: bool = False):
    """``{"decimation_faces", "decimation_rms", ["decimation_median",]
    "decimation_reverse_rms", "scaled_decimation_..."}`` of :func:`quadric_decimations`'
    ``decs``: RMS (and median) of the ``probe`` points' exact distances to each, relative to
    ``diag``, and the reverse RMS (:func:`reverse_distances` to ``to_data``).  The native one
    keeps the keys of earlier runs (``decimation_*``)."""
    import numpy as np
    import trimesh

    out: dict = {}
    for kind, dec in decs.items():
        key = "decimation" if kind == "native" else "scaled_decimation"
        d_dec = trimesh.proximity.closest_point(dec, probe)[1]
        out[f"{key}_faces"] = len(dec.faces)
        out[f"{key}_rms"] = float(np.sqrt(np.mean(d_dec**2)) / diag)
        if median:
            out[f"{key}_median"] = float(np.median(d_dec) / diag)
        out[f"{key}_reverse_rms"] = relative_rms(
            reverse_distances(dec.vertices, dec.faces, to_data), diag
        )
    return out


def quadric_decimations(vertices, faces, count: int) -> dict:
    """The baselines: the quadric decimation of the mesh ``(vertices, faces)`` to about
    ``count`` faces, as ``{"native": trimesh.Trimesh, "scaled": trimesh.Trimesh}``.

    ``native`` runs ``fast_simplification`` on the mesh in its own units. This is what trimesh's
    ``simplify_quadric_decimation`` does, and it is the protocol of ``../shared/data/README.md``
    and of the issue's reference figures.  ``scaled`` runs it at a well-conditioned scale
    (:func:`fitting.decimation.quadric_decimation`). Its absolute error thresholds then order
    the collapses, which they do not at a diagonal of ~0.25 (the Stanford meshes in metres).
    So ``scaled`` is the stronger baseline, and the fair one.
    """
    import fast_simplification
    import numpy as np
    import trimesh

    from fitting.decimation import quadric_decimation

    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces)
    vn, fn = fast_simplification.simplify(v, f, target_reduction=1.0 - count / len(f))
    vs, fs = quadric_decimation(v, f, count)
    return {
        "native": trimesh.Trimesh(vn, fn, process=False),
        "scaled": trimesh.Trimesh(vs, fs, process=False),
    }
