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

from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np
from scipy import optimize
from scipy.spatial import ConvexHull, QhullError

from .curves import DataCurve
from .estimate import CurvatureEstimate
from .geometry import as_points, falling_factorial, to_global, to_local

PatchMethod = Literal["fast", "thesis", "powell"]

#: Default number of TAGC grid points over the patch domain.
DEFAULT_GRID_POINTS = 1500
#: Fractions at which artificial points are interpolated between neighbouring curve branches.
ARTIFICIAL_FRACTIONS = (0.25, 0.5, 0.75)


def monomials(degree: int) -> list[tuple[int, int]]:
    """Exponents ``(i, j)`` of the free coefficients, ``3 <= i + j <= degree``.

    Ordered by total degree, then by decreasing power of ``x``: ``a30, a21, ..., a04``.
    """
    return [(k - j, j) for k in range(3, degree + 1) for j in range(k + 1)]


#: Derivative orders ``(d/dx, d/dy)`` of ``z`` that the TAGC term needs.
DERIVATIVES = ((1, 0), (0, 1), (2, 0), (0, 2), (1, 1))


def _basis(exps: list[tuple[int, int]], x: np.ndarray, y: np.ndarray, rho: float) -> np.ndarray:
    """Scaled monomials ``(x/rho)^i (y/rho)^j`` for ``exps`` at ``m`` points: ``(m, len(exps))``."""
    degree = max(i + j for i, j in exps)
    pu, pv = np.ones((degree + 1, len(x))), np.ones((degree + 1, len(x)))
    for k in range(1, degree + 1):
        pu[k] = pu[k - 1] * (x / rho)
        pv[k] = pv[k - 1] * (y / rho)
    return np.column_stack([pu[i] * pv[j] for i, j in exps])


