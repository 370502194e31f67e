#!/usr/bin/env python3
"""Self test of the OpenSubdiv Loop oracle (plain python + numpy).

Run:  python3 benchmarks/opensubdiv/selftest.py

What is checked (hard failures raise AssertionError):

1. Regular torus (all valences 6): the point at (u,v)=(0,0) / (1,0) / (0,1) of
   every face equals the valence-6 Loop limit mask of c0 / c1 / c2
   ((1-6*chi) p + chi * sum(neighbours), chi = 1/12).  This pins down both the
   limit surface and the (u,v) convention.
2. Independent exactness check: uniform subdivision + closed-form Loop limit
   masks (no patches involved) give exact limit points at dyadic (u,v); the
   oracle must reproduce them to round-off on every LOOP patch.  Done on the
   torus, an icosahedron (valence 5), open grids and a disc with a valence-7
   interior vertex.
3. Partition of unity / affine invariance: translating all control points
   translates positions and leaves derivatives unchanged.
4. du, dv agree with central finite differences of positions (asserted on
   exact patches; reported per patch type, incl. end caps at low isolation).
5. A point on an edge shared by two faces gives the same position (and the
   same tangent along the edge) when evaluated from either face.
6. Second derivatives: compared with central differences of OpenSubdiv's own
   du, dv; relative errors are *reported* per patch type and per
   rotated / non-rotated sub-triangle (OpenSubdiv 3.5 is known to have a
   problem there).
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle

RNG = np.random.default_rng(12345)


# ---------------------------------------------------------------------------
# Meshes
# ---------------------------------------------------------------------------


def torus(m=8, n=8, R=2.0, r=0.7):
    """m x n torus grid, each quad split along the same diagonal: valence 6."""
    i, j = np.meshgrid(np.arange(m), np.arange(n), indexing="ij")
    a, b = 2 * np.pi * i / m, 2 * np.pi * j / n
    V = np.stack(
        [(R + r * np.cos(b)) * np.cos(a), (R + r * np.cos(b)) * np.sin(a), r * np.sin(b)], -1
    ).reshape(-1, 3)
    # Perturb so that the surface is generic (no accidental symmetries that
    # could hide a wrong orientation/permutation).
    V = V + 0.05 * RNG.standard_normal(V.shape)

    def idx(i, j):
        return (i % m) * n + (j % n)

    F = []
    for i in range(m):
        for j in range(n):
            F.append([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)])
            F.append([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)])
    return V, np.array(F)


def icosahedron():
    t = (1 + 5**0.5) / 2
    V = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        float,
    )
    F = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ]
    )
    return V + 0.02 * RNG.standard_normal(V.shape), F


def grid(m=6, n=6):
    """Flat-ish open m x n grid over [0,1]^2 (consistent diagonal)."""
    i, j = np.meshgrid(np.arange(m + 1), np.arange(n + 1), indexing="ij")
    V = np.stack([i / m, j / n, np.zeros_like(i, float)], -1).reshape(-1, 3).astype(float)
    V[:, 2] = 0.1 * np.sin(3 * V[:, 0]) * np.cos(2 * V[:, 1])

    def idx(i, j):
        return i * (n + 1) + j

    F = []
    for i in range(m):
        for j in range(n):
            F.append([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)])
            F.append([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)])
    return V, np.array(F)


def disc(k=7, rings=3):
    """Flat triangulated disc: centre vertex of valence k, then rings of
    vertices; ring r has k*r vertices (a subdivided k-gon fan)."""
    pts = [[0.0, 0.0, 0.0]]
    ring_ids = [[0]]
    for r in range(1, rings + 1):
        ids = []
        for s in range(k):
            a0, a1 = 2 * np.pi * s / k, 2 * np.pi * (s + 1) / k
            p0 = r * np.array([np.cos(a0), np.sin(a0)])
            p1 = r * np.array([np.cos(a1), np.sin(a1)])
            for t in range(r):
                p = p0 + (p1 - p0) * t / r
                ids.append(len(pts))
                pts.append([p[0], p[1], 0.05 * (p[0] ** 2 - p[1] ** 2)])
        ring_ids.append(ids)
    F = []
    for r in range(1, rings + 1):
        inner, outer = ring_ids[r - 1], ring_ids[r]
        for s in range(k):
            # sector s: outer vertices s*r .. s*r+r, inner s*(r-1) .. s*(r-1)+(r-1)
            for t in range(r):
                o0 = outer[(s * r + t) % len(outer)]
                o1 = outer[(s * r + t + 1) % len(outer)]
                if r == 1:
                    i0 = inner[0]
                    F.append([i0, o0, o1])
                    continue
                i0 = inner[(s * (r - 1) + t) % len(inner)]
                F.append([i0, o0, o1])
                if t < r - 1:
                    i1 = inner[(s * (r - 1) + t + 1) % len(inner)]
                    F.append([i0, o1, i1])
    return np.array(pts), np.array(F)


def random_uv(n, margin=0.0):
    """Uniform random points in the triangle, at least `margin` from its edges."""
    u, v = RNG.random(n), RNG.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    s = 1 - 3 * margin
    return np.stack([margin + s * u, margin + s * v], 1)


def neighbours(F, nv):
    nb = [set() for _ in range(nv)]
    for a, b, c in F:
        nb[a] |= {b, c}
        nb[b] |= {a, c}
        nb[c] |= {a, b}
    return nb


def rel(a, b):
    return np.linalg.norm(a - b, axis=-1) / np.maximum(np.linalg.norm(b, axis=-1), 1e-300)


def by_type(res, mask=None):
    """Group keys: (patch type name, rotated) for the reports."""
    names = res["patch_type_name"]
    rot = res["rotated"]
    keys = {}
    for i in range(len(names)):
        if mask is not None and not mask[i]:
            continue
        name = names[i] if res["regular"][i] or names[i] != "LOOP" else "LOOP-endcap(irregular)"
        keys.setdefault((name, bool(rot[i])), []).append(i)
    return {k: np.array(v) for k, v in sorted(keys.items())}


FAILS = []


def check(cond, msg):
    print(("  ok   " if cond else "  FAIL ") + msg)
    if not cond:
        FAILS.append(msg)


# ---------------------------------------------------------------------------
# Tests
# ---------------------------------------------------------------------------


def test_torus_vertex_masks():
    print("[1] torus: corner points = valence-6 limit masks")
    V, F = torus(8, 10)
    nb = neighbours(F, len(V))
    assert all(len(s) == 6 for s in nb)
    chi = 1.0 / 12.0
    limit = np.array([(1 - 6 * chi) * V[i] + chi * V[list(nb[i])].sum(0) for i in range(len(V))])
    fid = np.repeat(np.arange(len(F)), 3)
    uv = np.tile([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], (len(F), 1))
    r = oracle.evaluate(V, F, fid, uv)
    expected = limit[F.reshape(-1)]
    err = np.abs(r["position"] - expected).max()
    check(err < 1e-13, f"corner (0,0)->c0, (1,0)->c1, (0,1)->c2 match masks, max err {err:.2e}")
    check(bool(r["exact"].all()), "all torus patches are LOOP (exact)")
    # du at c0 points from c0 towards c1, dv towards c2 (first-order check of
    # the orientation; derivative values are checked by FD below).
    c0, c1, c2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    du0, dv0 = r["du"][0::3], r["dv"][0::3]
    check(
        bool(np.all(np.sum(du0 * (c1 - c0), 1) > 0) and np.all(np.sum(dv0 * (c2 - c0), 1) > 0)),
        "du at c0 points towards c1, dv towards c2",
    )
    print(f"      patch arrays: {r['info']['patch_arrays']}")


def test_uniform_limit(name, V, F, level, isolation=10, **kw):
    """Compare with exact limit points from uniform refinement + limit masks."""
    ukw = {k: v for k, v in kw.items() if k in ("boundary", "creases", "corners")}
    ref = oracle.uniform_limit_points(V, F, level, **ukw)
    r = oracle.evaluate(V, F, ref["face_ids"], ref["uv"], derivatives=0, isolation=isolation, **kw)
    e = np.linalg.norm(r["position"] - ref["position"], axis=1)
    scale = np.abs(V).max()
    groups = by_type(r)
    worst_exact = e[r["exact"]].max() if r["exact"].any() else 0.0
    parts = []
    for (t, rot), i in groups.items():
        parts.append(f"{t}{'(rot)' if rot else ''}: n={len(i)} max={e[i].max() / scale:.1e}")
    print(f"      {name} lvl{level} iso{isolation}: " + "; ".join(parts))
    return worst_exact / scale, r, e / scale


def test_uniform_limits():
    print("[2] exact limit points from uniform refinement + limit masks (relative to mesh size)")
    cases = [
        ("torus", *torus(6, 7), {}),
        ("icosahedron", *icosahedron(), {}),
        ("grid edge_only", *grid(5, 6), {}),
        ("grid edge_and_corner", *grid(5, 6), {"boundary": "edge_and_corner"}),
        ("disc k=7", *disc(7, 3), {}),
        ("disc k=5", *disc(5, 3), {}),
    ]
    for name, V, F, kw in cases:
        worst, r, e = test_uniform_limit(name, V, F, 3, **kw)
        check(
            worst < 1e-13, f"{name}: LOOP patches exact at dyadic points (max rel err {worst:.1e})"
        )
        # Extraordinary vertices sit at corners of GREGORY_TRIANGLE end caps,
        # whose corner points are the exact limit points.
        ne = ~r["exact"]
        if ne.any():
            print(
                f"      {name}: non-LOOP points max rel err {e[ne].max():.1e} "
                f"(these are the extraordinary vertices themselves at isolation 10)"
            )
    # Low isolation: many dyadic points fall inside end caps -> approximation.
    for name, V, F, kw in [("icosahedron", *icosahedron(), {}), ("disc k=7", *disc(7, 3), {})]:
        for endcap in ("gregory", "bspline", "bilinear"):
            worst, r, e = test_uniform_limit(
                name + f" endcap={endcap}", V, F, 4, isolation=2, endcap=endcap, **kw
            )
            ne = ~r["exact"]
            check(
                worst < 1e-13 and ne.any(),
                f"{name} iso2 endcap={endcap}: exact-flagged points exact ({worst:.1e}); "
                f"end-cap points max err {e[ne].max() if ne.any() else 0:.1e}",
            )


def test_translation(name, V, F):
    fid = RNG.integers(0, len(F), 500)
    uv = random_uv(500)
    a = oracle.evaluate(V, F, fid, uv)
    t = np.array([3.25, -1.5, 7.0])
    b = oracle.evaluate(V + t, F, fid, uv)
    ep = np.abs(b["position"] - a["position"] - t).max()
    ed = max(np.abs(b[k] - a[k]).max() for k in ("du", "dv", "duu", "duv", "dvv"))
    check(
        ep < 1e-12 and ed < 1e-9, f"{name}: translation -> pos err {ep:.1e}, deriv change {ed:.1e}"
    )


def fd_first(name, V, F, n=400, h=1e-6, **kw):
    fid = RNG.integers(0, len(F), n)
    uv = random_uv(n, margin=2 * h)
    r = oracle.evaluate(V, F, fid, uv, **kw)
    eu, ev = np.array([h, 0.0]), np.array([0.0, h])
    pu = oracle.evaluate(V, F, fid, uv + eu, derivatives=0, **kw)["position"]
    mu = oracle.evaluate(V, F, fid, uv - eu, derivatives=0, **kw)["position"]
    pv = oracle.evaluate(V, F, fid, uv + ev, derivatives=0, **kw)["position"]
    mv = oracle.evaluate(V, F, fid, uv - ev, derivatives=0, **kw)["position"]
    fu, fv = (pu - mu) / (2 * h), (pv - mv) / (2 * h)
    e = np.maximum(rel(r["du"], fu), rel(r["dv"], fv))
    # Points whose FD stencil crosses into another patch may see the (small)
    # derivative jumps between end-cap patches; keep only stencils inside one
    # patch for the hard check.
    same = np.ones(n, bool)
    for off in (eu, -eu, ev, -ev):
        pidx = oracle.evaluate(V, F, fid, uv + off, derivatives=0, **kw)["patch_index"]
        same &= pidx == r["patch_index"]
    parts = []
    for (t, rot), i in by_type(r, same).items():
        parts.append(
            f"{t}{'(rot)' if rot else ''}: n={len(i)} median={np.median(e[i]):.1e} "
            f"max={e[i].max():.1e}"
        )
    ex = same & r["exact"]
    check(
        e[ex].max() < 1e-6,
        f"{name}: du,dv vs central FD on exact patches, max rel err "
        f"{e[ex].max():.1e}\n         [{'; '.join(parts)}]",
    )


def fd_second(name, V, F, n=600, h=1e-5, **kw):
    fid = RNG.integers(0, len(F), n)
    uv = random_uv(n, margin=2 * h)
    r = oracle.evaluate(V, F, fid, uv, **kw)
    eu, ev = np.array([h, 0.0]), np.array([0.0, h])
    A = {s: oracle.evaluate(V, F, fid, uv + s * eu, derivatives=1, **kw) for s in (1, -1)}
    B = {s: oracle.evaluate(V, F, fid, uv + s * ev, derivatives=1, **kw) for s in (1, -1)}
    fuu = (A[1]["du"] - A[-1]["du"]) / (2 * h)
    fuv1 = (A[1]["dv"] - A[-1]["dv"]) / (2 * h)  # d/du of dv
    fuv2 = (B[1]["du"] - B[-1]["du"]) / (2 * h)  # d/dv of du
    fvv = (B[1]["dv"] - B[-1]["dv"]) / (2 * h)
    same = np.ones(n, bool)
    for d in (A[1], A[-1], B[1], B[-1]):
        same &= d["patch_index"] == r["patch_index"]
    out = {}
    print(
        f"      {name}: rel err of OSD duu / duv / dvv vs FD of OSD du,dv "
        f"(only FD stencils inside one patch; 'flip' = rel err of the negated value)"
    )
    for (t, rot), i in by_type(r, same).items():
        euu, evv = rel(r["duu"][i], fuu[i]), rel(r["dvv"][i], fvv[i])
        euv = np.maximum(rel(r["duv"][i], fuv1[i]), rel(r["duv"][i], fuv2[i]))
        flip = np.maximum.reduce(
            [rel(-r["duu"][i], fuu[i]), rel(-r["duv"][i], fuv1[i]), rel(-r["dvv"][i], fvv[i])]
        )
        sym = rel(fuv1[i], fuv2[i]).max()
        key = f"{t}{'(rot)' if rot else ''}"
        out[key] = (euu.max(), euv.max(), evv.max(), flip.max())
        print(
            f"        {key:24s} n={len(i):4d}  duu {euu.max():.1e}  duv {euv.max():.1e}  "
            f"dvv {evv.max():.1e}   flip {flip.max():.1e}   (FD duv symmetry {sym:.1e})"
        )
    return out


def test_edge_consistency(name, V, F, n_per_edge=5, **kw):
    """Points on shared edges from both faces: same position and tangent."""
    corner_uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    edge_faces = {}
    for f, tri in enumerate(F):
        for k in range(3):
            a, b = int(tri[k]), int(tri[(k + 1) % 3])
            edge_faces.setdefault((min(a, b), max(a, b)), []).append((f, k))
    fa, fb, uva, uvb, dua, dub = [], [], [], [], [], []
    ts = np.linspace(0.0, 1.0, n_per_edge + 2)[1:-1]
    for (a, b), lst in edge_faces.items():
        if len(lst) != 2:
            continue
        (f, k), (g, l) = lst
        for t in ts:
            # point (1-t) a + t b in both charts, a = smaller vertex id
            def chart(face, kk, a=a, b=b, t=t):
                tri = F[face]
                ia = list(tri).index(a)
                ib = list(tri).index(b)
                return (1 - t) * corner_uv[ia] + t * corner_uv[ib], corner_uv[ib] - corner_uv[ia]

            p, dp = chart(f, k)
            q, dq = chart(g, l)
            fa.append(f)
            fb.append(g)
            uva.append(p)
            uvb.append(q)
            dua.append(dp)
            dub.append(dq)
    uva, uvb, dua, dub = map(np.array, (uva, uvb, dua, dub))
    ra = oracle.evaluate(V, F, np.array(fa), uva, derivatives=1, **kw)
    rb = oracle.evaluate(V, F, np.array(fb), uvb, derivatives=1, **kw)
    ep = np.abs(ra["position"] - rb["position"]).max() / np.abs(V).max()
    ta = ra["du"] * dua[:, :1] + ra["dv"] * dua[:, 1:]
    tb = rb["du"] * dub[:, :1] + rb["dv"] * dub[:, 1:]
    et = rel(ta, tb)
    ex = ra["exact"] & rb["exact"]
    msg = (
        f"{name}: shared-edge points ({len(uva)}): pos err {ep:.1e}, tangent rel err "
        f"{et[ex].max() if ex.any() else 0:.1e} on LOOP/LOOP"
    )
    if (~ex).any():
        msg += f", {et[~ex].max():.1e} where an end cap is involved"
    check(ep < 1e-12 and (not ex.any() or et[ex].max() < 1e-10), msg)


def test_legacy_corner_option():
    print("[7] boundary corners and generateLegacySharpCornerPatches (grid, isolation 3)")
    # The grid has two one-face corners ((1,0),(0,1) in grid coords) and two
    # two-face corners.
    V, F = grid(4, 4)
    for b in ("edge_only", "edge_and_corner"):
        ref = oracle.uniform_limit_points(V, F, 5, boundary=b)
        for leg in (False, True):
            r = oracle.evaluate(
                V,
                F,
                ref["face_ids"],
                ref["uv"],
                derivatives=0,
                isolation=3,
                boundary=b,
                legacy_sharp_corners=leg,
            )
            e = np.linalg.norm(r["position"] - ref["position"], axis=1)
            wrong_regular = (r["patch_type"] == oracle.LOOP_PATCH) & r["regular"] & (e > 1e-12)
            check(
                e[r["exact"]].max() < 1e-13,
                f"{b:15s} legacy={leg!s:5s}: exact-flagged max err {e[r['exact']].max():.1e}, "
                f"exact fraction {r['exact'].mean():.3f}, regular-LOOP points that are wrong: "
                f"{wrong_regular.sum()} "
                f"(max {e[wrong_regular].max() if wrong_regular.any() else 0:.1e})",
            )


def test_creases():
    print("[8] creases / corners run")
    V, F = grid(6, 6)
    # a crease across the grid along the line i = 3
    n = 7
    edges = np.array([[3 * n + j, 3 * n + j + 1] for j in range(6)])
    for s in (1.5, 10.0):
        for inf in (True, False):
            ref = oracle.uniform_limit_points(V, F, 3, creases=(edges, s))
            r = oracle.evaluate(
                V, F, ref["face_ids"], ref["uv"], derivatives=0, creases=(edges, s), inf_sharp=inf
            )
            e = np.linalg.norm(r["position"] - ref["position"], axis=1)
            check(
                e[r["exact"]].max() < 1e-12,
                f"crease sharpness {s} inf_sharp={inf}: LOOP exact ({e[r['exact']].max():.1e}), "
                f"arrays {r['info']['patch_arrays']}",
            )
    ref = oracle.uniform_limit_points(V, F, 3, corners=([3 * n + 3], 2.0))
    r = oracle.evaluate(V, F, ref["face_ids"], ref["uv"], derivatives=0, corners=([3 * n + 3], 2.0))
    e = np.linalg.norm(r["position"] - ref["position"], axis=1)
    check(
        e[r["exact"]].max() < 1e-12,
        f"sharp interior corner vertex: LOOP exact "
        f"({e[r['exact']].max():.1e}), arrays {r['info']['patch_arrays']}",
    )


def main():
    if not oracle.available():
        print("OpenSubdiv oracle not available (build.sh failed); skipping.")
        return 0
    t0 = time.time()
    test_torus_vertex_masks()
    test_uniform_limits()
    print("[3] translation invariance (partition of unity)")
    meshes = [
        ("torus", *torus(8, 8)),
        ("icosahedron", *icosahedron()),
        ("grid", *grid(6, 6)),
        ("disc k=7", *disc(7, 3)),
    ]
    for name, V, F in meshes:
        test_translation(name, V, F)
    print("[4] first derivatives vs central finite differences")
    for name, V, F in meshes:
        fd_first(name, V, F)
    # Low isolation so that many points fall inside GREGORY_TRIANGLE caps:
    # reported only (OpenSubdiv 3.5's Gregory-triangle derivative weights
    # are not the exact derivatives of its position weights, ~2% off).
    fd_first("icosahedron iso2 (end caps)", *icosahedron(), n=1500, isolation=2)
    fd_first("disc k=7 iso2 (end caps)", *disc(7, 3), n=1500, isolation=2)
    fd_first(
        "icosahedron iso2 bspline end caps", *icosahedron(), n=1500, isolation=2, endcap="bspline"
    )
    print("[5] shared-edge consistency")
    for name, V, F in meshes:
        test_edge_consistency(name, V, F)
    print("[6] second derivatives vs FD of OpenSubdiv's own first derivatives")
    for name, V, F in meshes:
        fd_second(name, V, F)
    # Low isolation so that plenty of points fall inside GREGORY_TRIANGLE caps.
    fd_second("icosahedron iso2 (end caps)", *icosahedron(), isolation=2)
    fd_second("disc k=7 iso2 (end caps)", *disc(7, 3), isolation=2)
    test_legacy_corner_option()
    test_creases()
    print(f"done in {time.time() - t0:.1f}s; {len(FAILS)} failure(s)")
    for f in FAILS:
        print("  FAILED:", f)
    return 1 if FAILS else 0


if __name__ == "__main__":
    sys.exit(main())
