"""The report of an exploration: the merged surface against the mesh, errors against sites.

Built with :class:`toolkit.report.Report` (the look of the other reports: a self-contained
HTML page with embedded PNG figures, ``report.md``, ``tables/*.csv``, ``numbers.json``).
The page is ``report.html`` in the report's folder. It shows the merged surface beside the
original mesh coloured by the distance to the mesh, the errors (coverage, Chamfer and
Hausdorff distance, normal and curvature errors) against the number of sites and against
robot seconds for each strategy, the table of the final numbers, the disagreement where
patches overlap, and links to the interactive view and the model's files.

Lengths in mm, curvatures in 1/mm, angles in degrees.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from ..mesh import Mesh
from .site import SitePatch

if TYPE_CHECKING:  # annotations only: the merged model is duck-typed here
    from .merge import MergedModel


def write_report(folder: str | Path, *, spec_name: str, mesh: Mesh, history: Mapping[str, Sequence[Mapping[str, Any]]],
                 model: "MergedModel | None", sites: Sequence[SitePatch], vertex_error: np.ndarray | None,
                 numbers: Mapping[str, Any], view: str | Path | None = None,
                 files: Mapping[str, str | Path] | None = None) -> Path:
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
        :meth:`toolkit.explore.measure.ModelErrors.to_dict` after 3, 4, ... sites, in order.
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

    Returns
    -------
    Path
        ``folder / "report.html"``.

    Raises
    ------
    ValueError
        ``history`` has a strategy without entries or an entry without ``n_sites``, or
        ``vertex_error`` does not match ``model``.
    """
    raise NotImplementedError
