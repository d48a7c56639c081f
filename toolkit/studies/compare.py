"""The estimator comparison: the three-curve estimate against osculating jets
over all points, at several noise levels."""

from __future__ import annotations

import json
from typing import Any, Sequence

import numpy as np

from ..runner import Task
from .common import BUILTIN_SHAPES, Config, Shape, ok_results, report_failures, scene_for, slug, study_task


COMPARE_NOISE = (0.0, 0.02, 0.05)
#: Points per data curve (odd: the reference point is one of them).
COMPARE_POINTS = 41
#: Medians within this fraction of each other are called level, not a win.
LEVEL = 0.10


def compare_tasks(cfg: Config) -> list[Task]:
    tasks = []
    noises = (0.0, 0.05) if cfg.quick else COMPARE_NOISE
    seeds = range(1, (1 if cfg.quick else 5) + 1)
    for shape in BUILTIN_SHAPES:
        for noise in noises:
            for seed in seeds:
                if noise == 0 and seed > 1:
                    continue
                scene = scene_for(shape, cfg.folder, points_per_curve=COMPARE_POINTS, noise_mm=noise, seed=seed,
                                  verify_curves=0)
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


def estimate_inputs(scene: dict[str, Any]) -> str:
    """The scene content that determines its estimate, as a canonical string: the mesh, the
    reference, the sampling planes and spacing, the sensor (noise, seed, effects) and the
    estimator settings. The verification curves (traced after the data curves, from their own
    random streams) and the patch settings do not enter it."""
    sampling = {k: v for k, v in scene["sampling"].items() if k != "verify_curves"}
    content = {k: scene.get(k) for k in ("mesh", "reference", "sensor", "estimate")}
    return json.dumps({**content, "sampling": sampling}, sort_keys=True)


def distinct_runs(runs: Sequence[dict[str, Any]]) -> tuple[list[dict[str, Any]], int]:
    """``runs`` without the repeats of a scene (same :func:`estimate_inputs`; the first one
    stays), and how many were dropped."""
    seen: set[str] = set()
    out = []
    for r in runs:
        sig = estimate_inputs(r["scene"])
        if sig not in seen:
            seen.add(sig)
            out.append(r)
    return out, len(runs) - len(out)


def half_length_text(shapes: Sequence[Shape]) -> str:
    """The data curves' half lengths of ``shapes``, e.g. ``"+-10 mm (+-6 mm on the torus
    (inner), +-12 mm on the bottle neck)"``: the most common one first, the others by shape."""
    if not shapes:
        raise ValueError("half_length_text needs at least one shape")
    lengths = [s.half_length_mm for s in shapes]
    common = max(dict.fromkeys(lengths), key=lengths.count)
    others = [f"+-{s.half_length_mm:g} mm on the {s.name}" for s in shapes if s.half_length_mm != common]
    return f"+-{common:g} mm" + (f" ({', '.join(others)})" if others else "")


def _stats(rel: np.ndarray) -> dict[str, float]:
    q25, med, q75, p90 = np.percentile(rel, [25, 50, 75, 90])
    return {"median": float(med), "q25": float(q25), "q75": float(q75), "p90": float(p90)}


def conclusion(noise: float, three: np.ndarray, jet4: np.ndarray) -> str:
    """One sentence: which of the three-curve estimator and the degree-4 jet is more accurate
    at ``noise`` (mm), from their relative errors over the same scenes (paired, shape (n,)).

    One beats the other when its median is lower by more than :data:`LEVEL` and it is closer
    to the truth in more than half of the scenes; medians within :data:`LEVEL` are level;
    otherwise neither wins clearly (the lower median comes from a few shapes).
    """
    three, jet4 = np.asarray(three, float), np.asarray(jet4, float)
    if three.shape != jet4.shape or three.ndim != 1 or not len(three):
        raise ValueError(f"conclusion needs paired errors of shape (n,), got {three.shape} and {jet4.shape}")
    n = len(three)
    st = {"three": _stats(three), "jet": _stats(jet4)}
    name = {"three": "the three-curve estimator", "jet": "the degree-4 jet over all points"}
    closer = {"jet": int(np.sum(jet4 < three)), "three": int(np.sum(three < jet4))}
    win, lose = ("jet", "three") if st["jet"]["median"] < st["three"]["median"] else ("three", "jet")
    nums = (f"median relative error {st[win]['median']:.4f} (90th percentile {st[win]['p90']:.4f}) against "
            f"{st[lose]['median']:.4f} ({st[lose]['p90']:.4f})")
    where = f"At noise {noise:g} mm ({n} scenes)"
    if st[lose]["median"] - st[win]["median"] <= LEVEL * st[lose]["median"]:
        return f"{where} {name[win]} and {name[lose]} are level: {nums}."
    factor = f"{st[lose]['median'] / st[win]['median']:.2f}"
    if 2 * closer[win] > n:
        return (f"{where} {name[win]} beats {name[lose]} by a factor {factor} in the median: {nums}; it is closer "
                f"to the truth in {closer[win]} of {n} scenes.")
    return (f"{where} neither wins clearly: {name[win]} has the lower median, by a factor {factor} ({nums}), but "
            f"{name[lose]} is closer to the truth in {closer[lose]} of {n} scenes.")


