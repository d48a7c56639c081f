"""Merging the touched sites' patches into one surface model (thesis Section 4.2).

Each site's patch is the exact local description of the surface around its reference point;
the merged model is a triangle mesh over everything touched and nothing else:

1. :func:`sample_patches`: every patch sampled on a grid over its domain, with outward normals
   and a predicted height error per sample (:func:`sample_sigma_mm`) from the site's own
   reported uncertainty (curvature and normal standard errors, fit residual), growing with the
   distance from the reference point.
2. :func:`overlap`: where two patches cover the same surface, how far apart they are.
3. :func:`merge_patches`: the samples fused per cell by their confidence (inverse-variance
   weights: Open3D's Poisson takes no per-point weights, so confidence enters through which
   points it gets and where they lie), then Open3D's screened Poisson reconstruction
   (``TriangleMesh.create_from_point_cloud_poisson``) of the oriented fused points, trimmed by
   Poisson density and by distance to the nearest fused point, so untouched regions stay open
   instead of being invented.

Lengths in mm; normals unit and outward.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import binom

from .site import SitePatch

if TYPE_CHECKING:  # Open3D is imported only where a mesh is built
    from .._open3d import o3d


class MergeError(ValueError):
    """The patches cannot be merged into a surface (too few sites, nothing sampled); the
    message says what is missing. The caller then reports the patches alone."""


MIN_SITES = 3
"""Fewest sites :func:`merge_patches` merges (fewer raise :class:`MergeError`)."""

MIN_FUSED_POINTS = 20
"""Fewest fused samples :func:`merge_patches` reconstructs a surface from."""

SPACING_MM = 1.0
"""Default sample spacing and fusion cell of :func:`merge_patches`, mm."""

POISSON_DEPTH = 8
"""Default octree depth of :func:`merge_patches`' Poisson reconstruction."""

DENSITY_QUANTILE = 0.05
"""Default share of the Poisson vertices of lowest density trimmed (:func:`merge_patches`)."""

MAX_GAP_SPACINGS = 2.0
"""Default ``max_gap_mm`` of :func:`merge_patches`, in sample spacings. Against 1.5 spacings on
``benchmarks/bench_explore.py``'s ellipsoid, pear and flake (2026-12-17, uniform strategy's
final models): the Chamfer distance 0.0756 / 0.0967 / 0.1310 mm against 0.0870 / 0.0970 /
0.1350 mm (a tighter trim opens holes between patches, which the mesh-to-model distance
sees), the model-to-mesh mean 0.0631 / 0.0605 / 0.0891 mm against 0.0620 / 0.0605 / 0.0726 mm
(it trims more of the Poisson rim). On ``bench_explore_merge.py``'s 50 sites of lower coverage
(72-73 % on the scans) the rim weighs more: the model-to-mesh mean is 0.101 mm on the pear and
0.126 mm on the flake, over that benchmark's 0.1 mm."""

MAX_SIGMA_MM = 0.15
"""Default cap on a patch sample's predicted error (:func:`sample_sigma_mm`), mm: on pipeline
patches at 0.02 mm noise it keeps the merged surface's mean error below 0.1 mm while 50
sites still cover over 90% of the built-in ellipsoid and pebble
(``benchmarks/bench_explore_merge.py`` prints both)."""


@dataclass(frozen=True)
class PatchSamples:
    """Oriented samples of every patch over its domain.

    Attributes
    ----------
    points : (n, 3) float
        World points on the patches, mm.
    normals : (n, 3) float
        Unit outward normals of the patches there.
    sigma_mm : (n,) float
        Predicted height error of each sample, mm (:func:`sample_sigma_mm`).
    site : (n,) int
        Index of the sample's site in the ``sites`` sequence it was sampled from.
    """

    points: np.ndarray
    normals: np.ndarray
    sigma_mm: np.ndarray
    site: np.ndarray

    def __len__(self) -> int:
        return int(len(self.points))


