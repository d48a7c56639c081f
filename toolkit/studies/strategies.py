"""Sensing strategies against robot seconds: Pareto fronts per shape and world condition, and
the cheapest strategy for a 10 %, 5 %, 2 % and 1 % target.

Every strategy (:func:`strategy_plans`: the thesis's three curves, more curves, other half
lengths, control steps and tracking speeds, probe grids and two mixtures) is simulated on
each shape in each world condition (:data:`CONDITIONS`: sensor noise and object stiffness,
each its own panel, never a point on a front) over noise seeds, one scene per task, with
:mod:`toolkit.plan` (its accuracy against exact truth, or libigl on the real scans, and its
robot seconds from the rig's time model).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path
from typing import Any

from ..plan import (
    PlanChoice, PlanResult, PlanRunFailed, SensingPlan, WorldConditions, choose_plan, pareto_front, plan_cost,
    plan_from_dict, plan_scene, run_plan_scene,
)
from ..rig.timing import PHASES, RobotTime
from ..execution.tasks import Task
from .common import BUILTIN_SHAPES, Config, Shape, available_scans, slug

#: World conditions: (label, conditions). Noise levels and stiffness are the world's.
CONDITIONS = (
    ("noise 0.01 mm, stiff (50 N/mm)", WorldConditions(0.01, 50.0)),
    ("noise 0.05 mm, stiff (50 N/mm)", WorldConditions(0.05, 50.0)),
    ("noise 0.01 mm, soft (2 N/mm)", WorldConditions(0.01, 2.0)),
)
#: Targets the text answers for (relative errors).
TARGETS = (0.10, 0.05, 0.02, 0.01)
#: The quantile over seeds a target must hold at.
CONFIDENCE = 0.9
FAMILIES = ("3 curves (thesis)", "more curves", "half length", "control step", "tracking speed", "probe grid", "mixture")


def strategy_plans(shape: Shape, quick: bool) -> list[tuple[str, SensingPlan]]:
    """``(family, plan)`` for ``shape``: lengths scale with its half length ``h``; real
    scans get the shorter list (their runs cost twice a built-in's: libigl truth)."""
    h = float(shape.half_length_mm)

    def curves(n: int = 3, half: float = h, step: float = 0.5, speed: float = 20.0) -> SensingPlan:
        return SensingPlan("curves", n, half, step, speed)

    def grid(n: int, rings: int) -> SensingPlan:
        return SensingPlan("grid", n, h, h / rings)

    short = [("3 curves (thesis)", curves()), ("more curves", curves(6)), ("half length", curves(half=0.5 * h)),
             ("tracking speed", curves(speed=40.0)), ("probe grid", grid(3, 2))]
    if quick:
        return short
    mixture = ("mixture", curves(6, half=0.5 * h, speed=40.0))  # many short curves, fast
    if not shape.builtin:
        return short + [mixture]
    return [
        ("3 curves (thesis)", curves()),
        *[("more curves", curves(n)) for n in (4, 8)],
        *[("half length", curves(half=f * h)) for f in (0.5, 1.5)],
        *[("control step", curves(step=s)) for s in (0.25, 1.0)],
        *[("tracking speed", curves(speed=v)) for v in (40.0, 80.0)],
        *[("probe grid", grid(n, r)) for n, r in ((3, 2), (6, 3))],
        mixture,
    ]


def _targets(cfg: Config) -> list[tuple[Shape, list[tuple[str, WorldConditions]]]]:
    """Shapes with their conditions: every condition on the built-ins, the first on scans."""
    if cfg.quick:
        return [(BUILTIN_SHAPES[0], list(CONDITIONS[:2])), (BUILTIN_SHAPES[-1], list(CONDITIONS[:2]))]
    return [(s, list(CONDITIONS)) for s in BUILTIN_SHAPES] + [(s, list(CONDITIONS[:1])) for s in available_scans(cfg.folder)]


def _seeds(cfg: Config) -> range:
    return range(1, (2 if cfg.quick else 3) + 1)


def _prefix(shape: Shape, cond: str) -> str:
    return f"st-{slug(shape.name)}--{slug(cond)}--"


def strategies_tasks(cfg: Config) -> list[Task]:
    tasks = []
    for shape, conds in _targets(cfg):
        folder = None if shape.builtin else cfg.folder
        for cond, world in conds:
            for i, (family, plan) in enumerate(strategy_plans(shape, cfg.quick)):
                for seed in _seeds(cfg):
                    params: dict[str, Any] = {"plan": plan.as_dict(), "family": family, "world": dataclasses.asdict(world),
                                              "shape": dataclasses.asdict(shape),
                                              "folder": str(folder) if folder else None, "cost": seed == 1}
                    scene = plan_scene(shape, folder, plan, world, seed)
                    if scene is not None:  # None: the tracker cannot hold the contact (the task says why)
                        params["scene"] = scene
                    tasks.append(Task(f"{_prefix(shape, cond)}p{i:02d}-{slug(plan.label)}-s{seed}",
                                      "toolkit.studies.strategies:strategy_task", params))
    return tasks


def strategy_task(plan: dict[str, Any], family: str, world: dict[str, Any], shape: dict[str, Any],
                  folder: str | None, cost: bool, scene: dict[str, Any] | None = None) -> dict[str, Any]:
    """One plan, one world, one seed (the seed is the scene's): the accuracy of ``scene``
    simulated, and with ``cost`` (one seed per plan) its robot seconds, or why it is infeasible
    (no ``scene``: the tracker cannot hold the contact)."""
    p, w = plan_from_dict(plan), WorldConditions(**world)
    sh = Shape(**{k: tuple(v) if isinstance(v, list) else v for k, v in shape.items()})
    out: dict[str, Any] = {"plan": p.as_dict(), "family": family, "world": world, "shape": sh.name}
    if cost or scene is None:
        c = plan_cost(sh, Path(folder) if folder else None, p, w)
        if not c.feasible:
            return {**out, "status": "infeasible", "reason": c.reason, "quality": c.quality}
        out.update(robot_s=c.robot.as_dict(), quality=c.quality)
    out["seed"] = scene["sensor"]["seed"]
    try:
        out["metrics"] = run_plan_scene(scene, sh)
    except PlanRunFailed as err:
        return {**out, "status": "infeasible", "reason": str(err)}
    out["status"] = "ok"
    return out


def _plan_results(runs: list[dict[str, Any]]) -> list[tuple[str, PlanResult]]:
    """Per plan (in first-seen order): its family and a :class:`PlanResult` over its seeds."""
    by: dict[str, list[dict]] = {}
    for r in runs:
        by.setdefault(r["plan"]["label"], []).append(r)
    out = []
    for rs in by.values():
        plan, world = plan_from_dict(rs[0]["plan"]), WorldConditions(**rs[0]["world"])
        bad = [r for r in rs if r["status"] != "ok"]
        costed = [r for r in rs if "robot_s" in r]
        robot = None
        if costed:
            d = costed[0]["robot_s"]
            robot = RobotTime(*(d[f"{k}_s"] for k in PHASES), d["moves"], d["readings"])
        res = PlanResult(plan, world, not bad and robot is not None, bad[0]["reason"] if bad else "", robot,
                         [{"seed": r["seed"], **r["metrics"]} for r in rs if r["status"] == "ok"],
                         rs[0].get("quality"))
        out.append((rs[0]["family"], res))
    return out


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}%"


