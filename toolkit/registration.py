"""Registration of a scan to touch data, and the Section 3.4.1 validation in the registered frame.

A scan (a NextEngine mesh in the thesis) is in the scanner's frame; the contacts are in the
robot's. :func:`register_scan` finds the rigid transform mesh frame -> robot frame:

1. **Starts.** With a ``rough_pose`` (mesh -> robot, a few deg and mm off), ICP starts from it
   and from 12 perturbations of it (+-``restart_deg`` about, +-``restart_mm`` along the three
   axes, at the contacts' centroid). Without one, a global search: the contacts' plane
   (their PCA normal, both signs) is laid onto the mesh's tangent plane at mesh points spread
   ``global_spacing_mm`` apart, spun about the normal in ``global_spins`` steps; the
   ``global_keep`` placements with the lowest contact-to-vertex distance become the starts.
   (Open3D's FPFH + RANSAC is not used: the contacts are three thin curves, whose FPFH
   descriptors say little.)
2. **ICP.** Open3D point-to-plane ICP of the contacts (source) onto the mesh vertices with
   their normals (target), then refined on a dense sample of the mesh faces near the contacts
   (normals interpolated from the vertex normals, so a surface symmetric in the large stays
   symmetric in the residuals) at a tight correspondence distance.
3. **Checks.** The start with the lowest residual is kept. It must reach ``min_fitness``
   (fraction of contacts within ``fine_distance_mm`` of the mesh) and an RMS point-to-plane
   residual of at most ``rmse_factor * noise_mm``; the Gauss-Newton information matrix of the
   point-to-plane residuals must be well conditioned (``max_condition``); every other start
   whose residual is within ``ambiguity_ratio`` of the best must agree with it within
   ``agree_mm`` / ``agree_deg``; and the expected RMS pose error must stay below
   ``max_std_mm`` / ``max_std_deg``. Otherwise :class:`RegistrationError`, never a silently
   shifted pose.

The uncertainty is the Gauss-Newton covariance ``s^2 H^-1`` of the point-to-plane problem,
``H = J^T J`` with rows ``J_i = [(p_i - c) x n_i, n_i]`` (rotation about the contacts'
centroid ``c``, translation) and ``s^2`` the residual variance. (Open3D's
``get_information_matrix_from_point_clouds`` is the point-to-point information, blind to a
surface sliding along itself, so it is not used.) It assumes independent residuals: it does
not include a bias of the scan (its tessellation or a systematic scanner error).

Where it does not work: three curves through one point see only a small patch. On a surface
that is symmetric at that scale (a sphere, a cylinder, a surface of revolution, a plane), or
too gently curved for the curves' length, a motion slides the patch along itself; the
information matrix is then (nearly) singular and the error says so. The condition number
does not tell an exact symmetry from a weak constraint (the bottle neck's 6e4 and the
pebble's flat top's 1.2e5 with +-10 mm curves are both refused; +-15 mm curves where the
pebble bends unevenly give 2.4e3). The global search needs the patch to be distinctive on the
whole object: on a nearly symmetric object several placements fit and the starts disagree
(an error; the pebble's mirror placements fit 5 times worse than the true one, so they do not
compete); it also needs contacts and scan to overlap: a scan missing the touched region
cannot be registered.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.spatial import cKDTree

from ._open3d import o3d
from .curves import DataCurve
from .estimate import CurvatureEstimate
from .geometry import as_points, rotation_about, to_global, unit
from .mesh import Mesh, load_mesh, parse_units
from .patch import MongePatch
from .truth import LibiglSettings, curvature_errors, libigl_curvature, mesh_validation

_reg = o3d.pipelines.registration

MAX_GLOBAL_POINTS = 3000
"""The global search's default spacing grows so that a large scan has about this many candidate points."""


class RegistrationError(ValueError):
    """A scan could not be registered to the contacts; the message says which check failed."""


