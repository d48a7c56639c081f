"""Touch sensing (thesis Section 2.2): the :class:`TouchSensor` protocol and a ray-cast sensor.

The probe moves in a sampling plane through the reference point ``p`` and presses along an
in-plane approach direction; each contact is one point of a :class:`~toolkit.curves.DataCurve`.
:class:`RaycastSensor` simulates that on a triangle mesh with Open3D's ``RaycastingScene``:
every curve's rays go to the library in one batched ``cast_rays`` call, in coordinates
relative to ``p`` (Open3D is float32, and a scan can sit hundreds of mm from its origin), and
each hit is then re-intersected in float64 with the plane of the triangle it hit.

Sensor effects are modelled only when asked for; each is a small frozen dataclass and
``None`` means off (see :class:`SensorEffects`). Misses and gaps make curves shorter, never
NaN; a curve left with fewer than ``min_points`` contacts raises :class:`CurveTooShort`
naming it (or is flagged in :meth:`RaycastSensor.trace_detailed`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from ._open3d import o3d
from .curves import DataCurve
from .geometry import as_unit3, as_vector3, sampling_planes, unit
from .mesh import Mesh
from .tolerances import TOL

REBASE_MM = 50.0
"""The ray-casting scene is rebuilt around a new reference point farther than this (mm) from
the current origin. Open3D's float32 then sees coordinates of at most ~(REBASE_MM + standoff),
and every hit is re-intersected in float64 anyway, so this only bounds which triangle is
picked within ~1e-5 mm of an edge."""

GRAZING_COS = 1e-9
"""Rays more nearly parallel to the triangle they hit than this (cosine) count as misses."""

DEFAULT_MIN_POINTS = 5
"""Fewest contacts a curve may have (a local quadratic fit needs a few on each side)."""

ARC_OVERSAMPLING = 8
"""Dense samples per requested spacing used to measure arc length (:class:`SampleSpacing`)."""

TIP_GRID = 24
"""Coarse samples along each ray when searching the first contact of a round tip."""

TIP_BISECTIONS = 40
"""Bisection steps refining the tip contact (each halves a bracket of a few tip radii)."""

TIP_MAX_SLOPE_FACTOR = 6.0
"""The tip search starts ``factor * radius`` before the bare-ray hit (slopes up to ~80 deg)."""


SLIP_DEPTH_STEPS = 10.0
"""A ray whose hit lies deeper than every neighbour's by more than this many sample spacings,
or that missed beside a neighbour's hit, is cast again beside itself (:data:`SLIP_OFFSET`):
Open3D's intersection is not watertight, and a ray through a mesh vertex or edge (as the one
through a reference point on a vertex) can slip through it to the far side of the object."""

SLIP_OFFSET = 1e-3
"""How far beside a suspect ray (a fraction of the sample spacing, along the track) its two
recasts go; the nearest hit of the three is kept."""

_INVALID_ID = np.iinfo(np.uint32).max
"""Open3D's primitive id of a ray that hit nothing."""


class SensingError(RuntimeError):
    """Touch sensing failed (no surface along the approach, or unusable curves)."""


class CurveTooShort(SensingError):
    """One or more curves have too few contacts; the message names each and why."""

    def __init__(self, results: Sequence["TraceResult"], min_points: int) -> None:
        self.results = list(results)
        parts = [
            f"{r.name}: {r.n_contacts} contacts of {r.n_requested} requested "
            f"({r.n_misses} missed the mesh, {r.n_gaps} beyond the reach limit), "
            f"need {min_points}"
            for r in self.results
        ]
        super().__init__("curve too short: " + "; ".join(parts))


# ----------------------------------------------------------------------------- requests


@dataclass(frozen=True)
class SamplingPlane:
    """One sampling plane through the reference point.

    Parameters
    ----------
    normal : (3,) float
        Unit plane normal.
    approach : (3,) float
        Unit in-plane direction the probe presses along (outside -> inside).
    name : str
        Label of the resulting curve.
    """

    normal: np.ndarray
    approach: np.ndarray
    name: str = "curve"
    track: np.ndarray = field(init=False, repr=False, compare=False)
    """Unit tracking direction ``normal x approach`` (in-plane, across the approach)."""

    def __post_init__(self) -> None:
        n = as_unit3(self.normal, f"{self.name}: normal")
        a = as_unit3(self.approach, f"{self.name}: approach")
        a_in = a - n * (a @ n)
        if np.linalg.norm(a_in) < 1e-6:
            raise ValueError(f"{self.name}: approach is perpendicular to the sampling plane")
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "approach", unit(a_in))
        object.__setattr__(self, "track", np.cross(n, self.approach))


