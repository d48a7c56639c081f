"""Ray-cast touch sensor against exact plane-mesh sections, and one test per sensor effect."""

from __future__ import annotations

import re

import numpy as np
import pytest
import trimesh

from toolkit import sensing
from toolkit._open3d import o3d
from toolkit.analytic import Sphere
from toolkit.geometry import rotation_about, unit
from toolkit.mesh import Mesh, builtin_mesh, load_mesh
from toolkit.sensing import (
    BeamBending,
    CurveTooShort,
    OutOfPlaneDeviation,
    PositionNoise,
    ProbeTip,
    RaycastSensor,
    ReachLimit,
    SampleSpacing,
    SamplingPlane,
    SensingError,
    SensorEffects,
    TouchSensor,
    planes_from_angles,
)

SECTION_RTOL = 1e-6
"""Noise-free contacts lie on the exact plane-mesh section within this fraction of the mesh size."""

ON_MESH_MM = 1e-5
"""Distance of a real contact from the mesh (Open3D's float32 distance query, near p)."""

STAT_RTOL = 0.15
"""Sample standard deviations of a few hundred Gaussian draws are within ~15% of sigma."""

APPROACH = np.array([0.0, 0.0, -1.0])
ODD_PLANES = dict(azimuths_deg=[7.0, 67.0, 131.0], tilts_deg=[0.0, 13.0, -21.0])


