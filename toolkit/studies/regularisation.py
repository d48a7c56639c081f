"""The regularisation's own study: the TAGC weight lambda (3.8) and the patch degree
against the error of the patch on the exact surface, inside and outside its domain, and the
fitted patches' TAGC against the true surface's over the same domain.

Per scene (shape, noise, seed) the data are sensed once, with Table 3.1's layout
(:data:`.tables.T31`: three 19-point curves, planes at azimuths 10/70/130 deg tilted
4/-6/8 deg, nine verification curves); then every (degree, lambda) of :data:`REG_DEGREES` x
:data:`REG_WEIGHTS` is fitted to the same curves in the same estimated Darboux frame. The
exact surface, seen as a graph ``z(x, y)`` over that frame's tangent plane, gives the
reference heights on the patch's own TAGC grid (inside the domain) and on a ring of the same
lattice from the domain's edge to :data:`OUTSIDE_SCALE` times its size (outside), and the true
TAGC on the patch's grid (:func:`true_tagc`).

One cell re-runs from its scene file: the report's ``scenes/<key>.toml`` holds the scene with
``[patch] degree = 4`` and ``tagc_weight = 0.3``; with those two values set to the cell's,
``touchpatch run`` fits that cell's patch to the same curves (its ``patch.regularised``
``tagc`` and ``error_data_mm`` are the cell's ``tagc`` and ``err_data``, to the bit; the
errors against the exact surface are this study's own, :func:`regularisation_task`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from matplotlib.path import Path as MPath

from .. import analytic
from ..analytic import ImplicitSurface
from ..patch import MongePatch, fit_patch
from ..runner import Task
from ..scene import SceneRun, patch_options, run_pipeline, sensor_effects, validate_scene
from ..sensing import RaycastSensor, SensingError
from .common import (
    BOTTLE, BUILTIN_SHAPES, Config, _clock, _mesh, median_of, ok_results, report_failures, scene_for, slug,
    worker_threads,
)
from .tables import T31

#: The TAGC weights lambda of (3.8) (dimensionless, for data in mm); 0 is the plain fit (3.4).
REG_WEIGHTS = (0.0, 0.03, 0.1, 0.3, 1.0, 3.0)
#: Patch degrees (3: four free coefficients ... 6: 22).
REG_DEGREES = (3, 4, 5, 6)
#: The thesis's lambda.
THESIS_WEIGHT = 0.3
#: Sensor noise levels, mm (0.05 is Table 3.1's).
REG_NOISE = (0.0, 0.02, 0.05)
REG_NOISE_QUICK = (0.0, 0.05)
#: Noise realisations per noisy scene (a noise-free scene has one).
REG_SEEDS, REG_SEEDS_QUICK = 5, 1
#: The outside ring reaches this multiple of the domain (scaled about the reference point).
OUTSIDE_SCALE = 1.3

_BY_NAME = {s.name: s for s in BUILTIN_SHAPES}
#: The bottle neck of Table 3.1 (hyperbolic, a surface of revolution); the ellipsoid (elliptic,
#: K > 0, not a polynomial graph in any frame); the saddle (hyperbolic with larger
#: curvatures, -0.05 and 0.03 1/mm: a quadric graph with a small cubic, so nearly inside the
#: patches' own family, where the regulariser can only bias the fit).
REG_SHAPES = (BOTTLE, _BY_NAME["ellipsoid"], _BY_NAME["saddle"])


# ----------------------------------------------------------------------------- the true surface


def graph_over_frame(surface: ImplicitSurface, frame: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The surface seen as a graph ``z(x, y)`` over the tangent plane of ``frame``.

    Parameters
    ----------
    surface : ImplicitSurface
        Exact surface, mm.
    frame : (4, 4) float
        Frame -> world transform (columns x, y, z axes; origin), mm; z along the outward normal.
    xy : (n, 2) float
        Points of the tangent plane in frame coordinates, mm.

    Returns
    -------
    z : (n,) float
        Height of the surface above each point along the frame's z, mm (the surface point on
        the line through ``(x, y, 0)`` along z, found by Newton's method from the plane).
    density : (n,) float
        ``|K| sqrt(1 + |grad z|^2)``, 1/mm^2: the Gaussian curvature ``K = k1 k2`` of the
        surface there (frame independent) times the graph's area factor ``1 / |n . z|``, the
        integrand of the TAGC (3.6) in ``dx dy`` as :attr:`toolkit.patch.MongePatch.tagc`
        sums it for the patch.

    Raises
    ------
    ValueError
        A line along z misses the surface (the projection does not converge), or meets it
        tangentially (the graph is not defined there).
    """
    f = np.asarray(frame, float)
    xy = np.asarray(xy, float)
    if f.shape != (4, 4) or xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"expected a (4, 4) frame and (n, 2) points, got {f.shape} and {xy.shape}")
    rot, origin = f[:3, :3], f[:3, 3]
    axis = rot[:, 2]
    on = analytic.project_to_surface(surface, origin + xy @ rot[:, :2].T, direction=axis)
    z = (on - origin) @ axis
    ex = analytic.exact_curvature(surface, on)
    cos = np.abs(ex.normal @ axis)
    if not np.all(cos > 1e-9):
        bad = np.flatnonzero(~(cos > 1e-9))[:5].tolist()
        raise ValueError(f"the surface is tangent to the frame's z axis at grid points {bad}: no graph over the tangent plane")
    return z, np.abs(ex.k1 * ex.k2) / cos


