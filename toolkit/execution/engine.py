"""Engines that run jobs: in this process, on local processes, or on a Dask cluster. One API.

An engine's :meth:`~Engine.run` takes a task function and jobs (dicts with a unique ``id``)
and yields one :class:`Outcome` per job as it finishes, in completion order. A job whose
function raises yields the error record (type, message, traceback) and the run carries on.
Sweeps (:mod:`toolkit.sweep`) and the studies (:func:`toolkit.execution.tasks.run_tasks`) both run
through these classes, so they share the fault handling below.

- :class:`InlineEngine`: in this process, one job after the other (debugging, tiny runs).
- :class:`LocalEngine`: ``concurrent.futures.ProcessPoolExecutor`` over spawned processes.
- :class:`DaskEngine`: ``dask.distributed.Client`` on a scheduler address
  (``tcp://host:8786``) or an existing client (a ``LocalCluster`` in the tests).

Batching and the in-flight bound
    The local and Dask engines hand jobs to workers in *batches*: one task runs several jobs
    one after the other (:func:`call_batch`) and yields one outcome per job when it ends. A
    batch size of ``None`` sizes batches from the jobs' measured mean time to about
    :data:`BATCH_SECONDS` of work (first tasks: one job each; at most :data:`MAX_BATCH`
    jobs, and never more than an even share of what is left, so the tail stays balanced).
    This keeps a Dask scheduler's cost per task (~3 ms) away from cheap scenes. At most
    ``in_flight`` tasks per worker thread (default :data:`IN_FLIGHT_PER_WORKER`) are
    submitted at a time; more are submitted as they complete, so the client and the
    scheduler hold a bounded number of tasks whatever the number of jobs, and a limit or
    Ctrl-C stops promptly. Defaults: Dask sizes batches automatically, the local engine
    runs one job per task unless told otherwise.

A worker that dies
    - Local: a dying process breaks the pool, and every job in flight (in any batch) is
      lost with it. The pool is rebuilt and those jobs submitted again *alone* (one job per
      task, side by side); a job lost again is then run *isolated*, the only task in the
      pool, so that a death there is certainly its own. A job ends as a ``WorkerDied`` error
      once its worker died while it ran isolated and it has had ``max_attempts`` (3)
      submissions (with the default: in a batch, alone, isolated); a job that was only
      beside the one that killed the worker always gets its isolated run and completes.
      Finished jobs are never lost or recomputed.
    - Dask: the scheduler itself reruns the tasks of a worker that dies; a task that was
      running at ``distributed.scheduler.allowed-failures`` + 1 deaths (default 3 + 1)
      fails with ``KilledWorker``. A *batch* that fails so (or with any other error of the
      task itself) is split: each of its jobs is submitted again alone, and a job alone that
      fails so yields that error (``KilledWorker``) as its outcome; the rest of the run goes
      on. A task cancelled under the engine (a scheduler restart) or whose result cannot be
      fetched is submitted again, up to ``max_attempts`` (3) times in all. Dask counts a death
      against every task *assigned* to the dying worker, so with the scheduler's
      ``worker-saturation`` above 1 a job beside the killer can rarely end as ``KilledWorker``
      too (a sweep runs it again at the next start).

Timeouts (Dask)
    Connecting: ``timeout_s`` (30 s), else :class:`EngineLost`. A scheduler that dies or
    cannot be reached mid-run: :class:`EngineLost` is raised at the latest
    ``lost_timeout_s`` (60 s) after the connection is lost, sooner when the client gives up
    reconnecting (its own ``timeout``; 30 s for the client the engine opens). Every outcome
    yielded before it stands; the jobs not yielded did not finish.

Stopping early and orphans
    Closing the generator early (a limit, ``KeyboardInterrupt``, ``GeneratorExit``) cancels
    what has not started: local worker processes are terminated (not waited for), Dask
    futures are cancelled. Local workers ignore SIGINT (the terminal's Ctrl-C goes to the
    whole process group; the parent handles it, so no worker prints a traceback), and die
    with their parent however it ends, even by SIGKILL: on Linux ``prctl(PR_SET_PDEATHSIG,
    SIGKILL)``, and everywhere a watchdog thread that exits the worker within
    :data:`PARENT_POLL_S` of its parent process changing (``os.getppid()``).

Workers keep meshes and ray-casting scenes between tasks (:mod:`toolkit.sweep.worker`).
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
import uuid
from collections import deque
from concurrent.futures import FIRST_COMPLETED, CancelledError, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Protocol, Sequence

from .threads import one_thread_each

TaskFn = Callable[[dict[str, Any]], dict[str, Any]]

#: Environment variable a worker process sets so that libraries inside one task use one thread
#: (the parallelism is across processes).
THREADS_ENV = "TOUCHPATCH_THREADS"

#: Environment of the worker processes: one thread per library, so that jobs run side by side
#: without oversubscribing the cores and their CPU times are comparable.
WORKER_ENV = {THREADS_ENV: "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: Tasks in flight per worker thread (enough to keep it busy, few enough that a dying worker
#: takes little with it and a limit stops promptly).
IN_FLIGHT_PER_WORKER = 2

#: Target compute time of one automatically sized batch, s.
BATCH_SECONDS = 1.0

#: Most jobs in one automatically sized batch.
MAX_BATCH = 1000

#: How often a local worker checks that its parent process is alive, s.
PARENT_POLL_S = 1.0

#: How often the Dask engine checks its connection while it waits, s.
_POLL_S = 0.1


class EngineLost(RuntimeError):
    """The engine can no longer run jobs (a Dask scheduler that died or cannot be reached).
    Every outcome yielded before it was raised stands; the jobs not yielded did not finish."""


@dataclass(frozen=True)
class Outcome:
    """What became of one job: ``row`` (the task's result) or ``error`` (a record with
    ``type``, ``message``, ``traceback``), and how many times this engine submitted it."""

    job: dict[str, Any]
    row: dict[str, Any] | None
    error: dict[str, Any] | None
    attempts: int = 1


def call(fn: TaskFn, job: dict[str, Any]) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """Run ``fn(job)`` and return ``(row, None)`` or ``(None, error record)``."""
    try:
        return fn(job), None
    except Exception as err:  # recorded; KeyboardInterrupt and SystemExit propagate
        return None, {"type": type(err).__name__, "message": str(err), "traceback": traceback.format_exc(limit=8)}


def call_batch(fn: TaskFn, jobs: Sequence[dict[str, Any]]) -> tuple[list[tuple[dict | None, dict | None]], float]:
    """Run ``fn`` on each job in turn (:func:`call`): ``([(row, error), ...], seconds)``, the
    results in the order of ``jobs`` and the batch's wall time, s."""
    t0 = time.perf_counter()
    results = [call(fn, job) for job in jobs]
    return results, time.perf_counter() - t0


