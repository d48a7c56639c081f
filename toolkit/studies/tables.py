"""The thesis's Tables 3.1-3.3: the bottle neck (and the YCB mustard bottle), the
fruit and stone shapes, and the sampled data against the scanned model."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..geometry import as_unit3, to_global
from ..jets import osculating_jet
from ..mesh import BUILTIN_PREFIX, Mesh
from ..execution.tasks import Task
from ..scene import Scene, validate_scene, verify_azimuths
from ..truth import LibiglSettings, crop_mesh, mesh_index
from .common import (
    BOTTLE, BUILTIN_SHAPES, THESIS_ESTIMATOR, Config, MUSTARD, Shape, _mesh, available_scans, median_of,
    ok_results, report_failures, scene_for, scene_task, slug, study_task,
)


#: Opens each table's section: which estimator its numbers come from.
ESTIMATOR_TEXT = ("Estimator: the thesis's own (per-curve local fits, Meusnier and Euler; estimate.estimator = "
                  "\"per-curve\" in the scene files), so the numbers compare with the thesis's; the toolkit's default "
                  "joint fit is compared with it in the estimator comparison.")

#: Thesis Table 3.1 (real plastic bottle), reference values shown beside ours. The thesis
#: lists the curvatures as "-0.0424, 0.0172" (k2 first); here they are in our order k1 >= k2.
THESIS_TABLE_31 = {
    "plain": {"k1": 0.0172, "k2": -0.0424, "tagc": 16.3026, "err_data": 0.0459, "err_verify": 13.0042},
    "regularised": {"k1": 0.0172, "k2": -0.0424, "tagc": 0.0083, "err_data": 0.0838, "err_verify": 0.0826},
    "other": {"k1": 0.0179, "k2": -0.0463, "tagc": 0.0026, "err_data": 0.1078, "err_verify": 0.1574},
}
#: Thesis Table 3.3 (sampled data against the scanned model), mm.
THESIS_TABLE_33 = {"Pear": 0.153, "Stone": 0.169, "Monkey": 0.367, "Fish": 0.197, "Dog": 0.171}

#: An estimate and libigl "disagree" on a scan when a curvature differs by more than this
#: fraction of libigl's value; the mesh-jet evidence is then printed (Table 3.2).
SCAN_DISAGREEMENT = 0.2
#: Degree of the osculating jets fitted to the mesh vertices around a scan's reference point
#: (cubic, as the README's mustard-shoulder example).
MESH_JET_DEGREE = 3
#: Fewest crop vertices a mesh jet is fitted to: three per coefficient (fewer leave it
#: under-determined or ruled by a few vertices; the jet is then not reported).
MESH_JET_MIN_VERTICES = 3 * (MESH_JET_DEGREE + 1) * (MESH_JET_DEGREE + 2) // 2


# ----------------------------------------------------------------------------- scans


def _scene_mesh(sc: Scene) -> Mesh:
    """The mesh of a validated scene ``sc``, through the cache of :mod:`.common`."""
    m = sc["mesh"]
    return _mesh(m["path"], str(m["units"]), float(m["resolution_mm"]), float(m["noise_mm"]), int(m["noise_seed"]))


def mesh_jets(scene: dict[str, Any], point_mm: np.ndarray) -> list[dict[str, Any]]:
    """Osculating jets (degree :data:`MESH_JET_DEGREE`) fitted to the mesh's own vertices
    around ``point_mm``, at two radii: the scene's curve half length and half of it.

    The vertices are those of :func:`toolkit.truth.crop_mesh` (the sheet at the point, within
    the radius): the evidence of which neighbourhood scale an estimate or libigl measures.

    Parameters
    ----------
    scene : dict
        A scene in the :mod:`toolkit.scene` schema (its mesh is loaded through the cache of
        :mod:`.common`).
    point_mm : (3,) float
        The snapped reference point, mm.

    Returns
    -------
    list of dict
        Per radius: ``radius_mm``, ``n_vertices``, ``k1``, ``k2`` (1/mm, toolkit convention;
        None with fewer than :data:`MESH_JET_MIN_VERTICES` vertices).
    """
    sc = validate_scene(scene, "<study scene>")
    mesh = _scene_mesh(sc)
    p = np.asarray(point_mm, float)
    outward = -as_unit3(sc["reference"]["approach"], "reference.approach")
    half = float(sc["sampling"]["half_length_mm"])
    out = []
    for radius in (half, half / 2):
        v, _ = crop_mesh(mesh.vertices, mesh.faces, p, radius, index=mesh_index(mesh))
        j = osculating_jet(v, p, outward, MESH_JET_DEGREE) if len(v) >= MESH_JET_MIN_VERTICES else {"k1": None, "k2": None}
        out.append({"radius_mm": radius, "n_vertices": len(v), "k1": j["k1"], "k2": j["k2"]})
    return out


def scan_task(scene: dict[str, Any], options: dict[str, Any] | None = None, label: str = "") -> dict[str, Any]:
    """Task of Tables 3.1 and 3.2: :func:`~.common.scene_task`, and on a scan (no exact
    truth) the :func:`mesh_jets` evidence under ``mesh_jets``."""
    out = scene_task(scene, options, label)
    if out["status"] == "ok" and not scene["mesh"]["path"].startswith(BUILTIN_PREFIX):
        out["mesh_jets"] = mesh_jets(scene, out["reference_point_mm"])
    return out


def _scan_task(key: str, scene: dict[str, Any], options: dict[str, Any], label: str) -> Task:
    return Task(key, "toolkit.studies.tables:scan_task", {"scene": scene, "options": options, "label": label})


def _rel(a: float, b: float) -> float:
    """``|a - b|`` relative to ``|b|``."""
    return abs(a - b) / max(abs(b), 1e-300)


def scan_disagreement(r: dict[str, Any]) -> str | None:
    """A paragraph on a scan whose estimate and libigl differ by more than
    :data:`SCAN_DISAGREEMENT` in some curvature (None when they agree, or for a built-in):
    the numbers, the mesh jets at two radii and which scale each one measures."""
    lg, est, jets = r["truth"]["libigl"], r["estimate"], r.get("mesh_jets")
    if r["truth"]["exact"] is not None or lg is None or not jets:
        return None
    off = [k for k in ("k1", "k2") if _rel(est[k], lg[k]) > SCAN_DISAGREEMENT]
    if not off:
        return None
    hood = LibiglSettings().radius * r["mesh"]["edge_mm"]
    fitted = [j for j in jets if j["k1"] is not None]
    said = [f"within {j['radius_mm']:g} mm" + (" (the curves' half length)" if i == 0 else "")
            + f", {j['n_vertices']} vertices, "
            + (f"gives ({j['k1']:.4f}, {j['k2']:.4f})" if j["k1"] is not None else "cannot be fitted")
            for i, j in enumerate(jets)]
    text = [f"**{r['label']}**: the estimate (k1, k2) = ({est['k1']:.4f} +- {est['k1_std']:.4f}, "
            f"{est['k2']:.4f} +- {est['k2_std']:.4f}) 1/mm against libigl's ({lg['k1']:.4f}, {lg['k2']:.4f}) "
            "(" + ", ".join(f"{k} {100 * _rel(est[k], lg[k]):.0f} % off" for k in off) + "). A cubic jet fitted to "
            f"the mesh's vertices {'; '.join(said)} (a jet needs at least {MESH_JET_MIN_VERTICES}); libigl's "
            f"{LibiglSettings().radius}-ring neighbourhood reaches about {hood:.1f} mm (mean edge "
            f"{r['mesh']['edge_mm']:.2f} mm)."]
    for k in off:
        agrees = {name: bool(fitted) and all(_rel(v, j[k]) <= SCAN_DISAGREEMENT for j in fitted)
                  for name, v in (("est", est[k]), ("lg", lg[k]))}
        if abs(est[k] - lg[k]) <= 2 * est[f"{k}_std"]:
            text.append(f"For {k} the difference ({est[k] - lg[k]:+.4f}) is within twice the estimate's own standard "
                        f"error: not significant at this noise.")
        elif len(fitted) == 2 and _rel(fitted[1][k], fitted[0][k]) > SCAN_DISAGREEMENT:
            big, small = fitted
            e, g = (min(fitted, key=lambda j: abs(v - j[k])) for v in (est[k], lg[k]))
            text.append(f"For {k} the mesh's curvature changes with the scale ({small[k]:.4f} within "
                        f"{small['radius_mm']:g} mm, {big[k]:.4f} within {big['radius_mm']:g} mm): the estimate is "
                        f"nearest the jet within {e['radius_mm']:g} mm ({100 * _rel(est[k], e[k]):.0f} % off it), libigl "
                        f"the one within {g['radius_mm']:g} mm ({100 * _rel(lg[k], g[k]):.0f} % off)"
                        + ("; they see the same surface at different scales." if e is not g else "."))
        elif agrees["est"] and not agrees["lg"]:
            where = "both radii" if len(fitted) == 2 else f"{fitted[0]['radius_mm']:g} mm"
            text.append(f"For {k} the mesh agrees with the estimate at {where}: the estimate measures the surface at "
                        f"the curves' scale; libigl's value belongs to its own neighbourhood (about {hood:.1f} mm), "
                        "which the jets do not reproduce.")
        elif agrees["lg"] and not agrees["est"]:
            text.append(f"For {k} the mesh agrees with libigl: the estimate is off.")
        else:
            text.append(f"For {k} neither the estimate nor libigl agrees with the mesh jets within "
                        f"{100 * SCAN_DISAGREEMENT:.0f} %: not resolved here.")
    return " ".join(text)


# ----------------------------------------------------------------------------- Table 3.1

#: Table 3.1 sampling: three 19-point curves over +-12 mm, nine verification curves. The row
#: "other" is a scene of its own: its data planes are the verification planes ``other``
#: (0-based) of the main scene, untilted, and its verification curves nine further planes.
T31 = {"azimuths": (10.0, 70.0, 130.0), "tilts": (4.0, -6.0, 8.0), "points": 19, "verify": 9, "noise_mm": 0.05,
       "other": (1, 4, 7)}


def t31_other_azimuths() -> tuple[float, ...]:
    """Azimuths (deg) of the "other triple"'s data planes: Table 3.1's verification planes
    :data:`T31` ``["other"]`` (40, 100 and 160 deg)."""
    ver = verify_azimuths(list(T31["azimuths"]), T31["verify"])
    return tuple(ver[i] for i in T31["other"])


def table31_scene(shape: Shape, cfg: Config, seed: int, other: bool = False) -> dict[str, Any]:
    """Table 3.1's scene for ``shape`` and noise ``seed``; with ``other`` the "other triple"
    (data planes :func:`t31_other_azimuths`, untilted; nine verification planes spread
    between them; the same noise, seed and curve length)."""
    az, tilts = (t31_other_azimuths(), None) if other else (T31["azimuths"], T31["tilts"])
    return scene_for(shape, cfg.folder, azimuths=az, tilts=tilts, half_length_mm=shape.half_length_mm,
                     points_per_curve=T31["points"], verify_curves=T31["verify"], noise_mm=T31["noise_mm"],
                     seed=seed, resolution_mm=1.0, estimator=THESIS_ESTIMATOR)


def _t31_shapes(cfg: Config) -> list[Shape]:
    return [BOTTLE] + ([MUSTARD] if cfg.folder and (cfg.folder / MUSTARD.mesh).is_file() else [])


def table31_tasks(cfg: Config) -> list[Task]:
    """Per shape and seed ``s``: ``t31-<shape>-s<s>`` (rows plain and regularised; figures
    and validation for seed 1) and ``t31-<shape>-other-s<s>`` (row other)."""
    tasks = []
    for shape in _t31_shapes(cfg):
        for seed in range(1, cfg.seeds + 1):
            opts = {"jets": False, "validation": seed == 1, "geometry": seed == 1}
            tasks.append(_scan_task(f"t31-{slug(shape.name)}-s{seed}", table31_scene(shape, cfg, seed), opts, shape.name))
            tasks.append(study_task(f"t31-{slug(shape.name)}-other-s{seed}", table31_scene(shape, cfg, seed, other=True),
                                    {"jets": False, "libigl": False, "validation": False}, shape.name))
    return tasks


#: Per-patch numbers of Table 3.1 (medians in the table, every seed in the per-seed data).
T31_METRICS = ("tagc", "err_data", "err_verify", "err_verify_inside", "err_verify_outside", "n_verify_inside",
               "n_verify_outside", "err_truth")


def _t31_row(runs: list[dict], row: str, label: str) -> dict[str, Any]:
    """One Table 3.1 row: medians over the seeds' results ``runs`` of patch ``row``."""
    pt = [r["patches"]["regularised" if row == "other" else row] for r in runs]
    th = THESIS_TABLE_31[row]
    out = {"patch": label, **{k: median_of([r["estimate"][k] for r in runs]) for k in ("k1", "k1_std", "k2", "k2_std")}}
    for m in T31_METRICS:
        out[m] = median_of([p[m] for p in pt])
    out["err_verify_max"] = max(p["err_verify"] for p in pt)
    out.update({f"thesis_{k}": v for k, v in th.items()})
    return out