@dataclass(frozen=True)
class Overlap:
    """Disagreement of the patches where they overlap.

    Attributes
    ----------
    pairs : list of (int, int, int, float, float, float)
        ``(i, j, n_points, rms_mm, max_mm, normal_deg)`` for each pair of sites ``i < j`` whose
        patches overlap: the number of samples of either patch inside the other's domain on the
        same sheet, the RMS and largest height of those samples over the other patch along its
        normal (mm), and the mean angle between the two patches' normals there (degrees).
    rms_mm, max_mm : float
        The same over every overlapping sample (0 when no patches overlap).
    per_sample_mm : (n,) float
        For each sample of the :class:`PatchSamples`, its largest absolute height over any other
        patch covering it, mm; 0 where no other patch covers it (see ``overlapped``).
    overlapped : (n,) bool
        Whether another patch covers the sample.
    """

    pairs: list[tuple[int, int, int, float, float, float]]
    rms_mm: float
    max_mm: float
    per_sample_mm: np.ndarray
    overlapped: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))


@dataclass(frozen=True)
class MergedModel:
    """The merged surface: a trimmed Poisson mesh over the touched region, and what it came from.

    Attributes
    ----------
    vertices : (v, 3) float
        Mesh vertices, mm.
    triangles : (f, 3) int
        Vertex indices per triangle, wound with the outward normal.
    vertex_normals : (v, 3) float
        Unit outward vertex normals.
    samples : PatchSamples
        The patch samples the mesh was built from (the patches stay the exact local
        descriptions: :class:`~toolkit.explore.site.SitePatch`).
    overlap : Overlap
        Disagreement of the patches where they overlap.
    n_sites : int
        Number of sites merged.
    trimmed_fraction : float
        Fraction of the Poisson surface's area removed by the density and gap trimming (the
        part of the closed Poisson surface over untouched space).
    timing : dict of str to float
        Wall seconds spent in each step (``sample``, ``overlap``, ``fuse``, ``poisson``,
        ``trim``, ``total``) and the process's CPU seconds over all of it (``cpu``: with
        ``n_threads=1`` the cost on one core, whatever else the machine is running).
    params : dict
        The :func:`merge_patches` settings it was built with (``spacing_mm``, ``max_gap_mm``,
        ``max_sigma_mm``, ``poisson_depth``, ``density_quantile``, ``samples_per_node``,
        ``n_fused``: the number of fused points the Poisson solver got).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    vertex_normals: np.ndarray
    samples: PatchSamples
    overlap: Overlap
    n_sites: int
    trimmed_fraction: float
    timing: dict[str, float] = field(default_factory=dict)
    params: dict[str, Any] = field(default_factory=dict)

    def to_open3d(self) -> "o3d.geometry.TriangleMesh":
        """The mesh as an Open3D ``TriangleMesh`` with its vertex normals (a new object)."""
        from .._open3d import o3d

        # copies: Open3D's vectors refuse read-only arrays (a Mesh made of the model freezes them)
        out = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(self.vertices, np.float64)),
                                        o3d.utility.Vector3iVector(np.array(self.triangles, np.int32)))
        out.vertex_normals = o3d.utility.Vector3dVector(np.array(self.vertex_normals, np.float64))
        return out


INTERPOLATION_GAIN = 0.08
"""``beta`` (dimensionless) of the interpolation term of :func:`sample_sigma_mm`, calibrated
on pipeline patches of the built-in ellipsoid, pebble and bottle at 0.02 mm noise (three
curves of half length 10 mm, degree 4): the median ratio of the actual RMS height error to the prediction is
0.84 there, its 10th and 90th percentiles 0.2 and 2."""


def sample_sigma_mm(site: SitePatch, xy: np.ndarray) -> np.ndarray:
    """Predicted height error of a site's patch at tangent-plane points, mm.

    ``sqrt(fit^2 + (r normal_std)^2 + (r^2 k_std / 2)^2 + truncation^2 + interpolation^2)``
    with ``r = |xy|`` the distance from the reference point:

    * ``fit = residual_rms sqrt(n_coefficients / n_data_points)``: the fit's own scatter
      averaged over its data (``residual_rms`` itself when the site keeps no curves);
    * ``r normal_std``: the tilt of a wrong normal;
    * ``r^2 k_std / 2`` with ``k_std = sqrt((k1_std^2 + k2_std^2) / 2)``: the bend of a wrong
      curvature;
    * ``truncation = c_m kappa^(2m - 1) r^(2m)``: the first term of a sphere of the site's
      largest curvature ``kappa = max(|k1|, |k2|)`` that a patch of degree ``d`` cannot
      follow (``2m`` the first even power above ``d``, ``c_m`` its coefficient in
      ``R - sqrt(R^2 - r^2)``: 1/16 for degree 4);
    * ``interpolation = beta kappa r^1.5 d_c^0.5`` with ``d_c`` the distance to the nearest
      data-curve point in the tangent plane: the patch is measured only along its curves, and
      between them (the cubic vanishing on three lines through ``p`` is unseen by the data)
      its error grows with both (``beta`` = :data:`INTERPOLATION_GAIN`, an empirical fit; a
      site without curves, an exact patch, has no such term).

    Parameters
    ----------
    site : SitePatch
    xy : (n, 2) float
        Darboux-frame ``(x, y)``, mm.

    Returns
    -------
    (n,) float
    """
    return _sigma(site, np.asarray(xy, float).reshape(-1, 2), _curve_tree(site))


def _curve_tree(site: SitePatch) -> cKDTree | None:
    """k-d tree of the site's data-curve points in its tangent plane (None without curves)."""
    if not site.curves:
        return None
    return cKDTree((np.vstack(site.curves) - site.frame[:3, 3]) @ site.frame[:3, :2])


