"""Valence-equalizing edge flips (fitting.flips): topology, orientation and shape are kept."""

import numpy as np
import pytest

from fitting.flips import equalize_valence
from loopdiff import MeshTopology


def _fan_disk(n: int, bumps: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A disk of two rings: a centre of valence ``n``, an inner ring of ``n`` vertices (each
    joined to the centre) and an outer ring of ``2 n``; ``bumps`` lifts the inner ring."""
    t_in = 2 * np.pi * np.arange(n) / n
    t_out = 2 * np.pi * (np.arange(2 * n) + 0.5) / (2 * n)
    inner = np.stack([0.5 * np.cos(t_in), 0.5 * np.sin(t_in), np.full(n, bumps)], 1)
    outer = np.stack([np.cos(t_out), np.sin(t_out), np.zeros(2 * n)], 1)
    verts = np.concatenate([[[0.0, 0.0, 0.0]], inner, outer])
    tris = []
    for i in range(n):
        a, b = 1 + i, 1 + (i + 1) % n
        o0, o1, o2 = 1 + n + 2 * i, 1 + n + (2 * i + 1) % (2 * n), 1 + n + (2 * i + 2) % (2 * n)
        tris += [(0, a, b), (a, o0, o1), (a, o1, b), (b, o1, o2)]
    return verts, np.array(tris)


def _valence(tris: np.ndarray, nv: int) -> np.ndarray:
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    e = np.unique(e, axis=0)
    return np.bincount(e.ravel(), minlength=nv)


def _normals(verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    p = verts[tris]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def _boundary_edges(tris: np.ndarray) -> set[tuple[int, int]]:
    half = {(int(a), int(b)) for t in tris for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    return {e for e in half if (e[1], e[0]) not in half}


def test_planar_fan_is_regularized_without_changing_the_disk():
    verts, tris = _fan_disk(24)
    assert _valence(tris, len(verts))[0] == 24
    out = equalize_valence(verts, tris)
    val = _valence(out, len(verts))
    assert val[0] <= 8 and val.max() <= 9  # flips stop at ideal + excess (6 + 2)
    # same disk: manifold, one boundary (the same edges), consistently oriented upwards, and
    # the triangles still tile the same area without overlap
    topo = MeshTopology.from_faces(out, len(verts), allow_boundary=True)
    assert topo.num_faces == len(tris)
    assert _boundary_edges(out) == _boundary_edges(tris)
    n = _normals(verts, out)
    assert (n[:, 2] > 0).all()
    assert np.isclose(0.5 * n[:, 2].sum(), 0.5 * _normals(verts, tris)[:, 2].sum())
    ideal = np.where(np.arange(len(verts)) <= 24, 6, 4)  # centre and inner ring inside
    energy = [float(((_valence(t, len(verts)) - ideal) ** 2).sum()) for t in (tris, out)]
    assert energy[1] < energy[0]


def test_bent_faces_are_not_flipped():
    # the inner ring lifted by 1.0 over a radius of 0.5: the fan's faces meet at ~50°
    verts, tris = _fan_disk(24, bumps=1.0)
    out = equalize_valence(verts, tris, max_angle=30.0)
    centre_faces = {tuple(sorted(t)) for t in tris if 0 in t}
    assert centre_faces <= {tuple(sorted(t)) for t in out}
    # allowed to bend further, the same mesh is regularized
    assert _valence(equalize_valence(verts, tris, max_angle=150.0), len(verts))[0] < 24


def _uv_sphere(n: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    """A UV sphere: ``n`` meridians, rings at polar angles 10°, 30°, ..., 170°, two poles of
    valence ``n``; returns (verts, faces, north, south), faces outward."""
    theta = np.radians(np.arange(10, 171, 20))
    phi = 2 * np.pi * np.arange(n) / n
    rings = [
        np.stack([np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.full(n, np.cos(t))], 1)
        for t in theta
    ]
    verts = np.concatenate([*rings, np.array([[0, 0, 1.0], [0, 0, -1.0]])])
    north, south = len(verts) - 2, len(verts) - 1
    tris = [(north, j, (j + 1) % n) for j in range(n)]
    for k in range(len(theta) - 1):
        for j in range(n):
            a, b = k * n + j, k * n + (j + 1) % n
            c, d = a + n, b + n
            tris += [(a, c, d), (a, d, b)]
    last = (len(theta) - 1) * n
    tris += [(south, last + (j + 1) % n, last + j) for j in range(n)]
    return verts, np.array(tris), north, south


def test_closed_mesh_stays_closed_and_keeps_its_genus():
    verts, tris, north, south = _uv_sphere(20)
    p = verts[tris]
    assert np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])).min() > 0
    out = equalize_valence(verts, tris)
    topo = MeshTopology.from_faces(out, len(verts))
    assert topo.num_faces == len(tris)
    val = _valence(out, len(verts))
    assert val[north] <= 8 and val[south] <= 8
    # still outward everywhere (vertices did not move, no face turned over)
    p = verts[out]
    assert np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])).min() > 0


def test_feature_lines_keep_their_faces():
    # a flat double cone: two fans of valence 20 meeting at a 168° rim; flipping next to the
    # rim would change the faces that meet there (or run an edge through the inside)
    n = 20
    t = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(t), np.sin(t), np.zeros(n)], 1)
    verts = np.concatenate([ring, [[0, 0, 0.1], [0, 0, -0.1]]])
    top, bottom = n, n + 1
    tris = np.array(
        [(top, i, (i + 1) % n) for i in range(n)] + [(bottom, (i + 1) % n, i) for i in range(n)]
    )
    assert np.array_equal(equalize_valence(verts, tris), tris)


def test_no_flip_duplicates_an_edge_or_drops_a_vertex_below_three_edges():
    rng = np.random.default_rng(0)
    verts, tris = _fan_disk(16)
    verts = verts + 0.01 * rng.standard_normal(verts.shape) * np.array([1, 1, 0])
    out = equalize_valence(verts, tris)
    e = np.sort(np.concatenate([out[:, [0, 1]], out[:, [1, 2]], out[:, [2, 0]]]), axis=1)
    counts = np.unique(e, axis=0, return_counts=True)[1]
    assert counts.max() <= 2
    assert _valence(out, len(verts)).min() >= 2  # outer-ring vertices keep their two edges
    interior = np.setdiff1d(np.arange(len(verts)), np.unique(list(_boundary_edges(out))))
    assert _valence(out, len(verts))[interior].min() >= 3


@pytest.mark.parametrize("passes", [0, 1])
def test_passes_bound_the_work(passes):
    verts, tris = _fan_disk(24)
    out = equalize_valence(verts, tris, passes=passes)
    if passes == 0:
        assert np.array_equal(out, tris)
    else:
        assert _valence(out, len(verts))[0] < 24
