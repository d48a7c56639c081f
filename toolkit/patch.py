"""Monge patches in the Darboux frame, fitted to data curves (Sections 3.1.1 and 3.2).

In the Darboux frame at ``p`` the patch is (3.1)

    z(x, y) = (k1 x^2 + k2 y^2) / 2 + sum_{3 <= i + j <= d} a_ij x^i y^j,

with ``k1, k2`` from the curvature estimate. The free coefficients are fitted by least
squares (3.4), optionally regularised by the total absolute Gaussian curvature (TAGC, 3.6)
over the convex hull of the curves' projections, discretised on a grid of spacing ``h``
(3.7): ``min f(a) + lambda n g(a)`` (3.8).

Internally the free coefficients are those of the scaled coordinates ``(x, y) / rho``
(``rho`` the data radius), so the least-squares system stays well conditioned from
micrometre to metre patches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property, lru_cache
from time import perf_counter
from typing import Literal, Sequence

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from .curves import DataCurve, as_curves
from .estimate import CurvatureEstimate
from .geometry import as_points, falling_factorial, to_global, to_local
from .tolerances import TOL

PatchMethod = Literal["fast", "thesis", "powell"]

#: Default number of TAGC grid points over the patch domain.
DEFAULT_GRID_POINTS = 1500
#: Default iteration cap of the regularised fit's minimiser.
DEFAULT_MAX_ITER = 2000
#: Default relative tolerance on the objective (see :func:`fit_patch`).
DEFAULT_TOL = 1e-7
#: Fractions at which artificial points are interpolated between neighbouring curve branches.
ARTIFICIAL_FRACTIONS = (0.25, 0.5, 0.75)
#: Most TAGC grid points a fit accepts (about 0.4 GB of working arrays at degree 4).
MAX_GRID_POINTS = 5_000_000
#: Steepest slope ``|grad z|`` a regularised patch may reach on its grid. Beyond it the fit
#: has run away: a steep enough patch has as small a TAGC as one likes, and where the curves
#: leave coefficients (nearly) undetermined a high-degree fit can follow that to slopes of 1e4.
RUNAWAY_SLOPE = 100.0
#: Singular values of the scaled least-squares system (3.4) below this fraction of the largest
#: count as zero, and the fit takes the minimum-norm solution along them. Exact normal sections
#: leave (d - 1)(d - 2) / 2 directions that only rounding and the estimate's frame error fix
#: (at degree 4, conditions 2e7 to 1e16 over 144 layouts of 9-41 points): numpy's default
#: cut-off (about 1e-14) kept them, put the plain patch some 1e6 mm off between the curves,
#: and started the regularised fit from there, which ran away on most such layouts. Planes
#: tilted by 1 deg give conditions of 2e4 to 7e6, noise of 1e-5 mm 2e5 to 4e6.
RCOND = 1e-7
#: Line-search tolerance (``xtol``) of the Powell baseline: scipy's default. Tighter ones cost
#: Powell up to twice the time for gaps to the minimum of the same size, about 1e-6
#: (``benchmarks/bench_patch.py``).
POWELL_XTOL = 1e-4


def monomials(degree: int) -> list[tuple[int, int]]:
    """Exponents ``(i, j)`` of the free coefficients, ``3 <= i + j <= degree``.

    Ordered by total degree, then by decreasing power of ``x``: ``a30, a21, ..., a04``.
    """
    return [(k - j, j) for k in range(3, degree + 1) for j in range(k + 1)]


#: Derivative orders ``(d/dx, d/dy)`` of ``z`` that the TAGC term needs.
DERIVATIVES = ((1, 0), (0, 1), (2, 0), (0, 2), (1, 1))


def _powers(degree: int, x: np.ndarray, y: np.ndarray, rho: float) -> np.ndarray:
    """Scaled monomials ``(x/rho)^i (y/rho)^j`` of total degree ``<= degree`` at ``m``
    points, in the order of :func:`_low_monomials` ``(degree + 1)``: ``(K, m)``."""
    u, v = x / rho, y / rho
    out = np.empty(((degree + 1) * (degree + 2) // 2, len(x)))
    out[0] = 1.0
    start = 1  # of the block of total degree k, which follows the k entries of degree k - 1
    for k in range(1, degree + 1):
        np.multiply(out[start - k:start], u, out=out[start:start + k])  # (i, j) x
        np.multiply(out[start - 1], v, out=out[start + k])  # (0, k - 1) y
        start += k + 1
    return out


#: Number of monomials of total degree < 3 (the fixed part of (3.1)), which :func:`_basis` skips.
_FIXED_MONOMIALS = 6


def _basis(degree: int, x: np.ndarray, y: np.ndarray, rho: float) -> np.ndarray:
    """Scaled monomials of :func:`monomials` ``(degree)`` at ``m`` points: ``(m, nb)``."""
    return _powers(degree, x, y, rho)[_FIXED_MONOMIALS:].T


#: Pairs ``(d, e)`` of :data:`DERIVATIVES` whose second derivative of ``|K| sqrt(w)`` is not 0.
_HESSIAN_PAIRS = ((0, 0), (1, 1), (0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (1, 3), (1, 4), (2, 3), (4, 4))


def _low_monomials(degree: int) -> list[tuple[int, int]]:
    """Exponents of all monomials of total degree ``< degree``, ordered by total degree."""
    return [(k - j, j) for k in range(degree) for j in range(k + 1)]


@lru_cache(maxsize=None)
def _derivative_lift(degree: int) -> np.ndarray:
    """``(5, K, nb)``: coefficients of the derivatives (:data:`DERIVATIVES`) of the free
    monomials on the monomials of degree ``< degree``, for ``rho = 1``."""
    low, exps = _low_monomials(degree), monomials(degree)
    index = {e: n for n, e in enumerate(low)}
    lift = np.zeros((len(DERIVATIVES), len(low), len(exps)))
    for d, (di, dj) in enumerate(DERIVATIVES):
        for col, (i, j) in enumerate(exps):
            if i >= di and j >= dj:
                lift[d, index[(i - di, j - dj)], col] = falling_factorial(i, di) * falling_factorial(j, dj)
    lift.flags.writeable = False
    return lift


@lru_cache(maxsize=None)
def _hessian_layout(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index arrays that assemble the TAGC Hessian from grid moments.

    Returns ``first, second`` (M,): each monomial of degree ``< 2 degree - 1`` as the product
    of monomials ``first`` and ``second`` of degree ``< degree``; and ``pair_index``
    ``(5 K, 5 K)``: entry ``(k, l)`` of block ``(d, e)`` of the Hessian's middle factor is
    element ``pair * M + m`` of the moments, ``pair`` the position of ``(d, e)`` in
    :data:`_HESSIAN_PAIRS` (one past the end for pairs with zero weight) and ``m`` the
    monomial ``low[k] * low[l]``.
    """
    low, wide = _low_monomials(degree), _low_monomials(2 * degree - 1)
    at_low, at_wide = {e: n for n, e in enumerate(low)}, {e: n for n, e in enumerate(wide)}
    top = degree - 1
    first = [(top, 0) if i >= top else (i, min(j, top - i)) for i, j in wide]
    second = [(i - f[0], j - f[1]) for (i, j), f in zip(wide, first)]
    pair = np.full((len(DERIVATIVES),) * 2, len(_HESSIAN_PAIRS))
    for n, (d, e) in enumerate(_HESSIAN_PAIRS):
        pair[d, e] = pair[e, d] = n
    product = np.array([[at_wide[(i + k, j + l)] for k, l in low] for i, j in low])
    pair_index = pair[:, None, :, None] * len(wide) + product[None, :, None, :]
    side = len(DERIVATIVES) * len(low)
    layout = (np.array([at_low[f] for f in first]), np.array([at_low[s] for s in second]),
              pair_index.reshape(side, side))
    for array in layout:
        array.flags.writeable = False
    return layout


