"""Analytic surfaces: exact curvature against closed forms, exact sections."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit import analytic
from toolkit.geometry import sampling_planes


def test_sphere_convex_is_negative_and_umbilic():
    ex = analytic.exact_curvature(analytic.Sphere(25.0), np.array([[0.0, 0.0, 25.0], [25.0, 0, 0]]))
    np.testing.assert_allclose(ex.k1, -1 / 25.0, rtol=1e-12)
    np.testing.assert_allclose(ex.k2, -1 / 25.0, rtol=1e-12)
    np.testing.assert_allclose(ex.normal, [[0, 0, 1], [1, 0, 0]], atol=1e-12)


def test_ellipsoid_pole_closed_form_and_frame():
    a, b, c = 30.0, 40.0, 50.0
    ex = analytic.exact_curvature(analytic.Ellipsoid(a, b, c), np.array([[0.0, 0.0, c]]))
    # At the pole the normal sections are the ellipses x^2/a^2 + z^2/c^2 = 1: k = -c / a^2.
    assert ex.k1[0] == pytest.approx(-c / b**2, rel=1e-12)
    assert ex.k2[0] == pytest.approx(-c / a**2, rel=1e-12)
    assert abs(ex.d1[0] @ [0, 1, 0]) == pytest.approx(1.0)
    np.testing.assert_allclose(np.cross(ex.d1[0], ex.d2[0]), ex.normal[0], atol=1e-12)


def test_torus_outer_elliptic_inner_hyperbolic():
    big, r = 40.0, 10.0
    ex = analytic.exact_curvature(analytic.Torus(big, r), np.array([[big + r, 0, 0], [big - r, 0, 0]]))
    np.testing.assert_allclose(ex.k1, [-1 / (big + r), 1 / (big - r)], rtol=1e-12)
    np.testing.assert_allclose(ex.k2, [-1 / r, -1 / r], rtol=1e-12)


def test_cylinder_and_saddle():
    ex = analytic.exact_curvature(analytic.Cylinder(20.0), np.array([[20.0, 0, 5.0]]))
    assert (ex.k1[0], ex.k2[0]) == pytest.approx((0.0, -0.05), abs=1e-14)
    np.testing.assert_allclose(np.abs(ex.d1[0]), [0, 0, 1], atol=1e-12)
    saddle = analytic.PolynomialGraph({(2, 0): 0.01, (0, 2): -0.02})
    ex = analytic.exact_curvature(saddle, np.zeros((1, 3)))
    assert (ex.k1[0], ex.k2[0]) == pytest.approx((0.02, -0.04), rel=1e-12)


def test_posed_surface_moves_curvature_frame_rigidly():
    rng = np.random.default_rng(3)
    rot = analytic.random_rotation(rng)
    t = np.array([100.0, -50.0, 7.0])
    base = analytic.Ellipsoid(30.0, 40.0, 50.0)
    posed = analytic.Posed(base, rot, t)
    p = np.array([[0.0, 0.0, 50.0]])
    a, b = analytic.exact_curvature(base, p), analytic.exact_curvature(posed, p @ rot.T + t)
    assert (b.k1[0], b.k2[0]) == pytest.approx((a.k1[0], a.k2[0]), rel=1e-12)
    np.testing.assert_allclose(b.normal[0], rot @ a.normal[0], atol=1e-12)


def test_section_curve_lies_on_surface_and_plane():
    surface = analytic.Torus(40.0, 10.0)
    p = np.array([50.0, 0.0, 0.0])
    normals, _, approaches = sampling_planes([-1, 0, 0], [30.0], [17.0])
    c = analytic.section_curve(surface, p, normals[0], approaches[0], 3.0, 25)
    assert np.max(np.abs(surface.value(c.points))) < 1e-10
    assert np.max(np.abs((c.points - p) @ c.plane_normal)) < 1e-12


def test_section_curvature_is_meusnier():
    # On a sphere every section through p is a circle: radius r cos(theta) for tilt theta.
    r, tilt = 20.0, 35.0
    normals, _, _ = sampling_planes([0, 0, -1], [0.0], [tilt])
    k, t = analytic.section_curvature(analytic.Sphere(r), [0, 0, r], normals[0])
    assert k == pytest.approx(-1 / (r * np.cos(np.radians(tilt))), rel=1e-12)
    assert abs(t @ [1, 0, 0]) == pytest.approx(1.0)


def test_sampling_planes_contain_approach_and_tilt():
    normals, directions, approaches = sampling_planes([0, 0, -1], [0, 60, 120], [0, 10, 25])
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    np.testing.assert_allclose(np.einsum("ij,ij->i", normals, directions), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.einsum("ij,ij->i", normals, approaches), 0.0, atol=1e-15)
    tilt = np.degrees(np.arccos(-approaches[:, 2]))
    np.testing.assert_allclose(tilt, [0, 10, 25], atol=1e-12)
    angles = np.degrees(np.arccos(np.clip(directions @ directions[0], -1, 1)))
    np.testing.assert_allclose(angles, [0, 60, 120], atol=1e-12)


@pytest.mark.parametrize("tilt", [30.0, -30.0])
def test_sampling_plane_tilt_and_azimuth_signs(tilt):
    # Worked by hand for the approach -z: the azimuths start at x and turn right-handed about
    # the approach (90 deg is -y); a plane tilts right-handed about its tracking direction,
    # so +30 deg swings the approach towards +x and -30 deg towards -x (arccos of the angle
    # to the approach, as above, cannot tell the two apart).
    normals, directions, approaches = sampling_planes([0, 0, -1], [90.0], [tilt])
    s, c = np.sin(np.radians(tilt)), np.cos(np.radians(tilt))
    np.testing.assert_allclose(directions[0], [0.0, -1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(approaches[0], [s, 0.0, -c], atol=1e-15)
    np.testing.assert_allclose(normals[0], [-c, 0.0, -s], atol=1e-15)


def test_random_case_rejects_unknown_family():
    with pytest.raises(ValueError, match="family"):
        analytic.random_case(np.random.default_rng(0), "blob")
