"""The estimator comparison's report logic on synthetic results: distinct scenes only, the
half lengths from the shapes, and a conclusion that names the winner the numbers give."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.report import Report
from toolkit.studies import BUILTIN_SHAPES, Config, Shape, scene_for
from toolkit.studies.common import slug
from toolkit.studies.compare import build_compare, conclusion, distinct_runs, estimate_inputs, half_length_text

ELLIPSOID, TORUS_IN, BOTTLE = BUILTIN_SHAPES[0], BUILTIN_SHAPES[2], BUILTIN_SHAPES[-1]


def _result(shape: Shape, noise: float, seed: int, three: float, jet4: float, verify: int = 0) -> dict:
    """A finished scene with the given relative errors of the three-curve estimate and the jet."""
    def err(rel: float) -> dict:
        return {"rel": rel, "normal_deg": 10 * rel, "dk1": rel, "dk2": 0.0, "d1_deg": None}

    return {
        "status": "ok", "label": shape.name, "noise_mm": noise,
        "scene": scene_for(shape, None, noise_mm=noise, seed=seed, verify_curves=verify),
        "truth": {"exact": {"k1": -0.01, "k2": -0.02}, "libigl": None},
        "errors": {"vs_exact": err(three), "libigl_vs_exact": err(0.009)},
        "jets": {"jet2": {"vs_exact": err(0.035)}, "jet4": {"vs_exact": err(jet4)}},
    }


def _build(tmp_path: Path, results: dict) -> tuple[dict, Report]:
    report = Report("t", tmp_path / "r")
    return build_compare(report, results, Config()), report


def _texts(report: Report) -> list[str]:
    return [v for kind, v in report.blocks if kind == "p"]


def test_a_table32_repeat_of_a_comparison_scene_counts_once(tmp_path: Path):
    results = {f"cmp-{slug(s.name)}-n0.02-s{seed}": _result(s, 0.02, seed, 0.02, 0.01)
               for s in (ELLIPSOID, BOTTLE) for seed in (1, 2)}
    # Table 3.2's scene: same mesh, reference, planes, spacing, noise and seed as cmp-...-s1,
    # plus verification curves (which do not enter the estimate)
    results["t32-ellipsoid"] = _result(ELLIPSOID, 0.02, 1, 0.02, 0.01, verify=3)
    assert estimate_inputs(results["t32-ellipsoid"]["scene"]) == estimate_inputs(results["cmp-ellipsoid-n0.02-s1"]["scene"])
    assert estimate_inputs(results["cmp-ellipsoid-n0.02-s2"]["scene"]) != estimate_inputs(results["cmp-ellipsoid-n0.02-s1"]["scene"])
    kept, dropped = distinct_runs(list(results.values()))
    assert dropped == 1 and len(kept) == 4 and results["t32-ellipsoid"] not in kept

    summary, report = _build(tmp_path, results)
    assert summary["scenes"] == {"0.02": 4} and summary["duplicates_dropped"] == 1
    assert {r["n"] for r in report.tables["compare"]["rows"]} == {4}
    assert "4 distinct scenes (4 at noise 0.02 mm): 1 scene(s)" in _texts(report)[0]
    # a Table 3.2 scene at another noise level is a scene of its own
    results["t32-bottle-neck"] = _result(BOTTLE, 0.03, 1, 0.02, 0.01, verify=3)
    summary, _ = _build(tmp_path / "b", results)
    assert summary["scenes"] == {"0.02": 4, "0.03": 1} and summary["duplicates_dropped"] == 1


def test_half_length_text_follows_the_shapes(tmp_path: Path):
    shapes = [Shape("a", "builtin:ellipsoid", half_length_mm=8.0), Shape("b", "builtin:pebble", half_length_mm=8.0),
              Shape("c", "builtin:saddle", half_length_mm=5.5)]
    assert half_length_text(shapes) == "+-8 mm (+-5.5 mm on the c)"
    assert half_length_text(shapes[:2]) == "+-8 mm"
    with pytest.raises(ValueError, match="at least one shape"):
        half_length_text([])
    # the built-in shapes: the text carries their own half lengths (the bottle's and the inner torus's differ)
    text = half_length_text(BUILTIN_SHAPES)
    assert f"+-{BOTTLE.half_length_mm:g} mm on the bottle neck" in text
    assert f"+-{TORUS_IN.half_length_mm:g} mm on the torus (inner)" in text
    assert text.startswith(f"+-{ELLIPSOID.half_length_mm:g} mm (")
    # the section says what the scenes used, for the shapes that are in the results
    results = {f"cmp-{slug(s.name)}-n0-s1": _result(s, 0.0, 1, 0.003, 0.004) for s in (ELLIPSOID, BOTTLE)}
    _, report = _build(tmp_path, results)
    assert f"over +-{ELLIPSOID.half_length_mm:g} mm (+-{BOTTLE.half_length_mm:g} mm on the bottle neck)" in _texts(report)[0]


@pytest.mark.parametrize("three, jet4, winner", [
    (0.030, 0.010, "the degree-4 jet over all points beats the three-curve estimator by a factor 3.00"),
    (0.010, 0.025, "the three-curve estimator beats the degree-4 jet over all points by a factor 2.50"),
])
def test_the_conclusion_names_the_winner_of_the_numbers(tmp_path: Path, three: float, jet4: float, winner: str):
    shapes = BUILTIN_SHAPES[:4]
    scale = np.linspace(0.8, 1.2, len(shapes))
    results = {f"cmp-{slug(s.name)}-n0.05-s1": _result(s, 0.05, 1, three * f, jet4 * f) for s, f in zip(shapes, scale)}
    summary, report = _build(tmp_path, results)
    (finding,) = summary["findings"]
    lo, hi = sorted((three, jet4))
    assert finding.startswith(f"At noise 0.05 mm (4 scenes) {winner} in the median: median relative error {lo:.4f}")
    assert f"against {hi:.4f}" in finding and finding.endswith("it is closer to the truth in 4 of 4 scenes.")
    assert f"**Conclusion.** {finding}" in _texts(report)


def test_conclusion_level_and_mixed_cases():
    level = conclusion(0.0, np.array([0.0100, 0.0200]), np.array([0.0105, 0.0195]))
    assert "are level: median relative error" in level and "beats" not in level
    # the jet's median is 1.5 times lower, but the three-curve estimate is closer in 3 of 5 scenes
    mixed = conclusion(0.05, np.array([0.030, 0.030, 0.015, 0.006, 0.006]), np.array([0.010, 0.010, 0.016, 0.007, 0.007]))
    assert mixed.startswith("At noise 0.05 mm (5 scenes) neither wins clearly: the degree-4 jet over all points has "
                            "the lower median, by a factor 1.50")
    assert mixed.endswith("but the three-curve estimator is closer to the truth in 3 of 5 scenes.")
    with pytest.raises(ValueError, match=r"paired errors of shape \(n,\), got \(2,\) and \(3,\)"):
        conclusion(0.0, np.zeros(2), np.zeros(3))
