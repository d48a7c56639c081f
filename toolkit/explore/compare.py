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
        "robot_s": {strategy: s or None}, "saving": 1 - n_other / n_reference or None}``
        (``saving`` for the one other strategy when there are exactly two, e.g. ``active``
        against ``uniform``; ``n`` None: never reached); None when the reference strategy has
        no finite final value of some key.
    """
    ref = history.get(reference)
    targets = {k: ref[-1].get(k) for k in keys} if ref else {}
    if not ref or any(t is None or not np.isfinite(t) for t in targets.values()):
        return None

    def reached(e: Mapping[str, Any]) -> bool:
        return all(e.get(k) is not None and (e[k] >= t if k in HIGHER_IS_BETTER else e[k] <= t)
                   for k, t in targets.items())

    sites: dict[str, int | None] = {}
    robot: dict[str, float | None] = {}
    for strategy, entries in history.items():
        hit = next((e for e in entries if reached(e)), None)
        sites[strategy] = None if hit is None else int(hit["n_sites"])
        robot[strategy] = None if hit is None else hit.get("robot_s")
    others = [s for s in history if s != reference]
    saving = None
    if len(others) == 1 and sites[others[0]] is not None and sites[reference]:
        saving = 1.0 - sites[others[0]] / sites[reference]
    return {"keys": tuple(keys), "targets": {k: float(t) for k, t in targets.items()}, "reference": reference,
            "sites": sites, "robot_s": robot, "saving": saving}


def describe_targets(compared: Mapping[str, Any]) -> str:
    """``"the uniform strategy's final coverage (95.9 %) and Chamfer distance (0.0755 mm)"``."""
    parts = [f"{NAMES.get(k, k)} ({100 * t:.1f} %)" if k == "coverage" else
             f"{NAMES.get(k, k)} ({t:.4f} mm)" if k.endswith("_mm") else f"{NAMES.get(k, k)} ({t:.4g})"
             for k, t in compared["targets"].items()]
    both = " and ".join([", ".join(parts[:-1]), parts[-1]] if len(parts) > 1 else parts)
    return f"the {compared['reference']} strategy's final {both}"
