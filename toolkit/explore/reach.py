"""The reachable surface: where on the mesh a probe can touch, from the allowed approaches.

:func:`reachable_surface` draws area-uniform samples on the mesh
(:func:`toolkit.sampling_points.surface_samples`), gives each the allowed approach nearest
its inward normal, and keeps those whose approach is within ``max_angle_deg`` of the normal,
whose ray from outside meets the point itself first (:func:`toolkit.sampling_points.reachable`)
and that lie at least ``boundary_margin_mm`` from a hole or boundary edge
(:func:`toolkit.sampling_points.boundary_distance`). Its samples are both the candidate
sites and the surface coverage is measured on.

Lengths in mm, areas in mm^2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..mesh import Mesh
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
        Samples left out by reason: ``oblique``, ``unreachable``, ``near_boundary``.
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


def reachable_surface(mesh: Mesh, spec: ExploreSpec, n_samples: int = 4000, seed: int = 0) -> ReachableSurface:
    """The reachable part of ``mesh`` under ``spec.approach``, as ``n_samples`` draws.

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
    raise NotImplementedError
