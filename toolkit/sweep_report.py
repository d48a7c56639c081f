"""Summary report of a sweep: error distributions per mesh and setting, error against
curvature and anisotropy, the worst cases with their scene files.

Built with :class:`toolkit.report.Report` (self-contained ``index.html`` with embedded
figures, ``report.md``, ``tables/*.csv``, ``numbers.json``). The error of a scene is
``err_abs = max(|dk1|, |dk2|)`` (1/mm) against the exact curvature on the built-in meshes
and against libigl on the crop for scans (the ``truth`` column says which).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from .report import Col, Report  # noqa: E402
from .verdict import OUTCOMES, RULE  # noqa: E402

if TYPE_CHECKING:
    from .sweep import SweepOutcome

#: Quantiles shown per mesh and setting.
QUANTILES = (0.5, 0.9, 0.99)
#: Worst cases listed.
WORST = 12


def _groups(rows: Sequence[dict[str, Any]]) -> list[tuple[str, str]]:
    return list(dict.fromkeys((r["mesh"], r["setting"]) for r in rows))


def _errs(rows: Sequence[dict[str, Any]], key: str = "err_abs") -> np.ndarray:
    return np.array([r[key] for r in rows if r.get(key) is not None], float)


#: Row statuses, best to worst (see :func:`toolkit.sweep_worker.evaluate_scene`).
STATUSES = ("ok", "flagged", "wrong", "failed")


def status_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per mesh and setting: scenes, ok, flagged, wrong, failed, the verdicts with counts
    (:mod:`toolkit.verdict`, against the truth named in ``verdict_truth``) and the reasons
    with counts."""
    out = []
    for mesh, setting in _groups(rows):
        g = [r for r in rows if r["mesh"] == mesh and r["setting"] == setting]
        reasons: dict[str, int] = {}
        for r in g:
            if r["status"] != "ok" and r.get("reason"):
                for why in str(r["reason"]).split(";"):
                    reasons[why] = reasons.get(why, 0) + 1
        verdicts = {v: sum(r.get("verdict") == v for r in g) for v in OUTCOMES}
        truths = sorted({r["verdict_truth"] for r in g if r.get("verdict_truth")})
        out.append({"mesh": mesh, "setting": setting, "n": len(g), **{st: sum(r["status"] == st for r in g) for st in STATUSES},
                    "verdicts": ", ".join(f"{k} {v}" for k, v in verdicts.items() if v) + (f" (vs {', '.join(truths)})" if truths else "") or "-",
                    "reasons": ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())) or "-"})
    return out


