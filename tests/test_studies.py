"""Every study on small settings (``--quick``): its numbers are checked, not only its files."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from test_report import check_self_contained
from toolkit import studies
from toolkit.runner import FolderBusy, folder_lock
from toolkit.scene import parse_scene

@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> Path:
    """All studies, quick settings, two worker processes (real scans when the folder exists)."""
    out = tmp_path_factory.mktemp("reproduce") / "run"
    return studies.run_studies(list(studies.STUDIES), quick=True, jobs=2, out=out, progress=False)


@pytest.fixture(scope="module")
def numbers(quick_run: Path) -> dict:
    return json.loads((quick_run / "numbers.json").read_text())


def _rows(numbers: dict, table: str) -> list[dict]:
    return numbers["tables"][table]["rows"]


def test_report_folder_is_complete_and_self_contained(quick_run: Path, numbers: dict):
    for name in ("index.html", "report.md", "numbers.json", "config.json"):
        assert (quick_run / name).is_file(), name
    html = (quick_run / "index.html").read_text()
    n_img = check_self_contained(html)
    assert n_img == len(list((quick_run / "figures").glob("*.png"))) >= 6
    for table in numbers["tables"]:
        assert (quick_run / "tables" / f"{table}.csv").is_file(), table
    assert numbers["task_errors"] == {}
    assert "13.0042" in html and "0.0826" in html  # thesis reference values beside ours


def test_every_scene_is_a_valid_scene_file(quick_run: Path):
    files = sorted((quick_run / "scenes").glob("*.toml"))
    assert len(files) >= 20
    for f in files[:: max(1, len(files) // 10)]:
        scene = parse_scene(f)
        assert scene["sampling"]["half_length_mm"] > 0
        assert tomllib.loads(f.read_text())["mesh"]["path"]


def test_table31_regularisation_cuts_the_verification_error(numbers: dict):
    rows = _rows(numbers, "table31_bottle-neck")
    plain, reg, other = rows
    assert reg["err_verify"] < plain["err_verify"] / 2.0
    assert reg["tagc"] < plain["tagc"]
    assert reg["err_data"] >= plain["err_data"]  # the price: a slightly worse fit to the data
    assert reg["err_truth"] < plain["err_truth"]
    assert other["err_verify"] < plain["err_verify"]
    # the estimate is close to the exact neck curvatures (0.0172, -0.0424)
    assert plain["k1"] == pytest.approx(0.0172, abs=0.003) and plain["k2"] == pytest.approx(-0.0424, abs=0.004)
    assert plain["thesis_tagc"] == 16.3026 and reg["thesis_err_verify"] == 0.0826
    per_seed = numbers["data"]["table31_bottle-neck_per_seed"]
    assert len(per_seed) == 2 and all(r["regularised_err_verify"] < r["plain_err_verify"] for r in per_seed)


def test_table31_on_the_mustard_bottle(numbers: dict):
    if "table31_mustard-bottle-neck" not in numbers["tables"]:
        pytest.skip(f"YCB mustard bottle not found in {studies.DEFAULT_MESHES}")
    plain, reg, _ = _rows(numbers, "table31_mustard-bottle-neck")
    assert reg["err_verify"] < plain["err_verify"] / 3.0 and reg["tagc"] < plain["tagc"]


def test_table32_rows_have_truth_and_errors(numbers: dict):
    rows = _rows(numbers, "table32")
    names = [r["shape"] for r in rows]
    assert [s.name for s in studies.BUILTIN_SHAPES] == names[: len(studies.BUILTIN_SHAPES)]
    for r in rows:
        assert r["truth"] in ("exact", "libigl")
        assert r["err_truth"] is not None and 0 <= r["err_truth"] < 1.0, r
        assert r["err_verify"] < r["plain_err_verify"] * 1.05, r  # regularising does not hurt
    for r in rows[: len(studies.BUILTIN_SHAPES)]:
        assert r["truth"] == "exact" and r["rel"] < 0.1 and r["normal_deg"] < 1.0, r


def test_table33_accuracy_of_sampled_data(numbers: dict):
    rows = _rows(numbers, "table33")
    assert len(rows) == 5
    for r in rows:
        # 0.1 mm sensor noise: the mean |dz| to the mesh is of that order
        assert 0.02 < r["err_data"] < 0.3, r
        assert r["n_vertices"] > 10 and r["n_data"] > 50
    if any(r["model"] == "pear" for r in rows):
        pear = next(r for r in rows if r["model"] == "pear")
        assert pear["thesis_model"] == "Pear" and pear["thesis_err"] == 0.153


def test_estimator_comparison(numbers: dict):
    rows = {(r["noise"], r["method"]): r for r in _rows(numbers, "compare")}
    three = rows[(0.0, "three-curve (thesis, auto fits)")]
    jet2 = rows[(0.0, "jet degree 2, all points")]
    assert three["median_rel"] < 0.01  # noise-free curves: the estimator is accurate
    assert jet2["median_rel"] > three["median_rel"]  # a quadric over +-10 mm is biased
    assert {m for _, m in rows} == {label for label, _ in studies.METHODS}


def test_tradeoff_front_and_verdicts(numbers: dict):
    rows = _rows(numbers, "tradeoff")
    by = {(r["factor"], r["value"]): r for r in rows}
    fast = by[("baseline", studies.tradeoff_settings(True)[0][1])]
    thesis = by[("optimiser", "thesis")]
    assert thesis["patch_ms"] > 5 * fast["patch_ms"]  # the thesis's steepest descent is slow
    assert any(r["front_curv"] for r in rows if not r["environment"])
    assert any(r["front_patch"] for r in rows if not r["environment"])
    assert all(r["never_worth_it"] is None for r in rows if r["environment"])
    never = numbers["summary"]["tradeoff"]["never_worth_it"]
    assert "optimiser = thesis" in never
    noisy = [r for r in rows if r["factor"] == "noise sigma mm"]
    assert max(noisy, key=lambda r: float(r["value"]))["curv_err"] > min(noisy, key=lambda r: float(r["value"]))["curv_err"]


def test_stability_has_no_silent_failure(numbers: dict):
    rows = _rows(numbers, "stability")
    keys = {c["name"]: c["key"] for c in studies.stability_cases(True)}
    assert len(rows) == len(keys)
    silent = [r for r in rows if r["outcome"] in ("FAILURE", "crash")]
    assert not silent, silent
    outcomes = {r["outcome"] for r in rows}
    assert {"accurate", "flagged", "clear error"} <= outcomes
    # the degenerate planes of thesis case (b) are refused with a message that says what to change
    degenerate = [r for r in rows if r["group"] == "degenerate planes" and r["outcome"] == "clear error"]
    assert degenerate and all("rotate the sampling plane" in r["why"] for r in degenerate)


def test_heavy_in_plane_noise_is_not_silently_wrong():
    # Noise (1.2 mm) above the sample spacing (0.6 mm) once cut the curve at swapped
    # neighbours and left a 7-point fit that under-reported its error.
    case = next(c for c in studies.stability_cases(True) if "in-plane noise 10 %" in c["name"])
    result = studies.stability_case({**case, "seeds": 10})
    assert set(result["counts"]) <= {"accurate", "flagged", "clear error"}, result["counts"]


def test_restarted_run_skips_finished_scenes(quick_run: Path):
    again = studies.run_studies(list(studies.STUDIES), quick=True, jobs=1, out=quick_run, progress=False)
    numbers = json.loads((again / "numbers.json").read_text())
    assert numbers["tasks"]["ran"] == 0 and numbers["tasks"]["skipped"] == numbers["tasks"]["total"]


def test_run_dir_continues_an_unfinished_run(tmp_path: Path):
    cfg = studies.Config(quick=True)
    first = studies.run_dir(tmp_path, "stability", cfg)
    first.mkdir(parents=True)
    (first / "config.json").write_text(json.dumps({"config": cfg.as_dict()}))
    assert studies.run_dir(tmp_path, "stability", cfg) == first  # unfinished: continue it
    assert studies.run_dir(tmp_path, "stability", studies.Config(quick=False)) != first  # other settings
    (first / "index.html").write_text("done")
    assert studies.run_dir(tmp_path, "stability", cfg) != first  # finished: a new folder


def test_classify_outcomes():
    truth = {"k1": 0.02, "k2": -0.04, "normal": np.array([0, 0, 1.0]), "d1": np.array([1.0, 0, 0])}
    base = {"normal": [0, 0, 1.0], "d1": [1.0, 0, 0], "umbilic": False, "fits": [{"tangent_std": 1e-4}]}
    good = {**base, "k1": 0.0201, "k2": -0.0401, "k1_std": 1e-4, "k2_std": 1e-4}
    assert studies.classify(good, truth)[0] == "accurate"
    honest = {**base, "k1": 0.03, "k2": -0.04, "k1_std": 0.005, "k2_std": 0.005}
    assert studies.classify(honest, truth)[0] == "flagged"
    silent = {**base, "k1": 0.03, "k2": -0.04, "k1_std": 1e-5, "k2_std": 1e-5}
    outcome, why = studies.classify(silent, truth)
    assert outcome == "FAILURE" and "beyond the reported uncertainty" in why


def test_meshes_folder_given_but_missing_is_a_clear_error(tmp_path: Path):
    with pytest.raises(ValueError, match="meshes folder not found"):
        studies.run_studies(["stability"], quick=True, meshes=tmp_path / "nope", out=tmp_path / "r", progress=False)
    assert studies.meshes_dir(tmp_path) == tmp_path.resolve()
    assert studies.available_scans(tmp_path) == []  # an empty folder: built-in meshes only


def test_pareto_front():
    t = np.array([1.0, 2.0, 3.0, 2.5])
    e = np.array([3.0, 1.0, 0.5, 2.0])
    assert studies.pareto_front(t, e).tolist() == [True, True, True, False]


def test_a_second_run_into_a_busy_report_folder_stops(tmp_path):
    with folder_lock(tmp_path / "r"):
        with pytest.raises(FolderBusy, match="--fresh"):
            studies.run_studies(["stability"], quick=True, out=tmp_path / "r", progress=False)
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == [".lock"]


def test_failed_scenes_are_listed_with_their_messages(tmp_path):
    from toolkit.report import Report
    from toolkit.studies.common import report_failures

    report = Report("t", tmp_path)
    results = {"t32-pear": {"status": "ok"}, "t32-stone": {"status": "error", "error_type": "DegenerateSampling",
                                                            "error": "tangents nearly parallel"},
               "t33-pear": {"status": "error", "error": "other table"}}
    report_failures(report, results, "t32-", "Table 3.2 scenes that failed")
    assert report.blocks == [("h3", "Table 3.2 scenes that failed"),
                             ("p", "t32-stone: DegenerateSampling: tangents nearly parallel")]
    report_failures(report, {"t32-pear": {"status": "ok"}}, "t32-", "none")
    assert len(report.blocks) == 2  # nothing failed: no heading
