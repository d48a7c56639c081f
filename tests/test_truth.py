"""Ground truth (libigl on a crop, exact) and Section 3.4.1 mesh validation."""

from __future__ import annotations

import json

import igl
import numpy as np
import pytest
import trimesh

from toolkit.analytic import Sphere
from toolkit.mesh import Mesh, builtin_mesh, load_mesh
from toolkit.sensing import PositionNoise, RaycastSensor, SensorEffects, planes_from_angles
from toolkit.truth import (
    CROP_MARGIN,
    CurvatureTruth,
    LibiglSettings,
    MeshIndex,
    MeshValidation,
    angle_between_deg,
    crop_mesh,
    curvature_errors,
    exact_truth,
    frame_axes,
    libigl_curvature,
    mesh_index,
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


def test_validation_interpolates_with_one_blas_thread(saddle_setup, monkeypatch):
    # threaded, scipy's interpolation took 7 s instead of 4 ms with another process on the
    # other core (toolkit.execution.threads): it runs under one BLAS thread whatever the caller set
    from threadpoolctl import threadpool_info, threadpool_limits

    import toolkit.truth as truth

    seen = []

    class Spy(truth.LinearNDInterpolator):
        def __call__(self, *args):
            seen.append({d["filepath"]: d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"})
            return super().__call__(*args)

    monkeypatch.setattr(truth, "LinearNDInterpolator", Spy)
    mesh, height, planes = saddle_setup
    curves = RaycastSensor(mesh).trace([0.0, 0.0, 0.0], planes, 10.0, 0.5)
    with threadpool_limits(2, user_api="blas"):
        before = {d["filepath"]: d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"}
        v = mesh_validation(mesh, curves, (np.zeros(3), np.eye(3)), height=height)
        after = {d["filepath"]: d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"}
    assert before and set(before.values()) == {2} and after == before  # (the caller's limit is restored)
    assert seen == [dict.fromkeys(before, 1)] and v.n_data_points == sum(len(c) for c in curves)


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


# ----------------------------------------------------------------------------- known values
# (added for the mutation review, docs/mutation.md: each checks a value a user reads)


def test_angle_between_known_values():
    assert angle_between_deg([1.0, 0.0, 0.0], [0.0, 2.0, 0.0]) == pytest.approx(90.0, abs=1e-12)
    assert angle_between_deg([1.0, 0.0, 0.0], [3.0, 3.0, 0.0]) == pytest.approx(45.0, abs=1e-12)
    assert angle_between_deg([1, 0, 0], [-1, 1, 0]) == pytest.approx(135.0, abs=1e-12)  # ints too
    assert angle_between_deg([1, 0, 0], [-1, 1, 0], line=True) == pytest.approx(45.0, abs=1e-12)
    assert angle_between_deg([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]) == pytest.approx(180.0, abs=1e-12)
    # unit([1, 1, 1]) . itself is 1.0000000000000002: clipped, not arccos(> 1) = nan
    assert angle_between_deg([1.0, 1.0, 1.0], [1.0, 1.0, 1.0]) == 0.0
    assert angle_between_deg([1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]) == 180.0
    assert angle_between_deg([1.0, 1.0, 1.0], [-1.0, -1.0, -1.0], line=True) == 0.0


def _rot_z(deg):
    t = np.radians(deg)
    return [np.cos(t), np.sin(t), 0.0]


def test_curvature_errors_known_values():
    tilt = np.radians(3.0)
    truth = {"k1": -0.02, "k2": -0.05, "normal": [0.0, 0.0, 1.0], "d1": [1.0, 0.0, 0.0]}
    est = {"k1": -0.021, "k2": -0.048, "normal": [np.sin(tilt), 0.0, np.cos(tilt)], "d1": _rot_z(170.0)}
    e = curvature_errors(est, truth)
    assert set(e) == {"dk1", "dk2", "rel", "normal_deg", "d1_deg"}
    assert e["dk1"] == pytest.approx(-0.001, abs=1e-15)  # estimate minus truth
    assert e["dk2"] == pytest.approx(0.002, abs=1e-15)
    assert e["rel"] == pytest.approx(0.002 / 0.05, rel=1e-12)  # the larger error over the larger |k|
    assert e["normal_deg"] == pytest.approx(3.0, abs=1e-9)
    assert e["d1_deg"] == pytest.approx(10.0, abs=1e-9)  # as lines: 170 deg is 10 deg
    # hyperbolic, |k1| > |k2| and |dk1| > |dk2|
    truth = {"k1": 0.06, "k2": -0.01, "normal": [0.0, 0.0, 1.0], "d1": [1.0, 0.0, 0.0]}
    est = {"k1": 0.057, "k2": -0.011, "normal": [0.0, 0.0, 1.0], "d1": _rot_z(20.0)}
    e = curvature_errors(est, truth)
    assert e["dk1"] == pytest.approx(-0.003, abs=1e-15) and e["dk2"] == pytest.approx(-0.001, abs=1e-15)
    assert e["rel"] == pytest.approx(0.003 / 0.06, rel=1e-12)
    assert e["normal_deg"] == pytest.approx(0.0, abs=1e-6)
    assert e["d1_deg"] == pytest.approx(20.0, abs=1e-9)


def test_curvature_errors_umbilic_missing_and_flat():
    truth = {"k1": -0.02, "k2": -0.05, "normal": [0.0, 0.0, 1.0], "d1": [1.0, 0.0, 0.0]}
    est = {"k1": -0.02, "k2": -0.05, "normal": [0.0, 0.0, 1.0]}
    assert curvature_errors(est, truth)["d1_deg"] is None  # no direction estimated
    assert curvature_errors(dict(est, d1=None), truth)["d1_deg"] is None
    assert curvature_errors(None, truth) is None and curvature_errors(est, None) is None
    # within 5 % of umbilic (k1 - k2 = 0.001 < 0.05 * 0.041): the direction means nothing
    near = {"k1": -0.040, "k2": -0.041, "normal": [0.0, 0.0, 1.0], "d1": [1.0, 0.0, 0.0]}
    e = curvature_errors(dict(est, d1=_rot_z(30.0)), near)
    assert e["d1_deg"] is None and e["rel"] == pytest.approx(0.02 / 0.041, rel=1e-12)
    # 10 % from umbilic: the direction counts
    far = {"k1": -0.036, "k2": -0.040, "normal": [0.0, 0.0, 1.0], "d1": [1.0, 0.0, 0.0]}
    assert curvature_errors(dict(est, d1=_rot_z(30.0)), far)["d1_deg"] == pytest.approx(30.0, abs=1e-9)
    # a plane: no division by zero; an exact estimate has zero error
    plane = {"k1": 0.0, "k2": 0.0, "normal": [0.0, 0.0, 1.0], "d1": [1.0, 0.0, 0.0]}
    e = curvature_errors({"k1": 0.0, "k2": 0.0, "normal": [0.0, 0.0, 1.0], "d1": [0.0, 1.0, 0.0]}, plane)
    assert e["rel"] == 0.0 and e["dk1"] == 0.0 and e["d1_deg"] is None


def test_truth_as_dict_round_trips_through_json():
    t = exact_truth(Sphere(25.0), [0.0, 0.0, 26.0])
    assert t.source == "exact" and t.n_faces == 0
    d = json.loads(json.dumps(t.as_dict()))
    assert set(d) == {"k1", "k2", "d1", "d2", "normal", "point", "n_faces"}
    assert d["k1"] == pytest.approx(-0.04, abs=1e-12) and d["k2"] == pytest.approx(-0.04, abs=1e-12)
    np.testing.assert_allclose(d["point"], [0.0, 0.0, 25.0], atol=1e-12)
    np.testing.assert_allclose(d["normal"], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(d["d1"], t.d1, atol=0)
    np.testing.assert_allclose(d["d2"], t.d2, atol=0)
    assert d["n_faces"] == 0
    made = CurvatureTruth(np.zeros(3), 0.5, -0.25, np.eye(3)[0], np.eye(3)[1], np.eye(3)[2], "libigl", 7)
    assert made.as_dict() == {"k1": 0.5, "k2": -0.25, "d1": [1.0, 0.0, 0.0], "d2": [0.0, 1.0, 0.0],
                              "normal": [0.0, 0.0, 1.0], "point": [0.0, 0.0, 0.0], "n_faces": 7}
    v = MeshValidation(12, 0.01, 0.03, 40, 0.002, None)
    assert v.as_dict() == {"n_selected": 12, "error_data_mm": 0.01, "max_error_data_mm": 0.03,
                           "n_data_points": 40, "error_height_mm": 0.002, "max_error_height_mm": None}


def test_libigl_settings_validation():
    assert LibiglSettings(radius=1).radius == 1
    assert LibiglSettings(radius=np.int64(3)).radius == 3
    assert LibiglSettings(crop_radius_mm=0.5).crop_radius_mm == 0.5
    for bad in (0, -2, True, 2.5, "5"):
        with pytest.raises(ValueError, match=r"^libigl radius must be an integer >= 1, got "):
            LibiglSettings(radius=bad)
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match=r"^crop_radius_mm must be > 0 or None, got "):
            LibiglSettings(crop_radius_mm=bad)


# a single triangle (edges 3, 4, 5 mm) and a square of two triangles
TRI_V = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
SQ_V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [5.0, 5.0, 0.0]])
SQ_F = np.array([[0, 1, 2], [0, 2, 3]])  # vertex 4 is in no face


def test_mesh_index_faces_and_edge_length():
    idx = mesh_index((SQ_V, SQ_F))
    assert isinstance(idx, MeshIndex)
    np.testing.assert_array_equal(idx.faces_of(np.array([1])), [0])  # a corner of one face
    np.testing.assert_array_equal(idx.faces_of(np.array([0])), [0, 1])
    np.testing.assert_array_equal(idx.faces_of(np.array([1, 3])), [0, 1])
    assert len(idx.faces_of(np.array([4]))) == 0 and len(idx.faces_of(np.array([], np.int64))) == 0
    # the faces around the vertex nearest the point: (1 + 1 + sqrt 2) / 3 mm
    assert idx.local_edge_length([0.9, 0.1, 0.0]) == pytest.approx((2 + np.sqrt(2)) / 3, abs=1e-12)
    one = mesh_index((TRI_V, [[0, 1, 2]]))  # three vertices are enough
    assert one.local_edge_length([0.1, 0.1, 0.0]) == pytest.approx(4.0, abs=1e-12)
    # faces as whole-number floats (as read from a text file) are taken as indices
    assert mesh_index((TRI_V, [[0.0, 1.0, 2.0]])).local_edge_length([0.1, 0.1, 0.0]) == pytest.approx(4.0, abs=1e-12)


def test_mesh_index_is_cached_per_mesh(ellipsoid):
    a = mesh_index(ellipsoid)
    assert isinstance(a, MeshIndex) and mesh_index(ellipsoid) is a


def test_bad_meshes_points_and_frames_are_named():
    with pytest.raises(ValueError, match=r"^mesh must be a Mesh or a \(vertices \(n, 3\), faces \(m, 3\)\) pair$"):
        mesh_index(5)
    with pytest.raises(ValueError, match=r"^mesh vertices has 2 points, at least 3 are needed"):
        mesh_index((TRI_V[:2], [[0, 1, 1]]))
    for faces in ([[0, 1, 2, 0]], [0, 1, 2], np.zeros((0, 3))):
        with pytest.raises(ValueError, match=r"^mesh faces must have shape \(m, 3\) with m >= 1, got \("):
            mesh_index((TRI_V, faces))
    with pytest.raises(ValueError, match=r"^point must have shape \(3,\), got \(2,\)"):
        crop_mesh(TRI_V, np.array([[0, 1, 2]]), [0.0, 0.0], 5.0)
    with pytest.raises(ValueError, match=r"^point must have shape \(3,\)"):
        libigl_curvature((TRI_V, [[0, 1, 2]]), [0.0, 0.0])
    with pytest.raises(ValueError, match=r"^point must have shape \(3,\)"):
        exact_truth(Sphere(25.0), [0.0, 0.0])
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"^points must have shape \(n, 3\)"):
        to_frame(pts[:, :2], (np.zeros(3), np.eye(3)))
    with pytest.raises(ValueError, match=r"^frame must be \(origin \(3,\), axes \(3, 3\)\) or have a to_frame method$"):
        to_frame(pts, "not a frame")
    with pytest.raises(ValueError, match=r"^frame origin must have shape \(3,\)"):
        to_frame(pts, (np.zeros(2), np.eye(3)))
    with pytest.raises(ValueError, match=r"^frame origin must have shape \(3,\)"):
        frame_axes((np.zeros(2), np.eye(3)))
    for axes in (1.2 * np.eye(3), np.eye(3)[:2], [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]):
        with pytest.raises(ValueError, match=r"^frame axes must be a \(3, 3\) orthonormal matrix with rows x, y, z$"):
            to_frame(pts, (np.zeros(3), axes))

    class Squash:
        def to_frame(self, p):
            return np.asarray(p)[:, :2]

    with pytest.raises(ValueError, match=r"^frame.to_frame returned shape \(2, 2\), expected \(2, 3\)$"):
        to_frame(pts, Squash())


def test_to_frame_and_frame_axes_known_values():
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    axes = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    origin = np.array([1.0, 2.0, 3.0])
    local = to_frame([[1.0 + c, 2.0 + s, 4.0]], (origin, axes))
    np.testing.assert_allclose(local, [[1.0, 0.0, 1.0]], atol=1e-12)
    o, r = frame_axes((origin.tolist(), axes.tolist()))
    np.testing.assert_allclose(o, origin, atol=0)
    np.testing.assert_allclose(r, axes, atol=0)
    o, r = frame_axes(_Frame(origin, axes, None))
    np.testing.assert_allclose(o, origin, atol=1e-12)
    np.testing.assert_allclose(r, axes, atol=1e-12)


def test_crop_radius_is_inclusive_and_faces_touching_at_a_vertex_only():
    # a unit grid split along one diagonal: at radius 1 exactly, the two faces whose other
    # corners are axis neighbours (at 1.0 mm) lie within the radius
    g = np.arange(-3, 4, dtype=float)
    xx, yy = np.meshgrid(g, g, indexing="ij")
    v = np.column_stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)])
    n = len(g)
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            f += [[a, b, c], [a, c, d]]
    f = np.array(f)
    # they touch at the centre vertex only (no shared edge): two components, one is kept
    cv, cf = crop_mesh(v, f, [0.0, 0.0, 0.0], 1.0)
    assert len(cf) == 1 and len(cv) == 3 and np.linalg.norm(cv, axis=1).max() == 1.0
    assert sorted(np.linalg.norm(cv, axis=1).tolist()) == [0.0, 1.0, 1.0]
    cv2, cf2 = crop_mesh(v, f, [0.0, 0.0, 0.0], 1.0, index=mesh_index((v, f)))
    assert len(cf2) == 1 and sorted(np.linalg.norm(cv2, axis=1).tolist()) == [0.0, 1.0, 1.0]
    with pytest.raises(ValueError, match=r"^no mesh face lies within 1 mm of \[50.0, 0.0, 0.0\]: increase the crop radius$"):
        crop_mesh(v, f, [50.0, 0.0, 0.0], 1.0, index=mesh_index((v, f)))
    # a lone triangle 1 mm under the sheet, inside the ball but connected to nothing: dropped
    lone_v = np.vstack([v, [[0.2, 0.2, -1.0], [0.8, 0.2, -1.0], [0.2, 0.8, -1.0]]])
    lone_f = np.vstack([f, [[len(v), len(v) + 1, len(v) + 2]]])
    cv3, cf3 = crop_mesh(lone_v, lone_f, [0.0, 0.0, 0.0], 2.5)
    inside = np.all(np.linalg.norm(v[f], axis=2) <= 2.5, axis=1).sum()
    assert len(cf3) == inside and np.all(cv3[:, 2] == 0.0)


