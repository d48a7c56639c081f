"""The sweep client at scale: a synthetic sweep of 100k scenes (50 meshes x 200 points x 10
settings) with a fake scene evaluation, timing what the client does around the scenes.

    PYTHONPATH=$PWD python benchmarks/bench_sweep_scale.py [--scenes 100000] [--left 10] [--repeats 3]
                                                             [--baseline PATH]

The plan is built synthetically (no reference points chosen, no scene files: planning is not
measured) and :func:`toolkit.sweep.plan_sweep` is replaced by it; every scene is evaluated by
:func:`fake_scene` (an importable task function returning a plausible row of the real
columns in microseconds, no ray casting) on the inline engine, so the figures are the
client's: storing rows, the done set, the table, the report. Each phase runs in a fresh
process, so its peak RSS (``resource.getrusage``) is its own:

(a) ``first``: the first run, every scene but ``left * repeats`` computed and stored, the
    table written (no report);
(b) ``resume``: a start with scenes left, computing ``left`` of them (``repeats`` times, the
    last one with exactly ``left`` left; the median is printed), table brought up to date;
(c) ``report``: a start with nothing left, then the full report
    (:func:`toolkit.sweep.report.write_sweep_report`), its own time printed apart.

Targets (issue 17): (b) under 10 s and 1 GB; (c) under 30 s and 1 GB. With ``--baseline
PATH`` (a checkout of the code to compare with, e.g. the main branch before the store moved to
SQLite) the same phases run on that code in a second folder, side by side, and the ratios are
printed. The machine is shared: figures are medians of ``--repeats`` where repeated.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]

MESHES, POINTS, SETTINGS = 50, 200, 10

#: Statuses in the proportions of a real sweep of scans (roughly).
_STATUSES = ("ok",) * 6 + ("flagged",) * 3 + ("wrong", "failed")


def fake_scene(job: dict[str, Any]) -> dict[str, Any]:
    """A plausible result row for ``job``: the real columns of
    :func:`toolkit.sweep.worker.evaluate_job`, values drawn from a generator seeded by the
    scene id (deterministic), in microseconds."""
    rng = random.Random(int(hashlib.sha1(job["id"].encode()).hexdigest()[:12], 16))
    status = rng.choice(_STATUSES)
    k1, k2 = -rng.uniform(0.01, 0.2), -rng.uniform(0.0, 0.01)
    row: dict[str, Any] = {"scene_id": job["id"], **job["columns"], "status": status,
                           "reason": {"ok": "", "flagged": "umbilic;outside_tolerance", "wrong": "wrong",
                                      "failed": "CurveTooShort"}[status],
                           "message": "a curve has fewer than 5 contacts" if status == "failed" else "",
                           "ref_x_mm": rng.uniform(-50, 50), "ref_y_mm": rng.uniform(-50, 50), "ref_z_mm": rng.uniform(0, 80),
                           "data_contacts_min": rng.randint(3, 40), "data_requested": 63, "data_misses": rng.randint(0, 3),
                           "data_gaps": 0, "exact_k1": None, "exact_k2": None, "libigl_k1": k1, "libigl_k2": k2,
                           "truth": "libigl", "true_k1": k1, "true_k2": k2, "curvature_mm": abs(k1),
                           "anisotropy_mm": abs(k1 - k2), "worker": "bench:0"}
    for stage in ("load_mesh", "sense", "estimate", "patch", "truth", "validate", "total"):
        row[f"t_{stage}_s"] = rng.uniform(1e-3, 5e-2)
    if status != "failed":
        e1, e2 = rng.gauss(0, 1e-3), rng.gauss(0, 1e-3)
        row.update(est_k1=k1 + e1, est_k2=k2 + e2, est_k1_std=abs(rng.gauss(0, 1e-3)) + 1e-5,
                   est_k2_std=abs(rng.gauss(0, 1e-3)) + 1e-5, est_umbilic=status == "flagged", est_condition=rng.uniform(1, 50),
                   est_method="joint", plain_tagc=rng.uniform(0, 1), plain_err_data_mm=rng.uniform(0, 0.01),
                   plain_err_verify_mm=rng.uniform(0, 0.02), reg_tagc=rng.uniform(0, 1), reg_err_data_mm=rng.uniform(0, 0.01),
                   reg_err_verify_mm=rng.uniform(0, 0.02), reg_converged=True, mv_error_mm=rng.uniform(0, 0.01),
                   mv_patch_error_mm=rng.uniform(0, 0.01), est_normal_x=0.0, est_normal_y=0.0, est_normal_z=1.0,
                   est_d1_x=1.0, est_d1_y=0.0, est_d1_z=0.0, est_normal_std_deg=rng.uniform(0, 1),
                   verdict={"ok": "accurate", "flagged": "flagged", "wrong": "FAILURE"}[status],
                   verdict_why="vs libigl: k1 error 2.1e-04 within tolerance 5.1e-03 and 3 std 1.2e-03",
                   verdict_truth="libigl", err_k1=e1, err_k2=e2, err_abs=max(abs(e1), abs(e2)),
                   err_rel=max(abs(e1), abs(e2)) / abs(k1), err_normal_deg=rng.uniform(0, 2), err_sigmas=rng.uniform(0, 5))
    return row


def synthetic(out: Path, scenes: int):
    """The spec and plan of a synthetic sweep of ``scenes`` scenes (50 meshes x points x 10
    settings), without choosing points or writing scene files."""
    import numpy as np

    from toolkit.sampling_points import PointSelection
    from toolkit.sweep import MeshPlan, Plan, validate_sweep_spec

    points = max(1, -(-scenes // (MESHES * SETTINGS)))
    raw = {"sweep": {"name": "scale"}, "points": {"per_mesh": points},
           "meshes": [{"path": "builtin:ellipsoid", "name": f"m{i:02d}"} for i in range(MESHES)],
           "scene": {"sampling": {"azimuths_deg": [0, 60, 120], "half_length_mm": 8.0, "spacing_mm": 0.5}},
           "settings": {"sensor.noise_mm": [0.001 * i for i in range(SETTINGS)]}}
    spec = validate_sweep_spec(raw, "scale.toml")
    jobs, meshes = [], []
    for mi, m in enumerate(spec.meshes):
        z = np.zeros((points, 3))
        meshes.append(MeshPlan(m.label, "builtin:ellipsoid", 100000, 0, 0,
                               PointSelection(z, z, z, 5.0, 4000, {"oblique": 10, "unreachable": 3}), 0.0))
        for pi in range(points):
            for s in spec.settings:
                if len(jobs) == scenes:
                    break
                digest = hashlib.sha1(f"{m.label}/{pi}/{s.index}".encode()).hexdigest()[:10]
                sid = f"{m.label}-p{pi:04d}-s{s.index:02d}-{digest}"
                jobs.append({"id": sid, "scene": None, "scene_file": str(out / "scenes" / f"{sid}.toml"), "meshes_dir": None,
                             "columns": {"mesh": m.label, "point": pi, "setting": s.label, "setting_index": s.index,
                                         "approach_x": 0.0, "approach_y": 0.0, "approach_z": -1.0,
                                         "scene_file": f"scenes/{sid}.toml", "set.sensor.noise_mm": s.values["sensor.noise_mm"]}})
    return spec, Plan(spec, out, jobs, meshes)


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def phase(name: str, out: Path, scenes: int, limit: int | None) -> dict[str, Any]:
    """One phase in this process (see the module docstring); returns its figures."""
    import toolkit.sweep.run as sweep
    from toolkit.execution.engine import InlineEngine

    spec, plan = synthetic(out, scenes)
    sweep.plan_sweep = lambda *a, **k: plan  # planning is not measured (run_sweep's own name)
    rss0 = _peak_mb()
    t0 = time.perf_counter()
    res = sweep.run_sweep(spec, out, engine=InlineEngine(), limit=limit, report=False, progress=False, task=fake_scene)
    figures = {"phase": name, "run_s": time.perf_counter() - t0, "ran": res.ran, "skipped": res.skipped,
               "complete": res.complete, "rss_before_mb": rss0}
    if name == "report":
        from toolkit.sweep.report import write_sweep_report

        t1 = time.perf_counter()
        write_sweep_report(res, out / "report")
        figures["report_s"] = time.perf_counter() - t1
    figures["peak_mb"] = _peak_mb()
    return figures


def _sub(code: Path, name: str, out: Path, scenes: int, limit: int | None) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(code), str(HERE.parent)])}
    cmd = [sys.executable, str(HERE), "--phase", name, "--out", str(out), "--scenes", str(scenes)]
    if limit is not None:
        cmd += ["--limit", str(limit)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=out.parent)
    if done.returncode:
        raise SystemExit(f"phase {name} on {code} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def measure(code: Path, out: Path, scenes: int, left: int, repeats: int) -> dict[str, Any]:
    """Every phase on the code at ``code``, in folder ``out``."""
    first = _sub(code, "first", out, scenes, scenes - left * repeats)
    resumes = [_sub(code, "resume", out, scenes, left) for _ in range(repeats)]
    assert resumes[-1]["complete"] and resumes[-1]["ran"] == left, resumes[-1]
    rep = _sub(code, "report", out, scenes, None)
    return {"first": first, "resume": resumes, "report": rep}


def _print(label: str, m: dict[str, Any]) -> None:
    f, r, rep = m["first"], m["resume"], m["report"]
    print(f"{label}:")
    print(f"  (a) first run, {f['ran']} scenes stored + table: {f['run_s']:.1f} s, peak RSS {f['peak_mb']:.0f} MB "
          f"(after imports {f['rss_before_mb']:.0f} MB)")
    rs = [x["run_s"] for x in r]
    print(f"  (b) resume, {r[-1]['ran']} scenes left of {r[-1]['ran'] + r[-1]['skipped']}: median {statistics.median(rs):.2f} s "
          f"(runs {', '.join(f'{x:.2f}' for x in rs)}), peak RSS {max(x['peak_mb'] for x in r):.0f} MB   [target < 10 s, < 1024 MB]")
    print(f"  (c) start with nothing left {rep['run_s']:.2f} s, then the full report {rep['report_s']:.1f} s; "
          f"peak RSS {rep['peak_mb']:.0f} MB   [target report < 30 s, < 1024 MB]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=MESHES * POINTS * SETTINGS, help="scenes of the synthetic sweep (default 100000)")
    ap.add_argument("--left", type=int, default=10, help="scenes left at each resume (default 10)")
    ap.add_argument("--repeats", type=int, default=3, help="resumes timed (default 3)")
    ap.add_argument("--baseline", type=Path, default=None, help="a checkout of the code to compare with, side by side")
    ap.add_argument("--phase", choices=("first", "resume", "report"), help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--limit", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.phase:
        print(json.dumps(phase(args.phase, args.out, args.scenes, args.limit)))
        return
    if args.scenes < args.left * args.repeats + 1:
        raise SystemExit(f"--scenes must exceed --left x --repeats = {args.left * args.repeats}")
    import toolkit

    code = Path(toolkit.__file__).resolve().parents[1]
    t0 = time.perf_counter()
    for _ in range(2000):
        fake_scene({"id": f"m00-p0000-s00-{_:010d}", "columns": {}})
    per = (time.perf_counter() - t0) / 2000
    print(f"synthetic sweep: {args.scenes} scenes ({MESHES} meshes x points x {SETTINGS} settings), inline engine, "
          f"fake scene {per * 1e6:.0f} us each ({per * args.scenes:.1f} s of (a) is the fake evaluation)")
    with tempfile.TemporaryDirectory(prefix="bench_sweep_scale_") as tmp:
        this = measure(code, Path(tmp) / "this", args.scenes, args.left, args.repeats)
        _print(f"this code ({code})", this)
        if args.baseline is not None:
            base = measure(args.baseline.resolve(), Path(tmp) / "baseline", args.scenes, args.left, args.repeats)
            _print(f"baseline ({args.baseline})", base)
            med = lambda m: statistics.median(x["run_s"] for x in m["resume"])  # noqa: E731
            print(f"ratios baseline / this: (a) time {base['first']['run_s'] / this['first']['run_s']:.2f}, "
                  f"(b) resume time {med(base) / med(this):.1f}, peak RSS "
                  f"{max(x['peak_mb'] for x in base['resume']) / max(x['peak_mb'] for x in this['resume']):.1f}; "
                  f"(c) report time {base['report']['report_s'] / this['report']['report_s']:.2f}")


if __name__ == "__main__":
    main()
