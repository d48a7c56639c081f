"""The report of an exploration: the merged surface against the mesh, errors against sites.

Built with :class:`toolkit.report.Report` (the look of the other reports: a self-contained
HTML page with embedded PNG figures, ``report.md``, ``tables/*.csv``, ``numbers.json``).
The page is ``report.html`` in the report's folder. It shows the merged surface beside the
original mesh coloured by the distance to the mesh, the errors (coverage, Chamfer and
Hausdorff distance, normal and curvature errors) against the number of sites and against
robot seconds for each strategy, the table of the final numbers, the disagreement where
patches overlap, the sites, and links to the interactive view and the model's files.

Lengths in mm, curvatures in 1/mm, angles in degrees.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from ..mesh import Mesh  # noqa: E402
from ..report import Col, Report, _downsample, _view_basis  # noqa: E402
from .export import ERROR_CMAP, check_vertex_error, error_scale, patch_samples, site_colors  # noqa: E402
from .compare import describe_counts, describe_saving, describe_targets, sites_to_reach  # noqa: E402
from .site import SitePatch  # noqa: E402

if TYPE_CHECKING:  # annotations only: the merged model is duck-typed here
    from .merge import MergedModel

#: Strategies in the order they are drawn, with their colours and markers.
STRATEGY_STYLE = {"uniform": ("tab:blue", "o"), "active": ("tab:orange", "s")}
#: Errors drawn against the number of sites and robot seconds: key, axis label, scale factor,
#: the issue's target for it (a grey dashed line) or None.
CURVES = (
    ("coverage", "coverage of the reachable surface (%)", 100.0, 90.0),
    ("model_to_mesh_mean_mm", "mean distance, model to mesh (mm)", 1.0, 0.1),
    ("chamfer_mm", "Chamfer distance (mm)", 1.0, None),
    ("hausdorff_mm", "Hausdorff distance (mm)", 1.0, None),
    ("normal_deg_mean", "mean normal error (deg)", 1.0, None),
    ("curvature_rel_median", "median curvature error (rel.)", 1.0, None),
)
#: Faces of the original mesh and of the merged surface in the surface figure (each is
#: downsampled to about this).
FIGURE_FACES = 6000
MERGED_FACES = 15000
#: Shading tints of the original mesh: on its own (left) and behind the merged surface (right).
ORIGINAL_TINT = np.array([0.78, 0.78, 0.8])
ORIGINAL_BEHIND = np.array([0.84, 0.84, 0.84])
#: Sample spacing of the patches drawn for a partial model (no merged surface), mm.
PARTIAL_SPACING_MM = 0.5
#: Overlapping pairs listed (the largest disagreements).
PAIRS_LISTED = 15

FINAL_COLUMNS = (
    Col("strategy", "strategy"), Col("n_sites", "sites"), Col("robot_s", "robot time (s)", ".1f"),
    Col("coverage_pct", "coverage, % of the reachable area (dimensionless)", ".1f"), Col("chamfer_mm", "Chamfer (mm)", ".4f"),
    Col("model_to_mesh_mean_mm", "model to mesh mean (mm)", ".4f"),
    Col("mesh_to_model_mean_mm", "mesh to model mean (mm)", ".4f"),
    Col("hausdorff_mm", "Hausdorff (mm)", ".3f"), Col("normal_deg_mean", "normal mean (deg)", ".2f"),
    Col("normal_deg_p90", "normal 90 % (deg)", ".2f"), Col("curvature_rel_median", "curvature median, relative (dimensionless)", ".3f"),
    Col("curvature_rel_p90", "curvature 90 %, relative (dimensionless)", ".3f"), Col("curvature_truth", "curvature truth"),
    Col("overlap_rms_mm", "overlap RMS (mm)", ".4f"),
)


# ----------------------------------------------------------------------------- numbers


def check_history(history: Mapping[str, Sequence[Mapping[str, Any]]]) -> dict[str, list[dict[str, Any]]]:
    """``history`` as plain lists, checked: every strategy has entries, each with an integer
    ``n_sites``, in increasing order.

    Raises
    ------
    ValueError
        Naming the strategy and the entry.
    """
    out: dict[str, list[dict[str, Any]]] = {}
    for strategy, entries in history.items():
        entries = [dict(e) for e in entries]
        if not entries:
            raise ValueError(f"history of strategy {strategy!r}: no entry (measure the model after 3 sites at least)")
        for i, e in enumerate(entries):
            if not isinstance(e.get("n_sites"), (int, np.integer)):
                raise ValueError(f"history of strategy {strategy!r}, entry {i}: no integer n_sites (got {e.get('n_sites')!r})")
        n = [int(e["n_sites"]) for e in entries]
        if any(b <= a for a, b in zip(n, n[1:])):
            raise ValueError(f"history of strategy {strategy!r}: n_sites must increase, got {n}")
        out[str(strategy)] = entries
    return out


def final_row(strategy: str, e: Mapping[str, Any]) -> dict[str, Any]:
    """One measured model ``e`` as a row of :data:`FINAL_COLUMNS`: with its ``strategy`` and
    its coverage in percent (``coverage_pct``)."""
    cov = e.get("coverage")
    return {**e, "strategy": strategy, "coverage_pct": None if cov is None else 100.0 * cov}


def site_rows(sites: Sequence[SitePatch]) -> list[dict[str, Any]]:
    """One row per site: where, what it estimated and its own errors (and the truth's, when
    known: ``dk`` = max |k_i - k_i true|, 1/mm), and the contacts its curves lost where they
    jumped (``cut``, :attr:`SitePatch.cut_points` summed)."""
    rows = []
    for s in sites:
        t = s.truth or {}
        dk = None
        if t.get("k1") is not None and t.get("k2") is not None:
            dk = max(abs(s.k1 - t["k1"]), abs(s.k2 - t["k2"]))
        rows.append({"order": s.order, "site_id": s.site_id, "strategy": s.strategy,
                     "x": float(s.point[0]), "y": float(s.point[1]), "z": float(s.point[2]),
                     "k1": s.k1, "k2": s.k2, "k1_std": s.k1_std, "k2_std": s.k2_std,
                     "normal_std": float(np.degrees(s.normal_std)), "radius": s.radius_mm,
                     "residual": s.residual_rms_mm, "cut": sum(s.cut_points), "robot_s": s.robot_s, "dk": dk,
                     "truth": t.get("source")})
    return rows


SITE_COLUMNS = (
    Col("order", "#"), Col("site_id", "site"), Col("strategy", "strategy"), Col("x", "x (mm)", ".2f"),
    Col("y", "y (mm)", ".2f"), Col("z", "z (mm)", ".2f"), Col("k1", "k1 (1/mm)", ".4f"), Col("k2", "k2 (1/mm)", ".4f"),
    Col("k1_std", "k1 std (1/mm)", ".1e"), Col("k2_std", "k2 std (1/mm)", ".1e"),
    Col("normal_std", "normal std (deg)", ".3f"), Col("radius", "patch radius (mm)", ".1f"),
    Col("residual", "fit residual RMS (mm)", ".1e"), Col("cut", "contacts cut at jumps"),
    Col("robot_s", "robot time (s)", ".1f"), Col("dk", "error max |dk| (1/mm)", ".1e"), Col("truth", "truth"),
)


def pair_rows(model: "MergedModel", sites: Sequence[SitePatch], most: int = PAIRS_LISTED) -> list[dict[str, Any]]:
    """The ``most`` overlapping pairs of sites that disagree most (by RMS), with their ids."""
    pairs = sorted(model.overlap.pairs, key=lambda p: -p[3])[:most]
    return [{"a": sites[int(i)].site_id, "b": sites[int(j)].site_id, "n": int(n), "rms": float(rms), "max": float(mx),
             "normal": float(nd)} for i, j, n, rms, mx, nd in pairs]


# ----------------------------------------------------------------------------- figures


def _view_direction(sites: Sequence[SitePatch]) -> np.ndarray:
    """The direction the figure looks along: the sites' mean approach, or (approaches all
    round the object) the first site's."""
    a = np.array([s.approach for s in sites], float).reshape(-1, 3)
    if not len(a):
        return np.array([-1.0, -1.0, -1.0]) / np.sqrt(3.0)
    mean = a.mean(axis=0)
    return mean / np.linalg.norm(mean) if np.linalg.norm(mean) > 0.3 else a[0] / np.linalg.norm(a[0])


