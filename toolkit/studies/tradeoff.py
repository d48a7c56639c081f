"""Speed against accuracy: one factor at a time around a baseline, with the Pareto
front and the settings that are never worth it."""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from ..runner import Task
from .common import (
    BOTTLE, BUILTIN_SHAPES, Config, median_of, ok_results, report_failures, scene_for,
    slug, study_task,
)



#: One-factor-at-a-time sweep around the baseline: (factor, value label, scene kwargs, options).
def tradeoff_settings(quick: bool) -> list[tuple[str, str, dict[str, Any], dict[str, Any]]]:
    """The sweep: ``(factor, value, scene overrides, simulate options)``; the baseline first."""
    s: list[tuple[str, str, dict[str, Any], dict[str, Any]]] = [("baseline", "41 pts, +-12 mm, auto fit, 1500 grid, fast", {}, {})]

    def add(factor: str, values: Sequence, make: Callable[[Any], tuple[str, dict, dict]]) -> None:
        for v in values:
            s.append((factor, *make(v)))

    add("points per curve", (11, 81) if quick else (11, 19, 81, 161), lambda n: (f"{n}", {"points_per_curve": n}, {}))
    add("curve half length mm", (6,) if quick else (4, 8, 16), lambda h: (f"{h}", {"half_length_mm": float(h)}, {}))
    add("fit degree (forced)", (2, 4) if quick else (2, 3, 4, 6), lambda d: (f"{d}", {}, {"fit_degree": d}))
    add("fit half window mm (forced)", (4,) if quick else (2, 4, 8), lambda w: (f"{w}", {}, {"fit_half_window": float(w)}))
    add("TAGC grid points", (300,) if quick else (200, 500, 5000), lambda g: (f"{g}", {}, {"grid_points": g}))
    add("optimiser", ("thesis",) if quick else ("thesis", "powell"), lambda m: (m, {}, {"patch_method": m}))
    add("optimiser tolerance", (1e-4,) if quick else (1e-4, 1e-6, 1e-10), lambda t: (f"{t:g}", {}, {"tol": t}))
    add("mesh resolution mm", (3.0,) if quick else (0.75, 3.0), lambda r: (f"{r}", {"resolution_mm": r}, {}))
    add("noise sigma mm", (0.0, 0.1) if quick else (0.0, 0.01, 0.05, 0.1), lambda n: (f"{n}", {"noise_mm": n}, {}))
    return s


TRADEOFF_SHAPES = (BOTTLE, BUILTIN_SHAPES[0])
#: "Never worth it": another setting at least this much faster (fraction) ...
DOMINANCE_TIME = 0.2
#: ... and no more than this much less accurate in either error (fraction; below the seed-to-seed spread).
DOMINANCE_ERROR = 0.02
#: Factors that describe the world rather than a setting one chooses.
ENVIRONMENT_FACTORS = ("noise sigma mm",)


def _tr_prefix(factor: str, value: str) -> str:
    return f"tr-{slug(factor)}--{slug(value)}--"


def tradeoff_tasks(cfg: Config) -> list[Task]:
    tasks = []
    seeds = range(1, (1 if cfg.quick else 3) + 1)
    for factor, value, scene_kw, opts in tradeoff_settings(cfg.quick):
        for shape in TRADEOFF_SHAPES:
            for seed in seeds:
                if factor == "optimiser" and value == "powell" and seed > 1:
                    continue  # slow; one realisation shows its cost
                kw = {"half_length_mm": 12.0, "noise_mm": 0.02, "verify_curves": 6, "resolution_mm": 1.5, **scene_kw}
                scene = scene_for(shape, None, seed=seed, **kw)
                o = {"jets": False, "libigl": False, "validation": False, "repeat": 1 if factor == "optimiser" else 2, **opts}
                tasks.append(study_task(f"{_tr_prefix(factor, value)}{slug(shape.name)}-s{seed}", scene, o, f"{factor}={value}"))
    return tasks


