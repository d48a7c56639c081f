"""Reachable surface, sampling planes, the two choosers and touching one site."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from toolkit.estimate import DegenerateSampling, check_planes
from toolkit.explore.reach import NothingReachable, ReachableSurface, reachable_surface
from toolkit.explore.site import SitePatch
from toolkit.explore.sites import NoSiteLeft, next_active, next_uniform, predicted_error, site_planes
from toolkit.explore.spec import validate_explore
from toolkit.curves import DataCurve
from toolkit.explore.touch import SiteFailed, cut_at_jumps, touch_site
from toolkit.geometry import frame_matrix, orthonormal_basis
from toolkit.mesh import Mesh, builtin_mesh, load_mesh
from toolkit.sampling_points import boundary_distance
from toolkit.sensing import planes_from_angles
from toolkit.truth import exact_truth


def spec_of(path: str = "builtin:ellipsoid", **sections) -> object:
    raw = {"mesh": {"path": path}, "sampling": {"half_length_mm": 8.0, "spacing_mm": 0.5},
           "sensor": {"noise_mm": 0.02, "seed": 1}}
    for name, values in sections.items():
        raw[name] = {**raw.get(name, {}), **values}
    return validate_explore(raw, "test.toml")


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1)))


# ----------------------------------------------------------------------------- reach


def test_whole_convex_surface_is_reachable_along_outward_normals(ellipsoid):
    r = reachable_surface(ellipsoid, spec_of(), n_samples=1500, seed=3)
    assert len(r) == 1500 and r.skipped == {"oblique": 0, "unreachable": 0, "near_boundary": 0}
    area = ellipsoid.trimesh.area
    assert r.total_area_mm2 == pytest.approx(area, rel=1e-12) and r.mesh_area_mm2 == pytest.approx(area, rel=1e-12)
    # outward: the ellipsoid's gradient direction; approaches straight in
    s = ellipsoid.surface
    grad = r.points / np.array([s.a, s.b, s.c]) ** 2
    assert np.all(np.sum(r.normals * grad, axis=1) > 0)
    assert np.allclose(r.approaches, -r.normals)
    again = reachable_surface(ellipsoid, spec_of(), n_samples=1500, seed=3)
    assert np.array_equal(again.points, r.points)  # seeded


def test_cone_and_directions_keep_what_they_allow(ellipsoid):
    cone = spec_of(approach={"cone": {"axis": [0, 0, -1], "half_angle_deg": 30}, "max_angle_deg": 20})
    r = reachable_surface(ellipsoid, cone, n_samples=2000)
    down = np.array([0.0, 0.0, -1.0])
    assert np.all(angle_deg(r.approaches, down) <= 30 + 1e-9)
    assert np.all(angle_deg(r.approaches, -r.normals) <= 20 + 1e-9)
    # convex: nothing in the way, so exactly the points facing within 30 + 20 deg of up are kept
    full = reachable_surface(ellipsoid, spec_of(), n_samples=2000)
    facing = angle_deg(-full.normals, down) <= 50
    assert len(r) == int(facing.sum()) and r.skipped["oblique"] == 2000 - len(r) and r.skipped["unreachable"] == 0
    dirs = spec_of(approach={"directions": [[0, 0, -1], [1, 0, 0]], "max_angle_deg": [40, 10]})
    r = reachable_surface(ellipsoid, dirs, n_samples=2000)
    along_down = angle_deg(r.approaches, down) < 1e-9
    along_x = angle_deg(r.approaches, np.array([1.0, 0, 0])) < 1e-9
    assert np.all(along_down | along_x) and along_down.any() and along_x.any()
    assert np.all(angle_deg(r.approaches[along_x], -r.normals[along_x]) <= 10 + 1e-9)


def _boxes() -> Mesh:
    """A 40 x 40 x 4 mm plate and, 16 mm above it, a 10 x 10 x 4 mm block shading it."""
    plate = trimesh.creation.box([40.0, 40.0, 4.0])
    block = trimesh.creation.box([10.0, 10.0, 4.0])
    block.apply_translation([0.0, 0.0, 20.0])
    both = trimesh.util.concatenate([plate, block])
    return Mesh(both.vertices, both.faces, name="boxes")


def test_something_in_the_way_is_unreachable():
    mesh = _boxes()
    spec = spec_of("boxes.ply", approach={"directions": [[0, 0, -1]], "max_angle_deg": 30})
    r = reachable_surface(mesh, spec, n_samples=6000, seed=1)
    top_plate = np.abs(r.points[:, 2] - 2.0) < 1e-9
    top_block = np.abs(r.points[:, 2] - 22.0) < 1e-9
    assert np.all(top_plate | top_block)  # sides and bottoms face away from straight down
    shaded = top_plate & (np.abs(r.points[:, 0]) < 5) & (np.abs(r.points[:, 1]) < 5)
    assert not shaded.any() and r.skipped["unreachable"] > 0
    # the shaded share of the plate's top is what the block covers: 100 of 1600 mm^2
    drawn_tops = r.skipped["unreachable"] + top_plate.sum()
    assert r.skipped["unreachable"] / drawn_tops == pytest.approx(100 / 1600, abs=0.02)


def test_nothing_reachable_says_why():
    sheet = Mesh(np.array([[0, 0, 0], [30, 0, 0], [30, 30, 0], [0, 30, 0]], float), np.array([[0, 1, 2], [0, 2, 3]]))
    sideways = spec_of("sheet.ply", approach={"directions": [[1, 0, 0]], "max_angle_deg": 30, "boundary_margin_mm": 0})
    with pytest.raises(NothingReachable, match=r"test.toml: no point of mesh .* reachable .*directions \[\[1.0, 0.0, 0.0\]\].*"
                                               r"of 1000 samples 1000 face away"):
        reachable_surface(sheet, sideways, n_samples=1000)
    # from above an open sheet is reachable (either side of it), but not within 20 mm of its edges
    above = spec_of("sheet.ply", approach={"directions": [[0, 0, -1]], "boundary_margin_mm": 0})
    r = reachable_surface(sheet, above, n_samples=1000)
    assert len(r) == 1000 and np.allclose(r.normals, [0, 0, 1])
    hole = spec_of("sheet.ply", approach={"boundary_margin_mm": 20})
    with pytest.raises(NothingReachable, match=r"1000 lie within approach.boundary_margin_mm = 20 mm of a hole"):
        reachable_surface(sheet, hole, n_samples=1000)


def test_open_bottle_keeps_away_from_its_rims():
    bottle = builtin_mesh("bottle")
    assert not bottle.report.watertight
    r = reachable_surface(bottle, spec_of("builtin:bottle", approach={"boundary_margin_mm": 6.0}), n_samples=2000)
    assert r.skipped["near_boundary"] > 0 and np.all(boundary_distance(bottle, r.points) >= 6.0)
    # the outside only: normals point away from the axis of revolution (z)
    radial = r.points[:, :2] / np.linalg.norm(r.points[:, :2], axis=1, keepdims=True)
    assert np.all(np.sum(r.normals[:, :2] * radial, axis=1) > 0)


# ----------------------------------------------------------------------------- planes


def _tangent_lines(azimuths, tilts, approach, normal):
    planes = planes_from_angles(approach, azimuths, tilts)
    pn = np.array([p.normal for p in planes])
    t = np.cross(pn, normal)
    return pn, t / np.linalg.norm(t, axis=1, keepdims=True), planes


@pytest.mark.parametrize("incidence_deg, n_curves", [(0.0, 3), (35.0, 3), (80.0, 3), (50.0, 4), (20.0, 8)])
def test_site_planes_are_normal_sections_spread_evenly(incidence_deg, n_curves):
    normal = np.array([0.2, -0.3, 0.9])
    normal /= np.linalg.norm(normal)
    e1, _ = orthonormal_basis(normal)
    tilt = np.radians(incidence_deg)
    approach = -(np.cos(tilt) * normal + np.sin(tilt) * e1)
    az, tilts = site_planes(np.zeros(3), approach, normal, 8.0, n_curves)
    assert len(az) == len(tilts) == n_curves
    pn, t, planes = _tangent_lines(az, tilts, approach, normal)
    assert np.max(np.abs(pn @ normal)) < 1e-12  # every plane contains the normal
    lines = np.degrees(np.arccos(np.clip(np.abs(t @ t.T), 0, 1)))
    step = 180.0 / n_curves
    gaps = np.sort(np.minimum(lines, 180 - lines)[np.triu_indices(n_curves, 1)])
    assert gaps[0] == pytest.approx(min(step, 180 - step * (n_curves - 1) // 1), abs=1e-9)
    assert check_planes([p.name for p in planes], pn, [p.approach for p in planes], normal) == pytest.approx(np.sqrt(2))
    if incidence_deg == 0:
        assert np.allclose(tilts, 0.0, atol=1e-12)


def test_naive_planes_about_an_oblique_approach_are_degenerate_but_site_planes_are_not():
    # the thesis's planes (60 deg apart about the approach, untilted) 80 deg off the normal:
    # the estimator rejects them; site_planes' planes pass the same check
    normal = np.array([0.0, 0.0, 1.0])
    approach = -np.array([np.sin(np.radians(80)), 0.0, np.cos(np.radians(80))])
    planes = planes_from_angles(approach, [0, 60, 120])
    with pytest.raises(DegenerateSampling):
        check_planes([p.name for p in planes], [p.normal for p in planes], [p.approach for p in planes], normal)
    az, tilts = site_planes(np.zeros(3), approach, normal, 8.0)
    planes = planes_from_angles(approach, az, tilts)
    assert check_planes([p.name for p in planes], [p.normal for p in planes], [p.approach for p in planes], normal) < 1.5


def test_check_planes_names_the_thesis_case_b():
    planes = planes_from_angles([0, 0, -1], [0, 2, 120], prefix="data")
    with pytest.raises(DegenerateSampling, match=r"tangents of data0 and data1 are only 2.00 deg apart .*thesis case \(b\)"):
        check_planes([p.name for p in planes], [p.normal for p in planes], [p.approach for p in planes], [0, 0, 1])


def test_site_planes_refuse_a_grazing_approach():
    with pytest.raises(DegenerateSampling, match=r"89.5 deg from the inward normal"):
        site_planes(np.zeros(3), [np.sin(np.radians(89.5)), 0, -np.cos(np.radians(89.5))], [0, 0, 1], 8.0)
    with pytest.raises(ValueError, match="n_curves must be an integer from 3 to 8"):
        site_planes(np.zeros(3), [0, 0, -1], [0, 0, 1], 8.0, n_curves=2)


# ----------------------------------------------------------------------------- choosers


def _grid_reach(n: int = 41, size: float = 40.0) -> ReachableSurface:
    """A flat square of samples in z = 0, normals +z (the choosers read only the samples)."""
    u = np.linspace(-size / 2, size / 2, n)
    x, y = np.meshgrid(u, u)
    pts = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    area = np.full(len(pts), (size / (n - 1)) ** 2)
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    return ReachableSurface(pts, normals, -normals, area, float(area.sum()), float(area.sum()))


def test_next_uniform_is_farthest_point_sampling(ellipsoid):
    r = reachable_surface(ellipsoid, spec_of(), n_samples=800, seed=2)
    chosen = []
    for _ in range(12):
        i = next_uniform(r, r.points[chosen])
        assert i not in chosen
        if chosen:  # brute force: the farthest from every chosen point
            d = np.linalg.norm(r.points[:, None] - r.points[chosen][None], axis=2).min(axis=1)
            assert d[i] == pytest.approx(d.max(), rel=1e-12)
        chosen.append(i)
    assert chosen[0] == 0  # none touched: the seeded draw's first sample
    mask = np.zeros(len(r), bool)
    mask[[5, 7, 9]] = True
    assert next_uniform(r, r.points[[5]], mask) in (7, 9)
    with pytest.raises(NoSiteLeft, match="no candidate site left of 800 reachable samples"):
        next_uniform(r, r.points[[5, 7, 9]], mask)


def _flat_site(site_id: str, centre, shift_mm: float = 0.0, half: float = 8.0, residual: float = 0.01) -> SitePatch:
    frame = frame_matrix(np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]),
                         np.array([centre[0], centre[1], shift_mm]))
    domain = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    return SitePatch(site_id, 0, "active", frame[:3, 3].copy(), np.array([0, 0, -1.0]), frame, 0.0, 0.0, 0.0, 0.0, 0.0,
                     {(2, 0): 0.0, (0, 2): 0.0, (1, 1): 0.0}, domain, (np.zeros((2, 3)),), residual)


def test_disagreement_of_two_shifted_patches_is_half_their_shift():
    r = _grid_reach()
    sites = [_flat_site("a", (0, 0), 0.0), _flat_site("b", (0, 0), 0.2)]
    pe = predicted_error(r, sites, 8.0)
    inside = np.all(np.abs(r.points[:, :2]) < 8 - 1e-9, axis=1)
    assert np.allclose(pe.n_patches[inside], 2) and np.all(pe.gap_mm[inside] == 0)
    assert np.allclose(pe.disagreement_mm[inside], 0.1, atol=1e-12)  # two equal weights: std = |dz| / 2
    sigma = np.sqrt(0.01**2 + 0.1**2)  # one patch's error: sqrt(n E_n^2 + D^2), E_n = 0.01 / sqrt(2)
    assert np.allclose(pe.error_mm[inside], sigma / np.sqrt(2))
    assert np.allclose(pe.score[inside], sigma * (1 / np.sqrt(2) - 1 / np.sqrt(3)))  # what a third patch takes off
    outside = np.any(np.abs(r.points[:, :2]) > 8 + 1e-9, axis=1)
    assert np.all(pe.gap_mm[outside] > 0) and np.all(pe.n_patches[outside] == 0)


def test_next_active_settles_disagreement_and_fills_holes_first():
    r = _grid_reach(61, 60.0)
    # left and right halves covered twice: on the left the patches disagree by 0.4 mm
    sites = [_flat_site(f"{side}{k}", (x, y), dz, half=10.0)
             for side, x, dz0 in (("L", -15.0, 0.4), ("R", 15.0, 0.0))
             for k, (y, dz) in enumerate(((-15.0, 0.0), (-15.0, dz0), (15.0, 0.0), (15.0, dz0)))]
    assert len(sites) == 8
    pe = predicted_error(r, sites, 10.0)
    covered = np.all(np.abs(r.points[:, :2]) < 25 - 1e-9, axis=1)
    i = next_active(r, sites, radius_mm=10.0, hole_mm=1e6)  # nothing counts as a hole: settle the disagreement
    assert r.points[i, 0] < -5 and covered[i]
    assert pe.disagreement_mm[r.points[:, 0] < -6].max() == pytest.approx(0.2, abs=1e-12)
    j = next_active(r, sites, radius_mm=10.0)  # the uncovered rim (gaps > 2.5 mm) first
    assert pe.gap_mm[j] > 2.5
    # deterministic, and never a touched point
    assert next_active(r, sites, radius_mm=10.0) == j
    touched = r.points[[j]]
    assert next_active(r, sites, radius_mm=10.0, touched_points=touched) != j
    mask = np.zeros(len(r), bool)
    mask[j] = True
    with pytest.raises(NoSiteLeft):
        next_active(r, sites, mask, touched_points=touched)
    assert next_active(r, [], touched_points=touched) == next_uniform(r, touched)


def test_active_on_a_touched_ellipsoid_goes_beyond_the_patches(ellipsoid):
    spec = spec_of()
    r = reachable_surface(ellipsoid, spec, n_samples=1500)
    sites = []
    for k in range(3):
        i = next_active(r, sites)
        sites.append(touch_site(ellipsoid, None, spec, r.points[i], r.approaches[i], site_id=f"s{k}", order=k,
                                strategy="active", normal_guess=r.normals[i]))
    pe = predicted_error(r, sites, 8.0)
    i = next_active(r, sites)
    assert pe.gap_mm[i] > 0 and pe.n_patches[i] == 0
    # the predicted error grows away from the patches
    far = pe.gap_mm > 20
    near = pe.n_patches >= 1
    assert pe.error_mm[far].min() > pe.error_mm[near].max()


# ----------------------------------------------------------------------------- touch


def test_touch_site_recovers_the_exact_patch(ellipsoid):
    spec = spec_of(robot={})
    axes = np.array([ellipsoid.surface.a, ellipsoid.surface.b, ellipsoid.surface.c])
    point = np.array([12.0, 14.0, 0.0])
    point[2] = axes[2] * np.sqrt(1 - (point[0] / axes[0]) ** 2 - (point[1] / axes[1]) ** 2)
    truth = exact_truth(ellipsoid.surface, point)
    # approached 30 deg off the normal: the planes still are normal sections
    e1, _ = orthonormal_basis(truth.normal)
    approach = -(np.cos(np.radians(30)) * truth.normal + np.sin(np.radians(30)) * e1)
    site = touch_site(ellipsoid, None, spec, point, approach, site_id="s0", order=0, strategy="uniform",
                      normal_guess=truth.normal)
    assert site.truth["source"] == "exact"
    assert abs(site.k1 - site.truth["k1"]) < 0.05 * abs(site.truth["k2"])
    assert abs(site.k2 - site.truth["k2"]) < 0.05 * abs(site.truth["k2"])
    assert angle_deg(site.normal, np.asarray(site.truth["normal"])) < 1.0
    assert np.linalg.norm(site.point - point) < 0.2  # snapped onto the 1.5 mm mesh along the approach
    assert len(site.curves) == 3 and 0.005 < site.residual_rms_mm < 0.1 and site.radius_mm > 6.0
    assert site.robot_s is not None and 10 < site.robot_s < 200
    assert SitePatch.from_row(site.to_row()).to_row() == site.to_row()
    # the patch lies on the ellipsoid over its domain, within a tenth of a mm
    xy = site.domain * 0.7
    pts, _ = site.surface_points(xy)
    f = np.sum((pts / axes) ** 2, axis=1) - 1.0  # first-order distance f / |grad f| to the exact surface
    assert np.max(np.abs(f) / np.linalg.norm(2 * pts / axes**2, axis=1)) < 0.1


def test_each_site_has_its_own_noise_and_none_without_a_robot(ellipsoid):
    spec = spec_of()
    p, a = np.array([0.0, 0.0, 20.0]), np.array([0.0, 0.0, -1.0])
    first = touch_site(ellipsoid, None, spec, p, a, site_id="a", order=0, strategy="uniform")
    again = touch_site(ellipsoid, None, spec, p, a, site_id="a", order=0, strategy="active")
    other = touch_site(ellipsoid, None, spec, p, a, site_id="b", order=1, strategy="uniform")
    assert all(np.array_equal(c, d) for c, d in zip(first.curves, again.curves))
    assert not np.allclose(first.curves[0], other.curves[0])
    assert first.robot_s is None
    timed = spec_of(robot={})
    here = touch_site(ellipsoid, None, timed, p, a, site_id="a", order=0, strategy="uniform")
    moved = touch_site(ellipsoid, None, timed, p, a, site_id="a", order=0, strategy="uniform",
                       from_point=p + [0.0, 60.0, 0.0])
    # the 60 mm transit at the tracker's speed (20 mm/s) and no more
    assert moved.robot_s - here.robot_s == pytest.approx(60.0 / 20.0, rel=0.05)


@pytest.mark.parametrize("where, reason, message", [
    ("off", "no_surface", r"site 'x': no surface along the approach"),
    ("grazing", "degenerate", r"site 'x': no well-conditioned sampling planes: .* deg from the inward normal"),
    ("short", "curve_too_short", r"site 'x': .*min_points|site 'x': .*too short|site 'x': .*contacts"),
    # 1 mm noise: the fit's residual RMS is about 1 mm, its predicted error at p about a third of it
    ("noisy", "uncertain", r"site 'x': the patch's predicted height error is 0\.[2-4]\d* mm even at its reference "
                           r"point, over the 0\.15 mm a merged model takes"),
])
def test_failed_sites_are_named_with_their_reason(ellipsoid, where, reason, message):
    spec = spec_of(sensor={"min_points": 1000} if where == "short" else {"noise_mm": 1.0} if where == "noisy" else {})
    p, a, guess = np.array([0.0, 0.0, 20.0]), np.array([0.0, 0.0, -1.0]), None
    if where == "off":
        p = np.array([100.0, 0.0, 20.0])  # beside the object: the line along the approach misses it
    if where == "grazing":
        guess = np.array([1.0, 0.0, 0.0])
    with pytest.raises(SiteFailed, match=message) as info:
        touch_site(ellipsoid, None, spec, p, a, site_id="x", order=0, strategy="uniform", normal_guess=guess)
    assert info.value.reason == reason and info.value.site_id == "x"
    assert info.value.robot_s is None  # no robot-time model


def test_a_failed_touch_that_traced_its_curves_keeps_their_robot_time(ellipsoid):
    """An uncertain patch (1 mm noise) and curves with too few contacts have cost what the same
    site at 0.02 mm costs (the robot time depends on neither), the move from the previous site
    included; one that failed before tracing (nothing along the approach) is not timed."""
    p, a, before = np.array([0.0, 0.0, 20.0]), np.array([0.0, 0.0, -1.0]), np.array([0.0, 60.0, 20.0])
    ok = touch_site(ellipsoid, None, spec_of(robot={}), p, a, site_id="x", order=0, strategy="uniform",
                    from_point=before)
    with pytest.raises(SiteFailed) as info:
        touch_site(ellipsoid, None, spec_of(robot={}, sensor={"noise_mm": 1.0}), p, a, site_id="x", order=0,
                   strategy="uniform", from_point=before)
    assert info.value.reason == "uncertain"
    assert ok.robot_s > 60.0 / 20.0 and info.value.robot_s == pytest.approx(ok.robot_s, rel=1e-12)
    with pytest.raises(SiteFailed) as info:
        touch_site(ellipsoid, None, spec_of(robot={}, sensor={"min_points": 1000}), p, a, site_id="x", order=0,
                   strategy="uniform", from_point=before)
    assert info.value.reason == "curve_too_short" and info.value.robot_s == pytest.approx(ok.robot_s, rel=1e-12)
    with pytest.raises(SiteFailed) as info:
        touch_site(ellipsoid, None, spec_of(robot={}), np.array([100.0, 0.0, 20.0]), a, site_id="x", order=0,
                   strategy="uniform")
    assert info.value.reason == "no_surface" and info.value.robot_s is None


def test_a_site_on_a_scan_keeps_libigl_truth(scan_path):
    pear = load_mesh(scan_path("016_pear_nontextured.ply"), "m")
    spec = spec_of("016_pear_nontextured.ply", mesh={"units": "m"},
                   approach={"directions": [[0, 0, -1]], "max_angle_deg": 30})
    r = reachable_surface(pear, spec, n_samples=500)
    assert len(r) > 0 and np.all(angle_deg(r.approaches, np.array([0, 0, -1.0])) < 1e-9)
    site = touch_site(pear, None, spec, r.points[0], r.approaches[0], site_id="p0", order=0, strategy="uniform",
                      normal_guess=r.normals[0])
    assert site.truth["source"] == "libigl"
    assert angle_deg(site.normal, np.asarray(site.truth["normal"])) < 5.0


def test_a_curve_is_cut_at_the_jumps_nearest_the_reference_point():
    x = np.arange(21) * 0.5
    z = np.where((x > 2.2) & (x < 7.8), 0.0, 20.0)  # on the surface from 2.5 to 7.5 mm, 20 mm off beyond
    z[[0, 1]] = 40.0  # a second jump farther out
    curve = DataCurve(np.column_stack([x, np.zeros_like(x), z]), [0, 1.0, 0], [0, 0, -1.0], name="c")
    part, jump = cut_at_jumps(curve, np.array([5.0, 0.0, 0.0]), 0.5)
    assert part.name == "c" and jump == np.hypot(0.5, 20.0)
    np.testing.assert_array_equal(part.points, curve.points[5:16])  # x 2.5 to 7.5
    np.testing.assert_array_equal(part.plane_normal, curve.plane_normal)
    np.testing.assert_array_equal(part.approach, curve.approach)
    # from a reference point on the far part, that part (between the two jumps) is kept
    part, jump = cut_at_jumps(curve, np.array([1.0, 0.0, 20.0]), 0.5)
    np.testing.assert_array_equal(part.points, curve.points[2:5])
    assert jump == np.hypot(0.5, 20.0)
    # at the curve's first contact, up to the first jump; a curve that does not jump is itself
    assert len(cut_at_jumps(curve, curve.points[0], 0.5)[0]) == 2
    smooth = DataCurve(curve.points * [1, 1, 0], [0, 1.0, 0], [0, 0, -1.0])
    assert cut_at_jumps(smooth, np.zeros(3), 0.5) == (smooth, 0.0)
    # the limit is four times the median step (0.5 mm) or the spacing, whichever is longer: a
    # step of 1.965 mm is no jump, one of 2.256 mm is unless the spacing is over 0.564 mm
    def step(dz: float) -> DataCurve:
        return DataCurve(np.column_stack([x, np.zeros_like(x), np.where(x > 5.2, dz, 0.0)]), [0, 1.0, 0], [0, 0, -1.0])
    assert cut_at_jumps(step(1.9), np.zeros(3), 0.5)[1] == 0.0 and cut_at_jumps(step(1.9), np.zeros(3), 0.3)[1] == 0.0
    assert len(cut_at_jumps(step(2.2), np.zeros(3), 0.5)[0]) == 11
    assert cut_at_jumps(step(2.2), np.zeros(3), 0.6)[1] == 0.0


def test_a_curve_jumping_onto_another_part_is_cut_there_or_fails_the_site():
    # beside the block's shadow on the plate, some samples of a curve land on the block's top:
    # the curve is cut there, and the site is a patch of the plate
    mesh = _boxes()
    spec = spec_of("boxes.ply", approach={"directions": [[0, 0, -1]]})
    site = touch_site(mesh, None, spec, np.array([8.0, 1.0, 2.0]), np.array([0, 0, -1.0]), site_id="j", order=0,
                      strategy="uniform", normal_guess=np.array([0, 0, 1.0]))
    assert len(site.cut_points) == 3 and sum(n > 0 for n in site.cut_points) >= 1
    assert np.all(np.abs(np.vstack(site.curves)[:, 2] - 2.0) < 0.15)  # the plate's top only (noise 0.02 mm)
    assert max(abs(site.k1), abs(site.k2)) < 0.005 and angle_deg(site.normal, np.array([0, 0, 1.0])) < 0.5
    assert SitePatch.from_row(site.to_row()).cut_points == site.cut_points
    # ... unless what is left is too short for a curve
    with pytest.raises(SiteFailed, match=r"^site 'j': curve data\d jumps 20 mm between neighbouring contacts \(more "
                       r"than 4 times its median step or the spacing\): it leaves the local surface, where \d+ of its "
                       r"\d+ contacts lie, fewer than the 25 a curve needs$") as info:
        touch_site(mesh, None, spec_of("boxes.ply", approach={"directions": [[0, 0, -1]]}, sensor={"min_points": 25}),
                   np.array([8.0, 1.0, 2.0]), np.array([0, 0, -1.0]), site_id="j", order=0, strategy="uniform",
                   normal_guess=np.array([0, 0, 1.0]))
    assert info.value.reason == "curve_leaves_surface"
    # far from the block the plate is touched and flat
    site = touch_site(mesh, None, spec, np.array([-10.0, -10.0, 2.0]), np.array([0, 0, -1.0]), site_id="f", order=0,
                      strategy="uniform")
    assert max(abs(site.k1), abs(site.k2)) < 0.005 and angle_deg(site.normal, np.array([0, 0, 1.0])) < 0.5


def test_gaps_that_failed_sites_left_are_not_holes():
    r = _grid_reach(61, 60.0)
    sites = [_flat_site("a", (-15.0, 0.0), half=10.0)]
    failed = np.array([[20.0, 0.0, 0.0]])
    plain = predicted_error(r, sites, 10.0)
    seen = predicted_error(r, sites, 10.0, failed_points=failed)
    near = np.linalg.norm(r.points - failed, axis=1) <= 10.0
    assert plain.hole[near].all() and not seen.hole[near].any() and seen.hole[~near & plain.hole].all()
    assert np.allclose(seen.score[near], plain.score[near] / 2) and np.allclose(seen.score[~near], plain.score[~near])
    i = next_active(r, sites, touched_points=failed, radius_mm=10.0)
    assert np.linalg.norm(r.points[i] - failed[0]) > 10.0  # the holes elsewhere first
