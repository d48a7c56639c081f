"""Device emulators backed by a simulated world, on real OS transports.

* :class:`AdeptEmulator`: the V+ line protocol on a loopback TCP socket (threaded).
* :class:`JoystickEmulator`: the joystick frame protocol on a pseudo-terminal
  (``os.openpty``): a real serial device that pyserial opens by its path.
* :class:`BarrettEmulator`: the BH8 supervisory command set on another pseudo-terminal.

All three share one :class:`SimulatedRig`: the Adept emulator moves its flange pose, the
joystick emulator reports the force of the pin pressing into :attr:`SimulatedRig.world`
(``force = stiffness * penetration``, with the beam deflecting under it; with
:attr:`SimulatedRig.dynamics`, as it evolves in time: :mod:`toolkit.rig.dynamics`), the
Barrett emulator keeps finger positions. Faults are switched on through attributes (``mute``, ``drop_on_move``,
``corrupt_next``, ...) and each emulator sets :class:`threading.Event` flags when a fault fires,
so tests wait on events rather than sleeping. Every emulator stops cleanly
(:meth:`stop`, or a ``with`` block).
"""

from __future__ import annotations

import os
import select
import socket
import re
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .adept import E_STOPPED_DURING_MOVE, E_WATCHDOG, PROTOCOL_NAME, PROTOCOL_VERSION, Pose, Workspace
from .dynamics import ContactDynamics, motion_fraction
from .framing import (
    BH8_PROMPT,
    JS_RAW_MAX,
    LineFramer,
    encode_joystick_frame,
    format_adept_reply,
)
from .joystick import JoystickCalibration, SensorMount
from .timing import ArmTiming
from .world import World

# Adept error codes (docs/adept-protocol.md; 31 and 32, which the host acts on, from adept.py)
E_WORKSPACE, E_SPEED, E_BUSY, E_SYNTAX, E_ARGS, E_CLIENT, E_STOPPED = 10, 11, 12, 20, 21, 22, 30


