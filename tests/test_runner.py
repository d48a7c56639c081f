"""The resumable parallel runner: results per task in the sweeps' store, restarts skip
finished work, damaged and stale records run again."""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toolkit.execution import engine as sweep_engine
from toolkit.execution.tasks import FolderBusy, Task, folder_lock, jsonable, load_results, run_tasks, task_store

HERE = __name__  # this module, importable by spawned workers (pytest puts tests/ on sys.path)


def square(x: float) -> dict:
    return {"x": x, "y": x * x, "arr": np.arange(3) * x}


def fail(message: str) -> dict:
    raise ValueError(message)


def interrupt() -> dict:
    raise KeyboardInterrupt


def die() -> dict:
    os._exit(17)  # the worker process dies (no cleanup, like a kill -9)


def not_a_dict() -> list:
    return [1, 2]


def log_start(log: str, key: str) -> dict:
    with open(log, "a", encoding="utf-8") as f:  # one short line per task, appended
        f.write(key + "\n")
    return {"key": key}


def own_key(key: str) -> dict:
    return {"task_key": key}


def _tasks(n: int) -> list[Task]:
    return [Task(f"sq-{i}", f"{HERE}:square", {"x": float(i)}) for i in range(n)]


def test_results_are_stored_per_task_and_restart_skips_them(tmp_path, capsys):
    from toolkit.execution import store as sweep_store

    out = run_tasks(_tasks(4), tmp_path, inline=True, progress=False)
    assert (out.ran, out.skipped, out.damaged, out.stale) == (4, 0, [], 0)
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == ["results.sqlite",
                                                                                       "results.sqlite.closed"]
    assert load_results(tmp_path)["sq-3"]["y"] == 9.0
    assert out.results["sq-3"]["task_key"] == "sq-3" and out.results["sq-3"]["task_wall_s"] >= 0
    assert sweep_store.main([str(tmp_path), "sq-3"]) == 0  # the documented way to print one record
    printed = json.loads(capsys.readouterr().out)
    assert printed["row"] == out.results["sq-3"] and printed["versions"] == sweep_store.result_versions()
    again = run_tasks(_tasks(6), tmp_path, inline=True, progress=False)
    assert (again.ran, again.skipped) == (2, 4)
    assert [again.results[f"sq-{i}"]["y"] for i in range(6)] == [float(i * i) for i in range(6)]


def test_old_folder_of_json_files_is_migrated(tmp_path):
    """A report folder of the older layout (``<key>.json`` per task, ``<key>.error.json``)
    moves into the store: its results are kept, stale (made by unknown versions), so run
    again unless reused."""
    old = {f"sq-{i}": {"x": float(i), "y": float(i * i), "arr": [0.0, i, 2.0 * i], "task_wall_s": 0.5}
           for i in range(3)}
    for key, result in old.items():
        (tmp_path / f"{key}.json").write_text(json.dumps(result))
    (tmp_path / "bad.error.json").write_text(json.dumps({"key": "bad", "type": "ValueError"}))
    reference = run_tasks(_tasks(4), tmp_path / "copy", inline=True, progress=False)  # a fresh folder, for comparison
    import shutil

    twin = tmp_path / "twin"
    shutil.copytree(tmp_path, twin, ignore=shutil.ignore_patterns("copy"))
    out = run_tasks(_tasks(4), tmp_path, inline=True, progress=False, reuse_stale=True)
    assert (out.ran, out.skipped, out.stale, out.damaged) == (1, 3, 3, [])
    assert {k: out.results[k] for k in old} == old  # migrated as they were
    assert not list(tmp_path.glob("sq-*.json")) and (tmp_path / "bad.error.json").is_file()
    assert set(load_results(tmp_path)) == {"sq-0", "sq-1", "sq-2", "sq-3"}
    # without reuse_stale they are recomputed (and then current)
    fresh = run_tasks(_tasks(4), twin, inline=True, progress=False)
    assert (fresh.ran, fresh.skipped, fresh.stale) == (4, 0, 3)
    assert {k: v["y"] for k, v in fresh.results.items()} == {k: v["y"] for k, v in reference.results.items()}
    assert run_tasks(_tasks(4), twin, inline=True, progress=False).stale == 0


