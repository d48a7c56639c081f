"""Protective stop during a move (issue 15): protocol v2's STOP mid-MOVE, the force monitor on
a rigid step, the controller's watchdog, and the Adept driver shared by two threads.

The mid-move cases run the emulators in real time (a STOP can only land in a move that takes
time); their bounds are generous for two loaded cores. The overshoot target itself is
measured in ``benchmarks/bench_protective_stop.py``.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from _rig_helpers import Bench, BoxWorld, UnionWorld
from toolkit.analytic import Sphere
from toolkit.geometry import sampling_planes
from toolkit.rig.adept import AdeptCobra, MoveInterrupted, Pose
from toolkit.rig.emulators import E_STOPPED, E_STOPPED_DURING_MOVE, E_WATCHDOG, AdeptEmulator, SimulatedRig
from toolkit.rig.tracker import STOP_FORCE_LIMIT, ContourTracker, TrackerConfig
from toolkit.rig.world import AnalyticWorld

HOME = Pose(300.0, 0.0, 150.0, 0.0)
FAR = Pose(300.0, 60.0, 150.0, 0.0)  # 60 mm: 3 s at 20 mm/s


def free_rig(**kw) -> SimulatedRig:
    """Nothing to touch near the moves (a small sphere at the origin)."""
    return SimulatedRig(AnalyticWorld(Sphere(5.0)), **kw)


class Raw:
    """A bare TCP client speaking the wire format, for exact replies."""

    def __init__(self, url: str) -> None:
        host, port = url.removeprefix("tcp://").split(":")
        self.sock = socket.create_connection((host, int(port)), timeout=5.0)
        self.buf = b""

    def send(self, line: str) -> None:
        self.sock.sendall(line.encode() + b"\r\n")

    def line(self, timeout: float = 5.0) -> str:
        self.sock.settimeout(timeout)
        while b"\n" not in self.buf:
            data = self.sock.recv(4096)
            if not data:
                return ""
            self.buf += data
        out, self.buf = self.buf.split(b"\n", 1)
        return out.decode().strip()

    def ask(self, line: str) -> str:
        self.send(line)
        return self.line()

    def close(self) -> None:
        self.sock.close()


def _wait_moving(raw: Raw, seq: int, past_mm: float = 2.0) -> tuple[int, float]:
    """Poll WHERE (answered during the move) until the arm is ``past_mm`` along y."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        reply = raw.ask(f"{seq} WHERE").split()
        assert reply[:2] == [str(seq), "OK"], reply
        seq += 1
        if float(reply[3]) > past_mm:
            return seq, float(reply[3])
    raise AssertionError("the arm never moved")


def _pose_of(fields: list[str]) -> Pose:
    return Pose(*(float(v) for v in fields[:4]))


def _same(a: Pose, b: Pose) -> bool:
    """Equal to the wire's 4 decimals."""
    return bool(np.allclose(a.fields(), b.fields(), atol=1e-4))


def test_stop_during_a_long_move_stops_short_with_the_spec_replies():
    rig = free_rig(real_time=True)
    with AdeptEmulator(rig) as emu:
        raw = Raw(emu.url)
        assert raw.ask("1 HELLO") == "1 OK TOUCHPATCH-VPLUS 2"
        raw.send("2 MOVE " + " ".join(f"{v:.4f}" for v in (*FAR.fields(), 20.0)))
        seq, y_seen = _wait_moving(raw, 3)
        assert raw.ask(f"{seq} STATUS") == f"{seq} OK MOVING 0"
        # one MOVE in flight at most; no RESET under it
        assert raw.ask(f"{seq + 1} MOVE 300 0 150 0 20").startswith(f"{seq + 1} ERR 12 ")
        assert raw.ask(f"{seq + 2} RESET").startswith(f"{seq + 2} ERR 12 ")
        seq += 2
        raw.send(f"{seq + 1} STOP")
        moved, stopped = raw.line().split(), raw.line().split()
        # the interrupted MOVE first (ERR 31 and the pose), then the STOP (OK and the same pose)
        assert moved[:3] == ["2", "ERR", str(E_STOPPED_DURING_MOVE)] and "stopped during the move" in " ".join(moved)
        assert stopped[:2] == [str(seq + 1), "OK"] and len(stopped) == 6
        pose = _pose_of(moved[3:7])
        assert pose == _pose_of(stopped[2:]) and _same(pose, rig.get_pose())
        assert y_seen <= pose.y < FAR.y - 10.0  # stopped on the way, well short of the target
        assert raw.ask(f"{seq + 2} STATUS") == f"{seq + 2} OK STOPPED {E_STOPPED_DURING_MOVE}"
        assert raw.ask(f"{seq + 3} MOVE 300 0 150 0 20").startswith(f"{seq + 3} ERR {E_STOPPED} ")
        raw.close()