def _answer(choice: PlanChoice) -> str:
    if choice.chosen is not None:
        return f"{choice.chosen.plan.label} ({choice.chosen.robot_s:.0f} s)"
    if choice.best is None:
        return "none feasible"
    return f"none (best {_pct(choice.best.score(CONFIDENCE))}: {choice.best.plan.label}, {choice.best.robot_s:.0f} s)"


def _overview(cheapest: list[dict[str, Any]]) -> list[str]:
    """One sentence per world condition over the built-in shapes, from the cheapest-plan rows."""
    out = []
    for cond in dict.fromkeys(c["condition"] for c in cheapest if c["builtin"]):
        parts = []
        for t in TARGETS:
            rows = [c for c in cheapest if c["builtin"] and c["condition"] == cond and c["target"] == t]
            hit = [c for c in rows if c["plan"] is not None]
            if not hit:
                parts.append(f"{100 * t:g}%: no shape")
                continue
            fams = ", ".join(f"{f} ({n})" for f, n in Counter(c["family"] for c in hit).most_common())
            secs = [c["robot_s"] for c in hit]
            parts.append(f"{100 * t:g}%: {len(hit)} of {len(rows)} shapes, by {fams}, "
                         f"{min(secs):.0f}-{max(secs):.0f} s")
        out.append(f"*{cond}*: " + "; ".join(parts) + ".")
    return out


