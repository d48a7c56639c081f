"""Worst force overshoot on a rigid step in the path, without and with the protective stop.

The case of issue 15: a flat object (50 N/mm) with a 2 mm step across the curve, 4 mm from
``p``; the tracker runs at its defaults (20 mm/s, force limit 3.5 N) with 2 mm control steps,
so one tracking MOVE goes 2 mm into the step's face. The emulators run in real time (a STOP
can only land in a move that takes time) and the true force is taken along every executed
flange path (``SimulatedRig.forces_along``), seen or not by the host.

* before: ``ContourTracker(monitor=False)``, the force read only between MOVEs;
* after: ``ContourTracker(monitor=True)``, the force monitor during every move that can touch.

Both run side by side in this process, a few times each, alternating; printed: the worst and
median of max true force / limit, and the ratio. Target: after
below 1.5. The host, the emulated controller and the joystick share one interpreter here, so
the latency of a STOP includes the other threads' turns on two loaded cores; the load average
is printed with the figures.

    python benchmarks/bench_protective_stop.py [--runs 3] [--spacing 2.0] [--speed 20]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from _rig_helpers import Bench, BoxWorld, UnionWorld  # noqa: E402
from toolkit.geometry import sampling_planes  # noqa: E402
from toolkit.rig.tracker import ContourTracker, TrackerConfig  # noqa: E402

TOP_Z, STEP_X, STEP_H = 40.0, 354.0, 2.0
P = np.array([350.0, 0.0, TOP_Z])


def step_world() -> UnionWorld:
    """The flat top at ``TOP_Z`` with a ``STEP_H`` step from ``x = STEP_X`` on (mm)."""
    return UnionWorld(BoxWorld([300.0, -50.0, 0.0], [400.0, 50.0, TOP_Z]),
                      BoxWorld([STEP_X, -50.0, 0.0], [400.0, 50.0, TOP_Z + STEP_H]))


def one_run(monitor: bool, spacing_mm: float, speed_mm_s: float) -> tuple[float, str]:
    """``(max true force / limit, stop reason)`` of one curve."""
    cfg = TrackerConfig(speed_mm_s=speed_mm_s)
    normals, _, approaches = sampling_planes(np.array([0.0, 0.0, -1.0]), [0.0])
    with Bench(step_world(), stiffness_n_per_mm=50.0, real_time=True) as b:
        tr = ContourTracker(b.robot, b.sensor, b.rig.mount, cfg, monitor=monitor)
        r = tr.track_curve(P, normals[0], approaches[0], 8.0, spacing_mm)
        peak = max(b.rig.forces_along(s, e).max() for s, e in b.adept_emu.segments)
        if not r.retracted or not np.allclose(b.rig.contact()[0], 0.0):
            raise SystemExit(f"monitor={monitor}: the pin was not retracted ({r.stop_reason})")
    return peak / cfg.force_limit_n, r.stop_reason


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--spacing", type=float, default=2.0, help="control step, mm")
    ap.add_argument("--speed", type=float, default=20.0, help="tracking speed, mm/s")
    args = ap.parse_args()
    res: dict[bool, list] = {False: [], True: []}
    for i in range(args.runs):
        for monitor in (False, True):
            res[monitor].append(one_run(monitor, args.spacing, args.speed))
            ratio, reason = res[monitor][-1]
            print(f"run {i + 1} monitor={'on ' if monitor else 'off'}: {ratio:5.2f} x limit ({reason})", flush=True)
    before = np.array([r[0] for r in res[False]])
    after = np.array([r[0] for r in res[True]])
    print(f"\nrigid {STEP_H:g} mm step, 50 N/mm, {args.spacing:g} mm steps at {args.speed:g} mm/s, "
          f"limit {TrackerConfig().force_limit_n} N, {args.runs} runs each, load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'':24s}{'worst':>8s}{'median':>8s}  (max true force / limit)")
    print(f"{'before (monitor off)':24s}{before.max():8.2f}{np.median(before):8.2f}")
    print(f"{'after (monitor on)':24s}{after.max():8.2f}{np.median(after):8.2f}")
    print(f"worst before / worst after: {before.max() / after.max():.1f}; "
          f"target after < 1.5: {'met' if after.max() < 1.5 else 'NOT met'}")


if __name__ == "__main__":
    main()
