"""Summary report of a sweep: outcomes and error distributions per mesh and setting, error
against curvature and anisotropy, the worst cases with their scene files.

Built with :class:`toolkit.report.Report` (self-contained ``index.html`` with embedded
figures, ``report.md``, ``tables/*.csv``, ``numbers.json``). The error of a scene is
``err_abs = max(|dk1|, |dk2|)`` (1/mm) against the exact curvature on the built-in meshes
and against libigl on the crop for scans (the ``truth`` column says which).

The report works from aggregates: it reads only the columns it needs from the merged table
(:func:`toolkit.execution.store.read_columns`, one column at a time from Parquet) into numpy
arrays, groups them by mesh and setting, and reads full rows only for the few worst and
failed scenes it lists. Its tables and ``numbers.json`` hold one row per mesh and setting,
never one per scene (every scene is in the results table). The figures keep a bounded size
whatever the number of meshes and settings: box plots per mesh and per setting, a map of
mesh x setting, and the error against geometry encoded by status, none with a legend that
grows with the sweep. Histograms per mesh are added for small sweeps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm, Normalize  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullFormatter  # noqa: E402

from ..report import Col, Report  # noqa: E402
from ..execution.store import read_columns, take_rows  # noqa: E402
from ..verdict import OUTCOMES, RULE  # noqa: E402

#: Quantiles shown per mesh and setting.
QUANTILES = (0.5, 0.9, 0.99)
#: Worst cases listed.
WORST = 12
#: Failed scenes listed with their messages.
FAILED_LISTED = 50
#: Row statuses, best to worst (see :func:`toolkit.sweep.worker.evaluate_scene`).
STATUSES = ("ok", "flagged", "wrong", "failed")
#: Histograms per mesh (one outline per setting) are drawn up to these counts; beyond, the
#: box plots and the map carry the distributions.
HIST_MAX_MESHES = 9
HIST_MAX_SETTINGS = 10
#: Largest figure size (inches) of the figures whose content grows with the sweep.
MAX_WIDTH_IN = 15.0
MAX_HEIGHT_IN = 11.0

#: Columns of the results table the report reads (all rows), besides the few full rows.
STRING_COLUMNS = ("scene_id", "mesh", "setting", "status", "reason", "verdict", "verdict_truth", "truth")
NUMBER_COLUMNS = ("err_abs", "err_rel", "err_normal_deg", "err_sigmas", "t_total_s", "curvature_mm", "anisotropy_mm")


class SweepResult(Protocol):
    """What the report reads of a sweep's outcome (:class:`toolkit.sweep.SweepOutcome`;
    duck-typed so that this module does not import the sweep)."""

    plan: Any  # .spec (.name, .path, .settings), .out, .jobs, .meshes
    table: Path | None
    complete: bool
    ran: int
    wall_s: float
    engine: str
    workers: int
    interrupted: bool


# ----------------------------------------------------------------------------- columns


@dataclass
class Columns:
    """The columns of a results table the report needs, as numpy arrays of one length.

    ``mesh``, ``setting`` and ``status`` are integer codes into ``meshes``, ``settings`` and
    :data:`STATUSES`; the other string columns are object arrays (None where missing); the
    numbers are float arrays (NaN where missing; 1/mm, deg, s).
    """

    meshes: list[str]
    settings: list[str]
    mesh: np.ndarray
    setting: np.ndarray
    status: np.ndarray
    text: dict[str, np.ndarray]
    num: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.mesh)


def _codes(values: Sequence[Any], first: Sequence[str] = ()) -> tuple[list[str], np.ndarray]:
    """Labels (those of ``first`` that occur, in that order, then the others in order of
    appearance) and the code of every value."""
    seen = dict.fromkeys(values)
    preferred = set(first)
    labels = [v for v in first if v in seen] + [v for v in seen if v not in preferred]
    index = {v: i for i, v in enumerate(labels)}
    return [str(v) for v in labels], np.fromiter((index[v] for v in values), np.int64, len(values))


def read_report_columns(table: str | Path, meshes: Sequence[str] = (), settings: Sequence[str] = ()) -> Columns:
    """Read the report's columns of ``table`` (Parquet file or folder of parts: one column at
    a time; CSV: in one pass).

    Parameters
    ----------
    table : path
        Written by :func:`toolkit.execution.store.write_table`.
    meshes, settings : sequence of str
        Preferred order of the mesh and setting labels (the plan's); labels not listed follow
        in order of appearance.

    Raises
    ------
    ValueError
        A row without a mesh, setting or status, or with an unknown status (names the table
        and the scene).
    """
    table = Path(table)
    names = STRING_COLUMNS + NUMBER_COLUMNS
    if table.suffix == ".csv":
        data = read_columns(table, names)
        get = data.__getitem__
    else:  # columnar: one column in memory as Python objects at a time
        def get(name: str) -> list[Any]:
            return read_columns(table, [name])[name]
    text: dict[str, np.ndarray] = {}
    for name in STRING_COLUMNS:
        text[name] = np.array(get(name), dtype=object)
    num = {name: np.array(get(name), dtype=float) for name in NUMBER_COLUMNS}
    for name in ("mesh", "setting", "status"):
        bad = np.flatnonzero(np.equal(text[name], None))
        if len(bad):
            raise ValueError(f"results table {table}: row of scene {text['scene_id'][bad[0]]!r} has no {name}")
    unknown = sorted(set(text["status"]) - set(STATUSES))
    if unknown:
        sid = text["scene_id"][np.flatnonzero(text["status"] == unknown[0])[0]]
        raise ValueError(f"results table {table}: scene {sid!r} has status {unknown[0]!r}, not one of {', '.join(STATUSES)}")
    mesh_labels, mesh = _codes(text.pop("mesh"), meshes)
    setting_labels, setting = _codes(text.pop("setting"), settings)
    index = {s: i for i, s in enumerate(STATUSES)}
    status = np.fromiter((index[s] for s in text.pop("status")), np.int64, len(mesh))
    return Columns(mesh_labels, setting_labels, mesh, setting, status, text, num)


# ----------------------------------------------------------------------------- aggregates


def _sorted_groups(values: np.ndarray, group: np.ndarray, n_groups: int, mask: np.ndarray | None = None) -> list[np.ndarray]:
    """The finite ``values`` (where ``mask``) of each group ``0 .. n_groups - 1``, sorted."""
    keep = np.isfinite(values) if mask is None else np.isfinite(values) & mask
    v, g = values[keep], group[keep]
    order = np.lexsort((v, g))
    counts = np.bincount(g, minlength=n_groups)
    return np.split(v[order], np.cumsum(counts)[:-1])


def _grid(cols: Columns) -> tuple[np.ndarray, int]:
    """Group code ``mesh * settings + setting`` of every row, and the number of groups."""
    n_set = len(cols.settings)
    return cols.mesh * n_set + cols.setting, len(cols.meshes) * n_set


#: Groupings of the report's tables: per mesh and setting, per mesh (over its settings), per
#: setting (over the meshes).
BY = ("mesh x setting", "mesh", "setting")


def _grouping(cols: Columns, by: str) -> tuple[np.ndarray, int, Any]:
    """Group code of every row, the number of groups and ``g -> {"mesh", "setting"}`` (``"all"``
    where pooled) for the grouping ``by`` (one of :data:`BY`)."""
    if by == "mesh x setting":
        group, n_groups = _grid(cols)
        return group, n_groups, lambda g: {"mesh": cols.meshes[g // len(cols.settings)], "setting": cols.settings[g % len(cols.settings)]}
    if by == "mesh":
        return cols.mesh, len(cols.meshes), lambda g: {"mesh": cols.meshes[g], "setting": "all"}
    if by == "setting":
        return cols.setting, len(cols.settings), lambda g: {"mesh": "all", "setting": cols.settings[g]}
    raise ValueError(f"tables are grouped by one of {', '.join(BY)}, got {by!r}")


def _label_counts(values: np.ndarray, group: np.ndarray, n_groups: int, skip: np.ndarray | None = None) -> list[dict[str, int]]:
    """Per group: each label of ``values`` (object array; None and "" left out, and the rows
    where ``skip``) with its count. A label holding ``;`` counts once per part."""
    keep = ~(np.equal(values, None) | (values == ""))
    if skip is not None:
        keep &= ~skip
    labels, code = _codes(values[keep])
    out: list[dict[str, int]] = [{} for _ in range(n_groups)]
    combos, counts = np.unique(group[keep] * max(1, len(labels)) + code, return_counts=True)
    for combo, count in zip(combos.tolist(), counts.tolist()):
        g, li = divmod(combo, max(1, len(labels)))
        for part in labels[li].split(";"):
            out[g][part] = out[g].get(part, 0) + count
    return out


def _stat(arr: np.ndarray, fn) -> float | None:
    return float(fn(arr)) if len(arr) else None


def status_rows(cols: Columns, by: str = "mesh x setting") -> list[dict[str, Any]]:
    """Per mesh and setting (or as ``by`` says, :data:`BY`; the groups with a stored scene):
    scenes, ok, flagged, wrong, failed, the verdicts with counts (:mod:`toolkit.verdict`,
    against the truth named in ``verdict_truth``) and the reasons with counts."""
    group, n_groups, key = _grouping(cols, by)
    n = np.bincount(group, minlength=n_groups)
    by_status = np.bincount(group * len(STATUSES) + cols.status, minlength=n_groups * len(STATUSES)).reshape(n_groups, -1)
    verdicts = _label_counts(cols.text["verdict"], group, n_groups)
    truths = _label_counts(cols.text["verdict_truth"], group, n_groups)
    reasons = _label_counts(cols.text["reason"], group, n_groups, skip=cols.status == STATUSES.index("ok"))
    out = []
    for g in np.flatnonzero(n).tolist():
        v = ", ".join(f"{k} {verdicts[g][k]}" for k in OUTCOMES if verdicts[g].get(k))
        t = sorted(truths[g])
        out.append({**key(g), "n": int(n[g]),
                    **{st: int(by_status[g, i]) for i, st in enumerate(STATUSES)},
                    "verdicts": (v + (f" (vs {', '.join(t)})" if t else "")) or "-",
                    "reasons": ", ".join(f"{k} {c}" for k, c in sorted(reasons[g].items())) or "-"})
    return out


def quantile_rows(cols: Columns, by: str = "mesh x setting") -> list[dict[str, Any]]:
    """Per mesh and setting (or as ``by`` says, :data:`BY`): quantiles of ``err_abs`` (1/mm),
    median ``err_rel`` and normal error, the percentage of scenes whose error exceeds three of
    the estimator's own standard errors, median total time (ms), over the scenes with an
    estimate."""
    group, n_groups, key = _grouping(cols, by)
    num = cols.num
    has = np.isfinite(num["err_abs"])
    errs = _sorted_groups(num["err_abs"], group, n_groups)
    rel = _sorted_groups(num["err_rel"], group, n_groups, has)
    normal = _sorted_groups(num["err_normal_deg"], group, n_groups, has)
    sigmas = _sorted_groups(num["err_sigmas"], group, n_groups, has)
    times = _sorted_groups(num["t_total_s"], group, n_groups, has)
    truths = _label_counts(cols.text["truth"], group, n_groups, skip=~has)
    stored = np.bincount(group, minlength=n_groups)
    out = []
    for g in np.flatnonzero(stored).tolist():
        e = errs[g]
        row: dict[str, Any] = {**key(g), "n": len(e),
                               "truth": ",".join(sorted(truths[g])) or "-"}
        for q in QUANTILES:
            row[f"q{int(q * 100)}"] = float(np.quantile(e, q)) if len(e) else None
        row["max"] = float(e[-1]) if len(e) else None
        row["rel_median"] = _stat(rel[g], np.median)
        row["normal_deg_median"] = _stat(normal[g], np.median)
        row["beyond_3_sigma"] = 100.0 * float(np.mean(sigmas[g] > 3.0)) if len(sigmas[g]) else None
        t = _stat(times[g], np.median)
        row["time_ms_median"] = 1e3 * t if t is not None else None
        out.append(row)
    return out


def _not_ok_percent(cols: Columns, group: np.ndarray, n_groups: int) -> np.ndarray:
    """Per group: the percentage of stored scenes whose status is not ok (NaN: no scene)."""
    n = np.bincount(group, minlength=n_groups).astype(float)
    ok = np.bincount(group[cols.status == STATUSES.index("ok")], minlength=n_groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, 100.0 * (n - ok) / n, np.nan)


# ----------------------------------------------------------------------------- figures

ERR_LABEL = "curvature error max(|dk1|, |dk2|) (1/mm)"
#: How each status is drawn where scenes are plotted one by one (no estimate: failed).
STATUS_STYLE = {
    "ok": {"marker": "o", "s": 7, "facecolors": "#4c72b0", "edgecolors": "none", "alpha": 0.45},
    "flagged": {"marker": "o", "s": 18, "facecolors": "none", "edgecolors": "#e08a2c", "linewidths": 0.9},
    "wrong": {"marker": "X", "s": 34, "facecolors": "#c0262d", "edgecolors": "black", "linewidths": 0.3},
}


def _log_axis(ax, which: str, values: np.ndarray) -> None:
    """Log scale on axis ``which`` ("x" or "y") with ticks at 1, 2, 5 per decade (1 only
    over more than three decades of ``values``), written as ``2e-4``, no minor labels."""
    getattr(ax, f"set_{which}scale")("log")
    pos = values[np.isfinite(values) & (values > 0)]
    decades = np.log10(pos.max() / pos.min()) if len(pos) else 0.0
    axis = ax.xaxis if which == "x" else ax.yaxis
    axis.set_major_locator(LogLocator(subs=(1.0,) if decades > 3 else (1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.0e}".replace("e-0", "e-").replace("e+0", "e")))
    axis.set_minor_formatter(NullFormatter())


def _tick_labels(ax, axis: str, labels: Sequence[str], limit: int = 90) -> None:
    """Category labels on ``axis``, with a font size that shrinks with their number, and
    every k-th label only beyond ``limit``."""
    n = len(labels)
    step = max(1, int(np.ceil(n / limit)))
    size = float(np.clip(9.0 - n / 20.0, 5.5, 9.0))
    pos = np.arange(0, n, step)
    shown = [labels[i] for i in pos]
    if axis == "y":
        ax.set_yticks(pos, shown, fontsize=size)
    else:
        ax.set_xticks(pos, shown, fontsize=size, rotation=90)


def setting_tick_labels(cols: Columns, settings_index: dict[str, int] | None = None) -> list[str]:
    """Labels of the settings in figures: the labels themselves for up to 12 settings of at
    most 28 characters, else ``s<index>`` (the setting's index in the spec, as in the scene
    ids; the report's settings table gives the labels)."""
    if len(cols.settings) <= 12 and all(len(s) <= 28 for s in cols.settings):
        return list(cols.settings)
    idx = settings_index or {}
    return [f"s{idx.get(s, i):02d}" for i, s in enumerate(cols.settings)]


def fig_distributions(cols: Columns, setting_labels: Sequence[str] | None = None) -> Figure:
    """Box plots of ``err_abs`` (log) per mesh (over all its settings) and per setting (over
    all meshes): box 25-75 %, line the median, whiskers 5-95 %, dot the maximum; the fill is
    the percentage of the stored scenes that are not ok. The height grows with the number of
    boxes up to :data:`MAX_HEIGHT_IN`."""
    setting_labels = list(setting_labels or cols.settings)
    panels = [("per mesh (all settings)", list(cols.meshes), cols.mesh)]
    if len(cols.settings) > 1:
        panels.append(("per setting (all meshes)", setting_labels, cols.setting))
    most = max(len(p[1]) for p in panels)
    height = float(np.clip(1.8 + 0.2 * most, 3.8, MAX_HEIGHT_IN))
    fig, axes = plt.subplots(1, len(panels), figsize=(6.6 * len(panels) + 0.8, height), layout="constrained", squeeze=False)
    cmap = plt.get_cmap("YlOrRd")
    norm = Normalize(0.0, 100.0)
    for ax, (title, labels, code) in zip(axes[0], panels):
        groups = _sorted_groups(cols.num["err_abs"], code, len(labels), cols.num["err_abs"] > 0)
        bad = _not_ok_percent(cols, code, len(labels))
        stats, pos, fills, tops = [], [], [], []
        for i, e in enumerate(groups):
            if len(e):
                q05, q25, q50, q75, q95 = np.quantile(e, (0.05, 0.25, 0.5, 0.75, 0.95))
                stats.append({"med": q50, "q1": q25, "q3": q75, "whislo": q05, "whishi": q95, "fliers": []})
                pos.append(i)
                fills.append(cmap(norm(bad[i])))
                tops.append(e[-1])
        if stats:
            width = 0.7 if len(labels) < 60 else 0.9
            art = ax.bxp(stats, positions=pos, orientation="horizontal", widths=width, patch_artist=True,
                         showfliers=False, medianprops={"color": "black", "lw": 1.2},
                         boxprops={"lw": 0.6}, whiskerprops={"lw": 0.8}, capprops={"lw": 0.8})
            for box, fill in zip(art["boxes"], fills):
                box.set_facecolor(fill)
            ax.scatter(tops, pos, s=9, color="black", zorder=3)
            _log_axis(ax, "x", np.concatenate(groups))
        missing = [i for i in range(len(labels)) if not len(groups[i])]
        for i in missing:
            ax.text(0.01, i, "no estimate", transform=ax.get_yaxis_transform(), va="center", fontsize=7, color="grey")
        ax.set_ylim(len(labels) - 0.5, -0.5)
        _tick_labels(ax, "y", labels)
        ax.set_xlabel(ERR_LABEL)
        ax.set_title(title, fontsize=11)
        ax.grid(axis="x", which="both", alpha=0.25)
    fig.colorbar(plt.cm.ScalarMappable(norm, cmap), ax=axes[0].tolist(), label="scenes not ok (%)", shrink=min(1.0, 6.0 / height))
    fig.suptitle("curvature error: box 25-75 %, line median, whiskers 5-95 %, dot maximum", fontsize=12)
    return fig


def fig_error_map(cols: Columns, setting_labels: Sequence[str] | None = None) -> Figure:
    """Mesh (rows) x setting (columns): the median ``err_abs`` (log colour) and the
    percentage of scenes not ok; grey: no scene with an estimate. Cells shrink so that the
    figure stays within :data:`MAX_WIDTH_IN` x :data:`MAX_HEIGHT_IN`."""
    setting_labels = list(setting_labels or cols.settings)
    n_mesh, n_set = len(cols.meshes), len(cols.settings)
    group, n_groups = _grid(cols)
    med = np.array([np.median(e) if len(e) else np.nan
                    for e in _sorted_groups(cols.num["err_abs"], group, n_groups, cols.num["err_abs"] > 0)]).reshape(n_mesh, n_set)
    bad = _not_ok_percent(cols, group, n_groups).reshape(n_mesh, n_set)
    cell = min(0.3, (MAX_WIDTH_IN - 5.0) / (2 * n_set), (MAX_HEIGHT_IN - 2.5) / n_mesh)
    fig, axes = plt.subplots(1, 2, figsize=(max(8.0, 5.0 + 2 * n_set * cell), max(3.5, 2.5 + n_mesh * cell)),
                             layout="constrained", squeeze=False)
    finite = med[np.isfinite(med)]
    panels = ((axes[0, 0], med, "median error", plt.get_cmap("viridis").with_extremes(bad="lightgrey"),
               LogNorm(finite.min(), finite.max()) if len(finite) and finite.max() > finite.min() else None, ERR_LABEL),
              (axes[0, 1], bad, "scenes not ok", plt.get_cmap("YlOrRd").with_extremes(bad="lightgrey"), Normalize(0.0, 100.0),
               "scenes not ok (%)"))
    for ax, data, title, cmap, norm, label in panels:
        im = ax.imshow(np.ma.masked_invalid(data), aspect="auto", interpolation="nearest", cmap=cmap, norm=norm)
        fig.colorbar(im, ax=ax, label=label, shrink=0.9)
        _tick_labels(ax, "y", list(cols.meshes))
        _tick_labels(ax, "x", setting_labels, limit=60)
        ax.set_title(title, fontsize=11)
        ax.set_xlabel("setting")
    fig.suptitle("per mesh and setting", fontsize=12)
    return fig


def fig_error_vs_geometry(cols: Columns) -> Figure:
    """``err_abs`` against the true curvature magnitude and against the anisotropy
    ``|k1 - k2|`` (log-log), one mark per scene with an estimate, drawn by status (ok:
    filled dots; flagged: open circles; wrong: crosses, drawn last). Fixed size."""
    fig, axes = plt.subplots(1, 2, figsize=(12.5, 5.4), layout="constrained")
    err = cols.num["err_abs"]
    handles = []
    small = len(cols) <= 2000  # larger marks when there are few
    for st, style in STATUS_STYLE.items():
        style = {**style, "s": style["s"] * (2.5 if small else 1.0)}
        mask = (cols.status == STATUSES.index(st)) & (err > 0)
        for ax, key in zip(axes, ("curvature_mm", "anisotropy_mm")):
            x = cols.num[key]
            m = mask & (x > 0)
            if m.any():
                ax.scatter(x[m], err[m], rasterized=True, **style)
        handles.append(Line2D([], [], ls="", marker=style["marker"], markersize=7,
                              markerfacecolor=style["facecolors"] if style["facecolors"] != "none" else "none",
                              markeredgecolor=style["edgecolors"] if style["edgecolors"] != "none" else style["facecolors"],
                              label=f"{st} ({int(mask.sum())})"))
    for ax, key, label in zip(axes, ("curvature_mm", "anisotropy_mm"),
                              ("true curvature magnitude max(|k1|, |k2|) (1/mm)", "true anisotropy |k1 - k2| (1/mm)")):
        _log_axis(ax, "x", cols.num[key])
        _log_axis(ax, "y", err)
        ax.set_xlabel(label)
        ax.set_ylabel(ERR_LABEL)
        ax.grid(which="both", alpha=0.25)
    failed = int((cols.status == STATUSES.index("failed")).sum())
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=9, frameon=False)
    fig.suptitle("where the estimator is least accurate (all meshes and settings"
                 + (f"; {failed} failed scenes have no estimate)" if failed else ")"), fontsize=12)
    return fig


def fig_histograms(cols: Columns) -> Figure:
    """Small sweeps (up to :data:`HIST_MAX_MESHES` meshes and :data:`HIST_MAX_SETTINGS`
    settings): one panel per mesh, histograms of ``err_abs`` (log bins), one outline per
    setting (distinct colours), dashed its median."""
    n_mesh, n_set = len(cols.meshes), len(cols.settings)
    if n_mesh > HIST_MAX_MESHES or n_set > HIST_MAX_SETTINGS:
        raise ValueError(f"histograms are drawn for up to {HIST_MAX_MESHES} meshes and {HIST_MAX_SETTINGS} settings, "
                         f"got {n_mesh} and {n_set}")
    colors = [plt.get_cmap("tab10")(i) for i in range(n_set)]
    ncol = min(3, n_mesh)
    nrow = int(np.ceil(n_mesh / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol + 0.5, 3.3 * nrow + 1.3), squeeze=False, layout="constrained")
    err = cols.num["err_abs"]
    pos = err[err > 0]
    lo, hi = (pos.min(), pos.max()) if len(pos) else (1e-6, 1.0)
    bins = np.logspace(np.log10(lo) - 0.05, np.log10(hi) + 0.05, 26)
    group, n_groups = _grid(cols)
    groups = _sorted_groups(err, group, n_groups, err > 0)
    truths = _label_counts(cols.text["truth"], cols.mesh, n_mesh)
    for mi, ax in enumerate(axes.ravel()[:n_mesh]):
        for si in range(n_set):
            e = groups[mi * n_set + si]
            if len(e):
                ax.hist(e, bins=bins, histtype="step", lw=1.8, color=colors[si], label=cols.settings[si])
                ax.axvline(np.median(e), color=colors[si], lw=1, ls="--")
        ax.set_title(f"{cols.meshes[mi]} (vs {', '.join(sorted(truths[mi])) or '-'})", fontsize=11)
        _log_axis(ax, "x", pos)
        ax.set_xlabel(ERR_LABEL)
        ax.set_ylabel("scenes")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.25)
    for ax in axes.ravel()[n_mesh:]:
        ax.set_visible(False)
    handles = [Line2D([], [], color=colors[i], lw=1.8, label=s) for i, s in enumerate(cols.settings)]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(4, n_set), fontsize=9, frameon=False)
    fig.suptitle("error distributions per mesh (dashed: median of each setting)", fontsize=12)
    return fig


