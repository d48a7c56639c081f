"""The sweep report: aggregates from a few columns of the table (checked against a plain
computation over the rows), figures of bounded size at 50 meshes and 60 settings, ok and
flagged scenes told apart, more than 48 settings, and no import of the sweep module."""

from __future__ import annotations

import ast
import importlib.util
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from toolkit.sweep import report as sweep_report
from toolkit.report import DPI
from toolkit.execution.store import write_table

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks" / "bench_sweep_report.py"


def _bench():
    """benchmarks/bench_sweep_report.py, which makes the synthetic sweeps."""
    spec = importlib.util.spec_from_file_location("bench_sweep_report", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_sweep_report"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


bench = _bench()


def _sweep(tmp_path: Path, meshes: int, points: int, settings: int, fmt: str = "parquet", with_rows: bool = True, **kw):
    """A synthetic sweep's table and outcome (``rows`` set too, for a report that reads them)."""
    rows = bench.synthetic_rows(meshes, points, settings, seed=meshes * 1000 + settings)
    table = write_table(rows, tmp_path / "results", fmt)
    return rows, bench.fake_outcome(table, tmp_path, meshes, points, settings, rows=rows if with_rows else None, **kw)


def _pngs(index: Path) -> dict[str, tuple[int, int]]:
    return {p.stem: Image.open(p).size for p in sorted((index.parent / "figures").glob("*.png"))}


def test_more_than_48_settings(tmp_path):
    """Fault 7: fig_error_vs_geometry had 48 markers, one per setting (KeyError beyond)."""
    _, res = _sweep(tmp_path, 3, 2, 50)
    index = sweep_report.write_sweep_report(res, tmp_path / "report")
    quant = (index.parent / "tables" / "quantiles.csv").read_text().splitlines()
    assert len(quant) == 1 + 3 * 50
    assert {"distributions", "error_map", "error_vs_geometry"} <= set(_pngs(index))


def test_figures_stay_bounded_at_50_meshes(tmp_path):
    """The histograms were 1562 x 6607 px at 50 meshes (one panel per mesh, title over the
    first panels), the scatter plot a strip under a 60-entry legend."""
    _, res = _sweep(tmp_path, 50, 2, 40)
    index = sweep_report.write_sweep_report(res, tmp_path / "report")
    sizes = _pngs(index)
    assert "histograms" not in sizes  # beyond HIST_MAX_MESHES: box plots and the map instead
    # bbox_inches="tight" may add a little around the figure
    limit = ((sweep_report.MAX_WIDTH_IN + 1) * DPI, (sweep_report.MAX_HEIGHT_IN + 1) * DPI)
    for name, (w, h) in sizes.items():
        assert w <= limit[0] and h <= limit[1], (name, w, h)
    w, h = sizes["error_vs_geometry"]
    assert h > 0.35 * w  # the panels keep their shape: no legend that grows with the meshes
    # 2000 rows per mesh and setting: in the CSV (same columns as a short one); shown per mesh and per setting
    status = (index.parent / "tables" / "status.csv").read_text().splitlines()
    assert len(status) == 1 + 50 * 40 and status[0] == ",".join(c.csv_key for c in sweep_report.STATUS_COLUMNS)
    quant = (index.parent / "tables" / "quantiles.csv").read_text().splitlines()
    assert len(quant) == 1 + 50 * 40 and "q50_per_mm" in quant[0]
    md = (index.parent / "report.md").read_text(encoding="utf-8")
    for name, n in (("status_by_mesh", 50), ("status_by_setting", 40), ("quantiles_by_mesh", 50), ("quantiles_by_setting", 40)):
        assert len((index.parent / "tables" / f"{name}.csv").read_text().splitlines()) == 1 + n
    assert len(md.splitlines()) < 500


def test_ok_flagged_and_wrong_are_drawn_apart_in_one_colour_each(tmp_path):
    """Colour was the mesh (repeating after 20 meshes) and marker the setting, so flagged
    scenes could not be told from ok ones. Now: one series per status, each its own colour and
    fill, whatever the number of meshes."""
    _, res = _sweep(tmp_path, 25, 2, 3)
    cols = sweep_report.read_report_columns(res.table)
    fig = sweep_report.fig_error_vs_geometry(cols)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    status = cols.status
    for st, text in zip(("ok", "flagged", "wrong"), legend):
        n = int(((status == sweep_report.STATUSES.index(st)) & (cols.num["err_abs"] > 0)).sum())
        assert text == f"{st} ({n})" and n > 0
    for ax in fig.axes:
        faces = [tuple(np.round(c.get_facecolor()[0], 3)) if len(c.get_facecolor()) else "none" for c in ax.collections]
        edges = [tuple(np.round(c.get_edgecolor()[0], 3)) if len(c.get_edgecolor()) else "none" for c in ax.collections]
        assert len(ax.collections) == 3
        assert len(set(zip(faces, edges))) == 3  # three distinct looks
        assert faces[1] == "none" or faces[1][3] == 0.0  # flagged: open circles
        assert [c.get_offsets().shape[0] for c in ax.collections] == [
            int(((status == sweep_report.STATUSES.index(st)) & (cols.num["err_abs"] > 0)
                 & (cols.num["curvature_mm" if ax is fig.axes[0] else "anisotropy_mm"] > 0)).sum())
            for st in ("ok", "flagged", "wrong")]
    import matplotlib.pyplot as plt

    plt.close(fig)
    # small sweeps keep their histograms: one outline per setting, no colour twice in a panel
    fig = sweep_report.fig_histograms(sweep_report.read_report_columns(_sweep(tmp_path / "s", 4, 5, 10)[1].table))
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == 4
    for ax in panels:
        colours = [tuple(p.get_edgecolor()) for p in ax.patches]
        assert len(colours) == len(set(colours)) == 10
    plt.close(fig)


def _plain_status(rows):
    out = {}
    for r in rows:
        g = out.setdefault((r["mesh"], r["setting"]), {"n": 0, **{s: 0 for s in sweep_report.STATUSES}, "reasons": {}})
        g["n"] += 1
        g[r["status"]] += 1
        if r["status"] != "ok" and r.get("reason"):
            for why in r["reason"].split(";"):
                g["reasons"][why] = g["reasons"].get(why, 0) + 1
    return out


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_aggregates_match_a_plain_computation_over_the_rows(tmp_path, fmt):
    rows, res = _sweep(tmp_path, 3, 7, 4, fmt=fmt)
    cols = sweep_report.read_report_columns(res.table, settings=bench.setting_labels(4))
    plain = _plain_status(rows)
    status = sweep_report.status_rows(cols)
    assert [(r["mesh"], r["setting"]) for r in status] == [(m, s) for m in bench.mesh_labels(3) for s in bench.setting_labels(4)]
    for r in status:
        p = plain[(r["mesh"], r["setting"])]
        assert {k: r[k] for k in ("n", *sweep_report.STATUSES)} == {k: p[k] for k in ("n", *sweep_report.STATUSES)}
        assert r["reasons"] == (", ".join(f"{k} {v}" for k, v in sorted(p["reasons"].items())) or "-")
    for r in sweep_report.quantile_rows(cols):
        g = [x for x in rows if x["mesh"] == r["mesh"] and x["setting"] == r["setting"] and x.get("err_abs") is not None]
        e = np.array([x["err_abs"] for x in g])
        assert r["n"] == len(g)
        for q in sweep_report.QUANTILES:
            assert r[f"q{int(q * 100)}"] == pytest.approx(np.quantile(e, q), rel=1e-12)
        assert r["max"] == pytest.approx(e.max(), rel=1e-12)
        assert r["rel_median"] == pytest.approx(np.median([x["err_rel"] for x in g]), rel=1e-12)
        assert r["beyond_3_sigma"] == pytest.approx(100 * np.mean([x["err_sigmas"] > 3 for x in g]), abs=1e-9)
        assert r["time_ms_median"] == pytest.approx(1e3 * np.median([x["t_total_s"] for x in g]), rel=1e-12)
    by_mesh = {r["mesh"]: r for r in sweep_report.quantile_rows(cols, "mesh")}
    for m, r in by_mesh.items():
        e = np.array([x["err_abs"] for x in rows if x["mesh"] == m and x.get("err_abs") is not None])
        assert r["setting"] == "all" and r["n"] == len(e) and r["q90"] == pytest.approx(np.quantile(e, 0.9), rel=1e-12)
    for r in sweep_report.status_rows(cols, "setting"):
        assert r["mesh"] == "all" and r["failed"] == sum(x["status"] == "failed" for x in rows if x["setting"] == r["setting"])
    index = sweep_report.write_sweep_report(res, tmp_path / "report")
    worst = sorted((x for x in rows if x.get("err_abs") is not None), key=lambda x: -x["err_abs"])[:sweep_report.WORST]
    md = (index.parent / "report.md").read_text(encoding="utf-8")
    listed = re.findall(r"^\| (obj\d+_scan-p\d+-s\d+-[0-9a-f]+) \|", md.split("## Worst cases")[1], re.M)
    assert listed == [x["scene_id"] for x in worst]
    failed = [x for x in rows if x["status"] == "failed"]
    assert failed and all(f"{x['scene_id']} ({x['scene_file']}): SensingError: {x['message']}" in md for x in failed)


class _NoRows:
    """An outcome whose ``rows`` must not be read (lazily read at scale)."""

    def __init__(self, res):
        self._res = res

    def __getattr__(self, name):
        if name == "rows":
            raise AssertionError("the report read outcome.rows")
        return getattr(self._res, name)


def test_report_reads_columns_and_only_the_few_rows_it_lists(tmp_path, monkeypatch):
    rows, res = _sweep(tmp_path, 4, 30, 5, with_rows=False)
    asked: list[list[str]] = []
    real_read = sweep_report.read_columns
    monkeypatch.setattr(sweep_report, "read_columns", lambda path, columns: asked.append(list(columns)) or real_read(path, columns))
    taken: list[int] = []
    real_take = sweep_report.take_rows
    monkeypatch.setattr(sweep_report, "take_rows", lambda t, idx, ids, c: taken.append(len(idx)) or real_take(t, idx, ids, c))
    index = sweep_report.write_sweep_report(_NoRows(res), tmp_path / "report")
    wanted = set(sweep_report.STRING_COLUMNS + sweep_report.NUMBER_COLUMNS)
    assert all(len(a) == 1 and a[0] in wanted for a in asked) and {a[0] for a in asked} == wanted  # one column at a time
    n_failed = sum(r["status"] == "failed" for r in rows)
    assert taken == [sweep_report.WORST, min(n_failed, sweep_report.FAILED_LISTED)]
    numbers = json.loads((index.parent / "numbers.json").read_text())
    assert numbers["stored"] == len(rows) and "results" not in numbers["data"]  # no file repeats every row
    assert not (index.parent / "tables" / "results.csv").exists()
    assert len(numbers["tables"]["status"]["rows"]) == 4 * 5


def test_incomplete_and_interrupted_are_said(tmp_path):
    _, res = _sweep(tmp_path, 2, 2, 2, complete=False, interrupted=True)
    md = (sweep_report.write_sweep_report(res, tmp_path / "r1").parent / "report.md").read_text()
    assert "**The sweep was interrupted: run it again to continue.**" in md
    res.interrupted = False
    md = (sweep_report.write_sweep_report(res, tmp_path / "r2").parent / "report.md").read_text()
    assert "**The sweep is incomplete: run it again to continue.**" in md


def test_a_row_without_status_is_named(tmp_path):
    rows = bench.synthetic_rows(1, 2, 1)
    rows[1]["status"] = "maybe"
    table = write_table(rows, tmp_path / "results", "parquet")
    with pytest.raises(ValueError, match=rf"scene '{rows[1]['scene_id']}' has status 'maybe', not one of ok, flagged"):
        sweep_report.read_report_columns(table)


def test_report_does_not_import_the_sweep():
    """sweep.py and sweep_report.py imported each other (the report's TYPE_CHECKING import of
    SweepOutcome); data flows one way: the sweep's run calls the report, which imports none of
    the sweep's spec, plan, run or command."""
    tree = ast.parse((ROOT / "toolkit" / "sweep" / "report.py").read_text(encoding="utf-8"))
    sweep_modules = {"spec", "plan", "run", "cli"}
    imported = [(n.level, n.module or "") for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    imported += [(0, a.name) for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    bad = [m for level, m in imported
           if (level == 1 and (m.split(".")[0] in sweep_modules or m == "")) or m.startswith("toolkit.sweep")]
    assert not bad, imported
