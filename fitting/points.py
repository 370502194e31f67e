"""``fit_points``: fit a Loop control mesh to a point cloud (the project's main job).

The fit alternates two steps (parameter correction):

1. foot points — the exact closest point of the current limit surface to every data point
   (:func:`fitting.projection.foot_points`);
2. a solve for the control vertices with the foot points fixed, where the objective
   (:mod:`fitting.objective`) is a sum of squares linear in the vertices:
   ``method="lm"`` solves it with optimistix Levenberg–Marquardt and matrix-free CG
   (:mod:`fitting.lm`), ``"adam"`` and ``"lbfgs"`` take torch optimizer steps through the same
   objective.

Every outer iteration is recorded (loss, RMS and max distance relative to the bounding-box
diagonal, wall time).  With ``outdir`` a checkpoint is written atomically after each iteration;
Ctrl-C ends the fit cleanly with the best control mesh so far on disk, and ``resume=`` continues
from a checkpoint.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

import loopdiff
from loopdiff import LoopSurface

from .lm import load_solver, solve_lm
from .objective import (
    FitWeights,
    basis_width,
    build_terms,
    laplacian_rows,
    proximal_term,
    thin_plate_rows,
)
from .outliers import data_diagonal, describe_sparse, far_points, sparse_points
from .projection import FootPoints, foot_points, seed_map
from .scans import check_points
from .sharp_features import AUTO_CREASE_ANGLE, SharpFeatures, sharp_features

__all__ = ["FitResult", "fit_points"]

METHODS = ("lm", "adam", "lbfgs")
#: Foot-point stopping step (parameter units).  Distances are stationary at the foot point, so
#: a parameter error of 1e-5 changes them by ~1e-10 of a face's size.  Bunny scan, 2,000-face
#: fit, all 362k points: 3.7 s with 1e-5, 4.1 s with 1e-7, 4.9 s with 1e-9, the RMS the same
#: to 8 digits; warm starts of the 30k fit subset took 0.46 s instead of 0.55 s with 1e-7
#: (fewer rounds), and a Gauss–Newton fit's every-10th-point RMS per iteration was the same to
#: 3–4 digits.
_FOOT_TOLERANCE = 1e-5
#: ... and inside the fit, whose foot points linearize the distances for the next solve and
#: measure the iterates: a looser step, and the last 0.1 % of the points left where they are
#: (the closest parameters found so far, a distance a little too large) instead of taking
#: their own rounds.  The distance is stationary at the foot point, so a parameter error of
#: 1e-4 changes it by ~1e-8 of a face's size.  Bunny scan, 30k points, 2,000 faces, warm
#: starts: 0.19 s instead of 0.22 s; the fit subset's sum of squared distances 4e-5 higher
#: (16 points unconverged, at most 1.2e-4 of the diagonal too far); a Gauss–Newton fit's
#: every-10th-point RMS per iteration the same to 4 digits.  The final metrics use
#: ``_FOOT_TOLERANCE`` and every round.
_FIT_FOOT_TOLERANCE = 1e-4
_FIT_UNCONVERGED = 1e-3
#: Warn when more than this fraction of the points are isolated (each single range scan of the
#: bunny has 0–5 isolated stray returns, at most 0.02 %, which need no warning).
_SPARSE_WARNING = 0.01
#: ``sample="auto"``: fit on at least ``_MIN_SAMPLE`` points and at least ``_POINTS_PER_FACE``
#: per control face.  100k points sampled from the Stanford bunny mesh / fandisk, 5,000 faces,
#: RMS of every 10th point: 30k points (6 per face) 2.28e-4 / 6.47e-5 in 27 / 22 s, 60k
#: 1.93e-4 / 4.28e-5 in 34 / 25 s, all 100k 1.88e-4 / 3.64e-5 in 45 / 29 s; with 30k the
#: fit RMS of the subset itself was 1.81e-4 / 3.38e-5: the surface follows the subset between
#: its points.  Up to 2,500 faces "auto" is the 30k of before.
_MIN_SAMPLE = 30_000
_POINTS_PER_FACE = 12
#: Method "lm": the point-to-point weight is the damping of the tangential motion (see
#: :func:`_adapt_damping`); it halves after an iteration that lowered the RMS, grows 4× after
#: one that did not, and stays within these multiples of ``FitWeights.point``.
_DAMPING_RANGE = (0.1, 100.0)
#: Method "lm": weight of the steps' proximal rows (:func:`fitting.objective.proximal_term`)
#: relative to the median vertex's data stiffness at the starting damping; it follows the
#: square of the point-to-point weight's adaptation (1e-4 at its floor, 0.1).  RMS of the
#: diagonal at 1,000 faces without / with it: single range scans of the bunny bun180 7.8e-4 /
#: 5.5e-4, top3 1.4e-3 / 3.6e-4, chin 7.2e-4 / 4.4e-4, bun270 6.6e-4 / 4.9e-4 (their fits'
#: RMS rose every other iteration before); 100k points sampled from meshes at 500 faces Spot
#: 3.75e-4 / 3.74e-4, fandisk 2.00e-4 / 1.95e-4, teapot 4.2e-4 / 3.3e-4 (Spot at 2,000 faces
#: 2.31e-4 / 2.35e-4).  Following the adaptation linearly (1e-3 at the floor) damped the
#: meshes' slow tangential adjustment too: Spot 3.97e-4, fandisk 2.10e-4.  The merged bunny
#: scan at 2,000 faces (every 10th point): 7.00e-4 after 8 iterations instead of 10, 6.86e-4
#: after 40 instead of 6.90e-4.  3e-3 and 3e-2 reached 7.00e-4 after 8 too; 3e-3 let open
#: views swing again (bun180 7.2e-4, bun045 4.7e-4 against 4.2e-4), 3e-2 slowed the meshes
#: (Spot at 500 faces 3.83e-4, fandisk 2.04e-4); the cube of the adaptation instead of its
#: square let them swing too (bun315 7.6e-4 → 1.26e-3 in its 7th iteration; teapot 3.9e-4).
_PROXIMAL = 1e-2
#: ``iterations="auto"``: ``_AUTO_ITERATIONS`` outer iterations, then more while the last one
#: lowered the RMS by more than ``_KEEP_GOING`` (relative), up to ``_AUTO_MAX_ITERATIONS``.
#: Most fits have slowed to ~1 % per iteration by the 8th (the bunny scan at 2,000 faces:
#: 0.1 %); some are still moving fast.  The teapot's 500-face fit (100k surface samples) had
#: to grow the spout its initial mesh lacks: 18 % in the 8th iteration, RMS every 10th point
#: 8.3e-4 after 8, 3.1e-4 after 24 (the quadric decimation: 1.9e-3).
_AUTO_ITERATIONS = 8
_AUTO_MAX_ITERATIONS = 24
_KEEP_GOING = 0.05


@dataclass
class FitResult:
    """Outcome of :func:`fit_points`.

    Attributes:
        vertices: ``(V, 3)`` fitted control points.
        faces: ``(F, 3)`` control faces.
        surface: the :class:`loopdiff.LoopSurface` of ``faces``.
        history: one dict per control mesh (the initial one, then one per solve):
            ``iteration`` (solves so far), ``seconds`` (when it was produced), ``loss`` (of the
            solve that produced it; for ``"lm"`` with its proximal rows), ``rms``,
            ``rms_trimmed`` (closest 99 % of the points) and ``max`` distances relative to the
            data's diagonal (the bounding box of the points without far and isolated outliers,
            :func:`fitting.outliers.data_diagonal`), on the fitting subset, and
            ``point_weight`` (the point-to-point weight of that solve; see
            ``adaptive_damping``).
        metrics: final metrics on *all* points, far and isolated outliers included: ``rms,
            mean, max, p95, p99`` (relative), the diagonal, counts (``far_points``: how many lie
            far outside the rest, :func:`fitting.outliers.far_points`; ``sparse_points``: how
            many are isolated strays, :func:`fitting.outliers.sparse_points`; neither kind is
            fitted), time, status (``"converged"``,
            ``"iterations"``, ``"time"``, ``"interrupted"``, ``"stopped"`` by ``callback``).
        method: the solver used.
        distances: ``(N,)`` final point-to-limit-surface distances of all points.
        creases: ``(edges (K, 2), sharpness (K,))`` of the control mesh, or None (smooth).
    """

    vertices: np.ndarray
    faces: np.ndarray
    surface: LoopSurface
    history: list[dict[str, float]] = field(default_factory=list)
    metrics: dict[str, object] = field(default_factory=dict)
    method: str = "lm"
    distances: np.ndarray | None = None  # (N,) final point-to-limit-surface distances
    creases: tuple[np.ndarray, np.ndarray] | None = None  # (edges (K, 2), sharpness (K,))


def fit_points(
    points: object,
    init: object = None,
    faces: int = 2000,
    *,
    method: str = "lm",
    iterations: int | str = "auto",
    weights: FitWeights | None = None,
    sample: int | str | None = "auto",
    seed: int = 0,
    tolerance: float = 1e-3,
    time_limit: float | None = None,
    inner_steps: int | None = None,
    solver: str = "gn",
    learning_rate: float = 2e-3,
    outdir: str | os.PathLike[str] | None = None,
    resume: str | os.PathLike[str] | None = None,
    progress: bool = False,
    coarse_to_fine: int = 0,
    write_outputs: bool = True,
    adaptive_damping: bool = True,
    creases: float | str | tuple[object, object] | None = "auto",
    surface: str = "auto",
    callback: Callable[[dict[str, float], np.ndarray], object] | None = None,
) -> FitResult:
    """Fit the limit surface of a Loop control mesh to ``points``.

    Args:
        points: ``(N, 3)`` data (array or tensor); NaN/Inf or empty input raises ValueError.
        init: the initial control mesh: ``(vertices, faces)``, a mesh object with
            ``vertices`` and ``faces`` (a ``trimesh.Trimesh``) or a mesh file
            (:func:`loopdiff.load_mesh`); by default one is built from the points
            (:func:`fitting.init.initial_mesh`) with about ``faces`` faces.
        faces: face count of the automatic initial mesh.
        method: ``"lm"`` (default), ``"adam"`` or ``"lbfgs"``.
        iterations: outer iterations (foot points + solve) at most; ``"auto"`` (default):
            8, then more while the last one still lowered the RMS by more than 5 %, up to 24
            (:data:`_AUTO_ITERATIONS`).
        weights: objective weights (:class:`fitting.objective.FitWeights`).
        sample: fit on a random subset of this many points (None: all); the final metrics
            always use all points.  ``"auto"`` (default): 30,000, or 12 per face of the
            control mesh where that is more (5,000 faces: 60,000).  On the bunny scan at 2,000
            faces 30k points gave 8.2e-4 (every 10th point) against 7.9e-4 with 60k, in half
            the time; at 5,000 faces a 30k subset is too sparse (:data:`_POINTS_PER_FACE`).
        seed: makes the subset, the initial mesh and the optimizers reproducible.
        tolerance: stop when the relative RMS improvement of an iteration is at most this (with
            adaptive damping: of the last two iterations, as one failed step is retried).
        time_limit: stop after this many seconds (checked between iterations).
        inner_steps: optimizer steps per outer iteration for adam (30) and lbfgs (20).
        solver: for ``method="lm"``: optimistix ``"gn"`` (Gauss–Newton) or ``"lm"``
            (Levenberg–Marquardt); the inner problem is linear, so Gauss–Newton is exact.
        learning_rate: Adam's step size, relative to the bounding-box diagonal.
        outdir: write checkpoints and, at the end, the outputs (:func:`save_fit`) here.
        resume: a checkpoint (``checkpoint.npz``) to continue from.
        progress: show a tqdm progress bar with the current RMS.
        coarse_to_fine: fit a control mesh with ``4**coarse_to_fine`` times fewer faces first
            (or ``init`` as given), then Loop-subdivide it (:func:`loopdiff.subdivide`: the
            limit surface stays the same) and refit, ``coarse_to_fine`` times; ``iterations``
            and ``tolerance`` apply to every stage.  The subdivided mesh has regular vertices
            where the coarse one had faces, so its face count is ``4**k`` times the coarse one.
            ``resume`` continues at the checkpoint's resolution without further subdividing.
        write_outputs: with ``outdir``, also write the final outputs (:func:`save_fit`);
            False: checkpoints only.
        adaptive_damping: for ``method="lm"``, adapt the point-to-point weight between outer
            iterations like Levenberg–Marquardt damping (:func:`_adapt_damping`), and with it
            the weight of the steps' proximal rows (:data:`_PROXIMAL`); False keeps both
            fixed (``weights.point``, and the proximal rows at their starting weight).  Adam
            and L-BFGS always keep the point-to-point weight fixed and have no proximal rows.
        creases: sharp feature lines of the control mesh.  ``"auto"`` (default): where the
            data has sharp feature lines (:func:`fitting.sharp_features.sharp_features`: the
            points around more than 27 % of the initial mesh's sharp edges kink), every
            edge of the initial mesh whose dihedral angle exceeds 40° becomes an infinitely
            sharp crease; elsewhere the surface is smooth (``metrics["sharp_features"]`` says
            what the test found).  An angle in degrees tags by that angle alone
            (:func:`loopdiff.tag_creases`); ``(edges (K, 2), sharpness)`` as for
            :class:`loopdiff.LoopSurface`; None: a smooth surface.  The angle alone cannot be
            the default: a coarse mesh of a smooth shape has large dihedral angles too (Spot,
            500 faces, 40°: RMS 5.7e-4 of the diagonal against 4.1e-4 smooth), while CAD-like
            data needs them (fandisk, 500 faces: 4.5e-4 smooth, 1.7e-4 with 40°, against
            3.0e-4 for the decimation).  Kept in the checkpoint, so ``resume`` continues with
            the same creases.  With ``coarse_to_fine`` they are tagged (or detected) on the
            coarse mesh and carried through each subdivision
            (:func:`loopdiff.subdivide_tagged`: child edges, a finite sharpness one less).
        surface: the automatic initial mesh: ``"auto"`` (closed where the points enclose a
            volume, else open: a single range scan, a terrain), ``"closed"`` or ``"open"``
            (:func:`fitting.init.initial_mesh`).  Ignored with ``init`` or ``resume``.
        callback: called as ``callback(entry, vertices)`` for every control mesh the fit
            produces (the initial one, then one per outer iteration), after its checkpoint is
            written: ``entry`` is a copy of its :attr:`FitResult.history` entry, ``vertices``
            a ``(V, 3)`` copy of its control points.  A true return value stops the fit
            (status ``"stopped"``; the final metrics as always).  For logging, plotting or a
            stopping rule of one's own; with ``coarse_to_fine`` every stage calls it with its
            own iterations (from 0) and meshes, and a stop ends the fit in that stage.

    Returns:
        :class:`FitResult`.
    """
    if coarse_to_fine < 0:
        raise ValueError(f"coarse_to_fine must be >= 0, got {coarse_to_fine}")
    if isinstance(creases, str) and creases != "auto":  # before the initial mesh is built
        raise ValueError(_CREASES_ERROR + f"got {creases!r}")
    limit, most = _iteration_limits(iterations)
    if coarse_to_fine and resume is None:
        return _fit_coarse_to_fine(
            points,
            init,
            faces,
            coarse_to_fine,
            {
                "method": method,
                "iterations": iterations,
                "weights": weights,
                "sample": sample,
                "seed": seed,
                "tolerance": tolerance,
                "time_limit": time_limit,
                "inner_steps": inner_steps,
                "solver": solver,
                "learning_rate": learning_rate,
                "outdir": outdir,
                "progress": progress,
                "write_outputs": write_outputs,
                "adaptive_damping": adaptive_damping,
                "surface": surface,
                "callback": callback,
                "creases": creases,
            },
        )
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    _subset_size(sample, 1)  # a bad value fails before the initial mesh is built
    pts = check_points(points)
    init = _as_init(init)
    far, sparse = _stray_points(pts, seed, warn=True)
    stray = far | sparse
    diag = data_diagonal(pts, stray)
    if diag <= 0:
        raise ValueError("points are all identical: there is no surface to fit")
    weights = weights or FitWeights()
    torch.manual_seed(seed)
    history: list[dict[str, float]] = []
    start_iter = 0
    sharp: tuple[np.ndarray, np.ndarray] | None = None
    saved_state: dict[str, np.ndarray] = {}
    ck = None
    if resume is not None:
        ck = np.load(resume)
        v0, f0 = ck["vertices"], ck["faces"]
        saved_state = {k: ck[k] for k in ck.files if k.startswith(("adam_", "lbfgs_"))}
        history = json.loads(str(ck["history"]))
        start_iter = int(history[-1]["iteration"]) if history else 0
        if "crease_edges" in ck.files:
            sharp = (ck["crease_edges"], ck["crease_sharpness"])
    elif init is not None:
        from .init import mesh_from_user

        v0, f0 = mesh_from_user(*init)
    t_init = time.perf_counter()
    if resume is None and init is None:
        from .init import initial_mesh

        v0, f0 = initial_mesh(
            pts[~sparse] if sparse.any() else pts, faces=faces, seed=seed, surface=surface
        )
    init_seconds = time.perf_counter() - t_init
    x = torch.from_numpy(np.array(v0, dtype=np.float64))
    # Far and isolated points are measured in the final metrics but not fitted: a far one's
    # robust weight is ~0 anyway, and in the subset's RMS they would swamp the convergence test
    # and the choice of the best iterate; isolated ones around the object, many enough, pull
    # the control vertices that few points see (fitting.outliers).
    subset = _fit_subset(pts[~stray], _subset_size(sample, len(f0)), seed)
    sub_t = torch.from_numpy(subset)
    tree = cKDTree(subset)
    # The foot points of the checkpoint's mesh, where they are of this subset: the resumed fit
    # then takes the steps the uninterrupted one took.  Recomputed from tessellation seeds (and
    # their rivals on other sheets) they come out a little different, and near creases and
    # open boundaries some points end on other sheets: a different fit.
    digest = _subset_digest(subset)
    restored = None if ck is None else _restored_foot(ck, digest)
    detected: SharpFeatures | None = None
    if resume is None:
        sharp, detected = _creases(
            _renumbered(creases, init, v0), v0, f0, points=subset, tree=tree, seed=seed
        )
    surf = LoopSurface(f0, num_vertices=len(v0), creases=sharp)
    smooth = thin_plate_rows(surf) if weights.thin_plate else None
    lap = laplacian_rows(surf) if weights.laplacian else None
    grid = surf.tessellation(2)
    samples = (grid.face, grid.uv)
    width = basis_width(surf)
    # The surface's tables, as the rows above, before the clock: its evaluation tables and the
    # foot points' seed map (0.13 + 0.34 s of the first iteration on the bunny scan, 2,000 faces).
    seed_map(surf)
    steps = inner_steps or {"lm": 2, "adam": 30, "lbfgs": 20}[method]
    optimizer = _torch_optimizer(method, x, diag, learning_rate, steps)
    _restore_optimizer(optimizer, x, saved_state)

    damping = weights.point
    if history and "point_weight" in history[-1]:
        damping = float(history[-1]["point_weight"])  # resume where the damping was
    adapt = method == "lm" and adaptive_damping and weights.point > 0
    if method == "lm":
        load_solver()  # before the clock, as torch was imported before it
    t0 = time.perf_counter() - (history[-1]["seconds"] if history else 0.0)
    t_x = history[-1]["seconds"] if history else 0.0  # when the current x was produced
    status = "iterations"
    foot: FootPoints | None = None
    best: tuple[float, np.ndarray, FootPoints | None] = (np.inf, x.detach().numpy().copy(), None)
    loss = float("nan")
    layout: tuple = ()  # of the compiled solve, kept between solves (fitting.lm.pack_terms)
    # The position basis at the current foot points: the objective's rows, then the next warm
    # start's positions of them (fitting.projection.foot_points' previous_basis).
    basis = None
    bar = _progress(max(limit - start_iter, 0), progress)
    it = start_iter
    try:
        while True:
            # Measure the current control mesh; its foot points also drive the next solve.
            if restored is not None:
                foot, restored = restored, None
            else:
                foot = foot_points(
                    surf,
                    x,
                    sub_t,
                    previous=foot,
                    previous_basis=basis,
                    tolerance=_FIT_FOOT_TOLERANCE,
                    unconverged=_FIT_UNCONVERGED if foot is not None else 0.0,
                )
                basis = None
            d = foot.distance.numpy()
            rms = float(np.sqrt(np.mean(d**2)) / diag)
            if rms < best[0]:
                best = (rms, x.detach().numpy().copy(), foot)
            if it > start_iter or not history:
                # One entry per control mesh: after `iteration` solves, produced at `seconds`.
                history.append(
                    {
                        "iteration": it,
                        "seconds": t_x,
                        "loss": loss,
                        "rms": rms,
                        "rms_trimmed": _trimmed_rms(d) / diag,
                        "max": float(d.max() / diag),
                        "point_weight": damping,
                    }
                )
                if bar is not None and it > 0:
                    bar.set_postfix(rms=f"{rms:.2e}")
                    bar.update(1)
                if outdir is not None:
                    _checkpoint(
                        Path(outdir),
                        best[1],
                        f0,
                        history,
                        sharp,
                        _optimizer_state(optimizer),
                        foot=(digest, best[2]),
                    )
                if callback is not None and callback(dict(history[-1]), x.detach().numpy().copy()):
                    status = "stopped"
                    break
            if it >= limit:
                if it >= most or not _still_fast([h["rms"] for h in history]):
                    break
                limit = it + 1  # "auto": one more
                if bar is not None:
                    bar.total += 1
                    bar.refresh()
            if _converged([h["rms"] for h in history], tolerance, patience=2 if adapt else 1):
                status = "converged"
                break
            if time_limit is not None and time.perf_counter() - t0 > time_limit:
                status = "time"
                break
            if adapt and len(history) >= 2:
                damping = _adapt_damping(
                    damping, history[-1]["rms"] < history[-2]["rms"], weights.point
                )
            basis = surf.basis_csr(foot.face, foot.uv)
            terms = build_terms(
                surf,
                x,
                subset,
                foot,
                dataclasses.replace(weights, point=damping),
                diag,
                data_tree=tree,
                smooth_rows=smooth,
                laplacian=lap,
                samples=samples,
                width=width,
                basis=basis,
            )
            if method == "lm":
                # The step's damping where no data holds the vertices (proximal_term), in step
                # with the point-to-point weight's (damping / weights.point is 1 at the start).
                scale = _PROXIMAL * (damping / weights.point if weights.point > 0 else 1.0) ** 2
                x_np = x.detach().numpy()
                terms.terms.append(proximal_term(terms, x_np, scale))
                sol = solve_lm(terms, x_np, method=solver, blocks=layout)
                x, layout = torch.from_numpy(sol.vertices), sol.blocks
                loss = sol.loss
            else:
                x, loss = _torch_steps(optimizer, x, terms, steps)
            it += 1
            t_x = time.perf_counter() - t0
    except KeyboardInterrupt:
        status = "interrupted"
    finally:
        if bar is not None:
            bar.close()

    x_best = best[1]
    all_foot = foot_points(
        surf, torch.from_numpy(x_best), torch.from_numpy(pts), tolerance=_FOOT_TOLERANCE
    )
    dist = all_foot.distance.numpy()
    metrics: dict[str, object] = {
        "rms": float(np.sqrt(np.mean(dist**2)) / diag),
        "rms_absolute": float(np.sqrt(np.mean(dist**2))),
        "mean": float(dist.mean() / diag),
        "max": float(dist.max() / diag),
        "p95": float(np.percentile(dist, 95) / diag),
        "p99": float(np.percentile(dist, 99) / diag),
        "diagonal": diag,
        "points": len(pts),
        "far_points": int(far.sum()),
        "sparse_points": int(sparse.sum()),
        "fit_points": len(subset),
        "control_vertices": len(x_best),
        "control_faces": len(f0),
        "seconds": time.perf_counter() - t0,
        "iterations": int(history[-1]["iteration"]) if history else 0,
        "init_seconds": init_seconds,
        "status": status,
        "method": method,
        "creases": 0 if sharp is None else len(sharp[0]),
        "sharp_features": None if detected is None else detected.as_dict(),
    }
    result = FitResult(
        vertices=x_best,
        faces=np.asarray(f0),
        surface=surf,
        history=history,
        metrics=metrics,
        method=method,
        distances=dist,
        creases=sharp,
    )
    if outdir is not None:
        _checkpoint(
            Path(outdir),
            x_best,
            f0,
            history,
            sharp,
            _optimizer_state(optimizer),
            foot=(digest, best[2]),
        )
        if write_outputs:
            from .outputs import save_fit

            save_fit(result, outdir, points=pts)
    return result


def _stray_points(pts: np.ndarray, seed: int, warn: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(far, sparse)`` masks of ``pts``: clumps far away, which must not set the scale
    (:func:`fitting.outliers.far_points`), and isolated stray points among and around the
    object (:func:`fitting.outliers.sparse_points`).  Both are measured in the final metrics
    but neither meshed nor fitted.  ``warn``: when more than :data:`_SPARSE_WARNING` of the
    points are isolated."""
    far = far_points(pts)
    sparse = sparse_points(pts, seed=seed) & ~far
    if warn and sparse.sum() > _SPARSE_WARNING * len(pts):
        warnings.warn(describe_sparse(sparse), RuntimeWarning, stacklevel=3)
    return far, sparse


def _fit_coarse_to_fine(
    points: object,
    init: object,
    faces: int,
    levels: int,
    options: dict,
) -> FitResult:
    """:func:`fit_points` on a coarse mesh, then ``levels`` times: subdivide, refit.

    The coarse stages see only the fitting subset (their final metrics on all points would be
    thrown away); the last stage draws the same subset from the same seed.  A time limit or an
    interrupt in a coarse stage ends the fit there, with metrics on the subset.  Histories are
    joined on one clock that starts, as in a direct fit, once the initial mesh exists.
    """
    pts = check_points(points)
    init = _as_init(init)
    # The last stage warns about isolated points, when it sees all of them.
    far, sparse = _stray_points(pts, options["seed"], warn=False)
    t_init = time.perf_counter()
    if init is None:
        from .init import initial_mesh

        v, f = initial_mesh(
            pts[~sparse] if sparse.any() else pts,
            faces=max(faces // 4**levels, 20),
            seed=options["seed"],
            surface=options["surface"],
        )
    else:
        from .init import mesh_from_user

        v, f = mesh_from_user(*init)
    init_seconds = time.perf_counter() - t_init
    seed = options["seed"]
    # The last stage's size decides "auto"; it is passed on resolved, so that the last stage
    # draws the same subset.
    sample = _subset_size(options["sample"], len(f) * 4**levels)
    options = {**options, "sample": sample}
    subset = _fit_subset(pts[~(far | sparse)], sample, seed)  # as the last stage draws it
    # Tagged (or detected, "auto") on the coarse mesh, carried through every subdivision.
    sharp, detected = _creases(
        _renumbered(options.pop("creases"), init, v), v, f, points=subset, seed=seed
    )
    ratio = data_diagonal(subset) / data_diagonal(pts, far | sparse)
    t0 = time.perf_counter()
    history: list[dict[str, float]] = []
    stages = []
    res: FitResult | None = None
    for stage in range(levels + 1):
        last = stage == levels
        elapsed = time.perf_counter() - t0
        limit = options["time_limit"]
        opts = {
            **options,
            "time_limit": None if limit is None else max(limit - elapsed, 0.0),
            "write_outputs": False,  # written below, with the joined history
        }
        if not last:
            opts["sample"] = None
        seen = pts if last else subset
        res = fit_points(seen, init=(v, f), creases=sharp, **opts)
        done = int(history[-1]["iteration"]) if history else 0
        scale = 1.0 if last else ratio  # coarse RMS were relative to the subset's diagonal
        entries = res.history if not history else res.history[1:]  # [0] is the same surface
        for h in entries:
            history.append(
                {
                    **h,
                    "iteration": h["iteration"] + done,
                    "seconds": h["seconds"] + elapsed,
                    "rms": h["rms"] * scale,
                    "rms_trimmed": h["rms_trimmed"] * scale,
                    "max": h["max"] * scale,
                }
            )
        stages.append(
            {
                "faces": len(res.faces),
                "iterations": res.metrics["iterations"],
                "seconds": res.metrics["seconds"],
                "status": res.metrics["status"],
            }
        )
        if res.metrics["status"] in ("interrupted", "time", "stopped") or last:
            break
        # With the creases' rules, so that the subdivided mesh has the fitted limit surface.
        v, f, sharp, _ = loopdiff.subdivide_tagged(res.vertices, res.faces, 1, creases=sharp)
        v, f = np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)
    assert res is not None
    res.history = history
    res.metrics.update(
        {
            "seconds": time.perf_counter() - t0,
            "iterations": int(history[-1]["iteration"]) if history else 0,
            "init_seconds": init_seconds,
            "stages": stages,
            "sharp_features": None if detected is None else detected.as_dict(),
        }
    )
    outdir = options["outdir"]
    if outdir is not None:
        _checkpoint(Path(outdir), res.vertices, res.faces, history, res.creases)
        if options["write_outputs"]:
            from .outputs import save_fit

            save_fit(res, outdir, points=seen)  # the subset if a coarse stage was the last
    return res


def _iteration_limits(iterations: object) -> tuple[int, int]:
    """``(limit, most)``: outer iterations after which the fit may stop, and at most;
    ValueError naming a bad value."""
    if isinstance(iterations, str) and iterations == "auto":
        return _AUTO_ITERATIONS, _AUTO_MAX_ITERATIONS
    if (
        isinstance(iterations, bool)
        or not isinstance(iterations, int | np.integer)
        or iterations < 0
    ):
        raise ValueError(f"iterations must be 'auto' or an integer >= 0, got {iterations!r}")
    return int(iterations), int(iterations)


def _still_fast(rms: list[float]) -> bool:
    """True when the last iteration lowered the RMS by more than :data:`_KEEP_GOING`."""
    return len(rms) >= 2 and rms[-1] < (1.0 - _KEEP_GOING) * rms[-2]


def _converged(rms: list[float], tolerance: float, patience: int) -> bool:
    """True when the best RMS improved by at most ``tolerance`` (relative) over the last
    ``patience`` iterations (with ``patience=1``: the last one did not improve by more).
    Adaptive damping (``patience=2``) may take a step that raises the RMS and recover from it
    with more damping, so one such step does not end the fit."""
    if len(rms) <= patience:
        return False
    before, now = min(rms[:-patience]), min(rms)
    return before - now <= tolerance * before


def _adapt_damping(weight: float, improved: bool, base: float) -> float:
    """The next point-to-point weight of a Gauss–Newton fit, from whether the last step helped.

    At exact foot points the residual ``x(f_i, u_i, v_i) − p_i`` is normal to the surface, so
    the point-to-point term adds nothing normal that the point-to-plane term lacks; tangentially
    it penalizes moving each surface point away from where it is — a proximal term on the
    tangential motion, which the point-to-plane rows leave free.  It is therefore the damping of
    the step, and a fixed weight makes the fit's slow tangential adjustment a linear tail
    (bunny scan, 2,000 faces, one initial mesh: 6.58e-4 of the data's diagonal after 16 outer
    iterations with a fixed 1e-3, 7.03e-4 with 1e-2).  As in Levenberg–Marquardt it is lowered
    while steps succeed and raised when one fails, within ``_DAMPING_RANGE`` times ``base``.
    Measured there: 6.55e-4 after 13 iterations, 6.49e-4 after 16.  A floor of 0.01 ``base``
    was no better (6.48e-4 after 16, but the RMS rose at iterations 12 and 13 and the fixed
    weight's 16-iteration RMS came one iteration later); undoing a step that raised the RMS
    and retrying it more damped was worse (6.58e-4 after 15): from the same mesh the damped
    retries raised it too — the RMS is not the robust objective that a step lowers, and the
    next iteration's weights absorb such a step.
    """
    low, high = _DAMPING_RANGE
    factor = 0.5 if improved else 4.0
    return float(min(max(weight * factor, base * low), base * high))


def _subset_size(sample: object, faces: int) -> int | None:
    """The number of points to fit on for ``sample`` (``"auto"``, a positive int or None: all)
    and a control mesh of ``faces`` faces; ValueError naming any other value."""
    if isinstance(sample, str) and sample == "auto":
        return max(_MIN_SAMPLE, _POINTS_PER_FACE * faces)
    if sample is None:
        return None
    if isinstance(sample, bool) or not isinstance(sample, int | np.integer) or sample < 1:
        raise ValueError(f"sample must be 'auto', a positive integer or None (all), got {sample!r}")
    return int(sample)


def _fit_subset(pts: np.ndarray, sample: int | None, seed: int) -> np.ndarray:
    """The points a fit works on: ``sample`` of them drawn without replacement (in their
    original order), or all of them."""
    if sample is None or len(pts) <= sample:
        return pts
    rng = np.random.default_rng(seed)
    return pts[np.sort(rng.choice(len(pts), size=sample, replace=False))]


def _trimmed_rms(d: np.ndarray, keep: float = 0.99) -> float:
    """RMS of the closest ``keep`` fraction of the distances: what stray points do not move."""
    k = max(1, int(keep * len(d)))
    return float(np.sqrt(np.mean(np.partition(d, k - 1)[:k] ** 2)))


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="fit", unit="it")