# ----------------------------------------------------------------------------- report

WORST_COLUMNS = ("scene_file", "status", "verdict", "err_abs", "true_k1", "true_k2", "est_k1", "est_k2")


def worst_rows(cols: Columns, table: str | Path, out: Path, meshes_dir: str | None, n: int = WORST) -> list[dict[str, Any]]:
    """The ``n`` scenes with the largest ``err_abs`` and their re-run commands (reads the
    full rows of those scenes only)."""
    err = cols.num["err_abs"]
    idx = np.flatnonzero(np.isfinite(err))
    top = idx[np.argsort(-err[idx], kind="stable")[:n]]
    ids = [cols.text["scene_id"][i] for i in top]
    extra = f" --meshes {meshes_dir}" if meshes_dir else ""
    out_rows = []
    for i, r in zip(top, take_rows(table, top, ids, WORST_COLUMNS)):
        out_rows.append({"scene_id": r["scene_id"], "mesh": cols.meshes[cols.mesh[i]], "setting": cols.settings[cols.setting[i]],
                         "status": r["status"], "verdict": r["verdict"], "err_abs": r["err_abs"],
                         "true_k1": r["true_k1"], "true_k2": r["true_k2"], "est_k1": r["est_k1"], "est_k2": r["est_k2"],
                         "rerun": f"touchpatch run {out / r['scene_file']}{extra}"})
    return out_rows


