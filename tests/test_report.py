"""Report files: they exist, parse, carry every number shown, and the HTML is self-contained."""

from __future__ import annotations

import base64
import csv
import io
import json
import re
from pathlib import Path
from typing import Sequence

import matplotlib.pyplot as plt
import numpy as np
import pytest

from PIL import Image

from toolkit.report import UNIT_SUFFIXES, Col, Report, fig_stability_scale, fig_tradeoff, small_png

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
    rows = [{"name": "plain", "err": 0.123456, "ok": True, "thesis": 13.0042, "why": "max |dk| 0.01 1/mm", "k": -0.0},
            {"name": "regularised", "err": None, "ok": False, "thesis": 0.0826, "why": "a|b\nc", "k": -1e-9}]
    rep.table("t1", rows, [Col("name", "patch"), Col("err", "error (mm)", ".4f"), Col("ok", "ok"),
                           Col("thesis", "thesis error (mm)", ".4f", ref=True), Col("why", "why | how"),
                           Col("k", "true k (1/mm)", ".3f")], caption="caption | with a pipe")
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
    assert numbers["tables"]["t1"]["rows"][0]["err_mm"] == pytest.approx(0.123456)
    assert numbers["tables"]["t1"]["columns"]["thesis_mm"] == {"header": "thesis error (mm)", "unit": "mm", "reference": True}
    assert numbers["tables"]["t1"]["columns"]["name"]["unit"] is None
    assert numbers["data"]["raw"][1]["c"] == "x"
    with (small_report / "tables" / "t1.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["name"] for r in rows] == ["plain", "regularised"]
    assert list(rows[0]) == ["name", "err_mm", "ok", "thesis_mm", "why", "k_per_mm"]
    assert float(rows[0]["err_mm"]) == pytest.approx(0.123456) and rows[1]["err_mm"] == ""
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
    assert ">0.000</td>" in html and ">-0" not in html  # a zero curvature is "0", not "-0"


def test_markdown_has_the_table_and_links_the_figure(small_report: Path):
    md = (small_report / "report.md").read_text()
    assert "| patch | error (mm) | ok | thesis error (mm) | why \\| how | true k (1/mm) |" in md
    assert "| plain | 0.1235 | yes | 13.0042 | max \\|dk\\| 0.01 1/mm | 0.000 |" in md
    assert "| regularised | - | no | 0.0826 | a\\|b c | 0.000 |" in md
    for line in md.splitlines():
        if line.startswith("| patch") or line.startswith("| plain") or line.startswith("| regularised"):
            assert len(re.findall(r"(?<!\\)\|", line)) == 7, line  # 6 cells: no pipe splits a cell
    assert "-0" not in md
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


@pytest.mark.parametrize("value, fmt, text", [
    (-0.0, ".4f", "0.0000"), (-1e-7, ".4f", "0.0000"), (-0.0, "g", "0"), (-0.0, "", "0.0"), (np.float64(-0.0), ".3g", "0"),
    (-0.4, ".0f", "0"), (-0.0, ".2e", "0.00e+00"),
    (-1e-9, ".2e", "-1.00e-09"), (-0.001, ".3f", "-0.001"), (-10, "", "-10"), (-2.0, ".0f", "-2"), (0.0, ".2f", "0.00"),
])
def test_a_number_formatted_as_zero_has_no_minus_sign(value, fmt, text):
    assert Col("k", "k (1/mm)", fmt).render(value) == text


@pytest.mark.parametrize("key, header, unit, csv_key", [
    ("k1", "k1 (1/mm)", "1/mm", "k1_per_mm"),
    ("err_verify", "err. verify (mm)", "mm", "err_verify_mm"),
    ("normal_err", "normal err. (deg)", "deg", "normal_err_deg"),
    ("time", "time (s)", "s", "time_s"),
    ("robot_s", "robot time (s)", "s", "robot_s"),  # already ends with its suffix: not doubled
    ("err_mm", "err (mm)", "mm", "err_mm"),
    ("total", "total, median (quartiles) (ms)", "ms", "total_ms"),
    ("stiffness", "stiffness (N/mm)", "N/mm", "stiffness_n_per_mm"),
    ("speed_mm_s", "speed (mm/s)", "mm/s", "speed_mm_s"),
    ("gauss", "K (1/mm^2)", "1/mm^2", "gauss_per_mm2"),
    ("tagc", "TAGC", None, "tagc"),
    ("patch_q", "patch q75 (rel.)", None, "patch_q"),  # a parenthesis that is not a unit
    ("err", "error mm", None, "err"),  # a unit not in parentheses at the end is not one
])
def test_csv_key_carries_the_header_unit(key, header, unit, csv_key):
    col = Col(key, header)
    assert col.unit == unit and col.csv_key == csv_key
    assert unit is None or csv_key.endswith("_" + UNIT_SUFFIXES[unit])


def test_a_row_key_clashing_with_a_unit_key_is_an_error(tmp_path: Path):
    rep = Report("r", tmp_path)
    rep.table("t", [{"k1": -0.1, "k1_per_mm": 3}], [Col("k1", "k1 (1/mm)")])
    with pytest.raises(ValueError, match=r"table 't'.*k1_per_mm"):
        rep.write()


#: Numeric columns that honestly have no unit: counts, ratios, relative errors, scores and
#: targets (fractions), TAGC, condition numbers, seeds, lambda and the patch degree.
UNITLESS = {
    "scenes", "seeds", "seed", "repetitions", "count", "rank", "time_ratio", "curv_err", "curv_median", "curv_q",
    "k1_q", "k2_q", "patch_q", "score", "target", "best_reachable", "tagc", "condition", "cond", "lambda", "degree", "n",
}
#: ... and keys of those kinds by their form: ``n_*`` counts, ``*tagc*``, ``*rel`` relative
#: errors, ``best_*`` (a best lambda), ``ratio_*``.
UNITLESS_FORM = re.compile(r"^(n_.*|.*tagc.*|.*_rel|rel|best_.*|ratio_.*)$")
#: Units a header may state for a pure number.
NO_UNIT = ("count", "dimensionless")


def unit_violations(numbers: dict, tables: Sequence[str] | None = None) -> list[str]:
    """Numeric columns (some row holds a non-bool number) whose header has no unit and whose
    key is not unitless (:data:`UNITLESS`, :data:`UNITLESS_FORM`, a header ending in one of
    :data:`NO_UNIT`), as ``"table.key: header"``, over ``tables`` (default all)."""
    out = []
    for name, t in numbers["tables"].items():
        if tables is not None and name not in tables:
            continue
        for key, meta in t["columns"].items():
            numeric = any(isinstance(r.get(key), (int, float)) and not isinstance(r.get(key), bool) for r in t["rows"])
            unitless = key in UNITLESS or UNITLESS_FORM.match(key) or meta["header"].endswith(tuple(f"({u})" for u in NO_UNIT))
            if numeric and meta["unit"] is None and not unitless:
                out.append(f"{name}.{key}: {meta['header']!r}")
    return out


def test_unit_check_catches_a_length_without_unit(tmp_path: Path):
    rep = Report("r", tmp_path)
    rows = [{"k1": -0.02, "err": 0.1, "scenes": 3, "tagc": 0.15, "name": "a", "ok": True}]
    rep.table("good", rows, [Col("k1", "k1 (1/mm)"), Col("err", "err. verify (mm)"), Col("scenes", "scenes"),
                             Col("tagc", "TAGC"), Col("name", "name"), Col("ok", "ok")])
    rep.table("bad", rows, [Col("k1", "k1"), Col("err", "error mm"), Col("scenes", "scenes")])
    rep.write()
    numbers = json.loads((tmp_path / "numbers.json").read_text())
    assert unit_violations(numbers, ["good"]) == []
    assert unit_violations(numbers) == ["bad.k1: 'k1'", "bad.err: 'error mm'"]


def test_summary_and_contents_come_first_and_every_anchor_resolves(tmp_path: Path):
    rep = Report("touchpatch test", tmp_path)
    rep.text("Configuration paragraph.")
    rep.section("Table 3.1", "text")
    rep.failures("Scenes that failed", [])
    rep.section("Stability at the extremes")
    rep.failures("Scenes that failed", [])  # the same title twice gets two anchors
    rep.section("Table 3.1")
    rep.summary("Ran Table 3.1 and Stability: 3 tasks, quick settings, with touchpatch 0.1.0, commit abc.",
                [("Table 3.1", ["Regularisation cuts the verification error from 0.32 to 0.083 mm."]),
                 ("Stability", ["24 cases: 14 accurate, 0 **silently wrong**."]), ("Estimator comparison", [])],
                [("code", "touchpatch 0.1.0, commit abc"), ("command", "touchpatch reproduce --quick")])
    rep.write()
    html = (tmp_path / "index.html").read_text()
    ids = re.findall(r"\sid='([^']+)'", html)
    assert len(ids) == len(set(ids))
    heads = re.findall(r"<h[23] id='([^']+)'>", html)
    assert heads == ["findings", "table-3-1", "scenes-that-failed", "stability-at-the-extremes", "scenes-that-failed-2",
                     "table-3-1-2"]
    links = re.findall(r"href='#([^']+)'", html)
    assert links == heads[1:] and set(links) <= set(ids)  # the contents list every section, each link resolves
    order = [html.index(x) for x in ("<h1>touchpatch test</h1>", "Ran Table 3.1 and Stability", "0.32 to 0.083 mm",
                                     "<b>silently wrong</b>", "touchpatch reproduce --quick", "<nav id='contents'>",
                                     "Configuration paragraph.", "<h2 id='table-3-1'>")]
    assert order == sorted(order)
    assert "Estimator comparison" not in html  # a study without findings adds no empty heading
    md = (tmp_path / "report.md").read_text()
    order = [md.index(x) for x in ("# touchpatch test", "Ran Table 3.1", "## Findings", "**Table 3.1**",
                                   "- Regularisation cuts", "## Provenance", "- command: touchpatch reproduce --quick",
                                   "Configuration paragraph.", "## Table 3.1")]
    assert order == sorted(order)


def test_figures_are_small_and_the_same_in_the_html_and_the_folder(small_report: Path):
    html = (small_report / "index.html").read_text()
    embedded = base64.b64decode(re.search(r'src="data:image/png;base64,([^"]*)"', html).group(1))
    assert embedded == (small_report / "figures" / "line.png").read_bytes()
    fig, ax = plt.subplots()
    x = np.linspace(0, 1, 200)
    ax.imshow(np.outer(x, x), cmap="viridis")  # a smooth colour ramp: the hardest case for 256 colours
    ax.plot(x * 199, x * 199, "r-")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    full = buf.getvalue()
    small = small_png(full)
    assert len(small) < 0.7 * len(full)
    a = np.asarray(Image.open(io.BytesIO(full)).convert("RGB"), float)
    b = np.asarray(Image.open(io.BytesIO(small)).convert("RGB"), float)
    assert a.shape == b.shape and np.abs(a - b).mean() < 1.0 and np.percentile(np.abs(a - b), 99) <= 8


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


def test_the_summary_shows_the_first_findings_and_the_section_all_of_them(tmp_path: Path):
    rep = Report("r", tmp_path)
    rep.section("Regularisation", "what was run")
    found = [f"finding {i}: lambda 0.{i} gives {i}.5 mm" for i in range(5)]
    rep.findings(found)
    rep.summary("Ran it.", [("Regularisation", found)])
    rep.write()
    md = (tmp_path / "report.md").read_text()
    top, section = md.split("## Regularisation", 1)
    assert [s in top for s in found] == [True, True, True, False, False] and "and 2 more in the study's section" in top
    assert all(f"- {s}" in section for s in found)
    html = (tmp_path / "index.html").read_text()
    assert html.count("finding 4: lambda 0.4 gives 4.5 mm") == 1 and html.count("finding 0:") == 2
