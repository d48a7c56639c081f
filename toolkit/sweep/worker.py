"""What a sweep worker does with one scene: the :func:`toolkit.scene.run_scene` pipeline on a
cached mesh and ray-casting scene, flattened into one result row.

:class:`WorkerCache` keeps, per worker thread, the meshes it has loaded and the ray-casting
scenes built on them (:class:`~toolkit.sensor_cache.SensorCache`: one per ~50 mm cell, built
at the cell centre from the triangles near it), so a worker pays for loading a mesh and
building its scenes once, not once per task, and the result of a scene does not depend on
what the worker ran before. Its memory is bounded by a budget (default 1 GB per thread,
``$TOUCHPATCH_SCENE_BUDGET_MB`` or a sweep's ``sweep.scene_budget_mb``): the least recently
used scenes, then meshes, are released to stay within it. The cache is thread-local, so a
Dask worker running several threads never shares a sensor between two scenes at once.

:func:`evaluate_job` is the task function of both engines (:mod:`toolkit.execution.engine`). A
scene that fails for a reason of its own (no surface, a curve too short, degenerate sampling)
is a result with ``status = "failed"`` and the exception's name as ``reason``; anything else
(a bug, a missing mesh) raises, is reported and runs again on the next start.

Units: mm and 1/mm (toolkit convention: convex negative); times in wall seconds.
"""

from __future__ import annotations

import os
import socket
import threading
import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..estimate import DegenerateSampling
from ..geometry import as_unit3
from ..mesh import Mesh
from ..sensor_cache import ScenePool, SensorCache, _check_budget
from ..execution.tasks import jsonable
from ..scene import Scene, SceneRun, load_scene_mesh, resolve_mesh_path, run_pipeline, sensor_effects, validate_scene
from ..sensing import SensingError
from ..verdict import judge_estimate


@dataclass(frozen=True)
class FlagRules:
    """When a successful scene is ``flagged`` rather than ``ok`` (each reason named in ``reason``).

    Attributes
    ----------
    max_condition : float
        ``ill_conditioned``: the curvature solve's relative condition number above this.
    umbilic : bool
        ``umbilic``: the estimator reports an umbilic point (directions arbitrary).
    incomplete_curves : bool
        ``incomplete_curves``: a data curve lost samples (misses or reach-limit gaps).
    patch_not_converged : bool
        ``patch_not_converged``: the regularised patch's minimiser did not converge.
    """

    max_condition: float = 1e3
    umbilic: bool = True
    incomplete_curves: bool = True
    patch_not_converged: bool = True


FLAGS = FlagRules()

#: Exceptions that are a scene's own outcome (recorded as ``status = "failed"``).
SCENE_FAILURES: tuple[type[BaseException], ...] = (SensingError, DegenerateSampling)


def mesh_key(mesh_section: dict[str, Any]) -> tuple:
    """Cache key of a scene's ``[mesh]`` section (validated, defaults filled)."""
    m = mesh_section
    return (m["path"], str(m["units"]), float(m["resolution_mm"]), float(m["noise_mm"]), int(m["noise_seed"]))


def mesh_bytes(mesh: Mesh, sensors: SensorCache) -> int:
    """Estimated bytes a loaded mesh holds beside its scenes: its vertex and face arrays, twice
    (an allowance for the copies derived from them: the trimesh view, the truth's crop), the
    per-face arrays and occupancy grid of its sensors, and 8 B per face of transient work."""
    arrays = mesh.vertices.nbytes + mesh.faces.nbytes
    return 2 * arrays + sensors.fixed_bytes + 8 * len(mesh.faces)


