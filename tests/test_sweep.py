"""Sweeps: spec validation, planning, engines (inline, local processes, Dask LocalCluster),
resume after a kill, no duplicates, dying workers, the CSV fallback and the report."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from _sweep_helpers import ENV as FAULTS_ENV
from toolkit.execution.tasks import FolderBusy, folder_lock
from toolkit.scene import parse_scene, run_scene
from toolkit.sweep import SweepSpecError, make_engine, parse_sweep_spec, plan_sweep, run_sweep, validate_sweep_spec
from toolkit.execution.engine import InlineEngine, LocalEngine
from toolkit.execution.store import ResultStore, read_table, write_table
from toolkit.sweep.worker import volatile

ROOT = Path(__file__).resolve().parents[1]

SPEC = """
[sweep]
name = "tiny"
seed = 3

[points]
per_mesh = 3
approach = [0, 0, -1]
max_incidence_deg = 45

[[meshes]]
path = "builtin:saddle"

[[meshes]]
path = "builtin:ellipsoid"
name = "egg"

[scene.sampling]
azimuths_deg = [0, 60, 120]
tilts_deg = [0, 10, -10]
spacing_mm = 0.5
half_length_mm = 5.0
verify_curves = 2

[settings]
"sensor.noise_mm" = [0.0, 0.02]
"""
N_SCENES = 12  # 2 meshes x 3 points x 2 settings


def _identity(rows):
    """Rows without the columns that legitimately differ between runs (times, worker)."""
    return [{k: v for k, v in r.items() if not volatile(k)} for r in rows]


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("spec") / "tiny.toml"
    p.write_text(SPEC, encoding="utf-8")
    return p


@pytest.fixture(scope="module")
def reference(spec_file, tmp_path_factory):
    """The whole sweep, inline: the result every other engine and resume must reproduce."""
    out = tmp_path_factory.mktemp("ref")
    return run_sweep(spec_file, out, engine=InlineEngine(), progress=False, report=True)


# ----------------------------------------------------------------------------- spec


def _raw(**changes):
    import tomllib

    raw = tomllib.loads(SPEC)
    for dotted, value in changes.items():
        section, _, key = dotted.partition("__")
        if key:
            raw.setdefault(section, {})[key] = value
        else:
            raw[section] = value
    return raw


@pytest.mark.parametrize(
    "changes, pattern",
    [
        ({"points__per_mesh": 0}, r"points\.per_mesh must be an integer >= 1, got 0"),
        ({"points__approach": "sideways"}, r"points\.approach must be .*got 'sideways'"),
        ({"points__spacing": 3}, r"unknown key points\.spacing = 3"),
        ({"settings": {"sensor.noise": [0.1]}}, r"settings key 'sensor\.noise'"),
        ({"settings": {"sensor.noise_mn": [0.1]}},
         r"settings key 'sensor\.noise_mn' .* = \[0\.1\] \(did you mean 'sensor\.noise_mm'\?\)$"),
        ({"settings": {"reference.point": [[0, 0, 0]]}}, r"settings key 'reference\.point'"),
        ({"settings": {"sensor.noise_mm": 0.1}}, r"settings\.\"sensor\.noise_mm\" must be a non-empty list, got 0\.1|must be a non-empty list of values, got 0\.1"),
        ({"settings": {"sensor.noise_mm": [-1.0]}}, r"sensor\.noise_mm must be a number >= 0 \(mm\), got -1\.0"),
        ({"meshes": [{"units": "m"}]}, r"missing required key meshes\[0\]\.path"),
        ({"meshes": [{"path": "builtin:saddle", "colour": "red"}]}, r"unknown key meshes\[0\]\.colour = 'red'"),
        ({"meshes": [{"path": "builtin:saddle"}, {"path": "builtin:saddle"}]}, r"mesh labels must be unique.*saddle"),
        ({"scene": {"reference": {"point": [0, 0, 0]}}}, r"scene\.reference is set by the sweep"),
        ({"extra": {}}, r"unknown section \[extra\]"),
    ],
)
def test_bad_spec_names_key_and_value(changes, pattern):
    with pytest.raises(SweepSpecError, match=pattern):
        validate_sweep_spec(_raw(**changes), "bad.toml")


def test_spec_grid_and_missing_file(spec_file, tmp_path):
    spec = parse_sweep_spec(spec_file)
    assert [s.label for s in spec.settings] == ["noise_mm=0", "noise_mm=0.02"]
    assert [m.label for m in spec.meshes] == ["saddle", "egg"]
    with pytest.raises(SweepSpecError, match="sweep spec not found"):
        parse_sweep_spec(tmp_path / "nope.toml")


# ----------------------------------------------------------------------------- plan


def test_plan_is_deterministic_and_every_scene_file_runs_alone(spec_file, tmp_path):
    spec = parse_sweep_spec(spec_file)
    a = plan_sweep(spec, tmp_path / "a")
    b = plan_sweep(spec, tmp_path / "b", write_scenes=False)
    assert a.ids == b.ids and len(a.ids) == N_SCENES
    assert all(re.fullmatch(r"(saddle|egg)-p000[0-2]-s0[01]-[0-9a-f]{10}", i) for i in a.ids)
    # the scene file reads back bit for bit as the scene the worker runs
    for job in a.jobs:
        sc = parse_scene(job["scene_file"])
        assert sc["reference"]["point"] == job["scene"]["reference"]["point"]
        assert sc["sensor"]["noise_mm"] == job["scene"]["sensor"]["noise_mm"]
    # common random numbers: both settings of a point share the sensor seed; points differ
    seeds = {(j["columns"]["mesh"], j["columns"]["point"]): set() for j in a.jobs}
    for j in a.jobs:
        seeds[(j["columns"]["mesh"], j["columns"]["point"])].add(j["scene"]["sensor"]["seed"])
    assert all(len(s) == 1 for s in seeds.values()) and len({next(iter(s)) for s in seeds.values()}) == len(seeds)


def test_rows_match_touchpatch_run(reference):
    """The worker's cached pipeline gives what ``touchpatch run`` gives on the scene file."""
    rows = {r["scene_id"]: r for r in reference.rows}
    for job in reference.plan.jobs[:: 5]:
        row = rows[job["id"]]
        res = run_scene(job["scene_file"])
        assert row["status"] in ("ok", "flagged")
        assert row["exact_k1"] == pytest.approx(res["truth"]["exact"]["k1"], abs=1e-9)
        assert row["libigl_k1"] == pytest.approx(res["truth"]["libigl"]["k1"], abs=1e-9)
        # the ray-casting scene is built at another origin (float32): contacts agree to ~1e-5 mm
        assert row["est_k1"] == pytest.approx(res["estimate"]["k1"], abs=2e-5)
        assert row["est_k2"] == pytest.approx(res["estimate"]["k2"], abs=2e-5)
        assert row["reg_err_data_mm"] == pytest.approx(res["patches"]["regularised"]["err_data"], abs=1e-4)