def quantile_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per mesh and setting: quantiles of ``err_abs`` (1/mm), median ``err_rel`` and normal
    error, the percentage of scenes whose error exceeds three of the estimator's own standard
    errors, median total time (ms), over the scenes with an estimate."""
    out = []
    for mesh, setting in _groups(rows):
        g = [r for r in rows if r["mesh"] == mesh and r["setting"] == setting and r.get("err_abs") is not None]
        e = _errs(g)
        row: dict[str, Any] = {"mesh": mesh, "setting": setting, "n": len(g),
                               "truth": ",".join(sorted({r["truth"] for r in g if r.get("truth")})) or "-"}
        for q in QUANTILES:
            row[f"q{int(q * 100)}"] = float(np.quantile(e, q)) if len(e) else None
        row["max"] = float(e.max()) if len(e) else None
        rel = _errs(g, "err_rel")
        row["rel_median"] = float(np.median(rel)) if len(rel) else None
        nd = _errs(g, "err_normal_deg")
        row["normal_deg_median"] = float(np.median(nd)) if len(nd) else None
        z = _errs(g, "err_sigmas")
        row["beyond_3_sigma"] = 100.0 * float(np.mean(z > 3.0)) if len(z) else None
        t = _errs(g, "t_total_s")
        row["time_ms_median"] = 1e3 * float(np.median(t)) if len(t) else None
        out.append(row)
    return out


def _colors(n: int) -> list:
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def fig_histograms(rows: Sequence[dict[str, Any]]) -> Figure:
    """One panel per mesh: histograms of ``err_abs`` (log bins), one outline per setting."""
    meshes = list(dict.fromkeys(r["mesh"] for r in rows))
    settings = list(dict.fromkeys(r["setting"] for r in rows))
    colors = dict(zip(settings, _colors(len(settings))))
    ncol = min(3, len(meshes))
    nrow = int(np.ceil(len(meshes) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol + 0.5, 3.5 * nrow + 0.9), squeeze=False)
    e_all = _errs(rows)
    e_all = e_all[e_all > 0]
    lo, hi = (e_all.min(), e_all.max()) if len(e_all) else (1e-6, 1.0)
    bins = np.logspace(np.log10(lo) - 0.05, np.log10(hi) + 0.05, 26)
    for ax, mesh in zip(axes.ravel(), meshes):
        for s in settings:
            e = _errs([r for r in rows if r["mesh"] == mesh and r["setting"] == s])
            e = e[e > 0]
            if len(e):
                ax.hist(e, bins=bins, histtype="step", lw=1.8, color=colors[s], label=s)
                ax.axvline(np.median(e), color=colors[s], lw=1, ls="--")
        truth = sorted({r["truth"] for r in rows if r["mesh"] == mesh and r.get("truth")})
        ax.set_title(f"{mesh} (vs {', '.join(truth) or '-'})", fontsize=11)
        ax.set_xscale("log")
        ax.set_xlabel("curvature error max(|dk1|, |dk2|) (1/mm)")
        ax.set_ylabel("scenes")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.25)
    for ax in axes.ravel()[len(meshes):]:
        ax.set_visible(False)
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    fig.suptitle("error distributions per mesh (dashed: median of each setting)", fontsize=12)
    fig.tight_layout(rect=(0, 0.06 + 0.025 * ((len(settings) - 1) // 3), 1, 1))
    fig.legend(handles, labels, loc="lower center", ncol=min(3, len(settings)), fontsize=9, frameon=False)
    return fig


def fig_error_vs_geometry(rows: Sequence[dict[str, Any]]) -> Figure:
    """``err_abs`` against the true curvature magnitude and against the anisotropy
    ``|k1 - k2|`` (log-log; colour = mesh, marker = setting)."""
    meshes = list(dict.fromkeys(r["mesh"] for r in rows))
    settings = list(dict.fromkeys(r["setting"] for r in rows))
    colors = dict(zip(meshes, _colors(len(meshes))))
    markers = dict(zip(settings, "osD^v<>pPX*h" * 4))
    fig, axes = plt.subplots(1, 2, figsize=(12.5, 5.0))
    for ax, key, label in ((axes[0], "curvature_mm", "true curvature magnitude max(|k1|, |k2|) (1/mm)"),
                           (axes[1], "anisotropy_mm", "true anisotropy |k1 - k2| (1/mm)")):
        for m in meshes:
            for s in settings:
                g = [r for r in rows if r["mesh"] == m and r["setting"] == s and r.get("err_abs") and r.get(key)]
                if g:
                    ax.scatter([r[key] for r in g], [r["err_abs"] for r in g], s=22, color=colors[m], marker=markers[s],
                               edgecolors="black", linewidths=0.3, alpha=0.85)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(label)
        ax.set_ylabel("curvature error (1/mm)")
        ax.grid(which="both", alpha=0.25)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], ls="", marker="o", color=colors[m], markeredgecolor="black", label=m) for m in meshes]
    handles += [Line2D([], [], ls="", marker=markers[s], color="grey", markeredgecolor="black", label=s) for s in settings]
    fig.suptitle("where the estimator is least accurate (colour: mesh, marker: setting)", fontsize=12)
    rows_legend = int(np.ceil(len(handles) / 4))
    fig.tight_layout(rect=(0, 0.05 * rows_legend + 0.02, 1, 1))
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=9, frameon=False)
    return fig


def worst_rows(rows: Sequence[dict[str, Any]], out: Path, meshes_dir: str | None, n: int = WORST) -> list[dict[str, Any]]:
    """The ``n`` scenes with the largest ``err_abs`` and their re-run commands."""
    ranked = sorted((r for r in rows if r.get("err_abs") is not None), key=lambda r: -r["err_abs"])[:n]
    extra = f" --meshes {meshes_dir}" if meshes_dir else ""
    return [{"scene_id": r["scene_id"], "mesh": r["mesh"], "setting": r["setting"], "status": r["status"],
             "verdict": r.get("verdict"),
             "err_abs": r["err_abs"], "true_k1": r.get("true_k1"), "true_k2": r.get("true_k2"),
             "est_k1": r.get("est_k1"), "est_k2": r.get("est_k2"),
             "rerun": f"touchpatch run {out / r['scene_file']}{extra}"} for r in ranked]


def write_sweep_report(res: "SweepOutcome", folder: str | Path) -> Path:
    """Write the report of a sweep outcome into ``folder``; return its ``index.html``."""
    rows = res.rows
    spec = res.plan.spec
    out = res.plan.out.resolve()
    meshes_dir = res.plan.jobs[0]["meshes_dir"] if res.plan.jobs else None
    rep = Report(f"Sweep {spec.name}: {len(rows)} scenes", folder)
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    rep.section("Overview", (
        f"Spec {spec.path} ({len(res.plan.meshes)} meshes, {len(spec.settings)} settings). "
        f"{len(rows)} of {len(res.plan.jobs)} scenes stored: " + ", ".join(f"{k} {v}" for k, v in counts.items()) + "." + ("" if res.complete else " **The sweep is incomplete: run it again to continue.**")
        + f" This run computed {res.ran} scenes in {res.wall_s:.1f} s ({res.engine}, {res.workers} workers)."))
    rep.text("Error = max(|k1 - k1 true|, |k2 - k2 true|) in 1/mm, against the exact curvature on built-in meshes and "
             "against libigl (on a crop of the mesh) for scans, where the figure includes libigl's own error on the scan "
             "(on the built-in meshes, libigl_minus_exact in the results measures it). Every scene file is in scenes/ and "
             "runs alone with touchpatch run.")
    rep.table("points", [{"mesh": m.label, "faces": m.faces, "holes": m.holes, "points": len(m.selection),
                          "min_dist": m.selection.min_distance_mm, **m.selection.skipped} for m in res.plan.meshes],
              [Col("mesh", "mesh"), Col("faces", "faces"), Col("holes", "holes"), Col("points", "points"),
               Col("min_dist", "min spacing (mm)", ".1f"), Col("oblique", "skipped: oblique"),
               Col("unreachable", "unreachable"), Col("near_boundary", "near hole/edge"),
               Col("curve_leaves_surface", "curves leave surface")],
              "reference points per mesh (farthest-point sampling of reachable, non-oblique candidates)")
    rep.section("Outcomes", "Every estimate is judged against the truth (exact on built-in meshes; libigl on a crop "
                "of the mesh for scans, itself not exact): " + RULE.describe().split(" A patch is")[0] + " Status ok: "
                "accurate and no flag; flagged: a flag (umbilic, ill-conditioned, incomplete curves, patch not converged) "
                "or a verdict flagged, overconfident or not measured; wrong: a FAILURE verdict (silently wrong); failed: "
                "the scene raised (no estimate).")
    rep.table("status", status_rows(rows), [Col("mesh", "mesh"), Col("setting", "setting"), Col("n", "scenes"),
                                            *(Col(st, st) for st in STATUSES), Col("verdicts", "verdicts"),
                                            Col("reasons", "reasons (flags, verdicts and failures)")],
              "status per mesh and setting")
    rep.section("Error distributions")
    rep.table("quantiles", quantile_rows(rows), [
        Col("mesh", "mesh"), Col("setting", "setting"), Col("n", "n"), Col("truth", "truth"),
        Col("q50", "median (1/mm)", ".2e"), Col("q90", "90 % (1/mm)", ".2e"), Col("q99", "99 % (1/mm)", ".2e"),
        Col("max", "max (1/mm)", ".2e"), Col("rel_median", "median rel.", ".3f"),
        Col("normal_deg_median", "median normal err (deg)", ".3f"),
        Col("beyond_3_sigma", "error > 3 own std (%)", ".0f"), Col("time_ms_median", "median time (ms)", ".0f")],
        "curvature error quantiles over the scenes with an estimate; 'error > 3 own std': scenes whose error exceeds "
        "three of the estimator's own standard errors (noise-free scenes: the mesh's facets, not noise, dominate)")
    if any(r.get("err_abs") for r in rows):
        rep.figure("histograms", fig_histograms(rows), "Histograms of the curvature error per mesh, one outline per setting.")
        rep.figure("error_vs_geometry", fig_error_vs_geometry(rows),
                   "Curvature error against the true curvature magnitude (left) and the anisotropy |k1 - k2| (right).")
    rep.section("Worst cases", "Largest errors; each line's command re-runs that scene alone.")
    rep.table("worst", worst_rows(rows, out, meshes_dir), [
        Col("scene_id", "scene"), Col("mesh", "mesh"), Col("setting", "setting"), Col("status", "status"),
        Col("verdict", "verdict"), Col("err_abs", "error (1/mm)", ".3e"), Col("true_k1", "k1 true", ".4f"), Col("true_k2", "k2 true", ".4f"),
        Col("est_k1", "k1 est", ".4f"), Col("est_k2", "k2 est", ".4f"), Col("rerun", "re-run")])
    failed = [r for r in rows if r["status"] == "failed"]
    if failed:
        rep.failures("Failed scenes", [{"key": f"{r['scene_id']} ({r['scene_file']})", "error_type": r["reason"],
                                        "error": r.get("message") or ""} for r in failed[:50]])
    rep.data("results", rows)
    return rep.write({"sweep": spec.name, "complete": res.complete, "scenes": len(res.plan.jobs)})