@dataclass
class SimulatedRig:
    """Shared state of the emulated cell.

    Attributes
    ----------
    world : World
        What the pin presses into.
    mount : SensorMount
        Pin and joystick geometry (the same as the host's unless testing calibration errors).
    calibration : JoystickCalibration
        How the emulated converter turns force into counts.
    stiffness_n_per_mm : float
        Contact stiffness of the object, N/mm: ``force = stiffness * penetration``.
    pose : Pose
        Current flange pose.
    noise_n : float
        Standard deviation of Gaussian force noise per axis, N.
    seed : int
        Seed of the noise generator.
    timing : ArmTiming
        How long moves and readings take (:mod:`toolkit.rig.timing`).
    real_time : bool
        The emulators take the modelled durations in wall time (each ``MOVE`` reply and
        joystick frame comes after it); otherwise they answer at once. Either way
        :attr:`clock_s` advances by them.
    clock_s : float
        Modelled robot time since the rig was made, s.
    dynamics : ContactDynamics or None
        Time-dependent contact (:mod:`toolkit.rig.dynamics`): moves follow their speed
        profile on :attr:`clock_s`, the reading lags the force, the object damps, the pin
        rubs and bends across the sensing plane. ``None``: quasi-static, the reading is the
        equilibrium force at the current pose.
    last_force_n : (2,) float or None
        The last joystick reading before noise, along the sensing axes, N.
    last_tip : (3,) float or None
        Where the pin really touched at the last joystick reading, mm (the truth the host
        does not see).
    """

    world: World
    mount: SensorMount = field(default_factory=SensorMount)
    calibration: JoystickCalibration = field(default_factory=JoystickCalibration)
    stiffness_n_per_mm: float = 20.0
    pose: Pose = field(default_factory=lambda: Pose(300.0, 0.0, 150.0, 0.0))
    noise_n: float = 0.0
    seed: int = 0
    timing: ArmTiming = field(default_factory=ArmTiming)
    real_time: bool = False
    clock_s: float = 0.0
    dynamics: ContactDynamics | None = None
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self.last_force_n: np.ndarray | None = None
        self.last_tip: np.ndarray | None = None
        # Dynamic state (with ``dynamics``): the reading (2,) N valid at ``_reading_t``; at
        # rest: force along the axes (2,) N, equilibrium depth mm and tip (3,) mm, and the
        # friction the pin holds (3,) N.
        self._reading: np.ndarray | None = None
        self._reading_t = 0.0
        self._rest: tuple[np.ndarray, float, np.ndarray] | None = None
        self._friction = np.zeros(3)
        # the interruptible move in flight: (wall start, start pose, target, distance mm,
        # speed mm/s, total s, motion s), or None
        self._motion: tuple | None = None
        self._halted_s: float | None = None  # when halt() stopped it, s into the move

    def set_pose(self, pose: Pose) -> None:
        with self.lock:
            self.pose = pose
            self._rest = None

    def get_pose(self) -> Pose:
        """The flange pose now: during an interruptible move (:meth:`move`), where the arm is
        on its way at this wall time."""
        with self.lock:
            if self._motion is None:
                return self.pose
            return self._pose_at(time.monotonic() - self._motion[0])

    def _pose_at(self, elapsed_s: float) -> Pose:
        """Pose ``elapsed_s`` into the move in flight (lock held): at rest during the
        controller overhead, then along the trapezoid of :func:`motion_fraction`."""
        _, start, target, dist, speed, total, motion = self._motion
        t = min(max(elapsed_s - (total - motion), 0.0), motion)
        u = float(motion_fraction(np.array([t]), dist, speed, self.timing)[0])
        return Pose.from_position(start.position + u * (target.position - start.position),
                                  start.yaw + u * (target.yaw - start.yaw))

    def advance(self, seconds: float, stop: threading.Event | None = None) -> None:
        """Let ``seconds`` of robot time pass: on :attr:`clock_s`, and in wall time too when
        :attr:`real_time` (cut short when ``stop`` is set). During an interruptible move
        the time overlaps the move's and is counted by it."""
        with self.lock:
            if self._motion is None:
                self.clock_s += seconds
        if self.real_time and seconds > 0:
            (stop or threading.Event()).wait(seconds)

    def move(self, target: Pose, speed_mm_s: float, stop: threading.Event | None = None) -> Pose:
        """One ``MOVE`` to ``target`` at ``speed_mm_s`` mm/s, taking ``timing.move_s``; returns
        the pose reached.

        In :attr:`real_time` without :attr:`dynamics` the move is interruptible: the arm
        passes through the intermediate poses in wall time (:meth:`get_pose`, which the
        joystick emulator reads) and setting ``stop`` halts it where it is. Otherwise it
        runs whole (``stop`` only cuts the wall-time wait short). With :attr:`dynamics` the
        controller overhead passes at rest, then the pin follows the trapezoidal profile
        and the contact is integrated along it.
        """
        start = self.get_pose()
        dist = float(np.linalg.norm(target.position - start.position))
        total = self.timing.move_s(dist, speed_mm_s)
        if self.dynamics is None and self.real_time:
            stop = stop or threading.Event()
            with self.lock:
                self._motion = (time.monotonic(), start, target, dist, speed_mm_s, total,
                                self.timing.motion_s(dist, speed_mm_s))
            stop.wait(total)
            with self.lock:
                elapsed = min(time.monotonic() - self._motion[0] if self._halted_s is None
                              else self._halted_s, total)
                self._halted_s = None
                reached = target if elapsed >= total else self._pose_at(elapsed)
                self._motion = None
                self.clock_s += elapsed
                self.pose, self._rest = reached, None
            return reached
        if self.dynamics is None:
            self.advance(total, stop)
            self.set_pose(target)
            return target
        motion = self.timing.motion_s(dist, speed_mm_s)
        self.advance(total - motion, stop)
        self._settle()
        self._integrate_motion(start, target, dist, speed_mm_s, motion)
        self.advance(motion, stop)
        with self.lock:
            self.pose = target
            self._reading_t = self.clock_s
        return target

    def halt(self) -> None:
        """Stop the interruptible move in flight where it is now (the controller acting on
        STOP in its servo cycle); :meth:`move` returns that pose once its ``stop`` is set."""
        with self.lock:
            if self._motion is not None and self._halted_s is None:
                self._halted_s = time.monotonic() - self._motion[0]

    def forces_along(self, start: Pose, end: Pose, n: int = 101) -> np.ndarray:
        """Magnitude ``(n,)`` N of the true (equilibrium) contact force at ``n`` poses evenly
        along the straight flange path ``start`` -> ``end``: what the pin felt on the way,
        seen or not by the host."""
        u = np.linspace(0.0, 1.0, n)
        poses = [Pose.from_position(start.position + s * (end.position - start.position),
                                    start.yaw + s * (end.yaw - start.yaw)) for s in u]
        x0 = np.stack([self.mount.tip_at_rest(p) for p in poses])
        axes = np.stack([self.mount.axes_world(p) for p in poses])
        return np.linalg.norm(self._equilibrium(x0, axes)[2], axis=1)

    def _equilibrium(self, x0: np.ndarray, axes: np.ndarray):
        """Quasi-static contact of undeflected tips ``x0`` ``(m, 3)`` with sensing axes
        ``axes`` ``(m, 2, 3)``.

        The beam deflects by ``C * A^T A f`` (``A`` the sensing axes, ``C`` the compliance),
        and across them by the dynamics' lateral compliance; the object pushes back with
        ``f = k * depth(tip) * n``; the equilibrium is solved by linearising the depth along
        ``n`` and correcting twice.

        Returns
        -------
        depth : (m,) float
            Equilibrium depth, mm.
        normal : (m, 3) float
            Outward surface normal there.
        force_axes : (m, 2) float
            Normal force along the sensing axes, N.
        tip : (m, 3) float
            Deflected pin tip, mm.
        """
        c, k = self.mount.compliance_mm_per_n, self.stiffness_n_per_mm
        cl = self.dynamics.lateral_compliance_mm_per_n if self.dynamics is not None else 0.0
        # the sideways bending only where it is modelled (this runs on every joystick request)
        lateral = np.cross(axes[:, 0], axes[:, 1]) if cl else None

        def response(nrm):  # force along the axes and across them per N of normal force
            return np.einsum("mij,mj->mi", axes, nrm), (np.einsum("mj,mj->m", lateral, nrm) if cl else 0.0)

        def gain(an, ln):
            return 1.0 + c * k * np.einsum("mi,mi->m", an, an) + cl * k * ln * ln

        def deflection(s, an, ln):
            bend = c * np.einsum("mij,mi->mj", axes, an)
            if cl:
                bend = bend + cl * ln[:, None] * lateral
            return k * s[:, None] * bend

        d, nrm = self.world.penetration(x0)
        if not np.any(d > 0.0):  # out of contact: no force, no bending
            return np.zeros(len(d)), nrm, np.zeros((len(d), 2)), x0.copy()
        an, ln = response(nrm)
        s = np.where(d > 0.0, d, 0.0) / gain(an, ln)  # equilibrium depth, linearised
        for _ in range(2):
            x = x0 + deflection(s, an, ln)
            d, nrm = self.world.penetration(x)
            resid = d - s
            an, ln = response(nrm)
            s = np.maximum(s + resid / gain(an, ln), 0.0)
            if np.all(np.abs(resid) < 1e-7):  # converged (always, on a flat patch)
                break
        return s, nrm, k * s[:, None] * an, x0 + deflection(s, an, ln)

    def contact(self) -> tuple[np.ndarray, np.ndarray]:
        """Equilibrium force on the pin and its deflected tip at the current pose
        (:meth:`_equilibrium`; no friction, no dynamics).

        Returns
        -------
        force_axes : (2,) float
            Force along the two sensing axes, N (noise-free).
        tip : (3,) float
            Deflected pin tip, mm.
        """
        pose = self.get_pose()
        _, _, f, tip = self._equilibrium(self.mount.tip_at_rest(pose)[None],
                                         self.mount.axes_world(pose)[None])
        return f[0], tip[0]

    def _friction_tip_shift(self, axes: np.ndarray, friction: np.ndarray) -> np.ndarray:
        """Beam deflection ``(3,)`` mm under the friction force ``(3,)`` N."""
        lateral = np.cross(axes[0], axes[1])
        return (self.mount.compliance_mm_per_n * axes.T @ (axes @ friction)
                + self.dynamics.lateral_compliance_mm_per_n * lateral * (lateral @ friction))

    def _rest_state(self) -> tuple[np.ndarray, float, np.ndarray]:
        """At rest at the current pose: force along the axes (2,) N (normal force plus the
        friction held, clipped to ``mu F_n`` in the tangent plane), depth mm, true tip (3,) mm."""
        if self._rest is None:
            pose = self.get_pose()
            axes = self.mount.axes_world(pose)
            s, nrm, _, tip = self._equilibrium(self.mount.tip_at_rest(pose)[None], axes[None])
            s, nrm, tip = float(s[0]), nrm[0], tip[0]
            fn = self.stiffness_n_per_mm * s
            fr = self._friction = self.dynamics.friction(self._friction, np.zeros(3), nrm, fn)
            force = fn * nrm + fr
            self._rest = (axes @ force, s, tip + self._friction_tip_shift(axes, fr))
        return self._rest

    def _settle(self) -> None:
        """Bring the reading up to :attr:`clock_s` at rest (the force constant meanwhile)."""
        f, _, _ = self._rest_state()
        if self._reading is None:
            self._reading = f
        self._reading = self.dynamics.filter_step(self._reading, f, f, self.clock_s - self._reading_t)
        self._reading_t = self.clock_s

    def _integrate_motion(self, start: Pose, target: Pose, dist: float, speed: float, motion_s: float) -> None:
        """Carry the reading, the friction and the rest state through the motion."""
        dyn = self.dynamics
        f_prev = self._rest_state()[0]
        n = dyn.n_substeps(dist)
        t = motion_s * np.arange(n + 1) / n
        frac = motion_fraction(t, dist, speed, self.timing)
        poses = [Pose.from_position(start.position + u * (target.position - start.position),
                                    start.yaw + u * (target.yaw - start.yaw)) for u in frac]
        axes = np.stack([self.mount.axes_world(p) for p in poses])
        x0 = np.stack([self.mount.tip_at_rest(p) for p in poses])
        s, nrm, _, tip = self._equilibrium(x0, axes)
        rate = np.gradient(s, t) if motion_s > 0 and n > 1 else np.zeros(n + 1)
        rate[[0, -1]] = 0.0  # the arm is at rest at both ends of the motion
        fn = np.where(s > 0.0, np.maximum(self.stiffness_n_per_mm * s + dyn.damping_n_s_per_mm * rate, 0.0), 0.0)
        fr = self._friction
        reading = self._reading
        for j in range(1, n + 1):
            fr = dyn.friction(fr, tip[j] - tip[j - 1], nrm[j], fn[j])
            f_j = axes[j] @ (fn[j] * nrm[j] + fr)
            reading = dyn.filter_step(reading, f_prev, f_j, t[j] - t[j - 1])
            f_prev = f_j
        with self.lock:
            self._friction = fr
            self._reading = reading
            self._rest = (f_prev, float(s[-1]), tip[-1] + self._friction_tip_shift(axes[-1], fr))

    def noisy_raw(self, saturate: bool = False) -> tuple[int, int]:
        """Converter counts of the current reading, with noise; rails when ``saturate``.

        The reading is the equilibrium force at the current pose, or with :attr:`dynamics`
        the filtered force at :attr:`clock_s`; :attr:`last_force_n` is set to it (noise-free)
        and :attr:`last_tip` to the true contact.
        """
        if saturate:
            return (JS_RAW_MAX, self.calibration.to_raw(np.zeros(2))[1])
        if self.dynamics is None:
            f, self.last_tip = self.contact()
        else:
            self._settle()
            f, self.last_tip = self._reading, self._rest_state()[2]
        self.last_force_n = f
        if self.noise_n > 0:
            with self.lock:
                f = f + self._rng.normal(0.0, self.noise_n, 2)
        return self.calibration.to_raw(f)


