"""The stability study: extreme cases (tiny and huge curvature, near-flat, umbilic,
few points, offsets, units, degenerate planes, sensor effects), each judged by the verdict
rule of :mod:`toolkit.verdict` (accurate, flagged, overconfident, not measured) or ending in
a clear error, a silent FAILURE or a crash.

Every case is a flat dict of parameters (:func:`stability_cases`); :func:`case_toml` writes it
as a file (a report folder's ``scenes/<key>.toml``) that :func:`load_case` reads back and
``touchpatch stability --case FILE.toml [--json OUT.json]`` re-runs to the same result.
Units: mm and 1/mm (convex is negative)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .. import analytic
from ..curves import DataCurve
from ..estimate import ESTIMATORS, estimate_curvature
from ..geometry import orthonormal_basis
from ..mesh import Mesh, builtin_mesh, builtin_surface, bottle_profile
from ..patch import fit_patch
from ..execution.tasks import Task
from ..scene import read_toml, scene_toml
from ..sensing import RaycastSensor, planes_from_angles
from ..truth import exact_truth
from ..verdict import OUTCOMES, RULE, judge_estimate, judge_patch, worst
from .common import Config, error_in_domain, estimate_dict, slug, worker_threads



def stability_cases(quick: bool) -> list[dict[str, Any]]:
    """The extreme cases: each a dict of ``name``, ``group`` and the parameters of
    :func:`stability_case`."""
    cases: list[dict[str, Any]] = []
    radii = (0.1, 10.0, 10000.0) if quick else (0.1, 1.0, 10.0, 100.0, 1000.0, 10000.0)
    for r in radii:
        for where in ("outer", "inner"):
            cases.append({"name": f"torus {where}, tube radius {r:g} mm", "group": "curvature radius",
                          "surface": "torus", "scale": r / 15.0, "where": where, "noise_rel": 1e-4})
    for eps in ((1e-2, 0.0) if quick else (1e-1, 1e-2, 1e-4, 1e-7, 0.0)):
        cases.append({"name": f"near-umbilic ellipsoid, a/b - 1 = {eps:g}", "group": "near-umbilic",
                      "surface": "umbilic", "eps": eps, "noise": 1e-3})
    for k in ((1e-7, 0.0) if quick else (1e-5, 1e-7, 0.0)):
        for noise in (0.0, 1e-3):
            cases.append({"name": f"near-flat, |k| = {k:g} 1/mm, noise {noise:g} mm", "group": "near-flat",
                          "surface": "flat", "k": k, "noise": noise})
    for gap in ((10.0, 1.0, 0.0) if quick else (60.0, 10.0, 5.5, 3.0, 1.0, 0.1, 0.0)):
        cases.append({"name": f"planes -> case (b): mirror pair +-20 deg, third {gap:g} deg off", "group": "degenerate planes",
                      "surface": "saddle", "gap": gap, "noise": 1e-3})
    for frac in ((0.01, 0.1) if quick else (0.001, 0.01, 0.03, 0.1)):
        cases.append({"name": f"bottle neck, noise {100 * frac:g} % of the patch size", "group": "noise",
                      "surface": "bottle", "noise_rel": frac})
    for frac in ((0.1,) if quick else (0.03, 0.1)):
        cases.append({"name": f"bottle neck, in-plane noise {100 * frac:g} % of the patch size", "group": "noise",
                      "surface": "bottle", "noise_rel": frac, "in_plane": True})
    for fam in (("torus-inner",) if quick else ("ellipsoid", "torus-inner", "quartic")):
        cases.append({"name": f"{fam}, coordinates offset by 1e6 mm", "group": "offset 1e6 mm",
                      "surface": "random", "family": fam, "offset": 1e6, "noise": 1e-3})
    cases.append({"name": "pebble mesh offset by 1e6 mm (ray casting)", "group": "offset 1e6 mm", "surface": "mesh-offset",
                  "offset": 1e6})
    for fam in (("quartic",) if quick else ("ellipsoid", "quartic")):
        cases.append({"name": f"{fam}: same curves in m and in mm", "group": "mm vs m", "surface": "units", "family": fam,
                      "noise": 1e-3})
    for n in ((5,) if quick else (5, 7, 9)):
        cases.append({"name": f"bottle neck, {n}-point curves", "group": "few points", "surface": "bottle",
                      "noise_rel": 0.0, "points": n})
    for stray in ((0.2,) if quick else (0.05, 0.2)):
        cases.append({"name": f"bottle neck, exact contacts straying up to {stray:g} mm from their planes",
                      "group": "sensor effects", "surface": "bottle", "noise_rel": 0.0, "stray": stray})
    for name in (("torus",) if quick else ("torus", "pebble")):
        cases.append({"name": f"{name} mesh (1.5 mm edges) sampled every 0.1 mm, three points",
                      "group": "sensor effects", "surface": "mesh-facets", "mesh": name})
    for c in cases:  # keys from the content, so a resumed run never mixes up cases
        c["key"] = "st-" + slug(c["name"])
        noisy = c.get("noise", 0.0) or c.get("noise_rel", 0.0) or c["surface"] in ("random", "units")
        if c["surface"] == "mesh-facets":
            c["seeds"] = len(FACET_POINTS[c["mesh"]])
        else:
            c["seeds"] = (STABILITY_SEEDS_QUICK if quick else STABILITY_SEEDS) if noisy and c["surface"] != "mesh-offset" else 1
    return cases


#: Reference points of the mesh-facet cases (snapped down onto the mesh), one per seed.
FACET_POINTS = {"torus": ((30.0, 30.0, 60.0), (-40.0, 10.0, 60.0), (0.0, -45.0, 60.0)),
                "pebble": ((6.0, -4.0, 60.0), (-12.0, 5.0, 60.0), (0.0, 10.0, 60.0))}


#: Noise realisations per noisy stability case (the outcome is the worst of them).
STABILITY_SEEDS = 10
STABILITY_SEEDS_QUICK = 3


def _case_data(case: dict[str, Any]) -> tuple[Any, np.ndarray, list[DataCurve], list[DataCurve], float, float]:
    """Surface, point, data curves, noise-free verification curves, noise sigma, half length."""
    rng = np.random.default_rng([ord(ch) for ch in case["key"]] + [int(case.get("seed", 0))])  # deterministic
    kind = case["surface"]
    az, tilts, n_pts = (10.0, 70.0, 130.0), (4.0, -6.0, 8.0), case.get("points", 41)
    approach = None
    if kind == "torus":
        s = case["scale"]
        surf = analytic.Torus(40.0 * s, 15.0 * s)
        p = np.array([55.0 * s, 0, 0]) if case["where"] == "outer" else np.array([25.0 * s, 0, 0])
        half = min(15.0, 0.35 * 15.0 * s)
        sigma = case["noise_rel"] * half
    elif kind == "umbilic":
        surf = analytic.Ellipsoid(30.0 * (1 + case["eps"]), 30.0, 20.0)
        p, half, sigma = np.array([0, 0, 20.0]), 8.0, case["noise"]
    elif kind == "flat":
        k = case["k"]
        surf = analytic.PolynomialGraph({(2, 0): k / 2, (0, 2): -k / 4, (3, 0): k * 1e-3})
        p, half, sigma = np.zeros(3), 12.0, case["noise"]
    elif kind == "saddle":
        surf = analytic.PolynomialGraph({(2, 0): 0.015, (0, 2): -0.025})
        p, half, sigma = np.zeros(3), 10.0, case["noise"]
        approach = np.array([0, 0, -1.0])
        e1, e2 = orthonormal_basis(approach)
        off = np.degrees(np.arctan2(np.array([1.0, 0, 0]) @ e2, np.array([1.0, 0, 0]) @ e1))
        # tangent (track) direction of plane i is at azimuth az_i from e1
        az = tuple(off + a for a in (20.0, -20.0, -20.0 + case["gap"]))
        tilts = None
    elif kind == "bottle":
        surf = builtin_surface("bottle")
        p, half = np.array([bottle_profile().waist, 0, 0]), 12.0
        sigma = case["noise_rel"] * half
    elif kind in ("random", "units"):
        surf, p = analytic.random_case(rng, case["family"], offset=case.get("offset", 0.0))
        ex = analytic.exact_curvature(surf, p[None])
        half = min(15.0, 0.35 / max(abs(ex.k1[0]), abs(ex.k2[0])))
        sigma = case["noise"]
    else:
        raise ValueError(f"unknown stability surface {kind!r}")
    curves = analytic.exact_curves(surf, p, az, tilts, half, n_pts, approach=approach, prefix="data")
    if case.get("stray"):  # a probe straying smoothly from each plane, touching the surface there
        curves = [c.with_points(analytic.project_to_surface(
            surf, c.points + np.outer(case["stray"] * np.sin(np.linspace(0.0, 6.0, len(c)) + i), c.plane_normal),
            direction=c.approach)) for i, c in enumerate(curves)]
    verify = analytic.exact_curves(surf, p, np.arange(6) * 30.0 + 15.0, None, half, 41, approach=approach, prefix="verify")
    if sigma > 0:
        noisy = []
        for c in curves:
            e = rng.normal(0.0, sigma, c.points.shape)
            if case.get("in_plane"):  # a probe that stays in its plane: errors within it only
                e -= np.outer(e @ c.plane_normal, c.plane_normal)
            noisy.append(c.with_points(c.points + e))
        curves = noisy
    return surf, p, curves, verify, float(sigma), float(half)


#: Outcomes from best to worst (the verdict rule's, :data:`toolkit.verdict.OUTCOMES`).
SEVERITY = OUTCOMES


def stability_case(case: dict[str, Any]) -> dict[str, Any]:
    """Run one extreme case over ``case["seeds"]`` noise realisations.

    Parameters
    ----------
    case : dict
        One of :func:`stability_cases` (or read by :func:`load_case`).

    Returns
    -------
    dict
        The worst realisation's result: ``outcome`` (one of :data:`SEVERITY`, the worse of
        the estimate's and the patch's), ``why``, ``estimate_outcome`` and ``verdict``
        (:meth:`toolkit.verdict.Verdict.as_dict` of the estimate), ``patch_outcome`` and
        ``patch_verdict`` (None and absent where the case fits no patch), ``k1, k2, k1_std, k2_std,
        k1_true, k2_true`` (1/mm), ``rel`` (max |dk| / max |k|), with ``counts`` of every
        outcome over the realisations, ``worst_seed`` and ``n_seeds``.
    """
    runs = [_stability_once({**case, "seed": seed}) for seed in range(int(case.get("seeds", 1)))]
    w = max(range(len(runs)), key=lambda i: SEVERITY.index(runs[i]["outcome"]))
    counts = {o: sum(r["outcome"] == o for r in runs) for o in SEVERITY if any(r["outcome"] == o for r in runs)}
    return {**runs[w], "counts": counts, "worst_seed": w, "n_seeds": len(runs)}


def _stability_once(case: dict[str, Any]) -> dict[str, Any]:
    """One realisation of a stability case (see :func:`stability_case`)."""
    out: dict[str, Any] = {"case": case}
    try:
        if case["surface"] == "mesh-offset":
            return {**out, **_mesh_offset_case(case)}
        if case["surface"] == "mesh-facets":
            return {**out, **_mesh_facets_case(case)}
        surf, p, curves, verify, sigma, half = _case_data(case)
        ex = analytic.exact_curvature(surf, p[None])
        truth = {"k1": ex.k1[0], "k2": ex.k2[0], "normal": ex.normal[0], "d1": ex.d1[0]}
        if case["surface"] == "units":
            return {**out, **_units_case(curves, verify, p, truth, _estimator(case))}
        est = estimate_curvature(curves, p, estimator=_estimator(case))
        e = estimate_dict(est)
        v_est = judge_estimate(e, truth)
        patch = fit_patch(curves, est)
        vpts = np.vstack([c.points for c in verify])
        dpts = np.vstack([c.points for c in curves])
        v_patch = judge_patch(error_in_domain(patch, vpts), patch.mean_abs_error(dpts), sigma, half)
        p_out, p_why = v_patch.outcome, v_patch.why
        if not np.isfinite(patch.tagc):
            p_out, p_why = "FAILURE", "patch TAGC is not finite"
        out.update(_result(est, truth, v_est), outcome=worst([v_est.outcome, p_out]), patch_outcome=p_out,
                   patch_verdict=v_patch.as_dict(), why=f"{v_est.why}; {p_why}", noise_mm=sigma, half_length_mm=half)
    except ValueError as err:  # DegenerateSampling is one
        msg = str(err)
        out.update(outcome="clear error" if msg else "FAILURE", why=f"{type(err).__name__}: {msg}" if msg else "ValueError without a message")
    except Exception as err:  # anything else is a bug, not a clear error
        out.update(outcome="crash", why=f"{type(err).__name__}: {err}")
    return out


#: Agreement the regularised patches of the same curves in m and in mm must reach. (3.8) is
#: not convex and its minimum sits on kinks, where rounding decides signs: the two fits
#: take the same path but stop slightly apart (seen over 80 fits: objectives 2e-7 apart,
#: verification errors 9e-5).
UNITS_OBJECTIVE_RTOL, UNITS_PATCH_RTOL = 1e-5, 1e-3


def _units_case(curves: list[DataCurve], verify: list[DataCurve], p: np.ndarray, truth: dict,
                estimator: str) -> dict[str, Any]:
    """The same curves in mm and in m (scaled by 1e-3): curvatures must scale by 1e3 (to
    1e-6), the patch objectives by 1e-6 and the patch errors by 1e-3 (lambda scaled by
    1e-6, see ``fit_patch``), to :data:`UNITS_OBJECTIVE_RTOL` and :data:`UNITS_PATCH_RTOL`."""
    est_mm = estimate_curvature(curves, p, estimator=estimator)
    in_m = [c.with_points(c.points * 1e-3) for c in curves]
    est_m = estimate_curvature(in_m, p * 1e-3, estimator=estimator)
    v_mm = np.vstack([c.points for c in verify])
    pa_mm = fit_patch(curves, est_mm, tagc_weight=0.3)
    pa_m = fit_patch(in_m, est_m, tagc_weight=0.3e-6)
    e_mm, e_m = pa_mm.mean_abs_error(v_mm), pa_m.mean_abs_error(v_mm * 1e-3) * 1e3
    dk = max(abs(est_m.k1 * 1e-3 - est_mm.k1), abs(est_m.k2 * 1e-3 - est_mm.k2)) / max(abs(est_mm.k1), abs(est_mm.k2))
    de = abs(e_m - e_mm) / max(e_mm, 1e-12)
    dobj = abs(pa_m.objective * 1e6 - pa_mm.objective) / max(pa_mm.objective, 1e-300)
    v = judge_estimate(estimate_dict(est_mm), truth)
    patch_ok = de < UNITS_PATCH_RTOL and dobj < UNITS_OBJECTIVE_RTOL
    return {**_result(est_mm, truth, v), "outcome": v.outcome if dk < 1e-6 and patch_ok else "FAILURE",
            "patch_outcome": "accurate" if patch_ok else "FAILURE",
            "why": f"m vs mm: curvature differs by {dk:.2g} (relative), patch objective by {dobj:.2g}, "
                   f"patch error by {de:.2g}; mm estimate: {v.why}"}


def _traced(mesh: Mesh, guess: np.ndarray, half: float, spacing: float, estimator: str):
    """Estimate and exact truth at ``guess`` snapped down onto ``mesh``, from ideal ray-cast
    curves in the planes (0, 60, 120) deg tilted (0, 10, -10) deg."""
    sensor = RaycastSensor(mesh, None, nthreads=worker_threads())
    a = np.array([0, 0, -1.0])
    p = sensor.snap_to_surface(guess, a)
    est = estimate_curvature(sensor.trace(p, planes_from_angles(a, (0, 60, 120), (0, 10, -10)), half, spacing), p,
                             estimator=estimator)
    return est, exact_truth(mesh.surface, p)


def _result(est, truth: dict[str, Any], v) -> dict[str, Any]:
    """The estimate's part of a case result: its verdict ``v`` against ``truth``, the curvatures."""
    return {"outcome": v.outcome, "estimate_outcome": v.outcome, "verdict": v.as_dict(), "why": v.why,
            "k1": est.k1, "k2": est.k2, "k1_true": truth["k1"], "k2_true": truth["k2"], "k1_std": est.k1_std,
            "k2_std": est.k2_std, "umbilic": est.umbilic,
            "rel": max(abs(est.k1 - truth["k1"]), abs(est.k2 - truth["k2"])) / max(abs(truth["k1"]), abs(truth["k2"]), 1e-300)}