STATUS_COLUMNS = (Col("mesh", "mesh"), Col("setting", "setting"), Col("n", "scenes"), *(Col(st, st) for st in STATUSES),
                  Col("verdicts", "verdicts"), Col("reasons", "reasons (flags, verdicts and failures)"))
QUANTILE_COLUMNS = (
    Col("mesh", "mesh"), Col("setting", "setting"), Col("n", "n"), Col("truth", "truth"),
    Col("q50", "median (1/mm)", ".2e"), Col("q90", "90 % (1/mm)", ".2e"), Col("q99", "99 % (1/mm)", ".2e"),
    Col("max", "max (1/mm)", ".2e"), Col("rel_median", "median rel.", ".3f"),
    Col("normal_deg_median", "median normal err (deg)", ".3f"),
    Col("beyond_3_sigma", "error > 3 own std (%)", ".0f"), Col("time_ms_median", "median time (ms)", ".0f"))
#: A table per mesh and setting longer than this is written to its CSV only; the report shows
#: it per mesh and per setting instead.
GRID_SHOWN = 60


def _grid_table(rep: Report, cols: Columns, name: str, make, columns: Sequence[Col], what: str, note: str = "") -> None:
    """The table ``name`` per mesh and setting (``make(cols, by)``): shown when it has at most
    :data:`GRID_SHOWN` rows; else shown per mesh and per setting, and written whole to
    ``tables/<name>.csv`` (the same columns) and ``numbers.json``."""
    grid = make(cols)
    if len(grid) <= GRID_SHOWN:
        rep.table(name, grid, columns, f"{what} per mesh and setting{note}")
        return
    rep.data(name, [{c.csv_key: r.get(c.key) for c in columns} for r in grid])
    for by in ("mesh", "setting"):
        rep.table(f"{name}_by_{by}", make(cols, by), columns,
                  f"{what} per {by} (over all {'settings' if by == 'mesh' else 'meshes'}; per mesh and setting, "
                  f"{len(grid)} rows: tables/{name}.csv){note}")


