"""Data curves and their local fits: tangent and curvature at the reference point.

A :class:`DataCurve` is what a touch sensor returns for one sampling plane (Section 2.2).
:func:`fit_curve` fits a polynomial to it near the reference point ``p`` (Section 3.1.2)
and chooses the polynomial degree and window from the data (see :func:`fit_curve`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from .geometry import as_points, as_unit3, cross3
from .tolerances import TOL


@dataclass(frozen=True, eq=False)
class DataCurve:
    """Ordered contact points of one planar contour through the reference point.

    Parameters
    ----------
    points : (n, 3) float
        Contact points in mm, ordered along the curve, in the sampling plane through the
        reference point (up to noise).
    plane_normal : (3,) float
        Normal of the sampling plane (normalised on construction).
    approach : (3,) float
        Direction in which the probe pressed into the surface (outside -> inside);
        normalised on construction. Only its in-plane part matters.
    name : str, optional
        Label used in error messages and reports (default ``"curve"``).
    """

    points: np.ndarray
    plane_normal: np.ndarray
    approach: np.ndarray
    name: str = field(default="curve")

    def __post_init__(self) -> None:
        label = self.name or "curve"
        object.__setattr__(self, "name", label)
        object.__setattr__(self, "points", as_points(self.points, f"{label}: points"))
        normal = as_unit3(self.plane_normal, f"{label}: plane_normal")
        approach = as_unit3(self.approach, f"{label}: approach")
        if abs(normal @ approach) > 1.0 - 1e-9:
            raise ValueError(f"{label}: approach is perpendicular to the sampling plane")
        object.__setattr__(self, "plane_normal", normal)
        object.__setattr__(self, "approach", approach)
        self.points.flags.writeable = False

    def __len__(self) -> int:
        return len(self.points)

    def with_name(self, name: str) -> "DataCurve":
        """The same curve under another label."""
        return DataCurve(self.points, self.plane_normal, self.approach, name=name)

    def with_points(self, points: np.ndarray) -> "DataCurve":
        """The same plane, approach and label with other points ``(n, 3)`` mm (e.g. noisy)."""
        return DataCurve(points, self.plane_normal, self.approach, name=self.name)


JUMP_FACTOR = 4.0
"""A step between neighbouring contacts longer than this many sample spacings (or median
steps, :func:`jumps`) means the curve left the local sheet (jumped to another part of the
surface); a slope of ~75 deg is allowed."""


def jumps(points: np.ndarray, spacing_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Where a curve jumps: the steps between neighbouring contacts longer than
    :data:`JUMP_FACTOR` times its median step or ``spacing_mm``, whichever is longer (relative
    to the curve's own steps: an oblique approach stretches every step of a curve alike, a
    jump is one step apart).

    Parameters
    ----------
    points : (n, 3) float
        Contacts in order along the curve, mm.
    spacing_mm : float
        The sample spacing, mm (0: the median step alone).

    Returns
    -------
    index : (k,) int
        Each jump's step, from ``points[i]`` to ``points[i + 1]``, increasing.
    length : (k,) float
        Its length, mm.
    """
    steps = np.linalg.norm(np.diff(np.asarray(points, float), axis=0), axis=1)
    if not len(steps):
        return np.zeros(0, int), np.zeros(0)
    at = np.flatnonzero(steps > JUMP_FACTOR * max(float(spacing_mm), float(np.median(steps))))
    return at, steps[at]


def check_degree(degree: object, low: int, high: int) -> int | None:
    """A forced fit degree: None (automatic) or an integer from ``low`` to ``high``, as a
    Python int; ``ValueError`` otherwise (a float such as 4.0 too, a bool, a string)."""
    if degree is None:
        return None
    if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)) or not low <= degree <= high:
        shown = repr(degree) if isinstance(degree, str) else degree
        raise ValueError(f"degree must be an integer between {low} and {high}, got {shown}")
    return int(degree)


def as_curves(curves: Iterable[DataCurve], min_count: int) -> list[DataCurve]:
    """``curves`` as a list of at least ``min_count`` data curves; ``ValueError`` naming the
    first item that is not a :class:`DataCurve`, or giving the count."""
    curves = list(curves)
    for i, c in enumerate(curves):
        if not isinstance(c, DataCurve):
            raise ValueError(f"curve {i} is a {type(c).__name__}, expected a DataCurve")
    if len(curves) < min_count:
        raise ValueError(f"at least {min_count} data curve{'s' * (min_count > 1)} needed, got {len(curves)}")
    return curves


