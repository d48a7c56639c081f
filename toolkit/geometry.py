"""Small vector helpers shared by every stage: input coercion, unit vectors, frames, planes.

All functions take and return float64 numpy arrays; lengths are in mm unless stated.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

from .tolerances import TOL


def as_vector3(value: object, name: str) -> np.ndarray:
    """Coerce ``value`` to a finite ``(3,)`` float64 vector or raise ``ValueError`` naming it."""
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} contains NaN or inf: {v.tolist()}")
    return v


def as_unit3(value: object, name: str) -> np.ndarray:
    """Coerce ``value`` to a finite unit ``(3,)`` vector; a zero vector raises ``ValueError``."""
    v = as_vector3(value, name)
    norm = float(np.linalg.norm(v))
    if norm <= TOL.zero_vector:
        raise ValueError(f"{name} must be a non-zero direction, got {v.tolist()}")
    return v / norm


def as_points(value: object, name: str, min_points: int = 1) -> np.ndarray:
    """Coerce ``value`` to a finite ``(n, 3)`` float64 array with ``n >= min_points``."""
    pts = np.asarray(value, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {pts.shape}")
    if len(pts) < min_points:
        raise ValueError(f"{name} has {len(pts)} points, at least {min_points} are needed")
    if not np.isfinite(pts).all():  # the cheap test first; rows only to name them
        rows = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
        raise ValueError(f"{name} has NaN or inf in rows {rows[:10].tolist()}")
    return pts


def unit(v: np.ndarray) -> np.ndarray:
    """Normalise vectors along the last axis. ``v``: ``(..., 3)``."""
    if isinstance(v, np.ndarray) and v.ndim == 1 and v.dtype == np.float64:
        # one vector: np.linalg.norm's arithmetic (the root of the sum of squares) without
        # its cost per call, several times the division's (the estimators call this in loops)
        return v / math.sqrt((v * v).sum())
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` for two ``(3,)`` vectors: ``np.cross`` without its axis handling, which
    costs ten times the product on one pair (and in Python floats, the same IEEE products,
    without numpy's cost per scalar)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def normal_to_tangents(tangents: np.ndarray, approaches: np.ndarray) -> np.ndarray:
    """Unit ``N`` ``(3,)`` minimising ``sum (N . T_i)^2`` over the ``tangents`` ``(m, 3)``,
    oriented against the summed ``approaches`` ``(m, 3)`` (the outward side)."""
    # LAPACK's dsyevd, which np.linalg.eigh calls (the same numbers), without numpy's cost per call
    _, vecs, info = lapack.dsyevd(tangents.T @ tangents, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("Eigenvalues did not converge")
    n = vecs[:, 0]
    return -n if n @ approaches.sum(axis=0) > 0 else n


def orthonormal_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``(e1, e2)`` with ``e1 x e2 = normal`` (``normal`` unit, ``(3,)``).

    Deterministic: ``e1`` is the world axis least aligned with ``normal`` (x before y
    before z on ties), made orthogonal to it.
    """
    # (in Python floats: the same IEEE arithmetic, bit for bit, without numpy's cost per call
    # on three numbers, which was most of this function's)
    n = normal.tolist()
    i = min(range(3), key=lambda j: abs(n[j]))  # the first of the least, as np.argmin
    # the axis i less its part along the normal, in np.eye(3)[i]'s arithmetic (its zeros' signs too)
    e1 = [0.0 - c * n[i] for c in n]
    e1[i] = 1.0 - n[i] * n[i]
    # unit()'s arithmetic: the root of the sum of squares, summed in order
    e1 = np.array(e1) / math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
    return e1, cross3(normal, e1)


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``angle`` radians about the unit ``axis`` (right-handed)."""
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def sampling_planes(
    approach: np.ndarray,
    azimuths_deg: np.ndarray | list[float],
    tilts_deg: np.ndarray | list[float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sampling planes through a reference point, as in Section 2.2 of the thesis.

    Plane ``i`` contains the approach axis rotated about it by ``azimuths_deg[i]`` (from the
    first vector of :func:`orthonormal_basis` of the approach), then is tilted by
    ``tilts_deg[i]`` about its in-plane line perpendicular to the approach.

    Parameters
    ----------
    approach : (3,) float
        Direction in which the probe presses (outside -> inside).
    azimuths_deg : (m,) float
        Rotation of each plane about the approach axis, degrees.
    tilts_deg : (m,) float, optional
        Tilt of each plane about its tracking direction, degrees (default all 0).

    Returns
    -------
    normals : (m, 3) float
        Unit plane normals.
    directions : (m, 3) float
        Unit tracking directions (in-plane, perpendicular to the approach).
    approaches : (m, 3) float
        Unit in-plane approach directions (the approach tilted with its plane).
    """
    a = as_unit3(approach, "approach")
    az = np.deg2rad(np.atleast_1d(np.asarray(azimuths_deg, dtype=np.float64)))
    tilt = np.zeros_like(az) if tilts_deg is None else np.deg2rad(np.asarray(tilts_deg, float))
    if tilt.shape != az.shape:
        raise ValueError(f"tilts_deg has {tilt.size} entries but azimuths_deg has {az.size}")
    e1, e2 = orthonormal_basis(a)
    normals, directions, approaches = [], [], []
    for phi, psi in zip(az, np.atleast_1d(tilt)):
        t = np.cos(phi) * e1 + np.sin(phi) * e2
        rot = rotation_about(t, psi)
        normals.append(rot @ np.cross(a, t))
        directions.append(t)
        approaches.append(rot @ a)
    return np.array(normals), np.array(directions), np.array(approaches)


def frame_matrix(d1: np.ndarray, d2: np.ndarray, normal: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """``(4, 4)`` transform from the frame of axes ``d1, d2, normal`` ``(3,)`` at ``origin``
    ``(3,)`` mm to world coordinates (a Darboux frame: columns ``d1, d2, normal, origin``)."""
    m = np.eye(4)
    m[:3, :3] = np.column_stack([d1, d2, normal])
    m[:3, 3] = origin
    return m


def to_local(frame: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World points ``(n, 3)`` -> coordinates in ``frame`` (a ``(4, 4)`` frame -> world transform)."""
    pts = np.asarray(points, dtype=np.float64)
    return (pts - frame[:3, 3]) @ frame[:3, :3]


def to_global(frame: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Coordinates ``(n, 3)`` in ``frame`` (``(4, 4)`` frame -> world) -> world points."""
    pts = np.asarray(points, dtype=np.float64)
    return pts @ frame[:3, :3].T + frame[:3, 3]


def falling_factorial(n: int, k: int) -> int:
    """``n (n - 1) ... (n - k + 1)``: the factor ``d^k/dx^k x^n = falling_factorial(n, k) x^(n-k)``."""
    out = 1
    for m in range(n - k + 1, n + 1):
        out *= m
    return out
