"""Load, register, clean and annotate range scans (point clouds) for fitting.

Everything here is NumPy in, NumPy out, ``float64``; points are row vectors of shape ``(N, 3)``.

Readers
    :func:`load_points` reads a point cloud, or the vertices of a mesh, from PLY (ASCII or binary,
    with or without faces), OBJ, OFF, STL and the text formats XYZ / TXT / CSV / PTS.
    :func:`read_stanford_conf` parses a Stanford ``.conf`` file (the poses of the scans of the
    Stanford 3D Scanning Repository) and :func:`load_registered` loads every scan it names and moves
    it to world coordinates.  :func:`load_scan` is the one-call front end used by the CLI; it
    can add area-uniform samples of the faces of mesh files (:func:`sample_mesh_surface`).

Processing
    :func:`voxel_downsample` (one centroid per occupied voxel), :func:`estimate_normals` (PCA
    normals, consistently oriented over a minimum spanning tree), :func:`check_points` (validation
    with errors that name the bad row) and :func:`bounding_box_diagonal`.

Stanford ``.conf`` convention (verified against the Stanford reconstruction, see
``../shared/data/README.md``): a line ``bmesh <file> tx ty tz qx qy qz qw`` places the points ``p``
of ``<file>`` (row vectors) at ``p @ R + t`` where ``R = Rotation.from_quat([qx, qy, qz, qw])
.as_matrix()`` (SciPy's scalar-last order), i.e. ``p_world = Rᵀ p + t`` for column vectors.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

__all__ = [
    "AUTO_MESH_SAMPLES",
    "POINT_FORMATS",
    "ScanPose",
    "bounding_box_diagonal",
    "check_points",
    "estimate_normals",
    "load_points",
    "load_registered",
    "load_scan",
    "read_stanford_conf",
    "sample_mesh_surface",
    "voxel_downsample",
]

PathLike = str | os.PathLike[str]

#: File extensions :func:`load_points` reads (lower case, with the dot).
POINT_FORMATS: tuple[str, ...] = (
    ".ply",
    ".obj",
    ".off",
    ".stl",
    ".xyz",
    ".txt",
    ".csv",
    ".pts",
    ".asc",
    ".npy",
    ".npz",
)
_TEXT_FORMATS = (".xyz", ".txt", ".csv", ".pts", ".asc")

#: Area samples per mesh file for ``load_scan(mesh_samples="auto")`` (``loopdiff fit-points``'
#: default): as many as a fit's default subset of 2,000 faces.  A mesh's vertices can sample its
#: surface very unevenly (a CAD part or a low-poly model has few on its large faces), and a
#: limit surface fitted to them alone bulges between them: at 2,000 faces, from 50,000 other
#: samples of the surface, the teapot's fit to its 3,644 vertices scored 5.5 times the quadric
#: decimation's RMS, with these samples added 0.71 times (fandisk 3.2 / 0.89, Spot 1.3 / 0.48;
#: ``benchmarks/fit_mesh_files.py``).
AUTO_MESH_SAMPLES = 30_000


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------


def _as_points(points: Any, name: str, min_points: int) -> np.ndarray:
    """Shared body of :func:`check_points`, with a configurable minimum count."""
    # A torch tensor (detected without importing torch): detach and copy to the CPU.
    if hasattr(points, "detach") and hasattr(points, "cpu"):
        points = points.detach().cpu().numpy()
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{name} must be an array of shape (N, 3) convertible to float64; "
            f"conversion failed: {exc}"
        ) from exc
    if arr.size == 0:
        raise ValueError(f"{name} is empty (shape {arr.shape}); expected an array of shape (N, 3)")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got shape {arr.shape}")
    finite = np.isfinite(arr)
    if not finite.all():
        row = int(np.flatnonzero(~finite.all(axis=1))[0])
        count = int((~finite.all(axis=1)).sum())
        raise ValueError(
            f"{name} has non-finite coordinates (NaN or Inf) in {count} row(s); the first is row "
            f"{row}: {arr[row].tolist()}"
        )
    if arr.shape[0] < min_points:
        raise ValueError(f"{name} needs at least {min_points} points, got {arr.shape[0]}")
    return np.ascontiguousarray(arr)


def check_points(points: Any, name: str = "points") -> np.ndarray:
    """Validate a point cloud and return it as a C-contiguous ``float64`` array of shape ``(N, 3)``.

    Args:
        points: anything ``np.asarray`` accepts (also a torch tensor, which is detached and copied
            to the CPU), of shape ``(N, 3)``.
        name: what to call the argument in error messages.

    Returns:
        ``(N, 3)`` float64 array (the input itself when it already is one, not a copy).

    Raises:
        ValueError: if the input cannot be converted to float64, is empty, does not have shape
            ``(N, 3)``, contains NaN or Inf (the message names the first bad row), or has fewer
            than 4 points (too few to span a volume or fit anything).
    """
    return _as_points(points, name, 4)


def bounding_box_diagonal(points: Any) -> float:
    """Length of the diagonal of the axis-aligned bounding box of ``points`` ``(N, 3)``.

    The usual scale for relative tolerances (e.g. RMS distance / diagonal).  A single point gives 0.

    Raises:
        ValueError: as :func:`check_points`, except that one point is enough.
    """
    p = _as_points(points, "points", 1)
    return float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))


# --------------------------------------------------------------------------------------------
# readers
# --------------------------------------------------------------------------------------------


def load_points(path: PathLike) -> np.ndarray:
    """Read the points of a point-cloud or mesh file.

    Supported formats (chosen by the extension, case-insensitive):

    - ``.ply``: ASCII, binary little- or big-endian; point clouds or meshes (faces and any other
      elements are ignored).  The ``vertex`` element's ``x, y, z`` are read directly with NumPy
      (fast, e.g. the Stanford range scans, whose ``range_grid`` element would take trimesh ~1 s
      per file); unusual layouts (list properties in or before the vertex element of a binary file)
      go through trimesh.
    - ``.obj``: every ``v x y z [...]`` line, in file order, also vertices that no face uses
      (trimesh would split vertices at texture seams and drop unused ones).
    - ``.off``, ``.stl``: via trimesh.  STL stores each triangle's corners separately; exact
      duplicates are merged (first occurrence kept, file order otherwise).
    - ``.npy``: an ``(N, >= 3)`` numeric array (first three columns); ``.npz``: its
      ``points`` array (else ``vertices``, else its only one).  Nothing is unpickled.
    - ``.xyz``, ``.txt``, ``.csv``, ``.pts``, ``.asc``: one point per line, columns separated by
      whitespace, commas and/or semicolons (as some European-locale exporters write CSV); the
      first three columns are ``x y z`` and further columns (intensity, colour,
      normals) are ignored.  Blank lines and lines starting with ``#`` are skipped, and so is one
      header line before the data whose first field is not a number (``x,y,z``) or, as written by
      ``.pts`` exporters, that holds a single integer (the point count).

    Other extensions that trimesh can load (``.glb``, ``.gltf``, ...) are tried through trimesh.

    Args:
        path: the file.

    Returns:
        ``(N, 3)`` float64 array of points, in file order, ``N >= 1``.

    Raises:
        FileNotFoundError: if ``path`` does not exist (the message names it).
        ValueError: if the file cannot be parsed, holds no points, holds non-finite coordinates,
            or has an unsupported extension; the message names the file and the problem.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"point file not found: {path}")
    if path.is_dir():
        raise ValueError(f"{path}: is a directory, expected a point or mesh file")
    ext = path.suffix.lower()
    try:
        if ext == ".ply":
            pts = _read_ply_vertices(path)
            if pts is None:
                pts = _load_with_trimesh(path, "ply")
        elif ext == ".obj":
            pts = _read_obj_vertices(path)
        elif ext in _TEXT_FORMATS:
            pts = _read_text_points(path)
        elif ext == ".stl":
            pts = _unique_rows_in_order(_load_with_trimesh(path, "stl"))
        elif ext == ".off":
            pts = _load_with_trimesh(path, "off")
        elif ext in (".npy", ".npz"):
            pts = _read_numpy_points(path)
        else:
            import trimesh

            if ext.lstrip(".") not in trimesh.available_formats():
                raise ValueError(
                    f"{path}: unsupported point file extension {path.suffix!r}; supported: "
                    f"{', '.join(POINT_FORMATS)} (and other mesh formats trimesh reads)"
                )
            pts = _load_with_trimesh(path, ext.lstrip("."))
    except (FileNotFoundError, ValueError, MemoryError):
        raise
    except Exception as exc:  # a parser's own error type (struct.error, KeyError, ...)
        raise ValueError(f"{path}: could not read {ext or 'file'} file: {exc}") from exc
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] == 0:
        raise ValueError(f"{path}: file holds no points")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{path}: {int(bad.sum())} point(s) with non-finite coordinates; the first is point "
            f"{int(np.flatnonzero(bad)[0])}"
        )
    return np.ascontiguousarray(pts)