def build_strategies(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from .. import report as rp

    q = f"p{100 * CONFIDENCE:g}"
    rows, cheapest, panels, lines = [], [], [], []
    summary: dict[str, Any] = {}
    for shape, conds in _targets(cfg):
        for cond, _ in conds:
            prefix = _prefix(shape, cond)
            runs = [r for k, r in results.items() if k.startswith(prefix) and r.get("status") in ("ok", "infeasible")]
            if not runs:
                continue
            plans = _plan_results(runs)
            res = [r for _, r in plans]
            front_plans = pareto_front(res, CONFIDENCE)
            front = {id(r) for r in front_plans}
            truth = next((r.truth for r in res if r.truth), None)
            for family, r in plans:
                rows.append({
                    "shape": shape.name, "condition": cond, "family": family, "plan": r.plan.label,
                    "robot_s": r.robot_s if r.robot else None, "feasible": r.feasible, "front": id(r) in front,
                    "curv_median": r.stat("curvature", None), "curv_q": r.stat("curvature", CONFIDENCE),
                    "k1_q": r.stat("k1", CONFIDENCE), "k2_q": r.stat("k2", CONFIDENCE),
                    "normal_q": r.stat("normal_deg", CONFIDENCE), "dir_q": r.stat("direction_deg", CONFIDENCE),
                    "patch_q": r.stat("patch", CONFIDENCE), "score": r.score(CONFIDENCE) if r.feasible and r.runs else None,
                    "truth": truth, "reason": r.reason,
                })
            answers = {}
            family_of = {id(r): fam for fam, r in plans}
            for t in TARGETS:
                c = choose_plan(res, t, CONFIDENCE, runner_ups=0)
                answers[f"{100 * t:g}%"] = _answer(c)
                cheapest.append({"shape": shape.name, "condition": cond, "target": t, "builtin": shape.builtin,
                                 "plan": c.chosen.plan.label if c.chosen else None,
                                 "family": family_of[id(c.chosen)] if c.chosen else None,
                                 "robot_s": c.chosen.robot_s if c.chosen else None,
                                 "score": c.chosen.score(CONFIDENCE) if c.chosen else None,
                                 "best_reachable": c.best.score(CONFIDENCE) if c.best else None,
                                 "best_plan": c.best.plan.label if c.best else None,
                                 "best_robot_s": c.best.robot_s if c.best else None})
            summary[f"{shape.name} / {cond}"] = answers
            lines.append(f"**{shape.name}, {cond}** ({truth} truth): " + "; ".join(f"{k}: {v}" for k, v in answers.items()))
            panels.append({
                "title": f"{shape.name}\n{cond}",
                "points": [(r.robot_s, r.score(CONFIDENCE), fam) for fam, r in plans if r.feasible and r.runs],
                "front": [(r.robot_s, r.score(CONFIDENCE)) for r in front_plans],
                "infeasible": sum(not r.feasible for r in res),
            })
    report.section(
        "Sensing strategies against robot seconds",
        f"Each strategy simulated on the mesh itself over {len(_seeds(cfg))} noise seeds per world condition, with the "
        "data quality the contour tracker reaches at that speed and control step on the emulated rig (curves; probes "
        "have the sensor's own noise only), and its robot seconds from the rig's time model (approach, settling, "
        "tracking, lifts and transits of an Adept Cobra 600 class arm; the sag of curve ends and probes from the mesh). "
        f"Accuracy is against the exact surface on the built-in shapes and against libigl on the real scans. A plan's "
        f"score is the largest, at the {q} over seeds, of its k1 and k2 errors relative to max|k|, its normal error "
        "(radians) and its patch's mean error along noise-free verification sections inside its domain divided by the "
        "domain's diameter; it reaches a target when its score is within it. Grid plans probe rings on 3 to 6 "
        "diameters (each diameter fitted as a sparse curve by the same estimator and patch). Noise and stiffness are "
        "the world's: each condition is its own panel.")
    report.table("strategies", rows, [
        rp.Col("shape", "shape"), rp.Col("condition", "world"), rp.Col("family", "strategy"), rp.Col("plan", "plan"),
        rp.Col("robot_s", "robot time (s)", ".1f"), rp.Col("curv_median", "curv. median", ".4f"), rp.Col("curv_q", f"curv. {q}", ".4f"),
        rp.Col("k1_q", f"k1 {q}", ".4f"), rp.Col("k2_q", f"k2 {q}", ".4f"), rp.Col("normal_q", f"normal {q} (deg)", ".3f"),
        rp.Col("dir_q", f"d1 {q} (deg)", ".2f"), rp.Col("patch_q", f"patch {q} (rel.)", ".4f"), rp.Col("score", "score", ".4f"),
        rp.Col("front", "front"), rp.Col("reason", "infeasible because"),
    ], caption=f"Relative errors are fractions; d1 is left out within 5 % of umbilic. Front: no other plan is both "
               f"cheaper and more accurate (score) in the same shape and world.")
    report.text("**In short** (built-in shapes, per world condition and target: on how many shapes some "
                "strategy reaches it, which strategies are the cheapest there, and their robot seconds):\n\n"
                + "\n\n".join(_overview(cheapest)))
    report.text("**Cheapest strategy per target** (score within the target at the " + q + "; robot seconds):\n\n"
                + "\n\n".join(lines) + "\n\nOn the real scans the truth is libigl's at its ring radius, which sees "
                "the surface at a larger scale than the curves (see the README's mustard-bottle example): there a "
                "score mixes the plan's error with libigl's.")
    report.table("strategies_cheapest", cheapest, [
        rp.Col("shape", "shape"), rp.Col("condition", "world"), rp.Col("target", "target", ".2f"),
        rp.Col("plan", "cheapest plan"), rp.Col("robot_s", "robot time (s)", ".1f"), rp.Col("score", "score", ".4f"),
        rp.Col("best_plan", "most accurate plan"), rp.Col("best_reachable", "its score", ".4f"),
        rp.Col("best_robot_s", "its robot time (s)", ".1f"),
    ], caption="An empty cheapest plan: no strategy reaches that target; the most accurate one is shown.")
    if panels:
        ncols = max(len(c) for _, c in _targets(cfg))
        report.figure("strategies", rp.fig_strategy_fronts(panels, FAMILIES, TARGETS, ncols),
                      f"Score ({q} over seeds, log) against robot seconds per shape (rows) and world condition "
                      "(columns); the Pareto front as a step line, targets as dotted lines.")
    return {"cheapest": summary}
