"""The plan of a sweep: reference points chosen on each mesh (on an engine, one job per
mesh, and stored per mesh so a second start reads them back), and the spec expanded into
jobs, one per scene, each validated, written out as a scene file (``<out>/scenes/<id>.toml``:
re-run any one alone with ``touchpatch run``) and keyed by a deterministic id (a digest of
the scene).

Noise seeds: every scene of one reference point gets the same ``sensor.seed`` (the base seed
plus the point's index in the sweep), so settings are compared on common random numbers.
Units: mm and 1/mm, except ``reference.point`` in the scene files (mesh units).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..execution.engine import Engine, Outcome
from ..execution.tasks import write_json
from ..mesh import BUILTIN_PREFIX, MeshFileError
from ..sampling_points import CurveCheck, PointSelection, select_reference_points
from ..scene import SceneError, load_scene_mesh, resolve_mesh_path, scene_toml, validate_scene
from .spec import MeshEntry, SweepSpec, SweepSpecError, _scene_dict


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
    mesh = load_scene_mesh(job["mesh"], job["where"])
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
        Where the points are chosen (:mod:`toolkit.execution.engine`); default in this process.

    Returns
    -------
    Plan
        Jobs in order mesh, point, setting; each ``{"id", "scene", "scene_file",
        "meshes_dir", "columns"}`` and, when the spec sets it, ``"scene_budget_mb"`` (see
        :func:`toolkit.sweep.worker.evaluate_job`).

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


