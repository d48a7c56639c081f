"""What every study shares: the shapes and scans, the per-scene pipeline
(:func:`simulate`), the configuration and small helpers over results."""

from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.spatial.distance import pdist

from .. import analytic
from ..estimate import estimate_curvature
from ..geometry import unit
from ..jets import osculating_jet
from ..mesh import BUILTIN_PREFIX, UNITS_MM, Mesh, builtin_mesh, load_mesh
from ..patch import fit_patch
from ..runner import THREADS_ENV, Task
from ..scene import (
    SceneRun, estimate_options, patch_options, run_pipeline, sensor_effects, validate_scene, verify_azimuths,
)
from ..sensing import RaycastSensor, SensingError, planes_from_angles


HERE = Path(__file__).resolve().parents[2]
#: Where the real scans are looked for when no folder is given: ``../shared/meshes`` beside
#: the project, or ``$TOUCHPATCH_MESHES``.
DEFAULT_MESHES = HERE.parent / "shared" / "meshes"


def reports_dir() -> Path:
    """Where report folders go by default: ``./reports`` of the folder the command runs in
    (never beside the package's source)."""
    return Path.cwd() / "reports"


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
        unit = UNITS_MM[shape.units]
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


def worker_threads() -> int:
    """Open3D threads per sensor: one (scenes are small; the parallelism is across scenes)."""
    return int(os.environ.get(THREADS_ENV, "1"))


#: The stages a scene's compute time is made of (``timing_s["pipeline"]`` is their sum): the
#: snap builds the mesh's ray-casting index and casts the approach ray; the truth, the mesh
#: validation and loading the mesh are the study's, not the method's.
PIPELINE_STAGES = ("snap", "sense", "estimate", "patch_plain", "patch_regularised")
#: Stage timings are CPU seconds of the process (one thread per scene): less affected by what
#: else the machine runs than wall time, not immune (on two shared cores the same scene's CPU
#: time varied up to twice with the load; see :mod:`.tradeoff`).
_clock = time.process_time


def angle_between_deg(a: np.ndarray, b: np.ndarray, line: bool = False) -> float:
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
           "normal_deg": angle_between_deg(est["normal"], truth["normal"])}
    umb = (truth["k1"] - truth["k2"]) < 0.05 * scale
    out["d1_deg"] = None if umb or est.get("d1") is None else angle_between_deg(est["d1"], truth["d1"], line=True)
    return out


def estimate_dict(est) -> dict[str, Any]:
    return {
        "k1": est.k1, "k2": est.k2, "normal": est.normal, "d1": est.d1, "d2": est.d2,
        "k1_std": est.k1_std, "k2_std": est.k2_std, "umbilic": est.umbilic, "method": est.method,
        "condition": est.condition,
        "fits": [{"name": f.name, "degree": f.degree, "half_window": f.half_window, "n_used": f.n_used,
                  "noise_std": f.noise_std, "noise_correlation": f.noise_correlation, "tangent_std": f.tangent_std}
                 for f in est.curve_fits],
        "notes": list(est.notes),
    }


def _truth_dict(t) -> dict[str, Any] | None:
    if t is None:
        return None
    return {"k1": t.k1, "k2": t.k2, "normal": t.normal, "d1": t.d1, "d2": t.d2, "point": t.point}


