"""Exact patch tables for faces near boundaries, creases and corners, from their neighbourhoods.

Two kinds of neighbourhood (:mod:`loopdiff.neighbourhood`) occur once semi-sharp features have
decayed and irregular corners are isolated:

* **polynomial**: all three corners regular (a regular triangle grid cut along straight feature
  lines).  The patch is a quartic polynomial in ``(s, t)``; its coefficients are found by
  interpolating the *exact* limit positions at the 45 dyadic points ``(i, j)/8`` of the tile
  (three local refinements with the sharp rules, then the exact limit stencils), and the fit's
  residual is checked to be at round-off, so a configuration that is not polynomial cannot slip
  through.  The smooth interior configuration reproduces Stam's box spline.
* **power**: corner ``c0`` irregular, the other two regular.  One local refinement maps the
  ``K`` neighbourhood vertices onto the neighbourhood of the sub-face at ``c0``, which has the
  same key: a ``K × K`` local subdivision matrix ``A``.  The other three sub-faces are
  polynomial, so on tile ``n`` (``2^-n <= s + t < 2^{1-n}``), sub-face ``j``::

      x(s, t) = poly_j(local) · P_j · A^{n-1} · X

  (Stam's construction, with matrix powers in place of the eigenbasis: that also covers local
  matrices with Jordan blocks, which crease and boundary sectors can have).  For precision
  ``A^m = 1 ℓᵀ + B^m`` with ``ℓ`` the exact limit stencil of ``c0`` and ``B = A − 1ℓᵀ``: the
  constant part is exact and carries no derivative, and ``B^m`` is computed scaled by its
  spectral radius, so positions, derivatives and normals keep full relative precision however
  close to ``c0`` a point is.

Everything here is float64 numpy, computed once per key and cached.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import scipy.sparse as sp

from . import boxspline
from .neighbourhood import LocalMesh, NotADisk, face_neighbourhood, local_mesh, prepare_level
from .refine_sharp import limit_stencils, refine_sharp

__all__ = ["TILE_TABLES", "PolynomialPatch", "PowerPatch", "patch_table"]

#: Tiles n = 1 .. TILE_TABLES of a power patch get precomputed tables; deeper ones (a fraction
#: 4^-TILE_TABLES of the patch) are evaluated from cached powers of ``B``.
TILE_TABLES = 8

#: Largest residual accepted when interpolating a polynomial patch (weights are O(1)).
_POLY_TOLERANCE = 1e-11


@dataclass(frozen=True, eq=False)
class PolynomialPatch:
    """A patch that is one quartic polynomial: ``coeff`` ``(6, 15, K)`` monomial coefficients
    of the weights of position and derivatives (rows :data:`boxspline.DERIVATIVES`)."""

    coeff: np.ndarray

    @property
    def size(self) -> int:
        return int(self.coeff.shape[-1])


@dataclass(frozen=True, eq=False)
class PowerPatch:
    """A patch with one irregular corner at ``(0, 0)``.

    Attributes:
        size: ``K``.
        limit: ``(K,)`` exact limit stencil ``ℓ`` of ``c0``.
        scaled: ``(K, K)`` ``B / ρ`` with ``ρ`` the spectral radius of ``B = A − 1ℓᵀ``.
        log2_rho: ``log2 ρ``.
        sub_coeff: ``(3, 6, 15, K)`` per sub-face ``j = 1, 2, 3`` the polynomial coefficients
            already composed with the picking ``P_j`` (``poly_j @ P_j``).
        tiles: ``(3, TILE_TABLES, 6, 15, K)`` true weights of tile ``n``, sub-face ``j``, in
            the sub-face's local coordinates with the chain rule to ``(s, t)`` folded in.
        split: None, or ``(r, rest)`` where the top eigenvalue of ``B / ρ`` is a simple real
            ``±1``: ``r`` ``(K,)`` its right eigenvector and ``rest`` ``(K, K)`` the rest of
            ``B/ρ`` divided by the next eigenvalue's modulus ``ρ₂/ρ``, with
            ``log2_rho2``.  Used for normals when the two tangent directions shrink at
            different rates (see :mod:`loopdiff.feature_eval`).
        log2_rho2: ``log2 ρ₂`` (0 when ``split`` is None).
    """

    size: int
    limit: np.ndarray
    scaled: np.ndarray
    log2_rho: float
    sub_coeff: np.ndarray
    tiles: np.ndarray
    split: tuple[np.ndarray, np.ndarray] | None
    log2_rho2: float


#: Signs of the chain rule from sub-face local coordinates to the tile's: sub-face 3 is flipped.
SUB_SIGN = (1.0, 1.0, -1.0)


def _fold(mesh: LocalMesh) -> sp.csr_matrix:
    n = mesh.fold.size
    return sp.csr_matrix((np.ones(n), (np.arange(n), mesh.fold)), shape=(n, mesh.size))


def _dyadic_limit_rows(mesh: LocalMesh, levels: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact limit weights ``(P, K)`` at the dyadic points ``(P, 2)`` of the tile."""
    tags = mesh.tags
    topo = tags.topology
    uv = np.full((topo.num_vertices, 2), np.nan)
    tile = topo.faces[mesh.tile]
    uv[tile[0]], uv[tile[1]], uv[tile[2]] = (0.0, 0.0), (1.0, 0.0), (0.0, 1.0)
    s = sp.identity(topo.num_vertices, format="csr")
    for _ in range(levels):
        ref = refine_sharp(tags)
        e = ref.coarse.edges
        uv = np.vstack([uv, 0.5 * (uv[e[:, 0]] + uv[e[:, 1]])])
        s = ref.matrix @ s
        tags = ref.tags
    rows = (limit_stencils(tags) @ s @ _fold(mesh)).tocsr()
    sel = np.flatnonzero(np.isfinite(uv).all(axis=1))
    return uv[sel], rows[sel].toarray()