def build_compare(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from .. import report as rp

    candidates = ok_results(results, "cmp-") + [r for r in ok_results(results, "t32-") if r["truth"]["exact"] is not None]
    runs, dropped = distinct_runs(candidates)
    names = {r["label"] for r in runs}
    shapes = [s for s in BUILTIN_SHAPES if s.name in names]
    noises = sorted({r["noise_mm"] for r in runs})
    counts = {noise: sum(r["noise_mm"] == noise for r in runs) for noise in noises}
    count_text = ", ".join(f"{c} at noise {nz:g} mm" for nz, c in counts.items())
    report.section("Estimator comparison against exact truth",
                   "The thesis's three-curve estimator (each curve's local fit chosen from the data) against an "
                   "osculating jet of degree 2 and of degree 4 fitted to all curve points at once (as CGAL's jet "
                   "fitting does, in the PCA frame, refitted once in the fitted normal's frame), and against "
                   "libigl's principal_curvature on the mesh itself (5 rings, on a crop). Built-in meshes (1.5 mm "
                   f"edges), exact curvature; three {COMPARE_POINTS}-point curves over "
                   f"{half_length_text(shapes) if shapes else '-'}, planes 60 deg apart. {len(runs)} distinct scenes "
                   f"({count_text}): {dropped} scene(s) with the mesh, reference, planes, spacing, noise and seed of "
                   "another (the Table 3.2 scenes repeat the comparison's at noise 0.02 mm, seed 1: the same "
                   "estimate) are counted once.")
    rows = []
    summary: dict[str, Any] = {"scenes": {f"{nz:g}": c for nz, c in counts.items()}, "duplicates_dropped": dropped}
    findings = []
    for noise in noises:
        sel = [r for r in runs if r["noise_mm"] == noise]
        for label, method in METHODS:
            errs = [e for e in (_method_err(r, method) for r in sel) if e is not None]
            if not errs:
                continue
            rel = np.array([e["rel"] for e in errs])
            st = _stats(rel)
            rows.append({"noise": noise, "method": label, "n": len(errs), "median_rel": st["median"],
                         "q25_rel": st["q25"], "q75_rel": st["q75"], "p90_rel": st["p90"], "max_rel": float(rel.max()),
                         "median_normal": float(np.median([e["normal_deg"] for e in errs]))})
            summary[f"{method}@{noise:g}"] = st["median"]
        pairs = [(_method_err(r, "estimate"), _method_err(r, "jet4")) for r in sel]
        pairs = [(a["rel"], b["rel"]) for a, b in pairs if a is not None and b is not None]
        if pairs:
            three, jet4 = np.array(pairs).T
            findings.append(conclusion(noise, three, jet4))
    report.table("compare", rows, [
        rp.Col("noise", "noise sigma (mm)", ".3g"), rp.Col("method", "estimator"), rp.Col("n", "scenes"),
        rp.Col("median_rel", "median rel. error", ".4f"), rp.Col("q25_rel", "25th pct rel. error", ".4f"),
        rp.Col("q75_rel", "75th pct rel. error", ".4f"), rp.Col("p90_rel", "90th pct rel. error", ".4f"),
        rp.Col("max_rel", "worst rel. error", ".4f"), rp.Col("median_normal", "median normal err. (deg)", ".3f"),
    ], caption="Relative error max(|dk1|, |dk2|) / max(|k1|, |k2|) (unitless) against the exact curvature, over "
               "the built-in shapes and noise realisations. libigl does not see the noise: it works on the mesh.")
    if findings:
        report.text("**Conclusion.** " + " ".join(findings))
    summary["findings"] = findings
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
