"""libigl ground truth on a crop vs the whole mesh, as the mesh grows to ~1.3M faces.

    python benchmarks/bench_truth.py [--repeats 5] [--max-subdivisions 8]

Ellipsoids with semi-axes (40, 30, 20) * s mm are meshed at the same edge length (~1.2 mm)
for growing s, so the neighbourhood of the reference point (top of the ellipsoid) is the
same size in faces while the whole mesh grows ~4x per row. Both computations run side by
side in the same process; figures are medians (the whole mesh once at the largest size).
The crop uses a k-d tree index built once per mesh (its time is printed separately).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import trimesh

from toolkit.analytic import Ellipsoid
from toolkit.mesh import Mesh
from toolkit.truth import exact_truth, libigl_curvature, mesh_index


def ellipsoid_mesh(subdivisions: int) -> tuple[np.ndarray, np.ndarray, Ellipsoid]:
    scale = 2.0 ** (subdivisions - 5)  # keeps the edge length ~1.2 mm
    axes = np.array([40.0, 30.0, 20.0]) * scale
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    u = np.asarray(ico.vertices) / np.linalg.norm(ico.vertices, axis=1, keepdims=True)
    return u * axes, np.asarray(ico.faces, np.int64), Ellipsoid(*axes)


def timed(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--max-subdivisions", type=int, default=8)
    args = ap.parse_args()
    print(f"{'faces':>9} {'index s':>8} {'crop faces':>10} {'crop s':>8} {'whole s':>8} {'whole/crop':>10}  k1 crop / whole / exact (1/mm)")
    crop_times = []
    for sub in range(5, args.max_subdivisions + 1):
        v, f, surface = ellipsoid_mesh(sub)
        p = exact_truth(surface, [0.1 * surface.a, 0.05 * surface.b, surface.c]).point
        exact = exact_truth(surface, p)
        mesh = Mesh(v, f, name=f"ellipsoid x{sub}")
        t0 = time.perf_counter()
        mesh_index(mesh)  # one-time spatial index, cached on the mesh
        t_index = time.perf_counter() - t0
        t_crop, crop = timed(lambda: libigl_curvature(mesh, p), args.repeats)
        reps = 1 if len(f) > 500_000 else max(1, args.repeats // 2)
        t_whole, whole = timed(lambda: libigl_curvature(mesh, p, crop=False), reps)
        crop_times.append(t_crop)
        print(
            f"{len(f):>9} {t_index:>8.3f} {crop.n_faces:>10} {t_crop:>8.4f} {t_whole:>8.3f} {t_whole / t_crop:>9.0f}x"
            f"  {crop.k1:.6f} / {whole.k1:.6f} / {exact.k1:.6f}"
        )
    growth = crop_times[-1] / crop_times[0]
    print(f"crop time, largest / smallest mesh: {growth:.2f}x for {2 ** (2 * (args.max_subdivisions - 5))}x the faces "
          "(index built once per mesh, reported separately)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