def _grid(xs, ys):
    """A flat grid (z = 0) on the given coordinates, each cell split along one diagonal."""
    xx, yy = np.meshgrid(xs, ys, indexing="ij")
    v = np.column_stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)])
    n = len(ys)
    f = [[i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1] for i in range(len(xs) - 1) for j in range(n - 1)]
    f += [[i * n + j, (i + 1) * n + j + 1, i * n + j + 1] for i in range(len(xs) - 1) for j in range(n - 1)]
    return v, np.array(f)


def _faces_within(v, f, p, r):
    return int(np.all(np.linalg.norm(v[f] - p, axis=2) <= r, axis=1).sum())


def test_libigl_on_a_plane_is_zero():
    # libigl returns zero principal directions on a plane; normalising them gave NaN and
    # numpy's LinAlgError ("Eigenvalues did not converge") instead of k1 = k2 = 0
    v, f = _grid(np.arange(0.0, 20.5, 1.0), np.arange(0.0, 20.5, 1.0))
    t = libigl_curvature((v, f), [10.3, 9.6, 0.2])
    assert t.k1 == 0.0 and t.k2 == 0.0
    np.testing.assert_allclose(t.point, [10.3, 9.6, 0.0], atol=1e-12)
    np.testing.assert_allclose(t.normal, [0.0, 0.0, 1.0], atol=1e-12)  # the winding's side
    np.testing.assert_allclose([t.d1 @ t.normal, np.linalg.norm(t.d1)], [0.0, 1.0], atol=1e-12)


