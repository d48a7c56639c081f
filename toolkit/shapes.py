"""More analytic surfaces, in the :class:`toolkit.analytic.ImplicitSurface` protocol.

Used by the built-in meshes (:mod:`toolkit.mesh`): a bottle with a hyperbolic neck (surface of
revolution) and a pebble (smoothly deformed ellipsoid). Exact curvature comes from
:func:`toolkit.analytic.exact_curvature`. All lengths in mm, ``F < 0`` inside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NeckProfile:
    """Radius profile ``f(z)`` of a bottle neck, a smooth waist at ``z = z0``.

    ``f(z) = waist + curvature * w^2 * log(cosh((z - z0) / w))`` with ``w = w_below`` for
    ``z < z0`` and ``w_above`` otherwise: ``f(z0) = waist``, ``f'(z0) = 0`` and
    ``f''(z0) = curvature`` on both sides (C3 at the waist), growing to a wider body below
    and a narrower mouth above. Lengths in mm, ``curvature`` in 1/mm.
    """

    waist: float
    curvature: float
    w_below: float
    w_above: float
    z0: float = 0.0

    def _w(self, z: np.ndarray) -> np.ndarray:
        return np.where(z < self.z0, self.w_below, self.w_above)

    def __call__(self, z: np.ndarray, order: int = 0) -> np.ndarray:
        """``f`` (``order=0``), ``f'`` (1) or ``f''`` (2) at ``z`` ``(n,)`` mm."""
        w = self._w(z)
        u = (z - self.z0) / w
        if order == 0:
            # log(cosh(u)) without overflow: |u| + log1p(exp(-2|u|)) - log 2
            au = np.abs(u)
            return self.waist + self.curvature * w**2 * (au + np.log1p(np.exp(-2 * au)) - np.log(2))
        if order == 1:
            return self.curvature * w * np.tanh(u)
        if order == 2:
            return self.curvature / np.cosh(u) ** 2
        raise ValueError(f"order must be 0, 1 or 2, got {order}")


@dataclass(frozen=True)
class SurfaceOfRevolution:
    """Surface ``rho = f(z)`` about the z axis, ``rho = sqrt(x^2 + y^2)``: ``F = rho - f(z)``.

    ``profile`` is callable as ``profile(z, order)`` for ``f, f', f''`` (see
    :class:`NeckProfile`). Undefined on the axis (``rho = 0``), which the surface avoids.
    """

    profile: NeckProfile

    def value(self, x: np.ndarray) -> np.ndarray:
        return np.hypot(x[:, 0], x[:, 1]) - self.profile(x[:, 2], 0)

    def gradient(self, x: np.ndarray) -> np.ndarray:
        rho = np.hypot(x[:, 0], x[:, 1])
        return np.column_stack([x[:, 0] / rho, x[:, 1] / rho, -self.profile(x[:, 2], 1)])

    def hessian(self, x: np.ndarray) -> np.ndarray:
        rho = np.hypot(x[:, 0], x[:, 1])
        r3 = rho**3
        h = np.zeros((len(x), 3, 3))
        h[:, 0, 0] = x[:, 1] ** 2 / r3
        h[:, 1, 1] = x[:, 0] ** 2 / r3
        h[:, 0, 1] = h[:, 1, 0] = -x[:, 0] * x[:, 1] / r3
        h[:, 2, 2] = -self.profile(x[:, 2], 2)
        return h


@dataclass(frozen=True)
class DeformedEllipsoid:
    """Ellipsoid with a smooth bump field: a pebble with no symmetry.

    ``F = (x/a)^2 + (y/b)^2 + (z/c)^2 - 1 + eps * sin(kx x) * sin(ky y + phase) * cos(kz z)``
    (semi-axes in mm, wave numbers in rad/mm). Star-shaped about the origin for small ``eps``.
    """

    a: float
    b: float
    c: float
    eps: float
    kx: float
    ky: float
    kz: float
    phase: float = 0.0

    def _parts(self, x: np.ndarray) -> tuple[np.ndarray, ...]:
        sx, cx = np.sin(self.kx * x[:, 0]), np.cos(self.kx * x[:, 0])
        sy, cy = np.sin(self.ky * x[:, 1] + self.phase), np.cos(self.ky * x[:, 1] + self.phase)
        sz, cz = np.sin(self.kz * x[:, 2]), np.cos(self.kz * x[:, 2])
        return sx, cx, sy, cy, sz, cz

    @property
    def _inv2(self) -> np.ndarray:
        return 1.0 / np.array([self.a, self.b, self.c]) ** 2

    def value(self, x: np.ndarray) -> np.ndarray:
        sx, _, sy, _, _, cz = self._parts(x)
        return (x * x) @ self._inv2 - 1.0 + self.eps * sx * sy * cz

    def gradient(self, x: np.ndarray) -> np.ndarray:
        sx, cx, sy, cy, sz, cz = self._parts(x)
        e = self.eps
        bump = np.column_stack(
            [e * self.kx * cx * sy * cz, e * self.ky * sx * cy * cz, -e * self.kz * sx * sy * sz]
        )
        return 2.0 * x * self._inv2 + bump

    def hessian(self, x: np.ndarray) -> np.ndarray:
        sx, cx, sy, cy, sz, cz = self._parts(x)
        e, kx, ky, kz = self.eps, self.kx, self.ky, self.kz
        h = np.zeros((len(x), 3, 3))
        g = sx * sy * cz
        h[:, 0, 0] = 2.0 * self._inv2[0] - e * kx**2 * g
        h[:, 1, 1] = 2.0 * self._inv2[1] - e * ky**2 * g
        h[:, 2, 2] = 2.0 * self._inv2[2] - e * kz**2 * g
        h[:, 0, 1] = h[:, 1, 0] = e * kx * ky * cx * cy * cz
        h[:, 0, 2] = h[:, 2, 0] = -e * kx * kz * cx * sy * sz
        h[:, 1, 2] = h[:, 2, 1] = -e * ky * kz * sx * cy * sz
        return h
