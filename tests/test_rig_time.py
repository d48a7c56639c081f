"""The robot-time model (toolkit.rig.timing) against runs of the tracker on the emulators.

The prediction follows the tracker's move sequence; the emulated controller advances its
modelled clock by ``ArmTiming.move_s`` per MOVE and the joystick by ``read_s`` per reading, so
the counts and the seconds of a run are checked against the prediction, in instant mode here
and in real time once (the one timed test the issue asks for).
"""

from __future__ import annotations

import numpy as np
import pytest

from _rig_helpers import RADIUS, TOP, Bench, BoxWorld, sphere_surface
from toolkit.geometry import sampling_planes
from toolkit.rig.timing import ArmTiming, RobotTime, probing_time, tracking_time
from toolkit.rig.tracker import ContourTracker, TrackerConfig
from toolkit.rig.world import AnalyticWorld

APPROACH = np.array([0.0, 0.0, -1.0])
NORMALS, _, APPROACHES = sampling_planes(APPROACH, [0.0, 60.0, 120.0])
FLAT_TOP = np.array([350.0, 0.0, 55.0])
HALF = 6.2  # not a multiple of the spacings: no tie at the last step


def _flat():
    return BoxWorld([300.0, -50.0, 0.0], [400.0, 50.0, FLAT_TOP[2]])


def _sag(half):
    return RADIUS - np.sqrt(RADIUS**2 - half**2)


def _run_curves(world, p, stiffness, cfg, n_curves, half, spacing, real_time=False, timing=None,
                positioned=False):
    """Track n_curves curves; return the results, elapsed clock, moves, readings, the prediction's
    ``from_mm`` and the wall time. ``positioned``: the arm first goes to the approach start."""
    import time

    kw = {"timing": timing} if timing is not None else {}
    with Bench(world, stiffness_n_per_mm=stiffness, real_time=real_time, **kw) as b:
        tr = ContourTracker(b.robot, b.sensor, b.rig.mount, cfg)
        start = p - cfg.standoff_mm * APPROACH
        if positioned:
            b.robot.move_to(b.rig.mount.flange_for_tip(start, 0.0), 200.0)
        from_mm = float(np.linalg.norm(b.rig.mount.tip_at_rest(b.rig.get_pose()) - start))
        c0, m0, r0, w0 = b.rig.clock_s, b.adept_emu.moves, b.joy_emu.requests, time.perf_counter()
        results = [tr.track_curve(p, NORMALS[i], APPROACHES[i], half, spacing, name=f"c{i}")
                   for i in range(n_curves)]
        wall = time.perf_counter() - w0
        return results, b.rig.clock_s - c0, b.adept_emu.moves - m0, b.joy_emu.requests - r0, from_mm, wall


CASES = [  # world, stiffness N/mm, speed mm/s, spacing mm, count tolerance, seconds tolerance (relative)
    ("flat", 50.0, 5.0, 0.25, 0.0, 1e-3),
    ("flat", 50.0, 40.0, 1.0, 0.0, 1e-3),
    ("flat", 5.0, 20.0, 0.5, 0.0, 3e-3),
    ("flat", 2.0, 40.0, 1.0, 0.0, 0.02),
    ("sphere", 50.0, 10.0, 0.25, 0.01, 0.01),
    ("sphere", 50.0, 30.0, 0.6, 0.01, 0.01),
    ("sphere", 5.0, 20.0, 0.5, 0.02, 0.02),
    ("sphere", 4.0, 10.0, 0.25, 0.02, 0.02),
]


@pytest.mark.parametrize("world,stiffness,speed,spacing,count_tol,time_tol", CASES)
def test_prediction_matches_the_emulated_run(world, stiffness, speed, spacing, count_tol, time_tol):
    cfg = TrackerConfig(speed_mm_s=speed)
    if world == "flat":
        w, p, sag = _flat(), FLAT_TOP, 0.0
    else:
        w, p, sag = AnalyticWorld(sphere_surface()), TOP, _sag(HALF)
    results, clock, moves, readings, from_mm, _ = _run_curves(w, p, stiffness, cfg, 2, HALF, spacing)
    assert all(r.complete for r in results)
    pred = tracking_time(cfg, 2, HALF, spacing, stiffness_n_per_mm=stiffness, sag_mm=sag, from_mm=from_mm)
    assert pred.moves == pytest.approx(moves, rel=count_tol, abs=0)
    assert pred.readings == pytest.approx(readings, rel=count_tol, abs=0)
    assert pred.total_s == pytest.approx(clock, rel=time_tol)
    # each phase is there, and they add up
    assert min(pred.transit_s, pred.approach_s, pred.settle_s, pred.track_s, pred.retract_s) > 0
    d = pred.as_dict()
    assert d["total_s"] == pytest.approx(sum(d[k] for k in ("transit_s", "approach_s", "settle_s",
                                                              "track_s", "retract_s")), rel=1e-12)


def test_phase_figures_follow_the_arm_timing_by_hand():
    """Tracking phase of one flat curve: steps = ceil(half / spacing) per half, each one MOVE of
    ``spacing`` (trapezoidal: d / v + v / a, plus the overhead) and one reading."""
    timing = ArmTiming()
    cfg = TrackerConfig(speed_mm_s=20.0)
    pred = tracking_time(cfg, 1, 6.2, 0.5, timing=timing)
    steps = 2 * 13
    per = timing.move_overhead_s + 0.5 / 20.0 + 20.0 / timing.accel_mm_s2 + timing.read_s
    assert pred.track_s == pytest.approx(steps * per, rel=1e-12)
    # two halves, three curves: three times the time of one (the arm starts at the approach start)
    three = tracking_time(cfg, 3, 6.2, 0.5, timing=timing)
    assert three.total_s == pytest.approx(3 * pred.total_s, rel=1e-12)
    assert three.moves == 3 * pred.moves and three.readings == 3 * pred.readings


