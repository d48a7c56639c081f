"""Scene files: parse and validate a TOML experiment, run the whole pipeline on it.

A scene names a mesh, a reference point, the sampling planes, the sensor effects and the
patch settings (the schema is in :data:`SCHEMA`; see ``experiments/scenes/`` for examples).
:func:`run_scene` loads the mesh, snaps the reference point onto it along the approach,
senses the data and verification curves, estimates the principal curvatures, fits the plain
and the regularised patches, computes the ground truth (libigl on a crop; exact for built-in
meshes) and the Section 3.4.1 mesh validation, and returns a JSON-ready dict with per-stage
timings. ``touchpatch run SCENE.toml [--json OUT.json] [--meshes DIR]`` does the same from
the command line (:func:`add_cli`). That dict is built by :func:`scene_result`, which the
studies' :func:`toolkit.studies.common.simulate` uses too: one result schema, documented key
by key in ``docs/scene_format.md`` ("Result schema").

Units: ``reference.point`` and the reported ``reference_point`` are in mesh units; every
other length is in mm and every curvature in 1/mm, in the toolkit's sign convention.
Built-in meshes (``path = "builtin:NAME"``) are in mm.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence, get_args

import numpy as np
from scipy.spatial.distance import pdist

from .curves import MAX_FIT_DEGREE, DataCurve, jumps
from .estimate import ESTIMATORS, CurvatureEstimate, DegenerateSampling, Method as EstimateMethod, estimate_curvature
from .geometry import as_unit3
from .mesh import BUILTIN_PREFIX, Mesh, MeshFileError, builtin_mesh, load_mesh, parse_units
from .patch import (
    DEFAULT_GRID_POINTS, DEFAULT_MAX_ITER, DEFAULT_TOL, MAX_GRID_POINTS, MongePatch, PatchMethod, fit_patch, in_domain,
)
from .execution.tasks import jsonable
from .sensing import (
    BeamBending,
    OutOfPlaneDeviation,
    PositionNoise,
    ProbeTip,
    RaycastSensor,
    ReachLimit,
    SampleSpacing,
    CurveTooShort,
    SensingError,
    SensorEffects,
    planes_from_angles,
)
from .verdict import judge_estimate
from .truth import CurvatureTruth, LibiglSettings, curvature_errors, exact_truth, libigl_curvature, mesh_validation
from .cli import json_file_option, meshes_dir_option

MESHES_ENV = "TOUCHPATCH_MESHES"
"""Environment variable naming a folder where relative mesh paths are also looked up."""


class SceneError(ValueError):
    """A scene file is unreadable or invalid; the message names the file, key and value."""


# ----------------------------------------------------------------------------- schema

_Check = Callable[[Any], bool]


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _positive(v: Any) -> bool:
    return _number(v) and v > 0


def _nonneg(v: Any) -> bool:
    return _number(v) and v >= 0


def _vec3(v: Any) -> bool:
    return isinstance(v, list) and len(v) == 3 and all(_number(x) for x in v)


def _angles(v: Any) -> bool:
    return isinstance(v, list) and len(v) >= 1 and all(_number(x) for x in v)


def _int_ge(lo: int) -> _Check:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= lo


def _one_of(values: tuple[str, ...]) -> tuple[_Check, str]:
    """A check that a value is one of ``values``, and the text saying so ("'a', 'b' or 'c'")."""
    quoted = [repr(v) for v in values]
    return (lambda v: v in values), ", ".join(quoted[:-1]) + " or " + quoted[-1]


def _units(v: Any) -> bool:
    try:
        parse_units(v)
        return True
    except ValueError:
        return False


SCHEMA: dict[str, dict[str, tuple[_Check, str, Any]]] = {
    "mesh": {
        "path": (lambda v: isinstance(v, str) and v != "", "a file path or 'builtin:NAME'", None),
        "units": (_units, "'mm', 'cm', 'm' or a positive number of mm per unit", "mm"),
        "resolution_mm": (_positive, "a positive number (built-in meshes only)", 1.5),
        "noise_mm": (_nonneg, "a number >= 0 (built-in meshes only)", 0.0),
        "noise_seed": (_int_ge(0), "an integer >= 0 (built-in meshes only)", 0),
    },
    "reference": {
        "point": (_vec3, "three numbers (mesh units)", None),
        "approach": (_vec3, "three numbers, not all zero", None),
    },
    "sampling": {
        "azimuths_deg": (_angles, "a non-empty list of numbers (degrees)", None),
        "tilts_deg": (_angles, "a list of numbers (degrees), one per azimuth", None),
        "half_length_mm": (_positive, "a positive number (mm)", None),
        "spacing_mm": (_positive, "a positive number (mm)", None),
        "verify_curves": (_int_ge(0), "an integer >= 0", 0),
    },
    "sensor": {
        "noise_mm": (_nonneg, "a number >= 0 (mm)", None),
        "noise_off_plane_mm": (_nonneg, "a number >= 0 (mm)", None),
        "seed": (_int_ge(0), "an integer >= 0", 0),
        "spacing_along": (lambda v: v in ("track", "arc"), "'track' or 'arc'", None),
        "spacing_jitter_mm": (_nonneg, "a number >= 0 (mm)", None),
        "tip_radius_mm": (_positive, "a positive number (mm)", None),
        "recover_contact": (lambda v: isinstance(v, bool), "true or false", False),
        "deviation_mm": (_nonneg, "a number >= 0 (mm)", None),
        "deviation_correlation_mm": (_nonneg, "a number >= 0 (mm)", 0.0),
        "max_slope_deg": (lambda v: _number(v) and 0 < v <= 90, "a number in (0, 90] (degrees)", None),
        "bending_force_n": (_nonneg, "a number >= 0 (N)", None),
        "bending_error_mm_per_n": (_number, "a number (mm/N)", None),
        "bending_force_sigma_n": (_nonneg, "a number >= 0 (N)", 0.0),
        "standoff_mm": (_positive, "a positive number (mm)", None),
        "min_points": (_int_ge(1), "an integer >= 1", 5),
    },
    "estimate": {
        "estimator": (*_one_of(ESTIMATORS), ESTIMATORS[0]),
        "method": (*_one_of(get_args(EstimateMethod)), "auto"),
        "fit_degree": (lambda v: _int_ge(2)(v) and v <= MAX_FIT_DEGREE, f"an integer from 2 to {MAX_FIT_DEGREE}", None),
        "fit_half_window_mm": (_positive, "a positive number (mm)", None),
    },
    "patch": {
        "degree": (_int_ge(3), "an integer >= 3", 4),
        "tagc_weight": (_nonneg, "a number >= 0", 0.3),
        "method": (*_one_of(get_args(PatchMethod)), "fast"),
        "grid_points": (lambda v: _int_ge(1)(v) and v <= MAX_GRID_POINTS, f"an integer from 1 to {MAX_GRID_POINTS}",
                        DEFAULT_GRID_POINTS),
        "grid_spacing_mm": (_positive, "a positive number (mm)", None),
        "tol": (lambda v: _positive(v) and v < 1, "a number in (0, 1)", DEFAULT_TOL),
        "max_iter": (_int_ge(1), "an integer >= 1", DEFAULT_MAX_ITER),
    },
    "truth": {
        "libigl_radius": (_int_ge(1), "an integer >= 1 (rings)", 5),
        "crop_radius_mm": (_positive, "a positive number (mm)", None),
    },
}
"""Section -> key -> (check, what is expected, default). A default of None with no entry in
:data:`REQUIRED` means "absent: not modelled"."""

REQUIRED = {
    "mesh": ("path",),
    "reference": ("point", "approach"),
    "sampling": ("azimuths_deg", "half_length_mm", "spacing_mm"),
}


@dataclass(frozen=True)
class Scene:
    """A validated scene. ``values[section][key]`` holds every key, defaults filled in."""

    path: Path
    values: dict[str, dict[str, Any]] = field(repr=False)
    mesh_path: str = ""

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.values[section]


def parse_scene(path: str | Path) -> Scene:
    """Read and validate a scene file.

    Raises
    ------
    SceneError
        Missing or unreadable file, TOML syntax error, unknown section or key, missing
        required key, or a value of the wrong kind; the message names the file, the key
        (``section.key``) and the offending value.
    """
    p = Path(path)
    return validate_scene(read_toml(p, "scene file", SceneError), p)


def read_toml(path: Path, what: str, error: type[ValueError]) -> dict[str, Any]:
    """The parsed TOML file ``path``; ``error`` naming ``what`` and the file when it is
    missing, unreadable or not valid TOML."""
    if not path.is_file():
        raise error(f"{what} not found: {path}")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


def validate_scene(raw: dict[str, Any], path: Path | str = "<scene>") -> Scene:
    """Validate a parsed scene dict (see :func:`parse_scene`)."""
    where = str(path)
    for section, value in raw.items():
        if section not in SCHEMA:
            raise SceneError(f"{where}: unknown section [{section}]; expected one of {sorted(SCHEMA)}")
        if not isinstance(value, dict):
            raise SceneError(f"{where}: {section} must be a table [{section}], got {value!r}")
    values: dict[str, dict[str, Any]] = {}
    for section, keys in SCHEMA.items():
        given = raw.get(section, {})
        for key in given:
            if key not in keys:
                raise SceneError(f"{where}: unknown key {section}.{key} = {given[key]!r}; expected one of {sorted(keys)}")
        for key in REQUIRED.get(section, ()):
            if key not in given:
                raise SceneError(f"{where}: missing required key {section}.{key}")
        out = {}
        for key, (check, expected, default) in keys.items():
            if key in given:
                if not check(given[key]):
                    raise SceneError(f"{where}: {section}.{key} must be {expected}, got {given[key]!r}")
                out[key] = given[key]
            else:
                out[key] = default
        values[section] = out
    s = values["sampling"]
    if s["tilts_deg"] is not None and len(s["tilts_deg"]) != len(s["azimuths_deg"]):
        raise SceneError(
            f"{where}: sampling.tilts_deg has {len(s['tilts_deg'])} entries but sampling.azimuths_deg has "
            f"{len(s['azimuths_deg'])}: {s['tilts_deg']!r}"
        )
    if s["spacing_mm"] > s["half_length_mm"]:
        raise SceneError(f"{where}: sampling.spacing_mm = {s['spacing_mm']!r} exceeds sampling.half_length_mm = {s['half_length_mm']!r}")
    if all(x == 0 for x in values["reference"]["approach"]):
        raise SceneError(f"{where}: reference.approach must be a non-zero direction, got {values['reference']['approach']!r}")
    sensor = values["sensor"]
    if (sensor["bending_force_n"] is None) != (sensor["bending_error_mm_per_n"] is None):
        raise SceneError(f"{where}: sensor.bending_force_n and sensor.bending_error_mm_per_n go together (got only one)")
    est = values["estimate"]
    if est["estimator"] == "joint" and est["method"] != "auto":
        raise SceneError(f"{where}: estimate.method = {est['method']!r} is a step of the per-curve estimator; "
                         "add estimate.estimator = \"per-curve\" (the joint fit solves for the principal curvatures directly)")
    given_patch = raw.get("patch", {})
    if "grid_points" in given_patch and "grid_spacing_mm" in given_patch:
        raise SceneError(f"{where}: patch.grid_points = {given_patch['grid_points']!r} and patch.grid_spacing_mm = "
                         f"{given_patch['grid_spacing_mm']!r} both set the TAGC grid; give one")
    return Scene(path=Path(path), values=values, mesh_path=values["mesh"]["path"])


def sensor_effects(scene: Scene) -> SensorEffects:
    """The :class:`SensorEffects` a scene asks for (absent keys: effect not modelled)."""
    s = scene["sensor"]
    seed = s["seed"]
    spacing = None
    if s["spacing_along"] is not None or s["spacing_jitter_mm"] is not None:
        spacing = SampleSpacing(s["spacing_along"] or "track", s["spacing_jitter_mm"] or 0.0, seed)
    return SensorEffects(
        noise=(PositionNoise(s["noise_mm"] or 0.0, seed, s["noise_off_plane_mm"])
               if s["noise_mm"] is not None or s["noise_off_plane_mm"] is not None else None),
        spacing=spacing,
        tip=ProbeTip(s["tip_radius_mm"], s["recover_contact"]) if s["tip_radius_mm"] is not None else None,
        deviation=(
            OutOfPlaneDeviation(s["deviation_mm"], s["deviation_correlation_mm"], seed)
            if s["deviation_mm"] is not None else None
        ),
        reach=ReachLimit(s["max_slope_deg"]) if s["max_slope_deg"] is not None else None,
        bending=(
            BeamBending(s["bending_force_n"], s["bending_error_mm_per_n"], s["bending_force_sigma_n"], seed)
            if s["bending_force_n"] is not None else None
        ),
    )


def estimate_options(scene: Scene) -> dict[str, Any]:
    """Keyword arguments of :func:`~toolkit.estimate.estimate_curvature` from ``[estimate]``."""
    e = scene["estimate"]
    return {"estimator": e["estimator"], "method": e["method"], "degree": e["fit_degree"],
            "half_window": e["fit_half_window_mm"]}


def patch_options(scene: Scene, regularised: bool = True) -> dict[str, Any]:
    """Keyword arguments of :func:`~toolkit.patch.fit_patch` from ``[patch]``: the plain fit
    (``regularised`` false: ``tagc_weight`` 0) shares the degree and the TAGC grid."""
    p = scene["patch"]
    grid = {"grid_spacing": p["grid_spacing_mm"]} if p["grid_spacing_mm"] is not None else {"grid_points": p["grid_points"]}
    if not regularised:
        return {"degree": p["degree"], "tagc_weight": 0.0, **grid}
    return {"degree": p["degree"], "tagc_weight": p["tagc_weight"], "method": p["method"], "tol": p["tol"],
            "max_iter": p["max_iter"], **grid}


def resolve_mesh_path(scene: Scene, meshes_dir: str | Path | None = None) -> str:
    """Where the scene's mesh is: ``builtin:NAME``, an absolute path, or a path relative to
    ``meshes_dir`` (when given), the scene file's folder, or ``$TOUCHPATCH_MESHES``, first
    found wins. Raises :class:`MeshFileError` naming every place tried."""
    text = scene.mesh_path
    if text.startswith(BUILTIN_PREFIX):
        return text
    rel = Path(text).expanduser()
    if rel.is_absolute():
        return str(rel)
    candidates = []
    if meshes_dir is not None:
        candidates.append(Path(meshes_dir) / rel)
    candidates.append(scene.path.parent / rel)
    if os.environ.get(MESHES_ENV):
        candidates.append(Path(os.environ[MESHES_ENV]) / rel)
    for c in candidates:
        if c.is_file():
            return str(c)
    raise MeshFileError(f"mesh file {text!r} (mesh.path in {scene.path}) not found; tried " + ", ".join(str(c) for c in candidates))


def scene_toml(scene: dict[str, Any], header: str = "") -> str:
    """A scene dict as TOML (floats written with ``repr``: they read back bit for bit)."""

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, float):
            return repr(v)
        return str(v)

    out = [f"# {line}" for line in header.splitlines()] + ([""] if header else [])
    for section, keys in scene.items():
        out.append(f"[{section}]")
        out.extend(f"{k} = {val(v)}" for k, v in keys.items())
        out.append("")
    return "\n".join(out)


# ----------------------------------------------------------------------------- run


def verify_azimuths(data_az: list[float], n: int) -> list[float]:
    """``n`` azimuths spread over 180 deg, offset half a step (between data planes)."""
    start = float(data_az[0])
    return [start + (i + 0.5) * 180.0 / n for i in range(n)]


def load_scene_mesh(m: dict[str, Any], where: str) -> Mesh:
    """The mesh of a validated ``[mesh]`` section ``m`` found at ``where``
    (:func:`resolve_mesh_path`): a built-in generated at the section's ``resolution_mm`` and
    mesh noise, or the file read in the section's ``units``.

    Raises
    ------
    toolkit.mesh.MeshFileError
        Unreadable, or implausibly sized in its units.
    """
    if where.startswith(BUILTIN_PREFIX):
        return builtin_mesh(where[len(BUILTIN_PREFIX):], m["resolution_mm"], m["noise_mm"], m["noise_seed"])
    return load_mesh(where, m["units"])


def _fmt(x: float | None, spec: str = ".5f") -> str:
    return "n/a" if x is None else format(x, spec)


@dataclass
class SceneRun:
    """What the pipeline of one scene produced, filled stage by stage (:func:`run_pipeline`).

    A caller that catches a failure keeps every stage that finished before it. Lengths in
    mm, curvatures in 1/mm; ``timing`` holds wall seconds per stage.
    """

    approach: np.ndarray | None = None
    reference: np.ndarray | None = None
    exact: Any = None
    libigl: Any = None
    traces: list = field(default_factory=list)
    data: list = field(default_factory=list)
    verify: list = field(default_factory=list)
    estimate: Any = None
    plain: Any = None
    regularised: Any = None
    validation: Any = None
    timing: dict[str, float] = field(default_factory=dict)
    clock: Callable[[], float] = time.perf_counter

    def stage(self, name: str, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` and record its time on :attr:`clock` (wall seconds by default) as ``name``."""
        t = self.clock()
        try:
            return fn()
        finally:
            self.timing[name] = self.clock() - t


