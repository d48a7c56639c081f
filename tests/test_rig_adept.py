"""Adept Cobra driver against the V+ emulator on loopback TCP."""

from __future__ import annotations

import select
import socket
import threading

import numpy as np
import pytest

from _rig_helpers import sphere_bench  # noqa: F401  (fixture)
from toolkit.rig.adept import AdeptCobra, Pose, Workspace
from toolkit.rig.emulators import E_STOPPED, E_WORKSPACE, AdeptEmulator, SimulatedRig
from toolkit.rig.errors import CommandRejected, ConnectionLost, LimitViolation, ProtocolError, RigTimeout
from toolkit.rig.transport import TcpTransport
from toolkit.rig.world import AnalyticWorld
from toolkit.analytic import Sphere


def test_constructor_does_not_connect():
    robot = AdeptCobra("tcp://127.0.0.1:9")  # discard port: nothing listens, nothing is tried
    assert not robot.is_open and robot.commands_sent == 0


def test_move_where_status_stop_reset(sphere_bench):
    robot, emu = sphere_bench.robot, sphere_bench.adept_emu
    reached = robot.move_to(Pose(300.0, 50.0, 150.0, 30.0), 50.0)
    assert reached == Pose(300.0, 50.0, 150.0, 30.0)
    assert robot.where() == reached and sphere_bench.rig.get_pose() == reached
    assert robot.status().state == "IDLE"
    robot.stop()
    assert robot.status().state == "STOPPED"
    with pytest.raises(CommandRejected) as info:
        robot.move_to(Pose(310.0, 50.0, 150.0, 30.0), 50.0)
    assert info.value.code == E_STOPPED and "RESET" in str(info.value)
    robot.reset()
    assert robot.move_to(Pose(310.0, 50.0, 150.0, 30.0), 50.0).x == 310.0
    assert emu.error is None


@pytest.mark.parametrize("pose, speed, why", [
    (Pose(700.0, 0.0, 100.0, 0.0), 10.0, "radius"),
    (Pose(100.0, 0.0, 100.0, 0.0), 10.0, "radius"),
    (Pose(300.0, 0.0, 250.0, 0.0), 10.0, "z "),
    (Pose(300.0, 0.0, 100.0, 400.0), 10.0, "yaw"),
    (Pose(300.0, 0.0, 100.0, 0.0), 1000.0, "speed"),
    (Pose(300.0, 0.0, float("nan"), 0.0), 10.0, "non-finite"),
])
def test_limits_are_checked_on_the_host_and_nothing_is_sent(sphere_bench, pose, speed, why):
    robot, emu = sphere_bench.robot, sphere_bench.adept_emu
    before = list(emu.received)
    with pytest.raises(LimitViolation, match=why):
        robot.move_to(pose, speed)
    assert emu.received == before  # the controller never saw it
    assert robot.where() == sphere_bench.rig.get_pose()


def test_max_step_limit(sphere_bench):
    robot = sphere_bench.robot
    robot.workspace = Workspace(max_step_mm=5.0)
    robot.move_to(Pose.from_position(robot.where().position + [0, 0, -4.0], 0.0), 10.0)
    with pytest.raises(LimitViolation, match="step"):
        robot.move_to(Pose.from_position(robot.last_pose.position + [0, 6.0, 0], 0.0), 10.0)


def test_controller_side_limits_report_their_error_code():
    rig = SimulatedRig(AnalyticWorld(Sphere(10.0)))
    with AdeptEmulator(rig, workspace=Workspace(r_max_mm=320.0)) as emu, AdeptCobra(emu.url) as robot:
        with pytest.raises(CommandRejected) as info:
            robot.move_to(Pose(330.0, 0.0, 100.0, 0.0), 10.0)  # fine for the host, not for V+
        assert info.value.code == E_WORKSPACE and "radius" in info.value.device_message


