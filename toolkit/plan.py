"""Sensing plans: how to touch, what it costs in robot seconds and what accuracy it buys.

A :class:`SensingPlan` is a choice the user makes: tracked curves through ``p`` (the thesis:
three; up to eight, their half length, the control step and the tracking speed), or a polar
grid of up-and-down point probes around ``p`` (the thesis's alternative, Chapter 4).
:class:`WorldConditions` are what the user does not choose: the sensor's noise and the
object's stiffness.

A plan is simulated on the mesh itself (:func:`plan_scene`, :func:`evaluate_plan`):

* **curves**: the scene's sensor effects are the data quality the contour tracker reaches at
  the plan's speed and control step on the emulated rig
  (``tracking_quality(...).sensor_keys(world_noise)``); a speed at which the tracker cannot
  hold the contact makes the plan infeasible, with the reason.
* **grid**: ``rings`` probes on each side of ``p`` along ``n`` diameters spread over 180 deg,
  at radii ``radius * j / rings``. Each probe is a ray cast along the approach at its
  tangent-plane offset (what :meth:`~toolkit.sensing.RaycastSensor.snap_to_surface` does;
  the ray-cast sensor traces a diameter's probes in one call), with the world's noise only
  (a probe standing still adds no tracking error). Each diameter's probes are one sparse
  :class:`~toolkit.curves.DataCurve`, fitted with the same estimate and patch machinery as
  tracked curves, so ``touchpatch run`` executes a grid plan's scene file unchanged. The
  simulation reads ``p`` once per diameter; the robot time counts one probe there.

Robot seconds come from the rig's time model (:func:`toolkit.rig.timing.tracking_time`,
:func:`~toolkit.rig.timing.probing_time`) with the sag of the curve ends and probes taken
from a noise-free ray cast of the plan on the mesh.

Accuracy (:data:`METRICS`) is measured against the exact surface on the built-in meshes and
against libigl on a crop for real scans (stated as ``truth``), over noise seeds, and
summarised by the median and the ``confidence`` quantile. A plan *reaches* a target ``t``
when at that quantile every verdict quantity is within it (:data:`VERDICT`): the k1 and k2
errors relative to max|k|, the normal's angle in radians, and the patch's mean error along
noise-free verification sections inside its domain divided by the domain's diameter.
:func:`choose_plan` picks the cheapest plan that does.

Finished runs (one plan x one seed) can be kept as they finish in a result store of
:mod:`toolkit.execution.store` (:class:`PlanRuns`, keyed by :func:`run_key`): ``touchpatch
plan`` keeps them in its output folder's ``results/``, so Ctrl-C loses none and the same
command continues there, reusing them (:func:`plan_dir`).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .geometry import as_unit3, orthonormal_basis
from .mesh import BUILTIN_PREFIX, UNITS_MM, MeshFileError, parse_units
from .rig.demo import PLACEMENT_MM, curve_sags
from .rig.plan_file import TrackingPlan, write_tracking_plan
from .rig.quality import TrackingQuality, tracker_config, tracking_quality
from .rig.timing import RobotTime, probing_time, tracking_time
from .rig.tracker import TrackerConfig
from .execution.store import ResultStore
from .execution.tasks import FolderBusy, continued_dir, folder_lock, jsonable, write_json
from .cli import check_out_folder, json_file_option, meshes_dir_option
from .scene import SceneError, parse_scene, resolve_mesh_path, scene_toml, validate_scene
from .sensing import RaycastSensor, SensingError, planes_from_angles
from .studies.common import Shape, _mesh, scene_for, simulate
from .sweep.plan import mesh_identity

STRATEGIES = ("curves", "grid")
#: Curves a plan may track (the thesis's three, up to eight).
CURVE_COUNTS = (3, 8)
#: Accuracy quantities of one run (:func:`run_metrics`); relative ones are dimensionless.
METRICS = ("curvature", "k1", "k2", "normal_deg", "direction_deg", "patch", "patch_mm")
#: The quantities a target must bound: relative k1 and k2 errors (their maximum,
#: ``curvature``), the normal angle in radians and the relative patch error.
VERDICT = ("curvature", "normal_rad", "patch")
#: Seed of the written scene file: not among the seeds of a prediction (1, 2, ...).
CHECK_SEED = 1000


@dataclass(frozen=True)
class WorldConditions:
    """What the world imposes, never a setting.

    Attributes
    ----------
    noise_mm : float
        The sensor's own random position error (sigma per axis), mm.
    stiffness_n_per_mm : float
        The object's contact stiffness, N/mm.
    """

    noise_mm: float = 0.02
    stiffness_n_per_mm: float = 50.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise_mm) and self.noise_mm >= 0):
            raise ValueError(f"world noise_mm must be a number >= 0, got {self.noise_mm!r}")
        if not (math.isfinite(self.stiffness_n_per_mm) and self.stiffness_n_per_mm > 0):
            raise ValueError(f"world stiffness_n_per_mm must be a positive number, got {self.stiffness_n_per_mm!r}")

    @property
    def label(self) -> str:
        return f"noise {self.noise_mm:g} mm, {self.stiffness_n_per_mm:g} N/mm"


@dataclass(frozen=True)
class SensingPlan:
    """One way of touching around ``p``.

    Attributes
    ----------
    strategy : {"curves", "grid"}
    n : int
        Curves tracked (3 to 8), or diameters of the probe grid (>= 3).
    half_length_mm : float
        Half length of each curve, or the grid's radius, mm.
    spacing_mm : float
        Control step along the curves (the point spacing), or the spacing of the grid's
        rings, mm; at most ``half_length_mm``.
    speed_mm_s : float
        Tracking speed; for a grid, the speed of the transits between probes, mm/s.
    tilts_deg : tuple of float, optional
        Tilt of each curve's plane (default all 0: a 4-DOF arm cannot tilt its pin; grids
        are never tilted).
    """

    strategy: str
    n: int
    half_length_mm: float
    spacing_mm: float
    speed_mm_s: float = 20.0
    tilts_deg: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(f"plan strategy must be one of {STRATEGIES}, got {self.strategy!r}")
        lo, hi = CURVE_COUNTS if self.strategy == "curves" else (3, 12)
        if not (isinstance(self.n, int) and lo <= self.n <= hi):
            raise ValueError(f"{self.strategy} plan: n must be an integer from {lo} to {hi}, got {self.n!r}")
        for name in ("half_length_mm", "spacing_mm", "speed_mm_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"plan {name} must be a positive number, got {v!r}")
        if self.spacing_mm > self.half_length_mm:
            raise ValueError(f"plan spacing_mm = {self.spacing_mm} exceeds half_length_mm = {self.half_length_mm}")
        if self.strategy == "grid" and self.rings < 2:
            raise ValueError(f"grid plan: radius {self.half_length_mm} mm / ring spacing {self.spacing_mm} mm gives "
                             f"{self.rings} ring; a diameter needs at least 2 rings (5 probes) for its fit")
        if self.tilts_deg is not None and (self.strategy == "grid" or len(self.tilts_deg) != self.n):
            raise ValueError(f"plan tilts_deg must be one per curve ({self.n}) and only for curves, got {self.tilts_deg!r}")

    @property
    def azimuths_deg(self) -> tuple[float, ...]:
        """Sampling planes (curves) or diameters (grid) spread over 180 deg, the first at 0."""
        return tuple(180.0 * i / self.n for i in range(self.n))

    @property
    def rings(self) -> int:
        """Grid rings (probes on each side of ``p`` along a diameter); curves: points per side."""
        return int(math.floor(self.half_length_mm / self.spacing_mm + 1e-9))

    @property
    def points_per_curve(self) -> int:
        """Samples per curve (grid: probes per diameter, ``p`` included)."""
        return 2 * self.rings + 1

    @property
    def n_probes(self) -> int:
        """Grid: probes in all (``p`` once); curves: 0."""
        return 2 * self.rings * self.n + 1 if self.strategy == "grid" else 0

    def offsets_mm(self) -> np.ndarray:
        """Grid probe offsets ``(n_probes, 2)`` mm in the plane across the approach, in the
        basis ``orthonormal_basis(approach)`` (the azimuths' zero), in visiting order: ``p``,
        then ring by ring, by angle."""
        if self.strategy != "grid":
            raise ValueError("offsets_mm: only grid plans probe points")
        out = [(0.0, 0.0)]
        for j in range(1, self.rings + 1):
            r = j * self.spacing_mm
            for ang in sorted(a % 360.0 for az in self.azimuths_deg for a in (az, az + 180.0)):
                out.append((r * math.cos(math.radians(ang)), r * math.sin(math.radians(ang))))
        return np.array(out)

    @property
    def label(self) -> str:
        if self.strategy == "grid":
            return (f"grid {self.n_probes} probes ({self.n} diameters x {self.rings} rings), "
                    f"radius {self.half_length_mm:g} mm")
        return (f"{self.n} curves +-{self.half_length_mm:g} mm, step {self.spacing_mm:g} mm, "
                f"{self.speed_mm_s:g} mm/s")

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["label"] = self.label
        if self.strategy == "grid":
            d["n_probes"] = self.n_probes
        return d


def plan_from_dict(d: dict[str, Any]) -> SensingPlan:
    """The :class:`SensingPlan` of :meth:`SensingPlan.as_dict` (extra keys ignored)."""
    tilts = d.get("tilts_deg")
    return SensingPlan(d["strategy"], int(d["n"]), float(d["half_length_mm"]), float(d["spacing_mm"]),
                       float(d["speed_mm_s"]), tuple(tilts) if tilts is not None else None)


def candidate_plans(
    curves: Sequence[int] = (3, 4, 6, 8),
    half_lengths_mm: Sequence[float] = (5.0, 8.0, 12.0),
    spacings_mm: Sequence[float] = (0.25, 0.5, 1.0),
    speeds_mm_s: Sequence[float] = (10.0, 20.0, 40.0),
    grid_diameters: Sequence[int] = (3, 4, 6),
    grid_rings: Sequence[int] = (2, 3),
) -> list[SensingPlan]:
    """Every combination: curve plans ``curves x half_lengths x spacings x speeds`` and grid
    plans ``grid_diameters x grid_rings x half_lengths`` (radius) at the default transit
    speed; combinations whose spacing exceeds the half length are left out."""
    plans = [SensingPlan("curves", n, float(h), float(s), float(v))
             for n in curves for h in half_lengths_mm for s in spacings_mm for v in speeds_mm_s if s <= h]
    plans += [SensingPlan("grid", n, float(h), float(h) / r, TrackerConfig().speed_mm_s)
              for n in grid_diameters for r in grid_rings for h in half_lengths_mm]
    return plans


# ----------------------------------------------------------------------------- simulate


def sensor_keys(plan: SensingPlan, world: WorldConditions) -> tuple[dict[str, Any] | None, str, dict[str, Any] | None]:
    """The scene ``[sensor]`` keys that make the simulation as noisy as the rig for ``plan``.

    Curves: the tracking quality measured on the emulated rig at the plan's speed and step
    on the world's stiffness (:func:`toolkit.rig.quality.tracking_quality`): its random
    error combined with the world's noise and its out-of-plane deviation (``sensor_keys``).
    Grid: a probe standing still has the world's noise only. The pin's indentation of the
    object (``indentation_keys``) is left out of both: on the rig the first contact at ``p``
    is indented as much as the rest, a common shift, while the simulation snaps ``p`` onto
    the undented surface and would see it as a bend.

    Returns ``(keys, reason, quality)``: ``keys`` None and ``reason`` when the tracker cannot
    hold the contact there or the setting is outside the measured range; ``quality`` the
    tracking quality's figures (curves; None where nothing was measured) or None (grid).
    """
    if plan.strategy == "grid":
        return ({"noise_mm": float(world.noise_mm)} if world.noise_mm > 0 else {}), "", None
    try:
        q = _quality(plan.speed_mm_s, plan.spacing_mm, world.stiffness_n_per_mm)
    except ValueError as err:  # outside the measured settings
        return None, str(err), None
    figures = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in dataclasses.asdict(q).items()}
    if not q.feasible:
        return None, q.reason, figures
    return {k: float(v) for k, v in q.sensor_keys(world.noise_mm).items()}, "", figures


@functools.lru_cache(maxsize=256)
def _quality(speed: float, spacing: float, stiffness: float) -> TrackingQuality:
    return tracking_quality(speed, spacing, stiffness)


def plan_scene(
    shape: Shape,
    folder: Path | None,
    plan: SensingPlan,
    world: WorldConditions,
    seed: int,
    *,
    resolution_mm: float = 1.5,
    verify_curves: int = 3,
) -> dict[str, Any] | None:
    """The scene dict (:mod:`toolkit.scene` schema) that simulates ``plan`` on ``shape`` in
    ``world`` with noise seed ``seed``; None when the plan is infeasible (:func:`sensor_keys`)."""
    keys, _, _ = sensor_keys(plan, world)
    if keys is None:
        return None
    scene = scene_for(
        shape, folder, azimuths=plan.azimuths_deg, tilts=plan.tilts_deg, half_length_mm=plan.half_length_mm,
        points_per_curve=plan.points_per_curve, verify_curves=verify_curves, noise_mm=0.0, seed=seed,
        resolution_mm=resolution_mm, sensor=keys,
    )
    scene["sampling"]["spacing_mm"] = float(plan.spacing_mm)  # the plan's own step, exactly
    return scene


def surface_sag(scene: dict[str, Any], plan: SensingPlan) -> tuple[np.ndarray, list[float]]:
    """The snapped reference point ``p`` ``(3,)`` mm, and how far the surface falls below it
    along the approach, mm: per curve the mean of its two ends' depths (the rig's
    :func:`~toolkit.rig.demo.curve_sags`, the ``sag_mm`` of ``tracking_time``), per probe
    its depth in :meth:`SensingPlan.offsets_mm` order (grid), from noise-free ray casts on
    the scene's mesh.

    Raises :class:`~toolkit.sensing.SensingError` when a ray misses the mesh.
    """
    sc = validate_scene(scene, "<plan scene>")
    m, ref, smp = sc["mesh"], sc["reference"], sc["sampling"]
    mesh = _mesh(m["path"], str(m["units"]), float(m["resolution_mm"]), float(m["noise_mm"]), int(m["noise_seed"]))
    sensor = RaycastSensor(mesh, None, standoff_mm=sc["sensor"]["standoff_mm"], nthreads=1)
    a = as_unit3(ref["approach"], "reference.approach")
    p = sensor.snap_to_surface(np.asarray(ref["point"], float) * mesh.mm_per_unit, a)

    def snap(points: np.ndarray) -> np.ndarray:
        return np.array([sensor.snap_to_surface(q, a) for q in points])

    if plan.strategy == "curves":
        return p, curve_sags(snap, p, planes_from_angles(a, smp["azimuths_deg"], smp["tilts_deg"]), plan.half_length_mm)
    e1, e2 = orthonormal_basis(a)
    off = plan.offsets_mm()
    return p, ((snap(p + off[:, :1] * e1 + off[:, 1:] * e2) - p) @ a).tolist()


def robot_time(plan: SensingPlan, world: WorldConditions, sag_mm: Sequence[float], from_mm: float = 0.0) -> RobotTime:
    """Predicted robot seconds of ``plan`` (:mod:`toolkit.rig.timing`) on an object of the
    world's stiffness, with the surface's sag per curve or probe (:func:`surface_sag`), the
    arm starting ``from_mm`` from the plan's first approach start (0: already there).

    Raises ValueError when the tracker would not reach the surface (beyond its approach travel).
    """
    config = tracker_config(world.stiffness_n_per_mm, plan.speed_mm_s)  # the gains the quality was measured with
    if plan.strategy == "grid":
        return probing_time(config, plan.offsets_mm(), stiffness_n_per_mm=world.stiffness_n_per_mm, sag_mm=list(sag_mm),
                            from_mm=float(from_mm) if from_mm else None)
    return tracking_time(config, plan.n, plan.half_length_mm, plan.spacing_mm,
                         stiffness_n_per_mm=world.stiffness_n_per_mm, sag_mm=list(sag_mm), from_mm=float(from_mm))


def run_metrics(result: dict[str, Any]) -> dict[str, Any]:
    """Accuracy of one :func:`~toolkit.studies.common.simulate` result (:data:`METRICS`).

    ``curvature``, ``k1``, ``k2``: errors relative to max|k| of the truth (exact where
    known, else libigl); ``normal_deg``, ``direction_deg`` (d1 as a line; None within 5% of
    umbilic); ``patch_mm``: the regularised patch's mean |dz| along noise-free verification
    sections inside its domain, and ``patch`` that divided by the domain's diameter.
    """
    truth = "exact" if result["errors"]["vs_exact"] is not None else "libigl"
    e, t = result["errors"][f"vs_{truth}"], result["truth"][truth]
    scale = max(abs(t["k1"]), abs(t["k2"]))
    reg = result["patches"]["regularised"]
    if reg["err_truth"] is None:
        raise ValueError("no noise-free verification point inside the patch domain")
    return {
        "truth": truth, "curvature": e["rel"], "k1": abs(e["dk1"]) / scale, "k2": abs(e["dk2"]) / scale,
        "dk1": e["dk1"], "dk2": e["dk2"], "normal_deg": e["normal_deg"], "direction_deg": e["d1_deg"],
        "patch_mm": reg["err_truth"], "patch": reg["err_truth"] / reg["domain_mm"], "domain_mm": reg["domain_mm"],
    }


@dataclass
class PlanResult:
    """A plan simulated over noise seeds in one world, and its predicted robot time.

    Attributes
    ----------
    plan, world
    feasible : bool
        False when the tracker cannot hold the contact, the time model cannot reach the
        surface, or a simulated run failed (``reason`` says which).
    reason : str
    robot : RobotTime or None
    runs : list of dict
        :func:`run_metrics` per seed (``seed`` added).
    quality : dict or None
        The tracking quality used (curves).
    reference_mm : (3,) float or None
        ``p`` snapped onto the mesh, mm (mesh frame).
    """

    plan: SensingPlan
    world: WorldConditions
    feasible: bool
    reason: str = ""
    robot: RobotTime | None = None
    runs: list[dict[str, Any]] = field(default_factory=list)
    quality: dict[str, Any] | None = None
    reference_mm: np.ndarray | None = None

    @property
    def robot_s(self) -> float:
        return self.robot.total_s if self.robot is not None else math.inf

    @property
    def truth(self) -> str | None:
        return self.runs[0]["truth"] if self.runs else None

    def stat(self, metric: str, q: float | None) -> float | None:
        """Median (``q`` None) or ``q`` quantile of ``metric`` over the runs; ``normal_rad`` is
        ``normal_deg`` in radians. None when no run has it."""
        key = "normal_deg" if metric == "normal_rad" else metric
        v = np.array([r[key] for r in self.runs if r.get(key) is not None], float)
        if metric == "normal_rad":
            v = np.radians(v)
        if not len(v):
            return None
        return float(np.median(v) if q is None else np.quantile(v, q))

    def score(self, confidence: float) -> float:
        """The largest verdict quantity (:data:`VERDICT`) at the ``confidence`` quantile."""
        if not (self.feasible and self.runs):
            return math.inf
        return max(self.stat(m, confidence) for m in VERDICT)

    def reaches(self, target: float, confidence: float) -> bool:
        return self.score(confidence) <= target

    def summary(self, confidence: float) -> dict[str, Any]:
        """JSON-ready: the plan, robot seconds by phase, medians and ``confidence`` quantiles."""
        out: dict[str, Any] = {"plan": self.plan.as_dict(), "world": dataclasses.asdict(self.world),
                               "feasible": self.feasible, "reason": self.reason,
                               "robot_s": self.robot.as_dict() if self.robot else None,
                               "quality": self.quality, "truth": self.truth, "seeds": [r["seed"] for r in self.runs]}
        if self.feasible and self.runs:
            out["median"] = {m: self.stat(m, None) for m in METRICS + ("normal_rad",)}
            out[f"p{100 * confidence:g}"] = {m: self.stat(m, confidence) for m in METRICS + ("normal_rad",)}
            out["score"] = self.score(confidence)
        return out


def plan_cost(shape: Shape, folder: Path | None, plan: SensingPlan, world: WorldConditions, *,
              resolution_mm: float = 1.5) -> PlanResult:
    """``plan`` with its robot seconds and no runs yet, or infeasible with the reason (the
    tracker cannot hold the contact; no contact within the approach travel; a ray missed)."""
    keys, reason, quality = sensor_keys(plan, world)
    if keys is None:
        return PlanResult(plan, world, False, f"tracking: {reason}", quality=quality)
    try:
        p, sag = surface_sag(plan_scene(shape, folder, plan, world, 1, resolution_mm=resolution_mm), plan)
        return PlanResult(plan, world, True, "", robot_time(plan, world, sag), quality=quality, reference_mm=p)
    except (ValueError, SensingError) as err:
        return PlanResult(plan, world, False, f"robot time: {err}", quality=quality)


class PlanRunFailed(ValueError):
    """One simulated run of a plan failed for the plan's sake (:func:`run_plan_scene`)."""


