"""Touching one site: a scene for it, the pipeline of ``touchpatch run``, a :class:`SitePatch`.

:func:`touch_site` writes the scene of one site (:func:`site_scene`: the spec's mesh, sensor,
patch, estimate and truth sections; the site's point, approach and the sampling planes of
:func:`~.sites.site_planes`), runs it through :func:`toolkit.scene.run_pipeline` (no mesh
validation; exact truth on built-in meshes, libigl on scans) and keeps what later stages need
as a :class:`~.site.SitePatch`, with the predicted robot seconds of its touches
(:func:`toolkit.plan.robot_time`) when the spec has a ``[robot]`` model. A curve that jumps
off the local surface is cut to its part about ``p`` first (:func:`cut_at_jumps`). A site
that cannot be touched or reconstructed raises :class:`SiteFailed` with the reason, so that
the exploration records it and goes on.

Lengths in mm, curvatures in 1/mm.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..curves import JUMP_FACTOR, DataCurve, jumps
from ..estimate import DegenerateSampling
from ..geometry import as_unit3, as_vector3
from ..mesh import Mesh
from ..plan import SensingPlan, WorldConditions, robot_time
from ..rig.demo import curve_sags
from ..scene import (Scene, SceneRun, configured_sensor, load_scene_mesh, reconstruct_scene, resolve_mesh_path,
                     sense_scene, validate_scene)
from ..sensing import CurveTooShort, RaycastSensor, SensingError, planes_from_angles
from .merge import MAX_SIGMA_MM, sample_sigma_mm
from .site import SitePatch
from .sites import site_planes
from .spec import ExploreSpec

#: Reasons a site fails (:attr:`SiteFailed.reason`).
REASONS = ("no_surface", "curve_too_short", "curve_leaves_surface", "degenerate", "robot_cannot_reach", "fit_failed",
           "uncertain")


class SiteFailed(ValueError):
    """A site could not be touched or reconstructed; the message names the site and why.

    Attributes
    ----------
    site_id : str
    reason : str
        One of :data:`REASONS`.
    robot_s : float or None
        Predicted robot seconds the failed touch took, where its curves were traced (a curve
        with too few contacts or left too short by a jump, sampling the estimate finds
        degenerate, a failed fit, an uncertain patch: as a site's ``robot_s``, the move there
        included); None where it failed before (nothing along the approach, no
        well-conditioned planes, a robot that cannot reach) or without a robot-time model.
    """

    def __init__(self, site_id: str, reason: str, message: str, robot_s: float | None = None) -> None:
        super().__init__(f"site {site_id!r}: {message}")
        self.site_id = site_id
        self.reason = reason
        self.robot_s = robot_s


def _seed(spec: ExploreSpec, order: int) -> int:
    return int(spec.sensor["seed"]) + int(order)


def site_scene(spec: ExploreSpec, mesh: Mesh, point: np.ndarray, approach: np.ndarray, azimuths_deg: list[float],
               tilts_deg: list[float], order: int) -> dict[str, Any]:
    """The scene dict (:mod:`toolkit.scene` schema) of one site.

    ``point`` (mm) is written in mesh units, the planes as given, the spec's sections as
    they are, and the noise seed is ``spec.sensor["seed"] + order``: independent noise at
    each site, the same at the same place in the touch order of both strategies.
    """
    p = as_vector3(point, "point") / mesh.mm_per_unit
    smp = spec.sampling
    sections = spec.scene_sections()
    return {
        "mesh": sections["mesh"],
        "reference": {"point": p.tolist(), "approach": as_unit3(approach, "approach").tolist()},
        "sampling": {"azimuths_deg": [float(a) for a in azimuths_deg], "tilts_deg": [float(t) for t in tilts_deg],
                     "half_length_mm": float(smp["half_length_mm"]), "spacing_mm": float(smp["spacing_mm"]),
                     "verify_curves": int(smp["verify_curves"])},
        "sensor": {**sections["sensor"], "seed": _seed(spec, order)},
        "patch": sections["patch"],
        "estimate": sections["estimate"],
        "truth": sections["truth"],
    }


def _bare_scene(spec: ExploreSpec, order: int = 0) -> Scene:
    """A scene of the spec's mesh and sensor (site ``order``'s noise seed) at a made-up site."""
    return validate_scene({"mesh": spec.scene_sections()["mesh"],
                           "reference": {"point": [0.0, 0.0, 0.0], "approach": [0.0, 0.0, -1.0]},
                           "sampling": {"azimuths_deg": [0.0], "half_length_mm": 1.0, "spacing_mm": 1.0},
                           "sensor": {**spec.scene_sections()["sensor"], "seed": _seed(spec, order)}}, spec.path)


def explore_mesh(spec: ExploreSpec, meshes_dir: str | Path | None = None) -> tuple[Mesh, str]:
    """The spec's mesh, loaded as ``touchpatch run`` loads a scene's, and where it came from
    (``builtin:NAME`` or the file; looked up as :func:`toolkit.scene.resolve_mesh_path` does).

    Raises
    ------
    toolkit.mesh.MeshFileError
        Not found (every place tried is named), unreadable, or implausibly sized in its units.
    """
    scene = _bare_scene(spec)
    where = resolve_mesh_path(scene, meshes_dir)
    return load_scene_mesh(scene["mesh"], where), where


def site_sensor(spec: ExploreSpec, mesh: Mesh, order: int, nthreads: int = 0) -> RaycastSensor:
    """The ray-cast sensor of the site at ``order``: the spec's effects, stand-off and minimum
    points, noise seed ``spec.sensor["seed"] + order`` (``nthreads``: Open3D threads, 0 all)."""
    return configured_sensor(_bare_scene(spec, order), mesh, nthreads=nthreads)


def _robot_s(spec: ExploreSpec, scene: Scene, run: SceneRun, sensor: RaycastSensor, site_id: str,
             from_point: np.ndarray | None) -> float | None:
    """Predicted robot seconds of the site's curves (and of the move from ``from_point``),
    or None without a robot model."""
    if spec.robot is None:
        return None
    smp = scene["sampling"]
    plan = SensingPlan("curves", len(smp["azimuths_deg"]), float(smp["half_length_mm"]), float(smp["spacing_mm"]),
                       float(spec.robot["speed_mm_s"]), tuple(smp["tilts_deg"]))
    world = WorldConditions(noise_mm=float(spec.sensor["noise_mm"] or 0.0),
                            stiffness_n_per_mm=float(spec.robot["stiffness_n_per_mm"]))
    p, a = run.reference, run.approach
    planes = planes_from_angles(a, smp["azimuths_deg"], smp["tilts_deg"])
    try:
        sags = curve_sags(lambda q: np.array([sensor.snap_to_surface(x, a) for x in q]), p, planes, plan.half_length_mm)
    except SensingError:  # an end beyond the silhouette: the traced curves' own ends (none: level)
        sags = [0.0 if t.curve is None else float(np.mean((t.curve.points[[0, -1]] - p) @ pl.approach))
                for t, pl in zip(run.traces, planes)]
    try:
        from_mm = 0.0 if from_point is None else float(np.linalg.norm(p - as_vector3(from_point, "from_point")))
        return float(robot_time(plan, world, sags, from_mm=from_mm).total_s)
    except ValueError as err:
        raise SiteFailed(site_id, "robot_cannot_reach", f"the tracker would not reach the surface: {err}") from None


def cut_at_jumps(curve: DataCurve, p: np.ndarray, spacing_mm: float) -> tuple[DataCurve, float]:
    """The part of ``curve`` on the local surface at ``p``: the contacts between the jumps
    nearest the contact nearest ``p``, and the longer of those jumps (mm; 0 when there is none).

    A jump (:func:`toolkit.curves.jumps`) is a step between neighbouring contacts longer than
    :data:`~toolkit.curves.JUMP_FACTOR` times the curve's median step or ``spacing_mm``,
    whichever is longer; beyond it the contacts lie on another part of the object (a rim
    hiding the surface from the approach, the far side of an edge).

    Parameters
    ----------
    curve : DataCurve
        Contacts in order along the curve, mm.
    p : (3,) float
        The reference point, mm.
    spacing_mm : float
        The sample spacing along the curve, mm.

    Returns
    -------
    DataCurve
        ``curve`` itself when it does not jump, else its contiguous part about ``p`` (same
        plane, approach and name).
    float
        The longer of the (one or two) jumps it is cut at, mm (0.0: none).
    """
    pts = curve.points
    index, length = jumps(pts, spacing_mm)
    if not len(index):
        return curve, 0.0
    at = int(np.argmin(np.linalg.norm(pts - as_vector3(p, "p"), axis=1)))
    before, after = index < at, index >= at
    lo = int(index[before][-1]) + 1 if before.any() else 0
    hi = int(index[after][0]) + 1 if after.any() else len(pts)
    cut_at = np.concatenate([length[before][-1:], length[after][:1]])  # the jumps cut at
    return DataCurve(pts[lo:hi], curve.plane_normal, curve.approach, name=curve.name), float(cut_at.max())


def _cut_jumps(run: SceneRun, scene: Scene, min_points: int, site_id: str,
               spent: Callable[[], float | None]) -> tuple[int, ...]:
    """Each data curve of ``run`` cut to its part on the local surface (:func:`cut_at_jumps`),
    in place; the contacts cut from each. :class:`SiteFailed` (``curve_leaves_surface``,
    ``spent()`` its robot seconds) when a part left has fewer than ``min_points`` contacts."""
    spacing = float(scene["sampling"]["spacing_mm"])
    kept, cut = [], []
    for curve in run.data:
        part, jump = cut_at_jumps(curve, run.reference, spacing)
        if len(part) < min_points:
            raise SiteFailed(site_id, "curve_leaves_surface",
                             f"curve {curve.name} jumps {jump:.3g} mm between neighbouring contacts (more than "
                             f"{JUMP_FACTOR:g} times its median step or the spacing): it leaves the local surface, "
                             f"where {len(part)} of its {len(curve)} contacts lie, fewer than the {min_points} a curve "
                             "needs", spent())
        kept.append(part)
        cut.append(len(curve) - len(part))
    run.data = kept
    return tuple(cut)


def touch_site(mesh: Mesh, sensor: RaycastSensor | None, spec: ExploreSpec, point: np.ndarray, approach: np.ndarray, *,
               site_id: str, order: int, strategy: str, normal_guess: np.ndarray | None = None,
               nthreads: int = 0, from_point: np.ndarray | None = None) -> SitePatch:
    """Touch the site at ``point`` and reconstruct its patch.

    Parameters
    ----------
    mesh : Mesh
    sensor : RaycastSensor or None
        The sensor to touch with; None (recommended): :func:`site_sensor` (the site's own
        noise seed).
    spec : ExploreSpec
    point : (3,) float
        The site on (or near) the surface, mm; snapped onto it along ``approach``.
    approach : (3,) float
        Unit approach, into the surface.
    site_id, order, strategy
        Stored in the :class:`SitePatch`; ``order`` also picks the noise seed.
    normal_guess : (3,) float, optional
        Expected outward normal (default ``-approach``) for :func:`~.sites.site_planes`.
    nthreads : int
        Open3D threads of the site's own sensor (0: all).
    from_point : (3,) float, optional
        Where the arm was before this site (the previous site's point), mm: the straight-line
        distance from there to this site's point is timed as a transit in ``robot_s`` (a
        lower bound: the arm may have to go round the object). None: the arm starts at the
        site.

    Returns
    -------
    SitePatch

    Raises
    ------
    SiteFailed
        No surface along the approach, a curve too short or jumping to another part of the
        surface, degenerate sampling, a failed fit, a patch too uncertain for any of it to
        enter a merged model, or a robot that cannot reach; named, with its ``reason``
        (:data:`REASONS`).
    """
    a = as_unit3(approach, "approach")
    guess = -a if normal_guess is None else as_unit3(normal_guess, "normal_guess")
    try:
        azimuths, tilts = site_planes(point, a, guess, spec.sampling["half_length_mm"], spec.sampling["n_curves"])
    except DegenerateSampling as err:
        raise SiteFailed(site_id, "degenerate", f"no well-conditioned sampling planes: {err}") from None
    scene = validate_scene(site_scene(spec, mesh, point, a, azimuths, tilts, order), f"{spec.path} (site {site_id})")
    sensor = sensor if sensor is not None else site_sensor(spec, mesh, order, nthreads)
    run = SceneRun()

    def spent() -> float | None:  # the robot seconds of a touch that failed after tracing its curves
        try:
            return _robot_s(spec, scene, run, sensor, site_id, from_point)
        except SiteFailed:
            return None

    try:
        sense_scene(scene, mesh, sensor, run, libigl=mesh.surface is None)
    except CurveTooShort as err:  # the tracker ran the curves, whatever it met
        raise SiteFailed(site_id, "curve_too_short", str(err), spent()) from None
    except SensingError as err:
        raise SiteFailed(site_id, "no_surface", str(err)) from None
    cut = _cut_jumps(run, scene, sensor.min_points, site_id, spent)
    try:
        reconstruct_scene(scene, mesh, run, validation=False)
    except DegenerateSampling as err:
        raise SiteFailed(site_id, "degenerate", str(err), spent()) from None
    except (ValueError, np.linalg.LinAlgError) as err:
        stage = "estimate" if run.estimate is None else "patch fit"
        raise SiteFailed(site_id, "fit_failed", f"the {stage} failed: {err}", spent()) from None
    est, patch = run.estimate, run.regularised
    data = np.vstack([c.points for c in run.data])
    residual = patch.residuals(data)
    truth = run.exact if run.exact is not None else run.libigl
    truth_row = None if truth is None else {**truth.as_dict(), "source": truth.source}
    site = SitePatch(
        site_id=str(site_id), order=int(order), strategy=str(strategy), point=np.asarray(run.reference, float),
        approach=np.asarray(run.approach, float), frame=np.asarray(patch.frame, float), k1=float(est.k1),
        k2=float(est.k2), k1_std=float(est.k1_std), k2_std=float(est.k2_std), normal_std=float(est.normal_std),
        coefficients=dict(patch.coefficients), domain=np.asarray(patch.domain, float),
        curves=tuple(np.asarray(c.points, float) for c in run.data),
        residual_rms_mm=float(np.sqrt(np.mean(residual ** 2))),
        robot_s=_robot_s(spec, scene, run, sensor, site_id, from_point), truth=truth_row, cut_points=cut,
    )
    _check_certain(site)
    return site


def _check_certain(site: SitePatch) -> None:
    """:class:`SiteFailed` (``uncertain``) when the patch's predicted height error
    (:func:`~.merge.sample_sigma_mm`) exceeds the merge's cap (:data:`~.merge.MAX_SIGMA_MM`)
    even at its reference point: no part of it would enter a merged model, so it is no patch
    of the surface (curves over an edge or a ridge, whose fit cannot follow them)."""
    at_p = float(sample_sigma_mm(site, np.zeros((1, 2)))[0])
    if not at_p <= MAX_SIGMA_MM:
        raise SiteFailed(site.site_id, "uncertain",
                         f"the patch's predicted height error is {at_p:.3g} mm even at its reference point, over the "
                         f"{MAX_SIGMA_MM:g} mm a merged model takes (its fit's residual RMS {site.residual_rms_mm:.3g} "
                         f"mm over {sum(len(c) for c in site.curves)} points): no part of it would enter the model",
                         site.robot_s)


__all__ = ["REASONS", "SiteFailed", "explore_mesh", "site_scene", "site_sensor", "touch_site"]
