"""Ground truth at a reference point, and mesh validation (thesis Section 3.4.1).

* :func:`libigl_curvature`: libigl's ``principal_curvature`` on a crop of the mesh around
  the point (the cost does not grow with the mesh), converted to the toolkit's convention.
  This module is the one place that calls libigl and pins its conventions: libigl returns
  ``(PD1, PD2, PV1, PV2)`` with ``PV1 >= PV2`` and curvature positive where the surface bends
  away from the normal of its face winding (a sphere wound outward gives ``+1/r``); the
  toolkit takes ``z`` along the outward normal and ``k = z_xx`` (the outside of a sphere is
  ``-1/r``), with ``k1 >= k2``. So with the winding outward ``k1 = -PV2``, ``k2 = -PV1``,
  ``d1 = PD2``; with it inward the signs stay and the order too.
* :func:`exact_truth`: the exact values on an analytic surface.
* :func:`mesh_validation`: mesh vertices in a Darboux frame, those projecting inside the
  convex hull of the data curves' projections, and the mesh-to-data and mesh-to-patch errors.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import igl
import numpy as np
import trimesh
from scipy.interpolate import LinearNDInterpolator
from scipy.spatial import ConvexHull, Delaunay, QhullError, cKDTree

from .analytic import ImplicitSurface, exact_curvature, project_to_surface
from .curves import DataCurve
from .execution.threads import one_blas_thread
from .geometry import as_points, as_unit3, as_vector3, unit
from .mesh import Mesh

CROP_MARGIN = 2.0
"""Automatic crop radius = ``CROP_MARGIN * (radius + 2)`` local mean edge lengths."""

HULL_TOLERANCE_MM = 1e-9
"""A vertex on the hull boundary within this distance (mm) counts as inside."""


@dataclass(frozen=True)
class LibiglSettings:
    """Settings of libigl's ``principal_curvature`` (quadric fit, Panozzo et al.).

    Attributes
    ----------
    radius : int
        Neighbourhood size: number of rings with ``use_kring`` (default), otherwise the ball
        radius in mean edge lengths.
    use_kring : bool
        Ring neighbourhood (True) or ball neighbourhood (False).
    crop_radius_mm : float or None
        Radius of the crop around the point, mm; None picks
        ``CROP_MARGIN * (radius + 2) * local mean edge length`` (around the point).
    """

    radius: int = 5
    use_kring: bool = True
    crop_radius_mm: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.radius, bool) or not isinstance(self.radius, (int, np.integer)) or self.radius < 1:
            raise ValueError(f"libigl radius must be an integer >= 1, got {self.radius!r}")
        if self.crop_radius_mm is not None and not (np.isfinite(self.crop_radius_mm) and self.crop_radius_mm > 0):
            raise ValueError(f"crop_radius_mm must be > 0 or None, got {self.crop_radius_mm!r}")


@dataclass(frozen=True)
class CurvatureTruth:
    """Principal curvatures at one point, toolkit convention (convex negative, ``k1 >= k2``).

    Attributes
    ----------
    point : (3,) float
        Where the values hold (on the surface), mm.
    k1, k2 : float
        Principal curvatures, 1/mm.
    d1, d2 : (3,) float
        Unit principal directions, ``d1 x d2 = normal``.
    normal : (3,) float
        Unit outward normal.
    source : str
        ``"libigl"`` or ``"exact"``.
    n_faces : int
        Faces the computation used (the crop size for libigl, 0 for exact).
    """

    point: np.ndarray
    k1: float
    k2: float
    d1: np.ndarray
    d2: np.ndarray
    normal: np.ndarray
    source: str
    n_faces: int = 0

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready values."""
        return {
            "k1": float(self.k1),
            "k2": float(self.k2),
            "d1": self.d1.tolist(),
            "d2": self.d2.tolist(),
            "normal": self.normal.tolist(),
            "point": self.point.tolist(),
            "n_faces": int(self.n_faces),
        }


def angle_between_deg(a: np.ndarray, b: np.ndarray, line: bool = False) -> float:
    """Angle between the vectors ``a`` and ``b`` (3,), deg; as lines (0 to 90) if ``line``."""
    c = float(np.clip(np.dot(unit(np.asarray(a, float)), unit(np.asarray(b, float))), -1.0, 1.0))
    if line:
        c = abs(c)
    return float(np.degrees(np.arccos(c)))


