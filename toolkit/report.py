"""Reports: tables, figures and a self-contained HTML page, plus Markdown, CSV and JSON.

A :class:`Report` collects sections, paragraphs, tables (rows of dicts with :class:`Col`
formats; reference columns such as the thesis's own figures are marked and shaded) and
matplotlib figures, and :meth:`Report.write` produces, in its folder:

- ``index.html``: every figure embedded as a base64 PNG, no external reference, opens offline;
- ``report.md``: the same text and tables, figures linked from ``figures/``;
- ``figures/*.png``, ``tables/*.csv`` (one per table and data set) and ``numbers.json`` (every
  table, every data set and the run's summary).

The top of the HTML and of ``report.md`` answers what was run, with which code and what it
found: the title, a one-line run description, the studies' findings and the provenance
(:meth:`Report.summary`), then a table of contents linking every section (HTML).

Column headers carry their unit in parentheses at the end (``"k1 (1/mm)"``, ``"err. verify
(mm)"``); the CSV header and the key of the column in ``numbers.json`` (:attr:`Col.csv_key`)
is the column key with that unit's suffix, not doubled when the key already ends with it:

==========  =============  ========================================
unit        suffix         example
==========  =============  ========================================
``mm``      ``_mm``        ``err_verify`` -> ``err_verify_mm``
``1/mm``    ``_per_mm``    ``k1`` -> ``k1_per_mm``
``1/mm^2``  ``_per_mm2``   ``gauss`` -> ``gauss_per_mm2``
``deg``     ``_deg``       ``normal_err`` -> ``normal_err_deg``
``s``       ``_s``         ``robot_s`` -> ``robot_s`` (not doubled)
``ms``      ``_ms``        ``total`` -> ``total_ms``
``mm/s``    ``_mm_s``      ``speed`` -> ``speed_mm_s``
``N/mm``    ``_n_per_mm``  ``stiffness`` -> ``stiffness_n_per_mm``
``N``       ``_n``         ``force`` -> ``force_n``
==========  =============  ========================================

A column without a unit (counts, ratios, relative errors, TAGC, condition numbers, seeds, text)
keeps its key; a trailing parenthesis that is not one of these units (``"(rel.)"``) is not a unit.

The figure functions (``fig_*``) draw from the JSON-ready results of :mod:`toolkit.studies`.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib import ticker  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .execution.tasks import jsonable, write_json  # noqa: E402

DPI = 110
#: Units a column header may end with, in parentheses, and their suffix in :attr:`Col.csv_key`.
UNIT_SUFFIXES = {"mm": "mm", "1/mm": "per_mm", "1/mm^2": "per_mm2", "deg": "deg", "s": "s", "ms": "ms", "mm/s": "mm_s",
                 "N/mm": "n_per_mm", "N": "n"}
_UNIT = re.compile(r"\(([^()]*)\)\s*$")


@dataclass(frozen=True)
class Col:
    """A table column: ``key`` in the rows, ``header`` text (ending with its unit in parentheses,
    ``"k1 (1/mm)"``, when it has one), ``fmt`` (format spec for numbers) and ``ref`` (a reference
    value from the thesis, not ours: shaded and labelled)."""

    key: str
    header: str
    fmt: str = ""
    ref: bool = False

    @property
    def unit(self) -> str | None:
        """The unit at the end of the header (a key of :data:`UNIT_SUFFIXES`), or None."""
        m = _UNIT.search(self.header)
        return m.group(1).strip() if m and m.group(1).strip() in UNIT_SUFFIXES else None

    @property
    def csv_key(self) -> str:
        """The CSV header and ``numbers.json`` key: ``key`` plus the unit's suffix (module docstring)."""
        if self.unit is None:
            return self.key
        suffix = "_" + UNIT_SUFFIXES[self.unit]
        return self.key if self.key.endswith(suffix) else self.key + suffix

    def render(self, value: Any) -> str:
        """The cell text: ``"-"`` for a missing or non-finite value, ``yes``/``no``, the number
        in ``fmt``, where a number formatted as zero has no minus sign (``"0.000"``, not ``"-0.000"``)."""
        if value is None or (isinstance(value, (float, np.floating)) and not np.isfinite(value)):
            return "-"
        if isinstance(value, (bool, np.bool_)):
            return "yes" if value else "no"
        if isinstance(value, (int, float, np.floating, np.integer)):
            text = format(value, self.fmt) if self.fmt else str(value)
            mantissa = re.split(r"[eE]", text)[0]
            return text[1:] if text.startswith("-") and not re.search(r"[1-9]", mantissa) else text
        return str(value)


