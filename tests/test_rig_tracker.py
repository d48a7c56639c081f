"""The contour tracker through the real drivers and transports, against the emulators.

Every fault ends in a safe stop with a clear error, and the contacts captured so far are kept
(in the result and in the incremental log).
"""

from __future__ import annotations

import json
import math
from contextlib import contextmanager

import numpy as np
import pytest

from _rig_helpers import CENTRE, RADIUS, TOP, Bench, BoxWorld, UnionWorld, sphere_bench, sphere_surface  # noqa: F401
from toolkit.analytic import section_curve
from toolkit.curves import DataCurve
from toolkit.geometry import sampling_planes
from toolkit.rig.adept import MoveInterrupted, Pose, Workspace
from toolkit.rig.emulators import SimulatedRig
from toolkit.rig.errors import (
    ConnectionLost,
    ForceLimit,
    LimitViolation,
    MissedTarget,
    ProtocolError,
    RigError,
    RigTimeout,
)
from toolkit.rig.framing import parse_adept_command
from toolkit.rig.joystick import ForceReading
from toolkit.rig.monitor import Watch
from toolkit.rig.tracker import (
    GAIN_REFERENCE_N_PER_MM,
    STOP_CONTACT_LOST,
    STOP_DONE,
    STOP_ERROR,
    STOP_FORCE_LIMIT,
    STOP_LENGTH,
    STOP_NO_CONTACT,
    STOP_SATURATION,
    ContactLog,
    ContourTracker,
    TrackerConfig,
    TrackingAborted,
    TrackResult,
    as_offsets,
    best_yaw,
    error_text,
    load_contact_log,
    load_probe_log,
    stiffness_matched,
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


# ----------------------------------------------------------------------------- gain matching


def test_stiffness_matched_keeps_the_loop_gain_of_the_reference_object():
    cfg = TrackerConfig(kp_mm_per_n=0.04, ki_mm_per_n=0.008)
    m = stiffness_matched(cfg, 5.0, 0.05)
    # k_c = k / (1 + C k): 50 N/mm behind a 0.05 mm/N beam is 50 / 3.5, 5 N/mm is 5 / 1.25
    scale = (50.0 / 3.5) / (5.0 / 1.25)
    assert m.kp_mm_per_n == pytest.approx(0.04 * scale, rel=1e-12)
    assert m.ki_mm_per_n == pytest.approx(0.008 * scale, rel=1e-12)
    # the documented property: the gain per step kp k_c is the reference object's
    for k, c in [(5.0, 0.05), (2.0, 0.0), (200.0, 0.01), (1e-3, 0.3)]:
        got = stiffness_matched(cfg, k, c)
        ref = GAIN_REFERENCE_N_PER_MM / (1.0 + c * GAIN_REFERENCE_N_PER_MM)
        assert got.kp_mm_per_n * k / (1.0 + c * k) == pytest.approx(cfg.kp_mm_per_n * ref, rel=1e-12)
        assert got.ki_mm_per_n * k / (1.0 + c * k) == pytest.approx(cfg.ki_mm_per_n * ref, rel=1e-12)
    # the reference object itself keeps the gains; nothing else changes
    same = stiffness_matched(cfg, GAIN_REFERENCE_N_PER_MM, 0.2)
    assert same.kp_mm_per_n == pytest.approx(0.04, rel=1e-12) and same.ki_mm_per_n == pytest.approx(0.008, rel=1e-12)
    assert {f: getattr(m, f) for f in cfg.__dataclass_fields__ if not f.endswith("_mm_per_n")} == \
        {f: getattr(cfg, f) for f in cfg.__dataclass_fields__ if not f.endswith("_mm_per_n")}
    assert stiffness_matched(cfg, 5, 0).kp_mm_per_n == pytest.approx(0.04 * 10.0, rel=1e-12)  # integers too


@pytest.mark.parametrize("k", [0.0, -5.0, float("nan"), float("inf")])
def test_stiffness_matched_refuses_a_stiffness_that_is_not_a_positive_number(k):
    with pytest.raises(ValueError, match=rf"^stiffness_n_per_mm must be a positive number of N/mm, got {k!r}$"):
        stiffness_matched(TrackerConfig(), k, 0.05)


# ----------------------------------------------------------------------------- offsets and the probe log


def test_as_offsets_gives_a_float_n_by_2_array():
    off = as_offsets([[1, 2], [3, 4]], "g")
    assert off.dtype == np.float64 and off.shape == (2, 2) and np.array_equal(off, [[1.0, 2.0], [3.0, 4.0]])
    one = as_offsets(np.array([[0.5, -0.5]], dtype=np.float32), "g")
    assert one.dtype == np.float64 and one.shape == (1, 2)


@pytest.mark.parametrize("bad, shape", [([1.0, 2.0], "(2,)"), (np.zeros((3, 3)), "(3, 3)"), (np.zeros((3, 1)), "(3, 1)"),
                                        (np.zeros((0, 2)), "(0, 2)"), (np.zeros((1, 2, 1)), "(1, 2, 1)"),
                                        ([[0.0, np.nan]], "(1, 2)"), ([[np.inf, 0.0], [0.0, 0.0]], "(2, 2)")])
def test_as_offsets_refuses_what_is_not_a_finite_n_by_2_array(bad, shape):
    msg = f"grid7: offsets_mm must be a finite (n, 2) array with n >= 1, got shape {shape}"
    with pytest.raises(ValueError) as info:
        as_offsets(bad, "grid7")
    assert str(info.value) == msg


def _write_log(path, records, tail=""):
    path.write_text("".join(json.dumps(r) + "\n" for r in records) + tail, encoding="utf-8")


def test_load_probe_log_reads_each_grids_probes_in_order(tmp_path):
    log = tmp_path / "log.jsonl"
    _write_log(log, [
        {"type": "grid", "name": "a"},
        {"type": "probe", "grid": "a", "i": 0, "point_mm": [1, 2, 3]},  # integers: read as floats
        {"type": "curve", "name": "c"},
        {"type": "contact", "curve": "c", "half": 1, "i": 0, "point_mm": [9.0, 9.0, 9.0]},
        {"type": "grid", "name": "b"},
        {"type": "probe", "grid": "a", "i": 1, "point_mm": [4.5, 5.5, 6.5]},
        {"type": "probe", "grid": "zz", "i": 0, "point_mm": [7.0, 7.0, 7.0]},  # no grid record: not a grid
        {"type": "end", "grid": "a", "reason": "done", "error": None},
        {"type": "grid", "name": "empty"},
        {"point_mm": [8.0, 8.0, 8.0]},  # no type
    ], tail='{"type": "probe", "grid": "b", "i": 0, "point_mm": [1.0, 2')  # died mid-write
    got = load_probe_log(log)
    assert sorted(got) == ["a", "b", "empty"]
    assert got["a"].dtype == np.float64 and np.array_equal(got["a"], [[1.0, 2.0, 3.0], [4.5, 5.5, 6.5]])
    assert got["b"].shape == (0, 3) and got["empty"].shape == (0, 3) and got["empty"].dtype == np.float64
    # a grid logged again under the same name (a repeated run) holds the last run's probes
    _write_log(log, [{"type": "grid", "name": "a"}, {"type": "probe", "grid": "a", "point_mm": [1.0, 1.0, 1.0]},
                     {"type": "grid", "name": "a"}, {"type": "probe", "grid": "a", "point_mm": [2.0, 2.0, 2.0]}])
    assert np.array_equal(load_probe_log(log)["a"], [[2.0, 2.0, 2.0]])
    assert load_probe_log(str(log)).keys() == {"a"}  # a path given as text
    _write_log(log, [{"type": "grid", "name": "n"}, {"type": "probe", "grid": "n", "point_mm": [1, 2, 3]}])
    assert load_probe_log(log)["n"].dtype == np.float64  # integers only


# ----------------------------------------------------------------------------- grid probing, in process
#
# The arm and the sensor straight on a SimulatedRig (no transport): each command and its
# speed is kept, so the probe sequence, the lifts and every fault's retract-then-STOP are
# checked exactly, and the faults are injected at a chosen MOVE or reading.

FLAT_Z = 40.0  # the top face of the box
RAISED_X = 353.0  # beyond it the top is 1 mm higher
P0 = np.array([350.0, 0.0, FLAT_Z])
DOWN = np.array([0.0, 0.0, -1.0])
UP = -DOWN
FU, FV = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
PROBES = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0], [-2.0, -2.5]])  # the second on the raised part


def _stepped_rig():
    world = UnionWorld(BoxWorld([300.0, -50.0, 0.0], [400.0, 50.0, FLAT_Z]),
                       BoxWorld([RAISED_X, -50.0, 0.0], [400.0, 50.0, FLAT_Z + 1.0]))
    return SimulatedRig(world, stiffness_n_per_mm=50.0)


def _face_z(points):
    return np.where(points[:, 0] > RAISED_X, FLAT_Z + 1.0, FLAT_Z)