def planes_from_angles(
    approach: np.ndarray,
    azimuths_deg: Sequence[float],
    tilts_deg: Sequence[float] | None = None,
    prefix: str = "curve",
) -> list[SamplingPlane]:
    """Sampling planes from azimuths and tilts (see :func:`toolkit.geometry.sampling_planes`).

    Curve ``i`` is named ``f"{prefix}{i}"``.
    """
    normals, _, approaches = sampling_planes(approach, azimuths_deg, tilts_deg)
    return [SamplingPlane(n, a, f"{prefix}{i}") for i, (n, a) in enumerate(zip(normals, approaches))]


# ----------------------------------------------------------------------------- effects


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


@dataclass(frozen=True)
class PositionNoise:
    """Gaussian error of each reported position: ``sigma_mm`` per axis (mm), isotropic unless
    ``off_plane_mm`` sets the sigma along the sampling plane's normal apart (mm; 0 is a
    tracker that stays in its plane, as the thesis's robot did: its error lies in the plane)."""

    sigma_mm: float
    seed: int = 0
    off_plane_mm: float | None = None

    def __post_init__(self) -> None:
        _check(np.isfinite(self.sigma_mm) and self.sigma_mm >= 0, f"noise sigma_mm must be >= 0, got {self.sigma_mm!r}")
        _check(self.off_plane_mm is None or (np.isfinite(self.off_plane_mm) and self.off_plane_mm >= 0),
               f"noise off_plane_mm must be >= 0, got {self.off_plane_mm!r}")

    @property
    def active(self) -> bool:
        return self.sigma_mm > 0 or bool(self.off_plane_mm)

    def sample(self, rng: np.random.Generator, n_points: int, plane_normal: np.ndarray) -> np.ndarray:
        """``(n_points, 3)`` position errors (mm) for one curve in the plane of ``plane_normal``."""
        e = rng.normal(0.0, self.sigma_mm, (n_points, 3))
        if self.off_plane_mm is not None:  # replace the component along the normal
            e += np.outer(rng.normal(0.0, self.off_plane_mm, n_points) - e @ plane_normal, plane_normal)
        return e


@dataclass(frozen=True)
class SampleSpacing:
    """How contacts are spaced along a curve.

    Without this effect samples are uniform along the tracking direction (the projection of
    the curve onto the line across the approach). With it, ``along="arc"`` spaces them
    uniformly along the curve's arc length, as a tracker moving at constant speed does, and
    ``jitter_mm`` adds Gaussian timing jitter to every sample position (mm).
    """

    along: str = "arc"
    jitter_mm: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        _check(self.along in ("arc", "track"), f"spacing along must be 'arc' or 'track', got {self.along!r}")
        _check(np.isfinite(self.jitter_mm) and self.jitter_mm >= 0, f"spacing jitter_mm must be >= 0, got {self.jitter_mm!r}")


@dataclass(frozen=True)
class ProbeTip:
    """A round probe tip of ``radius_mm``: its centre traces the offset surface.

    ``recover_contact=True`` reports the true contact point on the surface (what a sensor that
    knows the contact normal would report); ``False`` reports the tip centre.
    """

    radius_mm: float
    recover_contact: bool = False

    def __post_init__(self) -> None:
        _check(np.isfinite(self.radius_mm) and self.radius_mm > 0, f"tip radius_mm must be > 0, got {self.radius_mm!r}")


@dataclass(frozen=True)
class OutOfPlaneDeviation:
    """The controller strays from the sampling plane by a Gaussian offset along its normal.

    The contact is real (on the surface) but off the plane. ``sigma_mm`` is the standard
    deviation; ``correlation_mm`` > 0 smooths the offset along the curve (a drifting controller)
    with a Gaussian kernel of that width, rescaled to keep ``sigma_mm``.
    """

    sigma_mm: float
    correlation_mm: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        _check(np.isfinite(self.sigma_mm) and self.sigma_mm >= 0, f"deviation sigma_mm must be >= 0, got {self.sigma_mm!r}")
        _check(np.isfinite(self.correlation_mm) and self.correlation_mm >= 0, f"deviation correlation_mm must be >= 0, got {self.correlation_mm!r}")