def test_reference_run_content(reference):
    rows = reference.rows
    assert reference.complete and reference.ran == N_SCENES and not reference.errors
    assert [r["scene_id"] for r in rows] == sorted(reference.plan.ids)
    assert {r["status"] for r in rows} <= {"ok", "flagged"}
    for r in rows:
        assert r["truth"] == "exact"  # built-ins: exact curvature known
        assert r["err_abs"] == pytest.approx(max(abs(r["est_k1"] - r["true_k1"]), abs(r["est_k2"] - r["true_k2"])))
        assert r["anisotropy_mm"] == pytest.approx(abs(r["true_k1"] - r["true_k2"]))
        assert r["t_total_s"] > 0
    noisy = [r["err_abs"] for r in rows if r["setting"] == "noise_mm=0.02"]
    clean = [r["err_abs"] for r in rows if r["setting"] == "noise_mm=0"]
    assert np.median(clean) < np.median(noisy)  # noise costs accuracy
    assert max(clean) < 2e-3  # 1/mm: noise-free curves on exact meshes are accurate
    table = read_table(reference.table)
    assert _identity(table) == _identity(rows)


# ----------------------------------------------------------------------------- engines


def test_local_processes_identical_to_inline(spec_file, reference, tmp_path):
    res = run_sweep(spec_file, tmp_path, engine=LocalEngine(2), progress=False, report=False)
    assert res.complete and res.ran == N_SCENES
    assert _identity(res.rows) == _identity(reference.rows)
    assert len({r["worker"] for r in res.rows}) == 2  # both processes took part


