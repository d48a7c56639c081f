"""The engines under faults: batches, workers killed on Dask and locally, a Dask scheduler that
dies, a local run killed by SIGKILL or interrupted by Ctrl-C (no orphans, no worker traceback)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from _sweep_helpers import ENV as FAULTS_ENV
from _sweep_helpers import echo_task
from toolkit.execution.engine import BatchSizer, EngineLost, InlineEngine, LocalEngine, Outcome

ROOT = Path(__file__).resolve().parents[1]
TESTS = str(Path(__file__).resolve().parent)
PY = sys.executable


def _jobs(n: int, sleep: float = 0.0) -> list[dict]:
    return [{"id": f"j{i:03d}", "x": i, "sleep": sleep} for i in range(n)]


def _rows(outcomes: list[Outcome]) -> dict[str, dict]:
    rows = {o.job["id"]: o.row for o in outcomes if o.row is not None}
    assert len(rows) == len([o for o in outcomes if o.row is not None])  # each id once
    return rows


@pytest.fixture()
def faults(tmp_path, monkeypatch):
    """The fault folder of :mod:`_sweep_helpers`, importable by spawned and Dask workers."""
    folder = tmp_path / "faults"
    folder.mkdir()
    monkeypatch.setenv(FAULTS_ENV, str(folder))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([TESTS, str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return folder


def _calls(folder: Path, job_id: str) -> int:
    return len(list((folder / "calls").glob(f"{job_id}.*")))


def _gone(pid: int) -> bool:
    """The process has ended (or is a zombie waiting for a parent to reap it)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (Linux ``/proc``)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _wait_for(cond, timeout: float, step: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step)
    return cond()


REFERENCE = {j["id"]: {"scene_id": j["id"], "y": float(j["x"]) ** 2} for j in _jobs(40)}


# ----------------------------------------------------------------------------- batches


def test_batch_sizer_fixed_automatic_and_balanced():
    assert BatchSizer(5).next(1000, 4) == 5
    auto = BatchSizer(None, seconds=1.0, most=100)
    assert auto.next(1000, 4) == 1  # nothing timed yet
    auto.record(10, 0.5)  # 50 ms a job: 20 jobs make a second
    assert auto.next(1000, 4) == 20
    assert auto.next(12, 4) == 3  # an even share of what is left
    auto.record(1000, 0.0)
    assert auto.next(10**6, 4) == 100  # capped
    with pytest.raises(ValueError, match="batch_size must be an integer >= 1 or None"):
        BatchSizer(0)


@pytest.mark.parametrize("batch_size", [1, 3, None])
def test_local_batches_give_one_outcome_per_job(batch_size):
    jobs = _jobs(10)
    out = list(LocalEngine(2, batch_size=batch_size).run(echo_task, jobs))
    assert sorted(o.job["id"] for o in out) == [j["id"] for j in jobs]
    assert _rows(out) == {k: REFERENCE[k] for k in _rows(out)} and len(_rows(out)) == 10


def test_local_batch_lost_with_its_worker_runs_its_jobs_alone(faults):
    jobs = _jobs(8)
    (faults / "die-j002").write_text("")  # dies once: retried alone, then fine
    (faults / "always-die-j005").write_text("")  # dies every time: its own failure
    engine = LocalEngine(1, batch_size=4)
    out = list(engine.run(echo_task, jobs))
    assert sorted(o.job["id"] for o in out) == [j["id"] for j in jobs]
    errors = {o.job["id"]: o for o in out if o.error is not None}
    assert list(errors) == ["j005"] and errors["j005"].error["type"] == "WorkerDied"
    # three submissions; its first batch may have been lost beside j002 before j005 started
    assert errors["j005"].attempts == 3 and 2 <= _calls(faults, "j005") <= 3
    # every other job completes, also those lost beside j005 (they end with a run isolated)
    assert _rows(out) == {k: v for k, v in REFERENCE.items() if k in {j["id"] for j in jobs} - {"j005"}}
    assert _calls(faults, "j002") == 2


# ----------------------------------------------------------------------------- Dask: killed workers


@pytest.fixture()
def process_cluster(faults):
    """A loopback LocalCluster of one single-threaded worker process (with a nanny, which
    replaces it when it dies), failing a task at the first death that hits it. One task at a
    time on the worker (worker-saturation 1): Dask counts a death against every task assigned
    to the worker, so with more assigned the job beside the killer would fail too."""
    distributed = pytest.importorskip("distributed")
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0}):
        with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address=None) as cluster, distributed.Client(cluster) as client:
            yield client


@pytest.mark.parametrize("batch_size", [1, 4])
def test_dask_job_that_kills_its_worker_is_its_own_failure(process_cluster, faults, batch_size):
    """Fault 3: the erred future's (type, exc, tb) result broke the engine ('too many values
    to unpack'); now the job ends as a KilledWorker error and the run completes."""
    from toolkit.execution.engine import DaskEngine

    jobs = _jobs(6)
    (faults / "always-die-j001").write_text("")
    out = list(DaskEngine(process_cluster, batch_size=batch_size).run(echo_task, jobs))
    assert sorted(o.job["id"] for o in out) == [j["id"] for j in jobs]
    errors = {o.job["id"]: o.error for o in out if o.error is not None}
    assert list(errors) == ["j001"] and errors["j001"]["type"] == "KilledWorker"
    assert _rows(out) == {k: REFERENCE[k] for k in ("j000", "j002", "j003", "j004", "j005")}