class _Arm:
    """The arm's interface on a SimulatedRig. ``fail`` maps a MOVE's number (from 0) to the
    error it raises instead of moving; from ``dead_from`` on every MOVE raises ``dead_error``;
    ``off`` maps a MOVE's number to a reported pose that many mm beside its target (along x);
    ``stop_error`` is raised by STOP."""

    def __init__(self, rig):
        self.rig, self.last_pose, self.calls = rig, None, []
        self.fail, self.off = {}, {}
        self.dead_from, self.dead_error, self.stop_error = None, None, None

    @property
    def moves(self):
        return [c for c in self.calls if c[0] == "MOVE"]

    def where(self):
        self.calls.append(("WHERE",))
        return self.rig.get_pose()

    def move_to(self, pose, speed):
        n = len(self.moves)
        self.calls.append(("MOVE", pose, speed))
        if n in self.fail:
            raise self.fail[n]
        if self.dead_from is not None and n >= self.dead_from:
            raise self.dead_error
        reached = self.rig.move(pose, speed)
        if n in self.off:
            reached = Pose(reached.x + self.off[n], reached.y, reached.z, reached.yaw)
        self.last_pose = reached
        return reached

    def stop(self):
        self.calls.append(("STOP",))
        if self.stop_error is not None:
            raise self.stop_error
        return self.last_pose

    def reset(self):
        self.calls.append(("RESET",))


class _Sensor:
    """The rig's force at the current pose, no converter. ``fail`` maps a reading's number (from
    0) to the error it raises; the readings numbered in ``blank`` are zero (contact lost); from
    ``saturate_from`` on the readings are saturated; from ``scale_from[0]`` on the force is
    multiplied by ``scale_from[1]``. ``seen`` keeps every force returned."""

    def __init__(self, rig):
        self.rig, self.reads, self.fail, self.blank, self.seen = rig, 0, {}, set(), []
        self.saturate_from, self.scale_from = None, None

    def read(self):
        n = self.reads
        self.reads += 1
        if n in self.fail:
            raise self.fail[n]
        f = np.zeros(2) if n in self.blank else self.rig.contact()[0]
        if self.scale_from is not None and n >= self.scale_from[0]:
            f = f * self.scale_from[1]
        self.seen.append(f)
        return ForceReading(f, (0, 0), n, self.saturate_from is not None and n >= self.saturate_from)


def _prober(tmp_path, monitor=False, **cfg):
    rig = _stepped_rig()
    arm, sensor = _Arm(rig), _Sensor(rig)
    tr = ContourTracker(arm, sensor, rig.mount, TrackerConfig(**cfg), log=ContactLog(tmp_path / "log.jsonl"),
                        monitor=monitor)
    return tr, arm, sensor


def _records(tmp_path):
    return [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]


def _tip(tr, pose):
    return tr.mount.tip_at_rest(pose)


def _probe(tr, name="g", offsets=PROBES):
    return tr.probe(P0, offsets, DOWN, FU, FV, name=name)


def test_probe_takes_each_contact_on_the_surface_and_lifts_above_every_contact_so_far(tmp_path):
    tr, arm, _ = _prober(tmp_path)
    r = _probe(tr)
    assert r.stop_reason == STOP_DONE and r.complete and r.error is None and not r.retracted
    assert r.name == "g" and r.n_contacts == len(PROBES) and tr.safety_stops == 0
    assert r.offsets_mm.dtype == np.float64 and np.array_equal(r.offsets_mm, PROBES)
    pts, k = r.points, 50.0
    assert pts.shape == (4, 3) and r.forces_n.shape == (4,)
    # on a flat face the force is vertical: the contact is straight below the grid point,
    # inside the face by force / stiffness, and the force the first one above the threshold
    assert np.allclose(pts[:, :2], P0[:2] + PROBES, atol=1e-9)
    assert np.allclose(r.forces_n, k * (_face_z(pts) - pts[:, 2]), rtol=1e-9)
    k_c = k / (1.0 + tr.mount.compliance_mm_per_n * k)  # N per mm of travel, beam in series
    cfg = tr.config
    assert np.all(r.forces_n >= cfg.contact_threshold_n)
    assert np.all(r.forces_n < cfg.contact_threshold_n + k_c * cfg.approach_step_mm + 1e-9)
    # the moves: per probe a transit above it at speed_mm_s, approach steps of approach_step_mm
    # at approach_speed_mm_s, and a lift to standoff_mm above the highest contact so far
    moves = arm.moves
    assert arm.calls == moves  # no STOP, RESET or WHERE in a grid without faults
    transits = [i for i, m in enumerate(moves) if m[2] == cfg.speed_mm_s]
    assert len(transits) == len(PROBES) and transits[0] == 0
    top = 0.0
    for j, start in enumerate(transits):
        end = transits[j + 1] if j + 1 < len(transits) else len(moves)
        q = P0 + PROBES[j, 0] * FU + PROBES[j, 1] * FV
        seg = [_tip(tr, m[1]) for m in moves[start:end]]
        assert np.allclose(seg[0], q + (cfg.standoff_mm + top) * UP, atol=1e-9)
        assert all(m[2] == cfg.approach_speed_mm_s for m in moves[start + 1:end])
        steps = np.diff(np.array(seg[:-1]), axis=0)
        assert np.allclose(steps, cfg.approach_step_mm * DOWN, atol=1e-9)
        # the last approach step is where the contact was read: its tip at rest plus the
        # beam's deflection C f is the contact
        f_world = np.array([0.0, 0.0, r.forces_n[j]])
        assert np.allclose(seg[-2] + tr.mount.compliance_mm_per_n * f_world, pts[j], atol=1e-9)
        top = max(top, pts[j, 2] - FLAT_Z)
        assert np.allclose(seg[-1], q + (cfg.standoff_mm + top) * UP, atol=1e-9)
    assert top == pytest.approx(pts[1, 2] - FLAT_Z) and 0.9 < top < 1.0  # the raised probe's
    # every pose at the yaw that puts the sensing axes in the vertical plane of the approach
    assert all(abs(m[1].yaw) < 1e-6 for m in moves)


def test_probe_writes_every_contact_to_the_log_as_it_goes(tmp_path):
    tr, arm, _ = _prober(tmp_path)
    r = _probe(tr, name="grid3")
    tr.log.close()
    recs = _records(tmp_path)
    assert recs[0] == {"type": "grid", "name": "grid3", "reference": P0.tolist(), "approach": DOWN.tolist(),
                       "frame_u": FU.tolist(), "frame_v": FV.tolist()}
    probes = recs[1:-1]
    assert [p["type"] for p in probes] == ["probe"] * 4 and [p["i"] for p in probes] == [0, 1, 2, 3]
    assert all(p["grid"] == "grid3" for p in probes)
    assert [p["offset_mm"] for p in probes] == PROBES.tolist()
    assert np.array_equal([p["point_mm"] for p in probes], r.points)
    for p, f in zip(probes, r.forces_n):
        assert np.allclose(p["force_n"], [0.0, f], atol=1e-12)  # along the tool's z axis, N
        flange = Pose(*p["flange"])
        assert np.allclose(_tip(tr, flange) + tr.mount.compliance_mm_per_n * np.array([0.0, 0.0, f]),
                           p["point_mm"], atol=1e-9)
    assert recs[-1] == {"type": "end", "grid": "grid3", "reason": STOP_DONE, "error": None}
    assert np.array_equal(load_probe_log(tmp_path / "log.jsonl")["grid3"], r.points)


def test_a_probe_that_touches_nothing_lifts_back_and_ends_the_grid(tmp_path):
    tr, arm, _ = _prober(tmp_path)
    r = _probe(tr, offsets=[[0.0, 0.0], [4.0, 0.0], [0.0, 60.0], [1.0, 1.0]])  # the third beside the box
    assert r.stop_reason == STOP_NO_CONTACT and not r.complete and r.error is None and not r.retracted
    assert r.n_contacts == 2 and np.allclose(r.points[:, :2], P0[:2] + [[0.0, 0.0], [4.0, 0.0]], atol=1e-9)
    assert r.offsets_mm.shape == (4, 2) and r.forces_n.shape == (2,)
    cfg, moves = tr.config, arm.moves
    q = P0 + 60.0 * FV
    top = r.points[1, 2] - FLAT_Z
    last = [_tip(tr, m[1]) for m in moves[-3:]]
    # the approach went max_approach_mm (in whole steps, the last one read) below its start, then lifted back
    start = q + (cfg.standoff_mm + top) * UP
    depth = (last[-2] - start) @ DOWN
    whole_steps = math.ceil(cfg.max_approach_mm / cfg.approach_step_mm) * cfg.approach_step_mm
    assert depth == pytest.approx(whole_steps, abs=1e-9)
    assert np.allclose(last[-1], start, atol=1e-9) and moves[-1][2] == cfg.approach_speed_mm_s
    assert arm.calls[-1][0] == "MOVE"  # not a fault: no STOP
    tr.log.close()
    assert _records(tmp_path)[-1] == {"type": "end", "grid": "g", "reason": STOP_NO_CONTACT, "error": None}


