"""Export a limit surface for rendering (Blender and friends): a watertight tessellation with the
exact limit normals per vertex and the mean curvature as a vertex colour map, as OBJ, PLY and
GLB.

The normals come from the exact derivatives, so smooth shading shows the true limit surface
rather than the facets of the tessellation; the colours make curvature visible.  The curvature
of a vertex is the area-weighted mean over its triangles of the exact mean curvature at their
centroids (a sample *at* an extraordinary vertex would only give the convention there).

Usage (from the repository root)::

    python examples/export_for_rendering.py                     # a procedural blob
    python examples/export_for_rendering.py ../shared/data/meshes/spot.obj --level 2

Any triangle mesh file works: it is repaired first (``loopdiff.repair_mesh``: Spot's texture
seams are merged, for example) and must then be closed.  Writes ``out/examples/render/`` with
``limit.obj`` (``v x y z r g b`` colours, ``vn`` normals), ``limit.ply`` (normals, colours and
a float ``mean_curvature`` property) and ``limit.glb`` (normals, ``COLOR_0``).  In Blender,
import the GLB (or PLY), shade smooth, and use the colour attribute in the material.
"""

import argparse
from pathlib import Path

import matplotlib
import numpy as np
import torch

import loopdiff
from loopdiff.demo import blob_mesh
from loopdiff.plot import robust_limit
from loopdiff.tessellate import face_centroids

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("mesh", nargs="?", help="control mesh file (default: a procedural blob)")
parser.add_argument("--level", type=int, default=3, help="tessellation level (4**L per face)")
parser.add_argument("--out", default="out/examples/render", help="output folder")
args = parser.parse_args()

if args.mesh is None:
    vertices, faces = blob_mesh()
else:
    fixed = loopdiff.repair_mesh(*loopdiff.load_mesh(args.mesh))
    if not fixed.report.loop_surface_ready:
        raise SystemExit(f"{args.mesh}: not a closed mesh after repair:\n{fixed.report}")
    vertices, faces = fixed.vertices, fixed.faces
x = torch.from_numpy(vertices)
surf = loopdiff.LoopSurface(faces)
points, triangles, normals = surf.tessellate(x, args.level, return_normals=True)

# Mean curvature at the centroids of each face's 4**level triangles (same order as tessellate).
per_face = 4**args.level
face = torch.arange(surf.num_faces).repeat_interleave(per_face)
uv = torch.from_numpy(np.tile(face_centroids(args.level), (surf.num_faces, 1)))
h_triangle = surf.evaluate(x, face, uv, order=2).mean_curvature.numpy()
p = points.numpy()[triangles.numpy()]
area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1) / 2
corner = triangles.numpy().reshape(-1)
weight = np.bincount(corner, np.repeat(area, 3), minlength=len(points))
h_vertex = np.bincount(corner, np.repeat(area * h_triangle, 3), minlength=len(points)) / weight

# Colours: a diverging map symmetric about the median curvature (so a sphere-like shape is not
# all one colour), clipped at the 98th percentile of the deviations.
centre = float(np.median(h_vertex))
limit = robust_limit(h_vertex - centre)
cmap = matplotlib.colormaps["RdBu_r"]
colors = (cmap(0.5 + 0.5 * np.clip((h_vertex - centre) / limit, -1, 1)) * 255).astype(np.uint8)

mesh = loopdiff.to_trimesh(points, triangles, normals)
mesh.visual.vertex_colors = colors
mesh.vertex_attributes["mean_curvature"] = h_vertex.astype(np.float32)  # PLY keeps it
out = Path(args.out)
for suffix in ("obj", "ply", "glb"):
    path = loopdiff.save_mesh(mesh, out / f"limit.{suffix}")
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
print(
    f"{len(points)} vertices, {len(triangles)} triangles (level {args.level}); mean curvature "
    f"{h_vertex.min():.3g} .. {h_vertex.max():.3g}, colours centred on {centre:.3g} ± {limit:.3g}"
)
