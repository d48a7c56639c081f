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
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from ..mesh import Mesh
from .merge import MergedModel
from .site import SitePatch

if TYPE_CHECKING:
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
        ``|(k1, k2) - (k1, k2)_true| / |(k1, k2)_true|``.
    curvature_truth : str or None
        ``"exact"`` (built-in mesh) or ``"libigl"`` (scan).
    overlap_rms_mm : float or None
        RMS disagreement of overlapping patches (:class:`~toolkit.explore.merge.Overlap`).
    robot_s : float or None
        Sum of the sites' predicted robot seconds (None when a site has none).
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

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field."""
        return asdict(self)


def vertex_errors(model: MergedModel, mesh: Mesh) -> np.ndarray:
    """Distance of each merged vertex to the mesh, mm, ``(v,)`` (exact point-to-triangle)."""
    raise NotImplementedError


def measure_model(
    model: MergedModel | None,
    sites: Sequence[SitePatch],
    mesh: Mesh,
    reach: "ReachableSurface",
    covered_within_mm: float = 1.0,
    *,
    spacing_mm: float = 1.0,
    curvature_points: int = 400,
    seed: int = 0,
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
    spacing_mm : float
        Patch sampling spacing when ``model`` is None (else the model's samples are used), mm.
    curvature_points : int
        Interior merged vertices (seeded choice) where curvature is compared.
    seed : int

    Returns
    -------
    ModelErrors
    """
    raise NotImplementedError