def _torch_optimizer(method: str, x: torch.Tensor, diag: float, lr: float, steps: int):
    if method == "lm":
        return None
    x.requires_grad_(True)
    if method == "adam":
        return torch.optim.Adam([x], lr=lr * diag)
    return torch.optim.LBFGS(
        [x], lr=1.0, max_iter=steps, history_size=20, line_search_fn="strong_wolfe"
    )


def _torch_steps(optimizer, x: torch.Tensor, terms, steps: int) -> tuple[torch.Tensor, float]:
    if isinstance(optimizer, torch.optim.LBFGS):

        def closure() -> torch.Tensor:
            optimizer.zero_grad()
            loss = terms.torch_loss(x)
            loss.backward()
            return loss

        loss = optimizer.step(closure)
        return x, float(loss.detach())
    loss = torch.zeros(())
    for _ in range(steps):
        optimizer.zero_grad()
        loss = terms.torch_loss(x)
        loss.backward()
        optimizer.step()
    return x, float(loss.detach())


_CREASES_ERROR = "creases must be 'auto', None, an angle in degrees or (edges (K, 2), sharpness); "


def _creases(
    creases: object,
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    points: np.ndarray,
    seed: int,
    tree: cKDTree | None = None,
) -> tuple[tuple[np.ndarray, np.ndarray] | None, SharpFeatures | None]:
    """``fit_points``' ``creases`` argument as ``(edges, sharpness)`` arrays (or None: no
    creases), and for ``"auto"`` the test of ``points`` (:mod:`fitting.sharp_features`) that
    decided it (else None)."""
    if creases is None:
        return None, None
    if isinstance(creases, str) and creases == "auto":  # other words: fit_points refused them
        detected = sharp_features(points, vertices, faces, seed=seed, tree=tree)
        if not detected.sharp:
            return None, detected
        edges, sharpness = loopdiff.tag_creases(vertices, faces, AUTO_CREASE_ANGLE)
        return ((edges, sharpness) if len(edges) else None), detected
    if isinstance(creases, (int, float, np.integer, np.floating)) and not isinstance(creases, bool):
        angle = float(creases)
        if not 0.0 <= angle < 180.0:
            raise ValueError(f"creases: a dihedral angle in [0, 180) degrees, got {angle}")
        edges, sharpness = loopdiff.tag_creases(vertices, faces, angle)
        return ((edges, sharpness) if len(edges) else None), None
    if not isinstance(creases, (tuple, list)) or len(creases) != 2:
        raise ValueError(_CREASES_ERROR + f"got {type(creases).__name__}")
    edges = np.asarray(creases[0], dtype=np.int64).reshape(-1, 2)
    sharpness = np.broadcast_to(np.asarray(creases[1], dtype=np.float64), (len(edges),)).copy()
    return (edges, sharpness), None


