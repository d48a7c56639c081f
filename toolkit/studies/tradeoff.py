"""Speed against accuracy: one factor at a time around a baseline, with compute times
measured so that a verdict means something.

Every setting runs in every repetition, and the repetitions follow one another (round robin:
repetition 1 of all settings, then repetition 2, ...; :func:`toolkit.execution.tasks.run_tasks`
dispatches tasks in the order given). Within a repetition the factors come in a seeded
random order, each as a block of the baseline and the factor's values (in random order), so
the settings a verdict compares ran within a second of each other. The machine's load
changes a scene's CPU time by up to twice (the same baseline scene took 23 to 43 ms in one
run on two shared cores) and drifts over seconds: settings measured far apart differ by
that much, whatever they are. A verdict therefore compares the paired ratios of the
settings' times, repetition by repetition (:func:`clearly_faster`), and settings only with
the other values of their own factor and the baseline (every factor's default value).
Noise and mesh resolution belong to the simulated world: measured and shown beside the
baseline, never compared. Each setting is in its scene (``[estimate]``, ``[patch]``), so
every written scene file reproduces its setting's numbers with ``touchpatch run``.

The report gives, per stage, the median and interquartile range over the repetitions of
each repetition's mean over the setting's scenes. The first scene of a worker process also
pays one-time costs (imports, first calls): one such sample among :data:`REPETITIONS`
moves neither the median nor the quartiles.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..patch import DEFAULT_GRID_POINTS, DEFAULT_TOL
from ..execution.tasks import Task
from .common import (
    BOTTLE, BUILTIN_SHAPES, PIPELINE_STAGES, Config, median_of, report_failures, scene_for, slug, study_task,
)

#: Repetitions of every setting (the issue asks for at least 5).
REPETITIONS = 5
#: Iteration cap of the thesis optimiser here. Its objective does not fall between 200 and
#: 2,000 iterations on these scenes (bottle neck 15.6955 at both; 2,000 cost 1.6 s a scene),
#: so the cap changes its time, not its result.
THESIS_MAX_ITER = 200
#: "Clearly faster" needs a median paired time ratio at most ``1 - MIN_GAIN``: half the time.
#: Paired ratios of settings that cannot differ by more than a few per cent still come out
#: 10-15 % apart on two shared cores (optimiser tolerance 1e-4 at 0.86 of the baseline, where
#: the stage it changes is 3 % of the total), and verdicts of two runs agree only with the
#: threshold well away from that: with recorded timings and as much noise again, runs disagreed
#: on some "never worth it" in 1 pair of 4 at a 20 % gain and 0 of 100 at 50 %
#: (``tests/test_studies.py``, ``benchmarks/bench_verdicts.py``).
MIN_GAIN = 0.5
#: "No less accurate": each error at most this fraction above the other's (all settings see the
#: same noise realisations, so this is a tolerance on rounding of the medians, not on noise).
ERROR_TOLERANCE = 0.02
#: The errors a verdict weighs: relative curvature error, patch error along truth sections (mm).
ERRORS = ("curv_err", "patch_err")
#: Stage keys of ``timing_s`` shown, with their headers; ``pipeline`` is their total.
STAGES = {**{st: st.replace("_", " ") for st in PIPELINE_STAGES}, "pipeline": "total"}
BASELINE = "baseline"
#: The baseline scene: ``scene_for`` keywords (41 points per curve is its default).
BASE_SCENE = {"half_length_mm": 12.0, "noise_mm": 0.02, "verify_curves": 6, "resolution_mm": 1.5}
#: The baseline's value of every factor (it is a member of each).
BASELINE_VALUES = {
    "points per curve": "41", "curve half length mm": "12", "fit degree (forced)": "auto",
    "fit half window mm (forced)": "auto", "TAGC grid points": f"{DEFAULT_GRID_POINTS}", "optimiser": "fast",
    "optimiser tolerance": f"{DEFAULT_TOL:g}", "mesh resolution mm": "1.5", "noise sigma mm": "0.02",
}
TRADEOFF_SHAPES = (BOTTLE, BUILTIN_SHAPES[0])
#: Simulate options: the pipeline and the truth curves only.
OPTIONS = {"jets": False, "libigl": False, "validation": False}


@dataclass(frozen=True)
class Setting:
    """One setting of the sweep.

    Attributes
    ----------
    factor, value : str
        What is varied and its value (labels); the baseline's are both :data:`BASELINE`.
    scene : dict
        Keywords of :func:`~toolkit.studies.common.scene_for` over :data:`BASE_SCENE`.
    sections : dict
        Scene sections merged into the scene (``{"estimate": {...}, "patch": {...}}``).
    world : bool
        A condition of the simulated world (noise, mesh), not a choice of the method.
    """

    factor: str
    value: str
    scene: dict[str, Any] = field(default_factory=dict)
    sections: dict[str, dict[str, Any]] = field(default_factory=dict)
    world: bool = False

    @property
    def label(self) -> str:
        return BASELINE if self.factor == BASELINE else f"{self.factor} = {self.value}"


def tradeoff_settings(quick: bool) -> list[Setting]:
    """The sweep, the baseline first: one factor changed at a time (quick: fewer values)."""
    s = [Setting(BASELINE, BASELINE)]

    def add(factor: str, values: Sequence, make, world: bool = False) -> None:
        for v in values:
            scene, sections = make(v)
            s.append(Setting(factor, f"{v:g}" if isinstance(v, float) else str(v), scene, sections, world))

    add("points per curve", (11, 81) if quick else (11, 19, 81, 161), lambda n: ({"points_per_curve": n}, {}))
    add("curve half length mm", (6,) if quick else (4, 8, 16), lambda h: ({"half_length_mm": float(h)}, {}))
    add("fit degree (forced)", (2, 4) if quick else (2, 3, 4, 6), lambda d: ({}, {"estimate": {"fit_degree": d}}))
    add("fit half window mm (forced)", (4,) if quick else (2, 4, 8),
        lambda w: ({}, {"estimate": {"fit_half_window_mm": float(w)}}))
    add("TAGC grid points", (5000,) if quick else (200, 500, 5000), lambda g: ({}, {"patch": {"grid_points": g}}))
    add("optimiser", ("thesis",) if quick else ("thesis", "powell"),
        lambda m: ({}, {"patch": {"method": m, **({"max_iter": THESIS_MAX_ITER} if m == "thesis" else {})}}))
    add("optimiser tolerance", (1e-4,) if quick else (1e-4, 1e-6, 1e-10), lambda t: ({}, {"patch": {"tol": t}}))
    add("mesh resolution mm", (3.0,) if quick else (0.75, 3.0), lambda r: ({"resolution_mm": r}, {}), world=True)
    add("noise sigma mm", (0.0, 0.1) if quick else (0.0, 0.01, 0.05, 0.1), lambda n: ({"noise_mm": n}, {}), world=True)
    return s


def factor_blocks(settings: Sequence[Setting]) -> dict[str, list[Setting]]:
    """Factor -> the baseline and the factor's settings: what runs side by side."""
    base = [s for s in settings if s.factor == BASELINE]
    return {f: base + [s for s in settings if s.factor == f]
            for f in dict.fromkeys(s.factor for s in settings if s.factor != BASELINE)}


