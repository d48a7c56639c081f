"""Engines that run sweep jobs: local processes, or a Dask distributed cluster. One API.

An engine's :meth:`~Engine.run` takes a task function and jobs (dicts with a unique ``id``)
and yields one :class:`Outcome` per job as it finishes, in completion order. A job whose
function raises yields the error record (type, message, traceback) and the sweep carries on.
Closing the generator early (a limit, Ctrl-C) cancels what has not started.

- :class:`InlineEngine`: in this process, one job after the other (debugging, tiny sweeps).
- :class:`LocalEngine`: ``concurrent.futures.ProcessPoolExecutor`` over spawned processes,
  with at most a few jobs per worker in flight. A worker process that dies breaks the pool:
  the pool is rebuilt and the jobs that were in flight are submitted again, up to
  ``max_attempts`` times each; nothing that had finished is lost or recomputed.
- :class:`DaskEngine`: ``dask.distributed.Client`` on a scheduler address
  (``tcp://host:8786``) or an existing client (a ``LocalCluster`` in the tests). Each job is
  one task keyed by its id (Dask never runs two tasks of one key at once); a task on a worker
  that dies is rescheduled by Dask itself, and after the scheduler's
  ``distributed.scheduler.allowed-failures`` deaths it yields a ``KilledWorker`` error.

Workers keep meshes and ray-casting scenes between tasks (:mod:`toolkit.sweep_worker`).
"""

from __future__ import annotations

import multiprocessing
import os
import traceback
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Protocol, Sequence

from .runner import WORKER_ENV

TaskFn = Callable[[dict[str, Any]], dict[str, Any]]

#: Jobs in flight per local worker process (enough to keep it busy, few enough that a dying
#: worker takes little with it and a limit stops promptly).
IN_FLIGHT_PER_WORKER = 2


class EngineLost(RuntimeError):
    """The engine can no longer run jobs (a Dask scheduler that died or cannot be reached).
    Every outcome yielded before it was raised stands; the jobs not yielded did not finish."""


@dataclass(frozen=True)
class Outcome:
    """What became of one job: ``row`` (the task's result) or ``error`` (a record with
    ``type``, ``message``, ``traceback``), and how many attempts it took."""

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


class Engine(Protocol):
    """Runs jobs, yielding an :class:`Outcome` per job as it finishes."""

    name: str
    workers: int

    def run(self, fn: TaskFn, jobs: Sequence[dict[str, Any]]) -> Iterator[Outcome]:
        ...


class InlineEngine:
    """Every job in this process, in order, with the numerical libraries limited to one
    thread each like the local workers (:data:`toolkit.runner.WORKER_ENV`)."""

    name = "inline"
    workers = 1

    def run(self, fn: TaskFn, jobs: Sequence[dict[str, Any]]) -> Iterator[Outcome]:
        with _one_thread():
            for job in jobs:
                row, err = call(fn, job)
                yield Outcome(job, row, err)


def _one_thread():
    """Context limiting BLAS/OpenMP pools to one thread (threadpoolctl), or doing nothing
    when threadpoolctl is not installed."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(1)


def _worker_init() -> None:
    os.environ.update(WORKER_ENV)


class LocalEngine:
    """Spawned local worker processes (see the module docstring).

    Parameters
    ----------
    jobs : int
        Worker processes, >= 1.
    max_attempts : int
        Times a job is submitted before a dying worker counts as its error
        (``WorkerDied``).
    """

    name = "local"

    def __init__(self, jobs: int = 1, max_attempts: int = 3) -> None:
        if not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1:
            raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
        if not isinstance(max_attempts, int) or max_attempts < 1:
            raise ValueError(f"max_attempts must be an integer >= 1, got {max_attempts!r}")
        self.workers = jobs
        self.max_attempts = max_attempts
        self.restarts = 0

    def _pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, initializer=_worker_init,
                                   mp_context=multiprocessing.get_context("spawn"))

    def run(self, fn: TaskFn, jobs: Sequence[dict[str, Any]]) -> Iterator[Outcome]:
        queue = list(jobs)[::-1]  # pop() from the end: original order
        attempts: dict[str, int] = {}
        window = self.workers * IN_FLIGHT_PER_WORKER
        saved = {k: os.environ.get(k) for k in WORKER_ENV}
        os.environ.update(WORKER_ENV)  # spawned children import numpy with one thread each
        pool = self._pool()
        pending: dict[Future, dict[str, Any]] = {}
        try:
            while queue or pending:
                while queue and len(pending) < window:
                    job = queue.pop()
                    attempts[job["id"]] = attempts.get(job["id"], 0) + 1
                    try:
                        pending[pool.submit(call, fn, job)] = job
                    except BrokenProcessPool:
                        queue.append(job)
                        attempts[job["id"]] -= 1
                        break
                done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
                broken = []
                for fut in done:
                    job = pending.pop(fut)
                    try:
                        row, err = fut.result()
                    except BrokenProcessPool:
                        broken.append(job)
                        continue
                    yield Outcome(job, row, err, attempts[job["id"]])
                if broken or getattr(pool, "_broken", False):
                    # a worker died: every job still in flight is lost with the pool
                    broken += list(pending.values())
                    pending.clear()
                    pool.shutdown(wait=True, cancel_futures=True)
                    self.restarts += 1
                    for job in broken:
                        if attempts[job["id"]] >= self.max_attempts:
                            yield Outcome(job, None, {
                                "type": "WorkerDied",
                                "message": f"a worker process died running this scene (or beside it) {attempts[job['id']]} times",
                                "traceback": "",
                            }, attempts[job["id"]])
                        else:
                            queue.append(job)
                    pool = self._pool()
        finally:
            for fut in pending:
                fut.cancel()
            pool.shutdown(wait=True, cancel_futures=True)
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


class DaskEngine:
    """A Dask distributed cluster (see the module docstring).

    Parameters
    ----------
    scheduler : str or distributed.Client
        ``"tcp://host:8786"`` (connected on the first :meth:`run`, closed after it) or a
        client the caller owns.
    timeout_s : float
        Connection timeout, s.
    """

    name = "dask"

    def __init__(self, scheduler: Any, timeout_s: float = 30.0) -> None:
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
        self.scheduler = scheduler
        self.timeout_s = float(timeout_s)
        self.workers = 0

    def run(self, fn: TaskFn, jobs: Sequence[dict[str, Any]]) -> Iterator[Outcome]:
        from distributed import Client, as_completed

        own = isinstance(self.scheduler, str)
        client = Client(self.scheduler, timeout=self.timeout_s) if own else self.scheduler
        futures = []
        try:
            info = client.scheduler_info()
            self.workers = sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values()) or 1
            by_key = {}
            for job in jobs:
                fut = client.submit(call, fn, job, key=f"touchpatch-sweep-{job['id']}", pure=False)
                futures.append(fut)
                by_key[fut.key] = job
            # results are gathered in batches as they complete; an exception (KilledWorker,
            # a lost scheduler) comes back as the result instead of being raised
            for fut, result in as_completed(futures, with_results=True, raise_errors=False):
                job = by_key[fut.key]
                if isinstance(result, BaseException):
                    row, err = None, {"type": type(result).__name__, "message": str(result), "traceback": ""}
                else:
                    row, err = result
                fut.release()
                yield Outcome(job, row, err)
        finally:
            if futures:
                client.cancel(futures)
            if own:
                client.close()