def sense_scene(
    scene: Scene,
    mesh: Mesh,
    sensor: RaycastSensor,
    run: SceneRun | None = None,
    *,
    libigl: bool = True,
) -> SceneRun:
    """The sensing half of :func:`run_pipeline`: the data and verification curves and the truth.

    Snaps the reference point onto the mesh along the approach, computes the ground truth
    (exact where the mesh knows its surface, libigl on a crop unless ``libigl`` is false) and
    senses the data and verification curves, filling ``run`` (a new :class:`SceneRun` by
    default): ``approach``, ``reference``, ``exact``, ``libigl``, ``traces``, ``data`` and
    ``verify``. Whoever needs a scene's curves without its estimate and patches (the
    estimator benchmarks) starts here.

    Raises
    ------
    SensingError
        No surface along the approach, or a data curve too short (named).
    """
    ref, smp, tr = scene["reference"], scene["sampling"], scene["truth"]
    run = run if run is not None else SceneRun()
    a = run.approach = as_unit3(ref["approach"], "reference.approach")
    p = run.reference = run.stage("snap", lambda: sensor.snap_to_surface(np.asarray(ref["point"], float) * mesh.mm_per_unit, a))
    run.exact = run.stage("truth_exact", lambda: exact_truth(mesh.surface, p) if mesh.surface is not None else None)
    if libigl:
        settings = LibiglSettings(radius=tr["libigl_radius"], crop_radius_mm=tr["crop_radius_mm"])
        run.libigl = run.stage("truth_libigl", lambda: libigl_curvature(mesh, p, settings, outward=-a))

    data_planes = planes_from_angles(a, smp["azimuths_deg"], smp["tilts_deg"], prefix="data")
    n_verify = smp["verify_curves"]
    verify_planes = planes_from_angles(a, verify_azimuths(smp["azimuths_deg"], n_verify), prefix="verify") if n_verify else []
    run.traces = run.stage("sense", lambda: sensor.trace_detailed(p, data_planes + verify_planes, smp["half_length_mm"], smp["spacing_mm"]))
    data_traces = run.traces[: len(data_planes)]
    short = [r for r in data_traces if r.too_short]
    if short:
        raise CurveTooShort(short, sensor.min_points)
    run.data = [r.curve for r in data_traces]
    run.verify = [r.curve for r in run.traces[len(data_planes):] if not r.too_short]
    return run


