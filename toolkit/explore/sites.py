"""Choosing sites: the sampling planes of one site, and where to touch next.

* :func:`site_planes`: three (or more) sampling planes through a site whose tangents are
  spread evenly over 180 deg in the expected tangent plane and which contain the expected
  normal (normal sections, whatever the approach), checked with the estimator's own
  degeneracy check (:func:`toolkit.estimate.check_planes`) before anything is touched: never
  the thesis's case (b).
* :func:`next_uniform`: farthest-point sampling over the reachable surface.
* :func:`next_active`: the candidate where the current model is least certain, by the
  predicted error of :func:`predicted_error` summed over the surface one touch would cover.

Both choosers are deterministic (ties go to the lowest index; the reachable samples' order
is the seeded draw's) and never return a sample within :data:`TOUCHED_MM` of a point
already touched. Lengths mm, angles deg, curvatures 1/mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from ..estimate import DegenerateSampling, check_planes
from ..geometry import as_unit3, as_vector3, cross3, orthonormal_basis, to_local
from ..sensing import planes_from_angles
from .reach import ReachableSurface
from .site import SitePatch

TOUCHED_MM = 1e-6
"""A sample this close to a touched point is that point: never chosen again."""

FACING_COS = 0.5
"""A site speaks for a sample only where their normals are within 60 deg (the same sheet)."""

REACH_RADII = 4.0
"""... and the sample lies within this many patch radii of the site."""


class NoSiteLeft(ValueError):
    """Every candidate sample is touched, failed or masked out."""


def site_planes(point: np.ndarray, approach: np.ndarray, normal_guess: np.ndarray, half_length_mm: float,
                n_curves: int = 3) -> tuple[list[float], list[float]]:
    """Azimuths and tilts (scene ``[sampling]`` convention) of well-conditioned planes.

    Plane ``k``'s tangent at ``point`` is the line at ``180 k / n_curves`` deg in the expected
    tangent plane (from the first vector of :func:`~toolkit.geometry.orthonormal_basis` of
    ``normal_guess``); its azimuth about ``approach`` is the track direction across the
    approach that projects onto that line, and its tilt turns the plane about the track until
    it contains ``normal_guess``. Along the normal the tilts are all zero; an oblique approach
    tilts the planes by up to its angle from the normal.

    Parameters
    ----------
    point : (3,) float
        The site, mm (checked finite; the planes pass through it).
    approach : (3,) float
        Unit approach (into the surface).
    normal_guess : (3,) float
        Expected outward normal there (the mesh's face normal).
    half_length_mm : float
        Half length of the curves, mm (checked > 0).
    n_curves : int
        Planes, 3 to 8.

    Returns
    -------
    azimuths_deg, tilts_deg : list of float
        ``n_curves`` each, for :func:`toolkit.sensing.planes_from_angles` about ``approach``.

    Raises
    ------
    toolkit.estimate.DegenerateSampling
        The planes would be degenerate (an approach almost tangent to the surface, or from
        its inside).
    ValueError
        Bad input.
    """
    as_vector3(point, "point")
    a = as_unit3(approach, "approach")
    n = as_unit3(normal_guess, "normal_guess")
    if not (np.isfinite(half_length_mm) and half_length_mm > 0):
        raise ValueError(f"half_length_mm must be > 0, got {half_length_mm!r}")
    if not (isinstance(n_curves, (int, np.integer)) and 3 <= n_curves <= 8):
        raise ValueError(f"n_curves must be an integer from 3 to 8, got {n_curves!r}")
    an = float(a @ n)
    if an > -np.cos(np.radians(89.0)):
        raise DegenerateSampling(f"the approach {a.round(4).tolist()} is {np.degrees(np.arccos(np.clip(-an, -1, 1))):.1f} "
                                 f"deg from the inward normal {(-n).round(4).tolist()}: no sampling plane through it "
                                 "crosses the surface well")
    d0 = orthonormal_basis(n)[0]
    d1 = cross3(n, d0)
    e1, e2 = orthonormal_basis(a)  # the azimuths' zero (toolkit.geometry.sampling_planes)
    azimuths, tilts = [], []
    for k in range(int(n_curves)):
        theta = np.pi * k / n_curves
        u = np.cos(theta) * d0 + np.sin(theta) * d1  # the tangent wanted
        t = u - (u @ a) / an * n  # across the approach, projecting onto u along the normal
        t /= np.linalg.norm(t)
        azimuths.append(float(np.degrees(np.arctan2(t @ e2, t @ e1))))
        # the plane's normal after a tilt psi about t is cos(psi) (a x t) + sin(psi) a: make it
        # perpendicular to n
        tilts.append(float(np.degrees(np.arctan(-(cross3(a, t) @ n) / an))))
    planes = planes_from_angles(a, azimuths, tilts, prefix="data")
    check_planes([p.name for p in planes], np.array([p.normal for p in planes]), np.array([p.approach for p in planes]), n)
    return azimuths, tilts


def _mask(reach: ReachableSurface, candidates_mask: np.ndarray | None, touched: np.ndarray) -> np.ndarray:
    """Candidates allowed by the mask and not within :data:`TOUCHED_MM` of a touched point."""
    m = len(reach)
    mask = np.ones(m, bool) if candidates_mask is None else np.asarray(candidates_mask, bool).copy()
    if mask.shape != (m,):
        raise ValueError(f"candidates_mask must have shape ({m},), got {mask.shape}")
    if len(touched):
        d, _ = cKDTree(touched).query(reach.points)
        mask &= d > TOUCHED_MM
    if not mask.any():
        raise NoSiteLeft(f"no candidate site left of {m} reachable samples ({len(touched)} touched, "
                         f"{m - int(np.count_nonzero(candidates_mask)) if candidates_mask is not None else 0} masked out)")
    return mask


def _points(points: np.ndarray | None, name: str) -> np.ndarray:
    if points is None:
        return np.zeros((0, 3))
    pts = np.asarray(points, float).reshape(-1, 3)
    if not np.isfinite(pts).all():
        raise ValueError(f"{name} has NaN or inf")
    return pts


def next_uniform(reach: ReachableSurface, touched_points: np.ndarray, candidates_mask: np.ndarray | None = None) -> int:
    """The candidate farthest from every touched point (farthest-point sampling).

    Parameters
    ----------
    reach : ReachableSurface
    touched_points : (k, 3) float
        Points touched so far (failed sites included), mm; ``k = 0``: the first candidate
        (the seeded draw's first reachable sample).
    candidates_mask : (m,) bool, optional
        Samples that may be chosen (default all).

    Returns
    -------
    int
        Index into ``reach.points``.

    Raises
    ------
    NoSiteLeft
        No candidate left.
    """
    touched = _points(touched_points, "touched_points")
    mask = _mask(reach, candidates_mask, touched)
    idx = np.flatnonzero(mask)
    if not len(touched):
        return int(idx[0])
    d, _ = cKDTree(touched).query(reach.points[idx])
    return int(idx[int(np.argmax(d))])


@dataclass(frozen=True)
class PredictedError:
    """The active strategy's view of the model at every reachable sample (:func:`predicted_error`).

    Attributes
    ----------
    error_mm : (m,) float
        Predicted height error of the best patch there, mm.
    disagreement_mm : (m,) float
        Spread of the patches' heights there along the sample's normal, over the patches
        whose domains hold it, mm (0 under fewer than two).
    gap_mm : (m,) float
        Distance beyond the domain of the nearest patch, mm (0 inside one).
    score : (m,) float
        ``error_mm + disagreement_mm``.
    gain : (m,) float
        Area-weighted sum of ``score`` over the samples within one curve half length of
        each sample, mm^3: what touching there would settle.
    """

    error_mm: np.ndarray
    disagreement_mm: np.ndarray
    gap_mm: np.ndarray
    score: np.ndarray
    gain: np.ndarray


def _outside_distance(xy: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance of points ``xy (n, 2)`` outside the counter-clockwise convex ``polygon (k, 2)``
    (0 inside), mm."""
    a = polygon
    edge = np.roll(a, -1, axis=0) - a
    rel = xy[:, None, :] - a[None, :, :]
    cross = edge[:, 0] * rel[..., 1] - edge[:, 1] * rel[..., 0]
    inside = np.all(cross >= 0, axis=1)
    length2 = np.maximum(np.einsum("ij,ij->i", edge, edge), 1e-300)
    s = np.clip(np.einsum("nkj,kj->nk", rel, edge) / length2, 0.0, 1.0)
    d = np.linalg.norm(rel - s[..., None] * edge[None], axis=2).min(axis=1)
    return np.where(inside, 0.0, d)


def _site_error(site: SitePatch, r: np.ndarray, gap: np.ndarray) -> np.ndarray:
    """Predicted height error ``(n,)`` mm of ``site``'s patch at tangent-plane distance ``r``
    from ``p`` and ``gap`` beyond its domain (see :func:`predicted_error`)."""
    k_std = max(site.k1_std, site.k2_std)
    kappa = max(abs(site.k1), abs(site.k2)) + 2.0 * k_std
    inside = np.sqrt(site.residual_rms_mm ** 2 + (site.normal_std * r) ** 2 + (0.5 * k_std * r ** 2) ** 2)
    return inside + 0.5 * kappa * gap ** 2


def predicted_error(reach: ReachableSurface, sites: Sequence[SitePatch], radius_mm: float) -> PredictedError:
    """What the patches so far leave uncertain at each reachable sample.

    A site speaks for a sample when their normals are within 60 deg (:data:`FACING_COS`) and
    the sample lies within :data:`REACH_RADII` patch radii of its ``p``. In the site's
    Darboux frame the sample is at tangent-plane distance ``r`` from ``p`` and ``g`` beyond the
    patch domain (0 inside). The site's predicted height error there is::

        e_s = sqrt(res^2 + (sigma_n r)^2 + (sigma_k r^2 / 2)^2) + (|k|max + 2 sigma_k) g^2 / 2

    with ``res`` the patch's residual RMS, ``sigma_n`` its normal's standard error (rad),
    ``sigma_k = max(k1_std, k2_std)`` and ``|k|max = max(|k1|, |k2|)``: inside the domain the
    propagated uncertainty of the estimate; beyond it, how far a surface curving as the patch
    does (by two standard errors more) can leave its tangent continuation over the gap. The
    sample's error is that of its best site, ``min_s e_s``; a sample no site speaks for takes
    the nearest site's formula with ``g`` its distance from that site's ``p`` less the site's
    radius. Where two or more domains hold the sample, the spread of their patches' heights
    along its normal is the disagreement. ``score = error + disagreement``; the ``gain`` of a
    candidate sums ``score x area`` over the samples within ``radius_mm`` of it.

    Parameters
    ----------
    reach : ReachableSurface
    sites : sequence of SitePatch
        At least one.
    radius_mm : float
        Radius of the surface one touch covers (the curves' half length), mm.

    Returns
    -------
    PredictedError
    """
    if not sites:
        raise ValueError("predicted_error needs at least one site")
    x, nrm = reach.points, reach.normals
    m = len(x)
    error = np.full(m, np.inf)
    gap_best = np.full(m, np.inf)
    z_lo, z_hi = np.full(m, np.inf), np.full(m, -np.inf)
    n_in = np.zeros(m, int)
    site_pts = np.array([s.point for s in sites])
    for s in sites:
        rho = s.radius_mm
        dist = np.linalg.norm(x - s.point, axis=1)
        sel = np.flatnonzero((nrm @ s.normal >= FACING_COS) & (dist <= REACH_RADII * max(rho, radius_mm)))
        if not len(sel):
            continue
        local = to_local(s.frame, x[sel])
        r = np.hypot(local[:, 0], local[:, 1])
        g = _outside_distance(local[:, :2], s.domain)
        e = _site_error(s, r, g)
        error[sel] = np.minimum(error[sel], e)
        gap_best[sel] = np.minimum(gap_best[sel], g)
        held = sel[g == 0]
        if len(held):
            pts, _ = s.surface_points(local[g == 0, :2])
            z = np.einsum("ij,ij->i", pts - x[held], nrm[held])
            z_lo[held] = np.minimum(z_lo[held], z)
            z_hi[held] = np.maximum(z_hi[held], z)
            n_in[held] += 1
    lone = np.flatnonzero(~np.isfinite(error))
    if len(lone):
        d, j = cKDTree(site_pts).query(x[lone])
        for k in np.unique(j):
            at = j == k
            g = np.maximum(d[at] - sites[k].radius_mm, 0.0)
            error[lone[at]] = _site_error(sites[k], d[at], g)
            gap_best[lone[at]] = g
    disagreement = np.where(n_in >= 2, z_hi - z_lo, 0.0)
    score = error + disagreement
    tree = cKDTree(x)
    pairs = tree.sparse_distance_matrix(tree, radius_mm, output_type="coo_matrix")  # each sample with itself too
    near = csr_matrix((np.ones(len(pairs.row)), (pairs.row, pairs.col)), shape=(m, m))
    gain = near @ (score * reach.area_mm2)
    return PredictedError(error, disagreement, gap_best, score, gain)


def next_active(reach: ReachableSurface, sites: Sequence[SitePatch], candidates_mask: np.ndarray | None = None,
                touched_points: np.ndarray | None = None, radius_mm: float | None = None) -> int:
    """The candidate where the current model is least certain: the largest ``gain`` of
    :func:`predicted_error` (predicted patch error, gap and disagreement between neighbouring
    patches, summed over the surface a touch there covers).

    Parameters
    ----------
    reach : ReachableSurface
    sites : sequence of SitePatch
        The patches so far; none: as :func:`next_uniform`.
    candidates_mask : (m,) bool, optional
        Samples that may be chosen (default all).
    touched_points : (k, 3) float, optional
        Points touched so far that are not in ``sites`` (failed sites), mm.
    radius_mm : float, optional
        Radius a touch covers (default the largest patch radius of ``sites``).

    Returns
    -------
    int
        Index into ``reach.points``.

    Raises
    ------
    NoSiteLeft
        No candidate left.
    """
    others = _points(touched_points, "touched_points")
    if not sites:
        return next_uniform(reach, others, candidates_mask)
    touched = np.vstack([others, np.array([s.point for s in sites])])
    mask = _mask(reach, candidates_mask, touched)
    radius = float(radius_mm) if radius_mm is not None else max(s.radius_mm for s in sites)
    gain = predicted_error(reach, sites, radius).gain
    idx = np.flatnonzero(mask)
    return int(idx[int(np.argmax(gain[idx]))])