class Engine(Protocol):
    """Runs jobs, yielding an :class:`Outcome` per job as it finishes."""

    name: str
    workers: int

    def run(self, fn: TaskFn, jobs: Sequence[dict[str, Any]]) -> Iterator[Outcome]:
        ...


class BatchSizer:
    """Jobs per task: ``size`` when given, else sized from the measured mean time per job to
    about ``seconds`` of work (one job per task until a first batch has been timed).

    Parameters
    ----------
    size : int, optional
        Fixed batch size, >= 1.
    seconds : float
        Target compute time of a batch, s.
    most : int
        Largest batch.
    """

    def __init__(self, size: int | None = None, seconds: float = BATCH_SECONDS, most: int = MAX_BATCH) -> None:
        self.size = _check_batch_size(size)
        self.seconds = float(seconds)
        self.most = int(most)
        self._jobs = 0
        self._time = 0.0

    def record(self, jobs: int, seconds: float) -> None:
        """A batch of ``jobs`` jobs took ``seconds``."""
        self._jobs += jobs
        self._time += max(0.0, seconds)

    def next(self, remaining: int, window: int) -> int:
        """Size of the next batch, with ``remaining`` jobs queued and ``window`` tasks in flight
        at most."""
        if self.size is not None:
            return self.size
        if not self._jobs:
            return 1
        mean = self._time / self._jobs
        n = self.most if mean <= 0 else int(self.seconds / mean)
        return max(1, min(n, self.most, math.ceil(remaining / max(1, window))))


