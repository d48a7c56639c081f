"""``touchpatch sweep SPEC.toml``: run a sweep from the command line, with its exit status."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


from ..execution.engine import EngineLost
from ..execution.store import DB_NAME
from ..execution.tasks import FolderBusy
from ..cli import check_out_folder, error_text, int_option, meshes_dir_option
from ..scene import MESHES_ENV, SceneError
from .run import SweepInterrupted, make_engine, run_sweep
from .spec import SweepSpecError, parse_sweep_spec


# ----------------------------------------------------------------------------- CLI


#: Exit status of ``touchpatch sweep`` (also in its ``--help`` and docs/sweep.md).
EXIT_COMPLETE = 0
EXIT_SCENE_ERRORS = 1
EXIT_BAD_INPUT = 2
EXIT_INCOMPLETE = 3
EXIT_INTERRUPTED = 130

EXIT_EPILOG = f"""exit status:
  {EXIT_COMPLETE:<4} complete: every scene of the plan is stored and none raised
  {EXIT_SCENE_ERRORS:<4} some scenes raised (listed in OUT/errors.json); they run again on the next start
  {EXIT_BAD_INPUT:<4} bad input (spec, options, meshes, a folder in use) or a lost engine (the Dask
       scheduler died or cannot be reached); every stored scene is kept
  {EXIT_INCOMPLETE:<4} incomplete: --limit stopped the run before every scene was stored
  {EXIT_INTERRUPTED:<4} interrupted (Ctrl-C): the table and the report of what finished are written
A second run of the same command computes only the scenes not yet stored."""


#: Where a sweep's folder went by default before it moved under ``reports/`` (its store kept there
#: is continued there: :func:`default_sweep_dir`).
LEGACY_SWEEPS_DIR = Path("sweeps")


def default_sweep_dir(name: str) -> Path:
    """A sweep's default folder under the current directory: ``reports/sweeps/<name>``; or
    ``sweeps/<name>``, where earlier versions put it, when a sweep's store is there and none
    under ``reports/`` (so that the same command still continues it, and says where)."""
    new, old = Path("reports") / "sweeps" / name, LEGACY_SWEEPS_DIR / name
    if not new.exists() and (old / DB_NAME).is_file():
        print(f"note: continuing the sweep stored in {old}/ (where earlier versions put it; a new sweep goes to "
              f"{new.parent}/)", file=sys.stderr)
        return old
    return new


def _cmd_sweep(args: argparse.Namespace) -> int:
    try:
        check_out_folder(args.out)
        spec = parse_sweep_spec(args.spec)
        engine = make_engine(args.jobs, args.scheduler)
        out = Path(args.out) if args.out else default_sweep_dir(spec.name)
        res = run_sweep(spec, out, engine=engine, limit=args.limit, progress=not args.quiet, meshes_dir=args.meshes,
                        fmt=args.format, report=not args.no_report, reuse_stale=args.reuse_stale)
    except SweepInterrupted as stop:
        print(f"interrupted while {stop.phase}; the finished scenes are stored: run the same command again to "
              "write it", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:  # while planning: run_sweep finalises an interrupt of the scenes itself
        print("interrupted while planning; the finished scenes are stored: run the same command again to continue",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except EngineLost as err:
        print(f"touchpatch sweep: error: {err}; the finished scenes are stored: run the same command again to continue",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    except (SweepSpecError, SceneError, ValueError, OSError, FolderBusy) as err:
        print(f"touchpatch sweep: error: {error_text(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for m in res.plan.meshes:
        if len(m.selection) < spec.points["per_mesh"]:
            print(f"note: mesh {m.label}: {len(m.selection)} of {spec.points['per_mesh']} reference points "
                  f"(skipped candidates: {m.selection.skipped})", file=sys.stderr)
    total = len(res.plan.jobs)
    print(f"sweep {spec.name}: {total} scenes ({len(res.plan.meshes)} meshes x points x {len(spec.settings)} settings); "
          f"computed {res.ran}, already stored {res.skipped}, {res.wall_s:.1f} s on {res.engine} ({res.workers} worker{'s' * (res.workers != 1)})")
    print("status: " + (", ".join(f"{k} {v}" for k, v in sorted(res.counts.items()) if v) or "no scene stored"))
    if res.damaged:
        print(f"{len(res.damaged)} damaged result records were moved aside and run again: "
              + "; ".join(str(d) for d in res.damaged[:3]) + (" ..." if len(res.damaged) > 3 else ""),
              file=sys.stderr)
    if res.stale:
        print(f"{res.stale} stored results came from other versions of the toolkit or its libraries and were "
              f"{'reused (--reuse-stale)' if args.reuse_stale else 'run again'}", file=sys.stderr)
    if res.table:
        print(f"results: {res.table}")
    if res.report:
        print(f"report: {res.report}")
    if res.errors:
        print(f"{len(res.errors)} scenes raised (see {out / 'errors.json'}); they run again on the next start", file=sys.stderr)
    if res.interrupted:
        print(f"interrupted: {res.stored} of {total} scenes stored; run the same command again to continue")
        return EXIT_INTERRUPTED
    if not res.complete:
        print(f"incomplete: {total - res.stored} scenes left; run the same command again to continue")
    if res.errors:
        return EXIT_SCENE_ERRORS
    return EXIT_COMPLETE if res.complete else EXIT_INCOMPLETE


def add_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``touchpatch sweep SPEC.toml [--scheduler ADDR] [--jobs N] [--out DIR] [--meshes DIR]``."""
    p = subparsers.add_parser("sweep", help="validate over meshes x reference points x settings (local or Dask)",
                              description="Validate over meshes x reference points x settings, on local processes or a "
                                          "Dask cluster (docs/sweep.md). Every finished scene is stored at once.",
                              epilog=EXIT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", help="sweep spec (.toml); see docs/sweep.md")
    p.add_argument("--scheduler", metavar="ADDR", default=None, help="Dask scheduler, e.g. tcp://host:8786 (default: local processes)")
    p.add_argument("--jobs", type=int_option(0, "0: in this process"), default=None, metavar="N", help="local worker processes (default: every core; 0 = in this process)")
    p.add_argument("--out", metavar="DIR", default=None, help="sweep folder (default reports/sweeps/<name>); a second run resumes it")
    p.add_argument("--meshes", metavar="DIR", type=meshes_dir_option, default=None, help=f"folder searched first for relative mesh paths (also ${MESHES_ENV})")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="compute at most N new scenes, then stop")
    p.add_argument("--format", choices=("auto", "parquet", "csv"), default="auto", help="results table format (default auto: parquet if pyarrow, else csv)")
    p.add_argument("--no-report", action="store_true", help="do not write the summary report")
    p.add_argument("--reuse-stale", action="store_true",
                   help="keep stored results of other toolkit or library versions instead of running them again")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)
    return p
