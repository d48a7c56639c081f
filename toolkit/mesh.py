"""Triangle meshes: loading with units, cleaning, a health report, and built-in analytic meshes.

Everything inside the toolkit is in mm. :func:`load_mesh` reads any file trimesh or Open3D
reads (PLY, OBJ, STL, OFF, GLB), scales it to mm, removes duplicate vertices, duplicate and
degenerate faces, and reports holes, non-manifold edges and components instead of failing.

:func:`builtin_mesh` generates the project's own analytic meshes in memory, deterministically
(a few milliseconds each), at scan-like resolution (edges of about ``resolution_mm``) with
optional seeded scanner-like noise. Each carries its exact :class:`ImplicitSurface`, so exact
curvature is known at every point. Nothing is committed: :func:`export_builtin` writes one to a
file (by default into the git-ignored ``meshes/cache/``) when a file is needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .analytic import Ellipsoid, ImplicitSurface, PolynomialGraph, Torus
from .shapes import DeformedEllipsoid, NeckProfile, SurfaceOfRevolution

UNITS_MM: dict[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
"""Named units and their size in mm."""

BUILTINS: tuple[str, ...] = ("ellipsoid", "torus", "bottle", "pebble", "saddle")
"""Names accepted by :func:`builtin_mesh`."""

BUILTIN_PREFIX = "builtin:"
"""A mesh path ``builtin:NAME`` (for example in a scene file) names a built-in mesh."""

CACHE_DIR = Path(__file__).resolve().parents[1] / "meshes" / "cache"
"""Default folder of :func:`export_builtin` (git-ignored)."""


PLAUSIBLE_SIZE_MM: tuple[float, float] = (5.0, 5000.0)
"""Bounding-box diagonals (mm) a touched object can have: a mesh outside this range in its
stated units is almost surely in other units (a factor of 10 or 1000 off)."""

MIN_MEDIAN_EDGE_MM = 1e-3
"""A median edge shorter than this (mm) is a units mistake, whatever the object's size."""

_UNIT_NAMES = {"mm": "millimetres", "cm": "centimetres", "m": "metres"}


class MeshFileError(ValueError):
    """A mesh file is missing, empty, unreadable or has no triangles; the message names it."""


class MeshUnitsError(MeshFileError):
    """A mesh's size in its stated units is implausible for a touched object; the message
    names the file, its size and the units it is probably in."""


@dataclass(frozen=True)
class MeshReport:
    """What cleaning removed and what is still unusual about a mesh (nothing here is fatal).

    Attributes
    ----------
    n_vertices, n_faces : int
        After cleaning.
    merged_vertices : int
        Duplicate vertices merged.
    removed_degenerate_faces, removed_duplicate_faces : int
        Faces dropped (zero area or repeated vertex, and repeated faces).
    boundary_edges : int
        Edges used by one face only (0 for a closed mesh).
    holes : int
        Closed loops of boundary edges (an open patch has one).
    nonmanifold_edges : int
        Edges used by more than two faces.
    components : int
        Face-connected components.
    watertight : bool
        Closed and manifold.
    """

    n_vertices: int
    n_faces: int
    merged_vertices: int = 0
    removed_degenerate_faces: int = 0
    removed_duplicate_faces: int = 0
    boundary_edges: int = 0
    holes: int = 0
    nonmanifold_edges: int = 0
    components: int = 1
    watertight: bool = True

    def summary(self) -> str:
        """One line for logs and reports."""
        return (
            f"{self.n_vertices} vertices, {self.n_faces} faces; merged {self.merged_vertices} "
            f"duplicate vertices, removed {self.removed_degenerate_faces} degenerate and "
            f"{self.removed_duplicate_faces} duplicate faces; {self.holes} holes "
            f"({self.boundary_edges} boundary edges), {self.nonmanifold_edges} non-manifold "
            f"edges, {self.components} components"
        )


