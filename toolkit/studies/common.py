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

from .. import analytic
from ..bounds import statistical_floor
from ..estimate import ESTIMATORS, estimate_curvature
from ..geometry import frame_matrix
from ..jets import osculating_jet
from ..mesh import BUILTIN_PREFIX, UNITS_MM, Mesh, builtin_mesh, load_mesh
from ..patch import error_in_domain, in_domain  # noqa: F401  (re-exported: studies import them from here)
from ..execution.tasks import THREADS_ENV, Task
from ..scene import (  # noqa: F401  (estimate_dict re-exported)
    SceneRun, configured_sensor, estimate_dict, frame_geometry, mesh_crop_geometry, run_pipeline, scene_result, validate_scene, verify_azimuths,
)
from ..sensing import RaycastSensor, SensingError, planes_from_angles
from ..truth import angle_between_deg, curvature_errors  # noqa: F401  (angle_between_deg re-exported)


HERE = Path(__file__).resolve().parents[2]
#: Development fallback for the real scans when neither ``--meshes`` nor ``$TOUCHPATCH_MESHES``
#: is given: ``../shared/meshes`` beside the source checkout (absent from an installed wheel).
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


def find_meshes(given: str | Path | None = None) -> tuple[Path | None, str]:
    """The real-scan folder and where it came from.

    In order: ``given`` (``--meshes``), else ``$TOUCHPATCH_MESHES`` (an empty value counts as
    unset), else the development fallback :data:`DEFAULT_MESHES` when it exists.

    Returns
    -------
    folder : Path or None
        Resolved folder; None when nothing was given and there is no fallback (the studies
        then use the built-in meshes only).
    source : str
        ``"--meshes"``, ``"$TOUCHPATCH_MESHES"``, ``"development fallback beside the source
        checkout"`` or ``"none"``.

    Raises
    ------
    ValueError
        ``given``, or ``$TOUCHPATCH_MESHES`` when set, is not a folder.
    """
    from ..scene import MESHES_ENV  # here, so that this stays within the folder's own lines

    if given:
        if not Path(given).is_dir():
            raise ValueError(f"meshes folder not found: {given}")
        return Path(given).resolve(), "--meshes"
    env = os.environ.get(MESHES_ENV)
    if env:
        if not Path(env).is_dir():
            raise ValueError(f"${MESHES_ENV} is set to {env!r}, which is not a folder (unset it or point it at the scans)")
        return Path(env).resolve(), f"${MESHES_ENV}"
    if DEFAULT_MESHES.is_dir():
        return DEFAULT_MESHES.resolve(), "development fallback beside the source checkout"
    return None, "none"


def meshes_dir(given: str | Path | None = None) -> Path | None:
    """The folder of :func:`find_meshes`."""
    return find_meshes(given)[0]


def available_scans(folder: Path | None) -> list[Shape]:
    """The :data:`SCAN_SHAPES` whose file is in ``folder``."""
    if folder is None:
        return []
    return [s for s in SCAN_SHAPES if (folder / s.mesh).is_file()]