def _as_init(init: object) -> tuple[np.ndarray, np.ndarray] | None:
    """``init`` as ``(vertices, faces)`` (or None); ValueError naming what is accepted."""
    if init is None:
        return None
    if isinstance(init, str | os.PathLike):
        return loopdiff.load_mesh(init)
    if hasattr(init, "vertices") and hasattr(init, "faces"):
        return np.asarray(init.vertices), np.asarray(init.faces)
    if isinstance(init, tuple | list) and len(init) == 2:
        return init[0], init[1]
    raise ValueError(
        "init must be (vertices, faces), a mesh object with .vertices and .faces (e.g. a "
        f"trimesh.Trimesh) or a mesh file; got {type(init).__name__}"
        + (f" of length {len(init)}" if isinstance(init, tuple | list) else "")
    )


def _renumbered(creases: object, init: object, vertices: np.ndarray) -> object:
    """Explicit crease edges given in the numbering of the user's ``init`` mesh, in the
    numbering of its cleaned version ``vertices`` (:func:`fitting.init.mesh_from_user` merges
    vertices at one position and drops unused ones), matched by position; an edge whose end
    was dropped keeps an id of -1 (and is then named as not an edge).  Angles and None pass."""
    if init is None or not isinstance(creases, (tuple, list)) or len(creases) != 2:
        return creases
    user = np.asarray(init[0], dtype=np.float64)  # type: ignore[index]
    if user.shape == vertices.shape and np.array_equal(user, vertices):
        return creases
    dist, new = cKDTree(vertices).query(user)
    scale = max(float(np.abs(vertices).max()), 1.0)
    new = np.where(dist <= 1e-7 * scale, new, -1)
    edges = np.asarray(creases[0], dtype=np.int64).reshape(-1, 2)
    if edges.size and (edges.min() < 0 or edges.max() >= len(user)):
        return creases  # out of range: _creases / LoopSurface name the bad edge
    return new[edges], creases[1]


