"""The resumable parallel runner: results per task on disk, restarts skip finished work."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toolkit import runner
from toolkit.runner import FolderBusy, Task, folder_lock, jsonable, load_results, run_tasks

HERE = __name__  # this module, importable by spawned workers (pytest puts tests/ on sys.path)


def square(x: float) -> dict:
    return {"x": x, "y": x * x, "arr": np.arange(3) * x}


def fail(message: str) -> dict:
    raise ValueError(message)


def interrupt() -> dict:
    raise KeyboardInterrupt


def not_a_dict() -> list:
    return [1, 2]


def log_start(log: str, key: str) -> dict:
    with open(log, "a", encoding="utf-8") as f:  # one short line per task, appended
        f.write(key + "\n")
    return {"key": key}


def _tasks(n: int) -> list[Task]:
    return [Task(f"sq-{i}", f"{HERE}:square", {"x": float(i)}) for i in range(n)]


def test_results_are_written_per_task_and_restart_skips_them(tmp_path):
    out = run_tasks(_tasks(4), tmp_path, inline=True, progress=False)
    assert (out.ran, out.skipped) == (4, 0)
    assert sorted(p.name for p in tmp_path.glob("*.json")) == [f"sq-{i}.json" for i in range(4)]
    assert json.loads((tmp_path / "sq-3.json").read_text())["y"] == 9.0
    again = run_tasks(_tasks(6), tmp_path, inline=True, progress=False)
    assert (again.ran, again.skipped) == (2, 4)
    assert [again.results[f"sq-{i}"]["y"] for i in range(6)] == [float(i * i) for i in range(6)]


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

    class Recording(runner.ProcessPoolExecutor):
        def submit(self, fn, task, *args, **kw):
            submitted.append(task.key)
            return super().submit(fn, task, *args, **kw)

    monkeypatch.setattr(runner, "ProcessPoolExecutor", Recording)
    out = run_tasks(tasks, tmp_path / "two", jobs=2, progress=False)
    assert submitted == keys and sorted(out.results) == sorted(keys)


def test_damaged_result_file_counts_as_unfinished(tmp_path):
    run_tasks(_tasks(2), tmp_path, inline=True, progress=False)
    (tmp_path / "sq-1.json").write_text("{truncated")
    out = run_tasks(_tasks(2), tmp_path, inline=True, progress=False)
    assert out.ran == 1 and out.results["sq-1"]["y"] == 1.0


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
    holder = ("import sys, time; from toolkit.runner import folder_lock\n"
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