def _shade(v: np.ndarray, f: np.ndarray, view: np.ndarray) -> np.ndarray:
    """Two-sided Lambert brightness in [0.45, 1] of each face, light from the camera."""
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return 0.45 + 0.55 * np.abs(n @ view)


def fig_surfaces(mesh: Mesh, model: "MergedModel | None", sites: Sequence[SitePatch],
                 vertex_error: np.ndarray | None) -> Figure:
    """The original mesh with the touched points and curves (left) beside the merged surface
    coloured by its distance to the mesh over the original in light grey (right; a partial
    model: the patches' samples coloured by site), seen from
    the probe's side (top) and from the opposite side (bottom); drawn by the painter's
    algorithm on meshes downsampled to about :data:`FIGURE_FACES` and :data:`MERGED_FACES`
    faces."""
    err = check_vertex_error(model, vertex_error)
    v0, f0 = _downsample(mesh.vertices, mesh.faces, FIGURE_FACES)
    if model is not None:
        vm, fm = _downsample(model.vertices, model.triangles, MERGED_FACES)
        if err is not None:  # the error of a downsampled vertex: that of the nearest merged vertex
            from scipy.spatial import cKDTree

            em = err[cKDTree(model.vertices).query(vm)[1]]
    elif len(sites):
        samples = patch_samples(None, sites, PARTIAL_SPACING_MM)
    vmax = error_scale(err)
    cmap, norm = plt.get_cmap(ERROR_CMAP), Normalize(0.0, vmax)
    base = _view_direction(sites)
    right, up, _ = _view_basis(base)
    wide = np.ptp(v0 @ right) / max(np.ptp(v0 @ up), 1e-9)  # the object's aspect on screen
    height = float(np.clip(2 * 4.6 / wide + 1.0, 4.0, 11.0))
    fig, axes = plt.subplots(2, 2, figsize=(10.5, height), squeeze=False, layout="constrained")
    colours = site_colors(len(sites))
    # the merged surface is drawn over the original where they coincide: its faces' depth is
    # lifted by about the original's face size (a centroid's depth varies that much between
    # neighbouring faces where the surface slopes away)
    lift = 1.5 * float(np.mean(np.linalg.norm(v0[f0[:, 0]] - v0[f0[:, 1]], axis=1)))
    for row, (direction, label) in enumerate(((base, "seen from the probe's side"), (-base, "seen from the other side"))):
        right, up, view = _view_basis(direction)
        for col, ax in enumerate(axes[row]):
            ax.axis("off")
            polys, colors, depth = [], [], []
            tint = ORIGINAL_BEHIND if col else ORIGINAL_TINT  # lighter behind the merged surface
            polys.append(np.stack([v0[f0] @ right, v0[f0] @ up], axis=-1))
            colors.append(np.column_stack([_shade(v0, f0, view)[:, None] * tint, np.ones(len(f0))]))
            depth.append((v0[f0] @ view).mean(axis=1))
            if col and model is not None:
                shade = _shade(vm, fm, view)[:, None]
                rgb = cmap(norm(em[fm].mean(axis=1)))[:, :3] if err is not None else np.tile([0.42, 0.55, 0.78], (len(fm), 1))
                polys.append(np.stack([vm[fm] @ right, vm[fm] @ up], axis=-1))
                colors.append(np.column_stack([rgb * (0.55 + 0.45 * shade), np.ones(len(fm))]))
                depth.append((vm[fm] @ view).mean(axis=1) - lift)
            poly, color, d = np.concatenate(polys), np.concatenate(colors), np.concatenate(depth)
            order = np.argsort(-d)  # painter's: far faces first
            ax.add_collection(PolyCollection(poly[order], facecolors=color[order], edgecolors=color[order],
                                             linewidths=0.2, antialiased=False))
            if col and model is None and len(sites):  # a partial model: the patches' samples facing the camera
                front = samples.normals @ view < 0.0
                ax.scatter(samples.points[front] @ right, samples.points[front] @ up, s=2.5, linewidths=0,
                           c=colours[samples.site[front]])
            if col == 0:
                for s, c in zip(sites, colours):
                    facing = float(s.normal @ view) < 0.0  # on the side the camera sees
                    for curve in s.curves:
                        curve = np.asarray(curve, float).reshape(-1, 3)
                        ax.plot(curve @ right, curve @ up, "-", color="crimson", lw=0.9 if facing else 0.5,
                                alpha=1.0 if facing else 0.25)
                    ax.plot([s.point @ right], [s.point @ up], "o", ms=4.5 if facing else 3, mfc=c if facing else "none",
                            mec="black" if facing else c, mew=0.6)
            screen = np.column_stack([v0 @ right, v0 @ up])
            lo, hi = screen.min(axis=0), screen.max(axis=0)
            pad = 0.03 * (hi - lo).max()
            ax.set_xlim(lo[0] - pad, hi[0] + pad)
            ax.set_ylim(lo[1] - pad, hi[1] + pad)
            ax.set_aspect("equal")
            if col == 0:
                ax.set_title(f"original mesh, {len(sites)} sites and their curves\n({label})", fontsize=9)
            elif model is None:
                ax.set_title(f"no merged surface: the patches alone, by site\n({label})", fontsize=9)
            else:
                ax.set_title(f"merged surface{' by distance to the mesh' if err is not None else ''}\n({label})", fontsize=9)
    if model is not None and err is not None:
        fig.colorbar(plt.cm.ScalarMappable(norm, cmap), ax=axes[:, 1].tolist(), shrink=0.6, extend="max",
                     label="distance of the merged surface to the mesh (mm)")
    size = np.ptp(mesh.vertices, axis=0).max()
    fig.suptitle(f"{mesh.name}: merged surface against the mesh (largest side {size:.0f} mm)", fontsize=11)
    return fig