def _read_numpy_points(path: Path) -> np.ndarray:
    """The first three columns of the ``(N, >= 3)`` array of a ``.npy`` file, or of a ``.npz``
    file's ``points`` (else ``vertices``, else its only) array; never unpickles."""
    try:
        if path.suffix.lower() == ".npy":
            arr = np.load(path, allow_pickle=False)
        else:
            with np.load(path, allow_pickle=False) as z:
                names = list(z.files)
                key = next((k for k in ("points", "vertices") if k in names), None)
                if key is None and len(names) != 1:
                    raise ValueError(f"holds arrays {names}; name the points 'points'")
                arr = z[key or names[0]]
    except ValueError as exc:  # numpy's own (object arrays, a bad header) or the above
        raise ValueError(f"{path}: {exc}") from exc
    if arr.ndim != 2 or arr.shape[1] < 3 or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{path}: expected a numeric (N, 3) array, got {arr.dtype} {arr.shape}")
    return np.asarray(arr[:, :3], dtype=np.float64)


def _load_with_trimesh(path: Path, file_type: str) -> np.ndarray:
    """Vertices of whatever trimesh reads from ``path`` (a mesh, a point cloud or a scene)."""
    import trimesh

    try:
        obj = trimesh.load(str(path), file_type=file_type, process=False)
    except MemoryError:
        raise
    except Exception as exc:
        raise ValueError(f"{path}: could not read {file_type.upper()} file: {exc}") from exc
    if isinstance(obj, trimesh.Scene):
        parts = [np.asarray(g.vertices) for g in obj.dump() if hasattr(g, "vertices")]
        return np.concatenate(parts) if parts else np.zeros((0, 3))
    vertices = getattr(obj, "vertices", None)
    if vertices is None:
        raise ValueError(f"{path}: trimesh read a {type(obj).__name__}, which has no vertices")
    return np.asarray(vertices, dtype=np.float64)