def true_tagc(surface: ImplicitSurface, frame: np.ndarray, grid: np.ndarray, spacing: float) -> float:
    """TAGC (3.6) of the exact surface over a domain, by (3.7) on ``grid`` ``(m, 2)`` (mm) of
    spacing ``spacing`` mm: ``spacing^2 sum |K| sqrt(1 + |grad z|^2)`` (dimensionless), the
    sum the patch's own TAGC makes on its grid (:func:`graph_over_frame`)."""
    return float(spacing) ** 2 * float(np.sum(graph_over_frame(surface, frame, grid)[1]))


def outside_ring(domain: np.ndarray, spacing: float, scale: float = OUTSIDE_SCALE) -> np.ndarray:
    """Lattice points ``(r, 2)`` of spacing ``spacing`` mm (through the origin) inside
    ``scale`` times the polygon ``domain`` ``(k, 2)`` (mm, about the origin) and outside it."""
    if not scale > 1:
        raise ValueError(f"scale must be > 1, got {scale}")
    outer = np.asarray(domain, float) * scale
    lo, hi = np.floor(outer.min(axis=0) / spacing), np.ceil(outer.max(axis=0) / spacing)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1) * spacing, np.arange(lo[1], hi[1] + 1) * spacing)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    keep = MPath(outer).contains_points(pts) & ~MPath(np.asarray(domain, float)).contains_points(pts)
    return pts[keep]


@dataclass(frozen=True)
class DomainTruth:
    """The exact surface over one patch's domain, in its frame.

    Attributes
    ----------
    grid : (m, 2) float
        The patch's TAGC grid (inside the domain), mm.
    z_grid : (m,) float
        Exact heights there, mm.
    ring : (r, 2) float
        :func:`outside_ring` points, mm.
    z_ring : (r,) float
        Exact heights there, mm.
    spacing : float
        Grid spacing, mm.
    tagc : float
        True TAGC over the domain on ``grid`` (:func:`true_tagc`).
    """

    grid: np.ndarray
    spacing: float
    z_grid: np.ndarray
    ring: np.ndarray
    z_ring: np.ndarray
    tagc: float

    @classmethod
    def of(cls, surface: ImplicitSurface, patch: MongePatch) -> "DomainTruth":
        z_grid, density = graph_over_frame(surface, patch.frame, patch.grid)
        ring = outside_ring(patch.domain, patch.grid_spacing)
        z_ring, _ = graph_over_frame(surface, patch.frame, ring)
        h = patch.grid_spacing
        return cls(patch.grid, h, z_grid, ring, z_ring, h * h * float(density.sum()))

    def errors(self, patch: MongePatch) -> dict[str, float]:
        """Mean (and max) ``|dz|`` of ``patch`` against the surface inside and outside, mm."""
        d_in = np.abs(patch.height(self.grid[:, 0], self.grid[:, 1]) - self.z_grid)
        d_out = np.abs(patch.height(self.ring[:, 0], self.ring[:, 1]) - self.z_ring)
        return {"err_inside": float(d_in.mean()), "max_err_inside": float(d_in.max()),
                "err_outside": float(d_out.mean()), "max_err_outside": float(d_out.max())}


