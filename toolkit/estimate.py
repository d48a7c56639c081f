"""Principal curvatures, directions and the Darboux frame from three or more data curves.

Two estimators on the same data. The default, ``estimator="joint"``, fits all points of all
curves at once in a Monge frame (:mod:`toolkit.joint`): the maximum-likelihood estimate under
isotropic position noise, with the degree and window chosen from the data. The thesis's own,
``estimator="per-curve"``, is described next; both give the same result type and pass the
same degeneracy checks (plane tilts, tangent spread, condition of Euler's formula).

Section 3.1.2 of the thesis: each curve's local fit gives a tangent ``T_i`` and curvature
``k_i``; the normal minimises ``sum (N . T_i)^2``; Meusnier's theorem turns each ``k_i``
into a normal curvature ``k_i cos(theta_i)``; and Euler's formula
``k_n(phi) = H + A cos 2 phi + B sin 2 phi`` (equivalently the thesis's system (3.2))
gives ``k1, k2 = H +- sqrt(A^2 + B^2)`` and the principal directions. Contacts off their
sampling planes then slide into them along that estimate's surface, and the curves that
moved are fitted again (:func:`_slide_into_plane`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal, Sequence

import numpy as np
from scipy.linalg import lapack

from .curves import CurveFit, DataCurve, as_curves, fit_curve
from .geometry import as_vector3, cross3, frame_matrix, normal_to_tangents, to_global, to_local, unit
from .joint import JointFit, joint_fit
from .tolerances import TOL


#: Passes of :func:`_slide_into_plane`: on exact contacts straying 0.05 mm from their planes
#: (an ellipsoid, 41 points over +-8 mm, planes tilted 12, -8 and 15 deg), the curvature error
#: is 3.4% without, 0.24% after one pass, 0.028% after two and no less after more (0.07%
#: after two with the move's first-order part alone).
SLIDE_PASSES = 2

#: A curve is fitted again after sliding its contacts into its plane when one of them moved
#: by more than this fraction of the curve's noise estimate.
SLIDE_MIN_SHIFT = 0.05


class DegenerateSampling(ValueError):
    """The sampling planes cannot determine the principal curvatures (thesis case (b))."""


Method = Literal["auto", "linear", "thesis"]
Estimator = Literal["joint", "per-curve"]
#: The estimators by name; the first is the default.
ESTIMATORS = ("joint", "per-curve")


@dataclass(frozen=True)
class CurvatureEstimate:
    """Principal curvatures and the Darboux frame at the reference point.

    Attributes
    ----------
    k1, k2 : float
        Principal curvatures, 1/mm, ``k1 >= k2``; z along the outward normal, ``k = z_xx``,
        so a convex point has negative curvature.
    d1, d2 : (3,) float
        Unit principal directions (``d1`` belongs to ``k1``), ``d1 x d2 = normal``.
    normal : (3,) float
        Unit outward normal (opposite to the approach).
    reference : (3,) float
        The reference point ``p`` (origin of the Darboux frame), mm.
    k1_std, k2_std : float
        Estimated errors of ``k1`` and ``k2``, 1/mm: propagated from the curve fits (the
        per-curve estimator) or the joint fit's (:class:`~toolkit.joint.JointFit`), and at a
        point reported ``umbilic`` widened by the half-difference ``(k1 - k2) / 2``.
    umbilic : bool
        ``k1`` and ``k2`` agree within tolerance: ``d1`` and ``d2`` are then an arbitrary
        orthonormal pair of the tangent plane.
    method : str
        ``"linear"`` (Euler's formula by least squares) or ``"thesis"`` (the closed form) for
        the per-curve estimator; ``"joint"`` for the joint fit.
    condition : float
        Relative condition number of the chosen curvature solve (for the joint fit, of
        Euler's formula in the normal curvatures along the curves: the sampling's geometry).
    normal_curvatures : (m,) float
        Normal curvature along each curve's tangent, 1/mm (Meusnier's, per curve).
    curve_fits : tuple of CurveFit
        Per-curve local fits, with the degree and window each one chose (empty for the
        joint fit: see ``joint``).
    notes : tuple of str
        Human-readable remarks (umbilic point, method chosen, ...).
    estimator : str
        ``"joint"`` or ``"per-curve"``.
    normal_std : float
        Standard error of the normal's direction, rad (per curve: the largest tangent error).
    joint : JointFit or None
        The joint fit's details (degree, window, noise), ``None`` for the per-curve estimator.
    """

    k1: float
    k2: float
    d1: np.ndarray
    d2: np.ndarray
    normal: np.ndarray
    reference: np.ndarray
    k1_std: float
    k2_std: float
    umbilic: bool
    method: str
    condition: float
    normal_curvatures: np.ndarray
    curve_fits: tuple[CurveFit, ...]
    notes: tuple[str, ...] = field(default=())
    estimator: str = "per-curve"
    normal_std: float = 0.0
    joint: JointFit | None = None

    @property
    def frame(self) -> np.ndarray:
        """``(4, 4)`` transform from Darboux-frame to world coordinates (mm)."""
        return frame_matrix(self.d1, self.d2, self.normal, self.reference)

    @property
    def gaussian(self) -> float:
        """Gaussian curvature ``k1 k2``, 1/mm^2."""
        return self.k1 * self.k2

    @property
    def mean(self) -> float:
        """Mean curvature ``(k1 + k2) / 2``, 1/mm."""
        return 0.5 * (self.k1 + self.k2)

    def to_frame(self, points: np.ndarray) -> np.ndarray:
        """World points ``(n, 3)`` mm -> Darboux-frame coordinates ``(n, 3)`` mm."""
        return to_local(self.frame, points)

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Darboux-frame points ``(n, 3)`` mm -> world coordinates ``(n, 3)`` mm."""
        return to_global(self.frame, points)


