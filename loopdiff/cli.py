"""Command-line interface: ``loopdiff`` (or ``python -m loopdiff``).

Subcommands: ``info``, ``repair``, ``tessellate``, ``evaluate``, ``fit-points``,
``fit-silhouettes``, ``demo``.  Run ``loopdiff COMMAND --help`` for each one's options.

Exit status: 0 on success, 2 for bad input (missing or unreadable file, invalid mesh topology,
bad parameters; the message names the file), 1 for unexpected failures, 130 on Ctrl-C.  Errors
go to stderr as ``loopdiff: error: <file>: <problem>``.  Every output file is written atomically
(a temporary file renamed over the target), so an interrupted run never leaves half a file.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
import traceback
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

__all__ = ["main"]

PROG = "loopdiff"
MESH_FORMATS = ("obj", "ply", "off", "stl", "glb")
_NORMAL_FORMATS = ("obj", "ply", "glb")  # formats that store per-vertex normals
_FIELDS = ("position", "du", "dv", "duu", "duv", "dvv", "normal")
_SCALARS = ("mean_curvature", "gaussian_curvature")
_MASKS_HOWTO = """\
masks and cameras from a mesh, in Python (e.g. to try a fit on a known shape):

  from pathlib import Path
  import numpy as np, torch, trimesh
  from PIL import Image
  from fitting.cameras import camera_sphere, save_cameras
  from fitting.raster import hard_silhouettes

  mesh = trimesh.creation.icosphere(subdivisions=3)    # or your mesh, centred at the origin
  cams = camera_sphere(12, 3.0, image_size=(128, 128))  # 12 views on a sphere of radius 3
  masks = hard_silhouettes(torch.tensor(mesh.vertices), torch.tensor(mesh.faces), cams)
  Path("masks").mkdir(exist_ok=True)
  for i, m in enumerate(masks.numpy()):                  # names sort in camera order
      Image.fromarray(m.astype(np.uint8) * 255).save(f"masks/view_{i:03d}.png")
  save_cameras(cams, "cams.json")

then: loopdiff fit-silhouettes --masks masks --cameras cams.json -o out/fit

Camera convention (fitting.cameras): OpenCV, x right, y down, z forward, X_c = R X_w + t."""


class InputError(Exception):
    """Bad user input, reported as ``loopdiff: error: <file>: <problem>`` with exit status 2."""

    def __init__(self, file: object, problem: str) -> None:
        super().__init__(f"{file}: {problem}")
        self.file = str(file)
        self.problem = problem


class _Output:
    """Verbosity-aware printing: results to stdout, diagnostics to stderr."""

    def __init__(self, quiet: bool, verbose: bool) -> None:
        self.quiet = quiet
        self.verbose = verbose

    def say(self, *args: object) -> None:
        if not self.quiet:
            print(*args, flush=True)

    def detail(self, *args: object) -> None:
        if self.verbose and not self.quiet:
            print(*args, file=sys.stderr, flush=True)


def _problem(file: object, exc: BaseException) -> str:
    """The message of ``exc`` without a leading ``<file>: `` (loopdiff's readers add one)."""
    msg = str(exc) or type(exc).__name__
    for prefix in (f"{file}: ", f"{Path(str(file))}: "):
        if msg.startswith(prefix):
            return msg[len(prefix) :]
    return msg


def _existing(path: str, what: str = "file") -> Path:
    p = Path(path)
    if not p.exists():
        raise InputError(path, "no such file")
    if p.is_dir():
        raise InputError(path, f"is a directory, expected a {what}")
    return p


# ---------------------------------------------------------------------------------- meshes
def _load_mesh(path: str, merge: bool, out: _Output) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices, faces)`` of a mesh file; with ``merge`` duplicate positions are merged."""
    verts, faces, _ = _read_mesh(path, merge, out)
    return verts, faces


def _read_mesh(
    path: str, merge: bool, out: _Output
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(vertices, faces, renumber)``: ``renumber[i]`` is the merged id of the file's vertex
    ``i`` with ``merge`` (``None`` without), so that ids in side files (``--creases``) can be
    carried over."""
    import numpy as np

    from .io import load_mesh

    _existing(path, "mesh file")
    try:
        verts, faces = load_mesh(path)
    except (ValueError, OSError) as exc:
        raise InputError(path, _problem(path, exc)) from exc
    except Exception as exc:  # trimesh raises all sorts of things on corrupt files
        raise InputError(path, f"cannot read mesh: {type(exc).__name__}: {exc}") from exc
    if not merge:
        return verts, faces, None
    import trimesh
    from scipy.spatial import cKDTree

    mesh = trimesh.Trimesh(verts, faces, process=False)
    before = len(mesh.vertices)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    merged = np.asarray(mesh.vertices, dtype=np.float64)
    # Each vertex was merged into one at (rounding aside) its own position: the nearest one.
    renumber = np.asarray(cKDTree(merged).query(verts)[1], dtype=np.int64)
    out.detail(f"{path}: merged {before} vertices into {len(merged)}")
    return merged, np.asarray(mesh.faces, dtype=np.int64), renumber


