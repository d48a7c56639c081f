"""The exploration loop and ``touchpatch explore``: resuming after a stop touches nothing twice
and gives the rows of an uninterrupted run, Ctrl-C keeps every finished site (and writes the
outputs of what finished), bad input stops with one line, a budget in robot seconds is kept,
a budget that pays for fewer than three sites gives a partial model without a surface, and
several files run as one sweep."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from _ctrl_c import ctrl_c_when
from toolkit.cli import main
from toolkit.execution.engine import InlineEngine, LocalEngine
from toolkit.explore import run as run_mod
from toolkit.execution.store import ResultStore
from toolkit.explore.run import Budget, Rows, checkpoints, explore
from toolkit.explore.touch import SiteFailed

ROOT = Path(__file__).resolve().parents[1]

BASE = """\
[mesh]
path = "builtin:ellipsoid"

[sensor]
noise_mm = 0.02
seed = 1

[sampling]
half_length_mm = 8.0
spacing_mm = 0.5

[merge]
spacing_mm = 1.0
poisson_depth = 7

[explore]
strategy = "{strategy}"
seed = {seed}

[budget]
{budget}
"""


def write_spec(folder: Path, name: str = "ell", *, strategy: str = "active", budget: str = "sites = 5",
               seed: int = 0, extra: str = "") -> Path:
    path = folder / f"{name}.toml"
    path.write_text(BASE.format(strategy=strategy, budget=budget, seed=seed) + extra, encoding="utf-8")
    return path


def stored(folder: Path, strategy: str, kind: str = "site") -> list[dict]:
    """The rows of ``kind`` in a strategy's store, in key order."""
    store = ResultStore(folder / strategy, id_column="key", required=run_mod.ROW_REQUIRED)
    try:
        return Rows(store).of_kind(kind)
    finally:
        store.close()


def site_rows(folder: Path, strategy: str) -> list[dict]:
    return [{k: r[k] for k in ("key", "order", "index", "point", "status", "site")} for r in stored(folder, strategy)]


class Counting:
    """``touch_site`` counting its calls; raises KeyboardInterrupt at call ``stop_at`` (1-based)."""

    def __init__(self, stop_at: int | None = None) -> None:
        self.calls = 0
        self.stop_at = stop_at
        self.real = run_mod.touch_site

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.stop_at is not None and self.calls == self.stop_at:
            raise KeyboardInterrupt
        return self.real(*args, **kwargs)


# ----------------------------------------------------------------------------- schedule and budget


def test_checkpoints_follow_the_brief_and_every():
    assert checkpoints(50) == [3, 4, 6, 8, 12, 16, 24, 32, 48]
    assert checkpoints(2) == [] and checkpoints(3) == [3]
    assert checkpoints(10, every=3) == [3, 6, 9]


def test_budget_in_robot_seconds_stops_before_the_predicted_next_site_exceeds_it():
    b = Budget(robot_s=100.0)
    assert b.left(0, 0.0) and b.left(2, 60.0)  # 60 + 30 <= 100
    assert not b.left(3, 90.0)  # 90 + 30 > 100
    both = Budget(sites=2, robot_s=1000.0)
    assert not both.left(2, 10.0)


# ----------------------------------------------------------------------------- resume


