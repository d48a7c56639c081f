"""Barrett Hand BH8 (BH8-262 and earlier) in supervisory mode over a serial port.

What the public Barrett documentation says (BH8-262 "Supervisory" wiki page, and the
BH8-280 compatibility list): the hand prints its banner and then a prompt ``"=> "`` when
ready; a command is one line ended by a carriage return (``0x0d``); the hand executes it,
prints any error result, then a new prompt. Motor commands take a motor prefix; movement
commands are ``HI`` (initialise), ``HOME``, ``C`` (close), ``O`` (open), ``M [pos]``,
``IC [step]``, ``IO [step]``, ``T`` (terminate: release torque), ``TC``/``TO``, ``LOOP``;
motor properties are read and written with ``FGET <prop>`` / ``FSET <prop> <value>``
(``P`` is the position in encoder counts, ``DP`` the default position, ``DS`` the default
step, ``MCV``/``MOV`` the close/open velocities).

Assumed here (not confirmed by the public text; check against the hand's manual before use):

* motor prefixes ``1``, ``2``, ``3`` (fingers), ``S`` (spread), ``G`` (fingers 1-3), none
  meaning all four motors;
* ``FGET`` answers with one integer per addressed motor, space-separated, in prefix order;
* errors arrive as a text line before the prompt starting with ``ERR`` (parsed as
  ``ERR <code> <text>``; any other non-numeric line where numbers are expected is a
  :class:`ProtocolError`);
* the hand may echo the command line; an echoed first line equal to the command is dropped;
* encoder ranges: fingers 0..17800 counts over about 140 degrees of the inner link, spread
  0..3150 counts over 180 degrees (BH8-262 figures as remembered; set yours in the
  constructor).
"""

from __future__ import annotations

import time

import numpy as np

from ..geometry import as_unit3, as_vector3, rotation_about
from .errors import CommandRejected, ProtocolError, RigTimeout, device_faults
from .framing import split_bh8_responses
from .joystick import SensorMount
from .transport import Device, Transport, open_transport

FINGERS = ("1", "2", "3")
SPREAD = "S"