@dataclass(frozen=True)
class CurveFit:
    """Local fit of one data curve at the reference point (Section 3.1.2).

    Attributes
    ----------
    name : str
        The curve's label.
    tangent : (3,) float
        Unit tangent at the point of the curve nearest the reference point.
    normal : (3,) float
        Unit in-plane normal, perpendicular to ``tangent``, on the outward side (against the
        approach).
    curvature : float
        Signed curvature in 1/mm: positive when the curve bends towards ``normal`` (so a
        convex section has negative curvature, as in the thesis).
    curvature_std : float
        Estimated root mean squared error of ``curvature``: the noise-driven standard error
        and the predicted bias of the chosen fit, combined; 1/mm.
    tangent_std : float
        The same for the tangent direction, radians.
    degree : int
        Degree of the polynomial chosen for the curvature.
    half_window : float
        Half-width of the window chosen for the curvature, along the tangent, mm.
    n_used : int
        Points inside that window.
    tangent_degree, tangent_half_window : int, float
        The same choice for the tangent (made separately: a slope is hurt by odd terms
        that leave a curvature untouched).
    noise_std : float
        Estimated position noise of the curve's points, mm: the largest of the local
        estimates normal to the curve and across its plane, and of what no smooth curve
        explains (see :func:`roughness`).
    offset : float
        Signed distance of the fitted curve from the reference point along ``normal``, mm.
    noise_correlation : float
        How many samples err alike, the integrated autocorrelation of the deviations: 1 for
        independent noise, more for a mesh's facets sampled finer than their edges. The
        standard errors take ``noise_std * sqrt(noise_correlation)`` as the noise.
    """

    name: str
    tangent: np.ndarray
    normal: np.ndarray
    curvature: float
    curvature_std: float
    tangent_std: float
    degree: int
    half_window: float
    n_used: int
    tangent_degree: int
    tangent_half_window: float
    noise_std: float
    offset: float
    noise_correlation: float = 1.0


#: Polynomial degrees the automatic choice considers.
AUTO_DEGREES = (2, 3, 4, 6)
#: Largest polynomial degree a curve fit may be forced to (``fit_curve(degree=...)``).
MAX_FIT_DEGREE = 8
#: Ratio between successive candidate windows.
WINDOW_RATIO = 2.0**0.5
#: Extra points beyond ``degree + 1`` a window must hold.
WINDOW_SPARE_POINTS = 2
#: Consecutive points in each window of the noise estimate.
NOISE_WINDOW = 11
#: Curves with fewer noise windows than this take noise samples from all their points.
NOISE_MIN_WINDOWS = 8
#: Noise samples above this multiple of their median are discarded as outliers.
NOISE_OUTLIER_RATIO = 25.0
#: A candidate's bias is predicted by a pilot fit this many degrees higher.
PILOT_EXTRA_DEGREE = 2
#: Highest degree of the whole-curve fits that measure what no smooth curve explains
#: (:func:`roughness`); at most a third of the points.
ROUGHNESS_MAX_DEGREE = 16
#: ... and their least residual counts only if two degrees fewer leave no more than this
#: many times less (a plateau: noise, facets), not while it still falls (smooth shape).
ROUGHNESS_PLATEAU = 0.5