def run_pipeline(
    scene: Scene,
    mesh: Mesh,
    sensor: RaycastSensor,
    run: SceneRun | None = None,
    *,
    libigl: bool = True,
    validation: bool = True,
) -> SceneRun:
    """The pipeline of one validated scene on a loaded mesh and a configured sensor.

    Senses the scene (:func:`sense_scene`: snap, ground truth, data and verification
    curves), estimates (the ``[estimate]`` settings, :func:`estimate_options`), fits the
    plain and the regularised patch (the ``[patch]`` settings, :func:`patch_options`) and
    runs the Section 3.4.1 mesh validation (unless ``validation`` is false), filling ``run``
    (a new :class:`SceneRun` by default) as it goes.

    Raises
    ------
    SensingError
        No surface along the approach, or a data curve too short (named).
    DegenerateSampling
        The sampling planes cannot determine the curvatures.
    """
    return reconstruct_scene(scene, mesh, sense_scene(scene, mesh, sensor, run, libigl=libigl), validation=validation)


def reconstruct_scene(scene: Scene, mesh: Mesh, run: SceneRun, *, validation: bool = True) -> SceneRun:
    """The reconstruction half of :func:`run_pipeline`, on the curves of a sensed ``run``
    (:func:`sense_scene`): the estimate, the plain and the regularised patch, and the mesh
    validation unless ``validation`` is false, filling ``run`` as it goes. Whoever edits the
    sensed curves first (an exploration cutting a curve where it jumps) continues here.

    Raises
    ------
    DegenerateSampling
        The sampling planes cannot determine the curvatures.
    """
    p = run.reference
    est = run.estimate = run.stage("estimate", lambda: estimate_curvature(run.data, p, **estimate_options(scene)))
    run.plain = run.stage("patch_plain", lambda: fit_patch(run.data, est, **patch_options(scene, regularised=False)))
    run.regularised = run.stage("patch_regularised", lambda: fit_patch(run.data, est, **patch_options(scene)))
    if validation:
        run.validation = run.stage("mesh_validation", lambda: mesh_validation(mesh, run.data, est, height=run.regularised))
    return run


