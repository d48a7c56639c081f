"""Measuring a merged model against the object's mesh (issue 18).

* coverage: the fraction of the reachable surface's area within ``covered_within_mm`` of a
  patch sample;
* distances, both directions, within the covered region: from each merged vertex to the mesh,
  and from each covered reachable sample of the mesh to the merged surface (exact
  point-to-triangle distances by Open3D's ``RaycastingScene``); their means (Chamfer), their
  maxima (Hausdorff);
* normal error: the merged vertex normals against the mesh's (the exact surface's on built-in
  meshes);
* curvature: libigl's principal curvatures of the merged mesh (:mod:`toolkit.truth` pins the
  conventions) against the exact ones on built-in meshes, against libigl's on the scan.

Lengths in mm, angles in degrees, curvatures in 1/mm.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..analytic import exact_curvature, project_to_surface
from ..mesh import Mesh
from ..truth import LibiglSettings, libigl_curvature
from .merge import MAX_SIGMA_MM, MergedModel, overlap, sample_patches
from .site import SitePatch, spent_robot_s

if TYPE_CHECKING:
    from .._open3d import o3d
    from .reach import ReachableSurface


@dataclass(frozen=True)
class ModelErrors:
    """The errors of a merged model (or of the patches alone) against the mesh.

    Attributes
    ----------
    n_sites : int
        Sites merged.
    coverage : float
        Fraction of the reachable surface's area within ``covered_within_mm`` of a patch sample.
    chamfer_mm : float or None
        Mean of ``model_to_mesh_mean_mm`` and ``mesh_to_model_mean_mm``.
    model_to_mesh_mean_mm, model_to_mesh_max_mm : float or None
        Mean and largest distance of the merged vertices to the mesh.
    mesh_to_model_mean_mm, mesh_to_model_max_mm : float or None
        Mean (area-weighted) and largest distance of the covered reachable samples of the mesh
        to the merged surface.
    hausdorff_mm : float or None
        Larger of the two maxima.
    normal_deg_mean, normal_deg_p90 : float or None
        Mean and 90th percentile of the angle between merged vertex normals and the mesh's
        normal at the nearest point, degrees.
    curvature_rel_median, curvature_rel_p90 : float or None
        Median and 90th percentile over interior merged vertices of
        ``|(k1, k2) - (k1, k2)_true| / max(|(k1, k2)_true|, 2 / extent)``: a surface flatter
        than a sphere as large as the object (``extent`` its bounding-box diagonal, mm) is
        compared on that sphere's scale, not on its own near-zero curvature.
    curvature_truth : str or None
        ``"exact"`` (built-in mesh) or ``"libigl"`` (scan).
    overlap_rms_mm : float or None
        RMS disagreement of overlapping patches (:class:`~toolkit.explore.merge.Overlap`).
    robot_s : float or None
        Predicted robot seconds of the sites and of the failed touches among them (None when
        a site has none).
    curvature_points, curvature_failed : int or None
        Interior merged vertices the curvature was compared at, and those skipped because
        libigl failed on their crop (None for the patches alone).
    """

    n_sites: int
    coverage: float
    chamfer_mm: float | None = None
    model_to_mesh_mean_mm: float | None = None
    mesh_to_model_mean_mm: float | None = None
    hausdorff_mm: float | None = None
    model_to_mesh_max_mm: float | None = None
    mesh_to_model_max_mm: float | None = None
    normal_deg_mean: float | None = None
    normal_deg_p90: float | None = None
    curvature_rel_median: float | None = None
    curvature_rel_p90: float | None = None
    curvature_truth: str | None = None
    overlap_rms_mm: float | None = None
    robot_s: float | None = None
    curvature_points: int | None = None
    curvature_failed: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field."""
        return asdict(self)


def _scene(vertices: np.ndarray, triangles: np.ndarray) -> "o3d.t.geometry.RaycastingScene":
    """An Open3D ``RaycastingScene`` of one triangle mesh (float32, as Open3D computes)."""
    from .._open3d import o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(triangles, np.uint32)))
    return scene


def _query(points: np.ndarray) -> "o3d.core.Tensor":
    from .._open3d import o3d

    return o3d.core.Tensor(np.ascontiguousarray(points, np.float32))


