"""Accuracy of the curvature estimator (issue 2 targets), printed.

Exact data curves of 41 points over +-min(15 mm, 0.35 / max|k|), three sampling planes about
60 deg apart and tilted up to 25 deg from normal planes, random rigid poses, on ellipsoids,
tori (outer and inner points) and quartic graphs. Figures: the 90th percentile of
max(|dk1|, |dk2|) / max(|k1|, |k2|) and of the normal error, for the default estimator (the
joint fit) and, side by side on the same curves, the per-curve estimate with automatic fits,
with the thesis's quadratic local fit and with a fixed quartic fit.
Then the same with Gaussian noise sigma = 0.01 mm on 101-point curves, and the noise-free
scenes translated by 1e5 mm.

    python benchmarks/bench_estimator.py [--cases N]
"""

from __future__ import annotations

import argparse

import numpy as np

from toolkit import analytic, estimate_curvature
from toolkit.geometry import unit

TARGET_EXACT, TARGET_NORMAL_DEG, TARGET_NOISY = 2e-3, 0.01, 0.05


def scenes(n_cases: int, offset: float = 0.0, seed: int = 7):
    """The same scenes for every ``offset``: translated by ``offset`` mm along a direction
    drawn from a generator of its own."""
    rng, directions = np.random.default_rng(seed), np.random.default_rng([seed, 1])
    for i in range(n_cases):
        family = analytic.FAMILIES[i % len(analytic.FAMILIES)]
        surface, p = analytic.random_case(rng, family)
        shift = offset * unit(directions.normal(size=3))
        surface, p = analytic.Posed(surface, np.eye(3), shift), p + shift
        exact = analytic.exact_curvature(surface, p[None])
        kmax = max(abs(exact.k1[0]), abs(exact.k2[0]))
        azimuths = rng.uniform(0, 180) + np.array([0.0, 60.0, 120.0]) + rng.uniform(-5, 5, 3)
        tilts = rng.uniform(-25.0, 25.0, 3)
        yield family, surface, p, exact, kmax, azimuths, tilts, rng


def errors(est, exact, kmax: float) -> tuple[float, float]:
    dk = max(abs(est.k1 - exact.k1[0]), abs(est.k2 - exact.k2[0])) / kmax
    normal = np.degrees(np.arccos(np.clip(est.normal @ exact.normal[0], -1.0, 1.0)))
    return dk, normal


VARIANTS = {
    "default (joint fit)": {},
    "per-curve, auto fits": {"estimator": "per-curve"},
    "thesis quadratic, window L/3": {"estimator": "per-curve", "degree": 2, "window": 1 / 3},
    "quartic per curve, whole curve": {"estimator": "per-curve", "degree": 4, "window": 1.0},
}


def run(n_cases: int, points: int, noise: float, offset: float = 0.0) -> dict[str, np.ndarray]:
    out: dict[str, list] = {name: [] for name in VARIANTS}
    for family, surface, p, exact, kmax, az, tilts, rng in scenes(n_cases, offset):
        half = min(15.0, 0.35 / kmax)
        curves = analytic.exact_curves(surface, p, az, tilts, half, points)
        if noise:
            curves = [c.with_points(c.points + rng.normal(0.0, noise, c.points.shape)) for c in curves]
        for name, v in VARIANTS.items():
            kw = {k: (w * half if k == "window" else w) for k, w in v.items()}
            kw = {("half_window" if k == "window" else k): w for k, w in kw.items()}
            out[name].append(errors(estimate_curvature(curves, p, **kw), exact, kmax))
    return {k: np.array(v) for k, v in out.items()}


def report(title: str, results: dict[str, np.ndarray], target: float, normal_target: float | None) -> None:
    print(f"\n{title}")
    print(f"  {'estimator':32s} {'median dk':>10s} {'p90 dk':>10s} {'p90 normal deg':>15s}")
    for name, r in results.items():
        print(f"  {name:32s} {np.median(r[:, 0]):10.2e} {np.percentile(r[:, 0], 90):10.2e} {np.percentile(r[:, 1], 90):15.2e}")
    d = results["default (joint fit)"]
    ok = np.percentile(d[:, 0], 90) <= target and (normal_target is None or np.percentile(d[:, 1], 90) <= normal_target)
    extra = f", normal <= {normal_target} deg" if normal_target else ""
    print(f"  target p90 dk <= {target:g}{extra}: {'MET' if ok else 'NOT MET'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=200)
    args = parser.parse_args()
    exact = run(args.cases, 41, 0.0)
    report(f"Exact curves, 41 points, {args.cases} scenes", exact, TARGET_EXACT, TARGET_NORMAL_DEG)
    noisy = run(args.cases, 101, 0.01)
    report(f"Noise sigma 0.01 mm, 101 points, {args.cases} scenes", noisy, TARGET_NOISY, None)
    far = run(args.cases, 41, 0.0, offset=1e5)
    report("Exact curves, scenes translated by 1e5 mm", far, TARGET_EXACT, TARGET_NORMAL_DEG)
    loss = np.abs(far["default (joint fit)"] - exact["default (joint fit)"])
    print(f"  change from translating by 1e5 mm (default): max dk {loss[:, 0].max():.2e}, max normal {loss[:, 1].max():.2e} deg")


if __name__ == "__main__":
    main()
