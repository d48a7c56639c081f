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
from dataclasses import dataclass

import numpy as np

from .adept import Pose
from .errors import ProtocolError, RigTimeout
from .framing import JS_RAW_MAX, DecoderStats, FrameError, JoystickFrame, parse_joystick_line
from .transport import Device, LineReader, Transport, open_transport

REQUEST = b"R\r\n"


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

    Parameters
    ----------
    url : str or Transport
        Serial device, e.g. ``/dev/ttyUSB0?baudrate=115200`` or a pseudo-terminal path.
    calibration : JoystickCalibration
    timeout : float
        Time to wait for each frame, s.
    retries : int
        Requests per :meth:`read` before giving up on bad frames.
    """

    def __init__(self, url: str | Transport, calibration: JoystickCalibration | None = None,
                 timeout: float = 0.5, retries: int = 3) -> None:
        self.transport = open_transport(url, timeout=timeout) if isinstance(url, str) else url
        self.calibration = calibration or JoystickCalibration()
        self.timeout = float(timeout)
        self.retries = int(retries)
        self._reader = LineReader(self.transport, max_line=64)
        self.stats = DecoderStats()

    def open(self) -> "JoystickSensor":
        self.transport.open()
        self._reader.discard()
        return self

    def read_frame(self) -> JoystickFrame:
        """Request and return one valid frame, resending after bad ones.

        Raises
        ------
        RigTimeout
            The sensor did not answer within :attr:`timeout` s.
        ProtocolError
            ``retries`` requests in a row gave only corrupt frames.
        ConnectionLost
        """
        last: FrameError | None = None
        for _ in range(max(1, self.retries)):
            self._reader.discard()  # a late frame from an earlier request must not be taken
            self.transport.write(REQUEST)
            deadline = time.monotonic() + self.timeout
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RigTimeout(f"{self.transport.url}: no joystick frame within {self.timeout:.3g} s")
                try:
                    line = self._reader.read_line(left)
                except RigTimeout:
                    raise RigTimeout(f"{self.transport.url}: no joystick frame within "
                                     f"{self.timeout:.3g} s") from None
                if not line.strip():
                    continue
                try:
                    frame = parse_joystick_line(line)
                except FrameError as exc:
                    self.stats.count(exc)
                    last = exc
                    if exc.reason == "no_frame":
                        continue  # garbage line: the frame may still follow
                    break  # corrupt frame: ask again
                self.stats.frames += 1
                self.stats.oversized = self._reader.oversized
                return frame
        raise ProtocolError(f"{self.transport.url}: {self.retries} joystick requests gave only "
                            f"bad frames (last: {last})")

    def read(self) -> ForceReading:
        """One calibrated force reading (see :meth:`read_frame` for the errors)."""
        frame = self.read_frame()
        force = self.calibration.to_force(frame.raw)
        sat = frame.at_rail or float(np.hypot(*force)) > self.calibration.rated_force_n
        return ForceReading(force, frame.raw, frame.seq, bool(sat))