def test_automatic_crop_radius_follows_the_local_edge_length():
    # spacing in x grows by 8 % a step: the local mean edge length differs from the mesh's
    xs = np.concatenate([[0.0], np.cumsum(0.4 * 1.08 ** np.arange(40))])
    v, f = _grid(xs, np.arange(0.0, 40.5, 1.0))
    p = np.array([xs[25] + 0.1, 20.1, 0.0])
    near = int(np.argmin(np.linalg.norm(v - p, axis=1)))
    tri = v[f[np.any(f == near, axis=1)]]
    edge = np.mean([np.linalg.norm(t[k] - t[(k + 1) % 3]) for t in tri for k in range(3)])
    s = LibiglSettings(radius=2)
    expected = _faces_within(v, f, p, CROP_MARGIN * (2 + 2) * edge)
    arrays = libigl_curvature((v, f), p, s)
    indexed = libigl_curvature(Mesh(v, f), p, s)
    assert arrays.n_faces == indexed.n_faces == expected
    assert arrays.source == "libigl" and abs(arrays.k1) < 1e-9 and abs(arrays.k2) < 1e-9  # a plane
    np.testing.assert_allclose(arrays.point, p, atol=1e-12)  # on the mesh already
    np.testing.assert_allclose(np.abs(arrays.normal), [0.0, 0.0, 1.0], atol=1e-12)


