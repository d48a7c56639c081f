"""One touched site of an exploration: the local patch and what it knows of its own error.

A :class:`SitePatch` is what :mod:`toolkit.explore` keeps of one site once its curves are
traced, its curvature estimated and its regularised patch fitted: the Darboux frame, the
patch's coefficients over its domain, the curves themselves and the reported uncertainties.
It is plain data (no mesh, no Open3D object), stored as one JSON row per site
(:meth:`SitePatch.to_row`, :meth:`SitePatch.from_row`) so that a stopped exploration resumes,
and it is the only thing the merging and measuring stages read of a site.

Lengths in mm, curvatures in 1/mm; z along the outward normal, ``k = z_xx`` (a convex point
has negative curvature).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ..geometry import to_global


@dataclass(frozen=True)
class SitePatch:
    """The reconstructed patch at one touched site.

    Attributes
    ----------
    site_id : str
        Key of the site in the exploration's store (unique within one exploration).
    order : int
        0-based position of the site in the touch order.
    strategy : str
        The strategy that chose the site (``"uniform"`` or ``"active"``).
    point : (3,) float
        The reference point ``p`` on the surface, world mm.
    approach : (3,) float
        Unit approach direction of the touch (into the surface).
    frame : (4, 4) float
        Darboux frame -> world transform (columns ``d1``, ``d2``, outward normal, origin ``p``).
    k1, k2 : float
        Estimated principal curvatures, 1/mm.
    k1_std, k2_std : float
        Their reported standard errors, 1/mm.
    normal_std : float
        Reported standard error of the normal's direction, rad.
    coefficients : dict of (int, int) to float
        Every coefficient ``a_ij`` of the patch ``z = sum a_ij x^i y^j`` in the Darboux frame,
        mm^(1 - i - j), including ``a20 = k1/2`` and ``a02 = k2/2``.
    domain : (k, 2) float
        The patch domain: convex hull of the curves' tangent-plane projections, mm,
        counter-clockwise.
    curves : tuple of (n_i, 3) float
        The data curves' contact points, world mm.
    residual_rms_mm : float
        RMS of the patch's residuals at the data points, mm.
    robot_s : float or None
        Predicted robot seconds of the site's touches (None without a robot-time model).
    truth : dict or None
        Exact or libigl ground truth at ``point`` (``k1``, ``k2``, ``normal``, ``source``), for
        reports only: nothing that chooses or merges reads it.
    cut_points : tuple of int
        Per data curve, the contacts cut from it where it jumped off the local surface
        (:func:`toolkit.explore.touch.cut_at_jumps`; ``curves`` are what is left); empty for
        a row stored before curves were cut.
    """

    site_id: str
    order: int
    strategy: str
    point: np.ndarray
    approach: np.ndarray
    frame: np.ndarray
    k1: float
    k2: float
    k1_std: float
    k2_std: float
    normal_std: float
    coefficients: dict[tuple[int, int], float]
    domain: np.ndarray
    curves: tuple[np.ndarray, ...]
    residual_rms_mm: float
    robot_s: float | None = None
    truth: dict[str, Any] | None = field(default=None)
    cut_points: tuple[int, ...] = ()

    @property
    def normal(self) -> np.ndarray:
        """Unit outward normal at ``point``, ``(3,)``."""
        return self.frame[:3, 2]

    @property
    def radius_mm(self) -> float:
        """Largest distance of the domain's corners from ``p`` in the tangent plane, mm."""
        return float(np.max(np.hypot(self.domain[:, 0], self.domain[:, 1])))

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``z(x, y)`` in the Darboux frame, mm; ``x``, ``y`` of any matching shape, mm."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        z = np.zeros(x.shape)
        for (i, j), a in self.coefficients.items():
            z += a * x**i * y**j
        return z

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(z_x, z_y)`` in the Darboux frame (dimensionless), same shapes as ``x``, ``y``."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        zx, zy = np.zeros(x.shape), np.zeros(x.shape)
        for (i, j), a in self.coefficients.items():
            if i:
                zx += a * i * x ** (i - 1) * y**j
            if j:
                zy += a * j * x**i * y ** (j - 1)
        return zx, zy

    def surface_points(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The patch's points and unit outward normals over tangent-plane points.

        Parameters
        ----------
        xy : (n, 2) float
            Darboux-frame ``(x, y)``, mm.

        Returns
        -------
        points : (n, 3) float
            World points ``frame @ (x, y, z(x, y))``, mm.
        normals : (n, 3) float
            World unit normals on the outward side.
        """
        xy = np.asarray(xy, float).reshape(-1, 2)
        x, y = xy[:, 0], xy[:, 1]
        zx, zy = self.gradient(x, y)
        local_n = np.column_stack([-zx, -zy, np.ones_like(x)])
        local_n /= np.linalg.norm(local_n, axis=1, keepdims=True)
        points = to_global(self.frame, np.column_stack([x, y, self.height(x, y)]))
        return points, local_n @ self.frame[:3, :3].T

    def to_row(self) -> dict[str, Any]:
        """A JSON-ready dict of every field (:meth:`from_row` reads it back exactly)."""
        return {
            "site_id": self.site_id, "order": self.order, "strategy": self.strategy,
            "point": self.point.tolist(), "approach": self.approach.tolist(), "frame": self.frame.tolist(),
            "k1": self.k1, "k2": self.k2, "k1_std": self.k1_std, "k2_std": self.k2_std,
            "normal_std": self.normal_std,
            "coefficients": [[i, j, a] for (i, j), a in sorted(self.coefficients.items())],
            "domain": self.domain.tolist(), "curves": [c.tolist() for c in self.curves],
            "residual_rms_mm": self.residual_rms_mm, "robot_s": self.robot_s, "truth": self.truth,
            "cut_points": list(self.cut_points),
        }

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> "SitePatch":
        """The :class:`SitePatch` a :meth:`to_row` dict describes.

        Raises
        ------
        ValueError
            A field is missing or has the wrong shape (named, with the site's id).
        """
        where = f"site {row.get('site_id', '?')!r}"
        try:
            frame = np.asarray(row["frame"], float)
            domain = np.asarray(row["domain"], float)
            curves = tuple(np.asarray(c, float).reshape(-1, 3) for c in row["curves"])
            out = cls(
                site_id=str(row["site_id"]), order=int(row["order"]), strategy=str(row["strategy"]),
                point=np.asarray(row["point"], float), approach=np.asarray(row["approach"], float), frame=frame,
                k1=float(row["k1"]), k2=float(row["k2"]), k1_std=float(row["k1_std"]),
                k2_std=float(row["k2_std"]), normal_std=float(row["normal_std"]),
                coefficients={(int(i), int(j)): float(a) for i, j, a in row["coefficients"]},
                domain=domain, curves=curves, residual_rms_mm=float(row["residual_rms_mm"]),
                robot_s=None if row.get("robot_s") is None else float(row["robot_s"]), truth=row.get("truth"),
                cut_points=tuple(int(n) for n in row.get("cut_points", ())),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{where}: not a site row ({type(e).__name__}: {e})") from e
        if out.point.shape != (3,) or out.approach.shape != (3,) or frame.shape != (4, 4):
            raise ValueError(f"{where}: point, approach and frame must have shapes (3,), (3,), (4, 4)")
        if domain.ndim != 2 or domain.shape[1] != 2 or len(domain) < 3:
            raise ValueError(f"{where}: domain must be a polygon of shape (k >= 3, 2), got {domain.shape}")
        if out.cut_points and len(out.cut_points) != len(curves):
            raise ValueError(f"{where}: cut_points must have one count per curve ({len(curves)}), got "
                             f"{list(out.cut_points)}")
        return out


def spent_robot_s(sites: Sequence[SitePatch], failed: Sequence[Mapping[str, Any]] = ()) -> float | None:
    """Predicted robot seconds of ``sites`` and of the ``failed`` touches (their rows'
    ``robot_s``: none where a touch failed before its curves were traced), s; None without a
    robot-time model (a site without ``robot_s``) or without sites."""
    vals = [s.robot_s for s in sites]
    if not vals or any(v is None for v in vals):
        return None
    return float(sum(vals)) + sum(float(f.get("robot_s") or 0.0) for f in failed)  # type: ignore[arg-type]