def _mesh_outcome(est, truth) -> dict[str, Any]:
    """The result of a ray-cast case: ``est`` judged against ``truth`` (no patch)."""
    t = {"k1": truth.k1, "k2": truth.k2, "normal": truth.normal, "d1": truth.d1}
    return {**_result(est, t, judge_estimate(estimate_dict(est), t)), "patch_outcome": None}


def _mesh_offset_case(case: dict[str, Any]) -> dict[str, Any]:
    """Ray-cast sensing on the built-in pebble moved 1e6 mm away: the same answer as at home."""
    base = builtin_mesh("pebble", 1.5)
    off = np.array([1.0, -0.6, 0.8]) * case["offset"] / np.sqrt(2.0)
    moved = Mesh(base.vertices + off, base.faces, name="pebble+offset",
                 surface=analytic.Posed(base.surface, np.eye(3), off))
    guess = np.array([6.0, -4.0, 20.0])
    e0, _ = _traced(base, guess, 10.0, 0.5, _estimator(case))
    e1, t1 = _traced(moved, guess + off, 10.0, 0.5, _estimator(case))
    out = _mesh_outcome(e1, t1)
    same = abs(e1.k1 - e0.k1) + abs(e1.k2 - e0.k2)
    if same > 1e-3 * max(abs(e0.k1), abs(e0.k2)):
        out.update(outcome="FAILURE", estimate_outcome="FAILURE",
                   why=f"offset changes the estimate by {same:.3g} 1/mm; {out['why']}")
    out["why"] += f"; offset vs home differ by {same:.2g} 1/mm"
    return out


