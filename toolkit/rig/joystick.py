"""The Interlink 2-axis joystick force sensor: serial frames -> calibrated force -> contact.

Wire format (assumed; the thesis does not give one): the sensor's converter board answers
each request ``R\\r\\n`` with one frame ``$JS,<seq>,<raw_x>,<raw_y>*HH\\r\\n`` of 10-bit
counts (:mod:`toolkit.rig.framing`). Calibration maps counts to newtons per axis:
``force = sign * (raw - zero) / counts_per_newton``.

Geometry (Section 2.1): the pin hangs from the joystick on the tool flange. The contact
point is the flange position plus the pin offset (rotated by the flange yaw), plus the beam's
deflection, taken proportional to the force: ``contact = flange + R pin + C * f``, with ``f``
the measured force on the pin (pointing out of the surface) expressed in the base frame
and ``C`` the beam compliance in mm/N (the "minus the beam bending" of the thesis, with the
bending counted into the surface).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .adept import Pose
from .errors import CalibrationRefused, ProtocolError, RigTimeout, device_faults
from .framing import JS_RAW_MAX, DecoderStats, FrameError, JoystickFrame, parse_joystick_line
from .transport import Device, LineReader, Transport, open_transport

REQUEST = b"R\r\n"

TARE_MAX_SPREAD_N = 0.05
"""Largest standard deviation per axis of the readings a tare or calibration accepts, N
(ten times the emulated rig's 0.005 N noise; a pin rubbing on something shows far more)."""

TARE_MAX_OFFSET_N = 1.0
"""Largest zero offset a tare accepts, N: the contact force the tracker holds (more is a
pin resting on the object, not a drift of the converter)."""


@dataclass(frozen=True)
class JoystickCalibration:
    """Per-axis linear calibration of the joystick.

    Attributes
    ----------
    zero : (2,) float
        Raw counts at zero force.
    counts_per_newton : (2,) float
        Gain, counts per N (positive).
    sign : (2,) int
        +1 or -1: the direction of each axis relative to the sensing axes of the mount.
    rated_force_n : float
        Largest force trusted, N; beyond it (or with a count at the converter rail) the
        reading is flagged ``saturated``.
    """

    zero: tuple[float, float] = (512.0, 512.0)
    counts_per_newton: tuple[float, float] = (100.0, 100.0)
    sign: tuple[int, int] = (1, 1)
    rated_force_n: float = 4.5

    def __post_init__(self) -> None:
        if any(g <= 0 for g in self.counts_per_newton):
            raise ValueError(f"counts_per_newton must be positive, got {self.counts_per_newton}")
        if any(s not in (-1, 1) for s in self.sign):
            raise ValueError(f"sign entries must be +1 or -1, got {self.sign}")

    def to_force(self, raw: tuple[int, int] | np.ndarray) -> np.ndarray:
        """Counts ``(2,)`` -> force ``(2,)`` in N along the mount's sensing axes."""
        r = np.asarray(raw, dtype=np.float64)
        return np.asarray(self.sign) * (r - np.asarray(self.zero)) / np.asarray(self.counts_per_newton)

    def to_raw(self, force_n: np.ndarray) -> tuple[int, int]:
        """Force ``(2,)`` N -> counts, rounded and clipped to the converter range (emulators)."""
        r = np.asarray(self.zero) + np.asarray(self.sign) * np.asarray(force_n) * np.asarray(self.counts_per_newton)
        r = np.clip(np.rint(r), 0, JS_RAW_MAX).astype(int)
        return int(r[0]), int(r[1])


@dataclass(frozen=True)
class ForceReading:
    """One calibrated sample.

    Attributes
    ----------
    force_n : (2,) float
        Force on the pin along the mount's two sensing axes, N.
    raw : tuple[int, int]
        Converter counts.
    seq : int
        The sensor's frame counter.
    saturated : bool
        A count at the converter rail, or ``|force|`` above the rated force.
    """

    force_n: np.ndarray
    raw: tuple[int, int]
    seq: int
    saturated: bool

    @property
    def magnitude(self) -> float:
        return float(np.hypot(*self.force_n))


@dataclass(frozen=True)
class SensorMount:
    """Where the pin is and what the joystick measures, in the tool (flange) frame.

    Attributes
    ----------
    pin_offset_mm : (3,) float
        Pin tip at rest relative to the flange, tool frame, mm (default: 60 mm below).
    axes : (2, 3) float
        Unit directions, tool frame, along which the two joystick axes measure force
        (default tool ``x`` and tool ``z``: sideways and upward bending of the beam).
    compliance_mm_per_n : float
        Beam deflection per newton at the pin tip, mm/N, along the measured force.
    """

    pin_offset_mm: tuple[float, float, float] = (0.0, 0.0, -60.0)
    axes: tuple[tuple[float, float, float], tuple[float, float, float]] = ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    compliance_mm_per_n: float = 0.05

    def __post_init__(self) -> None:
        a = np.asarray(self.axes, dtype=np.float64)
        if a.shape != (2, 3):
            raise ValueError(f"axes must have shape (2, 3), got {a.shape}")
        if not np.allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-9) or abs(a[0] @ a[1]) > 1e-9:
            raise ValueError(f"axes must be two orthonormal directions, got {a.tolist()}")
        if self.compliance_mm_per_n < 0:
            raise ValueError(f"compliance_mm_per_n must be >= 0, got {self.compliance_mm_per_n}")

    def axes_world(self, pose: Pose) -> np.ndarray:
        """``(2, 3)`` sensing axes in the base frame at ``pose``."""
        return np.asarray(self.axes) @ pose.rotation().T

    def tip_at_rest(self, pose: Pose) -> np.ndarray:
        """``(3,)`` undeflected pin tip in the base frame, mm."""
        return pose.position + pose.rotation() @ np.asarray(self.pin_offset_mm)

    def flange_for_tip(self, tip: np.ndarray, yaw_deg: float) -> Pose:
        """The flange pose that puts the undeflected tip at ``tip`` ``(3,)`` with ``yaw_deg``."""
        rot = Pose(0.0, 0.0, 0.0, yaw_deg).rotation()
        return Pose.from_position(np.asarray(tip) - rot @ np.asarray(self.pin_offset_mm), yaw_deg)

    def force_world(self, pose: Pose, force_n: np.ndarray) -> np.ndarray:
        """Measured force ``(2,)`` N -> ``(3,)`` N in the base frame."""
        return np.asarray(force_n) @ self.axes_world(pose)

    def contact_point(self, pose: Pose, force_n: np.ndarray) -> np.ndarray:
        """``(3,)`` contact point, mm: tip at rest plus the beam deflection ``C * f``."""
        return self.tip_at_rest(pose) + self.compliance_mm_per_n * self.force_world(pose, force_n)