def fig_history(history: Mapping[str, Sequence[Mapping[str, Any]]], x: str = "n_sites",
                compared: Mapping[str, Any] | None = None) -> Figure:
    """Each error of :data:`CURVES` against ``x`` (``"n_sites"`` or ``"robot_s"``), one line
    per strategy; the issue's targets (coverage 90 %, mean distance 0.1 mm) dashed, and on the
    compared error's panel the reference strategy's final value (``compared``:
    :func:`sites_to_reach`) dotted."""
    cols = 3
    rows = -(-len(CURVES) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.0 * rows + 0.4), squeeze=False)
    for ax, (key, label, scale, target) in zip(axes.flat, CURVES):
        drawn = []
        for strategy, entries in history.items():
            pts = [(e[x], scale * e[key]) for e in entries if e.get(x) is not None and e.get(key) is not None]
            if not pts:
                continue
            color, marker = STRATEGY_STYLE.get(strategy, ("tab:grey", "^"))
            ax.plot(*zip(*pts), marker=marker, ms=4, color=color, lw=1.2, label=strategy)
            drawn += [p[1] for p in pts]
        if compared is not None and key in compared["targets"]:
            ax.axhline(scale * compared["targets"][key], color="grey", ls=":", lw=1,
                       label=f"{compared['reference']} final")
        if target is not None and drawn:
            ax.axhline(target, color="grey", ls="--", lw=0.8, label="the issue's target")
        values = np.array([d for d in drawn if d > 0])
        if key != "coverage" and len(values) and values.max() > 10 * values.min():
            ax.set_yscale("log")
        if not drawn:
            ax.text(0.5, 0.5, "not measured", transform=ax.transAxes, ha="center", va="center", color="grey", fontsize=9)
        ax.set_xlabel("number of sites" if x == "n_sites" else "robot time (s)", fontsize=8)
        ax.set_title(label, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(which="both", alpha=0.25)
    xs = [e[x] for entries in history.values() for e in entries if e.get(x) is not None]
    if xs and max(xs) > min(xs):
        pad = 0.04 * (max(xs) - min(xs))
        for ax in axes.flat:
            ax.set_xlim(min(xs) - pad, max(xs) + pad)  # the same range on every panel
    for ax in axes.flat[len(CURVES):]:
        ax.set_visible(False)
    handles = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.tight_layout(rect=(0, 0.4 / fig.get_figheight(), 1, 1))
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=max(1, len(handles)), fontsize=8, frameon=False)
    return fig