def _mesh_facets_case(case: dict[str, Any]) -> dict[str, Any]:
    """Ray-cast curves sampled ten times finer than the mesh's edges, against the exact
    surface: locally every sample lies on a flat facet."""
    mesh = builtin_mesh(case["mesh"], 1.5)
    guess = np.array(FACET_POINTS[case["mesh"]][int(case.get("seed", 0))])
    return _mesh_outcome(*_traced(mesh, guess, 8.0, 0.1, _estimator(case)))


#: Parameters of a stability case per surface (besides ``name``, ``group``, ``key``, ``seeds``),
#: and the optional ones.
CASE_KEYS: dict[str, tuple[str, ...]] = {
    "torus": ("scale", "where", "noise_rel"), "umbilic": ("eps", "noise"), "flat": ("k", "noise"),
    "saddle": ("gap", "noise"), "bottle": ("noise_rel",), "random": ("family", "offset", "noise"),
    "mesh-offset": ("offset",), "units": ("family", "noise"), "mesh-facets": ("mesh",),
}
CASE_OPTIONAL = ("points", "stray", "in_plane", "estimator")


def _estimator(case: dict[str, Any]) -> str:
    """The case's estimator (optional key ``estimator``; the default estimator if absent)."""
    return case.get("estimator", ESTIMATORS[0])


