"""OpenSubdiv 3.5 reference oracle and speed baseline for loopdiff (numpy only).

This module drives the small C++ program ``osd_loop`` (``osd_loop.cpp`` in this
directory, built by ``build.sh`` into ``build/osd_loop``) through temporary
files in a raw binary format (see the header comment of ``osd_loop.cpp``), so
that ~1e6 points cost milliseconds of I/O rather than seconds of text parsing.

Conventions (identical to loopdiff's):

* A base triangle ``faces[f] = (c0, c1, c2)`` is addressed by ``(u, v)`` with
  ``c0`` at (0,0), ``c1`` at (1,0), ``c2`` at (0,1); flat weights are
  ``(1-u-v, u, v)``.  ``du = dx/du``, ``dv = dx/dv`` and the second
  derivatives are with respect to the same base-face parameters.  This is
  OpenSubdiv's ptex convention for Loop faces (verified by ``selftest.py``).

* ``exact[p]`` is True where the point lies on a regular Loop (quartic
  box-spline) patch (type LOOP *and* PatchParam::IsRegular(), with no
  unresolved crease sharpness in its neighbourhood), which is an exact
  representation of the limit surface.  Points on end caps
  (GREGORY_TRIANGLE by default; LOOP-typed but irregular with
  endcap="bspline"; TRIANGLES with endcap="bilinear") near extraordinary
  vertices / unresolved features are approximations and are flagged False.

Known OpenSubdiv 3.5 defects that this oracle passes through unchanged
(measured by ``selftest.py``):

* On *rotated* (middle) sub-triangle patches (``result["rotated"]``) the
  second derivatives duu, duv, dvv have the wrong sign (exactly negated);
  first derivatives and positions are right.  Compare second derivatives
  only where ``~rotated`` (or negate them there).
* On GREGORY_TRIANGLE end caps the derivative weights are not the
  derivatives of the position weights (du, dv ~1-3% off the finite
  differences of the positions).  End caps are flagged ``exact=False``.

Public API: :func:`available`, :func:`evaluate`, :func:`time_evaluation`,
plus :func:`uniform_limit_points` (independent exact limit positions from
uniform subdivision + Loop limit masks, used by the self test) and
:func:`uniform_refined_points` (the uniformly refined vertices themselves,
with creases, corners and boundaries: a reference for plain subdivision).
"""

from __future__ import annotations

import os
import subprocess
import tempfile

import numpy as np

__all__ = [
    "PATCH_TYPE_NAMES",
    "available",
    "binary_path",
    "evaluate",
    "time_evaluation",
    "uniform_limit_points",
    "uniform_refined_points",
]

_HERE = os.path.dirname(os.path.abspath(__file__))
_BINARY = os.path.join(_HERE, "build", "osd_loop")
_BUILD_SCRIPT = os.path.join(_HERE, "build.sh")

# Far::PatchDescriptor::Type values (OpenSubdiv 3.5).
PATCH_TYPE_NAMES = {
    0: "NON_PATCH",
    1: "POINTS",
    2: "LINES",
    3: "QUADS",
    4: "TRIANGLES",
    5: "LOOP",
    6: "REGULAR",
    7: "GREGORY",
    8: "GREGORY_BOUNDARY",
    9: "GREGORY_BASIS",
    10: "GREGORY_TRIANGLE",
}
LOOP_PATCH = 5

_BOUNDARY = {"edge_only": 0, "edge_and_corner": 1, "none": 2}
_ENDCAP = {"gregory": 0, "bspline": 1, "bilinear": 2}

_IN_MAGIC = b"LDOSDIN1"
_OUT_MAGIC = b"LDOSDOU1"

_build_attempted = False
_build_log = ""


def binary_path() -> str:
    return _BINARY


def available() -> bool:
    """True if the osd_loop binary exists or could be built now.

    The build is attempted at most once per process (it takes a few seconds,
    and a missing OpenSubdiv install will not appear in the meantime).
    """
    global _build_attempted, _build_log
    if os.path.isfile(_BINARY) and os.access(_BINARY, os.X_OK):
        return True
    if _build_attempted:
        return False
    _build_attempted = True
    try:
        r = subprocess.run(["bash", _BUILD_SCRIPT], capture_output=True, text=True, timeout=300)
        _build_log = r.stdout + r.stderr
    except (OSError, subprocess.SubprocessError) as e:  # pragma: no cover
        _build_log = str(e)
        return False
    return os.path.isfile(_BINARY) and os.access(_BINARY, os.X_OK)


