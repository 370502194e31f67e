"""Fitting benchmark: ``fitting.fit_points`` on the merged Stanford bunny scan.

Prints tables and writes ``benchmarks/results/fit_points.json`` and a time-to-accuracy plot
``benchmarks/results/fit_points_time_to_accuracy.png``.  Each case runs in a fresh subprocess
(so its peak resident memory can be read from ``getrusage`` and no JIT cache carries over).

1. **Protocol** (the issue's acceptance run): 362,272 points, a 2,000-face control mesh built from
   the points, ``fit_points`` with its defaults; wall time of initial mesh + fit + final metrics,
   RMS point-to-limit-surface distance on all points and on every 10th point (the protocol of
   ``shared/data/README.md``), relative to the 0.2502 m diagonal of ``stanford-bunny.obj``.
2. **Methods**: the protocol's initial mesh (built once, outside the timings) fitted with ``lm``
   (optimistix Gauss–Newton), ``adam`` and ``lbfgs``; RMS against wall time per control mesh,
   and the time each reaches Adam's final RMS — the ratio is the issue's "≥ 5× sooner".  Each
   control mesh is measured twice: on the protocol's points (every 10th of the scan, measured
   after the fit, outside the timing, from tessellation seeds as the final metrics are) and on
   the fit subset (the fit's own history).  The fit
   subset's RMS keeps falling after the surface stopped getting closer to the scan (the surface
   bends towards the subset's points), so the protocol's points are the measure of the ratio.
   The first Gauss–Newton run compiles its solve (an empty compilation cache of its own, as the
   first fit of that size on a machine); four more Adam / Gauss–Newton pairs (two with
   ``--quick``), alternating which runs first, load the solve the protocol's 2,000-face fit
   compiled (as every later fit of that size does) and show how much the ratio moves with
   this VM's speed, which drifts by up to ~30 % within minutes: their median is the
   steady-state ratio.
3. **Face counts**: 1,000 / 2,000 / 5,000-face control meshes against quadric decimations
   (trimesh + fast-simplification) of Stanford's 69k-face reconstruction with the same face
   counts, scored on the same points (exact point-to-triangle distances).  Each decimation is
   made twice (``_cases.quadric_decimations``): in metres, as the issue's figures were, and at
   a well-conditioned scale, where fast-simplification's absolute error thresholds order its
   collapses (a stronger baseline).
4. **Coarse to fine**: ``fit_points(coarse_to_fine=1)`` (a 500-face mesh fitted, subdivided to
   2,000 faces, refitted) against the direct 2,000-face protocol run.
5. **Foot points** of a million points (the scan, three jittered copies) on a 2,000-face limit
   surface: cold (tessellation seeds) and warm (previous foot points of a slightly moved
   surface), chunked.

Without ``shared/data`` the same runs use a synthetic scan (``fitting.synthetic``) instead.

Usage: ``python benchmarks/fit_points.py [--quick]`` (``--quick``: fewer points, shorter runs).
"""

from __future__ import annotations

import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from _cases import (
    RESULTS,
    machine,
    main_or_child,
    peak_rss_mb,
    quadric_decimations,
    run_case,
    save_report,
)

from fitting.lm import CACHE_ENV

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[1] / "shared" / "data"
CONF = DATA / "bunny-scans" / "bun.conf"
REFERENCE = DATA / "meshes" / "stanford-bunny.obj"


