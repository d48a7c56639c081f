"""Dataset-scale validation: meshes x reference points x settings, on one machine or a Dask
cluster (``touchpatch sweep SPEC.toml``).

A sweep spec (TOML; examples in ``experiments/sweeps/``, format in ``docs/sweep.md``) names
meshes, how to choose reference points on them (:mod:`toolkit.sampling_points`), a base scene
(the :mod:`toolkit.scene` schema without ``[mesh]`` and ``[reference]``) and a grid of
settings (``"section.key" = [values]``). :func:`plan_sweep` expands it into jobs, one per
scene, each validated with :func:`toolkit.scene.validate_scene`, written out as a scene file
(``<out>/scenes/<id>.toml``: re-run any one alone with ``touchpatch run``) and keyed by a
deterministic id (a digest of the scene). :func:`run_sweep` runs what is not yet stored
(:mod:`toolkit.sweep_store`) on an engine (:mod:`toolkit.sweep_engine`: local processes by
default, Dask with ``--scheduler``), stores every row as it arrives, appends the new rows to
the table ``<out>/results.parquet/`` (``results.csv`` without pyarrow) and writes the summary report
(:mod:`toolkit.sweep_report`).

Noise seeds: every scene of one reference point gets the same ``sensor.seed`` (the base seed
plus the point's index in the sweep), so settings are compared on common random numbers.

Units: mm and 1/mm, except ``reference.point`` in the scene files (mesh units).
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from .mesh import BUILTIN_PREFIX, Mesh, MeshFileError, builtin_mesh, load_mesh
from .runner import FolderBusy, folder_lock, progress_bar, write_json
from .sampling_points import CurveCheck, PointSelection, select_reference_points
from .scene import MESHES_ENV, SCHEMA, SceneError, read_toml, resolve_mesh_path, scene_toml, validate_scene
from .sweep_engine import DaskEngine, Engine, EngineLost, InlineEngine, LocalEngine, Outcome
from .sweep_store import ResultStore, read_table, sync_table
from .sweep_worker import evaluate_job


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
            raise SweepSpecError(
                f"{where}: settings key {key!r} must be \"section.key\" of a scene key outside [mesh] and [reference] "
                f"(for example \"sensor.noise_mm\"), got {key!r} = {values!r}")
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


def scene_id(label: str, point: int, setting: int, scene: dict[str, Any]) -> str:
    """Deterministic, file-safe id: ``<mesh>-p<point>-s<setting>-<digest of the scene>``."""
    digest = hashlib.sha1(json.dumps(scene, sort_keys=True).encode()).hexdigest()[:10]
    return f"{label}-p{point:04d}-s{setting:02d}-{digest}"


# ----------------------------------------------------------------------------- plan


PLAN_VERSION = 1
"""Version of the point choice: part of every stored plan's key (raise it when
:func:`toolkit.sampling_points.select_reference_points` would choose other points)."""


class PointsError(SweepSpecError):
    """Choosing the reference points of one mesh failed; the message names the mesh."""


@dataclass
class MeshPlan:
    """Reference points chosen on one mesh of a sweep.

    Attributes
    ----------
    label, path : str
        The mesh's label and where it was found (``builtin:NAME`` or a file).
    faces, holes, boundary_edges : int
    selection : PointSelection
        Points in mm.
    seconds : float
        Time it took to choose them (when they were chosen).
    stored : bool
        Read back from ``<out>/plan/`` (same spec, same mesh file) rather than chosen now.
    """

    label: str
    path: str
    faces: int
    holes: int
    boundary_edges: int
    selection: PointSelection
    seconds: float
    stored: bool = False


@dataclass
class Plan:
    """Every job of a sweep, with the point selection per mesh.

    ``scenes_written`` counts the scene files written by this plan (only missing ones are).
    """

    spec: SweepSpec
    out: Path
    jobs: list[dict[str, Any]]
    meshes: list[MeshPlan]
    scenes_written: int = 0

    @property
    def ids(self) -> list[str]:
        return [j["id"] for j in self.jobs]


def _mesh_section(entry: MeshEntry, spec: SweepSpec, meshes_dir: str | None) -> tuple[dict[str, Any], str]:
    """The validated ``[mesh]`` section of a mesh entry and where its mesh is."""
    sc = validate_scene(_scene_dict(entry.section, [0, 0, 0], [0, 0, -1], spec.base, {}, 0), spec.path)
    return sc["mesh"], resolve_mesh_path(sc, meshes_dir)


def _load_mesh_at(m: dict[str, Any], where: str) -> Mesh:
    if where.startswith(BUILTIN_PREFIX):
        return builtin_mesh(where[len(BUILTIN_PREFIX):], m["resolution_mm"], m["noise_mm"], m["noise_seed"])
    return load_mesh(where, m["units"])


def mesh_identity(where: str) -> list[Any]:
    """What identifies a mesh's content without reading it: ``[where]`` for a built-in (its
    parameters are in the spec), ``[resolved path, size, mtime_ns]`` for a file."""
    if where.startswith(BUILTIN_PREFIX):
        return [where]
    try:
        st = os.stat(where)
    except OSError as err:
        raise MeshFileError(f"mesh file not found: {where} ({err.strerror})") from None
    return [str(Path(where).resolve()), st.st_size, st.st_mtime_ns]


def choose_points_job(job: dict[str, Any]) -> dict[str, Any]:
    """Task function of the planning (one job per mesh; see :func:`plan_sweep`): load the
    mesh, choose its reference points, return them as a JSON-able record (what
    ``<out>/plan/<label>.json`` stores)."""
    t0 = time.perf_counter()
    mesh = _load_mesh_at(job["mesh"], job["where"])
    sel = select_reference_points(mesh, job["per_mesh"], job["approach"], curve_checks=[CurveCheck(*c) for c in job["checks"]],
                                  **job["options"])
    return {"id": job["id"], "key": job["key"], "label": job["label"], "path": job["where"], "faces": len(mesh.faces),
            "holes": mesh.report.holes, "boundary_edges": mesh.report.boundary_edges, "mm_per_unit": mesh.mm_per_unit,
            "points": sel.points.tolist(), "approaches": sel.approaches.tolist(), "normals": sel.normals.tolist(),
            "min_distance_mm": sel.min_distance_mm if math.isfinite(sel.min_distance_mm) else None,
            "candidates": sel.candidates, "skipped": sel.skipped, "seconds": time.perf_counter() - t0}


def _mesh_plan(rec: dict[str, Any], stored: bool) -> MeshPlan:
    arr = {k: np.asarray(rec[k], float).reshape(-1, 3) for k in ("points", "approaches", "normals")}
    sel = PointSelection(arr["points"], arr["approaches"], arr["normals"],
                         float("inf") if rec["min_distance_mm"] is None else float(rec["min_distance_mm"]),
                         int(rec["candidates"]), dict(rec["skipped"]))
    return MeshPlan(rec["label"], rec["path"], int(rec["faces"]), int(rec["holes"]), int(rec["boundary_edges"]), sel,
                    float(rec["seconds"]), stored)


def _read_plan(path: Path, key: str) -> dict[str, Any] | None:
    """The stored record at ``path`` when it is whole and made for ``key``; None otherwise
    (missing, damaged, or from another spec or mesh file: chosen again)."""
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("key") != key:
        return None
    try:
        _mesh_plan(rec, True)
        float(rec["mm_per_unit"])
    except (KeyError, TypeError, ValueError):
        return None
    return rec


def _curve_checks(spec: SweepSpec) -> tuple[list[CurveCheck], float]:
    """The data curves of every setting (each must stay on the surface at every point), and
    the largest half-length."""
    checks, halves = [], []
    for s in spec.settings:
        sc = validate_scene(_scene_dict({"path": "builtin:ellipsoid"}, [0, 0, 1], [0, 0, -1], spec.base, s.values, 0))
        smp = sc["sampling"]
        tilts = tuple(float(t) for t in smp["tilts_deg"]) if smp["tilts_deg"] is not None else None
        checks.append(CurveCheck(tuple(float(a) for a in smp["azimuths_deg"]), tilts, float(smp["half_length_mm"]), float(smp["spacing_mm"])))
        halves.append(float(smp["half_length_mm"]))
    return list(dict.fromkeys(checks)), max(halves)


def plan_sweep(spec: SweepSpec, out: str | Path, meshes_dir: str | Path | None = None, write_scenes: bool = True,
               engine: Engine | None = None) -> Plan:
    """Choose the reference points (or read them back) and expand the spec into jobs.

    The points of each mesh are stored in ``out/plan/<label>.json``, keyed by a digest of
    everything they depend on (:data:`PLAN_VERSION`, the seed, ``[points]``, the mesh entry,
    the curves of every setting, and the mesh file's path, size and modification time): an
    unchanged mesh of an unchanged spec is read back, anything else is chosen again. Choosing
    runs one job per mesh on ``engine`` (inline without one), and each mesh's record is
    stored as it arrives.

    Parameters
    ----------
    spec : SweepSpec
    out : path
        The sweep folder; scene files go to ``out/scenes/<id>.toml``, plans to ``out/plan/``.
    meshes_dir : path, optional
        Folder searched first for relative mesh paths (also passed to the workers).
    write_scenes : bool
        Write the scene files that are missing (a scene file's name holds the digest of its
        scene, so an existing one is right and is not read or written again).
    engine : Engine, optional
        Where the points are chosen (:mod:`toolkit.sweep_engine`); default in this process.

    Returns
    -------
    Plan
        Jobs in order mesh, point, setting; each ``{"id", "scene", "scene_file",
        "meshes_dir", "columns"}`` and, when the spec sets it, ``"scene_budget_mb"`` (see
        :func:`toolkit.sweep_worker.evaluate_job`).

    Raises
    ------
    PointsError
        Choosing the points of a mesh failed (its mesh cannot be read, its units are
        implausible, ...); the message names the mesh. Meshes done before it stay stored.
    """
    out = Path(out)
    # workers look relative mesh paths up here first (the scene files live in out/scenes/,
    # not beside the spec): --meshes when given, else the spec's folder
    mdir = str(Path(meshes_dir if meshes_dir is not None else spec.path.parent).resolve())
    scenes_dir, plan_dir = out / "scenes", out / "plan"
    pts = spec.points
    checks, longest = _curve_checks(spec)
    margin = pts["boundary_margin_mm"] if pts["boundary_margin_mm"] is not None else longest + 2.0
    records: dict[str, dict[str, Any]] = {}
    todo = []
    for mi, entry in enumerate(spec.meshes):
        try:
            m, where = _mesh_section(entry, spec, mdir)
            identity = mesh_identity(where)
        except (SceneError, OSError, ValueError) as err:
            raise PointsError(f"{spec.path}: mesh {entry.label}: {err}") from None
        approach = entry.approach if entry.approach is not None else pts["approach"]
        options = {"seed": spec.seed * 1000 + mi, "min_distance_mm": pts["min_distance_mm"], "boundary_margin_mm": margin,
                   "max_incidence_deg": pts["max_incidence_deg"], "candidates": pts["candidates"]}
        job = {"id": f"points-{entry.label}", "label": entry.label, "mesh": m, "where": where, "per_mesh": pts["per_mesh"],
               "approach": approach, "checks": [[c.azimuths_deg, c.tilts_deg, c.half_length_mm, c.spacing_mm] for c in checks],
               "options": options}
        job["key"] = hashlib.sha1(json.dumps([PLAN_VERSION, {k: v for k, v in job.items() if k != "id"}, identity],
                                             sort_keys=True, default=list).encode()).hexdigest()[:16]
        rec = _read_plan(plan_dir / f"{entry.label}.json", job["key"])
        if rec is not None:
            records[entry.label] = {**rec, "stored": True}
        else:
            todo.append(job)
    if todo:
        outcomes = engine.run(choose_points_job, todo) if engine is not None else _inline_points(todo)
        for o in outcomes:
            if o.row is None:
                raise PointsError(f"{spec.path}: mesh {o.job['label']} ({o.job['where']}): cannot choose reference points: "
                                  f"{o.error.get('type')}: {o.error.get('message')}")
            write_json(plan_dir / f"{o.job['label']}.json", o.row)  # kept as each mesh finishes
            records[o.job["label"]] = {**o.row, "stored": False}

    existing = set(os.listdir(scenes_dir)) if write_scenes and scenes_dir.is_dir() else set()
    scenes_root = str(scenes_dir)
    written = 0
    jobs: list[dict[str, Any]] = []
    mesh_plans = []
    global_point = 0
    budget = spec.scene_budget_mb
    for entry in spec.meshes:
        rec = records[entry.label]
        mp = _mesh_plan(rec, rec["stored"])
        mesh_plans.append(mp)
        sel = mp.selection
        unit = float(rec["mm_per_unit"])
        for pi in range(len(sel)):
            point = (sel.points[pi] / unit).tolist()
            approach = sel.approaches[pi].tolist()
            for s in spec.settings:
                scene = _scene_dict(entry.section, point, approach, spec.base, s.values, global_point)
                sid = scene_id(entry.label, pi, s.index, scene)
                scene_file = f"{scenes_root}/{sid}.toml"  # a string: 100k Path joins cost a second
                columns = {"mesh": entry.label, "point": pi, "setting": s.label, "setting_index": s.index,
                           "approach_x": approach[0], "approach_y": approach[1], "approach_z": approach[2],
                           "scene_file": f"scenes/{sid}.toml",
                           **{f"set.{k}": (json.dumps(v) if isinstance(v, (list, dict)) else v) for k, v in s.values.items()}}
                job = {"id": sid, "scene": scene, "scene_file": scene_file, "meshes_dir": mdir, "columns": columns}
                if budget is not None:
                    job["scene_budget_mb"] = budget
                jobs.append(job)
                if write_scenes and f"{sid}.toml" not in existing:
                    header = (f"sweep {spec.name}: mesh {entry.label}, point {pi}, setting {s.label}\n"
                              f"re-run alone: touchpatch run {scene_file}" + (f" --meshes {mdir}" if mdir else ""))
                    scenes_dir.mkdir(parents=True, exist_ok=True)
                    tmp = scenes_dir / f".{sid}.toml.{os.getpid()}.tmp"
                    tmp.write_text(scene_toml(scene, header), encoding="utf-8")
                    os.replace(tmp, scene_file)
                    existing.add(f"{sid}.toml")
                    written += 1
            global_point += 1
    ids = [j["id"] for j in jobs]
    if len(set(ids)) != len(ids):  # two identical scenes: would be stored once, counted twice
        seen = sorted({i for i in ids if ids.count(i) > 1})
        raise SweepSpecError(f"{spec.path}: the sweep has identical scenes (ids {seen[:3]}...): remove repeated settings")
    return Plan(spec, out, jobs, mesh_plans, written)


def _inline_points(jobs: list[dict[str, Any]]) -> Iterator[Outcome]:
    """The point jobs in this process; an error is raised naming its mesh (with its own
    traceback, unlike an engine's record)."""
    for job in jobs:
        try:
            row = choose_points_job(job)
        except Exception as err:
            raise PointsError(f"mesh {job['label']} ({job['where']}): cannot choose reference points: {err}") from err
        yield Outcome(job, row, None)


# ----------------------------------------------------------------------------- run


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did. Holds counts, not rows: at a million scenes the rows stay
    in the store and the table (:attr:`rows` reads the table back, for small sweeps).

    Attributes
    ----------
    plan : Plan
    table : Path or None
        The table of every stored scene of the plan (also of an incomplete sweep; None when
        none is stored): ``results.parquet/`` (a folder of Parquet parts) or ``results.csv``;
        read it with :func:`toolkit.sweep_store.read_columns`.
    ran, skipped : int
        Scenes computed now (including those that raised), and scenes already stored by an
        earlier run and reused.
    errors : dict
        Scene id -> error record of jobs that raised (not stored: they run again next time).
    duplicates : int
        Results dropped because their id was already stored (always 0 unless an engine
        delivered a scene twice).
    complete : bool
        Every scene of the plan is stored (with the current versions, or any with
        ``reuse_stale``).
    wall_s : float
    engine : str
    workers : int
    report : Path or None
        ``index.html`` of the summary report.
    counts : dict
        Stored rows of the plan per status (``ok``, ``flagged``, ``wrong``, ``failed``).
    stored : int
        Stored rows of the plan (the rows of :attr:`table`).
    damaged : list of toolkit.sweep_store.Damaged
        Damaged result records found (each with its file and why; moved aside and kept).
        Their scenes run again: in this run when found at its start (the usual case), else in
        the next.
    stale : int
        Scenes of the plan whose stored row was made by other versions
        (:func:`toolkit.sweep_store.result_versions`) when the run started: recomputed, or
        reused with ``reuse_stale``.
    interrupted : bool
        The run was stopped by Ctrl-C (KeyboardInterrupt); what finished is stored, in the
        table and in the report.
    """

    plan: Plan
    table: Path | None
    ran: int
    skipped: int
    errors: dict[str, dict[str, Any]]
    duplicates: int
    complete: bool
    wall_s: float
    engine: str = ""
    workers: int = 0
    report: Path | None = None
    counts: dict[str, int] = field(default_factory=dict)
    stored: int = 0
    damaged: list = field(default_factory=list)
    stale: int = 0
    interrupted: bool = False

    @property
    def rows(self) -> list[dict[str, Any]]:
        """Stored rows of the plan, sorted by scene id, read back from :attr:`table` (every
        row in memory: for tests and small sweeps; a report reads columns instead)."""
        return read_table(self.table) if self.table is not None else []


def make_engine(jobs: int | None = None, scheduler: Any = None) -> Engine:
    """The engine for ``--jobs`` / ``--scheduler``: Dask when a scheduler is given, inline for
    ``jobs == 0``, local processes otherwise (default: every core)."""
    if scheduler is not None:
        return DaskEngine(scheduler)
    if jobs == 0:
        return InlineEngine()
    return LocalEngine(int(jobs) if jobs is not None else max(1, os.cpu_count() or 1))


#: Columns every stored sweep row must have (a record without them is damaged).
ROW_REQUIRED = ("scene_id", "status")


def run_sweep(
    spec: SweepSpec | str | Path,
    out: str | Path,
    *,
    engine: Engine | None = None,
    meshes_dir: str | Path | None = None,
    limit: int | None = None,
    fmt: str = "auto",
    report: bool = True,
    progress: bool = True,
    reuse_stale: bool = False,
    task: Callable[[dict[str, Any]], dict[str, Any]] = evaluate_job,
) -> SweepOutcome:
    """Run a sweep: compute the scenes not yet stored in ``out``, store each as it finishes,
    bring the table up to date and write the report.

    Parameters
    ----------
    spec : SweepSpec or path
    out : path
        Sweep folder: ``scenes/``, ``results.sqlite`` (the store,
        :mod:`toolkit.sweep_store`), ``results.parquet/`` (or ``results.csv``), ``report/``,
        ``sweep.json``, ``errors.json``, ``damaged/``.
    engine : Engine, optional
        Default: local processes on every core (:func:`make_engine`).
    meshes_dir : path, optional
        Folder searched first for relative mesh paths.
    limit : int, optional
        Compute at most this many new scenes, then stop (a partial run; start again to
        continue).
    fmt : {"auto", "parquet", "csv"}
        Table format (auto: Parquet when pyarrow is installed).
    report : bool
        Write the summary report (``out/report/index.html`` and ``report.md``).
    progress : bool
        Progress bar on stderr.
    reuse_stale : bool
        Keep rows stored by other versions of the toolkit or of the result libraries
        (:func:`toolkit.sweep_store.result_versions`) instead of recomputing them; either
        way they are counted in :attr:`SweepOutcome.stale`.
    task : callable
        The task function (default :func:`toolkit.sweep_worker.evaluate_job`; tests inject
        faults through it). Must be importable by the workers.

    Returns
    -------
    SweepOutcome
        Also on Ctrl-C (``interrupted=True``): the engine is stopped, and the table and the
        report of what finished are written.

    Raises
    ------
    FolderBusy
        Another run holds ``out`` (:func:`toolkit.runner.folder_lock`).
    EngineLost
        The engine can no longer run jobs (a Dask scheduler died); raised after the table and
        the report of what finished are written.
    """
    t0 = time.perf_counter()
    if not isinstance(spec, SweepSpec):
        spec = parse_sweep_spec(spec)
    if limit is not None and (not isinstance(limit, int) or isinstance(limit, bool) or limit < 0):
        raise ValueError(f"limit must be an integer >= 0, got {limit!r}")
    engine = engine if engine is not None else make_engine()
    out = Path(out)
    with folder_lock(out, "; wait for it to finish, or sweep into another folder"):
        plan = plan_sweep(spec, out, meshes_dir, engine=engine)
        ids = plan.ids
        wanted = set(ids)
        store = ResultStore(out, required=ROW_REQUIRED)
        try:
            done: set[str] = set()
            stale = 0
            for key, _, current in store.scan():  # no row is parsed: key, status and versions only
                if key in wanted:
                    if current or reuse_stale:
                        done.add(key)
                    stale += not current
            todo = [j for j in plan.jobs if j["id"] not in done]
            skipped = len(plan.jobs) - len(todo)
            if limit is not None:
                todo = todo[:limit]
            write_json(out / "sweep.json", {"spec": str(spec.path), "name": spec.name, "spec_digest": spec.digest,
                                            "scenes": len(plan.jobs), "meshes": [_mesh_summary(m) for m in plan.meshes]})
            errors: dict[str, dict[str, Any]] = {}
            ran = 0
            interrupted = False
            lost: EngineLost | None = None
            bar = progress_bar(len(plan.jobs), skipped, f"sweep {spec.name}", progress)
            err_file = out / "errors.json"
            gen = engine.run(task, todo)
            try:
                for outcome in gen:
                    ran += 1
                    sid = outcome.job["id"]
                    if outcome.row is not None:
                        store.put(outcome.row)
                        errors.pop(sid, None)
                    else:
                        errors[sid] = {**(outcome.error or {}), "attempts": outcome.attempts,
                                       "scene_file": outcome.job["scene_file"]}
                    bar.update(1)
                    if errors:
                        bar.set_postfix(errors=len(errors))
            except KeyboardInterrupt:
                interrupted = True
            except EngineLost as err:
                lost = err
            finally:
                gen.close()
                bar.close()
                if errors:
                    write_json(err_file, errors)
                else:
                    err_file.unlink(missing_ok=True)
            table = sync_table(store, ids, out / "results", fmt, reuse_stale=reuse_stale)  # type: ignore[arg-type]
            counts: dict[str, int] = {}
            stored = 0
            for key, status, current in store.scan():
                if key in wanted and (current or reuse_stale):
                    stored += 1
                    counts[str(status)] = counts.get(str(status), 0) + 1
            result = SweepOutcome(plan, table, ran, skipped, errors, store.duplicates, stored == len(ids),
                                  time.perf_counter() - t0, engine.name, engine.workers, counts=counts, stored=stored,
                                  damaged=list(store.damaged), stale=stale, interrupted=interrupted)
        finally:
            store.close()
        if report and stored:
            from .sweep_report import write_sweep_report

            result.report = write_sweep_report(result, out / "report")
        if lost is not None:
            raise lost
        return result


def _mesh_summary(m: MeshPlan) -> dict[str, Any]:
    return {"label": m.label, "path": m.path, "faces": m.faces, "holes": m.holes, "boundary_edges": m.boundary_edges,
            "points": len(m.selection), "min_distance_mm": m.selection.min_distance_mm,
            "candidates": m.selection.candidates, "skipped": m.selection.skipped, "seconds": m.seconds}


# ----------------------------------------------------------------------------- CLI


#: Exit status of ``touchpatch sweep`` (also in its ``--help`` and docs/sweep.md).
EXIT_COMPLETE = 0
EXIT_SCENE_ERRORS = 1
EXIT_BAD_INPUT = 2
EXIT_INCOMPLETE = 3
EXIT_INTERRUPTED = 130

EXIT_EPILOG = f"""exit status:
  {EXIT_COMPLETE:<4} complete: every scene of the plan is stored and none raised
  {EXIT_SCENE_ERRORS:<4} some scenes raised (listed in OUT/errors.json); they run again on the next start
  {EXIT_BAD_INPUT:<4} bad input (spec, options, meshes, a folder in use) or a lost engine (the Dask
       scheduler died or cannot be reached); every stored scene is kept
  {EXIT_INCOMPLETE:<4} incomplete: --limit stopped the run before every scene was stored
  {EXIT_INTERRUPTED:<4} interrupted (Ctrl-C): the table and the report of what finished are written
A second run of the same command computes only the scenes not yet stored."""


def _cmd_sweep(args: argparse.Namespace) -> int:
    try:
        spec = parse_sweep_spec(args.spec)
        engine = make_engine(args.jobs, args.scheduler)
        out = Path(args.out) if args.out else Path("sweeps") / spec.name
        res = run_sweep(spec, out, engine=engine, limit=args.limit, progress=not args.quiet, meshes_dir=args.meshes,
                        fmt=args.format, report=not args.no_report, reuse_stale=args.reuse_stale)
    except KeyboardInterrupt:  # while planning: run_sweep finalises an interrupt of the scenes itself
        print("interrupted while planning; the finished scenes are stored: run the same command again to continue",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except EngineLost as err:
        print(f"touchpatch sweep: error: {err}; the finished scenes are stored: run the same command again to continue",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    except (SweepSpecError, SceneError, ValueError, OSError, FolderBusy) as err:
        print(f"touchpatch sweep: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for m in res.plan.meshes:
        if len(m.selection) < spec.points["per_mesh"]:
            print(f"note: mesh {m.label}: {len(m.selection)} of {spec.points['per_mesh']} reference points "
                  f"(skipped candidates: {m.selection.skipped})", file=sys.stderr)
    total = len(res.plan.jobs)
    print(f"sweep {spec.name}: {total} scenes ({len(res.plan.meshes)} meshes x points x {len(spec.settings)} settings); "
          f"computed {res.ran}, already stored {res.skipped}, {res.wall_s:.1f} s on {res.engine} ({res.workers} workers)")
    print("status: " + (", ".join(f"{k} {v}" for k, v in sorted(res.counts.items()) if v) or "no scene stored"))
    if res.damaged:
        print(f"{len(res.damaged)} damaged result records were moved aside and run again: "
              + "; ".join(str(d) for d in res.damaged[:3]) + (" ..." if len(res.damaged) > 3 else ""),
              file=sys.stderr)
    if res.stale:
        print(f"{res.stale} stored results came from other versions of the toolkit or its libraries and were "
              f"{'reused (--reuse-stale)' if args.reuse_stale else 'run again'}", file=sys.stderr)
    if res.table:
        print(f"results: {res.table}")
    if res.report:
        print(f"report: {res.report}")
    if res.errors:
        print(f"{len(res.errors)} scenes raised (see {out / 'errors.json'}); they run again on the next start", file=sys.stderr)
    if res.interrupted:
        print(f"interrupted: {res.stored} of {total} scenes stored; run the same command again to continue")
        return EXIT_INTERRUPTED
    if not res.complete:
        print(f"incomplete: {total - res.stored} scenes left; run the same command again to continue")
    if res.errors:
        return EXIT_SCENE_ERRORS
    return EXIT_COMPLETE if res.complete else EXIT_INCOMPLETE


def add_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``touchpatch sweep SPEC.toml [--scheduler ADDR] [--jobs N] [--out DIR] [--meshes DIR]``."""
    p = subparsers.add_parser("sweep", help="validate over meshes x reference points x settings (local or Dask)",
                              description="Validate over meshes x reference points x settings, on local processes or a "
                                          "Dask cluster (docs/sweep.md). Every finished scene is stored at once.",
                              epilog=EXIT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", help="sweep spec (.toml); see docs/sweep.md")
    p.add_argument("--scheduler", metavar="ADDR", default=None, help="Dask scheduler, e.g. tcp://host:8786 (default: local processes)")
    p.add_argument("--jobs", type=int, default=None, metavar="N", help="local worker processes (default: every core; 0 = in this process)")
    p.add_argument("--out", metavar="DIR", default=None, help="sweep folder (default sweeps/<name>); a second run resumes it")
    p.add_argument("--meshes", metavar="DIR", default=None, help=f"folder searched first for relative mesh paths (also ${MESHES_ENV})")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="compute at most N new scenes, then stop")
    p.add_argument("--format", choices=("auto", "parquet", "csv"), default="auto", help="results table format (auto: parquet if pyarrow)")
    p.add_argument("--no-report", action="store_true", help="do not write the summary report")
    p.add_argument("--reuse-stale", action="store_true",
                   help="keep stored results of other toolkit or library versions instead of running them again")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)
    return p