@dataclass(frozen=True)
class ReachLimit:
    """No contact where the surface normal is more than ``max_slope_deg`` from ``-approach``.

    The 4-DOF arm cannot tilt the pin; on steep parts the pin slides off, leaving a gap.
    """

    max_slope_deg: float

    def __post_init__(self) -> None:
        _check(0 < self.max_slope_deg <= 90, f"reach max_slope_deg must be in (0, 90], got {self.max_slope_deg!r}")


@dataclass(frozen=True)
class BeamBending:
    """Residual error of the beam-bending compensation, proportional to the contact force.

    Each contact is reported ``error_mm_per_n * F`` behind the surface (against the approach),
    with ``F = force_n`` plus Gaussian variation of ``force_sigma_n`` (clipped at 0), newtons.
    """

    force_n: float
    error_mm_per_n: float
    force_sigma_n: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        _check(np.isfinite(self.force_n) and self.force_n >= 0, f"bending force_n must be >= 0, got {self.force_n!r}")
        _check(np.isfinite(self.error_mm_per_n), f"bending error_mm_per_n must be finite, got {self.error_mm_per_n!r}")
        _check(np.isfinite(self.force_sigma_n) and self.force_sigma_n >= 0, f"bending force_sigma_n must be >= 0, got {self.force_sigma_n!r}")


@dataclass(frozen=True)
class SensorEffects:
    """Which sensor effects to model; ``None`` leaves an effect out (the default: ideal)."""

    noise: PositionNoise | None = None
    spacing: SampleSpacing | None = None
    tip: ProbeTip | None = None
    deviation: OutOfPlaneDeviation | None = None
    reach: ReachLimit | None = None
    bending: BeamBending | None = None


# ----------------------------------------------------------------------------- protocol


@runtime_checkable
class TouchSensor(Protocol):
    """Anything that touches a surface: the simulated sensor here, the rig's tracker later.

    All positions in mm, in the sensor's world frame.
    """

    def snap_to_surface(self, point: np.ndarray, approach: np.ndarray) -> np.ndarray:
        """Where a probe coming along ``approach`` ``(3,)`` touches the surface near ``point``
        ``(3,)``, on the line through it, mm (its first contact)."""
        ...

    def trace(
        self,
        reference: np.ndarray,
        planes: Sequence[SamplingPlane],
        half_length_mm: float,
        spacing_mm: float,
    ) -> list[DataCurve]:
        """One data curve per plane through ``reference`` ``(3,)``, over ``+-half_length_mm``
        along each plane's tracking direction, samples ``spacing_mm`` apart.

        Raises :class:`CurveTooShort` when a curve has too few contacts.
        """
        ...


@dataclass(frozen=True, eq=False)
class TraceResult:
    """One traced curve and what happened to its samples.

    Attributes
    ----------
    name : str
    curve : DataCurve or None
        None when no contact was made at all.
    n_requested, n_contacts, n_misses, n_gaps : int
        Samples requested, contacts kept, rays that missed the mesh (or grazed it),
        contacts dropped beyond the reach limit.
    too_short : bool
        Fewer than ``min_points`` contacts.
    """

    name: str
    curve: DataCurve | None
    n_requested: int
    n_contacts: int
    n_misses: int
    n_gaps: int
    too_short: bool


# ----------------------------------------------------------------------------- sensor


@dataclass
class _Scene:
    """A ray-casting scene built in coordinates relative to ``origin``, with float64 planes.

    ``face_planes (m, 4)`` holds each triangle's plane ``n . x = offset`` as ``(n, offset)``
    ``n . x = offset`` in the same relative coordinates, for the float64 refinement.
    """

    origin: np.ndarray
    scene: object
    face_planes: np.ndarray