def test_given_crop_radius_and_the_closest_point(fine_torus):
    ex = exact_truth(fine_torus.surface, [25.0, 0.0, 0.0])
    lg = libigl_curvature(fine_torus, ex.point, LibiglSettings(crop_radius_mm=6.0))
    assert lg.n_faces == _faces_within(fine_torus.vertices, fine_torus.faces, ex.point, 6.0)
    # from 0.3 mm off the surface: the values hold at the closest surface point
    off = libigl_curvature(fine_torus, ex.point + 0.3 * ex.normal)
    assert off.source == "libigl"
    assert np.linalg.norm(off.point - ex.point) < 0.01  # the mesh's chord error here is < 0.01 mm
    with pytest.raises(ValueError, match=r"^outward must be a non-zero direction"):
        libigl_curvature(fine_torus, ex.point, outward=[0.0, 0.0, 0.0])


def test_validation_on_a_single_triangle_sheet_and_its_errors():
    # one flat triangle (corners 4 mm from the origin) and data 0.01 mm above it
    v = np.array([[4.0, 0.0, 0.0], [-2.0, 2.0 * np.sqrt(3), 0.0], [-2.0, -2.0 * np.sqrt(3), 0.0]])
    t = np.linspace(-1.5, 1.5, 7)
    curves = [np.column_stack([t * np.cos(a), t * np.sin(a), np.full(7, 0.01)]) for a in (0.0, 1.0, 2.0)]
    frame = (np.zeros(3), np.eye(3))
    r = mesh_validation((v, [[0, 1, 2]]), curves, frame, height=lambda x, y: 0.0 * x + 0.002, crop_radius_mm=5.0)
    assert r.n_data_points == 21 and r.n_selected == 0  # the corners lie outside the data's hull
    assert r.error_data_mm == pytest.approx(0.01, abs=1e-12) and r.max_error_data_mm == pytest.approx(0.01, abs=1e-12)
    assert r.error_height_mm is None and r.max_error_height_mm is None
    # data beyond the triangle: none is compared
    t_far = np.linspace(4.2, 4.8, 7)  # the corners are 4 mm from the origin
    far = [np.column_stack([t_far * np.cos(a), t_far * np.sin(a), np.full(7, 0.01)]) for a in (0.0, 2.0, 4.0)]
    r = mesh_validation((v, [[0, 1, 2]]), far, frame, crop_radius_mm=5.0)
    assert r.n_data_points == 0 and r.error_data_mm is None and r.max_error_data_mm is None
    # the default crop (1.5 x the data's reach, 2.25 mm) holds no face of it
    with pytest.raises(ValueError, match=r"^no mesh face lies within 2.25\d* mm"):
        mesh_validation((v, [[0, 1, 2]]), curves, frame)
    with pytest.raises(ValueError, match=r"^curves must contain at least one data curve$"):
        mesh_validation((v, [[0, 1, 2]]), [], frame)
    with pytest.raises(ValueError, match=r"^curve points must have shape \(n, 3\)"):
        mesh_validation((v, [[0, 1, 2]]), [curves[0][:, :2]], frame)
    with pytest.raises(ValueError, match=r"^data points do not span an area in the tangent plane: "):
        mesh_validation((v, [[0, 1, 2]]), curves[:1], frame, crop_radius_mm=5.0)