def estimate_curvature(
    curves: Sequence[DataCurve],
    reference: np.ndarray,
    method: Method = "auto",
    degree: int | None = None,
    half_window: float | None = None,
    estimator: Estimator = "joint",
) -> CurvatureEstimate:
    """Estimate principal curvatures and directions at ``reference`` from data curves.

    Parameters
    ----------
    curves : sequence of DataCurve
        Three or more planar data curves through the reference point, mm.
    reference : (3,) float
        The point ``p`` where the curves meet, mm.
    method : {"auto", "linear", "thesis"}
        The per-curve estimator's step from normal curvatures to principal curvatures:
        ``"linear"`` solves Euler's formula ``k_n = H + A cos 2phi + B sin 2phi`` (least
        squares for more than three curves); ``"thesis"`` uses the thesis's closed form for
        three curves; ``"auto"`` (default) takes the better conditioned of the two. The
        joint fit takes ``"auto"`` only.
    degree, half_window : optional
        Force the fit's polynomial degree and half window (mm): of every curve's local fit
        (:func:`toolkit.curves.fit_curve`) for the per-curve estimator, of the joint fit's
        radius about ``p`` (:func:`toolkit.joint.joint_fit`); by default chosen from the data.
    estimator : {"joint", "per-curve"}
        ``"joint"`` (default): all points fitted at once (:mod:`toolkit.joint`), as accurate
        as the data allow; ``"per-curve"``: the thesis's estimate, each curve on its own.

    Returns
    -------
    CurvatureEstimate

    Notes
    -----
    Per curve: contacts off their sampling plane by more than the noise explains (a probe straying from
    it, a round tip's recovered contacts) are slid into it along the estimated surface and
    their curves fitted again (:data:`SLIDE_PASSES` times; ``notes`` says which curves).
    What the last pass still changed joins ``k1_std`` and ``k2_std``.

    Raises
    ------
    DegenerateSampling
        Tangents too close to parallel (the thesis's case (b)), or a sampling plane too far
        from the normal plane; the message says which planes to change.
    ValueError
        Bad input: fewer than three curves, bad reference, or a curve that cannot be fitted
        (the message names the curve).
    """
    if method not in ("auto", "linear", "thesis"):
        raise ValueError(f"method must be 'auto', 'linear' or 'thesis', got {method!r}")
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {', '.join(map(repr, ESTIMATORS))}, got {estimator!r}")
    if estimator == "joint" and method != "auto":
        raise ValueError(f"method={method!r} is a step of the per-curve estimator; pass estimator='per-curve' "
                         "with it (the joint fit solves for the principal curvatures directly)")
    p = as_vector3(reference, "reference")
    curves = as_curves(curves, min_count=3)
    named = [c if c.name != "curve" else c.with_name(f"curve {i}") for i, c in enumerate(curves)]
    if estimator == "joint":
        return _joint(named, p, degree, half_window)
    if method == "thesis" and len(named) != 3:
        raise ValueError(f"method='thesis' takes exactly 3 curves, got {len(named)}")
    fits = [fit_curve(c, p, degree=degree, half_window=half_window) for c in named]
    est = _combine(named, fits, p, method, ())
    # Contacts off their sampling planes slide into them along the estimated surface, and
    # the curves that moved are fitted again; each pass slides the data from the better
    # estimate of the last.
    noise = [f.noise_std for f in fits]
    previous = est
    for _ in range(SLIDE_PASSES):
        slid = []
        for i, c in enumerate(named):
            shift = _slide_into_plane(c, est, noise[i])
            if np.max(np.linalg.norm(shift, axis=1)) > SLIDE_MIN_SHIFT * noise[i]:
                fits[i] = fit_curve(c.with_points(c.points + shift), p, degree=degree, half_window=half_window)
                slid.append(c.name)
        if not slid:
            break
        moved = slid
        note = f"contacts off their sampling planes slid into them along the estimated surface ({', '.join(slid)})"
        previous, est = est, _combine(named, fits, p, method, (note,))
    if previous is not est:
        # What the last pass still changed stands for what more passes leave, and what the
        # slide's second-order term changed for what its model leaves (the surface's normal
        # along the curve from a quadric: higher terms tilt it, the first-order part of the
        # move with it): both join the standard errors.
        first = list(fits)
        for i, c in enumerate(named):
            if c.name in moved:
                shift = _slide_into_plane(c, previous, noise[i], second_order=False)
                first[i] = fit_curve(c.with_points(c.points + shift), p, degree=degree, half_window=half_window)
        model = _combine(named, first, p, method, ())
        est = replace(est, k1_std=float(np.linalg.norm([est.k1_std, est.k1 - previous.k1, est.k1 - model.k1])),
                      k2_std=float(np.linalg.norm([est.k2_std, est.k2 - previous.k2, est.k2 - model.k2])))
    return est