def fit_curve(
    curve: DataCurve,
    reference: np.ndarray,
    degree: int | None = None,
    half_window: float | None = None,
) -> CurveFit:
    """Fit ``curve`` near ``reference``: tangent, curvature and their standard errors.

    The curve is written as a graph ``w(s)`` over its approximate tangent line in the
    sampling plane and a polynomial of degree ``d`` is fitted by least squares (in scaled
    coordinates) to the points with ``|s| <= h``. The thesis uses ``d = 2``: unbiased for
    circles only, about 1% off on general curves. Higher degrees remove that bias but
    amplify noise. By default ``d`` and ``h`` are chosen from the data, separately for the
    curvature and for the tangent, by a plug-in rule: the position noise is estimated from
    local quartic fits along the curve, and among candidate degrees (:data:`AUTO_DEGREES`)
    and windows (a geometric series) the one of least estimated mean squared error is kept,
    its variance from the noise estimate and its bias predicted by a pilot fit two degrees
    higher over the whole curve (the choice also counting the noise in that prediction).
    The noise estimate is at least what no smooth curve of the whole run explains, and
    correlated deviations (a mesh's facets) count as fewer samples (:func:`roughness`).
    On exact data this picks a small window and the highest degree; on noisy data, the
    widest window whose bias stays below the noise.

    Parameters
    ----------
    curve : DataCurve
    reference : (3,) float
        The reference point ``p``, mm.
    degree : int, optional
        Force this polynomial degree (2 to 8).
    half_window : float, optional
        Force this half-window along the tangent, mm.

    Returns
    -------
    CurveFit

    Raises
    ------
    ValueError
        Naming the curve: too few points, points off the sampling plane, a curve that does
        not pass near ``reference``.
    """
    p = np.asarray(reference, dtype=np.float64)
    min_points = _check_fit_settings(curve, degree, half_window)
    run = plane_run(curve, p, min_points)
    sigma, effective = _noise_levels(run)
    candidates = _candidates(run.s, run.w, effective, degree, half_window, min_points)
    if not candidates:
        raise ValueError(
            f"{curve.name}: no fit window holds {min_points} points around the reference point"
        )
    # The fits of least estimated error: one for the curvature, one for the tangent.
    best, c2_rmse = _least_risk(candidates, which=2)
    tan_fit, c1_rmse = _least_risk(candidates, which=1)
    offset = _reference_offset(curve.name, tan_fit, sigma)
    return _curve_fit(curve.name, run, best, c2_rmse, tan_fit, c1_rmse, sigma, effective, offset)


def _check_fit_settings(curve: DataCurve, degree: int | None, half_window: float | None) -> int:
    """The fewest points a fit of ``curve`` needs; ``ValueError`` naming the curve for bad
    forced settings or too few points."""
    name = curve.name
    try:
        degree = check_degree(degree, 2, MAX_FIT_DEGREE)
    except ValueError as err:
        raise ValueError(f"{name}: {err}") from None
    if half_window is not None and not half_window > 0:
        raise ValueError(f"{name}: half_window must be positive, got {half_window}")
    min_points = (degree or 2) + 1 + WINDOW_SPARE_POINTS
    if len(curve) < min_points:
        raise ValueError(
            f"{name}: {len(curve)} points, the local fit needs at least {min_points}"
        )
    return min_points


def _noise_levels(run: PlaneRun) -> tuple[float, float]:
    """The position noise of the run's points, mm, and the (larger) level the fits' variances
    take for it, correlated deviations counted as fewer samples (:func:`roughness`)."""
    # Position noise scatters contacts across the plane as it does within it: a second sample
    # of it (the in-plane one alone underestimated it eightfold on a 7-point curve). Noise
    # within the plane only, or a smooth stray from it, leaves the first.
    local = max(float(np.max(local_noise_std(run.s, np.vstack([run.w, run.d])))), run.resolution)
    rough, tau = roughness(run.s, run.w)
    sigma = max(local, rough)
    # Correlated deviations average out over fewer independent samples: variances grow by tau.
    effective = max(local, rough * np.sqrt(tau))
    return sigma, effective


def _reference_offset(name: str, tan_fit: _Candidate, sigma: float) -> float:
    """Signed distance of the tangent fit from the reference point along the in-plane normal,
    mm; ``ValueError`` when the curve does not pass through the point (see :data:`TOL`)."""
    c0, c1 = tan_fit.coef[:2]
    offset = c0 / np.sqrt(1.0 + c1 * c1)
    if abs(offset) > max(TOL.reference_offset_rtol * tan_fit.h, TOL.reference_offset_sigmas * tan_fit.c0_std):
        raise ValueError(
            f"{name}: the curve passes {abs(offset):.3g} mm from the reference point "
            f"(fit window +-{tan_fit.h:.3g} mm, noise {sigma:.2g} mm): it does not pass through it"
        )
    return offset


