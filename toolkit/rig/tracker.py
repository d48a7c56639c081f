"""Planar contour tracking on the rig (thesis Section 2.2, Figure 4.2).

Each control step: estimate the tangent from recent contacts, compute the target (a step
along the tangent plus a PI force correction along the in-plane normal), keep it in the
sampling plane, move, read the force, locate the contact, repeat. A curve through ``p`` is
tracked in two halves from ``p`` (``+t`` then ``-t``), lifting off in between.

The tracker has the same interface as the simulated sensor (:class:`toolkit.sensing.TouchSensor`:
``snap_to_surface`` and ``trace``), plus :meth:`ContourTracker.sense` for one curve and
:meth:`ContourTracker.track_curve`, which never raises for rig faults and says why it stopped.
:meth:`ContourTracker.probe` probes a grid of points instead, one guarded up-and-down
probe each (the thesis's alternative to tracking, Chapter 4), with the same fault handling.

Stops: the requested length (``"length"``), loss of contact (``"contact_lost"``), no contact
on approach (``"no_contact"``), force above the limit (``"force_limit"``) or sensor saturation
(``"saturation"``) -- both retract first, then STOP; with ``monitor=True`` these are also
caught during a move, which the monitor STOPs mid-way before the tracker RESETs, retracts
and STOPs (:mod:`toolkit.rig.monitor`) -- and any rig error (``"error"``: timeout,
connection lost, protocol error, refused command, a pose reported off its target, and the
OS's own errors of a failing port), after a best-effort retract and STOP, whichever device
failed. Every MOVE's reported pose is checked against its target
(:data:`ARRIVAL_TOLERANCE_MM` unless the tracker is given another).
Contacts go to an optional JSON-lines log as they are captured (:class:`ContactLog`); an
interrupted run (Ctrl-C, a crash) loses none of them, and the arm is sent STOP on the way out.
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterator, Protocol, Sequence

import numpy as np

from ..curves import DataCurve
from ..geometry import as_unit3, as_vector3, unit
from .adept import Pose
from .errors import LOW_LEVEL_ERRORS, ForceLimit, MissedTarget, RigError, SafetyStop, as_rig_error
from .joystick import ForceReading, SensorMount
from .monitor import ForceMonitor

STOP_LENGTH = "length"
STOP_CONTACT_LOST = "contact_lost"
STOP_NO_CONTACT = "no_contact"
STOP_FORCE_LIMIT = "force_limit"
STOP_SATURATION = "saturation"
STOP_ERROR = "error"
STOP_MAX_STEPS = "max_steps"
#: A half curve also ends (``"length"``) once a contact is this many half lengths from p:
#: where the surface falls away steeply along the track (down an object's side) the progress
#: along the track stalls while the contacts run on (seen: 42 mm from p on a +-15 mm curve).
MAX_REACH_FACTOR = 1.25
STOP_DONE = "done"
SAFETY_REASONS = (STOP_FORCE_LIMIT, STOP_SATURATION)
COMPLETE_REASONS = (STOP_LENGTH,)


class Robot(Protocol):
    """What the tracker needs from the arm (:class:`~toolkit.rig.adept.AdeptCobra`)."""

    last_pose: Pose | None

    def where(self) -> Pose: ...
    def move_to(self, pose: Pose, speed_mm_s: float) -> Pose: ...
    def stop(self) -> Pose | None: ...
    def reset(self) -> None: ...


class ForceSensor(Protocol):
    """What the tracker needs from the sensor (:class:`~toolkit.rig.joystick.JoystickSensor`)."""

    def read(self) -> ForceReading: ...


@dataclass(frozen=True)
class TrackerConfig:
    """Control parameters. Forces in N, lengths in mm, speeds in mm/s.

    Attributes
    ----------
    force_n : float
        Contact force to hold along the in-plane normal.
    contact_threshold_n : float
        In-plane force above which the pin is in contact (contacts are recorded).
    lost_threshold_n : float
        In-plane force below which a step counts as out of contact.
    lost_steps : int
        Consecutive out-of-contact steps that end a curve (``"contact_lost"``).
    force_limit_n : float
        Safety limit: retract and stop above it.
    kp_mm_per_n, ki_mm_per_n : float
        PI gains of the normal correction per step (``ki`` per step of accumulated error).
    max_correction_mm : float
        Largest normal correction in one step.
    speed_mm_s, approach_speed_mm_s : float
        Commanded speed while tracking / approaching and retracting.
    standoff_mm : float
        Start of each approach, outside the surface along the approach.
    approach_step_mm : float
        Step of the guarded approach.
    max_approach_mm : float
        Approach travel after which there is no contact (``"no_contact"``), in whole steps
        (:attr:`approach_steps`), each read.
    retract_mm : float
        Retraction along the outward normal after a safety stop.
    tangent_window_mm : float
        Chord of recent contacts the tangent is fitted over, mm: the contacts back from the
        last one until one is this far from it. A length, not a count, so that the fit
        averages over the same stretch of surface at every step: at 0.1 mm steps a count of
        6 is a 0.6 mm chord, across which a soft object's indentation noise swamps the slope.
        The contacts sit ``F / k`` inside the object, so on a soft one a force error shifts
        them, tilts a short fit and steers the force loop in turn: with 2 mm the force
        oscillated to the limit on a 2 N/mm object at 0.25-0.5 mm steps, with 4 mm it holds
        (``docs/rig.md``); the parabola keeps the fit true to the curve over that chord.
    tangent_min_points : int
        Fewest contacts in the fit, at least 3 (the parabola through them): with coarse
        steps the window reaches further back than ``tangent_window_mm`` for them.
    tangent_start_mm : float
        Chord the contacts of a half curve must span before the fit is used, mm (at most
        ``tangent_window_mm``). Until then the normal comes from the force, with friction
        taken out. Coulomb friction acts along the tangent, against the sliding: it tilts
        the measured force by the friction angle ``atan(mu)`` (11 deg at ``mu = 0.2``)
        against the motion, so that steering across the sliding force steers away from the
        surface (``docs/rig.md``, "Contact dynamics"). So: while settling (at rest) the
        normal is the mean direction of the settling readings (the beam holds the friction
        of the last small slide, whose sense changes as the settling moves press in and back
        off); the jump of the force's direction at the first reading after the pin starts to
        slide is taken as the friction angle, and subtracted from the force's direction at
        every later start-up step. The tracker does not need ``mu``. The jump includes the
        normal's turn over that first step (``spacing / R`` on a radius ``R``), by which the
        start-up normal lags.
    settle_tolerance_n, settle_steps, max_settle_steps : float, int, int
        After each approach the tracker holds still under force control until the force is
        within ``settle_tolerance_n`` of ``force_n`` for ``settle_steps`` steps (at most
        ``max_settle_steps``); only then does it advance and record contacts, so the first
        contacts near ``p`` are not taken at a lower force (a dent in the curve at ``p``).
    min_points : int
        Fewest contacts a curve may have in :meth:`ContourTracker.trace`.
    max_steps_factor : float
        Steps allowed per half curve, as a multiple of ``half_length / spacing``.
    """

    force_n: float = 1.0
    contact_threshold_n: float = 0.3
    lost_threshold_n: float = 0.15
    lost_steps: int = 3
    force_limit_n: float = 3.5
    kp_mm_per_n: float = 0.04
    ki_mm_per_n: float = 0.008
    max_correction_mm: float = 0.3
    speed_mm_s: float = 20.0
    approach_speed_mm_s: float = 5.0
    standoff_mm: float = 2.0
    approach_step_mm: float = 0.05
    max_approach_mm: float = 6.0
    retract_mm: float = 3.0
    tangent_window_mm: float = 4.0
    tangent_min_points: int = 3
    tangent_start_mm: float = 0.5
    settle_tolerance_n: float = 0.05
    settle_steps: int = 2
    max_settle_steps: int = 40
    min_points: int = 5
    max_steps_factor: float = 3.0

    @property
    def approach_steps(self) -> int:
        """Steps of a guarded approach that finds nothing: ``max_approach_mm`` in whole
        ``approach_step_mm`` steps, rounded up; its deepest point is that many steps in."""
        return math.ceil(self.max_approach_mm / self.approach_step_mm)

    def __post_init__(self) -> None:
        if not 0 < self.lost_threshold_n <= self.contact_threshold_n < self.force_n < self.force_limit_n:
            raise ValueError("need 0 < lost_threshold_n <= contact_threshold_n < force_n < force_limit_n, "
                             f"got {self.lost_threshold_n}, {self.contact_threshold_n}, "
                             f"{self.force_n}, {self.force_limit_n}")
        if not (isinstance(self.tangent_min_points, int) and self.tangent_min_points >= 3):
            raise ValueError(f"need tangent_min_points an integer >= 3, got {self.tangent_min_points!r}")
        if not 0 < self.tangent_start_mm <= self.tangent_window_mm:
            raise ValueError("need 0 < tangent_start_mm <= tangent_window_mm, "
                             f"got {self.tangent_start_mm}, {self.tangent_window_mm}")


ARRIVAL_TOLERANCE_MM = 0.1
"""Largest distance between a MOVE's target and the flange position the controller reports on
arrival, mm; beyond it the move is a :class:`~toolkit.rig.errors.MissedTarget` fault. The Cobra
600's repeatability is +-0.017 mm; 0.1 mm leaves room for a controller that reports the
measured rather than the commanded pose."""

GAIN_REFERENCE_N_PER_MM = 50.0
"""Object stiffness the tracker's default PI gains are set for (the rig demo's), N/mm."""


def stiffness_matched(config: TrackerConfig, stiffness_n_per_mm: float, compliance_mm_per_n: float) -> TrackerConfig:
    """``config`` with its PI gains scaled to an object of ``stiffness_n_per_mm`` N/mm.

    The force changes by ``k_c = k / (1 + C k)`` N per mm the pin is pushed along the normal
    (the object's stiffness ``k`` in series with the beam's compliance ``C``, mm/N), so the
    loop gain per step is ``kp k_c``; ``kp`` and ``ki`` are scaled to keep it what it is on a
    :data:`GAIN_REFERENCE_N_PER_MM` object (with the default gains a 5 N/mm object is
    tracked too slowly to follow it, ``docs/rig.md``).
    """
    k, c = float(stiffness_n_per_mm), float(compliance_mm_per_n)
    if not (math.isfinite(k) and k > 0):
        raise ValueError(f"stiffness_n_per_mm must be a positive number of N/mm, got {stiffness_n_per_mm!r}")
    ref = GAIN_REFERENCE_N_PER_MM
    scale = (ref / (1.0 + c * ref)) / (k / (1.0 + c * k))
    return replace(config, kp_mm_per_n=config.kp_mm_per_n * scale, ki_mm_per_n=config.ki_mm_per_n * scale)


@dataclass(frozen=True, eq=False)
class TrackResult:
    """One tracked curve and how it ended.

    Attributes
    ----------
    name : str
    curve : DataCurve or None
        The contacts captured (ordered along the curve), ``None`` when there are none.
    stop_reason : str
        Why tracking ended (module docstring); ``complete`` is ``stop_reason == "length"``.
    error : RigError or None
        The fault behind ``"error"``/safety stops.
    forces_n : (n,) float
        In-plane force magnitude at each contact, N.
    force_errors_n : (n,) float
        ``force_n`` minus the normal force at each contact after the first ``settle`` steps, N.
    steps : int
        Control steps executed.
    retracted : bool
        A retraction was performed after a safety stop or error.
    """

    name: str
    curve: DataCurve | None
    stop_reason: str
    error: RigError | None
    forces_n: np.ndarray
    force_errors_n: np.ndarray
    steps: int
    retracted: bool = False

    @property
    def complete(self) -> bool:
        return self.stop_reason in COMPLETE_REASONS

    @property
    def safety_stop(self) -> bool:
        return self.stop_reason in SAFETY_REASONS

    @property
    def n_contacts(self) -> int:
        return 0 if self.curve is None else len(self.curve)


@dataclass(frozen=True, eq=False)
class ProbeResult:
    """A grid of up-and-down probes (:meth:`ContourTracker.probe`) and how it ended.

    Attributes
    ----------
    name : str
    offsets_mm : (n, 2) float
        The requested offsets in the tangent plane at ``p``, mm.
    points : (m, 3) float
        Contact points of the probes done, in order (``m <= n``; ``m < n`` when stopped), mm.
    forces_n : (m,) float
        In-plane force magnitude at each contact, N.
    stop_reason : str
        ``"done"`` when every probe touched, else as for :class:`TrackResult`
        (``"no_contact"``: probe ``m`` touched nothing).
    error : RigError or None
        The fault behind ``"error"``/safety stops.
    retracted : bool
        A retraction was performed after a safety stop or error.
    """

    name: str
    offsets_mm: np.ndarray
    points: np.ndarray
    forces_n: np.ndarray
    stop_reason: str
    error: RigError | None
    retracted: bool = False

    @property
    def complete(self) -> bool:
        return self.stop_reason == STOP_DONE

    @property
    def n_contacts(self) -> int:
        return len(self.points)


class TrackingAborted(RigError):
    """Tracking ended early for a fault or safety stop; ``results`` keeps everything captured."""

    def __init__(self, results: Sequence[TrackResult]) -> None:
        self.results = list(results)
        bad = [r for r in self.results if not r.complete]
        parts = [f"{r.name}: {r.stop_reason} after {r.n_contacts} contacts"
                 + (f" ({r.error})" if r.error else "") for r in bad]
        super().__init__("tracking aborted: " + "; ".join(parts))


class ContactLog:
    """Append-only JSON-lines record of contacts, flushed per line so nothing is lost.

    Records: ``{"type": "curve", "name", "reference", "plane_normal", "approach"}``, then
    ``{"type": "contact", "curve", "half", "i", "point_mm", "force_n", "flange"}`` per
    contact, then ``{"type": "end", "curve", "reason", "error"}``. ``half`` is ``+1`` or
    ``-1`` (the direction along the tracking direction from ``p``). Read back with
    :func:`load_contact_log`.
    """

    def __init__(self, path: str | os.PathLike, fsync: bool = False) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self._f = None

    def __enter__(self) -> "ContactLog":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        if self._f is None:
            partial = _ends_mid_line(self.path)
            self._f = open(self.path, "a", encoding="utf-8")
            if partial:  # an earlier run died mid-write: end its line, or the next record is lost
                self._f.write("\n")

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def write(self, record: dict) -> None:
        self.open()
        self._f.write(json.dumps(record) + "\n")
        self._f.flush()
        if self.fsync:
            os.fsync(self._f.fileno())


def _ends_mid_line(path: Path) -> bool:
    """``path`` exists, is not empty and does not end in a newline (a process died mid-write)."""
    try:
        with open(path, "rb") as f:
            if f.seek(0, os.SEEK_END) == 0:
                return False
            f.seek(-1, os.SEEK_END)
            return f.read(1) != b"\n"
    except FileNotFoundError:
        return False


def _log_records(path: str | os.PathLike) -> Iterator[dict]:
    """The records of a contact log, skipping a truncated line (the process died mid-write)."""
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            yield json.loads(line)
        except json.JSONDecodeError:
            continue


def load_contact_log(path: str | os.PathLike) -> dict[str, DataCurve]:
    """Rebuild the data curves of a contact log (also of an interrupted run).

    A truncated last line (the process died mid-write) is ignored.
    """
    meta: dict[str, dict] = {}
    pts: dict[str, dict[int, list]] = {}
    for rec in _log_records(path):
        if rec.get("type") == "curve":
            meta[rec["name"]] = rec
            pts[rec["name"]] = {1: [], -1: []}
        elif rec.get("type") == "contact" and rec.get("curve") in pts:
            pts[rec["curve"]][int(rec["half"])].append(rec["point_mm"])
    out = {}
    for name, m in meta.items():
        halves = pts[name]
        ordered = list(reversed(halves[-1])) + halves[1]
        if ordered:
            out[name] = DataCurve(np.array(ordered), m["plane_normal"], m["approach"], name=name)
    return out


def as_offsets(offsets_mm: np.ndarray, what: str) -> np.ndarray:
    """``offsets_mm`` as a finite ``(n, 2)`` float array, ``n >= 1``; ValueError naming ``what``."""
    off = np.asarray(offsets_mm, dtype=np.float64)
    if off.ndim != 2 or off.shape[1] != 2 or len(off) == 0 or not np.all(np.isfinite(off)):
        raise ValueError(f"{what}: offsets_mm must be a finite (n, 2) array with n >= 1, got shape {off.shape}")
    return off


def error_text(error: BaseException | None) -> str | None:
    """``"ErrorType: message"`` of a stop's error, for logs and JSON (None without one)."""
    return None if error is None else f"{type(error).__name__}: {error}"


