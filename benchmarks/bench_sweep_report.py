"""Sweep report at scale: wall time and peak memory of writing the report of a synthetic
sweep table (default 100k scenes: 50 meshes x 200 points x 10 settings), against the target
(under 30 s and 1 GB) and, with ``--baseline``, against another checkout's report measured
side by side on the same table.

    PYTHONPATH=$PWD python benchmarks/bench_sweep_report.py [--meshes 50] [--points 200] [--settings 10]
        [--repeats 3] [--baseline /path/to/old/checkout [--baseline-repeats 1]] [--keep DIR]

The table is made of synthetic rows (no scene is evaluated): every column the report reads,
with plausible values (log-normal errors that grow with the setting's noise, a few flagged,
wrong and failed scenes), plus 60 filler columns so that it is as wide as a real results
table (about 80 columns), written with :func:`toolkit.execution.store.write_table`. Each report
is written in a fresh process (``--child``), which prints its own wall time and peak RSS
(``VmHWM``, including the interpreter and imports); the medians over ``--repeats`` are
printed. The baseline is the report of a checkout whose ``write_sweep_report`` reads
``outcome.rows`` (before the columnar report): it gets the rows from ``read_table``, and that
read is counted in its time, as its sweep did the same.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

TARGET_S = 30.0
TARGET_MB = 1024.0
FILLERS = 60


# ----------------------------------------------------------------------------- synthetic sweep


@dataclass
class FakeSetting:
    label: str
    index: int


@dataclass
class FakeSpec:
    name: str
    path: Path
    settings: list[FakeSetting]


@dataclass
class FakeSelection:
    n: int
    min_distance_mm: float = 5.0
    skipped: dict[str, int] = field(default_factory=lambda: {"oblique": 0, "unreachable": 0, "near_boundary": 0,
                                                             "curve_leaves_surface": 0})

    def __len__(self) -> int:
        return self.n


@dataclass
class FakeMesh:
    label: str
    selection: FakeSelection
    faces: int = 20000
    holes: int = 0


@dataclass
class FakePlan:
    spec: FakeSpec
    out: Path
    jobs: list[dict[str, Any]]
    meshes: list[FakeMesh]


@dataclass
class FakeOutcome:
    """The attributes of :class:`toolkit.sweep.SweepOutcome` the report reads (``rows`` only
    for a report that still reads every row)."""

    plan: FakePlan
    table: Path | None
    complete: bool = True
    ran: int = 0
    wall_s: float = 0.0
    engine: str = "synthetic"
    workers: int = 0
    interrupted: bool = False
    rows: list[dict[str, Any]] | None = None


def mesh_labels(n: int) -> list[str]:
    return [f"obj{i:03d}_scan" for i in range(n)]


def setting_labels(n: int) -> list[str]:
    return [f"noise_mm={0.005 * i:g},half_length_mm={5 + i % 3}" for i in range(n)]


def synthetic_rows(meshes: int, points: int, settings: int, seed: int = 0, fillers: int = FILLERS) -> list[dict[str, Any]]:
    """Rows of a synthetic sweep, ordered by scene id: ``meshes x points x settings`` scenes.

    Statuses: about 80 % ok, 14 % flagged, 3 % wrong, 3 % failed (no estimate); ``err_abs``
    (1/mm) is log-normal, growing with the setting index and varying per mesh; wrong scenes
    have ten times the error.
    """
    rng = np.random.default_rng(seed)
    n = meshes * points * settings
    mi = np.repeat(np.arange(meshes), points * settings)
    pi = np.tile(np.repeat(np.arange(points), settings), meshes)
    si = np.tile(np.arange(settings), meshes * points)
    curv = np.exp(rng.normal(-3.5, 0.8, n))
    aniso = curv * rng.uniform(0.01, 1.5, n)
    err = np.exp(rng.normal(-8.0 + 0.15 * si + 0.02 * mi, 0.7, n))
    u = rng.uniform(size=n)
    status = np.where(u < 0.80, "ok", np.where(u < 0.94, "flagged", np.where(u < 0.97, "wrong", "failed")))
    err = np.where(status == "wrong", 10 * err, err)
    fill = rng.normal(size=(fillers, n))
    ml, sl = mesh_labels(meshes), setting_labels(settings)
    rows = []
    for i in range(n):
        sid = f"{ml[mi[i]]}-p{pi[i]:04d}-s{si[i]:02d}-{i:010x}"
        st = str(status[i])
        row: dict[str, Any] = {"scene_id": sid, "mesh": ml[mi[i]], "point": int(pi[i]), "setting": sl[si[i]],
                               "setting_index": int(si[i]), "status": st, "scene_file": f"scenes/{sid}.toml",
                               "truth": "exact", "true_k1": float(-curv[i] + aniso[i]), "true_k2": float(-curv[i]),
                               "curvature_mm": float(curv[i]), "anisotropy_mm": float(aniso[i]),
                               "t_total_s": float(0.05 + 0.01 * fill[0, i] ** 2)}
        if st == "failed":
            row.update(reason="SensingError", message=f"the probe missed the surface at scene {sid}")
        else:
            row.update(reason={"ok": "", "flagged": "outside_tolerance", "wrong": "wrong;ill_conditioned"}[st],
                       verdict={"ok": "accurate", "flagged": "flagged", "wrong": "FAILURE"}[st], verdict_truth="exact",
                       err_abs=float(err[i]), err_rel=float(err[i] / curv[i]), err_normal_deg=float(abs(fill[1, i])),
                       err_sigmas=float(abs(fill[2, i]) * 2), est_k1=float(-curv[i] + aniso[i] + err[i]),
                       est_k2=float(-curv[i] - err[i]))
        for k in range(3, fillers):
            row[f"x{k:02d}"] = float(fill[k, i])
        rows.append(row)
    return rows


def fake_outcome(table: Path | None, out: Path, meshes: int, points: int, settings: int,
                 rows: list[dict[str, Any]] | None = None, **kw: Any) -> FakeOutcome:
    """An outcome of the synthetic sweep whose table is ``table``."""
    spec = FakeSpec("synthetic", out / "synthetic.toml", [FakeSetting(s, i) for i, s in enumerate(setting_labels(settings))])
    jobs = [{"meshes_dir": None}] * (meshes * points * settings)
    plan = FakePlan(spec, out, jobs, [FakeMesh(m, FakeSelection(points)) for m in mesh_labels(meshes)])
    return FakeOutcome(plan, table, rows=rows, **kw)


# ----------------------------------------------------------------------------- measurement


def _peak_rss_mb() -> float:
    """Peak resident memory of this process (MB): ``VmHWM`` of ``/proc/self/status`` (reset by
    exec, unlike ``ru_maxrss``, which keeps the forking parent's size), else ``ru_maxrss``."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _child(table: str, out: str, meshes: int, points: int, settings: int, baseline: bool) -> None:
    """Write one report in this (fresh) process; print wall time and peak RSS as JSON."""
    t0 = time.perf_counter()
    from toolkit.sweep.report import write_sweep_report

    rows = None
    if baseline:
        from toolkit.execution.store import read_table

        rows = read_table(table)
    res = fake_outcome(Path(table), Path(out), meshes, points, settings, rows=rows)
    index = write_sweep_report(res, Path(out) / "report")
    wall = time.perf_counter() - t0
    peak_mb = _peak_rss_mb()
    print(json.dumps({"wall_s": wall, "peak_mb": peak_mb, "index": str(index),
                      "numbers_mb": (Path(out) / "report" / "numbers.json").stat().st_size / 1e6}))


def _measure(code_root: Path, table: Path, out: Path, args: argparse.Namespace, baseline: bool) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(code_root))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(table), "--out", str(out), "--meshes",
           str(args.meshes), "--points", str(args.points), "--settings", str(args.settings)] + (["--as-baseline"] if baseline else [])
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"report in {code_root} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--meshes", type=int, default=50)
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--settings", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", type=Path, default=None, help="checkout whose report reads every row (side by side)")
    ap.add_argument("--baseline-repeats", type=int, default=1, help="runs of the baseline (minutes each at 100k rows)")
    ap.add_argument("--keep", type=Path, default=None, help="write the table and reports here (default: a temporary folder)")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--as-baseline", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args.child, args.out, args.meshes, args.points, args.settings, args.as_baseline)
        return
    from toolkit.execution.store import write_table

    here = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        n = args.meshes * args.points * args.settings
        t0 = time.perf_counter()
        table = write_table(synthetic_rows(args.meshes, args.points, args.settings), folder / "results", "parquet")
        print(f"synthetic table: {n} rows ({args.meshes} meshes x {args.points} points x {args.settings} settings), "
              f"{table.stat().st_size / 1e6:.1f} MB Parquet, written in {time.perf_counter() - t0:.1f} s")
        runs: dict[str, list[dict[str, float]]] = {"report": []}
        if args.baseline:
            runs["baseline"] = []
        for r in range(args.repeats):  # interleaved: both see the same machine load
            runs["report"].append(_measure(here, table, folder / "new", args, False))
            if args.baseline and r < args.baseline_repeats:
                runs["baseline"].append(_measure(args.baseline, table, folder / "old", args, True))
        med = {k: {m: statistics.median(x[m] for x in v) for m in ("wall_s", "peak_mb", "numbers_mb")} for k, v in runs.items()}
        for k, m in med.items():
            each = ", ".join(f"{x['wall_s']:.1f}" for x in runs[k])
            print(f"{k:8s}: wall {m['wall_s']:6.1f} s (median of {len(runs[k])}; {each}), peak RSS {m['peak_mb']:6.0f} MB, "
                  f"numbers.json {m['numbers_mb']:.2f} MB")
        new = med["report"]
        print(f"target  : under {TARGET_S:.0f} s and {TARGET_MB:.0f} MB -> "
              f"{'met' if new['wall_s'] < TARGET_S and new['peak_mb'] < TARGET_MB else 'NOT met'}")
        if args.baseline:
            old = med["baseline"]
            print(f"ratio   : baseline / report wall {old['wall_s'] / new['wall_s']:.1f}x, "
                  f"peak RSS {old['peak_mb'] / new['peak_mb']:.1f}x")


if __name__ == "__main__":
    main()