def test_the_driver_stops_a_move_from_another_thread():
    rig = free_rig(real_time=True)
    with AdeptEmulator(rig) as emu, AdeptCobra(emu.url) as robot:
        outcome = {}

        def mover():
            try:
                robot.move_to(FAR, 20.0)
            except MoveInterrupted as exc:
                outcome["error"] = exc

        t = threading.Thread(target=mover)
        t.start()
        deadline = time.monotonic() + 5.0
        while robot.where().y < 2.0 and time.monotonic() < deadline:  # WHERE answers mid-move
            pass
        stopped = robot.stop()  # not queued behind the MOVE's reply
        t.join(5.0)
        exc = outcome["error"]
        assert exc.code == E_STOPPED_DURING_MOVE and exc.pose == stopped == robot.last_pose
        assert 2.0 <= stopped.y < FAR.y - 10.0 and _same(rig.get_pose(), stopped)
        assert robot.status().state == "STOPPED"


def test_the_watchdog_stops_the_arm_when_heartbeats_stop():
    rig = free_rig(real_time=True)
    with AdeptEmulator(rig) as emu:
        raw = Raw(emu.url)
        raw.ask("1 HELLO")
        assert raw.ask("2 WATCHDOG 200") == "2 OK"
        raw.send("3 MOVE " + " ".join(f"{v:.4f}" for v in (*FAR.fields(), 20.0)))
        # then silence: the host "hangs"
        assert emu.watchdog_fired.wait(3.0)
        moved = raw.line().split()
        assert moved[:3] == ["3", "ERR", str(E_WATCHDOG)] and "watchdog" in " ".join(moved)
        pose = _pose_of(moved[3:7])
        assert _same(pose, rig.get_pose()) and pose.y < FAR.y - 30.0
        assert raw.ask("4 STATUS") == f"4 OK STOPPED {E_WATCHDOG}"
        # the next command (but STATUS, RESET, STOP) is not executed: it learns why; then
        # the arm stays stopped until RESET
        nxt = raw.ask("5 WHERE").split()
        assert nxt[:3] == ["5", "ERR", str(E_WATCHDOG)] and "not executed" in " ".join(nxt)
        assert raw.ask("6 MOVE 300 0 150 0 20").startswith(f"6 ERR {E_STOPPED} ")
        assert raw.ask("7 RESET") == "7 OK" and raw.ask("8 STATUS") == "8 OK IDLE 0"
        raw.close()


def test_heartbeats_keep_a_long_move_alive():
    rig = free_rig(real_time=True)
    with AdeptEmulator(rig) as emu, AdeptCobra(emu.url, watchdog_s=0.2) as robot:
        target = Pose(300.0, 20.0, 150.0, 0.0)  # 1 s at 20 mm/s: five watchdog periods
        assert robot.move_to(target, 20.0) == target
        assert not emu.watchdog_fired.is_set() and robot.heartbeat_error is None
        beats = [line for line in emu.received if line.split()[1] == "BEAT"]
        assert len(beats) >= 10  # every 50 ms, also while the MOVE waited
        assert robot.status().state == "IDLE"


def test_the_driver_used_from_two_threads_never_mixes_replies():
    rig = free_rig()
    with AdeptEmulator(rig) as emu, AdeptCobra(emu.url) as robot:
        errors = []
        targets = [Pose(300.0 + 0.5 * i, 10.0 - 0.1 * i, 140.0, 0.0) for i in range(150)]

        def moves():
            try:
                for t in targets:
                    assert _same(robot.move_to(t, 50.0), t)
            except BaseException as exc:  # noqa: BLE001 - reported below
                errors.append(exc)

        def queries():
            try:
                for _ in range(150):
                    assert robot.status().state in ("IDLE", "MOVING")
                    p = robot.where()  # a STATUS reply here would not parse as a pose
                    assert 300.0 <= p.x <= 375.0 and p.z == 140.0 or p == HOME
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)

        threads = [threading.Thread(target=moves), threading.Thread(target=queries)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30.0)
        assert errors == [] and robot.stale_replies == 0
        assert robot.commands_sent == 2 + len(targets) + 300


# ----------------------------------------------------------------------------- the rigid step

TOP_Z = 40.0
STEP_X = 354.0  # the face of a 2 mm step, 4 mm along the curve from p
STEP_WORLD = UnionWorld(BoxWorld([300.0, -50.0, 0.0], [400.0, 50.0, TOP_Z]),
                        BoxWorld([STEP_X, -50.0, 0.0], [400.0, 50.0, TOP_Z + 2.0]))