def test_validation_max_errors_crop_radius_and_bad_heights(saddle_setup):
    mesh, height, planes = saddle_setup
    curves = RaycastSensor(mesh).trace([0.0, 0.0, 0.0], planes, 10.0, 0.5)
    frame = (np.zeros(3), np.eye(3))
    v = mesh_validation(mesh, curves, frame, height=height)
    assert v.max_error_height_mm < 1e-12  # the vertices lie on the exact height function
    assert v.error_data_mm <= v.max_error_data_mm < 1.0**2 * 0.05 / 8 + 1e-9  # the chord sagitta bound
    # a crop of 5 mm: only the data within it are compared (the saddle is nearly flat there)
    pts = np.concatenate([c.points for c in curves])
    small = mesh_validation(mesh, curves, frame, height=height, crop_radius_mm=5.0)
    assert np.sum(np.linalg.norm(pts, axis=1) <= 4.0) <= small.n_data_points <= np.sum(np.linalg.norm(pts, axis=1) <= 5.0)
    assert small.n_selected < v.n_selected
    for bad in (lambda x, y: 0.0, lambda x, y: x * np.nan, lambda x, y: x[:-1]):
        with pytest.raises(ValueError, match=r"^height\(x, y\) must return \d+ finite values$"):
            mesh_validation(mesh, curves, frame, height=bad)
    with pytest.raises(ValueError, match=r"^height must be callable as height\(x, y\) or have a \.height\(x, y\) method$"):
        mesh_validation(mesh, curves, frame, height=3.0)


