"""Bad evaluation inputs raise ParameterError naming the problem; nothing returns NaN."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from meshes import icosahedron

import loopdiff
from loopdiff import ParameterError

V, F = icosahedron()
SURF = loopdiff.LoopSurface(F)
X = torch.from_numpy(V)
FACE = torch.tensor([0, 1, 2])
UV = torch.tensor([[0.2, 0.3], [0.0, 0.0], [0.5, 0.5]], dtype=torch.float64)


def test_valid_call_works():
    assert SURF(X, FACE, UV).shape == (3, 3)


@pytest.mark.parametrize(
    ("uv", "needle"),
    [
        ([[0.2, 0.3], [0.7, 0.4], [0.1, 0.1]], "point 1"),
        ([[0.2, 0.3], [0.1, 0.1], [-0.1, 0.2]], "point 2"),
        ([[float("nan"), 0.3], [0.1, 0.1], [0.1, 0.2]], "NaN"),
        ([[0.2, float("inf")], [0.1, 0.1], [0.1, 0.2]], "point 0"),
    ],
)
def test_bad_parameters_are_named(uv, needle):
    with pytest.raises(ParameterError, match=needle):
        SURF(X, FACE, torch.tensor(uv, dtype=torch.float64))


def test_parameters_on_the_boundary_up_to_rounding_are_accepted():
    uv = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.3, 0.7]], dtype=torch.float64)
    assert torch.isfinite(SURF(X, FACE, uv)).all()


@pytest.mark.parametrize("bad", [-1, len(F)])
def test_face_id_out_of_range_is_named(bad):
    with pytest.raises(ParameterError, match=f"face id {bad} at point 1"):
        SURF(X, torch.tensor([0, bad, 2]), UV)


def test_float_face_ids_are_rejected():
    with pytest.raises(ParameterError, match="integer"):
        SURF(X, FACE.double(), UV)


def test_shape_mismatch_between_face_and_uv():
    with pytest.raises(ParameterError, match=r"\(P, 2\)"):
        SURF(X, FACE, UV[:2])


def test_uv_follows_the_vertex_dtype():
    assert SURF(X, FACE, UV.float()).dtype == torch.float64
    assert SURF(X.float(), FACE, UV).dtype == torch.float32
    uv = UV.float().requires_grad_()
    SURF(X, FACE, uv).sum().backward()
    assert uv.grad is not None and uv.grad.dtype == torch.float32


def test_integer_uv_is_rejected():
    with pytest.raises(ParameterError, match="floating"):
        SURF(X, FACE, torch.zeros((3, 2), dtype=torch.int64))


@pytest.mark.parametrize(
    ("x", "needle"),
    [
        (X[:-1], "rows"),
        (X[:, :2], "shape"),
        (X.half(), "float32 or float64"),
        (X.long(), "float32 or float64"),
        (np.asarray(V), "torch.Tensor"),
    ],
)
def test_bad_vertices_are_named(x, needle):
    with pytest.raises(ParameterError, match=needle):
        SURF(x, FACE, UV)


def test_nan_vertex_is_named():
    x = X.clone()
    x[7, 1] = float("nan")
    with pytest.raises(ParameterError, match="vertex 7"):
        SURF(x, FACE, UV)


def test_order_must_be_0_1_2():
    with pytest.raises(ParameterError, match="order"):
        SURF.evaluate(X, FACE, UV, order=3)


def test_empty_query_returns_empty():
    res = SURF.evaluate(X, torch.zeros(0, dtype=torch.int64), torch.zeros((0, 2), dtype=X.dtype))
    assert res.position.shape == (0, 3) and res.normal.shape == (0, 3)


def test_basis_rejects_unknown_derivative():
    with pytest.raises(ParameterError, match="derivative"):
        SURF.basis(FACE, UV, derivative="dw")


def test_topology_errors_are_value_errors():
    with pytest.raises(ValueError, match="degenerate"):
        loopdiff.LoopSurface([[0, 1, 1]])


def test_basis_follows_the_parameters_dtype():
    w32 = SURF.basis(FACE, UV.float())
    assert w32.dtype == torch.float32
    assert torch.allclose(w32 @ X.float(), SURF(X.float(), FACE, UV.float()), atol=1e-6)
    assert SURF.basis(FACE, UV).dtype == torch.float64
    assert SURF.basis(FACE, UV.float(), dtype=torch.float64).dtype == torch.float64