#: The estimator of the studies that reproduce the thesis's tables and its fold: the thesis's
#: own per-curve estimate, so their numbers compare with its; the others use the default.
THESIS_ESTIMATOR = "per-curve"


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
    estimator: str = "joint",
) -> dict[str, Any]:
    """A scene dict (the :mod:`toolkit.scene` schema) for ``shape``.

    ``points_per_curve`` (odd) sets the spacing: ``2 half / (points - 1)``. ``estimator`` is
    written into the scene (``estimate.estimator``) even when it is the default, so the scene
    file re-runs the same estimate whatever a later default is.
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
        "estimate": {"estimator": estimator},
        "patch": {"degree": 4, "tagc_weight": float(tagc_weight)},
    }


# ----------------------------------------------------------------------------- pipeline


@functools.lru_cache(maxsize=8)
def _mesh(path: str, units: str, resolution: float, noise: float, noise_seed: int) -> Mesh:
    if path.startswith(BUILTIN_PREFIX):
        return builtin_mesh(path[len(BUILTIN_PREFIX):], resolution, noise, noise_seed)
    return load_mesh(path, units)


def scene_mesh(scene: Any) -> Mesh:
    """The mesh of a validated ``scene`` (:func:`~toolkit.scene.validate_scene`), cached: the
    last few meshes stay loaded (built-ins by resolution and mesh noise)."""
    m = scene["mesh"]
    return _mesh(m["path"], str(m["units"]), float(m["resolution_mm"]), float(m["noise_mm"]), int(m["noise_seed"]))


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


#: Noise-free verification sections are sampled at least this finely, mm, whatever the data
#: spacing (a coarse plan's patch is checked between its points too).
TRUTH_SPACING_MM = 0.25


def simulate(scene: dict[str, Any], options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one scene through the pipeline and measure everything the studies need.

    Parameters
    ----------
    scene : dict
        A scene in the :mod:`toolkit.scene` schema (validated here).
    options : dict, optional
        What to measure besides the scene's own pipeline (whose estimate and patch settings
        are the scene's ``[estimate]`` and ``[patch]``): ``jets`` (degree-2/4 osculating
        jets), ``libigl``, ``validation`` (Section 3.4.1), ``truth_curves`` (noise-free
        verification curves: exact sections for built-ins, an ideal sensor on the mesh
        otherwise), ``geometry`` (store curves, patches and the mesh crop for figures),
        ``alternative`` (the other estimator on the same data curves) and ``bound`` (the
        Cramér-Rao floor on k1 and k2 at the data's layout and noise, on built-in meshes);
        all default to True except the last three. Any other key is a ``ValueError``.

    Returns
    -------
    dict
        :func:`~toolkit.scene.scene_result` (the result schema of ``docs/scene_format.md``,
        ``truth.libigl`` and ``validation`` None when switched off, ``timing_s`` in CPU
        seconds per stage with their ``pipeline`` sum), and the study extras of that schema:
        ``patches.{plain, regularised}.err_truth`` (mm, against the noise-free verification
        curves inside the patch domain; None without them), ``jets``, ``geometry``,
        ``alternative`` (``{estimator, k1, k2, k1_std, k2_std, normal, d1, vs_exact,
        vs_libigl}``, or ``{estimator, error}`` when it refuses the data) and ``bound``
        (``{k1_std, k2_std, degree}`` 1/mm, None without exact truth or noise) when asked for.
    """
    o = _simulate_options(options)
    sc = validate_scene(scene, "<study scene>")
    run = SceneRun(clock=_clock)
    mesh = run.stage("load_mesh", lambda: scene_mesh(sc))
    run_pipeline(sc, mesh, configured_sensor(sc, mesh, worker_threads()), run, libigl=o["libigl"],
                 validation=o["validation"])
    run.timing["pipeline"] = sum(run.timing[k] for k in PIPELINE_STAGES)
    result = scene_result(sc, mesh, run, sc["mesh"]["path"])

    truth_pts = _truth_points(sc, mesh, run) if o["truth_curves"] else None
    for name, patch in (("plain", run.plain), ("regularised", run.regularised)):
        result["patches"][name]["err_truth"] = error_in_domain(patch, truth_pts)
    if o["jets"]:
        result["jets"] = _jets(run, result["truth"])
    if o["alternative"]:
        result["alternative"] = _alternative(run.data, run.reference, run.estimate.estimator, result["truth"])
    if o["bound"]:
        result["bound"] = _bound(mesh, run.data, run.exact, float(sc["sensor"]["noise_mm"] or 0.0))
    if o["geometry"]:
        result["geometry"] = _geometry(sc, mesh, run)
    return result


def _simulate_options(options: dict[str, Any] | None) -> dict[str, bool]:
    """:func:`simulate`'s options, the defaults filled in; ``ValueError`` for an unknown one."""
    o = {"jets": True, "libigl": True, "validation": True, "truth_curves": True, "geometry": False,
         "alternative": False, "bound": False}
    unknown = sorted(set(options or {}) - set(o))
    if unknown:
        raise ValueError(f"unknown simulate options {unknown}; expected some of {sorted(o)} "
                         "(estimate and patch settings belong in the scene's [estimate] and [patch])")
    o.update(options or {})
    return o


