"""``touchpatch explore FILE.toml [FILE2.toml ...]``: explore objects from the command line,
with the exit status of ``touchpatch sweep``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from ..execution.engine import DaskEngine, Engine, EngineLost, InlineEngine, LocalEngine
from ..execution.tasks import FolderBusy
from ..mesh import MeshFileError
from ..cli import check_out_folder, error_text, int_option, meshes_dir_option
from ..scene import MESHES_ENV, SceneError
from .compare import describe_counts, describe_saving, describe_targets
from .merge import MIN_SITES
from .reach import NothingReachable
from .run import STRATEGIES, ExploreError, ExploreOutcome, explore_many
from .spec import ExploreSpecError, parse_explore

#: Exit status of ``touchpatch explore`` (also in its ``--help`` and docs/explore.md).
EXIT_COMPLETE = 0
EXIT_JOB_ERRORS = 1
EXIT_BAD_INPUT = 2
EXIT_INCOMPLETE = 3
EXIT_INTERRUPTED = 130

EXIT_EPILOG = f"""exit status:
  {EXIT_COMPLETE:<4} complete: every object and strategy spent its budget; the merged models are written
  {EXIT_JOB_ERRORS:<4} some strategy's loop raised (the error is printed); its finished sites are stored and
       it continues on the next start
  {EXIT_BAD_INPUT:<4} bad input (a file, a key, a missing mesh, an approach region from which nothing is
       reachable, a budget too small for three sites, a folder in use) or a lost engine (the
       Dask scheduler died or cannot be reached); every stored site is kept
  {EXIT_INCOMPLETE:<4} incomplete: a strategy ended before its budget was spent (no reachable site left,
       too many failed sites) or has fewer than three sites (a partial model: the patches alone,
       no merged surface)
  {EXIT_INTERRUPTED:<4} interrupted (Ctrl-C): the report, view and model of what finished are written
A second run of the same command touches only the sites not yet stored."""

#: Default folder of the outputs, under the folder the command runs in.
DEFAULT_OUT = Path("reports") / "explore"


def make_engine(jobs: int | None, scheduler: str | None, n_jobs: int) -> Engine:
    """The engine for ``--jobs`` / ``--scheduler`` and ``n_jobs`` jobs (one per object and
    strategy): Dask with a scheduler; this process for ``--jobs 0`` or a single job; else
    local processes, ``--jobs`` of them (default one per job, at most every core)."""
    if scheduler is not None:
        return DaskEngine(scheduler)
    if jobs is not None and jobs < 0:
        raise ValueError(f"--jobs must be >= 0, got {jobs}")
    if jobs == 0 or n_jobs <= 1:
        return InlineEngine()
    return LocalEngine(min(n_jobs, jobs if jobs is not None else max(1, os.cpu_count() or 1)))


def _folders(files: list[str], out: str | None) -> list[Path]:
    """Per file its output folder: ``--out`` itself for one file, ``--out/<name>`` for several
    (default ``reports/explore/<name>``)."""
    specs = [parse_explore(f) for f in files]
    if len(specs) == 1:
        return [Path(out) if out else DEFAULT_OUT / specs[0].name]
    base = Path(out) if out else DEFAULT_OUT
    names = [s.name for s in specs]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ExploreError(f"several exploration files are named {dupes}: their outputs would share a folder "
                           "(give each its own explore.name)")
    return [base / n for n in names]


def _mm(v: Any, fmt: str = ".3f") -> str:
    return "-" if v is None else f"{v:{fmt}} mm"


def _line(strategy: str, res: ExploreOutcome) -> str:
    run = res.runs[strategy]
    e = run.history[-1] if run.history else {}
    robot = "" if run.robot_s is None else f", {run.robot_s:.0f} robot s"
    failed = f" ({len(run.failed)} failed)" if run.failed else ""
    # touched_now is known when the loop finished in this call (not after a Ctrl-C or a raise)
    earlier = len(run.sites) + len(run.failed) - run.touched_now if strategy in res.jobs else 0
    if earlier > 0:
        failed += f" ({earlier} from an earlier run)"
    if not e:
        return f"  {strategy:<8} no site touched ({run.stop})"
    model = "" if e.get("merge_error") is None else f"; no merged surface: {e['merge_error']}"
    curv = "-" if e.get("curvature_rel_median") is None else f"{100 * e['curvature_rel_median']:.1f} %"
    normal = "-" if e.get("normal_deg_mean") is None else f"{e['normal_deg_mean']:.2f} deg"
    return (f"  {strategy:<8} {len(run.sites)} sites{failed}{robot}: coverage {100 * e['coverage']:.1f} %, "
            f"Chamfer {_mm(e.get('chamfer_mm'))}, Hausdorff {_mm(e.get('hausdorff_mm'))}, normal {normal}, "
            f"curvature (median rel.) {curv}; stopped: {run.stop}{model}")


def _shown(path: Path) -> str:
    """``path`` relative to the working folder when it is inside it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def print_outcome(res: ExploreOutcome) -> None:
    """The summary of one exploration on stdout (problems on stderr)."""
    mi = res.mesh_info
    holes = f", {mi['holes']} holes (sites keep clear of them)" if mi.get("holes") else ""
    print(f"explore {res.spec.name}: budget {res.budget.label() if res.budget else '-'}, reachable surface "
          f"{res.reach_samples} samples{holes}")
    for s in STRATEGIES:
        if s in res.runs:
            print(_line(s, res))
    cmp = res.comparison
    if cmp is not None:
        what = describe_targets(cmp)
        if cmp["sites"].get("active") is None:
            print(f"  active does not reach {what} together within its {len(res.runs['active'].sites)} sites; "
                  f"uniform {describe_counts(cmp, 'uniform')}")
        else:
            saving = describe_saving(cmp)
            print(f"  to reach {what} together: active {describe_counts(cmp, 'active')}, uniform "
                  f"{describe_counts(cmp, 'uniform')}" + (f": {saving}" if saving else ""))
    for s, err in res.errors.items():
        print(f"touchpatch explore: {res.spec.name} {s} raised {err.get('type')}: {err.get('message')}; its finished "
              "sites are stored and it continues on the next start", file=sys.stderr)
    for s, run in res.runs.items():
        if 0 < len(run.sites) < MIN_SITES:
            print(f"note: {res.spec.name} {s}: only {len(run.sites)} sites, a partial model (the patches alone, "
                  "no merged surface)", file=sys.stderr)
    if "report" in res.files:
        print(f"report: {_shown(res.files['report'])}")
    if "view" in res.files:
        print(f"view: {_shown(res.files['view'])} (interactive 3D view, self-contained: opens offline in a browser)")
    shown = [res.files[k] for k in sorted(res.files) if k.endswith(".merged_ply") or k.endswith(".merged_obj")]
    if shown:
        print("merged: " + ", ".join(_shown(f) for f in shown))


