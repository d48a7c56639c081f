"""The joint fit: principal curvatures from all data-curve points at once.

The thesis fits each curve on its own and combines their tangents and curvatures by
Meusnier's and Euler's formulas (:mod:`toolkit.estimate`, ``estimator="per-curve"``). The
joint fit uses the same data and the same geometry in one least-squares problem: in a Monge
frame at ``p`` the surface is ``z = f(x, y)``, and every contact of every curve is a sample
of it. Its model, for a point of curve ``i``:

    z = a0 + a1 x + a2 y + Phi(kappa_i, Q(x, y)) + sum_{m=3..d} c_im t^m

- ``Q = A20 x^2 + A11 x y + A02 y^2`` is the quadratic part shared by all curves (the second
  fundamental form: the unknowns that matter);
- ``Phi(kappa, Q) = Q + kappa Q^2 / 2`` lifts it towards a circle of the normal curvature
  ``kappa_i = 2 Q(u_i)`` along the curve's direction ``u_i``: the circle's first correction,
  ``kappa^3 t^4 / 8``, which is most of a quadratic fit's bias (the thesis's quadratic is
  unbiased for circles only; a graph quadratic is not even that). The circle itself,
  ``2 Q / (1 + sqrt(1 - 2 kappa Q))``, is no more accurate where the data allow a low degree
  (its next term is ``(kappa t)^2`` smaller) and has no value where a noisy estimate puts
  the circle inside the data's extent;
- the terms above the quadratic are the curve's own, ``t = (x, y) . u_i`` along it: three
  curves through ``p`` see only three combinations of each order's ``m + 1`` coefficients,
  so one free coefficient per curve and order is the model's full rank;
- ``a0, a1, a2`` are the tangent plane, shared: the curves meet at ``p`` and have one normal.

Residuals are weighted by ``1 / (1 + |grad f|^2)``, so the fit minimises the contacts'
distances to the surface: the maximum-likelihood estimate under isotropic position noise.
The frame's normal is refined from the fit's own slopes. The degree ``d`` and a window (a
radius about ``p`` in the tangent plane) are chosen from the data by the plug-in rule of the
per-curve fits (:func:`toolkit.curves.fit_curve`), for the curvatures directly: each
candidate's variance from the noise the residuals show, its bias predicted by a pilot fit two
degrees higher over all points, less the part of it that the noise in that prediction
explains (an unbiased estimate of the squared bias); of the candidates within half a standard
error of that estimate of the least (:data:`RISK_SE`), the one of least variance is taken.
The highest pilot is a candidate too, over all points, its bias extrapolated from the two
degrees below it: on short curves, whose windows cannot shrink, it is what leaves exact
data exact.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass
from typing import Callable, NamedTuple, Sequence

import numpy as np
from scipy.linalg import lapack

from .curves import (
    NOISE_MIN_WINDOWS, NOISE_WINDOW, ROUGHNESS_PLATEAU, WINDOW_SPARE_POINTS, DataCurve, PlaneRun, correlation_length,
    check_degree, local_noise_stds, plane_run, roughness,
)
from .geometry import cross3, normal_to_tangents, orthonormal_basis, unit

#: Degrees the automatic choice considers over every window (8 is their highest pilot, and a
#: candidate over all points, :func:`_extrapolated`). Odd terms barely bias a curvature over
#: a window about p; an odd degree 3 beside them changed no benchmark cell.
DEGREES = (2, 4, 6)
#: Largest degree the fit may be forced to, and the highest pilot.
MAX_DEGREE = 8
#: A candidate's bias is predicted by a pilot fit this many degrees higher.
PILOT_EXTRA_DEGREE = 2
#: A candidate within this many standard errors of the least estimated risk competes with it
#: on its variance alone (the one-standard-error rule of model selection, at half of one: a
#: whole one cost the seeded accuracy test its 90th percentile at 0.01 mm, and a coverage).
RISK_SE = 0.5
#: Ratio between successive candidate windows (radii), and how many there are.
WINDOW_RATIO = 2.0**0.5
WINDOWS = 6
#: Gauss-Newton iterations of the base fit (the circle lift is a small nonlinearity, of the
#: order of the squared slope: three reach round-off) ...
GAUSS_NEWTON_STEPS = 4
#: ... and of the other degrees' fits, started from it: their quadratic parts differ from its
#: by the bias and noise of one degree, so two steps leave them at round-off too.
DEGREE_STEPS = 2
#: The noise is estimated from the residuals of the highest degree whose parameters are at
#: most this fraction of the points.
NOISE_PARAMETER_SHARE = 0.5
#: ... and bounded by a window's fit with at least this many degrees of freedom where the
#: local fits show more (:func:`_window_noise`): an estimate of a noise variance on 24 degrees
#: of freedom falls below a quarter of it (:data:`~toolkit.curves.ROUGHNESS_PLATEAU` squared)
#: with a chance of 7e-5, so a window's fit that leaves less than that finds shape in the
#: local fits' residuals.
WINDOW_NOISE_DOF = 24
#: The reported k1_std and k2_std count a bias of at least this fraction of its prediction's
#: standard error: a prediction near zero does not rule out a bias of two of its standard
#: errors (at 95 %), and such a bias then stays within five reported standard deviations (the
#: default-estimator issue's limit of honest errors). A floor, not a term added: a resolved
#: prediction's square counts more. The prediction is noisy where the pilot's extra degrees
#: cost much variance: on a degree-2 fit over all points its noise was 3.5 times the fit's,
#: and a true bias of 1.9 times that noise, predicted as 0.006 of it, was 6.3 reported
#: standard deviations off. (bench_default --cases 40, noisy scenes: analytic 97.5 % within
#: 2 reported stds and none beyond 5, from 95.5 % and one; meshes 92.8 % and none, from 91.4 %
#: and two. Adding the prediction's whole noise variance instead: 99.4 % and 97.6 %.)
UNRESOLVED_BIAS = 2.0 / 5.0


@dataclass(frozen=True)
class JointFit:
    """The joint fit's result at ``p``.

    Attributes
    ----------
    k1, k2 : float
        Principal curvatures, 1/mm, ``k1 >= k2``.
    d1, normal : (3,) float
        Unit principal direction of ``k1`` and unit outward normal.
    k1_std, k2_std, diff_std : float
        Estimated root mean squared errors of ``k1``, ``k2`` and ``k1 - k2``: the
        noise-driven standard error and the predicted bias of the chosen fit (at least
        :data:`UNRESOLVED_BIAS` of that prediction's own standard error), and where
        curves stray from their planes the change from the fit without their terms across
        their lines (:func:`_with_model_change`), 1/mm.
    normal_std : float
        Standard error of the normal's direction (with that change too), rad.
    degree : int
        Degree chosen (or forced).
    half_window : float
        Radius about ``p`` in the tangent plane of the points used, mm.
    n_used : int
        Points inside it.
    noise_std : float
        Position noise the residuals show (normal to the surface), mm.
    noise_correlation : float
        How many consecutive samples err alike (1 for independent noise): variances are
        scaled by it.
    tangents : (m, 3) float
        Unit tangent of each curve at ``p``: its sampling plane's trace on the tangent plane.
    normal_curvatures : (m,) float
        The fitted surface's normal curvature along each tangent, 1/mm.
    runs : tuple of PlaneRun
        Each curve's checked graph run (the points the fit saw).
    height : float
        The fitted surface's height at ``p`` along the normal, mm (zero when the curves pass
        through it).
    height_std : float
        Its standard error, mm.
    candidates : int
        Degrees and windows compared.
    """

    k1: float
    k2: float
    d1: np.ndarray
    normal: np.ndarray
    k1_std: float
    k2_std: float
    diff_std: float
    normal_std: float
    degree: int
    half_window: float
    n_used: int
    noise_std: float
    noise_correlation: float
    tangents: np.ndarray
    normal_curvatures: np.ndarray
    runs: tuple[PlaneRun, ...]
    height: float
    height_std: float
    candidates: int


def joint_fit(
    curves: Sequence[DataCurve],
    reference: np.ndarray,
    degree: int | None = None,
    half_window: float | None = None,
) -> JointFit:
    """Fit all points of ``curves`` at once (see the module docstring).

    Parameters
    ----------
    curves : sequence of DataCurve
        Three or more checked, named data curves through ``reference``, mm.
    reference : (3,) float
        The point ``p``, mm.
    degree : int, optional
        Force this degree (2 to :data:`MAX_DEGREE`); by default chosen from the data.
    half_window : float, optional
        Force this radius about ``p`` (in the tangent plane), mm; by default chosen.

    Returns
    -------
    JointFit

    Raises
    ------
    ValueError
        Naming the curve: too few points, points off its plane, a curve that does not pass
        through ``p`` (:func:`toolkit.curves.plane_run`), or a forced window that leaves a
        curve too few points.
    """
    degree = check_degree(degree, 2, MAX_DEGREE)
    if half_window is not None and not half_window > 0:
        raise ValueError(f"half_window must be positive, got {half_window}")
    p = np.asarray(reference, dtype=np.float64)
    least = (degree or 2) + 1 + WINDOW_SPARE_POINTS
    for c in curves:
        if len(c) < least:
            raise ValueError(f"{c.name}: {len(c)} points, the joint fit needs at least {least}")
    runs = tuple(plane_run(c, p, least) for c in curves)
    points = [c.points[r.index] - p for c, r in zip(curves, runs)]
    normal = normal_to_tangents(np.array([r.tangent for r in runs]), np.array([c.approach for c in curves]))
    # The chords' normal is off by about the curves' turning near p; a plain polynomial fit
    # (the lift's first-order form) in its frame brings it within a small fraction of a
    # degree: the model's lift is that of a graph with no slope at p, so its frame must be
    # close to the fitted normal's (what is left, the slopes and the shape operator take).
    # (A second pass, or one with the lift, changed no benchmark cell.)
    lay = _Layout(points, curves, normal)
    normal = lay.normal_of(_least_squares(lay.linearised(min(4, lay.max_degree()), lay.quad), lay.z))
    # each curve's local noise estimate, in its plane and across it (mm)
    local = np.array(local_noise_stds([(r.s, np.array([r.w, r.d])) for r in runs]))
    straying = _straying(runs, local[:, 1])
    # (Where contacts stray, the noise is never the windows' (:func:`_noise`): the terms across
    # their lines are a first-order model of the offsets, and what it leaves the windows' fits
    # take into their curvatures with residuals near round-off: exact contacts straying by
    # 0.2 mm were 7 reported errors off.)
    window_noise = not len(straying)
    fit = _choose(lay.reframed(normal, straying), runs, local, degree, half_window, window_noise)
    if len(straying):
        fit = _with_model_change(fit, _choose(lay.reframed(normal, straying[:0]), runs, local, degree, half_window,
                                              window_noise))
    return fit


def _with_model_change(fit: JointFit, plain: JointFit) -> JointFit:
    """``fit`` (with the straying curves' terms across their lines) with its reported errors
    widened by how far the ``plain`` fit (without them) lies from it: the across terms are a
    first-order model of the contacts' offsets, nearly collinear with the curves' own terms
    where the offsets vary smoothly, and the data cannot tell which model's curvatures hold."""
    # (the angle by atan2 of the cross and dot products: acos loses it below about 1e-8 rad)
    cross = cross3(fit.normal, plain.normal)
    angle = math.atan2(math.sqrt(float(cross @ cross)), abs(float(fit.normal @ plain.normal)))
    return dataclasses.replace(
        fit, k1_std=math.hypot(fit.k1_std, fit.k1 - plain.k1), k2_std=math.hypot(fit.k2_std, fit.k2 - plain.k2),
        diff_std=math.hypot(fit.diff_std, (fit.k1 - fit.k2) - (plain.k1 - plain.k2)),
        normal_std=math.hypot(fit.normal_std, angle))


#: A curve's contacts stray from its plane when their root mean square distance from it is
#: more than this many times the noise its local fits show across it.
STRAY_RATIO = 3.0


def _straying(runs: Sequence[PlaneRun], across: np.ndarray) -> np.ndarray:
    """Indices of the curves whose contacts stray from their planes by more than the noise
    ``across`` ``(m,)`` (mm) their local fits show across them."""
    rms = np.array([math.sqrt((r.d * r.d).sum() / len(r.d)) for r in runs])  # np.mean's arithmetic
    floor = np.array([r.resolution for r in runs])
    return np.flatnonzero(rms > STRAY_RATIO * np.maximum(across, floor))


def _straying_points(d: int) -> int:
    """Points a straying curve needs for a fit of degree ``d`` (before any to spare): a plain
    curve's ``d + 1``, and at least as many as its own columns (``t^m`` and ``t^(m-1) D``,
    ``m = 3 .. d``: ``2 (d - 2)``, more from degree 6 on). Its own columns are zero off its
    points, so fewer points than them leave the fit singular: to working precision, not
    exactly (the QR solvers do not refuse it), and round-off chooses the curvatures (one
    straying 21-point curve on a forced window of 11 of its points, degree 8: 6e4 times the
    largest curvature off, at a reported std of 1e-5)."""
    return max(d + 1, 2 * (d - 2))


def _stacked(*columns: np.ndarray) -> np.ndarray:
    """The ``(n,)`` ``columns`` side by side, ``(n, k)``: ``np.column_stack``'s array (the same
    bits, C order) without its cost per call, twice the copy's on the layout's arrays."""
    out = np.empty((len(columns[0]), len(columns)))
    for j, c in enumerate(columns):
        out[:, j] = c
    return out


class _Layout:
    """All points in the Monge frame of ``normal``, in scaled coordinates ``(X, Y) = (x, y) /
    rho`` (``rho`` the largest radius), with each point's curve and each curve's direction."""

    def __init__(self, points: list[np.ndarray], curves: Sequence[DataCurve], normal: np.ndarray,
                 straying: np.ndarray = np.zeros(0, dtype=int)):
        # what does not depend on the frame (:meth:`reframed` keeps it)
        self.points = np.vstack(points)  # (N, 3) mm, relative to p
        self.counts = np.array([len(q) for q in points])
        self.curve = np.repeat(np.arange(len(points)), self.counts)
        self.ends = list(itertools.accumulate(self.counts.tolist()))  # each curve's points are consecutive
        self.plane_normals = np.array([c.plane_normal for c in curves])
        self.n_curves = len(points)
        self._frame(normal, straying)

    def reframed(self, normal: np.ndarray, straying: np.ndarray) -> "_Layout":
        """The same points in the Monge frame of another ``normal``, with the curves
        ``straying`` from their planes."""
        other = copy.copy(self)
        other._frame(normal, straying)
        return other

    def _frame(self, normal: np.ndarray, straying: np.ndarray) -> None:
        e1, e2 = orthonormal_basis(normal)
        self.axes = _stacked(e1, e2, normal)
        local = self.points @ self.axes
        # each curve's direction in the tangent plane: its sampling plane's trace there,
        # (n_i x N) . (e1, e2) = n_i . (N x e1, N x e2) = n_i . (e2, -e1)
        traces = self.plane_normals @ _stacked(e2, -e1)
        self.u = traces / np.sqrt((traces * traces).sum(axis=1, keepdims=True))  # np.linalg.norm's arithmetic
        r = np.hypot(local[:, 0], local[:, 1])
        self.rho = float(r.max())
        self.radius = r
        self.X, self.Y, self.z = local[:, 0] / self.rho, local[:, 1] / self.rho, local[:, 2]
        self.uc = uc = self.u[self.curve]
        self.T = self.X * uc[:, 0] + self.Y * uc[:, 1]
        # Contacts beside a curve's line, by D across it, see each order's derivative across
        # it too (the cubic's 3 C(u, u, v) t^2 D, ...): a t^(m-1) D term beside each t^m for
        # the curves whose contacts stray from their planes.
        self.across = self.Y * uc[:, 0] - self.X * uc[:, 1]
        self.straying = straying
        self.groups = self.n_curves + len(straying)  # columns per order above the quadratic
        # d kappa_i / d (A20, A11, A02) for each point's curve, 1/mm^2 per mm
        self.dkappa = _stacked(uc[:, 0] ** 2, uc[:, 0] * uc[:, 1], uc[:, 1] ** 2) * (2.0 / self.rho**2)
        self.quad = _stacked(self.X**2, self.X * self.Y, self.Y**2)
        self.normal = normal
        self._columns, self._columns_degree = None, 0  # none built yet

    def n_params(self, d: int) -> int:
        return 6 + self.groups * max(d - 2, 0)

    def points_needed(self, d: int, spare: int) -> np.ndarray:
        """Points ``(n_curves,)`` each curve needs for a fit of degree ``d``: ``d + 1``, or
        :func:`_straying_points` for a straying curve, and ``spare``."""
        need = np.full(self.n_curves, d + 1 + spare)
        if len(self.straying):  # (an empty fancy assignment costs as much as the rest)
            need[self.straying] = _straying_points(d) + spare
        return need

    def determines(self, d: int, sizes: np.ndarray, per_curve: np.ndarray) -> np.ndarray:
        """Which windows of ``sizes`` ``(W,)`` points, ``per_curve`` ``(W, n_curves)`` of each
        curve, determine a fit of degree ``d`` with
        :data:`~toolkit.curves.WINDOW_SPARE_POINTS` to spare: what each curve needs
        (:meth:`points_needed`) and the fit's parameters: ``(W,)`` bool."""
        return ((per_curve >= self.points_needed(d, WINDOW_SPARE_POINTS)).all(axis=-1)
                & (sizes >= self.n_params(d) + WINDOW_SPARE_POINTS))

    def max_degree(self, spare: int = WINDOW_SPARE_POINTS) -> int:
        """Highest degree whose fit the points determine, with ``spare`` points per curve
        beyond what it needs (:meth:`points_needed`; 1 if none)."""
        n, counts, straying = len(self.z), self.counts.tolist(), set(self.straying.tolist())
        # (in Python ints: numpy's cost per call on three numbers was six times the rest)
        plain = min([c for i, c in enumerate(counts) if i not in straying], default=math.inf)
        stray = min([counts[i] for i in straying], default=math.inf)
        # (from the top: the first that fits, usually the first tried)
        return next((d for d in range(MAX_DEGREE, 1, -1) if self.n_params(d) <= n - 1 and plain >= d + 1 + spare
                     and stray >= _straying_points(d) + spare), 1)

    def columns(self, d: int) -> np.ndarray:
        """The Jacobian's columns that do not depend on the coefficients, ``(N, n_params(d))``,
        in degree order: ``1, X, Y``, zeros for the quadratic's three, then for each order
        ``m = 3 .. d`` every curve's ``t^m`` and every straying curve's ``t^(m-1) D``.
        Each lower degree's columns are a prefix, so one QR factorisation serves all degrees
        (:func:`_windows`), and the columns of the highest degree asked for so far serve
        every lower one (a view of them; ask for the highest first to build them once)."""
        if d > self._columns_degree:
            n = len(self.z)
            cols = np.zeros((n, self.n_params(d)))
            cols[:, 0], cols[:, 1], cols[:, 2] = 1.0, self.X, self.Y
            if d > 2:
                low = 2 if len(self.straying) else 3  # t^2 for the straying curves' terms only
                # (N, d + 1 - low): t^low .. t^d, by repeated products: ``T ** k`` calls libm's
                # pow per element, which was most of this method (and 2 % of an estimate)
                powers = np.cumprod(np.repeat(self.T[:, None], d, axis=1), axis=1)[:, low - 1 :]
                # order m's columns are 6 + (m - 3) groups + group; each curve's points consecutive
                first = [0, *self.ends[:-1]]
                for i, (a, b) in enumerate(zip(first, self.ends)):
                    cols[a:b, 6 + i :: self.groups] = powers[a:b, 3 - low :]
                for j, i in enumerate(self.straying):
                    a, b = first[i], self.ends[i]
                    cols[a:b, 6 + self.n_curves + j :: self.groups] = powers[a:b, :-1] * self.across[a:b, None]
            self._columns, self._columns_degree = cols, d
        return self._columns[:, : self.n_params(d)]

    def linearised(self, d: int, lift_jac: np.ndarray) -> np.ndarray:
        """The model's Jacobian ``(N, n_params(d))`` with the lift's columns ``lift_jac``
        ``(N, 3)`` held fixed (:meth:`columns`' order)."""
        cols = self.columns(d).copy()
        cols[:, 3:6] = lift_jac
        return cols

    def evaluate(self, b: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
        """Heights ``(N,)`` mm of the model at ``b``, and the lift's columns of its Jacobian
        ``(N, 3)`` there (the others are :meth:`columns`)."""
        quad = self.quad @ b[3:6]
        kappa = self.dkappa @ b[3:6]
        quad2 = quad**2
        lift_jac = (1.0 + kappa * quad)[:, None] * self.quad + (0.5 * quad2)[:, None] * self.dkappa
        # the fixed columns in one product: the quadratic's three are zero there (:meth:`columns`;
        # two products and their slices cost more, in numpy's cost per call, than its arithmetic)
        cols = self.columns(d)
        height = cols @ b[: cols.shape[1]] + (quad + 0.5 * kappa * quad2)
        return height, lift_jac

    def weights(self, b: np.ndarray, d: int) -> np.ndarray:
        """The weights ``1 / (1 + |grad f|^2)`` ``(N,)`` of the model at every point (its
        gradient to first order in the lift)."""
        b1, b2, b3, b4, b5 = b[1:6].tolist()
        gx = b1 + 2 * b3 * self.X + b4 * self.Y
        gy = b2 + b4 * self.X + 2 * b5 * self.Y
        if d > 2:
            # d/dt of each curve's sum c_m t^m (m = 3 .. d), by Horner's scheme (elementwise
            # powers cost more than the rest of a Gauss-Newton step on long curves)
            # (order, point): each point's own curve's coefficients (the straying curves' terms,
            # after the curves' in each order, do not enter)
            c = b[6:].reshape(d - 2, -1)[:, self.curve]
            dt = d * c[d - 3]
            for m in range(d - 1, 2, -1):
                dt = dt * self.T + m * c[m - 3]
            dt *= self.T * self.T
            gx, gy = gx + dt * self.uc[:, 0], gy + dt * self.uc[:, 1]
        gx, gy = gx / self.rho, gy / self.rho
        return 1.0 / (1.0 + (gx * gx + gy * gy))

    def normal_of(self, b: np.ndarray) -> np.ndarray:
        """The fitted surface's unit normal at ``p`` (world)."""
        zx, zy = b[1] / self.rho, b[2] / self.rho
        return unit(self.axes @ np.array([-zx, -zy, 1.0]))


def _gauss_newton(lay: _Layout, d: int, weights: np.ndarray | None, start: np.ndarray | None = None,
                  steps: int = GAUSS_NEWTON_STEPS) -> np.ndarray:
    """Weighted least-squares fit of degree ``d`` (unweighted if ``weights`` is None),
    ``steps`` Gauss-Newton iterations from ``start`` (from zero if ``None``: the first step
    is the plain polynomial fit); returns the coefficients (:meth:`_Layout.weights` gives
    the weights ``1 / (1 + |grad f|^2)`` at them)."""
    sw = None if weights is None else np.sqrt(weights)[:, None]
    # the (weighted) Jacobian: only the lift's three columns change from step to step
    jac = lay.columns(d).copy() if sw is None else lay.columns(d) * sw
    b = np.zeros(lay.n_params(d)) if start is None else start
    for i in range(steps):
        if i == 0 and start is None:
            # at zero the model's heights are zero and its lift's columns the quadratic's
            residual, lift_jac = lay.z, lay.quad
        else:
            height, lift_jac = lay.evaluate(b, d)
            residual = lay.z - height
        if sw is None:
            jac[:, 3:6] = lift_jac
        else:
            jac[:, 3:6] = lift_jac * sw
            residual = residual * sw[:, 0]
        step = _least_squares(jac, residual)
        b = b + step
        if _converged(step[3:6], b[3:6]):
            break
    return b


def _converged(step: np.ndarray, quad: np.ndarray) -> bool:
    """Whether a Gauss-Newton ``step`` ``(3,)`` of the quadratic part ``quad`` ``(3,)`` is
    at round-off: no component above 1e-14 of its largest coefficient. In Python floats:
    numpy's reductions cost more than the test on three numbers (a NaN coefficient is not
    converged, as numpy's maximum would have it)."""
    q0, q1, q2 = quad.tolist()
    if q0 != q0 or q1 != q1 or q2 != q2:
        return False
    tol = 1e-14 * (max(abs(q0), abs(q1), abs(q2)) + 1e-300)
    s0, s1, s2 = step.tolist()
    return abs(s0) <= tol and abs(s1) <= tol and abs(s2) <= tol


def _least_squares(a: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``argmin |a x - y|`` for ``a`` ``(m, n)`` of full column rank, by LAPACK's QR solver
    ``dgels`` (the normal equations would square the condition, up to 1e13 on short curves);
    by the SVD where ``a`` is singular to working precision."""
    _, x, info = lapack.dgels(a, y)
    if info != 0:
        return np.linalg.lstsq(a, y, rcond=None)[0]
    return x[: a.shape[1]]


def _principal(b: np.ndarray, rho: float) -> np.ndarray:
    """``(k1, k2)`` of coefficient rows ``b`` ``(..., p)``: the shape operator ``I^-1 II`` at
    the origin, in closed form."""
    zx, zy = b[..., 1] / rho, b[..., 2] / rho
    zxx, zxy, zyy = 2 * b[..., 3] / rho**2, b[..., 4] / rho**2, 2 * b[..., 5] / rho**2
    w2 = 1.0 + zx * zx + zy * zy
    mean = ((1 + zy * zy) * zxx - 2 * zx * zy * zxy + (1 + zx * zx) * zyy) / (2 * w2**1.5)
    gauss = (zxx * zyy - zxy * zxy) / (w2 * w2)
    r = np.sqrt(np.maximum(mean * mean - gauss, 0.0))
    return np.stack([mean + r, mean - r], axis=-1)


def _principal_gradient(b: np.ndarray, rho: float) -> tuple[tuple[float, float], np.ndarray]:
    """``(k1, k2)`` of the coefficients ``b`` ``(p,)`` (:func:`_principal`'s arithmetic), and
    ``d (k1, k2, zx, zy) / d b``: ``(4, p)`` in closed form (k depends on ``b[1:6]`` only,
    the slopes at p are ``b[1:3] / rho``).

    ``k = H +- sqrt(H^2 - K)`` of :func:`_principal`, differentiated through the slopes too
    (at the solution they are small, not zero). Where ``H^2 - K`` is clamped to zero (an
    exact umbilic) the root's term is dropped. In Python floats: numpy's cost per call on
    scalars was most of this function's.
    """
    b1, b2, b3, b4, b5 = b[1:6].tolist()
    zx, zy = b1 / rho, b2 / rho
    zxx, zxy, zyy = 2 * b3 / rho**2, b4 / rho**2, 2 * b5 / rho**2
    w2 = 1.0 + zx * zx + zy * zy
    try:
        w3 = w2**1.5
    except OverflowError:  # numpy's power gives inf there (absurd slopes: the candidate is not finite)
        w3 = math.inf
    mean = ((1 + zy * zy) * zxx - 2 * zx * zy * zxy + (1 + zx * zx) * zyy) / (2 * w3)
    gauss = (zxx * zyy - zxy * zxy) / (w2 * w2)
    # derivatives by (zx, zy, zxx, zxy, zyy)
    d_mean = [(zx * zyy - zy * zxy) / w3 - 3 * mean * zx / w2,
              (zy * zxx - zx * zxy) / w3 - 3 * mean * zy / w2,
              (1 + zy * zy) / (2 * w3), -zx * zy / w3, (1 + zx * zx) / (2 * w3)]
    d_gauss = [-4 * gauss * zx / w2, -4 * gauss * zy / w2,
               zyy / (w2 * w2), -2 * zxy / (w2 * w2), zxx / (w2 * w2)]
    disc = mean * mean - gauss
    d_root = ([(2 * mean * dm - dg) / (2 * math.sqrt(disc)) for dm, dg in zip(d_mean, d_gauss)] if disc > 0 else
              [0.0] * 5)
    # chain rule to (b1 .. b5)
    scale = [1 / rho, 1 / rho, 2 / rho**2, 1 / rho**2, 2 / rho**2]
    g = np.zeros((4, len(b)))
    g[0, 1:6] = [(dm + dr) * sc for dm, dr, sc in zip(d_mean, d_root, scale)]
    g[1, 1:6] = [(dm - dr) * sc for dm, dr, sc in zip(d_mean, d_root, scale)]
    g[2, 1] = g[3, 2] = 1.0 / rho
    root = math.sqrt(max(disc, 0.0))
    return (mean + root, mean - root), g


def _qr_r(a: np.ndarray, below: np.ndarray) -> np.ndarray:
    """The triangular factor ``R`` of ``a`` ``(m, n)``: ``(min(m, n), n)``. LAPACK's
    ``dgeqrf`` directly: ``np.linalg.qr`` would also form ``Q``, which the fits never need.
    ``below`` is the strict lower triangle's mask of ``n`` columns and at least
    ``min(m, n)`` rows, ``np.tri(k, n, -1, dtype=bool)``: what ``np.triu`` zeroes (the
    reflectors), its mask made once by the caller instead of on every call."""
    qr, _, _, info = lapack.dgeqrf(a)
    if info != 0:
        raise np.linalg.LinAlgError(f"dgeqrf failed (info {info})")
    k = min(a.shape)
    return np.where(below[:k], 0.0, qr[:k])


def _solve_upper(r: np.ndarray, y: np.ndarray, transposed: bool = False) -> np.ndarray:
    """``r^-1 y`` (``r^-T y`` if ``transposed``) for upper triangular ``r`` ``(q, q)`` and
    ``y`` ``(q,)`` or ``(q, k)``, by LAPACK's ``dtrtrs`` (``np.linalg.solve`` would factorise
    the triangle again, with row exchanges for ``r^T``); ``LinAlgError`` if ``r`` is singular."""
    x, info = lapack.dtrtrs(r, y, trans=int(transposed))
    if info != 0:
        raise np.linalg.LinAlgError("singular triangular factor")
    return x


def _inverse_upper(r: np.ndarray) -> np.ndarray:
    """``r^-1`` of an upper triangular ``r`` ``(q, q)`` (zero below its diagonal), by LAPACK's
    ``dtrtri``; ``LinAlgError`` if ``r`` is singular."""
    inverse, info = lapack.dtrtri(r)
    if info != 0:
        raise np.linalg.LinAlgError("singular triangular factor")
    return inverse


@functools.lru_cache(maxsize=16)
def _strict_lower(n: int) -> np.ndarray:
    """The strict lower triangle's mask ``(n, n)``, ``np.tri(n, n, -1, dtype=bool)``, made once
    per size (read-only: every fit shares it)."""
    mask = np.tri(n, n, -1, dtype=bool)
    mask.flags.writeable = False
    return mask


def _windows(design: np.ndarray, target: np.ndarray, order: np.ndarray, sizes: np.ndarray) -> dict[int, np.ndarray]:
    """The triangular factors of the weighted least-squares problems ``design @ b ~ target``
    on nested windows: the rows ``order[:size]`` for each of ``sizes`` and all rows.

    ``R`` of ``[design | target]`` on a window holds every degree's fit there (the columns
    are in degree order, :meth:`_Layout.columns`): for ``p`` columns, ``R[:p, :p]`` is the
    degree's factor, ``R[:p, -1]`` is ``Q^T target`` and ``R[:p, p:q]`` is ``Q^T`` times the
    higher degree's further columns. A window's factor is that of the next smaller one
    stacked on the rows between them, so every row is factorised once.
    """
    full = np.concatenate([design, target[:, None]], axis=1)[order]  # (np.column_stack's array, at less cost)
    below = _strict_lower(full.shape[1])
    factors: dict[int, np.ndarray] = {}
    r, done = full[:0], 0
    for size in sorted(set(int(s) for s in sizes if s > 0) | {len(full)}):
        r = _qr_r(np.concatenate([r, full[done:size]]), below)
        factors[size], done = r, size
    return factors


def _window_noise(lay: _Layout, factors: dict[int, np.ndarray], sizes: np.ndarray, per_curve: np.ndarray,
                  top: int) -> float:
    """The least residual variance per degree of freedom (mm^2) of the windows' fits: on each
    window of ``sizes`` ``(W,)`` points (``per_curve`` ``(W, m)`` of each curve) that has a
    triangular factor in ``factors`` (:func:`_windows`), of the highest degree up to ``top``
    that it determines (:meth:`_Layout.determines`) with at most
    :data:`NOISE_PARAMETER_SHARE` of its points as parameters and at least
    :data:`WINDOW_NOISE_DOF` degrees of freedom. Each is the noise and what shape that
    degree leaves there; inf if no window has such a degree."""
    degree = np.zeros(len(sizes), dtype=int)
    for d in range(2, top + 1):
        q = lay.n_params(d)
        degree[lay.determines(d, sizes, per_curve) & (q <= NOISE_PARAMETER_SHARE * sizes)
               & (sizes - q >= WINDOW_NOISE_DOF)] = d
    least = math.inf
    for size, d in zip(sizes.tolist(), degree.tolist()):
        if d and size in factors:
            q, r = lay.n_params(d), factors[size]
            least = min(least, float(r[q:, -1] @ r[q:, -1]) / (size - q))  # R's last column is Q^T z
    return least


def _noise(lay: _Layout, runs: Sequence[PlaneRun], local: np.ndarray, resid: dict[int, np.ndarray],
           d: int, windowed: Callable[[], float]) -> tuple[float, float]:
    """The position noise's variance (mm^2) and correlation length (samples).

    From the residuals of the degree-``d`` fit over all points, if they are a plateau (two
    degrees fewer leave no more than ``1 / ROUGHNESS_PLATEAU^2`` times as much: noise, a
    mesh's facets); residuals that still fall fast are shape the degrees do not reach, and
    the noise is then what the curves' local fits show (:func:`toolkit.curves.local_noise_std`;
    on curves too short for :data:`~toolkit.curves.NOISE_MIN_WINDOWS` of them, which see shape
    too, at most the residuals'), or, where a candidate's window leaves less than a plateau's
    share of that (``windowed()``, :func:`_window_noise`), what it leaves: the local fits then
    see shape too (exact data: their residuals are their truncation, and taken for noise they
    kept exact data from the small windows of high degree that leave them exact). Then at
    least what no smooth curve of a whole run explains with its correlated samples counted
    as fewer (:func:`toolkit.curves.roughness`: a mesh's facets), and at least float64's
    resolution at the curves' coordinates. (The variance then carries the correlation: the
    length returned is 1.)
    """
    lower_d = max(d - 2, 2)
    fit, lower = resid[d], resid[lower_d]
    per_dof = float(fit @ fit) / max(len(lay.z) - lay.n_params(d), 1)
    lower_per_dof = float(lower @ lower) / max(len(lay.z) - lay.n_params(lower_d), 1)
    floor = max(r.resolution for r in runs) ** 2
    if lower_d < d and per_dof < ROUGHNESS_PLATEAU**2 * lower_per_dof:
        noise = np.max(local, axis=1) ** 2
        if min(len(r.s) for r in runs) < NOISE_WINDOW + NOISE_MIN_WINDOWS - 1:
            # too few local windows: they see the curve's shape too, as the residuals do; the
            # highest degree fitted (a pilot's) leaves the least of it
            top = max(resid)
            top_per_dof = float(resid[top] @ resid[top]) / max(len(lay.z) - lay.n_params(top), 1)
            noise = np.minimum(noise, min(per_dof, top_per_dof))
        # (a window's estimate under a plateau's share of the local fits' is not noise alone
        # there: :data:`WINDOW_NOISE_DOF`)
        window = windowed()
        if window < ROUGHNESS_PLATEAU**2 * float(noise.mean()):
            noise = np.minimum(noise, window)
        # ... and at least what no smooth curve of each whole run explains, its correlated
        # samples counted as fewer (a mesh's facets look flat to the local fits)
        rough = np.array([rms**2 * tau for rms, tau in (roughness(r.s, r.w) for r in runs)])
        return max(float(np.mean(np.maximum(noise, rough))), floor), 1.0
    taus = np.array([correlation_length(fit[end - count : end]) for count, end in zip(lay.counts.tolist(), lay.ends)])
    tau = float(taus.sum() / len(taus))  # np.mean's arithmetic
    return max(per_dof, floor), max(tau, 1.0)


class _Candidate(NamedTuple):
    """One degree and window of :func:`_choose`: its estimated risk (the squared errors of
    k1 and k2 summed, 1/mm^2), that estimate's standard error, its variance, and what gives
    its coefficients, variances, predicted biases, their noise's variances and ``R^-1``
    (``details()``, made for the chosen one only)."""

    risk: float
    risk_se: float
    variance: float
    degree: int
    window: int
    details: Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


def _choose(lay: _Layout, runs: tuple[PlaneRun, ...], local: np.ndarray, degree: int | None,
            half_window: float | None, window_noise: bool) -> JointFit:
    n = len(lay.z)
    top = lay.max_degree()
    # A pilot need not leave points to spare: it only predicts the others' bias (on short
    # curves, with none it predicted none, and their errors were six times the reported).
    pilot_top = lay.max_degree(spare=0)
    if degree is not None and degree > top:
        k = len(lay.straying)
        stray = (f" ({k} curve{'s' * (k > 1)} stray{'s' * (k == 1)} from {'their planes' if k > 1 else 'its plane'} "
                 f"and need{'s' * (k == 1)} {lay.points_needed(degree, WINDOW_SPARE_POINTS).max()} points at degree "
                 f"{degree}, for the terms across {'their lines' if k > 1 else 'its line'} too)" if k else "")
        raise ValueError(f"degree {degree}: the curves' {n} points (fewest {lay.counts.min()} on one curve) "
                         f"determine at most degree {top}{stray}")
    # A fit of degree 4 (or less) over all points gives the weights and the start of the others.
    lay.columns(pilot_top)  # the widest columns first: every degree's are a view of them (:meth:`_Layout.columns`)
    base = _gauss_newton(lay, min(4, top), None, steps=DEGREE_STEPS)
    base = _gauss_newton(lay, min(4, top), lay.weights(base, min(4, top)), base, steps=DEGREE_STEPS)
    weights = lay.weights(base, min(4, top))
    degrees = (degree,) if degree is not None else tuple(d for d in DEGREES if d <= top)
    noise_degree = max([d for d in range(2, top + 1) if lay.n_params(d) <= NOISE_PARAMETER_SHARE * n] or [2])
    # Every fit is linear in the lift about the base fit's quadratic part: the degrees'
    # quadratic parts differ by one degree's bias and noise, whose square the lift's small
    # curvature makes negligible (the chosen fit is then refined exactly, the Gauss-Newton steps after the choice).
    # So every candidate is a linear least-squares fit of one weighted design on a window's
    # rows, its columns in degree order (:meth:`_Layout.columns`), and one triangular factor
    # per window (:func:`_windows`) gives all of them: with ``R`` the factor's degree-``d``
    # block and ``g`` a gradient (of k1, k2, or of the slopes), the coefficients are
    # ``R^-1 Q^T z``, the noise variance ``|g R^-1|^2`` per unit noise, and the bias the
    # pilot's heights refitted (``R^-1 Q^T`` of its further columns) less the pilot's.
    height, lift_jac = lay.evaluate(base, 2)
    offset = height - lay.columns(2)[:, :3] @ base[:3] - lift_jac @ base[3:6]
    sw = np.sqrt(weights)
    design = lay.linearised(pilot_top, lift_jac)
    design *= sw[:, None]
    target = (lay.z - offset) * sw

    if half_window is not None:
        radii = np.array([float(half_window)])
    else:
        radii = lay.rho / WINDOW_RATIO ** np.arange(WINDOWS)
    # Windows are the points within a radius: prefixes of the points ordered by radius.
    order = np.argsort(lay.radius, kind="stable")
    sizes = np.searchsorted(lay.radius[order], radii * (1.0 + 1e-12), side="right")
    seen = np.cumsum(lay.curve[order][:, None] == np.arange(lay.n_curves), axis=0)
    per_curve = np.vstack([np.zeros(lay.n_curves, dtype=int), seen])[sizes]
    # the windows that hold enough points of every curve for each degree
    usable = {d: lay.determines(d, sizes, per_curve) for d in degrees}
    factors = _windows(design, target, order, sizes[np.logical_or.reduce([np.zeros(len(sizes), bool), *usable.values()])])

    # Every degree's fit over all points (coefficients in degree order): the candidates',
    # the pilots' and the noise's; their (k1, k2) and the gradients of (k1, k2) and of the
    # slopes by them.
    whole = factors[n]
    fits, ks_whole, grads, resid = {}, {}, {}, {}
    fitted_degrees = sorted(set(degrees) | {min(d + PILOT_EXTRA_DEGREE, pilot_top) for d in degrees}
                            | {noise_degree, max(noise_degree - 2, 2)})
    noise_fits = {noise_degree, max(noise_degree - 2, 2), fitted_degrees[-1]}  # the residuals _noise reads
    for d in fitted_degrees:
        q = lay.n_params(d)
        fits[d] = _solve_upper(whole[:q, :q], whole[:q, -1])
        ks_whole[d], grads[d] = _principal_gradient(fits[d], lay.rho)  # (k1, k2); (4, q): by k1, k2, zx, zy
        if d in noise_fits:
            resid[d] = target - design[:, :q] @ fits[d]
    sigma2, tau = _noise(lay, runs, local, resid, noise_degree,
                         lambda: _window_noise(lay, factors, sizes, per_curve, pilot_top) if window_noise else math.inf)
    var_scale = sigma2 * tau

    # Each degree's candidates on its windows: the coefficients (W, q), R^-1 Q^T z; the
    # pilot's heights refitted: its coefficients of this degree's columns plus the fit of its
    # further columns (R^-1 Q^T times them) scaled by its further coefficients; and g R^-1
    # (W, q, 4), the map from the window's noise to (k1, k2, zx, zy), per unit noise.
    # R^-1 is one inverse per window (``dtrtri``), of the factor of the highest degree the
    # window holds: an upper triangle's leading block inverts to its inverse's leading block,
    # so every lower degree's is a view of it, and each degree's solves on all its windows
    # are two batched products. (Triangular solves window by window and degree by degree,
    # two dozen LAPACK calls, cost more in numpy's cost per call; a batched np.linalg.solve
    # factorises each triangle again. The results agree to round-off, 4e-14 of k.)
    inverses = {}
    # (the windows' sizes and each degree's usable ones as Python lists: numpy's cost per call
    # on one element was most of this bookkeeping)
    window_sizes, held_by = sizes.tolist(), {d: usable[d].tolist() for d in degrees}
    for w, size in enumerate(window_sizes):
        held = [d for d in degrees if held_by[d][w]]
        if held:
            q = lay.n_params(max(held))
            inverses[w] = _inverse_upper(factors[size][:q, :q])
    solved = {}
    for d in degrees:
        on = [w for w, held in enumerate(held_by[d]) if held]  # its windows
        if not on:
            continue
        q, pil = lay.n_params(d), min(d + PILOT_EXTRA_DEGREE, pilot_top)
        qp = lay.n_params(pil)
        # (np.array, not np.stack: the same array without its cost per call)
        r = np.array([factors[window_sizes[w]][:q] for w in on])  # (W, q, cols) upper trapezoidal
        inverse = np.array([inverses[w][:q, :q] for w in on])  # (W, q, q)
        rhs = np.concatenate([r[:, :, -1:], r[:, :, q:qp] @ fits[pil][q:qp, None]], axis=2)
        fitted = inverse @ rhs
        root = np.transpose(inverse, (0, 2, 1)) @ grads[d].T
        solved[d] = (r, fitted[..., 0], fits[pil][None, :q] + fitted[..., 1], root, inverse)
    # (k1, k2) of the candidates, of the refitted pilots and of the pilot, of every degree in
    # one call (numpy's cost per call is most of it; the curvatures read the first six
    # coefficients only): a (2 W + 1, 2) block per degree
    rows = [x[:, :6] for d, (_, coef, refitted, _, _) in solved.items()
            for x in (coef, refitted, fits[min(d + PILOT_EXTRA_DEGREE, pilot_top)][None])]
    every = _principal(np.concatenate(rows), lay.rho) if rows else None
    ends = list(itertools.accumulate(len(x) for x in rows))[2::3]  # each degree's block ends there
    ks = [every[start:end] for start, end in zip([0, *ends[:-1]], ends)]

    # Each degree's variances and predicted biases on its windows, of (k1, k2) and of the
    # slopes ((W, 4) each), gathered over all degrees for the risk arithmetic below (one
    # numpy call for each step, not one per degree).
    spreads, biases, bias_spreads = [], [], []
    for (d, (r, coef, refitted, root, _)), ks_d in zip(solved.items(), ks):
        q, grad = lay.n_params(d), grads[d]
        pil = min(d + PILOT_EXTRA_DEGREE, pilot_top)
        qp = lay.n_params(pil)
        n_w = len(coef)
        spreads.append(var_scale * (root * root).sum(axis=1))
        if pil > d:
            biases.append(np.concatenate([ks_d[n_w : 2 * n_w] - ks_d[2 * n_w :],
                                          (refitted[:, 1:3] - fits[pil][1:3]) / lay.rho], axis=1))
            # The noise in those biases, through the pilot's fit over all points: the map from
            # the heights to the refitted pilot's (k1, k2, zx, zy) less the pilot's, times the
            # pilot's pseudo-inverse (R_pil^-1 Q_pil^T), whose squared norm is |. R_pil^-1|^2.
            lin = np.empty((n_w, 4, qp))
            lin[:, :, :q] = grad[None] - grads[pil][None, :, :q]
            lin[:, :, q:] = np.transpose(root, (0, 2, 1)) @ r[:, :, q:qp] - grads[pil][None, :, q:]
            noise = _solve_upper(whole[:qp, :qp], lin.reshape(-1, qp).T, transposed=True)  # (qp, 4 W)
            bias_spreads.append(var_scale * (noise * noise).sum(axis=0).reshape(n_w, 4))
        else:
            biases.append(np.zeros((n_w, 4)))
            bias_spreads.append(np.zeros((n_w, 4)))

    tilt = None
    pool: list[_Candidate] = []
    count = 0
    first_bias: dict[int, np.ndarray] = {}  # each degree's squared bias on the first window (all points unless forced)
    if solved:
        spread, predicted, bias_spread = np.concatenate(spreads), np.concatenate(biases), np.concatenate(bias_spreads)
        var, slope_var = spread[:, :2], spread[:, 2:]
        bias, slope_bias = predicted[:, :2], predicted[:, 2:]
        bias_var, slope_bias_var = bias_spread[:, :2], bias_spread[:, 2:]
        # The squared predicted bias less its noise's variance is an unbiased estimate of
        # the squared bias. (Adding that variance instead, as the per-curve fits do, takes a
        # fit over all points for worse than it is: its bias is predicted from the same noisy
        # points as the pilot's, and it lost to fixed degrees and windows at every noise.)
        squared_bias = np.maximum(bias**2 - bias_var, 0.0)
        risk = (squared_bias + var).sum(axis=1)
        # ... and that estimate's own standard error (of the squared predicted bias)
        risk_se = np.sqrt((2.0 * bias_var**2 + 4.0 * squared_bias * bias_var).sum(axis=1))
        # The normal is chosen on its own, by the same rule on the slopes at p (a curvature's
        # best window is often too small for a slope: the per-curve fits choose apart too).
        slope_risk = (np.maximum(slope_bias**2 - slope_bias_var, 0.0) + slope_var).sum(axis=1)
        total_var = var.sum(axis=1)
        k = np.concatenate([ks_d[: len(c[1])] for c, ks_d in zip(solved.values(), ks)])
        finite = np.isfinite(k).all(axis=1) & np.isfinite(risk)
        # the candidates in degree and window order (the choice below takes the first of equals)
        risks, risk_ses, total_vars = risk.tolist(), risk_se.tolist(), total_var.tolist()
        for d, (_, coef, _, _, inverse) in solved.items():
            n_w = len(coef)
            if usable[d][0]:
                first_bias[d] = squared_bias[count]
            windows = usable[d].nonzero()[0].tolist()
            for j in finite[count : count + n_w].nonzero()[0].tolist():
                c = count + j
                pool.append(_Candidate(risks[c], risk_ses[c], total_vars[c], d, windows[j],
                                       lambda inverse=inverse, coef=coef, j=j, c=c, v=var, e=bias, ev=bias_var:
                                       (coef[j], v[c], e[c], ev[c], inverse[j])))
            count += n_w
        # the normal's: the first of the least slope risk, in the same order
        slopes = np.concatenate([coef[:, 1:3] for _, coef, _, _, _ in solved.values()])
        slope_risk[~(np.isfinite(slopes).all(axis=1) & np.isfinite(slope_risk))] = np.inf
        j = int(np.argmin(slope_risk))
        if np.isfinite(slope_risk[j]):
            tilt = (slope_risk[j], slopes[j] / lay.rho, slope_var[j], slope_bias[j])
    if degree is None:
        extra = _extrapolated(lay, factors, int(sizes[0]), per_curve[0], fits, ks_whole, grads, first_bias,
                              var_scale, top)
        if extra is not None:
            count += 1
            pool.append(extra)
    if not pool:
        if half_window is not None:
            raise ValueError(f"half_window {half_window:g} mm leaves a curve fewer than "
                             f"{(degree or 2) + 1 + WINDOW_SPARE_POINTS} points about the reference point")
        if degree is not None:  # the points determine it (max_degree) but leave no window its points to spare
            raise ValueError(f"degree {degree}: no window of the joint fit holds its {lay.n_params(degree)} parameters "
                             f"and {WINDOW_SPARE_POINTS} points to spare in all (the curves have {n}) and per curve "
                             f"{lay.points_needed(degree, WINDOW_SPARE_POINTS).tolist()} (they have "
                             f"{lay.counts.tolist()}); force a lower degree")
        raise ValueError("no degree and window of the joint fit hold enough points of every curve")
    # The one-standard-error rule: of the candidates whose estimated risk is within RISK_SE
    # standard errors (of that estimate) of the least, the one of least variance. The least
    # estimated risk alone often belongs to a candidate whose bias the noise happens to hide
    # (at 0.05 mm noise its 90th-percentile error was twice a jet's).
    least = min(pool, key=lambda c: c.risk)
    chosen = min((c for c in pool if c.risk <= least.risk + RISK_SE * least.risk_se), key=lambda c: c.variance)
    d, w = chosen.degree, chosen.window
    b, var, bias, bias_var, inverse = chosen.details()  # the coefficients' covariance per unit noise is R^-1 R^-T
    # Gauss-Newton steps of the exact model (the lift no longer linearised) on the window
    b = _gauss_newton(lay, d, weights * (lay.radius <= radii[w] * (1.0 + 1e-12)), b, steps=DEGREE_STEPS)
    return _result(lay, runs, d, radii[w], int(sizes[w]), b, var, bias, bias_var, tilt[1:], inverse, var_scale,
                   sigma2, tau, count)


def _extrapolated(lay: _Layout, factors: dict[int, np.ndarray], size: int, per_curve: np.ndarray, fits: dict,
                  ks: dict, grads: dict, first_bias: dict[int, np.ndarray], var_scale: float,
                  top: int) -> _Candidate | None:
    """The candidate of the highest pilot's degree on the first window (all points, or the
    forced one: ``size`` points, ``per_curve`` ``(m,)`` of each curve; ``factors`` the
    windows' triangular factors, :func:`_windows`), whose bias no higher pilot predicts:
    extrapolated from the two degrees below it there (``first_bias``: each candidate
    degree's squared bias on that window), whose squared biases fall by a factor per two
    degrees (about ``(k rho)^4`` on a smooth surface), ``b_d^2 = b_(d-2)^4 / b_(d-4)^2``.
    None unless that degree is fitted, the window's points determine it with points to
    spare (:func:`_determined`), and both lower degrees are candidates there.

    Where the windows cannot shrink (short curves), it is what removes the highest
    candidate's bias from exact data; with noise, its variance (the largest) rules it out.
    """
    d = max(fits)
    lower, lowest = d - PILOT_EXTRA_DEGREE, d - 2 * PILOT_EXTRA_DEGREE
    if d > top or d in first_bias or lower not in first_bias or lowest not in first_bias:
        return None
    if not _determined(lay, d, size, per_curve):
        return None
    q = lay.n_params(d)
    rr = factors[size][:q, :q]
    if size < len(lay.z):
        # A forced window: the candidate is the fit on it that the result says it is, its
        # coefficients, factor and variance. (Fitted over all points and refined on the
        # window, it reported the variance of all points: up to 4 times too small a std.)
        coef = _solve_upper(rr, factors[size][:q, -1])
        k, grad = _principal_gradient(coef, lay.rho)
    else:
        coef, k, grad = fits[d], ks[d], grads[d]
    root = _solve_upper(rr, grad.T, transposed=True)  # (q, 4): g R^-1, transposed
    var = var_scale * (root[:, :2] ** 2).sum(axis=0)
    b2, b4 = first_bias[lower], first_bias[lowest]
    squared_bias = np.where(b4 > 0, b2 * b2 / np.where(b4 > 0, b4, 1.0), b2)
    if not all(map(math.isfinite, [*k, *var.tolist()])):
        return None
    # no standard error of that extrapolation: it competes on its estimated risk alone
    # (and no noise variance of its bias: its reported std counts no unresolved bias,
    # :data:`UNRESOLVED_BIAS`)
    return _Candidate(float((squared_bias + var).sum()), 0.0, float(var.sum()), d, 0,
                      lambda: (coef, var, np.sqrt(squared_bias), np.zeros(2), _inverse_upper(rr)))


def _determined(lay: _Layout, d: int, size: int, per_curve: np.ndarray) -> bool:
    """Whether a window of ``size`` points, ``per_curve`` ``(m,)`` of each curve, determines
    a fit of degree ``d``: always over all points (:meth:`_Layout.max_degree` decided that);
    on a forced window by the windows' rule (:meth:`_Layout.determines`).

    A fit on fewer points than its parameters is underdetermined: its triangular factor is
    singular to working precision, not exactly (``dgels`` does not refuse it), and round-off
    chooses its null space. (Straying curves of 21 points, three more columns per order:
    degree 8's 42 parameters on a forced window's 34 points moved k2 by 25 % under a change
    of round-off, reported 0.83 1/mm at a std of 6e-5 where the surface's is 0.032.)
    """
    return size >= len(lay.z) or bool(lay.determines(d, np.array(size), per_curve))


def _eig2(first: np.ndarray, second: np.ndarray) -> tuple[list[float], np.ndarray]:
    """The real parts of the eigenvalues (two floats) and eigenvectors ``(2, 2)`` (columns)
    of ``first^-1 second``, both ``(2, 2)``: ``np.linalg.eig(np.linalg.solve(first,
    second))``, by the same LAPACK routines (``dgesv``, ``dgeev``; the same numbers, their
    conventions and errors) called directly, without numpy's cost per call (five times
    theirs on a 2x2). Of a complex pair, ``dgeev`` packs the real part in the first column,
    which is the one the larger real part picks (equal: the first)."""
    _, _, shape, info = lapack.dgesv(first, second)
    if info > 0:
        raise np.linalg.LinAlgError("Singular matrix")
    if not np.isfinite(shape).all():
        raise np.linalg.LinAlgError("Array must not contain infs or NaNs")
    vals, _, _, vecs, info = lapack.dgeev(shape, compute_vl=0, compute_vr=1)
    if info > 0:
        raise np.linalg.LinAlgError("Eigenvalues did not converge")
    return vals.tolist(), vecs


def _result(lay: _Layout, runs, d, radius, n_used, b, var, bias, bias_var, tilt, inverse, var_scale, sigma2, tau,
            count) -> JointFit:
    rho = lay.rho
    b1, b2, b3, b4, b5 = b[1:6].tolist()  # scalars as Python floats: numpy's cost per call is most of theirs
    zx, zy = b1 / rho, b2 / rho
    e1, e2, nz = lay.axes.T
    xu, yu = e1 + zx * nz, e2 + zy * nz  # surface tangents along x and y at p
    first = np.array([[1 + zx * zx, zx * zy], [zx * zy, 1 + zy * zy]])
    second = np.array([[2 * b3, b4], [b4, 2 * b5]]) / rho**2 / math.sqrt(1 + zx * zx + zy * zy)
    vals, vecs = _eig2(first, second)
    top = int(vals[1] > vals[0])  # the first of equal ones, as np.argmax (eig refuses NaN)
    # the normal of the fit chosen for the slopes (``tilt``: its slopes, their variances and
    # predicted biases); the principal directions of the one chosen for the curvatures, in
    # that normal's tangent plane
    slopes, slope_var, slope_bias = tilt
    normal = unit(lay.axes @ np.array([-slopes[0], -slopes[1], 1.0]))
    d1 = unit(vecs[0, top] * xu + vecs[1, top] * yu)
    d1 = unit(d1 - normal * (d1 @ normal))
    (k1, k2), grad = _principal_gradient(b, rho)
    cov = var_scale * (inverse @ inverse.T)  # of the coefficients: R^-1 R^-T
    diff = grad[0] - grad[1]
    # every curve's at once (a curve at a time cost three times numpy's calls per curve)
    u = lay.u
    tangents = u[:, :1] * xu + u[:, 1:] * yu
    tangents -= (tangents @ normal)[:, None] * normal
    tangents /= np.sqrt((tangents * tangents).sum(axis=1, keepdims=True))
    kn = ((u @ second) * u).sum(axis=1) / ((u @ first) * u).sum(axis=1)
    # (the reported stds in Python floats: numpy's cost per call on scalars was most of theirs)
    (v1, v2), (bias1, bias2), (bv1, bv2) = var.tolist(), bias.tolist(), bias_var.tolist()
    return JointFit(
        k1=float(k1), k2=float(k2), d1=d1, normal=normal,
        k1_std=math.sqrt(v1 + max(bias1**2, UNRESOLVED_BIAS**2 * bv1)),
        k2_std=math.sqrt(v2 + max(bias2**2, UNRESOLVED_BIAS**2 * bv2)),
        diff_std=float(np.sqrt(max(diff @ cov @ diff, 0.0))),
        normal_std=float(np.sqrt(slope_var.sum() + slope_bias @ slope_bias)),
        degree=int(d), half_window=float(radius), n_used=n_used,
        noise_std=float(np.sqrt(sigma2)), noise_correlation=float(max(tau, 1.0)),
        tangents=tangents, normal_curvatures=kn, runs=runs,
        height=float(b[0]), height_std=float(np.sqrt(max(cov[0, 0], 0.0))), candidates=count,
    )
