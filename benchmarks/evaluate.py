"""Evaluation benchmark: loopdiff against OpenSubdiv and against repeated subdivision.

Prints tables and writes ``benchmarks/results/evaluate.json`` (``evaluate-quick.json`` with
``--quick``, so a quick check keeps the full results).  Every timing is single-threaded
(``torch.set_num_threads(1)``, OpenSubdiv's serial evaluator) and each case runs in a fresh
subprocess so that its peak resident memory can be read from ``getrusage``.

Measured, per mesh (closed meshes of 1k to 100k faces, with extraordinary vertices):

1. ``evaluate(order=1)`` throughput at fresh uniformly random parameters (positions + first
   derivatives, no normals), float64 and float32; OpenSubdiv 3.5's ``PatchTable`` evaluation of
   the same points (positions + first derivatives, double) in the same run, where it builds.
2. The fixed-parameter map for 1M points: ``W = basis(face, uv)`` once, then forward + backward
   of ``W @ X`` — the inner loop of a fit with fixed foot points.
3. What users do today: ``L`` levels of Loop subdivision in torch (sparse matrices, as kaolin
   or a hand-rolled version would) and use the level-``L`` vertices as surface samples — timed
   forward + backward, with the distance of those samples from the exact limit surface at the
   same parameters (relative to the bounding-box diagonal).
4. Open and creased meshes: for every closed icosphere, an *open* variant (two caps of faces
   removed, so there are two boundary loops with boundary vertices of valence 2 to 6) and a
   *creased* variant (the same closed mesh with infinitely sharp creases along two crossing
   edge loops and one open edge chain ending in darts, plus four tagged corners), and real meshes
   from ``../shared/data/meshes`` where present: ``alligator`` and ``stanford-bunny`` (open),
   ``fandisk`` (closed, creases from ``tag_creases(v, f, 30)``).  The same cases as 1. and 2.
   plus the ``LoopSurface`` construction time, each reported as a ratio to the closed mesh of
   the same size measured in the same run (``× closed``: variant time / closed time, so 1.5
   means 1.5× slower): the icosphere itself for its variants, the untagged fandisk, and the
   open scans with every hole closed by a strip of triangles.  The throughput ratio comes from
   one more process that evaluates the variant and its closed mesh alternately, so that load
   changing between processes (a shared machine) does not bias it; the ratio of the separate
   processes' figures is stored too.

Usage: ``python benchmarks/evaluate.py [--quick] [--out PATH]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
from _cases import peak_rss_mb, run_case

from loopdiff.io import save_json

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "evaluate.json"
QUICK_RESULTS = HERE / "results" / "evaluate-quick.json"
DATA = HERE.parents[1] / "shared" / "data" / "meshes"


#: Largest slowdown the open and creased meshes may have against the closed mesh of their size.
SLOWDOWN_LIMIT = 1.5
#: Open real meshes (holes capped for the closed reference) and, in quick mode, which are used.
OPEN_SCANS = {"alligator": True, "stanford-bunny": False}


@dataclass
class Mesh:
    """A benchmark mesh: control points, faces and the sharp features ``LoopSurface`` gets."""

    v: np.ndarray
    f: np.ndarray
    creases: tuple[np.ndarray, np.ndarray] | None = None
    corners: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def features(self) -> dict:
        return {"creases": self.creases, "corners": self.corners}


def _sizes(quick: bool) -> list[int]:
    return [3, 4] if quick else [3, 4, 5, 6]


def _plan(quick: bool) -> list[tuple[str, str, str | None]]:
    """``(name, kind, closed reference)`` of every mesh, closed meshes first; only names, so the
    parent process builds nothing it does not print."""
    closed: list[tuple[str, str, str | None]] = []
    variants: list[tuple[str, str, str | None]] = []
    for sub in _sizes(quick):
        name = f"icosphere{sub}+flips"
        closed.append((name, "closed", None))
        variants += [(f"{name} open", "open", name), (f"{name} creased", "creased", name)]
    if (DATA / "spot.obj").exists() and not quick:
        closed.append(("spot", "closed", None))
    for scan, in_quick in OPEN_SCANS.items():
        if (DATA / f"{scan}.obj").exists() and (in_quick or not quick):
            closed.append((f"{scan} capped", "closed", None))
            variants.append((scan, "open", f"{scan} capped"))
    if (DATA / "fandisk.obj").exists():
        closed.append(("fandisk", "closed", None))
        variants.append(("fandisk creased", "creased", "fandisk"))
    return closed + variants


@cache
def _mesh(name: str) -> Mesh:
    """Build one mesh of :func:`_plan` by name (each case process builds only its own)."""
    import trimesh

    import loopdiff

    if name.startswith("icosphere"):
        base, _, variant = name.partition(" ")
        if variant == "open":
            return _open_variant(_mesh(base))
        if variant == "creased":
            return _creased_variant(_mesh(base))
        sub = int(base.removeprefix("icosphere").removesuffix("+flips"))
        ico = trimesh.creation.icosphere(subdivisions=sub)
        v, f = _flip_edges(np.asarray(ico.vertices), np.asarray(ico.faces), frac=0.05, seed=sub)
        return Mesh(v, f)
    if name == "spot":
        m = trimesh.load(DATA / "spot.obj", process=False, force="mesh")
        m.merge_vertices(merge_tex=True, merge_norm=True)
        return Mesh(np.asarray(m.vertices), np.asarray(m.faces))
    scan, _, variant = name.partition(" ")
    fixed = loopdiff.repair_mesh(*loopdiff.load_mesh(DATA / f"{scan}.obj"))
    v, f = np.asarray(fixed.vertices), np.asarray(fixed.faces)
    if variant == "capped":
        return Mesh(*_cap_holes(v, f))
    if variant == "creased":
        return Mesh(v, f, creases=loopdiff.creases.tag_creases(v, f, 30.0))
    return Mesh(v, f)


def _open_variant(closed: Mesh) -> Mesh:
    """Remove two caps of faces (centroid ``z > 0.9`` or ``x < −0.92``): two boundary loops
    along a jagged line, so boundary vertices of many valences.  Faces at a vertex where the
    boundary would touch itself are removed too (the mesh stays manifold)."""
    nv = len(closed.v)
    c = closed.v[closed.f].mean(axis=1)
    keep = (c[:, 2] <= 0.9) & (c[:, 0] >= -0.92)
    while True:
        f = closed.f[keep]
        a, b = f.ravel(), f[:, [1, 2, 0]].ravel()  # half-edges a -> b
        boundary = ~np.isin(b * nv + a, a * nv + b)  # no twin b -> a
        pinched = np.flatnonzero(np.bincount(a[boundary], minlength=nv) > 1)
        if pinched.size == 0:  # no vertex where two boundary half-edges start
            break
        keep &= ~np.isin(closed.f, pinched).any(axis=1)
    v, f = _compact(closed.v, closed.f[keep])
    return Mesh(v, f)


def _compact(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used, inverse = np.unique(f, return_inverse=True)
    return v[used], inverse.reshape(f.shape).astype(np.int64)


def _cap_holes(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Close every boundary loop by a zig-zag strip of triangles across it (no new vertices; a
    boundary vertex gains about two edges, so boundary valence 4 becomes the regular 6): the
    closed mesh of (nearly) the same size as an open scan.  A loop whose strip would repeat an
    edge of the mesh gets a fan around a new vertex at its centroid instead."""
    from loopdiff.topology import MeshTopology

    topo = MeshTopology.from_faces(f, len(v), allow_boundary=True)
    h = np.flatnonzero(topo.twin < 0)
    nxt = dict(zip(topo.origin(h).tolist(), topo.dest(h).tolist(), strict=True))
    edges = {tuple(e) for e in topo.edges.tolist()}
    v_out, caps = [v], []
    while nxt:
        start, ring = next(iter(nxt)), []
        x = start
        while True:  # the loop in boundary order: ring[k] -> ring[k + 1] is a boundary edge
            ring.append(x)
            x = nxt.pop(x)
            if x == start:
                break
        tris, lo, hi, left = [], 0, len(ring) - 1, True
        while hi - lo > 1:  # reversed orientation, so each cap face has a boundary edge's twin
            if left:
                tris.append((ring[lo + 1], ring[lo], ring[hi]))
                lo += 1
            else:
                tris.append((ring[hi], ring[hi - 1], ring[lo]))
                hi -= 1
            left = not left
        diag = [tuple(sorted((t[1], t[2]) if i % 2 else (t[2], t[0]))) for i, t in enumerate(tris)]
        inner = diag[:-1]  # the last one is the twin of a boundary edge
        if len(set(inner)) < len(inner) or edges.intersection(inner):
            c = sum(len(a) for a in v_out)
            v_out.append(v[ring].mean(axis=0, keepdims=True))
            tris = [(ring[(k + 1) % len(ring)], ring[k], c) for k in range(len(ring))]
        caps += tris
    faces = np.concatenate([f, np.asarray(caps, dtype=np.int64).reshape(-1, 3)])
    MeshTopology.from_faces(faces)  # closed and valid
    return np.concatenate(v_out), faces