def test_dask_worker_killed_mid_run_gives_the_clean_results(faults):
    """A worker process SIGKILLed once while batches run: the nanny replaces it, Dask reruns
    its tasks, and every job ends once with the clean run's row."""
    distributed = pytest.importorskip("distributed")
    from toolkit.execution.engine import DaskEngine

    jobs = _jobs(40, sleep=0.05)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        pids = client.run(os.getpid)
        engine = DaskEngine(client)
        out = []
        for o in engine.run(echo_task, jobs):
            out.append(o)
            if len(out) == 6:
                os.kill(next(iter(pids.values())), signal.SIGKILL)
    assert sorted(o.job["id"] for o in out) == [j["id"] for j in jobs]
    assert not [o for o in out if o.error is not None]
    assert _rows(out) == REFERENCE
    assert engine.tasks < len(jobs)  # batched
    victim_pid = next(iter(pids.values()))
    assert _gone(victim_pid)


def test_dask_keeps_a_bounded_number_of_tasks_and_cancels_them_when_closed():
    """At most in_flight tasks per worker thread on the scheduler whatever the number of jobs
    (all were submitted up front before); closing the generator early releases them all."""
    distributed = pytest.importorskip("distributed")
    from toolkit.execution.engine import DaskEngine

    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as client:
        gen = DaskEngine(client, batch_size=1).run(echo_task, _jobs(30, sleep=0.1))
        seen = []
        for o in gen:
            seen.append(len(cluster.scheduler.tasks))
            if len(seen) == 10:
                break
        assert max(seen) <= 2 * 2, seen
        gen.close()
        assert _wait_for(lambda: not cluster.scheduler.tasks, 5.0), list(cluster.scheduler.tasks)


# ----------------------------------------------------------------------------- Dask: lost scheduler


