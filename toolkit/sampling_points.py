"""Reference points for a sweep: well-spread surface points a probe can actually touch.

:func:`select_reference_points` draws area-weighted random candidates on a mesh (seeded), keeps
those that are

1. **reachable**: the first surface a ray meets coming from outside along the approach;
2. **not too oblique**: the surface normal within ``max_incidence_deg`` of the approach;
3. **away from holes and boundary edges**: farther than ``boundary_margin_mm`` from any
   boundary or non-manifold edge (so a curve and the ground-truth crop stay on the surface);

and then picks up to ``n`` of them by farthest-point sampling (a Poisson-disk-like spread
with exactly ``n`` points, and a guaranteed minimum distance when ``min_distance_mm`` is
given). Each pick is checked last with an ideal sensor: every data curve the scene will trace
must hit the surface at every sample, without jumping to another part of the surface (a step
between neighbouring contacts longer than :data:`JUMP_FACTOR` spacings); a point that fails is
skipped and the next farthest taken. Every skip is counted by reason.

Units: mm (the :class:`~toolkit.mesh.Mesh` coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np
from scipy.spatial import cKDTree

from ._open3d import o3d
from .curves import JUMP_FACTOR
from .geometry import as_unit3
from .mesh import Mesh
from .sensing import RaycastSensor, SensingError, planes_from_angles
from .sensor_cache import CELL_MM, SensorCache  # noqa: F401  (SensorCache's home; re-exported)

REACH_RTOL = 1e-6
"""A candidate is reachable when the first hit of its ray is within this fraction of the mesh
extent of the candidate itself."""

Approach = Sequence[float] | Literal["normal"]


@dataclass(frozen=True)
class CurveCheck:
    """The data curves a scene will trace, for the "curves stay on the surface" test.

    Attributes
    ----------
    azimuths_deg, tilts_deg : tuple of float
        Sampling planes (tilts may be None: zeros).
    half_length_mm, spacing_mm : float
    """

    azimuths_deg: tuple[float, ...]
    tilts_deg: tuple[float, ...] | None
    half_length_mm: float
    spacing_mm: float


@dataclass(frozen=True)
class PointSelection:
    """Reference points chosen on one mesh.

    Attributes
    ----------
    points : (n, 3) float
        On the surface, mm, in the order picked (farthest-point order).
    approaches : (n, 3) float
        Unit probe direction at each point (outside -> inside).
    normals : (n, 3) float
        Unit outward normal of the face under each point (``normals . approaches < 0``).
    min_distance_mm : float
        Smallest distance between two chosen points (inf for fewer than two).
    candidates : int
        Candidates drawn.
    skipped : dict
        Reason -> count: ``unreachable``, ``oblique``, ``near_boundary``,
        ``curve_leaves_surface``.
    """

    points: np.ndarray
    approaches: np.ndarray
    normals: np.ndarray
    min_distance_mm: float
    candidates: int
    skipped: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.points)


def surface_samples(mesh: Mesh, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-weighted random points on ``mesh`` and the unit normal of their faces.

    Returns
    -------
    points : (n, 3) float
        mm.
    normals : (n, 3) float
        Face normals as wound (not necessarily outward).
    """
    if int(n) < 1:
        raise ValueError(f"number of candidates must be >= 1, got {n!r}")
    rng = np.random.default_rng(seed)
    tri = mesh.vertices[mesh.faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    face = rng.choice(len(tri), size=int(n), p=area / area.sum())
    r1, r2 = rng.random(int(n)), rng.random(int(n))
    s = np.sqrt(r1)
    bary = np.column_stack([1 - s, s * (1 - r2), s * r2])
    points = np.einsum("ij,ijk->ik", bary, tri[face])
    normals = cross[face] / np.maximum(area[face], 1e-300)[:, None]
    return points, normals


def outward_sign(mesh: Mesh) -> float:
    """+1 when the faces are wound outward (positive signed volume), -1 when inward; +1 for an
    open mesh, whose inside is undefined."""
    if not mesh.report.watertight:
        return 1.0
    tri = mesh.vertices[mesh.faces] - mesh.vertices.mean(axis=0)
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()
    return 1.0 if vol >= 0 else -1.0


def boundary_distance(mesh: Mesh, points: np.ndarray) -> np.ndarray:
    """Distance from each of ``points (n, 3)`` to the nearest boundary or non-manifold edge, mm.

    The edges are sampled at a quarter of the mean edge length, so the distance is accurate
    to about that (and never overestimated by more). Returns ``(n,)`` float, inf for a
    closed manifold mesh.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    f = mesh.faces
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    bad = uniq[counts != 2]
    if len(bad) == 0:
        return np.full(len(pts), np.inf)
    a, b = mesh.vertices[bad[:, 0]], mesh.vertices[bad[:, 1]]
    step = 0.25 * mesh.mean_edge_length
    k = int(np.ceil(np.linalg.norm(b - a, axis=1).max() / step)) + 1
    t = np.linspace(0.0, 1.0, k)
    samples = (a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3)
    d, _ = cKDTree(samples).query(pts)
    return np.maximum(d - 0.5 * step, 0.0)


def _first_hits(mesh: Mesh, points: np.ndarray, approaches: np.ndarray, standoff: float) -> np.ndarray:
    """Distance from each ray start ``points - standoff * approaches`` to its first hit along
    ``approaches`` (inf for a miss), in one batched Open3D call, coordinates relative to the
    mesh centroid (float32)."""
    origin = mesh.vertices.mean(axis=0)
    scene = o3d.t.geometry.RaycastingScene(nthreads=1)
    scene.add_triangles(o3d.core.Tensor((mesh.vertices - origin).astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    rays = np.hstack([points - origin - standoff * approaches, approaches]).astype(np.float32)
    return scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)["t_hit"].numpy().astype(float)


def reachable(mesh: Mesh, points: np.ndarray, approaches: np.ndarray) -> np.ndarray:
    """Which of ``points (n, 3)`` a probe coming from outside along ``approaches (n, 3)`` (unit,
    into the surface) touches first: the first hit of a ray from one mesh extent behind the
    point is the point itself, within :data:`REACH_RTOL` of the extent. Returns ``(n,)`` bool."""
    pts = np.asarray(points, float).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros(0, bool)
    standoff = max(mesh.extent, 1.0)
    t_hit = _first_hits(mesh, pts, np.asarray(approaches, float).reshape(-1, 3), standoff)
    return np.abs(t_hit - standoff) <= REACH_RTOL * standoff + 1e-6 * mesh.mean_edge_length + 1e-4


def curve_leaves_surface(sensor: RaycastSensor, point: np.ndarray, approach: np.ndarray, check: CurveCheck) -> bool:
    """True when an ideal trace of ``check``'s curves at ``point`` misses the surface somewhere,
    jumps (a step longer than :data:`JUMP_FACTOR` spacings between neighbouring contacts), or
    cannot reach ``point`` (another part of the object in the way of a tilted plane's probe)."""
    planes = planes_from_angles(approach, check.azimuths_deg, check.tilts_deg, prefix="check")
    try:
        results = sensor.trace_detailed(point, planes, check.half_length_mm, check.spacing_mm)
    except SensingError:
        return True
    for r in results:
        if r.curve is None or r.n_misses or r.n_gaps:
            return True
        steps = np.linalg.norm(np.diff(r.curve.points, axis=0), axis=1)
        if len(steps) and steps.max() > JUMP_FACTOR * check.spacing_mm:
            return True
    return False


def _farthest_points(pool: np.ndarray, pool_app: np.ndarray, n: int, seed: int, min_distance_mm: float | None,
                     curve_checks: Sequence[CurveCheck], sensors: SensorCache, skipped: dict[str, int]) -> list[int]:
    """Farthest-point sampling of ``pool (m, 3)`` with the curve check at each pick.

    ``dist[i]`` is candidate ``i``'s distance to the nearest chosen point (-inf once chosen or
    rejected). A new point can only lower the distances of candidates nearer to it than the
    current largest distance, so only those (a k-d tree ball query) are updated: the same
    values as updating every candidate, in about ``m log n`` work instead of ``m n``.
    """
    tree = cKDTree(pool)
    dist = np.full(len(pool), np.inf)
    chosen: list[int] = []
    rng = np.random.default_rng([seed, 1])
    nxt = int(rng.integers(len(pool)))
    while len(chosen) < n:
        reach = dist[nxt]
        if np.isneginf(reach):
            break  # every candidate is chosen or rejected
        if chosen and min_distance_mm is not None and reach < min_distance_mm:
            break
        p, a = pool[nxt], pool_app[nxt]
        s = sensors.sensor(p, a)
        if any(curve_leaves_surface(s, p, a, c) for c in curve_checks):
            skipped["curve_leaves_surface"] += 1
        else:
            chosen.append(nxt)
            if np.isinf(reach):
                near = np.arange(len(pool))
            else:  # a hair wider than the largest distance: the tree's rounding is not ours
                near = np.asarray(tree.query_ball_point(p, reach * (1 + 1e-9) + 1e-12), dtype=np.intp)
            dist[near] = np.minimum(dist[near], np.linalg.norm(pool[near] - p, axis=1))
        dist[nxt] = -np.inf
        dist[chosen] = -np.inf
        nxt = int(np.argmax(dist))
    return chosen


def select_reference_points(
    mesh: Mesh,
    n: int,
    approach: Approach,
    *,
    seed: int = 0,
    min_distance_mm: float | None = None,
    boundary_margin_mm: float = 0.0,
    max_incidence_deg: float = 60.0,
    candidates: int | None = None,
    curve_checks: Sequence[CurveCheck] = (),
    sensors: SensorCache | None = None,
) -> PointSelection:
    """Choose up to ``n`` well-spread, touchable reference points on ``mesh``.

    Parameters
    ----------
    mesh : Mesh
        mm.
    n : int
        Points wanted (fewer are returned when the surface runs out of valid candidates or
        ``min_distance_mm`` stops the picking).
    approach : (3,) float or "normal"
        Probe direction, shared by all points, or ``"normal"``: each point is pressed along
        its inward normal (outward taken from the winding, checked by the signed volume on a
        closed mesh).
    seed : int
        Seed of the candidate draw (and of the first pick).
    min_distance_mm : float, optional
        Stop when the next farthest candidate is nearer than this to a chosen point.
    boundary_margin_mm : float
        Minimum distance to a hole or boundary edge, mm.
    max_incidence_deg : float
        Largest angle between the outward normal and ``-approach``, in (0, 90).
    candidates : int, optional
        Candidates drawn (default ``max(2000, 40 n)``).
    curve_checks : sequence of CurveCheck
        Curves that must stay on the surface at every chosen point (all settings of a sweep).
    sensors : SensorCache, optional
        Reused ideal sensors (one is made otherwise).

    Returns
    -------
    PointSelection
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if not (0 < max_incidence_deg < 90):
        raise ValueError(f"max_incidence_deg must be in (0, 90), got {max_incidence_deg!r}")
    if boundary_margin_mm < 0:
        raise ValueError(f"boundary_margin_mm must be >= 0, got {boundary_margin_mm!r}")
    n_cand = int(candidates) if candidates is not None else max(2000, 40 * int(n))
    pts, normals = surface_samples(mesh, n_cand, seed)
    normals = normals * outward_sign(mesh)
    if isinstance(approach, str):
        if approach != "normal":
            raise ValueError(f"approach must be three numbers or 'normal', got {approach!r}")
        app = -normals
    else:
        app = np.broadcast_to(as_unit3(approach, "approach"), pts.shape).copy()
    cos = -np.einsum("ij,ij->i", normals, app)
    if not mesh.report.watertight:  # no inside: either side of an open sheet may be touched
        normals = np.where(cos[:, None] < 0, -normals, normals)
        cos = np.abs(cos)
    skipped = {"unreachable": 0, "oblique": 0, "near_boundary": 0, "curve_leaves_surface": 0}

    oblique = cos < np.cos(np.radians(max_incidence_deg))
    skipped["oblique"] = int(oblique.sum())
    keep = ~oblique
    reach = reachable(mesh, pts[keep], app[keep])
    idx = np.flatnonzero(keep)
    skipped["unreachable"] = int((~reach).sum())
    keep[idx[~reach]] = False
    if boundary_margin_mm > 0 and keep.any():
        near = boundary_distance(mesh, pts[keep]) < boundary_margin_mm
        idx = np.flatnonzero(keep)
        skipped["near_boundary"] = int(near.sum())
        keep[idx[near]] = False

    pool, pool_app, pool_n = pts[keep], app[keep], normals[keep]
    chosen: list[int] = []
    if len(pool):
        own = sensors is None
        sensors = SensorCache(mesh) if own else sensors
        try:
            chosen = _farthest_points(pool, pool_app, n, seed, min_distance_mm, curve_checks, sensors, skipped)
        finally:
            if own:  # its scenes go now, not when the garbage collector finds the cache
                sensors.clear()
    sel = np.asarray(chosen, int)
    chosen_pts = pool[sel] if len(sel) else np.zeros((0, 3))
    if len(sel) > 1:
        d, _ = cKDTree(chosen_pts).query(chosen_pts, k=2)
        min_d = float(d[:, 1].min())
    else:
        min_d = float("inf")
    return PointSelection(
        points=chosen_pts,
        approaches=pool_app[sel] if len(sel) else np.zeros((0, 3)),
        normals=pool_n[sel] if len(sel) else np.zeros((0, 3)),
        min_distance_mm=min_d,
        candidates=n_cand,
        skipped=skipped,
    )
