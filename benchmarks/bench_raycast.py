"""Planar-sweep ray casting: RaycastSensor.trace vs Open3D's raw cast_rays on the same rays.

    python benchmarks/bench_raycast.py [--rays 1000000] [--repeats 7] [--mesh PATH --units m]

Both run single-threaded (figures are per core), side by side in the same process,
alternating, and the medians are compared. The raw baseline casts exactly the rays the sensor
builds (one array per curve, same origins and directions) and does nothing with the result;
the sensor also builds the rays, refines every hit in float64 and makes DataCurves.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from toolkit._open3d import o3d
from toolkit.curves import DataCurve
from toolkit.mesh import builtin_mesh, load_mesh
from toolkit.sensing import RaycastSensor, planes_from_angles

TARGET_RAYS_PER_S = 1e6
MAX_OVERHEAD = 1.5


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rays", type=int, default=1_000_000)
    ap.add_argument("--curves", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--mesh", default=None, help="mesh file (default: built-in ellipsoid)")
    ap.add_argument("--units", default="mm")
    args = ap.parse_args()

    mesh = load_mesh(args.mesh, args.units) if args.mesh else builtin_mesh("ellipsoid")
    approach = np.array([0.0, 0.0, -1.0])
    sensor = RaycastSensor(mesh, nthreads=1)
    top = mesh.vertices[np.argmax(mesh.vertices[:, 2])]
    p = sensor.snap_to_surface(top + [1.0, 1.0, 5.0], approach)
    planes = planes_from_angles(approach, np.linspace(0.0, 180.0, args.curves, endpoint=False))
    per_curve = args.rays // args.curves
    half = 15.0
    spacing = 2 * half / (per_curve - 1)
    spacing *= 1 + 1e-9  # floor(half / spacing) keeps per_curve samples

    # the identical rays, prebuilt for the raw baseline
    k = int(np.floor(half / spacing + 1e-9))
    u = spacing * np.arange(-k, k + 1)
    rel = (mesh.vertices - p).astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene(nthreads=1)
    scene.add_triangles(o3d.core.Tensor(rel), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    batches = []
    for pl in planes:
        rays = np.empty((len(u), 6), np.float32)
        rays[:, :3] = u[:, None] * pl.track - sensor.standoff_mm * pl.approach
        rays[:, 3:] = pl.approach
        batches.append(o3d.core.Tensor(rays))
    n_rays = len(u) * len(planes)

    def run_sensor() -> float:
        t = time.perf_counter()
        res = sensor.trace_detailed(p, planes, half, spacing)
        dt = time.perf_counter() - t
        assert sum(r.n_requested for r in res) == n_rays
        return dt

    def run_raw() -> float:
        t = time.perf_counter()
        for b in batches:
            scene.cast_rays(b, nthreads=1)["primitive_ids"].numpy()
        return time.perf_counter() - t

    curves = [r.curve for r in sensor.trace_detailed(p, planes, half, spacing)]

    def run_datacurves() -> float:  # the part of ours spent validating DataCurve inputs
        t = time.perf_counter()
        for c in curves:
            DataCurve(c.points, c.plane_normal, c.approach, name=c.name)
        return time.perf_counter() - t

    run_sensor(), run_raw()  # warm up (scene build, caches)
    ours, raw, dcs = [], [], []
    for _ in range(args.repeats):
        ours.append(run_sensor())
        raw.append(run_raw())
        dcs.append(run_datacurves())
    t_ours, t_raw, t_dc = statistics.median(ours), statistics.median(raw), statistics.median(dcs)
    rate = n_rays / t_ours
    ratio = t_ours / t_raw
    print(f"mesh: {mesh.name}, {len(mesh.faces)} faces; {len(planes)} curves x {len(u)} rays = {n_rays} rays, 1 thread")
    def ms_range(times: list[float]) -> str:
        return f"({min(times) * 1e3:.1f}-{max(times) * 1e3:.1f})"

    ratios = [a / b for a, b in zip(ours, raw)]
    print(f"RaycastSensor.trace : median {t_ours * 1e3:8.1f} ms {ms_range(ours)} -> {rate / 1e6:6.2f} M rays/s per core")
    print(f"raw cast_rays       : median {t_raw * 1e3:8.1f} ms {ms_range(raw)} -> {n_rays / t_raw / 1e6:6.2f} M rays/s per core")
    print(f"  (median and range of {args.repeats} interleaved runs)")
    print(f"  of which DataCurve construction (input validation): {t_dc * 1e3:.1f} ms")
    print(f"overhead ratio (ours / raw): {ratio:.2f}x, per run {min(ratios):.2f}-{max(ratios):.2f}x  (target <= {MAX_OVERHEAD}x)")
    print(f"rate target >= {TARGET_RAYS_PER_S / 1e6:.1f} M rays/s per core: {'PASS' if rate >= TARGET_RAYS_PER_S else 'FAIL'}")
    print(f"overhead target: {'PASS' if ratio <= MAX_OVERHEAD else 'FAIL'}")
    return 0 if rate >= TARGET_RAYS_PER_S and ratio <= MAX_OVERHEAD else 1


if __name__ == "__main__":
    raise SystemExit(main())