def write_sweep_report(res: SweepResult, folder: str | Path) -> Path:
    """Write the report of a sweep outcome into ``folder``; return its ``index.html``.

    Parameters
    ----------
    res : SweepResult
        A :class:`toolkit.sweep.SweepOutcome` (any object with its attributes): the rows are
        read from ``res.table``, a few columns at a time.
    folder : path
        Created if missing.

    Raises
    ------
    ValueError
        No table yet (``res.table`` is None), or a table row without mesh, setting or a
        known status.
    """
    plan = res.plan
    spec = plan.spec
    if res.table is None:
        raise ValueError(f"sweep {spec.name}: no results table to report on (no scene stored yet)")
    out = Path(plan.out).resolve()
    meshes_dir = plan.jobs[0]["meshes_dir"] if plan.jobs else None
    settings_index = {s.label: s.index for s in spec.settings}
    cols = read_report_columns(res.table, [m.label for m in plan.meshes], [s.label for s in spec.settings])
    n = len(cols)
    counts = np.bincount(cols.status, minlength=len(STATUSES))
    rep = Report(f"Sweep {spec.name}: {n} scenes", folder)
    state = ""
    if res.interrupted:
        state = " **The sweep was interrupted: run it again to continue.**"
    elif not res.complete:
        state = " **The sweep is incomplete: run it again to continue.**"
    rep.section("Overview", (
        f"Spec {spec.path} ({len(plan.meshes)} meshes, {len(spec.settings)} settings). "
        f"{n} of {len(plan.jobs)} scenes stored: " + ", ".join(f"{k} {int(v)}" for k, v in zip(STATUSES, counts)) + "." + state
        + f" This run computed {res.ran} scenes in {res.wall_s:.1f} s ({res.engine}, {res.workers} worker{'s' * (res.workers != 1)})."
        + f" Every row is in {Path(res.table).resolve()}."))
    rep.text("Error = max(|k1 - k1 true|, |k2 - k2 true|) in 1/mm, against the exact curvature on built-in meshes and "
             "against libigl (on a crop of the mesh) for scans, where the figure includes libigl's own error on the scan "
             "(on the built-in meshes, libigl_minus_exact in the results measures it). Every scene file is in scenes/ and "
             "runs alone with touchpatch run.")
    rep.table("points", [{"mesh": m.label, "faces": m.faces, "holes": m.holes, "points": len(m.selection),
                          "min_dist": m.selection.min_distance_mm, **m.selection.skipped} for m in plan.meshes],
              [Col("mesh", "mesh"), Col("faces", "faces"), Col("holes", "holes"), Col("points", "points"),
               Col("min_dist", "min spacing (mm)", ".1f"), Col("oblique", "skipped: oblique"),
               Col("unreachable", "unreachable"), Col("near_boundary", "near hole/edge"),
               Col("curve_leaves_surface", "curves leave surface")],
              "reference points per mesh (farthest-point sampling of reachable, non-oblique candidates)")
    labels = setting_tick_labels(cols, settings_index)
    stored = np.bincount(cols.setting, minlength=len(cols.settings))
    if len(cols.settings) > 1:
        short = labels != list(cols.settings)
        rep.table("settings", [{"figure": lab, "index": settings_index.get(s), "setting": s, "n": int(k)}
                               for lab, s, k in zip(labels, cols.settings, stored)],
                  [*([Col("figure", "in figures")] if short else []), Col("index", "index (scene ids: -s<index>-)"),
                   Col("setting", "setting"), Col("n", "scenes stored")], "the settings of the grid")
    rep.section("Outcomes", "Every estimate is judged against the truth (exact on built-in meshes; libigl on a crop "
                "of the mesh for scans, itself not exact): " + RULE.describe().split(" A patch is")[0] + " Status ok: "
                "accurate and no flag; flagged: a flag (umbilic, ill-conditioned, incomplete curves, patch not converged) "
                "or a verdict flagged, overconfident or not measured; wrong: a FAILURE verdict (silently wrong); failed: "
                "the scene raised (no estimate).")
    _grid_table(rep, cols, "status", status_rows, STATUS_COLUMNS, "status")
    rep.section("Error distributions")
    _grid_table(rep, cols, "quantiles", quantile_rows, QUANTILE_COLUMNS, "curvature error quantiles",
                " over the scenes with an estimate; 'error > 3 own std': scenes whose error exceeds three of the "
                "estimator's own standard errors (noise-free scenes: the mesh's facets, not noise, dominate)")
    if np.any(cols.num["err_abs"] > 0):
        rep.figure("distributions", fig_distributions(cols, labels),
                   "Curvature error per mesh (over all its settings) and per setting (over all meshes): box 25-75 %, "
                   "line median, whiskers 5-95 %, dot maximum; the fill is the share of the scenes that are not ok.")
        if len(cols.settings) > 1:
            rep.figure("error_map", fig_error_map(cols, labels),
                       "Per mesh (rows) and setting (columns): median curvature error (left) and share of scenes not ok "
                       "(right); grey: no scene with an estimate.")
        if len(cols.meshes) <= HIST_MAX_MESHES and len(cols.settings) <= HIST_MAX_SETTINGS:
            rep.figure("histograms", fig_histograms(cols), "Histograms of the curvature error per mesh, one outline per setting.")
        rep.figure("error_vs_geometry", fig_error_vs_geometry(cols),
                   "Curvature error against the true curvature magnitude (left) and the anisotropy |k1 - k2| (right), "
                   "one mark per scene: ok filled dots, flagged open circles, wrong crosses.")
    rep.section("Worst cases", "Largest errors; each line's command re-runs that scene alone.")
    rep.table("worst", worst_rows(cols, res.table, out, meshes_dir), [
        Col("scene_id", "scene"), Col("mesh", "mesh"), Col("setting", "setting"), Col("status", "status"),
        Col("verdict", "verdict"), Col("err_abs", "error (1/mm)", ".3e"), Col("true_k1", "k1 true", ".4f"), Col("true_k2", "k2 true", ".4f"),
        Col("est_k1", "k1 est", ".4f"), Col("est_k2", "k2 est", ".4f"), Col("rerun", "re-run")])
    failed = np.flatnonzero(cols.status == STATUSES.index("failed"))
    if len(failed):
        shown = failed[:FAILED_LISTED]
        ids = [cols.text["scene_id"][i] for i in shown]
        more = f" (the first {len(shown)} of {len(failed)})" if len(failed) > len(shown) else ""
        rep.failures(f"Failed scenes{more}", [
            {"key": f"{r['scene_id']} ({r['scene_file']})", "error_type": r["reason"], "error": r["message"] or ""}
            for r in take_rows(res.table, shown, ids, ("scene_file", "reason", "message"))])
    return rep.write({"sweep": spec.name, "complete": bool(res.complete), "interrupted": bool(res.interrupted),
                      "scenes": len(plan.jobs), "stored": n, "table": str(Path(res.table).resolve())})
