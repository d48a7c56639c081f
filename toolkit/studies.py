"""Study definitions: the thesis's Tables 3.1-3.3, an estimator comparison, the
speed/accuracy trade and the stability study.

Each study is a list of :class:`toolkit.runner.Task` (one per scene: the scene itself is a
dict in the schema of :mod:`toolkit.scene`, so every scene can also be written out as TOML and
run with ``touchpatch run``) and a ``build_*`` function that turns the finished results into
report sections (:mod:`toolkit.report`). :func:`run_studies` runs the tasks of several studies
in one resumable pool and writes one report folder ``reports/<timestamp>-<name>/``.

The per-scene pipeline (:func:`simulate`) is the one of :func:`toolkit.scene.run_scene`
(mesh -> sensor -> curves -> estimate -> plain and regularised patch -> truth), with the
extras a study needs: forced fit settings, patch minimiser options, osculating-jet baselines,
noise-free truth curves for the patch error, and the geometry the figures draw.

Units: mm and 1/mm throughout (toolkit sign convention: convex is negative).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import functools
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from . import analytic
from .curves import DataCurve
from .estimate import estimate_curvature
from .geometry import orthonormal_basis, unit
from .jets import osculating_jet
from .mesh import BUILTIN_PREFIX, Mesh, builtin_mesh, builtin_surface, bottle_profile, load_mesh
from .patch import fit_patch
from .runner import THREADS_ENV, FolderBusy, Task, folder_lock, run_tasks, write_json
from .scene import SceneRun, run_pipeline, scene_toml, sensor_effects, validate_scene, verify_azimuths
from .sensing import RaycastSensor, SensingError, planes_from_angles
from .truth import exact_truth

HERE = Path(__file__).resolve().parents[1]
#: Where the real scans are looked for when no folder is given: ``../shared/meshes`` beside
#: the project, or ``$TOUCHPATCH_MESHES``.
DEFAULT_MESHES = HERE.parent / "shared" / "meshes"
#: Where report folders go by default.
DEFAULT_REPORTS = HERE / "reports"

#: Thesis Table 3.1 (real plastic bottle), reference values shown beside ours.
THESIS_TABLE_31 = {
    "plain": {"k": "-0.0424, 0.0172", "tagc": 16.3026, "err_data": 0.0459, "err_verify": 13.0042},
    "regularised": {"k": "same as above", "tagc": 0.0083, "err_data": 0.0838, "err_verify": 0.0826},
    "other": {"k": "-0.0463, 0.0179", "tagc": 0.0026, "err_data": 0.1078, "err_verify": 0.1574},
}
#: Thesis Table 3.3 (sampled data against the scanned model), mm.
THESIS_TABLE_33 = {"Pear": 0.153, "Stone": 0.169, "Monkey": 0.367, "Fish": 0.197, "Dog": 0.171}


# ----------------------------------------------------------------------------- shapes


@dataclass(frozen=True)
class Shape:
    """A mesh and a reference point on it for the studies.

    Attributes
    ----------
    name : str
        Label in the tables.
    mesh : str
        ``"builtin:NAME"`` or a file name inside the meshes folder.
    units : str
        Mesh file units (``"mm"``, ``"m"``).
    point_mm : (3,) tuple
        Near the surface, mm (snapped onto it along the approach).
    approach : (3,) tuple
        Probe direction.
    half_length_mm : float
        Half length of each data curve, mm.
    standoff_mm : float or None
        How far behind each sample the ray starts (small for points seen from inside a hole).
    thesis_name : str or None
        The thesis model this stands for in Table 3.3.
    tilts : (3,) tuple
        Tilts of the three data planes, deg (Tables 3.2, 3.3).
    """

    name: str
    mesh: str
    units: str = "mm"
    point_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    approach: tuple[float, float, float] = (0.0, 0.0, -1.0)
    half_length_mm: float = 10.0
    standoff_mm: float | None = None
    thesis_name: str | None = None
    tilts: tuple[float, float, float] = (0.0, 10.0, -10.0)

    @property
    def builtin(self) -> bool:
        return self.mesh.startswith(BUILTIN_PREFIX)


BUILTIN_SHAPES: tuple[Shape, ...] = (
    Shape("ellipsoid", "builtin:ellipsoid", point_mm=(8.0, 5.0, 25.0), approach=(0, 0, -1)),
    Shape("torus (outer)", "builtin:torus", point_mm=(60.0, 0.0, 4.0), approach=(-1, 0, 0)),
    Shape("torus (inner)", "builtin:torus", point_mm=(25.0, 0.0, 3.0), approach=(1, 0, 0), half_length_mm=6.0, standoff_mm=15.0),
    Shape("pebble", "builtin:pebble", point_mm=(6.0, -4.0, 20.0), approach=(0, 0, -1)),
    Shape("saddle", "builtin:saddle", point_mm=(2.0, 1.0, 10.0), approach=(0, 0, -1)),
    Shape("bottle neck", "builtin:bottle", point_mm=(30.0, 0.0, 0.0), approach=(-1, 0, 0), half_length_mm=12.0),
)

#: Real scans of ``../shared/meshes`` and a reference point on each (chosen once by hand
#: where the surface is smooth at the scale of the curves).
SCAN_SHAPES: tuple[Shape, ...] = (
    Shape("pear", "016_pear_nontextured.ply", "m", (-35.0, 20.0, 80.0), (0, 0, -1), 10.0, thesis_name="Pear"),
    Shape("stone flake", "demoFlake1.ply", "mm", (-30.0, 0.0, 470.0), (1, 0, 0), 5.0, thesis_name="Stone"),
    Shape("apple", "013_apple_nontextured.ply", "m", (-15.0, -3.75, 90.0), (0, 0, -1), 10.0),
    Shape("lemon", "014_lemon_nontextured.ply", "m", (-10.6, 21.6, 80.0), (0, 0, -1), 10.0),
    Shape("orange", "017_orange_nontextured.ply", "m", (3.0, -18.4, 90.0), (0, 0, -1), 10.0),
    Shape("bunny", "stanford-bunny.obj", "m", (-20.0, 80.0, 100.0), (0, 0, -1), 10.0),
    Shape("scallop shell", "scallopPLY.ply", "mm", (5.0, -48.0, 40.0), (0, 0, -1), 8.0),
)

#: The YCB mustard bottle's neck (hyperbolic), for Table 3.1 on a real scan.
MUSTARD = Shape(
    "mustard bottle neck", "006_mustard_bottle_nontextured.ply", "m",
    (-6.6 + 0.42 * 3, -40.8 - 0.91 * 3, 160.8), (-0.42, 0.91, 0.02), 7.0,
)
"""Its neck is smaller than the thesis's bottle's: curves of +-7 mm stay on it."""
BOTTLE = BUILTIN_SHAPES[-1]


def meshes_dir(given: str | Path | None = None) -> Path | None:
    """The real-scan folder: ``given``, else ``$TOUCHPATCH_MESHES``, else ``../shared/meshes``;
    None when it does not exist (the studies then use the built-in meshes only)."""
    if given:
        if not Path(given).is_dir():
            raise ValueError(f"meshes folder not found: {given}")
        return Path(given).resolve()
    for cand in (os.environ.get("TOUCHPATCH_MESHES"), DEFAULT_MESHES):
        if cand and Path(cand).is_dir():
            return Path(cand).resolve()
    return None


def available_scans(folder: Path | None) -> list[Shape]:
    """The :data:`SCAN_SHAPES` whose file is in ``folder``."""
    if folder is None:
        return []
    return [s for s in SCAN_SHAPES if (folder / s.mesh).is_file()]


def scene_for(
    shape: Shape,
    folder: Path | None,
    *,
    azimuths: Sequence[float] = (0.0, 60.0, 120.0),
    tilts: Sequence[float] | None = (0.0, 10.0, -10.0),
    half_length_mm: float | None = None,
    points_per_curve: int = 41,
    verify_curves: int = 3,
    noise_mm: float = 0.02,
    seed: int = 1,
    resolution_mm: float = 1.5,
    tagc_weight: float = 0.3,
    sensor: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A scene dict (the :mod:`toolkit.scene` schema) for ``shape``.

    ``points_per_curve`` (odd) sets the spacing: ``2 half / (points - 1)``.
    """
    half = float(half_length_mm or shape.half_length_mm)
    if points_per_curve < 3:
        raise ValueError(f"points_per_curve must be >= 3, got {points_per_curve}")
    if shape.builtin:
        mesh: dict[str, Any] = {"path": shape.mesh, "resolution_mm": float(resolution_mm)}
        unit = 1.0
    else:
        if folder is None:
            raise ValueError(f"{shape.name}: a meshes folder is needed for {shape.mesh}")
        mesh = {"path": str(folder / shape.mesh), "units": shape.units}
        unit = {"mm": 1.0, "cm": 10.0, "m": 1000.0}[shape.units]
    sens: dict[str, Any] = {"seed": int(seed)}
    if noise_mm > 0:
        sens["noise_mm"] = float(noise_mm)
    if shape.standoff_mm is not None:
        sens["standoff_mm"] = float(shape.standoff_mm)
    sens.update(sensor or {})
    sampling: dict[str, Any] = {
        "azimuths_deg": [float(a) for a in azimuths],
        "half_length_mm": half,
        # a hair above the exact spacing so the floor in the sensor gives (points-1)/2 per side
        "spacing_mm": 2.0 * half / (points_per_curve - 1) * (1 - 1e-9),
        "verify_curves": int(verify_curves),
    }
    if tilts is not None:
        sampling["tilts_deg"] = [float(t) for t in tilts]
    return {
        "mesh": mesh,
        "reference": {"point": [float(c) / unit for c in shape.point_mm], "approach": [float(a) for a in shape.approach]},
        "sampling": sampling,
        "sensor": sens,
        "patch": {"degree": 4, "tagc_weight": float(tagc_weight)},
    }