def _sigma(site: SitePatch, xy: np.ndarray, curves: cKDTree | None) -> np.ndarray:
    """:func:`sample_sigma_mm` with the site's curve tree (:func:`_curve_tree`) given."""
    r2 = np.einsum("ij,ij->i", xy, xy)
    k_std2 = (site.k1_std**2 + site.k2_std**2) / 2.0
    n_data = sum(len(c) for c in site.curves)
    fit2 = site.residual_rms_mm**2 * (min(1.0, len(site.coefficients) / n_data) if n_data else 1.0)
    m = max(i + j for i, j in site.coefficients) // 2 + 1
    kappa = max(abs(site.k1), abs(site.k2))
    truncation = abs(float(binom(0.5, m))) * kappa ** (2 * m - 1) * r2**m
    interpolation = np.zeros(len(xy))
    if curves is not None:
        d_c, _ = curves.query(xy)
        interpolation = INTERPOLATION_GAIN * kappa * r2**0.75 * np.sqrt(d_c)
    return np.sqrt(fit2 + r2 * site.normal_std**2 + r2**2 * k_std2 / 4.0 + truncation**2 + interpolation**2)


def _check_positive(value: float, name: str) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive number of mm, got {value!r}")
    return v


def _inside_convex(polygon: np.ndarray, xy: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Mask of ``xy (n, 2)`` inside the counter-clockwise convex ``polygon (k, 2)``."""
    a = polygon
    e = np.roll(polygon, -1, axis=0) - a
    cross = e[:, 0][None] * (xy[:, 1][:, None] - a[:, 1][None]) - e[:, 1][None] * (xy[:, 0][:, None] - a[:, 0][None])
    return np.all(cross >= -tol * np.linalg.norm(e, axis=1)[None], axis=1)


def _domain_grid(site: SitePatch, spacing_mm: float) -> np.ndarray:
    """Grid points ``(m, 2)`` of spacing ``spacing_mm`` (through the origin) inside the domain."""
    lo, hi = site.domain.min(axis=0), site.domain.max(axis=0)
    ax = [spacing_mm * np.arange(np.floor(lo[k] / spacing_mm), np.ceil(hi[k] / spacing_mm) + 1) for k in (0, 1)]
    gx, gy = np.meshgrid(ax[0], ax[1], indexing="ij")
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    return xy[_inside_convex(site.domain, xy)]


def sample_patches(sites: Sequence[SitePatch], spacing_mm: float = SPACING_MM, max_sigma_mm: float | None = None) -> PatchSamples:
    """Sample each patch on a square grid of ``spacing_mm`` over its domain.

    Parameters
    ----------
    sites : sequence of SitePatch
    spacing_mm : float
        Grid spacing in each patch's tangent plane, mm (> 0).
    max_sigma_mm : float, optional
        Keep only samples whose predicted error is at most this, mm: the part of each patch
        it can vouch for (none of a site whose fit is worse than this even at its reference
        point: a lone point would be no surface). None keeps the whole domain.

    Returns
    -------
    PatchSamples
        Points and normals from :meth:`SitePatch.surface_points` at the grid points inside the
        domain polygon (the reference point among them unless the cap drops it), ``sigma_mm`` from
        :func:`sample_sigma_mm`, ``site`` the index into ``sites``.

    Raises
    ------
    ValueError
        ``spacing_mm`` or ``max_sigma_mm`` is not a positive number.
    """
    s = _check_positive(spacing_mm, "spacing_mm")
    cap = None if max_sigma_mm is None else _check_positive(max_sigma_mm, "max_sigma_mm")
    points, normals, sigma, index = [], [], [], []
    for i, site in enumerate(sites):
        xy = _domain_grid(site, s)
        sig = _sigma(site, xy, _curve_tree(site))
        if cap is not None:
            keep = sig <= cap
            xy, sig = xy[keep], sig[keep]
        p, n = site.surface_points(xy)
        points.append(p)
        normals.append(n)
        sigma.append(sig)
        index.append(np.full(len(xy), i, np.int64))
    if not points:
        empty = np.zeros((0, 3))
        return PatchSamples(empty, empty.copy(), np.zeros(0), np.zeros(0, np.int64))
    return PatchSamples(np.vstack(points), np.vstack(normals), np.concatenate(sigma), np.concatenate(index))


def overlap(sites: Sequence[SitePatch], samples: PatchSamples, max_sigma_mm: float | None = None) -> Overlap:
    """Disagreement of the patches where they overlap.

    A sample of patch ``i`` counts for patch ``j`` when, in ``j``'s Darboux frame, it projects
    inside ``j``'s domain and lies on the same sheet (its normal within 60 degrees of ``j``'s
    normal there, and within ``j``'s radius of ``j``'s tangent plane, so the far side of a thin
    or closed object never counts). Its disagreement is its height over patch ``j`` along
    ``j``'s frame normal, ``z - z_j(x, y)``: two copies of a patch shifted by ``d`` along their
    normal disagree by ``d``.

    Parameters
    ----------
    sites : sequence of SitePatch
    samples : PatchSamples
        From :func:`sample_patches` of the same ``sites``.
    max_sigma_mm : float, optional
        Where patch ``j``'s predicted error (:func:`sample_sigma_mm`) exceeds this, mm, it
        vouches for nothing and is not compared (the cap the samples were taken with).

    Returns
    -------
    Overlap
    """
    n = len(samples)
    per_sample = np.zeros(n)
    covered = np.zeros(n, bool)
    pairs: list[tuple[int, int, int, float, float, float]] = []
    all_d: list[np.ndarray] = []
    rows = [np.flatnonzero(samples.site == i) for i in range(len(sites))]
    trees = [_curve_tree(s) for s in sites] if max_sigma_mm is not None else [None] * len(sites)
    centres = np.array([s.point for s in sites]).reshape(-1, 3)
    radii = np.array([s.radius_mm for s in sites])
    for i in range(len(sites)):
        for j in range(i + 1, len(sites)):
            if np.linalg.norm(centres[i] - centres[j]) > radii[i] + radii[j]:
                continue
            d_parts, angle_parts = [], []
            for a, b in ((i, j), (j, i)):
                hit, d, angle = _heights_over(sites[b], samples.points[rows[a]], samples.normals[rows[a]],
                                              max_sigma_mm, trees[b])
                if hit.any():
                    idx = rows[a][hit]
                    per_sample[idx] = np.maximum(per_sample[idx], np.abs(d))
                    covered[idx] = True
                    d_parts.append(d)
                    angle_parts.append(angle)
            if d_parts:
                d = np.concatenate(d_parts)
                pairs.append((i, j, int(len(d)), float(np.sqrt(np.mean(d**2))), float(np.max(np.abs(d))),
                              float(np.mean(np.concatenate(angle_parts)))))
                all_d.append(d)
    if all_d:
        d = np.concatenate(all_d)
        rms, largest = float(np.sqrt(np.mean(d**2))), float(np.max(np.abs(d)))
    else:
        rms = largest = 0.0
    return Overlap(pairs, rms, largest, per_sample, covered)


SAME_SHEET_DEG = 60.0
"""A sample is on another patch's sheet when its normal is within this angle of that patch's."""


def _heights_over(site: SitePatch, points: np.ndarray, normals: np.ndarray, max_sigma_mm: float | None = None,
                  curves: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which of ``points (m, 3)`` (with ``normals``) lie over ``site``'s patch on its sheet
    (where its predicted error is at most ``max_sigma_mm``), their heights over it along its
    frame normal (mm) and their normals' angle to it (deg)."""
    r = site.frame[:3, :3]
    local = (points - site.frame[:3, 3]) @ r
    hit = (np.abs(local[:, 2]) <= site.radius_mm) & _inside_convex(site.domain, local[:, :2])
    if max_sigma_mm is not None and hit.any():
        idx = np.flatnonzero(hit)
        hit[idx[_sigma(site, local[idx, :2], curves) > max_sigma_mm]] = False
    if not hit.any():
        return hit, np.zeros(0), np.zeros(0)
    x, y = local[hit, 0], local[hit, 1]
    zx, zy = site.gradient(x, y)
    own = np.column_stack([-zx, -zy, np.ones_like(x)])
    own /= np.linalg.norm(own, axis=1, keepdims=True)
    cos = np.clip(np.einsum("ij,ij->i", normals[hit] @ r, own), -1.0, 1.0)
    same = cos >= np.cos(np.radians(SAME_SHEET_DEG))
    hit[np.flatnonzero(hit)[~same]] = False
    d = local[hit, 2] - site.height(x[same], y[same])
    return hit, d, np.degrees(np.arccos(cos[same]))


