"""Small calls on layouts with many patch groups: merged evaluation against group by group.

Prints a table and writes ``benchmarks/results/small_calls.json``.  A fit's foot points evaluate
its limit surface at a few tens of thousands of points per call, hundreds of times; on open and
creased meshes every distinct feature neighbourhood is a patch group of its own, and group by
group each costs a fixed ~1 ms per call.  ``loopdiff.merged_eval`` evaluates all groups' table
products at once in calls of fewer than ``MERGE_POINTS_PER_GROUP`` points per group (the
default dispatch).  Here both paths are forced, in one process, alternating (best of 5, fresh
uniformly random parameters per call, ``evaluate(order=1)`` with normals, one thread), on:

* fandisk (12,946 faces) with ``tag_creases(v, f, 30)``;
* fandisk's 500-face initial mesh from 100k surface samples with 40° creases (what
  ``fit_points(creases=40)`` evaluates);
* the bun000 range scan's 2,000-face open initial mesh (what ``fit_points`` evaluates on it);
* the alligator (open, 5,981 faces).

Needs ``../shared/data``; without it the script says so and writes nothing.

Usage: ``python benchmarks/small_calls.py [--quick]`` (``--quick``: two cases, fewer sizes).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from _cases import machine, main_or_child, run_case, save_report

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[1] / "shared" / "data"
REPEATS = 5


def _case_mesh(name: str):
    """``(vertices, faces, LoopSurface keywords)`` of a named case."""
    import trimesh

    import fitting
    from fitting.init import initial_mesh
    from loopdiff import tag_creases

    if name == "bun000 open 2000":
        pts = fitting.load_points(DATA / "bunny-scans" / "bun000.ply")
        v, f = initial_mesh(pts, faces=2000)
        return v, f, {}
    mesh_name = name.split()[0]
    mesh = trimesh.load(DATA / "meshes" / f"{mesh_name}.obj", process=False, force="mesh")
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)
    if name == "fandisk 500 creased 40":
        pts = np.asarray(trimesh.sample.sample_surface(mesh, 100_000, seed=0)[0])
        v, f = initial_mesh(pts.astype(np.float64), faces=500)
        return v, f, {"creases": tag_creases(v, f, 40.0)}
    if name == "fandisk creased 30":
        return v, f, {"creases": tag_creases(v, f, 30.0)}
    return v, f, {}


def case(spec: dict) -> dict:
    import torch

    import loopdiff
    import loopdiff.module as module

    torch.set_num_threads(1)
    v, f, kw = _case_mesh(spec["name"])
    surf = loopdiff.LoopSurface(f, len(v), **kw)
    x = torch.from_numpy(v)
    groups = len(surf.layout.valences)
    rng = np.random.default_rng(0)
    rows = []
    default_limit = module.MERGE_POINTS_PER_GROUP
    for points in spec["points"]:
        best = {"merged": float("inf"), "group_by_group": float("inf")}
        for rep in range(REPEATS + 1):  # call 0 builds the tables (not timed)
            for path, limit in (("merged", 10**12), ("group_by_group", 0)):
                face = torch.from_numpy(rng.integers(len(f), size=points))
                uv = torch.from_numpy(rng.dirichlet([1, 1, 1], points)[:, 1:])
                module.MERGE_POINTS_PER_GROUP = limit
                t0 = time.perf_counter()
                surf.evaluate(x, face, uv, order=1)
                if rep:
                    best[path] = min(best[path], time.perf_counter() - t0)
        module.MERGE_POINTS_PER_GROUP = default_limit
        merged = surf._tables_for(torch.float64, torch.device("cpu")).merged is not None
        rows.append(
            {
                "points": points,
                "points_per_group": points / groups,
                "merged_seconds": best["merged"],
                "group_by_group_seconds": best["group_by_group"],
                "speedup": best["group_by_group"] / best["merged"],
                "default": "merged"
                if merged and points < default_limit * groups
                else "group_by_group",
            }
        )
    return {"faces": len(f), "groups": groups, "rows": rows}


def main() -> None:
    args = main_or_child(__doc__.splitlines()[0], "two cases, fewer sizes", lambda spec: case(spec))
    if args is None:
        return
    if not DATA.exists():
        print(f"{DATA} is absent: these cases need its meshes and scans; nothing written")
        return
    names = ["fandisk creased 30", "fandisk 500 creased 40", "bun000 open 2000", "alligator open"]
    sizes = [10_000, 30_000, 100_000, 300_000]
    if args.quick:
        names, sizes = names[:2], [10_000, 30_000]
    report: dict = {"machine": machine(), "threads": 1, "repeats": REPEATS, "cases": {}}
    print(
        f"{'case':24s} {'faces':>6s} {'groups':>6s} {'points':>8s} {'pts/group':>9s} "
        f"{'merged s':>9s} {'by group s':>10s} {'speedup':>7s} {'default':>14s}"
    )
    for name in names:
        r = run_case(__file__, "--child", {"name": name, "points": sizes}, name)
        report["cases"][name] = r
        for row in r["rows"]:
            print(
                f"{name:24s} {r['faces']:6d} {r['groups']:6d} {row['points']:8d} "
                f"{row['points_per_group']:9.0f} {row['merged_seconds']:9.4f} "
                f"{row['group_by_group_seconds']:10.4f} {row['speedup']:7.2f} "
                f"{row['default']:>14s}",
                flush=True,
            )
    out = save_report(report, __file__, args.quick)
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