def pareto_front(times: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """Boolean mask of the points no other point beats in both time and error (ties kept)."""
    t, e = np.asarray(times, float), np.asarray(errors, float)
    keep = np.ones(len(t), bool)
    for i in range(len(t)):
        better = (t <= t[i]) & (e <= e[i]) & ((t < t[i]) | (e < e[i]))
        keep[i] = not better.any()
    return keep


def build_tradeoff(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from .. import report as rp

    settings = tradeoff_settings(cfg.quick)
    rows = []
    for factor, value, _, _ in settings:
        runs = ok_results(results, _tr_prefix(factor, value))
        if not runs:
            continue
        rows.append({
            "factor": factor, "value": value, "n": len(runs),
            "time_ms": 1e3 * median_of([r["timing_s"]["pipeline"] for r in runs]),
            "sense_ms": 1e3 * median_of([r["timing_s"]["sense"] for r in runs]),
            "estimate_ms": 1e3 * median_of([r["timing_s"]["estimate"] for r in runs]),
            "patch_ms": 1e3 * median_of([r["timing_s"]["patch_regularised"] for r in runs]),
            "curv_err": median_of([r["errors"]["vs_exact"]["rel"] for r in runs]),
            "patch_err": median_of([r["patches"]["regularised"]["err_truth"] for r in runs]),
            "environment": factor in ENVIRONMENT_FACTORS,
        })
    choice = [r for r in rows if not r["environment"]]
    if choice:
        t = np.array([r["time_ms"] for r in choice])
        fc = pareto_front(t, np.array([r["curv_err"] for r in choice]))
        fp = pareto_front(t, np.array([r["patch_err"] for r in choice]))
        for r, a, b in zip(choice, fc, fp):
            r["front_curv"], r["front_patch"] = bool(a), bool(b)
            dominated = [o for o in choice if o is not r and o["time_ms"] <= (1 - DOMINANCE_TIME) * r["time_ms"]
                         and o["curv_err"] <= (1 + DOMINANCE_ERROR) * r["curv_err"]
                         and o["patch_err"] <= (1 + DOMINANCE_ERROR) * r["patch_err"]]
            r["never_worth_it"] = bool(dominated)
            r["beaten_by"] = (min(dominated, key=lambda o: o["time_ms"])["factor"] + " = " +
                              min(dominated, key=lambda o: o["time_ms"])["value"]) if dominated else ""
    for r in rows:
        if r["environment"]:
            r.update(front_curv=None, front_patch=None, never_worth_it=None, beaten_by="(not a setting)")
    report.section("Speed against accuracy",
                   "One setting changed at a time from the baseline (41-point curves over +-12 mm, automatic "
                   "per-curve fits, about 1500 TAGC grid points, BFGS 'fast' minimiser with tolerance 1e-7, 1.5 mm "
                   "mesh, noise 0.02 mm), on the built-in bottle neck and ellipsoid. Time is the pipeline's: sensing, "
                   "estimate and regularised patch (median CPU time of the scene's process, one thread, best of two runs). Errors are against the "
                   "exact surface: the relative curvature error and the patch's mean |dz| along noise-free "
                   "verification sections, within the patch domain. A setting is 'never worth it' when another setting is "
                   f"at least {100 * DOMINANCE_TIME:g} % faster and no more than {100 * DOMINANCE_ERROR:g} % less accurate "
                   "in either error. Noise is swept too, but it is the world's, not a "
                   "choice: it is shown and kept out of the front.")
    report.table("tradeoff", rows, [
        rp.Col("factor", "factor"), rp.Col("value", "value"), rp.Col("n", "runs"), rp.Col("time_ms", "time ms", ".1f"),
        rp.Col("sense_ms", "sense ms", ".1f"), rp.Col("estimate_ms", "estimate ms", ".1f"), rp.Col("patch_ms", "patch ms", ".1f"),
        rp.Col("curv_err", "rel. curv. error", ".4f"), rp.Col("patch_err", "patch err. mm", ".4f"),
        rp.Col("front_curv", "front (curv.)"), rp.Col("front_patch", "front (patch)"),
        rp.Col("never_worth_it", "never worth it"), rp.Col("beaten_by", "beaten by"),
    ], caption="Medians over both shapes and the noise realisations.")
    never = [f"{r['factor']} = {r['value']}" for r in choice if r.get("never_worth_it")]
    report.text("**Never worth it** (another setting is clearly faster and no less accurate): "
                + (", ".join(never) if never else "none") + ".")
    if rows:
        report.figure("tradeoff", rp.fig_tradeoff(rows),
                      "Error against time for every setting (left: curvature, right: patch), Pareto front as a line; "
                      "the baseline is the star, noise levels are grey crosses.")
    report_failures(report, results, "tr-", "sweep runs that failed")
    return {"never_worth_it": never}