def _truth_points(sc: dict[str, Any], mesh: Mesh, run: SceneRun) -> np.ndarray | None:
    """Points ``(k, 3)`` of noise-free verification curves, mm, in the scene's verification
    planes: exact sections where the surface is known, an ideal sensor's on the mesh otherwise;
    None without verification curves (or when none could be traced)."""
    smp = sc["sampling"]
    if not smp["verify_curves"]:
        return None
    planes = planes_from_angles(run.approach, verify_azimuths(smp["azimuths_deg"], smp["verify_curves"]),
                                prefix="verify")
    step = min(smp["spacing_mm"], TRUTH_SPACING_MM)
    if run.exact is not None:
        n_pts = int(round(2 * smp["half_length_mm"] / step)) + 1
        curves = [analytic.section_curve(mesh.surface, run.exact.point, pl.normal, pl.approach,
                                         smp["half_length_mm"], n_pts) for pl in planes]
    else:
        ideal = RaycastSensor(mesh, None, standoff_mm=sc["sensor"]["standoff_mm"], nthreads=worker_threads())
        curves = [r.curve for r in ideal.trace_detailed(run.reference, planes, smp["half_length_mm"], step)
                  if not r.too_short]
    return np.vstack([c.points for c in curves]) if curves else None


def _jets(run: SceneRun, truth: dict[str, Any]) -> dict[str, Any]:
    """The degree-2 and degree-4 osculating jets of the data points, with their errors."""
    data_pts = np.vstack([c.points for c in run.data])
    jets = {}
    for deg in (2, 4):
        j = osculating_jet(data_pts, run.reference, -run.approach, deg)
        jets[f"jet{deg}"] = {**j, "vs_exact": curvature_errors(j, truth["exact"]),
                             "vs_libigl": curvature_errors(j, truth["libigl"])}
    return jets


def _geometry(sc: dict[str, Any], mesh: Mesh, run: SceneRun) -> dict[str, Any]:
    """What the figures draw, in the estimate's frame: curves, patches
    (:func:`~toolkit.scene.frame_geometry`), the mesh crop's sheet at the reference point and
    the true (exact, libigl) principal directions."""
    est, p = run.estimate, run.reference
    geo = frame_geometry(est, run.data, run.verify, run.plain, run.regularised)
    geo["mesh_crop"] = mesh_crop_geometry(est, mesh, sc["sampling"]["half_length_mm"])
    if run.exact is not None:
        geo["true_d1"], geo["true_d2"] = est.to_frame(run.exact.d1 + p), est.to_frame(run.exact.d2 + p)
    if run.libigl is not None:
        geo["libigl_d1"] = est.to_frame(run.libigl.d1 + p)
    return geo


def _alternative(data, p: np.ndarray, estimator: str, truth: dict[str, Any]) -> dict[str, Any]:
    """The other estimator than ``estimator`` on the same data curves, with its errors."""
    other = next(e for e in ESTIMATORS if e != estimator)
    try:
        alt = estimate_curvature(data, p, estimator=other)
    except ValueError as err:  # DegenerateSampling included: a refusal is a result
        return {"estimator": other, "error": f"{type(err).__name__}: {err}"}
    out = {"estimator": other, "k1": alt.k1, "k2": alt.k2, "k1_std": alt.k1_std, "k2_std": alt.k2_std,
           "normal": alt.normal, "d1": alt.d1}
    return {**out, "vs_exact": curvature_errors(out, truth["exact"]), "vs_libigl": curvature_errors(out, truth["libigl"])}


def _bound(mesh: Mesh, data, exact, sigma: float) -> dict[str, Any] | None:
    """The Cramér-Rao floor on k1, k2 (:func:`toolkit.bounds.cramer_rao`) at the data's layout
    (the contacts moved onto the exact surface) and isotropic noise ``sigma`` mm, under the
    polynomial model of the degree the truth needs there; None without exact truth or noise."""
    if exact is None or not sigma > 0:
        return None
    points = analytic.project_to_surface(mesh.surface, np.vstack([c.points for c in data]))
    index = np.repeat(np.arange(len(data)), [len(c) for c in data])
    frame = frame_matrix(exact.d1, exact.d2, exact.normal, exact.point)
    b = statistical_floor(points, index, frame, exact.k1, exact.k2, sigma)
    return {"k1_std": b.k1_std, "k2_std": b.k2_std, "degree": b.degree}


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