def configured_sensor(scene: Scene, mesh: Mesh, nthreads: int = 0) -> RaycastSensor:
    """A ray-cast sensor on ``mesh`` with the scene's effects, stand-off and minimum points
    (``nthreads``: Open3D threads, 0 for all)."""
    sen = scene["sensor"]
    return RaycastSensor(mesh, sensor_effects(scene), standoff_mm=sen["standoff_mm"], min_points=sen["min_points"],
                         nthreads=nthreads)


def estimate_dict(est: CurvatureEstimate) -> dict[str, Any]:
    """The result schema's ``estimate`` (``docs/scene_format.md``, "Result schema") of an estimate."""
    return {
        "k1": est.k1, "k2": est.k2, "normal": est.normal, "d1": est.d1, "d2": est.d2,
        "k1_std": est.k1_std, "k2_std": est.k2_std, "umbilic": est.umbilic, "estimator": est.estimator,
        "method": est.method, "condition": est.condition, "normal_std_deg": float(np.degrees(est.normal_std)),
        "fits": [{"name": f.name, "degree": f.degree, "half_window": f.half_window, "n_used": f.n_used,
                  "noise_std": f.noise_std, "noise_correlation": f.noise_correlation, "tangent_std": f.tangent_std}
                 for f in est.curve_fits],
        "joint": None if est.joint is None else {
            "degree": est.joint.degree, "half_window": est.joint.half_window, "n_used": est.joint.n_used,
            "noise_std": est.joint.noise_std, "noise_correlation": est.joint.noise_correlation},
        "notes": list(est.notes),
    }


