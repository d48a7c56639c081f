"""End-to-end rig demo and the emulator launcher behind ``touchpatch rig demo|emulate``.

:func:`start_emulators` places a built-in shape in the Cobra's workspace and serves the Adept
protocol on loopback TCP and the joystick on a pseudo-terminal (optionally a Barrett hand
on a second one). :func:`run_demo` tracks three curves through the real drivers, estimates
the curvatures and compares them with the ray-cast sensor on the same mesh (or, for an
analytic world, with exact planar sections) and with the exact curvature. Every run reports
its robot time: the modelled seconds on the emulated rig's clock (in wall time too with
``real_time``) beside the prediction of :func:`~toolkit.rig.timing.tracking_time` by phase,
and the host's compute time over the same run.
"""

from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from ..analytic import ImplicitSurface, Posed, exact_curvature, project_to_surface, section_curve
from ..geometry import as_unit3, as_vector3, sampling_planes
from .adept import AdeptCobra, Workspace
from .dynamics import ContactDynamics
from .emulators import AdeptEmulator, BarrettEmulator, JoystickEmulator, SimulatedRig
from .joystick import JoystickSensor, SensorMount
from .timing import ArmTiming, RobotTime, tracking_time
from .tracker import STOP_ERROR, ContactLog, ContourTracker, TrackerConfig, TrackResult, error_text, stiffness_matched
from .world import AnalyticWorld, MeshWorld, World

if TYPE_CHECKING:
    from ..mesh import Mesh

PLACEMENT_MM = np.array([350.0, 0.0, 40.0])
"""Where the built-in shape's origin goes in the robot base frame (inside the workspace)."""

APPROACH = np.array([0.0, 0.0, -1.0])
"""The pin presses down: the 4-DOF arm tracks the top of the object (thesis Section 2.1);
the default approach of every shape but the bottle (:data:`SHAPE_POINTS`)."""


SHAPE_POINTS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "ellipsoid": ((12.0, 8.0, 20.0), (0.0, 0.0, -1.0)),
    "torus": ((39.0, 6.0, 15.0), (0.0, 0.0, -1.0)),
    "bottle": ((30.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),
    "pebble": ((6.0, -4.0, 15.0), (0.0, 0.0, -1.0)),
    "saddle": ((2.0, 1.0, 0.0), (0.0, 0.0, -1.0)),
}
"""Default reference point near each built-in shape (in the shape's own frame, mm) and the
approach: on top, pressing down, except on the bottle, whose neck (thesis Table 3.1) is
pressed from the side at the waist, as in ``toolkit.studies.common.BUILTIN_SHAPES``."""


@dataclass
class DemoScene:
    """A built-in shape placed in the robot base frame.

    Attributes
    ----------
    name : str
    surface : ImplicitSurface
        Exact surface, posed (mm, base frame).
    mesh : toolkit.mesh.Mesh or None
        The built-in mesh, posed, for the ``"mesh"`` world.
    world : World
        What the emulated pin presses into.
    reference : (3,) float
        The reference point ``p``, on ``world``'s surface, mm.
    planes : list
        The sampling planes (``normal``, ``approach``, ``name``).
    approach : (3,) float
        Unit pressing direction (outside -> inside).
    """

    name: str
    surface: ImplicitSurface
    mesh: object | None
    world: World
    reference: np.ndarray
    planes: list = field(default_factory=list)
    approach: np.ndarray = field(default_factory=lambda: APPROACH.copy())