def test_dask_localcluster_identical_to_local(spec_file, reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    from toolkit.execution.engine import DaskEngine

    # in-process workers (no network at all); two threads: the per-thread caches are exercised
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        res = run_sweep(spec_file, tmp_path / "client", engine=DaskEngine(client), progress=False, report=False)
        # the --scheduler path: an address, connected (and closed) by the engine itself
        by_address = run_sweep(spec_file, tmp_path / "address", engine=make_engine(scheduler=cluster.scheduler_address),
                               progress=False, report=False)
    assert res.complete and res.ran == N_SCENES and res.engine == "dask"
    assert _identity(res.rows) == _identity(reference.rows)
    assert by_address.complete and _identity(by_address.rows) == _identity(reference.rows)


def test_dask_engine_rejects_bad_address():
    pytest.importorskip("distributed")
    from toolkit.execution.engine import DaskEngine

    with pytest.raises(ValueError, match="tcp://host:8786.*'localhost'"):
        DaskEngine("localhost")


# ----------------------------------------------------------------------------- resume


def test_limit_then_resume_computes_only_what_is_missing(spec_file, reference, tmp_path):
    first = run_sweep(spec_file, tmp_path, engine=InlineEngine(), limit=5, progress=False, report=False)
    assert first.ran == 5 and not first.complete and len(first.rows) == 5
    stamps = ResultStore(tmp_path).index()  # scene id -> storage sequence number
    assert len(stamps) == 5
    second = run_sweep(spec_file, tmp_path, engine=InlineEngine(), progress=False, report=False)
    assert second.skipped == 5 and second.ran == N_SCENES - 5 and second.complete
    after = ResultStore(tmp_path).index()
    for sid, stamp in stamps.items():  # finished scenes are never recomputed or rewritten
        assert after[sid] == stamp
    assert _identity(second.rows) == _identity(reference.rows)
    third = run_sweep(spec_file, tmp_path, engine=InlineEngine(), progress=False, report=False)
    assert third.ran == 0 and third.skipped == N_SCENES and third.duplicates == 0
    ids = [r["scene_id"] for r in read_table(third.table)]
    assert len(ids) == len(set(ids)) == N_SCENES


def test_store_never_writes_a_duplicate(tmp_path):
    store = ResultStore(tmp_path)
    assert store.put({"scene_id": "a-1", "x": 1.0})
    assert not store.put({"scene_id": "a-1", "x": 2.0})
    assert store.duplicates == 1
    assert ResultStore(tmp_path).rows() == [{"scene_id": "a-1", "x": 1.0}]  # the first one stays
    assert not ResultStore(tmp_path).put({"scene_id": "a-1", "x": 3.0})  # also across restarts
    with pytest.raises(ValueError, match="scene_id, got None"):
        store.put({"x": 1})


def test_dying_worker_loses_only_in_flight_scenes(spec_file, reference, tmp_path, monkeypatch):
    from _sweep_helpers import counting_task

    faults = tmp_path / "faults"
    faults.mkdir()
    victim = reference.plan.ids[4]
    (faults / f"die-{victim}").write_text("")
    monkeypatch.setenv(FAULTS_ENV, str(faults))
    engine = LocalEngine(2)
    res = run_sweep(spec_file, tmp_path / "out", engine=engine, task=counting_task, progress=False, report=False)
    assert engine.restarts == 1
    assert res.complete and not res.errors and res.duplicates == 0
    assert _identity(res.rows) == _identity(reference.rows)
    calls = [f.name.split(".")[0] for f in (faults / "calls").iterdir()]
    assert calls.count(victim) == 2  # it died once and was retried
    extra = len(calls) - N_SCENES
    assert 1 <= extra <= 2 * 2  # only the jobs in flight (2 per worker) were run again


def test_raising_scene_is_reported_and_retried_next_run(spec_file, tmp_path):
    from _sweep_helpers import raising_task

    res = run_sweep(spec_file, tmp_path, engine=InlineEngine(), task=raising_task, progress=False, report=False)
    bad = [j["id"] for j in res.plan.jobs if j["columns"]["point"] == 1]
    assert sorted(res.errors) == sorted(bad) and not res.complete
    assert all(e["type"] == "RuntimeError" and "injected bug" in e["message"] for e in res.errors.values())
    assert json.loads((tmp_path / "errors.json").read_text())[bad[0]]["type"] == "RuntimeError"
    again = run_sweep(spec_file, tmp_path, engine=InlineEngine(), progress=False, report=False)
    assert again.ran == len(bad) and again.complete and not (tmp_path / "errors.json").exists()


def _stored(db: Path) -> int:
    """Rows committed in a store's database, read without writing to it (0 before it exists)."""
    import sqlite3

    if not db.is_file():
        return 0
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as con:
            return con.execute("SELECT count(*) FROM rows").fetchone()[0]
    except sqlite3.OperationalError:  # created but its tables not yet
        return 0


def test_killed_sweep_restarts_where_it_stopped(spec_file, tmp_path):
    """A real SIGKILL of the command, then the same command again."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "toolkit.cli", "sweep", str(spec_file), "--jobs", "0", "--out", str(out), "--quiet", "--no-report"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    db = out / "results.sqlite"
    while time.monotonic() < deadline and proc.poll() is None:
        if _stored(db) >= 3:
            break
        time.sleep(0.02)  # polling the store (no event to wait on across processes)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    before = ResultStore(out).index()
    assert 3 <= len(before) < N_SCENES, "the sweep finished before it could be killed"
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"computed {N_SCENES - len(before)}, already stored {len(before)}" in done.stdout
    after = ResultStore(out).index()
    for sid, stamp in before.items():  # never recomputed or rewritten
        assert after[sid] == stamp
    ids = [r["scene_id"] for r in read_table(out / "results.parquet" if (out / "results.parquet").exists() else out / "results.csv")]
    assert len(ids) == len(set(ids)) == N_SCENES


def test_a_second_sweep_into_a_busy_folder_stops_before_writing(spec_file, tmp_path):
    out = tmp_path / "out"
    with folder_lock(out):
        with pytest.raises(FolderBusy, match="sweep into another folder"):
            run_sweep(spec_file, out, engine=InlineEngine(), progress=False)
    assert sorted(p.name for p in out.iterdir()) == [".lock"]


# ----------------------------------------------------------------------------- outputs


def test_failures_are_rows_with_their_reason(tmp_path):
    spec = tmp_path / "fail.toml"
    spec.write_text(SPEC.replace('"sensor.noise_mm" = [0.0, 0.02]', '"sensor.min_points" = [5, 500]')
                    .replace('path = "builtin:ellipsoid"\nname = "egg"', 'path = "builtin:torus"'), encoding="utf-8")
    res = run_sweep(spec, tmp_path / "out", engine=InlineEngine(), progress=False, report=False)
    failed = [r for r in res.rows if r["status"] == "failed"]
    assert len(failed) == N_SCENES // 2 and all(r["setting"] == "min_points=500" for r in failed)
    assert {r["reason"] for r in failed} == {"CurveTooShort"}
    assert all("fewer than 500" in r["message"] or "500" in r["message"] for r in failed)
    assert all(r["true_k1"] is not None and r.get("est_k1") is None for r in failed)  # truth kept, no estimate


def test_csv_fallback_without_pyarrow(reference, tmp_path, monkeypatch):
    rows = reference.rows  # read back from the Parquet table before pyarrow goes
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow now raises ImportError
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    path = write_table(rows, tmp_path / "results")
    assert path.suffix == ".csv"
    back = read_table(path)
    assert [r["scene_id"] for r in back] == [r["scene_id"] for r in rows]
    for a, b in zip(back, rows):
        assert a["est_k1"] == b["est_k1"]  # repr round trip
        assert a["status"] == b["status"]
    with pytest.raises(ValueError, match="needs pyarrow"):
        write_table(rows, tmp_path / "r2", fmt="parquet")


def test_report_is_self_contained_and_lists_worst_cases(reference):
    index = reference.report
    html = index.read_text(encoding="utf-8")
    assert html.count("<img") == 4  # distributions, error map, histograms (a small sweep), error vs geometry
    assert all(src.startswith("data:image/png;base64,") for src in re.findall(r'src="([^"]+)"', html))
    md = (index.parent / "report.md").read_text(encoding="utf-8")
    assert "## Worst cases" in md and "touchpatch run " in md
    worst = [line for line in md.splitlines() if line.startswith("|") and "touchpatch run" in line]
    scene_file = re.search(r"touchpatch run (\S+\.toml)", worst[0]).group(1)
    assert Path(scene_file).is_file()
    quant = (index.parent / "tables" / "quantiles.csv").read_text().splitlines()
    assert len(quant) == 1 + 2 * 2  # header + meshes x settings


def test_dask_worker_that_dies_is_replaced_and_its_scene_retried(spec_file, reference, tmp_path, monkeypatch):
    """A real worker process (loopback LocalCluster with a nanny) killed mid-scene."""
    distributed = pytest.importorskip("distributed")
    from _sweep_helpers import counting_task
    from toolkit.execution.engine import DaskEngine

    faults = tmp_path / "faults"
    faults.mkdir()
    victim = reference.plan.ids[2]
    (faults / f"die-{victim}").write_text("")
    monkeypatch.setenv(FAULTS_ENV, str(faults))
    tests_dir = str(Path(__file__).resolve().parent)  # the workers import _sweep_helpers
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([tests_dir, os.environ.get("PYTHONPATH", "")]))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        res = run_sweep(spec_file, tmp_path / "out", engine=DaskEngine(client), task=counting_task,
                        progress=False, report=False)
    assert res.complete and not res.errors and res.duplicates == 0
    assert _identity(res.rows) == _identity(reference.rows)
    calls = [f.name.split(".")[0] for f in (faults / "calls").iterdir()]
    assert calls.count(victim) == 2
    assert len({f.name.split(".")[1] for f in (faults / "calls").iterdir()}) == 2  # a new worker process took over


def test_cli_registers_sweep_and_reports_bad_specs(tmp_path, capsys, spec_file):
    import argparse

    from toolkit.sweep.cli import add_cli

    parser = argparse.ArgumentParser(prog="touchpatch")
    add_cli(parser.add_subparsers(dest="command", required=True))
    bad = tmp_path / "bad.toml"
    bad.write_text(SPEC.replace("per_mesh = 3", "per_mesh = -2"), encoding="utf-8")
    args = parser.parse_args(["sweep", str(bad), "--jobs", "0", "--out", str(tmp_path / "o")])
    assert args.func(args) == 2
    assert "points.per_mesh must be an integer >= 1, got -2" in capsys.readouterr().err
    args = parser.parse_args(["sweep", str(spec_file), "--jobs", "0", "--out", str(tmp_path / "o"), "--limit", "2",
                              "--quiet", "--format", "csv", "--no-report"])
    assert args.func(args) == 3  # incomplete (tests/test_sweep_cli.py: every exit status)
    out = capsys.readouterr().out
    assert "computed 2, already stored 0" in out and "incomplete: 10 scenes left" in out
    assert (tmp_path / "o" / "results.csv").is_file() and not (tmp_path / "o" / "report").exists()


def test_meshes_and_scenes_are_built_once_per_worker(spec_file, tmp_path):
    from toolkit.sweep.worker import clear_worker_cache, worker_cache

    clear_worker_cache()
    cache = worker_cache()
    before = cache.loads
    res = run_sweep(spec_file, tmp_path, engine=InlineEngine(), progress=False, report=False)
    assert res.ran == N_SCENES
    assert cache.loads - before == 2  # two meshes, twelve scenes
    scenes = sum(len(sensors) for _, sensors in cache.meshes.values())
    assert scenes <= 4  # one ray-casting scene per ~50 mm cell touched, not one per scene


def test_error_in_own_standard_errors(reference):
    for r in reference.rows:
        expect = max(abs(r["err_k1"]) / r["est_k1_std"], abs(r["err_k2"]) / r["est_k2_std"])
        assert r["err_sigmas"] == pytest.approx(expect)
    quant = (reference.report.parent / "tables" / "quantiles.csv").read_text().splitlines()
    assert "beyond_3_sigma" in quant[0]


def test_status_follows_the_verdict(reference):
    from toolkit.verdict import OUTCOMES

    for r in reference.rows:
        assert r["verdict"] in OUTCOMES and r["verdict_truth"] == "exact", r["scene_id"]
        assert (r["status"] == "wrong") == (r["verdict"] == "FAILURE"), r["scene_id"]
        if r["status"] == "ok":
            assert r["verdict"] == "accurate" and r["reason"] == "", r["scene_id"]
        if r["verdict"] in ("flagged", "overconfident"):
            assert r["status"] == "flagged" and {"outside_tolerance", "overconfident"} & set(r["reason"].split(";"))
    status = (reference.report.parent / "tables" / "status.csv").read_text().splitlines()
    assert all(k in status[0] for k in ("ok", "flagged", "wrong", "failed", "verdicts"))
    md = (reference.report.parent / "report.md").read_text(encoding="utf-8")
    assert "AND its error is within 3 times the uncertainty" in md