def run_plan_scene(scene: dict[str, Any], shape: Shape) -> dict[str, Any]:
    """The accuracy (:func:`run_metrics`) of one plan scene simulated on ``shape`` (libigl truth
    on real scans only; no jets, no mesh validation).

    Raises
    ------
    PlanRunFailed
        The run failed for the plan's sake (a curve too short, degenerate sampling, ...);
        its message names the seed and the error.
    """
    try:
        return run_metrics(simulate(scene, {"jets": False, "libigl": not shape.builtin, "validation": False}))
    except (ValueError, SensingError) as err:  # DegenerateSampling and CurveTooShort included
        raise PlanRunFailed(f"seed {scene['sensor']['seed']}: {type(err).__name__}: {err}") from err


#: Version of a stored run's record: part of its key, so records of another layout are
#: other keys (never read as this one).
RUN_RECORD = 1

#: Where an output folder of ``touchpatch plan`` keeps its finished runs (the studies' name).
RUNS_DIR = "results"


def run_key(scene: dict[str, Any], shape: Shape, plan: SensingPlan, world: WorldConditions,
            resolution_mm: float) -> str:
    """The store key of one simulated run (``scene``, one seed of ``plan`` in ``world``):
    ``<strategy>-n<n>-seed<seed>-<digest>``, the digest of everything that determines the run:
    the scene dict (mesh, ``p``, approach, sampling, sensor effects, seed), the mesh's identity
    (a file's resolved path, size and mtime: an edited scan is another run), the plan, the
    world, the resolution and the truth used (libigl on scans). The code's versions are not in
    the key: the store records them with each run (as the studies' tasks), and a run made by
    other versions is stale, simulated again."""
    ident = {"record": RUN_RECORD, "scene": scene, "mesh": mesh_identity(str(scene["mesh"]["path"])),
             "plan": plan.as_dict(), "world": dataclasses.asdict(world), "resolution_mm": float(resolution_mm),
             "libigl": not shape.builtin}
    digest = hashlib.sha1(json.dumps(jsonable(ident), sort_keys=True).encode()).hexdigest()[:16]
    return f"{plan.strategy}-n{plan.n}-seed{int(scene['sensor']['seed'])}-{digest}"


