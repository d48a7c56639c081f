"""Named numerical tolerances, in one place (never scattered literals)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    """Tolerances used across the toolkit.

    Attributes
    ----------
    zero_vector : float
        Norm below which a direction is treated as zero.
    roundoff : float
        Relative float64 position resolution: positions are known to about
        ``roundoff * max(|coordinates|, curve extent)`` even on exact data.
    umbilic_sigmas : float
        A point is reported umbilic when ``k1 - k2`` is within this many standard errors
        of zero (the standard error comes from the per-curve noise estimates).
    umbilic_rtol : float
        ... or within this fraction of ``max(|k1|, |k2|)``.
    min_tangent_angle_deg : float
        Sampling-plane tangents closer than this (as lines, in the tangent plane) make the
        three-curve system degenerate (the thesis's case (b)).
    max_condition : float
        Largest condition number accepted for the linear curvature system.
    max_plane_tilt_deg : float
        Largest angle between a sampling plane and the normal plane through its tangent;
        beyond it Meusnier's ``cos(theta)`` amplifies curve-curvature errors too much.
    plane_offset_rtol : float
        Points farther from their sampling plane than this fraction of the curve's extent
        (median) mean the curve does not lie in the stated plane (a plane normal off by
        about 10 deg or more). Smaller deviations (noise, control error, a round tip's
        recovered contacts) are projected out.
    reference_offset_rtol : float
        A curve whose local fit passes farther than this fraction of its fit window from the
        reference point does not pass through it.
    reference_offset_sigmas : float
        ... and farther than this many noise standard deviations.
    nearest_point_rtol : float
        Data whose nearest point is farther from the reference point than this fraction of
        their extent do not pass through it (a curve in the estimate, all curves of a patch).
    """

    zero_vector: float = 1e-12
    roundoff: float = 1e-13
    umbilic_sigmas: float = 3.0
    umbilic_rtol: float = 1e-7
    min_tangent_angle_deg: float = 5.0
    max_condition: float = 1e6
    max_plane_tilt_deg: float = 75.0
    plane_offset_rtol: float = 0.1
    reference_offset_rtol: float = 0.1
    reference_offset_sigmas: float = 8.0
    nearest_point_rtol: float = 0.25


TOL = Tolerances()
