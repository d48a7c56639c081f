"""Monge patch fitting, TAGC and the regularised fit, against exact geometry."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import integrate

from toolkit import analytic, estimate_curvature, fit_patch, patch
from toolkit.patch import _LeastSquares, _Objective, _objective_mm, _third, artificial_points, monomials

NECK = analytic.Torus(81.7, 23.6)  # inner equator: k = -1/23.6 = -0.0424, 1/58.1 = 0.0172
NECK_P = np.array([58.1, 0.0, 0.0])


def test_monomials_order():
    assert monomials(4) == [(3, 0), (2, 1), (1, 2), (0, 3), (4, 0), (3, 1), (2, 2), (1, 3), (0, 4)]
    assert len(monomials(5)) == 15


def quartic_surface():
    coefficients = {(2, 0): -0.02, (0, 2): 0.01, (3, 0): 2e-4, (2, 1): -1e-4, (0, 3): 1.5e-4,
                    (4, 0): 1e-5, (2, 2): -2e-5, (1, 3): 5e-6, (0, 4): 1e-5}
    return analytic.PolynomialGraph(coefficients), coefficients


def test_exact_quartic_is_recovered_by_plain_least_squares():
    surface, coefficients = quartic_surface()
    # Six tilted planes: the projections are curved enough to determine all nine coefficients.
    curves = analytic.exact_curves(surface, [0, 0, 0], (0, 30, 60, 90, 120, 150),
                                   (20, -15, 25, -20, 15, -25), 10.0, 41)
    est = estimate_curvature(curves, [0, 0, 0])
    patch = fit_patch(curves, est, tagc_weight=0.0)
    assert patch.method == "lstsq" and patch.rank == 9
    pts = np.vstack([c.points for c in curves])
    assert patch.mean_abs_error(pts) < 1e-5
    # Between the curves too: points of the true surface over a grid.
    x, y = (g.ravel() for g in np.meshgrid(np.linspace(-5, 5, 11), np.linspace(-5, 5, 11)))
    on_surface = np.column_stack([x, y, np.zeros_like(x)])
    on_surface[:, 2] = -surface.value(on_surface)  # F = z - f(x, y)
    assert patch.mean_abs_error(on_surface) < 1e-4
    assert patch.coefficients[(2, 0)] == pytest.approx(est.k1 / 2)
    assert patch.coefficients[(0, 2)] == pytest.approx(est.k2 / 2)
    assert patch.coefficients[(1, 1)] == 0.0
    # Every coefficient is the quartic's own in the estimate's frame: x along d1 = +-y, y
    # along d2 = +-x, z along the normal (+-z), so x^a y^b carries c_(b, a) with those signs.
    # Measured: within 6e-6 relative, and 2.4e-11 where the quartic has none.
    s1, s2, sn = np.sign(est.d1[1]), np.sign(est.d2[0]), np.sign(est.normal[2])
    assert abs(est.d1[1]) > 1 - 1e-9 and abs(est.d2[0]) > 1 - 1e-9 and abs(est.normal[2]) > 1 - 1e-9
    for (a, b), value in patch.coefficients.items():
        expected = sn * coefficients.get((b, a), 0.0) * s2**b * s1**a
        assert value == pytest.approx(expected, rel=1e-4, abs=1e-9), (a, b)


def test_mean_abs_error_is_equation_3_5():
    curves = analytic.exact_curves(NECK, NECK_P, (10, 70, 130), None, 12.0, 19)
    est = estimate_curvature(curves, NECK_P)
    patch = fit_patch(curves, est)
    pts = np.vstack([c.points for c in curves]) + [0.0, 0.0, 0.3]
    local = est.to_frame(pts)
    manual = np.mean(np.abs(patch.height(local[:, 0], local[:, 1]) - local[:, 2]))
    assert patch.mean_abs_error(pts) == pytest.approx(manual, rel=1e-12)
    np.testing.assert_allclose(patch.to_world(patch.to_frame(pts)), pts, atol=1e-9)


def test_tagc_matches_independent_quadrature():
    # A paraboloid of revolution: the plain fit has (numerically) zero free coefficients, so
    # TAGC = integral over the domain of k^2 / (1 + k^2 r^2)^(3/2).
    k = -0.05
    surface = analytic.PolynomialGraph({(2, 0): k / 2, (0, 2): k / 2})
    curves = analytic.exact_curves(surface, [0, 0, 0], (0, 60, 120), None, 8.0, 41)
    est = estimate_curvature(curves, [0, 0, 0])
    patch = fit_patch(curves, est, tagc_weight=0.0, grid_spacing=0.05)
    assert np.max(np.abs(patch.free_coefficients)) < 1e-8
    dom = patch.domain

    def integrand(y, x):
        return k * k / (1 + k * k * (x * x + y * y)) ** 1.5

    total = 0.0
    for a, b in zip(dom, np.roll(dom, -1, axis=0)):  # fan of triangles from the origin
        tri = np.array([[0.0, 0.0], a, b])
        total += _triangle_integral(integrand, tri)
    assert patch.tagc == pytest.approx(total, rel=2e-3)


def _triangle_integral(f, tri):
    # Map the unit triangle (u, v), 0 <= v <= 1 - u, onto ``tri``.
    o, e1, e2 = tri[0], tri[1] - tri[0], tri[2] - tri[0]
    jac = abs(e1[0] * e2[1] - e1[1] * e2[0])
    val, _ = integrate.dblquad(
        lambda v, u: f(*(o + u * e1 + v * e2)[::-1]), 0, 1, 0, lambda u: 1 - u, epsabs=1e-12
    )
    return val * jac


def test_tagc_gradient_matches_finite_differences():
    curves = analytic.exact_curves(NECK, NECK_P, (10, 70, 130), None, 12.0, 19)
    patch = fit_patch(curves, estimate_curvature(curves, NECK_P), tagc_weight=0.0)
    tagc = patch._tagc
    b = patch._scaled + np.random.default_rng(0).normal(0, 0.05, patch._scaled.shape)
    signs = tagc.signs(b)
    _, grad = tagc.value_grad(b, signs)
    eps = 1e-7
    numeric = np.array([(tagc.value(b + eps * e, signs) - tagc.value(b - eps * e, signs)) / (2 * eps)
                        for e in np.eye(len(b))])
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-9)


def neck_scene(seed: int, noise: float = 0.05):
    """Thesis Table 3.1 layout: 3 x 19 data points over +-12 mm, 9 verification curves."""
    rng = np.random.default_rng(seed)
    az0 = rng.uniform(0, 180)
    data = analytic.exact_curves(NECK, NECK_P, az0 + np.array([0.0, 60.0, 120.0]), None, 12.0, 19)
    verify = analytic.exact_curves(NECK, NECK_P, az0 + np.arange(9) * 20.0 + 10.0, None, 11.0, 19)
    data = [c.with_points(c.points + rng.normal(0, noise, c.points.shape)) for c in data]
    return data, np.vstack([c.points for c in verify])


def test_regularisation_fixes_folding_at_a_bottle_neck():
    # Table 3.1's experiment on its own estimate, the thesis's per-curve one (the joint fit is
    # 17 % off in k1 on seed 1 of these 19-point curves, the per-curve estimate 13 %)
    ratios = []
    for seed in range(10):
        data, verify = neck_scene(seed)
        est = estimate_curvature(data, NECK_P, estimator="per-curve")
        assert est.k2 == pytest.approx(-0.0424, rel=0.1) and est.k1 == pytest.approx(0.0172, rel=0.15)
        plain = fit_patch(data, est, tagc_weight=0.0)
        reg = fit_patch(data, est, tagc_weight=0.3)
        assert reg.tagc < plain.tagc
        assert reg.converged
        ratios.append(plain.mean_abs_error(verify) / reg.mean_abs_error(verify))
    assert np.median(ratios) >= 3.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_reaches_the_thesis_and_powell_objectives(seed):
    data, _ = neck_scene(seed)
    est = estimate_curvature(data, NECK_P, estimator="per-curve")  # Table 3.1's estimate, as above
    fast = fit_patch(data, est, tagc_weight=0.3)
    thesis = fit_patch(data, est, tagc_weight=0.3, method="thesis", max_iter=300)
    powell = fit_patch(data, est, tagc_weight=0.3, method="powell")
    assert (fast.method, thesis.method, powell.method) == ("fast", "thesis", "powell")
    assert fast.objective <= thesis.objective * (1 + 1e-9)
    assert fast.objective <= powell.objective * (1 + 1e-6)
    # Counted, not timed: the fast fit needs far fewer evaluations of the objective (38-75
    # times fewer on the first 12 seeds, median 45).
    assert 0 < 30 * fast.evaluations <= powell.evaluations


def test_artificial_points_lie_between_the_curves():
    curves = analytic.exact_curves(NECK, NECK_P, (0, 60, 120), None, 12.0, 19)
    est = estimate_curvature(curves, NECK_P)
    local = [est.to_frame(c.points) for c in curves]
    extra = artificial_points(local)
    assert len(extra) == 6 * 3 * 9  # 6 gaps between branches, 3 fractions, 9 radii
    # Branches are 60 deg apart (normal planes, approach along the normal): blends sit in
    # between, never on a branch.
    angle = np.degrees(np.arctan2(extra[:, 1], extra[:, 0])) % 60.0
    assert np.all((angle > 5.0) & (angle < 55.0))
    assert np.all(np.hypot(extra[:, 0], extra[:, 1]) <= 12.5)


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"degree": 2}, "degree"),
        ({"tagc_weight": -1.0}, "tagc_weight"),
        ({"tagc_weight": np.nan}, "tagc_weight"),
        ({"method": "adam"}, "method"),
        ({"grid_spacing": 0.0}, "grid_spacing"),
        ({"grid_spacing": 1e-4}, r"0.0001 mm puts about 3.74e\+10 grid points .* \(374 mm\^2\), more than 5,000,000; "
                                 r"use a spacing of at least 0.00865 mm"),
        ({"grid_points": 10**8}, "more than 5,000,000"),
    ],
)
def test_bad_settings(kw, message):
    curves = analytic.exact_curves(NECK, NECK_P, (0, 60, 120), None, 12.0, 19)
    est = estimate_curvature(curves, NECK_P)
    with pytest.raises(ValueError, match=message):
        fit_patch(curves, est, **kw)


def test_bad_curves_are_clear_errors():
    curves = analytic.exact_curves(NECK, NECK_P, (0, 60, 120), None, 12.0, 19)
    est = estimate_curvature(curves, NECK_P)
    # Curves from elsewhere: the Monge form, pinned at the reference point, cannot fit them.
    shifted = [c.with_points(c.points + [0.0, 30.0, 0.0]) for c in curves]
    with pytest.raises(ValueError, match=r"nearest point is 18.* mm from the estimate's reference point"):
        fit_patch(shifted, est)
    lifted = [c.with_points(c.points - 5.0 * est.normal) for c in curves]
    with pytest.raises(ValueError, match="do not pass through it"):
        fit_patch(lifted, est)
    with pytest.raises(ValueError, match="curve 1 is a ndarray, expected a DataCurve"):
        fit_patch([curves[0], curves[1].points], est)
    with pytest.raises(ValueError, match="at least 1 data curve needed, got 0"):
        fit_patch([], est)
    # Any iterable of curves will do, as for estimate_curvature.
    assert fit_patch(iter(curves), est).objective == fit_patch(curves, est).objective


@pytest.mark.parametrize("weight", [0.0, 0.3])
def test_patch_scales_with_units(weight):
    # f (3.4) is in squared length units and g (3.7) is dimensionless, so lambda is tied to
    # the unit: data in metres need lambda * 1e-6 for the same patch.
    data, verify = neck_scene(3)
    est = estimate_curvature(data, NECK_P)
    mm = fit_patch(data, est, tagc_weight=weight)
    scaled = [c.with_points(c.points / 1000.0) for c in data]
    est_m = estimate_curvature(scaled, NECK_P / 1000.0)
    m = fit_patch(scaled, est_m, tagc_weight=weight * 1e-6)
    assert 1e6 * m.objective == pytest.approx(mm.objective, rel=1e-6)
    # The regularised fits take the same path (they agree to 1e-13 on the first 12 seeds).
    rel = 1e-6
    assert m.tagc == pytest.approx(mm.tagc, rel=rel)
    assert 1000.0 * m.mean_abs_error(verify / 1000.0) == pytest.approx(mm.mean_abs_error(verify), rel=rel)


@pytest.mark.parametrize("seed", [0, 2])
def test_higher_degrees_fit_no_worse(seed):
    # A degree-d patch is also one of degree d + 1, so the regularised minimum should not rise
    # with the degree. From the plain fit alone, degrees 6 and 7 ended 100 times higher (and
    # 25-100 mm off); the thesis's start (artificial points between the curves) avoids that.
    data, verify = neck_scene(seed)
    est = estimate_curvature(data, NECK_P)
    fits = {d: fit_patch(data, est, degree=d) for d in (4, 5, 6, 7)}
    for d in (5, 6, 7):
        assert fits[d].objective <= 1.02 * fits[d - 1].objective
        # measured 0.066-0.093 mm over degrees 5-7 and both seeds (0.061-0.068 at degree 4)
        assert fits[d].mean_abs_error(verify) < 0.18


def test_a_runaway_fit_is_a_clear_error():
    # Degree 14 has 114 coefficients for 57 points: steep patches have small TAGC, and the fit
    # follows them to slopes of 1e2 to 1e4 instead of returning a patch far off between the curves.
    data, _ = neck_scene(0)
    with pytest.raises(ValueError, match=r"ran away: .* slope reaches .* determine \d+ of its 114 .* lower degree"):
        fit_patch(data, estimate_curvature(data, NECK_P), degree=14)


def test_exact_normal_sections_leave_three_coefficients_to_the_minimum_norm():
    # Three normal sections lie on three lines of the tangent plane: cubic and quartic terms
    # vanishing on them ((d - 1)(d - 2) / 2 directions, 3 at degree 4) are left undetermined, fixed
    # only by rounding and the estimate's frame error (condition 1e10 to 1e13). Taken at face
    # value they put the plain patch some 1e6 mm off between the curves and ran the regularised fit away.
    rng = np.random.default_rng(11)
    for family in ("ellipsoid", "torus-outer", "torus-inner", "quartic"):
        for _ in range(3):
            surface, p = analytic.random_case(rng, family)
            exact = analytic.exact_curvature(surface, p[None])
            half = min(15.0, 0.35 / max(abs(exact.k1[0]), abs(exact.k2[0])))
            az = rng.uniform(0, 180) + np.array([0.0, 60.0, 120.0])
            data = analytic.exact_curves(surface, p, az, None, half, 41)
            verify = np.vstack([c.points for c in analytic.exact_curves(surface, p, az + 30.0, None, half, 41)])
            est = estimate_curvature(data, p)
            plain, regularised = fit_patch(data, est, tagc_weight=0.0), fit_patch(data, est)
            assert plain.rank == 6 and regularised.rank == 6, family
            assert plain.mean_abs_error(verify) < 1e-2 * half, family  # measured up to 4e-3
            assert regularised.mean_abs_error(verify) < 5e-2 * half, family  # up to 2.5e-2


def test_a_plain_fit_that_ran_away_does_not_start_the_regularised_fit():
    # Degree 7 (30 coefficients) on three 5-point curves with 0.2 mm noise: the plain patch
    # is steep and thousands of mm off, yet its low TAGC gave it the lower objective of the
    # two starts, and the regularised fit ran away from it on 12 of 40 such scenes (these three).
    for seed in (1, 8, 11):
        rng = np.random.default_rng(seed)
        az0, tilts = rng.uniform(0, 180), rng.uniform(-25, 25, 3)
        data = analytic.exact_curves(NECK, NECK_P, az0 + np.array([0.0, 60.0, 120.0]), tilts, 12.0, 5)
        data = [c.with_points(c.points + rng.normal(0, 0.2, c.points.shape)) for c in data]
        verify = np.vstack([c.points for c in analytic.exact_curves(NECK, NECK_P, az0 + np.arange(9) * 20.0 + 10.0, None, 11.0, 19)])
        est = estimate_curvature(data, NECK_P)
        plain = fit_patch(data, est, degree=7, tagc_weight=0.0)
        assert patch._slope(plain._tagc, plain._scaled) > patch.RUNAWAY_SLOPE
        assert plain.mean_abs_error(verify) > 100.0
        regularised = fit_patch(data, est, degree=7)  # from the thesis's start instead
        assert regularised.mean_abs_error(verify) < 0.5  # measured 0.21 to 0.28


def test_fit_does_not_depend_on_the_sign_of_d1():
    # d1 is defined up to sign; the half turn (d1, d2) -> (-d1, -d2) maps the grid onto itself
    # (seed 0: a grid whose every third point would not map onto itself).
    data, verify = neck_scene(0)
    est = estimate_curvature(data, NECK_P)
    turned = replace(est, d1=-est.d1, d2=-est.d2)
    a, b = fit_patch(data, est), fit_patch(data, turned)
    assert a.evaluations == b.evaluations
    assert b.objective == pytest.approx(a.objective, rel=1e-9)
    np.testing.assert_allclose(b.residuals(verify), a.residuals(verify), rtol=0, atol=1e-9)


def test_grid_rows_match_a_point_in_polygon_test():
    from toolkit.patch import _grid, _hull

    rng = np.random.default_rng(5)
    for trial in range(300):
        if trial % 3 == 2:  # vertices on the lattice: horizontal and vertical edges along rows and columns
            h = float(rng.choice([0.5, 1.0, 2.0]))
            points = rng.integers(-6, 7, size=(int(rng.integers(3, 12)), 2)) * h
            if np.linalg.matrix_rank(points[1:] - points[0]) < 2:
                continue
            hull = _hull(points)
        else:
            hull = _hull(rng.normal(size=(int(rng.integers(3, 40)), 2)) * rng.uniform(0.1, 30, 2))
            h = float(np.sqrt(hull.volume / rng.integers(20, 2000)))
            if trial % 3 == 1:
                h = float(np.round(h, 1)) or h  # lattice rows through vertices and along edges
        domain = hull.points[hull.vertices]
        lo, hi = np.floor(domain.min(axis=0) / h), np.ceil(domain.max(axis=0) / h)
        gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1) * h, np.arange(lo[1], hi[1] + 1) * h)
        cand = np.column_stack([gx.ravel(), gy.ravel()])
        edge = np.roll(domain, -1, axis=0) - domain
        rel = cand[:, None, :] - domain[None, :, :]
        cross = edge[None, :, 0] * rel[:, :, 1] - edge[None, :, 1] * rel[:, :, 0]  # |edge| x distance inside
        inside = cand[np.all(cross >= -1e-9 * h * np.hypot(*edge.T), axis=1)]
        if len(inside) < 3:
            with pytest.raises(ValueError, match="fewer than 3 grid points"):
                _grid(hull, h)
            continue
        np.testing.assert_allclose(_grid(hull, h), inside, rtol=0, atol=1e-9 * h)


@pytest.mark.parametrize("degree", [3, 4, 5])
def test_tagc_hessian_matches_finite_differences(degree):
    curves = analytic.exact_curves(NECK, NECK_P, (10, 70, 130), None, 12.0, 19)
    patch = fit_patch(curves, estimate_curvature(curves, NECK_P), degree=degree, tagc_weight=0.0)
    tagc = patch._tagc
    b = patch._scaled + np.random.default_rng(degree).normal(0, 0.05, patch._scaled.shape)
    signs = tagc.signs(b)
    eps = 1e-6
    numeric = np.array([(tagc.value_grad(b + eps * e, signs)[1] - tagc.value_grad(b - eps * e, signs)[1])
                        / (2 * eps) for e in np.eye(len(b))])
    hessian = tagc.hessian(b)
    np.testing.assert_allclose(hessian, hessian.T, rtol=0, atol=1e-14 * np.abs(hessian).max())
    np.testing.assert_allclose(hessian, numeric, rtol=0, atol=1e-7 * np.abs(hessian).max())
    # From a third of the grid: an estimate of it, as the fast fit's first curvature.
    thinned = tagc.hessian(b, _third(patch.grid, patch.grid_spacing))
    assert np.linalg.norm(thinned - hessian) <= 0.1 * np.linalg.norm(hessian)


def test_the_minimisers_objective_is_3_8_in_scaled_terms():
    """_Objective is (3.8) in beta = b / rho relative to f0: its value, gradient and Hessian
    (of g_bar, the signs fixed) agree with (3.8) in mm and with finite differences."""
    data, _ = neck_scene(2)
    patch_ = fit_patch(data, estimate_curvature(data, NECK_P))
    rho, tagc, lam_n = patch_._rho, patch_._tagc, patch_.tagc_weight * patch_.n_points
    fit = _LeastSquares.over(patch_.degree, patch_.to_frame(np.vstack([c.points for c in data])),
                             patch_.k1, patch_.k2, rho)
    assert _objective_mm(fit, tagc, lam_n, patch_._scaled) == pytest.approx(patch_.objective, rel=1e-12)
    f0 = 3.7
    objective = _Objective.scaled(fit, tagc, lam_n, rho, f0)
    beta = patch_._scaled / rho + np.random.default_rng(5).normal(0, 0.02, patch_._scaled.shape)
    assert objective.value(beta) * f0 == pytest.approx(_objective_mm(fit, tagc, lam_n, beta * rho), rel=1e-12)
    signs = objective.signs(beta)
    value, grad = objective.value_grad(beta, signs)
    assert value == pytest.approx(objective.value(beta, signs), rel=1e-14)  # one value, two code paths (round-off)
    eps = 1e-6
    steps = np.eye(len(beta)) * eps
    numeric = np.array([(objective.value(beta + e, signs) - objective.value(beta - e, signs)) / (2 * eps) for e in steps])
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-7 * np.abs(grad).max())
    numeric = np.array([(objective.value_grad(beta + e, signs)[1] - objective.value_grad(beta - e, signs)[1]) / (2 * eps)
                        for e in steps])
    hessian = objective.hessian(beta)
    np.testing.assert_allclose(hessian, numeric, rtol=0, atol=1e-6 * np.abs(hessian).max())
    assert objective.evaluations == 3 + 4 * len(beta)  # value, value_grad, value, then the differences


def test_fit_reports_its_stages_and_evaluations():
    data, _ = neck_scene(4)
    est = estimate_curvature(data, NECK_P)
    plain, reg = fit_patch(data, est, tagc_weight=0.0), fit_patch(data, est)
    assert set(plain.timing) == set(reg.timing) == {"setup", "start", "minimise"}
    assert plain.timing["setup"] > 0 and plain.timing["start"] == plain.timing["minimise"] == 0
    assert all(seconds > 0 for seconds in reg.timing.values())
    assert plain.evaluations == 0 and reg.evaluations > reg.iterations > 0
