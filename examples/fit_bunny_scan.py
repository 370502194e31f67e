"""Fit a Loop control mesh to the Stanford bunny's raw range scans and measure how close its
limit surface comes to the points (or, without the data, to a synthetic scan of a known shape).

The ten registered scans of ``bun.conf`` (362,272 points with noise, overlaps and holes) are
merged by :func:`fitting.load_scan`; :func:`fitting.fit_points` builds a 2,000-face control mesh
from them and alternates exact foot points on the limit surface with a solve for the control
vertices.  The RMS point-to-limit-surface distance is reported relative to the 0.2502 m
bounding-box diagonal of Stanford's reconstruction, on all points and on every 10th point (the
protocol of ``../shared/data/README.md``, where Stanford's own 2,000-face decimation scores
1.93e-3).

The scans are looked for in ``--data`` (default: ``$LOOPDIFF_DATA``, else ``../shared/data``
beside the repository).  Without them the example fits
:func:`fitting.synthetic.synthetic_scan` (a noisy, holey scan of a genus-1 Loop surface made
here) instead and says so.

Usage (from the repository root)::

    python examples/fit_bunny_scan.py            # a few minutes on 2 cores
    python examples/fit_bunny_scan.py --quick    # a small fit in seconds (what the test runs)

Writes ``out/examples/fit_bunny_scan/``: ``control.obj``/``.ply``, ``limit.ply`` (exact
normals), ``metrics.json``, ``convergence.png`` and ``error.png`` (the limit surface coloured by
the distance to the points).
"""

import argparse
import os
import time
from pathlib import Path

import numpy as np

import fitting
from fitting.synthetic import synthetic_scan

#: Bounding-box diagonal of Stanford's reconstruction, the reference length of the protocol.
BUNNY_DIAGONAL = 0.2502
DEFAULT_DATA = (
    os.environ.get("LOOPDIFF_DATA") or Path(__file__).resolve().parents[2] / "shared/data"
)

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--data", default=str(DEFAULT_DATA), help="folder holding bunny-scans/")
parser.add_argument(
    "--quick", action="store_true", help="few points, faces and iterations (seconds, not minutes)"
)
parser.add_argument("--out", default="out/examples/fit_bunny_scan", help="output folder")
args = parser.parse_args()

conf = Path(args.data) / "bunny-scans" / "bun.conf"
if conf.is_file():
    points = fitting.load_scan(conf=conf)
    reference, name = BUNNY_DIAGONAL, f"the Stanford bunny scan ({conf})"
    what = "the 0.2502 m diagonal"
else:
    scan = synthetic_scan(1_500 if args.quick else 40_000, shape="torus", seed=1)
    points, reference = scan.points, scan.diagonal
    name = "a synthetic scan of a known torus-like surface"
    what = "the clean surface's diagonal"
    print(f"{conf} not found: fitting {name} instead (see ../shared/data/README.md)")
print(f"{len(points)} points from {name}")

# --quick: a coarse mesh and a small subset; adam, because the default Gauss-Newton solver
# spends about 10 s compiling with jax before its first step.
settings = {"faces": 200, "iterations": 2, "sample": 1_000, "method": "adam"} if args.quick else {}
t0 = time.perf_counter()
result = fitting.fit_points(points, outdir=args.out, progress=not args.quick, **settings)
seconds = time.perf_counter() - t0
scan_diagonal = float(result.metrics["diagonal"])

assert result.distances is not None  # fit_points always measures every point at the end
rms = np.sqrt(np.mean(result.distances**2)) / reference
rms_10th = np.sqrt(np.mean(result.distances[::10] ** 2)) / reference
print(
    f"{len(result.faces)}-face control mesh in {seconds:.0f} s ({result.metrics['status']}): "
    f"RMS distance {rms:.2e} of {what} (every 10th point: {rms_10th:.2e})"
)
if abs(reference / scan_diagonal - 1) > 1e-3:  # stray points stretch the points' bounding box
    print(
        "(metrics.json and the pictures are relative to the bounding-box diagonal of the "
        f"points themselves, {scan_diagonal:.4g}, stray points included)"
    )
print(f"pictures (convergence.png, error.png) and meshes in {Path(args.out)}/")