def _unique_rows_in_order(pts: np.ndarray) -> np.ndarray:
    """Drop exact duplicate rows, keeping first occurrences in their order."""
    if len(pts) == 0:
        return pts
    _, first = np.unique(pts, axis=0, return_index=True)
    return pts[np.sort(first)]


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


@dataclass
class _PlyElement:
    name: str
    count: int
    props: list[tuple[str, str | None]]  # (name, numpy code) with None for list properties

    @property
    def has_lists(self) -> bool:
        return any(code is None for _, code in self.props)


def _read_ply_vertices(path: Path) -> np.ndarray | None:
    """x, y, z of the ``vertex`` element of a PLY file, or None to defer to trimesh."""
    with open(path, "rb") as fh:
        if fh.readline().strip() != b"ply":
            raise ValueError(f"{path}: not a PLY file (the first line is not 'ply')")
        fmt: str | None = None
        elements: list[_PlyElement] = []
        n_header_lines = 1
        while True:
            raw = fh.readline()
            if not raw:
                raise ValueError(f"{path}: PLY header has no 'end_header' line")
            n_header_lines += 1
            tok = raw.decode("latin-1").split()
            if not tok or tok[0] in ("comment", "obj_info"):
                continue
            if tok[0] == "end_header":
                break
            if tok[0] == "format" and len(tok) >= 2:
                fmt = tok[1]
            elif tok[0] == "element" and len(tok) == 3:
                elements.append(_PlyElement(tok[1], int(tok[2]), []))
            elif tok[0] == "property" and elements:
                if tok[1] == "list" and len(tok) == 5:
                    elements[-1].props.append((tok[4], None))
                elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                    elements[-1].props.append((tok[2], _PLY_TYPES[tok[1]]))
                else:
                    raise ValueError(f"{path}: bad PLY property line {raw.strip()!r}")
            else:
                raise ValueError(f"{path}: bad PLY header line {raw.strip()!r}")
        header_bytes = fh.tell()
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"{path}: unknown PLY format {fmt!r}")
    index = next((i for i, e in enumerate(elements) if e.name == "vertex"), None)
    if index is None:
        raise ValueError(f"{path}: PLY file has no 'vertex' element")
    vertex = elements[index]
    names = [n for n, _ in vertex.props]
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise ValueError(f"{path}: PLY vertex element has no property {', '.join(missing)}")
    if vertex.count == 0:
        return np.zeros((0, 3))
    cols = [names.index(c) for c in "xyz"]
    before = elements[:index]

    if fmt == "ascii":
        if vertex.has_lists:
            return None
        skip = n_header_lines + sum(e.count for e in before)  # ASCII PLY: one line per item
        try:
            pts = np.loadtxt(
                path,
                skiprows=skip,
                max_rows=vertex.count,
                usecols=cols,
                comments=None,
                ndmin=2,
                encoding="latin-1",
            )
        except ValueError as exc:
            raise ValueError(f"{path}: bad ASCII PLY vertex data: {exc}") from exc
    else:
        if vertex.has_lists or any(e.has_lists for e in before):
            return None
        endian = "<" if fmt == "binary_little_endian" else ">"
        dtypes = [
            np.dtype([(f"p{i}", endian + str(c)) for i, (_, c) in enumerate(e.props)])
            for e in before
        ]
        offset = header_bytes + sum(
            e.count * dt.itemsize for e, dt in zip(before, dtypes, strict=True)
        )
        dtype = np.dtype([(f"p{i}", endian + str(c)) for i, (_, c) in enumerate(vertex.props)])
        data = np.fromfile(path, dtype=dtype, count=vertex.count, offset=offset)
        if len(data) < vertex.count:
            pts = np.zeros((len(data), 3))
        else:
            pts = np.stack([data[f"p{i}"].astype(np.float64) for i in cols], axis=1)
    if len(pts) < vertex.count:
        raise ValueError(
            f"{path}: PLY file is truncated: header declares {vertex.count} vertices, "
            f"found {len(pts)}"
        )
    return pts


