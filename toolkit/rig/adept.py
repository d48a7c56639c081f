"""Host driver of the Adept Cobra 600 over the V+ line protocol (``docs/adept-protocol.md``).

The host sends ``<seq> <VERB> [args]`` lines over TCP; the V+ server answers each with
``<seq> OK ...`` or ``<seq> ERR <code> <text>``. Workspace and speed limits are checked here,
on the host, before any motion command leaves the machine.

Threads (protocol v2): a reader thread takes every reply off the socket and hands it to the
request waiting for its ``<seq>``; requests hold :attr:`AdeptCobra._cond` only to number,
write and collect, never while waiting. So a ``STOP`` from a force monitor goes on the wire
at once and gets its reply while the tracker's ``MOVE`` is still in flight, and no thread is
ever handed another command's reply. An optional heartbeat thread sends ``BEAT`` for the
controller's watchdog.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from .errors import CommandRejected, ConnectionLost, LimitViolation, ProtocolError, RigError, RigTimeout
from .framing import AdeptReply, FrameError, format_adept_command, parse_adept_reply
from .transport import Device, LineReader, Transport, open_transport

PROTOCOL_NAME = "TOUCHPATCH-VPLUS"
PROTOCOL_VERSION = 2
# ERR codes of protocol v2 the host acts on (docs/adept-protocol.md, "Error codes")
E_STOPPED_DURING_MOVE = 31
E_WATCHDOG = 32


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


class MoveInterrupted(CommandRejected):
    """A ``MOVE`` ended early: a ``STOP`` (code 31) or the controller's watchdog (code 32)
    stopped the arm on the way; :attr:`pose` is where it stopped."""

    def __init__(self, code: int, device_message: str, pose: Pose) -> None:
        super().__init__(code, device_message, command="MOVE")
        self.pose = pose


class AdeptCobra(Device):
    """Adept Cobra client. Constructing it connects to nothing; :meth:`open` does.

    Safe to use from several threads at once (module docstring): e.g. the tracker's
    :meth:`move_to` in one and a force monitor's :meth:`stop` in another.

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
    watchdog_s : float or None
        When set, :meth:`open` arms the controller's watchdog with this period
        (``WATCHDOG <ms>``) and a thread sends ``BEAT`` every quarter of it until
        :meth:`close`; a host that stops beating (hung, killed) gets the arm stopped by the
        controller. ``None``: no watchdog.
    """

    def __init__(self, url: str | Transport, workspace: Workspace | None = None,
                 timeout: float = 1.0, move_margin_s: float = 1.0,
                 watchdog_s: float | None = None) -> None:
        self.transport = open_transport(url, timeout=timeout) if isinstance(url, str) else url
        self.workspace = workspace or Workspace()
        self.timeout = float(timeout)
        self.move_margin_s = float(move_margin_s)
        if watchdog_s is not None and not 0.05 <= watchdog_s <= 60.0:
            raise ValueError(f"watchdog_s must be in [0.05, 60] s, got {watchdog_s}")
        self.watchdog_s = watchdog_s
        self._reader = LineReader(self.transport, max_line=256)
        self._seq = 0
        self.last_pose: Pose | None = None
        self.stale_replies = 0
        self.commands_sent = 0
        self.heartbeat_error: RigError | None = None
        # _cond guards _seq, the wire writes, _waiting, _replies and _fatal; the reader
        # thread fills _replies[seq] for the seqs in _waiting and notifies.
        self._cond = threading.Condition()
        self._waiting: set[int] = set()
        self._replies: dict[int, AdeptReply | RigError] = {}
        self._fatal: RigError | None = None
        self._unclaimed: AdeptReply | RigError | None = None  # a seq-0 error nobody waited for
        self._closing = threading.Event()
        self._threads: list[threading.Thread] = []

    # -- connection -------------------------------------------------------------------
    def open(self) -> "AdeptCobra":
        """Connect, check the protocol version, arm the watchdog and read the current pose."""
        # the previous connection's lines go, but nothing of this one: a controller that
        # refuses the connection says why as soon as it accepts ("0 ERR 22 busy")
        self._reader.discard()
        self.transport.open()
        self._closing.clear()
        self._fatal = self._unclaimed = None
        self._start(self._read_replies, "adept-reader")
        try:
            fields = self._request("HELLO")
            if len(fields) < 2 or fields[0] != PROTOCOL_NAME or fields[1] != str(PROTOCOL_VERSION):
                raise ProtocolError(f"{self.transport.url}: expected '{PROTOCOL_NAME} "
                                    f"{PROTOCOL_VERSION}' from HELLO, got {' '.join(fields)!r}")
            if self.watchdog_s is not None:
                self._request("WATCHDOG", round(self.watchdog_s * 1000.0))
                self._start(self._beat, "adept-heartbeat")
            self.where()
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Stop the heartbeat and reader threads and close the connection."""
        self._closing.set()
        for t in self._threads:  # the reader notices within its poll, the heartbeat at once
            if t is not threading.current_thread():
                t.join(2.0)
        self._threads = []
        self.transport.close()

    def _start(self, target, name: str) -> None:
        t = threading.Thread(target=target, name=name, daemon=True)
        self._threads.append(t)
        t.start()

    # -- commands ---------------------------------------------------------------------
    def where(self) -> Pose:
        """Current flange pose (``WHERE``; during a move, where the arm is now)."""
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
        MoveInterrupted
            A ``STOP`` (from another thread) or the controller's watchdog stopped the arm on
            the way; :attr:`last_pose` is where it stopped.
        CommandRejected
            The controller refused (its own limits, a stopped state, ...).
        RigTimeout, ConnectionLost
            No acknowledgement in time / the link broke.
        """
        self.workspace.check(pose, speed_mm_s, self.last_pose)
        dist = 0.0 if self.last_pose is None else float(
            np.linalg.norm(pose.position - self.last_pose.position))
        timeout = self.timeout + self.move_margin_s + dist / speed_mm_s
        try:
            fields = self._request("MOVE", *pose.fields(), speed_mm_s, timeout=timeout)
        except CommandRejected as exc:
            if exc.code not in (E_STOPPED_DURING_MOVE, E_WATCHDOG):
                raise
            words = exc.device_message.split()
            stopped = self._pose(tuple(words[:4]), "interrupted MOVE")
            self.last_pose = stopped
            raise MoveInterrupted(exc.code, exc.device_message, stopped) from None
        self.last_pose = self._pose(fields, "MOVE")
        return self.last_pose

    def stop(self) -> Pose:
        """Stop any motion now (``STOP``; also from another thread while a :meth:`move_to` is
        in flight); later moves are refused until :meth:`reset`. Returns where the arm stopped."""
        self.last_pose = self._pose(self._request("STOP"), "STOP")
        return self.last_pose

    def reset(self) -> None:
        """Clear a STOPPED or ERROR state (``RESET``)."""
        self._request("RESET")

    def beat(self) -> None:
        """One heartbeat (``BEAT``) for the controller's watchdog."""
        self._request("BEAT")

    # -- plumbing ---------------------------------------------------------------------
    @staticmethod
    def _pose(fields: tuple[str, ...], verb: str) -> Pose:
        if len(fields) != 4:
            raise ProtocolError(f"{verb} reply needs 'x y z yaw', got {fields}")
        try:
            return Pose(*(float(v) for v in fields))
        except ValueError:
            raise ProtocolError(f"{verb} reply has a non-numeric pose: {fields}") from None

    def _beat(self) -> None:
        """Heartbeat thread: ``BEAT`` every quarter watchdog period until :meth:`close`; the
        first failure is kept in :attr:`heartbeat_error` and ends the beating (the
        controller's watchdog then stops the arm)."""
        while not self._closing.wait(self.watchdog_s / 4.0):
            try:
                self.beat()
            except RigError as exc:
                if not self._closing.is_set():
                    self.heartbeat_error = exc
                return

    def _read_replies(self) -> None:
        """Reader thread: hand each reply to the request waiting for its seq; count the rest
        as stale. A seq-0 ``ERR`` (the controller could not tell which command) and an
        unparsable line go to every waiting request; a broken link to every later one too."""
        poll = min(self.timeout, 0.02)  # how soon close() is noticed (the socket's close
        # does not wake a recv in progress)
        while not self._closing.is_set():
            try:
                line = self._reader.read_line(poll)
            except RigTimeout:
                continue
            except RigError as exc:
                with self._cond:
                    self._fatal = exc if isinstance(exc, ConnectionLost) else ConnectionLost(str(exc))
                    self._cond.notify_all()
                return
            try:
                reply: AdeptReply | RigError = parse_adept_reply(line)
            except FrameError as exc:
                reply = ProtocolError(f"{self.transport.url}: bad reply: {exc}")
            with self._cond:
                if isinstance(reply, RigError) or (reply.seq == 0 and not reply.ok):
                    for seq in self._waiting:
                        self._replies.setdefault(seq, reply)
                    if not self._waiting:  # e.g. "0 ERR 22 busy" before HELLO went out
                        self._unclaimed = reply
                elif reply.seq in self._waiting:
                    self._replies[reply.seq] = reply
                else:  # a late answer to a command that timed out: skip it, count it
                    self.stale_replies += 1
                self._cond.notify_all()

    def _request(self, verb: str, *args: float, timeout: float | None = None) -> tuple[str, ...]:
        limit = self.timeout if timeout is None else timeout
        with self._cond:
            reply, self._unclaimed = self._unclaimed, None
            if reply is not None:  # the controller's complaint before this request: it first
                if isinstance(reply, RigError):
                    raise type(reply)(f"{reply} (before {verb})")
                raise CommandRejected(reply.code, reply.message, command=verb)
            if self._fatal is not None:
                raise ConnectionLost(f"{self.transport.url}: {verb} not sent: {self._fatal}")
            self._seq = self._seq % 99999 + 1
            seq = self._seq
            self._waiting.add(seq)
            try:
                self.transport.write(format_adept_command(seq, verb, *args))
                self.commands_sent += 1
                deadline = time.monotonic() + limit
                while seq not in self._replies:
                    if self._fatal is not None:
                        raise type(self._fatal)(f"{self._fatal} (waiting for {verb}, seq {seq})")
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise RigTimeout(f"{self.transport.url}: no reply to {verb} (seq {seq}) "
                                         f"within {limit:.3g} s")
                    self._cond.wait(left)
                reply = self._replies.pop(seq)
            finally:
                self._waiting.discard(seq)
                self._replies.pop(seq, None)
        if isinstance(reply, RigError):
            raise type(reply)(f"{reply} (to {verb})")
        if not reply.ok:
            raise CommandRejected(reply.code, reply.message, command=verb)
        return reply.fields
