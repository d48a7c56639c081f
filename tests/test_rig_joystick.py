"""Joystick calibration and geometry (pure), and the driver on the pseudo-terminal emulator."""

from __future__ import annotations

import numpy as np
import pytest

from _rig_helpers import UnpluggedPort as _UnpluggedPort

from _rig_helpers import TOP, sphere_bench  # noqa: F401  (fixture)
from toolkit.rig.adept import Pose

from toolkit.rig.emulators import JoystickEmulator, SimulatedRig
from toolkit.rig.errors import CalibrationRefused, ConnectionLost, ProtocolError, RigError, RigTimeout
from toolkit.rig.joystick import JoystickCalibration, JoystickSensor, SensorMount
from toolkit.rig.world import AnalyticWorld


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
    with pytest.raises(RigTimeout, match="no current joystick frame"):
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




def test_unplugged_between_two_reads_is_a_rig_error_not_termios(sphere_bench):
    """Issue 15: a termios.error (no OSError) escaped the driver; now it is ConnectionLost."""
    b = sphere_bench
    b.sensor.read()
    b.sensor.transport._ser = _UnpluggedPort(b.sensor.transport._ser)
    with pytest.raises(ConnectionLost, match="joystick read failed: error: .*Input/output error"):
        b.sensor.read()


def test_one_lost_poll_is_retried_within_the_budget(sphere_bench):
    b = sphere_bench
    _press(b, 0.05)
    b.joy_emu.drop_next = 1  # the request never reaches the converter
    r = b.sensor.read()
    assert r.magnitude > 0.3 and b.sensor.lost_polls == 1
    assert r.seq == b.joy_emu.last_seq


def test_a_lost_frame_is_retried_and_the_count_follows(sphere_bench):
    b = sphere_bench
    b.sensor.read()
    b.joy_emu.corrupt_next = 1  # a frame the host cannot use: asked for again at once
    b.joy_emu.drop_next = 0
    r = b.sensor.read()
    assert r.seq == b.joy_emu.last_seq and b.sensor.stale_frames == 0


def test_late_frame_within_a_reading_is_discarded(sphere_bench):
    """The frame of a timed-out poll arrives during the retry: the retry's own frame is taken."""
    b = sphere_bench
    b.sensor.read()
    b.joy_emu.delay_next, b.joy_emu.delay_s = 1, 0.15  # poll_timeout is 0.1 s
    r = b.sensor.read()
    assert b.joy_emu.late_sent.is_set()
    assert b.sensor.stale_frames >= 1 and b.sensor.lost_polls >= 1
    assert r.seq == b.joy_emu.last_seq  # the answer to the last poll, not the 0.15 s old one


def test_late_frame_of_a_failed_reading_is_not_taken_by_the_next():
    """A reading gives up; its frame arrives during the next reading and must not be used."""
    rig = SimulatedRig(AnalyticWorld(_sphere()), stiffness_n_per_mm=50.0)
    with JoystickEmulator(rig) as emu:
        s = JoystickSensor(emu.url, calibration=rig.calibration, timeout=1.0, poll_timeout=0.05).open()
        try:
            s.read()
            emu.delay_next, emu.delay_s = 1, 0.3
            s.timeout = 0.05  # one poll: it gives up long before the late frame
            with pytest.raises(RigTimeout):
                s.read()
            s.timeout = 1.0  # polls of 0.05 s until the late frame and the current one come
            r = s.read()  # the late frame lands in this reading's wait
            assert emu.late_sent.is_set()
            # a frame of this reading's own polls, after the late one (the emulator's record of
            # its counter: computed here from the last one sent, it was one off whenever the
            # emulator had already taken that poll). Not necessarily the last frame sent: on a
            # loaded machine the emulator still answers this reading's queued polls after it.
            newer = (r.seq - emu.late_seq) % 65536
            assert 0 < newer <= (emu.last_seq - emu.late_seq) % 65536
            assert s.stale_frames >= 1
        finally:
            s.close()


def _sphere():
    from _rig_helpers import sphere_surface

    return sphere_surface()


def test_tare_finds_the_zero_offset_and_removes_it(sphere_bench):
    b = sphere_bench
    b.rig.calibration = JoystickCalibration(zero=(530.0, 490.0))  # the converter drifted
    b.sensor.calibration = JoystickCalibration()  # the host still believes 512, 512
    _press(b, -2.0)  # pin free
    assert np.allclose(b.sensor.read().force_n, [0.18, -0.22])
    offsets = b.sensor.tare(samples=10)
    assert np.allclose(offsets, (0.18, -0.22)) and b.sensor.calibration.zero == (530.0, 490.0)
    assert np.allclose(b.sensor.read().force_n, 0.0)


def test_calibrate_axis_sets_the_gain_from_a_known_load(sphere_bench):
    b = sphere_bench
    b.rig.calibration = JoystickCalibration(counts_per_newton=(100.0, 80.0))
    b.sensor.calibration = JoystickCalibration()
    _press(b, -2.0)
    b.sensor.tare(samples=5)
    _press(b, 0.1)
    b.sensor.read()
    known = float(b.rig.last_force_n[1])  # the load the emulated pin really carries, N
    gain = b.sensor.calibrate_axis(1, known, samples=5)
    assert gain == pytest.approx(80.0, rel=0.01)
    assert b.sensor.calibration.counts_per_newton[0] == 100.0
    assert b.sensor.read().force_n[1] == pytest.approx(known, rel=0.01)


def test_tare_refuses_contact_noise_and_bad_arguments(sphere_bench):
    b = sphere_bench
    _press(b, 0.2)  # resting on the object: about 2.8 N
    with pytest.raises(CalibrationRefused, match="in contact"):
        b.sensor.tare(samples=5)
    _press(b, -2.0)
    b.rig.noise_n = 0.2
    with pytest.raises(CalibrationRefused, match=r"spread .* more than 0.05 N"):
        b.sensor.tare(samples=10)
    assert b.sensor.calibration.zero == (512.0, 512.0)  # left as it was
    with pytest.raises(ValueError, match="samples must be an integer >= 2"):
        b.sensor.tare(samples=1)
    with pytest.raises(ValueError, match="axis must be 0 or 1"):
        b.sensor.calibrate_axis(2, 1.0)
    assert issubclass(CalibrationRefused, RigError)