class JoystickSensor(Device):
    """Polling driver of the joystick on a serial port. Does not open the port until asked.

    One reading may take several polls: a poll whose frame does not come within
    ``poll_timeout`` is retried until the reading's budget ``timeout`` is spent, so one lost
    request or frame does not end a curve. A frame that answers an earlier poll (it comes
    late, after its poll timed out: a force measured up to ``timeout`` s ago) is never taken
    for the current force: frames are matched to polls by the converter's frame counter,
    which counts one per frame sent. Should the counter lag (the converter lost a request,
    so its answer to the next one looks late), a poll that saw only late-looking frames
    re-bases the count; the cost is one more poll, never an old frame.

    Parameters
    ----------
    url : str or Transport
        Serial device, e.g. ``/dev/ttyUSB0?baudrate=115200`` or a pseudo-terminal path.
    calibration : JoystickCalibration
        Replace it with :meth:`tare` (zero offsets) and :meth:`calibrate_axis` (gain per
        axis), or assign a new :class:`JoystickCalibration` to :attr:`calibration`.
    timeout : float
        Budget of one reading, s: every poll within it, retries included.
    retries : int
        Corrupt frames per reading before giving up (each one is asked for again).
    poll_timeout : float, optional
        Wait for each poll's frame, s (default ``min(0.1, timeout)``).
    """

    def __init__(self, url: str | Transport, calibration: JoystickCalibration | None = None,
                 timeout: float = 0.5, retries: int = 3, poll_timeout: float | None = None) -> None:
        self.transport = open_transport(url, timeout=timeout) if isinstance(url, str) else url
        self.calibration = calibration or JoystickCalibration()
        self.timeout = float(timeout)
        self.poll_timeout = min(0.1, self.timeout) if poll_timeout is None else float(poll_timeout)
        if not 0 < self.poll_timeout <= self.timeout:
            raise ValueError(f"need 0 < poll_timeout <= timeout, got {self.poll_timeout}, {self.timeout}")
        self.retries = int(retries)
        self._reader = LineReader(self.transport, max_line=64)
        self.stats = DecoderStats()
        self.lost_polls = 0
        """Polls that timed out (and were retried while the budget lasted)."""
        self.stale_frames = 0
        """Frames discarded because they answered an earlier poll."""
        self._base_seq: int | None = None  # counter of the last frame matched to a poll
        self._polls_since = 0  # polls sent since that frame

    def open(self) -> "JoystickSensor":
        with device_faults(f"{self.transport.url}: joystick open"):
            self.transport.open()
            self._reader.discard()
        self._base_seq, self._polls_since = None, 0
        return self

    def read_frame(self) -> JoystickFrame:
        """Poll until one valid, current frame arrives (retrying lost polls and bad frames).

        Raises
        ------
        RigTimeout
            No current frame within :attr:`timeout` s.
        ProtocolError
            ``retries`` corrupt frames in one reading.
        ConnectionLost
            The port failed (unplugged, I/O error), whatever the OS raised.
        """
        with device_faults(f"{self.transport.url}: joystick read"):
            return self._poll_until_fresh()

    def _poll_until_fresh(self) -> JoystickFrame:
        deadline = time.monotonic() + self.timeout
        bad, last, polls = 0, None, 0
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RigTimeout(f"{self.transport.url}: no current joystick frame within {self.timeout:.3g} s "
                                 f"({polls} polls of {self.poll_timeout:.3g} s, {self.stale_frames} late "
                                 "frames discarded so far)")
            self._reader.discard()  # partial lines and frames already known to be late
            self.transport.write(REQUEST)
            polls += 1
            self._polls_since += 1
            frame, corrupt, late_seq = self._await(time.monotonic() + min(self.poll_timeout, left))
            if frame is not None:
                return frame
            if corrupt is not None:
                bad, last = bad + 1, corrupt
                if bad >= max(1, self.retries):
                    raise ProtocolError(f"{self.transport.url}: {bad} joystick requests gave only "
                                        f"bad frames (last: {last})")
                continue
            self.lost_polls += 1
            if late_seq is not None:  # only late-looking frames: the counter lags, re-base
                self._base_seq, self._polls_since = late_seq, 0

    def _await(self, until: float) -> tuple[JoystickFrame | None, FrameError | None, int | None]:
        """Frames until ``until`` (monotonic s): ``(current frame, corrupt frame, last late seq)``."""
        late = None
        while True:
            left = until - time.monotonic()
            if left <= 0:
                return None, None, late
            try:
                line = self._reader.read_line(left)
            except RigTimeout:
                return None, None, late
            if not line.strip():
                continue
            try:
                frame = parse_joystick_line(line)
            except FrameError as exc:
                self.stats.count(exc)
                if exc.reason == "no_frame":
                    continue  # garbage line: the frame may still follow
                return None, exc, late  # corrupt frame: ask again
            if self._base_seq is not None:
                behind = (self._base_seq + self._polls_since - frame.seq) % 65536
                if 0 < behind < 32768:  # the answer to an earlier poll
                    self.stale_frames += 1
                    late = frame.seq
                    continue
            self._base_seq, self._polls_since = frame.seq, 0
            self.stats.frames += 1
            self.stats.oversized = self._reader.oversized
            return frame, None, late

    def read(self) -> ForceReading:
        """One calibrated force reading (see :meth:`read_frame` for the errors)."""
        frame = self.read_frame()
        force = self.calibration.to_force(frame.raw)
        sat = frame.at_rail or float(np.hypot(*force)) > self.calibration.rated_force_n
        return ForceReading(force, frame.raw, frame.seq, bool(sat))

    # -- calibration ----------------------------------------------------------------------
    def _sample(self, samples: int, what: str, max_spread_n: float) -> tuple[np.ndarray, np.ndarray]:
        """Mean counts ``(2,)`` and mean force ``(2,)`` N of ``samples`` frames, refused when
        an axis is at the rail or its standard deviation exceeds ``max_spread_n``."""
        if not (isinstance(samples, int) and samples >= 2):
            raise ValueError(f"{what}: samples must be an integer >= 2, got {samples!r}")
        frames = [self.read_frame() for _ in range(samples)]
        if any(f.at_rail for f in frames):
            raise CalibrationRefused(f"{what}: the converter is at its rail; unload the pin")
        raw = np.array([f.raw for f in frames], dtype=np.float64)
        force = self.calibration.to_force(raw)
        spread = force.std(axis=0, ddof=1)
        if float(spread.max()) > max_spread_n:
            raise CalibrationRefused(
                f"{what}: readings spread {spread.round(4).tolist()} N (standard deviation per axis) over "
                f"{samples} samples, more than {max_spread_n} N: the pin is touching something moving, "
                "or the sensor is noisy")
        return raw.mean(axis=0), force.mean(axis=0)

    def tare(self, samples: int = 20, max_spread_n: float = TARE_MAX_SPREAD_N,
             max_offset_n: float = TARE_MAX_OFFSET_N) -> tuple[float, float]:
        """Zero the sensor: the mean of ``samples`` unloaded readings becomes the zero.

        Run it with the pin free (off the object, the arm at rest).

        Parameters
        ----------
        samples : int
            Frames averaged, at least 2.
        max_spread_n : float
            Largest standard deviation per axis accepted, N.
        max_offset_n : float
            Largest zero offset accepted, N: beyond it the pin is taken to be in contact.

        Returns
        -------
        (float, float)
            The zero offsets found, N along the two sensing axes (what the old calibration
            read with the pin free); :attr:`calibration` now has them removed.

        Raises
        ------
        CalibrationRefused
            The spread or the offset is beyond its bound, or an axis is at the rail; the
            calibration is left as it was.
        RigError
            The sensor failed while sampling.
        """
        raw, offset = self._sample(samples, "joystick tare", max_spread_n)
        if float(np.hypot(*offset)) > max_offset_n:
            raise CalibrationRefused(f"joystick tare: offset {offset.round(4).tolist()} N is more than "
                                     f"{max_offset_n} N: the pin seems to be in contact; lift it and tare again")
        self.calibration = replace(self.calibration, zero=(float(raw[0]), float(raw[1])))
        return float(offset[0]), float(offset[1])

    def calibrate_axis(self, axis: int, force_n: float, samples: int = 20,
                       max_spread_n: float = TARE_MAX_SPREAD_N) -> float:
        """Set one axis's gain from a known load: ``force_n`` N along sensing axis ``axis``.

        Tare first (the gain is measured from the zero). Hang a known weight on the pin, or
        press it on a reference load cell, along that axis.

        Parameters
        ----------
        axis : int
            0 or 1, the mount's sensing axis.
        force_n : float
            The applied force along that axis, N (its sign as the axis counts).
        samples : int
        max_spread_n : float
            As for :meth:`tare`, N.

        Returns
        -------
        float
            The new gain, counts per N (stored in :attr:`calibration`).
        """
        if axis not in (0, 1):
            raise ValueError(f"joystick calibration: axis must be 0 or 1, got {axis!r}")
        if not (np.isfinite(force_n) and abs(force_n) > 0):
            raise ValueError(f"joystick calibration: force_n must be a non-zero finite force in N, got {force_n!r}")
        raw, _ = self._sample(samples, f"joystick calibration of axis {axis}", max_spread_n)
        cal = self.calibration
        gain = cal.sign[axis] * (raw[axis] - cal.zero[axis]) / float(force_n)
        if not gain > 0:
            raise CalibrationRefused(f"joystick calibration of axis {axis}: {raw[axis]:.1f} counts against the "
                                     f"zero {cal.zero[axis]:.1f} under {force_n} N gives a gain of {gain:.3g} "
                                     "counts/N; check the load's direction and the axis sign")
        gains = list(cal.counts_per_newton)
        gains[axis] = float(gain)
        self.calibration = replace(cal, counts_per_newton=(gains[0], gains[1]))
        return float(gain)