def _retracted_then_stopped(tr, arm, from_pose, outward, calls_before=()):
    """The calls end in ``calls_before``, a MOVE ``retract_mm`` along ``outward`` from the tip
    at ``from_pose`` at the approach speed, then STOP."""
    tail = arm.calls[-2 - len(calls_before):]
    assert [c[0] for c in tail] == [*calls_before, "MOVE", "STOP"]
    move = tail[-2]
    assert np.allclose(_tip(tr, move[1]), _tip(tr, from_pose) + tr.config.retract_mm * outward, atol=1e-9)
    assert move[2] == tr.config.approach_speed_mm_s


def test_an_arm_fault_mid_grid_retracts_stops_and_keeps_the_probes(tmp_path):
    tr, arm, _ = _prober(tmp_path)
    n = 60  # a MOVE of the second probe's approach (the first probe takes 43)
    arm.fail[n] = ConnectionLost("the controller hung up")
    r = _probe(tr)
    assert r.stop_reason == STOP_ERROR and r.error is arm.fail[n] and r.retracted and not r.complete
    assert r.n_contacts == 1 and tr.safety_stops == 0
    # backed off along -approach from the last target the arm acknowledged, then STOP
    _retracted_then_stopped(tr, arm, arm.moves[n - 1][1], UP)
    assert len(arm.moves) == n + 2
    tr.log.close()
    recs = _records(tmp_path)
    assert recs[-1] == {"type": "end", "grid": "g", "reason": STOP_ERROR,
                        "error": "ConnectionLost: the controller hung up"}
    assert np.array_equal(load_probe_log(tmp_path / "log.jsonl")["g"], r.points)


def test_a_dead_arm_mid_grid_is_not_retracted_but_still_sent_stop(tmp_path):
    tr, arm, _ = _prober(tmp_path)
    arm.dead_from, arm.dead_error = 60, OSError(5, "Input/output error")
    arm.stop_error = RigTimeout("no reply to STOP")
    r = _probe(tr)
    assert r.stop_reason == STOP_ERROR and r.retracted is False and r.n_contacts == 1
    # an OS error of the arm's port is a lost connection, named as the arm's
    assert isinstance(r.error, ConnectionLost) and str(r.error) == "arm failed: OSError: [Errno 5] Input/output error"
    assert [c[0] for c in arm.calls[-3:]] == ["MOVE", "MOVE", "STOP"]  # the failed move, the retraction tried
    assert np.allclose(_tip(tr, arm.calls[-2][1]), _tip(tr, arm.moves[59][1]) + 3.0 * UP, atol=1e-9)


@pytest.mark.parametrize("exc, kind, text", [
    (RigTimeout("joystick: no frame within 1 s"), RigTimeout, "joystick: no frame within 1 s"),
    (OSError(19, "No such device"), ConnectionLost, "force sensor failed: OSError: [Errno 19] No such device"),
])
def test_a_sensor_fault_mid_grid_retracts_stops_and_keeps_the_probes(tmp_path, exc, kind, text):
    tr, arm, sensor = _prober(tmp_path)
    sensor.fail[50] = exc  # a reading of the second probe's approach (the first takes 42)
    r = _probe(tr)
    assert r.stop_reason == STOP_ERROR and isinstance(r.error, kind) and str(r.error) == text
    assert r.retracted and r.n_contacts == 1 and tr.safety_stops == 0
    _retracted_then_stopped(tr, arm, arm.moves[-2][1], UP)
    tr.log.close()
    assert _records(tmp_path)[-1]["error"] == f"{kind.__name__}: {text}"


def test_saturation_mid_grid_retracts_then_stops(tmp_path):
    tr, arm, sensor = _prober(tmp_path)
    sensor.saturate_from = 50
    r = _probe(tr)
    assert r.stop_reason == STOP_SATURATION and r.retracted and r.n_contacts == 1
    assert isinstance(r.error, ForceLimit) and str(r.error) == "joystick saturated; retracted and stopped"
    assert tr.safety_stops == 1
    _retracted_then_stopped(tr, arm, arm.moves[-2][1], UP)
    tr.log.close()
    assert _records(tmp_path)[-1] == {"type": "end", "grid": "g", "reason": STOP_SATURATION,
                                      "error": "ForceLimit: joystick saturated; retracted and stopped"}
    assert _probe(tr, name="again").stop_reason == STOP_SATURATION and tr.safety_stops == 2  # counted each


def test_a_force_above_the_limit_mid_grid_retracts_then_stops(tmp_path):
    tr, arm, sensor = _prober(tmp_path, force_limit_n=2.0)
    # the second probe's contact read as 4 times its force: 0.71 N -> 2.86 N
    sensor.scale_from = (60, 4.0)
    r = _probe(tr)
    assert r.stop_reason == STOP_FORCE_LIMIT and r.retracted and r.n_contacts == 1 and tr.safety_stops == 1
    assert isinstance(r.error, ForceLimit)
    assert str(r.error) == "contact force 2.857 N above the limit 2.0 N; retracted and stopped"
    _retracted_then_stopped(tr, arm, arm.moves[-2][1], UP)


def test_a_pose_reported_off_its_target_mid_grid_is_a_fault(tmp_path):
    tr, arm, _ = _prober(tmp_path)
    arm.off[60] = 0.2
    r = _probe(tr)
    assert r.stop_reason == STOP_ERROR and isinstance(r.error, MissedTarget) and r.retracted
    assert "0.200 mm off, beyond the arrival tolerance 0.1 mm" in str(r.error)
    # the retraction starts from the target, not from the pose reported
    _retracted_then_stopped(tr, arm, arm.moves[60][1], UP)


def test_an_interrupted_grid_keeps_its_probes_retracts_and_stops(tmp_path):
    tr, arm, sensor = _prober(tmp_path)
    sensor.fail[50] = KeyboardInterrupt()
    with pytest.raises(KeyboardInterrupt):
        _probe(tr, name="cut")
    tr.log.close()
    _retracted_then_stopped(tr, arm, arm.moves[-2][1], UP)
    recs = _records(tmp_path)
    assert recs[-1] == {"type": "end", "grid": "cut", "reason": "interrupted", "error": None, "retracted": True}
    assert len(load_probe_log(tmp_path / "log.jsonl")["cut"]) == 1


def test_probe_refuses_a_frame_that_is_not_orthonormal_to_the_approach(tmp_path):
    tr, arm, _ = _prober(tmp_path)
    for fu, fv in [(FU, [0.0, 0.0, 1.0]), ([0.0, 0.0, 1.0], FV), (FU, [0.6, 0.8, 0.0])]:
        with pytest.raises(ValueError, match=r"^g: frame_u and frame_v must be orthonormal and perpendicular "
                                             r"to the approach$"):
            tr.probe(P0, PROBES, DOWN, fu, fv, name="g")
    with pytest.raises(ValueError, match=r"^g: offsets_mm must be a finite \(n, 2\) array"):
        tr.probe(P0, [[0.0, 0.0, 0.0]], DOWN, FU, FV, name="g")
    assert arm.calls == [] and not (tmp_path / "log.jsonl").exists()  # nothing moved, nothing logged
    for args, what in [((P0[:2], PROBES, DOWN, FU, FV), r"^reference must have shape \(3,\)"),
                       ((P0, PROBES, [0.0, 0.0, 0.0], FU, FV), "^approach must be a non-zero direction"),
                       ((P0, PROBES, DOWN, [0.0, 0.0, 0.0], FV), "^frame_u must be a non-zero direction"),
                       ((P0, PROBES, DOWN, FU, [0.0, 0.0, 0.0]), "^frame_v must be a non-zero direction")]:
        with pytest.raises(ValueError, match=what):
            tr.probe(*args)
    assert arm.calls == [] and not (tmp_path / "log.jsonl").exists()  # nothing moved, nothing logged
    # a frame off by rounding is accepted; frames are normalised; the default name
    r = tr.probe(P0, PROBES[:1], DOWN, 2.0 * FU, [1e-9, 1.0, 0.0])
    assert r.complete and r.name == "grid"


# ----------------------------------------------------------------------------- the guarded move


class _Monitor:
    """Stands in for the ForceMonitor (whose thread reads the sensor at its own pace): guarded
    move number ``at`` (from 0) reports the given ``Watch`` fields; with ``interrupt`` the
    arm's MOVE then raises ``MoveInterrupted``, as when the monitor's STOP lands mid-move."""

    def __init__(self, arm, at=None, interrupt=True, **watch):
        self.arm, self.at, self.interrupt, self.watch, self.guarded = arm, at, interrupt, watch, 0

    @contextmanager
    def guard(self):
        w = Watch()
        if self.guarded == self.at:
            for key, value in self.watch.items():
                setattr(w, key, value)
            if self.interrupt:
                self.arm.fail[len(self.arm.moves)] = MoveInterrupted(31, "stopped during move", self.arm.last_pose)
        self.guarded += 1
        yield w


def _guarded_prober(tmp_path, at=None, interrupt=True, **watch):
    tr, arm, sensor = _prober(tmp_path, monitor=True)
    tr.monitor = _Monitor(arm, at, interrupt, **watch)
    return tr, arm, sensor


