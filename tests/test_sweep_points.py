"""Reference points for sweeps (toolkit.sampling_points) against exact geometry."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from test_sweep import SPEC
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


# ----------------------------------------------------------------------------- bounded memory


def _traces(cache, mesh, points, approach, half=8.0):
    from toolkit.sensing import planes_from_angles

    planes = planes_from_angles(approach, [0.0, 60.0, 120.0], [0.0, 15.0, -15.0])
    out = []
    for p in points:
        r = cache.sensor(p, approach).trace_detailed(p, planes, half, 0.5)
        out.append([None if x.curve is None else x.curve.points for x in r])
    return out


def _top_points(mesh, n, seed=0):
    """Points on the upper half of a mesh (touchable from above), spread over every cell."""
    pts, normals = surface_samples(mesh, 20 * n, seed)
    up = pts[normals[:, 2] > 0.5]
    return up[np.random.default_rng(seed).choice(len(up), n, replace=False)]


@pytest.fixture(scope="module")
def big_ellipsoid() -> Mesh:
    """320 x 240 x 160 mm: many cells, each crop a part of the mesh."""
    e = builtin_mesh("ellipsoid", resolution_mm=0.75)
    return Mesh(e.vertices * 4.0, e.faces, name="big ellipsoid")


def test_a_cell_scene_holds_the_triangles_near_it_not_the_whole_mesh(big_ellipsoid):
    """Fault 8: every cell's scene was a ray-casting scene of the whole mesh, never freed."""
    from toolkit.sensor_cache import BYTES_PER_FACE, REBASE_MM

    cache = SensorCache(big_ellipsoid, reach_mm=10.0)
    for p in _top_points(big_ellipsoid, 12):
        cache.sensor(p, [0, 0, -1])
    assert len(cache) >= 4
    centroids = big_ellipsoid.vertices[big_ellipsoid.faces].mean(axis=1)
    for s in cache._sensors.values():
        crop = s._scene.scene
        assert 0 < len(crop.faces) < 0.25 * len(big_ellipsoid.faces)
        assert crop.nbytes == BYTES_PER_FACE * len(crop.faces)
        near = np.linalg.norm(centroids - s.centre, axis=1) < REBASE_MM + 10.0
        assert np.isin(np.flatnonzero(near), crop.faces).all()  # every triangle of the ball is kept


def test_cache_stays_under_its_budget_and_releases_what_it_evicts(big_ellipsoid):
    import weakref

    from toolkit.sensor_cache import ScenePool

    pts = _top_points(big_ellipsoid, 16, seed=1)
    a = np.array([0.0, 0.0, -1.0])
    roomy = SensorCache(big_ellipsoid, reach_mm=10.0, pool=ScenePool(2**34))
    expected = _traces(roomy, big_ellipsoid, pts, a)
    assert roomy.pool.evictions == 0
    budget = int(1.5 * max(s.nbytes for s in roomy._sensors.values()))  # room for one cell's scene, not all
    pool = ScenePool(budget)
    tight = SensorCache(big_ellipsoid, reach_mm=10.0, pool=pool)
    scenes = []
    peak = 0
    for i in [*range(len(pts)), *range(len(pts))[::-1]]:  # every cell visited, twice, in two orders
        s = tight.sensor(pts[i], a)
        peak = max(peak, pool.live_bytes)
        scenes.append(weakref.ref(s._scene))
        for x, y in zip(_traces(tight, big_ellipsoid, [pts[i]], a)[0], expected[i]):
            assert np.array_equal(x, y)  # results with eviction equal results without
    assert pool.evictions > 0 and peak <= budget
    # freed at once, by reference counting (no cycle waits for the garbage collector)
    held = {id(s._scene) for s in tight._sensors.values() if s._scene is not None}
    alive = {id(r()) for r in scenes if r() is not None}
    assert alive == held and pool.live_bytes <= budget  # what was evicted is freed