def test_result_of_other_versions_is_stale_and_recomputed(tmp_path):
    """A result stored by another toolkit or library version was reused as if current."""
    run_tasks(_tasks(2), tmp_path, inline=True, progress=False)
    with task_store(tmp_path, versions={"toolkit": "0.0.1", "numpy": "1.0"}) as store:
        store.put({"x": 5.0, "y": -1.0, "task_wall_s": 0.0, "task_key": "sq-5"}, "sq-5")
    tasks = _tasks(2) + [Task("sq-5", f"{HERE}:square", {"x": 5.0})]
    reused = run_tasks(tasks, tmp_path, inline=True, progress=False, reuse_stale=True)
    assert (reused.ran, reused.stale, reused.results["sq-5"]["y"]) == (0, 1, -1.0)
    out = run_tasks(tasks, tmp_path, inline=True, progress=False)
    assert (out.ran, out.skipped, out.stale) == (1, 2, 1) and out.results["sq-5"]["y"] == 25.0
    again = run_tasks(tasks, tmp_path, inline=True, progress=False)
    assert (again.ran, again.stale) == (0, 0)


def test_interrupted_run_keeps_what_finished_and_continues(tmp_path):
    tasks = _tasks(2) + [Task("stop", f"{HERE}:interrupt")] + [Task("sq-9", f"{HERE}:square", {"x": 9.0})]
    with pytest.raises(KeyboardInterrupt):
        run_tasks(tasks, tmp_path, inline=True, progress=False)
    assert set(load_results(tmp_path)) == {"sq-0", "sq-1"}
    tasks[2] = Task("stop", f"{HERE}:square", {"x": 5.0})  # the cause of the interruption is gone
    out = run_tasks(tasks, tmp_path, inline=True, progress=False)
    assert (out.ran, out.skipped) == (2, 2)
    assert out.results["stop"]["y"] == 25.0


def test_failing_task_is_recorded_and_retried(tmp_path):
    tasks = [Task("bad", f"{HERE}:fail", {"message": "no contact on curve 2"}), *_tasks(1)]
    out = run_tasks(tasks, tmp_path, inline=True, progress=False)
    assert set(out.results) == {"sq-0"}
    err = json.loads((tmp_path / "bad.error.json").read_text())
    assert err["type"] == "ValueError" and err["message"] == "no contact on curve 2"
    assert out.errors["bad"]["message"] == "no contact on curve 2"
    again = run_tasks(tasks, tmp_path, inline=True, progress=False)
    assert again.ran == 1 and "bad" in again.errors  # retried, not taken as finished


def test_non_dict_result_is_an_error(tmp_path):
    out = run_tasks([Task("odd", f"{HERE}:not_a_dict")], tmp_path, inline=True, progress=False)
    assert "expected a dict" in out.errors["odd"]["message"]


def test_result_naming_another_task_is_an_error(tmp_path):
    out = run_tasks([Task("k-1", f"{HERE}:own_key", {"key": "k-2"}), Task("k-3", f"{HERE}:own_key", {"key": "k-3"})],
                    tmp_path, inline=True, progress=False)
    assert "returned task_key 'k-2' for task 'k-1'" in out.errors["k-1"]["message"]
    assert set(out.results) == {"k-3"}


def test_parallel_jobs_give_the_same_results(tmp_path):
    serial = run_tasks(_tasks(5), tmp_path / "a", inline=True, progress=False)
    parallel = run_tasks(_tasks(5), tmp_path / "b", jobs=2, progress=False)
    assert parallel.ran == 5
    for k in serial.results:
        assert parallel.results[k]["y"] == serial.results[k]["y"]
        assert parallel.results[k]["arr"] == serial.results[k]["arr"]