def vertex_errors(model: MergedModel, mesh: Mesh) -> np.ndarray:
    """Distance of each merged vertex to the mesh, mm, ``(v,)`` (exact point-to-triangle)."""
    return _scene(mesh.vertices, mesh.faces).compute_distance(_query(model.vertices)).numpy().astype(np.float64)


def measure_model(
    model: MergedModel | None,
    sites: Sequence[SitePatch],
    mesh: Mesh,
    reach: "ReachableSurface",
    covered_within_mm: float = 1.0,
    *,
    spacing_mm: float = 1.0,
    max_sigma_mm: float | None = MAX_SIGMA_MM,
    curvature_points: int = 100,
    seed: int = 0,
    failed: Sequence[Mapping[str, Any]] = (),
) -> ModelErrors:
    """The errors of a merged model against the mesh, within the covered region.

    Parameters
    ----------
    model : MergedModel or None
        None: the patches alone (a partial model); the mesh-dependent fields are None.
    sites : sequence of SitePatch
        The sites merged.
    mesh : Mesh
        The object's mesh (with its exact ``surface`` when built in).
    reach : ReachableSurface
        The reachable surface's samples (``points``, ``normals``, ``area_mm2``).
    covered_within_mm : float
        A reachable sample is covered when a patch sample lies within this distance, mm.
    spacing_mm, max_sigma_mm : float
        Patch sampling spacing and predicted-error cap when ``model`` is None (else the
        model's samples are used), mm (:func:`~toolkit.explore.merge.sample_patches`).
    curvature_points : int
        Interior merged vertices (seeded choice) where curvature is compared.
    seed : int
    failed : sequence of dict
        The rows of the touches that failed among the sites (their ``robot_s`` counts in the
        model's robot time, :func:`~.site.spent_robot_s`).

    Returns
    -------
    ModelErrors
    """
    within = float(covered_within_mm)
    if not (np.isfinite(within) and within > 0):
        raise ValueError(f"covered_within_mm must be a positive number of mm, got {covered_within_mm!r}")
    area = np.asarray(reach.area_mm2, float)
    if len(area) == 0 or not area.sum() > 0:
        raise ValueError("the reachable surface has no area: nothing to measure coverage against")
    samples = model.samples if model is not None else sample_patches(sites, spacing_mm, max_sigma_mm)
    covered = np.zeros(len(area), bool)
    if len(samples):
        dist, _ = cKDTree(samples.points).query(reach.points, distance_upper_bound=within)
        covered = np.isfinite(dist)
    agree = model.overlap if model is not None else overlap(sites, samples, max_sigma_mm)
    base = dict(
        n_sites=len(sites), coverage=float(area[covered].sum() / area.sum()),
        overlap_rms_mm=float(agree.rms_mm),
        robot_s=spent_robot_s(sites, failed),
    )
    if model is None:
        return ModelErrors(**base)

    mesh_scene = _scene(mesh.vertices, mesh.faces)
    closest = mesh_scene.compute_closest_points(_query(model.vertices))
    on_mesh = closest["points"].numpy().astype(np.float64)
    to_mesh = np.linalg.norm(model.vertices - on_mesh, axis=1)
    if mesh.surface is not None:  # the exact outward normal: a flipped model shows as 180 deg
        g = mesh.surface.gradient(on_mesh)
        truth_n = g / np.linalg.norm(g, axis=1, keepdims=True)
        cos = np.einsum("ij,ij->i", model.vertex_normals, truth_n)
    else:  # a scan's winding is not trusted: angles between lines (0 to 90 deg)
        cos = np.abs(np.einsum("ij,ij->i", model.vertex_normals, closest["primitive_normals"].numpy()))
    normal_deg = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))

    if covered.any():
        to_model = _scene(model.vertices, model.triangles).compute_distance(_query(reach.points[covered])).numpy()
        w = area[covered]
        m2m_mean, m2m_max = float(np.sum(w * to_model) / w.sum()), float(to_model.max())
    else:
        m2m_mean = m2m_max = None
    k_med, k_p90, k_truth, k_n, k_failed = _curvature_errors(model, mesh, curvature_points, seed)
    model_mean, model_max = float(to_mesh.mean()), float(to_mesh.max())
    return ModelErrors(
        **base,
        chamfer_mm=None if m2m_mean is None else (model_mean + m2m_mean) / 2.0,
        model_to_mesh_mean_mm=model_mean, mesh_to_model_mean_mm=m2m_mean,
        hausdorff_mm=model_max if m2m_max is None else max(model_max, m2m_max),
        model_to_mesh_max_mm=model_max, mesh_to_model_max_mm=m2m_max,
        normal_deg_mean=float(normal_deg.mean()), normal_deg_p90=float(np.percentile(normal_deg, 90)),
        curvature_rel_median=k_med, curvature_rel_p90=k_p90, curvature_truth=k_truth,
        curvature_points=k_n, curvature_failed=k_failed,
    )