class WorkerCache:
    """Meshes and ray-casting scenes of one worker thread (see the module docstring), in
    memory bounded by ``budget_bytes``.

    The scenes of every mesh share one :class:`~toolkit.sensor_cache.ScenePool`, whose budget
    also counts the loaded meshes (:func:`mesh_bytes`): a new scene releases the least
    recently used scenes, and a new mesh drops the least recently used other meshes (with
    their scenes) until both fit. Results do not depend on what was released.

    Parameters
    ----------
    budget_bytes : int, optional
        Default :func:`toolkit.sensor_cache.default_budget_bytes` (``$TOUCHPATCH_SCENE_BUDGET_MB``,
        else 1 GB).
    """

    def __init__(self, budget_bytes: int | None = None) -> None:
        self.meshes: "OrderedDict[tuple, tuple[Mesh, SensorCache]]" = OrderedDict()
        self.loads = 0
        self.pool = ScenePool(budget_bytes, reserved=self.held_mesh_bytes, overflow=self._overflow)

    @property
    def budget_bytes(self) -> int:
        return self.pool.budget_bytes

    @budget_bytes.setter
    def budget_bytes(self, value: int) -> None:
        self.pool.budget_bytes = _check_budget(value)
        self.pool.trim()

    def held_mesh_bytes(self) -> int:
        """Estimated bytes of the loaded meshes (their scenes aside)."""
        return sum(mesh_bytes(m, s) for m, s in self.meshes.values())

    @property
    def live_bytes(self) -> int:
        """Estimated bytes of everything held: meshes and live scenes."""
        return self.held_mesh_bytes() + self.pool.live_bytes

    def mesh(self, scene: Scene, meshes_dir: str | None) -> tuple[Mesh, SensorCache]:
        """The scene's mesh and its sensors, loaded on first use."""
        key = mesh_key(scene["mesh"])
        got = self.meshes.get(key)
        if got is None:
            mesh = load_scene_mesh(scene["mesh"], resolve_mesh_path(scene, meshes_dir))
            got = (mesh, SensorCache(mesh, nthreads=1, pool=self.pool))
            self.meshes[key] = got
            self.loads += 1
            self._drop_meshes(keep=key)
        self.meshes.move_to_end(key)
        return got

    def _overflow(self, sensor: Any) -> None:
        keep = [k for k, (_, c) in self.meshes.items() if sensor is not None and c is sensor.cache]
        self._drop_meshes(keep[0] if keep else None)

    def _drop_meshes(self, keep: tuple | None) -> None:
        """Drop least recently used meshes other than ``keep`` while over the budget."""
        for key in list(self.meshes):
            if self.live_bytes <= self.budget_bytes:
                return
            if key != keep:
                self.meshes.pop(key)[1].clear()

    def clear(self) -> int:
        """Forget every mesh and scene; returns how many meshes were dropped."""
        n = len(self.meshes)
        for _, sensors in self.meshes.values():
            sensors.clear()
        self.meshes.clear()
        return n


_LOCAL = threading.local()
_ALL: "weakref.WeakSet[WorkerCache]" = weakref.WeakSet()


def worker_cache() -> WorkerCache:
    """This thread's :class:`WorkerCache` (created on first use)."""
    c = getattr(_LOCAL, "cache", None)
    if c is None:
        c = _LOCAL.cache = WorkerCache()
        _ALL.add(c)
    return c


def clear_worker_cache() -> int:
    """Forget the meshes and scenes of every thread of this process (benchmarks; call it
    between tasks, not during one). Returns how many meshes were dropped."""
    return sum(c.clear() for c in list(_ALL))


def _truth(t, prefix: str) -> dict[str, Any]:
    if t is None:
        return {f"{prefix}_k1": None, f"{prefix}_k2": None}
    return {f"{prefix}_k1": float(t.k1), f"{prefix}_k2": float(t.k2)}


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(float(np.dot(a, b)), -1.0, 1.0))))


#: The ``reason`` a verdict other than accurate adds to a row's status (see :func:`evaluate_scene`).
VERDICT_REASON = {"flagged": "outside_tolerance", "overconfident": "overconfident", "not measured": "not_measured"}


def _verdict_columns(est, truth) -> dict[str, Any]:
    """The estimate's normal, d1 and normal uncertainty, and its verdict against ``truth``
    (:func:`toolkit.verdict.judge_estimate`; ``"not measured"`` without a truth)."""
    normal_std = float(np.degrees(est.normal_std))
    cols: dict[str, Any] = {f"est_normal_{a}": float(v) for a, v in zip("xyz", est.normal)}
    cols.update({f"est_d1_{a}": float(v) for a, v in zip("xyz", est.d1)}, est_normal_std_deg=normal_std)
    if truth is None:
        return {**cols, "verdict": "not measured", "verdict_why": "no truth at the reference point"}
    v = judge_estimate({"k1": est.k1, "k2": est.k2, "k1_std": est.k1_std, "k2_std": est.k2_std, "normal": est.normal,
                        "d1": est.d1, "umbilic": est.umbilic, "normal_std_deg": normal_std},
                       {"k1": truth.k1, "k2": truth.k2, "normal": truth.normal, "d1": truth.d1})
    return {**cols, "verdict": v.outcome, "verdict_why": v.why}


