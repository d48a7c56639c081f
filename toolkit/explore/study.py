"""The exploration section of ``touchpatch reproduce``: one built-in object explored by both
strategies, the errors against the number of sites (the figure) and the final numbers (the
table).

Two tasks of :mod:`toolkit.execution.tasks` (one per strategy, :func:`explore_task`), each the
loop of :func:`toolkit.explore.run.run_strategy` on the exploration of :func:`reproduce_explore`
with its rows kept in memory (the task's whole result is stored by the study runner), and
:func:`build_explore` turning their results into the report's section. Each task re-runs from
its exploration file (``explore/<key>.toml`` in the report folder, written by
:func:`explore_toml`): ``touchpatch explore explore/<key>.toml`` touches the same sites and
measures the same models.

Lengths in mm, curvatures in 1/mm.
"""

from __future__ import annotations

from typing import Any

from ..execution.tasks import Task
from ..scene import scene_toml
from .run import STRATEGIES, Budget, Rows, load_mesh, run_strategy
from .reach import reachable_surface
from .spec import validate_explore

#: The object of the section.
OBJECT = "ellipsoid"


def reproduce_explore(quick: bool) -> dict[str, dict[str, Any]]:
    """The exploration file of the section, as a dict of TOML sections: the built-in
    ellipsoid (semi-axes 40, 30, 20 mm) touched along its normals with three 16 mm curves at
    0.02 mm noise; 30 sites per strategy (10 when ``quick``)."""
    return {
        "explore": {"name": f"reproduce-{OBJECT}", "strategy": "both", "seed": 0},
        "mesh": {"path": f"builtin:{OBJECT}"},
        "sampling": {"half_length_mm": 8.0, "spacing_mm": 0.5},
        "sensor": {"noise_mm": 0.02, "seed": 1},
        "budget": {"sites": 10 if quick else 30},
        "robot": {"stiffness_n_per_mm": 50.0, "speed_mm_s": 20.0},
        "merge": {"spacing_mm": 1.0, "covered_within_mm": 2.0},
    }


def explore_toml(explore: dict[str, dict[str, Any]], strategy: str) -> str:
    """The exploration file of one task: ``explore`` with ``explore.strategy = strategy``."""
    raw = {k: dict(v) for k, v in explore.items()}
    raw["explore"] = {**raw.get("explore", {}), "strategy": strategy}
    return scene_toml(raw, header="touchpatch reproduce, exploration section: re-run with\n"
                                  "touchpatch explore THIS_FILE")


def explore_tasks(cfg: Any) -> list[Task]:
    """One task per strategy (``cfg.quick``: the small budget)."""
    raw = reproduce_explore(bool(getattr(cfg, "quick", False)))
    return [Task(f"ex-{OBJECT}-{s}", "toolkit.explore.study:explore_task", {"explore": raw, "strategy": s})
            for s in STRATEGIES]


def explore_task(explore: dict[str, dict[str, Any]], strategy: str) -> dict[str, Any]:
    """One strategy's exploration (rows in memory): its history, failures, sites' points and
    robot seconds, as a JSON-ready dict with ``status = "ok"``."""
    spec = validate_explore({**explore, "explore": {**explore.get("explore", {}), "strategy": strategy}},
                            f"<reproduce explore {strategy}>")
    mesh = load_mesh(spec)
    reach = reachable_surface(mesh, spec, seed=spec.seed)
    run = run_strategy(spec, strategy, mesh, reach, Rows(None), Budget.of(spec))
    return {"status": "ok", **run.summary(), "points": [s.point.tolist() for s in run.sites],
            "reach_samples": len(reach.points), "reach_area_mm2": float(reach.total_area_mm2)}


