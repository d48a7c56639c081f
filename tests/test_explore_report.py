"""The exploration's outputs: the model's files read back, the interactive view is offline and
small, and the report carries every number it was given.

The sites are exact patches of a sphere (radius R: ``z = -r^2/2R - r^4/8R^3``, its Taylor
expansion to fourth order) and the merged model a cap of a slightly squashed sphere mesh
around them, so every distance is known in closed form.
"""

from __future__ import annotations

import dataclasses
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import trimesh

from toolkit._open3d import o3d
from toolkit.explore.export import error_colors, error_scale, write_model
from toolkit.explore.merge import MergedModel, Overlap, PatchSamples
from toolkit.explore.compare import describe_counts, describe_saving, describe_targets, sites_to_reach
from toolkit.explore.report import check_history, write_report
from toolkit.explore.site import SitePatch
from toolkit.explore.view import VIEW_FACES, NoDisplay, show, view_figure, write_view
from toolkit.mesh import Mesh

R = 20.0  # sphere radius, mm
SQUASH = 0.01  # the merged cap's z is scaled by 1 - SQUASH: its distance to the sphere is known
PATCH_R = 6.0  # patch domain radius, mm


def sphere_site(i: int, direction: np.ndarray, strategy: str = "uniform") -> SitePatch:
    """The exact (to fourth order) patch of the sphere of radius :data:`R` at ``R * direction``."""
    n = np.asarray(direction, float) / np.linalg.norm(direction)
    d1 = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    d1 /= np.linalg.norm(d1)
    frame = np.eye(4)
    frame[:3, :3] = np.column_stack([d1, np.cross(n, d1), n])
    frame[:3, 3] = R * n
    coefficients = {(2, 0): -0.5 / R, (0, 2): -0.5 / R, (4, 0): -1 / (8 * R**3), (0, 4): -1 / (8 * R**3),
                    (2, 2): -1 / (4 * R**3)}
    angles = np.radians(np.arange(0, 360, 60))
    domain = PATCH_R * np.column_stack([np.cos(angles), np.sin(angles)])
    site = SitePatch(f"s{i}", i, strategy, R * n, -n, frame, -1 / R, -1 / R, 1e-4, 1e-4, 1e-3, coefficients, domain,
                     (), 1e-4, robot_s=12.0 + i, truth={"k1": -1 / R, "k2": -1 / R, "normal": n.tolist(), "source": "exact"})
    t = np.linspace(-PATCH_R, PATCH_R, 25)
    curves = tuple(site.surface_points(np.column_stack([t * np.cos(a), t * np.sin(a)]))[0] for a in np.radians([0, 60, 120]))
    return SitePatch(**{**site.__dict__, "curves": curves})