class PlanRuns:
    """The finished simulated runs of plans (one plan x one seed each: its :func:`run_metrics`,
    or the :class:`PlanRunFailed` reason), kept in a
    :class:`~toolkit.execution.store.ResultStore` in ``folder`` (``folder/results.sqlite``)
    as each finishes, under :func:`run_key`, so an interrupted search loses none and a new one
    reuses them.

    Parameters
    ----------
    folder : path
        The store's folder (created).
    reuse : bool
        Read the runs stored there back instead of simulating them again (False: simulate
        every run; the stored ones stay).

    Attributes
    ----------
    kept : int
        Current runs stored when opened (made by the current versions).
    stale : int
        Runs stored by other versions of the toolkit or its libraries (simulated again).
    reused, simulated : int
        Runs read back, and runs simulated (and stored) by this instance.
    store : ResultStore
        Its ``damaged`` lists damaged records found (moved aside; their runs simulated again).

    Use it as a context manager, or :meth:`close` it.
    """

    def __init__(self, folder: str | Path, *, reuse: bool = True) -> None:
        self.folder = Path(folder)
        self.store = ResultStore(self.folder, id_column="key", required=("key", "seed", "status"))
        self._rows = {key: row for _, key, _, row in self.store.records(reuse_stale=False) if _usable(row)}
        self.kept = len(self._rows)
        self.stale = sum(1 for _, _, current in self.store.scan() if not current)
        if not reuse:
            self._rows = {}
        self.reused = self.simulated = 0

    def run(self, scene: dict[str, Any], shape: Shape, plan: SensingPlan, world: WorldConditions,
            resolution_mm: float) -> dict[str, Any]:
        """:func:`run_plan_scene` of ``scene``, read back when stored, else simulated and stored
        at once; its :func:`run_metrics` as JSON gives them (numpy numbers as Python ones).

        Raises :class:`PlanRunFailed` for a run that failed (stored too: it fails again)."""
        key = run_key(scene, shape, plan, world, resolution_mm)
        row = self._rows.get(key)
        if row is not None:
            self.reused += 1
        else:
            try:
                outcome: dict[str, Any] = {"status": "ok", "metrics": run_plan_scene(scene, shape)}
            except PlanRunFailed as err:
                outcome = {"status": "failed", "reason": str(err)}
            row = jsonable({"key": key, "seed": int(scene["sensor"]["seed"]), **outcome, "plan": plan.as_dict(),
                            "world": dataclasses.asdict(world)})
            self.store.put(row, key)
            self._rows[key] = row
            self.simulated += 1
        if row["status"] != "ok":
            raise PlanRunFailed(row["reason"])
        return dict(row["metrics"])

    @property
    def count(self) -> int:
        """Runs stored now (current versions)."""
        return len(self.store)

    def close(self) -> None:
        self.store.close()

    def __enter__(self) -> "PlanRuns":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _usable(row: dict[str, Any]) -> bool:
    """A stored run holds what :meth:`PlanRuns.run` gives back (else it is simulated again)."""
    return (row.get("status") == "ok" and isinstance(row.get("metrics"), dict)) or (
        row.get("status") == "failed" and isinstance(row.get("reason"), str))


