"""Speed of the regularised patch fit (issue 2 targets), printed.

The thesis's bottle-neck layout (Table 3.1): a hyperbolic point with principal curvatures
about -0.0424 and 0.0172 1/mm, three 19-point curves over +-12 mm (57 points) with 0.05 mm
noise, about 1,500 TAGC grid points. Side by side in one run, on one core: the default fit
(BFGS with analytic gradients), scipy's derivative-free Powell on the same objective from
the same start, and the thesis's steepest descent with sign fixing. Both BFGS and Powell
stop at a relative decrease of 1e-7 (``tol``); Powell keeps scipy's default line-search
tolerance (``xtol`` 1e-4), since tighter ones (1e-6 to 1e-10) cost it up to twice the
time for gaps to the minimum of the same size (the second table). Medians over repeated runs, the fast and Powell calls
interleaved (25 and 5 per scene).

Columns: whole-fit times and their ratio; the minimisers' own times (``MongePatch.timing``,
from the same start, after the shared set-up) and their ratio; objective evaluations; and
each method's gap to the lowest objective found for the scene (including a fast fit run to
tolerance 1e-12), so that equal accuracy can be checked. A ceiling follows: Powell's
whole fit over the time the fast fit's own TAGC evaluations and gradients take alone, the
speed-up it would have were everything else free. A second table runs Powell at
tighter line-search tolerances, to show what the baseline's setting costs and buys. Last,
exact sections of a sphere, symmetric data where the fast fit can stop above Powell's
minimum: the objectives, and how near each patch is to the sphere.

    python benchmarks/bench_patch.py [--scenes N] [--layouts N]
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")  # one core, as the target says

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import timeit  # noqa: E402

import numpy as np  # noqa: E402

from toolkit import analytic, estimate_curvature, fit_patch, patch  # noqa: E402

TARGET_MS, TARGET_RATIO = 20.0, 50.0
#: Powell line-search tolerances measured besides the baseline's (patch.POWELL_XTOL).
POWELL_XTOLS = (1e-4, 1e-6, 1e-8, 1e-10)
NECK, NECK_P = analytic.Torus(81.7, 23.6), np.array([58.1, 0.0, 0.0])


def scene(seed: int):
    rng = np.random.default_rng(seed)
    az0 = rng.uniform(0, 180)
    data = analytic.exact_curves(NECK, NECK_P, az0 + np.array([0.0, 60.0, 120.0]), None, 12.0, 19)
    data = [c.with_points(c.points + rng.normal(0, 0.05, c.points.shape)) for c in data]
    return data, estimate_curvature(data, NECK_P)


def timed(fns, rounds: int, repeats: tuple[int, ...]):
    """Median whole-call and minimiser milliseconds of each of ``fns``, and its last result.

    The calls are interleaved, ``rounds`` times ``repeats[i]`` calls of ``fns[i]`` in turn,
    so that a noisy spell on the machine slows all methods alike.
    """
    times = [[] for _ in fns]
    minimiser = [[] for _ in fns]
    results = [None] * len(fns)
    for _ in range(rounds):
        for i, (fn, repeat) in enumerate(zip(fns, repeats)):
            for _ in range(repeat):
                t0 = time.perf_counter()
                results[i] = fn()
                times[i].append(time.perf_counter() - t0)
                minimiser[i].append(results[i].timing["minimise"])
    return [(1e3 * statistics.median(t), 1e3 * statistics.median(m), r)
            for t, m, r in zip(times, minimiser, results)]


def evaluation_ms(fit) -> float:
    """Milliseconds that ``fit``'s own objective evaluations and gradients take alone: its
    ``evaluations`` TAGC values and ``iterations + 1`` gradients, each timed on its final
    coefficients (the data term and everything else left out, so a lower bound)."""
    tagc, b = fit._tagc, fit._scaled
    value = min(timeit.repeat(lambda: tagc.evaluate(b), number=200, repeat=5)) / 200
    both = min(timeit.repeat(lambda: tagc.gradient(tagc.evaluate(b)[1]), number=200, repeat=5)) / 200
    return 1e3 * (fit.evaluations * value + (fit.iterations + 1) * (both - value))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=9)
    parser.add_argument("--layouts", type=int, default=48, help="exact sphere layouts (symmetric data)")
    args = parser.parse_args()
    print(f"{'scene':>5s} {'grid':>5s} | {'fit ms: fast':>12s} {'powell':>7s} {'ratio':>6s} | "
          f"{'minimiser ms: fast':>18s} {'powell':>7s} {'ratio':>6s} | {'evals: fast':>11s} {'powell':>6s} | "
          f"{'gap: fast':>9s} {'powell':>8s} {'thesis':>8s} | {'thesis ms':>9s}")
    rows = []
    for seed in range(args.scenes):
        data, est = scene(seed)
        (t_fast, m_fast, fast), (t_pow, m_pow, powell) = timed(
            [lambda: fit_patch(data, est, tagc_weight=0.3),
             lambda: fit_patch(data, est, tagc_weight=0.3, method="powell")], 5, (5, 1))
        t0 = time.perf_counter()
        thesis = fit_patch(data, est, tagc_weight=0.3, method="thesis")
        t_th = 1e3 * (time.perf_counter() - t0)
        tight = fit_patch(data, est, tagc_weight=0.3, tol=1e-12)
        best = min(p.objective for p in (fast, powell, thesis, tight))
        gap = {name: (p.objective - best) / best for name, p in
               (("fast", fast), ("powell", powell), ("thesis", thesis))}
        rows.append(dict(fast=t_fast, ratio=t_pow / t_fast, minimiser=m_pow / m_fast,
                         ceiling=t_pow / evaluation_ms(fast),
                         evals=powell.evaluations / fast.evaluations,
                         not_worse=fast.objective <= powell.objective, data=data, est=est, best=best))
        print(f"{seed:5d} {len(fast.grid):5d} | {t_fast:12.2f} {t_pow:7.1f} {t_pow / t_fast:6.1f} | "
              f"{m_fast:18.2f} {m_pow:7.1f} {m_pow / m_fast:6.1f} | "
              f"{fast.evaluations:11d} {powell.evaluations:6d} | "
              f"{gap['fast']:9.1e} {gap['powell']:8.1e} {gap['thesis']:8.1e} | {t_th:9.0f}")

    def median(key):
        return statistics.median(r[key] for r in rows)

    print(f"\nmedian default fit {median('fast'):.2f} ms (target < {TARGET_MS:g} ms): "
          f"{'MET' if median('fast') < TARGET_MS else 'NOT MET'}")
    print(f"median speed-up of the whole fit over Powell {median('ratio'):.1f}x "
          f"(target >= {TARGET_RATIO:g}x): {'MET' if median('ratio') >= TARGET_RATIO else 'NOT MET'}")
    print(f"median speed-up of the minimiser alone {median('minimiser'):.1f}x, "
          f"with {median('evals'):.0f}x fewer objective evaluations")
    print(f"ceiling of the whole-fit speed-up were all but the fast fit's TAGC evaluations and gradients free "
          f"(set-up, starts, start Hessian, BFGS algebra): {median('ceiling'):.1f}x")
    print(f"fast objective <= Powell's on {sum(r['not_worse'] for r in rows)} of {len(rows)} scenes")
    powell_tolerances(rows)
    symmetric_sphere(args.layouts)


def symmetric_sphere(layouts: int) -> None:
    """Exact sections of a sphere (radius 30 mm, three 41-point curves over +-10 mm, planes
    50-70 deg apart, every other layout tilted up to 25 deg): symmetric data, where the
    fast fit can stop in a local minimum above Powell's. Its objective against Powell's and
    the thesis method's, and each patch's error against the sphere along nine exact
    verification sections."""
    if layouts <= 0:
        return
    radius, rng = 30.0, np.random.default_rng(0)
    sphere, p = analytic.Sphere(radius), np.array([0.0, 0.0, radius])
    rows = []
    for i in range(layouts):
        az0, step = rng.uniform(0, 180), rng.uniform(50, 70)
        tilts = rng.uniform(-25, 25, 3) if i % 2 else None
        data = analytic.exact_curves(sphere, p, az0 + step * np.arange(3), tilts, 10.0, 41)
        verify = np.vstack([c.points for c in analytic.exact_curves(sphere, p, az0 + 10 + 20 * np.arange(9), None, 10.0, 41)])
        est = estimate_curvature(data, p)
        fits = [fit_patch(data, est, method=m) for m in ("fast", "powell", "thesis")]
        grid = fits[0].grid  # the sphere's own TAGC over the same grid: |K| dA = dx dy / (r sqrt(r^2 - x^2 - y^2))
        own = fits[0].grid_spacing ** 2 * np.sum(1.0 / (radius * np.sqrt(radius ** 2 - np.sum(grid ** 2, axis=1))))
        rows.append([fits[0].objective / f.objective - 1 for f in fits[1:]] + [f.mean_abs_error(verify) for f in fits[:2]]
                    + [f.tagc / own for f in fits[:2]])
    over_powell, over_thesis, err_fast, err_powell, tagc_fast, tagc_powell = np.array(rows).T
    high = over_powell > 0.01
    print(f"\nexact sphere sections, {layouts} layouts: fast objective more than 1% above Powell's on {high.sum()} "
          f"(by up to {over_powell.max():.0%}); below the thesis method's on {(over_thesis < 0).sum()} "
          f"(fast over thesis {1 + over_thesis.min():.2f} to {1 + over_thesis.max():.2f})")
    print(f"  error against the sphere on the verification curves, median mm: fast {np.median(err_fast):.3f}, "
          f"Powell {np.median(err_powell):.3f}", end="")
    if high.any():
        print(f"; where fast's objective is higher: fast {np.median(err_fast[high]):.3f}, "
              f"Powell {np.median(err_powell[high]):.3f}", end="")
    print(f"\n  TAGC over the sphere's own on the same grid, median: fast {np.median(tagc_fast):.2f}, "
          f"Powell {np.median(tagc_powell):.2f}")


def powell_tolerances(rows: list[dict]) -> None:
    """Powell at other line-search tolerances: its time (one call per scene, beside three
    default fits for the speed-up), evaluations and gap to the scene's lowest objective."""
    print(f"\nPowell's line-search tolerance (baseline xtol = {patch.POWELL_XTOL:g}), medians over the scenes:")
    print(f"{'xtol':>7s} | {'ms':>6s} {'evals':>6s} {'fast speed-up':>13s} | {'gap: median':>11s} {'max':>8s}")
    baseline = patch.POWELL_XTOL
    try:
        for xtol in POWELL_XTOLS:
            patch.POWELL_XTOL = xtol
            ms, evals, ratio, gaps = [], [], [], []
            for r in rows:
                (t_pow, _, res), (t_fast, _, _) = timed(
                    [lambda: fit_patch(r["data"], r["est"], tagc_weight=0.3, method="powell"),
                     lambda: fit_patch(r["data"], r["est"], tagc_weight=0.3)], 1, (1, 3))
                ms.append(t_pow)
                evals.append(res.evaluations)
                ratio.append(t_pow / t_fast)
                gaps.append((res.objective - r["best"]) / r["best"])
            print(f"{xtol:7.0e} | {statistics.median(ms):6.1f} {statistics.median(evals):6.0f} "
                  f"{statistics.median(ratio):12.1f}x | {statistics.median(gaps):11.1e} {max(gaps):8.1e}")
    finally:
        patch.POWELL_XTOL = baseline


if __name__ == "__main__":
    main()
