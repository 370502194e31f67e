"""Limit evaluation against independent oracles (DESIGN.md §2.4, issue: loopdiff core).

Oracles: exact limit points and normals at dyadic parameters from repeated subdivision plus
Loop's limit and tangent masks (tests/oracles.py); explicit matrix powers of the local
subdivision matrix in high precision (mpmath); finite differences; affine invariance.
"""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
import torch
import trimesh
from oracles import dyadic_limit

import loopdiff
from loopdiff import boxspline, rules
from loopdiff.eigen import eigenstructure

F64 = torch.float64


def _orient(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    m = trimesh.Trimesh(v, f, process=False)
    return f[:, ::-1].copy() if m.volume < 0 else f


def bipyramid(n: int, subdivided: bool = True, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two apices of valence ``n`` over a ring of ``n`` vertices; after one Loop step each apex
    is surrounded by regular vertices."""
    rng = np.random.default_rng(seed)
    ang = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(ang), np.sin(ang), 0.1 * rng.standard_normal(n)], 1)
    v = np.vstack([[0, 0, 1.0], [0, 0, -1.0], ring])
    f = []
    for i in range(n):
        a, b = 2 + i, 2 + (i + 1) % n
        f += [(0, a, b), (1, b, a)]
    faces = _orient(v, np.array(f))
    if subdivided:
        v, faces = loopdiff.subdivide(v, faces, 1)
        v = v + 0.02 * rng.standard_normal(v.shape)
    return v, faces


def jittered(mesh: trimesh.Trimesh, seed: int = 0, amount: float = 0.05):
    rng = np.random.default_rng(seed)
    v = np.asarray(mesh.vertices) + amount * rng.standard_normal(mesh.vertices.shape)
    return v, _orient(v, np.asarray(mesh.faces))


def tetrahedron():
    v = np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])
    return v, _orient(v, np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]]))


def flipped_icosphere(seed: int = 3, flips: int = 60):
    """Icosphere(2) with random valid edge flips: valences from 3 up to ~10."""
    mesh = trimesh.creation.icosphere(subdivisions=2)
    f = np.asarray(mesh.faces).copy()
    rng = np.random.default_rng(seed)
    done = 0
    while done < flips:
        topo = loopdiff.MeshTopology.from_faces(f)
        h = int(rng.integers(3 * len(f)))
        t = int(topo.twin[h])
        fa, fb = h // 3, t // 3
        a, b = f[fa, h % 3], f[fa, (h % 3 + 1) % 3]
        c, d = f[fa, (h % 3 + 2) % 3], f[fb, (t % 3 + 2) % 3]
        if topo.valence[a] <= 3 or topo.valence[b] <= 3 or d in topo.one_ring(c):
            continue
        f[fa], f[fb] = (c, a, d), (d, b, c)
        done += 1
    return jittered(trimesh.Trimesh(mesh.vertices, f, process=False), seed)


MESHES = {
    "icosahedron": lambda: jittered(trimesh.creation.icosphere(subdivisions=0)),
    "icosphere1": lambda: jittered(trimesh.creation.icosphere(subdivisions=1)),
    "tetrahedron": tetrahedron,
    "octahedron": lambda: jittered(trimesh.Trimesh(*_octa(), process=False)),
    "box": lambda: jittered(trimesh.creation.box()),
    "flipped": flipped_icosphere,
    "valence7": lambda: bipyramid(7),
    "valence12": lambda: bipyramid(12),
    "valence30": lambda: bipyramid(30),
    "valence100": lambda: bipyramid(100, subdivided=False),
}


def _octa():
    v = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    f = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    )
    return v, _orient(v, f)


def _diag(v: np.ndarray) -> float:
    return float(np.linalg.norm(v.max(0) - v.min(0)))


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(-1))


def _dyadic_points(nf: int, level: int, count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    den = 1 << level
    pts = []
    for _ in range(count):
        f = int(rng.integers(nf))
        i = int(rng.integers(den + 1))
        pts.append((f, i, int(rng.integers(den + 1 - i))))
    # always include the three corners of face 0 and an edge midpoint
    pts += [(0, 0, 0), (0, den, 0), (0, 0, den), (0, den // 2, den // 2)]
    return pts


@pytest.mark.parametrize("name", list(MESHES))
def test_dyadic_points_match_subdivision_oracle(name):
    v, f = MESHES[name]()
    level = 2 if name == "valence100" else 3
    pts = _dyadic_points(len(f), level, 80)
    pos, nrm = dyadic_limit(v, f, pts, level)
    surf = loopdiff.LoopSurface(f)
    den = 1 << level
    face = torch.tensor([p[0] for p in pts])
    uv = torch.tensor([[p[1] / den, p[2] / den] for p in pts], dtype=F64)
    res = surf.evaluate(torch.from_numpy(v), face, uv, order=1)
    assert np.abs(res.position.numpy() - pos).max() <= 1e-12 * _diag(v)
    assert _angle(res.normal.numpy(), nrm).max() <= 1e-9


def test_faces_with_several_extraordinary_vertices_are_isolated_exactly():
    v, f = tetrahedron()
    surf = loopdiff.LoopSurface(f)
    assert surf.layout.face_refined.all()
    pts = _dyadic_points(len(f), 4, 200, seed=5)
    pos, nrm = dyadic_limit(v, f, pts, 4)
    face = torch.tensor([p[0] for p in pts])
    uv = torch.tensor([[p[1] / 16, p[2] / 16] for p in pts], dtype=F64)
    res = surf.evaluate(torch.from_numpy(v), face, uv)
    assert np.abs(res.position.numpy() - pos).max() <= 1e-12 * _diag(v)
    assert _angle(res.normal.numpy(), nrm).max() <= 1e-9


def test_regular_patch_is_the_box_spline_of_its_ring():
    v, f = bipyramid(7)
    surf = loopdiff.LoopSurface(f)
    regular = np.flatnonzero(~surf.extraordinary[f].any(1))
    rng = np.random.default_rng(0)
    fid = rng.choice(regular, 50)
    uv = rng.dirichlet([1, 1, 1], 50)[:, 1:]
    res = surf.evaluate(torch.from_numpy(v), torch.from_numpy(fid), torch.from_numpy(uv), order=2)
    ring = surf.topology.patch_ring(3 * fid)
    for row, (a, b) in enumerate(boxspline.DERIVATIVES):
        w = boxspline.evaluate_numpy(uv[:, 0], uv[:, 1], (a, b))
        expect = np.einsum("pk,pkc->pc", w, v[ring])
        got = [res.position, res.du, res.dv, res.duu, res.duv, res.dvv][row].numpy()
        assert np.abs(got - expect).max() <= 1e-12 * max(1.0, np.abs(expect).max())


def test_box_spline_table_matches_subdivision_limit():
    """The 12 polynomials (Stam's appendix) against the limit of subdivision on a regular patch."""
    v, f = bipyramid(7)
    surf = loopdiff.LoopSurface(f)
    regular = np.flatnonzero(~surf.extraordinary[f].any(1))[:10]
    level = 3
    pts = [(int(fi), i, j) for fi in regular for i, j in [(1, 2), (3, 3), (0, 5), (7, 1), (2, 0)]]
    pos, _ = dyadic_limit(v, f, pts, level)
    ring = surf.topology.patch_ring(3 * np.array([p[0] for p in pts]))
    w = boxspline.evaluate_numpy(
        np.array([p[1] for p in pts]) / 8, np.array([p[2] for p in pts]) / 8
    )
    assert np.abs(np.einsum("pk,pkc->pc", w, v[ring]) - pos).max() <= 1e-13 * _diag(v)


@pytest.mark.parametrize("name", ["icosahedron", "flipped", "valence12"])
def test_rows_of_the_basis_sum_to_one(name):
    _v, f = MESHES[name]()
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(1)
    face = torch.from_numpy(rng.integers(len(f), size=300))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], 300)[:, 1:])
    for field, total in [
        ("position", 1.0),
        ("du", 0.0),
        ("dv", 0.0),
        ("duu", 0.0),
        ("duv", 0.0),
        ("dvv", 0.0),
    ]:
        w = surf.basis(face, uv, derivative=field)
        assert w.is_sparse
        sums = torch.sparse.sum(w, dim=1).to_dense()
        assert torch.allclose(sums, torch.full_like(sums, total), atol=1e-11)