def _joint(named: list[DataCurve], p: np.ndarray, degree: int | None, half_window: float | None) -> CurvatureEstimate:
    """The joint fit (:func:`toolkit.joint.joint_fit`) through the per-curve estimator's checks."""
    names = [c.name for c in named]
    fit = joint_fit(named, p, degree=degree, half_window=half_window)
    normal = fit.normal
    # The tilt of each sampling plane from the normal plane through its tangent, signed by the
    # side the curve's approach comes from (as the per-curve fits' in-plane normals are).
    cos_theta = np.array([np.sqrt(max(1.0 - float(c.plane_normal @ normal) ** 2, 0.0)) * np.sign(-(c.approach @ normal))
                          for c in named])
    _check_tilts(names, cos_theta)
    e1 = fit.tangents[0]
    e2 = cross3(normal, e1)
    phi = np.arctan2(fit.tangents @ e2, fit.tangents @ e1)
    _check_spread(names, phi)
    design = _euler_design(phi)
    condition = _euler_condition(design, fit.normal_curvatures)
    if condition > TOL.max_condition:
        raise DegenerateSampling(
            f"the curvature system is ill-conditioned (condition {condition:.3g}); {_spread_advice(names, phi)}")
    allowed = max(TOL.reference_offset_rtol * fit.half_window, TOL.reference_offset_sigmas * fit.height_std)
    if abs(fit.height) > allowed:
        raise ValueError(
            f"the curves' surface passes {abs(fit.height):.3g} mm from the reference point along its normal "
            f"(fit radius {fit.half_window:.3g} mm, noise {fit.noise_std:.2g} mm): the curves do not pass through it")
    notes = [f"joint fit of {fit.n_used} points of all curves: degree {fit.degree}, radius {fit.half_window:.3g} mm "
             f"(of {fit.candidates} degrees and windows), noise {fit.noise_std:.2g} mm"]
    umbilic = _umbilic_note(fit.k1, fit.k2, fit.diff_std)
    d1, k1_std, k2_std = fit.d1, fit.k1_std, fit.k2_std
    if umbilic:
        d1 = e1
        notes.append(umbilic)
        k1_std, k2_std = _umbilic_stds(fit.k1, fit.k2, k1_std, k2_std)
    return CurvatureEstimate(
        k1=fit.k1, k2=fit.k2, d1=d1, d2=cross3(normal, d1), normal=normal, reference=p,
        k1_std=k1_std, k2_std=k2_std, umbilic=umbilic is not None, method="joint", condition=float(condition),
        normal_curvatures=fit.normal_curvatures, curve_fits=(), notes=tuple(notes), estimator="joint",
        normal_std=fit.normal_std, joint=fit,
    )


