"""touchpatch: surface patch reconstruction by touch, made checkable and usable.

Data flows one way: mesh -> sensing -> data curves -> estimate -> patch -> errors -> report.

    from toolkit import DataCurve, estimate_curvature, fit_patch, DegenerateSampling

Every name loads its module on first use, so ``import toolkit`` (and the command line's
``touchpatch --help``, which imports it) pulls in neither numpy nor scipy, let alone Open3D
(sensing), trimesh (meshes) or libigl (ground truth).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # for type checkers and editors; at run time the names load on first use
    from .curves import CurveFit, DataCurve, fit_curve
    from .estimate import CurvatureEstimate, DegenerateSampling, estimate_curvature
    from .patch import MongePatch, fit_patch
    from .tolerances import TOL, Tolerances

_LAZY = {
    "curves": ("CurveFit", "DataCurve", "fit_curve"),
    "estimate": ("CurvatureEstimate", "DegenerateSampling", "estimate_curvature"),
    "patch": ("MongePatch", "fit_patch"),
    "tolerances": ("TOL", "Tolerances"),
    "mesh": ("Mesh", "MeshReport", "MeshFileError", "load_mesh", "builtin_mesh", "BUILTINS"),
    "sensing": (
        "TouchSensor", "RaycastSensor", "SamplingPlane", "planes_from_angles", "SensorEffects",
        "PositionNoise", "SampleSpacing", "ProbeTip", "OutOfPlaneDeviation", "ReachLimit",
        "BeamBending", "SensingError", "CurveTooShort",
    ),
    "truth": ("CurvatureTruth", "LibiglSettings", "libigl_curvature", "exact_truth", "mesh_validation"),
    "scene": ("run_scene", "parse_scene", "SceneError"),
    "sweep": ("run_sweep", "parse_sweep_spec", "plan_sweep", "SweepSpecError"),
    "sampling_points": ("select_reference_points", "PointSelection"),
}
_WHERE = {name: module for module, names in _LAZY.items() for name in names}

__all__ = [*_WHERE]


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'toolkit' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
