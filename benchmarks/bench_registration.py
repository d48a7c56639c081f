"""Scan registration to touch data: pose error, reported uncertainty and time over seeds.

    python benchmarks/bench_registration.py [--seeds 5] [--global-seeds 2] [--noise 0.02]

Three +-15 mm curves are sensed (ray casting, seeded position noise) on the built-in pebble
at (20, 10, 10) mm, approach (-1, 0, -1), where the pose is determined; the mesh is moved by
a seeded random rigid motion (rotation 9-30 deg, translation up to 50 mm per axis) and
registered back from a rough pose 4 deg and 3 mm off (13 ICP starts), and without one (the
global search) for the first ``--global-seeds`` seeds. Each seed also draws its own sensor
noise. Printed per run: the pose error (motion of the contacts' centroid, mm; rotation, deg),
the reported 1-sigma uncertainty, the error in sigmas (the worse of the two), the RMS
residual and the wall time; then the medians and the largest error in sigmas.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from toolkit.geometry import rotation_about, to_global, unit
from toolkit.mesh import Mesh, builtin_mesh
from toolkit.registration import RegistrationError, pose_difference, register_scan, rigid
from toolkit.scene import configured_sensor, run_pipeline, validate_scene


def contacts(mesh: Mesh, noise: float, seed: int) -> np.ndarray:
    scene = validate_scene({
        "mesh": {"path": "builtin:pebble"},
        "reference": {"point": [20.0, 10.0, 10.0], "approach": [-1.0, 0.0, -1.0]},
        "sampling": {"azimuths_deg": [0, 60, 120], "tilts_deg": [0, 10, -10], "half_length_mm": 15.0,
                     "spacing_mm": 0.5},
        "sensor": {"noise_mm": noise, "seed": seed},
    })
    run = run_pipeline(scene, mesh, configured_sensor(scene, mesh, 1), libigl=False, validation=False)
    return np.vstack([c.points for c in run.data])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--global-seeds", type=int, default=2)
    ap.add_argument("--noise", type=float, default=0.02, help="sensor noise, mm (default 0.02)")
    args = ap.parse_args()
    mesh = builtin_mesh("pebble")
    rows: dict[str, list[tuple[float, float, float, float]]] = {"rough pose": [], "global search": []}
    print(f"pebble, 3 curves of +-15 mm, sensor noise {args.noise:g} mm")
    print(f"{'seed':>4}  {'start':<13} {'err mm':>8} {'err deg':>8} {'std mm':>8} {'std deg':>8} {'sigmas':>6} "
          f"{'rmse mm':>8} {'time s':>7}")
    for seed in range(args.seeds):
        pts = contacts(mesh, args.noise, 100 + seed)
        rng = np.random.default_rng(seed)
        motion = rigid(rotation_about(unit(rng.normal(size=3)), np.radians(rng.uniform(9.0, 30.0))),
                       rng.uniform(-50.0, 50.0, 3))
        off = rigid(rotation_about(unit(rng.normal(size=3)), np.radians(4.0)), 3.0 * unit(rng.normal(size=3)))
        scan = Mesh(to_global(motion, mesh.vertices), mesh.faces, name="moved pebble")
        starts = {"rough pose": off @ np.linalg.inv(motion)}
        if seed < args.global_seeds:
            starts["global search"] = None
        for label, rough in starts.items():
            t = time.perf_counter()
            try:
                reg = register_scan(scan, pts, rough_pose=rough)
            except RegistrationError as exc:
                print(f"{seed:>4}  {label:<13} failed after {time.perf_counter() - t:.2f} s: {exc}")
                continue
            dt = time.perf_counter() - t
            e_mm, e_deg = pose_difference(np.linalg.inv(reg.transform), motion, pts.mean(axis=0))
            sig = max(e_mm / reg.translation_std_mm, e_deg / reg.rotation_std_deg)
            rows[label].append((e_mm, e_deg, sig, dt))
            print(f"{seed:>4}  {label:<13} {e_mm:8.4f} {e_deg:8.4f} {reg.translation_std_mm:8.4f} "
                  f"{reg.rotation_std_deg:8.4f} {sig:6.2f} {reg.rmse_mm:8.4f} {dt:7.2f}")
    for label, r in rows.items():
        if r:
            med = [statistics.median(x) for x in zip(*r)]
            print(f"{label}: {len(r)} runs, median error {med[0]:.4f} mm, {med[1]:.4f} deg; "
                  f"largest error {max(x[2] for x in r):.2f} sigma; median time {med[3]:.2f} s")


if __name__ == "__main__":
    main()
