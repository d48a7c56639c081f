"""Table 3.3: the objects chosen, a row per noise level and the noise's own share, E|N|."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from toolkit.report import Report
from toolkit.execution.tasks import jsonable
from toolkit.studies import SCAN_SHAPES, Config
from toolkit.studies.common import scene_task
from toolkit.studies.tables import (
    T33_NOISE, T33_OBJECTS, T33_SENSOR, _t33_shapes, build_table33, mean_abs_noise, table33_tasks,
)


def test_mean_abs_noise_is_sigma_sqrt_2_over_pi():
    assert mean_abs_noise(0.1) == pytest.approx(0.1 * math.sqrt(2 / math.pi), rel=1e-15)
    assert mean_abs_noise(0.1) == pytest.approx(0.0798, abs=5e-5) and mean_abs_noise(0.0) == 0.0
    n = np.random.default_rng(3).normal(0.0, 0.05, 200_000)
    # the sample mean of |N| lies within 4 standard errors (sigma sqrt(1 - 2/pi) / sqrt(n))
    assert abs(np.abs(n).mean() - mean_abs_noise(0.05)) < 4 * 0.05 * math.sqrt(1 - 2 / math.pi) / math.sqrt(len(n))
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="noise sigma must be a number >= 0"):
            mean_abs_noise(bad)


def test_objects_are_the_thesis_counterparts_or_stated_stand_ins(tmp_path: Path):
    # no scans at all: the built-in stand-ins, each saying so
    shapes = _t33_shapes(Config(meshes=str(tmp_path)))
    assert [s.name for s, _ in shapes] == [stand_in for _, stand_in, _ in T33_OBJECTS]
    assert all("scan not found" in why and s.thesis_name is None for s, why in shapes)
    # only the pear's file: the pear scan for the thesis's Pear, stand-ins for the others
    pear = next(s for s in SCAN_SHAPES if s.name == "pear")
    (tmp_path / pear.mesh).write_bytes(b"")
    (first, why), *rest = _t33_shapes(Config(meshes=str(tmp_path)))
    assert first is pear and first.thesis_name == "Pear" and why == "the thesis's Pear"
    assert [s.name for s, _ in rest] == ["pebble", "saddle"]
    assert "bunny" in rest[1][1] and "figurines" in rest[1][1]


def test_one_scene_per_object_and_noise_level_the_rest_equal(tmp_path: Path):
    tasks = table33_tasks(Config(meshes=str(tmp_path)))
    assert len(tasks) == len(T33_OBJECTS) * len(T33_NOISE) and T33_NOISE == (0.0, 0.05, 0.1)
    for task in tasks:
        sensor = task.params["scene"]["sensor"]
        noise = float(task.key.rsplit("-n", 1)[1])
        assert sensor == {**T33_SENSOR, "noise_mm": noise, "seed": 7}


@pytest.fixture(scope="module")
def builtin_table(tmp_path_factory) -> tuple[dict, Report]:
    """Table 3.3 on the built-in stand-ins (9 small scenes)."""
    folder = tmp_path_factory.mktemp("no-scans")
    cfg = Config(meshes=str(folder))
    results = {t.key: jsonable(scene_task(**t.params)) for t in table33_tasks(cfg)}
    report = Report("t", folder / "r")
    return build_table33(report, results, cfg), report


def test_noise_rows_and_the_noise_share(builtin_table):
    summary, report = builtin_table
    rows = report.tables["table33"]["rows"]
    assert len(rows) == 9 and summary["rows"] == 9 and summary["fallback"] == ["pear", "stone flake", "bunny"]
    headers = [c.header for c in report.tables["table33"]["columns"]]
    assert "mean abs. noise (mm)" in headers and "averaged error (mm)" in headers
    for name in summary["objects"]:
        by = {r["noise"]: r for r in rows if r["model"] == name}
        assert sorted(by) == list(T33_NOISE)
        for noise, r in by.items():
            assert r["e_abs_noise"] == pytest.approx(noise * math.sqrt(2 / math.pi), rel=1e-12)
            assert r["thesis_err"] is None and r["thesis_model"] == ""  # stand-ins have no thesis counterpart
            # the noise alone gives E|N| along the normal: the averaged error is not below it
            # (less 4 standard errors of the mean over the data points)
            assert r["err_data"] > r["e_abs_noise"] - 4 * noise * math.sqrt(1 - 2 / math.pi) / math.sqrt(r["n_data"]), r
        assert by[0.0]["err_data"] < by[0.05]["err_data"] < by[0.1]["err_data"], name
        # noise-free: the probe effects only, a fraction of the noise's share at 0.1 mm
        assert 0 < by[0.0]["err_data"] < 0.5 * by[0.1]["e_abs_noise"], name


def test_findings_state_the_numbers(builtin_table):
    summary, report = builtin_table
    rows = report.tables["table33"]["rows"]
    top = [r for r in rows if r["noise"] == 0.1]
    clean = [r for r in rows if r["noise"] == 0.0]
    first, second, fallback = summary["findings"]
    assert f"averaged error over the 3 objects is {np.mean([r['err_data'] for r in top]):.3f} mm" in first
    assert "E|N| = 0.080 mm" in first and "mostly reflects the simulated noise" in first
    assert f"it is {np.mean([r['err_data'] for r in clean]):.3f} mm over 3 objects" in second
    assert "built-in stand-ins" in fallback
    assert summary["cpu_s"] > 0 and f"took {summary['cpu_s']:.1f} CPU seconds" in " ".join(
        v for kind, v in report.blocks if kind == "p")