@dataclass(frozen=True)
class RegistrationSettings:
    """Tolerances and search settings of :func:`register_scan` (lengths mm, angles deg).

    Attributes
    ----------
    noise_mm : float
        Expected RMS deviation of the contacts from the scan (contact noise and scan noise
        together), mm.
    rmse_factor : float
        The residual must be at most ``rmse_factor * noise_mm``.
    min_fitness : float
        Least fraction of contacts with a mesh point within ``fine_distance_mm``.
    coarse_distance_mm, fine_distance_mm : float
        Correspondence distances of the coarse ICP (on the vertices) and of the refinement.
    restart_deg, restart_mm : float
        Perturbations of the rough pose the restarts start from.
    ambiguity_ratio : float
        Starts whose residual is within this factor of the best one compete with it ...
    agree_deg, agree_mm : float
        ... and must agree with it within this pose tolerance (rotation, and motion of the
        contacts' centroid), or the registration is ambiguous.
    max_condition : float
        Largest condition number of the information matrix (rotations scaled by the contacts'
        RMS radius) before the pose counts as degenerate.
    max_std_deg, max_std_mm : float
        Largest rotation / translation uncertainty accepted (``Registration.rotation_std_deg``,
        ``translation_std_mm``).
    max_iterations : int
        ICP iterations per stage.
    global_spacing_mm : float or None
        Spacing of the global search's candidate points (None: a third of the contacts'
        RMS radius, at least the mesh's mean edge, and coarse enough for about
        :data:`MAX_GLOBAL_POINTS` points on the scan).
    global_spins : int
        Rotations about the normal tried per candidate point.
    global_keep : int
        Placements refined by ICP.
    """

    noise_mm: float = 0.05
    rmse_factor: float = 3.0
    min_fitness: float = 0.95
    coarse_distance_mm: float = 8.0
    fine_distance_mm: float = 1.0
    restart_deg: float = 8.0
    restart_mm: float = 4.0
    ambiguity_ratio: float = 1.5
    agree_deg: float = 1.0
    agree_mm: float = 0.5
    max_condition: float = 1e4
    max_std_deg: float = 1.0
    max_std_mm: float = 0.5
    max_iterations: int = 100
    global_spacing_mm: float | None = None
    global_spins: int = 12
    global_keep: int = 40

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if name == "global_spacing_mm" and value is None:
                continue
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not (number and math.isfinite(value) and value > 0):
                raise ValueError(f"RegistrationSettings.{name} must be a positive number, got {value!r}")
        if self.min_fitness > 1:
            raise ValueError(f"RegistrationSettings.min_fitness must be in (0, 1], got {self.min_fitness!r}")


