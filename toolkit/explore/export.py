"""Files of an exploration's model that other programs open: the merged mesh and the points.

:func:`write_model` writes, in one folder:

- ``merged.ply`` and ``merged.obj``: the merged surface (Open3D's ``write_triangle_mesh``;
  MeshLab and Blender open both), vertex normals, and vertex colours by the distance to the
  mesh when that is given;
- ``patches.ply``: the patches' samples as an oriented point cloud coloured by site;
- ``curves.ply``: the data curves' contact points, coloured by site.

A partial model (no merged surface: fewer than three sites, or merging failed) writes the
point clouds only. Every file is written to a temporary name and renamed, so that a file
present is complete. Lengths in mm.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from .site import SitePatch

if TYPE_CHECKING:  # annotations only: the merged model is duck-typed here
    from .merge import MergedModel

#: Colour of everything without an error value (RGB in [0, 1]).
GREY = (0.7, 0.7, 0.7)
#: Colour map of the distance to the mesh (small: dark violet, large: yellow) and of the sites.
ERROR_CMAP = "viridis"
SITE_CMAP = "tab10"


def error_scale(values: np.ndarray | None) -> float:
    """Top of the error colour scale, mm: the 99th percentile of the finite ``values`` (one
    stray vertex does not wash the others out), at least 1e-6 mm; 1.0 without values."""
    v = np.asarray([] if values is None else values, float).ravel()
    v = v[np.isfinite(v)]
    return max(float(np.quantile(v, 0.99)), 1e-6) if len(v) else 1.0


def error_colors(values: np.ndarray, vmax: float) -> np.ndarray:
    """RGB in [0, 1], ``(n, 3)``, of ``values`` (mm) on :data:`ERROR_CMAP` from 0 to ``vmax``
    (larger values clipped); NaN: :data:`GREY`."""
    import matplotlib

    v = np.asarray(values, float).ravel()
    rgb = matplotlib.colormaps[ERROR_CMAP](np.clip(np.nan_to_num(v / vmax, nan=0.0), 0.0, 1.0))[:, :3]
    rgb[~np.isfinite(v)] = GREY
    return rgb


def site_colors(n: int) -> np.ndarray:
    """RGB in [0, 1], ``(n, 3)``: one distinct colour per site (cycling :data:`SITE_CMAP`)."""
    import matplotlib

    cmap = matplotlib.colormaps[SITE_CMAP]
    return np.asarray([cmap(i % cmap.N)[:3] for i in range(n)], float).reshape(n, 3)


def check_vertex_error(model: "MergedModel | None", vertex_error: np.ndarray | None) -> np.ndarray | None:
    """``vertex_error`` as a ``(v,)`` float array, checked against the model's vertices.

    Raises
    ------
    ValueError
        Values without a model, or not one per merged vertex.
    """
    if vertex_error is None:
        return None
    err = np.asarray(vertex_error, float).ravel()
    if model is None:
        raise ValueError(f"vertex_error has {len(err)} values but there is no merged model to colour")
    if len(err) != len(model.vertices):
        raise ValueError(f"vertex_error has {len(err)} values, the merged model {len(model.vertices)} vertices")
    return err


def patch_samples(model: "MergedModel | None", sites: Sequence[SitePatch], spacing_mm: float) -> Any:
    """The patches' samples (a :class:`toolkit.explore.merge.PatchSamples`: ``points`` (n, 3)
    mm, ``normals`` (n, 3), ``sigma_mm`` (n,), ``site`` (n,) int): the model's own, or (no
    model) the patches sampled afresh at ``spacing_mm``."""
    if model is not None:
        return model.samples
    from .merge import sample_patches

    return sample_patches(sites, spacing_mm)


def curve_points(sites: Sequence[SitePatch]) -> tuple[np.ndarray, np.ndarray]:
    """Every site's curve points ``(n, 3)`` mm and the index of their site ``(n,)`` int."""
    parts, owner = [], []
    for i, site in enumerate(sites):
        for c in site.curves:
            parts.append(np.asarray(c, float).reshape(-1, 3))
            owner.append(np.full(len(parts[-1]), i, np.int64))
    if not parts:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    return np.vstack(parts), np.concatenate(owner)