class _Features:
    """Sharp features asked for on the command line (``--crease-angle``, ``--creases``,
    ``--boundary``), turned into ``LoopSurface``'s ``creases=`` and ``boundary=``."""

    def __init__(
        self,
        angle: float | None = None,
        file_edges: np.ndarray | None = None,
        file_sharpness: np.ndarray | None = None,
        boundary: str = "edge_only",
    ) -> None:
        self.angle = angle
        self.file_edges = file_edges
        self.file_sharpness = file_sharpness
        self.boundary = boundary
        self.count = 0  # crease edges passed on by the last creases() call

    def creases(self, verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``(edges (K, 2), sharpness (K,))``: the angle-tagged edges (infinitely sharp) and the
        file's, whose sharpness wins where an edge is in both; ``None`` for no creases.  Raises
        TopologyError (from ``tag_creases``) for a mesh LoopSurface would reject anyway."""
        import numpy as np

        parts: list[tuple[np.ndarray, np.ndarray]] = []
        if self.angle is not None:
            from .creases import tag_creases

            parts.append(tag_creases(verts, faces, self.angle))
        if self.file_edges is not None and self.file_sharpness is not None:
            parts.append((self.file_edges, self.file_sharpness))
        self.count = 0
        if not parts:
            return None
        edges = np.concatenate([np.sort(e, axis=1) for e, _ in parts]).astype(np.int64)
        sharp = np.concatenate([s for _, s in parts]).astype(np.float64)
        n = max(len(verts), 1)
        # Keep the last occurrence of every edge (the file's comes after the angle's).
        keys = (edges[:, 0] * n + edges[:, 1])[::-1]
        _, first = np.unique(keys, return_index=True)
        keep = np.sort(len(keys) - 1 - first)
        self.count = len(keep)
        return edges[keep], sharp[keep]


def _read_creases(
    path: str, verts: np.ndarray, faces: np.ndarray, renumber: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """``(edges (K, 2) int64, sharpness (K,))`` from a text/CSV file of lines ``a b [sharpness]``.

    Comma or whitespace separated, ``#`` comments, one optional header line; sharpness defaults
    to ``inf`` (``inf`` or >= 10: infinitely sharp, else semi-sharp).  ``a`` and ``b`` are vertex
    ids of the mesh file (carried over by ``renumber`` when ``--merge`` merged vertices).  Every
    problem is an InputError naming the file and the line.
    """
    import numpy as np

    p = _existing(path, "crease file")
    n_v = len(verts)
    n_file = n_v if renumber is None else len(renumber)  # vertex ids as the mesh file has them
    edges, _ = _edge_counts(faces, n_v)
    edge_keys = edges[:, 0] * max(n_v, 1) + edges[:, 1]  # sorted (np.unique)
    rows: list[tuple[int, int, float]] = []
    seen: dict[tuple[int, int], int] = {}
    header_seen = False
    try:
        text_lines = p.read_text().splitlines()
    except UnicodeDecodeError as exc:
        raise InputError(path, "not a text file of crease lines 'a b [sharpness]'") from exc
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from exc
    for lineno, line in enumerate(text_lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        fields = text.replace(",", " ").split()
        where = f"line {lineno}"
        if len(fields) not in (2, 3):
            raise InputError(
                path,
                f"{where}: expected 'a b [sharpness]' (2 or 3 columns), got {len(fields)} in "
                f"{text!r}",
            )
        try:
            a, b = int(fields[0]), int(fields[1])
        except ValueError:
            if not rows and not header_seen and not _is_number(fields[0]):
                header_seen = True
                continue  # one header line, e.g. "a,b,sharpness"
            raise InputError(
                path, f"{where}: vertex ids must be integers, got {fields[0]!r} {fields[1]!r}"
            ) from None
        try:
            sharpness = float(fields[2]) if len(fields) == 3 else float("inf")
        except ValueError:
            raise InputError(
                path, f"{where}: sharpness must be a number (or inf), got {fields[2]!r}"
            ) from None
        if np.isnan(sharpness) or sharpness < 0:
            raise InputError(
                path, f"{where}: sharpness must be >= 0 (inf: infinitely sharp), got {sharpness}"
            )
        for v in (a, b):
            if not 0 <= v < n_file:
                raise InputError(path, f"{where}: vertex {v} is not in the mesh (V = {n_file})")
        if renumber is not None:
            a_m, b_m = int(renumber[a]), int(renumber[b])
            if a_m == b_m:
                raise InputError(
                    path, f"{where}: vertices {a} and {b} are one vertex after --merge"
                )
            a, b = a_m, b_m
        if a == b:
            raise InputError(path, f"{where}: ({a}, {b}) is not an edge (same vertex twice)")
        key = (min(a, b), max(a, b))
        pos = int(np.searchsorted(edge_keys, key[0] * max(n_v, 1) + key[1]))
        if pos >= len(edge_keys) or edge_keys[pos] != key[0] * max(n_v, 1) + key[1]:
            raise InputError(path, f"{where}: ({a}, {b}) is not an edge of the mesh")
        if key in seen:
            raise InputError(path, f"{where}: edge {key} is already on line {seen[key]}")
        seen[key] = lineno
        rows.append((key[0], key[1], sharpness))
    if not rows:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    return (
        np.array([r[:2] for r in rows], dtype=np.int64),
        np.array([r[2] for r in rows], dtype=np.float64),
    )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _sample_count(text: str) -> int | str | None:
    """``--sample``: ``auto``, 0 (all points) or a positive count (argparse names a bad one)."""
    return _auto_or_count(text) or None


def _auto_or_count(text: str) -> int | str:
    """``auto`` or a count >= 0 (``--mesh-samples``, ``--iterations``; argparse names a bad
    one)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        count = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or a count, got {text!r}") from None
    if count < 0:
        raise argparse.ArgumentTypeError(f"must be 'auto' or a count >= 0, got {count}")
    return count


def _fit_creases(text: str) -> float | str | None:
    """fit-points' ``--crease-angle``: ``auto``, ``none`` (None) or an angle (argparse names a
    bad one; :func:`_checked_angle` checks its range)."""
    word = text.strip().lower()
    if word in ("auto", "none"):
        return None if word == "none" else "auto"
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected 'auto', 'none' or an angle in degrees, got {text!r}"
        ) from None


def _crease_angle(args: argparse.Namespace, source: str) -> float | None:
    """``--crease-angle`` if it is a dihedral angle in [0, 180) degrees (or not given)."""
    angle = args.crease_angle
    return None if angle is None else _checked_angle(angle, source)


def _checked_angle(angle: float, source: str) -> float:
    """``angle`` if it is a dihedral angle in [0, 180) degrees, else InputError."""
    import numpy as np

    if not (np.isfinite(angle) and 0 <= angle < 180):
        raise InputError(source, f"--crease-angle must be in [0, 180) degrees, got {angle}")
    return angle


def _features(args: argparse.Namespace, out: _Output) -> tuple[np.ndarray, np.ndarray, _Features]:
    """Load ``args.mesh`` and the sharp-feature options of tessellate / evaluate."""

    angle = _crease_angle(args, args.mesh)
    verts, faces, renumber = _read_mesh(args.mesh, args.merge, out)
    features = _Features(angle=angle, boundary=args.boundary)
    if args.creases is not None:
        features.file_edges, features.file_sharpness = _read_creases(
            args.creases, verts, faces, renumber
        )
        out.detail(f"{args.creases}: {len(features.file_edges)} crease edges")
    return verts, faces, features


def _surface(
    path: str, verts: np.ndarray, faces: np.ndarray, features: _Features | None = None
) -> Any:
    """``LoopSurface`` of the mesh (open or closed, with ``features``' creases and boundary
    rule), or InputError naming the file and the topology problem."""
    from .module import LoopSurface

    try:
        if features is None:
            return LoopSurface(faces, num_vertices=len(verts))
        creases = features.creases(verts, faces)
        return LoopSurface(
            faces, num_vertices=len(verts), creases=creases, boundary=features.boundary
        )
    except ValueError as exc:  # TopologyError and friends are ValueErrors
        from .errors import TopologyError, UnsupportedTopologyError

        hint = ""
        if isinstance(exc, TopologyError) and not isinstance(exc, UnsupportedTopologyError):
            hint = f" (`{PROG} repair {path} -o FIXED.obj` makes a mesh manifold and oriented)"
        raise InputError(path, f"{exc}{hint}") from exc


