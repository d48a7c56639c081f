"""Report files: they exist, parse, carry every number shown, and the HTML is self-contained."""

from __future__ import annotations

import base64
import csv
import json
import re
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

from toolkit.report import Col, Report, fig_stability_scale, fig_tradeoff

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def check_self_contained(html: str) -> int:
    """Assert every image in ``html`` is an embedded PNG and nothing external is referenced;
    return the number of images."""
    srcs = re.findall(r'<img[^>]*\ssrc="([^"]*)"', html)
    for src in srcs:
        assert src.startswith("data:image/png;base64,"), src[:60]
        assert base64.b64decode(src.split(",", 1)[1]).startswith(PNG_MAGIC)
    assert not re.search(r'(src|href)="(?!data:)', html), "external reference in the HTML"
    assert "<link" not in html and "<script" not in html
    return len(srcs)


@pytest.fixture()
def small_report(tmp_path: Path) -> Path:
    rep = Report("test report", tmp_path / "rep")
    rep.section("A section", "Some **bold** text & an ampersand.")
    rows = [{"name": "plain", "err": 0.123456, "ok": True, "thesis": 13.0042},
            {"name": "regularised", "err": None, "ok": False, "thesis": 0.0826}]
    rep.table("t1", rows, [Col("name", "patch"), Col("err", "error mm", ".4f"), Col("ok", "ok"),
                           Col("thesis", "thesis error", ".4f", ref=True)], caption="caption | with a pipe")
    rep.data("raw", [{"a": 1, "b": [1, 2]}, {"a": 2, "c": "x"}])
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    rep.figure("line", fig, "a line")
    rep.failures("failed", [{"key": "scene-1", "type": "ValueError", "message": "curve 2 too short"}])
    rep.write(extra={"summary": {"x": 1.5}})
    return tmp_path / "rep"


def test_report_files_exist_and_parse(small_report: Path):
    for name in ("index.html", "report.md", "numbers.json", "tables/t1.csv", "tables/raw.csv", "figures/line.png"):
        assert (small_report / name).is_file(), name
    numbers = json.loads((small_report / "numbers.json").read_text())
    assert numbers["summary"] == {"x": 1.5}
    assert numbers["tables"]["t1"]["rows"][0]["err"] == pytest.approx(0.123456)
    assert numbers["tables"]["t1"]["columns"]["thesis"]["reference"] is True
    assert numbers["data"]["raw"][1]["c"] == "x"
    with (small_report / "tables" / "t1.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["name"] for r in rows] == ["plain", "regularised"]
    assert float(rows[0]["err"]) == pytest.approx(0.123456) and rows[1]["err"] == ""
    with (small_report / "tables" / "raw.csv").open() as fh:
        raw = list(csv.DictReader(fh))
    assert raw[0]["b"] == "[1, 2]" and raw[1]["c"] == "x"
    assert (small_report / "figures" / "line.png").read_bytes().startswith(PNG_MAGIC)


def test_html_is_self_contained_and_shows_the_numbers(small_report: Path):
    html = (small_report / "index.html").read_text()
    assert check_self_contained(html) == 1
    assert "0.1235" in html and "13.0042" in html and "<b>bold</b>" in html and "&amp; an ampersand" in html
    assert 'class="ref"' in html  # the thesis column is marked as reference
    assert "curve 2 too short" in html


def test_markdown_has_the_table_and_links_the_figure(small_report: Path):
    md = (small_report / "report.md").read_text()
    assert "| patch | error mm | ok | thesis error |" in md
    assert "| plain | 0.1235 | yes | 13.0042 |" in md
    assert "| regularised | - | no | 0.0826 |" in md
    assert "![line](figures/line.png)" in md


def test_names_must_be_unique(tmp_path: Path):
    rep = Report("r", tmp_path)
    rep.table("x", [], [Col("a", "a")])
    with pytest.raises(ValueError, match="used twice"):
        rep.data("x", [])


def test_column_rendering():
    assert Col("v", "v", ".2f").render(1.234) == "1.23"
    assert Col("v", "v", ".2f").render(float("nan")) == "-"
    assert Col("v", "v").render(None) == "-"
    assert Col("v", "v").render(True) == "yes"


def _trade_row(factor: str, value: str, ms: float, curv: float, patch: float, world: bool = False, **kw) -> dict:
    label = "baseline" if factor == "baseline" else f"{factor} = {value}"
    return {"factor": factor, "value": value, "label": label, "world": world, "pipeline_ms": ms,
            "pipeline_q25": 0.95 * ms, "pipeline_q75": 1.05 * ms, "curv_err": curv, "patch_err": patch,
            "converged": "yes", **kw}


def _boxes_overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def test_figures_draw_from_result_rows():
    # a crowded factor: five values within 2 ms and 0.1 % error of each other, one far off and unconverged
    rows = [_trade_row("baseline", "baseline", 22.0, 0.0437, 0.033)]
    rows += [_trade_row("points", f"{n}", 21.5 + 0.2 * i, 0.0437 + 1e-4 * i, 0.033) for i, n in enumerate((11, 19, 41, 81))]
    rows += [_trade_row("optimiser", "thesis", 180.0, 0.0437, 0.064, converged="not converged (stopped at 200 iterations)")]
    rows += [_trade_row("noise", "0.1", 23.0, 0.086, 0.05, world=True)]
    front = {"front_curv": True, "front_patch": True, "never_worth_it": False, "beaten_by": []}
    verdicts = {"points": {r["label"]: front for r in rows[:5]},
                "optimiser": {"baseline": front, "optimiser = thesis": {**front, "front_curv": False, "never_worth_it": True}}}
    values = {"points": "41", "optimiser": "fast", "noise": "0.02"}
    fig = fig_tradeoff(rows, verdicts, "curv_err", "relative curvature error", values)
    panels = [ax for ax in fig.axes if ax.get_visible() and ax.axison]
    assert [ax.get_title() for ax in panels] == ["points", "optimiser", "world condition: noise"]
    assert panels[1].get_xscale() == "log" and panels[0].get_xscale() == "linear"
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in panels:
        texts = [t for t in ax.texts if t.get_text()]
        boxes = [t.get_window_extent(renderer) for t in texts]
        frame = ax.get_window_extent(renderer)
        assert all(frame.x0 - 1 <= b.x0 and b.x1 <= frame.x1 + 1 and b.y1 <= frame.y1 + 1 for b in boxes), ax.get_title()
        assert not [(a, b) for i, a in enumerate(boxes) for b in boxes[i + 1:] if _boxes_overlap(a, b)], ax.get_title()
    labels = [t.get_text() for t in panels[0].texts]
    assert sorted(labels) == sorted(["41 (baseline)", "11", "19", "41", "81"])  # every setting labelled
    assert "thesis (not converged)" in [t.get_text() for t in panels[1].texts]
    plt.close(fig)
    fig = fig_stability_scale([{"case": "torus outer", "radius": r, "k1": -1 / r * 1.01, "k2": -1 / (3 * r),
                                "k1_true": -1 / r, "k2_true": -1 / (3 * r) * 1.2} for r in (0.1, 1.0, 10.0)], 0.05)
    k1_line, k2_line, limit = fig.axes[0].get_lines()
    np.testing.assert_allclose(k1_line.get_ydata(), 0.01, rtol=1e-9)  # each curvature against its own value
    np.testing.assert_allclose(k2_line.get_ydata(), 1 / 6, rtol=1e-9)
    np.testing.assert_allclose(limit.get_ydata(), 0.05)
    plt.close(fig)
