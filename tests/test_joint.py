"""The joint fit, the default curvature estimator (toolkit/joint.py), against exact geometry:
as accurate as each alternative on noisy scenes, exact on exact data, honest errors,
invariances, and the same refusals as the per-curve estimator."""

from __future__ import annotations

import importlib.util
import itertools
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from test_scene import BASE
from toolkit import DataCurve, DegenerateSampling, analytic, estimate_curvature, joint
from toolkit.jets import osculating_jet
from toolkit.scene import SceneError, parse_scene

_BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_estimator.py"
_spec = importlib.util.spec_from_file_location("bench_estimator", _BENCH)
bench_estimator = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_estimator)
#: The benchmark's scene generator (ellipsoids, tori outer and inner, quartic graphs, random
#: poses; seed 7 unless given).
scenes = bench_estimator.scenes

POINTS = 41
NOISES = (0.01, 0.02)
#: Scenes per noise level. The 90th percentile of 24 or 60 scenes is too noisy to rank the
#: estimators at 0.02 mm (seed 7: the default's p90 3.9e-2 against the per-curve degree-2
#: whole-curve fit's 3.7e-2 on 24 scenes, 5.6e-2 against the degree-2 jet's 5.4e-2 on 60);
#: 100 (and 200) rank it first in every statistic.
NOISY_SCENES = 100


def half_length(kmax: float) -> float:
    return min(15.0, 0.35 / kmax)


def relative_error(k1: float, k2: float, exact, kmax: float) -> float:
    return max(abs(k1 - exact.k1[0]), abs(k2 - exact.k2[0])) / kmax


def alternatives(curves, p, half):
    """Each alternative's ``(k1, k2)`` on the same curves: the per-curve estimate (automatic,
    and forced to degree 2 or 4 over the whole curve or half of it) and the osculating jets
    of degree 2 and 4 over all points."""
    out = {"per-curve auto": estimate_curvature(curves, p, estimator="per-curve")}
    for degree in (2, 4):
        for share, label in ((1.0, "whole curve"), (0.5, "half curve")):
            out[f"per-curve degree {degree}, {label}"] = estimate_curvature(
                curves, p, estimator="per-curve", degree=degree, half_window=share * half)
    out = {name: (e.k1, e.k2) for name, e in out.items()}
    pts = np.vstack([c.points for c in curves])
    outward = -np.sum([c.approach for c in curves], axis=0)
    for degree in (2, 4):
        jet = osculating_jet(pts, p, outward, degree)
        out[f"jet degree {degree}"] = (jet["k1"], jet["k2"])
    return out


@pytest.fixture(scope="module")
def noisy_runs():
    """Per noise level: relative errors of the default and of each alternative, and the
    default's ``|dk_i| / k_i_std``, on the benchmark's scenes (41 points, seeded Gaussian
    noise on every coordinate)."""
    runs = {}
    for noise in NOISES:
        errors: dict[str, list[float]] = {}
        sigmas: list[float] = []
        for _, surface, p, exact, kmax, az, tilts, rng in scenes(NOISY_SCENES):
            half = half_length(kmax)
            curves = analytic.exact_curves(surface, p, az, tilts, half, POINTS)
            curves = [c.with_points(c.points + rng.normal(0.0, noise, c.points.shape)) for c in curves]
            est = estimate_curvature(curves, p)
            errors.setdefault("default", []).append(relative_error(est.k1, est.k2, exact, kmax))
            sigmas += [abs(est.k1 - exact.k1[0]) / est.k1_std, abs(est.k2 - exact.k2[0]) / est.k2_std]
            for name, (k1, k2) in alternatives(curves, p, half).items():
                errors.setdefault(name, []).append(relative_error(k1, k2, exact, kmax))
        runs[noise] = ({k: np.array(v) for k, v in errors.items()}, np.array(sigmas))
    return runs


def test_the_default_is_at_least_as_accurate_as_each_alternative(noisy_runs):
    # The issue's test. Measured (100 scenes, median / p90 of the relative error):
    # 0.01 mm: default 8.9e-3 / 2.5e-2; per-curve auto 1.9e-2 / 3.7e-2; degree 2 whole
    #   2.6e-2 / 5.7e-2, half 3.0e-2 / 6.0e-2; degree 4 whole 2.0e-2 / 4.5e-2, half 0.11 / 0.24;
    #   jets 2.4e-2 / 5.4e-2 (degree 2), 1.5e-2 / 3.0e-2 (degree 4).
    # 0.02 mm: default 1.9e-2 / 5.4e-2; per-curve auto 3.2e-2 / 6.1e-2; degree 2 whole
    #   3.0e-2 / 6.1e-2, half 5.8e-2 / 0.12; degree 4 whole 3.6e-2 / 8.6e-2, half 0.23 / 0.48;
    #   jets 2.5e-2 / 5.7e-2 (degree 2), 2.8e-2 / 6.2e-2 (degree 4).
    # The closest margin is the 0.02 mm p90 against the degree-2 jet (7 %).
    for noise, (errors, _) in noisy_runs.items():
        default = errors["default"]
        ours = np.median(default), np.percentile(default, 90)
        for name, err in errors.items():
            theirs = np.median(err), np.percentile(err, 90)
            assert ours[0] <= theirs[0] and ours[1] <= theirs[1], (
                f"noise {noise} mm, {len(default)} scenes: the default's median / p90 relative error "
                f"{ours[0]:.3g} / {ours[1]:.3g} against {name}'s {theirs[0]:.3g} / {theirs[1]:.3g}")


def test_reported_errors_cover_the_actual_errors(noisy_runs):
    # Measured over both noise levels (200 scenes, 400 principal curvatures): 96.2 % within
    # 2 reported standard errors, the largest 3.7 of them (a quartic graph, degree 2 chosen);
    # before the unresolved bias was counted (UNRESOLVED_BIAS), 94.8 % and 4.7 (an ellipsoid).
    sigmas = np.concatenate([s for _, s in noisy_runs.values()])
    within = float(np.mean(sigmas <= 2.0))
    assert within >= 0.85, f"only {within:.1%} of {len(sigmas)} errors within 2 reported standard errors"
    assert sigmas.max() < 5.0, f"an error of {sigmas.max():.2f} reported standard errors"


def test_a_bias_its_pilot_does_not_resolve_stays_within_five_reported_errors():
    # bench_default's analytic scene 39 (seed 2026) at 41 points and 0.02 mm, noised as the
    # benchmark does: a quartic graph whose degree-2 fit over all points is biased by 5.5e-3
    # 1/mm in k2, 1.9 times the noise (2.9e-3) of its degree-4 pilot's prediction, which came
    # out -1.6e-5. Its k2 error of 5.3e-3 was 6.3 times the k2_std reported (8.4e-4, the
    # fit's own noise); with the bias counted at least UNRESOLVED_BIAS of that prediction's
    # noise (k2_std 1.4e-3) it is 3.7 times. The estimate itself is the same.
    from toolkit.joint import joint_fit

    _, surface, p, exact, kmax, az, tilts, _ = list(scenes(40, seed=2026))[39]
    rng = np.random.default_rng([2026, 39, POINTS, 200])
    curves = [c.with_points(c.points + rng.normal(0.0, 0.02, c.points.shape))
              for c in analytic.exact_curves(surface, p, az, tilts, half_length(kmax), POINTS)]
    fit = joint_fit(curves, p)
    assert (fit.degree, fit.n_used) == (2, 3 * POINTS)  # the case: degree 2 over all points
    assert fit.k2 - exact.k2[0] == pytest.approx(5.29e-3, rel=1e-2)
    sigmas = abs(fit.k1 - exact.k1[0]) / fit.k1_std, abs(fit.k2 - exact.k2[0]) / fit.k2_std
    assert max(sigmas) < 5.0, f"errors of {sigmas[0]:.2f} and {sigmas[1]:.2f} reported standard errors"


@pytest.mark.parametrize("points, worst_allowed, p90_allowed", [(11, 1e-4, 1e-6), (41, 2e-7, 2e-8), (101, 2e-8, 2e-9)])
def test_exact_data_stay_exact(points, worst_allowed, p90_allowed):
    # 12 scenes, 3 of each family (ellipsoids, tori outer and inner, quartic graphs), random
    # poses. Measured relative errors: 11 points max 1.4e-5, p90 4.2e-7 (degree 8 over all
    # points, its bias extrapolated: degree 6 left a p90 of 3e-5); 41 points max 5.2e-8, p90
    # 5.2e-9; 101 points max 4.1e-9, p90 4.1e-10. (Before the noise was bounded by the windows'
    # fits, the local fits' truncation, taken for noise, kept the fits from their small
    # windows: 41 points max 4.6e-7, p90 4.0e-7; 101 points max 4.8e-9, p90 4.2e-9.) The
    # issue's target: a p90 of at most 1e-5.
    errors = []
    for family, surface, p, exact, kmax, az, tilts, _ in scenes(12, seed=3):
        curves = analytic.exact_curves(surface, p, az, tilts, half_length(kmax), points)
        est = estimate_curvature(curves, p)
        errors.append((relative_error(est.k1, est.k2, exact, kmax), family))
    p90 = float(np.percentile([e for e, _ in errors], 90))
    assert p90 <= p90_allowed, f"{points} points: 90th percentile relative error {p90:.3g}"
    worst = max(errors)
    assert worst[0] <= worst_allowed, f"{points} points: relative error {worst[0]:.3g} on a {worst[1]}"


def _spied_exact_torus(monkeypatch, *names: str, points: int = POINTS) -> dict[str, list[tuple]]:
    """The arguments of every call of the joint fit's functions ``names`` while it estimates
    an outer torus from exact curves of ``points`` points (each function still runs)."""
    calls: dict[str, list[tuple]] = {name: [] for name in names}
    for name in names:
        real = getattr(joint, name)
        monkeypatch.setattr(joint, name, lambda *args, real=real, seen=calls[name]: seen.append(args) or real(*args))
    _, surface, p, _, kmax, az, tilts, _ = list(scenes(4, seed=3))[1]
    estimate_curvature(analytic.exact_curves(surface, p, az, tilts, half_length(kmax), points), p)
    return calls


def test_a_window_fit_bounds_the_noise_only_below_a_plateau_share_of_the_local_fits(monkeypatch):
    # On exact data the local fits' residuals are their truncation: the windows' fits leave
    # far less, and that bounds the noise. A window that leaves a little less than the local
    # fits (what the least of several noisy estimates does) changes nothing.
    real = joint._noise
    lay, runs, local, resid, d, windowed = _spied_exact_torus(monkeypatch, "_noise")["_noise"][0]
    local_var = np.max(local, axis=1) ** 2
    window = windowed()
    assert window < 1e-4 * local_var.mean()
    # (abs=0: pytest.approx's default absolute tolerance, 1e-12, would pass any of these mm^2)
    taken = real(lay, runs, local, resid, d, lambda: window)[0]
    assert taken == pytest.approx(np.minimum(local_var, window).mean(), rel=1e-12, abs=0)
    for share, expected in ((0.3, local_var), (0.2, np.minimum(local_var, 0.2 * local_var.mean()))):
        noise = real(lay, runs, local, resid, d, lambda: share * local_var.mean())[0]
        assert noise == pytest.approx(expected.mean(), rel=1e-12, abs=0)


def test_the_windows_noise_bound_is_the_least_residual_per_degree_of_freedom_of_their_fits(monkeypatch):
    # _window_noise against its definition: per window (the rows nearest p), the least-squares
    # residual of the highest degree it determines with at most half its points as
    # parameters and WINDOW_NOISE_DOF degrees of freedom, per degree of freedom; the least.
    real_bound = joint._window_noise
    calls = _spied_exact_torus(monkeypatch, "_windows", "_window_noise")
    lay, factors, sizes, per_curve, top = calls["_window_noise"][0]
    design, target, order, _ = calls["_windows"][0]
    expected = []
    for size, counts in zip(sizes.tolist(), per_curve):
        fits = [d for d in range(2, top + 1) if lay.determines(d, np.array([size]), counts[None])[0]
                and 2 * lay.n_params(d) <= size and size - lay.n_params(d) >= joint.WINDOW_NOISE_DOF]
        if fits and size in factors:
            q, rows = lay.n_params(max(fits)), order[:size]
            _, rss, _, _ = np.linalg.lstsq(design[rows, :q], target[rows], rcond=None)
            expected.append(float(rss[0]) / (size - q))
    assert len(expected) >= 2
    assert real_bound(lay, factors, sizes, per_curve, top) == pytest.approx(min(expected), rel=1e-6, abs=0)
    assert real_bound(lay, {}, sizes, per_curve, top) == np.inf  # no window's factor: no bound


def test_rigid_motion_reversal_and_permutation_invariance():
    # 8 exact scenes (41 points). Measured: a rotation and a translation by 1e5 mm change
    # k1, k2 by 8.8e-11 relative at most; reversing every curve's points changes nothing
    # (0.0), permuting the curves 2.7e-15.
    for _, surface, p, exact, kmax, az, tilts, rng in scenes(8, seed=5):
        curves = analytic.exact_curves(surface, p, az, tilts, half_length(kmax), POINTS)
        base = estimate_curvature(curves, p)
        scale = max(abs(base.k1), abs(base.k2))

        def change(est):
            return max(abs(est.k1 - base.k1), abs(est.k2 - base.k2)) / scale

        rot, t = analytic.random_rotation(rng), 1e5 * analytic.unit(rng.normal(size=3))
        moved = [DataCurve(c.points @ rot.T + t, rot @ c.plane_normal, rot @ c.approach, c.name) for c in curves]
        est = estimate_curvature(moved, rot @ p + t)
        assert change(est) < 1e-6
        np.testing.assert_allclose(est.normal, rot @ base.normal, atol=1e-7)
        assert change(estimate_curvature([c.with_points(c.points[::-1]) for c in curves], p)) <= 1e-9
        assert change(estimate_curvature([curves[2], curves[0], curves[1]], p)) <= 1e-9


def _refusal(curves, p, estimator):
    with pytest.raises(DegenerateSampling) as err:
        estimate_curvature(curves, p, estimator=estimator)
    return str(err.value)


def test_degenerate_sampling_is_refused_as_by_the_per_curve_estimator():
    # two sampling planes with the same azimuth
    surface, p = analytic.Ellipsoid(30.0, 40.0, 50.0), np.array([0.0, 0.0, 50.0])
    curves = analytic.exact_curves(surface, p, (0.0, 60.0, 60.0), None, 8.0, 41)
    joint = _refusal(curves, p, "joint")
    assert joint == _refusal(curves, p, "per-curve")
    assert "curve 1 and curve 2 are only 0.00 deg apart" in joint and "rotate the sampling plane of curve 2" in joint
    # a plane tilted 80 deg, beyond the 75 deg limit
    sphere, p = analytic.Sphere(30.0), np.array([0.0, 0.0, 30.0])
    curves = analytic.exact_curves(sphere, p, (0, 60, 120), (0, 0, 80), 0.5, 41)
    joint = _refusal(curves, p, "joint")
    assert joint == _refusal(curves, p, "per-curve")
    assert joint.startswith("curve 2: its sampling plane is 80.0 deg from the normal plane")
    assert "tilt that plane towards the surface normal" in joint