def _read_obj_vertices(path: Path) -> np.ndarray:
    """Every ``v`` line of an OBJ file (first three coordinates), in file order."""
    lines = []
    numbers = []
    with open(path, encoding="latin-1") as fh:
        for lineno, line in enumerate(fh, start=1):
            if line.startswith(("v ", "v\t")):
                lines.append(line[2:])
                numbers.append(lineno)
    if not lines:
        return np.zeros((0, 3))
    return _parse_columns(path, lines, numbers, " (a 'v' line)")


def _read_text_points(path: Path) -> np.ndarray:
    """Whitespace/comma/semicolon separated columns, first three are x y z (XYZ / TXT / CSV /
    PTS / ASC)."""
    lines = []
    numbers = []
    with open(path, encoding="latin-1") as fh:
        for lineno, line in enumerate(fh, start=1):
            s = line.strip()
            if s and not s.startswith("#"):
                lines.append(s.replace(",", " ").replace(";", " "))
                numbers.append(lineno)
    if not lines:
        return np.zeros((0, 3))
    first = lines[0].split()
    if (len(first) == 1 and first[0].isdigit()) or not _is_number(first[0]):
        lines, numbers = lines[1:], numbers[1:]  # a point count (.pts) or column names (x,y,z)
        if not lines:
            return np.zeros((0, 3))
    return _parse_columns(path, lines, numbers, "")


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _parse_columns(path: Path, lines: list[str], numbers: list[int], what: str) -> np.ndarray:
    """First three whitespace-separated numbers of each line; errors name the file line."""
    try:
        return np.loadtxt(lines, usecols=(0, 1, 2), ndmin=2, comments=None)
    except ValueError:
        pass
    for line, lineno in zip(lines, numbers, strict=True):  # find the culprit for the message
        tok = line.split()
        if len(tok) < 3:
            raise ValueError(
                f"{path}: line {lineno}{what} has {len(tok)} column(s), need at least 3 (x y z): "
                f"{line.strip()!r}"
            ) from None
        if not all(_is_number(t) for t in tok[:3]):
            raise ValueError(
                f"{path}: line {lineno}{what} has a non-numeric coordinate: {line.strip()!r}"
            ) from None
    raise ValueError(f"{path}: could not parse the coordinates")  # pragma: no cover