def build_table31(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    """Table 3.1 per shape (bottle neck; the mustard bottle when its scan is there): the rows
    plain, regularised and other, the curvature spread over seeds, per-seed data and the
    seed-1 figures. Returns ``{shape: {...}, "findings": [str, ...]}``."""
    from .. import report as rp

    other_az = ", ".join(f"{a:g}" for a in t31_other_azimuths())
    report.section("Table 3.1: the bottle neck, plain against regularised patch",
                   f"{ESTIMATOR_TEXT} Three 19-point data curves over +-12 mm (+-7 mm on the mustard bottle, whose neck is smaller) "
                   "through a hyperbolic point of a bottle neck "
                   f"(sensor noise sigma {T31['noise_mm']} mm), nine 19-point verification curves through the same "
                   "point. Rows as in the thesis: the plain least-squares patch (3.4), the regularised patch (3.8) with "
                   "lambda = 0.3, and a regularised patch from three other curves. That row is a scene of its own "
                   f"(scenes/t31-<shape>-other-s<seed>.toml): its data planes are the main scene's verification planes "
                   f"at azimuths {other_az} deg (untilted), and it is verified on nine further planes through the same "
                   "point (the thesis verified it on the remaining nine of its curves), with the same noise and seeds. "
                   f"Our values are medians over {cfg.seeds} noise realisations (seeds 1-{cfg.seeds}); k1 std and k2 std "
                   "are the estimate's own standard errors. The verification error is shown over all points (the "
                   "thesis's err. verify is over all points of its nine curves: compare with that column), and split "
                   "into the points whose tangent-plane projection lies inside the patch domain (interpolation) and "
                   "those outside it (extrapolation). The column 'err. vs true surface', which the thesis could not "
                   "measure, is the error of the patch against the noise-free surface along the verification planes, "
                   "inside the domain. Thesis values (a real plastic bottle) are reference values, not targets: its "
                   "bottle differs from ours.")
    summary: dict[str, Any] = {"findings": []}
    for shape in _t31_shapes(cfg):
        s = slug(shape.name)
        runs, others = ok_results(results, f"t31-{s}-s"), ok_results(results, f"t31-{s}-other-s")
        if not runs:
            continue
        scan = runs[0]["truth"]["exact"] is None
        truth = runs[0]["truth"]["libigl"] if scan else runs[0]["truth"]["exact"]
        rows = [_t31_row(runs, "plain", "plain least squares (Fig. 3.4 b)"),
                _t31_row(runs, "regularised", "regularised, lambda 0.3 (Fig. 3.6)")]
        if others:
            rows.append(_t31_row(others, "other", "other triple of curves, lambda 0.3 (own scene)"))
        n_fit, n_ver = runs[0]["patches"]["plain"]["n_fit"], runs[0]["patches"]["plain"]["n_verify"]
        src = ("libigl's curvatures on the mesh (a scan: no exact truth; libigl's quadric fit over its "
               f"{LibiglSettings().radius}-ring neighbourhood, not a truth; 'true surface' is the mesh)") if scan \
            else "exact curvatures"
        report.table(
            f"table31_{s}", rows,
            [rp.Col("patch", "reconstructed patch"), rp.Col("k1", "k1 (1/mm)", ".4f"), rp.Col("k1_std", "k1 std (1/mm)", ".4f"),
             rp.Col("k2", "k2 (1/mm)", ".4f"), rp.Col("k2_std", "k2 std (1/mm)", ".4f"),
             rp.Col("tagc", "TAGC (dimensionless)", ".4f"), rp.Col("err_data", f"err. data, {n_fit} pts (mm)", ".4f"),
             rp.Col("err_verify", f"err. verify, all {n_ver} pts (mm)", ".4f"),
             rp.Col("err_verify_inside", "err. verify, inside domain (mm)", ".4f"),
             rp.Col("err_verify_outside", "err. verify, outside domain (mm)", ".4f"),
             rp.Col("n_verify_outside", "verify pts outside (count)", ".0f"),
             rp.Col("err_verify_max", "err. verify all, worst seed (mm)", ".4f"),
             rp.Col("err_truth", "err. vs true surface (mm)", ".4f"),
             rp.Col("thesis_k1", "thesis k1 (1/mm)", ".4f", ref=True), rp.Col("thesis_k2", "thesis k2 (1/mm)", ".4f", ref=True),
             rp.Col("thesis_tagc", "thesis TAGC (dimensionless)", ".4f", ref=True),
             rp.Col("thesis_err_data", "thesis err. data (mm)", ".4f", ref=True),
             rp.Col("thesis_err_verify", "thesis err. verify, all pts (mm)", ".4f", ref=True)],
            caption=f"{shape.name} ({runs[0]['mesh']['name']}, {runs[0]['mesh']['faces']} faces); "
                    f"{src}: k1 = {truth['k1']:.4f}, k2 = {truth['k2']:.4f} 1/mm. The thesis's err. verify compares "
                    "with our 'all pts' column. k1 >= k2 (toolkit convention): the thesis lists its curvatures the "
                    "other way round ('-0.0424, 0.0172'), shown here reordered. Row 'other' is its own scene "
                    f"(t31-{s}-other-s<seed>: data planes at azimuths {other_az} deg, untilted; nine other verification "
                    "planes through the same point), so its k1, k2 are its own estimate's.",
        )
        curv_rows = []
        for label, rr in (("data curves of rows plain, regularised", runs), ("data curves of row other", others)):
            if rr:
                k1, k2 = [r["estimate"]["k1"] for r in rr], [r["estimate"]["k2"] for r in rr]
                curv_rows.append({"curves": label, "seeds": len(rr), "k1": median_of(k1), "k1_min": min(k1),
                                  "k1_max": max(k1), "k2": median_of(k2), "k2_min": min(k2), "k2_max": max(k2),
                                  "k1_truth": truth["k1"], "k2_truth": truth["k2"]})
        report.table(
            f"table31_{s}_spread", curv_rows,
            [rp.Col("curves", "estimate from"), rp.Col("seeds", "seeds (count)"), rp.Col("k1", "k1 median (1/mm)", ".4f"),
             rp.Col("k1_min", "k1 min (1/mm)", ".4f"), rp.Col("k1_max", "k1 max (1/mm)", ".4f"),
             rp.Col("k2", "k2 median (1/mm)", ".4f"), rp.Col("k2_min", "k2 min (1/mm)", ".4f"),
             rp.Col("k2_max", "k2 max (1/mm)", ".4f"),
             rp.Col("k1_truth", f"{'libigl' if scan else 'exact'} k1 (1/mm)", ".4f"),
             rp.Col("k2_truth", f"{'libigl' if scan else 'exact'} k2 (1/mm)", ".4f")],
            caption=f"{shape.name}: the spread of the estimated curvatures over the {len(runs)} noise realisations "
                    "(the medians above hide it).")
        if scan:  # the estimate's medians against libigl, with the mesh's own jets
            med = {k: rows[0][k] for k in ("k1", "k1_std", "k2", "k2_std")}
            note = scan_disagreement({**runs[0], "estimate": med, "label": f"{shape.name} (medians over {len(runs)} seeds)"})
            if note:
                report.text(note)
        by_seed = {r["scene"]["sensor"]["seed"]: r for r in others}
        per_seed = []
        for r in runs:
            seed = r["scene"]["sensor"]["seed"]
            o = by_seed.get(seed)
            rec = {"seed": seed, "k1": r["estimate"]["k1"], "k2": r["estimate"]["k2"],
                   "other_k1": o["estimate"]["k1"] if o else None, "other_k2": o["estimate"]["k2"] if o else None}
            for row, res, patch in (("plain", r, "plain"), ("regularised", r, "regularised"), ("other", o, "regularised")):
                if res is not None:
                    rec.update({f"{row}_{m}": res["patches"][patch][m] for m in T31_METRICS})
            per_seed.append(rec)
        report.data(f"table31_{s}_per_seed", per_seed)
        plain, reg = rows[0], rows[1]
        summary[shape.name] = {"plain_verify": plain["err_verify"], "regularised_verify": reg["err_verify"],
                               "plain_tagc": plain["tagc"], "regularised_tagc": reg["tagc"],
                               "regularised_verify_inside": reg["err_verify_inside"],
                               "regularised_verify_outside": reg["err_verify_outside"]}
        summary["findings"] += _t31_findings(shape.name, rows, n_ver)
        geo = next((r["geometry"] for r in runs if "geometry" in r), None)
        if geo is not None:
            seed = f"seed 1 of {len(runs)} (geometry is stored for seed 1 only; the table gives the medians)"
            report.figure(f"fig34_36_{s}", rp.fig_patches_with_curves(geo, shape.name),
                          f"{shape.name}, {seed}: the plain patch (left, like thesis Fig. 3.4 b) folds between the data "
                          "curves (red); the regularised patch (right, Fig. 3.6) follows the verification curves (black).")
            report.figure(f"fig38_{s}", rp.fig_tangent_projection(geo, shape.name),
                          f"{shape.name}, {seed}: mesh vertices (grey) and data curves (red) projected onto the tangent "
                          "plane in the Darboux frame, with the convex hull that selects the vertices (like thesis Fig. 3.8).")
            report.figure(f"fig39_{s}", rp.fig_patch_over_mesh(geo, shape.name),
                          f"{shape.name}, {seed}: the regularised patch (colour) over the mesh (grey wireframe), two "
                          "views (like thesis Fig. 3.9); the colour bar gives the patch's height above the mesh.")
    report_failures(report, results, "t31-", "Table 3.1 scenes that failed")
    return summary


def _t31_findings(name: str, rows: list[dict], n_verify: int) -> list[str]:
    """Table 3.1's findings for one shape, in words with their numbers."""
    plain, reg = rows[0], rows[1]

    def split(r: dict) -> str:
        return (f"{r['err_verify_inside']:.3f} mm inside the patch domain and "
                + ("no point outside" if r["err_verify_outside"] is None
                   else f"{r['err_verify_outside']:.3f} mm at the {r['n_verify_outside']:.0f} points outside it"))

    out = [f"Table 3.1, {name}: the regularised patch's verification error is {reg['err_verify']:.4f} mm over all "
           f"{n_verify} points (thesis {reg['thesis_err_verify']} mm), {split(reg)}; the plain patch's is "
           f"{plain['err_verify']:.4f} mm (thesis {plain['thesis_err_verify']} mm), {split(plain)}.",
           f"Table 3.1, {name}: regularising lowers the TAGC from {plain['tagc']:.3f} to {reg['tagc']:.3f} "
           f"(thesis {plain['thesis_tagc']} to {reg['thesis_tagc']}), at the price of a data error of "
           f"{reg['err_data']:.4f} mm instead of {plain['err_data']:.4f} mm."]
    if len(rows) > 2:
        o = rows[2]
        out.append(f"Table 3.1, {name}: from three other curves (its own scene) the regularised patch has TAGC "
                   f"{o['tagc']:.4f}, data error {o['err_data']:.4f} mm and verification error {o['err_verify']:.4f} mm "
                   f"(thesis {o['thesis_tagc']}, {o['thesis_err_data']} and {o['thesis_err_verify']} mm).")
    return out


# ----------------------------------------------------------------------------- Tables 3.2, 3.3


def _shapes(cfg: Config) -> list[Shape]:
    return list(BUILTIN_SHAPES) + available_scans(cfg.folder)


def table32_tasks(cfg: Config) -> list[Task]:
    tasks = []
    for shape in _shapes(cfg):
        scene = scene_for(shape, cfg.folder, tilts=shape.tilts, verify_curves=3, noise_mm=0.02, seed=1,
                          estimator=THESIS_ESTIMATOR)
        tasks.append(_scan_task(f"t32-{slug(shape.name)}", scene, {"validation": True, "geometry": True}, shape.name))
    return tasks


def build_table32(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    """Table 3.2 (one row per shape), the disagreements between estimate and libigl on scans,
    the overview, direction and patch figures. Returns ``{"rows", "findings"}``."""
    from .. import report as rp

    runs = ok_results(results, "t32-")
    report.section("Table 3.2: patches on different shapes",
                   f"{ESTIMATOR_TEXT} Three 41-point data curves (planes 60 deg apart, tilted 0/10/-10 deg, sensor noise 0.02 mm) and "
                   "three extra curves through the same point for verification, as in the thesis. Beyond the "
                   "thesis's columns: the estimate's own standard errors (k1 std, k2 std), the exact principal "
                   "curvatures of the built-in analytic meshes, libigl's on the mesh (on a scan the only reference, "
                   "and not a truth: it measures its own ring neighbourhood), the relative curvature error "
                   "max|dk|/max|k| against the exact values or, on scans, against libigl, the normal error, and the "
                   "patch's error against the noise-free surface. (The thesis's own Table 3.2 survives only as "
                   "pictures; no reference values are shown.)")
    rows = []
    for r in runs:
        exact, lg = r["truth"]["exact"], r["truth"]["libigl"]
        err = r["errors"]["vs_exact"] or r["errors"]["vs_libigl"]
        pr = r["patches"]["regularised"]
        rows.append({
            "shape": r["label"], "truth": "exact" if exact else "libigl",
            "k1": r["estimate"]["k1"], "k1_std": r["estimate"]["k1_std"],
            "k2": r["estimate"]["k2"], "k2_std": r["estimate"]["k2_std"],
            "k1_exact": exact["k1"] if exact else None, "k2_exact": exact["k2"] if exact else None,
            "k1_libigl": lg["k1"] if lg else None, "k2_libigl": lg["k2"] if lg else None,
            "rel": err["rel"], "normal_deg": err["normal_deg"], "tagc": pr["tagc"],
            "err_data": pr["err_data"], "err_verify": pr["err_verify"], "err_truth": pr["err_truth"],
            "plain_err_verify": r["patches"]["plain"]["err_verify"],
            "mesh_patch": r["validation"]["error_height_mm"],
        })
    report.table("table32", rows, [
        rp.Col("shape", "shape"), rp.Col("k1", "k1 (1/mm)", ".4f"), rp.Col("k1_std", "k1 std (1/mm)", ".4f"),
        rp.Col("k2", "k2 (1/mm)", ".4f"), rp.Col("k2_std", "k2 std (1/mm)", ".4f"),
        rp.Col("k1_exact", "exact k1 (1/mm)", ".4f"), rp.Col("k2_exact", "exact k2 (1/mm)", ".4f"),
        rp.Col("k1_libigl", "libigl k1 (1/mm)", ".4f"), rp.Col("k2_libigl", "libigl k2 (1/mm)", ".4f"),
        rp.Col("truth", "compared with: exact or libigl"), rp.Col("rel", "rel. curv. error (dimensionless)", ".3f"),
        rp.Col("normal_deg", "normal err. (deg)", ".2f"),
        rp.Col("tagc", "TAGC (dimensionless)", ".4f"), rp.Col("err_data", "fit err. original (mm)", ".4f"),
        rp.Col("err_verify", "fit err. extra (mm)", ".4f"), rp.Col("plain_err_verify", "plain: fit err. extra (mm)", ".4f"),
        rp.Col("err_truth", "err. vs true surface (mm)", ".4f"), rp.Col("mesh_patch", "patch vs mesh (mm)", ".4f"),
    ], caption="Regularised patches (lambda = 0.3, degree 4). 'plain: fit err. extra' is the plain least-squares "
               "patch's error on the same extra curves, for comparison. On scans the errors are against libigl, "
               "which is not a truth (see the paragraphs below), and 'true surface' is the mesh.")
    notes = [t for t in (scan_disagreement(r) for r in runs) if t]
    if notes:
        report.text(f"Scans where the estimate and libigl differ by more than {100 * SCAN_DISAGREEMENT:.0f} % in a "
                    "curvature, with the mesh's own curvature at two neighbourhood scales:")
        for t in notes:
            report.text(t)
    panels = [_overview_panel(r) for r in runs if "geometry" in r]
    if panels:
        report.figure("overview_t32", rp.fig_object_overview(panels),
                      "Every Table 3.2 object whole (a shaded view from its approach side, mesh downsampled): the "
                      "reference point (yellow) and the three data curves (red), like the first column of thesis "
                      "Table 3.2 and its Figure 3.7.")
    with_dirs = [r for r in runs if "geometry" in r and (r["geometry"].get("true_d1") is not None or r["geometry"].get("libigl_d1") is not None)]
    if with_dirs:
        report.figure("directions", rp.fig_directions(with_dirs),
                      "Estimated (solid) against reference (dashed; exact for built-ins, libigl for scans) principal "
                      "directions d1 (blue) and d2 (orange) in the tangent plane, with the data curves' projections (grey).")
    for name in ("pebble", "pear", "stone flake"):  # thesis Fig. 3.9: a pebble, a fruit, a stone
        r = next((r for r in runs if r["label"] == name and "geometry" in r), None)
        if r is not None:
            report.figure(f"fig39_{slug(name)}", rp.fig_patch_over_mesh(r["geometry"], name),
                          f"{name}: the regularised patch over the mesh, two views (like thesis Fig. 3.9).")
    report_failures(report, results, "t32-", "Table 3.2 scenes that failed")
    return {"rows": len(rows), "findings": _t32_findings(rows, len(notes))}


def _overview_panel(r: dict[str, Any]) -> dict[str, Any]:
    """What :func:`toolkit.report.fig_object_overview` draws for one Table 3.2 result: the
    whole mesh (cached load), the point and the data curves in world coordinates (mm)."""
    mesh = _scene_mesh(validate_scene(r["scene"], "<study scene>"))
    frame = np.asarray(r["geometry"]["frame"], float)
    return {"name": r["label"], "vertices": mesh.vertices, "faces": mesh.faces,
            "point": np.asarray(r["reference_point_mm"], float),
            "curves": [to_global(frame, c) for c in r["geometry"]["data"]],
            "approach": np.asarray(r["scene"]["reference"]["approach"], float)}


def _t32_findings(rows: list[dict], n_disagree: int) -> list[str]:
    """Table 3.2's findings in words, with their numbers."""
    exact = [r for r in rows if r["truth"] == "exact"]
    scans = [r for r in rows if r["truth"] == "libigl"]
    out = []
    if exact:
        worst = max(exact, key=lambda r: r["rel"])
        out.append(f"Table 3.2: on the {len(exact)} built-in shapes with exact curvatures the relative curvature error "
                   f"is at most {worst['rel']:.3f} ({worst['shape']}) and the normal error at most "
                   f"{max(r['normal_deg'] for r in exact):.2f} deg; the regularised patch's error on the extra curves "
                   f"is {min(r['err_verify'] for r in exact):.3f}-{max(r['err_verify'] for r in exact):.3f} mm.")
    if scans:
        out.append(f"Table 3.2: on {len(scans)} scans libigl is the only reference and not a truth; the estimate "
                   f"and libigl differ by more than {100 * SCAN_DISAGREEMENT:.0f} % in a curvature on {n_disagree} of "
                   "them, discussed with the mesh's own jets at two radii below the table.")
    return out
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
                              seed=7, sensor={**T33_SENSOR, "noise_mm": noise}, estimator=THESIS_ESTIMATOR)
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
                   f"{ESTIMATOR_TEXT} Section 3.4.1: mesh vertices and the three data curves in the estimated Darboux frame, the "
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
