"""How long the rig takes: the robot-time model shared by the emulators and the planner.

A touch sensing plan is paid for in robot seconds, not CPU time. :class:`ArmTiming` gives
the duration of one straight-line ``MOVE`` of the Adept Cobra (a trapezoidal speed profile
plus the controller's per-command overhead) and of one joystick reading on its serial
line. The emulators advance a modelled clock by these durations (and, in real-time mode,
sleep them), and the planner adds them up over a plan's moves.

Defaults are for an Adept Cobra 600 class SCARA driven one ``MOVE`` at a time over TCP/IP
(``docs/adept-protocol.md``) and a joystick converter on a 115200 baud serial line; their
sources and what is assumed are in ``docs/rig.md`` ("Robot time"). Set them for the cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    from .tracker import TrackerConfig

#: Bytes of one joystick exchange: the request ``R\r\n`` and a frame ``$JS,<seq>,<x>,<y>*HH\r\n``
#: at its longest (5-digit sequence, 4-digit counts).
JOYSTICK_EXCHANGE_BYTES = 3 + 25
#: Bits on the wire per byte: 8N1 framing.
BITS_PER_BYTE = 10


@dataclass(frozen=True)
class ArmTiming:
    """Motion and link timing of the arm and the force sensor.

    Attributes
    ----------
    accel_mm_s2 : float
        Cartesian acceleration and deceleration of a move, mm/s^2 (the V+ ``ACCEL`` setting
        for fine motion; far below the arm's maximum).
    move_overhead_s : float
        Fixed cost of one ``MOVE`` besides the motion itself, s: the command's round trip
        on the link, the trajectory generator picking it up at its next cycle and the
        ``BREAK`` that waits for the motion to finish and settle.
    max_speed_mm_s : float
        Cap on any commanded Cartesian speed, mm/s (the host workspace limit).
    baudrate : int
        Joystick serial line rate, bit/s.
    sensor_latency_s : float
        Converter board time from request to first byte of its frame, s.
    """

    accel_mm_s2: float = 1000.0
    move_overhead_s: float = 0.032
    max_speed_mm_s: float = 250.0
    baudrate: int = 115200
    sensor_latency_s: float = 0.001

    def __post_init__(self) -> None:
        for name in ("accel_mm_s2", "max_speed_mm_s", "baudrate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"ArmTiming.{name} must be a positive number, got {v!r}")
        for name in ("move_overhead_s", "sensor_latency_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"ArmTiming.{name} must be a number >= 0, got {v!r}")

    def motion_s(self, distance_mm: float, speed_mm_s: float) -> float:
        """Duration of the motion alone over ``distance_mm`` at commanded ``speed_mm_s``, s.

        Trapezoidal profile: accelerate at :attr:`accel_mm_s2` to the speed (capped at
        :attr:`max_speed_mm_s`), cruise, decelerate; a move too short to reach the speed is
        a triangle, ``2 sqrt(d / a)``.
        """
        d = abs(float(distance_mm))
        if not speed_mm_s > 0:
            raise ValueError(f"speed_mm_s must be > 0, got {speed_mm_s!r}")
        v, a = min(float(speed_mm_s), self.max_speed_mm_s), self.accel_mm_s2
        if d * a >= v * v:
            return d / v + v / a
        return 2.0 * math.sqrt(d / a)

    def move_s(self, distance_mm: float, speed_mm_s: float) -> float:
        """Duration of one ``MOVE`` command, from sending it to its reply, s."""
        return self.move_overhead_s + self.motion_s(distance_mm, speed_mm_s)

    @property
    def read_s(self) -> float:
        """Duration of one joystick reading (request, latency, frame on the wire), s."""
        return self.sensor_latency_s + JOYSTICK_EXCHANGE_BYTES * BITS_PER_BYTE / self.baudrate


@dataclass(frozen=True)
class RobotTime:
    """Robot seconds of a sensing plan by phase, s.

    Attributes
    ----------
    transit_s : float
        Moves to each approach start, and back over ``p`` between halves / curves / probes, s.
    approach_s : float
        Guarded approaches from the standoff, step by step (moves and readings), s.
    settle_s : float
        Holding still under force control until the force settles (moves and readings), s.
    track_s : float
        Tracking steps along the curves (moves and readings), s.
    retract_s : float
        Lifting off after each half curve / probe, s.
    moves : int
        ``MOVE`` commands in all.
    readings : int
        Joystick readings in all.
    """

    transit_s: float
    approach_s: float
    settle_s: float
    track_s: float
    retract_s: float
    moves: int
    readings: int

    @property
    def total_s(self) -> float:
        """All phases, s."""
        return sum(getattr(self, f"{phase}_s") for phase in PHASES)

    def as_dict(self) -> dict[str, float]:
        """JSON-ready: every phase, ``total_s``, ``moves`` and ``readings``."""
        return {**{f"{phase}_s": getattr(self, f"{phase}_s") for phase in PHASES}, "total_s": self.total_s,
                "moves": self.moves, "readings": self.readings}


PHASES = ("transit", "approach", "settle", "track", "retract")
"""The phases of :class:`RobotTime`, in plan order (its fields are ``<phase>_s``)."""


class _Ledger:
    """Adds up the moves and readings of a predicted plan, by phase."""

    def __init__(self, timing: ArmTiming) -> None:
        self.timing = timing
        self.seconds = dict.fromkeys(PHASES, 0.0)
        self.moves = 0
        self.readings = 0

    def move(self, phase: str, distance_mm: float, speed_mm_s: float, count: int = 1) -> None:
        self.seconds[phase] += count * self.timing.move_s(distance_mm, speed_mm_s)
        self.moves += count

    def read(self, phase: str, count: int = 1) -> None:
        self.seconds[phase] += count * self.timing.read_s
        self.readings += count

    def result(self) -> RobotTime:
        return RobotTime(*(self.seconds[phase] for phase in PHASES), self.moves, self.readings)


@dataclass(frozen=True)
class _Contact:
    """The quasi-static contact the tracker works against: pin force ``k_eff * depth``.

    ``depth`` is how far the undeflected pin tip is inside the surface, mm; the beam
    (compliance ``C``) and the object (stiffness ``k``) act in series:
    ``k_eff = 1 / (1 / k + C)``, N/mm.
    """

    stiffness_n_per_mm: float
    compliance_mm_per_n: float

    @property
    def k_eff(self) -> float:
        return 1.0 / (1.0 / self.stiffness_n_per_mm + self.compliance_mm_per_n)


def _approach_steps(cfg: "TrackerConfig", contact: _Contact, gap_mm: float, what: str) -> tuple[int, float]:
    """Steps of a guarded approach starting ``gap_mm`` above the surface, and the force at contact.

    The tracker reads before every step and stops at the first reading at or above
    ``contact_threshold_n`` (``ContourTracker._approach``).
    """
    need = gap_mm + cfg.contact_threshold_n / contact.k_eff
    steps = max(math.ceil(need / cfg.approach_step_mm - 1e-9), 0)
    if steps > cfg.approach_steps:
        raise ValueError(f"{what}: the surface is {gap_mm:.3f} mm below the approach start, beyond "
                         f"max_approach_mm = {cfg.max_approach_mm} (no contact)")
    return steps, contact.k_eff * max(steps * cfg.approach_step_mm - gap_mm, 0.0)


def _settle_corrections(cfg: "TrackerConfig", contact: _Contact, force0_n: float) -> list[float]:
    """Normal corrections (mm) of the settling steps after an approach ending at ``force0_n``.

    The PI loop of ``ContourTracker._track_half`` in one dimension: each step reads the
    force, counts it calm when within ``settle_tolerance_n`` of ``force_n``, and, until
    ``settle_steps`` calm readings in a row (or ``max_settle_steps``), moves the pin by
    ``kp e + ki sum(e)`` (clipped) into the surface without advancing.
    """
    f, integ, calm, out = force0_n, 0.0, 0, []
    i_limit = cfg.max_correction_mm / max(cfg.ki_mm_per_n, 1e-12)
    for k in range(cfg.max_settle_steps + 1):
        calm = calm + 1 if abs(cfg.force_n - f) <= cfg.settle_tolerance_n else 0
        if calm >= cfg.settle_steps or k >= cfg.max_settle_steps:
            break
        err = cfg.force_n - f
        integ = min(max(integ + err, -i_limit), i_limit)
        corr = min(max(cfg.kp_mm_per_n * err + cfg.ki_mm_per_n * integ, -cfg.max_correction_mm),
                   cfg.max_correction_mm)
        out.append(abs(corr))
        f = max(f + contact.k_eff * corr, 0.0)
    return out


def _per_item(sag_mm: float | Sequence[float], n: int, what: str) -> list[float]:
    """``sag_mm`` as ``n`` finite values (one value applies to all)."""
    vals = np.atleast_1d(np.asarray(sag_mm, dtype=np.float64))
    if vals.ndim != 1 or len(vals) not in (1, n):
        raise ValueError(f"sag_mm must be one value or one per {what} ({n}), got shape {vals.shape}")
    if not np.all(np.isfinite(vals)):
        raise ValueError(f"sag_mm must be finite, got {vals.tolist()}")
    return (np.broadcast_to(vals, (n,))).tolist()


def _check_common(stiffness_n_per_mm: float, compliance_mm_per_n: float | None) -> _Contact:
    from .joystick import SensorMount

    if not (math.isfinite(stiffness_n_per_mm) and stiffness_n_per_mm > 0):
        raise ValueError(f"stiffness_n_per_mm must be > 0, got {stiffness_n_per_mm!r}")
    c = SensorMount().compliance_mm_per_n if compliance_mm_per_n is None else float(compliance_mm_per_n)
    if not (math.isfinite(c) and c >= 0):
        raise ValueError(f"compliance_mm_per_n must be >= 0, got {compliance_mm_per_n!r}")
    return _Contact(float(stiffness_n_per_mm), c)


def tracking_time(config: "TrackerConfig", n_curves: int, half_length_mm: float, spacing_mm: float, *,
                  stiffness_n_per_mm: float = 50.0, sag_mm: float | Sequence[float] = 0.0,
                  timing: ArmTiming | None = None, compliance_mm_per_n: float | None = None,
                  from_mm: float = 0.0) -> RobotTime:
    """Predicted robot time of tracking ``n_curves`` curves through ``p`` with
    ``ContourTracker.track_curve`` (two halves each) at ``config.speed_mm_s``.

    Follows the tracker's move sequence per half curve: the transit to the approach start
    (``standoff_mm`` outside ``p``), the guarded approach (steps of ``approach_step_mm`` at
    ``approach_speed_mm_s``, a reading before each), the settling steps (the PI loop on the
    series stiffness of object and beam, :func:`_settle_corrections`), the tracking steps of
    ``spacing_mm`` at ``speed_mm_s`` until ``half_length_mm`` of progress, the lift above every
    contact at approach speed and the move back over ``p``. Every ``MOVE`` costs
    ``timing.move_s(distance, speed)`` and every reading ``timing.read_s``.

    Assumes what the tracker meets on a smooth patch: the approach along the surface normal
    at ``p``, a quasi-static contact, each section a circular arc falling ``sag_mm`` below
    ``p`` at ``+-half_length_mm`` (negative: rising), the same approach for all curves; yaw
    changes between curves are not timed (the emulator times Cartesian distance only).

    Parameters
    ----------
    config : TrackerConfig
    n_curves : int
        Curves tracked, one after the other.
    half_length_mm, spacing_mm : float
        As in ``ContourTracker.track_curve``, mm.
    stiffness_n_per_mm : float
        Object contact stiffness, N/mm.
    sag_mm : float or (n_curves,) float
        How far the surface falls below ``p`` (along the approach) at the ends of the curves
        (one value, or one per curve), mm; lengthens the lifts (and, when negative, the
        transits and approaches).
    timing : ArmTiming, optional
        Arm and link timing (default :class:`ArmTiming`).
    compliance_mm_per_n : float, optional
        Beam compliance (default ``SensorMount().compliance_mm_per_n``), mm/N.
    from_mm : float
        Distance of the arm from the first approach start when the plan begins, mm.

    Returns
    -------
    RobotTime
    """
    cfg, timing = config, timing or ArmTiming()
    if not (isinstance(n_curves, int) and n_curves >= 1):
        raise ValueError(f"n_curves must be an int >= 1, got {n_curves!r}")
    if not (half_length_mm > 0 and spacing_mm > 0):
        raise ValueError(f"half_length_mm and spacing_mm must be > 0, got {half_length_mm}, {spacing_mm}")
    contact = _check_common(stiffness_n_per_mm, compliance_mm_per_n)
    sags = _per_item(sag_mm, n_curves, "curve")
    steps_a, force0 = _approach_steps(cfg, contact, cfg.standoff_mm, "approach at p")
    settle = _settle_corrections(cfg, contact, force0)
    rest_depth = cfg.force_n / contact.k_eff      # undeflected tip inside the surface, mm
    contact_depth = cfg.force_n / contact.stiffness_n_per_mm   # contact point inside, mm
    led = _Ledger(timing)
    position = float(from_mm)  # distance of the arm from the next approach start
    for sag in sags:
        arc, chord = _arc(half_length_mm, sag, spacing_mm)
        lift = max(-sag - contact_depth, 0.0) + cfg.standoff_mm  # above every contact
        for _half in (1, -1):
            led.move("transit", position, cfg.speed_mm_s)
            led.read("approach", steps_a + 1)
            led.move("approach", cfg.approach_step_mm, cfg.approach_speed_mm_s, steps_a)
            for corr in settle:
                led.move("settle", corr, cfg.speed_mm_s)
            led.read("settle", len(settle))
            led.move("track", spacing_mm, cfg.speed_mm_s, arc)
            led.read("track", arc)
            led.move("retract", lift + sag + rest_depth, cfg.approach_speed_mm_s)
            led.move("transit", chord, cfg.speed_mm_s)
            position = lift - cfg.standoff_mm
    return led.result()


def _arc(half_length_mm: float, sag_mm: float, spacing_mm: float) -> tuple[int, float]:
    """Tracking steps of ``spacing_mm`` along a circular arc until ``half_length_mm`` of
    progress (falling ``sag_mm`` there), and the progress then reached, mm."""
    h, s = half_length_mm, abs(sag_mm)
    if s < 1e-9:
        steps = math.ceil(h / spacing_mm - 1e-9)
        return steps, steps * spacing_mm
    radius = (h * h + s * s) / (2.0 * s)
    if h >= radius:
        raise ValueError(f"sag_mm = {sag_mm} at half_length_mm = {h} is more than a quarter circle")
    steps = math.ceil(radius * math.asin(h / radius) / spacing_mm - 1e-9)
    return steps, radius * math.sin(min(steps * spacing_mm / radius, 0.5 * math.pi))


def probing_time(config: "TrackerConfig", offsets_mm: np.ndarray, *, stiffness_n_per_mm: float = 50.0,
                 sag_mm: float | Sequence[float] = 0.0, timing: ArmTiming | None = None,
                 compliance_mm_per_n: float | None = None, from_mm: float | None = None) -> RobotTime:
    """Predicted robot time of probing points at tangent-plane offsets ``offsets_mm`` around
    ``p``, one up-and-down guarded probe each (``ContourTracker.probe``), in the given order.

    Per probe: the transit at the lift height to above the point, the guarded approach down
    from there (``standoff_mm`` plus the highest contact so far above the tangent plane, plus
    the probe's ``sag_mm``), the contact read at the threshold force, and the lift back to
    ``standoff_mm`` above every contact so far. Assumptions as in :func:`tracking_time`.

    Parameters
    ----------
    config : TrackerConfig
    offsets_mm : (n, 2) float
        Probe offsets in the tangent plane at ``p``, mm.
    stiffness_n_per_mm : float
        Object contact stiffness, N/mm.
    sag_mm : float or (n,) float
        How far the surface at each probe lies below the tangent plane at ``p``, mm.
    timing : ArmTiming, optional
    compliance_mm_per_n : float, optional
        Beam compliance (default ``SensorMount().compliance_mm_per_n``), mm/N.
    from_mm : float, optional
        Where the arm is when the plan begins: its distance from the first probe's approach
        start, mm (default: ``standoff_mm`` above ``p``).

    Returns
    -------
    RobotTime
    """
    cfg, timing = config, timing or ArmTiming()
    from .tracker import as_offsets

    off = as_offsets(offsets_mm, "probing_time")
    contact = _check_common(stiffness_n_per_mm, compliance_mm_per_n)
    sags = _per_item(sag_mm, len(off), "probe")
    led = _Ledger(timing)
    top = 0.0  # highest contact so far above the tangent plane, mm
    here = np.array([0.0, 0.0, cfg.standoff_mm])  # (u, v, height) of the arm
    for i, (uv, sag) in enumerate(zip(off, sags)):
        lift = cfg.standoff_mm + top
        start = np.array([uv[0], uv[1], lift])
        dist = float(np.linalg.norm(start - here)) if from_mm is None or i else float(from_mm)
        led.move("transit", dist, cfg.speed_mm_s)
        steps, force = _approach_steps(cfg, contact, lift + sag, f"probe {i} at {uv.tolist()} mm")
        led.read("approach", steps + 1)
        led.move("approach", cfg.approach_step_mm, cfg.approach_speed_mm_s, steps)
        top = max(top, -sag - force / contact.stiffness_n_per_mm)
        new_lift = cfg.standoff_mm + top
        led.move("retract", new_lift - (lift - steps * cfg.approach_step_mm), cfg.approach_speed_mm_s)
        here = np.array([uv[0], uv[1], new_lift])
    return led.result()