def evaluate_scene(scene: Scene, meshes_dir: str | None = None, cache: WorkerCache | None = None) -> dict[str, Any]:
    """Run one validated scene (the :func:`toolkit.scene.run_scene` pipeline) on cached data.

    Parameters
    ----------
    scene : Scene
    meshes_dir : str, optional
        Folder searched first for a relative ``mesh.path``.
    cache : WorkerCache, optional
        Default: this thread's (:func:`worker_cache`).

    Returns
    -------
    dict
        One flat row: ``status`` (``ok`` only when no flag is raised and the verdict is
        accurate; ``flagged``; ``wrong`` when the verdict is a FAILURE; ``failed`` when the
        scene raised), ``reason`` (flag names joined by ``;``: :class:`FlagRules`' and
        :data:`VERDICT_REASON`'s, ``wrong``; or the exception name), ``message``; the snapped
        reference point ``ref_{x,y,z}_mm``; ``est_k1, est_k2, est_k1_std, est_k2_std,
        est_umbilic, est_condition``, ``est_normal_{x,y,z}``, ``est_d1_{x,y,z}`` (unit
        vectors), ``est_normal_std_deg`` (the largest curve fit's tangent std, deg: the
        normal's reported uncertainty); ``verdict`` (:func:`toolkit.verdict.judge_estimate`
        against the truth below, ``"not measured"`` without one), ``verdict_why``,
        ``verdict_truth`` (``"exact"`` or ``"libigl"``: what it was judged against); ``exact_k1,
        exact_k2`` (None for scans), ``libigl_k1, libigl_k2``;
        ``truth`` (``"exact"`` or ``"libigl"``), ``true_k1, true_k2``, ``curvature_mm``
        (``max(|k1|, |k2|)`` of the truth), ``anisotropy_mm`` (``|k1 - k2|``), ``err_k1,
        err_k2`` (estimate minus truth), ``err_abs`` (the larger magnitude), ``err_rel``
        (``err_abs / curvature``), ``err_normal_deg``, ``err_sigmas`` (the larger of
        ``|err_k| / est_k_std``); ``libigl_minus_exact_k1/k2``; patch
        and mesh-validation errors (mm); curve counts; ``t_<stage>_s`` wall times
        (``t_load_mesh_s``, ``t_cell_s``: finding or building the cell's ray-casting scene,
        then the pipeline's stages, and ``t_total_s``).
        Curvatures in 1/mm.

    Raises
    ------
    MeshFileError, SceneError
        The mesh cannot be found or read (not a scene outcome: the task is retried later).
    """
    cache = cache if cache is not None else worker_cache()
    run = SceneRun()
    t0 = time.perf_counter()
    mesh, sensors = run.stage("load_mesh", lambda: cache.mesh(scene, meshes_dir))
    ref, sen = scene["reference"], scene["sensor"]
    guess = np.asarray(ref["point"], float) * mesh.mm_per_unit
    row: dict[str, Any] = {"status": "ok", "reason": "", "message": ""}
    # the cell's ray-casting scene: built here when the worker has none for it (the crop of
    # the mesh near the cell; sensor_cache), else found
    sensor = run.stage("cell", lambda: sensors.sensor(guess, as_unit3(ref["approach"], "reference.approach"), sen["standoff_mm"]))
    sensor.effects = sensor_effects(scene)
    sensor.min_points = int(sen["min_points"])
    try:
        run_pipeline(scene, mesh, sensor, run)
    except SCENE_FAILURES as err:
        row.update(status="failed", reason=type(err).__name__, message=str(err))
    p, truth_exact, truth_lg, data_r = run.reference, run.exact, run.libigl, run.traces[: len(scene["sampling"]["azimuths_deg"])]
    if p is not None:
        row.update(ref_x_mm=float(p[0]), ref_y_mm=float(p[1]), ref_z_mm=float(p[2]))
    if data_r:
        row.update(
            data_contacts_min=min(r.n_contacts for r in data_r),
            data_requested=sum(r.n_requested for r in data_r),
            data_misses=sum(r.n_misses for r in data_r),
            data_gaps=sum(r.n_gaps for r in data_r),
        )
    est, plain, reg, val = run.estimate, run.plain, run.regularised, run.validation
    if row["status"] == "failed":
        est = None
    if est is not None:
        data_pts = np.vstack([c.points for c in run.data])
        verify_pts = np.vstack([c.points for c in run.verify]) if run.verify else None
        row.update(
            est_k1=float(est.k1), est_k2=float(est.k2), est_k1_std=float(est.k1_std), est_k2_std=float(est.k2_std),
            est_umbilic=bool(est.umbilic), est_condition=float(est.condition), est_method=est.method,
            plain_tagc=float(plain.tagc), plain_err_data_mm=plain.mean_abs_error(data_pts),
            plain_err_verify_mm=plain.mean_abs_error(verify_pts) if verify_pts is not None else None,
            reg_tagc=float(reg.tagc), reg_err_data_mm=reg.mean_abs_error(data_pts),
            reg_err_verify_mm=reg.mean_abs_error(verify_pts) if verify_pts is not None else None,
            reg_converged=bool(reg.converged),
            mv_error_mm=val.error_data_mm, mv_patch_error_mm=val.error_height_mm,
        )
        flags = []
        if FLAGS.umbilic and est.umbilic:
            flags.append("umbilic")
        if est.condition > FLAGS.max_condition:
            flags.append("ill_conditioned")
        if FLAGS.incomplete_curves and (row["data_misses"] or row["data_gaps"]):
            flags.append("incomplete_curves")
        if FLAGS.patch_not_converged and not reg.converged:
            flags.append("patch_not_converged")
        if flags:
            row.update(status="flagged", reason=";".join(flags))
    row.update(_truth(truth_exact, "exact"))
    row.update(_truth(truth_lg, "libigl"))
    truth = truth_exact if truth_exact is not None else truth_lg
    row["truth"] = None if truth is None else ("exact" if truth_exact is not None else "libigl")
    if truth is not None:
        row.update(true_k1=float(truth.k1), true_k2=float(truth.k2),
                   curvature_mm=max(abs(truth.k1), abs(truth.k2)), anisotropy_mm=abs(truth.k1 - truth.k2))
    if truth_exact is not None and truth_lg is not None:
        row.update(libigl_minus_exact_k1=truth_lg.k1 - truth_exact.k1, libigl_minus_exact_k2=truth_lg.k2 - truth_exact.k2)
    if est is not None:
        row.update(verdict_truth=row["truth"], **_verdict_columns(est, truth))
        if row["truth"] == "libigl":  # a scan: judged against libigl on a crop, not against an exact truth
            row["verdict_why"] = "vs libigl: " + row["verdict_why"]
        if row["verdict"] == "FAILURE":
            row.update(status="wrong", reason=";".join(["wrong", *filter(None, [row["reason"]])]))
        elif row["verdict"] != "accurate":
            row.update(status="flagged", reason=";".join(filter(None, [row["reason"], VERDICT_REASON[row["verdict"]]])))
    if est is not None and truth is not None:
        dk1, dk2 = est.k1 - truth.k1, est.k2 - truth.k2
        err = max(abs(dk1), abs(dk2))
        row.update(err_k1=dk1, err_k2=dk2, err_abs=err, err_rel=err / max(row["curvature_mm"], 1e-300),
                   err_normal_deg=_angle_deg(est.normal, truth.normal),
                   # the error in the estimator's own standard errors: is its uncertainty honest?
                   err_sigmas=max(abs(dk1) / max(est.k1_std, 1e-300), abs(dk2) / max(est.k2_std, 1e-300)))
    run.timing["total"] = time.perf_counter() - t0
    row.update({f"t_{k}_s": v for k, v in run.timing.items()})
    return jsonable(row)


