"""Barrett BH8 driver against the supervisory-mode emulator on a pseudo-terminal."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.rig.barrett import BarrettHand, finger_sensor_mount
from toolkit.rig.emulators import BH8_FINGER_MAX, BarrettEmulator
from toolkit.rig.errors import CommandRejected, ConnectionLost, RigTimeout
from toolkit.rig.joystick import SensorMount


@pytest.fixture(params=[False, True], ids=["no-echo", "echo"])
def hand(request):
    with BarrettEmulator(echo=request.param) as emu, BarrettHand(emu.url, timeout=0.5) as h:
        yield h, emu


def test_commands_before_hi_are_rejected_then_work(hand):
    h, emu = hand
    with pytest.raises(CommandRejected, match="not initialized") as info:
        h.move("2", 1000)
    assert info.value.code == 5
    h.initialize()
    h.move("2", 9000)
    assert h.position("2") == 9000
    assert h.positions() == {"1": 0, "2": 9000, "3": 0, "S": 0}
    assert emu.commands[-1] == "FGET P" and "2M 9000" in emu.commands


def test_angles_map_linearly_to_counts(hand):
    h, _ = hand
    h.initialize()
    assert h.set_angle("1", 70.0) == round(70.0 / 140.0 * BH8_FINGER_MAX)
    assert h.angle("1") == pytest.approx(70.0, abs=0.01)
    assert h.set_angle("S", 90.0) == 1575
    h.close_fingers()
    assert h.position("3") == BH8_FINGER_MAX
    h.open_fingers()
    assert h.position("3") == 0
    h.terminate()


def test_host_side_range_and_motor_checks(hand):
    h, emu = hand
    n = len(emu.commands)
    with pytest.raises(ValueError, match="outside"):
        h.move("1", BH8_FINGER_MAX + 1)
    with pytest.raises(ValueError, match="motor"):
        h.position("4")
    assert len(emu.commands) == n


def test_unknown_property_is_rejected(hand):
    h, _ = hand
    with pytest.raises(CommandRejected, match="unknown property"):
        h.command("1FGET XYZ")


def test_silent_or_unplugged_hand():
    emu = BarrettEmulator().start()
    h = BarrettHand(emu.url, timeout=0.2).open()
    try:
        emu.hang_up()
        with pytest.raises((ConnectionLost, RigTimeout)):
            h.command("FGET P")
    finally:
        h.close()
        emu.stop()


def test_finger_angle_orients_the_pin_and_the_sensing_axes(hand):
    h, _ = hand
    h.initialize()
    h.set_angle("3", 90.0)
    base = SensorMount(pin_offset_mm=(0.0, 0.0, -60.0))
    joint = np.array([0.0, 0.0, -20.0])
    m = finger_sensor_mount(base, joint, [0.0, 1.0, 0.0], h.angle("3"))
    # 90 deg about +y through the joint: the pin (40 mm below the joint) swings to -x
    assert np.allclose(m.pin_offset_mm, [-40.0, 0.0, -20.0], atol=0.01)
    assert np.allclose(m.axes, [[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]], atol=2e-4)
    assert finger_sensor_mount(base, joint, [0, 1, 0], 0.0) == base


@pytest.mark.parametrize("echo", [False, True], ids=["no-echo", "echo"])
def test_late_answer_is_never_handed_to_the_next_command(echo):
    """Issue 15: after position('1') timed out, position('2') returned motor 1's value."""
    with BarrettEmulator(echo=echo) as emu, BarrettHand(emu.url, timeout=0.1) as h:
        emu.props["1"]["P"], emu.props["2"]["P"] = 100, 200
        emu.answered.clear()
        emu.delays = [0.3, 0.05]  # the first answer comes late; the next one a little later
        with pytest.raises(RigTimeout):
            h.position("1")
        assert emu.answered.wait(2.0)  # motor 1's late answer is now waiting on the port
        h.timeout = 1.0
        assert h.position("2") == 200
        assert h.late_answers == 1
        assert h.position("1") == 100 and h.positions() == {"1": 100, "2": 200, "3": 0, "S": 0}


def test_port_failure_of_any_kind_is_a_rig_error(monkeypatch):
    import termios

    import serial.serialposix

    def unplugged(self):
        raise termios.error(5, "Input/output error")

    with BarrettEmulator() as emu:
        monkeypatch.setattr(serial.serialposix.Serial, "reset_input_buffer", unplugged)
        with pytest.raises(ConnectionLost, match="BH8 open failed: error: .*Input/output error"):
            BarrettHand(emu.url, timeout=0.2).open()
