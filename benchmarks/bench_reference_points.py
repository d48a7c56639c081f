"""Choosing reference points at scale: farthest-point picking before and after the k-d tree,
and what a sweep's client pays at a second start.

    python benchmarks/bench_reference_points.py [--sizes 200 2000 8000] [--repeats 1]
                                                [--plan-meshes 50 --plan-points 200 --plan-settings 10]

1. ``select_reference_points`` on a closed ellipsoid of 240 x 180 x 120 mm (every point
   pressed along its normal, one curve check of three 5 mm curves), for each ``--sizes``
   points per mesh, with the farthest-point picking of before (every candidate's distance
   updated at every pick: ``m n`` work, ``m = 40 n`` candidates) and of now (only the
   candidates nearer than the largest distance, found with a k-d tree), side by side in this
   process; the points must be the same, in the same order. The median of ``--repeats``.
2. ``plan_sweep`` of ``--plan-meshes`` built-in meshes (noisy ellipsoids and pebbles, each
   its own mesh) x ``--plan-points`` x ``--plan-settings``: the first start (points chosen,
   every scene file written) and a second one (points read back from ``plan/``, scene files
   listed, not rewritten), into a temporary folder. ``--plan-meshes 0`` skips it.

The machine is shared; times are medians, not best cases.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from toolkit import sampling_points
from toolkit.mesh import Mesh, builtin_mesh
from toolkit.sampling_points import CurveCheck, curve_leaves_surface, select_reference_points


def farthest_points_full(pool, pool_app, n, seed, min_distance_mm, curve_checks, sensors, skipped):
    """The farthest-point picking as it was: every candidate's distance updated at every pick."""
    dist = np.full(len(pool), np.inf)
    chosen: list[int] = []
    rng = np.random.default_rng([seed, 1])
    nxt = int(rng.integers(len(pool)))
    while len(chosen) < n:
        if np.isneginf(dist[nxt]):
            break
        if chosen and min_distance_mm is not None and dist[nxt] < min_distance_mm:
            break
        p, a = pool[nxt], pool_app[nxt]
        s = sensors.sensor(p, a)
        if any(curve_leaves_surface(s, p, a, c) for c in curve_checks):
            skipped["curve_leaves_surface"] += 1
        else:
            chosen.append(nxt)
            dist = np.minimum(dist, np.linalg.norm(pool - p, axis=1))
        dist[nxt] = -np.inf
        dist[chosen] = -np.inf
        nxt = int(np.argmax(dist))
    return chosen


def bench_selection(sizes: list[int], repeats: int) -> None:
    e = builtin_mesh("ellipsoid")
    mesh = Mesh(e.vertices * 3.0, e.faces, name="ellipsoid x3")
    check = CurveCheck((0.0, 60.0, 120.0), None, 5.0, 0.5)
    tree = sampling_points._farthest_points
    print(f"select_reference_points on {mesh.name} ({len(mesh.faces)} faces), approach along the normal, "
          f"candidates 40 n; median of {repeats}")
    print(f"{'points':>7} {'before s':>9} {'now s':>8} {'ratio':>6}  same points")
    for n in sizes:
        times = {}
        picks = {}
        for label, fn in (("before", farthest_points_full), ("now", tree)):
            ts = []
            for _ in range(repeats):
                sampling_points._farthest_points = fn
                try:
                    t0 = time.perf_counter()
                    sel = select_reference_points(mesh, n, "normal", seed=0, curve_checks=[check])
                    ts.append(time.perf_counter() - t0)
                finally:
                    sampling_points._farthest_points = tree
            times[label] = statistics.median(ts)
            picks[label] = sel.points
        same = picks["before"].shape == picks["now"].shape and np.array_equal(picks["before"], picks["now"])
        print(f"{n:7d} {times['before']:9.2f} {times['now']:8.2f} {times['before'] / times['now']:6.1f}  "
              f"{'yes' if same else 'NO'} ({len(picks['now'])} points)", flush=True)


def bench_plan(meshes: int, points: int, settings: int) -> None:
    from toolkit.sweep import parse_sweep_spec, plan_sweep

    entries = "\n".join(
        f'[[meshes]]\npath = "builtin:{"ellipsoid" if i % 2 == 0 else "pebble"}"\nnoise_mm = 0.01\nnoise_seed = {i}\n'
        f'name = "m{i:02d}"\n' for i in range(meshes))
    noise = ", ".join(f"{0.005 * (k + 1):g}" for k in range(settings))
    text = (f'[sweep]\nname = "plan"\n[points]\nper_mesh = {points}\napproach = "normal"\n{entries}\n'
            f'[scene.sampling]\nazimuths_deg = [0, 60, 120]\nhalf_length_mm = 4.0\nspacing_mm = 0.5\n'
            f'[settings]\n"sensor.noise_mm" = [{noise}]\n')
    with tempfile.TemporaryDirectory(prefix="bench_plan_") as tmp:
        spec_path = Path(tmp) / "plan.toml"
        spec_path.write_text(text, encoding="utf-8")
        spec = parse_sweep_spec(spec_path)
        t0 = time.perf_counter()
        first = plan_sweep(spec, Path(tmp) / "out")
        t1 = time.perf_counter() - t0
        t0 = time.perf_counter()
        second = plan_sweep(spec, Path(tmp) / "out")
        t2 = time.perf_counter() - t0
        assert second.ids == first.ids and all(m.stored for m in second.meshes)
        chose = sum(m.seconds for m in first.meshes)
        print(f"plan_sweep, {meshes} meshes x {points} points x {settings} settings = {len(first.jobs)} scenes:")
        print(f"  first start {t1:.1f} s (choosing points {chose:.1f} s, {first.scenes_written} scene files written); "
              f"second start {t2:.2f} s ({second.scenes_written} written, points read back)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[200, 2000, 8000])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--plan-meshes", type=int, default=50)
    ap.add_argument("--plan-points", type=int, default=200)
    ap.add_argument("--plan-settings", type=int, default=10)
    args = ap.parse_args()
    bench_selection(args.sizes, args.repeats)
    if args.plan_meshes > 0:
        bench_plan(args.plan_meshes, args.plan_points, args.plan_settings)


if __name__ == "__main__":
    main()
