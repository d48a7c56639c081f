"""Analytic surfaces with exact curvature and exact planar sections.

Each surface is the zero set of an implicit function ``F`` with ``F < 0`` inside, so the
outward normal is ``grad F / |grad F|``. With ``z`` along the outward normal and the surface
written locally as ``z = (k1 x^2 + k2 y^2) / 2``, the second fundamental form is
``-P H P / |grad F|`` (``H`` the Hessian of ``F``, ``P`` the tangent projector), so the
outside of a sphere of radius ``r`` has ``k1 = k2 = -1/r``: the toolkit's sign convention.

These give the ground truth for tests, benchmarks and the built-in meshes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from .curves import DataCurve
from .geometry import as_points, as_unit3, as_vector3, falling_factorial, sampling_planes, unit


class ImplicitSurface(Protocol):
    """An implicit surface ``F(x) = 0``, ``F < 0`` inside; all arrays in mm."""

    def value(self, x: np.ndarray) -> np.ndarray:
        """``F`` at ``x`` ``(n, 3)`` -> ``(n,)``."""

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """``grad F`` at ``x`` ``(n, 3)`` -> ``(n, 3)``."""

    def hessian(self, x: np.ndarray) -> np.ndarray:
        """Hessian of ``F`` at ``x`` ``(n, 3)`` -> ``(n, 3, 3)``."""


@dataclass(frozen=True)
class Ellipsoid:
    """``(x/a)^2 + (y/b)^2 + (z/c)^2 = 1``, semi-axes in mm, centred at the origin."""

    a: float
    b: float
    c: float

    @property
    def _inv2(self) -> np.ndarray:
        return 1.0 / np.array([self.a, self.b, self.c]) ** 2

    def value(self, x: np.ndarray) -> np.ndarray:
        return (x * x) @ self._inv2 - 1.0

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return 2.0 * x * self._inv2

    def hessian(self, x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.diag(2.0 * self._inv2), (len(x), 3, 3)).copy()


def Sphere(radius: float) -> Ellipsoid:
    """Sphere of ``radius`` mm centred at the origin."""
    return Ellipsoid(radius, radius, radius)


@dataclass(frozen=True)
class Torus:
    """Torus about the z axis: tube radius ``r`` around a circle of radius ``R`` (mm).

    ``F = (sqrt(x^2 + y^2) - R)^2 + z^2 - r^2``: outer points are elliptic, inner hyperbolic.
    """

    R: float
    r: float

    def value(self, x: np.ndarray) -> np.ndarray:
        rho = np.hypot(x[:, 0], x[:, 1])
        return (rho - self.R) ** 2 + x[:, 2] ** 2 - self.r**2

    def gradient(self, x: np.ndarray) -> np.ndarray:
        rho = np.hypot(x[:, 0], x[:, 1])
        f = 2.0 * (1.0 - self.R / rho)
        return np.column_stack([f * x[:, 0], f * x[:, 1], 2.0 * x[:, 2]])

    def hessian(self, x: np.ndarray) -> np.ndarray:
        rho = np.hypot(x[:, 0], x[:, 1])
        f = 2.0 * (1.0 - self.R / rho)
        g = 2.0 * self.R / rho**3
        h = np.zeros((len(x), 3, 3))
        h[:, 0, 0] = f + g * x[:, 0] ** 2
        h[:, 1, 1] = f + g * x[:, 1] ** 2
        h[:, 0, 1] = h[:, 1, 0] = g * x[:, 0] * x[:, 1]
        h[:, 2, 2] = 2.0
        return h


@dataclass(frozen=True)
class Cylinder:
    """Circular cylinder of ``radius`` mm about the z axis."""

    radius: float

    def value(self, x: np.ndarray) -> np.ndarray:
        return x[:, 0] ** 2 + x[:, 1] ** 2 - self.radius**2

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return np.column_stack([2.0 * x[:, 0], 2.0 * x[:, 1], np.zeros(len(x))])

    def hessian(self, x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.diag([2.0, 2.0, 0.0]), (len(x), 3, 3)).copy()


@dataclass(frozen=True)
class PolynomialGraph:
    """Graph ``z = sum a_ij x^i y^j`` with the solid below it: ``F = z - f(x, y)``.

    ``coefficients`` maps exponent pairs ``(i, j)`` to ``a_ij`` (mm^(1 - i - j)). The
    outward normal points to ``+z``, so ``z = (k1 x^2 + k2 y^2) / 2`` has curvatures
    ``k1, k2`` at the origin in the toolkit's convention.
    """

    coefficients: dict[tuple[int, int], float] = field(default_factory=dict)

    def _poly(self, x: np.ndarray, dx: int, dy: int) -> np.ndarray:
        out = np.zeros(len(x))
        for (i, j), a in self.coefficients.items():
            if i < dx or j < dy:
                continue
            c = a * falling_factorial(i, dx) * falling_factorial(j, dy)
            out += c * x[:, 0] ** (i - dx) * x[:, 1] ** (j - dy)
        return out

    def value(self, x: np.ndarray) -> np.ndarray:
        return x[:, 2] - self._poly(x, 0, 0)

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return np.column_stack([-self._poly(x, 1, 0), -self._poly(x, 0, 1), np.ones(len(x))])

    def hessian(self, x: np.ndarray) -> np.ndarray:
        h = np.zeros((len(x), 3, 3))
        h[:, 0, 0] = -self._poly(x, 2, 0)
        h[:, 1, 1] = -self._poly(x, 0, 2)
        h[:, 0, 1] = h[:, 1, 0] = -self._poly(x, 1, 1)
        return h



@dataclass(frozen=True)
class Posed:
    """``surface`` moved rigidly: world ``x = rotation @ local + translation`` (mm)."""

    surface: ImplicitSurface
    rotation: np.ndarray
    translation: np.ndarray

    def _local(self, x: np.ndarray) -> np.ndarray:
        return (x - self.translation) @ self.rotation

    def value(self, x: np.ndarray) -> np.ndarray:
        return self.surface.value(self._local(x))

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return self.surface.gradient(self._local(x)) @ self.rotation.T

    def hessian(self, x: np.ndarray) -> np.ndarray:
        h = self.surface.hessian(self._local(x))
        return self.rotation @ h @ self.rotation.T


@dataclass(frozen=True)
class ExactCurvature:
    """Exact principal curvatures at ``n`` surface points (toolkit sign convention).

    Attributes
    ----------
    k1, k2 : (n,) float
        Principal curvatures in 1/mm, ``k1 >= k2``; convex points are negative.
    d1, d2 : (n, 3) float
        Unit principal directions, ``d1 x d2 = normal``.
    normal : (n, 3) float
        Unit outward normals.
    """

    k1: np.ndarray
    k2: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    normal: np.ndarray


def exact_curvature(surface: ImplicitSurface, points: np.ndarray) -> ExactCurvature:
    """Exact principal curvatures and directions of ``surface`` at ``points`` ``(n, 3)`` mm."""
    x = as_points(points, "points")
    g = surface.gradient(x)
    gnorm = np.linalg.norm(g, axis=1)
    n = g / gnorm[:, None]
    proj = np.eye(3)[None] - n[:, :, None] * n[:, None, :]
    shape = -(proj @ surface.hessian(x) @ proj) / gnorm[:, None, None]
    vals, vecs = np.linalg.eigh(shape)
    # One eigenvalue (~0) belongs to the normal; drop the eigenvector most aligned with n.
    along = np.abs(np.einsum("nij,ni->nj", vecs, n))
    drop = np.argmax(along, axis=1)
    keep = np.array([[j for j in range(3) if j != d] for d in drop])
    rows = np.arange(len(x))[:, None]
    kv = vals[rows, keep]
    dv = np.transpose(vecs, (0, 2, 1))[rows, keep]
    k1, k2 = kv[:, 1], kv[:, 0]
    d1 = dv[:, 1]
    return ExactCurvature(k1=k1, k2=k2, d1=d1, d2=np.cross(n, d1), normal=n)


def project_to_surface(
    surface: ImplicitSurface, points: np.ndarray, direction: np.ndarray | None = None
) -> np.ndarray:
    """Move ``points`` ``(n, 3)`` onto the surface by Newton's method.

    Along ``direction`` ``(3,)`` when given (a line search on ``x + t d``), otherwise along
    the local gradient. Raises ``ValueError`` when a point does not converge.
    """
    x = as_points(points, "points").copy()
    d = None if direction is None else as_unit3(direction, "direction")
    scale = max(1.0, float(np.max(np.abs(x))))
    for _ in range(100):
        f = surface.value(x)
        g = surface.gradient(x)
        if d is None:
            step = -(f / np.einsum("ij,ij->i", g, g))[:, None] * g
        else:
            slope = g @ d
            step = -(f / np.where(np.abs(slope) > 1e-300, slope, np.nan))[:, None] * d
        x = x + step
        if np.all(np.linalg.norm(step, axis=1) <= 1e-14 * scale):
            break
    residual = np.abs(surface.value(x)) / np.linalg.norm(surface.gradient(x), axis=1)
    bad = ~(residual <= 1e-9 * scale)
    if bad.any():
        raise ValueError(f"projection onto the surface did not converge for rows {np.flatnonzero(bad)[:10].tolist()}")
    return x


def section_curve(
    surface: ImplicitSurface,
    reference: np.ndarray,
    plane_normal: np.ndarray,
    approach: np.ndarray,
    half_length: float,
    n_points: int,
    name: str = "",
) -> DataCurve:
    """Exact planar section of ``surface`` through ``reference``, as a noise-free data curve.

    Points are spaced uniformly along the tracking direction (in the plane, perpendicular to
    the in-plane approach) over ``[-half_length, half_length]`` mm, each pushed onto the
    surface along the in-plane approach.

    Parameters
    ----------
    surface : ImplicitSurface
    reference : (3,) float
        A point on the surface, mm.
    plane_normal : (3,) float
        Normal of the sampling plane through ``reference``.
    approach : (3,) float
        Probe direction (outside -> inside); its in-plane part is used.
    half_length : float
        Half the extent of the curve along the tracking direction, mm.
    n_points : int
        Number of samples.
    """
    p = as_vector3(reference, "reference")
    nrm = as_unit3(plane_normal, "plane_normal")
    a = as_unit3(approach, "approach")
    a_in = unit(a - nrm * (a @ nrm))
    t = np.cross(nrm, a_in)
    s = np.linspace(-half_length, half_length, n_points)
    pts = project_to_surface(surface, p + s[:, None] * t, direction=a_in)
    return DataCurve(pts, nrm, a_in, name=name)


def section_curvature(
    surface: ImplicitSurface, point: np.ndarray, plane_normal: np.ndarray
) -> tuple[float, np.ndarray]:
    """Exact signed curvature (1/mm) and unit tangent of the plane section at ``point``.

    The sign follows the toolkit convention: positive when the section bends towards the
    outward side. By Meusnier, ``curvature = k_n(T) / cos(theta)`` with ``theta`` the angle
    between the sampling plane and the normal plane through the tangent ``T``.
    """
    x = as_vector3(point, "point")[None]
    nrm = as_unit3(plane_normal, "plane_normal")
    ex = exact_curvature(surface, x)
    normal = ex.normal[0]
    t = unit(np.cross(nrm, normal))
    c1, c2 = t @ ex.d1[0], t @ ex.d2[0]
    k_n = ex.k1[0] * c1**2 + ex.k2[0] * c2**2
    cos_theta = np.cross(nrm, t) @ normal
    return float(k_n / abs(cos_theta)), t


def exact_curves(
    surface: ImplicitSurface,
    reference: np.ndarray,
    azimuths_deg: Sequence[float] = (0.0, 60.0, 120.0),
    tilts_deg: Sequence[float] | None = None,
    half_length: float = 12.0,
    n_points: int = 41,
    approach: np.ndarray | None = None,
    prefix: str = "curve",
) -> list[DataCurve]:
    """Exact sections of ``surface`` through ``reference`` in planes from :func:`sampling_planes`.

    ``approach`` defaults to the inward surface normal at ``reference``. Curves are named
    ``f"{prefix} {i}"``.
    """
    p = as_vector3(reference, "reference")
    a = -exact_curvature(surface, p[None]).normal[0] if approach is None else approach
    normals, _, approaches = sampling_planes(a, azimuths_deg, tilts_deg)
    return [
        section_curve(surface, p, nrm, ap, half_length, n_points, name=f"{prefix} {i}")
        for i, (nrm, ap) in enumerate(zip(normals, approaches))
    ]


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random ``(3, 3)`` rotation matrix drawn from ``rng``."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


#: Surface families of :func:`random_case`.
FAMILIES = ("ellipsoid", "torus-outer", "torus-inner", "quartic")


def random_case(
    rng: np.random.Generator, family: str, offset: float = 0.0
) -> tuple[ImplicitSurface, np.ndarray]:
    """A random surface of ``family`` in a random rigid pose, and a point on it (mm).

    Ellipsoids have semi-axes in [20, 80] mm and a random point; tori have tube radius in
    [8, 20] mm and ring radius 2 to 4 times that, with a point on the outer (elliptic) or
    inner (hyperbolic) equator region; quartic graphs have curvatures in +-[0.005, 0.08]
    1/mm and random cubic and quartic terms. ``offset`` moves the pose by about that many mm
    from the origin along a random direction.
    """
    if family == "ellipsoid":
        surface: ImplicitSurface = Ellipsoid(*rng.uniform(20.0, 80.0, 3))
        u = unit(rng.normal(size=3))
        local = project_to_surface(surface, (u * 50.0)[None])[0]
    elif family in ("torus-outer", "torus-inner"):
        r = rng.uniform(8.0, 20.0)
        big = r * rng.uniform(2.0, 4.0)
        surface = Torus(big, r)
        phi, theta = rng.uniform(0, 2 * np.pi), rng.uniform(-0.6, 0.6)
        if family == "torus-inner":
            theta += np.pi
        rho = big + r * np.cos(theta)
        local = np.array([rho * np.cos(phi), rho * np.sin(phi), r * np.sin(theta)])
    elif family == "quartic":
        k = rng.uniform(0.005, 0.08, 2) * rng.choice([-1.0, 1.0], 2)
        coefficients = {(2, 0): k[0] / 2, (0, 2): k[1] / 2, (1, 1): 0.0}
        scale = float(np.max(np.abs(k)))
        for i, j in [(3, 0), (2, 1), (1, 2), (0, 3)]:
            coefficients[(i, j)] = rng.normal(0.0, 0.2) * scale**2
        for i, j in [(4, 0), (3, 1), (2, 2), (1, 3), (0, 4)]:
            coefficients[(i, j)] = rng.normal(0.0, 0.2) * scale**3
        surface = PolynomialGraph(coefficients)
        local = np.zeros(3)
    else:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")
    rotation = random_rotation(rng)
    translation = unit(rng.normal(size=3)) * offset if offset else np.zeros(3)
    return Posed(surface, rotation, translation), rotation @ local + translation
