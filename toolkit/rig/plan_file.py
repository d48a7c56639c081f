"""Tracking plan files: what the rig executes, as TOML (format in ``docs/rig.md``).

A :class:`TrackingPlan` says where to touch (``p`` and the approach, in the robot base
frame), how (``"curves"``: one tracked curve per sampling plane; ``"grid"``: one guarded
up-and-down probe per offset in the tangent plane at ``p``), at what speed, and, for
:func:`execute_plan` on the emulators, which object to emulate where. The planner
(``touchpatch plan``) writes one; ``touchpatch rig demo --plan PLAN.toml`` executes it on the
emulated devices and reports the contacts, the modelled robot seconds against the
prediction of :mod:`toolkit.rig.timing`, and the host's compute time.

:func:`read_tracking_plan` validates every key as :mod:`toolkit.scene` validates scenes:
unknown, missing or wrong keys are errors that name the file and the key.
"""

from __future__ import annotations

import re
from contextlib import nullcontext
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

import numpy as np

from ..geometry import orthonormal_basis, unit
from ..scene import _angles, _number, _positive, _vec3, read_toml, scene_toml
from .timing import ArmTiming, probing_time, tracking_time
from .tracker import STOP_ERROR, ContactLog, ContourTracker, TrackerConfig, TrackResult, error_text

if TYPE_CHECKING:
    from ..mesh import Mesh
    from .dynamics import ContactDynamics
    from .world import World

STRATEGIES = ("curves", "grid")
DEFAULT_STIFFNESS_N_PER_MM = 50.0
"""Object stiffness the emulator and the prediction use when a plan does not give one."""


class PlanError(ValueError):
    """A tracking plan file is unreadable or invalid; the message names the file and key."""


