"""Why our plain patch folds less than the thesis's (issue 14), and the condition that
reproduces a fold of the thesis's size.

Table 3.1's plain least-squares patch (3.4) on the built-in bottle neck folds little (TAGC
about 1, verification error about 0.3 mm) where the thesis's folded to TAGC 16.3 and 13.0 mm.
This study changes one factor of Table 3.1's setting at a time (:data:`FACTORS`: the noise
level, the noise's direction, the curve layout, the Darboux frame, the curvature estimates,
the TAGC grid) and then varies the one that matters (:data:`FOLD_SWEEP`).

Most rows are plain scenes (:func:`fold_scene_task`: ``scenes/<key>.toml`` re-runs them with
``touchpatch run``, whose ``patches`` block reports the same TAGC, errors, rank and
condition); a planar tracker's noise, which lies in the sampling plane, is the scene key
``sensor.noise_off_plane_mm = 0``. The others put errors into the estimate's frame or
curvatures, which no scene can say (:data:`FOLD_OPTIONS`); they run
:func:`fold_options_task` on a base scene and write no scene file.
``python -m toolkit.studies.fold REPORT KEY`` re-runs any row from its stored result (in the
report's result store ``REPORT/results/results.sqlite``), as does ``python -m
toolkit.studies.fold FILE.json`` from a result saved as JSON (such as ``python -m
toolkit.execution.store REPORT/results KEY > FILE.json`` prints).
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..estimate import CurvatureEstimate
from ..geometry import rotation_about
from ..patch import fit_patch
from ..execution.tasks import DB_NAME, Task, load_results
from ..scene import SceneRun, frame_geometry, patch_options, patch_summary, run_pipeline, sensor_effects, validate_scene
from ..sensing import RaycastSensor, SensingError
from .common import (
    BOTTLE, THESIS_ESTIMATOR, Config, _mesh, curvature_errors, estimate_dict, ok_results, report_failures,
    scene_for, worker_threads,
)
from .tables import T31, THESIS_TABLE_31

#: Options of :func:`fold_options_task` (all default 0: Table 3.1's pipeline unchanged):
#: ``normal_error_deg``, the
#: estimate's frame tilted by this angle about its d2 (the normal leans toward d1);
#: ``d1_error_deg``, d1 and d2 turned about the normal; ``k_error``, k1 and k2 both
#: multiplied by ``1 + k_error``. The frame and curvature errors act on the patch fits only.
FOLD_OPTIONS = ("normal_error_deg", "d1_error_deg", "k_error")


def _in_plane(sigma_mm: float, off_plane_mm: float = 0.0, **overrides: Any) -> dict[str, Any]:
    """Scene overrides for position noise ``sigma_mm`` per axis within the sampling planes and
    ``off_plane_mm`` along their normals (a planar tracker's error)."""
    return {"noise_mm": sigma_mm, "sensor": {"noise_off_plane_mm": off_plane_mm}, **overrides}

#: One factor of Table 3.1's setting changed at a time: ``(key, factor, label, scene
#: overrides of scene_for, options of fold_options_task)``.
FACTORS: tuple[tuple[str, str, str, dict[str, Any], dict[str, float]], ...] = (
    ("t31", "none", "Table 3.1 as run (isotropic noise 0.05 mm)", {}, {}),
    ("iso0", "noise level", "no noise", {"noise_mm": 0.0}, {}),
    ("iso0.1", "noise level", "isotropic noise 0.1 mm", {"noise_mm": 0.1}, {}),
    ("iso0.2", "noise level", "isotropic noise 0.2 mm", {"noise_mm": 0.2}, {}),
    ("plane0.05", "noise direction", "noise 0.05 mm in the sampling planes", _in_plane(0.05), {}),
    ("tilt0", "curve layout", "planes not tilted (0/0/0 deg)", {"tilts": (0.0, 0.0, 0.0)}, {}),
    ("half6", "curve layout", "curves +-6 mm (19 points)", {"half_length_mm": 6.0}, {}),
    ("pts9", "curve layout", "9 points per curve", {"points_per_curve": 9}, {}),
    ("az10-40-70", "curve layout", "planes at 10/40/70 deg", {"azimuths": (10.0, 40.0, 70.0)}, {}),
    ("normal2", "frame error", "normal 2 deg off", {}, {"normal_error_deg": 2.0}),
    ("d1-10", "frame error", "d1 turned 10 deg", {}, {"d1_error_deg": 10.0}),
    ("k+10", "curvature estimates", "k1, k2 10 % too large", {}, {"k_error": 0.1}),
    ("grid6000", "TAGC grid", "TAGC grid of 6000 points (1500)", {"grid_points": 6000}, {}),
)

#: The noise's direction and the plane tilts, the factors behind the thesis's fold.
FOLD_SWEEP: tuple[tuple[str, str, str, dict[str, Any], dict[str, float]], ...] = (
    ("plane0.1", "in-plane noise level", "noise 0.1 mm in the planes", _in_plane(0.1), {}),
    *[(f"plane0.05-off{s:g}", "off-plane share", f"in-plane 0.05 mm, off-plane {0.05 * s:.4g} mm",
       _in_plane(0.05, 0.05 * s), {}) for s in (0.1, 0.2, 0.5, 1.0)],
    *[(f"plane0.05-tilt{s:g}", "plane tilts", f"in-plane 0.05 mm, tilts x{s:g} ({', '.join(f'{s * t:g}' for t in T31['tilts'])} deg)",
       _in_plane(0.05, tilts=tuple(s * t for t in T31["tilts"])), {}) for s in (0.5, 2.0)],
)
#: The row that reproduces the thesis's fold, and the one whose first seed the figure shows.
FOLD_ROW = "plane0.05"


def _scene(overrides: dict[str, Any], seed: int) -> dict[str, Any]:
    """Table 3.1's bottle scene (:data:`~toolkit.studies.tables.T31`) with ``overrides``."""
    kw = {"azimuths": T31["azimuths"], "tilts": T31["tilts"], "half_length_mm": BOTTLE.half_length_mm,
          "points_per_curve": T31["points"], "verify_curves": T31["verify"], "noise_mm": T31["noise_mm"],
          "resolution_mm": 1.0, "estimator": THESIS_ESTIMATOR}
    grid = overrides.get("grid_points")
    kw.update({k: v for k, v in overrides.items() if k != "grid_points"})
    scene = scene_for(BOTTLE, None, seed=seed, **kw)
    if grid is not None:
        scene["patch"]["grid_points"] = int(grid)
    return scene


def fold_tasks(cfg: Config) -> list[Task]:
    """Every row of :data:`FACTORS` and :data:`FOLD_SWEEP` over ``cfg``'s seeds (2 quick, 5)."""
    seeds = range(1, (2 if cfg.quick else 5) + 1)
    tasks = []
    for key, _, label, overrides, options in FACTORS + FOLD_SWEEP:
        for seed in seeds:
            scene = _scene(overrides, seed)
            geometry = key == FOLD_ROW and seed == 1
            if options:
                params = {"base_scene": scene, "options": dict(options), "label": label, "geometry": geometry}
                tasks.append(Task(f"fold-{key}-s{seed}", "toolkit.studies.fold:fold_options_task", params))
            else:
                params = {"scene": scene, "label": label, "geometry": geometry}
                tasks.append(Task(f"fold-{key}-s{seed}", "toolkit.studies.fold:fold_scene_task", params))
    return tasks


# ----------------------------------------------------------------------------- the tasks


def perturbed_estimate(est: CurvatureEstimate, normal_error_deg: float = 0.0, d1_error_deg: float = 0.0,
                       k_error: float = 0.0) -> CurvatureEstimate:
    """``est`` with its frame and curvatures off by the given amounts.

    Parameters
    ----------
    est : CurvatureEstimate
    normal_error_deg : float
        Tilt of the whole frame about ``d2``, deg (the normal leans toward ``d1``).
    d1_error_deg : float
        Turn of ``d1``, ``d2`` about the (tilted) normal, deg.
    k_error : float
        Relative error: ``k1`` and ``k2`` (1/mm) both multiplied by ``1 + k_error``.

    Returns
    -------
    CurvatureEstimate
        Orthonormal, right-handed frame at the same reference point.
    """
    tilt = rotation_about(est.d2, np.radians(normal_error_deg))
    d1, normal = tilt @ est.d1, tilt @ est.normal
    turn = rotation_about(normal, np.radians(d1_error_deg))
    d1 = turn @ d1
    return replace(est, d1=d1, d2=np.cross(normal, d1), normal=normal, k1=est.k1 * (1.0 + k_error),
                   k2=est.k2 * (1.0 + k_error))


def fold_scene_task(scene: dict[str, Any], label: str = "", geometry: bool = False) -> dict[str, Any]:
    """One scene of the study (``touchpatch run`` re-runs it): see :func:`fold_run`."""
    return _task(lambda: fold_run(scene, {}, geometry), label, {"scene": scene})


def fold_options_task(base_scene: dict[str, Any], options: dict[str, float], label: str = "",
                      geometry: bool = False) -> dict[str, Any]:
    """A scene run with :data:`FOLD_OPTIONS` (no scene file can say them): see :func:`fold_run`."""
    return _task(lambda: fold_run(base_scene, options, geometry), label, {"base_scene": base_scene, "options": options})


def _task(run, label: str, record: dict[str, Any]) -> dict[str, Any]:
    try:
        out = {**run(), "status": "ok"}
    except (ValueError, SensingError) as err:  # a fit that ran away, a bad option, a curve too short
        out = {"status": "error", "error_type": type(err).__name__, "error": str(err)}
    return {**out, **record, "label": label}


def fold_run(scene: dict[str, Any], options: dict[str, float], geometry: bool = False) -> dict[str, Any]:
    """Run ``scene`` (the :mod:`toolkit.scene` schema) with :data:`FOLD_OPTIONS` ``options``.

    Returns
    -------
    dict
        ``estimate`` (of the frame the patches were fitted in), ``errors.vs_exact``
        (:func:`~toolkit.studies.common.curvature_errors`), ``patches.{plain, regularised}``
        (:func:`toolkit.scene.patch_summary`: ``tagc``, ``err_data``, ``err_verify`` in mm,
        ``rank`` and ``condition`` of the least-squares system, ...), and
        with ``geometry`` the curves and patches in that frame (for the figure).

    Raises
    ------
    ValueError
        An unknown option; a regularised fit that ran away.
    SensingError
        A data curve too short.
    """
    unknown = sorted(set(options) - set(FOLD_OPTIONS))
    if unknown:
        raise ValueError(f"unknown fold options {unknown}; expected some of {list(FOLD_OPTIONS)}")
    opt = {k: float(options.get(k, 0.0)) for k in FOLD_OPTIONS}
    sc = validate_scene(scene, "<fold scene>")
    m, sen = sc["mesh"], sc["sensor"]
    mesh = _mesh(m["path"], str(m["units"]), float(m["resolution_mm"]), float(m["noise_mm"]), int(m["noise_seed"]))
    sensor = RaycastSensor(mesh, sensor_effects(sc), standoff_mm=sen["standoff_mm"], min_points=sen["min_points"],
                           nthreads=worker_threads())
    run = run_pipeline(sc, mesh, sensor, SceneRun(), libigl=False, validation=False)
    est, plain, reg = run.estimate, run.plain, run.regularised
    if opt["normal_error_deg"] or opt["d1_error_deg"] or opt["k_error"]:
        est = perturbed_estimate(est, opt["normal_error_deg"], opt["d1_error_deg"], opt["k_error"])
        plain = fit_patch(run.data, est, **patch_options(sc, regularised=False))
        reg = fit_patch(run.data, est, **patch_options(sc))
    data = np.vstack([c.points for c in run.data])
    verify = np.vstack([c.points for c in run.verify])

    e = estimate_dict(est)
    truth = None if run.exact is None else {"k1": run.exact.k1, "k2": run.exact.k2, "normal": run.exact.normal,
                                            "d1": run.exact.d1}
    out: dict[str, Any] = {"estimate": e, "errors": {"vs_exact": curvature_errors(e, truth)},
                           "patches": {name: patch_summary(patch, data, verify)
                                       for name, patch in (("plain", plain), ("regularised", reg))}}
    if geometry:
        out["geometry"] = frame_geometry(est, run.data, run.verify, plain, reg)
    return out


# ----------------------------------------------------------------------------- the section


def _spread(values: Sequence[float], fmt: str) -> str:
    return f"{format(min(values), fmt)} to {format(max(values), fmt)}"


def _row(key: str, factor: str, label: str, runs: list[dict]) -> dict[str, Any]:
    def col(patch: str, metric: str) -> list[float]:
        return [r["patches"][patch][metric] for r in runs]

    out: dict[str, Any] = {"key": key, "factor": factor, "condition": label, "seeds": len(runs),
                           "normal_deg": float(np.median([r["errors"]["vs_exact"]["normal_deg"] for r in runs])),
                           "cond": float(np.median(col("plain", "condition")))}
    for patch, short in (("plain", "plain"), ("regularised", "reg")):
        for metric in ("tagc", "err_data", "err_verify"):
            out[f"{short}_{metric}"] = float(np.median(col(patch, metric)))
        out[f"{short}_verify_range"] = _spread(col(patch, "err_verify"), ".3g")
    out["plain_tagc_range"] = _spread(col("plain", "tagc"), ".3g")
    return out


def _columns():
    from .. import report as rp

    return [
        rp.Col("factor", "factor changed"), rp.Col("condition", "condition"), rp.Col("seeds", "seeds"),
        rp.Col("normal_deg", "normal err. (deg)", ".2f"), rp.Col("cond", "plain condition number", ".3g"),
        rp.Col("plain_tagc", "plain TAGC", ".3f"), rp.Col("plain_tagc_range", "plain TAGC, seeds"),
        rp.Col("plain_err_data", "plain err. data (mm)", ".4f"), rp.Col("plain_err_verify", "plain err. verify (mm)", ".3f"),
        rp.Col("plain_verify_range", "plain err. verify, seeds (mm)"),
        rp.Col("reg_tagc", "reg. TAGC", ".4f"), rp.Col("reg_err_data", "reg. err. data (mm)", ".4f"),
        rp.Col("reg_err_verify", "reg. err. verify (mm)", ".4f"), rp.Col("reg_verify_range", "reg. err. verify, seeds (mm)"),
    ]


def build_fold(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    """The section: the factor table, the fold sweep, the fold's figure and the findings."""
    from .. import report as rp

    th_plain, th_reg = THESIS_TABLE_31["plain"], THESIS_TABLE_31["regularised"]
    report.section(
        "Why our plain patch folds less than the thesis's",
        "Table 3.1's plain patch on the built-in bottle neck folds far less than the thesis's (thesis: TAGC "
        f"{th_plain['tagc']}, err. verify {th_plain['err_verify']} mm). Below, one factor of Table 3.1's setting "
        "is changed at a time (three 19-point curves over +-12 mm, planes at 10/70/130 deg tilted 4/-6/8 deg, "
        "nine verification curves, degree 4, lambda 0.3), then the factor that matters is varied. Medians over "
        "the noise seeds with their range; the condition number is that of the plain least-squares system (3.4); "
        "err. verify is (3.5) over the noisy verification curves, as the thesis's. The noise 'in the sampling "
        "planes' is a planar tracker's (the thesis's robot moved in the plane, Section 2.2), Gaussian per axis "
        "within the plane; the estimate is the thesis's per-curve one, as in Table 3.1; the frame and curvature "
        "errors are put into the estimate before the patch fits (k1 "
        "and k2 enter the fit as its fixed quadratic terms, a20 = k1/2 and a02 = k2/2). "
        "Rows without these options are scene files (scenes/fold-*.toml, re-run by touchpatch run); the others "
        "write none and are re-run from their stored result by python -m toolkit.studies.fold REPORT KEY.")
    rows: dict[str, dict[str, Any]] = {}
    for key, factor, label, _, _ in FACTORS + FOLD_SWEEP:
        runs = ok_results(results, f"fold-{key}-s")
        if runs:
            rows[key] = _row(key, factor, label, runs)
    factor_keys = [k for k, *_ in FACTORS if k in rows]
    sweep_keys = [k for k in ("t31", FOLD_ROW) if k in rows] + [k for k, *_ in FOLD_SWEEP if k in rows]
    report.table("fold_factors", [rows[k] for k in factor_keys], _columns(),
                 caption="One factor of Table 3.1's setting changed at a time, the others held.")
    report.table("fold_sweep", [rows[k] for k in sweep_keys], _columns(),
                 caption=f"The thesis's Table 3.1 for reference: plain TAGC {th_plain['tagc']}, err. data "
                         f"{th_plain['err_data']} mm, err. verify {th_plain['err_verify']} mm; regularised TAGC "
                         f"{th_reg['tagc']}, err. data {th_reg['err_data']} mm, err. verify {th_reg['err_verify']} mm.")
    geo_run = results.get(f"fold-{FOLD_ROW}-s1")
    if geo_run and geo_run.get("status") == "ok" and "geometry" in geo_run:
        pl, rg = geo_run["patches"]["plain"], geo_run["patches"]["regularised"]
        report.figure("fold_thesis_size", rp.fig_patches_with_curves(geo_run["geometry"], "bottle neck, in-plane noise"),
                      "Table 3.1's layout with its 0.05 mm noise in the sampling planes (seed 1): the plain patch "
                      f"(left) folds at the thesis's scale (TAGC {pl['tagc']:.2f}, err. verify {pl['err_verify']:.2f} mm; "
                      f"thesis Fig. 3.4 b: {th_plain['tagc']}, {th_plain['err_verify']} mm), the regularised patch "
                      f"(right) does not (TAGC {rg['tagc']:.3f}, err. verify {rg['err_verify']:.3f} mm).")
    findings = _findings(rows)
    for f in findings:
        report.text(f)
    report_failures(report, results, "fold-", "Fold study scenes that failed")
    out: dict[str, Any] = {"findings": findings}
    for key in ("t31", FOLD_ROW):
        if key in rows:
            r = rows[key]
            out[key] = {m: r[m] for m in ("plain_tagc", "plain_err_data", "plain_err_verify", "reg_tagc", "reg_err_verify", "cond")}
    return out


def _findings(rows: dict[str, dict[str, Any]]) -> list[str]:
    """The section's conclusions in words, each with its numbers (only those measured)."""
    th_plain, th_reg = THESIS_TABLE_31["plain"], THESIS_TABLE_31["regularised"]
    out = []
    base, fold = rows.get("t31"), rows.get(FOLD_ROW)
    single = {key for key, *_ in FACTORS}
    others = [r for k, r in rows.items() if k in single and r["factor"] not in ("none", "noise direction")]
    if base and others:
        worst = max(others, key=lambda r: r["plain_err_verify"])
        steep = max(others, key=lambda r: r["plain_tagc"])
        out.append(
            f"Why ours folds less: Table 3.1's sensor scatters every contact off its sampling plane as much as along "
            f"it (isotropic noise), and that scatter pins the quartic terms between the curves (condition "
            f"{base['cond']:.0f}): the plain patch reaches TAGC {base['plain_tagc']:.2f} and err. verify "
            f"{base['plain_err_verify']:.2f} mm. "
            + ("No other factor alone comes near the thesis's fold: the largest, "
               if worst["plain_err_verify"] < 0.2 * th_plain["err_verify"] else "The largest other factor, ")
            + f"{worst['condition']}, gives TAGC {worst['plain_tagc']:.2f} and err. verify "
            f"{worst['plain_err_verify']:.2f} mm (thesis {th_plain['tagc']}, {th_plain['err_verify']} mm)"
            + ("." if steep is worst else f"; the highest TAGC, {steep['plain_tagc']:.2f}, comes with "
               f"{steep['condition']} (err. verify {steep['plain_err_verify']:.2f} mm)."))
    if base and fold:
        out.append(
            f"What reproduces the thesis's fold: the same 0.05 mm noise lying in the sampling planes, as a planar "
            f"tracker's does, in Table 3.1's layout: the plain patch folds to TAGC {fold['plain_tagc']:.2f} and "
            f"err. verify {fold['plain_err_verify']:.2f} mm ({fold['plain_verify_range']} mm over "
            f"{fold['seeds']} seeds; thesis {th_plain['tagc']}, {th_plain['err_verify']} mm) while fitting the "
            f"data better (err. data {fold['plain_err_data']:.4f} against {base['plain_err_data']:.4f} mm; "
            f"condition {fold['cond']:.0f}).")
    level, share, half, double = (rows.get(k) for k in ("plane0.1", "plane0.05-off0.2", "plane0.05-tilt0.5", "plane0.05-tilt2"))
    if fold and level and share and half and double:
        quiet = rows.get("iso0")
        lead = "The fold's size" if quiet is None else (
            f"The fold is fitted noise (without noise the plain patch's err. verify is {quiet['plain_err_verify']:.3f} "
            "mm), but its size")
        out.append(
            f"{lead} is set by the noise's direction and the plane tilts, not by the noise level: in-plane "
            f"noise of 0.1 mm folds as far (err. verify {level['plain_err_verify']:.2f} mm, err. data "
            f"{level['plain_err_data']:.4f} mm; thesis {th_plain['err_data']} mm), an off-plane part of a "
            f"fifth of the noise cuts it to {share['plain_err_verify']:.2f} mm, and halving or doubling the tilts "
            f"gives {half['plain_err_verify']:.1f} and {double['plain_err_verify']:.1f} mm. In-plane noise moves "
            "a contact across its curve's projection by its height error times the plane's tilt, so a patch steep "
            "across the curves fits the noise and folds between them.")
    folded = [r for r in rows.values() if r["plain_err_verify"] > 2.0]
    if fold and len(folded) >= 3:
        v, t = [r["plain_err_verify"] for r in folded], [r["plain_tagc"] for r in folded]
        out.append(
            f"TAGC gauges a fold's size poorly once it folds: over the {len(folded)} rows whose plain err. verify "
            f"exceeds 2 mm it ranges from {min(v):.1f} to {max(v):.1f} mm while the plain TAGC stays within "
            f"{min(t):.1f} to {max(t):.1f}, so our TAGC of {fold['plain_tagc']:.1f} against the thesis's "
            f"{th_plain['tagc']} does not make our fold smaller in proportion: its err. verify is "
            f"{fold['plain_err_verify']:.1f} mm against {th_plain['err_verify']} mm.")
    if fold:
        out.append(
            f"The regularisation removes the fold at the thesis's scale: at the same in-plane noise the regularised "
            f"patch (lambda 0.3) has TAGC {fold['reg_tagc']:.3f} and err. verify {fold['reg_err_verify']:.3f} mm "
            f"({fold['reg_verify_range']} mm; thesis {th_reg['tagc']}, {th_reg['err_verify']} mm), "
            f"{fold['plain_err_verify'] / fold['reg_err_verify']:.0f} times below the plain patch's.")
    return out


# ----------------------------------------------------------------------------- re-run


USAGE = "usage: python -m toolkit.studies.fold REPORT KEY  (or FILE.json, a result saved as JSON)"


def stored_result(args: Sequence[str]) -> tuple[str, dict[str, Any]]:
    """The fold result that :func:`main`'s arguments name, and how to call it in messages.

    ``[REPORT, KEY]``: the result of task ``KEY`` in the report folder ``REPORT`` (its
    ``results/`` store) or in a results folder itself; ``[FILE.json]``: a result saved as JSON,
    bare or as ``python -m toolkit.execution.store`` prints it (``{"key", "versions", "row"}``).

    Raises
    ------
    ValueError
        The arguments name no readable result (the message says what is wrong).
    """
    if len(args) == 2:
        folder, key = Path(args[0]), args[1]
        if not (folder / DB_NAME).is_file() and (folder / "results").is_dir():
            folder = folder / "results"
        found = load_results(folder, [key])
        if key not in found:
            raise ValueError(f"no result {key!r} in {folder} (python -m toolkit.execution.store {folder} counts what is stored "
                             "and what was moved aside as damaged)")
        return f"{folder} {key}", found[key]
    if len(args) != 1:
        raise ValueError(USAGE)
    try:
        rec = json.loads(Path(args[0]).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{args[0]}: cannot read a JSON result ({err})") from None
    if isinstance(rec, dict) and {"key", "versions", "row"} <= set(rec) and isinstance(rec["row"], dict):
        rec = rec["row"]  # as python -m toolkit.execution.store prints it
    if not isinstance(rec, dict):
        raise ValueError(f"{args[0]}: a result is a JSON object, got a {type(rec).__name__}")
    return args[0], rec


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m toolkit.studies.fold REPORT KEY`` (or ``FILE.json``): re-run a fold task
    from its stored result (see :func:`stored_result`) and print its patches' TAGC and errors
    beside the recorded ones. Exit 2 on bad arguments, 1 when the re-run fails."""
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        where, rec = stored_result(args)
    except ValueError as err:
        print(f"error: {err}" if str(err) != USAGE else USAGE, file=sys.stderr)
        return 2
    if "base_scene" in rec:
        new = fold_options_task(rec["base_scene"], rec["options"], rec.get("label", ""))
    elif "scene" in rec:
        new = fold_scene_task(rec["scene"], rec.get("label", ""))
    else:
        print(f"{where}: not a fold study result (no scene or base_scene)", file=sys.stderr)
        return 2
    if new["status"] != "ok":
        print(f"{where}: {new['error_type']}: {new['error']}", file=sys.stderr)
        return 1
    for patch in ("plain", "regularised"):
        for m in ("tagc", "err_data", "err_verify"):
            was = rec.get("patches", {}).get(patch, {}).get(m)
            print(f"{patch:12s} {m:10s} {new['patches'][patch][m]:.6g}  (recorded {was if was is None else format(was, '.6g')})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
