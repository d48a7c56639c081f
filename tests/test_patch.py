"""Monge patch fitting, TAGC and the regularised fit, against exact geometry."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
from scipy import integrate, optimize
from scipy.spatial import Delaunay

from toolkit import analytic, estimate_curvature, fit_patch, patch
from toolkit.patch import (_grid, _hull, _interp_rows, _LeastSquares, _Objective, _objective_mm, _third, artificial_points,
                           monomials)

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


# --- Reported fields read back against independent computations (issue 19) -----------------

def _derivatives(coefficients, x, y):
    """``z, z_x, z_y, z_xx, z_yy, z_xy`` of ``sum a_ij x^i y^j``, term by term."""
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    out = [np.zeros(x.shape) for _ in range(6)]
    for (i, j), a in coefficients.items():
        out[0] += a * x**i * y**j
        if i >= 1:
            out[1] += a * i * x ** (i - 1) * y**j
        if j >= 1:
            out[2] += a * j * x**i * y ** (j - 1)
        if i >= 2:
            out[3] += a * i * (i - 1) * x ** (i - 2) * y**j
        if j >= 2:
            out[4] += a * j * (j - 1) * x**i * y ** (j - 2)
        if i >= 1 and j >= 1:
            out[5] += a * i * j * x ** (i - 1) * y ** (j - 1)
    return out


def _regularised_neck_patch(seed=0, **kw):
    data, verify = neck_scene(seed)
    est = estimate_curvature(data, NECK_P)
    return fit_patch(data, est, **kw), data, est, verify


def test_height_and_gaussian_curvature_are_those_of_the_coefficients():
    # The patch's own coefficients (a20 = k1/2, a02 = k2/2 and the free ones in mm^(1 - i - j)),
    # summed term by term: z and K = (z_xx z_yy - z_xy^2) / (1 + z_x^2 + z_y^2)^2.
    fit, *_ = _regularised_neck_patch()
    assert np.max(np.abs(fit.free_coefficients)) > 1e-6  # a patch with free terms
    x, y = np.meshgrid(np.linspace(-9.0, 9.0, 4), np.linspace(-7.0, 8.0, 3))  # (3, 4)
    z, zx, zy, zxx, zyy, zxy = _derivatives(fit.coefficients, x, y)
    np.testing.assert_allclose(fit.height(x, y), z, rtol=1e-10, atol=1e-12)
    expected = (zxx * zyy - zxy**2) / (1.0 + zx**2 + zy**2) ** 2
    k = fit.gaussian_curvature(x, y)
    assert k.shape == (3, 4)
    np.testing.assert_allclose(k, expected, rtol=1e-9, atol=1e-15)
    # y broadcast against x; at the origin K = k1 k2
    np.testing.assert_allclose(fit.gaussian_curvature(x[0], 2.0), _k(fit, x[0], 2.0), rtol=1e-9)
    assert fit.gaussian_curvature(0.0, 0.0) == pytest.approx(fit.k1 * fit.k2, rel=1e-12)
    assert fit.height(0.0, 0.0) == 0.0


def _k(fit, x, y):
    _, zx, zy, zxx, zyy, zxy = _derivatives(fit.coefficients, x, y)
    return (zxx * zyy - zxy**2) / (1.0 + zx**2 + zy**2) ** 2


def test_fit_reports_every_field_of_the_plain_and_regularised_fits():
    surface, _ = quartic_surface()
    curves = analytic.exact_curves(surface, [0, 0, 0], (0, 30, 60, 90, 120, 150),
                                   (20, -15, 25, -20, 15, -25), 10.0, 41)
    est = estimate_curvature(curves, [0, 0, 0])
    pts = np.vstack([c.points for c in curves])
    local = est.to_frame(pts)
    for weight in (0.0, 0.3):
        t0 = patch.perf_counter()
        fit = fit_patch(curves, est, tagc_weight=weight)
        wall = patch.perf_counter() - t0
        assert fit.k1 == est.k1 and fit.k2 == est.k2 and fit.degree == 4 and fit.exponents == monomials(4)
        np.testing.assert_array_equal(fit.frame, est.frame)
        assert fit.n_points == len(pts) == 6 * 41 and fit.tagc_weight == weight
        # The domain: data points whose projections hold every other one (counter-clockwise).
        dom = fit.domain
        assert all(np.any(np.all(local[:, :2] == v, axis=1)) for v in dom)
        assert np.all(patch.in_domain(fit, pts))
        area = 0.5 * np.sum(dom[:, 0] * np.roll(dom[:, 1], -1) - np.roll(dom[:, 0], -1) * dom[:, 1])
        assert area > 0
        # The default grid: spacing sqrt(area / 1500), lattice points through the origin in the domain.
        assert fit.grid_spacing == pytest.approx(np.sqrt(area / patch.DEFAULT_GRID_POINTS), rel=1e-12)
        lattice = fit.grid / fit.grid_spacing
        np.testing.assert_allclose(lattice, np.rint(lattice), rtol=0, atol=1e-9)
        assert abs(len(fit.grid) - patch.DEFAULT_GRID_POINTS) < 0.1 * patch.DEFAULT_GRID_POINTS
        # Condition and rank of the scaled system (3.4), built here from the monomials.
        rho = np.max(np.abs(dom))
        design = np.column_stack([(local[:, 0] / rho) ** i * (local[:, 1] / rho) ** j for i, j in monomials(4)])
        sv = np.linalg.svd(design, compute_uv=False)
        assert fit.condition == pytest.approx(sv[0] / sv[-1], rel=1e-8)
        assert fit.rank == int(np.sum(sv > patch.RCOND * sv[0])) == 9
        # TAGC (3.7): h^2 sum |K| sqrt(1 + |grad z|^2) over the grid; the objective (3.8).
        _, zx, zy, zxx, zyy, zxy = _derivatives(fit.coefficients, fit.grid[:, 0], fit.grid[:, 1])
        w = 1.0 + zx**2 + zy**2
        tagc = fit.grid_spacing**2 * np.sum(np.abs(zxx * zyy - zxy**2) / w**2 * np.sqrt(w))
        assert fit.tagc == pytest.approx(tagc, rel=1e-9)
        assert patch._slope(fit._tagc, fit._scaled) == pytest.approx(np.sqrt(np.max(zx**2 + zy**2)), rel=1e-9)
        f = np.sum(fit.residuals(pts) ** 2)
        assert fit.objective == pytest.approx(f + weight * len(pts) * tagc, rel=1e-9)
        # The stages' timings fit inside the call.
        assert all(v >= 0.0 for v in fit.timing.values()) and sum(fit.timing.values()) <= wall
        if weight == 0.0:
            assert (fit.method, fit.iterations, fit.evaluations, fit.converged) == ("lstsq", 0, 0, True)
            assert fit.objective == pytest.approx(f, rel=1e-9)
        else:
            assert fit.method == "fast" and fit.converged is True and fit.evaluations > fit.iterations > 0
    # The default weight is 0.3.
    default = fit_patch(curves, est)
    assert default.tagc_weight == 0.3 and default.objective == fit.objective


def test_in_domain_and_error_in_domain():
    fit, data, est, verify = _regularised_neck_patch(1)
    dom = fit.domain
    edge = np.roll(dom, -1, axis=0) - dom
    outward = np.column_stack([edge[:, 1], -edge[:, 0]]) / np.hypot(edge[:, 0], edge[:, 1])[:, None]
    mid = dom + 0.5 * edge
    z = np.full(len(dom), 2.5)

    def world(xy, height):
        return fit.to_world(np.column_stack([xy, height]))

    # Points 0.9e-9 mm outside an edge count as inside (DOMAIN_TOLERANCE_MM = 1e-9), 1.1e-9 mm do not.
    assert np.all(patch.in_domain(fit, world(mid + 0.9e-9 * outward, z)))
    assert not np.any(patch.in_domain(fit, world(mid + 1.1e-9 * outward, z)))
    assert np.all(patch.in_domain(fit, world(mid - 1e-6 * outward, z)))
    assert np.all(patch.in_domain(fit, world(dom, z)))
    # Elsewhere, as a triangulation of the domain finds them.
    rng = np.random.default_rng(3)
    xy = rng.uniform(dom.min(axis=0) - 2.0, dom.max(axis=0) + 2.0, size=(400, 2))
    inside = Delaunay(dom).find_simplex(xy) >= 0
    assert 50 < inside.sum() < 350
    np.testing.assert_array_equal(patch.in_domain(fit, world(xy, rng.normal(size=400))), inside)
    # The error over the points inside only: (3.5) from the coefficients, computed here.
    height = _derivatives(fit.coefficients, xy[:, 0], xy[:, 1])[0]
    offset = rng.normal(0.0, 0.1, len(xy)) + np.where(inside, 0.0, 50.0)
    pts = world(xy, height + offset)
    assert patch.error_in_domain(fit, pts) == pytest.approx(np.mean(np.abs(offset[inside])), rel=1e-9)
    assert patch.error_in_domain(fit, pts.tolist()) == pytest.approx(np.mean(np.abs(offset[inside])), rel=1e-9)
    assert patch.error_in_domain(fit, pts[~inside]) is None
    assert patch.error_in_domain(fit, None) is None
    for call in (lambda p: patch.error_in_domain(fit, p), lambda p: patch.in_domain(fit, p), fit.residuals):
        with pytest.raises(ValueError, match=r"^points must have shape \(n, 3\), got \(2, 2\)$"):
            call(np.zeros((2, 2)))


def test_the_error_messages_of_the_data_checks_end_as_documented():
    curves = analytic.exact_curves(NECK, NECK_P, (0, 60, 120), None, 12.0, 19)
    est = estimate_curvature(curves, NECK_P)
    lifted = [c.with_points(c.points - 5.0 * est.normal) for c in curves]
    with pytest.raises(ValueError, match=r"do not pass through it; fit the curves the estimate was made from$"):
        fit_patch(lifted, est)
    # All points on one line of the tangent plane: the domain has no area.
    axes = replace(est, reference=np.zeros(3), d1=np.array([1.0, 0, 0]), d2=np.array([0, 1.0, 0]),
                   normal=np.array([0, 0, 1.0]))
    s = np.linspace(-5.0, 5.0, 21)
    line = curves[0].with_points(np.column_stack([s, np.zeros_like(s), 0.01 * s * s]))
    with pytest.raises(ValueError, match=r"^the curves' projections onto the tangent plane span no area "
                                         r"\(are all curves along one line\?\)$"):
        fit_patch([line], axes)
    with pytest.raises(ValueError, match=r"^the regularised fit ran away: the degree-14 patch's slope"):
        data, _ = neck_scene(0)
        fit_patch(data, estimate_curvature(data, NECK_P), degree=14)


def _scene_parts(fit, data, weight):
    """The plain fit, the thesis's start and the TAGC of ``fit``'s scene, rebuilt here."""
    pts = fit.to_frame(np.vstack([c.points for c in data]))
    rho, lam_n = fit._rho, weight * len(pts)
    lsq = _LeastSquares.over(fit.degree, pts, fit.k1, fit.k2, rho)
    b_ls = lsq.solve()[0]
    b0 = patch._thesis_start(fit.degree, pts, [len(c.points) for c in data], fit.k1, fit.k2, rho)
    return lsq, rho, lam_n, (b_ls, _objective_mm(lsq, fit._tagc, lam_n, b_ls)), (b0, _objective_mm(lsq, fit._tagc, lam_n, b0))


def test_the_start_is_the_plain_fit_only_when_lower_and_not_steep():
    fit, data, *_ = _regularised_neck_patch(0, tagc_weight=0.3)
    _, _, _, plain, thesis = _scene_parts(fit, data, 0.3)
    tagc = fit._tagc
    low, high = (plain[0], thesis[1] / 2), (plain[0], thesis[1] * 2)
    steep = (plain[0] * 1e4, thesis[1] / 2)
    assert patch._slope(tagc, steep[0]) > patch.RUNAWAY_SLOPE >= patch._slope(tagc, plain[0])
    for method in ("fast", "powell"):
        assert patch._start(method, tagc, thesis, low) is low
        assert patch._start(method, tagc, thesis, high) is thesis
        assert patch._start(method, tagc, thesis, steep) is thesis
    assert patch._start("thesis", tagc, thesis, low) is thesis


def test_the_thesis_and_powell_methods_run_as_documented():
    # The thesis's method: steepest descent with sign fixing from a^(0), even where the plain fit
    # has the lower objective (a small weight); Powell: scipy's, with maxiter = 50 max_iter,
    # xtol = POWELL_XTOL and ftol = tol, from the start the fast fit takes, every option known to scipy.
    data, _ = neck_scene(2)
    est = estimate_curvature(data, NECK_P)
    weight = 1e-3
    fit = fit_patch(data, est, tagc_weight=weight, method="thesis", max_iter=4, tol=1e-9)
    lsq, rho, lam_n, plain, thesis = _scene_parts(fit, data, weight)
    assert plain[1] < thesis[1]
    objective = _Objective.scaled(lsq, fit._tagc, lam_n, rho, thesis[1])
    beta, value, it, converged = patch._steepest_descent(objective.value, objective.value_grad, objective.signs,
                                                         thesis[0] / rho, 4, 1e-9)
    np.testing.assert_allclose(fit._scaled, beta * rho, rtol=1e-12, atol=0)
    assert (fit.iterations, fit.converged, fit.method) == (it, converged, "thesis")
    assert fit.objective == pytest.approx(value * thesis[1], rel=1e-12)
    assert fit.evaluations == objective.evaluations

    for max_iter in (1, 2000):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            fit = fit_patch(data, est, method="powell", max_iter=max_iter, tol=1e-6)
        lsq, rho, lam_n, plain, thesis = _scene_parts(fit, data, 0.3)
        start, f0 = patch._start("powell", fit._tagc, thesis, plain)
        objective = _Objective.scaled(lsq, fit._tagc, lam_n, rho, f0)
        res = optimize.minimize(objective.value, start / rho, method="Powell",
                                options={"maxiter": 50 * max_iter, "xtol": patch.POWELL_XTOL, "ftol": 1e-6})
        assert res.success and 1 < res.nit < 50
        np.testing.assert_allclose(fit._scaled, res.x * rho, rtol=1e-12, atol=0)
        assert (fit.iterations, fit.converged, fit.method) == (res.nit, True, "powell")
        assert fit.objective == pytest.approx(res.fun * f0, rel=1e-12)


def test_tagc_and_objective_with_frozen_signs():
    # g_bar: |K_j| replaced by delta_j K_j with the signs given, whatever the signs of K at b.
    fit, data, *_ = _regularised_neck_patch(0)
    tagc, b, h = fit._tagc, fit._scaled, fit.grid_spacing
    _, zx, zy, zxx, zyy, zxy = _derivatives(fit.coefficients, fit.grid[:, 0], fit.grid[:, 1])
    k_num, w = zxx * zyy - zxy**2, 1.0 + zx**2 + zy**2
    # The signs delta_j: +1 where K >= 0.
    np.testing.assert_array_equal(tagc.signs(b), np.where(k_num >= 0, 1.0, -1.0))
    assert 0 < np.sum(k_num > 0) < len(k_num)
    for signs in (np.ones(len(w)), -tagc.signs(b), np.where(np.arange(len(w)) % 2 == 0, 1.0, -1.0)):
        g_bar = h * h * np.sum(signs * k_num / w**1.5)
        assert tagc.value(b, signs) == pytest.approx(g_bar, rel=1e-9)
        assert tagc.evaluate(b, signs)[0] == pytest.approx(g_bar, rel=1e-9)
        assert tagc.value_grad(b, signs)[0] == pytest.approx(g_bar, rel=1e-9)
    assert tagc.value(b) == pytest.approx(h * h * np.sum(np.abs(k_num) / w**1.5), rel=1e-9)
    # The minimisers' objective: f / f0 + lambda n g_bar / f0 in beta = b / rho.
    lsq, rho, lam_n, *_ = _scene_parts(fit, data, 0.3)
    f0 = 2.5
    objective = _Objective.scaled(lsq, tagc, lam_n, rho, f0)
    beta = b / rho
    signs = np.ones(len(w))
    expected = (lsq.value(b) + lam_n * tagc.value(b, signs)) / f0
    assert objective.value(beta, signs) == pytest.approx(expected, rel=1e-9)
    assert objective.evaluate(beta, signs)[0] == pytest.approx(expected, rel=1e-9)
    assert objective.value_grad(beta, signs)[0] == pytest.approx(expected, rel=1e-9)
    # The Hessian from a subset of the grid: the least-squares part and the TAGC's estimate.
    third = _third(fit.grid, h)
    np.testing.assert_allclose(objective.hessian(beta, third) - objective.hessian(beta),
                               objective.tagc.hessian(beta, third) - objective.tagc.hessian(beta), rtol=0,
                               atol=1e-12 * np.abs(objective.hessian(beta)).max())
    assert np.linalg.norm(objective.tagc.hessian(beta, third) - objective.tagc.hessian(beta)) > 0


def test_least_squares_condition_and_rank():
    # A zero column: rank 2, condition inf (without dividing by zero), minimum norm along it.
    lsq = _LeastSquares(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 3.0], [2.0, 0.0, 0.0]]), np.array([1.0, 6.0, 2.0]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        b, rank, condition = lsq.solve()
    assert rank == 2 and condition == np.inf
    np.testing.assert_allclose(b, [1.0, 0.0, 2.0], rtol=0, atol=1e-15)
    # Singular values 4, 2 and 1 (orthogonal columns): condition 4.
    design = np.array([[4.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    b, rank, condition = _LeastSquares(design, np.array([4.0, 2.0, 3.0, 1.0])).solve()
    assert (rank, condition) == (3, 4.0)
    np.testing.assert_allclose(b, [1.0, 1.0, 3.0], rtol=1e-15)
    # Below RCOND of the largest: not counted, and the minimum-norm solution leaves it at 0.
    design[2, 2] = 4.0 * patch.RCOND / 2
    b, rank, condition = _LeastSquares(design, np.array([4.0, 2.0, 3.0, 1.0])).solve()
    assert rank == 2 and condition == pytest.approx(2.0 / patch.RCOND) and b[2] == 0.0


def test_grid_of_exactly_three_points_and_the_edge_tolerance_scale():
    triangle = _hull(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    np.testing.assert_array_equal(_grid(triangle, 1.0), [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match=r"^grid spacing 1.5 mm leaves fewer than 3 grid points in the patch domain$"):
        _grid(triangle, 1.5)
    # Edges within 1e-9 h of a lattice column: included at h = 0.01 only within 1e-11 mm.
    for gap, columns in ((1e-13, 51), (1e-9, 50)):
        box = _hull(np.array([[0.0, 0.0], [0.5 - gap, 0.0], [0.5 - gap, 0.02], [0.0, 0.02]]))
        grid = _grid(box, 0.01)
        assert len(grid) == 3 * columns and grid[:, 0].max() == pytest.approx(0.01 * (columns - 1), abs=1e-12)


def test_third_is_the_lattice_i_equal_j_mod_3():
    grid = np.array([[0, 0], [1, 0], [2, 0], [0, 1], [1, 1], [2, 1], [-1, -1], [-3, 0], [3, 0]]) * 0.5
    np.testing.assert_array_equal(_third(grid, 0.5), [0, 4, 6, 7, 8])


def test_interp_rows_is_linear_interpolation_per_row():
    at = np.array([[0.0, 1.0, 3.0, 6.0], [0.0, 2.0, 2.5, 7.0]])
    rows = np.stack([np.column_stack([at[0] ** 2, np.sin(at[0])]), np.column_stack([at[1] ** 3, np.cos(at[1])])])
    r = np.array([[0.5, 1.0, 2.0, 5.5, 6.0], [0.1, 2.2, 2.5, 6.9, 7.0]])
    out = _interp_rows(r, at, rows)
    assert out.shape == (2, 5, 2)
    for p in range(2):
        for k in range(2):
            np.testing.assert_allclose(out[p, :, k], np.interp(r[p], at[p], rows[p, :, k]), rtol=1e-14, atol=1e-14)


def _artificial_by_the_rule(curves):
    """Section 3.2.2's artificial points, branch pair by pair: each curve split at its point
    nearest the origin into branches (two points or more), ordered by the direction from a
    branch's first point to its last; between each cyclically neighbouring pair whose
    distances from their first points both rise strictly, the branches' points at
    ``reach k / (n - 1)``, ``k = 1 .. n - 1`` (``reach`` the nearer of their ends, ``n`` the
    longer one's point count), interpolated linearly and blended at 1/4, 1/2 and 3/4."""
    branches = []
    for c in curves:
        i0 = int(np.argmin(np.hypot(c[:, 0], c[:, 1])))
        branches += [br for br in (c[i0:], c[i0::-1]) if len(br) >= 2]
    if len(branches) < 2:
        return np.zeros((0, 3))
    angles = [np.arctan2(*(br[-1, 1::-1] - br[0, 1::-1])) for br in branches]
    branches = [branches[k] for k in np.argsort(angles, kind="stable")]
    out = []
    for k in range(len(branches)):
        a, b = branches[k], branches[(k + 1) % len(branches)]
        da, db = (np.hypot(*(br[:, :2] - br[0, :2]).T) for br in (a, b))
        if not (np.all(np.diff(da) > 0) and np.all(np.diff(db) > 0)):
            continue
        n, reach = max(len(a), len(b)), min(da[-1], db[-1])
        for step in range(1, n):
            r = reach * step / (n - 1)
            pa = np.array([np.interp(r, da, a[:, i]) for i in range(3)])
            pb = np.array([np.interp(r, db, b[:, i]) for i in range(3)])
            out += [pa + f * (pb - pa) for f in (0.25, 0.5, 0.75)]
    return np.array(out).reshape(-1, 3)


def _sorted_rows(a):
    return a[np.lexsort(a.T[::-1])]


def test_artificial_points_follow_the_rule_on_random_branches():
    rng = np.random.default_rng(7)
    kept = dropped = 0
    for trial in range(150):
        curves = []
        for _ in range(int(rng.integers(1, 5))):
            centre = rng.normal(0.0, 0.3, 2)
            legs = []
            for _ in range(2):
                m = int(rng.integers(1, 9))
                heading = rng.uniform(-np.pi, np.pi) + np.cumsum(rng.normal(0.0, 0.5 if trial % 2 else 0.1, m))
                step = rng.uniform(0.2, 2.0, m)
                if trial % 5 == 0:
                    step[rng.integers(m)] *= -1.0  # a step back: distances that do not rise
                legs.append(centre + np.cumsum(step[:, None] * np.column_stack([np.cos(heading), np.sin(heading)]), axis=0))
            xy = np.vstack([legs[0][::-1], centre, legs[1]])
            curves.append(np.column_stack([xy, rng.normal(0.0, 1.0, len(xy))]))
        got, expected = artificial_points(curves), _artificial_by_the_rule(curves)
        assert got.shape == expected.shape, trial
        np.testing.assert_allclose(_sorted_rows(got), _sorted_rows(expected), rtol=0, atol=1e-9, err_msg=str(trial))
        kept += len(got) > 0
        dropped += len(got) == 0
    assert kept > 50 and dropped > 5


def test_artificial_points_of_few_branches():
    s = np.arange(4.0)
    ray = lambda deg, n=4: np.column_stack([np.outer(s[:n], [np.cos(np.radians(deg)), np.sin(np.radians(deg))]),
                                            0.1 * s[:n] ** 2])
    # One curve through the origin: two branches, blended both ways round.
    line = np.vstack([ray(180)[:0:-1], ray(0)])
    got = artificial_points([line])
    assert got.shape == (2 * 3 * 3, 3)
    np.testing.assert_allclose(_sorted_rows(got), _sorted_rows(_artificial_by_the_rule([line])), atol=1e-12)
    # The origin second on the curve: a two-point branch is one.
    short = np.vstack([ray(200)[1:2], ray(0)])
    got = artificial_points([short])
    assert got.shape == (2 * 3 * 3, 3)
    np.testing.assert_allclose(_sorted_rows(got), _sorted_rows(_artificial_by_the_rule([short])), atol=1e-12)
    # A curve that starts at the origin: one branch, nothing to blend.
    assert artificial_points([ray(30)]).shape == (0, 3)
    # Three branches, one with a repeated point: only the pair of the other two.
    repeated = ray(240)[[0, 1, 1, 2, 3]]
    got = artificial_points([ray(0), ray(100), repeated])
    np.testing.assert_allclose(_sorted_rows(got), _sorted_rows(_artificial_by_the_rule([ray(0), ray(100), repeated])),
                               atol=1e-12)
    assert got.shape == (3 * 3, 3)
    u0, u1 = np.array([1.0, 0.0]), np.array([np.cos(np.radians(100)), np.sin(np.radians(100))])
    blends = [r * ((1 - f) * u0 + f * u1) for r in (1.0, 2.0, 3.0) for f in (0.25, 0.5, 0.75)]
    np.testing.assert_allclose(got[:, :2], blends, atol=1e-12)
    # No pair both rising: nothing.
    assert artificial_points([ray(0)[[0, 1, 1, 2]], ray(120)[[0, 2, 1, 3]], ray(240)[[0, 1, 1]]]).shape == (0, 3)


class _Logged:
    """``f`` (x -> value) and ``grad`` as :func:`patch._bfgs` calls them, every call logged."""

    def __init__(self, f, grad):
        self.f, self.grad, self.log = f, grad, []

    def objective(self, x):
        value = self.f(x)
        self.log.append(("f", np.array(x), value))
        return value, np.array(x)

    def gradient(self, state):
        self.log.append(("g", state, None))
        return self.grad(state)


def _check_bfgs_run(problem, x0, result, tol):
    """The documented line search (Armijo with 1e-4; the next trial at the minimum of the
    quadratic through f, the slope and f_new, kept in [0.1, 0.5] t) and stop rule (two
    relative decreases of at most ``tol`` running) replayed on the log. Returns how many
    rejected trials had the quadratic's minimum inside [0.1, 0.5] t."""
    x = np.array(x0, float)
    f = problem.f(x)
    log, interior, quiet = problem.log[2:], 0, 0  # after the start's value and gradient
    it, i = 0, 0
    while i < len(log):
        it += 1
        g = problem.grad(x)
        trials = []
        while i < len(log) and log[i][0] == "f":
            trials.append(log[i][1:])
            i += 1
        step = trials[0][0] - x
        slope = float(g @ step)
        assert slope < 0
        t = 1.0
        for k, (trial, value) in enumerate(trials):
            np.testing.assert_allclose(trial, x + t * step, rtol=1e-12, atol=1e-300)
            armijo = value <= f + 1e-4 * t * slope
            if k == len(trials) - 1 and i < len(log):  # accepted: a gradient call follows
                assert armijo
                break
            assert not armijo
            q = -slope * t * t / (2.0 * (value - f - slope * t))
            interior += 0.1 * t < q < 0.5 * t
            t = min(0.5 * t, max(0.1 * t, q))
        if i == len(log):  # the line search failed: the last trial below 1e-10
            assert t < 1e-10 * 10 and result[2] == it and result[3] is True
            return interior
        i += 1  # the gradient call
        quiet = quiet + 1 if f - value <= tol * abs(value) else 0
        x, f = trials[-1]
        if quiet == 2:
            break
    if quiet < 2:  # ended at a zero gradient: no descent direction, in the next iteration
        it += 1
        assert not np.any(problem.grad(x))
    assert (result[2], result[3]) == (it, True)
    np.testing.assert_array_equal(result[0], x)
    assert result[1] == f
    return interior


def _rosenbrock(offset=1000.0):
    def f(x):
        return offset + 100.0 * (x[1] - x[0] ** 2) ** 2 + (1.0 - x[0]) ** 2

    def grad(x):
        return np.array([-400.0 * x[0] * (x[1] - x[0] ** 2) - 2.0 * (1.0 - x[0]), 200.0 * (x[1] - x[0] ** 2)])

    return _Logged(f, grad)


def test_bfgs_first_step_line_search_and_stop_rule():
    # The first trial: the Newton step of the start's Hessian, its eigenvalues made positive and
    # at least 1 % of the largest (here 0.5, -0.2, 1e-4: 0.5, 0.2, 0.005); a zero Hessian: -g.
    q = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    hessian = q @ np.diag([0.5, -0.2, 1e-4]) @ q.T
    quad = _Logged(lambda x: float(x @ np.diag([1.0, 2.0, 3.0]) @ x) + 5.0, lambda x: 2.0 * np.array([1.0, 2.0, 3.0]) * x)
    x0 = np.array([1.0, -2.0, 0.5])
    patch._bfgs(quad.objective, quad.gradient, x0, hessian, 1, 1e-7)
    newton = x0 - q @ np.diag(1.0 / np.array([0.5, 0.2, 0.005])) @ q.T @ quad.grad(x0)
    np.testing.assert_allclose(quad.log[2][1], newton, rtol=1e-12)
    quad.log.clear()
    patch._bfgs(quad.objective, quad.gradient, x0, np.zeros((3, 3)), 1, 1e-7)
    np.testing.assert_allclose(quad.log[2][1], x0 - quad.grad(x0), rtol=1e-15)

    # Whole runs replayed: Rosenbrock (+1000) from the usual start; x^2 from 1 with a
    # Hessian of 1, whose first trial only matches f (rejected).
    interior = 0
    for hessian in (np.eye(2), np.diag([1e3, 1.0])):
        problem = _rosenbrock()
        result = patch._bfgs(problem.objective, problem.gradient, np.array([-1.2, 1.0]), hessian, 500, 1e-7)
        interior += _check_bfgs_run(problem, [-1.2, 1.0], result, 1e-7)
        assert result[2] > 5
    square = _Logged(lambda x: float(x @ x) + 1e-3, lambda x: 2.0 * x)
    result = patch._bfgs(square.objective, square.gradient, np.array([1.0]), np.eye(1), 50, 1e-7)
    _check_bfgs_run(square, [1.0], result, 1e-7)
    assert square.log[2][1][0] == -1.0 and square.log[2][2] == square.f(np.array([1.0]))
    # Trials that decrease f, yet by less than the Armijo fraction: the quadratic's minimum lies
    # beyond 0.5 t, which caps it (at t = 1, then at t = 0.1 after a step 20 times too long).
    for h in (1.0001, 0.2 / (2.0 - 1e-4)):
        square = _Logged(lambda x: float(x @ x) + 1.0, lambda x: 2.0 * x)
        result = patch._bfgs(square.objective, square.gradient, np.array([1.0]), np.array([[h]]), 50, 1e-7)
        _check_bfgs_run(square, [1.0], result, 1e-7)
        log = square.log
        assert any(a[0] == b[0] == "f" and a[2] < 2.0 for a, b in zip(log[2:], log[3:]))  # rejected, lower
    # Started near the minimum: the first decrease is already within tol (two needed).
    square = _Logged(lambda x: float(x @ x) + 1000.0, lambda x: 2.0 * x)
    result = patch._bfgs(square.objective, square.gradient, np.array([1e-3, -2e-3]), 2.5 * np.eye(2), 50, 1e-7)
    _check_bfgs_run(square, [1e-3, -2e-3], result, 1e-7)
    assert result[2] == 2
    assert interior > 0  # the quadratic's minimum was taken somewhere, not only the clips


def test_bfgs_ends_at_the_iteration_limit_a_stationary_start_and_a_kink():
    problem = _rosenbrock()
    x, f, it, converged = patch._bfgs(problem.objective, problem.gradient, np.array([-1.2, 1.0]), np.eye(2), 3, 1e-7)
    assert (it, converged) == (3, False)
    assert sum(e[0] == "g" for e in problem.log) == 4  # the start and one per iteration
    np.testing.assert_array_equal(x, [e for e in problem.log if e[0] == "g"][-1][1])
    assert f == problem.f(x)
    # Started at the minimum (gradient 0): no step, one iteration, converged.
    square = _Logged(lambda x: float(x @ x) + 1.0, lambda x: 2.0 * x)
    assert patch._bfgs(square.objective, square.gradient, np.zeros(2), 2.0 * np.eye(2), 50, 1e-7)[1:] == (1.0, 1, True)
    assert len(square.log) == 2
    # Along a linear slope the gradient does not change (no curvature to update with), then a
    # kink: unit steps down |x - 3| to the kink exactly, where the one-sided gradient +1 finds
    # no step that decreases it.
    kink = _Logged(lambda x: 1000.0 + abs(x[0] - 3.0), lambda x: np.array([1.0 if x[0] >= 3.0 else -1.0]))
    x, f, it, converged = patch._bfgs(kink.objective, kink.gradient, np.array([10.0]), np.eye(1), 50, 1e-7)
    assert (x[0], f, it, converged) == (3.0, 1000.0, 8, True)


class _Kinked:
    """A small analogue of (3.8) for the thesis's minimiser: ``c + |A b - t|^2 + sum_j w |q_j . b|``,
    with ``|q_j . b|`` replaced by ``delta_j q_j . b`` when signs ``delta`` are given."""

    def __init__(self, offset=100.0):
        self.a = np.array([[1.0, 0.2], [0.0, 3.0]])
        self.t = np.array([2.0, 1.0])
        self.q = np.array([[1.0, -1.0], [0.3, 1.0], [1.0, 0.1]])
        self.w, self.offset, self.grad_calls = 0.05, offset, []

    def signs(self, b):
        return np.where(self.q @ b >= 0.0, 1.0, -1.0)

    def value(self, b, signs=None):
        k = self.q @ b
        r = self.a @ b - self.t
        return self.offset + float(r @ r) + self.w * float(np.sum(np.abs(k) if signs is None else signs * k))

    def grad(self, b, signs):
        return 2.0 * self.a.T @ (self.a @ b - self.t) + self.w * self.q.T @ signs

    def value_grad(self, b, signs=None):
        self.grad_calls.append(np.array(b))
        return self.value(b, signs), self.grad(b, self.signs(b) if signs is None else signs)


def test_steepest_descent_with_sign_fixing_replayed():
    # Each iterate: the exact line minimum of the objective with the signs frozen at the last
    # iterate, along its negative gradient; the end: signs unchanged and a relative decrease of
    # at most tol (the offset makes tol |value| and tol / |value| differ).
    problem = _Kinked()
    b0 = np.array([-3.0, 4.0])
    tol = 1e-7
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy's line search knows its options
        b, value, it, converged = patch._steepest_descent(problem.value, problem.value_grad, problem.signs, b0, 200, tol)
    iterates = problem.grad_calls + [b]
    assert converged is True and it == len(problem.grad_calls) and 5 < it < 200
    np.testing.assert_array_equal(iterates[0], b0)
    changed = 0
    for k in range(it):
        old, new = iterates[k], iterates[k + 1]
        signs = problem.signs(old)
        g = problem.grad(old, signs)
        d = -g / np.linalg.norm(g)
        moved = new - old
        np.testing.assert_allclose(moved, (moved @ d) * d, rtol=0, atol=1e-12)  # along -grad
        assert moved @ d > 0
        assert abs(problem.grad(new, signs) @ d) <= 1e-6 * abs(g @ d) + 1e-6  # the line's minimum
        decrease = problem.value(old) - problem.value(new)
        settled = np.array_equal(problem.signs(new), signs) and decrease <= tol * abs(problem.value(old))
        assert settled == (k == it - 1), k
        changed += not np.array_equal(problem.signs(new), signs)
    assert changed > 0  # the signs changed on the way
    assert value == problem.value(b)
    # The iteration limit.
    problem = _Kinked()
    b, value, it, converged = patch._steepest_descent(problem.value, problem.value_grad, problem.signs, b0, 2, tol)
    assert (it, converged) == (2, False) and len(problem.grad_calls) == 2 and value == problem.value(b)
    assert problem.value(b) < problem.value(problem.grad_calls[1]) < problem.value(b0)


def test_steepest_descent_stops_at_a_zero_gradient_or_without_descent():
    problem = _Kinked()
    problem.w = 0.0
    minimum = np.linalg.solve(problem.a, problem.t)  # the gradient 0 there
    b, value, it, converged = patch._steepest_descent(problem.value, problem.value_grad, problem.signs, minimum, 50, 1e-7)
    assert (it, converged, value) == (1, True, problem.value(minimum)) and np.array_equal(b, minimum)
    # At a minimum whose supplied gradient does not vanish (a one-sided one at a kink): no
    # point along the line is lower, the iterate is kept.
    bowl = _Kinked()
    bowl.w = 0.0
    one_sided = lambda b, signs=None: (bowl.value(b), np.array([1.0, 0.0]))
    b, value, it, converged = patch._steepest_descent(bowl.value, one_sided, bowl.signs, minimum, 50, 1e-7)
    assert (it, converged, value) == (1, True, bowl.value(minimum)) and np.array_equal(b, minimum)
