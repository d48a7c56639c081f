"""Choosing sites: the sampling planes of one site, and where to touch next.

* :func:`site_planes`: three (or more) sampling planes through a site whose tangents are
  spread evenly over 180 deg in the expected tangent plane and which contain the expected
  normal (normal sections, whatever the approach), checked with the estimator's own
  degeneracy check (:func:`toolkit.estimate.check_planes`) before anything is touched: never
  the thesis's case (b).
* :func:`next_uniform`: farthest-point sampling over the reachable surface.
* :func:`next_active`: the candidate where the current model is least certain, by what one
  more patch would take off the predicted error of :func:`predicted_error` (gaps, the
  patches' own uncertainty, their disagreement), summed over the surface one touch would
  cover; holes (gaps the merged model leaves open) first.

Both choosers are deterministic (ties go to the lowest index; the reachable samples' order
is the seeded draw's) and never return a sample within :data:`TOUCHED_MM` of a point
already touched. Lengths mm, angles deg, curvatures 1/mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..estimate import DegenerateSampling, check_planes
from ..geometry import as_points, as_unit3, as_vector3, cross3, orthonormal_basis, to_local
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
    """``points`` as ``(k, 3)`` (any flat layout of triples; None: none), finite."""
    return as_points(np.zeros((0, 3)) if points is None else np.asarray(points, float).reshape(-1, 3), name, 0)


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
        Predicted height error of the patches combined there, mm.
    disagreement_mm : (m,) float
        Weighted standard deviation of the heights of the patches whose domains hold the
        sample, along its normal, mm (0 under fewer than two).
    gap_mm : (m,) float
        Distance beyond the domain of the nearest patch, mm (0 inside one).
    n_patches : (m,) int
        Patch domains holding the sample.
    hole : (m,) bool
        Gaps wider than ``hole_mm``: no model there at all.
    score : (m,) float
        What one more patch there would take off ``error_mm``, mm.
    gain : (m,) float
        Area-weighted sum of ``score`` over the samples within ``radius_mm`` of each sample and
        facing its way (normals within 60 deg), mm^3: what touching there would settle.
    hole_gain : (m,) float
        Hole area among those samples, mm^2 (0 where none is).
    """

    error_mm: np.ndarray
    disagreement_mm: np.ndarray
    gap_mm: np.ndarray
    n_patches: np.ndarray
    hole: np.ndarray
    score: np.ndarray
    gain: np.ndarray
    hole_gain: np.ndarray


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


def _site_error(site: SitePatch, r: np.ndarray, gap: np.ndarray, kappa_prior: float) -> np.ndarray:
    """Predicted height error ``(n,)`` mm of ``site``'s patch at tangent-plane distance ``r``
    from ``p`` and ``gap`` beyond its domain (see :func:`predicted_error`)."""
    k_std = max(site.k1_std, site.k2_std)
    kappa = max(abs(site.k1), abs(site.k2), kappa_prior) + 2.0 * k_std
    inside = np.sqrt(site.residual_rms_mm ** 2 + (site.normal_std * r) ** 2 + (0.5 * k_std * r ** 2) ** 2)
    return inside + 0.5 * kappa * gap ** 2


