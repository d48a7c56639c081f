"""``touchpatch demo``: the estimator and the patch on exact analytic curves."""

from __future__ import annotations

import argparse

import numpy as np

from . import analytic
from .cli import int_option
from .estimate import estimate_curvature
from .patch import fit_patch

#: Demo cases: (label, surface, reference point on it), mm.
DEMO_CASES = (
    ("sphere r=25 (umbilic)", analytic.Sphere(25.0), (0.0, 0.0, 25.0)),
    ("ellipsoid 30x40x50, pole", analytic.Ellipsoid(30.0, 40.0, 50.0), (0.0, 0.0, 50.0)),
    ("torus 40/10, outer", analytic.Torus(40.0, 10.0), (50.0, 0.0, 0.0)),
    ("torus 81.7/23.6, inner (neck)", analytic.Torus(81.7, 23.6), (58.1, 0.0, 0.0)),
    ("saddle z=(0.02x^2-0.01y^2)/2", analytic.PolynomialGraph({(2, 0): 0.01, (0, 2): -0.005, (3, 0): 1e-4}), (0.0, 0.0, 0.0)),
)


def demo(args: argparse.Namespace) -> int:
    """Estimator and patch on exact analytic curves: estimated against exact curvatures."""
    rng = np.random.default_rng(args.seed)
    print(f"Three exact data curves of {args.points} points, planes 60 deg apart, tilted 0/10/20 deg;"
          f" noise sigma {args.noise} mm.\n")
    print("k1, k2 in 1/mm (convex negative); normal error in degrees.")
    header = (f"{'surface':34s} {'k1 est':>10s} {'k1 exact':>10s} {'k2 est':>10s} {'k2 exact':>10s} "
              f"{'normal (deg)':>12s}  joint fit")
    print(header)
    print("-" * len(header))
    for label, surface, point in DEMO_CASES:
        p = np.array(point, dtype=float)
        exact = analytic.exact_curvature(surface, p[None])
        kmax = max(abs(exact.k1[0]), abs(exact.k2[0]))
        half = min(15.0, 0.35 / kmax)
        curves = analytic.exact_curves(surface, p, (0, 60, 120), (0, 10, 20), half, args.points)
        if args.noise:
            curves = [c.with_points(c.points + rng.normal(0.0, args.noise, c.points.shape)) for c in curves]
        est = estimate_curvature(curves, p)
        err = np.degrees(np.arccos(np.clip(est.normal @ exact.normal[0], -1, 1)))
        fits = f"(degree {est.joint.degree}, radius {est.joint.half_window:.2g} mm)"
        flag = "  [umbilic]" if est.umbilic else ""
        print(f"{label:34s} {est.k1:10.6f} {exact.k1[0]:10.6f} {est.k2:10.6f} {exact.k2[0]:10.6f} {err:12.2e}  {fits}{flag}")

    # Folding: the thesis's bottle-neck experiment (Table 3.1) on an exact hyperbolic neck.
    surface, p = analytic.Torus(81.7, 23.6), np.array([58.1, 0.0, 0.0])
    data = analytic.exact_curves(surface, p, (10, 70, 130), (4, -6, 8), 12.0, 19)
    verify = analytic.exact_curves(surface, p, np.arange(9) * 20.0 + 5.0, None, 12.0, 19, prefix="verify")
    data = [c.with_points(c.points + rng.normal(0.0, 0.02, c.points.shape)) for c in data]
    est = estimate_curvature(data, p)
    data_pts = np.vstack([c.points for c in data])
    verify_pts = np.vstack([c.points for c in verify])
    print("\nHyperbolic neck (as thesis Table 3.1), 3 x 19 data points with 0.02 mm noise, 9 x 19 verification points:")
    print(f"{'patch':24s} {'TAGC':>10s} {'data err (mm)':>14s} {'verify err (mm)':>16s}")
    for label, weight in (("plain least squares", 0.0), ("regularised, lambda 0.3", 0.3)):
        patch = fit_patch(data, est, tagc_weight=weight)
        print(f"{label:24s} {patch.tagc:10.4f} {patch.mean_abs_error(data_pts):14.4f} {patch.mean_abs_error(verify_pts):16.4f}")
    print("(thesis, real bottle: TAGC 16.3026 -> 0.0083, verification error 13.0042 -> 0.0826 mm)")
    return 0


#: Fewest points per curve the joint fit takes.
MIN_POINTS = 5


def _noise(text: str) -> float:
    try:
        sigma = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of mm, got {text!r}") from None
    if not (np.isfinite(sigma) and sigma >= 0):
        raise argparse.ArgumentTypeError(f"must be a number of mm >= 0, got {text}")
    return sigma


def add_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``touchpatch demo [--points N] [--noise SIGMA] [--seed S]``."""
    p = subparsers.add_parser("demo", help="estimator and patch on exact analytic curves")
    p.add_argument("--points", type=int_option(MIN_POINTS, "the joint fit's minimum per curve"), default=41,
                   help=f"points per curve, at least {MIN_POINTS} (default 41)")
    p.add_argument("--noise", type=_noise, default=0.0, help="Gaussian noise sigma, mm, >= 0 (default 0)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.set_defaults(func=demo)
    return p