@pytest.mark.parametrize("options, message", [
    ({"estimator": "bogus"}, r"estimator must be one of 'joint', 'per-curve', got 'bogus'"),
    ({"method": "thesis"}, r"method='thesis' is a step of the per-curve estimator; pass estimator='per-curve'"),
    ({"degree": 9}, r"degree must be an integer between 2 and 8, got 9"),
    ({"half_window": 0.1}, r"half_window 0.1 mm leaves a curve fewer than 5 points about the reference point"),
    ({"half_window": -1.0}, r"half_window must be positive, got -1"),
])
def test_bad_input_names_the_problem(options, message):
    sphere, p = analytic.Sphere(30.0), np.array([0.0, 0.0, 30.0])
    curves = analytic.exact_curves(sphere, p, (0, 60, 120), None, 8.0, 41)
    with pytest.raises(ValueError, match=message):
        estimate_curvature(curves, p, **options)


# the scene tests' built-in ellipsoid scene, with the thesis's three-curve form
SCENE = BASE.format(path="builtin:ellipsoid", units='"mm"', point="[5.0, 3.0, 30.0]") + '[estimate]\nmethod = "thesis"\n'


def test_a_scene_with_a_per_curve_method_needs_the_per_curve_estimator(tmp_path):
    refused = tmp_path / "thesis.toml"
    refused.write_text(SCENE, encoding="utf-8")
    with pytest.raises(SceneError, match=r"estimate\.method = 'thesis'.*estimate\.estimator = \"per-curve\""):
        parse_scene(refused)
    accepted = tmp_path / "per_curve.toml"
    accepted.write_text(SCENE + 'estimator = "per-curve"\n', encoding="utf-8")
    scene = parse_scene(accepted)
    assert (scene["estimate"]["method"], scene["estimate"]["estimator"]) == ("thesis", "per-curve")


def _straying(curves, half, rng, which=None):
    """The contacts of curves ``which`` (all if None) pushed off their planes by
    ``0.02 half t^2`` (``t`` from -1 to 1 along each curve) plus 0.002 mm normal noise: a
    probe that strays smoothly."""
    out = []
    for i, c in enumerate(curves):
        if which is None or i in which:
            t = np.linspace(-1.0, 1.0, len(c.points))
            off = 0.02 * half * t**2 + rng.normal(0.0, 0.002, len(t))
            c = c.with_points(c.points + off[:, None] * c.plane_normal)
        out.append(c)
    return out


def _round_off_spread(curves, p, repeats=3, **options):
    """The estimate, and how far ``(k1, k2)`` move when every coordinate changes by a few
    ulps (relative 4e-16, seeded): round-off's effect on it, 1/mm."""
    est = estimate_curvature(curves, p, **options)
    rng = np.random.default_rng(1)
    spread = 0.0
    for _ in range(repeats):
        again = estimate_curvature([c.with_points(c.points * (1.0 + 4e-16 * rng.standard_normal(c.points.shape)))
                                    for c in curves], p, **options)
        spread = max(spread, abs(again.k1 - est.k1), abs(again.k2 - est.k2))
    return est, spread


def test_a_forced_window_takes_no_fit_its_points_do_not_determine():
    # The check's scene (bench_default's analytic scene 16, an ellipsoid, 21-point curves),
    # its three curves straying: a t^(m-1) D column beside each t^m, degree 8 has 42
    # parameters. Over all 63 points that fit is determined; refined on a forced window's 34
    # points it was not, and round-off chose its curvatures: (0.19, -0.83) 1/mm, reported
    # std 6e-5, on an ellipsoid of (-0.0065, -0.032), moving by 0.25-0.76 1/mm under ulps.
    _, surface, p, exact, kmax, az, tilts, _ = list(scenes(17, seed=2026))[16]
    half = half_length(kmax)
    curves = _straying(analytic.exact_curves(surface, p, az, tilts, half, 21), half, np.random.default_rng(40))
    est, spread = _round_off_spread(curves, p, half_window=0.6 * half)
    fit = est.joint
    assert 6 + 6 * (fit.degree - 2) + 2 <= fit.n_used  # determined, with the windows' two points to spare
    assert spread <= 1e-9 * kmax  # round-off moves it by round-off (it was 0.76 / 0.032 = 24 kmax)
    # The contacts are off the surface (their sideways shift is up to 0.2 mm, and the surface
    # curves across the plane): 4 % off the ellipsoid's curvatures is the data's, not the fit's.
    assert relative_error(est.k1, est.k2, exact, kmax) < 0.1


def test_a_straying_curve_needs_points_for_its_terms_across_its_line():
    # One straying curve of 21 (bench_default's analytic scene 4, an ellipsoid): its own
    # columns at degree 8 are t^3..t^8 and t^2 D..t^7 D, 12 of them, and a forced window
    # leaves it 11 points. Counted as a plain curve's d + 1 + 2 = 11, degree 8 was taken and
    # round-off chose its curvatures: 6e4 times the largest off at a reported std of 1e-5.
    _, surface, p, exact, kmax, az, tilts, _ = list(scenes(5, seed=2026))[4]
    half = half_length(kmax)
    curves = _straying(analytic.exact_curves(surface, p, az, tilts, half, 21), half, np.random.default_rng(4), [0])
    est, spread = _round_off_spread(curves, p, half_window=0.6 * half)
    assert est.joint.degree < 8
    assert spread <= 1e-9 * kmax  # it was 6e2 kmax
    assert relative_error(est.k1, est.k2, exact, kmax) < 0.1  # its contacts are off the surface: 2 %
    # forced to degree 8 on 13-point curves, the straying one's 12 columns and 2 to spare
    # are more than its points: refused, saying why
    curves = _straying(analytic.exact_curves(surface, p, az, tilts, half, 13), half, np.random.default_rng(4), [0])
    with pytest.raises(ValueError, match=r"degree 8: the curves' 39 points \(fewest 13 on one curve\) determine at "
                                         r"most degree 7 \(1 curve strays from its plane and needs 14 points at "
                                         r"degree 8, for the terms across its line too\)"):
        estimate_curvature(curves, p, degree=8)


def test_the_model_change_of_straying_curves_joins_every_reported_error():
    # _with_model_change: the fit's values kept, each reported error the root sum of squares
    # of its own and the change from the plain fit (the normal's by its angle, down to 1e-9 rad).
    # The fit's own k errors are set to the changes' order (an exact fit's, about 1e-10 1/mm,
    # would leave each sum equal to the change alone): 3-4-5 and 7-24-25 triangles.
    from dataclasses import replace

    from toolkit.geometry import rotation_about
    from toolkit.joint import _with_model_change, joint_fit

    _, surface, p, exact, kmax, az, tilts, _ = list(scenes(1, seed=2026))[0]
    fit = joint_fit(analytic.exact_curves(surface, p, az, tilts, half_length(kmax), 41), p)
    fit = replace(fit, k1_std=4e-4, k2_std=3e-4, diff_std=2.4e-3)
    axis = np.cross(fit.normal, [1.0, 0.0, 0.0])
    for angle in (1e-9, 0.01):
        plain = replace(fit, k1=fit.k1 + 3e-4, k2=fit.k2 - 4e-4,
                        normal=rotation_about(axis / np.linalg.norm(axis), angle) @ fit.normal)
        out = _with_model_change(fit, plain)
        assert (out.k1, out.k2, out.degree) == (fit.k1, fit.k2, fit.degree) and out.normal is fit.normal
        assert out.k1_std == pytest.approx(5e-4, rel=1e-9, abs=0)
        assert out.k2_std == pytest.approx(5e-4, rel=1e-9, abs=0)
        assert out.diff_std == pytest.approx(2.5e-3, rel=1e-9, abs=0)
        assert out.normal_std == pytest.approx(np.hypot(fit.normal_std, angle), rel=1e-6, abs=0)


def _central(f, b, steps):
    """Central differences ``(m, p)`` of ``f`` ``(p,) -> (m,)`` at ``b``, step ``steps[i]`` in
    ``b[i]`` (zero: that column left 0)."""
    cols = []
    for i, h in enumerate(steps):
        up, down = b.copy(), b.copy()
        up[i] += h
        down[i] -= h
        cols.append((f(up) - f(down)) / (2 * h) if h else np.zeros_like(f(b)))
    return np.array(cols).T


def _principal_jacobian(b, rho):
    """``d (k1, k2) / d b`` ``(2, p)`` by central differences of the closed form
    (:func:`toolkit.joint._principal`), independent of :func:`toolkit.joint._principal_gradient`."""
    steps = [1e-6 * max(abs(x), 1e-3) if 1 <= i < 6 else 0.0 for i, x in enumerate(b)]  # k depends on b[1:6] only
    return _central(lambda c: joint._principal(c, rho), b, steps)


def _window_fit(design, target, rows, q, var_scale, rho):
    """The least-squares fit of the first ``q`` columns on ``rows`` by ``np.linalg.lstsq``, and
    the variances of its ``(k1, k2)``: ``var_scale g (A^T A)^-1 g^T`` with ``g`` by central
    differences."""
    a = design[rows, :q]
    coef = np.linalg.lstsq(a, target[rows], rcond=None)[0]
    g = _principal_jacobian(coef, rho)
    cov = np.linalg.inv(a.T @ a)
    return coef, var_scale * np.einsum("ip,pq,iq->i", g, cov, g)


def test_the_extrapolated_candidate_is_the_highest_pilot_with_its_bias_extrapolated(monkeypatch):
    # _extrapolated against its definition on the exact torus (41-point curves: the highest
    # pilot is degree 8, the candidates 2, 4 and 6 over all 123 points): degree 8 over all
    # points, window 0, its variance that of the least-squares fit, its squared bias
    # b_6^4 / b_4^2 per curvature (b_6^2 where b_4^2 is 0), no standard error of the risk.
    real = joint._extrapolated
    calls = _spied_exact_torus(monkeypatch, "_windows", "_extrapolated")
    args = calls["_extrapolated"][0]
    lay, factors, size, per_curve, fits, ks, grads, first_bias, var_scale, top = args
    design, target, order, _ = calls["_windows"][0]
    n, q = len(lay.z), lay.n_params(8)
    assert (size, max(fits), top, sorted(first_bias)) == (n, 8, 8, [2, 4, 6])
    cand = real(*args)
    assert (cand.degree, cand.window, cand.risk_se) == (8, 0, 0.0)
    coef, var = _window_fit(design, target, np.arange(n), q, var_scale, lay.rho)
    squared_bias = first_bias[6] ** 2 / first_bias[4]
    assert cand.variance == pytest.approx(var.sum(), rel=1e-5, abs=0)
    assert cand.risk == pytest.approx((squared_bias + var).sum(), rel=1e-5, abs=0)
    b, v, bias, bias_var, inverse = cand.details()
    np.testing.assert_array_equal(b, fits[8])  # the fit over all points, as made for the candidates
    np.testing.assert_allclose(joint._principal(b, lay.rho), joint._principal(coef, lay.rho), rtol=1e-9)
    np.testing.assert_allclose(v, var, rtol=1e-5, atol=0)
    np.testing.assert_allclose(bias, np.sqrt(squared_bias), rtol=1e-12, atol=0)
    assert bias_var.tolist() == [0.0, 0.0]
    np.testing.assert_allclose(inverse @ factors[n][:q, :q], np.eye(q), rtol=0, atol=1e-9)
    # a squared bias of 0 two degrees below: the one below is taken as it is, per curvature,
    # without a division by zero (numpy's floating-point errors raised)
    zero = {**first_bias, 4: np.array([0.0, first_bias[4][1]])}
    expected = np.array([first_bias[6][0], first_bias[6][1] ** 2 / first_bias[4][1]])
    with np.errstate(all="raise"):
        cand = real(lay, factors, size, per_curve, fits, ks, grads, zero, var_scale, top)
    np.testing.assert_allclose(cand.details()[2], np.sqrt(expected), rtol=1e-12, atol=0)


def test_the_extrapolated_candidate_on_a_forced_window_is_the_fit_there(monkeypatch):
    # On a forced window (fewer points than all) the candidate is the degree-8 fit on the
    # window's rows (the points nearest p), with that fit's variance and factor.
    real = joint._extrapolated
    calls = _spied_exact_torus(monkeypatch, "_windows", "_extrapolated")
    lay, factors, _, _, fits, ks, grads, first_bias, var_scale, top = calls["_extrapolated"][0]
    design, target, order, _ = calls["_windows"][0]
    q = lay.n_params(8)
    for size in (87, 45):
        assert size in factors
        rows = order[:size]
        per_curve = np.bincount(lay.curve[rows], minlength=lay.n_curves)
        cand = real(lay, factors, size, per_curve, fits, ks, grads, first_bias, var_scale, top)
        coef, var = _window_fit(design, target, rows, q, var_scale, lay.rho)
        assert (cand.degree, cand.window, cand.risk_se) == (8, 0, 0.0)
        b, v, bias, _, inverse = cand.details()
        np.testing.assert_allclose(b, coef, rtol=1e-6, atol=1e-9 * np.abs(coef).max())
        np.testing.assert_allclose(v, var, rtol=1e-5, atol=0)
        assert cand.variance == pytest.approx(var.sum(), rel=1e-5, abs=0)
        assert cand.risk == pytest.approx((bias**2 + var).sum(), rel=1e-12, abs=0)
        np.testing.assert_allclose(inverse @ factors[size][:q, :q], np.eye(q), rtol=0, atol=1e-9)
    # a window of 21 points (7 of each curve) does not determine degree 8: no candidate
    rows = order[:21]
    assert real(lay, factors, 21, np.bincount(lay.curve[rows], minlength=3), fits, ks, grads, first_bias,
                var_scale, top) is None


def test_the_extrapolated_candidate_is_made_only_when_its_definition_allows(monkeypatch):
    # None unless the highest pilot's degree is within the degrees the points determine with
    # points to spare (top), is not a candidate itself, and both degrees below it are; and
    # None when its variance is not finite.
    real = joint._extrapolated
    args = _spied_exact_torus(monkeypatch, "_extrapolated")["_extrapolated"][0]
    lay, factors, size, per_curve, fits, ks, grads, first_bias, var_scale, top = args
    assert real(*args) is not None

    def made(first_bias=first_bias, var_scale=var_scale, top=top):
        return real(lay, factors, size, per_curve, fits, ks, grads, first_bias, var_scale, top) is not None

    assert not made(top=7)
    assert not made(first_bias={**first_bias, 8: first_bias[6]})
    assert not made(top=7, first_bias={**first_bias, 8: first_bias[6]})
    assert not made(first_bias={d: first_bias[d] for d in (2, 4)})
    assert not made(first_bias={d: first_bias[d] for d in (2, 6)})
    assert not made(first_bias={d: first_bias[d] for d in (2,)})
    assert not made(var_scale=np.inf)
    assert not made(var_scale=np.nan)