def _slide_into_plane(curve: DataCurve, est: CurvatureEstimate, noise_std: float,
                      second_order: bool = True) -> np.ndarray:
    """Moves ``(n, 3)`` that take ``curve``'s contacts, on the surface, into its sampling plane.

    Contacts off the plane by ``d`` (a probe that strays from it, a round tip's recovered
    contacts) are on the surface, but the plane's section passes beside them: projecting
    them straight into the plane leaves them off the surface by ``d`` times the surface's
    slope across the plane, which grows along the curve (curvatures were biased by several
    %). Each moves instead along the surface's tangent plane there, by ``-d`` along the
    plane normal, and down to the quadric there (unless not ``second_order``): exact to
    second order in ``d``, with the surface normal at the contact from ``est``'s quadric
    ``z = (k1 x^2 + k2 y^2) / 2``. Position noise (``noise_std`` along the
    curve's normal, as much across the plane) puts contacts off the plane too, but not on
    the surface beside it: the moves shrink by the share of ``d``'s mean square that the
    noise explains, and are none when it may explain all of it (noisy in-plane contacts).
    """
    q, n = curve.points, curve.plane_normal
    d = (q - est.reference) @ n
    mean_square = float(d @ d) / len(d)
    if not mean_square > (1.0 + 3.0 * np.sqrt(2.0 / len(d))) * noise_std**2:
        return np.zeros_like(q)  # within three standard errors of what the noise explains
    local = est.to_frame(q)
    nq = est.normal - np.outer(est.k1 * local[:, 0], est.d1) - np.outer(est.k2 * local[:, 1], est.d2)
    nq /= np.linalg.norm(nq, axis=1, keepdims=True)
    c = nq @ n  # the sine of the surface's slope across the plane
    along = n - c[:, None] * nq  # the plane normal's part in the tangent plane, |along|^2 = 1 - c^2
    share = 1.0 - noise_std**2 / mean_square
    move = -(share * d / (1.0 - c * c))[:, None] * along
    if not second_order:
        return move
    # ... and down to the surface's quadric there: at a tangent move v the surface is
    # k_v |v|^2 / 2 along the normal (k_v the normal curvature along v), second order in d
    bend = 0.5 * (est.k1 * (move @ est.d1) ** 2 + est.k2 * (move @ est.d2) ** 2)
    return move + bend[:, None] * nq