CURVATURE_SETTINGS = LibiglSettings(radius=5)
"""libigl's settings on the merged mesh (its 5-ring quadric fit, as for the scans' truth)."""

CURVATURE_MARGIN_RINGS = 5
"""Curvature is compared only at merged vertices farther than this many mean edge lengths
from the model's open boundary (libigl's 5-ring neighbourhood is one-sided nearer)."""

CURVATURE_CROP_RINGS = 8
"""Radius of the crop libigl computes on around each such vertex, in mean edge lengths."""


def interior_vertices(model: MergedModel, margin_mm: float) -> np.ndarray:
    """Indices of the merged vertices farther than ``margin_mm`` from its open boundary."""
    f = np.asarray(model.triangles, np.int64)
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = np.unique(uniq[counts == 1])
    used = np.unique(f)
    if len(boundary) == 0:
        return used
    dist, _ = cKDTree(model.vertices[boundary]).query(model.vertices[used])
    return used[dist > margin_mm]


def _curvature_errors(model: MergedModel, mesh: Mesh, n_points: int, seed: int
                      ) -> tuple[float | None, float | None, str, int, int]:
    """Median and 90th percentile of the relative curvature error at interior merged vertices,
    the truth used (``"exact"`` or ``"libigl"``), the vertices compared and those where libigl
    failed (a degenerate crop: skipped and counted, the others stand)."""
    truth_name = "exact" if mesh.surface is not None else "libigl"
    tri = model.vertices[model.triangles]
    edge = float(np.mean(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)))
    inner = interior_vertices(model, CURVATURE_MARGIN_RINGS * edge)
    if len(inner) == 0 or n_points <= 0:
        return None, None, truth_name, 0, 0
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(inner, size=min(int(n_points), len(inner)), replace=False))
    merged = Mesh(model.vertices, model.triangles, name="merged model")
    settings = LibiglSettings(radius=CURVATURE_SETTINGS.radius, use_kring=CURVATURE_SETTINGS.use_kring,
                              crop_radius_mm=CURVATURE_CROP_RINGS * edge)
    est, true, kept = [], [], []
    for i in chosen:
        v, n = model.vertices[i], model.vertex_normals[i]
        try:
            t = libigl_curvature(merged, v, settings, outward=n)
            if mesh.surface is None:
                ref = libigl_curvature(mesh, v, CURVATURE_SETTINGS, outward=n)
                true.append((ref.k1, ref.k2))
        except (np.linalg.LinAlgError, ValueError):
            continue
        est.append((t.k1, t.k2))
        kept.append(i)
    failed = len(chosen) - len(kept)
    if not kept:
        return None, None, truth_name, 0, failed
    if mesh.surface is not None:
        e = exact_curvature(mesh.surface, project_to_surface(mesh.surface, model.vertices[kept]))
        true = np.column_stack([e.k1, e.k2])
    est_a, true_a = np.asarray(est), np.asarray(true)
    floor = 2.0 / max(mesh.extent, 1e-9)  # a sphere as large as the object: flatter is "flat"
    rel = np.linalg.norm(est_a - true_a, axis=1) / np.maximum(np.linalg.norm(true_a, axis=1), floor)
    return float(np.median(rel)), float(np.percentile(rel, 90)), truth_name, len(kept), failed


