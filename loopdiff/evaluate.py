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

from dataclasses import dataclass, fields, replace

import numpy as np
import torch

from . import boxspline
from .eigen import eigenstructure, patch_tables

__all__ = [
    "GroupTables",
    "group_tables",
    "inverse_permutation",
    "leaf_weights",
    "monomials",
    "tile_split",
    "tile_table_weights",
]

#: Exponent standing in for m = ∞ at the extraordinary vertex itself.
_M_INFINITY = 1.0e6

#: Tiles n = 1 .. TABLE_TILES use per-tile weight tables built once from the eigenstructure (the
#: same formula as the per-point path, applied to the monomial coefficients, which is linear);
#: deeper tiles (a fraction 4^-TABLE_TILES of the patch) evaluate the formula per point.
TABLE_TILES = 8


@dataclass(frozen=True, eq=False)
class GroupTables:
    """Torch tables of one patch group (one valence) for one dtype and device.

    Monomial axes use the 5×5 grid of :func:`monomials`.
    """

    valence: int
    size: int
    regular: bool
    coeff: torch.Tensor  # regular: (6, 25, 12); irregular: (3, 6, 25, K) in eigen coordinates
    tiles: torch.Tensor | None = None  # (3, TABLE_TILES, 25, 6, K) true weights per tile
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


_CACHE: dict[tuple[int, torch.dtype, torch.device], GroupTables] = {}


def group_tables(valence: int, dtype: torch.dtype, device: torch.device) -> GroupTables:
    """Torch tables of a valence group (6 = regular box spline), cached per dtype and device."""
    key = (valence, dtype, torch.device(device))
    if key not in _CACHE:
        tab64 = _build_tables(valence)
        _CACHE[key] = _cast(tab64, dtype, torch.device(device))
    return _CACHE[key]


def _cast(tab: GroupTables, dtype: torch.dtype, device: torch.device) -> GroupTables:
    kw: dict[str, object] = {}
    for f in fields(tab):
        val = getattr(tab, f.name)
        kw[f.name] = val.to(dtype=dtype, device=device) if isinstance(val, torch.Tensor) else val
    return GroupTables(**kw)  # type: ignore[arg-type]