@dataclass(frozen=True)
class TrackingPlan:
    """A sensing plan for the rig.

    Attributes
    ----------
    reference_mm : (3,) float
        The point ``p``, robot base frame, mm.
    approach : (3,) float
        Probe pressing direction (outside -> inside), robot frame; need not be unit.
    strategy : str
        ``"curves"`` (track one curve per azimuth) or ``"grid"`` (probe ``grid_offsets_mm``).
    azimuths_deg : tuple of float
        Curves: one sampling plane per azimuth about the approach
        (:func:`toolkit.geometry.sampling_planes`), degrees. A grid plan keeps the curve
        settings as given (they describe its layout to the planner) and does not execute them.
    tilts_deg : tuple of float or None
        Curves: tilt of each plane about its tracking direction, degrees (None: all 0).
    half_length_mm, spacing_mm : float
        Curves: extent on each side of ``p``, and the control step along the curve, mm.
    speed_mm_s : float
        Tracking speed (and transit speed), mm/s.
    grid_offsets_mm : tuple of (u, v)
        Grid: probe offsets in the tangent plane at ``p``, mm, along ``(e1, e2)`` of
        :func:`toolkit.geometry.orthonormal_basis` of the unit approach (``e1`` is the
        tracking direction of azimuth 0).
    stiffness_n_per_mm : float or None
        The object's contact stiffness when known, N/mm (emulator and time prediction;
        None: :data:`DEFAULT_STIFFNESS_N_PER_MM`, reported as assumed).
    emulate_mesh : str or None
        For the emulators: ``"builtin:NAME"`` or a mesh path (relative paths: from the plan
        file's folder).
    emulate_units : str
        Units of the mesh file (``"mm"``, ``"cm"``, ``"m"``).
    emulate_placement_mm : (3,) float
        Where the mesh origin goes in the robot frame, mm.
    predicted : dict or None
        What the planner predicted (robot seconds, accuracy); informational: numbers,
        strings, booleans, lists of them, None (not written: TOML has no null) and tables of
        these, keys of letters, digits, ``_`` and ``-``.
    adept_url : str or None
        ``[devices]``, for ``touchpatch rig touch``: the Adept controller, ``tcp://host:port``.
    joystick_url, barrett_url : str or None
        ``[devices]``: the joystick's and the (optional) BH8's serial URLs with their options
        (:mod:`toolkit.rig.transport`).
    workspace_min_mm, workspace_max_mm : (3,) float or None
        ``[workspace]``: the box, robot frame, mm, that every pin-tip point of the plan must
        lie in (``touchpatch rig touch`` refuses the plan otherwise, before any move).
    tracker : dict or None
        ``[tracker]``: :class:`~toolkit.rig.tracker.TrackerConfig` fields to set, by name;
        they override the gains matched to the stiffness (:meth:`tracker_config`).
    """

    reference_mm: tuple[float, float, float]
    approach: tuple[float, float, float]
    strategy: str = "curves"
    azimuths_deg: tuple[float, ...] = (0.0, 60.0, 120.0)
    tilts_deg: tuple[float, ...] | None = None
    half_length_mm: float = 12.0
    spacing_mm: float = 0.5
    speed_mm_s: float = 20.0
    grid_offsets_mm: tuple[tuple[float, float], ...] = ()
    stiffness_n_per_mm: float | None = None
    emulate_mesh: str | None = None
    emulate_units: str = "mm"
    emulate_placement_mm: tuple[float, float, float] = (350.0, 0.0, 40.0)
    predicted: dict | None = None
    adept_url: str | None = None
    joystick_url: str | None = None
    barrett_url: str | None = None
    workspace_min_mm: tuple[float, float, float] | None = None
    workspace_max_mm: tuple[float, float, float] | None = None
    tracker: dict | None = None

    def __post_init__(self) -> None:
        if (self.workspace_min_mm is None) != (self.workspace_max_mm is None):
            raise ValueError("give both workspace_min_mm and workspace_max_mm, or neither")
        if self.workspace_min_mm is not None and not np.all(np.less(self.workspace_min_mm,
                                                                    self.workspace_max_mm)):
            raise ValueError(f"workspace min_mm {list(self.workspace_min_mm)} must be below max_mm "
                             f"{list(self.workspace_max_mm)} in x, y and z")
        if self.tracker:
            self.tracker_config()  # unknown fields and inconsistent settings fail here
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {STRATEGIES}, got {self.strategy!r}")
        if not np.any(np.asarray(self.approach, dtype=np.float64)):
            raise ValueError(f"approach must be a non-zero direction, got {self.approach!r}")
        if self.strategy == "grid" and not self.grid_offsets_mm:
            raise ValueError("a grid plan needs grid_offsets_mm (one (u, v) per probe)")
        if self.strategy == "curves" and self.grid_offsets_mm:
            raise ValueError("grid_offsets_mm given for a curves plan (set strategy = 'grid')")
        if self.tilts_deg is not None and len(self.tilts_deg) != len(self.azimuths_deg):
            raise ValueError(f"tilts_deg has {len(self.tilts_deg)} entries but azimuths_deg has "
                             f"{len(self.azimuths_deg)}")
        if self.spacing_mm > self.half_length_mm:
            raise ValueError(f"spacing_mm = {self.spacing_mm} exceeds half_length_mm = {self.half_length_mm}")
        if self.predicted is not None:
            _check_predicted(self.predicted, "predicted")

    @property
    def unit_approach(self) -> np.ndarray:
        """``(3,)`` unit approach."""
        return unit(np.asarray(self.approach, dtype=np.float64))

    def tracker_config(self, base: TrackerConfig | None = None) -> TrackerConfig:
        """The tracker settings the plan runs with: ``base`` (default ``TrackerConfig()``) at
        the plan's speed, its PI gains matched to the stiffness
        (:func:`toolkit.rig.quality.tracker_config`), then the plan's ``[tracker]`` settings."""
        from .quality import tracker_config

        cfg = tracker_config(self.stiffness_n_per_mm or DEFAULT_STIFFNESS_N_PER_MM, self.speed_mm_s, base)
        try:
            return replace(cfg, **(self.tracker or {}))
        except TypeError:
            unknown = sorted(set(self.tracker) - {f.name for f in fields(TrackerConfig)})
            raise ValueError(f"unknown tracker setting(s) {unknown}; expected TrackerConfig fields "
                             f"{sorted(f.name for f in fields(TrackerConfig))}") from None

    def sampling_planes(self) -> list:
        """The curves' sampling planes (:class:`toolkit.sensing.SamplingPlane`, named
        ``curve0``, ``curve1``, ...) from the azimuths and tilts about the unit approach."""
        from ..sensing import planes_from_angles

        return planes_from_angles(self.unit_approach, list(self.azimuths_deg),
                                  None if self.tilts_deg is None else list(self.tilts_deg))

    @property
    def grid_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """``(e1, e2)``: the tangent-plane directions of the grid offsets' ``u`` and ``v``."""
        return orthonormal_basis(self.unit_approach)