def fig_overlap(model: "MergedModel") -> Figure:
    """Histogram of the disagreement of the samples that another patch covers (mm)."""
    ov = model.overlap
    per = np.asarray(ov.per_sample_mm, float)
    covered = np.asarray(ov.overlapped, bool) if len(ov.overlapped) == len(per) else per > 0
    fig, ax = plt.subplots(figsize=(6, 3.2))
    d = per[covered & np.isfinite(per)]
    if len(d):
        ax.hist(d, bins=40, color="tab:purple", alpha=0.8)
        ax.axvline(ov.rms_mm, color="black", ls="--", lw=1, label=f"RMS {ov.rms_mm:.4f} mm")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no patches overlap", transform=ax.transAxes, ha="center", va="center", color="grey")
    ax.set_xlabel("largest height over another patch covering the sample (mm)", fontsize=8)
    ax.set_ylabel("samples", fontsize=8)
    ax.set_title(f"disagreement where patches overlap ({int(covered.sum())} of {len(per)} samples)", fontsize=9)
    ax.tick_params(labelsize=7)
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------- the report


def _fmt(value: Any, fmt: str, unit: str = "") -> str:
    return "-" if value is None else f"{format(value, fmt)}{unit}"


def _findings(final: Mapping[str, Mapping[str, Any]], compared: Mapping[str, Any] | None) -> list[str]:
    out = []
    for strategy, e in final.items():
        cov = e.get("coverage")
        out.append(f"{strategy}: after {e['n_sites']} sites coverage {_fmt(None if cov is None else 100 * cov, '.1f', ' %')}, "
                   f"Chamfer {_fmt(e.get('chamfer_mm'), '.4f', ' mm')}, Hausdorff {_fmt(e.get('hausdorff_mm'), '.3f', ' mm')}, "
                   f"mean normal error {_fmt(e.get('normal_deg_mean'), '.2f', ' deg')}, median curvature error "
                   f"{_fmt(e.get('curvature_rel_median'), '.3f')} (rel., vs {e.get('curvature_truth') or '-'}).")
    if compared is not None and len(compared["sites"]) > 1:
        ref = compared["reference"]
        parts = [f"{s} {'never' if n is None else 'after ' + describe_counts(compared, s)}"
                 for s, n in compared["sites"].items()]
        text = f"Reaching {describe_targets(compared)} together: " + ", ".join(parts)
        if compared["saving"] is not None:
            other = next(s for s in compared["sites"] if s != ref)
            text += f" ({other} needs {describe_saving(compared)})"
        out.append(text + ".")
    return out