# ----------------------------------------------------------------------------- tasks


def regularisation_scene(shape, noise_mm: float, seed: int) -> dict[str, Any]:
    """The scene of one task: ``shape`` sampled as Table 3.1 (:data:`.tables.T31`), its own
    half length, ``[patch]`` at the thesis's degree 4 and lambda 0.3."""
    return scene_for(shape, None, azimuths=T31["azimuths"], tilts=T31["tilts"], points_per_curve=T31["points"],
                     verify_curves=T31["verify"], noise_mm=noise_mm, seed=seed, resolution_mm=1.0)


def regularisation_tasks(cfg: Config) -> list[Task]:
    """One task per shape of :data:`REG_SHAPES`, noise level and seed (keys
    ``reg-<shape>-n<noise>-s<seed>``); each fits the whole (degree, lambda) grid."""
    noises = REG_NOISE_QUICK if cfg.quick else REG_NOISE
    seeds = REG_SEEDS_QUICK if cfg.quick else REG_SEEDS
    tasks = []
    for shape in REG_SHAPES:
        for noise in noises:
            for seed in range(1, (1 if noise == 0 else seeds) + 1):
                tasks.append(Task(f"reg-{slug(shape.name)}-n{noise:g}-s{seed}",
                                  "toolkit.studies.regularisation:regularisation_task",
                                  {"scene": regularisation_scene(shape, noise, seed), "label": shape.name,
                                   "degrees": list(REG_DEGREES), "weights": list(REG_WEIGHTS)}))
    return tasks


def _cell(patch: MongePatch, truth: DomainTruth, data_pts: np.ndarray, verify_pts: np.ndarray | None) -> dict[str, Any]:
    return {
        "status": "ok", **truth.errors(patch),
        "err_data": patch.mean_abs_error(data_pts),
        "err_verify": patch.mean_abs_error(verify_pts) if verify_pts is not None else None,
        "tagc": patch.tagc, "tagc_ratio": patch.tagc / truth.tagc if truth.tagc > 0 else None,
        "rank": patch.rank, "free_coefficients": len(patch.exponents), "condition": patch.condition,
        "method": patch.method, "converged": patch.converged, "iterations": patch.iterations,
        "evaluations": patch.evaluations,
    }


