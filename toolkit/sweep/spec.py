"""The sweep spec: meshes, how reference points are chosen on them, a base scene and a grid of
settings, read from TOML and checked key by key (format in ``docs/sweep.md``)."""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence


from ..mesh import BUILTIN_PREFIX
from ..scene import SCHEMA, SceneError, read_toml, validate_scene


class SweepSpecError(ValueError):
    """A sweep spec is unreadable or invalid; the message names the file, the key and the value."""


# ----------------------------------------------------------------------------- spec

_LABEL_RE = r"[A-Za-z0-9_.+-]+"


def _pos(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def _int_ge(lo: int) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= lo


def _approach(v: Any) -> bool:
    if v == "normal":
        return True
    return (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            and any(x != 0 for x in v))


_MESH_KEYS = {
    **SCHEMA["mesh"],
    "name": (lambda v: isinstance(v, str) and re.fullmatch(_LABEL_RE, v) is not None, "a label of letters, digits and _ . + -", None),
    "approach": (_approach, "three numbers, not all zero, or \"normal\" (overrides points.approach)", None),
}
"""Keys of one ``[[meshes]]`` entry: the scene's ``[mesh]`` keys, a ``name`` and an ``approach``."""

SPEC_SCHEMA: dict[str, dict[str, tuple[Callable[[Any], bool], str, Any]]] = {
    "sweep": {
        "name": (lambda v: isinstance(v, str) and re.fullmatch(_LABEL_RE, v) is not None,
                 "a name of letters, digits and _ . + -", None),
        "seed": (_int_ge(0), "an integer >= 0", 0),
        "scene_budget_mb": (_pos, "a positive number (MB of ray-casting scenes and meshes per worker thread)", None),
    },
    "points": {
        "per_mesh": (_int_ge(1), "an integer >= 1", None),
        "approach": (_approach, "three numbers, not all zero, or \"normal\"", [0.0, 0.0, -1.0]),
        "min_distance_mm": (_pos, "a positive number (mm)", None),
        "boundary_margin_mm": (lambda v: _pos(v) or v == 0, "a number >= 0 (mm)", None),
        "max_incidence_deg": (lambda v: _pos(v) and v < 90, "a number in (0, 90) (degrees)", 60.0),
        "candidates": (_int_ge(10), "an integer >= 10", None),
    },
}
"""Section -> key -> (check, expected, default); ``[[meshes]]``, ``[scene]`` and ``[settings]``
are checked separately."""

_REQUIRED_SPEC = {"sweep": ("name",), "points": ("per_mesh",)}


@dataclass(frozen=True)
class MeshEntry:
    """One mesh of a sweep: its ``[mesh]`` scene section (``path`` and optional keys), a label
    and its approach (None: ``points.approach``)."""

    section: dict[str, Any]
    label: str
    approach: Any = None


@dataclass(frozen=True)
class Setting:
    """One point of the settings grid: ``label`` and ``values`` (``"section.key"`` -> value)."""

    index: int
    label: str
    values: dict[str, Any]


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (see the module docstring)."""

    path: Path
    name: str
    seed: int
    points: dict[str, Any]
    meshes: tuple[MeshEntry, ...]
    base: dict[str, dict[str, Any]]
    settings: tuple[Setting, ...]
    digest: str = field(default="")
    scene_budget_mb: float | None = None


def _label(path: str) -> str:
    text = path[len(BUILTIN_PREFIX):] if path.startswith(BUILTIN_PREFIX) else Path(path).stem
    return re.sub(r"[^A-Za-z0-9_.+-]+", "_", text).strip("_") or "mesh"


def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, list):
        return "/".join(_fmt_value(x) for x in v)
    return str(v)


def parse_sweep_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec file (see :func:`validate_sweep_spec`)."""
    p = Path(path)
    return validate_sweep_spec(read_toml(p, "sweep spec", SweepSpecError), p)


def validate_sweep_spec(raw: dict[str, Any], path: str | Path = "<sweep>") -> SweepSpec:
    """Validate a parsed sweep spec.

    Raises
    ------
    SweepSpecError
        Unknown section or key, missing required key, a value of the wrong kind, a settings
        key that is not ``"section.key"`` of the scene schema or whose value is not a
        non-empty list, or a scene of the grid that :func:`toolkit.scene.validate_scene`
        rejects; the message names the file, the key and the offending value.
    """
    where = str(path)
    known = {"sweep", "points", "meshes", "scene", "settings"}
    for section in raw:
        if section not in known:
            raise SweepSpecError(f"{where}: unknown section [{section}]; expected one of {sorted(known)}")
    vals: dict[str, dict[str, Any]] = {}
    for section, keys in SPEC_SCHEMA.items():
        given = raw.get(section, {})
        if not isinstance(given, dict):
            raise SweepSpecError(f"{where}: {section} must be a table [{section}], got {given!r}")
        for key in given:
            if key not in keys:
                raise SweepSpecError(f"{where}: unknown key {section}.{key} = {given[key]!r}; expected one of {sorted(keys)}")
        for key in _REQUIRED_SPEC.get(section, ()):
            if key not in given:
                raise SweepSpecError(f"{where}: missing required key {section}.{key}")
        out = {}
        for key, (check, expected, default) in keys.items():
            if key in given and not check(given[key]):
                raise SweepSpecError(f"{where}: {section}.{key} must be {expected}, got {given[key]!r}")
            out[key] = given.get(key, default)
        vals[section] = out

    meshes_raw = raw.get("meshes")
    if not isinstance(meshes_raw, list) or not meshes_raw or not all(isinstance(m, dict) for m in meshes_raw):
        raise SweepSpecError(f"{where}: [[meshes]] must be a non-empty array of tables (one per mesh), got {meshes_raw!r}")
    meshes = []
    for i, m in enumerate(meshes_raw):
        for key, value in m.items():
            if key not in _MESH_KEYS:
                raise SweepSpecError(f"{where}: unknown key meshes[{i}].{key} = {value!r}; expected one of {sorted(_MESH_KEYS)}")
            check, expected, _ = _MESH_KEYS[key]
            if not check(value):
                raise SweepSpecError(f"{where}: meshes[{i}].{key} must be {expected}, got {value!r}")
        if "path" not in m:
            raise SweepSpecError(f"{where}: missing required key meshes[{i}].path")
        section = {k: v for k, v in m.items() if k not in ("name", "approach")}
        meshes.append(MeshEntry(section, m.get("name") or _label(m["path"]), m.get("approach")))
    labels = [m.label for m in meshes]
    dupes = sorted({x for x in labels if labels.count(x) > 1})
    if dupes:
        raise SweepSpecError(f"{where}: mesh labels must be unique (set meshes[i].name); repeated: {dupes}")

    base = raw.get("scene", {})
    if not isinstance(base, dict):
        raise SweepSpecError(f"{where}: scene must be a table [scene], got {base!r}")
    for section, value in base.items():
        if section in ("mesh", "reference"):
            raise SweepSpecError(f"{where}: scene.{section} is set by the sweep ([[meshes]] and [points]), remove [scene.{section}]")
        if section not in SCHEMA:
            raise SweepSpecError(f"{where}: unknown section [scene.{section}]; expected one of {sorted(set(SCHEMA) - {'mesh', 'reference'})}")
        if not isinstance(value, dict):
            raise SweepSpecError(f"{where}: scene.{section} must be a table, got {value!r}")

    grid = raw.get("settings", {})
    if not isinstance(grid, dict):
        raise SweepSpecError(f"{where}: settings must be a table [settings], got {grid!r}")
    axes = []
    for key, values in grid.items():
        section, _, name = key.partition(".")
        if section in ("mesh", "reference") or section not in SCHEMA or name not in SCHEMA.get(section, {}):
            known = [f"{sec}.{k}" for sec, keys in SCHEMA.items() if sec not in ("mesh", "reference") for k in keys]
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SweepSpecError(
                f"{where}: settings key {key!r} must be \"section.key\" of a scene key outside [mesh] and [reference] "
                f"(for example \"sensor.noise_mm\"), got {key!r} = {values!r}{hint}")
        if not isinstance(values, list) or not values:
            raise SweepSpecError(f"{where}: settings.\"{key}\" must be a non-empty list of values, got {values!r}")
        axes.append((key, values))
    settings = []
    for i, combo in enumerate(itertools.product(*[v for _, v in axes])):
        values = {k: v for (k, _), v in zip(axes, combo)}
        label = ",".join(f"{k.split('.', 1)[1]}={_fmt_value(v)}" for k, v in values.items()) or "base"
        settings.append(Setting(i, label, values))
        try:  # every grid point must make a valid scene (checked on a placeholder mesh)
            validate_scene(_scene_dict({"path": "builtin:ellipsoid"}, [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], base, values, 0),
                           f"{where} (setting {label})")
        except SceneError as err:
            raise SweepSpecError(str(err)) from None
    canon = json.dumps({"sweep": vals["sweep"], "points": vals["points"], "meshes": [[m.section, m.approach] for m in meshes],
                        "scene": base, "settings": [list(a) for a in axes]}, sort_keys=True)
    return SweepSpec(
        path=Path(path), name=vals["sweep"]["name"], seed=vals["sweep"]["seed"], points=vals["points"],
        meshes=tuple(meshes), base=base, settings=tuple(settings),
        digest=hashlib.sha1(canon.encode()).hexdigest()[:12], scene_budget_mb=vals["sweep"]["scene_budget_mb"],
    )


def _scene_dict(mesh: dict[str, Any], point: Sequence[float], approach: Sequence[float], base: dict[str, dict[str, Any]],
                values: dict[str, Any], seed: int) -> dict[str, Any]:
    """A scene dict: mesh, reference, the base sections, the setting's values, the seed."""
    scene: dict[str, dict[str, Any]] = {"mesh": dict(mesh), "reference": {"point": [float(x) for x in point],
                                                                        "approach": [float(x) for x in approach]}}
    for section, keys in base.items():
        scene[section] = dict(keys)
    for key, value in values.items():
        section, _, name = key.partition(".")
        scene.setdefault(section, {})[name] = value
    sensor = scene.setdefault("sensor", {})
    sensor["seed"] = int(sensor.get("seed", 0)) + int(seed)
    return scene