def _optimizer_state(optimizer: object) -> dict[str, np.ndarray]:
    """A torch optimizer's state as checkpoint arrays: Adam's moments and step count
    (``adam_*``), L-BFGS's curvature history (``lbfgs_state``: its ``state_dict`` as torch
    serializes it, read back with ``weights_only``); empty for Gauss–Newton (stateless but
    for the damping, which the history holds).

    The state belongs to the latest iterate, which the checkpoint's (best) vertices are unless
    the last step raised the RMS; the state of a neighbouring iterate still gives resumed steps
    their scale."""
    if isinstance(optimizer, torch.optim.Adam):
        state = next(iter(optimizer.state.values()), None)
        if not state:
            return {}
        return {
            "adam_step": np.asarray(float(state["step"])),
            "adam_exp_avg": state["exp_avg"].detach().numpy().copy(),
            "adam_exp_avg_sq": state["exp_avg_sq"].detach().numpy().copy(),
        }
    if isinstance(optimizer, torch.optim.LBFGS) and optimizer.state:
        buf = io.BytesIO()
        torch.save(optimizer.state_dict(), buf)
        return {"lbfgs_state": np.frombuffer(buf.getvalue(), dtype=np.uint8)}
    return {}


def _restore_optimizer(optimizer: object, x: torch.Tensor, saved: dict[str, np.ndarray]) -> None:
    """Put a checkpoint's optimizer state (:func:`_optimizer_state`) back, where it fits.

    Adam restarted with zero moments takes sign-like first steps of the full learning rate,
    which undid a resumed fit's progress (tests: RMS 2.3e-4 -> 3.4e-4 where the uninterrupted
    fit went on to 1.4e-4)."""
    if isinstance(optimizer, torch.optim.Adam) and "adam_exp_avg" in saved:
        if saved["adam_exp_avg"].shape == x.shape:
            optimizer.state[x] = {
                "step": torch.tensor(float(saved["adam_step"])),
                "exp_avg": torch.from_numpy(saved["adam_exp_avg"].copy()),
                "exp_avg_sq": torch.from_numpy(saved["adam_exp_avg_sq"].copy()),
            }
    elif isinstance(optimizer, torch.optim.LBFGS) and "lbfgs_state" in saved:
        state = torch.load(io.BytesIO(saved["lbfgs_state"].tobytes()), weights_only=True)
        optimizer.load_state_dict(state)