@dataclass(frozen=True, eq=False)
class Mesh:
    """A cleaned triangle mesh in mm.

    Parameters
    ----------
    vertices : (n, 3) float64
        Vertex positions, mm.
    faces : (m, 3) int64
        Vertex indices per triangle, consistently wound where the source was.
    name : str
        Label (file name or built-in name).
    mm_per_unit : float
        Scale applied to the source coordinates (``1000`` for a file in metres).
    surface : ImplicitSurface or None
        The exact surface, for built-in meshes (None for scans).
    report : MeshReport
        Cleaning and health report.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "mesh"
    mm_per_unit: float = 1.0
    surface: ImplicitSurface | None = None
    report: MeshReport | None = field(default=None)

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        f = np.ascontiguousarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"{self.name}: expected vertices (n, 3) and faces (m, 3), got {v.shape} and {f.shape}")
        if len(f) == 0:
            raise ValueError(f"{self.name}: mesh has no faces")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{self.name}: vertices contain NaN or inf")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"{self.name}: face indices out of range [0, {len(v)})")
        v.flags.writeable = False
        f.flags.writeable = False
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        if self.report is None:
            object.__setattr__(self, "report", inspect_mesh(v, f))

    @cached_property
    def trimesh(self) -> trimesh.Trimesh:
        """The same mesh as a :class:`trimesh.Trimesh` (no processing), cached."""
        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @cached_property
    def mean_edge_length(self) -> float:
        """Mean length of the unique edges, mm.

        Computed on :attr:`trimesh` when that view is already made, else on a transient one:
        trimesh's caches of the unique edges (about 230 B per face) are not kept for this."""
        tm = self.__dict__.get("trimesh") or trimesh.Trimesh(self.vertices, self.faces, process=False)
        return float(tm.edges_unique_length.mean())

    @property
    def extent(self) -> float:
        """Diagonal of the axis-aligned bounding box, mm."""
        return float(np.linalg.norm(self.vertices.max(axis=0) - self.vertices.min(axis=0)))


def parse_units(units: str | float | int) -> float:
    """mm per mesh unit for ``"mm"``, ``"cm"``, ``"m"`` or a positive number (mm per unit)."""
    if isinstance(units, str):
        key = units.strip().lower()
        if key not in UNITS_MM:
            raise ValueError(f"units must be one of {sorted(UNITS_MM)} or a number of mm per unit, got {units!r}")
        return UNITS_MM[key]
    if isinstance(units, bool) or not isinstance(units, (int, float, np.integer, np.floating)):
        raise ValueError(f"units must be a string or a number of mm per unit, got {units!r}")
    scale = float(units)
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"units as a number must be a positive number of mm per unit, got {units!r}")
    return scale