def simulate_plan(result: PlanResult, shape: Shape, folder: Path | None, seeds: Sequence[int], *,
                  resolution_mm: float = 1.5, store: PlanRuns | None = None) -> PlanResult:
    """Fill ``result.runs`` (a feasible :func:`plan_cost` result) with one simulation per
    seed; a run that fails for the plan's sake (a curve too short, degenerate sampling, no
    verification point in the domain) makes it infeasible with the reason. With a ``store``
    each run is read back from it when stored there, else simulated and stored as it
    finishes."""
    for seed in seeds:
        scene = plan_scene(shape, folder, result.plan, result.world, seed, resolution_mm=resolution_mm)
        try:
            metrics = run_plan_scene(scene, shape) if store is None else \
                store.run(scene, shape, result.plan, result.world, resolution_mm)
            result.runs.append({"seed": int(seed), **metrics})
        except PlanRunFailed as err:
            result.feasible, result.reason = False, str(err)
            break
    return result


def evaluate_plan(shape: Shape, folder: Path | None, plan: SensingPlan, world: WorldConditions,
                  seeds: Sequence[int] = (1, 2, 3, 4, 5), *, resolution_mm: float = 1.5,
                  store: PlanRuns | None = None) -> PlanResult:
    """:func:`plan_cost` then :func:`simulate_plan` (with ``store``, if given): ``plan`` on
    ``shape`` in ``world``."""
    r = plan_cost(shape, folder, plan, world, resolution_mm=resolution_mm)
    return simulate_plan(r, shape, folder, seeds, resolution_mm=resolution_mm, store=store) if r.feasible else r