# ----------------------------------------------------------------------------- pipeline


@functools.lru_cache(maxsize=8)
def _mesh(path: str, units: str, resolution: float, noise: float, noise_seed: int) -> Mesh:
    if path.startswith(BUILTIN_PREFIX):
        return builtin_mesh(path[len(BUILTIN_PREFIX):], resolution, noise, noise_seed)
    return load_mesh(path, units)


def _threads() -> int:
    """Open3D threads per sensor: one (scenes are small; the parallelism is across scenes)."""
    return int(os.environ.get(THREADS_ENV, "1"))


#: Stage timings are CPU seconds of the process (one thread per scene), so they do not depend
#: on what else the machine is running.
_clock = time.process_time


def _angle_deg(a: np.ndarray, b: np.ndarray, line: bool = False) -> float:
    c = float(np.clip(np.dot(unit(np.asarray(a, float)), unit(np.asarray(b, float))), -1.0, 1.0))
    if line:
        c = abs(c)
    return float(np.degrees(np.arccos(c)))


def curvature_errors(est: dict[str, Any], truth: dict[str, Any] | None) -> dict[str, Any] | None:
    """Errors of an estimate ``{k1, k2, normal, d1}`` against a truth of the same form.

    Returns ``dk1, dk2`` (1/mm), ``rel`` = ``max(|dk1|, |dk2|) / max(|k1|, |k2|)`` of the
    truth, ``normal_deg`` and ``d1_deg`` (as lines; None when the truth is within 5 % of
    umbilic, where directions mean nothing).
    """
    if truth is None or est is None:
        return None
    dk1, dk2 = est["k1"] - truth["k1"], est["k2"] - truth["k2"]
    scale = max(abs(truth["k1"]), abs(truth["k2"]), 1e-300)
    out = {"dk1": dk1, "dk2": dk2, "rel": max(abs(dk1), abs(dk2)) / scale,
           "normal_deg": _angle_deg(est["normal"], truth["normal"])}
    umb = (truth["k1"] - truth["k2"]) < 0.05 * scale
    out["d1_deg"] = None if umb or est.get("d1") is None else _angle_deg(est["d1"], truth["d1"], line=True)
    return out


def _est_dict(est) -> dict[str, Any]:
    return {
        "k1": est.k1, "k2": est.k2, "normal": est.normal, "d1": est.d1, "d2": est.d2,
        "k1_std": est.k1_std, "k2_std": est.k2_std, "umbilic": est.umbilic, "method": est.method,
        "condition": est.condition,
        "fits": [{"name": f.name, "degree": f.degree, "half_window": f.half_window, "n_used": f.n_used,
                  "noise_std": f.noise_std, "tangent_std": f.tangent_std} for f in est.curve_fits],
        "notes": list(est.notes),
    }


def _truth_dict(t) -> dict[str, Any] | None:
    if t is None:
        return None
    return {"k1": t.k1, "k2": t.k2, "normal": t.normal, "d1": t.d1, "d2": t.d2, "point": t.point}


def in_domain(patch, points: np.ndarray) -> np.ndarray:
    """Mask of world points ``(n, 3)`` whose tangent-plane projection lies in the patch domain
    (the convex hull of the data curves' projections: where the patch claims to hold)."""
    from matplotlib.path import Path as MPath

    local = patch.to_frame(np.asarray(points, float))
    return MPath(np.asarray(patch.domain, float)).contains_points(local[:, :2], radius=1e-9)


def _patch_geometry(patch) -> dict[str, Any]:
    return {"coefficients": [[i, j, a] for (i, j), a in patch.coefficients.items()],
            "domain": patch.domain, "frame": patch.frame}


