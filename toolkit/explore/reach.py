"""The reachable surface: where on the mesh a probe can touch, from the allowed approaches.

:func:`reachable_surface` draws area-uniform samples on the mesh
(:func:`toolkit.sampling_points.surface_samples`), gives each the allowed approach nearest
its inward normal (:func:`approach_options`), and keeps those whose approach is within
``max_angle_deg`` of the inward normal, whose ray from outside meets the point itself first
(:func:`toolkit.sampling_points.reachable`) and that lie at least ``boundary_margin_mm`` from
a hole or boundary edge (:func:`toolkit.sampling_points.boundary_distance`). Its samples are
both the candidate sites and the surface that coverage is measured on.

Outward normals come from the winding, turned outward by the signed volume on a closed mesh
(:func:`toolkit.sampling_points.outward_sign`). An open mesh (a scan with holes) has no
inside: both sides of each sample are tried, the wound side first, and the side its approach
reaches is the outward one.

Lengths in mm, areas in mm^2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry import orthonormal_basis, unit
from ..mesh import Mesh
from ..sampling_points import boundary_distance, outward_sign, reachable, surface_samples
from .spec import ExploreSpec


class NothingReachable(ValueError):
    """No point of the mesh can be touched from the allowed approaches (the message says why)."""


@dataclass(frozen=True)
class ReachableSurface:
    """Area-uniform samples of the part of a mesh a probe can touch.

    Attributes
    ----------
    points : (m, 3) float
        On the mesh, mm.
    normals : (m, 3) float
        Unit outward normals of their faces.
    approaches : (m, 3) float
        Unit approach of each (into the surface): the allowed direction nearest ``-normal``.
    area_mm2 : (m,) float
        Surface area each sample stands for, mm^2 (all equal: the mesh's area over the
        samples drawn).
    total_area_mm2 : float
        Reachable area, ``area_mm2.sum()``, mm^2.
    mesh_area_mm2 : float
        Area of the whole mesh, mm^2.
    skipped : dict
        Samples left out by reason: ``oblique`` (no allowed approach within
        ``max_angle_deg`` of the normal), ``unreachable`` (something in the way of every one),
        ``near_boundary``.
    """

    points: np.ndarray
    normals: np.ndarray
    approaches: np.ndarray
    area_mm2: np.ndarray
    total_area_mm2: float
    mesh_area_mm2: float = 0.0
    skipped: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def fraction(self) -> float:
        """Reachable share of the mesh's area."""
        return self.total_area_mm2 / self.mesh_area_mm2 if self.mesh_area_mm2 > 0 else 0.0


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def _cone_nearest(inward: np.ndarray, axis: np.ndarray, half_angle_deg: float) -> np.ndarray:
    """The directions ``(n, 3)`` within ``half_angle_deg`` of ``axis`` nearest each ``inward``."""
    h = np.radians(half_angle_deg)
    cos = inward @ axis
    inside = cos >= np.cos(h)
    side = inward - cos[:, None] * axis
    norm = np.linalg.norm(side, axis=1)
    fallback = orthonormal_basis(axis)[0]  # inward antiparallel to the axis: any side will do
    side = np.where(norm[:, None] > 1e-12, side / np.maximum(norm, 1e-300)[:, None], fallback)
    edge = np.cos(h) * axis + np.sin(h) * side
    return np.where(inside[:, None], inward, unit(edge))


def approach_options(spec: ExploreSpec, outward: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """The allowed approaches for points with outward normals ``outward (n, 3)``.

    Returns a list of ``(approaches (n, 3), max_angle_deg)``: one per direction
    (``"directions"``), the cone direction nearest each inward normal (``"cone"``), or the
    inward normal itself (``"normal"``, any angle).
    """
    ap = spec.approach
    inward = -outward
    if ap["mode"] == "normal":
        return [(inward, 90.0)]
    if ap["mode"] == "cone":
        return [(_cone_nearest(inward, np.asarray(ap["cone_axis"], float), ap["cone_half_angle_deg"]),
                 ap["max_angle_deg"][0])]
    return [(np.broadcast_to(np.asarray(d, float), outward.shape).copy(), lim)
            for d, lim in zip(ap["directions"], ap["max_angle_deg"])]


def reachable_surface(mesh: Mesh, spec: ExploreSpec, n_samples: int = 4000, seed: int = 0) -> ReachableSurface:
    """The reachable part of ``mesh`` under ``spec.approach``, as ``n_samples`` draws.

    Each sample takes, of the allowed approaches within ``max_angle_deg`` of its inward normal
    whose ray reaches it unobstructed, the one nearest the normal.

    Parameters
    ----------
    mesh : Mesh
        mm.
    spec : ExploreSpec
        Its ``approach`` section (mode, directions or cone, ``max_angle_deg``,
        ``boundary_margin_mm``).
    n_samples : int
        Area-uniform samples drawn on the whole mesh (those reachable are kept).
    seed : int
        Seed of the draw.

    Raises
    ------
    NothingReachable
        No sample is reachable (the message gives the counts by reason and the approach).
    """
    pts, wound = surface_samples(mesh, n_samples, seed)
    wound = wound * outward_sign(mesh)
    tri = mesh.vertices[mesh.faces]
    mesh_area = 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    sides = (1.0,) if mesh.report.watertight else (1.0, -1.0)
    n = len(pts)
    best_angle = np.full(n, np.inf)
    best_app = np.zeros((n, 3))
    best_normal = np.zeros((n, 3))
    any_within = np.zeros(n, bool)
    for sign in sides:
        outward = sign * wound
        for app, limit in approach_options(spec, outward):
            angle = _angle_deg(app, -outward)
            within = (angle <= limit) & (angle < 90.0)
            any_within |= within
            better = within & (angle < best_angle)
            if not better.any():
                continue
            idx = np.flatnonzero(better)
            ok = reachable(mesh, pts[idx], app[idx])
            idx = idx[ok]
            best_angle[idx] = angle[idx]
            best_app[idx] = app[idx]
            best_normal[idx] = outward[idx]
    keep = np.isfinite(best_angle)
    skipped = {"oblique": int((~any_within).sum()), "unreachable": int((any_within & ~keep).sum()), "near_boundary": 0}
    margin = spec.approach["boundary_margin_mm"]
    if margin > 0 and keep.any():
        idx = np.flatnonzero(keep)
        near = boundary_distance(mesh, pts[idx]) < margin
        skipped["near_boundary"] = int(near.sum())
        keep[idx[near]] = False
    if not keep.any():
        raise NothingReachable(
            f"{spec.path}: no point of mesh {mesh.name!r} is reachable from the approach "
            f"({_describe(spec)}): of {n} samples {skipped['oblique']} face away from every allowed approach "
            f"(beyond max_angle_deg), {skipped['unreachable']} have something in the way, "
            f"{skipped['near_boundary']} lie within approach.boundary_margin_mm = {margin:g} mm of a hole")
    area = np.full(int(keep.sum()), mesh_area / n)
    return ReachableSurface(points=pts[keep], normals=best_normal[keep], approaches=best_app[keep], area_mm2=area,
                            total_area_mm2=float(area.sum()), mesh_area_mm2=mesh_area, skipped=skipped)


def _describe(spec: ExploreSpec) -> str:
    ap = spec.approach
    if ap["mode"] == "normal":
        return "every point along its normal"
    if ap["mode"] == "cone":
        return (f"cone about {ap['cone_axis']} of half angle {ap['cone_half_angle_deg']:g} deg, "
                f"max_angle_deg {ap['max_angle_deg'][0]:g}")
    return f"directions {ap['directions']}, max_angle_deg {ap['max_angle_deg']}"