def test_a_stopped_exploration_resumes_with_the_same_rows_and_touches_nothing_twice(tmp_path, monkeypatch):
    """Stop after 3 of 5 active sites (a KeyboardInterrupt inside the 4th touch), resume: the
    rows equal those of an uninterrupted run, and the resumed run touches only the 2 left."""
    spec = write_spec(tmp_path)
    ref = explore(spec, tmp_path / "ref", engine=InlineEngine(), progress=False)
    assert ref.complete and len(ref.runs["active"].sites) == 5

    first = Counting(stop_at=4)
    monkeypatch.setattr(run_mod, "touch_site", first)
    stopped = explore(spec, tmp_path / "run", engine=InlineEngine(), progress=False)
    assert stopped.interrupted and not stopped.complete
    assert len(site_rows(tmp_path / "run", "active")) == 3
    # the outputs of what finished are written: three sites, so a merged surface
    assert (tmp_path / "run" / "report.html").is_file() and (tmp_path / "run" / "active" / "merged.ply").is_file()
    assert json.loads((tmp_path / "run" / "numbers.json").read_text())["numbers"]["interrupted"] is True
    html = (tmp_path / "run" / "report.html").read_text(encoding="utf-8")
    assert "<b>interrupted: 3 sites stored, run the same command again to continue</b>" in html  # the report says so

    again = Counting()
    monkeypatch.setattr(run_mod, "touch_site", again)
    resumed = explore(spec, tmp_path / "run", engine=InlineEngine(), progress=False)
    assert resumed.complete and again.calls == 2
    assert site_rows(tmp_path / "run", "active") == site_rows(tmp_path / "ref", "active")
    keys = [r["key"] for r in stored(tmp_path / "run", "active")]
    assert len(keys) == len(set(keys)) == 5
    # the history: the same numbers as the uninterrupted run's (timings aside)
    strip = lambda h: [{k: v for k, v in e.items() if not k.endswith("_s") or k == "robot_s"} for e in h]  # noqa: E731
    assert strip(resumed.runs["active"].history) == strip(ref.runs["active"].history)
    # a third run has nothing to do
    third = Counting()
    monkeypatch.setattr(run_mod, "touch_site", third)
    assert explore(spec, tmp_path / "run", engine=InlineEngine(), progress=False).complete and third.calls == 0
    # other merge settings: the stored sites merged and measured again, nothing touched
    spec.write_text(spec.read_text().replace("poisson_depth = 7", "poisson_depth = 6"), encoding="utf-8")
    fourth = Counting()
    monkeypatch.setattr(run_mod, "touch_site", fourth)
    remerged = explore(spec, tmp_path / "run", engine=InlineEngine(), progress=False)
    assert remerged.complete and fourth.calls == 0
    assert [e["n_sites"] for e in remerged.runs["active"].history] == [3, 4, 5]
    assert len(stored(tmp_path / "run", "active", "history")) == 6  # both settings' measurements kept


def test_sites_are_never_chosen_twice_nor_next_to_each_other(tmp_path):
    spec = write_spec(tmp_path, strategy="both", budget="sites = 6")
    res = explore(spec, tmp_path / "o", engine=InlineEngine(), progress=False)
    for s in ("uniform", "active"):
        rows = stored(tmp_path / "o", s)
        assert len({r["index"] for r in rows}) == len(rows) == 6
        p = np.array([r["point"] for r in rows])
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(p)) * 1e9
        assert d.min() >= run_mod.SPACING_FRACTION * 8.0
        assert [h["n_sites"] for h in res.runs[s].history] == [3, 4, 6]


def test_the_summary_compares_the_strategies_by_sites_tried_and_robot_seconds_too(tmp_path, capsys):
    from toolkit.explore.cli import print_outcome

    spec = write_spec(tmp_path, strategy="both", budget="sites = 4", extra="\n[robot]\n")
    res = explore(spec, tmp_path / "o", engine=InlineEngine(), progress=False)
    cmp = res.comparison
    for s in ("uniform", "active"):
        entries = res.runs[s].history
        assert all(e["n_failed"] == len([f for f in res.runs[s].failed if f["order"] < e["n_sites"] + e["n_failed"]])
                   for e in entries)
    capsys.readouterr()
    print_outcome(res)
    line = next(x for x in capsys.readouterr().out.splitlines() if "the uniform strategy's final" in x)
    n_u = cmp["sites"]["uniform"]
    assert f"uniform {n_u} sites ({cmp['touches']['uniform']} tried, {cmp['robot_s']['uniform']:,.0f} robot s)" in line
    if cmp["sites"]["active"] is None:
        assert line.startswith("  active does not reach the uniform strategy's final coverage (")
    else:
        n_a = cmp["sites"]["active"]
        assert f"active {n_a} sites ({cmp['touches']['active']} tried, " in line
        assert line.endswith(f"% {'fewer' if n_a <= n_u else 'more'} robot seconds"), line


# ----------------------------------------------------------------------------- Ctrl-C


