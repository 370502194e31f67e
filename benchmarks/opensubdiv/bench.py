#!/usr/bin/env python3
"""Speed baseline: OpenSubdiv 3.5 Loop evaluation (positions + first
derivatives, one thread) of 1e6 random points on ~10k-face meshes.

Run:  python3 benchmarks/opensubdiv/bench.py [--points N] [--repeats R]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import oracle


def torus(m, n, flip_fraction=0.0, seed=0, R=2.0, r=0.7):
    """m x n torus (2mn triangles).  flip_fraction of the quads get the other
    diagonal, which creates valence 5/7 (extraordinary) vertices."""
    rng = np.random.default_rng(seed)
    i, j = np.meshgrid(np.arange(m), np.arange(n), indexing="ij")
    a, b = 2 * np.pi * i / m, 2 * np.pi * j / n
    V = np.stack(
        [(R + r * np.cos(b)) * np.cos(a), (R + r * np.cos(b)) * np.sin(a), r * np.sin(b)], -1
    ).reshape(-1, 3)

    def idx(i, j):
        return (i % m) * n + (j % n)

    F = []
    flips = rng.random((m, n)) < flip_fraction
    for i in range(m):
        for j in range(n):
            p00, p10, p11, p01 = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            if flips[i, j]:
                F += [[p00, p10, p01], [p10, p11, p01]]
            else:
                F += [[p00, p10, p11], [p00, p11, p01]]
    return V, np.array(F)


def random_points(nf, n, seed=1):
    rng = np.random.default_rng(seed)
    fid = rng.integers(0, nf, n)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return fid, np.stack([u, v], 1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--isolation", type=int, default=10)
    args = ap.parse_args()
    if not oracle.available():
        print("OpenSubdiv oracle not available")
        return 1
    meshes = {
        "regular torus 70x72": torus(70, 72),
        "irregular torus 70x72 (10% flipped diagonals)": torus(70, 72, 0.10),
    }
    for name, (V, F) in meshes.items():
        fid, uv = random_points(len(F), args.points)
        t0 = time.perf_counter()
        t = oracle.time_evaluation(V, F, fid, uv, repeats=args.repeats, isolation=args.isolation)
        wall = time.perf_counter() - t0
        ex = oracle.evaluate(
            V, F, fid[:100000], uv[:100000], derivatives=0, isolation=args.isolation
        )["exact"].mean()
        print(f"{name}: F={len(F)}, P={t['points']}, isolation={args.isolation}")
        print(
            f"  setup (refine + patch table + points + patch map): {t['setup_seconds']:.3f} s; "
            f"patch arrays {t['info']['patch_arrays']}, "
            f"local points {t['info']['num_local_points']}"
        )
        print(
            f"  eval pos+du+dv, 1 thread: median {t['seconds_per_call']:.4f} s/call "
            f"(min {t['min_seconds_per_call']:.4f}) -> "
            f"{t['points_per_second'] / 1e6:.2f} M points/s; "
            f"exact fraction {ex:.4f}; python wall incl. I/O {wall:.2f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