# ------------------------------------------------------------------------------------ data
def _scan(quick: bool) -> tuple[np.ndarray, float, str]:
    """``(points, reference diagonal, name)``."""
    if CONF.exists():
        import trimesh

        from fitting import load_scan

        pts = load_scan(conf=CONF)
        diag = 0.2502
        if REFERENCE.exists():
            ref = trimesh.load(REFERENCE, process=False)
            diag = float(np.linalg.norm(ref.bounds[1] - ref.bounds[0]))
        if quick:
            pts = pts[:: max(1, len(pts) // 60_000)]
        return pts, diag, "stanford bunny scan"
    from fitting.synthetic import synthetic_scan

    scan = synthetic_scan(40_000 if quick else 300_000, seed=1)
    return scan.points, scan.diagonal, "synthetic torus scan"


def _cpu_seconds() -> float:
    """User + system CPU time of this process (all threads): a load-independent cost."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _rms(distance: np.ndarray, diag: float) -> dict[str, float]:
    return {
        "rms_all": float(np.sqrt(np.mean(distance**2)) / diag),
        "rms_every_10th": float(np.sqrt(np.mean(distance[::10] ** 2)) / diag),
    }


def _curve(res, diag: float) -> list[dict[str, float]]:
    """``(seconds, rms, iteration)`` per control mesh of a fit, RMS against the reference
    diagonal (the history's is relative to the data's own bounding box)."""
    data_diag = float(res.metrics["diagonal"])
    return [
        {"seconds": h["seconds"], "rms": h["rms"] * data_diag / diag, "iteration": h["iteration"]}
        for h in res.history
    ]


# ----------------------------------------------------------------------------------- cases
def case_protocol(spec: dict) -> dict:
    import fitting

    pts, diag, _ = _scan(spec["quick"])
    t0, c0 = time.perf_counter(), _cpu_seconds()
    res = fitting.fit_points(pts, faces=spec["faces"])
    wall, cpu = time.perf_counter() - t0, _cpu_seconds() - c0
    assert res.distances is not None
    return {
        "faces": len(res.faces),
        "wall_seconds": wall,
        "cpu_seconds": cpu,
        "load_average": os.getloadavg()[0],
        "init_seconds": res.metrics["init_seconds"],
        "iterations": res.metrics["iterations"],
        "status": res.metrics["status"],
        "sharp_features": res.metrics["sharp_features"],
        **_rms(res.distances, diag),
        "peak_mb": peak_rss_mb(),
    }


def case_method(spec: dict) -> dict:
    """One method from the shared initial mesh.  Every control mesh it produces is kept (a
    copy of its vertices, from ``fit_points``' callback: microseconds, inside the timing) and
    measured after the fit, outside the timing, on the protocol's points (every 10th of the
    scan), so that the curve says how well each mesh fits the scan, not only the fit subset
    that the history's RMS is taken on."""
    import torch

    import fitting
    from fitting.projection import foot_points

    if spec.get("cache"):
        os.environ[CACHE_ENV] = spec["cache"]  # before fitting.lm enables the cache
    pts, diag, _ = _scan(spec["quick"])
    init = np.load(spec["init"])
    meshes: list[np.ndarray] = []
    t0 = time.perf_counter()
    res = fitting.fit_points(
        pts,
        init=(init["vertices"], init["faces"]),
        method=spec["method"],
        iterations=spec["iterations"],
        tolerance=spec["tolerance"],
        time_limit=spec["time_limit"],
        callback=lambda entry, vertices: meshes.append(vertices),
    )
    wall = time.perf_counter() - t0
    assert res.distances is not None
    curve = _curve(res, diag)
    protocol = torch.from_numpy(pts[::10])
    for entry, vertices in zip(curve, meshes, strict=True):
        # From tessellation seeds, as the final metrics are (those of all points, of which
        # these are every 10th): a warm start from the previous mesh's foot points keeps their
        # sheets, and a few dozen points that a later mesh brings closer to another sheet kept
        # the chained measure ~0.1 % above the final one, whose value is the target.
        foot = foot_points(res.surface, torch.from_numpy(vertices), protocol, tolerance=1e-5)
        entry["rms_every_10th"] = float(np.sqrt(np.mean(foot.distance.numpy() ** 2)) / diag)
    return {
        "method": spec["method"],
        "wall_seconds": wall,
        "iterations": res.metrics["iterations"],
        "status": res.metrics["status"],
        "curve": curve,
        **_rms(res.distances, diag),
        "peak_mb": peak_rss_mb(),
    }


def case_decimation(spec: dict) -> dict | None:
    if not REFERENCE.exists():
        return None
    import trimesh

    pts, diag, _ = _scan(spec["quick"])
    ref = trimesh.load(REFERENCE, process=False)
    out = {}
    for n in spec["counts"]:
        row = {}
        for kind, mesh in quadric_decimations(ref.vertices, ref.faces, n).items():
            # "native": in metres, the reference figures; "scaled": well-conditioned.
            _, dist, _ = trimesh.proximity.closest_point(mesh, pts[::10])
            prefix = "" if kind == "native" else "scaled_"
            row[f"{prefix}faces"] = len(mesh.faces)
            row[f"{prefix}rms_every_10th"] = float(np.sqrt(np.mean(dist**2)) / diag)
        out[str(n)] = row
    return out


def case_coarse_to_fine(spec: dict) -> dict:
    """``fit_points`` with ``coarse_to_fine=1``: a ~500-face mesh built and fitted, subdivided
    to 2,000 faces, refitted (defaults otherwise)."""
    import fitting

    pts, diag, _ = _scan(spec["quick"])
    t0 = time.perf_counter()
    res = fitting.fit_points(pts, faces=spec["faces"], coarse_to_fine=spec["levels"])
    wall = time.perf_counter() - t0
    assert res.distances is not None
    curve = _curve(res, diag)
    return {
        "faces": len(res.faces),
        "wall_seconds": wall,
        "init_seconds": res.metrics["init_seconds"],
        "stages": res.metrics["stages"],
        "curve": curve,
        **_rms(res.distances, diag),
        "peak_mb": peak_rss_mb(),
    }


def case_foot_points(spec: dict) -> dict:
    """Exact foot points of ~1M points on a 2,000-face limit surface: cold (KD-tree seeds from
    the tessellation only) and warm (also seeded by the previous foot points, as in a fit)."""
    import torch

    import fitting
    from fitting.init import initial_mesh
    from loopdiff import LoopSurface

    pts, _, _ = _scan(spec["quick"])
    v, f = initial_mesh(pts, faces=2000)
    rng = np.random.default_rng(0)
    copies = -(-spec["points"] // len(pts))
    diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    many = np.concatenate(
        [pts + 2e-3 * diag * rng.standard_normal(pts.shape) for _ in range(copies)]
    )
    many = torch.from_numpy(many[: spec["points"]])
    surf = LoopSurface(f)
    x = torch.from_numpy(v)
    surf(x, torch.zeros(1, dtype=torch.int64), torch.full((1, 2), 0.3))  # build tables first
    t0 = time.perf_counter()
    cold = fitting.foot_points(surf, x, many, tolerance=1e-7)
    t_cold = time.perf_counter() - t0
    moved = x + 1e-3 * diag * torch.from_numpy(rng.standard_normal(tuple(x.shape)))
    t0 = time.perf_counter()
    warm = fitting.foot_points(surf, moved, many, previous=cold, tolerance=1e-7)
    t_warm = time.perf_counter() - t0
    return {
        "points": len(many),
        "control_faces": len(f),
        "cold_seconds": t_cold,
        "warm_seconds": t_warm,
        "cold_converged": float(cold.converged.double().mean()),
        "warm_converged": float(warm.converged.double().mean()),
        "torch_threads": torch.get_num_threads(),
        "peak_mb": peak_rss_mb(),
    }


CASES = {
    "protocol": case_protocol,
    "method": case_method,
    "decimation": case_decimation,
    "foot_points": case_foot_points,
    "coarse_to_fine": case_coarse_to_fine,
}


def _run_case(kind: str, spec: dict) -> object:
    """Run one case in a fresh interpreter (:func:`_cases.run_case`)."""
    return run_case(__file__, "--child", {"kind": kind, **spec}, f"{kind} {spec}")


def _time_to(curve: list[dict], target: float, key: str = "rms") -> float | None:
    """First time a method's control mesh had ``key`` (``"rms"``: on the fit subset,
    ``"rms_every_10th"``: on the protocol's points) at or below ``target``."""
    return next((c["seconds"] for c in curve if c[key] <= target * (1 + 1e-9)), None)


#: The two measures of a curve: on the protocol's points (every 10th of the scan) and on the
#: subset the fit works on (the history's RMS).
_MEASURES = {
    "rms_every_10th": "every 10th point of the scan (the protocol)",
    "rms": "the fit subset (30,000 points)",
}


def _plot(methods: dict[str, dict], path: Path, targets: dict[str, float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, (key, label) in zip(axes, _MEASURES.items(), strict=True):
        for name, r in methods.items():
            c = r["curve"]
            ax.semilogy([p["seconds"] for p in c], [p[key] for p in c], "o-", ms=3, label=name)
        ax.axhline(targets[key], color="grey", ls=":", label="Adam's final RMS")
        ax.set_xlabel("wall time (s, after the initial mesh)")
        ax.set_ylabel("RMS distance / bbox diagonal")
        ax.set_title(f"on {label}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("fit_points: time to accuracy, bunny scan, 2,000 faces")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _median(values: list[float | None]) -> float | None:
    """The median of ``values``, or None where one is None (a method that never got there)."""
    if not values or any(v is None for v in values):
        return None
    return float(np.median([float(v) for v in values if v is not None]))


def _speedups(methods: dict[str, dict], adam: dict) -> dict:
    """Per measure: Adam's final RMS (of the mesh Adam returns, on the protocol's points; of
    its last mesh, on the fit subset) and when each method first reached it."""
    out = {}
    for key in _MEASURES:
        target = adam["rms_every_10th"] if key == "rms_every_10th" else adam["curve"][-1]["rms"]
        t_adam = _time_to(adam["curve"], target, key)
        per = {}
        for m, r in methods.items():
            t = _time_to(r["curve"], target, key)
            per[m] = {
                "seconds_to_adam_final": t,
                "speedup_vs_adam": (t_adam / t) if t and t_adam else None,
            }
        out[key] = {"target_rms": target, **per}
    return out


def main() -> None:
    args = main_or_child(
        __doc__.splitlines()[0],
        "fewer points, shorter runs",
        lambda spec: CASES[spec.pop("kind")](spec),
    )
    if args is None:
        return

    quick = args.quick
    RESULTS.mkdir(exist_ok=True)
    # One empty compilation cache for this run, inherited by every case: each protocol fit (a
    # face count of its own) compiles its solve as a first run on a machine does; the second
    # methods pair's Gauss-Newton run, from the 2,000-face protocol's initial mesh, loads it as
    # every later run does (the first one has an empty cache of its own).
    cache = tempfile.mkdtemp(prefix="loopdiff-jax-")
    os.environ[CACHE_ENV] = cache
    pts, diag, name = _scan(quick)
    print(f"data: {name}, {len(pts)} points, reference diagonal {diag:.4f}")
    report: dict = {
        "data": name,
        "points": len(pts),
        "reference_diagonal": diag,
        "machine": machine(),
        "compilation_cache": "empty at the start of the run, shared by its cases",
    }

    # 1. the acceptance protocol
    proto = {}
    for faces in (1000, 2000, 5000) if not quick else (2000,):
        r = _run_case("protocol", {"quick": quick, "faces": faces})
        proto[str(faces)] = r
        print(
            f"protocol {faces:5d} faces: {r['wall_seconds']:6.1f} s wall, "
            f"{r['cpu_seconds']:.0f} s CPU, load {r['load_average']:.1f} "
            f"(init {r['init_seconds']:.1f} s, {r['iterations']} its, {r['status']}), "
            f"RMS {r['rms_all']:.3e} all / {r['rms_every_10th']:.3e} every 10th, "
            f"peak {r['peak_mb']:.0f} MB"
        )
    report["protocol"] = proto

    # 2. methods from one initial mesh: the protocol's (fit_points with no iterations returns
    # the initial mesh it builds, the scan's isolated points left out)
    import fitting

    start = fitting.fit_points(pts, faces=2000, iterations=0, method="adam")  # no JAX here
    v0, f0 = start.vertices, start.faces
    with tempfile.TemporaryDirectory() as tmp:
        init_path = os.path.join(tmp, "init.npz")
        np.savez(init_path, vertices=v0, faces=f0)
        scale = 0.2 if quick else 1.0
        plan = {
            "lm": {"iterations": 40, "tolerance": 0.0, "time_limit": 150 * scale},
            "adam": {"iterations": 200, "tolerance": 0.0, "time_limit": 300 * scale},
            "lbfgs": {"iterations": 60, "tolerance": 0.0, "time_limit": 200 * scale},
        }

        def run_method(m: str, cache: str | None = None, **change) -> dict:
            spec = {"quick": quick, "init": init_path, "method": m, "cache": cache, **plan[m]}
            return _run_case("method", {**spec, **change})

        # Gauss-Newton first with a compilation cache of its own, empty: it compiles its solve
        # as the first fit of this size on a machine does.  The pairs below load the solve
        # that the protocol's 2,000-face fit compiled (the run's cache), as later fits do.
        methods = {}
        for m in plan:
            cold = os.path.join(tmp, "empty-cache") if m == "lm" else None
            methods[m] = r = run_method(m, cold)
            print(
                f"{m:6s}: {r['iterations']:3d} its in {r['wall_seconds']:6.1f} s ({r['status']}), "
                f"final RMS {r['rms_all']:.3e} all / {r['rms_every_10th']:.3e} every 10th, "
                f"peak {r['peak_mb']:.0f} MB"
            )
        # This VM's speed drifts by up to ~30 % within minutes, and these runs are sequential:
        # four more Adam / Gauss-Newton pairs, alternating which runs first, with the solve
        # compiled before (20 Gauss-Newton iterations: it reaches Adam's final RMS in about 8).
        pairs = [
            {m: run_method(m, **({"iterations": 20} if m == "lm" else {})) for m in order}
            for order in (("adam", "lm"), ("lm", "adam")) * (1 if quick else 2)
        ]
    ratios = _speedups(methods, methods["adam"])
    for key, label in _MEASURES.items():
        q = ratios[key]
        print(f"\ntime to Adam's final RMS ({q['target_rms']:.3e}) on {label}:")
        for m in methods:
            t, sp = q[m]["seconds_to_adam_final"], q[m]["speedup_vs_adam"]
            print(f"  {m:6s}: " + (f"{t:7.1f} s  ({sp:5.1f}x Adam)" if t and sp else "never"))
    report["methods"] = methods
    report["time_to_adam_final"] = {**ratios, "lm_compilation": "compiled in the run (empty cache)"}
    compiled = []
    for pair in pairs:
        order = "adam first" if next(iter(pair)) == "adam" else "lm first"
        curves = {m: pair[m]["curve"] for m in pair}
        compiled.append({"order": order, **_speedups(pair, pair["adam"]), "curves": curves})
    medians = {
        key: _median([q[key]["lm"]["speedup_vs_adam"] for q in compiled]) for key in _MEASURES
    }
    report["time_to_adam_final_compiled"] = {
        "lm_compilation": "loaded from the cache (compiled by the 2,000-face protocol fit)",
        "median_speedup_vs_adam": medians,
        "pairs": compiled,
    }
    for key, label in _MEASURES.items():
        for q in compiled:
            t_adam, t_lm, sp = (
                q[key]["adam"]["seconds_to_adam_final"],
                q[key]["lm"]["seconds_to_adam_final"],
                q[key]["lm"]["speedup_vs_adam"],
            )
            print(
                f"pair, {q['order']}, lm's solve compiled before, on {label}: "
                f"Adam's final {q[key]['target_rms']:.3e} at "
                + (f"{t_adam:.1f} s, " if t_adam else "never, ")
                + (f"lm at {t_lm:.1f} s ({sp:.1f}x)" if t_lm and sp else "lm never")
            )
        m = medians[key]
        print(
            f"median over the {len(compiled)} pairs, on {label}: "
            + (f"{m:.1f}x" if m else "lm never reached Adam's final in some pair")
        )
    # --quick writes its own picture, as it writes its own JSON: not over the full run's.
    suffix = "_quick" if quick else ""
    targets = {key: ratios[key]["target_rms"] for key in _MEASURES}
    curves = {**methods, "lm, solve compiled before": pairs[0]["lm"]}
    _plot(curves, RESULTS / f"fit_points_time_to_accuracy{suffix}.png", targets)

    # 3. against quadric decimation of the reference reconstruction
    dec = _run_case("decimation", {"quick": quick, "counts": [1000, 2000, 5000]})
    report["decimation"] = dec
    if dec:
        print(
            "\nfaces  loopdiff fit (every 10th)  quadric decimation (every 10th): in metres"
            " / scaled"
        )
        for n, d in dec.items():
            ours = proto.get(n)
            ours_s = f"{ours['rms_every_10th']:.3e}" if ours else "-"
            print(
                f"{n:>5}  {ours_s:>26}  {d['rms_every_10th']:.3e} / "
                f"{d['scaled_rms_every_10th']:.3e}"
            )

    # 4. coarse to fine against the direct fit (the protocol's 2,000-face run)
    c2f = _run_case("coarse_to_fine", {"quick": quick, "faces": 2000, "levels": 1})
    report["coarse_to_fine"] = c2f
    direct = proto["2000"]
    print(
        f"\ncoarse to fine ({' -> '.join(str(st['faces']) for st in c2f['stages'])} faces, "
        f"{' + '.join(str(st['iterations']) for st in c2f['stages'])} its): "
        f"{c2f['wall_seconds']:.1f} s wall, RMS {c2f['rms_every_10th']:.3e} every 10th; "
        f"direct {direct['faces']} faces: {direct['wall_seconds']:.1f} s, "
        f"{direct['rms_every_10th']:.3e}"
    )

    # 5. foot points of a million points
    fp = _run_case("foot_points", {"quick": quick, "points": 100_000 if quick else 1_000_000})
    report["foot_points"] = fp
    print(
        f"\nfoot points of {fp['points']:,} points on a {fp['control_faces']}-face limit surface: "
        f"{fp['cold_seconds']:.1f} s cold ({100 * fp['cold_converged']:.2f} % converged), "
        f"{fp['warm_seconds']:.1f} s warm ({100 * fp['warm_converged']:.2f} %), "
        f"peak {fp['peak_mb']:.0f} MB"
    )

    out = save_report(report, __file__, quick)
    shutil.rmtree(cache, ignore_errors=True)
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