def regularisation_fits(scene: dict[str, Any], degrees: Sequence[int] = REG_DEGREES,
                        weights: Sequence[float] = REG_WEIGHTS) -> dict[str, Any]:
    """Sense ``scene`` once and fit every (degree, lambda) to its data curves.

    Parameters
    ----------
    scene : dict
        A scene (:mod:`toolkit.scene` schema) on a built-in mesh with an exact surface; its
        ``[patch]`` settings other than ``degree`` and ``tagc_weight`` (method, grid,
        tolerance) hold for every fit.
    degrees, weights : sequences
        Patch degrees and TAGC weights lambda.

    Returns
    -------
    dict
        ``noise_mm``, ``seed``, ``true`` and ``estimate`` (``k1, k2`` 1/mm), ``tagc_true``,
        ``grid_points``, ``ring_points``, ``grid_spacing_mm``, ``fits`` (one per degree and
        lambda, in that order: ``degree``, ``lambda``, ``status`` and, when ``"ok"``,
        ``err_inside``, ``max_err_inside``, ``err_outside``, ``max_err_outside``,
        ``err_data``, ``err_verify`` (mm, against the exact surface, the data points and the
        noisy verification curves), ``tagc``, ``tagc_ratio`` (fitted / true), ``rank``,
        ``free_coefficients``, ``condition``, ``method``, ``converged``, ``iterations``,
        ``evaluations``, ``cpu_s`` (CPU seconds of the fit); when ``"error"`` the message)
        and ``timing_s`` (CPU seconds: ``sensing`` (snap, sense, estimate), ``truth``, ``fits``).

    Raises
    ------
    ValueError
        The scene is invalid or its mesh has no exact surface; or the exact surface has no
        graph over the estimated tangent plane somewhere in the domain or ring.
    SensingError
        As :func:`toolkit.scene.run_pipeline`.
    """
    sc = validate_scene(scene, "<regularisation scene>")
    m, sen = sc["mesh"], sc["sensor"]
    mesh = _mesh(m["path"], str(m["units"]), float(m["resolution_mm"]), float(m["noise_mm"]), int(m["noise_seed"]))
    if mesh.surface is None:
        raise ValueError(f"the regularisation study needs an exact surface: mesh {m['path']!r} has none")
    sensor = RaycastSensor(mesh, sensor_effects(sc), standoff_mm=sen["standoff_mm"], min_points=sen["min_points"],
                           nthreads=worker_threads())
    run = run_pipeline(sc, mesh, sensor, SceneRun(clock=_clock), libigl=False, validation=False)
    data_pts = np.vstack([c.points for c in run.data])
    verify_pts = np.vstack([c.points for c in run.verify]) if run.verify else None
    base = patch_options(sc)
    fits, truth, t_truth = [], None, 0.0
    for degree in degrees:
        for lam in weights:
            cell: dict[str, Any] = {"degree": int(degree), "lambda": float(lam)}
            t0 = _clock()
            try:
                patch = fit_patch(run.data, run.estimate, **{**base, "degree": int(degree), "tagc_weight": float(lam)})
            except ValueError as err:  # a run-away fit: recorded, not dropped
                fits.append({**cell, "status": "error", "error": str(err), "cpu_s": _clock() - t0})
                continue
            cell["cpu_s"] = _clock() - t0
            t0 = _clock()
            if truth is None or not np.array_equal(truth.grid, patch.grid):  # one grid per scene, by construction
                truth = DomainTruth.of(mesh.surface, patch)
            t_truth += _clock() - t0
            fits.append({**cell, **_cell(patch, truth, data_pts, verify_pts)})
    sensing = sum(run.timing[k] for k in ("snap", "sense", "estimate"))
    return {
        "noise_mm": float(sen["noise_mm"] or 0.0), "seed": int(sen["seed"]),
        "true": {"k1": run.exact.k1, "k2": run.exact.k2}, "estimate": {"k1": run.estimate.k1, "k2": run.estimate.k2},
        "tagc_true": truth.tagc if truth else None,
        "grid_points": len(truth.grid) if truth else 0, "ring_points": len(truth.ring) if truth else 0,
        "grid_spacing_mm": truth.spacing if truth else None,
        "fits": fits,
        "timing_s": {"sensing": sensing, "truth": t_truth, "fits": sum(f["cpu_s"] for f in fits)},
    }


def regularisation_task(scene: dict[str, Any], label: str = "", degrees: Sequence[int] = REG_DEGREES,
                        weights: Sequence[float] = REG_WEIGHTS) -> dict[str, Any]:
    """Task wrapper of :func:`regularisation_fits`: expected failures become a recorded outcome."""
    try:
        out = regularisation_fits(scene, degrees, weights)
        out["status"] = "ok"
    except (ValueError, SensingError) as err:
        out = {"status": "error", "error_type": type(err).__name__, "error": str(err)}
    out["label"] = label
    out["scene"] = scene
    return out
