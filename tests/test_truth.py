"""Ground truth (libigl on a crop, exact) and Section 3.4.1 mesh validation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from toolkit.analytic import Sphere
from toolkit.mesh import Mesh, builtin_mesh, load_mesh
from toolkit.sensing import PositionNoise, RaycastSensor, SensorEffects, planes_from_angles
from toolkit.truth import (
    LibiglSettings,
    crop_mesh,
    exact_truth,
    frame_axes,
    libigl_curvature,
    mesh_validation,
    to_frame,
)

LIBIGL_RTOL = 0.03
"""libigl's quadric fit on a ~0.75 mm mesh is within 3% of max(|k1|, |k2|) of the exact values."""

DIRECTION_COS = 0.99
"""|d1 . d1_exact| where the point is far from umbilic."""

CROP_ATOL = 1e-9
"""Crop vs whole mesh (1/mm): the ring neighbourhood lies inside the crop, so they agree."""


CASES = [
    ("ellipsoid", [10.0, 5.0, 30.0]),   # elliptic, both negative
    ("torus", [55.0, 0.0, 0.0]),       # outer equator: elliptic
    ("torus", [25.0, 0.0, 0.0]),       # inner equator: hyperbolic, k1 > 0 > k2
    ("torus", [30.0, 30.0, 10.0]),
]


@pytest.fixture(scope="module")
def meshes(fine_ellipsoid, fine_torus):
    return {"ellipsoid": fine_ellipsoid, "torus": fine_torus}


@pytest.mark.parametrize("name, guess", CASES)
def test_libigl_matches_exact_with_sign_and_order(meshes, name, guess):
    mesh = meshes[name]
    ex = exact_truth(mesh.surface, guess)
    lg = libigl_curvature(mesh, ex.point)
    scale = max(abs(ex.k1), abs(ex.k2))
    assert lg.k1 >= lg.k2
    assert lg.k1 == pytest.approx(ex.k1, abs=LIBIGL_RTOL * scale)
    assert lg.k2 == pytest.approx(ex.k2, abs=LIBIGL_RTOL * scale)
    assert np.sign(lg.k1) == np.sign(ex.k1) and np.sign(lg.k2) == np.sign(ex.k2)
    assert lg.normal @ ex.normal > 0.999
    assert abs(lg.d1 @ ex.d1) > DIRECTION_COS
    np.testing.assert_allclose(np.cross(lg.d1, lg.d2), lg.normal, atol=1e-12)


def test_exact_convention_on_a_sphere():
    t = exact_truth(Sphere(25.0), [0.0, 0.0, 26.0])
    assert t.k1 == pytest.approx(-1 / 25.0) and t.k2 == pytest.approx(-1 / 25.0)
    np.testing.assert_allclose(t.point, [0.0, 0.0, 25.0], atol=1e-12)


def test_inward_winding_fixed_by_outward_hint(fine_ellipsoid):
    flipped = Mesh(fine_ellipsoid.vertices, fine_ellipsoid.faces[:, ::-1])
    p = exact_truth(fine_ellipsoid.surface, [10.0, 5.0, 30.0]).point
    ref = libigl_curvature(fine_ellipsoid, p)
    naive = libigl_curvature(flipped, p)  # the winding says the inside is outside
    hinted = libigl_curvature(flipped, p, outward=[0.0, 0.0, 1.0])
    assert naive.k1 == pytest.approx(-ref.k2) and naive.k2 == pytest.approx(-ref.k1)
    assert hinted.k1 == pytest.approx(ref.k1) and hinted.k2 == pytest.approx(ref.k2)
    np.testing.assert_allclose(hinted.normal, ref.normal, atol=1e-12)


@pytest.mark.parametrize("name, guess", CASES[:3])
def test_crop_agrees_with_whole_mesh(meshes, name, guess):
    mesh = meshes[name]
    p = exact_truth(mesh.surface, guess).point
    crop = libigl_curvature(mesh, p)
    whole = libigl_curvature(mesh, p, crop=False)
    assert crop.k1 == pytest.approx(whole.k1, abs=CROP_ATOL)
    assert crop.k2 == pytest.approx(whole.k2, abs=CROP_ATOL)
    assert crop.n_faces < len(mesh.faces) / 10