# ----------------------------------------------------------------------------- file format


def _offsets(v: Any) -> bool:
    return isinstance(v, list) and len(v) >= 1 and all(
        isinstance(o, list) and len(o) == 2 and all(_number(x) for x in o) for o in v)


def _scalar(v: Any) -> bool:
    return isinstance(v, (str, bool)) or _number(v)


def _check_predicted(table: dict, where: str) -> None:
    """Raise ValueError naming the first entry of ``table`` a plan file cannot hold."""
    for key, value in table.items():
        name = f"{where}.{key}"
        if not (isinstance(key, str) and key and re.fullmatch(r"[A-Za-z0-9_-]+", key)):
            raise ValueError(f"{where}: key {key!r} must be letters, digits, '_' or '-'")
        if isinstance(value, dict):
            _check_predicted(value, name)
        elif not (value is None or _scalar(value) or isinstance(value, np.generic)
                  or (isinstance(value, (list, tuple, np.ndarray)) and all(_scalar(_plain(x)) for x in value))):
            raise ValueError(f"{name} must be a number, string, boolean, a list of them or a table, got {value!r}")


def _dotted(table: dict, prefix: str = "") -> dict[str, Any]:
    """``table`` with nested tables as dotted keys (TOML reads them back nested), None left out."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_dotted(value, f"{prefix}{key}."))
        elif value is not None:
            out[prefix + key] = _plain(value)
    return out


_REQUIRED = object()


def _url(kind: str):
    """A check that a value is a device URL of ``kind`` (``"tcp"`` or ``"serial"``) that
    :func:`~toolkit.rig.transport.open_transport` accepts (parsing it connects to nothing)."""
    from .transport import open_transport

    def check(v: Any) -> bool:
        if not isinstance(v, str) or (v.startswith("tcp://") != (kind == "tcp")):
            return False
        try:
            open_transport(v)
        except ValueError:
            return False
        return True
    return check


def _tracker_table(given: dict, where: str) -> dict:
    """``[tracker]``: TrackerConfig fields by name, numbers of the field's type."""
    kinds = {f.name: f.type for f in fields(TrackerConfig)}
    for key, value in given.items():
        if key not in kinds:
            raise PlanError(f"{where}: unknown key tracker.{key} = {value!r}; expected one of {sorted(kinds)}")
        ok = (isinstance(value, int) and not isinstance(value, bool)) if kinds[key] == "int" else _number(value)
        if not ok:
            raise PlanError(f"{where}: tracker.{key} must be {'an integer' if kinds[key] == 'int' else 'a number'}, "
                            f"got {value!r}")
    return {k: (int(v) if kinds[k] == "int" else float(v)) for k, v in given.items()}