def case_toml(case: dict[str, Any]) -> str:
    """One stability case as a TOML document: a header saying how to re-run it, and a
    ``[stability_case]`` table of its parameters (floats written to read back bit for bit)."""
    header = (f"Stability case: {case['name']} ({case['group']}).\n"
              f"Re-run it alone (from the folder holding this file): touchpatch stability --case {case['key']}.toml "
              "[--json OUT.json]\n"
              "(the worst of its seeds' outcomes, with why, as in the stability report).")
    return scene_toml({"stability_case": case}, header)


def load_case(path: str | Path) -> dict[str, Any]:
    """The stability case in the TOML file ``path`` (as written by :func:`case_toml`).

    Raises
    ------
    ValueError
        The file is missing or not TOML, lacks ``[stability_case]``, or a key is missing,
        unknown or of the wrong type; the message names the file and the key.
    """
    p = Path(path)
    raw = read_toml(p, "stability case file", ValueError)
    case = raw.get("stability_case")
    if not isinstance(case, dict):
        raise ValueError(f"{p}: no [stability_case] table (found {sorted(raw) or 'nothing'})")
    for k in ("name", "group", "key", "surface"):
        if k not in case:
            raise ValueError(f"{p}: missing stability_case.{k}")
        if not isinstance(case[k], str):
            raise ValueError(f"{p}: stability_case.{k} must be a string, got {case[k]!r}")
    if case["surface"] not in CASE_KEYS:
        raise ValueError(f"{p}: stability_case.surface = {case['surface']!r}, expected one of {sorted(CASE_KEYS)}")
    if case["key"] != "st-" + slug(case["name"]):
        raise ValueError(f"{p}: stability_case.key = {case['key']!r} does not match its name (expected "
                         f"{'st-' + slug(case['name'])!r})")
    need = ("seeds",) + CASE_KEYS[case["surface"]]
    for k in need:
        if k not in case:
            raise ValueError(f"{p}: missing stability_case.{k} (surface {case['surface']!r} needs {', '.join(need)})")
    known = {"name", "group", "key", "surface", *need, *CASE_OPTIONAL}
    unknown = sorted(set(case) - known)
    if unknown:
        raise ValueError(f"{p}: unknown key stability_case.{unknown[0]} = {case[unknown[0]]!r}; expected one of "
                         f"{sorted(known)} (surface {case['surface']!r})")
    for k, v in case.items():
        if k not in ("name", "group", "key", "surface", "where", "family", "mesh", "in_plane", "estimator") and (
                isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)):
            raise ValueError(f"{p}: stability_case.{k} must be a finite number, got {v!r}")
    if case.get("estimator", ESTIMATORS[0]) not in ESTIMATORS:
        raise ValueError(f"{p}: stability_case.estimator = {case['estimator']!r}, expected one of {list(ESTIMATORS)}")
    if not isinstance(case["seeds"], int) or case["seeds"] < 1:
        raise ValueError(f"{p}: stability_case.seeds must be an integer >= 1, got {case['seeds']!r}")
    if "points" in case and (not isinstance(case["points"], int) or case["points"] < 1):
        raise ValueError(f"{p}: stability_case.points must be an integer >= 1 (points per curve), got {case['points']!r}")
    for k in NONNEGATIVE_KEYS:
        if k in case and case[k] < 0:
            raise ValueError(f"{p}: stability_case.{k} must be >= 0, got {case[k]!r}")
    return case


