"""Three-curve estimator against exact geometry: accuracy, invariances, extremes, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit import DataCurve, DegenerateSampling, analytic, estimate_curvature
from toolkit.estimate import ESTIMATORS
from toolkit.geometry import rotation_about, sampling_planes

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
