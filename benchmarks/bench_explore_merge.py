"""Merging touched patches into one surface (issue 18): time on one core, accuracy, and
nothing invented over untouched space, printed with the targets MET / NOT MET.

Sites: ``--sites`` (50) reference points spread by farthest-point sampling over area-uniform
samples of each mesh (built-in ellipsoid, pebble and bottle at 1 mm resolution; the YCB pear
and the stone flake from ``--meshes`` / ``$TOUCHPATCH_MESHES`` / ``../shared/meshes`` when
present), each touched along its inward normal as ``touchpatch explore`` touches a site
(:func:`toolkit.explore.touch.touch_site`: three 10 mm normal sections, 0.5 mm spacing, sensor
noise 0.02 mm, the real pipeline with a degree-4 regularised patch, curves cut where they jump
off the local surface); a site it refuses (nothing along the approach, a curve too short, a
patch too uncertain for a merged model, ...) is skipped and counted by reason.

Figures per object:

1. merging time of all its sites on one core (``merge_patches(n_threads=1)``), median and
   range of ``--repeats`` runs: the process's CPU seconds (the one-core cost, which other
   load on a shared machine does not inflate) and the wall seconds with each step's; beside
   it, measured the same way on the same sites, each run interleaved with one of the merge's,
   the baseline a plain use of Open3D gives: every raw patch sample into Poisson at Open3D's
   defaults (depth 8, ``samples_per_node`` 1.5), no fusion, the same trimming. Target: a
   median under 2 CPU s for 50 sites.
2. accuracy within the covered region (``measure_model``): coverage of the mesh, mean
   distance both ways, Hausdorff, normal and curvature errors, the patches' disagreement.
   Target: mean distance to the mesh below 0.1 mm (at 0.02 mm noise).
3. nothing invented: a model of the first 8 sites only; every mesh sample farther than 4 mm
   from any patch sample must be farther than 2 mm from the merged surface (target), where
   the untrimmed Poisson surface of the same samples comes within 1 mm of most of them.

Run: ``PYTHONPATH=$PWD python benchmarks/bench_explore_merge.py [--sites 50] [--repeats 5]
[--objects ellipsoid,pebble] [--meshes DIR]``. :func:`merge_timings` is importable for
other benchmarks (``bench_explore.py``): each run's one-core merging times of given sites.
"""

from __future__ import annotations

import argparse
import os
import statistics
from collections import Counter
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.spatial import cKDTree

from toolkit._open3d import o3d
from toolkit.explore.measure import measure_model
from toolkit.explore.merge import MergeError, merge_patches, sample_patches
from toolkit.explore.reach import ReachableSurface
from toolkit.explore.site import SitePatch
from toolkit.explore.spec import validate_explore
from toolkit.explore.touch import SiteFailed, touch_site
from toolkit.mesh import Mesh, builtin_mesh, load_mesh
from toolkit.sampling_points import outward_sign, surface_samples

ROOT = Path(__file__).resolve().parents[1]
MERGE_TARGET_S = 2.0
DISTANCE_TARGET_MM = 0.1
NOISE_MM = 0.02
SCANS = {"pear": ("016_pear_nontextured.ply", "m"), "flake": ("demoFlake1.ply", "mm")}
"""Scans of ``--meshes``: file and units (as ``experiments/scenes/pear.toml`` and ``flake.toml``)."""


def whole_reach(mesh: Mesh, n: int = 4000, seed: int = 0) -> ReachableSurface:
    """Every part of ``mesh`` as reachable: ``n`` area-uniform samples, outward normals."""
    points, normals = surface_samples(mesh, n, seed)
    normals = normals * outward_sign(mesh)
    area = np.full(n, float(mesh.trimesh.area) / n)
    return ReachableSurface(points, normals, -normals, area, float(area.sum()), float(area.sum()))