#: Case keys that are sizes of an effect (noise, a stray), never negative.
NONNEGATIVE_KEYS = ("noise", "noise_rel", "stray")


def case_summary(result: dict[str, Any]) -> str:
    """A few readable lines of a :func:`stability_case` result: outcome, why and numbers."""
    c = result["case"]
    lines = [f"case {c['name']} ({c['group']}): {result['outcome']}"
             + (f" (worst of {result['n_seeds']} seeds: seed {result['worst_seed']}; "
                + ", ".join(f"{k} {v}" for k, v in result["counts"].items()) + ")" if result.get("n_seeds", 1) > 1 else ""),
             f"why: {result['why']}"]
    if result.get("k1") is not None:
        lines.append(f"{'':10s} {'k1 (1/mm)':>12s} {'k2 (1/mm)':>12s}")
        lines.append(f"{'estimate':10s} {result['k1']:12.6g} {result['k2']:12.6g}")
        lines.append(f"{'  its std':10s} {result['k1_std']:12.3g} {result['k2_std']:12.3g}")
        lines.append(f"{'true':10s} {result['k1_true']:12.6g} {result['k2_true']:12.6g}")
    return "\n".join(lines)


def stability_tasks(cfg: Config) -> list[Task]:
    """One task per case of :func:`stability_cases` (params ``{"case": case}``)."""
    return [Task(c["key"], "toolkit.studies.stability:stability_case", {"case": c}) for c in stability_cases(cfg.quick)]


