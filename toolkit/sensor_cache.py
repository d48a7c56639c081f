"""Ideal ray-cast sensors of one mesh, one per cell, in memory bounded by a budget.

A sweep touches a mesh at many points. :class:`SensorCache` serves every point of one
:data:`CELL_MM` cell with one :class:`CellSensor`, whose ray-casting scene is built at the
cell centre (so which scene serves a point depends on the point only, never on the order of
the queries). Two things keep the memory bounded whatever the mesh and the number of cells:

1. **Crop.** A cell's scene holds only the triangles that meet the ball of radius
   ``REBASE_MM + reach_mm`` about its origin (90 mm by default: a part of a large mesh),
   not the whole mesh, so its size scales with the faces near the cell.
2. **Budget.** Live scenes are counted in estimated bytes (:data:`BYTES_PER_FACE` per
   triangle held) in a :class:`ScenePool`, shared by every cache of a worker; when a new scene
   takes the total over the budget, the least recently used scenes are released (a released
   sensor rebuilds the same scene, at its cell centre, when it is used again).

Results are those of a :class:`~toolkit.sensing.RaycastSensor` on the whole mesh with the
same scene origin: a ray is cast on the crop, and it is cast again, on a transient scene of
every triangle that can meet it (found with a k-d tree of the triangle centroids), whenever
the part of it that lies outside the ball, before its hit (or all of it, for a miss), passes
through a voxel of the mesh's :class:`Occupancy` grid, that is, wherever a triangle left out
of the crop could have stopped it first (a ray through the object to its far side, past a
silhouette, across a hole). The test is conservative: it can send a ray beyond the crop
without need (one grazing the surface just outside the ball), never the other way round. The
same holds for the distance queries of a round tip: a distance found in the crop is kept
where no left-out triangle can be nearer, else it is found among the triangles that can be.

Units: mm; memory in bytes.
"""

from __future__ import annotations

import os
import weakref
from collections import OrderedDict
from typing import Any, Callable

import numpy as np

from ._open3d import o3d
from .mesh import Mesh
from .sensing import REBASE_MM, RaycastSensor, _INVALID_ID, _Scene

#: Edge of the cells of :class:`SensorCache`: every point of a cell is within 0.9 REBASE_MM
#: of the cell centre, so one ray-casting scene (built at the centre) serves the whole cell.
CELL_MM = 0.9 * 2.0 * REBASE_MM / np.sqrt(3.0)

CROP_REACH_MM = 40.0
"""Default margin of a cell's crop beyond ``REBASE_MM`` (mm): a curve traced from a point of
the cell that stays within this of the scene's reach is served by the crop alone. It sets the
crop's size and how often a ray needs the whole mesh, never the result."""

BYTES_PER_FACE = 130
"""Estimated bytes per triangle of a live scene: Open3D's ``RaycastingScene`` with its
bounding-volume hierarchy built (about 64 B, measured on 1.3M faces), the float64 face planes
(32 B) and the crop's index and vertex arrays (the resident memory of a worker follows this
estimate to within ~10 %, ``benchmarks/bench_sweep_memory.py``)."""

BUDGET_ENV = "TOUCHPATCH_SCENE_BUDGET_MB"
"""Environment variable: the scene budget of every :class:`ScenePool` made without an
explicit one, in MB (default :data:`DEFAULT_BUDGET_MB`)."""

DEFAULT_BUDGET_MB = 1024.0
"""Default scene budget per worker thread, MB."""

OCCUPANCY_CELLS = 160
"""The occupancy grid has at most this many voxels along the bounding box's diagonal
(voxels of at least :data:`OCCUPANCY_MIN_VOXEL_MM`): at most ~4M bytes."""

OCCUPANCY_MIN_VOXEL_MM = 1.0