def farthest_points(points: np.ndarray, n: int) -> np.ndarray:
    """Indices of ``n`` of ``points (m, 3)`` by farthest-point sampling from the first."""
    chosen = [0]
    dist = np.linalg.norm(points - points[0], axis=1)
    for _ in range(n - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return np.array(chosen)


def touched_sites(mesh: Mesh, reach: ReachableSurface, n: int, mesh_section: dict[str, Any]
                  ) -> tuple[list[SitePatch], Counter]:
    """Up to ``n`` sites touched as an exploration touches them (``mesh_section``: the
    exploration file's ``[mesh]`` of ``mesh``), and how many were refused, by reason."""
    spec = validate_explore({"mesh": mesh_section, "sampling": {"half_length_mm": 10.0, "spacing_mm": 0.5},
                             "sensor": {"noise_mm": NOISE_MM, "seed": 1}, "patch": {"degree": 4, "tagc_weight": 0.3}},
                            "bench_explore_merge")
    sites, refused = [], Counter()
    for k, i in enumerate(farthest_points(reach.points, n)):
        try:
            sites.append(touch_site(mesh, None, spec, reach.points[i], reach.approaches[i], site_id=f"site{k}", order=k,
                                    strategy="uniform", normal_guess=reach.normals[i], nthreads=1))
        except SiteFailed as err:
            refused[err.reason] += 1
    return sites, refused


def merge_timings(sites: Sequence[SitePatch], repeats: int = 5, **options: Any) -> list[dict[str, float]]:
    """The ``timing`` of each of ``repeats`` one-thread runs of :func:`merge_patches` on
    ``sites``: its CPU seconds (``cpu``, the one-core cost the target is about, unaffected by
    other load on the machine), its wall seconds (``total``) and those of each step
    (``sample``, ``overlap``, ``fuse``, ``poisson``, ``trim``)."""
    return [merge_patches(sites, n_threads=1, **options).timing for _ in range(repeats)]


def baseline_timing(sites: Sequence[SitePatch]) -> dict[str, float]:
    """Wall (``total``) and CPU (``cpu``) seconds of one plain use of Open3D on the same sites:
    every raw sample into Poisson at Open3D's defaults (depth 8, samples_per_node 1.5), one
    thread, trimmed the same way."""
    t, cpu = time.perf_counter(), time.process_time()
    samples = sample_patches(sites, 1.0)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(samples.points))
    cloud.normals = o3d.utility.Vector3dVector(samples.normals)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=8, n_threads=1)
    far, _ = cKDTree(samples.points).query(np.asarray(mesh.vertices), distance_upper_bound=1.5)
    density = np.asarray(density)
    mesh.remove_vertices_by_mask(~np.isfinite(far) | (density < np.quantile(density, 0.02)))
    return {"total": time.perf_counter() - t, "cpu": time.process_time() - cpu}


def spread(values: Sequence[float], fmt: str = ".3f") -> str:
    """``"1.234 (1.200-1.300)"``: the median and the range of ``values`` (seconds)."""
    return f"{statistics.median(values):{fmt}} ({min(values):{fmt}}-{max(values):{fmt}})"


def untouched_check(mesh: Mesh, reach: ReachableSurface, sites: Sequence[SitePatch]) -> tuple[float, float, int]:
    """Nearest merged and untrimmed-Poisson distances (min, 10th percentile) of the mesh
    samples farther than 4 mm from any patch sample, and their count, for these sites."""
    model = merge_patches(sites, n_threads=1)
    gap, _ = cKDTree(model.samples.points).query(reach.points)
    far = reach.points[gap > 4.0]
    loose = merge_patches(sites, max_gap_mm=1e3, density_quantile=0.0, n_threads=1)

    def distances(v: np.ndarray, f: np.ndarray) -> np.ndarray:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
        return scene.compute_distance(o3d.core.Tensor(far.astype(np.float32))).numpy()

    return (float(distances(model.vertices, model.triangles).min()),
            float(np.percentile(distances(loose.vertices, loose.triangles), 10)), int(len(far)))


def objects(names: Sequence[str], meshes_dir: Path) -> list[tuple[Mesh, dict[str, Any]]]:
    """Each object's mesh and its ``[mesh]`` section (a scan missing from ``meshes_dir`` is skipped, and said so)."""
    out = []
    for name in names:
        if name in SCANS:
            file, units = SCANS[name]
            path = meshes_dir / file
            if not path.exists():
                print(f"{name}: {path} not found, skipped (--meshes DIR)")
                continue
            out.append((load_mesh(path, units=units), {"path": str(path), "units": units}))
        else:
            out.append((builtin_mesh(name, resolution_mm=1.0), {"path": f"builtin:{name}", "resolution_mm": 1.0}))
    return out