@pytest.mark.parametrize("name", ["icosahedron", "flipped", "valence7"])
def test_basis_applied_to_vertices_equals_evaluation(name):
    v, f = MESHES[name]()
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(2)
    face = torch.from_numpy(rng.integers(len(f), size=200))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], 200)[:, 1:])
    x = torch.from_numpy(v)
    res = surf.evaluate(x, face, uv, order=2)
    for field in ["position", "du", "dv", "duu", "duv", "dvv"]:
        w = surf.basis(face, uv, derivative=field)
        assert torch.allclose(w @ x, getattr(res, field), atol=1e-12, rtol=1e-12)
        csr = surf.basis_csr(face, uv, derivative=field)
        got = torch.from_numpy(csr @ v)
        assert torch.allclose(got, getattr(res, field), atol=1e-12, rtol=1e-12)


def test_affine_map_of_vertices_maps_the_surface():
    v, f = flipped_icosphere()
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal((3, 3)), rng.standard_normal(3)
    face = torch.from_numpy(rng.integers(len(f), size=100))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], 100)[:, 1:])
    p = surf(torch.from_numpy(v), face, uv).numpy()
    q = surf(torch.from_numpy(v @ a.T + b), face, uv).numpy()
    assert np.abs(p @ a.T + b - q).max() <= 1e-12 * _diag(v) * np.abs(a).max()


