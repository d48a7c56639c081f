"""Cramér-Rao lower bounds on the principal curvatures ``k1, k2`` for a touch layout.

"Close to the statistical floor": for a layout of exact contact points and a noise level,
the smallest standard deviation any *unbiased* estimator of ``k1`` and ``k2`` can reach,
under a local polynomial model of the surface. An estimator's RMS error divided by
:attr:`CurvatureBound.k1_std` says how far above that floor it is (1 is the floor; a biased
estimator can go below it, which then shows its bias, not a better method).

Model
-----
In the true Darboux frame (``x`` along ``d1``, ``y`` along ``d2``, ``z`` along the outward
normal, origin at ``p``; the toolkit's sign convention, convex is negative), near data
curve ``c`` the surface is the graph::

    z = f_c(x, y; a) = sum_{i + j <= 2} a_ij x^i y^j + sum_{m = 3}^{degree} c_{c,m} t_c^m,
    t_c = (x, y) . u_c

a tangent plane and quadratic shared by all curves and, per curve, the terms of order 3 to
``degree`` along the curve's direction ``u_c`` in the tangent plane (the principal axis of
its ``(x, y)`` about ``p``). The truth is at ``a00 = a10 = a01 = a11 = 0``,
``a20 = k1 / 2``, ``a02 = k2 / 2``. Along a curve, ``f - (its quadratic part)`` is ``O(t^3)``
whatever the surface, so the model holds to ``O(t^(degree + 1))`` on every curve, tilted
sampling planes included; it has full rank ``6 + 3 (degree - 2)`` for three curves in three
directions. This is the "shared quadratic, per-curve higher orders" parametrisation of the
issue, chosen over one 2-D polynomial ``sum_{i + j <= degree} a_ij x^i y^j`` for all curves:
on three lines through ``p`` the two give the same bound, but the sections of tilted
sampling planes are not lines in the tangent plane, and the 2-D polynomial then has
singular values falling from 1 to 1e-17 without a gap (degree 8, the benchmark scenes), so
its rank and bound depend on where the pseudo-inverse cuts them off.

Every coordinate of every point carries independent Gaussian noise of std ``sigma`` mm.
To first order, the tangential part of a point's noise moves it along the surface and only
the normal part moves it off, so the information on the parameters ``a`` is that of the
normal-distance residual ``r_j = (z_j - f(x_j, y_j; a)) / sqrt(1 + |grad f|^2)``, whose
noise has std ``sigma``. Its Fisher information is::

    F = sum_j g_j g_j^T / sigma^2,   g_j = (df/da)(x_j, y_j) / sqrt(1 + |grad f(x_j, y_j)|^2)

(the derivative of the denominator multiplies a residual that is zero at the truth). With
the unknown positions of the points along the surface as nuisance parameters this is the
KCR (Kanatani-Cramér-Rao) bound of errors-in-variables fitting: exact to first order in
``sigma``.

The slopes ``grad f`` in the weights are those of the truth: the quadratic part from
``k1, k2`` plus the higher-order Monge coefficients in ``coefficients`` when given, else
zero; the per-curve terms do not enter them. The choice does not matter to first order: the weights are
``1 - |grad f|^2 + ...``, and higher-order terms change the slope over a local layout by a
small fraction of itself, so they change the bound by a relative amount second order in the
slope (about 0.1% for the layouts of the benchmarks, where ``|k| r <= 0.35``).

Curvatures from coefficients
----------------------------
``k1, k2`` are the eigenvalues of the shape operator at the origin, ``II v = k I v`` with
``I = [[1 + a10^2, a10 a01], [a10 a01, 1 + a01^2]]`` and
``II = [[2 a20, a11], [a11, 2 a02]] / sqrt(1 + a10^2 + a01^2)``. With ``v`` normalised so
that ``v^T I v = 1``, ``dk = v^T (dII - k dI) v`` (:func:`_curvature_gradient`). At the truth
the slopes are zero, ``dI`` and ``dII / da10`` vanish (both are first order in the slopes),
so ``grad k1`` is 2 on ``a20`` and ``grad k2`` is 2 on ``a02``, zero elsewhere; higher-order
coefficients do not enter. The bound on ``k1`` is ``sqrt(grad k1^T F^+ grad k1)``.

At an umbilic (``k1 == k2``, e.g. a sphere) the eigenvectors are not unique, nor is the
eigenvalue gradient, and the sorted eigenvalues are not differentiable (no unbiased
estimator of them exists near there). :func:`cramer_rao` then uses the frame's ``d1, d2``
as the eigenvectors: ``k1_std`` and ``k2_std`` are the bounds on the normal curvatures
``2 a20`` along ``d1`` and ``2 a02`` along ``d2``, the limit of the bound as ``k1 - k2 -> 0``
with those principal directions. The frame-independent figure there is the bound on the
mean curvature ``H = a20 + a02``: ``coefficient_bound(..., {(2, 0): 1, (0, 2): 1})``.

Degenerate layouts
------------------
``k1, k2`` are estimable when their gradients lie in ``F``'s row space; the bound uses the
pseudo-inverse ``F^+`` (any unbiased estimator of an estimable function obeys it), so a
layout that leaves other parameters undetermined (two curves: ``a11``; a curve with fewer
points than its terms) still gets a bound when ``k1, k2`` do not depend on them. A gradient
outside the row space (e.g. all curves along one line) raises ``ValueError``.
:attr:`CurvatureBound.n_parameters` is the rank of ``F``.

Conditioning: ``x, y`` (and so ``t``) are divided by the layout radius ``R`` (the largest
distance of a point from ``p`` in the tangent plane) before the monomials are formed, so
degree 8 over a 100 mm layout stays well conditioned; the rank uses the singular values of
the scaled design.

The degree the truth needs
--------------------------
:func:`truth_degree` is the smallest degree whose least-squares fit of the same model to the
exact points leaves an RMS residual of at most ``sigma / 10``: below that the model error is small
against the noise, so the bound of that degree is the floor for this layout and noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .geometry import to_local

#: Singular values of the scaled design below this fraction of the largest count as zero
#: (the rank of the Fisher information).
RANK_RTOL = 1e-10

#: A curvature gradient whose part outside the Fisher information's row space exceeds this
#: fraction of its norm is not determined by the layout.
ROW_SPACE_RTOL = 1e-6

#: Largest deviation of the frame's rotation from orthonormal, and of its last row from
#: ``(0, 0, 0, 1)``.
FRAME_ATOL = 1e-6

#: :func:`truth_degree` accepts a degree whose RMS residual is at most this fraction of sigma.
TRUTH_RESIDUAL_FRACTION = 0.1

#: Fewest points accepted: the quadratic model's six parameters.
MIN_POINTS = 6


@dataclass(frozen=True)
class CurvatureBound:
    """Cramér-Rao lower bounds on the principal curvatures for one layout and noise level.

    Attributes
    ----------
    k1_std : float
        Lower bound on the standard deviation of an unbiased estimate of ``k1``, 1/mm.
    k2_std : float
        The same for ``k2``, 1/mm. At an umbilic both are the bounds on the normal
        curvatures along the frame's ``d1`` and ``d2`` (module docstring).
    degree : int
        Highest order of the local polynomial model (shared quadratic, per-curve orders
        3 to ``degree``).
    n_points : int
        Number of points in the layout.
    n_parameters : int
        Identifiable parameters: the rank of the Fisher information (at most
        ``6 + n_curves (degree - 2)``; that for curves in distinct directions).
    k1_k2_correlation : float
        Correlation of the errors of ``k1`` and ``k2`` in the bound's covariance (an
        efficient estimator's): with the two stds, the whole 2 x 2 bound (0 when a std is 0).
    """

    k1_std: float
    k2_std: float
    degree: int
    n_points: int
    n_parameters: int
    k1_k2_correlation: float = 0.0

    @property
    def covariance(self) -> np.ndarray:
        """The ``(2, 2)`` bound on the covariance of ``(k1, k2)``, 1/mm^2."""
        c = self.k1_k2_correlation * self.k1_std * self.k2_std
        return np.array([[self.k1_std**2, c], [c, self.k2_std**2]])


def _as_int(value: object, name: str, minimum: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {value}")
    return int(value)


def _as_float(value: object, name: str, minimum: float | None = None) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    if minimum is not None and v < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {v}")
    return v


def _layout(points: object, curve_index: object, frame: object) -> tuple[np.ndarray, np.ndarray, int]:
    """Validate the layout: its points in the frame ``(n, 3)`` mm, the curve index ``(n,)``
    and the number of curves."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {pts.shape}")
    if len(pts) < MIN_POINTS:
        raise ValueError(
            f"points has {len(pts)} points; at least {MIN_POINTS} are needed for the six "
            "parameters of even the quadratic model"
        )
    if not np.isfinite(pts).all():
        rows = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
        raise ValueError(f"points has NaN or inf in rows {rows[:10].tolist()}")
    idx = np.asarray(curve_index)
    if idx.shape != (len(pts),):
        raise ValueError(f"curve_index must have shape ({len(pts)},) like points, got {idx.shape}")
    if not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"curve_index must hold integers, got dtype {idx.dtype}")
    m = np.asarray(frame, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"frame must have shape (4, 4), got {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError("frame contains NaN or inf")
    if np.abs(m[3] - [0.0, 0.0, 0.0, 1.0]).max() > FRAME_ATOL:
        raise ValueError(f"frame's last row must be (0, 0, 0, 1), got {m[3].tolist()}")
    rot = m[:3, :3]
    if np.abs(rot.T @ rot - np.eye(3)).max() > FRAME_ATOL:
        raise ValueError("frame's columns d1, d2, normal must be orthonormal")
    local = to_local(m, pts)
    return local, idx, int(len(np.unique(idx)))


def _check_coefficients(
    coefficients: Mapping[tuple[int, int], float] | None, k1: float, k2: float
) -> dict[tuple[int, int], float]:
    """The truth's Monge coefficients in the frame: the quadratic part and ``coefficients``."""
    truth = {(2, 0): 0.5 * k1, (0, 2): 0.5 * k2}
    if coefficients is None:
        return truth
    if not isinstance(coefficients, Mapping):
        raise ValueError(f"coefficients must be a dict {{(i, j): a_ij}}, got {type(coefficients).__name__}")
    fixed = {(0, 0): 0.0, (1, 0): 0.0, (0, 1): 0.0, (2, 0): 0.5 * k1, (1, 1): 0.0, (0, 2): 0.5 * k2}
    scale = max(abs(k1), abs(k2), 1e-300)
    for key, value in coefficients.items():
        if (
            not isinstance(key, tuple)
            or len(key) != 2
            or not all(isinstance(e, (int, np.integer)) and e >= 0 for e in key)
        ):
            raise ValueError(f"coefficients keys must be exponent pairs (i, j) >= 0, got {key!r}")
        a = _as_float(value, f"coefficients[{key}]")
        if key in fixed:
            # The frame and k1, k2 fix the low orders; accept them only when they agree.
            if abs(a - fixed[key]) > 1e-9 * scale:
                raise ValueError(
                    f"coefficients[{key}] = {a} disagrees with the Darboux frame and k1, k2 "
                    f"(expected {fixed[key]}); give only the orders >= 3"
                )
            continue
        truth[(int(key[0]), int(key[1]))] = a
    return truth


def _slopes(xy: np.ndarray, truth: Mapping[tuple[int, int], float]) -> np.ndarray:
    """``|grad f|^2`` ``(n,)`` of the truth's polynomial at ``xy`` ``(n, 2)`` mm."""
    fx, fy = np.zeros(len(xy)), np.zeros(len(xy))
    x, y = xy[:, 0], xy[:, 1]
    for (i, j), a in truth.items():
        if i:
            fx += a * i * x ** (i - 1) * y**j
        if j:
            fy += a * j * x**i * y ** (j - 1)
    return fx**2 + fy**2


def _curvature_gradient(jet: np.ndarray, v: np.ndarray) -> tuple[float, np.ndarray]:
    """A principal curvature and its gradient with respect to the 2-jet of the graph.

    Parameters
    ----------
    jet : (5,) float
        ``(a10, a01, a20, a11, a02)`` of ``z = f(x, y)`` at the origin (slopes
        dimensionless, second-order coefficients 1/mm).
    v : (2,) float
        An eigenvector of ``II v = k I v`` (any scale; normalised here so ``v^T I v = 1``).

    Returns
    -------
    k : float
        The eigenvalue, 1/mm.
    gradient : (5,) float
        ``dk / d(a10, a01, a20, a11, a02)``. The slope entries vanish at zero slope.
    """
    fx, fy, a20, a11, a02 = jet
    w = 1.0 + fx * fx + fy * fy
    first = np.array([[1.0 + fx * fx, fx * fy], [fx * fy, 1.0 + fy * fy]])
    second = np.array([[2.0 * a20, a11], [a11, 2.0 * a02]]) / np.sqrt(w)
    v = np.asarray(v, dtype=np.float64)
    v = v / np.sqrt(v @ first @ v)
    k = float(v @ second @ v)
    d_first = [
        np.array([[2.0 * fx, fy], [fy, 0.0]]),
        np.array([[0.0, fx], [fx, 2.0 * fy]]),
        np.zeros((2, 2)),
        np.zeros((2, 2)),
        np.zeros((2, 2)),
    ]
    d_second = [
        -fx / w * second,
        -fy / w * second,
        np.array([[2.0, 0.0], [0.0, 0.0]]) / np.sqrt(w),
        np.array([[0.0, 1.0], [1.0, 0.0]]) / np.sqrt(w),
        np.array([[0.0, 0.0], [0.0, 2.0]]) / np.sqrt(w),
    ]
    grad = np.array([v @ (ds - k * df) @ v for df, ds in zip(d_first, d_second)])
    return k, grad


#: The shared part of the model: the tangent plane and the quadratic, ``a_ij`` with
#: ``i + j <= 2``.
SHARED = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))


