"""Patch layout: which patch evaluates each face, and with which control vertices.

Every face becomes one or four *leaf patches*, each of one of two kinds:

* **regular**: all three corners of valence 6; 12 control vertices, the quartic box spline.
* **extraordinary of valence N**: exactly one corner of valence ``N != 6``, placed at the patch's
  local corner ``(0, 0)``; ``N + 6`` control vertices, evaluated through :mod:`loopdiff.eigen`.

A face with two or three extraordinary corners (every face of a tetrahedron) is *isolated* by one
Loop step: its four sub-faces have at most one extraordinary corner each (new vertices have
valence 6).  Their control vertices are vertices of the once-refined mesh, stored as extra
*virtual vertices* ``X_virtual = S X`` (rows of the subdivision matrix); evaluation works on
``[X; X_virtual]`` and :meth:`loopdiff.LoopSurface.basis` folds ``S`` back in, so results stay
exact and the user never sees the restriction.

Each leaf carries the affine map from its face's ``(u, v)`` to its local ``(s, t)``:
``st = A @ uv + c``; ``A`` is also the Jacobian used for the chain rule of derivatives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .refine import SUBFACE_MAPS, refine
from .topology import MeshTopology

__all__ = ["ROTATIONS", "PatchLayout"]

#: Local (s, t) of a face whose patch starts at corner r: (c_r, c_{r+1}, c_{r+2}).
#: r = 1: (s, t) = (v, 1 - u - v); r = 2: (s, t) = (1 - u - v, u).
ROTATIONS: tuple[tuple[np.ndarray, np.ndarray], ...] = (
    (np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([0.0, 0.0])),
    (np.array([[0.0, 1.0], [-1.0, -1.0]]), np.array([0.0, 1.0])),
    (np.array([[-1.0, -1.0], [1.0, 0.0]]), np.array([1.0, 0.0])),
)


@dataclass(frozen=True, eq=False)
class PatchLayout:
    """Leaf patches of a mesh, grouped by kind.

    Every face is the root of a small quadtree: node ``f < F`` is face ``f``; an inner node's
    four children are nodes ``node_child[node] + j`` (sub-face ``j`` in
    :data:`loopdiff.refine.SUBFACE_MAPS` order); a leaf node has ``node_child = -1`` and its
    patch is leaf ``node_leaf[node]``.  Closed meshes only ever need depth 1 (isolation);
    meshes with features also refine until semi-sharp creases have decayed
    (:mod:`loopdiff.feature_layout`).

    Attributes:
        num_vertices: ``V``, control vertices of the user's mesh.
        num_faces: ``F``.
        virtual: ``(U, V)`` scipy CSR rows of the subdivision matrices defining virtual
            vertices ``V .. V+U-1`` (empty when no face needs refining).
        node_child: ``(N,)`` first child node, ``-1`` for leaves.
        node_leaf: ``(N,)`` leaf of each leaf node, ``-1`` for inner nodes.
        leaf_face: ``(L,)`` control face of each leaf.
        leaf_group: ``(L,)`` group of each leaf.
        leaf_row: ``(L,)`` row of the leaf in its group's control table.
        leaf_affine: ``(L, 2, 3)`` ``[A | c]`` with ``st = A @ uv + c`` (``uv`` of the face).
        valences: ``(G,)`` valence of each smooth group (``valences[0] = 6``, the regular
            group); ``-1`` for feature groups.
        features: ``(G,)`` per group None (smooth, :mod:`loopdiff.eigen` tables by valence) or
            the :mod:`loopdiff.feature_tables` patch of a feature group.
        controls: per group, ``(L_g, K_g)`` control vertex ids into ``[X; X_virtual]``.
    """

    num_vertices: int
    num_faces: int
    virtual: sp.csr_matrix
    node_child: np.ndarray
    node_leaf: np.ndarray
    leaf_face: np.ndarray
    leaf_group: np.ndarray
    leaf_row: np.ndarray
    leaf_affine: np.ndarray
    valences: np.ndarray
    features: tuple[object | None, ...]
    controls: tuple[np.ndarray, ...]

    @property
    def max_depth(self) -> int:
        """Depth of the deepest leaf (0 when every face is one patch)."""
        depth = np.zeros(self.node_child.size, dtype=np.int64)
        inner = np.flatnonzero(self.node_child >= 0)
        for node in inner:  # parents come before their children
            depth[self.node_child[node] : self.node_child[node] + 4] = depth[node] + 1
        return int(depth.max()) if depth.size else 0

    @property
    def face_refined(self) -> np.ndarray:
        """``(F,)`` bool: faces evaluated through refined sub-patches."""
        return self.node_child[: self.num_faces] >= 0

    def leaf_probes(self) -> tuple[np.ndarray, np.ndarray]:
        """One parameter inside each leaf: ``(face (L,), uv (L, 2))`` (the leaf's centroid)."""
        a = self.leaf_affine[:, :, :2]
        c = self.leaf_affine[:, :, 2]
        centre = np.full((a.shape[0], 2), 1.0 / 3.0)
        uv = np.linalg.solve(a, (centre - c)[:, :, None])[:, :, 0]
        return self.leaf_face.copy(), uv

    @classmethod
    def build(cls, topo: MeshTopology) -> PatchLayout:
        nv, nf = topo.num_vertices, topo.num_faces
        ev = topo.extraordinary()
        corner_ev = ev[topo.faces]  # (F, 3)
        n_ev = corner_ev.sum(axis=1)
        isolated = n_ev >= 2

        # Leaves as lists of (half-edge in its mesh, mesh id, affine A, c); mesh 0 = coarse,
        # mesh 1 = once refined.
        direct = np.flatnonzero(~isolated)
        rot = np.where(n_ev[direct] == 1, np.argmax(corner_ev[direct], axis=1), 0)
        leaf_h = [3 * direct + rot]
        leaf_mesh = [np.zeros(direct.size, dtype=np.int64)]
        rot_a = np.stack([ROTATIONS[r][0] for r in range(3)])
        rot_c = np.stack([ROTATIONS[r][1] for r in range(3)])
        leaf_a = [rot_a[rot]]
        leaf_c = [rot_c[rot]]
        leaf_face = [direct]
        leaf_sub = [np.zeros(direct.size, dtype=np.int64)]

        fine: MeshTopology | None = None
        virtual = sp.csr_matrix((0, nv))
        iso = np.flatnonzero(isolated)
        if iso.size:
            ref = refine(topo)
            fine = MeshTopology.from_faces(ref.faces, ref.num_vertices)
            sub_faces = (4 * iso[:, None] + np.arange(4)[None, :]).reshape(-1)
            fev = fine.extraordinary()[fine.faces[sub_faces]]
            if (fev.sum(axis=1) > 1).any():  # cannot happen on a closed mesh
                raise AssertionError("one refinement step did not isolate extraordinary vertices")
            srot = np.where(fev.any(axis=1), np.argmax(fev, axis=1), 0)
            sub_j = np.tile(np.arange(4), iso.size)
            m = np.stack([np.array(SUBFACE_MAPS[j][0]) for j in range(4)])[sub_j]
            mc = np.stack([np.array(SUBFACE_MAPS[j][1]) for j in range(4)])[sub_j]
            leaf_h.append(3 * sub_faces + srot)
            leaf_mesh.append(np.ones(sub_faces.size, dtype=np.int64))
            leaf_a.append(np.einsum("lij,ljk->lik", rot_a[srot], m))
            leaf_c.append(np.einsum("lij,lj->li", rot_a[srot], mc) + rot_c[srot])
            leaf_face.append(np.repeat(iso, 4))
            leaf_sub.append(sub_j)

        h = np.concatenate(leaf_h)
        mesh = np.concatenate(leaf_mesh)
        a = np.concatenate(leaf_a)
        c = np.concatenate(leaf_c)
        face = np.concatenate(leaf_face)
        sub = np.concatenate(leaf_sub)
        # Order leaves by (face, sub-face) so each face's leaves are contiguous.
        order = np.lexsort((sub, face))
        h, mesh, a, c, face = h[order], mesh[order], a[order], c[order], face[order]
        face_leaf = np.zeros(nf, dtype=np.int64)
        first = np.r_[True, face[1:] != face[:-1]]
        face_leaf[face[first]] = np.flatnonzero(first)

        valence = np.zeros(h.size, dtype=np.int64)
        valence[mesh == 0] = topo.valence[topo.origin(h[mesh == 0])]
        if fine is not None:
            valence[mesh == 1] = fine.valence[fine.origin(h[mesh == 1])]
        valences = np.unique(np.concatenate([[6], valence]))
        valences = np.concatenate([[6], valences[valences != 6]])
        group_of_valence = {int(v): g for g, v in enumerate(valences)}
        group = np.array([group_of_valence[int(v)] for v in valence], dtype=np.int64)

        # Control vertices; refined-mesh ids go through a compact virtual-vertex numbering.
        rings: list[np.ndarray] = []
        leaf_row = np.zeros(h.size, dtype=np.int64)
        used_fine: list[np.ndarray] = []
        for g, n in enumerate(valences):
            sel = np.flatnonzero(group == g)
            leaf_row[sel] = np.arange(sel.size)
            ring = np.zeros((sel.size, int(n) + 6), dtype=np.int64)
            coarse_sel = sel[mesh[sel] == 0]
            fine_sel = sel[mesh[sel] == 1]
            pos = np.searchsorted(sel, coarse_sel)
            if coarse_sel.size:
                ring[pos] = topo.patch_ring(h[coarse_sel])
            if fine_sel.size:
                assert fine is not None
                ring[np.searchsorted(sel, fine_sel)] = -1 - fine.patch_ring(h[fine_sel])
                used_fine.append(fine.patch_ring(h[fine_sel]).reshape(-1))
            rings.append(ring)
        if used_fine:
            used = np.unique(np.concatenate(used_fine))
            virtual = ref.matrix[used]
            for ring in rings:
                neg = ring < 0
                ring[neg] = nv + np.searchsorted(used, -1 - ring[neg])
        affine = np.concatenate([a, c[:, :, None]], axis=2)
        # Quadtree: isolated faces get four leaf children, in sub-face order.
        node_child = np.full(nf + 4 * iso.size, -1, dtype=np.int64)
        node_child[iso] = nf + 4 * np.arange(iso.size)
        node_leaf = np.full(node_child.size, -1, dtype=np.int64)
        node_leaf[direct] = face_leaf[direct]
        if iso.size:
            kids = (nf + 4 * np.arange(iso.size)[:, None] + np.arange(4)[None, :]).reshape(-1)
            node_leaf[kids] = (face_leaf[iso][:, None] + np.arange(4)[None, :]).reshape(-1)
        return cls(
            num_vertices=nv,
            num_faces=nf,
            virtual=virtual.tocsr(),
            node_child=node_child,
            node_leaf=node_leaf,
            leaf_face=face,
            leaf_group=group,
            leaf_row=leaf_row,
            leaf_affine=affine,
            valences=valences.astype(np.int64),
            features=(None,) * valences.size,
            controls=tuple(rings),
        )

    @property
    def num_leaves(self) -> int:
        return int(self.leaf_group.size)

    @property
    def num_virtual(self) -> int:
        return int(self.virtual.shape[0])
