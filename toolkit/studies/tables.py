"""The thesis's Tables 3.1-3.3: the bottle neck (and the YCB mustard bottle), the
fruit and stone shapes, and the sampled data against the scanned model."""

from __future__ import annotations

import math
from typing import Any

from ..runner import Task
from .common import (
    BOTTLE, BUILTIN_SHAPES, Config, MUSTARD, Shape, available_scans, median_of,
    ok_results, report_failures, scene_for, slug, study_task,
)


#: Thesis Table 3.1 (real plastic bottle), reference values shown beside ours.
THESIS_TABLE_31 = {
    "plain": {"k": "-0.0424, 0.0172", "tagc": 16.3026, "err_data": 0.0459, "err_verify": 13.0042},
    "regularised": {"k": "same as above", "tagc": 0.0083, "err_data": 0.0838, "err_verify": 0.0826},
    "other": {"k": "-0.0463, 0.0179", "tagc": 0.0026, "err_data": 0.1078, "err_verify": 0.1574},
}
#: Thesis Table 3.3 (sampled data against the scanned model), mm.
THESIS_TABLE_33 = {"Pear": 0.153, "Stone": 0.169, "Monkey": 0.367, "Fish": 0.197, "Dog": 0.171}


# ----------------------------------------------------------------------------- Table 3.1

#: Table 3.1 sampling: three 19-point curves over +-12 mm, nine verification curves.
T31 = {"azimuths": (10.0, 70.0, 130.0), "tilts": (4.0, -6.0, 8.0), "points": 19, "verify": 9, "noise_mm": 0.05}


def table31_tasks(cfg: Config) -> list[Task]:
    shapes = [BOTTLE] + ([MUSTARD] if cfg.folder and (cfg.folder / MUSTARD.mesh).is_file() else [])
    tasks = []
    for shape in shapes:
        for seed in range(1, cfg.seeds + 1):
            scene = scene_for(shape, cfg.folder, azimuths=T31["azimuths"], tilts=T31["tilts"], half_length_mm=shape.half_length_mm,
                              points_per_curve=T31["points"], verify_curves=T31["verify"], noise_mm=T31["noise_mm"],
                              seed=seed, resolution_mm=1.0)
            opts = {"jets": False, "validation": seed == 1,
                    "geometry": seed == 1}
            tasks.append(study_task(f"t31-{slug(shape.name)}-s{seed}", scene, opts, shape.name))
    return tasks