def _require_binary():
    if not available():
        raise RuntimeError("OpenSubdiv oracle binary not available; build log:\n" + _build_log)


# ---------------------------------------------------------------------------
# Binary I/O
# ---------------------------------------------------------------------------


def _prepare_mesh(vertices, faces, creases, corners):
    V = np.ascontiguousarray(vertices, dtype="<f8")
    Fc = np.ascontiguousarray(faces, dtype="<i4")
    if V.ndim != 2 or V.shape[1] != 3:
        raise ValueError("vertices must be (V,3)")
    if Fc.ndim != 2 or Fc.shape[1] != 3:
        raise ValueError("faces must be (F,3) triangles (Loop scheme)")
    if Fc.size and (Fc.min() < 0 or Fc.max() >= len(V)):
        raise ValueError("face index out of range")

    # creases: (edges (E,2) int, sharpness (E,)) ; corners: (ids (C,), sharpness (C,))
    if creases is None:
        ce, cs = np.zeros((0, 2), "<i4"), np.zeros(0, "<f8")
    else:
        ce, cs = creases
        ce = np.ascontiguousarray(ce, dtype="<i4").reshape(-1, 2)
        cs = np.ascontiguousarray(np.broadcast_to(cs, (len(ce),)), dtype="<f8")
    if corners is None:
        ke, ks = np.zeros(0, "<i4"), np.zeros(0, "<f8")
    else:
        ke, ks = corners
        ke = np.ascontiguousarray(ke, dtype="<i4").reshape(-1)
        ks = np.ascontiguousarray(np.broadcast_to(ks, (len(ke),)), dtype="<f8")
    return V, Fc, ce, cs, ke, ks


def _write_input(
    path,
    mode,
    mesh,
    face_ids,
    uv,
    *,
    boundary,
    isolation,
    derivatives,
    repeats=1,
    endcap="gregory",
    inf_sharp=True,
    legacy_sharp_corners=False,
    uniform_level=0,
):
    V, Fc, ce, cs, ke, ks = mesh
    fid = np.ascontiguousarray(face_ids, dtype="<i4").reshape(-1)
    uvc = np.ascontiguousarray(uv, dtype="<f8").reshape(-1, 2)
    if len(fid) != len(uvc):
        raise ValueError("face_ids and uv must have the same length")
    if len(fid):
        if fid.min() < 0 or fid.max() >= len(Fc):
            raise ValueError("face id out of range")
        u, v = uvc[:, 0], uvc[:, 1]
        if np.any(u < 0) or np.any(v < 0) or np.any(u + v > 1 + 1e-9):
            raise ValueError("uv outside the triangle domain u,v >= 0, u+v <= 1")
    if boundary not in _BOUNDARY:
        raise ValueError(f"boundary must be one of {sorted(_BOUNDARY)}")
    if endcap not in _ENDCAP:
        raise ValueError(f"endcap must be one of {sorted(_ENDCAP)}")
    hdr = np.zeros(16, "<i4")
    hdr[:15] = [
        1,
        mode,
        len(V),
        len(Fc),
        len(fid),
        len(ce),
        len(ke),
        _BOUNDARY[boundary],
        int(isolation),
        int(derivatives),
        int(repeats),
        _ENDCAP[endcap],
        int(bool(inf_sharp)),
        int(bool(legacy_sharp_corners)),
        int(uniform_level),
    ]
    with open(path, "wb") as f:
        f.write(_IN_MAGIC)
        for a in (hdr, V, Fc, fid, uvc, ce, cs, ke, ks):
            f.write(a.tobytes())


class _OutReader:
    def __init__(self, path):
        with open(path, "rb") as f:
            self.buf = f.read()
        if self.buf[:8] != _OUT_MAGIC:
            raise RuntimeError("bad output from osd_loop")
        self.off = 8

    def take(self, dtype, n):
        a = np.frombuffer(self.buf, dtype=dtype, count=n, offset=self.off)
        self.off += a.nbytes
        return a.copy()