def search_plans(shape: Shape, folder: Path | None, plans: Sequence[SensingPlan], world: WorldConditions,
                 target: float, confidence: float = 0.9, seeds: Sequence[int] = (1, 2, 3, 4, 5), *,
                 runner_ups: int = 4, resolution_mm: float = 1.5,
                 progress: Callable[[int, int, PlanResult], None] | None = None,
                 store: PlanRuns | None = None) -> tuple[PlanChoice, list[PlanResult]]:
    """Simulate ``plans`` cheapest first (robot seconds need no simulation) until the
    cheapest plan reaching ``target`` and ``runner_ups`` more are found; every plan when none
    reaches it. Returns the :class:`PlanChoice` and every result (unsimulated ones have no
    runs: they cost more than the last runner-up). ``progress(i, n, result)`` is called after
    each simulated plan (``i`` of at most ``n`` feasible ones). With a ``store``
    (:class:`PlanRuns`) every run is kept as it finishes and runs stored earlier are read back,
    so an interrupted search started again gives what an uninterrupted one gives."""
    check_target(target, confidence)
    costed = sorted((plan_cost(shape, folder, p, world, resolution_mm=resolution_mm) for p in plans),
                    key=lambda r: r.robot_s)
    reached, n_feasible = 0, sum(r.feasible for r in costed)
    for i, r in enumerate((r for r in costed if r.feasible), 1):
        simulate_plan(r, shape, folder, seeds, resolution_mm=resolution_mm, store=store)
        if progress is not None:
            progress(i, n_feasible, r)
        reached += r.reaches(target, confidence)
        if reached > runner_ups:
            break
    done = [r for r in costed if r.runs or not r.feasible]
    return choose_plan(done, target, confidence, runner_ups), costed


# ----------------------------------------------------------------------------- choose


@dataclass
class PlanChoice:
    """What :func:`choose_plan` found.

    Attributes
    ----------
    target, confidence : float
    chosen : PlanResult or None
        The cheapest plan reaching the target (None: none does).
    runner_ups : list of PlanResult
        The next cheapest plans reaching it, cheapest first.
    best : PlanResult or None
        The most accurate feasible plan (lowest :meth:`PlanResult.score`), the best
        reachable accuracy when no plan reaches the target.
    infeasible : list of PlanResult
        Plans left out, each with its reason.
    """

    target: float
    confidence: float
    chosen: PlanResult | None
    runner_ups: list[PlanResult]
    best: PlanResult | None
    infeasible: list[PlanResult]

    @property
    def reached(self) -> bool:
        return self.chosen is not None


def check_target(target: float, confidence: float) -> None:
    """ValueError unless ``0 < target < 1`` and ``0 < confidence < 1``. A target of 1 or more
    is a relative error of 100 % or more: almost surely a percentage (2 for 2 %)."""
    if not (math.isfinite(target) and target > 0):
        raise ValueError(f"target must be a positive number (a relative error, e.g. 0.02), got {target!r}")
    if target >= 1:
        raise ValueError(f"target is a relative error below 1 (0.02 is 2 %), got {target!r}: "
                         f"for {target:g} % give {target / 100:g}")
    if not (math.isfinite(confidence) and 0 < confidence < 1):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")


def choose_plan(results: Sequence[PlanResult], target: float, confidence: float = 0.9,
                runner_ups: int = 4) -> PlanChoice:
    """The cheapest plan (robot seconds) whose every verdict quantity at the ``confidence``
    quantile is within ``target``, the ``runner_ups`` next cheapest, the most accurate
    plan, and the infeasible ones.

    Raises ValueError for a target <= 0 or a confidence outside (0, 1).
    """
    check_target(target, confidence)
    feasible = [r for r in results if r.feasible]
    ok = sorted((r for r in feasible if r.reaches(target, confidence)), key=lambda r: (r.robot_s, r.score(confidence)))
    best = min(feasible, key=lambda r: (r.score(confidence), r.robot_s)) if feasible else None
    return PlanChoice(target, confidence, ok[0] if ok else None, ok[1:1 + runner_ups], best,
                      [r for r in results if not r.feasible])


def pareto_front(results: Sequence[PlanResult], confidence: float) -> list[PlanResult]:
    """The feasible plans no other beats in both robot seconds and score, cheapest first."""
    pts = sorted((r for r in results if r.feasible), key=lambda r: (r.robot_s, r.score(confidence)))
    front, best = [], math.inf
    for r in pts:
        if r.score(confidence) < best:
            front.append(r)
            best = r.score(confidence)
    return front


# ----------------------------------------------------------------------------- outputs


