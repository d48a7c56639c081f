"""Cramér-Rao bounds on k1, k2: against a Monte-Carlo of an efficient estimator, invariances,
scaling, nesting of models, degenerate layouts and the degree the truth needs."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit import analytic
from toolkit.bounds import (
    CurvatureBound,
    _curvature_gradient,
    coefficient_bound,
    cramer_rao,
    truth_degree,
)
from toolkit.geometry import frame_matrix


def line_layout(azimuths_deg, half: float, n: int, k1: float, k2: float):
    """Exact points on ``z = (k1 x^2 + k2 y^2) / 2`` along lines through the origin, in the
    frame = world (identity frame): points ``(3 n, 3)``, curve_index, frame."""
    t = np.linspace(-half, half, n)
    pts, idx = [], []
    for c, az in enumerate(np.radians(azimuths_deg)):
        x, y = t * np.cos(az), t * np.sin(az)
        pts.append(np.column_stack([x, y, 0.5 * (k1 * x**2 + k2 * y**2)]))
        idx.append(np.full(n, c))
    return np.concatenate(pts), np.concatenate(idx), np.eye(4)


def analytic_layout(seed: int, n: int, family: str = "ellipsoid"):
    """A random scene as in ``benchmarks/bench_estimator.py``: exact curves on an analytic
    surface in a random pose, 60 deg apart, tilted up to 25 deg."""
    rng = np.random.default_rng(seed)
    surface, p = analytic.random_case(rng, family)
    exact = analytic.exact_curvature(surface, p[None])
    kmax = max(abs(exact.k1[0]), abs(exact.k2[0]))
    azimuths = rng.uniform(0, 180) + np.array([0.0, 60.0, 120.0]) + rng.uniform(-5, 5, 3)
    tilts = rng.uniform(-25.0, 25.0, 3)
    curves = analytic.exact_curves(surface, p, azimuths, tilts, min(15.0, 0.35 / kmax), n)
    points = np.concatenate([c.points for c in curves])
    index = np.concatenate([np.full(len(c.points), i) for i, c in enumerate(curves)])
    frame = frame_matrix(exact.d1[0], exact.d2[0], exact.normal[0], p)
    return points, index, frame, float(exact.k1[0]), float(exact.k2[0])


def test_bound_matches_monte_carlo_of_efficient_least_squares():
    # z = (k1 x^2 + k2 y^2)/2 on three lines 60 deg apart, |k| r <= 0.05: slopes <= 0.05, so
    # the normal-distance bound exceeds the z-noise one by at most ~0.1% (module docstring),
    # well below the Monte-Carlo error. Noise along z only: ordinary least squares of z on
    # (1, x, y, x^2, xy, y^2) is then the exact efficient estimator of anything linear in
    # the coefficients, H = a20 + a02 among them; k1, k2 (eigenvalues of the fitted Hessian)
    # are efficient to first order as std(k) ~ 2e-5 << k1 - k2 = 8e-3 1/mm.
    k1, k2, sigma = 0.005, -0.003, 0.002
    points, index, frame = line_layout([0.0, 60.0, 120.0], 10.0, 41, k1, k2)
    bound = cramer_rao(points, index, frame, k1, k2, sigma, 2)
    h_bound = coefficient_bound(points, index, frame, k1, k2, sigma, 2, {(2, 0): 1.0, (0, 2): 1.0})
    assert bound.n_parameters == 6 and bound.n_points == 123 and bound.degree == 2

    n_draws = 4000
    rng = np.random.default_rng(20261216)
    x, y = points[:, 0], points[:, 1]
    design = np.column_stack([np.ones_like(x), x, y, x**2, x * y, y**2])
    z = points[:, 2] + rng.normal(0.0, sigma, (n_draws, len(points)))
    a = np.linalg.lstsq(design, z.T, rcond=None)[0]  # (6, n_draws)
    hessian = np.stack([[2 * a[3], a[4]], [a[4], 2 * a[5]]]).transpose(2, 0, 1)
    k = np.linalg.eigvalsh(hessian)  # ascending: k2, k1
    h = a[3] + a[5]
    # The std of a sample std over N draws is about std / sqrt(2 N): 1.1% at N = 4000.
    assert np.std(h, ddof=1) == pytest.approx(h_bound, rel=0.04)
    assert np.std(k[:, 1], ddof=1) == pytest.approx(bound.k1_std, rel=0.05)
    assert np.std(k[:, 0], ddof=1) == pytest.approx(bound.k2_std, rel=0.05)
    # ... and the estimator is (nearly) unbiased, as the bound assumes.
    assert abs(np.mean(k[:, 1]) - k1) < 4 * bound.k1_std / np.sqrt(n_draws)


def test_covariance_matches_monte_carlo_on_a_lopsided_layout():
    # As above, on lines 0, 25 and 70 deg, where the errors of k1 and k2 are correlated (on
    # lines 60 deg apart they are nearly not): the bound's k1-k2 correlation against the
    # sample correlation of the efficient estimator (whose std is (1 - r^2) / sqrt(N) < 0.016).
    k1, k2, sigma = 0.005, -0.003, 0.002
    points, index, frame = line_layout([0.0, 25.0, 70.0], 10.0, 41, k1, k2)
    bound = cramer_rao(points, index, frame, k1, k2, sigma, 2)
    assert abs(bound.k1_k2_correlation) > 0.2
    rng = np.random.default_rng(20261217)
    x, y = points[:, 0], points[:, 1]
    design = np.column_stack([np.ones_like(x), x, y, x**2, x * y, y**2])
    a = np.linalg.lstsq(design, (points[:, 2] + rng.normal(0.0, sigma, (4000, len(points)))).T, rcond=None)[0]
    k = np.linalg.eigvalsh(np.stack([[2 * a[3], a[4]], [a[4], 2 * a[5]]]).transpose(2, 0, 1))
    assert np.corrcoef(k[:, 1], k[:, 0])[0, 1] == pytest.approx(bound.k1_k2_correlation, abs=0.05)
    assert np.cov(k[:, 1], k[:, 0]) == pytest.approx(bound.covariance, rel=0.08)


def test_invariant_to_rigid_motion_and_linear_in_sigma():
    points, index, frame, k1, k2 = analytic_layout(3, 41)
    base = cramer_rao(points, index, frame, k1, k2, 0.01, 4)
    rng = np.random.default_rng(5)
    motion = np.eye(4)
    motion[:3, :3] = analytic.random_rotation(rng)
    motion[:3, 3] = rng.normal(0.0, 100.0, 3)
    moved = cramer_rao(points @ motion[:3, :3].T + motion[:3, 3], index, motion @ frame, k1, k2, 0.01, 4)
    assert moved.k1_std == pytest.approx(base.k1_std, rel=1e-9)
    assert moved.k2_std == pytest.approx(base.k2_std, rel=1e-9)
    assert moved.n_parameters == base.n_parameters
    doubled = cramer_rao(points, index, frame, k1, k2, 0.02, 4)
    assert doubled.k1_std == pytest.approx(2 * base.k1_std, rel=1e-12)
    assert doubled.k2_std == pytest.approx(2 * base.k2_std, rel=1e-12)
    assert cramer_rao(points, index, frame, k1, k2, 0.0, 4).k1_std == 0.0


@pytest.mark.parametrize("family", analytic.FAMILIES)
def test_analytic_scenes_finite_and_fall_as_one_over_root_n(family):
    sigma = 0.01
    few = analytic_layout(11, 41, family)
    many = analytic_layout(11, 161, family)  # same curves, four times the points
    degree = truth_degree(few[0], few[1], few[2], sigma)
    assert 2 <= degree <= 8
    b_few = cramer_rao(*few[:3], few[3], few[4], sigma, degree)
    b_many = cramer_rao(*many[:3], many[3], many[4], sigma, degree)
    for b in (b_few, b_many):
        assert np.isfinite([b.k1_std, b.k2_std]).all() and min(b.k1_std, b.k2_std) > 0
        # three curves: 6 parameters for the quadratic part, three per higher order
        assert b.n_parameters == 6 + 3 * (degree - 2)
    expected = np.sqrt(len(many[0]) / len(few[0]))
    assert b_few.k1_std / b_many.k1_std == pytest.approx(expected, rel=0.1)
    assert b_few.k2_std / b_many.k2_std == pytest.approx(expected, rel=0.1)


def test_more_parameters_cannot_lower_the_floor():
    points, index, frame, k1, k2 = analytic_layout(2, 41, "quartic")
    previous = None
    for degree in (2, 3, 4, 6, 8):
        b = cramer_rao(points, index, frame, k1, k2, 0.01, degree)
        if previous is not None:
            assert b.k1_std >= previous.k1_std * (1 - 1e-9)
            assert b.k2_std >= previous.k2_std * (1 - 1e-9)
        previous = b
    b2 = cramer_rao(points, index, frame, k1, k2, 0.01, 2)
    b4 = cramer_rao(points, index, frame, k1, k2, 0.01, 4)
    assert b4.k1_std > b2.k1_std and b4.k2_std > b2.k2_std


def test_degree_eight_over_a_hundred_mm_is_conditioned():
    points, index, frame = line_layout([10.0, 75.0, 130.0], 100.0, 101, 0.002, -0.001)
    b = cramer_rao(points, index, frame, 0.002, -0.001, 0.01, 8)
    assert b.n_parameters == 6 + 3 * 6
    assert np.isfinite([b.k1_std, b.k2_std]).all()
    # the quadratic model's bound is the smaller, and both are of sensible size
    b2 = cramer_rao(points, index, frame, 0.002, -0.001, 0.01, 2)
    assert b2.k1_std <= b.k1_std < 1e3 * b2.k1_std


def test_curves_along_one_line_raise():
    points, index, frame = line_layout([30.0, 30.0, 30.0], 10.0, 41, 0.01, -0.02)
    for degree in (2, 4):
        with pytest.raises(ValueError, match="cannot determine k1.*one line"):
            cramer_rao(points, index, frame, 0.01, -0.02, 0.01, degree)
    # along d1 itself k1 is seen, k2 is not
    points, index, frame = line_layout([0.0, 0.0, 0.0], 10.0, 41, 0.01, -0.02)
    with pytest.raises(ValueError, match="cannot determine k2.*rank 3 of 6"):
        cramer_rao(points, index, frame, 0.01, -0.02, 0.01, 2)
    # two lines leave the quadratic's a11 unseen but k1, k2 only need a20, a02 at the truth
    points, index, frame = line_layout([0.0, 90.0], 10.0, 41, 0.01, -0.02)
    assert cramer_rao(points, index, frame, 0.01, -0.02, 0.01, 2).n_parameters == 5


def test_umbilic_sphere_uses_normal_curvatures_along_the_frame_axes():
    surface, p = analytic.Sphere(40.0), np.array([0.0, 0.0, 40.0])
    exact = analytic.exact_curvature(surface, p[None])
    curves = analytic.exact_curves(surface, p, (0.0, 60.0, 120.0), None, 8.0, 41)
    points = np.concatenate([c.points for c in curves])
    index = np.repeat(np.arange(3), 41)
    frame = frame_matrix(exact.d1[0], exact.d2[0], exact.normal[0], p)
    k = float(exact.k1[0])
    b = cramer_rao(points, index, frame, k, k, 0.01, 4)
    along_d1 = coefficient_bound(points, index, frame, k, k, 0.01, 4, {(2, 0): 2.0})
    along_d2 = coefficient_bound(points, index, frame, k, k, 0.01, 4, {(0, 2): 2.0})
    mean = coefficient_bound(points, index, frame, k, k, 0.01, 4, {(2, 0): 1.0, (0, 2): 1.0})
    assert (b.k1_std, b.k2_std) == pytest.approx((along_d1, along_d2), rel=1e-12)
    assert 0 < mean < max(b.k1_std, b.k2_std)


def test_curvature_gradient_against_finite_differences():
    def eigen(jet):
        fx, fy, a20, a11, a02 = jet
        first = np.array([[1 + fx * fx, fx * fy], [fx * fy, 1 + fy * fy]])
        second = np.array([[2 * a20, a11], [a11, 2 * a02]]) / np.sqrt(1 + fx * fx + fy * fy)
        vals, vecs = np.linalg.eig(np.linalg.solve(first, second))
        order = np.argsort(vals.real)[::-1]
        return vals.real[order], vecs.real[:, order]

    for jet in ([0.0, 0.0, 0.01, 0.0, -0.02], [0.3, -0.2, 0.01, 0.004, -0.02]):
        jet = np.array(jet)
        vals, vecs = eigen(jet)
        for m in range(2):
            k, grad = _curvature_gradient(jet, vecs[:, m])
            assert k == pytest.approx(vals[m], rel=1e-12)
            h = 1e-7
            numeric = [(eigen(jet + h * e)[0][m] - eigen(jet - h * e)[0][m]) / (2 * h) for e in np.eye(5)]
            np.testing.assert_allclose(grad, numeric, atol=1e-7)
    # at zero slope the slopes do not enter to first order: grad k1 = 2 on a20 only
    _, grad = _curvature_gradient(np.array([0.0, 0.0, 0.01, 0.0, -0.02]), np.array([1.0, 0.0]))
    np.testing.assert_allclose(grad, [0, 0, 2, 0, 0], atol=1e-15)


def test_truth_degree():
    points, index, frame = line_layout([0.0, 60.0, 120.0], 10.0, 41, 0.01, -0.02)
    assert truth_degree(points, index, frame, 1e-6) == 2
    surface, p = analytic.Sphere(50.0), np.array([0.0, 0.0, 50.0])
    curves = analytic.exact_curves(surface, p, (0.0, 60.0, 120.0), (10.0, -15.0, 5.0), 10.0, 41)
    points = np.concatenate([c.points for c in curves])
    index = np.repeat(np.arange(3), 41)
    frame = np.eye(4)
    frame[:3, 3] = p
    low, lower = truth_degree(points, index, frame, 1e-3), truth_degree(points, index, frame, 1e-6)
    assert 2 < low <= lower <= 8
    assert truth_degree(points, index, frame, 0.0) == 8
    assert truth_degree(points, index, frame, 0.0, max_degree=5) == 5
    assert truth_degree(points, index, frame, 10.0) == 2


@pytest.mark.parametrize(
    "change, match",
    [
        ({"points": np.zeros((5, 2))}, "points must have shape"),
        ({"points": np.zeros((4, 3))}, "points has 4 points"),
        ({"points": "nan"}, "points has NaN"),
        ({"curve_index": np.zeros(3, int)}, "curve_index must have shape"),
        ({"curve_index": "float"}, "curve_index must hold integers"),
        ({"frame": np.eye(3)}, "frame must have shape"),
        ({"frame": 2 * np.eye(4)}, "frame"),
        ({"k1": np.nan}, "k1 must be finite"),
        ({"sigma": -1.0}, "sigma must be >= 0"),
        ({"degree": 1}, "degree must be at least 2"),
        ({"degree": 2.0}, "degree must be an integer"),
        ({"coefficients": {(2, 0): 1.0}}, r"coefficients\[\(2, 0\)\]"),
        ({"coefficients": {"x": 1.0}}, "coefficients keys"),
    ],
)
def test_bad_input_names_the_argument(change, match):
    points, index, frame = line_layout([0.0, 60.0, 120.0], 10.0, 11, 0.01, -0.02)
    args = {"points": points, "curve_index": index, "frame": frame, "k1": 0.01, "k2": -0.02,
            "sigma": 0.01, "degree": 2, "coefficients": None}
    if isinstance(change.get("points"), str):
        points = points.copy()
        points[3, 1] = np.nan
        change = {"points": points}
    if isinstance(change.get("curve_index"), str):
        change = {"curve_index": index.astype(float)}
    args.update(change)
    with pytest.raises(ValueError, match=match):
        cramer_rao(**args)


def test_given_higher_coefficients_refine_the_weights_only_slightly():
    points, index, frame = line_layout([0.0, 60.0, 120.0], 10.0, 41, 0.01, -0.02)
    plain = cramer_rao(points, index, frame, 0.01, -0.02, 0.01, 3)
    refined = cramer_rao(points, index, frame, 0.01, -0.02, 0.01, 3, {(3, 0): 1e-4, (1, 2): -2e-4})
    assert isinstance(refined, CurvatureBound)
    assert refined.k1_std == pytest.approx(plain.k1_std, rel=0.01)
    assert refined.k1_std != plain.k1_std


def test_on_lines_through_p_equals_the_two_dimensional_polynomial_bound():
    # On straight lines through p the per-curve terms of order m span what the 2-D
    # polynomial's order-m part shows on those lines, so the two models give one bound.
    # The 2-D one here: F from all monomials x^i y^j, i + j <= degree, and its pseudo-inverse.
    k1, k2, sigma, degree = 0.01, -0.02, 0.01, 5
    points, index, frame = line_layout([15.0, 70.0, 140.0], 10.0, 41, k1, k2)
    b = cramer_rao(points, index, frame, k1, k2, sigma, degree)
    x, y = points[:, 0] / 10.0, points[:, 1] / 10.0
    exps = [(m - j, j) for m in range(degree + 1) for j in range(m + 1)]
    slope2 = (k1 * points[:, 0]) ** 2 + (k2 * points[:, 1]) ** 2
    g = np.column_stack([x**i * y**j for i, j in exps]) / np.sqrt(1 + slope2)[:, None]
    f_plus = np.linalg.pinv(g.T @ g, rcond=1e-12, hermitian=True)
    for (i, j), k_std in (((2, 0), b.k1_std), ((0, 2), b.k2_std)):
        c = np.zeros(len(exps))
        c[exps.index((i, j))] = 2.0 / 10.0**2
        assert sigma * np.sqrt(c @ f_plus @ c) == pytest.approx(k_std, rel=1e-6)
    assert b.n_parameters == 6 + 3 * (degree - 2)