P = np.array([350.0, 0.0, TOP_Z])
NORMALS, _, APPROACHES = sampling_planes(np.array([0.0, 0.0, -1.0]), [0.0])


def _peak_force(bench) -> float:
    """The largest true force along every executed move, N."""
    return max(bench.rig.forces_along(s, e).max() for s, e in bench.adept_emu.segments)


def test_without_the_monitor_the_step_is_hit_far_above_the_limit():
    cfg = TrackerConfig()
    with Bench(STEP_WORLD, stiffness_n_per_mm=50.0) as b:
        r = ContourTracker(b.robot, b.sensor, b.rig.mount, cfg).track_curve(P, NORMALS[0], APPROACHES[0], 8.0, 2.0)
        assert r.safety_stop and r.retracted
        assert _peak_force(b) > 8.0 * cfg.force_limit_n  # 2 mm into the step before the host reads


def test_the_monitor_trips_on_the_step_below_one_and_a_half_times_the_limit():
    cfg = TrackerConfig(speed_mm_s=5.0)  # slow enough for the bound to hold on loaded cores
    with Bench(STEP_WORLD, stiffness_n_per_mm=50.0, real_time=True) as b:
        tr = ContourTracker(b.robot, b.sensor, b.rig.mount, cfg, monitor=True)
        r = tr.track_curve(P, NORMALS[0], APPROACHES[0], 8.0, 2.0)
        assert r.stop_reason == STOP_FORCE_LIMIT and r.retracted and "during a move" in str(r.error)
        assert tr.monitor.trips == 1 and tr.safety_stops == 1
        assert _peak_force(b) < 1.5 * cfg.force_limit_n
        assert np.all(r.curve.points[:, 0] <= STEP_X + 1e-6)  # the data kept: the contacts before the step
        verbs = [line.split()[1] for line in b.adept_emu.received if line.split()[1] != "BEAT"]
        assert verbs[-4:] == ["STOP", "RESET", "MOVE", "STOP"]  # stop mid-move, retract, stop
        assert b.adept_emu.state == "STOPPED" and np.allclose(b.rig.contact()[0], 0.0)  # pin off


def test_a_sensor_fault_during_a_guarded_move_stops_then_retracts():
    with Bench(STEP_WORLD, stiffness_n_per_mm=50.0, real_time=True) as b:
        b.joy_emu.corrupt_next = 10**6  # only bad frames from now on: the monitor's read fails
        tr = ContourTracker(b.robot, b.sensor, b.rig.mount, TrackerConfig(), monitor=True)
        r = tr.track_curve(P, NORMALS[0], APPROACHES[0], 8.0, 2.0)
        assert r.stop_reason == "error" and r.retracted and b.adept_emu.state == "STOPPED"
        verbs = [line.split()[1] for line in b.adept_emu.received]
        assert verbs[-4:] == ["STOP", "RESET", "MOVE", "STOP"]


# ----------------------------------------------------------------------------- the monitor alone


class _Readings:
    """A sensor giving the scripted force magnitudes (N, along the first axis), then failing."""

    def __init__(self, forces, fail=None):
        self.forces, self.fail = list(forces), fail

    def read(self):
        from toolkit.rig.joystick import ForceReading

        if not self.forces:
            raise self.fail
        return ForceReading(np.array([self.forces.pop(0), 0.0]), (0, 0), 0, False)


class _Arm:
    def __init__(self):
        self.stops = 0

    def stop(self):
        self.stops += 1
        return HOME


def _guard_until_done(monitor):
    with monitor.guard() as watch:  # a "move" lasting until the monitor fires
        assert watch.fired.wait(5.0)
    return watch


def test_the_monitor_trips_when_the_force_will_pass_the_limit_by_the_next_reading():
    from toolkit.rig.monitor import ForceMonitor

    arm = _Arm()
    watch = _guard_until_done(ForceMonitor(arm, _Readings([1.0, 1.0, 2.0, 3.0, 9.0]), 3.5))
    # 3.0 N is below the limit, but rising 1 N a reading: 4.0 N at the next one
    assert watch.tripped.magnitude == 3.0 and watch.readings == 4 and arm.stops == 1 and watch.stopped


def test_a_sensor_fault_during_a_move_stops_the_arm():
    from toolkit.rig.errors import RigTimeout
    from toolkit.rig.monitor import ForceMonitor

    arm = _Arm()
    watch = _guard_until_done(ForceMonitor(arm, _Readings([1.0], fail=RigTimeout("unplugged")), 3.5))
    assert isinstance(watch.error, RigTimeout) and watch.tripped is None and arm.stops == 1
