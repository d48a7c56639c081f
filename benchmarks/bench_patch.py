"""Speed of the regularised patch fit (issue 2 targets), printed.

The thesis's bottle-neck layout (Table 3.1): a hyperbolic point with principal curvatures
about -0.0424 and 0.0172 1/mm, three 19-point curves over +-12 mm (57 points) with 0.05 mm
noise, about 1,500 TAGC grid points. Side by side in one run, on one core: the default fit
(L-BFGS with analytic gradients), scipy's derivative-free Powell on the same objective from
the same start (tolerances tight enough to reach the same minimum), and the thesis's
steepest descent with sign fixing. Medians over repeated runs; objectives reached.

    python benchmarks/bench_patch.py [--scenes N]
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")  # one core, as the target says

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from toolkit import analytic, estimate_curvature, fit_patch  # noqa: E402

TARGET_MS, TARGET_RATIO = 20.0, 50.0
NECK, NECK_P = analytic.Torus(81.7, 23.6), np.array([58.1, 0.0, 0.0])


def scene(seed: int):
    rng = np.random.default_rng(seed)
    az0 = rng.uniform(0, 180)
    data = analytic.exact_curves(NECK, NECK_P, az0 + np.array([0.0, 60.0, 120.0]), None, 12.0, 19)
    data = [c.with_points(c.points + rng.normal(0, 0.05, c.points.shape)) for c in data]
    return data, estimate_curvature(data, NECK_P)


def timed(fn, repeats: int):
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=5)
    args = parser.parse_args()
    print(f"{'scene':>5s} {'grid':>5s} {'fast ms':>8s} {'powell ms':>10s} {'ratio':>6s} "
          f"{'thesis ms':>10s} {'obj fast':>10s} {'obj powell':>11s} {'obj thesis':>11s}")
    fast_ms, ratios = [], []
    for seed in range(args.scenes):
        data, est = scene(seed)
        t_fast, fast = timed(lambda: fit_patch(data, est, tagc_weight=0.3), 21)
        t_pow, powell = timed(lambda: fit_patch(data, est, tagc_weight=0.3, method="powell"), 3)
        t_th, thesis = timed(lambda: fit_patch(data, est, tagc_weight=0.3, method="thesis"), 1)
        fast_ms.append(1e3 * t_fast)
        ratios.append(t_pow / t_fast)
        print(f"{seed:5d} {len(fast.grid):5d} {1e3 * t_fast:8.2f} {1e3 * t_pow:10.1f} {t_pow / t_fast:6.1f} "
              f"{1e3 * t_th:10.1f} {fast.objective:10.5f} {powell.objective:11.5f} {thesis.objective:11.5f}")
    med_ms, med_ratio = statistics.median(fast_ms), statistics.median(ratios)
    print(f"\nmedian default fit {med_ms:.2f} ms (target < {TARGET_MS:g} ms): {'MET' if med_ms < TARGET_MS else 'NOT MET'}")
    print(f"median speed-up over Powell {med_ratio:.1f}x (target >= {TARGET_RATIO:g}x): "
          f"{'MET' if med_ratio >= TARGET_RATIO else 'NOT MET'}")


if __name__ == "__main__":
    main()
