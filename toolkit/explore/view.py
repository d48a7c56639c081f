"""A view of an exploration's result that a person can turn in 3D.

:func:`write_view` writes one self-contained HTML file (plotly, its JavaScript embedded: it
opens offline in any browser, no server, no network): the original mesh (translucent,
decimated), the merged mesh coloured by its distance to the mesh, the data curves, the patch
samples and the touched points, each toggled by clicking its legend entry. :func:`show`
opens the same geometry in Open3D's own viewer when a display is present.

Lengths in mm.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from ..mesh import Mesh
from .export import check_vertex_error, curve_points, error_scale, patch_samples, site_colors
from .site import SitePatch

if TYPE_CHECKING:  # annotations only: the merged model is duck-typed here
    from .merge import MergedModel

#: The original mesh is drawn with at most about this many triangles (decimated beyond).
VIEW_FACES = 20000
#: The merged surface is drawn with at most about this many triangles (decimated beyond; a
#: decimated vertex shows the error of the nearest merged vertex).
VIEW_MERGED_FACES = 40000
#: Patch samples drawn at most (an even subsample beyond).
VIEW_SAMPLES = 20000


class NoDisplay(RuntimeError):
    """No display to open Open3D's viewer on (the message points at the HTML view)."""


def decimate(vertices: np.ndarray, faces: np.ndarray, n_faces: int = VIEW_FACES) -> tuple[np.ndarray, np.ndarray]:
    """At most about ``n_faces`` triangles (within 10 %) of a mesh ``(n, 3) mm, (m, 3) int``,
    by Open3D's vertex clustering (fast: a quarter of a second for 150k triangles; for
    drawing only); a mesh already that small is returned as it is."""
    v, f = np.asarray(vertices, float), np.asarray(faces, np.int64)
    if len(f) <= n_faces:
        return v, f
    from .._open3d import o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(v)), o3d.utility.Vector3iVector(f.astype(np.int32)))
    voxel = np.sqrt(2.0 * float(m.get_surface_area()) / n_faces)  # a triangle per half voxel face
    for _ in range(4):
        d = m.simplify_vertex_clustering(voxel_size=voxel)
        if len(d.triangles) <= 1.1 * n_faces:
            break
        voxel *= np.sqrt(len(d.triangles) / n_faces)  # faces go as 1 / voxel^2
    return np.asarray(d.vertices), np.asarray(d.triangles, np.int64)


def _even_subsample(n: int, most: int) -> np.ndarray:
    """Indices of at most ``most`` of ``n`` items, evenly spread (all of them when ``n <= most``)."""
    return np.arange(n) if n <= most else np.unique(np.linspace(0, n - 1, most).round().astype(np.int64))


def _mesh3d(vertices: np.ndarray, faces: np.ndarray, **kwargs: Any) -> Any:
    """A plotly ``Mesh3d`` of a triangle mesh (float32 positions, compact indices: plotly
    stores numpy arrays as base64 typed arrays)."""
    import plotly.graph_objects as go

    v = np.asarray(vertices, np.float32)
    index = np.uint16 if len(v) < 2**16 else np.uint32
    f = np.asarray(faces).astype(index)
    return go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2], showlegend=True, **kwargs)


def _rgb(colors: np.ndarray) -> list[str]:
    return [f"rgb({r},{g},{b})" for r, g, b in np.round(255 * np.asarray(colors)).astype(int)]


def _site_scale(colours: np.ndarray) -> dict[str, Any]:
    """Marker settings that colour a site index ``i`` (a compact number per point) exactly
    ``colours[i]``: a colour scale with one stop per site."""
    n = len(colours)
    stops = [[i / max(n - 1, 1), c] for i, c in enumerate(_rgb(colours))]
    return {"colorscale": stops if n > 1 else [[0.0, stops[0][1]], [1.0, stops[0][1]]], "cmin": 0, "cmax": max(n - 1, 1)}