@dataclass(frozen=True)
class _Tagc:
    """The TAGC term (3.7) on a fixed grid, with its gradient in the scaled coefficients.

    The five derivatives ``z_x, z_y, z_xx, z_yy, z_xy`` (:data:`DERIVATIVES`) of a degree-d
    patch are polynomials of degree ``< d``; their coefficients on the scaled monomials of
    degree ``< d`` are linear in ``b`` (``coef = fixed + lift @ b``), and one product with
    the grid's monomial table ``table`` evaluates all five at every grid point.
    """

    table: np.ndarray  # (K, m): scaled monomials of degree < d at the grid points
    lift: np.ndarray  # (5 K, nb)
    fixed: np.ndarray  # (5, K): the k1, k2 part
    weight: float  # h^2

    @classmethod
    def on_grid(cls, exps, grid: np.ndarray, rho: float, k1: float, k2: float, weight: float) -> "_Tagc":
        degree = max(i + j for i, j in exps)
        low = [(k - j, j) for k in range(degree) for j in range(k + 1)]
        index = {e: n for n, e in enumerate(low)}
        table = np.ascontiguousarray(_basis(low, grid[:, 0], grid[:, 1], rho).T)
        lift = np.zeros((len(DERIVATIVES), len(low), len(exps)))
        for d, (di, dj) in enumerate(DERIVATIVES):
            for col, (i, j) in enumerate(exps):
                if i >= di and j >= dj:
                    c = falling_factorial(i, di) * falling_factorial(j, dj) / rho ** (di + dj)
                    lift[d, index[(i - di, j - dj)], col] = c
        fixed = np.zeros((len(DERIVATIVES), len(low)))
        fixed[0, index[(1, 0)]] = k1 * rho
        fixed[1, index[(0, 1)]] = k2 * rho
        fixed[2, index[(0, 0)]] = k1
        fixed[3, index[(0, 0)]] = k2
        return cls(table, lift.reshape(-1, len(exps)), fixed, weight)

    def parts(self, b: np.ndarray):
        coef = self.fixed + (self.lift @ b).reshape(self.fixed.shape)
        zx, zy, zxx, zyy, zxy = coef @ self.table
        num = zxx * zyy - zxy * zxy  # K (1 + |grad z|^2)^2
        w = 1.0 + zx * zx + zy * zy
        return zx, zy, zxx, zyy, zxy, num, w

    def value(self, b: np.ndarray, signs: np.ndarray | None = None) -> float:
        *_, num, w = self.parts(b)
        s = np.abs(num) if signs is None else signs * num
        return self.weight * float(np.sum(s / (w * np.sqrt(w))))

    def value_grad(self, b: np.ndarray, signs: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """``g`` and its gradient; with ``signs`` given, of ``g_bar`` (``|K|`` -> ``delta K``)."""
        zx, zy, zxx, zyy, zxy, num, w = self.parts(b)
        coef_num = (np.sign(num) if signs is None else signs) / (w * np.sqrt(w))
        term = coef_num * num  # |K| sqrt(1 + |grad z|^2) per grid point
        coef_w = -3.0 * term / w
        chain = np.stack(
            [coef_w * zx, coef_w * zy, coef_num * zyy, coef_num * zxx, -2.0 * coef_num * zxy]
        )
        grad = (chain @ self.table.T).ravel() @ self.lift
        return self.weight * float(term.sum()), self.weight * grad

    def signs(self, b: np.ndarray) -> np.ndarray:
        *_, num, _ = self.parts(b)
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
    converged : bool
        Whether the minimiser met its tolerance.
    condition : float
        Condition number of the scaled least-squares system (3.4).
    rank : int
        Numerical rank of that system (less than ``len(exponents)`` when the curves leave
        coefficients undetermined; the plain fit then takes the minimum-norm solution).
    n_points : int
        Number of data points fitted.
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
    converged: bool
    condition: float
    rank: int
    n_points: int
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
        flat = _basis(self.exponents, x.ravel(), y.ravel(), self._rho) @ self._scaled
        quad = 0.5 * (self.k1 * x * x + self.k2 * y * y)
        return quad + flat.reshape(x.shape)

    def gaussian_curvature(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Gaussian curvature ``K(x, y)`` of the patch, 1/mm^2 (same shapes as ``x``, ``y``)."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        xy = np.column_stack([x.ravel(), y.ravel()])
        t = _Tagc.on_grid(self.exponents, xy, self._rho, self.k1, self.k2, 1.0)
        *_, num, w = t.parts(self._scaled)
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


def fit_patch(
    curves: Sequence[DataCurve],
    estimate: CurvatureEstimate,
    degree: int = 4,
    tagc_weight: float = 0.3,
    method: PatchMethod = "fast",
    grid_spacing: float | None = None,
    grid_points: int = DEFAULT_GRID_POINTS,
    max_iter: int = 2000,
    tol: float = 1e-8,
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
        Minimiser of (3.8): ``"fast"`` is L-BFGS with analytic gradients, started from
        whichever of the plain fit and the thesis's initial fit has the lower objective;
        ``"thesis"`` is the thesis's steepest descent with sign fixing (Section 3.2.2),
        initialised by least squares over the data and linearly interpolated artificial
        points; ``"powell"`` is scipy's derivative-free Powell method (a baseline).
    grid_spacing : float, optional
        TAGC grid spacing ``h``, mm. By default chosen to put about ``grid_points`` points in
        the domain.
    grid_points : int
        Target number of grid points when ``grid_spacing`` is not given.
    max_iter : int
        Iteration limit of the minimiser.
    tol : float
        Relative tolerance on the objective.

    Returns
    -------
    MongePatch

    Raises
    ------
    ValueError
        Bad settings, or data whose projections span no area (all curves along one line).
    """
    if int(degree) != degree or degree < 3:
        raise ValueError(f"degree must be an integer >= 3, got {degree}")
    if not np.isfinite(tagc_weight) or tagc_weight < 0:
        raise ValueError(f"tagc_weight must be a finite number >= 0, got {tagc_weight}")
    if method not in ("fast", "thesis", "powell"):
        raise ValueError(f"method must be 'fast', 'thesis' or 'powell', got {method!r}")
    if grid_spacing is not None and not grid_spacing > 0:
        raise ValueError(f"grid_spacing must be positive, got {grid_spacing}")
    if len(curves) == 0:
        raise ValueError("fit_patch needs at least one data curve")

    frame = estimate.frame
    local_curves = [estimate.to_frame(c.points) for c in curves]
    pts = np.vstack(local_curves)
    x, y, z = pts.T
    exps = monomials(int(degree))
    domain = _hull(pts[:, :2])
    rho = float(np.max(np.abs(domain)))
    k1, k2 = estimate.k1, estimate.k2

    design = _basis(exps, x, y, rho)
    target = z - 0.5 * (k1 * x * x + k2 * y * y)
    b_ls, _, rank, sv = np.linalg.lstsq(design, target, rcond=None)
    condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf

    h = grid_spacing or float(np.sqrt(_polygon_area(domain) / grid_points))
    grid = _grid(domain, h)
    tagc = _Tagc.on_grid(exps, grid, rho, k1, k2, h * h)

    n = len(pts)
    lam_n = float(tagc_weight) * n

    def objective(b: np.ndarray, signs: np.ndarray | None = None) -> float:
        r = design @ b - target
        return float(r @ r) + lam_n * tagc.value(b, signs)

    iterations, converged, used = 0, True, "lstsq"
    b = b_ls
    if tagc_weight > 0:
        used = method
        b0 = _thesis_start(exps, local_curves, k1, k2, rho)
        start = b0 if method != "fast" else min((b0, b_ls), key=objective)
        # Minimise in dimensionless terms, so tolerances mean the same in mm and in m:
        # coefficients in units of the patch radius, objective relative to its start.
        f0 = max(objective(start), np.finfo(float).tiny)

        def obj(beta: np.ndarray, signs: np.ndarray | None = None) -> float:
            return objective(beta * rho, signs) / f0

        def obj_grad(beta: np.ndarray, signs: np.ndarray | None = None) -> tuple[float, np.ndarray]:
            b = beta * rho
            r = design @ b - target
            g_val, g_grad = tagc.value_grad(b, signs)
            grad = 2.0 * design.T @ r + lam_n * g_grad
            return (float(r @ r) + lam_n * g_val) / f0, grad * (rho / f0)

        if method == "thesis":
            beta, iterations, converged = _steepest_descent(
                obj, obj_grad, lambda beta: tagc.signs(beta * rho), start / rho, max_iter, tol
            )
        elif method == "powell":
            res = optimize.minimize(obj, start / rho, method="Powell",
                                    options={"maxiter": max_iter * 50, "xtol": 1e-10, "ftol": tol})
            beta, iterations, converged = res.x, int(res.nit), bool(res.success)
        else:
            beta, iterations, converged = _lbfgs(obj_grad, start / rho, max_iter, tol)
        b = beta * rho

    return MongePatch(
        k1=k1,
        k2=k2,
        degree=int(degree),
        exponents=exps,
        free_coefficients=b / rho ** np.array([i + j for i, j in exps], dtype=float),
        frame=frame,
        domain=domain,
        grid=grid,
        grid_spacing=h,
        tagc_weight=float(tagc_weight),
        method=used,
        objective=objective(b),
        iterations=int(iterations),
        converged=bool(converged),
        condition=condition,
        rank=int(rank),
        n_points=n,
        _tagc=tagc,
        _scaled=b,
    )


def _hull(xy: np.ndarray) -> np.ndarray:
    try:
        hull = ConvexHull(xy)
    except QhullError as err:
        raise ValueError(
            "the curves' projections onto the tangent plane span no area "
            "(are all curves along one line?)"
        ) from err
    return xy[hull.vertices]


def _polygon_area(poly: np.ndarray) -> float:
    x, y = poly.T
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _grid(domain: np.ndarray, h: float) -> np.ndarray:
    """Points of the square lattice of spacing ``h`` (through the origin) inside ``domain``."""
    lo = np.floor(domain.min(axis=0) / h)
    hi = np.ceil(domain.max(axis=0) / h)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1) * h, np.arange(lo[1], hi[1] + 1) * h)
    cand = np.column_stack([gx.ravel(), gy.ravel()])
    edge = np.roll(domain, -1, axis=0) - domain  # counter-clockwise hull edges
    rel = cand[:, None, :] - domain[None, :, :]
    cross = edge[None, :, 0] * rel[:, :, 1] - edge[None, :, 1] * rel[:, :, 0]
    inside = np.all(cross >= -1e-12 * h * h, axis=1)
    if inside.sum() < 3:
        raise ValueError(f"grid spacing {h:.3g} mm leaves fewer than 3 grid points in the patch domain")
    return cand[inside]


def artificial_points(local_curves: Sequence[np.ndarray]) -> np.ndarray:
    """Points linearly interpolated between neighbouring curve branches (Section 3.2.2).

    Each curve (Darboux-frame points ``(n, 3)``) is split at its point nearest the origin
    into two branches; branches are ordered by their direction around the normal, and
    between each neighbouring pair points matched by distance from the origin are blended
    at :data:`ARTIFICIAL_FRACTIONS`. Returns ``(k, 3)`` Darboux-frame points, mm.
    """
    branches = []
    for c in local_curves:
        i0 = int(np.argmin(np.linalg.norm(c[:, :2], axis=1)))
        for br in (c[i0:], c[i0::-1]):
            if len(br) >= 2:
                branches.append(br)
    if len(branches) < 2:
        return np.zeros((0, 3))
    angle = [np.arctan2(*(br[-1, 1::-1] - br[0, 1::-1])) for br in branches]
    branches = [branches[i] for i in np.argsort(angle)]
    out = []
    for a, b in zip(branches, branches[1:] + branches[:1]):
        ra, rb = np.linalg.norm(a[:, :2] - a[0, :2], axis=1), np.linalg.norm(b[:, :2] - b[0, :2], axis=1)
        if not (np.all(np.diff(ra) > 0) and np.all(np.diff(rb) > 0)):
            continue
        r = np.linspace(0.0, min(ra[-1], rb[-1]), max(len(a), len(b)))[1:]
        pa = np.column_stack([np.interp(r, ra, a[:, k]) for k in range(3)])
        pb = np.column_stack([np.interp(r, rb, b[:, k]) for k in range(3)])
        out.extend((1 - t) * pa + t * pb for t in ARTIFICIAL_FRACTIONS)
    return np.vstack(out) if out else np.zeros((0, 3))


def _thesis_start(exps, local_curves, k1: float, k2: float, rho: float) -> np.ndarray:
    """Least squares over the data plus the artificial points: the thesis's ``a^(0)``."""
    pts = np.vstack([*local_curves, artificial_points(local_curves)])
    x, y, z = pts.T
    design = _basis(exps, x, y, rho)
    b, *_ = np.linalg.lstsq(design, z - 0.5 * (k1 * x * x + k2 * y * y), rcond=None)
    return b


def _lbfgs(objective_grad, start: np.ndarray, max_iter: int, tol: float):
    """L-BFGS with analytic gradients of (3.8) (exact wherever no grid ``K`` is zero)."""
    res = optimize.minimize(
        objective_grad, start, jac=True, method="L-BFGS-B",
        options={"maxiter": max_iter, "ftol": tol, "gtol": 1e-12, "maxcor": 20},
    )
    # L-BFGS-B ends with an abnormal line search at kinks of |K| it cannot cross downhill:
    # that is a minimum within the tolerance too.
    ok = bool(res.success) or "ABNORMAL" in str(res.message)
    return res.x, int(res.nit), ok


def _steepest_descent(objective, objective_grad, signs_of, b0, max_iter: int, tol: float):
    """Steepest descent with sign fixing, as in Section 3.2.2 of the thesis.

    At each iterate the signs ``delta_j`` of the grid Gaussian curvatures are frozen, the
    objective ``f + lambda n g_bar`` (``|K_j|`` replaced by ``delta_j K_j``) is minimised
    along its negative gradient by an exact line search, and the iteration ends when the
    signs no longer change and the objective decreases by less than ``tol`` (relative).
    The thesis stops on the sign test alone, which can end after a single step.
    """
    b = np.array(b0, dtype=float)
    signs = signs_of(b)
    value = objective(b)
    for it in range(1, max_iter + 1):
        _, grad = objective_grad(b, signs)
        gnorm = float(np.linalg.norm(grad))
        if gnorm == 0.0:
            return b, it, True
        direction = -grad / gnorm

        def along(t: float, d=direction, s=signs) -> float:
            return objective(b + t * d, s)

        scale = max(float(np.linalg.norm(b)), 1e-3)
        res = optimize.minimize_scalar(along, bracket=(0.0, 1e-3 * scale), options={"xtol": 1e-10})
        if not res.fun < value:  # no descent along the gradient: a (local) minimum
            return b, it, True
        b_new = b + res.x * direction
        new_signs, new_value = signs_of(b_new), objective(b_new)
        settled = np.array_equal(new_signs, signs) and value - new_value <= tol * abs(value)
        b, signs, value = b_new, new_signs, new_value
        if settled:
            return b, it, True
    return b, max_iter, False
