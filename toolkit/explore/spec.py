"""The exploration file: the object, where it may be touched from, how, and the budget.

``touchpatch explore SCENE.toml`` reads one TOML file (format in ``docs/explore.md``, "The
exploration file"): the ``[mesh]``, ``[sensor]``, ``[patch]``, ``[estimate]`` and ``[truth]``
sections of the scene format (:data:`toolkit.scene.SCHEMA`, same keys, same checks), and the
exploration's own ``[explore]``, ``[approach]``, ``[sampling]``, ``[budget]``, ``[robot]`` and
``[merge]``. :func:`validate_explore` checks every key and value and raises
:class:`ExploreSpecError` naming the file, the key and what is wrong; an unknown key is an
error with the nearest known key suggested.

Lengths in mm, angles in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


class ExploreSpecError(ValueError):
    """An exploration file is unreadable or invalid; the message names the file, key and value."""


@dataclass(frozen=True)
class ExploreSpec:
    """A validated exploration file; every section holds every key, defaults filled in.

    Attributes
    ----------
    path : Path
        The TOML file (``<explore>`` for a dict).
    name : str
        ``explore.name`` (default the file's stem): labels the outputs.
    mesh : dict
        The scene format's ``[mesh]`` (``path``, ``units``, ``resolution_mm``, ...).
    approach : dict
        ``mode`` (``"normal"``: every point along its inward normal, the default;
        ``"directions"``; ``"cone"``), ``directions`` ((d, 3) list of unit vectors, into the
        surface, or None), ``max_angle_deg`` (list, one per direction; for a cone one value),
        ``cone_axis`` (unit (3,) list or None), ``cone_half_angle_deg`` (or None) and
        ``boundary_margin_mm`` (a site keeps this far from holes; default the curves' half
        length).
    sensor : dict
        The scene format's ``[sensor]`` effects.
    sampling : dict
        ``half_length_mm``, ``spacing_mm``, ``n_curves`` (3 to 8), ``verify_curves``.
    patch : dict
        The scene format's ``[patch]`` (``degree``, ``tagc_weight``, ...).
    estimate : dict
        The scene format's ``[estimate]``.
    truth : dict
        The scene format's ``[truth]`` (libigl settings on scans).
    budget : dict
        ``sites`` (int >= 3 or None) and ``robot_s`` (seconds or None); at least one is set
        (default ``sites = 20``); with both the exploration stops at the first one spent.
    robot : dict or None
        ``stiffness_n_per_mm`` and ``speed_mm_s`` of the robot-time model
        (:func:`toolkit.plan.robot_time`); None without a ``[robot]`` section (then
        ``budget.robot_s`` is an error).
    strategy : str
        ``"uniform"``, ``"active"`` or ``"both"``.
    merge : dict
        ``spacing_mm`` (patch sample spacing), ``poisson_depth``, ``density_quantile``,
        ``max_gap_mm`` (merged vertices farther than this from every sample are trimmed),
        ``covered_within_mm`` (coverage radius).
    seed : int
        Seed of the reachable-surface draw and of the sensor noise.
    """

    path: Path
    name: str
    mesh: dict[str, Any] = field(repr=False)
    approach: dict[str, Any] = field(repr=False)
    sensor: dict[str, Any] = field(repr=False)
    sampling: dict[str, Any] = field(repr=False)
    patch: dict[str, Any] = field(repr=False)
    estimate: dict[str, Any] = field(repr=False)
    truth: dict[str, Any] = field(repr=False)
    budget: dict[str, Any] = field(repr=False)
    robot: dict[str, Any] | None = field(repr=False)
    strategy: str
    merge: dict[str, Any] = field(repr=False)
    seed: int


def parse_explore(path: str | Path) -> ExploreSpec:
    """Read and validate an exploration file (see :func:`validate_explore`)."""
    raise NotImplementedError


def validate_explore(raw: dict[str, Any], path: str | Path = "<explore>") -> ExploreSpec:
    """Validate a parsed exploration dict.

    Raises
    ------
    ExploreSpecError
        Unknown section or key (with the nearest known one suggested), missing required key,
        a value of the wrong kind, inconsistent keys (both ``directions`` and ``cone``,
        ``budget.robot_s`` without ``[robot]``, fewer than three sites); the message names the
        file, the key and the value.
    """
    raise NotImplementedError