def _edge_counts(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges ``(E, 2)`` and how many faces use each (works on any mesh)."""
    import numpy as np

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.sort(e, axis=1)
    e = e[e[:, 0] != e[:, 1]]
    keys, counts = np.unique(e[:, 0] * max(num_vertices, 1) + e[:, 1], return_counts=True)
    edges = np.stack([keys // max(num_vertices, 1), keys % max(num_vertices, 1)], axis=1)
    return edges, counts


def _mesh_stats(verts: np.ndarray, faces: np.ndarray) -> dict[str, Any]:
    """Counts that do not need a valid mesh."""
    import numpy as np
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from .repair import boundary_loops

    n_v = max(len(verts), int(faces.max()) + 1 if faces.size else 0)
    edges, counts = _edge_counts(faces, n_v)
    valence = np.bincount(edges.reshape(-1), minlength=n_v)
    used = np.zeros(n_v, dtype=bool)
    used[faces.reshape(-1)] = True
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_v, n_v))
    _, labels = connected_components(graph, directed=False)
    hist_vals, hist_counts = np.unique(valence[used], return_counts=True)
    # Irregular vertices: interior ones of valence != 6 and boundary ones of valence != 4 (a
    # regular boundary vertex has three faces, whose patches are polynomial).  Counted from the
    # edges alone, so the numbers mean something before the mesh is valid.
    on_boundary = np.zeros(n_v, dtype=bool)
    on_boundary[edges[counts == 1].reshape(-1)] = True
    extraordinary = used & np.where(on_boundary, valence != 4, valence != 6)
    return {
        "vertices": len(verts),
        "unused_vertices": int((~used[: len(verts)]).sum()),
        "faces": len(faces),
        "edges": len(edges),
        "components": len(np.unique(labels[used])),
        "boundary_edges": int((counts == 1).sum()),
        "boundary_loops": boundary_loops(faces, n_v),
        "non_manifold_edges": int((counts > 2).sum()),
        "valence_histogram": {int(k): int(c) for k, c in zip(hist_vals, hist_counts, strict=True)},
        "extraordinary_vertices": int(extraordinary.sum()),
        "multi_extraordinary_faces": int((extraordinary[faces].sum(axis=1) >= 2).sum()),
    }


# ---------------------------------------------------------------------------------- commands
def cmd_info(args: argparse.Namespace, out: _Output) -> int:
    verts, faces = _load_mesh(args.mesh, args.merge, out)
    stats = _mesh_stats(verts, faces)
    say = out.say
    say(f"mesh: {args.mesh}" + (" (duplicate vertices merged)" if args.merge else ""))
    say(f"vertices: {stats['vertices']} ({stats['unused_vertices']} used by no face)")
    say(f"faces: {stats['faces']}")
    say(f"edges: {stats['edges']}")
    say(f"components: {stats['components']}")
    say("valence histogram:")
    for k, c in stats["valence_histogram"].items():
        say(f"  {k:>4}: {c}")
    say(
        "extraordinary vertices (valence != 6, on a boundary != 4): "
        f"{stats['extraordinary_vertices']}"
    )
    loops = stats["boundary_loops"]
    say(f"boundary edges: {stats['boundary_edges']} (in {loops} loop{'' if loops == 1 else 's'})")
    say(f"non-manifold edges: {stats['non_manifold_edges']}")
    say(f"faces with >= 2 extraordinary vertices (isolated): {stats['multi_extraordinary_faces']}")
    if _open_manifold(verts, faces):
        from .creases import tag_creases

        # What loopdiff.tag_creases would mark as sharp (CAD feature lines): a hint, not a tag.
        sharp, _ = tag_creases(verts, faces, 30.0)
        say(
            f"crease candidates (dihedral angle > 30 deg, loopdiff.tag_creases): {len(sharp)} edges"
        )
    try:
        _surface(args.mesh, verts, faces)
    except InputError as exc:
        say(f"valid: no: {exc.problem}")
        raise
    from .repair import validity

    say(f"valid: yes ({validity(stats['boundary_loops'])})")
    return 0


def _open_manifold(verts: np.ndarray, faces: np.ndarray) -> bool:
    """Whether the mesh is manifold and consistently oriented (boundaries allowed)."""
    from .topology import MeshTopology

    try:
        MeshTopology.from_faces(faces, len(verts), allow_boundary=True)
    except ValueError:
        return False
    return True


def cmd_repair(args: argparse.Namespace, out: _Output) -> int:
    import numpy as np

    from .io import save_json, save_mesh, to_trimesh
    from .repair import repair_mesh

    _mesh_suffix(args.output)
    tol = args.merge_tolerance
    if not (np.isfinite(tol) and tol >= 0):
        raise InputError(args.mesh, f"--merge-tolerance must be finite and >= 0, got {tol}")
    verts, faces = _load_mesh(args.mesh, False, out)
    t0 = time.perf_counter()
    try:
        fixed = repair_mesh(verts, faces, merge_tolerance=tol)
    except ValueError as exc:
        raise InputError(args.mesh, str(exc)) from exc
    out.detail(f"repaired in {time.perf_counter() - t0:.3f} s")
    report = fixed.report
    if report.faces_out == 0:
        raise InputError(args.mesh, "no faces left after repair (every face was degenerate)")
    path = save_mesh(to_trimesh(fixed.vertices, fixed.faces), args.output)
    out.say(f"repaired {args.mesh} -> {path}")
    out.say(report.summary(examples=10 if out.verbose else 0))
    if args.json is not None:
        data = {"input": str(args.mesh), "output": str(path), **report.to_dict()}
        out.say(f"wrote {save_json(data, args.json)}")
    return 0


def _mesh_suffix(path: str) -> str:
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in MESH_FORMATS:
        raise InputError(
            path, f"unsupported output format {suffix or '(none)'!r}; use one of {MESH_FORMATS}"
        )
    return suffix


def cmd_tessellate(args: argparse.Namespace, out: _Output) -> int:
    import torch

    from .io import save_mesh, to_trimesh

    suffix = _mesh_suffix(args.output)
    if args.level < 0:
        raise InputError(args.mesh, f"--level must be >= 0, got {args.level}")
    verts, faces, features = _features(args, out)
    surf = _surface(args.mesh, verts, faces, features)
    t0 = time.perf_counter()
    pts, tris, nrm = surf.tessellate(torch.from_numpy(verts), args.level, return_normals=True)
    out.detail(f"tessellated in {time.perf_counter() - t0:.3f} s")
    mesh = to_trimesh(pts, tris, nrm if suffix in _NORMAL_FORMATS else None)
    path = save_mesh(mesh, args.output)
    note = "with exact limit normals" if suffix in _NORMAL_FORMATS else "no normals in this format"
    if features.count:
        note += f", {features.count} crease edges"
    out.say(f"wrote {path}: {len(pts)} vertices, {len(tris)} faces (level {args.level}, {note})")
    return 0


def _read_params(path: str) -> tuple[np.ndarray, np.ndarray]:
    """``(face (P,) int64, uv (P, 2) float64)`` from a CSV/TXT (``face,u,v``) or NPZ file."""
    import numpy as np

    p = _existing(path, "parameter file")
    suffix = p.suffix.lower()
    if suffix == ".npz":
        try:
            with np.load(p) as data:
                if "face" not in data or "uv" not in data:
                    raise InputError(path, f"needs arrays 'face' and 'uv', has {list(data.keys())}")
                face_raw, uv = np.asarray(data["face"]), np.asarray(data["uv"], dtype=np.float64)
        except InputError:
            raise
        except Exception as exc:
            raise InputError(path, f"cannot read NPZ: {exc}") from exc
        if uv.ndim != 2 or uv.shape[1] != 2 or face_raw.shape != (uv.shape[0],):
            raise InputError(
                path, f"need face (P,) and uv (P, 2), got {face_raw.shape} and {uv.shape}"
            )
    else:
        rows: list[list[float]] = []
        header_seen = False
        with open(p) as fh:
            for lineno, line in enumerate(fh, 1):
                text = line.split("#", 1)[0].strip()
                if not text:
                    continue
                fields = text.replace(",", " ").split()
                try:
                    values = [float(x) for x in fields]
                except ValueError:
                    if not rows and not header_seen:
                        header_seen = True
                        continue  # one header line, e.g. "face,u,v"
                    raise InputError(path, f"line {lineno}: not a number in {text!r}") from None
                if len(values) != 3:
                    raise InputError(
                        path, f"line {lineno}: expected 3 columns face,u,v, got {len(values)}"
                    )
                rows.append(values)
        if not rows:
            raise InputError(path, "no parameter rows (expected columns face,u,v)")
        arr = np.asarray(rows, dtype=np.float64)
        face_raw, uv = arr[:, 0], arr[:, 1:]
    face_f = np.asarray(face_raw, dtype=np.float64)
    if not np.all(np.isfinite(face_f)) or np.any(face_f != np.round(face_f)):
        i = int(np.flatnonzero(~np.isfinite(face_f) | (face_f != np.round(face_f)))[0])
        raise InputError(path, f"row {i}: face id {face_raw[i]!r} is not an integer")
    return face_f.astype(np.int64), uv


def _write_evaluation(path: str, face: np.ndarray, uv: np.ndarray, res: Any) -> Path:
    import numpy as np

    from .io import write_atomic

    arrays: dict[str, np.ndarray] = {"face": face, "uv": uv}
    for name in _FIELDS:
        arrays[name] = getattr(res, name).detach().cpu().numpy()
    for name in _SCALARS:
        arrays[name] = getattr(res, name).detach().cpu().numpy()
    if Path(path).suffix.lower() == ".npz":

        def write_npz(tmp: str) -> None:
            with open(tmp, "wb") as fh:
                np.savez(fh, allow_pickle=False, **arrays)

        return write_atomic(path, write_npz)
    header = ["face", "u", "v"]
    cols = [face[:, None].astype(np.float64), uv]
    for name in _FIELDS:
        header += [f"{name}_{c}" for c in "xyz"]
        cols.append(arrays[name])
    header += list(_SCALARS)
    cols += [arrays[name][:, None] for name in _SCALARS]
    table = np.concatenate(cols, axis=1)
    fmt = ["%d"] + ["%.17g"] * (table.shape[1] - 1)

    def write_csv(tmp: str) -> None:
        np.savetxt(tmp, table, fmt=fmt, delimiter=",", header=",".join(header), comments="")

    return write_atomic(path, write_csv)


def cmd_evaluate(args: argparse.Namespace, out: _Output) -> int:
    import torch

    suffix = Path(args.output).suffix.lower()
    if suffix not in (".csv", ".npz"):
        raise InputError(args.output, "output must end in .csv or .npz")
    verts, faces, features = _features(args, out)
    surf = _surface(args.mesh, verts, faces, features)
    face, uv = _read_params(args.params)
    try:
        res = surf.evaluate(
            torch.from_numpy(verts), torch.from_numpy(face), torch.from_numpy(uv), order=2
        )
    except ValueError as exc:  # ParameterError: face id out of range, uv outside the triangle
        raise InputError(args.params, str(exc)) from exc
    path = _write_evaluation(args.output, face, uv, res)
    out.say(f"wrote {path}: {len(face)} points (position, derivatives, normal, curvature)")
    return 0


def cmd_fit_points(args: argparse.Namespace, out: _Output) -> int:

    # Imported by name so that mypy (configured for loopdiff only) does not follow into the
    # fitting package, which is type-checked on its own.
    fitting = importlib.import_module("fitting")

    if not args.scans and args.conf is None:
        raise InputError("fit-points", "give point files (SCAN...) or --conf FILE")
    for s in args.scans:
        _existing(s, "point file")
    source = args.conf or args.scans[0]
    if args.conf is not None:
        _existing(args.conf, ".conf file")
    try:
        points, sampled = fitting.load_scan(
            args.scans or None,
            conf=args.conf,
            mesh_samples=args.mesh_samples,
            seed=args.seed,
            return_samples=True,
        )
    except (ValueError, OSError) as exc:
        raise InputError(source, _problem(source, exc)) from exc
    if sampled.any():
        out.say(
            f"{source}: fitting {len(points) - int(sampled.sum())} points / vertices and "
            f"{int(sampled.sum())} area samples of the faces"
            + (" (--mesh-samples 0: vertices only)" if args.mesh_samples == "auto" else "")
        )
    else:
        out.detail(f"loaded {len(points)} points from {source}")
    if args.voxel is not None:
        if not args.voxel > 0:
            raise InputError(source, f"--voxel must be a positive length, got {args.voxel}")
        loaded = len(points)
        points = fitting.voxel_downsample(points, args.voxel)
        out.say(f"voxel {args.voxel:g}: {loaded} points -> {len(points)} (one per voxel)")
    init = None
    if args.init is not None:
        verts, faces = _load_mesh(args.init, args.merge, out)
        _surface(args.init, verts, faces)  # topology errors name the init mesh
        init = (verts, faces)
    if args.iterations != "auto" and args.iterations < 1:
        raise InputError(source, f"--iterations must be 'auto' or >= 1, got {args.iterations}")
    if args.coarse_to_fine < 0:
        raise InputError(source, f"--coarse-to-fine must be >= 0, got {args.coarse_to_fine}")
    creases = args.crease_angle  # "auto", None or an angle
    if isinstance(creases, float):
        creases = _checked_angle(creases, source)
    try:
        result = fitting.fit_points(
            points,
            init=init,
            faces=args.faces,
            method=args.method,
            iterations=args.iterations,
            sample=args.sample,
            seed=args.seed,
            outdir=args.output,
            progress=not out.quiet,
            coarse_to_fine=args.coarse_to_fine,
            adaptive_damping=not args.fixed_damping,
            creases=creases,
            surface=args.surface,
            weights=fitting.FitWeights(robust=None if args.robust == "none" else args.robust),
        )
    except ValueError as exc:
        raise InputError(source, str(exc)) from exc
    m: dict[str, Any] = dict(result.metrics)
    diag = float(m["diagonal"])
    out.say(
        f"fit ({m['method']}, {m['iterations']} iterations, {m['status']}): "
        f"RMS {float(m['rms']):.3e} of the diagonal ({float(m['rms_absolute']):.4g} absolute, "
        f"diagonal {diag:.4g}), max {float(m['max']):.3e}, p95 {float(m['p95']):.3e}"
    )
    out.say(
        f"{m['points']} points ({m['fit_points']} fitted"
        + (f"; {m['far_points']} far outliers measured, not fitted" if m.get("far_points") else "")
        + (
            f"; {m['sparse_points']} isolated strays measured, not fitted"
            if m.get("sparse_points")
            else ""
        )
        + "), control mesh "
        f"{m['control_vertices']} vertices / {m['control_faces']} faces"
        + (f", {m['creases']} crease edges" if m.get("creases") else "")
        + f", {float(m['seconds']):.1f} s"
    )
    found = m.get("sharp_features")
    if found:
        angle = importlib.import_module("fitting.sharp_features").AUTO_CREASE_ANGLE
        out.say(
            f"sharp features ({found['kinked']} of {found['tested']} sharp control edges tested "
            "kink in the data): "
            + (
                "no, a smooth surface"
                if not found["sharp"]
                else f"yes, {m['creases']} crease edges (dihedral angle > {angle:g} deg)"
                if m.get("creases")
                else f"yes, but no control edge is sharper than {angle:g} deg: a smooth surface"
            )
            + " (--crease-angle DEG|none to choose)"
        )
    outdir = Path(args.output)
    written = sorted(p.name for p in outdir.iterdir() if p.is_file() and not p.name.startswith("."))
    out.say(f"outputs in {outdir}/: {', '.join(written)}")
    if m["status"] == "interrupted":
        print(f"{PROG}: interrupted; the best mesh so far is in {outdir}/", file=sys.stderr)
        return 130
    return 0


def _outdir(path: str) -> Path:
    """``path`` as an output folder; InputError if a file is in the way (mkdir would fail late)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(path, "exists and is not a folder")
    return p


def _parse_stages(text: str, source: str) -> tuple[tuple[int, int], ...]:
    """``"4:60,2:60,1:50"`` → ``((4, 60), (2, 60), (1, 50))`` (reduction:steps per stage)."""
    stages = []
    for item in text.split(","):
        parts = item.strip().split(":")
        try:
            reduction, steps = (int(x) for x in parts)
        except ValueError:
            reduction, steps = 0, -1  # reported below with the item
        if len(parts) != 2 or reduction < 1 or steps < 0:
            raise InputError(
                source,
                f"--stages: expected REDUCTION:STEPS pairs (REDUCTION >= 1, STEPS >= 0) "
                f"separated by commas, e.g. '4:60,2:60,1:50'; got {item.strip()!r} in {text!r}",
            )
        stages.append((reduction, steps))
    return tuple(stages)


def _load_masks(sources: list[str]) -> tuple[Any, str]:
    """``((N, H, W) masks, source)``: one folder (its images sorted by name) or image files.

    fitting's messages start with the file they are about (``<file>: ...`` or ``<file> is
    empty: ...``); that file becomes the InputError's, so the usual format holds.
    """
    silhouettes = importlib.import_module("fitting.silhouettes")

    if len(sources) == 1 and Path(sources[0]).is_dir():
        folder = sources[0]
        source: str = folder
        candidates = [str(p) for p in Path(folder).iterdir()] + [folder]
        arg: Any = folder
    else:
        if len(sources) == 1 and not Path(sources[0]).exists():
            raise InputError(sources[0], "no such file or folder")
        for s in sources:
            _existing(s, "mask image (or give one folder)")
        source = sources[0] if len(sources) == 1 else f"{sources[0]} ... ({len(sources)} files)"
        candidates = list(sources)
        arg = list(sources)
    try:
        return silhouettes.load_masks(arg), source
    except ValueError as exc:
        msg = str(exc)
        for name in sorted(candidates, key=len, reverse=True):
            if msg.startswith(f"{name}: "):
                raise InputError(name, msg[len(name) + 2 :]) from exc
            if msg.startswith(f"{name} "):  # "<file> is empty: ...", "<file> has size ..."
                raise InputError(name, "mask " + msg[len(name) + 1 :]) from exc
        raise InputError(source, msg) from exc


def _load_checkpoint(path: str) -> None:
    """Check that ``path`` is a silhouette-fit checkpoint whose mesh LoopSurface accepts."""
    import numpy as np

    _existing(path, "checkpoint file")
    if not zipfile.is_zipfile(path):  # np.load would try to unpickle anything else
        raise InputError(path, "not a checkpoint.npz (the NPZ file fit-silhouettes writes)")
    try:
        with np.load(path, allow_pickle=False) as ck:
            missing = [k for k in ("vertices", "faces", "history", "steps") if k not in ck]
            if missing:
                raise InputError(path, f"not a fit-silhouettes checkpoint (no {missing})")
            verts, faces = np.asarray(ck["vertices"]), np.asarray(ck["faces"])
    except InputError:
        raise
    except Exception as exc:
        raise InputError(path, f"cannot read checkpoint: {exc}") from exc
    _surface(path, verts, faces)


def cmd_fit_silhouettes(args: argparse.Namespace, out: _Output) -> int:
    # Imported by name, as in cmd_fit_points (mypy checks loopdiff only).
    silhouettes = importlib.import_module("fitting.silhouettes")
    cameras_mod = importlib.import_module("fitting.cameras")

    outdir = _outdir(args.output)
    # Every input is read and checked before the fit starts, so that a bad one stops the run
    # before anything is written to OUTDIR.
    masks, source = _load_masks(args.masks)
    _existing(args.cameras, "camera file")
    try:
        cameras = cameras_mod.load_cameras(args.cameras)
    except UnicodeDecodeError as exc:  # a binary file (an image?) given as the camera file
        raise InputError(args.cameras, "not a JSON camera file (not text)") from exc
    except (ValueError, OSError) as exc:
        raise InputError(args.cameras, _problem(args.cameras, exc)) from exc
    try:
        cameras_mod.check_cameras_match(cameras, tuple(masks.shape))
    except ValueError as exc:
        raise InputError(args.cameras, f"{exc}; masks: {source}") from exc
    options: dict[str, Any] = {}
    if "stages" in args:
        options["stages"] = _parse_stages(args.stages, source)
    if "faces" in args:
        if args.faces < 20:
            raise InputError(source, f"--faces must be >= 20, got {args.faces}")
        options["faces"] = args.faces
    if args.time_limit is not None and not args.time_limit > 0:
        raise InputError(source, f"--time-limit must be > 0 seconds, got {args.time_limit}")
    init = None
    if args.init is not None:
        verts, faces = _load_mesh(args.init, args.merge, out)
        _surface(args.init, verts, faces)  # topology errors name the init mesh
        init = (verts, faces)
    if args.resume is not None:
        _load_checkpoint(args.resume)
    out.detail(f"{len(masks)} masks of {masks.shape[1]}x{masks.shape[2]} (H x W) from {source}")
    try:
        result = silhouettes.fit_silhouettes(
            masks,
            cameras,
            init=init,
            method=args.method,
            time_limit=args.time_limit,
            resume=args.resume,
            outdir=outdir,
            progress=not out.quiet,
            **options,
        )
    except ValueError as exc:
        # What is left is about masks and cameras together (an object behind a camera, an
        # empty visual hull): the camera file is the likelier culprit.
        start = args.init or args.resume
        note = f" (initial mesh: {start})" if start and str(exc).startswith("camera ") else ""
        raise InputError(args.cameras, f"{exc}{note}") from exc
    m: dict[str, Any] = dict(result.metrics)
    per_view = [float(v) for v in m["iou_per_view"]]
    worst = min(range(len(per_view)), key=per_view.__getitem__)
    out.say(
        f"fit ({m['method']}, {m['steps']} steps, {m['status']}): IoU mean {float(m['iou']):.4f}, "
        f"min {per_view[worst]:.4f} (view {worst}) on {m['views']} training views of "
        f"{m['image_size'][0]}x{m['image_size'][1]} (H x W)"
    )
    out.say(
        f"control mesh {m['control_vertices']} vertices / {m['control_faces']} faces, "
        f"{float(m['seconds']):.1f} s"
    )
    written = sorted(p.name for p in outdir.iterdir() if p.is_file() and not p.name.startswith("."))
    out.say(f"outputs in {outdir}/: {', '.join(written)}")
    if m["status"] == "interrupted":
        print(f"{PROG}: interrupted; the best mesh so far is in {outdir}/", file=sys.stderr)
        return 130
    return 0


def cmd_demo(args: argparse.Namespace, out: _Output) -> int:
    # The main job (fitting.demo), which also writes loopdiff.demo's pictures into surface/.
    demo = importlib.import_module("fitting.demo")

    _outdir(args.out)
    argv = ["--out", args.out]
    if args.quick:
        argv.append("--quick")
    if args.no_bunny:
        argv.append("--no-bunny")
    if out.quiet:
        argv.append("--quiet")
    return int(demo.main(argv) or 0)


# ---------------------------------------------------------------------------------- parser
class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    pass


def _global_flags(defaults: bool) -> argparse.ArgumentParser:
    """``--quiet``/``--verbose``, accepted before and after the subcommand."""
    p = argparse.ArgumentParser(add_help=False)
    kw: dict[str, Any] = {} if defaults else {"default": argparse.SUPPRESS}
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="print only errors", **kw)
    g.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="print details (timings, merges) and tracebacks of unexpected errors",
        **kw,
    )
    return p