def build_table31(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from .. import report as rp

    report.section("Table 3.1: the bottle neck, plain against regularised patch",
                   "Three 19-point data curves over +-12 mm (+-7 mm on the mustard bottle, whose neck is smaller) "
                   "through a hyperbolic point of a bottle neck "
                   f"(sensor noise sigma {T31['noise_mm']} mm), nine 19-point verification curves through the same "
                   "point. Rows as in the thesis: the plain least-squares patch (3.4), the regularised patch (3.8) with "
                   "lambda = 0.3, and a regularised patch from three of the verification curves (its verification "
                   "error over the other nine curves). Our values are medians over "
                   f"{cfg.seeds} noise realisations; the last column, which the thesis could not measure, is the "
                   "error of the patch against the noise-free surface along the verification planes. Thesis values "
                   "(a real plastic bottle) are reference values, not targets: its bottle differs from ours.")
    summary: dict[str, Any] = {}
    for shape in [BOTTLE, MUSTARD]:
        runs = ok_results(results, f"t31-{slug(shape.name)}-")
        if not runs:
            continue
        truth = runs[0]["truth"]["exact"] or runs[0]["truth"]["libigl"]
        src = "exact" if runs[0]["truth"]["exact"] else "libigl"
        rows = []
        for row, label in (("plain", "plain least squares (Fig. 3.4 b)"), ("regularised", "regularised, lambda 0.3 (Fig. 3.6)")):
            th = THESIS_TABLE_31[row]
            rows.append({
                "patch": label,
                "k1": median_of([r["estimate"]["k1"] for r in runs]),
                "k2": median_of([r["estimate"]["k2"] for r in runs]),
                "tagc": median_of([r["patches"][row]["tagc"] for r in runs]),
                "err_data": median_of([r["patches"][row]["err_data"] for r in runs]),
                "err_verify": median_of([r["patches"][row]["err_verify"] for r in runs]),
                "err_verify_max": max(r["patches"][row]["err_verify"] for r in runs),
                "err_truth": median_of([r["patches"][row]["err_truth"] for r in runs]),
                "thesis_k": th["k"], "thesis_tagc": th["tagc"], "thesis_err_data": th["err_data"],
                "thesis_err_verify": th["err_verify"],
            })
        n_fit, n_ver = runs[0]["patches"]["plain"]["n_fit"], runs[0]["patches"]["plain"]["n_verify"]
        report.table(
            f"table31_{slug(shape.name)}", rows,
            [rp.Col("patch", "reconstructed patch"), rp.Col("k1", "k1 (1/mm)", ".4f"), rp.Col("k2", "k2 (1/mm)", ".4f"),
             rp.Col("tagc", "TAGC", ".4f"), rp.Col("err_data", f"err. data ({n_fit} pts) mm", ".4f"),
             rp.Col("err_verify", f"err. verify ({n_ver} pts) mm", ".4f"), rp.Col("err_verify_max", "verify, worst seed", ".4f"),
             rp.Col("err_truth", "err. vs true surface mm", ".4f"),
             rp.Col("thesis_k", "thesis k1, k2", ref=True), rp.Col("thesis_tagc", "thesis TAGC", ".4f", ref=True),
             rp.Col("thesis_err_data", "thesis err. data", ".4f", ref=True),
             rp.Col("thesis_err_verify", "thesis err. verify", ".4f", ref=True)],
            caption=f"{shape.name} ({runs[0]['mesh']['name']}, {runs[0]['mesh']['faces']} faces); true curvatures "
                    f"({src}) k1 = {truth['k1']:.4f}, k2 = {truth['k2']:.4f} 1/mm.",
        )
        per_seed = [{"seed": r["scene"]["sensor"]["seed"], **{f"{row}_{m}": r["patches"][row][m] for row in ("plain", "regularised")
                                                              for m in ("tagc", "err_data", "err_verify", "err_truth")}}
                    for r in runs]
        report.data(f"table31_{slug(shape.name)}_per_seed", per_seed)
        summary[shape.name] = {"plain_verify": rows[0]["err_verify"], "regularised_verify": rows[1]["err_verify"],
                               "plain_tagc": rows[0]["tagc"], "regularised_tagc": rows[1]["tagc"]}
        geo = next((r["geometry"] for r in runs if "geometry" in r), None)
        if geo is not None:
            report.figure(f"fig34_36_{slug(shape.name)}", rp.fig_patches_with_curves(geo, shape.name),
                          f"{shape.name}: the plain patch (left, like thesis Fig. 3.4 b) folds between the data curves "
                          "(red); the regularised patch (right, Fig. 3.6) follows the verification curves (black).")
            report.figure(f"fig38_{slug(shape.name)}", rp.fig_tangent_projection(geo, shape.name),
                          f"{shape.name}: mesh vertices (grey) and data curves (red) projected onto the tangent plane in "
                          "the Darboux frame, with the convex hull that selects the vertices (like thesis Fig. 3.8).")
            report.figure(f"fig39_{slug(shape.name)}", rp.fig_patch_over_mesh(geo, shape.name),
                          f"{shape.name}: the regularised patch (colour) over the mesh (grey wireframe), two views "
                          "(like thesis Fig. 3.9); the colour bar gives the patch's height above the mesh.")
    report_failures(report, results, "t31-", "Table 3.1 scenes that failed")
    return summary


# ----------------------------------------------------------------------------- Tables 3.2, 3.3


def _shapes(cfg: Config) -> list[Shape]:
    return list(BUILTIN_SHAPES) + available_scans(cfg.folder)


def table32_tasks(cfg: Config) -> list[Task]:
    tasks = []
    for shape in _shapes(cfg):
        scene = scene_for(shape, cfg.folder, tilts=shape.tilts, verify_curves=3, noise_mm=0.02, seed=1)
        tasks.append(study_task(f"t32-{slug(shape.name)}", scene, {"validation": True, "geometry": True}, shape.name))
    return tasks


def build_table32(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from .. import report as rp

    runs = ok_results(results, "t32-")
    report.section("Table 3.2: patches on different shapes",
                   "Three 41-point data curves (planes 60 deg apart, tilted 0/10/-10 deg, sensor noise 0.02 mm) and "
                   "three extra curves through the same point for verification, as in the thesis. Beyond the "
                   "thesis's columns: the true principal curvatures (exact for the built-in analytic meshes, libigl "
                   "on the mesh for scans), the relative curvature error max|dk|/max|k|, the normal error, and the "
                   "patch's error against the noise-free surface. (The thesis's own Table 3.2 survives only as "
                   "pictures; no reference values are shown.)")
    rows = []
    for r in runs:
        tr = r["truth"]["exact"] or r["truth"]["libigl"]
        err = r["errors"]["vs_exact"] or r["errors"]["vs_libigl"]
        pr = r["patches"]["regularised"]
        rows.append({
            "shape": r["label"], "truth": "exact" if r["truth"]["exact"] else "libigl",
            "k1": r["estimate"]["k1"], "k2": r["estimate"]["k2"], "k1_true": tr["k1"], "k2_true": tr["k2"],
            "rel": err["rel"], "normal_deg": err["normal_deg"], "tagc": pr["tagc"],
            "err_data": pr["err_data"], "err_verify": pr["err_verify"], "err_truth": pr["err_truth"],
            "plain_err_verify": r["patches"]["plain"]["err_verify"],
            "mesh_patch": r["validation"]["error_height_mm"],
        })
    report.table("table32", rows, [
        rp.Col("shape", "shape"), rp.Col("k1", "k1 (1/mm)", ".4f"), rp.Col("k2", "k2 (1/mm)", ".4f"),
        rp.Col("truth", "truth"), rp.Col("k1_true", "true k1", ".4f"), rp.Col("k2_true", "true k2", ".4f"),
        rp.Col("rel", "rel. curv. error", ".3f"), rp.Col("normal_deg", "normal err. deg", ".2f"),
        rp.Col("tagc", "TAGC", ".4f"), rp.Col("err_data", "fit err. original mm", ".4f"),
        rp.Col("err_verify", "fit err. extra mm", ".4f"), rp.Col("plain_err_verify", "plain: extra mm", ".4f"),
        rp.Col("err_truth", "err. vs true surface mm", ".4f"), rp.Col("mesh_patch", "patch vs mesh mm", ".4f"),
    ], caption="Regularised patches (lambda = 0.3, degree 4). 'plain: extra' is the plain least-squares patch's error "
               "on the same extra curves, for comparison.")
    with_dirs = [r for r in runs if "geometry" in r and (r["geometry"].get("true_d1") is not None or r["geometry"].get("libigl_d1") is not None)]
    if with_dirs:
        report.figure("directions", rp.fig_directions(with_dirs),
                      "Estimated (solid) against true (dashed; exact for built-ins, libigl for scans) principal "
                      "directions d1 (blue) and d2 (orange) in the tangent plane, with the data curves' projections (grey).")
    for name in ("pebble", "pear", "stone flake"):  # thesis Fig. 3.9: a pebble, a fruit, a stone
        r = next((r for r in runs if r["label"] == name and "geometry" in r), None)
        if r is not None:
            report.figure(f"fig39_{slug(name)}", rp.fig_patch_over_mesh(r["geometry"], name),
                          f"{name}: the regularised patch over the mesh, two views (like thesis Fig. 3.9).")
    report_failures(report, results, "t32-", "Table 3.2 scenes that failed")
    return {"rows": len(rows)}


#: Table 3.3 sensor: a 1 mm ball tip with contact recovery, noise and the other effects of a
#: real probe. (The recovered contacts leave the sampling plane by 0.1-0.5 mm where the surface
#: slopes across it; the estimator projects them back into the plane.)
T33_SENSOR = {"tip_radius_mm": 1.0, "recover_contact": True, "noise_mm": 0.1, "deviation_mm": 0.05,
              "deviation_correlation_mm": 2.0, "bending_force_n": 0.5, "bending_error_mm_per_n": 0.05,
              "bending_force_sigma_n": 0.1}
#: Table 3.3 noise levels sigma, mm: 0 leaves only the other probe effects (ball tip, out-of-plane
#: deviation, bending), so the sensor's noise and the reconstruction can be told apart.
T33_NOISE = (0.0, 0.05, T33_SENSOR["noise_mm"])
#: The objects closest to the thesis's (a pear, a stone and three figurines: a monkey, a fish, a
#: dog): (our scan, the built-in stand-in when the scan is not found, why it was chosen). The
#: other scans are left out: the apple, lemon and orange would repeat the pear, the scallop
#: shell has no counterpart.
T33_OBJECTS = (
    ("pear", "ellipsoid", "the thesis's Pear"),
    ("stone flake", "pebble", "the thesis's Stone"),
    ("bunny", "saddle", "nearest to the thesis's figurines (Monkey, Fish, Dog)"),
)


def mean_abs_noise(sigma_mm: float) -> float:
    """E|N| of a normal noise N(0, sigma) along one axis (the normal), mm: sigma sqrt(2/pi)."""
    if not sigma_mm >= 0:
        raise ValueError(f"noise sigma must be a number >= 0 (mm), got {sigma_mm!r}")
    return sigma_mm * math.sqrt(2.0 / math.pi)


def _t33_shapes(cfg: Config) -> list[tuple[Shape, str]]:
    """The Table 3.3 objects (:data:`T33_OBJECTS`) with why each is there: the scan where its
    file is found, else the built-in stand-in (said so in the reason)."""
    scans = {s.name: s for s in available_scans(cfg.folder)}
    builtins = {s.name: s for s in BUILTIN_SHAPES}
    return [(scans[scan], why) if scan in scans else
            (builtins[stand_in], f"built-in stand-in for {scan} ({why}): scan not found")
            for scan, stand_in, why in T33_OBJECTS]


def _t33_key(shape: Shape, noise: float) -> str:
    return f"t33-{slug(shape.name)}-n{noise:g}"


def table33_tasks(cfg: Config) -> list[Task]:
    tasks = []
    for shape, _ in _t33_shapes(cfg):
        for noise in T33_NOISE:
            # +-10 mm everywhere, as the thesis's curves; one seed, so each noise level adds
            # noise to the same contacts (the other effects draw from their own streams)
            scene = scene_for(shape, cfg.folder, tilts=shape.tilts, half_length_mm=10.0, verify_curves=0, noise_mm=0.0,
                              seed=7, sensor={**T33_SENSOR, "noise_mm": noise})
            tasks.append(study_task(_t33_key(shape, noise), scene,
                                    {"jets": False, "libigl": False, "truth_curves": False, "validation": True}, shape.name))
    return tasks


def _t33_scatter(rows: list[dict[str, Any]]) -> float:
    """Standard deviation of the mean of |N| over the fewest data points of a row, at the
    highest noise level, mm."""
    n = min(r["n_data"] for r in rows)
    return max(T33_NOISE) * math.sqrt(1.0 - 2.0 / math.pi) / math.sqrt(max(n, 1))


def _t33_findings(rows: list[dict[str, Any]], fallback: list[str]) -> list[str]:
    """Table 3.3's findings in words, from its rows (one per object and noise level; rows
    without an averaged error are left out of the means, whose object counts are stated)."""
    measured = [r for r in rows if r["err_data"] is not None]
    by_noise = {nz: [r for r in measured if r["noise"] == nz] for nz in T33_NOISE}
    top, clean = max(T33_NOISE), min(T33_NOISE)
    if not by_noise[top] or not by_noise[clean]:
        return []
    mean = {nz: sum(r["err_data"] for r in rs) / len(rs) for nz, rs in by_noise.items() if rs}
    force, per_n = T33_SENSOR["bending_force_n"], T33_SENSOR["bending_error_mm_per_n"]
    each = ", ".join(f"{r['model']} {r['err_data']:.3f}" for r in by_noise[top])
    middle = "".join(f"; at sigma {nz:g} mm it is {mean[nz]:.3f} mm (E|N| = {mean_abs_noise(nz):.3f} mm)"
                     for nz in T33_NOISE if clean < nz < top and nz in mean)
    out = [f"At sensor noise sigma {top:g} mm the averaged error over the {len(by_noise[top])} objects is "
           f"{mean[top]:.3f} mm ({each}), against E|N| = {mean_abs_noise(top):.3f} mm of the noise alone: the "
           "averaged error " + ("mostly reflects the simulated noise." if mean_abs_noise(top) >= 0.5 * mean[top]
                                else "is mostly not the noise."),
           f"With the noise removed (sigma {clean:g} mm: ball tip, out-of-plane deviation and bending only) it is "
           f"{mean[clean]:.3f} mm over {len(by_noise[clean])} objects, the reconstruction and probe-geometry part "
           f"(compare the beam-bending compensation error, {force:g} N x {per_n:g} mm/N = {force * per_n:.3f} mm)"
           f"{middle}."]
    paired = [r for r in by_noise[top] if r["thesis_err"] is not None]
    if paired:
        out.append("The thesis's real probe gave " + ", ".join(f"{r['thesis_err']:.3f} mm on its {r['thesis_model']}"
                                                             for r in paired)
                   + ", against our " + ", ".join(f"{r['err_data']:.3f} mm on the {r['model']}" for r in paired)
                   + f" at sigma {top:g} mm"
                   + (": its probe erred more than our simulated one." if all(r["thesis_err"] > r["err_data"] for r in paired)
                      else "."))
    if fallback:
        out.append(f"Scans not found for {', '.join(fallback)}: built-in stand-ins were used, without thesis counterparts.")
    return out


def build_table33(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from .. import report as rp

    objects = _t33_shapes(cfg)
    fallback = [scan for (shape, _), (scan, _, _) in zip(objects, T33_OBJECTS) if shape.name != scan]
    report.section("Table 3.3: accuracy of the sampled data against the mesh model",
                   "Section 3.4.1: mesh vertices and the three data curves in the estimated Darboux frame, the "
                   "vertices projecting into the convex hull of the curves selected, and the mean |z| difference "
                   "between the data points and the mesh. Our probe is simulated with the effects of a real one "
                   f"({T33_SENSOR['tip_radius_mm']:g} mm ball tip with contact recovery, out-of-plane deviation "
                   f"{T33_SENSOR['deviation_mm']} mm, beam-bending compensation error) and noise at "
                   + ", ".join(f"{nz:g}" for nz in T33_NOISE) + " mm, one row each. The noise is normal with "
                   "sigma along each axis, so along the normal its mean absolute value is E|N| = sigma sqrt(2/pi) "
                   f"({mean_abs_noise(max(T33_NOISE)):.3f} mm at {max(T33_NOISE):g} mm), shown beside each row as the "
                   "mean abs. noise; the noise-free row is the part of the error that the ball tip, the other effects "
                   "and the Darboux frame leave. (The two parts do not add: for a noise-free error e, the mean of "
                   "|e + N| lies between the larger of mean |e| and E|N| and their sum.) The objects are the scans "
                   "closest to the thesis's (a pear, a stone, three "
                   "figurines); the thesis's values come from its real probe and are shown where the object "
                   "corresponds.")
    rows = []
    seconds = 0.0
    for shape, why in objects:
        for noise in T33_NOISE:
            r = results.get(_t33_key(shape, noise))
            if r is None or r.get("status") != "ok":
                continue
            v = r["validation"]
            seconds += sum(t for k, t in r["timing_s"].items() if k != "pipeline")
            tn = shape.thesis_name
            rows.append({"model": shape.name, "why": why, "noise": noise, "e_abs_noise": mean_abs_noise(noise),
                         "err_data": v["error_data_mm"], "max_err_data": v["max_error_data_mm"],
                         "n_data": v["n_data_points"], "err_patch": v["error_height_mm"], "n_vertices": v["n_selected"],
                         "thesis_model": tn or "", "thesis_err": THESIS_TABLE_33.get(tn) if tn else None})
    report.table("table33", rows, [
        rp.Col("model", "model"), rp.Col("why", "chosen as"), rp.Col("noise", "noise sigma (mm)", ".3g"),
        rp.Col("e_abs_noise", "mean abs. noise (mm)", ".3f"), rp.Col("err_data", "averaged error (mm)", ".3f"),
        rp.Col("max_err_data", "max error (mm)", ".3f"), rp.Col("n_data", "data points"),
        rp.Col("err_patch", "patch vs mesh (mm)", ".3f"), rp.Col("n_vertices", "vertices in hull"),
        rp.Col("thesis_model", "thesis model", ref=True), rp.Col("thesis_err", "thesis averaged error (mm)", ".3f", ref=True),
    ], caption="Thesis Table 3.3 in full, for reference: " + ", ".join(f"{k} {v}" for k, v in THESIS_TABLE_33.items())
               + " mm (its probe's noise is not known). One noise realisation per row (seed 7): over n data points "
               "the noise's share of the averaged error scatters by sigma sqrt(1 - 2/pi) / sqrt(n)"
               + (f" ({_t33_scatter(rows):.4f} mm at sigma {max(T33_NOISE):g} mm)." if rows else "."))
    findings = _t33_findings(rows, fallback)
    if findings:
        report.text("**Findings.** " + " ".join(findings))
    report.text(f"The {len(rows)} scenes of this table took {seconds:.1f} CPU seconds (every stage, mesh loading "
                "included). Note: the recovered contacts of the ball tip leave the sampling plane by 0.1-0.5 mm where "
                "the surface slopes across it (the ball touches beside the plane); the estimator projects the "
                "contacts back into their plane.")
    report_failures(report, results, "t33-", "Table 3.3 scenes that failed")
    return {"rows": len(rows), "objects": [s.name for s, _ in objects], "fallback": fallback, "cpu_s": seconds,
            "findings": findings}
