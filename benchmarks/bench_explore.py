"""``touchpatch explore`` against the targets of issue 18, printed MET / NOT MET with the numbers.

Objects: the exploration files ``experiments/explore/{ellipsoid,pebble,bottle,pear,flake}.toml``
(the scans from ``--meshes`` / ``$TOUCHPATCH_MESHES`` / ``../shared/meshes``; an object whose
mesh is missing is skipped and said so), each with sensor noise 0.02 mm, both strategies,
its file's budget of sites (``--sites`` overrides), the model merged and measured after every
``--every`` sites (default 4: the resolution of the site counts below) and at the end.

Figures:

1. per object and strategy, the final model: sites, coverage of the reachable surface, mean
   distance to the mesh within the covered region (model to mesh; the Chamfer mean of both
   directions beside it), Hausdorff, normal and curvature errors, wall time; and the sites
   the uniform strategy needs to cover 90 %. Targets: coverage >= 90 %, mean distance
   < 0.1 mm.
2. active against uniform: the sites each needs to reach the uniform strategy's final
   coverage and Chamfer distance together (:func:`toolkit.explore.compare.sites_to_reach`,
   the report's comparison). Target: the active strategy needs at least 30 % fewer. Beside
   it, each strategy's sites tried to get them (the failed touches included) and robot
   seconds, and the savings in those; then what any strategy could at best do (:func:`coverage_bound`): the fewest sites that
   would reach that coverage if every site covered as much as the largest footprints of the
   sites seen (both strategies) and no two overlapped.
3. cost, beside how fast plain Python runs on the machine that day: merging the ellipsoid's
   first 50 uniform sites on one core (:func:`bench_explore_merge.merge_timings`, median and
   range of 5), target under 2 CPU s; one site's touch against one ``touchpatch run`` of the same
   scene (``run_scene``, mesh validation off as in a site), interleaved, medians and ranges
   side by side; and a whole 50-site exploration of the ellipsoid (both strategies, two local
   processes, the default measuring schedule, outputs written), wall time from the call to
   its return, ``--cost-repeats`` runs (3) each into a fresh folder, target: the median under
   a minute on two cores.

Run: ``PYTHONPATH=$PWD python benchmarks/bench_explore.py [--objects ellipsoid,pear]
[--sites N] [--every K] [--meshes DIR] [--skip-objects] [--cost-repeats R] [--out DIR]``. The
machine is shared: the objects' wall times (1., 2.) are of one run; the cost figures (3.) are
medians with their ranges.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_explore_merge import merge_timings, spread  # noqa: E402
from toolkit.execution.engine import LocalEngine  # noqa: E402
from toolkit.explore.compare import describe_counts, describe_saving, describe_targets, sites_to_reach  # noqa: E402
from toolkit.explore.run import ExploreOutcome, explore, explore_many, load_mesh  # noqa: E402
from toolkit.explore.spec import ExploreSpec, parse_explore  # noqa: E402
from toolkit.explore.touch import site_scene, touch_site  # noqa: E402
from toolkit.mesh import MeshFileError  # noqa: E402
from toolkit.studies.common import find_meshes  # noqa: E402

OBJECTS = ("ellipsoid", "pebble", "bottle", "pear", "flake")
NOISE_MM = 0.02
COVERAGE_TARGET = 0.90
DISTANCE_TARGET_MM = 0.1
SAVING_TARGET = 0.30
MERGE_TARGET_S = 2.0
EXPLORE_TARGET_S = 60.0


def verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else ("MET" if ok else "NOT MET")


def noisy(spec: ExploreSpec) -> ExploreSpec:
    """``spec`` with sensor noise 0.02 mm."""
    return dataclasses.replace(spec, sensor={**spec.sensor, "noise_mm": NOISE_MM})


def object_specs(names: list[str], meshes: Path | None) -> tuple[list[ExploreSpec], list[str]]:
    specs, skipped = [], []
    for name in names:
        spec = noisy(parse_explore(ROOT / "experiments" / "explore" / f"{name}.toml"))
        try:
            load_mesh(spec, meshes)
        except MeshFileError as err:
            skipped.append(f"{name}: {err}")
            continue
        specs.append(spec)
    return specs, skipped


def first_at(history: list[dict[str, Any]], key: str, target: float) -> dict[str, Any] | None:
    return next((e for e in history if e.get(key) is not None and e[key] >= target), None)


def mm(v: float | None, fmt: str = ".4f") -> str:
    return "-" if v is None else f"{v:{fmt}}"


def report_objects(results: list[ExploreOutcome]) -> dict[str, list[bool | None]]:
    met: dict[str, list[bool | None]] = {"coverage": [], "distance": [], "saving": []}
    print(f"\n1. final models (noise {NOISE_MM} mm); distances within the covered region, mm")
    print(f"{'object':10s} {'strategy':8s} {'sites':>5s} {'cover %':>7s} {'model->mesh':>11s} {'Chamfer':>8s} "
          f"{'Hausdorff':>9s} {'normal deg':>10s} {'curv med':>8s} {'wall s':>7s}  90 % covered after")
    for res in results:
        for s in ("uniform", "active"):
            run = res.runs.get(s)
            if run is None or not run.history:
                print(f"{res.spec.name:10s} {s:8s} no model ({res.errors.get(s, {}).get('message', run.stop if run else '-')})")
                continue
            e = run.history[-1]
            hit = first_at(run.history, "coverage", COVERAGE_TARGET)
            when = "-" if hit is None else f"{hit['n_sites']} sites (model->mesh {mm(hit.get('model_to_mesh_mean_mm'))} mm)"
            curv = e.get("curvature_rel_median")
            print(f"{res.spec.name:10s} {s:8s} {e['n_sites']:5d} {100 * e['coverage']:7.1f} "
                  f"{mm(e.get('model_to_mesh_mean_mm')):>11s} {mm(e.get('chamfer_mm')):>8s} {mm(e.get('hausdorff_mm'), '.3f'):>9s} "
                  f"{mm(e.get('normal_deg_mean'), '.2f'):>10s} {mm(curv, '.3f'):>8s} {run.wall_s:7.1f}  {when}")
            if s == "uniform":
                met["coverage"].append(e["coverage"] >= COVERAGE_TARGET)
                d = e.get("model_to_mesh_mean_mm")
                met["distance"].append(None if d is None else d < DISTANCE_TARGET_MM)
    print(f"   coverage >= {100 * COVERAGE_TARGET:.0f} % (uniform, final): "
          f"{verdict(all(met['coverage']) if met['coverage'] else None)} "
          f"({sum(bool(x) for x in met['coverage'])} of {len(met['coverage'])} objects)")
    print(f"   mean distance model -> mesh < {DISTANCE_TARGET_MM} mm (uniform, final): "
          f"{verdict(all(bool(x) for x in met['distance']) if met['distance'] else None)} "
          f"({sum(bool(x) for x in met['distance'])} of {len(met['distance'])} objects)")

    print("\n2. active against uniform: sites to reach the uniform strategy's final coverage and Chamfer distance "
          "together (the report's comparison); the Chamfer distance alone beside it, for information (it is "
          "measured within the covered region, so a few sites covering little can reach it)")
    for res in results:
        hist = {s: r.history for s, r in res.runs.items() if r.history}
        cmp = sites_to_reach(hist) if len(hist) == 2 else None
        if cmp is None:
            print(f"{res.spec.name:10s} not compared (a strategy has no model)")
            met["saving"].append(None)
            continue
        sav = cmp["saving"]
        ok = None if cmp["sites"]["uniform"] is None else (sav is not None and sav >= SAVING_TARGET)
        met["saving"].append(ok)
        na = cmp["sites"]["active"]
        alone = sites_to_reach(hist, keys=("chamfer_mm",))
        nu = cmp["sites"]["uniform"]
        bound = coverage_bound(res, cmp["targets"]["coverage"])
        allowed = "-" if nu is None else str(int(np.floor((1 - SAVING_TARGET) * nu)))
        print(f"{res.spec.name:10s} {describe_targets(cmp)}: uniform {describe_counts(cmp, 'uniform')}, active "
              f"{'never (within ' + str(len(res.runs['active'].sites)) + ' sites)' if na is None else describe_counts(cmp, 'active')}; "
              f"saving {'-' if sav is None else f'{100 * sav:.0f} %'}: {verdict(ok)}"
              + (f" ({describe_saving(cmp)})" if sav is not None else "")
              + f"; Chamfer alone: uniform {alone['sites']['uniform']}, active {alone['sites']['active']}")
        print(f"{'':10s} the target allows at most {allowed} sites; any strategy needs at least {bound['sites']} for that "
              f"coverage of {bound['area_mm2']:.0f} mm^2 (site footprints: median {bound['median_mm2']:.0f} mm^2, largest "
              f"{bound['max_mm2']:.0f} mm^2, none overlapping), {np.ceil(cmp['targets']['coverage'] * bound['area_mm2'] / bound['median_mm2']):.0f} "
              f"at the median footprint")
    good = [x for x in met["saving"] if x is not None]
    print(f"   active >= {100 * SAVING_TARGET:.0f} % fewer sites: {verdict(all(good) if good else None)} "
          f"({sum(good)} of {len(met['saving'])} objects)")
    return met


def coverage_bound(res: ExploreOutcome, coverage: float) -> dict[str, float]:
    """The fewest sites any strategy would need for ``coverage`` of ``res``'s reachable
    surface if its sites' footprints were the largest seen and none overlapped.

    A site's footprint is the reachable area within ``covered_within_mm`` of its own patch
    samples (the coverage measure of :func:`toolkit.explore.measure.measure_model`, one site
    at a time), over every site of both strategies. Sites are taken largest footprint first
    until their summed area reaches ``coverage`` times the reachable area: a lower bound for a
    strategy choosing among such sites (real footprints overlap, and on a closed surface they
    cannot tile without overlap), so a saving target needing fewer sites than this cannot be
    met by choosing sites, only by larger patches.

    Returns
    -------
    dict
        ``{"sites": n, "median_mm2": median footprint, "max_mm2": largest, "area_mm2": reachable area}``.
    """
    from scipy.spatial import cKDTree

    from toolkit.explore.merge import MAX_SIGMA_MM, sample_patches
    from toolkit.explore.reach import reachable_surface
    from toolkit.explore.run import REACH_SAMPLES

    spec = res.spec
    reach = reachable_surface(load_mesh(spec), spec, n_samples=REACH_SAMPLES, seed=spec.seed)
    m = spec.merge
    feet = []
    for run in res.runs.values():
        samples = sample_patches(run.sites, m["spacing_mm"], MAX_SIGMA_MM)
        for k in np.unique(samples.site):
            d, _ = cKDTree(samples.points[samples.site == k]).query(reach.points, distance_upper_bound=m["covered_within_mm"])
            feet.append(float(reach.area_mm2[np.isfinite(d)].sum()))
    area = float(reach.area_mm2.sum())
    largest = np.sort(feet)[::-1]
    n = int(np.searchsorted(np.cumsum(largest), coverage * area)) + 1
    return {"sites": n, "median_mm2": float(np.median(feet)), "max_mm2": float(largest[0]), "area_mm2": area}


def python_ms(repeats: int = 5) -> float:
    """Median milliseconds of ``sum(range(10**6))``: how fast plain Python runs on this
    machine today, beside the wall times (the shared machines differ by up to 4 times)."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        sum(range(10**6))
        times.append(1e3 * (time.perf_counter() - t))
    return statistics.median(times)