def _mean_abs_or_none(patch: MongePatch, points: np.ndarray) -> float | None:
    return patch.mean_abs_error(points) if len(points) else None


def patch_summary(patch: MongePatch, data_pts: np.ndarray, verify_pts: np.ndarray | None) -> dict[str, Any]:
    """The result schema's per-patch summary (``patches.plain``, ``patches.regularised``).

    Parameters
    ----------
    patch : MongePatch
    data_pts : (n, 3) float
        The data points it was fitted to, mm.
    verify_pts : (m, 3) float or None
        The verification points, mm (None: no verification curve).

    Returns
    -------
    dict
        Errors (3.5) in mm: ``err_data``, ``err_verify`` (all verification points, as the
        thesis), ``err_verify_inside`` / ``err_verify_outside`` (those projecting inside /
        outside the patch domain, :func:`~toolkit.patch.in_domain`; None when there are
        none) with their counts, and the fit's own figures (see the schema).
    """
    verify = np.zeros((0, 3)) if verify_pts is None else verify_pts
    inside = in_domain(patch, verify) if len(verify) else np.zeros(0, bool)
    return {
        "degree": patch.degree,
        "tagc_weight": patch.tagc_weight,
        "tagc": patch.tagc,
        "err_data": patch.mean_abs_error(data_pts),
        "err_verify": _mean_abs_or_none(patch, verify),
        "err_verify_inside": _mean_abs_or_none(patch, verify[inside]),
        "err_verify_outside": _mean_abs_or_none(patch, verify[~inside]),
        "n_fit": len(data_pts),
        "n_verify": len(verify),
        "n_verify_inside": int(inside.sum()),
        "n_verify_outside": int((~inside).sum()),
        "domain_mm": float(pdist(patch.domain).max()),
        "method": patch.method,
        "converged": patch.converged,
        "iterations": patch.iterations,
        "objective": patch.objective,
        "grid_points": len(patch.grid),
        # how many of the free coefficients the curves determine (exact normal sections:
        # (d - 1)(d - 2) / 2 fewer, the folds the TAGC term is there to settle)
        "rank": patch.rank,
        "free_coefficients": len(patch.exponents),
        "condition": patch.condition,
    }


