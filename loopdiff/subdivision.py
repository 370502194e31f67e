"""Ordinary Loop subdivision of a control mesh, with the same rules as the limit evaluator."""

from __future__ import annotations

import numpy as np
import torch

from .creases import BOUNDARY_OPTIONS, SharpnessTags
from .refine import refine
from .refine_sharp import refine_sharp
from .sparse import SparseMatrix, apply_sparse
from .topology import MeshTopology

__all__ = ["subdivide", "subdivide_tagged"]


def subdivide(
    vertices: torch.Tensor | np.ndarray,
    faces: object,
    levels: int = 1,
    creases: tuple[object, object] | None = None,
    corners: tuple[object, object] | None = None,
    boundary: str = "edge_only",
) -> tuple[torch.Tensor | np.ndarray, np.ndarray]:
    """Apply ``levels`` steps of Loop subdivision (Loop's original β, as in Stam's paper).

    The limit surface of the result is the limit surface of the input.  Open meshes and sharp
    features follow OpenSubdiv's rules (see :mod:`loopdiff.creases`): boundary edges are
    infinitely sharp, the boundary curve converges to the cubic B-spline of the boundary polygon,
    and every finite sharpness drops by 1 per level.

    Args:
        vertices: ``(V, 3)`` or ``(B, V, 3)`` torch tensor (differentiable) or numpy array.
        faces: ``(F, 3)`` manifold, consistently oriented triangle mesh (boundaries allowed).
        levels: number of steps (>= 0).
        creases: optional ``(edges (K, 2) int, sharpness (K,) or scalar)``; ``inf`` (or >= 10)
            is infinitely sharp.
        corners: optional ``(vertices (C,) int, sharpness (C,) or scalar)``.
        boundary: ``"edge_only"`` (OpenSubdiv's default) or ``"edge_and_corner"`` (a boundary
            vertex with a single face is also a sharp corner).

    Returns:
        ``(vertices, faces)``: ``(V', 3)`` of the same type as the input and ``(4^levels F, 3)``
        int64 faces.  Even vertices keep their ids; odd vertex of edge ``e`` gets ``V + e``
        (edges in :attr:`MeshTopology.edges` order), and face ``f`` becomes ``4f .. 4f+3``.

    Raises:
        TopologyError: invalid faces (non-manifold, mis-oriented, ...) or tags that are not
            edges/vertices of the mesh.
        ValueError: negative or NaN sharpness, bad shapes or options.

    Examples:
        >>> import numpy as np
        >>> v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
        >>> v1, f1 = subdivide(v, [[0, 1, 2]], levels=1)   # a single open triangle
        >>> v1.shape, f1.shape
        ((6, 3), (4, 3))
    """
    x, f, _, _ = subdivide_tagged(vertices, faces, levels, creases, corners, boundary)
    return x, f


def subdivide_tagged(
    vertices: torch.Tensor | np.ndarray,
    faces: object,
    levels: int = 1,
    creases: tuple[object, object] | None = None,
    corners: tuple[object, object] | None = None,
    boundary: str = "edge_only",
) -> tuple[
    torch.Tensor | np.ndarray,
    np.ndarray,
    tuple[np.ndarray, np.ndarray] | None,
    tuple[np.ndarray, np.ndarray] | None,
]:
    """:func:`subdivide`, also returning the subdivided mesh's sharp features, so that
    ``LoopSurface(faces', creases=creases', corners=corners')`` has the same limit surface.

    Each sharp edge becomes its two child edges, a finite sharpness one less (features that
    reach 0 are smooth and left out); tagged corners keep their vertex id (even vertices keep
    theirs).  Boundary edges are sharp by the rules and are not listed.

    Returns:
        ``(vertices, faces, creases, corners)``: as :func:`subdivide`; ``creases`` ``(edges
        (K, 2), sharpness (K,))`` and ``corners`` ``(vertices (C,), sharpness (C,))`` in the
        subdivided mesh's ids, each None when there are none.

    Example:
        >>> import numpy as np
        >>> v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
        >>> f = [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]   # a tetrahedron
        >>> _, _, creases, _ = subdivide_tagged(v, f, creases=([[0, 1]], 2.5))
        >>> creases[0].tolist(), creases[1].tolist()
        ([[0, 4], [1, 4]], [1.5, 1.5])
    """
    if levels < 0:
        raise ValueError(f"levels must be >= 0, got {levels}")
    if boundary not in BOUNDARY_OPTIONS:
        raise ValueError(f"boundary must be one of {BOUNDARY_OPTIONS}, got {boundary!r}")
    is_numpy = not isinstance(vertices, torch.Tensor)
    x = torch.as_tensor(np.asarray(vertices, dtype=np.float64)) if is_numpy else vertices
    assert isinstance(x, torch.Tensor)
    if x.shape[-1] != 3 or x.dim() not in (2, 3):
        raise ValueError(f"vertices must be (V, 3) or (B, V, 3), got {tuple(x.shape)}")
    topo = MeshTopology.from_faces(faces, x.shape[-2], allow_boundary=True)
    f = topo.faces
    tags = SharpnessTags.from_tags(topo, creases, corners, boundary)
    if not tags.has_features:
        # Closed and untagged: the interior rules only (the same path as the evaluator's).
        for _ in range(levels):
            ref = refine(topo)
            x = apply_sparse(SparseMatrix(ref.matrix), x)
            f = ref.faces
            topo = MeshTopology.from_faces(f, ref.num_vertices)
        return (x.detach().numpy() if is_numpy else x), f, None, None
    for _ in range(levels):
        sharp = refine_sharp(tags)
        x = apply_sparse(SparseMatrix(sharp.matrix), x)
        f, tags = sharp.faces, sharp.tags
    x_out = x.detach().numpy() if is_numpy else x
    topo = tags.topology
    interior = np.ones(topo.num_edges, dtype=bool)
    interior[topo.halfedge_edge[topo.twin < 0]] = False
    sharp_edges = np.flatnonzero(interior & (tags.edge > 0))
    sharp_vertices = np.flatnonzero(tags.vertex > 0)
    out_creases = (
        (topo.edges[sharp_edges].copy(), tags.edge[sharp_edges].copy())
        if sharp_edges.size
        else None
    )
    out_corners = (
        (sharp_vertices, tags.vertex[sharp_vertices].copy()) if sharp_vertices.size else None
    )
    return x_out, f, out_creases, out_corners