# --------------------------------------------------------------------------------------------
# Stanford .conf registration
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ScanPose:
    """The pose of one scan in a Stanford ``.conf`` file (a ``bmesh`` line).

    Attributes:
        file: the scan's file, resolved relative to the directory of the ``.conf`` file.
        translation: ``(3,)`` float64, ``t``.
        quaternion: ``(4,)`` float64 in SciPy's scalar-last order ``(x, y, z, w)``, as in the file.

    The scan's points ``p`` (rows) go to world coordinates as ``p @ R + t`` with
    ``R = Rotation.from_quat(quaternion).as_matrix()`` (column vectors: ``Rᵀ p + t``).
    """

    file: Path
    translation: np.ndarray
    quaternion: np.ndarray

    def rotation_matrix(self) -> np.ndarray:
        """``(3, 3)`` float64 ``R = Rotation.from_quat(quaternion).as_matrix()`` (normalized)."""
        return Rotation.from_quat(self.quaternion).as_matrix()

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Map scan points ``(N, 3)`` to world coordinates ``(N, 3)``: ``points @ R + t``."""
        return np.asarray(points, dtype=np.float64) @ self.rotation_matrix() + self.translation


def read_stanford_conf(path: PathLike) -> list[ScanPose]:
    """Parse a Stanford 3D Scanning Repository ``.conf`` file.

    Lines ``bmesh <file> tx ty tz qx qy qz qw`` give one scan each (see :class:`ScanPose` for the
    convention); ``camera ...`` lines, blank lines and ``#`` comments are ignored.

    Args:
        path: the ``.conf`` file.

    Returns:
        The scans in file order.  Their files are not opened here.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: on any other keyword, a ``bmesh`` line without exactly seven numbers, a
            non-finite number or a zero quaternion, or a file with no ``bmesh`` line; the message
            names the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"Stanford .conf file not found: {path}")
    base = path.resolve().parent
    poses: list[ScanPose] = []
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, start=1):
            tok = line.split()
            if not tok or tok[0].startswith("#") or tok[0] == "camera":
                continue
            where = f"{path}, line {lineno}"
            if tok[0] != "bmesh":
                raise ValueError(
                    f"{where}: unknown keyword {tok[0]!r} (expected 'bmesh' or 'camera')"
                )
            if len(tok) != 9:
                raise ValueError(
                    f"{where}: expected 'bmesh <file> tx ty tz qx qy qz qw' (9 fields), got "
                    f"{len(tok)} fields: {line.strip()!r}"
                )
            try:
                values = np.array([float(v) for v in tok[2:]], dtype=np.float64)
            except ValueError:
                raise ValueError(f"{where}: non-numeric pose value in {line.strip()!r}") from None
            if not np.isfinite(values).all():
                raise ValueError(f"{where}: non-finite pose value in {line.strip()!r}")
            quat = values[3:]
            if np.linalg.norm(quat) < 1e-12:
                raise ValueError(f"{where}: the quaternion (qx, qy, qz, qw) is zero")
            poses.append(ScanPose(file=base / tok[1], translation=values[:3], quaternion=quat))
    if not poses:
        raise ValueError(f"{path}: no 'bmesh <file> tx ty tz qx qy qz qw' line")
    return poses


