"""Torch evaluation of the patches of :mod:`loopdiff.feature_tables` at many points at once.

Polynomial patches become ordinary regular :class:`~loopdiff.evaluate.GroupTables` (one monomial
product).  Power patches (one irregular boundary, crease, corner or dart corner at ``(0, 0)``)
use per-tile tables for tiles ``n <= TILE_TABLES`` and, deeper, cached powers of ``B / ρ``:

* positions ``ℓ + ρ^m poly_j P_j (B/ρ)^m X`` (``m = n − 1``): the limit point exactly, plus a
  correction that is computed at full relative precision;
* derivatives ``(±2^n)^p ρ^m ∂poly_j P_j (B/ρ)^m X``, the factor in log space and clamped to
  the dtype's range (derivatives at an irregular corner vanish or diverge);
* normals from a *scaled* pair of tangent vectors whose cross product is a positive multiple of
  ``∂s × ∂t``.  When the two tangent directions shrink at the same rate, the scaled derivatives
  serve.  When they do not (a boundary vertex: ``1/2`` along the boundary, another eigenvalue
  across), both derivatives line up with the slower-shrinking direction and their cross product
  would be lost to cancellation; there the pair is ``(α_s ∂s + α_t ∂t, α_s ∂t − α_t ∂s)`` with
  ``α`` the coefficients of the top eigenvector, and the second vector is computed from ``B``
  with that eigenvector removed, so the part that cancels is never formed.

At the corner itself (``s = t = 0``) the position is ``ℓ`` and the normal the limit of the above
(evaluated at depth :data:`VERTEX_DEPTH`).  Parametric derivatives do not exist there in
general; they are taken at depth :data:`DERIVATIVE_DEPTH` on the face's diagonal, which equals
the limit closely where one exists and stays finite where it does not.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from .boxspline import DERIVATIVES
from .evaluate import (
    GroupTables,
    _grid,
    inverse_permutation,
    monomials,
    tile_split,
    tile_table_weights,
)
from .feature_tables import SUB_SIGN, TILE_TABLES, PolynomialPatch, PowerPatch

__all__ = ["DERIVATIVE_DEPTH", "VERTEX_DEPTH", "PowerTables", "feature_group", "power_weights"]

#: Tile depth standing in for the corner itself when computing its normal: far past where
#: ``ρ₂/ρ`` terms matter, not so deep that a Jordan block's ``m`` factor costs precision.
VERTEX_DEPTH = 1000

#: Tile depth at which derivatives *at* an irregular corner are taken (they do not exist there
#: in general; this keeps them finite, equal to the limit where one exists, and away from the
#: rounding amplification ``2^{pn} ρ^n`` of much deeper tiles).
DERIVATIVE_DEPTH = 16

_ORDER = np.array([p + q for p, q in DERIVATIVES])


@dataclass(eq=False)
class PowerTables:
    """Torch tables of one :class:`~loopdiff.feature_tables.PowerPatch` for one dtype/device."""

    patch: PowerPatch
    size: int
    limit: torch.Tensor  # (K,)
    tiles: torch.Tensor  # (3, T, 25, 6, K)
    sub_coeff: torch.Tensor  # (3, 25, 6, K)
    right: torch.Tensor | None  # (K,) top eigenvector of B/ρ when split
    powers: dict[int, tuple[torch.Tensor, torch.Tensor | None]] = field(default_factory=dict)

    def power(self, m: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(B/ρ)^m`` and, when split, ``(rest)^m`` (cached; computed in float64)."""
        if m not in self.powers:
            p = self.patch
            bm = np.linalg.matrix_power(p.scaled, m)
            rm = None if p.split is None else np.linalg.matrix_power(p.split[1], m)
            dt, dev = self.limit.dtype, self.limit.device
            self.powers[m] = (
                torch.as_tensor(bm, dtype=dt, device=dev),
                None if rm is None else torch.as_tensor(rm, dtype=dt, device=dev),
            )
        return self.powers[m]


def feature_group(
    patch: PolynomialPatch | PowerPatch, dtype: torch.dtype, device: torch.device
) -> GroupTables | PowerTables:
    """Torch tables of a feature patch."""

    def t(x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype, device=device)

    if isinstance(patch, PolynomialPatch):
        return GroupTables(-1, patch.size, True, t(_grid(patch.coeff)))
    tiles = _grid(patch.tiles)  # (3, T, 6, 25, K)
    return PowerTables(
        patch=patch,
        size=patch.size,
        limit=t(patch.limit),
        tiles=t(np.swapaxes(tiles, 2, 3)),
        sub_coeff=t(np.swapaxes(_grid(patch.sub_coeff), 1, 2)),
        right=None if patch.split is None else t(patch.split[0]),
    )


