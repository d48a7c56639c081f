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