def inspect_mesh(vertices: np.ndarray, faces: np.ndarray) -> MeshReport:
    """Health report of a mesh ``vertices (n, 3)``, ``faces (m, 3)`` (no cleaning)."""
    n = len(vertices)
    f = np.asarray(faces, np.int64)
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    keys, counts = np.unique(edges[:, 0] * n + edges[:, 1], return_counts=True)
    boundary = keys[counts == 1]
    nonmanifold = int(np.count_nonzero(counts > 2))
    holes = 0
    if len(boundary):
        b = np.column_stack([boundary // n, boundary % n])
        used, local = np.unique(b, return_inverse=True)
        graph = coo_matrix((np.ones(len(b)), (local.reshape(-1, 2)[:, 0], local.reshape(-1, 2)[:, 1])), shape=(len(used),) * 2)
        holes = int(connected_components(graph, directed=False)[0])
    # face-connected components = components of the vertex graph over referenced vertices
    ref = np.unique(f)
    graph = coo_matrix((np.ones(len(keys)), (keys // n, keys % n)), shape=(n, n))
    labels = connected_components(graph, directed=False)[1]
    components = int(len(np.unique(labels[ref])))
    return MeshReport(
        n_vertices=n,
        n_faces=len(f),
        boundary_edges=int(len(boundary)),
        holes=holes,
        nonmanifold_edges=nonmanifold,
        components=components,
        watertight=bool(len(boundary) == 0 and nonmanifold == 0),
    )


def clean_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Merge exactly duplicated vertices, drop degenerate and duplicate faces and unused vertices.

    Only bitwise-identical positions are merged: scans can hold distinct vertices closer than
    any rounding tolerance, and merging those would tear the mesh. Returns the cleaned
    ``vertices (n, 3)``, ``faces (m, 3)`` and counts of what was removed.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    uniq, inverse = np.unique(v, axis=0, return_inverse=True)
    merged = len(v) - len(uniq)
    tm = trimesh.Trimesh(uniq, inverse.reshape(-1)[f], process=False)
    keep = tm.nondegenerate_faces()
    degenerate = int(np.count_nonzero(~keep))
    tm.update_faces(keep)
    keep = _deduplicate_faces(np.asarray(tm.faces))
    duplicates = int(len(tm.faces) - np.count_nonzero(keep))
    tm.update_faces(keep)
    tm.remove_unreferenced_vertices()
    removed = {"merged_vertices": merged, "removed_degenerate_faces": degenerate, "removed_duplicate_faces": duplicates}
    return np.asarray(tm.vertices), np.asarray(tm.faces, np.int64), removed


def _deduplicate_faces(faces: np.ndarray) -> np.ndarray:
    """Mask of faces to keep: one of each repeated face, none of an opposite-wound pair.

    An opposite-wound pair on the same three vertices is a zero-volume fin (left behind when
    a zero-length edge is merged); removing both closes the surface, keeping one would
    leave non-manifold edges.
    """
    key = np.sort(faces, axis=1)
    _, first, inverse, counts = np.unique(key, axis=0, return_index=True, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    keep = np.zeros(len(faces), bool)
    keep[first] = True
    for group in np.flatnonzero(counts > 1):
        members = np.flatnonzero(inverse == group)
        # winding parity: a cyclic rotation of the sorted key is even
        parity = {_cyclic_parity(faces[m]) for m in members}
        if len(parity) > 1:
            keep[members] = False
    return keep


def _cyclic_parity(face: np.ndarray) -> bool:
    """True when ``face`` is an even (cyclic) permutation of its sorted vertex order."""
    order = np.argsort(face)
    return bool(tuple(order) in {(0, 1, 2), (1, 2, 0), (2, 0, 1)})


def _read_open3d(path: Path, problems: list[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices and faces by Open3D, or None (with the reason appended to ``problems``)."""
    try:
        from ._open3d import o3d

        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            m = o3d.io.read_triangle_mesh(str(path))
        if len(m.triangles):
            return np.asarray(m.vertices, np.float64), np.asarray(m.triangles, np.int64)
        problems.append("Open3D found no triangles")
    except Exception as exc:  # noqa: BLE001 - any reader failure becomes one clear error
        problems.append(f"Open3D: {type(exc).__name__}: {exc}")
    return None


def _read_arrays(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces from ``path``: trimesh, then Open3D (Open3D first for PLY, which it
    parses faster); the error lists what each reader said."""
    problems: list[str] = []
    if path.suffix.lower() == ".ply":  # Open3D parses (ASCII) PLY several times faster
        arrays = _read_open3d(path, problems)
        if arrays is not None:
            return arrays
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
        if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces):
            return np.asarray(loaded.vertices, np.float64), np.asarray(loaded.faces, np.int64)
        problems.append("trimesh found no triangles")
    except Exception as exc:  # noqa: BLE001 - any reader failure becomes one clear error below
        problems.append(f"trimesh: {type(exc).__name__}: {exc}")
    if path.suffix.lower() != ".ply":
        arrays = _read_open3d(path, problems)
        if arrays is not None:
            return arrays
    raise MeshFileError(f"cannot read a triangle mesh from {path}: " + "; ".join(problems))


def _fmt_mm(x: float) -> str:
    return f"{x:.3g} mm" if x < 1000 else f"{x / 1000:.3g} m"


def check_units(vertices_mm: np.ndarray, faces: np.ndarray, units: str | float, where: str) -> None:
    """Reject a mesh whose size in its stated units is implausible for a touched object.

    Parameters
    ----------
    vertices_mm : (n, 3) float
        Vertices already scaled to mm with ``units``.
    faces : (m, 3) int
    units : str or float
        The units given (named in the message).
    where : str
        The file (named in the message).

    Raises
    ------
    MeshUnitsError
        The bounding-box diagonal is outside :data:`PLAUSIBLE_SIZE_MM`, or the median edge is
        shorter than :data:`MIN_MEDIAN_EDGE_MM`; the message names the likely units, for
        example ``the mesh is 0.09 mm across ...; its units are probably metres: units = "m"``.
    """
    diag = float(np.linalg.norm(vertices_mm.max(axis=0) - vertices_mm.min(axis=0)))
    tri = vertices_mm[faces]
    edge = float(np.median(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)))
    lo, hi = PLAUSIBLE_SIZE_MM
    if lo <= diag <= hi and edge >= MIN_MEDIAN_EDGE_MM:
        return
    scale = parse_units(units)
    raw = diag / scale  # in the file's own numbers
    fits = {name: raw * mm for name, mm in UNITS_MM.items() if lo <= raw * mm <= hi and edge / scale * mm >= MIN_MEDIAN_EDGE_MM}
    given = f"units = {units!r}".replace("'", '"')
    what = (f"the mesh is {_fmt_mm(diag)} across (bounding-box diagonal) with {given}, implausible for a "
            f"touched object ({_fmt_mm(lo)} to {_fmt_mm(hi)} across)" if not lo <= diag <= hi
            else f"its median edge is {edge:.3g} mm with {given}, implausibly fine for a scanned surface "
                 f"(at least {MIN_MEDIAN_EDGE_MM:g} mm)")
    if fits:  # the plausible unit nearest a hand-sized object (about 150 mm)
        name = min(fits, key=lambda k: abs(np.log(fits[k] / 150.0)))
        hint = f"its units are probably {_UNIT_NAMES[name]}: units = \"{name}\" ({_fmt_mm(fits[name])} across)"
    else:
        hint = "no named unit makes it plausible: check the file's units and scale"
    raise MeshUnitsError(f"mesh file {where}: {what}; {hint}")


def load_mesh(path: str | Path, units: str | float = "mm", *, clean: bool = True, check_size: bool = True) -> Mesh:
    """Load a mesh file, scale it to mm and clean it.

    Parameters
    ----------
    path : str or Path
        A PLY, OBJ, STL, OFF or GLB file (anything trimesh or Open3D reads), or
        ``"builtin:NAME"`` for a built-in mesh (then ``units`` is ignored: built-ins are in mm).
    units : str or float
        ``"mm"`` (default), ``"cm"``, ``"m"``, or mm per file unit.
    clean : bool
        Merge duplicates and drop degenerate / duplicate faces (default True).
    check_size : bool
        Reject a mesh whose size in ``units`` is implausible for a touched object
        (:func:`check_units`; default True: a units mistake is an error, not a silent sweep
        of nothing). False loads it anyway (programmatic use only).

    Returns
    -------
    Mesh
        In mm, with its :class:`MeshReport`.

    Raises
    ------
    MeshFileError
        Missing, empty, unreadable file or no triangles; the message names the file.
    MeshUnitsError
        The mesh is implausibly small or large in ``units`` (a subclass of MeshFileError).
    ValueError
        Bad ``units``.
    """
    text = str(path)
    if text.startswith(BUILTIN_PREFIX):
        return builtin_mesh(text[len(BUILTIN_PREFIX):])
    scale = parse_units(units)
    p = Path(path)
    if not p.exists():
        raise MeshFileError(f"mesh file not found: {p}")
    if not p.is_file():
        raise MeshFileError(f"mesh path is not a file: {p}")
    if p.stat().st_size == 0:
        raise MeshFileError(f"mesh file is empty: {p}")
    v, f = _read_arrays(p)
    v = v * scale
    if not np.all(np.isfinite(v)):
        raise MeshFileError(f"mesh file {p} has NaN or inf vertex coordinates")
    removed: dict[str, int] = {}
    if clean:
        v, f, removed = clean_mesh(v, f)
        if len(f) == 0:
            raise MeshFileError(f"mesh file {p} has only degenerate faces")
    if check_size:
        check_units(v, f, units, str(p))
    report = inspect_mesh(v, f)
    report = MeshReport(**{**report.__dict__, **removed})
    return Mesh(v, f, name=p.name, mm_per_unit=scale, report=report)


# ----------------------------------------------------------------------------- built-ins


def _ellipsoid_surface() -> Ellipsoid:
    return Ellipsoid(40.0, 30.0, 20.0)


def _torus_surface() -> Torus:
    return Torus(40.0, 15.0)


def bottle_profile() -> NeckProfile:
    """Neck profile with waist curvatures ``-0.0424`` (around) and ``+0.0172`` (along) 1/mm.

    The circumferential curvature at the waist is ``-1/waist``; the meridian curvature is
    ``f''(z0)``, as in the bottle neck of thesis Table 3.1.
    """
    return NeckProfile(waist=1.0 / 0.0424, curvature=0.0172, w_below=25.0, w_above=12.0, z0=0.0)


def _bottle_surface() -> SurfaceOfRevolution:
    return SurfaceOfRevolution(bottle_profile())


def _pebble_surface() -> DeformedEllipsoid:
    return DeformedEllipsoid(35.0, 25.0, 15.0, eps=0.12, kx=2 * np.pi / 70, ky=2 * np.pi / 55, kz=2 * np.pi / 80, phase=0.7)


def _saddle_surface() -> PolynomialGraph:
    # k1 = 0.03, k2 = -0.05 1/mm at the origin, plus a small cubic so it is not a pure quadric.
    return PolynomialGraph({(2, 0): 0.015, (0, 2): -0.025, (2, 1): 2e-4, (0, 3): -1e-4})


BUILTIN_SURFACES = {
    "ellipsoid": _ellipsoid_surface,
    "torus": _torus_surface,
    "bottle": _bottle_surface,
    "pebble": _pebble_surface,
    "saddle": _saddle_surface,
}


def builtin_surface(name: str) -> ImplicitSurface:
    """The exact surface of built-in mesh ``name`` (one of :data:`BUILTINS`)."""
    if name not in BUILTIN_SURFACES:
        raise ValueError(f"unknown built-in mesh {name!r}; expected one of {list(BUILTINS)}")
    return BUILTIN_SURFACES[name]()


def _star_mesh(surface: ImplicitSurface, radius: float, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Icosphere directions pushed radially onto a star-shaped surface (bisection)."""
    # icosphere edge ~ 1.1 * R / 2^s
    sub = int(np.clip(np.ceil(np.log2(1.1 * radius / resolution)), 1, 8))
    ico = trimesh.creation.icosphere(subdivisions=sub, radius=1.0)
    u = np.asarray(ico.vertices, np.float64)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    lo = np.zeros(len(u))
    hi = np.full(len(u), 3.0 * radius)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        inside = surface.value(u * mid[:, None]) < 0
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    return u * (0.5 * (lo + hi))[:, None], np.asarray(ico.faces, np.int64)


def _grid_faces(rows: int, cols: int, wrap: bool) -> np.ndarray:
    """Triangles of a ``rows x cols`` vertex grid (row-major), columns wrapping if ``wrap``."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap else cols - 1), indexing="ij")
    a = r * cols + c
    b = r * cols + (c + 1) % cols
    d = (r + 1) * cols + c
    e = (r + 1) * cols + (c + 1) % cols
    return np.concatenate([np.stack([a, b, e], -1).reshape(-1, 3), np.stack([a, e, d], -1).reshape(-1, 3)])


def _builtin_geometry(name: str, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    surface = builtin_surface(name)
    if name == "ellipsoid":
        sub = int(np.clip(np.ceil(np.log2(1.1 * 40.0 / resolution)), 1, 8))
        ico = trimesh.creation.icosphere(subdivisions=sub, radius=1.0)
        u = np.asarray(ico.vertices) / np.linalg.norm(ico.vertices, axis=1, keepdims=True)
        return u * np.array([40.0, 30.0, 20.0]), np.asarray(ico.faces, np.int64)
    if name == "pebble":
        return _star_mesh(surface, 35.0, resolution)
    if name == "torus":
        R, r = 40.0, 15.0
        n_major = int(np.ceil(2 * np.pi * (R + r) / resolution))
        n_minor = int(np.ceil(2 * np.pi * r / resolution))
        phi, theta = np.meshgrid(
            np.linspace(0, 2 * np.pi, n_major, endpoint=False),
            np.linspace(0, 2 * np.pi, n_minor, endpoint=False),
            indexing="ij",
        )
        rho = R + r * np.cos(theta)
        v = np.stack([rho * np.cos(phi), rho * np.sin(phi), r * np.sin(theta)], -1).reshape(-1, 3)
        # rows = major index; wrap columns (minor) and close the major loop by hand
        f = _grid_faces(n_major + 1, n_minor, wrap=True)
        f = np.where(f >= n_major * n_minor, f - n_major * n_minor, f)
        return v, f
    if name == "bottle":
        prof = bottle_profile()
        z_lo, z_hi = -60.0, 25.0
        n_theta = int(np.ceil(2 * np.pi * float(prof(np.array([z_lo]))[0]) / resolution))
        # rows spaced ~resolution along the meridian arc
        zs = np.linspace(z_lo, z_hi, 4000)
        arc = np.concatenate([[0], np.cumsum(np.hypot(np.diff(zs), np.diff(prof(zs))))])
        n_z = int(np.ceil(arc[-1] / resolution)) + 1
        z = np.interp(np.linspace(0, arc[-1], n_z), arc, zs)
        theta = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
        zz, tt = np.meshgrid(z, theta, indexing="ij")
        rr = prof(zz.ravel()).reshape(zz.shape)
        v = np.stack([rr * np.cos(tt), rr * np.sin(tt), zz], -1).reshape(-1, 3)
        return v, _grid_faces(n_z, n_theta, wrap=True)
    if name == "saddle":
        half = 30.0
        n = int(np.ceil(2 * half / resolution)) + 1
        xs = np.linspace(-half, half, n)
        xx, yy = np.meshgrid(xs, xs, indexing="ij")
        pts = np.column_stack([xx.ravel(), yy.ravel(), np.zeros(n * n)])
        pts[:, 2] = pts[:, 2] - surface.value(pts)  # z = f(x, y)
        return pts, _grid_faces(n, n, wrap=False)
    raise ValueError(f"unknown built-in mesh {name!r}; expected one of {list(BUILTINS)}")


def builtin_mesh(name: str, resolution_mm: float = 1.5, noise_mm: float = 0.0, seed: int = 0) -> Mesh:
    """A built-in analytic mesh, generated deterministically.

    ==========  =====================================================================
    name        shape (mm)
    ==========  =====================================================================
    ellipsoid   semi-axes 40, 30, 20 about the origin (closed)
    torus       R = 40, r = 15 about the z axis (closed; inner half hyperbolic)
    bottle      open surface of revolution about z, z in [-60, 25]; hyperbolic neck at
                z = 0 with curvatures -0.0424 and +0.0172 1/mm (thesis Table 3.1)
    pebble      deformed ellipsoid 35 x 25 x 15 with a smooth bump field (closed)
    saddle      open graph z = f(x, y) over [-30, 30]^2, k1 = 0.03, k2 = -0.05 at 0
    ==========  =====================================================================

    Parameters
    ----------
    name : str
        One of :data:`BUILTINS`.
    resolution_mm : float
        Target edge length, mm (default 1.5, like the YCB scans).
    noise_mm : float
        Standard deviation of scanner-like noise: each vertex moves along the exact normal
        by a Gaussian amount (default 0, the vertices lie on the exact surface).
    seed : int
        Seed of the noise generator.

    Returns
    -------
    Mesh
        With ``surface`` set to the exact (noise-free) surface.
    """
    surface = builtin_surface(name)
    if not (isinstance(resolution_mm, (int, float)) and 0.05 <= resolution_mm <= 20):
        raise ValueError(f"resolution_mm must be a number in [0.05, 20] mm, got {resolution_mm!r}")
    if not (isinstance(noise_mm, (int, float)) and noise_mm >= 0 and math.isfinite(noise_mm)):
        raise ValueError(f"noise_mm must be a non-negative number, got {noise_mm!r}")
    v, f = _builtin_geometry(name, float(resolution_mm))
    # wind every built-in outward: face normals along the exact outward normal
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if np.einsum("ij,ij->i", fn, surface.gradient(tri.mean(axis=1))).sum() < 0:
        f = f[:, ::-1].copy()
    if noise_mm > 0:
        g = surface.gradient(v)
        n = g / np.linalg.norm(g, axis=1, keepdims=True)
        v = v + np.random.default_rng(seed).normal(0.0, noise_mm, len(v))[:, None] * n
    label = name if noise_mm == 0 else f"{name}(noise={noise_mm:g}mm, seed={seed})"
    return Mesh(v, f, name=label, mm_per_unit=1.0, surface=surface)


def export_builtin(name: str, directory: str | Path | None = None, **kwargs: float) -> Path:
    """Write built-in mesh ``name`` as PLY (mm) into ``directory`` (default ``meshes/cache``).

    ``kwargs`` are passed to :func:`builtin_mesh`. Returns the file path.
    """
    mesh = builtin_mesh(name, **kwargs)
    out = Path(directory) if directory is not None else CACHE_DIR
    out.mkdir(parents=True, exist_ok=True)
    suffix = "".join(f"_{k}{v:g}" for k, v in sorted(kwargs.items()))
    path = out / f"{name}{suffix}.ply"
    mesh.trimesh.export(str(path))
    return path