def _run(mode, mesh, face_ids, uv, **kw):
    _require_binary()
    with tempfile.TemporaryDirectory(prefix="osd_loop_") as td:
        fin, fout = os.path.join(td, "in.bin"), os.path.join(td, "out.bin")
        _write_input(fin, mode, mesh, face_ids, uv, **kw)
        r = subprocess.run([_BINARY, fin, fout], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"osd_loop failed ({r.returncode}): {r.stderr.strip()}")
        rd = _OutReader(fout)
        hdr = rd.take("<i4", 16)
        stats = rd.take("<f8", 8)
        arrays = rd.take("<i4", 2 * int(hdr[8])).reshape(-1, 2)
        timings = rd.take("<f8", int(hdr[9]))
        info = {
            "num_patches": int(hdr[4]),
            "num_local_points": int(hdr[5]),
            "num_refined_vertices": int(hdr[6]),
            "max_level": int(hdr[7]),
            "patch_arrays": {PATCH_TYPE_NAMES.get(int(t), str(t)): int(n) for t, n in arrays},
            "not_found": int(hdr[11]),
        }
        return rd, hdr, stats, timings, info


# ---------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------


def evaluate(
    vertices,
    faces,
    face_ids,
    uv,
    *,
    boundary="edge_only",
    creases=None,
    corners=None,
    isolation=10,
    derivatives=2,
    endcap="gregory",
    inf_sharp=True,
    legacy_sharp_corners=False,
) -> dict:
    """Evaluate the Loop limit surface with OpenSubdiv at (face_ids, uv).

    Parameters
    ----------
    vertices : (V,3) float64 control points.
    faces : (F,3) int triangles.
    face_ids : (P,) int base face per point.
    uv : (P,2) float64 base-face parameters (u,v >= 0, u+v <= 1).
    boundary : "edge_only" (Sdc VTX_BOUNDARY_EDGE_ONLY, default),
        "edge_and_corner" (VTX_BOUNDARY_EDGE_AND_CORNER) or "none".
    creases : optional ``(edges (E,2) int, sharpness (E,) float)``.
    corners : optional ``(vertex ids (C,) int, sharpness (C,) float)``.
    isolation : adaptive isolation level (1..10).
    derivatives : 0, 1 or 2 (positions / + first / + second derivatives).
    endcap : "gregory" (GREGORY_TRIANGLE, default), "bspline" or "bilinear".
    inf_sharp : useInfSharpPatch -- infinitely sharp creases become regular
        boundary-like patches (exact) instead of being isolated to the
        maximum level and end-capped.
    legacy_sharp_corners : generateLegacySharpCornerPatches; False (default)
        keeps smooth boundary corners smooth (the correct surface).

    Returns
    -------
    dict with "position", "du", "dv", "duu", "duv", "dvv" (P,3) float64
    (derivative entries present according to ``derivatives``), "exact" (P,)
    bool, "patch_type" (P,) int (Far::PatchDescriptor::Type, see
    PATCH_TYPE_NAMES), "patch_type_name" (P,) str, "depth" (P,) int,
    "rotated" (P,) bool (point lies on a rotated/middle sub-triangle patch),
    "regular" (P,) bool (PatchParam::IsRegular), "boundary_mask" (P,) int,
    "patch_index" (P,) int and "info" (patch table summary).
    """
    mesh = _prepare_mesh(vertices, faces, creases, corners)
    P = len(np.asarray(face_ids).reshape(-1))
    rd, hdr, stats, _timings, info = _run(
        0,
        mesh,
        face_ids,
        uv,
        boundary=boundary,
        isolation=isolation,
        derivatives=derivatives,
        endcap=endcap,
        inf_sharp=inf_sharp,
        legacy_sharp_corners=legacy_sharp_corners,
    )
    nd = int(hdr[3])
    out = {"position": rd.take("<f8", 3 * P).reshape(P, 3)}
    if nd >= 1:
        out["du"] = rd.take("<f8", 3 * P).reshape(P, 3)
        out["dv"] = rd.take("<f8", 3 * P).reshape(P, 3)
    if nd >= 2:
        for k in ("duu", "duv", "dvv"):
            out[k] = rd.take("<f8", 3 * P).reshape(P, 3)
    ptype = rd.take("<i4", P)
    out["patch_type"] = ptype
    out["patch_type_name"] = np.array(
        [PATCH_TYPE_NAMES.get(int(t), str(t)) for t in range(11)], dtype=object
    )[np.clip(ptype, 0, 10)]
    out["depth"] = rd.take("<i4", P)
    out["rotated"] = rd.take("<i4", P).astype(bool)
    out["regular"] = rd.take("<i4", P).astype(bool)
    out["boundary_mask"] = rd.take("<i4", P)
    out["patch_index"] = rd.take("<i4", P)
    # A regular Loop patch is exact.  NB: the patch *type* alone is not
    # enough: (a) with endcap="bspline" OpenSubdiv 3.5 emits its Loop end caps
    # as LOOP patches too (12 local points approximating the irregular
    # neighbourhood), only PatchParam::IsRegular() tells them apart; (b) at
    # the isolation level, faces next to still-sharp creases (semi-sharp with
    # sharpness > isolation, or infinitely sharp with inf_sharp=False) come
    # out as *regular* LOOP patches that ignore the sharpness.  The binary
    # checks (b) from the refiner's topology (see classifyPatches()).
    out["exact"] = rd.take("<i4", P).astype(bool)
    assert not np.any(out["exact"] & ~((ptype == LOOP_PATCH) & out["regular"]))
    info["setup_seconds"] = float(stats[0])
    out["info"] = info
    return out


