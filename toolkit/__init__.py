"""touchpatch: surface patch reconstruction by touch, made checkable and usable.

Data flows one way: mesh -> sensing -> data curves -> estimate -> patch -> errors -> report.

    from toolkit import DataCurve, estimate_curvature, fit_patch, DegenerateSampling
"""

from .curves import CurveFit, DataCurve, fit_curve
from .estimate import CurvatureEstimate, DegenerateSampling, estimate_curvature
from .patch import MongePatch, fit_patch
from .tolerances import TOL, Tolerances

__all__ = [
    "TOL",
    "CurvatureEstimate",
    "CurveFit",
    "DataCurve",
    "DegenerateSampling",
    "MongePatch",
    "Tolerances",
    "estimate_curvature",
    "fit_curve",
    "fit_patch",
]