DRIVER = """
import functools, sys
from toolkit.explore import cli, run
from _explore_loop_helpers import slow_job

cli.explore_many = functools.partial(run.explore_many, task=slow_job)
from toolkit.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("jobs", ["0", "2"])
def test_ctrl_c_keeps_finished_sites_writes_the_outputs_exits_130_and_resumes(tmp_path, jobs):
    """Ctrl-C half way (in this process with --jobs 0, or with two worker processes): exit 130,
    one line and no traceback, every finished site stored, the report of what finished
    written; the same command again completes, touching only what is left."""
    strategy = "active" if jobs == "0" else "both"
    spec = write_spec(tmp_path, strategy=strategy, budget="sites = 8")
    marks = tmp_path / "marks"
    marks.mkdir()
    out = tmp_path / "o"
    paths = [str(ROOT), str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")]  # the workers import _explore_loop_helpers
    env = {**os.environ, "MARKS": str(marks), "PYTHONPATH": os.pathsep.join(paths)}
    cmd = [sys.executable, "-c", DRIVER, "explore", str(spec), "--out", str(out), "--jobs", jobs, "--quiet"]
    code, stdout, stderr = ctrl_c_when(cmd, lambda: len(list(marks.iterdir())) >= 5,  # a few sites stored
                                       env=env, cwd=tmp_path)
    assert code == 130, (stdout, stderr)
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    strategies = ("active",) if strategy == "active" else ("uniform", "active")
    kept = {s: len(site_rows(out, s)) if (out / s / "results.sqlite").exists() else 0 for s in strategies}
    assert 0 < sum(kept.values()) < 8 * len(strategies)
    m = re.search(r"^interrupted: (\d+) sites stored", stdout, re.M)
    assert m and int(m.group(1)) == sum(kept.values()), stdout
    if max(kept.values()) >= 1:
        assert (out / "report.html").is_file() and (out / "view.html").is_file()
    # the same command again: only the rest is touched
    for f in marks.iterdir():
        f.unlink()
    done = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, (done.stdout, done.stderr)
    assert len(list(marks.iterdir())) == 8 * len(strategies) - sum(kept.values())
    for s in strategies:
        assert len(site_rows(out, s)) == 8


# ----------------------------------------------------------------------------- bad input


def _explore_cli(args: list[str], capsys) -> tuple[int, str, str]:
    code = main(["explore", *args, "--quiet"])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.mark.parametrize("change, pattern", [
    (lambda t: t.replace("half_length_mm", "half_lenght_mm"), r"sampling\.half_lenght_mm.*did you mean 'half_length_mm'"),
    (lambda t: t.replace('"builtin:ellipsoid"', '"no_such_mesh.ply"'), r"no_such_mesh\.ply.*not found"),
    (lambda t: t.replace("sites = 5", "sites = 2"), r"budget\.sites must be an integer >= 3"),
    (lambda t: t + '\n[approach]\ndirections = [[0, 0, -1]]\nmax_angle_deg = 0.001\n', r"(?i)reach"),
])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, monkeypatch, change, pattern):
    monkeypatch.chdir(tmp_path)
    spec = write_spec(tmp_path)
    spec.write_text(change(spec.read_text()), encoding="utf-8")
    code, out, err = _explore_cli([str(spec)], capsys)
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("touchpatch explore: error: "), err
    assert re.search(pattern, lines[0]), lines[0]
    assert str(spec) in lines[0] or "no_such_mesh" in lines[0] or "reach" in lines[0].lower()
    assert not (tmp_path / "reports").exists()


def test_a_budget_of_fewer_than_three_sites_on_the_command_line_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = _explore_cli([str(write_spec(tmp_path)), "--sites", "2"], capsys)
    assert code == 2 and "--sites 2 is too small" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("every", ["0", "-2"])
def test_every_below_one_is_refused_before_any_touch(tmp_path, capsys, monkeypatch, every):
    """Each strategy's loop raised "every must be an integer >= 1", exit 1, a report folder made."""
    monkeypatch.chdir(tmp_path)
    spec = write_spec(tmp_path)
    with pytest.raises(SystemExit) as exit_:
        main(["explore", str(spec), "--every", every, "--quiet"])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"touchpatch explore: error: argument --every: must be an integer >= 1 (sites between measurements), got {every}")
    assert not (tmp_path / "reports").exists()