SCHEMA: dict[str, dict[str, tuple[Any, str, str, Any]]] = {
    # section -> key -> (check, what is expected, TrackingPlan field, default)
    "plan": {
        "reference_mm": (_vec3, "three numbers (mm, robot base frame)", "reference_mm", _REQUIRED),
        "approach": (_vec3, "three numbers, not all zero", "approach", _REQUIRED),
        "strategy": (lambda v: v in STRATEGIES, "'curves' or 'grid'", "strategy", "curves"),
        "speed_mm_s": (_positive, "a positive number (mm/s)", "speed_mm_s", 20.0),
        "stiffness_n_per_mm": (_positive, "a positive number (N/mm)", "stiffness_n_per_mm", None),
    },
    "curves": {
        "azimuths_deg": (_angles, "a non-empty list of numbers (degrees)", "azimuths_deg", [0.0, 60.0, 120.0]),
        "tilts_deg": (_angles, "a list of numbers (degrees), one per azimuth", "tilts_deg", None),
        "half_length_mm": (_positive, "a positive number (mm)", "half_length_mm", 12.0),
        "spacing_mm": (_positive, "a positive number (mm)", "spacing_mm", 0.5),
    },
    "grid": {
        "offsets_mm": (_offsets, "a non-empty list of [u, v] pairs (mm)", "grid_offsets_mm", _REQUIRED),
    },
    "emulate": {
        "mesh": (lambda v: isinstance(v, str) and v != "", "a mesh path or 'builtin:NAME'", "emulate_mesh", None),
        "units": (lambda v: v in ("mm", "cm", "m"), "'mm', 'cm' or 'm'", "emulate_units", "mm"),
        "placement_mm": (_vec3, "three numbers (mm, robot base frame)", "emulate_placement_mm",
                         [350.0, 0.0, 40.0]),
    },
    "devices": {
        "adept": (_url("tcp"), "a tcp://host:port URL", "adept_url", _REQUIRED),
        "joystick": (_url("serial"), "a serial device URL (docs/rig.md, serial URLs)", "joystick_url", _REQUIRED),
        "barrett": (_url("serial"), "a serial device URL (docs/rig.md, serial URLs)", "barrett_url", None),
    },
    "workspace": {
        "min_mm": (_vec3, "three numbers (mm, robot base frame)", "workspace_min_mm", _REQUIRED),
        "max_mm": (_vec3, "three numbers (mm, robot base frame)", "workspace_max_mm", _REQUIRED),
    },
}
"""Plan file sections and keys; ``[predicted]`` is free-form (informational, see TrackingPlan),
``[tracker]`` holds :class:`~toolkit.rig.tracker.TrackerConfig` fields by name."""

OPTIONAL_SECTIONS = ("devices", "workspace")
"""Sections whose required keys are required only when the section is given."""

_TUPLES = {"reference_mm", "approach", "azimuths_deg", "tilts_deg", "emulate_placement_mm",
           "workspace_min_mm", "workspace_max_mm"}


def read_tracking_plan(path: str | Path) -> TrackingPlan:
    """Read and validate a tracking plan file.

    Raises
    ------
    PlanError
        The file is missing or not TOML, or a section or key is unknown, missing or of the
        wrong kind, or ``[grid]`` is in a curves plan; the message names the file and key.
    """
    path = Path(path)
    raw = read_toml(path, "tracking plan", PlanError)
    where = str(path)
    for section, value in raw.items():
        if section not in SCHEMA and section not in ("predicted", "tracker"):
            raise PlanError(f"{where}: unknown section [{section}]; expected one of "
                            f"{sorted([*SCHEMA, 'predicted', 'tracker'])}")
        if not isinstance(value, dict):
            raise PlanError(f"{where}: {section} must be a table [{section}], got {value!r}")
    if "plan" not in raw:
        raise PlanError(f"{where}: missing section [plan]")
    strategy = raw["plan"].get("strategy", "curves")
    other = "grid" if strategy == "curves" else None
    if other in raw:
        raise PlanError(f"{where}: section [grid] in a plan with plan.strategy = 'curves' (set strategy = 'grid')")
    kwargs: dict[str, Any] = {}
    for section, keys in SCHEMA.items():
        if section == other or (section in OPTIONAL_SECTIONS and section not in raw):
            continue
        given = raw.get(section, {})
        for key in given:
            if key not in keys:
                raise PlanError(f"{where}: unknown key {section}.{key} = {given[key]!r}; "
                                f"expected one of {sorted(keys)}")
        for key, (check, expected, name, default) in keys.items():
            if key not in given:
                if default is _REQUIRED:
                    raise PlanError(f"{where}: missing required key {section}.{key}")
                value = default
            elif not check(given[key]):
                raise PlanError(f"{where}: {section}.{key} must be {expected}, got {given[key]!r}")
            else:
                value = given[key]
            if name == "grid_offsets_mm":
                value = tuple((float(u), float(v)) for u, v in value)
            elif name in _TUPLES and value is not None:
                value = tuple(float(x) for x in value)
            kwargs[name] = value
    if "predicted" in raw:
        kwargs["predicted"] = dict(raw["predicted"])
    if "tracker" in raw:
        kwargs["tracker"] = _tracker_table(raw["tracker"], where)
    try:
        return TrackingPlan(**kwargs)
    except ValueError as exc:
        raise PlanError(f"{where}: {exc}") from None


