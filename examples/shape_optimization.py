"""Shape optimization through the exact derivatives: minimize the area of a Loop limit surface at
fixed enclosed volume, starting from a lumpy blob, and check that the optimum has constant mean
curvature (a sphere, as far as a Loop surface can be one).

Area and volume are integrals over the limit surface, computed by quadrature in every face's
parameter domain from the exact first derivatives: ``dA = |du × dv| du dv`` and, by the
divergence theorem, ``V = (1/3) ∫ x · (du × dv) du dv``.  The quadrature parameters are fixed,
so ``du`` and ``dv`` are sparse maps of the control points (``basis_map``), built once; autograd
gives the gradients.  The volume is kept exactly by gradient projection: each step follows the
area gradient with its volume component removed, then a Newton step along the volume gradient
restores the volume.

Lagrange's condition at the optimum, ``∇A = λ ∇V``, says that the mean curvature is constant;
the exact second derivatives check it.

Run: ``python examples/shape_optimization.py`` (writes ``out/examples/shape_optimization/``).
"""

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless

import numpy as np
import torch
import trimesh

import loopdiff
from loopdiff import plot
from loopdiff.tessellate import face_centroids

# Small sparse products: one thread is much faster than several competing for a busy CPU
# (measured here: 0.16 ms against 7 ms per product on a loaded 2-core machine).
torch.set_num_threads(1)
OUT = Path("out/examples/shape_optimization")
STEPS = 150
DT = 0.02  # flow time per step (the shape's size is about 1)


def quadrature(num_faces, split):
    """``(face, uv, weight)``: Radon's 7-point rule (exact for degree 5) on each of ``split``
    (1 or 4) sub-triangles of every face; weights sum to the parameter area 1/2 per face.

    No point lies on a corner, where second derivatives follow a convention.
    """
    r = math.sqrt(15)
    a, b = (6 - r) / 21, (6 + r) / 21
    bary = np.array([[1 / 3] * 2, [a, a], [1 - 2 * a, a], [a, 1 - 2 * a], [b, b], [1 - 2 * b, b]])
    bary = np.vstack([bary, [b, 1 - 2 * b]])
    weight = np.r_[9 / 40, [(155 - r) / 1200] * 3, [(155 + r) / 1200] * 3] / 2 / split
    corners = np.array([[[0, 0], [2, 0], [0, 2]]]) / 2
    if split == 4:  # three corner triangles and the middle one
        corners = np.array([[[0, 0], [1, 0], [0, 1]], [[1, 0], [2, 0], [1, 1]]]) / 2
        corners = np.concatenate([corners, [[[0, 0.5], [0.5, 0.5], [0, 1]]]])
        corners = np.concatenate([corners, [[[0.5, 0.5], [0, 0.5], [0.5, 0]]]])
    c0, e1, e2 = corners[:, None, 0], corners[:, None, 1], corners[:, None, 2]
    local = (c0 + bary[None, :, :1] * (e1 - c0) + bary[None, :, 1:] * (e2 - c0)).reshape(-1, 2)
    face = torch.arange(num_faces).repeat_interleave(len(local))
    uv = torch.from_numpy(np.tile(local, (num_faces, 1)))
    return face, uv, torch.from_numpy(np.tile(weight, split * num_faces))


# A lumpy blob: an icosphere pushed in and out by a few low-frequency bumps.
sphere = trimesh.creation.icosphere(subdivisions=2)
p = np.asarray(sphere.vertices)
bumps = 0.25 * p[:, 0] * p[:, 1] + 0.3 * np.sin(3 * p[:, 2]) + 0.2 * p[:, 0] ** 2
x0 = torch.tensor(p * (1 + bumps)[:, None] * [1.3, 1.0, 0.8])
surf = loopdiff.LoopSurface(sphere.faces)
nf = surf.num_faces

face, uv, w = quadrature(nf, split=1)
du_map, dv_map, x_map = (surf.basis_map(face, uv, d) for d in ("du", "dv", "position"))


def area_volume(x):
    """Area and enclosed volume of the limit surface of control points ``x`` ``(V, 3)``."""
    n = torch.linalg.cross(du_map @ x, dv_map @ x)  # n dA per du dv
    return (w * n.norm(dim=1)).sum(), (w * (x_map @ x * n).sum(1)).sum() / 3


