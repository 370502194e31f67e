"""Fit a Loop control mesh to 12 silhouettes of Spot and check it where it was not fitted: the
IoU in 12 held-out views and the Chamfer distance to the true surface.

Silhouettes alone say nothing about concavities no view sees, and a fit can match its training
masks while being wrong between the views; held-out views and the distance to the surface that
made the masks show how much of the shape the silhouettes pinned down.

- Target: Keenan Crane's Spot (``../shared/data/meshes/spot.obj``, or
  ``$LOOPDIFF_DATA/meshes/spot.obj``; ``--data`` overrides), its texture seams merged, centred
  at the origin and scaled to a bounding-box diagonal of 1 (its up axis is +y).  Without the
  file, the limit surface of :func:`loopdiff.demo.blob_mesh` (a bumpy genus-0 shape made here)
  is the target instead.
- Views: :func:`fitting.cameras.camera_sphere` (a Fibonacci lattice of 12 cameras around the
  object, 1.5 diagonals away) for training; the same lattice rotated about the up axis
  (``seed=1``) for the held-out views, so they look from between the training directions.
- Masks: :func:`fitting.raster.hard_silhouettes` of the target mesh.
- Fit: :func:`fitting.silhouettes.fit_silhouettes` from the visual hull, coarse to fine.
- Measures, with the fitted limit surface tessellated at level 3: IoU per view (training and
  held-out), and the symmetric Chamfer distance ``(mean_a d(a, B) + mean_b d(b, A)) / 2``
  between 20,000 area-uniform samples ``a`` of the fitted surface and ``b`` of the target,
  relative to the target's bounding-box diagonal.

Usage (from the repository root)::

    python examples/silhouettes_held_out.py           # 128 x 128 masks, about a minute on 2 cores
    python examples/silhouettes_held_out.py --quick   # 48 x 48 masks, 10 steps (the test)

Writes ``out/examples/silhouettes_held_out/``: what :func:`fit_silhouettes` writes
(``control.obj``, ``limit.ply``, ``metrics.json``, ``overlays.png`` of the training views,
``convergence.png``), ``held_out_overlays.png`` and ``held_out.json`` (the numbers above).
"""

import argparse
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless

import matplotlib.pyplot as plt
import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

import loopdiff
from fitting.cameras import camera_sphere
from fitting.raster import hard_silhouettes, iou
from fitting.silhouette_outputs import overlay
from fitting.silhouettes import fit_silhouettes
from loopdiff.demo import blob_mesh
from loopdiff.io import save_json
from loopdiff.plot import save_figure

DEFAULT_DATA = (
    os.environ.get("LOOPDIFF_DATA") or Path(__file__).resolve().parents[2] / "shared/data"
)
VIEWS = 12
SAMPLES = 20_000

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--data", default=str(DEFAULT_DATA), help="folder holding meshes/spot.obj")
parser.add_argument("--size", type=int, default=128, help="mask width and height in pixels")
parser.add_argument("--quick", action="store_true", help="48 x 48 masks, one stage of 10 steps")
parser.add_argument("--out", default="out/examples/silhouettes_held_out", help="output folder")
args = parser.parse_args()

spot = Path(args.data) / "meshes" / "spot.obj"
if spot.is_file():
    target = trimesh.load(spot, process=False, force="mesh")
    target.merge_vertices(merge_tex=True, merge_norm=True)  # close the texture seams
    name, up = "Spot", (0.0, 1.0, 0.0)
else:
    vertices, faces = blob_mesh()
    points, triangles = loopdiff.LoopSurface(faces).tessellate(torch.from_numpy(vertices), 3)
    target = trimesh.Trimesh(points.numpy(), triangles.numpy(), process=False)
    name, up = "the limit surface of loopdiff.demo.blob_mesh()", (0.0, 0.0, 1.0)
    print(f"{spot} not found: fitting {name} instead (see ../shared/data/README.md)")