def test_with_the_monitor_every_move_of_a_grid_is_guarded_but_not_the_retraction(tmp_path):
    tr, arm, _ = _guarded_prober(tmp_path)
    r = _probe(tr)
    assert r.complete and tr.monitor.guarded == len(arm.moves)  # transits, approaches and lifts
    plain, parm, _ = _prober(tmp_path)
    ref = plain.probe(P0, PROBES, DOWN, FU, FV, name="h")
    assert np.array_equal(r.points, ref.points) and [m[1:] for m in arm.moves] == [m[1:] for m in parm.moves]


def test_a_force_trip_during_a_guarded_move_resets_retracts_and_stops(tmp_path):
    reading = ForceReading(np.array([0.0, 4.0]), (0, 0), 7, False)
    tr, arm, _ = _guarded_prober(tmp_path, at=5, tripped=reading, stopped=True)
    r = _probe(tr)
    assert r.stop_reason == STOP_FORCE_LIMIT and r.retracted and r.n_contacts == 0 and tr.safety_stops == 1
    assert isinstance(r.error, ForceLimit)
    assert str(r.error) == ("contact force 4.000 N reaching the limit 3.5 N during a move; "
                            "stopped mid-move, retracted and stopped")
    # the interrupted MOVE (number 5), RESET, the retraction from the last target reached, STOP
    assert len(arm.moves) == 7
    _retracted_then_stopped(tr, arm, arm.moves[4][1], UP, calls_before=("MOVE", "RESET"))
    tr.log.close()
    assert _records(tmp_path)[-1]["reason"] == STOP_FORCE_LIMIT


def test_a_saturation_trip_after_the_move_ended_is_a_saturation_stop(tmp_path):
    reading = ForceReading(np.array([0.0, 1.0]), (0, 0), 7, True)
    tr, arm, _ = _guarded_prober(tmp_path, at=3, interrupt=False, tripped=reading, stopped=True)
    r = _probe(tr)
    assert r.stop_reason == STOP_SATURATION and r.retracted and tr.safety_stops == 1
    assert str(r.error) == "joystick saturated during a move; stopped mid-move, retracted and stopped"
    _retracted_then_stopped(tr, arm, arm.moves[2][1], UP, calls_before=("MOVE", "RESET"))


def test_a_trip_whose_retraction_fails_still_stops(tmp_path):
    reading = ForceReading(np.array([0.0, 4.0]), (0, 0), 7, False)
    tr, arm, _ = _guarded_prober(tmp_path, at=5, tripped=reading, stopped=True)
    arm.dead_from, arm.dead_error = 6, ConnectionLost("gone")
    r = _probe(tr)
    assert r.stop_reason == STOP_FORCE_LIMIT and r.retracted is False and tr.safety_stops == 1
    assert [c[0] for c in arm.calls[-4:]] == ["MOVE", "RESET", "MOVE", "STOP"]


def test_a_sensor_fault_during_a_guarded_move_resets_then_retracts_and_stops(tmp_path):
    fault = RigTimeout("joystick: no frame within 1 s")
    tr, arm, _ = _guarded_prober(tmp_path, at=5, error=fault, stopped=True)
    r = _probe(tr)
    assert r.stop_reason == STOP_ERROR and r.error is fault and r.retracted and tr.safety_stops == 0
    _retracted_then_stopped(tr, arm, arm.moves[4][1], UP, calls_before=("MOVE", "RESET"))


def test_a_failed_monitor_stop_is_an_error_without_reset(tmp_path):
    # the monitor tripped but its STOP got no answer: nothing to RESET; the fault path retracts
    reading = ForceReading(np.array([0.0, 4.0]), (0, 0), 7, False)
    fault = RigTimeout("no reply to STOP")
    tr, arm, _ = _guarded_prober(tmp_path, at=5, interrupt=False, tripped=reading, error=fault, stopped=False)
    r = _probe(tr)
    assert r.stop_reason == STOP_ERROR and r.error is fault and r.retracted and tr.safety_stops == 0
    assert ("RESET",) not in arm.calls
    # from the last target acknowledged: the move the monitor failed in is not trusted
    _retracted_then_stopped(tr, arm, arm.moves[4][1], UP, calls_before=("MOVE",))


def test_an_arm_fault_during_a_guarded_move_without_a_trip_is_the_arms(tmp_path):
    tr, arm, _ = _guarded_prober(tmp_path)
    arm.fail[5] = MoveInterrupted(32, "watchdog: no heartbeat", None)
    r = _probe(tr)
    assert r.stop_reason == STOP_ERROR and r.error is arm.fail[5] and r.retracted
    assert ("RESET",) not in arm.calls
    _retracted_then_stopped(tr, arm, arm.moves[4][1], UP, calls_before=("MOVE",))


def test_the_guarded_lift_of_a_grid_trips_too(tmp_path):
    # the lift after the first contact is the first move at approach speed that rises
    tr, arm, _ = _prober(tmp_path)
    _probe(tr, offsets=PROBES[:1])
    n_lift = len(arm.moves) - 1
    reading = ForceReading(np.array([0.0, 4.0]), (0, 0), 7, False)
    tr, arm, _ = _guarded_prober(tmp_path, at=n_lift, tripped=reading, stopped=True)
    r = _probe(tr, name="lift")
    assert r.stop_reason == STOP_FORCE_LIMIT and r.n_contacts == 1
    _retracted_then_stopped(tr, arm, arm.moves[n_lift - 1][1], UP, calls_before=("MOVE", "RESET"))


# ----------------------------------------------------------------------------- the log, the messages


def test_contact_log_appends_flushed_lines_and_reopens_after_close(tmp_path, monkeypatch):
    synced = []
    monkeypatch.setattr("toolkit.rig.tracker.os.fsync", synced.append)
    path = tmp_path / "log.jsonl"
    log = ContactLog(path)
    assert log.fsync is False
    log.close()  # never opened: nothing to close
    log.write({"type": "curve", "name": "a"})
    assert path.read_text() == '{"type": "curve", "name": "a"}\n'  # flushed at once
    log.close()
    log.write({"type": "end", "curve": "a"})  # opened again, appended
    log.close()
    assert [json.loads(x) for x in path.read_text().splitlines()] == [{"type": "curve", "name": "a"},
                                                                       {"type": "end", "curve": "a"}]
    assert synced == []
    with ContactLog(path, fsync=True) as log:
        log.write({"type": "x"})
        assert synced == [log._f.fileno()]
    assert log._f is None
    empty = tmp_path / "empty.jsonl"
    empty.touch()  # an existing empty log: nothing to end
    with ContactLog(empty) as log:
        log.write({"type": "x"})
    assert empty.read_text() == '{"type": "x"}\n'


def test_a_log_whose_last_run_died_mid_line_loses_nothing_of_the_next_run(tmp_path):
    # The first run died mid-write; the next one appends to the same log (the demo's --log):
    # its first record must not be glued to the partial line (it was, and the whole next curve
    # was lost with its header).
    path = tmp_path / "log.jsonl"
    _write_log(path, [{"type": "curve", "name": "a", "plane_normal": [0, 1, 0], "approach": [0, 0, -1]},
                      {"type": "contact", "curve": "a", "half": 1, "i": 0, "point_mm": [0.0, 0.0, 0.0]}],
               tail='{"type": "contact", "curve": "a", "half": 1, "i": 1, "point_mm": [1.0, 0')
    with ContactLog(path) as log:
        log.write({"type": "curve", "name": "b", "plane_normal": [0, 1, 0], "approach": [0, 0, -1]})
        for i, pt in enumerate([[5.0, 0.0, 0.0], [6.0, 0.0, 0.0]]):
            log.write({"type": "contact", "curve": "b", "half": -1, "i": i, "point_mm": pt})
        log.write({"type": "contact", "curve": "b", "half": 1, "i": 0, "point_mm": [7.0, 0.0, 0.0]})
    curves = load_contact_log(path)
    assert sorted(curves) == ["a", "b"]
    assert np.array_equal(curves["a"].points, [[0.0, 0.0, 0.0]]) and curves["a"].name == "a"
    # the -1 half reversed, then the +1 half
    assert np.array_equal(curves["b"].points, [[6.0, 0.0, 0.0], [5.0, 0.0, 0.0], [7.0, 0.0, 0.0]])
    assert curves["b"].name == "b"
    assert sum(1 for _ in path.read_text().splitlines()) == 7  # the partial line kept on its own


def test_error_text_is_the_type_and_the_message():
    assert error_text(None) is None
    assert error_text(RigTimeout("no reply to MOVE")) == "RigTimeout: no reply to MOVE"
    assert error_text(ValueError("")) == "ValueError: "


def test_tracking_aborted_names_each_incomplete_curve_and_its_error():
    def result(name, reason, n, error=None):
        curve = DataCurve(np.column_stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)]), [0, 1, 0],
                          [0, 0, -1], name=name) if n else None
        return TrackResult(name, curve, reason, error, np.zeros(n), np.zeros(n), 10)

    results = [result("c0", STOP_LENGTH, 5), result("c1", STOP_ERROR, 3, RigTimeout("no reply to MOVE")),
               result("c2", STOP_NO_CONTACT, 0)]
    exc = TrackingAborted(results)
    assert exc.results == results and exc.results is not results
    assert str(exc) == ("tracking aborted: c1: error after 3 contacts (no reply to MOVE); "
                        "c2: no_contact after 0 contacts")


