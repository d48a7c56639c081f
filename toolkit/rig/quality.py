"""Data quality against tracking speed and control step, measured on the emulated rig.

:func:`measure_tracking` runs the :class:`~toolkit.rig.tracker.ContourTracker` through the
real drivers against the emulators, with the contact dynamics of
:mod:`toolkit.rig.dynamics` on the modelled clock (instant mode), over an exact analytic
surface, and measures what the tracking did to the data. ``experiments/tracking_quality.py``
runs it over a grid and writes the table ``toolkit/data/tracking_quality.json``;
:func:`tracking_quality` reads that table and interpolates it, and
:meth:`TrackingQuality.sensor_keys` turns it into the simulated sensor's scene keys, so that
a plan tracked faster or with coarser steps is as much noisier in simulation as the
measurement found.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from functools import lru_cache
from importlib import resources

import numpy as np

from ..analytic import project_to_surface
from .adept import AdeptCobra
from .demo import make_scene, start_emulators
from .dynamics import ContactDynamics
from .emulators import SimulatedRig
from .joystick import ForceReading, JoystickSensor, SensorMount
from .tracker import (
    STOP_CONTACT_LOST,
    STOP_ERROR,
    STOP_FORCE_LIMIT,
    STOP_LENGTH,
    STOP_MAX_STEPS,
    STOP_NO_CONTACT,
    STOP_SATURATION,
    ContourTracker,
    TrackerConfig,
    stiffness_matched,
)

#: What each stop reason means, for the reason of an infeasible setting.
STOP_WORDS = {
    STOP_CONTACT_LOST: "contact lost",
    STOP_FORCE_LIMIT: "force limit exceeded",
    STOP_SATURATION: "joystick saturated",
    STOP_NO_CONTACT: "no contact on approach",
    STOP_MAX_STEPS: "step limit reached",
    STOP_ERROR: "rig error",
}

TABLE_RESOURCE = "tracking_quality.json"
"""The measured table, package data of ``toolkit.data``."""

QUALITY_FIGURES = ("force_error_rms_n", "force_error_max_n", "deviation_mm", "deviation_correlation_mm",
                   "surface_random_mm", "surface_bias_mm", "surface_systematic_mm", "along_error_mm")
"""The quality figures of :func:`measure_tracking`."""

GRID = {
    "speed_mm_s": [2.0, 5.0, 10.0, 20.0, 40.0, 80.0, 160.0],
    "spacing_mm": [0.1, 0.25, 0.5, 1.0, 2.0],
    "stiffness_n_per_mm": [2.0, 5.0, 20.0, 50.0],
}
"""The measured settings (``experiments/tracking_quality.py``)."""

MEASUREMENT = {"shape": "ellipsoid", "n_curves": 3, "half_length_mm": 8.0, "noise_n": 0.005, "seed": 0}
"""The other arguments of :func:`measure_tracking` in the measured table."""


def tracker_config(stiffness_n_per_mm: float, speed_mm_s: float, base: TrackerConfig | None = None,
                   mount: SensorMount | None = None) -> TrackerConfig:
    """The tracker settings measured: ``base`` (default :class:`TrackerConfig()`) at
    ``speed_mm_s``, its PI gains matched to the object.

    The force changes by ``k_c = k / (1 + C k)`` N per mm the pin is pushed along the normal
    (the object's stiffness ``k`` in series with the beam's compliance ``C``), so the loop
    gain per step is ``kp k_c``. ``kp`` and ``ki`` are scaled to keep it what it is on a
    :data:`GAIN_REFERENCE_N_PER_MM` object, as one would set the tracker up at the bench:
    with the default gains a 5 N/mm object is tracked too slowly to follow it, and every
    step of the grid ends at the force limit or in lost contact.

    Parameters
    ----------
    stiffness_n_per_mm : float
        Object stiffness ``k``, N/mm.
    speed_mm_s : float
        Tracking speed, mm/s.
    mount : SensorMount, optional
        For the beam compliance ``C`` (default :class:`SensorMount()`).
    """
    base = replace(base or TrackerConfig(), speed_mm_s=float(speed_mm_s))
    return stiffness_matched(base, stiffness_n_per_mm, (mount or SensorMount()).compliance_mm_per_n)


class _Witness:
    """The host's force sensor, noting for every reading where the host puts the contact
    and where the emulated pin really touched."""

    def __init__(self, sensor: JoystickSensor, robot: AdeptCobra, mount: SensorMount, rig: SimulatedRig) -> None:
        self.sensor, self.robot, self.mount, self.rig = sensor, robot, mount, rig
        self.reported: list[np.ndarray] = []
        self.true: list[np.ndarray] = []

    def read(self) -> ForceReading:
        reading = self.sensor.read()
        pose = self.robot.last_pose
        if pose is not None and self.rig.last_tip is not None:
            self.reported.append(self.mount.contact_point(pose, reading.force_n))
            self.true.append(self.rig.last_tip.copy())
        return reading


def _correlation_mm(u: np.ndarray, x: np.ndarray) -> float:
    """Correlation width of ``x`` ``(n,)`` sampled at sorted ``u`` ``(n,)`` mm, as the Gaussian
    kernel width of :class:`toolkit.sensing.OutOfPlaneDeviation`: white noise smoothed by a
    kernel of width ``w`` has the autocorrelation ``exp(-lag^2 / 4 w^2)``, ``1/e`` at
    ``lag = 2 w``; ``w`` is half the first lag where the measured autocorrelation drops
    below ``1/e`` (on the median sample step; the curve's length when it never does)."""
    x = x - x.mean()
    n = len(x)
    var = float(x @ x)
    step = float(np.median(np.diff(u))) if n > 1 else 0.0
    if n < 3 or var <= 0.0 or step <= 0.0:
        return 0.0
    for lag in range(1, n):
        if float(x[:-lag] @ x[lag:]) / var < math.exp(-1.0):
            return 0.5 * lag * step
    return 0.5 * float(u[-1] - u[0])


def measure_tracking(speed_mm_s: float, spacing_mm: float, stiffness_n_per_mm: float, *,
                     shape: str = "ellipsoid", n_curves: int = 3, half_length_mm: float = 8.0,
                     dynamics: ContactDynamics | None = None, noise_n: float = 0.005,
                     config: TrackerConfig | None = None, seed: int = 0) -> dict:
    """Track ``n_curves`` curves on the emulated rig and measure the data's quality.

    The scene is ``toolkit.rig.demo.make_scene(shape, world="analytic")`` (its reference
    point, planes at equal azimuths over 180 degrees); the rig has ``dynamics`` (default
    :class:`ContactDynamics()`) and Gaussian force noise ``noise_n`` per axis, N; the
    tracker runs :func:`tracker_config` of ``config`` (gains matched to the object). The
    curves are tracked in turn until one ends early (a safety stop leaves the arm stopped).

    Parameters
    ----------
    speed_mm_s : float
        Commanded tracking speed, mm/s.
    spacing_mm : float
        Control step: advance along the tangent per step, mm.
    stiffness_n_per_mm : float
        Contact stiffness of the object, N/mm.

    Returns
    -------
    dict
        JSON-ready. ``feasible`` (every curve tracked its full length) and ``reason`` ("" or
        why not); ``stops`` (stop reason per curve); ``force_error_rms_n``,
        ``force_error_max_n`` (the tracker's force errors after settling, N);
        ``deviation_mm`` (RMS distance of the true contacts from their sampling planes),
        ``deviation_correlation_mm`` (its correlation width, :func:`_correlation_mm`);
        the reported contacts' signed normal distance to the exact surface (positive
        outside), split into ``surface_random_mm`` (RMS residual about a cubic in the
        tracking coordinate, per curve) and ``surface_bias_mm`` (mean) and
        ``surface_systematic_mm`` (RMS of the cubic about zero); ``along_error_mm`` (RMS
        of the reported minus the true contact along the tracking direction: a lag or a
        lead, mm); ``seconds_per_curve`` (modelled robot seconds), ``n_contacts``.
        Lengths in mm, forces in N. The quality figures (:data:`QUALITY_FIGURES`) are
        ``None`` for an infeasible setting.
    """
    for name, v in (("speed_mm_s", speed_mm_s), ("spacing_mm", spacing_mm),
                    ("stiffness_n_per_mm", stiffness_n_per_mm)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"measure_tracking: {name} must be a positive number, got {v!r}")
    if not (isinstance(n_curves, int) and n_curves >= 1):
        raise ValueError(f"measure_tracking: n_curves must be an integer >= 1, got {n_curves!r}")
    azimuths = tuple(180.0 * i / n_curves for i in range(n_curves))
    scene = make_scene(shape, world="analytic", azimuths_deg=azimuths)
    p = scene.reference
    cfg = tracker_config(stiffness_n_per_mm, speed_mm_s, config)
    results, seconds, truth = [], [], []
    with start_emulators(scene.world, stiffness_n_per_mm=float(stiffness_n_per_mm), noise_n=noise_n, seed=seed,
                         dynamics=dynamics or ContactDynamics()) as emu, \
            AdeptCobra(emu.adept.url) as robot, JoystickSensor(emu.joystick.url) as sensor:
        rig = emu.rig
        witness = _Witness(sensor, robot, rig.mount, rig)
        tracker = ContourTracker(robot, witness, rig.mount, cfg)
        for pl in scene.planes:
            start = len(witness.reported)
            t0 = rig.clock_s
            results.append(tracker.track_curve(p, pl.normal, pl.approach, half_length_mm, spacing_mm, pl.name))
            seconds.append(rig.clock_s - t0)
            truth.append((np.array(witness.reported[start:]), np.array(witness.true[start:])))
            if not results[-1].complete:
                break
    out = {
        "speed_mm_s": float(speed_mm_s), "spacing_mm": float(spacing_mm),
        "stiffness_n_per_mm": float(stiffness_n_per_mm),
        "stops": [r.stop_reason for r in results],
        "n_contacts": [r.n_contacts for r in results],
        "seconds_per_curve": float(np.mean(seconds)),
    }
    bad = [r for r in results if r.stop_reason != STOP_LENGTH]
    out["feasible"] = not bad
    out["reason"] = "" if not bad else (
        f"{STOP_WORDS.get(bad[0].stop_reason, bad[0].stop_reason)} at {speed_mm_s:g} mm/s with "
        f"{spacing_mm:g} mm steps on a {stiffness_n_per_mm:g} N/mm object "
        f"({bad[0].name}, after {bad[0].n_contacts} contacts)")
    if bad:
        out.update(dict.fromkeys(QUALITY_FIGURES))
        return out
    ferr = np.concatenate([r.force_errors_n for r in results])
    dev, corr, signed, smooth, resid, along = [], [], [], [], [], []
    for r, (reported, true) in zip(results, truth):
        pts = r.curve.points
        # the true contact of each recorded contact: the reading the host located it from
        idx = np.argmin(np.linalg.norm(pts[:, None, :] - reported[None], axis=2), axis=1)
        tips = true[idx]
        nrm = r.curve.plane_normal
        track = np.cross(nrm, r.curve.approach)
        u = (pts - p) @ track
        off = (tips - p) @ nrm
        dev.append(off)
        corr.append(_correlation_mm(u, off))
        foot = project_to_surface(scene.surface, pts)
        dist = np.linalg.norm(pts - foot, axis=1) * np.sign(scene.surface.value(pts))
        fit = np.polynomial.Polynomial.fit(u, dist, 3)(u)
        signed.append(dist)
        smooth.append(fit)
        resid.append(dist - fit)
        along.append((pts - tips) @ track)
    dof = sum(len(x) for x in resid) - 4 * len(resid)
    out.update({
        "force_error_rms_n": float(np.sqrt(np.mean(ferr**2))),
        "force_error_max_n": float(np.max(np.abs(ferr))),
        "deviation_mm": float(np.sqrt(np.mean(np.concatenate(dev) ** 2))),
        "deviation_correlation_mm": float(np.mean(corr)),
        "surface_random_mm": float(np.sqrt(sum(float(x @ x) for x in resid) / max(dof, 1))),
        "surface_bias_mm": float(np.mean(np.concatenate(signed))),
        "surface_systematic_mm": float(np.sqrt(np.mean(np.concatenate(smooth) ** 2))),
        "along_error_mm": float(np.sqrt(np.mean(np.concatenate(along) ** 2))),
    })
    return out


@dataclass(frozen=True)
class TrackingQuality:
    """What tracking at a setting does to the data, from the measured relation.

    Attributes
    ----------
    speed_mm_s, spacing_mm, stiffness_n_per_mm : float
        The setting: commanded tracking speed (mm/s), control step (mm), object stiffness (N/mm).
    feasible : bool
        The tracker held the contact over the full curves at the measured settings around it.
    reason : str
        Why not feasible (``""`` when feasible), e.g. ``"contact lost at 80 mm/s with 2 mm
        steps on a 5 N/mm object (curve0, after 12 contacts)"``.
    noise_mm : float
        Random contact position error that tracking adds (sigma per axis), mm: the reported
        contacts' scatter along the surface normal about a smooth fit.
    deviation_mm : float
        Out-of-plane deviation of the real contacts (RMS), mm.
    deviation_correlation_mm : float
        Its correlation width along the curve, mm (the Gaussian kernel width of
        :class:`toolkit.sensing.OutOfPlaneDeviation`).
    force_error_n : float
        RMS force error of the tracker, N.
    bias_mm : float
        Mean signed distance of the reported contacts from the surface along its outward
        normal, mm: negative, the pin pressed into the object (``-F/k`` and more); see
        :meth:`indentation_keys`.

    For an infeasible setting the figures are ``nan``: nothing was measured there.
    """

    speed_mm_s: float
    spacing_mm: float
    stiffness_n_per_mm: float
    feasible: bool
    reason: str
    noise_mm: float
    deviation_mm: float
    deviation_correlation_mm: float
    force_error_n: float
    bias_mm: float = math.nan

    def _check_feasible(self) -> None:
        if not self.feasible:
            raise ValueError(f"no sensor keys for an infeasible tracking setting: {self.reason}")

    def sensor_keys(self, world_noise_mm: float = 0.0) -> dict:
        """Scene ``[sensor]`` keys of this tracking for :class:`toolkit.sensing.RaycastSensor`.

        Parameters
        ----------
        world_noise_mm : float
            The world's own sensor position noise (sigma per axis), mm; combined in
            quadrature with :attr:`noise_mm`.

        Returns
        -------
        dict
            ``noise_mm``, ``deviation_mm``, ``deviation_correlation_mm`` (mm). The pin's
            indentation (:attr:`bias_mm`) is not in them: :meth:`indentation_keys`.

        Raises
        ------
        ValueError
            The setting is infeasible (the message says why), or ``world_noise_mm`` is not
            a number >= 0.
        """
        self._check_feasible()
        if not (isinstance(world_noise_mm, (int, float)) and math.isfinite(world_noise_mm) and world_noise_mm >= 0):
            raise ValueError(f"world_noise_mm must be a number >= 0, got {world_noise_mm!r}")
        return {
            "noise_mm": math.hypot(float(world_noise_mm), self.noise_mm),
            "deviation_mm": self.deviation_mm,
            "deviation_correlation_mm": self.deviation_correlation_mm,
        }


    def indentation_keys(self, world_bending_error_mm_per_n: float = 0.0, force_n: float = 1.0) -> dict:
        """Scene ``[sensor]`` keys putting the measured indentation into the simulation.

        The simulated sensor's beam-bending effect (:class:`toolkit.sensing.BeamBending`)
        moves every contact ``error_mm_per_n * force_n`` against the approach; an error of
        ``bias_mm / force_n`` moves it into the object by :attr:`bias_mm`, as the pin's
        indentation does on the rig (along the approach rather than the normal: the same
        on the top of an object, where the 4-DOF arm tracks). The world's own residual
        beam-bending error per newton adds to it.

        Parameters
        ----------
        world_bending_error_mm_per_n : float
            The world's ``bending_error_mm_per_n`` (0 when it has none), mm/N.
        force_n : float
            The tracking force, N (the ``force_n`` of :class:`TrackerConfig`).

        Returns
        -------
        dict
            ``bending_force_n`` (N) and ``bending_error_mm_per_n`` (mm/N).
        """
        self._check_feasible()
        if not (isinstance(force_n, (int, float)) and math.isfinite(force_n) and force_n > 0):
            raise ValueError(f"force_n must be a positive number, got {force_n!r}")
        return {"bending_force_n": float(force_n),
                "bending_error_mm_per_n": float(world_bending_error_mm_per_n) + self.bias_mm / force_n}


#: Table column behind each figure of :class:`TrackingQuality` (interpolated in log).
_FIGURES = {"noise_mm": "surface_random_mm", "deviation_mm": "deviation_mm",
            "deviation_correlation_mm": "deviation_correlation_mm", "force_error_n": "force_error_rms_n"}


@lru_cache(maxsize=1)
def load_table() -> dict:
    """The committed measured table (``toolkit/data/tracking_quality.json``), parsed."""
    text = resources.files("toolkit.data").joinpath(TABLE_RESOURCE).read_text(encoding="utf-8")
    return json.loads(text)


def _bracket(grid: list[float], x: float, what: str, unit: str, clamp_above: bool = False) -> list[tuple[int, float]]:
    """Grid indices around ``x`` with their weights, linear in ``log x``."""
    g = np.log(np.asarray(grid, dtype=np.float64))
    lx = math.log(x)
    if lx > g[-1] and clamp_above:
        return [(len(g) - 1, 1.0)]
    if not g[0] - 1e-12 <= lx <= g[-1] + 1e-12:
        raise ValueError(f"tracking_quality: {what} = {x:g} {unit} is outside the measured range "
                         f"{grid[0]:g} to {grid[-1]:g} {unit}")
    i = int(np.clip(np.searchsorted(g, lx) - 1, 0, len(g) - 2))
    w = float(np.clip((lx - g[i]) / (g[i + 1] - g[i]), 0.0, 1.0))
    return [(j, wj) for j, wj in ((i, 1.0 - w), (i + 1, w)) if wj > 0.0]


def tracking_quality(speed_mm_s: float, spacing_mm: float, stiffness_n_per_mm: float) -> TrackingQuality:
    """From the measured relation (committed table produced by the project's own measurement code).

    The table (``experiments/tracking_quality.py``, :func:`measure_tracking` over
    :data:`GRID`) is interpolated linearly in ``log speed``, ``log spacing`` and
    ``log stiffness`` between the measured settings around the one asked for (the log of
    each figure, which are positive; :attr:`~TrackingQuality.bias_mm` itself); the setting is feasible only when every one of those
    settings was. Speeds above the fastest measured are taken at it: every control step of
    the grid is too short for the arm to reach that speed (``ArmTiming.accel_mm_s2``), so
    a faster command changes nothing. Any other setting outside the grid is an error.

    Parameters
    ----------
    speed_mm_s : float
        Commanded tracking speed, mm/s.
    spacing_mm : float
        Control step, mm.
    stiffness_n_per_mm : float
        Contact stiffness of the object, N/mm.

    Raises
    ------
    ValueError
        A value is not a positive number, or is outside the measured range (named).
    """
    for name, v in (("speed_mm_s", speed_mm_s), ("spacing_mm", spacing_mm),
                    ("stiffness_n_per_mm", stiffness_n_per_mm)):
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
            raise ValueError(f"tracking_quality: {name} must be a positive number, got {v!r}")
    table = load_table()
    grid = table["grid"]
    rows = {(r["stiffness_n_per_mm"], r["spacing_mm"], r["speed_mm_s"]): r for r in table["rows"]}
    corners = [
        (rows[(grid["stiffness_n_per_mm"][ik], grid["spacing_mm"][ih], grid["speed_mm_s"][iv])], wk * wh * wv)
        for ik, wk in _bracket(grid["stiffness_n_per_mm"], stiffness_n_per_mm, "stiffness_n_per_mm", "N/mm")
        for ih, wh in _bracket(grid["spacing_mm"], spacing_mm, "spacing_mm", "mm")
        for iv, wv in _bracket(grid["speed_mm_s"], speed_mm_s, "speed_mm_s", "mm/s", clamp_above=True)
    ]
    bad = [r for r, _ in corners if not r["feasible"]]
    setting = {"speed_mm_s": float(speed_mm_s), "spacing_mm": float(spacing_mm),
               "stiffness_n_per_mm": float(stiffness_n_per_mm)}
    if bad:
        near = "" if len(corners) == 1 else "measured near this setting: "
        return TrackingQuality(**setting, feasible=False, reason=near + bad[0]["reason"],
                               **dict.fromkeys(_FIGURES, math.nan))
    w = np.array([w for _, w in corners])
    figures = {name: float(np.exp(w @ np.log([max(r[col], 1e-12) for r, _ in corners])))
               for name, col in _FIGURES.items()}
    figures["bias_mm"] = float(w @ np.array([r["surface_bias_mm"] for r, _ in corners]))
    return TrackingQuality(**setting, feasible=True, reason="", **figures)