@pytest.mark.parametrize("name", ["icosahedron", "tetrahedron", "flipped", "valence12"])
def test_edge_points_agree_from_both_faces(name):
    v, f = MESHES[name]()
    surf = loopdiff.LoopSurface(f)
    topo = surf.topology
    h = np.arange(3 * len(f))
    t = topo.twin[h]
    s = np.random.default_rng(4).random(h.size)
    s[:6] = [0.0, 1.0, 0.5, 1e-9, 1 - 1e-9, 2.0**-40]

    def edge_uv(hh, ss):
        k = hh % 3  # edge k of the face runs from corner k to corner k+1
        uv = np.zeros((hh.size, 2))
        uv[k == 0] = np.stack([ss, 0 * ss], 1)[k == 0]
        uv[k == 1] = np.stack([1 - ss, ss], 1)[k == 1]
        uv[k == 2] = np.stack([0 * ss, 1 - ss], 1)[k == 2]
        return uv

    x = torch.from_numpy(v)
    a = surf.evaluate(x, torch.from_numpy(h // 3), torch.from_numpy(edge_uv(h, s)))
    b = surf.evaluate(x, torch.from_numpy(t // 3), torch.from_numpy(edge_uv(t, 1 - s)))
    assert (a.position - b.position).abs().max() <= 1e-12 * _diag(v)
    assert _angle(a.normal.numpy(), b.normal.numpy()).max() <= 1e-9


def _ev_patch(n: int):
    """A mesh whose vertex 0 has valence n and regular neighbours, and the faces around it."""
    v, f = bipyramid(n)
    faces0 = np.flatnonzero((f == 0).any(1))
    return v, f, faces0


@pytest.mark.parametrize("n", [3, 4, 5, 7, 8, 12, 30, 100])
def test_exactly_at_extraordinary_vertex_position_is_limit_mask_and_normal_from_tangents(n):
    if n == 3:
        v, f = tetrahedron()
        v, f = loopdiff.subdivide(v, f, 1)
        faces0 = np.flatnonzero((f == 0).any(1))
    else:
        v, f, faces0 = _ev_patch(n)
    surf = loopdiff.LoopSurface(f)
    ring = surf.topology.one_ring(0)
    assert ring.size == n
    centre, chi = rules.limit_weights(n)
    expect = centre * v[0] + chi * v[ring].sum(0)
    t1, t2 = rules.tangent_weights(n) @ v[ring]
    normal = np.cross(t1, t2) / np.linalg.norm(np.cross(t1, t2))
    corner = np.argmax(f[faces0] == 0, axis=1)
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])[corner]
    res = surf.evaluate(
        torch.from_numpy(v), torch.from_numpy(faces0), torch.from_numpy(uv), order=2
    )
    assert np.abs(res.position.numpy() - expect).max() <= 1e-12 * _diag(v)
    assert _angle(res.normal.numpy(), normal[None]).max() <= 1e-9
    for field in ["du", "dv", "duu", "duv", "dvv"]:
        assert torch.isfinite(getattr(res, field)).all()
    # limit_points agrees with the mask too
    lp = surf.limit_points(torch.from_numpy(v))[0].numpy()
    assert np.abs(lp - expect).max() <= 1e-12 * _diag(v)


def _mp_patch_oracle(n: int, ctrl: np.ndarray, st: tuple[float, float], dps: int):
    """Position and (u, v)-derivatives of a valence-n patch at local (s, t) by explicit
    high-precision powers of the subdivision matrix (no eigen-decomposition)."""
    es = eigenstructure(n)
    mpmath.mp.dps = dps
    s, t = mpmath.mpf(st[0]), mpmath.mpf(st[1])
    sigma = s + t
    level = max(1, int(mpmath.floor(1 - mpmath.log(sigma, 2))))
    while sigma * mpmath.mpf(2) ** (level - 1) < mpmath.mpf(1) / 2:
        level += 1
    while sigma * mpmath.mpf(2) ** (level - 1) > 1:
        level -= 1
    sc = mpmath.mpf(2) ** (level - 1)
    s, t = s * sc, t * sc
    if s >= 0.5:
        k, loc, sign = 0, (2 * s - 1, 2 * t), 1
    elif t >= 0.5:
        k, loc, sign = 2, (2 * s, 2 * t - 1), 1
    else:
        k, loc, sign = 1, (1 - 2 * s, 1 - 2 * t), -1
    # Rebuild the matrices with Loop's weights in high precision (the float64 entries of β and
    # 1 - nβ leave rows summing to 1 only to 1e-16, and that error is amplified by 2^n).
    beta = (mpmath.mpf(5) / 8 - (mpmath.mpf(3) / 8 + mpmath.cos(2 * mpmath.pi / n) / 4) ** 2) / n
    exact = {rules.beta(n): beta, 1 - n * rules.beta(n): 1 - n * beta}

    def mp_matrix(m: np.ndarray):
        return mpmath.matrix([[exact.get(x, mpmath.mpf(x)) for x in row] for row in m.tolist()])

    a = mp_matrix(es.subdivision_matrix)
    power = a ** (level - 1)
    pick = mp_matrix(es.picking[k])
    c = mpmath.matrix(ctrl.tolist())
    out = []
    for da, db in [(0, 0), (1, 0), (0, 1)]:
        coeff = boxspline.coefficients(((da, db),))[0]  # (15, 12) exact rationals
        mono = [loc[0] ** p * loc[1] ** q for p, q in boxspline.MONOMIALS]
        w = mpmath.matrix(
            [[sum(mono[i] * mpmath.mpf(coeff[i, j]) for i in range(15)) for j in range(12)]]
        )
        val = w * pick * power * c
        scale = (sign * mpmath.mpf(2) ** level) ** (da + db)
        out.append([val[0, j] * scale for j in range(3)])
    return out


@pytest.mark.parametrize("n", [3, 5, 7, 12])
@pytest.mark.parametrize("depth", [1, 5, 20, 40, 80])
def test_close_to_extraordinary_vertex_matches_high_precision_matrix_powers(n, depth):
    if n == 3:
        v, f = tetrahedron()
        v, f = loopdiff.subdivide(v, f, 1)
    else:
        v, f = bipyramid(n)
    surf = loopdiff.LoopSurface(f)
    face = int(np.flatnonzero(f[:, 0] == 0)[0]) if (f[:, 0] == 0).any() else None
    if face is None:
        pytest.skip("no face starts at the vertex")
    h = np.array([3 * face])
    ctrl = v[surf.topology.patch_ring(h)[0]]
    rng = np.random.default_rng(depth)
    for _ in range(3):
        d = rng.dirichlet([1, 1])
        st = (d[0] * 2.0**-depth, d[1] * 2.0**-depth)
        pos, du, dv = _mp_patch_oracle(n, ctrl, st, dps=30 + int(depth * 0.8))
        res = surf.evaluate(
            torch.from_numpy(v), torch.tensor([face]), torch.tensor([st], dtype=F64)
        )
        pos = np.array(pos, dtype=float)
        du, dv = np.array(du, dtype=float), np.array(dv, dtype=float)
        assert np.abs(res.position[0].numpy() - pos).max() <= 1e-12 * _diag(v)
        normal = np.cross(du, dv) / np.linalg.norm(np.cross(du, dv))
        assert _angle(res.normal[0].numpy(), normal) <= 1e-9
        for got, want in [(res.du[0].numpy(), du), (res.dv[0].numpy(), dv)]:
            assert np.linalg.norm(got - want) <= 1e-9 * np.linalg.norm(want)


@pytest.mark.parametrize("n", [3, 4, 5, 7, 12, 100])
def test_no_nan_or_inf_anywhere_near_extraordinary_vertex(n):
    if n == 3:
        v, f = tetrahedron()
        v, f = loopdiff.subdivide(v, f, 1)
    else:
        v, f, _ = _ev_patch(n)
    surf = loopdiff.LoopSurface(f)
    face = int(np.flatnonzero(f[:, 0] == 0)[0])
    depths = [0, 1, 2, 10, 30, 40, 52, 60, 100, 200, 500, 1000, 1070, 1074]
    uv = []
    for k in depths:
        e = 2.0**-k
        uv += [[e, 0.0], [0.0, e], [e / 2, e / 2], [e * 0.3, e * 0.1]]
    uv = torch.tensor(uv, dtype=F64)
    for dtype in [torch.float64, torch.float32]:
        uvd = uv.to(dtype)
        uvd = uvd[(uvd.sum(1) > 0) | (uv.sum(1) == 0)]
        res = surf.evaluate(
            torch.from_numpy(v).to(dtype), torch.full((len(uvd),), face), uvd, order=2
        )
        for field in ["position", "du", "dv", "duu", "duv", "dvv", "normal"]:
            assert torch.isfinite(getattr(res, field)).all(), (dtype, field)
        assert torch.allclose(
            res.normal.norm(dim=1),
            torch.ones(len(uvd), dtype=dtype),
            atol=1e-5 if dtype == torch.float32 else 1e-12,
        )


@pytest.mark.parametrize("name", ["icosahedron", "flipped", "valence7", "tetrahedron"])
def test_derivatives_match_finite_differences_on_every_tile(name):
    v, f = MESHES[name]()
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(7)
    # points on tiles n = 1..8 around corner 0 of random faces, all three sub-tiles
    face, uv = [], []
    for fi in rng.integers(len(f), size=12):
        for n in range(1, 9):
            for w in ([0.7, 0.1], [0.1, 0.7], [0.3, 0.35]):
                face.append(fi)
                uv.append(np.array(w) * 2.0 ** (1 - n))
    face = torch.tensor(face)
    uv = torch.tensor(np.array(uv), dtype=F64)
    x = torch.from_numpy(v)
    res = surf.evaluate(x, face, uv, order=2)
    h = 1e-6 * uv.sum(1, keepdim=True)
    for i, (d1, d2) in enumerate([("du", ("duu", "duv")), ("dv", ("duv", "dvv"))]):
        e = torch.zeros_like(uv)
        e[:, i] = 1
        plus = surf.evaluate(x, face, uv + h * e, order=1)
        minus = surf.evaluate(x, face, (uv - h * e).clamp(min=0), order=1)
        step = (uv + h * e - (uv - h * e).clamp(min=0))[:, i : i + 1]
        fd = (plus.position - minus.position) / step
        assert torch.allclose(fd, getattr(res, d1), rtol=1e-5, atol=1e-7 * _diag(v) / h.min())
        for j, name2 in enumerate(("du", "dv")):
            fd2 = (getattr(plus, name2) - getattr(minus, name2)) / step
            want = getattr(res, d2[j])
            scale = want.norm(dim=1, keepdim=True) + getattr(res, name2).norm(dim=1, keepdim=True)
            assert ((fd2 - want).norm(dim=1, keepdim=True) <= 1e-4 * scale).all()


def test_float32_agrees_with_float64():
    v, f = flipped_icosphere()
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(8)
    face = torch.from_numpy(rng.integers(len(f), size=2000))
    uv = rng.dirichlet([1, 1, 1], 2000)[:, 1:]
    uv[:10] = 0.0
    uv[10:20] = 2.0 ** -rng.integers(5, 60, size=(10, 1)) * np.array([0.4, 0.6])
    r64 = surf.evaluate(torch.from_numpy(v), face, torch.from_numpy(uv))
    r32 = surf.evaluate(torch.from_numpy(v).float(), face, torch.from_numpy(uv).float())
    assert r32.position.dtype == torch.float32
    assert (r32.position.double() - r64.position).abs().max() <= 1e-5 * _diag(v)
    ang = _angle(r32.normal.double().numpy(), r64.normal.numpy())
    assert ang.max() <= 1e-4


def test_batched_vertices_equal_separate_evaluations():
    v, f = flipped_icosphere()
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(9)
    xb = torch.from_numpy(np.stack([v, v * 2 + 1, v[:, ::-1].copy()]))
    face = torch.from_numpy(rng.integers(len(f), size=50))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], 50)[:, 1:])
    rb = surf.evaluate(xb, face, uv, order=2)
    assert rb.position.shape == (3, 50, 3)
    for b in range(3):
        r = surf.evaluate(xb[b], face, uv, order=2)
        for field in ["position", "du", "dvv", "normal"]:
            assert torch.allclose(getattr(rb, field)[b], getattr(r, field), atol=1e-13)