target.apply_translation(-target.bounds.mean(axis=0))
target.apply_scale(1.0 / np.linalg.norm(target.extents))
diagonal = float(np.linalg.norm(target.extents))  # 1, kept explicit for the measures below

size = 48 if args.quick else args.size
rig = {"radius": 1.5 * diagonal, "up": up, "image_size": (size, size)}
train_cams = camera_sphere(VIEWS, **rig)
held_cams = camera_sphere(VIEWS, seed=1, **rig)
target_v = torch.from_numpy(np.asarray(target.vertices, dtype=np.float64))
target_f = torch.from_numpy(np.asarray(target.faces, dtype=np.int64))
train_masks = hard_silhouettes(target_v, target_f, train_cams)
held_masks = hard_silhouettes(target_v, target_f, held_cams)
print(f"target: {name}, {len(target.faces)} faces; {VIEWS} + {VIEWS} views of {size}x{size}")

stages = ((1, 10),) if args.quick else ((4, 60), (2, 60), (1, 50))
result = fit_silhouettes(
    train_masks, train_cams, stages=stages, outdir=args.out, progress=not args.quick
)

# Every measure on one level-3 tessellation of the fitted limit surface, so that training and
# held-out IoU compare like with like (the fit itself renders level 1).
points, triangles = result.surface.tessellate(torch.from_numpy(result.vertices), 3)
train_iou = iou(hard_silhouettes(points, triangles, train_cams), train_masks)
held_fit = hard_silhouettes(points, triangles, held_cams)
held_iou = iou(held_fit, held_masks)

fitted = trimesh.Trimesh(points.numpy(), triangles.numpy(), process=False)
a, _ = trimesh.sample.sample_surface(fitted, SAMPLES, seed=0)
b, _ = trimesh.sample.sample_surface(target, SAMPLES, seed=1)
a_to_b = cKDTree(b).query(a)[0]
b_to_a = cKDTree(a).query(b)[0]
chamfer = 0.5 * (a_to_b.mean() + b_to_a.mean()) / diagonal

out = Path(args.out)
fig, axes = plt.subplots(2, VIEWS // 2, figsize=(2.4 * VIEWS // 2, 5.4), dpi=110)
for i, ax in enumerate(axes.ravel()):
    ax.imshow(overlay(held_masks[i].numpy(), held_fit[i].numpy()), interpolation="nearest")
    ax.set_title(f"held-out view {i}: IoU {float(held_iou[i]):.3f}", fontsize=8)
    ax.axis("off")
fig.suptitle("held-out views, target vs fitted: white both, red missed, blue spilled", fontsize=10)
fig.tight_layout()
save_figure(fig, out / "held_out_overlays.png")
report = {
    "target": name,
    "views": VIEWS,
    "image_size": size,
    "control_faces": len(result.faces),
    "train_iou": train_iou.tolist(),
    "held_out_iou": held_iou.tolist(),
    "chamfer_relative": float(chamfer),
    "fitted_to_target_relative": float(a_to_b.mean() / diagonal),
    "target_to_fitted_relative": float(b_to_a.mean() / diagonal),
    "seconds": result.metrics["seconds"],
}
save_json(report, out / "held_out.json")

print(
    f"{len(result.faces)}-face control mesh, {result.metrics['steps']} steps in "
    f"{result.metrics['seconds']:.0f} s: IoU {float(train_iou.mean()):.4f} on the training "
    f"views, held-out IoU {float(held_iou.mean()):.4f} (min {float(held_iou.min()):.4f})"
)
print(
    f"symmetric Chamfer distance {chamfer:.2e} of the bounding-box diagonal (fitted to target "
    f"{report['fitted_to_target_relative']:.2e}, target to fitted "
    f"{report['target_to_fitted_relative']:.2e})"
)
print(f"overlays (overlays.png, held_out_overlays.png) and meshes in {out}/")