def merge_patches(
    sites: Sequence[SitePatch],
    *,
    spacing_mm: float = SPACING_MM,
    poisson_depth: int = POISSON_DEPTH,
    density_quantile: float = DENSITY_QUANTILE,
    max_gap_mm: float | None = None,
    max_sigma_mm: float | None = MAX_SIGMA_MM,
    samples_per_node: float = 3.0,
    n_threads: int = 1,
) -> MergedModel:
    """Merge the sites' patches into one trimmed surface mesh.

    The patch samples (:func:`sample_patches`) are fused per cube of side ``spacing_mm`` and per
    normal direction (six bins, so the two sides of a thin object never mix): the
    inverse-variance (``1 / sigma_mm^2``) weighted mean of their points and normals. Open3D's
    screened Poisson reconstruction of those oriented points gives a closed surface; vertices
    whose Poisson density is below its ``density_quantile`` quantile, or farther than
    ``max_gap_mm`` from every fused point, are removed with their triangles, so the model covers
    what was touched and stays open over untouched space.

    Parameters
    ----------
    sites : sequence of SitePatch
        At least :data:`MIN_SITES`.
    spacing_mm : float
        Sampling spacing and fusion cell size, mm.
    poisson_depth : int
        Octree depth of the Poisson reconstruction (grid cell about
        ``1.1 * extent / 2**depth``).
    density_quantile : float
        In ``[0, 1)``: the Poisson vertices of lowest density removed.
    max_gap_mm : float, optional
        Largest distance of a kept vertex from the nearest fused point, mm; default
        :data:`MAX_GAP_SPACINGS` ``* spacing_mm``.
    max_sigma_mm : float or None
        Patch samples predicted worse than this are left out (:func:`sample_patches`), mm; the
        surface there stays open until a better site covers it. None keeps every sample.
    samples_per_node : float
        Fewest fused points per finest octree node (Open3D's ``samples_per_node``): larger
        values give a coarser, smoother and faster surface.
    n_threads : int
        Threads of the Poisson solver (1: the one-core figure; -1: all cores).

    Returns
    -------
    MergedModel

    Raises
    ------
    MergeError
        Fewer than :data:`MIN_SITES` sites, fewer than :data:`MIN_FUSED_POINTS` fused samples
        under the cap, or no surface left after trimming.
    ValueError
        A parameter out of range (named).
    """
    from .._open3d import o3d

    t0, cpu0 = time.perf_counter(), time.process_time()
    if len(sites) < MIN_SITES:
        raise MergeError(f"merging needs at least {MIN_SITES} sites, got {len(sites)}: "
                         "report the patches alone as a partial model")
    s = _check_positive(spacing_mm, "spacing_mm")
    gap = MAX_GAP_SPACINGS * s if max_gap_mm is None else _check_positive(max_gap_mm, "max_gap_mm")
    if isinstance(poisson_depth, bool) or not isinstance(poisson_depth, (int, np.integer)) or not 4 <= poisson_depth <= 12:
        raise ValueError(f"poisson_depth must be an integer from 4 to 12, got {poisson_depth!r}")
    q = float(density_quantile)
    if not 0.0 <= q < 1.0:
        raise ValueError(f"density_quantile must be in [0, 1), got {density_quantile!r}")
    timing: dict[str, float] = {}

    samples = sample_patches(sites, s, max_sigma_mm)
    timing["sample"] = time.perf_counter() - t0
    t = time.perf_counter()
    agree = overlap(sites, samples, max_sigma_mm)
    timing["overlap"] = time.perf_counter() - t
    t = time.perf_counter()
    points, normals = fuse_samples(samples, s)
    timing["fuse"] = time.perf_counter() - t
    if len(points) < MIN_FUSED_POINTS:
        raise MergeError(f"the {len(sites)} patches give {len(points)} samples predicted within max_sigma_mm = "
                         f"{max_sigma_mm} mm, too few for a surface (at least {MIN_FUSED_POINTS})")

    t = time.perf_counter()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.normals = o3d.utility.Vector3dVector(normals)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        surface, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            cloud, depth=int(poisson_depth), linear_fit=True, n_threads=int(n_threads),
            samples_per_node=float(samples_per_node))
    timing["poisson"] = time.perf_counter() - t

    t = time.perf_counter()
    area_before = surface.get_surface_area()
    vertices = np.asarray(surface.vertices)
    density = np.asarray(density)
    far, _ = cKDTree(points).query(vertices, distance_upper_bound=gap)
    drop = ~np.isfinite(far)
    if q > 0:
        drop |= density < np.quantile(density, q)
    surface.remove_vertices_by_mask(drop)
    surface.remove_unreferenced_vertices()
    if len(surface.triangles) == 0:
        raise MergeError(f"nothing of the Poisson surface of {len(sites)} sites lies within {gap:g} mm of a "
                         "patch sample: the patches are too sparse for spacing_mm / max_gap_mm")
    surface.compute_vertex_normals()
    timing["trim"] = time.perf_counter() - t
    timing["total"] = time.perf_counter() - t0
    timing["cpu"] = time.process_time() - cpu0
    return MergedModel(
        vertices=np.asarray(surface.vertices).copy(),
        triangles=np.asarray(surface.triangles, np.int64).copy(),
        vertex_normals=np.asarray(surface.vertex_normals).copy(),
        samples=samples, overlap=agree, n_sites=len(sites),
        trimmed_fraction=float(1.0 - surface.get_surface_area() / max(area_before, 1e-300)), timing=timing,
        params={"spacing_mm": s, "max_gap_mm": gap, "max_sigma_mm": max_sigma_mm, "poisson_depth": int(poisson_depth),
                "density_quantile": q, "samples_per_node": float(samples_per_node), "n_fused": int(len(points))},
    )


