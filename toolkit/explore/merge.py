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

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .site import SitePatch

if TYPE_CHECKING:  # Open3D is imported only where a mesh is built
    from .._open3d import o3d


class MergeError(ValueError):
    """The patches cannot be merged into a surface (too few sites, nothing sampled); the
    message says what is missing. The caller then reports the patches alone."""


MIN_SITES = 3
"""Fewest sites :func:`merge_patches` merges (fewer raise :class:`MergeError`)."""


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
        Fraction of the Poisson surface's triangles removed by the density and gap trimming
        (the part of the closed Poisson surface over untouched space).
    timing : dict of str to float
        Seconds spent in each step (``sample``, ``overlap``, ``fuse``, ``poisson``, ``trim``,
        ``total``).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    vertex_normals: np.ndarray
    samples: PatchSamples
    overlap: Overlap
    n_sites: int
    trimmed_fraction: float
    timing: dict[str, float] = field(default_factory=dict)

    def to_open3d(self) -> "o3d.geometry.TriangleMesh":
        """The mesh as an Open3D ``TriangleMesh`` with its vertex normals (a new object)."""
        raise NotImplementedError


def sample_sigma_mm(site: SitePatch, xy: np.ndarray) -> np.ndarray:
    """Predicted height error of a site's patch at tangent-plane points, mm.

    ``sqrt(residual_rms^2 + (r normal_std)^2 + (r^2 k_std / 2)^2)`` with ``r = |xy|`` the
    distance from the reference point and ``k_std = sqrt((k1_std^2 + k2_std^2) / 2)``: the
    fit's own scatter, the tilt of a wrong normal, and the bend of a wrong curvature.

    Parameters
    ----------
    site : SitePatch
    xy : (n, 2) float
        Darboux-frame ``(x, y)``, mm.

    Returns
    -------
    (n,) float
    """
    raise NotImplementedError


def sample_patches(sites: Sequence[SitePatch], spacing_mm: float = 1.0) -> PatchSamples:
    """Sample each patch on a square grid of ``spacing_mm`` over its domain.

    Parameters
    ----------
    sites : sequence of SitePatch
    spacing_mm : float
        Grid spacing in each patch's tangent plane, mm (> 0).

    Returns
    -------
    PatchSamples
        Points and normals from :meth:`SitePatch.surface_points` at the grid points inside the
        domain polygon (the reference point always among them), ``sigma_mm`` from
        :func:`sample_sigma_mm`, ``site`` the index into ``sites``.

    Raises
    ------
    ValueError
        ``spacing_mm`` is not a positive number.
    """
    raise NotImplementedError


def overlap(sites: Sequence[SitePatch], samples: PatchSamples) -> Overlap:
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

    Returns
    -------
    Overlap
    """
    raise NotImplementedError


def merge_patches(
    sites: Sequence[SitePatch],
    *,
    spacing_mm: float = 1.0,
    poisson_depth: int = 8,
    density_quantile: float = 0.02,
    max_gap_mm: float | None = None,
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
        ``1.5 * spacing_mm``.
    n_threads : int
        Threads of the Poisson solver (1: the one-core figure; -1: all cores).

    Returns
    -------
    MergedModel

    Raises
    ------
    MergeError
        Fewer than :data:`MIN_SITES` sites, or no surface left after trimming.
    ValueError
        A parameter out of range (named).
    """
    raise NotImplementedError