def stability_findings(rows: list[dict[str, Any]], counts: dict[str, int]) -> list[str]:
    """The study's findings in words (for the report's summary): the counts under the verdict
    rule, the silently wrong and the overconfident cases by name."""
    out = [f"Of {len(rows)} extreme cases, judged on each of k1, k2, the normal and d1 against both the tolerance "
           f"and {RULE.sigmas:g} times the reported uncertainty: "
           + ", ".join(f"{v} {k}" for k, v in counts.items() if v) + "."]
    silent = [r for r in rows if r["outcome"] in ("FAILURE", "crash")]
    if silent:
        out.append(f"{len(silent)} case(s) are silently wrong or crashed: "
                   + " / ".join(f"{r['case']}: {r['why']}" for r in silent) + ".")
    else:
        out.append("No silent failure: every answer outside its tolerance was flagged by its own uncertainty or "
                   "refused with a clear error.")
    over = [r["case"] for r in rows if r["outcome"] == "overconfident"]
    if over:
        out.append(f"{len(over)} case(s) are within tolerance but report an uncertainty too small for their error "
                   f"(overconfident): {'; '.join(over)}.")
    else:
        out.append(f"None overconfident: no answer within its tolerances had an error beyond {RULE.sigmas:g} times the "
                   "uncertainty it reported.")
    return out


