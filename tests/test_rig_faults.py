"""Issue 15, part 2: every fault of every device ends in a RigError, the pin retracted and the
arm stopped, the data so far kept (in the result and in the contact log)."""

from __future__ import annotations

import termios

import numpy as np
import pytest

from _rig_helpers import UnpluggedPort as _UnpluggedPort
import serial

from _rig_helpers import TOP, sphere_bench  # noqa: F401  (fixture)
from toolkit.geometry import sampling_planes
from toolkit.rig.adept import Workspace
from toolkit.rig.errors import CommandRejected, ConnectionLost, MissedTarget, ProtocolError, RigTimeout
from toolkit.rig.tracker import STOP_ERROR, STOP_LENGTH, ContactLog, ContourTracker, TrackerConfig, load_contact_log

APPROACH = np.array([0.0, 0.0, -1.0])
NORMALS, _, APPROACHES = sampling_planes(APPROACH, [0.0, 60.0, 120.0])
HALF, STEP = 8.0, 0.5




class _AtRead:
    """The real sensor; ``action()`` runs before its ``n``-th reading (the device fails then)."""

    def __init__(self, sensor, n, action) -> None:
        self.sensor, self.n, self.action, self.reads = sensor, n, action, 0

    def read(self):
        self.reads += 1
        if self.reads == self.n:
            self.action()
        return self.sensor.read()


class _ArmAtMove:
    """The real arm; its ``n``-th MOVE raises ``exc`` (a Robot whose link fails with an OS error)."""

    def __init__(self, robot, n, exc) -> None:
        self.robot, self.n, self.exc, self.moves = robot, n, exc, 0

    @property
    def last_pose(self):
        return self.robot.last_pose

    def where(self):
        return self.robot.where()

    def move_to(self, pose, speed):
        self.moves += 1
        if self.moves == self.n:
            raise self.exc
        return self.robot.move_to(pose, speed)

    def stop(self):
        self.robot.stop()


def _track(bench, tmp_path, robot=None, sensor=None, **cfg):
    log = ContactLog(tmp_path / "contacts.jsonl")
    tr = ContourTracker(robot or bench.robot, sensor or bench.sensor, bench.rig.mount, TrackerConfig(**cfg), log=log)
    r = tr.track_curve(TOP, NORMALS[0], APPROACHES[0], HALF, STEP, name="c0")
    log.close()
    return r


def _assert_safe_end(bench, r, tmp_path, error_type, match):
    """Stopped for the fault, named; the pin off the surface, the arm STOPPED; contacts kept."""
    assert r.stop_reason == STOP_ERROR and isinstance(r.error, error_type), (r.stop_reason, r.error)
    assert match in str(r.error)
    assert r.retracted and np.allclose(bench.rig.contact()[0], 0.0)  # the pin is off the surface
    assert bench.adept_emu.state == "STOPPED"
    assert r.n_contacts > 5
    assert np.array_equal(load_contact_log(tmp_path / "contacts.jsonl")["c0"].points, r.curve.points)


def test_joystick_unplugged_with_termios_error_mid_curve(sphere_bench, tmp_path):
    b = sphere_bench

    def unplug():
        b.sensor.transport._ser = _UnpluggedPort(b.sensor.transport._ser)

    r = _track(b, tmp_path, sensor=_AtRead(b.sensor, 55, unplug))
    _assert_safe_end(b, r, tmp_path, ConnectionLost, "Input/output error")


def test_joystick_pseudo_terminal_hung_up_mid_curve(sphere_bench, tmp_path):
    b = sphere_bench
    r = _track(b, tmp_path, sensor=_AtRead(b.sensor, 55, b.joy_emu.hang_up))
    _assert_safe_end(b, r, tmp_path, ConnectionLost, "read failed")


@pytest.mark.parametrize("exc, error_type, match", [
    (OSError(104, "Connection reset by peer"), ConnectionLost, "Connection reset by peer"),
    (termios.error(5, "Input/output error"), ConnectionLost, "Input/output error"),
    (serial.SerialException("device disconnected"), ConnectionLost, "device disconnected"),
    (RigTimeout("no reply to MOVE"), RigTimeout, "no reply to MOVE"),
    (ProtocolError("bad reply to MOVE: garbage"), ProtocolError, "garbage"),
], ids=["OSError", "termios", "SerialException", "timeout", "garbage"])
def test_arm_failing_mid_curve_in_any_way(sphere_bench, tmp_path, exc, error_type, match):
    """The arm's link fails once (the controller still answers): retract, STOP, keep the data."""
    b = sphere_bench
    r = _track(b, tmp_path, robot=_ArmAtMove(b.robot, 55, exc))
    _assert_safe_end(b, r, tmp_path, error_type, match)


def test_controller_refusing_a_move_mid_curve(sphere_bench, tmp_path):
    b = sphere_bench
    b.adept_emu.workspace = Workspace(r_max_mm=TOP[0] + 3.0)  # the controller's limits are tighter
    r = _track(b, tmp_path)
    _assert_safe_end(b, r, tmp_path, CommandRejected, "device error 10")


def test_pose_reported_off_the_target_is_a_fault(sphere_bench, tmp_path):
    """Issue 15: a controller reporting a pose 5 mm off the target was accepted silently."""
    b = sphere_bench

    def off():
        b.adept_emu.pose_error_mm = 5.0

    r = _track(b, tmp_path, sensor=_AtRead(b.sensor, 55, off))
    _assert_safe_end(b, r, tmp_path, MissedTarget, "5.000 mm off, beyond the arrival tolerance 0.1 mm")
    assert "after a MOVE to Pose(" in str(r.error) and "the arm reports Pose(x=" in str(r.error)


def test_pose_within_the_tolerance_is_accepted(sphere_bench, tmp_path):
    b = sphere_bench
    b.adept_emu.pose_error_mm = 0.05
    r = _track(b, tmp_path)
    assert r.stop_reason == STOP_LENGTH


def test_one_lost_joystick_poll_does_not_end_the_curve(sphere_bench, tmp_path):
    """Issue 15: a single timed-out poll ended the curve; now it is retried within the budget."""
    b = sphere_bench

    def lose_one():
        b.joy_emu.drop_next = 1

    r = _track(b, tmp_path, sensor=_AtRead(b.sensor, 55, lose_one))
    assert r.stop_reason == STOP_LENGTH and b.sensor.lost_polls >= 1


def test_arrival_tolerance_must_be_positive(sphere_bench):
    with pytest.raises(ValueError, match="arrival_tolerance_mm must be > 0 mm, got 0.0"):
        ContourTracker(sphere_bench.robot, sphere_bench.sensor, arrival_tolerance_mm=0.0)
