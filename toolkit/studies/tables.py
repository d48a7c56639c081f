"""The thesis's Tables 3.1-3.3: the bottle neck (and the YCB mustard bottle), the
fruit and stone shapes, and the sampled data against the scanned model."""

from __future__ import annotations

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


def _t33_shapes(cfg: Config) -> list[Shape]:
    scans = available_scans(cfg.folder)
    if len(scans) >= 5:
        return scans[:5]
    return (scans + [s for s in BUILTIN_SHAPES if s.name != "torus (inner)"])[:5]


def table33_tasks(cfg: Config) -> list[Task]:
    tasks = []
    for shape in _t33_shapes(cfg):
        # +-10 mm everywhere, as the thesis's curves
        scene = scene_for(shape, cfg.folder, tilts=shape.tilts, half_length_mm=10.0, verify_curves=0, noise_mm=0.0,
                          seed=7, sensor=T33_SENSOR)
        tasks.append(study_task(f"t33-{slug(shape.name)}", scene,
                                {"jets": False, "libigl": False, "truth_curves": False, "validation": True}, shape.name))
    return tasks


def build_table33(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from .. import report as rp

    runs = ok_results(results, "t33-")
    report.section("Table 3.3: accuracy of the sampled data against the mesh model",
                   "Section 3.4.1: mesh vertices and the three data curves in the estimated Darboux frame, the "
                   "vertices projecting into the convex hull of the curves selected, and the mean |z| difference "
                   "between the data points and the mesh. Our probe is simulated with the effects of a real one "
                   f"({T33_SENSOR['tip_radius_mm']:g} mm ball tip with contact recovery, noise "
                   f"{T33_SENSOR['noise_mm']} mm, out-of-plane deviation {T33_SENSOR['deviation_mm']} mm, "
                   "beam-bending compensation error). The "
                   "thesis's values come from its real probe on other objects and are shown where the object "
                   "corresponds.")
    rows = []
    for r in runs:
        shape = next((s for s in _shapes(cfg) if s.name == r["label"]), None)
        tn = shape.thesis_name if shape else None
        v = r["validation"]
        rows.append({"model": r["label"], "err_data": v["error_data_mm"], "max_err_data": v["max_error_data_mm"],
                     "n_data": v["n_data_points"], "err_patch": v["error_height_mm"], "n_vertices": v["n_selected"],
                     "thesis_model": tn or "", "thesis_err": THESIS_TABLE_33.get(tn) if tn else None})
    report.table("table33", rows, [
        rp.Col("model", "model"), rp.Col("err_data", "averaged error (mm)", ".3f"), rp.Col("max_err_data", "max error (mm)", ".3f"),
        rp.Col("n_data", "data points"), rp.Col("err_patch", "patch vs mesh (mm)", ".3f"), rp.Col("n_vertices", "vertices in hull"),
        rp.Col("thesis_model", "thesis model", ref=True), rp.Col("thesis_err", "thesis averaged error (mm)", ".3f", ref=True),
    ], caption="Thesis Table 3.3 in full, for reference: " + ", ".join(f"{k} {v}" for k, v in THESIS_TABLE_33.items()) + " mm.")
    report.text("Note: the recovered contacts of the ball tip leave the sampling plane by 0.1-0.5 mm where the "
                "surface slopes across it (the ball touches beside the plane); the estimator projects the contacts "
                "back into their plane.")
    report_failures(report, results, "t33-", "Table 3.3 scenes that failed")
    return {"rows": len(rows)}
