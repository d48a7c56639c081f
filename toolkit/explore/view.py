"""A view of an exploration's result that a person can turn in 3D.

:func:`write_view` writes one self-contained HTML file (plotly, its JavaScript embedded: it
opens offline in any browser, no server, no network): the original mesh (translucent,
decimated), the merged mesh coloured by its distance to the mesh, the data curves, the patch
samples and the touched points, each toggled by clicking its legend entry. :func:`show`
opens the same geometry in Open3D's own viewer when a display is present.

Lengths in mm.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..mesh import Mesh
from .site import SitePatch

if TYPE_CHECKING:  # annotations only: the merged model is duck-typed here
    from .merge import MergedModel

#: The original mesh is drawn with at most about this many triangles (decimated beyond).
VIEW_FACES = 20000
#: Patch samples drawn at most (an even subsample beyond).
VIEW_SAMPLES = 20000


class NoDisplay(RuntimeError):
    """No display to open Open3D's viewer on (the message points at the HTML view)."""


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
    raise NotImplementedError


def show(mesh: Mesh, model: "MergedModel | None", sites: Sequence[SitePatch]) -> None:
    """Open the original mesh, the merged surface and the curves in Open3D's viewer.

    Raises
    ------
    NoDisplay
        No display (``$DISPLAY`` and ``$WAYLAND_DISPLAY`` unset): open the HTML view that
        :func:`write_view` wrote instead.
    """
    raise NotImplementedError
