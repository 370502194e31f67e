"""``LoopSurface``: the torch module.  This is where autograd meets the limit surface.

A :class:`LoopSurface` is built from faces alone (topology, patch layout, tables); positions
flow through afterwards.  Every limit quantity is linear in the control vertices,
``x(f, u, v) = W(f, u, v) · X``, so gradients to the vertices are ``Wᵀ · grad`` (sparse gathers
and scatters, never a dense matrix), and gradients to ``(u, v)`` come from the derivative
basis through autograd.  dtype and device follow the ``vertices`` argument.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from dataclasses import dataclass, fields

import numpy as np
import scipy.sparse as sp
import torch
from torch import nn

from . import rules
from .creases import SharpnessTags
from .errors import ParameterError
from .evaluate import (
    TABLE_TILES,
    GroupTables,
    group_tables,
    inverse_permutation,
    leaf_weights,
    monomials,
    tile_split,
)
from .feature_eval import PowerTables, feature_group, power_weights
from .feature_layout import build_feature_layout
from .merged_eval import MergedTables, merge_groups, segmented_weights, tile_tables
from .patches import PatchLayout
from .refine import ring_masks
from .sparse import SparseMatrix, apply_sparse
from .tessellate import TessellationGrid, tessellation_grid
from .topology import MeshTopology

__all__ = ["LimitEvaluation", "LoopSurface"]

_FIELDS = ("position", "du", "dv", "duu", "duv", "dvv")


@dataclass
class LimitEvaluation:
    """Limit-surface quantities at ``P`` points (each ``(P, 3)`` or ``(B, P, 3)``).

    ``du = ∂x/∂u`` and ``dv = ∂x/∂v`` in the face parameters of DESIGN.md §2.5; fields above the
    requested ``order`` are ``None``.  ``normal`` is the unit normal ``du × dv / |du × dv|``,
    exact also at extraordinary vertices.  With ``order=2`` the curvatures are available too.
    """

    position: torch.Tensor
    du: torch.Tensor | None = None
    dv: torch.Tensor | None = None
    duu: torch.Tensor | None = None
    duv: torch.Tensor | None = None
    dvv: torch.Tensor | None = None
    normal: torch.Tensor | None = None

    def fundamental_forms(self) -> tuple[torch.Tensor, ...]:
        """``(E, F, G, L, M, N)``, each ``(P,)`` or ``(B, P)``; needs ``order=2`` and normals."""
        if self.duu is None or self.du is None or self.dv is None or self.normal is None:
            raise ValueError("fundamental forms need evaluate(..., order=2, normal=True)")
        assert self.duv is not None and self.dvv is not None
        n = self.normal
        dot = lambda a, b: (a * b).sum(-1)  # noqa: E731
        return (
            dot(self.du, self.du),
            dot(self.du, self.dv),
            dot(self.dv, self.dv),
            dot(self.duu, n),
            dot(self.duv, n),
            dot(self.dvv, n),
        )

    @property
    def gaussian_curvature(self) -> torch.Tensor:
        """``K = (LN − M²) / (EG − F²)``."""
        e, f, g, l, m, n = self.fundamental_forms()
        return (l * n - m * m) / (e * g - f * f)

    @property
    def mean_curvature(self) -> torch.Tensor:
        """``H = (EN − 2FM + GL) / (2 (EG − F²))``; positive where the surface bends away from
        the normal (a sphere with outward normals has ``H = −1/r``)."""
        e, f, g, l, m, n = self.fundamental_forms()
        return (e * n - 2 * f * m + g * l) / (2 * (e * g - f * f))

    @property
    def principal_curvatures(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``H ± sqrt(H² − K)``, as ``(k1, k2)`` with ``k1 >= k2``."""
        h, k = self.mean_curvature, self.gaussian_curvature
        root = torch.sqrt(torch.clamp(h * h - k, min=0))
        return h + root, h - root


