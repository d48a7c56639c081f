"""The default estimator against every candidate, an oracle and the statistical floor (the
default-estimator issue's targets), printed.

Two sets of scenes, each at 11, 41 and 101 points per curve and noise 0, 0.005, 0.01, 0.02 and
0.05 mm (a cell is one point count and one noise level):

- analytic: fresh random scenes drawn as the estimator benchmark's (``scenes()`` of
  ``bench_estimator.py``, another seed): ellipsoids, tori at outer and inner points and
  quartic graphs in random poses, three sections about 60 deg apart tilted up to 25 deg,
  half length min(15 mm, 0.35 / max|k|), exact contacts plus isotropic Gaussian noise of
  that sigma per coordinate (the same scenes in every cell, the noise drawn per cell);
- meshes: the estimator comparison's (``toolkit.studies.compare``): the built-in meshes
  (1.5 mm edges) at their reference points, planes 0/60/120 deg tilted 0/10/-10 deg, traced
  by the ray-casting sensor with the scene's own sensor noise and seeds 1-5 (seed 1 alone at
  noise 0), against the exact curvature of the analytic surface. Their curves are traced
  once per cell and run (``toolkit.scene.sense_scene``, the pipeline's own sensing; about
  15 ms a scene), not cached on disk.

The candidates (:data:`CANDIDATES`): the thesis's per-curve estimate (each curve choosing its
own fit), osculating jets of degree 2, 3, 4 and 6 over all points, and the per-curve estimate
with every curve's fit fixed to degree 2, 3, 4 or 6 over half windows of 1/4, 1/2, 3/4 and 1
of the curve's half length. A candidate that raises on a scene has error inf there. The
relative error is max(|dk1|, |dk2|) / max(|k1|, |k2|) of the truth.

Figures, each with its target printed MET / NOT MET:

1. never beaten: per cell, every candidate's median and 90th percentile relative error and
   the default's; the default's must be no worse than the best candidate's in both (each
   loss is printed with a paired-bootstrap 95% interval of its size, and counted as resolved
   by the cell's scenes only when that interval excludes zero);
2. close to an oracle that picks, per scene and knowing the truth, the best candidate: the
   default's median within 1.25 times the oracle's, per noise level (pooled over points);
3. close to the statistical floor (analytic scenes): the RMS errors of k1 and k2 of every
   estimator as multiples of the RMS Cramér-Rao bound (``toolkit.bounds``, at the scene's
   exact contacts and noise under the local polynomial model of ``truth_degree``); within
   2x at 0.01 mm on 101-point curves, with a 90th percentile relative error of 1% there;
4. exact data stay exact: the default's noise-free 90th percentile <= 1e-5 (analytic);
5. honest errors: |dk_i| <= 2 k_i_std in about 95% of the noisy analytic scenes, never
   beyond 5 k_i_std;
6. speed, one core: the default on three 41-point curves (< 2 ms) and on three 1,001-point
   curves (< 20 ms), interleaved call by call with the per-curve estimate as baseline.

Seeded: two runs print the same figures, timings aside.

    python benchmarks/bench_default.py [--cases N] [--quick] [--no-meshes]
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")  # one core, as the speed target says

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import zlib  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Callable, Sequence  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's toolkit, not an installed one

import numpy as np  # noqa: E402

from toolkit import analytic, estimate_curvature  # noqa: E402
from toolkit.bounds import CurvatureBound, statistical_floor  # noqa: E402
from toolkit.curves import DataCurve  # noqa: E402
from toolkit.geometry import frame_matrix, unit  # noqa: E402
from toolkit.jets import osculating_jet  # noqa: E402

NOISES = (0.0, 0.005, 0.01, 0.02, 0.05)
POINTS = (11, 41, 101)
JET_DEGREES = (2, 3, 4, 6)
FIT_DEGREES = (2, 3, 4, 6)
#: Fixed half windows of the per-curve fit, as fractions of the curve's half length.
WINDOWS = (0.25, 0.5, 0.75, 1.0)
#: Noise realisations per built-in mesh (as the comparison study's five seeds).
MESH_SEEDS = 5
SEED = 2026  # the analytic scenes: not bench_estimator's seed 7

#: A candidate beats the default only by more than this (relative error): noise-free errors
#: below it are at the exact curves' own precision (Newton-projected contacts).
TIE = 1e-9
#: Bootstrap resamples of a cell's scenes for the uncertainty of a loss (paired: the default
#: and the candidate that beat it on the same resampled scenes).
BOOTSTRAP = 2000
TARGET_ORACLE = 1.25
TARGET_FLOOR, FLOOR_CELL, TARGET_FLOOR_P90 = 2.0, (101, 0.01), 0.01
TARGET_EXACT = 1e-5
#: Draws per scene of the estimator at the Cramér-Rao bound (:func:`_at_bound`).
AT_BOUND_DRAWS = 400
#: |dk| within COVER_SIGMAS standard errors in TARGET_COVER +- COVER_SLACK of the cases, none beyond MAX_SIGMAS.
COVER_SIGMAS, TARGET_COVER, COVER_SLACK, MAX_SIGMAS = 2.0, 0.95, 0.03, 5.0
SPEED_TARGETS_MS = {41: 2.0, 1001: 20.0}

PER_CURVE = {"estimator": "per-curve"}
DEFAULT = "default"


# ----------------------------------------------------------------------------- scenes


@dataclass
class Case:
    """One scene's data curves and truth.

    ``exact_points`` (n, 3) are the noise-free contacts (analytic scenes; None on meshes),
    ``curve_index`` (n,) says whose curve each is and ``frame`` (4, 4) is the true Darboux
    frame (columns d1, d2, normal, p), for the Cramér-Rao bound.
    """

    source: str
    label: str
    curves: list[DataCurve]
    p: np.ndarray
    half: float
    noise: float
    k1: float
    k2: float
    exact_points: np.ndarray | None = None
    curve_index: np.ndarray | None = None
    frame: np.ndarray | None = None

    @property
    def outward(self) -> np.ndarray:
        """What an estimator sees of the outer side: minus the curves' mean approach."""
        return -unit(np.sum([c.approach for c in self.curves], axis=0))

    @property
    def points(self) -> np.ndarray:
        return np.vstack([c.points for c in self.curves])