def test_tasks_start_in_the_order_given(tmp_path, monkeypatch):
    log = tmp_path / "starts.txt"
    keys = [f"t-{i}" for i in np.random.default_rng(3).permutation(8)]
    tasks = [Task(k, f"{HERE}:log_start", {"log": str(log), "key": k}) for k in keys]
    # one worker: the tasks run one after another, exactly in the order given
    run_tasks(tasks, tmp_path / "one", jobs=1, progress=False)
    assert log.read_text().split() == keys
    # several workers: they are handed to the pool in that order (its queue is first in, first
    # out; when each then logs depends on how the OS schedules the workers, so it is not tested)
    submitted = []

    class Recording(sweep_engine.ProcessPoolExecutor):
        def submit(self, fn, task_fn, batch, *args, **kw):  # the engine submits call_batch(task_fn, jobs)
            submitted.extend(job["id"] for job in batch)
            return super().submit(fn, task_fn, batch, *args, **kw)

    monkeypatch.setattr(sweep_engine, "ProcessPoolExecutor", Recording)
    out = run_tasks(tasks, tmp_path / "two", jobs=2, progress=False)
    assert submitted == keys and sorted(out.results) == sorted(keys)


def _set_record(folder: Path, key: str, text: str) -> None:
    """Put ``text`` as the stored record of ``key`` behind the store's back (a disk fault, a
    hand edit)."""
    db = sqlite3.connect(folder / "results.sqlite")
    with db:
        assert db.execute("UPDATE rows SET row = ? WHERE id = ?", (text, key)).rowcount == 1
    db.close()


DAMAGED = [
    ('{"x": 1.0, "y": 1.0, "task_wall_s": 0.1, "task_key": "sq-1"', "not JSON"),  # a truncated record
    ("[1, 2]", "not a row: a JSON list"),
    ("{}", "no task_wall_s"),
    ('{"x": 2.0, "y": 4.0, "task_wall_s": 0.1, "task_key": "sq-2"}', "task_key 'sq-2' is not the key 'sq-1'"),
]


@pytest.mark.parametrize(("text", "why"), DAMAGED, ids=["truncated", "list", "empty", "other-task"])
def test_damaged_result_record_is_moved_aside_reported_and_recomputed(tmp_path, text, why):
    """A damaged record was trusted when it parsed as JSON (``[1, 2]``, ``{}``, another task's
    result became the result); every one is now moved aside, reported and its task run again."""
    run_tasks(_tasks(3), tmp_path, inline=True, progress=False)
    _set_record(tmp_path, "sq-1", text)
    out = run_tasks(_tasks(3), tmp_path, inline=True, progress=False)
    assert (out.ran, out.skipped) == (1, 2)
    assert out.results["sq-1"]["y"] == 1.0 and out.results["sq-1"]["task_key"] == "sq-1"
    assert [(d.key, d.reason.startswith(why)) for d in out.damaged] == [("sq-1", True)], out.damaged
    db = sqlite3.connect(tmp_path / "results.sqlite")  # kept for inspection, never deleted
    assert db.execute("SELECT id, row FROM damaged").fetchall() == [("sq-1", text)]
    db.close()
    assert run_tasks(_tasks(3), tmp_path, inline=True, progress=False).ran == 0


@pytest.mark.parametrize(("text", "why"), [*DAMAGED[:3], ('{"x": 1.0, "y": 1.0}', "no task_wall_s")],
                         ids=["truncated", "list", "empty", "no-wall-time"])
def test_damaged_file_of_an_old_folder_is_moved_aside_and_recomputed(tmp_path, text, why):
    """An old folder's ``<key>.json`` that parses but is no result was taken as one."""
    run_tasks(_tasks(2), tmp_path / "old", inline=True, progress=False)
    for key in ("sq-0", "sq-1"):  # the older layout: one <key>.json per task
        (tmp_path / f"{key}.json").write_text(json.dumps(load_results(tmp_path / "old")[key]))
    (tmp_path / "sq-1.json").write_text(text)
    out = run_tasks(_tasks(2), tmp_path, inline=True, progress=False, reuse_stale=True)
    assert (out.ran, out.skipped) == (1, 1) and out.results["sq-1"]["y"] == 1.0
    assert [(d.key, d.reason.startswith(why)) for d in out.damaged] == [("sq-1", True)], out.damaged
    assert (tmp_path / "damaged" / "sq-1.json").read_text() == text


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"key": "a b", "func": "m:f"}, "task key"), ({"key": "ok", "func": "no_colon"}, "module:function")],
)
def test_bad_task_definitions_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Task(**kwargs)


