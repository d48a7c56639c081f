"""The study registry, resumable report folders, :func:`run_studies` and the
``touchpatch reproduce | tradeoff | stability`` commands."""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from ..execution.tasks import FolderBusy, Task, continued_dir, folder_lock, run_tasks, write_json
from ..execution.engine import DaskEngine, EngineLost
from ..cli import check_out_folder, int_option, json_file_option
from ..scene import scene_toml
from .common import Config, find_meshes, reports_dir
from .tables import (
    build_table31, build_table32, build_table33, table31_tasks, table32_tasks, table33_tasks,
)
from .compare import build_compare, compare_tasks
from .tradeoff import build_tradeoff, tradeoff_tasks
from .stability import build_stability, case_summary, case_toml, load_case, stability_case, stability_tasks
from .strategies import build_strategies, strategies_tasks
from .fold import build_fold, fold_tasks
from .regularisation import build_regularisation, regularisation_tasks
from ..explore.study import build_explore, explore_tasks, explore_toml



@dataclass(frozen=True)
class Study:
    name: str
    title: str
    tasks: Callable[[Config], list[Task]]
    build: Callable[[Any, dict[str, dict], Config], dict[str, Any]]


STUDIES: dict[str, Study] = {
    "table31": Study("table31", "Table 3.1", table31_tasks, build_table31),
    "regularisation": Study("regularisation", "Regularisation", regularisation_tasks, build_regularisation),
    "fold": Study("fold", "Why the plain patch folds less", fold_tasks, build_fold),
    "table32": Study("table32", "Table 3.2", table32_tasks, build_table32),
    "table33": Study("table33", "Table 3.3", table33_tasks, build_table33),
    "compare": Study("compare", "Estimator comparison", compare_tasks, build_compare),
    "tradeoff": Study("tradeoff", "Speed vs accuracy", tradeoff_tasks, build_tradeoff),
    "strategies": Study("strategies", "Sensing strategies", strategies_tasks, build_strategies),
    "explore": Study("explore", "Exploration", explore_tasks, build_explore),
    "stability": Study("stability", "Stability", stability_tasks, build_stability),
}


def run_dir(base: Path, name: str, cfg: Config, fresh: bool = False) -> Path:
    """The report folder for a run: the newest unfinished (no ``index.html``)
    ``<base>/<timestamp>-<name>`` with the same configuration (so a restarted run continues),
    else a new one (:func:`~toolkit.execution.tasks.continued_dir`)."""
    return continued_dir(base, name, cfg.as_dict(), "index.html", fresh)


class StudiesInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_studies`: the tasks finished so far are stored in ``folder``'s
    result store, and the same command continues there."""

    def __init__(self, folder: Path) -> None:
        super().__init__(str(folder))
        self.folder = folder


#: How each kind of task re-runs alone: ``kind -> (the file it is re-run from, the command)``.
RERUN = {
    "scene": ("scenes/<key>.toml", "touchpatch run scenes/<key>.toml"),
    "case": ("scenes/<key>.toml", "touchpatch stability --case scenes/<key>.toml"),
    "options": ("their stored result", "python -m toolkit.studies.fold <report> <key>"),
    "infeasible": ("their stored result", "a sensing plan the tracker cannot hold: nothing is sensed, the result says why"),
    "explore": ("explore/<key>.toml", "touchpatch explore explore/<key>.toml"),
}

#: Where a report keeps every task's result, and how to print one (the report says so).
RESULTS_TEXT = ("Each task's result is stored in results/results.sqlite (python -m toolkit.execution.store "
                "<report>/results <key> prints one as JSON)")


def write_rerun_files(tasks: Sequence[Task], scenes_dir: Path) -> dict[str, list[str]]:
    """Write ``scenes/<key>.toml`` for every task that a scene (``touchpatch run``) or a
    stability case (``touchpatch stability --case``) re-runs; return the task keys per kind of
    :data:`RERUN` (``"options"``: the fold study's rows with errors put into the estimate, which
    no scene can say, re-run from their stored result; ``"infeasible"``: sensing plans the
    tracker cannot hold, which sense nothing).

    Raises
    ------
    ValueError
        A task of none of these kinds (every number of a report must come from a file a
        documented command re-runs).
    """
    kinds: dict[str, list[str]] = {kind: [] for kind in RERUN}
    for t in tasks:
        if "scene" in t.params:
            text, kind = scene_toml(t.params["scene"]), "scene"
        elif "case" in t.params:
            text, kind = case_toml(t.params["case"]), "case"
        elif {"base_scene", "options"} <= set(t.params):
            text, kind = None, "options"
        elif "plan" in t.params:  # the strategies study's infeasible plans (no scene to sense)
            text, kind = None, "infeasible"
        elif "explore" in t.params:  # an exploration (touchpatch explore), beside the scenes
            folder = scenes_dir.parent / "explore"
            folder.mkdir(exist_ok=True)
            (folder / f"{t.key}.toml").write_text(explore_toml(t.params["explore"], t.params["strategy"]), encoding="utf-8")
            text, kind = None, "explore"
        else:
            raise ValueError(f"task {t.key} ({t.func}) has no re-runnable record: give it a scene or a case")
        if text is not None:
            (scenes_dir / f"{t.key}.toml").write_text(text, encoding="utf-8")
        kinds[kind].append(t.key)
    return kinds


def rerun_text(kinds: dict[str, list[str]]) -> str:
    """One sentence part per kind of :data:`RERUN` with tasks: how many, from what, by which command."""
    return "; ".join(f"{len(keys)} from {RERUN[kind][0]} ({RERUN[kind][1]})" for kind, keys in kinds.items() if keys)


def store_text(outcome: Any, reuse_stale: bool) -> str:
    """``"; 2 damaged stored results moved aside and run again; ..."``: what the result store
    found (:class:`toolkit.execution.tasks.RunOutcome` ``damaged`` and ``stale``), empty when nothing."""
    parts = []
    if outcome.damaged:
        parts.append(f"{len(outcome.damaged)} damaged stored result(s) moved aside and run again")
    if outcome.stale:
        parts.append(f"{outcome.stale} stored result(s) of other toolkit or library versions "
                     + ("reused (--reuse-stale)" if reuse_stale else "run again"))
    return "".join(f"; {p}" for p in parts)


def run_studies(
    names: Sequence[str],
    *,
    name: str | None = None,
    quick: bool = False,
    meshes: str | Path | None = None,
    jobs: int = 1,
    out: str | Path | None = None,
    progress: bool = True,
    fresh: bool = False,
    argv: Sequence[str] | None = None,
    scheduler: Any = None,
    reuse_stale: bool = False,
) -> Path:
    """Run studies ``names`` and write their report; return the report folder.

    Parameters
    ----------
    names : sequence of str
        Keys of :data:`STUDIES`.
    name : str, optional
        Folder suffix (default: the single study's name, or ``"reproduce"``).
    quick : bool
        Small settings.
    meshes : path, optional
        Real-scan folder (default: ``$TOUCHPATCH_MESHES``, else the development fallback
        ``../shared/meshes`` beside the source checkout when present; see
        :func:`toolkit.studies.common.find_meshes`). The report says which one it used.
    jobs : int
        Local worker processes.
    out : path, optional
        The report folder itself (default: a new or unfinished ``reports/<timestamp>-<name>``,
        ``<name>-quick`` for quick runs).
    progress : bool
        Progress bar.
    fresh : bool
        Never continue an unfinished folder.
    argv : sequence of str, optional
        The command line recorded in the report's provenance (default ``sys.argv``).
    scheduler : str or distributed.Client, optional
        Run the tasks on this Dask cluster (``"tcp://host:8786"``) instead of ``jobs`` local
        processes (:class:`toolkit.execution.engine.DaskEngine`); its workers need the toolkit
        installed and the real scans at the same path.
    reuse_stale : bool
        Keep task results stored by other versions of the toolkit or its libraries (such as
        those of a report folder of the older ``results/<key>.json`` layout, migrated) instead
        of running them again (:func:`toolkit.execution.tasks.run_tasks`).

    Raises
    ------
    FolderBusy
        Another run holds the report folder (:func:`toolkit.execution.tasks.folder_lock`).
    toolkit.execution.engine.EngineLost
        The Dask scheduler was lost; the finished tasks are stored, a new run continues.
    StudiesInterrupted
        Ctrl-C: the finished tasks are stored in the folder it names, a new run continues.
    """
    started = _dt.datetime.now(_dt.timezone.utc)
    unknown = [n for n in names if n not in STUDIES]
    if unknown:
        raise ValueError(f"unknown studies {unknown}; expected some of {list(STUDIES)}")
    folder, source = find_meshes(meshes)
    cfg = Config(quick=quick, meshes=str(folder) if folder else None)
    label = name or (names[0] if len(names) == 1 else "reproduce")
    d = Path(out) if out else run_dir(reports_dir(), label + ("-quick" if quick else ""), cfg, fresh)
    check_out_folder(d, " (new, or a report folder to continue)")
    try:
        return _run_in(d, names, cfg, quick, folder, source, jobs, progress, label, scheduler, reuse_stale, argv, started)
    except KeyboardInterrupt:
        raise StudiesInterrupted(d) from None


def _run_in(d: Path, names: Sequence[str], cfg: Config, quick: bool, folder: Path | None, source: str, jobs: int,
            progress: bool, label: str, scheduler: Any, reuse_stale: bool, argv: Sequence[str] | None,
            started: _dt.datetime) -> Path:
    """:func:`run_studies` in its report folder ``d``."""
    from .. import provenance
    from ..report import Report

    with folder_lock(d, "; wait for it to finish, or pass --fresh or --out for another folder"):
        engine = DaskEngine(scheduler) if scheduler is not None else None
        where = f"Dask scheduler {scheduler}" if isinstance(scheduler, str) else "a Dask client" if engine else f"jobs = {jobs}"
        write_json(d / "config.json", {"config": cfg.as_dict(), "studies": list(names), "jobs": jobs,
                                       "scheduler": scheduler if isinstance(scheduler, str) else None})
        t0 = time.perf_counter()
        tasks = [t for n in names for t in STUDIES[n].tasks(cfg)]
        scenes_dir = d / "scenes"
        scenes_dir.mkdir(exist_ok=True)
        reruns = write_rerun_files(tasks, scenes_dir)
        outcome = run_tasks(tasks, d / "results", jobs=jobs, progress=progress, desc=label, engine=engine,
                            reuse_stale=reuse_stale)
        report = Report(f"touchpatch {label}" + (" (quick)" if quick else ""), d)
        report.text(f"Configuration: quick = {quick}, real scans: {cfg.meshes or 'none (built-in meshes only)'}, "
                    f"{where}. {len(tasks)} scenes ({outcome.skipped} finished by an earlier run, {outcome.ran} now, "
                    f"{len(outcome.errors)} raised{store_text(outcome, reuse_stale)}). Every task re-runs alone: "
                    f"{rerun_text(reruns)}. {RESULTS_TEXT}; every table is in tables/*.csv and all numbers in numbers.json.")
        summaries = {}
        for n in names:
            first = len(report.blocks)
            summaries[n] = STUDIES[n].build(report, outcome.results, cfg)
            if summaries[n].get("findings"):  # in full at the top of the study's section, after its introduction
                kinds = [k for k, _ in report.blocks[first:first + 2]]
                report.findings(summaries[n]["findings"], first + (2 if kinds == ["h2", "p"] else 1 if kinds[:1] == ["h2"] else 0))
        if outcome.errors:
            report.failures("Tasks that raised (they run again on the next start)", list(outcome.errors.values()))
        wall = time.perf_counter() - t0
        report.text(f"Wall time of this run: {wall:.1f} s (tasks {outcome.wall_s:.1f} s).")
        prov = {**provenance.collect(argv, started, (folder, source)), "wall_s": wall}
        scans = f"real scans from {folder} ({source})" if folder else "built-in meshes only (no real-scan folder)"
        report.summary(
            f"Ran {', '.join(STUDIES[n].title for n in names)}: {len(tasks)} tasks ({len(reruns['scene'])} scene files), "
            f"{'quick' if quick else 'full'} settings, {scans}, with {provenance.code_label(prov)}; "
            f"{len(outcome.errors)} task(s) raised.",
            [(STUDIES[n].title, summaries[n].get("findings", [])) for n in names],
            provenance.describe(prov))
        report.write(extra={"summary": summaries, "wall_s": wall, "task_errors": outcome.errors, "provenance": prov,
                            "tasks": {"total": len(tasks), "ran": outcome.ran, "skipped": outcome.skipped,
                                      "damaged": [str(x) for x in outcome.damaged], "stale": outcome.stale,
                                      "reuse_stale": reuse_stale,
                                      "rerun": {kind: sorted(keys) for kind, keys in reruns.items()}}})
    return d


# ----------------------------------------------------------------------------- CLI


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="small settings (seconds; for tests)")
    p.add_argument("--meshes", metavar="DIR", default=None,
                   help="folder of real scans (default: $TOUCHPATCH_MESHES; without it, ../shared/meshes beside "
                        "the source checkout as a development fallback; the report says which it used)")
    p.add_argument("--jobs", type=int_option(1), default=max(1, min(2, os.cpu_count() or 1)), help="worker processes (default 2)")
    p.add_argument("--scheduler", metavar="ADDR", default=None,
                   help="run the tasks on a Dask cluster, e.g. tcp://host:8786 (its workers need the toolkit and the "
                        "real scans at the same path; default: --jobs local processes)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="report folder (default reports/<timestamp>-<study>; an unfinished one is continued)")
    p.add_argument("--fresh", action="store_true", help="start a new report folder even if an unfinished one exists")
    p.add_argument("--reuse-stale", action="store_true",
                   help="keep stored task results made by other versions of the toolkit or its libraries (default: "
                        "run them again)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _cmd(names: Sequence[str], label: str | None, strict: bool = False) -> Callable[[argparse.Namespace], int]:
    """The command running ``names``; with ``strict`` it exits 1 on a silent stability failure."""
    def run(args: argparse.Namespace) -> int:
        t0 = time.perf_counter()
        scheduler = getattr(args, "scheduler", None)
        try:
            if scheduler is not None:
                DaskEngine(scheduler)  # a bad address or no dask.distributed: one line, before any folder is made
        except ValueError as err:
            print(f"touchpatch: error: --scheduler: {err}", file=sys.stderr)
            return 2
        try:
            d = run_studies(list(args.studies) if getattr(args, "studies", None) else names, name=label,
                            quick=args.quick, meshes=args.meshes, jobs=args.jobs, out=args.out,
                            progress=not args.no_progress, fresh=args.fresh, argv=sys.argv,
                            scheduler=scheduler, reuse_stale=args.reuse_stale)
        except (FolderBusy, EngineLost) as err:
            print(f"touchpatch: error: {err}", file=sys.stderr)
            return 2
        except StudiesInterrupted as stop:
            print(f"touchpatch {args.command}: interrupted; the finished tasks are kept in {stop.folder / 'results'}; "
                  f"the same command continues there (--fresh starts over)", file=sys.stderr)
            return 130
        print(f"report: {d / 'index.html'}  ({time.perf_counter() - t0:.1f} s)")
        numbers = json.loads((d / "numbers.json").read_text())
        found = numbers.get("tasks", {})
        if found.get("skipped"):
            print(f"continued: {found['skipped']} of {found['total']} tasks were finished by an earlier run in {d}",
                  file=sys.stderr)
        if found.get("damaged"):
            print(f"{len(found['damaged'])} damaged stored result(s) were moved aside and run again: "
                  + "; ".join(found["damaged"][:3]) + (" ..." if len(found["damaged"]) > 3 else ""), file=sys.stderr)
        if found.get("stale"):
            print(f"{found['stale']} stored result(s) came from other versions of the toolkit or its libraries and were "
                  f"{'reused (--reuse-stale)' if found.get('reuse_stale') else 'run again'}", file=sys.stderr)
        st = numbers.get("summary", {}).get("stability")
        if st:
            print(f"stability: {sum(st['counts'].values())} cases: "
                  + ", ".join(f"{v} {k}" for k, v in st["counts"].items() if v))
        if st and (st["counts"].get("FAILURE") or st["counts"].get("crash")):
            print(f"stability: {st['counts'].get('FAILURE', 0)} silently wrong and {st['counts'].get('crash', 0)} crashed "
                  "case(s), see the report", file=sys.stderr)
            return 1 if strict else 0
        return 0

    return run


def add_cli(subparsers: argparse._SubParsersAction) -> None:
    """Register ``touchpatch reproduce``, ``touchpatch tradeoff`` and ``touchpatch stability``."""
    p = subparsers.add_parser("reproduce", help="run every study (Tables 3.1-3.3, comparison, trade-off, stability) and write the report")
    _common(p)
    p.add_argument("--studies", nargs="+", choices=list(STUDIES), default=None, help="only these studies")
    p.set_defaults(func=_cmd(list(STUDIES), None))
    p = subparsers.add_parser("tradeoff", help="speed against accuracy: compute time and sensing strategies' robot seconds")
    _common(p)
    p.set_defaults(func=_cmd(["tradeoff", "strategies"], "tradeoff"))
    p = subparsers.add_parser("stability", help="extreme cases: accurate / flagged / overconfident / clear error / FAILURE "
                                                "(exit 1 on a FAILURE or crash)")
    _common(p)
    p.add_argument("--case", metavar="FILE.toml", default=None,
                   help="re-run one case from its file (a report's scenes/st-*.toml) and print its outcome, why and numbers")
    p.add_argument("--json", metavar="OUT.json", type=json_file_option, default=None, help="with --case: also write the case's result as JSON")
    p.set_defaults(func=_stability_cmd(_cmd(["stability"], "stability", strict=True)))


def _stability_cmd(study: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """``touchpatch stability``: the whole study, or with ``--case FILE`` that case alone (exit 2
    on a bad file, 1 on a FAILURE or crash)."""
    def run(args: argparse.Namespace) -> int:
        if not args.case:
            if args.json:
                print("touchpatch stability: error: --json needs --case (the whole study's numbers are in its "
                      "report's numbers.json)", file=sys.stderr)
                return 2
            return study(args)
        whole = [f"--{k.replace('_', '-')}" for k in ("quick", "out", "fresh", "reuse_stale", "scheduler")
                 if getattr(args, k, None)]
        if whole:
            print(f"touchpatch stability: error: {', '.join(whole)} apply to the whole study; --case runs its file as "
                  "it is written (its seeds and settings are in the file)", file=sys.stderr)
            return 2
        try:
            result = stability_case(load_case(args.case))
        except ValueError as err:
            print(f"touchpatch stability: error: {err}", file=sys.stderr)
            return 2
        print(case_summary(result))
        if args.json:
            write_json(Path(args.json), result)
            print(f"wrote {args.json}")
        return 1 if result["outcome"] in ("FAILURE", "crash") else 0

    return run