def _plain(v: Any) -> Any:
    """``v`` with numpy numbers made Python numbers and tuples lists (as TOML writes them)."""
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def write_tracking_plan(plan: TrackingPlan, path: str | Path) -> None:
    """Write ``plan`` as a plan file that :func:`read_tracking_plan` reads back equal.

    ``[grid]`` is written for grid plans only; keys whose value is None (not given) are left
    out, in ``predicted`` too (TOML has no null).
    """
    values = {f.name: getattr(plan, f.name) for f in fields(plan)}
    doc: dict[str, dict[str, Any]] = {}
    other = "grid" if plan.strategy == "curves" else None
    for section, keys in SCHEMA.items():
        if section == other:
            continue
        out = {}
        for key, (_, _, name, _) in keys.items():
            v = values[name]
            if v is None:
                continue
            out[key] = _plain(v)
        if out:
            doc[section] = out
    if plan.tracker:
        doc["tracker"] = dict(plan.tracker)
    if plan.predicted:
        doc["predicted"] = _dotted(plan.predicted)
    header = (f"touchpatch tracking plan ({plan.strategy}); run on the emulators with\n"
              f"touchpatch rig demo --plan {Path(path).name}"
              + (f"\nor on the devices of [devices]: touchpatch rig touch {Path(path).name}"
                 if plan.strategy == "curves" else "")
              + ("\n[curves] is not executed by a grid plan" if plan.strategy == "grid" else ""))
    Path(path).write_text(scene_toml(doc, header), encoding="utf-8")


# ----------------------------------------------------------------------------- execution


def _emulated_mesh(plan: TrackingPlan, base_dir: Path | None) -> "Mesh":
    """The plan's object mesh, in mm, before placement."""
    from ..mesh import BUILTIN_PREFIX, builtin_mesh, load_mesh

    if plan.emulate_mesh is None:
        raise ValueError("the plan has no emulate_mesh ([emulate] mesh): nothing to emulate")
    if plan.emulate_mesh.startswith(BUILTIN_PREFIX):
        return builtin_mesh(plan.emulate_mesh[len(BUILTIN_PREFIX):], resolution_mm=1.0)
    p = Path(plan.emulate_mesh).expanduser()
    if not p.is_absolute() and base_dir is not None:
        p = Path(base_dir) / p
    return load_mesh(p, plan.emulate_units)


def emulated_world(plan: TrackingPlan, base_dir: str | Path | None = None) -> tuple["Mesh", "World"]:
    """The plan's ``[emulate]`` object placed in the robot frame: the posed mesh (mm) and the
    :class:`~toolkit.rig.world.MeshWorld` the emulators press into (``base_dir``: the folder a
    relative mesh path is relative to, the plan file's)."""
    from .demo import place_mesh

    return place_mesh(_emulated_mesh(plan, None if base_dir is None else Path(base_dir)),
                      np.asarray(plan.emulate_placement_mm))


def track_curves(tracker: ContourTracker, plan: TrackingPlan) -> Iterator[TrackResult]:
    """Track the plan's curves one after the other, yielding each result as it ends.

    Stops after a curve whose fault or safety stop sent the arm STOP (a stopped arm refuses
    every later move: tracking on would only fail the rest with ERR 30).
    """
    p = np.asarray(plan.reference_mm, dtype=np.float64)
    for pl in plan.sampling_planes():
        r = tracker.track_curve(p, pl.normal, pl.approach, plan.half_length_mm, plan.spacing_mm, name=pl.name)
        yield r
        if r.safety_stop or r.stop_reason == STOP_ERROR:
            return