class _Tags(HTMLParser):
    """Every tag of a page with its attributes (a script's code is not parsed for tags)."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


def external_references(html: str) -> list[str]:
    """What the page would fetch or open from elsewhere: script and stylesheet sources, and
    any src or href that is not in the page itself or a file beside it."""
    parser = _Tags()
    parser.feed(html)
    out = []
    for tag, attrs in parser.tags:
        if tag == "script" and attrs.get("src") is not None or tag == "link":
            out.append(f"<{tag} {attrs}>")
        for key in ("src", "href"):
            value = attrs.get(key) or ""
            if re.match(r"[a-z][a-z0-9+.-]*:", value, re.I) and not value.startswith("data:"):
                out.append(f"<{tag} {key}={value}>")
    return out


DIRECTIONS = [(0, 0, 1), (0.4, 0, 1), (0, 0.4, 1), (-0.4, 0, 1), (0, -0.4, 1), (0.3, 0.3, 0.8)]


def _samples(sites: list[SitePatch], spacing: float = 1.0) -> PatchSamples:
    g = np.arange(-PATCH_R, PATCH_R + 1e-9, spacing)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    xy = xy[np.hypot(xy[:, 0], xy[:, 1]) <= PATCH_R * np.cos(np.pi / 6)]  # inside the hexagon
    pts, nrm, site = [], [], []
    for i, s in enumerate(sites):
        p, n = s.surface_points(xy)
        pts.append(p)
        nrm.append(n)
        site.append(np.full(len(p), i))
    pts = np.vstack(pts)
    return PatchSamples(pts, np.vstack(nrm), np.full(len(pts), 0.001), np.concatenate(site))


@pytest.fixture(scope="module")
def scene():
    sites = [sphere_site(i, d) for i, d in enumerate(DIRECTIONS)]
    samples = _samples(sites)
    sphere = o3d.geometry.TriangleMesh.create_sphere(radius=R, resolution=60)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.triangles)
    near = np.min(np.linalg.norm(v[:, None] - np.array([s.point for s in sites])[None], axis=2), axis=1) < PATCH_R
    keep = near[f].all(axis=1)
    used = np.unique(f[keep])
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    vc = v[used] * [1.0, 1.0, 1.0 - SQUASH]
    fc = remap[f[keep]]
    normals = vc / np.linalg.norm(vc, axis=1, keepdims=True)
    per = np.linspace(0, 0.002, len(samples.points))
    overlap = Overlap([(0, 1, 40, 0.0012, 0.003, 0.2), (0, 2, 35, 0.0009, 0.0021, 0.15)], 0.00105, 0.003, per, per > 0.001)
    model = MergedModel(vc, fc, normals, samples, overlap, len(sites), 0.62, {"total": 0.5})
    ico = trimesh.creation.icosphere(subdivisions=6, radius=R)  # 81920 faces: the view decimates it
    mesh = Mesh(ico.vertices, ico.faces, name="sphere")
    error = np.abs(np.linalg.norm(vc, axis=1) - R)  # exact distance of each merged vertex to the sphere
    return mesh, model, sites, error


def _history():
    def entry(n, chamfer, coverage):
        return {"n_sites": n, "coverage": coverage, "chamfer_mm": chamfer, "model_to_mesh_mean_mm": chamfer * 1.1,
                "mesh_to_model_mean_mm": chamfer * 0.9, "hausdorff_mm": 5 * chamfer, "model_to_mesh_max_mm": 5 * chamfer,
                "mesh_to_model_max_mm": 4 * chamfer, "normal_deg_mean": 10 * chamfer, "normal_deg_p90": 20 * chamfer,
                "curvature_rel_median": 0.1 / n, "curvature_rel_p90": 0.3 / n, "curvature_truth": "exact",
                "overlap_rms_mm": 0.001, "robot_s": 12.5 * n}
    return {"uniform": [entry(n, 0.4 / n, min(1.0, 0.08 * n)) for n in (3, 4, 6, 8, 12)],
            "active": [entry(n, 0.6 / n**1.5, min(1.0, 0.1 * n)) for n in (3, 4, 6, 8, 12)]}


# ----------------------------------------------------------------------------- export


def test_model_files_read_back_with_their_counts(scene, tmp_path: Path):
    mesh, model, sites, error = scene
    files = write_model(tmp_path / "out", model, sites, vertex_error=error)
    assert set(files) == {"merged_ply", "merged_obj", "patches", "curves"}
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["curves.ply", "merged.obj", "merged.ply", "patches.ply"]
    for key in ("merged_ply", "merged_obj"):
        back = trimesh.load(files[key], process=False)
        assert len(back.vertices) == len(model.vertices) and len(back.faces) == len(model.triangles), key
        assert np.allclose(back.vertices, model.vertices, atol=1e-4), key  # OBJ is text: 6 digits
        assert np.array_equal(back.faces, model.triangles), key
    colours = trimesh.load(files["merged_ply"], process=False).visual.vertex_colors[:, :3]
    expect = np.round(255 * error_colors(error, error_scale(error))).astype(int)
    assert np.max(np.abs(colours.astype(int) - expect)) <= 1  # coloured by the distance to the mesh
    assert not np.array_equal(colours[np.argmin(error)], colours[np.argmax(error)])
    patches = o3d.t.io.read_point_cloud(str(files["patches"]))
    assert np.allclose(patches.point.positions.numpy(), model.samples.points)
    assert np.array_equal(patches.point.site.numpy().ravel(), model.samples.site)
    assert np.allclose(patches.point.normals.numpy(), model.samples.normals)
    assert np.allclose(patches.point.sigma_mm.numpy().ravel(), model.samples.sigma_mm)
    curves = o3d.t.io.read_point_cloud(str(files["curves"]))
    assert np.allclose(curves.point.positions.numpy(), np.vstack([c for s in sites for c in s.curves]))
    assert np.array_equal(np.bincount(curves.point.site.numpy().ravel()), [75] * len(sites))  # 3 curves x 25 points


def test_a_vertex_error_that_does_not_match_the_model_is_named(scene, tmp_path: Path):
    mesh, model, sites, error = scene
    with pytest.raises(ValueError, match=rf"vertex_error has {len(error) - 1} values, the merged model {len(error)} vertices"):
        write_model(tmp_path, model, sites, vertex_error=error[:-1])
    with pytest.raises(ValueError, match="no site"):
        write_model(tmp_path, model, [], vertex_error=error)
    assert not any(tmp_path.iterdir())  # nothing half written


# ----------------------------------------------------------------------------- view


def test_view_is_self_contained_toggleable_and_decimated(scene, tmp_path: Path):
    mesh, model, sites, error = scene
    path = write_view(tmp_path / "v" / "view.html", mesh, model, sites, error)
    html = path.read_text(encoding="utf-8")
    assert external_references(html) == []  # plotly.js is inside the page: it opens offline
    assert html.count("<script") >= 2 and "Plotly.newPlot" in html
    assert path.stat().st_size < 6.5e6  # plotly.js (4.8 MB) and the data
    fig = view_figure(mesh, model, sites, error)
    names = [t.name for t in fig.data]
    assert names[0].startswith("original mesh") and names[1].startswith("merged surface")
    assert names[2:] == ["patches (samples)", "data curves", "touched points"]
    assert all(t.showlegend is not False for t in fig.data)  # every layer has a legend entry: a click hides it
    original, merged = fig.data[0], fig.data[1]
    assert len(mesh.faces) == 81920 and len(original.i) <= 1.1 * VIEW_FACES
    assert np.allclose(np.asarray(merged.intensity), error, atol=1e-6) and merged.cmax == pytest.approx(error_scale(error))
    assert len(merged.i) == len(model.triangles)
    curves = fig.data[3]
    assert np.sum(np.isnan(np.asarray(curves.x, float))) == 3 * len(sites)  # each curve is its own line
    patches = fig.data[2]
    assert np.array_equal(np.asarray(patches.marker.color), model.samples.site)  # coloured by site
    assert len(patches.marker.colorscale) == len(sites) and patches.marker.cmax == len(sites) - 1


def test_a_large_merged_surface_is_decimated_in_the_view_keeping_its_errors(scene, monkeypatch):
    mesh, model, sites, error = scene
    monkeypatch.setattr("toolkit.explore.view.VIEW_MERGED_FACES", 800)
    merged = view_figure(mesh, model, sites, error).data[1]
    assert len(merged.i) <= 880 < len(model.triangles)
    v = np.column_stack([merged.x, merged.y, merged.z])  # float32: nearest up to ties within 1e-4 mm
    dist = np.linalg.norm(v[:, None] - model.vertices[None], axis=2)
    tied = dist <= dist.min(axis=1, keepdims=True) + 1e-4
    shows = np.abs(np.asarray(merged.intensity)[:, None] - error[None]) < 1e-6
    assert np.all(np.any(tied & shows, axis=1))  # each shows the error of its nearest merged vertex
    assert merged.name == f"merged surface ({len(merged.i)} of {len(model.triangles)} triangles)"


def test_show_without_a_display_points_at_the_html_view(scene, monkeypatch):
    mesh, model, sites, _ = scene
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    with pytest.raises(NoDisplay, match=r"no display.*view\.html"):
        show(mesh, model, sites, html="out/view.html")


# ----------------------------------------------------------------------------- report


def test_report_numbers_equal_the_inputs_and_the_page_is_self_contained(scene, tmp_path: Path):
    mesh, model, sites, error = scene
    sites = [dataclasses.replace(sites[0], cut_points=(0, 3, 4)), *sites[1:]]  # the first site's curves jumped
    out = tmp_path / "ellipsoid"
    files = write_model(out, model, sites, vertex_error=error)
    view = write_view(out / "view.html", mesh, model, sites, error)
    history = _history()
    numbers = {"seed": 3, "timing_s": {"touch": 4.25, "merge": 0.75}, "spec": {"budget": {"sites": 12}}}
    page = write_report(out, spec_name="ellipsoid", mesh=mesh, history=history, model=model, sites=sites,
                        vertex_error=error, numbers=numbers, view=view, files=files)
    assert page == out / "report.html" and not (out / "index.html").exists()
    data = json.loads((out / "numbers.json").read_text())
    assert data["history"] == history and data["numbers"] == numbers
    assert data["final"] == {s: e[-1] for s, e in history.items()}
    assert data["model"]["vertices"] == len(model.vertices) and data["model"]["triangles"] == len(model.triangles)
    assert data["model"]["trimmed_fraction"] == 0.62
    assert data["model"]["overlap"]["pairs"][0] == {"i": 0, "j": 1, "n_points": 40, "rms_mm": 0.0012, "max_mm": 0.003,
                                                    "normal_deg": 0.2}
    assert data["model"]["vertex_error_mm"]["max"] == pytest.approx(R * SQUASH, rel=1e-3)  # the cap's top: R * squash
    rows = data["tables"]["sites"]["rows"]
    assert [r["site_id"] for r in rows] == [s.site_id for s in sites]
    assert rows[0]["k1_per_mm"] == pytest.approx(-1 / R) and rows[0]["dk_per_mm"] == 0.0
    assert [r["cut"] for r in rows] == [7] + [0] * (len(sites) - 1)
    final = {r["strategy"]: r for r in data["tables"]["final"]["rows"]}
    assert final["active"]["chamfer_mm"] == history["active"][-1]["chamfer_mm"]
    assert final["uniform"]["coverage_pct"] == pytest.approx(96.0)

    html = page.read_text(encoding="utf-8")
    imgs = re.findall(r'<img alt="([^"]+)" src="data:image/png;base64,', html)
    assert imgs == ["surfaces", "errors_vs_sites", "errors_vs_robot_s", "overlap"]
    assert "<script" not in html and external_references(html) == []
    hrefs = re.findall(r'href="([^"#]+)"', html)
    assert hrefs == ["view.html", "merged.ply", "merged.obj", "patches.ply", "curves.ply"]
    assert all((out / h).is_file() for h in hrefs)  # every link resolves beside the page
    assert "active needs" in html and "sites_to_reach" in data["tables"]


def test_sites_to_reach_compares_the_strategies_on_the_uniform_final_error():
    history = _history()
    # on the Chamfer distance alone: uniform ends at 0.4 / 12 mm, active's 0.6 / n^1.5 is below it from n = 8
    target = 0.4 / 12
    first = next(n for n in (3, 4, 6, 8, 12) if 0.6 / n**1.5 <= target)
    got = sites_to_reach(history, keys=("chamfer_mm",))
    assert got["targets"] == {"chamfer_mm": target} and got["sites"] == {"uniform": 12, "active": first}
    assert got["saving"] == pytest.approx(1 - first / 12)
    assert got["robot_s"]["active"] == 12.5 * first
    # by default the coverage must be reached too: uniform's 0.96, which active's 0.1 n reaches at 12 sites
    got = sites_to_reach(history)
    assert got["targets"] == {"coverage": pytest.approx(0.96), "chamfer_mm": target}
    assert got["sites"] == {"uniform": 12, "active": 12} and got["saving"] == 0.0
    assert describe_targets(got) == "the uniform strategy's final coverage (96.0 %) and Chamfer distance (0.0333 mm)"
    assert sites_to_reach({"active": history["active"]}) is None  # nothing to compare against
    never = {"uniform": history["uniform"], "active": [dict(e, chamfer_mm=1.0) for e in history["active"]]}
    assert sites_to_reach(never)["sites"]["active"] is None and sites_to_reach(never)["saving"] is None
    # a close model of little of the surface does not count
    small = {"uniform": history["uniform"], "active": [dict(e, chamfer_mm=0.001, coverage=0.2) for e in history["active"]]}
    assert sites_to_reach(small)["sites"]["active"] is None
    assert sites_to_reach(small, keys=("chamfer_mm",))["sites"]["active"] == 3
    # a reference that dipped to its final error before its last site is counted from the dip
    dip = [{"n_sites": 3, "chamfer_mm": 0.3}, {"n_sites": 4, "chamfer_mm": 0.1}, {"n_sites": 6, "chamfer_mm": 0.2},
           {"n_sites": 8, "chamfer_mm": 0.15}]
    got = sites_to_reach({"uniform": dip, "active": [{"n_sites": 3, "chamfer_mm": 0.14}]}, keys=("chamfer_mm",))
    assert got["targets"] == {"chamfer_mm": 0.15} and got["sites"] == {"uniform": 4, "active": 3}
    assert got["saving"] == pytest.approx(0.25)
    # entries without n_failed (an old store): the sites tried are not known
    assert got["touches"] == {"uniform": None, "active": None} and got["touch_saving"] is None


def test_sites_to_reach_counts_the_failed_touches_beside_the_sites():
    # uniform fails one touch in five, active one in two: fewer sites, more tries
    history = {s: [dict(e, n_failed=e["n_sites"] // k) for e in entries]
               for (s, entries), k in zip(_history().items(), (5, 2))}
    got = sites_to_reach(history, keys=("chamfer_mm",))
    first = got["sites"]["active"]
    assert got["sites"]["uniform"] == 12 and first < 12
    assert got["touches"] == {"uniform": 12 + 12 // 5, "active": first + first // 2}
    assert got["touch_saving"] == pytest.approx(1 - (first + first // 2) / 14)
    assert describe_counts(got, "uniform") == "12 sites (14 tried, 150 robot s)"
    assert describe_counts(got, "active") == f"{first} sites ({first + first // 2} tried, {12.5 * first:,.0f} robot s)"
    saving = 1 - first / 12
    assert describe_saving(got) == (f"{100 * saving:.0f} % fewer sites, {100 * got['touch_saving']:.0f} % fewer tried, "
                                    f"{100 * saving:.0f} % fewer robot seconds")
    # a strategy that needs more is said so, and one that never reaches has no saving
    # (uniform ends at 0.4 / 6 mm after 6 sites; 0.6 / n reaches that at 12)
    slow = [dict(e, chamfer_mm=0.6 / e["n_sites"]) for e in history["uniform"]]
    more = sites_to_reach({"uniform": history["uniform"][:3], "active": slow}, keys=("chamfer_mm",))
    assert more["sites"] == {"uniform": 6, "active": 12}
    assert describe_saving(more) == "100 % more sites, 100 % more tried, 100 % more robot seconds"
    never = sites_to_reach({"uniform": history["uniform"], "active": [dict(e, chamfer_mm=1.0) for e in history["active"]]})
    assert describe_counts(never, "active") == "never" and describe_saving(never) == ""
    assert never["touches"]["active"] is None and never["touch_saving"] is None
    # no robot-time model: the counts alone
    bare = sites_to_reach({s: [dict(e, robot_s=None) for e in h] for s, h in history.items()}, keys=("chamfer_mm",))
    assert describe_counts(bare, "uniform") == "12 sites (14 tried)"
    assert describe_saving(bare) == f"{100 * saving:.0f} % fewer sites, {100 * got['touch_saving']:.0f} % fewer tried"


def test_a_partial_model_is_reported_without_a_surface(scene, tmp_path: Path):
    mesh, _, sites, _ = scene
    history = {"uniform": [{"n_sites": 2, "coverage": 0.1, "robot_s": None}]}
    failed = {"uniform": [{"order": 2, "point": [1.0, 2.0, 3.0], "reason": "curve too short", "type": "SiteFailed",
                           "message": "site 2: curve 1 has 3 points"}]}
    page = write_report(tmp_path, spec_name="tiny", mesh=mesh, history=history, model=None, sites=sites[:2],
                        vertex_error=None, numbers={}, failed=failed, state="The exploration was interrupted.")
    html = page.read_text(encoding="utf-8")
    assert "<b>The exploration was interrupted.</b>" in html
    assert "site #2 at (1.00, 2.00, 3.00) mm: curve too short: site 2: curve 1 has 3 points" in html  # listed
    data = json.loads((tmp_path / "numbers.json").read_text())
    assert data["failed"] == failed and data["tables"]["final"]["rows"][0]["failed"] == 1
    data = json.loads((tmp_path / "numbers.json").read_text())
    assert data["model"] is None and data["history"] == history and data["sites_to_reach"] is None  # no distance measured
    assert "not merged" in html and "overlap of the patches is not measured" in html
    assert re.findall(r'<img alt="([^"]+)"', html) == ["surfaces", "errors_vs_sites"]  # no robot time, no overlap


def test_bad_history_is_named():
    with pytest.raises(ValueError, match="strategy 'active': no entry"):
        check_history({"active": []})
    with pytest.raises(ValueError, match="strategy 'uniform', entry 1: no integer n_sites"):
        check_history({"uniform": [{"n_sites": 3}, {"coverage": 0.5}]})
    with pytest.raises(ValueError, match=r"n_sites must increase, got \[3, 3\]"):
        check_history({"uniform": [{"n_sites": 3}, {"n_sites": 3}]})


# ----------------------------------------------------------------------------- with the real merge


def _hemisphere_sites() -> list[SitePatch]:
    """Sphere patches at the points of a Fibonacci spiral above z = 0.1 R (18 sites)."""
    golden = (1 + 5**0.5) / 2
    out = []
    for i in range(40):
        z = 1 - (i + 0.5) / 20
        if z > 0.1:
            r, a = np.sqrt(1 - z * z), 2 * np.pi * i / golden
            out.append(sphere_site(len(out), (r * np.cos(a), r * np.sin(a), z), "active"))
    return out


def test_a_merged_model_of_the_hemisphere_goes_through_every_output(tmp_path: Path):
    from toolkit.explore.measure import vertex_errors
    from toolkit.explore.merge import merge_patches, sample_patches

    sites = _hemisphere_sites()
    model = merge_patches(sites, spacing_mm=1.0)
    ico = trimesh.creation.icosphere(subdivisions=5, radius=R)
    mesh = Mesh(ico.vertices, ico.faces, name="sphere")
    error = vertex_errors(model, mesh)
    assert np.median(error) < 0.1  # the merged surface is the sphere's (a check of the inputs, not of merge)
    files = write_model(tmp_path, model, sites, vertex_error=error)
    for key in ("merged_ply", "merged_obj"):
        back = trimesh.load(files[key], process=False)
        assert (len(back.vertices), len(back.faces)) == (len(model.vertices), len(model.triangles)), key
    assert len(o3d.t.io.read_point_cloud(str(files["patches"])).point.positions) == len(model.samples)
    view = write_view(tmp_path / "view.html", mesh, model, sites, error)
    history = {"active": [{"n_sites": len(sites), "coverage": 0.5, "chamfer_mm": float(np.mean(error)), "robot_s": None}]}
    page = write_report(tmp_path, spec_name="hemisphere", mesh=mesh, history=history, model=model, sites=sites,
                        vertex_error=error, numbers={}, files=files)
    data = json.loads((tmp_path / "numbers.json").read_text())
    assert data["model"]["overlap"]["rms_mm"] == pytest.approx(model.overlap.rms_mm)
    assert len(data["model"]["overlap"]["pairs"]) == len(model.overlap.pairs) > 0
    assert data["model"]["vertex_error_mm"]["max"] == pytest.approx(float(error.max()))
    assert 'href="view.html"' in page.read_text(encoding="utf-8") and view.is_file()

    # a partial model: the patches sampled afresh, no merged files
    partial = write_model(tmp_path / "partial", None, sites[:2], spacing_mm=0.5)
    assert set(partial) == {"patches", "curves"}
    expect = sample_patches(sites[:2], 0.5)
    cloud = o3d.t.io.read_point_cloud(str(partial["patches"]))
    assert np.allclose(cloud.point.positions.numpy(), expect.points)
    assert np.array_equal(cloud.point.site.numpy().ravel(), expect.site)
    with pytest.raises(ValueError, match="no merged model to colour"):
        write_model(tmp_path / "bad", None, sites[:2], vertex_error=error)


def test_show_with_a_display_hands_open3d_the_mesh_the_model_and_the_curves(scene, monkeypatch):
    mesh, model, sites, error = scene
    shown = {}

    def draw(geometries, **kwargs):
        shown["geometries"], shown["kwargs"] = geometries, kwargs

    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(o3d.visualization, "draw_geometries", draw)
    show(mesh, model, sites, vertex_error=error)
    wire, merged, curves, *balls = shown["geometries"]
    assert isinstance(wire, o3d.geometry.LineSet) and len(wire.lines) > 0
    assert len(merged.vertices) == len(model.vertices)
    assert np.allclose(np.asarray(merged.vertex_colors), error_colors(error, error_scale(error)))
    assert np.allclose(np.asarray(curves.points), np.vstack([c for s in sites for c in s.curves]))
    assert len(balls) == len(sites)
    assert np.allclose([np.asarray(b.vertices).mean(axis=0) for b in balls], [s.point for s in sites], atol=1e-9)
    assert "sphere" in shown["kwargs"]["window_name"]