def default_budget_bytes() -> int:
    """The scene budget from ``$TOUCHPATCH_SCENE_BUDGET_MB`` (or :data:`DEFAULT_BUDGET_MB`), bytes.

    Raises
    ------
    ValueError
        The variable is set to something other than a positive number.
    """
    text = os.environ.get(BUDGET_ENV)
    if text is None or not text.strip():
        return int(DEFAULT_BUDGET_MB * 2**20)
    try:
        mb = float(text)
    except ValueError:
        mb = -1.0
    if not (np.isfinite(mb) and mb > 0):
        raise ValueError(f"${BUDGET_ENV} must be a positive number of MB, got {text!r}")
    return int(mb * 2**20)


def _check_budget(b: Any) -> int:
    if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or b <= 0:
        raise ValueError(f"budget_bytes must be a positive integer, got {b!r}")
    return int(b)


class ScenePool:
    """Least-recently-used accounting of live ray-casting scenes under a byte budget.

    Parameters
    ----------
    budget_bytes : int, optional
        Default :func:`default_budget_bytes`. The scene in use is never released, so one
        scene larger than the budget is still served (alone).
    reserved : callable, optional
        Bytes held beside the scenes that count against the same budget (the meshes of a
        :class:`toolkit.sweep.worker.WorkerCache`).
    overflow : callable, optional
        Called with the sensor in use when releasing every other scene was not enough (the
        worker cache then drops other meshes).
    """

    def __init__(self, budget_bytes: int | None = None, reserved: Callable[[], int] | None = None,
                 overflow: "Callable[[CellSensor | None], None] | None" = None) -> None:
        self.budget_bytes = _check_budget(default_budget_bytes() if budget_bytes is None else budget_bytes)
        self.reserved = reserved if reserved is not None else (lambda: 0)
        self.overflow = overflow
        self._live: OrderedDict[int, CellSensor] = OrderedDict()
        self.evictions = 0
        self.peak_bytes = 0

    @property
    def live_bytes(self) -> int:
        """Estimated bytes of every live scene now."""
        return sum(s.nbytes for s in self._live.values())

    def __len__(self) -> int:
        return len(self._live)

    def use(self, sensor: "CellSensor") -> None:
        """Mark ``sensor`` as just used; release the least recently used others while over budget."""
        self._live[id(sensor)] = sensor
        self._live.move_to_end(id(sensor))
        self.trim(keep=sensor)

    def trim(self, keep: "CellSensor | None" = None) -> None:
        """Release least recently used sensors (other than ``keep``) until within the budget."""
        total = self.live_bytes
        self.peak_bytes = max(self.peak_bytes, total)
        room = self.budget_bytes - int(self.reserved())
        for key in list(self._live):
            if total <= room:
                break
            s = self._live[key]
            if s is keep:
                continue
            total -= s.nbytes
            self.forget(s)
            s.release()
            self.evictions += 1
        if total > room and self.overflow is not None:
            self.overflow(keep)

    def forget(self, sensor: "CellSensor") -> None:
        """Stop counting ``sensor`` (it holds nothing, or its owner dropped it)."""
        self._live.pop(id(sensor), None)


