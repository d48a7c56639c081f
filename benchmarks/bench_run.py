"""`touchpatch run` end to end on a 16k-face YCB scene: per-stage timings after imports.

    python benchmarks/bench_run.py [--scene experiments/scenes/pear.toml] [--meshes DIR] [--repeats 5]

Imports happen before timing; each repeat runs the whole pipeline from the scene file
(parse, load and clean the mesh, snap, sense, estimate, both patches, libigl truth on a
crop, mesh validation). Prints the median of every stage and of the total, against the
1 s target.
"""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path

from toolkit.scene import run_scene

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 1.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scene", default=str(ROOT / "experiments" / "scenes" / "pear.toml"))
    ap.add_argument("--meshes", default=os.environ.get("TOUCHPATCH_MESHES", str(ROOT.parent / "shared" / "meshes")))
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    runs = [run_scene(args.scene, meshes_dir=args.meshes) for _ in range(args.repeats)]
    r = runs[0]
    print(f"scene {args.scene}: {r['mesh']['name']}, {r['mesh']['faces']} faces; median of {args.repeats} runs")
    for stage in r["timing_s"]:
        print(f"  {stage:18s} {statistics.median(x['timing_s'][stage] for x in runs) * 1e3:8.1f} ms")
    total = statistics.median(x["timing_s"]["total"] for x in runs)
    print(f"total {total:.3f} s (target < {TARGET_S} s): {'PASS' if total < TARGET_S else 'FAIL'}")
    return 0 if total < TARGET_S else 1


if __name__ == "__main__":
    raise SystemExit(main())
