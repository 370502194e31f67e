"""Per-valence eigenstructure of Loop's local subdivision matrix (Stam 1998, §3–4).

For a face whose corner ``c0`` has valence ``N`` (the other corners regular) the patch depends on
``K = N + 6`` control vertices in ring order (:meth:`MeshTopology.patch_ring`): the corner, its
``N`` neighbours, five outer vertices.  One subdivision step maps them to the same configuration
one level finer, ``C' = A C`` with the ``K × K`` matrix ``A``, and gives the three regular
sub-patches through ``P_k Ā`` (``12 × K``, :attr:`Eigenstructure.picking`).  Over tile ``(n, k)``
of the face::

    x(s, t) = b(t_{k,n}(s, t)) · P_k Ā A^{n-1} C

Everything here is built from Loop's rules by refining a small template mesh with the same code
that refines user meshes, in float64, for any ``N >= 3``, and cached per valence.

Why not Stam's single eigenbasis ``A = V Λ V⁻¹``: ``A`` is block lower triangular,
``[[S, 0], [S21, S22]]``, ring block ``S`` (``N+1``) and outer block ``S22`` (5).  Extending the
ring eigenvectors to the outer vertices solves ``(S22 − λ I) y = −S21 u`` (Stam's Eq. 4), which is
singular whenever an eigenvalue of ``S`` equals one of ``S22`` (even ``N``: ``1/8``; ``N = 3``:
``1/16``, where ``A`` has a Jordan block), and ill-conditioned when they are merely close (large
odd ``N``).  We diagonalize the blocks separately — ``S`` is similar to a symmetric matrix, so its
eigenvectors are orthogonal after a diagonal scaling — and write the off-diagonal block of
``A^m`` exactly as ``Q (G ∘ H_m) U⁻¹`` with ``G = Q⁻¹ S21 U`` and the divided differences
``H_m[a, b] = Σ_{j<m} e_a^{m-1-j} d_b^j = (d_b^m − e_a^m)/(d_b − e_a)``, whose limit
``m e^{m-1}`` at ``d_b = e_a`` is exactly the Jordan-block term ``(n−1) λ^{n−2}``.
Stam's full eigenbasis (with the Jordan part) is still exposed for inspection and tests
(:attr:`Eigenstructure.eigenvectors`, :attr:`Eigenstructure.jordan`,
:attr:`Eigenstructure.coefficients`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from . import boxspline, rules
from .refine import refine
from .topology import MeshTopology

__all__ = ["Eigenstructure", "eigenstructure", "template_faces"]

#: Eigenvalues closer than this (absolute; they all lie in [0, 1]) are the same eigenvalue.
EIGENVALUE_TOLERANCE = 1e-11


def template_faces(n: int) -> np.ndarray:
    """Faces of the smallest mesh that contains a valence-``n`` patch and its refinement.

    Vertex ids are the ring order of :meth:`MeshTopology.patch_ring` for face 0 = ``(0, 1, 2)``:
    ``0`` the extraordinary corner, ``1 .. n`` its ring (``1`` = c1, ``2`` = c2), then
    ``o_a1, o_a2, o_ab, o_b1, o_b2 = n+1 .. n+5``.  The mesh has a boundary; only the
    rules of its interior vertices (0, 1, 2) and interior edges are ever used.
    """
    fan = [(0, 1 + i, 1 + (i + 1) % n) for i in range(n)]
    a, b, r_last, r2 = 1, 2, n, 3
    oa1, oa2, oab, ob1, ob2 = n + 1, n + 2, n + 3, n + 4, n + 5
    around_a = [(a, r_last, oa1), (a, oa1, oa2), (a, oa2, oab), (a, oab, b)]
    around_b = [(b, oab, ob1), (b, ob1, ob2), (b, ob2, r2)]
    return np.array(fan + around_a + around_b, dtype=np.int64)


def _snap(values: np.ndarray) -> np.ndarray:
    """Replace clusters of equal-up-to-rounding eigenvalues by one representative."""
    out = values.copy()
    order = np.argsort(values)
    start = 0
    for i in range(1, len(order) + 1):
        if i == len(order) or values[order[i]] - values[order[i - 1]] > EIGENVALUE_TOLERANCE:
            group = order[start:i]
            out[group] = values[group].mean()
            start = i
    return out


def _diagonalize_outer(s22: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigen-decomposition of the outer block by eigenspaces (it is small and diagonalizable)."""
    raw = np.linalg.eigvals(s22)
    if np.abs(raw.imag).max() > 1e-12:
        raise ValueError("outer block has complex eigenvalues")
    vals = _snap(raw.real)
    e_list, q_cols = [], []
    for lam in np.unique(vals):
        mult = int((vals == lam).sum())
        _, sing, vt = np.linalg.svd(s22 - lam * np.eye(len(s22)))
        if mult > 1 and sing[-mult] > 1e-10:
            raise ValueError(f"outer block is defective at eigenvalue {lam}")
        q_cols.append(vt[-mult:].T)
        e_list += [lam] * mult
    q = np.concatenate(q_cols, axis=1)
    e = np.array(e_list)
    order = np.argsort(-e, kind="stable")
    q, e = q[:, order], e[order]
    return e, q, np.linalg.inv(q)


