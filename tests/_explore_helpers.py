"""Sites for the exploration tests, built from exact geometry or by the real pipeline.

* :func:`exact_site`: the patch a perfect touch would give: the Darboux frame and curvatures
  of the analytic surface, the higher coefficients fitted to the exact surface over the
  domain (a degree-6 Monge expansion, within about 1e-3 mm of the surface there), no error.
* :func:`pipeline_site`: a site traced by the ray-casting sensor on the built-in mesh and
  fitted by :func:`toolkit.scene.run_pipeline`, as ``touchpatch run`` does.
* :func:`spread_points`: points spread over a built-in surface (a Fibonacci sphere pushed
  onto it), :func:`whole_reach`: the whole mesh as the reachable surface.
"""

from __future__ import annotations

import numpy as np

from toolkit.analytic import ImplicitSurface, exact_curvature, project_to_surface
from toolkit.explore.reach import ReachableSurface
from toolkit.explore.site import SitePatch
from toolkit.mesh import Mesh
from toolkit.sampling_points import outward_sign, surface_samples
from toolkit.scene import configured_sensor, run_pipeline, validate_scene


def exact_site(surface: ImplicitSurface, point: np.ndarray, radius_mm: float = 10.0, *, order: int = 0,
               degree: int = 6, sides: int = 12, residual_mm: float = 0.0) -> SitePatch:
    """The exact patch of ``surface`` at ``point`` over a regular ``sides``-gon of ``radius_mm``."""
    e = exact_curvature(surface, np.asarray(point, float)[None])
    d1, d2, n = e.d1[0], e.d2[0], e.normal[0]
    p = project_to_surface(surface, np.asarray(point, float)[None])[0]
    frame = np.eye(4)
    frame[:3, 0], frame[:3, 1], frame[:3, 2], frame[:3, 3] = d1, d2, n, p
    g = np.linspace(-radius_mm, radius_mm, 31)
    gx, gy = np.meshgrid(g, g)
    inside = gx**2 + gy**2 <= (1.02 * radius_mm) ** 2
    x, y = gx[inside], gy[inside]
    q = project_to_surface(surface, p + x[:, None] * d1 + y[:, None] * d2, direction=n)
    z = (q - p) @ n - e.k1[0] * x**2 / 2 - e.k2[0] * y**2 / 2
    terms = [(i, t - i) for t in range(3, degree + 1) for i in range(t + 1)]
    c = np.linalg.lstsq(np.column_stack([x**i * y**j for i, j in terms]), z, rcond=None)[0]
    coefficients = {(2, 0): float(e.k1[0]) / 2, (0, 2): float(e.k2[0]) / 2, **{t: float(v) for t, v in zip(terms, c)}}
    angle = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    domain = radius_mm * np.column_stack([np.cos(angle), np.sin(angle)])
    return SitePatch(f"exact{order}", order, "uniform", p, -n, frame, float(e.k1[0]), float(e.k2[0]), 0.0, 0.0, 0.0,
                     coefficients, domain, (), residual_mm)


def spread_points(surface: ImplicitSurface, n: int, radius_mm: float = 30.0) -> np.ndarray:
    """``n`` points ``(n, 3)`` spread over ``surface`` (a Fibonacci sphere pushed onto it)."""
    i = np.arange(n) + 0.5
    phi, theta = np.arccos(1 - 2 * i / n), np.pi * (1 + 5**0.5) * i
    dirs = np.column_stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)])
    return project_to_surface(surface, dirs * radius_mm)


def whole_reach(mesh: Mesh, n: int = 4000, seed: int = 0) -> ReachableSurface:
    """Every part of ``mesh`` reachable: ``n`` area-uniform samples with outward normals."""
    points, normals = surface_samples(mesh, n, seed)
    normals = normals * outward_sign(mesh)
    area = np.full(n, float(mesh.trimesh.area) / n)
    return ReachableSurface(points, normals, -normals, area, float(area.sum()), float(area.sum()))


def pipeline_site(mesh: Mesh, point: np.ndarray, *, order: int = 0, noise_mm: float = 0.02,
                  half_length_mm: float = 10.0) -> SitePatch:
    """A site at ``point`` of a built-in ``mesh`` traced and fitted by the real pipeline."""
    n = exact_curvature(mesh.surface, np.asarray(point, float)[None]).normal[0]
    raw = {"mesh": {"path": "builtin:" + mesh.name.split("(")[0]},  # the scene names it; the mesh given is used
           "reference": {"point": list(map(float, point)), "approach": (-n).tolist()},
           "sampling": {"azimuths_deg": [10, 70, 130], "tilts_deg": [4, -6, 8], "half_length_mm": half_length_mm,
                        "spacing_mm": 0.5, "verify_curves": 0},
           "sensor": {"noise_mm": noise_mm, "seed": order + 1}, "patch": {"degree": 4, "tagc_weight": 0.3}}
    scene = validate_scene(raw)
    run = run_pipeline(scene, mesh, configured_sensor(scene, mesh, nthreads=1), libigl=False, validation=False)
    e, p = run.estimate, run.regularised
    pts = np.vstack([c.points for c in run.data])
    return SitePatch(f"site{order}", order, "uniform", e.reference, run.approach, p.frame, e.k1, e.k2, e.k1_std,
                     e.k2_std, e.normal_std, p.coefficients, p.domain, tuple(c.points for c in run.data),
                     float(np.sqrt(np.mean(p.residuals(pts) ** 2))), robot_s=1.0 + order)