def _build_tables(valence: int) -> GroupTables:
    """float64 CPU tables."""

    def t(x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=torch.float64)

    if valence == 6:
        return GroupTables(6, 12, True, t(_grid(boxspline.coefficients())))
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
    tab = GroupTables(
        valence=n,
        size=n + 6,
        regular=False,
        coeff=t(_grid(patch_tables(es))),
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
    # Per-tile tables: the formula is linear in the monomial coefficients, so feeding the 25
    # monomial rows through it as if they were points gives the weight table of each tile.
    rows = list(range(6))
    order = _ORDER[rows]
    lam_index = (order > 0).to(torch.int64)
    tiles = torch.zeros((3, TABLE_TILES, 25, 6, n + 6), dtype=torch.float64)
    delta = torch.zeros((25, 6), dtype=torch.float64)
    delta[0, 0] = 1.0  # constants live in the constant monomial of the position row
    for k in range(3):
        phi = tab.coeff[k].permute(1, 0, 2)  # (25, 6, K)
        for tile in range(1, TABLE_TILES + 1):
            m = torch.full((25,), float(tile - 1), dtype=torch.float64)
            w = _eigen_combine(tab, phi, m, lam_index, delta)
            sign = -1.0 if k == 1 else 1.0
            factor = torch.tensor(
                [
                    (sign * 2.0**tile) ** int(p) * (es.subdominant ** (tile - 1) if p else 1.0)
                    for p in order.tolist()
                ],
                dtype=torch.float64,
            )
            tiles[k, tile - 1] = w * factor[None, :, None]
    return replace(tab, tiles=tiles)


def monomials(st: torch.Tensor) -> torch.Tensor:
    """``(P, 25)`` products ``s^p t^q`` for ``p, q < 5`` (index ``5 p + q``) at ``st`` ``(P, 2)``.

    The grid includes a few monomials of degree > 4 whose coefficients are zero: one broadcast
    product is much cheaper in torch than picking the 15 quartic ones.
    """
    powers = torch.cumprod(st[:, :, None].expand(-1, 2, 4), dim=2)  # (P, 2, 4): x, x², x³, x⁴
    powers = torch.cat([torch.ones_like(powers[:, :, :1]), powers], dim=2)
    return (powers[:, 0, :, None] * powers[:, 1, None, :]).reshape(-1, 25)


def _grid(coeff: np.ndarray) -> np.ndarray:
    """Re-index the monomial axis (-2) of box-spline tables from 15 quartic to the 5×5 grid."""
    out = np.zeros((*coeff.shape[:-2], 25, coeff.shape[-1]))
    for i, (p, q) in enumerate(boxspline.MONOMIALS):
        out[..., 5 * p + q, :] = coeff[..., i, :]
    return out


_ORDER = torch.tensor([p + q for p, q in boxspline.DERIVATIVES])


def leaf_weights(
    tab: GroupTables, st: torch.Tensor, rows: list[int], scaled: bool = False
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Weights of the patch at local parameters ``st`` (derivatives in local ``(s, t)``).

    Args:
        tab: the group's tables.
        st: ``(P, 2)`` local parameters, extraordinary corner (if any) at ``(0, 0)``.
        rows: derivative rows wanted (indices into :data:`boxspline.DERIVATIVES`), sorted.

        scaled: also return scaled first-derivative weights (``rows`` must contain 1 and 2).

    Returns:
        ``(W, S)``: ``W`` ``(P, len(rows), K)`` true weights; ``S`` ``(P, 2, K)`` first-derivative
        weights scaled by a positive per-point factor, for normals near extraordinary vertices,
        or None where the true first derivatives serve (regular patches, or not asked for).
    """
    if tab.regular:
        mono = monomials(st)
        w = (mono @ tab.coeff[rows].permute(1, 0, 2).reshape(25, -1)).view(
            st.shape[0], len(rows), tab.size
        )
        return w, None
    w, s = _irregular_weights(tab, st, rows)
    return w, (s if scaled else None)


def _irregular_weights(
    tab: GroupTables, st: torch.Tensor, rows: list[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    assert tab.tiles is not None and tab.tangents is not None
    want_normal = 1 in rows and 2 in rows
    at_ev, n, sub, local = tile_split(st)
    k = torch.tensor([0, 2, 1], device=st.device)[sub]  # this module's sub-tile order
    local = torch.where(at_ev[:, None], torch.full_like(local, 1.0 / 3.0), local)
    k = torch.where(at_ev, 1, k)
    mono = monomials(local)

    shallow = (n <= TABLE_TILES) & ~at_ev
    # Shallow tiles: one table product per (k, n); their derivatives need no rescaling.
    key = torch.where(shallow, k * TABLE_TILES + (n - 1), -1)
    sels, parts, sparts = tile_table_weights(
        tab.tiles, TABLE_TILES, mono, key, shallow, rows, tab.size, want_normal
    )
    deep = torch.nonzero(~shallow).squeeze(1)
    if deep.numel():
        wd, sd = _deep_weights(tab, mono[deep], k[deep], n[deep], at_ev[deep], rows)
        sels.append(deep)
        parts.append(wd)
        if want_normal:
            sparts.append(sd)
    inv = inverse_permutation(torch.cat(sels))
    w = torch.cat(parts).index_select(0, inv)
    s_out = torch.cat(sparts).index_select(0, inv) if want_normal else w[:, :0]
    return w, s_out


def tile_split(
    st: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where ``st`` ``(P, 2)`` lies in the tiling towards the corner ``(0, 0)``.

    Tile ``n`` is ``2^-n <= s + t < 2^{1-n}``; scaled by ``2^{n-1}`` it is split like a face
    into three sub-triangles away from the corner.

    Returns:
        ``(at_corner, n, sub, local)``: ``(P,)`` bool ``s = t = 0``; ``(P,)`` int64 tile
        (>= 1); ``(P,)`` int64 sub-triangle, 0 at ``(1, 0)`` (sub-face 1 of
        :data:`loopdiff.refine.SUBFACE_MAPS`), 1 at ``(0, 1)`` (sub-face 2), 2 the middle one
        (sub-face 3, flipped); ``(P, 2)`` the point in that sub-face's own coordinates.  The
        scalings are exact powers of two, so autograd sees the true chain rule.
    """
    sigma = st[:, 0] + st[:, 1]
    at_corner = sigma <= 0
    # Two steps avoid overflowing 2^{n-1} itself for sub-normal sigma.
    _, exponent = torch.frexp(torch.where(at_corner, torch.ones_like(sigma), sigma))
    n = torch.clamp(1 - exponent.to(torch.int64), min=1)
    half = (n - 1) // 2
    f1 = torch.ldexp(torch.ones_like(sigma), half)
    f2 = torch.ldexp(torch.ones_like(sigma), n - 1 - half)
    scaled = st * f1[:, None] * f2[:, None]
    s, t = scaled[:, 0], scaled[:, 1]
    sub = torch.where(s >= 0.5, 0, torch.where(t >= 0.5, 1, 2))
    local = torch.where(
        (sub == 0)[:, None],
        torch.stack([2 * s - 1, 2 * t], 1),
        torch.where(
            (sub == 1)[:, None],
            torch.stack([2 * s, 2 * t - 1], 1),
            torch.stack([1 - 2 * s, 1 - 2 * t], 1),
        ),
    )
    return at_corner, n, sub, local


def tile_table_weights(
    tiles: torch.Tensor,
    per_sub: int,
    mono: torch.Tensor,
    key: torch.Tensor,
    mask: torch.Tensor,
    rows: list[int],
    size: int,
    want_pair: bool,
) -> tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]]:
    """Weights of the points ``mask`` from precomputed tile tables, one product per table.

    ``tiles[key // per_sub, key % per_sub]`` is the ``(25, D, K)`` table of each point's
    (sub-tile, tile); ``mono`` its ``(P, 25)`` monomials.  Returns lists ``(points, weights
    (n, len(rows), K), first-derivative pairs (n, 2, K) if want_pair)``, one entry per table.

    The points are sorted by table once and each table takes a contiguous slice: a search of
    every point per table (``key == k``) made this loop a third of a 30k-point evaluation.
    """
    sel_all = torch.nonzero(mask).squeeze(1)
    if sel_all.numel() == 0:
        return [], [], []
    keys, order = torch.sort(key[sel_all], stable=True)
    sel_all = sel_all[order]
    mono_sorted = mono.index_select(0, sel_all)
    table_keys, counts = torch.unique_consecutive(keys, return_counts=True)
    table_keys = table_keys.to(tiles.device)
    tables = tiles[table_keys // per_sub, table_keys % per_sub][:, :, rows]  # (G, 25, R, K)
    tables = tables.reshape(len(counts), 25, -1)
    pair = [rows.index(1), rows.index(2)] if want_pair else []
    sels, parts, sparts = [], [], []
    start = 0
    for j, n in enumerate(counts.tolist()):
        wk = (mono_sorted[start : start + n] @ tables[j]).view(n, len(rows), size)
        sels.append(sel_all[start : start + n])
        parts.append(wk)
        if want_pair:
            sparts.append(wk[:, pair])
        start += n
    return sels, parts, sparts


def inverse_permutation(perm: torch.Tensor) -> torch.Tensor:
    """``inv`` with ``inv[perm[i]] = i``: puts results computed in ``perm`` order back."""
    inv = torch.empty_like(perm)
    inv[perm] = torch.arange(perm.numel(), device=perm.device)
    return inv


def _deep_weights(
    tab: GroupTables,
    mono: torch.Tensor,
    k: torch.Tensor,
    n: torch.Tensor,
    at_ev: torch.Tensor,
    rows: list[int],
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-point eigen formula for tiles beyond the tables and at the vertex itself."""
    assert tab.tangents is not None
    p_count = mono.shape[0]
    dtype, device = mono.dtype, mono.device
    nrow = len(rows)
    want_normal = 1 in rows and 2 in rows
    all_rows = rows + ([1, 2] if want_normal else [])
    m = torch.where(at_ev, torch.full_like(mono[:, 0], _M_INFINITY), (n - 1).to(dtype))
    phi = mono.new_zeros((p_count, len(all_rows), tab.size))
    for kk in range(3):
        sel = torch.nonzero(k == kk).squeeze(1)
        if sel.numel():
            phi = phi.index_put(
                (sel,), torch.einsum("pm,dmk->pdk", mono[sel], tab.coeff[kk][all_rows])
            )
    order = _ORDER.to(device)[all_rows]
    lam_index = (order > 0).to(torch.int64)  # Λ = 1 for positions, λ₁ for derivatives
    delta = (lam_index == 0).to(dtype)[None, :].expand(p_count, -1)
    w_scaled = _eigen_combine(tab, phi, m, lam_index, delta)

    # True derivatives: scaled ones times sign_k^p 2^{np} λ₁^m (log space, clamped).
    log2f = order.to(torch.float64)[None, :] * n.to(torch.float64)[:, None] + (
        (order > 0).to(torch.float64)[None, :] * m.to(torch.float64)[:, None] * tab.log2_subdominant
    )
    big = float(np.log2(torch.finfo(dtype).max)) - 1.0
    factor = torch.exp2(torch.clamp(log2f, max=big)).to(dtype)
    sign = torch.where((k == 1)[:, None] & (order % 2 == 1)[None, :], -1.0, 1.0).to(dtype)
    factor = factor * sign
    w = w_scaled[:, :nrow] * factor[:, :nrow, None]
    if bool(at_ev.any()):
        # Conventions at the vertex itself (see the module docstring).
        conv = torch.zeros((nrow, tab.size), dtype=dtype, device=device)
        for i, r in enumerate(rows):
            if r in (1, 2):
                conv[i] = tab.tangents[r - 1]
        ev_rows = (order[:nrow] > 0)[None, :, None] & at_ev[:, None, None]
        w = torch.where(ev_rows, conv[None], w)
    if want_normal:
        return w, w_scaled[:, nrow:] * sign[:, nrow:, None]
    return w, w[:, :0]


def _eigen_combine(
    tab: GroupTables,
    phi: torch.Tensor,
    m: torch.Tensor,
    lam_index: torch.Tensor,
    delta: torch.Tensor,
) -> torch.Tensor:
    """Apply the scaled powers of the block eigenstructure and map back to control vertices.

    Args:
        phi: ``(P, D, K)`` patch weights in block-eigen coordinates (ring ``R`` first, outer 5).
        m: ``(P,)`` exponent ``n - 1``.
        lam_index: ``(D,)`` 0 where ``Λ = 1`` (positions), 1 where ``Λ = λ₁`` (derivatives).
        delta: ``(P, D)`` the exact coefficient of the constant mode before outer corrections
            (1 for positions, 0 for derivatives): the eigenvalue-1 term is never computed by
            cancellation.

    Returns:
        ``(P, D, K)`` weights scaled by ``Λ^{-m}``.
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
    c0 = delta - (phi_o * tab.const_coupling * pow_e).sum(-1)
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