def evaluate_job(job: dict[str, Any]) -> dict[str, Any]:
    """Task function of the sweep engines: one job (see :func:`toolkit.sweep.plan_sweep`) to
    one result row (``job["columns"]`` first, then :func:`evaluate_scene`'s columns, then
    ``worker``).

    Parameters
    ----------
    job : dict
        ``id``, ``scene`` (a scene dict), ``scene_file`` (where it is written, for the
        relative mesh lookup and the report), ``meshes_dir``, ``columns`` (the inputs:
        mesh, point index, setting and its values) and optionally ``scene_budget_mb`` (this
        worker thread's memory budget, :class:`WorkerCache`).
    """
    scene = validate_scene(job["scene"], job["scene_file"])
    if job.get("scene_budget_mb") is not None:
        cache = worker_cache()
        budget = int(float(job["scene_budget_mb"]) * 2**20)
        if cache.budget_bytes != budget:
            cache.budget_bytes = budget
    row = {"scene_id": job["id"], **job["columns"]}
    row.update(evaluate_scene(scene, job.get("meshes_dir")))
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


#: Row columns that vary from run to run (wall times, which process ran it); everything else
#: is a deterministic function of the scene.
def volatile(column: str) -> bool:
    """True for columns that legitimately differ between two runs of the same scene."""
    return column == "worker" or (column.startswith("t_") and column.endswith("_s"))
