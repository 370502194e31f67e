"""Sharp creases and open boundaries: the same control mesh smooth, creased and opened.

A CAD-like control mesh (by default a twice-split box; or any mesh file, e.g.
``../shared/data/meshes/fandisk.obj``) is evaluated three ways:

* smooth (plain Loop): the box becomes a rounded blob;
* with its feature lines tagged as infinitely sharp creases (``loopdiff.tag_creases``, edges
  whose dihedral angle exceeds ``--angle``): the limit keeps them; crease curves are cubic
  B-splines of the crease polygons and corners are interpolated;
* opened (the faces of one side removed): the boundary is the cubic B-spline of the boundary
  polygon (OpenSubdiv's ``VTX_BOUNDARY_EDGE_ONLY``).

Every evaluation is exact, right up to the corner and boundary vertices.  Writes
``out/examples/creases/{smooth,creased,open}.ply`` (limit tessellations with exact normals) and
``creases.png``, and prints how far the creased limit's crease points are from their B-spline
mask ``(q₀ + 4p + q₁)/6`` (zero up to round-off: the check is independent of the evaluator).

Usage (from the repository root)::

    python examples/creases_and_boundaries.py
    python examples/creases_and_boundaries.py ../shared/data/meshes/fandisk.obj --level 2
"""

import argparse
from pathlib import Path

import numpy as np
import torch
import trimesh

import loopdiff

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("mesh", nargs="?", help="control mesh file (default: a split box)")
parser.add_argument("--angle", type=float, default=30.0, help="crease threshold (degrees)")
parser.add_argument("--level", type=int, default=3, help="tessellation level (4**L per face)")
parser.add_argument("--out", default="out/examples/creases", help="output folder")
args = parser.parse_args()

if args.mesh is None:
    box = trimesh.creation.box()
    v, f = trimesh.remesh.subdivide(*trimesh.remesh.subdivide(box.vertices, box.faces))
    v, f = np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)
else:
    v, f = loopdiff.load_mesh(args.mesh)
out = Path(args.out)
x = torch.from_numpy(v)

edges, sharpness = loopdiff.tag_creases(v, f, args.angle)
surfaces = {
    "smooth": (loopdiff.LoopSurface(f, len(v)), f),
    "creased": (loopdiff.LoopSurface(f, len(v), creases=(edges, sharpness)), f),
}
# Open it: drop the faces on the side facing +z (the box's top, or the part above the centre).
normal = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
top = normal[:, 2] / np.linalg.norm(normal, axis=1) > 0.9
f_open = f[~top] if top.any() and not top.all() else f[v[f].mean(1)[:, 2] < v[:, 2].mean()]
surfaces["open"] = (loopdiff.LoopSurface(f_open, len(v)), f_open)

meshes = {}
for name, (surf, _faces) in surfaces.items():
    pts, tris, nrm = surf.tessellate(x, args.level, return_normals=True)
    meshes[name] = (pts.numpy(), tris.numpy())
    path = loopdiff.save_mesh(loopdiff.to_trimesh(pts, tris, nrm), out / f"{name}.ply")
    print(f"{name:8s}: {len(tris):7d} triangles -> {path}")

# Independent check: a crease vertex's limit is the B-spline mask of its crease neighbours.
chain: dict[int, list[int]] = {}
for a, b in edges:
    chain.setdefault(int(a), []).append(int(b))
    chain.setdefault(int(b), []).append(int(a))
crease = [i for i, n in chain.items() if len(n) == 2]
if crease:
    limit = surfaces["creased"][0].limit_points(x).numpy()
    mask = np.array([v[chain[i][0]] + 4 * v[i] + v[chain[i][1]] for i in crease]) / 6
    diag = np.linalg.norm(v.max(0) - v.min(0))
    err = np.abs(limit[crease] - mask).max() / diag
    print(
        f"{len(edges)} crease edges, {len(crease)} crease vertices: "
        f"max |limit - B-spline mask| = {err:.1e} of the diagonal"
    )

from loopdiff.plot import new_figure, plot_limit_surface, save_figure  # noqa: E402

fig, axes = new_figure(ncols=3, size=(13.0, 4.6), dpi=100)
for ax, (name, (pts, tris)) in zip(axes, meshes.items(), strict=True):
    plot_limit_surface(pts, tris, ax=ax, title=name, cull=name != "open", zoom=1.0)
print(f"picture -> {save_figure(fig, out / 'creases.png')}")