def _truth_dict(t: CurvatureTruth | None) -> dict[str, Any] | None:
    return None if t is None else t.as_dict()


def frame_geometry(est: CurvatureEstimate, data: Sequence[DataCurve], verify: Sequence[DataCurve],
                   plain: MongePatch, regularised: MongePatch) -> dict[str, Any]:
    """What the report's patch figures draw (``toolkit.report.fig_patches_with_curves``):
    ``frame`` (4 x 4, frame -> world), the ``data`` and ``verify`` curves' points in the
    estimate's Darboux frame (lists of (n, 3) arrays, mm) and the ``plain`` and ``regularised``
    patches (``coefficients`` as ``[i, j, a_ij]``, ``domain``, ``frame``)."""

    def patch(p: MongePatch) -> dict[str, Any]:
        return {"coefficients": [[i, j, a] for (i, j), a in p.coefficients.items()], "domain": p.domain, "frame": p.frame}

    return {"frame": est.frame, "data": [est.to_frame(c.points) for c in data],
            "verify": [est.to_frame(c.points) for c in verify], "plain": patch(plain), "regularised": patch(regularised)}


def mesh_crop_geometry(est: CurvatureEstimate, mesh: Mesh, half: float) -> dict[str, Any]:
    """The mesh the report's mesh figures draw (``toolkit.report.fig_tangent_projection``,
    ``fig_patch_over_mesh``): ``vertices`` in the estimate's Darboux frame (mm) and ``faces``
    of the crop within ``1.6 half`` mm of the reference point (:func:`toolkit.truth.crop_mesh`),
    its sheet there (vertices less than ``half / 2`` below the tangent plane), not the far side."""
    from .truth import crop_mesh, mesh_index

    cv, cf = crop_mesh(mesh.vertices, mesh.faces, est.reference, 1.6 * half, index=mesh_index(mesh))
    lv = est.to_frame(cv)
    keep = lv[:, 2] > -0.5 * half
    return {"vertices": lv, "faces": cf[keep[cf].all(axis=1)]}