def load_probe_log(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The probe contacts ``(m, 3)`` of each grid in a contact log, in probing order (also of an
    interrupted run; a truncated last line is ignored)."""
    out: dict[str, list] = {}
    for rec in _log_records(path):
        if rec.get("type") == "grid":
            out[rec["name"]] = []
        elif rec.get("type") == "probe" and rec.get("grid") in out:
            out[rec["grid"]].append(rec["point_mm"])
    return {name: np.array(pts, dtype=np.float64).reshape(-1, 3) for name, pts in out.items()}


def best_yaw(mount: SensorMount, plane_normal: np.ndarray, yaw_range: tuple[float, float] = (-180.0, 180.0)) -> float:
    """Flange yaw (degrees) putting the joystick's sensing axes closest to the sampling plane.

    Minimises ``sum_i (n . a_i(yaw))^2`` on a 0.1 degree grid; among equal minima the yaw
    nearest 0 wins. With a 4-DOF arm the axes lie exactly in the plane only for vertical
    planes; otherwise the out-of-plane part of the force is unmeasured.
    """
    yaws = np.arange(yaw_range[0], yaw_range[1] + 1e-9, 0.1)
    c, s = np.cos(np.radians(yaws)), np.sin(np.radians(yaws))
    a = np.asarray(mount.axes)  # (2, 3) tool frame
    n = np.asarray(plane_normal)
    # world axis i at yaw: (c ax - s ay, s ax + c ay, az)
    dots = (n[0] * (c[:, None] * a[None, :, 0] - s[:, None] * a[None, :, 1])
            + n[1] * (s[:, None] * a[None, :, 0] + c[:, None] * a[None, :, 1])
            + n[2] * a[None, :, 2])
    cost = np.sum(dots**2, axis=1)
    best = np.flatnonzero(cost <= cost.min() + 1e-12)
    return float(yaws[best[np.argmin(np.abs(yaws[best]))]])


def tangent_from_contacts(contacts: np.ndarray, plane_normal: np.ndarray, forward: np.ndarray) -> np.ndarray | None:
    """Unit tangent at the last of ``contacts`` ``(m, 3)``, in the plane, along ``forward``.

    Fits ``h = c0 + c1 s + c2 s^2`` over the chord of the window (``s`` along the chord,
    ``h`` across it in the plane; the interpolating parabola with 3 points, a line with 2)
    and differentiates at the last point. ``None`` with fewer than 2 distinct points.
    """
    if len(contacts) < 2:
        return None
    chord = contacts[-1] - contacts[0]
    chord = chord - plane_normal * (chord @ plane_normal)
    length = float(np.linalg.norm(chord))
    if length < 1e-9:
        return None
    et = chord / length
    if et @ forward < 0:
        et = -et
    en = _cross(plane_normal, et)
    rel = contacts - contacts[-1]
    s, h = rel @ et, rel @ en
    slope = None
    if len(contacts) >= 3:
        # least squares h = c0 + c1 s + c2 s^2 by its normal equations (3 x 3), with s
        # scaled by the chord so that they stay well conditioned
        u = s / length
        v = np.stack([np.ones_like(u), u, u * u], axis=1)
        try:
            slope = float(np.linalg.solve(v.T @ v, v.T @ h)[1]) / length  # at s = 0, the last point
        except np.linalg.LinAlgError:  # two of three points at the same s: fit the line
            pass
    if slope is None:  # the line through the points
        s0 = s - s.mean()
        slope = float((s0 @ h) / (s0 @ s0))
    return unit(et + slope * en)


@dataclass
class _HalfState:
    contacts: list = field(default_factory=list)
    forces: list = field(default_factory=list)
    errors: list = field(default_factory=list)


@contextmanager
def sigint_ignored() -> Iterator[None]:
    """Ignore Ctrl-C while the arm is brought to a safe stop and the data written (in the main
    thread, the only one Python delivers it to; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


class ContourTracker:
    """Hybrid force/position planar contour tracker over the rig drivers.

    Parameters
    ----------
    robot : Robot
        An opened :class:`~toolkit.rig.adept.AdeptCobra` (or anything alike).
    sensor : ForceSensor
        An opened :class:`~toolkit.rig.joystick.JoystickSensor`.
    mount : SensorMount
        The pin and joystick geometry.
    config : TrackerConfig
    log : ContactLog, optional
        Where contacts are written as they are captured.
    arrival_tolerance_mm : float
        Largest distance of the pose reported after a MOVE from its target, mm
        (:data:`ARRIVAL_TOLERANCE_MM`).
    monitor : bool
        Protective stop during moves (:mod:`toolkit.rig.monitor`): every move that can touch
        (approach, tracking steps, lifts and transits; not the retraction) runs with a
        thread reading the sensor, which sends STOP mid-move above ``force_limit_n``; the
        tracker then RESETs, retracts and STOPs. Needs a robot driver safe from two
        threads and a controller that acts on STOP during a MOVE (protocol v2). Switch it
        on for real hardware and real-time emulation; off (the default) the force is read
        only between moves, and instantly modelled moves give the same counts as before.
    """

    def __init__(self, robot: Robot, sensor: ForceSensor, mount: SensorMount | None = None,
                 config: TrackerConfig | None = None, log: ContactLog | None = None,
                 arrival_tolerance_mm: float = ARRIVAL_TOLERANCE_MM, monitor: bool = False) -> None:
        if not arrival_tolerance_mm > 0:
            raise ValueError(f"arrival_tolerance_mm must be > 0 mm, got {arrival_tolerance_mm!r}")
        self.arrival_tolerance_mm = float(arrival_tolerance_mm)
        self.robot = robot
        self.sensor = sensor
        self.mount = mount or SensorMount()
        self.config = config or TrackerConfig()
        self.log = log
        self.monitor = ForceMonitor(robot, sensor, self.config.force_limit_n) if monitor else None
        self.results: list[TrackResult] = []
        self.safety_stops = 0
        self.step_times_s: list[float] = []
        self._target: Pose | None = None  # the last MOVE's target

    # -- TouchSensor interface ----------------------------------------------------------
    def snap_to_surface(self, point: np.ndarray, approach: np.ndarray) -> np.ndarray:
        """First contact along ``approach`` starting ``standoff_mm`` before ``point`` ``(3,)``.

        The plane used for the yaw is the vertical one through the approach (any yaw for a
        vertical approach). Raises :class:`RigError` on faults or when nothing is touched.
        """
        p = as_vector3(point, "point")
        a = as_unit3(approach, "approach")
        nrm, yaw = self._plane_of_approach(a)
        start = p - self.config.standoff_mm * a
        try:
            x, reading, pose = self._approach(start, a, nrm, yaw)
        except _SafetyEvent as ev:
            self.safety_stops += 1
            raise ev.error from None
        except (_SensorFailure, RigError, *LOW_LEVEL_ERRORS) as exc:
            _, error, _ = self._fault(exc, a)
            raise error from None
        if reading is None:
            raise RigError(f"no contact within {self.config.max_approach_mm} mm along {a.tolist()} from {start.tolist()}")
        contact = self.mount.contact_point(pose, reading.force_n)
        self._move_tip(x - self.config.standoff_mm * a, yaw, self.config.approach_speed_mm_s)  # away: unguarded
        return contact

    def trace(self, reference: np.ndarray, planes: Sequence, half_length_mm: float,
              spacing_mm: float) -> list[DataCurve]:
        """One data curve per plane (objects with ``normal``, ``approach``, ``name``).

        Raises
        ------
        TrackingAborted
            A curve ended for a fault or safety stop; ``.results`` holds every curve so far.
        toolkit.sensing.CurveTooShort
            A curve has fewer than ``min_points`` contacts.
        """
        results = []
        for i, plane in enumerate(planes):
            r = self.track_curve(reference, plane.normal, plane.approach, half_length_mm,
                                 spacing_mm, name=getattr(plane, "name", f"curve{i}"))
            results.append(r)
            if r.stop_reason in SAFETY_REASONS or r.stop_reason == STOP_ERROR:
                raise TrackingAborted(results)
        short = [r for r in results if r.n_contacts < self.config.min_points]
        if short:
            from ..sensing import CurveTooShort, TraceResult

            raise CurveTooShort([TraceResult(r.name, r.curve, 0, r.n_contacts, 0, 0, True) for r in short],
                                self.config.min_points)
        return [r.curve for r in results]

    def sense(self, reference: np.ndarray, plane_normal: np.ndarray, approach: np.ndarray,
              half_length_mm: float, spacing_mm: float = 0.5, name: str = "curve") -> DataCurve:
        """Track one curve and return it; raises :class:`TrackingAborted` unless complete."""
        r = self.track_curve(reference, plane_normal, approach, half_length_mm, spacing_mm, name)
        if not r.complete:
            raise TrackingAborted([r])
        return r.curve

    # -- tracking -------------------------------------------------------------------------
    def track_curve(self, reference: np.ndarray, plane_normal: np.ndarray, approach: np.ndarray,
                    half_length_mm: float, spacing_mm: float = 0.5, name: str = "curve") -> TrackResult:
        """Track the section of the sampling plane through ``reference`` over +-``half_length_mm``.

        Never raises for rig faults: they end the curve and are reported in the result.

        Parameters
        ----------
        reference : (3,) float
            The point ``p`` on the surface, mm.
        plane_normal : (3,) float
            Sampling plane normal.
        approach : (3,) float
            Pressing direction (outside -> inside); its in-plane part is used.
        half_length_mm : float
            Extent on each side of ``p`` along the tracking direction ``t = n x a``, mm.
        spacing_mm : float
            Advance along the tangent per control step, mm.
        """
        cfg = self.config
        p = as_vector3(reference, "reference")
        nrm = as_unit3(plane_normal, "plane_normal")
        a = as_unit3(approach, "approach")
        a_in = a - nrm * (a @ nrm)
        if np.linalg.norm(a_in) < 1e-6:
            raise ValueError(f"{name}: approach is perpendicular to the sampling plane")
        a_in = unit(a_in)
        if not half_length_mm > 0 or not spacing_mm > 0:
            raise ValueError(f"half_length_mm and spacing_mm must be > 0, got {half_length_mm}, {spacing_mm}")
        t0 = np.cross(nrm, a_in)
        yaw = best_yaw(self.mount, nrm)
        if self.log:
            self.log.write({"type": "curve", "name": name, "reference": p.tolist(),
                            "plane_normal": nrm.tolist(), "approach": a_in.tolist()})
        halves = {1: _HalfState(), -1: _HalfState()}
        reason, error, steps, retracted = STOP_LENGTH, None, 0, False
        max_steps = int(np.ceil(cfg.max_steps_factor * half_length_mm / spacing_mm)) + 10
        start = p - cfg.standoff_mm * a_in
        try:
            for sigma in (1, -1):
                x, reading, pose = self._approach(start, a_in, nrm, yaw)
                if reading is None:
                    reason = STOP_NO_CONTACT
                    break
                reason, n_steps, x = self._track_half(p, nrm, a_in, sigma * t0, sigma, x, reading,
                                                      pose, yaw, half_length_mm, spacing_mm,
                                                      max_steps, halves[sigma], name)
                steps += n_steps
                # Lift off above every contact so far (also after running off an edge, so the
                # next move cannot sweep through the object), then go back over p.
                hs = [(c - p) @ (-a_in) for h in halves.values() for c in h.contacts]
                lift = max(max(hs, default=0.0), 0.0) + cfg.standoff_mm
                x_up = x + (lift - (x - p) @ (-a_in)) * (-a_in)
                self._move_tip(x_up, yaw, cfg.approach_speed_mm_s, -a_in)
                self._move_tip(p + lift * (-a_in), yaw, cfg.speed_mm_s, -a_in)
                if reason != STOP_LENGTH:
                    break
        except (_SafetyEvent, _SensorFailure, RigError, *LOW_LEVEL_ERRORS) as exc:
            reason, error, retracted = self._fault(exc, a_in)
        except BaseException:
            self._interrupted("curve", name, a_in)
            raise
        h1, h2 = halves[1], halves[-1]
        pts = list(reversed(h2.contacts)) + h1.contacts
        curve = DataCurve(np.array(pts), nrm, a_in, name=name) if pts else None
        result = TrackResult(
            name=name, curve=curve, stop_reason=reason, error=error,
            forces_n=np.array(list(reversed(h2.forces)) + h1.forces),
            force_errors_n=np.array(h2.errors + h1.errors), steps=steps, retracted=retracted)
        if self.log:
            self.log.write({"type": "end", "curve": name, "reason": reason,
                            "error": error_text(error)})
        self.results.append(result)
        return result

    # -- grid probing ---------------------------------------------------------------------
    def probe(self, reference: np.ndarray, offsets_mm: np.ndarray, approach: np.ndarray,
              frame_u: np.ndarray, frame_v: np.ndarray, name: str = "grid") -> ProbeResult:
        """One guarded up-and-down probe per offset in the tangent plane at ``reference``.

        Per probe, in the given order: move (at ``speed_mm_s``) to the lift height above the
        point ``p + u frame_u + v frame_v``, approach along ``approach`` in steps until the
        contact force crosses ``contact_threshold_n``, take the contact point, lift
        (at ``approach_speed_mm_s``) to ``standoff_mm`` above every contact so far (measured
        from the tangent plane), so the next transit cannot sweep through the object.
        Never raises for rig faults: as in :meth:`track_curve` they end the grid (retract and
        STOP), the contacts so far are kept in the result and the log.
        ``toolkit.rig.timing.probing_time`` predicts the robot time of this sequence.

        Parameters
        ----------
        reference : (3,) float
            The point ``p``, mm.
        offsets_mm : (n, 2) float
            Probe offsets along ``frame_u`` and ``frame_v``, mm.
        approach : (3,) float
            Pressing direction (outside -> inside).
        frame_u, frame_v : (3,) float
            Orthonormal directions of the tangent plane, both perpendicular to ``approach``.

        Returns
        -------
        ProbeResult
        """
        cfg = self.config
        p = as_vector3(reference, "reference")
        a = as_unit3(approach, "approach")
        fu, fv = as_unit3(frame_u, "frame_u"), as_unit3(frame_v, "frame_v")
        if max(abs(fu @ a), abs(fv @ a), abs(fu @ fv)) > 1e-6:
            raise ValueError(f"{name}: frame_u and frame_v must be orthonormal and perpendicular to the approach")
        off = as_offsets(offsets_mm, name)
        nrm, yaw = self._plane_of_approach(a)
        if self.log:
            self.log.write({"type": "grid", "name": name, "reference": p.tolist(), "approach": a.tolist(),
                            "frame_u": fu.tolist(), "frame_v": fv.tolist()})
        points, forces = [], []
        reason, error, retracted = STOP_DONE, None, False
        top = 0.0  # highest contact so far above the tangent plane, mm
        try:
            for i, (u, v) in enumerate(off):
                q = p + u * fu + v * fv
                x, reading, pose = self._approach(q - (cfg.standoff_mm + top) * a, a, nrm, yaw)
                if reading is None:
                    self._lift_to(q - (cfg.standoff_mm + top) * a, yaw, -a)
                    reason = STOP_NO_CONTACT
                    break
                c = self.mount.contact_point(pose, reading.force_n)
                points.append(c)
                forces.append(float(np.linalg.norm(self._in_plane_force(pose, reading, nrm))))
                if self.log:
                    self.log.write({"type": "probe", "grid": name, "i": i, "offset_mm": [float(u), float(v)],
                                    "point_mm": c.tolist(), "force_n": reading.force_n.tolist(),
                                    "flange": list(pose.fields())})
                top = max(top, float((c - p) @ (-a)))
                self._lift_to(q - (cfg.standoff_mm + top) * a, yaw, -a)
        except (_SafetyEvent, _SensorFailure, RigError, *LOW_LEVEL_ERRORS) as exc:
            reason, error, retracted = self._fault(exc, a)
        except BaseException:
            self._interrupted("grid", name, a)
            raise
        if self.log:
            self.log.write({"type": "end", "grid": name, "reason": reason,
                            "error": error_text(error)})
        return ProbeResult(name, off, np.array(points, dtype=np.float64).reshape(-1, 3),
                           np.array(forces, dtype=np.float64), reason, error, retracted)

    # -- pieces ---------------------------------------------------------------------------
    def _plane_of_approach(self, a: np.ndarray) -> tuple[np.ndarray, float]:
        """Normal of the vertical plane through the unit approach ``a`` (any, for a vertical
        approach) and the yaw that fits the joystick's axes to it, degrees."""
        helper = np.cross(a, [0.0, 0.0, 1.0])
        nrm = unit(helper) if np.linalg.norm(helper) > 1e-6 else np.array([0.0, 1.0, 0.0])
        return nrm, best_yaw(self.mount, nrm)

    def _move_tip(self, tip: np.ndarray, yaw: float, speed: float, outward: np.ndarray | None = None) -> Pose:
        """Move the pin tip to ``tip`` (3,) mm; guarded by the monitor unless ``outward`` (the
        retraction direction, (3,)) is ``None``, as for a move away from the surface."""
        return self._move(self.mount.flange_for_tip(tip, yaw), speed, outward, yaw)

    def _move(self, target: Pose, speed: float, outward: np.ndarray | None = None, yaw: float = 0.0) -> Pose:
        """One MOVE, guarded by the monitor when ``outward`` is given (:meth:`_guarded_move`),
        and its reported pose checked against ``target`` (``arrival_tolerance_mm``)."""
        if self.monitor is None or outward is None:
            reached = self.robot.move_to(target, speed)
        else:
            reached = self._guarded_move(target, speed, outward, yaw)
        self._target = target  # acknowledged: a retraction starts from it
        dx, dy, dz = reached.x - target.x, reached.y - target.y, reached.z - target.z
        off = math.sqrt(dx * dx + dy * dy + dz * dz)
        if not off <= self.arrival_tolerance_mm:  # also a NaN pose
            raise MissedTarget(f"the arm reports {reached} after a MOVE to {target}: {off:.3f} mm off, "
                               f"beyond the arrival tolerance {self.arrival_tolerance_mm} mm")
        return reached

    def _guarded_move(self, pose: Pose, speed: float, outward: np.ndarray, yaw: float) -> Pose:
        """A move that can touch, with the monitor on: a force above the limit during it stops
        the arm mid-move (:mod:`toolkit.rig.monitor`); then RESET, retract along ``outward``
        (3,) and STOP, and raise the safety stop; a sensor fault during it stops the arm too
        and is raised as such (after RESET, so that the fault path can retract)."""
        reached = None
        try:
            with self.monitor.guard() as watch:
                reached = self.robot.move_to(pose, speed)
        except RigError:  # interrupted by our STOP, or refused because it came first (ERR 30)
            if watch.tripped is None and watch.error is None:
                raise  # not ours (the controller's watchdog, a refusal): an arm fault
        if watch.tripped is None and watch.error is None:
            return reached
        if watch.stopped:
            self.robot.reset()  # stopped by the monitor; a RigError here is an arm fault
        if watch.error is not None:
            raise _SensorFailure(watch.error)
        r = watch.tripped
        what = ("joystick saturated" if r.saturated else
                f"contact force {r.magnitude:.3f} N reaching the limit {self.config.force_limit_n} N")
        retracted = self._retract(outward, yaw)
        raise _SafetyEvent(STOP_SATURATION if r.saturated else STOP_FORCE_LIMIT,
                           ForceLimit(f"{what} during a move; stopped mid-move, retracted and stopped"),
                           retracted)

    def _in_plane_force(self, pose: Pose, reading: ForceReading, nrm: np.ndarray) -> np.ndarray:
        f = self.mount.force_world(pose, reading.force_n)
        return f - nrm * (f @ nrm)

    def _check_safety(self, reading: ForceReading, f_in: np.ndarray, outward: np.ndarray, yaw: float) -> None:
        mag = float(np.linalg.norm(f_in))
        if reading.saturated or mag > self.config.force_limit_n:
            reason = STOP_SATURATION if reading.saturated else STOP_FORCE_LIMIT
            what = ("joystick saturated" if reading.saturated else
                    f"contact force {mag:.3f} N above the limit {self.config.force_limit_n} N")
            retracted = self._retract(outward, yaw)
            raise _SafetyEvent(reason, ForceLimit(f"{what}; retracted and stopped"), retracted)

    def _retract(self, outward: np.ndarray, yaw: float | None) -> bool:
        """Back off along ``outward`` from the last target acknowledged (else the arm's last
        known pose, else WHERE), at ``yaw`` (``None``: that pose's), then STOP; True when the
        controller acknowledged the retraction move (its reported pose is not checked: after a
        missed target it is not trusted)."""
        ok = False
        try:
            pose = self._target or self.robot.last_pose or self.robot.where()
            tip = self.mount.tip_at_rest(pose) + self.config.retract_mm * unit(outward)
            yaw = pose.yaw if yaw is None else yaw
            self.robot.move_to(self.mount.flange_for_tip(tip, yaw), self.config.approach_speed_mm_s)
            ok = True
        except (RigError, *LOW_LEVEL_ERRORS):
            pass
        self._try_stop()
        return ok

    def _fault(self, exc: BaseException, a_in: np.ndarray) -> tuple[str, RigError, bool]:
        """How a fault ends a curve or a grid: ``(stop reason, error, retracted)``, the arm stopped.

        A safety stop has already retracted and stopped. Any other fault, of the sensor or of
        the arm (an error reply, a missed target, a timeout, a broken link, an OS error),
        ends in a try to back off the surface (along ``-a_in``) and then STOP; when the arm
        cannot move any more, ``retracted`` is False and only the STOP was tried.
        """
        if isinstance(exc, _SafetyEvent):
            self.safety_stops += 1
            return exc.reason, exc.error, exc.retracted
        error = exc.error if isinstance(exc, _SensorFailure) else as_rig_error(exc, "arm")
        return STOP_ERROR, error, self._emergency(a_in)

    def _interrupted(self, kind: str, name: str, a_in: np.ndarray) -> None:
        """Ctrl-C or a bug: back the pin off the surface and stop the arm (a second Ctrl-C
        ignored meanwhile), and close the log record (every contact so far is already in
        it); the caller lets the exception go on."""
        with sigint_ignored():
            retracted = self._emergency(a_in)
            if self.log:
                self.log.write({"type": "end", kind: name, "reason": "interrupted", "error": None,
                                "retracted": retracted})

    def _try_stop(self) -> None:
        try:
            self.robot.stop()
        except (RigError, *LOW_LEVEL_ERRORS):
            pass

    def _read(self) -> ForceReading:
        try:
            return self.sensor.read()
        except (RigError, *LOW_LEVEL_ERRORS) as exc:
            raise _SensorFailure(as_rig_error(exc, "force sensor")) from exc

    def _emergency(self, a_in: np.ndarray) -> bool:
        """Back off against ``a_in`` from where the arm is and STOP, the wrist not turned."""
        return self._retract(-a_in, None)

    def _approach(self, start: np.ndarray, a_in: np.ndarray, nrm: np.ndarray, yaw: float):
        """Guarded move from ``start`` along ``a_in`` until the force crosses the threshold:
        a reading before each step and after the last (:attr:`TrackerConfig.approach_steps`),
        so the pin never moves deeper than a reading has checked."""
        cfg = self.config
        pose = self._move_tip(start, yaw, cfg.speed_mm_s, -a_in)
        n_steps = cfg.approach_steps
        x = start.copy()
        for i in range(n_steps + 1):
            reading = self._read()
            f_in = self._in_plane_force(pose, reading, nrm)
            self._check_safety(reading, f_in, -a_in, yaw)
            if np.linalg.norm(f_in) >= cfg.contact_threshold_n:
                return x, reading, pose
            if i < n_steps:
                x = x + cfg.approach_step_mm * a_in
                pose = self._move_tip(x, yaw, cfg.approach_speed_mm_s, -a_in)
        return x, None, pose

    def _lift_to(self, tip: np.ndarray, yaw: float, outward: np.ndarray) -> None:
        self._move_tip(tip, yaw, self.config.approach_speed_mm_s, outward)

    def _track_half(self, p, nrm, a_in, forward, sigma, x, reading, pose, yaw, half_length,
                    spacing, max_steps, state: _HalfState, name: str):
        """Force-controlled tracking from ``x`` along ``forward``; the hot loop of the tracker.

        Settling (at rest): the normal is the mean force direction so far. Then, advancing,
        it is the force's direction less the friction angle until the contacts span
        ``tangent_start_mm``, and after that comes from the tangent fitted to the last
        ``tangent_window_mm`` of contacts (:class:`TrackerConfig`). Kept lean (no per-step
        rotation matrices, scalar clipping in Python): its cost is the host side of the
        control rate (``benchmarks/bench_tracker.py``).
        """
        cfg = self.config
        axes = self.mount.axes_world(Pose(0.0, 0.0, 0.0, yaw))  # (2, 3), fixed for the curve
        offset = Pose(0.0, 0.0, 0.0, yaw).rotation() @ np.asarray(self.mount.pin_offset_mm, dtype=np.float64)
        compliance = self.mount.compliance_mm_per_n
        i_limit = cfg.max_correction_mm / max(cfg.ki_mm_per_n, 1e-12)
        integ = 0.0
        lost = 0
        outward = -a_in
        t_est = forward
        n_est = outward
        window_sq = cfg.tangent_window_mm ** 2
        start_sq = cfg.tangent_start_mm ** 2
        fitting = False
        rest_sum = np.zeros(3)  # sum of the unit force directions while settling
        slid = False  # the pin has slid since settling
        phi = None  # friction angle: sliding force direction minus the settled normal, rad
        calm = 0
        settled = False
        for k in range(max_steps + cfg.max_settle_steps):
            t_step = time.perf_counter()
            f_world = reading.force_n @ axes
            f_in = f_world - nrm * (f_world @ nrm)
            mag = math.sqrt(f_in @ f_in)
            if reading.saturated or mag > cfg.force_limit_n:
                self._check_safety(reading, f_in, outward, yaw)
            if mag < cfg.lost_threshold_n:
                lost += 1
                if lost >= cfg.lost_steps:
                    return STOP_CONTACT_LOST, k, x
            else:
                lost = 0
            touching = mag >= cfg.contact_threshold_n
            if not settled:
                calm = calm + 1 if abs(cfg.force_n - mag) <= cfg.settle_tolerance_n else 0
                settled = calm >= cfg.settle_steps or k >= cfg.max_settle_steps
            c = pose.position + offset + compliance * f_world
            progress = (c - p) @ forward
            # The second half starts where the first did: skip what the first half covered.
            fresh = sigma == 1 or progress >= 0.5 * spacing
            if settled and fresh and touching:
                state.contacts.append(c)
                state.forces.append(mag)
                if self.log:
                    self.log.write({"type": "contact", "curve": name, "half": sigma,
                                    "i": len(state.contacts) - 1, "point_mm": c.tolist(),
                                    "force_n": reading.force_n.tolist(),
                                    "flange": list(pose.fields())})
                # the length along the track, or (where the surface falls away steeply, so that
                # the track barely advances) the contact's distance from p
                if progress >= half_length or (progress > 0 and np.linalg.norm(c - p) >= MAX_REACH_FACTOR * half_length):
                    return STOP_LENGTH, k, x
            # Tangent fitted to the last tangent_window_mm of contacts once they span
            # tangent_start_mm; before that, from the force (TrackerConfig.tangent_start_mm).
            m = len(state.contacts)
            if not fitting and m >= 2 and settled:
                d0 = state.contacts[0] - state.contacts[-1]
                fitting = d0 @ d0 >= start_sq
            turned = False
            if fitting:
                last = state.contacts[-1]
                i = max(m - cfg.tangent_min_points, 0)
                while i > 0:
                    d = state.contacts[i] - last
                    if d @ d >= window_sq:
                        break
                    i -= 1
                t_new = tangent_from_contacts(np.array(state.contacts[i:]), nrm, t_est)
                if t_new is not None:
                    t_est, turned = t_new, True
            elif touching and (not settled or slid):
                # Start-up: the normal from the force, less the friction angle once sliding
                # (TrackerConfig.tangent_start_mm).
                f_dir = f_in / mag
                if not settled:
                    # at rest the beam holds the friction of the last small slide, which
                    # changes sense as the settling moves press in and back off: average
                    rest_sum = rest_sum + f_dir
                    f_dir = rest_sum / math.sqrt(rest_sum @ rest_sum)
                if slid:
                    if phi is None:  # the jump of the force's direction as sliding began
                        phi = math.atan2(float(nrm @ _cross(n_est, f_dir)), float(n_est @ f_dir))
                    f_dir = f_dir * math.cos(phi) - _cross(nrm, f_dir) * math.sin(phi)
                t_new = _cross(nrm, f_dir)
                if t_new @ t_est < 0:
                    t_new = -t_new
                t_est, turned = t_new / math.sqrt(t_new @ t_new), True
            if turned:  # the normal follows the new tangent, on the outward side
                n_est = _cross(t_est, nrm)
                if n_est @ outward < 0:
                    n_est = -n_est
                outward = n_est
            err = cfg.force_n - float(f_in @ n_est)
            if settled and touching:
                state.errors.append(err)
            integ = min(max(integ + err, -i_limit), i_limit)
            corr = min(max(cfg.kp_mm_per_n * err + cfg.ki_mm_per_n * integ, -cfg.max_correction_mm),
                       cfg.max_correction_mm)
            advance = spacing if settled and touching else 0.0
            slid = slid or advance > 0.0
            x = x + advance * t_est - corr * n_est
            x = x - nrm * ((x - p) @ nrm)  # stay in the sampling plane
            target = x - offset
            pose = self._move(Pose(float(target[0]), float(target[1]), float(target[2]), yaw),
                              cfg.speed_mm_s, outward, yaw)
            reading = self._read()
            self.step_times_s.append(time.perf_counter() - t_step)
        return STOP_MAX_STEPS, max_steps + cfg.max_settle_steps, x


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` for two ``(3,)`` vectors (``np.cross`` costs ~10 us of argument handling)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


class _SensorFailure(Exception):
    def __init__(self, error: RigError) -> None:
        self.error = error


class _SafetyEvent(Exception):
    def __init__(self, reason: str, error: SafetyStop, retracted: bool) -> None:
        self.reason, self.error, self.retracted = reason, error, retracted