def test_a_folder_of_another_exploration_is_refused_before_any_touch(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a = write_spec(tmp_path, "a", budget="sites = 3")
    b = write_spec(tmp_path, "b", budget="sites = 3", seed=7)
    assert _explore_cli([str(a), "--out", "o"], capsys)[0] == 0
    counting = Counting()
    monkeypatch.setattr(run_mod, "touch_site", counting)
    code, _, err = _explore_cli([str(b), "--out", "o"], capsys)
    assert code == 2 and "holds an exploration made with other settings" in err and counting.calls == 0


# ----------------------------------------------------------------------------- budgets


ROBOT = "\n[robot]\nstiffness_n_per_mm = 50.0\nspeed_mm_s = 20.0\n"


def test_a_budget_in_robot_seconds_is_kept(tmp_path):
    spec = write_spec(tmp_path, strategy="uniform", budget="robot_s = 160.0", extra=ROBOT)
    res = explore(spec, tmp_path / "o", engine=InlineEngine(), progress=False)
    run = res.runs["uniform"]
    cost = [s.robot_s for s in run.sites]
    assert all(c is not None and c > 0 for c in cost)
    total = sum(cost)
    assert total <= 160.0 < total + total / len(cost)  # the predicted next site would not fit
    assert run.stop == "budget" and res.complete
    assert run.history[-1]["robot_s"] == pytest.approx(total)
    assert res.budget.label() == "160 robot s"


def test_failed_touches_count_in_the_robot_time_where_they_traced_their_curves(tmp_path, monkeypatch):
    """Every third touch fails after tracing its curves (7 robot s stored with it): the
    budget, the run's robot time and each measured model's count it, and a second run reads
    the same back from the store."""
    real = run_mod.touch_site

    def touch(*args, **kw):
        site = real(*args, **kw)
        if kw["order"] % 3 == 2:
            raise SiteFailed(kw["site_id"], "uncertain", "a test's failure", robot_s=7.0)
        return site

    monkeypatch.setattr(run_mod, "touch_site", touch)
    spec = write_spec(tmp_path, strategy="uniform", budget="robot_s = 160.0", extra=ROBOT)
    run = explore(spec, tmp_path / "o", engine=InlineEngine(), progress=False).runs["uniform"]
    sites = sum(s.robot_s for s in run.sites)
    assert run.failed and all(f["reason"] == "uncertain" and f["robot_s"] == 7.0 for f in run.failed)
    total = sites + 7.0 * len(run.failed)
    assert run.robot_s == pytest.approx(total, rel=1e-12)
    assert total <= 160.0 < total + total / len(run.sites)  # the budget counted the failures
    last = run.sites[-1].order
    assert run.history[-1]["robot_s"] == pytest.approx(sites + 7.0 * sum(f["order"] < last for f in run.failed),
                                                       rel=1e-12)
    again = explore(spec, tmp_path / "o", engine=InlineEngine(), progress=False).runs["uniform"]
    assert again.touched_now == 0 and again.robot_s == pytest.approx(total, rel=1e-12)
    assert again.history == run.history
    # the report counts and lists them, with their reason and message
    data = json.loads((tmp_path / "o" / "numbers.json").read_text())
    assert [f["order"] for f in data["failed"]["uniform"]] == [f["order"] for f in run.failed]
    assert data["tables"]["final"]["rows"][0]["failed"] == len(run.failed)
    html = (tmp_path / "o" / "report.html").read_text(encoding="utf-8")
    assert f"Failed sites of strategy uniform ({len(run.failed)})" in html and "a test&#x27;s failure" in html


def test_a_budget_for_fewer_than_three_sites_gives_a_partial_model_without_a_surface(tmp_path, capsys, monkeypatch):
    """About 29 robot s a site: 40 s pays for one. The command reports a partial model (exit 3),
    writes the patches and curves and the report, and no merged surface."""
    monkeypatch.chdir(tmp_path)
    spec = write_spec(tmp_path, strategy="uniform", budget="robot_s = 40.0", extra=ROBOT)
    code, out, err = _explore_cli([str(spec), "--out", "o"], capsys)
    assert code == 3, (out, err)
    assert "partial model" in err
    o = tmp_path / "o"
    assert (o / "uniform" / "patches.ply").is_file() and (o / "uniform" / "curves.ply").is_file()
    assert not (o / "uniform" / "merged.ply").exists() and not (o / "uniform" / "merged.obj").exists()
    numbers = json.loads((o / "numbers.json").read_text())["numbers"]
    assert numbers["partial"] is True
    last = numbers["strategies"]["uniform"]["history"][-1]
    assert last["n_sites"] == 1 and last["chamfer_mm"] is None and "3" in last["merge_error"]


# ----------------------------------------------------------------------------- a sweep


def test_several_files_run_as_one_sweep_on_local_processes(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a = write_spec(tmp_path, "a", strategy="uniform", budget="sites = 3")
    b = write_spec(tmp_path, "b", strategy="uniform", budget="sites = 3", seed=3)
    b.write_text(b.read_text().replace("builtin:ellipsoid", "builtin:pebble"), encoding="utf-8")
    code, out, err = _explore_cli([str(a), str(b), "--jobs", "2"], capsys)
    assert code == 0, (out, err)
    for name in ("a", "b"):
        folder = tmp_path / "reports" / "explore" / name
        assert (folder / "report.html").is_file() and len(site_rows(folder, "uniform")) == 3
    # the same rows as in this process
    res = run_mod.explore_many([a], [tmp_path / "inline"], engine=InlineEngine(), progress=False)
    assert res[0].complete
    assert site_rows(tmp_path / "inline", "uniform") == site_rows(tmp_path / "reports" / "explore" / "a", "uniform")


def test_local_engine_default_for_both_strategies():
    eng = run_mod.default_engine(2)
    assert isinstance(eng, LocalEngine) and eng.workers == 2
    assert isinstance(run_mod.default_engine(1), InlineEngine)


def test_a_dask_cluster_gives_the_rows_of_this_process(tmp_path):
    """Both strategies as two tasks on a Dask cluster (in-process workers, two threads): the same
    sites as in this process, and the --scheduler path (an address) too."""
    distributed = pytest.importorskip("distributed")
    from toolkit.execution.engine import DaskEngine
    from toolkit.explore.cli import make_engine

    spec = write_spec(tmp_path, strategy="both", budget="sites = 3")
    ref = explore(spec, tmp_path / "inline", engine=InlineEngine(), progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        res = explore(spec, tmp_path / "dask", engine=DaskEngine(client), progress=False)
        by_address = explore(spec, tmp_path / "address", engine=make_engine(None, cluster.scheduler_address, 2),
                             progress=False)
    assert ref.complete and res.complete and by_address.complete
    for s in ("uniform", "active"):
        assert site_rows(tmp_path / "dask", s) == site_rows(tmp_path / "inline", s)
        assert site_rows(tmp_path / "address", s) == site_rows(tmp_path / "inline", s)
    assert (tmp_path / "dask" / "report.html").is_file()


def test_the_reproduce_section_reruns_from_its_exploration_files(tmp_path, capsys, monkeypatch):
    """The exploration section of touchpatch reproduce (quick): both strategies' tasks, the
    figure and the table, every column with its unit; each task's explore/<key>.toml re-run
    with touchpatch explore gives the same history."""
    from test_report import unit_violations
    from toolkit.studies.run import run_studies

    d = run_studies(["explore"], quick=True, jobs=1, out=tmp_path / "rep", progress=False)
    numbers = json.loads((d / "numbers.json").read_text())
    assert numbers["task_errors"] == {} and numbers["tasks"]["rerun"]["explore"] == ["ex-ellipsoid-active",
                                                                                   "ex-ellipsoid-uniform"]
    assert unit_violations(numbers) == []
    assert (d / "figures" / "explore_history.png").is_file()
    assert [r["strategy"] for r in numbers["tables"]["explore_final"]["rows"]] == ["uniform", "active"]
    history = numbers["data"]["explore_history"]
    monkeypatch.chdir(tmp_path)
    code, _, err = _explore_cli([str(d / "explore" / "ex-ellipsoid-active.toml"), "--out", "again"], capsys)
    assert code == 0, err
    again = json.loads((tmp_path / "again" / "numbers.json").read_text())["numbers"]["strategies"]["active"]["history"]
    keys = ("n_sites", "coverage", "chamfer_mm", "hausdorff_mm", "normal_deg_mean", "robot_s")
    assert [{k: e[k] for k in keys} for e in again] == [{k: e[k] for k in keys} for e in history if e["strategy"] == "active"]


def test_a_continued_run_says_how_many_sites_an_earlier_run_touched(tmp_path, capsys, monkeypatch):
    """A resumed exploration printed its sites as if it had touched them all."""
    monkeypatch.chdir(tmp_path)
    spec = write_spec(tmp_path, strategy="uniform", budget="sites = 3")
    assert main(["explore", str(spec), "--jobs", "0", "--quiet"]) == 0
    first = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("  uniform ")]
    assert len(first) == 1 and first[0].startswith("  uniform  3 sites: ") and "earlier run" not in first[0]
    assert main(["explore", str(spec), "--jobs", "0", "--quiet", "--sites", "4"]) == 0
    again = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("  uniform ")]
    assert len(again) == 1 and again[0].startswith("  uniform  4 sites (3 from an earlier run): "), again