# ----------------------------------------------------------------------------- the TouchSensor interface, in process


def _flat_tracker(tmp_path=None, stiffness=50.0, mount=None, monitor=False, **cfg):
    rig = SimulatedRig(BoxWorld([300.0, -50.0, 0.0], [400.0, 50.0, FLAT_Z]), stiffness_n_per_mm=stiffness)
    if mount is not None:
        rig.mount = mount
    arm, sensor = _Arm(rig), _Sensor(rig)
    log = ContactLog(tmp_path / "log.jsonl") if tmp_path is not None else None
    return ContourTracker(arm, sensor, rig.mount, TrackerConfig(**cfg), log=log, monitor=monitor), arm, sensor


def test_snap_to_surface_returns_the_first_contact_and_backs_off(tmp_path):
    tr, arm, _ = _flat_tracker()
    hit = tr.snap_to_surface(P0 + [1.0, 2.0, 0.5], DOWN)
    k = 50.0
    f = k * (FLAT_Z - hit[2])
    assert np.allclose(hit[:2], P0[:2] + [1.0, 2.0], atol=1e-9)
    assert tr.config.contact_threshold_n <= f < tr.config.contact_threshold_n + 0.05 * k / 3.5 + 1e-9
    moves = arm.moves
    assert np.allclose(_tip(tr, moves[0][1]), P0 + [1.0, 2.0, 0.5] + 2.0 * UP, atol=1e-9)  # standoff before it
    # last: back along -approach by standoff_mm from where the contact was read, at approach speed
    assert np.allclose(_tip(tr, moves[-1][1]), _tip(tr, moves[-2][1]) + 2.0 * UP, atol=1e-9)
    assert moves[-1][2] == tr.config.approach_speed_mm_s
    assert np.allclose(_tip(tr, moves[-2][1]) + tr.mount.compliance_mm_per_n * np.array([0.0, 0.0, f]), hit,
                       atol=1e-9)


def test_snap_to_surface_errors_name_the_input_and_the_fault(tmp_path):
    tr, arm, sensor = _flat_tracker()
    with pytest.raises(ValueError, match=r"^point must have shape \(3,\)"):
        tr.snap_to_surface([1.0, 2.0], DOWN)
    with pytest.raises(ValueError, match=r"^approach must be a non-zero direction"):
        tr.snap_to_surface(P0, [0.0, 0.0, 0.0])
    assert arm.calls == []
    with pytest.raises(RigError) as info:
        tr.snap_to_surface(P0 + [0.0, 0.0, 20.0], DOWN)
    assert str(info.value) == "no contact within 6.0 mm along [0.0, 0.0, -1.0] from [350.0, 0.0, 62.0]"
    # a sensor fault: raised as it is, after the retraction and STOP
    fault = RigTimeout("joystick: no frame")
    sensor.fail[sensor.reads + 3] = fault
    with pytest.raises(RigTimeout) as info:
        tr.snap_to_surface(P0, DOWN)
    assert info.value is fault
    _retracted_then_stopped(tr, arm, arm.moves[-2][1], UP)
    # an OS error of the arm: a lost connection of the arm
    arm.fail[len(arm.moves) + 2] = OSError(5, "Input/output error")
    with pytest.raises(ConnectionLost, match=r"^arm failed: OSError: \[Errno 5\] Input/output error$"):
        tr.snap_to_surface(P0, DOWN)
    assert tr.safety_stops == 0
    # safety stops: raised as the ForceLimit, counted each
    sensor.saturate_from = sensor.reads
    for n in (1, 2):
        with pytest.raises(ForceLimit, match="^joystick saturated; retracted and stopped$"):
            tr.snap_to_surface(P0, DOWN)
        assert tr.safety_stops == n


def test_an_approach_that_finds_nothing_moves_no_deeper_than_it_has_read():
    # max_approach_mm in whole steps, each position read: the approach once made one more
    # step after its last reading, into a surface it then reported as no contact.
    tr, arm, sensor = _flat_tracker()
    cfg = tr.config
    with pytest.raises(RigError, match="^no contact within"):
        tr.snap_to_surface(P0 + [0.0, 0.0, 20.0], DOWN)
    heights = [_tip(tr, m[1])[2] for m in arm.moves]
    n_steps = math.ceil(cfg.max_approach_mm / cfg.approach_step_mm)
    assert min(heights) == pytest.approx(heights[0] - n_steps * cfg.approach_step_mm, abs=1e-9)
    assert sensor.reads == n_steps + 1  # at the start and after every step


def test_a_tilted_approach_puts_the_sensing_axes_in_its_vertical_plane(tmp_path):
    a = np.array([0.5, 0.5, -1.0]) / np.sqrt(1.5)
    n_vertical = np.cross(a, [0.0, 0.0, 1.0])
    n_vertical /= np.linalg.norm(n_vertical)
    tr, arm, sensor = _flat_tracker()
    hit = tr.snap_to_surface(P0, a)
    assert hit[2] == pytest.approx(FLAT_Z, abs=0.05)
    for m in arm.moves:
        assert np.allclose(tr.mount.axes_world(m[1]) @ n_vertical, 0.0, atol=2e-3)
    yaw = arm.moves[0][1].yaw
    assert abs(yaw) > 10.0  # not the vertical approach's yaw
    # a fault: the retraction keeps that yaw
    sensor.fail[sensor.reads + 3] = RigTimeout("joystick: no frame")
    with pytest.raises(RigTimeout):
        tr.snap_to_surface(P0, a)
    assert arm.calls[-2][1].yaw == yaw and np.allclose(_tip(tr, arm.calls[-2][1]),
                                                       _tip(tr, arm.moves[-2][1]) - 3.0 * a, atol=1e-9)


def test_a_fault_before_any_move_retracts_from_where_the_arm_is(tmp_path):
    # no target commanded yet: from the arm's last known pose, else from WHERE
    tr, arm, _ = _flat_tracker()
    here = tr.mount.flange_for_tip(P0 + [0.0, 0.0, 5.0], 0.0)
    arm.rig.set_pose(here)
    arm.fail[0] = ConnectionLost("gone")
    r = tr.probe(P0, PROBES[:1], DOWN, FU, FV)
    assert r.stop_reason == STOP_ERROR and r.retracted is True
    assert arm.calls[1] == ("WHERE",)
    _retracted_then_stopped(tr, arm, here, UP)
    tr, arm, _ = _flat_tracker()
    known = arm.last_pose = tr.mount.flange_for_tip(P0 + [0.0, 0.0, 7.0], 0.0)
    arm.fail[0] = ConnectionLost("gone")
    r = tr.probe(P0, PROBES[:1], DOWN, FU, FV)
    assert r.retracted is True and ("WHERE",) not in arm.calls
    _retracted_then_stopped(tr, arm, known, UP)


@pytest.mark.parametrize("known", [False, True])
def test_a_fault_before_any_move_retracts_without_turning_the_wrist(known):
    # the arm at yaw 30 deg, no target commanded yet: the retraction keeps that yaw (a wrist
    # turn would swing an off-axis pin across the surface), whether the pose comes from the
    # driver's last known pose or from WHERE
    tr, arm, _ = _flat_tracker()
    here = tr.mount.flange_for_tip(P0 + [0.0, 0.0, 5.0], 30.0)
    arm.rig.set_pose(here)
    if known:
        arm.last_pose = here
    arm.fail[0] = ConnectionLost("gone")
    r = tr.probe(P0, PROBES[:1], DOWN, FU, FV)
    assert r.stop_reason == STOP_ERROR and r.retracted is True
    assert (("WHERE",) in arm.calls) is not known
    _retracted_then_stopped(tr, arm, here, UP)
    assert arm.calls[-2][1].yaw == 30.0


def test_trace_names_unnamed_planes_and_refuses_short_curves(tmp_path):
    class Plane:
        def __init__(self, normal, approach):
            self.normal, self.approach = normal, approach

    planes = [Plane([0.0, 1.0, 0.0], DOWN), Plane([1.0, 0.0, 0.0], DOWN)]
    tr, arm, _ = _flat_tracker()
    curves = tr.trace(P0, planes, 1.5, 0.4)
    assert [c.name for c in curves] == ["curve0", "curve1"] and [r.name for r in tr.results] == ["curve0", "curve1"]
    assert [c.name for c in tr.trace(P0, [_P([0.0, 1.0, 0.0], DOWN, "mine")], 1.5, 0.4)] == ["mine"]
    # the spacing asked for, along the flat top
    steps = np.linalg.norm(np.diff(curves[0].points, axis=0), axis=1)
    assert np.median(steps) == pytest.approx(0.4, rel=0.05)
    n = min(len(c) for c in curves)
    assert n >= 5
    tr, _, _ = _flat_tracker(min_points=n)  # exactly min_points contacts: enough
    assert len(tr.trace(P0, planes, 1.5, 0.4)) == 2
    tr, _, _ = _flat_tracker(min_points=n + 1)
    from toolkit.sensing import CurveTooShort

    with pytest.raises(CurveTooShort) as info:
        tr.trace(P0, planes, 1.5, 0.4)
    short = [r for r in tr.results if r.n_contacts == n]
    assert [t.name for t in info.value.results] == [r.name for r in short]
    for t, r in zip(info.value.results, short):
        assert (t.curve is r.curve and t.n_requested == 0 and t.n_contacts == n and t.n_misses == 0
                and t.n_gaps == 0 and t.too_short is True)
    assert str(info.value).startswith(f"curve too short: {short[0].name}: {n} contacts of 0 requested (0 missed "
                                      f"the mesh, 0 beyond the reach limit), need {n + 1}")