@dataclass
class Outcome:
    """Every estimator's errors on one :class:`Case` (1/mm; nan where it raised, and a
    relative error of inf), the default's and the per-curve estimate's reported standard
    errors, and the Cramér-Rao bound (None without noise or where the layout has none)."""

    source: str
    label: str
    points: int
    noise: float
    rel: dict[str, float] = field(default_factory=dict)
    dk: dict[str, tuple[float, float]] = field(default_factory=dict)
    std: dict[str, tuple[float, float]] = field(default_factory=dict)
    bound: tuple[float, float] | None = None
    at_bound: np.ndarray | None = None


def _bench_estimator():
    spec = importlib.util.spec_from_file_location("bench_estimator", Path(__file__).with_name("bench_estimator.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def analytic_cases(n_cases: int, points: int, noises: Sequence[float]):
    """Per scene of bench_estimator's ``scenes()`` (seed :data:`SEED`), its :class:`Case` at
    each of ``noises``: the same exact contacts, noise of its own per (scene, points, noise)."""
    for i, (family, surface, p, exact, kmax, az, tilts, _) in enumerate(_bench_estimator().scenes(n_cases, seed=SEED)):
        half = min(15.0, 0.35 / kmax)
        curves = analytic.exact_curves(surface, p, az, tilts, half, points)
        pts = np.vstack([c.points for c in curves])
        index = np.repeat(np.arange(len(curves)), [len(c.points) for c in curves])
        out = []
        for noise in noises:
            rng = np.random.default_rng([SEED, i, points, int(round(noise * 1e4))])
            noisy = [c.with_points(c.points + rng.normal(0.0, noise, c.points.shape)) for c in curves] if noise else curves
            out.append(Case("analytic", family, noisy, p, half, noise, float(exact.k1[0]), float(exact.k2[0]),
                            pts, index, frame_matrix(exact.d1[0], exact.d2[0], exact.normal[0], p)))
        yield out


def mesh_cases(points: int, noise: float, seeds: int, shapes=None):
    """The comparison study's scenes of the built-in meshes at ``points`` and ``noise``
    (seed 1 alone when noise-free), traced by :func:`toolkit.scene.sense_scene`; scenes whose
    sensing fails are skipped (the tables give each cell's count)."""
    from toolkit.scene import configured_sensor, sense_scene, validate_scene
    from toolkit.sensing import SensingError
    from toolkit.studies.common import BUILTIN_SHAPES, scene_for, scene_mesh

    for shape in shapes or BUILTIN_SHAPES:
        for seed in range(1, (1 if noise == 0 else seeds) + 1):
            sc = validate_scene(scene_for(shape, None, points_per_curve=points, noise_mm=noise, seed=seed,
                                          verify_curves=0), f"<{shape.name}>")
            mesh = scene_mesh(sc)
            try:
                run = sense_scene(sc, mesh, configured_sensor(sc, mesh, 1), libigl=False)
            except SensingError:
                continue
            yield Case("meshes", shape.name, run.data, run.reference, shape.half_length_mm, noise,
                       run.exact.k1, run.exact.k2)


# ----------------------------------------------------------------------------- candidates


def _per_curve(**kw) -> Callable[[Case], Any]:
    return lambda c: estimate_curvature(c.curves, c.p, **PER_CURVE, **kw)


def _fixed(degree: int, window: float) -> Callable[[Case], Any]:
    return lambda c: estimate_curvature(c.curves, c.p, **PER_CURVE, degree=degree, half_window=window * c.half)


def _jet(degree: int) -> Callable[[Case], Any]:
    return lambda c: osculating_jet(c.points, c.p, c.outward, degree)


#: Every candidate the default is measured against: name -> estimator of a Case (returning
#: an object or dict with k1, k2).
CANDIDATES: dict[str, Callable[[Case], Any]] = {
    "per-curve (auto)": _per_curve(),
    **{f"jet degree {d}": _jet(d) for d in JET_DEGREES},
    **{f"per-curve deg {d}, window {w:g} L": _fixed(d, w) for d in FIT_DEGREES for w in WINDOWS},
}
ESTIMATORS = (DEFAULT, *CANDIDATES)


def _k(est: Any, name: str) -> float:
    return float(est[name] if isinstance(est, dict) else getattr(est, name))


def _bound(case: Case) -> CurvatureBound | None:
    if case.exact_points is None or not case.noise:
        return None
    try:
        return statistical_floor(case.exact_points, case.curve_index, case.frame, case.k1, case.k2, case.noise)
    except ValueError:  # a layout the model cannot estimate from: no bound (the floor's counts show it)
        return None


def _at_bound(bound: CurvatureBound, scale: float, seed: Sequence[int]) -> np.ndarray:
    """Relative errors of :data:`AT_BOUND_DRAWS` draws of an estimator at the bound: unbiased,
    Gaussian, with the bound's covariance of (k1, k2) (what an efficient estimator reaches)."""
    dk = np.random.default_rng(seed).multivariate_normal([0.0, 0.0], bound.covariance, AT_BOUND_DRAWS)
    return np.max(np.abs(dk), axis=1) / scale


def evaluate(case: Case, points: int) -> Outcome:
    """Every estimator of :data:`ESTIMATORS` on ``case``."""
    b = _bound(case)
    scale = max(abs(case.k1), abs(case.k2))
    out = Outcome(case.source, case.label, points, case.noise, bound=None if b is None else (b.k1_std, b.k2_std),
                  at_bound=None if b is None else _at_bound(b, scale, [SEED, points, zlib.crc32(case.label.encode())]))
    for name in ESTIMATORS:
        try:
            est = estimate_curvature(case.curves, case.p) if name == DEFAULT else CANDIDATES[name](case)
            dk = (_k(est, "k1") - case.k1, _k(est, "k2") - case.k2)
        except (ValueError, np.linalg.LinAlgError):  # DegenerateSampling is a ValueError
            out.dk[name], out.rel[name] = (np.nan, np.nan), np.inf
            continue
        out.dk[name] = dk
        rel = max(abs(dk[0]), abs(dk[1])) / scale
        out.rel[name] = rel if np.isfinite(rel) else np.inf
        if name in (DEFAULT, "per-curve (auto)"):
            out.std[name] = (float(est.k1_std), float(est.k2_std))
    return out


def collect(n_cases: int, points: Sequence[int], noises: Sequence[float], meshes: bool, mesh_seeds: int,
            shapes=None) -> list[Outcome]:
    """The :class:`Outcome` of every scene of every cell."""
    outcomes = []
    for pts in points:
        for per_noise in analytic_cases(n_cases, pts, noises):
            outcomes += [evaluate(c, pts) for c in per_noise]
        if meshes:
            for noise in noises:
                outcomes += [evaluate(c, pts) for c in mesh_cases(pts, noise, mesh_seeds, shapes)]
    return outcomes


# ----------------------------------------------------------------------------- figures


def _cell(outcomes: list[Outcome], source: str, points: int | None, noise: float) -> list[Outcome]:
    return [o for o in outcomes if o.source == source and o.noise == noise and (points is None or o.points == points)]


def _rel(cell: list[Outcome], name: str) -> np.ndarray:
    return np.array([o.rel[name] for o in cell])


def _stats(rel: np.ndarray) -> tuple[float, float]:
    """Median and 90th percentile; inf (a raise) stays inf instead of interpolating to nan."""
    q = np.percentile(np.minimum(rel, 1e300), [50, 90])
    q[q >= 1e300] = np.inf
    return float(q[0]), float(q[1])


def _fmt(x: float) -> str:
    return f"{x:8.1e}" if np.isfinite(x) else f"{'inf':>8s}"


def _verdict(ok: bool) -> str:
    return "MET" if ok else "NOT MET"


def never_beaten(outcomes: list[Outcome], source: str, points: Sequence[int], noises: Sequence[float]) -> bool:
    """Target 1: per cell, the default's median and p90 no worse than any candidate's; each
    loss with its paired-bootstrap interval (:func:`_loss_interval`)."""
    met_all = True
    losses = resolved_losses = 0
    for pts in points:
        cells = {nz: _cell(outcomes, source, pts, nz) for nz in noises}
        cells = {nz: c for nz, c in cells.items() if c}
        if not cells:
            continue
        sizes = ", ".join(f"{len(c)} at {nz:g} mm" for nz, c in cells.items())
        print(f"\n[{source}] {pts} points per curve: median / p90 relative error (scenes: {sizes})")
        head = "".join(f"  {f'noise {nz:g} mm':>17s}" for nz in cells)
        print(f"  {'estimator':34s}{head}  {'raised':>7s}")
        for name in ESTIMATORS:
            row = "".join(f"  {_fmt(m)} {_fmt(p)}" for m, p in (_stats(_rel(c, name)) for c in cells.values()))
            raised = sum(int(np.isinf(_rel(c, name)).sum()) for c in cells.values())
            total = sum(len(c) for c in cells.values())
            print(f"  {name:34s}{row}  {raised:>3d}/{total}")
        for nz, c in cells.items():
            med, p90 = _stats(_rel(c, DEFAULT))
            stats = {name: _stats(_rel(c, name)) for name in CANDIDATES}
            best_med = min(stats, key=lambda n: stats[n][0])
            best_p90 = min(stats, key=lambda n: stats[n][1])
            beaten_med, beaten_p90 = med > stats[best_med][0] + TIE, p90 > stats[best_p90][1] + TIE
            ok = not (beaten_med or beaten_p90)
            met_all &= ok
            why = ""
            if not ok:
                parts = []
                for beaten, q, best, mine in ((beaten_med, 0, best_med, med), (beaten_p90, 1, best_p90, p90)):
                    if beaten:
                        lo, hi = _loss_interval(_rel(c, DEFAULT), _rel(c, best), q)
                        resolved = "resolved" if lo > 0 else "within the noise"
                        losses += 1
                        resolved_losses += lo > 0
                        parts.append(f"on {('median', 'p90')[q]} by {best}: {stats[best][q]:.2e} < {mine:.2e}, "
                                     f"{resolved}: 95% interval of the excess {lo:+.1e} .. {hi:+.1e}")
                why = f" (beaten {'; '.join(parts)})"
            print(f"  {pts} points, noise {nz:g} mm: never beaten: {_verdict(ok)}{why}")
    print(f"  [{source}] losses (a cell's median or p90): {losses}, of which resolved by the cell's scenes "
          f"(95% interval of the excess above 0): {resolved_losses}")
    return met_all


def _loss_interval(mine: np.ndarray, theirs: np.ndarray, q: int) -> tuple[float, float]:
    """95% paired-bootstrap interval of (the default's statistic ``q``, 0 median or 1 p90)
    less the candidate's, over resampled scenes of one cell. A loss whose interval holds 0
    is not resolved by the cell's scenes. (The candidate was picked as the best on these same
    scenes, so even the interval flatters it.)"""
    rng = np.random.default_rng(SEED)
    pick = rng.integers(0, len(mine), size=(BOOTSTRAP, len(mine)))
    level = (50, 90)[q]
    diff = (np.percentile(np.minimum(mine[pick], 1e300), level, axis=1)
            - np.percentile(np.minimum(theirs[pick], 1e300), level, axis=1))
    lo, hi = np.percentile(diff, [2.5, 97.5])
    return float(lo), float(hi)


def _oracle(cell: list[Outcome]) -> np.ndarray:
    return np.array([min(o.rel[n] for n in CANDIDATES) for o in cell])


def oracle(outcomes: list[Outcome], source: str, points: Sequence[int], noises: Sequence[float]) -> bool:
    """Target 2: the default's median within :data:`TARGET_ORACLE` of the per-scene oracle's."""
    print(f"\n[{source}] default median / oracle median (the oracle: per scene the best candidate, knowing the truth)")
    if source == "analytic":
        print("  (at bound: the median of an estimator at the Cramér-Rao bound, unbiased and Gaussian, on the same "
              "scenes: an oracle below it by more than the target is out of reach of any unbiased estimator)")
    print(f"  {'noise mm':>8s}" + "".join(f"  {f'{p} pts':>8s}" for p in points)
          + f"  {'pooled':>8s}  {'default':>8s}  {'oracle':>8s}  {'at bound':>8s}  within {TARGET_ORACLE:g}x")
    met_all = True
    for nz in noises:
        pooled = _cell(outcomes, source, None, nz)
        if not pooled:
            continue
        ratios = []
        for pts in points:
            c = _cell(outcomes, source, pts, nz)
            ratios.append(_stats(_rel(c, DEFAULT))[0] / _stats(_oracle(c))[0] if c else np.nan)
        d, o = _stats(_rel(pooled, DEFAULT))[0], _stats(_oracle(pooled))[0]
        ok = d <= TARGET_ORACLE * o
        met_all &= ok
        draws = [o.at_bound for o in pooled if o.at_bound is not None]
        at = _fmt(float(np.median(np.concatenate(draws)))) if draws else f"{'-':>8s}"
        print(f"  {nz:8g}" + "".join(f"  {r:8.2f}" for r in ratios) + f"  {d / o:8.2f}  {_fmt(d)}  {_fmt(o)}  {at}  {_verdict(ok)}")
    return met_all


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else np.nan


def floor(outcomes: list[Outcome], points: Sequence[int], noises: Sequence[float]) -> bool | None:
    """Target 3: RMS errors of k1, k2 as multiples of the RMS Cramér-Rao bound (analytic)."""
    print("\n[analytic] close to the statistical floor: RMS error of k1 / k2 over the cell's scenes, as a multiple "
          "of the RMS Cramér-Rao bound")
    noisy = [nz for nz in noises if nz]
    met = None
    for pts in points:
        cells = {nz: [o for o in _cell(outcomes, "analytic", pts, nz) if o.bound is not None] for nz in noisy}
        cells = {nz: c for nz, c in cells.items() if c}
        if not cells:
            continue
        sizes = ", ".join(f"{len(c)} of {len(_cell(outcomes, 'analytic', pts, nz))} at {nz:g} mm" for nz, c in cells.items())
        print(f"  {pts} points per curve (scenes with a bound: {sizes})")
        print(f"    {'estimator':34s}" + "".join(f"  {f'{nz:g} mm':>15s}" for nz in cells))
        bound = {nz: (_rms(np.array([o.bound[0] for o in c])), _rms(np.array([o.bound[1] for o in c])))
                 for nz, c in cells.items()}
        print(f"    {'RMS bound k1 / k2 (1/mm)':34s}" + "".join(f"  {f'{b[0]:.1e}/{b[1]:.1e}':>15s}" for b in bound.values()))
        for name in ESTIMATORS:
            row = ""
            for nz, c in cells.items():
                dk = np.array([o.dk[name] for o in c])
                r1, r2 = _rms(dk[:, 0]) / bound[nz][0], _rms(dk[:, 1]) / bound[nz][1]
                row += f"  {f'{r1:.2f}/{r2:.2f}':>15s}" if np.isfinite(r1) and np.isfinite(r2) else f"  {'raised':>15s}"
            print(f"    {name:34s}{row}")
    pts, nz = FLOOR_CELL
    c = [o for o in _cell(outcomes, "analytic", pts, nz) if o.bound is not None]
    if c:
        dk = np.array([o.dk[DEFAULT] for o in c])
        r1 = _rms(dk[:, 0]) / _rms(np.array([o.bound[0] for o in c]))
        r2 = _rms(dk[:, 1]) / _rms(np.array([o.bound[1] for o in c]))
        p90 = _stats(_rel(c, DEFAULT))[1]
        at_p90 = float(np.percentile(np.concatenate([o.at_bound for o in c]), 90))
        met = bool(r1 <= TARGET_FLOOR and r2 <= TARGET_FLOOR and p90 <= TARGET_FLOOR_P90)
        print(f"  at {nz:g} mm, {pts} points: default RMS k1 {r1:.2f}x, k2 {r2:.2f}x the bound (target <= "
              f"{TARGET_FLOOR:g}x), p90 relative error {p90:.2e} (target <= {TARGET_FLOOR_P90:g}; an estimator at the "
              f"bound, unbiased and Gaussian: {at_p90:.2e}): {_verdict(met)}")
    return met


def exact(outcomes: list[Outcome], sources: Sequence[str]) -> bool | None:
    """Target 4: noise-free p90 of the default <= :data:`TARGET_EXACT` (on the analytic
    scenes; the meshes' noise-free curves are not exact data, shown for information)."""
    met = None
    print("\nexact data stay exact: noise-free p90 relative error of the default")
    for source in sources:
        c = _cell(outcomes, source, None, 0.0)
        if not c:
            continue
        line = "  ".join(f"{p} pts {_stats(_rel(_cell(c, source, p, 0.0), DEFAULT))[1]:.2e}"
                         for p in sorted({o.points for o in c}))
        p90 = _stats(_rel(c, DEFAULT))[1]
        if source == "analytic":
            met = p90 <= TARGET_EXACT
            print(f"  [{source}] {line}; all {p90:.2e} (target <= {TARGET_EXACT:g}): {_verdict(met)}")
        else:
            print(f"  [{source}] {line}; all {p90:.2e} (curves on a 1.5 mm mesh, not exact data: no target)")
    return met


def honest(outcomes: list[Outcome], sources: Sequence[str]) -> bool | None:
    """Target 5: the reported k1_std, k2_std cover the actual errors (noisy analytic scenes;
    the meshes, biased by their facets, for information)."""
    met = None
    print(f"\nhonest errors: |dk_i| / k_i_std over the noisy scenes (k1 and k2 pooled): within {COVER_SIGMAS:g} "
          f"(target {TARGET_COVER:.0%} +- {COVER_SLACK:.0%}), beyond {MAX_SIGMAS:g} (target none)")
    for source in sources:
        noisy = [o for o in outcomes if o.source == source and o.noise > 0]
        for name in (DEFAULT, "per-curve (auto)"):
            z = np.array([abs(d) / s if s > 0 else np.inf for o in noisy if name in o.std
                          for d, s in zip(o.dk[name], o.std[name])])
            if not len(z):
                continue
            raised = sum(name not in o.std for o in noisy)
            within, beyond, worst = float(np.mean(z <= COVER_SIGMAS)), int(np.sum(z > MAX_SIGMAS)), float(np.max(z))
            line = f"  [{source}] {name:18s} {within:6.1%} within, {beyond} of {len(z)} beyond, worst {worst:.1f}x"
            line += f" ({raised} scenes raised, left out)" if raised else ""
            if source == "analytic" and name == DEFAULT:
                met = bool(abs(within - TARGET_COVER) <= COVER_SLACK and beyond == 0)
                line += f": {_verdict(met)}"
            print(line)
    return met


def speed(rounds: int) -> bool:
    """Target 6: median ms of the default and the per-curve estimate, calls interleaved on
    the same curves (one scene of each analytic family, noise 0.01 mm)."""
    print(f"\nspeed, one core: ms per call, median (25th-75th percentile), {rounds} interleaved rounds on each of "
          f"{len(analytic.FAMILIES)} scenes")
    met_all = True
    scenes = list(_bench_estimator().scenes(len(analytic.FAMILIES), seed=SEED))
    for n_pts, target in SPEED_TARGETS_MS.items():
        times: dict[str, list[float]] = {DEFAULT: [], "per-curve": []}
        calls = {DEFAULT: lambda c, p: estimate_curvature(c, p),
                 "per-curve": lambda c, p: estimate_curvature(c, p, **PER_CURVE)}
        for i, (_, surface, p, _, kmax, az, tilts, _) in enumerate(scenes):
            rng = np.random.default_rng([SEED, i, n_pts])
            curves = [c.with_points(c.points + rng.normal(0.0, 0.01, c.points.shape))
                      for c in analytic.exact_curves(surface, p, az, tilts, min(15.0, 0.35 / kmax), n_pts)]
            for fn in calls.values():
                fn(curves, p)  # warm up
            for _ in range(rounds):
                for name, fn in calls.items():
                    t = time.perf_counter()
                    fn(curves, p)
                    times[name].append(1e3 * (time.perf_counter() - t))
        q = {name: np.percentile(t, [25, 50, 75]) for name, t in times.items()}
        ok = q[DEFAULT][1] < target
        met_all &= ok
        print(f"  {n_pts:5d} points per curve: default {q[DEFAULT][1]:.2f} ({q[DEFAULT][0]:.2f}-{q[DEFAULT][2]:.2f}) ms, "
              f"per-curve {q['per-curve'][1]:.2f} ({q['per-curve'][0]:.2f}-{q['per-curve'][2]:.2f}) ms, "
              f"default / per-curve {q[DEFAULT][1] / q['per-curve'][1]:.2f}; target < {target:g} ms: {_verdict(ok)}")
    return met_all


def benchmark(n_cases: int, points: Sequence[int] = POINTS, noises: Sequence[float] = NOISES, meshes: bool = True,
              mesh_seeds: int = MESH_SEEDS, shapes=None, speed_rounds: int = 100) -> dict[str, Any]:
    """Run and print every figure; return the targets' verdicts (None: not measured) and
    the outcomes."""
    t0 = time.perf_counter()
    print("default: estimate_curvature(curves, p); per-curve: estimate_curvature(curves, p, estimator='per-curve')")
    print(f"{n_cases} analytic scenes per cell" + (f"; the built-in meshes with {mesh_seeds} seed(s) per noisy cell"
                                                   if meshes else "; no meshes (--no-meshes)"))
    outcomes = collect(n_cases, points, noises, meshes, mesh_seeds, shapes)
    sources = ("analytic", "meshes") if meshes else ("analytic",)
    verdicts: dict[str, Any] = {}
    verdicts["never_beaten"] = all([never_beaten(outcomes, s, points, noises) for s in sources])
    verdicts["oracle"] = all([oracle(outcomes, s, points, noises) for s in sources])
    verdicts["floor"] = floor(outcomes, points, noises)
    verdicts["exact"] = exact(outcomes, sources)
    verdicts["honest"] = honest(outcomes, sources)
    t_acc = time.perf_counter() - t0
    verdicts["speed"] = speed(speed_rounds) if speed_rounds else None
    print(f"\nsummary: " + ", ".join(f"{k} {'-' if v is None else _verdict(v)}" for k, v in verdicts.items()))
    print(f"time: accuracy {t_acc:.0f} s, total {time.perf_counter() - t0:.0f} s")
    return {"verdicts": verdicts, "outcomes": outcomes}


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=None, help="analytic scenes per cell (default 100, 4 with --quick)")
    parser.add_argument("--quick", action="store_true", help="a small run for checking")
    parser.add_argument("--no-meshes", action="store_true", help="skip the built-in meshes' scenes")
    args = parser.parse_args(argv)
    cases = args.cases or (4 if args.quick else 100)
    benchmark(cases, meshes=not args.no_meshes, mesh_seeds=1 if args.quick else MESH_SEEDS,
              speed_rounds=10 if args.quick else 100)


if __name__ == "__main__":
    main()