def curvature_errors(est: dict[str, Any] | None, truth: dict[str, Any] | None) -> dict[str, Any] | None:
    """Errors of an estimate ``{k1, k2, normal, d1}`` against a truth of the same form.

    Returns ``dk1, dk2`` (estimate minus truth, 1/mm), ``rel`` =
    ``max(|dk1|, |dk2|) / max(|k1|, |k2|)`` of the truth, ``normal_deg`` and ``d1_deg`` (deg,
    as lines; None when the truth is within 5 % of umbilic, where directions mean nothing);
    None when either is None.
    """
    if truth is None or est is None:
        return None
    dk1, dk2 = est["k1"] - truth["k1"], est["k2"] - truth["k2"]
    scale = max(abs(truth["k1"]), abs(truth["k2"]), 1e-300)
    out = {"dk1": dk1, "dk2": dk2, "rel": max(abs(dk1), abs(dk2)) / scale,
           "normal_deg": angle_between_deg(est["normal"], truth["normal"])}
    umb = (truth["k1"] - truth["k2"]) < 0.05 * scale
    out["d1_deg"] = None if umb or est.get("d1") is None else angle_between_deg(est["d1"], truth["d1"], line=True)
    return out


def _mesh_arrays(mesh: Mesh | tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(mesh, Mesh):
        return mesh.vertices, mesh.faces
    try:
        v, f = mesh
    except (TypeError, ValueError):
        raise ValueError("mesh must be a Mesh or a (vertices (n, 3), faces (m, 3)) pair") from None
    v = as_points(v, "mesh vertices", 3)
    f = np.asarray(f, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"mesh faces must have shape (m, 3) with m >= 1, got {f.shape}")
    return v, f


def _closest(vertices: np.ndarray, faces: np.ndarray, point: np.ndarray) -> tuple[np.ndarray, int]:
    """Closest surface point ``(3,)`` to ``point`` and the index of its triangle (libigl)."""
    _, idx, pts = igl.point_mesh_squared_distance(
        np.ascontiguousarray(point[None], dtype=np.float64), np.ascontiguousarray(vertices), np.ascontiguousarray(faces)
    )
    return pts[0], int(idx[0])


class MeshIndex:
    """Spatial index of a mesh for crops: a k-d tree of the vertices and vertex -> faces.

    Built once per mesh (``O(n log n)``); each crop then costs ``O(log n + crop size)``.
    :func:`mesh_index` caches one per :class:`Mesh`.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.vertices = vertices
        self.faces = faces
        self.tree = cKDTree(vertices)
        flat = faces.ravel()
        order = np.argsort(flat, kind="stable")
        self._face_of = order // 3
        self._starts = np.searchsorted(flat[order], np.arange(len(vertices) + 1))

    def faces_of(self, vertex_ids: np.ndarray) -> np.ndarray:
        """Unique faces touching any of ``vertex_ids``."""
        starts, stops = self._starts[vertex_ids], self._starts[vertex_ids + 1]
        counts = stops - starts
        if counts.sum() == 0:
            return np.zeros(0, np.int64)
        offsets = np.repeat(starts - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())
        return np.unique(self._face_of[offsets])

    def local_edge_length(self, point: np.ndarray) -> float:
        """Mean edge length of the faces around the vertex nearest ``point``, mm."""
        _, i = self.tree.query(point)
        tri = self.vertices[self.faces[self.faces_of(np.array([int(i)]))]]
        return float(np.mean(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)))


_INDEX_CACHE: "weakref.WeakKeyDictionary[Mesh, MeshIndex]" = weakref.WeakKeyDictionary()


def mesh_index(mesh: Mesh | tuple[np.ndarray, np.ndarray]) -> MeshIndex:
    """The :class:`MeshIndex` of ``mesh``, cached for :class:`Mesh` objects."""
    if isinstance(mesh, Mesh):
        if mesh not in _INDEX_CACHE:
            _INDEX_CACHE[mesh] = MeshIndex(mesh.vertices, mesh.faces)
        return _INDEX_CACHE[mesh]
    return MeshIndex(*_mesh_arrays(mesh))


def _local_edge_length(vertices: np.ndarray, faces: np.ndarray, point: np.ndarray, index: MeshIndex | None) -> float:
    if index is not None:
        return index.local_edge_length(point)
    i = int(np.argmin(np.linalg.norm(vertices - point, axis=1)))
    tri = vertices[faces[np.any(faces == i, axis=1)]]
    return float(np.mean(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)))


def crop_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    point: np.ndarray,
    radius_mm: float,
    index: MeshIndex | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The surface sheet around ``point``: faces with all vertices within ``radius_mm``,
    restricted to the connected component nearest the point.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    point : (3,) float
        mm.
    radius_mm : float
    index : MeshIndex, optional
        Of the same mesh; with it the crop costs ``O(log n + crop size)``.

    Returns
    -------
    vertices : (k, 3) float
    faces : (j, 3) int
        The crop, re-indexed. Raises ``ValueError`` when no face lies within the radius.
    """
    p = as_vector3(point, "point")
    if index is not None:
        near_ids = np.asarray(index.tree.query_ball_point(p, radius_mm), dtype=np.int64)
        cand = index.faces_of(near_ids)
    else:
        cand = np.arange(len(faces))
    cand_faces = faces[cand]
    inside = (np.linalg.norm(vertices[cand_faces] - p, axis=2) <= radius_mm).all(axis=1)
    kept = cand_faces[inside]
    if len(kept) == 0:
        raise ValueError(f"no mesh face lies within {radius_mm:g} mm of {p.tolist()}: increase the crop radius")
    used, local = np.unique(kept, return_inverse=True)
    sub = trimesh.Trimesh(vertices[used], local.reshape(-1, 3), process=False)
    components = trimesh.graph.connected_components(sub.face_adjacency, nodes=np.arange(len(sub.faces)), min_len=1)
    if len(components) > 1:
        tri = _closest(np.asarray(sub.vertices), np.asarray(sub.faces, np.int64), p)[1]
        # trimesh gives arrays, or lists when no two faces share an edge (faces touching at
        # a vertex only)
        keep = next(c for c in components if tri in set(np.asarray(c).tolist()))
        sub.update_faces(np.isin(np.arange(len(sub.faces)), keep))
        sub.remove_unreferenced_vertices()
    return np.asarray(sub.vertices), np.asarray(sub.faces, np.int64)


def libigl_curvature(
    mesh: Mesh | tuple[np.ndarray, np.ndarray],
    point: np.ndarray,
    settings: LibiglSettings | None = None,
    outward: np.ndarray | None = None,
    crop: bool = True,
) -> CurvatureTruth:
    """libigl principal curvatures at ``point``, in the toolkit's convention.

    Computed on a crop of the mesh around the point (``crop=False`` uses the whole mesh, for
    comparison). The values at the three vertices of the closest triangle are combined as
    curvature tensors ``k1 d1 d1^T + k2 d2 d2^T`` with barycentric weights, so the result
    varies smoothly with the point and does not depend on the sign of libigl's directions.

    Parameters
    ----------
    mesh : Mesh or (vertices (n, 3), faces (m, 3))
        Triangle mesh in mm.
    point : (3,) float
        On or near the surface, mm (the closest surface point is used).
    settings : LibiglSettings, optional
    outward : (3,) float, optional
        A direction on the outer side of the surface there (for example ``-approach``). When
        given, the normal is oriented by it; otherwise the face winding is taken as outward.
    crop : bool
        Crop first (default True).

    Returns
    -------
    CurvatureTruth
    """
    s = settings or LibiglSettings()
    v, f = _mesh_arrays(mesh)
    p = as_vector3(point, "point")
    if crop:
        # a Mesh gets a cached spatial index (crop cost independent of the mesh size);
        # plain arrays are cropped by one linear pass instead of building an index
        index = mesh_index(mesh) if isinstance(mesh, Mesh) else None
        radius = s.crop_radius_mm
        if radius is None:
            radius = CROP_MARGIN * (s.radius + 2) * _local_edge_length(v, f, p, index)
        v, f = crop_mesh(v, f, p, radius, index=index)
    pd1, pd2, pv1, pv2, _bad = igl.principal_curvature(
        np.ascontiguousarray(v), np.ascontiguousarray(f), int(s.radius), bool(s.use_kring)
    )
    normals = igl.per_vertex_normals(np.ascontiguousarray(v), np.ascontiguousarray(f))
    closest, tri = _closest(v, f, p)
    corners = f[tri]
    bary = trimesh.triangles.points_to_barycentric(v[corners][None], closest[None])[0]
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum()
    n_wind = unit(bary @ normals[corners])
    flip = outward is not None and float(n_wind @ as_unit3(outward, "outward")) < 0
    sign = 1.0 if flip else -1.0  # libigl's value relative to the winding normal
    tensor = np.zeros((3, 3))
    for w, c in zip(bary, corners):
        # libigl gives zero directions (with zero values) where the surface is flat
        a, b = (unit(d) if np.any(d) else d for d in (pd1[c], pd2[c]))
        tensor += w * sign * (pv1[c] * np.outer(a, a) + pv2[c] * np.outer(b, b))
    n = -n_wind if flip else n_wind
    proj = np.eye(3) - np.outer(n, n)
    vals, vecs = np.linalg.eigh(proj @ tensor @ proj)
    drop = int(np.argmax(np.abs(vecs.T @ n)))
    keep = [j for j in range(3) if j != drop]
    (k2, k1), e1 = vals[keep], vecs[:, keep[1]]
    d1 = unit(e1 - n * (e1 @ n))
    return CurvatureTruth(
        point=closest,
        k1=float(k1),
        k2=float(k2),
        d1=d1,
        d2=np.cross(n, d1),
        normal=n,
        source="libigl",
        n_faces=len(f),
    )


def exact_truth(surface: ImplicitSurface, point: np.ndarray) -> CurvatureTruth:
    """Exact principal curvatures of an analytic ``surface`` at the surface point nearest
    ``point`` ``(3,)`` mm (reached by Newton steps along the gradient)."""
    p = project_to_surface(surface, as_vector3(point, "point")[None])
    e = exact_curvature(surface, p)
    return CurvatureTruth(
        point=p[0], k1=float(e.k1[0]), k2=float(e.k2[0]), d1=e.d1[0], d2=e.d2[0],
        normal=e.normal[0], source="exact", n_faces=0,
    )


# ----------------------------------------------------------------------------- validation


FrameLike = Any
"""``(origin (3,), axes (3, 3))`` with rows ``d1, d2, normal``, or an object with ``to_frame``."""


def to_frame(points: np.ndarray, frame: FrameLike) -> np.ndarray:
    """World points ``(n, 3)`` mm into the frame's coordinates ``(n, 3)``.

    ``frame`` is ``(origin, axes)`` (origin ``(3,)``; ``axes`` ``(3, 3)`` whose rows are the
    unit x, y, z axes, e.g. ``d1, d2, normal``) or any object with a ``to_frame(points)``
    method (such as a Monge patch).
    """
    pts = as_points(points, "points")
    if hasattr(frame, "to_frame"):
        out = np.asarray(frame.to_frame(pts), dtype=np.float64)
        if out.shape != pts.shape:
            raise ValueError(f"frame.to_frame returned shape {out.shape}, expected {pts.shape}")
        return out
    try:
        origin, axes = frame
    except (TypeError, ValueError):
        raise ValueError("frame must be (origin (3,), axes (3, 3)) or have a to_frame method") from None
    o = as_vector3(origin, "frame origin")
    r = np.asarray(axes, dtype=np.float64)
    if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-9):
        raise ValueError("frame axes must be a (3, 3) orthonormal matrix with rows x, y, z")
    return (pts - o) @ r.T