def report(name, x):
    """Area, volume and the spread of the exact mean curvature, on a finer quadrature."""
    face4, uv4, w4 = quadrature(nf, split=4)
    res = surf.evaluate(x, face4, uv4, order=2)
    n = torch.linalg.cross(res.du, res.dv)
    area = (w4 * n.norm(dim=1)).sum().item()
    volume = ((w4 * (res.position * n).sum(1)).sum() / 3).item()
    h, da = res.mean_curvature, w4 * n.norm(dim=1)
    mean_h = (da * h).sum() / da.sum()
    spread = ((da * (h - mean_h) ** 2).sum() / da.sum()).sqrt() / mean_h.abs()
    quotient = 36 * math.pi * volume**2 / area**3  # 1 for a sphere, < 1 for any other shape
    print(
        f"{name:6s}  area {area:.5f}  volume {volume:.5f}  isoperimetric quotient {quotient:.4f}"
        f"  RMS(H - mean H) / |mean H| {spread.item():.3f}"
    )
    return quotient


# Mass-lumped metric: each control point weighted by a third of the area of its control
# triangles, so that a step of DT moves the surface at about its mean-curvature-flow speed.
tri = x0[surf.faces]
third = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]).norm(dim=1) / 6
corner_vertex = torch.from_numpy(surf.faces).reshape(-1)
mass = torch.zeros(len(x0), dtype=x0.dtype).index_add_(0, corner_vertex, third.repeat_interleave(3))
mass = mass[:, None]


def restore_volume(x, target):
    """One Newton step onto ``V(x) = target`` along the (metric) volume gradient."""
    volume = area_volume(x)[1]
    g = torch.autograd.grad(volume, x)[0]
    with torch.no_grad():
        x += (target - volume.item()) * (g / mass) / (g * g / mass).sum()


target = area_volume(x0)[1].item()
before = report("before", x0)
x = x0.clone().requires_grad_(True)
for _ in range(STEPS):
    area, volume = area_volume(x)
    g_area = torch.autograd.grad(area, x, retain_graph=True)[0] / mass
    g_volume = torch.autograd.grad(volume, x)[0]
    with torch.no_grad():
        # The area gradient without its volume component (orthogonal in the lumped metric).
        along = (g_area * g_volume).sum() / (g_volume * g_volume / mass).sum()
        x -= DT * (g_area - along * g_volume / mass)
    restore_volume(x, target)
restore_volume(x, target)
x = x.detach()
after = report("after", x)
change = area_volume(x)[1].item() / target - 1
print(f"relative volume change on the quadrature of the constraint: {change:.1e}")

# Pictures coloured by the exact mean curvature at each triangle's centroid (never a corner).
level = 2
centroid_face = torch.arange(nf).repeat_interleave(4**level)
centroid_uv = torch.from_numpy(np.tile(face_centroids(level), (nf, 1)))
limit = 1.5 * abs(surf.evaluate(x, centroid_face, centroid_uv, order=2).mean_curvature).mean()
fig, axes = plot.new_figure(ncols=2, size=(12, 6), dpi=100)
for ax, xs, name, quotient in ((axes[0], x0, "before", before), (axes[1], x, "after", after)):
    pts, tris, nrm = surf.tessellate(xs, level, return_normals=True)
    h = surf.evaluate(xs, centroid_face, centroid_uv, order=2).mean_curvature
    loopdiff.save_mesh(loopdiff.to_trimesh(pts, tris, nrm), OUT / f"limit_{name}.ply")
    loopdiff.save_mesh(loopdiff.to_trimesh(xs, surf.faces), OUT / f"control_{name}.obj")
    plot.plot_limit_surface(
        pts,
        tris,
        ax=ax,
        normals=nrm,
        color_by=h,
        vmin=-2 * limit.item(),
        vmax=0.0,
        cmap="viridis",
        control=(xs, surf.faces),
        title=f"{name}: isoperimetric quotient {quotient:.4f}",
        colorbar_label="mean curvature H",
    )
path = plot.save_figure(fig, OUT / "shape_optimization.png")
print(f"wrote {path} and the control and limit meshes (before/after) in {OUT}/")
print(f"isoperimetric quotient {before:.4f} -> {after:.4f}")
