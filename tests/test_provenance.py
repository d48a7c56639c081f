"""Provenance of a report (which code, machine, command, scans), the real-scan folder's
origin, and where a report goes when run from another folder."""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import subprocess
from pathlib import Path

import pytest

from test_report import unit_violations
from toolkit import provenance, studies
from toolkit.execution.store import folder_stamp
from toolkit.studies import common
from toolkit.studies.run import STUDIES, Study

SOURCE = Path(provenance.__file__).resolve().parents[1]
ARGV = ["touchpatch", "reproduce", "--quick", "--studies", "stability", "tradeoff", "strategies"]


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=SOURCE, capture_output=True, text=True, check=True).stdout.strip()


def _beside_source() -> tuple[list[str], list[str]]:
    """What a run could have written beside the source: the checkout's changed and untracked
    files, and the contents of its (git-ignored) ``reports`` folder."""
    reports = sorted(p.name for p in (SOURCE / "reports").iterdir()) if (SOURCE / "reports").is_dir() else []
    return _git("status", "--porcelain", "--untracked-files=all").splitlines(), reports


@pytest.fixture(scope="module")
def cold_run(tmp_path_factory) -> tuple[Path, Path, tuple[list[str], list[str]]]:
    """Stability, trade-off and strategies, quick, run from a fresh folder with no ``--out``:
    (that folder, the report folder, the source checkout's status before the run)."""
    cwd = tmp_path_factory.mktemp("elsewhere")
    before = _beside_source()
    old = os.getcwd()
    os.chdir(cwd)
    try:
        d = studies.run_studies(["stability", "tradeoff", "strategies"], quick=True, progress=False, argv=ARGV)
    finally:
        os.chdir(old)
    return cwd, d, before


def test_report_goes_under_the_folder_it_runs_in_and_nothing_beside_the_source(cold_run):
    cwd, d, before = cold_run
    assert d.parent == cwd / "reports" and re.fullmatch(r"\d{8}-\d{6}Z-reproduce-quick", d.name)
    assert (d / "index.html").is_file()
    assert _beside_source() == before


def test_provenance_fields_in_numbers_json(cold_run):
    cwd, d, _ = cold_run
    prov = json.loads((d / "numbers.json").read_text())["provenance"]
    tp = prov["touchpatch"]
    assert tp["version"] == "0.1.0" and Path(tp["source"]) == SOURCE / "toolkit"
    assert re.fullmatch(r"[0-9a-f]{40}", tp["commit"]) and isinstance(tp["dirty"], bool)
    assert isinstance(tp["changed_files"], int) and tp["dirty"] == (tp["changed_files"] > 0)
    assert re.fullmatch(r"3\.\d+\.\d+", prov["python"])
    assert set(prov["libraries"]) == {"numpy", "scipy", "Open3D", "libigl", "trimesh", "matplotlib"}
    assert all(isinstance(v, str) and v[0].isdigit() for v in prov["libraries"].values())  # all installed here
    m = prov["machine"]
    assert all(isinstance(m[k], str) and m[k] for k in ("hostname", "os", "cpu"))
    assert isinstance(m["logical_cores"], int) and m["logical_cores"] >= 1 and m["memory_gb"] > 0
    started = dt.datetime.fromisoformat(prov["started_utc"])
    assert started.utcoffset() == dt.timedelta(0) and abs(dt.datetime.now(dt.timezone.utc) - started) < dt.timedelta(hours=1)
    assert prov["command"] == {"argv": ARGV, "line": " ".join(ARGV)}
    assert Path(prov["cwd"]) == cwd
    folder, source = common.find_meshes()
    assert prov["meshes"] == {"folder": str(folder) if folder else None, "source": source}
    assert isinstance(prov["wall_s"], float) and 0 < prov["wall_s"] < 600


def test_provenance_on_the_first_screen_of_the_html_and_markdown(cold_run):
    _, d, _ = cold_run
    prov = json.loads((d / "numbers.json").read_text())["provenance"]
    commit = prov["touchpatch"]["commit"][:12]
    html = (d / "index.html").read_text()
    md = (d / "report.md").read_text()
    for text in (html, md):
        head = text[:text.index("Stability at the extremes")]  # everything above the first section
        for needle in ("Ran Stability, Speed vs accuracy, Sensing strategies",
                       f"commit {commit}", " ".join(ARGV), "Open3D " + prov["libraries"]["Open3D"],
                       "libigl " + prov["libraries"]["libigl"], prov["machine"]["cpu"], prov["started_utc"],
                       f"wall time {prov['wall_s']:.1f} s", "quick settings"):
            assert needle in head, needle
    assert html.index("id='provenance'") < html.index("<nav id='contents'>")


