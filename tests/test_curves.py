"""DataCurve validation and per-curve local fits against exact plane sections."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit import DataCurve, analytic, fit_curve
from toolkit import curves as C
from toolkit.geometry import sampling_planes


def circle_curve(radius: float, half_angle: float, n: int, rng=None, noise=0.0) -> DataCurve:
    """Arc of a circle in the xz-plane, through p = (0, 0, radius), convex upwards."""
    t = np.linspace(-half_angle, half_angle, n)
    pts = np.column_stack([radius * np.sin(t), np.zeros(n), radius * np.cos(t)])
    if noise:
        pts = pts + rng.normal(0.0, noise, pts.shape)
    return DataCurve(pts, [0, 1, 0], [0, 0, -1], name="arc")


class TestDataCurve:
    def test_normalises_directions_and_freezes_points(self):
        c = circle_curve(10.0, 0.3, 9)
        c2 = DataCurve(c.points, [0, 3, 0], [0, 0, -2])
        np.testing.assert_allclose(c2.plane_normal, [0, 1, 0])
        np.testing.assert_allclose(c2.approach, [0, 0, -1])
        with pytest.raises(ValueError):
            c2.points[0, 0] = 1.0

    @pytest.mark.parametrize(
        "points, normal, approach, message",
        [
            (np.zeros((5, 2)), [0, 1, 0], [0, 0, -1], r"shape \(n, 3\)"),
            ([[0, 0, np.nan]] * 5, [0, 1, 0], [0, 0, -1], "NaN or inf in rows"),
            ([[0, 0, np.inf]] * 5, [0, 1, 0], [0, 0, -1], "NaN or inf"),
            (np.zeros((5, 3)), [0, 0, 0], [0, 0, -1], "non-zero"),
            (np.zeros((5, 3)), [0, 1, 0], [0, 1, 0], "perpendicular to the sampling plane"),
            (np.zeros((5, 3)), [0, 1], [0, 0, -1], r"shape \(3,\)"),
        ],
    )
    def test_rejects_bad_input_naming_the_curve(self, points, normal, approach, message):
        with pytest.raises(ValueError, match=message) as err:
            DataCurve(points, normal, approach, name="alpha")
        assert "alpha" in str(err.value)


class TestFitCurve:
    def test_circle_exact(self):
        f = fit_curve(circle_curve(10.0, 0.5, 41), [0, 0, 10.0])
        assert f.curvature == pytest.approx(-0.1, rel=1e-5)
        np.testing.assert_allclose(np.abs(f.tangent), [1, 0, 0], atol=1e-7)
        np.testing.assert_allclose(f.normal, [0, 0, 1], atol=1e-7)
        assert abs(f.offset) < 1e-3

    @pytest.mark.parametrize("tilt", [0.0, 17.0, 25.0])
    def test_exact_ellipsoid_section(self, tilt):
        surface = analytic.Ellipsoid(30.0, 45.0, 60.0)
        p = analytic.project_to_surface(surface, np.array([[10.0, 12.0, 60.0]]))[0]
        normals, _, approaches = sampling_planes([0.1, 0.2, -1], [33.0], [tilt])
        c = analytic.section_curve(surface, p, normals[0], approaches[0], 6.0, 41)
        exact_k, exact_t = analytic.section_curvature(surface, p, normals[0])
        f = fit_curve(c, p)
        assert f.curvature == pytest.approx(exact_k, rel=5e-5)
        assert abs(f.tangent @ exact_t) == pytest.approx(1.0, abs=1e-10)
        # Exact data: the rule picks more than a quadratic over a small window.
        assert f.degree >= 3 and f.half_window < 6.0
        assert f.noise_std < 1e-5  # the quartic noise windows see model error only

    def test_facets_sampled_finer_than_their_edges(self):
        # A mesh's section: a polygon with vertices on a circle of radius 15 mm, edges 0.9 to
        # 2.1 mm long, sampled every 0.1 mm. Locally every sample lies on a straight line, so
        # the local noise estimate saw almost none and tiny windows looked exact: a median
        # error of 7.1% at 29 reported standard errors (now 2.3% at 1.7).
        rng = np.random.default_rng(3)
        rel, z = [], []
        for _ in range(40):
            xs = np.cumsum(rng.uniform(0.9, 2.1, 12))
            xs -= xs[6] + rng.uniform(0.0, 1.5)  # the reference point somewhere on a facet
            vz = np.sqrt(15.0**2 - xs**2)
            x = np.arange(-5.0, 5.0 + 1e-9, 0.1)
            curve = DataCurve(np.column_stack([x, 0.0 * x, np.interp(x, xs, vz)]), [0, 1, 0], [0, 0, -1])
            f = fit_curve(curve, [0.0, 0.0, np.interp(0.0, xs, vz)])
            rel.append(abs(15.0 * f.curvature + 1.0))
            z.append(abs(f.curvature + 1.0 / 15.0) / f.curvature_std)
            assert f.noise_std > 1e-3 and f.noise_correlation > 1.5  # facets: about 4e-3 mm, 3 samples
        assert np.median(rel) < 0.05 and np.median(z) < 2.5

    def test_noisy_round_trip_with_honest_error_estimate(self):
        rng = np.random.default_rng(11)
        z = []
        for _ in range(60):
            f = fit_curve(circle_curve(20.0, 0.6, 101, rng, noise=0.01), [0, 0, 20.0])
            z.append(abs(f.curvature + 0.05) / f.curvature_std)
            assert f.noise_std == pytest.approx(0.01, rel=0.4)
            assert f.curvature == pytest.approx(-0.05, rel=0.05)
        z = np.array(z)
        # The reported error (noise and predicted bias) covers the real one, without
        # being uselessly pessimistic.
        assert np.mean(z <= 2.0) >= 0.85
        assert np.median(z) >= 0.2

    @pytest.mark.parametrize("n_points, covered, worst", [(7, 0.9, 5.0), (11, 0.95, 4.0)])
    def test_short_noisy_curves_report_an_honest_error(self, n_points, covered, worst):
        # One noise window holds the whole curve. Its middle residual alone (1 degree of
        # freedom) underestimated the noise tenfold one time in twelve, and the choice
        # favoured fits over the pilot's own window, whose bias the noise hid: errors were
        # within twice the reported one 67% (7 points) and 55% (11) of the time, up to 25
        # times it. Then 83% and 87% from the residuals normal to the curve alone (2 degrees
        # of freedom on 7 points); with the scatter across the plane too, 93% and 98%, at
        # most 3.9 times it.
        rng = np.random.default_rng(3)
        z = []
        for _ in range(100):
            f = fit_curve(circle_curve(20.0, 0.4, n_points, rng, noise=0.02), [0, 0, 20.0])
            z.append(abs(f.curvature + 0.05) / f.curvature_std)
        z = np.array(z)
        assert np.mean(z <= 2.0) >= covered and max(z) < worst

    def test_noise_widens_the_window(self):
        rng = np.random.default_rng(5)
        exact = fit_curve(circle_curve(20.0, 0.6, 101), [0, 0, 20.0])
        noisy = fit_curve(circle_curve(20.0, 0.6, 101, rng, noise=0.02), [0, 0, 20.0])
        assert noisy.half_window > exact.half_window

    def test_forced_degree_and_window(self):
        f = fit_curve(circle_curve(10.0, 0.5, 41), [0, 0, 10.0], degree=2, half_window=2.0)
        assert (f.degree, f.half_window) == (2, 2.0)
        # A quadratic over +-2 mm on a circle of radius 10 is biased by about (h k)^2 / 8.
        assert f.curvature == pytest.approx(-0.1, rel=0.01)

    def test_five_point_curve_reports_its_error(self):
        # Only a quadratic fits 5 points with spare; its bias shows in the reported error.
        f = fit_curve(circle_curve(10.0, 0.2, 5), [0, 0, 10.0])
        assert f.degree == 2
        assert abs(f.curvature + 0.1) <= 3.0 * f.curvature_std
        assert f.curvature_std <= 0.03 * 0.1

    def test_too_few_points_names_the_curve(self):
        with pytest.raises(ValueError, match="arc: 4 points, the local fit needs at least 5"):
            fit_curve(circle_curve(10.0, 0.2, 4), [0, 0, 10.0])

    def test_curve_not_through_reference(self):
        with pytest.raises(ValueError, match="arc: the curve passes .* from the reference point"):
            fit_curve(circle_curve(10.0, 0.5, 41), [0, 0, 11.0])

    def test_reference_far_along_the_curve(self):
        c = circle_curve(10.0, 0.5, 41)
        shifted = c.with_points(c.points[c.points[:, 0] > 2.0])
        with pytest.raises(ValueError, match="does not pass through it"):
            fit_curve(shifted, [0, 0, 10.0])

    def test_a_gap_in_the_samples_around_the_reference(self):
        # No sample within 40% of the half-extent of p: the curve still passes through it.
        c = circle_curve(10.0, 0.5, 41)
        gapped = c.with_points(c.points[np.abs(c.points[:, 0]) > 0.4 * 4.8])
        f = fit_curve(gapped, [0, 0, 10.0])
        assert f.curvature == pytest.approx(-0.1, rel=2e-3)
        assert abs(f.curvature + 0.1) <= 2.0 * f.curvature_std

    def test_points_off_the_plane(self):
        c = circle_curve(10.0, 0.5, 41)
        moved = c.with_points(c.points + [0, 1.0, 0])
        with pytest.raises(ValueError, match="from the sampling plane"):
            fit_curve(moved, [0, 0, 10.0])

    @pytest.mark.parametrize("kw, message", [({"degree": 1}, "degree"), ({"half_window": -1.0}, "half_window")])
    def test_bad_settings(self, kw, message):
        with pytest.raises(ValueError, match=message):
            fit_curve(circle_curve(10.0, 0.5, 41), [0, 0, 10.0], **kw)

    def test_noise_that_swaps_neighbours_does_not_cut_the_curve(self):
        rng = np.random.default_rng(2)
        c = circle_curve(5.0, 0.5, 201, rng, noise=0.03)  # noise > sample spacing (0.025 mm)
        f = fit_curve(c, [0, 0, 5.0])
        assert f.curvature == pytest.approx(-0.2, rel=0.1)
        assert f.half_window > 1.0


def test_heavy_noise_never_picks_a_wild_small_window():
    # Noise of 10 % of the curve's extent once let a degree-6 fit over 10 points win: its
    # slope (about 14) shrank the curvature's apparent error by (1 + c1^2)^1.5.
    rng = np.random.default_rng(9)
    z = []
    for _ in range(20):
        f = fit_curve(circle_curve(30.0, 0.4, 41, rng, noise=1.2), [0, 0, 30.0])
        z.append(abs(f.curvature + 1 / 30.0) / f.curvature_std)
        assert abs(f.tangent @ [1, 0, 0]) > 0.9
    assert max(z) < 5.0


# --- Known values of the helpers and of the reported fields (the mutation run's survivors,
# docs/mutation.md). Each checks a value against an independent computation or a property the
# docstrings promise, with its tolerance stated.


def _acf_length(r):
    """The integrated autocorrelation as documented, summed lag by lag in plain Python."""
    n = len(r)
    acf = [float(np.dot(r[: n - j], r[j:])) for j in range(n)]
    total = 0.0
    for j in range(1, n):
        if acf[j] <= 0.0:
            break
        total += acf[j]
    return 1.0 + 2.0 * total / acf[0]


class TestCorrelationLength:
    @pytest.mark.parametrize("n", [40, 256, 257, 600])
    def test_equals_the_integrated_autocorrelation_on_both_paths(self, n):
        # n <= 256 is summed directly, above by FFT: both must give the documented value, to
        # rounding (1e-9 relative). A moving average of 3 white samples: tau near 3.
        rng = np.random.default_rng(n)
        r = np.convolve(rng.normal(size=n + 2), np.ones(3), mode="valid")
        assert C.correlation_length(r) == pytest.approx(_acf_length(r), rel=1e-9)
        if n >= 256:
            assert 2.0 < C.correlation_length(r) < 4.0

    def test_a_lag_of_exactly_zero_correlation_ends_the_sum(self):
        # acf = [3, 0, 2, 0, 1]: the sum stops at lag 1 (acf <= 0), giving exactly 1.
        assert C.correlation_length(np.array([1.0, 0.0, 1.0, 0.0, 1.0])) == 1.0

    def test_no_deviation_counts_as_one_sample(self):
        assert C.correlation_length(np.zeros(10)) == 1.0
        assert C.correlation_length(np.zeros(300)) == 1.0

    def test_blocks_of_equal_values(self):
        # Alternating blocks of 4 equal values (+1 then -1): the acf falls linearly from 1 to 0
        # at lag 2 (1/2 at lag 1), so tau = 1 + 2 / 2 = 2, up to the end effect of 400 samples
        # (1 %).
        r = np.repeat(np.tile([1.0, -1.0], 50), 4)
        assert C.correlation_length(r) == pytest.approx(2.0, rel=0.01)


def _roughness_oracle(s, w):
    """:func:`roughness` as documented, by one Legendre least-squares fit per degree."""
    n = len(s)
    top = min(C.ROUGHNESS_MAX_DEGREE, (len(np.unique(s)) - 1) // 3)
    if top < 4:
        return 0.0, 1.0
    x = 2.0 * (s - s.min()) / (s.max() - s.min()) - 1.0
    degrees = list(range(4, top + 1, 2))
    resid = [w - np.polynomial.legendre.legval(x, np.polynomial.legendre.legfit(x, w, d)) for d in degrees]
    per_dof = [float(r @ r) / (n - d - 1) for r, d in zip(resid, degrees)]
    best = int(np.argmin(per_dof))
    if best > 0 and per_dof[best] < C.ROUGHNESS_PLATEAU**2 * per_dof[best - 1]:
        return 0.0, 1.0
    return float(np.sqrt(per_dof[best])), _acf_length(resid[best])


class TestRoughness:
    @pytest.mark.parametrize("n", [13, 16, 17, 20, 41, 200])
    def test_white_noise_on_a_smooth_curve(self, n):
        # 13 to 18 points reach only the quartic, 19 to 21 the sextic too, 200 every even
        # degree to 16: the value is the least residual per degree of freedom (1e-6 relative
        # against separate fits), and that of white noise is near its std.
        rng = np.random.default_rng(n)
        s = np.sort(rng.uniform(-3.0, 3.0, n))
        w = 0.05 * s**2 + rng.normal(0.0, 0.01, n)
        rough, tau = C.roughness(s, w)
        want_rough, want_tau = _roughness_oracle(s, w)
        assert rough == pytest.approx(want_rough, rel=1e-6)
        assert tau == pytest.approx(want_tau, rel=1e-6)
        if n == 200:
            assert rough == pytest.approx(0.01, rel=0.2) and tau < 1.5

    def test_too_short_for_a_quartic(self):
        s = np.linspace(-1.0, 1.0, 12)  # (12 - 1) // 3 = 3 < 4
        assert C.roughness(s, np.random.default_rng(0).normal(size=12)) == (0.0, 1.0)

    @pytest.mark.parametrize("ratio, plateau", [(0.18, False), (0.35, True)])
    def test_the_plateau_rule(self, ratio, plateau):
        # 20 points: degrees 4 and 6. A sextic part sized so that the sextic's residual per
        # degree of freedom is `ratio` times the quartic's: below ROUGHNESS_PLATEAU^2 = 0.25
        # the residual still falls (smooth shape, not noise: (0, 1)), above it is the plateau.
        n = 20
        s = np.linspace(-2.0, 2.0, n)
        q, _ = np.linalg.qr(np.polynomial.legendre.legvander(s / 2.0, 6))
        e = np.random.default_rng(4).normal(size=n)
        e -= q @ (q.T @ e)  # the part no sextic explains
        u = q[:, 5] + q[:, 6]  # degree 5 and 6 parts the quartic misses
        # (|e|^2 / 13) / ((|e|^2 + a^2 |u|^2) / 15) = ratio
        a = np.sqrt((15.0 / (13.0 * ratio) - 1.0) * (e @ e) / (u @ u))
        rough, tau = C.roughness(s, e + a * u)
        if plateau:
            assert rough == pytest.approx(np.sqrt(e @ e / 13.0), rel=1e-9)
        else:
            assert (rough, tau) == (0.0, 1.0)


def _noise_oracle(s, v):
    """:func:`local_noise_std` of one row ``v`` as documented, window by window: a polynomial
    fit, the residual divided by sqrt(1 - leverage) (the hat matrix's diagonal), at the middle
    point (every point when fewer than NOISE_MIN_WINDOWS windows), outliers above
    NOISE_OUTLIER_RATIO times the median dropped."""
    n = len(s)
    m = min(C.NOISE_WINDOW, n)
    deg = min(4, m - 3)
    middle = n - m + 1 >= C.NOISE_MIN_WINDOWS
    z = []
    for start in range(n - m + 1):
        ss, vv = s[start : start + m], v[start : start + m]
        x = (ss - ss[m // 2]) / np.max(np.abs(ss - ss[m // 2]))
        a = np.vander(x, deg + 1)
        hat = a @ np.linalg.solve(a.T @ a, a.T)
        r = vv - hat @ vv
        rows = [m // 2] if middle else range(m)
        z.extend(r[i] ** 2 / (1.0 - hat[i, i]) for i in rows)
    z = np.array(z)
    z = z[z <= C.NOISE_OUTLIER_RATIO * np.median(z)]
    return float(np.sqrt(np.mean(z)))


class TestLocalNoise:
    @pytest.mark.parametrize("n", [6, 7, 11, 17, 18, 19, 60])
    def test_equals_the_windowed_fits(self, n):
        # 6 to 11 points: one window, a polynomial of degree m - 3 up to 4, every point; 18 points
        # make 8 windows, the fewest that use middle points only. 1e-8 relative.
        rng = np.random.default_rng(n)
        s = np.sort(rng.uniform(-2.0, 2.0, n))
        v = np.vstack([np.sin(s) + rng.normal(0.0, 0.01, n), rng.normal(0.0, 0.03, n)])
        got = C.local_noise_std(s, v)
        assert got.shape == (2,)
        np.testing.assert_allclose(got, [_noise_oracle(s, row) for row in v], rtol=1e-8)

    def test_an_outlier_is_dropped(self):
        rng = np.random.default_rng(1)
        s = np.linspace(0.0, 5.0, 60)
        v = rng.normal(0.0, 0.01, 60)
        v[30] += 5.0  # 500 sigma
        got = float(C.local_noise_std(s, v[None, :])[0])
        assert got == pytest.approx(_noise_oracle(s, v), rel=1e-8)
        assert got < 0.02

    def test_several_curves_at_once_as_each_alone(self):
        # Curves of equal and of unequal lengths in one call (one group, fitted together, then
        # split per curve): each as it is alone, 1e-12 relative.
        rng = np.random.default_rng(2)
        samples = []
        for n, sd in [(30, 0.01), (45, 0.05), (30, 0.2), (45, 0.001), (9, 0.02), (70, 0.1)]:
            s = np.sort(rng.uniform(-3.0, 3.0, n))
            samples.append((s, np.vstack([s**2 / 10 + rng.normal(0.0, sd, n), rng.normal(0.0, sd, n)])))
        together = C.local_noise_stds(samples)
        for (s, v), got in zip(samples, together):
            np.testing.assert_allclose(got, C.local_noise_std(s, v), rtol=1e-12)
            np.testing.assert_allclose(got, [_noise_oracle(s, row) for row in v], rtol=1e-8)
        equal = C.local_noise_stds([samples[0], samples[2]])
        np.testing.assert_allclose(equal[1], together[2], rtol=1e-12)
        two_lengths = C.local_noise_stds([samples[0], samples[1], samples[2]])  # 30, 45, 30 points
        for got, i in zip(two_lengths, [0, 1, 2]):
            np.testing.assert_allclose(got, together[i], rtol=1e-12)
        assert C.local_noise_stds([]) == []


class TestPolylineDistance:
    def test_one_point(self):
        assert C._polyline_distance(np.array([3.0]), np.array([4.0])) == 5.0

    def test_nearest_inside_a_segment(self):
        # One segment from (-1, 2) to (3, 2): nearest at (0, 2), distance 2 (its ends are
        # sqrt(5) and sqrt(13) away). Two segments, the second farther.
        assert C._polyline_distance(np.array([-1.0, 3.0]), np.array([2.0, 2.0])) == pytest.approx(2.0, abs=1e-12)
        got = C._polyline_distance(np.array([-1.0, 3.0, 4.0]), np.array([2.0, 2.0, 5.0]))
        assert got == pytest.approx(2.0, abs=1e-12)
        # a slanted segment from (-2, 1) to (2, 3): the line x - 2y + 4 = 0, 4 / sqrt(5) away
        got = C._polyline_distance(np.array([-2.0, 2.0]), np.array([1.0, 3.0]))
        assert got == pytest.approx(4.0 / np.sqrt(5.0), abs=1e-12)
        # a short segment (0.6 mm) and a second segment nearer than the first
        assert C._polyline_distance(np.array([-0.3, 0.3]), np.array([0.2, 0.2])) == pytest.approx(0.2, abs=1e-12)
        got = C._polyline_distance(np.array([3.0, 1.0, -1.0]), np.array([4.0, 1.0, 1.0]))
        assert got == pytest.approx(1.0, abs=1e-12)

    def test_nearest_at_an_end(self):
        # segments from (1, 1) to (2, 1) to (5, 3): the nearest point is the first vertex
        got = C._polyline_distance(np.array([1.0, 2.0, 5.0]), np.array([1.0, 1.0, 3.0]))
        assert got == pytest.approx(np.sqrt(2.0), abs=1e-12)
        # ... and the last, the segments pointing away from the origin beyond it
        got = C._polyline_distance(np.array([-5.0, -3.0]), np.array([-4.0, -1.0]))
        assert got == pytest.approx(np.hypot(3.0, 1.0), abs=1e-12)

    def test_a_repeated_point(self):
        # a zero-length segment (two equal samples) is its point, not NaN
        got = C._polyline_distance(np.array([1.0, 1.0, 2.0]), np.array([0.5, 0.5, 0.5]))
        assert got == pytest.approx(np.hypot(1.0, 0.5), abs=1e-12)


@pytest.mark.parametrize("radius, half_angle, n, noise", [(20.0, 0.6, 101, 0.01), (10.0, 0.5, 41, 0.005)])
def test_reported_errors_match_the_actual_rms_errors(radius, half_angle, n, noise):
    # 200 noisy arcs: the reported curvature_std and tangent_std (root mean squared errors,
    # noise and predicted bias) against the actual RMS errors of curvature and tangent angle.
    # Measured ratios 0.99 / 0.87 and 1.02 / 0.94; the bounds allow 25 % (the RMS of 200
    # samples scatters by about 5 %). The tangent is chosen separately from the curvature.
    rng = np.random.default_rng(7)
    dk, dt, sk, st, separate = [], [], [], [], []
    for _ in range(200):
        f = fit_curve(circle_curve(radius, half_angle, n, rng, noise), [0, 0, radius])
        t = f.tangent * np.sign(f.tangent[0])
        dk.append(f.curvature + 1.0 / radius)
        dt.append(np.arctan2(t[2], t[0]))
        sk.append(f.curvature_std)
        st.append(f.tangent_std)
        separate.append((f.tangent_degree, f.tangent_half_window) != (f.degree, f.half_window))
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))  # noqa: E731
    assert 0.8 <= rms(dk) / rms(sk) <= 1.25
    assert 0.75 <= rms(dt) / rms(st) <= 1.25
    assert np.mean(separate) > 0.5


class TestFitFields:
    def test_names_and_counts(self):
        c = circle_curve(10.0, 0.5, 41)
        assert c.with_points(c.points + [0.0, 0.0, 1e-3]).name == "arc"
        f = fit_curve(c, [0, 0, 10.0])
        assert f.name == "arc"
        # n_used is the points in the curvature window (the arc is its own graph run: |x| <= h)
        x = c.points[:, 0]
        assert f.n_used == int(np.sum(np.abs(x) <= f.half_window * (1 + 1e-9)))
        # every window holds WINDOW_SPARE_POINTS beyond the degree's own
        assert f.n_used >= f.degree + 1 + C.WINDOW_SPARE_POINTS
        assert f.tangent_degree in C.AUTO_DEGREES
        assert 0.0 < f.tangent_half_window <= 5.0
        assert np.sum(np.abs(x) <= f.tangent_half_window * (1 + 1e-9)) >= f.tangent_degree + 1 + C.WINDOW_SPARE_POINTS

    def test_exact_data_uses_the_smallest_window_with_spare_points(self):
        surface = analytic.Ellipsoid(30.0, 45.0, 60.0)
        p = analytic.project_to_surface(surface, np.array([[10.0, 12.0, 60.0]]))[0]
        normals, _, approaches = sampling_planes([0.1, 0.2, -1], [33.0], [17.0])
        f = fit_curve(analytic.section_curve(surface, p, normals[0], approaches[0], 6.0, 41), p)
        assert f.degree + 1 + C.WINDOW_SPARE_POINTS <= f.n_used

    @pytest.mark.parametrize("delta", [0.02, -0.05])
    def test_offset_from_the_reference(self, delta):
        # The reference point moved delta up (along the outward normal, +z): the fitted curve
        # passes delta farther below it, the offset falls by delta (1e-7 mm: the fit is linear
        # in w and the constant goes to c0; one forced fit for both points; the frame turns a
        # little with the point).
        c = circle_curve(10.0, 0.5, 41)
        at_top = fit_curve(c, [0, 0, 10.0], degree=4, half_window=2.0)
        f = fit_curve(c, [0, 0, 10.0 + delta], degree=4, half_window=2.0)
        assert f.offset - at_top.offset == pytest.approx(-delta, abs=1e-7)  # measured 3e-9, 2e-8
        assert abs(at_top.offset) < 1e-5  # a quartic's c0 bias on the arc

    def test_forced_settings_at_their_bounds(self):
        c = circle_curve(10.0, 0.5, 41)
        assert fit_curve(c, [0, 0, 10.0], degree=8).degree == 8
        assert fit_curve(c, [0, 0, 10.0], half_window=0.5).half_window == 0.5
        with pytest.raises(ValueError, match="arc: half_window must be positive, got 0"):
            fit_curve(c, [0, 0, 10.0], half_window=0.0)
        with pytest.raises(ValueError, match="arc: degree must be an integer between 2 and 8, got 9"):
            fit_curve(c, [0, 0, 10.0], degree=9)

    def test_a_forced_window_too_small(self):
        # 41 points over +-4.8 mm, 0.24 mm apart: +-0.3 mm holds 3, a quadratic needs 5
        with pytest.raises(ValueError, match="arc: no fit window holds 5 points around the reference point"):
            fit_curve(circle_curve(10.0, 0.5, 41), [0, 0, 10.0], half_window=0.3)

    def test_noise_correlation_is_the_roughness_correlation_on_facets(self):
        # A polygon's section (as in test_facets_sampled_finer_than_their_edges): the local
        # noise sees almost nothing, so noise_std is the roughness and noise_correlation its
        # correlation length tau (both to 1e-12 relative), several samples.
        rng = np.random.default_rng(3)
        xs = np.cumsum(rng.uniform(0.9, 2.1, 12))
        xs -= xs[6] + 0.7
        vz = np.sqrt(15.0**2 - xs**2)
        x = np.arange(-5.0, 5.0 + 1e-9, 0.1)
        curve = DataCurve(np.column_stack([x, 0.0 * x, np.interp(x, xs, vz)]), [0, 1, 0], [0, 0, -1])
        p = [0.0, 0.0, np.interp(0.0, xs, vz)]
        run = C.plane_run(curve, np.array(p), 5)
        rough, tau = C.roughness(run.s, run.w)
        f = fit_curve(curve, p)
        assert f.noise_std == pytest.approx(rough, rel=1e-12)
        assert f.noise_correlation == pytest.approx(tau, rel=1e-12)
        assert tau > 1.5


class TestGraphRun:
    # A hairpin: out along w = 0 at s = -5, -4, ..., 14, back along w = 2 at s = 13, ..., -5
    # (39 points, stride k = min(5, 38 // 4) = 5). Comparisons j -> j + 5 retreat from j = 17
    # on (s[22] = 11 < s[17] = 12), so the first run of 5 retreats starts at 17 and the run
    # ends at 17 + 5 = 22: the out leg and the two points of the turn within the stride.
    S = np.concatenate([np.arange(20.0), 18.0 - np.arange(19.0)]) - 5.0
    W = np.concatenate([np.zeros(20), np.full(19, 2.0)])

    def test_a_hairpin_is_cut_at_its_turn(self):
        assert C._graph_run(self.S, self.W) == slice(0, 22)
        # the same points in the opposite order: the run starts 22 points from the end
        assert C._graph_run(self.S[::-1], self.W[::-1]) == slice(17, 39)
        # s pointing the other way (decreasing along the out leg): the same cut
        assert C._graph_run(-self.S, self.W) == slice(0, 22)
        # the reference point on the return leg: the turn is before it, the run starts at 17
        assert C._graph_run(self.S, self.W - 2.0) == slice(17, 39)

    def test_two_hairpins_cut_on_both_sides(self):
        # a zig-zag: back (s from 14 down to -5), out (-5 .. 14), back again; p on the middle leg
        s = np.concatenate([14.0 - np.arange(20.0), np.arange(-4.0, 15.0), 13.0 - np.arange(19.0)])
        w = np.concatenate([np.full(20, -2.0), np.zeros(19), np.full(19, 2.0)])
        # 58 points, k = 5, p at index 24. Comparisons retreat for j <= 16 and j >= 36: the
        # last run of 5 retreats wholly before p starts at 12 (lo = 12 + 5 = 17), the first
        # after it at 36 (hi = 36 + 5 = 41): the middle leg (20 to 38) and two points of each turn.
        assert C._graph_run(s, w) == slice(17, 41)

    @pytest.mark.parametrize("n", [1, 2, 3, 5, 12, 40])
    def test_a_graph_is_kept_whole(self, n):
        s = np.arange(n) - n // 2 + 0.1
        assert range(n)[C._graph_run(s, 0.0 * s)] == range(n)
        assert range(n)[C._graph_run(-s, 0.0 * s)] == range(n)

    def test_neighbours_swapped_by_noise_do_not_cut_it(self):
        s = np.arange(40.0) - 20.0
        s[[10, 11]] = s[[11, 10]]
        s[[30, 31]] = s[[31, 30]]
        assert range(40)[C._graph_run(s, 0.0 * s)] == range(40)


class TestPlaneRun:
    def test_errors_name_the_curve(self):
        at_p = DataCurve(np.zeros((6, 3)), [0, 1, 0], [0, 0, -1], name="arc")
        with pytest.raises(ValueError, match="^arc: all points coincide with the reference point$"):
            C.plane_run(at_p, np.zeros(3), 5)
        with pytest.raises(ValueError, match="^arc: all points coincide"):
            C.plane_run(at_p.with_points(np.full((6, 3), 7.0)), np.full(3, 7.0), 5)
        with pytest.raises(ValueError, match=r"^arc: points lie a median 1 mm from the sampling plane through the "
                                             r"reference point \(curve extent 5.\d+ mm\); check plane_normal, reference "
                                             r"and the noise \(noise of that size puts points there too"):
            C.plane_run(circle_curve(10.0, 0.5, 41).with_points(circle_curve(10.0, 0.5, 41).points + [0, 1.0, 0]),
                        np.array([0, 0, 10.0]), 5)
        with pytest.raises(ValueError, match="^arc: only 41 points near the reference point before the curve turns back"):
            C.plane_run(circle_curve(10.0, 0.5, 41), np.array([0, 0, 10.0]), 42)
        with pytest.raises(ValueError, match="^arc: the curve passes 1.5 mm from the reference point at its nearest"):
            C.plane_run(circle_curve(10.0, 0.5, 41), np.array([0, 0, 11.5]), 5)

    def test_the_nearest_point_tolerance_is_a_quarter_of_the_half_extent(self):
        # 11 points on an arc of radius 10 mm, +-0.5 rad: half-extent 10 sin 0.5 = 4.794 mm, a
        # sample at the top. The reference point 0.245 half-extents above it passes the nearest
        # point check (0.25) and fails only the fit's own offset check; 0.255 fails the first.
        half = 10.0 * np.sin(0.5)
        c = circle_curve(10.0, 0.5, 11)
        assert C.plane_run(c, np.array([0, 0, 10.0 + 0.245 * half]), 5).s[-1] == pytest.approx(half, rel=1e-12)
        with pytest.raises(ValueError, match="at its nearest"):
            C.plane_run(c, np.array([0, 0, 10.0 + 0.255 * half]), 5)

    def test_resolution_is_float64s_at_the_coordinates(self):
        # TOL.roundoff (1e-13) times the larger of the extent and the largest coordinate
        c = circle_curve(10.0, 0.5, 41)
        far = c.with_points(c.points + [1000.0, 0.0, 0.0])
        # (abs=0: pytest.approx's default absolute tolerance, 1e-12, passed a wrong 1010 here)
        largest = float(np.abs(far.points).max())  # 1004.8 mm: the curve spans 9.6 mm in x
        resolution = C.plane_run(far, np.array([1000.0, 0, 10.0]), 5).resolution
        assert resolution == pytest.approx(1e-13 * largest, rel=1e-12, abs=0)
        assert C.plane_run(c, np.array([0, 0, 10.0]), 5).resolution == pytest.approx(1e-13 * 10.0, rel=1e-12, abs=0)

    @pytest.mark.parametrize("approach", [[0.0, 0.6, -0.8], [0.5, 0.0, -1.0], [0.5, 0.3, -1.0]])
    def test_the_frame_follows_the_curve_whatever_the_approach(self, approach):
        # An approach out of the plane or tilted within it: e_w is the unit outward in-plane
        # direction, and the run's s axis turns onto the chord near p: the tangent at the top
        # of the arc, +-x, to 0.02 rad (the 10 nearest of 41 points are one short of symmetric
        # about p: 0.0125 rad). The curvature as with a straight approach (1e-5 relative).
        c = circle_curve(10.0, 0.5, 41)
        c = DataCurve(c.points, [0, 1, 0], approach, name="arc")
        run = C.plane_run(c, np.array([0, 0, 10.0]), 5)
        assert np.linalg.norm(run.e_w) == pytest.approx(1.0, abs=1e-12)
        assert run.e_w @ [0, 0, 1] > 0.0
        assert abs(run.tangent @ [1, 0, 0]) > np.cos(0.02)
        assert fit_curve(c, [0, 0, 10.0]).curvature == pytest.approx(-0.1, rel=1e-5)

    def test_one_sided_curve_tangent_guess(self):
        # Only x >= 0 sampled, approach tilted 30 deg in the plane: the guess is the chord of
        # the nearest points (x up to about 1.2 mm on the arc), within 0.15 rad of the tangent
        # at p, and the fitted tangent is the tangent at p (1e-6).
        c = circle_curve(10.0, 0.5, 41)
        c = DataCurve(c.points[20:], [0, 1, 0], [np.sin(0.5), 0.0, -np.cos(0.5)], name="arc")
        run = C.plane_run(c, np.array([0, 0, 10.0]), 5)
        assert abs(run.tangent @ [1, 0, 0]) > np.cos(0.15)
        assert abs(fit_curve(c, [0, 0, 10.0]).tangent @ [1, 0, 0]) == pytest.approx(1.0, abs=1e-6)


def test_labels_and_counts_of_curves():
    c = circle_curve(10.0, 0.5, 9)
    assert DataCurve(c.points, [0, 1, 0], [0, 0, -1]).name == "curve"
    assert DataCurve(c.points, [0, 1, 0], [0, 0, -1], name="").name == "curve"
    assert C.as_curves(iter([c, c]), 2) == [c, c]
    with pytest.raises(ValueError, match="^at least 2 data curves needed, got 1$"):
        C.as_curves([c], 2)
    with pytest.raises(ValueError, match="^at least 1 data curve needed, got 0$"):
        C.as_curves([], 1)
    with pytest.raises(ValueError, match="^curve 1 is a str, expected a DataCurve$"):
        C.as_curves([c, "x"], 1)


def test_the_offset_tolerance_of_a_noisy_curve_in_a_forced_window():
    # 201 points over +-4.8 mm, noise 0.01 mm, the window forced to +-0.5 mm (21 points): the
    # tangent fit's c0 has a standard error of 0.0035 mm, so the tolerance is 0.1 h = 0.05 mm
    # (8 c0_std = 0.028 mm is less): a curve passing 0.057 mm from the point is refused, one
    # 0.027 mm from it accepted.
    c = circle_curve(10.0, 0.5, 201, np.random.default_rng(5), 0.01)
    assert fit_curve(c, [0, 0, 10.03], half_window=0.5).offset == pytest.approx(-0.027, abs=0.002)
    with pytest.raises(ValueError, match=r"^arc: the curve passes 0.05\d+ mm from the reference point \(fit window \+-0.5 mm"):
        fit_curve(c, [0, 0, 10.06], half_window=0.5)


def test_reported_values_of_a_sloped_fit():
    # A one-sided noisy arc with a tilted approach: the chosen fits have a slope c1 of about
    # 0.05 in the run's frame, so the slope's factors show (0.25 % to 0.9 %). Each reported
    # value against the chosen fit's coefficients, 1e-9 relative: the curvature's relative
    # error is that of c2 (kappa = 2 c2 / (1 + c1^2)^1.5, the error linear in c2); the
    # tangent angle's error is the slope's times d atan(c1) / d c1 = 1 / (1 + c1^2); the
    # offset is the distance from p to the line w = c0 + c1 s.
    c = circle_curve(10.0, 0.5, 41, np.random.default_rng(5), 0.003)
    c = DataCurve(c.points[20:], [0, 1, 0], [np.sin(0.5), 0.0, -np.cos(0.5)], name="arc")
    p = np.array([0, 0, 10.02])
    run = C.plane_run(c, p, 5)
    sigma, effective = C._noise_levels(run)
    candidates = C._candidates(run.s, run.w, effective, None, None, 5)
    best, c2_rmse = C._least_risk(candidates, 2)
    tan, c1_rmse = C._least_risk(candidates, 1)
    assert abs(tan.coef[1]) > 0.03 and abs(best.coef[1]) > 0.03
    f = fit_curve(c, p)
    assert f.curvature_std / abs(f.curvature) == pytest.approx(c2_rmse / abs(best.coef[2]), rel=1e-9)
    assert f.tangent_std == pytest.approx(c1_rmse / (1.0 + tan.coef[1] ** 2), rel=1e-9)
    assert f.offset == pytest.approx(tan.coef[0] / np.hypot(1.0, tan.coef[1]), rel=1e-9)
    assert f.curvature == pytest.approx(-0.1, rel=0.1)  # -0.106 (3.1 reported errors: one-sided)


@pytest.mark.parametrize("degree", [2, 3, 4, 6])
def test_candidates_are_the_windowed_fits_and_their_predicted_bias(degree):
    # Every candidate against its own least-squares fit over |s| <= h, 1e-7 relative: its
    # coefficients, their standard errors (sigma times the norm of the fit's row), and the
    # bias predicted by the pilot (a fit of PILOT_EXTRA_DEGREE more over the whole run): the
    # pilot's terms above the degree pushed through the candidate's fit, with their noise.
    rng = np.random.default_rng(degree)
    s = np.sort(rng.uniform(-3.0, 3.5, 61))
    w = -0.05 * s**2 + 0.004 * s**3 + 0.002 * s**5 - 1e-4 * s**7 + rng.normal(0.0, 0.001, 61)
    sigma = 0.002
    cands = C._candidates(s, w, sigma, degree, None, degree + 3)
    assert len(cands) >= 4 and cands[0].h == max(-s[0], s[-1])
    top = degree + C.PILOT_EXTRA_DEGREE
    pilot_map = np.linalg.pinv(np.vander(s, top + 1, increasing=True))[degree + 1 :]  # (k, n)
    for cand in cands:
        inside = np.abs(s) <= cand.h * (1 + 1e-12)
        assert cand.n == int(inside.sum()) and cand.n >= degree + 3
        fit_map = np.zeros((degree + 1, len(s)))
        fit_map[:, inside] = np.linalg.pinv(np.vander(s[inside], degree + 1, increasing=True))
        np.testing.assert_allclose(cand.coef, fit_map @ w, rtol=1e-7, atol=1e-12)
        norms = np.linalg.norm(fit_map, axis=1)
        np.testing.assert_allclose([cand.c0_std, cand.c1_std, cand.c2_std], sigma * norms[:3], rtol=1e-7)
        bias_map = fit_map[1:3] @ np.vander(s, top + 1, increasing=True)[:, degree + 1 :] @ pilot_map
        np.testing.assert_allclose([cand.c1_bias, cand.c2_bias], bias_map @ w, rtol=1e-6, atol=1e-12)
        np.testing.assert_allclose([cand.c1_bias_std, cand.c2_bias_std],
                                   sigma * np.linalg.norm(bias_map, axis=1), rtol=1e-6)


def test_points_given_as_lists_or_integers_are_stored_as_float_arrays():
    c = DataCurve([[0, 0, 1], [1, 0, 1], [2, 0, 1]], (0, 1, 0), (0, 0, -1))
    assert isinstance(c.points, np.ndarray) and c.points.dtype == np.float64 and c.points.shape == (3, 3)
    np.testing.assert_array_equal(c.points[:, 0], [0.0, 1.0, 2.0])
    assert not c.points.flags.writeable


def test_a_zero_approach_names_the_curve():
    with pytest.raises(ValueError, match="^alpha: approach"):
        DataCurve(np.zeros((5, 3)), [0, 1, 0], [0, 0, 0], name="alpha")


@pytest.mark.parametrize("ip", [14, 15, 16, 17, 18, 19])
def test_graph_run_with_the_reference_point_near_a_turn(ip):
    # A hairpin of 41 points (out along s = 0 .. 20, back at w = 0.5), p on the out leg up to
    # one point before the apex: k = 5, comparisons j -> j + 5 retreat from j = 18 on, so the
    # first run of 5 retreats at or after p starts at 18 (at 19 for p at 19) and the run ends
    # 5 later. It always holds p and the out leg before it.
    s = np.concatenate([np.arange(21.0), 19.0 - np.arange(20.0)])
    w = np.concatenate([np.zeros(21), np.full(20, 0.5)])
    s, w = s - s[ip], w + 0.01
    assert C._graph_run(s, w) == slice(0, 24 if ip == 19 else 23)


@pytest.mark.parametrize("ip", [30, 35])
def test_plane_run_indexes_the_curves_own_points_when_its_run_starts_late(ip):
    # The hairpin above in the plane y = 0, p on the way back: the graph run through p starts
    # at the apex (index 18), not at the curve's first point, and each entry of `index` is
    # the curve point whose in-plane coordinates are that row of (s, w).
    s = np.concatenate([np.arange(21.0), 19.0 - np.arange(20.0)])
    w = np.concatenate([np.zeros(21), np.full(20, 0.5)])
    pts = np.column_stack([s, np.zeros_like(s), w + 0.01 * s**2 / 20])
    curve = DataCurve(pts, np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0]), name="hairpin")
    r = C.plane_run(curve, pts[ip], 5)
    assert sorted(r.index.tolist()) == list(range(18, 41))
    q = pts[r.index] - pts[ip]
    assert np.allclose(np.column_stack([q @ r.e_s, q @ r.e_w]) @ r.rot.T, np.column_stack([r.s, r.w]), atol=1e-12)


@pytest.mark.parametrize("n", range(1, 10))
def test_median_last_is_numpys_median_along_the_last_axis(n):
    # odd and even lengths, ties, and rows holding a NaN anywhere: the same values as
    # np.median (to the bit: the same arithmetic), NaN exactly where a row holds one
    rng = np.random.default_rng(n)
    z = rng.integers(0, 4, size=(3, 5, n)).astype(float) + rng.random((3, 5, n))
    z[0, 1, -1] = z[0, 1, 0]  # a tie
    z[1, 2, n // 2] = np.nan
    z[2, 0, 0] = np.nan
    want = np.median(z, axis=-1, keepdims=True)
    got = C._median_last(z)
    assert got.shape == (3, 5, 1)
    assert np.array_equal(np.isnan(got), np.isnan(want)) and np.isnan(got).sum() == 2
    assert np.array_equal(got[~np.isnan(got)], want[~np.isnan(want)])


def test_jumps_are_steps_over_four_median_steps_or_spacings():
    x = np.arange(21) * 0.5
    z = np.zeros_like(x)
    z[15:] = 3.0  # a 3.04 mm step between contacts 14 and 15; the others 0.5 mm
    z[18:] = 9.0  # and a 6.02 mm one between 17 and 18
    pts = np.column_stack([x, np.zeros_like(x), z])
    index, length = C.jumps(pts)
    np.testing.assert_array_equal(index, [14, 17])
    np.testing.assert_allclose(length, [np.hypot(0.5, 3.0), np.hypot(0.5, 6.0)], rtol=1e-15)
    # a spacing over the median sets the limit instead: 4 x 0.8 mm passes the first, not the second
    np.testing.assert_array_equal(C.jumps(pts, spacing_mm=0.8)[0], [17])
    np.testing.assert_array_equal(C.jumps(pts, spacing_mm=0.3)[0], [14, 17])  # (under the median: the median's)
    # exactly four median steps is no jump; a hair more is
    at = np.column_stack([np.r_[0.0, 1.0, 2.0, 6.0], np.zeros(4), np.zeros(4)])
    assert len(C.jumps(at)[0]) == 0 and C.jumps(at + np.array([[0, 0, 0]] * 3 + [[1e-9, 0, 0]]))[0].tolist() == [2]
    # nothing to step between
    for few in (np.zeros((1, 3)), np.zeros((0, 3))):
        index, length = C.jumps(few)
        assert index.shape == (0,) and length.shape == (0,) and index.dtype.kind == "i"
    assert C.JUMP_FACTOR == 4.0


def test_a_forced_degree_is_an_integer_in_range_or_named():
    assert C.check_degree(None, 2, 8) is None
    for ok in (2, 8, np.int64(5), np.int32(3)):
        got = C.check_degree(ok, 2, 8)
        assert got == ok and type(got) is int
    for bad, shown in ((1, "1"), (9, "9"), (4.0, "4.0"), (4.5, "4.5"), (True, "True"), ("4", "'4'"), (np.float64(4), "4.0")):
        with pytest.raises(ValueError, match=rf"^degree must be an integer between 2 and 8, got {shown}$"):
            C.check_degree(bad, 2, 8)
    # the per-curve fit names the curve
    sphere, p = analytic.Sphere(30.0), np.array([0.0, 0.0, 30.0])
    curve = analytic.exact_curves(sphere, p, (0,), None, 8.0, 41)[0]
    with pytest.raises(ValueError, match=r"^curve 0: degree must be an integer between 2 and 8, got 4.0$"):
        fit_curve(curve, p, degree=4.0)