def make_scene(shape: str = "ellipsoid", world: str = "mesh", point_mm: Sequence[float] | None = None,
               approach: Sequence[float] | None = None, resolution_mm: float = 1.0,
               azimuths_deg: tuple[float, ...] = (0.0, 60.0, 120.0)) -> DemoScene:
    """Place built-in ``shape`` at :data:`PLACEMENT_MM`, with ``p`` near ``point_mm``.

    Parameters
    ----------
    shape : str
        One of :data:`toolkit.mesh.BUILTINS`.
    world : str
        ``"mesh"``: the built-in triangle mesh (Open3D distance queries); ``"analytic"``: the
        exact implicit surface.
    point_mm : (3,) float, optional
        A point near the surface, robot base frame, mm; ``p`` is where the line through it
        along ``approach`` meets the surface. Default: the shape's entry of :data:`SHAPE_POINTS`.
    approach : (3,) float, optional
        Pressing direction (default the shape's, from :data:`SHAPE_POINTS`).
    resolution_mm : float
        Mesh resolution, mm.
    azimuths_deg : tuple of float
        Sampling planes about the approach, degrees.

    Raises
    ------
    ValueError
        Unknown shape or world, a bad point or approach, or a line that misses the surface
        (the message names the point, the approach and the shape).
    """
    from ..mesh import BUILTINS, builtin_mesh, builtin_surface

    if world not in ("mesh", "analytic"):
        raise ValueError(f"world must be 'mesh' or 'analytic', got {world!r}")
    if shape not in BUILTINS:
        raise ValueError(f"unknown shape {shape!r}; expected one of {list(BUILTINS)}")
    local, default_approach = SHAPE_POINTS[shape]
    a = as_unit3(default_approach if approach is None else approach, "approach")
    point = PLACEMENT_MM + np.asarray(local) if point_mm is None else as_vector3(point_mm, "point")
    surface = Posed(builtin_surface(shape), np.eye(3), PLACEMENT_MM.copy())
    try:
        p_exact = project_to_surface(surface, point[None], direction=a)[0]
    except ValueError:
        raise ValueError(f"the line through the point {point.tolist()} mm along the approach {a.tolist()} does "
                         f"not meet the {shape} (placed at {PLACEMENT_MM.tolist()} mm); give --point near its "
                         "surface") from None
    normals, _, approaches = sampling_planes(a, list(azimuths_deg))
    planes = [_Plane(n, ap, f"curve{i}") for i, (n, ap) in enumerate(zip(normals, approaches))]
    if world == "analytic":
        return DemoScene(shape, surface, None, AnalyticWorld(surface), p_exact, planes, a)
    posed, mw = place_mesh(builtin_mesh(shape, resolution_mm=resolution_mm), PLACEMENT_MM, surface)
    from ..sensing import RaycastSensor, SamplingPlane

    p = RaycastSensor(posed).snap_to_surface(p_exact, a)
    planes = [SamplingPlane(pl.normal, pl.approach, pl.name) for pl in planes]
    return DemoScene(shape, surface, posed, mw, p, planes, a)


def place_mesh(mesh: Mesh, placement_mm: np.ndarray,
               surface: ImplicitSurface | None = None) -> tuple[Mesh, MeshWorld]:
    """``mesh`` (a :class:`toolkit.mesh.Mesh`, mm) moved so its origin is at ``placement_mm``
    ``(3,)`` in the robot base frame, and the :class:`~toolkit.rig.world.MeshWorld` of it.

    ``surface`` is the placed exact surface, when there is one.
    """
    from ..mesh import Mesh

    placement = np.asarray(placement_mm, dtype=np.float64)
    posed = Mesh(mesh.vertices + placement, mesh.faces, name=mesh.name, surface=surface)
    return posed, MeshWorld(posed.vertices, posed.faces, origin=placement)


@dataclass(frozen=True)
class _Plane:
    normal: np.ndarray
    approach: np.ndarray
    name: str