def build_explore(report: Any, results: dict[str, dict[str, Any]], cfg: Any) -> dict[str, Any]:
    """The section: the errors against the number of sites and robot seconds for both
    strategies (:func:`toolkit.explore.report.fig_history`), the table of the final numbers
    and the sites each strategy needs to reach the uniform strategy's final coverage and
    Chamfer distance together.
    Returns the summary (``findings``, ``final``, ``comparison``)."""
    from ..report import Col
    from .compare import describe_counts, describe_saving, describe_targets, sites_to_reach
    from .report import FINAL_COLUMNS, fig_history, final_row

    runs = {s: results.get(f"ex-{OBJECT}-{s}") for s in STRATEGIES}
    runs = {s: r for s, r in runs.items() if r and r.get("status") == "ok" and r.get("history")}
    raw = reproduce_explore(bool(getattr(cfg, "quick", False)))
    report.section(
        "Exploration: patches merged into one surface",
        f"The built-in {OBJECT} (semi-axes 40, 30, 20 mm) touched at site after site, every site three "
        f"{2 * raw['sampling']['half_length_mm']:g} mm curves along its normal at sensor noise "
        f"{raw['sensor']['noise_mm']} mm, {raw['budget']['sites']} sites per strategy: uniform (farthest-point over the "
        "reachable surface) and active (where the current patches predict the largest error). After 3, 4, 6, 8, 12, "
        "... sites the patches are merged (screened Poisson of their confidence-weighted samples, trimmed where "
        "nothing was touched) and measured against the mesh: coverage of the surface within "
        f"{raw['merge']['covered_within_mm']} mm of a patch, distances both ways within the covered region, normal "
        "and curvature errors. The same exploration runs with touchpatch explore (docs/explore.md), which also writes "
        "the merged mesh (PLY, OBJ), the interactive 3D view and its own report.")
    if not runs:
        report.text("No strategy's exploration finished (see the failed tasks).")
        return {"findings": []}
    hist = {s: r["history"] for s, r in runs.items()}
    compared = sites_to_reach(hist) if len(hist) == 2 else None
    report.figure("explore_history", fig_history(hist, compared=compared),
                  "Errors of the merged model against the number of sites, per strategy (dashed: the issue's targets"
                  + (f"; dotted: {describe_targets(compared)}, which the strategies are compared on)." if compared else ")."))
    if all(e.get("robot_s") is not None for h in hist.values() for e in h):
        report.figure("explore_history_robot", fig_history(hist, x="robot_s"),
                      "The same errors against the predicted robot seconds of the sites touched.")
    rows = [{**final_row(s, r["history"][-1]), "n_failed": len(r.get("failed") or [])} for s, r in runs.items()]
    report.table("explore_final", rows, (*FINAL_COLUMNS[:2], Col("n_failed", "failed sites"), *FINAL_COLUMNS[2:]),
                 f"The final model of each strategy ({raw['budget']['sites']} sites); distances within the covered region.")
    report.data("explore_history", [{"strategy": s, **e} for s, h in hist.items() for e in h])
    findings = []
    for row in rows:
        findings.append(
            f"{row['strategy']}: {row['n_sites']} sites cover {row['coverage_pct']:.1f} % of the {OBJECT}; within it "
            f"the merged surface is {row['model_to_mesh_mean_mm']:.3f} mm from the mesh on average (Chamfer "
            f"{row['chamfer_mm']:.3f} mm, Hausdorff {row['hausdorff_mm']:.2f} mm)"
            if row.get("model_to_mesh_mean_mm") is not None and row.get("chamfer_mm") is not None else
            f"{row['strategy']}: {row['n_sites']} sites cover {row['coverage_pct']:.1f} %; no merged surface "
            f"({row.get('merge_error')})")
    if compared is not None:
        target, saving = describe_targets(compared), describe_saving(compared)
        findings.append(f"The active strategy reaches {target} together after {describe_counts(compared, 'active')}, "
                        f"the uniform after {describe_counts(compared, 'uniform')}" + (f": {saving}" if saving else "")
                        if compared["sites"].get("active") is not None else
                        f"The active strategy does not reach {target} together within its "
                        f"{runs['active']['n_sites']} sites (the uniform: {describe_counts(compared, 'uniform')}).")
    return {"findings": findings, "final": {r["strategy"]: {k: r.get(k) for k in ("n_sites", "coverage", "chamfer_mm",
                                                                                  "model_to_mesh_mean_mm", "robot_s")}
                                            for r in rows},
            "comparison": compared}