def tracking_plan(result: PlanResult, shape: Shape, folder: Path | None, confidence: float,
                  placement_mm: Sequence[float] = PLACEMENT_MM) -> TrackingPlan:
    """The rig's :class:`TrackingPlan` of ``result`` in the robot base frame: the mesh frame
    translated by ``placement_mm`` (the emulator's placement of the mesh origin), axes
    unchanged, so ``reference_mm = p + placement`` and the approach is the mesh's."""
    plan, place = result.plan, np.asarray(placement_mm, float)
    mesh = shape.mesh if shape.builtin else str((folder or Path(".")) / shape.mesh)
    common = dict(
        reference_mm=tuple(float(x) for x in result.reference_mm + place),
        approach=tuple(float(x) for x in as_unit3(shape.approach, "approach")),
        strategy=plan.strategy, azimuths_deg=plan.azimuths_deg, half_length_mm=plan.half_length_mm,
        spacing_mm=plan.spacing_mm, speed_mm_s=plan.speed_mm_s, stiffness_n_per_mm=result.world.stiffness_n_per_mm,
        emulate_mesh=mesh, emulate_units=shape.units, emulate_placement_mm=tuple(float(x) for x in place),
        predicted={"robot_s": result.robot_s, f"curvature_p{100 * confidence:g}": result.stat("curvature", confidence),
                   "curvature_median": result.stat("curvature", None), "truth": result.truth},
    )
    if plan.strategy == "grid":
        return TrackingPlan(**common, grid_offsets_mm=tuple((float(u), float(v)) for u, v in plan.offsets_mm()))
    return TrackingPlan(**common, tilts_deg=plan.tilts_deg)


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.2f}%"


def describe(result: PlanResult, confidence: float) -> str:
    """One line: the plan, its robot seconds and its predicted accuracy."""
    q = f"p{100 * confidence:g}"
    return (f"{result.plan.label}: {result.robot_s:.1f} robot s; curvature error median "
            f"{_pct(result.stat('curvature', None))}, {q} {_pct(result.stat('curvature', confidence))} "
            f"(k1 {_pct(result.stat('k1', confidence))}, k2 {_pct(result.stat('k2', confidence))}); normal {q} "
            f"{result.stat('normal_deg', confidence):.3f} deg; patch {q} {_pct(result.stat('patch', confidence))} "
            f"of the domain ({result.stat('patch_mm', confidence):.4f} mm)")


def unreachable_message(choice: PlanChoice) -> str:
    """What to say when no plan reaches the target."""
    q = f"p{100 * choice.confidence:g}"
    if choice.best is None:
        reasons = list(dict.fromkeys(r.reason for r in choice.infeasible if r.reason))
        why = "; ".join(reasons[:3]) + (f"; and {len(reasons) - 3} more reasons" if len(reasons) > 3 else "")
        return (f"no candidate plan is feasible here ({why or 'no reason given'}; every plan's reason: "
                f"plan.json \"infeasible\"); target {_pct(choice.target)} not reached")
    return (f"no candidate plan reaches {_pct(choice.target)} at {q}: the best reachable is "
            f"{_pct(choice.best.score(choice.confidence))} ({choice.best.plan.label}) at "
            f"{choice.best.robot_s:.1f} robot seconds")


# ----------------------------------------------------------------------------- CLI


def _shape_from_args(args: argparse.Namespace) -> tuple[Shape, Path | None, float, float | None, float]:
    """The target of ``touchpatch plan``: ``(shape, folder, resolution_mm, scene noise_mm,
    half-length scale mm)`` from a scene file or from ``--mesh/--point/--approach``."""
    if args.scene is not None:
        if args.mesh is not None or args.point is not None or args.approach is not None:
            raise ValueError("give a scene file or --mesh/--point/--approach, not both")
        sc = parse_scene(args.scene)
        m, ref = sc["mesh"], sc["reference"]
        if m["noise_mm"]:
            raise ValueError(f"{args.scene}: mesh.noise_mm = {m['noise_mm']!r}: touchpatch plan simulates the "
                             "noise-free built-in mesh; remove it")
        where, units, point, approach = resolve_mesh_path(sc, args.meshes), m["units"], ref["point"], ref["approach"]
        standoff, resolution, noise, scale = sc["sensor"]["standoff_mm"], m["resolution_mm"], sc["sensor"]["noise_mm"], \
            sc["sampling"]["half_length_mm"]
    else:
        if args.mesh is None or args.point is None or args.approach is None:
            raise ValueError("give a scene file, or all of --mesh, --point and --approach")
        where, units, point, approach = args.mesh, args.units, args.point, args.approach
        standoff, resolution, noise, scale = args.standoff, 1.5, None, DEFAULT_HALF_LENGTH_MM
        if not where.startswith(BUILTIN_PREFIX):
            cands = ([Path(args.meshes) / where] if args.meshes else []) + [Path(where)]
            found = [c for c in cands if c.is_file()]
            if not found:
                raise MeshFileError(f"mesh file {where!r} not found; tried " + ", ".join(str(c) for c in cands))
            where = str(found[0].resolve())
    if units not in UNIT_NAMES:
        raise ValueError(f"mesh units must be one of {UNIT_NAMES} for touchpatch plan, got {units!r}")
    unit_mm = parse_units(units)
    if all(x == 0 for x in approach):
        raise ValueError(f"the approach must be a non-zero direction, got {approach!r}")
    folder = None if where.startswith(BUILTIN_PREFIX) else Path(where).parent
    name = where if folder is None else Path(where).name
    shape = Shape(name, name, units, tuple(float(x) * unit_mm for x in point), tuple(float(x) for x in approach),
                  float(scale), standoff_mm=standoff)
    return shape, folder, float(resolution), noise, float(scale)


DEFAULT_HALF_LENGTH_MM = 10.0
"""Half-length scale of the candidate plans for ``--mesh`` (a scene gives its own)."""
#: Candidate half lengths and grid radii, as multiples of the scale.
HALF_LENGTH_FACTORS = (0.5, 1.0, 1.5)
UNIT_NAMES = tuple(UNITS_MM)