def _replace_into(path: Path, write) -> Path:
    """Call ``write(tmp)`` for a file of the same name in a temporary folder beside ``path``
    (an OBJ names its object after its file) and rename it to ``path``; raise OSError naming
    ``path`` when the writer reports failure."""
    tmp_dir = path.parent / f".{path.name}.{os.getpid()}.tmp"
    tmp_dir.mkdir(exist_ok=True)
    tmp = tmp_dir / path.name
    try:
        if not write(str(tmp)):
            raise OSError(f"Open3D could not write {path}")
        os.replace(tmp, path)
    finally:
        for left in tmp_dir.iterdir():  # a material file or a failed write's remains
            left.unlink()
        tmp_dir.rmdir()
    return path


def _write_points(path: Path, points: np.ndarray, rgb: np.ndarray, normals: np.ndarray | None = None,
                  **scalars: np.ndarray) -> Path:
    """A PLY point cloud: positions (mm), uchar colours, optional normals and per-point
    scalar properties (``site``, ``sigma_mm``: MeshLab lists them as scalar attributes)."""
    from .._open3d import o3d

    t = o3d.core.Tensor
    pc = o3d.t.geometry.PointCloud(t(np.ascontiguousarray(points, np.float64)))
    pc.point.colors = t(np.ascontiguousarray(np.round(255 * rgb), np.uint8))
    if normals is not None:
        pc.point.normals = t(np.ascontiguousarray(normals, np.float64))
    for name, values in scalars.items():
        values = np.asarray(values)
        dtype = np.int32 if np.issubdtype(values.dtype, np.integer) else np.float32
        pc.point[name] = t(np.ascontiguousarray(values.reshape(-1, 1), dtype))
    return _replace_into(path, lambda tmp: o3d.t.io.write_point_cloud(tmp, pc))




def write_model(folder: str | Path, model: "MergedModel | None", sites: Sequence[SitePatch], *,
                vertex_error: np.ndarray | None = None, spacing_mm: float = 0.5) -> dict[str, Path]:
    """Write the merged mesh, the patches and the curves into ``folder``.

    Parameters
    ----------
    folder : path
        Created if missing.
    model : MergedModel or None
        The merged surface (:func:`toolkit.explore.merge.merge_patches`); None for a partial
        model (the patches alone: no ``merged.*`` files).
    sites : sequence of SitePatch
        The sites of the model, in the order ``model.samples.site`` indexes.
    vertex_error : (v,) float or None
        Distance of each merged vertex to the mesh, mm: colours ``merged.*`` (blue small, red
        large); grey without it.
    spacing_mm : float
        Grid spacing of the patch samples when ``model`` is None (they are taken from
        ``model.samples`` otherwise), mm.

    Returns
    -------
    dict of str to Path
        ``"merged_ply"``, ``"merged_obj"`` (with a model), ``"patches"``, ``"curves"``.

    Raises
    ------
    ValueError
        ``vertex_error`` does not have one value per merged vertex, or no site is given.
    """
    if not len(sites):
        raise ValueError("write_model: no site to write")
    err = check_vertex_error(model, vertex_error)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out: dict[str, Path] = {}
    if model is not None:
        from .._open3d import o3d

        tri = model.to_open3d()
        tri.triangle_normals = o3d.utility.Vector3dVector(np.zeros((0, 3)))  # OBJ keeps vertex normals only
        if not tri.has_vertex_normals():
            tri.compute_vertex_normals()
        rgb = error_colors(err, error_scale(err)) if err is not None else np.tile(GREY, (len(model.vertices), 1))
        tri.vertex_colors = o3d.utility.Vector3dVector(rgb)
        for key, name in (("merged_ply", "merged.ply"), ("merged_obj", "merged.obj")):
            out[key] = _replace_into(folder / name, lambda tmp: o3d.io.write_triangle_mesh(tmp, tri))
    samples = patch_samples(model, sites, spacing_mm)
    site = np.asarray(samples.site, np.int64)
    colours = site_colors(len(sites))
    out["patches"] = _write_points(folder / "patches.ply", np.asarray(samples.points, float), colours[site],
                                   np.asarray(samples.normals, float), site=site,
                                   sigma_mm=np.asarray(samples.sigma_mm, float))
    points, owner = curve_points(sites)
    out["curves"] = _write_points(folder / "curves.ply", points, colours[owner], site=owner)
    return out
