"""Three-curve estimator against exact geometry: accuracy, invariances, extremes, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit import DataCurve, DegenerateSampling, analytic, estimate_curvature
from toolkit.estimate import (
    ESTIMATORS,
    CurvatureEstimate,
    _propagate,
    _slide_into_plane,
    _solve_thesis,
    check_planes,
)
from toolkit.geometry import orthonormal_basis, rotation_about, sampling_planes

AZ = (0.0, 60.0, 120.0)
TILTS = (0.0, 12.0, -20.0)


def curves_on(surface, p, half=None, n=41, az=AZ, tilts=TILTS, approach=None):
    exact = analytic.exact_curvature(surface, np.asarray(p, float)[None])
    kmax = max(abs(exact.k1[0]), abs(exact.k2[0]))
    if half is None:
        half = min(15.0, 0.35 / kmax) if kmax > 0 else 15.0
    return analytic.exact_curves(surface, p, az, tilts, half, n, approach=approach), exact


def assert_matches(est, exact, rtol, normal_deg=1e-3, directions=True):
    kmax = max(abs(exact.k1[0]), abs(exact.k2[0]))
    assert abs(est.k1 - exact.k1[0]) <= rtol * kmax
    assert abs(est.k2 - exact.k2[0]) <= rtol * kmax
    angle = np.degrees(np.arccos(np.clip(est.normal @ exact.normal[0], -1, 1)))
    assert angle <= normal_deg
    np.testing.assert_allclose(np.cross(est.d1, est.d2), est.normal, atol=1e-12)
    if directions:
        assert abs(est.d1 @ exact.d1[0]) == pytest.approx(1.0, abs=1e-6)


SHAPES = {
    "ellipsoid": (analytic.Ellipsoid(30.0, 40.0, 50.0), None),
    "torus outer": (analytic.Torus(40.0, 10.0), [48.0, 0.0, 6.0]),
    "torus inner": (analytic.Torus(40.0, 10.0), [31.0, 0.0, -4.35889894354]),
    "cylinder": (analytic.Cylinder(20.0), [20.0, 0.0, 3.0]),
    "hyperbolic paraboloid": (analytic.PolynomialGraph({(2, 0): 0.015, (0, 2): -0.01}), [0, 0, 0]),
    "quartic Monge": (
        analytic.PolynomialGraph({(2, 0): -0.02, (0, 2): 0.01, (3, 0): 2e-4, (1, 2): -1e-4,
                                  (4, 0): 1e-5, (2, 2): -2e-5, (0, 4): 1e-5}),
        [0, 0, 0],
    ),
}


@pytest.mark.parametrize("estimator", ["per-curve", "joint"])
@pytest.mark.parametrize("name", SHAPES)
def test_exact_surfaces(name, estimator):
    # Measured relative errors: per curve 2.8e-10 to 1.9e-6; the default joint fit 4e-8 to
    # 1.0e-6 (ellipsoid 1.0e-6, tori 1.1e-7 and 1.8e-7, cylinder 3.9e-8, hyperbolic paraboloid
    # 5.8e-9, quartic 5.0e-8), asserted ten times tighter than the per-curve 1e-4.
    surface, p = SHAPES[name]
    if p is None:
        p = analytic.project_to_surface(surface, np.array([[12.0, -9.0, 45.0]]))[0]
    else:
        p = analytic.project_to_surface(surface, np.array([p], float))[0]
    curves, exact = curves_on(surface, p)
    est = estimate_curvature(curves, p, estimator=estimator)
    assert not est.umbilic and est.estimator == estimator
    if estimator == "per-curve":
        assert_matches(est, exact, rtol=1e-4)
        assert len(est.curve_fits) == 3 and all(f.degree >= 3 for f in est.curve_fits)
    else:
        assert (est.method, est.curve_fits) == ("joint", ())
        assert_matches(est, exact, rtol=1e-5)
        # exact data: the noise the residuals show is rounding and the model's truncation, and
        # the fit takes a degree above the quadratic (measured: 6 on all six)
        assert est.joint.degree >= 4 and est.joint.noise_std < 1e-6


def test_convex_point_has_negative_curvatures_and_outward_normal():
    curves, exact = curves_on(analytic.Sphere(10.0), [0, 0, 10.0])
    est = estimate_curvature(curves, [0, 0, 10.0])
    assert est.k1 == pytest.approx(-0.1, rel=1e-5) and est.k2 == pytest.approx(-0.1, rel=1e-5)
    np.testing.assert_allclose(est.normal, [0, 0, 1], atol=1e-6)
    assert est.umbilic and any("umbilic" in n for n in est.notes)


def test_linear_and_thesis_closed_form_agree():
    surface, p = analytic.Torus(40.0, 10.0), np.array([31.0, 0.0, -4.35889894354])
    p = analytic.project_to_surface(surface, p[None])[0]
    curves, _ = curves_on(surface, p)
    lin = estimate_curvature(curves, p, method="linear", estimator="per-curve")
    thesis = estimate_curvature(curves, p, method="thesis", estimator="per-curve")
    auto = estimate_curvature(curves, p, estimator="per-curve")
    assert (lin.method, thesis.method) == ("linear", "thesis")
    assert thesis.k1 == pytest.approx(lin.k1, rel=1e-9)
    assert thesis.k2 == pytest.approx(lin.k2, rel=1e-9)
    assert abs(thesis.d1 @ lin.d1) == pytest.approx(1.0, abs=1e-9)
    assert auto.condition <= min(lin.condition, thesis.condition) * (1 + 1e-9)


def test_more_than_three_curves_least_squares():
    surface = analytic.Ellipsoid(30.0, 40.0, 50.0)
    p = analytic.project_to_surface(surface, np.array([[12.0, -9.0, 45.0]]))[0]
    curves, exact = curves_on(surface, p, az=(0, 30, 60, 90, 120, 150), tilts=(0, 5, 10, -5, -10, 15))
    est = estimate_curvature(curves, p, estimator="per-curve")
    assert est.method == "linear"
    assert_matches(est, exact, rtol=1e-4)
    with pytest.raises(ValueError, match="exactly 3 curves"):
        estimate_curvature(curves, p, method="thesis", estimator="per-curve")


def test_more_than_three_curves_joint():
    # The default fits all six curves' points at once: measured relative error 8.3e-7 (the
    # per-curve estimate's 1.6e-6), normal 1.5e-5 deg off.
    surface = analytic.Ellipsoid(30.0, 40.0, 50.0)
    p = analytic.project_to_surface(surface, np.array([[12.0, -9.0, 45.0]]))[0]
    curves, exact = curves_on(surface, p, az=(0, 30, 60, 90, 120, 150), tilts=(0, 5, 10, -5, -10, 15))
    est = estimate_curvature(curves, p)
    assert est.method == "joint" and len(est.normal_curvatures) == 6 and len(est.joint.runs) == 6
    assert_matches(est, exact, rtol=1e-5)


def test_noisy_round_trip():
    rng = np.random.default_rng(42)
    surface = analytic.Ellipsoid(30.0, 40.0, 50.0)
    p = analytic.project_to_surface(surface, np.array([[12.0, -9.0, 45.0]]))[0]
    curves, exact = curves_on(surface, p, n=101)
    errs = []
    for _ in range(10):
        noisy = [c.with_points(c.points + rng.normal(0, 0.01, c.points.shape)) for c in curves]
        est = estimate_curvature(noisy, p)
        kmax = max(abs(exact.k1[0]), abs(exact.k2[0]))
        errs.append(max(abs(est.k1 - exact.k1[0]), abs(est.k2 - exact.k2[0])) / kmax)
        assert est.k1_std > 0 and est.k2_std > 0
    assert np.percentile(errs, 90) <= 0.05


# --- invariances (hypothesis) -------------------------------------------------------------

BASE_SURFACE = analytic.Ellipsoid(25.0, 35.0, 45.0)
BASE_P = analytic.project_to_surface(BASE_SURFACE, np.array([[8.0, 6.0, 40.0]]))[0]
BASE_CURVES, _ = curves_on(BASE_SURFACE, BASE_P)
BASE_EST = estimate_curvature(BASE_CURVES, BASE_P)


def moved(curves, rot, t, scale=1.0):
    return [
        DataCurve(scale * (c.points @ rot.T) + t, rot @ c.plane_normal, rot @ c.approach, c.name)
        for c in curves
    ]


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    offset=st.floats(-1e5, 1e5, allow_nan=False),
)
def test_rigid_motion_invariance(seed, offset):
    rot = analytic.random_rotation(np.random.default_rng(seed))
    t = np.full(3, offset)
    est = estimate_curvature(moved(BASE_CURVES, rot, t), rot @ BASE_P + t)
    assert est.k1 == pytest.approx(BASE_EST.k1, rel=1e-6)
    assert est.k2 == pytest.approx(BASE_EST.k2, rel=1e-6)
    np.testing.assert_allclose(est.normal, rot @ BASE_EST.normal, atol=1e-7)
    assert abs(est.d1 @ (rot @ BASE_EST.d1)) == pytest.approx(1.0, abs=1e-7)


@settings(max_examples=15, deadline=None)
@given(exponent=st.integers(-3, 3))
def test_exact_scaling(exponent):
    # Curves given in units 10^e mm: curvatures scale by 10^-e (e.g. mm vs m: e = 3).
    scale = 10.0**exponent
    est = estimate_curvature(moved(BASE_CURVES, np.eye(3), 0.0, scale), scale * BASE_P)
    assert est.k1 * scale == pytest.approx(BASE_EST.k1, rel=1e-6)
    assert est.k2 * scale == pytest.approx(BASE_EST.k2, rel=1e-6)
    np.testing.assert_allclose(est.normal, BASE_EST.normal, atol=1e-7)


# --- extremes: accurate or a clear error ---------------------------------------------------


@pytest.mark.parametrize("radius", [0.1, 1.0, 100.0, 1e4])
def test_curvature_radius_range(radius):
    surface = analytic.Ellipsoid(radius, 1.3 * radius, 1.7 * radius)
    p = analytic.project_to_surface(surface, radius * np.array([[0.3, 0.2, 1.5]]))[0]
    curves, exact = curves_on(surface, p)
    assert_matches(estimate_curvature(curves, p), exact, rtol=1e-4)


def test_near_flat_is_accurate_in_absolute_terms():
    surface = analytic.PolynomialGraph({(2, 0): 4e-7, (0, 2): -2e-7})  # |k| < 1e-6 1/mm
    curves, exact = curves_on(surface, [0, 0, 0], half=15.0)
    est = estimate_curvature(curves, [0, 0, 0])
    assert abs(est.k1 - 8e-7) < 1e-10 and abs(est.k2 + 4e-7) < 1e-10
    assert abs(est.d1 @ [1, 0, 0]) == pytest.approx(1.0, abs=1e-4)


def test_plane_is_flat_and_umbilic():
    surface = analytic.PolynomialGraph({})
    curves, _ = curves_on(surface, [0, 0, 0], half=15.0)
    est = estimate_curvature(curves, [0, 0, 0])
    assert abs(est.k1) < 1e-12 and abs(est.k2) < 1e-12
    assert est.umbilic


TILTS = [12.0, -8.0, 15.0]
#: The planes tilted the other way: another layout, not the scene's mirror image (the
#: ellipsoid and the stray are not symmetric about any plane through p).
TILTS_REVERSED = [-12.0, 8.0, -15.0]


def straying_scene(stray, tilts=TILTS):
    """Exact contacts on an ellipsoid of a probe straying smoothly from each sampling plane
    by up to ``stray`` mm (41 points over +-8 mm): ``(surface, p, exact, curves)``."""
    surface = analytic.Ellipsoid(30.0, 45.0, 60.0)
    p = analytic.project_to_surface(surface, np.array([[10.0, 12.0, 60.0]]))[0]
    exact = analytic.exact_curvature(surface, p[None])
    normals, _, approaches = sampling_planes(-exact.normal[0], [10.0, 70.0, 130.0], tilts)
    curves = []
    for i, (n, a) in enumerate(zip(normals, approaches)):
        s = np.linspace(-8.0, 8.0, 41)
        off_plane = stray * np.sin(s / 2.0 + i)
        track = p + np.outer(s, np.cross(n, a)) + np.outer(off_plane, n)
        curves.append(DataCurve(analytic.project_to_surface(surface, track, direction=a), n, a))
    return surface, p, exact, curves


def _errors(est, exact) -> tuple[float, float]:
    """Relative error over |k2| (the larger curvature here), and the larger error in
    reported standard errors."""
    error = max(abs(est.k1 - exact.k1[0]), abs(est.k2 - exact.k2[0])) / abs(exact.k2[0])
    return error, max(abs(est.k1 - exact.k1[0]) / est.k1_std, abs(est.k2 - exact.k2[0]) / est.k2_std)


@pytest.mark.parametrize("tilts", [TILTS, TILTS_REVERSED], ids=["tilts", "reversed"])
@pytest.mark.parametrize("stray, old_error, bound", [(0.05, 0.034, 6e-4), (0.2, 0.168, 1e-2)])
def test_contacts_that_stray_from_their_planes_slide_back_along_the_surface(stray, old_error, bound, tilts):
    # Exact contacts of a probe straying smoothly from its sampling plane (by up to ``stray``
    # mm): projected straight into the plane, they left the curvatures off by ``old_error``.
    # Slid back along the estimated surface to second order, measured: 2.8e-4 (tilts) and
    # 1.7e-4 (reversed) at 0.05 mm, 4.7e-3 and 2.6e-3 at 0.2 mm, each within 0.45 of its
    # reported error. (The move's first-order part alone left 7.3e-4 and 6.8e-4 at 0.05 mm,
    # and the reported error then counted only the last pass's change: 1.8 and 8.0 reported
    # errors on the two layouts.)
    surface, p, exact, curves = straying_scene(stray, tilts)
    est = estimate_curvature(curves, p, estimator="per-curve")
    error, z = _errors(est, exact)
    assert error < bound < old_error / 8
    assert z < 1.0, f"an error of {z:.2f} reported standard errors"
    assert "slid into them along the estimated surface (curve 0, curve 1, curve 2)" in est.notes[-1]
    # In their planes, nothing slides.
    assert not any("slid" in note for note in estimate_curvature(
        analytic.exact_curves(surface, p, [10.0, 70.0, 130.0], tilts, 8.0, 41), p,
        estimator="per-curve").notes)


@pytest.mark.parametrize("tilts", [TILTS, TILTS_REVERSED], ids=["tilts", "reversed"])
@pytest.mark.parametrize("stray, bound", [(0.05, 2.5e-3), (0.2, 4e-3)])
def test_contacts_that_stray_from_their_planes_joint(stray, bound, tilts):
    # The default fits the contacts where they are (each curve's terms across its line, no
    # slide): measured relative errors 6.8e-4 (tilts) and 1.2e-3 (reversed) at 0.05 mm, 5.8e-4
    # and 1.8e-3 at 0.2 mm, the largest 1.0 of its reported error. Within the verdict rule's
    # 3 reported errors.
    surface, p, exact, curves = straying_scene(stray, tilts)
    est = estimate_curvature(curves, p)
    error, z = _errors(est, exact)
    assert error < bound
    assert z < 3.0, f"an error of {z:.2f} reported standard errors"
    assert est.estimator == "joint" and not any("slid" in note for note in est.notes)


@pytest.mark.parametrize("estimator", ESTIMATORS)
@pytest.mark.parametrize("stray", [0.0, 0.05])
def test_a_mirror_image_gives_the_same_estimate(estimator, stray):
    # The scene reflected through a plane (x -> -x: points, plane normals, approaches):
    # curvatures, their reported errors and the normal's angle are a reflection's invariants.
    # Measured: equal to 1e-14 relative for both estimators.
    _, p, _, curves = straying_scene(stray)
    mirror = np.diag([-1.0, 1.0, 1.0])
    reflected = [DataCurve(c.points @ mirror, mirror @ c.plane_normal, mirror @ c.approach) for c in curves]
    est = estimate_curvature(curves, p, estimator=estimator)
    image = estimate_curvature(reflected, mirror @ p, estimator=estimator)
    for name in ("k1", "k2", "k1_std", "k2_std"):
        assert getattr(image, name) == pytest.approx(getattr(est, name), rel=1e-9, abs=1e-15), name
    np.testing.assert_allclose(image.normal, mirror @ est.normal, atol=1e-12)
    assert abs(image.d1 @ (mirror @ est.d1)) == pytest.approx(1.0, abs=1e-9)


def two_degrees_off_scenes():
    """Exact sections whose stated plane normals are off by 2 deg (a rig's imperfect plane),
    8 random scenes (seed 0): ``(exact, kmax, curves, p)`` each."""
    rng = np.random.default_rng(0)
    for t in range(8):
        surface, p = analytic.random_case(rng, analytic.FAMILIES[t % 4])
        exact = analytic.exact_curvature(surface, p[None])
        kmax = max(abs(exact.k1[0]), abs(exact.k2[0]))
        curves = []
        for c in analytic.exact_curves(surface, p, rng.uniform(0, 180) + np.array([0.0, 60.0, 120.0]),
                                       rng.uniform(-20, 20, 3), min(15.0, 0.35 / kmax), 41):
            axis = np.cross(c.plane_normal, rng.normal(size=3))
            curves.append(DataCurve(c.points, rotation_about(axis / np.linalg.norm(axis), np.radians(2.0)) @ c.plane_normal,
                                    c.approach))
        yield exact, kmax, curves, p


def test_plane_normals_two_degrees_off():
    # Exact sections whose stated plane normals are off by 2 deg (a rig's imperfect plane):
    # the contacts lie up to 0.035 * s off the stated planes. Projected straight into them,
    # the curvatures were off by a median 1.2% (p90 2.9%, 100 scenes); slid, 0.06% (p90 0.1%).
    for exact, kmax, curves, p in two_degrees_off_scenes():
        est = estimate_curvature(curves, p, estimator="per-curve")
        assert max(abs(est.k1 - exact.k1[0]), abs(est.k2 - exact.k2[0])) < 3e-3 * kmax


def test_plane_normals_two_degrees_off_joint_within_its_reported_error():
    # ... and within twice its reported k1_std, k2_std (noise shown 1e-9 to 9e-8 mm: rounding
    # and truncation of the exact sections).
    for exact, kmax, curves, p in two_degrees_off_scenes():
        est = estimate_curvature(curves, p)
        assert max(abs(est.k1 - exact.k1[0]) / est.k1_std, abs(est.k2 - exact.k2[0]) / est.k2_std) < 2.0


def test_plane_normals_two_degrees_off_joint():
    # The default fits the contacts where they are, each order's term across a straying
    # curve's line included: measured relative errors 2.7e-10 to 2.4e-8 (the per-curve
    # estimate's up to 1.1e-3 after sliding), asserted at 1e-6 (the per-curve test's 3e-3).
    for exact, kmax, curves, p in two_degrees_off_scenes():
        est = estimate_curvature(curves, p)
        assert max(abs(est.k1 - exact.k1[0]), abs(est.k2 - exact.k2[0])) < 1e-6 * kmax


def test_offset_by_a_million_mm():
    t = np.array([1e6, -1e6, 1e6])
    surface = analytic.Posed(analytic.Ellipsoid(30.0, 40.0, 50.0), np.eye(3), t)
    p = analytic.project_to_surface(surface, np.array([[12.0, -9.0, 45.0]]) + t)[0]
    curves, exact = curves_on(surface, p)
    assert_matches(estimate_curvature(curves, p), exact, rtol=1e-3, normal_deg=0.01)


def test_nearly_coincident_planes_raise_degenerate_sampling():
    surface = analytic.Ellipsoid(30.0, 40.0, 50.0)
    p = np.array([0.0, 0.0, 50.0])
    curves, _ = curves_on(surface, p, az=(0.0, 60.0, 61.0), tilts=None)
    with pytest.raises(DegenerateSampling, match="curve 1 and curve 2 .* apart") as err:
        estimate_curvature(curves, p)
    assert isinstance(err.value, ValueError)
    assert "rotate the sampling plane of curve 2" in str(err.value)


def test_plane_far_from_normal_plane_raises():
    surface = analytic.Sphere(30.0)
    p = np.array([0.0, 0.0, 30.0])
    # The third plane is tilted 80 deg: it meets the surface almost tangentially.
    curves = analytic.exact_curves(surface, p, (0, 60, 120), (0, 0, 80), 0.5, 41)
    with pytest.raises(DegenerateSampling, match="curve 2: its sampling plane is 80.0 deg from the normal plane"):
        estimate_curvature(curves, p)


def test_input_errors():
    curves, _ = curves_on(analytic.Sphere(10.0), [0, 0, 10.0])
    with pytest.raises(ValueError, match="at least 3 data curves"):
        estimate_curvature(curves[:2], [0, 0, 10.0])
    with pytest.raises(ValueError, match="reference contains NaN"):
        estimate_curvature(curves, [0, np.nan, 10.0])
    with pytest.raises(ValueError, match="curve 1 is a ndarray"):
        estimate_curvature([curves[0], curves[1].points, curves[2]], [0, 0, 10.0])
    with pytest.raises(ValueError, match="method"):
        estimate_curvature(curves, [0, 0, 10.0], method="best")
    short = [curves[0], curves[1], curves[2].with_points(curves[2].points[:3])]
    with pytest.raises(ValueError, match="curve 2: 3 points"):
        estimate_curvature(short, [0, 0, 10.0])


def test_frame_transforms_round_trip():
    est = BASE_EST
    pts = np.random.default_rng(0).normal(size=(5, 3)) * 10
    np.testing.assert_allclose(est.to_world(est.to_frame(pts)), pts, atol=1e-12)
    np.testing.assert_allclose(est.frame[:3, :3].T @ est.frame[:3, :3], np.eye(3), atol=1e-12)
    assert est.gaussian == pytest.approx(est.k1 * est.k2)


def test_five_point_curves_are_accurate_within_their_reported_error():
    surface = analytic.Ellipsoid(30.0, 40.0, 50.0)
    p = analytic.project_to_surface(surface, np.array([[12.0, -9.0, 45.0]]))[0]
    curves, exact = curves_on(surface, p, half=3.0, n=5)
    est = estimate_curvature(curves, p)
    assert abs(est.k1 - exact.k1[0]) <= 3 * est.k1_std + 1e-12
    assert abs(est.k2 - exact.k2[0]) <= 3 * est.k2_std + 1e-12
    assert max(est.k1_std, est.k2_std) < 0.05 * abs(exact.k2[0])


# --- the reported errors, read back ------------------------------------------------------

#: Planes tilted 25 deg (Meusnier's cos theta is 0.91 there) whose layout makes k2's error
#: 3.7 times k1's on this ellipsoid: a swap of the two, or a normal curvature's error not
#: scaled back by cos theta (10% here), shows.
UNEQUAL_LAYOUT = ([10.0, 40.0, 130.0], [25.0, 25.0, -25.0])


def _unequal_scene():
    surface = analytic.Ellipsoid(30.0, 45.0, 60.0)
    p = analytic.project_to_surface(surface, np.array([[10.0, 12.0, 60.0]]))[0]
    curves = [c.with_name(f"curve {i}") for i, c in
              enumerate(analytic.exact_curves(surface, p, *UNEQUAL_LAYOUT, 8.0, 41))]
    return p, analytic.exact_curvature(surface, p[None]), curves


def test_per_curve_errors_propagate_to_k1_and_k2():
    # The curves' curvatures drawn about their exact fits with known standard errors (1, 3
    # and 2 e-4 1/mm; tangents exact): the spread of k1 and k2 over 2000 draws against what
    # the estimate reports for each. Measured: reported / observed 0.99 (k1) and 1.003 (k2);
    # the observed spread is known to about 1.6% (2000 draws).
    from dataclasses import replace

    from toolkit.curves import fit_curve
    from toolkit.estimate import _combine

    p, _, curves = _unequal_scene()
    sigma = np.array([1e-4, 3e-4, 2e-4])
    fits = [replace(fit_curve(c, p), curvature_std=s, tangent_std=0.0) for c, s in zip(curves, sigma)]
    method = "linear"  # the thesis form propagates through the same linear map
    est = _combine(curves, fits, p, method, ())
    rng = np.random.default_rng(0)
    ks = np.array([(e.k1, e.k2) for e in (
        _combine(curves, [replace(f, curvature=f.curvature + rng.normal(0.0, s)) for f, s in zip(fits, sigma)],
                 p, method, ()) for _ in range(2000))])
    observed = ks.std(axis=0)
    assert observed[1] > 3 * observed[0]  # the layout tells k1's error from k2's
    assert est.k1_std / observed[0] == pytest.approx(1.0, abs=0.05)
    assert est.k2_std / observed[1] == pytest.approx(1.0, abs=0.05)


def test_default_errors_are_k1s_and_k2s_own():
    # 100 noisy draws (0.01 mm): the root mean square of the reported k1_std and k2_std
    # against the RMS errors. Measured (200 draws): errors 2.5e-4 and 7.1e-4, reported 3.8e-4
    # and 7.9e-4; ratio k1/k2 0.35 observed, 0.48 reported (a swap would report 2.1).
    p, exact, curves = _unequal_scene()
    rng = np.random.default_rng(1)
    errors, reported = [], []
    for _ in range(100):
        est = estimate_curvature([c.with_points(c.points + rng.normal(0.0, 0.01, c.points.shape)) for c in curves], p)
        errors.append((est.k1 - exact.k1[0], est.k2 - exact.k2[0]))
        reported.append((est.k1_std, est.k2_std))
    rms_error = np.sqrt(np.mean(np.square(errors), axis=0))
    rms_reported = np.sqrt(np.mean(np.square(reported), axis=0))
    assert 0.7 < rms_reported[0] / rms_error[0] < 2.0 and 0.7 < rms_reported[1] / rms_error[1] < 2.0
    observed, claimed = rms_error[0] / rms_error[1], rms_reported[0] / rms_reported[1]
    assert 1 / 1.6 < claimed / observed < 1.6, f"k1/k2 error ratio {observed:.2f} observed, {claimed:.2f} reported"


# --- check_planes: the degeneracy checks on planes before anything is touched --------------


def planes_about(normal, psi_deg, tau_deg, reversed_=()):
    """Sampling planes whose tangent lines lie at ``psi_deg`` in the tangent plane of
    ``normal`` (from ``orthonormal_basis``' first axis), each tilted by ``tau_deg`` about its
    tangent, with in-plane approaches against the normal (those in ``reversed_`` turned
    round): ``(plane_normals, approaches)``."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    e1, e2 = orthonormal_basis(n)
    pns, apps = [], []
    for i, (psi, tau) in enumerate(zip(np.radians(psi_deg), np.radians(tau_deg))):
        t = np.cos(psi) * e1 + np.sin(psi) * e2
        u = np.cross(n, t)  # the normal of the normal plane through t
        pns.append(np.cos(tau) * u + np.sin(tau) * n)
        a = -(np.cos(tau) * n - np.sin(tau) * u)  # in the plane, perpendicular to t, inwards
        apps.append(-a if i in reversed_ else a)
    return np.array(pns), np.array(apps)


def euler_condition(phi):
    """2-norm condition of Euler's design matrix, from the eigenvalues of its Gram matrix."""
    d = np.column_stack([np.ones_like(phi), np.cos(2 * phi), np.sin(2 * phi)])
    lam = np.linalg.eigvalsh(d.T @ d)
    return float(np.sqrt(lam[-1] / lam[0]))


def test_check_planes_returns_the_condition_of_eulers_design():
    # Evenly spread tangents: sqrt(2), the least (documented); planes tilted up to 30 deg,
    # their normals and the surface normal not of unit length, given as lists.
    normal = [0.6, -0.4, 1.8]
    pn, app = planes_about(normal, [10.0, 70.0, 130.0], [0.0, 20.0, -30.0])
    scaled = (pn * np.array([[1.0], [3.0], [0.5]])).tolist()
    cond = check_planes(["a", "b", "c"], scaled, app.tolist(), normal)
    assert isinstance(cond, float) and cond == pytest.approx(np.sqrt(2.0), rel=1e-12)
    # Uneven: the condition of the tangents' own design matrix (a Gram matrix's eigenvalues).
    psi = np.array([25.0, 65.0, 125.0, 175.0])
    pn, app = planes_about(normal, psi, [5.0, -10.0, 40.0, 0.0])
    cond = check_planes(["a", "b", "c", "d"], pn, app, normal)
    assert cond == pytest.approx(euler_condition(np.radians(psi - psi[0])), rel=1e-9)
    assert cond > 1.5  # not the even spread's (1.414)
    # whole-number input
    cond = check_planes(["x", "y", "z"], [[0, 1, 0], [-1, 1, 0], [1, 1, 0]], [[0, 0, -1]] * 3, [0, 0, 1])
    assert cond == pytest.approx(euler_condition(np.radians([0.0, 45.0, 135.0])), rel=1e-12)


def test_check_planes_refuses_a_tilted_plane_by_its_signed_tilt():
    normal = [0.0, 0.0, 1.0]
    names = ["north", "east", "west"]
    # 74.9 deg passes, 75.1 deg does not (limit 75 deg).
    pn, app = planes_about(normal, [0.0, 60.0, 120.0], [0.0, 74.9, 0.0])
    assert check_planes(names, pn, app, normal) == pytest.approx(np.sqrt(2.0), rel=1e-12)
    pn, app = planes_about(normal, [0.0, 60.0, 120.0], [0.0, 10.0, -75.1])
    with pytest.raises(DegenerateSampling) as err:
        check_planes(names, pn, app, normal)
    assert str(err.value) == (
        "west: its sampling plane is 75.1 deg from the normal plane through its tangent (limit 75 deg): "
        "Meusnier's cos(theta) would amplify its curvature error; tilt that plane towards the surface normal")
    # Tilted 10 deg, but approached from the outward side: 170 deg, and the hint.
    pn, app = planes_about(normal, [0.0, 60.0, 120.0], [0.0, 10.0, 0.0], reversed_=(1,))
    with pytest.raises(DegenerateSampling) as err:
        check_planes(names, pn, app, normal)
    assert str(err.value) == (
        "east: its sampling plane is 170.0 deg from the normal plane through its tangent (limit 75 deg): "
        "Meusnier's cos(theta) would amplify its curvature error; tilt that plane towards the surface normal"
        " (the curve bends away from the outward side: is its approach reversed?)")
    # The tangent plane itself, approached along it: 90 deg (no tangent line at all).
    pn, app = planes_about(normal, [0.0, 60.0, 120.0], [0.0, 0.0, 0.0])
    pn[0], app[0] = [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]
    with pytest.raises(DegenerateSampling, match=r"^north: its sampling plane is 90.0 deg from"):
        check_planes(names, pn, app, normal)


def test_check_planes_names_the_closest_tangent_lines():
    # Lines at 0, 60 and 177 deg: the first and the last are 3 deg apart as lines.
    normal = [0.2, 0.3, -1.0]
    pn, app = planes_about(normal, [0.0, 60.0, 177.0], [0.0, 0.0, 0.0])
    with pytest.raises(DegenerateSampling) as err:
        check_planes(["p0", "p1", "p2"], pn, app, normal)
    assert str(err.value) == (
        "the tangents of p0 and p2 are only 3.00 deg apart as lines in the tangent plane (thesis case (b)): "
        "rotate the sampling plane of p2 about the approach so the tangents are spread about 60 deg apart")
    # Lines at 0, 92 and -90.5 deg: the last two are 182.5 deg apart as directions, 2.5 deg
    # as lines.
    pn, app = planes_about(normal, [0.0, 92.0, -90.5], [0.0, 0.0, 0.0])
    with pytest.raises(DegenerateSampling, match=r"^the tangents of p1 and p2 are only 2.50 deg apart as lines"):
        check_planes(["p0", "p1", "p2"], pn, app, normal)
    # Eight planes in two bundles 90 deg apart: two distinct lines only, the closest 0.5 deg
    # apart; the advice spreads them 180 / 8 = 22.5 deg apart (formatted "22").
    psi = [0.0, 1.0, 2.0, 3.0, 90.0, 91.5, 92.0, 93.0]
    pn, app = planes_about(normal, psi, [0.0] * 8)
    with pytest.raises(DegenerateSampling) as err:
        check_planes([f"q{i}" for i in range(8)], pn, app, normal)
    assert str(err.value).startswith("the tangents of q5 and q6 are only 0.50 deg apart")
    assert str(err.value).endswith("rotate the sampling plane of q6 about the approach so the tangents are "
                                   "spread about 22 deg apart")


def test_check_planes_input_errors():
    pn, app = planes_about([0, 0, 1], [0.0, 60.0, 120.0], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError) as err:
        check_planes(["a", "b"], pn[:2], app[:2], [0, 0, 1])
    assert str(err.value) == ("check_planes: need three or more planes with one approach and one name each, "
                              "got 2 planes, 2 approaches, 2 names")
    with pytest.raises(ValueError, match=r"got 3 planes, 2 approaches, 3 names$"):
        check_planes(["a", "b", "c"], pn, app[:2], [0, 0, 1])
    with pytest.raises(ValueError, match=r"got 3 planes, 3 approaches, 4 names$"):
        check_planes(["a", "b", "c", "d"], pn, app, [0, 0, 1])
    with pytest.raises(ValueError, match=r"got 3 planes, 3 approaches, 2 names$"):
        check_planes(("a", "b"), pn, app, [0, 0, 1])
    with pytest.raises(ValueError, match=r"^normal contains NaN or inf: \[0.0, nan, 1.0\]$"):
        check_planes(["a", "b", "c"], pn, app, [0, np.nan, 1])
    with pytest.raises(ValueError, match=r"^normal must have shape \(3,\), got \(2,\)$"):
        check_planes(["a", "b", "c"], pn, app, [0, 1])


# --- the estimate's other outputs, messages and options -------------------------------------


def test_estimator_and_method_errors_are_exact():
    curves, _ = curves_on(analytic.Sphere(10.0), [0, 0, 10.0])
    with pytest.raises(ValueError) as err:
        estimate_curvature(curves, [0, 0, 10.0], estimator="best")
    assert str(err.value) == "estimator must be one of 'joint', 'per-curve', got 'best'"
    with pytest.raises(ValueError) as err:
        estimate_curvature(curves, [0, 0, 10.0], method="linear")  # the joint fit by default
    assert str(err.value) == ("method='linear' is a step of the per-curve estimator; pass estimator='per-curve' "
                              "with it (the joint fit solves for the principal curvatures directly)")


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_named_curves_keep_their_names(estimator):
    # The third plane tilted 80 deg (as in test_plane_far_from_normal_plane_raises): the
    # message names the curve by its own name; unnamed curves are "curve i".
    surface, p = analytic.Sphere(30.0), np.array([0.0, 0.0, 30.0])
    curves = analytic.exact_curves(surface, p, (0, 60, 120), (0, 0, 80), 0.5, 41)
    named = [c.with_name(n) for c, n in zip(curves, ("north", "east", "west"))]
    with pytest.raises(DegenerateSampling, match=r"^west: its sampling plane is 80.0 deg from the normal plane"):
        estimate_curvature(named, p, estimator=estimator)
    with pytest.raises(DegenerateSampling, match=r"^curve 2: its sampling plane is 80.0 deg"):
        estimate_curvature(curves, p, estimator=estimator)
    good, _ = curves_on(surface, p)
    if estimator == "per-curve":
        est = estimate_curvature([good[0].with_name("north"), good[1], good[2].with_name("west")], p, estimator=estimator)
        assert [f.name for f in est.curve_fits] == ["north", "curve 1", "west"]


def test_per_curve_nearly_coincident_planes_name_the_curves():
    surface = analytic.Ellipsoid(30.0, 40.0, 50.0)
    p = np.array([0.0, 0.0, 50.0])
    curves, _ = curves_on(surface, p, az=(0.0, 60.0, 61.0), tilts=None)
    with pytest.raises(DegenerateSampling, match=r"^the tangents of curve 1 and curve 2 are only 1.00 deg apart"):
        estimate_curvature(curves, p, estimator="per-curve")


def test_forced_degree_and_window_reach_every_fit():
    surface, p = analytic.Sphere(30.0), np.array([0.0, 0.0, 30.0])
    curves, _ = curves_on(surface, p)
    est = estimate_curvature(curves, p, estimator="per-curve", degree=4, half_window=6.0)
    assert [(f.degree, f.half_window) for f in est.curve_fits] == [(4, 6.0)] * 3
    est = estimate_curvature(curves, p, degree=4, half_window=6.0)
    assert (est.joint.degree, est.joint.half_window) == (4, 6.0)
    # and the fits made again after the contacts slid into their planes
    _, p, _, curves = straying_scene(0.05)
    for degree, half_window in ((2, 7.0), (6, 5.0)):
        est = estimate_curvature(curves, p, estimator="per-curve", degree=degree, half_window=half_window)
        assert "slid" in est.notes[-1]
        assert [(f.degree, f.half_window) for f in est.curve_fits] == [(degree, half_window)] * 3


def exact_normal_curvatures(exact, tangents):
    """Euler's formula of the exact surface along each tangent projected into its tangent plane."""
    n, d1, d2 = exact.normal[0], exact.d1[0], exact.d2[0]
    t = tangents - np.outer(tangents @ n, n)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return exact.k1[0] * (t @ d1) ** 2 + exact.k2[0] * (t @ d2) ** 2


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_reported_normal_curvatures_normal_std_and_umbilic_flag(estimator):
    # Tilted planes: Meusnier's cos(theta) (up to 20 deg here) is in each normal curvature.
    surface = analytic.Ellipsoid(30.0, 40.0, 50.0)
    p = analytic.project_to_surface(surface, np.array([[12.0, -9.0, 45.0]]))[0]
    curves, exact = curves_on(surface, p)
    est = estimate_curvature(curves, p, estimator=estimator)
    kmax = max(abs(exact.k1[0]), abs(exact.k2[0]))
    if estimator == "per-curve":
        tangents = np.array([f.tangent for f in est.curve_fits])
        assert est.normal_std == max(f.tangent_std for f in est.curve_fits)
    else:
        tangents = est.joint.tangents
        assert est.normal_std == est.joint.normal_std > 0
    np.testing.assert_allclose(est.normal_curvatures, exact_normal_curvatures(exact, tangents), atol=1e-5 * kmax)
    assert est.umbilic is False and isinstance(est.condition, float)
    # a sphere: umbilic, with the note giving k1 - k2
    curves, _ = curves_on(analytic.Sphere(10.0), [0, 0, 10.0])
    est = estimate_curvature(curves, [0, 0, 10.0], estimator=estimator)
    assert est.umbilic is True
    note = est.notes[-1]
    assert note.startswith(f"umbilic point: k1 - k2 = {est.k1 - est.k2:.3g} 1/mm is within tolerance (")
    assert note.endswith("); d1, d2 are an arbitrary orthonormal pair")
    np.testing.assert_allclose([est.d1 @ est.d1, est.d1 @ est.normal, est.d2 @ est.d2], [1.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(np.cross(est.d1, est.d2), est.normal, atol=1e-12)


def relative_condition(phi, kn):
    """Relative condition number of Euler's formula's ``(k1, k2)`` in the normal curvatures:
    the spectral norm of the analytic Jacobian of ``H +- sqrt(A^2 + B^2)``, times ``max |kn|``
    over ``max(|k1|, |k2|, max |kn|)``."""
    pinv = np.linalg.pinv(np.column_stack([np.ones_like(phi), np.cos(2 * phi), np.sin(2 * phi)]))
    h, a, b = pinv @ kn
    r = np.hypot(a, b)
    dr = (a * pinv[1] + b * pinv[2]) / r
    jac = np.vstack([pinv[0] + dr, pinv[0] - dr])
    scale = np.max(np.abs(kn))
    return float(np.linalg.norm(jac, 2) * scale / max(abs(h) + r, scale))


def tangent_angles(tangents, normal):
    """Angles of the tangents in the tangent plane, from the first one's projection."""
    t = tangents - np.outer(tangents @ normal, normal)
    e1 = t[0] / np.linalg.norm(t[0])
    return np.arctan2(t @ np.cross(normal, e1), t @ e1)


@pytest.mark.parametrize("surface, p, scale", [
    (analytic.Ellipsoid(25.0, 35.0, 45.0), [8.0, 6.0, 40.0], 1.0),
    (analytic.Ellipsoid(25.0, 35.0, 45.0), [8.0, 6.0, 40.0], 1e3),  # curvatures about 3e-5 1/mm
    (analytic.Torus(40.0, 10.0), [31.0, 0.0, -4.35889894354], 1.0),  # hyperbolic
])
def test_reported_condition_is_eulers_relative_condition(surface, p, scale):
    # Against the analytic Jacobian (the code differentiates numerically), for the joint fit,
    # the linear form and the thesis's closed form (the same map for three curves), and six
    # curves by least squares. Uneven tangents, so the condition is not the even spread's.
    if scale != 1.0:
        surface = analytic.Ellipsoid(25.0 * scale, 35.0 * scale, 45.0 * scale)
        p = np.asarray(p) * scale
    p = analytic.project_to_surface(surface, np.array([p], float))[0]
    curves, _ = curves_on(surface, p, az=(0.0, 35.0, 110.0))
    joint = estimate_curvature(curves, p)
    phi = tangent_angles(joint.joint.tangents, joint.normal)
    assert joint.condition == pytest.approx(relative_condition(phi, joint.normal_curvatures), rel=1e-7)
    for method in ("linear", "thesis"):
        est = estimate_curvature(curves, p, estimator="per-curve", method=method)
        phi = tangent_angles(np.array([f.tangent for f in est.curve_fits]), est.normal)
        assert est.method == method
        assert est.condition == pytest.approx(relative_condition(phi, est.normal_curvatures), rel=1e-7)
    six, _ = curves_on(surface, p, az=(0.0, 20.0, 50.0, 90.0, 100.0, 150.0), tilts=(0, 5, 10, -5, -10, 15))
    est = estimate_curvature(six, p, estimator="per-curve")
    phi = tangent_angles(np.array([f.tangent for f in est.curve_fits]), est.normal)
    assert est.condition == pytest.approx(relative_condition(phi, est.normal_curvatures), rel=1e-7)


def test_more_than_three_curves_solve_eulers_formula_by_least_squares():
    # Noisy curves (0.02 mm), six of them: k1 and k2 are the least-squares fit of Euler's
    # formula to the reported normal curvatures at the tangents' angles, and d1 is where that
    # fit is largest (its phase vanishes in a basis starting at d1), to 1e-9.
    rng = np.random.default_rng(3)
    surface = analytic.Ellipsoid(30.0, 40.0, 50.0)
    p = analytic.project_to_surface(surface, np.array([[12.0, -9.0, 45.0]]))[0]
    curves, _ = curves_on(surface, p, az=(0, 30, 60, 90, 120, 150), tilts=(0, 5, 10, -5, -10, 15))
    noisy = [c.with_points(c.points + rng.normal(0.0, 0.02, c.points.shape)) for c in curves]
    for method in ("auto", "linear"):
        est = estimate_curvature(noisy, p, estimator="per-curve", method=method)
        assert est.method == "linear"
        tangents = np.array([f.tangent for f in est.curve_fits])
        t = tangents - np.outer(tangents @ est.normal, est.normal)
        phi = np.arctan2(t @ est.d2, t @ est.d1)  # from d1
        design = np.column_stack([np.ones(6), np.cos(2 * phi), np.sin(2 * phi)])
        (h, a, b), *_ = np.linalg.lstsq(design, est.normal_curvatures, rcond=None)
        assert est.k1 == pytest.approx(h + np.hypot(a, b), abs=1e-9 * abs(est.k2))
        assert est.k2 == pytest.approx(h - np.hypot(a, b), abs=1e-9 * abs(est.k2))
        assert a > 0 and abs(b) < 1e-9 * abs(est.k2)
        # the residual is not zero: the six do not fit exactly (so a three-curve solve differs)
        assert np.linalg.norm(design @ [h, a, b] - est.normal_curvatures) > 1e-3 * abs(est.k2)


def test_joint_fit_refuses_curves_that_miss_the_reference_point():
    # Exact curves on a sphere, the reference point moved 1 mm out along the normal: more than
    # a tenth of the fit radius (1.86 mm there). Half a millimetre is within it.
    surface, p = analytic.Sphere(30.0), np.array([0.0, 0.0, 30.0])
    curves, _ = curves_on(surface, p)
    with pytest.raises(ValueError, match=r"^the curves' surface passes 1 mm from the reference point along its "
                                         r"normal \(fit radius 1.86 mm, noise [0-9.e-]+ mm\): the curves do not "
                                         r"pass through it$"):
        estimate_curvature(curves, p + [0.0, 0.0, 1.0])
    est = estimate_curvature(curves, p + [0.0, 0.0, 0.5])
    assert abs(est.joint.height) == pytest.approx(0.5, abs=1e-3)
    assert abs(est.joint.height) < 0.1 * est.joint.half_window


def test_slid_contacts_report_errors_of_their_size():
    # The straying scene of 0.05 mm: what the slide's last pass and its model change joins the
    # reported errors; measured k1_std 1.3e-4 and k2_std 3.5e-5 1/mm (|k2| = 0.051 1/mm).
    _, p, _, curves = straying_scene(0.05)
    est = estimate_curvature(curves, p, estimator="per-curve")
    assert 1e-5 < est.k1_std < 4e-4 and 1e-5 < est.k2_std < 1e-4


# --- the steps on their own: the slide, the thesis's closed form, the propagation -----------


def flat_estimate(k1=0.0, k2=0.0):
    """An estimate at the origin with normal +z and d1 = x: a plane by default."""
    return CurvatureEstimate(k1=k1, k2=k2, d1=np.array([1.0, 0.0, 0.0]), d2=np.array([0.0, 1.0, 0.0]),
                             normal=np.array([0.0, 0.0, 1.0]), reference=np.zeros(3), k1_std=0.0, k2_std=0.0,
                             umbilic=False, method="linear", condition=1.0, normal_curvatures=np.zeros(3),
                             curve_fits=())


def test_slide_moves_contacts_by_the_share_the_noise_does_not_explain():
    # A plane z = 0 sampled in the normal plane y = 0 by contacts off it by +-d (41 points,
    # mean square d^2): the moves are -(1 - noise^2 / d^2) d along the plane normal once
    # d^2 exceeds (1 + 3 sqrt(2 / 41)) noise^2 (three standard errors of a mean square), and
    # none below. Here d = 0.01 mm and the noise puts d^2 at 0.97 and 1.03 of that bound.
    s = np.linspace(-5.0, 5.0, 41)
    d = 0.01 * np.where(np.arange(41) % 2, 1.0, -1.0)
    curve = DataCurve(np.column_stack([s, d, np.zeros(41)]), [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
    bound = 1.0 + 3.0 * np.sqrt(2.0 / 41)
    for ratio in (0.97, 1.03):
        noise = 0.01 / np.sqrt(ratio * bound)
        move = _slide_into_plane(curve, flat_estimate(), noise)
        expected = np.zeros((41, 3))
        if ratio > 1:
            expected[:, 1] = -(1.0 - noise**2 / 1e-4) * d
            assert np.max(np.abs(expected)) > 0.002
        np.testing.assert_allclose(move, expected, rtol=0, atol=1e-15)
    # no noise: the whole way into the plane
    np.testing.assert_allclose(_slide_into_plane(curve, flat_estimate(), 0.0)[:, 1], -d, rtol=0, atol=1e-15)


def euler(k1, k2, phi1, phi):
    """Normal curvatures ``k1 cos^2 + k2 sin^2`` of directions at ``phi`` for ``d1`` at ``phi1``."""
    return k1 * np.cos(phi - phi1) ** 2 + k2 * np.sin(phi - phi1) ** 2


def assert_thesis_solves(phi, kn, k1, k2, phi1):
    got = _solve_thesis(np.asarray(phi, float), np.asarray(kn, float))
    scale = max(abs(k1), abs(k2))
    assert got[0] == pytest.approx(k1, abs=1e-9 * scale) and got[1] == pytest.approx(k2, abs=1e-9 * scale)
    assert got[0] >= got[1]
    if k1 - k2 > 1e-6 * scale:  # d1 as a line: the angle modulo 180 deg
        assert np.sin(got[2] - phi1) == pytest.approx(0.0, abs=1e-7)


def test_thesis_closed_form_solves_eulers_formula():
    # Three exact normal curvatures from known k1, k2 and d1; tangents anywhere (not only the
    # first at angle 0), any signs: the closed form gives k1 >= k2 and d1 back.
    rng = np.random.default_rng(7)
    for _ in range(300):
        k1, k2 = np.sort(rng.uniform(-0.1, 0.1, 2))[::-1]
        phi1 = rng.uniform(-np.pi, np.pi)
        phi = rng.uniform(-np.pi, np.pi) + np.cumsum(rng.uniform(np.radians(10), np.radians(80), 3))
        assert_thesis_solves(phi, euler(k1, k2, phi1, phi), k1, k2, phi1)


@pytest.mark.parametrize("pair", [(0, 1), (1, 2), (0, 2)])
def test_thesis_closed_form_with_two_equal_normal_curvatures(pair):
    # Two tangents symmetric about d1 (+-50 deg) read exactly equal normal curvatures: the
    # closed form must take the third curve as its alpha (the ratio of differences would be
    # 0/0 or x/0 otherwise), wherever the equal pair sits.
    k1, k2, phi1 = 0.03, -0.02, 0.4
    offsets = np.full(3, np.radians(10.0))
    offsets[list(pair)] = np.radians([-50.0, 50.0])
    kn = k1 * np.cos(offsets) ** 2 + k2 * np.sin(offsets) ** 2
    assert kn[pair[0]] == kn[pair[1]]
    assert_thesis_solves(phi1 + offsets, kn, k1, k2, phi1)


def test_thesis_closed_form_of_an_umbilic():
    phi = np.array([0.2, 1.3, 2.1])
    assert _solve_thesis(phi, np.full(3, -0.05)) == (-0.05, -0.05, 0.2)


def test_propagation_against_finite_differences():
    # The standard errors of k1, k2 and k1 - k2 from those of the normal curvatures and the
    # tangent angles (an angle error reads Euler's formula at a neighbouring direction),
    # against the Jacobians of the least-squares solution worked out by central differences.
    phi = np.radians([5.0, 50.0, 100.0, 150.0])
    k1, k2, phi1 = 0.04, -0.01, 0.7
    kn = euler(k1, k2, phi1, phi)
    kn_std = np.array([1e-4, 3e-4, 2e-4, 5e-4])
    phi_std = np.array([0.02, 0.01, 0.03, 0.015])
    design = np.column_stack([np.ones(4), np.cos(2 * phi), np.sin(2 * phi)])

    def solve(values):
        (h, a, b), *_ = np.linalg.lstsq(design, values, rcond=None)
        return np.array([h + np.hypot(a, b), h - np.hypot(a, b), 2 * np.hypot(a, b)])

    step = 1e-6
    dk = np.array([(solve(kn + step * e) - solve(kn - step * e)) / (2 * step) for e in np.eye(4)])  # (4, 3)
    dphi = np.array([(euler(k1, k2, phi1, phi[i] + step) - euler(k1, k2, phi1, phi[i] - step)) / (2 * step)
                     for i in range(4)])
    expected = np.sqrt((dk**2).T @ (kn_std**2 + (dphi * phi_std) ** 2))
    np.testing.assert_allclose(_propagate(design, phi, kn, kn_std, phi_std), expected, rtol=1e-6)


def test_propagation_at_a_flat_point():
    # No curvature at all (A = B = 0, the radius' direction undefined): tangents spread evenly
    # make the error isotropic in (A, B), so any unit direction gives the same: Euler's design
    # has D^T D = diag(3, 3/2, 3/2), so var H = s^2 / 3, var A = var B = 2 s^2 / 3, and
    # k1_std = k2_std = s, (k1 - k2)'s = 2 s sqrt(2/3).
    phi = np.radians([0.0, 60.0, 120.0])
    design = np.column_stack([np.ones(3), np.cos(2 * phi), np.sin(2 * phi)])
    s = 2e-4
    got = _propagate(design, phi, np.zeros(3), np.full(3, s), np.full(3, 0.01))
    np.testing.assert_allclose(got, [s, s, 2 * s * np.sqrt(2.0 / 3.0)], rtol=1e-12)


def test_euler_condition_in_closed_form_is_the_analytic_one():
    # The joint fit's condition (_euler_condition, its own closed form by dgels) against this
    # module's analytic one (by the SVD's pseudo-inverse) to 1e-12, for three and five tangents,
    # with and without a saddle, and near an umbilic (|(a, b)| 1e-5 of k), where the central
    # differences of the per-curve estimator's _relative_condition are off by 4e-7 (their step
    # is 3e-3 of |(a, b)|) and far from one, where they agree to 1e-9; inf when the tangents
    # leave Euler's formula singular (two angles 180 degrees apart are one direction).
    from toolkit.estimate import _euler_condition, _euler_design, _linear_columns, _relative_condition

    for phi, kn, differences in (([0.0, 1.0, 2.1], [-0.03, -0.02, -0.025], 1e-9),
                                 ([0.0, 0.4, 2.9], [0.01, -0.02, 0.005], 1e-9),
                                 ([0.0, 0.7, 1.3, 2.0, 2.6], [-0.05, -0.04, -0.02, -0.03, -0.045], 1e-9),
                                 ([0.0, 1.0, 2.1], [-0.03, -0.03 + 1e-5, -0.03 - 1e-5], 1e-6)):
        design, phi, kn = _euler_design(np.array(phi)), np.array(phi), np.array(kn)
        closed = _euler_condition(design, kn)
        assert closed == pytest.approx(relative_condition(phi, kn), rel=1e-12)
        assert closed == pytest.approx(_relative_condition(lambda ks: _linear_columns(design, ks), kn), rel=differences)
    # a narrow spread (10 degrees in all) is ill-conditioned the same way; one tangent thrice, exactly singular
    design, kn = _euler_design(np.radians([0.0, 5.0, 10.0])), np.array([-0.03, -0.0301, -0.0303])
    closed = _euler_condition(design, kn)
    assert closed > 100 and closed == pytest.approx(relative_condition(np.radians([0.0, 5.0, 10.0]), kn), rel=1e-9)
    assert _euler_condition(_euler_design(np.zeros(3)), np.array([-0.03, -0.03, -0.03])) == np.inf
    assert _euler_condition(_euler_design(np.radians([0.0, 60.0, 120.0])), np.array([-0.03, np.nan, -0.02])) == np.inf
    # a flat point (every normal curvature 0: |(a, b)| exactly 0) drops the root's term:
    # both rows of the Jacobian are H's, (1, 1, 1) / 3 for an even spread, norm sqrt(2 / 3)
    flat = _euler_condition(_euler_design(np.radians([0.0, 60.0, 120.0])), np.zeros(3))
    assert flat == pytest.approx(math.sqrt(2.0 / 3.0), rel=1e-12)


def test_a_point_reported_umbilic_widens_each_std_by_the_half_difference(monkeypatch):
    # _umbilic_stds against its formula, with unequal stds and curvatures; and both estimators
    # at a noisy sphere (an exact umbilic, reported as one): each one's stds are those it
    # reports without the widening (the joint fit's own; the per-curve ones with
    # _umbilic_stds made the identity) widened by (k1 - k2) / 2.
    import toolkit.estimate as estimate_mod
    from toolkit.estimate import _umbilic_stds

    assert _umbilic_stds(-0.02, -0.0206, 1e-4, 2e-4) == pytest.approx((math.hypot(1e-4, 3e-4), math.hypot(2e-4, 3e-4)), rel=1e-12)
    rng = np.random.default_rng(7)
    curves, _ = curves_on(analytic.Sphere(30.0), [0, 0, 30.0])
    noisy = [c.with_points(c.points + rng.normal(0.0, 0.005, c.points.shape)) for c in curves]
    joint = estimate_curvature(noisy, [0, 0, 30.0])
    half = 0.5 * (joint.k1 - joint.k2)
    assert joint.umbilic and half > 0.1 * joint.joint.k1_std
    assert (joint.k1_std, joint.k2_std) == (math.hypot(joint.joint.k1_std, half), math.hypot(joint.joint.k2_std, half))
    per_curve = estimate_curvature(noisy, [0, 0, 30.0], estimator="per-curve")
    monkeypatch.setattr(estimate_mod, "_umbilic_stds", lambda k1, k2, s1, s2: (s1, s2))
    plain = estimate_curvature(noisy, [0, 0, 30.0], estimator="per-curve")
    half = 0.5 * (per_curve.k1 - per_curve.k2)
    assert per_curve.umbilic and half > 0.1 * plain.k1_std
    assert (per_curve.k1_std, per_curve.k2_std) == (math.hypot(plain.k1_std, half), math.hypot(plain.k2_std, half))
