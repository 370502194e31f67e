"""Demo: exact evaluation of a Loop limit surface, with pictures.

Run ``python -m loopdiff.demo --out out/demo`` (``make demo``).  Everything is generated here
(no downloads, no external data), deterministically from ``--seed``, headless.  Writes to
``--out``:

* ``control.obj`` — a closed control mesh ("blob") with extraordinary vertices of valences 3–8,
  several of them sharing faces;
* ``limit.ply`` — the limit surface tessellated at ``--level`` with the exact limit normals;
* ``summary.json`` — counts, valence histogram, timings and exactness checks;
* ``limit_over_control.png``, ``isolines.png``, ``curvature.png``, ``eigenbasis.png``.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import torch

from . import LoopSurface, MeshTopology, eigenstructure, save_mesh, subdivide, to_trimesh
from .io import save_json

__all__ = [
    "blob_mesh",
    "eigenbasis_functions",
    "face_coloring",
    "face_grid",
    "main",
    "valence_fan",
]

VALENCE_RANGE = (3, 8)


# ----------------------------------------------------------------------------- control mesh
def _edge_faces(faces: np.ndarray) -> dict[tuple[int, int], int]:
    """Directed edge ``(a, b)`` -> the face that has it."""
    return {(int(t[k]), int(t[(k + 1) % 3])): f for f, t in enumerate(faces) for k in range(3)}


def _flip(faces: np.ndarray, a: int, b: int) -> tuple[np.ndarray, int, int] | None:
    """Flip edge ``a-b``; returns ``(new faces, c, d)`` with new edge ``c-d``, or None if the
    flip would create an existing edge."""
    ef = _edge_faces(faces)
    f1, f2 = ef[(a, b)], ef[(b, a)]
    c = next(int(v) for v in faces[f1] if v not in (a, b))
    d = next(int(v) for v in faces[f2] if v not in (a, b))
    if (c, d) in ef or (d, c) in ef:
        return None
    out = faces.copy()
    out[f1] = (a, d, c)  # (a, b, c) and (b, a, d) -> (a, d, c) and (d, b, c): still CCW
    out[f2] = (d, b, c)
    return out, c, d


def _retarget(
    faces: np.ndarray, v: int, target: int, rng: np.random.Generator, fixed: set[int]
) -> np.ndarray:
    """Edge flips that bring vertex ``v`` to valence ``target`` while every vertex stays in
    :data:`VALENCE_RANGE` and the vertices in ``fixed`` keep theirs."""
    lo, hi = VALENCE_RANGE
    for _ in range(20):
        val = np.bincount(faces.reshape(-1))
        if val[v] == target:
            return faces
        ef = _edge_faces(faces)
        cands: list[tuple[int, int]] = []
        for (a, b), f in ef.items():
            if a > b:
                continue
            c = next(int(x) for x in faces[f] if x not in (a, b))
            d = next(int(x) for x in faces[ef[(b, a)]] if x not in (a, b))
            if val[v] > target and v not in (a, b):
                continue
            if val[v] < target and v not in (c, d):
                continue
            if {a, b, c, d} & fixed:
                continue
            if min(val[a], val[b]) - 1 < lo or max(val[c], val[d]) + 1 > hi:
                continue
            cands.append((a, b))
        rng.shuffle(cands)
        for a, b in cands:
            res = _flip(faces, a, b)
            if res is not None:
                faces = res[0]
                break
        else:
            raise RuntimeError(f"cannot bring vertex {v} to valence {target}")
    raise RuntimeError(f"cannot bring vertex {v} to valence {target}")


def blob_mesh(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A closed "blob" control mesh with extraordinary vertices of valences 3 to 8.

    An icosphere (42 vertices, 80 faces, valences 5 and 6) gets edge flips that set chosen
    vertices to valences 3, 4, 7 and 8 (the flips also make neighbours of valence 4, 5 and 7,
    so many faces have two or three extraordinary corners); the vertices are relaxed on the
    sphere, pushed out into four lobes with a dent between them, and jittered.

    Returns:
        ``(vertices (42, 3) float64, faces (80, 3) int64)``, faces counter-clockwise.
    """
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=1)
    unit = np.asarray(ico.vertices, dtype=np.float64).copy()
    for attempt in range(100):  # a random choice of vertices can get stuck: try another one
        rng = np.random.default_rng(seed if attempt == 0 else [seed, attempt])
        faces = np.asarray(ico.faces, dtype=np.int64).copy()
        val = np.bincount(faces.reshape(-1))
        fives = rng.permutation(np.flatnonzero(val == 5))
        sixes = rng.permutation(np.flatnonzero(val == 6))
        fixed: set[int] = set()
        plan = ((fives[0], 3), (sixes[0], 8), (fives[1], 4), (sixes[1], 7), (sixes[2], 8))
        try:
            for v, target in plan:
                faces = _retarget(faces, int(v), target, rng, fixed)
                fixed.add(int(v))
        except RuntimeError:
            continue
        break
    else:  # pragma: no cover - never seen
        raise RuntimeError(f"no valid control mesh for seed {seed}")
    # Relax on the unit sphere so that the flipped triangles are well shaped again.
    nbr = [np.unique(faces[(faces == i).any(1)]) for i in range(len(unit))]
    for _ in range(60):
        mean = np.stack([unit[n[n != i]].mean(0) for i, n in enumerate(nbr)])
        unit = 0.5 * unit + 0.5 * mean
        unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    # Four lobes (tetrahedral directions: saddles between them) and a dent, then a little noise.
    lobes = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])
    lobes /= np.linalg.norm(lobes, axis=1, keepdims=True)
    r = 1.0 + (0.9 * np.exp(-np.sum((unit[:, None] - lobes[None]) ** 2, -1) / 0.28)).sum(1)
    dent = np.array([1.0, -1.0, 1.0]) / np.sqrt(3.0)  # between three lobes, facing the camera
    r -= 0.6 * np.exp(-np.sum((unit - dent) ** 2, -1) / 0.3)
    verts = unit * r[:, None] * np.array([1.1, 1.0, 0.9])
    verts += rng.normal(scale=0.035, size=verts.shape)
    return verts, faces