def _cmd_plan(args: argparse.Namespace) -> int:
    try:
        check_out_folder(args.out)
        check_target(args.target, args.confidence)
        if args.seeds < 2:
            raise ValueError(f"--seeds must be at least 2 (a quantile of one run means nothing), got {args.seeds}")
        shape, folder, resolution, scene_noise, scale = _shape_from_args(args)
        noise = args.noise if args.noise is not None else (scene_noise if scene_noise is not None else 0.02)
        world = WorldConditions(float(noise), float(args.stiffness))
        halves = args.half_lengths or [f * scale for f in HALF_LENGTH_FACTORS]
        bad = [h for h in halves if not (math.isfinite(h) and h > 0)]
        if bad:
            raise ValueError(f"--half-lengths must be positive (mm), got {bad[0]:g}")
        bad = [r for r in args.grid_rings if r < 2]
        if bad:
            raise ValueError(f"--grid-rings must be at least 2 (a diameter's fit needs 5 probes), got {bad[0]}")
        if not args.curves and not args.grid_diameters:
            raise ValueError("no candidate plans: --curves and --grid-diameters are both empty")
        plans = candidate_plans(args.curves, halves, args.spacings, args.speeds, args.grid_diameters, args.grid_rings)
        if not plans:
            raise ValueError("no candidate plans: every --spacings value exceeds every half length")
        seeds = list(range(1, args.seeds + 1))
        config = plan_config(shape, folder, resolution, world, plans, seeds, args.target, args.confidence)
        out = Path(args.out) if args.out else plan_dir(Path.cwd() / "reports", config, args.fresh)
        with folder_lock(out, "; wait for it to finish, or pass --fresh or --out for another folder"):
            write_json(out / "config.json", {"config": config})
            with PlanRuns(out / RUNS_DIR, reuse=not args.fresh) as runs:
                try:
                    choice, results = _search(args, out, runs, shape, folder, plans, world, seeds, resolution)
                    return _write_outputs(args, out, runs, shape, folder, plans, world, seeds, resolution, choice,
                                          results)
                except KeyboardInterrupt:
                    kept = (f"interrupted; the {runs.count} finished runs are kept" if runs.count else
                            "interrupted before any run finished; runs are kept as they finish")
                    print(f"touchpatch plan: {kept} in {runs.folder}; the same command continues there "
                          "(--fresh starts over)", file=sys.stderr)
                    return 130
    except (SceneError, MeshFileError, SensingError, ValueError, FolderBusy) as err:
        print(f"touchpatch plan: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # before the search began: nothing was simulated
        print("touchpatch plan: interrupted before any plan was simulated", file=sys.stderr)
        return 130


def plan_config(shape: Shape, folder: Path | None, resolution_mm: float, world: WorldConditions,
                plans: Sequence[SensingPlan], seeds: Sequence[int], target: float, confidence: float) -> dict[str, Any]:
    """What determines a ``touchpatch plan`` run's outputs, JSON-ready: the mesh (its
    identity: a file's path, size and mtime), ``p``, the approach, the standoff, the resolution,
    the world, the candidate plans, the seeds, the target and the confidence (its output
    folder's ``config.json``; :func:`plan_dir` continues a folder of the same one)."""
    where = shape.mesh if folder is None else str(folder / shape.mesh)
    return jsonable({"mesh": mesh_identity(where), "units": shape.units, "point_mm": shape.point_mm,
                     "approach": shape.approach, "standoff_mm": shape.standoff_mm, "resolution_mm": resolution_mm,
                     "world": dataclasses.asdict(world), "plans": [p.as_dict() for p in plans], "seeds": list(seeds),
                     "target": target, "confidence": confidence})


def plan_dir(base: Path, config: dict[str, Any], fresh: bool = False) -> Path:
    """The output folder of a ``touchpatch plan`` run: the newest unfinished (no ``plan.json``)
    ``<base>/<timestamp>-plan`` of the same :func:`plan_config`, so the same command continues
    an interrupted run there; else (or with ``fresh``) a new one
    (:func:`~toolkit.execution.tasks.continued_dir`)."""
    return continued_dir(base, "plan", config, "plan.json", fresh)


def _search(args: argparse.Namespace, out: Path, runs: PlanRuns, shape: Shape, folder: Path | None,
            plans: Sequence[SensingPlan], world: WorldConditions, seeds: Sequence[int],
            resolution: float) -> tuple[PlanChoice, list[PlanResult]]:
    """``touchpatch plan``'s search, saying on stderr where its runs are kept and how it goes."""
    seen = [0]

    def progress(i: int, n: int, r: PlanResult) -> None:
        verdict = "reaches" if r.reaches(args.target, args.confidence) else "misses"
        reused, seen[0] = runs.reused - seen[0], runs.reused
        print(f"  [{i}/{n} at most] {r.plan.label}: {r.robot_s:.1f} robot s, {verdict} {_pct(args.target)}"
              + (f" ({reused} runs reused)" if reused else ""), file=sys.stderr, flush=True)

    if runs.kept and not args.fresh:
        print(f"touchpatch plan: continuing in {out}: {runs.kept} finished runs kept in {runs.folder} are reused",
              file=sys.stderr, flush=True)
    print(f"touchpatch plan: simulating candidate plans cheapest first ({len(seeds)} seeds each); every finished "
          f"run is kept in {runs.folder} (after Ctrl-C the same command continues)", file=sys.stderr, flush=True)
    return search_plans(shape, folder, plans, world, args.target, args.confidence, seeds,
                        resolution_mm=resolution, progress=progress, store=runs)


def _write_outputs(args: argparse.Namespace, out: Path, runs: PlanRuns, shape: Shape, folder: Path | None,
                   plans: Sequence[SensingPlan], world: WorldConditions, seeds: Sequence[int], resolution: float,
                   choice: PlanChoice, results: list[PlanResult]) -> int:
    """Print the choice and write ``scene.toml``, ``tracking-plan.toml`` and ``plan.json``."""
    conf = args.confidence
    simulated = [r for r in results if r.runs]
    truth = simulated[0].truth if simulated else None
    ref = next((r.reference_mm for r in results if r.reference_mm is not None), None)
    where = f"p = {np.round(ref, 3).tolist()} mm (snapped, mesh frame)" if ref is not None else \
        f"p near {list(shape.point_mm)} mm (mesh frame)"
    print(f"touchpatch plan: {shape.mesh} at {where}, approach {list(shape.approach)}; world: {world.label}; "
          f"truth: {truth or 'none (no plan simulated)'}")
    print(f"{len(plans)} candidate plans, {sum(not r.feasible and not r.runs for r in results)} infeasible before "
          f"simulation, {len(simulated)} simulated cheapest first over seeds {seeds[0]}-{seeds[-1]}; "
          f"verdict: k1, k2 (relative to max|k|), normal (rad) and patch (relative to its domain) at "
          f"p{100 * conf:g} within {_pct(args.target)}")
    files: dict[str, str] = {}
    if choice.chosen is not None:
        c = choice.chosen
        print(f"cheapest plan: {describe(c, conf)}")
        print("  robot seconds: " + ", ".join(f"{k[:-2]} {v:.1f}" for k, v in c.robot.as_dict().items()
                                             if k.endswith("_s") and k != "total_s")
              + f" (moves {c.robot.moves}, readings {c.robot.readings}); the arm starting at the first approach "
              "start: the move there from wherever it is, is not priced")
        for i, r in enumerate(choice.runner_ups, 1):
            print(f"  runner-up {i}: {describe(r, conf)}")
        scene = plan_scene(shape, folder, c.plan, world, CHECK_SEED, resolution_mm=resolution)
        header = (f"touchpatch plan: {c.plan.label} ({c.plan.strategy}); world {world.label}\n"
                  f"predicted: {c.robot_s:.1f} robot s, curvature error median {_pct(c.stat('curvature', None))}, "
                  f"p{100 * conf:g} {_pct(c.stat('curvature', conf))} (truth: {c.truth}, seeds {seeds[0]}-{seeds[-1]}); "
                  f"this file's seed {CHECK_SEED} was not used for the prediction")
        if c.plan.strategy == "grid":
            header += ("\ngrid plan: each diameter's probes are one sampling plane, points spacing_mm apart "
                       "(ray casts along the approach = up-and-down probes)")
        (out / "scene.toml").write_text(scene_toml(scene, header), encoding="utf-8")
        write_tracking_plan(tracking_plan(c, shape, folder, conf), out / "tracking-plan.toml")
        files = {"scene": str(out / "scene.toml"), "tracking_plan": str(out / "tracking-plan.toml")}
        print(f"wrote {files['scene']} (touchpatch run) and {files['tracking_plan']} (touchpatch rig demo --plan; "
              f"robot frame = mesh frame + {[float(x) for x in PLACEMENT_MM]} mm)")
    else:
        print(f"touchpatch plan: {unreachable_message(choice)}", file=sys.stderr)
    result = {
        "mesh": shape.mesh if folder is None else str(folder / shape.mesh), "units": shape.units,
        "reference_mm": ref, "approach": shape.approach, "world": dataclasses.asdict(world),
        "target": args.target, "confidence": conf, "truth": truth, "seeds": seeds, "reached": choice.reached,
        "chosen": choice.chosen.summary(conf) if choice.chosen else None,
        "runner_ups": [r.summary(conf) for r in choice.runner_ups],
        "best": choice.best.summary(conf) if choice.best else None,
        "message": None if choice.reached else unreachable_message(choice),
        "simulated": [r.summary(conf) for r in simulated if r.feasible],
        "infeasible": [{"plan": r.plan.as_dict(), "reason": r.reason} for r in results if not r.feasible],
        "not_simulated": [{"plan": r.plan.as_dict(), "robot_s": r.robot_s} for r in results if r.feasible and not r.runs],
        "robot_frame": {"placement_mm": [float(x) for x in PLACEMENT_MM], "rule": "robot = mesh (mm) + placement, axes unchanged"},
        "files": files,
        "runs": {"folder": str(runs.folder), "reused": runs.reused, "simulated": runs.simulated, "stale": runs.stale},
    }
    text = json.dumps(jsonable(result), indent=2, allow_nan=False) + "\n"
    (out / "plan.json").write_text(text, encoding="utf-8")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text, encoding="utf-8")
    if runs.reused:
        print(f"touchpatch plan: reused {runs.reused} finished runs of an earlier run in {runs.folder}, "
              f"simulated {runs.simulated} now", file=sys.stderr)
    if runs.stale:
        print(f"touchpatch plan: {runs.stale} stored runs came from other versions of the toolkit or its libraries "
              "and were simulated again", file=sys.stderr)
    if runs.store.damaged:
        print(f"touchpatch plan: {len(runs.store.damaged)} damaged stored runs were moved aside and simulated again: "
              + "; ".join(str(d) for d in runs.store.damaged[:3]), file=sys.stderr)
    print(f"report: {out / 'plan.json'}")
    return 0 if choice.reached else 1