def _cmd_explore(args: argparse.Namespace) -> int:
    try:
        check_out_folder(args.out)
        folders = _folders(args.files, args.out)
        n_jobs = sum(len(parse_explore(f).strategies) if args.strategy is None else (2 if args.strategy == "both" else 1)
                     for f in args.files)
        engine = make_engine(args.jobs, args.scheduler, n_jobs)
        results = explore_many(args.files, folders, meshes_dir=args.meshes, strategy=args.strategy, engine=engine,
                               progress=not args.quiet, sites=args.sites, every=args.every)
    except KeyboardInterrupt:  # while preparing: explore_many finalises an interrupt of the loops itself
        print("interrupted before any site was touched; run the same command again to start", file=sys.stderr)
        return EXIT_INTERRUPTED
    except EngineLost as err:
        print(f"touchpatch explore: error: {err}; the finished sites are stored: run the same command again to "
              "continue", file=sys.stderr)
        return EXIT_BAD_INPUT
    except MeshFileError as err:
        hint = "" if "not found" not in str(err) or args.meshes else f" (give --meshes DIR or set ${MESHES_ENV})"
        print(f"touchpatch explore: error: {err}{hint}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (ExploreSpecError, ExploreError, SceneError, NothingReachable, FolderBusy, ValueError, OSError) as err:
        print(f"touchpatch explore: error: {error_text(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for res in results:
        print_outcome(res)
    if args.show:
        from .view import NoDisplay, show

        res = results[0]
        shown = next((s for s in ("active", "uniform") if s in res.runs and res.runs[s].sites), None)
        if shown is not None:
            try:
                show(res.mesh, res.models.get(shown), res.runs[shown].sites)
            except NoDisplay as err:
                print(f"touchpatch explore: --show: {err}", file=sys.stderr)
    if any(r.interrupted for r in results):
        done = sum(len(run.sites) for r in results for run in r.runs.values())
        print(f"interrupted: {done} sites stored; run the same command again to continue")
        return EXIT_INTERRUPTED
    if any(r.errors for r in results):
        return EXIT_JOB_ERRORS
    short = [f"{r.spec.name} {s} ({run.stop}, {len(run.sites)} sites)" for r in results for s, run in r.runs.items()
             if run.stop != "budget" or len(run.sites) < MIN_SITES]
    if short:
        print("incomplete: " + "; ".join(short) + " ended before its budget was spent or with a partial model")
        return EXIT_INCOMPLETE
    return EXIT_COMPLETE


def add_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``touchpatch explore FILE.toml [...] [--out DIR] [--strategy S] [--sites N] ...``."""
    p = subparsers.add_parser(
        "explore", help="touch an object at many sites, merge the patches into one surface and measure it against the mesh",
        description="Touch an object at site after site (uniform or active choice), merge the local patches into one "
                    "surface model and measure it against the mesh (docs/explore.md). Every site is stored as it "
                    "finishes; a second run resumes. Several files run as a sweep (one job per object and strategy).",
        epilog=EXIT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", metavar="FILE.toml", help="exploration files (docs/explore.md)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (default reports/explore/<name>); with several files, the folder of their "
                        "<name>/ folders; a second run resumes it")
    p.add_argument("--strategy", choices=(*STRATEGIES, "both"), default=None, help="how sites are chosen (default: the file's)")
    p.add_argument("--sites", type=int, default=None, metavar="N", help="budget of N sites instead of the file's (N >= 3)")
    p.add_argument("--every", type=int_option(1, "sites between measurements"), default=None, metavar="K",
                   help="merge and measure after every K sites (default after 3, 4, 6, 8, 12, 16, 24, ... sites)")
    p.add_argument("--meshes", metavar="DIR", type=meshes_dir_option, default=None, help=f"folder searched first for relative mesh paths (also ${MESHES_ENV})")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=int, default=None, metavar="N",
                       help="local worker processes (default: one per object and strategy, at most every core; 0 = "
                            "in this process)")
    where.add_argument("--scheduler", metavar="ADDR", default=None,
                       help="Dask scheduler, e.g. tcp://host:8786 (its workers need the meshes and the output folder "
                            "at the same paths)")
    p.add_argument("--show", action="store_true",
                   help="open the result in Open3D's viewer when a display is present (else the HTML view)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd_explore)
    return p
