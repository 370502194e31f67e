"""Independent oracles: repeated subdivision plus exact limit masks.

None of this calls the evaluator.  A dyadic parameter ``(i, j) / 2^L`` of a face is a vertex of
the ``L``-times subdivided mesh; its exact limit position is Loop's limit-position mask there and
its exact normal is ``t1 × t2`` of the tangent masks (DESIGN.md §2.1).  :func:`dyadic_limit`
covers closed untagged meshes, :func:`dyadic_limit_sharp` open meshes, creases and corners
(``refine_sharp`` levels and ``limit_stencils``); :func:`cubic_bspline` evaluates the limit
curves of boundary and crease polygons directly.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from loopdiff import rules, subdivide
from loopdiff.creases import SharpnessTags
from loopdiff.refine_sharp import limit_stencils, refine_sharp
from loopdiff.rules import VertexRule
from loopdiff.topology import MeshTopology


def locate_dyadic(face: int, i: int, j: int, level: int) -> tuple[int, int]:
    """Face of the ``level``-times refined mesh and its corner (0, 1, 2) at ``(i, j) / 2^level``.

    Uses the refinement order of :mod:`loopdiff.refine` (sub-face ``j`` of face ``f`` is
    ``4 f + j``), with integer arithmetic only.
    """
    den = 1 << level
    f, a, b = face, i, j  # point = (a, b) / den in the current face
    for _ in range(level):
        half = den // 2
        if a + b <= half:
            sub, a, b = 0, 2 * a, 2 * b
        elif a >= half:
            sub, a, b = 1, 2 * a - den, 2 * b
        elif b >= half:
            sub, a, b = 2, 2 * a, 2 * b - den
        else:
            sub, a, b = 3, den - 2 * a, den - 2 * b
        f = 4 * f + sub
    corner = {(0, 0): 0, (den, 0): 1, (0, den): 2}[(a, b)]
    return f, corner


def dyadic_limit(
    vertices: np.ndarray, faces: np.ndarray, points: list[tuple[int, int, int]], level: int
) -> tuple[np.ndarray, np.ndarray]:
    """Exact limit positions and unit normals at dyadic points ``(face, i, j)`` / ``2^level``."""
    fine_v, fine_f = subdivide(np.asarray(vertices, dtype=np.float64), faces, levels=level)
    topo = MeshTopology.from_faces(fine_f, fine_v.shape[0])
    pos, nrm = [], []
    for f, i, j in points:
        ff, corner = locate_dyadic(f, i, j, level)
        vid = int(fine_f[ff, corner])
        ring = topo.one_ring(vid)
        n = ring.size
        centre, chi = rules.limit_weights(n)
        pos.append(centre * fine_v[vid] + chi * fine_v[ring].sum(0))
        tw = rules.tangent_weights(n)
        t1, t2 = tw @ fine_v[ring]
        c = np.cross(t1, t2)
        nrm.append(c / np.linalg.norm(c))
    return np.array(pos), np.array(nrm)


# ----------------------------------------------------------------------------- sharp features
#
# Open meshes, creases and corners (OpenSubdiv's rules, ``loopdiff.refine_sharp``).  Positions:
# refine with ``refine_sharp`` until no semi-sharp feature is left, then apply
# ``limit_stencils``.  Normals: Loop's tangent masks at smooth vertices, the crease tangent
# masks of ``rules.crease_tangent_weights`` at crease vertices, and at darts and corners the two
# leading subdominant left eigenvectors of the vertex's local subdivision matrix, whose rows are
# read from ``refine_sharp`` itself (see :func:`local_eigen_limit`).


def refine_tagged(
    vertices: np.ndarray,
    faces: np.ndarray,
    levels: int,
    creases: tuple[object, object] | None = None,
    corners: tuple[object, object] | None = None,
    boundary: str = "edge_only",
) -> tuple[np.ndarray, SharpnessTags]:
    """Positions and tags after ``levels`` steps of ``refine_sharp`` (faces: ``tags.topology``)."""
    topo = MeshTopology.from_faces(faces, len(vertices), allow_boundary=True)
    tags = SharpnessTags.from_tags(topo, creases, corners, boundary)
    x = np.asarray(vertices, dtype=np.float64)
    for _ in range(levels):
        step = refine_sharp(tags)
        x, tags = step.matrix @ x, step.tags
    return x, tags


def decay_levels(tags: SharpnessTags) -> int:
    """Number of steps after which no semi-sharp feature is left (``ceil`` of the largest)."""
    s = np.concatenate([tags.edge, tags.vertex])
    s = s[np.isfinite(s) & (s > 0)]
    return int(np.ceil(s.max())) if s.size else 0


def _edge_ids(topo: MeshTopology, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Edge ids of the vertex pairs ``(a[i], b[i])``, which must be edges of ``topo``."""
    nv = topo.num_vertices
    keys = topo.edges[:, 0] * nv + topo.edges[:, 1]  # sorted (np.unique order)
    want = np.minimum(a, b) * nv + np.maximum(a, b)
    e = np.minimum(np.searchsorted(keys, want), keys.size - 1)
    assert (keys[e] == want).all()
    return e


