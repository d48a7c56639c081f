"""The fold study (issue 14): the thesis-size fold condition folds and the regularised patch
recovers, Table 3.1's own conditions do not fold that much, and the section builds."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from toolkit.mesh import builtin_mesh
from toolkit.report import Report
from toolkit.execution import store as sweep_store
from toolkit.execution.tasks import load_results, run_tasks
from toolkit.sensing import PositionNoise, RaycastSensor, SensorEffects, planes_from_angles
from toolkit.studies import fold
from toolkit.studies.common import Config, angle_between_deg

SEEDS = (1, 2, 3)


def _median(runs: list[dict], patch: str, metric: str) -> float:
    return float(np.median([r["patches"][patch][metric] for r in runs]))


@pytest.fixture(scope="module")
def fold_runs() -> list[dict]:
    """The thesis-size fold condition (Table 3.1 with its 0.05 mm noise in the planes)."""
    overrides = fold.FACTORS[[k for k, *_ in fold.FACTORS].index(fold.FOLD_ROW)][3]
    assert overrides == {"noise_mm": 0.05, "sensor": {"noise_off_plane_mm": 0.0}}
    return [fold.fold_scene_task(fold._scene(overrides, s)) for s in SEEDS]


@pytest.fixture(scope="module")
def t31_runs() -> list[dict]:
    return [fold.fold_scene_task(fold._scene({}, s)) for s in SEEDS]


def test_the_thesis_size_condition_folds_and_the_regularised_patch_recovers(fold_runs):
    assert all(r["status"] == "ok" for r in fold_runs)
    # thesis: plain TAGC 16.3, err. verify 13.0 mm, err. data 0.0459 mm; regularised 0.0826 mm
    assert _median(fold_runs, "plain", "tagc") > 8.0
    assert _median(fold_runs, "plain", "err_verify") > 5.0
    assert all(r["patches"]["plain"]["err_verify"] > 3.0 for r in fold_runs)
    assert _median(fold_runs, "plain", "err_data") < 0.05  # the fold fits the data curves well
    assert all(r["patches"]["plain"]["rank"] == 9 for r in fold_runs)  # full rank, as in Table 3.1
    assert _median(fold_runs, "regularised", "err_verify") < 0.12
    assert all(r["patches"]["regularised"]["err_verify"] < 0.15 for r in fold_runs)
    assert _median(fold_runs, "regularised", "tagc") < 0.3


def test_table31_conditions_do_not_fold_that_much(t31_runs, fold_runs):
    assert all(r["status"] == "ok" for r in t31_runs)
    assert _median(t31_runs, "plain", "tagc") < 2.0
    assert max(r["patches"]["plain"]["err_verify"] for r in t31_runs) < 1.0
    assert _median(fold_runs, "plain", "err_verify") > 20 * _median(t31_runs, "plain", "err_verify")
    # the regularised patch is as good under both noises (thesis 0.0826 mm)
    for runs in (t31_runs, fold_runs):
        assert _median(runs, "regularised", "err_verify") == pytest.approx(0.083, abs=0.01)


def test_planar_noise_stays_in_the_sampling_planes():
    mesh = builtin_mesh("bottle", 1.0)
    inner = RaycastSensor(mesh)
    p = inner.snap_to_surface(np.array([30.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]))
    planes = planes_from_angles(np.array([-1.0, 0.0, 0.0]), [10.0, 70.0, 130.0], [4.0, -6.0, 8.0])
    clean = [r.curve for r in inner.trace_detailed(p, planes, 12.0, 0.5)]
    for off in (0.0, 0.02):
        noisy_sensor = RaycastSensor(mesh, SensorEffects(noise=PositionNoise(0.05, 3, off_plane_mm=off)))
        noisy = [r.curve for r in noisy_sensor.trace_detailed(p, planes, 12.0, 0.5)]
        for c, n in zip(clean, noisy):
            d = n.points - c.points
            across = d @ c.plane_normal
            within = d - np.outer(across, c.plane_normal)
            assert np.std(across) == pytest.approx(off, rel=0.3, abs=1e-12)
            assert np.sqrt(np.mean(np.sum(within**2, axis=1)) / 2) == pytest.approx(0.05, rel=0.2)  # per in-plane axis
    with pytest.raises(ValueError, match="off_plane_mm must be >= 0"):
        PositionNoise(0.05, 1, off_plane_mm=-0.1)


def test_perturbed_estimate_is_off_by_exactly_the_given_angles():
    from toolkit.estimate import estimate_curvature

    mesh = builtin_mesh("bottle", 1.0)
    sensor = RaycastSensor(mesh)
    approach = np.array([-1.0, 0.0, 0.0])
    p = sensor.snap_to_surface(np.array([30.0, 0.0, 0.0]), approach)
    est = estimate_curvature(sensor.trace(p, planes_from_angles(approach, [10.0, 70.0, 130.0]), 12.0, 1.0), p)
    off = fold.perturbed_estimate(est, normal_error_deg=2.0, d1_error_deg=10.0, k_error=0.1)
    basis = np.column_stack([off.d1, off.d2, off.normal])
    assert np.allclose(basis.T @ basis, np.eye(3), atol=1e-12) and np.linalg.det(basis) == pytest.approx(1.0)
    assert angle_between_deg(off.normal, est.normal) == pytest.approx(2.0, abs=1e-9)
    tilted_d1 = fold.perturbed_estimate(est, normal_error_deg=2.0).d1
    assert angle_between_deg(off.d1, tilted_d1) == pytest.approx(10.0, abs=1e-9)
    assert (off.k1, off.k2) == pytest.approx((1.1 * est.k1, 1.1 * est.k2), rel=1e-12)
    assert np.array_equal(off.reference, est.reference)


def test_bad_options_are_clear_errors():
    scene = fold._scene({}, 1)
    with pytest.raises(ValueError, match=r"unknown fold options \['noise_in_plane'\]"):
        fold.fold_run(scene, {"noise_in_plane": 0.05})
    out = fold.fold_options_task(scene, {"normal_error": 1.0}, "misspelt")
    assert out["status"] == "error" and "unknown fold options ['normal_error']" in out["error"]
    assert out["label"] == "misspelt" and out["options"] == {"normal_error": 1.0}


@pytest.fixture(scope="module")
def quick_section(tmp_path_factory) -> tuple[dict, Report, Path]:
    d = tmp_path_factory.mktemp("fold")
    cfg = Config(quick=True)
    tasks = fold.fold_tasks(cfg)
    assert len({t.key for t in tasks}) == len(tasks) == 2 * (len(fold.FACTORS) + len(fold.FOLD_SWEEP))
    outcome = run_tasks(tasks, d / "results", progress=False, inline=True)
    assert outcome.errors == {}
    report = Report("fold", d)
    return fold.build_fold(report, outcome.results, cfg), report, d


def test_the_section_builds_with_its_findings(quick_section):
    summary, report, _ = quick_section
    findings = summary["findings"]
    assert len(findings) == 5 and all(isinstance(f, str) and re.search(r"\d\.\d", f) for f in findings)
    assert findings[0].startswith("Why ours folds less") and findings[-1].startswith("The regularisation removes")
    assert summary[fold.FOLD_ROW]["plain_err_verify"] > 5.0 and summary[fold.FOLD_ROW]["reg_err_verify"] < 0.12
    assert summary["t31"]["plain_err_verify"] < 1.0
    assert set(report.tables) == {"fold_factors", "fold_sweep"} and "fold_thesis_size" in report.figures
    factors = report.tables["fold_factors"]["rows"]
    assert [r["key"] for r in factors] == [k for k, *_ in fold.FACTORS]
    assert all(r["seeds"] == 2 for r in factors)
    for col in report.tables["fold_factors"]["columns"]:
        if "err." in col.header:  # every length column carries its unit
            assert col.header.endswith("(mm)") or col.header.endswith("(deg)"), col.header


def test_scene_rows_write_scene_files_and_option_rows_rerun_from_their_result(quick_section, capsys):
    _, _, d = quick_section
    tasks = fold.fold_tasks(Config(quick=True))
    for t in tasks:  # run_studies writes scenes/<key>.toml for tasks with a "scene"
        has_options = any(t.key.startswith(f"fold-{k}-") for k, _, _, _, opts in fold.FACTORS + fold.FOLD_SWEEP if opts)
        assert ("scene" in t.params) != has_options and ("base_scene" in t.params) == has_options
    key = "fold-d1-10-s1"
    assert load_results(d / "results", [key])[key]["options"] == {"d1_error_deg": 10.0}
    # from the report folder (or its results folder) and the key, and from the record that
    # python -m toolkit.execution.store prints, saved as JSON
    assert sweep_store.main([str(d / "results"), key]) == 0
    saved = d / f"{key}.json"
    saved.write_text(capsys.readouterr().out, encoding="utf-8")
    outputs = []
    for args in ([str(d), key], [str(d / "results"), key], [str(saved)]):
        assert fold.main(args) == 0, args
        outputs.append(capsys.readouterr().out)
    assert outputs[1] == outputs[0] and outputs[2] == outputs[0]
    lines = outputs[0].splitlines()
    assert len(lines) == 6
    for line in lines:  # "<patch> <metric> <new>  (recorded <old>)": the same to the printed digits
        new, old = re.match(r"\S+\s+\S+\s+(\S+)\s+\(recorded (\S+)\)", line).groups()
        assert new == old


def test_rerun_names_what_is_wrong_with_its_arguments(quick_section, capsys, tmp_path):
    _, _, d = quick_section
    assert fold.main([str(d), "fold-no-such-row"]) == 2
    assert "no result 'fold-no-such-row' in " in capsys.readouterr().err
    assert fold.main([str(tmp_path), "fold-d1-10-s1"]) == 2
    assert f"no task results in {tmp_path} (no results.sqlite)" in capsys.readouterr().err
    (tmp_path / "list.json").write_text("[1, 2]")
    assert fold.main([str(tmp_path / "list.json")]) == 2
    assert "a result is a JSON object, got a list" in capsys.readouterr().err
    assert fold.main([]) == 2 and "usage: python -m toolkit.studies.fold REPORT KEY" in capsys.readouterr().err


def test_reproduce_says_what_the_store_found(tmp_path, capsys):
    """``touchpatch reproduce`` on a report folder with a damaged and a stale result: both run
    again, and the command and the report say how many it found."""
    import argparse
    import sqlite3

    from toolkit.execution.tasks import task_store
    from toolkit.studies.run import add_cli

    out = tmp_path / "r"
    parser = argparse.ArgumentParser(prog="touchpatch")
    add_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["reproduce", "--studies", "fold", "--quick", "--jobs", "1", "--no-progress", "--out", str(out)])
    assert args.func(args) == 0
    assert "damaged" not in capsys.readouterr().err
    results = load_results(out / "results")
    bad, old = sorted(results)[:2]
    with task_store(out / "results", versions={"toolkit": "0.0.1"}) as store:  # as an older toolkit stored it
        store.put(results[old], old)
    db = sqlite3.connect(out / "results" / "results.sqlite")  # a record damaged behind the store's back
    with db:
        db.execute("UPDATE rows SET row = '[1, 2]' WHERE id = ?", (bad,))
    db.close()
    assert args.func(args) == 0
    err = capsys.readouterr().err
    assert f"1 damaged stored result(s) were moved aside and run again: {out / 'results' / 'results.sqlite'} (row {bad})" in err
    assert "1 stored result(s) came from other versions of the toolkit or its libraries and were run again" in err
    tasks = json.loads((out / "numbers.json").read_text())["tasks"]
    assert (tasks["ran"], tasks["stale"], len(tasks["damaged"])) == (2, 1, 1)
    assert ("1 damaged stored result(s) moved aside and run again; 1 stored result(s) of other toolkit or library "
            "versions run again") in (out / "report.md").read_text()
    again = load_results(out / "results", [bad, old], reuse_stale=False)
    assert again[bad]["patches"] == results[bad]["patches"] and again[old]["patches"] == results[old]["patches"]