def test_at_a_vertex_the_truth_is_libigls_value_in_the_toolkit_convention():
    # libigl's own values at a vertex, converted (k1 = -PV2, k2 = -PV1, d1 = +-PD2): the
    # settings (ring or ball, radius) reach libigl; on a noisy mesh they give different values
    mesh = builtin_mesh("ellipsoid", resolution_mm=1.5, noise_mm=0.05, seed=1)
    vi = int(np.argmax(mesh.vertices[:, 2]))
    seen = []
    for r, ring in ((3, False), (3, True), (6, True)):
        pd1, pd2, pv1, pv2, _ = igl.principal_curvature(mesh.vertices, mesh.faces, r, ring)
        t = libigl_curvature(mesh, mesh.vertices[vi], LibiglSettings(radius=r, use_kring=ring), crop=False)
        assert t.k1 == pytest.approx(-pv2[vi], abs=1e-12) and t.k2 == pytest.approx(-pv1[vi], abs=1e-12)
        assert abs(t.d1 @ pd2[vi]) / np.linalg.norm(pd2[vi]) == pytest.approx(1.0, abs=1e-9)
        seen.append((t.k1, t.k2))
    assert min(np.abs(np.subtract(a, b)).max() for i, a in enumerate(seen) for b in seen[i + 1:]) > 1e-4


def _lens():
    """A thin lens (semi-axes 40, 30, 5), vertices numbered from the bottom up."""
    ico = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    v = np.asarray(ico.vertices) * [40.0, 30.0, 5.0]
    order = np.argsort(v[:, 2], kind="stable")
    return v[order], np.argsort(order)[np.asarray(ico.faces)]


