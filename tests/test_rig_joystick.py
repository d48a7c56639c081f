"""Joystick calibration and geometry (pure), and the driver on the pseudo-terminal emulator."""

from __future__ import annotations

import numpy as np
import pytest

from _rig_helpers import TOP, sphere_bench  # noqa: F401  (fixture)
from toolkit.rig.adept import Pose
from toolkit.rig.errors import ConnectionLost, ProtocolError, RigTimeout
from toolkit.rig.joystick import JoystickCalibration, JoystickSensor, SensorMount


def test_calibration_zero_gain_and_sign():
    cal = JoystickCalibration(zero=(500.0, 520.0), counts_per_newton=(100.0, 50.0), sign=(1, -1))
    assert np.allclose(cal.to_force((500, 520)), [0.0, 0.0])
    assert np.allclose(cal.to_force((650, 470)), [1.5, 1.0])
    assert cal.to_raw(np.array([1.5, 1.0])) == (650, 470)
    assert cal.to_raw(np.array([100.0, -100.0])) == (1023, 1023)  # clipped at the rails


@pytest.mark.parametrize("kwargs, message", [({"counts_per_newton": (0.0, 1.0)}, "positive"),
                                             ({"sign": (1, 2)}, "sign")])
def test_calibration_rejects_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        JoystickCalibration(**kwargs)


def test_mount_geometry_contact_point_with_yaw_and_beam_bending():
    mount = SensorMount(pin_offset_mm=(10.0, 0.0, -60.0), compliance_mm_per_n=0.1)
    pose = Pose(300.0, 0.0, 100.0, 90.0)
    assert np.allclose(mount.tip_at_rest(pose), [300.0, 10.0, 40.0])
    assert np.allclose(mount.axes_world(pose), [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    # 2 N upward on the pin: the beam bends up by 0.2 mm; 1 N along tool x (world y): +0.1 mm
    assert np.allclose(mount.contact_point(pose, np.array([1.0, 2.0])), [300.0, 10.1, 40.2])
    back = mount.flange_for_tip(mount.tip_at_rest(pose), 90.0)
    assert np.allclose(back.position, pose.position)


def test_mount_rejects_non_orthonormal_axes():
    with pytest.raises(ValueError, match="orthonormal"):
        SensorMount(axes=((1.0, 0.0, 0.0), (1.0, 0.0, 0.0)))


def _press(bench, depth_mm):
    """Put the undeflected pin tip ``depth_mm`` below the sphere top."""
    mount = bench.rig.mount
    bench.robot.move_to(mount.flange_for_tip(TOP - [0, 0, depth_mm], 0.0), 20.0)


def test_force_is_stiffness_times_penetration_with_beam_in_series(sphere_bench):
    b = sphere_bench
    _press(b, -1.0)  # 1 mm above: no contact
    assert np.allclose(b.sensor.read().force_n, 0.0)
    _press(b, 0.1)
    r = b.sensor.read()
    k, c = b.rig.stiffness_n_per_mm, b.rig.mount.compliance_mm_per_n
    expected = k * 0.1 / (1.0 + c * k)  # object and beam springs in series
    assert r.force_n[0] == pytest.approx(0.0, abs=0.011)
    assert r.force_n[1] == pytest.approx(expected, abs=0.011)  # 0.01 N count resolution
    assert not r.saturated


def test_garbage_partial_and_corrupt_frames_are_survived_and_counted(sphere_bench):
    b = sphere_bench
    _press(b, 0.05)
    clean = b.sensor.read().force_n
    b.joy_emu.garbage = b"\x00\xfe noise \r\n#junk"
    b.joy_emu.split = True
    b.joy_emu.corrupt_next = 2
    b.joy_emu.oversized_next = 1
    for _ in range(3):
        assert np.allclose(b.sensor.read().force_n, clean)
    st = b.sensor.stats
    assert st.checksum_errors == 2 and st.garbage_lines >= 1 and st.oversized >= 1
    assert b.joy_emu.faults_fired.is_set()


def test_only_corrupt_frames_is_a_protocol_error(sphere_bench):
    b = sphere_bench
    b.joy_emu.corrupt_next = 100
    with pytest.raises(ProtocolError, match="bad frames"):
        b.sensor.read()
    assert b.sensor.stats.checksum_errors == b.sensor.retries


def test_silent_sensor_is_a_timeout(sphere_bench):
    b = sphere_bench
    b.joy_emu.mute = True
    with pytest.raises(RigTimeout, match="no joystick frame"):
        b.sensor.read()
    assert b.joy_emu.faults_fired.is_set()


def test_saturation_is_flagged(sphere_bench):
    b = sphere_bench
    b.joy_emu.saturate = True
    assert b.sensor.read().saturated
    b.joy_emu.saturate = False
    _press(b, 1.0)  # about 14 N: beyond the converter's range and the rated force
    r = b.sensor.read()
    assert r.saturated and max(r.raw) == 1023


def test_unplugged_sensor_raises_connection_lost(sphere_bench):
    b = sphere_bench
    b.joy_emu.hang_up()
    with pytest.raises(ConnectionLost):
        b.sensor.read()


def test_sensor_constructor_does_not_open():
    s = JoystickSensor("/dev/does-not-exist?baudrate=115200")
    assert not s.is_open
    with pytest.raises(ConnectionLost, match="cannot open"):
        s.open()
