"""The verdict rule (:mod:`toolkit.verdict`): every quantity against its tolerance AND the
uncertainty the result reports; the stability cases it now calls wrong; stability case files
that re-run; the sweeps' verdict column."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from toolkit import studies
from toolkit.execution.tasks import load_results
from toolkit.mesh import builtin_mesh
from toolkit.scene import validate_scene
from toolkit.studies import stability as st
from toolkit.sweep.worker import evaluate_scene
from toolkit.truth import exact_truth
from toolkit.verdict import OUTCOMES, RULE, judge_estimate, judge_patch, worst

TRUTH = {"k1": 0.02, "k2": -0.04, "normal": np.array([0, 0, 1.0]), "d1": np.array([1.0, 0, 0])}
BASE = {"normal": [0, 0, 1.0], "d1": [1.0, 0, 0], "umbilic": False, "fits": [{"tangent_std": 1e-4}]}


def _cases() -> dict[str, dict]:
    return {c["name"]: c for c in studies.stability_cases(False)}


# ----------------------------------------------------------------------------- the named cases


def test_torus_facets_k1_37_percent_off_is_a_failure():
    # the thesis's per-curve estimate on the torus's facets: 37 % off, beyond its reported error
    case = _cases()["torus mesh (1.5 mm edges) sampled every 0.1 mm, three points"]
    r = studies.stability_case({**case, "estimator": "per-curve"})
    assert r["outcome"] == "FAILURE" and r["why"].startswith("k1 off by")
    assert r["k1_true"] == pytest.approx(-0.003815, abs=1e-6)
    assert r["k1"] == pytest.approx(-0.005229, abs=1e-6)  # 37 % off, 4.8 of its own std
    k1 = r["verdict"]["checks"]["k1"]
    assert not k1["within_tolerance"] and not k1["within_uncertainty"]
    assert abs(r["k1"] - r["k1_true"]) / r["k1_std"] == pytest.approx(4.8, abs=0.05)
    assert "37.1 % of |k1|" in r["why"]
    # the default joint fit on the same curves: half the error, and within three of its std
    r = studies.stability_case(case)
    assert r["outcome"] == "flagged" and r["why"].startswith("k1 off by")
    assert abs(r["k1"] - r["k1_true"]) / abs(r["k1_true"]) < 0.2
    assert abs(r["k1"] - r["k1_true"]) / r["k1_std"] < 3.0


def test_torus_at_1000_mm_k1_11_percent_off_is_not_accurate():
    r = studies.stability_case(_cases()["torus outer, tube radius 1000 mm"])
    assert r["outcome"] != "accurate" and "k1 off by" in r["why"]
    assert abs(r["k1"] - r["k1_true"]) / abs(r["k1_true"]) == pytest.approx(0.106, abs=0.002)
    # within three of its own standard errors: the result warned, so flagged, not silently wrong
    assert r["outcome"] == "flagged"


# ----------------------------------------------------------------------------- hand-made outcomes


def test_exact_data_with_zero_std_is_accurate():
    est = {**BASE, "k1": 0.02 * (1 + 1e-10), "k2": -0.04 * (1 - 1e-10), "k1_std": 0.0, "k2_std": 0.0,
           "fits": [{"tangent_std": 0.0}]}
    v = judge_estimate(est, TRUTH)
    assert v.outcome == "accurate", v.why
    assert [c.quantity for c in v.checks] == ["k1", "k2", "normal", "d1"]
    assert all(c.within_tolerance and c.within_uncertainty for c in v.checks)


def test_a_small_curvature_is_judged_against_its_own_size():
    # k1 off by 0.0016 = 8 % of |k1| but 4 % of max|k|: the old rule (5 % of max|k|) called it accurate
    est = {**BASE, "k1": 0.0216, "k2": -0.04, "k1_std": 1e-5, "k2_std": 1e-5}
    v = judge_estimate(est, TRUTH)
    assert v.outcome == "FAILURE" and v.why.startswith("k1 off by 0.0016 1/mm (8 % of |k1|")
    tol = RULE.k_rtol * 0.02 + RULE.k_scale_rtol * 0.04 + RULE.k_atol
    assert v.checks[0].tolerance == pytest.approx(tol, rel=1e-12)
    assert f"tolerance {tol:.3g}, 3 std 3e-05" in v.why


def test_outside_tolerance_within_reported_uncertainty_is_flagged():
    est = {**BASE, "k1": 0.03, "k2": -0.04, "k1_std": 0.005, "k2_std": 0.005}
    v = judge_estimate(est, TRUTH)
    assert v.outcome == "flagged" and v.why.startswith("k1 off by 0.01 1/mm (50 % of |k1|") and "k2 off" not in v.why


def test_within_tolerance_beyond_reported_uncertainty_is_overconfident():
    est = {**BASE, "k1": 0.0205, "k2": -0.0401, "k1_std": 1e-6, "k2_std": 1e-3}
    v = judge_estimate(est, TRUTH)
    assert v.outcome == "overconfident" and v.why.startswith("k1 off by 0.0005")
    assert v.checks[0].within_tolerance and not v.checks[0].within_uncertainty


def test_outside_both_is_a_failure_and_names_every_offender():
    est = {**BASE, "k1": 0.03, "k2": -0.05, "k1_std": 1e-5, "k2_std": 1e-5, "normal": [0, np.sin(0.1), np.cos(0.1)]}
    v = judge_estimate(est, TRUTH)
    assert v.outcome == "FAILURE"
    assert [part.split(" off by")[0] for part in v.why.split("; ")] == ["k1", "k2", "normal"]
    d = v.as_dict()
    assert json.loads(json.dumps(d)) == d and set(d["checks"]) == {"k1", "k2", "normal", "d1"}
    assert d["checks"]["normal"]["error"] == pytest.approx(np.degrees(0.1))


def test_directions_on_a_point_reported_umbilic_are_flagged():
    d1 = [np.cos(np.radians(40)), np.sin(np.radians(40)), 0.0]  # 40 deg off
    est = {**BASE, "k1": 0.02, "k2": -0.04, "k1_std": 1e-7, "k2_std": 1e-7, "d1": d1}
    assert judge_estimate(est, TRUTH).outcome == "FAILURE"
    v = judge_estimate({**est, "umbilic": True}, TRUTH)
    assert v.outcome == "flagged" and "d1 off by 40 deg" in v.why and "reported umbilic" in v.why


def test_d1_is_not_judged_at_an_umbilic_truth():
    truth = {**TRUTH, "k1": -0.04, "k2": -0.04}
    est = {**BASE, "k1": -0.04, "k2": -0.04, "k1_std": 0.0, "k2_std": 0.0, "d1": [0, 1.0, 0]}
    v = judge_estimate(est, truth)
    assert v.outcome == "accurate" and "d1" not in [c.quantity for c in v.checks] and "d1 not judged" in v.why


def test_non_finite_estimate_is_a_failure_and_bad_input_an_error():
    assert judge_estimate({**BASE, "k1": float("nan"), "k2": -0.04, "k1_std": 1e-3, "k2_std": 1e-3},
                          TRUTH).outcome == "FAILURE"
    with pytest.raises(ValueError, match="estimate lacks k2_std"):
        judge_estimate({**BASE, "k1": 0.02, "k2": -0.04, "k1_std": 1e-3}, TRUTH)
    with pytest.raises(ValueError, match="normal_std_deg"):
        judge_estimate({**BASE, "k1": 0.02, "k2": -0.04, "k1_std": 1e-3, "k2_std": 1e-3, "fits": []}, TRUTH)
    with pytest.raises(ValueError, match="truth curvatures must be finite"):
        judge_estimate({**BASE, "k1": 0.02, "k2": -0.04, "k1_std": 1e-3, "k2_std": 1e-3}, {**TRUTH, "k1": np.inf})
    with pytest.raises(ValueError, match="outcomes must be"):
        worst(["accurate", "fine"])
    assert worst(["accurate", "not measured", "flagged"]) == "not measured"
    assert OUTCOMES.index("overconfident") < OUTCOMES.index("FAILURE")


def test_patch_without_verification_points_is_not_measured():
    v = judge_patch(None, 0.01, 0.01, 10.0)
    assert v.outcome == "not measured" and "no verification point" in v.why and v.checks == ()
    # the thresholds: 2 sigma + 1 % of the half length; 3 data residuals + 1 %
    assert judge_patch(0.11, 0.02, 0.01, 10.0).outcome == "accurate"  # 0.11 <= 0.12
    assert judge_patch(0.14, 0.02, 0.01, 10.0).outcome == "flagged"  # 0.14 <= 3 * 0.02 + 0.1
    assert judge_patch(0.5, 0.02, 0.01, 10.0).outcome == "FAILURE"
    assert judge_patch(0.11, 0.001, 0.01, 10.0).outcome == "overconfident"  # 0.11 > 0.003 + 0.1


# ----------------------------------------------------------------------------- case files


@pytest.fixture(scope="module")
def stability_run(tmp_path_factory) -> Path:
    return studies.run_studies(["stability"], quick=True, jobs=1, out=tmp_path_factory.mktemp("st") / "r", progress=False)


def test_every_stability_task_has_one_rerunnable_file(stability_run: Path):
    tasks = st.stability_tasks(studies.Config(quick=True))
    files = sorted((stability_run / "scenes").glob("*.toml"))
    assert len(files) == len(tasks) and {f.stem for f in files} == {t.key for t in tasks}
    numbers = json.loads((stability_run / "numbers.json").read_text())
    summary = numbers["summary"]["stability"]
    assert sum(summary["counts"].values()) == len(tasks)
    assert summary["findings"][0].startswith(f"Of {len(tasks)} extreme cases, judged on each of k1, k2, the normal")
    assert summary["findings"][1].startswith("No silent failure")  # the default joint fit: none in the quick set
    # none overconfident in the quick set since the straying contacts' errors count the across terms' change
    assert summary["findings"][2].startswith("None overconfident")
    md = (stability_run / "report.md").read_text()
    assert "AND its error is within 3 times the uncertainty" in md and "No silent failure." in md


@pytest.mark.parametrize("name", ["torus mesh (1.5 mm edges) sampled every 0.1 mm, three points",
                                  "near-flat, |k| = 1e-07 1/mm, noise 0.001 mm"])
def test_a_case_file_reruns_to_the_stored_result(stability_run: Path, name: str, capsys, tmp_path):
    key = "st-" + studies.common.slug(name)
    path = stability_run / "scenes" / f"{key}.toml"
    stored = load_results(stability_run / "results", [key])[key]
    again = studies.stability_case(st.load_case(path))
    assert again["outcome"] == stored["outcome"] and again["counts"] == stored["counts"]
    for k in ("k1", "k2", "k1_std", "k2_std", "k1_true", "k2_true"):
        assert again[k] == stored[k], k  # bit for bit
    parser = argparse.ArgumentParser(prog="touchpatch")
    studies.add_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["stability", "--case", str(path), "--json", str(tmp_path / "out.json")])
    assert args.func(args) == (1 if stored["outcome"] == "FAILURE" else 0)
    out = capsys.readouterr().out
    assert f"{stored['outcome']}" in out.splitlines()[0] and stored["why"] in out and f"{stored['k1']:12.6g}" in out
    assert json.loads((tmp_path / "out.json").read_text())["outcome"] == stored["outcome"]


@pytest.mark.parametrize("text, message", [
    ("[other]\nx = 1\n", r"no \[stability_case\] table"),
    ('[stability_case]\nname = "a"\ngroup = "g"\nkey = "st-a"\nsurface = "cube"\n', r"stability_case\.surface = 'cube'"),
    ('[stability_case]\nname = "a"\ngroup = "g"\nkey = "st-b"\nsurface = "flat"\n', r"stability_case\.key = 'st-b'"),
    ('[stability_case]\nname = "a"\ngroup = "g"\nkey = "st-a"\nsurface = "flat"\nseeds = 1\nk = 0.0\n',
     r"missing stability_case\.noise"),
    ('[stability_case]\nname = "a"\ngroup = "g"\nkey = "st-a"\nsurface = "flat"\nseeds = 1\nk = "x"\nnoise = 0.0\n',
     r"stability_case\.k must be a finite number, got 'x'"),
    ('[stability_case]\nname = "a"\ngroup = "g"\nkey = "st-a"\nsurface = "flat"\nseeds = 1\nk = 0.0\nnoise = 0.0\n'
     'colour = 1\n', r"unknown key stability_case\.colour"),
])
def test_bad_case_file_names_the_file_and_key(tmp_path, text, message):
    path = tmp_path / "case.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=message) as info:
        st.load_case(path)
    assert str(path) in str(info.value)
    with pytest.raises(ValueError, match="not found"):
        st.load_case(tmp_path / "nope.toml")


def test_every_case_round_trips_through_its_file(tmp_path):
    for c in studies.stability_cases(False):
        path = tmp_path / f"{c['key']}.toml"
        path.write_text(st.case_toml(c), encoding="utf-8")
        assert st.load_case(path) == c
    assert "touchpatch stability --case" in st.case_toml(c)


# ----------------------------------------------------------------------------- sweeps


def _sweep_scene(mesh: str, point: list[float], spacing: float, estimator: str = "joint") -> dict:
    return validate_scene({"mesh": {"path": mesh, "resolution_mm": 1.5},
                           "reference": {"point": point, "approach": [0, 0, -1.0]},
                           "sampling": {"azimuths_deg": [0.0, 60.0, 120.0], "tilts_deg": [0.0, 10.0, -10.0],
                                        "half_length_mm": 8.0, "spacing_mm": spacing},
                           "estimate": {"estimator": estimator}})


def test_sweep_row_carries_the_verdict_and_a_wrong_status():
    # the stability study's torus-facets case as a sweep scene: the per-curve estimate is
    # silently 37 % off in k1 (the default joint fit is not: see the torus-facets test above)
    row = evaluate_scene(_sweep_scene("builtin:torus", [30.0, 30.0, 60.0], 0.1, estimator="per-curve"))
    assert row["verdict"] == "FAILURE" and row["status"] == "wrong" and row["verdict_truth"] == "exact"
    assert row["reason"].split(";")[0] == "wrong" and row["verdict_why"].startswith("k1 off by")
    est = {"k1": row["est_k1"], "k2": row["est_k2"], "k1_std": row["est_k1_std"], "k2_std": row["est_k2_std"],
           "normal": [row[f"est_normal_{a}"] for a in "xyz"], "d1": [row[f"est_d1_{a}"] for a in "xyz"],
           "umbilic": row["est_umbilic"], "normal_std_deg": row["est_normal_std_deg"]}
    assert np.linalg.norm(est["normal"]) == pytest.approx(1.0) and np.linalg.norm(est["d1"]) == pytest.approx(1.0)
    assert row["est_k1"] == pytest.approx(-0.005229, abs=1e-6)
    # the row's columns hold what the rule needs: judged again from them, the same verdict
    t = exact_truth(builtin_mesh("torus", 1.5).surface, np.array([row[f"ref_{a}_mm"] for a in "xyz"]))
    again = judge_estimate(est, {"k1": t.k1, "k2": t.k2, "normal": t.normal, "d1": t.d1})
    assert again.outcome == row["verdict"] and again.why == row["verdict_why"]
    ok = evaluate_scene(_sweep_scene("builtin:ellipsoid", [8.0, 5.0, 25.0], 0.5))
    assert ok["verdict"] == "accurate" and ok["status"] == "ok" and ok["reason"] == ""
