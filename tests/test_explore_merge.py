"""Merging patches into one surface and measuring it (issue 18): against exact geometry.

Exact patches of the built-in ellipsoid merge into a surface within a stated distance of the
exact surface; untouched space stays open (and a Poisson surface without the trimming would
cover it: the test can tell); the disagreement of two shifted copies of a patch is the
shift; the measures agree with direct computations; real pipeline patches at the issue's
sensor noise (0.02 mm) meet the issue's 0.1 mm mean distance.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from tests._explore_helpers import exact_site, pipeline_site, spread_points, whole_reach
from toolkit._open3d import o3d
from toolkit.analytic import exact_curvature
from toolkit.explore.measure import ModelErrors, interior_vertices, measure_model, vertex_errors
from toolkit.explore.merge import (
    MergedModel,
    MergeError,
    PatchSamples,
    fuse_samples,
    merge_patches,
    overlap,
    sample_patches,
    sample_sigma_mm,
)
from toolkit.explore.site import SitePatch
from toolkit.mesh import Mesh, builtin_mesh


@pytest.fixture(scope="module")
def ellipsoid():
    return builtin_mesh("ellipsoid", resolution_mm=1.0)


@pytest.fixture(scope="module")
def exact_sites(ellipsoid):
    """40 exact patches of radius 10 mm spread over the whole ellipsoid (40 x 30 x 20 mm)."""
    return [exact_site(ellipsoid.surface, p, order=k) for k, p in enumerate(spread_points(ellipsoid.surface, 40))]


@pytest.fixture(scope="module")
def merged(exact_sites):
    return merge_patches(exact_sites)


def surface_distance(surface, points: np.ndarray) -> np.ndarray:
    """Distance of points near an implicit surface to it, ``|F| / |grad F|`` (first order)."""
    return np.abs(surface.value(points)) / np.linalg.norm(surface.gradient(points), axis=1)


def distance_to(model: MergedModel, points: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(model.vertices.astype(np.float32)), o3d.core.Tensor(model.triangles.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def plane_site(site_id: str, origin, rotation=None, radius: float = 8.0, coefficients=None, order: int = 0) -> SitePatch:
    """A small patch (a plane unless ``coefficients`` say otherwise) with small stated errors."""
    rotation = np.eye(3) if rotation is None else rotation
    frame = np.eye(4)
    frame[:3, :3], frame[:3, 3] = rotation, origin
    angle = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    return SitePatch(site_id, order, "uniform", np.asarray(origin, float), -rotation[:, 2], frame, 0.0, 0.0, 1e-3, 1e-3,
                     1e-3, dict(coefficients or {(2, 0): 0.0}), radius * np.column_stack([np.cos(angle), np.sin(angle)]),
                     (), 0.01)


# ----------------------------------------------------------------------------- sampling


def test_samples_lie_on_their_patches_inside_their_domains(exact_sites):
    sites = exact_sites[:5]
    s = sample_patches(sites, spacing_mm=1.0)
    assert s.points.shape == s.normals.shape == (len(s), 3) and s.sigma_mm.shape == s.site.shape == (len(s),)
    for i, site in enumerate(sites):
        local = (s.points[s.site == i] - site.frame[:3, 3]) @ site.frame[:3, :3]
        assert np.max(np.abs(local[:, 2] - site.height(local[:, 0], local[:, 1]))) < 1e-9
        assert np.max(np.hypot(local[:, 0], local[:, 1])) <= site.radius_mm + 1e-9
        # a regular 12-gon of radius 10 mm has area 300 mm^2: about that many samples at 1 mm
        assert 270 <= len(local) <= 330
        assert np.min(np.linalg.norm(s.points[s.site == i] - site.point, axis=1)) < 1e-9  # p itself
    assert np.allclose(np.linalg.norm(s.normals, axis=1), 1.0)
    # outward: against each site's approach
    assert np.all(np.einsum("ij,ij->i", s.normals, np.array([sites[k].approach for k in s.site])) < 0)


def test_sample_sigma_grows_from_the_residual_at_p_with_the_stated_terms():
    site = plane_site("a", [0, 0, 0])
    sigma = sample_sigma_mm(site, np.array([[0.0, 0.0], [3.0, 4.0], [6.0, 8.0]]))
    assert sigma[0] == pytest.approx(0.01)
    r = np.array([5.0, 10.0])
    expected = np.sqrt(0.01**2 + (r * 1e-3) ** 2 + (r**2 * 1e-3 / 2) ** 2)
    assert np.allclose(sigma[1:], expected, rtol=1e-12)
    with pytest.raises(ValueError, match="spacing_mm must be a positive"):
        sample_patches([site], spacing_mm=0.0)
    with pytest.raises(ValueError, match="max_sigma_mm must be a positive"):
        sample_patches([site], max_sigma_mm=-0.1)


def test_sample_sigma_has_the_truncation_of_a_sphere_and_grows_away_from_the_curves():
    # a degree-4 patch of a sphere of radius 10 mm misses its r^6 / (16 R^5) term
    sphere = plane_site("s", [0, 0, 0], coefficients={(2, 0): -0.05, (0, 2): -0.05, (4, 0): -1.25e-4})
    sphere = dataclasses.replace(sphere, k1=-0.1, k2=-0.1, k1_std=0.0, k2_std=0.0, normal_std=0.0, residual_rms_mm=0.0)
    r = np.array([2.0, 5.0, 8.0])
    assert np.allclose(sample_sigma_mm(sphere, np.column_stack([r, 0 * r])), r**6 * 0.1**5 / 16, rtol=1e-12)
    # with data curves along x and y: a point between them is less certain than one on them
    curves = (np.column_stack([np.linspace(-8, 8, 33), np.zeros(33), np.zeros(33)]),
              np.column_stack([np.zeros(33), np.linspace(-8, 8, 33), np.zeros(33)]))
    traced = dataclasses.replace(sphere, curves=curves, residual_rms_mm=0.02)
    on, between = sample_sigma_mm(traced, np.array([[6.0, 0.0], [6.0 / np.sqrt(2), 6.0 / np.sqrt(2)]]))
    assert between > on > sample_sigma_mm(traced, np.zeros((1, 2)))[0]
    assert sample_sigma_mm(traced, np.zeros((1, 2)))[0] == pytest.approx(0.02 * np.sqrt(3 / 66))
    # the cap keeps only the samples the patch vouches for: none when even p is worse
    capped = sample_patches([traced], 0.5, max_sigma_mm=0.01)
    assert np.all(capped.sigma_mm <= 0.01) and 0 < len(capped) < len(sample_patches([traced], 0.5))
    assert len(sample_patches([traced], 0.5, max_sigma_mm=1e-3)) == 0


# ----------------------------------------------------------------------------- overlap


def test_two_copies_shifted_along_the_normal_disagree_by_the_shift():
    tilt = np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])
    curved = {(2, 0): -0.02, (0, 2): -0.01, (3, 0): 1e-4}
    a = plane_site("a", [5.0, 2.0, 1.0], tilt, coefficients=curved)
    b = plane_site("b", np.array([5.0, 2.0, 1.0]) + 0.05 * tilt[:, 2], tilt, coefficients=curved, order=1)
    s = sample_patches([a, b], spacing_mm=0.5)
    o = overlap([a, b], s)
    assert len(o.pairs) == 1
    i, j, n, rms, largest, normal_deg = o.pairs[0]
    assert (i, j) == (0, 1) and n == len(s)  # every sample of each lies over the other
    assert rms == pytest.approx(0.05, abs=1e-9) and largest == pytest.approx(0.05, abs=1e-9)
    assert normal_deg < 1e-6
    assert o.rms_mm == pytest.approx(0.05, abs=1e-9)
    assert np.allclose(o.per_sample_mm, 0.05, atol=1e-9) and o.overlapped.all()


def test_overlap_is_compared_only_where_the_other_patch_vouches():
    curves = (np.column_stack([np.linspace(-8, 8, 33), np.zeros(33), np.zeros(33)]),)
    curved = {(2, 0): -0.05, (0, 2): -0.05}
    a = dataclasses.replace(plane_site("a", [0.0, 0.0, 0.0], coefficients=curved), k1=-0.1, k2=-0.1, curves=curves)
    b = dataclasses.replace(a, site_id="b", order=1, frame=a.frame + np.pad([[0.0], [0.0], [0.03]], ((0, 1), (3, 0))))
    s = sample_patches([a, b], spacing_mm=0.5)
    everywhere = overlap([a, b], s)
    cap = 0.05
    vouched = overlap([a, b], s, max_sigma_mm=cap)
    assert 0 < vouched.pairs[0][2] < everywhere.pairs[0][2] == len(s)
    assert vouched.pairs[0][3] == pytest.approx(0.03, abs=1e-9)
    # every compared sample lies where the other patch's predicted error is within the cap
    xy = s.points[vouched.overlapped][:, :2]  # both frames are axis-aligned, 0.03 mm apart
    assert np.all(sample_sigma_mm(a, xy) <= cap + 1e-12)
    assert np.all(sample_sigma_mm(a, s.points[~vouched.overlapped][:, :2]) > cap - 1e-12)


def test_overlap_counts_only_the_shared_part_and_the_same_sheet():
    a = plane_site("a", [0.0, 0.0, 0.0])
    b = plane_site("b", [10.0, 0.0, 0.02], order=1)  # overlaps a on 6 of its 16 mm, 0.02 mm higher
    flipped = np.diag([1.0, -1.0, -1.0])
    c = plane_site("c", [0.0, 0.0, -1.0], flipped, order=2)  # the far side of a 1 mm thin plate
    far = plane_site("d", [100.0, 0.0, 0.0], order=3)
    sites = [a, b, c, far]
    s = sample_patches(sites, spacing_mm=0.5)
    o = overlap(sites, s)
    assert [p[:2] for p in o.pairs] == [(0, 1)]
    assert o.pairs[0][3] == pytest.approx(0.02, abs=1e-9)
    x_a = s.points[s.site == 0, 0]
    shared = o.overlapped[s.site == 0]
    assert shared.any() and np.all(x_a[shared] >= 2.0 - 1e-9) and not np.any(shared[x_a < 1.5])
    assert not o.overlapped[s.site >= 2].any() and np.all(o.per_sample_mm[s.site >= 2] == 0)


# ----------------------------------------------------------------------------- fusion


def test_fusion_weights_by_confidence_and_keeps_the_two_sides_apart():
    points = np.array([[0.2, 0.2, 0.2], [0.2, 0.2, 0.5], [0.3, 0.3, 0.3]])
    normals = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 0, -1.0]])
    s = PatchSamples(points, normals, np.array([0.01, 0.02, 0.01]), np.array([0, 1, 2]))
    fused, fused_n = fuse_samples(s, 1.0)
    assert len(fused) == 2  # the downward sample stays apart
    up = fused[fused_n[:, 2] > 0][0]
    assert up[2] == pytest.approx((0.2 * 4 + 0.5 * 1) / 5)  # weights 1 / sigma^2: 4 to 1
    assert np.allclose(fused[fused_n[:, 2] < 0][0], [0.3, 0.3, 0.3])


# ----------------------------------------------------------------------------- merging


def test_exact_patches_merge_into_the_ellipsoid(ellipsoid, merged, exact_sites):
    d = surface_distance(ellipsoid.surface, merged.vertices)
    assert d.mean() < 0.02 and d.max() < 0.15, (d.mean(), d.max())
    g = ellipsoid.surface.gradient(merged.vertices)
    cos = np.einsum("ij,ij->i", merged.vertex_normals, g / np.linalg.norm(g, axis=1, keepdims=True))
    assert np.percentile(cos, 1) > np.cos(np.radians(8.0))  # outward and close to the exact normal
    assert merged.n_sites == 40 and merged.samples.site.max() == 39
    assert set(merged.timing) >= {"sample", "overlap", "fuse", "poisson", "trim", "total"}
    assert merged.overlap.rms_mm < 0.005  # exact patches agree where they overlap
    o3d_mesh = merged.to_open3d()
    assert len(o3d_mesh.vertices) == len(merged.vertices) and o3d_mesh.has_vertex_normals()


def test_untouched_space_stays_open(ellipsoid, exact_sites):
    """Two clusters of sites, on the +x and -x ends: nothing is merged in between or beyond."""
    ends = [s for s in exact_sites if abs(s.point[0]) > 25.0]
    assert len(ends) >= 4 and {np.sign(s.point[0]) for s in ends} == {-1.0, 1.0}
    model = merge_patches(ends)
    probes = whole_reach(ellipsoid, 6000, seed=3).points
    gap, _ = cKDTree(model.samples.points).query(probes)
    untouched = probes[gap > 4.0]
    assert len(untouched) > 0.5 * len(probes)
    assert distance_to(model, untouched).min() > 2.0
    # the two clusters stay two pieces, and the model has an open boundary
    _, sizes, _ = model.to_open3d().cluster_connected_triangles()
    assert np.count_nonzero(np.asarray(sizes) > 20) >= 2
    assert len(interior_vertices(model, 0.0)) < len(np.unique(model.triangles))
    assert 0.5 < model.trimmed_fraction < 1.0
    # the same Poisson surface untrimmed invents surface over the untouched space
    loose = merge_patches(ends, max_gap_mm=1e3, density_quantile=0.0)
    assert np.percentile(distance_to(loose, untouched), 10) < 1.0


def test_too_few_sites_or_bad_parameters_are_named(exact_sites):
    with pytest.raises(MergeError, match="at least 3 sites, got 2"):
        merge_patches(exact_sites[:2])
    with pytest.raises(ValueError, match="poisson_depth must be an integer"):
        merge_patches(exact_sites[:3], poisson_depth=2)
    with pytest.raises(ValueError, match="density_quantile must be in"):
        merge_patches(exact_sites[:3], density_quantile=1.0)
    with pytest.raises(ValueError, match="max_gap_mm must be a positive"):
        merge_patches(exact_sites[:3], max_gap_mm=-1.0)
    noisy = [dataclasses.replace(s, residual_rms_mm=0.5) for s in exact_sites[:3]]  # exact sites keep no curves
    with pytest.raises(MergeError, match="0 samples predicted within max_sigma_mm = 0.15 mm, too few"):
        merge_patches(noisy)


# ----------------------------------------------------------------------------- measuring


def test_measures_against_the_mesh(ellipsoid, merged, exact_sites):
    reach = whole_reach(ellipsoid)
    e = measure_model(merged, exact_sites, ellipsoid, reach, covered_within_mm=1.0)
    gap, _ = cKDTree(merged.samples.points).query(reach.points)
    assert e.coverage == pytest.approx(np.mean(gap <= 1.0))
    assert e.coverage > 0.85
    err = vertex_errors(merged, ellipsoid)
    assert err.shape == (len(merged.vertices),)
    assert e.model_to_mesh_mean_mm == pytest.approx(err.mean(), rel=1e-6)
    # the 1 mm mesh's chords lie within r (1 - cos(h / 2r)) ~ 0.02 mm of the exact surface
    assert np.max(np.abs(err - surface_distance(ellipsoid.surface, merged.vertices))) < 0.03
    assert e.model_to_mesh_mean_mm < 0.03 and e.mesh_to_model_mean_mm < 0.05
    assert e.chamfer_mm == pytest.approx((e.model_to_mesh_mean_mm + e.mesh_to_model_mean_mm) / 2)
    assert e.hausdorff_mm == max(e.model_to_mesh_max_mm, e.mesh_to_model_max_mm)
    assert e.normal_deg_mean < 3.0 and e.normal_deg_p90 < 5.0
    assert e.curvature_truth == "exact" and e.curvature_rel_median < 0.1
    assert e.curvature_points == 100 and e.curvature_failed == 0
    assert e.overlap_rms_mm == merged.overlap.rms_mm and e.robot_s is None and e.n_sites == 40
    assert set(e.to_dict()) == set(ModelErrors.__dataclass_fields__)
    # a measured model still converts for its files (measuring made a Mesh of its arrays)
    assert np.array_equal(np.asarray(merged.to_open3d().vertices), merged.vertices)


def test_patches_alone_and_a_scan_without_exact_surface(ellipsoid, merged, exact_sites):
    reach = whole_reach(ellipsoid)
    alone = measure_model(None, exact_sites[:2], ellipsoid, reach, covered_within_mm=1.0)
    assert 0.0 < alone.coverage < 0.1
    assert alone.chamfer_mm is None and alone.model_to_mesh_mean_mm is None and alone.curvature_truth is None
    scan = Mesh(ellipsoid.vertices, ellipsoid.faces, name="scan")  # the same mesh, no exact surface
    e = measure_model(merged, exact_sites, scan, reach, covered_within_mm=1.0, curvature_points=50)
    assert e.curvature_truth == "libigl" and e.curvature_rel_median < 0.15
    assert e.normal_deg_mean < 3.0
    with pytest.raises(ValueError, match="covered_within_mm must be a positive"):
        measure_model(merged, exact_sites, ellipsoid, reach, covered_within_mm=0.0)


def test_pipeline_patches_at_sensor_noise_meet_the_distance_target(ellipsoid):
    """The issue's target: mean distance to the mesh below 0.1 mm at sensor noise 0.02 mm."""
    sites = [pipeline_site(ellipsoid, p, order=k) for k, p in enumerate(spread_points(ellipsoid.surface, 40))]
    for s in sites:  # the fitted patches' own curvature is close to exact
        true = exact_curvature(ellipsoid.surface, s.point[None])
        assert abs(s.k2 - true.k2[0]) < 0.1 * abs(true.k2[0]) + 2e-3
    model = merge_patches(sites)
    e = measure_model(model, sites, ellipsoid, whole_reach(ellipsoid), covered_within_mm=1.0)
    assert e.model_to_mesh_mean_mm < 0.1 and e.mesh_to_model_mean_mm < 0.1, e
    assert e.coverage > 0.7
    assert e.overlap_rms_mm > 0.0 and e.robot_s == pytest.approx(sum(1.0 + k for k in range(40)))
    # the patches' rims, which the cap leaves out, are worse: merged whole, the model is
    whole = measure_model(merge_patches(sites, max_sigma_mm=None), sites, ellipsoid, whole_reach(ellipsoid), 1.0,
                          curvature_points=0)
    assert whole.model_to_mesh_mean_mm > e.model_to_mesh_mean_mm and whole.coverage > e.coverage


def test_a_vertex_where_libigl_fails_is_skipped_and_counted(ellipsoid, merged, exact_sites, monkeypatch):
    from toolkit.explore import measure

    real, calls = measure.libigl_curvature, []

    def flaky(*args, **kwargs):
        calls.append(1)
        if len(calls) % 4 == 0:
            raise np.linalg.LinAlgError("Eigenvalues did not converge")
        return real(*args, **kwargs)

    monkeypatch.setattr(measure, "libigl_curvature", flaky)
    e = measure_model(merged, exact_sites, ellipsoid, whole_reach(ellipsoid), 1.0, curvature_points=40)
    assert e.curvature_failed == 10 and e.curvature_points == 30 and e.curvature_rel_median < 0.1