def _combine(
    named: list[DataCurve], fits: list[CurveFit], p: np.ndarray, method: Method, notes: tuple[str, ...]
) -> CurvatureEstimate:
    """Normal, Meusnier normal curvatures and principal curvatures from the curves' fits."""
    fits = tuple(fits)
    tangents = np.array([f.tangent for f in fits])
    normal = normal_to_tangents(tangents, np.array([c.approach for c in named]))
    cos_theta = np.array([f.normal @ normal for f in fits])
    names = [f.name for f in fits]
    _check_tilts(names, cos_theta)
    kn = np.array([f.curvature for f in fits]) * cos_theta
    kn_std = np.array([f.curvature_std for f in fits]) * np.abs(cos_theta)

    e1 = unit(tangents[0] - normal * (tangents[0] @ normal))
    e2 = np.cross(normal, e1)
    phi = np.arctan2(tangents @ e2, tangents @ e1)
    _check_spread(names, phi)

    design = _euler_design(phi)
    condition = {"linear": _relative_condition(lambda ks: _linear_columns(design, ks), kn), "thesis": np.inf}
    if method == "thesis" or (method == "auto" and len(fits) == 3):
        condition["thesis"] = _relative_condition(lambda ks: _thesis_columns(phi, ks), kn)
    chosen = min(condition, key=condition.get) if method == "auto" else method
    condition = condition[chosen]
    k1, k2, phi1 = _solve_linear(design, kn) if chosen == "linear" else _solve_thesis(phi, kn)
    if condition > TOL.max_condition:
        raise DegenerateSampling(
            f"the curvature system is ill-conditioned (condition {condition:.3g}); "
            f"{_spread_advice(names, phi)}"
        )

    phi_std = np.array([f.tangent_std for f in fits])
    k1_std, k2_std, diff_std = _propagate(design, phi, kn, kn_std, phi_std)
    notes = [f"principal curvatures by the {chosen} form (condition {condition:.3g})", *notes]
    umbilic = _umbilic_note(k1, k2, diff_std)
    if umbilic:
        phi1 = 0.0
        notes.append(umbilic)
        k1_std, k2_std = _umbilic_stds(k1, k2, k1_std, k2_std)
    d1 = np.cos(phi1) * e1 + np.sin(phi1) * e2
    return CurvatureEstimate(
        k1=float(k1),
        k2=float(k2),
        d1=d1,
        d2=np.cross(normal, d1),
        normal=normal,
        reference=p,
        k1_std=float(k1_std),
        k2_std=float(k2_std),
        umbilic=umbilic is not None,
        method=chosen,
        condition=float(condition),
        normal_curvatures=kn,
        curve_fits=fits,
        notes=tuple(notes),
        normal_std=float(max(f.tangent_std for f in fits)),
    )


def check_planes(names: Sequence[str], plane_normals: np.ndarray, approaches: np.ndarray, normal: np.ndarray) -> float:
    """The estimator's degeneracy checks on sampling planes before anything is touched.

    Each plane's tangent at ``p`` is predicted as the line where it meets the tangent plane
    of the expected ``normal``; then the checks :func:`estimate_curvature` makes on traced
    curves run on those: every plane within ``TOL.max_plane_tilt_deg`` of the normal plane
    through its tangent, three tangent lines pairwise ``TOL.min_tangent_angle_deg`` apart
    (never the thesis's case (b)), and Euler's formula's design matrix of condition at most
    ``TOL.max_condition`` (a backstop: lines pairwise 5 deg apart, the default, bound the
    condition by about 226, so the spread decides unless that angle is set near zero).

    Parameters
    ----------
    names : sequence of str
        One name per plane, for the messages.
    plane_normals : (m, 3) float
        Unit normals of the sampling planes.
    approaches : (m, 3) float
        Their in-plane approach directions (outside -> inside).
    normal : (3,) float
        The expected outward surface normal at ``p``.

    Returns
    -------
    float
        The condition number of Euler's formula's design matrix: ``sqrt(2)``, its least,
        for tangents spread evenly over 180 deg.

    Raises
    ------
    DegenerateSampling
        A plane too far from a normal plane, tangents too close, or an ill-conditioned system.
    """
    nrm = unit(as_vector3(normal, "normal"))
    pn = unit(np.asarray(plane_normals, float).reshape(-1, 3))
    app = np.asarray(approaches, float).reshape(-1, 3)
    if len(pn) < 3 or len(app) != len(pn) or len(names) != len(pn):
        raise ValueError(f"check_planes: need three or more planes with one approach and one name each, "
                         f"got {len(pn)} planes, {len(app)} approaches, {len(names)} names")
    names = list(names)
    # as in _joint: the tilt of each plane from the normal plane through its tangent, signed
    # by the side its approach comes from
    cos_theta = np.sqrt(np.maximum(1.0 - (pn @ nrm) ** 2, 0.0)) * np.sign(-(app @ nrm))
    _check_tilts(names, cos_theta)
    tangents = unit(np.cross(pn, nrm))
    e1 = tangents[0]
    e2 = cross3(nrm, e1)
    phi = np.arctan2(tangents @ e2, tangents @ e1)
    _check_spread(names, phi)
    design = _euler_design(phi)
    condition = float(np.linalg.cond(design))
    if condition > TOL.max_condition:
        raise DegenerateSampling(f"the curvature system is ill-conditioned (condition {condition:.3g}); "
                                 f"{_spread_advice(names, phi)}")
    return condition