class _Threaded:
    """Start/stop plumbing shared by the emulators."""

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.started = threading.Event()
        self.error: BaseException | None = None

    def _run(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _guarded(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # kept for the test or CLI to report
            self.error = exc

    def start(self):
        if self._thread is not None:
            raise RuntimeError(f"{type(self).__name__} already started")
        self._open()
        self._thread = threading.Thread(target=self._guarded, name=type(self).__name__, daemon=True)
        self._thread.start()
        self.started.set()
        return self

    def _open(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def stop(self, timeout: float = 2.0) -> None:
        """Stop serving and release the socket / pseudo-terminal (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


_ARITY = {"HELLO": 0, "WHERE": 0, "STATUS": 0, "STOP": 0, "RESET": 0, "BEAT": 0, "MOVE": 5, "WATCHDOG": 1}
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)")
_SEQ = re.compile(r"[1-9]\d{0,4}")


class _Refused(Exception):
    """A command line the Adept emulator answers with an ERR without executing it."""

    def __init__(self, seq: int, code: int, message: str) -> None:
        super().__init__(message)
        self.seq, self.code, self.message = seq, code, message


class AdeptEmulator(_Threaded):
    """The V+ server of ``docs/adept-protocol.md`` (version 2) on ``tcp://127.0.0.1:<port>``.

    A move takes its modelled duration (``rig.timing.move_s``) on the rig's clock, and in
    wall time when ``rig.real_time``; then the reply gives the reached pose. The MOVE runs
    in a motion thread while the connection thread goes on reading, so a ``STOP`` (or the
    watchdog, or the client going away) halts it on the way (in real time; instantly
    modelled moves are over before anything else is read). The controller side checks its
    own ``workspace`` too, as V+ would. One client at a time; a second one is answered
    ``0 ERR 22`` and closed. The state (``STOPPED``) outlives a connection.

    Fault switches (attributes, settable while running):

    ``drop_on_move`` : int or None
        Close the connection, without replying, on receiving that many-th MOVE (1-based).
    ``mute_after`` : int or None
        After answering that many commands, read but never answer again.
    ``pose_error_mm`` : float
        The MOVE reply reports the reached pose that far off the target, along ``+x`` mm.

    Events: ``dropped`` and ``muted`` are set when those faults fire; ``client_gone`` when a
    client connection ends; ``watchdog_fired`` when the watchdog stops the arm.
    ``segments`` keeps the flange path ``(start, reached)`` of every move (the last 100000).
    """

    def __init__(self, rig: SimulatedRig, host: str = "127.0.0.1", port: int = 0,
                 workspace: Workspace | None = None) -> None:
        super().__init__()
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError(f"the emulator serves loopback only, got host {host!r}")
        self.rig = rig
        self.host, self.port = host, int(port)
        self.workspace = workspace or Workspace()
        self.drop_on_move: int | None = None
        self.mute_after: int | None = None
        self.pose_error_mm = 0.0
        self.dropped = threading.Event()
        self.muted = threading.Event()
        self.client_gone = threading.Event()
        self.watchdog_fired = threading.Event()
        self.moves = 0
        self.answered = 0
        self.state = "IDLE"
        self.last_code = 0
        self.received: list[str] = []
        self.segments: deque[tuple[Pose, Pose]] = deque(maxlen=100000)
        self._server: socket.socket | None = None
        # per connection: the socket, its send lock, the motion thread, its abort event and
        # code, the watchdog period (s, None: off) and the last command's wall time
        self._conn: socket.socket | None = None
        self._send_lock = threading.Lock()
        self._motion: threading.Thread | None = None
        self._in_flight = threading.Event()  # set while a MOVE is unanswered
        self._abort = threading.Event()
        self._abort_code = 0
        self._watchdog_s: float | None = None
        self._last_rx = 0.0
        self._report_watchdog = False

    @property
    def url(self) -> str:
        return f"tcp://{self.host}:{self.port}"

    def _open(self) -> None:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((self.host, self.port))
        srv.listen(1)
        srv.settimeout(0.05)
        self.port = srv.getsockname()[1]
        self._server = srv

    def _close(self) -> None:
        if self._server is not None:
            self._server.close()
            self._server = None

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._server.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            self.client_gone.clear()
            try:
                self._serve(conn)
            finally:
                self._halt(E_STOPPED)  # a client gone mid-move leaves the arm stopped
                self._conn = None
                conn.close()
                self.client_gone.set()

    def _serve(self, conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(0.01)  # the watchdog's resolution
        self._conn, self._watchdog_s, self._last_rx = conn, None, time.monotonic()
        self._report_watchdog = False  # told to the watched connection only
        framer = LineFramer(max_line=256)
        while not self._stop.is_set():
            self._refuse_second_client()
            self._check_watchdog()
            try:
                data = conn.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                return
            if not data:
                return
            for line in framer.feed(data):
                if not line.strip():
                    continue
                self._last_rx = time.monotonic()
                self.received.append(line.decode("ascii", "replace"))
                if self.mute_after is not None and self.answered >= self.mute_after:
                    self.muted.set()
                    continue
                reply = self._handle(line)
                if reply is None:  # dropped
                    return
                if reply:  # b"": the motion thread answers when the MOVE ends
                    self._send(reply)

    def _send(self, reply: bytes) -> None:
        with self._send_lock:
            try:
                self._conn.sendall(reply)
                self.answered += 1
            except (OSError, AttributeError):
                pass  # the client went away: nobody to answer

    def _refuse_second_client(self) -> None:
        """Answer a second client ``0 ERR 22`` and close it (spec: one client at a time)."""
        r, _, _ = select.select([self._server], [], [], 0)
        if r:
            try:
                other, _ = self._server.accept()
            except OSError:
                return
            with other:
                other.sendall(format_adept_reply(0, False, code=E_CLIENT,
                                                 message="busy: another client is connected"))

    def _check_watchdog(self) -> None:
        if self._watchdog_s is not None and time.monotonic() - self._last_rx > self._watchdog_s:
            self._watchdog_s = None  # fires once; a new WATCHDOG re-arms it
            self._report_watchdog = True
            self.last_code = E_WATCHDOG
            self._halt(E_WATCHDOG)
            self.watchdog_fired.set()

    def _halt(self, code: int) -> None:
        """Stop any motion now: the motion thread answers the MOVE with ``code`` and the pose
        reached; the state becomes STOPPED when a motion was in flight or ``code`` says so."""
        if self._in_flight.is_set():
            self.rig.halt()
            self._abort_code = code
            self._abort.set()
            self._motion.join()
            self.state = "STOPPED"
        elif self._motion is not None:
            self._motion.join()  # a reply being sent still goes first
        elif code == E_WATCHDOG:
            self.state = "STOPPED"

    @staticmethod
    def _parse(line: bytes) -> tuple[int, str, tuple[float, ...]]:
        """``(seq, verb, args)`` of a command line; :class:`_Refused` (ERR 20/21, with the
        reply's seq as the spec decides) when it is not a valid command."""
        parts = line.decode("ascii", "replace").split()
        if len(parts) < 2 or not _SEQ.fullmatch(parts[0]):
            raise _Refused(0, E_SYNTAX, f"expected '<seq 1..99999> <VERB> ...', got {line[:60]!r}")
        seq, verb, args = int(parts[0]), parts[1].upper(), parts[2:]
        if verb not in _ARITY:
            raise _Refused(seq, E_SYNTAX, f"unknown verb {parts[1]!r}")
        if len(args) != _ARITY[verb] or not all(_NUMBER.fullmatch(a) for a in args):
            raise _Refused(seq, E_ARGS, f"{verb} takes {_ARITY[verb]} numeric arguments, got {args}")
        return seq, verb, tuple(float(a) for a in args)

    def _handle(self, line: bytes) -> bytes | None:
        try:
            seq, verb, args = self._parse(line)
        except _Refused as no:
            self.last_code = no.code
            return format_adept_reply(no.seq, False, code=no.code, message=no.message)
        moving = self._in_flight.is_set()
        if self._report_watchdog and verb not in ("STATUS", "RESET", "STOP"):
            self._report_watchdog = False  # once, in place of the command, which is not executed
            return format_adept_reply(seq, False, code=E_WATCHDOG, message=self._stopped_text(
                self.rig.get_pose(), E_WATCHDOG) + "; not executed, send RESET")
        if verb == "HELLO":
            return format_adept_reply(seq, True, (PROTOCOL_NAME, str(PROTOCOL_VERSION)))
        if verb == "WHERE":
            return format_adept_reply(seq, True, self.rig.get_pose().fields())
        if verb == "STATUS":
            return format_adept_reply(seq, True, ("MOVING" if moving else self.state, str(self.last_code)))
        if verb == "BEAT":
            return format_adept_reply(seq, True)
        if verb == "WATCHDOG":
            ms = args[0]
            if not (ms == 0 or 50 <= ms <= 60000):
                return format_adept_reply(seq, False, code=E_ARGS, message=f"WATCHDOG period {ms:g} ms "
                                          "outside 0 (off) or [50, 60000] ms")
            self._watchdog_s = ms / 1000.0 if ms else None
            return format_adept_reply(seq, True)
        if verb == "STOP":
            self._halt(E_STOPPED_DURING_MOVE)  # the MOVE's reply goes first
            self.state = "STOPPED"
            return format_adept_reply(seq, True, self.rig.get_pose().fields())
        if moving:
            self.last_code = E_BUSY
            return format_adept_reply(seq, False, code=E_BUSY, message=f"{verb} refused: a MOVE is in flight")
        if verb == "RESET":
            self.state, self.last_code, self._report_watchdog = "IDLE", 0, False
            return format_adept_reply(seq, True)
        # MOVE x y z yaw speed
        self.moves += 1
        if self.drop_on_move is not None and self.moves >= self.drop_on_move:
            self.dropped.set()
            return None
        if self.state == "STOPPED":
            self.last_code = E_STOPPED
            return format_adept_reply(seq, False, code=E_STOPPED, message="stopped; send RESET")
        target, speed = Pose(*args[:4]), args[4]
        why = self.workspace.violation(target, speed)
        if why is not None:
            code = E_SPEED if why.startswith("speed") else E_WORKSPACE
            self.last_code = code
            return format_adept_reply(seq, False, code=code, message=why)
        self.state = "MOVING"
        self._abort.clear()
        self._in_flight.set()
        self._motion = threading.Thread(target=self._run_move, args=(seq, target, speed),
                                        name="AdeptEmulator-motion", daemon=True)
        self._motion.start()
        return b""

    @staticmethod
    def _stopped_text(pose: Pose, code: int) -> str:
        """ERR 31/32 text: the pose where the arm stopped, then why."""
        why = "stopped during the move" if code == E_STOPPED_DURING_MOVE else "stopped by the watchdog"
        return " ".join(f"{v:.4f}" for v in pose.fields()) + " " + why

    def _run_move(self, seq: int, target: Pose, speed: float) -> None:
        """Motion thread: the move, then its reply (``OK`` and the pose, or the abort code
        and the pose where it stopped)."""
        start = self.rig.get_pose()
        reached = self.rig.move(target, speed, self._abort)
        self.segments.append((start, reached))
        if self._abort.is_set() and reached != target:
            self.last_code = self._abort_code
            self._in_flight.clear()
            self._send(format_adept_reply(seq, False, code=self._abort_code,
                                          message=self._stopped_text(reached, self._abort_code)))
        else:
            if self.state == "MOVING":
                self.state = "IDLE"
            self._in_flight.clear()
            self._send(format_adept_reply(seq, True, (reached.x + self.pose_error_mm,) + reached.fields()[1:]))


class _PtyEmulator(_Threaded):
    """A pseudo-terminal whose slave side is the emulated device's serial port."""

    terminator = b"\n"

    def __init__(self) -> None:
        super().__init__()
        self._master: int | None = None
        self._slave: int | None = None
        self.device = ""

    @property
    def url(self) -> str:
        """The serial device path for the host driver (e.g. ``/dev/pts/4``)."""
        return self.device

    def _open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing: a plain byte pipe like a UART
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.device = os.ttyname(slave)

    def _close(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def hang_up(self) -> None:
        """Close the pseudo-terminal now, as if the device were unplugged."""
        self._stop.set()
        self._close()

    def _send(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except (BlockingIOError, OSError):
            pass  # nobody reading and the buffer is full: a real UART would drop too

    def _run(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
                if not ready:
                    continue
                data = os.read(self._master, 4096)
            except (OSError, TypeError, ValueError):
                return
            if not data:
                continue
            buf += data
            while True:
                i = buf.find(self.terminator)
                if i < 0:
                    break
                line = bytes(buf[:i]).strip()
                del buf[: i + 1]
                self._request(line)
            if len(buf) > 1024:
                buf.clear()

    def _request(self, line: bytes) -> None:  # pragma: no cover - overridden
        raise NotImplementedError


class JoystickEmulator(_PtyEmulator):
    """The joystick's converter board on a pseudo-terminal.

    Answers each ``R`` line with one frame of the force at the rig's current pose.

    Fault switches: ``mute`` (ignore requests), ``garbage`` (bytes sent before every frame),
    ``corrupt_next`` (that many frames with a wrong checksum), ``split`` (send each frame in
    two writes), ``corrupt_every`` (every that many-th frame with a wrong checksum),
    ``oversized_next`` (that many over-long junk lines first), ``saturate``
    (report a converter rail), ``saturate_after`` (saturate from that many-th request on),
    ``drop_next`` (ignore that many requests: lost polls, no frame and no count), ``delay_next``
    (answer that many requests ``delay_s`` s late, with the force at the request: late frames).
    ``faults_fired`` is set when any fault first acts; ``late_sent`` when a late frame is out
    (its counter in ``late_seq``).
    """

    def __init__(self, rig: SimulatedRig) -> None:
        super().__init__()
        self.rig = rig
        self.mute = False
        self.garbage = b""
        self.corrupt_next = 0
        self.corrupt_every: int | None = None
        self.split = False
        self.oversized_next = 0
        self.saturate = False
        self.saturate_after: int | None = None
        self.drop_next = 0
        self.delay_next = 0
        self.delay_s = 0.1
        self.requests = 0
        self.frames_sent = 0
        self.faults_fired = threading.Event()
        self.late_sent = threading.Event()
        self.late_seq: int | None = None  # counter of the last frame sent late
        self._seq = 0

    @property
    def last_seq(self) -> int:
        """Counter of the last frame sent."""
        return (self._seq - 1) % 65536

    def _request(self, line: bytes) -> None:
        if line != b"R":
            return
        self.requests += 1
        if self.mute or self.drop_next > 0:
            self.drop_next = max(self.drop_next - 1, 0)
            self.faults_fired.set()
            return
        out = bytearray()
        if self.oversized_next > 0:
            self.oversized_next -= 1
            out += b"#" * 300 + b"\r\n"
            self.faults_fired.set()
        if self.garbage:
            out += self.garbage
            self.faults_fired.set()
        corrupt = self.corrupt_next > 0
        if corrupt:
            self.corrupt_next -= 1
        if self.corrupt_every and self.requests % self.corrupt_every == 0:
            corrupt = True
        if corrupt:
            self.faults_fired.set()
        if self.saturate_after is not None and self.requests >= self.saturate_after:
            self.saturate = True
        if self.saturate:
            self.faults_fired.set()
        self.rig.advance(self.rig.timing.read_s, self._stop)
        raw = self.rig.noisy_raw(saturate=self.saturate)
        out += encode_joystick_frame(self._seq, raw[0], raw[1], corrupt=corrupt)
        self._seq = (self._seq + 1) % 65536
        self.frames_sent += 1
        late = self.delay_next > 0
        if late:
            self.delay_next -= 1
            self.late_seq = (self._seq - 1) % 65536
            self.faults_fired.set()
            self._stop.wait(self.delay_s)
        if self.split:
            half = len(out) // 2
            self._send(bytes(out[:half]))
            self._send(bytes(out[half:]))
        else:
            self._send(bytes(out))
        if late:
            self.late_sent.set()


# BH8 assumptions (see toolkit/rig/barrett.py): encoder ranges of the BH8-262.
BH8_FINGER_MAX = 17800
BH8_SPREAD_MAX = 3150
BH8_MOTORS = ("1", "2", "3", "S")


class BarrettEmulator(_PtyEmulator):
    """A BH8-262 hand in supervisory mode on a pseudo-terminal.

    Commands are lines ended by ``\\r``; every answer ends with the prompt ``"=> "``. Motor
    commands take an optional prefix of motors (``1``, ``2``, ``3``, ``S``, ``G`` = 1-3; none
    = all). Implemented: ``HI``, ``HOME``, ``C``, ``O``, ``M [pos]``, ``IC [step]``,
    ``IO [step]``, ``T``, ``FGET <prop>``, ``FSET <prop> <value>``, ``RESET``. Errors are
    answered ``ERR <code> <text>`` (an assumption; see the driver).

    Fault switch: ``delays``, a list of seconds; each command takes the next one before its
    answer (a slow hand; later commands wait behind it). ``answered`` is set after each answer.
    """

    terminator = b"\r"

    def __init__(self, echo: bool = False) -> None:
        super().__init__()
        self.echo = echo
        self.delays: list[float] = []
        self.answered = threading.Event()
        self.initialized = False
        self.props: dict[str, dict[str, int]] = {
            m: {"P": 0, "DP": 4000 if m != "S" else 1575, "DS": 2000 if m != "S" else 400,
                "MCV": 100, "MOV": 100} for m in BH8_MOTORS}
        self.commands: list[str] = []

    def _open(self) -> None:
        super()._open()
        self._send(b"\r\nBarrett Technology BH8-262 (emulated)\r\n" + BH8_PROMPT)

    @staticmethod
    def _limit(m: str) -> int:
        return BH8_SPREAD_MAX if m == "S" else BH8_FINGER_MAX

    def _request(self, line: bytes) -> None:
        text = line.decode("ascii", "replace").strip().upper()
        self.commands.append(text)
        body = self._execute(text) if text else ""
        out = (text + "\r\n" if self.echo else "") + (body + "\r\n" if body else "")
        if self.delays:
            self._stop.wait(self.delays.pop(0))
        self._send(out.encode() + BH8_PROMPT)
        self.answered.set()

    def _execute(self, text: str) -> str:
        i = 0
        while i < len(text) and text[i] in "123SG":
            i += 1
        prefix, rest = text[:i], text[i:].split()
        if not rest:
            return "ERR 1 no command"
        motors = sorted({m for c in prefix for m in (("1", "2", "3") if c == "G" else (c,))},
                        key=BH8_MOTORS.index) or list(BH8_MOTORS)
        cmd, args = rest[0], rest[1:]
        if cmd == "RESET":
            self.initialized = False
            return ""
        if cmd == "HI":
            self.initialized = True
            for m in motors:
                self.props[m]["P"] = 0
            return ""
        if cmd == "FGET":
            if len(args) != 1 or args[0] not in self.props["1"]:
                return "ERR 3 unknown property"
            return " ".join(str(self.props[m][args[0]]) for m in motors)
        if cmd == "FSET":
            if len(args) != 2 or args[0] not in self.props["1"]:
                return "ERR 3 unknown property"
            try:
                v = int(args[1])
            except ValueError:
                return "ERR 4 bad value"
            for m in motors:
                self.props[m][args[0]] = v
            return ""
        if cmd not in ("HOME", "C", "O", "M", "IC", "IO", "T"):
            return f"ERR 2 unknown command {cmd}"
        if not self.initialized:
            return "ERR 5 hand not initialized (send HI)"
        try:
            val = int(args[0]) if args else None
        except ValueError:
            return "ERR 4 bad value"
        for m in motors:
            p = self.props[m]
            top = self._limit(m)
            if cmd in ("HOME", "O"):
                p["P"] = 0
            elif cmd == "C":
                p["P"] = top
            elif cmd == "M":
                p["P"] = int(np.clip(p["DP"] if val is None else val, 0, top))
            elif cmd == "IC":
                p["P"] = int(np.clip(p["P"] + (p["DS"] if val is None else val), 0, top))
            elif cmd == "IO":
                p["P"] = int(np.clip(p["P"] - (p["DS"] if val is None else val), 0, top))
        return ""