def fuse_samples(samples: PatchSamples, cell_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Confidence-weighted fusion of the patch samples per cube and normal direction.

    Samples are grouped by the cube of side ``cell_mm`` they fall in and by the dominant
    axis and sign of their normal (six bins: the two sides of a thin object stay apart); each
    group becomes the ``1 / sigma_mm^2`` weighted mean of its points and of its normals
    (renormalised). Where patches overlap the more certain one dominates; elsewhere a patch's
    samples pass through almost unchanged.

    Parameters
    ----------
    samples : PatchSamples
    cell_mm : float
        Cube side, mm.

    Returns
    -------
    points : (m, 3) float
    normals : (m, 3) float
        Unit.
    """
    c = _check_positive(cell_mm, "cell_mm")
    if len(samples) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    cell = np.floor(samples.points / c).astype(np.int64)
    axis = np.argmax(np.abs(samples.normals), axis=1)
    sign = samples.normals[np.arange(len(axis)), axis] > 0
    key = np.column_stack([cell, 2 * axis + sign])
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.reshape(-1)
    w = 1.0 / np.maximum(samples.sigma_mm, SIGMA_FLOOR_MM) ** 2
    total = np.bincount(group, w)
    points = np.column_stack([np.bincount(group, w * samples.points[:, k]) for k in range(3)]) / total[:, None]
    normals = np.column_stack([np.bincount(group, w * samples.normals[:, k]) for k in range(3)])
    return points, normals / np.linalg.norm(normals, axis=1, keepdims=True)


SIGMA_FLOOR_MM = 1e-6
"""Smallest ``sigma_mm`` a weight is computed from (exact patches report 0)."""