def test_connection_drop_mid_move_raises_connection_lost(sphere_bench):
    robot, emu = sphere_bench.robot, sphere_bench.adept_emu
    emu.drop_on_move = emu.moves + 1
    with pytest.raises(ConnectionLost):
        robot.move_to(Pose(300.0, 0.0, 140.0, 0.0), 10.0)
    assert emu.dropped.is_set() and not robot.is_open


def test_silent_controller_raises_timeout(sphere_bench):
    robot, emu = sphere_bench.robot, sphere_bench.adept_emu
    emu.mute_after = emu.answered
    with pytest.raises(RigTimeout, match="no reply to WHERE"):
        robot.where()
    assert emu.muted.wait(1.0)


class ScriptedServer:
    """A one-connection TCP server answering each line with the next scripted reply."""

    def __init__(self, replies):
        self.replies = list(replies)
        self.srv = socket.socket()
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.url = f"tcp://127.0.0.1:{self.srv.getsockname()[1]}"
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        conn, _ = self.srv.accept()
        buf = b""
        with conn:
            for reply in self.replies:
                while b"\n" not in buf:
                    data = conn.recv(1024)
                    if not data:
                        return
                    buf += data
                line, buf = buf.split(b"\n", 1)
                seq = line.split()[0].decode()
                conn.sendall(reply.replace("{seq}", seq).replace("{old}", str(int(seq) - 1)).encode())
            self.done.wait(5)

    def close(self):
        self.done.set()
        self.thread.join(2)
        self.srv.close()


def test_stale_replies_are_skipped_and_counted():
    server = ScriptedServer([
        "{seq} OK TOUCHPATCH-VPLUS 2\r\n",
        "{seq} OK 300 0 100 0\r\n",
        "{old} OK 1 2 3 4\r\n{seq} OK 301 0 100 0\r\n",  # a late answer precedes the right one
    ])
    try:
        with AdeptCobra(server.url) as robot:
            assert robot.where() == Pose(301.0, 0.0, 100.0, 0.0)
            assert robot.stale_replies == 1
    finally:
        server.close()


@pytest.mark.parametrize("hello, match", [("{seq} OK SOMETHING-ELSE 1\r\n", "expected"),
                                          ("{seq} MAYBE\r\n", "bad reply")])
def test_wrong_protocol_is_a_protocol_error_and_closes(hello, match):
    server = ScriptedServer([hello])
    robot = AdeptCobra(server.url, timeout=0.5)
    try:
        with pytest.raises(ProtocolError, match=match):
            robot.open()
        assert not robot.is_open
    finally:
        server.close()


def test_pose_rotation_is_about_z():
    r = Pose(0, 0, 0, 90.0).rotation()
    assert np.allclose(r @ [1.0, 0, 0], [0, 1.0, 0]) and np.allclose(r @ [0, 0, 1.0], [0, 0, 1.0])


# ----------------------------------------------------------------------------- conformance (v2)

from test_rig_protect import Raw, free_rig  # noqa: E402