def test_sense_tracks_at_half_a_millimetre_by_default(tmp_path):
    tr, _, _ = _flat_tracker()
    curve = tr.sense(P0, [0.0, 1.0, 0.0], DOWN, 2.0)
    assert curve.name == "curve"
    assert np.median(np.linalg.norm(np.diff(curve.points, axis=0), axis=1)) == pytest.approx(0.5, rel=0.05)


# ----------------------------------------------------------------------------- the control loop's rules, in process

Y_PLANE = np.array([0.0, 1.0, 0.0])  # tracks along x over the flat top


def test_contact_is_lost_after_lost_steps_readings_below_the_threshold_in_a_row():
    tr, _, sensor = _flat_tracker(lost_steps=3)
    r = tr.track_curve(P0, Y_PLANE, DOWN, 5.0, 0.5)
    assert r.complete
    a0 = next(i for i, f in enumerate(sensor.seen) if np.hypot(*f) >= tr.config.contact_threshold_n)
    first = a0 + 8  # in the first half's tracking (settled, 10 steps to go)
    for blanks, reason in [(2, STOP_LENGTH), (3, STOP_CONTACT_LOST)]:
        tr, _, sensor = _flat_tracker(lost_steps=3)
        sensor.blank = set(range(first, first + blanks))
        r = tr.track_curve(P0, Y_PLANE, DOWN, 5.0, 0.5)
        assert r.stop_reason == reason, blanks


def test_the_halves_split_at_p_without_taking_its_contacts_twice(tmp_path):
    tr, _, _ = _flat_tracker(tmp_path)
    spacing = 0.5
    r = tr.track_curve(P0, Y_PLANE, DOWN, 3.0, spacing, name="c")
    tr.log.close()
    t0 = np.cross(Y_PLANE, DOWN)
    recs = [x for x in _records(tmp_path) if x["type"] == "contact"]
    plus = np.array([x["point_mm"] for x in recs if x["half"] == 1])
    minus = np.array([x["point_mm"] for x in recs if x["half"] == -1])
    assert abs((plus[0] - P0) @ t0) < 0.5 * spacing  # the first half starts at p
    s_minus = (minus - P0) @ -t0
    assert np.all(s_minus >= 0.5 * spacing) and s_minus[0] < 1.5 * spacing  # the second from half a step on
    assert np.all(np.diff((r.curve.points - P0) @ t0) > 0)
    # each record: its number within the half, the reading and the flange pose it came from
    for h, pts in ((1, plus), (-1, minus)):
        assert [x["i"] for x in recs if x["half"] == h] == list(range(len(pts)))
    for x in recs:
        flange = Pose(*x["flange"])
        f_world = np.asarray(x["force_n"]) @ tr.mount.axes_world(flange)
        assert np.allclose(tr.mount.tip_at_rest(flange) + tr.mount.compliance_mm_per_n * f_world, x["point_mm"],
                           atol=1e-9)


def test_settling_waits_for_settle_steps_readings_within_the_tolerance(tmp_path):
    # a soft object (0.2 N per approach step) and a threshold near the force: the approach's
    # last reading can already be within the tolerance
    for cfg in [dict(contact_threshold_n=0.95, settle_tolerance_n=0.2, settle_steps=2),
                dict(settle_tolerance_n=0.05, settle_steps=3),
                dict(settle_tolerance_n=1e-9, max_settle_steps=5)]:  # never calm: the timeout settles
        tr, _, sensor = _flat_tracker(tmp_path, stiffness=5.0, **cfg)
        tr.track_curve(P0, Y_PLANE, DOWN, 1.0, 0.5, name="c")
        tr.log.close()
        c = tr.config
        mags = [float(np.hypot(*f)) for f in sensor.seen]
        a0 = next(i for i, m in enumerate(mags) if m >= c.contact_threshold_n)  # the approach's contact
        calm, k = 0, 0
        while True:  # the documented rule, over the tracking readings from a0 on
            calm = calm + 1 if abs(c.force_n - mags[a0 + k]) <= c.settle_tolerance_n else 0
            if calm >= c.settle_steps or k >= c.max_settle_steps:
                break
            k += 1
        first = next(x for x in _records(tmp_path) if x["type"] == "contact")
        assert first["force_n"] == sensor.seen[a0 + k].tolist(), cfg
        (tmp_path / "log.jsonl").unlink()


@pytest.mark.parametrize("window, min_points, spacing", [(3.0, 4, 0.1), (3.0, 6, 0.25)])
def test_the_tangent_is_fitted_over_the_documented_window(monkeypatch, tmp_path, window, min_points, spacing):
    import toolkit.rig.tracker as tracker_module

    calls = []
    real = tracker_module.tangent_from_contacts

    def spy(contacts, plane_normal, forward):
        calls.append(np.array(contacts))
        return real(contacts, plane_normal, forward)

    monkeypatch.setattr(tracker_module, "tangent_from_contacts", spy)
    tr, _, _ = _flat_tracker(tmp_path, tangent_window_mm=window, tangent_start_mm=0.5, tangent_min_points=min_points)
    tr.track_curve(P0, Y_PLANE, DOWN, 4.0, spacing, name="c")
    tr.log.close()
    c = tr.config
    recs = [x for x in _records(tmp_path) if x["type"] == "contact"]
    halves = {h: np.array([x["point_mm"] for x in recs if x["half"] == h]) for h in (1, -1)}
    assert len(calls) > 10
    starts = {}
    for cs in calls:
        h = 1 if any(np.array_equal(cs[-1], q) for q in halves[1]) else -1
        pts = halves[h]
        m = next(i for i, q in enumerate(pts) if np.array_equal(q, cs[-1])) + 1  # contacts so far
        starts.setdefault(h, (cs, m))
        d = np.linalg.norm(cs - cs[-1], axis=1)
        # the contacts back from the last until one is tangent_window_mm away, and at least
        # tangent_min_points of them
        assert len(cs) >= min(c.tangent_min_points, m)
        assert np.all(d[1:len(cs) - c.tangent_min_points + 1] < c.tangent_window_mm)
        assert d[0] >= c.tangent_window_mm or np.array_equal(cs[0], pts[0])
    assert set(starts) == {1, -1}
    for h, (cs, m) in starts.items():
        # the fit starts once the half's contacts span tangent_start_mm, not a step earlier
        pts = halves[h]
        assert np.linalg.norm(pts[m - 1] - pts[0]) >= c.tangent_start_mm
        assert np.linalg.norm(pts[m - 2] - pts[0]) < c.tangent_start_mm
    assert max(np.linalg.norm(cs[0] - cs[-1]) for cs in calls) >= window  # the window did reach its length


def test_a_pin_beside_the_flange_axis_is_tracked_at_its_yaw():
    # the pin 5 mm off the flange's axis, and a plane whose best yaw is not 0, on the sphere
    # (a flat face would hide a wrong offset or wrong axes: its force is the same everywhere)
    from toolkit.rig.joystick import SensorMount

    rig = SimulatedRig(AnalyticWorld(sphere_surface()), mount=SensorMount(pin_offset_mm=(5.0, 0.0, -60.0)),
                       stiffness_n_per_mm=50.0)
    arm = _Arm(rig)
    tr = ContourTracker(arm, _Sensor(rig), rig.mount, TrackerConfig())
    x_plane = np.array([1.0, 0.0, 0.0])
    r = tr.track_curve(TOP, x_plane, DOWN, 4.0, 0.5)
    assert r.complete and abs(arm.moves[-1][1].yaw) > 45.0
    pts = r.curve.points
    assert np.max(np.abs((pts - TOP) @ x_plane)) < 1e-3  # in the sampling plane
    dist = np.linalg.norm(pts - CENTRE, axis=1) - RADIUS  # inside by force / stiffness, no more
    assert np.all(dist <= 1e-3) and np.all(dist >= -1.25 / 50.0 - 1e-3), (dist.min(), dist.max())