def _curve_fit(name: str, run: PlaneRun, best: _Candidate, c2_rmse: float, tan_fit: _Candidate, c1_rmse: float,
               sigma: float, effective: float, offset: float) -> CurveFit:
    """The :class:`CurveFit` of the curvature fit ``best`` and the tangent fit ``tan_fit``,
    their directions taken from the run's plane ``(s, w)`` to 3-d."""
    c1 = tan_fit.coef[1]
    slope = 1.0 + c1 * c1
    t_plane = run.rot.T @ np.array([1.0, c1]) / np.sqrt(slope)
    nu_plane = run.rot.T @ np.array([-c1, 1.0]) / np.sqrt(slope)
    # The curvature fit's own slope enters its curvature formula.
    k_slope = 1.0 + best.coef[1] ** 2
    return CurveFit(
        name=name,
        tangent=t_plane[0] * run.e_s + t_plane[1] * run.e_w,
        normal=nu_plane[0] * run.e_s + nu_plane[1] * run.e_w,
        curvature=float(2.0 * best.coef[2] / k_slope**1.5),
        curvature_std=float(2.0 * c2_rmse / k_slope**1.5),
        tangent_std=float(c1_rmse / slope),
        degree=best.degree,
        half_window=float(best.h),
        n_used=best.n,
        tangent_degree=tan_fit.degree,
        tangent_half_window=float(tan_fit.h),
        noise_std=float(sigma),
        offset=float(offset),
        noise_correlation=float((effective / sigma) ** 2),
    )


@dataclass(frozen=True)
class PlaneRun:
    """A data curve in its sampling plane, checked and cut to the run through ``p`` over which
    it is a graph over its approximate tangent line (what :func:`plane_run` returns).

    Attributes
    ----------
    index : (m,) int
        The run's points, as indices into the curve's points, in the order of ``s``.
    s, w, d : (m,) float
        Their coordinates relative to ``p``, mm: along the approximate tangent (increasing),
        along the in-plane normal on the outward side, and across the plane.
    rot : (2, 2) float
        Rotation from the plane axes ``(e_s, e_w)`` to ``(s, w)``.
    e_s, e_w : (3,) float
        In-plane axes: ``e_w`` on the outward side (against the approach), ``e_s = n x e_w``.
    resolution : float
        Position resolution of float64 at the curve's coordinates, mm.
    """

    index: np.ndarray
    s: np.ndarray
    w: np.ndarray
    d: np.ndarray
    rot: np.ndarray
    e_s: np.ndarray
    e_w: np.ndarray
    resolution: float

    @property
    def tangent(self) -> np.ndarray:
        """``(3,)`` unit direction of the approximate tangent line (the chord near ``p``)."""
        t = self.rot[0, 0] * self.e_s + self.rot[0, 1] * self.e_w
        return t / np.linalg.norm(t)