@pytest.mark.parametrize("line, reply", [
    ("7 WHERE 5", "7 ERR 21 "),            # argument counts are exact
    ("8 STATUS 1 2", "8 ERR 21 "),
    ("9 HELLO 9", "9 ERR 21 "),
    ("10 STOP now", "10 ERR 21 "),
    ("11 BEAT 1", "11 ERR 21 "),
    ("12 WATCHDOG", "12 ERR 21 "),
    ("13 MOVE 300 0 150 0", "13 ERR 21 "),
    ("14 MOVE 300 0 150 0 fast", "14 ERR 21 "),  # and their kind: decimals, no exponent
    ("15 MOVE 300 0 150 0 1e1", "15 ERR 21 "),
    ("16 MOVE 300 0 nan 0 10", "16 ERR 21 "),
    ("17 FLY", "17 ERR 20 "),              # an unknown verb keeps the line's seq
    ("0 WHERE", "0 ERR 20 "),              # seq outside 1..99999: answered with seq 0
    ("100000 WHERE", "0 ERR 20 "),
    ("-3 WHERE", "0 ERR 20 "),
    ("05 WHERE", "0 ERR 20 "),
    ("x WHERE", "0 ERR 20 "),
    ("18", "0 ERR 20 "),
    ("   19 WHERE", "19 OK 300.0000 "),    # leading spaces are ignored
    ("20   STATUS  ", "20 OK IDLE "),
    ("  21 FLY", "21 ERR 20 "),             # ... also for the error reply's seq
    (" 22 MOVE 1 2 3 4 x", "22 ERR 21 "),
    ("99999 BEAT", "99999 OK"),
])
def test_emulator_answers_as_the_spec_decides(line, reply):
    with AdeptEmulator(free_rig()) as emu:
        raw = Raw(emu.url)
        assert raw.ask(line).startswith(reply.rstrip())
        assert raw.ask("1 WHERE").startswith("1 OK ")  # the connection goes on
        raw.close()


def test_a_second_client_is_refused_and_the_first_goes_on():
    with AdeptEmulator(free_rig()) as emu:
        first = Raw(emu.url)
        assert first.ask("1 HELLO") == "1 OK TOUCHPATCH-VPLUS 2"
        second = Raw(emu.url)
        assert second.line().startswith("0 ERR 22 busy") and second.line() == ""  # then closed
        assert first.ask("2 STATUS") == "2 OK IDLE 0"
        first.close()
        second.close()


def test_a_second_driver_gets_a_clear_error():
    with AdeptEmulator(free_rig()) as emu, AdeptCobra(emu.url):
        with pytest.raises(CommandRejected) as info:
            AdeptCobra(emu.url, timeout=1.0).open()
        assert info.value.code == 22


class _ReplyFirst(TcpTransport):
    """A TCP transport whose ``open`` returns only once the controller's first bytes are in."""

    def open(self) -> None:
        super().open()
        assert select.select([self._sock], [], [], 2.0)[0], "the emulator sent nothing within 2 s"


def test_a_refusal_already_received_when_the_driver_opens_is_read_not_discarded():
    # the second driver's connection is refused with "0 ERR 22 busy" before its HELLO goes out;
    # under load that line can be in before open() goes on (it was discarded, and open() failed
    # with "connection closed by the peer")
    with AdeptEmulator(free_rig()) as emu, AdeptCobra(emu.url):
        host, port = emu.url.removeprefix("tcp://").rsplit(":", 1)
        second = AdeptCobra(_ReplyFirst(emu.url, host, int(port), timeout=1.0), timeout=1.0)
        with pytest.raises(CommandRejected, match="busy") as info:
            second.open()
        assert info.value.code == 22


def test_stopped_outlives_a_reconnect():
    with AdeptEmulator(free_rig()) as emu:
        with AdeptCobra(emu.url) as robot:
            robot.stop()
        assert emu.client_gone.wait(2.0)
        with AdeptCobra(emu.url) as robot:
            assert robot.status().state == "STOPPED"
            with pytest.raises(CommandRejected) as info:
                robot.move_to(Pose(300.0, 0.0, 140.0, 0.0), 20.0)
            assert info.value.code == E_STOPPED
            robot.reset()
            assert robot.move_to(Pose(300.0, 0.0, 140.0, 0.0), 20.0).z == 140.0


def test_a_client_gone_mid_move_leaves_the_arm_stopped():
    rig = free_rig(real_time=True)
    with AdeptEmulator(rig) as emu:
        raw = Raw(emu.url)
        raw.ask("1 HELLO")
        raw.send("2 MOVE 300 60 150 0 20")
        raw.ask("3 WHERE")
        raw.close()
        assert emu.client_gone.wait(2.0)
        assert emu.state == "STOPPED" and rig.get_pose().y < 50.0
