"""The estimator comparison: the default joint fit against the thesis's per-curve estimate,
osculating jets over all points and libigl, with an oracle and the Cramér-Rao floor, at
several noise levels."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..execution.tasks import Task
from .common import BUILTIN_SHAPES, Config, Shape, ok_results, report_failures, scene_for, slug, study_task


COMPARE_NOISE = (0.0, 0.01, 0.02, 0.05)
#: Points per data curve (odd: the reference point is one of them).
COMPARE_POINTS = 41
#: Medians within this fraction of each other are called level, not a win.
LEVEL = 0.10
#: What each comparison scene measures besides its estimate: the other estimator and the
#: Cramér-Rao floor on the same data curves, the jets and libigl.
COMPARE_OPTIONS = {"validation": False, "truth_curves": False, "alternative": True, "bound": True}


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
                tasks.append(study_task(f"cmp-{slug(shape.name)}-n{noise:g}-s{seed}", scene, COMPARE_OPTIONS,
                                        shape.name))
    return tasks


#: The rows: label and where a result keeps that estimator's answer (the scene's own estimate
#: is the default joint fit; "alternative" the per-curve estimate on the same data curves).
METHODS = (("joint fit (default)", "estimate"), ("per-curve (thesis)", "alternative"),
           ("jet degree 2, all points", "jet2"), ("jet degree 4, all points", "jet4"),
           ("libigl on the mesh", "libigl"))
#: The estimators from the same data curves, of which the oracle takes the best per scene.
DATA_METHODS = ("estimate", "alternative", "jet2", "jet4")
ORACLE = "oracle (best of the four above per scene, knowing the truth)"


def _method_err(r: dict, method: str, against: str = "vs_exact") -> dict | None:
    if method == "estimate":
        return r["errors"][against]
    if method == "alternative":
        return r["alternative"].get(against)
    if method == "libigl":
        return r["errors"].get("libigl_vs_exact") if against == "vs_exact" else None
    return r["jets"][method][against]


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


def conclusion(noise: float, default: np.ndarray, other: np.ndarray, other_name: str) -> str:
    """One sentence: which of the default estimator and ``other_name`` is more accurate at
    ``noise`` (mm), from their relative errors over the same scenes (paired, shape (n,)).

    One beats the other when its median is lower by more than :data:`LEVEL` and it is closer
    to the truth in more than half of the scenes; medians within :data:`LEVEL` are level;
    otherwise neither wins clearly (the lower median comes from a few shapes).
    """
    default, other = np.asarray(default, float), np.asarray(other, float)
    if default.shape != other.shape or default.ndim != 1 or not len(default):
        raise ValueError(f"conclusion needs paired errors of shape (n,), got {default.shape} and {other.shape}")
    n = len(default)
    st = {"default": _stats(default), "other": _stats(other)}
    name = {"default": "the default joint fit", "other": other_name}
    closer = {"other": int(np.sum(other < default)), "default": int(np.sum(default < other))}
    win, lose = ("other", "default") if st["other"]["median"] < st["default"]["median"] else ("default", "other")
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


def _ratio_floor(sel: list[dict], method: str) -> float | None:
    """RMS error of k1 and k2 over ``sel`` as a multiple of the RMS Cramér-Rao floor."""
    pairs = [(e, r["bound"]) for r in sel if r.get("bound") and (e := _method_err(r, method)) is not None]
    if not pairs:
        return None
    err = np.mean([e["dk1"] ** 2 + e["dk2"] ** 2 for e, _ in pairs])
    floor = np.mean([b["k1_std"] ** 2 + b["k2_std"] ** 2 for _, b in pairs])
    return float(np.sqrt(err / floor))


def build_compare(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from .. import report as rp

    runs = ok_results(results, "cmp-")
    names = {r["label"] for r in runs}
    shapes = [s for s in BUILTIN_SHAPES if s.name in names]
    noises = sorted({r["noise_mm"] for r in runs})
    counts = {noise: sum(r["noise_mm"] == noise for r in runs) for noise in noises}
    count_text = ", ".join(f"{c} at noise {nz:g} mm" for nz, c in counts.items())
    report.section("Estimator comparison against exact truth",
                   "The toolkit's default estimator, the joint fit of all curve points (toolkit/joint.py), against "
                   "the thesis's per-curve estimate on the same data curves (each curve's local fit chosen from the "
                   "data, then Meusnier and Euler), an osculating jet of degree 2 and of degree 4 fitted to all "
                   "curve points at once (as CGAL's jet fitting does, in the PCA frame, refitted once in the fitted "
                   "normal's frame), and libigl's principal_curvature on the mesh itself (5 rings, on a crop). "
                   "Built-in meshes (1.5 mm edges), exact curvature; three "
                   f"{COMPARE_POINTS}-point curves over {half_length_text(shapes) if shapes else '-'}, planes 60 "
                   f"deg apart. {len(runs)} scenes ({count_text}). The oracle takes, in each scene, whichever of the "
                   "four estimators from the data curves is closest to the truth: no estimator can know which, so "
                   "it is a bound, not a method. The last column is each estimator's root mean squared error of k1 "
                   "and k2 as a multiple of the Cramér-Rao floor (toolkit/bounds.py): the least error an unbiased "
                   "estimate from these contacts can have under the noise, with the surface a polynomial of the "
                   "degree the truth needs over them (the facets of the mesh add error the floor does not count; a "
                   "biased estimate, as a low-degree fit is, can fall below it).")
    rows = []
    summary: dict[str, Any] = {"scenes": {f"{nz:g}": c for nz, c in counts.items()}}
    findings = []
    labels = dict((m, label) for label, m in METHODS)
    for noise in noises:
        sel = [r for r in runs if r["noise_mm"] == noise]
        for label, method in (*METHODS, (ORACLE, "oracle")):
            if method == "oracle":
                errs = [min((e for m in DATA_METHODS if (e := _method_err(r, m)) is not None), key=lambda e: e["rel"])
                        for r in sel]
            else:
                errs = [e for e in (_method_err(r, method) for r in sel) if e is not None]
            if not errs:
                continue
            rel = np.array([e["rel"] for e in errs])
            st = _stats(rel)
            rows.append({"noise": noise, "method": label, "n": len(errs), "median_rel": st["median"],
                         "q25_rel": st["q25"], "q75_rel": st["q75"], "p90_rel": st["p90"], "max_rel": float(rel.max()),
                         "median_normal": float(np.median([e["normal_deg"] for e in errs])),
                         "ratio_floor": None if method in ("libigl", "oracle") else _ratio_floor(sel, method)})
            summary[f"{method}@{noise:g}"] = st["median"]
        others = [m for m in DATA_METHODS if m != "estimate"]
        paired = {m: [(a["rel"], b["rel"]) for r in sel
                      if (a := _method_err(r, "estimate")) is not None and (b := _method_err(r, m)) is not None]
                  for m in others}
        medians = {m: np.median([b for _, b in v]) for m, v in paired.items() if v}
        if medians:
            best = min(medians, key=medians.get)  # the strongest other estimator at this noise
            default, other = np.array(paired[best]).T
            findings.append(conclusion(noise, default, other, f"the {labels[best]}"))
    report.table("compare", rows, [
        rp.Col("noise", "noise sigma (mm)", ".3g"), rp.Col("method", "estimator"), rp.Col("n", "scenes"),
        rp.Col("median_rel", "median rel. error", ".4f"), rp.Col("q25_rel", "25th pct rel. error", ".4f"),
        rp.Col("q75_rel", "75th pct rel. error", ".4f"), rp.Col("p90_rel", "90th pct rel. error", ".4f"),
        rp.Col("max_rel", "worst rel. error", ".4f"), rp.Col("median_normal", "median normal err. (deg)", ".3f"),
        rp.Col("ratio_floor", "RMS error / Cramér-Rao floor", ".2f"),
    ], caption="Relative error max(|dk1|, |dk2|) / max(|k1|, |k2|) (unitless) against the exact curvature, over "
               "the built-in shapes and noise realisations. libigl does not see the noise: it works on the mesh. "
               "The floor needs noise: none at 0 mm.")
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