def power_weights(
    tab: PowerTables, st: torch.Tensor, rows: list[int], scaled: bool = False
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Weights of a power patch at local ``st`` ``(P, 2)`` (irregular corner at ``(0, 0)``).

    Returns:
        ``(W, S)`` as :func:`loopdiff.evaluate.leaf_weights`: ``W`` ``(P, len(rows), K)`` true
        weights, ``S`` ``(P, 2, K)`` the scaled tangent pair (None unless ``scaled``).
    """
    want = scaled and 1 in rows and 2 in rows
    at_corner, n, j, local = tile_split(st)
    local = torch.where(at_corner[:, None], torch.full_like(local, 1.0 / 3.0), local)
    j = torch.where(at_corner, 2, j)
    n = torch.where(at_corner, -1, n)  # handled below
    mono = monomials(local)

    shallow = (n <= TILE_TABLES) & ~at_corner
    key = torch.where(shallow, j * TILE_TABLES + (n - 1), -1)
    sels, parts, sparts = tile_table_weights(
        tab.tiles, TILE_TABLES, mono, key, shallow, rows, tab.size, want
    )
    corner = torch.nonzero(at_corner).squeeze(1)
    if corner.numel():
        # At the corner: exact position, derivatives from DERIVATIVE_DEPTH, normal from the
        # scaled tangent pair at VERTEX_DEPTH (see the module docstring).
        mc, jc, ac = mono[corner], j[corner], at_corner[corner]
        w, _ = _deep(tab, mc, jc, DERIVATIVE_DEPTH + 1, ac, rows, False)
        sels.append(corner)
        parts.append(w)
        if want:
            sparts.append(_deep(tab, mc, jc, VERTEX_DEPTH + 1, ac, rows, True)[1])
    deep = torch.nonzero(~shallow & ~at_corner).squeeze(1)
    if deep.numel():
        nd = n[deep]
        for m1 in torch.unique(nd).tolist():
            sel = deep[nd == m1]
            w, sw = _deep(tab, mono[sel], j[sel], int(m1), at_corner[sel], rows, want)
            sels.append(sel)
            parts.append(w)
            if want:
                sparts.append(sw)
    inv = inverse_permutation(torch.cat(sels))
    w = torch.cat(parts).index_select(0, inv)
    s_out = torch.cat(sparts).index_select(0, inv) if want else None
    return w, s_out


def _deep(
    tab: PowerTables,
    mono: torch.Tensor,
    j: torch.Tensor,
    n: int,
    at_corner: torch.Tensor,
    rows: list[int],
    want: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights on tile ``n > TILE_TABLES`` (or at the corner) from ``(B/ρ)^{n-1}``."""
    m = n - 1
    dtype = mono.dtype
    nrow = len(rows)
    all_rows = rows + ([1, 2] if want else [])
    coeff = tab.sub_coeff[j][:, :, all_rows]  # (P, 25, D, K)
    phi = torch.einsum("pm,pmdk->pdk", mono, coeff)  # in sub-face local coordinates
    sign = torch.tensor(SUB_SIGN, dtype=dtype, device=mono.device)[j]  # (P,)
    bm, rm = tab.power(m)
    w_scaled = phi @ bm  # (P, D, K)
    order = torch.as_tensor(_ORDER[all_rows], device=mono.device)
    patch = tab.patch
    log2f = order.to(torch.float64) * float(n) + m * patch.log2_rho
    big = float(np.log2(torch.finfo(dtype).max)) - 1.0
    factor = torch.exp2(torch.clamp(log2f, max=big)).to(dtype)  # (D,)
    signs = sign[:, None] ** order.to(dtype)[None, :]  # (P, D)
    w = w_scaled[:, :nrow] * (factor[None, :nrow] * signs[:, :nrow])[:, :, None]
    if 0 in rows:
        i0 = rows.index(0)
        pos = tab.limit[None, :] + w[:, i0]
        pos = torch.where(at_corner[:, None], tab.limit[None, :].expand_as(pos), pos)
        w = torch.cat([w[:, :i0], pos[:, None], w[:, i0 + 1 :]], dim=1)
    if not want:
        return w, w[:, :0]
    ds = sign[:, None] * w_scaled[:, nrow]
    dt = sign[:, None] * w_scaled[:, nrow + 1]
    if rm is None or tab.right is None:
        return w, torch.stack([ds, dt], dim=1)
    # Tangent directions shrinking at different rates: remove the top eigenvector exactly.
    a_s = sign * (phi[:, nrow] @ tab.right)
    a_t = sign * (phi[:, nrow + 1] @ tab.right)
    ds_r = sign[:, None] * (phi[:, nrow] @ rm)
    dt_r = sign[:, None] * (phi[:, nrow + 1] @ rm)
    s1 = a_s[:, None] * ds + a_t[:, None] * dt
    s2 = a_s[:, None] * dt_r - a_t[:, None] * ds_r
    norm = torch.sqrt(a_s**2 + a_t**2)
    ok = (norm > 1e3 * torch.finfo(dtype).eps)[:, None, None]
    pair = torch.where(ok, torch.stack([s1, s2], dim=1), torch.stack([ds, dt], dim=1))
    return w, pair