def _per_dof(lay, r, d):
    """A residual vector's sum of squares per degree of freedom of the degree-``d`` fit."""
    return float(r @ r) / (len(lay.z) - lay.n_params(d))


def test_the_noise_on_a_plateau_is_the_residual_per_degree_of_freedom_its_correlation_counted(monkeypatch):
    # _noise's plateau branch: degree d's residual per degree of freedom over all points is no
    # less than ROUGHNESS_PLATEAU^2 of degree d - 2's, so it is noise: its variance, and the
    # mean of the curves' correlation lengths (toolkit.curves.correlation_length of each
    # curve's residuals, its points consecutive); at least float64's resolution squared.
    from toolkit.curves import ROUGHNESS_PLATEAU, correlation_length

    real = joint._noise
    lay, runs, local, _, d, _ = _spied_exact_torus(monkeypatch, "_noise")["_noise"][0]
    assert (d, lay.counts.tolist()) == (8, [41, 41, 41])
    rng = np.random.default_rng(8)
    # the curves' residuals: independent, in pairs, in fours (distinct correlation lengths)
    segments = [rng.normal(0.0, 1e-3, 41), np.repeat(rng.normal(0.0, 2e-3, 21), 2)[:41],
                np.repeat(rng.normal(0.0, 3e-3, 11), 4)[:41]]
    r = np.concatenate(segments)
    taus = [correlation_length(x) for x in segments]
    assert len(set(taus)) == 3 and 1.0 < min(taus)
    floor = max(run.resolution for run in runs) ** 2

    def noise(resid, d=d):
        return real(lay, runs, local, resid, d, lambda: pytest.fail("no window bound on a plateau"))

    # a plateau at any ratio of degree d's to degree d - 2's above the threshold, just above it too
    for ratio in (1.0, 0.5, 1.001 * ROUGHNESS_PLATEAU**2):
        lower = r * np.sqrt(_per_dof(lay, r, 8) / (ratio * _per_dof(lay, r, 6)))
        assert _per_dof(lay, r, 8) == pytest.approx(ratio * _per_dof(lay, lower, 6), rel=1e-12, abs=0)
        var, tau = noise({8: r, 6: lower})
        assert var == pytest.approx(float(r @ r) / (123 - 24), rel=1e-12, abs=0)
        assert tau == pytest.approx(np.mean(taus), rel=1e-12, abs=0)
    # just below the threshold it is shape: the local fits' noise (the first curve's the
    # largest), the correlation length 1
    lower = r * np.sqrt(_per_dof(lay, r, 8) / (0.999 * ROUGHNESS_PLATEAU**2 * _per_dof(lay, r, 6)))
    below = real(lay, runs, local, {8: r, 6: lower}, d, lambda: np.inf)
    assert below == (pytest.approx(np.mean(np.max(local, axis=1) ** 2), rel=1e-12, abs=0), 1.0)
    # the first curve's residuals alone: its correlation length (the others' zero: 1 each)
    alone = np.concatenate([segments[0], np.zeros(82)])
    var, tau = noise({8: alone, 6: alone})
    assert (var, tau) == (pytest.approx(float(alone @ alone) / 99, rel=1e-12, abs=0),
                          pytest.approx((taus[0] + 2.0) / 3, rel=1e-12, abs=0))
    # independent residuals whose correlation lengths are all 1: 1, not less
    ones = np.zeros(123)
    ones[[0, 41, 82]] = 1e-3
    assert noise({8: ones, 6: ones})[1] == 1.0
    # residuals below float64's resolution at the coordinates: that resolution (the largest
    # curve's) squared
    tiny = 1e-16 * r
    assert noise({8: tiny, 6: tiny}) == (floor, pytest.approx(np.mean(taus), rel=1e-12, abs=0))
    assert floor > min(run.resolution for run in runs) ** 2
    # residuals of exactly zero (a surface the degrees fit exactly): two degrees fewer leave
    # no more than a plateau's share, so a plateau too: the resolution, correlation length 1
    assert noise({8: np.zeros(123), 6: np.zeros(123)}) == (floor, 1.0)
    # degree 2 has no lower degree to compare: always a plateau
    var, tau = noise({2: r}, d=2)
    assert var == pytest.approx(float(r @ r) / (123 - 6), rel=1e-12, abs=0)


def test_the_noise_below_a_plateau_is_the_local_fits_at_least_the_roughness(monkeypatch):
    # _noise's other branch (degree d's residual below ROUGHNESS_PLATEAU^2 of degree d - 2's:
    # shape, not noise), on curves long enough for the local fits: each curve's larger local
    # noise squared, at least its roughness (rms^2 tau, toolkit.curves.roughness), averaged
    # over the curves; correlation length 1 (the variance carries it).
    from toolkit.curves import ROUGHNESS_PLATEAU, roughness

    real = joint._noise
    lay, runs, _, resid, d, _ = _spied_exact_torus(monkeypatch, "_noise")["_noise"][0]
    assert _per_dof(lay, resid[8], 8) < ROUGHNESS_PLATEAU**2 * _per_dof(lay, resid[6], 6)
    # the curves as facets: a triangle wave of 5e-3 mm peak to peak, 8 samples a period, on
    # the second and (twice it) the third, whose deviations err alike over about two samples
    # (tau 1.96: the roughness counts it), the first smooth (roughness 0)
    facets = 2.5e-3 * (np.abs(np.arange(41) % 8 - 4) - 2)
    faceted = [runs[0], replace(runs[1], w=runs[1].w + facets), replace(runs[2], w=runs[2].w + 2 * facets)]
    rms_tau = [roughness(run.s, run.w) for run in faceted]
    assert rms_tau[0] == (0.0, 1.0) and min(rms_tau[1][1], rms_tau[2][1]) > 1.9
    rough = np.array([rms**2 * tau for rms, tau in rms_tau])
    assert 0.0 < rough[1] < rough[2]
    # local noise (in the plane, across it): the in-plane one above the roughness on the first
    # two curves, the one across it the larger on the second, below the roughness on the third
    local = np.array([[2e-3, 1e-3], [1e-3, 1.2 * np.sqrt(rough[1])], [0.5 * np.sqrt(rough[2]), 1e-4]])
    expected = np.mean([4e-6, 1.44 * rough[1], rough[2]])
    var, tau = real(lay, faceted, local, resid, d, lambda: np.inf)
    assert (var, tau) == (pytest.approx(expected, rel=1e-12, abs=0), 1.0)
    # with the window's bound under a plateau's share of the local fits' (the first test)
    # it bounds each curve's local variance, not its roughness
    window = 1e-7
    var, tau = real(lay, faceted, local, resid, d, lambda: window)
    assert var == pytest.approx(np.mean([window, max(window, rough[1]), rough[2]]), rel=1e-12, abs=0)
    # a window's bound of exactly a plateau's share of the local fits' mean is not under it
    share = ROUGHNESS_PLATEAU**2 * float(np.mean(np.max(local, axis=1) ** 2))
    var, tau = real(lay, faceted, local, resid, d, lambda: share)
    assert (var, tau) == (pytest.approx(expected, rel=1e-12, abs=0), 1.0)
    # all of it below float64's resolution at the coordinates: that resolution squared
    floor = max(run.resolution for run in runs) ** 2
    assert real(lay, runs, np.zeros((3, 2)), resid, d, lambda: np.inf) == (floor, 1.0)


def test_the_noise_of_curves_too_short_for_the_local_fits_is_at_most_the_residuals(monkeypatch):
    # Curves of fewer than NOISE_WINDOW + NOISE_MIN_WINDOWS - 1 points (17): the local fits
    # see the curves' shape too, so each curve's local variance is at most the least of the
    # residual per degree of freedom of degree d and of the highest degree fitted.
    from toolkit.curves import NOISE_MIN_WINDOWS, NOISE_WINDOW

    real = joint._noise
    lay, runs, _, resid, d, _ = _spied_exact_torus(monkeypatch, "_noise", points=17)["_noise"][0]
    assert NOISE_WINDOW + NOISE_MIN_WINDOWS - 1 == 18 and lay.counts.tolist() == [17, 17, 17]
    assert (d, sorted(resid)) == (8, [6, 8])  # the highest degree fitted is d itself here
    smooth = [replace(run, w=np.zeros(17)) for run in runs]  # roughness 0
    rng = np.random.default_rng(17)
    r6 = rng.normal(0.0, 1e-2, 51)
    r8 = 1e-2 * r6  # falling fast: the local fits' branch
    # (d, resid): the highest degree above d (a pilot's residuals), then at d itself
    top = rng.normal(0.0, 1e-5, 51)
    for resid, least in (({6: r6, 8: r8}, _per_dof(lay, r8, 8)),
                         ({4: r6, 6: r8, 8: top}, min(_per_dof(lay, r8, 6), _per_dof(lay, top, 8))),
                         ({4: r6, 6: 1e-3 * r8, 8: top}, min(_per_dof(lay, 1e-3 * r8, 6), _per_dof(lay, top, 8)))):
        local = np.sqrt(least) * np.array([[0.5, 0.1], [0.1, 2.0], [3.0, 4.0]])
        var, tau = real(lay, smooth, local, resid, max(resid) if len(resid) == 2 else 6, lambda: np.inf)
        assert (var, tau) == (pytest.approx(np.mean([0.25 * least, least, least]), rel=1e-12, abs=0), 1.0)


def test_curves_of_eighteen_points_are_long_enough_for_the_local_fits(monkeypatch):
    # the boundary of the short curves' rule: 18 points take the local fits' variance as it is
    real = joint._noise
    lay, runs, _, _, _, _ = _spied_exact_torus(monkeypatch, "_noise", points=18)["_noise"][0]
    assert lay.counts.tolist() == [18, 18, 18]
    smooth = [replace(run, w=np.zeros(18)) for run in runs]
    rng = np.random.default_rng(18)
    r6 = rng.normal(0.0, 1e-2, 54)
    local = np.array([[1e-3, 0.0], [2e-3, 0.0], [3e-3, 0.0]])
    var, tau = real(lay, smooth, local, {6: r6, 8: 1e-2 * r6}, 8, lambda: np.inf)
    assert (var, tau) == (pytest.approx(14e-6 / 3, rel=1e-12, abs=0), 1.0)


def test_curves_stray_when_their_contacts_rms_across_the_plane_is_over_three_times_its_noise(monkeypatch):
    # _straying: a curve strays when the root mean square of its contacts' distances across
    # its plane is more than STRAY_RATIO (3) times the noise its local fits show across it, or
    # than 3 times float64's resolution at its coordinates where that is larger.
    lay, runs, _, _, _, _ = _spied_exact_torus(monkeypatch, "_noise")["_noise"][0]
    assert joint.STRAY_RATIO == 3.0
    sign = (-1.0) ** np.arange(41)  # alternating: the root mean square is the amplitude

    def strays(amplitudes, across, resolutions=(1e-12, 1e-12, 1e-12)):
        moved = [replace(run, d=a * sign, resolution=res)
                 for run, a, res in zip(runs, amplitudes, resolutions)]
        return joint._straying(moved, np.array(across)).tolist()

    assert strays([3.01e-3, 2.99e-3, 0.0], [1e-3, 1e-3, 1e-3]) == [0]
    assert strays([2.99e-3, 3.01e-3, 9.1e-3], [1e-3, 1e-3, 3e-3]) == [1, 2]
    assert strays([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]) == []
    # exactly 3 times (a root mean square of exactly 3.0 mm, the noise 1.0 mm) is not more
    assert strays([3.0, 3.0, 3.0], [1.0, 1.0, 0.99]) == [2]
    # the resolution as the floor of the noise: 3.01 times it strays, 2.99 times not
    assert strays([3.01e-9, 2.99e-9, 3.01e-9], [0.0, 0.0, 1e-8], (1e-9, 1e-9, 1e-9)) == [0]
    # one contact off the plane among 41: its distance / sqrt(41) is the root mean square
    one = [replace(run, d=np.where(np.arange(41) == 20, 3.01e-3 * np.sqrt(41), 0.0)) for run in runs]
    assert joint._straying(one, np.array([1e-3, 1.1e-3, 0.9e-3])).tolist() == [0, 2]


def test_a_straying_curve_needs_a_plain_curves_points_and_at_least_its_own_columns(monkeypatch):
    # _straying_points: max(d + 1, the straying curve's own columns), those counted in the
    # layout's design: the columns nonzero on its rows and zero on every other curve's
    lay = _spied_exact_torus(monkeypatch, "_noise")["_noise"][0][0]
    stray = lay.reframed(lay.normal, np.array([0]))
    rows = stray.curve == 0
    for d in range(2, 9):
        cols = stray.columns(d)[:, 6:]
        own = int(np.sum((np.abs(cols[rows]) > 0).any(axis=0) & (cols[~rows] == 0).all(axis=0)))
        assert own == 2 * (d - 2)
        assert joint._straying_points(d) == max(d + 1, own)
    assert [joint._straying_points(d) for d in range(2, 9)] == [3, 4, 5, 6, 8, 10, 12]


def test_short_straying_curves_bound_the_noise_by_a_pilot_with_one_degree_of_freedom(monkeypatch):
    # Three straying curves of 14, 14 and 15 points: degree 8 has 6 + 6 x 6 = 42 parameters,
    # one fewer than the 43 points, so the highest pilot leaves one degree of freedom, and
    # its residual's square is the per-degree-of-freedom variance that bounds the local fits'.
    from types import SimpleNamespace

    real = joint._noise
    lay, runs, _, _, _, _ = _spied_exact_torus(monkeypatch, "_noise", points=17)["_noise"][0]
    points = [lay.points[a:b][:k] for a, b, k in zip([0, *lay.ends[:-1]], lay.ends, (14, 14, 15))]
    short = joint._Layout(points, [SimpleNamespace(plane_normal=n) for n in lay.plane_normals], lay.normal,
                          np.arange(3))
    assert (len(short.z), short.n_params(8), short.max_degree(spare=0)) == (43, 42, 8)
    smooth = [replace(run, s=run.s[:k], w=np.zeros(k)) for run, k in zip(runs, (14, 14, 15))]
    rng = np.random.default_rng(43)
    r4, r6, r8 = rng.normal(0.0, 1e-2, 43), rng.normal(0.0, 1e-4, 43), rng.normal(0.0, 1e-6, 43)
    least = float(r8 @ r8)  # over one degree of freedom
    assert least < float(r6 @ r6) / (43 - short.n_params(6))
    local = np.sqrt(least) * np.array([[0.5, 0.0], [2.0, 0.0], [3.0, 0.0]])
    var, tau = real(short, smooth, local, {4: r4, 6: r6, 8: r8}, 6, lambda: np.inf)
    assert (var, tau) == (pytest.approx(np.mean([0.25 * least, least, least]), rel=1e-12, abs=0), 1.0)


