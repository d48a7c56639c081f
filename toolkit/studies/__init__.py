"""Study definitions: the thesis's Tables 3.1-3.3, an estimator comparison, the
speed/accuracy trade, the stability study and the regularisation study.

Each study is a list of :class:`toolkit.execution.tasks.Task` (one per scene: the scene itself is a
dict in the schema of :mod:`toolkit.scene`, so every scene can also be written out as TOML and
run with ``touchpatch run``) and a ``build_*`` function that turns the finished results into
report sections (:mod:`toolkit.report`). :func:`run_studies` runs the tasks of several studies
in one resumable pool and writes one report folder ``reports/<timestamp>-<name>/``.

The per-scene pipeline (:func:`simulate`) is the one of :func:`toolkit.scene.run_scene`
(mesh -> sensor -> curves -> estimate -> plain and regularised patch -> truth; the estimate
and patch settings are the scene's own), with the extras a study needs: osculating-jet
baselines, noise-free truth curves for the patch error, and the geometry the figures draw.

One module per concern: :mod:`.common` (shapes, scans, the pipeline, the configuration),
:mod:`.tables` (Tables 3.1-3.3), :mod:`.compare`, :mod:`.tradeoff`, :mod:`.stability`, and
:mod:`.strategies` (sensing strategies against robot seconds, over :mod:`toolkit.plan`),
:mod:`.regularisation` (the TAGC weight lambda and the patch degree against the exact surface,
inside and outside the patch domain, and the true surface's TAGC beside the fitted one's) and
:mod:`.run` (the registry, report folders and the commands). Data flow one way: the study
modules import :mod:`.common`, :mod:`.run` imports them all.

Units: mm and 1/mm throughout (toolkit sign convention: convex is negative).
"""

from .common import (
    BOTTLE, BUILTIN_SHAPES, DEFAULT_MESHES, MUSTARD, SCAN_SHAPES, Config, Shape, available_scans,
    curvature_errors, in_domain, meshes_dir, scene_for, scene_task, simulate,
)
from .compare import METHODS
from .stability import SEVERITY, stability_case, stability_cases
from .tradeoff import Setting, Spread, clearly_faster, factor_verdicts, tradeoff_settings

_RUN_NAMES = ("STUDIES", "Study", "add_cli", "run_dir", "run_studies")


def __getattr__(name: str):
    """The registry and the commands (:mod:`.run`) load on first use: :mod:`.run` imports the
    strategies study, which builds on :mod:`toolkit.plan`, which builds on :mod:`.common`;
    importing :mod:`.common` alone must not pull :mod:`toolkit.plan` back in (an import cycle)."""
    if name in _RUN_NAMES:
        from . import run

        return getattr(run, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "BOTTLE", "BUILTIN_SHAPES", "DEFAULT_MESHES", "METHODS", "MUSTARD", "SCAN_SHAPES", "SEVERITY",
    "STUDIES", "Config", "Setting", "Shape", "Spread", "Study", "add_cli", "available_scans",
    "clearly_faster", "curvature_errors", "factor_verdicts", "in_domain", "meshes_dir", "run_dir", "run_studies", "scene_for", "scene_task", "simulate",
    "stability_case", "stability_cases", "tradeoff_settings",
]