def _check_tilts(names: Sequence[str], cos_theta: np.ndarray) -> None:
    limit = np.cos(np.deg2rad(TOL.max_plane_tilt_deg))
    for name, c in zip(names, cos_theta):
        if c < limit:
            tilt = np.rad2deg(np.arccos(np.clip(c, -1.0, 1.0)))
            raise DegenerateSampling(
                f"{name}: its sampling plane is {tilt:.1f} deg from the normal plane through "
                f"its tangent (limit {TOL.max_plane_tilt_deg:g} deg): Meusnier's cos(theta) "
                "would amplify its curvature error; tilt that plane towards the surface normal"
                + (" (the curve bends away from the outward side: is its approach reversed?)" if c < 0 else "")
            )


def _line_gaps(phi: np.ndarray) -> np.ndarray:
    """Angles (deg, in [0, 90]) between tangent lines ``i, j``: an ``(m, m)`` matrix."""
    d = np.abs(np.rad2deg(phi[:, None] - phi[None, :])) % 180.0
    return np.minimum(d, 180.0 - d)


def _spread_advice(names: Sequence[str], phi: np.ndarray) -> str:
    gaps = _line_gaps(phi) + np.diag(np.full(len(phi), np.inf))
    i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
    target = 180.0 / len(phi)
    return (
        f"the tangents of {names[i]} and {names[j]} are only {gaps[i, j]:.2f} deg apart "
        f"as lines in the tangent plane (thesis case (b)): rotate the sampling plane of "
        f"{names[j]} about the approach so the tangents are spread about {target:.0f} deg apart"
    )


def _check_spread(names: Sequence[str], phi: np.ndarray) -> None:
    # Euler's formula has three unknowns: three tangent lines must be pairwise distinct.
    gaps = _line_gaps(phi)
    distinct = [0]
    for i in range(1, len(phi)):
        if all(gaps[i, j] >= TOL.min_tangent_angle_deg for j in distinct):
            distinct.append(i)
    if len(distinct) < 3:
        raise DegenerateSampling(_spread_advice(names, phi))


def _solve_linear(design: np.ndarray, kn: np.ndarray) -> tuple[float, float, float]:
    (h, a, b), *_ = np.linalg.lstsq(design, kn, rcond=None)
    r = np.hypot(a, b)
    return h + r, h - r, 0.5 * np.arctan2(b, a)