#: Noise-free verification sections are sampled at least this finely, mm, whatever the data
#: spacing (a coarse plan's patch is checked between its points too).
TRUTH_SPACING_MM = 0.25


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
        What to measure besides the scene's own pipeline (whose estimate and patch settings
        are the scene's ``[estimate]`` and ``[patch]``): ``other_from_verify`` (indices of
        three verification curves to fit a third patch from, as the thesis's Table 3.1 row
        "other"); ``jets`` (degree-2/4 osculating jets), ``libigl``,
        ``validation`` (Section 3.4.1), ``truth_curves`` (noise-free verification curves:
        exact sections for built-ins, an ideal sensor on the mesh otherwise) and
        ``geometry`` (store curves, patches and the mesh crop for figures); all booleans
        default to True except ``geometry``. Any other key is a ``ValueError``.

    Returns
    -------
    dict
        JSON-ready: ``reference_point_mm``, ``estimate``, ``truth.{exact, libigl}``,
        ``errors.{vs_exact, vs_libigl}``, ``patches.{plain, regularised[, other]}`` with
        ``tagc, err_data, err_verify, err_truth`` (mm), ``domain_mm`` (the patch domain's diameter), ``jets``, ``validation``,
        ``timing_s`` (CPU seconds per stage) and optionally ``geometry``.
    """
    o = {"jets": True, "libigl": True, "validation": True, "truth_curves": True, "geometry": False,
         "other_from_verify": None}
    unknown = sorted(set(options or {}) - set(o))
    if unknown:
        raise ValueError(f"unknown simulate options {unknown}; expected some of {sorted(o)} "
                         "(estimate and patch settings belong in the scene's [estimate] and [patch])")
    o.update(options or {})
    sc = validate_scene(scene, "<study scene>")
    m, smp, sen = sc["mesh"], sc["sampling"], sc["sensor"]
    run = SceneRun(clock=_clock)
    mesh = run.stage("load_mesh", lambda: _mesh(m["path"], str(m["units"]), float(m["resolution_mm"]),
                                                 float(m["noise_mm"]), int(m["noise_seed"])))
    sensor = RaycastSensor(mesh, sensor_effects(sc), standoff_mm=sen["standoff_mm"], min_points=sen["min_points"],
                           nthreads=worker_threads())
    run_pipeline(sc, mesh, sensor, run, libigl=o["libigl"], validation=o["validation"])
    timing = run.timing
    timing["pipeline"] = sum(timing[k] for k in PIPELINE_STAGES)
    approach, p, traced, data, verify = run.approach, run.reference, run.traces, run.data, run.verify
    est, plain, reg, truth_exact, truth_lg = run.estimate, run.plain, run.regularised, run.exact, run.libigl
    verify_planes = planes_from_angles(approach, verify_azimuths(smp["azimuths_deg"], smp["verify_curves"]),
                                       prefix="verify") if smp["verify_curves"] else []

    # noise-free verification curves: exact sections where the surface is known
    truth_pts = None
    if o["truth_curves"] and verify_planes:
        step = min(smp["spacing_mm"], TRUTH_SPACING_MM)
        if truth_exact is not None:
            n_pts = int(round(2 * smp["half_length_mm"] / step)) + 1
            tc = [analytic.section_curve(mesh.surface, truth_exact.point, pl.normal, pl.approach,
                                         smp["half_length_mm"], n_pts) for pl in verify_planes]
        else:
            ideal = RaycastSensor(mesh, None, standoff_mm=sen["standoff_mm"], nthreads=worker_threads())
            tc = [r.curve for r in ideal.trace_detailed(p, verify_planes, smp["half_length_mm"], step)
                  if not r.too_short]
        truth_pts = np.vstack([c.points for c in tc]) if tc else None

    data_pts = np.vstack([c.points for c in data])
    verify_pts = np.vstack([c.points for c in verify]) if verify else None

    def summary(patch, fit_pts, check_pts) -> dict[str, Any]:
        inside = in_domain(patch, check_pts) if check_pts is not None else np.zeros(0, bool)
        return {
            "tagc": patch.tagc,
            "err_data": patch.mean_abs_error(fit_pts),
            "err_verify": patch.mean_abs_error(check_pts) if check_pts is not None else None,
            "err_truth": error_in_domain(patch, truth_pts),
            "domain_mm": float(pdist(patch.domain).max()),
            "n_fit": len(fit_pts),
            "n_verify": 0 if check_pts is None else len(check_pts),
            "err_verify_inside": patch.mean_abs_error(check_pts[inside]) if inside.any() else None,
            "err_verify_outside": patch.mean_abs_error(check_pts[~inside]) if (~inside).any() else None,
            "n_verify_inside": int(inside.sum()), "n_verify_outside": int((~inside).sum()),
            "method": patch.method, "converged": patch.converged, "iterations": patch.iterations,
            "objective": patch.objective, "grid_points": len(patch.grid),
        }

    result: dict[str, Any] = {
        "reference_point_mm": p,
        "mesh": {"name": mesh.name, "faces": len(mesh.faces), "edge_mm": mesh.mean_edge_length},
        "curves": [{"name": r.name, "contacts": r.n_contacts, "requested": r.n_requested, "too_short": r.too_short} for r in traced],
        "estimate": estimate_dict(est),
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
        est_o = estimate_curvature(picked, p, **estimate_options(sc))
        other = fit_patch(picked, est_o, **patch_options(sc))
        result["patches"]["other"] = summary(other, np.vstack([c.points for c in picked]), np.vstack([c.points for c in rest]))
        result["estimate_other"] = estimate_dict(est_o)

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
        from ..truth import crop_mesh, mesh_index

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


def error_in_domain(patch, pts: np.ndarray | None) -> float | None:
    """Error (3.5) over the points inside the patch domain (None when there are none)."""
    if pts is None:
        return None
    inside = in_domain(patch, pts)
    return patch.mean_abs_error(pts[inside]) if inside.any() else None


def scene_task(scene: dict[str, Any], options: dict[str, Any] | None = None, label: str = "") -> dict[str, Any]:
    """Task wrapper of :func:`simulate`: expected failures become a recorded outcome."""
    try:
        out = simulate(scene, options)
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


def study_task(key: str, scene: dict[str, Any], options: dict[str, Any] | None = None, label: str = "") -> Task:
    return Task(key, "toolkit.studies.common:scene_task", {"scene": scene, "options": options or {}, "label": label})


def slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in text.lower()).strip("-")


def median_of(values: Sequence[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def ok_results(results: dict[str, dict], prefix: str) -> list[dict]:
    return [r for k, r in results.items() if k.startswith(prefix) and r.get("status") == "ok"]


def report_failures(report, results: dict[str, dict], prefix: str, title: str) -> None:
    """List, under ``title``, the results whose keys start with ``prefix`` and that failed."""
    failed = [dict(r, key=k) for k, r in results.items() if k.startswith(prefix) and r.get("status") != "ok"]
    if failed:
        report.failures(title, failed)