def execute_plan(plan: TrackingPlan, *, real_time: bool = False, log_path: str | Path | None = None,
                 base_dir: str | Path | None = None, config: TrackerConfig | None = None,
                 timing: ArmTiming | None = None, noise_n: float = 0.0, seed: int = 0,
                 dynamics: "ContactDynamics | None" = None) -> dict:
    """Execute ``plan`` on the emulated devices (its ``emulate_mesh`` placed in the robot frame).

    The drivers talk to the Adept and joystick emulators as to the real devices; the
    tracker's :meth:`~toolkit.rig.tracker.ContourTracker.track_curve` (``"curves"``) or
    :meth:`~toolkit.rig.tracker.ContourTracker.probe` (``"grid"``) does the work.

    Parameters
    ----------
    plan : TrackingPlan
    real_time : bool
        The emulators take every MOVE's and reading's modelled duration in wall time.
    log_path : path, optional
        Contact log (JSON lines; default none).
    base_dir : path, optional
        Folder that a relative ``emulate_mesh`` is relative to (the plan file's).
    config : TrackerConfig, optional
        Tracker parameters (its ``speed_mm_s`` is replaced by the plan's, and its PI gains
        matched to the object's stiffness as the data quality was measured:
        :func:`toolkit.rig.quality.tracker_config`).
    timing : ArmTiming, optional
        Arm and link timing of the emulators and the prediction.
    noise_n : float
        Joystick force noise per axis, N.
    seed : int
        Noise seed.
    dynamics : ContactDynamics, optional
        Contact dynamics of the emulated rig (:mod:`toolkit.rig.dynamics`; default none:
        quasi-static contact).

    Returns
    -------
    dict
        JSON-ready: ``strategy``, ``complete``, ``curves`` (per curve: ``name``,
        ``stop_reason``, ``n_contacts``, ``points_mm``, ``error``) or ``grid`` (``stop_reason``,
        ``n_contacts`` of ``n_probes``, ``points_mm``, ``error``), ``stiffness_n_per_mm`` and
        whether it was ``stiffness_assumed``, ``time`` (modelled robot seconds against the
        prediction by phase, host CPU and wall time:
        :meth:`toolkit.rig.demo.RunTime.as_dict`), ``start_distance_mm`` (the pin tip's distance
        from the first approach start when the run begins, the prediction's ``from_mm``; the
        planner's prediction takes 0), the planner's ``planner_predicted``,
        ``contact_log`` and, for three or more complete curves, ``estimate`` (``k1``, ``k2``,
        their std, 1/mm, ``normal``; on a built-in mesh ``exact`` and ``rel_error``, max |dk|
        over max |k|).

    Raises
    ------
    ValueError
        The plan has no ``emulate_mesh``, or reaches beyond it (no surface under a probe or a
        curve end, so its robot time cannot be predicted).
    """
    from ..sensing import RaycastSensor, SensingError
    from .adept import AdeptCobra
    from .demo import RunClock, curve_sags, distance_to_start, start_emulators
    from .joystick import JoystickSensor

    posed, world = emulated_world(plan, base_dir)
    raycast = RaycastSensor(posed)
    p = np.asarray(plan.reference_mm, dtype=np.float64)
    a = plan.unit_approach

    def snap(points: np.ndarray) -> np.ndarray:
        try:
            return np.array([raycast.snap_to_surface(x, a) for x in points])
        except SensingError as exc:
            raise ValueError(f"the plan reaches beyond the emulated {plan.emulate_mesh} ({exc}), so its "
                             "robot time cannot be predicted") from None

    stiffness = plan.stiffness_n_per_mm or DEFAULT_STIFFNESS_N_PER_MM
    cfg = plan.tracker_config(config)
    # No log asked for: none is written (not one in a temporary folder that nothing removes).
    contact_log = nullcontext() if log_path is None else ContactLog(log_path)
    out: dict[str, Any] = {"strategy": plan.strategy, "reference_mm": p.tolist(), "approach": a.tolist(),
                           "speed_mm_s": plan.speed_mm_s, "stiffness_n_per_mm": stiffness,
                           "stiffness_assumed": plan.stiffness_n_per_mm is None,
                           "planner_predicted": plan.predicted,
                           "contact_log": None if log_path is None else str(log_path)}
    with start_emulators(world, stiffness_n_per_mm=stiffness, noise_n=noise_n, seed=seed, timing=timing,
                         real_time=real_time, dynamics=dynamics) as emu, \
            AdeptCobra(emu.adept.url) as robot, JoystickSensor(emu.joystick.url) as sensor, \
            contact_log as log:
        tracker = ContourTracker(robot, sensor, emu.rig.mount, cfg, log=log)
        common = {"stiffness_n_per_mm": stiffness, "timing": emu.rig.timing,
                  "compliance_mm_per_n": emu.rig.mount.compliance_mm_per_n}
        if plan.strategy == "curves":
            planes = plan.sampling_planes()
            out["start_distance_mm"] = distance_to_start(emu.rig, p - cfg.standoff_mm * planes[0].approach)
            predicted = tracking_time(
                cfg, len(planes), plan.half_length_mm, plan.spacing_mm,
                sag_mm=curve_sags(snap, p, planes, plan.half_length_mm),
                from_mm=out["start_distance_mm"], **common)
            with RunClock(emu) as clock:
                results = list(track_curves(tracker, plan))
            out["curves"] = [{"name": r.name, "stop_reason": r.stop_reason, "n_contacts": r.n_contacts,
                              "points_mm": [] if r.curve is None else r.curve.points.tolist(),
                              "error": error_text(r.error)}
                             for r in results]
            out["complete"] = all(r.complete for r in results)
            if out["complete"] and len(results) >= 3:
                out["estimate"] = _estimate_against_truth([r.curve for r in results], p, a, plan)
        else:
            offsets = np.asarray(plan.grid_offsets_mm, dtype=np.float64)
            e1, e2 = plan.grid_frame
            points = p + offsets[:, :1] * e1 + offsets[:, 1:] * e2
            sags = (snap(points) - p) @ a
            out["start_distance_mm"] = distance_to_start(emu.rig, points[0] - cfg.standoff_mm * a)
            predicted = probing_time(cfg, offsets, sag_mm=sags, from_mm=out["start_distance_mm"], **common)
            with RunClock(emu) as clock:
                r = tracker.probe(p, offsets, a, e1, e2, name="grid")
            out["grid"] = {"stop_reason": r.stop_reason, "n_contacts": r.n_contacts, "n_probes": len(offsets),
                           "points_mm": r.points.tolist(),
                           "error": error_text(r.error)}
            out["complete"] = r.complete
    out["time"] = clock.result(predicted).as_dict()
    return out


