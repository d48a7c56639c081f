"""Simulated worlds: depth and outward normal from analytic surfaces and Open3D meshes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from toolkit.analytic import Posed, Sphere
from toolkit.rig.world import AnalyticWorld, MeshWorld

CENTRE = np.array([350.0, 20.0, 30.0])
POINTS = CENTRE + np.array([[0.0, 0.0, 19.5], [0.0, 0.0, 21.0], [0.3, -0.4, -19.0], [0.0, 15.0, 0.0]])
DEPTH = np.array([0.5, 0.0, 1.0, 5.0])


def test_analytic_world_depth_and_normal_on_a_sphere():
    depth, normal = AnalyticWorld(Posed(Sphere(20.0), np.eye(3), CENTRE)).penetration(POINTS)
    expected = DEPTH.copy()
    expected[2] = 20.0 - np.linalg.norm(POINTS[2] - CENTRE)
    assert np.allclose(depth, expected, atol=1e-9)
    radial = (POINTS - CENTRE) / np.linalg.norm(POINTS - CENTRE, axis=1, keepdims=True)
    assert np.allclose(normal, radial, atol=1e-9)


def test_mesh_world_agrees_with_the_analytic_sphere_to_mesh_resolution():
    sph = trimesh.creation.icosphere(subdivisions=5, radius=20.0)
    world = MeshWorld(sph.vertices + CENTRE, sph.faces)
    depth, normal = world.penetration(POINTS)
    exact, exact_n = AnalyticWorld(Posed(Sphere(20.0), np.eye(3), CENTRE)).penetration(POINTS)
    sag = 20.0 * (1 - np.cos(np.radians(1.2)))  # chord sag of ~1 mm edges: a few micrometres
    assert np.allclose(depth, exact, atol=2 * sag + 1e-4)
    inside = exact > 0
    assert np.all(np.einsum("ij,ij->i", normal[inside], exact_n[inside]) > 0.99)
    assert np.all(np.linalg.norm(normal, axis=1) == pytest.approx(1.0))


def test_mesh_world_rejects_bad_faces():
    with pytest.raises(ValueError, match="faces"):
        MeshWorld(np.eye(4, 3), np.array([0, 1, 2]))