def _spoke_edges(topo: MeshTopology, v: int, ring: np.ndarray) -> np.ndarray:
    """Edge ids of the spokes ``(v, ring[i])``."""
    return _edge_ids(topo, np.full(ring.size, v), ring)


def vertex_sector(tags: SharpnessTags, v: int, first: int) -> tuple[np.ndarray, bool]:
    """Ring positions of the sector of ``v`` that holds the face ``(v, ring[first], ...)``.

    A sector runs counter-clockwise from one sharp spoke (or boundary edge) to the next, both
    included.  A vertex with fewer than two sharp spokes and no boundary has one closed sector,
    its whole ring (``closed`` True; consecutive positions wrap around).
    """
    topo = tags.topology
    ring = topo.one_ring(v)
    n = ring.size
    sharp = np.flatnonzero(tags.edge[_spoke_edges(topo, v, ring)] > 0)
    if topo.boundary_vertex[v]:
        j = int(np.searchsorted(sharp, first, side="right")) - 1
        return np.arange(sharp[j], sharp[j + 1] + 1), False
    if sharp.size <= 1:
        return np.arange(n), True
    j = int(np.searchsorted(sharp, first, side="right")) - 1  # -1: wraps to the last sector
    start, end = int(sharp[j]), int(sharp[(j + 1) % sharp.size])
    if end <= start:
        end += n
    return np.arange(start, end + 1) % n, False


def local_matrix(tags: SharpnessTags, v: int, sector: np.ndarray) -> np.ndarray:
    """Local subdivision matrix of ``v`` and its sector ring, rows read from ``refine_sharp``.

    The fan of faces around ``v`` is refined once as a mesh of its own (with the tags of its
    spokes and of ``v``): the rows of ``v`` and of the odd vertices of its spokes depend on those
    only.  Columns and rows: ``v`` then the sector ring in order (the odd vertex of spoke ``i``
    is ring entry ``i`` one level down).  Raises if a row reaches outside the sector.
    """
    topo = tags.topology
    ring = topo.one_ring(v)
    n = ring.size
    count = n - 1 if topo.boundary_vertex[v] else n
    fan = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(count)])
    local = MeshTopology.from_faces(fan, n + 1, allow_boundary=True)
    glob = np.concatenate([[v], ring])
    edge = tags.edge[_edge_ids(topo, glob[local.edges[:, 0]], glob[local.edges[:, 1]])]
    vertex = tags.vertex[glob].copy()
    loc_tags = SharpnessTags.from_arrays(local, edge, vertex, tags.boundary)
    m = refine_sharp(loc_tags).matrix.toarray()
    spokes = _spoke_edges(local, 0, 1 + np.arange(n))
    rows = np.concatenate([[0], n + 1 + spokes[sector]])
    cols = np.concatenate([[0], 1 + sector])
    sub = m[np.ix_(rows, cols)]
    leak = np.abs(m[rows]).sum(1) - np.abs(sub).sum(1)
    assert np.abs(leak).max() < 1e-14, "a row of the local matrix reaches outside the sector"
    return sub