def add_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``touchpatch plan [SCENE.toml] --target T ...``."""
    p = subparsers.add_parser("plan", help="the cheapest sensing plan reaching a target accuracy, simulated on the mesh")
    p.add_argument("scene", nargs="?", default=None, help="scene file (.toml): mesh, reference point, approach")
    p.add_argument("--target", type=float, required=True, help="relative error to reach, e.g. 0.02")
    p.add_argument("--confidence", type=float, default=0.9, help="quantile over noise seeds (default 0.9)")
    p.add_argument("--json", metavar="OUT.json", type=json_file_option, default=None, help="also write the full result here")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (default ./reports/<timestamp>-plan; an unfinished one of the same settings is "
                        "continued, its finished runs reused)")
    p.add_argument("--fresh", action="store_true",
                   help="reuse no finished run: a new output folder even if an unfinished one exists (with --out, "
                        "every run simulated again)")
    p.add_argument("--meshes", metavar="DIR", type=meshes_dir_option, default=None,
                   help="folder searched first for relative mesh paths")
    p.add_argument("--mesh", default=None, help="instead of a scene: a mesh file or builtin:NAME")
    p.add_argument("--point", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"), help="reference point, mesh units")
    p.add_argument("--approach", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"), help="probe direction")
    p.add_argument("--units", default="mm", help="mesh units with --mesh: mm, cm or m (default mm)")
    p.add_argument("--standoff", type=float, default=None, help="with --mesh: ray start behind each sample, mm (default: the mesh's extent)")
    p.add_argument("--noise", type=float, default=None,
                   help="world: sensor noise sigma, mm (default the scene's sensor.noise_mm, else 0.02)")
    p.add_argument("--stiffness", type=float, default=50.0, help="world: object stiffness, N/mm (default 50)")
    p.add_argument("--seeds", type=int, default=16,
                   help="noise seeds per plan; the quantile is taken over them (default 16)")
    p.add_argument("--curves", type=int, nargs="*", default=[3, 4, 6, 8], help="curve counts (default 3 4 6 8)")
    p.add_argument("--half-lengths", type=float, nargs="+", default=None,
                   help="half lengths and grid radii, mm (default 0.5, 1 and 1.5 x the scene's half length, or 10 mm)")
    p.add_argument("--spacings", type=float, nargs="+", default=[0.25, 0.5, 1.0], help="control steps, mm (default 0.25 0.5 1)")
    p.add_argument("--speeds", type=float, nargs="+", default=[10.0, 20.0, 40.0], help="tracking speeds, mm/s (default 10 20 40)")
    p.add_argument("--grid-diameters", type=int, nargs="*", default=[3, 4, 6], help="probe grid diameters (default 3 4 6; none: no grids)")
    p.add_argument("--grid-rings", type=int, nargs="+", default=[2, 3], help="probe grid rings (default 2 3)")
    p.set_defaults(func=_cmd_plan)
    return p
