"""Resumable, parallel execution of study tasks, their results kept in the sweeps' store.

A study is a list of :class:`Task` objects (a unique key, a function named as
``"module:function"`` and JSON parameters). :func:`run_tasks` runs the ones whose result is
not yet stored in the results folder on an engine of :mod:`toolkit.execution.engine` (``jobs``
local processes by default, this process, or a Dask cluster: the engines of the sweeps, with
their handling of dying workers, lost schedulers and Ctrl-C), shows a progress bar, and stores
each result as soon as it arrives, so a run that is killed half way loses nothing that had
finished and, started again on the same folder, only runs what is left.

The results are records of a :class:`toolkit.execution.store.ResultStore`, the sweeps' store,
in ``<results folder>/results.sqlite`` (:func:`task_store`): one record per task key, each
committed atomically, with the versions that made it. A record that is damaged (not JSON,
not a dict, without ``task_wall_s``, or holding another task's ``task_key``) is moved aside,
reported in :attr:`RunOutcome.damaged` and its task run again; a record made by other
versions of the toolkit or its libraries is stale: run again (or reused with
``reuse_stale``), counted in :attr:`RunOutcome.stale`. A folder of the older layout (one
``<key>.json`` file per task) is migrated into the store when first opened (its records have
unknown versions, so they are stale). ``python -m toolkit.execution.store FOLDER KEY`` prints
one record; :func:`load_results` reads them.

A task that raises is recorded in ``<results folder>/<key>.error.json`` (type, message,
traceback) and run again on the next start, which removes the file once the task succeeds;
the run itself carries on with the other tasks.

A run holds its folder with :func:`folder_lock`, so a second run started on the same folder
stops with :class:`FolderBusy` instead of computing the same tasks twice.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import re
import socket
import sys
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from .engine import THREADS_ENV, WORKER_ENV, Engine, InlineEngine, LocalEngine, call  # noqa: F401 (re-exported)
from .store import DB_NAME, Damaged, ResultStore, folder_stamp

#: The column of a stored task result holding its task's key (a record whose value differs
#: from its key is damaged).
KEY_COLUMN = "task_key"

#: Columns every stored task result has (:func:`run_job` adds ``task_wall_s``; a record
#: without it is damaged).
REQUIRED = ("task_wall_s",)

_KEY_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.=+-]*$")


@dataclass(frozen=True)
class Task:
    """One unit of work.

    Attributes
    ----------
    key : str
        Unique within a run and file-system safe (letters, digits, ``_ . = + -``): the key of
        its result's record in the store (and of its ``<key>.error.json``).
    func : str
        ``"package.module:function"``; called as ``function(**params)`` and returning a
        JSON-ready dict (numpy values are converted) without a ``task_key`` (the runner adds
        it) or with this task's.
    params : dict
        JSON-serialisable keyword arguments.
    """

    key: str
    func: str
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.key, str) or not _KEY_RE.match(self.key):
            raise ValueError(f"task key must match {_KEY_RE.pattern}, got {self.key!r}")
        if not isinstance(self.func, str) or ":" not in self.func:
            raise ValueError(f"task {self.key}: func must be 'module:function', got {self.func!r}")


@dataclass
class RunOutcome:
    """What :func:`run_tasks` did.

    Attributes
    ----------
    results : dict
        ``key -> result dict`` for every finished task (this run's and earlier runs').
    errors : dict
        ``key -> error record`` (``type``, ``message``, ``traceback``) of tasks that raised.
    ran, skipped : int
        Tasks run now, and tasks skipped because an earlier run had finished them.
    wall_s : float
        Wall time of this call, s.
    damaged : list of toolkit.execution.store.Damaged
        Damaged result records found (each with where it was, where it is kept and why):
        moved aside, their tasks run again in this run. ``len(damaged)`` is their count.
    stale : int
        Tasks whose stored result was made by other versions
        (:func:`toolkit.execution.store.result_versions`) when the run started: run again, or
        reused with ``reuse_stale``.
    """

    results: dict[str, dict[str, Any]]
    errors: dict[str, dict[str, Any]]
    ran: int
    skipped: int
    wall_s: float
    damaged: list[Damaged] = field(default_factory=list)
    stale: int = 0


def jsonable(value: Any) -> Any:
    """``value`` with numpy arrays/scalars as lists/numbers and NaN/inf as None (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot store a {type(value).__name__} in a JSON result: {value!r}")


def write_json(path: Path, value: Any) -> None:
    """Write ``value`` as JSON atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(jsonable(value), indent=1, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


class FolderBusy(RuntimeError):
    """Another run holds the folder (see :func:`folder_lock`)."""


def new_dir(base: Path, name: str) -> Path:
    """A new output folder ``<base>/<timestamp>-<name>``, named by the UTC time
    (:func:`~toolkit.execution.store.folder_stamp`; ``-1``, ``-2``, ... before ``-<name>``
    when taken), not created."""
    stamp = folder_stamp()
    d, n = Path(base) / f"{stamp}-{name}", 1
    while d.exists():
        d, n = Path(base) / f"{stamp}-{n}-{name}", n + 1
    return d


def continued_dir(base: Path, name: str, config: dict[str, Any], finished: str, fresh: bool = False) -> Path:
    """The output folder of a resumable command: the newest unfinished ``<base>/<timestamp>-<name>``
    (no ``finished`` file in it) whose ``config.json`` holds the same ``config``, so the same
    command continues an interrupted run there; else (or with ``fresh``) a new one
    (:func:`new_dir`)."""
    base = Path(base)
    if not fresh and base.is_dir():
        for d in sorted(base.glob(f"*-{name}"), reverse=True):
            try:
                same = json.loads((d / "config.json").read_text(encoding="utf-8"))["config"] == config
            except (OSError, ValueError, KeyError, TypeError):
                continue
            if same and not (d / finished).is_file():
                return d
    return new_dir(base, name)


@contextmanager
def folder_lock(folder: Path, hint: str = "") -> Iterator[None]:
    """Hold ``folder`` (created if missing) for one run: an exclusive ``flock`` on its
    ``.lock`` file, which records the holder's process id, host and start time.

    Raises :class:`FolderBusy`, naming the holder and adding ``hint``, when another process
    holds it. The operating system releases the lock when the holder ends, however it ends
    (a killed run leaves nothing to clean up). Processes on other hosts are excluded only
    where the file system supports ``flock`` across hosts.
    """
    import fcntl  # POSIX: imported here, so that the module itself imports anywhere

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / ".lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = path.read_text(encoding="utf-8").strip() or "a run that is starting"
            raise FolderBusy(f"{folder} is in use by another run ({holder}){hint}") from None
        os.ftruncate(fd, 0)
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        os.write(fd, f"pid {os.getpid()} on {socket.gethostname()}, since {stamp}\n".encode())
        yield
    finally:
        os.close(fd)


def resolve(func: str) -> Callable[..., dict[str, Any]]:
    """The function named ``"module:function"``."""
    module, _, name = func.partition(":")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"cannot find task function {func!r}: {err}") from None


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """The engine task of :func:`run_tasks`: run the task a job carries (``id``, ``func`` and
    ``params`` of a :class:`Task`) and return its JSON-ready result, with ``task_wall_s``
    (s) unless the function reports its own, and the task's key as ``task_key``. Raises what
    the task function raises, and TypeError for a result that is not a dict or holds another
    ``task_key``."""
    t0 = time.perf_counter()
    out = resolve(job["func"])(**job["params"])
    if not isinstance(out, dict):
        raise TypeError(f"task function {job['func']} returned a {type(out).__name__}, expected a dict")
    out = jsonable(out)
    if out.get(KEY_COLUMN, job["id"]) != job["id"]:
        raise TypeError(f"task function {job['func']} returned {KEY_COLUMN} {out[KEY_COLUMN]!r} for task {job['id']!r} "
                        f"({KEY_COLUMN} is the runner's column)")
    out[KEY_COLUMN] = job["id"]
    out.setdefault("task_wall_s", time.perf_counter() - t0)
    return out


def task_job(task: Task) -> dict[str, Any]:
    """The engine job of ``task`` (its key as ``id``)."""
    return {"id": task.key, "func": task.func, "params": task.params}


def execute(task: Task) -> tuple[str, dict[str, Any] | None, dict[str, Any] | None]:
    """Run one task here: ``(key, result, None)`` or ``(key, None, error record)``."""
    result, error = call(run_job, task_job(task))
    return task.key, result, None if error is None else {"key": task.key, **error}


def task_store(results_dir: str | Path, *, versions: dict[str, str] | None = None) -> ResultStore:
    """The result store of a folder of task results (``results_dir/results.sqlite``, created
    if missing), opened as :func:`run_tasks` opens it: records keyed by task key, checked for
    ``task_key`` and :data:`REQUIRED`, and ``results_dir/<key>.json`` files of the older
    layout migrated. Close it after use (``with task_store(d) as store: ...``).

    Parameters
    ----------
    results_dir : path
    versions : dict, optional
        The versions new records get (default :func:`toolkit.execution.store.result_versions`;
        tests store "other versions" with it).
    """
    results_dir = Path(results_dir)
    return ResultStore(results_dir, id_column=KEY_COLUMN, required=REQUIRED, legacy=results_dir, versions=versions)


def load_results(results_dir: str | Path, keys: Iterable[str] | None = None, *,
                 reuse_stale: bool = True) -> dict[str, dict[str, Any]]:
    """Stored results in ``results_dir`` (all, or only ``keys``): ``key -> result``, sorted
    by key.

    Opens the folder's store (:func:`task_store`), so damaged records found are moved aside
    (so missing here; a warning names them), and an older folder of ``<key>.json`` files is
    migrated first.
    Results made by other versions are included unless ``reuse_stale`` is false.

    Raises
    ------
    ValueError
        ``results_dir`` holds no results (neither ``results.sqlite`` nor ``<key>.json`` files).
    """
    results_dir = Path(results_dir)
    legacy = results_dir.is_dir() and any(f.suffix == ".json" and not f.name.endswith(".error.json")
                                          and not f.name.startswith(".") for f in results_dir.iterdir())
    if not (results_dir / DB_NAME).is_file() and not legacy:
        raise ValueError(f"no task results in {results_dir} (no {DB_NAME})")
    wanted = None if keys is None else set(keys)
    with task_store(results_dir) as store:
        out = dict(sorted((key, row) for _, key, _, row in store.records(wanted, reuse_stale=reuse_stale)))
        if store.damaged:
            warnings.warn(f"{len(store.damaged)} damaged result record(s) moved aside (their tasks run again on the "
                          "next run): " + "; ".join(str(d) for d in store.damaged[:3])
                          + (" ..." if len(store.damaged) > 3 else ""), stacklevel=2)
    return out


def run_tasks(
    tasks: Sequence[Task],
    results_dir: str | Path,
    jobs: int = 1,
    progress: bool = True,
    desc: str = "tasks",
    inline: bool = False,
    engine: Engine | None = None,
    *,
    reuse_stale: bool = False,
) -> RunOutcome:
    """Run ``tasks`` not yet finished in ``results_dir``; return every finished result.

    Parameters
    ----------
    tasks : sequence of Task
        Keys must be unique.
    results_dir : path
        Folder of the results (created if missing): the store ``results.sqlite``
        (:func:`task_store`; a folder of ``<key>.json`` files of the older layout is
        migrated into it), ``<key>.error.json`` of tasks that raised, and ``damaged/``.
    jobs : int
        Worker processes (spawned, one library thread each: see
        :data:`toolkit.execution.engine.WORKER_ENV`) when no ``engine`` is given.
    inline : bool
        Run in this process instead (:class:`~toolkit.execution.engine.InlineEngine`; for
        debugging). CPU timings then include whatever threads the libraries of this process
        use.
    progress : bool
        Show a tqdm progress bar on stderr.
    desc : str
        Label of the progress bar.
    engine : Engine, optional
        Where the tasks run (:mod:`toolkit.execution.engine`: ``DaskEngine`` for a cluster);
        default: ``LocalEngine(jobs)``, or ``InlineEngine()`` with ``inline``. The workers
        must import the task functions (``Task.func``).
    reuse_stale : bool
        Keep results stored by other versions of the toolkit or of the result libraries
        (:func:`toolkit.execution.store.result_versions`) instead of running their tasks again;
        either way they are counted in :attr:`RunOutcome.stale`.

    Returns
    -------
    RunOutcome

    Raises
    ------
    toolkit.execution.engine.EngineLost
        The engine can no longer run tasks (a Dask scheduler lost); every result that had
        arrived is stored.

    Notes
    -----
    Tasks start in the order given (the engines submit them first in, first out; ``jobs`` of
    them run at a time), so a study that interleaves its settings
    (:mod:`toolkit.studies.tradeoff`) has them measured in that order.

    A worker process that dies costs only the tasks it had in flight: they run again, and a
    task that keeps killing its worker is recorded as an error (``WorkerDied`` locally,
    ``KilledWorker`` on Dask) like one that raises.

    On ``KeyboardInterrupt`` the engine stops without waiting for running tasks (local worker
    processes are terminated, Dask futures cancelled) and the interrupt propagates; every
    result that had arrived is already stored (each is committed as it arrives).

    A stored result is read back and checked before its task counts as finished: a damaged
    record (see the module docstring) is moved aside, reported in :attr:`RunOutcome.damaged`
    and its task run again in this run.
    """
    if int(jobs) != jobs or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
    keys = [t.key for t in tasks]
    dupes = sorted({k for k in keys if keys.count(k) > 1})
    if dupes:
        raise ValueError(f"task keys must be unique; repeated: {dupes}")
    results_dir = Path(results_dir)
    t0 = time.perf_counter()
    store = task_store(results_dir)
    try:
        wanted = set(keys)
        stale = sum(1 for key, _, current in store.scan() if key in wanted and not current)
        # every record of the plan is read and checked (a damaged one is moved aside when the
        # scan ends, so its task is not done); stale ones are skipped unless reused
        done = {key: row for _, key, _, row in store.records(wanted, reuse_stale=reuse_stale)}
        todo = [t for t in tasks if t.key not in done]
        errors: dict[str, dict[str, Any]] = {}
        bar = progress_bar(len(tasks), len(done), desc, progress)
        if engine is None:
            engine = InlineEngine() if inline else LocalEngine(min(int(jobs), len(todo)) or 1)

        def record(key: str, result: dict | None, error: dict | None) -> None:
            if result is not None:
                store.put(result, key)
                (results_dir / f"{key}.error.json").unlink(missing_ok=True)
                done[key] = result
            else:
                write_json(results_dir / f"{key}.error.json", error)
                errors[key] = error  # type: ignore[assignment]
            bar.update(1)
            if errors:
                bar.set_postfix(errors=len(errors))

        gen = engine.run(run_job, [task_job(t) for t in todo]) if todo else iter(())
        try:
            for outcome in gen:
                key = outcome.job["id"]
                error = None if outcome.error is None else {"key": key, **outcome.error, "attempts": outcome.attempts}
                record(key, outcome.row, error)
        finally:
            close = getattr(gen, "close", None)
            if close is not None:
                close()  # stops the engine's workers when leaving early
            bar.close()
        damaged = list(store.damaged)
    finally:
        store.close()
    return RunOutcome(
        results={k: done[k] for k in keys if k in done},
        errors=errors,
        ran=len(todo),
        skipped=len(tasks) - len(todo),
        wall_s=time.perf_counter() - t0,
        damaged=damaged,
        stale=stale,
    )


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def set_postfix(self, **kw: Any) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, initial: int, desc: str, enabled: bool):
    """A tqdm bar on stderr counting scenes (a no-op stand-in when ``enabled`` is false)."""
    if not enabled:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ImportError:  # progress is a convenience, never a reason to fail
        return _NoBar()
    return tqdm(total=total, initial=initial, desc=desc, unit="scene", file=sys.stderr, dynamic_ncols=True, leave=True)