def test_prediction_rejects_bad_input():
    cfg = TrackerConfig()
    with pytest.raises(ValueError, match="n_curves"):
        tracking_time(cfg, 0, 5.0, 0.5)
    with pytest.raises(ValueError, match="sag_mm must be one value or one per curve"):
        tracking_time(cfg, 3, 5.0, 0.5, sag_mm=[0.1, 0.2])
    with pytest.raises(ValueError, match="stiffness_n_per_mm"):
        tracking_time(cfg, 1, 5.0, 0.5, stiffness_n_per_mm=0.0)
    with pytest.raises(ValueError, match="max_approach_mm"):
        probing_time(cfg, np.array([[1.0, 0.0]]), sag_mm=10.0)
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        probing_time(cfg, np.zeros((3, 3)))


def test_robot_time_total_and_dict():
    t = RobotTime(1.0, 2.0, 0.5, 3.0, 0.25, 10, 8)
    assert t.total_s == 6.75
    assert t.as_dict()["moves"] == 10 and t.as_dict()["readings"] == 8


def test_real_time_run_takes_the_predicted_wall_time():
    """The issue's check: in real-time mode a short plan's measured wall time and the
    prediction agree within 10 %, and instant mode's modelled clock agrees with it too.

    The modelled cost of a step is tens of ms (a MOVE's overhead and motion plus a reading)
    against about a millisecond of host work, so a loaded machine stays well inside 10 %.
    """
    cfg = TrackerConfig(speed_mm_s=20.0, standoff_mm=0.5)
    half, spacing = 1.6, 0.5
    pred = tracking_time(cfg, 1, half, spacing, stiffness_n_per_mm=50.0)
    assert 1.0 < pred.total_s < 4.0  # short enough for a unit test, long enough to measure
    runs = {}
    for real_time in (False, True):
        results, clock, moves, readings, from_mm, wall = _run_curves(
            _flat(), FLAT_TOP, 50.0, cfg, 1, half, spacing, real_time=real_time, positioned=True)
        assert results[0].complete
        runs[real_time] = (clock, wall, moves, readings, from_mm)
    assert runs[True][4] == pytest.approx(0.0, abs=1e-3)
    clock_i, wall_i, moves_i, readings_i, _ = runs[False]
    clock_r, wall_r, moves_r, readings_r, _ = runs[True]
    assert (moves_i, readings_i) == (moves_r, readings_r) == (pred.moves, pred.readings)
    assert clock_i == pytest.approx(pred.total_s, rel=1e-3)
    assert clock_r == pytest.approx(clock_i, rel=1e-9)
    assert wall_r == pytest.approx(pred.total_s, rel=0.10)
    assert wall_i < 0.5 * pred.total_s  # instant mode does not wait


def test_the_demo_reports_its_robot_time_beside_the_host_time(tmp_path):
    """``run_demo``'s ``time``: the rig's clock against the prediction by phase, and host time.

    The demo's point has its normal 14 degrees from the approach, which the prediction does
    not model (its approaches take a step or two more): within 5 % here.
    """
    from toolkit.rig.demo import run_demo

    out = run_demo(world="analytic", half_length_mm=3.0, log_path=tmp_path / "log.jsonl")
    t = out["time"]
    assert out["complete"] and not t["real_time"]
    assert t["robot_s"] == pytest.approx(t["predicted"]["total_s"], rel=0.05)
    assert t["moves"] == pytest.approx(t["predicted"]["moves"], rel=0.05)
    assert t["predicted_error"] == pytest.approx(t["robot_s"] / t["predicted"]["total_s"] - 1, rel=1e-12)
    assert 0 < t["host_cpu_s"] <= t["process_cpu_s"] and t["wall_s"] < t["robot_s"]
    assert out["estimate_cpu_s"] > 0


def test_the_protective_stops_readings_overlap_the_moves_on_the_emulator_clock(tmp_path, monkeypatch):
    """``rig touch --emulate`` runs with the force monitor, which reads the joystick while each
    guarded MOVE is in flight (on the rig, during the move). The instantly modelled emulator
    would add those readings (a host-speed-dependent number) to its clock: the session takes
    them out, so its robot seconds are the same with and without the monitor (within 1e-6)."""
    import toolkit.rig.session as session_mod
    from test_rig_touch import _plan
    from toolkit.rig.plan_file import read_tracking_plan

    plan = read_tracking_plan(_plan(tmp_path, half=2.0, azimuths=[0.0, 90.0]))
    with_monitor = session_mod.run_session(plan, tmp_path / "on", emulate=True)["robot_time"]
    real = session_mod.ContourTracker
    monkeypatch.setattr(session_mod, "ContourTracker", lambda *a, monitor, **kw: real(*a, monitor=False, **kw))
    without = session_mod.run_session(plan, tmp_path / "off", emulate=True)["robot_time"]
    assert with_monitor["monitor_readings"] > 0 and without["monitor_readings"] == 0
    assert with_monitor["readings"] == without["readings"] + with_monitor["monitor_readings"]
    assert with_monitor["robot_s"] == pytest.approx(without["robot_s"], rel=1e-6)
    # flat enough at +-2 mm on the ellipsoid's top: the flat-object prediction within 1 %
    assert without["robot_s"] == pytest.approx(without["predicted"]["total_s"], rel=0.01)
    summary = (tmp_path / "on" / "summary.txt").read_text()
    assert f"protective stop's {with_monitor['monitor_readings']} readings during moves overlap them" in summary
    assert "the prediction assumes a flat object" in summary and "left out" in summary