def touch_cost(spec: ExploreSpec, results: list[ExploreOutcome], n: int = 7) -> None:
    """Median seconds of ``touch_site`` at the first ``n`` uniform sites of ``spec``'s
    exploration against ``run_scene`` of the same sites' scenes, side by side."""
    from toolkit.explore.sites import site_planes
    from toolkit.scene import scene_toml, run_scene

    res = next(r for r in results if r.spec.name == spec.name)
    sites = res.runs["uniform"].sites[:n]
    mesh = load_mesh(spec)
    t_touch, t_run = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for s in sites:
            t = time.perf_counter()
            touch_site(mesh, None, spec, s.point, s.approach, site_id="bench", order=s.order, strategy="uniform")
            t_touch.append(time.perf_counter() - t)
            az, tilt = site_planes(s.point, s.approach, s.normal, spec.sampling["half_length_mm"], spec.sampling["n_curves"])
            scene = site_scene(spec, mesh, s.point, s.approach, az, tilt, s.order)
            path = Path(tmp) / "site.toml"
            path.write_text(scene_toml(scene), encoding="utf-8")
            t = time.perf_counter()
            run_scene(path)
            t_run.append(time.perf_counter() - t)
    a, b = statistics.median(t_touch), statistics.median(t_run)
    print(f"   one site: touch_site {spread(t_touch)} s, touchpatch run of its scene {spread(t_run)} s (median, range "
          f"of {len(sites)} sites, the two interleaved; ratio {a / b:.2f}; the run includes mesh loading and the mesh "
          "validation a site skips)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", default=",".join(OBJECTS))
    ap.add_argument("--sites", type=int, default=None, help="budget of every object (default: its file's)")
    ap.add_argument("--every", type=int, default=4)
    ap.add_argument("--meshes", default=None)
    ap.add_argument("--out", default=None, help="keep the objects' explorations here (default: a temporary folder); "
                                                "a second run resumes them (the 50-site timing always starts afresh)")
    ap.add_argument("--skip-objects", action="store_true", help="only the cost figures (3.)")
    ap.add_argument("--cost-repeats", type=int, default=3, help="runs of the 50-site exploration timed (default 3)")
    args = ap.parse_args()
    folder, source = find_meshes(args.meshes)
    if folder is not None:
        os.environ.setdefault("TOUCHPATCH_MESHES", str(folder))
    tmp = tempfile.TemporaryDirectory()
    base = Path(args.out) if args.out else Path(tmp.name)
    print(f"bench_explore: scans from {folder} ({source}); outputs in {base}; {os.cpu_count()} cores (shared)")

    # 3 first, on an otherwise idle benchmark: the whole exploration's wall time on two cores,
    # repeated (each into a fresh folder: nothing resumed), quoted as the median and range
    print("\n3. cost (plain Python on this machine: sum(range(10**6)) in "
          f"{python_ms():.1f} ms, median of 5; it varies from day to day)")
    ell = noisy(parse_explore(ROOT / "experiments" / "explore" / "ellipsoid.toml"))
    walls, runs = [], []
    for k in range(args.cost_repeats):
        t = time.perf_counter()
        runs.append(explore(ell, Path(tmp.name) / f"ellipsoid-50-{k}", strategy="both", sites=50, engine=LocalEngine(2),
                            progress=False))
        walls.append(time.perf_counter() - t)
    whole = runs[-1]
    wall = statistics.median(walls)
    complete = all(r.complete for r in runs)
    print(f"   a 50-site exploration of the ellipsoid, both strategies on two local processes, outputs written: "
          f"{spread(walls, '.1f')} s (median, range of {len(walls)} runs; target < {EXPLORE_TARGET_S:.0f} s): "
          f"{verdict(wall < EXPLORE_TARGET_S and complete)}"
          f"{'' if complete else ' (not complete: ' + str([r.errors for r in runs]) + ')'}")
    tt = whole.timing
    print(f"     the last run: checking the input {tt['prepare']:.1f} s, the two loops (with starting the workers) "
          f"{tt['jobs']:.1f} s, the outputs {tt['finish']:.1f} s")
    for s, run in whole.runs.items():
        merge = sum(e.get("merge_s") or 0 for e in run.history)
        meas = sum(e.get("measure_s") or 0 for e in run.history)
        print(f"     {s}: loop {run.wall_s:.1f} s, of which merging {merge:.1f} s and measuring {meas:.1f} s over "
              f"{len(run.history)} models")

    sites50 = whole.runs["uniform"].sites[:50]
    m = ell.merge
    tm = merge_timings(sites50, repeats=5, spacing_mm=m["spacing_mm"], poisson_depth=m["poisson_depth"],
                       density_quantile=m["density_quantile"], max_gap_mm=m["max_gap_mm"])
    cpu = statistics.median(r["cpu"] for r in tm)
    print(f"   merging 50 sites on one core: {spread([r['cpu'] for r in tm])} CPU s, {spread([r['total'] for r in tm])} "
          f"s wall (median, range of 5; Poisson {statistics.median(r['poisson'] for r in tm):.2f} s wall; target < "
          f"{MERGE_TARGET_S:.0f} s on one core, the CPU seconds as in bench_explore_merge: the wall time counts what "
          f"else the machine runs): {verdict(cpu < MERGE_TARGET_S)}")
    touch_cost(ell, [whole])
    if args.skip_objects:
        return 0

    names = [n for n in args.objects.split(",") if n]
    specs, skipped = object_specs(names, folder)
    for s in skipped:
        print(f"skipped {s}")
    t = time.perf_counter()
    results = explore_many(specs, [base / s.name for s in specs], strategy="both", sites=args.sites,
                           engine=LocalEngine(2), progress=False, every=args.every)
    print(f"\n{len(specs)} objects x 2 strategies on two local processes, measured every {args.every} sites: "
          f"{time.perf_counter() - t:.0f} s")
    met = report_objects(results)
    print("\nsummary: " + "; ".join(f"{k} {verdict(all(bool(x) for x in v if x is not None) if any(x is not None for x in v) else None)}"
                                    for k, v in met.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