@dataclass(frozen=True, eq=False)
class Eigenstructure:
    """Eigenstructure of the local subdivision matrix for one valence ``N``.

    Shapes use ``K = N + 6`` (control vertices), ``R = N + 1`` (ring block), ``5`` (outer block).

    Attributes:
        valence: ``N``.
        subdivision_matrix: ``A``, ``(K, K)``.
        picking: ``P_k Ā`` for ``k = 0, 1, 2``, ``(3, 12, K)``: the box-spline control vertices
            of the three regular sub-patches one level down (``k = 0`` at ``c1``, ``k = 1`` the
            middle, ``k = 2`` at ``c2``; Stam's numbering).
        ring_eigenvalues: ``d``, ``(R,)``, descending; ``d[0] = 1``, ``d[1] = d[2] = λ₁``.
        ring_eigenvectors: ``U``, ``(R, R)``, ``U[:, 0] = 1``.
        ring_inverse: ``U⁻¹``; row 0 is the limit-position mask.
        outer_eigenvalues: ``e``, ``(5,)``.
        outer_eigenvectors: ``Q``, ``(5, 5)``; ``outer_inverse`` is ``Q⁻¹``.
        coupling: ``G = Q⁻¹ S21 U``, ``(5, R)``.
        subdominant: ``λ₁ = 3/8 + cos(2π/N)/4``, the largest eigenvalue below 1.
    """

    valence: int
    subdivision_matrix: np.ndarray
    picking: np.ndarray
    ring_eigenvalues: np.ndarray
    ring_eigenvectors: np.ndarray
    ring_inverse: np.ndarray
    outer_eigenvalues: np.ndarray
    outer_eigenvectors: np.ndarray
    outer_inverse: np.ndarray
    coupling: np.ndarray

    @property
    def size(self) -> int:
        """``K = N + 6``."""
        return self.valence + 6

    @property
    def subdominant(self) -> float:
        return float(self.ring_eigenvalues[1])

    # ---------------------------------------------------------------- Stam's eigenbasis
    @property
    def eigenvalues(self) -> np.ndarray:
        """All ``K`` eigenvalues of ``A``, ring block first, then outer block."""
        return np.concatenate([self.ring_eigenvalues, self.outer_eigenvalues])

    def _extension(self) -> tuple[np.ndarray, np.ndarray]:
        """``Z`` (outer coordinates of the extended ring eigenvectors) and the Jordan coupling."""
        d, e, g = self.ring_eigenvalues, self.outer_eigenvalues, self.coupling
        diff = d[None, :] - e[:, None]
        equal = diff == 0.0
        z = np.where(equal, 0.0, g / np.where(equal, 1.0, diff))
        nil = np.where(equal & (np.abs(g) > 1e-13), g, 0.0)
        return z, nil

    @property
    def eigenvectors(self) -> np.ndarray:
        """``V`` with ``A V = V J`` (:attr:`jordan`); generalized where ``A`` is defective."""
        z, _ = self._extension()
        r = self.valence + 1
        v = np.zeros((self.size, self.size))
        v[:r, :r] = self.ring_eigenvectors
        v[r:, :r] = self.outer_eigenvectors @ z
        v[r:, r:] = self.outer_eigenvectors
        return v

    @property
    def inverse_eigenvectors(self) -> np.ndarray:
        """``V⁻¹``, in closed form from the blocks."""
        z, _ = self._extension()
        r = self.valence + 1
        vi = np.zeros((self.size, self.size))
        vi[:r, :r] = self.ring_inverse
        vi[r:, :r] = -z @ self.ring_inverse
        vi[r:, r:] = self.outer_inverse
        return vi

    @property
    def jordan(self) -> np.ndarray:
        """``J = Λ + N``, where ``N`` is nonzero only where an outer and a ring eigenvalue
        coincide and couple (valence 3: the Jordan block at 1/16).  ``N² = 0``, so
        ``J^m = Λ^m + m Λ^{m-1} N``."""
        _, nil = self._extension()
        r = self.valence + 1
        j = np.diag(self.eigenvalues)
        j[r:, :r] = nil
        return j

    @property
    def is_defective(self) -> bool:
        return bool(np.any(self._extension()[1]))

    @property
    def coefficients(self) -> np.ndarray:
        """Stam's eigenbasis coefficients ``Φ_{k,i} = P_k Ā v_i``, ``(3, K, 12)``."""
        return np.einsum("kjc,ci->kij", self.picking, self.eigenvectors)

    # ---------------------------------------------------------------- exact powers
    def power(self, m: int) -> np.ndarray:
        """``A^m`` from the block eigenstructure (exact; used to verify against ``A @ A ...``)."""
        d, e = self.ring_eigenvalues, self.outer_eigenvalues
        r = self.valence + 1
        out = np.zeros((self.size, self.size))
        u, ui, q, qi = (
            self.ring_eigenvectors,
            self.ring_inverse,
            self.outer_eigenvectors,
            self.outer_inverse,
        )
        out[:r, :r] = (u * d**m) @ ui
        out[r:, r:] = (q * e**m) @ qi
        out[r:, :r] = q @ (self.coupling * divided_power(e[:, None], d[None, :], m)) @ ui
        return out


