"""``touchpatch sweep`` as a user meets it: exit status (0 complete, 1 scenes raised, 2 bad
input or a lost engine, 3 incomplete, 130 interrupted) and a clean Ctrl-C that keeps the
table and the report of what finished."""

from __future__ import annotations

import functools
import os
import re
import sys
from pathlib import Path

import pytest

from _ctrl_c import ctrl_c_when
from _sweep_helpers import raising_task
from test_sweep import N_SCENES, SPEC
from toolkit import sweep
from toolkit.cli import main
from toolkit.execution.engine import EngineLost, InlineEngine
from toolkit.execution.store import read_columns
from toolkit.sweep import cli as sweep_cli

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def spec_file(tmp_path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(SPEC, encoding="utf-8")
    return p


def _sweep(spec_file: Path, out: Path, *extra: str) -> int:
    return main(["sweep", str(spec_file), "--jobs", "0", "--out", str(out), "--quiet", *extra])


def test_incomplete_exits_3_and_complete_0(spec_file, tmp_path, capsys):
    """An incomplete sweep (--limit) exited 0, as a complete one."""
    out = tmp_path / "o"
    assert _sweep(spec_file, out, "--limit", "5", "--no-report") == 3
    text = capsys.readouterr().out
    assert "computed 5, already stored 0" in text and f"incomplete: {N_SCENES - 5} scenes left" in text
    assert _sweep(spec_file, out, "--no-report") == 0
    text = capsys.readouterr().out
    assert f"computed {N_SCENES - 5}, already stored 5" in text and "incomplete:" not in text


def test_scenes_that_raise_exit_1(spec_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sweep_cli, "run_sweep", functools.partial(sweep.run_sweep, task=raising_task))
    assert _sweep(spec_file, tmp_path / "o", "--no-report") == 1
    captured = capsys.readouterr()
    assert "4 scenes raised (see" in captured.err  # point 1 of each mesh, two settings
    assert "incomplete: 4 scenes left" in captured.out


class _LosesScheduler:
    """An engine that delivers ``n`` scenes, then loses its scheduler."""

    name = "dask"
    workers = 1

    def __init__(self, n: int) -> None:
        self.n = n

    def run(self, fn, jobs):
        for i, outcome in enumerate(InlineEngine().run(fn, jobs)):
            if i == self.n:
                raise EngineLost("the Dask scheduler at tcp://127.0.0.1:8786 is gone (connection closed)")
            yield outcome


def test_lost_engine_exits_2_with_a_one_line_error_and_keeps_the_stored_scenes(spec_file, tmp_path, capsys, monkeypatch):
    """EngineLost escaped as a traceback."""
    monkeypatch.setattr(sweep_cli, "make_engine", lambda jobs=None, scheduler=None: _LosesScheduler(3))
    assert _sweep(spec_file, tmp_path / "o", "--no-report") == 2
    err = capsys.readouterr().err
    assert "touchpatch sweep: error: the Dask scheduler at tcp://127.0.0.1:8786 is gone (connection closed)" in err
    assert "Traceback" not in err
    monkeypatch.undo()
    assert _sweep(spec_file, tmp_path / "o", "--no-report", "--limit", "0") == 3
    assert "computed 0, already stored 3" in capsys.readouterr().out


def test_bad_spec_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(SPEC.replace("per_mesh = 3", "per_mesh = -2"), encoding="utf-8")
    assert _sweep(bad, tmp_path / "o") == 2
    assert "touchpatch sweep: error: " in capsys.readouterr().err


def test_help_lists_the_exit_status(capsys):
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    text = capsys.readouterr().out
    for code, what in ((0, "complete"), (1, "some scenes raised"), (2, "bad input"), (3, "incomplete"), (130, "interrupted")):
        assert re.search(rf"^  {code}\s+{what}", text, re.M), (code, text)
    docs = (ROOT / "docs" / "sweep.md").read_text(encoding="utf-8")
    for code in (0, 1, 2, 3, 130):
        assert re.search(rf"^\| `{code}` \|", docs, re.M), code


# The CLI in a child process, its sweep with a task that sleeps first (so that the SIGINT
# arrives there) and marks each start in $MARKS.
DRIVER = """
import functools, os, sys, time
from pathlib import Path
from toolkit import sweep
from toolkit.sweep import cli as sweep_cli
from toolkit.sweep.worker import evaluate_job

def slow_task(job):
    marks = Path(os.environ["MARKS"])
    (marks / f"start-{len(list(marks.iterdir()))}").write_text(job["id"])
    time.sleep(1.5)
    return evaluate_job(job)

sweep_cli.run_sweep = functools.partial(sweep.run_sweep, task=slow_task)
from toolkit.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_ctrl_c_prints_one_line_keeps_table_and_report_and_exits_130(spec_file, tmp_path, capsys):
    """Ctrl-C wrote neither table nor report of what had finished."""
    marks = tmp_path / "marks"
    marks.mkdir()
    out = tmp_path / "o"
    env = {**os.environ, "MARKS": str(marks), "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-c", DRIVER, "sweep", str(spec_file), "--jobs", "0", "--out", str(out), "--quiet"]
    code, stdout, stderr = ctrl_c_when(cmd, (marks / "start-2").exists,  # scenes 0 and 1 are stored when 2 starts
                                       env=env, cwd=tmp_path, timeout=120)
    assert code == 130, (stdout, stderr)
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert f"interrupted: 2 of {N_SCENES} scenes stored; run the same command again to continue" in stdout
    table = re.search(r"^results: (.+)$", stdout, re.M).group(1)
    stored = read_columns(Path(tmp_path, table), ["scene_id"])["scene_id"]
    assert sorted(stored) == sorted((marks / f"start-{i}").read_text() for i in range(2))
    assert (out / "report" / "index.html").is_file()
    # the same command again computes only the rest
    assert _sweep(spec_file, out, "--no-report") == 0
    assert f"computed {N_SCENES - 2}, already stored 2" in capsys.readouterr().out


@pytest.mark.parametrize("module, name, phase", [
    ("toolkit.sweep.run", "sync_table", "writing the results table"),
    ("toolkit.sweep.report", "write_sweep_report", "writing the report"),
])
def test_ctrl_c_after_the_scenes_says_so_not_while_planning(spec_file, tmp_path, capsys, monkeypatch, module, name, phase):
    """Ctrl-C while the report was written said "interrupted while planning"."""
    import importlib

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(importlib.import_module(module), name, interrupted)
    out = tmp_path / "o"
    assert _sweep(spec_file, out) == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"interrupted while {phase}; the finished scenes are stored: run the same command again to write it")
    monkeypatch.undo()
    assert _sweep(spec_file, out) == 0
    assert f"computed 0, already stored {N_SCENES}" in capsys.readouterr().out
    assert (out / "report" / "index.html").is_file()


def test_negative_jobs_is_refused_by_the_parser(spec_file, tmp_path, capsys):
    """It was 'jobs must be an integer >= 1, got -1', which contradicts --help's '0 = in this process'."""
    with pytest.raises(SystemExit) as exit_:
        main(["sweep", str(spec_file), "--jobs", "-1", "--out", str(tmp_path / "o")])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "touchpatch sweep: error: argument --jobs: must be an integer >= 0 (0: in this process), got -1")
    assert not (tmp_path / "o").exists()


def test_the_default_folder_is_under_reports_and_an_earlier_versions_sweep_continues_where_it_is(
        spec_file, tmp_path, capsys, monkeypatch):
    # A new sweep goes to ./reports/sweeps/<name>; one whose store earlier versions put in
    # ./sweeps/<name> (their default) is continued there, and the command says so.
    monkeypatch.chdir(tmp_path)
    name = sweep.parse_sweep_spec(spec_file).name
    assert main(["sweep", str(spec_file), "--jobs", "0", "--quiet", "--limit", "2"]) == 3
    new = tmp_path / "reports" / "sweeps" / name
    assert (new / "results.sqlite").is_file() and "note: continuing" not in capsys.readouterr().err
    (tmp_path / "sweeps").mkdir()
    new.rename(tmp_path / "sweeps" / name)  # as an earlier version left it
    assert main(["sweep", str(spec_file), "--jobs", "0", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"note: continuing the sweep stored in sweeps/{name}/ (where earlier versions put it; a new sweep goes " \
           "to reports/sweeps/)" in err
    assert not new.exists() and len(read_columns(tmp_path / "sweeps" / name / "results.parquet", ["scene_id"])["scene_id"]) == N_SCENES