# ----------------------------------------------------------------------------- sampling
def face_grid(level: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The uniform grid of one face: ``(uv (n, 2), triangles (4**level, 3), centroids
    (4**level, 2))`` with ``n = (2**level + 1)(2**level + 2) / 2``, triangles counter-clockwise
    in ``(u, v)``."""
    den = 1 << level
    index = -np.ones((den + 1, den + 1), dtype=np.int64)
    uv: list[tuple[float, float]] = []
    for i in range(den + 1):
        for j in range(den + 1 - i):
            index[i, j] = len(uv)
            uv.append((i / den, j / den))
    tris = []
    for i in range(den):
        for j in range(den - i):
            tris.append((index[i, j], index[i + 1, j], index[i, j + 1]))
            if i + j + 1 < den:
                tris.append((index[i + 1, j], index[i + 1, j + 1], index[i, j + 1]))
    uv_a, tri_a = np.array(uv), np.array(tris, dtype=np.int64)
    return uv_a, tri_a, uv_a[tri_a].mean(axis=1)


def face_coloring(faces: np.ndarray) -> np.ndarray:
    """``(F,)`` colour classes (greedy, at most 4) such that faces sharing an edge differ."""
    ef = _edge_faces(faces)
    colour = -np.ones(len(faces), dtype=np.int64)
    for f, t in enumerate(faces):
        used = {colour[ef[(int(t[(k + 1) % 3]), int(t[k]))]] for k in range(3)}
        colour[f] = next(c for c in range(4) if c not in used)
    return colour


def _isolines(
    num_faces: int, per_face: int, samples: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Parameters of ``u = const`` and ``v = const`` lines and of the face boundaries.

    Returns ``(line_face (L,), line_uv (L, S, 2), edge_face (3F,), edge_uv (3F, S, 2))``.
    """
    c = np.arange(1, per_face + 1) / (per_face + 1)
    t = np.linspace(0.0, 1.0, samples)
    along = t[None, :] * (1 - c[:, None])  # (n, S)
    const = np.broadcast_to(c[:, None], along.shape)
    u_lines = np.stack([const, along], -1)  # u = c
    v_lines = np.stack([along, const], -1)  # v = c
    one = np.concatenate([u_lines, v_lines])  # (2n, S, 2)
    line_uv = np.tile(one, (num_faces, 1, 1))
    line_face = np.repeat(np.arange(num_faces), len(one))
    z = np.zeros_like(t)
    sides = np.stack([np.stack([t, z], -1), np.stack([1 - t, t], -1), np.stack([z, 1 - t], -1)])
    edge_uv = np.tile(sides, (num_faces, 1, 1))
    edge_face = np.repeat(np.arange(num_faces), 3)
    return line_face, np.clip(line_uv, 0.0, 1.0), edge_face, edge_uv


def _evaluate_lines(
    surf: LoopSurface, x: torch.Tensor, face: np.ndarray, uv: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Positions and normals ``(L, S, 3)`` along the polylines ``face (L,)``, ``uv (L, S, 2)``."""
    n, s = uv.shape[:2]
    res = surf.evaluate(
        x,
        torch.from_numpy(np.repeat(face, s)),
        torch.from_numpy(uv.reshape(-1, 2)).to(x.dtype),
        order=1,
    )
    assert res.normal is not None
    return (res.position.numpy().reshape(n, s, 3), res.normal.numpy().reshape(n, s, 3))


# ----------------------------------------------------------------------------- eigenbasis
def valence_fan(n: int, rings: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed mesh containing a flat disk around a valence-``n`` vertex.

    The disk has ``rings`` rings of regular vertices, ``n`` sectors of the triangular lattice
    (vertex ``0`` is the centre, ring ``k`` has ``k n`` vertices, ids ring by ring, each ring
    counter-clockwise starting on the spoke of sector 0).  A reversed copy of the inner rings is
    glued along the outer ring, which closes the mesh without touching the 2-ring of the centre
    (the only vertices the centre's faces depend on).

    Returns:
        ``(faces (F, 3), lattice (V, 2) planar lattice positions, fan (n,) ids of the faces
        around the centre, in order)``.
    """

    def vid(k: int, j: int, p: int) -> int:
        if k == 0:
            return 0
        if p == k:
            j, p = (j + 1) % n, 0
        return 1 + n * k * (k - 1) // 2 + (j % n) * k + p

    faces: list[tuple[int, int, int]] = []
    fan: list[int] = []
    for j in range(n):
        for a in range(rings):
            for b in range(rings - a):
                k = a + b
                if a == 0 and b == 0:
                    fan.append(len(faces))
                faces.append((vid(k, j, b), vid(k + 1, j, b), vid(k + 1, j, b + 1)))
                if a + b <= rings - 2:
                    faces.append((vid(k + 1, j, b), vid(k + 2, j, b + 1), vid(k + 1, j, b + 1)))
    disk = np.array(faces, dtype=np.int64)
    n_disk = 1 + n * rings * (rings + 1) // 2
    n_inner = 1 + n * rings * (rings - 1) // 2
    back = np.where(disk < n_inner, disk + n_disk, disk)[:, ::-1]
    lattice = np.zeros((n_disk, 2))
    for k in range(1, rings + 1):
        for j in range(n):
            e0 = np.array([np.cos(2 * np.pi * j / n), np.sin(2 * np.pi * j / n)])
            e1 = np.array([np.cos(2 * np.pi * (j + 1) / n), np.sin(2 * np.pi * (j + 1) / n)])
            for p in range(k):
                lattice[vid(k, j, p)] = (k - p) * e0 + p * e1
    lattice = np.concatenate([lattice, lattice[:n_inner]])
    return np.concatenate([disk, back]), lattice, np.array(fan, dtype=np.int64)


def _two_ring_matrix(n: int, faces: np.ndarray) -> np.ndarray:
    """The ``(3n + 1) × (3n + 1)`` subdivision matrix of the centre's 2-ring in
    :func:`valence_fan`'s mesh, read off :func:`loopdiff.subdivide` applied to unit vectors."""
    m = 3 * n + 1
    topo = MeshTopology.from_faces(faces)
    nv = topo.num_vertices
    unit = torch.zeros((nv, nv, 3), dtype=torch.float64)
    unit[torch.arange(nv), torch.arange(nv), 0] = 1.0
    fine, _ = subdivide(unit, faces, levels=1)
    assert isinstance(fine, torch.Tensor)
    matrix = fine[..., 0].T.numpy()  # (V', V): fine = matrix @ coarse
    edge_id = {(int(a), int(b)): e for e, (a, b) in enumerate(topo.edges)}

    def odd(a: int, b: int) -> int:
        return nv + edge_id[(min(a, b), max(a, b))]

    ring1 = list(range(1, n + 1))
    # The fine 2-ring in the coarse 2-ring's order: centre; edge points of the spokes; then per
    # sector the old ring-1 vertex and the edge point between consecutive ring-1 vertices.
    rows = [0] + [odd(0, r) for r in ring1]
    for j in range(n):
        rows += [ring1[j], odd(ring1[j], ring1[(j + 1) % n])]
    if np.abs(matrix[rows, m:]).max() > 0:
        raise AssertionError("2-ring rows depend on vertices outside the 2-ring")
    return matrix[rows, :m]


def eigenbasis_functions(
    n: int = 5, count: int = 8, level: int = 4, height: float = 0.45
) -> dict[str, Any]:
    """Limit surfaces of the first ``count`` right eigenvectors of the local subdivision
    matrix of a valence-``n`` vertex (its 2-ring, ``3n + 1`` control vertices).

    The control net is the flat :func:`valence_fan` with ``xy`` = the characteristic map (the
    subdominant eigenvector pair, scaled so that the 1-ring is a regular ``n``-gon); the
    control heights are the eigenvector, scaled so that the largest height of the limit surface
    is ``+height`` times the radius of its ``xy`` extent.  The surface over the ``n`` faces
    around the centre is evaluated exactly at ``level``.

    Returns:
        dict with ``eigenvalues (count,)``, ``points (count, P, 3)``, ``normals (count, P, 3)``,
        ``triangles (T, 3)``, ``outline (count, M, S, 3)`` (the face boundaries) with
        ``outline_normals``, ``radius`` (of the fan's ``xy`` extent), ``outer_only``
        ``(count,)`` (eigenvectors that vanish on the centre and its 1-ring),
        the ``matrix`` ``(3n+1, 3n+1)``, ``all_eigenvalues`` and ``ring_match`` — the largest
        distance between the matrix's eigenvalues and :func:`loopdiff.eigenstructure`'s ring
        eigenvalues.
    """
    faces, lattice, fan = valence_fan(n)
    a = _two_ring_matrix(n, faces)
    m = a.shape[0]
    w, vecs = np.linalg.eig(a)
    if np.abs(w.imag).max() > 1e-9:
        raise AssertionError("complex eigenvalues")
    w, vecs = w.real, vecs.real
    order = np.argsort(-w, kind="stable")
    w, vecs = w[order], vecs[:, order]
    ring = eigenstructure(n).ring_eigenvalues
    ring_match = float(np.abs(ring[:, None] - w[None, :]).min(axis=1).max())

    # Characteristic map: the λ₁ pair, mapped so that the 1-ring is the regular n-gon.
    lam1 = eigenstructure(n).subdominant
    pair = np.flatnonzero(np.abs(w - lam1) < 1e-9)
    assert len(pair) == 2, w
    theta = 2 * np.pi * np.arange(n) / n
    target = np.stack([np.cos(theta), np.sin(theta)], 1)
    coef, *_ = np.linalg.lstsq(vecs[1 : n + 1, pair], target, rcond=None)
    xy = vecs[:, pair] @ coef
    vecs[:, pair] = xy  # show the pair as the two coordinates of the characteristic map

    surf = LoopSurface(faces)
    uv, tris, _ = face_grid(level)
    k = len(uv)
    face_t = torch.from_numpy(np.repeat(fan, k))
    uv_t = torch.from_numpy(np.tile(uv, (n, 1)))
    triangles = (np.arange(n)[:, None, None] * k + tris[None]).reshape(-1, 3)
    _, _, edge_face, edge_uv = _isolines(n, 1, 2 * (1 << level) + 1)
    edge_face = fan[edge_face]
    nv = surf.num_vertices
    base = np.zeros((nv, 3))
    base[:, :2] = lattice * np.linalg.norm(xy[1])  # outside the 2-ring: irrelevant, any values
    base[:m, :2] = xy
    radius = float(np.linalg.norm(surf(torch.from_numpy(base), face_t, uv_t)[:, :2], axis=1).max())
    pts, nrm, outl, outl_n = [], [], [], []
    for i in range(count):
        x = base.copy()
        x[:m, 2] = vecs[:, i]
        z = surf(torch.from_numpy(x), face_t, uv_t)[:, 2].numpy()
        extreme = z[np.argmax(np.abs(z))]  # scale: max |height| = height * radius, sign: max > 0
        x[:m, 2] *= height * radius / extreme
        xt = torch.from_numpy(x)
        res = surf.evaluate(xt, face_t, uv_t, order=1)
        assert res.normal is not None
        pts.append(res.position.numpy())
        nrm.append(res.normal.numpy())
        o_pts, o_nrm = _evaluate_lines(surf, xt, edge_face, edge_uv)
        outl.append(o_pts)
        outl_n.append(o_nrm)
    return {
        "eigenvalues": w[:count],
        "points": np.stack(pts),
        "normals": np.stack(nrm),
        "triangles": triangles,
        "outline": np.stack(outl),
        "outline_normals": np.stack(outl_n),
        "radius": radius,
        "outer_only": np.abs(vecs[: n + 1, :count]).max(axis=0) < 1e-12,
        "matrix": a,
        "all_eigenvalues": w,
        "ring_match": ring_match,
    }


# ----------------------------------------------------------------------------- main
def _write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as JSON atomically."""
    save_json(data, path)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m loopdiff.demo",
        description="Exact Loop limit-surface evaluation demo: meshes, checks and pictures.",
    )
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--level", type=int, default=4, help="tessellation level (default: 4)")
    p.add_argument("--seed", type=int, default=0, help="seed of the control mesh (default: 0)")
    p.add_argument("--quiet", action="store_true", help="print nothing")
    p.add_argument(
        "--check-level",
        type=int,
        default=5,
        help="levels of ordinary subdivision compared with the limit (default: 5; 0 skips)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the demo; returns the exit status."""
    args = _parser().parse_args(argv)
    if args.level < 1:
        raise SystemExit("--level must be >= 1")
    import matplotlib

    matplotlib.use("Agg")
    import trimesh
    from scipy.spatial import cKDTree

    from . import plot

    t_start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    say = (lambda *a: None) if args.quiet else print
    timings: dict[str, float] = {}

    def tick(name: str, t0: float) -> None:
        timings[name] = round(time.perf_counter() - t0, 4)

    verts, faces = blob_mesh(args.seed)
    save_mesh(to_trimesh(verts, faces), out / "control.obj")
    t0 = time.perf_counter()
    surf = LoopSurface(faces)
    tick("build_LoopSurface_s", t0)
    x = torch.from_numpy(verts)
    valence = surf.valence
    ev = surf.extraordinary
    ev_per_face = ev[faces].sum(1)

    # Limit mesh with exact normals.
    t0 = time.perf_counter()
    pts, tris, nrm = surf.tessellate(x, args.level, return_normals=True)
    tick(f"tessellate_level{args.level}_with_normals_first_call_s", t0)  # + per-valence tables
    t0 = time.perf_counter()
    pts, tris, nrm = surf.tessellate(x, args.level, return_normals=True)
    tick(f"tessellate_level{args.level}_with_normals_s", t0)
    save_mesh(to_trimesh(pts, tris, nrm), out / "limit.ply")
    pts_np, tris_np, nrm_np = pts.numpy(), tris.numpy(), nrm.numpy()

    # Exactness checks against ordinary subdivision and Loop's limit masks.
    checks: dict[str, Any] = {}
    grid = surf.tessellation(args.level)
    lim = surf.limit_points(x).numpy()
    checks["limit_mask_vs_evaluator_at_control_vertices"] = float(
        np.abs(lim - pts_np[grid.vertex_point]).max()
    )
    t0 = time.perf_counter()
    sv, sf = subdivide(verts, faces, levels=args.level)
    sub_lim = LoopSurface(sf).limit_points(torch.from_numpy(np.asarray(sv))).numpy()
    dist, idx = cKDTree(pts_np).query(sub_lim)
    checks[f"limit_mask_of_level{args.level}_subdivision_vs_tessellation"] = float(dist.max())
    checks[f"level{args.level}_matching_is_one_to_one"] = bool(
        len(np.unique(idx)) == len(pts_np) == len(sub_lim)
    )
    if args.check_level > 0:
        cv, cf = subdivide(verts, faces, levels=args.check_level)
        cv = np.asarray(cv)
        to_own = LoopSurface(cf).limit_points(torch.from_numpy(cv)).numpy()
        checks[f"level{args.check_level}_subdivision_to_own_limit_point_max"] = float(
            np.linalg.norm(cv - to_own, axis=1).max()
        )
        # Point-to-triangle distance to the limit mesh: includes the tessellation's own chord
        # error (the mesh is piecewise linear).  trimesh needs rtree for it (the "fit" extra).
        key = f"level{args.check_level}_subdivision_to_limit_mesh_max"
        try:
            d5 = trimesh.proximity.closest_point(to_trimesh(pts_np, tris_np), cv)[1]
            checks[key] = float(d5.max())
        except ImportError:
            checks[key] = None
    tick("subdivision_checks_s", t0)

    # Curvature at the centroids of a per-face grid (avoids the singular corners).
    uv_g, tri_g, cen_g = face_grid(args.level)
    nf = len(faces)
    k = len(uv_g)
    t0 = time.perf_counter()
    res2 = surf.evaluate(
        x,
        torch.from_numpy(np.repeat(np.arange(nf), len(cen_g))),
        torch.from_numpy(np.tile(cen_g, (nf, 1))),
        order=2,
    )
    mean_h = res2.mean_curvature.numpy()
    gauss_k = res2.gaussian_curvature.numpy()
    tick(f"evaluate_order2_{len(mean_h)}_points_s", t0)
    gres = surf.evaluate(
        x,
        torch.from_numpy(np.repeat(np.arange(nf), k)),
        torch.from_numpy(np.tile(uv_g, (nf, 1))),
        order=1,
    )
    assert gres.normal is not None
    g_pts, g_nrm = gres.position.numpy(), gres.normal.numpy()
    g_tris = (np.arange(nf)[:, None, None] * k + tri_g[None]).reshape(-1, 3)

    # Isoparameter lines.
    per_face, samples = 8, 4 * (1 << max(args.level - 2, 0)) + 1
    line_face, line_uv, edge_face, edge_uv = _isolines(nf, per_face, samples)
    t0 = time.perf_counter()
    line_pts, line_nrm = _evaluate_lines(surf, x, line_face, line_uv)
    edge_pts, edge_nrm = _evaluate_lines(surf, x, edge_face, edge_uv)
    tick(f"evaluate_isolines_{line_uv.shape[0] * line_uv.shape[1]}_points_s", t0)

    t0 = time.perf_counter()
    eig = eigenbasis_functions(5, 8, level=min(args.level, 4))
    tick("eigenbasis_s", t0)

    # Pictures.
    hist = {int(v): int(c) for v, c in sorted(Counter(valence.tolist()).items())}
    hist_txt = ", ".join(f"{c}×{v}" for v, c in hist.items())
    t0 = time.perf_counter()
    fig, (ax,) = plot.new_figure(size=(8.0, 8.0), dpi=125)
    plot.plot_limit_surface(pts_np, tris_np, ax=ax, normals=nrm_np, control=(verts, faces))
    fig.suptitle(
        f"Loop limit surface (exact, level-{args.level} tessellation) under its control mesh\n"
        f"{len(verts)} control vertices, valences {hist_txt}",
        fontsize=12,
    )
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.93)
    plot.save_figure(fig, out / "limit_over_control.png")

    fig, (ax,) = plot.new_figure(size=(8.0, 8.0), dpi=125)
    plot.plot_isolines(
        g_pts,
        g_tris,
        line_pts,
        face_coloring(faces)[line_face],
        ax=ax,
        line_normals=line_nrm,
        boundaries=edge_pts,
        boundary_normals=edge_nrm,
        normals=g_nrm,
    )
    fig.suptitle(
        f"Isoparameter lines u = i/{per_face + 1} and v = i/{per_face + 1} of every face,\n"
        "evaluated exactly on the limit surface (black: face boundaries)",
        fontsize=12,
    )
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.93)
    plot.save_figure(fig, out / "isolines.png")

    fig = plot.plot_curvature(
        g_pts,
        g_tris,
        mean_h,
        gauss_k,
        normals=g_nrm,
        title="Curvature of the limit surface from exact second derivatives "
        "(evaluate(order=2), triangle centroids)",
    )
    plot.save_figure(fig, out / "curvature.png")

    fig, axes = plot.new_figure(ncols=4, nrows=2, size=(13.0, 7.4), dpi=100)
    for i, axi in enumerate(axes):
        plot.plot_height_field(
            eig["points"][i],
            eig["triangles"],
            ax=axi,
            scale=0.45 * eig["radius"],
            normals=eig["normals"][i],
            outline=eig["outline"][i],
            outline_normals=eig["outline_normals"][i],
            title=f"eigenvector {i}:  λ = {eig['eigenvalues'][i]:.4f}"
            + ("\n(heights 0 on centre and 1-ring)" if eig["outer_only"][i] else ""),
        )
    fig.suptitle(
        "Eigenbasis functions of valence N = 5 (cf. Stam 1998, Fig. 6): limit surface over the "
        "1-ring whose control heights\nare the i-th right eigenvector of the 16×16 subdivision "
        "matrix of the 2-ring (from loopdiff.subdivide); xy = characteristic map",
        fontsize=11,
    )
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.88, wspace=0.0, hspace=0.08)
    plot.save_figure(fig, out / "eigenbasis.png")
    tick("pictures_s", t0)
    timings["total_s"] = round(time.perf_counter() - t_start, 3)

    summary = {
        "control_mesh": {
            "vertices": len(verts),
            "faces": nf,
            "valence_histogram": {str(v): c for v, c in hist.items()},
            "extraordinary_vertices": int(ev.sum()),
            "faces_with_2plus_extraordinary_vertices": int((ev_per_face >= 2).sum()),
            "faces_with_3_extraordinary_vertices": int((ev_per_face >= 3).sum()),
            "seed": args.seed,
        },
        "limit_mesh": {
            "level": args.level,
            "vertices": len(pts_np),
            "faces": len(tris_np),
            "watertight": bool(to_trimesh(pts_np, tris_np).is_watertight),
        },
        "checks": checks,
        "eigenbasis": {
            "valence": 5,
            "eigenvalues": [round(float(v), 10) for v in eig["all_eigenvalues"]],
            "ring_eigenvalues_match": eig["ring_match"],
        },
        "curvature": {
            "mean_range": [float(np.nanmin(mean_h)), float(np.nanmax(mean_h))],
            "gaussian_range": [float(np.nanmin(gauss_k)), float(np.nanmax(gauss_k))],
            "mean_p98_abs": plot.robust_limit(mean_h, 98.0),
            "gaussian_p98_abs": plot.robust_limit(gauss_k, 98.0),
        },
        "timings": timings,
        "timings_note": "wall-clock seconds on this machine; they vary with its load",
        "torch_threads": torch.get_num_threads(),
    }
    _write_json(out / "summary.json", summary)

    say(f"loopdiff demo: outputs in {out.resolve()}  ({timings['total_s']:.1f} s)")
    lines = {
        "control.obj": f"control mesh: {len(verts)} vertices, {nf} faces, valences {hist_txt}",
        "limit.ply": f"limit surface, level {args.level}: {len(pts_np)} points, "
        f"{len(tris_np)} triangles, exact normals",
        "summary.json": "counts, valence histogram, timings; checks: limit masks = evaluator "
        f"to {max(checks[k] for k in checks if k.startswith('limit_mask')):.1e}"
        + (
            f", level-{args.check_level} subdivision within "
            f"{checks[f'level{args.check_level}_subdivision_to_own_limit_point_max']:.1e} "
            "of its limit points"
            if args.check_level > 0
            else ""
        ),
        "limit_over_control.png": "shaded limit surface under the control mesh wireframe "
        "(hidden edges faint), control vertices coloured by valence",
        "isolines.png": f"u = const and v = const lines ({per_face} each per face) evaluated "
        "on the limit surface, coloured per face, face boundaries in black",
        "curvature.png": "limit surface coloured by mean (left) and Gaussian (right) curvature "
        "from exact second derivatives",
        "eigenbasis.png": "first 8 eigenbasis functions of valence 5 (eigenvectors of the local "
        "subdivision matrix) as height fields over the 1-ring",
    }
    for name, what in lines.items():
        say(f"  {name:24s} {what}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