@dataclass
class EmulatorSet:
    """Running emulators sharing one :class:`SimulatedRig`; stop with :meth:`stop` or ``with``."""

    rig: SimulatedRig
    adept: AdeptEmulator
    joystick: JoystickEmulator
    barrett: BarrettEmulator | None = None

    @property
    def urls(self) -> dict[str, str]:
        out = {"adept": self.adept.url, "joystick": self.joystick.url}
        if self.barrett is not None:
            out["barrett"] = self.barrett.url
        return out

    def stop(self) -> None:
        for em in (self.barrett, self.joystick, self.adept):
            if em is not None:
                em.stop()

    def __enter__(self) -> "EmulatorSet":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_emulators(world: World, port: int = 0, stiffness_n_per_mm: float = 50.0, noise_n: float = 0.0,
                    seed: int = 0, barrett: bool = False, mount: SensorMount | None = None,
                    workspace: Workspace | None = None, timing: ArmTiming | None = None,
                    real_time: bool = False, dynamics: ContactDynamics | None = None) -> EmulatorSet:
    """Start the Adept (loopback TCP ``port``, 0 = any free) and joystick emulators on ``world``.

    ``timing`` is the arm's (default :class:`~toolkit.rig.timing.ArmTiming`); with ``real_time``
    every MOVE and reading takes its modelled duration in wall time; ``dynamics`` are the
    contact dynamics of :mod:`toolkit.rig.dynamics` (default none: quasi-static contact).
    """
    if not (np.isfinite(noise_n) and noise_n >= 0):
        raise ValueError(f"the joystick noise must be >= 0 N per axis, got {noise_n!r}")
    if not (np.isfinite(stiffness_n_per_mm) and stiffness_n_per_mm > 0):
        raise ValueError(f"the object stiffness must be > 0 N/mm, got {stiffness_n_per_mm!r}")
    rig = SimulatedRig(world, mount=mount or SensorMount(), stiffness_n_per_mm=stiffness_n_per_mm,
                       noise_n=noise_n, seed=seed, timing=timing or ArmTiming(), real_time=real_time,
                       dynamics=dynamics)
    adept = AdeptEmulator(rig, port=port, workspace=workspace).start()
    try:
        joy = JoystickEmulator(rig).start()
    except BaseException:
        adept.stop()
        raise
    hand = None
    if barrett:
        try:
            hand = BarrettEmulator().start()
        except BaseException:
            adept.stop()
            joy.stop()
            raise
    return EmulatorSet(rig, adept, joy, hand)


def curve_sags(snap: Callable[[np.ndarray], np.ndarray], reference: np.ndarray, planes: Sequence,
               half_length_mm: float) -> list[float]:
    """How far each plane's section falls below ``reference`` at ``+-half_length_mm``, mm.

    ``snap`` maps points ``(n, 3)`` onto the surface along the approach; the sag of a plane is
    the mean of its two ends' depth along the plane's in-plane approach (negative: rising), the
    ``sag_mm`` of :func:`~toolkit.rig.timing.tracking_time`.
    """
    p = np.asarray(reference, dtype=np.float64)
    out = []
    for pl in planes:
        a = np.asarray(pl.approach, dtype=np.float64)
        t = np.cross(pl.normal, a)
        ends = snap(np.stack([p + half_length_mm * t, p - half_length_mm * t]))
        out.append(float(np.mean((ends - p) @ a)))
    return out


@dataclass(frozen=True)
class RunTime:
    """What a run on the emulated rig cost: robot seconds (modelled and predicted) and host time.

    Attributes
    ----------
    robot_s : float
        Elapsed modelled robot time on the rig's clock over the run, s.
    predicted : RobotTime
        The prediction of the run, by phase.
    real_time : bool
        The emulators took the modelled durations in wall time.
    moves, readings : int
        MOVE commands and joystick readings the emulators served over the run.
    host_cpu_s : float
        CPU time of the thread that ran the tracker and drivers (the host's compute), s.
    process_cpu_s : float
        CPU time of the whole process (with the emulator threads), s.
    wall_s : float
        Wall time of the run, s.
    """

    robot_s: float
    predicted: RobotTime
    real_time: bool
    moves: int
    readings: int
    host_cpu_s: float
    process_cpu_s: float
    wall_s: float

    def as_dict(self) -> dict:
        """JSON-ready, with ``predicted_error = robot_s / predicted.total_s - 1``."""
        return {"robot_s": self.robot_s, "predicted": self.predicted.as_dict(),
                "predicted_error": self.robot_s / self.predicted.total_s - 1.0,
                "real_time": self.real_time, "moves": self.moves, "readings": self.readings,
                "host_cpu_s": self.host_cpu_s, "process_cpu_s": self.process_cpu_s, "wall_s": self.wall_s}


class RunClock:
    """Measures a run on ``emu`` (a ``with`` block): the rig's modelled clock, the served MOVEs
    and readings, host thread and process CPU time and wall time; :meth:`result` pairs them
    with the prediction."""

    def __init__(self, emu: EmulatorSet) -> None:
        self.emu = emu

    def _now(self) -> tuple:
        e = self.emu
        return (e.rig.clock_s, e.adept.moves, e.joystick.requests, time.thread_time(),
                time.process_time(), time.perf_counter())

    def __enter__(self) -> "RunClock":
        self._start = self._now()
        return self

    def __exit__(self, *exc: object) -> None:
        self._end = self._now()

    def result(self, predicted: RobotTime) -> RunTime:
        d = [b - a for a, b in zip(self._start, self._end)]
        return RunTime(d[0], predicted, self.emu.rig.real_time, int(d[1]), int(d[2]), d[3], d[4], d[5])


