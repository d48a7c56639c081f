"""The estimator comparison: the three-curve estimate against osculating jets
over all points, at several noise levels."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..runner import Task
from .common import BUILTIN_SHAPES, Config, ok_results, report_failures, scene_for, slug, study_task


COMPARE_NOISE = (0.0, 0.02, 0.05)


def compare_tasks(cfg: Config) -> list[Task]:
    tasks = []
    noises = (0.0, 0.05) if cfg.quick else COMPARE_NOISE
    seeds = range(1, (1 if cfg.quick else 5) + 1)
    for shape in BUILTIN_SHAPES:
        for noise in noises:
            for seed in seeds:
                if noise == 0 and seed > 1:
                    continue
                scene = scene_for(shape, cfg.folder, noise_mm=noise, seed=seed, verify_curves=0)
                tasks.append(study_task(f"cmp-{slug(shape.name)}-n{noise:g}-s{seed}", scene,
                                        {"validation": False, "truth_curves": False}, shape.name))
    return tasks


METHODS = (("three-curve (thesis, auto fits)", "estimate"), ("jet degree 2, all points", "jet2"),
           ("jet degree 4, all points", "jet4"), ("libigl on the mesh", "libigl"))


def _method_err(r: dict, method: str, against: str = "vs_exact") -> dict | None:
    if method == "estimate":
        return r["errors"][against]
    if method == "libigl":
        return r["errors"].get("libigl_vs_exact") if against == "vs_exact" else None
    return r["jets"][method][against]


def build_compare(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from .. import report as rp

    runs = ok_results(results, "cmp-") + [r for r in ok_results(results, "t32-") if r["truth"]["exact"] is not None]
    report.section("Estimator comparison against exact truth",
                   "The thesis's three-curve estimator (each curve's local fit chosen from the data) against an "
                   "osculating jet of degree 2 and of degree 4 fitted to all curve points at once (as CGAL's jet "
                   "fitting does, in the PCA frame, refitted once in the fitted normal's frame), and against "
                   "libigl's principal_curvature on the mesh itself (5 rings, on a crop). Built-in meshes (1.5 mm "
                   "edges), exact curvature; three 41-point curves over +-10 mm (+-6 mm on the inner torus), planes "
                   "60 deg apart.")
    rows = []
    summary = {}
    noises = sorted({r["noise_mm"] for r in runs})
    for noise in noises:
        sel = [r for r in runs if r["noise_mm"] == noise]
        for label, method in METHODS:
            errs = [_method_err(r, method) for r in sel]
            errs = [e for e in errs if e is not None]
            if not errs:
                continue
            rel = np.array([e["rel"] for e in errs])
            nd = np.array([e["normal_deg"] for e in errs])
            rows.append({"noise": noise, "method": label, "n": len(errs), "median_rel": float(np.median(rel)),
                         "p90_rel": float(np.percentile(rel, 90)), "max_rel": float(rel.max()),
                         "median_normal": float(np.median(nd))})
            summary[f"{method}@{noise:g}"] = float(np.median(rel))
    report.table("compare", rows, [
        rp.Col("noise", "noise sigma mm", ".3g"), rp.Col("method", "estimator"), rp.Col("n", "scenes"),
        rp.Col("median_rel", "median rel. error", ".4f"), rp.Col("p90_rel", "90th pct", ".4f"),
        rp.Col("max_rel", "worst", ".4f"), rp.Col("median_normal", "median normal err. deg", ".3f"),
    ], caption="Relative error max(|dk1|, |dk2|) / max(|k1|, |k2|) against the exact curvature, over the built-in "
               "shapes and noise realisations. libigl does not see the noise: it works on the mesh.")
    per_shape = []
    for r in runs:
        for label, method in METHODS:
            e = _method_err(r, method)
            if e is not None:
                per_shape.append({"shape": r["label"], "noise": r["noise_mm"], "method": method, "rel": e["rel"],
                                  "normal_deg": e["normal_deg"]})
    report.data("compare_per_scene", per_shape)
    if per_shape:
        report.figure("compare", rp.fig_compare(per_shape, [m for _, m in METHODS], [l for l, _ in METHODS]),
                      "Relative curvature error per shape and estimator (log scale; each dot one scene, noise as marked).")
    report_failures(report, results, "cmp-", "comparison scenes that failed")
    return summary