def _start_scheduler(tmp_path: Path) -> tuple[subprocess.Popen, str]:
    import json

    file = tmp_path / "scheduler.json"
    proc = subprocess.Popen([PY, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                             "--no-dashboard", "--scheduler-file", str(file)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert _wait_for(lambda: file.is_file() and file.stat().st_size > 0, 60), "the scheduler did not start"
    time.sleep(0.2)  # the file is written in one go; let a partial write finish
    return proc, json.loads(file.read_text())["address"]


@pytest.mark.parametrize("own_client", [True, False])
def test_dask_scheduler_that_dies_raises_engine_lost_in_bounded_time(tmp_path, faults, own_client):
    """Fault 4: the run hung forever when the scheduler died. Now EngineLost arrives within
    the client's reconnection timeout (the engine's own client) or ``lost_timeout_s`` (a
    client passed in), with every outcome yielded before it standing."""
    distributed = pytest.importorskip("distributed")
    from toolkit.execution.engine import DaskEngine

    sched, address = _start_scheduler(tmp_path)
    worker = subprocess.Popen([PY, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--no-nanny",
                               "--no-dashboard", "--death-timeout", "20"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    client = None
    try:
        if own_client:
            engine, bound = DaskEngine(address, timeout_s=5.0, batch_size=1), 5.0
        else:
            client = distributed.Client(address, timeout=120)  # would try to reconnect for 2 minutes
            engine, bound = DaskEngine(client, lost_timeout_s=4.0, batch_size=1), 4.0
        gen = engine.run(echo_task, _jobs(40, sleep=0.3))
        before = [next(gen) for _ in range(3)]
        sched.send_signal(signal.SIGKILL)
        sched.wait(10)
        killed = time.monotonic()
        after: list = []
        caught: list = []

        def drain() -> None:
            try:
                for o in gen:
                    after.append(o)
            except BaseException as err:  # noqa: BLE001 - examined below
                caught.append(err)

        t = threading.Thread(target=drain, daemon=True)
        t.start()
        t.join(bound + 25)
        waited = time.monotonic() - killed
        assert not t.is_alive(), f"still waiting {waited:.0f} s after the scheduler died"
        assert caught and isinstance(caught[0], EngineLost), caught
        assert "lost the Dask scheduler at tcp://127.0.0.1:" in str(caught[0])
        assert waited < bound + 10
        assert all(o.row == REFERENCE[o.job["id"]] for o in before + after)
        assert len(before + after) < 40
    finally:
        for p in (sched, worker):
            if p.poll() is None:
                p.kill()
                p.wait(10)
        if client is not None:
            client.close(timeout=2)


def test_dask_unreachable_scheduler_is_engine_lost():
    pytest.importorskip("distributed")
    from toolkit.execution.engine import DaskEngine

    with pytest.raises(EngineLost, match=r"cannot reach the Dask scheduler at tcp://127.0.0.1:9 within 2 s"):
        next(DaskEngine("tcp://127.0.0.1:9", timeout_s=2).run(echo_task, _jobs(1)))
    with pytest.raises(ValueError, match="lost_timeout_s must be a number of seconds > 0, got 0"):
        DaskEngine("tcp://127.0.0.1:9", lost_timeout_s=0)


# ----------------------------------------------------------------------------- local: orphans, Ctrl-C

RUNNER = textwrap.dedent("""
    import sys
    sys.path[:0] = [{tests!r}, {root!r}]
    from _sweep_helpers import echo_task
    from toolkit.execution.engine import LocalEngine
    jobs = [{{"id": f"j{{i}}", "x": i, "sleep": s}} for i, s in enumerate({sleeps!r})]
    try:
        for o in LocalEngine(2).run(echo_task, jobs):
            print("outcome", o.job["id"], flush=True)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(130)
""")


def _pids(faults: Path, n: int, timeout: float = 60) -> list[int]:
    assert _wait_for(lambda: len(list((faults / "pids").glob("*"))) >= n if (faults / "pids").is_dir() else False,
                     timeout), "the workers did not start"
    return [int(p.name) for p in (faults / "pids").iterdir()]


def _kill_all(faults: Path) -> None:
    """Clean up after a failing test: kill any worker still running."""
    for f in (faults / "pids").glob("*") if (faults / "pids").is_dir() else []:
        if not _gone(int(f.name)):
            os.kill(int(f.name), signal.SIGKILL)


def test_sigkilled_local_run_leaves_no_worker_behind(faults):
    """Fault 5: workers of a SIGKILLed run kept running (6 minutes later). They now die with
    their parent."""
    script = RUNNER.format(tests=TESTS, root=str(ROOT), sleeps=[60.0, 60.0, 60.0])
    proc = subprocess.Popen([PY, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        workers = _pids(faults, 2)
        assert len(workers) == 2 and proc.pid not in workers
        pids = _children(proc.pid)  # the workers and multiprocessing's resource tracker
        assert set(workers) <= set(pids)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        assert _wait_for(lambda: all(_gone(p) for p in pids), 5.0), [p for p in pids if not _gone(p)]
    finally:
        if proc.poll() is None:
            proc.kill()
        _kill_all(faults)


def test_ctrl_c_stops_local_workers_without_a_worker_traceback(faults):
    """SIGINT to the whole process group (a terminal's Ctrl-C): the parent stops at once,
    its workers go, and no worker prints a KeyboardInterrupt traceback."""
    # one worker sleeps in its job, the other waits idle for work: both must ignore SIGINT
    script = RUNNER.format(tests=TESTS, root=str(ROOT), sleeps=[0.0, 60.0])
    proc = subprocess.Popen([PY, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        assert _wait_for(lambda: len(list((faults / "calls").glob("j1.*"))) == 1, 60)
        time.sleep(0.5)  # the other worker is up and waiting for a job
        pids = _children(proc.pid)
        assert len(pids) >= 2  # two workers (and the resource tracker)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=15)
        assert proc.returncode == 130 and "interrupted" in out
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
        assert _wait_for(lambda: all(_gone(p) for p in pids), 5.0)
    finally:
        if proc.poll() is None:
            proc.kill()
        _kill_all(faults)


def test_closing_the_generator_early_stops_running_jobs(faults):
    """A limit or an interrupt closes the generator: running jobs are not waited for."""
    jobs = [{"id": "quick", "x": 1, "sleep": 0.0}] + _jobs(3, sleep=60.0)
    gen = LocalEngine(2).run(echo_task, jobs)
    first = next(gen)
    assert first.job["id"] == "quick"
    pids = _pids(faults, 2)
    t0 = time.monotonic()
    gen.close()
    assert time.monotonic() - t0 < 10.0
    assert _wait_for(lambda: all(_gone(p) for p in pids), 5.0)


def test_inline_engine_runs_in_order():
    out = list(InlineEngine().run(echo_task, _jobs(5)))
    assert [o.job["id"] for o in out] == [j["id"] for j in _jobs(5)]
    assert _rows(out) == {k: REFERENCE[k] for k in _rows(out)}


def test_inline_engine_runs_its_jobs_with_one_thread_per_library():
    # like the local workers (WORKER_ENV): every BLAS and OpenMP pool at one thread inside a
    # job, whatever the caller set, and the caller's limits back afterwards
    from threadpoolctl import threadpool_info, threadpool_limits

    def pools() -> dict[str, int]:
        return {d["filepath"]: d["num_threads"] for d in threadpool_info()}

    seen = []

    def task(job: dict) -> dict:
        seen.append(pools())
        return {"x": job["x"]}

    with threadpool_limits(2):
        before = pools()
        out = list(InlineEngine().run(task, _jobs(2)))
        after = pools()
    assert before and set(before.values()) == {2} and after == before
    assert seen == [dict.fromkeys(before, 1)] * 2 and [o.row for o in out] == [{"x": 0}, {"x": 1}]