def simulate(scene: dict[str, Any], options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one scene through the pipeline and measure everything the studies need.

    Parameters
    ----------
    scene : dict
        A scene in the :mod:`toolkit.scene` schema (validated here).
    options : dict, optional
        ``fit_degree``, ``fit_half_window`` (force the per-curve fits); ``patch_method``,
        ``grid_spacing``, ``grid_points``, ``tol`` (regularised fit); ``other_from_verify``
        (indices of three verification curves to fit a third patch from, as the thesis's
        Table 3.1 row "other"); ``jets`` (degree-2/4 osculating jets), ``libigl``,
        ``validation`` (Section 3.4.1), ``truth_curves`` (noise-free verification curves:
        exact sections for built-ins, an ideal sensor on the mesh otherwise) and
        ``geometry`` (store curves, patches and the mesh crop for figures); all booleans
        default to True except ``geometry``.

    Returns
    -------
    dict
        JSON-ready: ``reference_point_mm``, ``estimate``, ``truth.{exact, libigl}``,
        ``errors.{vs_exact, vs_libigl}``, ``patches.{plain, regularised[, other]}`` with
        ``tagc, err_data, err_verify, err_truth`` (mm), ``jets``, ``validation``,
        ``timing_s`` (CPU seconds per stage) and optionally ``geometry``.
    """
    o = {"jets": True, "libigl": True, "validation": True, "truth_curves": True, "geometry": False, **(options or {})}
    sc = validate_scene(scene, "<study scene>")
    m, smp, sen = sc["mesh"], sc["sampling"], sc["sensor"]
    run = SceneRun(clock=_clock)
    mesh = run.stage("load_mesh", lambda: _mesh(m["path"], str(m["units"]), float(m["resolution_mm"]),
                                                 float(m["noise_mm"]), int(m["noise_seed"])))
    sensor = RaycastSensor(mesh, sensor_effects(sc), standoff_mm=sen["standoff_mm"], min_points=sen["min_points"],
                           nthreads=_threads())
    fit = {"degree": o.get("fit_degree"), "half_window": o.get("fit_half_window")}
    reg_kw = {k: o[k] for k in ("grid_spacing", "grid_points", "tol") if o.get(k) is not None}
    reg_kw["method"] = o.get("patch_method", "fast")
    run_pipeline(sc, mesh, sensor, run, estimate_options=fit, patch_options=reg_kw,
                 libigl=o["libigl"], validation=o["validation"])
    timing = run.timing
    timing["pipeline"] = timing["snap"] + timing["sense"] + timing["estimate"] + timing["patch_regularised"]
    approach, p, traced, data, verify = run.approach, run.reference, run.traces, run.data, run.verify
    est, plain, reg, truth_exact, truth_lg = run.estimate, run.plain, run.regularised, run.exact, run.libigl
    weight, degree = sc["patch"]["tagc_weight"], sc["patch"]["degree"]
    verify_planes = planes_from_angles(approach, verify_azimuths(smp["azimuths_deg"], smp["verify_curves"]),
                                       prefix="verify") if smp["verify_curves"] else []

    # noise-free verification curves: exact sections where the surface is known
    truth_pts = None
    if o["truth_curves"] and verify_planes:
        if truth_exact is not None:
            n_pts = int(round(2 * smp["half_length_mm"] / smp["spacing_mm"])) + 1
            tc = [analytic.section_curve(mesh.surface, truth_exact.point, pl.normal, pl.approach,
                                         smp["half_length_mm"], n_pts) for pl in verify_planes]
        else:
            ideal = RaycastSensor(mesh, None, standoff_mm=sen["standoff_mm"], nthreads=_threads())
            tc = [r.curve for r in ideal.trace_detailed(p, verify_planes, smp["half_length_mm"], smp["spacing_mm"])
                  if not r.too_short]
        truth_pts = np.vstack([c.points for c in tc]) if tc else None

    data_pts = np.vstack([c.points for c in data])
    verify_pts = np.vstack([c.points for c in verify]) if verify else None

    def summary(patch, fit_pts, check_pts) -> dict[str, Any]:
        return {
            "tagc": patch.tagc,
            "err_data": patch.mean_abs_error(fit_pts),
            "err_verify": patch.mean_abs_error(check_pts) if check_pts is not None else None,
            "err_truth": _err_in_domain(patch, truth_pts),
            "n_fit": len(fit_pts),
            "n_verify": 0 if check_pts is None else len(check_pts),
            "method": patch.method, "converged": patch.converged, "iterations": patch.iterations,
            "objective": patch.objective, "grid_points": len(patch.grid),
        }

    result: dict[str, Any] = {
        "reference_point_mm": p,
        "mesh": {"name": mesh.name, "faces": len(mesh.faces), "edge_mm": mesh.mean_edge_length},
        "curves": [{"name": r.name, "contacts": r.n_contacts, "requested": r.n_requested, "too_short": r.too_short} for r in traced],
        "estimate": _est_dict(est),
        "truth": {"exact": _truth_dict(truth_exact), "libigl": _truth_dict(truth_lg)},
        "noise_mm": sen["noise_mm"] or 0.0,
    }
    e = result["estimate"]
    result["errors"] = {"vs_exact": curvature_errors(e, result["truth"]["exact"]),
                        "vs_libigl": curvature_errors(e, result["truth"]["libigl"])}
    if truth_lg is not None and truth_exact is not None:
        result["errors"]["libigl_vs_exact"] = curvature_errors(result["truth"]["libigl"], result["truth"]["exact"])
    result["patches"] = {"plain": summary(plain, data_pts, verify_pts), "regularised": summary(reg, data_pts, verify_pts)}

    if o.get("other_from_verify"):
        idx = list(o["other_from_verify"])
        picked = [verify[i] for i in idx]
        rest = [c for i, c in enumerate(verify) if i not in idx] + data
        est_o = estimate_curvature(picked, p, **fit)
        other = fit_patch(picked, est_o, degree=degree, tagc_weight=weight, **reg_kw)
        result["patches"]["other"] = summary(other, np.vstack([c.points for c in picked]), np.vstack([c.points for c in rest]))
        result["estimate_other"] = _est_dict(est_o)

    if o["jets"]:
        result["jets"] = {}
        for deg in (2, 4):
            j = osculating_jet(data_pts, p, -approach, deg)
            result["jets"][f"jet{deg}"] = {**j, "vs_exact": curvature_errors(j, result["truth"]["exact"]),
                                           "vs_libigl": curvature_errors(j, result["truth"]["libigl"])}
    if o["validation"]:
        result["validation"] = run.validation.as_dict()
    if o["geometry"]:
        geo: dict[str, Any] = {
            "frame": est.frame,
            "data": [est.to_frame(c.points) for c in data],
            "verify": [est.to_frame(c.points) for c in verify],
            "plain": _patch_geometry(plain),
            "regularised": _patch_geometry(reg),
        }
        from .truth import crop_mesh, mesh_index

        cv, cf = crop_mesh(mesh.vertices, mesh.faces, p, 1.6 * smp["half_length_mm"], index=mesh_index(mesh))
        lv = est.to_frame(cv)
        keep = lv[:, 2] > -0.5 * smp["half_length_mm"]  # the sheet at p, not the far side
        faces_ok = keep[cf].all(axis=1)
        geo["mesh_crop"] = {"vertices": lv, "faces": cf[faces_ok]}
        if truth_exact is not None:
            geo["true_d1"], geo["true_d2"] = est.to_frame(truth_exact.d1 + p), est.to_frame(truth_exact.d2 + p)
        if truth_lg is not None:
            geo["libigl_d1"] = est.to_frame(truth_lg.d1 + p)
        result["geometry"] = geo
    result["timing_s"] = timing
    return result


def _err_in_domain(patch, pts: np.ndarray | None) -> float | None:
    """Error (3.5) over the points inside the patch domain (None when there are none)."""
    if pts is None:
        return None
    inside = in_domain(patch, pts)
    return patch.mean_abs_error(pts[inside]) if inside.any() else None


def scene_task(scene: dict[str, Any], options: dict[str, Any] | None = None, label: str = "") -> dict[str, Any]:
    """Task wrapper of :func:`simulate`: expected failures become a recorded outcome.

    ``options["repeat"] = n`` runs the scene ``n`` times and keeps each stage's fastest time
    (the first run in a process also pays one-time costs)."""
    options = dict(options or {})
    repeat = int(options.pop("repeat", 1))
    try:
        out = simulate(scene, options)
        for _ in range(repeat - 1):
            again = simulate(scene, options)["timing_s"]
            out["timing_s"] = {k: min(v, again.get(k, v)) for k, v in out["timing_s"].items()}
        out["status"] = "ok"
    except (ValueError, SensingError) as err:  # includes DegenerateSampling, SceneError, MeshFileError
        out = {"status": "error", "error_type": type(err).__name__, "error": str(err)}
    out["label"] = label
    out["scene"] = scene
    return out


# ----------------------------------------------------------------------------- config


@dataclass(frozen=True)
class Config:
    """Settings of one reproduce/study run.

    Attributes
    ----------
    quick : bool
        Small settings (for tests): fewer seeds and sweep points.
    meshes : str or None
        Real-scan folder (None: built-in meshes only).
    seeds : int
        Noise realisations per scene in Tables 3.1 and the comparison.
    """

    quick: bool = False
    meshes: str | None = None

    @property
    def seeds(self) -> int:
        return 2 if self.quick else 10

    @property
    def folder(self) -> Path | None:
        return Path(self.meshes) if self.meshes else None

    def as_dict(self) -> dict[str, Any]:
        return {"quick": self.quick, "meshes": self.meshes}


def _task(key: str, scene: dict[str, Any], options: dict[str, Any] | None = None, label: str = "") -> Task:
    return Task(key, "toolkit.studies:scene_task", {"scene": scene, "options": options or {}, "label": label})


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in text.lower()).strip("-")


def _median(values: Sequence[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def _ok(results: dict[str, dict], prefix: str) -> list[dict]:
    return [r for k, r in results.items() if k.startswith(prefix) and r.get("status") == "ok"]


def _failed(results: dict[str, dict], prefix: str) -> list[dict]:
    return [dict(r, key=k) for k, r in results.items() if k.startswith(prefix) and r.get("status") != "ok"]


# ----------------------------------------------------------------------------- Table 3.1

#: Table 3.1 sampling: three 19-point curves over +-12 mm, nine verification curves.
T31 = {"azimuths": (10.0, 70.0, 130.0), "tilts": (4.0, -6.0, 8.0), "points": 19, "verify": 9, "noise_mm": 0.05,
       "other": (1, 4, 7)}


def table31_tasks(cfg: Config) -> list[Task]:
    shapes = [BOTTLE] + ([MUSTARD] if cfg.folder and (cfg.folder / MUSTARD.mesh).is_file() else [])
    tasks = []
    for shape in shapes:
        for seed in range(1, cfg.seeds + 1):
            scene = scene_for(shape, cfg.folder, azimuths=T31["azimuths"], tilts=T31["tilts"], half_length_mm=shape.half_length_mm,
                              points_per_curve=T31["points"], verify_curves=T31["verify"], noise_mm=T31["noise_mm"],
                              seed=seed, resolution_mm=1.0)
            opts = {"other_from_verify": list(T31["other"]), "jets": False, "validation": seed == 1,
                    "geometry": seed == 1}
            tasks.append(_task(f"t31-{_slug(shape.name)}-s{seed}", scene, opts, shape.name))
    return tasks


def build_table31(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from . import report as rp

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
        runs = _ok(results, f"t31-{_slug(shape.name)}-")
        if not runs:
            continue
        truth = runs[0]["truth"]["exact"] or runs[0]["truth"]["libigl"]
        src = "exact" if runs[0]["truth"]["exact"] else "libigl"
        rows = []
        for row, label in (("plain", "plain least squares (Fig. 3.4 b)"), ("regularised", "regularised, lambda 0.3 (Fig. 3.6)"),
                           ("other", "other triple of curves, lambda 0.3")):
            est_key = "estimate_other" if row == "other" else "estimate"
            th = THESIS_TABLE_31[row]
            rows.append({
                "patch": label,
                "k1": _median([r[est_key]["k1"] for r in runs]),
                "k2": _median([r[est_key]["k2"] for r in runs]),
                "tagc": _median([r["patches"][row]["tagc"] for r in runs]),
                "err_data": _median([r["patches"][row]["err_data"] for r in runs]),
                "err_verify": _median([r["patches"][row]["err_verify"] for r in runs]),
                "err_verify_max": max(r["patches"][row]["err_verify"] for r in runs),
                "err_truth": _median([r["patches"][row]["err_truth"] for r in runs]),
                "thesis_k": th["k"], "thesis_tagc": th["tagc"], "thesis_err_data": th["err_data"],
                "thesis_err_verify": th["err_verify"],
            })
        n_fit, n_ver = runs[0]["patches"]["plain"]["n_fit"], runs[0]["patches"]["plain"]["n_verify"]
        report.table(
            f"table31_{_slug(shape.name)}", rows,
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
        per_seed = [{"seed": r["scene"]["sensor"]["seed"], **{f"{row}_{m}": r["patches"][row][m] for row in ("plain", "regularised", "other")
                                                              for m in ("tagc", "err_data", "err_verify", "err_truth")}}
                    for r in runs]
        report.data(f"table31_{_slug(shape.name)}_per_seed", per_seed)
        summary[shape.name] = {"plain_verify": rows[0]["err_verify"], "regularised_verify": rows[1]["err_verify"],
                               "plain_tagc": rows[0]["tagc"], "regularised_tagc": rows[1]["tagc"]}
        geo = next((r["geometry"] for r in runs if "geometry" in r), None)
        if geo is not None:
            report.figure(f"fig34_36_{_slug(shape.name)}", rp.fig_patches_with_curves(geo, shape.name),
                          f"{shape.name}: the plain patch (left, like thesis Fig. 3.4 b) folds between the data curves "
                          "(red); the regularised patch (right, Fig. 3.6) follows the verification curves (black).")
            report.figure(f"fig38_{_slug(shape.name)}", rp.fig_tangent_projection(geo, shape.name),
                          f"{shape.name}: mesh vertices (grey) and data curves (red) projected onto the tangent plane in "
                          "the Darboux frame, with the convex hull that selects the vertices (like thesis Fig. 3.8).")
            report.figure(f"fig39_{_slug(shape.name)}", rp.fig_patch_over_mesh(geo, shape.name),
                          f"{shape.name}: the regularised patch (colour) over the mesh (grey wireframe), two views "
                          "(like thesis Fig. 3.9); the colour bar gives the patch's height above the mesh.")
    failed = _failed(results, "t31-")
    if failed:
        report.failures("Table 3.1 scenes that failed", failed)
    return summary


# ----------------------------------------------------------------------------- Tables 3.2, 3.3, comparison


def _shapes(cfg: Config) -> list[Shape]:
    return list(BUILTIN_SHAPES) + available_scans(cfg.folder)


def table32_tasks(cfg: Config) -> list[Task]:
    tasks = []
    for shape in _shapes(cfg):
        scene = scene_for(shape, cfg.folder, tilts=shape.tilts, verify_curves=3, noise_mm=0.02, seed=1)
        tasks.append(_task(f"t32-{_slug(shape.name)}", scene, {"validation": True, "geometry": True}, shape.name))
    return tasks


def build_table32(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from . import report as rp

    runs = _ok(results, "t32-")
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
            report.figure(f"fig39_{_slug(name)}", rp.fig_patch_over_mesh(r["geometry"], name),
                          f"{name}: the regularised patch over the mesh, two views (like thesis Fig. 3.9).")
    failed = _failed(results, "t32-")
    if failed:
        report.failures("Table 3.2 scenes that failed", failed)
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
        tasks.append(_task(f"t33-{_slug(shape.name)}", scene,
                           {"jets": False, "libigl": False, "truth_curves": False, "validation": True}, shape.name))
    return tasks


def build_table33(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from . import report as rp

    runs = _ok(results, "t33-")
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
    failed = _failed(results, "t33-")
    if failed:
        report.failures("Table 3.3 scenes that failed", failed)
    return {"rows": len(rows)}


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
                tasks.append(_task(f"cmp-{_slug(shape.name)}-n{noise:g}-s{seed}", scene,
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
    from . import report as rp

    runs = _ok(results, "cmp-") + [r for r in _ok(results, "t32-") if r["truth"]["exact"] is not None]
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
    failed = _failed(results, "cmp-")
    if failed:
        report.failures("comparison scenes that failed", failed)
    return summary


# ----------------------------------------------------------------------------- tradeoff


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
    return f"tr-{_slug(factor)}--{_slug(value)}--"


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
                tasks.append(_task(f"{_tr_prefix(factor, value)}{_slug(shape.name)}-s{seed}", scene, o, f"{factor}={value}"))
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
    from . import report as rp

    settings = tradeoff_settings(cfg.quick)
    rows = []
    for factor, value, _, _ in settings:
        runs = _ok(results, _tr_prefix(factor, value))
        if not runs:
            continue
        rows.append({
            "factor": factor, "value": value, "n": len(runs),
            "time_ms": 1e3 * _median([r["timing_s"]["pipeline"] for r in runs]),
            "sense_ms": 1e3 * _median([r["timing_s"]["sense"] for r in runs]),
            "estimate_ms": 1e3 * _median([r["timing_s"]["estimate"] for r in runs]),
            "patch_ms": 1e3 * _median([r["timing_s"]["patch_regularised"] for r in runs]),
            "curv_err": _median([r["errors"]["vs_exact"]["rel"] for r in runs]),
            "patch_err": _median([r["patches"]["regularised"]["err_truth"] for r in runs]),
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
    failed = _failed(results, "tr-")
    if failed:
        report.failures("sweep runs that failed", failed)
    return {"never_worth_it": never}


# ----------------------------------------------------------------------------- stability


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
    for c in cases:  # keys from the content, so a resumed run never mixes up cases
        c["key"] = "st-" + _slug(c["name"])
        noisy = c.get("noise", 0.0) or c.get("noise_rel", 0.0) or c["surface"] in ("random", "units")
        c["seeds"] = (STABILITY_SEEDS_QUICK if quick else STABILITY_SEEDS) if noisy and c["surface"] != "mesh-offset" else 1
    return cases


#: Noise realisations per noisy stability case (the outcome is the worst of them).
STABILITY_SEEDS = 10
STABILITY_SEEDS_QUICK = 3


#: Outcome thresholds of the stability study.
ACCURATE_REL = 0.05  # curvature error / max |k|
ACCURATE_FLOOR = 1e-9  # 1/mm: curvature resolution floor (near-flat cases)
ACCURATE_NORMAL_DEG = 1.0
ACCURATE_D1_DEG = 5.0
COVER_SIGMAS = 3.0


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


def classify(est: dict[str, Any], truth: dict[str, Any]) -> tuple[str, str]:
    """``(outcome, why)`` of an estimate against the truth: ``"accurate"``, ``"flagged"`` (wrong
    beyond tolerance, but by no more than the estimate's own reported uncertainty, or
    directions on a point it reports umbilic) or ``"FAILURE"`` (silently wrong)."""
    scale = max(abs(truth["k1"]), abs(truth["k2"]))
    tol = ACCURATE_REL * scale + ACCURATE_FLOOR
    dk = np.array([est["k1"] - truth["k1"], est["k2"] - truth["k2"]])
    std = np.array([est["k1_std"], est["k2_std"]])
    normal_err = _angle_deg(est["normal"], truth["normal"])
    tangent_std_deg = np.degrees(max(f["tangent_std"] for f in est["fits"]))
    gap = truth["k1"] - truth["k2"]
    d1_err = None if gap <= tol else _angle_deg(est["d1"], truth["d1"], line=True)
    problems, covered = [], []
    if np.any(np.abs(dk) > tol):
        problems.append(f"curvature off by {np.max(np.abs(dk)):.3g} 1/mm (tolerance {tol:.3g})")
        covered.append(bool(np.all(np.abs(dk) <= COVER_SIGMAS * std + tol)))
    if normal_err > ACCURATE_NORMAL_DEG:
        problems.append(f"normal off by {normal_err:.3g} deg")
        covered.append(normal_err <= COVER_SIGMAS * tangent_std_deg + ACCURATE_NORMAL_DEG)
    if d1_err is not None and d1_err > ACCURATE_D1_DEG:
        problems.append(f"d1 off by {d1_err:.3g} deg")
        d1_std = np.degrees(np.hypot(*std) / max(gap, 1e-300))
        covered.append(bool(est["umbilic"]) or d1_err <= COVER_SIGMAS * d1_std + ACCURATE_D1_DEG)
    if not problems:
        return "accurate", f"max |dk| {np.max(np.abs(dk)):.2g} 1/mm, normal {normal_err:.2g} deg" + (
            "; reported umbilic" if est["umbilic"] else "")
    if all(covered):
        return "flagged", "; ".join(problems) + f", within the reported uncertainty (k std {np.max(std):.3g} 1/mm" + (
            ", umbilic" if est["umbilic"] else "") + ")"
    return "FAILURE", "; ".join(problems) + f", beyond the reported uncertainty (k std {np.max(std):.3g} 1/mm)"


#: A patch is accurate within ``2 sigma + PATCH_RTOL * half-length`` of the surface (between
#: three curves it interpolates; the thesis's good bottle patch is 0.7 % of its radius off).
PATCH_RTOL = 0.01


def _classify_patch(err_truth: float, err_data: float, sigma: float, half: float) -> tuple[str, str]:
    tol = 2.0 * sigma + PATCH_RTOL * half
    if err_truth <= tol:
        return "accurate", f"patch {err_truth:.3g} mm from the surface"
    if err_truth <= 3.0 * err_data + PATCH_RTOL * half:
        return "flagged", f"patch {err_truth:.3g} mm off, its data residual {err_data:.3g} mm shows the noise"
    return "FAILURE", f"patch {err_truth:.3g} mm off while fitting its data to {err_data:.3g} mm"


#: Outcomes from best to worst.
SEVERITY = ("accurate", "flagged", "clear error", "FAILURE", "crash")


def stability_case(case: dict[str, Any]) -> dict[str, Any]:
    """Run one extreme case over ``case["seeds"]`` noise realisations.

    Returns the worst realisation's result (``outcome`` one of :data:`SEVERITY`, ``why``,
    the curvatures), with ``counts`` of every outcome and ``worst_seed``.
    """
    runs = [_stability_once({**case, "seed": seed}) for seed in range(int(case.get("seeds", 1)))]
    worst = max(range(len(runs)), key=lambda i: SEVERITY.index(runs[i]["outcome"]))
    counts = {o: sum(r["outcome"] == o for r in runs) for o in SEVERITY if any(r["outcome"] == o for r in runs)}
    return {**runs[worst], "counts": counts, "worst_seed": worst, "n_seeds": len(runs)}


def _stability_once(case: dict[str, Any]) -> dict[str, Any]:
    """One realisation of a stability case (see :func:`stability_case`)."""
    out: dict[str, Any] = {"case": case}
    try:
        if case["surface"] == "mesh-offset":
            return {**out, **_mesh_offset_case(case)}
        surf, p, curves, verify, sigma, half = _case_data(case)
        ex = analytic.exact_curvature(surf, p[None])
        truth = {"k1": ex.k1[0], "k2": ex.k2[0], "normal": ex.normal[0], "d1": ex.d1[0]}
        if case["surface"] == "units":
            return {**out, **_units_case(curves, verify, p, truth)}
        est = estimate_curvature(curves, p)
        e = _est_dict(est)
        outcome, why = classify(e, truth)
        patch = fit_patch(curves, est)
        vpts = np.vstack([c.points for c in verify])
        dpts = np.vstack([c.points for c in curves])
        err_v = _err_in_domain(patch, vpts)
        p_out, p_why = _classify_patch(err_v if err_v is not None else 0.0, patch.mean_abs_error(dpts), sigma, half)
        if not np.isfinite(patch.tagc):
            p_out, p_why = "FAILURE", "patch TAGC is not finite"
        worst = max((outcome, p_out), key=["accurate", "flagged", "FAILURE"].index)
        out.update(outcome=worst, estimate_outcome=outcome, patch_outcome=p_out, why=f"{why}; {p_why}",
                   k1=e["k1"], k2=e["k2"], k1_true=truth["k1"], k2_true=truth["k2"], k1_std=e["k1_std"],
                   umbilic=e["umbilic"], noise_mm=sigma, half_length_mm=half,
                   rel=max(abs(e["k1"] - truth["k1"]), abs(e["k2"] - truth["k2"])) / max(abs(truth["k1"]), abs(truth["k2"]), 1e-300))
    except ValueError as err:  # DegenerateSampling is one
        msg = str(err)
        out.update(outcome="clear error" if msg else "FAILURE", why=f"{type(err).__name__}: {msg}" if msg else "ValueError without a message")
    except Exception as err:  # anything else is a bug, not a clear error
        out.update(outcome="crash", why=f"{type(err).__name__}: {err}")
    return out


#: Agreement the regularised patches of the same curves in m and in mm must reach. (3.8) is
#: not convex and its minimum sits on kinks, where rounding decides signs: the two fits
#: take the same path but stop slightly apart (seen over 80 fits: objectives 4e-7 apart,
#: verification errors 5e-5).
UNITS_OBJECTIVE_RTOL, UNITS_PATCH_RTOL = 1e-5, 1e-3


def _units_case(curves: list[DataCurve], verify: list[DataCurve], p: np.ndarray, truth: dict) -> dict[str, Any]:
    """The same curves in mm and in m (scaled by 1e-3): curvatures must scale by 1e3 (to
    1e-6), the patch objectives by 1e-6 and the patch errors by 1e-3 (lambda scaled by
    1e-6, see ``fit_patch``), to :data:`UNITS_OBJECTIVE_RTOL` and :data:`UNITS_PATCH_RTOL`."""
    est_mm = estimate_curvature(curves, p)
    in_m = [c.with_points(c.points * 1e-3) for c in curves]
    est_m = estimate_curvature(in_m, p * 1e-3)
    v_mm = np.vstack([c.points for c in verify])
    pa_mm = fit_patch(curves, est_mm, tagc_weight=0.3)
    pa_m = fit_patch(in_m, est_m, tagc_weight=0.3e-6)
    e_mm, e_m = pa_mm.mean_abs_error(v_mm), pa_m.mean_abs_error(v_mm * 1e-3) * 1e3
    dk = max(abs(est_m.k1 * 1e-3 - est_mm.k1), abs(est_m.k2 * 1e-3 - est_mm.k2)) / max(abs(est_mm.k1), abs(est_mm.k2))
    de = abs(e_m - e_mm) / max(e_mm, 1e-12)
    dobj = abs(pa_m.objective * 1e6 - pa_mm.objective) / max(pa_mm.objective, 1e-300)
    base, why = classify(_est_dict(est_mm), truth)
    patch_ok = de < UNITS_PATCH_RTOL and dobj < UNITS_OBJECTIVE_RTOL
    return {"outcome": base if dk < 1e-6 and patch_ok else "FAILURE", "estimate_outcome": base,
            "patch_outcome": "accurate" if patch_ok else "FAILURE",
            "why": f"m vs mm: curvature differs by {dk:.2g} (relative), patch objective by {dobj:.2g}, "
                   f"patch error by {de:.2g}; mm estimate: {why}",
            "k1": est_mm.k1, "k2": est_mm.k2, "k1_true": truth["k1"], "k2_true": truth["k2"], "k1_std": est_mm.k1_std,
            "umbilic": est_mm.umbilic}


def _mesh_offset_case(case: dict[str, Any]) -> dict[str, Any]:
    """Ray-cast sensing on the built-in pebble moved 1e6 mm away: the same answer as at home."""
    base = builtin_mesh("pebble", 1.5)
    off = np.array([1.0, -0.6, 0.8]) * case["offset"] / np.sqrt(2.0)
    moved = Mesh(base.vertices + off, base.faces, name="pebble+offset",
                 surface=analytic.Posed(base.surface, np.eye(3), off))
    got = []
    for mesh, shift in ((base, np.zeros(3)), (moved, off)):
        sensor = RaycastSensor(mesh, None, nthreads=_threads())
        a = np.array([0, 0, -1.0])
        p = sensor.snap_to_surface(np.array([6.0, -4.0, 20.0]) + shift, a)
        curves = sensor.trace(p, planes_from_angles(a, (0, 60, 120), (0, 10, -10)), 10.0, 0.5)
        est = estimate_curvature(curves, p)
        got.append((est, exact_truth(mesh.surface, p)))
    (e0, t0), (e1, t1) = got
    truth = {"k1": t1.k1, "k2": t1.k2, "normal": t1.normal, "d1": t1.d1}
    outcome, why = classify(_est_dict(e1), truth)
    same = abs(e1.k1 - e0.k1) + abs(e1.k2 - e0.k2)
    if same > 1e-3 * max(abs(e0.k1), abs(e0.k2)):
        outcome, why = "FAILURE", f"offset changes the estimate by {same:.3g} 1/mm; {why}"
    return {"outcome": outcome, "estimate_outcome": outcome, "patch_outcome": None,
            "why": f"{why}; offset vs home differ by {same:.2g} 1/mm", "k1": e1.k1, "k2": e1.k2,
            "k1_true": t1.k1, "k2_true": t1.k2, "k1_std": e1.k1_std, "umbilic": e1.umbilic}


def stability_tasks(cfg: Config) -> list[Task]:
    return [Task(c["key"], "toolkit.studies:stability_case", {"case": c}) for c in stability_cases(cfg.quick)]


OUTCOMES = ("accurate", "flagged", "clear error", "FAILURE", "crash")


def build_stability(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from . import report as rp

    rows = []
    for c in stability_cases(cfg.quick):
        r = results.get(c["key"])
        if r is None:
            continue
        rows.append({"group": c["group"], "case": c["name"], "outcome": r["outcome"],
                     "seeds": ", ".join(f"{k} {v}" for k, v in r.get("counts", {}).items()),
                     "estimate": r.get("estimate_outcome") or "", "patch": r.get("patch_outcome") or "",
                     "k1": r.get("k1"), "k2": r.get("k2"), "k1_true": r.get("k1_true"), "k2_true": r.get("k2_true"),
                     "k1_std": r.get("k1_std"), "why": r["why"]})
    counts = {o: sum(r["outcome"] == o for r in rows) for o in OUTCOMES}
    report.section("Stability at the extremes",
                   "Exact plane sections of analytic surfaces (41 points, planes about 60 deg apart and tilted 4/-6/8 "
                   "deg unless the case says otherwise, seeded noise as stated, several realisations per noisy "
                   "case and the worst one reported), estimated with the defaults and "
                   "fitted with the default regularised patch. Outcomes: **accurate** (curvatures within "
                   f"{100 * ACCURATE_REL:g} % of max|k| + {ACCURATE_FLOOR:g} 1/mm, normal within {ACCURATE_NORMAL_DEG:g} "
                   f"deg, d1 within {ACCURATE_D1_DEG:g} deg where the point is not umbilic; patch within 2 sigma + "
                   f"{100 * PATCH_RTOL:g} % of the curve half-length of the surface, inside its domain); **flagged** (outside that, but within "
                   f"{COVER_SIGMAS:g} times the uncertainty the result itself reports, or directions of a point it "
                   "reports umbilic, or a patch whose data residual shows the noise); **clear error** (a ValueError "
                   "whose message says what is wrong); **FAILURE** (a silently wrong answer) and **crash** (any other "
                   "exception).")
    report.text("Outcome counts: " + ", ".join(f"{k} {v}" for k, v in counts.items()) + "."
                + (" **There are silent failures.**" if counts["FAILURE"] or counts["crash"] else " No silent failure."))
    report.table("stability", rows, [
        rp.Col("group", "group"), rp.Col("case", "case"), rp.Col("outcome", "outcome (worst)"),
        rp.Col("seeds", "outcomes over the noise realisations"), rp.Col("estimate", "estimate"),
        rp.Col("patch", "patch"), rp.Col("k1", "k1", ".4g"), rp.Col("k1_true", "true k1", ".4g"), rp.Col("k2", "k2", ".4g"),
        rp.Col("k2_true", "true k2", ".4g"), rp.Col("k1_std", "k1 std", ".2g"), rp.Col("why", "why"),
    ], caption="Curvatures in 1/mm, of the worst realisation; 'why' explains that realisation's outcome. Noisy cases "
               f"run {STABILITY_SEEDS_QUICK if cfg.quick else STABILITY_SEEDS} noise realisations each.")
    scale_rows = [dict(r, radius=float(c["scale"]) * 15.0) for c, r in zip(stability_cases(cfg.quick), rows)
                  if c["group"] == "curvature radius" and r.get("k1") is not None]
    if scale_rows:
        report.figure("stability_scale", rp.fig_stability_scale(scale_rows),
                      "Relative curvature error against the tube radius (0.1 mm to 10 m) at the outer and inner "
                      "points of a torus, curves over +-min(15 mm, 0.35 r), noise 1e-4 of the half-length.")
    return {"counts": counts}


# ----------------------------------------------------------------------------- run


@dataclass(frozen=True)
class Study:
    name: str
    title: str
    tasks: Callable[[Config], list[Task]]
    build: Callable[[Any, dict[str, dict], Config], dict[str, Any]]


STUDIES: dict[str, Study] = {
    "table31": Study("table31", "Table 3.1", table31_tasks, build_table31),
    "table32": Study("table32", "Table 3.2", table32_tasks, build_table32),
    "table33": Study("table33", "Table 3.3", table33_tasks, build_table33),
    "compare": Study("compare", "Estimator comparison", compare_tasks, build_compare),
    "tradeoff": Study("tradeoff", "Speed vs accuracy", tradeoff_tasks, build_tradeoff),
    "stability": Study("stability", "Stability", stability_tasks, build_stability),
}


def run_dir(base: Path, name: str, cfg: Config, fresh: bool = False) -> Path:
    """The report folder for a run: the newest unfinished ``<base>/<timestamp>-<name>`` with the
    same configuration (so a restarted run continues), else a new one."""
    base = Path(base)
    if not fresh and base.is_dir():
        for d in sorted(base.glob(f"*-{name}"), reverse=True):
            try:
                same = json.loads((d / "config.json").read_text())["config"] == cfg.as_dict()
            except (OSError, ValueError, KeyError):
                continue
            if same and not (d / "index.html").is_file():
                return d
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    d = base / f"{stamp}-{name}"
    n = 1
    while d.exists():
        d = base / f"{stamp}-{n}-{name}"
        n += 1
    return d


def run_studies(
    names: Sequence[str],
    *,
    name: str | None = None,
    quick: bool = False,
    meshes: str | Path | None = None,
    jobs: int = 1,
    out: str | Path | None = None,
    progress: bool = True,
    fresh: bool = False,
) -> Path:
    """Run studies ``names`` and write their report; return the report folder.

    Parameters
    ----------
    names : sequence of str
        Keys of :data:`STUDIES`.
    name : str, optional
        Folder suffix (default: the single study's name, or ``"reproduce"``).
    quick : bool
        Small settings.
    meshes : path, optional
        Real-scan folder (default: ``$TOUCHPATCH_MESHES`` or ``../shared/meshes`` when present).
    jobs : int
        Local worker processes.
    out : path, optional
        The report folder itself (default: a new or unfinished ``reports/<timestamp>-<name>``,
        ``<name>-quick`` for quick runs).
    progress : bool
        Progress bar.
    fresh : bool
        Never continue an unfinished folder.

    Raises
    ------
    FolderBusy
        Another run holds the report folder (:func:`toolkit.runner.folder_lock`).
    """
    from .report import Report

    unknown = [n for n in names if n not in STUDIES]
    if unknown:
        raise ValueError(f"unknown studies {unknown}; expected some of {list(STUDIES)}")
    folder = meshes_dir(meshes)
    cfg = Config(quick=quick, meshes=str(folder) if folder else None)
    label = name or (names[0] if len(names) == 1 else "reproduce")
    d = Path(out) if out else run_dir(DEFAULT_REPORTS, label + ("-quick" if quick else ""), cfg, fresh)
    with folder_lock(d, "; wait for it to finish, or pass --fresh or --out for another folder"):
        write_json(d / "config.json", {"config": cfg.as_dict(), "studies": list(names), "jobs": jobs})
        t0 = time.perf_counter()
        tasks = [t for n in names for t in STUDIES[n].tasks(cfg)]
        scenes_dir = d / "scenes"
        scenes_dir.mkdir(exist_ok=True)
        for t in tasks:
            if "scene" in t.params:
                (scenes_dir / f"{t.key}.toml").write_text(scene_toml(t.params["scene"]), encoding="utf-8")
        outcome = run_tasks(tasks, d / "results", jobs=jobs, progress=progress, desc=label)
        report = Report(f"touchpatch {label}" + (" (quick)" if quick else ""), d)
        report.text(f"Configuration: quick = {quick}, real scans: {cfg.meshes or 'none (built-in meshes only)'}, "
                    f"jobs = {jobs}. {len(tasks)} scenes ({outcome.skipped} finished by an earlier run, {outcome.ran} now, "
                    f"{len(outcome.errors)} raised). Every scene is in scenes/*.toml (runnable with touchpatch run), its "
                    "result in results/*.json; every table is in tables/*.csv and all numbers in numbers.json.")
        summaries = {}
        for n in names:
            summaries[n] = STUDIES[n].build(report, outcome.results, cfg)
        if outcome.errors:
            report.failures("Tasks that raised (they run again on the next start)", list(outcome.errors.values()))
        wall = time.perf_counter() - t0
        report.text(f"Wall time of this run: {wall:.1f} s (tasks {outcome.wall_s:.1f} s).")
        report.write(extra={"summary": summaries, "wall_s": wall, "task_errors": outcome.errors,
                            "tasks": {"total": len(tasks), "ran": outcome.ran, "skipped": outcome.skipped}})
    return d


# ----------------------------------------------------------------------------- CLI


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="small settings (seconds; for tests)")
    p.add_argument("--meshes", metavar="DIR", default=None,
                   help="folder of real scans (default: $TOUCHPATCH_MESHES or ../shared/meshes when present)")
    p.add_argument("--jobs", type=int, default=max(1, min(2, os.cpu_count() or 1)), help="worker processes (default 2)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="report folder (default reports/<timestamp>-<study>; an unfinished one is continued)")
    p.add_argument("--fresh", action="store_true", help="start a new report folder even if an unfinished one exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _cmd(names: Sequence[str], label: str | None, strict: bool = False) -> Callable[[argparse.Namespace], int]:
    """The command running ``names``; with ``strict`` it exits 1 on a silent stability failure."""
    def run(args: argparse.Namespace) -> int:
        t0 = time.perf_counter()
        try:
            d = run_studies(list(args.studies) if getattr(args, "studies", None) else names, name=label,
                            quick=args.quick, meshes=args.meshes, jobs=args.jobs, out=args.out,
                            progress=not args.no_progress, fresh=args.fresh)
        except FolderBusy as err:
            print(f"touchpatch: error: {err}", file=sys.stderr)
            return 2
        print(f"report: {d / 'index.html'}  ({time.perf_counter() - t0:.1f} s)")
        numbers = json.loads((d / "numbers.json").read_text())
        st = numbers.get("summary", {}).get("stability")
        if st and (st["counts"].get("FAILURE") or st["counts"].get("crash")):
            print(f"stability: {st['counts'].get('FAILURE', 0)} silently wrong and {st['counts'].get('crash', 0)} crashed "
                  "case(s), see the report", file=sys.stderr)
            return 1 if strict else 0
        return 0

    return run


def add_cli(subparsers: argparse._SubParsersAction) -> None:
    """Register ``touchpatch reproduce``, ``touchpatch tradeoff`` and ``touchpatch stability``."""
    p = subparsers.add_parser("reproduce", help="run every study (Tables 3.1-3.3, comparison, trade-off, stability) and write the report")
    _common(p)
    p.add_argument("--studies", nargs="+", choices=list(STUDIES), default=None, help="only these studies")
    p.set_defaults(func=_cmd(list(STUDIES), None))
    p = subparsers.add_parser("tradeoff", help="speed against accuracy sweep with the Pareto front")
    _common(p)
    p.set_defaults(func=_cmd(["tradeoff"], "tradeoff"))
    p = subparsers.add_parser("stability", help="extreme cases: accurate / flagged / clear error / FAILURE (exit 1 on a FAILURE)")
    _common(p)
    p.set_defaults(func=_cmd(["stability"], "stability", strict=True))