def load_registered(conf_path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Load every scan of a Stanford ``.conf`` file in world coordinates and merge them.

    Args:
        conf_path: the ``.conf`` file (see :func:`read_stanford_conf`).

    Returns:
        ``(points, scan)``, where ``points`` is ``(N, 3)`` float64, the scans one after the other
        in ``.conf`` order, each mapped by its pose (``p @ R + t``), and ``scan`` is ``(N,)``
        int64, the index (into ``read_stanford_conf(conf_path)``) of the scan each point came
        from.

    Raises:
        FileNotFoundError: if the ``.conf`` file or a scan it names is missing (naming both).
        ValueError: as :func:`read_stanford_conf` and :func:`load_points`.
    """
    poses = read_stanford_conf(conf_path)
    clouds = []
    for pose in poses:
        if not pose.file.exists():
            raise FileNotFoundError(f"scan {pose.file} named in {conf_path} not found")
        clouds.append(pose.to_world(load_points(pose.file)))
    scan = np.repeat(np.arange(len(clouds), dtype=np.int64), [len(c) for c in clouds])
    return np.concatenate(clouds), scan


def sample_mesh_surface(path: PathLike, count: int, seed: int = 0) -> np.ndarray:
    """``count`` points drawn uniformly by area from the triangles of a mesh file ``(count, 3)``.

    A mesh's vertices sample its surface unevenly: a CAD part has few of them on its large flat
    faces, and a limit surface fitted to the vertices alone can bulge between them.  Fitting
    2,000 faces to the vertices of Spot (2,930) and fandisk (6,475) gave 7.2e-4 and 2.3e-4 of the
    diagonal from 50,000 other samples of the mesh's surface, against 2.6e-4 and 8.3e-5 with
    ~97,000 samples added (and 7.3e-5 / 4.1e-5 against 4.8e-4 / 1.9e-4 at the vertices
    themselves: each fit is best at what it was given).

    Args:
        path: a mesh file trimesh reads (OBJ, PLY, OFF, STL, ...) with triangle faces.
        count: number of samples, ``>= 0``.
        seed: makes the samples reproducible.

    Raises:
        ValueError: if the file has no faces (a point cloud), naming the file.
        FileNotFoundError: if it does not exist.
    """
    import trimesh

    from loopdiff import load_mesh

    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    try:
        vertices, faces = load_mesh(path)
    except FileNotFoundError:
        raise
    except ValueError as exc:  # load_mesh: no triangle faces
        raise ValueError(f"{path}: has no faces to sample (a point cloud?)") from exc
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise ValueError(f"{path}: cannot be read as a mesh ({exc})") from exc
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if not float(mesh.area) > 0:
        raise ValueError(f"{path}: has no faces to sample (all of zero area)")
    if count == 0:
        return np.zeros((0, 3))
    pts, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(pts, dtype=np.float64)


def load_scan(
    paths: PathLike | Sequence[PathLike] | None = None,
    conf: PathLike | None = None,
    *,
    mesh_samples: int | str = 0,
    seed: int = 0,
    return_samples: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Load one or several point files, or the registered scans of a ``.conf``; merged ``(N, 3)``.

    Args:
        paths: a file, or a sequence of files, read by :func:`load_points` and concatenated as they
            are (no registration).  A single path ending in ``.conf`` is treated as ``conf``.
        conf: a Stanford ``.conf`` file, loaded with :func:`load_registered`.  Give either ``paths``
            or ``conf``, not both.
        mesh_samples: also take this many area-uniform samples of the triangles of every file
            in ``paths`` that has faces (:func:`sample_mesh_surface`), after its vertices; files
            without faces contribute their points only.  0 (default): points / vertices only.
            ``"auto"``: :data:`AUTO_MESH_SAMPLES` per mesh file, and no samples (no error)
            where no file has faces or with ``conf`` (what ``loopdiff fit-points`` does).
        seed: seed of those samples (file ``i`` uses ``seed + i``).
        return_samples: also return which points are area samples.

    Returns:
        ``(N, 3)`` float64 array; with ``return_samples`` also an ``(N,)`` bool array, True for
        the area samples (False for the files' own points and vertices).

    Raises:
        ValueError: if neither or both of ``paths`` and ``conf`` are given, if ``mesh_samples``
            is negative or a count given with ``conf`` or with files none of which has faces,
            and as the readers.
        FileNotFoundError: as the readers.
    """
    auto = isinstance(mesh_samples, str) and mesh_samples == "auto"
    if auto:
        mesh_samples = AUTO_MESH_SAMPLES
    elif isinstance(mesh_samples, bool) or not isinstance(mesh_samples, int | np.integer):
        raise ValueError(
            f"mesh_samples must be 'auto' or a non-negative integer, got {mesh_samples!r}"
        )
    count = int(mesh_samples)
    if count < 0:
        raise ValueError(f"mesh_samples must be >= 0, got {count}")
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    paths = list(paths) if paths is not None else []
    if conf is None and len(paths) == 1 and Path(paths[0]).suffix.lower() == ".conf":
        conf, paths = paths[0], []
    if conf is not None:
        if paths:
            raise ValueError("load_scan: give either point files or a .conf file, not both")
        if count and not auto:
            raise ValueError("load_scan: mesh_samples needs mesh files; a .conf names point scans")
        scans = load_registered(conf)[0]
        return (scans, np.zeros(len(scans), dtype=bool)) if return_samples else scans
    if not paths:
        raise ValueError("load_scan: no point file given (and no .conf file)")
    parts, is_sample = [], []
    for i, p in enumerate(paths):
        parts.append(load_points(p))
        is_sample.append(np.zeros(len(parts[-1]), dtype=bool))
        if count:
            try:
                parts.append(sample_mesh_surface(p, count, seed + i))
            except ValueError:
                continue  # a point cloud among the files: its points only
            is_sample.append(np.ones(count, dtype=bool))
    sampled = np.concatenate(is_sample)
    if count and not auto and not sampled.any():
        names = ", ".join(str(p) for p in paths)
        raise ValueError(f"load_scan: mesh_samples={count}, but no file has faces ({names})")
    points = np.concatenate(parts)
    return (points, sampled) if return_samples else points


# --------------------------------------------------------------------------------------------
# processing
# --------------------------------------------------------------------------------------------


def voxel_downsample(
    points: Any, voxel: float, *, return_index: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """One point per occupied voxel: the centroid of the input points in it.

    Voxels are the cubes ``[i, i + 1) * voxel`` of a grid anchored at the origin (so clouds that
    share a region share voxels).  Output rows are ordered by voxel key (z, then y, then x), so
    the result is deterministic and does not depend on the order of the input points.

    Args:
        points: ``(N, 3)`` array, ``N >= 1``.
        voxel: the edge length of a voxel, ``> 0``, in the units of ``points``.
        return_index: also return, for each input point, the row of the output it went into.

    Returns:
        ``centroids`` ``(M, 3)`` float64, ``M`` = number of occupied voxels; with ``return_index``
        also ``index`` ``(N,)`` int64 with ``centroids[k] == points[index == k].mean(axis=0)``
        (``np.bincount(index)`` gives the points per voxel; ``np.unique(index, return_index=True)``
        a representative input point per voxel).

    Raises:
        ValueError: for bad points (see :func:`check_points`) or a non-positive / non-finite
            ``voxel``, or a voxel so small that the grid indices overflow int64.
    """
    p = _as_points(points, "points", 1)
    voxel = float(voxel)
    if not np.isfinite(voxel) or voxel <= 0:
        raise ValueError(f"voxel must be a positive finite size, got {voxel}")
    scaled = np.floor(p / voxel)
    if np.abs(scaled).max() > 2.0**52:
        raise ValueError(f"voxel={voxel} is too small for points of extent {np.abs(p).max():g}")
    keys = scaled.astype(np.int64)
    keys -= keys.min(axis=0)
    extent = keys.max(axis=0) + 1
    if float(extent[0]) * float(extent[1]) * float(extent[2]) < 2.0**62:
        flat = keys[:, 0] + extent[0] * (keys[:, 1] + extent[1] * keys[:, 2])
        _, index = np.unique(flat, return_inverse=True)
    else:  # a sparse grid too wide for one int64 key: sort the rows (slower, same order)
        _, index = np.unique(keys[:, ::-1], axis=0, return_inverse=True)
    index = index.reshape(-1).astype(np.int64)
    counts = np.bincount(index)
    centroids: np.ndarray = np.stack(
        [np.bincount(index, weights=p[:, j], minlength=len(counts)) for j in range(3)], axis=1
    )
    centroids = centroids / counts[:, None]
    if return_index:
        return centroids, index
    return centroids


def estimate_normals(
    points: Any, k: int = 16, *, orient: str | np.ndarray | Sequence[float] | None = "outward"
) -> np.ndarray:
    """Unit normals from a PCA of each point's ``k`` nearest neighbours, consistently oriented.

    The normal of point ``i`` is the eigenvector of the smallest eigenvalue of the covariance of
    its ``k`` nearest neighbours (the point itself included).

    Orientation:

    - ``"outward"`` (default): Hoppe et al. (1992) propagation.  On the symmetrized k-NN graph with
      weights ``1 - |n_i · n_j|`` a minimum spanning tree is built; in each connected component
      the point farthest from the centroid of the whole cloud is turned to point away from that
      centroid, and every other normal takes the side of its parent in the tree.  This is
      consistent also where "away from the centroid" is wrong locally (the inside of a torus).
    - ``None``: unoriented; the sign is arbitrary but deterministic (largest component > 0).
    - a ``(3,)`` viewpoint (e.g. the scanner position): each normal points towards it,
      ``n_i · (viewpoint - p_i) >= 0``.

    Args:
        points: ``(N, 3)`` array.
        k: neighbourhood size, ``3 <= k <= N``.
        orient: see above.

    Returns:
        ``(N, 3)`` float64 unit normals.

    Raises:
        ValueError: for bad points (see :func:`check_points`), a bad ``k`` or a bad ``orient``.
    """
    p = check_points(points)
    n = len(p)
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 3 <= k <= n:
        raise ValueError(f"k must be an integer with 3 <= k <= N = {n} (number of points), got {k}")
    k = int(k)
    viewpoint = None
    if isinstance(orient, str):
        if orient != "outward":
            raise ValueError(f"orient must be 'outward', None or a (3,) viewpoint, got {orient!r}")
    elif orient is not None:
        viewpoint = np.asarray(orient, dtype=np.float64)
        if viewpoint.shape != (3,) or not np.isfinite(viewpoint).all():
            raise ValueError(
                f"orient as a viewpoint must be a finite (3,) array, got {np.asarray(orient)!r}"
            )

    tree = cKDTree(p)
    _, nbr = tree.query(p, k=k, workers=-1)
    nbr = np.asarray(nbr, dtype=np.int64).reshape(n, k)
    normals = np.empty_like(p)
    chunk = 1 << 16
    for s in range(0, n, chunk):
        q = p[nbr[s : s + chunk]]  # (c, k, 3)
        q = q - q.mean(axis=1, keepdims=True)
        cov = np.einsum("cki,ckj->cij", q, q)
        _, vecs = np.linalg.eigh(cov)
        normals[s : s + chunk] = vecs[:, :, 0]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)

    if viewpoint is not None:
        flip = np.einsum("ij,ij->i", normals, viewpoint - p) < 0
    elif orient is None:
        big = np.abs(normals).argmax(axis=1)
        flip = normals[np.arange(n), big] < 0
    else:
        flip = _outward_flips(p, normals, nbr)
    normals[flip] *= -1.0
    return normals


def _outward_flips(p: np.ndarray, normals: np.ndarray, nbr: np.ndarray) -> np.ndarray:
    """Which normals to flip for a consistent outward orientation (see :func:`estimate_normals`)."""
    n, k = nbr.shape
    rows = np.repeat(np.arange(n), k)
    cols = nbr.reshape(-1)
    keep = rows != cols
    rows, cols = rows[keep], cols[keep]
    dots = np.einsum("ij,ij->i", normals[rows], normals[cols])
    weight = np.clip(1.0 - np.abs(dots), 0.0, None) + 1e-9  # > 0: csgraph drops zero weights
    graph = coo_matrix((weight, (rows, cols)), shape=(n, n)).tocsr()
    tree = minimum_spanning_tree(graph)
    n_comp, label = connected_components(tree, directed=False)

    # Seed each component at its point farthest from the centroid, turned outward.
    centroid = p.mean(axis=0)
    dist = np.linalg.norm(p - centroid, axis=1)
    by_comp = np.lexsort((-dist, label))
    roots = by_comp[np.unique(label[by_comp], return_index=True)[1]]

    # Root the forest: a virtual node n joined to every seed, one breadth-first search from it.
    tree = tree.tocoo()
    r = np.concatenate([tree.row, np.full(n_comp, n)])
    c = np.concatenate([tree.col, roots])
    forest = coo_matrix((np.ones(len(r)), (r, c)), shape=(n + 1, n + 1)).tocsr()
    _, parent = breadth_first_order(forest, n, directed=False, return_predecessors=True)
    parent = parent.astype(np.int64)
    parent[n] = n

    # flip[i] = flip[parent[i]] XOR (n_i and n_parent disagree); seeds: XOR (n_root points inward).
    rel = np.zeros(n + 1, dtype=bool)
    rel[:n] = np.einsum("ij,ij->i", normals, normals[np.minimum(parent[:n], n - 1)]) < 0
    rel[roots] = np.einsum("ij,ij->i", normals[roots], p[roots] - centroid) < 0
    # Pointer jumping: O(log depth) vectorized passes instead of a walk down the tree.
    while True:
        grand = parent[parent]
        if np.array_equal(grand, parent):
            break
        rel ^= rel[parent]
        parent = grand
    return rel[:n]
