"""Every study on small settings (``--quick``): its numbers are checked, not only its files."""

from __future__ import annotations

import csv
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from test_report import check_self_contained, unit_violations
from toolkit import studies
from toolkit.execution.tasks import FolderBusy, folder_lock, load_results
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
    html = (quick_run / "index.html").read_text()
    n_img = check_self_contained(html)
    assert n_img == len(list((quick_run / "figures").glob("*.png"))) >= 6
    report = (quick_run / "report.md").read_text()
    assert report.startswith("# touchpatch reproduce (quick)") and "## Findings" in report
    assert set(json.loads((quick_run / "config.json").read_text())) >= {"config", "studies", "jobs"}
    # every table's CSV holds the numbers.json table: its columns in order, its rows, its values
    for name, table in numbers["tables"].items():
        with open(quick_run / "tables" / f"{name}.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        columns = list(table["columns"])
        assert list(rows[0]) == columns if rows else not table["rows"], name
        assert len(rows) == len(table["rows"]), name
        for got, want in zip(rows, table["rows"]):
            for c in columns:
                value = want.get(c)
                if isinstance(value, float):
                    assert float(got[c]) == pytest.approx(value, rel=1e-9, abs=1e-12), (name, c)
                elif value is not None and not isinstance(value, (list, dict)):
                    assert got[c] == str(value), (name, c)
    assert numbers["task_errors"] == {}
    assert "13.0042" in html and "0.0826" in html  # thesis reference values beside ours


def test_every_task_reruns_from_a_file(quick_run: Path, numbers: dict):
    """Every number comes from a file a documented command re-runs: one scene or stability-case
    file per task, except the fold rows with errors put into the estimate (re-run from their result)."""
    rerun = numbers["tasks"]["rerun"]
    assert sum(len(keys) for keys in rerun.values()) == numbers["tasks"]["total"]
    files = {f.stem for f in (quick_run / "scenes").glob("*.toml")}
    assert files == set(rerun["scene"]) | set(rerun["case"])
    assert len(rerun["case"]) == len(studies.stability_cases(True))
    stored = load_results(quick_run / "results", rerun["options"])
    for key in rerun["options"]:
        assert key.startswith("fold-") and "base_scene" in stored[key]


def test_every_numeric_column_has_a_unit_or_is_unitless(numbers: dict):
    assert unit_violations(numbers) == []


def test_every_scene_is_a_valid_scene_file(quick_run: Path):
    # stability cases: touchpatch stability --case FILE
    cases = [quick_run / "scenes" / f"{c['key']}.toml" for c in studies.stability_cases(True)]
    assert all(studies.stability.load_case(f)["key"] == f.stem for f in cases)
    files = sorted(set((quick_run / "scenes").glob("*.toml")) - set(cases))
    assert len(files) >= 20
    for f in files[:: max(1, len(files) // 10)]:
        scene = parse_scene(f)
        assert scene["sampling"]["half_length_mm"] > 0
        assert tomllib.loads(f.read_text())["mesh"]["path"]


def test_table31_regularisation_cuts_the_verification_error(numbers: dict):
    rows = _rows(numbers, "table31_bottle-neck")  # numbers.json keys carry the header's unit (k1_per_mm, ...)
    plain, reg, other = rows
    assert reg["err_verify_mm"] < plain["err_verify_mm"] / 2.0
    assert reg["tagc"] < plain["tagc"]
    assert reg["err_data_mm"] >= plain["err_data_mm"]  # the price: a slightly worse fit to the data
    assert reg["err_truth_mm"] < plain["err_truth_mm"]
    assert other["err_verify_mm"] < plain["err_verify_mm"]
    # the estimate is close to the exact neck curvatures (0.0172, -0.0424)
    assert plain["k1_per_mm"] == pytest.approx(0.0172, abs=0.003) and plain["k2_per_mm"] == pytest.approx(-0.0424, abs=0.004)
    assert plain["thesis_tagc"] == 16.3026 and reg["thesis_err_verify_mm"] == 0.0826
    per_seed = numbers["data"]["table31_bottle-neck_per_seed"]
    assert len(per_seed) == 2 and all(r["regularised_err_verify"] < r["plain_err_verify"] for r in per_seed)
    # interpolation and extrapolation apart: 24 of the 171 verification points lie outside the domain
    for r in (plain, reg, other):
        assert r["n_verify_outside"] == 24
        assert r["err_verify_inside_mm"] < r["err_verify_mm"] < r["err_verify_outside_mm"]
    assert numbers["tables"]["table31_bottle-neck"]["columns"]["err_verify_mm"]["header"] == "err. verify, all 171 pts (mm)"
    findings = numbers["summary"]["table31"]["findings"]
    assert any(f.startswith("Table 3.1, bottle neck: the regularised patch's verification error") for f in findings)


def test_table31_on_the_mustard_bottle(numbers: dict):
    if "table31_mustard-bottle-neck" not in numbers["tables"]:
        pytest.skip(f"YCB mustard bottle not found in {studies.DEFAULT_MESHES}")
    plain, reg, _ = _rows(numbers, "table31_mustard-bottle-neck")
    assert reg["err_verify_mm"] < plain["err_verify_mm"] / 3.0 and reg["tagc"] < plain["tagc"]


#: Table 3.2's relative curvature error against libigl on each scan, as the quick run measures it.
SCAN_REL_MEASURED = {"pear": 0.043, "stone flake": 0.54, "apple": 0.090, "lemon": 0.23, "orange": 0.021,
                     "bunny": 0.13, "scallop shell": 0.73}


def test_table32_rows_have_truth_and_errors(numbers: dict):
    rows = _rows(numbers, "table32")
    names = [r["shape"] for r in rows]
    assert [s.name for s in studies.BUILTIN_SHAPES] == names[: len(studies.BUILTIN_SHAPES)]
    for r in rows:
        assert r["truth"] in ("exact", "libigl")
        assert r["err_verify_mm"] < r["plain_err_verify_mm"] * 1.05, r  # regularising does not hurt
    # Patch against the truth (mm): measured (quick) at most 0.139 on the built-in shapes (the
    # outer torus) and 0.341 on the scans (the bunny); bounds about twice that.
    for r in rows[: len(studies.BUILTIN_SHAPES)]:
        assert r["truth"] == "exact" and r["rel"] < 0.1 and r["normal_deg"] < 1.0, r  # measured 0.068, 0.16 deg
        assert r["err_truth_mm"] < 0.3, r
        assert r["k1_exact_per_mm"] is not None and 0 < r["k1_std_per_mm"] < 0.01 and 0 < r["k2_std_per_mm"] < 0.01, r
    for r in rows[len(studies.BUILTIN_SHAPES):]:  # scans: libigl is the reference, no exact value
        assert r["truth"] == "libigl" and r["k1_exact_per_mm"] is None and r["k1_libigl_per_mm"] is not None, r
        assert r["err_truth_mm"] < 0.7, r
        # the estimate against libigl, per scan: about twice what the quick run measures (the
        # thin, ridged scallop shell and the chipped stone flake are far from libigl's)
        assert r["rel"] < 2 * SCAN_REL_MEASURED[r["shape"]], r
    headers = [c["header"] for c in numbers["tables"]["table32"]["columns"].values()]
    assert "libigl k1 (1/mm)" in headers and not any("true k" in h for h in headers)
    assert numbers["summary"]["table32"]["findings"]


def test_table32_overview_figure(quick_run: Path):
    png = quick_run / "figures" / "overview_t32.png"
    assert png.is_file() and png.stat().st_size < 300_000


def test_table33_accuracy_of_sampled_data(numbers: dict):
    rows = _rows(numbers, "table33")
    summary = numbers["summary"]["table33"]
    assert len(rows) == 9 == 3 * len(studies.tables.T33_NOISE) and len(summary["findings"]) >= 2
    # the objects closest to the thesis's: pear, stone flake, bunny (or the stated stand-ins)
    assert summary["objects"] == [stand_in if scan in summary["fallback"] else scan
                                  for scan, stand_in, _ in studies.tables.T33_OBJECTS]
    for r in rows:
        assert r["e_abs_noise_mm"] == pytest.approx(r["noise_mm"] * np.sqrt(2 / np.pi), rel=1e-12)
        assert 0.005 < r["err_data_mm"] < 0.3, r
        assert r["n_vertices"] > 10 and r["n_data"] > 50
    for name in summary["objects"]:
        by = {r["noise_mm"]: r for r in rows if r["model"] == name}
        assert by[0.0]["err_data_mm"] < by[0.1]["err_data_mm"], name  # the noise is most of the 0.1 mm row's error
    if "pear" in summary["objects"]:
        thesis = {r["model"]: (r["thesis_model"], r["thesis_err_mm"]) for r in rows}
        assert thesis["pear"] == ("Pear", 0.153) and thesis["stone flake"] == ("Stone", 0.169)
        assert thesis["bunny"] == ("", None)  # nearest to the figurines, but none of them


def test_estimator_comparison(numbers: dict):
    rows = {(r["noise_mm"], r["method"]): r for r in _rows(numbers, "compare")}
    default, per_curve = rows[(0.0, "joint fit (default)")], rows[(0.0, "per-curve (thesis)")]
    jet2 = rows[(0.0, "jet degree 2, all points")]
    assert default["median_rel"] < 0.01 and per_curve["median_rel"] < 0.01  # noise-free curves: accurate
    assert jet2["median_rel"] > default["median_rel"]  # a quadric over +-10 mm is biased
    assert {m for _, m in rows} == {label for label, _ in studies.METHODS} | {studies.compare.ORACLE}
    oracle = rows[(0.05, studies.compare.ORACLE)]
    assert all(oracle["median_rel"] <= r["median_rel"] for (nz, m), r in rows.items() if nz == 0.05 and "libigl" not in m)
    # the Cramér-Rao floor: a ratio for every estimator from the data at 0.05 mm (an unbiased
    # estimate cannot go below 1; a biased one, as the low-degree fits are, can), none without noise
    assert all(r["ratio_floor"] is None for (nz, _), r in rows.items() if nz == 0.0)
    assert all(0.1 < r["ratio_floor"] < 100 for (nz, m), r in rows.items()
               if nz == 0.05 and m in ("joint fit (default)", "per-curve (thesis)", "jet degree 4, all points"))
    summary = numbers["summary"]["compare"]
    # quick: the comparison's noise levels 0 and 0.05 mm
    assert summary["scenes"] == {"0": 6, "0.05": 6}
    assert all(r["n"] == summary["scenes"][f"{nz:g}"] for (nz, _), r in rows.items())
    assert [f.split(" (")[0] for f in summary["findings"]] == [f"At noise {nz:g} mm" for nz in (0.0, 0.05)]


def test_tradeoff_front_and_verdicts(numbers: dict, quick_run: Path):
    rows = _rows(numbers, "tradeoff")
    world = _rows(numbers, "tradeoff_world")
    by = {r["label"]: r for r in rows + world}
    base, thesis = by["baseline"], by["optimiser = thesis"]
    assert all(r["repetitions"] == studies.tradeoff.REPETITIONS >= 5 for r in rows + world)
    for r in rows + world:
        for st in studies.tradeoff.STAGES:
            assert r[f"{st}_q25"] <= r[f"{st}_ms"] <= r[f"{st}_q75"], (r["label"], st)
    assert thesis["patch_regularised_ms"] > 5 * base["patch_regularised_ms"]  # the thesis's steepest descent is slow
    cap = studies.tradeoff.THESIS_MAX_ITER
    assert thesis["converged"] == f"not converged (stopped at {cap} iterations) in 2 of 2 scenes"
    assert base["converged"] == "yes"
    never = numbers["summary"]["tradeoff"]["never_worth_it"]
    assert "optimiser = thesis" in never and thesis["beaten_by"] == "baseline"
    # world conditions are neither on a front nor in a verdict, and not in the settings' table
    assert {r["factor"] for r in world} == {"noise sigma mm", "mesh resolution mm"}
    assert not {r["factor"] for r in rows} & {r["factor"] for r in world}
    assert all(r["never_worth_it"] is None and r["front_curv"] is None for r in world)
    # every verdict stays within its factor (the baseline belongs to all)
    for factor, members in numbers["summary"]["tradeoff"]["verdicts"].items():
        for label, v in members.items():
            assert all(b == "baseline" or b.startswith(factor + " = ") for b in v["beaten_by"]), (label, v)
    assert any(v["front_curv"] for m in numbers["summary"]["tradeoff"]["verdicts"].values() for v in m.values())
    noisy = sorted((r for r in world if r["factor"] == "noise sigma mm"), key=lambda r: float(r["value"]))
    assert noisy[-1]["curv_err"] > 5 * noisy[0]["curv_err"]
    md = (quick_run / "report.md").read_text()
    assert "**Where the time goes.**" in md and "not converged (stopped at" in md and "**Never worth it" in md
    # the total is the sum of every stage, the snap included
    results = load_results(quick_run / "results")
    result = results[next(k for k in results if k.startswith("tr-") and "--baseline--" in k and k.endswith("-r1"))]
    t = result["timing_s"]
    assert t["pipeline"] == pytest.approx(sum(t[k] for k in studies.common.PIPELINE_STAGES), rel=1e-12)


def test_tradeoff_scene_files_carry_their_setting(quick_run: Path):
    from toolkit.scene import run_scene

    tr = studies.tradeoff
    scenes, results = quick_run / "scenes", load_results(quick_run / "results")
    settings = {s.label: s for s in studies.tradeoff_settings(True)}
    for label in ("optimiser = thesis", "fit degree (forced) = 2", "TAGC grid points = 5000"):
        s = settings[label]
        base = (scenes / f"{tr.task_prefix(s.factor, settings['baseline'])}bottle-neck-s1-r1.toml").read_bytes()
        path = scenes / f"{tr.task_prefix(s.factor, s)}bottle-neck-s1-r1.toml"
        assert path.read_bytes() != base, label
        study = results[path.stem]
        again = run_scene(path)
        for k in ("k1", "k2"):
            assert again["estimate"][k] == pytest.approx(study["estimate"][k], rel=1e-9), (label, k)
        mine, theirs = again["patches"]["regularised"], study["patches"]["regularised"]
        assert mine["method"] == theirs["method"] and mine["iterations"] == theirs["iterations"], label
        assert mine["grid_points"] == theirs["grid_points"] and mine["converged"] == theirs["converged"], label
        assert mine["tagc"] == pytest.approx(theirs["tagc"], rel=1e-9), label


def test_tradeoff_tasks_run_round_robin_in_factor_blocks():
    tr = studies.tradeoff
    cfg = studies.Config(quick=True)
    tasks = tr.tradeoff_tasks(cfg)
    reps = [int(t.key.rsplit("-r", 1)[1]) for t in tasks]
    assert reps == sorted(reps) and set(reps) == set(range(1, tr.REPETITIONS + 1))
    per_rep = [[t.key.rsplit("-r", 1)[0] for t in tasks if t.key.endswith(f"-r{r}")] for r in sorted(set(reps))]
    blocks = tr.factor_blocks(studies.tradeoff_settings(True))
    n_shapes = len(tr.TRADEOFF_SHAPES)
    assert all(sorted(p) == sorted(per_rep[0]) for p in per_rep)  # every setting, shape and seed in every repetition
    assert len(per_rep[0]) == sum(len(m) for m in blocks.values()) * n_shapes
    assert per_rep[0] != per_rep[1]  # each repetition in its own (seeded) order
    # within a repetition, each factor's block (the baseline and its values) runs side by side
    for keys in per_rep:
        order = [next(f for f in blocks if k.startswith(f"tr-{studies.common.slug(f)}--")) for k in keys]
        assert [f for i, f in enumerate(order) if i == 0 or order[i - 1] != f] == list(dict.fromkeys(order))
    assert [t.key for t in tr.tradeoff_tasks(cfg)] == [t.key for t in tasks]


def test_stability_outcome_counts(numbers: dict):
    rows = _rows(numbers, "stability")
    keys = {c["name"]: c["key"] for c in studies.stability_cases(True)}
    assert len(rows) == len(keys)
    # judged on every curvature and against the reported uncertainty (toolkit.verdict), the
    # default joint fit: no silent failure (the per-curve estimate had one, the torus facets'
    # k1 37 % off and 4.8 of its std), none overconfident (the straying contacts' d1 was beyond
    # 3 times its reported uncertainty before that counted the across terms' model change)
    counts = numbers["summary"]["stability"]["counts"]
    assert {k: v for k, v in counts.items() if v} == {"accurate": 13, "flagged": 9, "clear error": 2}
    assert [r["case"] for r in rows if r["outcome"] in ("FAILURE", "crash", "overconfident")] == []
    # the degenerate planes of thesis case (b) are refused with a message that says what to change
    degenerate = [r for r in rows if r["group"] == "degenerate planes" and r["outcome"] == "clear error"]
    assert degenerate and all("rotate the sampling plane" in r["why"] for r in degenerate)


def test_exact_contacts_straying_smoothly_report_errors_that_cover_them():
    # On the bottle neck, the across terms of contacts straying by a smooth 0.05 mm are nearly
    # collinear with the curves' own terms: the fit with them was 0.7 % off in k1 at 8 of its
    # reported errors, without them 1e-5 off. The reported errors now count the change between
    # the two fits: measured 0.99 and 1.02 of them (k1, 0.05 and 0.2 mm), 0.99 and 0.91 (k2).
    for case in (c for c in studies.stability_cases(False) if c.get("stray")):
        result = studies.stability_case(case)
        assert result["outcome"] == "accurate", result["why"]
        for k in ("k1", "k2"):
            assert abs(result[k] - result[k + "_true"]) < 1.1 * result[k + "_std"], (case["name"], k)


def test_an_exact_umbilic_reports_errors_that_cover_its_sorted_curvatures():
    # At an umbilic (the a = b ellipsoid, noise 0.001 mm) k1 and k2 are the mean curvature
    # plus and minus the length of a noisy 2-vector: the estimate's k2 is biased low by it,
    # and its linearised std counted only its noise along one direction. Seed 9's k2 was
    # 0.00027 1/mm off at 3.8 of its std (overconfident); with each std widened by the
    # half-difference of a point reported umbilic, every seed is accurate (seed 9 at 1.8).
    case = next(c for c in studies.stability_cases(False) if c["name"] == "near-umbilic ellipsoid, a/b - 1 = 0")
    result = studies.stability_case({**case, "seeds": 10})
    assert result["counts"] == {"accurate": 10}, result["why"]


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


def test_meshes_folder_given_but_missing_is_a_clear_error(tmp_path: Path):
    with pytest.raises(ValueError, match="meshes folder not found"):
        studies.run_studies(["stability"], quick=True, meshes=tmp_path / "nope", out=tmp_path / "r", progress=False)
    assert studies.meshes_dir(tmp_path) == tmp_path.resolve()
    assert studies.available_scans(tmp_path) == []  # an empty folder: built-in meshes only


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


# ----------------------------------------------------------------------------- trade-off verdicts

TIMINGS = Path(__file__).resolve().parent / "data" / "tradeoff_timings.json"


def test_clearly_faster_needs_a_gain_beyond_the_spread():
    tr = studies.tradeoff
    base = [30.0, 31.0, 29.0, 30.5, 30.0]
    assert tr.clearly_faster([15.0, 16.0, 14.0, 15.5, 15.0], base)  # half the time in every repetition
    assert not tr.clearly_faster(base, [15.0, 16.0, 14.0, 15.5, 15.0])
    assert not tr.clearly_faster([21.0, 21.7, 20.3, 21.4, 21.0], base)  # 30 % faster: below MIN_GAIN (50 %)
    # 60 % faster in three repetitions of five, slower in two: the ratios' 75th percentile is above 1
    assert not tr.clearly_faster([12.0, 12.4, 11.6, 33.0, 33.0], base)
    with pytest.raises(ValueError, match="one of each per repetition, got 4 and 5"):
        tr.clearly_faster([1.0, 2.0, 3.0, 4.0], base)
    with pytest.raises(ValueError, match="positive numbers"):
        tr.clearly_faster([1.0, 2.0, float("nan"), 4.0, 5.0], base)


def test_factor_verdicts_within_a_factor():
    tr = studies.tradeoff
    t = np.array([30.0, 31.0, 29.0, 30.5, 30.0])
    groups = {"optimiser": [
        {"label": "baseline", "times": list(t), "curv_err": 0.02, "patch_err": 0.030},
        {"label": "optimiser = slow", "times": list(7 * t), "curv_err": 0.02, "patch_err": 0.060},
        {"label": "optimiser = sharp", "times": list(3 * t), "curv_err": 0.02, "patch_err": 0.020},
    ], "points": [
        {"label": "baseline", "times": list(t), "curv_err": 0.02, "patch_err": 0.030},
        {"label": "points = 11", "times": list(0.45 * t), "curv_err": 0.0201, "patch_err": 0.0301},
    ]}
    v = tr.factor_verdicts(groups)
    slow, sharp = v["optimiser"]["optimiser = slow"], v["optimiser"]["optimiser = sharp"]
    assert slow["never_worth_it"] and slow["beaten_by"] == ["baseline", "optimiser = sharp"]
    assert slow["time_ratio"] == pytest.approx(7.0) and slow["slower"] and not slow["faster"]
    assert not sharp["never_worth_it"] and sharp["front_patch"] and not sharp["front_curv"]  # dearer, same curvature
    assert v["optimiser"]["baseline"]["front_curv"] and not v["optimiser"]["baseline"]["never_worth_it"]
    # within 2 % of the baseline's errors at half the time: the baseline's 41 points are never worth it
    assert v["points"]["baseline"]["beaten_by"] == ["points = 11"]
    row = tr.row_verdicts(v, "baseline")
    assert row["never_worth_it"] and row["beaten_by"] == "points = 11" and not row["front_curv"]
    assert tr.row_verdicts(v, "noise = 0.1")["never_worth_it"] is None  # a world condition: no verdict
    with pytest.raises(ValueError, match="no baseline"):
        tr.factor_verdicts({"points": groups["points"][1:]})


def _load_like(times: np.ndarray, order: np.ndarray, rng: np.random.Generator, phase: float) -> np.ndarray:
    """``times`` (any shape) seen under load: each sample times 1 + 30 % of a slow wave over the
    run (``order``: when each sample ran, 0 to 1; two cycles a run) and a per-sample
    log-normal factor of 10 %."""
    drift = 1.0 + 0.3 * np.sin(2 * np.pi * (2 * order + phase))
    return times * drift * np.exp(0.1 * rng.standard_normal(times.shape))


def _old_never_worth_it(times: dict[str, float], errors: dict[str, tuple[float, float]]) -> set[str]:
    """The rule the study had: another setting of any factor 20 % faster, errors within 2 %."""
    return {a for a in times if any(times[b] <= 0.8 * times[a] and all(eb <= 1.02 * ea for eb, ea in zip(errors[b], errors[a]))
                                    for b in times if b != a)}


def test_verdicts_agree_between_runs_under_load_and_the_old_rule_did_not():
    tr = studies.tradeoff
    recorded = json.loads(TIMINGS.read_text())["factors"]  # a full run's paired totals (ms), see the file
    n_rep = len(next(iter(recorded.values()))[0]["times"])
    n_blocks = len(recorded)
    verdicts, old = [], []
    for seed, phase in ((1, 0.0), (2, 0.5)):  # two runs on the same machine, the load in opposite phases
        rng = np.random.default_rng(seed)
        groups = {}
        for b, (factor, members) in enumerate(recorded.items()):
            times = np.array([m["times"] for m in members])
            # interleaved: repetition r, block b runs at (r + b / blocks) / repetitions of the run
            when = (np.arange(n_rep)[None, :] + b / n_blocks) / n_rep * np.ones_like(times)
            noisy = _load_like(times, when, rng, phase)
            groups[factor] = [{**m, "times": list(t)} for m, t in zip(members, noisy)]
        verdicts.append({f: {k: (v["never_worth_it"], v["front_curv"], v["front_patch"]) for k, v in m.items()}
                         for f, m in tr.factor_verdicts(groups).items()})
        # the old study: factor by factor (block b runs at b / blocks of the run), best of two, compared
        # across factors
        labels: dict[str, tuple[int, dict]] = {}
        for b, members in enumerate(recorded.values()):
            for m in members:
                labels.setdefault(m["label"], (b, m))  # the baseline ran once, in the first block
        best = {lab: float(np.min(_load_like(np.array(m["times"][:2]), np.full(2, b / n_blocks), rng, phase)))
                for lab, (b, m) in labels.items()}
        old.append(_old_never_worth_it(best, {lab: (m["curv_err"], m["patch_err"]) for lab, (_, m) in labels.items()}))
    assert verdicts[0] == verdicts[1]
    assert sum(v[0] for m in verdicts[0].values() for v in m.values()) >= 1  # the verdicts say something
    assert old[0] != old[1]  # the old rule flips on the same recorded timings


def test_reports_go_under_the_folder_the_command_runs_in(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    d = studies.run_dir(studies.common.reports_dir(), "tradeoff", studies.Config(quick=True))
    assert d.parent == tmp_path / "reports"
    assert d.name.endswith("-tradeoff")


def test_a_task_without_a_rerun_record_is_an_error(tmp_path: Path):
    from toolkit.execution.tasks import Task
    from toolkit.studies.run import write_rerun_files

    scene = studies.scene_for(studies.BOTTLE, None)
    kinds = write_rerun_files([Task("a", "m:f", {"scene": scene}), Task("b", "m:f", {"plan": {}})], tmp_path)
    assert kinds["scene"] == ["a"] and kinds["infeasible"] == ["b"] and [f.name for f in tmp_path.iterdir()] == ["a.toml"]
    with pytest.raises(ValueError, match=r"task c \(m:g\) has no re-runnable record"):
        write_rerun_files([Task("c", "m:g", {"x": 1})], tmp_path)
