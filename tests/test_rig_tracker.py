"""The contour tracker through the real drivers and transports, against the emulators.

Every fault ends in a safe stop with a clear error, and the contacts captured so far are kept
(in the result and in the incremental log).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from _rig_helpers import CENTRE, RADIUS, TOP, Bench, BoxWorld, sphere_bench, sphere_surface  # noqa: F401
from toolkit.analytic import section_curve
from toolkit.curves import DataCurve
from toolkit.geometry import sampling_planes
from toolkit.rig.adept import Workspace
from toolkit.rig.emulators import SimulatedRig
from toolkit.rig.errors import ConnectionLost, ForceLimit, LimitViolation, ProtocolError, RigTimeout
from toolkit.rig.framing import parse_adept_command
from toolkit.rig.tracker import (
    STOP_CONTACT_LOST,
    STOP_ERROR,
    STOP_FORCE_LIMIT,
    STOP_LENGTH,
    STOP_NO_CONTACT,
    STOP_SATURATION,
    ContactLog,
    ContourTracker,
    TrackerConfig,
    TrackingAborted,
    best_yaw,
    load_contact_log,
    tangent_from_contacts,
)
from toolkit.rig.world import AnalyticWorld

APPROACH = np.array([0.0, 0.0, -1.0])
NORMALS, _, APPROACHES = sampling_planes(APPROACH, [0.0, 60.0, 120.0])
HALF = 8.0
STEP = 0.5


def _tracker(bench, tmp_path=None, **cfg):
    log = ContactLog(tmp_path / "contacts.jsonl") if tmp_path is not None else None
    return ContourTracker(bench.robot, bench.sensor, bench.rig.mount, TrackerConfig(**cfg), log=log)


def _track(bench, tmp_path=None, plane=0, reference=TOP, **cfg):
    tr = _tracker(bench, tmp_path, **cfg)
    return tr, tr.track_curve(reference, NORMALS[plane], APPROACHES[plane], HALF, STEP, name=f"c{plane}")


def _assert_on_sphere(points, bench, cfg=TrackerConfig(), force_error=0.2):
    """Contacts lie inside the surface by force / stiffness, no deeper, no shallower."""
    dist = np.linalg.norm(points - CENTRE, axis=1) - RADIUS
    bound = (cfg.force_n + force_error) / bench.rig.stiffness_n_per_mm
    assert np.all(dist <= 1e-3) and np.all(dist >= -bound - 1e-3), (dist.min(), dist.max())


# ----------------------------------------------------------------------------- geometry helpers


def test_best_yaw_puts_the_sensing_axes_in_a_vertical_plane(sphere_bench):
    mount = sphere_bench.rig.mount
    for n in NORMALS:
        yaw = best_yaw(mount, n)
        from toolkit.rig.adept import Pose

        assert np.allclose(mount.axes_world(Pose(0, 0, 0, yaw)) @ n, 0.0, atol=2e-3)
        assert -90.0 <= yaw <= 90.0


def test_tangent_from_contacts_on_a_circle_is_exact_for_its_quadratic_fit():
    phi = np.linspace(0.2, 0.5, 6)
    pts = np.column_stack([10 * np.cos(phi), np.zeros(6), 10 * np.sin(phi)])
    t = tangent_from_contacts(pts, np.array([0.0, 1.0, 0.0]), np.array([-1.0, 0.0, 1.0]))
    true = np.array([-np.sin(0.5), 0.0, np.cos(0.5)])
    assert np.degrees(np.arccos(t @ true)) < 0.5
    assert tangent_from_contacts(pts[:1], np.array([0.0, 1.0, 0.0]), true) is None


def test_config_rejects_inconsistent_thresholds():
    with pytest.raises(ValueError, match="force_limit_n"):
        TrackerConfig(force_n=2.0, force_limit_n=1.5)


def test_config_rejects_a_bad_tangent_window():
    with pytest.raises(ValueError, match="tangent_min_points an integer >= 3, got 2"):
        TrackerConfig(tangent_min_points=2)
    with pytest.raises(ValueError, match=r"0 < tangent_start_mm <= tangent_window_mm, got 3.0, 2.0"):
        TrackerConfig(tangent_start_mm=3.0, tangent_window_mm=2.0)
    with pytest.raises(ValueError, match="tangent_start_mm"):
        TrackerConfig(tangent_start_mm=0.0)


# ----------------------------------------------------------------------------- normal tracking


def test_tracked_curve_follows_the_exact_section_within_the_force_error(sphere_bench, tmp_path):
    tr, r = _track(sphere_bench, tmp_path)
    assert r.stop_reason == STOP_LENGTH and r.complete and r.error is None
    pts = r.curve.points
    _assert_on_sphere(pts, sphere_bench)
    assert np.max(np.abs((pts - TOP) @ NORMALS[0])) < 1e-3  # stays in the sampling plane
    t = np.cross(NORMALS[0], APPROACHES[0])
    s = (pts - TOP) @ t
    assert s[0] <= -HALF and s[-1] >= HALF and np.all(np.diff(s) > 0)  # ordered, full length
    assert len(pts) == pytest.approx(2 * HALF / STEP, rel=0.15)
    # 0.21 N at the start of a half (0.198 N before the friction-aware start-up): until the
    # contacts span tangent_start_mm the normal lags by the first step's turn, which the
    # start-up takes for friction (there is none here)
    assert np.max(np.abs(r.force_errors_n)) < 0.25
    assert np.allclose(r.forces_n, 1.0, atol=0.25)
    # the same curve, exactly: distance to the exact section in the plane
    exact = section_curve(sphere_surface(), TOP, NORMALS[0], APPROACHES[0], HALF + 1, 400)
    d = np.min(np.linalg.norm(pts[:, None] - exact.points[None], axis=2), axis=1)
    assert d.max() < 0.06


def test_contacts_are_written_incrementally_and_reload_to_the_same_curve(sphere_bench, tmp_path):
    tr, r = _track(sphere_bench, tmp_path)
    tr.log.close()
    curves = load_contact_log(tmp_path / "contacts.jsonl")
    assert np.array_equal(curves["c0"].points, r.curve.points)
    # a process killed mid-write leaves a partial last line: it is ignored, nothing else lost
    with open(tmp_path / "contacts.jsonl", "a") as f:
        f.write('{"type": "contact", "curve": "c0", "half": 1, "i": 99, "point_mm": [1, 2')
    assert len(load_contact_log(tmp_path / "contacts.jsonl")["c0"]) == len(r.curve)


def test_three_tracked_curves_give_the_sphere_curvature(sphere_bench):
    from toolkit.estimate import estimate_curvature

    tr = _tracker(sphere_bench)
    curves = tr.trace(TOP, [_P(n, a, f"c{i}") for i, (n, a) in enumerate(zip(NORMALS, APPROACHES))], HALF, STEP)
    assert all(isinstance(c, DataCurve) for c in curves) and len(curves) == 3
    est = estimate_curvature(curves, TOP)
    # contacts sit force/stiffness inside: the tracked sphere is 0.02 mm smaller
    assert est.k1 == pytest.approx(-1 / RADIUS, rel=0.02) and est.k2 == pytest.approx(-1 / RADIUS, rel=0.02)
    assert np.degrees(np.arccos(est.normal @ [0, 0, 1.0])) < 0.5
    assert tr.safety_stops == 0


class _P:
    def __init__(self, normal, approach, name):
        self.normal, self.approach, self.name = normal, approach, name


def test_tracker_implements_the_touch_sensor_protocol(sphere_bench):
    from toolkit.sensing import TouchSensor

    tr = _tracker(sphere_bench)
    assert isinstance(tr, TouchSensor)
    hit = tr.snap_to_surface(TOP + [3.0, 2.0, 1.0], APPROACH)
    assert abs(np.linalg.norm(hit - CENTRE) - RADIUS) < 0.05
    curve = tr.sense(TOP, NORMALS[1], APPROACHES[1], HALF, STEP, name="one")
    assert isinstance(curve, DataCurve) and curve.name == "one"


def test_noisy_force_still_tracks(tmp_path):
    with Bench(AnalyticWorld(sphere_surface()), stiffness_n_per_mm=50.0, noise_n=0.03, seed=3) as b:
        _, r = _track(b, tmp_path)
    assert r.complete
    _assert_on_sphere(r.curve.points, b, force_error=0.35)


# ----------------------------------------------------------------------------- faults


def _logged(tmp_path, name):
    return load_contact_log(tmp_path / "contacts.jsonl").get(name)


def test_connection_drop_mid_move_stops_and_keeps_the_contacts(sphere_bench, tmp_path):
    b = sphere_bench
    b.adept_emu.drop_on_move = b.adept_emu.moves + 60
    tr, r = _track(b, tmp_path)
    assert r.stop_reason == STOP_ERROR and isinstance(r.error, ConnectionLost)
    assert b.adept_emu.dropped.is_set()
    assert 10 < r.n_contacts < 2 * HALF / STEP
    _assert_on_sphere(r.curve.points, b)
    tr.log.close()
    assert np.array_equal(_logged(tmp_path, "c0").points, r.curve.points)


def test_silent_controller_times_out_and_keeps_the_contacts(sphere_bench, tmp_path):
    b = sphere_bench
    b.robot.move_margin_s = 0.1
    b.robot.timeout = 0.2
    b.adept_emu.mute_after = b.adept_emu.answered + 70
    tr, r = _track(b, tmp_path)
    assert r.stop_reason == STOP_ERROR and isinstance(r.error, RigTimeout)
    assert "no reply to MOVE" in str(r.error) and b.adept_emu.muted.is_set()
    assert r.n_contacts > 10
    assert b.adept_emu.received[-1].split()[1] == "STOP"  # the safe stop was attempted


def test_silent_sensor_retracts_stops_and_keeps_the_contacts(sphere_bench, tmp_path):
    b = sphere_bench
    tr = _tracker(b, tmp_path)
    first = tr.track_curve(TOP, NORMALS[0], APPROACHES[0], HALF, STEP, name="ok")
    assert first.complete
    b.joy_emu.mute = True
    with pytest.raises(TrackingAborted) as info:
        tr.sense(TOP, NORMALS[1], APPROACHES[1], HALF, STEP, name="muted")
    r = info.value.results[0]
    assert r.stop_reason == STOP_ERROR and isinstance(r.error, RigTimeout) and r.retracted
    assert "muted: error" in str(info.value)
    assert b.adept_emu.state == "STOPPED"
    f, _ = b.rig.contact()
    assert np.allclose(f, 0.0)  # retracted off the surface


def test_garbage_and_partial_frames_do_not_disturb_tracking(sphere_bench, tmp_path):
    b = sphere_bench
    b.joy_emu.garbage = b"\x13\x00garbage\r\n~~"
    b.joy_emu.split = True
    b.joy_emu.corrupt_next = 2
    b.joy_emu.corrupt_every = 9
    b.joy_emu.oversized_next = 3
    _, r = _track(b, tmp_path)
    assert r.complete
    _assert_on_sphere(r.curve.points, b)
    st = b.sensor.stats
    assert st.checksum_errors >= 2 + b.joy_emu.requests // 9 - 1
    assert st.oversized == 3 and st.garbage_lines > 0


def test_a_sensor_sending_only_bad_frames_is_a_protocol_error_stop(sphere_bench, tmp_path):
    b = sphere_bench
    b.joy_emu.corrupt_next = 10**6
    _, r = _track(b, tmp_path)
    assert r.stop_reason == STOP_ERROR and isinstance(r.error, ProtocolError)
    assert r.curve is None and b.adept_emu.state == "STOPPED"


def test_sensor_saturation_retracts_then_stops(sphere_bench, tmp_path):
    b = sphere_bench
    b.joy_emu.saturate_after = b.joy_emu.requests + 60
    tr, r = _track(b, tmp_path)
    assert r.stop_reason == STOP_SATURATION and r.safety_stop and r.retracted
    assert isinstance(r.error, ForceLimit) and "saturated" in str(r.error)
    assert r.n_contacts > 5 and tr.safety_stops == 1
    verbs = [line.split()[1] for line in b.adept_emu.received]
    assert verbs[-2:] == ["MOVE", "STOP"]  # retract first, then stop
    assert np.allclose(b.rig.contact()[0], 0.0)


class _HardSpotRig(SimulatedRig):
    """The sphere, ten times stiffer where the pin is beyond x0 (a hard inclusion)."""

    x0 = CENTRE[0] + 3.0

    def contact(self):
        tip = self.mount.tip_at_rest(self.get_pose())
        self.stiffness_n_per_mm = 500.0 if tip[0] > self.x0 else 50.0
        return super().contact()


def test_force_above_the_limit_retracts_then_stops(tmp_path):
    with Bench(rig=_HardSpotRig(AnalyticWorld(sphere_surface()), stiffness_n_per_mm=50.0)) as b:
        t = np.cross(NORMALS[0], APPROACHES[0])
        assert abs(t[0]) > 0.99  # plane 0 tracks along x
        tr, r = _track(b, tmp_path, force_limit_n=1.25)
        assert r.stop_reason == STOP_FORCE_LIMIT and r.retracted
        assert "above the limit 1.25 N" in str(r.error)
        assert r.n_contacts > 3
        assert np.all(r.curve.points[:, 0] <= CENTRE[0] + 3.0 + STEP)
        assert b.adept_emu.state == "STOPPED" and np.allclose(b.rig.contact()[0], 0.0)
        with pytest.raises(TrackingAborted, match="force_limit"):
            b.robot.reset()
            tr.trace(TOP, [_P(NORMALS[0], APPROACHES[0], "again")], HALF, STEP)


def test_motion_outside_the_workspace_is_refused_before_sending(sphere_bench, tmp_path):
    b = sphere_bench
    limit = CENTRE[0] + 4.0
    b.robot.workspace = Workspace(r_max_mm=limit)
    tr, r = _track(b, tmp_path)
    assert r.stop_reason == STOP_ERROR and isinstance(r.error, LimitViolation)
    assert "refused before sending" in str(r.error)
    assert r.n_contacts > 3
    moves = [parse_adept_command(line.encode()) for line in b.adept_emu.received if " MOVE " in line]
    assert all(np.hypot(m.args[0], m.args[1]) <= limit for m in moves)
    assert b.adept_emu.received[-1].split()[1] == "STOP"
    tr.log.close()
    assert len(_logged(tmp_path, "c0")) == r.n_contacts


def test_running_off_an_edge_is_contact_loss(tmp_path):
    box = BoxWorld([CENTRE[0] - 30, -20, 0.0], [CENTRE[0] + 4.0, 20, TOP[2]])
    with Bench(box, stiffness_n_per_mm=50.0) as b:
        _, r = _track(b, tmp_path)
    assert r.stop_reason == STOP_CONTACT_LOST and not r.complete and r.error is None
    pts = r.curve.points
    assert np.all(pts[:, 0] <= CENTRE[0] + 4.0 + 1e-6) and pts[:, 0].max() > CENTRE[0] + 3.0
    assert np.allclose(pts[:, 2], TOP[2], atol=0.05)
    tip = b.rig.mount.tip_at_rest(b.rig.get_pose())
    assert tip[2] > TOP[2] + 1.0 and abs(tip[0] - TOP[0]) < 1e-6  # lifted, then back over p


def test_nothing_to_touch_is_no_contact(sphere_bench, tmp_path):
    _, r = _track(sphere_bench, tmp_path, reference=TOP + [0, 0, 20.0])
    assert r.stop_reason == STOP_NO_CONTACT and r.curve is None and r.error is None


class _InterruptingSensor:
    """Raises KeyboardInterrupt on the n-th read, as a Ctrl-C in the middle of a curve."""

    def __init__(self, sensor, n):
        self.sensor, self.n, self.reads = sensor, n, 0

    def read(self):
        self.reads += 1
        if self.reads == self.n:
            raise KeyboardInterrupt
        return self.sensor.read()


def test_an_interrupted_run_loses_no_contact_and_stops_the_arm(sphere_bench, tmp_path):
    b = sphere_bench
    log = ContactLog(tmp_path / "contacts.jsonl")
    tr = ContourTracker(b.robot, _InterruptingSensor(b.sensor, 70), b.rig.mount, log=log)
    with pytest.raises(KeyboardInterrupt):
        tr.track_curve(TOP, NORMALS[0], APPROACHES[0], HALF, STEP, name="cut")
    log.close()
    kept = _logged(tmp_path, "cut")
    assert kept is not None and len(kept) > 10
    _assert_on_sphere(kept.points, b)
    assert b.adept_emu.state == "STOPPED"
    # the pin backed off the surface before the STOP (it was left pressed on it)
    assert np.allclose(b.rig.contact()[0], 0.0)
    end = [json.loads(line) for line in (tmp_path / "contacts.jsonl").read_text().splitlines()][-1]
    assert end["type"] == "end" and end["reason"] == "interrupted" and end["retracted"] is True
