"""Synthetic scans of known surfaces: ground truth for the demo, the benchmarks and the tests.

A real scan has noise, holes where the scanner could not see, and stray points.  A synthetic one
here samples the exact limit surface of a known Loop control mesh (so the true surface is known to
machine precision), then damages it the same three ways.  Fitting it and measuring the distance
of the fitted surface to the *true* one (not to the noisy points) tells how well a method recovers
a surface, which a real scan cannot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from loopdiff import LoopSurface

__all__ = ["SyntheticScan", "synthetic_scan", "torus_mesh"]


@dataclass
class SyntheticScan:
    """A damaged point sample of a known limit surface.

    Attributes:
        points: ``(N, 3)`` float64 scan points (noisy, with holes and outliers).
        vertices: ``(V, 3)`` control points of the true surface.
        faces: ``(F, 3)`` control faces of the true surface.
        outlier: ``(N,)`` bool, True for the stray points.
        diagonal: bounding-box diagonal of the clean samples.
        noise: standard deviation of the Gaussian noise, absolute.
    """

    points: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    outlier: np.ndarray
    diagonal: float
    noise: float


def torus_mesh(
    major: float = 1.0, minor: float = 0.45, sections: tuple[int, int] = (18, 9), seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """A bumpy genus-1 control mesh: a torus with a few smooth lobes and extraordinary vertices.

    Edge flips on the regular torus grid make vertices of valence 5 and 7 (a plain torus grid
    has valence 6 everywhere, which would not exercise the extraordinary patches).

    Returns:
        ``(vertices (V, 3) float64, faces (F, 3) int64)``, counter-clockwise seen from outside.
    """
    import trimesh

    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.torus(
        major, minor, major_sections=sections[0], minor_sections=sections[1]
    )
    v = np.asarray(mesh.vertices, dtype=np.float64).copy()
    f = np.asarray(mesh.faces, dtype=np.int64).copy()
    f = _flip_some_edges(f, count=max(2, len(f) // 40), rng=rng)
    angle = np.arctan2(v[:, 1], v[:, 0])
    lobes = 1.0 + 0.35 * np.cos(3 * angle) ** 2
    centre = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], 1) * major
    v = centre + (v - centre) * lobes[:, None]
    v[:, 2] *= 1.0 + 0.3 * np.sin(2 * angle)
    return v, f


def _flip_some_edges(f: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Flip ``count`` interior edges whose four vertices all have valence 6 (keeps it manifold)."""
    f = f.copy()
    flipped = 0
    for _ in range(50 * count):
        if flipped == count:
            break
        a, b = (int(i) for i in f[rng.integers(len(f))][rng.permutation(3)[:2]])
        shared = np.flatnonzero((f == a).any(1) & (f == b).any(1))
        if len(shared) != 2:
            continue
        opp = [int(next(i for i in f[s] if i not in (a, b))) for s in shared]
        val = np.bincount(f.reshape(-1), minlength=f.max() + 1)
        if min(val[a], val[b], val[opp[0]], val[opp[1]]) != 6:
            continue
        if ((f == opp[0]).any(1) & (f == opp[1]).any(1)).any():
            continue  # the new edge already exists
        # Orientation: in the face that has a -> b, the new faces keep that winding.
        s0, s1 = shared
        row = list(f[s0])
        i = row.index(a)
        if row[(i + 1) % 3] != b:
            s0, s1 = s1, s0
            opp = opp[::-1]
        c, d = opp  # c opposite in the face (a, b, c), d in the face (b, a, d)
        f[s0] = (a, d, c)
        f[s1] = (d, b, c)
        flipped += 1
    return f


def synthetic_scan(
    points: int = 20_000,
    *,
    shape: str = "torus",
    noise: float = 1e-3,
    holes: int = 3,
    hole_radius: float = 0.03,
    outliers: float = 0.005,
    seed: int = 0,
) -> SyntheticScan:
    """Sample a known limit surface and damage the sample like a scanner would.

    Args:
        points: scan points before holes are cut (about that many remain).
        shape: ``"torus"`` (genus 1, :func:`torus_mesh`) or ``"blob"`` (genus 0, valences 3–8,
            :func:`loopdiff.demo.blob_mesh`).
        noise: Gaussian noise, relative to the bounding-box diagonal.
        holes: number of holes: the points within ``hole_radius`` (relative to the diagonal) of
            random surface points are removed.
        outliers: fraction of stray points, uniform in the bounding box grown by 10 %.
        seed: makes the scan reproducible.

    Returns:
        :class:`SyntheticScan`.
    """
    if shape == "torus":
        v, f = torus_mesh(seed=seed)
    elif shape == "blob":
        from loopdiff.demo import blob_mesh

        v, f = blob_mesh(seed)
    else:
        raise ValueError(f"shape must be 'torus' or 'blob', got {shape!r}")
    if points < 100:
        raise ValueError(f"points must be at least 100, got {points}")
    rng = np.random.default_rng(seed)
    surf = LoopSurface(f)
    x = torch.from_numpy(v)
    # Area-uniform sampling: faces drawn by the area of their limit patch (from a fine
    # tessellation), uniform parameters inside, which is uniform up to the patch's distortion.
    tpts, ttri = surf.tessellate(x, 3)
    tp, tt = tpts.numpy(), ttri.numpy()
    tri_area = 0.5 * np.linalg.norm(
        np.cross(tp[tt[:, 1]] - tp[tt[:, 0]], tp[tt[:, 2]] - tp[tt[:, 0]]), axis=1
    )
    face_area = tri_area.reshape(len(f), -1).sum(1)
    face = rng.choice(len(f), size=points, p=face_area / face_area.sum())
    uv = rng.dirichlet([1.0, 1.0, 1.0], size=points)[:, 1:]
    clean = surf(x, torch.from_numpy(face), torch.from_numpy(uv)).numpy()
    diag = float(np.linalg.norm(clean.max(0) - clean.min(0)))
    keep = np.ones(points, dtype=bool)
    for c in clean[rng.choice(points, size=holes, replace=False)]:
        keep &= np.linalg.norm(clean - c, axis=1) > hole_radius * diag
    sample = clean[keep] + noise * diag * rng.standard_normal((int(keep.sum()), 3))
    n_out = round(outliers * len(sample))
    lo, hi = clean.min(0), clean.max(0)
    pad = 0.1 * (hi - lo)
    stray = rng.uniform(lo - pad, hi + pad, size=(n_out, 3))
    pts = np.concatenate([sample, stray])
    order = rng.permutation(len(pts))
    outlier = np.zeros(len(pts), dtype=bool)
    outlier[len(sample) :] = True
    return SyntheticScan(
        points=pts[order],
        vertices=v,
        faces=f,
        outlier=outlier[order],
        diagonal=diag,
        noise=noise * diag,
    )
