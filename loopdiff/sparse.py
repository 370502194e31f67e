"""A fixed sparse linear map applied to vertex arrays, differentiable to any order.

``apply_sparse(M, X)`` computes ``M @ X`` for ``X`` of shape ``(V, C)`` or ``(B, V, C)``.  Its
backward is ``Mᵀ @ grad`` through the same function, so ``gradgradcheck`` passes and nothing is
ever densified.  ``M`` is a :class:`SparseMatrix`, a pair of torch CSR tensors (the map and its
transpose) built once from scipy and cached per dtype and device.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp
import torch

__all__ = ["SparseMatrix", "apply_sparse"]


class SparseMatrix:
    """A constant sparse matrix with cached torch CSR copies of itself and its transpose."""

    def __init__(self, matrix: sp.spmatrix | np.ndarray) -> None:
        self.matrix = sp.csr_matrix(matrix)
        self._cache: dict[tuple[torch.dtype, torch.device], tuple[torch.Tensor, torch.Tensor]] = {}

    @property
    def shape(self) -> tuple[int, int]:
        return self.matrix.shape  # type: ignore[return-value]

    def __matmul__(self, x: torch.Tensor) -> torch.Tensor:
        """``M @ x`` for ``x`` of shape ``(V, C)`` or ``(B, V, C)``, differentiable in ``x``."""
        return apply_sparse(self, x)

    __call__ = __matmul__

    def torch(self, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """``(M, Mᵀ)`` as torch sparse CSR tensors of ``dtype`` on ``device``."""
        key = (dtype, device)
        if key not in self._cache:
            self._cache[key] = (
                _to_torch(self.matrix, dtype, device),
                _to_torch(self.matrix.T.tocsr(), dtype, device),
            )
        return self._cache[key]


def _to_torch(m: sp.csr_matrix, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    m = m.tocsr()
    m.sort_indices()
    with warnings.catch_warnings():  # "CSR support is in beta": we use only mm and its transpose
        warnings.simplefilter("ignore", UserWarning)
        return _csr(m, dtype, device)


def _csr(m: sp.csr_matrix, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return torch.sparse_csr_tensor(  # invariants hold by construction (scipy CSR, sorted)
        torch.from_numpy(m.indptr.astype(np.int64)),
        torch.from_numpy(m.indices.astype(np.int64)),
        torch.from_numpy(m.data.astype(np.float64)),
        size=m.shape,
        dtype=dtype,
        check_invariants=False,
    ).to(device)


class _SparseLinear(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, m: torch.Tensor, mt: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(m, mt)
        return _matmul(m, x)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, None, None]:
        m, mt = ctx.saved_tensors
        return _SparseLinear.apply(grad, mt, m), None, None


def _matmul(m: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    if m.shape[1] == 0 or m.shape[0] == 0:
        return x.new_zeros((*x.shape[:-2], m.shape[0], x.shape[-1]))
    if x.dim() == 2:
        return m @ x
    b, v, c = x.shape
    flat = x.permute(1, 0, 2).reshape(v, b * c)
    return (m @ flat).reshape(m.shape[0], b, c).permute(1, 0, 2)


def apply_sparse(matrix: SparseMatrix, x: torch.Tensor) -> torch.Tensor:
    """``matrix @ x`` over the vertex axis (``-2``) of ``x`` (``(V, C)`` or ``(B, V, C)``)."""
    m, mt = matrix.torch(x.dtype, x.device)
    return _SparseLinear.apply(x.contiguous(), m, mt)