def _checkpoint(
    outdir: Path,
    vertices: np.ndarray,
    faces: np.ndarray,
    history: list[dict[str, float]],
    creases: tuple[np.ndarray, np.ndarray] | None = None,
    optimizer_state: dict[str, np.ndarray] | None = None,
    foot: tuple[str, FootPoints | None] | None = None,
) -> None:
    """``checkpoint.npz`` (vertices, faces, history, creases, optimizer state and the fit
    subset's foot points on these vertices, ``(subset digest, foot points)``, if any) written
    atomically."""
    outdir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".checkpoint.", suffix=".npz", dir=outdir)
    os.close(fd)
    extra = {} if creases is None else {"crease_edges": creases[0], "crease_sharpness": creases[1]}
    extra.update(optimizer_state or {})
    if foot is not None and foot[1] is not None:
        extra.update(_foot_arrays(*foot))
    try:
        np.savez(tmp, vertices=vertices, faces=faces, history=json.dumps(history), **extra)
        os.replace(tmp, outdir / "checkpoint.npz")
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    loopdiff.save_mesh(loopdiff.to_trimesh(vertices, faces), outdir / "control.obj")


_FOOT_FIELDS = ("face", "uv", "position", "normal", "distance", "converged")
#: ... and, where the foot points have them, their derivatives (the next warm start's first
#: Jacobian: a resumed fit then takes the very steps of the uninterrupted one).
_FOOT_DERIVATIVES = ("du", "dv")