def _small_case():
    v, f = tetrahedron()  # isolated faces (virtual vertices) and valence-3 Jordan blocks
    v2, f2 = MESHES["icosahedron"]()
    return (v, f), (v2, f2)


@pytest.mark.parametrize("case", [0, 1])
def test_gradcheck_vertices_and_uv(case):
    v, f = _small_case()[case]
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(10)
    face = torch.from_numpy(rng.integers(len(f), size=6))
    uvn = rng.dirichlet([2, 2, 2], 6)[:, 1:]
    uvn[0] = [0.013, 0.004]  # deep tiles near a corner
    x = torch.from_numpy(v).requires_grad_()
    uv = torch.from_numpy(uvn).requires_grad_()

    def fn(x, uv):
        r = surf.evaluate(x, face, uv, order=2)
        return r.position, r.du, r.dv, r.duv, r.normal

    assert torch.autograd.gradcheck(fn, (x, uv), eps=1e-7, atol=1e-6)
    assert torch.autograd.gradgradcheck(lambda x, uv: fn(x, uv)[:2], (x, uv), eps=1e-7, atol=1e-5)


def test_gradient_to_vertices_is_transpose_of_basis():
    v, f = flipped_icosphere()
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(11)
    face = torch.from_numpy(rng.integers(len(f), size=500))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], 500)[:, 1:])
    x = torch.from_numpy(v).requires_grad_()
    g = torch.randn(500, 3, dtype=F64)
    (surf(x, face, uv) * g).sum().backward()
    w = surf.basis(face, uv)
    assert torch.allclose(x.grad, w.t() @ g, atol=1e-12)


