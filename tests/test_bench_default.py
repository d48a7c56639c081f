"""Smoke test of benchmarks/bench_default.py: a tiny configuration runs and prints every figure."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_default.py"


def _module():
    spec = importlib.util.spec_from_file_location("bench_default", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_default"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_tiny_run_prints_every_target(capsys):
    bench = _module()
    from toolkit.studies.common import BUILTIN_SHAPES

    out = bench.benchmark(2, points=(41,), noises=(0.01,), meshes=True, mesh_seeds=1, shapes=BUILTIN_SHAPES[:1],
                          speed_rounds=0)
    text = capsys.readouterr().out
    for heading in ("never beaten:", "default median / oracle median", "close to the statistical floor",
                    "exact data stay exact", "honest errors", "summary:", "time:"):
        assert heading in text
    assert set(out["verdicts"]) == {"never_beaten", "oracle", "floor", "exact", "honest", "speed"}
    outcomes = out["outcomes"]
    assert {o.source for o in outcomes} == {"analytic", "meshes"}
    assert len([o for o in outcomes if o.source == "analytic"]) == 2
    for o in outcomes:
        assert set(o.rel) == set(bench.ESTIMATORS)
        assert np.isfinite(o.rel[bench.DEFAULT]) and np.isfinite(o.rel["per-curve (auto)"])
        assert all(np.isfinite(v) for v in o.std[bench.DEFAULT])
        if o.bound is not None:
            assert all(np.isfinite(b) and b > 0 for b in o.bound)


def test_a_loss_is_resolved_only_when_the_scenes_show_it():
    bench = _module()
    rng = np.random.default_rng(0)
    theirs = rng.lognormal(-4.0, 0.5, 40)
    # twice the errors on every scene: resolved for both statistics
    for q in (0, 1):
        lo, hi = bench._loss_interval(2.0 * theirs, theirs, q)
        assert 0 < lo < hi
    # the same errors in another order: a median "loss" of this size is noise
    lo, hi = bench._loss_interval(rng.permutation(theirs) * 1.02, theirs, 0)
    assert lo < 0 < hi