def _solve_thesis(phi: np.ndarray, kn: np.ndarray) -> tuple[float, float, float]:
    """The thesis's closed form (3.2)-(3.3) for exactly three curves.

    Curve ``alpha`` is the one whose normal curvature differs most from the other two;
    ``theta_1, theta_2`` are the angles from ``T_alpha`` to ``T_beta, T_gamma``, and
    ``tan(2 theta + theta_2)`` follows from the ratio of curvature differences. Returns
    ``k1, k2`` and the angle of ``d1`` in the same tangent-plane basis as ``phi``.
    """
    spread = [abs(kn[i] - 0.5 * (kn[(i + 1) % 3] + kn[(i + 2) % 3])) for i in range(3)]
    ia = int(np.argmax(spread))
    ib, ig = (ia + 1) % 3, (ia + 2) % 3
    ka, kb, kg = kn[ia], kn[ib], kn[ig]
    if ka == kb == kg:  # case (a): umbilic
        return ka, ka, phi[ia]
    t1, t2 = phi[ib] - phi[ia], phi[ig] - phi[ia]
    ratio = (ka - kb) / (ka - kg)
    x = np.arctan2(np.sin(t1 - t2), ratio * np.sin(t2) / np.sin(t1) - np.cos(t1 - t2))
    best = None
    for two_theta in (x - t2, x - t2 + np.pi):
        theta = 0.5 * two_theta  # angle from d1 to T_alpha
        c = np.cos(np.array([theta, theta + t1, theta + t2])) ** 2
        m = np.column_stack([c, 1.0 - c])
        (k1, k2), *_ = np.linalg.lstsq(m, np.array([ka, kb, kg]), rcond=None)
        resid = float(np.sum((m @ [k1, k2] - [ka, kb, kg]) ** 2))
        if best is None or resid < best[0]:
            best = (resid, k1, k2, theta)
    _, k1, k2, theta = best
    phi1 = phi[ia] - theta
    if k1 < k2:
        k1, k2, phi1 = k2, k1, phi1 + 0.5 * np.pi
    return float(k1), float(k2), float(phi1)


def _relative_condition(solve, kn: np.ndarray) -> float:
    """Relative condition number of ``(k1, k2)`` in the normal curvatures ``kn`` ``(m,)`` by
    central differences: ``solve`` maps columns of normal curvatures ``(m, c)`` to their
    ``(k1, k2)`` ``(2, c)`` (one call for ``kn`` and all its perturbations)."""
    m = len(kn)
    scale = max(float(np.max(np.abs(kn))), np.finfo(float).tiny)
    step = 1e-6 * scale
    dk = step * np.eye(m)
    k = solve(np.column_stack([kn, kn[:, None] + dk, kn[:, None] - dk]))  # at kn, each up, each down
    jac = (k[:, 1 : m + 1] - k[:, m + 1 :]) / (2 * step)
    if not np.all(np.isfinite(jac)):
        return np.inf
    out_scale = max(float(np.max(np.abs(k[:, 0]))), scale)
    # the spectral norm of the (2, m) Jacobian: the root of its Gram matrix's larger eigenvalue
    (a, b), (_, c) = jac @ jac.T
    norm = np.sqrt(0.5 * (a + c + np.hypot(a - c, 2.0 * b)))
    return float(norm * scale / out_scale)


def _euler_condition(design: np.ndarray, kn: np.ndarray) -> float:
    """:func:`_relative_condition` of Euler's formula by least squares (:func:`_linear_columns`)
    from its Jacobian in closed form: ``(h, a, b) = D^+ kn`` for the ``design`` ``D`` ``(m, 3)``
    and ``k = h +- |(a, b)|``, so ``dk / dkn = D^+_0 +- (a D^+_1 + b D^+_2) / |(a, b)|`` (the
    root's term dropped at an exact umbilic, as the central differences have it). One LAPACK
    call for ``D^+`` (``dgels`` on the identity); inf where ``D`` is singular or a normal
    curvature is not finite."""
    m = len(kn)
    _, pinv, info = lapack.dgels(design, np.eye(m))
    if info != 0:
        return np.inf
    pinv = pinv[:3]
    h, a, b = (pinv @ kn).tolist()
    r = math.hypot(a, b)
    root = (a * pinv[1] + b * pinv[2]) / r if r > 0 else np.zeros(m)
    jac = np.stack([pinv[0] + root, pinv[0] - root])
    if not np.all(np.isfinite(jac)):
        return np.inf
    scale = max(float(np.max(np.abs(kn))), np.finfo(float).tiny)
    out_scale = max(abs(h) + r, scale)
    (g11, g12), (_, g22) = (jac @ jac.T).tolist()
    norm = math.sqrt(0.5 * (g11 + g22 + math.hypot(g11 - g22, 2.0 * g12)))
    condition = norm * scale / out_scale
    return condition if math.isfinite(condition) else math.inf  # a NaN curvature is no condition