class Report:
    """Builder of one report folder (see the module docstring).

    Parameters
    ----------
    title : str
    folder : path
        Created if missing.
    """

    def __init__(self, title: str, folder: str | Path) -> None:
        self.title = title
        self.folder = Path(folder)
        self.blocks: list[tuple[str, Any]] = []
        self.tables: dict[str, dict[str, Any]] = {}
        self.datasets: dict[str, list[dict[str, Any]]] = {}
        self.figures: dict[str, bytes] = {}
        self.top: dict[str, Any] = {"run": "", "findings": [], "facts": []}

    # -- content ---------------------------------------------------------------------

    def summary(self, run: str, findings: Sequence[tuple[str, Sequence[str]]] = (),
                facts: Sequence[tuple[str, str]] = ()) -> None:
        """What goes first, under the title and above the table of contents.

        Parameters
        ----------
        run : str
            One line: what was run, on what, with which code.
        findings : sequence of (title, sentences)
            The main findings in words with their numbers, per study (studies without
            findings are left out).
        facts : sequence of (label, text)
            Provenance lines (:func:`toolkit.provenance.describe`), shown compactly.
        """
        self.top = {"run": run, "findings": [(t, list(f)) for t, f in findings if f], "facts": list(facts)}

    def findings(self, sentences: Sequence[str], at: int | None = None) -> None:
        """A bulleted list of findings, appended or inserted at block index ``at`` (a study's
        findings in full, inside its section; the summary on top shows the first
        :data:`TOP_FINDINGS` of each)."""
        block = ("ul", list(sentences))
        self.blocks.insert(len(self.blocks) if at is None else at, block)

    def section(self, title: str, text: str = "") -> None:
        """A new section with an optional introductory paragraph."""
        self.blocks.append(("h2", title))
        if text:
            self.text(text)

    def text(self, text: str) -> None:
        """A paragraph (``**bold**`` is honoured)."""
        self.blocks.append(("p", text))

    def table(self, name: str, rows: Sequence[dict[str, Any]], columns: Sequence[Col], caption: str = "") -> None:
        """A table of ``rows`` with ``columns``; stored as ``tables/<name>.csv``."""
        if name in self.tables or name in self.datasets:
            raise ValueError(f"table name {name!r} used twice in one report")
        self.tables[name] = {"rows": [dict(r) for r in rows], "columns": list(columns), "caption": caption}
        self.blocks.append(("table", name))

    def data(self, name: str, rows: Sequence[dict[str, Any]]) -> None:
        """Numbers behind the report that are not shown as a table (CSV and JSON only)."""
        if name in self.tables or name in self.datasets:
            raise ValueError(f"data set name {name!r} used twice in one report")
        self.datasets[name] = [dict(r) for r in rows]

    def figure(self, name: str, fig: Figure, caption: str) -> None:
        """A matplotlib figure, saved as ``figures/<name>.png`` and embedded in the HTML."""
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
        plt.close(fig)
        self.figures[name] = small_png(buf.getvalue())
        self.blocks.append(("figure", (name, caption)))

    def links(self, items: Sequence[tuple[str, str, str]]) -> None:
        """A list of links to files beside the report: ``(text, href, note)``, ``href``
        relative to the report's folder (no network address: the report stays offline)."""
        self.blocks.append(("links", [tuple(i) for i in items]))

    def failures(self, title: str, records: Sequence[dict[str, Any]]) -> None:
        """A list of scenes or tasks that failed, with their messages."""
        self.blocks.append(("h3", title))
        for r in records:
            msg = r.get("error") or r.get("message") or ""
            self.blocks.append(("p", f"{r.get('key', r.get('label', '?'))}: {r.get('error_type', r.get('type', 'error'))}: {msg}"))

    # -- output ----------------------------------------------------------------------

    def write(self, extra: dict[str, Any] | None = None) -> Path:
        """Write everything; return the path of ``index.html``."""
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / "figures").mkdir(exist_ok=True)
        (self.folder / "tables").mkdir(exist_ok=True)
        for name, png in self.figures.items():
            (self.folder / "figures" / f"{name}.png").write_bytes(png)
        tables = {n: {**t, "rows": _unit_keyed(n, t["rows"], t["columns"])} for n, t in self.tables.items()}
        for name, t in tables.items():
            _write_csv(self.folder / "tables" / f"{name}.csv", t["rows"], [c.csv_key for c in t["columns"]])
        for name, rows in self.datasets.items():
            keys = list(dict.fromkeys(k for r in rows for k in r))
            _write_csv(self.folder / "tables" / f"{name}.csv", rows, keys)
        numbers = {
            "title": self.title,
            "tables": {n: {"caption": t["caption"], "rows": t["rows"],
                           "columns": {c.csv_key: {"header": c.header, "unit": c.unit, "reference": c.ref} for c in t["columns"]}}
                       for n, t in tables.items()},
            "data": self.datasets,
            **(extra or {}),
        }
        write_json(self.folder / "numbers.json", numbers)
        (self.folder / "report.md").write_text(self._markdown(), encoding="utf-8")
        index = self.folder / "index.html"
        tmp = index.with_name(".index.html.tmp")
        tmp.write_text(self._html(), encoding="utf-8")
        tmp.replace(index)  # index.html appears last: its presence marks a finished report
        return index

    def _markdown(self) -> str:
        top = self.top
        out = [f"# {self.title}", ""] + ([top["run"], ""] if top["run"] else [])
        if top["findings"]:
            out += ["## Findings", ""]
            for title, sentences in top["findings"]:
                out += [f"**{title}**", ""] + [f"- {s}" for s in _top(sentences)] + [""]
        if top["facts"]:
            out += ["## Provenance", ""] + [f"- {label}: {text}" for label, text in top["facts"]] + [""]
        for kind, value in self.blocks:
            if kind == "h2":
                out += [f"## {value}", ""]
            elif kind == "h3":
                out += [f"### {value}", ""]
            elif kind == "p":
                out += [value, ""]
            elif kind == "ul":
                out += [f"- {s}" for s in value] + [""]
            elif kind == "links":
                out += [f"- [{text}]({href}){' ' + note if note else ''}" for text, href, note in value] + [""]
            elif kind == "table":
                t = self.tables[value]
                cols = t["columns"]
                out.append("| " + " | ".join(_md_cell(c.header + (" [thesis]" if c.ref and "thesis" not in c.header else ""))
                                             for c in cols) + " |")
                out.append("|" + "|".join("---" for _ in cols) + "|")
                for r in t["rows"]:
                    out.append("| " + " | ".join(_md_cell(c.render(r.get(c.key))) for c in cols) + " |")
                out += ["", f"*{t['caption']}* (tables/{value}.csv)" if t["caption"] else f"(tables/{value}.csv)", ""]
            elif kind == "figure":
                name, caption = value
                out += [f"![{name}](figures/{name}.png)", "", f"*{caption}*", ""]
        return "\n".join(out)

    def _html(self) -> str:
        esc = html.escape

        def para(text: str) -> str:
            parts = esc(text).split("**")
            return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))

        ids = self._anchors()
        top = self.top
        head = [f"<h1>{esc(self.title)}</h1>"] + ([f"<p class='run'>{para(top['run'])}</p>"] if top["run"] else [])
        if top["findings"]:
            head.append("<h2 id='findings'>Findings</h2>")
            for title, sentences in top["findings"]:
                head.append(f"<p><b>{esc(title)}</b></p><ul>" + "".join(f"<li>{para(x)}</li>" for x in _top(sentences)) + "</ul>")
        if top["facts"]:
            head.append("<details id='provenance' open><summary>Provenance</summary><dl class='prov'>"
                        + "".join(f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in top["facts"]) + "</dl></details>")
        toc, open_h3 = ["<nav id='contents'><b>Contents</b><ul>"], False
        for i, (kind, value) in enumerate(self.blocks):
            if kind == "h3" and not open_h3:
                toc.append("<ul>")
            elif kind == "h2" and open_h3:
                toc.append("</ul>")
            if kind in ("h2", "h3"):
                open_h3 = kind == "h3"
                toc.append(f"<li><a href='#{ids[i]}'>{esc(value)}</a></li>")
        toc.append("</ul>" * (1 + open_h3) + "</nav>")
        legend = "<p class='src'>Shaded italic columns are the thesis's own values, shown for reference.</p>"
        body = head + (toc if ids else []) + [legend]
        for i, (kind, value) in enumerate(self.blocks):
            if kind in ("h2", "h3"):
                body.append(f"<{kind} id='{ids[i]}'>{esc(value)}</{kind}>")
            elif kind == "p":
                body.append(f"<p>{para(value)}</p>")
            elif kind == "ul":
                body.append("<ul>" + "".join(f"<li>{para(x)}</li>" for x in value) + "</ul>")
            elif kind == "links":
                body.append("<ul>" + "".join(f"<li><a href=\"{esc(href)}\">{esc(text)}</a>{' ' + para(note) if note else ''}</li>"
                                             for text, href, note in value) + "</ul>")
            elif kind == "table":
                t = self.tables[value]
                cols = t["columns"]
                head = "".join(f'<th class="{"ref" if c.ref else ""}">{esc(c.header)}</th>' for c in cols)
                rows = []
                for r in t["rows"]:
                    cells = []
                    for c in cols:
                        text = c.render(r.get(c.key))
                        cls = "ref" if c.ref else ("bad" if text in ("FAILURE", "crash") else "")
                        cells.append(f'<td class="{cls}">{esc(text)}</td>')
                    rows.append("<tr>" + "".join(cells) + "</tr>")
                cap = f"<caption>{esc(t['caption'])} <span class='src'>[tables/{esc(value)}.csv]</span></caption>"
                body.append(f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>")
            elif kind == "figure":
                name, caption = value
                b64 = base64.b64encode(self.figures[name]).decode("ascii")
                body.append(f'<figure><img alt="{esc(name)}" src="data:image/png;base64,{b64}"/>'
                            f"<figcaption>{esc(caption)}</figcaption></figure>")
        style = (
            "body{font-family:system-ui,sans-serif;max-width:1250px;margin:2em auto;padding:0 1em;color:#222;line-height:1.45}"
            "table{border-collapse:collapse;margin:1em 0;font-size:13px}th,td{border:1px solid #bbb;padding:3px 7px;text-align:right}"
            "th{background:#eee}td:first-child,th:first-child{text-align:left}.ref{background:#fff4d6;font-style:italic}"
            ".bad{background:#f8c0c0;font-weight:bold}caption{caption-side:bottom;text-align:left;font-size:12px;color:#555;padding-top:4px}"
            ".src{color:#999}figure{margin:1.5em 0}img{max-width:100%}figcaption{font-size:13px;color:#444}"
            ".run{font-size:15px}.prov{display:grid;grid-template-columns:max-content auto;gap:0 1em;font-size:12px;margin:.3em 0}"
            ".prov dt{color:#555}.prov dd{margin:0;font-family:monospace}details summary{font-weight:bold;cursor:pointer}"
            "nav{font-size:14px}nav ul{margin:.2em 0}"
        )
        return ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
                f"<title>{esc(self.title)}</title><style>{style}</style></head><body>{''.join(body)}</body></html>\n")

    def _anchors(self) -> dict[int, str]:
        """A unique HTML id for every h2/h3 block, by block index (``"table-3-1"``, ``"table-3-1-2"``)."""
        ids: dict[int, str] = {}
        taken = {"findings", "provenance", "contents"}
        for i, (kind, value) in enumerate(self.blocks):
            if kind in ("h2", "h3"):
                base = re.sub(r"[^a-z0-9]+", "-", value.lower()).strip("-") or "section"
                slug, n = base, 1
                while slug in taken:
                    n += 1
                    slug = f"{base}-{n}"
                taken.add(slug)
                ids[i] = slug
        return ids


