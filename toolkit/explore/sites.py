"""Choosing sites: the sampling planes of one site, and where to touch next.

* :func:`site_planes`: three (or more) sampling planes through a site whose tangents are
  spread evenly in the tangent plane and whose planes contain the expected normal, checked
  with the estimator's own degeneracy check (:func:`toolkit.estimate.check_planes`) before
  anything is touched: never the thesis's case (b).
* :func:`next_uniform`: farthest-point sampling over the reachable surface.
* :func:`next_active`: the reachable sample where the current model is least certain (the
  score is documented there and in ``docs/explore.md``).

Both choosers are deterministic and never return a touched sample. Lengths mm, angles deg.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .reach import ReachableSurface
from .site import SitePatch


class NoSiteLeft(ValueError):
    """Every candidate sample is touched, failed or masked out."""


def site_planes(point: np.ndarray, approach: np.ndarray, normal_guess: np.ndarray, half_length_mm: float,
                n_curves: int = 3) -> tuple[list[float], list[float]]:
    """Azimuths and tilts (scene ``[sampling]`` convention) of well-conditioned planes.

    Parameters
    ----------
    point : (3,) float
        The site, mm.
    approach : (3,) float
        Unit approach (into the surface).
    normal_guess : (3,) float
        Expected outward normal there (the mesh's face normal).
    half_length_mm : float
        Half length of the curves, mm (only checked: > 0).
    n_curves : int
        Planes, 3 to 8.

    Returns
    -------
    azimuths_deg, tilts_deg : list of float
        ``n_curves`` each, for :func:`toolkit.sensing.planes_from_angles` about ``approach``.

    Raises
    ------
    toolkit.estimate.DegenerateSampling
        The planes would be degenerate (an approach almost tangent to the surface).
    """
    raise NotImplementedError


def next_uniform(reach: ReachableSurface, touched_points: np.ndarray, candidates_mask: np.ndarray | None = None) -> int:
    """The candidate farthest from every touched point (farthest-point sampling).

    Parameters
    ----------
    reach : ReachableSurface
    touched_points : (k, 3) float
        Points touched so far (failed sites included), mm; ``k = 0``: the first candidate.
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
    raise NotImplementedError


def next_active(reach: ReachableSurface, sites: Sequence[SitePatch], candidates_mask: np.ndarray | None = None,
                touched_points: np.ndarray | None = None) -> int:
    """The candidate where the current model is least certain (see the module docs).

    Parameters
    ----------
    reach : ReachableSurface
    sites : sequence of SitePatch
        The patches so far; none: as :func:`next_uniform`.
    candidates_mask : (m,) bool, optional
        Samples that may be chosen (default all).
    touched_points : (k, 3) float, optional
        Points touched so far that are not in ``sites`` (failed sites), mm.

    Returns
    -------
    int
        Index into ``reach.points``.

    Raises
    ------
    NoSiteLeft
        No candidate left.
    """
    raise NotImplementedError
