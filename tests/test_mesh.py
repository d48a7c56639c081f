"""Mesh loading, units, cleaning, health report and built-in analytic meshes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from toolkit.analytic import exact_curvature
from toolkit.mesh import (
    BUILTINS,
    Mesh,
    MeshFileError,
    builtin_mesh,
    export_builtin,
    inspect_mesh,
    load_mesh,
    parse_units,
)

ON_SURFACE_MM = 1e-9
"""Built-in vertices are placed on the exact surface to round-off."""

NOISE_RTOL = 0.1
"""Sample standard deviation of ~10^4 Gaussian offsets is within a few % of sigma."""


def _export(mesh: Mesh, path, scale: float = 1.0):
    trimesh.Trimesh(mesh.vertices * scale, mesh.faces, process=False).export(str(path))
    return path


@pytest.mark.parametrize("suffix", ["ply", "obj", "stl", "off", "glb"])
def test_formats_round_trip(ellipsoid, tmp_path, suffix):
    path = _export(ellipsoid, tmp_path / f"e.{suffix}")
    m = load_mesh(path)
    assert m.report.n_faces == len(ellipsoid.faces)
    assert m.report.watertight
    assert m.trimesh.area == pytest.approx(ellipsoid.trimesh.area, rel=1e-6)


@pytest.mark.parametrize("units, scale", [("m", 1e-3), ("cm", 0.1), ("mm", 1.0), (25.4, 1 / 25.4)])
def test_units_scale_to_mm(ellipsoid, tmp_path, units, scale):
    path = _export(ellipsoid, tmp_path / "e.ply", scale)
    m = load_mesh(path, units=units)
    assert m.mm_per_unit == pytest.approx(1 / scale)
    np.testing.assert_allclose(np.sort(m.vertices, axis=0), np.sort(ellipsoid.vertices, axis=0), rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("bad", ["inch", "", -1.0, 0, float("nan"), True, None, [1]])
def test_bad_units_rejected(bad):
    with pytest.raises(ValueError, match="units"):
        parse_units(bad)


def test_missing_file_named(tmp_path):
    path = tmp_path / "nope.ply"
    with pytest.raises(MeshFileError, match="not found.*nope.ply"):
        load_mesh(path)


def test_empty_file_named(tmp_path):
    path = tmp_path / "empty.stl"
    path.write_bytes(b"")
    with pytest.raises(MeshFileError, match="empty.*empty.stl"):
        load_mesh(path)


@pytest.mark.parametrize("suffix", ["ply", "obj", "stl", "off"])
def test_corrupt_file_named(tmp_path, suffix):
    path = tmp_path / f"garbage.{suffix}"
    path.write_bytes(b"\x00\x13this is not a mesh\xff" * 7)
    with pytest.raises(MeshFileError, match=f"garbage.{suffix}"):
        load_mesh(path)


def test_directory_rejected(tmp_path):
    with pytest.raises(MeshFileError, match="not a file"):
        load_mesh(tmp_path)


def test_cleaning_counts_what_it_removes(tmp_path):
    base = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    v = np.vstack([base.vertices, base.vertices[:1]])  # an exact duplicate of vertex 0
    f = np.vstack([base.faces, base.faces[:1], [[0, 0, 1]], [[len(v) - 1, 2, 3]]])
    path = tmp_path / "dirty.ply"
    trimesh.Trimesh(v, f, process=False).export(str(path))
    m = load_mesh(path)
    assert m.report.merged_vertices == 1
    assert m.report.removed_degenerate_faces == 1
    assert m.report.removed_duplicate_faces == 1
    assert m.report.n_faces == len(base.faces) + 1


def test_report_holes_nonmanifold_components(ellipsoid):
    v, f = ellipsoid.vertices, ellipsoid.faces
    holed = inspect_mesh(v, f[1:])
    assert (holed.holes, holed.boundary_edges, holed.watertight) == (1, 3, False)
    # a fin: a new vertex joined to one existing edge makes that edge shared by 3 faces
    fin_v = np.vstack([v, v[f[0, 0]] + 5.0])
    fin = inspect_mesh(fin_v, np.vstack([f, [[f[0, 0], f[0, 1], len(v)]]]))
    assert fin.nonmanifold_edges == 1
    two = inspect_mesh(np.vstack([v, v + 200.0]), np.vstack([f, f + len(v)]))
    assert two.components == 2 and two.watertight


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_on_exact_surface_and_outward(name):
    m = builtin_mesh(name)
    s = m.surface
    dist = np.abs(s.value(m.vertices)) / np.linalg.norm(s.gradient(m.vertices), axis=1)
    assert dist.max() < ON_SURFACE_MM
    assert 0.7 < m.mean_edge_length < 2.2  # scan-like resolution
    tri = m.vertices[m.faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", fn, s.gradient(tri.mean(axis=1))) > 0)
    again = builtin_mesh(name)
    assert np.array_equal(again.vertices, m.vertices) and np.array_equal(again.faces, m.faces)


def test_builtin_topology():
    assert builtin_mesh("ellipsoid").report.watertight
    assert builtin_mesh("torus").report.watertight
    assert builtin_mesh("pebble").report.watertight
    assert builtin_mesh("bottle").report.holes == 2  # open tube
    assert builtin_mesh("saddle").report.holes == 1  # open patch


def test_bottle_neck_curvatures_like_thesis():
    m = builtin_mesh("bottle")
    waist = m.surface.profile.waist
    e = exact_curvature(m.surface, np.array([[waist, 0.0, 0.0], [0.0, -waist, 0.0]]))
    np.testing.assert_allclose(e.k1, 0.0172, rtol=1e-12)
    np.testing.assert_allclose(e.k2, -0.0424, rtol=1e-12)
    np.testing.assert_allclose(np.abs(e.d1[:, 2]), 1.0, atol=1e-12)  # k1 along the axis


def test_builtin_noise_is_seeded_and_sized():
    clean = builtin_mesh("pebble")
    a = builtin_mesh("pebble", noise_mm=0.05, seed=3)
    b = builtin_mesh("pebble", noise_mm=0.05, seed=3)
    c = builtin_mesh("pebble", noise_mm=0.05, seed=4)
    assert np.array_equal(a.vertices, b.vertices)
    assert not np.array_equal(a.vertices, c.vertices)
    offsets = np.linalg.norm(a.vertices - clean.vertices, axis=1)
    rms = float(np.sqrt(np.mean(offsets**2)))
    assert rms == pytest.approx(0.05, rel=NOISE_RTOL)
    assert a.surface == clean.surface


def test_builtin_bad_arguments():
    with pytest.raises(ValueError, match="unknown built-in"):
        builtin_mesh("teapot")
    with pytest.raises(ValueError, match="noise_mm"):
        builtin_mesh("torus", noise_mm=-1)
    with pytest.raises(ValueError, match="resolution_mm"):
        builtin_mesh("torus", resolution_mm=0)


def test_export_and_builtin_path(tmp_path):
    path = export_builtin("saddle", tmp_path)
    m = load_mesh(path)
    assert m.report.n_faces == builtin_mesh("saddle").report.n_faces
    # the built-in path carries its analytic surface, and the mesh's vertices lie on it
    torus = load_mesh("builtin:torus")
    assert type(torus.surface).__name__ == "Torus" and (torus.surface.R, torus.surface.r) == (40.0, 15.0)
    assert np.abs(torus.surface.value(torus.vertices)).max() < 1e-9  # measured 3e-13


def test_real_scan_in_metres(scan_path):
    m = load_mesh(scan_path("016_pear_nontextured.ply"), units="m")
    size = m.vertices.max(axis=0) - m.vertices.min(axis=0)
    assert 40 < size.max() < 150  # a pear, in mm
    assert m.report.watertight  # cleaning closes the scan's zero-length-edge fins
    assert 1.0 < m.mean_edge_length < 2.5


def test_real_scan_with_holes_reported(scan_path):
    m = load_mesh(scan_path("stanford-bunny.obj"), units="m")
    assert m.report.holes > 0 and not m.report.watertight


def test_point_cloud_is_not_a_mesh(tmp_path):
    path = tmp_path / "cloud.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                    "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(MeshFileError, match="cloud.ply.*no triangles"):
        load_mesh(path)


def test_quads_are_triangulated(tmp_path):
    box = trimesh.creation.box(extents=[10.0, 20.0, 30.0])
    quads = "\n".join(["OFF", "8 6 0", *(" ".join(map(str, v)) for v in box.vertices)])
    # the box's 12 triangles paired into its 6 quads by shared normal
    faces = []
    for axis in range(3):
        for sign in (-1, 1):
            idx = np.flatnonzero(np.isclose(box.vertices[:, axis], sign * box.extents[axis] / 2))
            c = box.vertices[idx].mean(axis=0)
            others = [i for i in range(3) if i != axis]
            ang = np.arctan2(*(box.vertices[idx][:, others] - c[others]).T[::-1])
            ring = idx[np.argsort(ang)]
            faces.append(ring if sign > 0 else ring[::-1])
    quads += "\n" + "\n".join("4 " + " ".join(map(str, f)) for f in faces) + "\n"
    path = tmp_path / "box.off"
    path.write_text(quads)
    m = load_mesh(path)
    assert m.report.n_faces == 12 and m.report.watertight
    assert abs(m.trimesh.volume) == pytest.approx(6000.0)


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_surface_derivatives(name):
    """Gradient and Hessian of every built-in surface against central differences."""
    from toolkit.mesh import builtin_surface

    s = builtin_surface(name)
    x = builtin_mesh(name).vertices[::997]
    h = 1e-5
    eye = np.eye(3)
    grad = np.stack([(s.value(x + h * e) - s.value(x - h * e)) / (2 * h) for e in eye], axis=1)
    hess = np.stack([(s.gradient(x + h * e) - s.gradient(x - h * e)) / (2 * h) for e in eye], axis=2)
    np.testing.assert_allclose(s.gradient(x), grad, atol=1e-8)
    np.testing.assert_allclose(s.hessian(x), hess, atol=1e-8)


# ----------------------------------------------------------------------------- units mistakes


@pytest.mark.parametrize("name, units, size, likely", [
    ("016_pear_nontextured.ply", "mm", "0.137 mm", 'metres: units = "m" (137 mm across)'),
    ("016_pear_nontextured.ply", "cm", "1.37 mm", 'metres: units = "m"'),
    ("scallopPLY.ply", "m", "54.4 m", 'millimetres: units = "mm" (54.4 mm across)'),
    ("demoFlake1.ply", "m", "104 m", 'millimetres: units = "mm"'),
])
def test_a_units_mistake_is_an_error_naming_the_likely_units(scan_path, name, units, size, likely):
    """Fault 9: the pear in metres read as mm gave "0 of 3 points, 0 scenes" and exit 0; the
    scallop in mm read as metres failed every scene with "increase the crop radius"."""
    from toolkit.mesh import MeshUnitsError

    with pytest.raises(MeshUnitsError) as err:
        load_mesh(scan_path(name), units=units)
    text = str(err.value)
    assert name in text and f"the mesh is {size} across" in text and f'units = "{units}"' in text
    assert f"its units are probably {likely}" in text
    assert isinstance(err.value, MeshFileError)  # every caller that names a bad mesh file names this one


def test_plausible_sizes_load_and_the_check_can_be_skipped(tmp_path, scan_path):
    from toolkit.mesh import PLAUSIBLE_SIZE_MM, MeshUnitsError, check_units

    assert load_mesh(scan_path("016_pear_nontextured.ply"), units="m").extent == pytest.approx(137.2, abs=0.1)
    m = load_mesh(scan_path("016_pear_nontextured.ply"), units="mm", check_size=False)
    assert m.extent < 1.0  # loaded as asked
    lo, hi = PLAUSIBLE_SIZE_MM
    cube = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    v, f = np.asarray(cube.vertices), np.asarray(cube.faces)
    check_units(v * 1.01 * lo / np.sqrt(3), f, "mm", "small.ply")  # just inside the range
    check_units(v * 0.99 * hi / np.sqrt(3), f, "mm", "large.ply")
    with pytest.raises(MeshUnitsError, match=r'small\.ply: the mesh is 4.95 mm across .* probably centimetres: '
                                             r'units = "cm" \(49.5 mm across\)'):
        check_units(v * 0.99 * lo / np.sqrt(3), f, "mm", "small.ply")
    with pytest.raises(MeshUnitsError, match=r"the mesh is 5e\+06 m across .*no named unit makes it plausible"):
        check_units(v * 1e6 * hi / np.sqrt(3), f, "m", "huge.ply")


def test_micron_scale_edges_are_a_units_mistake():
    from toolkit.mesh import MeshUnitsError, check_units

    ico = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces)
    fine = np.vstack([v * 1e-4, [[10.0, 10.0, 10.0]]])  # a plausible box, but every edge ~0.05 um
    with pytest.raises(MeshUnitsError, match=r"tiny\.ply: its median edge is 2.99e-05 mm .*implausibly fine"):
        check_units(fine, f, "mm", "tiny.ply")


def test_units_mistakes_stop_a_scene_and_a_sweep_with_the_message(scan_path, tmp_path, capsys):
    """`touchpatch run` and `touchpatch sweep` on the pear given units = "mm": exit 2 naming the
    likely units (before: "0 of 3 points, 0 scenes" and exit 0)."""
    import argparse

    from toolkit import scene as scene_mod
    from toolkit.sweep import cli as sweep_mod

    pear = scan_path("016_pear_nontextured.ply")
    scene = tmp_path / "pear.toml"
    scene.write_text(f'[mesh]\npath = "{pear}"\nunits = "mm"\n[reference]\npoint = [0.0, 0.0, 0.05]\n'
                     'approach = [0, 0, -1]\n[sampling]\nazimuths_deg = [0, 60, 120]\nhalf_length_mm = 5.0\n'
                     'spacing_mm = 0.5\n', encoding="utf-8")
    spec = tmp_path / "pear_sweep.toml"
    spec.write_text(f'[sweep]\nname = "pear"\n[points]\nper_mesh = 3\n[[meshes]]\npath = "{pear}"\nunits = "mm"\n'
                    '[scene.sampling]\nazimuths_deg = [0, 60, 120]\nhalf_length_mm = 5.0\nspacing_mm = 0.5\n', encoding="utf-8")
    for mod, argv in ((scene_mod, ["run", str(scene)]),
                      (sweep_mod, ["sweep", str(spec), "--jobs", "0", "--out", str(tmp_path / "out"), "--quiet"])):
        parser = argparse.ArgumentParser(prog="touchpatch")
        mod.add_cli(parser.add_subparsers(dest="command", required=True))
        args = parser.parse_args(argv)
        assert args.func(args) == 2, argv[0]
        err = capsys.readouterr().err
        assert "016_pear_nontextured.ply: the mesh is 0.137 mm across" in err, err
        assert 'its units are probably metres: units = "m"' in err