class BarrettHand(Device):
    """Supervisory-mode driver. Nothing is opened before :meth:`open`.

    Parameters
    ----------
    url : str or Transport
        Serial device, e.g. ``/dev/ttyUSB1?baudrate=9600`` (the BH8 default rate).
    finger_max_counts, spread_max_counts : int
        Encoder range of a finger / the spread.
    finger_range_deg, spread_range_deg : float
        Joint angle covered by those ranges, degrees.
    timeout : float
        Prompt timeout for quick commands, s.
    motion_timeout : float
        Prompt timeout for motion commands (``HI`` can take several seconds), s.
    """

    def __init__(self, url: str | Transport, finger_max_counts: int = 17800,
                 spread_max_counts: int = 3150, finger_range_deg: float = 140.0,
                 spread_range_deg: float = 180.0, timeout: float = 1.0,
                 motion_timeout: float = 15.0) -> None:
        self.transport = open_transport(url, timeout=timeout) if isinstance(url, str) else url
        self.finger_max_counts = int(finger_max_counts)
        self.spread_max_counts = int(spread_max_counts)
        self.finger_range_deg = float(finger_range_deg)
        self.spread_range_deg = float(spread_range_deg)
        self.timeout = float(timeout)
        self.motion_timeout = float(motion_timeout)
        self._rest = b""
        self._owed = 0  # prompts still due to commands that timed out
        self.late_answers = 0
        """Late prompts of timed-out commands, skipped."""
        self.initialized = False

    # -- connection -------------------------------------------------------------------
    def open(self) -> "BarrettHand":
        """Open the port and synchronise on a prompt (an empty command line)."""
        with device_faults(f"{self.transport.url}: BH8 open"):
            self.transport.open()
        try:
            with device_faults(f"{self.transport.url}: BH8 open"):
                self.transport.discard_input()
            self._rest, self._owed = b"", 0
            self._exchange("", self.timeout, last=True)  # a banner may come before the prompt
        except BaseException:
            self.transport.close()
            raise
        return self

    # -- raw command ------------------------------------------------------------------
    def command(self, text: str, timeout: float | None = None) -> str:
        """Send one command line, wait for its prompt, return the hand's text (maybe empty).

        Every command is answered by exactly one prompt, in order. A command that timed out
        still owes its prompt: the next commands skip that many prompts before taking theirs,
        so a late answer is never handed to a later command (:attr:`late_answers` counts them).

        Raises
        ------
        CommandRejected
            The hand answered with an ``ERR`` line.
        RigTimeout
            No prompt within the timeout (the answer, should it come, is skipped later).
        ConnectionLost
            The port failed (unplugged, I/O error), whatever the OS raised.
        """
        if "\r" in text or "\n" in text:
            raise ValueError(f"a BH8 command is a single line, got {text!r}")
        return self._exchange(text, self.timeout if timeout is None else timeout)

    def _exchange(self, text: str, limit: float, last: bool = False) -> str:
        """Write ``text`` and return the body of its own prompt (the last one seen, with ``last``)."""
        with device_faults(f"{self.transport.url}: BH8 command {text!r}"):
            self.transport.write(text.encode("ascii") + b"\r")
            deadline = time.monotonic() + limit
            while True:
                texts, self._rest = split_bh8_responses(self._rest)
                skip = min(self._owed, len(texts))
                self._owed -= skip
                self.late_answers += skip
                texts = texts[skip:]
                if texts:
                    return self._parse(texts[-1] if last else texts[0], text)
                left = deadline - time.monotonic()
                if left <= 0:
                    self._owed += 1  # its prompt may still come: the next command skips it
                    raise RigTimeout(f"{self.transport.url}: no '=> ' prompt after {text!r} within {limit:.3g} s")
                self._rest += self.transport.read_some(left)

    @staticmethod
    def _parse(body: str, text: str) -> str:
        """The hand's text before one prompt: echo dropped, an ``ERR`` line raised."""
        lines = [ln.strip() for ln in body.split("\n") if ln.strip()]
        if lines and lines[0].upper() == text.strip().upper() and text.strip():
            lines = lines[1:]  # echo
        for ln in lines:
            if ln.upper().startswith("ERR"):
                parts = ln.split(maxsplit=2)
                code = int(parts[1]) if len(parts) > 1 and parts[1].lstrip("-").isdigit() else -1
                raise CommandRejected(code, parts[2] if len(parts) > 2 else ln, command=text)
        return "\n".join(lines)

    # -- hand operations --------------------------------------------------------------
    def initialize(self) -> None:
        """``HI``: find the encoder zero of every motor (the hand moves)."""
        self.command("HI", timeout=self.motion_timeout)
        self.initialized = True

    def move(self, motor: str, counts: int) -> None:
        """``<motor>M <counts>``: move one motor to an absolute encoder position."""
        top = self._top(motor)
        if not 0 <= int(counts) <= top:
            raise ValueError(f"motor {motor}: position {counts} outside 0..{top} counts")
        self.command(f"{motor}M {int(counts)}", timeout=self.motion_timeout)

    def position(self, motor: str) -> int:
        """``<motor>FGET P``: encoder position of one motor, counts."""
        self._top(motor)
        text = self.command(f"{motor}FGET P")
        try:
            values = [int(v) for v in text.split()]
        except ValueError:
            raise ProtocolError(f"FGET P for motor {motor}: expected an integer, got {text!r}") from None
        if len(values) != 1:
            raise ProtocolError(f"FGET P for motor {motor}: expected one value, got {text!r}")
        return values[0]

    def positions(self) -> dict[str, int]:
        """Encoder positions of all four motors (``FGET P`` without prefix)."""
        text = self.command("FGET P")
        try:
            values = [int(v) for v in text.split()]
        except ValueError:
            raise ProtocolError(f"FGET P: expected integers, got {text!r}") from None
        if len(values) != 4:
            raise ProtocolError(f"FGET P: expected 4 values (1 2 3 S), got {text!r}")
        return dict(zip(FINGERS + (SPREAD,), values))

    def set_angle(self, motor: str, angle_deg: float) -> int:
        """Move a motor to a joint angle (degrees, linear in counts); returns the counts sent."""
        counts = round(angle_deg / self._range(motor) * self._top(motor))
        self.move(motor, counts)
        return counts

    def angle(self, motor: str) -> float:
        """Current joint angle of a motor, degrees (linear in counts)."""
        return self.position(motor) * self._range(motor) / self._top(motor)

    def open_fingers(self) -> None:
        """``GO``: open the three fingers."""
        self.command("GO", timeout=self.motion_timeout)

    def close_fingers(self) -> None:
        """``GC``: close the three fingers."""
        self.command("GC", timeout=self.motion_timeout)

    def terminate(self) -> None:
        """``T``: release motor torque on all motors."""
        self.command("T")

    def _top(self, motor: str) -> int:
        if motor in FINGERS:
            return self.finger_max_counts
        if motor == SPREAD:
            return self.spread_max_counts
        raise ValueError(f"motor must be one of 1, 2, 3, S, got {motor!r}")

    def _range(self, motor: str) -> float:
        return self.spread_range_deg if motor == SPREAD else self.finger_range_deg


def finger_sensor_mount(mount_at_zero: SensorMount, joint_point_mm: np.ndarray, joint_axis: np.ndarray,
                        angle_deg: float) -> SensorMount:
    """The joystick mount when the finger carrying it is bent by ``angle_deg`` (8-DOF setup).

    The joystick and pin ride on the finger (Section 4.1): bending the finger rotates the pin
    offset and the sensing axes, in the tool (flange) frame, about the finger joint.

    Parameters
    ----------
    mount_at_zero : SensorMount
        The mount with the finger at 0 degrees (tool frame of the Adept flange).
    joint_point_mm : (3,) float
        A point on the finger joint axis, tool frame, mm.
    joint_axis : (3,) float
        The joint axis, tool frame (right-handed: positive angles close the finger).
    angle_deg : float
        Finger joint angle, degrees (e.g. :meth:`BarrettHand.angle`).

    Returns
    -------
    SensorMount
        Same compliance; pin offset and axes rotated. Pass it to the tracker (and the emulator).
    """
    q = as_vector3(joint_point_mm, "joint_point_mm")
    rot = rotation_about(as_unit3(joint_axis, "joint_axis"), np.radians(float(angle_deg)))
    pin = q + rot @ (np.asarray(mount_at_zero.pin_offset_mm, dtype=np.float64) - q)
    axes = np.asarray(mount_at_zero.axes, dtype=np.float64) @ rot.T
    return SensorMount(pin_offset_mm=tuple(float(v) for v in pin),
                       axes=tuple(tuple(float(v) for v in ax) for ax in axes),
                       compliance_mm_per_n=mount_at_zero.compliance_mm_per_n)