_FEATURES_HELP = (
    "Sharp features: --crease-angle DEG makes every edge whose dihedral angle exceeds DEG an "
    "infinitely sharp crease (loopdiff.tag_creases), --creases FILE adds the edges listed there "
    "(its sharpness wins for an edge in both); a vertex where three or more creases meet "
    "becomes a corner."
)


def _feature_options(p: argparse.ArgumentParser) -> None:
    """``--crease-angle``, ``--creases`` and ``--boundary`` (LoopSurface's tags)."""
    from .creases import BOUNDARY_OPTIONS

    p.add_argument(
        "--crease-angle",
        type=float,
        metavar="DEG",
        help="tag the edges with a dihedral angle > DEG degrees as infinitely sharp creases",
    )
    p.add_argument(
        "--creases",
        metavar="FILE",
        help="crease edges: a text/CSV file of lines 'a b [sharpness]' (vertex ids of MESH, "
        "comma or whitespace separated, '#' comments, one optional header line); sharpness "
        "defaults to inf, >= 10 is infinitely sharp, smaller values are semi-sharp",
    )
    p.add_argument(
        "--boundary",
        choices=BOUNDARY_OPTIONS,
        default="edge_only",
        help="boundary rule (OpenSubdiv's VTX_BOUNDARY_*): edge_only keeps boundaries smooth "
        "cubic B-splines; edge_and_corner also makes boundary vertices with one face sharp "
        "corners",
    )


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog=PROG,
        description=(
            "Exact Loop subdivision limit surfaces: inspect control meshes, tessellate and "
            "evaluate their limit surfaces, fit them to point clouds and multi-view silhouettes."
        ),
        epilog=(
            "exit status: 0 ok, 2 bad input (missing file, invalid mesh, bad parameters), "
            "1 unexpected failure, 130 interrupted.\n"
            "Run 'loopdiff COMMAND --help' for the options of a command."
        ),
        formatter_class=_Formatter,
        parents=[_global_flags(defaults=True)],
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    flags = _global_flags(defaults=False)
    merge_help = (
        "merge vertices with identical positions before checking (meshes split at texture or "
        "normal seams, e.g. Spot); by default vertex ids are kept as in the file"
    )
    mesh_help = "manifold, consistently oriented triangle control mesh (closed or open)"

    p = sub.add_parser(
        "info",
        help="describe a control mesh and check that it can be evaluated",
        description=(
            "Print vertex/face/component counts, the valence histogram, extraordinary vertices, "
            "faces with two or more extraordinary vertices, boundary edges and loops, crease "
            "candidates and whether the mesh is a valid Loop control mesh: manifold and "
            "consistently oriented, closed or open (boundaries are evaluated with OpenSubdiv's "
            "edge-only rule).  Exits 2 if it is not, naming the offending edge or vertex; with "
            "--quiet only the exit status and the error are printed."
        ),
        formatter_class=_Formatter,
        parents=[flags],
    )
    p.add_argument("mesh", metavar="MESH", help="triangle mesh (OBJ, PLY, OFF, STL, GLB, ...)")
    p.add_argument("--merge", action="store_true", help=merge_help)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser(
        "repair",
        help="repair a triangle mesh into a manifold, consistently oriented control mesh",
        description=(
            "Merge duplicate vertices by position (also across texture and normal seams), drop "
            "degenerate and duplicate faces (a face and its reversed copy cancel), flip away "
            "zero-area faces, split non-manifold vertices (one copy per fan), peel faces off "
            "non-manifold edges (faces stay glued in pairs within one sheet), orient every "
            "component consistently (closed ones outward) and remove unreferenced vertices.  "
            "Prints what changed, the boundary loops left (boundaries are kept: LoopSurface "
            "evaluates open meshes too) and whether the result is a valid control mesh.  "
            "Details: loopdiff.repair."
        ),
        formatter_class=_Formatter,
        parents=[flags],
    )
    p.add_argument("mesh", metavar="MESH", help="triangle mesh (OBJ, PLY, OFF, STL, GLB, ...)")
    p.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="OUT",
        help=f"repaired mesh; format from the suffix: {', '.join(MESH_FORMATS)}",
    )
    p.add_argument(
        "--merge-tolerance",
        type=float,
        default=1e-9,
        metavar="REL",
        help="merge vertices closer than REL times the bounding-box diagonal (0: exact only)",
    )
    p.add_argument("--json", metavar="FILE", help="also write the report (counts and ids) as JSON")
    p.set_defaults(func=cmd_repair)

    p = sub.add_parser(
        "tessellate",
        help="write the limit surface as a crack-free triangle mesh",
        description=(
            "Sample the exact limit surface on a level-L grid of every control face (4**L "
            "triangles per face, seam points shared, so the result has no cracks and is "
            "watertight where the control mesh is closed) and write it with the exact limit "
            "normals where the format stores normals (OBJ, PLY, GLB).  Open control meshes are "
            "fine: a boundary becomes the cubic B-spline of its control polygon.  " + _FEATURES_HELP
        ),
        formatter_class=_Formatter,
        parents=[flags],
    )
    p.add_argument("mesh", metavar="MESH", help=mesh_help)
    p.add_argument("-l", "--level", type=int, default=3, help="tessellation level L (>= 0)")
    p.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="OUT",
        help=f"output mesh; format from the suffix: {', '.join(MESH_FORMATS)}",
    )
    p.add_argument("--merge", action="store_true", help=merge_help)
    _feature_options(p)
    p.set_defaults(func=cmd_tessellate)

    p = sub.add_parser(
        "evaluate",
        help="evaluate the limit surface at given (face, u, v) parameters",
        description=(
            "Evaluate positions, first and second derivatives (du, dv, duu, duv, dvv), unit "
            "normals and mean and Gaussian curvature at the given parameters.  Parameters: a "
            "CSV/TXT file with columns face,u,v (comma or whitespace separated, header "
            "optional, '#' comments) or an NPZ file with arrays 'face' (P,) and 'uv' (P, 2); "
            "u, v >= 0, u + v <= 1.  Output: CSV (one row per point: face,u,v,position_x,..., "
            "mean_curvature,gaussian_curvature) or NPZ (one array per quantity).  Open control "
            "meshes are fine.  " + _FEATURES_HELP
        ),
        formatter_class=_Formatter,
        parents=[flags],
    )
    p.add_argument("mesh", metavar="MESH", help=mesh_help)
    p.add_argument(
        "-p", "--params", required=True, metavar="FILE", help="parameters (.csv, .txt or .npz)"
    )
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="results (.csv or .npz)")
    p.add_argument("--merge", action="store_true", help=merge_help)
    _feature_options(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "fit-points",
        help="fit a Loop control mesh to point clouds / range scans",
        description=(
            "Fit the limit surface of a control mesh to points (fitting.fit_points): exact foot "
            "points alternate with a solve for the control vertices.  Points come from SCAN "
            "files (PLY, OBJ, OFF, STL, XYZ/TXT/CSV/PTS/ASC, NPY/NPZ; concatenated as they are) or "
            "from the registered scans of a Stanford .conf file.  Writes control.obj, control.ply, "
            "limit.ply, metrics.json, a checkpoint and pictures to OUTDIR; Ctrl-C stops with "
            "the best mesh so far on disk."
        ),
        formatter_class=_Formatter,
        parents=[flags],
    )
    p.add_argument("scans", nargs="*", metavar="SCAN", help="point files")
    p.add_argument("--conf", metavar="FILE", help="Stanford .conf file (instead of SCAN files)")
    p.add_argument(
        "--mesh-samples",
        type=_auto_or_count,
        default="auto",
        metavar="N",
        help="also fit N area-uniform samples of the faces of every SCAN file that is a mesh "
        "(auto: 30,000; 0: its vertices only, which can sample its surface very unevenly)",
    )
    p.add_argument(
        "--voxel",
        type=float,
        metavar="L",
        help="replace the points of every voxel of edge L (the data's units) by their centroid "
        "before fitting: evens out the density where several scans overlap (default: off)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--init", metavar="MESH", help="initial control mesh (default: built)")
    g.add_argument(
        "--faces", type=int, default=2000, help="face count of the automatically built mesh"
    )
    p.add_argument("--merge", action="store_true", help="merge duplicate vertices of --init")
    p.add_argument("--method", choices=("lm", "adam", "lbfgs"), default="lm", help="solver")
    p.add_argument(
        "--iterations",
        type=_auto_or_count,
        default="auto",
        help="outer iterations at most (auto: 8, more while the last lowered the RMS by over "
        "5 %%, up to 24)",
    )
    p.add_argument(
        "--sample",
        type=_sample_count,
        default="auto",
        help="fit on this many random points (0: all; auto: 30,000 or 12 per control face, "
        "whichever is more)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument(
        "--coarse-to-fine",
        type=int,
        default=0,
        metavar="N",
        help="fit a mesh with 4^N times fewer faces (or --init) first, then N times: "
        "Loop-subdivide and refit",
    )
    p.add_argument(
        "--robust",
        # fitting.objective.ROBUST_LOSSES, spelt out: the parser does not import fitting
        # (tests/test_cli.py checks that the two agree).
        choices=("cauchy", "geman-mcclure", "huber", "none"),
        default="cauchy",
        help="robust loss of the distances: cauchy (default); geman-mcclure for data with "
        "many stray points near the object (also discounts parts the initial mesh lacks); "
        "none: least squares",
    )
    p.add_argument(
        "--fixed-damping",
        action="store_true",
        help="--method lm: keep the point-to-point weight fixed instead of adapting it "
        "between iterations like Levenberg-Marquardt damping",
    )
    p.add_argument(
        "--crease-angle",
        type=_fit_creases,
        default="auto",
        metavar="auto|none|DEG",
        help="sharp creases of the initial control mesh: DEG makes every edge whose dihedral "
        "angle exceeds DEG an infinitely sharp crease; none: a smooth surface; auto (default): "
        "40 where the points show sharp feature lines (fitting.sharp_features), else none",
    )
    p.add_argument(
        "--surface",
        choices=("auto", "closed", "open"),
        default="auto",
        help="the built initial mesh: closed where the points enclose a volume, else open (a "
        "single range scan, a terrain); closed: refuse open data; open: always a sheet",
    )
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")
    p.set_defaults(func=cmd_fit_points)

    p = sub.add_parser(
        "fit-silhouettes",
        help="fit a Loop control mesh to multi-view silhouettes (masks + calibrated cameras)",
        description=(
            "Fit the limit surface of a control mesh to the silhouettes of calibrated views "
            "(fitting.silhouettes.fit_silhouettes): the limit tessellation is rendered with a "
            "soft rasterizer into every view and optimized for IoU, coarse to fine.  The start "
            "is the visual hull of the masks (decimated to --faces) unless --init is given.  "
            "Writes control.obj, control.ply, limit.ply, metrics.json, overlays.png, "
            "convergence.png and a checkpoint to OUTDIR; Ctrl-C stops with the best mesh so "
            "far on disk, --resume continues from the checkpoint."
        ),
        epilog=_MASKS_HOWTO,
        formatter_class=_Formatter,
        parents=[flags],
    )
    p.add_argument(
        "--masks",
        required=True,
        nargs="+",
        metavar="DIR_OR_FILES",
        help="a folder of mask images (PNG/JPG/BMP, taken in name order) or the image files, one "
        "per camera in the camera file's order; alpha channel if any, else grey > 50%% is inside",
    )
    p.add_argument(
        "--cameras", required=True, metavar="FILE", help="camera file (fitting.cameras JSON)"
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--init", metavar="MESH", help="initial control mesh instead of the visual hull")
    # --faces and --stages default to fit_silhouettes' own defaults (the schedule is chosen from
    # how close the start is), so they are only passed on when given.
    g.add_argument(
        "--faces",
        type=int,
        default=argparse.SUPPRESS,
        help="face count of the visual-hull start (default: fit_silhouettes' faces)",
    )
    g.add_argument("--resume", metavar="CHECKPOINT", help="continue from a checkpoint.npz")
    p.add_argument("--merge", action="store_true", help="merge duplicate vertices of --init")
    p.add_argument("--method", choices=("adam", "lbfgs"), default="adam", help="optimizer")
    p.add_argument(
        "--stages",
        default=argparse.SUPPRESS,
        metavar="R:N,...",
        help="coarse to fine, N steps on the masks reduced R times per stage, e.g. "
        "'4:60,2:80,1:400' (default: '1:150' when the start is close, as the visual hull is, "
        "else '4:60,2:80,1:400')",
    )
    p.add_argument(
        "--time-limit", type=float, metavar="S", help="stop after S seconds (keeps the best mesh)"
    )
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")
    p.set_defaults(func=cmd_fit_silhouettes)

    p = sub.add_parser(
        "demo",
        help="run the main job: fits to scans, plus the exact-evaluation pictures",
        description=(
            "Run fitting.demo (what 'make demo' runs): the exact-evaluation pictures of "
            "loopdiff.demo in OUT/surface, a fit to a synthetic scan of a known surface in "
            "OUT/synthetic (with its distance to the true surface) and, where "
            "../shared/data/bunny-scans (or $LOOPDIFF_DATA) has it, a fit to the Stanford bunny "
            "scan in OUT/bunny."
        ),
        formatter_class=_Formatter,
        parents=[flags],
    )
    p.add_argument("--out", default="out/demo", metavar="DIR", help="output folder")
    p.add_argument(
        "--quick", action="store_true", help="smaller synthetic fit and no bunny (about a minute)"
    )
    p.add_argument("--no-bunny", action="store_true", help="skip the bunny scan fit")
    p.set_defaults(func=cmd_demo)
    return parser


def _error(file: str | None, problem: str) -> None:
    where = f"{file}: " if file else ""
    print(f"{PROG}: error: {where}{problem}", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (never raises SystemExit)."""
    try:
        try:
            args = build_parser().parse_args(list(argv) if argv is not None else None)
        except SystemExit as exc:  # --help, --version, usage errors (argparse prints them)
            return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
        out = _Output(quiet=args.quiet, verbose=args.verbose)
        func: Callable[[argparse.Namespace, _Output], int] = args.func
        try:
            return func(args, out)
        except InputError as exc:
            _error(exc.file, exc.problem)
            if out.verbose:
                traceback.print_exc()
            return 2
        except SystemExit as exc:  # e.g. the demo's own argument checks
            if isinstance(exc.code, int) or exc.code is None:
                return exc.code or 0
            _error(None, str(exc.code))
            return 2
        except KeyboardInterrupt:
            raise
        except Exception as exc:
            _error(None, f"unexpected {type(exc).__name__}: {exc}")
            if out.verbose:
                traceback.print_exc()
            else:
                print(f"{PROG}: run with --verbose for the traceback", file=sys.stderr)
            return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr, flush=True)
        return 130
    except BrokenPipeError:  # e.g. `loopdiff info mesh.obj | head`
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