def test_the_lift_after_a_probe_that_touched_nothing_is_guarded_too(tmp_path):
    offsets = [[0.0, 0.0], [0.0, 60.0]]  # the second beside the box
    tr, arm, _ = _prober(tmp_path)
    assert _probe(tr, offsets=offsets).stop_reason == STOP_NO_CONTACT
    n_lift = len(arm.moves) - 1
    reading = ForceReading(np.array([0.0, 4.0]), (0, 0), 7, False)
    tr, arm, _ = _guarded_prober(tmp_path, at=n_lift, tripped=reading, stopped=True)
    r = _probe(tr, offsets=offsets, name="lift")
    assert r.stop_reason == STOP_FORCE_LIMIT and r.n_contacts == 1 and tr.monitor.guarded == n_lift + 1
    _retracted_then_stopped(tr, arm, arm.moves[n_lift - 1][1], UP, calls_before=("MOVE", "RESET"))


# ----------------------------------------------------------------------------- small pieces


def test_cross_is_the_cross_product():
    from toolkit.rig.tracker import _cross

    rng = np.random.default_rng(4)
    for a, b in rng.normal(size=(20, 2, 3)):
        assert np.allclose(_cross(a, b), np.cross(a, b), rtol=1e-14, atol=1e-14)


def test_tangent_from_contacts_is_exact_on_a_parabola_across_its_chord():
    # h = 0.05 s^2 over a chord from s = -2 to 2 (tilted in the plane by 30 deg): the fit is
    # exact, its slope at the last point is 0.2
    n = np.array([0.0, 1.0, 0.0])
    c, s_ = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    et, en = np.array([c, 0.0, s_]), np.cross(n, [c, 0.0, s_])
    s = np.linspace(-2.0, 2.0, 6)
    pts = np.array([10.0, 5.0, 3.0]) + s[:, None] * et + (0.05 * s**2)[:, None] * en
    true = (et + 0.2 * en) / np.linalg.norm(et + 0.2 * en)
    assert np.allclose(tangent_from_contacts(pts, n, et), true, atol=1e-12)
    # forward the other way: the same line, the other sense
    assert np.allclose(tangent_from_contacts(pts, n, -et), -true, atol=1e-12)
    # contacts straying off the plane: the tangent stays in it, the in-plane part unchanged
    off = pts + np.outer(np.linspace(0.0, 0.3, 6), n)
    t = tangent_from_contacts(off, n, et)
    assert abs(t @ n) < 1e-12 and np.allclose(t, true, atol=1e-12)
    # two points: the chord; one point, or two at the same place: none
    assert np.allclose(tangent_from_contacts(pts[[0, 5]], n, et), et, atol=1e-12)
    assert tangent_from_contacts(pts[[2, 2]], n, et) is None


def test_arrival_tolerance_must_be_positive():
    rig = _stepped_rig()
    with pytest.raises(ValueError, match=r"^arrival_tolerance_mm must be > 0 mm, got 0$"):
        ContourTracker(_Arm(rig), _Sensor(rig), rig.mount, arrival_tolerance_mm=0)


def test_a_half_ends_after_its_steps_and_each_step_is_timed():
    # 30 mm at 0.5 mm steps needs 60 steps; the factor allows ceil(0.1 * 60) + 10 = 16, plus
    # max_settle_steps
    tr, _, _ = _flat_tracker(max_steps_factor=0.1, max_settle_steps=40)
    r = tr.track_curve(P0, Y_PLANE, DOWN, 30.0, 0.5)
    assert r.stop_reason == "max_steps" and not r.complete and r.steps == 16 + 40
    assert len(tr.step_times_s) == r.steps and all(0.0 < t < 1.0 for t in tr.step_times_s)


def test_a_tilted_sampling_plane_counts_only_the_in_plane_force(tmp_path):
    # the arm's four axes cannot put the sensing axes in a tilted plane: part of the measured
    # force is across it, and the thresholds and the recorded forces use the rest
    # (a soft object, 0.05 N per approach step, so the threshold's crossing is resolved)
    n = np.array([0.0, np.cos(np.radians(30.0)), np.sin(np.radians(30.0))])
    tr, arm, sensor = _flat_tracker(tmp_path, stiffness=1.0)
    r = tr.track_curve(P0, n, DOWN, 2.0, 0.5, name="tilt")
    tr.log.close()
    assert r.n_contacts > 3
    axes = tr.mount.axes_world(Pose(0.0, 0.0, 0.0, arm.moves[0][1].yaw))
    f_world = np.array(sensor.seen) @ axes
    mags = np.linalg.norm(f_world - np.outer(f_world @ n, n), axis=1)
    assert np.abs(f_world @ n).max() > 0.1
    thr = tr.config.contact_threshold_n
    recs = [x for x in _records(tmp_path) if x["type"] == "contact"]
    logged = np.array([x["force_n"] for x in recs]) @ axes
    expect = np.linalg.norm(logged - np.outer(logged @ n, n), axis=1)
    assert np.allclose(np.sort(r.forces_n), np.sort(expect), rtol=1e-12)
    # the approach stopped at the first reading whose in-plane force reached the threshold: a
    # transit, one approach step per reading below it, then the first tracking step
    a0 = int(np.argmax(mags >= thr))
    assert a0 > 0 and mags[a0 - 1] < thr
    speeds = [m[2] for m in arm.moves]
    c = tr.config
    assert speeds[0] == c.speed_mm_s and speeds[1:1 + a0] == [c.approach_speed_mm_s] * a0
    assert speeds[1 + a0] == c.speed_mm_s


def test_track_curve_checks_its_input_and_logs_the_plane(tmp_path):
    tr, arm, _ = _flat_tracker(tmp_path)
    bad = [((P0[:2], Y_PLANE, DOWN, 2.0, 0.5), r"^reference must have shape \(3,\)"),
           ((P0, [0.0, 0.0, 0.0], DOWN, 2.0, 0.5), "^plane_normal must be a non-zero direction"),
           ((P0, Y_PLANE, [0.0, 0.0, 0.0], 2.0, 0.5), "^approach must be a non-zero direction"),
           ((P0, Y_PLANE, [0.0, 1.0, 0.0], 2.0, 0.5), "^c: approach is perpendicular to the sampling plane$"),
           ((P0, Y_PLANE, DOWN, 0.0, 0.5), r"^half_length_mm and spacing_mm must be > 0, got 0.0, 0.5$"),
           ((P0, Y_PLANE, DOWN, 2.0, 0.0), r"^half_length_mm and spacing_mm must be > 0, got 2.0, 0.0$"),
           ((P0, Y_PLANE, DOWN, -1.0, -1.0), r"^half_length_mm and spacing_mm must be > 0, got -1.0, -1.0$")]
    for args, what in bad:
        with pytest.raises(ValueError, match=what):
            tr.track_curve(*args, name="c")
    assert arm.calls == [] and not (tmp_path / "log.jsonl").exists()
    # the approach's part along the plane normal is dropped; a short half length is fine
    a = np.array([0.0, 0.3, -1.0])
    r = tr.track_curve(P0, Y_PLANE, a, 0.6, 0.2)
    assert r.complete and r.name == "curve" and np.allclose(r.curve.approach, DOWN, atol=1e-12)
    tr.log.close()
    assert _records(tmp_path)[0] == {"type": "curve", "name": "curve", "reference": P0.tolist(),
                                     "plane_normal": Y_PLANE.tolist(), "approach": [0.0, 0.0, -1.0]}
    tr, _, _ = _flat_tracker()
    r = tr.track_curve(P0, Y_PLANE, DOWN, 2.0)  # at 0.5 mm by default
    assert np.median(np.linalg.norm(np.diff(r.curve.points, axis=0), axis=1)) == pytest.approx(0.5, rel=0.05)


def test_the_tracker_defaults_and_its_monitor():
    from toolkit.rig.joystick import SensorMount
    from toolkit.rig.monitor import ForceMonitor

    rig = _stepped_rig()
    arm, sensor = _Arm(rig), _Sensor(rig)
    tr = ContourTracker(arm, sensor)
    assert tr.mount == SensorMount() and tr.config == TrackerConfig() and tr.monitor is None and tr.log is None
    tr = ContourTracker(arm, sensor, config=TrackerConfig(force_limit_n=2.5), monitor=True)
    m = tr.monitor
    assert isinstance(m, ForceMonitor) and m.robot is arm and m.sensor is sensor and m.limit_n == 2.5


class _RampWorld:
    """The half space below the plane ``z = FLAT_Z + slope (x - P0[0])`` (mm)."""

    def __init__(self, slope):
        self.slope = slope
        self.normal = np.array([-slope, 0.0, 1.0]) / np.hypot(slope, 1.0)

    def penetration(self, points):
        x = np.asarray(points, float)
        depth = (FLAT_Z + self.slope * (x[:, 0] - P0[0]) - x[:, 2]) * self.normal[2]
        return np.maximum(depth, 0.0), np.tile(self.normal, (len(x), 1))


