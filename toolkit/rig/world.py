"""Simulated worlds for the emulators: how deep a point is inside the object, and which way
is out.

Interface (:class:`World`): ``penetration(points (n, 3) mm) -> (depth (n,) mm, normal (n, 3))``
with ``depth > 0`` inside the object (0 outside) and ``normal`` the unit outward surface
normal at the closest surface point.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from ..analytic import ImplicitSurface, project_to_surface
from ..geometry import as_points, unit


class World(Protocol):
    """Anything the emulated pin can press into."""

    def penetration(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``points`` ``(n, 3)`` mm -> depth ``(n,)`` mm (>0 inside), outward normal ``(n, 3)``."""


class AnalyticWorld:
    """World from an implicit surface of :mod:`toolkit.analytic` (``F < 0`` inside).

    Inside points are projected onto the surface along their gradient (two Newton steps,
    falling back to :func:`~toolkit.analytic.project_to_surface` when those have not
    converged to 1e-9 mm); the depth is the distance to that foot and the normal the gradient
    there. Outside points get depth 0.
    """

    def __init__(self, surface: ImplicitSurface) -> None:
        self.surface = surface

    def penetration(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = as_points(points, "points")
        depth = np.zeros(len(x))
        normal = unit(self.surface.gradient(x))
        f = self.surface.value(x)
        inside = f < 0.0
        if inside.any():
            foot = self._foot(x[inside])
            depth[inside] = np.linalg.norm(foot - x[inside], axis=1)
            normal[inside] = unit(self.surface.gradient(foot))
        return depth, normal


    def _foot(self, x: np.ndarray) -> np.ndarray:
        """Closest-point foot by two gradient Newton steps (the pin is never deep), checked to
        1e-9 mm; anything not converged goes through :func:`project_to_surface`."""
        foot = x
        for _ in range(2):
            g = self.surface.gradient(foot)
            foot = foot - (self.surface.value(foot) / np.einsum("ij,ij->i", g, g))[:, None] * g
        g = self.surface.gradient(foot)
        resid = np.abs(self.surface.value(foot)) / np.linalg.norm(g, axis=1)
        bad = ~(resid <= 1e-9)
        if bad.any():
            foot[bad] = project_to_surface(self.surface, x[bad])
        return foot


class MeshWorld:
    """World from a closed triangle mesh, through an Open3D ``RaycastingScene``.

    Depth is ``-compute_signed_distance`` (Open3D: negative inside) clipped at 0, the normal
    points from the closest surface point outward. Open3D is imported lazily, only through
    ``toolkit._open3d``.

    Parameters
    ----------
    vertices : (v, 3) float
        Mesh vertices, mm.
    faces : (f, 3) int
        Triangles; the mesh must be closed (watertight) for inside/outside to mean anything.
    origin : (3,) float, optional
        Open3D works in float32; vertices and queries are taken relative to this point (default
        the vertex centroid) so a mesh placed hundreds of mm away keeps micrometre precision.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray | None = None) -> None:
        from .._open3d import o3d

        v64 = as_points(vertices, "vertices", min_points=4)
        self.origin = v64.mean(axis=0) if origin is None else np.asarray(origin, dtype=np.float64)
        v = (v64 - self.origin).astype(np.float32)
        f = np.asarray(faces, dtype=np.uint32)
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces must have shape (f, 3), got {f.shape}")
        self._o3d = o3d
        self._scene: Any = o3d.t.geometry.RaycastingScene()
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(v)
        mesh.triangle.indices = o3d.core.Tensor(f)
        self._scene.add_triangles(mesh)

    def penetration(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = as_points(points, "points") - self.origin
        q = self._o3d.core.Tensor(x.astype(np.float32))
        sd = self._scene.compute_signed_distance(q).numpy().astype(np.float64)
        ans = self._scene.compute_closest_points(q)
        closest = ans["points"].numpy().astype(np.float64)
        face_normal = unit(ans["primitive_normals"].numpy().astype(np.float64))
        away = x - closest
        dist = np.linalg.norm(away, axis=1)
        # Outward: from the surface to the point outside, from the point to the surface inside.
        sign = np.where(sd < 0.0, -1.0, 1.0)
        normal = face_normal.copy()
        far = dist > 1e-6
        normal[far] = sign[far, None] * away[far] / dist[far, None]
        return np.maximum(-sd, 0.0), normal
