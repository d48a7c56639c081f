"""``touchpatch fit``: the estimate and both patches on recorded data curves, with a report.

The pipeline of :mod:`toolkit.scene` without the mesh: :func:`~toolkit.recorded.read_recorded`
gives the curves, the reference point and the approach; :func:`fit_recorded` estimates the
principal curvatures and fits the plain and the regularised patches with the scenes'
default settings; :func:`recorded_result` builds the result in the one result schema
(``docs/scene_format.md``, "Result schema"; the keys that need a mesh or a truth are null,
the extra key ``recorded`` is in ``docs/fit.md``); :func:`write_report` writes a one-scene
HTML report. ``touchpatch fit DATA [--reference X Y Z] [--json OUT.json] [--out DIR]`` runs
them (:func:`add_cli`).

A scan step (registration and the Section 3.4.1 validation) goes between
:func:`recorded_result` and :func:`write_report` in :func:`_cmd_fit`: it takes
``run.data``, ``run.estimate``, ``run.regularised`` and fills ``result["truth"]``,
``["validation"]`` and ``geometry["mesh_crop"]`` (see the comment there).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from . import provenance
from .estimate import estimate_curvature
from .patch import fit_patch
from .recorded import Recorded, read_recorded
from .report import Col, Report, fig_patches_with_curves
from .cli import json_file_option
from .execution.tasks import jsonable, new_dir, write_json
from .scene import SCHEMA, Scene, SceneRun, estimate_dict, frame_geometry, estimate_options, patch_options, patch_summary
from .scene import curves_line, longest_jump_mm, mesh_crop_geometry, summary_lines, verdict_exit_status

#: The scenes' default ``[estimate]`` and ``[patch]`` settings (``toolkit.scene.SCHEMA``).
DEFAULTS = Scene(Path("<defaults>"), {s: {k: d for k, (_, _, d) in SCHEMA[s].items()} for s in ("estimate", "patch")})


def fit_recorded(rec: Recorded) -> SceneRun:
    """Estimate and fit both patches on recorded curves (the scenes' default settings).

    Parameters
    ----------
    rec : Recorded
        Curves (mm), reference point (mm) and approach.

    Returns
    -------
    SceneRun
        ``approach``, ``reference`` (mm), ``data`` (the curves), ``estimate``, ``plain``,
        ``regularised`` and ``timing`` (wall seconds: ``estimate``, ``patch_plain``,
        ``patch_regularised``); no mesh stage.

    Raises
    ------
    ValueError
        Naming ``rec.source`` and the curve: a curve that does not pass through the reference
        point, a curve the local fit refuses, or degenerate sampling
        (:class:`~toolkit.estimate.DegenerateSampling`, re-raised as such).
    """
    run = SceneRun(approach=rec.approach, reference=rec.reference_mm, data=list(rec.curves))
    try:
        est = run.estimate = run.stage("estimate", lambda: estimate_curvature(run.data, rec.reference_mm,
                                                                             **estimate_options(DEFAULTS)))
        run.plain = run.stage("patch_plain", lambda: fit_patch(run.data, est, **patch_options(DEFAULTS, regularised=False)))
        run.regularised = run.stage("patch_regularised", lambda: fit_patch(run.data, est, **patch_options(DEFAULTS)))
    except ValueError as exc:  # DegenerateSampling stays one
        raise type(exc)(f"{rec.source}: {exc}") from None
    return run


def recorded_result(rec: Recorded, run: SceneRun) -> dict[str, Any]:
    """The result schema of ``docs/scene_format.md`` for recorded data (JSON-ready).

    ``mesh``, ``reference_point`` (mesh units), ``noise_mm`` (a simulated sensor's),
    ``truth.*``, ``errors.*``, ``verdict.*`` and ``validation`` are null: they need a mesh or
    a truth. ``curves[]`` has ``requested``, ``misses`` and ``gaps`` null (not recorded),
    ``contacts`` the points fitted. ``patches.*.err_verify*`` are null (no verification
    curves). ``recorded`` (``docs/fit.md``) says what was read. Lengths mm, curvatures 1/mm.
    """
    data_pts = np.vstack([c.points for c in run.data])
    session = rec.session or {}
    return jsonable({
        "scene_file": None,
        "mesh": None,
        "reference_point": None,
        "reference_point_mm": run.reference,
        "approach": run.approach,
        "noise_mm": None,
        "curves": [{"name": c.name, "requested": None, "contacts": len(c), "misses": None, "gaps": None,
                    "too_short": False, "jump_mm": longest_jump_mm(c.points)} for c in run.data],
        "estimate": estimate_dict(run.estimate),
        "truth": {"exact": None, "libigl": None},
        "errors": {"vs_exact": None, "vs_libigl": None, "libigl_vs_exact": None},
        "verdict": {"exact": None, "libigl": None},
        "patches": {name: patch_summary(patch, data_pts, None)
                    for name, patch in (("plain", run.plain), ("regularised", run.regularised))},
        "validation": None,
        "timing_s": dict(run.timing),
        "recorded": {
            "source": rec.source,
            "kind": "session" if rec.session is not None else "csv",
            "reference_from": rec.reference_from,
            "complete": session.get("complete"),
            "stopped_by": session.get("stopped_by"),
            "started_utc": session.get("started_utc"),
            "max_force_error_n": {c["name"]: c.get("max_force_error_n") for c in session.get("curves", [])},
            "skipped": list(rec.skipped),
            "notes": list(rec.notes),
        },
    })


def summary(result: dict[str, Any]) -> str:
    """The summary ``touchpatch run`` prints, for recorded data: the source, the reference
    point in mm, the points per curve and the reader's notes, then the lines of
    :func:`toolkit.scene.summary_lines` (which leave out the truths and the validation that
    recorded data without a scan do not have)."""
    r = result["recorded"]
    head = [
        f"recorded data {r['source']} ({r['kind']}): "
        + ("no mesh, no truth" if result["mesh"] is None else f"scan {result['mesh']['name']} ({result['mesh']['faces']} faces)"),
        f"reference point (mm) {np.round(result['reference_point_mm'], 6).tolist()} (from {r['reference_from']})",
        curves_line(result["curves"], lambda c: f"{c['contacts']} points"),
    ]
    reg = result.get("registration")
    if reg is not None:
        head.append(registration_line(reg))
    return "\n".join(head + [f"note: {n}" for n in r["notes"]] + summary_lines(result))


def registration_line(reg: dict[str, Any]) -> str:
    """One line of a :meth:`toolkit.registration.Registration.summary`: the scan's fit to the
    curves (RMSE mm, fitness), its uncertainty and whether it converged."""
    u = reg["uncertainty"]
    return (f"registration of the scan to the curves: RMSE {reg['rmse_mm']:.4f} mm, fitness {reg['fitness']:.3f}, "
            f"translation std {u['translation_std_mm']:.3g} mm, rotation std {u['rotation_std_deg']:.3g} deg, "
            + ("converged" if reg["converged"] else f"not converged ({reg['why']})"))


def patch_geometry(run: SceneRun) -> dict[str, Any]:
    """The ``geometry`` dict the report's figures draw from (:func:`toolkit.scene.frame_geometry`;
    ``mesh_crop`` is added by the scan step of :func:`_cmd_fit`), JSON-ready."""
    return jsonable(frame_geometry(run.estimate, run.data, run.verify, run.plain, run.regularised))


def write_report(result: dict[str, Any], geometry: dict[str, Any], folder: str | Path,
                 argv: Sequence[str] | None = None, started: _dt.datetime | None = None) -> Path:
    """A one-scene HTML report (``index.html`` with ``report.md``, ``figures/``,
    ``numbers.json`` holding the result): the summary and the patch figures.

    ``geometry`` is :func:`patch_geometry`'s; figures that need a mesh (the tangent-plane
    projection, the patch over the mesh) are drawn only when it has ``mesh_crop``.
    Returns the path of ``index.html``.
    """
    from .report import fig_patch_over_mesh, fig_tangent_projection

    r = result["recorded"]
    name = Path(r["source"]).name or r["source"]
    prov = provenance.collect(argv, started or _dt.datetime.now(_dt.timezone.utc))
    rep = Report(f"touchpatch fit: {name}", folder)
    e = result["estimate"]
    rep.summary(f"Estimate and patches on recorded data {r['source']} ({len(result['curves'])} curves), "
                f"with {provenance.code_label(prov)}.",
                [("Fit", [f"k1 = {e['k1']:.5f} +- {e['k1_std']:.5f} 1/mm, k2 = {e['k2']:.5f} +- {e['k2_std']:.5f} 1/mm "
                          "(convex negative)"] + [f"note: {n}" for n in r["notes"]])],
                [f for f in provenance.describe(prov) if f[0] != "real scans"])
    rep.section("Summary", f"Reference point {np.round(result['reference_point_mm'], 4).tolist()} mm (from "
                f"{r['reference_from']}); curves " + ", ".join(f"{c['name']} ({c['contacts']} points)" for c in result["curves"])
                + ". Curvatures in the sign convention z along the outward normal, k = z_xx, convex negative.")
    rep.table("estimate", [{"what": "estimate", **e}], [
        Col("what", ""), Col("k1", "k1 (1/mm)", ".5f"), Col("k1_std", "k1 std (1/mm)", ".5f"),
        Col("k2", "k2 (1/mm)", ".5f"), Col("k2_std", "k2 std (1/mm)", ".5f"), Col("method", "method"),
        Col("umbilic", "umbilic")], "The principal curvatures at the reference point and their standard errors.")
    rep.table("patches", [{"patch": k, **v} for k, v in result["patches"].items()], [
        Col("patch", "patch"), Col("tagc_weight", "lambda", "g"), Col("tagc", "TAGC", ".4f"),
        Col("err_data", "data err (mm)", ".4f"), Col("n_fit", "points"), Col("domain_mm", "domain (mm)", ".2f"),
        Col("rank", "rank"), Col("free_coefficients", "coefficients"), Col("converged", "converged")],
        "Plain least squares (3.4) and regularised (3.8) patch: TAGC (3.6) and mean |dz| over the data points (3.5).")
    notes = [f"reader: {n}" for n in r["notes"]] + [f"estimate: {n}" for n in e["notes"]]
    if notes:
        rep.findings(notes)
    if result.get("registration") is not None:
        reg = result["registration"]
        # the terminal summary's lines of the scan's checks, in the registered frame
        checks = [line for line in summary_lines(result) if line.startswith(("agreement with libigl", "mesh validation"))]
        rep.section("Scan", f"The scan {result['mesh']['name']} registered to the curves (docs/fit.md), "
                    + registration_line(reg).split(": ", 1)[1] + ". " + ". ".join(c[0].upper() + c[1:] for c in checks)
                    + ".")
        t = np.asarray(reg["transform"])
        rep.table("registration", [{"row": i, **{f"c{j}": t[i, j] for j in range(4)}} for i in range(4)],
                  [Col("row", "row")] + [Col(f"c{j}", f"column {j}", ".6f") for j in range(4)],
                  "The scan -> robot transform (rotation, and translation in mm in the last column).")
    rep.section("Patches")
    rep.figure("patches", fig_patches_with_curves(geometry, name),
               "Plain and regularised patch with the data curves in the Darboux frame (no verification curves: "
               "the errors shown are at the data points)." if not geometry["verify"] else
               "Plain and regularised patch with the data and verification curves in the Darboux frame.")
    if "mesh_crop" in geometry:
        rep.figure("tangent_projection", fig_tangent_projection(geometry, name), "Mesh vertices and data curves "
                   "projected on the tangent plane, with the curves' convex hull (thesis Figure 3.8).")
        rep.figure("patch_over_mesh", fig_patch_over_mesh(geometry, name), "The regularised patch over the mesh.")
    return rep.write(extra={"result": result, "provenance": prov})


def default_folder(base: Path | None = None) -> Path:
    """``./reports/<UTC timestamp>-fit`` under the current folder (``base`` instead of
    ``./reports``), named as every output folder (:func:`~toolkit.execution.tasks.new_dir`)."""
    return new_dir(base or Path.cwd() / "reports", "fit")


def _cmd_fit(args: argparse.Namespace) -> int:
    started = _dt.datetime.now(_dt.timezone.utc)
    t0 = time.perf_counter()
    try:
        rec = read_recorded(args.data, reference=args.reference)
        run = fit_recorded(rec)
        result = recorded_result(rec, run)
        geometry = patch_geometry(run)
        if args.scan:
            from .registration import load_scan, registered_mesh, scan_validation

            scan = load_scan(args.scan, args.scan_units)
            add_scan(result, scan_validation(args.scan, args.scan_units, run.data, run.estimate, run.regularised,
                                             args.rough_pose, scan=scan))
            # the mesh figures' crop of the registered scan, as wide as the curves reach from p
            half = max(float(np.max(np.linalg.norm(c.points - run.estimate.reference, axis=1))) for c in run.data)
            moved = registered_mesh(scan, result["registration"]["transform"])
            geometry["mesh_crop"] = jsonable(mesh_crop_geometry(run.estimate, moved, half))
    except ValueError as err:
        print(f"touchpatch fit: error: {err}", file=sys.stderr)
        return 2
    result["timing_s"]["total"] = time.perf_counter() - t0
    print(summary(result))
    try:
        if args.json:
            write_json(Path(args.json), result)
            print(f"wrote {args.json}")
        index = write_report(result, geometry, Path(args.out) if args.out else default_folder(), started=started)
    except OSError as err:
        print(f"touchpatch fit: error: cannot write {err.filename or ''}: {err.strerror or err}", file=sys.stderr)
        return 2
    print(f"report: {index}")
    return verdict_exit_status(result["verdict"], "fit")


def add_scan(result: dict[str, Any], scan: dict[str, Any]) -> None:
    """Put a :func:`toolkit.registration.scan_validation` into ``result``: the registered scan
    as ``mesh``, its libigl curvature as ``truth.libigl`` with ``errors.vs_libigl`` and the
    verdict rule's agreement ``verdict.libigl``, the Section 3.4.1 ``validation`` in the
    registered frame, and ``registration`` and ``scan`` as :func:`scan_validation` gives them."""
    from .verdict import judge_estimate

    sc = scan["scan"]
    result["mesh"] = {"name": Path(sc["file"]).name, **{k: sc[k] for k in ("file", "mm_per_unit", "faces", "edge_mm", "report")}}
    result["truth"]["libigl"] = scan["libigl"]
    result["errors"]["vs_libigl"] = scan["vs_libigl"]
    result["verdict"]["libigl"] = judge_estimate(result["estimate"], scan["libigl"]).as_dict()
    result["validation"] = scan["validation"]
    result["registration"] = scan["registration"]
    result["scan"] = {**sc, "rough_pose": scan["rough_pose"]}


def add_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``touchpatch fit DATA [--reference X Y Z] [--json OUT.json] [--out DIR] [--scan MESH ...]``."""
    p = subparsers.add_parser(
        "fit", help="estimate and patches on recorded curves (a session folder, session.json or CSV)",
        epilog="Exit status: 0 when the fit finished (its report written), 1 when with --scan the agreement with "
               "libigl on the registered scan is FAILURE, a silently wrong answer; 2 on bad input.")
    p.add_argument("data", metavar="DATA", help="a session folder (session.json, curves.csv), a session .json or a curves .csv")
    p.add_argument("--reference", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="reference point, mm (default: the session's; for a CSV, where the curves meet)")
    p.add_argument("--json", metavar="OUT.json", type=json_file_option, default=None,
                   help="write the result (docs/scene_format.md schema) as JSON")
    p.add_argument("--out", metavar="DIR", default=None, help="report folder (default ./reports/<UTC timestamp>-fit)")
    p.add_argument("--scan", metavar="MESH", default=None,
                   help="a scan of the object in its own frame: register it to the curves and validate there (docs/fit.md)")
    p.add_argument("--scan-units", default="mm", help="the scan's units (mm, cm, m; default mm)")
    p.add_argument("--rough-pose", metavar="FILE", default=None,
                   help="a rough scan -> robot pose (4x4, mm) to start the registration from (default: a global search)")
    p.set_defaults(func=_cmd_fit)
    return p