def test_duplicate_keys_and_bad_jobs_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="unique"):
        run_tasks(_tasks(2) + _tasks(1), tmp_path, inline=True, progress=False)
    with pytest.raises(ValueError, match="jobs"):
        run_tasks(_tasks(1), tmp_path, jobs=0, progress=False)


def test_jsonable_makes_strict_json():
    value = {"a": np.float64(np.nan), "b": np.array([1.0, np.inf]), "c": (np.int64(3), np.bool_(True)), "d": math.inf}
    out = jsonable(value)
    assert out == {"a": None, "b": [1.0, None], "c": [3, True], "d": None}
    json.dumps(out, allow_nan=False)
    with pytest.raises(TypeError, match="cannot store"):
        jsonable({"x": object()})


def test_folder_lock_stops_a_second_run_and_names_the_holder(tmp_path):
    with folder_lock(tmp_path / "run"):
        with pytest.raises(FolderBusy, match=rf"in use by another run \(pid {os.getpid()} on .*\); try later"):
            with folder_lock(tmp_path / "run", "; try later"):
                pass
    with folder_lock(tmp_path / "run"):  # released on leaving
        pass


def test_folder_lock_of_a_killed_run_is_released(tmp_path):
    holder = ("import sys, time; from toolkit.execution.tasks import folder_lock\n"
              "with folder_lock(sys.argv[1]):\n    print('held', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", holder, str(tmp_path)], stdout=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(FolderBusy, match=f"pid {proc.pid} "):
            with folder_lock(tmp_path):
                pass
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    with folder_lock(tmp_path):  # nothing left to clean up
        pass


def test_worker_that_dies_is_the_task_error_not_a_crash(tmp_path):
    """A task that kills its worker process broke the whole run (BrokenProcessPool); it is now
    that task's error after the engine's attempts, and the other tasks finish."""
    tasks = [*_tasks(3), Task("dies", f"{HERE}:die")]
    out = run_tasks(tasks, tmp_path, jobs=2, progress=False)
    assert sorted(out.results) == ["sq-0", "sq-1", "sq-2"]
    assert out.errors["dies"]["type"] == "WorkerDied" and out.errors["dies"]["attempts"] == 3
    assert json.loads((tmp_path / "dies.error.json").read_text())["type"] == "WorkerDied"


def test_dask_engine_gives_the_local_results(tmp_path):
    distributed = pytest.importorskip("distributed")
    from toolkit.execution.engine import DaskEngine

    local = run_tasks(_tasks(4), tmp_path / "local", jobs=2, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as client:
        dask = run_tasks(_tasks(4), tmp_path / "dask", progress=False, engine=DaskEngine(client))
        layout = sorted(load_results(tmp_path / "dask"))
        # the --scheduler path: an address, connected and closed by the engine; resumes the folder
        again = run_tasks(_tasks(5), tmp_path / "dask", progress=False, engine=DaskEngine(cluster.scheduler_address))
    assert dask.ran == 4 and not dask.errors
    assert layout == sorted(load_results(tmp_path / "local"))
    for k, v in local.results.items():
        assert {n: x for n, x in dask.results[k].items() if n != "task_wall_s"} == \
            {n: x for n, x in v.items() if n != "task_wall_s"}
    assert (again.ran, again.skipped) == (1, 4) and again.results["sq-4"]["y"] == 16.0


def test_reproduce_takes_a_scheduler_and_rejects_a_bad_one(tmp_path, capsys):
    import argparse

    from toolkit.studies.run import add_cli

    parser = argparse.ArgumentParser(prog="touchpatch")
    add_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["reproduce", "--quick", "--scheduler", "localhost:8786", "--out", str(tmp_path / "r")])
    assert args.scheduler == "localhost:8786"
    assert args.func(args) == 2
    assert "--scheduler: scheduler address must look like 'tcp://host:8786', got 'localhost:8786'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_load_results_warns_of_a_damaged_record(tmp_path):
    run_tasks(_tasks(2), tmp_path, inline=True, progress=False)
    _set_record(tmp_path, "sq-0", "{}")
    with pytest.warns(UserWarning, match=r"1 damaged result record\(s\) moved aside .*row sq-0.*no task_wall_s"):
        assert set(load_results(tmp_path)) == {"sq-1"}
    assert run_tasks(_tasks(2), tmp_path, inline=True, progress=False).ran == 1
