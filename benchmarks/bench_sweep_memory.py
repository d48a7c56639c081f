"""A sweep on a 1M-face mesh within a 2 GB per-worker budget: peak memory and time per scene.

    python benchmarks/bench_sweep_memory.py [--faces 1000000] [--points 200] [--budget-mb 1024]
                                            [--limit-mb 2048] [--baseline DIR --baseline-scenes 12]

A closed ellipsoid of semi-axes 120 x 90 x 60 mm is built from a subdivided icosphere with at
least ``--faces`` triangles (1.31M for the default), written as PLY (mm) into a temporary
folder, never committed. A one-mesh sweep with ``--points`` reference points and one setting
is then planned and run, each part in a fresh subprocess so that its peak resident memory
(``ru_maxrss``) is its own:

- ``plan``: the client choosing the points (inline, :func:`toolkit.sweep.plan_sweep`), then
  planning again (read back from ``plan/``);
- ``worker``: every scene, one after the other, through :func:`toolkit.sweep.worker.evaluate_job`
  in one worker thread whose scene budget is ``--budget-mb`` (``$TOUCHPATCH_SCENE_BUDGET_MB``);
  the time per scene (median, and the cell-building stage ``t_cell_s``), the cells built,
  the scenes released and the cache's own estimate of its peak are printed with the peak RSS.

``--baseline DIR`` runs the first ``--baseline-scenes`` scenes of the same jobs in the same way
with the toolkit found in ``DIR`` (for example an export of the code before the bounded cache:
``git archive <commit> toolkit | tar -x -C DIR``), side by side: its RSS grows by a whole-mesh
scene per cell (keep the count small: about 170 MB a cell here).

The figure that counts: the worker's peak RSS against ``--limit-mb`` (2048: the issue's
per-worker budget). The machine is shared; times are medians.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KB on Linux


def build_mesh(faces: int, folder: Path) -> Path:
    """A closed ellipsoid with at least ``faces`` triangles, as PLY in mm."""
    import numpy as np
    import trimesh

    sub = max(1, int(np.ceil(np.log(max(faces, 20) / 20.0) / np.log(4.0))))
    ico = trimesh.creation.icosphere(subdivisions=sub, radius=1.0)
    v = np.asarray(ico.vertices) / np.linalg.norm(ico.vertices, axis=1, keepdims=True) * [120.0, 90.0, 60.0]
    path = folder / f"ellipsoid_{len(ico.faces)}.ply"
    trimesh.Trimesh(v, ico.faces, process=False).export(str(path))
    return path


SPEC = """
[sweep]
name = "memory"
[points]
per_mesh = {points}
approach = "normal"
[[meshes]]
path = "{mesh}"
name = "big"
[scene.sampling]
azimuths_deg = [0, 60, 120]
tilts_deg = [0, 10, -10]
half_length_mm = 5.0
spacing_mm = 0.5
verify_curves = 2
[scene.sensor]
noise_mm = 0.01
"""


def child_plan(folder: Path) -> None:
    from toolkit.sweep import parse_sweep_spec, plan_sweep

    spec = parse_sweep_spec(folder / "spec.toml")
    t0 = time.perf_counter()
    plan = plan_sweep(spec, folder / "out")
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    again = plan_sweep(spec, folder / "out")
    second = time.perf_counter() - t0
    assert again.ids == plan.ids and all(m.stored for m in again.meshes)
    with open(folder / "jobs.pkl", "wb") as fh:
        pickle.dump(plan.jobs, fh)
    print(json.dumps({"points": len(plan.meshes[0].selection), "scenes": len(plan.jobs), "choose_s": first,
                      "read_back_s": second, "peak_mb": _peak_mb()}))


def child_worker(folder: Path, limit: int | None) -> None:
    from toolkit.sweep.worker import evaluate_job, worker_cache

    with open(folder / "jobs.pkl", "rb") as fh:
        jobs = pickle.load(fh)
    if limit is not None:
        jobs = jobs[:limit]
    times, cells, statuses = [], [], {}
    for job in jobs:
        t0 = time.perf_counter()
        row = evaluate_job(job)
        times.append(time.perf_counter() - t0)
        cells.append(row.get("t_cell_s", 0.0))
        statuses[row["status"]] = statuses.get(row["status"], 0) + 1
    cache = worker_cache()
    pool = getattr(cache, "pool", None)
    sensors = sum(len(c) for _, c in cache.meshes.values())
    whole = sum(c.beyond_builds for _, c in cache.meshes.values()) if hasattr(cache, "pool") else None
    print(json.dumps({
        "scenes": len(jobs), "beyond_builds": whole, "median_s": statistics.median(times), "first_s": times[0], "total_s": sum(times),
        "median_cell_s": statistics.median(cells), "max_cell_s": max(cells), "statuses": statuses, "cells": sensors,
        "evictions": getattr(pool, "evictions", None),
        "estimated_peak_mb": None if pool is None else pool.peak_bytes / 2**20,
        "budget_mb": None if pool is None else pool.budget_bytes / 2**20,
        "peak_mb": _peak_mb(),
    }))


def _run(mode: str, folder: Path, pythonpath: Path, env: dict[str, str], *extra: str) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", mode, "--folder", str(folder), *extra]
    out = subprocess.run(cmd, env={**os.environ, **env, "PYTHONPATH": str(pythonpath)}, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"{mode} child failed ({out.returncode}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=1_000_000)
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--budget-mb", type=float, default=1024.0, help="scene budget of the worker (default 1024)")
    ap.add_argument("--limit-mb", type=float, default=2048.0, help="per-worker memory limit checked (default 2048)")
    ap.add_argument("--baseline", type=Path, default=None, help="a folder holding another toolkit/ to run side by side")
    ap.add_argument("--baseline-scenes", type=int, default=12)
    ap.add_argument("--child", choices=("plan", "worker"), help=argparse.SUPPRESS)
    ap.add_argument("--folder", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--scenes", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child == "plan":
        return child_plan(args.folder)
    if args.child == "worker":
        return child_worker(args.folder, args.scenes)

    with tempfile.TemporaryDirectory(prefix="bench_sweep_memory_") as tmp:
        folder = Path(tmp)
        t0 = time.perf_counter()
        mesh = build_mesh(args.faces, folder)
        n_faces = int(mesh.stem.split("_")[1])
        print(f"mesh: ellipsoid 120 x 90 x 60 mm, {n_faces} faces ({time.perf_counter() - t0:.1f} s to build), {mesh.stat().st_size / 2**20:.0f} MB PLY")
        (folder / "spec.toml").write_text(SPEC.format(points=args.points, mesh=mesh), encoding="utf-8")
        env = {"TOUCHPATCH_SCENE_BUDGET_MB": f"{args.budget_mb:g}", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
        plan = _run("plan", folder, ROOT, env)
        print(f"plan (client): {plan['points']} points, {plan['scenes']} scenes; choosing {plan['choose_s']:.1f} s, "
              f"reading back {plan['read_back_s']:.3f} s; peak RSS {plan['peak_mb']:.0f} MB")
        w = _run("worker", folder, ROOT, env)
        print(f"worker (budget {w['budget_mb']:.0f} MB of scenes and meshes): {w['scenes']} scenes, {w['cells']} cells, "
              f"{w['evictions']} scenes released, {w.get('beyond_builds')} small scenes built for rays a crop "
              f"could not answer (beyond it); cache's estimate at its peak {w['estimated_peak_mb']:.0f} MB")
        print(f"  time per scene: median {w['median_s']:.3f} s (first {w['first_s']:.2f} s), t_cell_s median "
              f"{w['median_cell_s']:.4f} s, max {w['max_cell_s']:.2f} s; total {w['total_s']:.0f} s; {w['statuses']}")
        ok = w["peak_mb"] <= args.limit_mb
        print(f"  peak RSS {w['peak_mb']:.0f} MB: {'within' if ok else 'OVER'} the {args.limit_mb:.0f} MB per-worker limit")
        if args.baseline is not None:
            k = min(args.baseline_scenes, w["scenes"])
            new = _run("worker", folder, ROOT, env, "--scenes", str(k))
            old = _run("worker", folder, args.baseline, env, "--scenes", str(k))
            print(f"side by side, first {k} scenes: peak RSS {old['peak_mb']:.0f} MB ({old['cells']} whole-mesh cells) "
                  f"before, {new['peak_mb']:.0f} MB ({new['cells']} cropped cells) now; median per scene "
                  f"{old['median_s']:.3f} s before, {new['median_s']:.3f} s now")
        if not ok:
            raise SystemExit(1)


if __name__ == "__main__":
    main()