def task_prefix(factor: str, setting: Setting) -> str:
    """Key prefix of ``setting``'s tasks in ``factor``'s block."""
    return f"tr-{slug(factor)}--{slug(setting.value)}--"


def tradeoff_scene(setting: Setting, shape, seed: int) -> dict[str, Any]:
    """The scene dict of ``setting`` on ``shape`` with noise seed ``seed``."""
    scene = scene_for(shape, None, seed=seed, **{**BASE_SCENE, **setting.scene})
    for section, keys in setting.sections.items():
        scene[section] = {**scene.get(section, {}), **keys}
    return scene


def _seeds(cfg: Config) -> range:
    return range(1, (1 if cfg.quick else 2) + 1)


def tradeoff_tasks(cfg: Config) -> list[Task]:
    """Repetition-major tasks: in each repetition every factor's block (the baseline and the
    factor's values, every shape and seed), blocks and settings in a seeded random order; keys
    ``<task_prefix><shape>-s<seed>-r<repetition>``."""
    blocks = factor_blocks(tradeoff_settings(cfg.quick))
    factors = list(blocks)
    tasks = []
    for rep in range(1, REPETITIONS + 1):
        rng = np.random.default_rng(rep)
        for f in rng.permutation(len(factors)):
            factor = factors[f]
            for i in rng.permutation(len(blocks[factor])):
                s = blocks[factor][i]
                for shape in TRADEOFF_SHAPES:
                    for seed in _seeds(cfg):
                        tasks.append(study_task(f"{task_prefix(factor, s)}{slug(shape.name)}-s{seed}-r{rep}",
                                                tradeoff_scene(s, shape, seed), OPTIONS, s.label))
    return tasks