def _euler_design(phi: np.ndarray) -> np.ndarray:
    """Euler's formula ``k_n = H + A cos 2phi + B sin 2phi`` as a design ``(m, 3)`` for the
    tangents' angles ``phi`` ``(m,)`` (rad) from the first."""
    return np.column_stack([np.ones_like(phi), np.cos(2 * phi), np.sin(2 * phi)])


def _linear_columns(design: np.ndarray, kn: np.ndarray) -> np.ndarray:
    """``(k1, k2)`` ``(2, c)`` of Euler's formula by least squares for each column of ``kn``."""
    (h, a, b), *_ = np.linalg.lstsq(design, kn, rcond=None)
    r = np.hypot(a, b)
    return np.stack([h + r, h - r])


def _thesis_columns(phi: np.ndarray, kn: np.ndarray) -> np.ndarray:
    """``(k1, k2)`` ``(2, c)`` of the thesis's closed form for each column of ``kn``."""
    return np.array([_solve_thesis(phi, column)[:2] for column in kn.T]).T


def _umbilic_stds(k1: float, k2: float, k1_std: float, k2_std: float) -> tuple[float, float]:
    """``k1_std``, ``k2_std`` at a point reported umbilic, widened by each curvature's distance
    to the mean curvature, ``(k1 - k2) / 2`` (1/mm). The data cannot tell the estimate from
    an exact umbilic there (``k1 = k2 = H``), and the linearised errors miss what sorting two
    noisy curvatures does to them: the half-difference of an exact umbilic's estimate is the
    length of a noisy 2-vector, which is never negative, and its error is that length, not
    its noise along one direction."""
    half = 0.5 * (k1 - k2)
    return float(math.hypot(k1_std, half)), float(math.hypot(k2_std, half))


def _umbilic_note(k1: float, k2: float, diff_std: float) -> str | None:
    """The note of an umbilic point (``k1 - k2`` within :data:`TOL`'s tolerance of zero, from
    its standard error ``diff_std`` or relative to the curvatures), or None."""
    tol = max(TOL.umbilic_sigmas * diff_std, TOL.umbilic_rtol * max(abs(k1), abs(k2)))
    if k1 - k2 > tol:
        return None
    return (f"umbilic point: k1 - k2 = {k1 - k2:.3g} 1/mm is within tolerance ({tol:.3g}); "
            "d1, d2 are an arbitrary orthonormal pair")


def _propagate(
    design: np.ndarray, phi: np.ndarray, kn: np.ndarray, kn_std: np.ndarray, phi_std: np.ndarray
) -> tuple[float, float, float]:
    """Standard errors of ``k1``, ``k2`` and ``k1 - k2``.

    From those of the normal curvatures and of the tangent angles: an angle error ``dphi``
    reads the normal curvature of a neighbouring direction,
    ``dk_n = 2 (B cos 2phi - A sin 2phi) dphi``.
    """
    pinv = np.linalg.pinv(design)
    h, a, b = pinv @ kn
    slope = 2.0 * (b * np.cos(2 * phi) - a * np.sin(2 * phi))
    cov = (pinv * (kn_std**2 + (slope * phi_std) ** 2)) @ pinv.T
    r = np.hypot(a, b)
    dr = np.array([0.0, a, b]) / r if r > 0 else np.array([0.0, 1.0, 0.0])
    var_r = float(dr @ cov @ dr)
    var_h = float(cov[0, 0])
    cov_hr = float(cov[0] @ dr)
    return (
        float(np.sqrt(max(var_h + var_r + 2 * cov_hr, 0.0))),
        float(np.sqrt(max(var_h + var_r - 2 * cov_hr, 0.0))),
        float(2.0 * np.sqrt(var_r)),
    )