def divided_power(e: np.ndarray, d: np.ndarray, m: int) -> np.ndarray:
    """``Σ_{j<m} e^{m-1-j} d^j`` for nonnegative ``e, d`` (numpy reference, broadcasting)."""
    e, d = np.broadcast_arrays(np.asarray(e, float), np.asarray(d, float))
    big, small = np.maximum(e, d), np.minimum(e, d)
    if m == 0:
        return np.zeros_like(big)
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.where(big > 0, (big - small) / np.where(big > 0, big, 1.0), 0.0)
        geo = np.where(
            delta > 0, -np.expm1(m * np.log1p(-delta)) / np.where(delta > 0, delta, 1), m
        )
        return np.where(big > 0, big ** (m - 1) * geo, 0.0)


def _ring_block(n: int, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigen-decomposition of the ring block through its symmetric similar matrix."""
    b = rules.beta(n)
    scale = np.concatenate([[1.0], np.full(n, np.sqrt(3.0 / (8.0 * b)))])
    sym = s * scale[None, :] / scale[:, None]
    if np.abs(sym - sym.T).max() > 1e-14:
        raise AssertionError("ring block is not symmetrizable: rules and template disagree")
    w, qs = np.linalg.eigh(0.5 * (sym + sym.T))
    order = np.argsort(-w, kind="stable")
    w, qs = w[order], qs[:, order]
    u = qs * scale[:, None]
    ui = qs.T / scale[None, :]
    # The dominant pair exactly: constants are reproduced and row 0 is the limit mask.
    centre, chi = rules.limit_weights(n)
    # (The old column 0 and row 0 were proportional to these up to rounding, so U⁻¹ U = I
    # still holds to rounding.)
    u[:, 0] = 1.0
    ui[0] = np.concatenate([[centre], np.full(n, chi)])
    w[0] = 1.0
    return w, u, ui


@cache
def eigenstructure(valence: int) -> Eigenstructure:
    """The eigenstructure for an interior extraordinary vertex of ``valence`` (any ``N >= 3``).

    Computed once per valence in float64 and cached.  For ``N = 6`` it describes a regular
    patch (useful for tests: the tiles then reproduce the box spline).

    Example:
        >>> es = eigenstructure(5)
        >>> es.size, round(es.subdominant, 6)
        (11, 0.452254)
    """
    n = int(valence)
    if n < 3:
        raise ValueError(f"valence must be >= 3, got {valence}")
    faces = template_faces(n)
    topo = MeshTopology.from_faces(faces, allow_boundary=True)
    if not np.array_equal(topo.patch_ring(np.array([0]))[0], np.arange(n + 6)):
        raise AssertionError("template labels disagree with MeshTopology.patch_ring")
    ref = refine(topo)
    fine = MeshTopology.from_faces(ref.faces, allow_boundary=True)
    # Sub-faces of template face 0 (refine's order): 0 at c0 (the next level), 1 at c1 (k=0),
    # 3 in the middle (k=1), 2 at c2 (k=2).
    rows_next = fine.patch_ring(np.array([0]))[0]
    rows_k = [fine.patch_ring(np.array([3 * j]))[0] for j in (1, 3, 2)]
    matrix = ref.matrix.toarray()
    for rows in [rows_next, *rows_k]:
        if not ref.valid[rows].all():
            raise AssertionError("template too small: a needed rule touches its boundary")
    a = matrix[rows_next]
    picking = np.stack([matrix[r] for r in rows_k])

    r = n + 1
    if np.abs(a[:r, r:]).max() != 0.0:
        raise AssertionError("subdivision matrix is not block lower triangular")
    d, u, ui = _ring_block(n, a[:r, :r])
    e, q, qi = _diagonalize_outer(a[r:, r:])
    both = _snap(np.concatenate([d, e]))
    d, e = both[:r], both[r:]
    d[0] = 1.0
    coupling = qi @ a[r:, :r] @ u
    return Eigenstructure(
        valence=n,
        subdivision_matrix=a,
        picking=picking,
        ring_eigenvalues=d,
        ring_eigenvectors=u,
        ring_inverse=ui,
        outer_eigenvalues=e,
        outer_eigenvectors=q,
        outer_inverse=qi,
        coupling=coupling,
    )


def patch_tables(es: Eigenstructure) -> np.ndarray:
    """Monomial coefficients of the sub-patch weights in block-eigen coordinates.

    Returns:
        ``(3, 6, 15, K)``: for tile ``k``, derivative ``d`` (:data:`boxspline.DERIVATIVES`) and
        monomial ``i``, the coefficient of eigen-coordinate ``j`` (ring eigenvectors first, then
        outer).  Multiply by the eigenvalue powers of :func:`divided_power` and map back with
        ``U⁻¹`` / ``Q⁻¹``.
    """
    r = es.valence + 1
    basis = np.zeros((es.size, es.size))
    basis[:r, :r] = es.ring_eigenvectors
    basis[r:, r:] = es.outer_eigenvectors
    c = boxspline.coefficients()  # (6, 15, 12)
    return np.einsum("dmc,kcj,ji->kdmi", c, es.picking, basis)