# ----------------------------------------------------------------------------- statistics


@dataclass(frozen=True)
class Spread:
    """Median and quartiles of repeated timings (ms)."""

    median: float
    q25: float
    q75: float

    @classmethod
    def of(cls, samples: Sequence[float]) -> "Spread":
        a = _timings(samples, "timings")
        q25, med, q75 = np.percentile(a, [25, 50, 75])
        return cls(float(med), float(q25), float(q75))

    def text(self) -> str:
        return f"{self.median:.1f} ({self.q25:.1f}-{self.q75:.1f})"


def _timings(samples: Sequence[float], name: str) -> np.ndarray:
    a = np.asarray(samples, float)
    if a.ndim != 1 or len(a) == 0 or not np.all(np.isfinite(a) & (a > 0)):
        raise ValueError(f"{name} must be a non-empty list of positive numbers, got {samples!r}")
    return a


def paired_ratio(a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """Ratios ``a[i] / b[i]`` of times measured side by side in repetition ``i``."""
    a, b = _timings(a, "a"), _timings(b, "b")
    if len(a) != len(b):
        raise ValueError(f"paired timings need one of each per repetition, got {len(a)} and {len(b)}")
    return a / b


def clearly_faster(a: Sequence[float], b: Sequence[float]) -> bool:
    """Whether times ``a`` beat times ``b`` (one each per repetition, measured side by side) by
    more than their spread: the 75th percentile of the paired ratios ``a / b`` below 1 (``a``
    faster in at least three repetitions of four) and their median at most ``1 -``
    :data:`MIN_GAIN`."""
    q50, q75 = np.percentile(paired_ratio(a, b), [50, 75])
    return bool(q75 < 1.0 and q50 <= 1.0 - MIN_GAIN)


def no_less_accurate(a: float | None, b: float | None) -> bool:
    """Whether error ``a`` is at most :data:`ERROR_TOLERANCE` above error ``b`` (unknown: no)."""
    return a is not None and b is not None and a <= (1.0 + ERROR_TOLERANCE) * b


def more_accurate(a: float | None, b: float | None) -> bool:
    """Whether error ``a`` is more than :data:`ERROR_TOLERANCE` below error ``b`` (unknown: no)."""
    return a is not None and b is not None and a < (1.0 - ERROR_TOLERANCE) * b


def factor_verdicts(groups: dict[str, Sequence[dict[str, Any]]]) -> dict[str, dict[str, dict[str, Any]]]:
    """Pareto fronts and "never worth it", within each factor.

    Parameters
    ----------
    groups : dict
        ``factor -> members``, each ``{"label", "times", "curv_err", "patch_err"}``: the
        baseline (label :data:`BASELINE`) and the factor's settings, ``times`` the total CPU
        time of each repetition (ms), measured side by side with the other members' (same
        length), the errors None when unknown. Only factors of the method: world conditions
        have no verdicts.

    Returns
    -------
    dict
        ``factor -> label -> {"front_curv", "front_patch", "never_worth_it", "beaten_by",
        "time_ratio", "faster", "slower"}``. ``beaten_by`` lists the members that are
        :func:`clearly_faster` and :func:`no_less_accurate` in both errors: a setting is never
        worth it when there is one. A setting is off the front of an error when another member
        is clearly faster and no less accurate in it, or not clearly slower and
        :func:`more_accurate` in it. ``time_ratio`` is the median paired ratio to the
        baseline's time, ``faster`` and ``slower`` whether it is clearly so.
    """
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for factor, group in groups.items():
        base = next((m for m in group if m["label"] == BASELINE), None)
        if base is None:
            raise ValueError(f"factor {factor!r}: no baseline among {[m['label'] for m in group]}")
        out[factor] = {}
        for m in group:
            others = [o for o in group if o is not m]
            beaten = [o["label"] for o in others if clearly_faster(o["times"], m["times"])
                      and all(no_less_accurate(o[k], m[k]) for k in ERRORS)]
            front = {k: not any((clearly_faster(o["times"], m["times"]) and no_less_accurate(o[k], m[k]))
                                or (not clearly_faster(m["times"], o["times"]) and more_accurate(o[k], m[k]))
                                for o in others) for k in ERRORS}
            out[factor][m["label"]] = {
                "front_curv": front["curv_err"], "front_patch": front["patch_err"],
                "never_worth_it": bool(beaten), "beaten_by": beaten,
                "time_ratio": float(np.median(paired_ratio(m["times"], base["times"]))),
                "faster": clearly_faster(m["times"], base["times"]), "slower": clearly_faster(base["times"], m["times"]),
            }
    return out


def row_verdicts(verdicts: dict[str, dict[str, dict[str, Any]]], label: str) -> dict[str, Any]:
    """One row's verdict over the factors it belongs to (the baseline: all of them; on a front
    when on it in every factor). None values for a row in no factor (a world condition)."""
    mine = [v[label] for v in verdicts.values() if label in v]
    if not mine:
        return {"front_curv": None, "front_patch": None, "never_worth_it": None, "beaten_by": ""}
    return {"front_curv": all(v["front_curv"] for v in mine), "front_patch": all(v["front_patch"] for v in mine),
            "never_worth_it": any(v["never_worth_it"] for v in mine),
            "beaten_by": ", ".join(dict.fromkeys(b for v in mine for b in v["beaten_by"]))}


# ----------------------------------------------------------------------------- report


_REP = re.compile(r"-r(\d+)$")


def repetitions(results: dict[str, dict], prefix: str) -> dict[int, list[dict]]:
    """Repetition -> the finished results whose keys start with ``prefix``."""
    out: dict[int, list[dict]] = {}
    for key, r in results.items():
        m = _REP.search(key)
        if key.startswith(prefix) and m and r.get("status") == "ok":
            out.setdefault(int(m.group(1)), []).append(r)
    return dict(sorted(out.items()))


def _mean_ms(runs: Sequence[dict], stage: str) -> float:
    return 1e3 * float(np.mean([r["timing_s"][stage] for r in runs]))


def _row(setting: Setting, reps: dict[int, list[dict]]) -> dict[str, Any]:
    """The table row of ``setting`` from its results per repetition (accuracy from the first:
    the results repeat exactly, only the times differ)."""
    scenes = list({repr(r["scene"]): r for r in reps[min(reps)]}.values())  # the baseline's blocks repeat its scenes
    stuck = [r["patches"]["regularised"] for r in scenes if not r["patches"]["regularised"]["converged"]]
    row: dict[str, Any] = {
        "factor": setting.factor, "value": setting.value, "label": setting.label, "world": setting.world,
        "scenes": len(scenes), "repetitions": len(reps), "time_ratio": None,  # set from the paired times
        "curv_err": median_of([r["errors"]["vs_exact"]["rel"] for r in scenes]),
        "patch_err": median_of([r["patches"]["regularised"]["err_truth"] for r in scenes]),
        "converged": (f"not converged (stopped at {max(p['iterations'] for p in stuck)} iterations) in "
                      f"{len(stuck)} of {len(scenes)} scenes") if stuck else "yes",
    }
    for st in STAGES:
        sp = Spread.of([_mean_ms(rs, st) for rs in reps.values()])
        row.update({f"{st}_ms": sp.median, f"{st}_q25": sp.q25, f"{st}_q75": sp.q75, f"{st}_text": sp.text()})
    return row


def _block_runs(results: dict[str, dict], blocks: dict[str, list[Setting]]) -> dict[tuple[str, str], dict[int, list]]:
    return {(f, s.label): repetitions(results, task_prefix(f, s)) for f, members in blocks.items() for s in members}


def paired_times(results: dict[str, dict], quick: bool) -> dict[str, list[dict[str, Any]]]:
    """Factor -> its block's members with results (the baseline first): ``label`` and ``times``,
    the total CPU time (ms, mean over the scenes) of each repetition that all of them finished,
    measured side by side; world factors included."""
    blocks = factor_blocks(tradeoff_settings(quick))
    runs = _block_runs(results, blocks)
    out = {}
    for f, members in blocks.items():
        present = [m for m in members if runs[(f, m.label)]]
        if len(present) < 2 or present[0].label != BASELINE:
            continue
        common = sorted(set.intersection(*(set(runs[(f, m.label)]) for m in present)))
        out[f] = [{"label": m.label, "times": [_mean_ms(runs[(f, m.label)][rep], "pipeline") for rep in common]}
                  for m in present]
    return out


def tradeoff_summary(results: dict[str, dict], quick: bool) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The table rows of every setting with results, and the verdicts (:func:`factor_verdicts`).

    Rows carry the per-stage medians and quartiles (``<stage>_ms``, ``_q25``, ``_q75``, ms),
    the errors, ``converged``, the verdict columns (:func:`row_verdicts`) and ``time_ratio``,
    the median ratio of the total time to the baseline's measured beside it (1 for the baseline).
    """
    settings = tradeoff_settings(quick)
    blocks = factor_blocks(settings)
    runs = _block_runs(results, blocks)
    rows = []
    for s in settings:
        reps: dict[int, list[dict]] = {}
        for f in (blocks if s.factor == BASELINE else (s.factor,)):
            for rep, rs in runs[(f, s.label)].items():
                reps.setdefault(rep, []).extend(rs)
        if reps:
            rows.append(_row(s, dict(sorted(reps.items()))))
    by = {r["label"]: r for r in rows}
    groups = {}
    for f, group in paired_times(results, quick).items():
        for m in group:
            m.update(curv_err=by[m["label"]]["curv_err"], patch_err=by[m["label"]]["patch_err"])
            by[m["label"]]["time_ratio"] = float(np.median(paired_ratio(m["times"], group[0]["times"])))
        if not by[group[1]["label"]]["world"]:
            groups[f] = group
    verdicts = factor_verdicts(groups)
    for row in rows:
        row.update(row_verdicts(verdicts, row["label"]))
    return rows, verdicts


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _err(row: dict[str, Any], key: str) -> str:
    x = row[key]
    return "n/a" if x is None else _pct(x) if key == "curv_err" else f"{x:.4f} mm"


#: How a setting compares with the baseline of its factor, as the conclusions group them.
CATEGORIES = {
    "worth": "Worth it (on its factor's front, more accurate than the baseline in an error and in neither less, "
             "or as accurate and clearly faster)",
    "beaten": "More accurate than the baseline, but off the front: another value of its factor does better still",
    "same": f"No difference from the baseline (errors within {100 * ERROR_TOLERANCE:g} %, times less than "
            f"{1 / (1 - MIN_GAIN):g} times apart)",
    "never": "Never worth it (another value of the same factor is clearly faster and no less accurate)",
    "trade": "Trades (more accurate than the baseline in one error and less in the other, or faster and less accurate)",
    "worse": "Less accurate than the baseline and not faster",
}


def _category(v: dict[str, Any], better: bool, worse: bool) -> str:
    """Which of :data:`CATEGORIES` a setting's verdict ``v`` falls in, given whether it is more
    accurate than the baseline in some error (``better``) and less in some (``worse``)."""
    if v["never_worth_it"]:
        return "never"
    if better and worse:
        return "trade"
    if worse:
        return "trade" if v["faster"] else "worse"
    if better or v["faster"]:
        return "worth" if v["front_curv"] or v["front_patch"] else "beaten"
    return "same"


def tradeoff_conclusion(rows: Sequence[dict[str, Any]], verdicts: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    """The study's conclusions in words, from its rows (:func:`build_tradeoff`) and verdicts."""
    by = {r["label"]: r for r in rows}
    out = []
    base = by.get(BASELINE)
    if base:
        parts = sorted(((base[f"{st}_ms"], name) for st, name in STAGES.items() if st != "pipeline"), reverse=True)
        total = base["pipeline_ms"]
        out.append(f"**Where the time goes.** At the baseline a scene costs {total:.1f} ms of CPU time (median; "
                   f"quartiles {base['pipeline_q25']:.1f}-{base['pipeline_q75']:.1f} ms): "
                   + ", ".join(f"{name} {ms:.1f} ms ({100 * ms / total:.0f} %)" for ms, name in parts)
                   + f". The {parts[0][1]} stage dominates"
                   + (" (it builds the mesh's ray-casting index before casting the one approach ray, so it grows "
                      "with the mesh, not with any setting of the method)" if parts[0][1] == "snap" else "") + ".")
    choice = [r for r in rows if not r["world"] and r["label"] != BASELINE and r["time_ratio"] is not None]
    if base and choice:
        dear = max(choice, key=lambda r: r["time_ratio"])
        cheap = min(choice, key=lambda r: r["time_ratio"])
        out.append(f"**What settings cost.** The dearest setting is {dear['label']} at {dear['pipeline_ms']:.1f} ms "
                   f"({dear['time_ratio']:.2f} times the baseline's time measured beside it), the cheapest "
                   f"{cheap['label']} at {cheap['pipeline_ms']:.1f} ms ({cheap['time_ratio']:.2f} times).")
    groups: dict[str, list[str]] = {k: [] for k in CATEGORIES}
    for factor, members in verdicts.items():
        for label, v in members.items():
            if v["never_worth_it"]:
                name = label if label != BASELINE else f"{factor} = {BASELINE_VALUES[factor]} (the baseline's)"
                groups["never"].append(f"{name} (beaten by {', '.join(v['beaten_by'])})")
            elif label != BASELINE and base:
                r = by[label]
                better = any(more_accurate(r[k], base[k]) for k in ERRORS)
                worse = not all(no_less_accurate(r[k], base[k]) for k in ERRORS)
                group = _category(v, better, worse)
                speed = ("clearly faster" if v["faster"] else "clearly slower" if v["slower"]
                         else f"less than {1 / (1 - MIN_GAIN):g} times apart: not resolved")
                groups[group].append(label if group == "same" else (
                    f"{label}: curvature error {_err(r, 'curv_err')} (baseline {_err(base, 'curv_err')}), patch error "
                    f"{_err(r, 'patch_err')} ({_err(base, 'patch_err')}), {v['time_ratio']:.2f} times the baseline's "
                    f"time ({speed})"))
    for group, items in groups.items():
        if items or group in ("worth", "never"):
            out.append(f"**{CATEGORIES[group]}**: " + ("; ".join(items) if items else "none") + ".")
    stuck = [r for r in rows if r["converged"] != "yes"]
    if stuck:
        out.append("**Not converged**: " + "; ".join(f"{r['label']}: {r['converged']}" for r in stuck)
                   + ". Its time is that of the capped run, and its errors those of where it stopped.")
    for factor in dict.fromkeys(r["factor"] for r in rows if r["world"]):
        world = [r for r in rows if r["factor"] == factor] + ([{**base, "value": BASELINE_VALUES[factor]}] if base else [])
        world.sort(key=lambda r: float(r["value"]))
        lo, hi = world[0], world[-1]
        if all(r[k] is not None for r in (lo, hi) for k in ("curv_err", "time_ratio")):
            out.append(f"**World condition {factor}**: from {lo['value']} to {hi['value']} the curvature error goes "
                       f"from {_pct(lo['curv_err'])} to {_pct(hi['curv_err'])} and the time from "
                       f"{lo['time_ratio']:.2f} to {hi['time_ratio']:.2f} times the baseline's (snap "
                       f"{lo['snap_ms']:.1f} to {hi['snap_ms']:.1f} ms).")
    return out


def build_tradeoff(report, results: dict[str, dict], cfg: Config) -> dict[str, Any]:
    from .. import report as rp

    rows, verdicts = tradeoff_summary(results, cfg.quick)
    choice = [r for r in rows if not r["world"]]
    world = [r for r in rows if r["world"]]
    n_seeds = len(_seeds(cfg))
    report.section("Speed against accuracy",
                   "One setting changed at a time from the baseline (41-point curves over +-12 mm, automatic "
                   f"per-curve fits, about {DEFAULT_GRID_POINTS} TAGC grid points, BFGS 'fast' minimiser with tolerance "
                   f"{DEFAULT_TOL:g}; world: 1.5 mm mesh, noise 0.02 mm), on the built-in "
                   + " and ".join(s.name for s in TRADEOFF_SHAPES) + f" with {n_seeds} noise realisation(s) each. "
                   f"Every setting ran {REPETITIONS} times, interleaved: repetition 1 of all settings, then "
                   "repetition 2, and so on; within a repetition the factors come in a random order, each as a block "
                   "of the baseline and the factor's values side by side. Times are CPU time of the scene's process "
                   "(one thread), per stage: snap (building the mesh's ray-casting index and casting the approach "
                   "ray), sense, estimate, plain patch, regularised patch, and their total; each repetition's sample "
                   "is the mean over the setting's scenes, and the tables give the median and, in brackets, the "
                   "quartiles over the repetitions. The machine's load moves a scene's CPU time by up to twice, over "
                   "seconds, so settings are compared by the ratios of their times in the same block, repetition by "
                   "repetition ('x baseline' is the median ratio to the baseline's). Errors are against the exact "
                   "surface (medians over the scenes): the relative curvature error and the regularised patch's mean "
                   "|dz| along noise-free verification sections within the patch domain. Settings are compared only "
                   "within their factor, where the baseline is the factor's default value. A setting is 'never worth "
                   "it' when another value of its factor is clearly faster (faster in at least three repetitions of "
                   f"four, the paired ratios' 75th percentile below 1, and their median at least {100 * MIN_GAIN:g} % "
                   f"below 1) and no less accurate (each error at most {100 * ERROR_TOLERANCE:g} % higher); the Pareto "
                   "front of each factor and error keeps the settings that no other value of the factor beats in that "
                   "way, or matches in time while being more accurate by that margin. Noise and mesh resolution are "
                   "conditions of the simulated world, not choices: they are shown in their own table, never on a "
                   "front or in a verdict. A restarted run keeps the timings of its first part, measured under that "
                   "part's load.")
    report.table("tradeoff", choice, [
        rp.Col("factor", "factor"), rp.Col("value", "value"), rp.Col("scenes", "scenes"),
        rp.Col("pipeline_text", "total, median (quartiles) (ms)"), rp.Col("time_ratio", "x baseline", ".2f"),
        rp.Col("curv_err", "rel. curv. error", ".4f"), rp.Col("patch_err", "patch err. (mm)", ".4f"),
        rp.Col("converged", "converged"), rp.Col("front_curv", "front (curv.)"), rp.Col("front_patch", "front (patch)"),
        rp.Col("never_worth_it", "never worth it"), rp.Col("beaten_by", "beaten by (same factor)"),
    ], caption=f"Settings of the method. The baseline belongs to every factor: its front and verdict columns hold "
               f"over all of them. Times: median over {REPETITIONS} interleaved repetitions; 'x baseline': median paired ratio.")
    report.table("tradeoff_world", world, [
        rp.Col("factor", "world condition"), rp.Col("value", "value"), rp.Col("scenes", "scenes"),
        rp.Col("pipeline_text", "total, median (quartiles) (ms)"), rp.Col("time_ratio", "x baseline", ".2f"),
        rp.Col("snap_text", "snap, median (quartiles) (ms)"),
        rp.Col("curv_err", "rel. curv. error", ".4f"), rp.Col("patch_err", "patch err. (mm)", ".4f"),
    ], caption="World conditions (not settings: never on a front, never in a verdict), at the baseline's settings.")
    report.table("tradeoff_stages", rows, [
        rp.Col("factor", "factor"), rp.Col("value", "value"),
        *[rp.Col(f"{st}_text", f"{name} (ms)") for st, name in STAGES.items()],
    ], caption="CPU time per stage and scene: median (quartiles) over the repetitions; every stage of the pipeline.")
    lines = tradeoff_conclusion(rows, verdicts)
    for line in lines:
        report.text(line)
    if rows:
        for key, name in (("curv_err", "relative curvature error"), ("patch_err", "patch error (mm)")):
            report.figure(f"tradeoff_{key}", rp.fig_tradeoff(rows, verdicts, key, name, BASELINE_VALUES),
                          f"{name.capitalize()} against total CPU time per scene, one panel per factor (median, bars "
                          "from the 25th to the 75th percentile); the baseline is the star, filled markers are on "
                          "the factor's front (line), crosses are never worth it (verdicts from the paired ratios, "
                          "not from these bars); world conditions in grey panels.")
    report_failures(report, results, "tr-", "sweep runs that failed")
    never = [r["label"] for r in choice if r["never_worth_it"]]
    return {"never_worth_it": never, "verdicts": verdicts, "conclusion": lines}
