"""Running a sweep (:func:`run_sweep`): the scenes of the plan not yet stored
(:mod:`toolkit.execution.store`) computed on an engine (:mod:`toolkit.execution.engine`: local
processes by default, Dask with ``--scheduler``), every row stored as it arrives, the new rows
appended to the table ``<out>/results.parquet/`` (``results.csv`` without pyarrow), and the
summary report written (:mod:`toolkit.sweep.report`), also after a Ctrl-C or a lost engine."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable


from ..execution.engine import DaskEngine, Engine, EngineLost, InlineEngine, LocalEngine
from ..execution.store import ResultStore, read_table, sync_table
from ..execution.tasks import folder_lock, progress_bar, write_json
from .worker import evaluate_job
from .plan import MeshPlan, Plan, plan_sweep
from .spec import SweepSpec, parse_sweep_spec


# ----------------------------------------------------------------------------- run


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did. Holds counts, not rows: at a million scenes the rows stay
    in the store and the table (:attr:`rows` reads the table back, for small sweeps).

    Attributes
    ----------
    plan : Plan
    table : Path or None
        The table of every stored scene of the plan (also of an incomplete sweep; None when
        none is stored): ``results.parquet/`` (a folder of Parquet parts) or ``results.csv``;
        read it with :func:`toolkit.execution.store.read_columns`.
    ran, skipped : int
        Scenes computed now (including those that raised), and scenes already stored by an
        earlier run and reused.
    errors : dict
        Scene id -> error record of jobs that raised (not stored: they run again next time).
    duplicates : int
        Results dropped because their id was already stored (always 0 unless an engine
        delivered a scene twice).
    complete : bool
        Every scene of the plan is stored (with the current versions, or any with
        ``reuse_stale``).
    wall_s : float
    engine : str
    workers : int
    report : Path or None
        ``index.html`` of the summary report.
    counts : dict
        Stored rows of the plan per status (``ok``, ``flagged``, ``wrong``, ``failed``).
    stored : int
        Stored rows of the plan (the rows of :attr:`table`).
    damaged : list of toolkit.execution.store.Damaged
        Damaged result records found (each with its file and why; moved aside and kept).
        Their scenes run again: in this run when found at its start (the usual case), else in
        the next.
    stale : int
        Scenes of the plan whose stored row was made by other versions
        (:func:`toolkit.execution.store.result_versions`) when the run started: recomputed, or
        reused with ``reuse_stale``.
    interrupted : bool
        The run was stopped by Ctrl-C (KeyboardInterrupt); what finished is stored, in the
        table and in the report.
    """

    plan: Plan
    table: Path | None
    ran: int
    skipped: int
    errors: dict[str, dict[str, Any]]
    duplicates: int
    complete: bool
    wall_s: float
    engine: str = ""
    workers: int = 0
    report: Path | None = None
    counts: dict[str, int] = field(default_factory=dict)
    stored: int = 0
    damaged: list = field(default_factory=list)
    stale: int = 0
    interrupted: bool = False

    @property
    def rows(self) -> list[dict[str, Any]]:
        """Stored rows of the plan, sorted by scene id, read back from :attr:`table` (every
        row in memory: for tests and small sweeps; a report reads columns instead)."""
        return read_table(self.table) if self.table is not None else []


def make_engine(jobs: int | None = None, scheduler: Any = None) -> Engine:
    """The engine for ``--jobs`` / ``--scheduler``: Dask when a scheduler is given, inline for
    ``jobs == 0``, local processes otherwise (default: every core)."""
    if scheduler is not None:
        return DaskEngine(scheduler)
    if jobs == 0:
        return InlineEngine()
    return LocalEngine(int(jobs) if jobs is not None else max(1, os.cpu_count() or 1))


