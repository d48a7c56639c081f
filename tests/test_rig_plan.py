"""Tracking plan files and their execution on the emulators; grid probing on the rig.

Plan files: a round trip reads back equal, every bad key is an error naming the file and the
key. Execution: a curves plan and a grid plan on the built-in ellipsoid give contacts on the
exact surface and the predicted robot time. Grid probing: contacts on the exact sphere, and
every fault ends in a retract-and-STOP with the probes so far kept and logged.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from _rig_helpers import CENTRE, RADIUS, TOP, Bench, sphere_surface
from toolkit.analytic import Posed, project_to_surface
from toolkit.cli import main
from toolkit.mesh import builtin_surface
from toolkit.rig.errors import ConnectionLost, ForceLimit, RigTimeout
from toolkit.rig.plan_file import PlanError, TrackingPlan, execute_plan, read_tracking_plan, write_tracking_plan
from toolkit.rig.dynamics import ContactDynamics
from toolkit.rig.timing import probing_time
from toolkit.rig.tracker import (
    STOP_DONE,
    STOP_ERROR,
    STOP_NO_CONTACT,
    STOP_SATURATION,
    ContactLog,
    ContourTracker,
    TrackerConfig,
    load_probe_log,
)
from toolkit.rig.world import AnalyticWorld

ROOT = Path(__file__).resolve().parents[1]
APPROACH = np.array([0.0, 0.0, -1.0])
PLACEMENT = np.array([350.0, 0.0, 40.0])
ELLIPSOID_TOP = PLACEMENT + [0.0, 0.0, 20.0]  # semi-axes 40, 30, 20: the top is at z = 20
GRID = np.array([[u, v] for u in (-3.0, 0.0, 3.0) for v in (-3.0, 0.0, 3.0)])


def _curves_plan(**kw):
    args = dict(reference_mm=tuple(ELLIPSOID_TOP), approach=(0.0, 0.0, -1.0), azimuths_deg=(0.0, 90.0),
                half_length_mm=3.2, spacing_mm=0.5, speed_mm_s=25.0, stiffness_n_per_mm=50.0,
                emulate_mesh="builtin:ellipsoid", predicted={"robot_s": 12.5, "k1_rel_error": 0.02})
    args.update(kw)
    return TrackingPlan(**args)


def _grid_plan(**kw):
    args = dict(reference_mm=tuple(ELLIPSOID_TOP), approach=(0.0, 0.0, -2.0), strategy="grid",
                grid_offsets_mm=tuple(map(tuple, GRID)), speed_mm_s=30.0, emulate_mesh="builtin:ellipsoid")
    args.update(kw)
    return TrackingPlan(**args)


def _ellipsoid_distance(points):
    """Distance (mm, >0 outside) of points to the exact placed ellipsoid, along the approach."""
    surface = Posed(builtin_surface("ellipsoid"), np.eye(3), PLACEMENT)
    foot = project_to_surface(surface, points, direction=APPROACH)
    return (points - foot) @ -APPROACH


BOTTLE_NECK = (373.5869987622396, 0.0, 40.0)  # on the built-in bottle's neck, placed at PLACEMENT


def test_the_first_curve_of_a_run_tracks_with_contact_dynamics(tmp_path):
    # The first curve (the horizontal plane, azimuth 0) starts with the transit from the home
    # pose, which passes the pin through the neck and leaves it 0.15 s before the standoff;
    # the emulator once carried that contact's force into the first reading of the guarded
    # approach (ContactDynamics.max_substep_mm), so the approach "touched" at the standoff
    # and the curve ended at once with no contacts.
    plan = TrackingPlan(reference_mm=BOTTLE_NECK, approach=(-1.0, 0.0, 0.0), azimuths_deg=(0.0, 60.0, 120.0),
                        half_length_mm=12.0, spacing_mm=0.5, speed_mm_s=20.0, stiffness_n_per_mm=50.0,
                        emulate_mesh="builtin:bottle")
    out = execute_plan(plan, log_path=tmp_path / "log.jsonl", dynamics=ContactDynamics())
    assert [c["stop_reason"] for c in out["curves"]] == ["length"] * 3
    surface = Posed(builtin_surface("bottle"), np.eye(3), PLACEMENT)
    for c in out["curves"]:
        pts = np.asarray(c["points_mm"])
        assert len(pts) >= 49  # 2 x 12 mm at 0.5 mm
        # within 0.05 mm of the exact surface: the contacts sit F / k = 0.02 mm inside it,
        # plus the friction and lateral compliance of the dynamics (0.036 mm measured)
        dist = np.linalg.norm(pts - project_to_surface(surface, pts), axis=1)
        assert dist.max() < 0.05


# ----------------------------------------------------------------------------- plan files


@pytest.mark.parametrize("plan", [
    _curves_plan(),
    _curves_plan(tilts_deg=(5.0, -7.5), stiffness_n_per_mm=None, predicted=None, emulate_mesh=None),
    _grid_plan(),
    # a grid plan keeps curve settings it does not execute (the planner's grid radius and rings)
    _grid_plan(half_length_mm=6.0, spacing_mm=1.5,
               predicted={"robot_s": 20.0, "truth": {"k1": -0.02, "kind": "exact"}, "shape": "ellipsoid",
                          "ok": True, "k": [0.1, 0.2]}),
])
def test_a_plan_file_reads_back_equal(plan, tmp_path):
    path = tmp_path / "plan.toml"
    write_tracking_plan(plan, path)
    assert read_tracking_plan(path) == plan
    assert ("[grid]" in path.read_text()) == (plan.strategy == "grid")


def test_predicted_none_values_are_left_out_and_bad_entries_refused(tmp_path):
    plan = _curves_plan(predicted={"robot_s": 3.0, "p90": None, "truth": {"k1": np.float64(-0.02), "k2": None}})
    write_tracking_plan(plan, tmp_path / "p.toml")
    assert read_tracking_plan(tmp_path / "p.toml").predicted == {"robot_s": 3.0, "truth": {"k1": -0.02}}
    with pytest.raises(ValueError, match="predicted.truth.normal must be a number"):
        _curves_plan(predicted={"truth": {"normal": {1, 2}}})
    with pytest.raises(ValueError, match="key 'a b' must be letters"):
        _curves_plan(predicted={"a b": 1.0})


BAD = [
    ("[plan]\nreference_mm = [1, 2, 3]\napproach = [0, 0, -1]\n[sampling]\nx = 1\n", r"unknown section \[sampling\]"),
    ("[plan]\nreference_mm = [1, 2, 3]\napproach = [0, 0, -1]\nspeed = 3\n", "unknown key plan.speed"),
    ("[plan]\napproach = [0, 0, -1]\n", "missing required key plan.reference_mm"),
    ("[curves]\nspacing_mm = 0.5\n", r"missing section \[plan\]"),
    ("[plan]\nreference_mm = [1, 2]\napproach = [0, 0, -1]\n", "plan.reference_mm must be three numbers"),
    ("[plan]\nreference_mm = [1, 2, 3]\napproach = [0, 0, -1]\nspeed_mm_s = -5\n",
     "plan.speed_mm_s must be a positive"),
    ("[plan]\nreference_mm = [1, 2, 3]\napproach = [0, 0, -1]\nstrategy = 'spiral'\n", "plan.strategy must be"),
    ("[plan]\nreference_mm = [1, 2, 3]\napproach = [0, 0, 0]\n", "approach must be a non-zero direction"),
    ("[plan]\nreference_mm = [1, 2, 3]\napproach = [0, 0, -1]\n[grid]\noffsets_mm = [[0, 0]]\n",
     r"section \[grid\] in a plan with plan.strategy = 'curves'"),
    ("[plan]\nreference_mm = [1, 2, 3]\napproach = [0, 0, -1]\nstrategy = 'grid'\n",
     "missing required key grid.offsets_mm"),
    ("[plan]\nreference_mm = [1, 2, 3]\napproach = [0, 0, -1]\nstrategy = 'grid'\n[grid]\noffsets_mm = [[0, 0, 1]]\n",
     r"grid.offsets_mm must be a non-empty list of \[u, v\] pairs"),
    ("[plan]\nreference_mm = [1, 2, 3]\napproach = [0, 0, -1]\n[curves]\nazimuths_deg = [0, 90]\ntilts_deg = [1]\n",
     "tilts_deg has 1 entries but azimuths_deg has 2"),
    ("[plan]\nreference_mm = [1, 2, 3]\napproach = [0, 0, -1]\n[emulate]\nunits = 'inch'\n", "emulate.units must be"),
    ("[plan]\nreference_mm = [1, 2, 3]\napproach = [0, 0, -1]\n[predicted]\nmixed = [1, [2]]\n",
     "predicted.mixed must be a number"),
    ("[plan\nreference_mm = [1, 2, 3]\n", "not valid TOML"),
]


@pytest.mark.parametrize("text,message", BAD)
def test_a_bad_plan_file_names_the_file_and_the_key(text, message, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(PlanError, match=message) as info:
        read_tracking_plan(path)
    assert str(path) in str(info.value)


def test_a_missing_plan_file_is_named(tmp_path):
    with pytest.raises(PlanError, match="tracking plan not found: .*nowhere.toml"):
        read_tracking_plan(tmp_path / "nowhere.toml")


def test_a_curves_plan_refuses_grid_offsets_it_would_not_probe():
    with pytest.raises(ValueError, match="grid_offsets_mm given for a curves plan"):
        _curves_plan(grid_offsets_mm=((0.0, 0.0),))


# ----------------------------------------------------------------------------- execution


def test_a_curves_plan_runs_on_the_emulators_in_the_predicted_robot_time(tmp_path):
    out = execute_plan(_curves_plan(), log_path=tmp_path / "log.jsonl")
    assert out["complete"] and len(out["curves"]) == 2 and not out["stiffness_assumed"]
    for c in out["curves"]:
        pts = np.array(c["points_mm"])
        assert c["stop_reason"] == "length" and len(pts) >= 12
        # inside the exact surface by force / stiffness (0.02 mm), plus the 1 mm mesh's chord error
        d = _ellipsoid_distance(pts)
        assert np.all(d < 0.01) and np.all(d > -0.06), (d.min(), d.max())
    t = out["time"]
    assert t["moves"] == t["predicted"]["moves"] and t["readings"] == t["predicted"]["readings"]
    assert t["robot_s"] == pytest.approx(t["predicted"]["total_s"], rel=0.01)
    assert out["planner_predicted"] == {"robot_s": 12.5, "k1_rel_error": 0.02}
    assert (tmp_path / "log.jsonl").exists()


def test_three_tracked_curves_give_an_estimate_checked_against_the_exact_ellipsoid(tmp_path):
    plan = _curves_plan(azimuths_deg=(0.0, 60.0, 120.0), half_length_mm=8.0)
    out = execute_plan(plan, log_path=tmp_path / "log.jsonl")
    e = out["estimate"]
    assert out["complete"] and e["exact"] is not None
    # the top of the 40 x 30 x 20 mm ellipsoid, convex: k = -c / a^2 and -c / b^2
    assert e["exact"]["k1"] == pytest.approx(-20.0 / 40.0**2, rel=1e-6)
    assert e["exact"]["k2"] == pytest.approx(-20.0 / 30.0**2, rel=1e-6)
    # the 1 mm built-in mesh and the pin's indentation, both far below 2 % here
    assert e["rel_error"] < 0.02
    assert abs(e["k1"] - e["exact"]["k1"]) < 3 * e["k1_std"] + 0.01 * abs(e["exact"]["k1"])
    # with contact dynamics the same plan still tracks, only with a larger force error
    out_dyn = execute_plan(plan, log_path=tmp_path / "dyn.jsonl", dynamics=ContactDynamics())
    assert out_dyn["complete"] and out_dyn["estimate"]["rel_error"] < 0.05


def test_a_grid_plan_probes_every_offset_on_the_emulators_in_the_predicted_robot_time(tmp_path):
    plan = _grid_plan()
    out = execute_plan(plan, log_path=tmp_path / "log.jsonl")
    g = out["grid"]
    assert out["complete"] and g["stop_reason"] == STOP_DONE and g["n_contacts"] == g["n_probes"] == len(GRID)
    pts = np.array(g["points_mm"])
    d = _ellipsoid_distance(pts)
    assert np.all(d < 0.01) and np.all(d > -0.06), (d.min(), d.max())
    e1, e2 = plan.grid_frame
    assert np.allclose((pts - ELLIPSOID_TOP) @ e1, GRID[:, 0], atol=0.02)  # where they were asked for
    assert np.allclose((pts - ELLIPSOID_TOP) @ e2, GRID[:, 1], atol=0.02)
    t = out["time"]
    assert t["moves"] == t["predicted"]["moves"] and t["readings"] == t["predicted"]["readings"]
    assert t["robot_s"] == pytest.approx(t["predicted"]["total_s"], rel=0.005)
    assert out["stiffness_assumed"] and out["stiffness_n_per_mm"] == 50.0
    assert np.array_equal(load_probe_log(tmp_path / "log.jsonl")["grid"], pts)


def test_a_plan_without_an_object_or_beyond_it_cannot_be_emulated():
    with pytest.raises(ValueError, match="no emulate_mesh"):
        execute_plan(_curves_plan(emulate_mesh=None))
    with pytest.raises(ValueError, match="beyond the emulated builtin:ellipsoid .*450"):
        execute_plan(_grid_plan(grid_offsets_mm=((0.0, 0.0), (100.0, 0.0))))


def test_rig_demo_plan_prints_contacts_and_robot_time_and_writes_json(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_tracking_plan(_grid_plan(), tmp_path / "grid.toml")
    assert main(["rig", "demo", "--plan", "grid.toml", "--json", "out.json"]) == 0
    printed = capsys.readouterr().out
    assert "grid: 9 of 9 probes, stop: done" in printed and "s modelled" in printed and "host time" in printed
    out = json.loads((tmp_path / "out.json").read_text())
    assert out["grid"]["n_contacts"] == 9 and out["time"]["robot_s"] > 0
    assert len(list((tmp_path / "reports").glob("rig-contacts-*.jsonl"))) == 1  # under reports/ where it runs
    assert main(["rig", "demo", "--plan", "grid.toml", "--spacing", "0.3"]) == 2
    assert "drop --spacing" in capsys.readouterr().err


# ----------------------------------------------------------------------------- grid probing


def _prober(bench, tmp_path, **cfg):
    return ContourTracker(bench.robot, bench.sensor, bench.rig.mount, TrackerConfig(**cfg),
                          log=ContactLog(tmp_path / "contacts.jsonl"))


@pytest.fixture
def sphere():
    with Bench(AnalyticWorld(sphere_surface()), stiffness_n_per_mm=50.0) as b:
        yield b


def test_probes_land_on_the_sphere_and_take_the_predicted_time(sphere, tmp_path):
    tr = _prober(sphere, tmp_path)
    start = TOP + np.array([*GRID[0], 0.0]) - tr.config.standoff_mm * APPROACH
    from_mm = float(np.linalg.norm(sphere.rig.mount.tip_at_rest(sphere.rig.get_pose()) - start))
    clock, moves = sphere.rig.clock_s, sphere.adept_emu.moves
    r = tr.probe(TOP, GRID, APPROACH, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    assert r.complete and r.n_contacts == len(GRID) and r.error is None
    # a probe's contact sits inside by its force / stiffness (threshold force: at most ~0.02 mm)
    dist = np.linalg.norm(r.points - CENTRE, axis=1) - RADIUS
    assert np.all(dist < 1e-3) and np.all(dist > -0.03), dist
    assert np.allclose(r.points[:, :2] - TOP[:2], GRID, atol=0.01)
    sag = RADIUS - np.sqrt(RADIUS**2 - np.sum(GRID**2, axis=1))
    pred = probing_time(tr.config, GRID, stiffness_n_per_mm=50.0, sag_mm=sag, from_mm=from_mm)
    assert sphere.adept_emu.moves - moves == pred.moves
    assert sphere.rig.clock_s - clock == pytest.approx(pred.total_s, rel=1e-3)
    tip = sphere.rig.mount.tip_at_rest(sphere.rig.get_pose())
    assert tip[2] >= TOP[2] + tr.config.standoff_mm - 1e-6  # lifted above every contact at the end


def test_a_dropped_connection_mid_grid_stops_and_keeps_the_probes(sphere, tmp_path):
    b = sphere
    b.adept_emu.drop_on_move = b.adept_emu.moves + 150  # in the fourth probe or so
    tr = _prober(b, tmp_path)
    r = tr.probe(TOP, GRID, APPROACH, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], name="g")
    assert r.stop_reason == STOP_ERROR and isinstance(r.error, ConnectionLost) and not r.complete
    assert b.adept_emu.dropped.is_set() and 1 <= r.n_contacts < len(GRID)
    tr.log.close()
    assert np.array_equal(load_probe_log(tmp_path / "contacts.jsonl")["g"], r.points)
    assert np.allclose(r.points[:, :2] - TOP[:2], GRID[: r.n_contacts], atol=0.01)
    end = [json.loads(line) for line in (tmp_path / "contacts.jsonl").read_text().splitlines()][-1]
    assert end["type"] == "end" and end["reason"] == STOP_ERROR and "ConnectionLost" in end["error"]


def test_sensor_saturation_mid_grid_retracts_then_stops(sphere, tmp_path):
    b = sphere
    b.joy_emu.saturate_after = b.joy_emu.requests + 100
    tr = _prober(b, tmp_path)
    r = tr.probe(TOP, GRID, APPROACH, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    assert r.stop_reason == STOP_SATURATION and r.retracted and isinstance(r.error, ForceLimit)
    assert 1 <= r.n_contacts < len(GRID) and tr.safety_stops == 1
    verbs = [line.split()[1] for line in b.adept_emu.received]
    assert verbs[-2:] == ["MOVE", "STOP"] and b.adept_emu.state == "STOPPED"


def test_a_silent_sensor_mid_grid_retracts_stops_and_keeps_the_probes(sphere, tmp_path):
    b = sphere
    tr = _prober(b, tmp_path)
    first = tr.probe(TOP, GRID[:2], APPROACH, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], name="ok")
    assert first.complete
    b.joy_emu.mute = True
    r = tr.probe(TOP, GRID, APPROACH, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], name="muted")
    assert r.stop_reason == STOP_ERROR and isinstance(r.error, RigTimeout) and r.retracted
    assert r.n_contacts == 0 and b.adept_emu.state == "STOPPED"
    assert np.allclose(b.rig.contact()[0], 0.0)  # off the surface
    tr.log.close()
    logged = load_probe_log(tmp_path / "contacts.jsonl")
    assert np.array_equal(logged["ok"], first.points) and len(logged["muted"]) == 0


def test_a_probe_that_touches_nothing_ends_the_grid_lifted(sphere, tmp_path):
    tr = _prober(sphere, tmp_path)
    far = np.array([[0.0, 0.0], [0.0, 40.0], [3.0, 0.0]])  # the second is beside the sphere
    r = tr.probe(TOP, far, APPROACH, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    assert r.stop_reason == STOP_NO_CONTACT and r.n_contacts == 1 and r.error is None
    tip = sphere.rig.mount.tip_at_rest(sphere.rig.get_pose())
    assert tip[2] >= TOP[2] + tr.config.standoff_mm - 1e-6 and abs(tip[1] - 40.0) < 1e-6


def test_probe_rejects_a_bad_frame_or_offsets(sphere, tmp_path):
    tr = _prober(sphere, tmp_path)
    with pytest.raises(ValueError, match="perpendicular to the approach"):
        tr.probe(TOP, GRID, APPROACH, [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        tr.probe(TOP, np.zeros((3, 3)), APPROACH, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])


def test_the_planners_robot_seconds_leave_out_the_first_move_the_emulated_run_makes(tmp_path, capsys, monkeypatch):
    """``touchpatch plan`` prices a plan from its first approach start; ``rig demo --plan`` from
    the emulator's home pose. On the bottle neck the two differ by that first move alone (the
    move's time less a zero-length MOVE's overhead, to 1e-9 s), and both printouts say so."""
    import glob

    from toolkit.rig.timing import ArmTiming

    monkeypatch.chdir(tmp_path)
    assert main(["plan", str(ROOT / "experiments" / "scenes" / "bottle_neck.toml"), "--target", "0.2", "--seeds",
                 "2", "--curves", "3", "--spacings", "0.5", "--speeds", "20", "--grid-diameters"]) == 0
    assert "the arm starting at the first approach start: the move there from wherever it is, is not priced" \
        in capsys.readouterr().out
    plan_path = glob.glob(str(tmp_path / "reports" / "*-plan" / "tracking-plan.toml"))[0]
    assert main(["rig", "demo", "--plan", plan_path, "--json", "out.json"]) == 0
    printed = capsys.readouterr().out
    out = json.loads((tmp_path / "out.json").read_text())
    d = out["start_distance_mm"]
    assert d == pytest.approx(np.hypot(75.587, 50.0), abs=0.01)  # home (300, 0, 90) to (375.587, 0, 40) mm
    assert f"this run's starts it at the emulator's home pose, {d:.1f} mm from there" in printed
    first_move = ArmTiming().move_s(d, 20.0) - ArmTiming().move_s(0.0, 20.0)
    assert out["time"]["predicted"]["total_s"] == pytest.approx(out["planner_predicted"]["robot_s"] + first_move,
                                                                 abs=1e-9)