def build_stability(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from .. import report as rp

    rows = []
    for c in stability_cases(cfg.quick):
        r = results.get(c["key"])
        if r is None:
            continue
        rows.append({"group": c["group"], "case": c["name"], "outcome": r["outcome"],
                     "seeds": ", ".join(f"{k} {v}" for k, v in r.get("counts", {}).items()),
                     "estimate": r.get("estimate_outcome") or "", "patch": r.get("patch_outcome") or "",
                     "k1": r.get("k1"), "k2": r.get("k2"), "k1_true": r.get("k1_true"), "k2_true": r.get("k2_true"),
                     "k1_std": r.get("k1_std"), "k2_std": r.get("k2_std"), "why": r["why"], "file": f"scenes/{c['key']}.toml"})
    counts = {o: sum(r["outcome"] == o for r in rows) for o in OUTCOMES}
    silent = counts["FAILURE"] + counts["crash"]
    report.section("Stability at the extremes",
                   "Exact plane sections of analytic surfaces (41 points, planes about 60 deg apart and tilted 4/-6/8 "
                   "deg unless the case says otherwise, seeded noise as stated, several realisations per noisy "
                   "case and the worst one reported), estimated with the default joint fit (a case may name another "
                   "estimator) and "
                   "fitted with the default regularised patch. " + RULE.describe() + " A case's outcome is the worse of "
                   "its estimate's and its patch's; **clear error** is a ValueError whose message says what is wrong, "
                   "**crash** any other exception. Each case re-runs alone from its file: touchpatch stability --case "
                   "scenes/<key>.toml.")
    report.text("Outcome counts: " + ", ".join(f"{k} {v}" for k, v in counts.items()) + "."
                + (f" **{silent} case(s) are silently wrong or crashed.**" if silent else " No silent failure."))
    report.table("stability", rows, [
        rp.Col("group", "group"), rp.Col("case", "case"), rp.Col("outcome", "worst outcome"),
        rp.Col("seeds", "outcomes over the noise realisations"), rp.Col("estimate", "estimate"),
        rp.Col("patch", "patch"), rp.Col("k1", "k1 (1/mm)", ".4g"), rp.Col("k1_true", "true k1 (1/mm)", ".4g"),
        rp.Col("k1_std", "k1 std (1/mm)", ".2g"), rp.Col("k2", "k2 (1/mm)", ".4g"), rp.Col("k2_true", "true k2 (1/mm)", ".4g"),
        rp.Col("k2_std", "k2 std (1/mm)", ".2g"), rp.Col("why", "why"), rp.Col("file", "re-run file"),
    ], caption="Curvatures of the worst realisation; 'why' explains that realisation's outcome. Noisy cases "
               f"run {STABILITY_SEEDS_QUICK if cfg.quick else STABILITY_SEEDS} noise realisations each.")
    scale_rows = [dict(r, radius=float(c["scale"]) * 15.0) for c, r in zip(stability_cases(cfg.quick), rows)
                  if c["group"] == "curvature radius" and r.get("k1") is not None]
    if scale_rows:
        report.figure("stability_scale", rp.fig_stability_scale(scale_rows, RULE.k_rtol),
                      "Each principal curvature's error relative to its own true value against the tube radius "
                      "(0.1 mm to 10 m) at the outer and inner "
                      "points of a torus, curves over +-min(15 mm, 0.35 r), noise 1e-4 of the half-length.")
    return {"counts": counts, "findings": stability_findings(rows, counts)}