def _estimate_against_truth(curves: list, p: np.ndarray, approach: np.ndarray, plan: TrackingPlan) -> dict:
    """The curvature estimate of the tracked ``curves`` through ``p`` and, on a built-in mesh,
    its relative error against the exact surface (the planner predicts that error)."""
    from ..analytic import Posed, exact_curvature, project_to_surface
    from ..estimate import estimate_curvature
    from ..mesh import BUILTIN_PREFIX, builtin_surface

    est = estimate_curvature(curves, p)
    out: dict[str, Any] = {"k1": est.k1, "k2": est.k2, "k1_std": est.k1_std, "k2_std": est.k2_std,
                           "normal": est.normal.tolist(), "exact": None, "rel_error": None}
    if plan.emulate_mesh.startswith(BUILTIN_PREFIX):
        surface = Posed(builtin_surface(plan.emulate_mesh[len(BUILTIN_PREFIX):]), np.eye(3),
                        np.asarray(plan.emulate_placement_mm, dtype=np.float64))
        ex = exact_curvature(surface, project_to_surface(surface, p[None], direction=approach))
        k1, k2 = float(ex.k1[0]), float(ex.k2[0])
        out["exact"] = {"k1": k1, "k2": k2}
        out["rel_error"] = max(abs(est.k1 - k1), abs(est.k2 - k2)) / max(abs(k1), abs(k2))
    return out
