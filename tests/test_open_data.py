"""Real meshes with boundaries and feature lines (``../shared/data/meshes``; skipped if absent).

Oracles: the boundary limit mask ``(p₋ + 4p + p₊)/6`` and the crease limit mask, both written
out here from the mesh's own boundary loops / crease chains; OpenSubdiv is covered elsewhere.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from oracles import boundary_loops

import loopdiff
from loopdiff import TopologyError
from loopdiff.creases import tag_creases

MESH_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes"


def _load(name: str, process: bool = True) -> tuple[np.ndarray, np.ndarray]:
    path = MESH_DIR / f"{name}.obj"
    if not path.exists():
        pytest.skip(f"{path} not found (see ../shared/data)")
    mesh = trimesh.load(path, process=process, force="mesh")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _decimated_bunny(target: int) -> tuple[np.ndarray, np.ndarray]:
    import fast_simplification

    v, f = _load("stanford-bunny")
    v2, f2 = fast_simplification.simplify(v, f, target_reduction=1 - target / len(f))
    return np.asarray(v2, dtype=np.float64), np.asarray(f2, dtype=np.int64)


def _check_open_mesh(v: np.ndarray, f: np.ndarray) -> None:
    surf = loopdiff.LoopSurface(f, len(v))
    x = torch.from_numpy(v)
    pts, tris, nrm = surf.tessellate(x, 2, return_normals=True)
    assert tris.shape == (16 * len(f), 3)
    assert torch.isfinite(pts).all() and torch.isfinite(nrm).all()
    assert torch.allclose(nrm.norm(dim=1), torch.ones(len(nrm), dtype=nrm.dtype))
    loops = boundary_loops(f)
    assert loops, "expected an open mesh"
    b = np.concatenate(loops)
    prev = np.concatenate([np.roll(loop, 1) for loop in loops])
    succ = np.concatenate([np.roll(loop, -1) for loop in loops])
    mask = (v[prev] + 4 * v[b] + v[succ]) / 6
    grid = surf.tessellation(2)
    diag = np.linalg.norm(v.max(0) - v.min(0))
    got = pts.numpy()[grid.vertex_point[b]]
    assert np.abs(got - mask).max() <= 1e-12 * diag
    assert np.abs(surf.limit_points(x).numpy()[b] - mask).max() <= 1e-12 * diag


def test_alligator_evaluates_and_tessellates_with_its_boundary_on_the_bspline():
    _check_open_mesh(*_load("alligator"))


def test_open_bunny_evaluates_and_tessellates_with_its_boundary_on_the_bspline():
    _check_open_mesh(*_load("stanford-bunny"))


def test_decimated_open_bunny_evaluates_and_tessellates_cleanly():
    v, f = _decimated_bunny(2000)
    assert 1800 <= len(f) <= 2200
    _check_open_mesh(v, f)


def test_fandisk_creases_at_30_degrees_stay_sharp_in_the_limit():
    v, f = _load("fandisk")
    edges, sharp = tag_creases(v, f, 30.0)
    surf = loopdiff.LoopSurface(f, len(v), creases=(edges, sharp))
    x = torch.from_numpy(v)
    topo = surf.topology
    # Crease vertices with exactly two crease edges: the limit is the crease curve's mask.
    count = np.bincount(edges.reshape(-1), minlength=len(v))
    chain = {}
    for a, b in edges:
        chain.setdefault(int(a), []).append(int(b))
        chain.setdefault(int(b), []).append(int(a))
    crease = np.array([i for i in range(len(v)) if count[i] == 2 and not topo.boundary_vertex[i]])
    assert crease.size > 100
    mask = np.array([v[chain[i][0]] + 4 * v[i] + v[chain[i][1]] for i in crease]) / 6
    diag = np.linalg.norm(v.max(0) - v.min(0))
    assert np.abs(surf.limit_points(x).numpy()[crease] - mask).max() <= 1e-12 * diag
    # Across every crease edge the two faces' limit normals at the edge midpoint still differ
    # by about the control mesh's dihedral angle: the feature line is not smoothed away.
    e_of_h = topo.halfedge_edge
    lookup = {tuple(sorted(map(int, e))): i for i, e in enumerate(topo.edges)}
    crease_ids = np.array([lookup[tuple(sorted(map(int, e)))] for e in edges])
    h = np.flatnonzero(np.isin(e_of_h, crease_ids) & (topo.twin >= 0))
    h = h[h < topo.twin[h]]
    t = topo.twin[h]
    corner_uv = np.array([[0.5, 0.0], [0.5, 0.5], [0.0, 0.5]])  # midpoint of edge k of a face
    n1 = surf.evaluate(x, torch.from_numpy(h // 3), torch.from_numpy(corner_uv[h % 3])).normal
    n2 = surf.evaluate(x, torch.from_numpy(t // 3), torch.from_numpy(corner_uv[t % 3])).normal
    limit_angle = np.degrees(np.arccos(np.clip((n1 * n2).sum(1).numpy(), -1, 1)))
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    control_angle = np.degrees(np.arccos(np.clip((fn[h // 3] * fn[t // 3]).sum(1), -1, 1)))
    assert np.median(limit_angle) > 0.8 * np.median(control_angle)
    assert (limit_angle > 15.0).mean() > 0.95
    # The smooth surface of the same control mesh rounds them off.
    smooth = loopdiff.LoopSurface(f, len(v))
    s1 = smooth.evaluate(x, torch.from_numpy(h // 3), torch.from_numpy(corner_uv[h % 3])).normal
    s2 = smooth.evaluate(x, torch.from_numpy(t // 3), torch.from_numpy(corner_uv[t % 3])).normal
    assert np.abs((s1 * s2).sum(1).numpy() - 1).max() < 1e-9


@pytest.mark.parametrize(
    ("name", "element"),
    [("suzanne", "non-manifold edge"), ("teapot", "non-manifold vertex"), ("beetle", "vertex")],
)
def test_non_manifold_real_meshes_are_rejected_naming_the_element(name, element):
    v, f = _load(name)  # as trimesh loads them by default (duplicate vertices merged)
    with pytest.raises(TopologyError) as info:
        loopdiff.LoopSurface(f, len(v))
    msg = str(info.value)
    assert element in msg and any(ch.isdigit() for ch in msg), msg