@dataclass(frozen=True)
class Registration:
    """A scan registered to contacts.

    Attributes
    ----------
    transform : (4, 4) float
        Mesh frame -> robot frame (``x_robot = R x_mesh + t``, mm).
    rmse_mm : float
        RMS point-to-plane residual of the contacts on the registered mesh, mm.
    fitness : float
        Fraction of contacts with a mesh point within the refinement's correspondence distance.
    translation_std_mm : float
        Expected RMS length of the error of the contacts' centroid (square root of the trace
        of the translation block of ``covariance``), mm.
    rotation_std_deg : float
        Expected RMS rotation error angle (square root of the trace of the rotation block), deg.
    condition : float
        Condition number of the information matrix (rotations scaled by the contacts' RMS
        radius).
    covariance : (6, 6) float
        Covariance of (rotation vector rad, translation mm) of a small motion of the contacts
        about their centroid, in the robot frame.
    spread_mm, spread_deg : float
        Largest disagreement of the accepted restarts with the chosen pose (centroid motion mm,
        rotation deg).
    n_starts, n_accepted : int
        ICP starts, and those competing with the chosen one (fitness reached, residual within
        ``ambiguity_ratio`` of the best), all of which agree with it.
    converged : bool
        Always True for a returned registration (a failed one raises).
    why : str
        How it was obtained and what it was checked against.
    """

    transform: np.ndarray
    rmse_mm: float
    fitness: float
    translation_std_mm: float
    rotation_std_deg: float
    condition: float
    covariance: np.ndarray = field(repr=False)
    spread_mm: float
    spread_deg: float
    n_starts: int
    n_accepted: int
    converged: bool
    why: str

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (transform as a nested list; lengths mm, angles deg)."""
        return {
            "transform": self.transform.tolist(),
            "rmse_mm": float(self.rmse_mm),
            "fitness": float(self.fitness),
            "uncertainty": {"translation_std_mm": float(self.translation_std_mm),
                            "rotation_std_deg": float(self.rotation_std_deg),
                            "source": "Gauss-Newton covariance of the point-to-plane residuals"},
            "condition": float(self.condition),
            "restarts": {"starts": int(self.n_starts), "accepted": int(self.n_accepted),
                         "spread_mm": float(self.spread_mm), "spread_deg": float(self.spread_deg)},
            "converged": bool(self.converged),
            "why": self.why,
        }


# ----------------------------------------------------------------------------- helpers


def as_transform(value: object, name: str) -> np.ndarray:
    """Coerce ``value`` to a rigid ``(4, 4)`` float transform or raise ``ValueError`` naming it."""
    t = np.asarray(value, dtype=np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"{name} must be a (4, 4) matrix, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name} contains NaN or inf")
    r = t[:3, :3]
    if not np.allclose(t[3], [0, 0, 0, 1], atol=1e-9):
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1], got {t[3].tolist()}")
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise ValueError(f"{name}: the upper-left (3, 3) block must be a rotation (orthonormal, det +1)")
    return t


def rigid(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """``(4, 4)`` transform from a ``(3, 3)`` rotation and a ``(3,)`` translation (mm)."""
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rotation, translation
    return t


def pose_difference(a: np.ndarray, b: np.ndarray, at: np.ndarray) -> tuple[float, float]:
    """How far apart two transforms are: motion of the point ``at`` (3,) mm, and rotation deg."""
    d = a @ np.linalg.inv(b)
    moved = float(np.linalg.norm(to_global(a, at[None])[0] - to_global(b, at[None])[0]))
    cos = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return moved, float(np.degrees(np.arccos(cos)))


def _cloud(points: np.ndarray, normals: np.ndarray | None = None) -> Any:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points, dtype=np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.array(normals, dtype=np.float64))
    return pc


def _vertex_normals(mesh: Mesh) -> np.ndarray:
    tri = mesh.vertices[mesh.faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # area-weighted
    vn = np.zeros_like(mesh.vertices)
    for k in range(3):
        np.add.at(vn, mesh.faces[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, norm, out=np.zeros_like(vn), where=norm > 0)


_BARY = np.array([(i, j, 5 - i - j) for i in range(1, 4) for j in range(1, 5 - i)], float) / 5.0
"""Interior points of a level-5 barycentric grid: 6 samples per face, a fifth of an edge apart."""


def _face_samples(mesh: Mesh, normals: np.ndarray, face_tree: cKDTree, centre: np.ndarray,
                  radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on the faces whose centres (``face_tree``) lie within ``radius`` of ``centre``,
    and their normals interpolated from the vertex normals ``(n, 3)``: a dense target whose
    normal field is smooth, so a surface symmetric in the large stays symmetric in the
    residuals, facets notwithstanding."""
    near = np.asarray(face_tree.query_ball_point(centre, radius), dtype=np.int64)
    if len(near) == 0:
        raise RegistrationError(f"no mesh face lies within {radius:.3g} mm of the registered contacts")
    faces = mesh.faces[near]
    pts = np.einsum("sk,fkd->fsd", _BARY, mesh.vertices[faces]).reshape(-1, 3)
    nrm = np.einsum("sk,fkd->fsd", _BARY, normals[faces]).reshape(-1, 3)
    length = np.linalg.norm(nrm, axis=1)
    ok = length > 0
    return pts[ok], nrm[ok] / length[ok, None]


