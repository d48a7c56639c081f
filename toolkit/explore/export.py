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

from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .site import SitePatch

if TYPE_CHECKING:  # annotations only: the merged model is duck-typed here
    from .merge import MergedModel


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
    raise NotImplementedError
