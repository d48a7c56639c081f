"""Osculating jets: principal curvatures from one polynomial fitted to all points at once.

The estimator comparison's alternative to the three-curve method (as CGAL's jet fitting):
no per-curve fits, no Meusnier step, one least-squares Monge jet over every data point.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .geometry import orthonormal_basis, unit


def osculating_jet(points: np.ndarray, reference: np.ndarray, outward: np.ndarray, degree: int) -> dict[str, Any]:
    """Principal curvatures from a Monge jet fitted to all points at once (as CGAL's jets).

    The frame is the PCA frame of the points about ``reference`` (normal: least variance,
    oriented along ``outward``); ``z = sum_{i+j<=degree} a_ij x^i y^j`` is fitted by least
    squares in scaled coordinates (constant and slope free); the fit is repeated once in the
    frame of the fitted normal. Curvatures come from the shape operator ``I^-1 II`` at the
    origin, in the toolkit's convention.

    Parameters
    ----------
    points : (n, 3) float
        All data points, mm.
    reference : (3,) float
        Where to evaluate, mm.
    outward : (3,) float
        A direction on the outer side.
    degree : int
        Jet degree (2 or 4 in the studies).

    Returns
    -------
    dict
        ``k1, k2`` (1/mm), ``normal, d1, d2`` (3,), ``rank`` and ``n_coefficients`` of the
        last least-squares system (three curves leave a degree >= 3 jet rank-deficient).
    """
    pts = np.asarray(points, float) - np.asarray(reference, float)
    out = unit(np.asarray(outward, float))
    _, vecs = np.linalg.eigh(pts.T @ pts)
    n = vecs[:, 0] if vecs[:, 0] @ out >= 0 else -vecs[:, 0]
    exps = [(k - j, j) for k in range(degree + 1) for j in range(k + 1)]
    for _ in range(2):
        e1, e2 = orthonormal_basis(n)
        x, y, z = pts @ e1, pts @ e2, pts @ n
        rho = float(np.max(np.hypot(x, y))) or 1.0
        design = np.column_stack([(x / rho) ** i * (y / rho) ** j for i, j in exps])
        coef, _, rank, _ = np.linalg.lstsq(design, z, rcond=1e-10)
        a = {e: c / rho ** (e[0] + e[1]) for e, c in zip(exps, coef)}
        zx, zy = a[(1, 0)], a[(0, 1)]
        zxx, zxy, zyy = 2 * a[(2, 0)], a[(1, 1)], 2 * a[(0, 2)]
        g = np.array([-zx, -zy, 1.0]) / np.sqrt(1 + zx * zx + zy * zy)
        n_new = unit(g[0] * e1 + g[1] * e2 + g[2] * n)
        if n_new @ n > np.cos(np.radians(1e-9)):
            break
        n = n_new
    w = np.sqrt(1 + zx * zx + zy * zy)
    first = np.array([[1 + zx * zx, zx * zy], [zx * zy, 1 + zy * zy]])
    second = np.array([[zxx, zxy], [zxy, zyy]]) / w
    vals, vecs2 = np.linalg.eig(np.linalg.solve(first, second))
    vals, vecs2 = vals.real, vecs2.real
    order = np.argsort(vals)[::-1]
    k1, k2 = float(vals[order[0]]), float(vals[order[1]])
    u = vecs2[:, order[0]]
    d1 = unit(u[0] * (e1 + zx * n) + u[1] * (e2 + zy * n))
    normal = unit(np.cross(e1 + zx * n, e2 + zy * n))
    d1 = unit(d1 - normal * (d1 @ normal))
    return {"k1": k1, "k2": k2, "normal": normal, "d1": d1, "d2": np.cross(normal, d1),
            "rank": int(rank), "n_coefficients": len(exps)}
