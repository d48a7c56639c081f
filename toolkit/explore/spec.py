"""The exploration file: the object, where it may be touched from, how, and the budget.

``touchpatch explore SCENE.toml`` reads one TOML file (format in ``docs/explore.md``, "The
exploration file"): the ``[mesh]``, ``[sensor]``, ``[patch]``, ``[estimate]`` and ``[truth]``
sections of the scene format (:data:`toolkit.scene.SCHEMA`, same keys, same checks), and the
exploration's own ``[explore]``, ``[approach]``, ``[sampling]``, ``[budget]``, ``[robot]`` and
``[merge]`` (:data:`EXPLORE_SCHEMA`). :func:`validate_explore` checks every key and value and
raises :class:`ExploreSpecError` naming the file, the key and what is wrong; an unknown
section or key is an error with the nearest known one suggested. The scene sections are
checked by :func:`toolkit.scene.validate_scene` itself, on the scene of a site.

Lengths in mm, angles in degrees.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..plan import CURVE_COUNTS
from ..scene import SCHEMA, SceneError, read_toml, validate_scene
from .merge import DENSITY_QUANTILE, MAX_GAP_SPACINGS, POISSON_DEPTH, SPACING_MM


class ExploreSpecError(ValueError):
    """An exploration file is unreadable or invalid; the message names the file, key and value."""


_Check = Callable[[Any], bool]
STRATEGIES = ("uniform", "active", "both")
#: The scene format's sections an exploration file takes as they are.
SCENE_SECTIONS = ("mesh", "sensor", "patch", "estimate", "truth")
_LABEL_RE = r"[A-Za-z0-9_.+-]+"


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _positive(v: Any) -> bool:
    return _number(v) and v > 0


def _int_ge(lo: int) -> _Check:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= lo


def _vec3(v: Any) -> bool:
    return isinstance(v, list) and len(v) == 3 and all(_number(x) for x in v) and any(x != 0 for x in v)


def _angle(v: Any) -> bool:
    return _number(v) and 0 < v <= 90


def _directions(v: Any) -> bool:
    return isinstance(v, list) and len(v) >= 1 and all(_vec3(d) for d in v)


def _angles(v: Any) -> bool:
    return _angle(v) or (isinstance(v, list) and len(v) >= 1 and all(_angle(x) for x in v))


def _cone(v: Any) -> bool:
    return (isinstance(v, dict) and set(v) == {"axis", "half_angle_deg"} and _vec3(v["axis"])
            and _number(v["half_angle_deg"]) and 0 <= v["half_angle_deg"] <= 180)


EXPLORE_SCHEMA: dict[str, dict[str, tuple[_Check, str, Any]]] = {
    "explore": {
        "name": (lambda v: isinstance(v, str) and re.fullmatch(_LABEL_RE, v) is not None,
                 "a name of letters, digits and _ . + -", None),
        "strategy": (lambda v: v in STRATEGIES, "'uniform', 'active' or 'both'", "both"),
        "seed": (_int_ge(0), "an integer >= 0", 0),
    },
    "approach": {
        "directions": (_directions, "a non-empty list of directions [[x, y, z], ...], each not all zero", None),
        "max_angle_deg": (_angles, "a number in (0, 90] (degrees) or a list of them, one per direction", 60.0),
        "cone": (_cone, "a table {axis = [x, y, z], half_angle_deg = number in [0, 180]}", None),
        "boundary_margin_mm": (lambda v: _number(v) and v >= 0, "a number >= 0 (mm)", None),
    },
    "sampling": {
        "half_length_mm": (_positive, "a positive number (mm)", 10.0),
        "spacing_mm": (_positive, "a positive number (mm)", 0.5),
        "n_curves": (lambda v: _int_ge(CURVE_COUNTS[0])(v) and v <= CURVE_COUNTS[1],
                     f"an integer from {CURVE_COUNTS[0]} to {CURVE_COUNTS[1]}", 3),
        "verify_curves": (_int_ge(0), "an integer >= 0", 0),
    },
    "budget": {
        "sites": (_int_ge(3), "an integer >= 3 (a merged model needs three sites)", None),
        "robot_s": (_positive, "a positive number (robot seconds)", None),
    },
    "robot": {
        "stiffness_n_per_mm": (_positive, "a positive number (N/mm)", 50.0),
        "speed_mm_s": (_positive, "a positive number (mm/s)", 20.0),
    },
    "merge": {
        "spacing_mm": (_positive, "a positive number (mm)", SPACING_MM),
        "poisson_depth": (lambda v: _int_ge(4)(v) and v <= 12, "an integer from 4 to 12", POISSON_DEPTH),
        "density_quantile": (lambda v: _number(v) and 0 <= v < 1, "a number in [0, 1)", DENSITY_QUANTILE),
        "max_gap_mm": (_positive, "a positive number (mm)", None),  # MAX_GAP_SPACINGS x spacing_mm
        "covered_within_mm": (_positive, "a positive number (mm)", 2.0),
    },
}
"""Section -> key -> (check, what is expected, default) of the exploration's own sections;
a default of None means "absent" (see :class:`ExploreSpec` for what that means per key)."""

DEFAULT_SITES = 20
"""``budget.sites`` when the file sets no budget."""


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
        The scene format's ``[mesh]`` (``path``, ``units``, ``resolution_mm``, ...), every key
        with the scene format's defaults filled in (as are ``sensor``, ``patch``, ``estimate``
        and ``truth``; None: not modelled).
    approach : dict
        ``mode``: ``"normal"`` (every point along its inward normal, the default),
        ``"directions"`` or ``"cone"``; ``directions`` ((d, 3) list of unit vectors into the
        surface, or None); ``max_angle_deg`` (list, one per direction, else one value): the
        largest angle between an approach and the inward normal of the point it touches;
        ``cone_axis`` (unit (3,) list or None) and ``cone_half_angle_deg`` (or None): every
        approach within that angle of the axis; ``boundary_margin_mm``: a site keeps this far
        from holes and boundary edges (default the curves' half length).
    sensor : dict
        The scene format's ``[sensor]`` effects.
    sampling : dict
        ``half_length_mm``, ``spacing_mm``, ``n_curves`` (3 to 8), ``verify_curves``.
    patch : dict
        The scene format's ``[patch]``.
    estimate : dict
        The scene format's ``[estimate]``.
    truth : dict
        The scene format's ``[truth]``.
    budget : dict
        ``sites`` (int >= 3 or None) and ``robot_s`` (seconds or None); at least one is set
        (default ``sites = DEFAULT_SITES``); with both the exploration stops at the first spent.
    robot : dict or None
        ``stiffness_n_per_mm`` and ``speed_mm_s`` of the robot-time model
        (:func:`toolkit.plan.robot_time`); None without a ``[robot]`` section.
    strategy : str
        ``"uniform"``, ``"active"`` or ``"both"``.
    merge : dict
        ``spacing_mm`` (patch sample spacing), ``poisson_depth``, ``density_quantile``,
        ``max_gap_mm`` (merged vertices farther than this from every sample are trimmed;
        by default :data:`~.merge.MAX_GAP_SPACINGS` times ``spacing_mm``, as :func:`~.merge.merge_patches`),
        ``covered_within_mm`` (coverage radius).
    seed : int
        Seed of the reachable-surface draw; the sensor noise has its own ``sensor.seed``.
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

    @property
    def strategies(self) -> tuple[str, ...]:
        """The strategies to run: ``("uniform", "active")`` for ``"both"``, else the one."""
        return ("uniform", "active") if self.strategy == "both" else (self.strategy,)

    def scene_sections(self) -> dict[str, dict[str, Any]]:
        """The scene-format sections (``mesh``, ``sensor``, ``patch``, ``estimate``, ``truth``;
        copies without the keys that are None, "not modelled"), for the scene of a site."""
        return {s: {k: v for k, v in getattr(self, s).items() if v is not None} for s in SCENE_SECTIONS}


def _did_you_mean(word: str, known: list[str]) -> str:
    close = difflib.get_close_matches(word, known, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def parse_explore(path: str | Path) -> ExploreSpec:
    """Read and validate an exploration file (see :func:`validate_explore`)."""
    p = Path(path)
    return validate_explore(read_toml(p, "exploration file", ExploreSpecError), p)


def validate_explore(raw: dict[str, Any], path: str | Path = "<explore>") -> ExploreSpec:
    """Validate a parsed exploration dict.

    Raises
    ------
    ExploreSpecError
        Unknown section or key (with the nearest known one suggested), missing ``mesh.path``,
        a value of the wrong kind, inconsistent keys (both ``directions`` and ``cone``, a
        ``max_angle_deg`` list not one per direction, ``budget.robot_s`` without ``[robot]``,
        ``sampling.spacing_mm`` above its half length), or a scene section that
        :func:`toolkit.scene.validate_scene` rejects; the message names the file, the key and
        the value.
    """
    where = str(path)
    known = sorted([*EXPLORE_SCHEMA, *SCENE_SECTIONS])
    for section, value in raw.items():
        if section not in known:
            hint = " ([reference] and [sampling] planes are chosen per site)" if section == "reference" else ""
            raise ExploreSpecError(f"{where}: unknown section [{section}]{_did_you_mean(section, known)}{hint}; "
                                   f"expected one of {known}")
        if not isinstance(value, dict):
            raise ExploreSpecError(f"{where}: {section} must be a table [{section}], got {value!r}")
    vals: dict[str, dict[str, Any]] = {}
    for section, keys in EXPLORE_SCHEMA.items():
        given = raw.get(section, {})
        for key in given:
            if key not in keys:
                per_site = " (chosen per site)" if section == "sampling" and key in SCHEMA["sampling"] else ""
                raise ExploreSpecError(f"{where}: unknown key {section}.{key} = {given[key]!r}"
                                       f"{_did_you_mean(key, sorted(keys))}{per_site}; expected one of {sorted(keys)}")
        out = {}
        for key, (check, expected, default) in keys.items():
            if key in given and not check(given[key]):
                raise ExploreSpecError(f"{where}: {section}.{key} must be {expected}, got {given[key]!r}")
            out[key] = given.get(key, default)
        vals[section] = out
    scene = {}
    for section in SCENE_SECTIONS:
        given = raw.get(section, {})
        for key in given:
            if key not in SCHEMA[section]:
                keys = sorted(SCHEMA[section])
                raise ExploreSpecError(f"{where}: unknown key {section}.{key} = {given[key]!r}"
                                       f"{_did_you_mean(key, keys)}; expected one of {keys}")
        scene[section] = dict(given)
    if "path" not in scene["mesh"]:
        raise ExploreSpecError(f"{where}: missing required key mesh.path")

    merge = vals["merge"]
    if merge["max_gap_mm"] is None:
        merge["max_gap_mm"] = MAX_GAP_SPACINGS * merge["spacing_mm"]
    smp = vals["sampling"]
    if smp["spacing_mm"] > smp["half_length_mm"]:
        raise ExploreSpecError(f"{where}: sampling.spacing_mm = {smp['spacing_mm']!r} exceeds "
                               f"sampling.half_length_mm = {smp['half_length_mm']!r}")
    # The scene format checks its own sections, on the scene of a (made-up) site.
    probe = {**scene, "reference": {"point": [0.0, 0.0, 0.0], "approach": [0.0, 0.0, -1.0]},
             "sampling": {"azimuths_deg": [0.0, 60.0, 120.0], "half_length_mm": smp["half_length_mm"],
                          "spacing_mm": smp["spacing_mm"]}}
    try:
        checked = validate_scene(probe, where)
    except SceneError as err:
        raise ExploreSpecError(str(err)) from None
    scene = {section: dict(checked[section]) for section in SCENE_SECTIONS}  # every key, defaults filled

    approach = _approach(vals["approach"], raw.get("approach", {}), smp["half_length_mm"], where)
    budget = vals["budget"]
    if budget["sites"] is None and budget["robot_s"] is None:
        budget["sites"] = DEFAULT_SITES
    robot = vals["robot"] if "robot" in raw else None
    if budget["robot_s"] is not None and robot is None:
        raise ExploreSpecError(f"{where}: budget.robot_s = {budget['robot_s']!r} needs the robot-time model: add a "
                               "[robot] section (stiffness_n_per_mm, speed_mm_s; defaults 50 N/mm, 20 mm/s)")
    ex = vals["explore"]
    name = ex["name"] or (re.sub(r"[^A-Za-z0-9_.+-]+", "_", Path(where).stem).strip("_") or "explore")
    return ExploreSpec(
        path=Path(where), name=name, mesh=scene["mesh"], approach=approach, sensor=scene["sensor"], sampling=smp,
        patch=scene["patch"], estimate=scene["estimate"], truth=scene["truth"], budget=budget, robot=robot,
        strategy=ex["strategy"], merge=vals["merge"], seed=ex["seed"],
    )


def _unit(v: list[float]) -> list[float]:
    a = np.asarray(v, float)
    return (a / np.linalg.norm(a)).tolist()


def _approach(vals: dict[str, Any], given: dict[str, Any], half_length_mm: float, where: str) -> dict[str, Any]:
    """The ``approach`` of :class:`ExploreSpec` from the checked ``[approach]`` values."""
    dirs, cone, angle = vals["directions"], vals["cone"], vals["max_angle_deg"]
    if dirs is not None and cone is not None:
        raise ExploreSpecError(f"{where}: approach.directions and approach.cone both set the approaches; give one")
    if isinstance(angle, list) and (dirs is None or len(angle) != len(dirs)):
        n = "no directions" if dirs is None else f"{len(dirs)} directions"
        raise ExploreSpecError(f"{where}: approach.max_angle_deg has {len(angle)} entries but approach has {n}: "
                               f"{angle!r} (give one number, or one per direction)")
    margin = vals["boundary_margin_mm"] if vals["boundary_margin_mm"] is not None else float(half_length_mm)
    out: dict[str, Any] = {"mode": "normal", "directions": None, "max_angle_deg": None, "cone_axis": None,
                           "cone_half_angle_deg": None, "boundary_margin_mm": float(margin)}
    if dirs is not None:
        angles = angle if isinstance(angle, list) else [angle] * len(dirs)
        out.update(mode="directions", directions=[_unit(d) for d in dirs], max_angle_deg=[float(a) for a in angles])
    elif cone is not None:
        out.update(mode="cone", cone_axis=_unit(cone["axis"]), cone_half_angle_deg=float(cone["half_angle_deg"]),
                   max_angle_deg=[float(angle)])
    elif "max_angle_deg" in given:
        raise ExploreSpecError(f"{where}: approach.max_angle_deg = {angle!r} needs approach.directions or approach.cone "
                               "(without them every point is approached along its normal)")
    return out
