"""What the wire trace of ``touchpatch rig touch`` costs the control loop.

The same plan (three curves of +-8 mm at 0.5 mm on the built-in ellipsoid) is tracked through
the real drivers against the emulators (threads of this process, instant mode), with the
drivers' transports bare (the baseline) and wrapped in :class:`toolkit.rig.session.WireTap`
logging every command and reply to a file at DEBUG, alternately, ``--repeat`` times each.
Prints the median host time per control step (``ContourTracker.step_times_s``) and the
process CPU time of the whole run (approaches, lifts and emulator threads included) divided by
the control steps, of each, and the difference.

Run: ``.venv/bin/python benchmarks/bench_wire_log.py [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from toolkit.rig.adept import AdeptCobra
from toolkit.rig.demo import start_emulators
from toolkit.rig.joystick import JoystickSensor
from toolkit.rig.plan_file import TrackingPlan, emulated_world, track_curves
from toolkit.rig.session import WIRE_LOGGERS, WireTap
from toolkit.rig.tracker import ContourTracker
from toolkit.rig.transport import open_transport

PLAN = TrackingPlan(reference_mm=(350.0, 0.0, 60.0), approach=(0.0, 0.0, -1.0), half_length_mm=8.0,
                    spacing_mm=0.5, stiffness_n_per_mm=50.0, emulate_mesh="builtin:ellipsoid")


def run(world, traced: bool, log_file: Path) -> tuple[float, float, int]:
    """One run: median step ms, CPU ms per step, steps."""
    handler = logging.FileHandler(log_file)
    rig_log = logging.getLogger("touchpatch.rig")
    if traced:
        rig_log.setLevel(logging.DEBUG)
        rig_log.addHandler(handler)
    try:
        with start_emulators(world, stiffness_n_per_mm=50.0) as emu:
            adept, joy = open_transport(emu.adept.url, 1.0), open_transport(emu.joystick.url, 0.5)
            if traced:
                adept, joy = WireTap(adept, WIRE_LOGGERS["adept"]), WireTap(joy, WIRE_LOGGERS["joystick"])
            with AdeptCobra(adept) as robot, JoystickSensor(joy) as sensor:
                tracker = ContourTracker(robot, sensor, emu.rig.mount, PLAN.tracker_config())
                cpu0 = time.process_time()
                results = list(track_curves(tracker, PLAN))
                cpu = time.process_time() - cpu0
        assert all(r.complete for r in results), [r.stop_reason for r in results]
        steps = len(tracker.step_times_s)
        return float(np.median(tracker.step_times_s)) * 1e3, cpu / steps * 1e3, steps
    finally:
        rig_log.removeHandler(handler)
        handler.close()
        rig_log.setLevel(logging.NOTSET)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    _, world = emulated_world(PLAN)
    figures: dict[bool, list] = {False: [], True: []}
    with tempfile.TemporaryDirectory(prefix="bench-wire-") as tmp:
        for _ in range(args.repeat):
            for traced in (False, True):
                figures[traced].append(run(world, traced, Path(tmp) / "wire.log"))
        lines = sum(1 for _ in open(Path(tmp) / "wire.log"))
    for traced, name in ((False, "bare transports (baseline)"), (True, "WireTap to a file")):
        f = np.array(figures[traced])
        print(f"{name:28s}: median step {np.median(f[:, 0]):.3f} ms, run CPU {np.median(f[:, 1]):.3f} ms per step "
              f"({int(f[0, 2])} steps, {args.repeat} runs)")
    d_step = np.median(np.array(figures[True])[:, 0]) - np.median(np.array(figures[False])[:, 0])
    d_cpu = np.median(np.array(figures[True])[:, 1]) - np.median(np.array(figures[False])[:, 1])
    print(f"wire trace costs {d_step:+.3f} ms per step ({d_cpu:+.3f} ms CPU); "
          f"{lines // args.repeat} log records per run")


if __name__ == "__main__":
    main()