def test_folders_are_named_by_the_utc_time():
    # the machines' wall clock is stepped now and then (a CI run saw a stamp 1 s before the
    # time read just ahead of it): 2 s of slack either side, far below any time-zone error
    slack = dt.timedelta(seconds=2)
    before = dt.datetime.now(dt.timezone.utc).replace(microsecond=0)
    stamp = folder_stamp()
    after = dt.datetime.now(dt.timezone.utc)
    assert re.fullmatch(r"\d{8}-\d{6}Z", stamp)
    assert before - slack <= dt.datetime.strptime(stamp, "%Y%m%d-%H%M%SZ").replace(tzinfo=dt.timezone.utc) <= after + slack


def test_git_commit_and_dirty_flag_are_those_of_the_checkout():
    g = provenance.git_state()
    assert g["commit"] == _git("rev-parse", "HEAD")
    changed = [x for x in _git("status", "--porcelain", "--untracked-files=no").splitlines() if x.strip()]
    assert g["dirty"] == bool(changed) and g["changed_files"] == len(changed)
    assert Path(g["root"]) == Path(_git("rev-parse", "--show-toplevel"))


def test_not_a_checkout_or_no_git_is_said_not_raised(tmp_path, monkeypatch):
    empty = {"commit": provenance.NOT_A_CHECKOUT, "dirty": None, "changed_files": None, "root": None}
    assert provenance.git_state(tmp_path) == empty
    monkeypatch.setenv("PATH", str(tmp_path))  # no git on the path
    assert provenance.git_state() == empty
    prov = provenance.collect(["x"], dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=dt.timezone.utc))
    assert prov["touchpatch"]["commit"] == provenance.NOT_A_CHECKOUT and prov["started_utc"] == "2026-01-02T03:04:05+00:00"
    assert "not a git checkout" in dict(provenance.describe(prov))["code"]


def test_tradeoff_and_strategies_headers_carry_their_units(cold_run):
    # Restricted to the tables of these two studies until the other studies' headers are fixed
    # (tables.py, compare.py, stability.py, the regularisation study): widen after merging.
    _, d, _ = cold_run
    numbers = json.loads((d / "numbers.json").read_text())
    mine = [n for n in numbers["tables"] if n.startswith(("tradeoff", "strategies"))]
    assert len(mine) == 5
    assert unit_violations(numbers, mine) == []
    header = (d / "tables" / "strategies.csv").read_text().splitlines()[0].split(",")
    assert "robot_s" in header and "normal_q_deg" in header and "dir_q_deg" in header
    assert "patch_err_mm" in (d / "tables" / "tradeoff.csv").read_text().splitlines()[0].split(",")


def test_findings_of_each_study_are_in_the_summary(tmp_path, monkeypatch):
    fake = Study("fake", "Fake study", lambda cfg: [],
                 lambda report, results, cfg: {"findings": ["k1 is 1.5 % off at 0.02 mm noise."]})
    quiet = Study("quiet", "Quiet study", lambda cfg: [], lambda report, results, cfg: {})
    monkeypatch.setitem(STUDIES, "fake", fake)
    monkeypatch.setitem(STUDIES, "quiet", quiet)
    d = studies.run_studies(["fake", "quiet"], out=tmp_path / "r", progress=False, argv=["touchpatch"])
    html = (d / "index.html").read_text()
    assert "<p><b>Fake study</b></p><ul><li>k1 is 1.5 % off at 0.02 mm noise.</li></ul>" in html
    assert "<b>Quiet study</b>" not in html and "Ran Fake study, Quiet study: 0 tasks" in html
    assert "**Fake study**\n\n- k1 is 1.5 % off at 0.02 mm noise." in (d / "report.md").read_text()


def test_meshes_folder_and_where_it_came_from(tmp_path, monkeypatch):
    given, env, dev = (tmp_path / n for n in ("given", "env", "dev"))
    for f in (given, env, dev):
        f.mkdir()
    monkeypatch.setattr(common, "DEFAULT_MESHES", dev)
    monkeypatch.setenv("TOUCHPATCH_MESHES", str(env))
    assert common.find_meshes(given) == (given.resolve(), "--meshes")
    assert common.find_meshes() == (env.resolve(), "$TOUCHPATCH_MESHES")
    monkeypatch.delenv("TOUCHPATCH_MESHES")
    assert common.find_meshes() == (dev.resolve(), "development fallback beside the source checkout")
    monkeypatch.setattr(common, "DEFAULT_MESHES", tmp_path / "absent")
    assert common.find_meshes() == (None, "none") and common.meshes_dir() is None
    monkeypatch.setenv("TOUCHPATCH_MESHES", str(tmp_path / "typo"))
    with pytest.raises(ValueError, match=r"\$TOUCHPATCH_MESHES is set to .*typo.*not a folder"):
        common.find_meshes()
    assert common.find_meshes(given)[1] == "--meshes"  # --meshes wins over a bad variable
    with pytest.raises(ValueError, match="TOUCHPATCH_MESHES"):
        studies.run_studies(["stability"], quick=True, out=tmp_path / "r", progress=False)
    assert not (tmp_path / "r").exists()