def distance_to_start(rig: SimulatedRig, start: np.ndarray) -> float:
    """How far the emulated pin tip is from ``start`` ``(3,)``, mm (``from_mm`` of a prediction)."""
    return float(np.linalg.norm(rig.mount.tip_at_rest(rig.get_pose()) - np.asarray(start)))


def _estimate_dict(est) -> dict:
    return {"k1": est.k1, "k2": est.k2, "d1": est.d1.tolist(), "d2": est.d2.tolist(),
            "normal": est.normal.tolist(), "method": est.method}


def _polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each of ``points`` ``(n, 3)`` to the polyline ``line`` ``(m, 3)``."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.einsum("nmk,mk->nm", points[:, None, :] - a[None], ab) / np.einsum("mk,mk->m", ab, ab)
    t = np.clip(t, 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - foot, axis=2), axis=1)


DEPTH_ERROR_FLAG_MM = 0.02
"""A curve is flagged when its RMS force error, as a depth in the object (``error / k``, mm),
exceeds this: the contacts sit ``F / k`` deep in the object, so a force loop that does not hold
the force makes a wavy curve, worst on soft objects. Measured on the demo (ellipsoid, 12 mm
half curves, 0.5 mm steps): at 5 N/mm with the 50 N/mm gains 0.25-0.34 N RMS = 0.05-0.07 mm,
curvatures 42-64 % off; with stiffness-matched gains 0.04-0.06 N = 0.008-0.013 mm, 2.6 % off;
at 2 N/mm matched 0.06 N = 0.029 mm, 11 % off; at 50 N/mm 0.02-0.04 N = 0.001 mm, 0.1 % off."""

SKIPPED = "skipped"
"""Stop reason of a curve not tracked because the session stopped before it."""


