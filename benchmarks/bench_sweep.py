"""Sweep throughput: scenes per second per core, scaling from 1 to 2 workers, the per-scene
overhead of the Dask engine against the local one, and what the per-worker cache saves.

    python benchmarks/bench_sweep.py [--spec experiments/sweeps/builtins.toml] [--scenes 96] [--repeats 3]

The spec is planned once (reference points chosen, scene files written to a temporary
folder); then the same jobs (the first ``--scenes`` of the plan, spread over its meshes) run
on each engine ``--repeats`` times, every time with fresh workers, and the medians are
printed:

- ``inline``: in this process, one thread (no pool), the cache warm after the first scene;
- ``local`` with 1 and 2 spawned worker processes (``--jobs``), wall time including the
  workers' start-up (imports, first mesh load), and the same without it (from the first
  result on);
- ``dask`` on a ``LocalCluster`` of 1 and 2 single-threaded worker processes on loopback
  (cluster start-up not timed), so the difference to ``local`` is the engine's own cost;
- the cache: one scene through ``run_scene`` (loads the mesh and builds the ray-casting
  scene each time) against the worker's cached pipeline.

The machine is shared; the numbers are medians, not best cases.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from toolkit.scene import parse_scene, run_scene
from toolkit.sweep import parse_sweep_spec, plan_sweep
from toolkit.execution.engine import DaskEngine, InlineEngine, LocalEngine
from toolkit.sweep.worker import clear_worker_cache, evaluate_job, evaluate_scene

ROOT = Path(__file__).resolve().parents[1]


def _spread(jobs: list[dict[str, Any]], n: int) -> list[dict[str, Any]]:
    """``n`` jobs taken round-robin over the meshes (so every worker sees several meshes)."""
    by_mesh: dict[str, list] = {}
    for j in jobs:
        by_mesh.setdefault(j["columns"]["mesh"], []).append(j)
    out: list[dict[str, Any]] = []
    while len(out) < n and any(by_mesh.values()):
        for lst in by_mesh.values():
            if lst and len(out) < n:
                out.append(lst.pop(0))
    return out


def _time(make_engine: Callable[[], Any], jobs: list[dict[str, Any]]) -> tuple[float, float, int]:
    """Wall time of all jobs, wall time from the first result on, and errors."""
    engine = make_engine()
    t0 = time.perf_counter()
    first = None
    errors = 0
    for o in engine.run(evaluate_job, jobs):
        if first is None:
            first = time.perf_counter()
        errors += o.error is not None
    t1 = time.perf_counter()
    return t1 - t0, t1 - (first or t0), errors


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spec", default=str(ROOT / "experiments" / "sweeps" / "builtins.toml"))
    ap.add_argument("--meshes", default=None, help="folder of relative mesh paths")
    ap.add_argument("--scenes", type=int, default=96)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-dask", action="store_true")
    args = ap.parse_args()
    spec = parse_sweep_spec(args.spec)
    with tempfile.TemporaryDirectory() as tmp:
        plan = plan_sweep(spec, Path(tmp), args.meshes)
        jobs = _spread(plan.jobs, args.scenes)
        n = len(jobs)
        print(f"spec {args.spec}: {n} scenes of {len(plan.jobs)} over {len({j['columns']['mesh'] for j in jobs})} meshes; "
              f"{os.cpu_count()} cores; median of {args.repeats} runs")

        # the cache: run_scene (mesh and scene rebuilt) against the cached pipeline, on a YCB
        # scan when the shared meshes are there (a built-in mesh is cheap to generate)
        f = jobs[0]["scene_file"]
        pear, shared = ROOT / "experiments" / "scenes" / "pear.toml", ROOT.parent / "shared" / "meshes"
        if (shared / "016_pear_nontextured.ply").is_file():
            os.environ.setdefault("TOUCHPATCH_MESHES", str(shared))
            f = str(pear)
        clear_worker_cache()
        evaluate_scene(parse_scene(f))  # warm: imports, first load
        cold = statistics.median(_wall(lambda: run_scene(f)) for _ in range(5))
        warm = statistics.median(_wall(lambda: evaluate_scene(parse_scene(f))) for _ in range(5))
        print(f"one scene ({Path(f).name}): run_scene {cold * 1e3:.0f} ms, cached worker pipeline {warm * 1e3:.0f} ms "
              f"(cache saves {100 * (1 - warm / cold):.0f} %)")

        results: dict[str, tuple[float, float]] = {}

        def bench(label: str, make: Callable[[], Any], clear: Callable[[], Any] = clear_worker_cache) -> None:
            runs = []
            for _ in range(args.repeats):
                clear()  # every run loads its meshes afresh
                runs.append(_time(make, jobs))
            wall = statistics.median(r[0] for r in runs)
            steady = statistics.median(r[1] for r in runs)
            errs = max(r[2] for r in runs)
            results[label] = (wall, steady)
            print(f"  {label:18s} wall {wall:6.2f} s  {n / wall:6.1f} scenes/s   from first result {steady:6.2f} s"
                  + (f"   ERRORS {errs}" if errs else ""))

        print("engine              (scenes/s over the whole run, start-up included)")
        bench("inline (1 thread)", InlineEngine)
        bench("local --jobs 1", lambda: LocalEngine(1))
        bench("local --jobs 2", lambda: LocalEngine(2))
        if not args.no_dask:
            from distributed import Client, LocalCluster

            for w in (1, 2):
                with LocalCluster(n_workers=w, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, Client(cluster) as client:
                    # the first run of a fresh cluster imports the toolkit in its workers: run a
                    # few scenes untimed so that the Dask figure is the engine, not the imports
                    list(DaskEngine(client).run(evaluate_job, jobs[: 2 * w]))
                    bench(f"dask {w} worker" + ("s" if w > 1 else ""), lambda: DaskEngine(client),
                          clear=lambda: client.run(clear_worker_cache))

    inline = results["inline (1 thread)"][0]
    l1, l2 = results["local --jobs 1"][0], results["local --jobs 2"][0]
    print(f"per core: {n / inline:.1f} scenes/s inline, {n / l1:.1f} scenes/s in one worker process")
    print(f"scaling 1 -> 2 workers (local): x{l1 / l2:.2f} (ideal x2.00; steady x{results['local --jobs 1'][1] / results['local --jobs 2'][1]:.2f})")
    if not args.no_dask:
        for w, lab in ((1, "local --jobs 1"), (2, "local --jobs 2")):
            d = results[f"dask {w} worker" + ("s" if w > 1 else "")]
            over = (d[1] - results[lab][1]) / n
            print(f"dask overhead vs local, {w} worker{'s' if w > 1 else ''}: {over * 1e3:+.1f} ms per scene "
                  f"(steady state; warm Dask workers against freshly started local ones: "
                  f"{(d[0] - results[lab][0]) / n * 1e3:+.1f} ms per scene over the whole run)")
        print(f"dask scaling 1 -> 2 workers: x{results['dask 1 worker'][0] / results['dask 2 workers'][0]:.2f}")
    return 0


def _wall(fn: Callable[[], Any]) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


if __name__ == "__main__":
    raise SystemExit(main())