def test_results_on_a_crop_equal_the_whole_mesh_where_other_parts_block_the_probe(fine_torus, saddle):
    """A ray that a triangle left out of the crop could stop goes to the whole mesh: the torus
    seen along x (across its hole, or past its near wall), a saddle's curves running off its
    edge. Same contacts, same errors, as a sensor on the whole mesh with the same origin
    (the crop alone would give contacts where the whole mesh reports the near wall)."""
    from toolkit.sensing import RaycastSensor, SensingError, planes_from_angles

    cases = [(fine_torus, [25.0, 0.0, 0.0], [1.0, 0.0, 0.0]), (fine_torus, [-55.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
             (fine_torus, [-40.0, 0.0, 14.5], [0.3, 0.0, -1.0]), (saddle, [27.0, 0.0, 0.0], [0.0, 0.0, -1.0])]
    whole_mesh_rays = 0
    for mesh, p, a in cases:
        a = np.asarray(a) / np.linalg.norm(a)
        planes = planes_from_angles(a, [0.0, 90.0], [0.0, 20.0])
        cell = SensorCache(mesh, reach_mm=0.0).sensor(p, a)
        whole = RaycastSensor(mesh)
        whole._scene_at(cell.centre)  # the same scene origin
        outcomes = []
        for sensor in (whole, cell):
            try:
                outcomes.append([r.curve.points if r.curve is not None else None for r in sensor.trace_detailed(p, planes, 12.0, 0.5)])
            except SensingError as err:
                outcomes.append(str(err))
        # the snap's second ray starts at the point and runs through the object to its far side
        assert np.allclose(cell.snap_to_surface(p, a), whole.snap_to_surface(p, a), rtol=0.0, atol=1e-9)
        whole_mesh_rays += cell._scene.scene.full_rays
        if isinstance(outcomes[0], str):
            assert outcomes[0] == outcomes[1]
        else:
            assert len(outcomes[0]) == len(outcomes[1])
            for x, y in zip(*outcomes):
                # a ray exactly through an edge or a vertex (grid-aligned samples on the torus)
                # may be reported on either triangle by the two scenes: float64 round-off apart
                assert (x is None and y is None) or np.allclose(x, y, rtol=0.0, atol=1e-9)
    assert whole_mesh_rays > 0  # the crop alone would not have done


def _scene(path, point, approach=(0.0, 0.0, -1.0)):
    from toolkit.scene import validate_scene

    return validate_scene({"mesh": {"path": path}, "reference": {"point": list(point), "approach": list(approach)},
                           "sampling": {"azimuths_deg": [0, 60, 120], "half_length_mm": 5.0, "spacing_mm": 0.5},
                           "sensor": {"noise_mm": 0.01, "seed": 3}}, "<test>")


def test_worker_memory_stays_within_its_budget_across_meshes_and_rows_are_unchanged():
    """A worker's meshes and scenes share one budget; what is released is rebuilt the same,
    and the cell's build time is its own stage column, t_cell_s."""
    from toolkit.sweep.worker import WorkerCache, evaluate_scene, volatile

    scenes = [_scene("builtin:ellipsoid", [30.0, 0.0, 12.0]), _scene("builtin:torus", [40.0, 0.0, 15.0]),
              _scene("builtin:ellipsoid", [-30.0, 5.0, 12.0]), _scene("builtin:torus", [-40.0, 0.0, 15.0]),
              _scene("builtin:ellipsoid", [30.0, 0.0, 12.0])]
    roomy = WorkerCache(2**34)
    want = [evaluate_scene(s, cache=roomy) for s in scenes]
    from toolkit.sweep.worker import mesh_bytes

    # room for one mesh and one of its scenes, not for both meshes
    budget = int(1.2 * max(mesh_bytes(m, c) + max(s.nbytes for s in c._sensors.values()) for m, c in roomy.meshes.values()))
    assert roomy.live_bytes > budget
    tight = WorkerCache(budget)
    for scene, expected in zip(scenes, want):
        row = evaluate_scene(scene, cache=tight)
        assert tight.live_bytes <= budget
        assert {k: v for k, v in row.items() if not volatile(k)} == {k: v for k, v in expected.items() if not volatile(k)}
        assert row["status"] in ("ok", "flagged") and row["t_cell_s"] >= 0
        assert row["t_cell_s"] <= row["t_total_s"]
    assert tight.loads > roomy.loads  # a mesh was dropped and loaded again
    assert tight.pool.evictions > 0 or len(tight.meshes) == 1


# ----------------------------------------------------------------------------- scale: the client


def test_farthest_point_picking_with_a_tree_picks_what_the_full_update_picked():
    """The k-d tree update (only candidates nearer than the largest distance) against the
    former full update of every candidate at every pick: the same points in the same order."""
    from toolkit.sampling_points import _farthest_points

    class Always:  # no curve check: every pick is kept
        def sensor(self, p, a):
            return None

    rng = np.random.default_rng(7)
    pool = np.vstack([rng.normal(size=(3000, 3)) * [40, 30, 5], rng.uniform(-1, 1, (500, 3))])
    pool[10] = pool[20]  # a repeated candidate: a tie in distance
    for n, min_d in ((1, None), (150, None), (3500, None), (400, 4.0)):
        got = _farthest_points(pool, pool, n, 3, min_d, (), Always(), {"curve_leaves_surface": 0})
        dist = np.full(len(pool), np.inf)
        want: list[int] = []
        nxt = int(np.random.default_rng([3, 1]).integers(len(pool)))
        while len(want) < n and not np.isneginf(dist[nxt]):
            if want and min_d is not None and dist[nxt] < min_d:
                break
            want.append(nxt)
            dist = np.minimum(dist, np.linalg.norm(pool - pool[nxt], axis=1))
            dist[want] = -np.inf
            nxt = int(np.argmax(dist))
        assert got == want, n




@pytest.fixture()
def plan_spec(tmp_path, ellipsoid):
    import trimesh

    from toolkit.sweep import parse_sweep_spec

    egg = tmp_path / "egg.ply"
    trimesh.Trimesh(ellipsoid.vertices, ellipsoid.faces, process=False).export(str(egg))
    path = tmp_path / "plan.toml"
    # the sweep tests' tiny spec, its ellipsoid a mesh file (a file's identity is what a stored
    # plan is keyed by)
    path.write_text(SPEC.replace('path = "builtin:ellipsoid"', f'path = "{egg}"'), encoding="utf-8")
    return path, egg, parse_sweep_spec


def test_points_and_scene_files_are_stored_and_read_back_until_the_spec_or_mesh_changes(plan_spec, tmp_path):
    """The client re-chose every point at every start; now an unchanged mesh of an unchanged
    spec is read back from <out>/plan/, and only missing scene files are written."""
    from toolkit.sweep import plan_sweep

    path, egg, parse = plan_spec
    out = tmp_path / "out"
    first = plan_sweep(parse(path), out)
    assert [m.stored for m in first.meshes] == [False, False] and first.scenes_written == 12
    again = plan_sweep(parse(path), out)
    assert [m.stored for m in again.meshes] == [True, True] and again.scenes_written == 0
    assert again.jobs == first.jobs  # points read back bit for bit: the same scenes and ids
    for a, b in zip(first.meshes, again.meshes):
        assert np.array_equal(a.selection.points, b.selection.points) and a.selection.skipped == b.selection.skipped
    Path(first.jobs[0]["scene_file"]).unlink()
    assert plan_sweep(parse(path), out).scenes_written == 1  # the missing one only
    # a damaged plan file, a touched mesh file, a changed spec: chosen again
    (out / "plan" / "saddle.json").write_text('{"key": ', encoding="utf-8")
    assert [m.stored for m in plan_sweep(parse(path), out).meshes] == [False, True]
    os.utime(egg, ns=(egg.stat().st_atime_ns, egg.stat().st_mtime_ns + 10**9))
    assert [m.stored for m in plan_sweep(parse(path), out).meshes] == [True, False]
    path.write_text(path.read_text().replace("per_mesh = 3", "per_mesh = 2"), encoding="utf-8")
    changed = plan_sweep(parse(path), out)
    assert [m.stored for m in changed.meshes] == [False, False] and len(changed.jobs) == 8


def test_points_are_chosen_on_the_engine_one_job_per_mesh(plan_spec, tmp_path):
    from toolkit.sweep import plan_sweep
    from toolkit.execution.engine import InlineEngine, LocalEngine

    path, egg, parse = plan_spec
    inline = plan_sweep(parse(path), tmp_path / "a", write_scenes=False)

    class Recording(InlineEngine):
        def run(self, fn, jobs):
            self.ran = [j["id"] for j in jobs]
            self.fn = fn
            yield from super().run(fn, jobs)

    eng = Recording()
    on_engine = plan_sweep(parse(path), tmp_path / "b", write_scenes=False, engine=eng)
    assert eng.ran == ["points-saddle", "points-egg"] and eng.fn.__module__ == "toolkit.sweep.plan"
    def scenes(plan):
        return [(j["id"], j["scene"], j["columns"]) for j in plan.jobs]

    assert scenes(on_engine) == scenes(inline)
    local = plan_sweep(parse(path), tmp_path / "c", write_scenes=False, engine=LocalEngine(2))  # spawned workers
    assert scenes(local) == scenes(inline)


def test_a_mesh_whose_points_fail_is_named(plan_spec, tmp_path):
    from toolkit.sweep import PointsError, plan_sweep
    from toolkit.execution.engine import InlineEngine

    path, egg, parse = plan_spec
    path.write_text(path.read_text().replace('name = "egg"', 'name = "egg"\nunits = "m"'), encoding="utf-8")
    for engine in (None, InlineEngine()):
        with pytest.raises(PointsError, match=r"mesh egg \(.*egg.ply\): cannot choose reference points: .*"
                                              r"the mesh is 108 m across .*probably millimetres"):
            plan_sweep(parse(path), tmp_path / "out", engine=engine)
    assert (tmp_path / "out" / "plan" / "saddle.json").is_file()  # the mesh before it stays chosen
    egg.unlink()
    with pytest.raises(PointsError, match=r"mesh egg: mesh file not found: .*egg.ply"):
        plan_sweep(parse(path), tmp_path / "out")