def run_demo(shape: str = "ellipsoid", world: str = "mesh", half_length_mm: float = 12.0,
             spacing_mm: float = 0.5, noise_n: float = 0.0, stiffness_n_per_mm: float = 50.0,
             seed: int = 0, log_path: str | Path | None = None,
             config: TrackerConfig | None = None, real_time: bool = False,
             timing: ArmTiming | None = None, dynamics: ContactDynamics | None = None,
             point_mm: Sequence[float] | None = None, approach: Sequence[float] | None = None) -> dict:
    """Track three curves on an emulated rig and compare the estimate with the simulation.

    With ``real_time`` the emulators take every MOVE's and reading's modelled duration
    (``timing``, default :class:`~toolkit.rig.timing.ArmTiming`) in wall time; ``dynamics``
    are the rig's contact dynamics (default none: quasi-static contact). ``point_mm`` and
    ``approach`` place ``p`` (:func:`make_scene`). Without ``config`` the tracker's gains are
    matched to ``stiffness_n_per_mm`` (:func:`~toolkit.rig.tracker.stiffness_matched`), as
    one sets the tracker up for a known object.

    A curve that ends in a safety stop or a fault leaves the arm STOPPED: the session stops
    there (the remaining curves are ``"skipped"``), rather than sending MOVEs the controller
    refuses; no estimate is made. A curve whose RMS force error, as a depth, exceeds
    :data:`DEPTH_ERROR_FLAG_MM` is flagged, and the run's ``warnings`` say so.

    Returns
    -------
    dict
        JSON-ready: ``tracked`` and ``raycast`` estimates (``k1``, ``k2`` in 1/mm, ``d1``,
        ``d2``, ``normal``), ``exact`` curvature, ``agreement`` (relative differences, normal
        angle in degrees), ``curves`` (``points_mm``, stop reason and ``error`` text, distances
        to the ray-cast section, ``max_force_error`` and ``force_error_rms`` in N and
        ``depth_error_rms_mm``, None without contacts, ``flagged``), ``max_force_error``
        (N, None without contacts),
        ``warnings``, ``safety_stops``, ``contact_log`` (None without ``log_path``: no log is
        written), step timing, and ``time``
        (:meth:`RunTime.as_dict`: modelled robot seconds, the prediction by phase, host CPU
        and wall time of the tracking) and ``estimate_cpu_s`` (the curvature estimate from the
        tracked curves, host CPU s).
    """
    from ..estimate import estimate_curvature

    half, step = float(half_length_mm), float(spacing_mm)
    if not (np.isfinite(half) and half > 0):
        raise ValueError(f"half_length_mm must be > 0, got {half_length_mm!r}")
    if not (np.isfinite(step) and 0 < step <= half):  # before any log is opened or any curve tracked
        raise ValueError(f"spacing_mm must be in (0, half_length_mm = {half:g}], got {spacing_mm!r}")
    scene = make_scene(shape, world, point_mm=point_mm, approach=approach)
    p, a = scene.reference, scene.approach
    # No log asked for: none is written (not one in a temporary folder that nothing removes).
    contact_log = nullcontext() if log_path is None else ContactLog(log_path)
    sags = curve_sags(lambda x: project_to_surface(scene.surface, x, direction=a), p, scene.planes,
                      half_length_mm)
    with start_emulators(scene.world, stiffness_n_per_mm=stiffness_n_per_mm, noise_n=noise_n, seed=seed,
                         timing=timing, real_time=real_time, dynamics=dynamics) as emu, \
            AdeptCobra(emu.adept.url) as robot, JoystickSensor(emu.joystick.url) as sensor, \
            contact_log as log:
        cfg = config or stiffness_matched(TrackerConfig(), stiffness_n_per_mm, emu.rig.mount.compliance_mm_per_n)
        tracker = ContourTracker(robot, sensor, emu.rig.mount, cfg, log=log)
        predicted = tracking_time(cfg, len(scene.planes), half_length_mm, spacing_mm,
                                  stiffness_n_per_mm=stiffness_n_per_mm, sag_mm=sags, timing=emu.rig.timing,
                                  compliance_mm_per_n=emu.rig.mount.compliance_mm_per_n,
                                  from_mm=distance_to_start(emu.rig, p - cfg.standoff_mm * a))
        results = []
        with RunClock(emu) as clock:
            for pl in scene.planes:
                results.append(tracker.track_curve(p, pl.normal, pl.approach, half_length_mm, spacing_mm,
                                                   name=pl.name))
                if results[-1].safety_stop or results[-1].stop_reason == STOP_ERROR:
                    break  # the arm is STOPPED: end the session here
        rejected = sensor.stats.rejected
    run_time = clock.result(predicted)
    stopped_by = results[-1] if len(results) < len(scene.planes) else None
    complete = len(results) == len(scene.planes) and all(r.complete for r in results)
    cpu0 = time.process_time()
    tracked = estimate_curvature([r.curve for r in results], p) if complete else None
    estimate_cpu_s = time.process_time() - cpu0
    if scene.mesh is not None:
        from ..sensing import RaycastSensor

        ref_curves = RaycastSensor(scene.mesh).trace(p, scene.planes, half_length_mm, spacing_mm / 2)
        ref_kind = "raycast on the same mesh"
    else:
        n = int(round(2 * half_length_mm / (spacing_mm / 2))) + 1
        ref_curves = [section_curve(scene.surface, p, pl.normal, pl.approach, half_length_mm, n, pl.name)
                      for pl in scene.planes]
        ref_kind = "exact planar sections"
    reference = estimate_curvature(ref_curves, p)
    exact = exact_curvature(scene.surface, project_to_surface(scene.surface, p[None], direction=a))
    curves = [_curve_dict(r, ref, p, stiffness_n_per_mm) for r, ref in zip(results, ref_curves)]
    for pl in scene.planes[len(results):]:
        curves.append({"name": pl.name, "stop_reason": SKIPPED, "n_contacts": 0, "points_mm": [],
                       "error": f"not tracked: the session stopped after {stopped_by.name}'s "
                                f"{stopped_by.stop_reason}", "flagged": False,
                       **dict.fromkeys(("plane_normal", "max_distance_to_reference_mm", "max_plane_offset_mm",
                                        "max_force_error", "force_error_rms", "depth_error_rms_mm"))})
    errs = [c["max_force_error"] for c in curves if c["max_force_error"] is not None]
    max_ferr = max(errs) if errs else None
    warnings = [f"{c['name']}: force error {c['force_error_rms']:.3f} N RMS, at {stiffness_n_per_mm} N/mm a depth "
                f"of {c['depth_error_rms_mm']:.3f} mm RMS, above {DEPTH_ERROR_FLAG_MM} mm: the force was not "
                "held and the curve is suspect" for c in curves if c["flagged"]]
    if stopped_by is not None:
        warnings.append(f"the session stopped after {stopped_by.name} ({stopped_by.stop_reason}: "
                        f"{error_text(stopped_by.error)}); the arm is STOPPED")
    out = {
        "shape": shape, "world": world, "reference_kind": ref_kind,
        "reference_mm": p.tolist(), "approach": a.tolist(),
        "half_length_mm": half_length_mm, "spacing_mm": spacing_mm,
        "force_n": cfg.force_n, "stiffness_n_per_mm": stiffness_n_per_mm, "noise_n": noise_n,
        "gains": {"kp_mm_per_n": cfg.kp_mm_per_n, "ki_mm_per_n": cfg.ki_mm_per_n,
                  "matched_to_stiffness": config is None},
        "tracked": _estimate_dict(tracked) if tracked is not None else None,
        "raycast": _estimate_dict(reference),
        "exact": {"k1": float(exact.k1[0]), "k2": float(exact.k2[0]), "normal": exact.normal[0].tolist()},
        "curves": curves,
        "max_force_error": max_ferr,
        "force_error_distance_bound_mm": None if max_ferr is None else (cfg.force_n + max_ferr) / stiffness_n_per_mm,
        "warnings": warnings,
        "safety_stops": tracker.safety_stops,
        "rejected_sensor_frames": rejected,
        "lost_sensor_polls": sensor.lost_polls,
        "complete": complete,
        "contact_log": None if log_path is None else str(log_path),
        "median_step_ms": float(np.median(tracker.step_times_s) * 1e3) if tracker.step_times_s else None,
        "time": run_time.as_dict(),
        "estimate_cpu_s": estimate_cpu_s,
    }
    if tracked is not None:
        out["agreement"] = {
            "k1_rel": abs(tracked.k1 - reference.k1) / max(abs(reference.k1), 1e-12),
            "k2_rel": abs(tracked.k2 - reference.k2) / max(abs(reference.k2), 1e-12),
            "normal_angle_deg": float(np.degrees(np.arccos(np.clip(tracked.normal @ reference.normal, -1, 1)))),
        }
    return out


