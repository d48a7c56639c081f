"""The sensing-strategies study on quick settings: its fronts, its cheapest plans and its
scene files are checked against its own results and against ``touchpatch run``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from toolkit import studies
from toolkit.execution.tasks import load_results
from toolkit.scene import run_scene
from toolkit.studies.strategies import CONFIDENCE, TARGETS

#: A scene file and its stored result are the same computation: agreement to rounding.
REPRODUCE_RTOL = 1e-9


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("strategies") / "run"
    return studies.run_studies(["strategies"], quick=True, jobs=2, out=out, progress=False)


@pytest.fixture(scope="module")
def numbers(run: Path) -> dict:
    return json.loads((run / "numbers.json").read_text())


def _groups(rows: list[dict]) -> dict[tuple[str, str], list[dict]]:
    out: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        out.setdefault((r["shape"], r["condition"]), []).append(r)
    return out


def test_every_condition_is_its_own_front_and_the_front_is_not_dominated(numbers: dict):
    rows = numbers["tables"]["strategies"]["rows"]
    groups = _groups(rows)
    assert len({c for _, c in groups}) >= 2  # conditions are panels, not points on a front
    for key, rs in groups.items():
        ok = [r for r in rs if r["score"] is not None]
        assert ok, key
        for r in ok:
            beaten = any(o["robot_s"] <= r["robot_s"] and o["score"] < r["score"] for o in ok if o is not r)
            assert r["front"] == (not beaten), (key, r["plan"])
        for r in rs:
            assert r["feasible"] == (r["score"] is not None) and (r["feasible"] or r["reason"])


def test_cheapest_plan_per_target_is_the_cheapest_within_it(numbers: dict):
    rows = numbers["tables"]["strategies"]["rows"]
    groups = _groups(rows)
    cheapest = numbers["tables"]["strategies_cheapest"]["rows"]
    assert len(cheapest) == len(groups) * len(TARGETS)
    for c in cheapest:
        ok = [r for r in groups[(c["shape"], c["condition"])] if r["score"] is not None]
        within = [r for r in ok if r["score"] <= c["target"]]
        if within:
            best = min(within, key=lambda r: r["robot_s"])
            assert c["plan"] == best["plan"] and c["robot_s"] == best["robot_s"]
        else:
            assert c["plan"] is None and c["best_reachable"] == min(r["score"] for r in ok) > c["target"]
    text = numbers["summary"]["strategies"]["cheapest"]
    assert set(text) == {f"{s} / {c}" for s, c in groups}
    for answers in text.values():
        assert list(answers) == [f"{100 * t:g}%" for t in TARGETS]


def test_a_scene_file_reproduces_its_numbers(run: Path):
    results = {k: r for k, r in sorted(load_results(run / "results").items()) if k.startswith("st-") and k.endswith("-s1")}
    assert results
    picked = [k for k, r in results.items() if r["status"] == "ok"][:: 3]
    for key in picked:
        again = run_scene(run / "scenes" / f"{key}.toml")
        rel = again["errors"]["vs_exact"]["rel"]
        assert rel == pytest.approx(results[key]["metrics"]["curvature"], rel=REPRODUCE_RTOL), key


def test_the_report_says_which_strategy_is_cheapest(run: Path):
    md = (run / "report.md").read_text()
    q = f"p{100 * CONFIDENCE:g}"
    assert "Cheapest strategy per target" in md and q in md
    assert (run / "figures" / "strategies.png").is_file()
