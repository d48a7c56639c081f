"""The engines' own cost per job, batched against unbatched, and a Dask run under a worker
killed every 30 s.

    python benchmarks/bench_engine.py [--jobs 20000] [--repeats 3] [--chaos-seconds 150] [--kill-every 30]
    python benchmarks/bench_engine.py --quick       # seconds: small counts, a short chaos run

Overhead: a trivial task (``dict``: a copy of the job, microseconds) runs through each engine
on 2 single-threaded workers, so the wall time per job is the engine's cost per job (submit,
schedule, pickle both ways, the client's bookkeeping) with the 2 workers in parallel. The
start-up of the workers or of the ``LocalCluster`` (loopback, worker processes with nannies)
is not timed: the clock starts at the first outcome. Medians of ``--repeats`` runs, each on a
fresh engine:

- ``inline``: in this process (the task itself, the baseline);
- ``local`` one job per task (the local default) and batched (sized automatically);
- ``dask`` one job per task with every task submitted up front (what the engine did before
  batching: the baseline), one job per task within the in-flight bound, and batched within
  the bound (the Dask default). Target: batched under 0.5 ms per job.

Chaos: jobs of ``--job-seconds`` each (sleep) run on a LocalCluster of 2 worker processes
with nannies, first cleanly, then with a killer thread that SIGKILLs one worker process
every ``--kill-every`` s (the nanny restarts it). The two runs' rows are compared by id:
every job must end once, with the clean run's row, and no job may fail.

The machine is shared; the numbers are medians, not best cases.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import statistics
import threading
import time
from typing import Any, Callable

from toolkit.execution.engine import DaskEngine, Engine, InlineEngine, LocalEngine


def sleepy(job: dict[str, Any]) -> dict[str, Any]:
    """A job of ``job["seconds"]`` s with a row that depends only on the job."""
    time.sleep(job["seconds"])
    return {"scene_id": job["id"], "y": job["x"] ** 2, "h": (job["x"] * 2654435761) % 2**32}


def _per_job_ms(make: Callable[[], Engine], n: int) -> tuple[float, int]:
    """Wall time per job from the first outcome on, ms, and the tasks used (Dask)."""
    engine = make()
    jobs = [{"id": f"j{i:07d}", "x": i} for i in range(n + 1)]
    t0 = None
    count = 0
    for o in engine.run(dict, jobs):
        if o.error is not None:
            raise RuntimeError(f"job {o.job['id']} failed: {o.error['message']}")
        count += 1
        if t0 is None:
            t0 = time.perf_counter()
    assert count == n + 1
    return 1e3 * (time.perf_counter() - t0) / n, getattr(engine, "tasks", 0)


def overhead(n: int, repeats: int, quick: bool) -> dict[str, float]:
    import distributed

    small = max(200, n // 20)  # unbatched runs are slow: fewer jobs
    results: dict[str, float] = {}

    def row(label: str, make: Callable[[], Engine], count: int) -> None:
        runs = [_per_job_ms(make, count) for _ in range(repeats)]
        ms = statistics.median(r[0] for r in runs)
        results[label] = ms
        tasks = f"{runs[0][1]:>7d} tasks" if runs[0][1] else " " * 13
        print(f"  {label:<22s} {count:>8d} jobs {tasks}  {1e3 * ms:9.1f} us/job  (runs: "
              + ", ".join(f"{1e3 * r[0]:.1f}" for r in runs) + ")", flush=True)

    print(f"engine overhead per job (trivial task, 2 single-threaded workers, median of {repeats}):")
    row("inline", InlineEngine, n)
    row("local, 1 job/task", lambda: LocalEngine(2), small)
    row("local, batched", lambda: LocalEngine(2, batch_size=None), n)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as client:
        row("dask, 1 job/task, all", lambda: DaskEngine(client, batch_size=1, in_flight=10**9), small)
        row("dask, 1 job/task", lambda: DaskEngine(client, batch_size=1), small)
        row("dask, batched", lambda: DaskEngine(client), n)
    print(f"  dask batched / unbatched: {results['dask, batched'] / results['dask, 1 job/task']:.3f}, "
          f"/ every task submitted up front: {results['dask, batched'] / results['dask, 1 job/task, all']:.3f}; "
          f"local batched / unbatched: {results['local, batched'] / results['local, 1 job/task']:.3f}")
    ok = results["dask, batched"] < 0.5
    print(f"  target: dask batched < 0.5 ms per job: {'met' if ok else 'NOT met'} ({results['dask, batched']:.4f} ms)")
    return results


def _run(client: Any, jobs: list[dict[str, Any]]) -> tuple[dict[str, dict], list, float]:
    t0 = time.perf_counter()
    rows: dict[str, dict] = {}
    failed = []
    for o in DaskEngine(client).run(sleepy, jobs):
        if o.row is None:
            failed.append((o.job["id"], o.error["type"]))
        elif o.job["id"] in rows:
            raise RuntimeError(f"job {o.job['id']} yielded twice")
        else:
            rows[o.job["id"]] = o.row
    return rows, failed, time.perf_counter() - t0


def chaos(seconds: float, kill_every: float, job_seconds: float) -> bool:
    import distributed

    n = int(seconds * 2 / job_seconds)  # 2 workers
    jobs = [{"id": f"j{i:06d}", "x": i, "seconds": job_seconds} for i in range(n)]
    print(f"\nchaos: {n} jobs of {job_seconds} s on 2 worker processes (nannies), one worker SIGKILLed every {kill_every:g} s")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as client:
        clean, clean_failed, clean_wall = _run(client, jobs)
        print(f"  clean run: {len(clean)} rows, {len(clean_failed)} failed, {clean_wall:.1f} s", flush=True)
        stop = threading.Event()
        kills: list[tuple[float, int]] = []
        rng = random.Random(7)
        t0 = time.perf_counter()

        def killer() -> None:
            while not stop.wait(kill_every):
                try:
                    pids = list(client.run(os.getpid).values())
                except Exception:  # a worker between restarts: try at the next tick
                    continue
                pid = rng.choice(pids)
                os.kill(pid, signal.SIGKILL)
                kills.append((time.perf_counter() - t0, pid))
                print(f"  killed worker pid {pid} at {kills[-1][0]:.0f} s", flush=True)

        thread = threading.Thread(target=killer, daemon=True)
        thread.start()
        try:
            rows, failed, wall = _run(client, jobs)
        finally:
            stop.set()
            thread.join()
    same = rows == clean and not failed and not clean_failed
    print(f"  run with kills: {len(rows)} rows, {len(failed)} failed {failed[:5]}, {wall:.1f} s, {len(kills)} kills")
    print(f"  rows identical by id to the clean run: {same} ({sum(rows.get(k) == v for k, v in clean.items())} of {len(clean)})")
    return same and len(kills) >= 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, default=20000, help="jobs per batched overhead run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chaos-seconds", type=float, default=150.0, help="length of a clean chaos run, s (0: skip)")
    ap.add_argument("--kill-every", type=float, default=30.0, help="seconds between worker kills")
    ap.add_argument("--job-seconds", type=float, default=0.05)
    ap.add_argument("--quick", action="store_true", help="small counts and a 20 s chaos run with a kill every 6 s")
    args = ap.parse_args()
    if args.quick:
        args.jobs, args.repeats, args.chaos_seconds, args.kill_every = 4000, 1, 20.0, 6.0
    overhead(args.jobs, args.repeats, args.quick)
    if args.chaos_seconds > 0:
        ok = chaos(args.chaos_seconds, args.kill_every, args.job_seconds)
        print(f"  chaos: {'same results as the clean run' if ok else 'FAILED'}")


if __name__ == "__main__":
    main()
