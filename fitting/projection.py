"""Foot points: the closest point of the exact limit surface to each data point, as (face, u, v).

Seeds come from a dense limit tessellation (a KD-tree over its sample points) and, when given,
from the previous foot points (a fit moves the surface a little per step, so last step's foot
point is usually the best seed).  Where two sheets of the surface are close (a concave crease,
a thin part) the nearest seed may lie on the farther one; a point whose nearest seeds include
one on such a rival face is refined from both, and the closer result is kept (cold starts
only).  Each seed is refined by damped Gauss–Newton on ``(u, v)`` using the exact derivatives
of the limit surface::

    minimise ½ |x(f, u, v) − p|²,    step  δ = −(JᵀJ + μ I)⁻¹ Jᵀ r,   J = [x_u  x_v],  r = x − p

Gauss–Newton converges only linearly where the distance is not small against the radius of
curvature, so points still moving after a few rounds (or the last few per cent of them) take
Newton steps, with the exact second derivatives in the Hessian ``JᵀJ + Σ_c r_c ∇²x_c``.
A step that leaves the triangle stops on its boundary and continues in the neighbouring face
across that edge (the edge point has known parameters on both sides), so foot points travel
freely over the whole surface.  Everything is batched over points, in chunks, without
autograd.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch
from scipy.spatial import cKDTree

from loopdiff import LoopSurface
from loopdiff.tessellate import face_centroids

__all__ = ["FootPoints", "foot_points", "seed_map"]

# Parameters of the point at fraction s along edge k of a face (edge k runs c_k -> c_{k+1}).
_EDGE_START = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
_EDGE_DIR = torch.tensor([[1.0, 0.0], [-1.0, 1.0], [0.0, -1.0]], dtype=torch.float64)
#: Default tessellation level of the foot points' seeds (``4**level`` per face).
SEED_LEVEL = 3
#: What a Gauss–Newton round needs at a point.
_FIRST = ("position", "du", "dv")


@dataclass
class FootPoints:
    """Closest points on the limit surface.

    Attributes:
        face: ``(N,)`` int64 face of each foot point.
        uv: ``(N, 2)`` its parameters in that face (DESIGN.md §2.5 convention).
        position: ``(N, 3)`` the foot point ``x(face, uv)``.
        normal: ``(N, 3)`` unit limit normal there.
        distance: ``(N,)`` ``|position − point|``.
        converged: ``(N,)`` bool, the last Gauss–Newton step was below tolerance.
        du, dv: ``(N, 3)`` first derivatives of the limit surface there (None in foot points
            restored from a checkpoint); a later warm start given ``previous_basis`` takes them
            as its first round's Jacobian.
    """

    face: torch.Tensor
    uv: torch.Tensor
    position: torch.Tensor
    normal: torch.Tensor
    distance: torch.Tensor
    converged: torch.Tensor
    du: torch.Tensor | None = None
    dv: torch.Tensor | None = None

    def signed_distance(self, points: torch.Tensor) -> torch.Tensor:
        """``(N,)`` distance signed by the normal (positive outside)."""
        return ((points - self.position) * self.normal).sum(-1)


def foot_points(
    surf: LoopSurface,
    vertices: torch.Tensor,
    points: torch.Tensor,
    *,
    previous: FootPoints | None = None,
    previous_basis: sp.csr_matrix | None = None,
    seed_level: int = SEED_LEVEL,
    iterations: int = 16,
    tolerance: float = 1e-9,
    chunk: int = 1 << 17,
    unconverged: float = 0.0,
) -> FootPoints:
    """Closest points of the limit surface of ``vertices`` to ``points``.

    Args:
        surf: the surface topology.
        vertices: ``(V, 3)`` control points (no gradient is taken).
        points: ``(N, 3)`` data points, same dtype and device as ``vertices``.
        previous: foot points of a nearby surface (warm start); the better of it and the
            tessellation seed is refined.  Rival seeds on another sheet (module docstring) are
            tried in cold starts only: a warm start keeps the sheets its previous foot points
            chose.
        previous_basis: ``(N, V)`` the position basis at ``previous``'s parameters
            (:meth:`loopdiff.LoopSurface.basis_csr`; a fit has it from its objective's rows):
            the previous foot points' positions on this surface are then one sparse product
            instead of an evaluation, and their Jacobian in the first round the one
            ``previous`` holds (of the surface before the step; every point is evaluated
            before it can converge).  On the bunny scan (30k points, 2,000 faces) the
            evaluation took 37 ms of a warm start's ~0.25 s, the product 1.4 ms.
        seed_level: tessellation level of the KD-tree seeds (``4**level`` samples per face).
        iterations: Gauss–Newton iterations at most.
        tolerance: stop a point when its step is below ``tolerance`` in parameter units.
        chunk: points per evaluation batch (bounds memory).
        unconverged: stop refining once at most this fraction of the points still moves;
            those keep the closest parameters found so far (``converged`` False).  The last
            few points take many rounds of fixed cost each (bunny scan, 30k points, 2,000
            faces, warm: the rounds after the 6th moved 61 points and took 25 ms of ~0.22 s).

    Returns:
        :class:`FootPoints`.
    """
    if points.dim() != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ValueError(f"points must be a non-empty (N, 3) tensor, got {tuple(points.shape)}")
    x = vertices.detach()
    pts = points.detach().to(x.dtype)
    with torch.no_grad():
        samples, seed_face, seed_uv = _seed_samples(surf, x, seed_level, chunk)
        # Sliding-midpoint splits instead of medians: the same exact nearest seeds, built in
        # 23 ms instead of 36 ms for the 128k seeds of a 2,000-face surface (as fast to query).
        tree = cKDTree(samples.cpu().numpy(), balanced_tree=False)
        # Cold starts look for rival seeds among the nearest few (below); warm ones need one.
        k = _RIVAL_SEEDS if previous is None else 1
        dist_k, idx_k = tree.query(pts.cpu().numpy(), k=k, workers=-1)
        dist_k, idx_k = dist_k.reshape(len(pts), -1), idx_k.reshape(len(pts), -1)
        dist, idx = dist_k[:, 0], idx_k[:, 0]
        face = torch.from_numpy(seed_face[idx]).to(x.device)
        uv = torch.from_numpy(seed_uv[idx]).to(x.device, x.dtype)
        if previous is None:
            state = _State.start(surf, x, pts, face, uv, chunk)
        else:
            # The previous foot points are evaluated with their derivatives: where they beat
            # the tessellation seed (almost everywhere in a fit) that is the state's start.
            stale = None
            if _can_reuse(previous, previous_basis, x):
                assert previous.du is not None and previous.dv is not None
                pos = torch.from_numpy(previous_basis @ x.numpy()).to(x.dtype)
                du, dv = previous.du.to(x.dtype).clone(), previous.dv.to(x.dtype).clone()
                stale = torch.ones(len(pts), dtype=torch.bool)
            else:
                pos, du, dv = _evaluate_chunked(surf, x, previous.face, previous.uv, chunk, _FIRST)
            better = (pos - pts).norm(dim=1) < torch.from_numpy(dist).to(x.device, x.dtype)
            face = torch.where(better, previous.face, face)
            uv = torch.where(better[:, None], previous.uv.to(x.dtype), uv)
            seeded = torch.nonzero(~better).squeeze(1)
            if seeded.numel():
                p_s, du_s, dv_s = _evaluate_chunked(
                    surf, x, face[seeded], uv[seeded], chunk, _FIRST
                )
                pos[seeded], du[seeded], dv[seeded] = p_s, du_s, dv_s
                if stale is not None:
                    stale[seeded] = False
            state = _State.from_evaluation(face, uv, pos - pts, du, dv)
            state.stale = stale
        # Near creases and thin parts the distance has several local minima, and the nearest
        # seed may lie on the wrong sheet: a point with one of its nearest seeds on a rival
        # face (another sheet, :func:`_rival_seeds`) is refined from there too, in the same
        # rounds (as extra rows of the state), and the closer result is kept.  A warm start
        # keeps the sheets of the previous foot points (chosen, in a fit, when it started
        # cold).  Rivals in warm starts too (where the tessellation seed beat the previous foot
        # point) lowered fandisk's fit further (500 faces, 4.47e-4 → 4.17e-4 after 8
        # iterations) but stalled fits of open, folded sheets: the bunny's ear_back scan, 2,000
        # faces, stopped after 7 iterations at 1.22e-3 instead of 9.1e-4, points switching
        # sheets between iterations.
        n = len(pts)
        chosen = torch.zeros(0, dtype=torch.int64, device=x.device)
        if previous is None:
            rival = _rival_seeds(surf, x, face.cpu().numpy(), seed_face[idx_k])
            rows = np.flatnonzero(rival >= 0)
            chosen = torch.from_numpy(rows).to(x.device)
        if chosen.numel():
            r_idx = idx_k[rows, rival[rows]]
            other = _State.start(
                surf,
                x,
                pts[chosen],
                torch.from_numpy(seed_face[r_idx]).to(x.device),
                torch.from_numpy(seed_uv[r_idx]).to(x.device, x.dtype),
                chunk,
            )
            state = _State.concat(state, other)
            pts = torch.cat([pts, pts[chosen]])
        _refine(state, surf, x, pts, iterations, tolerance, chunk, int(unconverged * len(pts)))
        if chosen.numel():
            main_sq = (state.residual[chosen] ** 2).sum(1)
            rival_sq = (state.residual[n:] ** 2).sum(1)
            state = state.keep_closer(n, chosen, rival_sq < main_sq)
            pts = pts[:n]
        state.refresh_stale(surf, x, chunk)
        face, uv, converged = state.face, state.uv, state.converged
        position, normal = state.residual + pts, _tangent_normals(surf, x, state, chunk)
        return FootPoints(
            face=face,
            uv=uv,
            position=position,
            normal=normal,
            distance=(position - pts).norm(dim=1),
            converged=converged,
            du=state.du,
            dv=state.dv,
        )


def _can_reuse(previous: FootPoints, basis: sp.csr_matrix | None, x: torch.Tensor) -> bool:
    """Whether a warm start can take ``previous``'s positions from ``basis`` and its stored
    derivatives (see :func:`foot_points`' ``previous_basis``)."""
    if basis is None or previous.du is None or previous.dv is None or x.device.type != "cpu":
        return False
    expected = (len(previous.face), len(x))
    if basis.shape != expected:
        raise ValueError(
            f"previous_basis must be (points, vertices) = {expected}, got {basis.shape}"
        )
    return True


def _refine(
    state: _State,
    surf: LoopSurface,
    x: torch.Tensor,
    pts: torch.Tensor,
    iterations: int,
    tolerance: float,
    chunk: int,
    leave: int = 0,
) -> None:
    """Damped Gauss–Newton (then Newton) rounds on ``state`` until at most ``leave`` points
    are unconverged or ``iterations`` rounds are done."""
    for it in range(iterations):
        active = torch.nonzero(~state.converged).squeeze(1)
        if active.numel() <= leave:
            break
        # Points still moving after a few rounds, or the last few per cent of them, take
        # Newton steps (exact second derivatives): Gauss–Newton converges only linearly where
        # the distance is not small against the curvature radius, and such points took half
        # of a warm start's rounds on the bunny scan.
        newton = it >= _NEWTON_AFTER or active.numel() <= _NEWTON_FRACTION * len(state.face)
        for start in range(0, active.numel(), chunk):
            state.step(surf, x, pts, active[start : start + chunk], tolerance, newton)


def _tangent_normals(surf: LoopSurface, x: torch.Tensor, state: _State, chunk: int) -> torch.Tensor:
    """``(N, 3)`` unit normals ``du × dv / |du × dv|`` at the state's points, from the first
    derivatives it holds (the state's residual is the position, relative to the data point, of
    the same evaluation): a 30k-point evaluation less per call.  Where the cross product
    vanishes (a point at an extraordinary vertex, whose parametric derivatives degenerate)
    the normal is evaluated (:meth:`loopdiff.LoopSurface.evaluate` takes it from scaled
    derivatives there)."""
    cross = torch.linalg.cross(state.du, state.dv, dim=1)
    size = cross.norm(dim=1)
    scale = state.du.norm(dim=1) * state.dv.norm(dim=1)
    normal = cross / torch.clamp(size, min=torch.finfo(x.dtype).tiny)[:, None]
    degenerate = torch.nonzero(~(size > 1e-9 * scale)).squeeze(1)
    if degenerate.numel():
        (normal[degenerate],) = _evaluate_chunked(
            surf, x, state.face[degenerate], state.uv[degenerate], chunk, ("normal",)
        )
    return normal


#: Nearest seeds searched for a rival start on another part of the surface.
_RIVAL_SEEDS = 8
_RIVAL_ANGLE = 30.0


def _rival_seeds(
    surf: LoopSurface, x: torch.Tensor, start_face: np.ndarray, near_faces: np.ndarray
) -> np.ndarray:
    """``(N,)`` column of ``near_faces`` ``(N, k)`` (faces of each point's ``k`` nearest seeds,
    nearest first) holding the first rival of ``start_face``, or -1.  A rival shares no vertex
    with the start face, or one vertex and a control-face normal more than
    ``_RIVAL_ANGLE`` apart (another sheet meeting there: a crease, a thin part)."""
    corners = surf.faces
    a = corners[start_face][:, None, :, None]  # (N, 1, 3, 1)
    b = corners[near_faces][:, :, None, :]  # (N, k, 1, 3)
    shared = (a == b).any(axis=3).sum(axis=2)  # (N, k)
    tri = x.detach().cpu().numpy()[corners]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    cos = np.einsum("nd,nkd->nk", n[start_face], n[near_faces])
    apart = (shared == 0) | ((shared == 1) & (cos < np.cos(np.radians(_RIVAL_ANGLE))))
    return np.where(apart.any(axis=1), apart.argmax(axis=1), -1)


def _seed_parameters(surf: LoopSurface, level: int) -> tuple[np.ndarray, np.ndarray]:
    """``(face, uv)`` of the centroid of every triangle of the ``level`` tessellation."""
    centroid = face_centroids(level)
    return (
        np.repeat(np.arange(surf.num_faces), len(centroid)),
        np.tile(centroid, (surf.num_faces, 1)),
    )


#: Newton rounds (second derivatives: 30k points 64–70 ms instead of 55–63 ms to evaluate) once at
#: most this fraction of the points still moves, or after ``_NEWTON_AFTER`` rounds.  Warm start
#: on the bunny scan (30k points, 2,000 faces; with the seed map below): 0.50–0.52 s instead of
#: 0.58–0.63 s, and 100 % converged instead of 98.4 %; points halfway to the centre of a
#: sphere-like surface: 99.9 % converged in the 16 rounds instead of 2 %.
_NEWTON_FRACTION = 0.05
_NEWTON_AFTER = 4
#: Seed maps kept per surface: at most this many seeds (the map has ~14 nonzeros per seed).
_SEED_CACHE_LIMIT = 1 << 20
_SEED_MAPS: weakref.WeakKeyDictionary[LoopSurface, dict[int, sp.csr_matrix]] = (
    weakref.WeakKeyDictionary()
)


def _seed_samples(
    surf: LoopSurface, x: torch.Tensor, level: int, chunk: int
) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """Limit positions at the seeds (the centroids of the ``level`` tessellation's triangles:
    interior parameters, so that first steps do not start on an edge or at a vertex).

    The seeds' parameters do not change during a fit, so their linear map ``W`` (seeds ×
    vertices) is built once per surface and level and each call is one sparse product: on the
    bunny scan (2,000 faces, 128k seeds) 4 ms instead of 100 ms of evaluation.
    """
    seed_face, seed_uv = _seed_parameters(surf, level)
    if x.device.type != "cpu" or (matrix := seed_map(surf, level)) is None:
        (samples,) = _evaluate_chunked(
            surf,
            x,
            torch.from_numpy(seed_face).to(x.device),
            torch.from_numpy(seed_uv).to(x.device, x.dtype),
            chunk,
            ("position",),
        )
        return samples, seed_face, seed_uv
    samples = torch.from_numpy(matrix @ x.numpy().astype(np.float64)).to(x.dtype)
    return samples, seed_face, seed_uv


def seed_map(surf: LoopSurface, level: int = SEED_LEVEL) -> sp.csr_matrix | None:
    """The sparse map (seeds × vertices) from control points to the limit positions of the
    tessellation seeds of :func:`foot_points` (``seed_level``), built on first use and kept
    with the surface; None where there would be more than ``_SEED_CACHE_LIMIT`` seeds (they
    are evaluated instead).  A fit builds it with the surface's other tables before its clock
    starts (bunny scan, 2,000 faces: 0.3 s)."""
    if surf.num_faces * 4**level > _SEED_CACHE_LIMIT:
        return None
    maps = _SEED_MAPS.setdefault(surf, {})
    if level not in maps:
        seed_face, seed_uv = _seed_parameters(surf, level)
        maps[level] = surf.basis_map(torch.from_numpy(seed_face), torch.from_numpy(seed_uv)).matrix
    return maps[level]


def _evaluate_chunked(
    surf: LoopSurface,
    x: torch.Tensor,
    face: torch.Tensor,
    uv: torch.Tensor,
    chunk: int,
    fields: tuple[str, ...],
) -> list[torch.Tensor]:
    """The :class:`loopdiff.LimitEvaluation` ``fields`` (``"position"``, ``"du"``, ``"dv"``,
    ``"normal"``), each ``(N, 3)``, evaluated ``chunk`` points at a time."""
    order = 0 if fields == ("position",) else 1
    parts: list[list[torch.Tensor]] = [[] for _ in fields]
    for s in range(0, face.numel(), chunk):
        r = surf.evaluate(
            x, face[s : s + chunk], uv[s : s + chunk], order=order, normal="normal" in fields
        )
        for out, name in zip(parts, fields, strict=True):
            out.append(getattr(r, name))
    return [torch.cat(p) for p in parts]


@dataclass
class _State:
    """Per-point Levenberg–Marquardt state: the last accepted parameters and their residual."""

    face: torch.Tensor
    uv: torch.Tensor
    residual: torch.Tensor  # x − p at the accepted parameters
    du: torch.Tensor
    dv: torch.Tensor
    damping: torch.Tensor  # relative to the mean diagonal of JᵀJ
    entered: torch.Tensor  # edge through which the face was entered, or -1
    converged: torch.Tensor
    # (x_uu, x_uv, x_vv), each (N, 3), at the accepted parameters where ``second`` is True
    hessian: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
    second: torch.Tensor | None = None
    # (N,) bool: du, dv are of the surface before the last step (a warm start's reused ones,
    # :func:`foot_points`' ``previous_basis``), so a small step there proves nothing yet
    stale: torch.Tensor | None = None

    @classmethod
    def start(cls, surf, x, pts, face, uv, chunk):
        pos, du, dv = _evaluate_chunked(surf, x, face, uv, chunk, _FIRST)
        return cls.from_evaluation(face, uv, pos - pts, du, dv)

    @classmethod
    def from_evaluation(cls, face, uv, residual, du, dv):
        n = face.numel()
        return cls(
            face.clone(),
            uv.clone(),
            residual,
            du,
            dv,
            torch.full((n,), 1e-6, dtype=uv.dtype, device=uv.device),
            torch.full((n,), -1, dtype=torch.int64, device=uv.device),
            torch.zeros(n, dtype=torch.bool, device=uv.device),
        )

    _ROWS = ("face", "uv", "residual", "du", "dv", "damping", "entered", "converged")

    @classmethod
    def _of(cls, rows: list[torch.Tensor]) -> _State:
        """A state from its per-point tensors in ``_ROWS`` order (no second derivatives)."""
        face, uv, residual, du, dv, damping, entered, converged = rows
        return cls(face, uv, residual, du, dv, damping, entered, converged)

    @classmethod
    def concat(cls, a: _State, b: _State) -> _State:
        """The rows of ``a`` then those of ``b`` (second derivatives dropped)."""
        return cls._of([torch.cat([getattr(a, k), getattr(b, k)]) for k in cls._ROWS])

    def keep_closer(self, n: int, rows: torch.Tensor, take: torch.Tensor) -> _State:
        """The first ``n`` rows, where ``take`` with rows ``n + i`` put in place of ``rows[i]``
        (the rival refinements of :func:`foot_points`)."""
        out = self._of([getattr(self, k)[:n].clone() for k in self._ROWS])
        for k in self._ROWS:
            getattr(out, k)[rows[take]] = getattr(self, k)[n:][take]
        return out

    def step(self, surf, x, pts, sel, tolerance, newton=False):
        """One damped step for points ``sel``; accepted only if the distance decreases.

        A point whose step is below ``tolerance`` is converged before it is taken: the step
        comes from the stored residual and derivatives, so confirming convergence costs no
        evaluation (it took one round of evaluations per point, ~a quarter of a warm start).
        With ``newton`` the step uses the Hessian of the squared distance where it is positive
        definite (Gauss–Newton elsewhere).
        """
        if newton:
            self._ensure_second(surf, x, sel)
            step = self._newton_step(sel, x.dtype)
        else:
            step = self._gauss_newton_step(sel, x.dtype)
        tiny = step.abs().max(1).values < tolerance
        if self.stale is not None:
            tiny &= ~self.stale[sel]
        if bool(tiny.any()):
            self.converged[sel[tiny]] = True
            sel, step = sel[~tiny], step[~tiny]
            if sel.numel() == 0:
                return
        res, ju, jv = self.residual[sel], self.du[sel], self.dv[sel]
        norm = step.abs().sum(1, keepdim=True)  # trust region: at most half a face per step
        step = step * torch.clamp(0.5 / torch.clamp(norm, min=1e-300), max=1.0)
        # The step restricted to the edge the point entered by, for when it must slide along
        # it: a one-dimensional Gauss-Newton step in that direction (projecting the free step
        # would keep only its small tangential part and crawl along boundaries).
        entered = self.entered[sel]
        d = _EDGE_DIR.to(x.device, x.dtype)[torch.clamp(entered, min=0)]
        jd = ju * d[:, :1] + jv * d[:, 1:]
        hd = (jd * jd).sum(1) * (1.0 + self.damping[sel]) + torch.finfo(x.dtype).tiny
        slide = d * (-(jd * res).sum(1) / hd)[:, None]
        slide = slide * torch.clamp(
            0.5 / torch.clamp(slide.abs().sum(1, keepdim=True), min=1e-300), max=1.0
        )
        face, uv, entered, crossed = _move(surf, self.face[sel], self.uv[sel], step, entered, slide)
        r = surf.evaluate(x, face, uv, order=2 if newton else 1, normal=False)
        new_res = r.position - pts[sel]
        # A crossing does not move the point (same point, other face): always take it.
        better = ((new_res * new_res).sum(1) <= (res * res).sum(1)) | crossed
        self.face[sel] = torch.where(better, face, self.face[sel])
        self.uv[sel] = torch.where(better[:, None], uv, self.uv[sel])
        self.residual[sel] = torch.where(better[:, None], new_res, res)
        self.du[sel] = torch.where(better[:, None], r.du, ju)
        self.dv[sel] = torch.where(better[:, None], r.dv, jv)
        self.entered[sel] = torch.where(better, entered, self.entered[sel])
        if self.stale is not None:
            self.stale[sel] &= ~better
        if newton:
            assert self.hessian is not None and self.second is not None
            for stored, new_d in zip(self.hessian, (r.duu, r.duv, r.dvv), strict=True):
                stored[sel] = torch.where(better[:, None], new_d, stored[sel])
        elif self.second is not None:
            self.second[sel] &= ~better
        self.damping[sel] = torch.where(
            better, self.damping[sel] * 0.3, self.damping[sel] * 10.0
        ).clamp(1e-9, 1e9)
        old2, new2 = (res * res).sum(1), (new_res * new_res).sum(1)
        stalled = better & ~crossed & (old2 - new2 <= 1e-14 * old2)
        self.converged[sel] = stalled | (self.damping[sel] >= 1e9)

    def _ensure_second(self, surf, x, sel):
        """Second derivatives at the accepted parameters of points ``sel``."""
        if self.hessian is None or self.second is None:
            self.hessian = tuple(torch.zeros_like(self.du) for _ in range(3))  # type: ignore[assignment]
            self.second = torch.zeros_like(self.converged)
        need = sel[~self.second[sel]]
        if need.numel():
            r = surf.evaluate(x, self.face[need], self.uv[need], order=2, normal=False)
            for stored, d in zip(self.hessian, (r.duu, r.duv, r.dvv), strict=True):
                stored[need] = d
            self.second[need] = True
            if self.stale is not None:  # the same evaluation gives the current Jacobian
                self.du[need], self.dv[need] = r.du, r.dv
                self.stale[need] = False

    def refresh_stale(self, surf, x, chunk):
        """Evaluate the first derivatives of points that never took a step after a warm start
        reused older ones (rare: every step that lowers the distance evaluates them), so that
        the normals come from this surface."""
        if self.stale is None:
            return
        need = torch.nonzero(self.stale).squeeze(1)
        if need.numel():
            _, du, dv = _evaluate_chunked(surf, x, self.face[need], self.uv[need], chunk, _FIRST)
            self.du[need], self.dv[need] = du, dv
            self.stale[need] = False

    def _newton_step(self, sel, dtype):
        """``(P, 2)`` damped Newton step on ``½|x − p|²``: Hessian ``JᵀJ + Σ r·x_ij``, or
        ``JᵀJ`` where that is not positive definite (a point beyond a centre of curvature).

        (Keeping only the residual's normal part in the curvature term, exact at the foot point,
        converged 90.9 % instead of 89.4 % of 30,000 points in 16 rounds on a mesh with fans of
        valence 66, but a cold start of the bunny scan's 362k points took 17 s instead of 4.5 s.)"""
        assert self.hessian is not None
        res, ju, jv = self.residual[sel], self.du[sel], self.dv[sel]
        duu, duv, dvv = (h[sel] for h in self.hessian)
        a, b, c = (ju * ju).sum(1), (ju * jv).sum(1), (jv * jv).sum(1)
        ha, hb, hc = a + (res * duu).sum(1), b + (res * duv).sum(1), c + (res * dvv).sum(1)
        definite = (ha > 0) & (ha * hc - hb * hb > 1e-3 * (a * c - b * b))
        a = torch.where(definite, ha, a)
        b = torch.where(definite, hb, b)
        c = torch.where(definite, hc, c)
        gu, gv = (ju * res).sum(1), (jv * res).sum(1)
        mu = self.damping[sel] * 0.5 * (a + c) + torch.finfo(dtype).tiny
        a, c = a + mu, c + mu
        det = a * c - b * b
        return torch.stack([-(c * gu - b * gv) / det, -(a * gv - b * gu) / det], 1)

    def _gauss_newton_step(self, sel, dtype):
        """``(P, 2)`` damped Gauss–Newton step ``−(JᵀJ + μ I)⁻¹ Jᵀ r`` of points ``sel``."""
        res, ju, jv = self.residual[sel], self.du[sel], self.dv[sel]
        a, b, c = (ju * ju).sum(1), (ju * jv).sum(1), (jv * jv).sum(1)
        gu, gv = (ju * res).sum(1), (jv * res).sum(1)
        mu = self.damping[sel] * 0.5 * (a + c) + torch.finfo(dtype).tiny
        a, c = a + mu, c + mu
        det = a * c - b * b
        return torch.stack([-(c * gu - b * gv) / det, -(a * gv - b * gu) / det], 1)


def _move(surf, face, uv, step, entered, slide_step):
    """Apply a parameter step, stopping at an edge or crossing it into the neighbouring face.

    ``entered`` is the edge (0, 1, 2) through which each point entered its face (or that it
    lies on, for an open boundary), or -1.  A step that wants to leave at once through that same
    edge takes ``slide_step`` (along the edge) instead: the two faces' parametrizations disagree
    about the transverse direction near the foot point, and a boundary edge has nothing behind.

    Returns ``(face, uv, entered, crossed)``.
    """
    device, dtype = uv.device, uv.dtype
    alpha, edge = _exit(uv, step)
    on_edge = 1e-12  # parameters this close to an edge are on it
    slide = (alpha <= on_edge) & (edge == entered)
    if bool(slide.any()):
        step = torch.where(slide[:, None], slide_step, step)
        alpha, edge = _exit(uv, step)
    leaves = alpha < 1
    new_uv = uv + torch.clamp(alpha, 0.0, 1.0)[:, None] * step
    # Points stopped at an edge are put exactly on it.
    hit = leaves & ~(alpha <= on_edge)
    zero = torch.zeros_like(new_uv[:, 0])
    new_uv = torch.where((hit & (edge == 0))[:, None], torch.stack([new_uv[:, 0], zero], 1), new_uv)
    new_uv = torch.where((hit & (edge == 2))[:, None], torch.stack([zero, new_uv[:, 1]], 1), new_uv)
    new_uv = torch.where((hit & (edge == 1))[:, None], new_uv / new_uv.sum(1, keepdim=True), new_uv)
    new_face = face.clone()
    new_entered = torch.where(hit, entered, torch.full_like(entered, -1))
    # Cross only from the edge itself: a step that reaches an edge stops there first.  On an
    # open mesh a boundary edge has no face behind it: the foot point stays on the boundary
    # curve and later steps slide along it (as if it had entered through that edge).
    cross = leaves & (alpha <= on_edge)
    at_edge = cross  # reported as "crossed": the point changed edge state, it has not stalled
    if bool(cross.any()):
        he = 3 * face + torch.clamp(edge, min=0)
        open_edge = cross & (torch.from_numpy(surf.topology.twin).to(device)[he] < 0)
        new_entered = torch.where(open_edge, edge, new_entered)
        cross = cross & ~open_edge
    if bool(cross.any()):
        sel = torch.nonzero(cross).squeeze(1)
        k = edge[sel]
        start = _EDGE_START.to(device, dtype)
        direction = _EDGE_DIR.to(device, dtype)
        s = ((new_uv[sel] - start[k]) * direction[k]).sum(1) / (direction[k] ** 2).sum(1)
        s = torch.clamp(s, 0.0, 1.0)
        twin = torch.from_numpy(surf.topology.twin).to(device)[3 * face[sel] + k]
        nk = twin % 3
        new_face[sel] = twin // 3
        new_uv[sel] = start[nk] + (1.0 - s)[:, None] * direction[nk]  # the twin runs backwards
        new_entered[sel] = nk
    new_uv = torch.clamp(new_uv, min=0.0)
    over = new_uv.sum(1) > 1
    new_uv = torch.where(over[:, None], new_uv / new_uv.sum(1, keepdim=True), new_uv)
    return new_face, new_uv, new_entered, at_edge


def _exit(uv: torch.Tensor, step: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Largest ``alpha`` in [0, 1] (inf if never) keeping ``uv + alpha step`` in the triangle,
    and the edge it leaves through (0: v = 0, 1: u + v = 1, 2: u = 0)."""
    u, v = uv[:, 0], uv[:, 1]
    su, sv = step[:, 0], step[:, 1]
    inf = torch.full_like(u, float("inf"))
    a_u = torch.where(su < 0, -u / torch.where(su < 0, su, -1.0), inf)
    a_v = torch.where(sv < 0, -v / torch.where(sv < 0, sv, -1.0), inf)
    sw = su + sv
    a_w = torch.where(sw > 0, (1 - u - v) / torch.where(sw > 0, sw, 1.0), inf)
    return torch.stack([a_v, a_w, a_u], 1).min(1)
