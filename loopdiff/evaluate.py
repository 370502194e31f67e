"""Weights of the limit surface at ``(face, u, v)``: where a parameter becomes 12 or N+6 weights.

The numbers come from :mod:`loopdiff.boxspline` (regular patches) and :mod:`loopdiff.eigen`
(one extraordinary corner); this module turns them into torch tables for one dtype and device
and evaluates them at many points at once.  All operations are plain differentiable torch ops
in the local parameters, so gradients (of any order) to ``uv`` come from autograd; the
piecewise-constant choices (leaf, tile ``n``, sub-tile ``k``) carry no gradient, as they should.

Near an extraordinary vertex, derivatives in the patch parameters behave like ``(2 λ₁)^n`` and go
to 0 or ∞.  The weights are therefore computed *scaled*: every eigen-term ``μ^m`` is replaced by
``(μ/Λ)^m`` with ``Λ = 1`` for positions and ``Λ = λ₁`` for derivatives (whose eigenvalue-1 term
vanishes exactly and is dropped analytically, not by cancellation).  Normals come from the
scaled first derivatives, so they are exact and finite arbitrarily close to, and at, the
extraordinary vertex; the true derivatives are the scaled ones times ``2^{np} λ₁^m`` (computed
in log space and clamped to the dtype's largest finite value).

At the extraordinary vertex itself the parametric derivatives do not exist for ``N != 6`` (they
vanish for ``N < 6`` and diverge for ``N > 6``).  There ``du`` and ``dv`` are, by convention, the
limit tangents along the face's two edges, ``(2/N) Σ_i cos(2π(i − j)/N) p_i`` (``j = 0`` for
``du``, ``j = 1`` for ``dv``, ring counter-clockwise from the ``u`` edge) — equal to the true
derivative for ``N = 6`` — and second derivatives are zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from . import boxspline
from .eigen import eigenstructure, patch_tables

__all__ = ["GroupTables", "combine", "group_tables", "leaf_weights", "monomials"]

#: Exponent standing in for m = ∞ at the extraordinary vertex itself.
_M_INFINITY = 1.0e6


@dataclass(frozen=True, eq=False)
class GroupTables:
    """Torch tables of one patch group (one valence) for one dtype and device."""

    valence: int
    size: int
    regular: bool
    coeff: torch.Tensor  # regular: (6, 15, 12); irregular: (3, 6, 15, K) in eigen coordinates
    ring_inverse: torch.Tensor | None = None  # (R, R)
    outer_inverse: torch.Tensor | None = None  # (5, 5)
    ring_ratio: torch.Tensor | None = None  # (2, R-1): d_b / Λ for Λ = 1, λ₁
    outer_ratio: torch.Tensor | None = None  # (2, 5)
    const_coupling: torch.Tensor | None = None  # (5,): G[a, 0] / (1 - e_a)
    cross: torch.Tensor | None = None  # (G', 5, R-1): G[a, b] restricted to distinct e values
    cross_ratio: torch.Tensor | None = None  # (2, G', R-1): max(e, d) / Λ
    cross_delta: torch.Tensor | None = None  # (G', R-1): 1 - min/max
    inv_lambda: torch.Tensor | None = None  # (2,): 1/Λ
    log2_subdominant: float = 0.0
    tangents: torch.Tensor | None = None  # (2, K): edge tangents at the extraordinary vertex


def group_tables(valence: int, dtype: torch.dtype, device: torch.device) -> GroupTables:
    """Build the torch tables of a valence group (6 = regular box spline)."""

    def t(x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype, device=device)

    if valence == 6:
        return GroupTables(6, 12, True, t(boxspline.coefficients()))
    es = eigenstructure(valence)
    n, r = valence, valence + 1
    d, e, g = es.ring_eigenvalues, es.outer_eigenvalues, es.coupling
    lams = np.array([1.0, es.subdominant])
    eps = np.unique(e)
    cross = np.stack([np.where((e == ev)[:, None], g[:, 1:], 0.0) for ev in eps])
    big = np.maximum(eps[:, None], d[None, 1:])
    small = np.minimum(eps[:, None], d[None, 1:])
    i = np.arange(n)
    tangents = np.zeros((2, n + 6))
    tangents[0, 1:r] = 2.0 / n * np.cos(2 * np.pi * i / n)
    tangents[1, 1:r] = 2.0 / n * np.cos(2 * np.pi * (i - 1) / n)
    return GroupTables(
        valence=n,
        size=n + 6,
        regular=False,
        coeff=t(patch_tables(es)),
        ring_inverse=t(es.ring_inverse),
        outer_inverse=t(es.outer_inverse),
        ring_ratio=t(d[None, 1:] / lams[:, None]),
        outer_ratio=t(e[None, :] / lams[:, None]),
        const_coupling=t(g[:, 0] / (1.0 - e)),
        cross=t(cross),
        cross_ratio=t(big[None] / lams[:, None, None]),
        cross_delta=t((big - small) / big),
        inv_lambda=t(1.0 / lams),
        log2_subdominant=float(np.log2(es.subdominant)),
        tangents=t(tangents),
    )


def monomials(st: torch.Tensor) -> torch.Tensor:
    """``(P, 15)`` monomials ``s^p t^q`` of :data:`boxspline.MONOMIALS` at ``st`` ``(P, 2)``."""
    s, t = st[:, 0], st[:, 1]
    one = torch.ones_like(s)
    sp_ = [one, s, s * s]
    sp_.append(sp_[2] * s)
    sp_.append(sp_[2] * sp_[2])
    tp = [one, t, t * t]
    tp.append(tp[2] * t)
    tp.append(tp[2] * tp[2])
    return torch.stack([sp_[p] * tp[q] for p, q in boxspline.MONOMIALS], dim=1)


_ORDER = torch.tensor([p + q for p, q in boxspline.DERIVATIVES])


def leaf_weights(
    tab: GroupTables, st: torch.Tensor, rows: list[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights of the patch at local parameters ``st``.

    Args:
        tab: the group's tables.
        st: ``(P, 2)`` local parameters, extraordinary corner (if any) at ``(0, 0)``.
        rows: derivative rows wanted (indices into :data:`boxspline.DERIVATIVES`).

    Returns:
        ``(W, S)``: ``W`` ``(P, len(rows), K)`` true weights; ``S`` ``(P, 2, K)`` first-derivative
        weights scaled by a positive per-point factor (for normals; equal to the true ones on
        regular patches).  ``S`` is computed only if ``rows`` contains both first derivatives.
    """
    if tab.regular:
        w = torch.einsum("pm,dmk->pdk", monomials(st), tab.coeff[rows])
        return w, w[:, [rows.index(1), rows.index(2)]] if 1 in rows and 2 in rows else w[:, :0]
    return _irregular_weights(tab, st, rows)