def _check_batch_size(size: int | None) -> int | None:
    if size is not None and (not isinstance(size, int) or isinstance(size, bool) or size < 1):
        raise ValueError(f"batch_size must be an integer >= 1 or None (automatic), got {size!r}")
    return size


def _check_positive_int(name: str, value: Any) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return value


def _take(queue: deque, n: int) -> list[dict[str, Any]]:
    return [queue.popleft() for _ in range(min(n, len(queue)))]


class InlineEngine:
    """Every job in this process, in order, with the numerical libraries limited to one
    thread each like the local workers (:data:`WORKER_ENV`)."""

    name = "inline"
    workers = 1

    def run(self, fn: TaskFn, jobs: Sequence[dict[str, Any]]) -> Iterator[Outcome]:
        with one_thread_each():
            for job in jobs:
                row, err = call(fn, job)
                yield Outcome(job, row, err)


# ----------------------------------------------------------------------------- local processes


def _worker_init(parent_pid: int | None = None) -> None:
    """Initializer of a local worker process: one library thread, SIGINT ignored (the
    parent handles Ctrl-C), and death with the parent (see the module docstring)."""
    os.environ.update(WORKER_ENV)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if parent_pid is not None:
        die_with_parent(parent_pid)


def die_with_parent(parent_pid: int) -> None:
    """Make this process exit when process ``parent_pid`` (its parent) ends, however it ends.

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` (immediate). Everywhere: a daemon thread that
    polls ``os.getppid()`` every :data:`PARENT_POLL_S` s and exits the process (status 1) once
    the parent has gone (the process is then re-parented). PR_SET_PDEATHSIG fires when the
    parent *thread* that started this process ends; the engines start their workers from the
    thread that iterates them, which outlives the pool.
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            PR_SET_PDEATHSIG = 1
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl: the watchdog alone
            pass
    if os.getppid() != parent_pid:  # the parent died before this process got here
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="touchpatch-parent-watch", daemon=True).start()


@contextlib.contextmanager
def worker_environment() -> Iterator[None]:
    """Set :data:`WORKER_ENV` in this process while spawning workers (spawned children import
    numpy afresh with it), and restore the environment after."""
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _stop_pool(pool: ProcessPoolExecutor, grace_s: float = 5.0) -> None:
    """Shut ``pool`` down without waiting for running tasks: cancel the queued ones and
    terminate the worker processes (SIGTERM, then SIGKILL after ``grace_s``). The executor
    has no public handle on its processes before Python 3.14 (``terminate_workers``), hence
    ``_processes``."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.terminate()
    deadline = time.monotonic() + grace_s
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(1.0)


