"""``touchpatch plan`` keeps every finished simulated run (one plan x one seed) as it finishes:
Ctrl-C says where they are and that the same command continues (it lost them all and said
"nothing written"); the same command reuses them and gives what an uninterrupted run gives;
a changed scene, plan or option reuses none; ``--fresh`` reuses none."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

import toolkit.plan as plan_mod
from toolkit.cli import main
from toolkit.execution.store import ResultStore
from toolkit.plan import (
    RUNS_DIR, PlanRunFailed, PlanRuns, SensingPlan, WorldConditions, evaluate_plan, plan_scene, run_key, search_plans,
)
from toolkit.scene import scene_toml
from toolkit.studies.common import BUILTIN_SHAPES, Shape

ELLIPSOID = BUILTIN_SHAPES[0]
WORLD = WorldConditions(0.02, 50.0)
#: Two curve plans, three seeds each: six runs, about 0.1 s each.
TINY = ["--mesh", "builtin:ellipsoid", "--point", "8", "5", "25", "--approach", "0", "0", "-1", "--target", "0.2",
        "--seeds", "3", "--curves", "3", "--half-lengths", "8", "--spacings", "1", "--speeds", "20", "40",
        "--grid-diameters"]
#: One plan, two seeds.
ONE = [*TINY[:TINY.index("--seeds")], "--seeds", "2", "--curves", "3", "--half-lengths", "8", "--spacings", "1",
       "--speeds", "40", "--grid-diameters"]


class Counting:
    """``run_plan_scene`` counting its calls, raising KeyboardInterrupt (Ctrl-C) at call
    ``stop_at`` when given."""

    def __init__(self, stop_at: int | None = None) -> None:
        self.calls, self.stop_at, self.real = 0, stop_at, plan_mod.run_plan_scene

    def __call__(self, scene, shape):
        self.calls += 1
        if self.calls == self.stop_at:
            raise KeyboardInterrupt
        return self.real(scene, shape)


def _without_paths(plan: dict) -> dict:
    """plan.json without what names its folder or counts reuse."""
    return {k: v for k, v in plan.items() if k not in ("files", "runs")}


def _only_folder(base: Path) -> Path:
    made = list((base / "reports").glob("*-plan"))
    assert len(made) == 1, made
    return made[0]


def test_ctrl_c_keeps_the_finished_runs_and_the_same_command_gives_the_uninterrupted_result(tmp_path, monkeypatch,
                                                                                            capsys):
    whole = tmp_path / "whole"
    assert main(["plan", *TINY, "--out", str(whole)]) == 0
    uninterrupted = json.loads((whole / "plan.json").read_text())
    assert uninterrupted["runs"] == {"folder": str(whole / RUNS_DIR), "reused": 0, "simulated": 6, "stale": 0}
    capsys.readouterr()

    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setattr(plan_mod, "run_plan_scene", Counting(stop_at=5))  # Ctrl-C in the second plan's second seed
    assert main(["plan", *TINY]) == 130
    out = _only_folder(work)
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"touchpatch plan: interrupted; the 4 finished runs are kept in {out / RUNS_DIR}; "
                       "the same command continues there (--fresh starts over)")
    assert not (out / "plan.json").exists()

    again = Counting()
    monkeypatch.setattr(plan_mod, "run_plan_scene", again)
    assert main(["plan", *TINY]) == 0
    assert _only_folder(work) == out  # continued where it stopped
    err = capsys.readouterr().err
    assert f"touchpatch plan: continuing in {out}: 4 finished runs kept in {out / RUNS_DIR} are reused" in err
    assert f"touchpatch plan: reused 4 finished runs of an earlier run in {out / RUNS_DIR}, simulated 2 now" in err
    assert again.calls == 2
    continued = json.loads((out / "plan.json").read_text())
    assert continued["runs"] == {"folder": str(out / RUNS_DIR), "reused": 4, "simulated": 2, "stale": 0}
    assert _without_paths(continued) == _without_paths(uninterrupted)
    assert (out / "scene.toml").read_text() == (whole / "scene.toml").read_text()


def test_ctrl_c_before_any_run_finished_says_so(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(plan_mod, "run_plan_scene", Counting(stop_at=1))
    out = tmp_path / "out"
    assert main(["plan", *ONE, "--out", str(out)]) == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"touchpatch plan: interrupted before any run finished; runs are kept as they finish in {out / RUNS_DIR}; "
        "the same command continues there (--fresh starts over)")


def test_a_finished_folder_is_not_continued_and_fresh_reuses_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["plan", *ONE]) == 0
    first = _only_folder(tmp_path)
    calls = Counting()
    monkeypatch.setattr(plan_mod, "run_plan_scene", calls)
    # --fresh with --out: the folder's runs are simulated again (and the same)
    assert main(["plan", *ONE, "--out", str(first), "--fresh"]) == 0
    assert calls.calls == 2 and json.loads((first / "plan.json").read_text())["runs"]["reused"] == 0
    # an interrupted run, then --fresh: a new folder, nothing reused
    monkeypatch.setattr(plan_mod, "run_plan_scene", Counting(stop_at=2))
    assert main(["plan", *ONE]) == 130
    made = sorted((tmp_path / "reports").glob("*-plan"))
    assert len(made) == 2 and first in made  # the finished one was not continued
    interrupted = next(d for d in made if d != first)
    calls = Counting()
    monkeypatch.setattr(plan_mod, "run_plan_scene", calls)
    assert main(["plan", *ONE, "--fresh"]) == 0
    assert calls.calls == 2 and len(list((tmp_path / "reports").glob("*-plan"))) == 3
    assert not (interrupted / "plan.json").exists()
    assert "reused" not in capsys.readouterr().err


def _scene_file(path: Path, point: list[float], noise: float = 0.02) -> Path:
    path.write_text(scene_toml({
        "mesh": {"path": "builtin:ellipsoid"},
        "reference": {"point": point, "approach": [0, 0, -1]},
        "sampling": {"azimuths_deg": [0.0, 60.0, 120.0], "half_length_mm": 8.0, "spacing_mm": 1.0},
        "sensor": {"noise_mm": noise},
    }), encoding="utf-8")
    return path


@pytest.mark.parametrize("change", ["scene point", "scene noise", "--noise", "--stiffness", "--seeds"])
def test_a_changed_scene_or_option_reuses_no_run(tmp_path, monkeypatch, change):
    """Into the same --out folder, where only the runs' keys tell them apart (by default the
    folder itself is another: next test)."""
    scene = _scene_file(tmp_path / "s.toml", [8, 5, 25])
    args = [str(scene), "--target", "0.2", "--seeds", "2", "--curves", "3", "--half-lengths", "8", "--spacings", "1",
            "--speeds", "40", "--grid-diameters"]
    out = tmp_path / "out"
    assert main(["plan", *args, "--out", str(out)]) == 0
    assert main(["plan", *args, "--out", str(out)]) in (0, 1)
    assert json.loads((out / "plan.json").read_text())["runs"]["reused"] == 2  # unchanged: every run reused
    if change == "scene point":
        _scene_file(scene, [7, 5, 25])
    elif change == "scene noise":
        _scene_file(scene, [8, 5, 25], noise=0.03)
    else:
        args += {"--noise": ["--noise", "0.03"], "--stiffness": ["--stiffness", "20"], "--seeds": ["--seeds", "3"]}[change]
    calls = Counting()
    monkeypatch.setattr(plan_mod, "run_plan_scene", calls)
    main(["plan", *args, "--out", str(out)])
    runs = json.loads((out / "plan.json").read_text())["runs"]
    n = 3 if change == "--seeds" else 2
    if change == "--seeds":  # seeds 1 and 2 are the same runs: only seed 3 is new
        assert runs["reused"] == 2 and runs["simulated"] == 1 and calls.calls == 1
    else:
        assert runs["reused"] == 0 and runs["simulated"] == n and calls.calls == n


def test_an_unfinished_folder_of_other_settings_is_not_continued(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(plan_mod, "run_plan_scene", Counting(stop_at=2))
    assert main(["plan", *ONE]) == 130
    monkeypatch.setattr(plan_mod, "run_plan_scene", Counting())
    assert main(["plan", *ONE, "--noise", "0.03"]) == 0
    made = sorted((tmp_path / "reports").glob("*-plan"))
    assert len(made) == 2 and sum((d / "plan.json").exists() for d in made) == 1
    assert main(["plan", *ONE]) == 0  # the first settings again: their unfinished folder is continued
    assert len(list((tmp_path / "reports").glob("*-plan"))) == 2


def test_the_api_works_without_a_store_and_with_one_reads_its_runs_back(tmp_path, monkeypatch):
    plans = [SensingPlan("curves", 3, 8.0, 1.0, 40.0), SensingPlan("curves", 3, 8.0, 1.0, 20.0)]
    plain, _ = search_plans(ELLIPSOID, None, plans, WORLD, 0.2, seeds=(1, 2))
    with PlanRuns(tmp_path / "runs") as store:
        stored, _ = search_plans(ELLIPSOID, None, plans, WORLD, 0.2, seeds=(1, 2), store=store)
        assert (store.simulated, store.reused) == (4, 0)

    def never(scene, shape):
        raise AssertionError("simulated a stored run")

    monkeypatch.setattr(plan_mod, "run_plan_scene", never)
    with PlanRuns(tmp_path / "runs") as store:
        assert store.kept == 4
        again, results = search_plans(ELLIPSOID, None, plans, WORLD, 0.2, seeds=(1, 2), store=store)
        one = evaluate_plan(ELLIPSOID, None, plans[0], WORLD, seeds=(1, 2), store=store)
        assert (store.simulated, store.reused) == (0, 6)
    assert one.runs == next(r for r in results if r.plan == plans[0]).runs
    for a, b, c in zip([plain.chosen, *plain.runner_ups], [stored.chosen, *stored.runner_ups],
                       [again.chosen, *again.runner_ups]):
        assert a.plan == b.plan == c.plan and a.runs == b.runs == c.runs


def test_a_failed_run_is_kept_and_fails_again_without_simulating(tmp_path, monkeypatch):
    def fails(scene, shape):
        raise PlanRunFailed(f"seed {scene['sensor']['seed']}: CurveTooShort: too short")

    monkeypatch.setattr(plan_mod, "run_plan_scene", fails)
    plan = SensingPlan("curves", 3, 8.0, 1.0, 40.0)
    with PlanRuns(tmp_path / "runs") as store:
        r = evaluate_plan(ELLIPSOID, None, plan, WORLD, seeds=(1, 2), store=store)
    assert not r.feasible and r.reason == "seed 1: CurveTooShort: too short"
    monkeypatch.setattr(plan_mod, "run_plan_scene", Counting(stop_at=1))  # would be a Ctrl-C if simulated
    with PlanRuns(tmp_path / "runs") as store:
        r = evaluate_plan(ELLIPSOID, None, plan, WORLD, seeds=(1, 2), store=store)
        assert store.reused == 1 and store.simulated == 0
    assert not r.feasible and r.reason == "seed 1: CurveTooShort: too short"


def test_a_run_of_other_versions_is_simulated_again(tmp_path):
    plan = SensingPlan("curves", 3, 8.0, 1.0, 40.0)
    scene = plan_scene(ELLIPSOID, None, plan, WORLD, 1)
    key = run_key(scene, ELLIPSOID, plan, WORLD, 1.5)
    with ResultStore(tmp_path / "runs", id_column="key", versions={"toolkit": "0.0.1"}) as old:
        old.put({"key": key, "seed": 1, "status": "ok", "metrics": {"curvature": 9.0}}, key)
    with PlanRuns(tmp_path / "runs") as store:
        assert (store.kept, store.stale) == (0, 1)
        metrics = store.run(scene, ELLIPSOID, plan, WORLD, 1.5)
        assert store.simulated == 1 and metrics["curvature"] < 1
    with PlanRuns(tmp_path / "runs") as store:
        assert (store.kept, store.stale) == (1, 0)


def test_the_run_key_holds_everything_that_determines_the_run(tmp_path):
    plan = SensingPlan("curves", 3, 8.0, 1.0, 40.0)
    base = run_key(plan_scene(ELLIPSOID, None, plan, WORLD, 1), ELLIPSOID, plan, WORLD, 1.5)
    assert base.startswith("curves-n3-seed1-")
    assert base == run_key(plan_scene(ELLIPSOID, None, plan, WORLD, 1), ELLIPSOID, plan, WORLD, 1.5)
    other = SensingPlan("curves", 3, 8.0, 1.0, 20.0)
    keys = {
        run_key(plan_scene(ELLIPSOID, None, plan, WORLD, 2), ELLIPSOID, plan, WORLD, 1.5),
        run_key(plan_scene(ELLIPSOID, None, other, WORLD, 1), ELLIPSOID, other, WORLD, 1.5),
        run_key(plan_scene(ELLIPSOID, None, plan, WorldConditions(0.03, 50.0), 1), ELLIPSOID, plan,
                WorldConditions(0.03, 50.0), 1.5),
        run_key(plan_scene(ELLIPSOID, None, plan, WORLD, 1, resolution_mm=1.0), ELLIPSOID, plan, WORLD, 1.0),
    }
    assert base not in keys and len(keys) == 4
    # a scan edited in place (same path) is another run
    mesh = tmp_path / "scan.ply"
    mesh.write_text("ply 1\n")
    shape = Shape("scan", "scan.ply", "mm", (0.0, 0.0, 10.0), (0.0, 0.0, -1.0), 8.0)
    first = run_key(plan_scene(shape, tmp_path, plan, WORLD, 1), shape, plan, WORLD, 1.5)
    mesh.write_text("ply 2, longer\n")
    os.utime(mesh, ns=(1, 1))
    assert run_key(plan_scene(shape, tmp_path, plan, WORLD, 1), shape, plan, WORLD, 1.5) != first