class LoopSurface(nn.Module):
    """Exact Loop subdivision limit surface of a fixed triangle mesh topology.

    Args:
        faces: ``(F, 3)`` vertex indices, counter-clockwise seen from outside (numpy, torch or
            nested lists).  The mesh must be manifold and consistently oriented; it may be
            open (boundaries) and have several connected components.  Interior vertices need
            valence >= 3.
        num_vertices: number of control vertices ``V`` (default ``faces.max() + 1``); vertices
            used by no face are allowed and do not influence the surface.
        creases: optional ``(edges (K, 2) int, sharpness scalar or (K,))``: sharp edges with
            OpenSubdiv's rules; ``inf`` (or >= 10) is infinitely sharp, a finite value is
            semi-sharp (sharp rules for that many levels, fractional values blended as in
            OpenSubdiv).  :func:`loopdiff.tag_creases` finds feature lines by dihedral angle.
        corners: optional ``(vertices (C,) int, sharpness)``: sharp corner vertices.
        boundary: ``"edge_only"`` (OpenSubdiv's ``VTX_BOUNDARY_EDGE_ONLY``, the default:
            boundary edges are infinitely sharp creases, the boundary limit curve is the cubic
            B-spline of the boundary polygon, a vertex with a single face stays smooth) or
            ``"edge_and_corner"`` (also interpolate one-face boundary vertices).

    The evaluation is exact everywhere, including arbitrarily close to irregular boundary,
    crease, corner and dart vertices (:mod:`loopdiff.feature_tables`).  At such a vertex itself
    the position and normal are exact; parametric derivatives do not exist there in general and
    are, by convention, those at ``2^-16`` from it on the face's diagonal (finite, and equal to
    the limit where one exists; :data:`loopdiff.feature_eval.DERIVATIVE_DEPTH`).

    Raises:
        TopologyError: naming the offending face, edge or vertex (non-manifold edges or
            vertices, inconsistent orientation, bad indices), or a crease/corner that is not an
            edge/vertex of the mesh.
        ValueError: negative or NaN sharpness, unknown ``boundary``.

    Example:
        >>> import torch, trimesh
        >>> ico = trimesh.creation.icosphere(subdivisions=1)
        >>> surf = LoopSurface(ico.faces)
        >>> x = torch.tensor(ico.vertices)
        >>> face = torch.tensor([0, 1]); uv = torch.tensor([[0.2, 0.3], [0.0, 0.0]], dtype=x.dtype)
        >>> surf(x, face, uv).shape
        torch.Size([2, 3])
    """

    def __init__(
        self,
        faces: object,
        num_vertices: int | None = None,
        *,
        creases: tuple[object, object] | None = None,
        corners: tuple[object, object] | None = None,
        boundary: str = "edge_only",
    ) -> None:
        super().__init__()
        self.topology = MeshTopology.from_faces(faces, num_vertices, allow_boundary=True)
        self.tags = SharpnessTags.from_tags(self.topology, creases, corners, boundary)
        if self.tags.has_features:
            self.layout = build_feature_layout(self.tags)
        else:
            self.layout = PatchLayout.build(self.topology)
        self._virtual = SparseMatrix(self.layout.virtual)
        self._tables: dict[tuple[torch.dtype, torch.device], _Tables] = {}
        self._limit: SparseMatrix | None = None

    # ------------------------------------------------------------------ properties
    @property
    def faces(self) -> np.ndarray:
        return self.topology.faces

    @property
    def num_vertices(self) -> int:
        return self.topology.num_vertices

    @property
    def num_faces(self) -> int:
        return self.topology.num_faces

    @property
    def valence(self) -> np.ndarray:
        """``(V,)`` valence of every control vertex."""
        return self.topology.valence

    @property
    def extraordinary(self) -> np.ndarray:
        """``(V,)`` bool, vertices of valence other than 6."""
        return self.topology.extraordinary()

    def extra_repr(self) -> str:
        ev = int(self.extraordinary.sum())
        return (
            f"vertices={self.num_vertices}, faces={self.num_faces}, extraordinary={ev}, "
            f"refined_faces={int(self.layout.face_refined.sum())}"
        )

    # ------------------------------------------------------------------ evaluation
    def forward(self, vertices: torch.Tensor, face: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
        """Limit positions ``(P, 3)`` (or ``(B, P, 3)``) at ``(face, uv)``.

        Args:
            vertices: ``(V, 3)`` or ``(B, V, 3)`` control points, float32 or float64.
            face: ``(P,)`` integer face ids.
            uv: ``(P, 2)`` parameters with ``u, v >= 0``, ``u + v <= 1`` (cast to the dtype of
                ``vertices``; gradients flow back in ``uv``'s own dtype).
        """
        return self.evaluate(vertices, face, uv, order=0, normal=False).position

    def evaluate(
        self,
        vertices: torch.Tensor,
        face: torch.Tensor,
        uv: torch.Tensor,
        order: int = 1,
        normal: bool = True,
    ) -> LimitEvaluation:
        """Positions, derivatives up to ``order`` (0, 1 or 2) and unit normals.

        Returns:
            :class:`LimitEvaluation`; fields above ``order`` are None, ``normal`` is None if not
            requested.
        """
        if order not in (0, 1, 2):
            raise ParameterError(f"order must be 0, 1 or 2, got {order!r}")
        x, batched = self._check_vertices(vertices)
        face_t, uv_t = self._check_params(face, uv, x)
        rows = [0] if order == 0 else [0, 1, 2] if order == 1 else [0, 1, 2, 3, 4, 5]
        rows_eval = rows if (order >= 1 or not normal) else [0, 1, 2]
        values, scaled = self._evaluate(x, face_t, uv_t, rows_eval, normal)
        out: dict[str, torch.Tensor | None] = {}
        for i, r in enumerate(rows):
            out[_FIELDS[r]] = values[..., i, :]
        if normal:
            # The pair is only defined up to positive factors, which can be tiny or huge near
            # irregular vertices: normalize each before the cross product so it cannot underflow.
            tiny = torch.finfo(x.dtype).tiny
            t1 = torch.nn.functional.normalize(scaled[..., 0, :], dim=-1, eps=tiny)
            t2 = torch.nn.functional.normalize(scaled[..., 1, :], dim=-1, eps=tiny)
            out["normal"] = torch.nn.functional.normalize(
                torch.linalg.cross(t1, t2, dim=-1), dim=-1, eps=tiny
            )
        res = LimitEvaluation(**out)  # type: ignore[arg-type]
        if not batched:
            for fl in fields(res):
                val = getattr(res, fl.name)
                if val is not None:
                    setattr(res, fl.name, val[0])
        return res

    def basis(
        self,
        face: torch.Tensor,
        uv: torch.Tensor,
        derivative: str = "position",
        dtype: torch.dtype | None = None,
    ) -> torch.Tensor:
        """The linear map ``W`` ``(P, V)`` with ``W @ vertices == surf(vertices, face, uv)``.

        Args:
            face, uv: as in :meth:`forward`.
            dtype: dtype of ``W`` (default: ``uv``'s dtype, so ``W @ vertices`` works when both
                come in one precision).
            derivative: ``"position"`` (default) or one of ``"du", "dv", "duu", "duv", "dvv"``
                for the map of that derivative.

        Returns:
            A coalesced torch sparse COO tensor on ``uv``'s device.  Rows sum to 1 for
            positions (affine invariance) and to 0 for derivatives.
        """
        rows, cols, vals, p_count = self._basis_entries(face, uv, derivative, dtype)
        total = self.num_vertices + self.layout.num_virtual
        w_aug = torch.sparse_coo_tensor(
            torch.stack([rows, cols]),
            vals,
            size=(p_count, total),
            check_invariants=False,
        ).coalesce()
        if self.layout.num_virtual == 0:
            return w_aug
        fold = sp.vstack([sp.identity(self.num_vertices, format="csr"), self.layout.virtual])
        fold_t = torch.sparse_coo_tensor(
            torch.from_numpy(np.stack(fold.tocoo().coords).astype(np.int64)),
            torch.from_numpy(fold.tocoo().data),
            size=fold.shape,
            dtype=vals.dtype,
            device=vals.device,
            check_invariants=False,
        )
        with warnings.catch_warnings():
            # torch multiplies two COO matrices through CSR and announces that CSR support is
            # in beta each time: a notice about torch's internals, not about this call.
            warnings.filterwarnings(
                "ignore", message="Sparse CSR tensor support", category=UserWarning
            )
            return torch.sparse.mm(w_aug, fold_t).coalesce()

    def basis_csr(
        self, face: torch.Tensor, uv: torch.Tensor, derivative: str = "position"
    ) -> sp.csr_matrix:
        """:meth:`basis` as a SciPy CSR matrix ``(P, V)`` in float64, assembled on the CPU.

        The same map as :meth:`basis` (column indices sorted within each row; weights that
        come out exactly zero, as second derivatives do at some parameters, may be missing
        from its pattern where :meth:`basis` keeps them), built with
        SciPy's COO → CSR conversion and one CSR product for the virtual vertices instead of
        torch's sparse sort and product: about 2/3 of :meth:`basis`' time (30k points on a
        2,000-face mesh of the bunny: 64 ms against 96 ms, medians of 10).  For code that wants
        the rows themselves (fitting's padded rows, :meth:`basis_map`)."""
        face, uv = torch.as_tensor(face).cpu(), torch.as_tensor(uv).cpu()
        entries = self._basis_entries(face, uv, derivative, torch.float64)
        rows, cols, vals = (e.cpu().numpy() for e in entries[:3])
        p_count = entries[3]
        nv = self.num_vertices
        real = cols < nv
        # COO -> CSR sums the duplicates (a control point of two leaves' tables, none here).
        w = sp.csr_matrix((vals[real], (rows[real], cols[real])), shape=(p_count, nv))
        if self.layout.num_virtual:
            virtual = sp.csr_matrix(
                (vals[~real], (rows[~real], cols[~real] - nv)),
                shape=(p_count, self.layout.num_virtual),
            )
            w = (w + virtual @ self.layout.virtual).tocsr()
        w.sum_duplicates()
        w.sort_indices()
        return w

    def _basis_entries(
        self,
        face: torch.Tensor,
        uv: torch.Tensor,
        derivative: str,
        dtype: torch.dtype | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
        """``(rows, cols, values, P)`` of the basis before the virtual vertices are folded in
        (columns ``>= V`` are virtual vertices), with duplicates."""
        if derivative not in _FIELDS:
            raise ParameterError(f"derivative must be one of {_FIELDS}, got {derivative!r}")
        uv_t = torch.as_tensor(uv)
        if not uv_t.is_floating_point():
            raise ParameterError(f"uv must be floating point, got {uv_t.dtype}")
        dev = uv_t.device
        dtype = uv_t.dtype if dtype is None else dtype
        probe = torch.empty((1, self.num_vertices, 3), dtype=dtype, device=dev)
        face_t, uv_t = self._check_params(face, uv_t.to(dtype), probe)
        row = _FIELDS.index(derivative)
        rows = [0] if row == 0 else [0, 1, 2] if row < 3 else [0, 1, 2, 3, 4, 5]
        tables = self._tables_for(dtype, dev)
        p_count = face_t.shape[0]
        idx_rows, idx_cols, vals = [], [], []
        for c in self._leaf_weights(tables, face_t, uv_t, rows):
            w = c.weights if c.jacobian is None else _chain_rule(c.weights, c.jacobian, rows)
            _, table, index = _control_table(tables, c)
            controls = table.index_select(0, index)
            idx_rows.append(c.points[:, None].expand_as(controls).reshape(-1))
            idx_cols.append(controls.reshape(-1))
            vals.append(w[:, rows.index(row)].reshape(-1))
        if not vals:  # no points
            empty = torch.zeros(0, dtype=torch.int64, device=dev)
            return empty, empty, torch.zeros(0, dtype=dtype, device=dev), p_count
        return torch.cat(idx_rows), torch.cat(idx_cols), torch.cat(vals), p_count

    def basis_map(
        self, face: torch.Tensor, uv: torch.Tensor, derivative: str = "position"
    ) -> SparseMatrix:
        """:meth:`basis` as a reusable linear map: ``M @ vertices`` (or ``M(vertices)``) for
        ``(V, 3)`` or ``(B, V, 3)``, any float dtype and device, differentiable to any order.

        Build it once when the parameters are fixed (e.g. foot points inside a fit); it keeps
        ``W`` and ``Wᵀ`` in CSR form, so forward and backward are each one sparse product.
        """
        return SparseMatrix(self.basis_csr(face, uv, derivative=derivative))

    def limit_points(self, vertices: torch.Tensor) -> torch.Tensor:
        """Exact limit position of every control vertex, ``(V, 3)`` or ``(B, V, 3)``.

        Uses Loop's limit mask ``(1 − nχ) p + χ Σ p_i``; vertices used by no face are returned
        unchanged.
        """
        x, batched = self._check_vertices(vertices)
        if self._limit is None:
            if self.tags.has_features:
                self._limit = self._corner_limit_map()
            else:
                self._limit = SparseMatrix(_limit_matrix(self.topology))
        out = apply_sparse(self._limit, x)
        return out if batched else out[0]

    def _corner_limit_map(self) -> SparseMatrix:
        """Limit positions of the control vertices as the surface at a corner of one of their
        faces (exact: the patch there is its corner's limit stencil); unused vertices fixed."""
        topo = self.topology
        nv = topo.num_vertices
        corner_face = np.full(nv, -1, dtype=np.int64)
        corner_index = np.zeros(nv, dtype=np.int64)
        for k in (2, 1, 0):
            corner_face[topo.faces[:, k]] = np.arange(topo.num_faces)
            corner_index[topo.faces[:, k]] = k
        used = np.flatnonzero(corner_face >= 0)
        uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])[corner_index[used]]
        w = self.basis(torch.from_numpy(corner_face[used]), torch.from_numpy(uv)).coalesce()
        idx = w.indices().numpy()
        unused = np.flatnonzero(corner_face < 0)
        rows = np.concatenate([used[idx[0]], unused])
        cols = np.concatenate([idx[1], unused])
        vals = np.concatenate([w.values().numpy(), np.ones(unused.size)])
        return SparseMatrix(sp.csr_matrix((vals, (rows, cols)), shape=(nv, nv)))

    def tessellation(self, level: int) -> TessellationGrid:
        """Sample parameters and triangles of the ``level`` tessellation (topology only)."""
        return tessellation_grid(self.topology, level)

    def tessellate(
        self, vertices: torch.Tensor, level: int, return_normals: bool = False
    ) -> tuple[torch.Tensor, ...]:
        """Watertight limit mesh with ``4**level`` triangles per control face.

        Args:
            vertices: ``(V, 3)`` or ``(B, V, 3)``.
            level: subdivision depth of the sampling grid (>= 0).
            return_normals: also return the exact unit limit normals at the sample points.

        Returns:
            ``(points, triangles)`` or ``(points, triangles, normals)``: points ``(P, 3)`` (or
            ``(B, P, 3)``) on the limit surface, triangles ``(4**level F, 3)`` int64 on the same
            device, counter-clockwise, seam points shared.  Differentiable in ``vertices``.
        """
        x, batched = self._check_vertices(vertices)
        grid = self.tessellation(level)
        face = torch.from_numpy(grid.face).to(x.device)
        uv = torch.from_numpy(grid.uv).to(device=x.device, dtype=x.dtype)
        res = self.evaluate(x if batched else x[0], face, uv, order=0, normal=return_normals)
        tris = torch.from_numpy(grid.triangles).to(x.device)
        if return_normals:
            assert res.normal is not None
            return res.position, tris, res.normal
        return res.position, tris

    # ------------------------------------------------------------------ internals
    def _tables_for(self, dtype: torch.dtype, device: torch.device) -> _Tables:
        key = (dtype, device)
        if key not in self._tables:
            lay = self.layout
            groups: list[GroupTables | PowerTables] = [
                group_tables(int(n), dtype, device)
                if feat is None
                else feature_group(feat, dtype, device)  # type: ignore[arg-type]
                for n, feat in zip(lay.valences, lay.features, strict=True)
            ]
            self._tables[key] = _Tables(
                groups=groups,
                controls=[torch.from_numpy(c).to(device) for c in lay.controls],
                node_child=torch.from_numpy(lay.node_child).to(device),
                node_leaf=torch.from_numpy(lay.node_leaf).to(device),
                max_depth=lay.max_depth,
                leaf_group=torch.from_numpy(lay.leaf_group).to(device),
                leaf_row=torch.from_numpy(lay.leaf_row).to(device),
                leaf_affine=torch.as_tensor(lay.leaf_affine, dtype=dtype, device=device),
                leaf_identity=torch.from_numpy(
                    np.all(lay.leaf_affine == np.array([[1.0, 0, 0], [0, 1, 0]]), axis=(1, 2))
                ).to(device),
                # Power tables' tiles become views of the merged stacks (no extra memory).
                merged=(
                    merge_groups(groups, list(lay.controls), lay.leaf_group, lay.leaf_row)
                    if len(groups) >= MERGE_MIN_GROUPS
                    else None
                ),
            )
        return self._tables[key]

    def _leaf_weights(
        self,
        tables: _Tables,
        face: torch.Tensor,
        uv: torch.Tensor,
        rows: list[int],
        scaled: bool = False,
    ) -> Iterator[_Chunk]:
        """Weights in local patch coordinates, per patch group, in chunks of points."""
        # Walk the quadtree, only for points on refined faces; the dyadic steps are exact.
        node = face.clone()
        active = torch.nonzero(tables.node_child[node] >= 0).squeeze(1)
        cur = uv.detach()[active]
        while active.numel():
            u, v = cur[:, 0], cur[:, 1]
            j = torch.where(u + v <= 0.5, 0, torch.where(u >= 0.5, 1, torch.where(v >= 0.5, 2, 3)))
            cur = torch.stack(
                [
                    torch.where(j == 3, 1 - 2 * u, torch.where(j == 1, 2 * u - 1, 2 * u)),
                    torch.where(j == 3, 1 - 2 * v, torch.where(j == 2, 2 * v - 1, 2 * v)),
                ],
                dim=1,
            )
            node[active] = tables.node_child[node[active]] + j
            deeper = tables.node_child[node[active]] >= 0
            active, cur = active[deeper], cur[deeper]
        leaf = tables.node_leaf[node]
        if tables.merged is not None and face.shape[0] < MERGE_POINTS_PER_GROUP * len(
            tables.groups
        ):
            yield from _merged_leaf_weights(tables, tables.merged, leaf, uv, rows, scaled)
            return
        group = tables.leaf_group[leaf]
        # Leaves whose local coordinates are the face's own (most of them) skip the affine map
        # and the chain rule, so they are taken apart from the rest of their group.
        split = 2 * group + (~tables.leaf_identity[leaf]).to(group.dtype)
        order = torch.argsort(split, stable=True)
        keys, counts = torch.unique_consecutive(split[order], return_counts=True)
        offsets = [0, *torch.cumsum(counts, 0).tolist()]
        for i, key in enumerate(keys.tolist()):
            g, identity = key // 2, key % 2 == 0
            members = order[offsets[i] : offsets[i + 1]]
            for start in range(0, members.numel(), _CHUNK):
                sel = members[start : start + _CHUNK]
                lf = leaf[sel]
                st, jac = _local_coordinates(tables, lf, uv[sel], identity)
                w, s = _group_weights(tables.groups[g], st, rows, scaled)
                yield _Chunk(g, sel, tables.leaf_row[lf], w, s, jac)

    def _evaluate(
        self, x: torch.Tensor, face: torch.Tensor, uv: torch.Tensor, rows: list[int], normal: bool
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, P, D, 3)`` values and ``(B, P, 2, 3)`` scaled first derivatives (for normals)."""
        tables = self._tables_for(x.dtype, x.device)
        b, nv, _ = x.shape
        xf = x.permute(1, 0, 2).reshape(nv, 3 * b)  # the batch rides along the columns
        if self.layout.num_virtual:
            xf = torch.cat([xf, apply_sparse(self._virtual, xf)], dim=0)
        parts, sparts, sels = [], [], []
        # Control points per patch, gathered once per call when the query is dense enough:
        # one contiguous row per point is much cheaper to gather than K scattered vertices.
        per_patch: dict[int, torch.Tensor] = {}
        dense = face.shape[0] >= 2 * self.layout.num_leaves
        for c in self._leaf_weights(tables, face, uv, rows, scaled=normal):
            key, ctrl_table, index = _control_table(tables, c)
            if dense and key not in per_patch:
                per_patch[key] = xf.index_select(0, ctrl_table.reshape(-1)).view(
                    ctrl_table.shape[0], ctrl_table.shape[1], xf.shape[1]
                )
            if dense:
                xg = per_patch[key].index_select(0, index)
            else:
                xg = xf.index_select(0, ctrl_table.index_select(0, index).reshape(-1))
                xg = xg.view(index.shape[0], ctrl_table.shape[1], xf.shape[1])
            out = torch.bmm(c.weights, xg)
            if c.jacobian is not None:
                out = _chain_rule(out, c.jacobian, rows)
            parts.append(out)
            if normal:
                sparts.append(self._scaled_pair(c, out, xg, rows))
            sels.append(c.points)
        p_count = face.shape[0]
        if not parts:
            empty = x.new_zeros((b, 0, len(rows), 3))
            return empty, x.new_zeros((b, 0, 2, 3))
        inv = inverse_permutation(torch.cat(sels))

        def unfold(t: torch.Tensor) -> torch.Tensor:
            t = t.index_select(0, inv)  # (P, D, 3B)
            return t.view(p_count, t.shape[1], b, 3).permute(2, 0, 1, 3)

        values = unfold(torch.cat(parts, dim=0))
        scaled = unfold(torch.cat(sparts, dim=0)) if sparts else values[:, :, :0]
        return values, scaled

    @staticmethod
    def _scaled_pair(
        c: _Chunk, out: torch.Tensor, xg: torch.Tensor, rows: list[int]
    ) -> torch.Tensor:
        """``(n, 2, 3B)`` tangent pair for normals: the first derivatives (rows 1 and 2 of
        ``out``) unless the chunk carries scaled weights of its own."""
        if c.scaled is None:
            return out[:, 1:3]
        sout = torch.bmm(c.scaled, xg)
        if c.jacobian is not None:
            sout = _chain_rule(sout, c.jacobian, [1, 2])
        return sout

    def _check_vertices(self, vertices: torch.Tensor) -> tuple[torch.Tensor, bool]:
        if not isinstance(vertices, torch.Tensor):
            raise ParameterError(f"vertices must be a torch.Tensor, got {type(vertices).__name__}")
        if vertices.dtype not in (torch.float32, torch.float64):
            raise ParameterError(f"vertices must be float32 or float64, got {vertices.dtype}")
        if vertices.dim() not in (2, 3) or vertices.shape[-1] != 3:
            raise ParameterError(
                f"vertices must have shape (V, 3) or (B, V, 3), got {tuple(vertices.shape)}"
            )
        if vertices.shape[-2] != self.num_vertices:
            raise ParameterError(
                f"vertices has {vertices.shape[-2]} rows but the mesh has {self.num_vertices} "
                f"control vertices"
            )
        finite = torch.isfinite(vertices).all(-1)
        if not bool(finite.all()):
            bad = torch.nonzero(~finite)[0].tolist()
            raise ParameterError(f"vertices contain NaN or Inf (vertex {bad[-1]})")
        batched = vertices.dim() == 3
        return (vertices if batched else vertices.unsqueeze(0)), batched

    def _check_params(
        self, face: torch.Tensor, uv: torch.Tensor, x: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if not isinstance(face, torch.Tensor):
            face = torch.as_tensor(np.asarray(face), device=x.device)
        if not isinstance(uv, torch.Tensor):
            uv = torch.as_tensor(np.asarray(uv), dtype=x.dtype, device=x.device)
        if face.dtype.is_floating_point or face.dtype == torch.bool or face.is_complex():
            raise ParameterError(f"face must be an integer tensor, got {face.dtype}")
        if face.dim() != 1:
            raise ParameterError(f"face must have shape (P,), got {tuple(face.shape)}")
        if uv.dim() != 2 or uv.shape[1] != 2 or uv.shape[0] != face.shape[0]:
            raise ParameterError(
                f"uv must have shape (P, 2) = ({face.shape[0]}, 2), got {tuple(uv.shape)}"
            )
        if not uv.dtype.is_floating_point:
            raise ParameterError(f"uv must be floating point, got {uv.dtype}")
        uv = uv.to(x.dtype)  # parameters follow the vertices' precision (differentiably)
        if face.device != x.device or uv.device != x.device:
            raise ParameterError(
                f"face ({face.device}), uv ({uv.device}) and vertices ({x.device}) must be on one "
                f"device"
            )
        face = face.to(torch.int64)
        if face.numel():
            lo, hi = int(face.min()), int(face.max())
            if lo < 0 or hi >= self.num_faces:
                i = int(torch.nonzero((face < 0) | (face >= self.num_faces))[0])
                raise ParameterError(
                    f"face id {int(face[i])} at point {i} is out of range [0, {self.num_faces})"
                )
            bad = ~torch.isfinite(uv).all(1)
            if bool(bad.any()):
                i = int(torch.nonzero(bad)[0])
                raise ParameterError(f"uv contains NaN or Inf at point {i}: {uv[i].tolist()}")
            tol = 8 * torch.finfo(uv.dtype).eps
            u, v = uv[:, 0].detach(), uv[:, 1].detach()
            outside = (u < -tol) | (v < -tol) | (u + v > 1 + tol)
            if bool(outside.any()):
                i = int(torch.nonzero(outside)[0])
                raise ParameterError(
                    f"uv at point {i} = {uv[i].tolist()} is outside the triangle "
                    f"(need u >= 0, v >= 0, u + v <= 1)"
                )
        return face, uv


_CHUNK = 1 << 16  # points per chunk: keeps temporaries in cache


@dataclass
class _Chunk:
    group: int  # patch group (index into the layout's valences), -1 for merged groups
    points: torch.Tensor  # (n,) indices of the points in the query
    leaf_rows: torch.Tensor | None  # (n,) row of each point's patch in the group's control table
    weights: torch.Tensor  # (n, D, K), local coordinates
    scaled: torch.Tensor | None  # (n, 2, K) scaled first derivatives, if they differ
    jacobian: torch.Tensor | None  # (n, 2, 2) ∂st/∂uv, None where it is the identity
    leaves: torch.Tensor | None = None  # (n,) merged groups: each point's leaf


#: Layouts with at least this many patch groups evaluate them merged
#: (:mod:`loopdiff.merged_eval`); smooth closed meshes have one group per valence.
MERGE_MIN_GROUPS = 16
#: ... in calls of fewer points than this many per group.  Group by group, a call costs a fixed
#: ~1 ms per group and then streams well; merged, it pays per point for sorting and gathering.
#: ``benchmarks/small_calls.py`` (one thread, random points; creased fandisk at 12,946 and 500
#: faces, the open bun000 scan's and the alligator's meshes): merged 1.4–5.6× faster at 29–385
#: points per group, 1.1–1.9× at 800–1,154, 0.9–1.1× at 2,400–11,500.
MERGE_POINTS_PER_GROUP = 1500


def _control_table(tables: _Tables, c: _Chunk) -> tuple[int, torch.Tensor, torch.Tensor]:
    """``(key, table (R, K), index (n,))``: the chunk's control ids are ``table[index]``.

    A group's own table by leaf row (key: the group), or for merged groups the leaves' table
    cut to the chunk's width (key: ``-K``), so that :meth:`LoopSurface._evaluate` can gather
    each table's control points once per call."""
    if c.leaves is not None:
        assert tables.merged is not None
        size = c.weights.shape[-1]
        return -size, tables.merged.controls[:, :size], c.leaves
    assert c.leaf_rows is not None
    return c.group, tables.controls[c.group], c.leaf_rows


