"""Reading control meshes and writing limit meshes through trimesh, atomically."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import trimesh

__all__ = ["load_mesh", "save_json", "save_mesh", "to_trimesh", "write_atomic"]


def _np(x: torch.Tensor | np.ndarray) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def to_trimesh(
    points: torch.Tensor | np.ndarray,
    triangles: torch.Tensor | np.ndarray,
    normals: torch.Tensor | np.ndarray | None = None,
) -> trimesh.Trimesh:
    """A ``trimesh.Trimesh`` with the given vertex normals (not recomputed, not merged)."""
    mesh = trimesh.Trimesh(_np(points), _np(triangles), process=False)
    if normals is not None:
        mesh.vertex_normals = _np(normals)  # type: ignore[method-assign]
    return mesh


def write_atomic(path: str | os.PathLike[str], write: Callable[[str], object]) -> Path:
    """Call ``write(tmp)`` on a temporary file next to ``path``, then rename it over ``path``.

    Readers never see a half-written file, and an interrupted or failing write leaves the old
    file (if any) in place.  The file gets the usual permissions (``0666 & ~umask``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def save_json(data: object, path: str | os.PathLike[str]) -> Path:
    """Write ``data`` as indented JSON atomically."""

    def write(tmp: str) -> None:
        with open(tmp, "w") as fh:
            json.dump(data, fh, indent=2)
            fh.write("\n")

    return write_atomic(path, write)


def save_mesh(mesh: trimesh.Trimesh, path: str | os.PathLike[str]) -> Path:
    """Write ``mesh`` to ``path`` (format from the suffix) atomically (:func:`write_atomic`)."""
    suffix = Path(path).suffix.lower().lstrip(".")
    return write_atomic(path, lambda tmp: mesh.export(tmp, file_type=suffix))


def load_mesh(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Load ``(vertices (V, 3) float64, faces (F, 3) int64)`` from a mesh file, without merging
    or reordering anything (so vertex ids match the file)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    loaded = trimesh.load(path, process=False, force="mesh")
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"{path}: no triangle faces found")
    return np.asarray(loaded.vertices, dtype=np.float64), np.asarray(loaded.faces, dtype=np.int64)