def view_figure(mesh: Mesh, model: "MergedModel | None", sites: Sequence[SitePatch], vertex_error: np.ndarray | None,
                spacing_mm: float = 0.5) -> Any:
    """The plotly figure :func:`write_view` writes (arguments as there; ``spacing_mm``: the
    patches' sampling when ``model`` is None)."""
    import plotly.graph_objects as go

    err = check_vertex_error(model, vertex_error)
    traces = []
    v, f = decimate(mesh.vertices, mesh.faces)
    note = f" ({len(f)} of {len(mesh.faces)} triangles)" if len(f) < len(mesh.faces) else ""
    traces.append(_mesh3d(v, f, name=f"original mesh{note}", color="lightgrey", opacity=0.3, hoverinfo="skip",
                          flatshading=False))
    if model is not None:
        vmax = error_scale(err)
        style: dict[str, Any] = {"color": "#6a8cc7"} if err is None else {
            "intensity": err.astype(np.float32), "colorscale": "Viridis", "cmin": 0.0, "cmax": vmax,
            "colorbar": {"title": {"text": "distance to<br>mesh (mm)"}, "len": 0.6},
            "hovertemplate": "distance to mesh %{intensity:.4f} mm<extra>merged</extra>"}
        vm, fm = decimate(model.vertices, model.triangles, VIEW_MERGED_FACES)
        if err is not None and len(vm) != len(model.vertices):
            from scipy.spatial import cKDTree

            style["intensity"] = err[cKDTree(model.vertices).query(vm)[1]].astype(np.float32)
        shown = f"{len(fm)} of {len(model.triangles)}" if len(fm) < len(model.triangles) else f"{len(fm)}"
        traces.append(_mesh3d(vm, fm, name=f"merged surface ({shown} triangles)", **style))
    colours = site_colors(len(sites))
    if len(sites):
        samples = patch_samples(model, sites, spacing_mm)
        keep = _even_subsample(len(samples.points), VIEW_SAMPLES)
        pts = np.asarray(samples.points, np.float32)[keep]
        traces.append(go.Scatter3d(x=pts[:, 0], y=pts[:, 1], z=pts[:, 2], mode="markers", name="patches (samples)",
                                   marker={"size": 1.5, "color": np.asarray(samples.site)[keep].astype(np.uint16),
                                           **_site_scale(colours)},
                                   hoverinfo="skip", visible="legendonly" if model is not None else True))
        lines = []  # one trace for every curve: a NaN row breaks the line between two curves
        for site in sites:
            for c in site.curves:
                lines += [np.asarray(c, np.float32).reshape(-1, 3), np.full((1, 3), np.nan, np.float32)]
        line = np.vstack(lines) if lines else np.zeros((0, 3), np.float32)
        traces.append(go.Scatter3d(x=line[:, 0], y=line[:, 1], z=line[:, 2], mode="lines", name="data curves",
                                   line={"color": "crimson", "width": 4}, hoverinfo="skip", connectgaps=False))
        p = np.array([s.point for s in sites], np.float32)
        text = [f"{s.site_id}: #{s.order} ({s.strategy}), k1 {s.k1:.4f}, k2 {s.k2:.4f} 1/mm" for s in sites]
        traces.append(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="markers", name="touched points",
                                   marker={"size": 4, "color": _rgb(colours), "line": {"color": "black", "width": 1}},
                                   text=text, hovertemplate="%{text}<extra></extra>"))
    fig = go.Figure(traces)
    what = f"{model.n_sites} sites merged" if model is not None else f"{len(sites)} sites, no merged surface (patches alone)"
    fig.update_layout(title={"text": f"{mesh.name}: {what}. Drag to turn, scroll to zoom, click a legend entry to hide it."},
                      scene={"aspectmode": "data", "xaxis_title": "x (mm)", "yaxis_title": "y (mm)", "zaxis_title": "z (mm)"},
                      legend={"itemsizing": "constant"}, margin={"l": 0, "r": 0, "t": 40, "b": 0}, template="plotly_white")
    return fig


def write_view(path: str | Path, mesh: Mesh, model: "MergedModel | None", sites: Sequence[SitePatch],
               vertex_error: np.ndarray | None) -> Path:
    """Write the interactive 3D view of an exploration to ``path`` (an ``.html`` file).

    Parameters
    ----------
    path : path
        The HTML file to write (its folder is created if missing).
    mesh : Mesh
        The original mesh, mm (decimated to about :data:`VIEW_FACES` triangles for the view).
    model : MergedModel or None
        The merged surface; None for a partial model (patches and curves only).
    sites : sequence of SitePatch
        The touched sites (curves, points, and the patches' samples when ``model`` is None).
    vertex_error : (v,) float or None
        Distance of each merged vertex to the mesh, mm: the merged mesh's colour scale.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        ``vertex_error`` does not have one value per merged vertex.
    """
    path = Path(path)
    fig = view_figure(mesh, model, sites, vertex_error)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        # the whole plotly.js in the file: it opens offline (no script fetched from the network)
        fig.write_html(tmp, include_plotlyjs=True, full_html=True, include_mathjax=False,
                       config={"displaylogo": False, "responsive": True})
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def has_display() -> bool:
    """Whether a window can be opened: always on macOS and Windows, on Linux and other Unix
    when ``$DISPLAY`` (X11) or ``$WAYLAND_DISPLAY`` is set."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def show(mesh: Mesh, model: "MergedModel | None", sites: Sequence[SitePatch], *,
         vertex_error: np.ndarray | None = None, html: str | Path | None = None) -> None:
    """Open the original mesh (wireframe), the merged surface (coloured by ``vertex_error``
    when given), the curves (red) and the touched points in Open3D's viewer; returns when
    the window is closed.

    ``html`` is the interactive view's file, named in the error when there is no display.

    Raises
    ------
    NoDisplay
        No display (``$DISPLAY`` and ``$WAYLAND_DISPLAY`` unset): open the HTML view that
        :func:`write_view` wrote instead.
    """
    if not has_display():
        where = f" ({html})" if html is not None else ""
        raise NoDisplay(f"no display ($DISPLAY is not set): open the interactive HTML view{where} in a browser instead")
    from .._open3d import o3d
    from .export import error_colors

    err = check_vertex_error(model, vertex_error)
    v, f = decimate(mesh.vertices, mesh.faces)
    original = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
    wire = o3d.geometry.LineSet.create_from_triangle_mesh(original)
    wire.paint_uniform_color((0.75, 0.75, 0.75))
    shown: list[Any] = [wire]
    if model is not None:
        merged = model.to_open3d()
        if not merged.has_vertex_normals():
            merged.compute_vertex_normals()
        if err is not None:
            merged.vertex_colors = o3d.utility.Vector3dVector(error_colors(err, error_scale(err)))
        else:
            merged.paint_uniform_color((0.42, 0.55, 0.78))
        shown.append(merged)
    points, _ = curve_points(sites)
    if len(points):
        curves = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        curves.paint_uniform_color((0.86, 0.08, 0.24))
        shown.append(curves)
    for site, colour in zip(sites, site_colors(len(sites))):
        ball = o3d.geometry.TriangleMesh.create_sphere(radius=0.005 * mesh.extent)
        ball.translate(site.point)
        ball.paint_uniform_color(colour)
        shown.append(ball)
    o3d.visualization.draw_geometries(shown, window_name=f"touchpatch explore: {mesh.name}", mesh_show_back_face=True)