def scene_result(scene: Scene, mesh: Mesh, run: SceneRun, mesh_file: str, scene_file: str | None = None) -> dict[str, Any]:
    """The result of one scene's pipeline in the one result schema of ``touchpatch run`` and
    of a report's stored results (``REPORT/results/results.sqlite``, one record per task:
    ``python -m toolkit.execution.store REPORT/results KEY`` prints one; every key, its unit and
    when it is null: ``docs/scene_format.md``, section "Result schema").

    Parameters
    ----------
    scene : Scene
        The validated scene.
    mesh : Mesh
        Its loaded mesh.
    run : SceneRun
        What :func:`run_pipeline` produced (every stage finished; ``libigl`` and
        ``validation`` may be None when the caller skipped them).
    mesh_file : str
        Where the mesh came from (a path or ``builtin:NAME``).
    scene_file : str, optional
        The scene file (None for a scene given as a dict).

    Returns
    -------
    dict
        JSON-ready (lists, numbers, None). Lengths in mm, curvatures in 1/mm (convex
        negative), angles in degrees, except ``reference_point`` (mesh units).
    """
    unit, p, est = mesh.mm_per_unit, run.reference, run.estimate
    truth = {"exact": _truth_dict(run.exact), "libigl": _truth_dict(run.libigl)}
    e = estimate_dict(est)
    data_pts = np.vstack([c.points for c in run.data])
    verify_pts = np.vstack([c.points for c in run.verify]) if run.verify else None
    return jsonable({
        "scene_file": scene_file,
        "mesh": {"name": mesh.name, "file": mesh_file, "mm_per_unit": unit, "faces": len(mesh.faces),
                 "edge_mm": mesh.mean_edge_length, "report": mesh.report.__dict__},
        "reference_point": p / unit,
        "reference_point_mm": p,
        "approach": run.approach,
        "noise_mm": scene["sensor"]["noise_mm"] or 0.0,
        "curves": [
            {"name": r.name, "requested": r.n_requested, "contacts": r.n_contacts, "misses": r.n_misses,
             "gaps": r.n_gaps, "too_short": r.too_short,
             "jump_mm": None if r.curve is None else longest_jump_mm(r.curve.points, scene["sampling"]["spacing_mm"])}
            for r in run.traces
        ],
        "estimate": e,
        "truth": truth,
        "errors": {"vs_exact": curvature_errors(e, truth["exact"]), "vs_libigl": curvature_errors(e, truth["libigl"]),
                   "libigl_vs_exact": curvature_errors(truth["libigl"], truth["exact"])},
        "verdict": {side: None if truth[side] is None else judge_estimate(e, truth[side]).as_dict()
                    for side in ("exact", "libigl")},
        "patches": {name: patch_summary(patch, data_pts, verify_pts)
                    for name, patch in (("plain", run.plain), ("regularised", run.regularised))},
        "validation": run.validation.as_dict() if run.validation is not None else None,
        "timing_s": dict(run.timing),
    })


def run_scene(path: str | Path, meshes_dir: str | Path | None = None) -> dict[str, Any]:
    """Run the whole pipeline on a scene file and return the result as a JSON-ready dict.

    Parameters
    ----------
    path : str or Path
        The scene TOML file.
    meshes_dir : str or Path, optional
        Folder searched first for a relative ``mesh.path``.

    Returns
    -------
    dict
        :func:`scene_result` (the result schema of ``docs/scene_format.md``), with the
        libigl truth and the mesh validation always computed, and ``timing_s`` in wall
        seconds per stage, ``parse`` and ``total`` included.

    Raises
    ------
    SceneError, MeshFileError
        Invalid scene or mesh.
    SensingError
        No surface along the approach, or a curve too short (named).
    DegenerateSampling
        The sampling planes cannot determine the curvatures.
    """
    t_start = time.perf_counter()
    run = SceneRun()
    scene = run.stage("parse", lambda: parse_scene(path))
    mesh_file = resolve_mesh_path(scene, meshes_dir)
    mesh = run.stage("load_mesh", lambda: load_scene_mesh(scene["mesh"], mesh_file))
    run_pipeline(scene, mesh, configured_sensor(scene, mesh), run)
    run.timing["total"] = time.perf_counter() - t_start
    return scene_result(scene, mesh, run, mesh_file, str(scene.path))


def longest_jump_mm(points: np.ndarray, spacing_mm: float = 0.0) -> float | None:
    """The longest jump of a curve's contacts ``(n, 3)`` mm (:func:`toolkit.curves.jumps`), mm;
    None when it does not jump (the result schema's ``curves[].jump_mm``)."""
    _, length = jumps(points, spacing_mm)
    return float(length.max()) if len(length) else None


def curves_line(curves: Sequence[dict[str, Any]], counts: Callable[[dict[str, Any]], str]) -> str:
    """``"curves: data0 41/41, data1 41/41 (jumps 20 mm: it may have left the local surface)"``
    of the result schema's ``curves``, each with ``counts(curve)``."""
    def one(c: dict[str, Any]) -> str:
        jump = c.get("jump_mm")
        return f"{c['name']} {counts(c)}" + ("" if jump is None else
                                               f" (jumps {jump:.3g} mm: it may have left the local surface)")
    return "curves: " + ", ".join(one(c) for c in curves)


def summary(result: dict[str, Any]) -> str:
    """A readable multi-line summary of a :func:`run_scene` result."""
    head = [
        f"scene {result['scene_file']}: mesh {result['mesh']['name']} ({result['mesh']['faces']} faces)",
        f"reference point (mesh units) {np.round(result['reference_point'], 6).tolist()} "
        f"(the scene's point snapped onto the mesh along the approach {np.round(result['approach'], 6).tolist()})",
        curves_line(result["curves"], lambda c: f"{c['contacts']}/{c['requested']}"),
    ]
    return "\n".join(head + summary_lines(result))