def _curve_directions(xy: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Curve labels ``(c,)`` and each curve's direction ``(c, 2)`` in the tangent plane.

    The direction is the principal axis of the curve's ``(x, y)`` about ``p`` (uncentred):
    for a section symmetric about ``p`` its tangent there. The model only needs
    ``t = (x, y) . u`` to be a parameter along the curve, which any direction not across it
    is.
    """
    labels = np.unique(index)
    directions = np.zeros((len(labels), 2))
    for n, label in enumerate(labels):
        part = xy[index == label]
        if not np.any(part):
            raise ValueError(f"curve_index {label}: all its points lie on the normal through p")
        directions[n] = np.linalg.svd(part, full_matrices=False)[2][0]
    return labels, directions


def _design(
    xy: np.ndarray, index: np.ndarray, degree: int, radius: float
) -> tuple[np.ndarray, tuple]:
    """The model's ``(n, P)`` design in coordinates scaled by ``radius``, and its columns.

    Columns: the shared ``(x / R)^i (y / R)^j``, ``i + j <= 2`` (labelled ``(i, j)``), then
    for each curve ``c`` and ``m = 3 .. degree`` the per-curve ``(t_c / R)^m`` on that
    curve's points, zero elsewhere (labelled ``("curve", c, m)``).
    """
    uv = xy / radius
    columns = [uv[:, 0] ** i * uv[:, 1] ** j for i, j in SHARED]
    labels: list = list(SHARED)
    curves, directions = _curve_directions(xy, index)
    for label, u in zip(curves, directions):
        on = (index == label).astype(np.float64)
        t = uv @ u
        for m in range(3, degree + 1):
            columns.append(on * t**m)
            labels.append(("curve", int(label), m))
    return np.column_stack(columns), tuple(labels)


class _Information:
    """The whitened root of the Fisher information (unit sigma) in scaled coordinates."""

    def __init__(
        self,
        local: np.ndarray,
        index: np.ndarray,
        truth: Mapping[tuple[int, int], float],
        degree: int,
    ):
        xy = local[:, :2]
        self.radius = float(np.max(np.linalg.norm(xy, axis=1)))
        if not self.radius > 0.0:
            raise ValueError("points all lie on the frame's normal through p: the layout has no extent")
        self.degree = degree
        design, self.labels = _design(xy, index, degree, self.radius)
        root = design / np.sqrt(1.0 + _slopes(xy, truth))[:, None]
        _, s, vt = np.linalg.svd(root, full_matrices=False)
        self.rank = int(np.sum(s > RANK_RTOL * s[0]))
        self.singular, self.rows = s[: self.rank], vt[: self.rank]

    def error_vector(self, gradient: Mapping[tuple[int, int], float], sigma: float, what: str, detail: str) -> np.ndarray:
        """The bound's error of a function of ``a`` with ``gradient`` (over the shared ``a_ij``),
        as a vector over the information's principal directions: its norm is the bound on the
        function's std, and two functions' vectors' dot product their covariance."""
        c = np.zeros(len(self.labels))
        for (i, j), g in gradient.items():
            if (i, j) not in SHARED:
                raise ValueError(
                    f"gradient names a_{i}{j}; only the shared coefficients a_ij, i + j <= 2, "
                    "are parameters of the model (higher orders are per curve)"
                )
            c[SHARED.index((i, j))] = g / self.radius ** (i + j)  # d/db_ij, b_ij = a_ij R^(i+j)
        norm = float(np.linalg.norm(c))
        if norm == 0.0:
            return np.zeros(self.rank)
        proj = self.rows @ c
        outside = float(np.linalg.norm(c - self.rows.T @ proj))
        if outside > ROW_SPACE_RTOL * norm:
            raise ValueError(
                f"the layout cannot determine {what}: {detail}; its gradient is outside the "
                "Fisher information's row space (the curves see too few directions of the "
                "tangent plane, e.g. all run along one line, or there are too few points)"
            )
        return sigma * proj / self.singular


def _prepare(points, curve_index, frame, k1, k2, sigma, degree, coefficients):
    local, index, n_curves = _layout(points, curve_index, frame)
    k1 = _as_float(k1, "k1")
    k2 = _as_float(k2, "k2")
    sigma = _as_float(sigma, "sigma", 0.0)
    degree = _as_int(degree, "degree", 2)
    truth = _check_coefficients(coefficients, k1, k2)
    info = _Information(local, index, truth, degree)
    detail = (
        f"{len(local)} points on {n_curves} curve(s), degree-{degree} model, Fisher "
        f"information of rank {info.rank} of {len(info.labels)}"
    )
    return info, k1, k2, sigma, degree, detail


def cramer_rao(
    points: np.ndarray,
    curve_index: np.ndarray,
    frame: np.ndarray,
    k1: float,
    k2: float,
    sigma: float,
    degree: int,
    coefficients: dict | None = None,
) -> CurvatureBound:
    """Cramér-Rao lower bounds on ``k1`` and ``k2`` for exact points and isotropic noise.

    Parameters
    ----------
    points : (n, 3) float
        Exact (noise-free) contact positions of all data curves, world coordinates, mm.
    curve_index : (n,) int
        The curve each point belongs to: each curve has its own terms of orders 3 to
        ``degree`` (module docstring).
    frame : (4, 4) float
        The true Darboux frame, frame -> world (columns ``d1, d2, normal, p``), as
        :attr:`toolkit.estimate.CurvatureEstimate.frame`.
    k1, k2 : float
        True principal curvatures along ``d1`` and ``d2``, 1/mm (convex negative).
    sigma : float
        Std of the independent Gaussian noise on each coordinate of each point, mm
        (``>= 0``; 0 gives zero bounds, after the estimability check).
    degree : int
        Highest order of the local polynomial model, ``>= 2`` (2: the quadratic alone).
    coefficients : dict of (int, int) -> float, optional
        The truth's Monge coefficients ``a_ij`` of orders ``>= 3`` in the frame
        (mm^(1 - i - j)); they only refine the slopes in the weights (module docstring).
        Orders <= 2 may be given if they agree with the frame and ``k1, k2``.

    Returns
    -------
    CurvatureBound

    Raises
    ------
    ValueError
        Bad shapes or values (naming the argument), fewer than 6 points, or a layout that
        cannot determine ``k1`` or ``k2`` with this model (e.g. all curves along one line).
    """
    info, k1, k2, sigma, degree, detail = _prepare(
        points, curve_index, frame, k1, k2, sigma, degree, coefficients
    )
    # At the truth the eigenvectors are the frame's axes (also the choice at an umbilic).
    jet = np.array([0.0, 0.0, 0.5 * k1, 0.0, 0.5 * k2])
    errors = []
    for name, v in (("k1", [1.0, 0.0]), ("k2", [0.0, 1.0])):
        _, g = _curvature_gradient(jet, np.array(v))
        gradient = dict(zip([(1, 0), (0, 1), (2, 0), (1, 1), (0, 2)], g))
        errors.append(info.error_vector(gradient, sigma, name, detail))
    s1, s2 = (float(np.linalg.norm(e)) for e in errors)
    return CurvatureBound(
        k1_std=s1,
        k2_std=s2,
        degree=degree,
        n_points=len(np.asarray(points)),
        n_parameters=info.rank,
        k1_k2_correlation=float(errors[0] @ errors[1]) / (s1 * s2) if s1 and s2 else 0.0,
    )


def coefficient_bound(
    points: np.ndarray,
    curve_index: np.ndarray,
    frame: np.ndarray,
    k1: float,
    k2: float,
    sigma: float,
    degree: int,
    gradient: Mapping[tuple[int, int], float],
    coefficients: dict | None = None,
) -> float:
    """Cramér-Rao bound on any function of the Monge coefficients, from its gradient.

    Same model and arguments as :func:`cramer_rao`; ``gradient`` maps exponent pairs
    ``(i, j)`` to ``d(function) / d a_ij`` at the truth. The mean curvature
    ``H = (k1 + k2) / 2 = a20 + a02`` is ``{(2, 0): 1.0, (0, 2): 1.0}``, the normal
    curvature along ``d1`` is ``{(2, 0): 2.0}``.

    Returns
    -------
    float
        Lower bound on the std of an unbiased estimate of the function, in its units
        (1/mm for a curvature).

    Raises
    ------
    ValueError
        As :func:`cramer_rao`, and when ``gradient`` names a coefficient the model lacks.
    """
    info, _, _, sigma, _, detail = _prepare(points, curve_index, frame, k1, k2, sigma, degree, coefficients)
    if not isinstance(gradient, Mapping):
        raise ValueError(f"gradient must be a dict {{(i, j): value}}, got {type(gradient).__name__}")
    clean = {}
    for key, value in gradient.items():
        if not isinstance(key, tuple) or len(key) != 2:
            raise ValueError(f"gradient keys must be exponent pairs (i, j), got {key!r}")
        clean[(int(key[0]), int(key[1]))] = _as_float(value, f"gradient[{key}]")
    return float(np.linalg.norm(info.error_vector(clean, sigma, "this function of the coefficients", detail)))


def truth_degree(
    points: np.ndarray,
    curve_index: np.ndarray,
    frame: np.ndarray,
    sigma: float,
    max_degree: int = 8,
) -> int:
    """The degree of local polynomial the truth needs for this layout and noise.

    The smallest ``d`` in ``2 .. max_degree`` whose least-squares fit of the model of
    :func:`cramer_rao` (shared quadratic, per-curve orders 3 to ``d``; in the frame,
    coordinates scaled by the layout radius; minimum-norm where the layout leaves
    parameters undetermined, which does not change the residual) leaves an RMS vertical
    residual at the exact points of at most ``sigma / 10``. The vertical residual bounds
    the normal one from above, and on a local layout the two differ by the small slopes
    only. ``max_degree`` when no degree does, and always for ``sigma == 0``.

    Parameters
    ----------
    points : (n, 3) float
        Exact contact positions, world coordinates, mm.
    curve_index : (n,) int
        The curve each point belongs to.
    frame : (4, 4) float
        The true Darboux frame, frame -> world.
    sigma : float
        Noise std per coordinate, mm, ``>= 0``.
    max_degree : int
        Largest degree tried, ``>= 2``.

    Returns
    -------
    int
    """
    local, index, _ = _layout(points, curve_index, frame)
    sigma = _as_float(sigma, "sigma", 0.0)
    max_degree = _as_int(max_degree, "max_degree", 2)
    if sigma == 0.0:
        return max_degree
    xy = local[:, :2]
    radius = float(np.max(np.linalg.norm(xy, axis=1)))
    if not radius > 0.0:
        raise ValueError("points all lie on the frame's normal through p: the layout has no extent")
    for d in range(2, max_degree + 1):
        design, _ = _design(xy, index, d, radius)
        coef, *_ = np.linalg.lstsq(design, local[:, 2], rcond=RANK_RTOL)
        rms = float(np.sqrt(np.mean((local[:, 2] - design @ coef) ** 2)))
        if rms <= TRUTH_RESIDUAL_FRACTION * sigma:
            return d
    return max_degree


def statistical_floor(points: np.ndarray, curve_index: np.ndarray, frame: np.ndarray, k1: float, k2: float,
                      sigma: float) -> CurvatureBound:
    """:func:`cramer_rao` under the model of the degree the truth needs (:func:`truth_degree`):
    the statistical floor of a scene's layout and noise (arguments as there)."""
    return cramer_rao(points, curve_index, frame, k1, k2, sigma, truth_degree(points, curve_index, frame, sigma))