def _local_coordinates(
    tables: _Tables, lf: torch.Tensor, uv: torch.Tensor, identity: bool
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``(st, ∂st/∂uv)`` of face parameters ``uv`` on leaves ``lf`` (the Jacobian None where
    all of them are the face's own coordinates, ``identity``)."""
    if identity:
        return torch.clamp(uv, min=0.0), None
    aff = tables.leaf_affine[lf]  # (P, 2, 3)
    st = torch.einsum("pij,pj->pi", aff[:, :, :2], uv) + aff[:, :, 2]
    return torch.clamp(st, min=0.0), aff[:, :, :2]


def _group_weights(
    tab: GroupTables | PowerTables, st: torch.Tensor, rows: list[int], scaled: bool
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """One group's weights at local ``st``, by the kind of its tables."""
    if isinstance(tab, PowerTables):
        return power_weights(tab, st, rows, scaled)
    return leaf_weights(tab, st, rows, scaled)


def _merged_leaf_weights(
    tables: _Tables,
    merged: MergedTables,
    leaf: torch.Tensor,
    uv: torch.Tensor,
    rows: list[int],
    scaled: bool,
) -> Iterator[_Chunk]:
    """:meth:`LoopSurface._leaf_weights` for all groups at once (:mod:`loopdiff.merged_eval`):
    table products for most points, precomputed rows at tiled patches' corners, and each
    group's own code for the few points on tiles deeper than the tables."""
    identity = tables.leaf_identity[leaf]
    for on_identity in (True, False):
        pts = torch.nonzero(identity if on_identity else ~identity).squeeze(1)
        if pts.numel():
            yield from _merged_part(
                tables, merged, pts, leaf[pts], uv[pts], on_identity, rows, scaled
            )


def _merged_part(
    tables: _Tables,
    merged: MergedTables,
    pts: torch.Tensor,
    lf: torch.Tensor,
    uv: torch.Tensor,
    on_identity: bool,
    rows: list[int],
    scaled: bool,
) -> Iterator[_Chunk]:
    """:func:`_merged_leaf_weights` of the points ``pts`` on leaves ``lf``, all of them on
    leaves whose coordinates are the face's own (``on_identity``) or all on refined ones."""
    want = scaled and 1 in rows and 2 in rows
    st, jac = _local_coordinates(tables, lf, uv, on_identity)
    group = tables.leaf_group[lf]
    klass = merged.group_class[group]
    at_corner, n, sub, local = tile_split(st)
    tiled = merged.tiled[group]
    corner = tiled & at_corner
    deep = tiled & ~at_corner & (n > TABLE_TILES)

    def chunk(sel: torch.Tensor, w: torch.Tensor, s: torch.Tensor | None) -> _Chunk:
        return _Chunk(-1, pts[sel], None, w, s, None if jac is None else jac[sel], lf[sel])

    shallow = ~(corner | deep)
    table = tile_tables(merged, group, sub, n)
    for c, size in enumerate(merged.sizes):
        mine = torch.nonzero(shallow & (klass == c)).squeeze(1)
        if mine.numel():
            mine = mine[torch.argsort(table[mine])]  # by table: chunks of whole runs, mostly
            mono = monomials(torch.where(tiled[mine, None], local[mine], st[mine]))
            for start in range(0, mine.numel(), _CHUNK):
                part = slice(start, start + _CHUNK)
                index, w = segmented_weights(merged.tables[c], table[mine[part]], mono[part], rows)
                yield chunk(mine[part][index], w, None)
        at = torch.nonzero(corner & (klass == c)).squeeze(1)
        if at.numel():
            tab = merged.corner[group[at], :, :size]  # (n, 8, K)
            yield chunk(at, tab[:, rows], tab[:, 6:8] if want else None)
    deep_idx = torch.nonzero(deep).squeeze(1)
    for g in torch.unique(group[deep_idx]).tolist():
        sel = deep_idx[group[deep_idx] == g]
        w, s = _group_weights(tables.groups[g], st[sel], rows, scaled)
        yield _Chunk(g, pts[sel], tables.leaf_row[lf[sel]], w, s, None if jac is None else jac[sel])


@dataclass
class _Tables:
    groups: list[GroupTables | PowerTables]
    controls: list[torch.Tensor]
    node_child: torch.Tensor
    node_leaf: torch.Tensor
    max_depth: int
    leaf_group: torch.Tensor
    leaf_row: torch.Tensor
    leaf_affine: torch.Tensor
    leaf_identity: torch.Tensor
    merged: MergedTables | None = None


def _chain_rule(w: torch.Tensor, a: torch.Tensor, rows: list[int]) -> torch.Tensor:
    """Map derivative rows from local ``(s, t)`` to face ``(u, v)``; ``a[p,i,j] = ∂st_i/∂uv_j``."""
    out = []
    get = {r: w[:, i] for i, r in enumerate(rows)}
    a00, a01 = a[:, 0, 0, None], a[:, 0, 1, None]
    a10, a11 = a[:, 1, 0, None], a[:, 1, 1, None]
    for r in rows:
        if r == 0:
            out.append(get[0])
        elif r == 1:
            out.append(a00 * get[1] + a10 * get[2])
        elif r == 2:
            out.append(a01 * get[1] + a11 * get[2])
        elif r == 3:
            out.append(a00 * a00 * get[3] + 2 * a00 * a10 * get[4] + a10 * a10 * get[5])
        elif r == 4:
            out.append(a00 * a01 * get[3] + (a00 * a11 + a10 * a01) * get[4] + a10 * a11 * get[5])
        else:
            out.append(a01 * a01 * get[3] + 2 * a01 * a11 * get[4] + a11 * a11 * get[5])
    return torch.stack(out, dim=1)


def _limit_matrix(topo: MeshTopology) -> sp.csr_matrix:
    """``(V, V)`` limit-position masks; identity rows for vertices used by no face."""
    rows, cols, vals = ring_masks(topo, np.ones(topo.num_vertices, dtype=bool), rules.limit_weights)
    n_v = topo.num_vertices
    return sp.csr_matrix((vals, (rows, cols)), shape=(n_v, n_v))
