"""``toolkit.plan`` and ``touchpatch plan``: plans, their robot seconds, the choice, and that
the written scene reproduces the prediction when run."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.geometry import orthonormal_basis
from toolkit.plan import (
    CHECK_SEED, PlanResult, SensingPlan, WorldConditions, choose_plan, evaluate_plan, surface_sag, plan_scene,
)
from toolkit.rig.demo import PLACEMENT_MM
from toolkit.rig.plan_file import execute_plan, read_tracking_plan
from toolkit.rig.quality import tracking_quality
from toolkit.scene import run_scene, scene_toml
from toolkit.studies.common import BUILTIN_SHAPES, Shape

ROOT = Path(__file__).resolve().parents[1]
ELLIPSOID, SADDLE, BOTTLE = BUILTIN_SHAPES[0], BUILTIN_SHAPES[4], BUILTIN_SHAPES[5]
#: Fresh seeds a written scene is run with to check its prediction.
CHECK_SEEDS = range(CHECK_SEED, CHECK_SEED + 10)
#: Of 10 fresh runs, at least this many must lie within a p90 prediction: for a true p90,
#: fewer than 7 happen with probability 1.3% (binomial, n = 10, p = 0.9).
MIN_WITHIN_P90 = 7


def test_plan_validation_names_what_is_wrong():
    with pytest.raises(ValueError, match="n must be an integer from 3 to 8"):
        SensingPlan("curves", 2, 10.0, 0.5)
    with pytest.raises(ValueError, match="spacing_mm = 12.0 exceeds half_length_mm = 10.0"):
        SensingPlan("curves", 3, 10.0, 12.0)
    with pytest.raises(ValueError, match="at least 2 rings"):
        SensingPlan("grid", 3, 10.0, 6.0)
    with pytest.raises(ValueError, match="strategy must be one of"):
        SensingPlan("spiral", 3, 10.0, 1.0)
    with pytest.raises(ValueError, match="stiffness_n_per_mm must be a positive number"):
        WorldConditions(0.02, 0.0)


def test_grid_offsets_are_rings_on_the_diameters():
    plan = SensingPlan("grid", 3, 8.0, 4.0)
    off = plan.offsets_mm()
    assert plan.n_probes == len(off) == 13
    np.testing.assert_allclose(off[0], [0.0, 0.0])
    r = np.hypot(off[:, 0], off[:, 1])
    np.testing.assert_allclose(np.sort(r), [0.0] + [4.0] * 6 + [8.0] * 6, atol=1e-12)
    ang = np.degrees(np.arctan2(off[1:7, 1], off[1:7, 0])) % 360
    np.testing.assert_allclose(np.sort(ang), [0, 60, 120, 180, 240, 300], atol=1e-9)


def test_surface_sag_matches_the_exact_ellipsoid():
    """The sag at a probe is how far the surface lies below p along the approach; on the
    built-in ellipsoid's pole (x/40)^2 + (y/30)^2 + (z/20)^2 = 1 the exact value at offset
    (x, y) is 20 - 20 sqrt(1 - (x/40)^2 - (y/30)^2); the 1.5 mm mesh is within 0.02 mm."""
    pole = Shape("pole", "builtin:ellipsoid", point_mm=(0.0, 0.0, 25.0), approach=(0, 0, -1))
    plan = SensingPlan("grid", 3, 8.0, 4.0)
    scene = plan_scene(pole, None, plan, WorldConditions(0.0), 1)
    p, sag = surface_sag(scene, plan)
    assert abs(p[2] - 20.0) < 0.02
    e1, e2 = orthonormal_basis(np.array([0.0, 0.0, -1.0]))
    xy = plan.offsets_mm() @ np.vstack([e1[:2], e2[:2]])
    exact = 20.0 - 20.0 * np.sqrt(1 - (xy[:, 0] / 40) ** 2 - (xy[:, 1] / 30) ** 2)
    np.testing.assert_allclose(sag, exact, atol=0.02)


def test_choose_plan_takes_the_cheapest_within_target_and_names_the_infeasible():
    world = WorldConditions(0.02)
    a = evaluate_plan(ELLIPSOID, None, SensingPlan("curves", 3, 10.0, 0.5, 40.0), world, seeds=(1, 2, 3))
    b = evaluate_plan(ELLIPSOID, None, SensingPlan("curves", 6, 10.0, 0.5, 20.0), world, seeds=(1, 2, 3))
    bad = PlanResult(SensingPlan("curves", 3, 10.0, 1.0, 500.0), world, False, "tracking: cannot hold the contact")
    assert a.feasible and b.feasible and a.robot_s < b.robot_s
    loose = max(a.score(0.9), b.score(0.9)) * 1.01
    choice = choose_plan([b, a, bad], loose)
    assert choice.chosen is a and choice.runner_ups == [b] and choice.infeasible == [bad]
    tight = min(a.score(0.9), b.score(0.9)) * 0.99
    none = choose_plan([a, b, bad], tight)
    assert none.chosen is None and none.best in (a, b) and none.best.score(0.9) == min(a.score(0.9), b.score(0.9))
    with pytest.raises(ValueError, match="target must be a positive number"):
        choose_plan([a], 0.0)


def test_a_setting_the_tracker_cannot_hold_is_infeasible_with_its_reason(monkeypatch):
    """Whatever the measured relation says: its reason is the plan's (no simulation run).
    Every committed setting is feasible, so one row of the table is made infeasible."""
    from _rig_helpers import table_with_an_infeasible_row

    v, h, k = 20.0, 2.0, 50.0
    table_with_an_infeasible_row(monkeypatch, k, h, v)
    assert not tracking_quality(v, h, k).feasible
    r = evaluate_plan(ELLIPSOID, None, SensingPlan("curves", 3, 5.0, h, v), WorldConditions(0.02, k), seeds=(1, 2))
    assert not r.feasible and r.runs == [] and r.reason == f"tracking: {tracking_quality(v, h, k).reason}"


def _rel(result: dict, truth: str = "exact") -> float:
    return result["errors"][f"vs_{truth}"]["rel"]


def _plan(args: list[str], out: Path) -> tuple[int, dict]:
    code = main(["plan", *args, "--out", str(out)])
    return code, json.loads((out / "plan.json").read_text())


def _check_written_scene(out: Path, plan: dict, target: float, truth: str = "exact", meshes: str | None = None):
    """The written scene, run with fresh seeds, reaches the target (median) and lies within
    the predicted p90 as often as a p90 should (:data:`MIN_WITHIN_P90` of 10)."""
    raw = tomllib.loads((out / "scene.toml").read_text())
    assert raw["sensor"]["seed"] == CHECK_SEED and CHECK_SEED not in plan["seeds"]
    p90 = plan["chosen"]["p90"]["curvature"]
    errors = []
    for seed in CHECK_SEEDS:
        raw["sensor"]["seed"] = seed
        f = out / f"check-{seed}.toml"
        f.write_text(scene_toml(raw), encoding="utf-8")
        errors.append(_rel(run_scene(f, meshes), truth))
    assert np.median(errors) <= target, errors
    assert sum(e <= p90 for e in errors) >= MIN_WITHIN_P90, (p90, errors)


#: 16 seeds: with 1 mm steps now feasible on the stiff ellipsoid the planner picks them, and
#: the p90 of 8 seeds there (0.031) fell below 5 of 10 fresh runs (0.024-0.046).
SMALL = ["--seeds", "16", "--spacings", "0.5", "1", "--speeds", "20", "40"]


@pytest.mark.parametrize("shape, args, target", [
    (ELLIPSOID, ["--curves", "3", "4", "--half-lengths", "8", "12", "--grid-diameters"], 0.05),
    (BOTTLE, ["--curves", "3", "--half-lengths", "8", "12", "--grid-diameters"], 0.05),
    (SADDLE, ["--curves", "--half-lengths", "8", "10", "--grid-diameters", "3", "4"], 0.10),
])
def test_plan_picks_a_plan_that_reaches_its_target_when_run(tmp_path, shape, args, target):
    cli = ["--mesh", shape.mesh, "--point", *map(str, shape.point_mm), "--approach", *map(str, shape.approach),
           "--target", str(target), *SMALL, *args]
    code, plan = _plan(cli, tmp_path)
    assert code == 0 and plan["reached"] and plan["truth"] == "exact"
    chosen = plan["chosen"]
    assert chosen["score"] <= target
    cost = chosen["robot_s"]["total_s"]
    assert all(r["robot_s"]["total_s"] >= cost for r in plan["runner_ups"])
    assert all(r["score"] > target for r in plan["simulated"] if r["robot_s"]["total_s"] < cost)
    phases = ("transit_s", "approach_s", "settle_s", "track_s", "retract_s")
    assert math.isclose(sum(chosen["robot_s"][k] for k in phases), chosen["robot_s"]["total_s"], rel_tol=1e-12)
    _check_written_scene(tmp_path, plan, target)


def test_plan_on_a_scene_file_and_a_real_scan(tmp_path, scan_path):
    pear = scan_path("016_pear_nontextured.ply")
    scene = tmp_path / "pear.toml"
    scene.write_text(scene_toml({
        "mesh": {"path": pear.name, "units": "m"},
        "reference": {"point": [-0.035, 0.02, 0.08], "approach": [0, 0, -1]},
        "sampling": {"azimuths_deg": [0.0, 60.0, 120.0], "half_length_mm": 10.0, "spacing_mm": 0.5},
        "sensor": {"noise_mm": 0.02},
    }))
    out = tmp_path / "out"
    code, plan = _plan([str(scene), "--target", "0.2", "--meshes", str(pear.parent), *SMALL,
                        "--curves", "3", "--half-lengths", "5", "10", "--grid-diameters"], out)
    assert code == 0 and plan["truth"] == "libigl" and plan["world"]["noise_mm"] == 0.02
    _check_written_scene(out, plan, 0.2, truth="libigl", meshes=str(pear.parent))


@pytest.mark.parametrize("strategy, args", [
    ("curves", ["--curves", "3", "--spacings", "0.5", "--speeds", "20", "--grid-diameters"]),
    ("grid", ["--curves", "--grid-diameters", "3", "--grid-rings", "2"]),
])
def test_the_tracking_plan_file_runs_on_the_emulators_as_predicted(tmp_path, strategy, args):
    """The written tracking plan is p and the approach in the robot frame (mesh + the
    emulator's placement); executed on the emulated rig it completes, and the rig's own
    prediction agrees with the planner's phase by phase, except the first transit (from
    wherever the arm is, which the planner leaves out) and the mesh resolution (emulator
    1 mm, planner 1.5 mm) in the sag: within 3 %."""
    code, plan = _plan(["--mesh", "builtin:ellipsoid", "--point", "8", "5", "25", "--approach", "0", "0", "-1",
                        "--target", "0.2", "--seeds", "2", "--half-lengths", "8", *args], tmp_path)
    assert code == 0
    chosen = plan["chosen"]
    planned = SensingPlan(strategy, 3, 8.0, chosen["plan"]["spacing_mm"], chosen["plan"]["speed_mm_s"])
    track = read_tracking_plan(tmp_path / "tracking-plan.toml")
    np.testing.assert_allclose(track.reference_mm, np.asarray(plan["reference_mm"]) + PLACEMENT_MM, atol=1e-9)
    assert track.approach == (0.0, 0.0, -1.0) and track.emulate_mesh == "builtin:ellipsoid"
    assert track.strategy == strategy and track.azimuths_deg == planned.azimuths_deg
    assert (track.half_length_mm, track.spacing_mm, track.speed_mm_s) == (8.0, planned.spacing_mm, planned.speed_mm_s)
    if strategy == "grid":
        np.testing.assert_allclose(track.grid_offsets_mm, planned.offsets_mm(), atol=1e-12)
    ran = execute_plan(track)
    assert ran["complete"]
    for phase in ("approach_s", "settle_s", "track_s", "retract_s"):
        assert ran["time"]["predicted"][phase] == pytest.approx(chosen["robot_s"][phase], rel=0.03, abs=1e-9), phase
    assert ran["time"]["robot_s"] > chosen["robot_s"]["total_s"]


def test_unreachable_target_says_the_best_reachable_accuracy_and_its_cost(tmp_path, capsys):
    code, plan = _plan(["--mesh", "builtin:ellipsoid", "--point", "8", "5", "25", "--approach", "0", "0", "-1",
                        "--target", "0.0001", "--seeds", "3", "--curves", "3", "--half-lengths", "10",
                        "--spacings", "0.5", "--speeds", "20", "--grid-diameters"], tmp_path)
    err = capsys.readouterr().err
    assert code == 1 and not plan["reached"] and plan["chosen"] is None
    best = plan["best"]
    assert f"{100 * best['score']:.2f}%" in err and f"{best['robot_s']['total_s']:.1f} robot seconds" in err
    assert "no candidate plan reaches 0.01%" in err
    assert not (tmp_path / "scene.toml").exists()


def test_cli_from_another_folder_writes_under_that_folder(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "toolkit.cli", "plan", "--mesh", "builtin:ellipsoid", "--point", "8", "5",
                           "25", "--approach", "0", "0", "-1", "--target", "0.2", "--seeds", "2", "--curves", "3",
                           "--half-lengths", "10", "--spacings", "0.5", "--speeds", "40", "--grid-diameters"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    made = list((tmp_path / "reports").glob("*-plan"))
    assert len(made) == 1
    assert {f.name for f in made[0].iterdir()} == {"plan.json", "scene.toml", "tracking-plan.toml", "config.json",
                                                   "results", ".lock"}
    assert {f.name for f in (made[0] / "results").iterdir()} == {"results.sqlite", "results.sqlite.closed"}
    assert not list((ROOT / "toolkit").glob("**/reports"))


@pytest.mark.parametrize("args, message", [
    (["nosuch.toml", "--target", "0.02"], "scene file not found: nosuch.toml"),
    (["--mesh", "builtin:ellipsoid", "--point", "8", "5", "25", "--approach", "0", "0", "-1", "--target", "0"],
     "target must be a positive number"),
    (["--mesh", "missing.ply", "--point", "0", "0", "0", "--approach", "0", "0", "-1", "--target", "0.02"],
     "mesh file 'missing.ply' not found"),
    (["--mesh", "builtin:ellipsoid", "--target", "0.02"], "give a scene file, or all of --mesh, --point and --approach"),
])
def test_bad_input_is_one_clear_line(tmp_path, capsys, args, message):
    assert main(["plan", *args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err


def test_unknown_option_is_refused():
    with pytest.raises(SystemExit) as exc:
        main(["plan", "--target", "0.02", "--no-such-option"])
    assert exc.value.code == 2


def test_no_feasible_plan_says_why_on_the_terminal(tmp_path, capsys):
    """A point with no surface along the approach: every plan is infeasible, and the line says
    why (it pointed at "the infeasible plans", which only plan.json lists)."""
    code, plan = _plan(["--mesh", "builtin:ellipsoid", "--point", "800", "5", "25", "--approach", "0", "0", "-1",
                        "--target", "0.05", "--seeds", "2", "--curves", "3", "--half-lengths", "10",
                        "--spacings", "0.5", "--speeds", "20", "--grid-diameters"], tmp_path)
    out, err = capsys.readouterr()
    assert code == 1 and plan["best"] is None and plan["infeasible"]
    assert ("touchpatch plan: no candidate plan is feasible here (robot time: no surface along the approach "
            "[0.0, 0.0, -1.0] through [800.0, 5.0, 25.0]; every plan's reason: plan.json \"infeasible\"); "
            "target 5.00% not reached") in err.splitlines()
    assert "truth: none (no plan simulated)" in out


@pytest.mark.parametrize("target", ["1", "2"])
def test_a_target_of_one_or_more_is_refused_as_a_percentage(tmp_path, capsys, target):
    assert main(["plan", "--mesh", "builtin:ellipsoid", "--point", "8", "5", "25", "--approach", "0", "0", "-1",
                 "--target", target, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"touchpatch plan: error: target is a relative error below 1 (0.02 is 2 %), got {float(target)!r}: "
                   f"for {target} % give {float(target) / 100:g}")


@pytest.mark.parametrize("args, message", [
    (["--half-lengths", "0"], "--half-lengths must be positive (mm), got 0"),
    (["--half-lengths", "10", "-5"], "--half-lengths must be positive (mm), got -5"),
    (["--grid-rings", "0"], "--grid-rings must be at least 2 (a diameter's fit needs 5 probes), got 0"),
    (["--curves", "--grid-diameters"], "no candidate plans: --curves and --grid-diameters are both empty"),
])
def test_bad_candidate_options_are_named(tmp_path, capsys, args, message):
    """--grid-rings 0 was a ZeroDivisionError traceback; a zero or negative half length, or no
    curves and no grids, said "every --spacings value exceeds every half length"."""
    assert main(["plan", "--mesh", "builtin:ellipsoid", "--point", "8", "5", "25", "--approach", "0", "0", "-1",
                 "--target", "0.05", "--seeds", "2", *args, "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == f"touchpatch plan: error: {message}"