def default_meshes() -> Path:
    """``$TOUCHPATCH_MESHES``, else the first ``shared/meshes`` beside the checkout or above it."""
    if os.environ.get("TOUCHPATCH_MESHES"):
        return Path(os.environ["TOUCHPATCH_MESHES"])
    for up in ROOT.parents:
        if (up / "shared" / "meshes").is_dir():
            return up / "shared" / "meshes"
    return ROOT.parent / "shared" / "meshes"


def verdict(ok: bool) -> str:
    return "MET" if ok else "NOT MET"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sites", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--objects", default="ellipsoid,pebble,bottle,pear,flake")
    ap.add_argument("--meshes", type=Path, default=default_meshes())
    args = ap.parse_args(argv)
    all_met = True
    print(f"merging {args.sites} touched sites per object (noise {NOISE_MM} mm), one core, median of {args.repeats}\n")
    for mesh, section in objects(args.objects.split(","), args.meshes):
        reach = whole_reach(mesh)
        sites, refused = touched_sites(mesh, reach, args.sites, section)
        name = mesh.name
        runs, base_runs = [], []
        try:
            for _ in range(args.repeats):  # interleaved: the same load on both
                model = merge_patches(sites, n_threads=1)  # (the last one is measured below)
                runs.append(model.timing)
                base_runs.append(baseline_timing(sites))
        except MergeError as exc:
            print(f"{name}: {exc}")
            all_met = False
            continue
        t = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        base = {k: statistics.median(r[k] for r in base_runs) for k in base_runs[0]}
        e = measure_model(model, sites, mesh, reach, covered_within_mm=1.0)
        inside, loose, n_far = untouched_check(mesh, reach, sites[:8])
        fast = t["cpu"] < MERGE_TARGET_S
        close = e.model_to_mesh_mean_mm is not None and e.model_to_mesh_mean_mm < DISTANCE_TARGET_MM
        open_ = inside > 2.0
        all_met &= fast and close and open_
        steps = ", ".join(f"{k} {v:.3f}" for k, v in t.items() if k not in ("total", "cpu"))
        why = ", ".join(f"{n} {reason}" for reason, n in sorted(refused.items())) or "none"
        print(f"{name}: {len(sites)} sites (refused: {why}), {model.params['n_fused']} fused points, "
              f"{len(model.triangles)} triangles, {model.trimmed_fraction:.0%} of the Poisson surface trimmed")
        print(f"  merge {spread([r['cpu'] for r in runs])} CPU s on one core (median, range of {args.repeats}), "
              f"{t['total']:.3f} s wall ({steps}); baseline (raw samples, Open3D defaults, interleaved) "
              f"{spread([r['cpu'] for r in base_runs])} CPU s, {base['total']:.3f} s wall: ratio {t['cpu'] / base['cpu']:.2f}   "
              f"[target < {MERGE_TARGET_S:g} s for {len(sites)} sites: {verdict(fast)}]")
        print(f"  coverage {e.coverage:.1%}; mean distance model->mesh {e.model_to_mesh_mean_mm:.4f} mm, "
              f"mesh->model {e.mesh_to_model_mean_mm:.4f} mm, chamfer {e.chamfer_mm:.4f} mm, Hausdorff "
              f"{e.hausdorff_mm:.3f} mm   [target mean < {DISTANCE_TARGET_MM:g} mm: {verdict(close)}]")
        k_text = ("n/a" if e.curvature_rel_median is None
                  else f"{e.curvature_rel_median:.3f} median, {e.curvature_rel_p90:.3f} p90 vs {e.curvature_truth}")
        print(f"  normals {e.normal_deg_mean:.2f} deg mean, {e.normal_deg_p90:.2f} p90; curvature relative error "
              f"{k_text}; overlapping patches disagree by {e.overlap_rms_mm:.3f} mm RMS")
        print(f"  untouched space (8 sites, {n_far} mesh samples > 4 mm from any patch): nearest merged surface "
              f"{inside:.2f} mm, untrimmed Poisson 10th percentile {loose:.2f} mm   [target > 2 mm: {verdict(open_)}]\n")
    print("all targets MET" if all_met else "some targets NOT MET")
    return 0 if all_met else 1


if __name__ == "__main__":
    sys.exit(main())
