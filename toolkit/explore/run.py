"""The exploration loop: touch an object site after site, merge, measure, write the outputs.

:func:`explore` runs one exploration file (:mod:`.spec`) for one or both strategies:

1. the object's mesh and its reachable surface (:func:`~.reach.reachable_surface`), in this
   process, so that bad input (a missing mesh, an approach region from which nothing is
   reachable, a budget too small for three sites) stops with one clear line before any work;
2. one *job* per strategy on an engine of :mod:`toolkit.execution.engine` (this process,
   local processes or a Dask cluster; :func:`explore_many` puts the jobs of many objects on
   one engine, a sweep). A job (:func:`explore_job`) is the loop of :func:`run_strategy`: the
   next site (:func:`~.sites.next_uniform` or :func:`~.sites.next_active`), touched
   (:func:`~.touch.touch_site`, which chooses its sampling planes with
   :func:`~.sites.site_planes`), its row stored at once in the strategy's
   :class:`~toolkit.execution.store.ResultStore` (``OUT/<strategy>/results.sqlite``), until
   the budget is spent; after 3, 4, 6, 8, 12, 16, ... sites (:func:`checkpoints`) and at the
   end the patches are merged (:func:`~.merge.merge_patches`) and measured
   (:func:`~.measure.measure_model`), and that history is stored too;
3. the outputs (:func:`finish`): per strategy the merged mesh and the point clouds
   (:func:`~.export.write_model`, in ``OUT/<strategy>/``), and for the object the interactive
   view (``OUT/view.html``, :func:`~.view.write_view`) and the report (``OUT/report.html``
   with ``numbers.json``, :func:`~.report.write_report`), written also after Ctrl-C (of what
   finished) and after a lost engine.

Resuming
    Every site's row (its :meth:`~.site.SitePatch.to_row`, or a failed site with its reason)
    is committed as the site finishes. A stopped exploration started again reads the rows
    back (exactly: JSON floats read back bit for bit), so the next choice sees the same
    sites as it would have without the stop, and the loop goes on from there: the same
    sites in the same order as one uninterrupted run (the choices and the touches are
    seeded), none touched twice. The store remembers the settings it was made with (every
    section of the file but the budget, the strategy and ``[merge]``); another file on the
    same folder is an error. A larger budget continues a finished exploration; a smaller one
    uses its first sites; other ``[merge]`` settings merge and measure the stored sites again.

Budget
    ``sites = N``: N sites that gave a patch (failed sites are stored with their reason and
    do not count; :data:`MAX_CONSECUTIVE_FAILURES` failures in a row end the loop).
    ``robot_s = T``: sites are touched while the predicted robot seconds spent, plus those of
    the next site (predicted as the mean per site so far), stay within ``T``. A site's
    seconds (:func:`~.touch.touch_site`) include the arm's move from the site touched before;
    the seconds a failed touch took count too where its curves were traced
    (:attr:`~.touch.SiteFailed.robot_s`), in the budget and in every ``robot_s`` reported.

Failures
    A site that fails for a reason of its own (:class:`~.touch.SiteFailed`: no surface, a
    curve too short, degenerate sampling, a patch too uncertain to enter a model) is stored
    as a failed row and the loop goes on; the region around it is not chosen again (see
    Spacing). Fewer than three sites give
    a partial model: the patches alone are measured and written, no surface is merged (so
    no Poisson surface is ever invented over untouched space).

Spacing
    No site is chosen within :data:`SPACING_FRACTION` of the curves' half length of a site
    touched before (a site that close would add little): the candidates given to the choice
    exclude them, whichever strategy chooses.

Lengths in mm, curvatures in 1/mm, robot time in s.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from ..execution.engine import Engine, EngineLost, InlineEngine, LocalEngine
from ..execution.store import ResultStore
from ..execution.tasks import folder_lock, jsonable
from ..mesh import Mesh
from .measure import measure_model, vertex_errors
from .merge import MIN_SITES, MergedModel, MergeError, merge_patches
from .reach import ReachableSurface, reachable_surface
from .site import SitePatch, spent_robot_s
from .sites import NoSiteLeft, next_active, next_uniform
from .spec import ExploreSpec, parse_explore
from .touch import SiteFailed, explore_mesh, touch_site

#: The strategies, in the order they run and are reported.
STRATEGIES = ("uniform", "active")

#: Failed sites in a row that end a strategy's loop (the region cannot be touched).
MAX_CONSECUTIVE_FAILURES = 20

#: Columns every stored row has (a record without them is damaged and runs again).
ROW_REQUIRED = ("key", "kind", "status")

#: No site is chosen within this fraction of the curves' half length of a site touched before
#: (failed or not): its curves would cover little that the other's did not.
SPACING_FRACTION = 0.5

#: Samples of the reachable surface (the candidate sites and the coverage's reference).
REACH_SAMPLES = 4000


class ExploreError(ValueError):
    """An exploration cannot run: its folder holds another exploration, its budget is too
    small, ... (the message names the file and what to do)."""


# ----------------------------------------------------------------------------- schedule


def checkpoints(n: int, every: int | None = None) -> list[int]:
    """Numbers of sites up to ``n`` after which the model is merged and measured (the final
    number of sites is measured besides, whatever it is).

    Parameters
    ----------
    n : int
        The number of sites so far.
    every : int, optional
        Measure after every ``every`` sites from 3 (3, 3 + every, ...); default: 3, 4, 6, 8,
        12, 16, 24, 32, 48, 64, ... (powers of two and one and a half times them).

    Returns
    -------
    list of int
        Increasing, each from :data:`~.merge.MIN_SITES` to ``n``.
    """
    if every is not None:
        if not isinstance(every, int) or isinstance(every, bool) or every < 1:
            raise ValueError(f"every must be an integer >= 1, got {every!r}")
        return list(range(MIN_SITES, n + 1, every))
    out, k = [], 2
    while True:  # 3, 4, 6, 8, 12, 16, 24, ...: powers of two and 1.5 times them
        for m in (k + k // 2, 2 * k):
            if m > n:
                return out
            if m >= MIN_SITES:
                out.append(m)
        k *= 2


def _digest(value: Any) -> str:
    return hashlib.sha1(json.dumps(jsonable(value), sort_keys=True).encode()).hexdigest()[:12]


def spec_digest(spec: ExploreSpec) -> str:
    """Digest of everything in ``spec`` that changes which sites are touched and what they give
    (every section but the budget, the strategy and ``[merge]``): a store made with another
    digest is another exploration."""
    return _digest({"mesh": spec.mesh, "approach": spec.approach, "sensor": spec.sensor, "sampling": spec.sampling,
                    "patch": spec.patch, "estimate": spec.estimate, "truth": spec.truth, "seed": spec.seed,
                    "robot": spec.robot})


def merge_digest(spec: ExploreSpec) -> str:
    """Digest of ``spec.merge``: a measured model is of the merge settings it was made with
    (other settings merge and measure the same sites again)."""
    return _digest(spec.merge)


# ----------------------------------------------------------------------------- budget


@dataclass(frozen=True)
class Budget:
    """What a strategy may spend: ``sites`` (sites that gave a patch) and/or ``robot_s``
    (predicted robot seconds); with both, the first spent ends the loop."""

    sites: int | None = None
    robot_s: float | None = None

    @classmethod
    def of(cls, spec: ExploreSpec, sites: int | None = None) -> "Budget":
        """The spec's budget, or ``sites`` alone when given (``--sites N``).

        Raises
        ------
        ExploreError
            ``sites`` is not an integer >= 3 (a merged model needs three sites).
        """
        if sites is not None:
            if not isinstance(sites, int) or isinstance(sites, bool) or sites < MIN_SITES:
                raise ExploreError(f"--sites {sites!r} is too small: merging a model takes at least {MIN_SITES} sites "
                                   f"(give --sites {MIN_SITES} or more)")
            return cls(sites=sites)
        b = spec.budget
        return cls(sites=None if b.get("sites") is None else int(b["sites"]),
                   robot_s=None if b.get("robot_s") is None else float(b["robot_s"]))

    def label(self) -> str:
        """``"50 sites"``, ``"120 robot s"`` or both."""
        parts = ([f"{self.sites} sites"] if self.sites is not None else []) + (
            [f"{self.robot_s:g} robot s"] if self.robot_s is not None else [])
        return " or ".join(parts)

    def left(self, n_ok: int, robot_s: float) -> bool:
        """Whether another site may be touched after ``n_ok`` sites costing ``robot_s``
        (robot seconds: the next site is predicted to cost the mean of those so far)."""
        if self.sites is not None and n_ok >= self.sites:
            return False
        if self.robot_s is not None:
            mean = robot_s / n_ok if n_ok else 0.0
            return robot_s + mean <= self.robot_s
        return True

    def spent(self, n_ok: int, robot_s: float) -> bool:
        """Whether the budget is used up (as opposed to the loop ending for another reason)."""
        return not self.left(n_ok, robot_s)


# ----------------------------------------------------------------------------- rows


def site_key(order: int) -> str:
    """Store key of the site touched ``order``-th (0-based)."""
    return f"site-{order:04d}"


def history_key(n_sites: int, merge: str) -> str:
    """Store key of the model measured after ``n_sites`` sites with the merge settings of
    digest ``merge`` (:func:`merge_digest`)."""
    return f"after-{n_sites:04d}-{merge}"


def measured_entries(rows: "Rows", spec: ExploreSpec) -> dict[int, dict[str, Any]]:
    """Number of sites -> the stored model measurement of those sites with ``spec``'s merge
    settings."""
    want = merge_digest(spec)
    return {int(r["n_sites"]): r for r in rows.of_kind("history") if r.get("merge_digest") == want}


def history_row(n: int, spec: ExploreSpec, entry: dict[str, Any]) -> dict[str, Any]:
    """The stored row of a model measurement."""
    d = merge_digest(spec)
    return {"key": history_key(n, d), "kind": "history", "status": "ok", "merge_digest": d, **entry}


class Rows:
    """Where a strategy's rows go: a :class:`ResultStore` (the command's folders), or memory
    only (``store=None``: the reproduce study's tasks, whose whole result is stored)."""

    def __init__(self, store: ResultStore | None = None) -> None:
        self.store = store
        self._mem: dict[str, dict[str, Any]] = {}
        if store is not None:
            for _, key, _, row in store.records(reuse_stale=False):
                self._mem[key] = row

    def put(self, row: dict[str, Any]) -> None:
        row = jsonable(row)
        if self.store is not None:
            self.store.put(row, row["key"])
        self._mem[row["key"]] = row

    def of_kind(self, kind: str) -> list[dict[str, Any]]:
        return sorted((r for r in self._mem.values() if r.get("kind") == kind), key=lambda r: r["key"])


def open_store(folder: Path, spec: ExploreSpec, strategy: str) -> ResultStore:
    """The store of one strategy's rows in ``folder`` (created), checked to be of ``spec``.

    Raises
    ------
    ExploreError
        The folder holds the rows of another exploration (other settings or another strategy).
    """
    store = ResultStore(folder, id_column="key", required=ROW_REQUIRED)
    want = {"digest": spec_digest(spec), "strategy": strategy}
    have = store.meta("explore")
    if have is None:
        store.set_meta("explore", {**want, "spec": str(spec.path)})
    elif {k: have.get(k) for k in want} != want:
        store.close()
        raise ExploreError(f"{folder} holds an exploration made with other settings ({have.get('spec')}, strategy "
                           f"{have.get('strategy')}); explore into another folder (--out) or remove it")
    return store


# ----------------------------------------------------------------------------- the loop


@dataclass
class StrategyRun:
    """What one strategy's loop has: its sites, failures and history.

    Attributes
    ----------
    strategy : str
    sites : list of SitePatch
        The sites that gave a patch, in touch order.
    failed : list of dict
        Failed sites: ``order``, ``point``, ``reason``, ``type``.
    history : list of dict
        :meth:`ModelErrors.to_dict` after each checkpoint's number of sites, in order, with
        ``n_failed``, ``merge_s``, ``measure_s`` and ``merge_error`` (None, or why no surface
        was merged).
    stop : str
        Why the loop ended: ``"budget"`` (spent), ``"no candidates"``, ``"failures"``,
        ``"interrupted"`` or ``"not run"``.
    touched_now : int
        Sites touched by this call (the others were read back from the store).
    wall_s : float
        Wall time of the loop, s.
    model : MergedModel or None
        The model of the sites as the loop ended, when it merged it (not in :meth:`summary`).
    """

    strategy: str
    sites: list[SitePatch] = field(default_factory=list)
    failed: list[dict[str, Any]] = field(default_factory=list)
    history: list[dict[str, Any]] = field(default_factory=list)
    stop: str = "not run"
    touched_now: int = 0
    wall_s: float = 0.0
    model: MergedModel | None = field(default=None, repr=False)

    @property
    def robot_s(self) -> float | None:
        """Predicted robot seconds of the sites and the failed touches (None without a robot-time model)."""
        return spent_robot_s(self.sites, self.failed)

    def summary(self) -> dict[str, Any]:
        """A JSON-ready summary (no site geometry)."""
        return {"strategy": self.strategy, "n_sites": len(self.sites), "n_failed": len(self.failed),
                "robot_s": self.robot_s, "stop": self.stop, "touched_now": self.touched_now, "wall_s": self.wall_s,
                "history": self.history, "failed": self.failed}


def merge_model(spec: ExploreSpec, sites: Sequence[SitePatch]) -> tuple[MergedModel | None, str | None]:
    """The merged model of ``sites`` with the spec's ``[merge]`` settings, or ``(None, why)``
    when there is none (fewer than three sites, nothing left after trimming)."""
    m = spec.merge
    try:
        return merge_patches(sites, spacing_mm=m["spacing_mm"], poisson_depth=m["poisson_depth"],
                             density_quantile=m["density_quantile"], max_gap_mm=m["max_gap_mm"]), None
    except MergeError as err:
        return None, str(err)


def replay(rows: "Rows", budget: Budget) -> Iterator[dict[str, Any]]:
    """The stored site rows in touch order, as far as ``budget`` goes (a smaller budget than
    the one they were touched with: the first sites) and up to the first missing one (a
    damaged record the store moved aside: the sites from there are touched again, the same
    ones, as the choices are deterministic)."""
    n_ok, robot = 0, 0.0
    for order, r in enumerate(rows.of_kind("site")):
        if int(r["order"]) != order:  # a record moved aside (damaged): from there on touched again
            return
        if not budget.left(n_ok, robot):
            return
        if r["status"] == "ok":
            n_ok += 1
        robot += (r["site"] if r["status"] == "ok" else r).get("robot_s") or 0.0
        yield r


def measure_entry(spec: ExploreSpec, mesh: Mesh, reach: ReachableSurface, sites: Sequence[SitePatch],
                  failed: Sequence[Mapping[str, Any]] = ()) -> tuple[dict[str, Any], MergedModel | None]:
    """Merge ``sites`` and measure the model: the history entry and the model (None with
    fewer than three sites or when merging fails: then the patches alone are measured and
    ``merge_error`` says why). ``failed``: the rows of the sites that failed before the
    last of ``sites`` (their count is ``n_failed``, their robot seconds in ``robot_s``)."""
    m = spec.merge
    t0 = time.perf_counter()
    model, why = merge_model(spec, sites)
    t1 = time.perf_counter()
    errors = measure_model(model, sites, mesh, reach, m["covered_within_mm"], spacing_mm=m["spacing_mm"],
                           seed=spec.seed, failed=failed)
    t2 = time.perf_counter()
    entry = {**errors.to_dict(), "n_failed": len(failed), "merge_s": t1 - t0, "measure_s": t2 - t1, "merge_error": why}
    return jsonable(entry), model


def _failed(row: dict[str, Any]) -> dict[str, Any]:
    return {k: row.get(k) for k in ("order", "point", "reason", "type", "message", "robot_s")}


def run_strategy(
    spec: ExploreSpec,
    strategy: str,
    mesh: Mesh,
    reach: ReachableSurface,
    rows: Rows,
    budget: Budget,
    *,
    every: int | None = None,
    note: Callable[[str], None] | None = None,
) -> StrategyRun:
    """One strategy's loop on a loaded mesh (see the module docstring).

    Parameters
    ----------
    spec : ExploreSpec
    strategy : {"uniform", "active"}
    mesh : Mesh
    reach : ReachableSurface
        The candidate sites.
    rows : Rows
        Where the rows go; the rows already there are the sites touched before (resume).
    budget : Budget
    every : int, optional
        Measure the model after every ``every`` sites (default :func:`checkpoints`' schedule).
        The final number of sites is always measured.
    note : callable, optional
        Receives one line per measured model (progress).

    Returns
    -------
    StrategyRun
        A ``KeyboardInterrupt`` propagates instead; every finished site and measured model is
        already stored.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    t0 = time.perf_counter()
    run = StrategyRun(strategy)
    exclude = SPACING_FRACTION * float(spec.sampling["half_length_mm"])
    used = np.zeros(len(reach.points), bool)
    failed_points: list[np.ndarray] = []
    robot = 0.0
    streak = 0
    last: np.ndarray | None = None  # where the arm was: the site touched last (failed or not)

    def near(point: np.ndarray) -> np.ndarray:
        return np.linalg.norm(reach.points - point, axis=1) < exclude

    def fail(row: dict[str, Any]) -> None:
        nonlocal robot, streak, last
        run.failed.append(_failed(row))
        robot += row.get("robot_s") or 0.0
        point = last = np.asarray(row["point"], float)
        failed_points.append(point)
        used[near(point)] = True
        streak += 1

    def succeed(site: SitePatch, point: np.ndarray) -> None:
        nonlocal robot, streak, last
        last = point
        run.sites.append(site)
        robot += site.robot_s or 0.0
        used[near(point)] = True
        streak = 0

    for r in replay(rows, budget):  # what earlier runs touched, in order
        used[int(r["index"])] = True
        if r["status"] == "ok":
            succeed(SitePatch.from_row(r["site"]), np.asarray(r["point"], float))
        else:
            fail(r)
    order = len(run.sites) + len(run.failed)
    measured = measured_entries(rows, spec)

    def measure(n: int) -> None:
        if n not in measured:  # the first n sites: the same entry whenever it is measured
            last = run.sites[n - 1].order
            entry, model = measure_entry(spec, mesh, reach, run.sites[:n], [f for f in run.failed if f["order"] < last])
            rows.put(history_row(n, spec, entry))
            measured[n] = entry
            run.model = model  # the latest: the final one once the loop ends
        run.history.append(measured[n])
        if note is not None:
            note(_history_line(spec, strategy, measured[n]))

    for k in checkpoints(len(run.sites), every):  # those of earlier runs (and any a stop skipped)
        measure(k)
    run.stop = "budget"
    while budget.left(len(run.sites), robot):
        if streak >= MAX_CONSECUTIVE_FAILURES:
            run.stop = "failures"
            break
        touched = np.array([s.point for s in run.sites] + failed_points, float).reshape(-1, 3)
        try:
            if strategy == "uniform":
                idx = int(next_uniform(reach, touched, ~used))
            else:
                idx = int(next_active(reach, run.sites, ~used, np.array(failed_points, float).reshape(-1, 3)))
        except NoSiteLeft:
            run.stop = "no candidates"
            break
        if used[idx]:
            raise RuntimeError(f"the {strategy} choice returned sample {idx}, which is not a candidate")
        used[idx] = True
        point, approach = reach.points[idx], reach.approaches[idx]
        row: dict[str, Any] = {"key": site_key(order), "kind": "site", "order": order, "index": idx,
                               "point": point, "approach": approach}
        try:
            site = touch_site(mesh, None, spec, point, approach, site_id=f"{strategy}-{order:04d}", order=order,
                              strategy=strategy, normal_guess=reach.normals[idx], nthreads=1, from_point=last)
        except SiteFailed as err:
            row.update(status="failed", reason=err.reason, type=type(err).__name__, message=str(err),
                       robot_s=err.robot_s)
            rows.put(row)
            fail(row)
        else:
            rows.put({**row, "status": "ok", "site": site.to_row()})
            succeed(site, point)
            n = len(run.sites)
            if n in checkpoints(n, every):
                measure(n)
        order += 1
        run.touched_now += 1
    n = len(run.sites)
    if n and not (run.history and run.history[-1]["n_sites"] == n):
        measure(n)  # the final model (also with fewer than three sites: the patches alone)
    run.wall_s = time.perf_counter() - t0
    return run


def _history_line(spec: ExploreSpec, strategy: str, e: dict[str, Any]) -> str:
    def mm(v: Any) -> str:
        return "-" if v is None else f"{v:.3f} mm"

    robot = "" if e.get("robot_s") is None else f", {e['robot_s']:.0f} robot s"
    return (f"{spec.name} {strategy}: {e['n_sites']} sites{robot}, coverage {100 * e['coverage']:.1f} %, "
            f"chamfer {mm(e.get('chamfer_mm'))}, hausdorff {mm(e.get('hausdorff_mm'))}")


# ----------------------------------------------------------------------------- jobs


def load_mesh(spec: ExploreSpec, meshes_dir: str | Path | None = None) -> Mesh:
    """The exploration's mesh, mm (:func:`~.touch.explore_mesh`: ``builtin:NAME``, or a file
    looked up as ``touchpatch run`` looks up a scene's).

    Raises
    ------
    toolkit.mesh.MeshFileError
        Not found (every place tried is named) or unreadable.
    """
    return explore_mesh(spec, meshes_dir)[0]


def explore_job(job: dict[str, Any]) -> dict[str, Any]:
    """The engine task of one (object, strategy): its loop, its rows stored in
    ``job["folder"]`` as they finish; returns :meth:`StrategyRun.summary` with ``id``.

    ``job`` holds ``id``, ``spec`` (the :class:`~.spec.ExploreSpec`, or its file's path),
    ``strategy``, ``folder`` (absolute: on a Dask cluster the workers need it, and the meshes,
    at the same path), ``meshes_dir``, ``sites`` (a ``--sites`` override or None), ``every``
    and ``progress`` (one line per measured model on stderr).
    """
    spec = job["spec"] if isinstance(job["spec"], ExploreSpec) else parse_explore(job["spec"])
    budget = Budget.of(spec, job.get("sites"))
    mesh = load_mesh(spec, job.get("meshes_dir"))
    reach = reachable_surface(mesh, spec, n_samples=REACH_SAMPLES, seed=spec.seed)
    note = (lambda line: print(line, file=sys.stderr, flush=True)) if job.get("progress") else None
    store = open_store(Path(job["folder"]), spec, job["strategy"])
    try:
        run = run_strategy(spec, job["strategy"], mesh, reach, Rows(store), budget, every=job.get("every"), note=note)
        store.set_meta("stop", run.stop)
    finally:
        store.close()
    model, verr, files = write_outputs(spec, mesh, run, Path(job["folder"]))
    return {"id": job["id"], **run.summary(), "model": model, "vertex_error": verr, "files": files}


def write_outputs(spec: ExploreSpec, mesh: Mesh, run: StrategyRun,
                  folder: Path) -> tuple[MergedModel | None, np.ndarray | None, dict[str, str]]:
    """The final model of a strategy's loop (merged again unless the loop's last measurement
    left it), its vertices' distances to the mesh, and its files in ``folder``
    (:func:`~.export.write_model`; none without sites)."""
    from .export import write_model

    if not run.sites:
        return None, None, {}
    model = run.model if run.model is not None and run.model.n_sites == len(run.sites) else merge_model(spec, run.sites)[0]
    verr = vertex_errors(model, mesh) if model is not None else None
    files = write_model(folder, model, run.sites, vertex_error=verr)
    return model, verr, {k: str(v) for k, v in files.items()}


# ----------------------------------------------------------------------------- outcome


@dataclass
class ExploreOutcome:
    """What :func:`explore` did for one exploration file.

    Attributes
    ----------
    spec : ExploreSpec
    out : Path
        The exploration's folder.
    runs : dict of str to StrategyRun
        Per strategy run (or read back), its sites and history.
    errors : dict of str to dict
        Per strategy whose job raised, the error record (its finished sites are stored; it
        runs again on the next start).
    files : dict of str to Path
        What was written: ``report``, ``view``, ``numbers`` and per strategy
        ``<strategy>.merged_ply``, ... (:func:`~.export.write_model`).
    interrupted : bool
        Stopped by Ctrl-C: the outputs are of what finished.
    partial : bool
        Some strategy has fewer than three sites: its model is the patches alone.
    reach_samples : int
        Samples of the reachable surface.
    mesh_info : dict
        ``faces``, ``boundary_edges`` (a mesh with holes has some), ``mm_per_unit``.
    wall_s : float
    budget : Budget
    mesh : Mesh
        The object's mesh, mm.
    jobs : dict of str to dict
        Per strategy whose loop finished in this call, what its job returned
        (:func:`explore_job`: ``touched_now``, ``wall_s``, ``stop``, the final ``model``, ...).
    timing : dict of str to float
        Wall seconds of ``prepare`` (checking the input of every object), ``jobs`` (the
        engine running every loop) and ``finish`` (this object's outputs).
    comparison : dict or None
        With both strategies, the sites each needs to reach the uniform strategy's final
        coverage and Chamfer distance together (:func:`toolkit.explore.compare.sites_to_reach`).
    models : dict of str to MergedModel or None
        Per strategy, the final merged model (None: a partial model, the patches alone).
    """

    spec: ExploreSpec
    out: Path
    runs: dict[str, StrategyRun] = field(default_factory=dict)
    errors: dict[str, dict[str, Any]] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    interrupted: bool = False
    partial: bool = False
    reach_samples: int = 0
    mesh_info: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    budget: Budget | None = None
    comparison: dict[str, Any] | None = None
    jobs: dict[str, dict[str, Any]] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)
    mesh: Mesh | None = field(default=None, repr=False)
    models: dict[str, MergedModel | None] = field(default_factory=dict, repr=False)

    @property
    def complete(self) -> bool:
        """Every strategy spent its budget, none raised, nothing interrupted, no partial model."""
        return (not self.interrupted and not self.errors and not self.partial and bool(self.runs)
                and all(r.stop == "budget" for r in self.runs.values()))


@dataclass
class _Prepared:
    spec: ExploreSpec
    out: Path
    strategies: tuple[str, ...]
    budget: Budget
    mesh: Mesh
    reach: ReachableSurface


def _strategies(spec: ExploreSpec, strategy: str | None) -> tuple[str, ...]:
    s = strategy or spec.strategy
    if s == "both":
        return STRATEGIES
    if s not in STRATEGIES:
        raise ExploreError(f"strategy must be 'uniform', 'active' or 'both', got {s!r}")
    return (s,)


def prepare(spec: ExploreSpec | str | Path, out: str | Path, *, meshes_dir: str | Path | None = None,
            strategy: str | None = None, sites: int | None = None) -> _Prepared:
    """Check one exploration before any work: the file, the budget, the mesh and its reachable
    surface (raises their one-line errors: :class:`~.spec.ExploreSpecError`,
    :class:`ExploreError`, :class:`~toolkit.mesh.MeshFileError`,
    :class:`~.reach.NothingReachable`)."""
    if not isinstance(spec, ExploreSpec):
        spec = parse_explore(spec)
    if str(spec.path) != "<explore>":  # workers elsewhere look a relative mesh up beside the file
        spec = dataclasses.replace(spec, path=Path(spec.path).resolve())
    budget = Budget.of(spec, sites)
    mesh = load_mesh(spec, meshes_dir)
    reach = reachable_surface(mesh, spec, n_samples=REACH_SAMPLES, seed=spec.seed)
    return _Prepared(spec, Path(out), _strategies(spec, strategy), budget, mesh, reach)


def explore(
    spec: ExploreSpec | str | Path,
    out: str | Path,
    *,
    meshes_dir: str | Path | None = None,
    strategy: str | None = None,
    engine: Engine | None = None,
    progress: bool = True,
    sites: int | None = None,
    every: int | None = None,
) -> ExploreOutcome:
    """Explore one object (see the module docstring) and write its outputs into ``out``.

    Parameters
    ----------
    spec : ExploreSpec or path
        The exploration file (:mod:`.spec`).
    out : path
        The exploration's folder: ``uniform/`` and ``active/`` (each the strategy's store
        ``results.sqlite`` and its model ``merged.ply``, ``merged.obj``, ``patches.ply``,
        ``curves.ply``), ``report.html``, ``numbers.json``, ``view.html``. A second run resumes.
    meshes_dir : path, optional
        Folder searched first for a relative mesh path.
    strategy : {"uniform", "active", "both"}, optional
        Default: the file's.
    engine : Engine, optional
        Where the strategies' loops run (one job each); default: this process for one
        strategy, two local processes for both.
    progress : bool
        One line on stderr per measured model.
    sites : int, optional
        Budget of this many sites instead of the file's.
    every : int, optional
        Measure the model after every ``every`` sites (default: :func:`checkpoints`).

    Returns
    -------
    ExploreOutcome
        Also after Ctrl-C (``interrupted``): the outputs are of what finished.

    Raises
    ------
    ExploreSpecError, ExploreError, MeshFileError, NothingReachable
        Bad input, before any site is touched.
    FolderBusy
        Another run holds ``out``.
    EngineLost
        The Dask scheduler was lost (after the outputs of what finished are written).
    """
    return explore_many([spec], [out], meshes_dir=meshes_dir, strategy=strategy, engine=engine, progress=progress,
                        sites=sites, every=every)[0]


def default_engine(n_jobs: int) -> Engine:
    """This process for one job, else local processes, one per job up to two (the target
    machine's cores)."""
    return InlineEngine() if n_jobs <= 1 else LocalEngine(min(n_jobs, 2))


def explore_many(
    specs: Sequence[ExploreSpec | str | Path],
    outs: Sequence[str | Path],
    *,
    meshes_dir: str | Path | None = None,
    strategy: str | None = None,
    engine: Engine | None = None,
    progress: bool = True,
    sites: int | None = None,
    every: int | None = None,
    task: Callable[[dict[str, Any]], dict[str, Any]] = explore_job,
) -> list[ExploreOutcome]:
    """Explore several objects as one sweep: one job per object and strategy on ``engine``
    (see :func:`explore`, whose arguments these are, per object; ``task`` is the job
    function, tests inject faults through it)."""
    if len(specs) != len(outs):
        raise ValueError(f"{len(specs)} exploration files but {len(outs)} output folders")
    t0 = time.perf_counter()
    prepared = [prepare(s, o, meshes_dir=meshes_dir, strategy=strategy, sites=sites) for s, o in zip(specs, outs)]
    t_prepared = time.perf_counter()
    folders = [p.out.resolve() for p in prepared]
    if len(set(folders)) != len(folders):
        raise ExploreError("two exploration files would write into the same folder; give them different names or --out")
    results = [ExploreOutcome(p.spec, p.out, budget=p.budget, reach_samples=len(p.reach.points), mesh=p.mesh)
               for p in prepared]
    jobs = []
    for i, p in enumerate(prepared):
        for s in p.strategies:
            jobs.append({"id": f"{i}.{s}", "spec": p.spec, "strategy": s,
                         "folder": str(folders[i] / s), "meshes_dir": None if meshes_dir is None else str(Path(meshes_dir).resolve()),
                         "sites": sites, "every": every, "progress": progress})
    with contextlib.ExitStack() as locks:
        for f in folders:
            locks.enter_context(folder_lock(f, "; wait for it to finish, or explore into another folder (--out)"))
        for i, p in enumerate(prepared):  # another exploration in a folder: an error before any work
            for s in p.strategies:
                open_store(folders[i] / s, p.spec, s).close()
        engine = engine if engine is not None else default_engine(len(jobs))
        interrupted = False
        lost: EngineLost | None = None
        gen = engine.run(task, jobs)
        t_jobs = time.perf_counter()
        try:
            for outcome in gen:
                i, s = outcome.job["id"].split(".")
                if outcome.error is not None:
                    results[int(i)].errors[s] = {**outcome.error, "attempts": outcome.attempts}
                else:
                    results[int(i)].jobs[s] = outcome.row
        except KeyboardInterrupt:
            interrupted = True
            if progress:
                print("interrupted: writing the report of what finished (Ctrl-C again to skip it; every finished site "
                      "is stored)", file=sys.stderr, flush=True)
        except EngineLost as err:
            lost = err
        finally:
            gen.close()
        t_ran = time.perf_counter()
        for p, res in zip(prepared, results):
            res.interrupted = interrupted
            res.timing.update(prepare=t_prepared - t0, jobs=t_ran - t_jobs)
            t = time.perf_counter()
            try:
                finish(p, res, every)
            except KeyboardInterrupt:  # a second Ctrl-C while writing: what is written stands
                res.interrupted = True
                interrupted = True
                break
            res.timing["finish"] = time.perf_counter() - t
            res.wall_s = time.perf_counter() - t0
    if lost is not None:
        raise lost
    return results


# ----------------------------------------------------------------------------- outputs


def _error_record(err: Exception, what: str) -> dict[str, Any]:
    return {"type": type(err).__name__, "message": f"{what}: {err}", "traceback": traceback.format_exc(limit=8)}


def read_strategy(p: _Prepared, res: ExploreOutcome, strategy: str, every: int | None, *,
                  merge: bool = True) -> tuple[StrategyRun, MergedModel | None]:
    """One strategy's sites and history read back from its store, the final model measured
    when its loop was stopped before it did (and stored), and the final merged model (None
    without ``merge``, when the final model was measured already)."""
    spec = p.spec
    store = open_store(p.out / strategy, spec, strategy)
    try:
        rows = Rows(store)
        run = StrategyRun(strategy)
        for r in replay(rows, p.budget):
            if r["status"] == "ok":
                run.sites.append(SitePatch.from_row(r["site"]))
            else:
                run.failed.append(_failed(r))
        n = len(run.sites)
        measured = measured_entries(rows, spec)
        run.history = [measured[k] for k in checkpoints(n, every) if k in measured]
        run.stop = _stop_reason(run, p.budget, res, strategy, store.meta("stop"))
        res.runs[strategy] = run  # kept should the measuring below raise
        model = None
        if n and n in measured:
            model = merge_model(spec, run.sites)[0] if merge else None
        elif n:  # stopped before its loop measured the last sites
            entry, model = measure_entry(spec, p.mesh, p.reach, run.sites, run.failed)
            rows.put(history_row(n, spec, entry))
            measured[n] = entry
        if n and not (run.history and run.history[-1]["n_sites"] == n):
            run.history.append(measured[n])
    finally:
        store.close()
    return run, model


def finish(p: _Prepared, res: ExploreOutcome, every: int | None = None) -> None:
    """Read every strategy's rows back (:func:`read_strategy`) and write the outputs (see the
    module docstring), listed in ``res.files``. A step that raises is recorded in
    ``res.errors`` (``"<strategy>"``, ``"view"``, ``"report"``) and the others go on."""
    from .compare import sites_to_reach
    from .report import write_report
    from .view import write_view

    spec, out = p.spec, p.out
    res.mesh_info = mesh_info(p.mesh)
    verrs: dict[str, np.ndarray | None] = {}
    for s in p.strategies:
        try:
            job = res.jobs.get(s)
            if job is not None:  # its loop finished: its sites and history, and its model as the job left it
                run, _ = read_strategy(p, res, s, every, merge=False)
                run.touched_now, run.wall_s = int(job["touched_now"]), float(job["wall_s"])
                model, verrs[s] = job["model"], job["vertex_error"]
                res.files.update({f"{s}.{k}": Path(v) for k, v in job["files"].items()})
            else:  # stopped (or raised) before: read back and measured here
                run, model = read_strategy(p, res, s, every)
                run.model = model
                model, verrs[s], files = write_outputs(spec, p.mesh, run, out / s)
                res.files.update({f"{s}.{k}": Path(v) for k, v in files.items()})
            res.runs[s], res.models[s] = run, model
        except Exception as err:  # recorded and reported (exit status 1); the sites stay stored
            res.errors.setdefault(s, _error_record(err, f"reading back and writing the {s} model"))
            res.runs.setdefault(s, StrategyRun(s, stop="error"))
    res.partial = any(len(r.sites) < MIN_SITES for r in res.runs.values())
    shown = next((s for s in ("active", "uniform") if s in res.models and res.runs[s].sites), None)
    if shown is None:
        return
    model, verr, sites = res.models[shown], verrs[shown], res.runs[shown].sites
    histories = {s: r.history for s, r in res.runs.items() if r.history}
    res.comparison = sites_to_reach(histories) if len(histories) > 1 else None
    try:
        res.files["view"] = Path(write_view(out / "view.html", p.mesh, model, sites, verr))
    except Exception as err:
        res.errors["view"] = _error_record(err, "writing the interactive view")
    numbers = {
        "spec": str(spec.path), "name": spec.name, "budget": p.budget.label(), "shown": shown,
        "reach_samples": len(p.reach.points), "reach_area_mm2": float(p.reach.total_area_mm2),
        "reach_skipped": dict(p.reach.skipped), "mesh": res.mesh_info, "interrupted": res.interrupted,
        "partial": res.partial, "errors": res.errors, "strategies": {s: r.summary() for s, r in res.runs.items()},
        "comparison": res.comparison,
        "settings": {"sampling": spec.sampling, "sensor": spec.sensor, "patch": spec.patch, "estimate": spec.estimate,
                     "merge": spec.merge, "approach": spec.approach, "robot": spec.robot, "seed": spec.seed,
                     "spacing_fraction": SPACING_FRACTION},
    }
    files = {k.partition(".")[2]: v for k, v in res.files.items() if k.startswith(shown + ".")}
    # how the run ended, on top of the report when not normally
    ended = [f"{key}: {e.get('message') or e.get('type')}" for key, e in res.errors.items()]
    if res.interrupted:
        stored = sum(len(r.sites) for r in res.runs.values())
        ended.insert(0, f"interrupted: {stored} sites stored, run the same command again to continue")
    try:
        res.files["report"] = Path(write_report(out, spec_name=spec.name, mesh=p.mesh, history=histories, model=model,
                                                sites=sites, vertex_error=verr, numbers=jsonable(numbers),
                                                view=res.files.get("view"), files=files, state="; ".join(ended),
                                                failed={s: r.failed for s, r in res.runs.items()}))
        res.files["numbers"] = out / "numbers.json"
    except Exception as err:
        res.errors["report"] = _error_record(err, "writing the report")


def _stop_reason(run: StrategyRun, budget: Budget, res: ExploreOutcome, strategy: str, recorded: str | None) -> str:
    """Why a strategy's loop ended, as far as its stored rows tell: ``"error"`` (its job
    raised), ``"budget"`` (spent), ``"interrupted"``, or the reason its job recorded when it
    ended early (``"no candidates"``, ``"failures"``)."""
    if strategy in res.errors:
        return "error"
    if budget.spent(len(run.sites), run.robot_s or 0.0):
        return "budget"
    if res.interrupted:
        return "interrupted"
    return recorded or "not run"


def mesh_info(mesh: Mesh) -> dict[str, Any]:
    """``faces``, ``holes``, ``boundary_edges`` (from the mesh's load report; None when it has
    none) and ``mm_per_unit`` of ``mesh``."""
    rep = mesh.report
    return {"faces": int(len(mesh.faces)), "holes": None if rep is None else int(rep.holes),
            "boundary_edges": None if rep is None else int(rep.boundary_edges), "mm_per_unit": float(mesh.mm_per_unit)}
