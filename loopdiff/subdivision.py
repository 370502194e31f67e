"""Ordinary Loop subdivision of a control mesh, with the same rules as the limit evaluator."""

from __future__ import annotations

import numpy as np
import torch

from .refine import refine
from .sparse import SparseMatrix, apply_sparse
from .topology import MeshTopology

__all__ = ["subdivide"]


def subdivide(
    vertices: torch.Tensor | np.ndarray, faces: object, levels: int = 1
) -> tuple[torch.Tensor | np.ndarray, np.ndarray]:
    """Apply ``levels`` steps of Loop subdivision (Loop's original β, as in Stam's paper).

    The limit surface of the result is the limit surface of the input.

    Args:
        vertices: ``(V, 3)`` or ``(B, V, 3)`` torch tensor (differentiable) or numpy array.
        faces: ``(F, 3)`` closed, manifold, consistently oriented triangle mesh.
        levels: number of steps (>= 0).

    Returns:
        ``(vertices, faces)``: ``(V', 3)`` of the same type as the input and ``(4^levels F, 3)``
        int64 faces.  Even vertices keep their ids; odd vertex of edge ``e`` gets ``V + e``
        (edges in :attr:`MeshTopology.edges` order), and face ``f`` becomes ``4f .. 4f+3``.
    """
    if levels < 0:
        raise ValueError(f"levels must be >= 0, got {levels}")
    is_numpy = not isinstance(vertices, torch.Tensor)
    x = torch.as_tensor(np.asarray(vertices, dtype=np.float64)) if is_numpy else vertices
    assert isinstance(x, torch.Tensor)
    if x.shape[-1] != 3 or x.dim() not in (2, 3):
        raise ValueError(f"vertices must be (V, 3) or (B, V, 3), got {tuple(x.shape)}")
    topo = MeshTopology.from_faces(faces, x.shape[-2])
    f = topo.faces
    for _ in range(levels):
        ref = refine(topo)
        x = apply_sparse(SparseMatrix(ref.matrix), x)
        f = ref.faces
        topo = MeshTopology.from_faces(f, ref.num_vertices)
    return (x.detach().numpy() if is_numpy else x), f