def _subset_digest(subset: np.ndarray) -> str:
    """SHA-256 of the fit subset: the checkpoint's foot points belong to these points only."""
    return hashlib.sha256(np.ascontiguousarray(subset, dtype=np.float64).tobytes()).hexdigest()


def _foot_arrays(digest: str, foot: FootPoints) -> dict[str, np.ndarray]:
    """A checkpoint's ``foot_*`` arrays: the foot points and the digest of their points
    (:func:`_subset_digest`)."""
    arrays = {f"foot_{k}": getattr(foot, k).numpy() for k in _FOOT_FIELDS}
    for k in _FOOT_DERIVATIVES:
        if getattr(foot, k) is not None:
            arrays[f"foot_{k}"] = getattr(foot, k).numpy()
    arrays["foot_points_sha256"] = np.asarray(digest)
    return arrays


def _restored_foot(ck: Any, digest: str) -> FootPoints | None:
    """The checkpoint's foot points (:func:`_foot_arrays`), or None where it has none or
    they belong to other points than those of ``digest`` (another ``sample``, ``seed`` or
    data)."""
    if "foot_points_sha256" not in ck.files:
        return None
    if str(ck["foot_points_sha256"]) != digest:
        return None
    fields = (*_FOOT_FIELDS, *(k for k in _FOOT_DERIVATIVES if f"foot_{k}" in ck.files))
    return FootPoints(**{k: torch.from_numpy(ck[f"foot_{k}"]) for k in fields})
