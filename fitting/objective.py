"""The fitting objective for fixed foot points: a stack of terms, each linear in the vertices.

With the foot points ``(f_i, u_i, v_i)`` fixed, every limit quantity is ``W · X``, so each term
below is ``A X − b`` for a sparse ``A``; an outer loop recomputes the foot points ("parameter
correction").  Terms (Marinov & Kobbelt 2005; Cheng, Wang, Pottmann et al. 2004):

* **tangent distance** ``n_iᵀ (x(f_i, u_i, v_i) − p_i)`` with the foot-point normal ``n_i``
  fixed: point-to-plane, Gauss–Newton-like convergence.
* **point distance** ``x(f_i, u_i, v_i) − p_i`` with a small weight: keeps the tangential
  parametrization from drifting (pure point-to-plane lets the surface slide along itself).
* **two-sided**: limit-surface samples to their nearest data points, against folds and against
  the surface bridging over what is not there; robustly weighted so that holes in the scan (where
  the nearest data point is far) do not pull the surface.
* **thin plate**: ``x_uu, √2 x_uv, x_vv`` of the limit surface at quadrature points, from the
  exact second derivatives.
* **Laplacian**: umbrella operator of the control mesh (optional).

Robust weights (Huber or Cauchy on the distance, scale from the median absolute distance) are
recomputed with the foot points (iteratively reweighted least squares).  All residuals are
divided by the data's bounding-box diagonal, so weights are scale-free.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import torch
from scipy.spatial import cKDTree

from loopdiff import LoopSurface
from loopdiff.tessellate import face_centroids

from .ell import bucket_rows
from .projection import FootPoints

__all__ = [
    "ROBUST_LOSSES",
    "FitWeights",
    "LinearTerms",
    "build_terms",
    "distance_normals",
    "proximal_term",
    "robust_weights",
    "thin_plate_rows",
]


@dataclass(frozen=True)
class FitWeights:
    """Relative weights of the objective's terms (dimensionless; defaults scaled to the data).

    Attributes:
        tangent: point-to-plane distance.
        point: point-to-point distance (tangential stabilizer).
        two_sided: surface samples to nearest data points (against folds, outliers and the
            surface bridging over gaps; weighted down where the nearest data point is far).
            Off by default: on the Stanford bunny scan 0.1 cost 13% RMS (1.07e-3 vs 9.5e-4).
        thin_plate: bending energy of the limit surface.
        laplacian: umbrella smoothness of the control mesh.
        robust: ``"cauchy"`` (default; redescending, so outliers lose their influence),
            ``"huber"``, ``"geman-mcclure"`` (Cauchy's weight squared: an outlier's pull falls
            off as ``1/d³`` instead of ``1/d``) or ``None``.  Geman–McClure is not the default
            because it also discounts what the initial mesh lacks: the teapot sampled (500
            faces), whose initial mesh has no spout, fitted 2.1e-3 of the diagonal with it
            against 4.2e-4 with Cauchy (the bunny scan at 2,000 faces: 7.05e-4 against
            7.04e-4).  Isolated stray points are not fitted at all
            (:func:`fitting.outliers.sparse_points`).
        robust_scale: robust threshold as a multiple of the median distance.
        robust_floor: ... but at least this fraction of the data's bounding-box diagonal.  On
            clean data (points sampled from a mesh) the distances are model error, not noise:
            the median shrinks as the fit improves, the threshold with it, and a redescending
            loss then discounts exactly the places the surface fits worst.  100k points sampled
            from meshes, 2,000 faces, RMS of the diagonal without / with this floor: fandisk
            3.0e-4 / 7.9e-5, teapot 1.45e-3 / 2.8e-4, Spot 2.6e-4 / 2.4e-4, the bunny scan
            8.06e-4 / 7.85e-4 (every 10th point); 1e-2 was worse on the teapot (3.9e-4) and
            the scan (7.9e-4).  Outliers (points a few per cent of the diagonal off) keep
            small weights.
    """

    tangent: float = 1.0
    point: float = 0.001
    two_sided: float = 0.0
    thin_plate: float = 2e-6
    laplacian: float = 0.0
    robust: str | None = "cauchy"
    robust_scale: float = 3.0
    robust_floor: float = 3e-3

    def __post_init__(self) -> None:
        # Checked here, not in the fit's first reweighting: a misspelt loss fails at once.
        _check_robust(self.robust)
        for name in ("tangent", "point", "two_sided", "thin_plate", "laplacian", "robust_floor"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"FitWeights.{name} must be finite and >= 0, got {value!r}")
        if not (np.isfinite(self.robust_scale) and self.robust_scale > 0):
            raise ValueError(f"FitWeights.robust_scale must be > 0, got {self.robust_scale!r}")


#: The robust losses of :class:`FitWeights` (``robust``; or None, plain least squares).
ROBUST_LOSSES = ("cauchy", "geman-mcclure", "huber")


def _check_robust(kind: object) -> None:
    if kind is not None and kind not in ROBUST_LOSSES:
        names = ", ".join(repr(k) for k in ROBUST_LOSSES)
        raise ValueError(f"robust must be one of {names} or None, got {kind!r}")


@dataclass
class LinearTerms:
    """``residual(X) = concat_t sqrt(weight_t) * (A_t X − b_t) / diag`` in ELL (padded) form.

    Each term has ``index (R, K)``, ``value (R, K)`` (rows of ``A`` over the vertices), a
    ``target (R, 3)`` and, for point-to-plane terms, ``normal (R, 3)`` (the residual is then
    ``normal · (A X − target)``), plus per-row weights ``(R,)`` that already include the term
    weight, the robust weight and the 1/rows normalization.
    """

    terms: list[dict[str, np.ndarray]]
    diag: float
    _torch_layout: list | None = field(default=None, init=False, repr=False, compare=False)

    def groups(self) -> list[list[dict[str, np.ndarray]]]:
        """Consecutive terms that share their rows of ``A`` (the same ``index`` and ``value``
        arrays: the tangent and point terms at the same foot points), so that a consumer forms
        ``A X`` once per group."""
        out: list[list[dict[str, np.ndarray]]] = []
        for t in self.terms:
            if out and t["index"] is out[-1][0]["index"] and t["value"] is out[-1][0]["value"]:
                out[-1].append(t)
            else:
                out.append([t])
        return out

    def torch_loss(self, x: torch.Tensor) -> torch.Tensor:
        """The objective (sum of squared weighted residuals) for ``x`` ``(V, 3)``, in torch.

        Rows are bucketed by their nonzeros (:mod:`fitting.ell`) and ``A X`` is gathered once
        per group of terms sharing rows; the layout is built on the first call (an optimizer
        calls this many times for the same terms)."""
        if self._torch_layout is None:
            self._torch_layout = [_torch_group(g) for g in self.groups()]
        total = x.new_zeros(())
        for buckets, parts in self._torch_layout:
            ax = torch.cat([(v.to(x.dtype)[:, :, None] * x[i]).sum(1) for i, v in buckets])
            for target, normal, weight in parts:
                diff = (ax - target.to(x.dtype)) / self.diag
                if normal is not None:
                    diff = (diff * normal.to(x.dtype)).sum(1, keepdim=True)
                total = total + (weight.to(x.dtype)[:, None] * diff * diff).sum()
        return total


def _torch_group(group: list[dict[str, np.ndarray]]) -> tuple[list, list]:
    """``(buckets, parts)`` of one group of terms: ``(index, value)`` tensors per bucket and
    ``(target, normal | None, weight)`` per term, rows in bucket order."""
    b = bucket_rows(group[0]["index"], group[0]["value"])
    buckets = [
        (torch.from_numpy(i), torch.from_numpy(v)) for i, v in zip(b.index, b.value, strict=True)
    ]
    parts = [
        (
            torch.from_numpy(b.take(t["target"])),
            torch.from_numpy(b.take(t["normal"])) if "normal" in t else None,
            torch.from_numpy(b.take(t["weight"])),
        )
        for t in group
    ]
    return buckets, parts


def robust_threshold(distance: np.ndarray, scale: float, floor: float = 0.0) -> float:
    """``c = max(scale · median(distance), floor)`` (``floor`` in the distances' units), > 0."""
    return max(scale * float(np.median(distance)), floor, 1e-300)


def robust_weights(
    distance: np.ndarray, kind: str | None, scale: float, floor: float = 0.0
) -> np.ndarray:
    """IRLS weights for distances: Huber ``min(1, c/d)`` or Cauchy ``1/(1 + (d/c)²)``,
    ``c`` = :func:`robust_threshold`."""
    _check_robust(kind)
    if kind is None:
        return np.ones_like(distance)
    c = robust_threshold(distance, scale, floor)
    if kind == "huber":
        return np.minimum(1.0, c / np.maximum(distance, 1e-300))
    if kind == "cauchy":
        return 1.0 / (1.0 + (distance / c) ** 2)
    return 1.0 / (1.0 + (distance / c) ** 2) ** 2  # Geman-McClure


def _ell(w: sp.csr_matrix, width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rows of a CSR matrix (:meth:`LoopSurface.basis_csr`) as padded ``(index, value)``
    arrays of ``width`` columns (default: the longest row, rounded up to a multiple of 4);
    padding has index 0 and value 0."""
    n = w.shape[0]
    counts = np.diff(w.indptr)
    k = int(counts.max()) if counts.size else 1
    k = -(-k // 4) * 4  # round up: fewer distinct shapes for compiled solvers
    if width is not None:
        if width < k:
            raise ValueError(f"row of {k} entries does not fit width {width}")
        k = width
    rows = np.repeat(np.arange(n), counts)
    slot = np.arange(w.nnz) - w.indptr[rows]
    index = np.zeros((n, k), dtype=np.int64)
    value = np.zeros((n, k))
    index[rows, slot] = w.indices
    value[rows, slot] = w.data
    return index, value


def thin_plate_rows(surf: LoopSurface, level: int = 1) -> dict[str, np.ndarray]:
    """Second-derivative rows at the centroids of a level-``level`` split of every face.

    Returns the ELL term of ``(x_uu, √2 x_uv, x_vv)`` stacked (3 rows per quadrature point).
    """
    local = face_centroids(level)
    face = np.repeat(np.arange(surf.num_faces), len(local))
    uv = np.tile(local, (surf.num_faces, 1))
    f_t, uv_t = torch.from_numpy(face), torch.from_numpy(uv)
    blocks = []
    for name, scale in (("duu", 1.0), ("duv", np.sqrt(2.0)), ("dvv", 1.0)):
        # torch's basis, not basis_csr: SciPy drops second-derivative weights that come out
        # exactly zero, so rows of one patch got different supports (x_uu rows of the bunny
        # scan's 2,000 faces: 3,920 instead of 1,994) and the Gauss-Newton solve twice the
        # blocks to multiply (0.06-0.15 s more per iteration).
        w = surf.basis(f_t, uv_t, derivative=name).coalesce()
        rows, cols = w.indices().numpy()
        index, value = _ell(sp.csr_matrix((w.values().numpy(), (rows, cols)), shape=w.shape))
        blocks.append((index, value * scale))
    k = max(b[0].shape[1] for b in blocks)
    index = np.concatenate([np.pad(b[0], ((0, 0), (0, k - b[0].shape[1]))) for b in blocks])
    value = np.concatenate([np.pad(b[1], ((0, 0), (0, k - b[1].shape[1]))) for b in blocks])
    return {"index": index, "value": value, "target": np.zeros((len(index), 3))}


def laplacian_rows(surf: LoopSurface) -> dict[str, np.ndarray]:
    """Umbrella operator rows ``x_i − mean(one-ring)`` of the control mesh."""
    topo = surf.topology
    n = topo.valence
    rows = np.repeat(np.arange(topo.num_vertices), n)
    m = sp.csr_matrix(
        (np.repeat(-1.0 / np.maximum(n, 1), n), (rows, topo.ring)),
        shape=(topo.num_vertices, topo.num_vertices),
    ) + sp.identity(topo.num_vertices)
    m = m.tocsr()
    m.sum_duplicates()
    m.sort_indices()
    index, value = _ell(m)
    return {"index": index, "value": value, "target": np.zeros((len(index), 3))}


#: A foot point whose residual makes a larger angle than this (cosine) with the surface normal
#: lies on the surface's boundary (or has not converged): its distance is linearized along the
#: residual instead of the normal.
_NORMAL_COSINE = 0.99
#: ... where it lies farther past the boundary than this many median distances.  Open patch of
#: tests/test_fit_points.py (noise σ = 1e-3 of the diagonal), fitted limit surface to the true
#: one, RMS / max: 7.0e-5 / 3.6e-4 with the normal everywhere and with 5 or 8 medians, 1.8e-4 /
#: 2.8e-3 with the robust threshold (3e-3 of the diagonal: the boundary grew out to the noise),
#: 3.0e-4 / 4.6e-3 with any residual; the single range scan bun000 (2,000 faces, RMS of all
#: points): 7.2e-4 with the normal everywhere, 3.4e-4 (robust threshold), 3.6e-4 (8), 5.1e-4
#: (5: fits of open sheets vary by this much from small changes).
_BOUNDARY_REACH = 8.0


def distance_normals(foot: FootPoints, points: np.ndarray, reach: float) -> np.ndarray:
    """``(N, 3)`` unit directions along which the point-to-surface distances are linearized.

    The gradient of ``|x − p|`` at the foot point is the unit residual ``(x − p) / |x − p|``.
    Inside the surface the residual is along the normal, and the normal (defined also where the
    point lies on the surface) is used.  A point beyond an open surface's boundary has its foot
    point on the boundary curve and a residual nearly *tangent* to the surface: the normal would
    make its tangent-distance row zero, and only the small point-to-point weight would pull the
    boundary towards it.  There the unit residual is used (signed like the normal), where its
    tangential part exceeds ``reach``: :func:`build_terms` passes a few times the median
    distance, so that noise carrying points just past a boundary that is right does not pull it
    outwards (which a fit of the true distance would do, by about the noise), while a boundary
    that falls short of the data by more is pulled to it.  A point on the surface has no
    residual direction; it keeps the normal too (``reach > 0``).
    """
    return _linearization(foot, points, reach)[0]


def _linearization(
    foot: FootPoints, points: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(directions, off, along)``: :func:`distance_normals`' directions, the ``(N,)`` mask of
    the points linearized along their residual (beyond an open boundary) and the residuals'
    ``(N,)`` signed parts along the surface normal."""
    normal = foot.normal.numpy()
    res = foot.position.numpy() - points
    length = np.linalg.norm(res, axis=1)
    along = np.einsum("ij,ij->i", res, normal)
    tangential = np.sqrt(np.maximum(length**2 - along**2, 0.0))
    off = (np.abs(along) < _NORMAL_COSINE * length) & (tangential > reach)
    if not off.any():
        return normal, off, along
    out = normal.copy()
    sign = np.where(along[off] < 0, -1.0, 1.0)
    out[off] = res[off] * (sign / length[off])[:, None]
    return out, off, along


def _boundary_reach(dist: np.ndarray, diag: float) -> float:
    """How far past a boundary (tangentially) a point must be to pull it: ``_BOUNDARY_REACH``
    times the median distance (beyond the noise's tail: the median of ``|N(0, σ)|`` is 0.67 σ)."""
    return max(_BOUNDARY_REACH * float(np.median(dist)), 1e-9 * diag)


def basis_width(surf: LoopSurface) -> int:
    """Most nonzeros of any row of :meth:`LoopSurface.basis` on this mesh (one probe point per
    leaf patch, at its centre), rounded up to a multiple of 4: a fixed padded width keeps the
    shapes of compiled solvers constant across outer iterations."""
    face, uv = surf.layout.leaf_probes()
    w = surf.basis_csr(torch.from_numpy(face), torch.from_numpy(uv))
    counts = np.diff(w.indptr)
    return -(-int(counts.max()) // 4) * 4 + 4  # a margin: rows vary a little inside a patch


def build_terms(
    surf: LoopSurface,
    vertices: torch.Tensor,
    points: np.ndarray,
    foot: FootPoints,
    weights: FitWeights,
    diag: float,
    *,
    data_tree: cKDTree | None = None,
    smooth_rows: dict[str, np.ndarray] | None = None,
    laplacian: dict[str, np.ndarray] | None = None,
    samples: tuple[np.ndarray, np.ndarray] | None = None,
    width: int | None = None,
    basis: sp.csr_matrix | None = None,
) -> LinearTerms:
    """Assemble the objective's linear terms for the current foot points.

    ``basis``: the ``(N, V)`` position basis at the foot points
    (:meth:`loopdiff.LoopSurface.basis_csr` of ``foot.face, foot.uv``) where the caller has
    built it (a fit keeps it for the next warm start of its foot points); built here otherwise.
    """
    n = len(points)
    dist = foot.distance.numpy()
    directions, off, along = _linearization(foot, points, _boundary_reach(dist, diag))
    # Points beyond an open boundary are robust-weighted by their residual's part along the
    # normal only: their tangential distance says how far the boundary falls short of the
    # data, not that they are outliers.  Weighted by their full distance, the data beyond a
    # boundary that fell short lost its pull (bun180 at 1,000 faces: those 0.6 % of the points
    # a few per cent of the diagonal away, Cauchy weights ~0.01), and the boundary stayed short.
    rob = robust_weights(
        np.where(off, np.abs(along), dist),
        weights.robust,
        weights.robust_scale,
        weights.robust_floor * diag,
    )
    if basis is None:
        basis = surf.basis_csr(foot.face, foot.uv)
    index, value = _ell(basis, width)
    terms = []
    if weights.tangent:
        terms.append(
            {
                "index": index,
                "value": value,
                "target": points,
                "normal": directions,
                "weight": weights.tangent * rob / n,
            }
        )
    if weights.point:
        terms.append(
            {"index": index, "value": value, "target": points, "weight": weights.point * rob / n}
        )
    if weights.two_sided and samples is not None and data_tree is not None:
        s_face, s_uv = samples
        s_index, s_value = _ell(
            surf.basis_csr(torch.from_numpy(s_face), torch.from_numpy(s_uv)), width
        )
        pos = surf(vertices.detach(), torch.from_numpy(s_face), torch.from_numpy(s_uv)).numpy()
        d, nearest = data_tree.query(pos, workers=-1)
        # Robust with the *data* distance scale: where the scan has a hole the nearest point is
        # far and its weight vanishes, so the surface is not pulled across the hole.
        c = robust_threshold(dist, weights.robust_scale, weights.robust_floor * diag)
        w2 = 1.0 / (1.0 + (d / c) ** 2)
        terms.append(
            {
                "index": s_index,
                "value": s_value,
                "target": points[nearest],
                "weight": weights.two_sided * w2 / len(s_face),
            }
        )
    if weights.thin_plate and smooth_rows is not None:
        q = len(smooth_rows["index"])
        terms.append({**smooth_rows, "weight": np.full(q, weights.thin_plate / q * 3.0)})
    if weights.laplacian and laplacian is not None:
        v = len(laplacian["index"])
        terms.append({**laplacian, "weight": np.full(v, weights.laplacian / v)})
    return LinearTerms(terms=terms, diag=diag)


def vertex_sums(
    index: np.ndarray, value: np.ndarray, columns: np.ndarray, num_vertices: int
) -> np.ndarray:
    """``(V, C)`` sums over each vertex's entries of padded rows ``(index, value)`` (each
    ``(R, K)``) of ``a² c``: the entry's squared value times its row's ``columns`` ``(R, C)``
    (row weights, or weights times products of normal components).  The per-vertex stiffness
    ``Σ w a²`` of :func:`proximal_term` and the diagonal blocks of ``JᵀJ`` of
    :func:`fitting.lm.solve_lm`'s preconditioner.

    One sparse product ``Sᵀ C`` with ``S`` the rows' squared values (``R × V``): the padded
    entries hold zeros, so ``S`` needs no sorting (bunny scan, 2,000 faces, the preconditioner's
    blocks: 7 ms instead of 25 ms with a bincount per term and block entry).
    """
    rows, width = index.shape
    squares = sp.csr_matrix(
        (np.square(value).ravel(), index.ravel(), np.arange(rows + 1) * width),
        shape=(rows, num_vertices),
    )
    return np.asarray(squares.T @ columns)


def proximal_term(terms: LinearTerms, vertices: np.ndarray, scale: float) -> dict[str, np.ndarray]:
    """Rows ``x_v − x_v⁰`` for every control vertex, weighted ``scale`` times the median
    per-vertex stiffness of the foot points' rows: the damping of a Gauss–Newton step.

    The point-to-point weight damps the step only where the surface has data
    (:func:`fitting.points._adapt_damping`).  A vertex that no data point sees (beyond an open
    scan's edge, over a hole) is held by the thin plate alone, and an undamped step moved such
    vertices half a face and back from one iteration to the next: the surface's flaps beyond
    the data swung, with them the foot points of the points near the edge, and the RMS of
    single range scans rose every other iteration (bun180 at 1,000 faces: 1.11e-3, 1.96e-3,
    7.8e-4, 1.44e-3 of the diagonal).  One absolute weight for every vertex is small against
    the rows of a vertex that many points see (along the surface normal, where they hold it)
    and dominates where none do.  Along the surface, where only the point-to-point weight
    holds a seen vertex, it adds to that damping: :func:`fitting.points.fit_points` lowers
    ``scale`` as the steps keep succeeding (to 1e-4, of the order of that weight's floor).

    Args:
        terms: the objective's terms; the stiffness is that of its first group of rows (the
            foot points'): ``Σ w a²`` over each vertex's entries.
        vertices: ``(V, 3)`` the current control points (the rows' target).
        scale: weight relative to the median stiffness of the vertices that have any.

    Returns:
        A term for :class:`LinearTerms` (``index``/``value`` ``(V, 4)``: one entry per row,
        padded to the width the solvers' buckets start at).
    """
    group = terms.groups()[0]
    num_vertices = len(vertices)
    weight_sum = sum(t["weight"] for t in group)[:, None]  # the group's terms share its rows
    stiffness = vertex_sums(group[0]["index"], group[0]["value"], weight_sum, num_vertices)[:, 0]
    seen = stiffness[stiffness > 0]
    weight = scale * (float(np.median(seen)) if seen.size else 1.0)
    rows = np.zeros((num_vertices, 4), dtype=np.int64)
    rows[:, 0] = np.arange(num_vertices)
    value = np.zeros((num_vertices, 4))
    value[:, 0] = 1.0
    return {
        "index": rows,
        "value": value,
        "target": np.array(vertices, dtype=np.float64, copy=True),
        "weight": np.full(num_vertices, weight),
    }
