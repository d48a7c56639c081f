"""Host driver of the Adept Cobra 600 over the V+ line protocol (``docs/adept-protocol.md``).

The host sends ``<seq> <VERB> [args]`` lines over TCP; the V+ server answers each with
``<seq> OK ...`` or ``<seq> ERR <code> <text>``. Workspace and speed limits are checked here,
on the host, before any motion command leaves the machine.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .errors import CommandRejected, LimitViolation, ProtocolError, RigTimeout
from .framing import FrameError, format_adept_command, parse_adept_reply
from .transport import Device, LineReader, Transport, open_transport

PROTOCOL_NAME = "TOUCHPATCH-VPLUS"
PROTOCOL_VERSION = 1


@dataclass(frozen=True)
class Pose:
    """Tool-flange pose of a 4-DOF SCARA: position in mm (robot base frame), yaw in degrees.

    Yaw is the rotation of the tool frame about the base ``+z`` axis.
    """

    x: float
    y: float
    z: float
    yaw: float = 0.0

    @property
    def position(self) -> np.ndarray:
        """``(3,)`` float position, mm."""
        return np.array([self.x, self.y, self.z])

    @classmethod
    def from_position(cls, position: np.ndarray, yaw_deg: float) -> "Pose":
        x, y, z = (float(v) for v in position)
        return cls(x, y, z, float(yaw_deg))

    def rotation(self) -> np.ndarray:
        """``(3, 3)`` rotation from tool to base coordinates (about ``z`` by ``yaw``)."""
        c, s = math.cos(math.radians(self.yaw)), math.sin(math.radians(self.yaw))
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def fields(self) -> tuple[float, float, float, float]:
        return (self.x, self.y, self.z, self.yaw)


@dataclass(frozen=True)
class Workspace:
    """Host-side motion limits, checked before any motion is sent.

    Defaults follow the Cobra 600 data sheet as far as known here (600 mm reach, 210 mm
    vertical stroke, +-360 degree joint 4); the inner radius and the speed are conservative
    choices for tracking, not the arm's maxima. Set them for the actual cell.

    Attributes
    ----------
    r_min_mm, r_max_mm : float
        Allowed horizontal distance of the flange from the base axis, mm.
    z_min_mm, z_max_mm : float
        Allowed flange height, mm.
    yaw_min_deg, yaw_max_deg : float
        Allowed yaw, degrees.
    max_speed_mm_s : float
        Largest commanded Cartesian speed, mm/s.
    max_step_mm : float or None
        Largest single motion from the last known pose, mm (``None``: unchecked).
    """

    r_min_mm: float = 160.0
    r_max_mm: float = 600.0
    z_min_mm: float = 0.0
    z_max_mm: float = 210.0
    yaw_min_deg: float = -360.0
    yaw_max_deg: float = 360.0
    max_speed_mm_s: float = 250.0
    max_step_mm: float | None = None

    def violation(self, pose: Pose, speed_mm_s: float) -> str | None:
        """Why ``pose`` at ``speed_mm_s`` is not allowed, or ``None`` when it is."""
        vals = pose.fields()
        if not all(math.isfinite(v) for v in vals) or not math.isfinite(speed_mm_s):
            return f"non-finite pose or speed {vals}, {speed_mm_s}"
        r = math.hypot(pose.x, pose.y)
        if not self.r_min_mm <= r <= self.r_max_mm:
            return f"radius {r:.2f} mm outside [{self.r_min_mm}, {self.r_max_mm}] mm"
        if not self.z_min_mm <= pose.z <= self.z_max_mm:
            return f"z {pose.z:.2f} mm outside [{self.z_min_mm}, {self.z_max_mm}] mm"
        if not self.yaw_min_deg <= pose.yaw <= self.yaw_max_deg:
            return f"yaw {pose.yaw:.2f} deg outside [{self.yaw_min_deg}, {self.yaw_max_deg}] deg"
        if not 0.0 < speed_mm_s <= self.max_speed_mm_s:
            return f"speed {speed_mm_s:.2f} mm/s outside (0, {self.max_speed_mm_s}] mm/s"
        return None

    def check(self, pose: Pose, speed_mm_s: float, current: Pose | None = None) -> None:
        """Raise :class:`LimitViolation` when the motion is not allowed."""
        why = self.violation(pose, speed_mm_s)
        if why is None and self.max_step_mm is not None and current is not None:
            step = float(np.linalg.norm(pose.position - current.position))
            if step > self.max_step_mm:
                why = f"step {step:.2f} mm longer than max_step_mm={self.max_step_mm}"
        if why is not None:
            raise LimitViolation(f"motion to {pose} refused before sending: {why}")


@dataclass(frozen=True)
class RobotStatus:
    """Controller state from ``STATUS``: ``state`` in IDLE/MOVING/STOPPED/ERROR, last code."""

    state: str
    code: int
    message: str = ""


class AdeptCobra(Device):
    """Adept Cobra client. Constructing it connects to nothing; :meth:`open` does.

    Parameters
    ----------
    url : str or Transport
        Usually ``tcp://controller:port``.
    workspace : Workspace
        Limits enforced on the host.
    timeout : float
        Reply timeout for non-motion commands, s.
    move_margin_s : float
        Extra time allowed on top of ``distance / speed`` for a move to be acknowledged, s.
    """

    def __init__(self, url: str | Transport, workspace: Workspace | None = None,
                 timeout: float = 1.0, move_margin_s: float = 1.0) -> None:
        self.transport = open_transport(url, timeout=timeout) if isinstance(url, str) else url
        self.workspace = workspace or Workspace()
        self.timeout = float(timeout)
        self.move_margin_s = float(move_margin_s)
        self._reader = LineReader(self.transport, max_line=256)
        self._seq = 0
        self.last_pose: Pose | None = None
        self.stale_replies = 0
        self.commands_sent = 0

    # -- connection -------------------------------------------------------------------
    def open(self) -> "AdeptCobra":
        """Connect, check the protocol version and read the current pose."""
        self.transport.open()
        self._reader.discard()
        try:
            fields = self._request("HELLO")
            if len(fields) < 2 or fields[0] != PROTOCOL_NAME or fields[1] != str(PROTOCOL_VERSION):
                raise ProtocolError(f"{self.transport.url}: expected '{PROTOCOL_NAME} "
                                    f"{PROTOCOL_VERSION}' from HELLO, got {' '.join(fields)!r}")
            self.where()
        except BaseException:
            self.transport.close()
            raise
        return self

    # -- commands ---------------------------------------------------------------------
    def where(self) -> Pose:
        """Current flange pose (``WHERE``)."""
        self.last_pose = self._pose(self._request("WHERE"), "WHERE")
        return self.last_pose

    def status(self) -> RobotStatus:
        """Controller state (``STATUS``)."""
        f = self._request("STATUS")
        if len(f) < 2:
            raise ProtocolError(f"STATUS reply needs '<state> <code>', got {f}")
        try:
            code = int(f[1])
        except ValueError:
            raise ProtocolError(f"STATUS code {f[1]!r} is not an integer") from None
        return RobotStatus(f[0], code, " ".join(f[2:]))

    def move_to(self, pose: Pose, speed_mm_s: float) -> Pose:
        """Straight-line move of the flange to ``pose`` at ``speed_mm_s``; blocks until reached.

        Returns the pose the controller reports on arrival.

        Raises
        ------
        LimitViolation
            Outside :attr:`workspace`; nothing is sent.
        CommandRejected
            The controller refused (its own limits, a stopped state, ...).
        RigTimeout, ConnectionLost
            No acknowledgement in time / the link broke.
        """
        self.workspace.check(pose, speed_mm_s, self.last_pose)
        dist = 0.0 if self.last_pose is None else float(
            np.linalg.norm(pose.position - self.last_pose.position))
        timeout = self.timeout + self.move_margin_s + dist / speed_mm_s
        fields = self._request("MOVE", *pose.fields(), speed_mm_s, timeout=timeout)
        self.last_pose = self._pose(fields, "MOVE")
        return self.last_pose

    def stop(self) -> None:
        """Stop any motion now (``STOP``); later moves are refused until :meth:`reset`."""
        self._request("STOP")

    def reset(self) -> None:
        """Clear a STOPPED or ERROR state (``RESET``)."""
        self._request("RESET")

    # -- plumbing ---------------------------------------------------------------------
    @staticmethod
    def _pose(fields: tuple[str, ...], verb: str) -> Pose:
        if len(fields) != 4:
            raise ProtocolError(f"{verb} reply needs 'x y z yaw', got {fields}")
        try:
            return Pose(*(float(v) for v in fields))
        except ValueError:
            raise ProtocolError(f"{verb} reply has a non-numeric pose: {fields}") from None

    def _request(self, verb: str, *args: float, timeout: float | None = None) -> tuple[str, ...]:
        self._seq = self._seq % 99999 + 1
        seq = self._seq
        self.transport.write(format_adept_command(seq, verb, *args))
        self.commands_sent += 1
        limit = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + limit
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RigTimeout(f"{self.transport.url}: no reply to {verb} (seq {seq}) within {limit:.3g} s")
            try:
                line = self._reader.read_line(left)
            except RigTimeout:
                raise RigTimeout(f"{self.transport.url}: no reply to {verb} (seq {seq}) "
                                 f"within {limit:.3g} s") from None
            try:
                reply = parse_adept_reply(line)
            except FrameError as exc:
                raise ProtocolError(f"{self.transport.url}: bad reply to {verb}: {exc}") from exc
            if reply.seq != seq:
                # A late answer to an earlier command that timed out: skip it, count it.
                self.stale_replies += 1
                continue
            if not reply.ok:
                raise CommandRejected(reply.code, reply.message, command=verb)
            return reply.fields