def _point(p: Any) -> str:
    """``(x, y, z) mm`` of a point given as a sequence, for a message."""
    return "(" + ", ".join(f"{float(c):.2f}" for c in p) + ") mm"


def _relative(target: str | Path, folder: Path) -> str:
    return Path(os.path.relpath(Path(target).resolve(), folder.resolve())).as_posix()


def write_report(folder: str | Path, *, spec_name: str, mesh: Mesh, history: Mapping[str, Sequence[Mapping[str, Any]]],
                 model: "MergedModel | None", sites: Sequence[SitePatch], vertex_error: np.ndarray | None,
                 numbers: Mapping[str, Any], view: str | Path | None = None,
                 files: Mapping[str, str | Path] | None = None,
                 failed: Mapping[str, Sequence[Mapping[str, Any]]] | None = None, state: str = "") -> Path:
    """Write the exploration's report into ``folder``; return its ``report.html``.

    Parameters
    ----------
    folder : path
        Created if missing.
    spec_name : str
        Name of the exploration (its file's stem), in the title.
    mesh : Mesh
        The original mesh, mm.
    history : mapping of str to sequence of dict
        Per strategy (``"uniform"``, ``"active"``), the
        :meth:`toolkit.explore.measure.ModelErrors.to_dict` after 3, 4, ... sites, in order
        (``n_sites`` increasing).
    model : MergedModel or None
        The final merged surface shown (None: a partial model, the patches alone).
    sites : sequence of SitePatch
        The sites of ``model``.
    vertex_error : (v,) float or None
        Distance of each merged vertex to the mesh, mm (the colours of the figure).
    numbers : mapping
        Every other number of the run (timings, the spec's settings, ...): written to
        ``numbers.json`` under ``"numbers"`` as given.
    view : path or None
        The interactive view (:func:`toolkit.explore.view.write_view`) to link to; default
        ``view.html`` in ``folder`` when it exists.
    files : mapping of str to path or None
        The model's files (:func:`toolkit.explore.export.write_model`) to list and link.
    failed : mapping of str to sequence of dict or None
        Per strategy, the sites that failed (``order``, ``reason``, ``type``, ``message``,
        ``point``: any of them): counted in the final table and listed with their messages.
    state : str
        A line on how the run ended when it did not end normally (``"interrupted: run it
        again to continue"``), shown in bold on top.

    Returns
    -------
    Path
        ``folder / "report.html"``, written last (its presence marks a finished report).

    Raises
    ------
    ValueError
        ``history`` has a strategy without entries or an entry without an integer
        ``n_sites``, or ``vertex_error`` does not match ``model``.
    """
    folder = Path(folder)
    hist = check_history(history)
    err = check_vertex_error(model, vertex_error)
    final = {s: e[-1] for s, e in hist.items()}
    compared = sites_to_reach(hist)
    strategies = ", ".join(hist) or "none"
    rep = Report(f"Exploration {spec_name}: {mesh.name}, {len(sites)} sites", folder)
    merged = (f"merged into one surface of {len(model.vertices)} vertices and {len(model.triangles)} triangles "
              f"({100 * model.trimmed_fraction:.0f} % of the Poisson surface trimmed away as untouched)"
              if model is not None else "not merged (fewer than three sites or merging failed): the patches alone")
    size = float(np.ptp(mesh.vertices, axis=0).max())
    failed = {str(k): [dict(r) for r in v] for k, v in (failed or {}).items()}
    rep.summary(f"touchpatch explore {spec_name} on {mesh.name} ({len(mesh.faces)} faces, largest side {size:.1f} mm), "
                f"strategies {strategies}; the {len(sites)} sites shown {merged}." + (f" **{state}**" if state else ""),
                [("Final numbers", _findings(final, compared))])

    rep.section("The model", "The merged surface beside the original mesh, coloured by the distance of each merged "
                "vertex to the mesh. The merged surface is a mesh; each site's patch stays the exact local description "
                "(the patches' samples are in the point cloud).")
    links = []
    view = folder / "view.html" if view is None else Path(view)
    if view.is_file():
        links.append(("interactive 3D view", _relative(view, folder),
                      "(opens offline in a browser: turn it with the mouse; mesh, merged surface coloured by error, "
                      "curves and patches, each toggled in the legend)"))
    for key, path in (files or {}).items():
        links.append((_relative(path, folder), _relative(path, folder), f"({key})"))
    if links:
        rep.links(links)
    rep.figure("surfaces", fig_surfaces(mesh, model, sites, err),
               "Left: the original mesh with the touched points and the data curves (red; faint and open: on the far side). "
               "Right: the merged surface coloured by its distance to the mesh, over the original in light grey "
               "(untouched regions stay open: grey shows through).")

    rep.section("Errors against the number of sites",
                "Coverage: the fraction of the reachable surface's area within the stated distance of a patch. Chamfer: "
                "the mean of the two mean distances (merged vertices to the mesh, covered mesh samples to the merged "
                "surface), Hausdorff: the larger of the two maxima, both within the covered region. Normal error: merged "
                "vertex normals against the mesh's. Curvature: the merged mesh's principal curvatures (libigl) against "
                "the exact ones on built-in shapes, against libigl's on the scan.")
    rep.figure("errors_vs_sites", fig_history(hist, "n_sites", compared),
               "Each error against the number of sites, one line per strategy"
               + (f"; dotted: {describe_targets(compared)}, which the strategies are compared on." if compared else "."))
    has_robot = any(e.get("robot_s") is not None for entries in hist.values() for e in entries)
    if has_robot:
        rep.figure("errors_vs_robot_s", fig_history(hist, "robot_s", compared),
                   "Each error against the predicted robot seconds spent (the robot-time model of toolkit.plan).")
    else:
        rep.text("No robot-time model in the exploration: the errors against robot seconds are not drawn.")
    rep.table("final", [{**final_row(s, e), "failed": len(failed.get(s, ()))} for s, e in final.items()],
              (*FINAL_COLUMNS[:2], Col("failed", "failed sites"), *FINAL_COLUMNS[2:]),
              "final numbers per strategy (the last measurement of each)")
    for strategy, entries in hist.items():
        rep.table(f"history_{strategy}", [final_row(strategy, e) for e in entries], FINAL_COLUMNS,
                  f"strategy {strategy}: the model measured after each number of sites")
    if compared is not None:
        rep.table("sites_to_reach", [{"strategy": s, "sites": n, "touches": compared["touches"].get(s),
                                      "robot_s": compared["robot_s"][s]} for s, n in compared["sites"].items()],
                  [Col("strategy", "strategy"), Col("sites", "sites needed"), Col("touches", "sites tried"),
                   Col("robot_s", "robot time (s)", ".1f")],
                  f"sites each strategy needs to reach {describe_targets(compared)} together, and the sites it "
                  "tried to get them (failed touches included); '-': not reached")

    rep.section("Disagreement where patches overlap")
    if model is None:
        rep.text("No merged model: the overlap of the patches is not measured.")
    else:
        ov = model.overlap
        rep.text(f"{len(ov.pairs)} pairs of sites overlap; over every overlapping sample, the height of one patch over "
                 f"the other along its normal has RMS {ov.rms_mm:.4f} mm and maximum {ov.max_mm:.4f} mm." if ov.pairs else
                 "No two patches overlap: their disagreement is not measured (the merged surface bridges the gaps "
                 "between them only where they are closer than the merge's gap limit).")
        if ov.pairs:
            rep.figure("overlap", fig_overlap(model), "Disagreement of each sample that another patch covers.")
            rep.table("overlap_pairs", pair_rows(model, sites), [
                Col("a", "site"), Col("b", "other site"), Col("n", "samples"), Col("rms", "RMS (mm)", ".4f"),
                Col("max", "max (mm)", ".4f"), Col("normal", "normal angle (deg)", ".2f")],
                f"the overlapping pairs that disagree most (at most {PAIRS_LISTED}; all {len(ov.pairs)} in numbers.json)")

    rep.section("Sites", "Every site of the shown model, in touch order: its estimate, its own reported errors and, "
                "where the truth is known, its curvature error.")
    rep.table("sites", site_rows(sites), SITE_COLUMNS)
    for strategy, rows in failed.items():
        if rows:
            rep.failures(f"Failed sites of strategy {strategy} ({len(rows)})", [
                {"key": f"site #{r.get('order', '?')}" + (f" at {_point(r['point'])}" if r.get("point") is not None else ""),
                 "error_type": r.get("reason") or r.get("type") or "failed", "error": r.get("message") or ""} for r in rows])

    extra: dict[str, Any] = {
        "exploration": spec_name, "mesh": mesh.name, "history": hist, "final": final, "sites_to_reach": compared,
        "numbers": dict(numbers),
        "model": None if model is None else {
            "n_sites": model.n_sites, "vertices": len(model.vertices), "triangles": len(model.triangles),
            "trimmed_fraction": model.trimmed_fraction, "timing": dict(model.timing),
            "overlap": {"rms_mm": model.overlap.rms_mm, "max_mm": model.overlap.max_mm,
                        "pairs": [dict(zip(("i", "j", "n_points", "rms_mm", "max_mm", "normal_deg"), p))
                                  for p in model.overlap.pairs]},
            "vertex_error_mm": None if err is None else {"mean": float(np.mean(err)), "max": float(np.max(err))}},
        "files": {k: str(v) for k, v in (files or {}).items()},
        "failed": failed, "state": state or None,
    }
    index = rep.write(extra)
    page = folder / "report.html"
    os.replace(index, page)  # the page appears last, whole
    return page