class LocalEngine:
    """Spawned local worker processes (see the module docstring).

    Parameters
    ----------
    jobs : int
        Worker processes, >= 1.
    max_attempts : int
        Submissions of a job, the last one isolated, before a dying worker counts as its error
        (``WorkerDied``).
    batch_size : int or None
        Jobs per task (default 1); ``None``: sized automatically (:class:`BatchSizer`).
    in_flight : int
        Tasks in flight per worker process.
    """

    name = "local"

    def __init__(self, jobs: int = 1, max_attempts: int = 3, *, batch_size: int | None = 1,
                 in_flight: int = IN_FLIGHT_PER_WORKER) -> None:
        self.workers = _check_positive_int("jobs", jobs)
        self.max_attempts = _check_positive_int("max_attempts", max_attempts)
        self.batch_size = _check_batch_size(batch_size)
        self.in_flight = _check_positive_int("in_flight", in_flight)
        self.restarts = 0

    def _pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, initializer=_worker_init, initargs=(os.getpid(),),
                                   mp_context=multiprocessing.get_context("spawn"))

    def run(self, fn: TaskFn, jobs: Sequence[dict[str, Any]]) -> Iterator[Outcome]:
        tiers: dict[str, deque] = {
            "queue": deque(jobs),  # not yet submitted: in batches
            "alone": deque(),  # lost once with a worker: one job per task, side by side
            "isolated": deque(),  # lost again: one job in the whole pool at a time, so a death is its own
        }
        attempts: dict[str, int] = {}
        window = self.workers * self.in_flight
        sizer = BatchSizer(self.batch_size)
        pending: dict[Future, tuple[list[dict[str, Any]], str]] = {}
        with worker_environment():
            pool = self._pool()
            try:
                while any(tiers.values()) or pending:
                    while any(tiers.values()) and len(pending) < (1 if tiers["isolated"] else window):
                        if tiers["isolated"]:
                            if pending:  # wait until the pool is empty
                                break
                            tier, batch = "isolated", [tiers["isolated"].popleft()]
                        elif tiers["alone"]:
                            tier, batch = "alone", [tiers["alone"].popleft()]
                        else:
                            tier, batch = "queue", _take(tiers["queue"], sizer.next(len(tiers["queue"]), window))
                        try:
                            fut = pool.submit(call_batch, fn, batch)
                        except BrokenProcessPool:
                            tiers[tier].extendleft(reversed(batch))
                            break
                        for job in batch:
                            attempts[job["id"]] = attempts.get(job["id"], 0) + 1
                        pending[fut] = (batch, tier)
                    if not pending:  # the pool broke before anything could be submitted
                        pool = self._restart(pool)
                        continue
                    done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
                    lost = []
                    for fut in done:
                        batch, tier = pending.pop(fut)
                        try:
                            results, seconds = fut.result()
                        except BrokenProcessPool:
                            lost.append((batch, tier))
                            continue
                        sizer.record(len(batch), seconds)
                        for job, (row, err) in zip(batch, results):
                            yield Outcome(job, row, err, attempts.pop(job["id"]))  # kept only while unfinished
                    if lost or getattr(pool, "_broken", False):
                        # a worker died: every task still in flight is lost with the pool
                        lost += list(pending.values())
                        pending.clear()
                        pool = self._restart(pool)
                        for batch, tier in lost:
                            for job in batch:
                                n = attempts[job["id"]]
                                if tier == "isolated" and n >= self.max_attempts:
                                    del attempts[job["id"]]
                                    yield Outcome(job, None, {
                                        "type": "WorkerDied",
                                        "message": f"its worker process died while it ran alone in the pool "
                                                   f"({n} attempts)",
                                        "traceback": "",
                                    }, n)
                                else:
                                    tiers["isolated" if tier != "queue" or n >= self.max_attempts else "alone"].append(job)
            finally:
                if pending:  # stopped early: do not wait for running tasks
                    _stop_pool(pool)
                else:
                    pool.shutdown(wait=True, cancel_futures=True)

    def _restart(self, pool: ProcessPoolExecutor) -> ProcessPoolExecutor:
        _stop_pool(pool)
        self.restarts += 1
        return self._pool()


# ----------------------------------------------------------------------------- Dask