def _irregular_weights(
    tab: GroupTables, st: torch.Tensor, rows: list[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    p_count = st.shape[0]
    dtype, device = st.dtype, st.device
    sigma = st[:, 0] + st[:, 1]
    at_ev = sigma <= 0
    # Tile n: sigma in [2^-n, 2^{1-n}]; scaling by 2^{n-1} is exact.  Two steps avoid overflowing
    # 2^{n-1} itself for sub-normal sigma.
    _, exponent = torch.frexp(torch.where(at_ev, torch.ones_like(sigma), sigma))
    n = torch.clamp(1 - exponent.to(torch.int64), min=1)
    half = (n - 1) // 2
    f1 = torch.ldexp(torch.ones_like(sigma), half)
    f2 = torch.ldexp(torch.ones_like(sigma), n - 1 - half)
    scaled = st * f1[:, None] * f2[:, None]
    s, t = scaled[:, 0], scaled[:, 1]
    k = torch.where(s >= 0.5, 0, torch.where(t >= 0.5, 2, 1))
    local = torch.where(
        (k == 0)[:, None],
        torch.stack([2 * s - 1, 2 * t], 1),
        torch.where(
            (k == 2)[:, None],
            torch.stack([2 * s, 2 * t - 1], 1),
            torch.stack([1 - 2 * s, 1 - 2 * t], 1),
        ),
    )
    third = torch.full_like(local, 1.0 / 3.0)
    local = torch.where(at_ev[:, None], third, local)
    k = torch.where(at_ev, 1, k)
    m = torch.where(at_ev, torch.full_like(sigma, _M_INFINITY), (n - 1).to(dtype))

    want_normal = 1 in rows and 2 in rows
    all_rows = rows + ([1, 2] if want_normal else [])
    mono = monomials(local)
    phi = mono.new_zeros((p_count, len(all_rows), tab.size))
    for kk in range(3):
        sel = torch.nonzero(k == kk).squeeze(1)
        if sel.numel():
            phi = phi.index_put(
                (sel,), torch.einsum("pm,dmk->pdk", mono[sel], tab.coeff[kk][all_rows])
            )
    order = _ORDER.to(device)[all_rows]
    lam_index = (order > 0).to(torch.int64)  # Λ = 1 for positions, λ₁ for derivatives
    w_scaled = _eigen_combine(tab, phi, m, lam_index)

    # True derivatives: scaled ones times sign_k^p 2^{np} λ₁^m (log space, clamped).
    p_ord = order.to(torch.float64)
    log2f = p_ord[None, :] * n.to(torch.float64)[:, None] + (
        (order > 0).to(torch.float64)[None, :] * m.to(torch.float64)[:, None] * tab.log2_subdominant
    )
    big = float(np.log2(torch.finfo(dtype).max)) - 1.0
    factor = torch.exp2(torch.clamp(log2f, max=big)).to(dtype)
    sign = torch.where((k == 1)[:, None] & (order % 2 == 1)[None, :], -1.0, 1.0).to(dtype)
    factor = factor * sign
    nrow = len(rows)
    w = w_scaled[:, :nrow] * factor[:, :nrow, None]
    if at_ev.any():
        # Conventions at the vertex itself (see the module docstring).
        assert tab.tangents is not None
        conv = torch.zeros((len(rows), tab.size), dtype=dtype, device=device)
        for i, r in enumerate(rows):
            if r in (1, 2):
                conv[i] = tab.tangents[r - 1]
        ev_rows = (order[:nrow] > 0)[None, :, None] & at_ev[:, None, None]
        w = torch.where(ev_rows, conv[None], w)
    if want_normal:
        sgn = sign[:, nrow:, None]
        return w, w_scaled[:, nrow:] * sgn
    return w, w[:, :0]


def _eigen_combine(
    tab: GroupTables, phi: torch.Tensor, m: torch.Tensor, lam_index: torch.Tensor
) -> torch.Tensor:
    """Apply the scaled powers of the block eigenstructure and map back to control vertices.

    ``phi`` ``(P, D, K)`` are the patch weights in block-eigen coordinates (ring ``R`` first,
    outer 5 last), ``m = n - 1`` ``(P,)``, ``lam_index`` ``(D,)`` selects ``Λ`` per row.
    """
    assert tab.ring_inverse is not None and tab.outer_inverse is not None
    assert tab.ring_ratio is not None and tab.outer_ratio is not None
    assert tab.const_coupling is not None and tab.cross is not None
    assert tab.cross_ratio is not None and tab.cross_delta is not None
    assert tab.inv_lambda is not None
    r = tab.valence + 1
    phi_r, phi_o = phi[..., :r], phi[..., r:]
    mm = m[:, None, None]
    pow_d = tab.ring_ratio[lam_index][None] ** mm  # (P, D, R-1)
    pow_e = tab.outer_ratio[lam_index][None] ** mm  # (P, D, 5)
    delta = (lam_index == 0).to(phi.dtype)  # constants are reproduced by positions only
    c0 = delta[None, :] - (phi_o * tab.const_coupling * pow_e).sum(-1)
    # Divided differences h_m(e, d) / Λ^m = (max/Λ)^{m-1} / Λ * (1 - ρ^m) / (1 - ρ).
    dl = tab.cross_delta[None, None]  # (1, 1, G', R-1)
    m4 = m[:, None, None, None]
    safe = torch.where(dl > 0, dl, torch.ones_like(dl))
    geo = torch.where(dl > 0, -torch.expm1(m4 * torch.log1p(-safe)) / safe, m4)
    ratio = tab.cross_ratio[lam_index][None]  # (1, D, G', R-1)
    h = ratio ** (m4 - 1) * geo * tab.inv_lambda[lam_index][None, :, None, None]
    cross = torch.einsum("pda,gab,pdgb->pdb", phi_o, tab.cross, h)
    c_rest = phi_r[..., 1:] * pow_d + cross
    c_ring = torch.cat([c0[..., None], c_rest], dim=-1)
    return torch.cat([c_ring @ tab.ring_inverse, (phi_o * pow_e) @ tab.outer_inverse], dim=-1)


def combine(x: torch.Tensor, controls: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``out[..., p, d, :] = Σ_k weights[p, d, k] x[..., controls[p, k], :]``.

    Args:
        x: ``(V, C)`` or ``(B, V, C)`` control points.
        controls: ``(P, K)`` int64 indices into the vertex axis.
        weights: ``(P, D, K)``.

    Returns:
        ``(P, D, C)`` or ``(B, P, D, C)``.
    """
    out = None
    for j in range(controls.shape[1]):
        xj = x.index_select(-2, controls[:, j]).unsqueeze(-2)  # (..., P, 1, C)
        term = weights[:, :, j, None] * xj
        out = term if out is None else out + term
    assert out is not None
    return out