def _curve_dict(r: TrackResult, ref, p: np.ndarray, stiffness_n_per_mm: float) -> dict:
    """JSON of one tracked curve against its reference curve ``ref`` (None entries without contacts)."""
    pts = r.curve.points if r.curve is not None else np.zeros((0, 3))
    t = np.cross(ref.plane_normal, ref.approach)
    s_ref = (ref.points - p) @ t
    s_pts = (pts - p) @ t
    inside = (s_pts >= s_ref.min()) & (s_pts <= s_ref.max())  # compare where both exist
    dist = _polyline_distance(pts[inside], ref.points) if inside.any() else np.zeros(0)
    ferr = r.force_errors_n
    rms = float(np.sqrt(np.mean(ferr ** 2))) if len(ferr) else None
    return {
        "name": r.name, "stop_reason": r.stop_reason, "error": error_text(r.error), "n_contacts": r.n_contacts,
        "plane_normal": r.curve.plane_normal.tolist() if r.curve is not None else None,
        "points_mm": pts.tolist(),
        "max_distance_to_reference_mm": float(dist.max()) if len(dist) else None,
        "max_plane_offset_mm": float(np.max(np.abs((pts - p) @ r.curve.plane_normal))) if len(pts) else None,
        "max_force_error": float(np.max(np.abs(ferr))) if len(ferr) else None,
        "force_error_rms": rms,
        "depth_error_rms_mm": None if rms is None else rms / stiffness_n_per_mm,
        "flagged": rms is not None and rms / stiffness_n_per_mm > DEPTH_ERROR_FLAG_MM,
    }
