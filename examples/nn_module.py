"""``LoopSurface`` inside your own ``nn.Module``: learn control points so that the exact limit
surface passes through target points (fixed parameters, Adam, float32).

The limit surface is linear in the control points, so a fixed set of parameters becomes one
sparse map (``basis_map``) that is reused every step; gradients are ``Wᵀ · grad``.

Run: ``python examples/nn_module.py``.
"""

import torch
import trimesh
from torch import nn

import loopdiff


class LimitSurfaceModel(nn.Module):
    """Learnable control points; ``forward`` returns limit points at fixed parameters."""

    def __init__(self, vertices, faces, face, uv):
        super().__init__()
        self.control = nn.Parameter(torch.as_tensor(vertices, dtype=torch.float32))
        self.surface = loopdiff.LoopSurface(faces)
        self.map = self.surface.basis_map(face, uv)  # W (P, V), built once

    def forward(self):
        return self.map @ self.control  # (P, 3), differentiable in self.control


sphere = trimesh.creation.icosphere(subdivisions=2)
torch.manual_seed(0)
face = torch.randint(0, len(sphere.faces), (4000,))
uv = torch.distributions.Dirichlet(torch.ones(3)).sample((4000,))[:, 1:].double()
# Targets: the same parameters on the limit surface of a squashed sphere.
target_vertices = torch.tensor(sphere.vertices) * torch.tensor([1.0, 0.7, 0.4])
target = loopdiff.LoopSurface(sphere.faces)(target_vertices, face, uv).float()

model = LimitSurfaceModel(sphere.vertices, sphere.faces, face, uv)
opt = torch.optim.Adam(model.parameters(), lr=1e-2)
for step in range(301):
    opt.zero_grad()
    loss = (model() - target).pow(2).sum(1).mean()
    loss.backward()
    opt.step()
    if step % 100 == 0:
        print(f"step {step:3d}  RMS distance {loss.sqrt().item():.2e}")