@dataclass(frozen=True)
class _Tagc:
    """The TAGC term (3.7) on a fixed grid, with its gradient and Hessian in the scaled coefficients.

    The five derivatives ``z_x, z_y, z_xx, z_yy, z_xy`` (:data:`DERIVATIVES`) of a degree-d
    patch are polynomials of degree ``< d``; their coefficients on the scaled monomials of
    degree ``< d`` are linear in ``b`` (``coef = fixed + lift @ b``), and one product with
    the grid's monomial table ``table`` evaluates all five at every grid point. The Hessian
    needs grid sums of products of two such monomials: the grid moments of the monomials of
    degree ``< 2 d - 1``, one product for all of them.
    """

    table: np.ndarray  # (K, m): scaled monomials of degree < d at the grid points
    lift: np.ndarray  # (5 K, nb)
    fixed: np.ndarray  # (5, K): the k1, k2 part
    weight: float  # h^2
    degree: int

    @classmethod
    def on_grid(cls, degree: int, grid: np.ndarray, rho: float, k1: float, k2: float, weight: float) -> "_Tagc":
        low = _low_monomials(degree)
        table = _powers(degree - 1, grid[:, 0], grid[:, 1], rho)
        scale = np.array([rho ** -(di + dj) for di, dj in DERIVATIVES])
        lift = _derivative_lift(degree) * scale[:, None, None]
        fixed = np.zeros((len(DERIVATIVES), len(low)))
        fixed[0, low.index((1, 0))] = k1 * rho
        fixed[1, low.index((0, 1))] = k2 * rho
        fixed[2, 0] = k1
        fixed[3, 0] = k2
        return cls(table, lift.reshape(-1, lift.shape[2]), fixed, weight, degree)

    def parts(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The derivatives ``(5, m)`` (:data:`DERIVATIVES`) at the grid points,
        ``K (1 + |grad z|^2)^2`` and ``w = 1 + |grad z|^2`` (m,)."""
        coef = self.fixed + (self.lift @ b).reshape(self.fixed.shape)
        d = coef @ self.table
        num = d[2] * d[3]
        num -= d[4] * d[4]
        w = d[0] * d[0]
        w += d[1] * d[1]
        w += 1.0
        return d, num, w

    def value(self, b: np.ndarray, signs: np.ndarray | None = None) -> float:
        _, num, w = self.parts(b)
        if signs is None:
            np.abs(num, out=num)
        else:
            num *= signs
        w_root = np.sqrt(w)
        w_root *= w
        num /= w_root
        return self.weight * float(num.sum())

    def evaluate(self, b: np.ndarray, signs: np.ndarray | None = None) -> tuple[float, tuple]:
        """``g`` (with ``signs`` given, ``g_bar``: ``|K|`` -> ``delta K``) and what its
        gradient needs (see :meth:`gradient`)."""
        d, num, w = self.parts(b)
        w_root = np.sqrt(w)
        w_root *= w
        coef_num = (np.sign(num) if signs is None else signs) / w_root
        term = coef_num * num  # |K| sqrt(1 + |grad z|^2) per grid point
        return self.weight * float(term.sum()), (d, w, coef_num, term)

    def gradient(self, state: tuple) -> np.ndarray:
        """Gradient ``(nb,)`` of the function :meth:`evaluate` returned ``state`` for (once:
        it reuses the state's arrays)."""
        d, w, coef_num, term = state
        # Per grid point, the derivatives of |K| sqrt(w) = delta num w^(-3/2) by z_x, z_y,
        # z_yy, z_xx, z_xy are -3 term / w (z_x, z_y) and coef_num (z_xx, z_yy, -2 z_xy);
        # _chain_lift holds the constants and pairs each row with its derivative's lift.
        d[:2] *= term / w
        d[2:] *= coef_num
        return (d @ self.table.T).ravel() @ self._chain_lift

    @cached_property
    def _chain_lift(self) -> np.ndarray:
        blocks = self.lift.reshape(len(DERIVATIVES), len(self.table), -1)
        factors = np.array([-3.0, -3.0, 1.0, 1.0, -2.0])[:, None, None]
        return self.weight * (factors * blocks[[0, 1, 3, 2, 4]]).reshape(self.lift.shape)

    def value_grad(self, b: np.ndarray, signs: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """``g`` and its gradient; with ``signs`` given, of ``g_bar`` (``|K|`` -> ``delta K``)."""
        value, state = self.evaluate(b, signs)
        return value, self.gradient(state)

    def hessian(self, b: np.ndarray, subset: np.ndarray | None = None) -> np.ndarray:
        """Hessian ``(nb, nb)`` of ``g_bar`` with the signs of ``K`` at ``b`` (that of ``g``
        wherever no grid ``K`` changes sign); with ``subset`` (indices of grid points),
        estimated from those points alone (the weight scaled to the whole grid)."""
        if subset is not None:
            scale = self.table.shape[1] / len(subset)
            return replace(self, table=self.table[:, subset], weight=self.weight * scale).hessian(b)
        d, num, w = self.parts(b)
        q = 1.0 / w
        a = np.copysign(q * np.sqrt(q), num)  # delta / w^(3/2)
        aq = a * q
        anq = aq * num
        # Second derivatives of delta K sqrt(w) (see gradient) in _HESSIAN_PAIRS order:
        # (z_x, z_x), (z_y, z_y): anq (15 q z^2 - 3); (z_x, z_y): 15 anq q z_x z_y;
        # (z_x or z_y, z_yy, z_xx, z_xy): aq z (-3 z_xx, -3 z_yy, 6 z_xy); (z_xx, z_yy): a;
        # (z_xy, z_xy): -2 a.
        weights = np.empty((len(_HESSIAN_PAIRS), len(w)))
        slope = d[:2] * (15.0 * anq * q)
        np.multiply(slope, d[:2], out=weights[:2])
        weights[:2] -= 3.0 * anq
        np.multiply(slope[0], d[1], out=weights[2])
        second = d[[3, 2, 4]] * np.array([-3.0, -3.0, 6.0])[:, None]
        np.multiply((aq * d[:2])[:, None, :], second[None], out=weights[3:9].reshape(2, 3, -1))
        weights[9] = a
        np.multiply(a, -2.0, out=weights[10])
        first, second, pair_index = _hessian_layout(self.degree)
        square = self.table[first] * self.table[second]
        moments = np.vstack([weights @ square.T, np.zeros(len(square))])
        middle = moments.ravel()[pair_index]
        return self.weight * (self.lift.T @ middle @ self.lift)

    def signs(self, b: np.ndarray) -> np.ndarray:
        _, num, _ = self.parts(b)
        return np.where(num >= 0.0, 1.0, -1.0)


@dataclass(frozen=True)
class MongePatch:
    """A fitted Monge patch ``z(x, y)`` in the Darboux frame at the reference point.

    Attributes
    ----------
    k1, k2 : float
        The fixed principal curvatures, 1/mm (``a20 = k1/2``, ``a02 = k2/2``).
    degree : int
        Polynomial degree ``d``.
    exponents : list of (int, int)
        Exponents of the free coefficients, see :func:`monomials`.
    free_coefficients : (nb,) float
        ``a_ij`` for ``exponents``, in mm^(1 - i - j).
    frame : (4, 4) float
        Darboux frame -> world transform (columns ``d1, d2, normal``, origin ``p``), mm.
    domain : (k, 2) float
        Convex hull of the curves' projections on the tangent plane, mm (counter-clockwise).
    grid : (m, 2) float
        TAGC grid points inside ``domain``, mm.
    grid_spacing : float
        Grid spacing ``h``, mm.
    tagc_weight : float
        The multiplier ``lambda`` of (3.8).
    method : str
        Minimiser used: ``"lstsq"`` (plain fit), ``"fast"``, ``"thesis"`` or ``"powell"``.
    objective : float
        Final value of ``f(a) + lambda n g(a)``, mm^2.
    iterations : int
        Iterations of the minimiser (0 for the plain fit).
    evaluations : int
        Evaluations of the objective (with or without its gradient) by the minimiser.
    converged : bool
        Whether the minimiser met its tolerance.
    condition : float
        Condition number of the scaled least-squares system (3.4).
    rank : int
        Numerical rank of that system, at the cut-off :data:`RCOND` (less than
        ``len(exponents)`` when the curves leave coefficients undetermined, as exact normal
        sections do; the plain fit then takes the minimum-norm solution).
    n_points : int
        Number of data points fitted.
    timing : dict of str to float
        Wall-clock seconds of the fit's stages: ``"setup"`` (frame, hull, plain fit, grid),
        ``"start"`` (the regularised fit's start) and ``"minimise"`` (the minimiser).
    """

    k1: float
    k2: float
    degree: int
    exponents: list[tuple[int, int]]
    free_coefficients: np.ndarray
    frame: np.ndarray
    domain: np.ndarray
    grid: np.ndarray
    grid_spacing: float
    tagc_weight: float
    method: str
    objective: float
    iterations: int
    evaluations: int
    converged: bool
    condition: float
    rank: int
    n_points: int
    timing: dict[str, float]
    _tagc: _Tagc = field(repr=False)
    _scaled: np.ndarray = field(repr=False)

    @property
    def coefficients(self) -> dict[tuple[int, int], float]:
        """All coefficients ``{(i, j): a_ij}``, including ``a20 = k1/2`` and ``a02 = k2/2``."""
        out = {(2, 0): 0.5 * self.k1, (1, 1): 0.0, (0, 2): 0.5 * self.k2}
        out.update({e: float(a) for e, a in zip(self.exponents, self.free_coefficients)})
        return out

    @property
    def tagc(self) -> float:
        """Total absolute Gaussian curvature (3.6) over the domain, by (3.7) on ``grid``."""
        return self._tagc.value(self._scaled)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``z(x, y)`` in the Darboux frame; arrays of any matching shape, mm -> mm."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        flat = _basis(self.degree, x.ravel(), y.ravel(), self._rho) @ self._scaled
        quad = 0.5 * (self.k1 * x * x + self.k2 * y * y)
        return quad + flat.reshape(x.shape)

    def gaussian_curvature(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Gaussian curvature ``K(x, y)`` of the patch, 1/mm^2 (same shapes as ``x``, ``y``)."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        xy = np.column_stack([x.ravel(), y.ravel()])
        t = _Tagc.on_grid(self.degree, xy, self._rho, self.k1, self.k2, 1.0)
        _, num, w = t.parts(self._scaled)
        return (num / w**2).reshape(x.shape)

    @property
    def _rho(self) -> float:
        return float(np.max(np.abs(self.domain)))

    def to_frame(self, points: np.ndarray) -> np.ndarray:
        """World points ``(n, 3)`` mm -> Darboux-frame coordinates ``(n, 3)`` mm."""
        return to_local(self.frame, points)

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Darboux-frame points ``(n, 3)`` mm -> world coordinates ``(n, 3)`` mm."""
        return to_global(self.frame, points)

    def residuals(self, points: np.ndarray) -> np.ndarray:
        """``z(x_k, y_k) - z_k`` for world points ``(n, 3)`` mm, in the Darboux frame, mm."""
        local = self.to_frame(as_points(points, "points"))
        return self.height(local[:, 0], local[:, 1]) - local[:, 2]

    def mean_abs_error(self, points: np.ndarray) -> float:
        """Average fitting error (3.5): mean ``|z(x_k, y_k) - z_k|`` over world points, mm."""
        return float(np.mean(np.abs(self.residuals(points))))


#: A point within this distance (mm) outside an edge of the patch domain counts as inside.
DOMAIN_TOLERANCE_MM = 1e-9


def in_domain(patch: MongePatch, points: np.ndarray) -> np.ndarray:
    """Which world points lie over the patch domain.

    Parameters
    ----------
    patch : MongePatch
    points : (n, 3) float
        World points, mm.

    Returns
    -------
    (n,) bool
        True where the point's tangent-plane projection lies in :attr:`MongePatch.domain`
        (the convex hull of the data curves' projections: where the patch interpolates),
        points within :data:`DOMAIN_TOLERANCE_MM` of its boundary included.
    """
    xy = patch.to_frame(as_points(points, "points"))[:, :2]
    a = np.asarray(patch.domain, float)
    edge = np.roll(a, -1, axis=0) - a  # counter-clockwise: inside is to the left of every edge
    cross = edge[:, 0] * (xy[:, None, 1] - a[:, 1]) - edge[:, 1] * (xy[:, None, 0] - a[:, 0])
    return np.all(cross >= -DOMAIN_TOLERANCE_MM * np.hypot(edge[:, 0], edge[:, 1]), axis=1)


def error_in_domain(patch: MongePatch, points: np.ndarray | None) -> float | None:
    """Error (3.5), mm, over the world points ``(n, 3)`` inside the patch domain
    (:func:`in_domain`); None when ``points`` is None or none is inside."""
    if points is None:
        return None
    pts = as_points(points, "points")
    inside = in_domain(patch, pts)
    return patch.mean_abs_error(pts[inside]) if inside.any() else None


def fit_patch(
    curves: Sequence[DataCurve],
    estimate: CurvatureEstimate,
    degree: int = 4,
    tagc_weight: float = 0.3,
    method: PatchMethod = "fast",
    grid_spacing: float | None = None,
    grid_points: int = DEFAULT_GRID_POINTS,
    max_iter: int = DEFAULT_MAX_ITER,
    tol: float = DEFAULT_TOL,
) -> MongePatch:
    """Fit the Monge patch (3.1) to the data curves in the estimate's Darboux frame.

    Parameters
    ----------
    curves : sequence of DataCurve
        The data curves (mm); all their points are fitted.
    estimate : CurvatureEstimate
        Gives the frame (``reference``, ``d1``, ``d2``, ``normal``) and ``k1``, ``k2``.
    degree : int
        Polynomial degree ``d >= 3`` (default 4: nine free coefficients).
    tagc_weight : float
        ``lambda`` in (3.8); 0 gives the plain least-squares fit (3.4). As in the thesis,
        ``f`` is in mm^2 and ``g`` is dimensionless, so ``lambda`` belongs to millimetre
        data (the thesis's 0.3 included): data in another unit need ``lambda`` times
        ``(1 mm / unit)^2``, e.g. ``0.3e-6`` for metres.
    method : {"fast", "thesis", "powell"}
        Minimiser of (3.8): ``"fast"`` is BFGS with analytic gradients, started from
        whichever of the plain fit (3.4) and the thesis's initial fit (below) has the lower
        objective, with the Hessian there as its first curvature estimate (exact for the
        data term, the TAGC term's from a third of the grid; from the plain fit alone,
        fits of degree 6 and more can end 100 times higher; a plain fit steeper than
        :data:`RUNAWAY_SLOPE`, whose steepness buys it a low TAGC, is passed over);
        ``"thesis"`` is the thesis's steepest descent with sign fixing (Section 3.2.2),
        initialised by least squares over the data and linearly interpolated artificial
        points; ``"powell"`` is scipy's derivative-free Powell method (a baseline, from
        the same start as ``"fast"``, with ``ftol = tol`` and ``xtol =``
        :data:`POWELL_XTOL`).
    grid_spacing : float, optional
        TAGC grid spacing ``h``, mm. By default chosen to put about ``grid_points`` points in
        the domain.
    grid_points : int
        Target number of grid points when ``grid_spacing`` is not given.
    max_iter : int
        Iteration limit of the minimiser.
    tol : float
        Relative tolerance on the objective. The default 1e-7 is far below the objective's
        statistical spread (about ``sqrt(2 / n)`` of its value for ``n`` points with noise)
        and about where Powell stalls on the kinks of ``|K|``.

    Returns
    -------
    MongePatch

    Raises
    ------
    ValueError
        Bad settings (including a grid of more than :data:`MAX_GRID_POINTS` points); data
        whose projections span no area (all curves along one line); or a regularised fit
        that ran away (slopes beyond :data:`RUNAWAY_SLOPE` on the grid: a degree too high
        for the curves).

    Notes
    -----
    (3.8) is not convex, and its minima sit on kinks of ``|K|``: every minimiser finds a
    local minimum near its start. On noisy data in the thesis's layout the fast fit's is
    as low as Powell's to 1e-6 (the benchmark), but not always at large ``lambda`` or
    degree, nor on exactly symmetric data. On exact sections of a sphere (48 layouts,
    degree 4, ``benchmarks/bench_patch.py``) the fast fit's minimum is more than 1% above
    Powell's on 20 of them (up to 42%), and below the thesis method's on all (0.36 to 0.91
    times it). A lower objective is not a truer patch, though: on those 20 layouts the fast
    fit's patches are the nearer to the sphere (median error along nine exact verification
    sections 0.070 mm, Powell's 0.141 mm). The regulariser pulls the TAGC below the
    surface's own (to medians 0.48 of the sphere's for the fast fit, 0.39 for Powell), and
    the lower minimum is the flatter, further from the sphere.
    """
    if int(degree) != degree or degree < 3:
        raise ValueError(f"degree must be an integer >= 3, got {degree}")
    if not np.isfinite(tagc_weight) or tagc_weight < 0:
        raise ValueError(f"tagc_weight must be a finite number >= 0, got {tagc_weight}")
    if method not in ("fast", "thesis", "powell"):
        raise ValueError(f"method must be 'fast', 'thesis' or 'powell', got {method!r}")
    if grid_spacing is not None and not grid_spacing > 0:
        raise ValueError(f"grid_spacing must be positive, got {grid_spacing}")
    curves = as_curves(curves, min_count=1)
    degree = int(degree)

    t_begin = perf_counter()
    # The data points in the estimate's Darboux frame, through its origin p; the patch domain D,
    # the convex hull of their projections onto the tangent plane; the data radius rho.
    frame = estimate.frame
    pts = to_local(frame, np.vstack([c.points for c in curves]))
    _check_reference(pts)
    hull = _hull(pts[:, :2])
    domain = pts[hull.vertices, :2]
    rho = float(np.max(np.abs(domain)))
    k1, k2 = estimate.k1, estimate.k2

    # (3.4): least squares over the data points.
    data = _LeastSquares.over(degree, pts, k1, k2, rho)
    b_ls, rank, condition = data.solve()
    # (3.7): the TAGC on the grid of spacing h over D; (3.8): f + lambda n g.
    h, grid = _tagc_grid(hull, grid_spacing, grid_points)
    tagc = _Tagc.on_grid(degree, grid, rho, k1, k2, h * h)
    lam_n = float(tagc_weight) * len(pts)

    iterations, converged, evaluations, used = 0, True, 0, "lstsq"
    b, final = b_ls, _objective_mm(data, tagc, lam_n, b_ls)
    t_setup = perf_counter()
    timing = {"setup": t_setup - t_begin, "start": 0.0, "minimise": 0.0}
    if tagc_weight > 0:
        used = method
        # Section 3.2.2: the initial coefficients a^(0), then the minimisation of (3.8) from them.
        b0 = _thesis_start(degree, pts, [len(c.points) for c in curves], k1, k2, rho)
        start, f0 = _start(method, tagc, (b0, _objective_mm(data, tagc, lam_n, b0)), (b_ls, final))
        f0 = max(f0, np.finfo(float).tiny)  # the scale of the dimensionless objective (see _Objective)
        objective = _Objective.scaled(data, tagc, lam_n, rho, f0)
        t_start = perf_counter()
        timing["start"] = t_start - t_setup
        beta, value, iterations, converged = _minimise(method, objective, start / rho, grid, h, max_iter, tol)
        b, final, evaluations = beta * rho, value * f0, objective.evaluations
        timing["minimise"] = perf_counter() - t_start
        _check_runaway(tagc, b, degree, rank, condition)

    exps = monomials(degree)
    return MongePatch(
        k1=k1,
        k2=k2,
        degree=degree,
        exponents=exps,
        free_coefficients=b / rho ** np.array([i + j for i, j in exps], dtype=float),
        frame=frame,
        domain=domain,
        grid=grid,
        grid_spacing=h,
        tagc_weight=float(tagc_weight),
        method=used,
        objective=final,
        iterations=int(iterations),
        evaluations=evaluations,
        converged=bool(converged),
        condition=condition,
        rank=int(rank),
        n_points=len(pts),
        timing=timing,
        _tagc=tagc,
        _scaled=b,
    )


@dataclass(frozen=True)
class _LeastSquares:
    """The least-squares fit (3.4) in the scaled coefficients ``b``: ``f(b) = |design b - target|^2``.

    ``design`` ``(n, nb)`` holds the scaled free monomials (:func:`_basis`) at the points,
    ``target`` ``(n,)`` their heights less the fixed part ``(k1 x^2 + k2 y^2) / 2``.
    """

    design: np.ndarray
    target: np.ndarray

    @classmethod
    def over(cls, degree: int, pts: np.ndarray, k1: float, k2: float, rho: float) -> _LeastSquares:
        """The fit over the Darboux-frame points ``pts`` ``(n, 3)``, mm."""
        x, y, z = pts.T
        return cls(_basis(degree, x, y, rho), z - 0.5 * (k1 * x * x + k2 * y * y))

    def solve(self) -> tuple[np.ndarray, int, float]:
        """The minimiser ``b`` (minimum norm along singular values below :data:`RCOND`),
        the system's rank and its condition number."""
        b, _, rank, sv = np.linalg.lstsq(self.design, self.target, rcond=RCOND)
        return b, int(rank), float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf

    def value(self, b: np.ndarray) -> float:
        """``f(b)``, mm^2."""
        r = self.design @ b - self.target
        return float(r @ r)


def _objective_mm(data: _LeastSquares, tagc: _Tagc, lam_n: float, b: np.ndarray) -> float:
    """The objective (3.8), ``f(b) + lambda n g(b)``, mm^2."""
    return data.value(b) + lam_n * tagc.value(b)


@dataclass(eq=False)
class _Objective:
    """The objective (3.8) as the minimisers see it: value, gradient and Hessian.

    In dimensionless terms, so that tolerances mean the same in mm and in m: the coefficients
    are ``beta = b / rho`` and the objective is relative to ``f0``, its value at the start
    (:meth:`scaled`). ``evaluations`` counts the values computed (line-search trials included).
    ``signs`` given (the signs ``delta_j`` of the grid ``K``), the TAGC term is the thesis's
    ``g_bar`` (``|K_j|`` replaced by ``delta_j K_j``).
    """

    design: np.ndarray  # (n, nb): the least-squares system (3.4) in beta, over sqrt(f0)
    target: np.ndarray  # (n,)
    tagc: _Tagc  # lambda n g / f0 in beta
    evaluations: int = 0

    @classmethod
    def scaled(cls, data: _LeastSquares, tagc: _Tagc, lam_n: float, rho: float, f0: float) -> _Objective:
        """(3.8) of ``data`` and ``tagc`` with ``lambda n = lam_n``, relative to ``f0`` (> 0), in ``b / rho``."""
        root = np.sqrt(f0)
        return cls(data.design * (rho / root), data.target / root,
                   replace(tagc, lift=tagc.lift * rho, weight=tagc.weight * lam_n / f0))

    @cached_property
    def _double_design(self) -> np.ndarray:
        return 2.0 * self.design

    def value(self, beta: np.ndarray, signs: np.ndarray | None = None) -> float:
        self.evaluations += 1
        r = self.design @ beta - self.target
        return float(r @ r) + self.tagc.value(beta, signs)

    def evaluate(self, beta: np.ndarray, signs: np.ndarray | None = None) -> tuple[float, tuple]:
        """The value, and the state :meth:`gradient` finishes the gradient from (a rejected
        line-search trial costs the value only)."""
        self.evaluations += 1
        r = self.design @ beta - self.target
        g_val, state = self.tagc.evaluate(beta, signs)
        return float(r @ r) + g_val, (r, state)

    def gradient(self, state: tuple) -> np.ndarray:
        """Gradient ``(nb,)`` at the point :meth:`evaluate` returned ``state`` for (once)."""
        r, tagc_state = state
        return r @ self._double_design + self.tagc.gradient(tagc_state)

    def value_grad(self, beta: np.ndarray, signs: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        value, state = self.evaluate(beta, signs)
        return value, self.gradient(state)

    def hessian(self, beta: np.ndarray, subset: np.ndarray | None = None) -> np.ndarray:
        """Hessian ``(nb, nb)``, that of ``g_bar`` with the signs at ``beta`` in the TAGC term
        (estimated from the grid points ``subset`` alone, if given: see :meth:`_Tagc.hessian`)."""
        return self.design.T @ self._double_design + self.tagc.hessian(beta, subset)

    def signs(self, beta: np.ndarray) -> np.ndarray:
        """The signs ``delta_j`` of the grid Gaussian curvatures at ``beta``."""
        return self.tagc.signs(beta)


def _tagc_grid(hull: ConvexHull, grid_spacing: float | None, grid_points: int) -> tuple[float, np.ndarray]:
    """The TAGC grid's spacing ``h`` (mm; by default about ``grid_points`` points in the
    domain) and its points ``(m, 2)``; ``ValueError`` beyond :data:`MAX_GRID_POINTS`."""
    area = hull.volume  # a 2-d hull's volume is its area
    h = grid_spacing or float(np.sqrt(area / grid_points))
    if area / (h * h) > MAX_GRID_POINTS:
        raise ValueError(f"grid spacing {h:.3g} mm puts about {area / (h * h):.3g} grid points in the "
                         f"patch domain ({area:.3g} mm^2), more than {MAX_GRID_POINTS:,}; "
                         f"use a spacing of at least {np.sqrt(area / MAX_GRID_POINTS):.3g} mm")
    return h, _grid(hull, h)


def _start(method: PatchMethod, tagc: _Tagc, thesis: tuple[np.ndarray, float],
           plain: tuple[np.ndarray, float]) -> tuple[np.ndarray, float]:
    """The start of the minimisation: the thesis's initial fit ``a^(0)`` (:func:`_thesis_start`)
    or, except for ``method="thesis"``, the plain fit (3.4) when its objective is the lower and
    it has not run away itself (:data:`RUNAWAY_SLOPE`). Each given and returned as (scaled
    coefficients, objective (3.8) in mm^2)."""
    b_ls, f_ls = plain
    if method != "thesis" and f_ls < thesis[1] and _slope(tagc, b_ls) <= RUNAWAY_SLOPE:
        return plain
    return thesis


def _minimise(method: PatchMethod, objective: _Objective, beta0: np.ndarray, grid: np.ndarray, h: float,
              max_iter: int, tol: float) -> tuple[np.ndarray, float, int, bool]:
    """Minimise ``objective`` from ``beta0`` by ``method`` (see :func:`fit_patch`): the
    minimiser, its value, the iterations and whether it converged."""
    if method == "thesis":
        return _steepest_descent(objective.value, objective.value_grad, objective.signs, beta0, max_iter, tol)
    if method == "powell":
        from scipy import optimize

        res = optimize.minimize(objective.value, beta0, method="Powell",
                                options={"maxiter": max_iter * 50, "xtol": POWELL_XTOL, "ftol": tol})
        return res.x, float(res.fun), int(res.nit), bool(res.success)
    # The start's curvature (the TAGC part from a third of the grid) starts BFGS.
    hessian = objective.hessian(beta0, _third(grid, h))
    return _bfgs(objective.evaluate, objective.gradient, beta0, hessian, max_iter, tol)


def _check_runaway(tagc: _Tagc, b: np.ndarray, degree: int, rank: int, condition: float) -> None:
    """``ValueError`` when the regularised patch ``b`` is steeper than :data:`RUNAWAY_SLOPE` on the grid."""
    slope = _slope(tagc, b)
    if not slope <= RUNAWAY_SLOPE:
        raise ValueError(
            f"the regularised fit ran away: the degree-{degree} patch's slope reaches {slope:.3g} in its "
            f"domain (more than {RUNAWAY_SLOPE:g}); the curves determine {rank} of its {len(b)} free "
            f"coefficients (condition {condition:.2g}): use a lower degree, more curves or a smaller tagc_weight"
        )


def _slope(tagc: _Tagc, b: np.ndarray) -> float:
    """Steepest ``|grad z|`` of the patch with scaled coefficients ``b`` on the TAGC grid."""
    _, _, w = tagc.parts(b)
    return float(np.sqrt(np.max(w) - 1.0))


def _check_reference(pts: np.ndarray) -> None:
    """``ValueError`` unless some of the points ``(n, 3)`` (in the estimate's frame) lie near
    its origin, the reference point: the Monge form (3.1) is pinned there."""
    r = np.linalg.norm(pts, axis=1)
    if r.min() > TOL.nearest_point_rtol * r.max():
        raise ValueError(
            f"the data's nearest point is {r.min():.3g} mm from the estimate's reference point "
            f"(data extent {r.max():.3g} mm): the curves do not pass through it; fit the "
            "curves the estimate was made from"
        )


def _hull(xy: np.ndarray) -> ConvexHull:
    try:
        return ConvexHull(xy)
    except QhullError as err:
        raise ValueError(
            "the curves' projections onto the tangent plane span no area "
            "(are all curves along one line?)"
        ) from err


def _grid(hull: ConvexHull, h: float) -> np.ndarray:
    """Points ``(m, 2)`` of the square lattice of spacing ``h`` (through the origin) inside
    the convex polygon ``hull``, points within ``1e-9 h`` of its edges included.

    Row by row: each lattice row ``y`` meets the polygon in one interval, bounded by the
    edges whose outward normal points right (upper end) and left (lower end).
    """
    nx, ny, offset = hull.equations.T  # n . (x, y) + offset <= 0 inside, |n| = 1
    ys = np.arange(np.floor(hull.min_bound[1] / h), np.ceil(hull.max_bound[1] / h) + 1) * h
    # A horizontal edge (nx = 0) bounds rows from above only: x <= +-huge inside / outside.
    right = nx >= 0.0
    nx = np.where(nx == 0.0, 1e-290, nx)
    bound = (1e-9 * h - offset - ys[:, None] * ny) / (h * nx)  # x / h on each edge, per row
    first = np.ceil(np.max(bound[:, ~right], axis=1, initial=-np.inf))
    counts = np.maximum(np.floor(np.min(bound[:, right], axis=1, initial=np.inf)) - first + 1, 0).astype(int)
    total = int(counts.sum())
    if total < 3:
        raise ValueError(f"grid spacing {h:.3g} mm leaves fewer than 3 grid points in the patch domain")
    row = np.repeat(np.arange(len(ys)), counts)
    grid = np.empty((total, 2))
    grid[:, 0] = (np.arange(total) - (np.cumsum(counts) - counts - first)[row]) * h
    grid[:, 1] = ys[row]
    return grid


def _third(grid: np.ndarray, h: float) -> np.ndarray:
    """Indices of the grid points ``(i h, j h)`` with ``i = j`` (mod 3): a lattice of a third
    of the points, unchanged by the half turn ``(x, y) -> (-x, -y)``, so that the fit does
    not depend on the sign the estimate gives ``d1`` (it is only defined up to sign)."""
    i, j = np.rint(grid / h).astype(int).T
    return np.flatnonzero((i - j) % 3 == 0)


def artificial_points(local_curves: Sequence[np.ndarray]) -> np.ndarray:
    """Points linearly interpolated between neighbouring curve branches (Section 3.2.2).

    Each curve (Darboux-frame points ``(n, 3)``) is split at its point nearest the origin
    into two branches; branches are ordered by their direction around the normal, and
    between each neighbouring pair points matched by distance (in the tangent plane) from
    each branch's first point, the one nearest the origin, are blended at
    :data:`ARTIFICIAL_FRACTIONS`. Returns ``(k, 3)`` Darboux-frame points, mm.
    """
    branches = []
    for c in local_curves:
        i0 = int(np.argmin(np.einsum("ij,ij->i", c[:, :2], c[:, :2])))
        branches += [br for br in (c[i0:], c[i0::-1]) if len(br) >= 2]
    if len(branches) < 2:
        return np.zeros((0, 3))
    # Branches padded to one length: points (B, L, 3), distances from the first (B, L).
    sizes = np.array([len(br) for br in branches])
    longest = int(sizes.max())
    pts = np.zeros((len(branches), longest, 3))
    for row, br in zip(pts, branches):
        row[:len(br)] = br
    real = np.arange(longest) < sizes[:, None]
    last = pts[np.arange(len(sizes)), sizes - 1, :2] - pts[:, 0, :2]
    order = np.argsort(np.arctan2(last[:, 1], last[:, 0]), kind="stable")
    pts, real, sizes = pts[order], real[order], sizes[order]
    offset = pts[:, :, :2] - pts[:, :1, :2]
    dist = np.sqrt(np.einsum("blk,blk->bl", offset, offset))
    # Past a branch's end: distances that keep rising (never interpolated at: see keep).
    dist = np.where(real, dist, dist.max() + 1.0 + np.arange(longest))
    # Neighbouring pairs (a, b) whose distances both increase along the branch.
    rising = np.all(dist[:, 1:] > dist[:, :-1], axis=1)
    after = (np.arange(len(sizes)) + 1) % len(sizes)
    a = np.flatnonzero(rising & rising[after])
    b = after[a]
    if len(a) == 0:
        return np.zeros((0, 3))
    n = np.maximum(sizes[a], sizes[b])  # blends at n - 1 distances per pair
    steps = np.arange(1, longest)
    reach = np.minimum(dist[a, sizes[a] - 1], dist[b, sizes[b] - 1])
    r = reach[:, None] * steps / (n[:, None] - 1)  # (P, L - 1)
    both = np.concatenate((a, b))
    blended = _interp_rows(np.vstack([r, r]), dist[both], pts[both])
    pa, pb = blended[:len(a)], blended[len(a):]
    fractions = np.array(ARTIFICIAL_FRACTIONS)[:, None, None, None]
    blends = pa + fractions * (pb - pa)  # (F, P, L - 1, 3)
    keep = steps < n[:, None]
    return blends[:, keep].transpose(1, 0, 2).reshape(-1, 3)


def _interp_rows(r: np.ndarray, at: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Rows ``rows`` (P, L, k) given at increasing ``at`` (P, L), linearly interpolated at
    ``r`` (P, n) within range: ``(P, n, k)``."""
    size = at.shape[1]
    i = np.clip(np.sum(at[:, None, :] <= r[:, :, None], axis=2), 1, size - 1)
    i += size * np.arange(len(at))[:, None]  # into the flattened rows
    at, rows = at.ravel(), rows.reshape(-1, rows.shape[2])
    frac = (r - at[i - 1]) / (at[i] - at[i - 1])
    low = rows[i - 1]
    return low + frac[:, :, None] * (rows[i] - low)


def _thesis_start(degree: int, pts: np.ndarray, sizes: list[int], k1: float, k2: float, rho: float) -> np.ndarray:
    """Least squares over the data ``pts`` (curves of ``sizes`` points, Darboux frame) plus
    the artificial points: the thesis's ``a^(0)``."""
    ends = np.cumsum(sizes)
    pts = np.vstack([pts, artificial_points([pts[e - n:e] for n, e in zip(sizes, ends)])])
    return _LeastSquares.over(degree, pts, k1, k2, rho).solve()[0]


def _bfgs(objective, gradient, start: np.ndarray, hessian: np.ndarray, max_iter: int, tol: float):
    """BFGS with analytic gradients of (3.8), from ``hessian`` ``(p, p)``, the start's.

    ``objective(x)`` returns the value and a state from which ``gradient(state)`` finishes
    the gradient, so that rejected line-search trials cost a value only. The objective is
    smooth except where a grid ``K`` changes sign, and its minimum sits on a few such kinks,
    where Newton's method stalls. BFGS averages the curvature across them; started from
    the start's Hessian (eigenvalues made positive, at least 1% of the largest) it needs
    about 27 evaluations on the thesis's layout at the default tolerance, 1/44 of Powell's.
    Steps come from backtracking with an Armijo test; the iteration ends when the
    objective falls by less than ``tol`` (relative) twice running, or no step along the
    search direction decreases it (a minimum up to the kinks). Returns the minimiser, its
    value, the iterations and whether it converged.
    """
    eigval, eigvec = np.linalg.eigh(hessian)
    top = float(np.max(np.abs(eigval)))
    if not (np.isfinite(top) and top > 0):
        inverse0 = np.eye(len(start))
    else:
        inverse0 = (eigvec / np.maximum(np.abs(eigval), 1e-2 * top)) @ eigvec.T
    inverse = inverse0
    x = np.array(start, dtype=float)
    f, state = objective(x)
    g = gradient(state)
    quiet = 0
    for it in range(1, max_iter + 1):
        step = inverse @ g
        slope = -float(g @ step)
        if not slope < 0.0:  # the update lost positive definiteness: restart
            inverse = inverse0
            step = inverse @ g
            slope = -float(g @ step)
            if not slope < 0.0:
                return x, f, it, True
        step = -step
        t = 1.0
        while True:
            s = t * step
            x_new = x + s
            f_new, state = objective(x_new)
            if f_new <= f + 1e-4 * t * slope:
                break
            if t < 1e-10:
                return x, f, it, True
            # minimum of the quadratic through f, the slope and f_new, kept within [0.1, 0.5] t
            t = min(0.5 * t, max(0.1 * t, -slope * t * t / (2.0 * (f_new - f - slope * t))))
        g_new = gradient(state)
        y = g_new - g
        sy = float(s @ y)
        if sy > 1e-12 * math.sqrt(float(s @ s) * float(y @ y)):
            # H + (sy + y.Hy) s s^T / sy^2 - (Hy s^T + s (Hy)^T) / sy = H + u s^T + s u^T
            hy = inverse @ y
            u = s * ((sy + float(y @ hy)) / (2.0 * sy * sy)) - hy / sy
            su = np.outer(s, u)
            inverse = inverse + su + su.T
        quiet = quiet + 1 if f - f_new <= tol * abs(f_new) else 0
        x, f, g = x_new, f_new, g_new
        if quiet == 2:
            return x, f, it, True
    return x, f, max_iter, False


def _steepest_descent(objective, objective_grad, signs_of, b0, max_iter: int, tol: float):
    """Steepest descent with sign fixing, as in Section 3.2.2 of the thesis.

    At each iterate the signs ``delta_j`` of the grid Gaussian curvatures are frozen, the
    objective ``f + lambda n g_bar`` (``|K_j|`` replaced by ``delta_j K_j``) is minimised
    along its negative gradient by an exact line search, and the iteration ends when the
    signs no longer change and the objective decreases by less than ``tol`` (relative).
    The thesis stops on the sign test alone, which can end after a single step. Returns
    as :func:`_bfgs` does.
    """
    from scipy.optimize import minimize_scalar  # the thesis's method only (scipy.optimize is slow to import)

    b = np.array(b0, dtype=float)
    signs = signs_of(b)
    value = objective(b)
    for it in range(1, max_iter + 1):
        _, grad = objective_grad(b, signs)
        gnorm = float(np.linalg.norm(grad))
        if gnorm == 0.0:
            return b, value, it, True
        direction = -grad / gnorm

        def along(t: float, d=direction, s=signs) -> float:
            return objective(b + t * d, s)

        scale = max(float(np.linalg.norm(b)), 1e-3)
        res = minimize_scalar(along, bracket=(0.0, 1e-3 * scale), options={"xtol": 1e-10})
        if not res.fun < value:  # no descent along the gradient: a (local) minimum
            return b, value, it, True
        b_new = b + res.x * direction
        new_signs, new_value = signs_of(b_new), objective(b_new)
        settled = np.array_equal(new_signs, signs) and value - new_value <= tol * abs(value)
        b, signs, value = b_new, new_signs, new_value
        if settled:
            return b, value, it, True
    return b, value, max_iter, False