#: Columns every stored sweep row must have (a record without them is damaged).
ROW_REQUIRED = ("scene_id", "status")


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C after the scenes, while :func:`run_sweep` wrote the table or the report (``phase``):
    every finished scene is stored, and the same command writes them again."""

    def __init__(self, phase: str) -> None:
        super().__init__(phase)
        self.phase = phase


def run_sweep(
    spec: SweepSpec | str | Path,
    out: str | Path,
    *,
    engine: Engine | None = None,
    meshes_dir: str | Path | None = None,
    limit: int | None = None,
    fmt: str = "auto",
    report: bool = True,
    progress: bool = True,
    reuse_stale: bool = False,
    task: Callable[[dict[str, Any]], dict[str, Any]] = evaluate_job,
) -> SweepOutcome:
    """Run a sweep: compute the scenes not yet stored in ``out``, store each as it finishes,
    bring the table up to date and write the report.

    Parameters
    ----------
    spec : SweepSpec or path
    out : path
        Sweep folder: ``scenes/``, ``results.sqlite`` (the store,
        :mod:`toolkit.execution.store`), ``results.parquet/`` (or ``results.csv``), ``report/``,
        ``sweep.json``, ``errors.json``, ``damaged/``.
    engine : Engine, optional
        Default: local processes on every core (:func:`make_engine`).
    meshes_dir : path, optional
        Folder searched first for relative mesh paths.
    limit : int, optional
        Compute at most this many new scenes, then stop (a partial run; start again to
        continue).
    fmt : {"auto", "parquet", "csv"}
        Table format (auto: Parquet when pyarrow is installed).
    report : bool
        Write the summary report (``out/report/index.html`` and ``report.md``).
    progress : bool
        Progress bar on stderr.
    reuse_stale : bool
        Keep rows stored by other versions of the toolkit or of the result libraries
        (:func:`toolkit.execution.store.result_versions`) instead of recomputing them; either
        way they are counted in :attr:`SweepOutcome.stale`.
    task : callable
        The task function (default :func:`toolkit.sweep.worker.evaluate_job`; tests inject
        faults through it). Must be importable by the workers.

    Returns
    -------
    SweepOutcome
        Also on Ctrl-C (``interrupted=True``): the engine is stopped, and the table and the
        report of what finished are written.

    Raises
    ------
    FolderBusy
        Another run holds ``out`` (:func:`toolkit.execution.tasks.folder_lock`).
    EngineLost
        The engine can no longer run jobs (a Dask scheduler died); raised after the table and
        the report of what finished are written.
    """
    t0 = time.perf_counter()
    if not isinstance(spec, SweepSpec):
        spec = parse_sweep_spec(spec)
    if limit is not None and (not isinstance(limit, int) or isinstance(limit, bool) or limit < 0):
        raise ValueError(f"limit must be an integer >= 0, got {limit!r}")
    engine = engine if engine is not None else make_engine()
    out = Path(out)
    with folder_lock(out, "; wait for it to finish, or sweep into another folder"):
        plan = plan_sweep(spec, out, meshes_dir, engine=engine)
        ids = plan.ids
        wanted = set(ids)
        store = ResultStore(out, required=ROW_REQUIRED)
        try:
            done: set[str] = set()
            stale = 0
            for key, _, current in store.scan():  # no row is parsed: key, status and versions only
                if key in wanted:
                    if current or reuse_stale:
                        done.add(key)
                    stale += not current
            todo = [j for j in plan.jobs if j["id"] not in done]
            skipped = len(plan.jobs) - len(todo)
            if limit is not None:
                todo = todo[:limit]
            write_json(out / "sweep.json", {"spec": str(spec.path), "name": spec.name, "spec_digest": spec.digest,
                                            "scenes": len(plan.jobs), "meshes": [_mesh_summary(m) for m in plan.meshes]})
            errors: dict[str, dict[str, Any]] = {}
            ran = 0
            interrupted = False
            lost: EngineLost | None = None
            bar = progress_bar(len(plan.jobs), skipped, f"sweep {spec.name}", progress)
            err_file = out / "errors.json"
            gen = engine.run(task, todo)
            try:
                for outcome in gen:
                    ran += 1
                    sid = outcome.job["id"]
                    if outcome.row is not None:
                        store.put(outcome.row)
                        errors.pop(sid, None)
                    else:
                        errors[sid] = {**(outcome.error or {}), "attempts": outcome.attempts,
                                       "scene_file": outcome.job["scene_file"]}
                    bar.update(1)
                    if errors:
                        bar.set_postfix(errors=len(errors))
            except KeyboardInterrupt:
                interrupted = True
            except EngineLost as err:
                lost = err
            finally:
                gen.close()
                bar.close()
                if errors:
                    write_json(err_file, errors)
                else:
                    err_file.unlink(missing_ok=True)
            try:
                table = sync_table(store, ids, out / "results", fmt, reuse_stale=reuse_stale)  # type: ignore[arg-type]
            except KeyboardInterrupt:
                raise SweepInterrupted("writing the results table") from None
            counts: dict[str, int] = {}
            stored = 0
            for key, status, current in store.scan():
                if key in wanted and (current or reuse_stale):
                    stored += 1
                    counts[str(status)] = counts.get(str(status), 0) + 1
            result = SweepOutcome(plan, table, ran, skipped, errors, store.duplicates, stored == len(ids),
                                  time.perf_counter() - t0, engine.name, engine.workers, counts=counts, stored=stored,
                                  damaged=list(store.damaged), stale=stale, interrupted=interrupted)
        finally:
            store.close()
        if report and stored:
            from .report import write_sweep_report

            try:
                result.report = write_sweep_report(result, out / "report")
            except KeyboardInterrupt:
                raise SweepInterrupted("writing the report") from None
        if lost is not None:
            raise lost
        return result


def _mesh_summary(m: MeshPlan) -> dict[str, Any]:
    return {"label": m.label, "path": m.path, "faces": m.faces, "holes": m.holes, "boundary_edges": m.boundary_edges,
            "points": len(m.selection), "min_distance_mm": m.selection.min_distance_mm,
            "candidates": m.selection.candidates, "skipped": m.selection.skipped, "seconds": m.seconds}