def test_radius_setting_is_used(fine_torus):
    p = exact_truth(fine_torus.surface, [25.0, 0.0, 0.0]).point
    a = libigl_curvature(fine_torus, p, LibiglSettings(radius=2))
    b = libigl_curvature(fine_torus, p, LibiglSettings(radius=8))
    assert a.n_faces < b.n_faces
    with pytest.raises(ValueError, match="radius"):
        LibiglSettings(radius=0)


def test_crop_is_the_near_sheet_only():
    # a thin lens (semi-axes 40, 30, 5): a ball of 11 mm about the top holds bottom vertices
    # too, but they are not connected to the top within the ball and are dropped
    ico = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    v0 = np.asarray(ico.vertices) * [40.0, 30.0, 5.0]
    top = np.array([0.0, 0.0, 5.0])
    v, f = crop_mesh(v0, np.asarray(ico.faces), top, 11.0)
    assert v[:, 2].min() > 0.0
    assert np.any((np.linalg.norm(v0 - top, axis=1) <= 11.0) & (v0[:, 2] < 0.0))
    with pytest.raises(ValueError, match="no mesh face"):
        crop_mesh(v0, np.asarray(ico.faces), [500.0, 0.0, 0.0], 1.0)


def test_real_scan_crop_vs_whole(scan_path):
    mesh = load_mesh(scan_path("057_racquetball_nontextured.ply"), units="m")
    sensor = RaycastSensor(mesh)
    top = mesh.vertices[np.argmax(mesh.vertices[:, 2])]
    p = sensor.snap_to_surface(top + [3.0, 2.0, 5.0], [0.0, 0.0, -1.0])
    crop = libigl_curvature(mesh, p, outward=[0.0, 0.0, 1.0])
    whole = libigl_curvature(mesh, p, outward=[0.0, 0.0, 1.0], crop=False)
    assert crop.k1 == pytest.approx(whole.k1, abs=CROP_ATOL)
    # a racquetball of radius ~27.9 mm: both curvatures near -1/27.9
    assert -0.05 < crop.k2 <= crop.k1 < -0.02


# ----------------------------------------------------------------------------- validation


class _Frame:
    """A stand-in patch: anything with to_frame / to_world / height."""

    def __init__(self, origin, axes, h):
        self.origin, self.axes, self.h = np.asarray(origin, float), np.asarray(axes, float), h

    def to_frame(self, pts):
        return (np.asarray(pts) - self.origin) @ self.axes.T

    def to_world(self, pts):
        return np.asarray(pts) @ self.axes + self.origin

    def height(self, x, y):
        return self.h(x, y)


@pytest.fixture(scope="module")
def saddle_setup():
    mesh = builtin_mesh("saddle", resolution_mm=1.0)
    coeffs = mesh.surface.coefficients
    height = lambda x, y: sum(a * x**i * y**j for (i, j), a in coeffs.items())  # noqa: E731
    planes = planes_from_angles([0.0, 0.0, -1.0], [0.0, 60.0, 120.0])
    return mesh, height, planes


def test_validation_exact_patch_and_clean_data(saddle_setup):
    mesh, height, planes = saddle_setup
    curves = RaycastSensor(mesh).trace([0.0, 0.0, 0.0], planes, 10.0, 0.5)
    frame = (np.zeros(3), np.eye(3))  # the saddle's Darboux frame at the origin
    v = mesh_validation(mesh, curves, frame, height=height)
    assert v.n_selected > 100
    assert v.error_height_mm < 1e-12  # the vertices lie on the exact height function
    # data lie on the mesh; the re-triangulated sheet differs by less than the chord sagitta
    assert v.error_data_mm < 1.0**2 * 0.05 / 8 + 1e-9
    assert v.n_data_points == sum(len(c) for c in curves)


