"""Quick start: evaluate an exact Loop limit surface, its normals and curvature, and export it.

Run: ``python examples/quickstart.py`` (writes ``out/examples/limit.ply``).
"""

import torch
import trimesh

import loopdiff

mesh = trimesh.creation.icosphere(subdivisions=1)  # any closed, manifold triangle mesh
surf = loopdiff.LoopSurface(mesh.faces)  # topology only; an nn.Module
x = torch.tensor(mesh.vertices, requires_grad=True)  # (V, 3) control points

face = torch.randint(0, len(mesh.faces), (1000,))
uv = torch.distributions.Dirichlet(torch.ones(3)).sample((1000,))[:, 1:].double()
res = surf.evaluate(x, face, uv, order=2)  # position, du, dv, duu, duv, dvv, normal
res.position.sum().backward()  # gradients reach the control points
print("mean curvature of the first points:", res.mean_curvature[:3].tolist())

points, triangles, normals = surf.tessellate(x.detach(), level=3, return_normals=True)
path = loopdiff.save_mesh(loopdiff.to_trimesh(points, triangles, normals), "out/examples/limit.ply")
print("wrote", path)