class Occupancy:
    """Voxels a triangle of ``mesh`` may touch, dilated by one voxel (a conservative test).

    Each triangle marks every voxel its bounding box overlaps; the dilation makes the sampled
    segment test of :meth:`segments_free` exact in one direction: a segment that meets a
    triangle always has a sample in a marked voxel.

    Attributes
    ----------
    lo : (3,) float
        Corner of the grid, mm (the bounding box less one voxel).
    voxel_mm : float
    grid : (nx, ny, nz) bool
    """

    def __init__(self, mesh: Mesh) -> None:
        from scipy.ndimage import binary_dilation

        v = mesh.vertices
        vmin, vmax = v.min(axis=0), v.max(axis=0)
        h = max(OCCUPANCY_MIN_VOXEL_MM, float(np.linalg.norm(vmax - vmin)) / OCCUPANCY_CELLS)
        self.voxel_mm = h
        self.lo = vmin - h
        shape = tuple(int(x) for x in np.floor((vmax + h - self.lo) / h).astype(int) + 1)
        grid = np.zeros(shape, bool)
        tri = v[mesh.faces]
        a = np.floor((tri.min(axis=1) - self.lo) / h).astype(np.int64)
        b = np.floor((tri.max(axis=1) - self.lo) / h).astype(np.int64)
        span = b - a
        small = (span <= 2).all(axis=1)
        for dx in range(3):  # boxes of up to 3 voxels a side, vectorised
            for dy in range(3):
                for dz in range(3):
                    d = np.array([dx, dy, dz])
                    m = small & (span >= d).all(axis=1)
                    idx = a[m] + d
                    grid[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        for i in np.flatnonzero(~small):  # the few large triangles, one box each
            grid[a[i, 0]:b[i, 0] + 1, a[i, 1]:b[i, 1] + 1, a[i, 2]:b[i, 2] + 1] = True
        self.grid = binary_dilation(grid, structure=np.ones((3, 3, 3), bool))
        self.hi = self.lo + h * np.asarray(shape, float)

    @property
    def nbytes(self) -> int:
        return int(self.grid.nbytes)

    def clip(self, origins: np.ndarray, dirs: np.ndarray, t0: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The part ``[enter, leave]`` of each ``[t0, t1]`` whose points lie in the grid's box
        (``leave < enter``: none). Outside the box there is no triangle."""
        o = np.asarray(origins, float)
        d = np.asarray(dirs, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            ta = (self.lo - o) * inv
            tb = (self.hi - o) * inv
        ta = np.where(np.isnan(ta), -np.inf, ta)
        tb = np.where(np.isnan(tb), np.inf, tb)
        return np.maximum(np.minimum(ta, tb).max(axis=1), t0), np.minimum(np.maximum(ta, tb).min(axis=1), t1)

    def segments_free(self, origins: np.ndarray, dirs: np.ndarray, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        """True where the segment ``origins + t dirs`` for ``t in [t0, t1]`` meets no marked
        voxel (world coordinates, mm; ``dirs`` unit; ``t1 < t0`` is an empty segment).

        Returns ``(n,)`` bool. Segments are first clipped to the grid (outside it there is no
        triangle), then sampled at most half a voxel apart.
        """
        o = np.asarray(origins, float)
        d = np.asarray(dirs, float)
        enter, leave = self.clip(o, d, t0, t1)
        free = np.ones(len(o), bool)
        busy = np.flatnonzero(leave > enter)
        if len(busy) == 0:
            return free
        step = 0.5 * self.voxel_mm
        k = int(np.ceil((leave[busy] - enter[busy]).max() / step)) + 1
        chunk = max(1, 400_000 // k)
        shape = np.asarray(self.grid.shape) - 1
        frac = np.linspace(0.0, 1.0, k)
        for s in range(0, len(busy), chunk):
            rows = busy[s:s + chunk]
            t = enter[rows, None] + (leave[rows] - enter[rows])[:, None] * frac[None, :]
            pts = o[rows, None, :] + t[..., None] * d[rows, None, :]
            idx = np.clip(np.floor((pts - self.lo) / self.voxel_mm).astype(np.int64), 0, shape)
            hit = self.grid[idx[..., 0], idx[..., 1], idx[..., 2]].any(axis=1)
            free[rows] = ~hit
        return free


def _face_planes(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Each triangle's plane ``(n, offset)`` relative to ``origin`` (float64), computed exactly
    as :class:`~toolkit.sensing.RaycastSensor` does for the whole mesh."""
    tri = vertices[faces] - origin
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    offsets = np.einsum("ij,ij->i", fn, tri.mean(axis=1))
    return np.column_stack([fn, offsets])


def _build(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray, nthreads: int) -> Any:
    """An Open3D scene of ``faces`` (only the vertices they use, relative to ``origin``, float32)."""
    used, local = np.unique(faces, return_inverse=True)
    scene = o3d.t.geometry.RaycastingScene(nthreads=nthreads)
    scene.add_triangles(o3d.core.Tensor((vertices[used] - origin).astype(np.float32)),
                        o3d.core.Tensor(local.reshape(-1, 3).astype(np.uint32)))
    return scene


class _Crop:
    """The crop of one scene origin, and the exact answers beyond it.

    Stands in for Open3D's scene in :class:`~toolkit.sensing._Scene`: provides the distance
    and closest-point queries of the round tip; rays go through :meth:`CellSensor._hit_planes`.
    What the crop cannot answer is answered on a small scene built for those queries only, of
    every triangle that can meet the rays (or lie nearest the points), found with the mesh's
    centroid tree (:meth:`SensorCache.faces_along`, :meth:`SensorCache.faces_near`); the
    same float32 coordinates, so the same contacts as the whole mesh.
    """

    def __init__(self, cache: "SensorCache", owner: "CellSensor", origin: np.ndarray, nthreads: int) -> None:
        mesh = cache.mesh
        # weak references: no cycle keeps a released scene alive until the garbage collector runs
        self._cache, self._owner = weakref.ref(cache), weakref.ref(owner)
        self.origin, self.nthreads = origin, nthreads
        self.radius = REBASE_MM + cache.reach_mm
        # every triangle that meets the ball (its bounding sphere about the centroid does)
        d = np.linalg.norm(cache.centroids - origin, axis=1)
        self.faces = np.flatnonzero(d - cache.tri_radius <= self.radius + 1e-6)
        self.complete = len(self.faces) == len(mesh.faces)  # the whole mesh: every answer is exact
        if not self.complete:
            cache.occupancy  # built with the first crop that needs it, so that the budget sees it
        self.near = _build(mesh.vertices, mesh.faces[self.faces], origin, nthreads) if len(self.faces) else None
        self.beyond_rays = 0  # queries answered beyond the crop

    @property
    def cache(self) -> "SensorCache":
        return self._cache()  # type: ignore[return-value]

    @property
    def full_rays(self) -> int:
        return self.beyond_rays

    @property
    def nbytes(self) -> int:
        return BYTES_PER_FACE * len(self.faces)

    def _beyond(self, faces: np.ndarray) -> tuple[Any, np.ndarray]:
        """A transient scene of ``faces`` (mesh indices, sorted) at this origin, and them."""
        self.cache.beyond_builds += 1
        return _build(self.cache.mesh.vertices, self.cache.mesh.faces[faces], self.origin, self.nthreads), faces

    def _ball(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Entry and exit ray parameters of the ball (``t_enter > t_exit`` for a miss)."""
        b = np.einsum("ij,ij->i", o, d)
        disc = b * b - (np.einsum("ij,ij->i", o, o) - self.radius ** 2)
        root = np.sqrt(np.maximum(disc, 0.0))
        enter = np.where(disc > 0, -b - root, np.inf)
        leave = np.where(disc > 0, -b + root, -np.inf)
        return enter, leave

    def rays_exact(self, rays: np.ndarray, hit: np.ndarray, t: np.ndarray) -> np.ndarray:
        """True where the crop's answer for ``rays (n, 6)`` (scene coordinates; ``t`` the hit
        parameter, inf for a miss) is the whole mesh's: no left-out triangle can be on the
        ray before it."""
        o, d = rays[:, :3].astype(np.float64), rays[:, 3:].astype(np.float64)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        t = np.where(hit, t, np.inf)
        enter, leave = self._ball(o, d)
        occ = self.cache.occupancy
        w = o + self.origin
        # before the ball (or before the hit, if it comes first), then after it up to the hit
        ok = occ.segments_free(w, d, np.zeros(len(o)), np.minimum(np.minimum(enter, t), 1e300))
        after = (t > leave) & np.isfinite(enter)  # a ray that misses the ball was checked whole
        if after.any():
            rows = np.flatnonzero(after & ok)
            t0 = np.maximum(leave[rows], 0.0)
            ok[rows] = occ.segments_free(w[rows], d[rows], np.where(np.isfinite(t0), t0, 0.0), np.minimum(t[rows], 1e300))
        return ok

    def _points_exact(self, q: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """True where a distance found in the crop is the whole mesh's (no left-out triangle,
        all of which lie outside the ball, can be nearer)."""
        return dist <= self.radius - np.linalg.norm(q, axis=1)

    def compute_distance(self, query: Any, nthreads: int = 0) -> Any:
        q = query.numpy().astype(np.float64)
        dist = self.near.compute_distance(query, nthreads=nthreads).numpy() if self.near is not None else np.full(len(q), np.inf, np.float32)
        bad = np.zeros(len(q), bool) if self.complete else ~self._points_exact(q, dist.astype(np.float64))
        if bad.any():
            dist = dist.copy()
            scene, _ = self._beyond(self.cache.faces_near(q[bad] + self.origin))
            dist[bad] = scene.compute_distance(o3d.core.Tensor(q[bad].astype(np.float32)), nthreads=nthreads).numpy()
            self.beyond_rays += int(bad.sum())
        return o3d.core.Tensor(dist)

    def compute_closest_points(self, query: Any, nthreads: int = 0) -> dict[str, Any]:
        q = query.numpy().astype(np.float64)
        if self.near is not None:
            pts = self.near.compute_closest_points(query, nthreads=nthreads)["points"].numpy()
            bad = (np.zeros(len(q), bool) if self.complete
                   else ~self._points_exact(q, np.linalg.norm(pts.astype(np.float64) - q, axis=1)))
        else:
            pts, bad = np.zeros((len(q), 3), np.float32), np.ones(len(q), bool)
        if bad.any():
            pts = pts.copy()
            scene, _ = self._beyond(self.cache.faces_near(q[bad] + self.origin))
            pts[bad] = scene.compute_closest_points(o3d.core.Tensor(q[bad].astype(np.float32)), nthreads=nthreads)["points"].numpy()
            self.beyond_rays += int(bad.sum())
        return {"points": o3d.core.Tensor(pts)}


class CellSensor(RaycastSensor):
    """An ideal :class:`RaycastSensor` of one cell, casting on a crop of the mesh (see the
    module docstring); same results, bounded memory. Made by :meth:`SensorCache.sensor`."""

    def __init__(self, cache: "SensorCache", centre: np.ndarray, standoff_mm: float | None, nthreads: int) -> None:
        super().__init__(cache.mesh, None, standoff_mm=standoff_mm, nthreads=nthreads)
        self._strong_cache = cache  # a sensor keeps its cache (and the mesh's grid) alive
        self.centre = np.asarray(centre, float)

    @property
    def cache(self) -> "SensorCache":
        """The :class:`SensorCache` this sensor belongs to."""
        return self._strong_cache

    @property
    def nbytes(self) -> int:
        """Estimated bytes of the scenes this sensor holds now."""
        return self._scene.scene.nbytes if self._scene is not None else 0

    def release(self) -> None:
        """Free the scenes (rebuilt, at the cell centre, on the next query)."""
        self._scene = None

    def _scene_at(self, origin: np.ndarray) -> _Scene:
        if self._scene is not None and np.linalg.norm(self._scene.origin - origin) <= REBASE_MM:
            return self._scene
        # at the cell centre whenever it serves the point: the result depends on the point only
        base = self.centre if np.linalg.norm(self.centre - origin) <= REBASE_MM else np.asarray(origin, float)
        self._scene = None  # free the old scenes before building the new ones
        crop = _Crop(self.cache, self, base.copy(), self.nthreads)
        planes = _face_planes(self.mesh.vertices, self.mesh.faces[crop.faces], base)
        self._scene = _Scene(base.copy(), crop, planes)
        self._missing_plane = _face_planes(self.mesh.vertices, self.mesh.faces[:1], base)[0]
        self.cache.pool.use(self)
        return self._scene

    def _hit_planes(self, sc: _Scene, rays: np.ndarray) -> tuple[np.ndarray, bool, np.ndarray]:
        crop: _Crop = sc.scene  # type: ignore[assignment]
        n = len(rays)
        planes = np.broadcast_to(self._missing_plane, (n, 4)).copy()  # triangle 0's, as the whole mesh gives
        hit = np.zeros(n, bool)
        if crop.near is not None:
            out = crop.near.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
            ids = out["primitive_ids"].numpy()
            hit = ids != _INVALID_ID
            planes[hit] = sc.face_planes[ids[hit]]
            t = out["t_hit"].numpy().astype(np.float64)
        else:
            t = np.full(n, np.inf)
        redo = np.zeros(n, bool) if crop.complete else ~crop.rays_exact(rays, hit, t)
        if redo.any():
            rows = np.flatnonzero(redo)
            sub = np.ascontiguousarray(rays[rows])
            d = sub[:, 3:].astype(np.float64)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            scene, faces = crop._beyond(self.cache.faces_along(sub[:, :3].astype(np.float64) + sc.origin, d))
            got = np.zeros(len(rows), bool)
            if len(faces):
                ids = scene.cast_rays(o3d.core.Tensor.from_numpy(sub), nthreads=self.nthreads)["primitive_ids"].numpy()
                got = ids != _INVALID_ID
            hit[rows] = got
            planes[rows] = self._missing_plane
            if got.any():
                planes[rows[got]] = _face_planes(self.mesh.vertices, self.mesh.faces[faces[ids[got]]], sc.origin)
            crop.beyond_rays += len(rows)
        return hit, bool(hit.all()), planes


class SensorCache:
    """Ideal :class:`CellSensor` objects of one mesh, one per :data:`CELL_MM` cell.

    The cells form a grid centred on the mesh's bounding box. Each sensor's scene is built at
    its cell's centre (for points within ``REBASE_MM``, the sensor builds it there whatever
    point it is asked about first), so which scene serves a point depends on the point only,
    never on the order of the queries: results are reproducible whatever ran before in the
    process, and whatever was released to stay within the budget.

    Parameters
    ----------
    mesh : Mesh
    nthreads : int
        Open3D threads per query (1: the parallelism is across scenes).
    pool : ScenePool, optional
        Shared accounting of live scenes (default: a pool of its own with the default budget).
    reach_mm : float
        Crop margin beyond ``REBASE_MM`` (see :data:`CROP_REACH_MM`).
    """

    def __init__(self, mesh: Mesh, nthreads: int = 1, pool: ScenePool | None = None, reach_mm: float = CROP_REACH_MM) -> None:
        if not (np.isfinite(reach_mm) and reach_mm >= 0):
            raise ValueError(f"reach_mm must be >= 0, got {reach_mm!r}")
        self.mesh = mesh
        self.nthreads = int(nthreads)
        self.pool = pool if pool is not None else ScenePool()
        self.reach_mm = float(reach_mm)
        self._sensors: dict[tuple, CellSensor] = {}
        self.beyond_builds = 0  # transient scenes built for queries a crop could not answer
        self._tree: Any = None
        # cells are centred on the bounding box's centre: an object up to CELL_MM across
        # needs one scene
        self._origin = 0.5 * (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0))
        self._occupancy: Occupancy | None = None
        self._centroids: np.ndarray | None = None
        self._tri_radius: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self._sensors)

    @property
    def centroids(self) -> np.ndarray:
        if self._centroids is None:
            tri = self.mesh.vertices[self.mesh.faces]
            self._centroids = tri.mean(axis=1)
            self._tri_radius = np.linalg.norm(tri - self._centroids[:, None, :], axis=2).max(axis=1)
        return self._centroids

    @property
    def tri_radius(self) -> np.ndarray:
        self.centroids
        return self._tri_radius  # type: ignore[return-value]

    @property
    def occupancy(self) -> Occupancy:
        if self._occupancy is None:
            self._occupancy = Occupancy(self.mesh)
        return self._occupancy

    @property
    def tree(self) -> Any:
        """k-d tree of the triangle centroids (scipy ``cKDTree``), built on first need."""
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.centroids)
            self._tri_radius_max = float(self.tri_radius.max())
        return self._tree

    @property
    def fixed_bytes(self) -> int:
        """Bytes held per mesh whatever the cells: the occupancy grid, the triangle bounds
        (32 B a face) and the centroid tree (about 48 B a face)."""
        grid = self._occupancy.nbytes if self._occupancy is not None else 0
        bounds = 32 * len(self.mesh.faces) if self._centroids is not None else 0
        return grid + bounds + (48 * len(self.mesh.faces) if self._tree is not None else 0)

    def faces_along(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Sorted indices of every triangle that can meet a ray ``origins (n, 3) + t dirs``,
        ``t >= 0`` (world coordinates, unit ``dirs``): those whose centroid lies within half a
        sample step plus the largest triangle radius of a sample of the ray (inside the
        grid's box; a superset of the triangles the ray meets)."""
        tree, occ = self.tree, self.occupancy
        enter, leave = occ.clip(origins, dirs, np.zeros(len(origins)), np.full(len(origins), np.inf))
        step = occ.voxel_mm
        found = []
        for o, d, a, b in zip(origins, dirs, enter, leave):
            if b < a:
                continue
            t = np.linspace(a, b, int(np.ceil((b - a) / step)) + 1)
            near = tree.query_ball_point(o + t[:, None] * d, 0.5 * step + self._tri_radius_max + 1e-9)
            found.extend(i for lst in near for i in lst)
        return np.unique(np.asarray(found, dtype=np.intp))

    def faces_near(self, points: np.ndarray) -> np.ndarray:
        """Sorted indices of every triangle that can be nearest to one of ``points (n, 3)``
        (world coordinates): the nearest centroid lies on its triangle, so the nearest
        triangle's centroid is within that distance plus the largest triangle radius."""
        tree = self.tree
        c, _ = tree.query(points)
        near = tree.query_ball_point(points, c + self._tri_radius_max + 1e-9)
        return np.unique(np.asarray([i for lst in near for i in lst], dtype=np.intp))

    def cell_of(self, point_mm: np.ndarray) -> tuple[int, int, int]:
        """Integer cell index of ``point_mm (3,)``."""
        return tuple(np.rint((np.asarray(point_mm, float) - self._origin) / CELL_MM).astype(int).tolist())

    def sensor(self, point_mm: np.ndarray, approach: np.ndarray | None = None, standoff_mm: float | None = None) -> CellSensor:
        """The sensor for ``point_mm (3,)`` (mm), its scene built on first use; ideal (no effects).

        Callers may set its ``effects`` and ``min_points`` per scene (one thread uses it at a
        time; see :class:`toolkit.sweep.worker.WorkerCache`). ``approach`` is not needed (kept
        for the callers of the former cache).
        """
        cell = self.cell_of(point_mm)
        key = (cell, None if standoff_mm is None else float(standoff_mm))
        s = self._sensors.get(key)
        if s is None:
            centre = self._origin + np.asarray(cell, float) * CELL_MM
            s = self._sensors[key] = CellSensor(self, centre, standoff_mm, self.nthreads)
        if s._scene is None:
            s._scene_at(s.centre)  # builds at the centre; counts in the pool
        else:
            self.pool.use(s)
        return s

    def clear(self) -> None:
        """Release every scene of this mesh."""
        for s in self._sensors.values():
            self.pool.forget(s)
            s.release()
        self._sensors.clear()
