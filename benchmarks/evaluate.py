"""Evaluation benchmark: loopdiff against OpenSubdiv and against repeated subdivision.

Prints tables and writes ``benchmarks/results/evaluate.json``.  Every timing is single-threaded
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

Usage: ``python benchmarks/evaluate.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "evaluate.json"
DATA = HERE.parents[1] / "shared" / "data" / "meshes"


def _meshes(quick: bool) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    import trimesh

    out = {}
    sizes = [3, 4] if quick else [3, 4, 5, 6]
    for sub in sizes:
        ico = trimesh.creation.icosphere(subdivisions=sub)
        v, f = _flip_edges(np.asarray(ico.vertices), np.asarray(ico.faces), frac=0.05, seed=sub)
        out[f"icosphere{sub}+flips"] = (v, f)
    spot = DATA / "spot.obj"
    if spot.exists() and not quick:
        m = trimesh.load(spot, process=False, force="mesh")
        m.merge_vertices(merge_tex=True, merge_norm=True)
        out["spot"] = (np.asarray(m.vertices), np.asarray(m.faces))
    return out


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


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _random_params(nf: int, count: int, seed: int):
    rng = np.random.default_rng(seed)
    face = rng.integers(nf, size=count)
    uv = rng.dirichlet([1.0, 1.0, 1.0], size=count)[:, 1:]
    return face, uv


def case_throughput(v, f, points: int, dtype: str) -> dict:
    import torch

    import loopdiff

    torch.set_num_threads(1)
    dt = {"float64": torch.float64, "float32": torch.float32}[dtype]
    surf = loopdiff.LoopSurface(f)
    x = torch.from_numpy(v).to(dt)
    face, uv = _random_params(len(f), points, 0)
    face_t, uv_t = torch.from_numpy(face), torch.from_numpy(uv).to(dt)
    surf.evaluate(x, face_t[:1000], uv_t[:1000], order=1, normal=False)  # tables, warm-up
    times = []
    for rep in range(3):
        face, uv = _random_params(len(f), points, rep + 1)  # fresh parameters every call
        face_t, uv_t = torch.from_numpy(face), torch.from_numpy(uv).to(dt)
        t0 = time.perf_counter()
        surf.evaluate(x, face_t, uv_t, order=1, normal=False)
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {"seconds": best, "points_per_second": points / best, "peak_rss_mb": _peak_mb()}


def case_fixed_map(v, f, points: int) -> dict:
    import torch

    import loopdiff

    torch.set_num_threads(1)
    surf = loopdiff.LoopSurface(f)
    face, uv = _random_params(len(f), points, 0)
    t0 = time.perf_counter()
    w = surf.basis_map(torch.from_numpy(face), torch.from_numpy(uv))
    build = time.perf_counter() - t0
    return {
        "build_seconds": build,
        "forward_backward_seconds": _forward_backward(w, torch.from_numpy(v)),
        "nnz_per_point": w.matrix.nnz / points,
        "peak_rss_mb": _peak_mb(),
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


def case_opensubdiv(v, f, points: int) -> dict | None:
    sys.path.insert(0, str(HERE / "opensubdiv"))
    import oracle

    if not oracle.available():
        return None
    face, uv = _random_params(len(f), points, 1)
    res = oracle.time_evaluation(v, f, face, uv, repeats=3)
    sec = res["seconds_per_call"]
    return {
        "seconds": sec,
        "points_per_second": points / sec,
        "setup_seconds": res["setup_seconds"],
    }


def _run_case(name: str, kind: str, args: dict) -> object:
    """Run one case in a fresh interpreter (clean peak memory)."""
    cmd = [sys.executable, __file__, "--case", json.dumps({"mesh": name, "kind": kind, **args})]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env={**os.environ})
    return json.loads(out.stdout.strip().splitlines()[-1])


def _child(spec: dict, quick: bool) -> None:
    v, f = _meshes(quick)[spec["mesh"]]
    kind = spec["kind"]
    if kind == "throughput":
        res: object = case_throughput(v, f, spec["points"], spec["dtype"])
    elif kind == "fixed":
        res = case_fixed_map(v, f, spec["points"])
    elif kind == "subdivision":
        res = case_subdivision(v, f, spec["levels"])
    else:
        res = case_opensubdiv(v, f, spec["points"])
    print(json.dumps(res))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small meshes and point counts")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        spec = json.loads(args.case)
        _child(spec, spec.get("quick", False))
        return
    quick = args.quick
    points = 100_000 if quick else 1_000_000
    meshes = _meshes(quick)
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
    }
    print(f"loopdiff evaluation benchmark — {points:,} random points per call, one thread\n")
    print(
        f"{'mesh':22s} {'faces':>7s} {'EV faces':>8s} | {'f64 Mpt/s':>9s} {'f32 Mpt/s':>9s}"
        f" {'OSD Mpt/s':>9s} {'OSD/f64':>7s} | {'W@X fwd+bwd s':>13s} {'peak MB':>8s}"
    )
    for name, (v, f) in meshes.items():
        import loopdiff

        surf = loopdiff.LoopSurface(f)
        ev_faces = int(surf.extraordinary[f].any(1).sum())
        common = {"quick": quick}
        r64 = _run_case(name, "throughput", {"points": points, "dtype": "float64", **common})
        r32 = _run_case(name, "throughput", {"points": points, "dtype": "float32", **common})
        osd = _run_case(name, "opensubdiv", {"points": points, **common})
        fixed = _run_case(name, "fixed", {"points": points, **common})
        entry = {
            "faces": len(f),
            "vertices": len(v),
            "faces_with_extraordinary": ev_faces,
            "throughput_float64": r64,
            "throughput_float32": r32,
            "opensubdiv": osd,
            "fixed_map": fixed,
        }
        ratio = (osd["points_per_second"] / r64["points_per_second"]) if osd else float("nan")
        osd_s = f"{osd['points_per_second'] / 1e6:9.2f}" if osd else f"{'n/a':>9s}"
        print(
            f"{name:22s} {len(f):7d} {ev_faces:8d} | {r64['points_per_second'] / 1e6:9.2f} "
            f"{r32['points_per_second'] / 1e6:9.2f} {osd_s} {ratio:7.2f} | "
            f"{fixed['forward_backward_seconds']:13.3f} {r64['peak_rss_mb']:8.0f}"
        )
        report["meshes"][name] = entry

    name = next(iter(meshes))
    levels = 3 if quick else 4
    sub = _run_case(name, "subdivision", {"levels": levels, "quick": quick})
    v, f = meshes[name]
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
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    tmp = RESULTS.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(report, indent=2))
    os.replace(tmp, RESULTS)
    print(f"\nwrote {RESULTS}")


if __name__ == "__main__":
    main()