def test_gradient_to_uv_is_the_derivative_field():
    v, f = flipped_icosphere()
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(12)
    face = torch.from_numpy(rng.integers(len(f), size=300))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], 300)[:, 1:]).requires_grad_()
    x = torch.from_numpy(v)
    g = torch.randn(300, 3, dtype=F64)
    (surf(x, face, uv) * g).sum().backward()
    r = surf.evaluate(x, face, uv.detach(), order=1)
    expect = torch.stack([(r.du * g).sum(1), (r.dv * g).sum(1)], 1)
    assert torch.allclose(uv.grad, expect, atol=1e-11)


def test_tessellation_is_watertight_and_on_the_limit_surface():
    v, f = flipped_icosphere()
    surf = loopdiff.LoopSurface(f)
    level = 3
    pts, tris, nrm = surf.tessellate(torch.from_numpy(v), level, return_normals=True)
    assert tris.shape == (len(f) * 4**level, 3)
    mesh = loopdiff.to_trimesh(pts, tris)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.euler_number == trimesh.Trimesh(v, f, process=False).euler_number
    grid = surf.tessellation(level)
    den = 1 << level
    ij = np.rint(grid.uv * den).astype(int)
    sample = np.random.default_rng(13).choice(len(grid.face), 60, replace=False)
    pos, normal = dyadic_limit(v, f, [(int(grid.face[s]), *ij[s]) for s in sample], level)
    assert np.abs(pts.numpy()[sample] - pos).max() <= 1e-12 * _diag(v)
    assert _angle(nrm.numpy()[sample], normal).max() <= 1e-9
    # shared vertices: no duplicate points
    assert len(np.unique(np.round(pts.numpy(), 12), axis=0)) == len(pts)