def local_eigen_limit(
    x: np.ndarray, tags: SharpnessTags, v: int, sector: np.ndarray, closed: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Limit position and unit normal of ``v`` in one sector from its local eigenstructure.

    The position is the left eigenvector of eigenvalue 1 (normalized to sum 1).  The tangent
    plane is spanned by the images of the left eigenvectors of the two largest subdominant
    eigenvalues ``λ2 >= λ3``; it is well defined only if they are real and positive and
    ``λ3 > |λ4|`` (else the normal depends on the direction of approach, or converges only
    logarithmically, and NaN is returned: e.g. a crease sector of 6 faces, whose eigenvalue 1/2
    is a Jordan block; corners with 3 or more faces; a tagged corner with no sharp edge).
    The sign makes the characteristic map (the right eigenvectors on the ring)
    counter-clockwise; NaN as well if that map folds over.
    """
    m = local_matrix(tags, v, sector)
    w, vl, vr = scipy.linalg.eig(m, left=True, right=True)
    order = np.argsort(-np.abs(w), kind="stable")
    w, vl, vr = w[order], vl[:, order], vr[:, order]
    assert abs(w[0] - 1.0) < 1e-12
    ctrl = x[np.concatenate([[v], tags.topology.one_ring(v)[sector]])]
    l0 = np.real(vl[:, 0])
    position = (l0 / l0.sum()) @ ctrl
    nan = np.full(3, np.nan)
    lam = w[1:3]
    next_mag = abs(w[3]) if w.size > 3 else 0.0
    if np.abs(lam.imag).max() > 1e-12 or lam.real.min() <= 0 or abs(lam[1]) - next_mag < 1e-6:
        return position, nan
    right = np.real(vr[:, 1:3])
    left = np.real(vl[:, 1:3]).T
    left = np.linalg.solve(left @ right, left)  # biorthogonal: left @ right = I
    t = left @ ctrl
    normal = np.cross(t[0], t[1])
    # Orientation of the characteristic map over the sector's faces (centre = row 0).
    k = sector.size
    pairs = [(i, i + 1) for i in range(k - 1)] + ([(k - 1, 0)] if closed else [])
    d = right[1:] - right[0]
    det = np.array([d[i, 0] * d[j, 1] - d[i, 1] * d[j, 0] for i, j in pairs])
    if not ((det > 0).all() or (det < 0).all()):
        return position, nan
    normal = normal if det[0] > 0 else -normal
    return position, normal / np.linalg.norm(normal)


def limit_normal(
    x: np.ndarray, tags: SharpnessTags, rule: np.ndarray, v: int, face: int
) -> np.ndarray:
    """Exact unit limit normal at vertex ``v`` seen from ``face`` (NaN where it is undefined).

    Smooth vertices: Loop's tangent masks (``t1 × t2``).  Crease (and boundary) vertices: the
    crease tangent masks of the face's sector, for sectors of at most 5 faces; NaN beyond (with
    6 faces the crease's eigenvalue 1/2 is a Jordan block shared with a second across mode, so
    the normal converges only logarithmically; with 7 or more two across modes decay more
    slowly than the crease).  Darts and corners: :func:`local_eigen_limit`.
    """
    topo = tags.topology
    ring = topo.one_ring(v)
    corner = int(np.flatnonzero(topo.faces[face] == v)[0])
    first = int(np.flatnonzero(ring == topo.faces[face, (corner + 1) % 3])[0])
    if rule[v] == VertexRule.SMOOTH:
        t1, t2 = rules.tangent_weights(ring.size) @ x[ring]
        c = np.cross(t1, t2)
        return c / np.linalg.norm(c)
    sector, closed = vertex_sector(tags, v, first)
    if rule[v] == VertexRule.CREASE:
        k = sector.size - 1
        if k > 5:
            return np.full(3, np.nan)
        centre, weights = rules.crease_tangent_weights(k)
        along, across = centre[:, None] * x[v] + weights @ x[ring[sector]]
        c = np.cross(along, across)
        return c / np.linalg.norm(c)
    return local_eigen_limit(x, tags, v, sector, closed)[1]


def dyadic_limit_sharp(
    vertices: np.ndarray,
    faces: np.ndarray,
    points: list[tuple[int, int, int]],
    level: int,
    creases: tuple[object, object] | None = None,
    corners: tuple[object, object] | None = None,
    boundary: str = "edge_only",
) -> tuple[np.ndarray, np.ndarray]:
    """Exact limit positions and unit normals at dyadic points ``(face, i, j) / 2^level``.

    Open meshes, creases and corners with OpenSubdiv's rules: the mesh is refined with
    ``refine_sharp`` ``max(level, ceil(max semi-sharpness))`` times, the point is then a vertex
    of the refined mesh, and its limit is ``limit_stencils``' row there.  Normals are those of
    :func:`limit_normal` (per face: at a crease the two sides differ); NaN where the limit
    normal does not exist or depends on the direction (see there).
    """
    topo = MeshTopology.from_faces(faces, len(vertices), allow_boundary=True)
    tags0 = SharpnessTags.from_tags(topo, creases, corners, boundary)
    depth = max(level, decay_levels(tags0))
    x, tags = refine_tagged(vertices, faces, depth, creases, corners, boundary)
    lim = limit_stencils(tags) @ x
    rule, _ = tags.classify()
    shift = depth - level
    fine_faces = tags.topology.faces
    pos, nrm = [], []
    cache: dict[tuple[int, int], np.ndarray] = {}
    for f, i, j in points:
        ff, corner = locate_dyadic(f, i << shift, j << shift, depth)
        vid = int(fine_faces[ff, corner])
        pos.append(lim[vid])
        key = (vid, int(fine_faces[ff, (corner + 1) % 3]))
        if key not in cache:
            cache[key] = limit_normal(x, tags, rule, vid, ff)
        nrm.append(cache[key])
    return np.array(pos), np.array(nrm)


def vertex_limits_sharp(
    vertices: np.ndarray,
    faces: np.ndarray,
    creases: tuple[object, object] | None = None,
    corners: tuple[object, object] | None = None,
    boundary: str = "edge_only",
) -> np.ndarray:
    """Exact limit position of every control vertex (unused ones unchanged)."""
    topo = MeshTopology.from_faces(faces, len(vertices), allow_boundary=True)
    depth = decay_levels(SharpnessTags.from_tags(topo, creases, corners, boundary))
    x, tags = refine_tagged(vertices, faces, depth, creases, corners, boundary)
    return (limit_stencils(tags) @ x)[: len(vertices)]


# ----------------------------------------------------------------------------- curves


def cubic_bspline(control: np.ndarray, t: np.ndarray, closed: bool = True) -> np.ndarray:
    """Uniform cubic B-spline of a control polygon, knot ``i`` at control point ``i``.

    ``closed``: periodic in ``t`` with period ``n``.  Open: ``t`` in ``[0, n - 1]``, with the
    phantom end points ``2 p_0 − p_1`` and ``2 p_{n-1} − p_{n-2}``, so that the curve
    interpolates its end points -- the limit of a crease or boundary chain between two corners
    (whose even rule keeps them fixed and whose odd rule is the midpoint).
    """
    c = np.asarray(control, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    n = len(c)
    if closed:
        i = np.floor(t).astype(int)
        s = (t - i)[:, None]
        idx = [(i - 1 + k) % n for k in range(4)]
        ext = c
    else:
        ext = np.vstack([2 * c[0] - c[1], c, 2 * c[-1] - c[-2]])
        i = np.clip(np.floor(t).astype(int), 0, n - 2)
        s = (t - i)[:, None]
        idx = [i + k for k in range(4)]  # ext[i + 1] is control point i
    b = [(1 - s) ** 3, 3 * s**3 - 6 * s**2 + 4, -3 * s**3 + 3 * s**2 + 3 * s + 1, s**3]
    return sum(bk * ext[ik] for bk, ik in zip(b, idx, strict=True)) / 6


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Boundary vertex loops of a manifold mesh, each in the direction of its half-edges."""
    f = np.asarray(faces, dtype=np.int64)
    directed = {(int(a), int(b)) for tri in f for a, b in zip(tri, np.roll(tri, -1), strict=True)}
    nxt = {a: b for a, b in directed if (b, a) not in directed}
    loops, seen = [], set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop = [start]
        while nxt[loop[-1]] != start:
            loop.append(nxt[loop[-1]])
        seen.update(loop)
        loops.append(np.array(loop))
    return loops