#: Findings per study in the summary on top (the rest are in the study's own section).
TOP_FINDINGS = 3


def _top(sentences: Sequence[str]) -> list[str]:
    """The first :data:`TOP_FINDINGS` sentences, and a pointer to the rest."""
    more = len(sentences) - TOP_FINDINGS
    return list(sentences[:TOP_FINDINGS]) + ([f"... and {more} more in the study's section."] if more > 0 else [])


def _md_cell(text: str) -> str:
    """Text safe in a Markdown table cell: ``|`` escaped, line breaks as spaces."""
    return text.replace("\\", "\\\\").replace("|", "\\|").replace("\r", " ").replace("\n", " ")


def _unit_keyed(name: str, rows: Sequence[dict[str, Any]], columns: Sequence[Col]) -> list[dict[str, Any]]:
    """``rows`` with each column's key replaced by its :attr:`Col.csv_key` (other keys kept)."""
    rename = {c.key: c.csv_key for c in columns if c.csv_key != c.key}
    out = []
    for r in rows:
        clash = [new for old, new in rename.items() if new in r]
        if clash:
            raise ValueError(f"table {name!r}: row key(s) {clash} clash with the unit-suffixed column keys")
        out.append({rename.get(k, k): v for k, v in r.items()})
    return out


def small_png(png: bytes) -> bytes:
    """``png`` with at most 256 colours (Pillow's median cut, no dithering, optimised), when
    that is smaller; a figure of flat colours, lines and text looks the same."""
    from PIL import Image

    with Image.open(io.BytesIO(png)) as im:
        rgb = im.convert("RGB")
    buf = io.BytesIO()
    rgb.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(buf, format="png", optimize=True)
    return buf.getvalue() if buf.tell() < len(png) else png