def frame_axes(frame: FrameLike) -> tuple[np.ndarray, np.ndarray]:
    """World ``origin (3,)`` and ``axes (3, 3)`` (rows x, y, z) of a frame.

    For an object with only ``to_frame`` (assumed rigid: ``R (x - origin)``) they are
    recovered from the images of the origin and the unit vectors.
    """
    if hasattr(frame, "to_frame"):
        img = np.asarray(frame.to_frame(np.vstack([np.zeros(3), np.eye(3)])), dtype=np.float64)
        cols = img[1:] - img[0]  # row i = R e_i = column i of R
        r = cols.T
        return -r.T @ img[0], r
    origin, axes = frame
    return as_vector3(origin, "frame origin"), np.asarray(axes, dtype=np.float64)


def _height_fn(height: Any) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    if hasattr(height, "height"):
        return height.height
    if callable(height):
        return height
    raise ValueError("height must be callable as height(x, y) or have a .height(x, y) method")


@dataclass(frozen=True)
class MeshValidation:
    """Section 3.4.1 errors (mean absolute values in mm; None where not computed).

    Attributes
    ----------
    n_selected : int
        Mesh vertices projecting inside the convex hull of the curves' projections.
    error_data_mm, max_error_data_mm : float or None
        Mean / max of ``|z_data - z_mesh(x, y)|`` over data points inside the mesh sheet.
    n_data_points : int
        Data points that entered that error.
    error_height_mm, max_error_height_mm : float or None
        Mean / max of ``|z_vertex - h(x_vertex, y_vertex)|`` over selected vertices.
    """

    n_selected: int
    error_data_mm: float | None
    max_error_data_mm: float | None
    n_data_points: int
    error_height_mm: float | None = None
    max_error_height_mm: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready values."""
        return dict(self.__dict__)


def mesh_validation(
    mesh: Mesh | tuple[np.ndarray, np.ndarray],
    curves: Sequence[DataCurve | np.ndarray],
    frame: FrameLike,
    height: Any | None = None,
    crop_radius_mm: float | None = None,
) -> MeshValidation:
    """Compare a mesh with data curves (and a height function) in a Darboux frame.

    1. Mesh vertices and data points go into the frame (origin at the reference point,
       x, y along ``d1, d2``, z along the normal).
    2. Only the mesh sheet at the reference point is considered: the connected crop within
       ``crop_radius_mm`` (default 1.5 x the farthest data point) whose vertex normals face
       the frame's z axis, so the far side of a closed object never counts.
    3. Vertices of that sheet projecting inside the convex hull of the data points' ``(x, y)``
       projections are selected (scipy ``ConvexHull`` / ``Delaunay``).
    4. Error to the data: for each data point, the sheet's height at its ``(x, y)`` (linear
       interpolation over the sheet's vertices) against its ``z``. Error to the height
       function: ``|z - h(x, y)|`` at each selected vertex.

    Parameters
    ----------
    mesh : Mesh or (vertices (n, 3), faces (m, 3))
    curves : sequence of DataCurve or (k, 3) arrays
        Data points, mm.
    frame : (origin, axes) or object with ``to_frame``
        See :func:`to_frame`.
    height : callable ``h(x, y)`` or object with ``.height(x, y)``, optional
        A surface patch in frame coordinates (mm -> mm).
    crop_radius_mm : float, optional

    Returns
    -------
    MeshValidation
    """
    v, f = _mesh_arrays(mesh)
    if not curves:
        raise ValueError("curves must contain at least one data curve")
    data = np.concatenate([as_points(c.points if isinstance(c, DataCurve) else c, "curve points") for c in curves])
    local_data = to_frame(data, frame)
    origin_world, axes = frame_axes(frame)
    reach = float(np.max(np.linalg.norm(local_data, axis=1)))
    radius = float(crop_radius_mm) if crop_radius_mm is not None else 1.5 * reach + 1e-9
    cv, cf = crop_mesh(v, f, origin_world, radius, index=mesh_index(mesh) if isinstance(mesh, Mesh) else None)
    normals = igl.per_vertex_normals(np.ascontiguousarray(cv), np.ascontiguousarray(cf))
    along = normals @ axes[2]
    # the winding may be inward: keep the side that the vertex nearest the origin faces
    nearest = int(np.argmin(np.linalg.norm(cv - origin_world, axis=1)))
    side = 1.0 if along[nearest] >= 0 else -1.0
    facing = along * side > 0.0
    sheet = to_frame(cv[facing], frame)
    try:
        hull = ConvexHull(local_data[:, :2])
    except QhullError as exc:
        raise ValueError(f"data points do not span an area in the tangent plane: {exc}") from None
    inside = np.all(sheet[:, :2] @ hull.equations[:, :2].T + hull.equations[:, 2] <= HULL_TOLERANCE_MM, axis=1)
    selected = sheet[inside]

    err_data = max_data = None
    n_data = 0
    if len(sheet) >= 3:
        try:
            interp = LinearNDInterpolator(Delaunay(sheet[:, :2]), sheet[:, 2])
            with one_blas_thread():  # threaded, it took 7 s instead of 4 ms on a busy machine
                z_mesh = interp(local_data[:, :2])
            ok = np.isfinite(z_mesh)
            n_data = int(np.count_nonzero(ok))
            if n_data:
                e = np.abs(local_data[ok, 2] - z_mesh[ok])
                err_data, max_data = float(e.mean()), float(e.max())
        except QhullError:
            pass

    err_h = max_h = None
    if height is not None and len(selected):
        h = np.asarray(_height_fn(height)(selected[:, 0], selected[:, 1]), dtype=np.float64)
        if h.shape != (len(selected),) or not np.all(np.isfinite(h)):
            raise ValueError(f"height(x, y) must return {len(selected)} finite values")
        e = np.abs(selected[:, 2] - h)
        err_h, max_h = float(e.mean()), float(e.max())
    return MeshValidation(
        n_selected=int(len(selected)),
        error_data_mm=err_data,
        max_error_data_mm=max_data,
        n_data_points=n_data,
        error_height_mm=err_h,
        max_error_height_mm=max_h,
    )
