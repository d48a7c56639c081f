"""Comparing exploration strategies: how many sites each needs to reach another's final model.

Plain data in, plain data out (the histories of :mod:`.run`, one entry per measured model),
so the loop, the command, the report, the reproduce section and the benchmark all compare
alike without importing the report's plotting.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

#: What the strategies are compared on: the sites each needs to reach the reference strategy's
#: final value of every one of these together. The Chamfer distance is measured within the
#: covered region, so alone it is reached by a few sites that cover little; with the coverage
#: the model must be as complete and as close.
COMPARED = ("coverage", "chamfer_mm")
#: Measures where more is better (the others: less is better).
HIGHER_IS_BETTER = frozenset({"coverage"})
#: How the measures are named in sentences.
NAMES = {"coverage": "coverage", "chamfer_mm": "Chamfer distance", "model_to_mesh_mean_mm": "mean distance",
         "hausdorff_mm": "Hausdorff distance"}


def sites_to_reach(history: Mapping[str, Sequence[Mapping[str, Any]]], keys: Sequence[str] = COMPARED,
                   reference: str = "uniform") -> dict[str, Any] | None:
    """How many sites each strategy needs to reach the ``reference`` strategy's final value of
    every one of ``keys`` at once (:data:`COMPARED`; more is better for
    :data:`HIGHER_IS_BETTER`, less for the others).

    A strategy reaches it at its first measurement as good as that in every key, the
    reference strategy included: its errors need not improve monotonically, so it may reach
    its final values before its last site, and the comparison is then against that earlier
    count (the conservative choice: it never flatters the other strategy).

    Returns
    -------
    dict or None
        ``{"keys", "targets": {key: value}, "reference", "sites": {strategy: n or None},
        "touches": {strategy: t or None}, "robot_s": {strategy: s or None},
        "saving": 1 - n_other / n_reference or None, "touch_saving": 1 - t_other / t_reference
        or None, "robot_saving": the same of the robot seconds}``: ``n`` the sites that gave a
        patch, ``t`` the sites tried to get them (the failed ones among them included: the
        entries' ``n_failed``; None where an entry has none), both None where never reached;
        the savings for the one other strategy when there are exactly two, e.g. ``active``
        against ``uniform``. None when the reference strategy has no finite final value of
        some key.
    """
    ref = history.get(reference)
    targets = {k: ref[-1].get(k) for k in keys} if ref else {}
    if not ref or any(t is None or not np.isfinite(t) for t in targets.values()):
        return None

    def reached(e: Mapping[str, Any]) -> bool:
        return all(e.get(k) is not None and (e[k] >= t if k in HIGHER_IS_BETTER else e[k] <= t)
                   for k, t in targets.items())

    sites: dict[str, int | None] = {}
    touches: dict[str, int | None] = {}
    robot: dict[str, float | None] = {}
    for strategy, entries in history.items():
        hit = next((e for e in entries if reached(e)), None)
        sites[strategy] = None if hit is None else int(hit["n_sites"])
        failed = None if hit is None else hit.get("n_failed")
        touches[strategy] = None if failed is None else int(hit["n_sites"]) + int(failed)
        robot[strategy] = None if hit is None else hit.get("robot_s")
    others = [s for s in history if s != reference]

    def saving(counts: Mapping[str, float | None]) -> float | None:
        if len(others) == 1 and counts[others[0]] is not None and counts[reference]:
            return 1.0 - counts[others[0]] / counts[reference]
        return None

    return {"keys": tuple(keys), "targets": {k: float(t) for k, t in targets.items()}, "reference": reference,
            "sites": sites, "touches": touches, "robot_s": robot, "saving": saving(sites),
            "touch_saving": saving(touches), "robot_saving": saving(robot)}


def describe_counts(compared: Mapping[str, Any], strategy: str) -> str:
    """``"60 sites (72 tried, 1,850 robot s)"``: what ``strategy`` needed to reach the
    targets of ``compared`` (:func:`sites_to_reach`), or ``"never"``; the sites tried and
    the robot seconds where known."""
    n = compared["sites"].get(strategy)
    if n is None:
        return "never"
    extra = [f"{compared['touches'][strategy]} tried" if compared.get("touches", {}).get(strategy) is not None else "",
             f"{compared['robot_s'][strategy]:,.0f} robot s" if compared["robot_s"].get(strategy) is not None else ""]
    extra = [x for x in extra if x]
    return f"{n} sites" + (f" ({', '.join(extra)})" if extra else "")


def describe_saving(compared: Mapping[str, Any]) -> str:
    """``"25 % fewer sites, 18 % fewer tried, 4 % more robot seconds"``: the other strategy's
    saving against the reference (:func:`sites_to_reach`), by every count known; ``""``
    where it is not compared."""
    if compared["saving"] is None:  # (set only with exactly one other strategy)
        return ""
    parts = [(compared["saving"], "sites"), (compared.get("touch_saving"), "tried"),
             (compared.get("robot_saving"), "robot seconds")]
    return ", ".join(f"{abs(100 * x):.0f} % {'fewer' if x >= 0 else 'more'} {what}" for x, what in parts
                     if x is not None)


def describe_targets(compared: Mapping[str, Any]) -> str:
    """``"the uniform strategy's final coverage (95.9 %) and Chamfer distance (0.0755 mm)"``."""
    parts = [f"{NAMES.get(k, k)} ({100 * t:.1f} %)" if k == "coverage" else
             f"{NAMES.get(k, k)} ({t:.4f} mm)" if k.endswith("_mm") else f"{NAMES.get(k, k)} ({t:.4g})"
             for k, t in compared["targets"].items()]
    both = " and ".join([", ".join(parts[:-1]), parts[-1]] if len(parts) > 1 else parts)
    return f"the {compared['reference']} strategy's final {both}"