def time_evaluation(
    vertices,
    faces,
    face_ids,
    uv,
    *,
    repeats=5,
    boundary="edge_only",
    creases=None,
    corners=None,
    isolation=10,
    endcap="gregory",
) -> dict:
    """Time OpenSubdiv's evaluation of positions + first derivatives.

    The PatchTable / PatchMap / refined and local points are built once
    (``setup_seconds``); then the evaluation of all P points (PatchMap lookup
    + EvaluateBasis + combination of control points) is timed in a single
    thread ``repeats`` times inside the C++ process; the median is returned.
    File I/O and process start-up are excluded.
    """
    mesh = _prepare_mesh(vertices, faces, creases, corners)
    P = len(np.asarray(face_ids).reshape(-1))
    _, _hdr, stats, timings, info = _run(
        1,
        mesh,
        face_ids,
        uv,
        boundary=boundary,
        isolation=isolation,
        derivatives=1,
        repeats=repeats,
        endcap=endcap,
    )
    sec = float(stats[1])
    return {
        "seconds_per_call": sec,
        "points": P,
        "setup_seconds": float(stats[0]),
        "points_per_second": P / sec if sec > 0 else float("inf"),
        "min_seconds_per_call": float(stats[2]),
        "all_seconds": timings.tolist(),
        "info": info,
    }


def _uniform(mode, vertices, faces, level, boundary, creases, corners) -> dict:
    mesh = _prepare_mesh(vertices, faces, creases, corners)
    rd, hdr, _, _, _ = _run(
        mode,
        mesh,
        np.zeros(0, int),
        np.zeros((0, 2)),
        boundary=boundary,
        isolation=1,
        derivatives=0,
        uniform_level=level,
    )
    N = int(hdr[10])
    return {
        "face_ids": rd.take("<i4", N),
        "uv": rd.take("<f8", 2 * N).reshape(N, 2),
        "position": rd.take("<f8", 3 * N).reshape(N, 3),
    }


def uniform_refined_points(
    vertices, faces, level, *, boundary="edge_only", creases=None, corners=None
) -> dict:
    """Positions of the level-``level`` uniformly refined vertices (plain subdivision).

    OpenSubdiv's uniform refinement (PrimvarRefiner::Interpolate), with the
    Sdc options, creases and corners given.  Same layout as
    :func:`uniform_limit_points`: every refined vertex once per base face
    containing it, with its (u,v) in that face.
    Returns {"face_ids": (N,), "uv": (N,2), "position": (N,3)}.
    """
    return _uniform(3, vertices, faces, level, boundary, creases, corners)


def uniform_limit_points(
    vertices, faces, level, *, boundary="edge_only", creases=None, corners=None
) -> dict:
    """Exact limit positions of the level-``level`` uniformly refined vertices.

    Independent of patches: uniform Loop subdivision followed by OpenSubdiv's
    closed-form limit masks (PrimvarRefiner::Limit).  Every refined vertex is
    reported once per base face containing it, with its (u,v) in that face.
    Returns {"face_ids": (N,), "uv": (N,2), "position": (N,3)}.
    """
    return _uniform(2, vertices, faces, level, boundary, creases, corners)