class DaskEngine:
    """A Dask distributed cluster (see the module docstring).

    Parameters
    ----------
    scheduler : str or distributed.Client
        ``"tcp://host:8786"`` (connected on the first :meth:`run`, closed after it) or a
        client the caller owns.
    timeout_s : float
        Connection timeout, s (also how long the engine's own client tries to reconnect).
    lost_timeout_s : float
        Longest wait, s, with the scheduler unreachable before :class:`EngineLost`.
    batch_size : int or None
        Jobs per task; ``None`` (default): sized automatically (:class:`BatchSizer`).
    in_flight : int
        Tasks in flight per worker thread.
    max_attempts : int
        Times a job whose task is cancelled under the engine is submitted.
    """

    name = "dask"

    def __init__(self, scheduler: Any, timeout_s: float = 30.0, *, lost_timeout_s: float = 60.0,
                 batch_size: int | None = None, in_flight: int = IN_FLIGHT_PER_WORKER, max_attempts: int = 3) -> None:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise ValueError("--scheduler needs dask.distributed: pip install 'dask[distributed]'") from None
        if not isinstance(scheduler, str):
            from distributed import Client

            if not isinstance(scheduler, Client):
                raise ValueError(f"scheduler must be an address 'tcp://host:port' or a distributed.Client, got {scheduler!r}")
        elif "://" not in scheduler:
            raise ValueError(f"scheduler address must look like 'tcp://host:8786', got {scheduler!r}")
        for label, value in (("timeout_s", timeout_s), ("lost_timeout_s", lost_timeout_s)):
            if not isinstance(value, (int, float)) or not value > 0:
                raise ValueError(f"{label} must be a number of seconds > 0, got {value!r}")
        self.scheduler = scheduler
        self.timeout_s = float(timeout_s)
        self.lost_timeout_s = float(lost_timeout_s)
        self.batch_size = _check_batch_size(batch_size)
        self.in_flight = _check_positive_int("in_flight", in_flight)
        self.max_attempts = _check_positive_int("max_attempts", max_attempts)
        self.workers = 0
        self.tasks = 0  # tasks submitted by the last run (batches and single jobs)

    def _address(self, client: Any) -> str:
        return self.scheduler if isinstance(self.scheduler, str) else str(getattr(client.scheduler, "address", "?"))

    def _connect(self) -> Any:
        from distributed import Client

        if not isinstance(self.scheduler, str):
            return self.scheduler
        try:
            return Client(self.scheduler, timeout=self.timeout_s)
        except (OSError, TimeoutError) as err:
            raise EngineLost(f"cannot reach the Dask scheduler at {self.scheduler} within {self.timeout_s:g} s: {err}") from None

    def _threads(self, client: Any) -> int:
        try:
            return sum(int(n) for n in client.nthreads().values())
        except (OSError, TimeoutError):
            return self.workers

    def _lost(self, client: Any, status: str, since: float, unfinished: int) -> EngineLost:
        return EngineLost(
            f"lost the Dask scheduler at {self._address(client)}: no connection for {time.monotonic() - since:.0f} s "
            f"(client {status}; limit lost_timeout_s = {self.lost_timeout_s:g} s); {unfinished} jobs unfinished, "
            "every outcome before this stands")

    def _connected(self, client: Any, unfinished: int, ac: Any = None) -> bool:
        """Wait while the client is reconnecting; True once it is connected, False as soon as
        ``ac`` has a finished future (when given). Raises EngineLost when the client has given
        up, or after ``lost_timeout_s``."""
        since = None
        while True:
            status = str(client.status)
            if status == "running":
                since = None
                if ac is None:
                    return True
            else:
                since = since if since is not None else time.monotonic()
                if status in ("closing", "closed", "failed") or time.monotonic() - since >= self.lost_timeout_s:
                    raise self._lost(client, status, since, unfinished)
            if ac is None:
                time.sleep(_POLL_S)
                continue
            with ac.thread_condition:  # notified by as_completed when a future is added to its queue
                if ac.has_ready():
                    return False
                ac.thread_condition.wait(_POLL_S)

    def _result(self, fut: Any) -> tuple[str, Any]:
        """``(status, value)`` of a completed future: ``("finished", its result)``, ``("error",
        (type, exception, traceback))`` when its task failed (``KilledWorker`` among others),
        ``("cancelled", CancelledError)``, or ``("lost", exception)`` when its result could
        not be fetched within ``lost_timeout_s``."""
        status = str(fut.status)
        try:
            if status == "error":
                exc = fut.exception(timeout=self.lost_timeout_s)
                return "error", (type(exc), exc, fut.traceback(timeout=self.lost_timeout_s))
            return "finished", fut.result(timeout=self.lost_timeout_s)
        except CancelledError as err:  # distributed's FutureCancelledError among them
            return "cancelled", err
        except Exception as err:  # the result could not be fetched (a worker lost with it, a timeout)
            return "lost", err

    def run(self, fn: TaskFn, jobs: Sequence[dict[str, Any]]) -> Iterator[Outcome]:
        from distributed import as_completed

        client = self._connect()
        own = client is not self.scheduler
        run_id = uuid.uuid4().hex[:10]
        queue = deque(jobs)
        again: deque = deque()  # batches to submit again as they are (cancelled under us)
        alone: deque = deque()  # jobs of failed batches: one per task
        attempts: dict[str, int] = {}
        sizer = BatchSizer(self.batch_size)
        pending: dict[str, tuple[Any, list[dict[str, Any]]]] = {}
        ac = as_completed()
        lost = False
        self.tasks = 0
        try:
            self.workers = self._threads(client)
            checked = time.monotonic()
            while queue or again or alone or pending:
                unfinished = len(queue) + len(alone) + sum(len(b) for b in again) + sum(len(b) for _, b in pending.values())
                self._connected(client, unfinished)
                if time.monotonic() - checked > 5.0:  # workers come and go
                    self.workers, checked = self._threads(client) or self.workers, time.monotonic()
                window = max(1, self.workers) * self.in_flight
                while (queue or again or alone) and len(pending) < window:
                    if again:
                        batch = again.popleft()
                    elif alone:
                        batch = [alone.popleft()]
                    else:
                        batch = _take(queue, sizer.next(len(queue), window))
                    fut = client.submit(call_batch, fn, batch, key=f"touchpatch-batch-{run_id}-{self.tasks}", pure=False)
                    self.tasks += 1
                    for job in batch:
                        attempts[job["id"]] = attempts.get(job["id"], 0) + 1
                    pending[fut.key] = (fut, batch)
                    ac.add(fut)
                while not ac.has_ready():
                    self._connected(client, unfinished, ac)
                fut = next(ac)
                _, batch = pending.pop(fut.key)
                status, result = self._result(fut)
                fut.release()
                if status == "finished":
                    results, seconds = result
                    sizer.record(len(batch), seconds)
                    for job, (row, err) in zip(batch, results):
                        yield Outcome(job, row, err, attempts.pop(job["id"]))  # kept only while unfinished
                elif status == "error" and len(batch) > 1:  # KilledWorker or another failure of the task
                    alone.extend(batch)
                elif status == "error":
                    yield Outcome(batch[0], None, _error_record(result), attempts.pop(batch[0]["id"]))
                else:  # cancelled (the scheduler or the connection lost), or its result lost: again
                    rest = [j for j in batch if attempts[j["id"]] < self.max_attempts]
                    for job in batch:
                        if attempts[job["id"]] >= self.max_attempts:
                            n = attempts.pop(job["id"])
                            yield Outcome(job, None, _error_record(result, f"{status} {n} times"), n)
                    if rest:
                        again.append(rest)
        except EngineLost:
            lost = True
            raise
        finally:
            if pending and not lost and str(client.status) == "running":
                with contextlib.suppress(Exception):
                    client.cancel([f for f, _ in pending.values()])
            pending.clear()
            if own:
                with contextlib.suppress(Exception):
                    client.close(timeout=2 if lost else self.timeout_s)


def _error_record(result: Any, note: str = "") -> dict[str, Any]:
    """The error record of a failed Dask task from what :meth:`DaskEngine._result` gives for
    it: a ``(type, exception, traceback)`` tuple for an erred future, the exception itself
    for a cancelled one or one whose result was lost."""
    exc, tb = result, None
    if isinstance(result, tuple) and len(result) == 3:
        _, exc, tb = result
    if not isinstance(exc, BaseException):
        return {"type": "TaskFailed", "message": f"the task failed: {result!r}", "traceback": ""}
    message = str(exc) + (f" ({note})" if note else "")
    text = "".join(traceback.format_exception(type(exc), exc, tb, limit=8)) if tb is not None else ""
    return {"type": type(exc).__name__, "message": message, "traceback": text}