def predicted_error(reach: ReachableSurface, sites: Sequence[SitePatch], radius_mm: float,
                    hole_mm: float | None = None, failed_points: np.ndarray | None = None) -> PredictedError:
    """What the patches so far leave uncertain at each reachable sample.

    A site speaks for a sample when their normals are within 60 deg (:data:`FACING_COS`) and
    the sample lies within :data:`REACH_RADII` patch radii of its ``p``. In the site's
    Darboux frame the sample is at tangent-plane distance ``r`` from ``p`` and ``g`` beyond the
    patch domain (0 inside). The site's predicted height error there is::

        e_s = sqrt(res^2 + (sigma_n r)^2 + (sigma_k r^2 / 2)^2) + (kappa + 2 sigma_k) g^2 / 2

    with ``res`` the patch's residual RMS, ``sigma_n`` its normal's standard error (rad),
    ``sigma_k = max(k1_std, k2_std)`` and ``kappa = max(|k1|, |k2|, kappa_med)``,
    ``kappa_med`` the median of ``max(|k1|, |k2|)`` over all sites (an untouched surface
    curves at least as the object typically does): inside the domain the propagated
    uncertainty of the estimate; beyond it, how far a surface curving so can leave the
    patch's continuation over the gap. The patches combine as independent estimates weighted
    ``w_s = 1 / e_s^2``:

    * In a gap (no domain holds the sample) the error is ``E = 1 / sqrt(sum w_s)`` (a sample
      no site speaks for takes the nearest site's ``e_s`` with ``g`` its distance from that
      site's ``p`` less the site's radius), and a patch there would take all of it off:
      ``score = E``; or ``E / (1 + t)`` where ``t`` sites lie within half a patch radius, or
      failed sites within one, and left the gap anyway (a ridge, a patch too small, curves
      that jump: touching there again does not close it).
    * Where ``n >= 1`` domains hold it, their heights along its normal disagree by ``D``
      (weighted standard deviation, 0 for one patch); one patch's error is taken as
      ``sigma = sqrt(n E_n^2 + D^2)`` (``E_n = 1 / sqrt(sum w_s)`` over those ``n``: the
      prediction, or the disagreement where that shows the prediction too small), the
      combined error as ``sigma / sqrt(n)``, and one more patch would take off
      ``score = sigma (1 / sqrt(n) - 1 / sqrt(n + 1))``: where patches are few or disagree,
      with diminishing returns where many already overlap.

    The ``gain`` of a candidate sums ``score x area`` over the samples within ``radius_mm``
    of it whose normals are within 60 deg of its own (its sheet: a touch does not reach round
    an edge): what touching there would settle. A gap wider than ``hole_mm`` with ``t = 0`` is a
    hole the merged model leaves open (no model there at all); ``hole_gain`` is the hole
    area within ``radius_mm``, and :func:`next_active` fills holes first (the most hole area
    a touch covers, ties by ``gain``), then refines by ``gain``.

    The samples' positions say only where the surface is to be touched: nothing here compares
    a patch with the mesh (the disagreement is the spread of the patches' heights, whatever
    the sample's own height).

    Parameters
    ----------
    reach : ReachableSurface
    sites : sequence of SitePatch
        At least one.
    radius_mm : float
        Radius of the surface one touch covers (the curves' half length), mm.
    hole_mm : float, optional
        Gaps wider than this are holes (default ``radius_mm / 4``), mm.
    failed_points : (k, 3) float, optional
        Sites tried that failed, mm (they count in ``t``).

    Returns
    -------
    PredictedError
    """
    if not sites:
        raise ValueError("predicted_error needs at least one site")
    x, nrm = reach.points, reach.normals
    m = len(x)
    kappa_prior = float(np.median([max(abs(s.k1), abs(s.k2)) for s in sites]))
    weight = np.zeros(m)  # sum of 1 / e_s^2
    gap_best = np.full(m, np.inf)
    w_in, wz, wz2 = np.zeros(m), np.zeros(m), np.zeros(m)  # over the domains holding each sample
    n_in = np.zeros(m, int)
    for s in sites:
        dist = np.linalg.norm(x - s.point, axis=1)
        sel = np.flatnonzero((nrm @ s.normal >= FACING_COS) & (dist <= REACH_RADII * max(s.radius_mm, radius_mm)))
        if not len(sel):
            continue
        local = to_local(s.frame, x[sel])
        r = np.hypot(local[:, 0], local[:, 1])
        g = _outside_distance(local[:, :2], s.domain)
        w = 1.0 / np.maximum(_site_error(s, r, g, kappa_prior), 1e-12) ** 2
        weight[sel] += w
        gap_best[sel] = np.minimum(gap_best[sel], g)
        inside = g == 0
        held = sel[inside]
        if len(held):
            pts, _ = s.surface_points(local[inside, :2])
            z = np.einsum("ij,ij->i", pts - x[held], nrm[held])
            w_in[held] += w[inside]
            wz[held] += w[inside] * z
            wz2[held] += w[inside] * z * z
            n_in[held] += 1
    error = np.full(m, np.inf)
    spoken = weight > 0
    error[spoken] = 1.0 / np.sqrt(weight[spoken])
    lone = np.flatnonzero(~spoken)
    if len(lone):
        d, j = cKDTree(np.array([s.point for s in sites])).query(x[lone])
        for k in np.unique(j):
            at = j == k
            g = np.maximum(d[at] - sites[k].radius_mm, 0.0)
            error[lone[at]] = _site_error(sites[k], d[at], g, kappa_prior)
            gap_best[lone[at]] = g
    # gaps: a patch there takes it all off, unless patches were made there already and left the
    # gap (a ridge, a patch too small): then each of them has shown it will not
    tried = cKDTree(np.array([s.point for s in sites])).query_ball_point(x, 0.5 * radius_mm, return_length=True)
    failed = _points(failed_points, "failed_points")
    if len(failed):  # a failed site's neighbours within its curves' reach would likely fail as well
        tried = tried + cKDTree(failed).query_ball_point(x, radius_mm, return_length=True)
    score = error / (1.0 + tried)
    disagreement = np.zeros(m)
    held = n_in >= 1
    n = n_in[held].astype(float)
    mean = wz[held] / w_in[held]
    disagreement[held] = np.sqrt(np.maximum(wz2[held] / w_in[held] - mean ** 2, 0.0))
    sigma = np.sqrt(n / w_in[held] + disagreement[held] ** 2)  # one patch's error there
    error[held] = sigma / np.sqrt(n)
    score[held] = sigma * (1.0 / np.sqrt(n) - 1.0 / np.sqrt(n + 1.0))
    hole = (gap_best > (0.25 * radius_mm if hole_mm is None else float(hole_mm))) & (tried == 0)
    tree = cKDTree(x)
    pairs = tree.sparse_distance_matrix(tree, radius_mm, output_type="coo_matrix")  # each sample with itself too
    row, col = pairs.row, pairs.col
    # what a touch at ``row`` can settle: the samples near it on its own sheet (facing its way)
    same = np.einsum("ij,ij->i", nrm[row], nrm[col]) >= FACING_COS
    row, col = row[same], col[same]
    gain = np.bincount(row, weights=(score * reach.area_mm2)[col], minlength=m)
    hole_gain = np.bincount(row, weights=(reach.area_mm2 * hole)[col], minlength=m)
    return PredictedError(error, disagreement, gap_best, n_in, hole, score, gain, hole_gain)