def section_distance(mesh: Mesh, points: np.ndarray, normal: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Distance of each point to the segments of trimesh's exact plane-mesh section."""
    segs = trimesh.intersections.mesh_plane(mesh.trimesh, normal, origin)
    a, d = segs[:, 0], segs[:, 1] - segs[:, 0]
    q = points[:, None, :]
    t = np.clip(np.einsum("nsk,sk->ns", q - a, d) / np.einsum("sk,sk->s", d, d), 0.0, 1.0)
    return np.linalg.norm(q - (a + t[..., None] * d), axis=2).min(axis=1)


def mesh_distance(mesh: Mesh, points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((mesh.vertices - origin).astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor((points - origin).astype(np.float32))).numpy().astype(float)


@pytest.fixture(scope="module")
def sphere() -> Mesh:
    ico = trimesh.creation.icosphere(subdivisions=5, radius=30.0)
    return Mesh(ico.vertices, ico.faces, name="sphere30", surface=Sphere(30.0))


def ideal(mesh, reference, planes, half=12.0, step=0.5, **effects):
    sensor = RaycastSensor(mesh, SensorEffects(**effects))
    return sensor.trace(reference, planes, half, step)


def test_is_a_touch_sensor(ellipsoid):
    assert isinstance(RaycastSensor(ellipsoid), TouchSensor)


@pytest.mark.parametrize("name, guess, approach", [
    ("ellipsoid", [6.0, -4.0, 25.0], [0.0, 0.0, -1.0]),
    ("torus", [30.0, 30.0, 20.0], [-0.3, -0.2, -1.0]),
    ("bottle", [30.0, 2.0, 1.0], [-1.0, 0.0, 0.1]),
    ("pebble", [4.0, 6.0, 20.0], [0.1, 0.0, -1.0]),
])
def test_noise_free_points_on_exact_section(name, guess, approach):
    mesh = builtin_mesh(name)
    sensor = RaycastSensor(mesh)
    p = sensor.snap_to_surface(guess, approach)
    planes = planes_from_angles(approach, **ODD_PLANES)
    curves = sensor.trace(p, planes, 10.0, 0.4)
    for c in curves:
        d = section_distance(mesh, c.points, c.plane_normal, p)
        assert d.max() <= SECTION_RTOL * mesh.extent
        assert np.all(np.isfinite(c.points))
        assert len(c) == 51


def test_far_from_origin_keeps_float64_accuracy(ellipsoid):
    """A mesh ~450 mm out (like the stone flake): accuracy is relative to p, not the origin."""
    rot = rotation_about(unit(np.array([1.0, 2.0, 3.0])), 0.7)
    moved = Mesh(ellipsoid.vertices @ rot.T + [31.0, -17.0, 452.0], ellipsoid.faces)
    sensor = RaycastSensor(moved)
    approach = -rot[:, 2]
    p = sensor.snap_to_surface(rot @ [5.0, 5.0, 25.0] + [31.0, -17.0, 452.0], approach)
    for c in sensor.trace(p, planes_from_angles(approach, **ODD_PLANES), 10.0, 0.4):
        assert section_distance(moved, c.points, c.plane_normal, p).max() <= SECTION_RTOL * moved.extent
        # float32 alone would be ~ 450 mm * 6e-8 = 3e-5 mm off; float64 refinement is far better
        assert np.abs((c.points - p) @ c.plane_normal).max() < 1e-9 * moved.extent


def test_real_flake_section(scan_path):
    mesh = load_mesh(scan_path("demoFlake1.ply"), units="mm")
    sensor = RaycastSensor(mesh)
    centre = mesh.vertices.mean(axis=0)
    p = sensor.snap_to_surface(centre + [0.0, 0.0, 40.0], APPROACH)
    for c in sensor.trace(p, planes_from_angles(APPROACH, ODD_PLANES["azimuths_deg"]), 6.0, 0.3):
        assert section_distance(mesh, c.points, c.plane_normal, p).max() <= SECTION_RTOL * mesh.extent
        assert np.linalg.norm(c.points - p, axis=1).min() < 1e-9 * mesh.extent  # through p
    # Tilted 13 deg, the second plane's approach through p meets the flake 13.8 mm before it:
    # its curve would run over that other part, not through p.
    with pytest.raises(SensingError, match=r"curve1: .* is 13.8 mm before it .* blocks the way"):
        sensor.trace(p, planes_from_angles(APPROACH, **ODD_PLANES), 6.0, 0.3)


def test_a_blocked_or_missed_reference_point_is_a_clear_error(fine_torus):
    # A point of the torus's hole, approached along its normal from across the hole.
    p, approach = np.array([25.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    planes = planes_from_angles(approach, [0.0, 60.0, 120.0])
    with pytest.raises(SensingError, match=r"curve0: .* 80 mm before it .* blocks the way from the probe's start"):
        RaycastSensor(fine_torus).trace(p, planes, 5.0, 0.25)
    # A probe starting within the hole reaches it, and every curve passes through it.
    for c in RaycastSensor(fine_torus, standoff_mm=10.0).trace(p, planes, 5.0, 0.25):
        assert np.linalg.norm(c.points - p, axis=1).min() < 0.01
    with pytest.raises(SensingError, match=r"curve0: .* is 5 mm beyond it .* without touching the mesh there"):
        RaycastSensor(fine_torus, standoff_mm=10.0).trace(p - 5.0 * approach, planes, 5.0, 0.25)


def test_snap_onto_surface_along_approach(ellipsoid):
    sensor = RaycastSensor(ellipsoid)
    for guess in ([6.0, -4.0, 30.0], [6.0, -4.0, 15.0]):  # outside, then inside the object
        p = sensor.snap_to_surface(guess, APPROACH)
        np.testing.assert_allclose(p[:2], guess[:2], atol=1e-12)
        assert mesh_distance(ellipsoid, p[None], p)[0] < ON_MESH_MM
        assert p[2] > 15.0  # the near (top) sheet, not the far one
    with pytest.raises(SensingError, match="no surface"):
        sensor.snap_to_surface([500.0, 0.0, 0.0], APPROACH)


def test_misses_shorten_curves_and_short_curves_are_named():
    saddle = builtin_mesh("saddle")
    sensor = RaycastSensor(saddle)
    p = sensor.snap_to_surface([25.0, 0.0, 10.0], APPROACH)
    planes = [SamplingPlane([0.0, 1.0, 0.0], APPROACH, "across-edge"), SamplingPlane([1.0, 0.0, 0.0], APPROACH, "along-edge")]
    res = sensor.trace_detailed(p, planes, 12.0, 0.5)
    assert res[0].n_misses > 0 and res[0].n_contacts == res[0].n_requested - res[0].n_misses
    assert res[0].curve.points[:, 0].max() <= 30.0 + 1e-9
    assert np.all(np.isfinite(res[0].curve.points))
    strict = RaycastSensor(saddle, min_points=res[0].n_contacts + 1)
    with pytest.raises(CurveTooShort, match="across-edge: .* missed the mesh"):
        strict.trace(p, planes, 12.0, 0.5)


def test_a_ray_through_a_mesh_vertex_does_not_slip_to_the_far_side(monkeypatch):
    # The reference point lies on a vertex of the built-in ellipsoid; Open3D's intersection
    # is not watertight, and the ray through it slipped between the triangles to the far
    # side, 58.7 mm deeper: one such contact made the curvature estimate 4.9 1/mm, not -0.02.
    p = np.array([-21.63311190293037, 24.88404835968738, 2.7919647616044005])
    plane = SamplingPlane(np.array([-0.1324142471505503, -0.2716848534203086, 0.9532333437168143]),
                          np.array([0.4246960000979851, -0.8845028789681134, -0.19310091816946717]))
    mesh = builtin_mesh("ellipsoid", resolution_mm=1.5)

    def deepest() -> float:
        (curve,) = RaycastSensor(mesh).trace(p, [plane], 4.5, 0.3)
        return float(np.max((curve.points - p) @ plane.approach))

    assert deepest() < 0.3  # the front surface: 0.27 mm at the ends of +-4.5 mm
    monkeypatch.setattr(sensing, "SLIP_DEPTH_STEPS", np.inf)  # no recast: the slip shows
    with pytest.raises(SensingError, match="58.7 mm beyond it"):  # (if not, the test no longer exercises the recast)
        deepest()


def test_bad_requests_rejected(ellipsoid):
    sensor = RaycastSensor(ellipsoid)
    planes = planes_from_angles(APPROACH, [0.0])
    with pytest.raises(ValueError, match="spacing_mm"):
        sensor.trace([0, 0, 20], planes, 5.0, 6.0)
    with pytest.raises(ValueError, match="half_length_mm"):
        sensor.trace([0, 0, 20], planes, -1.0, 0.5)
    with pytest.raises(ValueError, match="planes"):
        sensor.trace([0, 0, 20], [], 5.0, 0.5)
    with pytest.raises(ValueError, match="perpendicular"):
        SamplingPlane([0, 0, 1], [0, 0, -1])


# ----------------------------------------------------------------------------- effects


def test_position_noise_is_gaussian_and_seeded(ellipsoid):
    p = RaycastSensor(ellipsoid).snap_to_surface([5.0, 3.0, 25.0], APPROACH)
    planes = planes_from_angles(APPROACH, [0.0, 60.0, 120.0])
    clean = ideal(ellipsoid, p, planes, step=0.1)
    a = ideal(ellipsoid, p, planes, step=0.1, noise=PositionNoise(0.05, seed=1))
    b = ideal(ellipsoid, p, planes, step=0.1, noise=PositionNoise(0.05, seed=1))
    c = ideal(ellipsoid, p, planes, step=0.1, noise=PositionNoise(0.05, seed=2))
    err = np.concatenate([x.points - y.points for x, y in zip(a, clean)])
    assert np.std(err) == pytest.approx(0.05, rel=STAT_RTOL)
    assert abs(np.mean(err)) < 4 * 0.05 / np.sqrt(err.size)
    assert all(np.array_equal(x.points, y.points) for x, y in zip(a, b))
    assert not np.array_equal(a[0].points, c[0].points)
    # Each curve draws its own noise: the errors of two curves, sample by sample, are
    # uncorrelated (one stream for all curves would repeat the same errors on each).
    errs = [x.points - y.points for x, y in zip(a, clean)]
    n = min(len(e) for e in errs)
    for i in range(len(errs)):
        for j in range(i):
            r = np.corrcoef(errs[i][:n].ravel(), errs[j][:n].ravel())[0, 1]
            assert abs(r) < 4 / np.sqrt(3 * n), f"curves {i} and {j}: noise correlation {r:.3f}"


def test_sample_spacing_along_arc(sphere):
    p = np.array([0.0, 0.0, 30.0])
    planes = planes_from_angles(APPROACH, [0.0, 90.0])
    track = ideal(sphere, p, planes, half=20.0, step=1.0)[0]
    arc = ideal(sphere, p, planes, half=20.0, step=1.0, spacing=SampleSpacing("arc"))[0]
    t = planes_from_angles(APPROACH, [0.0])[0].track
    np.testing.assert_allclose(np.diff(track.points @ t), 1.0, atol=1e-9)  # default: along the track
    chords = np.linalg.norm(np.diff(arc.points, axis=0), axis=1)
    np.testing.assert_allclose(chords, 1.0, rtol=0.01)  # equal steps along the curve
    assert np.diff(arc.points @ t).min() < 0.95  # so the track steps shrink where it is steep
    assert section_distance(sphere, arc.points, arc.plane_normal, p).max() <= SECTION_RTOL * sphere.extent
    jit = ideal(sphere, p, planes, half=20.0, step=1.0, spacing=SampleSpacing("track", jitter_mm=0.1, seed=5))[0]
    steps = np.diff(jit.points @ t)
    assert np.std(steps) == pytest.approx(0.1 * np.sqrt(2), rel=0.3)


def test_probe_tip_traces_offset_surface(sphere):
    r = 2.0
    p = np.array([0.0, 0.0, 30.0])
    planes = planes_from_angles(APPROACH, [0.0, 75.0])
    centres = ideal(sphere, p, planes, tip=ProbeTip(r, recover_contact=False))
    contacts = ideal(sphere, p, planes, tip=ProbeTip(r, recover_contact=True))
    for cen, con in zip(centres, contacts):
        # the centre is one radius from the mesh: on the offset surface (sphere of 30 + r)
        np.testing.assert_allclose(mesh_distance(sphere, cen.points, p), r, atol=1e-4)
        np.testing.assert_allclose(np.linalg.norm(cen.points, axis=1), 30.0 + r, atol=0.01)
        # the recovered contact is on the mesh, one radius from its centre
        assert mesh_distance(sphere, con.points, p).max() < ON_MESH_MM
        np.testing.assert_allclose(np.linalg.norm(cen.points - con.points, axis=1), r, atol=1e-4)
    # a bare ray would touch the apex at z = 30; the ball's centre stops at 30 + r there
    assert np.max(centres[0].points[:, 2]) == pytest.approx(30.0 + r, abs=0.01)


def test_out_of_plane_deviation_stays_on_surface(ellipsoid):
    p = RaycastSensor(ellipsoid).snap_to_surface([5.0, 3.0, 25.0], APPROACH)
    planes = planes_from_angles(APPROACH, [0.0, 60.0, 120.0])
    curves = ideal(ellipsoid, p, planes, step=0.1, deviation=OutOfPlaneDeviation(0.2, seed=3))
    off = np.concatenate([(c.points - p) @ c.plane_normal for c in curves])
    assert np.std(off) == pytest.approx(0.2, rel=STAT_RTOL)
    assert mesh_distance(ellipsoid, np.concatenate([c.points for c in curves]), p).max() < ON_MESH_MM
    smooth = ideal(ellipsoid, p, planes, step=0.1, deviation=OutOfPlaneDeviation(0.2, correlation_mm=3.0, seed=3))[0]
    off_s = (smooth.points - p) @ smooth.plane_normal
    assert np.std(off_s) == pytest.approx(0.2, rel=0.05)  # rescaled to sigma exactly
    # correlated: neighbours nearly equal, unlike white noise
    assert np.std(np.diff(off_s)) < 0.2 * np.std(np.diff(off[: len(off_s)]))


def test_reach_limit_leaves_gaps_on_steep_parts(sphere):
    p = np.array([0.0, 0.0, 30.0])
    planes = planes_from_angles(APPROACH, [0.0, 50.0])
    limit = 30.0
    res = RaycastSensor(sphere, SensorEffects(reach=ReachLimit(limit))).trace_detailed(p, planes, 25.0, 0.5)
    for r in res:
        assert r.n_gaps > 0 and r.n_misses == 0
        pts = r.curve.points
        slope = np.degrees(np.arccos(np.clip(unit(pts) @ -APPROACH, -1, 1)))
        assert slope.max() <= limit + 1.0  # facet normals differ from the sphere's by < 1 deg
        assert np.abs(pts[:, :2]).max() <= 30.0 * np.sin(np.radians(limit + 1.0))


def test_beam_bending_error_proportional_to_force(ellipsoid):
    p = RaycastSensor(ellipsoid).snap_to_surface([5.0, 3.0, 25.0], APPROACH)
    planes = planes_from_angles(APPROACH, [0.0, 60.0])
    clean = ideal(ellipsoid, p, planes)
    one = ideal(ellipsoid, p, planes, bending=BeamBending(force_n=1.0, error_mm_per_n=0.03))
    two = ideal(ellipsoid, p, planes, bending=BeamBending(force_n=2.0, error_mm_per_n=0.03))
    for c, a, b in zip(clean, one, two):
        np.testing.assert_allclose(a.points - c.points, -0.03 * c.approach[None, :].repeat(len(c), 0), atol=1e-12)
        np.testing.assert_allclose(b.points - c.points, 2 * (a.points - c.points), atol=1e-12)
    varied = ideal(ellipsoid, p, planes, bending=BeamBending(1.0, 0.03, force_sigma_n=0.3, seed=2))[0]
    along = (clean[0].points - varied.points) @ clean[0].approach
    assert np.std(along) == pytest.approx(0.03 * 0.3, rel=0.3)


def test_inward_winding_senses_the_same(ellipsoid):
    flipped = Mesh(ellipsoid.vertices, ellipsoid.faces[:, ::-1])
    p = RaycastSensor(ellipsoid).snap_to_surface([5.0, 3.0, 25.0], APPROACH)
    assert np.allclose(RaycastSensor(flipped).snap_to_surface([5.0, 3.0, 25.0], APPROACH), p, atol=1e-12)
    planes = planes_from_angles(APPROACH, ODD_PLANES["azimuths_deg"])
    effects = dict(reach=ReachLimit(15.0))
    a = RaycastSensor(ellipsoid, SensorEffects(**effects)).trace_detailed(p, planes, 25.0, 0.5)
    b = RaycastSensor(flipped, SensorEffects(**effects)).trace_detailed(p, planes, 25.0, 0.5)
    for x, y in zip(a, b):
        assert x.n_gaps == y.n_gaps > 0
        np.testing.assert_allclose(x.curve.points, y.curve.points, atol=1e-12)


@pytest.mark.parametrize("effects", [
    {},
    # tip centres (not recovered contacts: where the ball touches two facets at once, as at
    # a slightly reflex edge of the faceted ellipsoid, the contact point is ambiguous)
    {"tip": ProbeTip(1.5, recover_contact=False), "spacing": SampleSpacing("arc")},
    {"deviation": OutOfPlaneDeviation(0.1, seed=1), "reach": ReachLimit(30.0)},
])
def test_scene_reuse_near_reference_is_exact(ellipsoid, effects):
    """A scene built around the snap's guess is reused for a trace at the snapped point."""
    reused = RaycastSensor(ellipsoid, SensorEffects(**effects))
    p = reused.snap_to_surface([6.0, -4.0, 45.0], APPROACH)  # scene origin: the guess, 25 mm away
    assert not np.array_equal(reused._scene.origin, p)
    fresh = RaycastSensor(ellipsoid, SensorEffects(**effects))
    planes = planes_from_angles(APPROACH, **ODD_PLANES)
    for a, b in zip(reused.trace(p, planes, 10.0, 0.5), fresh.trace(p, planes, 10.0, 0.5)):
        # float32 distance queries place the tip centre to ~1e-5 mm; bare contacts are float64
        np.testing.assert_allclose(a.points, b.points, atol=1e-5 if "tip" in effects else 1e-9)


# ----------------------------------------------------------------------------- parameters and messages


@pytest.mark.parametrize("make, message", [
    (lambda: PositionNoise(-0.1), "noise sigma_mm must be >= 0, got -0.1"),
    (lambda: PositionNoise(np.inf), "noise sigma_mm must be >= 0, got inf"),
    (lambda: PositionNoise(np.nan), "noise sigma_mm must be >= 0, got nan"),
    (lambda: PositionNoise(0.1, off_plane_mm=-0.1), "noise off_plane_mm must be >= 0, got -0.1"),
    (lambda: PositionNoise(0.1, off_plane_mm=np.inf), "noise off_plane_mm must be >= 0, got inf"),
    (lambda: SampleSpacing("chord"), "spacing along must be 'arc' or 'track', got 'chord'"),
    (lambda: SampleSpacing(jitter_mm=-0.1), "spacing jitter_mm must be >= 0, got -0.1"),
    (lambda: SampleSpacing(jitter_mm=np.inf), "spacing jitter_mm must be >= 0, got inf"),
    (lambda: ProbeTip(0.0), "tip radius_mm must be > 0, got 0.0"),
    (lambda: ProbeTip(np.inf), "tip radius_mm must be > 0, got inf"),
    (lambda: OutOfPlaneDeviation(-0.1), "deviation sigma_mm must be >= 0, got -0.1"),
    (lambda: OutOfPlaneDeviation(np.inf), "deviation sigma_mm must be >= 0, got inf"),
    (lambda: OutOfPlaneDeviation(0.1, correlation_mm=-1.0), "deviation correlation_mm must be >= 0, got -1.0"),
    (lambda: OutOfPlaneDeviation(0.1, correlation_mm=np.inf), "deviation correlation_mm must be >= 0, got inf"),
    (lambda: ReachLimit(0.0), "reach max_slope_deg must be in (0, 90], got 0.0"),
    (lambda: ReachLimit(90.5), "reach max_slope_deg must be in (0, 90], got 90.5"),
    (lambda: ReachLimit(np.nan), "reach max_slope_deg must be in (0, 90], got nan"),
    (lambda: BeamBending(-1.0, 0.03), "bending force_n must be >= 0, got -1.0"),
    (lambda: BeamBending(np.inf, 0.03), "bending force_n must be >= 0, got inf"),
    (lambda: BeamBending(1.0, np.inf), "bending error_mm_per_n must be finite, got inf"),
    (lambda: BeamBending(1.0, 0.03, force_sigma_n=-0.1), "bending force_sigma_n must be >= 0, got -0.1"),
    (lambda: BeamBending(1.0, 0.03, force_sigma_n=np.inf), "bending force_sigma_n must be >= 0, got inf"),
])
def test_bad_effect_parameters_are_refused_with_their_message(make, message):
    with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
        make()


def test_effect_parameters_at_their_bounds_are_accepted():
    # zero where ">= 0" is documented, values below 1 where "> 0" is, and the inclusive 90 deg
    assert not PositionNoise(0.0).active
    assert PositionNoise(0.0, off_plane_mm=0.5).active and not PositionNoise(0.1, off_plane_mm=0.0).off_plane_mm
    assert SampleSpacing("track", jitter_mm=0.0).jitter_mm == 0.0
    assert ProbeTip(0.5).radius_mm == 0.5
    assert OutOfPlaneDeviation(0.0, correlation_mm=0.0).sigma_mm == 0.0
    assert ReachLimit(0.5).max_slope_deg == 0.5 and ReachLimit(90.0).max_slope_deg == 90.0
    assert BeamBending(0.0, 0.0).force_n == 0.0 and BeamBending(0.5, -0.02, force_sigma_n=0.0).error_mm_per_n == -0.02


def test_bad_planes_and_points_are_named():
    with pytest.raises(ValueError, match=r"^c7: normal must be a non-zero direction, got \[0.0, 0.0, 0.0\]$"):
        SamplingPlane([0.0, 0.0, 0.0], APPROACH, "c7")
    with pytest.raises(ValueError, match=r"^c7: approach contains NaN or inf: \[nan, 0.0, -1.0\]$"):
        SamplingPlane([1.0, 0.0, 0.0], [np.nan, 0.0, -1.0], "c7")
    sensor = RaycastSensor(builtin_mesh("ellipsoid"))
    with pytest.raises(ValueError, match=r"^point must have shape \(3,\), got \(2,\)$"):
        sensor.snap_to_surface([1.0, 2.0], APPROACH)
    with pytest.raises(ValueError, match=r"^approach must be a non-zero direction, got \[0.0, 0.0, 0.0\]$"):
        sensor.snap_to_surface([1.0, 2.0, 3.0], [0.0, 0.0, 0.0])


def test_curve_too_short_message_names_every_short_curve():
    saddle = builtin_mesh("saddle")
    sensor = RaycastSensor(saddle, min_points=40)
    p = sensor.snap_to_surface([25.0, 0.0, 10.0], APPROACH)
    planes = [SamplingPlane([0.0, 1.0, 0.0], APPROACH, "across"), SamplingPlane([1.0, 0.0, 0.0], APPROACH, "along"),
              SamplingPlane([0.0, 1.0, 0.0], APPROACH, "again")]
    (a, b, c) = sensor.trace_detailed(p, planes, 12.0, 0.5)
    assert (a.n_requested, a.n_misses, a.too_short, b.n_contacts, b.too_short) == (49, a.n_requested - a.n_contacts, True, 49, False)
    part = f"{a.n_contacts} contacts of 49 requested ({a.n_misses} missed the mesh, 0 beyond the reach limit), need 40"
    with pytest.raises(CurveTooShort, match="^" + re.escape(f"curve too short: across: {part}; again: {part}") + "$") as err:
        sensor.trace(p, planes, 12.0, 0.5)
    assert [r.name for r in err.value.results] == ["across", "again"]


# ----------------------------------------------------------------------------- snapping and the scene


def test_snap_picks_the_nearer_of_the_surfaces_around_the_point(ellipsoid):
    sensor = RaycastSensor(ellipsoid)
    semi = np.array([40.0, 30.0, 20.0])  # the built-in ellipsoid's semi-axes
    z = 20.0 * np.sqrt(1.0 - (6.0 / 40.0) ** 2 - (4.0 / 30.0) ** 2)  # its sheets at x = 6, y = -4
    # inside, nearer the far (bottom) sheet than the first surface the probe meets from outside
    p = sensor.snap_to_surface([6.0, -4.0, -15.0], APPROACH)
    np.testing.assert_allclose(p[:2], [6.0, -4.0], atol=1e-12)
    assert p[2] == pytest.approx(-z, abs=0.05)  # facets lie within ~0.05 mm of the ellipsoid here
    assert mesh_distance(ellipsoid, p[None], p)[0] < ON_MESH_MM
    # below the object the ray ahead of the point misses; the one from behind still counts
    q = sensor.snap_to_surface([6.0, -4.0, -30.0], APPROACH)
    np.testing.assert_allclose(q[:2], [6.0, -4.0], atol=1e-12)
    assert mesh_distance(ellipsoid, q[None], q)[0] < ON_MESH_MM
    assert abs(np.sum((q / semi) ** 2) - 1.0) < 0.01


def test_scene_is_rebuilt_only_when_the_reference_moves_beyond_rebase(sphere):
    sensor = RaycastSensor(sphere)
    first = np.array([0.0, 0.0, 40.0])
    sensor.snap_to_surface(first, APPROACH)
    np.testing.assert_array_equal(sensor._scene.origin, first)
    built = sensor._scene
    near = first + [0.4 * sensing.REBASE_MM, 0.0, 0.0]
    assert sensor.snap_to_surface(near, APPROACH)[2] > 0.0
    assert sensor._scene is built  # within REBASE_MM of the scene's origin: kept
    far = np.array([0.0, 0.0, -40.0])  # 80 mm from the origin
    assert sensor.snap_to_surface(far, -APPROACH)[2] == pytest.approx(-30.0, abs=0.01)
    assert sensor._scene is not built
    np.testing.assert_array_equal(sensor._scene.origin, far)


# ----------------------------------------------------------------------------- effects, further


def test_position_noise_off_plane_sigma_replaces_the_normal_component():
    n = unit(np.array([1.0, 2.0, 2.0]))
    m = 4000  # the sample std of 4000 Gaussian draws is within ~1.1 % (one sigma) of sigma
    iso = PositionNoise(0.05).sample(np.random.default_rng(11), m, n)
    e = PositionNoise(0.05, off_plane_mm=0.3).sample(np.random.default_rng(11), m, n)
    in_plane = np.eye(3) - np.outer(n, n)
    np.testing.assert_allclose(e @ in_plane, iso @ in_plane, rtol=0.0, atol=1e-15)  # kept exactly
    along = e @ n
    assert np.std(along) == pytest.approx(0.3, rel=0.05)
    assert abs(np.mean(along)) < 4 * 0.3 / np.sqrt(m)
    assert abs(np.corrcoef(along, iso @ n)[0, 1]) < 4 / np.sqrt(m)  # a fresh draw, not the old one
    flat = PositionNoise(0.05, off_plane_mm=0.0).sample(np.random.default_rng(11), m, n)
    np.testing.assert_allclose(flat, iso @ in_plane, rtol=0.0, atol=1e-15)


def test_in_plane_noise_keeps_contacts_in_their_planes(ellipsoid):
    p = RaycastSensor(ellipsoid).snap_to_surface([5.0, 3.0, 25.0], APPROACH)
    planes = planes_from_angles(APPROACH, [0.0, 60.0, 120.0])
    clean = ideal(ellipsoid, p, planes, step=0.1)
    noisy = ideal(ellipsoid, p, planes, step=0.1, noise=PositionNoise(0.05, seed=4, off_plane_mm=0.0))
    for c, x in zip(clean, noisy):
        assert np.abs((x.points - p) @ x.plane_normal).max() < 1e-9
        assert np.std(x.points - c.points) * np.sqrt(3.0 / 2.0) == pytest.approx(0.05, rel=STAT_RTOL)


def test_reach_limit_keeps_contacts_up_to_the_limit_on_a_small_facetted_sphere():
    # facets of about 0.1 mm^2, so the face normals' scale matters if they are not unit
    small = trimesh.creation.icosphere(subdivisions=4, radius=5.0)
    mesh = Mesh(small.vertices, small.faces)
    limit = 30.0
    (r,) = RaycastSensor(mesh, SensorEffects(reach=ReachLimit(limit))).trace_detailed(
        [0.0, 0.0, 5.0], planes_from_angles(APPROACH, [0.0]), 4.5, 0.05)
    assert r.n_misses == 0 and r.n_gaps + r.n_contacts == r.n_requested
    x = np.abs(r.curve.points[:, 0])
    # the sphere's slope is asin(|x| / 5); facet normals differ from it by < 2 deg
    assert 5.0 * np.sin(np.radians(limit - 2.0)) <= x.max() <= 5.0 * np.sin(np.radians(limit + 2.0))


@pytest.mark.parametrize("standoff", [None, 2.8])
def test_probe_tip_centres_on_the_offset_surface_up_to_steep_slopes(sphere, standoff):
    """Slopes up to 56 deg (the ball touches 3.6 mm before the bare ray's hit), and a probe that
    starts 0.8 mm before the ball touches the apex."""
    r = 2.0
    p = np.array([0.0, 0.0, 30.0])
    half = 25.0 if standoff is None else 5.0
    sensor = RaycastSensor(sphere, SensorEffects(tip=ProbeTip(r)), standoff_mm=standoff)
    (c,) = sensor.trace(p, planes_from_angles(APPROACH, [20.0]), half, 1.0)
    assert len(c) == 2 * int(half) + 1
    np.testing.assert_allclose(mesh_distance(sphere, c.points, p), r, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(c.points, axis=1), 30.0 + r, atol=0.02)


EFFECT_STREAMS = [
    dict(noise=PositionNoise(0.05, seed=1)),
    dict(noise=PositionNoise(0.05, seed=1, off_plane_mm=0.1)),
    dict(deviation=OutOfPlaneDeviation(0.1, seed=1)),
    dict(spacing=SampleSpacing("track", jitter_mm=0.1, seed=1)),
    dict(bending=BeamBending(1.0, 0.03, force_sigma_n=0.3, seed=1)),
]


@pytest.mark.parametrize("effects", EFFECT_STREAMS)
def test_each_curve_draws_its_own_random_stream(effects):
    """Issue 19: one random stream for all curves (the same noise on every curve) must fail.

    Three curves in the same plane differ only by their random draws: each curve must draw its
    own. A curve's draws depend on the seed and its index only: not on an earlier call, nor on
    the curves before it (a stream shared by the curves would continue after the first curve's
    draws, whose number depends on its misses)."""
    saddle = builtin_mesh("saddle")
    sensor = RaycastSensor(saddle, SensorEffects(**effects))
    p = RaycastSensor(saddle).snap_to_surface([25.0, 0.0, 10.0], APPROACH)
    along = SamplingPlane([1.0, 0.0, 0.0], APPROACH, "along")
    across = SamplingPlane([0.0, 1.0, 0.0], APPROACH, "across")  # runs over the mesh's edge: misses
    same = sensor.trace(p, [along, along, along], 8.0, 0.2)
    for i in range(3):
        for j in range(i):
            assert not np.allclose(same[i].points, same[j].points, rtol=0.0, atol=1e-6), f"curves {i}, {j}"
    again = sensor.trace(p, [along, along, along], 8.0, 0.2)
    assert all(np.array_equal(x.points, y.points) for x, y in zip(same, again))
    first, second = sensor.trace_detailed(p, [across, along], 8.0, 0.2)
    assert first.n_misses > 0
    np.testing.assert_array_equal(second.curve.points, same[1].points)


def test_sampling_plane_normalises_and_projects_its_directions():
    pl = SamplingPlane([0.0, 0.0, 2.0], [3.0, 0.0, -3.0], "c")
    np.testing.assert_allclose(pl.normal, [0.0, 0.0, 1.0], rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(pl.approach, [1.0, 0.0, 0.0], rtol=0.0, atol=1e-15)  # the in-plane part, unit
    np.testing.assert_allclose(pl.track, [0.0, 1.0, 0.0], rtol=0.0, atol=1e-15)  # normal x approach


def test_bad_sensor_arguments_are_refused_with_their_message(ellipsoid):
    cases = [
        (lambda: RaycastSensor("mesh.ply"), "mesh must be a toolkit.mesh.Mesh, got str"),
        (lambda: RaycastSensor(ellipsoid, {"noise": None}), "effects must be a SensorEffects, got dict"),
        (lambda: RaycastSensor(ellipsoid, standoff_mm=0.0), "standoff_mm must be > 0, got 0.0"),
        (lambda: RaycastSensor(ellipsoid, standoff_mm=-1), "standoff_mm must be > 0, got -1"),
        (lambda: RaycastSensor(ellipsoid, standoff_mm=np.inf), "standoff_mm must be > 0, got inf"),
        (lambda: RaycastSensor(ellipsoid, min_points=0), "min_points must be >= 1, got 0"),
    ]
    for make, message in cases:
        with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
            make()


def test_sensor_defaults_and_bounds(ellipsoid):
    sensor = RaycastSensor(ellipsoid)
    assert sensor.standoff_mm == ellipsoid.extent and sensor.min_points == sensing.DEFAULT_MIN_POINTS
    assert sensor.effects == SensorEffects()
    tiny = Mesh(np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.2, 0.0]]), np.array([[0, 1, 2]]))
    assert RaycastSensor(tiny).standoff_mm == 1.0  # at least 1 mm for a mesh smaller than that
    given = RaycastSensor(ellipsoid, standoff_mm=0.5, min_points=1, nthreads=1)
    assert (given.standoff_mm, given.min_points, given.nthreads) == (0.5, 1, 1)
    # one contact is enough with min_points=1 (a probe 0.5 mm behind the surface reaches it)
    p = sensor.snap_to_surface([0.0, 0.0, 30.0], APPROACH)
    (c,) = given.trace(p, planes_from_angles(APPROACH, [0.0]), 0.3, 0.3)
    assert len(c) == 3


def test_reference_check_threshold_and_messages(sphere):
    """The ray through the reference point must touch within 0.25 of the half-length of it."""
    sensor = RaycastSensor(sphere)
    planes = planes_from_angles(APPROACH, [0.0])
    top = sensor.snap_to_surface([0.0, 0.0, 40.0], APPROACH)
    (c,) = sensor.trace(top + [0.0, 0.0, 0.3], planes, 2.0, 0.5)  # 0.3 mm off: within 0.5 mm
    assert len(c) == 9
    depth = 0.8
    with pytest.raises(SensingError, match="^" + re.escape(
            f"curve0: the probe's first contact along the approach through the reference point is {depth:.3g} mm "
            "beyond it (half-length 2 mm): the probe passes the reference point without touching the mesh "
            "there: is the point on the surface?") + "$"):
        sensor.trace(top + [0.0, 0.0, depth], planes, 2.0, 0.5)
    with pytest.raises(SensingError, match="^" + re.escape(
            f"curve0: the probe's first contact along the approach through the reference point is {depth:.3g} mm "
            f"before it (half-length 2 mm): another part of the object blocks the way from the probe's start "
            f"{sensor.standoff_mm:.3g} mm behind it; give a smaller standoff_mm or another approach") + "$"):
        sensor.trace(top - [0.0, 0.0, depth], planes, 2.0, 0.5)


def test_a_reference_ray_that_misses_is_not_checked():
    """Beyond the mesh's edge the ray through the reference point misses: the curve is what the
    other rays touched (the check concerns a ray that touches, farther away than expected)."""
    saddle = builtin_mesh("saddle")
    sensor = RaycastSensor(saddle)
    p = sensor.snap_to_surface([29.5, 0.0, 10.0], APPROACH) + [1.6, 0.0, 0.0]  # x = 31.1, the edge at 30
    (r,) = sensor.trace_detailed(p, [SamplingPlane([0.0, 1.0, 0.0], APPROACH)], 4.0, 0.5)
    assert r.n_misses == 11 and r.n_contacts == 6  # x from 27.1 to 35.1 in steps of 0.5: x <= 30 hit
    assert r.curve.points[:, 0].max() <= 30.0 + 1e-9


def test_bad_trace_requests_are_refused_with_their_message(sphere):
    sensor = RaycastSensor(sphere)
    planes = planes_from_angles(APPROACH, [0.0])
    p = [0.0, 0.0, 30.0]
    cases = [
        (([0.0, 30.0], planes, 2.0, 0.5), "reference must have shape (3,), got (2,)"),
        ((p, planes, 0.0, 0.5), "half_length_mm must be > 0, got 0.0"),
        ((p, planes, np.inf, 0.5), "half_length_mm must be > 0, got inf"),
        ((p, planes, 2.0, 0.0), "spacing_mm must be in (0, half_length_mm], got 0.0"),
        ((p, planes, 2.0, 2.5), "spacing_mm must be in (0, half_length_mm], got 2.5"),
        ((p, planes, 2.0, np.inf), "spacing_mm must be in (0, half_length_mm], got inf"),
        ((p, [], 2.0, 0.5), "planes must be a non-empty sequence of SamplingPlane"),
        ((p, [planes[0], "curve1"], 2.0, 0.5), "planes must be a non-empty sequence of SamplingPlane"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
            sensor.trace_detailed(*args)
    # the bounds themselves: a half-length under 1 mm, a spacing equal to it
    (r,) = sensor.trace_detailed(p, planes, 0.5, 0.5)
    assert r.n_requested == 3 and r.n_contacts == 3


def test_arc_spacing_puts_samples_at_whole_steps_of_arc_from_the_reference(sphere):
    """On a sphere of radius R through its apex, a point's arc from the apex is R times its
    angle there: the samples sit at every whole step of arc within the half-length, the
    reference point one of them."""
    p = np.array([0.0, 0.0, 30.0])
    plane = planes_from_angles(APPROACH, [35.0])[0]
    (r,) = RaycastSensor(sphere, SensorEffects(spacing=SampleSpacing("arc"))).trace_detailed(p, [plane], 20.0, 0.5)
    pts = r.curve.points
    arc = 30.0 * np.arctan2(pts @ plane.track, pts[:, 2])
    assert r.n_requested == 81  # -20 .. 20 mm of arc, both ends included
    # facets (edges of ~1.1 mm) lie within ~0.005 mm of the sphere; the arc is measured on them
    np.testing.assert_allclose(arc, 0.5 * np.arange(-40, 41), atol=0.02)
    assert np.linalg.norm(pts - p, axis=1).min() < 1e-9  # the sample at arc 0 is the reference


def test_jitter_is_centred_and_drawn_apart_from_the_deviation(sphere):
    p = np.array([0.0, 0.0, 30.0])
    plane = planes_from_angles(APPROACH, [0.0])[0]
    effects = SensorEffects(spacing=SampleSpacing("track", jitter_mm=0.05, seed=1), deviation=OutOfPlaneDeviation(0.1, seed=1))
    (c,) = RaycastSensor(sphere, effects).trace(p, [plane], 20.0, 0.5)
    along = (c.points - p) @ plane.track - 0.5 * np.arange(-40, 41)  # the jitter, sample by sample
    off = (c.points - p) @ plane.normal  # the deviation
    m = len(along)
    assert np.std(along) == pytest.approx(0.05, rel=0.25) and abs(np.mean(along)) < 4 * 0.05 / np.sqrt(m)
    assert abs(np.corrcoef(along, off)[0, 1]) < 4 / np.sqrt(m)  # one seed, two streams


@pytest.mark.parametrize("azimuth", [0.0, 17.0, 45.0])
def test_arc_spacing_on_a_plane_is_the_track_grid(azimuth):
    """On a flat face the arc is the track: the same 2 k + 1 samples, both ends included (the
    arc's end, summed from dense chords, can fall short of k steps by rounding)."""
    box = trimesh.creation.box(extents=[40.0, 40.0, 2.0])
    mesh = Mesh(box.vertices, box.faces)
    p = np.array([0.3, 0.2, 1.0])
    plane = planes_from_angles(APPROACH, [azimuth])[0]
    for half, step, n in [(5.0, 0.5, 21), (10.0, 0.1, 201), (7.3, 0.7, 21), (2.1, 0.3, 15)]:
        (track,) = RaycastSensor(mesh).trace(p, [plane], half, step)
        (arc,) = RaycastSensor(mesh, SensorEffects(spacing=SampleSpacing("arc"))).trace(p, [plane], half, step)
        assert len(arc) == len(track) == n
        np.testing.assert_allclose(arc.points, track.points, rtol=0.0, atol=1e-9)


def _sheet(x0: float, x1: float, z0: float, slope: float, base: int) -> tuple[list, list]:
    """A rectangle x in [x0, x1], y in [-5, 5] at height z0 + slope * x: two triangles."""
    v = [[x, y, z0 + slope * x] for x, y in [(x0, -5.0), (x1, -5.0), (x1, 5.0), (x0, 5.0)]]
    return v, [[base, base + 1, base + 2], [base, base + 2, base + 3]]


@pytest.fixture(scope="module")
def terrace() -> Mesh:
    """A sheet rising 0.1 along x with a pit 0.5 mm wide and 20 mm deep at x = 0.25 .. 0.75."""
    parts = [_sheet(-10.0, 0.25, 0.0, 0.1, 0), _sheet(0.25, 0.75, -20.0, 0.0, 4), _sheet(0.75, 10.0, 0.0, 0.1, 8)]
    return Mesh(np.concatenate([v for v, _ in parts]), np.concatenate([f for _, f in parts]))


def test_suspect_rays_are_cast_again_beside_themselves_and_the_nearest_hit_kept(terrace, monkeypatch):
    """A ray deeper than both neighbours by more than SLIP_DEPTH_STEPS samples, or missed beside
    a hit, is cast again SLIP_OFFSET steps to either side along the track, and the nearest of
    the three hits is kept. Two such faults are injected into the curve's sweep (Open3D's real
    slips are rare and depend on the mesh); the pit is real and stays."""
    real = RaycastSensor._cast_sweep
    inject: dict = {}

    def faulty(self, sc, coeffs, dirs, shift, c32=None):
        ok, t, n = real(self, sc, coeffs, dirs, shift, c32)
        if inject:  # the curve's own sweep; the recasts run as they are
            u = coeffs[:, 0]  # track coordinates from the reference point
            ok, t = ok.copy(), t.copy()
            for ui, what in inject.items():
                i = int(np.argmin(np.abs(u - ui)))
                if what == "miss":
                    ok[i] = False
                else:
                    t[i] += what
            inject.clear()
        return ok, t, n

    monkeypatch.setattr(RaycastSensor, "_cast_sweep", faulty)
    sensor = RaycastSensor(terrace)
    plane = SamplingPlane([0.0, -1.0, 0.0], APPROACH)  # track = normal x approach = +x
    assert np.allclose(plane.track, [1.0, 0.0, 0.0])
    step = 0.5
    delta = sensing.SLIP_OFFSET * step
    limit = sensing.SLIP_DEPTH_STEPS * step  # 5 mm: the injected 8 mm is beyond it, not beyond 20
    inject.update({-2.0: 8.0, -3.5: "miss"})
    (r,) = sensor.trace_detailed([0.0, 1.0, 0.0], [plane], 5.0, step)
    assert 8.0 > limit and (r.n_requested, r.n_contacts, r.n_misses) == (21, 21, 0)
    x = np.arange(-5.0, 5.25, 0.5)
    x[[3, 6]] += delta  # -3.5 and -2: the side the sheet rises to is nearer
    z = np.where(np.abs(x - 0.5) < 0.25, -20.0, 0.1 * x)  # the pit's sample is real: kept as cast
    np.testing.assert_allclose(r.curve.points, np.column_stack([x, np.ones_like(x), z]), rtol=0.0, atol=1e-9)
    # a missed ray alone (no jump in depth anywhere) is cast again too
    inject.update({-1.0: "miss"})  # at x = -5
    (r,) = sensor.trace_detailed([-4.0, 1.0, -0.4], [plane], 2.0, step)
    x = np.arange(-6.0, -1.75, 0.5)
    x[2] += delta
    np.testing.assert_allclose(r.curve.points, np.column_stack([x, np.ones_like(x), 0.1 * x]), rtol=0.0, atol=1e-9)


def test_arc_spacing_near_a_plane_edge_is_the_track_grid_too():
    """Where the curve runs off the mesh the arc is measured up to the last dense hit: the arc
    samples are the track grid's contacts, none repeated."""
    box = trimesh.creation.box(extents=[40.0, 40.0, 2.0])  # its top face ends at x = 20
    mesh = Mesh(box.vertices, box.faces)
    plane = SamplingPlane([0.0, -1.0, 0.0], APPROACH)  # track +x
    for p in ([17.2, 0.3, 1.0], [-17.2, 0.3, 1.0]):
        (track,) = RaycastSensor(mesh).trace_detailed(p, [plane], 5.0, 0.5)
        (arc,) = RaycastSensor(mesh, SensorEffects(spacing=SampleSpacing("arc"))).trace_detailed(p, [plane], 5.0, 0.5)
        assert track.n_contacts == 16
        np.testing.assert_allclose(arc.curve.points, track.curve.points, rtol=0.0, atol=1e-9)


def test_deviation_is_centred_drawn_apart_from_the_force_and_smoothed_below_one_mm(sphere):
    p = np.array([0.0, 0.0, 30.0])
    plane = planes_from_angles(APPROACH, [0.0])[0]
    effects = SensorEffects(deviation=OutOfPlaneDeviation(0.1, seed=1), bending=BeamBending(1.0, 0.03, force_sigma_n=0.3, seed=1))
    (c,) = RaycastSensor(sphere, effects).trace(p, [plane], 20.0, 0.1)
    (clean,) = RaycastSensor(sphere).trace(p, [plane], 20.0, 0.1)
    off = (c.points - p) @ plane.normal
    m = len(off)
    assert np.std(off) == pytest.approx(0.1, rel=STAT_RTOL) and abs(np.mean(off)) < 4 * 0.1 / np.sqrt(m)
    # the bending's force varies per contact (behind the surface along the approach; the
    # deviation moves the contact on the sphere by ~0.1 mm, which changes its height by < 1e-3)
    behind = (c.points - clean.points) @ plane.approach
    assert abs(np.corrcoef(behind, off)[0, 1]) < 4 / np.sqrt(m)  # one seed, two streams
    smooth = RaycastSensor(sphere, SensorEffects(deviation=OutOfPlaneDeviation(0.1, correlation_mm=0.5, seed=1)))
    (s,) = smooth.trace(p, [plane], 20.0, 0.1)
    off_s = (s.points - p) @ plane.normal
    # a Gaussian kernel of 5 samples: neighbours differ far less than white noise's sqrt(2) sigma
    assert np.std(np.diff(off_s)) < 0.5 * np.sqrt(2.0) * 0.1


def test_probe_tip_reach_is_judged_by_the_contact_normal(sphere):
    """With a tip the slope is that of the contact normal (centre minus contact): on a sphere
    the centre's own direction from the sphere's centre."""
    p = np.array([0.0, 0.0, 30.0])
    limit = 30.0
    effects = SensorEffects(tip=ProbeTip(2.0), reach=ReachLimit(limit))
    (r,) = RaycastSensor(sphere, effects).trace_detailed(p, planes_from_angles(APPROACH, [0.0]), 20.0, 0.25)
    assert r.n_gaps > 0 and r.n_gaps + r.n_contacts == r.n_requested
    slope = np.degrees(np.arccos(np.clip(unit(r.curve.points) @ -APPROACH, -1.0, 1.0)))
    assert limit - 1.5 <= slope.max() <= limit + 1.0  # facet normals differ by < 1 deg, steps 0.5 deg


def test_bending_force_is_centred_clipped_at_zero_and_drawn_apart_from_the_noise(sphere):
    p = np.array([0.0, 0.0, 30.0])
    plane = planes_from_angles(APPROACH, [0.0])[0]
    (clean,) = RaycastSensor(sphere).trace(p, [plane], 20.0, 0.05)
    bend = BeamBending(1.0, 0.03, force_sigma_n=0.3, seed=1)
    (c,) = RaycastSensor(sphere, SensorEffects(bending=bend)).trace(p, [plane], 20.0, 0.05)
    force = ((clean.points - c.points) @ plane.approach) / 0.03  # newtons, contact by contact
    m = len(force)
    # the force is 1 N +- 0.3 N (clipped at 0, which at 3.3 sigma hardly ever matters)
    assert np.std(force) == pytest.approx(0.3, rel=STAT_RTOL) and abs(np.mean(force) - 1.0) < 4 * 0.3 / np.sqrt(m)
    heavy = BeamBending(0.1, 0.03, force_sigma_n=0.3, seed=1)  # 0.1 N +- 0.3 N: mostly clipped
    (h,) = RaycastSensor(sphere, SensorEffects(bending=heavy)).trace(p, [plane], 20.0, 0.05)
    f = ((clean.points - h.points) @ plane.approach) / 0.03
    assert f.min() >= -1e-9 and np.mean(f < 1e-9) == pytest.approx(0.37, abs=0.05)  # P(z < -1/3)
    both = SensorEffects(bending=bend, noise=PositionNoise(0.05, seed=1))
    (b,) = RaycastSensor(sphere, both).trace(p, [plane], 20.0, 0.05)
    noise = (b.points - c.points).ravel()  # x, y, z of each contact in turn: the order drawn
    # one seed, two streams: the force's variation is uncorrelated with the noise, whether
    # paired contact by contact or draw by draw
    assert abs(np.corrcoef(force - 1.0, noise[0::3])[0, 1]) < 4 / np.sqrt(m)
    assert abs(np.corrcoef(force - 1.0, noise[:m])[0, 1]) < 4 / np.sqrt(m)


def test_a_sensor_reused_for_other_grids_traces_each_as_a_fresh_one(ellipsoid):
    p = RaycastSensor(ellipsoid).snap_to_surface([5.0, 3.0, 25.0], APPROACH)
    planes = planes_from_angles(APPROACH, [0.0, 60.0])
    reused = RaycastSensor(ellipsoid)
    for half, step in [(10.0, 0.5), (6.0, 0.5), (6.0, 0.25), (10.0, 0.5)]:
        fresh = RaycastSensor(ellipsoid).trace(p, planes, half, step)
        for a, b in zip(reused.trace(p, planes, half, step), fresh):
            assert len(a) == 2 * int(half / step) + 1
            np.testing.assert_array_equal(a.points, b.points)


def test_a_curve_with_exactly_min_points_is_kept_and_named_after_its_plane():
    saddle = builtin_mesh("saddle")
    p = RaycastSensor(saddle).snap_to_surface([25.0, 0.0, 10.0], APPROACH)
    plane = SamplingPlane([0.0, 1.0, 0.0], APPROACH, "across-edge")
    (r,) = RaycastSensor(saddle).trace_detailed(p, [plane], 12.0, 0.5)
    (c,) = RaycastSensor(saddle, min_points=r.n_contacts).trace(p, [plane], 12.0, 0.5)
    assert len(c) == r.n_contacts and c.name == "across-edge" and r.n_gaps == 0


def test_a_curve_without_contacts_has_no_curve_and_is_named_as_too_short():
    saddle = builtin_mesh("saddle")
    plane = SamplingPlane([1.0, 0.0, 0.0], APPROACH, "off-mesh")  # tracks along y at x = 40
    sensor = RaycastSensor(saddle)
    (r,) = sensor.trace_detailed([40.0, 0.0, 10.0], [plane], 4.0, 0.5)
    assert r.curve is None and (r.n_requested, r.n_contacts, r.n_misses, r.too_short) == (17, 0, 17, True)
    with pytest.raises(CurveTooShort, match=re.escape("off-mesh: 0 contacts of 17 requested (17 missed the mesh, 0 beyond")):
        sensor.trace([40.0, 0.0, 10.0], [plane], 4.0, 0.5)


def test_a_suspect_ray_keeps_the_recast_behind_it_along_the_track_when_that_is_nearer(terrace, monkeypatch):
    """The mirror of the case above: the track runs along -x, so the nearer recast (toward +x,
    where the sheet rises) is the one SLIP_OFFSET steps *behind* the ray along the track."""
    real = RaycastSensor._cast_sweep
    inject = {"done": False}

    def faulty(self, sc, coeffs, dirs, shift, c32=None):
        ok, t, n = real(self, sc, coeffs, dirs, shift, c32)
        if not inject["done"]:
            inject["done"] = True
            t = t.copy()
            t[int(np.argmin(np.abs(coeffs[:, 0] - 2.0)))] += 8.0  # u = 2: x = -2
        return ok, t, n

    monkeypatch.setattr(RaycastSensor, "_cast_sweep", faulty)
    plane = SamplingPlane([0.0, 1.0, 0.0], APPROACH)  # track -x
    (r,) = RaycastSensor(terrace).trace_detailed([-4.0, 1.0, -0.4], [plane], 2.0, 0.5)
    x = -4.0 - 0.5 * np.arange(-4, 5)  # u from -2 to 2
    x[8] += sensing.SLIP_OFFSET * 0.5
    np.testing.assert_allclose(r.curve.points, np.column_stack([x, np.ones_like(x), 0.1 * x]), rtol=0.0, atol=1e-9)
