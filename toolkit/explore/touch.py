"""Touching one site: a scene for it, the pipeline of ``touchpatch run``, a :class:`SitePatch`.

:func:`touch_site` writes the scene of one site (the spec's mesh, sensor, patch, estimate and
truth sections; the site's point, approach and sampling planes), runs it through
:func:`toolkit.scene.run_pipeline` (no mesh validation; exact truth on built-in meshes,
libigl on scans) and keeps what later stages need as a :class:`~.site.SitePatch`, with the
predicted robot seconds of its touches when the spec has a ``[robot]`` model.

Lengths in mm, curvatures in 1/mm.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..mesh import Mesh
from ..sensing import RaycastSensor
from .site import SitePatch
from .spec import ExploreSpec


class SiteFailed(ValueError):
    """A site could not be touched or reconstructed; the message names the site and why.

    Attributes
    ----------
    site_id : str
    reason : str
        ``"no_surface"``, ``"curve_too_short"``, ``"degenerate"``, ``"unreachable_robot"`` or
        ``"fit_failed"``.
    """

    def __init__(self, site_id: str, reason: str, message: str) -> None:
        super().__init__(f"site {site_id!r}: {message}")
        self.site_id = site_id
        self.reason = reason


def site_scene(spec: ExploreSpec, mesh: Mesh, point: np.ndarray, approach: np.ndarray, azimuths_deg: list[float],
               tilts_deg: list[float], order: int) -> dict[str, Any]:
    """The scene dict (:mod:`toolkit.scene` schema) of one site: ``point`` (mm, written in mesh
    units), ``approach``, the planes, and the spec's sections; the noise seed is
    ``spec.sensor["seed"] + order`` (independent noise at each site)."""
    raise NotImplementedError


def site_sensor(spec: ExploreSpec, mesh: Mesh, order: int) -> RaycastSensor:
    """The ray-cast sensor of the site at ``order``: the spec's effects, noise seed
    ``spec.sensor["seed"] + order``."""
    raise NotImplementedError


def touch_site(mesh: Mesh, sensor: RaycastSensor | None, spec: ExploreSpec, point: np.ndarray, approach: np.ndarray, *,
               site_id: str, order: int, strategy: str, normal_guess: np.ndarray | None = None) -> SitePatch:
    """Touch the site at ``point`` and reconstruct its patch.

    Parameters
    ----------
    mesh : Mesh
    sensor : RaycastSensor or None
        The sensor to touch with; None (recommended): :func:`site_sensor` (the site's own
        noise seed).
    spec : ExploreSpec
    point : (3,) float
        The site on (or near) the surface, mm; snapped along ``approach``.
    approach : (3,) float
        Unit approach, into the surface.
    site_id, order, strategy
        Stored in the :class:`SitePatch`.
    normal_guess : (3,) float, optional
        Expected outward normal (default ``-approach``) for :func:`~.sites.site_planes`.

    Returns
    -------
    SitePatch

    Raises
    ------
    SiteFailed
        No surface along the approach, a curve too short, degenerate sampling, a failed fit
        or a robot that cannot reach; named, with its ``reason``.
    """
    raise NotImplementedError