def plane_run(curve: DataCurve, reference: np.ndarray, min_points: int) -> PlaneRun:
    """Check ``curve`` against ``reference`` and cut it to its graph run through it.

    Parameters
    ----------
    curve : DataCurve
    reference : (3,) float
        The reference point ``p``, mm.
    min_points : int
        Points the run must hold.

    Returns
    -------
    PlaneRun

    Raises
    ------
    ValueError
        Naming the curve: all points at ``p``, points off the sampling plane, fewer than
        ``min_points`` before the curve turns back over its tangent line, a curve that does
        not pass near ``p``.
    """
    name = curve.name
    p = np.asarray(reference, dtype=np.float64)
    n = curve.plane_normal
    q = curve.points - p
    # (np.linalg.norm's arithmetic: the root of the largest sum of squares is the largest root)
    extent = math.sqrt(float((q * q).sum(axis=1).max()))
    resolution = TOL.roundoff * max(extent, float(np.abs(curve.points).max()))
    if extent <= resolution:
        raise ValueError(f"{name}: all points coincide with the reference point")
    across = q @ n
    off_plane = float(np.abs(across).max())
    if off_plane > TOL.plane_offset_rtol * extent:
        off_plane = float(np.median(np.abs(across)))  # the median only where it may fail
    if off_plane > TOL.plane_offset_rtol * extent:
        raise ValueError(
            f"{name}: points lie a median {off_plane:.3g} mm from the sampling plane through "
            f"the reference point (curve extent {extent:.3g} mm); check plane_normal, reference and the noise "
            "(noise of that size puts points there too, and a round tip's contacts stray from the plane by up to its "
            "radius times the slope across it)"
        )

    # In-plane frame: w along the outward side (against the approach), s along the curve.
    a = curve.approach
    e_w = -(a - n * (a @ n))
    e_w /= math.sqrt(e_w @ e_w)
    e_s = cross3(n, e_w)
    s0, w0 = q @ e_s, q @ e_w

    run = _graph_run(s0, w0)
    s0, w0 = s0[run], w0[run]
    d0 = across[run]
    if len(s0) < min_points:
        raise ValueError(
            f"{name}: only {len(s0)} points near the reference point before the curve turns "
            f"back over its tangent line; the local fit needs at least {min_points}"
        )
    # Rotate so s runs along the chord of the points nearest p: a good tangent guess (the
    # principal axis of their scatter, in closed form: the angle of the 2x2 covariance's
    # larger eigenvector, whose s component is then >= 0).
    radius = np.hypot(s0, w0)
    near = np.argsort(radius)[: max(min_points, len(s0) // 4)]
    s_near, w_near = s0[near], w0[near]
    ds, dw = s_near - s_near.sum() / len(near), w_near - w_near.sum() / len(near)  # np.mean's arithmetic
    angle = 0.5 * np.arctan2(2.0 * (ds @ dw), ds @ ds - dw @ dw)
    c, si = np.cos(angle), np.sin(angle)
    rot = np.array([[c, si], [-si, c]])
    s, w = c * s0 + si * w0, c * w0 - si * s0
    order = np.argsort(s)
    s, w, d0 = s[order], w[order], d0[order]
    half_extent = 0.5 * float(s[-1] - s[0])
    # the nearest sample bounds the polyline's distance: the segments only where it is far
    nearest = float(radius.min())
    if nearest > TOL.nearest_point_rtol * half_extent:
        nearest = _polyline_distance(s, w)
    if nearest > TOL.nearest_point_rtol * half_extent:
        raise ValueError(
            f"{name}: the curve passes {nearest:.3g} mm from the reference point at its nearest "
            f"(curve half-extent {half_extent:.3g} mm): it does not pass through it"
        )
    return PlaneRun(index=order + run.start if run.start else order, s=s, w=w, d=d0, rot=rot, e_s=e_s, e_w=e_w,
                    resolution=resolution)


def _polyline_distance(s: np.ndarray, w: np.ndarray) -> float:
    """Distance from the origin to the polyline through ``(s, w)`` in order: a curve sampled
    with a gap around the reference point still passes through it."""
    if len(s) == 1:
        return float(np.hypot(s[0], w[0]))
    s0, w0, ds, dw = s[:-1], w[:-1], np.diff(s), np.diff(w)
    t = np.clip(-(s0 * ds + w0 * dw) / np.maximum(ds * ds + dw * dw, 1e-300), 0.0, 1.0)
    return float(np.min(np.hypot(s0 + t * ds, w0 + t * dw)))


@dataclass(frozen=True)
class _Candidate:
    degree: int
    h: float
    n: int
    coef: np.ndarray
    c0_std: float
    c1_std: float
    c2_std: float
    c1_bias: float  # predicted by the pilot fit (see _least_risk)
    c2_bias: float
    c1_bias_std: float  # the noise in that prediction
    c2_bias_std: float


def _graph_run(s: np.ndarray, w: np.ndarray) -> slice:
    """Contiguous index range around the point nearest p over which the curve is a graph.

    ``s`` is compared between points a stride of ``k`` apart; the run ends where the curve
    turns back over its tangent line, which shows as ``k`` consecutive retreating
    comparisons. Isolated retreats are noise swapping neighbours and do not end it.
    """
    n = len(s)
    i0 = int(np.argmin(np.hypot(s, w)))
    k = max(1, min(NOISE_WINDOW // 2, (n - 1) // 4))
    if n <= 2 * k:
        return slice(0, n)
    ahead = np.sign(s[k:] - s[:-k])  # ahead[j] compares points j and j + k
    near = ahead[max(0, i0 - k) : i0 + 1]
    direction = 1.0 if near.sum() >= 0 else -1.0
    back = ahead != direction
    if np.count_nonzero(back) < k:
        return slice(0, n)  # fewer than k retreats in all: no turn (without the search's calls)
    turns = np.flatnonzero(np.convolve(back.astype(float), np.ones(k), mode="valid") >= k)
    after, before = turns[turns >= i0], turns[turns + k <= i0]
    hi = int(after[0]) + k if len(after) else n
    lo = int(before[-1]) + k if len(before) else 0
    return slice(lo, hi)


def local_noise_std(s: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Position noise of each row of ``values`` ``(k, n)`` given at ``s`` ``(n,)``, from
    leave-in residuals of local quartic fits over sliding windows: ``(k,)``.

    Each window of :data:`NOISE_WINDOW` consecutive points gets a least-squares polynomial
    (degree 4, or less when the curve is short); its residual at the middle point, divided by
    ``sqrt(1 - leverage)``, is an unbiased noise sample (at every point of the window, on
    curves with fewer than :data:`NOISE_MIN_WINDOWS` windows). The mean, without gross
    outliers, estimates the variance. The windows' fits depend on ``s`` alone: one
    orthonormal basis serves every row. :func:`local_noise_stds` does several curves at once.
    """
    return local_noise_stds([(s, values)])[0]


def local_noise_stds(samples: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """:func:`local_noise_std` of each ``(s, values)`` pair: the windows of all pairs with the
    same window length, number of rows and choice of points are fitted together, and curves
    of equal lengths averaged together (numpy's cost per call, not its arithmetic, is what
    short curves pay)."""
    out: list[np.ndarray] = [np.zeros(0)] * len(samples)
    groups: dict[tuple[int, int, bool], list[int]] = {}
    for i, (s, values) in enumerate(samples):
        m = min(NOISE_WINDOW, len(s))
        # Middle points only, unless too few windows: then every point of every window (one
        # residual of an 11-point curve underestimated the noise tenfold one time in twelve).
        groups.setdefault((m, len(values), len(s) - m + 1 >= NOISE_MIN_WINDOWS), []).append(i)
    for (m, k, middle), members in groups.items():
        deg = min(4, m - 3)
        mid = m // 2
        counts = [len(samples[i][0]) - m + 1 for i in members]
        # every window of m consecutive points of every member, gathered at once, a window per
        # column ((m, all windows): the windows' sums are then sums of rows, which numpy does
        # faster than short sums along the last axis)
        offsets = [0, *itertools.accumulate(len(samples[i][0]) for i in members[:-1])]
        starts = np.concatenate([np.arange(off, off + c) for c, off in zip(counts, offsets)])
        take = np.arange(m)[:, None] + starts
        ss = np.concatenate([samples[i][0] for i in members])[take]
        # (k, m, all windows), by take (C-contiguous: strided values made the einsums below
        # five times as slow)
        vv = np.concatenate([samples[i][1] for i in members], axis=1).take(take, axis=1)
        dev = ss - ss[mid]  # from each window's centre
        x = dev / np.abs(dev).max(axis=0)
        basis = _window_basis(x, deg)
        coef = np.einsum("jmw,kmw->kjw", basis, vv)  # each window's fit, in its basis
        if middle:
            q = basis[:, mid]  # (deg + 1, all windows)
            resid = vv[:, mid] - np.einsum("jw,kjw->kw", q, coef)
            z2 = (resid**2 / np.maximum(1.0 - (q * q).sum(axis=0), 1e-12))[:, :, None]  # (k, all windows, 1)
        else:
            resid = vv - np.einsum("jmw,kjw->kmw", basis, coef)
            z2 = (resid**2 / np.maximum(1.0 - (basis * basis).sum(axis=0), 1e-12)).transpose(0, 2, 1)  # (k, windows, m)
        # each curve's samples, a row per value: one call for curves of equal lengths
        parts = ([z2.reshape(k, len(members), -1)] if len(set(counts)) == 1 else
                 [z.reshape(k, 1, -1) for z in np.split(z2, np.cumsum(counts)[:-1], axis=1)])
        found = []
        for z in parts:
            keep = z <= NOISE_OUTLIER_RATIO * _median_last(z)
            found.extend(np.sqrt(np.where(keep, z, 0.0).sum(axis=2) / keep.sum(axis=2)).T)
        for i, noise in zip(members, found):
            out[i] = noise
    return out


def _median_last(z: np.ndarray) -> np.ndarray:
    """``np.median(z, axis=-1, keepdims=True)`` in its own arithmetic (the partition, the
    mean of the middle one or two, NaN where a row holds one), without its cost per call,
    which was a fifth of :func:`local_noise_stds` on short curves."""
    n = z.shape[-1]
    middle = [n // 2] if n % 2 else [n // 2 - 1, n // 2]
    part = np.partition(z, middle + [-1], axis=-1)
    median = part[..., middle].sum(axis=-1, keepdims=True) / len(middle)
    return np.where(np.isnan(part[..., -1:]), np.nan, median)


def _window_basis(x: np.ndarray, deg: int) -> np.ndarray:
    """Orthonormal bases ``(deg + 1, m, w)`` of the polynomials of degree ``deg`` at the
    points ``x`` ``(m, w)`` (each window's scaled positions, a window per column), for all
    windows at once: the Q of their Vandermonde matrices' QR factorisations, by modified
    Gram-Schmidt. Each new vector starts from ``x`` times the last one (Vandermonde with
    Arnoldi: the same span as ``x^j``, better conditioned, and no elementwise powers)."""
    basis = [np.full_like(x, 1.0 / np.sqrt(x.shape[0]))]
    for _ in range(deg):
        v = x * basis[-1]
        # x times the last vector is orthogonal to all but the last two (multiplying by x is
        # symmetric in the points' inner product): Stieltjes' three-term recurrence, in modified
        # Gram-Schmidt's order (the projections on the others, zero to round-off, were a third
        # of this function's numpy calls)
        for q in basis[-2:]:
            v -= (q * v).sum(axis=0) * q
        basis.append(v / np.sqrt((v * v).sum(axis=0)))
    return np.array(basis)


def roughness(s: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Deviation of ``w(s)`` that no smooth curve explains, mm, and its correlation, samples.

    The local noise estimate (:func:`local_noise_std`) sees a few points at a time: the facets of
    a mesh sampled finer than its edges look straight there, and its outlier rejection takes
    their kinks for outliers. So the whole graph run also gets Legendre fits of degrees 4,
    6, ... up to :data:`ROUGHNESS_MAX_DEGREE`: on a smooth curve their residual falls by
    orders of magnitude from one degree to the next, while noise and facets leave a plateau.
    The least residual per degree of freedom estimates that plateau, if it is one
    (:data:`ROUGHNESS_PLATEAU`). ``tau`` is that residual's integrated autocorrelation, up to
    the first lag where it is no longer positive: 1 for independent noise, several samples
    for facets. ``(0, 1)`` for curves too short for a quartic with three distinct positions
    per coefficient.
    """
    n = len(s)
    top = min(ROUGHNESS_MAX_DEGREE, (len(np.unique(s)) - 1) // 3)  # repeated positions add no rank
    if top < 4:
        return 0.0, 1.0
    x = (2.0 * s - (s[0] + s[-1])) / (s[-1] - s[0])
    q, _ = np.linalg.qr(np.polynomial.legendre.legvander(x, top))
    degrees = np.arange(4, top + 1, 2)
    # Residuals computed, not ||w||^2 less the projections: that would leave sqrt(eps) ||w||.
    residuals = w[:, None] - np.cumsum(q * (q.T @ w), axis=1)[:, degrees]
    per_dof = np.sum(residuals**2, axis=0) / (n - degrees - 1)
    best = int(np.argmin(per_dof))
    if best > 0 and per_dof[best] < ROUGHNESS_PLATEAU**2 * per_dof[best - 1]:
        return 0.0, 1.0  # still falling fast: smooth shape the degrees do not reach, not noise
    return float(np.sqrt(per_dof[best])), correlation_length(residuals[:, best])


#: Samples up to which :func:`correlation_length` sums the products directly, not by FFT.
CORRELATION_DIRECT_MAX = 256


def correlation_length(r: np.ndarray) -> float:
    """How many consecutive samples of the deviations ``r`` ``(n,)`` err alike: their
    integrated autocorrelation up to the first lag where it is no longer positive (1 for
    independent noise, more for a mesh's facets sampled finer than their edges)."""
    n = len(r)
    # directly on short curves (numpy's cost per FFT call is most of it there)
    acf = (np.correlate(r, r, "full")[n - 1 :] if n <= CORRELATION_DIRECT_MAX else
           np.fft.irfft(np.abs(np.fft.rfft(r, 2 * n)) ** 2, 2 * n)[:n])
    if not acf[0] > 0:
        return 1.0
    nonpositive = np.flatnonzero(acf <= 0.0)
    first = int(nonpositive[0]) if len(nonpositive) else n
    return float(1.0 + 2.0 * np.sum(acf[1:first]) / acf[0])


def _candidates(
    s: np.ndarray,
    w: np.ndarray,
    sigma: float,
    degree: int | None,
    half_window: float | None,
    min_points: int,
) -> list[_Candidate]:
    degrees = (degree,) if degree is not None else AUTO_DEGREES
    h_max = float(max(-s[0], s[-1]))
    if half_window is not None:
        windows = [float(half_window)]
    else:
        windows = [h_max / WINDOW_RATIO**j for j in range(40)]
    # Nested windows, largest first, down to the last that still holds min_points.
    counts = [int(np.sum(np.abs(s) <= h * (1.0 + 1e-12))) for h in windows]
    last = next((j for j, n in enumerate(counts) if n < min_points), len(windows) - 1)
    windows, counts = np.array(windows[: last + 1]), counts[: last + 1]
    out = []
    for d in degrees:
        use = np.array([n >= d + 1 + WINDOW_SPARE_POINTS for n in counts])
        if not use.any():
            continue
        hs = windows[use]
        mask = (np.abs(s)[None, :] <= hs[:, None] * (1.0 + 1e-12)).astype(float)
        # Every window's least-squares fit at once: points outside a window get zero rows.
        design = np.polynomial.polynomial.polyvander(s[None, :] / hs[:, None], d) * mask[:, :, None]
        q, r = np.linalg.qr(design)
        maps = np.linalg.solve(r, np.transpose(q, (0, 2, 1))) / (hs[:, None] ** np.arange(d + 1))[:, :, None]
        coef = maps @ w
        row_norm = np.linalg.norm(maps[:, :3], axis=2)
        powers, high = _pilot(s, d)
        bias_map = (maps[:, 1:3] @ s[:, None] ** powers) @ high  # (windows, 2, points)
        bias = bias_map @ w
        bias_norm = np.linalg.norm(bias_map, axis=2)
        for j, h in enumerate(hs):
            out.append(
                _Candidate(
                    degree=d,
                    h=float(h),
                    n=int(mask[j].sum()),
                    coef=coef[j],
                    c0_std=sigma * row_norm[j, 0],
                    c1_std=sigma * row_norm[j, 1],
                    c2_std=sigma * row_norm[j, 2],
                    c1_bias=float(bias[j, 0]),
                    c2_bias=float(bias[j, 1]),
                    c1_bias_std=sigma * float(bias_norm[j, 0]),
                    c2_bias_std=sigma * float(bias_norm[j, 1]),
                )
            )
    return out


def _pilot(s: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Powers above ``degree`` and the map from the points' ``w`` to their coefficients in a
    fit of ``PILOT_EXTRA_DEGREE`` more: ``(k,)`` and ``(k, n)``.

    The pilot is fitted over the whole graph run; its terms above a candidate's degree,
    pushed through the candidate's least-squares fit, predict that candidate's bias.
    """
    h = float(max(-s[0], s[-1]))
    powers = np.arange(min(degree + PILOT_EXTRA_DEGREE, len(s) - 1) + 1)
    pinv = np.linalg.pinv((s / h)[:, None] ** powers) / h ** powers[:, None]
    return powers[degree + 1 :], pinv[degree + 1 :]


def _least_risk(candidates: list[_Candidate], which: int) -> tuple[_Candidate, float]:
    """The candidate of least estimated mean squared error in coefficient ``which``.

    ``which`` is 1 for the slope (tangent) and 2 for the curvature; the error is the
    predicted bias (:func:`_pilot`) and the noise-driven variance. The choice also counts the
    noise in the predicted bias: else, among many candidates, it favours those whose bias the
    noise happens to hide (a window as wide as the pilot's own, on short curves), and their
    reported errors fall short. Returns the candidate and its estimated root mean squared
    error in that coefficient.
    """
    def parts(c: _Candidate) -> tuple[float, float]:
        if which == 1:
            return c.c1_bias**2 + c.c1_std**2, c.c1_bias_std**2
        return c.c2_bias**2 + c.c2_std**2, c.c2_bias_std**2

    best = min(candidates, key=lambda c: sum(parts(c)))
    return best, float(np.sqrt(parts(best)[0]))
