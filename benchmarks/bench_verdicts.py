"""Do the speed/accuracy study's verdicts reproduce? Its compute part runs twice, and the
verdicts, fronts and per-stage timings of the two runs are printed side by side.

    python benchmarks/bench_verdicts.py [--full] [--jobs 2]

Each run is the study's own task list (``touchpatch tradeoff``, quick settings unless
``--full``: every setting in every one of the repetitions, interleaved, each factor beside
the baseline) on fresh worker processes, into a temporary folder. Printed: how many
"never worth it" verdicts (with who beats whom) and front memberships agree between the
runs (the verdicts must all agree: the exit status is 1 otherwise), and for every stage and
setting the median and quartiles of both runs, with the ratio of the medians and the
paired ratio to the baseline in each run. The machine is shared; the timings are what it
gave.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from toolkit.execution.tasks import run_tasks
from toolkit.studies.common import Config
from toolkit.studies.tradeoff import MIN_GAIN, REPETITIONS, STAGES, tradeoff_summary, tradeoff_tasks


def _run(quick: bool, jobs: int, folder: Path) -> tuple[list[dict], dict, float]:
    t0 = time.perf_counter()
    outcome = run_tasks(tradeoff_tasks(Config(quick=quick)), folder, jobs=jobs, progress=False)
    wall = time.perf_counter() - t0
    if outcome.errors:
        raise SystemExit(f"tasks raised: {sorted(outcome.errors)}")
    rows, verdicts = tradeoff_summary(outcome.results, quick)
    return rows, verdicts, wall


def _flat(verdicts: dict, keys: tuple[str, ...]) -> dict[tuple[str, str], tuple]:
    return {(f, label): tuple(str(v[k]) for k in keys) for f, m in verdicts.items() for label, v in m.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="the study's full settings (default: quick)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    args = ap.parse_args()
    quick = not args.full
    with tempfile.TemporaryDirectory() as tmp:
        runs = [_run(quick, args.jobs, Path(tmp) / f"run{i}") for i in (1, 2)]
    (rows1, v1, wall1), (rows2, v2, wall2) = runs
    n_tasks = len(tradeoff_tasks(Config(quick=quick)))
    print(f"{'quick' if quick else 'full'} settings: {n_tasks} scenes per run ({REPETITIONS} repetitions), "
          f"{args.jobs} workers; wall {wall1:.1f} s and {wall2:.1f} s; clearly faster = paired median ratio "
          f"<= {1 - MIN_GAIN:g} and 75th percentile < 1\n")

    never1, never2 = _flat(v1, ("never_worth_it", "beaten_by")), _flat(v2, ("never_worth_it", "beaten_by"))
    front1, front2 = _flat(v1, ("front_curv", "front_patch")), _flat(v2, ("front_curv", "front_patch"))
    agree = [k for k in never1 if never1[k] == never2.get(k)]
    agree_front = [k for k in front1 if front1[k] == front2.get(k)]
    print(f"'never worth it' verdicts (with who beats whom) agreeing: {len(agree)} of {len(never1)}")
    print(f"front memberships (curvature, patch) agreeing: {len(agree_front)} of {len(front1)}")
    for k in never1:  # every "never worth it" of either run, and every disagreement
        if "True" in (never1[k][0], never2.get(k, ("",))[0]) or never1[k] != never2.get(k):
            print(f"  {k[0]:28s} {k[1]:34s} run 1: {never1[k]}  run 2: {never2.get(k)}")
    for k in front1:
        if front1[k] != front2.get(k):
            print(f"  front {k[0]:22s} {k[1]:34s} run 1: {front1[k]}  run 2: {front2.get(k)}")

    by2 = {r["label"]: r for r in rows2}
    for st, name in STAGES.items():
        print(f"\n{name} (ms per scene): median (25th-75th percentile), run 1 | run 2 | run 2 / run 1"
              + (" | paired x baseline, run 1 | run 2" if st == "pipeline" else ""))
        for r in rows1:
            q = by2.get(r["label"])
            if q is None:
                continue
            line = (f"  {r['label']:40s} {r[st + '_text']:>22s} | {q[st + '_text']:>22s} | "
                    f"{q[st + '_ms'] / r[st + '_ms']:5.2f}")
            if st == "pipeline":
                line += f" | {r['time_ratio']:5.2f} | {q['time_ratio']:5.2f}"
            print(line)
    return 0 if len(agree) == len(never1) else 1


if __name__ == "__main__":
    sys.exit(main())