class RaycastSensor:
    """Simulated touch sensor on a triangle mesh (Open3D ``RaycastingScene``).

    Parameters
    ----------
    mesh : Mesh
        The touched object, mm. Any winding: the first triangle along each ray is the contact,
        whichever side it faces (scans are not always wound outward). Each ray starts
        ``standoff_mm`` behind its sample, which must put it outside the object.
    effects : SensorEffects, optional
        Sensor effects to model (default none: ideal contacts).
    standoff_mm : float, optional
        How far behind each sample the probe starts along the approach, mm (default: the
        mesh's bounding-box diagonal, so every ray starts outside the object).
    min_points : int
        Fewest contacts a curve may have (default :data:`DEFAULT_MIN_POINTS`).
    nthreads : int
        Threads for Open3D (0 = all cores).

    Notes
    -----
    Construction does not build the ray-casting scene; the first query does, in coordinates
    relative to its reference point, and rebuilds it when the reference moves by more than
    :data:`REBASE_MM`.
    """

    def __init__(
        self,
        mesh: Mesh,
        effects: SensorEffects | None = None,
        *,
        standoff_mm: float | None = None,
        min_points: int = DEFAULT_MIN_POINTS,
        nthreads: int = 0,
    ) -> None:
        if not isinstance(mesh, Mesh):
            raise ValueError(f"mesh must be a toolkit.mesh.Mesh, got {type(mesh).__name__}")
        self.mesh = mesh
        self.effects = effects if effects is not None else SensorEffects()
        if not isinstance(self.effects, SensorEffects):
            raise ValueError(f"effects must be a SensorEffects, got {type(effects).__name__}")
        self.standoff_mm = float(standoff_mm) if standoff_mm is not None else max(mesh.extent, 1.0)
        if not (np.isfinite(self.standoff_mm) and self.standoff_mm > 0):
            raise ValueError(f"standoff_mm must be > 0, got {standoff_mm!r}")
        if int(min_points) < 1:
            raise ValueError(f"min_points must be >= 1, got {min_points!r}")
        self.min_points = int(min_points)
        self.nthreads = int(nthreads)
        self._scene: _Scene | None = None
        self._c32: np.ndarray | None = None  # float32 ray coefficients of the last u grid
        self._c32_key: tuple | None = None

    # -- scene -------------------------------------------------------------------------

    def _scene_at(self, origin: np.ndarray) -> _Scene:
        if self._scene is not None and np.linalg.norm(self._scene.origin - origin) <= REBASE_MM:
            return self._scene
        rel = self.mesh.vertices - origin
        scene = o3d.t.geometry.RaycastingScene(nthreads=self.nthreads)
        scene.add_triangles(
            o3d.core.Tensor(rel.astype(np.float32)),
            o3d.core.Tensor(self.mesh.faces.astype(np.uint32)),
        )
        tri = rel[self.mesh.faces]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
        offsets = np.einsum("ij,ij->i", fn, tri.mean(axis=1))
        self._scene = _Scene(origin.copy(), scene, np.column_stack([fn, offsets]))
        return self._scene

    def _cast_params(self, sc: _Scene, origins: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast rays ``origins (n, 3)`` (relative to the scene origin) along one unit ``direction``.

        Returns ``hit (n,) bool``, the float64 ray parameter ``t (n,)`` of each hit (the hit is
        ``origin + t * direction``, re-intersected with the plane of the triangle Open3D hit;
        meaningless where not hit) and unit face normals ``(n, 3)`` as wound (either side).
        """
        n = len(origins)
        rays = np.empty((n, 6), np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = direction
        hit, all_hit, planes = self._hit_planes(sc, rays)
        normals = planes[:, :3]
        denom = normals @ direction
        ok = hit & (np.abs(denom) > GRAZING_COS)  # either side: the winding may be inward
        if not all_hit or not ok.all():
            denom = np.where(ok, denom, -1.0)
        t = planes[:, 3].copy()
        t -= np.einsum("ij,ij->i", normals, origins)
        t /= denom
        return ok, t, normals

    def _cast_sweep(
        self, sc: _Scene, coeffs: np.ndarray, dirs: np.ndarray, shift: np.ndarray, c32: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One planar sweep, rays from ``shift + coeffs (n, k) @ dirs (k, 3)`` along ``dirs[1]``.

        ``dirs`` rows are the tracking direction, the approach (the ray direction) and
        optionally the plane normal; ``coeffs`` columns their coefficients (``u``, ``-L``,
        offset). The same computation as :meth:`_cast_params`, with the float64 dot products
        ``normal . origin`` assembled from ``k`` matrix-vector products: the hot path of every
        trace. Returns ``hit``, the ray parameter ``t`` and normals.
        """
        a = dirs[1]
        k = len(dirs)
        # rays (n, 6) = [coeffs, 1] @ [[dirs, 0], [shift, a]], in float32 (Open3D's type)
        if c32 is None:  # [coeffs, 1] in float32 (callers may pass it, shared by many sweeps)
            c32 = np.empty((len(coeffs), k + 1), np.float32)
            c32[:, :k] = coeffs
            c32[:, k] = 1.0
        m = np.zeros((k + 1, 6), np.float32)
        m[:k, :3] = dirs
        m[k, :3] = shift
        m[k, 3:] = a
        hit, all_hit, planes = self._hit_planes(sc, c32 @ m)
        normals = planes[:, :3]
        denom = normals @ a
        ok = hit & (np.abs(denom) > GRAZING_COS)
        t = planes[:, 3] - normals @ shift if shift.any() else planes[:, 3].copy()
        t -= coeffs[:, 1] * denom
        for j in range(k):
            if j != 1:
                t -= coeffs[:, j] * (normals @ dirs[j])
        t /= denom if (all_hit and ok.all()) else np.where(ok, denom, -1.0)
        return ok, t, normals

    def _hit_planes(self, sc: _Scene, rays: np.ndarray) -> tuple[np.ndarray, bool, np.ndarray]:
        """One batched ``cast_rays`` of ``rays (n, 6)`` float32: ``hit (n,)``, whether all
        hit, and the plane ``(n, 4)`` of each ray's triangle (triangle 0's where it missed)."""
        out = sc.scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
        ids = out["primitive_ids"].numpy()
        hit = ids != _INVALID_ID
        all_hit = bool(hit.all())
        idx = ids if all_hit else np.where(hit, ids, 0)
        return hit, all_hit, np.take(sc.face_planes, idx, axis=0)  # one gather per ray

    def _cast(self, sc: _Scene, origins: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Like :meth:`_cast_params`, returning hit points ``(n, 3)`` (relative) instead of ``t``."""
        ok, t, normals = self._cast_params(sc, origins, direction)
        return ok, origins + np.multiply.outer(t, direction), normals

    # -- public API --------------------------------------------------------------------

    def snap_to_surface(self, point: np.ndarray, approach: np.ndarray) -> np.ndarray:
        """The surface point on the line through ``point`` along ``approach`` where a probe
        lands: of the first surface met from ``standoff_mm`` behind ``point`` (a probe's first
        contact, as the rig's tracker snaps) and the first one ahead of ``point``, the nearer
        to ``point``. Both are the surface nearest ``point`` on the line when ``point`` is
        near the surface; deep inside an object, or beyond its far side, the nearest surface
        on the line can be another one.

        Parameters
        ----------
        point : (3,) float
            Near the surface, mm.
        approach : (3,) float
            Probe direction (outside -> inside).

        Returns
        -------
        (3,) float
            On the mesh, mm. Raises :class:`SensingError` when the line misses the mesh.
        """
        p = as_vector3(point, "point")
        a = as_unit3(approach, "approach")
        sc = self._scene_at(p)
        # The first surface along +a from far behind p, and the first one ahead of p.
        shift = p - sc.origin  # p in scene coordinates
        origins = shift + np.array([-self.standoff_mm * a, np.zeros(3)])
        ok, pts, _ = self._cast(sc, origins, a)
        candidates = pts[ok] - shift
        if len(candidates) == 0:
            raise SensingError(f"no surface along the approach {a.tolist()} through {p.tolist()}")
        best = candidates[np.argmin(np.linalg.norm(candidates, axis=1))]
        return p + best

    def trace(
        self,
        reference: np.ndarray,
        planes: Sequence[SamplingPlane],
        half_length_mm: float,
        spacing_mm: float,
    ) -> list[DataCurve]:
        """Data curves through ``reference``, one per plane (see :class:`TouchSensor`).

        Raises
        ------
        CurveTooShort
            Naming every curve with fewer than ``min_points`` contacts.
        SensingError
            Naming the curve whose ray through ``reference`` first touches the mesh farther
            from it than ``TOL.nearest_point_rtol`` of the half-length (also raised by
            :meth:`trace_detailed`): something lies between the probe's start and the point,
            or the point is off the surface.
        """
        results = self.trace_detailed(reference, planes, half_length_mm, spacing_mm)
        short = [r for r in results if r.too_short]
        if short:
            raise CurveTooShort(short, self.min_points)
        return [r.curve for r in results]  # type: ignore[misc]

    def trace_detailed(
        self,
        reference: np.ndarray,
        planes: Sequence[SamplingPlane],
        half_length_mm: float,
        spacing_mm: float,
    ) -> list[TraceResult]:
        """Like :meth:`trace` but never raises for short curves: returns a :class:`TraceResult` each.

        Parameters
        ----------
        reference : (3,) float
            Reference point ``p``, mm (on or near the surface).
        planes : sequence of SamplingPlane
            Sampling planes through ``p``.
        half_length_mm : float
            Samples cover ``[-half_length_mm, half_length_mm]`` along each tracking direction
            (along the arc with ``SampleSpacing(along="arc")``).
        spacing_mm : float
            Distance between consecutive samples, mm.
        """
        p = as_vector3(reference, "reference")
        half = float(half_length_mm)
        step = float(spacing_mm)
        if not (np.isfinite(half) and half > 0):
            raise ValueError(f"half_length_mm must be > 0, got {half_length_mm!r}")
        if not (np.isfinite(step) and 0 < step <= half):
            raise ValueError(f"spacing_mm must be in (0, half_length_mm], got {spacing_mm!r}")
        planes = list(planes)
        if not planes or not all(isinstance(pl, SamplingPlane) for pl in planes):
            raise ValueError("planes must be a non-empty sequence of SamplingPlane")
        sc = self._scene_at(p)
        return [self._trace_one(sc, p, i, pl, half, step) for i, pl in enumerate(planes)]

    # -- one curve ---------------------------------------------------------------------

    def _rng(self, seed: int, index: int, salt: int) -> np.random.Generator:
        return np.random.default_rng([int(seed), index, salt])

    def _positions(self, sc: _Scene, shift: np.ndarray, index: int, plane: SamplingPlane, half: float, step: float) -> np.ndarray:
        """Track coordinates ``u (k,)`` of the samples, mm, ordered (``shift``: p in scene
        coordinates)."""
        k = int(np.floor(half / step + 1e-9))
        u = step * np.arange(-k, k + 1, dtype=np.float64)
        spacing = self.effects.spacing
        if spacing is None:
            return u
        if spacing.along == "arc":
            dense_u = np.linspace(-half, half, 2 * k * ARC_OVERSAMPLING + 1)
            origins = shift + dense_u[:, None] * plane.track - self.standoff_mm * plane.approach
            ok, pts, _ = self._cast(sc, origins, plane.approach)
            if np.count_nonzero(ok) >= 2:
                du, dp = dense_u[ok], pts[ok]
                arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dp, axis=0), axis=1))])
                arc -= np.interp(0.0, du, arc)  # arc length measured from the reference
                # whole steps within the measured arc at both ends (the arc, summed from chords,
                # can fall short of a whole step by rounding, as on a plane: hence the 1e-9)
                targets = step * np.arange(-int(np.floor(-arc[0] / step + 1e-9)), int(np.floor(arc[-1] / step + 1e-9)) + 1)
                targets = targets[np.abs(targets) <= half * (1.0 + 1e-9)]
                u = np.interp(targets, arc, du)
        if spacing.jitter_mm > 0:
            u = np.sort(u + self._rng(spacing.seed, index, 1).normal(0.0, spacing.jitter_mm, len(u)))
        return u

    def _trace_one(self, sc: _Scene, p: np.ndarray, index: int, plane: SamplingPlane, half: float, step: float) -> TraceResult:
        fx = self.effects
        a, n, t = plane.approach, plane.normal, plane.track
        u = self._positions(sc, p - sc.origin, index, plane, half, step)
        offset = None
        if fx.deviation is not None:
            offset = self._rng(fx.deviation.seed, index, 2).normal(0.0, 1.0, len(u))
            if fx.deviation.correlation_mm > 0 and len(u) > 1:
                from scipy.ndimage import gaussian_filter1d

                offset = gaussian_filter1d(offset, fx.deviation.correlation_mm / step, mode="nearest")
                offset /= max(float(np.std(offset)), 1e-300)
            offset = offset * fx.deviation.sigma_mm
        # Positions as coefficients over a small basis: a ray starts at
        # p + u_i t - L a (+ off_i n), so the rays and the hit points are each one small matrix
        # product. ``shift`` is p in scene coordinates (the scene origin is within REBASE_MM).
        shift = p - sc.origin
        dirs = np.vstack([t, a, n]) if offset is not None else np.vstack([t, a])
        k = len(dirs)
        coeffs = np.empty((k + 1, len(u))).T  # column-major: cheap column writes
        coeffs[:, 0] = u
        coeffs[:, 1] = -self.standoff_mm
        if offset is not None:
            coeffs[:, 2] = offset
        coeffs[:, k] = 1.0
        c32 = None
        if offset is None and fx.spacing is None:  # the same u grid for every plane: reuse
            key = (len(u), float(u[0]), float(u[-1]), self.standoff_mm)
            if self._c32_key != key:
                self._c32 = np.column_stack([u, np.full(len(u), -self.standoff_mm), np.ones(len(u))]).astype(np.float32)
                self._c32_key = key
            c32 = self._c32
        ok, t_hit, normals = self._cast_sweep(sc, coeffs[:, :k], dirs, shift, c32)
        self._recast_slips(sc, coeffs, dirs, shift, step, ok, t_hit, normals)
        self._check_reference_reached(plane, u, ok, t_hit, half, step)
        coeffs[:, 1] += t_hit
        n_requested = len(u)
        n_misses = n_requested - int(np.count_nonzero(ok))
        if n_misses:
            coeffs, t_hit, normals = coeffs[ok], t_hit[ok], normals[ok]
        needs_relative = fx.tip is not None or fx.bending is not None or fx.noise is not None or fx.reach is not None
        # (basis^T coeffs^T)^T is column-major, which makes per-row checks downstream fast
        basis = np.vstack([dirs, shift if needs_relative else p])
        pts = (basis.T @ coeffs.T).T  # scene coordinates, or world coordinates directly
        if fx.tip is not None:
            origins = pts - np.multiply.outer(t_hit, a)  # the ray starts
        if fx.tip is not None and len(pts):
            centres, contacts = self._tip_contacts(sc, origins, pts, a, fx.tip.radius_mm)
            normals = unit(centres - contacts)
            pts = contacts if fx.tip.recover_contact else centres

        n_gaps = 0
        if fx.reach is not None and len(pts):
            facing = normals @ (-a)
            if fx.tip is None:
                facing = np.abs(facing)  # face normals: orient them toward the probe
            reachable = facing >= np.cos(np.deg2rad(fx.reach.max_slope_deg))
            n_gaps = int(np.count_nonzero(~reachable))
            pts = pts[reachable]

        if fx.bending is not None and len(pts):
            b = fx.bending
            force = np.full(len(pts), b.force_n)
            if b.force_sigma_n > 0:
                force = np.maximum(force + self._rng(b.seed, index, 3).normal(0.0, b.force_sigma_n, len(pts)), 0.0)
            pts = pts - (b.error_mm_per_n * force)[:, None] * a

        if fx.noise is not None and fx.noise.active and len(pts):
            pts = pts + fx.noise.sample(self._rng(fx.noise.seed, index, 4), len(pts), n)

        world = pts + sc.origin if needs_relative else pts
        curve = DataCurve(world, n, a, name=plane.name) if len(world) else None
        return TraceResult(
            name=plane.name,
            curve=curve,
            n_requested=n_requested,
            n_contacts=len(world),
            n_misses=n_misses,
            n_gaps=n_gaps,
            too_short=len(world) < self.min_points,
        )

    def _check_reference_reached(
        self, plane: SamplingPlane, u: np.ndarray, ok: np.ndarray, t: np.ndarray, half: float, step: float
    ) -> None:
        """:class:`SensingError` when the ray through the reference point (the sample at
        ``u = 0``, if any) first touches the mesh far from it: another part of the object
        lies between the probe's start and the point (the hole of a torus, seen across it),
        or the point is not on the surface. The curve would trace that other part."""
        i = int(np.argmin(np.abs(u)))
        if abs(u[i]) > 0.5 * step or not ok[i]:
            return
        depth = t[i] - self.standoff_mm  # along the approach, from the reference point
        if abs(depth) > TOL.nearest_point_rtol * half:
            where = "before" if depth < 0 else "beyond"
            raise SensingError(
                f"{plane.name}: the probe's first contact along the approach through the reference "
                f"point is {abs(depth):.3g} mm {where} it (half-length {half:.3g} mm): "
                + ("another part of the object blocks the way from the probe's start "
                   f"{self.standoff_mm:.3g} mm behind it; give a smaller standoff_mm or another approach"
                   if depth < 0 else "the probe passes the reference point without touching the mesh there: "
                   "is the point on the surface?")
            )

    def _recast_slips(
        self, sc: _Scene, coeffs: np.ndarray, dirs: np.ndarray, shift: np.ndarray, step: float,
        ok: np.ndarray, t: np.ndarray, normals: np.ndarray,
    ) -> None:
        """Cast the rays of one sweep that may have slipped through the mesh again, at
        ``+-SLIP_OFFSET * step`` along the track, and keep the nearest hit of the three
        (see :data:`SLIP_DEPTH_STEPS`). Updates ``coeffs`` (their track coordinate), ``ok``,
        ``t`` and ``normals`` in place."""
        limit = SLIP_DEPTH_STEPS * step
        if ok.all() and (len(t) < 2 or np.max(np.abs(np.diff(t))) <= limit):
            return  # the common case: every ray hit, no jump between neighbours
        depth = np.where(ok, t, np.nan)
        deepest_beside = np.fmax(np.r_[np.nan, depth[:-1]], np.r_[depth[1:], np.nan])  # NaN: neither hit
        rows = np.flatnonzero(~np.isnan(deepest_beside) & (~ok | (t > deepest_beside + limit)))
        if len(rows) == 0:
            return
        moved = np.concatenate([coeffs[rows], coeffs[rows]])
        moved[:, 0] += np.repeat([SLIP_OFFSET * step, -SLIP_OFFSET * step], len(rows))
        ok2, t2, n2 = self._cast_sweep(sc, moved[:, :len(dirs)], dirs, shift)
        depths = np.vstack([np.where(ok[rows], t[rows], np.inf), np.where(ok2, t2, np.inf).reshape(2, -1)])
        pick = np.argmin(depths, axis=0)  # 0: the ray itself (also when all three missed)
        better = pick > 0
        m = (pick[better] - 1) * len(rows) + np.flatnonzero(better)  # into moved
        r = rows[better]
        coeffs[r, 0], t[r], normals[r], ok[r] = moved[m, 0], t2[m], n2[m], True

    def _tip_contacts(
        self, sc: _Scene, origins: np.ndarray, hits: np.ndarray, a: np.ndarray, radius: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Tip centres and contact points (both ``(k, 3)``, scene coordinates) of a ball of
        ``radius`` moving from each origin along ``a`` until it first touches the mesh."""
        t_hit = (hits - origins) @ a
        span = TIP_MAX_SLOPE_FACTOR * radius

        def dist(t: np.ndarray) -> np.ndarray:
            q = (origins[:, None, :] + t[..., None] * a).reshape(-1, 3).astype(np.float32)
            d = sc.scene.compute_distance(o3d.core.Tensor(q), nthreads=self.nthreads).numpy()
            return d.astype(np.float64).reshape(t.shape)

        lo = np.maximum(t_hit - span, 0.0)
        grid = lo[:, None] + (t_hit - lo)[:, None] * np.linspace(0.0, 1.0, TIP_GRID)[None, :]
        touching = dist(grid) <= radius
        first = np.argmax(touching, axis=1)  # the bare-ray hit (last column) always touches
        hi = grid[np.arange(len(grid)), first]
        lo = grid[np.arange(len(grid)), np.maximum(first - 1, 0)]
        for _ in range(TIP_BISECTIONS):
            mid = 0.5 * (lo + hi)
            inside = dist(mid[:, None])[:, 0] <= radius
            hi = np.where(inside, mid, hi)
            lo = np.where(inside, lo, mid)
        centres = origins + hi[:, None] * a
        closest = sc.scene.compute_closest_points(o3d.core.Tensor(centres.astype(np.float32)), nthreads=self.nthreads)
        contacts = closest["points"].numpy().astype(np.float64)
        return centres, contacts