def next_active(reach: ReachableSurface, sites: Sequence[SitePatch], candidates_mask: np.ndarray | None = None,
                touched_points: np.ndarray | None = None, radius_mm: float | None = None,
                hole_mm: float | None = None) -> int:
    """The candidate where the current model is least certain: the largest ``gain`` of
    :func:`predicted_error` (holes first, then the predicted patch error, gaps and the
    disagreement between neighbouring patches, summed over the surface a touch there covers).

    Parameters
    ----------
    reach : ReachableSurface
    sites : sequence of SitePatch
        The patches so far; none: as :func:`next_uniform`.
    candidates_mask : (m,) bool, optional
        Samples that may be chosen (default all).
    touched_points : (k, 3) float, optional
        Points touched so far that are not in ``sites`` (failed sites), mm: never chosen
        again, nor (while others are left) a candidate within half a patch radius of one,
        and gaps near them are no longer holes (``failed_points`` of :func:`predicted_error`).
    radius_mm : float, optional
        Radius a touch covers (default the median patch radius of ``sites``).
    hole_mm : float, optional
        Gaps wider than this are holes, filled first (default ``radius_mm / 4``;
        ``merge.covered_within_mm`` is the natural value).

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
    radius = float(radius_mm) if radius_mm is not None else float(np.median([s.radius_mm for s in sites]))
    pe = predicted_error(reach, sites, radius, hole_mm, others)
    if len(others):  # a failed site's near neighbours would likely fail too: others first
        away = cKDTree(others).query(reach.points)[0] > 0.5 * radius
        if (mask & away).any():
            mask &= away
    idx = np.flatnonzero(mask)
    holes, gain = pe.hole_gain[idx], pe.gain[idx]
    if holes.max() > 0:  # the most hole area, ties by gain
        best = np.flatnonzero(holes >= holes.max() * (1 - 1e-12))
        return int(idx[best[int(np.argmax(gain[best]))]])
    return int(idx[int(np.argmax(gain))])