@dataclass(frozen=True)
class _Fit:
    """One ICP run: contacts -> mesh transform, residuals and information matrix."""

    to_mesh: np.ndarray
    rmse_mm: float
    fitness: float
    information: np.ndarray
    dof: int


def _icp(source: Any, target: Any, init: np.ndarray, distance: float, iterations: int) -> np.ndarray:
    result = _reg.registration_icp(
        source, target, distance, init, _reg.TransformationEstimationPointToPlane(),
        _reg.ICPConvergenceCriteria(relative_fitness=0.0, relative_rmse=0.0, max_iteration=iterations),
    )
    return np.asarray(result.transformation)


def _residuals(contacts: np.ndarray, to_mesh: np.ndarray, tree: cKDTree, pts: np.ndarray, normals: np.ndarray,
               distance: float) -> _Fit:
    """Point-to-plane residuals of the contacts under ``to_mesh`` on the dense target, and the
    Gauss-Newton information of a small motion of the contacts about their centroid."""
    moved = to_global(to_mesh, contacts)
    d, idx = tree.query(moved, distance_upper_bound=distance)
    inl = np.isfinite(d)
    n_in = int(np.count_nonzero(inl))
    if n_in < 7:
        return _Fit(to_mesh, math.inf, n_in / len(contacts), np.zeros((6, 6)), 0)
    n = normals[idx[inl]]
    r = np.einsum("ij,ij->i", moved[inl] - pts[idx[inl]], n)
    # in the robot frame: the mesh normals rotated back, the contacts about their centroid
    rot = to_mesh[:3, :3]
    n_robot = n @ rot
    arm = contacts[inl] - contacts.mean(axis=0)
    jac = np.hstack([np.cross(arm, n_robot), n_robot])
    return _Fit(to_mesh, float(np.sqrt(np.mean(r**2))), n_in / len(contacts), jac.T @ jac, n_in - 6)


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A ``(3, 3)`` rotation taking the unit vector ``a`` onto the unit vector ``b``."""
    axis = np.cross(a, b)
    s, c = float(np.linalg.norm(axis)), float(np.clip(a @ b, -1.0, 1.0))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.eye(3)[int(np.argmin(np.abs(a)))]
        return rotation_about(unit(perp - a * (perp @ a)), math.pi)
    return rotation_about(axis / s, math.atan2(s, c))


def _rough_starts(rough_pose: np.ndarray, centroid: np.ndarray, s: RegistrationSettings) -> list[np.ndarray]:
    """Contacts -> mesh starts: the inverse rough pose and 12 perturbations about the centroid."""
    base = np.linalg.inv(rough_pose)
    starts = [base]
    for axis in np.eye(3):
        for sign in (1.0, -1.0):
            r = rotation_about(axis, sign * math.radians(s.restart_deg))
            starts.append(base @ rigid(r, centroid - r @ centroid))
            starts.append(base @ rigid(np.eye(3), sign * s.restart_mm * axis))
    return starts


def _global_starts(mesh: Mesh, normals: np.ndarray, contacts: np.ndarray, tree: cKDTree,
                   s: RegistrationSettings) -> list[np.ndarray]:
    """Contacts -> mesh starts of the global search (module docstring), best first."""
    centroid = contacts.mean(axis=0)
    arm = contacts - centroid
    radius = float(np.sqrt(np.mean(np.sum(arm**2, axis=1))))
    m = np.linalg.eigh(arm.T @ arm)[1][:, 0]  # the contacts' plane normal
    anchor = contacts[int(np.argmin(np.linalg.norm(arm, axis=1)))]
    area = float(mesh.trimesh.area)
    spacing = s.global_spacing_mm or max(radius / 3.0, mesh.mean_edge_length, math.sqrt(area / MAX_GLOBAL_POINTS))
    down = _cloud(mesh.vertices, normals).voxel_down_sample(spacing)
    cand, cand_n = np.asarray(down.points), unit(np.asarray(down.normals))
    probe = contacts[np.linspace(0, len(contacts) - 1, min(len(contacts), 40)).astype(int)] - anchor
    cap = 0.5 * s.coarse_distance_mm
    hyps, scores = [], []
    for q, n in zip(cand, cand_n):
        for sign in (1.0, -1.0):
            r0 = _align(sign * m, n)
            for k in range(s.global_spins):
                r = rotation_about(n, 2 * math.pi * k / s.global_spins) @ r0
                hyps.append(rigid(r, q - r @ anchor))
                scores.append((probe @ r.T + q))
    pts = np.stack(scores)  # (h, k, 3)
    d = np.minimum(tree.query(pts.reshape(-1, 3))[0], cap).reshape(pts.shape[:2]).mean(axis=1)
    order = np.argsort(d, kind="stable")[: s.global_keep]
    return [hyps[i] for i in order]


def register_scan(
    mesh: Mesh,
    contacts_mm: np.ndarray,
    *,
    rough_pose: np.ndarray | None = None,
    settings: RegistrationSettings | None = None,
) -> Registration:
    """Register a scan to touch contacts: the rigid transform mesh frame -> robot frame.

    Parameters
    ----------
    mesh : Mesh
        The scan, in its own (scanner) frame, mm.
    contacts_mm : (n, 3) float
        Contact points in the robot frame, mm (the three data curves' points; n >= 10).
    rough_pose : (4, 4) float, optional
        A rough mesh -> robot transform (a few deg and mm off); None runs the global search.
    settings : RegistrationSettings, optional
        Tolerances (defaults: :class:`RegistrationSettings`).

    Returns
    -------
    Registration

    Raises
    ------
    RegistrationError
        Too few contacts within reach of the mesh (fitness), residual too large, restarts that
        disagree, a degenerate information matrix (the patch slides along a symmetric
        surface) or too large an uncertainty; the message gives the numbers and the threshold.
    ValueError
        Bad ``contacts_mm`` or ``rough_pose``.
    """
    s = settings or RegistrationSettings()
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be a Mesh, got {type(mesh).__name__}")
    contacts = as_points(contacts_mm, "contacts_mm", 10)
    centroid = contacts.mean(axis=0)
    normals = _vertex_normals(mesh)
    vtree, face_tree = cKDTree(mesh.vertices), cKDTree(mesh.vertices[mesh.faces].mean(axis=1))
    if rough_pose is not None:
        starts, how = _rough_starts(as_transform(rough_pose, "rough_pose"), centroid, s), "the rough pose"
    else:
        starts, how = _global_starts(mesh, normals, contacts, vtree, s), "the global search"
    source = _cloud(contacts)
    reach = float(np.max(np.linalg.norm(contacts - centroid, axis=1)))
    fits = []
    for start in starts:
        centre = to_global(start, centroid[None])[0]
        near = vtree.query_ball_point(centre, reach + s.coarse_distance_mm + 2 * mesh.mean_edge_length)
        if len(near) < 3:
            continue
        coarse = _icp(source, _cloud(mesh.vertices[near], normals[near]), start, s.coarse_distance_mm, s.max_iterations)
        try:
            pts, fn = _face_samples(mesh, normals, face_tree, to_global(coarse, centroid[None])[0],
                                    reach + 2 * mesh.mean_edge_length)
        except RegistrationError:
            continue
        fine = _icp(source, _cloud(pts, fn), coarse, s.fine_distance_mm, s.max_iterations)
        fits.append(_residuals(contacts, fine, cKDTree(pts), pts, fn, s.fine_distance_mm))
    return _judge(fits, contacts, len(starts), how, s)


def _judge(fits: list[_Fit], contacts: np.ndarray, n_starts: int, how: str, s: RegistrationSettings) -> Registration:
    """The best ICP result, checked (module docstring, step 3), as a :class:`Registration`."""
    max_rmse = s.rmse_factor * s.noise_mm
    fitting = [f for f in fits if f.fitness >= s.min_fitness]
    if not fitting:
        best = max((f.fitness for f in fits), default=0.0)
        raise RegistrationError(
            f"registration from {how} did not converge: at best {best:.0%} of the contacts lie within "
            f"{s.fine_distance_mm:g} mm of the scan (at least {s.min_fitness:.0%} needed) over {n_starts} "
            "ICP starts: the contacts are not on this scan, or the pose is too far off")
    best = min(fitting, key=lambda f: f.rmse_mm)
    if best.rmse_mm > max_rmse:
        raise RegistrationError(
            f"registration from {how} did not converge: the contacts' RMS residual is {best.rmse_mm:.3g} mm, more "
            f"than {s.rmse_factor:g} x the expected noise {s.noise_mm:g} mm = {max_rmse:.3g} mm: the contacts "
            "do not match this scan (another object, wrong units, or a wrong rough pose)")
    centroid = contacts.mean(axis=0)
    arm = contacts - centroid
    scale = float(np.sqrt(np.mean(np.sum(arm**2, axis=1))))
    d = np.r_[np.full(3, 1.0 / scale), np.ones(3)]
    eig, vec = np.linalg.eigh(best.information * np.outer(d, d))
    condition = float(eig[-1] / eig[0]) if eig[0] > 0 else math.inf
    if condition > s.max_condition:
        weak = vec[:, 0]
        kind = "a rotation" if np.linalg.norm(weak[:3]) > np.linalg.norm(weak[3:]) else "a translation"
        raise RegistrationError(
            f"registration from {how} is degenerate: the information matrix of the contacts' point-to-plane "
            f"residuals has condition {condition:.3g} (at most {s.max_condition:g}), its weakest direction mostly "
            f"{kind} (unit motion: rotation x RMS radius {np.round(weak[:3], 2).tolist()}, translation "
            f"{np.round(weak[3:], 2).tolist()}): "
            "the touched patch slides along the scan: the surface there is symmetric (sphere, cylinder, surface "
            "of revolution, plane) or too gently curved at the scale of the curves, so the pose is not determined; "
            "longer or more curves, or a point where the surface bends unevenly, help")
    accepted = [f for f in fitting if f.rmse_mm <= s.ambiguity_ratio * best.rmse_mm]
    diffs = [pose_difference(f.to_mesh, best.to_mesh, centroid) for f in accepted]
    spread_mm, spread_deg = max(d[0] for d in diffs), max(d[1] for d in diffs)
    if spread_mm > s.agree_mm or spread_deg > s.agree_deg:
        raise RegistrationError(
            f"registration from {how} is ambiguous: {len(accepted)} ICP starts fit within {s.ambiguity_ratio:g} x "
            f"the best residual {best.rmse_mm:.3g} mm "
            f"but disagree by up to {spread_mm:.3g} mm and {spread_deg:.3g} deg (tolerance {s.agree_mm:g} mm, "
            f"{s.agree_deg:g} deg): the touched patch fits the scan in more than one place or slides along it")
    var = best.rmse_mm**2 * (best.dof + 6) / best.dof
    cov = var * np.linalg.inv(best.information)
    t_std = float(np.sqrt(np.trace(cov[3:, 3:])))
    r_std = float(np.degrees(np.sqrt(np.trace(cov[:3, :3]))))
    if t_std > s.max_std_mm or r_std > s.max_std_deg:
        raise RegistrationError(
            f"registration from {how} is too uncertain: RMS pose error {t_std:.3g} mm and {r_std:.3g} deg "
            f"expected (at most "
            f"{s.max_std_mm:g} mm and {s.max_std_deg:g} deg)")
    why = (f"point-to-plane ICP from {how}: {len(accepted)} of {n_starts} starts reach fitness >= "
           f"{s.min_fitness:g} and RMS residual <= {max_rmse:.3g} mm and agree within {spread_mm:.3g} mm, "
           f"{spread_deg:.3g} deg; information condition {condition:.3g}")
    return Registration(
        transform=np.linalg.inv(best.to_mesh), rmse_mm=best.rmse_mm, fitness=best.fitness,
        translation_std_mm=t_std, rotation_std_deg=r_std, condition=condition, covariance=cov,
        spread_mm=spread_mm, spread_deg=spread_deg, n_starts=n_starts, n_accepted=len(accepted),
        converged=True, why=why,
    )


# ----------------------------------------------------------------------------- validation


def _estimate_dict(est: CurvatureEstimate) -> dict[str, Any]:
    return {"k1": float(est.k1), "k2": float(est.k2), "normal": est.normal.tolist(),
            "d1": None if est.umbilic else est.d1.tolist()}


def registered_mesh(mesh: Mesh, transform: np.ndarray) -> Mesh:
    """``mesh`` moved by the rigid ``transform`` ``(4, 4)`` (scan -> robot, mm), named as registered."""
    return Mesh(to_global(as_transform(transform, "transform"), mesh.vertices), mesh.faces,
                name=f"{mesh.name} (registered)", mm_per_unit=mesh.mm_per_unit, report=mesh.report)


def validate_registered(
    mesh: Mesh,
    registration: Registration,
    curves: Sequence[DataCurve],
    estimate: CurvatureEstimate,
    patch: MongePatch | None,
    *,
    libigl: LibiglSettings | None = None,
) -> dict[str, Any]:
    """Section 3.4.1 validation and the libigl comparison of a scan in the registered frame.

    The mesh is moved into the robot frame by ``registration.transform``; then
    :func:`toolkit.truth.mesh_validation` (as :func:`toolkit.scene.run_pipeline` calls it)
    and :func:`toolkit.truth.libigl_curvature` at the estimate's reference point, oriented by
    its outward normal, run there.

    Parameters
    ----------
    mesh : Mesh
        The scan in its own frame, mm.
    registration : Registration
        From :func:`register_scan`.
    curves : sequence of DataCurve
        The data curves (robot frame, mm).
    estimate : CurvatureEstimate
        Their estimate (the Darboux frame of the validation).
    patch : MongePatch or None
        The patch whose heights are compared with the mesh (None: data only).
    libigl : LibiglSettings, optional

    Returns
    -------
    dict
        JSON-ready: ``validation`` (:class:`~toolkit.truth.MeshValidation` values, mm),
        ``libigl`` (the truth at the reference point: ``k1, k2`` 1/mm, ``d1, d2, normal``,
        ``point`` mm, ``n_faces``), ``vs_libigl`` (estimate minus libigl: ``dk1, dk2`` 1/mm,
        ``rel``, ``normal_deg``, ``d1_deg``) and ``registration`` (:meth:`Registration.summary`).
    """
    if not isinstance(registration, Registration):
        raise ValueError(f"registration must be a Registration, got {type(registration).__name__}")
    moved = registered_mesh(mesh, registration.transform)
    validation = mesh_validation(moved, list(curves), estimate, height=patch)
    truth = libigl_curvature(moved, estimate.reference, libigl, outward=estimate.normal)
    return {
        "validation": validation.as_dict(),
        "libigl": truth.as_dict(),
        "vs_libigl": curvature_errors(_estimate_dict(estimate), truth.as_dict()),
        "registration": registration.summary(),
    }


def read_pose(path: str | Path) -> np.ndarray:
    """A rough pose file: a ``(4, 4)`` mesh -> robot transform, mm.

    Either JSON (a 4 x 4 nested list, or an object whose ``"transform"`` is one, such as the
    ``registration`` of a previous :func:`scan_validation`) or text: four lines of four
    numbers separated by spaces or commas (``#`` starts a comment).

    Raises
    ------
    ValueError
        Missing or unreadable file, or not a rigid 4 x 4 matrix; the message names the file.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ValueError(f"rough pose file {p}: cannot read it ({exc.strerror or exc})") from None
    if text.lstrip().startswith(("[", "{")):
        try:
            value = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"rough pose file {p}: invalid JSON at line {exc.lineno}: {exc.msg}") from None
        if isinstance(value, dict):
            if "transform" not in value:
                raise ValueError(f"rough pose file {p}: JSON object without a 'transform' key")
            value = value["transform"]
    else:
        value = []
        for number, line in enumerate(text.splitlines(), 1):
            line = line.split("#", 1)[0].replace(",", " ").strip()
            if not line:
                continue
            try:
                value.append([float(x) for x in line.split()])
            except ValueError:
                raise ValueError(f"rough pose file {p}, line {number}: not numbers: {line!r}") from None
    try:
        return as_transform(value, f"rough pose file {p}")
    except ValueError as exc:
        if str(exc).startswith("rough pose"):
            raise
        raise ValueError(f"rough pose file {p}: expected 4 rows of 4 numbers") from None


def load_scan(mesh_path: str, units: str) -> Mesh:
    """The scan at ``mesh_path`` (anything :func:`toolkit.mesh.load_mesh` reads) in ``units``,
    which are checked also for a built-in scan, whose units ``load_mesh`` ignores (built-ins
    are in mm); ``ValueError`` naming them as the scan's."""
    try:
        parse_units(units)
    except ValueError as err:
        raise ValueError(f"scan {err}") from None
    return load_mesh(mesh_path, units)


def scan_validation(
    mesh_path: str,
    units: str,
    curves: Sequence[DataCurve],
    estimate: CurvatureEstimate,
    patch: MongePatch | None,
    rough_pose: np.ndarray | str | Path | None = None,
    *,
    settings: RegistrationSettings | None = None,
    scan: Mesh | None = None,
) -> dict[str, Any]:
    """Load a scan, register it to the data curves and validate the fit in the registered frame
    (what ``touchpatch fit DATA --scan MESH`` reports; ``docs/fit.md``, "Registering a scan").

    Parameters
    ----------
    mesh_path : str
        The scan file (anything :func:`toolkit.mesh.load_mesh` reads).
    units : str
        Its units: ``"mm"``, ``"cm"``, ``"m"`` or mm per unit.
    curves : sequence of DataCurve
        The data curves, robot frame, mm; all their points are the contacts.
    estimate : CurvatureEstimate
    patch : MongePatch or None
    rough_pose : (4, 4) array, or a file path (:func:`read_pose`), optional
        Mesh -> robot; None runs the global search.
    settings : RegistrationSettings, optional
    scan : Mesh, optional
        The scan already read by :func:`load_scan` from ``mesh_path`` in ``units`` (read
        here if None).

    Returns
    -------
    dict
        JSON-ready: ``scan`` (``file``, ``units``, ``mm_per_unit``, ``faces``, ``edge_mm``,
        ``report``), ``rough_pose`` (the matrix or None) and the keys of
        :func:`validate_registered`.

    Raises
    ------
    MeshFileError
        The scan cannot be read.
    RegistrationError
        The registration does not converge (see :func:`register_scan`).
    ValueError
        Bad units, rough pose file or curves.
    """
    mesh = load_scan(mesh_path, units) if scan is None else scan
    pose = None
    if rough_pose is not None:
        pose = read_pose(rough_pose) if isinstance(rough_pose, (str, Path)) else as_transform(rough_pose, "rough_pose")
    curves = list(curves)
    if not curves or not all(isinstance(c, DataCurve) for c in curves):
        raise ValueError("curves must be a non-empty sequence of DataCurve")
    registration = register_scan(mesh, np.vstack([c.points for c in curves]), rough_pose=pose, settings=settings)
    out = validate_registered(mesh, registration, curves, estimate, patch)
    scan = {"file": str(mesh_path), "units": str(units), "mm_per_unit": float(mesh.mm_per_unit),
            "faces": int(len(mesh.faces)), "edge_mm": float(mesh.mean_edge_length),
            "report": dict(mesh.report.__dict__)}
    return {"scan": scan, "rough_pose": None if pose is None else pose.tolist(), **out}
