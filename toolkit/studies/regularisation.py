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
``touchpatch run FILE --json OUT.json`` fits that cell's patch to the same curves (its
``patches.regularised`` ``tagc``, ``err_data`` and ``err_verify`` are the cell's
``tagc``, ``err_data`` and ``err_verify``, to the bit); the errors against the exact surface
are this study's own: :func:`regularisation_fits` on the scene re-runs its whole grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from matplotlib.path import Path as MPath

from .. import analytic
from ..analytic import ImplicitSurface
from ..patch import MongePatch, fit_patch
from ..execution.tasks import Task
from ..scene import SceneRun, patch_options, run_pipeline, sensor_effects, validate_scene
from ..sensing import RaycastSensor, SensingError
from .common import (
    BOTTLE, BUILTIN_SHAPES, THESIS_ESTIMATOR, Config, _clock, _mesh, median_of, ok_results, report_failures,
    scene_for, slug, worker_threads,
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
    half length, its estimator (the thesis's per-curve one), ``[patch]`` at the thesis's
    degree 4 and lambda 0.3. (The plain patch's coefficients between the curves are barely
    determined: on the noise-free bottle neck the joint fit's frame, 0.02 deg from the
    per-curve one and nearer the truth, moves the plain patch's verification error from 0.03
    to 0.6 mm. The study measures the regularisation on Table 3.1's own estimate.)"""
    return scene_for(shape, None, azimuths=T31["azimuths"], tilts=T31["tilts"], points_per_curve=T31["points"],
                     verify_curves=T31["verify"], noise_mm=noise_mm, seed=seed, resolution_mm=1.0,
                     estimator=THESIS_ESTIMATOR)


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


# ----------------------------------------------------------------------------- report

#: Measures summarised over seeds per (shape, noise, degree, lambda).
_MEASURES = ("err_inside", "err_outside", "err_data", "err_verify", "tagc", "tagc_ratio", "cpu_s")


def _cells(results: dict[str, dict]) -> list[dict[str, Any]]:
    """One row per (shape, noise, degree, lambda): medians over the seeds of :data:`_MEASURES`,
    the seed range of the inside error, the true TAGC, the rank, and the failed and
    unconverged fits' counts."""
    groups: dict[tuple, list[tuple[dict, dict]]] = {}
    for r in ok_results(results, "reg-"):
        for f in r["fits"]:
            groups.setdefault((r["label"], r["noise_mm"], f["degree"], f["lambda"]), []).append((r, f))
    rows = []
    for (shape, noise, degree, lam), pairs in groups.items():
        ok = [f for _, f in pairs if f["status"] == "ok"]
        inside = [f["err_inside"] for f in ok]
        rows.append({
            "shape": shape, "noise": noise, "degree": degree, "lambda": lam, "seeds": len(pairs),
            "failed": len(pairs) - len(ok), "unconverged": sum(not f["converged"] for f in ok),
            **{m: median_of([f[m] for f in ok]) for m in _MEASURES},
            "err_inside_min": min(inside, default=None), "err_inside_max": max(inside, default=None),
            "tagc_true": median_of([r["tagc_true"] for r, _ in pairs]),
            "rank": min((f["rank"] for f in ok), default=None), "free": ok[0]["free_coefficients"] if ok else None,
            "condition": median_of([f["condition"] for f in ok]),
        })
    return rows


def _best(cells: list[dict], measure: str) -> dict | None:
    """The cell of least median ``measure`` (ties: the smaller lambda)."""
    sel = [c for c in cells if c[measure] is not None]
    return min(sel, key=lambda c: (c[measure], c["lambda"])) if sel else None


def _lam(lam: float) -> str:
    return f"{lam:g}"


def _num(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def fig_regularisation(cells: list[dict], shapes: Sequence[str], noise: float, what: str) -> Any:
    """Median errors (``what="errors"``: inside, top row, and outside, bottom) or TAGC fitted /
    true (``what="tagc"``) against lambda, one panel per shape, one line per degree."""
    from .. import report as rp  # noqa: F401  (the Agg backend)
    import matplotlib.pyplot as plt

    rows = (("err_inside", "err. vs true, inside (mm)"), ("err_outside", "err. vs true, outside (mm)")) \
        if what == "errors" else (("tagc_ratio", "TAGC fitted / true"),)
    fig, axes = plt.subplots(len(rows), len(shapes), figsize=(9, 2.3 * len(rows) + 0.6), squeeze=False, sharex=True)
    degrees = sorted({c["degree"] for c in cells})
    for j, shape in enumerate(shapes):
        for i, (key, label) in enumerate(rows):
            ax = axes[i, j]
            for d in degrees:
                sel = sorted((c for c in cells if c["shape"] == shape and c["noise"] == noise and c["degree"] == d
                              and c[key] is not None), key=lambda c: c["lambda"])
                ax.plot([REG_WEIGHTS.index(c["lambda"]) for c in sel], [c[key] for c in sel], marker="o", ms=3,
                        label=f"degree {d}")
            ax.axvline(REG_WEIGHTS.index(THESIS_WEIGHT), color="grey", ls=":", lw=1)
            if what == "tagc":
                ax.axhline(1.0, color="black", lw=0.8)
            ax.set_yscale("log")
            ax.grid(which="both", alpha=0.3)
            ax.tick_params(labelsize=8)
            if i == 0:
                ax.set_title(shape, fontsize=10)
            if j == 0:
                ax.set_ylabel(label, fontsize=9)
            ax.set_xticks(range(len(REG_WEIGHTS)))
            ax.set_xticklabels([_lam(w) for w in REG_WEIGHTS])
        axes[-1, j].set_xlabel("lambda", fontsize=9)
    axes[0, -1].legend(fontsize=7)
    fig.tight_layout()
    return fig


def build_regularisation(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    """The regularisation section: per-shape tables of the error against the exact surface by
    noise, lambda and degree, the best lambda per shape, noise and degree beside lambda =
    0.3, two figures and the cost. Returns the summary (``best``, ``tagc_true``,
    ``cpu_s``, ``findings``)."""
    from .. import report as rp

    runs = ok_results(results, "reg-")
    report.section(
        "Regularisation: lambda and the patch degree against the true surface",
        f"The TAGC weight lambda of (3.8) from 0 (the plain fit) to 3 ({', '.join(map(_lam, REG_WEIGHTS))}) and the "
        f"patch degree {REG_DEGREES[0]} to {REG_DEGREES[-1]}, all fitted to the same data curves of each scene: "
        "Table 3.1's layout (three 19-point curves, planes at azimuths 10/70/130 deg tilted 4/-6/8 deg, nine "
        "verification curves, the thesis's per-curve estimate) on the bottle neck (+-12 mm, hyperbolic), the ellipsoid (+-10 mm, elliptic: not a "
        "polynomial graph in any frame) and the saddle (+-10 mm, hyperbolic with larger curvatures, a quadric graph "
        "with a small cubic, nearly inside the patches' own family), at sensor noise "
        f"{', '.join(f'{n:g}' for n in (REG_NOISE_QUICK if cfg.quick else REG_NOISE))} mm "
        f"({REG_SEEDS_QUICK if cfg.quick else REG_SEEDS} seed(s) per noisy level, one noise-free). The error against "
        "the true surface is the mean |dz| along the patch's z between the patch and the exact surface (seen as a "
        "graph over the estimated tangent plane): 'inside' on the patch's own TAGC grid over its domain (the convex "
        "hull of the curves' projections, about 1500 points), 'outside' on the same lattice over the ring from the "
        f"domain's edge to {OUTSIDE_SCALE:g} times its size. The true TAGC is the exact surface's integral of |K| dA "
        "over the same domain on the same grid, the sum the patch's TAGC makes. Values are medians over seeds. "
        "To re-run one cell: set [patch] degree and tagc_weight in its scene's file (e.g. "
        "scenes/reg-bottle-neck-n0.05-s1.toml) to the cell's and run 'touchpatch run FILE --json OUT.json': "
        "OUT.json's patches.regularised.tagc, err_data and err_verify are the cell's TAGC, data and verification "
        "errors to the bit (tested); the errors against the true surface are this study's own measures "
        "(toolkit.studies.regularisation.regularisation_fits(scene) re-runs the scene's whole grid).")
    cells = _cells(results)
    if not cells:
        report_failures(report, results, "reg-", "regularisation scenes that failed")
        return {"findings": []}
    shapes = [s.name for s in REG_SHAPES if any(c["shape"] == s.name for c in cells)]
    noises = sorted({c["noise"] for c in cells})
    degrees = sorted({c["degree"] for c in cells})
    at = {(c["shape"], c["noise"], c["degree"], c["lambda"]): c for c in cells}

    for shape in shapes:
        rows = []
        for noise in noises:
            for lam in REG_WEIGHTS:
                row: dict[str, Any] = {"noise": noise, "lambda": lam}
                for d in degrees:
                    c = at.get((shape, noise, d, lam), {})
                    row[f"in{d}"], row[f"out{d}"] = c.get("err_inside"), c.get("err_outside")
                c4 = at.get((shape, noise, 4, lam), {})
                row["spread4"] = c4["err_inside_max"] - c4["err_inside_min"] if c4.get("seeds", 0) > 1 and c4["err_inside_max"] is not None else None
                row["seeds"] = c4.get("seeds")
                rows.append(row)
        report.table(
            f"regularisation_{slug(shape)}", rows,
            [rp.Col("noise", "noise (mm)", ".3g"), rp.Col("lambda", "lambda", "g")]
            + [rp.Col(f"in{d}", f"err. vs true, inside, degree {d} (mm)", ".4f") for d in degrees]
            + [rp.Col("spread4", "inside, degree 4, seed range (mm)", ".4f")]
            + [rp.Col(f"out{d}", f"err. vs true, outside, degree {d} (mm)", ".3f") for d in degrees]
            + [rp.Col("seeds", "seeds")],
            caption=f"{shape}: medians over seeds of the patch's error against the exact surface inside its domain "
                    f"and on the ring outside it (to {OUTSIDE_SCALE:g} times the domain); the seed range is max - min "
                    "over the seeds at degree 4. Lambda is dimensionless (data in mm).")

    best_rows, best = [], {}
    for shape in shapes:
        for noise in noises:
            for d in degrees:
                sel = [at[(shape, noise, d, lam)] for lam in REG_WEIGHTS if (shape, noise, d, lam) in at]
                b_in, b_out = _best(sel, "err_inside"), _best(sel, "err_outside")
                thesis, plain = at.get((shape, noise, d, THESIS_WEIGHT), {}), at.get((shape, noise, d, 0.0), {})
                if b_in is None:
                    continue
                best_rows.append({
                    "shape": shape, "noise": noise, "degree": d, "best_in": b_in["lambda"], "in_best": b_in["err_inside"],
                    "in_03": thesis.get("err_inside"), "in_0": plain.get("err_inside"),
                    "best_out": b_out["lambda"], "out_best": b_out["err_outside"], "out_03": thesis.get("err_outside"),
                    "tagc_true": b_in["tagc_true"], "tagc_03": thesis.get("tagc"), "ratio_03": thesis.get("tagc_ratio"),
                })
                best[f"{shape}@{noise:g}@d{d}"] = {"inside": b_in["lambda"], "outside": b_out["lambda"]}
    report.table("regularisation_best", best_rows, [
        rp.Col("shape", "shape"), rp.Col("noise", "noise (mm)", ".3g"), rp.Col("degree", "degree"),
        rp.Col("best_in", "best lambda, inside", "g"), rp.Col("in_best", "err. inside at best (mm)", ".4f"),
        rp.Col("in_03", "err. inside at lambda 0.3 (mm)", ".4f"), rp.Col("in_0", "err. inside at lambda 0 (mm)", ".4f"),
        rp.Col("best_out", "best lambda, outside", "g"), rp.Col("out_best", "err. outside at best (mm)", ".3f"),
        rp.Col("out_03", "err. outside at lambda 0.3 (mm)", ".3f"),
        rp.Col("tagc_true", "true TAGC", ".4f"), rp.Col("tagc_03", "TAGC at lambda 0.3", ".4f"),
        rp.Col("ratio_03", "TAGC fitted / true at lambda 0.3", ".3f"),
    ], caption="The best lambda (least median error against the exact surface) per shape, noise and degree, inside "
               "and outside the domain, beside the thesis's lambda = 0.3 and the plain fit; the true surface's TAGC "
               "over the same domain beside the fitted one's (TAGC and lambda are dimensionless).")
    report.data("regularisation_cells", cells)
    report.data("regularisation_per_seed", [
        {"shape": r["label"], "noise": r["noise_mm"], "seed": r["seed"], "tagc_true": r["tagc_true"],
         **{k: v for k, v in f.items() if k != "status"}, "status": f["status"]}
        for r in runs for f in r["fits"]])

    top = max(noises)
    report.figure("regularisation_errors", fig_regularisation(cells, shapes, top, "errors"),
                  f"Median error of the patch against the exact surface inside its domain (top) and outside it (bottom, "
                  f"the ring to {OUTSIDE_SCALE:g} times the domain) against lambda, per degree, at noise {top:g} mm "
                  "(the dotted line is the thesis's lambda = 0.3).")
    report.figure("regularisation_tagc", fig_regularisation(cells, shapes, top, "tagc"),
                  f"The fitted patches' TAGC over the true surface's over the same domain against lambda, per degree, "
                  f"at noise {top:g} mm (1: the true surface's TAGC).")

    findings = _findings(cells, at, shapes, noises, degrees, runs)
    cpu = {k: sum(r["timing_s"][k] for r in runs) for k in ("sensing", "truth", "fits")}
    fit_cpu = [f["cpu_s"] for r in runs for f in r["fits"]]
    n_fits = len(fit_cpu)
    failed = sum(f["status"] != "ok" for r in runs for f in r["fits"])
    unconverged = sum(c["unconverged"] for c in cells)
    conds = [c["condition"] for c in cells if c["condition"] is not None]
    full = sum(c["rank"] == c["free"] for c in cells if c["rank"] is not None)
    report.text(" ".join(findings))
    report.text(
        f"Cost: {len(runs)} scenes, {n_fits} fits; CPU {sum(cpu.values()):.1f} s (sensing {cpu['sensing']:.1f} s, exact "
        f"surface {cpu['truth']:.1f} s, fits {cpu['fits']:.1f} s: median {1e3 * float(np.median(fit_cpu)):.1f} ms, "
        f"slowest {1e3 * max(fit_cpu):.1f} ms per fit). {failed} fit(s) failed (ran away), {unconverged} ended at the "
        f"iteration cap; {full} of {len(cells)} (shape, noise, degree, lambda) cells at full rank on every seed, "
        f"median conditions of the least-squares system {min(conds):.3g} to {max(conds):.3g}.")
    report_failures(report, results, "reg-", "regularisation scenes that failed")
    bad = [{"key": f"{k} degree {f['degree']} lambda {_lam(f['lambda'])}", "error_type": "ValueError", "error": f["error"]}
           for k, r in results.items() if k.startswith("reg-") and r.get("status") == "ok"
           for f in r["fits"] if f["status"] != "ok"]
    if bad:
        report.failures("regularisation fits that failed (their cells' medians leave them out)", bad)
    return {"best": best, "tagc_true": {s: median_of([r["tagc_true"] for r in runs if r["label"] == s]) for s in shapes},
            "cpu_s": cpu, "fits": n_fits, "failed_fits": failed, "findings": findings}


#: Relative slack of the TAGC-against-lambda monotonicity count (the minimiser stops at a
#: relative objective change of 1e-7; a local minimum can break monotonicity by more).
MONOTONE_RTOL = 1e-6


def tagc_rise(fits: Sequence[dict[str, Any]]) -> dict[int, float]:
    """Per degree, the largest relative rise ``tagc(next lambda) / tagc - 1`` of the fitted
    TAGC from one lambda to the next over the successful fits of one scene (<= 0: the TAGC
    does not increase with lambda). For global minima it cannot rise: with ``l1 < l2`` and
    minima ``a1, a2``, adding the two optimality inequalities gives
    ``(l2 - l1)(g(a1) - g(a2)) >= 0``; (3.8) is not convex, and a local minimum may break it."""
    out = {}
    for d in sorted({f["degree"] for f in fits}):
        t = [f["tagc"] for f in sorted(fits, key=lambda f: f["lambda"]) if f["degree"] == d and f["status"] == "ok"]
        out[d] = max((b / a - 1.0 for a, b in zip(t, t[1:])), default=0.0)
    return out


def _findings(cells, at, shapes, noises, degrees, runs) -> list[str]:
    """The section's conclusions in words, with their numbers (see :func:`build_regularisation`)."""
    out, top = [], max(noises)

    def get(shape, noise, d, lam, key):
        return at.get((shape, noise, d, lam), {}).get(key)

    cases = [(s, n, d) for s in shapes for n in noises for d in degrees]
    pairs = [(get(*case, THESIS_WEIGHT, "err_inside"), _best([at[k] for k in at if k[:3] == case], "err_inside"))
             for case in cases]
    pairs = [(e03, b) for e03, b in pairs if e03 is not None and b is not None]  # cells whose every fit failed: none
    near = sum(e03 <= 1.05 * b["err_inside"] for e03, b in pairs)
    counts = {lam: sum(b["lambda"] == lam for _, b in pairs) for lam in REG_WEIGHTS}
    out.append(f"Lambda = 0.3 (the thesis's) is the best lambda, or within 5 % of the best, for the error inside the "
               f"domain in {near} of {len(pairs)} (shape, noise, degree) cases; the best lambda is "
               + ", ".join(f"{_lam(lam)} in {n}" for lam, n in counts.items() if n) + ".")

    for shape in shapes:
        parts, vs = [], []
        for noise in noises:
            b = _best([at[k] for k in at if k[:3] == (shape, noise, 4)], "err_inside")
            e03 = get(shape, noise, 4, THESIS_WEIGHT, "err_inside")
            if b is None or e03 is None:
                continue
            parts.append(f"lambda {_lam(b['lambda'])} ({b['err_inside']:.4f} mm) at noise {noise:g} mm")
            vs.append(f"{e03:.4f} mm ({e03 / b['err_inside']:.2f} times the best)")
        every = _best([at[k] for k in at if k[:2] == (shape, top)], "err_inside")
        if every is None or not parts:
            continue
        out.append(f"{shape}, degree 4: the least error inside the domain is at {', '.join(parts)}; lambda = 0.3 gives "
                   f"{', '.join(vs)}. Over all degrees the best cell at noise {top:g} mm is degree {every['degree']}, "
                   f"lambda {_lam(every['lambda'])} ({every['err_inside']:.4f} mm).")
    outs, factors = [], []
    for shape in shapes:
        lams = []
        for noise in noises:
            b = _best([at[k] for k in at if k[:3] == (shape, noise, 4)], "err_outside")
            e03 = get(shape, noise, 4, THESIS_WEIGHT, "err_outside")
            lams.append("-" if b is None else _lam(b["lambda"]))
            if b is not None and e03 is not None:
                factors.append(e03 / b["err_outside"])
        outs.append(f"{shape} {'/'.join(lams)}")
    spread = [c["err_outside"] / c["err_inside"] for c in cells if c["lambda"] > 0 and c["err_inside"]]
    out.append(f"Outside the domain (the ring to {OUTSIDE_SCALE:g} times it) the best lambda at degree 4 is "
               + ", ".join(outs) + f" (noise {'/'.join(f'{n:g}' for n in noises)} mm); lambda = 0.3's outside error is "
               f"{_num(min(factors, default=None), '.2f')} to {_num(max(factors, default=None), '.2f')} times the best; with lambda > 0 the error outside is "
               f"{_num(min(spread, default=None), '.1f')} to {_num(max(spread, default=None), '.1f')} times the error inside (medians per cell).")
    by_degree = {lam: [median_of([get(s, top, d, lam, "err_inside") for s in shapes]) for d in degrees]
                 for lam in (0.0, THESIS_WEIGHT)}
    best_d = min(((e, d) for e, d in zip(by_degree[THESIS_WEIGHT], degrees) if e is not None), default=(None, "-"))[1]
    grows = None not in by_degree[0.0] and all(b > a for a, b in zip(by_degree[0.0], by_degree[0.0][1:]))
    out.append(f"The degree: at noise {top:g} mm the plain fit's inside error (median over the shapes) is "
               + ", ".join(_num(e, ".3f") for e in by_degree[0.0]) + f" mm for degree {degrees[0]} to {degrees[-1]}"
               + (" (the folds along the coefficients the three curves leave weak grow with the degree)" if grows else "")
               + ", the regularised one's "
               "(lambda 0.3) " + ", ".join(_num(e, ".3f") for e in by_degree[THESIS_WEIGHT]) + f" mm, least at degree {best_d}.")
    reg = [c for c in cells if c["lambda"] > 0 and c["tagc_ratio"] is not None]
    plain = [c["tagc_ratio"] for c in cells if c["lambda"] == 0 and c["tagc_ratio"] is not None]
    per_shape = "; ".join(f"{s} " + "/".join(_num(get(s, top, d, THESIS_WEIGHT, "tagc_ratio"), ".2f") for d in degrees)
                          for s in shapes)
    ratios = [c["tagc_ratio"] for c in reg]
    below = sum(r < 1 for r in ratios)
    verdict = ("does not approach the true one as lambda grows, it falls below it" if below > len(reg) / 2
               else "stays near or above the true one")
    out.append(f"The fitted TAGC {verdict}: at lambda 0.3 and "
               f"noise {top:g} mm fitted / true is {per_shape} for degree {degrees[0]} to {degrees[-1]}; "
               f"{below} of {len(reg)} regularised cells are below 1 (ratios "
               f"{_num(min(ratios, default=None), '.2f')} to {_num(max(ratios, default=None), '.2f')}), while the plain "
               f"fits' are {_num(min(plain, default=None), '.2f')} to {_num(max(plain, default=None), '.2f')}.")
    if BOTTLE.name in shapes and (BOTTLE.name, top, 4, THESIS_WEIGHT) in at:
        c = at[(BOTTLE.name, top, 4, THESIS_WEIGHT)]
        out.append(f"The built-in bottle neck's true TAGC over the Table 3.1 domain is {_num(c['tagc_true'], '.3f')} (the "
                   f"issue: about 0.25) against {_num(c['tagc'], '.3f')} for the regularised degree-4 patch at noise "
                   f"{top:g} mm (ratio {_num(c['tagc_ratio'], '.2f')}).")
    rises = [(r["label"], d, rise) for r in runs for d, rise in tagc_rise(r["fits"]).items()]
    broken = [x for x in rises if x[2] > MONOTONE_RTOL]
    text = (f"The fitted TAGC does not increase with lambda in {len(rises) - len(broken)} of {len(rises)} (scene, degree) "
            f"sequences (relative slack {MONOTONE_RTOL:g})")
    if broken:
        worst = max(broken, key=lambda x: x[2])
        text += (f"; in the other {len(broken)} ({', '.join(sorted({x[0] for x in broken}))}) it rises by up to "
                 f"{100 * worst[2]:.0f} % ({worst[0]}, degree {worst[1]}): (3.8) is not convex and each fit ends in a "
                 "local minimum near its own start, which need not follow the global minima's order")
    out.append(text + ".")
    return out