def test_validation_keeps_the_side_the_nearest_vertex_faces():
    # a thin lens cropped whole (100 mm): the far side is left out by its normals, whichever
    # way the faces are wound (the side is the one the vertex nearest the reference point
    # faces, not the first vertex's, on the bottom); the result is the default (local) crop's
    v, f = _lens()
    t = np.linspace(-8.0, 8.0, 17)
    curves = []
    for a in (0.0, 1.0, 2.0):
        x, y = t * np.cos(a), t * np.sin(a)
        curves.append(np.column_stack([x, y, 5.0 * np.sqrt(1 - x**2 / 1600 - y**2 / 900)]))
    frame = (np.array([0.0, 0.0, 5.0]), np.eye(3))
    local = mesh_validation((v, f), curves, frame)
    assert local.n_data_points == 51 and local.error_data_mm < 1e-3 and local.n_selected > 20
    for faces in (f, f[:, ::-1]):
        whole = mesh_validation((v, faces), curves, frame, crop_radius_mm=100.0)
        assert whole.n_selected == local.n_selected and whole.n_data_points == 51
        assert whole.error_data_mm == pytest.approx(local.error_data_mm, abs=1e-12)


def test_crop_keeps_distinct_vertices_however_close():
    # as clean_mesh does (mesh.py): distinct vertices 1e-10 mm apart are not merged, which
    # would leave a face with a repeated corner
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0 + 1e-10, 0.0]])
    f = np.array([[0, 1, 3], [0, 3, 2], [1, 4, 3]])
    cv, cf = crop_mesh(v, f, [0.5, 0.5, 0.0], 2.0)
    assert len(cv) == 5 and len(cf) == 3
    assert all(len(set(face)) == 3 for face in cf.tolist())


def test_between_vertices_the_tensors_are_combined_in_the_tangent_plane():
    # the documented combination: sum of w_i (k1 d1 d1^T + k2 d2 d2^T) over the closest
    # triangle's corners (barycentric w_i), restricted to the tangent plane of the
    # interpolated normal; on a coarse sphere the corners' normals differ by ~20 deg
    import igl

    ico = trimesh.creation.icosphere(subdivisions=1, radius=10.0)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces, np.int64)
    corners = f[0]
    w = np.array([0.6, 0.3, 0.1])
    p = w @ v[corners]
    t = libigl_curvature((v, f), p, LibiglSettings(radius=2), crop=False)
    pd1, pd2, pv1, pv2, _ = igl.principal_curvature(v, f, 2, True)
    normals = igl.per_vertex_normals(v, f)
    n = w @ normals[corners]
    n /= np.linalg.norm(n)
    tensor = -sum(wi * (pv1[c] * np.outer(pd1[c], pd1[c]) + pv2[c] * np.outer(pd2[c], pd2[c])) for wi, c in zip(w, corners))
    t1 = np.cross(n, [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    basis = np.stack([t1, np.cross(n, t1)])
    k2, k1 = np.linalg.eigvalsh(basis @ tensor @ basis.T)
    assert t.k1 == pytest.approx(k1, abs=1e-12) and t.k2 == pytest.approx(k2, abs=1e-12)
    np.testing.assert_allclose(t.normal, n, atol=1e-12)


def test_validation_with_too_few_facing_vertices_compares_no_data():
    # two faces folded back on each other at the reference point: only the vertex there faces
    # the frame's z axis (the fold's vertex normals point down), so no sheet to interpolate
    v = np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [-0.1, 0.0, 0.0], [-10.0, 0.0, -3.0]])
    f = np.array([[0, 1, 2], [1, 0, 3]])
    t = np.linspace(-0.5, 0.5, 5)
    curves = [np.column_stack([t * np.cos(a) - 0.1, t * np.sin(a), np.zeros(5)]) for a in (0.0, 1.0, 2.0)]
    r = mesh_validation((v, f), curves, (v[2], np.eye(3)), height=lambda x, y: 0.0 * x, crop_radius_mm=20.0)
    assert r.n_data_points == 0 and r.error_data_mm is None and r.max_error_data_mm is None
    assert r.n_selected == 1 and r.error_height_mm == 0.0  # the one facing vertex, on h = 0