def _polynomial(key: tuple) -> PolynomialPatch:
    mesh = local_mesh(key)
    uv, rows = _dyadic_limit_rows(mesh, 3)
    mono = boxspline.monomials_numpy(uv[:, 0], uv[:, 1])
    coeff, *_ = np.linalg.lstsq(mono, rows, rcond=None)
    residual = float(np.abs(mono @ coeff - rows).max())
    if residual > _POLY_TOLERANCE:
        raise AssertionError(
            f"a neighbourhood classified as regular is not polynomial (residual {residual:.2e}); "
            f"key {key}"
        )
    coeff[np.abs(coeff) < 1e-14] = 0.0  # exact zeros stay zero (weights are small rationals)
    table = np.stack([boxspline.derivative_matrix(a, b) @ coeff for a, b in boxspline.DERIVATIVES])
    return PolynomialPatch(table)


def _power(key: tuple) -> PowerPatch:
    mesh = local_mesh(key)
    fold = _fold(mesh)
    ref = refine_sharp(mesh.tags)
    s1 = (ref.matrix @ fold).toarray()  # (V1, K)
    level1 = prepare_level(ref.tags)
    centre = face_neighbourhood(level1, 4 * mesh.tile, 0)
    if centre.key != key:
        # Happens only when the neighbourhood touches itself (a vertex in two corners' rings
        # that one refinement separates, as on small meshes): refine the face and look again.
        raise NotADisk("the neighbourhood of the irregular corner is not self-similar")
    a = s1[centre.vertices]
    c0 = int(mesh.tags.topology.faces[mesh.tile, 0])
    limit = np.asarray((limit_stencils(mesh.tags) @ fold)[c0].todense()).reshape(-1)
    if np.abs(limit @ a - limit).max() > 1e-12:
        raise AssertionError("the limit stencil is not a left eigenvector of the local matrix")

    subs = []
    for j in (1, 2, 3):
        nb = face_neighbourhood(level1, 4 * mesh.tile + j, 0)
        if not nb.resolved or nb.irregular.any():
            raise AssertionError(f"sub-face {j} of an irregular patch is not regular: {key}")
        poly = patch_table(nb.key)
        assert isinstance(poly, PolynomialPatch)
        subs.append(np.einsum("dmk,kl->dml", poly.coeff, s1[nb.vertices]))
    sub_coeff = np.stack(subs)  # (3, 6, 15, K)

    size = a.shape[0]
    orders = np.array([p + q for p, q in boxspline.DERIVATIVES])
    tiles = np.zeros((3, TILE_TABLES, 6, 15, size))
    power = np.identity(size)
    for n in range(1, TILE_TABLES + 1):
        for j in range(3):
            factor = (SUB_SIGN[j] * 2.0**n) ** orders
            tiles[j, n - 1] = np.einsum("dml,lk->dmk", sub_coeff[j], power) * factor[:, None, None]
        power = power @ a

    # Only the vertices the patch actually depends on count for the spectrum: across a crease
    # the other side's modes are in A but never reach this face, and letting them set ρ would
    # hide the face's own tangent directions (and their different rates) from the normals.
    used = (np.abs(tiles).sum(axis=(0, 1, 2, 3)) > 0) | (limit != 0)
    if np.abs(a[np.ix_(used, ~used)]).max(initial=0.0) > 1e-13:
        used[:] = True  # not an invariant subset: keep everything
    idx = np.flatnonzero(used)
    b = (a - np.outer(np.ones(size), limit))[np.ix_(idx, idx)]
    eig = np.linalg.eigvals(b)
    order = np.argsort(-np.abs(eig))
    rho = float(np.abs(eig[order[0]]))
    if not rho < 1.0:
        raise AssertionError(f"local subdivision matrix does not converge (ρ = {rho}): {key}")
    scaled = np.zeros((size, size))
    scaled[np.ix_(idx, idx)] = b / rho
    split = None
    log2_rho2 = 0.0
    if idx.size > 1:
        top, second = eig[order[0]], eig[order[1]]
        rho2 = float(np.abs(second))
        if abs(top.imag) < 1e-12 and rho2 < rho * (1 - 1e-9) and rho2 > 0:
            bs = b / rho
            vals, right = np.linalg.eig(bs)
            vals_l, left = np.linalg.eig(bs.T)
            i = int(np.argmin(np.abs(vals - top.real / rho)))
            il = int(np.argmin(np.abs(vals_l - top.real / rho)))
            r_i = np.real(right[:, i])
            l_i = np.real(left[:, il])
            proj = np.outer(r_i, l_i) / float(l_i @ r_i)
            r = np.zeros(size)
            r[idx] = r_i
            rest = np.zeros((size, size))
            rest[np.ix_(idx, idx)] = (bs - (top.real / rho) * proj) / (rho2 / rho)
            split = (r, rest)
            log2_rho2 = float(np.log2(rho2))
    return PowerPatch(
        size=size,
        limit=limit,
        scaled=scaled,
        log2_rho=float(np.log2(rho)),
        sub_coeff=sub_coeff,
        tiles=tiles,
        split=split,
        log2_rho2=log2_rho2,
    )


@cache
def patch_table(key: tuple) -> PolynomialPatch | PowerPatch:
    """Tables of the patch of a resolved neighbourhood key (cached)."""
    mesh = local_mesh(key)
    level = prepare_level(mesh.tags)
    nb = face_neighbourhood(level, mesh.tile, 0)
    if nb.key != key:
        raise AssertionError(f"the local mesh of a key does not reproduce the key: {key}")
    if not nb.resolved:
        raise ValueError("semi-sharp neighbourhood: refine until its sharpness has decayed")
    if nb.irregular[1:].any():
        raise ValueError("only corner c0 of a patch may be irregular; isolate first")
    return _power(key) if nb.irregular[0] else _polynomial(key)