def test_validation_measures_data_noise(saddle_setup):
    mesh, height, planes = saddle_setup
    sigma = 0.05
    noisy = RaycastSensor(mesh, SensorEffects(noise=PositionNoise(sigma, seed=7))).trace([0.0, 0.0, 0.0], planes, 10.0, 0.1)
    v = mesh_validation(mesh, noisy, (np.zeros(3), np.eye(3)))
    assert v.error_data_mm == pytest.approx(sigma * np.sqrt(2 / np.pi), rel=0.15)  # E|N(0, s)|
    assert v.error_height_mm is None


def test_validation_accepts_frame_objects_and_skips_far_side(ellipsoid):
    sensor = RaycastSensor(ellipsoid)
    p = sensor.snap_to_surface([3.0, 2.0, 25.0], [0.0, 0.0, -1.0])
    ex = exact_truth(ellipsoid.surface, p)
    axes = np.stack([ex.d1, ex.d2, ex.normal])
    curves = sensor.trace(p, planes_from_angles(-ex.normal, [0.0, 60.0, 120.0]), 12.0, 0.5)
    flat = lambda x, y: 0.5 * (ex.k1 * x**2 + ex.k2 * y**2)  # noqa: E731
    a = mesh_validation(ellipsoid, curves, (ex.point, axes), height=flat)
    b = mesh_validation(ellipsoid, curves, _Frame(ex.point, axes, flat), height=_Frame(ex.point, axes, flat))
    assert a == b
    local = to_frame(ellipsoid.vertices, (ex.point, axes))
    hull_r = max(np.linalg.norm(to_frame(c.points, (ex.point, axes))[:, :2], axis=1).max() for c in curves)
    under = np.linalg.norm(local[:, :2], axis=1) < 0.8 * hull_r
    assert a.n_selected < under.sum()  # vertices of the bottom sheet project inside too, and are left out
    assert a.error_height_mm < 0.05  # the osculating paraboloid is close within 12 mm
    o, r = frame_axes(_Frame(ex.point, axes, flat))
    np.testing.assert_allclose(o, ex.point, atol=1e-12)
    np.testing.assert_allclose(r, axes, atol=1e-12)


def test_validation_rejects_bad_frames(ellipsoid):
    pts = [np.array([[0.0, 0.0, 20.0], [1.0, 0.0, 20.0], [0.0, 1.0, 20.0]])]
    with pytest.raises(ValueError, match="orthonormal"):
        mesh_validation(ellipsoid, pts, (np.zeros(3), np.ones((3, 3))))
    with pytest.raises(ValueError, match="frame"):
        mesh_validation(ellipsoid, pts, "not a frame")
    with pytest.raises(ValueError, match="height"):
        mesh_validation(ellipsoid, pts, ([0.0, 0.0, 20.0], np.eye(3)), height=3.0)


def test_indexed_crop_equals_linear_crop(fine_torus):
    from toolkit.truth import mesh_index

    p = exact_truth(fine_torus.surface, [25.0, 0.0, 0.0]).point
    a = crop_mesh(fine_torus.vertices, fine_torus.faces, p, 9.0)
    b = crop_mesh(fine_torus.vertices, fine_torus.faces, p, 9.0, index=mesh_index(fine_torus))
    assert len(a[1]) == len(b[1]) > 0
    np.testing.assert_array_equal(np.sort(a[0], axis=0), np.sort(b[0], axis=0))
    arrays = libigl_curvature((fine_torus.vertices, fine_torus.faces), p)
    indexed = libigl_curvature(fine_torus, p)
    assert arrays.k1 == pytest.approx(indexed.k1, abs=CROP_ATOL)


@pytest.mark.parametrize("name, guess", [("bottle", [30.0, 0.0, 0.0]), ("pebble", [5.0, 5.0, 20.0]), ("saddle", [4.0, -3.0, 1.0])])
def test_libigl_on_other_builtins(name, guess):
    mesh = builtin_mesh(name, resolution_mm=1.0)
    ex = exact_truth(mesh.surface, guess)
    lg = libigl_curvature(mesh, ex.point)
    scale = max(abs(ex.k1), abs(ex.k2))
    assert lg.k1 == pytest.approx(ex.k1, abs=LIBIGL_RTOL * scale)
    assert lg.k2 == pytest.approx(ex.k2, abs=LIBIGL_RTOL * scale)
