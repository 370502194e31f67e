"""Patch layout of a mesh with boundaries, creases or corners.

Faces are taken level by level.  A face becomes a leaf patch when

* its three corners are smooth (no sharp edge, no tag, not on a boundary) and at most one has
  valence != 6: a patch of :mod:`loopdiff.eigen` exactly as on closed meshes; or
* its neighbourhood (:mod:`loopdiff.neighbourhood`) has no semi-sharp feature left and at most
  one irregular corner: a :mod:`loopdiff.feature_tables` patch, shared by every face with the
  same neighbourhood key.

Every other face is refined once more, locally: the faces touching its corners are cut out
(bow-ties split), refined with the sharp rules, and its four sub-faces are examined at the next
level.  One step isolates irregular corners; a semi-sharp feature of sharpness ``s`` takes
``ceil(s)`` steps to decay.  Vertices of refined levels are *virtual vertices*, rows of the
composed local subdivision matrices, so everything stays a linear map of the user's control
vertices.

Only the faces touching their corners are needed to refine a face exactly: the sub-faces'
neighbourhoods consist of the even vertices of the corners and the odd vertices of edges
incident to them, whose masks live in those faces.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .creases import SharpnessTags, _edge_ids
from .feature_tables import patch_table
from .neighbourhood import NotADisk, face_neighbourhood, prepare_level, split_fans
from .patches import ROTATIONS, PatchLayout
from .refine import SUBFACE_MAPS
from .refine_sharp import refine_sharp
from .rules import VertexRule
from .topology import MeshTopology

__all__ = ["MAX_DEPTH", "build_feature_layout"]

#: Refinement levels beyond which a face is reported instead of refined further (sharpness
#: >= 10 is infinite, so no valid input needs more than 11).
MAX_DEPTH = 12

_SUB_A = np.array([np.array(m[0]) for m in SUBFACE_MAPS])
_SUB_C = np.array([np.array(m[1]) for m in SUBFACE_MAPS])
_ROT_A = np.stack([r[0] for r in ROTATIONS])
_ROT_C = np.stack([r[1] for r in ROTATIONS])


def _submesh(
    topo: MeshTopology, tags: SharpnessTags, faces: np.ndarray
) -> tuple[SharpnessTags, np.ndarray, np.ndarray]:
    """Faces touching the corners of ``faces``, as a mesh of their own with this level's tags.

    Returns:
        ``(tags, face_ids, origin)``: the submesh's tags, the level's id of each submesh face and
        the level's vertex of each submesh vertex.
    """
    corners = np.zeros(topo.num_vertices, dtype=bool)
    corners[topo.faces[faces].reshape(-1)] = True
    face_ids = np.flatnonzero(corners[topo.faces].any(axis=1))
    split, origin = split_fans(topo.faces[face_ids], topo.num_vertices)
    sub = MeshTopology.from_faces(split, origin.size, allow_boundary=True, min_valence=1)
    ids = _edge_ids(topo, origin[sub.edges])
    edge = tags.edge[ids]
    sub_tags = SharpnessTags.from_arrays(sub, edge, tags.vertex[origin], tags.boundary)
    return sub_tags, face_ids, origin


def build_feature_layout(tags: SharpnessTags) -> PatchLayout:
    """Leaf patches of the mesh of ``tags`` (boundaries, creases and corners allowed)."""
    topo0 = tags.topology
    nv, nf = topo0.num_vertices, topo0.num_faces

    node_child = np.full(nf, -1, dtype=np.int64)  # grows by four per refined node
    node_a = np.tile(np.identity(2), (nf, 1, 1))
    node_c = np.zeros((nf, 2))
    node_face = np.arange(nf)
    affine_a, affine_c, faces_of_node = [node_a], [node_c], [node_face]

    leaf_node: list[np.ndarray] = []
    leaf_level: list[np.ndarray] = []
    leaf_rot: list[np.ndarray] = []
    leaf_group_key: list[tuple[str, object]] = []
    leaf_controls: list[np.ndarray] = []
    level_rows: list[sp.csr_matrix] = [sp.identity(nv, format="csr")]

    topo, level_tags = topo0, tags
    work_nodes = np.arange(nf)
    work_faces = np.arange(nf)
    num_nodes = nf
    depth = 0
    while work_faces.size:
        rule, _ = level_tags.classify()
        smooth = (rule == VertexRule.SMOOTH) & ~topo.boundary_vertex
        fc = topo.faces[work_faces]
        ev = topo.extraordinary()
        n_ev = ev[fc].sum(axis=1)
        plain = smooth[fc].all(axis=1)
        direct = plain & (n_ev <= 1)
        refine_mask = plain & (n_ev >= 2)

        # Smooth patches, as on closed meshes.
        sel = np.flatnonzero(direct)
        rot = np.where(n_ev[sel] == 1, np.argmax(ev[fc[sel]], axis=1), 0)
        h = 3 * work_faces[sel] + rot
        val = topo.valence[topo.origin(h)]
        for n in np.unique(val):
            part = val == n
            rings = topo.patch_ring(h[part])
            for k in range(part.sum()):
                leaf_group_key.append(("valence", int(n)))
                leaf_controls.append(rings[k])
            leaf_node.append(work_nodes[sel[part]])
            leaf_level.append(np.full(int(part.sum()), depth))
            leaf_rot.append(rot[part])

        # Feature patches, one neighbourhood at a time (they lie along features only).
        feature = np.flatnonzero(~plain)
        if feature.size:
            level = prepare_level(level_tags)
            f_nodes, f_rots = [], []
            for i in feature.tolist():
                f = int(work_faces[i])
                nb = face_neighbourhood(level, f, 0)
                irr = nb.irregular
                if not nb.resolved or irr.sum() >= 2:
                    refine_mask[i] = True
                    continue
                r = int(np.argmax(irr)) if irr.any() else 0
                if r:
                    nb = face_neighbourhood(level, f, r)
                try:
                    patch_table(nb.key)  # cached per key; builds it now to see that it can
                except NotADisk:
                    refine_mask[i] = True
                    continue
                leaf_group_key.append(("feature", nb.key))
                leaf_controls.append(nb.vertices)
                f_nodes.append(int(work_nodes[i]))
                f_rots.append(r)
            leaf_node.append(np.array(f_nodes, dtype=np.int64))
            leaf_level.append(np.full(len(f_nodes), depth))
            leaf_rot.append(np.array(f_rots, dtype=np.int64))

        todo = np.flatnonzero(refine_mask)
        if not todo.size:
            break
        if depth >= MAX_DEPTH:
            f0 = _node_face(faces_of_node, int(work_nodes[todo[0]]))
            raise ValueError(
                f"face {f0} still needs refinement after {MAX_DEPTH} levels (sharpness too high?)"
            )
        sub_tags, face_ids, origin = _submesh(topo, level_tags, work_faces[todo])
        ref = refine_sharp(sub_tags)
        level_rows.append((ref.matrix @ level_rows[-1][origin]).tocsr())
        pos = np.searchsorted(face_ids, work_faces[todo])
        parents = work_nodes[todo]
        kids = num_nodes + 4 * np.arange(todo.size)
        node_child = np.concatenate([node_child, np.full(4 * todo.size, -1, dtype=np.int64)])
        node_child[parents] = kids
        pa = _gather(affine_a, parents)
        pc = _gather(affine_c, parents)
        pf = _gather(faces_of_node, parents)
        ka = np.einsum("jab,pbc->pjac", _SUB_A, pa).reshape(-1, 2, 2)
        kc = (np.einsum("jab,pb->pja", _SUB_A, pc) + _SUB_C[None]).reshape(-1, 2)
        affine_a.append(ka)
        affine_c.append(kc)
        faces_of_node.append(np.repeat(pf, 4))
        work_nodes = (kids[:, None] + np.arange(4)[None, :]).reshape(-1)
        work_faces = (4 * pos[:, None] + np.arange(4)[None, :]).reshape(-1)
        num_nodes += 4 * todo.size
        topo, level_tags = ref.fine, ref.tags
        depth += 1

    all_a = np.concatenate(affine_a)
    all_c = np.concatenate(affine_c)
    all_face = np.concatenate(faces_of_node)
    nodes = np.concatenate(leaf_node) if leaf_node else np.zeros(0, dtype=np.int64)
    levels = np.concatenate(leaf_level) if leaf_level else np.zeros(0, dtype=np.int64)
    rots = np.concatenate(leaf_rot) if leaf_rot else np.zeros(0, dtype=np.int64)
    # leaf_controls / leaf_group_key were appended in the same order as nodes.
    n_leaves = nodes.size

    # Virtual vertices: the rows of refined levels' vertices that some leaf uses.
    used_per_level: dict[int, np.ndarray] = {}
    for lv in range(1, len(level_rows)):
        at_level = [leaf_controls[i] for i in np.flatnonzero(levels == lv)]
        if at_level:
            used_per_level[lv] = np.unique(np.concatenate(at_level))
    virtual_rows = []
    offset = nv
    level_offset: dict[int, int] = {}
    for lv, used in used_per_level.items():
        level_offset[lv] = offset
        virtual_rows.append(level_rows[lv][used])
        offset += used.size
    virtual = sp.vstack(virtual_rows).tocsr() if virtual_rows else sp.csr_matrix((0, nv))

    # Groups: index 0 is the regular smooth group, as on closed meshes.
    group_index: dict[tuple[str, object], int] = {("valence", 6): 0}
    group_keys: list[tuple[str, object]] = [("valence", 6)]
    leaf_group = np.zeros(n_leaves, dtype=np.int64)
    for i, gkey in enumerate(leaf_group_key):
        if gkey not in group_index:
            group_index[gkey] = len(group_keys)
            group_keys.append(gkey)
        leaf_group[i] = group_index[gkey]
    controls: list[list[np.ndarray]] = [[] for _ in group_keys]
    leaf_row = np.zeros(n_leaves, dtype=np.int64)
    for i in range(n_leaves):
        ctrl = leaf_controls[i]
        lvl = int(levels[i])
        if lvl:
            ctrl = level_offset[lvl] + np.searchsorted(used_per_level[lvl], ctrl)
        grp = int(leaf_group[i])
        leaf_row[i] = len(controls[grp])
        controls[grp].append(ctrl)
    valences = np.array(
        [int(k[1]) if k[0] == "valence" else -1 for k in group_keys],  # type: ignore[call-overload]
        dtype=np.int64,
    )
    features = tuple(
        None if k[0] == "valence" else patch_table(k[1])  # type: ignore[arg-type]
        for k in group_keys
    )
    size = [int(valences[g]) + 6 if feat is None else feat.size for g, feat in enumerate(features)]
    control_tables = tuple(
        np.stack(c).astype(np.int64) if c else np.zeros((0, size[g]), dtype=np.int64)
        for g, c in enumerate(controls)
    )

    la = np.einsum("lab,lbc->lac", _ROT_A[rots], all_a[nodes])
    lc = np.einsum("lab,lb->la", _ROT_A[rots], all_c[nodes]) + _ROT_C[rots]
    node_leaf = np.full(num_nodes, -1, dtype=np.int64)
    node_leaf[nodes] = np.arange(n_leaves)
    return PatchLayout(
        num_vertices=nv,
        num_faces=nf,
        virtual=virtual,
        node_child=node_child,
        node_leaf=node_leaf,
        leaf_face=all_face[nodes],
        leaf_group=leaf_group,
        leaf_row=leaf_row,
        leaf_affine=np.concatenate([la, lc[:, :, None]], axis=2),
        valences=valences,
        features=features,
        controls=control_tables,
    )


def _gather(chunks: list[np.ndarray], index: np.ndarray) -> np.ndarray:
    """Rows ``index`` of the concatenation of ``chunks`` (node arrays grown level by level)."""
    return np.concatenate(chunks)[index]


def _node_face(chunks: list[np.ndarray], node: int) -> int:
    return int(np.concatenate(chunks)[node])
