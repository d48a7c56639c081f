"""Data curves and their local fits: tangent and curvature at the reference point.

A :class:`DataCurve` is what a touch sensor returns for one sampling plane (Section 2.2).
:func:`fit_curve` fits a polynomial to it near the reference point ``p`` (Section 3.1.2)
and chooses the polynomial degree and window from the data (see :func:`fit_curve`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import as_points, as_unit3


@dataclass(frozen=True, eq=False)
class DataCurve:
    """Ordered contact points of one planar contour through the reference point.

    Parameters
    ----------
    points : (n, 3) float
        Contact points in mm, ordered along the curve, in the sampling plane through the
        reference point (up to noise).
    plane_normal : (3,) float
        Normal of the sampling plane (normalised on construction).
    approach : (3,) float
        Direction in which the probe pressed into the surface (outside -> inside);
        normalised on construction. Only its in-plane part matters.
    name : str, optional
        Label used in error messages and reports (default ``"curve"``).
    """

    points: np.ndarray
    plane_normal: np.ndarray
    approach: np.ndarray
    name: str = field(default="curve")

    def __post_init__(self) -> None:
        label = self.name or "curve"
        object.__setattr__(self, "name", label)
        object.__setattr__(self, "points", as_points(self.points, f"{label}: points"))
        normal = as_unit3(self.plane_normal, f"{label}: plane_normal")
        approach = as_unit3(self.approach, f"{label}: approach")
        if abs(normal @ approach) > 1.0 - 1e-9:
            raise ValueError(f"{label}: approach is perpendicular to the sampling plane")
        object.__setattr__(self, "plane_normal", normal)
        object.__setattr__(self, "approach", approach)
        self.points.flags.writeable = False

    def __len__(self) -> int:
        return len(self.points)

    def with_name(self, name: str) -> "DataCurve":
        """The same curve under another label."""
        return DataCurve(self.points, self.plane_normal, self.approach, name=name)
