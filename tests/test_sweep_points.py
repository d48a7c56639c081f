"""Reference points for sweeps (toolkit.sampling_points) against exact geometry."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.mesh import Mesh, builtin_mesh
from toolkit.sampling_points import (
    CurveCheck,
    SensorCache,
    boundary_distance,
    curve_leaves_surface,
    outward_sign,
    select_reference_points,
    surface_samples,
)

CHECK = CurveCheck((0.0, 60.0, 120.0), (0.0, 10.0, -10.0), 6.0, 0.5)
TILTED = np.array([0.1, -0.2, -1.0]) / np.linalg.norm([0.1, -0.2, -1.0])  # not axis-aligned


@pytest.fixture(scope="module")
def saddle() -> Mesh:
    return builtin_mesh("saddle")


def test_points_lie_on_the_surface_face_the_probe_and_are_spread(ellipsoid):
    sel = select_reference_points(ellipsoid, 15, TILTED, seed=2, max_incidence_deg=50, curve_checks=[CHECK])
    assert len(sel) == 15
    # on the exact ellipsoid (vertices on it; a point inside a flat triangle is within the chord sag)
    assert np.abs(ellipsoid.surface.value(sel.points)).max() < 0.05
    g = ellipsoid.surface.gradient(sel.points)
    n = g / np.linalg.norm(g, axis=1, keepdims=True)
    incidence = np.degrees(np.arccos(np.clip(-(n @ TILTED), -1, 1)))
    assert incidence.max() < 50.5  # face normals vs exact normals differ by a fraction of a degree
    assert np.allclose(sel.approaches, TILTED)
    d = np.linalg.norm(sel.points[:, None] - sel.points[None], axis=2) + np.eye(15) * 1e9
    assert d.min() == pytest.approx(sel.min_distance_mm)
    assert sel.min_distance_mm > 8.0  # spread over the ~40 x 30 mm visible cap, not clustered
    assert sel.skipped["oblique"] > 0  # the far side and the rim were rejected


def test_min_distance_stops_the_picking(ellipsoid):
    sel = select_reference_points(ellipsoid, 500, [0, 0, -1], seed=1, min_distance_mm=12.0)
    assert 3 <= len(sel) < 500 and sel.min_distance_mm >= 12.0


def test_selection_is_deterministic_per_seed(ellipsoid):
    a = select_reference_points(ellipsoid, 6, [0, 0, -1], seed=5)
    b = select_reference_points(ellipsoid, 6, [0, 0, -1], seed=5)
    c = select_reference_points(ellipsoid, 6, [0, 0, -1], seed=6)
    assert np.array_equal(a.points, b.points) and not np.array_equal(a.points, c.points)


def test_unreachable_points_are_skipped():
    """A torus seen from above: the inner hole's far wall is hidden behind the near one only at
    grazing angles, but the lower half is never reachable from above."""
    torus = builtin_mesh("torus", resolution_mm=2.0)
    sel = select_reference_points(torus, 10, [0, 0, -1], seed=0, max_incidence_deg=89, curve_checks=())
    assert np.all(sel.points[:, 2] > -1e-6)  # nothing below the equator
    # "normal" approach: each point pressed along its inward normal, the whole torus is fair game
    sel_n = select_reference_points(torus, 30, "normal", seed=0)
    assert (sel_n.points[:, 2] < 0).any()
    assert np.allclose(np.einsum("ij,ij->i", sel_n.approaches, sel_n.normals), -1.0)


def test_boundary_distance_on_the_saddle(saddle):
    centre = np.array([[0.0, 0.0, 0.0]])
    d = boundary_distance(saddle, centre)
    v = saddle.vertices
    rim = v[np.isclose(np.abs(v[:, :2]).max(axis=1), 30.0)]  # the grid's edge: |x| or |y| = 30
    nearest = np.linalg.norm(rim, axis=1).min()
    assert nearest - saddle.mean_edge_length <= d[0] <= nearest + 1e-9
    assert boundary_distance(builtin_mesh("ellipsoid"), centre)[0] == np.inf  # closed: no boundary
    sel = select_reference_points(saddle, 10, [0, 0, -1], seed=0, boundary_margin_mm=12.0)
    gaps = np.linalg.norm(sel.points[:, None] - rim[None], axis=2).min(axis=1)
    assert gaps.min() >= 12.0  # the rim vertices bound the distance to the rim from above
    assert sel.skipped["near_boundary"] > 0


def test_a_reference_point_the_probe_cannot_reach_fails_the_curve_check(fine_torus):
    # The torus's hole seen from across it: the probe's ray meets the far side first.
    hole, a = np.array([25.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    assert curve_leaves_surface(SensorCache(fine_torus).sensor(hole, a), hole, a, CHECK)


def test_curves_leaving_the_surface_are_detected(saddle):
    cache = SensorCache(saddle)
    a = np.array([0.0, 0.0, -1.0])
    edge = np.array([27.0, 0.0, float(-saddle.surface.value(np.array([[27.0, 0.0, 0.0]]))[0])])
    centre = np.zeros(3)
    long_curves = CurveCheck((0.0, 60.0, 120.0), None, 8.0, 0.5)
    assert curve_leaves_surface(cache.sensor(edge, a), edge, a, long_curves)  # runs off the edge
    assert not curve_leaves_surface(cache.sensor(centre, a), centre, a, long_curves)
    sel = select_reference_points(saddle, 8, a, seed=0, boundary_margin_mm=0.0, curve_checks=[long_curves])
    assert sel.skipped["curve_leaves_surface"] > 0
    from toolkit.sensing import RaycastSensor, planes_from_angles

    fresh = RaycastSensor(saddle)  # its own scenes: independent of the cache
    for p in sel.points:
        traced = fresh.trace_detailed(p, planes_from_angles(a, long_curves.azimuths_deg), 8.0, 0.5)
        assert all(r.n_misses == 0 and r.n_contacts == r.n_requested for r in traced)


def test_sensor_cache_is_independent_of_query_order(ellipsoid):
    """One scene per cell, built at the cell centre: the same point gives the same contacts
    whatever was traced before."""
    p = np.array([5.0, 3.0, 0.0])
    p[2] = 20.0 * np.sqrt(1 - (p[0] / 40) ** 2 - (p[1] / 30) ** 2)
    a = np.array([0.0, 0.0, -1.0])
    from toolkit.sensing import planes_from_angles

    planes = planes_from_angles(a, [0, 60, 120])
    first = SensorCache(ellipsoid)
    r1 = first.sensor(p, a).trace_detailed(p, planes, 5.0, 0.5)
    other = SensorCache(ellipsoid)
    q = np.array([-30.0, 10.0, 0.0])
    q[2] = 20.0 * np.sqrt(1 - (q[0] / 40) ** 2 - (q[1] / 30) ** 2)
    other.sensor(q, a).trace_detailed(q, planes, 5.0, 0.5)
    r2 = other.sensor(p, a).trace_detailed(p, planes, 5.0, 0.5)
    for x, y in zip(r1, r2):
        assert np.array_equal(x.curve.points, y.curve.points)
    assert len(other) >= 1


def test_inward_wound_closed_mesh_keeps_outward_normals(ellipsoid):
    flipped = Mesh(ellipsoid.vertices, ellipsoid.faces[:, ::-1], name="inward")
    assert outward_sign(ellipsoid) == 1.0 and outward_sign(flipped) == -1.0
    a = select_reference_points(flipped, 5, [0, 0, -1], seed=3)
    assert len(a) == 5 and np.all(a.normals[:, 2] > 0)  # outward = up on the top cap


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"n": 0}, "n must be an integer >= 1, got 0"),
        ({"approach": "up"}, "approach must be three numbers or 'normal', got 'up'"),
        ({"max_incidence_deg": 90}, r"max_incidence_deg must be in \(0, 90\), got 90"),
        ({"boundary_margin_mm": -1}, "boundary_margin_mm must be >= 0, got -1"),
    ],
)
def test_bad_arguments_are_named(ellipsoid, kwargs, message):
    args = {"n": 3, "approach": [0, 0, -1], **kwargs}
    with pytest.raises(ValueError, match=message):
        select_reference_points(ellipsoid, args.pop("n"), args.pop("approach"), **args)


def test_surface_samples_are_area_weighted(saddle):
    pts, normals = surface_samples(saddle, 20000, seed=0)
    # the saddle's graph over [-30, 30]^2: uniform by area -> nearly uniform in x and y
    counts, _ = np.histogram(pts[:, 0], bins=6, range=(-30, 30))
    assert counts.min() > 0.8 * counts.max()
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
