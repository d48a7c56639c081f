"""The estimator comparison's report logic on synthetic results: the default against the other
estimators on the same scenes, the oracle, the Cramér-Rao floor ratio, the half lengths from
the shapes, and a conclusion that names the winner the numbers give."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.report import Report
from toolkit.studies import BUILTIN_SHAPES, Config, Shape, scene_for
from toolkit.studies.common import slug
from toolkit.studies.compare import METHODS, ORACLE, build_compare, conclusion, half_length_text

ELLIPSOID, TORUS_IN, BOTTLE = BUILTIN_SHAPES[0], BUILTIN_SHAPES[2], BUILTIN_SHAPES[-1]


def _err(rel: float) -> dict:
    return {"rel": rel, "normal_deg": 10 * rel, "dk1": rel, "dk2": 0.0, "d1_deg": None}


def _result(shape: Shape, noise: float, seed: int, default: float, jet4: float, per_curve: float = 0.03,
            bound: float | None = 0.01) -> dict:
    """A finished scene with the given relative errors (the truth's max |k| is 1, so dk1 = rel)."""
    return {
        "status": "ok", "label": shape.name, "noise_mm": noise,
        "scene": scene_for(shape, None, noise_mm=noise, seed=seed, verify_curves=0),
        "truth": {"exact": {"k1": -0.5, "k2": -1.0}, "libigl": None},
        "errors": {"vs_exact": _err(default), "libigl_vs_exact": _err(0.009)},
        "alternative": {"estimator": "per-curve", "vs_exact": _err(per_curve), "vs_libigl": None},
        "jets": {"jet2": {"vs_exact": _err(0.035)}, "jet4": {"vs_exact": _err(jet4)}},
        "bound": None if bound is None else {"k1_std": bound, "k2_std": 0.0, "degree": 4},
    }


def _build(tmp_path: Path, results: dict) -> tuple[dict, Report]:
    report = Report("t", tmp_path / "r")
    return build_compare(report, results, Config()), report


def _texts(report: Report) -> list[str]:
    return [v for kind, v in report.blocks if kind == "p"]


def test_rows_oracle_and_ratio_floor(tmp_path: Path):
    # four scenes at 0.02 mm: the default 0.02 everywhere; the jet better in two of them
    results = {f"cmp-{slug(s.name)}-n0.02-s{seed}": _result(s, 0.02, seed, 0.02, 0.01 if seed == 1 else 0.04)
               for s in (ELLIPSOID, BOTTLE) for seed in (1, 2)}
    summary, report = _build(tmp_path, results)
    rows = {r["method"]: r for r in report.tables["compare"]["rows"]}
    assert list(rows) == [label for label, _ in METHODS] + [ORACLE]
    assert summary["scenes"] == {"0.02": 4} and {r["n"] for r in rows.values()} == {4}
    assert rows["joint fit (default)"]["median_rel"] == pytest.approx(0.02)
    assert rows["per-curve (thesis)"]["median_rel"] == pytest.approx(0.03)
    # the oracle takes, per scene, the least of the four data estimators: 0.01, 0.02, 0.01, 0.02
    assert rows[ORACLE]["median_rel"] == pytest.approx(0.015) and rows[ORACLE]["ratio_floor"] is None
    # RMS of (dk1, dk2) = rel over the RMS floor 0.01: 2 for the default, 3 for the per-curve estimate
    assert rows["joint fit (default)"]["ratio_floor"] == pytest.approx(2.0)
    assert rows["per-curve (thesis)"]["ratio_floor"] == pytest.approx(3.0)
    assert rows["libigl on the mesh"]["ratio_floor"] is None
    # without a floor (noise-free scenes), no ratio
    results = {f"cmp-{slug(ELLIPSOID.name)}-n0-s1": _result(ELLIPSOID, 0.0, 1, 0.003, 0.004, bound=None)}
    _, report = _build(tmp_path / "b", results)
    assert all(r["ratio_floor"] is None for r in report.tables["compare"]["rows"])


def test_an_estimator_that_refused_the_data_is_left_out_of_its_row(tmp_path: Path):
    results = {f"cmp-{slug(s.name)}-n0.05-s1": _result(s, 0.05, 1, 0.02, 0.03) for s in (ELLIPSOID, BOTTLE)}
    results["cmp-bottle-neck-n0.05-s1"]["alternative"] = {"estimator": "per-curve", "error": "DegenerateSampling: x"}
    _, report = _build(tmp_path, results)
    rows = {r["method"]: r for r in report.tables["compare"]["rows"]}
    assert rows["per-curve (thesis)"]["n"] == 1 and rows["joint fit (default)"]["n"] == 2
    assert rows[ORACLE]["n"] == 2  # the oracle picks among the estimators that answered


def test_the_conclusion_compares_the_default_with_the_strongest_other(tmp_path: Path):
    # the jet is the strongest other at 0.02 mm: the default beats it by 2 in every scene
    results = {f"cmp-{slug(s.name)}-n0.02-s{seed}": _result(s, 0.02, seed, 0.01, 0.02, per_curve=0.03)
               for s in (ELLIPSOID, BOTTLE) for seed in (1, 2)}
    summary, _ = _build(tmp_path, results)
    assert summary["findings"] == [
        "At noise 0.02 mm (4 scenes) the default joint fit beats the jet degree 4, all points by a factor 2.00 in the "
        "median: median relative error 0.0100 (90th percentile 0.0100) against 0.0200 (0.0200); it is closer to the "
        "truth in 4 of 4 scenes."]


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


@pytest.mark.parametrize("default, jet4, winner", [
    (0.030, 0.010, "the jet degree 4, all points beats the default joint fit by a factor 3.00"),
    (0.010, 0.025, "the default joint fit beats the jet degree 4, all points by a factor 2.50"),
])
def test_the_conclusion_names_the_winner_of_the_numbers(tmp_path: Path, default: float, jet4: float, winner: str):
    shapes = BUILTIN_SHAPES[:4]
    scale = np.linspace(0.8, 1.2, len(shapes))
    results = {f"cmp-{slug(s.name)}-n0.05-s1": _result(s, 0.05, 1, default * f, jet4 * f, per_curve=0.05)
               for s, f in zip(shapes, scale)}
    summary, report = _build(tmp_path, results)
    (finding,) = summary["findings"]
    lo, hi = sorted((default, jet4))
    assert finding.startswith(f"At noise 0.05 mm (4 scenes) {winner} in the median: median relative error {lo:.4f}")
    assert f"against {hi:.4f}" in finding and finding.endswith("it is closer to the truth in 4 of 4 scenes.")
    assert f"**Conclusion.** {finding}" in _texts(report)


def test_conclusion_level_and_mixed_cases():
    level = conclusion(0.0, np.array([0.0100, 0.0200]), np.array([0.0105, 0.0195]), "the jet")
    assert "are level: median relative error" in level and "beats" not in level
    # the jet's median is 1.5 times lower, but the default is closer in 3 of 5 scenes
    mixed = conclusion(0.05, np.array([0.030, 0.030, 0.015, 0.006, 0.006]),
                       np.array([0.010, 0.010, 0.016, 0.007, 0.007]), "the jet")
    assert mixed.startswith("At noise 0.05 mm (5 scenes) neither wins clearly: the jet has the lower median, "
                            "by a factor 1.50")
    assert mixed.endswith("but the default joint fit is closer to the truth in 3 of 5 scenes.")
    with pytest.raises(ValueError, match=r"paired errors of shape \(n,\), got \(2,\) and \(3,\)"):
        conclusion(0.0, np.zeros(2), np.zeros(3), "the jet")