def test_between_halves_the_pin_lifts_above_every_contact_then_returns_over_p():
    rig = SimulatedRig(_RampWorld(0.2), stiffness_n_per_mm=50.0)
    arm = _Arm(rig)
    tr = ContourTracker(arm, _Sensor(rig), rig.mount, TrackerConfig())
    r = tr.track_curve(P0, Y_PLANE, DOWN, 3.0, 0.5)
    assert r.complete and r.retracted is False and r.steps == len(tr.step_times_s) > 0
    high = np.max(r.curve.points[:, 2]) - FLAT_Z
    assert high > 0.5  # the ramp rises along the first half
    tips = [_tip(tr, m[1]) for m in arm.moves]
    # after each half: straight up to standoff_mm above the highest contact so far (or above
    # p, when all are below it), at the approach speed, then over p at the tracking speed
    c = tr.config
    lifts = [i for i in range(1, len(tips)) if tips[i][2] - tips[i - 1][2] > 0.6]
    assert len(lifts) == 2
    t0 = np.cross(Y_PLANE, DOWN)
    first = r.curve.points[(r.curve.points - P0) @ t0 > 0]  # the first half's (downhill here)
    for i, top in zip(lifts, [max(np.max(first[:, 2]) - FLAT_Z, 0.0), high]):
        z = FLAT_Z + top + c.standoff_mm
        assert np.allclose(tips[i], [tips[i - 1][0], tips[i - 1][1], z], atol=1e-9)
        assert arm.moves[i][2] == c.approach_speed_mm_s
        assert np.allclose(tips[i + 1], [P0[0], P0[1], z], atol=1e-9) and arm.moves[i + 1][2] == c.speed_mm_s
    assert np.max(first[:, 2]) < FLAT_Z  # so the first lift is to standoff_mm above p


def test_a_half_that_loses_the_contact_at_once_lifts_standoff_above_p():
    tr, arm, sensor = _flat_tracker()
    a0 = 41  # the approach's contact on the flat top: its 42nd reading (2 mm at 0.05 mm steps)
    sensor.blank = {a0 + 1, a0 + 2, a0 + 3}
    r = tr.track_curve(P0, Y_PLANE, DOWN, 2.0, 0.5)
    assert r.stop_reason == STOP_CONTACT_LOST and r.curve is None and r.error is None and r.steps == 3
    assert np.allclose(_tip(tr, arm.moves[-1][1]), P0 + tr.config.standoff_mm * UP, atol=1e-9)


def test_a_trip_during_a_guarded_tracking_step_retracts_along_the_normal():
    reading = ForceReading(np.array([0.0, 4.0]), (0, 0), 7, False)
    tr, arm, _ = _flat_tracker(monitor=True)
    tr.monitor = _Monitor(arm, at=50, tripped=reading, stopped=True)  # the approach takes 42 moves
    r = tr.track_curve(P0, Y_PLANE, DOWN, 3.0, 0.5)
    assert r.stop_reason == STOP_FORCE_LIMIT and r.retracted and r.n_contacts > 0 and tr.safety_stops == 1
    assert tr.monitor.guarded == 51 and arm.moves[50][2] == tr.config.speed_mm_s  # a tracking step
    # from the last target reached, along the normal estimate (straight up on the flat top)
    _retracted_then_stopped(tr, arm, arm.moves[49][1], UP, calls_before=("MOVE", "RESET"))


@pytest.mark.parametrize("which", ["lift", "over p"])
def test_the_lift_and_the_move_over_p_between_halves_are_guarded(which):
    tr, arm, _ = _flat_tracker()
    tr.track_curve(P0, Y_PLANE, DOWN, 2.0, 0.5)
    tips = [_tip(tr, m[1]) for m in arm.moves]
    lift = next(i for i in range(1, len(tips)) if tips[i][2] - tips[i - 1][2] > 0.6)
    at = lift if which == "lift" else lift + 1
    reading = ForceReading(np.array([0.0, 4.0]), (0, 0), 7, False)
    tr, arm, _ = _flat_tracker(monitor=True)
    tr.monitor = _Monitor(arm, at=at, tripped=reading, stopped=True)
    r = tr.track_curve(P0, Y_PLANE, DOWN, 2.0, 0.5)
    assert r.stop_reason == STOP_FORCE_LIMIT and r.retracted and tr.monitor.guarded == at + 1
    _retracted_then_stopped(tr, arm, arm.moves[at - 1][1], UP, calls_before=("MOVE", "RESET"))


def test_an_interrupted_curve_is_closed_in_the_log(tmp_path):
    tr, arm, sensor = _flat_tracker(tmp_path)
    sensor.fail[50] = KeyboardInterrupt()
    with pytest.raises(KeyboardInterrupt):
        tr.track_curve(P0, Y_PLANE, DOWN, 2.0, 0.5, name="cut")
    tr.log.close()
    _retracted_then_stopped(tr, arm, arm.moves[-2][1], UP)
    assert _records(tmp_path)[-1] == {"type": "end", "curve": "cut", "reason": "interrupted", "error": None,
                                      "retracted": True}


def test_each_curve_ends_with_its_record_in_the_log(tmp_path):
    tr, arm, _ = _flat_tracker(tmp_path)
    tr.track_curve(P0, Y_PLANE, DOWN, 1.0, 0.5, name="ok")
    arm.fail[len(arm.moves) + 50] = ConnectionLost("gone")
    tr.track_curve(P0, Y_PLANE, DOWN, 1.0, 0.5, name="bad")
    tr.log.close()
    ends = [x for x in _records(tmp_path) if x["type"] == "end"]
    assert ends == [{"type": "end", "curve": "ok", "reason": STOP_LENGTH, "error": None},
                    {"type": "end", "curve": "bad", "reason": STOP_ERROR, "error": "ConnectionLost: gone"}]
    assert [r.name for r in tr.results] == ["ok", "bad"]


@pytest.mark.parametrize("at", [50, 5])  # a tracking step, an approach step
def test_a_trip_in_a_tracking_step_at_a_yaw_retracts_at_that_yaw(at):
    reading = ForceReading(np.array([0.0, 4.0]), (0, 0), 7, False)
    tr, arm, _ = _flat_tracker(monitor=True)
    tr.monitor = _Monitor(arm, at=at, tripped=reading, stopped=True)
    r = tr.track_curve(P0, [1.0, 0.0, 0.0], DOWN, 3.0, 0.5)  # tracks along y: a yaw of 90 deg
    assert r.stop_reason == STOP_FORCE_LIMIT and abs(arm.moves[at - 1][1].yaw) > 45.0
    assert [c[0] for c in arm.calls[-4:]] == ["MOVE", "RESET", "MOVE", "STOP"]
    assert arm.calls[-2][1].yaw == arm.moves[at - 1][1].yaw
    # along the normal estimate, up to the start-up's tilt
    back = _tip(tr, arm.calls[-2][1]) - _tip(tr, arm.moves[at - 1][1])
    assert np.allclose(back, tr.config.retract_mm * UP, atol=0.01)


def test_config_thresholds_at_their_boundaries():
    TrackerConfig(lost_threshold_n=0.3, contact_threshold_n=0.3)  # equal: allowed
    TrackerConfig(tangent_start_mm=4.0, tangent_window_mm=4.0)
    for bad in [dict(lost_threshold_n=0.0), dict(contact_threshold_n=1.0, force_n=1.0),
                dict(force_n=3.5, force_limit_n=3.5)]:
        with pytest.raises(ValueError) as info:
            TrackerConfig(**bad)
        assert str(info.value).startswith("need 0 < lost_threshold_n <= contact_threshold_n < force_n < force_limit_n, got ")


def test_best_yaw_is_the_grid_yaw_of_least_out_of_plane_axes():
    from toolkit.rig.joystick import SensorMount

    yaws = np.round(np.arange(-1800, 1801) * 0.1, 10)
    # the default axes (tool x and z), and axes mixing x with z and along y
    for mount, (az, tilt) in [(m, d) for m in (SensorMount(), SensorMount(axes=((0.8, 0.0, 0.6), (0.0, 1.0, 0.0))))
                              for d in [(30.3, 0.0), (-47.0, 25.0), (100.0, 60.0)]]:
        n = np.array([np.cos(np.radians(az)) * np.cos(np.radians(tilt)),
                      np.sin(np.radians(az)) * np.cos(np.radians(tilt)), np.sin(np.radians(tilt))])
        cost = np.array([np.sum((mount.axes_world(Pose(0.0, 0.0, 0.0, y)) @ n) ** 2) for y in yaws])
        best = yaws[cost <= cost.min() + 1e-12]
        expect = best[np.argmin(np.abs(best))]
        assert best_yaw(mount, n) == pytest.approx(expect, abs=1e-9), (az, tilt)
    assert best_yaw(SensorMount(), np.array([np.cos(np.radians(30.3)), np.sin(np.radians(30.3)), 0.0])) == \
        pytest.approx(-59.7, abs=1e-9)  # to the 0.1 deg of the grid


def test_a_trip_in_the_first_transit_retracts_from_where_the_arm_is(tmp_path):
    reading = ForceReading(np.array([0.0, 4.0]), (0, 0), 7, False)
    tr, arm, _ = _guarded_prober(tmp_path, at=0, tripped=reading, stopped=True)
    here = arm.rig.get_pose()
    r = _probe(tr)
    assert r.stop_reason == STOP_FORCE_LIMIT and r.retracted
    _retracted_then_stopped(tr, arm, here, UP, calls_before=("MOVE", "RESET", "WHERE"))