def _creased_variant(closed: Mesh) -> Mesh:
    """Infinitely sharp creases on a closed unit sphere: two edge loops near great circles that
    cross twice (4 sharp edges there: corners), one open edge chain (darts at its ends) and four
    tagged corners (a crossing, a vertex on the chain, two smooth vertices)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    from loopdiff.topology import MeshTopology

    v, f = closed.v, closed.f
    topo = MeshTopology.from_faces(f)
    e = topo.edges
    length = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    graph = sp.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(len(v), len(v))).tocsr()

    def nearest(p) -> int:
        p = np.asarray(p, dtype=np.float64)
        return int(np.argmin(np.linalg.norm(v - p / np.linalg.norm(p), axis=1)))

    def path(a: int, b: int) -> list[tuple[int, int]]:
        _, pred = dijkstra(graph, directed=False, indices=a, return_predecessors=True)
        out, x = [], b
        while x != a:
            out.append((int(pred[x]), x))
            x = int(pred[x])
        return out[::-1]

    def loop(normal) -> list[tuple[int, int]]:
        n = np.asarray(normal, dtype=np.float64)
        n /= np.linalg.norm(n)
        s = np.cross(n, [0.3, 0.5, 0.8])
        s /= np.linalg.norm(s)
        t = np.cross(n, s)
        ang = np.linspace(0.0, 2 * np.pi, 9)[:-1]
        way = [nearest(np.cos(x) * s + np.sin(x) * t) for x in ang]
        return [edge for i in range(len(way)) for edge in path(way[i], way[(i + 1) % 8])]

    chain = path(nearest([0.5, 0.5, 0.7]), nearest([0.6, -0.7, 0.4]))
    pairs = np.array(loop([0.0, 0.05, 1.0]) + loop([1.0, 0.2, 0.0]) + chain, dtype=np.int64)
    pairs = np.unique(np.sort(pairs, axis=1), axis=0)
    sharp_count = np.bincount(pairs.ravel(), minlength=len(v))
    crossing = np.flatnonzero(sharp_count >= 3)
    corners = [chain[len(chain) // 2][0], nearest([-0.6, -0.6, -0.5]), nearest([-0.5, 0.7, -0.5])]
    corners = np.unique(np.r_[crossing[:1], corners]).astype(np.int64)
    creases = (pairs, np.full(len(pairs), np.inf))
    return Mesh(v, f, creases=creases, corners=(corners, np.full(len(corners), np.inf)))


def _flip_edges(v: np.ndarray, f: np.ndarray, frac: float, seed: int):
    """Random edge flips, each touching vertices no other flip touches (so the flips are
    independent and the mesh stays valid): a realistic mix of valences on a closed mesh."""
    import loopdiff

    f = f.copy()
    rng = np.random.default_rng(seed)
    topo = loopdiff.MeshTopology.from_faces(f)
    touched = np.zeros(len(v), dtype=bool)
    done = 0
    for h in rng.permutation(3 * len(f)):
        if done >= frac * len(f):
            break
        t = int(topo.twin[h])
        fa, fb = h // 3, t // 3
        a, b = f[fa, h % 3], f[fa, (h % 3 + 1) % 3]
        c, d = f[fa, (h % 3 + 2) % 3], f[fb, (t % 3 + 2) % 3]
        quad = [a, b, c, d]
        if touched[quad].any() or min(topo.valence[a], topo.valence[b]) <= 4:
            continue
        if d in topo.one_ring(c):
            continue
        f[fa], f[fb] = (c, a, d), (d, b, c)
        touched[quad] = True
        done += 1
    loopdiff.MeshTopology.from_faces(f)  # still valid
    return v, f


def _random_params(nf: int, count: int, seed: int):
    rng = np.random.default_rng(seed)
    face = rng.integers(nf, size=count)
    uv = rng.dirichlet([1.0, 1.0, 1.0], size=count)[:, 1:]
    return face, uv


def case_throughput(mesh: Mesh, points: int, dtype: str) -> dict:
    import torch

    import loopdiff

    torch.set_num_threads(1)
    dt = {"float64": torch.float64, "float32": torch.float32}[dtype]
    v, f = mesh.v, mesh.f
    t0 = time.perf_counter()
    surf = loopdiff.LoopSurface(f, len(v), **mesh.features)
    construct = time.perf_counter() - t0
    x = torch.from_numpy(v).to(dt)
    face, uv = _random_params(len(f), points, 0)
    face_t, uv_t = torch.from_numpy(face), torch.from_numpy(uv).to(dt)
    t0 = time.perf_counter()
    surf.evaluate(x, face_t[:1000], uv_t[:1000], order=1, normal=False)  # tables, warm-up
    first_call = time.perf_counter() - t0
    times = []
    for rep in range(3):
        face, uv = _random_params(len(f), points, rep + 1)  # fresh parameters every call
        face_t, uv_t = torch.from_numpy(face), torch.from_numpy(uv).to(dt)
        t0 = time.perf_counter()
        surf.evaluate(x, face_t, uv_t, order=1, normal=False)
        times.append(time.perf_counter() - t0)
    best = min(times)
    topo, tags = surf.topology, surf.tags
    boundary_edges = np.zeros(topo.num_edges, dtype=bool)
    boundary_edges[topo.halfedge_edge[topo.twin < 0]] = True
    return {
        "seconds": best,
        "points_per_second": points / best,
        "construct_seconds": construct,
        "first_call_seconds": first_call,
        "peak_rss_mb": peak_rss_mb(),
        "stats": {
            "faces": len(f),
            "vertices": len(v),
            "faces_with_extraordinary": int(surf.extraordinary[f].any(1).sum()),
            "boundary_vertices": int(topo.boundary_vertex.sum()),
            "boundary_valences": np.bincount(topo.valence[topo.boundary_vertex]).tolist(),
            "sharp_interior_edges": int(((tags.edge > 0) & ~boundary_edges).sum()),
            "sharp_vertices": int((tags.vertex > 0).sum()),
            "refined_faces": int(np.asarray(surf.layout.face_refined).sum()),
        },
    }


def case_paired(mesh: Mesh, closed: Mesh, points: int, repeats: int) -> dict:
    """Variant against its closed mesh in one process, evaluations alternating (variant, closed,
    variant, ...; fresh parameters each call, best of ``repeats`` each): a slowdown ratio that
    load drifting between separate processes does not bias."""
    import torch

    import loopdiff

    torch.set_num_threads(1)
    surfs = [loopdiff.LoopSurface(m.f, len(m.v), **m.features) for m in (mesh, closed)]
    out = {}
    for dtype, dt in (("float64", torch.float64), ("float32", torch.float32)):
        xs = [torch.from_numpy(m.v).to(dt) for m in (mesh, closed)]
        best = [float("inf"), float("inf")]
        for rep in range(repeats + 1):  # call 0 builds the tables (warm-up, not timed)
            for i, (m, surf, x) in enumerate(zip((mesh, closed), surfs, xs, strict=True)):
                face, uv = _random_params(len(m.f), 1000 if rep == 0 else points, rep)
                face_t, uv_t = torch.from_numpy(face), torch.from_numpy(uv).to(dt)
                t0 = time.perf_counter()
                surf.evaluate(x, face_t, uv_t, order=1, normal=False)
                if rep:
                    best[i] = min(best[i], time.perf_counter() - t0)
        out[dtype] = {"seconds": best[0], "closed_seconds": best[1], "ratio": best[0] / best[1]}
    return out


def case_fixed_map(mesh: Mesh, points: int) -> dict:
    import torch

    import loopdiff

    torch.set_num_threads(1)
    v, f = mesh.v, mesh.f
    surf = loopdiff.LoopSurface(f, len(v), **mesh.features)
    face, uv = _random_params(len(f), points, 0)
    t0 = time.perf_counter()
    w = surf.basis_map(torch.from_numpy(face), torch.from_numpy(uv))
    build = time.perf_counter() - t0
    return {
        "build_seconds": build,
        "forward_backward_seconds": _forward_backward(w, torch.from_numpy(v)),
        "nnz_per_point": w.matrix.nnz / points,
        "peak_rss_mb": peak_rss_mb(),
    }


def _forward_backward(matrix, x0) -> float:
    """Best of 4 timings of ``y = M @ x`` plus the backward of ``<y, g>`` (the first call also
    converts ``M`` and ``Mᵀ`` to torch CSR)."""
    import torch

    x = x0.clone().requires_grad_()
    g = torch.randn(matrix.shape[0], 3, dtype=torch.float64)
    times = []
    for _ in range(4):
        t0 = time.perf_counter()
        ((matrix @ x) * g).sum().backward()
        times.append(time.perf_counter() - t0)
        x.grad = None
    return min(times)


def case_subdivision(v, f, max_level: int) -> list[dict]:
    """Repeated subdivision in torch: time (forward + backward) and distance to the limit."""
    import scipy.sparse as sp
    import torch

    import loopdiff
    from loopdiff.refine import refine
    from loopdiff.topology import MeshTopology

    torch.set_num_threads(1)
    surf = loopdiff.LoopSurface(f)
    x0 = torch.from_numpy(v)
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    rows = []
    topo = MeshTopology.from_faces(f)
    total = sp.identity(len(v), format="csr")
    for level in range(1, max_level + 1):
        ref = refine(topo)
        total = (ref.matrix @ total).tocsr()
        topo = MeshTopology.from_faces(ref.faces, ref.num_vertices)
        # The same fast sparse product (W and Wᵀ in CSR) as loopdiff's own fixed map, so the
        # comparison is of the methods, not of torch's sparse backward.
        seconds = _forward_backward(loopdiff.SparseMatrix(total), x0)
        # Accuracy: subdivided vertices vs. the exact limit at the same parameters.
        grid = loopdiff.LoopSurface(f).tessellation(level)
        exact = surf(x0, torch.from_numpy(grid.face), torch.from_numpy(grid.uv)).numpy()
        approx = (total @ v)[_grid_to_subdivided(f, level, grid)]
        err = np.linalg.norm(approx - exact, axis=1)
        rows.append(
            {
                "level": level,
                "points": int(total.shape[0]),
                "forward_backward_seconds": seconds,
                "max_error_over_diag": float(err.max() / diag),
                "rms_error_over_diag": float(np.sqrt((err**2).mean()) / diag),
            }
        )
    return rows


def _grid_to_subdivided(f: np.ndarray, level: int, grid) -> np.ndarray:
    """Vertex of the level-``level`` subdivided mesh at each tessellation sample."""
    sys.path.insert(0, str(HERE.parent / "tests"))
    from oracles import locate_dyadic  # the same dyadic bookkeeping the tests use

    from loopdiff import subdivide

    _, ff = subdivide(np.zeros((f.max() + 1, 3)), f, levels=level)
    den = 1 << level
    ij = np.rint(grid.uv * den).astype(int)
    out = np.empty(len(grid.face), dtype=np.int64)
    for p, (fc, (i, j)) in enumerate(zip(grid.face, ij, strict=True)):
        sub, corner = locate_dyadic(int(fc), int(i), int(j), level)
        out[p] = ff[sub, corner]
    return out


def case_opensubdiv(mesh: Mesh, points: int) -> dict | None:
    sys.path.insert(0, str(HERE / "opensubdiv"))
    import oracle

    if not oracle.available():
        return None
    face, uv = _random_params(len(mesh.f), points, 1)
    res = oracle.time_evaluation(mesh.v, mesh.f, face, uv, repeats=3, **mesh.features)
    sec = res["seconds_per_call"]
    return {
        "seconds": sec,
        "points_per_second": points / sec,
        "setup_seconds": res["setup_seconds"],
    }


def _run_case(name: str, kind: str, args: dict) -> object:
    """Run one case in a fresh interpreter (clean peak memory; :func:`_cases.run_case`)."""
    return run_case(__file__, "--case", {"mesh": name, "kind": kind, **args}, f"{kind} on {name}")


def _child(spec: dict) -> None:
    mesh = _mesh(spec["mesh"])
    kind = spec["kind"]
    if kind == "throughput":
        res: object = case_throughput(mesh, spec["points"], spec["dtype"])
    elif kind == "fixed":
        res = case_fixed_map(mesh, spec["points"])
    elif kind == "subdivision":
        res = case_subdivision(mesh.v, mesh.f, spec["levels"])
    elif kind == "paired":
        res = case_paired(mesh, _mesh(spec["reference"]), spec["points"], spec["repeats"])
    else:
        res = case_opensubdiv(mesh, spec["points"])
    print(json.dumps(res))


def _measure(name: str, points: int) -> dict:
    """Every per-mesh case, each in its own process."""
    r64 = _run_case(name, "throughput", {"points": points, "dtype": "float64"})
    r32 = _run_case(name, "throughput", {"points": points, "dtype": "float32"})
    osd = _run_case(name, "opensubdiv", {"points": points})
    fixed = _run_case(name, "fixed", {"points": points})
    stats = r64.pop("stats")
    r32.pop("stats")
    return {
        **stats,
        # Both throughput processes build the surface cold; the faster build is the figure.
        "construct_seconds": min(r64["construct_seconds"], r32["construct_seconds"]),
        "throughput_float64": r64,
        "throughput_float32": r32,
        "opensubdiv": osd,
        "fixed_map": fixed,
    }


def _ratios(entry: dict, ref: dict) -> dict:
    """Variant time / closed time (> 1: the variant is slower).  ``throughput_*`` come from the
    paired case (one process, alternating); ``*_separate`` from the separate processes."""
    return {
        "throughput_float64": entry["paired"]["float64"]["ratio"],
        "throughput_float32": entry["paired"]["float32"]["ratio"],
        "throughput_float64_separate": ref["throughput_float64"]["points_per_second"]
        / entry["throughput_float64"]["points_per_second"],
        "throughput_float32_separate": ref["throughput_float32"]["points_per_second"]
        / entry["throughput_float32"]["points_per_second"],
        "construct": entry["construct_seconds"] / ref["construct_seconds"],
        "fixed_map_build": entry["fixed_map"]["build_seconds"] / ref["fixed_map"]["build_seconds"],
        "fixed_map_forward_backward": entry["fixed_map"]["forward_backward_seconds"]
        / ref["fixed_map"]["forward_backward_seconds"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small meshes and point counts")
    ap.add_argument(
        "--out",
        type=Path,
        help=f"JSON results (default {RESULTS.relative_to(HERE.parent)}; with --quick "
        f"{QUICK_RESULTS.relative_to(HERE.parent)}, so a quick run keeps the full results)",
    )
    ap.add_argument("--case", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        _child(json.loads(args.case))
        return
    quick = args.quick
    out_path = args.out or (QUICK_RESULTS if quick else RESULTS)
    points = 100_000 if quick else 1_000_000
    plan = _plan(quick)
    report: dict = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "threads": 1,
        },
        "points": points,
        "meshes": {},
        "variants": {},
        "slowdown_limit": SLOWDOWN_LIMIT,
    }
    print(f"loopdiff evaluation benchmark — {points:,} random points per call, one thread\n")
    print(
        f"{'mesh':22s} {'faces':>7s} {'EV faces':>8s} | {'f64 Mpt/s':>9s} {'f32 Mpt/s':>9s}"
        f" {'OSD Mpt/s':>9s} {'OSD/f64':>7s} | {'W@X fwd+bwd s':>13s} {'peak MB':>8s}"
        f" {'init s':>7s}"
    )
    for name, kind, _ in plan:
        if kind != "closed":
            continue
        entry = _measure(name, points)
        r64, r32, osd, fixed = (
            entry[k]
            for k in ("throughput_float64", "throughput_float32", "opensubdiv", "fixed_map")
        )
        ratio = (osd["points_per_second"] / r64["points_per_second"]) if osd else float("nan")
        osd_s = f"{osd['points_per_second'] / 1e6:9.2f}" if osd else f"{'n/a':>9s}"
        print(
            f"{name:22s} {entry['faces']:7d} {entry['faces_with_extraordinary']:8d} | "
            f"{r64['points_per_second'] / 1e6:9.2f} "
            f"{r32['points_per_second'] / 1e6:9.2f} {osd_s} {ratio:7.2f} | "
            f"{fixed['forward_backward_seconds']:13.3f} {r64['peak_rss_mb']:8.0f}"
            f" {entry['construct_seconds']:7.2f}",
            flush=True,
        )
        report["meshes"][name] = {"kind": kind, **entry}

    print(
        f"\nOpen and creased meshes; × closed = time / time on the closed mesh of the same size "
        f"in this run (limit {SLOWDOWN_LIMIT}×, ! above it).\nThroughput: Mpt/s from the "
        f"variant's own processes; × closed from one process evaluating variant and closed mesh "
        f"alternately (best of 5 each)."
    )
    print(
        f"{'mesh':24s} {'closed':20s} {'faces':>7s} {'bnd V':>5s} {'sharp E':>7s} "
        f"{'crn':>3s} {'refined':>7s} | {'f64 Mpt/s':>9s} {'× closed':>8s} {'f32 Mpt/s':>9s} "
        f"{'× closed':>8s} {'OSD Mpt/s':>9s} | {'init s':>7s} {'× closed':>8s} | "
        f"{'W@X fwd+bwd s':>13s} {'× closed':>8s} {'W build s':>9s} {'× closed':>8s}"
    )

    def mark(x: float) -> str:
        return f"{x:7.2f}{'!' if x > SLOWDOWN_LIMIT else ' '}"

    for name, kind, ref_name in plan:
        if kind == "closed":
            continue
        assert ref_name is not None
        entry = _measure(name, points)
        entry["paired"] = _run_case(
            name, "paired", {"reference": ref_name, "points": points, "repeats": 5}
        )
        ratios = _ratios(entry, report["meshes"][ref_name])
        r64, r32, osd, fixed = (
            entry[k]
            for k in ("throughput_float64", "throughput_float32", "opensubdiv", "fixed_map")
        )
        osd_s = f"{osd['points_per_second'] / 1e6:9.2f}" if osd else f"{'n/a':>9s}"
        print(
            f"{name:24s} {ref_name:20s} {entry['faces']:7d} {entry['boundary_vertices']:5d} "
            f"{entry['sharp_interior_edges']:7d} {entry['sharp_vertices']:3d} "
            f"{entry['refined_faces']:7d} | "
            f"{r64['points_per_second'] / 1e6:9.2f} {mark(ratios['throughput_float64'])} "
            f"{r32['points_per_second'] / 1e6:9.2f} {mark(ratios['throughput_float32'])} "
            f"{osd_s} | {entry['construct_seconds']:7.2f} {mark(ratios['construct'])} | "
            f"{fixed['forward_backward_seconds']:13.3f} "
            f"{mark(ratios['fixed_map_forward_backward'])} "
            f"{fixed['build_seconds']:9.2f} {mark(ratios['fixed_map_build'])}",
            flush=True,
        )
        report["variants"][name] = {
            "kind": kind,
            "closed_reference": ref_name,
            **entry,
            "ratio_to_closed": ratios,
        }

    name = plan[0][0]
    levels = 3 if quick else 4
    sub = _run_case(name, "subdivision", {"levels": levels})
    f = _mesh(name).f
    print(
        f"\nRepeated subdivision in torch on {name} ({len(f)} faces): the samples are the "
        f"level-L vertices, not on the limit surface"
    )
    print(
        f"{'level':>5s} {'points':>9s} {'fwd+bwd s':>10s} {'max err/diag':>13s} "
        f"{'rms err/diag':>13s}"
    )
    for row in sub:
        print(
            f"{row['level']:5d} {row['points']:9d} {row['forward_backward_seconds']:10.4f} "
            f"{row['max_error_over_diag']:13.2e} {row['rms_error_over_diag']:13.2e}"
        )
    report["subdivision_baseline"] = {"mesh": name, "levels": sub}
    save_json(report, out_path)  # atomic; makes the folder
    print(f"\nwrote {out_path}")


if __name__ == "__main__":
    main()