def test_limit_points_match_masks_on_every_vertex():
    v, f = flipped_icosphere()
    surf = loopdiff.LoopSurface(f)
    lp = surf.limit_points(torch.from_numpy(v)).numpy()
    for vid in range(len(v)):
        ring = surf.topology.one_ring(vid)
        c, chi = rules.limit_weights(ring.size)
        assert np.abs(lp[vid] - (c * v[vid] + chi * v[ring].sum(0))).max() <= 1e-14


def test_curvature_formulas_on_an_analytic_sphere():
    r = 2.5
    u = torch.tensor([0.3, 1.1], dtype=F64)
    w = torch.tensor([0.7, 2.0], dtype=F64)
    cu, su, cw, sw = torch.cos(u), torch.sin(u), torch.cos(w), torch.sin(w)
    # x(u, w) = r (sin u cos w, sin u sin w, cos u); outward normal
    res = loopdiff.LimitEvaluation(
        position=r * torch.stack([su * cw, su * sw, cu], 1),
        du=r * torch.stack([cu * cw, cu * sw, -su], 1),
        dv=r * torch.stack([-su * sw, su * cw, 0 * su], 1),
        duu=-r * torch.stack([su * cw, su * sw, cu], 1),
        duv=r * torch.stack([-cu * sw, cu * cw, 0 * su], 1),
        dvv=-r * torch.stack([su * cw, su * sw, 0 * su], 1),
        normal=torch.stack([su * cw, su * sw, cu], 1),
    )
    assert torch.allclose(res.gaussian_curvature, torch.full((2,), 1 / r**2, dtype=F64))
    assert torch.allclose(res.mean_curvature, torch.full((2,), -1 / r, dtype=F64))
    k1, k2 = res.principal_curvatures
    assert torch.allclose(k1, k2)


def test_basis_map_is_differentiable_and_matches_evaluation():
    v, f = flipped_icosphere()
    surf = loopdiff.LoopSurface(f)
    rng = np.random.default_rng(14)
    face = torch.from_numpy(rng.integers(len(f), size=80))
    uv = torch.from_numpy(rng.dirichlet([1, 1, 1], 80)[:, 1:])
    m = surf.basis_map(face, uv)
    x = torch.from_numpy(v).requires_grad_()
    assert torch.allclose(m @ x, surf(x, face, uv), atol=1e-13)
    xb = torch.stack([x, 2 * x])
    assert (m @ xb).shape == (2, 80, 3)
    assert torch.autograd.gradcheck(lambda y: m @ y, (x,))
    assert torch.autograd.gradgradcheck(lambda y: (m @ y) ** 2, (x,))