def test_the_result_reads_the_chosen_fit_by_the_surface_geometry_and_the_stds_definitions(monkeypatch):
    # _result against its definitions, on the arguments spied from the exact torus's estimate
    # with the chosen fit's slopes at p set to (0.2, -0.15) and the normal's fit (``tilt``)
    # given slopes of its own, (0.05, 0.1): the graph z = f(x, y) in the frame (e1, e2, nz),
    # f_x, f_y = b1 / rho, b2 / rho, f_xx, f_xy, f_yy = (2 b3, b4, 2 b5) / rho^2. Its
    # principal curvatures and directions from the fundamental forms of the surface's tangents
    # r_x = e1 + f_x nz, r_y = e2 + f_y nz and its normal r_x x r_y (np.linalg.eig); the normal
    # that of the tilt's slopes; d1 and the tangents in that normal's tangent plane; each
    # curve's normal curvature by Euler's formula; the stds as documented.
    real = joint._result
    args = _spied_exact_torus(monkeypatch, "_result")["_result"][0]
    lay, runs, d, _, _, b0, _, _, _, _, inverse, _, _, _, _ = args
    rho, (e1, e2, nz) = lay.rho, lay.axes.T
    assert (d, len(b0), inverse.shape) == (6, 18, (18, 18))
    # (var, bias, bias_var) of (k1, k2): each std 5e-4, by its squared bias on one, by
    # UNRESOLVED_BIAS^2 of its bias's variance on the other (3-4-5: 9e-8 + 1.6e-7 and
    # 1.6e-7 + 0.16 x 5.625e-7), then the other way round
    errors = [(np.array([9e-8, 1.6e-7]), np.array([4e-4, 1e-5]), np.array([1e-7, 5.625e-7]))]
    errors.append(tuple(x[::-1] for x in errors[0]))
    slope_var, slope_bias = np.array([1e-8, 2e-8]), np.array([3e-4, 4e-4])
    tilt = (np.array([0.05, 0.1]), slope_var, slope_bias)
    normal = np.cross(e1 + 0.05 * nz, e2 + 0.1 * nz)
    normal /= np.linalg.norm(normal)
    var_scale = 2.5e-7
    orders = set()
    # the torus's quadratic part, and the same with b3 and b5 swapped (the larger curvature
    # along the other axis: LAPACK's eigenvalues in the other order)
    for quad, (var, bias, bias_var) in zip((b0[3:6], b0[5:2:-1]), errors):
        b = b0.copy()
        b[0], b[1:3], b[3:6] = 3e-3, rho * np.array([0.2, -0.15]), quad
        fx, fy = b[1] / rho, b[2] / rho
        hess = np.array([[2 * b[3], b[4]], [b[4], 2 * b[5]]]) / rho**2
        rx, ry = e1 + fx * nz, e2 + fy * nz
        n_fit = np.cross(rx, ry) / np.linalg.norm(np.cross(rx, ry))
        first = np.array([[rx @ rx, rx @ ry], [ry @ rx, ry @ ry]])
        second = hess * (nz @ n_fit)  # r_xx . n: r_xx = f_xx nz
        vals, vecs = np.linalg.eig(np.linalg.solve(first, second))
        orders.add(int(np.argmax(vals)))
        k1, k2 = vals.max(), vals.min()
        along = vecs[0, np.argmax(vals)] * rx + vecs[1, np.argmax(vals)] * ry  # d1 on the surface
        along /= np.linalg.norm(along)
        fit = real(lay, runs, 6, 1.25, 33, b, var, bias, bias_var, tilt, inverse, var_scale, 4e-6, 2.5, 17)
        assert (fit.k1, fit.k2) == (pytest.approx(k1, rel=1e-12, abs=0), pytest.approx(k2, rel=1e-12, abs=0))
        np.testing.assert_allclose(fit.normal, normal, rtol=0, atol=1e-15)
        d1 = along - (along @ normal) * normal
        d1 /= np.linalg.norm(d1)
        np.testing.assert_allclose(fit.d1 * np.sign(fit.d1 @ d1), d1, rtol=0, atol=1e-12)
        assert abs(along @ normal) > 1e-2  # (the projection moves it)
        # each curve's tangent: its direction u_i in the frame's plane carried onto the surface,
        # then into the normal's tangent plane; its normal curvature by Euler's formula
        on_surface = lay.u[:, :1] * rx + lay.u[:, 1:] * ry
        on_surface /= np.linalg.norm(on_surface, axis=1, keepdims=True)
        tangents = on_surface - (on_surface @ normal)[:, None] * normal
        tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
        np.testing.assert_allclose(fit.tangents, tangents, rtol=0, atol=1e-12)
        assert np.abs(on_surface @ normal).min() > 1e-2
        cos2 = (on_surface @ along) ** 2
        np.testing.assert_allclose(fit.normal_curvatures, k1 * cos2 + k2 * (1 - cos2), rtol=1e-10, atol=0)
        # the stds: each k's variance plus its squared predicted bias, or UNRESOLVED_BIAS^2 of
        # that prediction's variance where more
        assert joint.UNRESOLVED_BIAS == 0.4
        assert (fit.k1_std, fit.k2_std) == (pytest.approx(5e-4, rel=1e-12, abs=0),
                                            pytest.approx(5e-4, rel=1e-12, abs=0))
        # the difference's: the gradient of k1 - k2 (central differences) through the
        # coefficients' covariance var_scale R^-1 R^-T
        jac = _principal_jacobian(b, rho)
        spread = (jac[0] - jac[1]) @ inverse
        assert fit.diff_std == pytest.approx(np.sqrt(var_scale * spread @ spread), rel=1e-7, abs=0)
        assert fit.normal_std == pytest.approx(np.sqrt(3e-8 + 25e-8), rel=1e-12, abs=0)
        assert fit.height == 3e-3
        assert fit.height_std == pytest.approx(np.sqrt(var_scale * inverse[0] @ inverse[0]), rel=1e-12, abs=0)
        assert fit.noise_std == pytest.approx(2e-3, rel=1e-15, abs=0)
        assert (fit.degree, fit.half_window, fit.n_used, fit.noise_correlation, fit.candidates) == (6, 1.25, 33, 2.5, 17)
        assert fit.runs is runs
    assert orders == {0, 1}
    # a correlation length below 1 is reported as 1
    assert real(lay, runs, 6, 1.25, 33, b, var, bias, bias_var, tilt, inverse, var_scale, 4e-6, 0.5,
                17).noise_correlation == 1.0


def test_at_an_exact_umbilic_the_result_takes_the_first_principal_direction(monkeypatch):
    # Equal eigenvalues of the shape operator (b3 = b5, b4 = 0, no slopes): d1 is the first
    # eigenvector, as np.argmax takes the first of equal ones: the frame's e1.
    real = joint._result
    args = list(_spied_exact_torus(monkeypatch, "_result")["_result"][0])
    lay, b = args[0], args[5].copy()
    b[1:6] = [0.0, 0.0, -0.2, 0.0, -0.2]
    args[5], args[9] = b, (np.zeros(2), np.zeros(2), np.zeros(2))
    fit = real(*args)
    assert fit.k1 == fit.k2 == pytest.approx(-0.4 / lay.rho**2, rel=1e-15, abs=0)
    np.testing.assert_allclose(fit.d1, lay.axes[:, 0], rtol=0, atol=1e-15)


@pytest.mark.parametrize("slopes, quad", [
    ((0.0, 0.0), (-0.39, -0.50, -0.52)),  # the torus's quadratic, no slopes
    ((0.3, -0.2), (-0.39, -0.50, -0.52)),  # slopes of 0.3 and -0.2 (b[1:3] / rho)
    ((-0.25, 0.4), (0.8, 0.3, -0.6)),  # a saddle, other slopes
    ((0.1, 0.05), None),  # near an umbilic (below), with slopes
])
def test_the_principal_gradient_is_the_central_difference_of_the_closed_form(slopes, quad):
    # _principal_gradient against its definition: (k1, k2) as _principal's, and d (k1, k2, zx,
    # zy) / d b by central differences of _principal and of the slopes b[1:3] / rho (steps of
    # 1e-6, each row to 1e-6 of its largest entry), every other coefficient's column zero
    # (b[0] and the terms above the quadratic do not enter).
    rho = 4.05
    if quad is None:
        # an umbilic has II = c I: the Hessian c sqrt(w2) (1 + grad f grad f^T) (here c = 0.1
        # 1/mm), with f_xx moved by 1e-4 1/mm: k1 - k2 about 1e-3 of k
        grad_f = np.array(slopes)
        hess = 0.1 * np.sqrt(1 + grad_f @ grad_f) * (np.eye(2) + np.outer(grad_f, grad_f)) + np.diag([1e-4, 0.0])
        quad = rho**2 * np.array([hess[0, 0] / 2, hess[0, 1], hess[1, 1] / 2])
    b = np.array([2e-3, *(rho * np.array(slopes)), *quad, 0.07, -0.02, 0.01, 0.3, -0.1, 0.05])
    ks, grad = joint._principal_gradient(b, rho)
    assert ks == tuple(pytest.approx(k, rel=1e-13, abs=0) for k in joint._principal(b, rho))
    if slopes == (0.1, 0.05):
        assert 1e-4 * ks[0] < ks[0] - ks[1] < 2e-3 * ks[0]
    steps = [0.0] + [1e-6 * max(abs(x), 1.0) for x in b[1:6]] + [1e-6] * 6
    expected = _central(lambda c: np.array([*joint._principal(c, rho), c[1] / rho, c[2] / rho]), b, steps)
    assert grad.shape == (4, 12)
    for row, want in zip(grad, expected):  # each row to 1e-6 of its largest entry
        np.testing.assert_allclose(row, want, rtol=0, atol=1e-6 * np.abs(want).max())
    assert (grad[:, 0] == 0).all() and (grad[:, 6:] == 0).all()
    np.testing.assert_array_equal(grad[2:, 1:3], np.eye(2) / rho)
    assert (grad[2:, 3:] == 0).all()


def test_the_principal_gradient_at_an_exact_umbilic_is_the_mean_curvatures():
    # H^2 - K exactly zero (b3 = b5, b4 = 0, no slopes): the root's term is dropped, both rows
    # the gradient of the mean curvature (k1 + k2) / 2, which is smooth there.
    rho = 4.05
    b = np.array([0.0, 0.0, 0.0, -0.4, 0.0, -0.4, 0.2])
    ks, grad = joint._principal_gradient(b, rho)
    assert ks == (-0.8 / rho**2, -0.8 / rho**2)
    mean = _central(lambda c: np.array([joint._principal(c, rho).mean()]), b, [0.0] + [1e-6] * 5 + [0.0])[0]
    np.testing.assert_allclose(grad[0], mean, rtol=0, atol=1e-6 * np.abs(mean).max())
    np.testing.assert_array_equal(grad[0], grad[1])
    # slopes so large that w^3 overflows a Python float: numpy's arithmetic (inf), not an error
    huge = np.array([0.0, 1e110 * rho, 0.0, -0.4, 0.1, -0.3])
    ks, grad = joint._principal_gradient(huge, rho)
    with np.errstate(over="ignore"):
        np.testing.assert_array_equal(ks, joint._principal(huge, rho))


def test_gauss_newton_steps_reach_the_weighted_least_squares_fit_from_where_they_start(monkeypatch):
    # _gauss_newton against its definition, on the exact torus's layout with its heights
    # noised (0.01 mm, so the residuals and the weights matter) and weights from 0.2 to 1:
    # its fit is the weighted least-squares fit of the model (:meth:`_Layout.evaluate`), where
    # the gradient J^T W r is zero (J the Jacobian, the lift's columns at the fit); one step
    # from zero is the plain polynomial fit (the lift's columns the quadratic's), and one step
    # from that fit stays there.
    import copy

    lay = copy.copy(_spied_exact_torus(monkeypatch, "_noise")["_noise"][0][0])
    rng = np.random.default_rng(4)
    lay.z = lay.z + rng.normal(0.0, 0.01, len(lay.z))
    weights = rng.uniform(0.2, 1.0, len(lay.z))

    def gradient(b, w):
        """J^T W r at ``b``, relative to |J| |W r| (0 at the fit, of order 1 elsewhere)."""
        height, lift_jac = lay.evaluate(b, 4)
        jac, r = lay.linearised(4, lift_jac), w * (lay.z - height)
        return np.linalg.norm(jac.T @ r) / (np.linalg.norm(jac) * np.linalg.norm(r))

    ones = np.ones(len(lay.z))
    plain = joint._gauss_newton(lay, 4, None)
    weighted = joint._gauss_newton(lay, 4, weights)
    assert gradient(plain, ones) < 1e-12 and gradient(weighted, weights) < 1e-12
    assert gradient(plain, weights) > 1e-3 and gradient(weighted, ones) > 1e-3  # the weights matter
    # one step from zero: the linear fit of the heights with the quadratic's columns for the lift's
    cols = lay.linearised(4, lay.quad)
    first = np.linalg.lstsq(cols * np.sqrt(weights)[:, None], lay.z * np.sqrt(weights), rcond=None)[0]
    np.testing.assert_allclose(joint._gauss_newton(lay, 4, weights, steps=1), first, rtol=1e-9, atol=0)
    assert gradient(first, weights) > 1e-6  # (not the fit: the lift is nonlinear)
    # one step from the fit: the fit (a step of round-off)
    again = joint._gauss_newton(lay, 4, weights, weighted.copy(), steps=1)
    np.testing.assert_allclose(again, weighted, rtol=1e-9, atol=1e-12 * np.abs(weighted).max())


def _upper(rng, q):
    """A well-conditioned upper triangular ``(q, q)``: diagonal entries 1 to 2 of either sign,
    the entries above it up to 0.3 (its condition number below 10 for q <= 8)."""
    r = np.triu(rng.uniform(-0.3, 0.3, (q, q)), 1)
    return r + np.diag(rng.uniform(1.0, 2.0, q) * rng.choice([-1.0, 1.0], q))