def summary_lines(result: dict[str, Any]) -> list[str]:
    """The lines of :func:`summary` after the scene, point and curves: curvatures, verdicts,
    patches, mesh validation, notes, timing; a truth or a validation that is null (recorded
    data without a scan) has no line."""
    e, t, pt, mv = result["estimate"], result["truth"], result["patches"], result["validation"]
    lines = [
        f"{'':18s} {'k1 (1/mm)':>11s} {'k2 (1/mm)':>11s}",
        f"{'estimate':18s} {e['k1']:11.5f} {e['k2']:11.5f}" + ("  [umbilic]" if e["umbilic"] else ""),
        f"{'  its std':18s} {e['k1_std']:11.5f} {e['k2_std']:11.5f}",
    ]
    if t["libigl"] is not None:
        lines.append(f"{'libigl (crop)':18s} {t['libigl']['k1']:11.5f} {t['libigl']['k2']:11.5f}")
    if t["exact"] is not None:
        lines.append(f"{'exact':18s} {t['exact']['k1']:11.5f} {t['exact']['k2']:11.5f}")
        d = result["errors"]["libigl_vs_exact"]
        if d is not None:
            lines.append(f"{'libigl - exact':18s} {d['dk1']:11.5f} {d['dk2']:11.5f}")
    v = result["verdict"]
    if v["exact"] is not None:
        lines.append(f"verdict against the exact truth: {v['exact']['outcome']}: {v['exact']['why']}")
    if v["libigl"] is not None:
        lines.append(f"agreement with libigl ({'a check' if v['exact'] is not None else 'not a truth on a scan'}): "
                     f"{v['libigl']['outcome']}: {v['libigl']['why']}")
    lines.append(f"{'patch':18s} {'TAGC':>9s} {'data err (mm)':>14s} {'verify err (mm)':>16s}")
    for label in ("plain", "regularised"):
        q = pt[label]
        lines.append(f"{label:18s} {q['tagc']:9.4f} {q['err_data']:14.4f} {_fmt(q['err_verify'], '16.4f'):>16s}")
    if mv is not None:
        lines.append(
            f"mesh validation (Sec. 3.4.1): data vs mesh {_fmt(mv['error_data_mm'], '.4f')} mm, "
            f"regularised patch vs mesh {_fmt(mv['error_height_mm'], '.4f')} mm over {mv['n_selected']} vertices"
        )
    lines += [f"estimate note: {note}" for note in e["notes"]]
    lines.append("timing (s): " + ", ".join(f"{k} {v:.3f}" for k, v in result["timing_s"].items()))
    return lines


def _cmd_run(args: argparse.Namespace) -> int:
    try:
        result = run_scene(args.scene, meshes_dir=args.meshes)
    except (SensingError, DegenerateSampling, MeshFileError, SceneError) as err:
        print(f"touchpatch run: error: {err}", file=sys.stderr)
        return 2
    print(summary(result))
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        print(f"wrote {out}")
    return verdict_exit_status(result["verdict"], "run")


def verdict_exit_status(verdict: dict[str, Any], command: str) -> int:
    """The exit status of ``command`` (``run``, ``fit``) for a result's ``verdict``, as the
    stability study's: 1 when the verdict against the truth (the exact one, else libigl's on a
    scan) is a silently wrong answer (``FAILURE``), and says so on stderr; 0 otherwise (a
    flagged or overconfident estimate is reported, not failed; recorded data without a scan
    have no verdict)."""
    side = "exact" if verdict["exact"] is not None else "libigl"
    if verdict[side] is None or verdict[side]["outcome"] != "FAILURE":
        return 0
    print(f"touchpatch {command}: the estimate is a silently wrong answer against the {side} truth (FAILURE): "
          "exit 1", file=sys.stderr)
    return 1


def add_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``touchpatch run SCENE.toml [--json OUT.json] [--meshes DIR]``."""
    p = subparsers.add_parser(
        "run", help="run one experiment from a TOML scene file",
        epilog="Exit status: 0 when the run finished (its verdict printed), 1 when the verdict against the truth "
               "(the exact one, else libigl's on a scan) is FAILURE, a silently wrong answer; 2 on bad input.")
    p.add_argument("scene", help="scene file (.toml)")
    p.add_argument("--json", metavar="OUT.json", type=json_file_option, default=None, help="write the full result as JSON")
    p.add_argument("--meshes", metavar="DIR", type=meshes_dir_option, default=None,
                   help="folder searched first for relative mesh paths")
    p.set_defaults(func=_cmd_run)
    return p