def _write_csv(path: Path, rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for r in rows:
            w.writerow(["" if r.get(k) is None else json.dumps(jsonable(r.get(k))) if isinstance(r.get(k), (list, dict)) else r.get(k)
                        for k in keys])


# ----------------------------------------------------------------------------- figures


def _height(coefficients: Sequence[Sequence[float]], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``z = sum a_ij x^i y^j`` from ``[[i, j, a_ij], ...]`` (mm)."""
    z = np.zeros_like(x, dtype=float)
    for i, j, a in coefficients:
        z = z + a * x ** int(i) * y ** int(j)
    return z


def _inside(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    from matplotlib.path import Path as MPath

    return MPath(poly).contains_points(pts, radius=1e-9)


def _patch_mesh(patch: dict[str, Any], n: int = 45) -> tuple[np.ndarray, np.ndarray, np.ndarray, Any]:
    """Triangulated patch over its domain: x, y, z and a matplotlib Triangulation."""
    from matplotlib.tri import Triangulation

    dom = np.asarray(patch["domain"], float)
    lo, hi = dom.min(axis=0), dom.max(axis=0)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    pts = np.vstack([pts[_inside(dom, pts)], dom])
    tri = Triangulation(pts[:, 0], pts[:, 1])
    z = _height(patch["coefficients"], pts[:, 0], pts[:, 1])
    return pts[:, 0], pts[:, 1], z, tri


def _scatter_curves(ax, curves: Sequence[Sequence[Sequence[float]]], color: str, label: str, size: float = 9) -> None:
    for i, c in enumerate(curves):
        c = np.asarray(c, float)
        ax.scatter(c[:, 0], c[:, 1], c[:, 2], s=size, c=color, depthshade=False, label=label if i == 0 else None,
                   edgecolors="none")


def fig_patches_with_curves(geo: dict[str, Any], name: str) -> Figure:
    """Plain and regularised patch with data curves (red) and verification curves (black),
    in the Darboux frame (thesis Figures 3.4 b and 3.6); below each, a top view with the
    patch's error ``z_patch - z`` at every verification point on one colour scale (at the data
    points when there are no verification curves, as for recorded data)."""
    fig = plt.figure(figsize=(12.5, 10.5))
    zs = [np.asarray(c, float)[:, 2] for c in geo["data"] + geo["verify"]]
    zlo, zhi = float(min(z.min() for z in zs)), float(max(z.max() for z in zs))
    pad = 0.5 * (zhi - zlo) + 0.5
    at = "verification" if geo["verify"] else "data"
    ver = np.vstack([np.asarray(c, float) for c in geo["verify"] or geo["data"]])
    res = {k: _height(geo[k]["coefficients"], ver[:, 0], ver[:, 1]) - ver[:, 2] for k in ("plain", "regularised")}
    lim = max(float(np.percentile(np.abs(res["plain"]), 95)), 1e-3)  # one scale for both panels
    sc = None
    for k, (key, title) in enumerate((("plain", "plain least squares (3.4)"), ("regularised", "regularised, lambda = 0.3 (3.8)"))):
        ax = fig.add_subplot(2, 2, k + 1, projection="3d")
        x, y, z, tri = _patch_mesh(geo[key])
        zc = np.clip(z, zlo - pad, zhi + pad)
        ax.plot_trisurf(tri, zc, cmap="viridis", alpha=0.55, linewidth=0.1, edgecolor="none", vmin=zlo - pad, vmax=zhi + pad)
        _scatter_curves(ax, geo["data"], "red", "data curves", 12)
        _scatter_curves(ax, geo["verify"], "black", "verification curves", 5)
        ax.set_zlim(zlo - pad, zhi + pad)
        ax.set_xlabel("x along d1 (mm)")
        ax.set_ylabel("y along d2 (mm)")
        ax.set_zlabel("z along normal (mm)")
        clipped = "\n(heights clipped to the plot)" if np.any(zc != z) else ""
        ax.set_title(f"{title}{clipped}", fontsize=11)
        ax.view_init(elev=28, azim=-58)
        if k == 0:
            ax.legend(loc="upper left", fontsize=9)
        ax2 = fig.add_subplot(2, 2, k + 3)
        dom = np.asarray(geo[key]["domain"], float)
        closed = np.vstack([dom, dom[:1]])
        ax2.plot(closed[:, 0], closed[:, 1], "--", color="tab:blue", lw=1, label="patch domain")
        for i, c in enumerate(geo["data"]):
            c = np.asarray(c, float)
            ax2.plot(c[:, 0], c[:, 1], "-", color="red", lw=2, label="data curves" if i == 0 else None)
        sc = ax2.scatter(ver[:, 0], ver[:, 1], c=res[key], cmap="coolwarm", vmin=-lim, vmax=lim, s=28,
                         edgecolors="black", linewidths=0.3)
        ax2.set_aspect("equal")
        ax2.set_xlabel("x along d1 (mm)")
        ax2.set_ylabel("y along d2 (mm)")
        ax2.set_title(f"error at the {at} points: mean |dz| {np.mean(np.abs(res[key])):.3f} mm", fontsize=10)
        ax2.legend(loc="upper right", fontsize=8)
    cb = fig.colorbar(sc, ax=[a for a in fig.axes if a.name != "3d"], shrink=0.8, pad=0.03, extend="both")
    cb.set_label(f"z_patch - z_{at} (mm; scale to the plain patch's 95th percentile)")
    fig.suptitle(f"{name}: Monge patches in the Darboux frame", fontsize=12)
    return fig


def fig_tangent_projection(geo: dict[str, Any], name: str) -> Figure:
    """Mesh vertices and data curves projected on the tangent plane, with the convex hull
    of the curves (thesis Figure 3.8)."""
    from scipy.spatial import ConvexHull

    fig, ax = plt.subplots(figsize=(8.2, 6.0))
    v = np.asarray(geo["mesh_crop"]["vertices"], float)
    data = np.vstack([np.asarray(c, float) for c in geo["data"]])
    hull = ConvexHull(data[:, :2])
    poly = data[hull.vertices, :2]
    inside = _inside(poly, v[:, :2])
    ax.scatter(v[~inside, 0], v[~inside, 1], s=3, c="#bbbbbb", label="mesh vertices")
    ax.scatter(v[inside, 0], v[inside, 1], s=4, c="black", label=f"selected vertices ({inside.sum()})")
    for i, c in enumerate(geo["data"]):
        c = np.asarray(c, float)
        ax.plot(c[:, 0], c[:, 1], "-", color="red", lw=2, label="data curves" if i == 0 else None)
    closed = np.vstack([poly, poly[:1]])
    ax.plot(closed[:, 0], closed[:, 1], "--", color="tab:blue", lw=1.5, label="convex hull")
    ax.set_aspect("equal")
    r = 1.15 * float(np.max(np.abs(data[:, :2])))
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_xlabel("x along d1 (mm)")
    ax.set_ylabel("y along d2 (mm)")
    ax.set_title(f"{name}: projection onto the tangent plane", fontsize=11)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def fig_patch_over_mesh(geo: dict[str, Any], name: str) -> Figure:
    """The regularised patch drawn over the mesh crop, two views (thesis Figure 3.9)."""
    from matplotlib.tri import Triangulation

    v = np.asarray(geo["mesh_crop"]["vertices"], float)
    f = np.asarray(geo["mesh_crop"]["faces"], int)
    x, y, z, tri = _patch_mesh(geo["regularised"], 35)
    dom = np.asarray(geo["regularised"]["domain"], float)
    r = 1.3 * float(np.max(np.abs(dom)))
    near = (np.abs(v[:, 0]) < r) & (np.abs(v[:, 1]) < r)
    fk = f[near[f].all(axis=1)]
    # height of the patch above the mesh, at the patch grid (mesh interpolated linearly)
    from scipy.interpolate import LinearNDInterpolator

    zm = LinearNDInterpolator(v[near][:, :2], v[near][:, 2])(x, y)
    diff = z - zm
    fig = plt.figure(figsize=(12.5, 5.4))
    finite = np.abs(diff[np.isfinite(diff)])
    lim = max(float(np.percentile(finite, 95)) if finite.size else 0.1, 1e-3)  # robust: edges may overshoot
    for k, (elev, azim) in enumerate(((30, -60), (-25, 120))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        mt = Triangulation(v[:, 0], v[:, 1], fk)
        ax.plot_trisurf(mt, v[:, 2], color="#d0d0d0", alpha=0.35, edgecolor="#777777", linewidth=0.15)
        col = ax.plot_trisurf(tri, z, cmap="coolwarm", alpha=0.9, linewidth=0, vmin=-lim, vmax=lim)
        col.set_array(np.nan_to_num(diff[tri.triangles].mean(axis=1)))
        ax.set_xlim(-r, r)
        ax.set_ylim(-r, r)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        ax.view_init(elev=elev, azim=azim)
        ax.set_title("view one" if k == 0 else "view two (flipped)", fontsize=11)
    fig.subplots_adjust(right=0.86, wspace=0.08)
    cax = fig.add_axes([0.9, 0.2, 0.015, 0.6])
    cb = fig.colorbar(col, cax=cax, extend="both")
    cb.set_label("patch height above the mesh (mm; scale to the 95th percentile)")
    fig.suptitle(f"{name}: regularised patch over the mesh", fontsize=12)
    return fig


def fig_directions(runs: Sequence[dict[str, Any]]) -> Figure:
    """Estimated against true principal directions in the tangent plane, one panel per shape."""
    n = len(runs)
    cols = min(4, n)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    for ax, r in zip(axes.ravel(), runs):
        g = r["geometry"]
        for c in g["data"]:
            c = np.asarray(c, float)
            ax.plot(c[:, 0], c[:, 1], color="#aaaaaa", lw=1)
        half = float(np.max(np.abs(np.vstack([np.asarray(c, float)[:, :2] for c in g["data"]]))))
        L = 0.8 * half
        src = "exact" if g.get("true_d1") is not None else "libigl"
        true_d1 = np.asarray(g.get("true_d1") or g.get("libigl_d1"), float)
        for vec, color, style in (((1, 0), "tab:blue", "-"), ((0, 1), "tab:orange", "-")):
            ax.plot([-L * vec[0], L * vec[0]], [-L * vec[1], L * vec[1]], style, color=color, lw=2.5)
        t1 = true_d1[:2] / (np.linalg.norm(true_d1[:2]) or 1)
        t2 = np.array([-t1[1], t1[0]])
        for vec, color in ((t1, "tab:blue"), (t2, "tab:orange")):
            ax.plot([-L * vec[0], L * vec[0]], [-L * vec[1], L * vec[1]], "--", color=color, lw=1.5, alpha=0.9)
        ang = np.degrees(np.arccos(min(1.0, abs(float(t1[0])))))
        umb = " (umbilic)" if r["estimate"]["umbilic"] else ""
        ax.set_title(f"{r['label']}{umb}\nd1 error {ang:.1f} deg vs {src}", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(-1.1 * half, 1.1 * half)
        ax.set_ylim(-1.1 * half, 1.1 * half)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("x along estimated d1 (mm)", fontsize=8)
    fig.suptitle("principal directions: estimated (solid) vs true (dashed); d1 blue, d2 orange", fontsize=11)
    fig.tight_layout()
    return fig


def fig_compare(per_scene: Sequence[dict[str, Any]], methods: Sequence[str], labels: Sequence[str]) -> Figure:
    """Relative curvature error per shape for each estimator (log scale)."""
    shapes = list(dict.fromkeys(r["shape"] for r in per_scene))
    noises = sorted({r["noise"] for r in per_scene})
    markers = dict(zip(noises, "o^sDv"))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, ax = plt.subplots(figsize=(11, 4.8))
    width = 0.8 / len(methods)
    for mi, (m, lab) in enumerate(zip(methods, labels)):
        for si, s in enumerate(shapes):
            for nz in noises:
                vals = [max(r["rel"], 1e-7) for r in per_scene if r["shape"] == s and r["method"] == m and r["noise"] == nz]
                if vals:
                    xs = si + (mi - (len(methods) - 1) / 2) * width + np.linspace(-0.02, 0.02, len(vals))
                    ax.scatter(xs, vals, color=colors[mi % len(colors)], marker=markers[nz], s=28,
                               label=lab if (si == 0 and nz == noises[0]) else None, edgecolors="black", linewidths=0.3)
    for nz in noises:
        ax.scatter([], [], color="white", edgecolors="black", marker=markers[nz], label=f"noise {nz:g} mm")
    ax.set_yscale("log")
    ax.set_xticks(range(len(shapes)))
    ax.set_xticklabels(shapes, fontsize=9)
    ax.set_ylabel("max |dk| / max |k|  (vs exact)")
    ax.grid(axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=2, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title("curvature error by estimator", fontsize=11)
    return fig


def fig_tradeoff(rows: Sequence[dict[str, Any]], verdicts: dict[str, dict[str, dict[str, Any]]], key: str,
                 ylabel: str, baseline_values: dict[str, str]) -> Figure:
    """One panel per factor: error ``key`` of each setting against its total CPU time.

    Parameters
    ----------
    rows : sequence of dict
        The trade-off rows (:func:`toolkit.studies.tradeoff.tradeoff_summary`): ``factor``,
        ``value``, ``label``, ``world``, ``converged``, ``pipeline_ms``, ``pipeline_q25``,
        ``pipeline_q75`` (ms) and ``key``; the row labelled ``"baseline"`` is drawn in every panel.
    verdicts : dict
        ``factor -> label -> {"front_" + key suffix, "never_worth_it"}``
        (:func:`toolkit.studies.tradeoff.factor_verdicts`); world factors have none.
    key : {"curv_err", "patch_err"}
        The error drawn.
    ylabel : str
        Its axis label.
    baseline_values : dict
        ``factor -> the baseline's value`` (its label in that factor's panel).
    """
    front_key = {"curv_err": "front_curv", "patch_err": "front_patch"}[key]
    base = [r for r in rows if r["label"] == "baseline"]
    factors = list(dict.fromkeys(r["factor"] for r in rows if r["label"] != "baseline"))
    factors.sort(key=lambda f: next(r["world"] for r in rows if r["factor"] == f))  # world conditions last
    cols = min(3, max(1, len(factors)))
    nrows = int(np.ceil(len(factors) / cols)) or 1
    fig, axes = plt.subplots(nrows, cols, figsize=(4.4 * cols, 3.5 * nrows), squeeze=False)
    for ax in axes.ravel()[len(factors):]:
        ax.axis("off")
    panels = []
    for ax, factor in zip(axes.ravel(), factors):
        members = [r for r in base + [r for r in rows if r["factor"] == factor] if r[key] is not None]
        world = any(r["world"] for r in members)
        v = verdicts.get(factor, {})
        labels = []
        for r in members:
            x, y = r["pipeline_ms"], r[key]
            xerr = [[x - r["pipeline_q25"]], [r["pipeline_q75"] - x]]
            mine = v.get(r["label"], {})
            if r["label"] == "baseline":
                style = dict(marker="*", ms=13, mfc="gold", mec="black")
            elif world:
                style = dict(marker="o", ms=6, mfc="grey", mec="black")
            elif mine.get("never_worth_it"):
                style = dict(marker="X", ms=8, mfc="tab:red", mec="black")
            elif mine.get(front_key):
                style = dict(marker="o", ms=7, mfc="tab:blue", mec="black")
            else:
                style = dict(marker="o", ms=7, mfc="white", mec="tab:blue")
            ax.errorbar([x], [y], xerr=xerr, color="black", elinewidth=0.8, capsize=2, lw=0,
                        zorder=3 if r["label"] == "baseline" else 4, **style)  # a setting on the baseline shows
            text = f"{baseline_values[factor]} (baseline)" if r["label"] == "baseline" else r["value"]
            labels.append(text + ("" if r.get("converged", "yes") == "yes" else " (not converged)"))
        front = sorted([r for r in members if v.get(r["label"], {}).get(front_key)], key=lambda r: r["pipeline_ms"])
        if len(front) > 1:
            ax.step([r["pipeline_ms"] for r in front], [r[key] for r in front], where="post", color="tab:blue",
                    lw=1, alpha=0.6, zorder=2)
        times = [t for r in members for t in (r["pipeline_q25"], r["pipeline_q75"])]
        errs = [r[key] for r in members]
        if times and max(times) > 3 * min(times):
            _plain_log(ax, "x")
        if errs and min(errs) > 0 and max(errs) > 10 * min(errs):
            _plain_log(ax, "y")
        ax.margins(x=0.15, y=0.15)
        ax.set_title(("world condition: " if world else "") + factor, fontsize=10, color="dimgrey" if world else "black")
        ax.set_xlabel("total CPU time per scene (ms)", fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(which="both", alpha=0.25)
        panels.append((ax, [(r["pipeline_ms"], r[key]) for r in members], labels,
                       [(r["pipeline_q25"], r["pipeline_q75"]) for r in members]))
    handles = [
        plt.Line2D([], [], marker="*", ms=12, mfc="gold", mec="black", lw=0, label="baseline (the factor's default)"),
        plt.Line2D([], [], marker="o", ms=7, mfc="tab:blue", mec="black", lw=0, label="on the factor's front"),
        plt.Line2D([], [], marker="o", ms=7, mfc="white", mec="tab:blue", lw=0, label="off the front"),
        plt.Line2D([], [], marker="X", ms=8, mfc="tab:red", mec="black", lw=0, label="never worth it"),
        plt.Line2D([], [], marker="o", ms=6, mfc="grey", mec="black", lw=0, label="world condition (not a setting)"),
        plt.Line2D([], [], color="black", lw=0.8, label="25th to 75th percentile of the time"),
    ]
    fig.suptitle(f"{ylabel} against CPU time, within each factor (labels give the value)", fontsize=12)
    height = fig.get_figheight()  # inches: room for the legend below and the title above
    fig.tight_layout(rect=(0, 0.75 / height, 1, 1 - 0.45 / height))
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False)
    for ax, xy, labels, spans in panels:
        place_labels(ax, xy, labels, spans)
    return fig


def _plain_log(ax, which: str, subs: tuple[float, ...] = (1.0, 2.0, 5.0)) -> None:
    """Log scale on axis ``which`` ("x" or "y") with ticks at ``subs`` per decade, written plainly."""
    getattr(ax, f"set_{which}scale")("log")
    axis = ax.xaxis if which == "x" else ax.yaxis
    axis.set_major_locator(ticker.LogLocator(subs=subs))
    axis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(ticker.NullFormatter())


def _overlaps(a: tuple[float, ...], b: tuple[float, ...], pad: float) -> bool:
    return a[0] < b[2] + pad and b[0] < a[2] + pad and a[1] < b[3] + pad and b[1] < a[3] + pad


def place_labels(ax, xy: Sequence[tuple[float, float]], texts: Sequence[str],
                 spans: Sequence[tuple[float, float]] | None = None, fontsize: float = 7.0) -> None:
    """Label points ``xy`` (data coordinates) with ``texts`` so that no label overlaps another
    label, a point's marker or a point's horizontal bar (``spans``: its ends, data coordinates).

    Each label goes above and right of its point and moves up just past whatever it would
    cover, with a leader line when it moved; the axes grow rightwards and upwards until every
    label fits inside them. Call it once the axes' limits, scales and the figure's layout
    are final (the positions are in display units).
    """
    if not len(xy):
        return
    fig = ax.figure
    renderer = fig.canvas.get_renderer()
    px = fig.dpi / 72.0  # pixels per point
    sizes = []
    for t in texts:
        probe = ax.text(0, 0, t, fontsize=fontsize)
        bb = probe.get_window_extent(renderer)
        probe.remove()
        sizes.append((bb.width, bb.height))
    xy = np.asarray(xy, float)
    for _ in range(6):
        frame = ax.get_window_extent(renderer)
        pts = ax.transData.transform(xy)
        boxes = [(x - 6 * px, y - 6 * px, x + 6 * px, y + 6 * px) for x, y in pts]  # the markers
        for (lo, hi), (_, y_data), (_, y) in zip(spans or [], xy, pts):
            x_lo, x_hi = ax.transData.transform([(lo, y_data), (hi, y_data)])[:, 0]
            boxes.append((x_lo, y - 2 * px, x_hi, y + 2 * px))
        placed = {}
        for i in np.argsort(pts[:, 1], kind="stable"):
            w, h = sizes[i]
            x0, y0 = pts[i, 0] + 3 * px, pts[i, 1] + 3 * px
            while hit := [b for b in boxes if _overlaps((x0, y0, x0 + w, y0 + h), b, px)]:
                y0 = max(b[3] for b in hit) + px
            boxes.append((x0, y0, x0 + w, y0 + h))
            placed[i] = (x0, y0)
        right = max(x0 + sizes[i][0] for i, (x0, _) in placed.items())
        top = max(y0 + sizes[i][1] for i, (_, y0) in placed.items())
        if right <= frame.x1 and top <= frame.y1:
            break
        # grow the axes rightwards and upwards by the overflow (display units) and place again
        corner = (frame.x1 + max(0.0, right - frame.x1) * 1.3 + 4 * px, frame.y1 + max(0.0, top - frame.y1) * 1.3 + 4 * px)
        (x_lo, y_lo), (x_hi, y_hi) = ax.transData.inverted().transform([(frame.x0, frame.y0), corner])
        ax.set_xlim(x_lo, x_hi)
        ax.set_ylim(y_lo, y_hi)
    for i, (x0, y0) in placed.items():
        h = sizes[i][1]
        dx, dy = x0 - pts[i, 0], y0 + h / 2 - pts[i, 1]
        moved = dy > h / 2 + 10 * px
        ax.annotate(texts[i], tuple(xy[i]), xytext=(dx / px, dy / px), textcoords="offset points", fontsize=fontsize,
                    ha="left", va="center", annotation_clip=False,
                    arrowprops=dict(arrowstyle="-", lw=0.5, color="grey", shrinkA=0, shrinkB=5) if moved else None)


def fig_stability_scale(rows: Sequence[dict[str, Any]], k_rtol: float) -> Figure:
    """Each principal curvature's error relative to its own true value, against the tube
    radius (``k_rtol``: the verdict rule's per-curvature tolerance)."""
    fig, ax = plt.subplots(figsize=(7, 4.3))
    for where, marker in (("outer", "o"), ("inner", "s")):
        sel = sorted([r for r in rows if where in r["case"]], key=lambda r: r["radius"])
        for k, ls in (("k1", "-"), ("k2", ":")):
            rel = [abs(r[k] - r[f"{k}_true"]) / max(abs(r[f"{k}_true"]), 1e-300) for r in sel]
            if sel:
                ax.plot([r["radius"] for r in sel], np.maximum(rel, 1e-12), marker=marker, ls=ls,
                        label=f"{k}, torus {where} point")
    ax.axhline(k_rtol, color="red", ls="--", lw=1, label=f"tolerance ({100 * k_rtol:g} % of its own |k|)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("tube radius (mm)")
    ax.set_ylabel("|dk_i| / |k_i|")
    ax.grid(which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    ax.set_title("curvature error from 0.1 mm to 10 m radius", fontsize=11)
    return fig


def fig_strategy_fronts(panels: Sequence[dict[str, Any]], families: Sequence[str], targets: Sequence[float],
                        ncols: int) -> Figure:
    """Score against robot seconds, one panel per shape and world condition.

    ``panels``: dicts with ``title``, ``points`` ``[(robot_s, score, family)]``, ``front``
    ``[(robot_s, score)]`` (cheapest first) and ``infeasible`` (a count, noted in the panel).
    """
    nrows = -(-len(panels) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.1 * nrows + 0.5), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    markers = "*osD^vP"
    style = {f: (colors[i % len(colors)], markers[i % len(markers)]) for i, f in enumerate(families)}
    for ax, panel in zip(axes.flat, panels):
        for fam in families:
            pts = [(t, s) for t, s, f in panel["points"] if f == fam]
            if pts:
                c, m = style[fam]
                ax.scatter(*zip(*pts), color=c, marker=m, s=90 if m == "*" else 30, edgecolors="black",
                           linewidths=0.4, zorder=4, label=fam)
        if panel["front"]:
            ax.step(*zip(*panel["front"]), where="post", color="black", lw=1.0, alpha=0.7, zorder=3, label="Pareto front")
        for t in targets:
            ax.axhline(t, color="grey", ls=":", lw=0.8)
            ax.annotate(f"{100 * t:g}%", (1.0, t), xycoords=("axes fraction", "data"), fontsize=7, color="grey",
                        xytext=(2, 0), textcoords="offset points", va="center")
        if panel["infeasible"]:
            ax.text(0.02, 0.03, f"{panel['infeasible']} infeasible (see the table)", transform=ax.transAxes,
                    ha="left", va="bottom", fontsize=7, color="dimgrey")
        ax.set_yscale("log")
        _plain_log(ax, "x", subs=(1.0, 2.0, 3.0, 5.0))
        ax.tick_params(axis="x", labelsize=7)
        ax.set_title(panel["title"], fontsize=9)
        ax.grid(which="both", alpha=0.2)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("score (p90, log)", fontsize=8)
    for ax in axes[-1, :]:
        ax.set_xlabel("robot seconds (log)", fontsize=8)
    handles = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.tight_layout(rect=(0, 0.4 / (3.1 * nrows + 0.5), 1, 1))
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=min(len(handles), 8), fontsize=8, frameon=False)
    return fig


# ----------------------------------------------------------------------------- object overview

#: Faces per object in :func:`fig_object_overview` (meshes are downsampled to about this).
OVERVIEW_FACES = 3000


def _downsample(vertices: np.ndarray, faces: np.ndarray, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """About ``n_faces`` faces of a mesh ``(n, 3) mm, (m, 3) int`` by vertex clustering (fast;
    for drawing only); a mesh already that small is returned as it is."""
    v, f = np.asarray(vertices, float), np.asarray(faces, np.int64)
    if len(f) <= n_faces:
        return v, f
    from ._open3d import o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(v)), o3d.utility.Vector3iVector(f.astype(np.int32)))
    area = float(m.get_surface_area())
    d = m.simplify_vertex_clustering(voxel_size=np.sqrt(2.0 * area / n_faces))
    return np.asarray(d.vertices), np.asarray(d.triangles)


def _view_basis(approach: np.ndarray, tilt_deg: float = 30.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Screen right, screen up and viewing direction (unit ``(3,)``) of a camera looking along
    ``approach`` (the probe's direction), raised by ``tilt_deg`` towards world z (or y)."""
    a = np.asarray(approach, float) / np.linalg.norm(approach)
    ref = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    up0 = ref - a * (ref @ a)
    up0 /= np.linalg.norm(up0)
    t = np.radians(tilt_deg)
    view = np.cos(t) * a - np.sin(t) * up0
    right = np.cross(view, up0)
    right /= np.linalg.norm(right)
    return right, np.cross(right, view), view


def fig_object_overview(panels: Sequence[dict[str, Any]], cols: int = 5) -> Figure:
    """Each object whole, with its reference point and data curves (thesis Table 3.2's first
    column, Figure 3.7): one small shaded view per panel, seen from the probe's side.

    Parameters
    ----------
    panels : sequence of dict
        ``name``; ``vertices`` (n, 3) float and ``faces`` (m, 3) int, the whole mesh in mm
        (downsampled here to about :data:`OVERVIEW_FACES` faces); ``point`` (3,) mm;
        ``curves``, a list of (k, 3) world points, mm; ``approach`` (3,), the probe direction.
        The curves and the point are drawn over the mesh (visible even where it hides them).
    cols : int
        Panels per row.
    """
    from matplotlib.collections import PolyCollection

    n = len(panels)
    cols = max(1, min(cols, n))
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(1.7 * cols, 1.8 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, pan in zip(axes.ravel(), panels):
        v, f = _downsample(pan["vertices"], pan["faces"], OVERVIEW_FACES)
        right, up, view = _view_basis(pan["approach"])
        screen = np.column_stack([v @ right, v @ up])
        tri = v[f]
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
        # two-sided Lambert, light from the camera; 16 grey levels keep the PNG small
        grey = np.round(16 * (0.3 + 0.65 * np.abs(normal @ view))) / 16
        order = np.argsort(-(tri @ view).mean(axis=1))  # painter's: far faces first
        colors = np.repeat(grey[order, None], 3, axis=1)
        ax.add_collection(PolyCollection(screen[f[order]], facecolors=colors, edgecolors=colors, linewidths=0.3,
                                     antialiased=False))
        for c in pan["curves"]:
            c = np.asarray(c, float)
            ax.plot(c @ right, c @ up, "-", color="red", lw=1.4, solid_capstyle="round")
        p = np.asarray(pan["point"], float)
        ax.plot([p @ right], [p @ up], "o", ms=5, mfc="yellow", mec="black", mew=0.7)
        lo, hi = screen.min(axis=0), screen.max(axis=0)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_title(f"{pan['name']} ({hi[0] - lo[0]:.0f} mm wide)", fontsize=8)
    fig.suptitle("objects, reference points (yellow) and data curves (red)", fontsize=10)
    fig.tight_layout()
    return fig