def test_least_squares_is_numpys_least_squares_solution_full_rank_or_singular():
    # _least_squares against np.linalg.lstsq: on well-conditioned matrices (LAPACK's QR) to
    # 1e-12 of the solution, and on matrices with an exactly zero column (singular: dgels
    # refuses them, info the column's number, from 1) the minimum-norm solution, the zero
    # column's coefficient 0 to round-off.
    rng = np.random.default_rng(11)
    for m, n in ((20, 6), (7, 7), (41, 15)):
        a, y = rng.standard_normal((m, n)), rng.standard_normal(m)
        expected = np.linalg.lstsq(a, y, rcond=None)[0]
        x = joint._least_squares(a, y)
        assert x.shape == (n,)
        np.testing.assert_allclose(x, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    for zero in (0, 1, 5):  # dgels' info 1, 2 and 6
        a, y = rng.standard_normal((20, 6)), rng.standard_normal(20)
        a[:, zero] = 0.0
        expected = np.linalg.lstsq(a, y, rcond=None)[0]
        x = joint._least_squares(a, y)
        assert x.shape == (6,) and abs(x[zero]) <= 1e-12 * np.abs(x).max()
        np.testing.assert_allclose(x, expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def test_qr_r_is_the_triangular_factor_of_tall_square_and_wide_matrices():
    # _qr_r against its definition: (min(m, n), n), exactly zero below the diagonal, and
    # R^T R = A^T A (1e-12 of its largest entry); its diagonal numpy's R's up to sign. An
    # empty matrix is LAPACK's error, raised (not a factor of garbage).
    rng = np.random.default_rng(12)
    for m, n in ((9, 5), (5, 5), (3, 5), (1, 4)):
        a = rng.standard_normal((m, n))
        r = joint._qr_r(a, np.tri(max(m, n), n, -1, dtype=bool))
        assert r.shape == (min(m, n), n)
        assert np.array_equal(r, np.triu(r)) and r.dtype == np.float64
        gram = a.T @ a
        np.testing.assert_allclose(r.T @ r, gram, rtol=0, atol=1e-12 * np.abs(gram).max())
        np.testing.assert_allclose(np.abs(np.diag(r)), np.abs(np.diag(np.linalg.qr(a, mode="r"))), rtol=1e-12)
    with pytest.raises(np.linalg.LinAlgError, match=r"^dgeqrf failed \(info -\d+\)$"):
        joint._qr_r(np.zeros((0, 4)), np.tri(4, 4, -1, dtype=bool))


def test_solve_upper_solves_the_triangle_and_its_transpose_and_refuses_a_singular_one():
    # _solve_upper against np.linalg.solve of r and of r^T, for one and for several right-hand
    # sides (1e-12 relative on matrices of condition below 10); a zero on the diagonal raises.
    rng = np.random.default_rng(13)
    for q in (1, 4, 8):
        r = _upper(rng, q)
        for y in (rng.standard_normal(q), rng.standard_normal((q, 3))):
            np.testing.assert_allclose(joint._solve_upper(r, y), np.linalg.solve(r, y), rtol=1e-12, atol=1e-13)
            np.testing.assert_allclose(joint._solve_upper(r, y, transposed=True), np.linalg.solve(r.T, y),
                                       rtol=1e-12, atol=1e-13)
            np.testing.assert_allclose(joint._solve_upper(r, y, False), np.linalg.solve(r, y), rtol=1e-12, atol=1e-13)
    r = _upper(rng, 5)
    r[2, 2] = 0.0
    for transposed in (False, True):
        with pytest.raises(np.linalg.LinAlgError, match="^singular triangular factor$"):
            joint._solve_upper(r, np.ones(5), transposed)


def test_inverse_upper_is_the_inverse_and_refuses_a_singular_triangle():
    # _inverse_upper against np.linalg.inv (1e-12 relative, condition below 10), upper
    # triangular; a zero on the diagonal (the first, or a later one) raises.
    rng = np.random.default_rng(14)
    for q in (1, 3, 8):
        r = _upper(rng, q)
        inverse = joint._inverse_upper(r)
        np.testing.assert_allclose(inverse, np.linalg.inv(r), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(np.triu(inverse), inverse, rtol=0, atol=0)
    for zero in (0, 3):
        r = _upper(rng, 5)
        r[zero, zero] = 0.0
        with pytest.raises(np.linalg.LinAlgError, match="^singular triangular factor$"):
            joint._inverse_upper(r)


def test_windows_factor_each_nested_window_of_the_ordered_rows_once():
    # _windows against its definition: for each positive size (a size twice: one factor; 0:
    # none) and all rows, the triangular factor R of [design | target] on the rows
    # order[:size]: (min(size, q), q), exactly zero below the diagonal, R^T R the window's
    # Gram matrix (1e-12 of its largest entry). Windows of 1 and 3 rows, fewer than the
    # columns, too.
    rng = np.random.default_rng(15)
    n, p = 40, 6
    design, target, order = rng.standard_normal((n, p)), rng.standard_normal(n), rng.permutation(n)
    factors = joint._windows(design, target, order, np.array([25, 0, 1, 10, 3, 10]))
    assert sorted(factors) == [1, 3, 10, 25, n]
    full = np.column_stack([design, target])
    for size, r in factors.items():
        rows = full[order[:size]]
        assert r.shape == (min(size, p + 1), p + 1)
        assert np.array_equal(r, np.triu(r))
        gram = rows.T @ rows
        np.testing.assert_allclose(r.T @ r, gram, rtol=0, atol=1e-12 * np.abs(gram).max())
    assert sorted(joint._windows(design, target, order, np.array([0]))) == [n]  # all rows only


def test_a_fit_over_all_points_is_determined_and_a_forced_window_by_the_windows_rule(monkeypatch):
    # _determined against its definition on the exact torus's layout: a window of all points
    # (or more) determines every degree whatever its per-curve counts say; a smaller one
    # exactly where _Layout.determines says so.
    lay = _spied_exact_torus(monkeypatch, "_noise")["_noise"][0][0]
    n = len(lay.z)
    nothing = np.zeros(lay.n_curves, dtype=int)
    verdicts = set()
    for d in range(2, 9):
        assert joint._determined(lay, d, n, nothing) is True
        assert joint._determined(lay, d, n + 1, nothing) is True
        for size in (n - 1, n // 2, 20, 12):
            per_curve = np.full(lay.n_curves, size // lay.n_curves)
            expected = bool(lay.determines(d, np.array([size]), per_curve[None])[0])
            assert joint._determined(lay, d, size, per_curve) is expected
            verdicts.add(expected)
    assert verdicts == {True, False}


def test_converged_means_no_step_component_above_1e14_of_the_largest_coefficient():
    # _converged against its definition: the tolerance 1e-14 of the largest |coefficient|,
    # whichever of the three it is; a step at exactly the tolerance converged, one component
    # just above it not, whichever; a zero step of zero coefficients converged, a tiny step of
    # them not (no absolute tolerance); a NaN coefficient, any of the three, never.
    conv = joint._converged
    for big in range(3):
        quad = np.ones(3)
        quad[big] = -100.0  # tolerance 1e-12
        assert conv(np.full(3, 1e-12), quad) is True
        assert conv(np.full(3, 0.5e-12), quad) is True
        for i in range(3):
            step = np.full(3, 0.5e-12)
            step[i] = -1.01e-12
            assert conv(step, quad) is False
    assert conv(np.full(3, 1e-14), np.array([1.0, 0.0, 0.0])) is True  # exactly at the tolerance
    for i in range(3):
        step = np.zeros(3)
        step[i] = 1e-14
        assert conv(step, np.array([0.0, 0.0, 1.0])) is True
        step[i] = np.nextafter(1e-14, 1.0)
        assert conv(step, np.array([0.0, 0.0, 1.0])) is False
    assert conv(np.zeros(3), np.full(3, 1e-3)) is True
    assert conv(np.full(3, 2e-17), np.full(3, 1e-3)) is False  # 1e-14 of 1e-3, not of 1
    assert conv(np.zeros(3), np.zeros(3)) is True
    assert conv(np.full(3, 1e-16), np.zeros(3)) is False
    for i in range(3):
        quad = np.array([1.0, 2.0, 3.0])
        quad[i] = np.nan
        assert conv(np.zeros(3), quad) is False


def test_eig2_is_numpys_eig_of_the_solved_shape_operator_and_refuses_as_numpy_does():
    # _eig2 against its definition, np.linalg.eig(np.linalg.solve(first, second)): on first
    # fundamental forms I + g g^T and second forms symmetric or not (complex pairs too, of
    # which dgeev packs the first eigenvector's real and imaginary parts in the two columns),
    # the real parts of the eigenvalues as Python floats and the eigenvectors (1e-12 relative,
    # the same LAPACK routines: bit for bit here); each real pair solves second v = k first v.
    # A singular first form (dgesv's info 1: a zero first column; info 2: a zero second pivot)
    # and a shape operator with NaN or inf raise numpy's own errors (matched whole).
    rng = np.random.default_rng(16)
    kinds = set()
    for i in range(200):
        g = rng.uniform(-0.5, 0.5, 2)
        first = np.eye(2) + np.outer(g, g)
        second = rng.standard_normal((2, 2))
        if i % 2:
            second = second + second.T
        vals, vecs = joint._eig2(first, second)
        w, v = np.linalg.eig(np.linalg.solve(first, second))
        assert type(vals) is list and [type(x) for x in vals] == [float, float]
        assert vecs.shape == (2, 2) and vecs.dtype == np.float64
        np.testing.assert_allclose(vals, w.real, rtol=1e-12, atol=1e-15)
        if np.iscomplexobj(w):
            kinds.add("complex")
            np.testing.assert_allclose(vecs, np.column_stack([v[:, 0].real, v[:, 0].imag]), rtol=1e-12, atol=1e-15)
        else:
            kinds.add("real")
            np.testing.assert_allclose(vecs, v, rtol=1e-12, atol=1e-15)
            for k, x in zip(vals, vecs.T):
                np.testing.assert_allclose(second @ x, k * (first @ x), rtol=0, atol=1e-12 * np.abs(second).max())
    assert kinds == {"real", "complex"}
    for first in (np.array([[0.0, 1.0], [0.0, 2.0]]), np.array([[1.0, 2.0], [2.0, 4.0]])):
        with pytest.raises(np.linalg.LinAlgError, match="^Singular matrix$"):
            np.linalg.solve(first, np.eye(2))
        with pytest.raises(np.linalg.LinAlgError, match="^Singular matrix$"):
            joint._eig2(first, np.eye(2))
    # NaN or inf in the second form, NaN in the first (an infinite first form solves to a
    # finite shape operator, as in numpy)
    eye, nan, inf = np.eye(2), np.diag([np.nan, 1.0]), np.diag([np.inf, 1.0])
    for first, second in ((eye, nan), (eye, inf), (nan, eye)):
        with pytest.raises(np.linalg.LinAlgError, match="^Array must not contain infs or NaNs$"):
            np.linalg.eig(np.linalg.solve(first, second))
        with pytest.raises(np.linalg.LinAlgError, match="^Array must not contain infs or NaNs$"):
            joint._eig2(first, second)


def test_joint_fit_refuses_a_bad_degree_or_window_and_curves_too_short_naming_them():
    # joint_fit's refusals, matched whole: a degree that is not an integer from 2 to
    # MAX_DEGREE (2.5, 1, 0, 9; 2 and 8 taken), a half_window not positive (0, 0.0, -1, NaN),
    # and a curve of fewer than degree + 1 + WINDOW_SPARE_POINTS points (degree 2 unless
    # forced: 4 points refused, 5 taken; forced to 8: 10 refused, 11 taken), named.
    from toolkit.joint import joint_fit

    sphere, p = analytic.Sphere(30.0), np.array([0.0, 0.0, 30.0])
    curves = analytic.exact_curves(sphere, p, (0, 60, 120), None, 8.0, 41)
    for degree in (2.5, 1, 0, 9, 4.0, True):  # (4.0 once passed and raised a TypeError deep in the fit)
        with pytest.raises(ValueError, match=rf"^degree must be an integer between 2 and 8, got {degree}$"):
            joint_fit(curves, p, degree=degree)
    with pytest.raises(ValueError, match=r"^degree must be an integer between 2 and 8, got '4'$"):
        joint_fit(curves, p, degree="4")
    assert [joint_fit(curves, p, degree=degree).degree for degree in (2, 8, np.int64(4))] == [2, 8, 4]
    for half_window, shown in ((0, "0"), (0.0, "0.0"), (-1.0, "-1.0"), (np.nan, "nan")):
        with pytest.raises(ValueError, match=rf"^half_window must be positive, got {shown}$"):
            joint_fit(curves, p, half_window=half_window)
    for degree, least in ((None, 5), (8, 11)):
        short = analytic.exact_curves(sphere, p, (0, 60, 120), None, 8.0, least - 1)
        with pytest.raises(ValueError, match=rf"^curve 1: {least - 1} points, the joint fit needs at least {least}$"):
            joint_fit([curves[0], short[1], curves[2]], p, degree=degree)
        enough = analytic.exact_curves(sphere, p, (0, 60, 120), None, 8.0, least)
        fit = joint_fit(enough, p, degree=degree)
        assert (fit.degree, fit.n_used) == (degree or 2, 3 * least)


def _plain_fit_normal(points, plane_normals, normal, degree):
    """The normal of the plain polynomial fit of ``degree`` by ``np.linalg.lstsq`` in the frame
    of ``normal``, in mm: ``z = a0 + a1 x + a2 y + A20 x^2 + A11 x y + A02 y^2`` plus each
    curve's own ``t^m`` (``m = 3 .. degree``, ``t`` along its plane's trace), normal
    ``unit(-a1 e1 - a2 e2 + normal)`` (any orthonormal ``e1, e2`` in the tangent plane)."""
    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    every = np.vstack(points)
    x, y, z = every @ e1, every @ e2, every @ normal
    curve = np.repeat(np.arange(len(points)), [len(q) for q in points])
    u = np.cross(plane_normals, normal)
    t = (x * (u @ e1)[curve] + y * (u @ e2)[curve]) / np.linalg.norm(u, axis=1)[curve]
    cols = [np.ones_like(x), x, y, x * x, x * y, y * y]
    cols += [np.where(curve == i, t**m, 0.0) for m in range(3, degree + 1) for i in range(len(points))]
    a = np.linalg.lstsq(np.column_stack(cols), z, rcond=None)[0]
    n = normal - a[1] * e1 - a[2] * e2
    return n / np.linalg.norm(n)


@pytest.mark.parametrize("stray, degree, window", [(False, None, None), (False, 4, 0.8), (True, None, 0.9),
                                                   (True, 6, None)])
def test_joint_fit_chooses_in_a_plain_fits_frame_and_widens_by_the_model_change(monkeypatch, stray, degree, window):
    # joint_fit against its definition, by the calls of _choose it makes (spied; each still
    # runs) on the exact torus (41-point curves: the points determine degree 8): the points,
    # relative to p, of each curve's checked run (toolkit.curves.plane_run); the frame of the
    # plain polynomial fit of degree min(4, 8) = 4 over all points in the chords' normal's
    # frame (np.linalg.lstsq in mm, 1e-12 rad; degree 5's is 2.5e-5 rad off); each run's
    # local noise in its plane and across it; the forced degree and window passed on (or
    # None); the windows' bound on the noise where no curve strays, and where one does (the
    # first, its contacts pushed off its plane; a forced window, then a forced degree) a
    # second _choose without its terms, in the same frame, with the same options, the bound
    # off both times, the result the first widened by the change (_with_model_change).
    from toolkit.curves import local_noise_stds, plane_run
    from toolkit.geometry import normal_to_tangents
    from toolkit.joint import _with_model_change, joint_fit

    calls = []
    real = joint._choose

    def spy(*args):
        calls.append((args, real(*args)))
        return calls[-1][1]

    monkeypatch.setattr(joint, "_choose", spy)
    _, surface, p, _, kmax, az, tilts, _ = list(scenes(4, seed=3))[1]
    half = half_length(kmax)
    curves = analytic.exact_curves(surface, p, az, tilts, half, POINTS)
    if stray:
        curves = _straying(curves, half, np.random.default_rng(2), [0])
    half_window = None if window is None else window * half
    fit = joint_fit(curves, p, degree=degree, half_window=half_window)
    runs = [plane_run(c, p, (degree or 2) + 3) for c in curves]
    points = [c.points[r.index] - p for c, r in zip(curves, runs)]
    chords = normal_to_tangents(np.array([r.tangent for r in runs]), np.array([c.approach for c in curves]))
    normal = _plain_fit_normal(points, np.array([c.plane_normal for c in curves]), chords, 4)
    local = np.array(local_noise_stds([(r.s, np.array([r.w, r.d])) for r in runs]))
    straying = [0] if stray else []
    assert len(calls) == 1 + len(straying)
    for (lay, got_runs, got_local, got_degree, got_window, window_noise), _ in calls:
        np.testing.assert_array_equal(lay.points, np.vstack(points))
        assert np.linalg.norm(np.cross(lay.normal, normal)) <= 1e-12 and lay.normal @ normal > 0
        assert [r.index.tolist() for r in got_runs] == [r.index.tolist() for r in runs]
        np.testing.assert_array_equal(got_local, local)
        assert (got_degree, got_window, window_noise) == (degree, half_window, not straying)
    assert calls[0][0][0].straying.tolist() == straying
    if straying:
        assert calls[1][0][0].straying.tolist() == []
        expected = _with_model_change(calls[0][1], calls[1][1])
    else:
        expected = calls[0][1]
    for name in ("k1", "k2", "k1_std", "k2_std", "diff_std", "normal_std", "degree", "half_window", "n_used"):
        assert getattr(fit, name) == getattr(expected, name), name
    np.testing.assert_array_equal(fit.normal, expected.normal)


def _uneven_layout(monkeypatch, straying=(1,)):
    """A layout of the exact torus's points cut to 14, 17 and 15 per curve (each curve's
    nearest to p and more), in the frame of a normal tilted off the estimate's, with the
    curves ``straying``: nothing in it the same for every curve."""
    from types import SimpleNamespace

    lay = _spied_exact_torus(monkeypatch, "_noise")["_noise"][0][0]
    points = [lay.points[a:b][k:k + n] for a, b, k, n in zip([0, *lay.ends[:-1]], lay.ends, (10, 12, 13), (14, 17, 15))]
    normal = lay.normal + np.array([0.05, -0.03, 0.02])
    normal /= np.linalg.norm(normal)
    curves = [SimpleNamespace(plane_normal=n) for n in lay.plane_normals]
    return joint._Layout(points, curves, normal, np.array(straying, dtype=int)), points


def _columns_by_definition(lay, d):
    """:meth:`_Layout.columns` written out: 1, X, Y, three zeros, then for each order m = 3..d
    every curve's t^m on its own rows and every straying curve's t^(m-1) D on its rows."""
    g = lay.n_curves + len(lay.straying)
    cols = np.zeros((len(lay.z), 6 + g * max(d - 2, 0)))
    cols[:, 0], cols[:, 1], cols[:, 2] = 1.0, lay.X, lay.Y
    for m in range(3, d + 1):
        for i in range(lay.n_curves):
            rows = lay.curve == i
            cols[rows, 6 + (m - 3) * g + i] = lay.T[rows] ** m
        for j, i in enumerate(lay.straying.tolist()):
            rows = lay.curve == i
            cols[rows, 6 + (m - 3) * g + lay.n_curves + j] = lay.T[rows] ** (m - 1) * lay.across[rows]
    return cols


def test_a_layout_holds_the_points_in_the_monge_frame_of_its_normal(monkeypatch):
    # _Layout.__init__, _frame and reframed against their definitions (uneven curves, one
    # straying, a tilted normal): the points stacked with their curve's index and each curve's
    # end; the frame (e1, e2, N) of toolkit.geometry.orthonormal_basis; (X, Y) the tangent-plane
    # coordinates over rho, the largest radius there, z the height; each curve's direction u
    # the unit trace of its sampling plane, n_i x N in (e1, e2); t and D along and across it;
    # dkappa the normal curvature's gradient 2 (ux^2, ux uy, uy^2) / rho^2 and the quadratic's
    # columns (X^2, X Y, Y^2) (1e-14 relative); one group of columns per curve and per
    # straying curve; no columns built yet (degree 1's are the first).
    from toolkit.geometry import orthonormal_basis

    lay, points = _uneven_layout(monkeypatch)
    every = np.vstack(points)
    np.testing.assert_array_equal(lay.points, every)
    assert lay.counts.tolist() == [14, 17, 15] and lay.ends == [14, 31, 46] and lay.n_curves == 3
    assert lay.curve.tolist() == [0] * 14 + [1] * 17 + [2] * 15
    normal = lay.normal
    e1, e2 = orthonormal_basis(normal)
    np.testing.assert_array_equal(lay.axes, np.column_stack([e1, e2, normal]))
    x, y, z = every @ e1, every @ e2, every @ normal
    rho = np.max(np.hypot(x, y))
    assert lay.rho == pytest.approx(rho, rel=1e-15, abs=0) and type(lay.rho) is float
    np.testing.assert_allclose(lay.radius, np.hypot(x, y), rtol=1e-14, atol=0)
    for got, want in ((lay.X, x / rho), (lay.Y, y / rho), (lay.z, z)):
        np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-15 * np.abs(want).max())
    trace = np.cross(lay.plane_normals, normal)
    u = np.column_stack([trace @ e1, trace @ e2]) / np.linalg.norm(trace, axis=1)[:, None]
    np.testing.assert_allclose(lay.u, u, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(lay.uc, u[lay.curve], rtol=1e-14, atol=1e-15)
    ux, uy = u[lay.curve, 0], u[lay.curve, 1]
    t, across = (x * ux + y * uy) / rho, (y * ux - x * uy) / rho
    np.testing.assert_allclose(lay.T, t, rtol=0, atol=1e-14)
    np.testing.assert_allclose(lay.across, across, rtol=0, atol=1e-14)
    assert lay.straying.tolist() == [1] and lay.groups == 4
    np.testing.assert_allclose(lay.dkappa, 2.0 * np.column_stack([ux * ux, ux * uy, uy * uy]) / rho**2,
                               rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(lay.quad, np.column_stack([x * x, x * y, y * y]) / rho**2, rtol=1e-13, atol=1e-16)
    np.testing.assert_array_equal(lay.columns(1), _columns_by_definition(lay, 1))  # (built on the first call)
    # reframed: another layout of the same points in another frame, without straying curves;
    # the first one unchanged
    other = lay.reframed(np.array([0.0, 0.0, 1.0]), np.zeros(0, dtype=int))
    assert other is not lay and other.points is lay.points and other.counts is lay.counts
    np.testing.assert_array_equal(other.axes[:, 2], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(other.z, every[:, 2], rtol=0, atol=0)
    assert (other.groups, other.straying.tolist(), lay.groups, lay.straying.tolist()) == (3, [], 4, [1])
    np.testing.assert_array_equal(lay.axes, np.column_stack([e1, e2, normal]))
    np.testing.assert_allclose(other.columns(4), _columns_by_definition(other, 4), rtol=1e-13, atol=0)


def test_a_layouts_columns_are_every_curves_own_powers_in_degree_order(monkeypatch):
    # _Layout.columns against its definition (_columns_by_definition, T^m by powers, 1e-13
    # relative) with no, one and two straying curves at degrees 1 to 8; the columns of the
    # highest degree built serve the lower ones (a view of them), and a higher one is built
    # anew; linearised is a copy of them with the lift's columns in place of the zeros.
    for straying in ((), (1,), (0, 2)):
        lay, _ = _uneven_layout(monkeypatch, straying)
        for d in (2, 3, 5, 8, 4, 1):
            cols = lay.columns(d)
            assert cols.shape == (46, lay.n_params(d))
            np.testing.assert_allclose(cols, _columns_by_definition(lay, d), rtol=1e-13, atol=0)
        assert np.shares_memory(lay.columns(4), lay.columns(8))
        fresh = lay.reframed(lay.normal, lay.straying)
        for d in (3, 6):  # the lower first: the higher built again
            np.testing.assert_allclose(fresh.columns(d), _columns_by_definition(fresh, d), rtol=1e-13, atol=0)
        lift = np.arange(46 * 3, dtype=float).reshape(46, 3)
        before = fresh.columns(6).copy()
        lin = fresh.linearised(5, lift)
        expected = _columns_by_definition(fresh, 5)
        expected[:, 3:6] = lift
        np.testing.assert_allclose(lin, expected, rtol=1e-13, atol=0)
        np.testing.assert_array_equal(fresh.columns(6), before)  # (a copy: the columns kept)


def test_a_layouts_degrees_parameters_and_points_needed_follow_their_counts():
    # n_params, points_needed, determines and max_degree against their definitions, on
    # layouts of random points (only the counts matter) of 1 to 4 curves of 3 to 20 points,
    # some straying: 6 + groups max(d - 2, 0) parameters; d + 1 + spare points per curve,
    # _straying_points(d) + spare for a straying one; a window determines degree d when each
    # curve has its points with WINDOW_SPARE_POINTS to spare and the window the parameters
    # and as many; the highest degree (at most MAX_DEGREE) with at most n - 1 parameters and
    # every curve its points with ``spare`` to spare, else 1.
    from types import SimpleNamespace

    rng = np.random.default_rng(21)
    spare2 = joint.WINDOW_SPARE_POINTS
    seen = set()
    for case in range(300):
        m = int(rng.integers(1, 5))
        counts = rng.integers(3, 21, m)
        straying = np.flatnonzero(rng.random(m) < 0.4)
        points = [rng.normal(size=(int(k), 3)) for k in counts]
        curves = [SimpleNamespace(plane_normal=joint.unit(rng.normal(size=3))) for _ in range(m)]
        lay = joint._Layout(points, curves, np.array([0.0, 0.0, 1.0]), straying)
        groups = m + len(straying)
        for d in range(0, 9):
            assert lay.n_params(d) == 6 + groups * max(d - 2, 0)
        for d in range(2, 9):
            for spare in (0, 2, 3):
                need = np.array([(joint._straying_points(d) if i in straying else d + 1) + spare for i in range(m)])
                np.testing.assert_array_equal(lay.points_needed(d, spare), need)
            # windows: per-curve counts at, above and below what each curve needs; sizes at,
            # above and below the parameters and their spare points
            need = lay.points_needed(d, spare2)
            per_curve = need + rng.integers(-1, 2, (7, m))
            sizes = lay.n_params(d) + spare2 + rng.integers(-1, 2, 7)
            expected = [all(per_curve[w] >= need) and sizes[w] >= lay.n_params(d) + spare2 for w in range(7)]
            assert lay.determines(d, sizes, per_curve).tolist() == expected
        for spare in (0, 1, 2, 5):
            fits = [d for d in range(2, joint.MAX_DEGREE + 1) if lay.n_params(d) <= sum(counts) - 1
                    and all(counts[i] >= (joint._straying_points(d) if i in straying else d + 1) + spare
                            for i in range(m))]
            expected = max(fits, default=1)
            assert lay.max_degree(spare) == expected, (counts, straying, spare)
            seen.add(expected)
        assert lay.max_degree() == lay.max_degree(spare2)
    assert seen == {1, 2, 3, 4, 5, 6, 7, 8}


def test_a_layouts_model_its_lift_its_weights_and_its_normal_by_their_definitions(monkeypatch):
    # evaluate, weights and normal_of against their definitions on the uneven layout (one
    # straying curve) at coefficients of order 1 (slopes, a quadratic, every curve's terms):
    # the height b0 + b1 X + b2 Y + Q + kappa Q^2 / 2 + each curve's own terms, Q = b3 X^2 +
    # b4 X Y + b5 Y^2, kappa = 2 Q(u) / rho^2 along the point's curve; the lift's columns its
    # derivatives in b3..b5 (central differences, 1e-8 of the largest); the weights
    # 1 / (1 + |grad f|^2) of the polynomial without the lift and without the straying
    # curve's terms across its line, in mm (1e-12 relative); the normal that of the tangents
    # e1 + f_x N and e2 + f_y N at p (1e-14).
    lay, _ = _uneven_layout(monkeypatch)
    rng = np.random.default_rng(22)
    ux, uy = lay.uc[:, 0], lay.uc[:, 1]
    X, Y = lay.X, lay.Y
    for d in (2, 3, 4, 6, 8):
        b = rng.uniform(-0.6, 0.6, lay.n_params(d))
        q = b[3] * X**2 + b[4] * X * Y + b[5] * Y**2
        kappa = 2.0 * (b[3] * ux**2 + b[4] * ux * uy + b[5] * uy**2) / lay.rho**2
        height, lift_jac = lay.evaluate(b, d)
        want = _columns_by_definition(lay, d) @ b + q + 0.5 * kappa * q**2
        np.testing.assert_allclose(height, want, rtol=0, atol=1e-13 * np.abs(want).max())
        steps = [1e-6 if 3 <= i < 6 else 0.0 for i in range(len(b))]
        jac = _central(lambda c: lay.evaluate(c, d)[0], b, steps)[:, 3:6]
        np.testing.assert_allclose(lift_jac, jac, rtol=0, atol=1e-8 * np.abs(jac).max())
        assert np.abs(0.5 * q**2 * kappa).max() > 1e-3 * np.abs(q).max()  # (the lift is seen)
        # the polynomial's gradient in (X, Y), each point's own curve's terms m c t^(m-1) u
        fX = b[1] + 2 * b[3] * X + b[4] * Y
        fY = b[2] + b[4] * X + 2 * b[5] * Y
        for m in range(3, d + 1):
            c = b[6 + (m - 3) * lay.groups : 6 + (m - 3) * lay.groups + lay.n_curves][lay.curve]
            fX, fY = fX + m * c * lay.T ** (m - 1) * ux, fY + m * c * lay.T ** (m - 1) * uy
        grad2 = (fX**2 + fY**2) / lay.rho**2
        assert grad2.max() > 0.1 * grad2.min() + 1e-3  # (the weights vary)
        np.testing.assert_allclose(lay.weights(b, d), 1.0 / (1.0 + grad2), rtol=1e-12, atol=0)
        e1, e2, n = lay.axes.T
        tangent_x, tangent_y = e1 + b[1] / lay.rho * n, e2 + b[2] / lay.rho * n
        normal = np.cross(tangent_x, tangent_y)
        np.testing.assert_allclose(lay.normal_of(b), normal / np.linalg.norm(normal), rtol=0, atol=1e-14)


def _noisy_scene(index, noise, points=POINTS, azimuths=None):
    """The benchmark's scene ``index`` of 12 (seed 7) with its curves noised as the noisy-scene
    tests do (Gaussian noise of ``noise`` mm on every coordinate, the scene's own rng); its
    curves' planes at ``azimuths`` (deg) instead of the scene's if given."""
    for _, surface, p, exact, kmax, az, tilts, rng in itertools.islice(scenes(12, seed=7), index + 1):
        az = az if azimuths is None else azimuths
        curves = analytic.exact_curves(surface, p, az, tilts, half_length(kmax), points)
        curves = [c.with_points(c.points + rng.normal(0.0, noise, c.points.shape)) for c in curves]
    return curves, p, kmax


def _spied_choice(monkeypatch, curves, p, table=None, **options):
    """joint_fit on ``curves`` with the calls (arguments, result) of _choose, _windows,
    _noise, _extrapolated, _gauss_newton and _result recorded (each still runs), and every
    _Candidate made (in the order made); ``table`` ``{(degree, window): (risk, risk_se,
    variance)}`` replaces those three of every candidate, (1e3, 0, 1) where it names none
    (their details are kept)."""
    from toolkit.joint import joint_fit

    calls: dict[str, list] = {"_Candidate": []}
    for name in ("_choose", "_windows", "_noise", "_extrapolated", "_gauss_newton", "_result"):
        real = getattr(joint, name)

        def spy(*args, real=real, seen=calls.setdefault(name, []), **kwargs):
            seen.append((args, kwargs, real(*args, **kwargs)))
            return seen[-1][2]

        monkeypatch.setattr(joint, name, spy)
    real_candidate = joint._Candidate

    def candidate(risk, risk_se, variance, degree, window, details):
        if table is not None:
            risk, risk_se, variance = table.get((degree, window), (1e3, 0.0, 1.0))
        calls["_Candidate"].append(real_candidate(risk, risk_se, variance, degree, window, details))
        return calls["_Candidate"][-1]

    monkeypatch.setattr(joint, "_Candidate", candidate)
    return joint_fit(curves, p, **options), calls


def _candidates_by_definition(lay, design, target, var_scale, degrees, radii, pilot_top):
    """Each degree's candidates on the windows (the points within each radius) that determine
    it, written out with ``np.linalg.lstsq`` and ``np.linalg.pinv`` on the weighted design's
    rows: the coefficients; the variances of (k1, k2, zx, zy), ``var_scale g A^+ A^+T g^T``
    with ``g`` the gradient at the degree's fit over all points; the predicted bias, the
    pilot's heights on the window (two degrees higher, fitted over all points) refitted by
    the degree less the pilot, in (k1, k2) and in the slopes; its noise's variance, through
    the pilot's fit (``var_scale |L P^+|^2``, ``L`` the linear map from the pilot's
    coefficients to that bias); the squared bias less that variance (not below 0) plus the
    variance summed over k1 and k2 as the risk, ``sqrt(sum(2 v^2 + 4 b^2 v))`` its
    standard error; ``cov`` the coefficients' covariance per unit noise, ``A^+ A^+T``."""
    n, out = len(lay.z), []
    every = np.arange(n)
    for d in degrees:
        q, pil = lay.n_params(d), min(d + 2, pilot_top)
        qp = lay.n_params(pil)
        whole = np.linalg.lstsq(design[:, :q], target, rcond=None)[0]
        pilot = np.linalg.lstsq(design[every, :qp], target, rcond=None)[0]
        g = joint._principal_gradient(whole, lay.rho)[1]
        g_pilot = joint._principal_gradient(pilot, lay.rho)[1]
        pilot_pinv = np.linalg.pinv(design[:, :qp])
        for w, radius in enumerate(radii):
            rows = np.nonzero(lay.radius <= radius * (1.0 + 1e-12))[0]
            per_curve = np.bincount(lay.curve[rows], minlength=lay.n_curves)
            if not lay.determines(d, np.array([len(rows)]), per_curve[None])[0]:
                continue
            a = design[rows, :q]
            a_pinv = np.linalg.pinv(a)
            coef = a_pinv @ target[rows]
            var = var_scale * ((g @ a_pinv) ** 2).sum(axis=1)
            if pil > d:
                refitted = np.linalg.lstsq(a, design[rows, :qp] @ pilot, rcond=None)[0]
                bias = np.r_[joint._principal(refitted, lay.rho) - joint._principal(pilot, lay.rho),
                             (refitted[1:3] - pilot[1:3]) / lay.rho]
                lin = np.hstack([g, g @ a_pinv @ design[rows, q:qp]]) - g_pilot
                bias_var = var_scale * ((lin @ pilot_pinv) ** 2).sum(axis=1)
            else:
                bias, bias_var = np.zeros(4), np.zeros(4)
            squared = np.maximum(bias**2 - bias_var, 0.0)
            out.append({"degree": d, "window": w, "size": len(rows), "coef": coef, "var": var, "bias": bias,
                        "bias_var": bias_var, "risk": float((squared[:2] + var[:2]).sum()),
                        "risk_se": float(np.sqrt((2 * bias_var[:2] ** 2 + 4 * squared[:2] * bias_var[:2]).sum())),
                        "variance": float(var[:2].sum()), "cov": a_pinv @ a_pinv.T})
    return out


@pytest.mark.parametrize("index, noise, options", [(3, 0.05, {}), (4, 0.01, {}), (4, 0.02, {"degree": 4}),
                                                   (3, 0.02, {"degree": 6, "half_window": 5.0})])
def test_each_candidate_is_its_windows_fit_with_its_variance_and_its_bias_less_its_noise(monkeypatch, index,
                                                                                         noise, options):
    # _choose's candidates against their definition (the module docstring and _choose's
    # comments), on noisy scenes of the benchmark (41-point curves; 0.05 mm on scene 3: the
    # one-standard-error rule takes degree 2 over all points where window 1 has the least
    # risk), automatic, forced to a degree, and to a degree and a window: the design the
    # weighted linearised one about the base fit (degree 4, weighted by its own weights,
    # two Gauss-Newton steps each), the windows' radii rho / sqrt(2)^j (j < 6) or the forced
    # one, every candidate made in degree and window order with its risk, the risk's
    # standard error and its variance (1e-6 relative), its details (coefficients, variances,
    # biases, their noise's variances, R^-1) by the definition; the chosen one the rule's on
    # the candidates made; the normal's fit the least slope risk's; the chosen fit refined by
    # two Gauss-Newton steps on its window's points from its coefficients.
    curves, p, _ = _noisy_scene(index, noise)
    fit, calls = _spied_choice(monkeypatch, curves, p, **options)
    (lay, _, _, degree, half_window, _), _, _ = calls["_choose"][0]
    (design, target, order, _), _, _ = calls["_windows"][0]
    sigma2, tau = calls["_noise"][0][2]
    top, pilot_top = lay.max_degree(), lay.max_degree(spare=0)
    assert (top, pilot_top) == (8, 8)
    # the base fit and its weights
    gn = calls["_gauss_newton"]
    assert [(args[1], args[2] is None, len(args) > 3, kwargs) for args, kwargs, _ in gn] == [
        (4, True, False, {"steps": 2}), (4, False, True, {"steps": 2}), (fit.degree, False, True, {"steps": 2})]
    np.testing.assert_array_equal(gn[1][0][2], lay.weights(gn[0][2], 4))
    assert gn[1][0][3] is gn[0][2]
    base = gn[1][2]
    weights = lay.weights(base, 4)
    height, lift_jac = lay.evaluate(base, 2)
    sw = np.sqrt(weights)
    np.testing.assert_allclose(design, lay.linearised(8, lift_jac) * sw[:, None], rtol=1e-14, atol=0)
    want_target = (lay.z - height + lay.columns(2)[:, :3] @ base[:3] + lift_jac @ base[3:6]) * sw
    np.testing.assert_allclose(target, want_target, rtol=0, atol=1e-14 * np.abs(want_target).max())
    np.testing.assert_array_equal(order, np.argsort(lay.radius, kind="stable"))
    radii = np.array([half_window]) if half_window is not None else lay.rho / (2.0**0.5) ** np.arange(6)
    degrees = (degree,) if degree is not None else (2, 4, 6)
    want = _candidates_by_definition(lay, design, target, sigma2 * tau, degrees, radii, pilot_top)
    # the windows factored: those that determine some degree; the noise from the residuals of
    # the highest degree whose parameters are at most half the points and of two degrees
    # fewer (lstsq over all points), the windows' bound on those windows
    inside = [lay.radius <= r * (1 + 1e-12) for r in radii]
    sizes = np.array([int(m.sum()) for m in inside])
    per_curve = np.array([np.bincount(lay.curve[m], minlength=lay.n_curves) for m in inside])
    held = [any(lay.determines(d, sizes[w : w + 1], per_curve[w : w + 1])[0] for d in degrees)
            for w in range(len(radii))]
    np.testing.assert_array_equal(calls["_windows"][0][0][3], sizes[held])
    _, _, _, resid, noise_degree, windowed = calls["_noise"][0][0]
    assert noise_degree == max(d for d in range(2, top + 1) if lay.n_params(d) <= 0.5 * len(lay.z)) == 8
    for d in (6, 8):
        fitted = design[:, : lay.n_params(d)] @ np.linalg.lstsq(design[:, : lay.n_params(d)], target, rcond=None)[0]
        np.testing.assert_allclose(resid[d], target - fitted, rtol=0, atol=1e-9 * np.abs(target - fitted).max())
    assert windowed() == joint._window_noise(lay, calls["_windows"][0][2], sizes, per_curve, pilot_top)
    made = calls["_Candidate"]
    extra = [c for c in made if c.degree == 8 and degree is None]
    assert len(extra) == (degree is None)  # the extrapolated candidate (its own test) when not forced
    made = [c for c in made if c not in extra]
    assert [(c.degree, c.window) for c in made] == [(c["degree"], c["window"]) for c in want]
    assert fit.candidates == len(made) + len(extra)
    for got, c in zip(made, want):
        assert got.risk == pytest.approx(c["risk"], rel=1e-6, abs=0)
        assert got.risk_se == pytest.approx(c["risk_se"], rel=1e-6, abs=0)
        assert got.variance == pytest.approx(c["variance"], rel=1e-6, abs=0)
        b, var, bias, bias_var, inverse = got.details()
        np.testing.assert_allclose(b, c["coef"], rtol=0, atol=1e-8 * np.abs(c["coef"]).max())
        np.testing.assert_allclose(var, c["var"][:2], rtol=1e-6, atol=0)
        np.testing.assert_allclose(bias, c["bias"][:2], rtol=1e-5, atol=1e-9 * np.abs(c["bias"][:2]).max())
        np.testing.assert_allclose(bias_var, c["bias_var"][:2], rtol=1e-6, atol=0)
        cov = inverse @ inverse.T  # R^-1 R^-T: the coefficients' covariance per unit noise
        np.testing.assert_allclose(cov, c["cov"], rtol=0, atol=1e-9 * np.abs(c["cov"]).max())
    # the rule on the candidates made: the least variance within RISK_SE standard errors of
    # the least risk (the first of equals)
    pool = made + extra
    least = min(pool, key=lambda c: c.risk)
    chosen = min((c for c in pool if c.risk <= least.risk + 0.5 * least.risk_se), key=lambda c: c.variance)
    if (index, noise, options) == (3, 0.05, {}):
        assert ((least.degree, least.window), (chosen.degree, chosen.window)) == ((2, 1), (2, 0))
    w = chosen.window
    assert (fit.degree, fit.half_window, fit.n_used) == (chosen.degree, radii[w],
                                                         int((lay.radius <= radii[w] * (1 + 1e-12)).sum()))
    args = calls["_result"][0][0]
    b, var, bias, bias_var, inverse = chosen.details()
    for got, expected in zip(args[6:9] + args[10:11], (var, bias, bias_var, inverse)):
        np.testing.assert_array_equal(got, expected)
    assert args[11:] == (sigma2 * tau, sigma2, tau, fit.candidates)
    # the refinement on the window's points, from the chosen coefficients
    (_, d, gn_weights, start), _, refined = gn[2]
    np.testing.assert_array_equal(start, b)
    np.testing.assert_array_equal(gn_weights, weights * (lay.radius <= radii[w] * (1 + 1e-12)))
    np.testing.assert_array_equal(args[5], refined)
    # the normal's fit: the first of the least slope risk (the same rule on the slopes at p)
    slope_risk = [(np.maximum(c["bias"][2:] ** 2 - c["bias_var"][2:], 0.0) + c["var"][2:]).sum() for c in want]
    j = int(np.argmin(slope_risk))
    assert len(want) == 1 or sorted(slope_risk)[1] > (1 + 1e-6) * slope_risk[j]  # (not a near tie)
    slopes, slope_var, slope_bias = args[9]
    np.testing.assert_allclose(slopes, want[j]["coef"][1:3] / lay.rho, rtol=1e-6, atol=0)
    np.testing.assert_allclose(slope_var, want[j]["var"][2:], rtol=1e-6, atol=0)
    np.testing.assert_allclose(slope_bias, want[j]["bias"][2:], rtol=1e-5, atol=0)


@pytest.mark.parametrize("table, chosen", [
    # least risk 1 at a standard error of 2: within 1 + 0.5 * 2 = 2 exactly (not the next
    # float above), the least variance of those
    ({(4, 2): (1.0, 2.0, 0.5), (2, 0): (2.0, 0.0, 0.1), (6, 1): (math.nextafter(2.0, 3.0), 0.0, 0.05),
      (2, 3): (1.5, 0.0, 0.2)}, (2, 0)),
    # equal least risks: the first one's standard error sets the bound (0: only those of that risk)
    ({(2, 1): (1.0, 0.0, 0.9), (4, 1): (1.0, 4.0, 0.8), (6, 0): (2.0, 0.0, 0.1)}, (4, 1)),
    # ... and with the larger standard error first
    ({(2, 1): (1.0, 4.0, 0.9), (4, 1): (1.0, 0.0, 0.8), (6, 0): (2.0, 0.0, 0.1), (6, 3): (3.5, 0.0, 0.01)}, (6, 0)),
    # equal variances within the bound: the first in degree and window order
    ({(4, 0): (1.0, 0.0, 0.3), (2, 2): (1.0, 0.0, 0.3), (6, 4): (1.0, 0.0, 0.4)}, (2, 2)),
    # the extrapolated candidate (no standard error) of least risk and variance
    ({(8, 0): (0.5, 0.0, 0.2), (2, 0): (0.6, 0.0, 0.1), (6, 2): (0.9, 0.0, 0.3)}, (8, 0)),
    # the least risk of least variance: itself, whatever its standard error
    ({(4, 3): (0.1, 0.5, 0.01), (2, 0): (0.2, 0.0, 0.02), (2, 5): (0.4, 0.0, 0.001)}, (4, 3)),
])
def test_the_choice_is_the_least_variance_within_half_a_standard_error_of_the_least_risk(monkeypatch, table,
                                                                                          chosen):
    # The one-standard-error rule (RISK_SE = 0.5) on candidates whose risk, its standard
    # error and variance are set by the test (every other candidate at risk 1e3, variance 1):
    # of the candidates whose risk is at most the least risk plus half of that candidate's
    # standard error, the one of least variance, the first of equals; the fit is then that
    # degree on that window (the exact torus's curves: windows rho / sqrt(2)^j, the
    # extrapolated degree 8 on window 0).
    curves, p, _ = _noisy_scene(1, 0.0)
    fit, calls = _spied_choice(monkeypatch, curves, p, table=table)
    lay = calls["_choose"][0][0][0]
    assert set(table) <= {(c.degree, c.window) for c in calls["_Candidate"]}
    radius = lay.rho / (2.0**0.5) ** chosen[1]
    assert (fit.degree, fit.half_window, fit.n_used) == (chosen[0], radius,
                                                         int((lay.radius <= radius * (1 + 1e-12)).sum()))
    picked = next(c for c in calls["_Candidate"] if (c.degree, c.window) == chosen)
    var, bias, bias_var, _, inverse = calls["_result"][0][0][6:11]
    for got, expected in zip((var, bias, bias_var, inverse), picked.details()[1:]):
        np.testing.assert_array_equal(got, expected)


def test_a_forced_degree_the_points_do_not_determine_is_refused_saying_what_they_determine(monkeypatch):
    # the message of _choose's refusal, matched whole: the points, the fewest on a curve, the
    # highest degree they determine and, where curves stray, how many points each needs
    # (one curve or several: the grammar follows)
    lay, runs, local, _, _, window_noise = _spied_exact_torus(monkeypatch, "_choose")["_choose"][0]
    with pytest.raises(ValueError, match=r"^degree 9: the curves' 123 points \(fewest 41 on one curve\) determine "
                                         r"at most degree 8$"):
        joint._choose(lay, runs, local, 9, None, window_noise)
    _, surface, p, _, kmax, az, tilts, _ = list(scenes(5, seed=2026))[4]
    half = half_length(kmax)
    for which, message in (([0], r"1 curve strays from its plane and needs 14 points at degree 8, for the terms "
                                 r"across its line too"),
                           ([0, 2], r"2 curves stray from their planes and need 14 points at degree 8, for the "
                                    r"terms across their lines too")):
        curves = _straying(analytic.exact_curves(surface, p, az, tilts, half, 13), half, np.random.default_rng(4),
                           which)
        with pytest.raises(ValueError, match=r"^degree 8: the curves' 39 points \(fewest 13 on one curve\) determine "
                                             rf"at most degree 7 \({message}\)$"):
            estimate_curvature(curves, p, degree=8)


@pytest.mark.parametrize("degree, least", [(None, 5), (2, 5), (4, 7), (8, 11)])
def test_a_forced_window_too_small_is_refused_naming_the_points_a_curve_needs(degree, least):
    # (degree or 2) + 1 + WINDOW_SPARE_POINTS points about p, matched whole
    sphere, p = analytic.Sphere(30.0), np.array([0.0, 0.0, 30.0])
    curves = analytic.exact_curves(sphere, p, (0, 60, 120), None, 8.0, 41)
    with pytest.raises(ValueError, match=rf"^half_window 0.25 mm leaves a curve fewer than {least} points about the "
                                         r"reference point$"):
        estimate_curvature(curves, p, degree=degree, half_window=0.25)


def test_a_forced_degree_no_window_determines_with_points_to_spare_is_refused(monkeypatch):
    # Three straying curves of 14, 14 and 15 points: degree 8's 42 parameters are at most the
    # 43 points less one (the highest degree they determine, with each curve's points to
    # spare), but no window, all 43 points included, holds the windows' two points to spare
    # beyond them: forced to degree 8 there is no candidate (matched whole).
    from types import SimpleNamespace

    lay, runs, _, _, _, _ = _spied_exact_torus(monkeypatch, "_noise", points=17)["_noise"][0]
    points = [lay.points[a:b][:k] for a, b, k in zip([0, *lay.ends[:-1]], lay.ends, (14, 14, 15))]
    short = joint._Layout(points, [SimpleNamespace(plane_normal=n) for n in lay.plane_normals], lay.normal,
                          np.arange(3))
    assert (len(short.z), short.n_params(8), short.max_degree()) == (43, 42, 8)
    short_runs = tuple(replace(run, s=run.s[:k], w=run.w[:k]) for run, k in zip(runs, (14, 14, 15)))
    local = np.full((3, 2), 1e-3)
    need = short.points_needed(8, 2).tolist()
    with pytest.raises(ValueError, match=rf"^degree 8: no window of the joint fit holds its 42 parameters and 2 points "
                                         rf"to spare in all \(the curves have 43\) and per curve {re.escape(str(need))} "
                                         r"\(they have \[14, 14, 15\]\); force a lower degree$"):
        joint._choose(short, short_runs, local, 8, None, False)
    assert joint._choose(short, short_runs, local, 6, None, False).degree == 6  # (degree 6 has its candidates)


@pytest.mark.parametrize("row", [0, 1])
def test_candidates_and_slopes_that_are_not_finite_are_not_chosen(monkeypatch, row):
    # Window 1's R^-1 made NaN in one row (row 0: its intercepts and so every variance, the
    # curvatures finite; row 1: its x slopes too, so its curvatures): its candidates are not
    # made (their risk, or curvatures, not finite), the other windows' are, the choice is the
    # rule's on those, and the normal's fit is the least finite slope risk's.
    curves, p, _ = _noisy_scene(3, 0.05)
    real = joint._inverse_upper
    seen = []

    def poisoned(r):
        out = real(r)
        seen.append(out)
        if len(seen) == 2:  # window 1 (window 0, all points, is the first)
            out = out.copy()
            out[row] = np.nan
        return out

    monkeypatch.setattr(joint, "_inverse_upper", poisoned)
    fit, calls = _spied_choice(monkeypatch, curves, p)
    made = calls["_Candidate"]
    assert {c.window for c in made if c.degree != 8} == {0, 2, 3, 4, 5}
    assert all(math.isfinite(c.risk) for c in made)
    least = min(made, key=lambda c: c.risk)
    chosen = min((c for c in made if c.risk <= least.risk + 0.5 * least.risk_se), key=lambda c: c.variance)
    assert (fit.degree, fit.n_used) == (chosen.degree, int(calls["_result"][0][0][4]))
    assert fit.half_window == calls["_choose"][0][0][0].rho / (2.0**0.5) ** chosen.window
    slopes, slope_var, slope_bias = calls["_result"][0][0][9]
    assert np.isfinite(slopes).all() and np.isfinite(slope_var).all() and np.isfinite(fit.normal).all()


@pytest.mark.parametrize("index, noise, azimuths", [(1, 0.02, (68.0, 86.0, 104.0)), (0, 0.005, (61.0, 73.0, 85.0))])
def test_the_normals_fit_is_the_least_slope_risk_with_each_slopes_own_bias_noise_subtracted(monkeypatch, index,
                                                                                           noise, azimuths):
    # The normal's fit by its definition (the one-standard-error rule's risk on the slopes at
    # p, without the rule: the least of sum over zx and zy of max(b^2 - v_b, 0) + v, each
    # slope's squared predicted bias less that bias's own noise variance), on curves whose
    # planes are 18 deg and 12 deg apart (the slopes across them poorly determined: zx's and
    # zy's bias noise variances differ) where the slope risks' order depends on it: adding
    # the bias's noise variance instead, or subtracting zy's from zx's squared bias too,
    # would take another candidate (checked below, so that the scene keeps telling them
    # apart). Candidates, variances and biases written out with np.linalg.lstsq and pinv
    # (_candidates_by_definition; their own test checks them against _choose's); the
    # slopes, their variances and biases passed to _result those of that candidate (1e-6,
    # 1e-5 relative).
    curves, p, _ = _noisy_scene(index, noise, azimuths=azimuths)
    fit, calls = _spied_choice(monkeypatch, curves, p)
    (lay, _, _, degree, half_window, _), _, _ = calls["_choose"][0]
    (design, target, _, _), _, _ = calls["_windows"][0]
    sigma2, tau = calls["_noise"][0][2]
    radii = lay.rho / (2.0**0.5) ** np.arange(6)
    want = _candidates_by_definition(lay, design, target, sigma2 * tau, (2, 4, 6), radii, lay.max_degree(spare=0))
    bias = np.array([c["bias"][2:] for c in want])
    bias_var = np.array([c["bias_var"][2:] for c in want])
    var = np.array([c["var"][2:] for c in want])
    slope_risk = (np.maximum(bias**2 - bias_var, 0.0) + var).sum(axis=1)
    j = int(np.argmin(slope_risk))
    assert sorted(slope_risk)[1] > 1.25 * slope_risk[j]  # (far from a tie)
    # the alternatives the scene tells apart, each taking another candidate by a margin
    added = (bias**2 + bias_var + var).sum(axis=1)
    zy_for_both = (np.maximum(bias**2 - bias_var[:, 1:], 0.0) + var).sum(axis=1)
    for other in (added, zy_for_both):
        k = int(np.argmin(other))
        assert k != j and other[j] > 1.2 * other[k]
    slopes, slope_var, slope_bias = calls["_result"][0][0][9]
    np.testing.assert_allclose(slopes, want[j]["coef"][1:3] / lay.rho, rtol=1e-6, atol=0)
    np.testing.assert_allclose(slope_var, want[j]["var"][2:], rtol=1e-6, atol=0)
    np.testing.assert_allclose(slope_bias, want[j]["bias"][2:], rtol=1e-5, atol=0)
    np.testing.assert_allclose(fit.normal, lay.normal_of(np.r_[0.0, want[j]["coef"][1:3]]), rtol=0, atol=1e-6)


@pytest.mark.parametrize("degree", [None, 4])
def test_short_curves_choose_up_to_their_top_degree_with_pilots_and_noise_fits_of_no_spare(monkeypatch, degree):
    # Curves of 7, 8 and 9 points (24 in all) of the torus, noised (0.01 mm): the points determine degree
    # 4 with the windows' two points to spare (7 - 1 - 2), its pilot needs none (degree 6:
    # 7 - 1); the noise is read from the highest degree whose parameters are at most half the
    # points (degree 4: 12 of 24, exactly half) and two degrees fewer (2). So the automatic
    # choice's candidates are degrees 2 and 4 (every one of DEGREES up to that top, 4
    # included) on all points, forced degree 4's only that one; each candidate's risk,
    # standard error and variance its definition's with degree 4's bias predicted by the
    # degree-6 pilot (1e-6 relative, abs=0); the noise from the residuals of degrees 4 and 2
    # and of the highest degree fitted (6, the pilot's: the short curves' bound), each
    # target - design b by np.linalg.lstsq over all points (1e-9 of the largest); no
    # extrapolated candidate (degree 6 is above the top).
    _, surface, p, _, kmax, az, tilts, _ = list(scenes(4, seed=3))[1]
    half = half_length(kmax)
    rng = np.random.default_rng(5)
    curves = [analytic.exact_curves(surface, p, az, tilts, half, n)[i] for i, n in enumerate((7, 8, 9))]
    curves = [c.with_points(c.points + rng.normal(0.0, 0.01, c.points.shape)) for c in curves]
    fit, calls = _spied_choice(monkeypatch, curves, p, degree=degree)
    lay = calls["_choose"][0][0][0]
    assert (len(lay.z), lay.max_degree(), lay.max_degree(spare=0)) == (24, 4, 6)
    (design, target, _, _), _, _ = calls["_windows"][0]
    (_, _, _, resid, noise_degree, _), _, (sigma2, tau) = calls["_noise"][0]
    assert noise_degree == 4 and lay.n_params(4) == 12
    assert sorted(resid) == [2, 4, 6]
    for d, got in resid.items():
        q = lay.n_params(d)
        want_resid = target - design[:, :q] @ np.linalg.lstsq(design[:, :q], target, rcond=None)[0]
        np.testing.assert_allclose(got, want_resid, rtol=0, atol=1e-9 * np.abs(want_resid).max())
    degrees = (2, 4) if degree is None else (4,)
    want = _candidates_by_definition(lay, design, target, sigma2 * tau, degrees, lay.rho / (2.0**0.5) ** np.arange(6),
                                     6)
    made = calls["_Candidate"]
    assert [(c.degree, c.window) for c in made] == [(c["degree"], c["window"]) for c in want] == [
        (d, 0) for d in degrees]
    for got, c in zip(made, want):
        assert got.risk == pytest.approx(c["risk"], rel=1e-6, abs=0)
        assert got.risk_se == pytest.approx(c["risk_se"], rel=1e-6, abs=0)
        assert got.variance == pytest.approx(c["variance"], rel=1e-6, abs=0)
    assert [call[2] for call in calls["_extrapolated"]] == ([None] if degree is None else [])
    assert fit.n_used == 24 and fit.degree in degrees


def test_the_windows_noise_bound_is_offered_to_the_noise_only_where_asked(monkeypatch):
    # _choose's window_noise: True (no curve strays) offers _noise the windows' bound
    # (_window_noise of its windows' factors, far below the local fits' variance on exact
    # data); False (the plain fit beside straying curves) offers none: windowed() is inf.
    lay, runs, local, _, _, _ = _spied_exact_torus(monkeypatch, "_choose")["_choose"][0]
    seen = []
    real = joint._noise
    monkeypatch.setattr(joint, "_noise", lambda *args: seen.append(args) or real(*args))
    joint._choose(lay, runs, local, None, None, True)
    joint._choose(lay, runs, local, None, None, False)
    (_, _, _, _, _, bound), (_, _, _, _, _, none) = seen
    window = bound()
    assert window < 1e-4 * float(np.mean(np.max(local, axis=1) ** 2))
    assert none() == math.inf


def test_curves_that_determine_no_degree_leave_no_candidate_and_are_refused(monkeypatch):
    # _choose on curves of 4 points each (joint_fit refuses them first: degree 2 needs 5 per
    # curve, its 3 points and WINDOW_SPARE_POINTS): the points determine no degree
    # (max_degree 1), no automatic degree has a window, the extrapolated degree 2 is above
    # that top, so there is no candidate, refused by _choose itself (matched whole).
    from types import SimpleNamespace

    lay, runs, _, _, _, _ = _spied_exact_torus(monkeypatch, "_noise", points=17)["_noise"][0]
    points = [lay.points[a:b][:4] for a, b in zip([0, *lay.ends[:-1]], lay.ends)]
    short = joint._Layout(points, [SimpleNamespace(plane_normal=n) for n in lay.plane_normals], lay.normal,
                          np.array([], dtype=int))
    assert (len(short.z), short.max_degree()) == (12, 1)
    short_runs = tuple(replace(run, s=run.s[:4], w=run.w[:4]) for run in runs)
    with pytest.raises(ValueError, match=r"^no degree and window of the joint fit hold enough points of every "
                                         r"curve$"):
        joint._choose(short, short_runs, np.full((3, 2), 1e-3), None, None, True)
