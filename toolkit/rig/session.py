"""Touch sessions: a tracking plan run on the rig's devices (``touchpatch rig touch PLAN.toml``).

:func:`run_session` checks the plan against the workspace (every pin-tip point of it inside
the plan's ``[workspace]`` box, and its flange pose within the arm's reach) before any device
is opened, then checks the devices (Adept ``HELLO`` and ``STATUS``, a joystick tare), tracks
the curves with :class:`~toolkit.rig.tracker.ContourTracker` (:func:`~toolkit.rig.plan_file.track_curves`,
as :func:`~toolkit.rig.plan_file.execute_plan` does) and writes a session folder
(``docs/rig.md``, "Touch sessions"):

``plan.toml``, ``curves.csv``, ``session.json``, ``contacts.jsonl``, ``wire.log``, ``summary.txt``.

The wire trace goes through :mod:`logging`: every device's transport is wrapped in a
:class:`WireTap`, which logs each command sent and each reply received, at DEBUG, to the
device's logger (:data:`WIRE_LOGGERS`); the session attaches a ``FileHandler``. With
``emulate`` the same plan runs against the emulators (:func:`toolkit.rig.demo.start_emulators`
on the plan's ``[emulate]`` object). Ctrl-C at any time stops the arm (the tracker's stop path,
or a STOP here between curves), writes everything tracked so far (``complete: false``,
``stopped_by: "ctrl-c"``) and lets the ``KeyboardInterrupt`` go on.
"""

from __future__ import annotations

import csv
import json
import logging
import time
from contextlib import ExitStack
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from ..geometry import unit
from ..execution.tasks import new_dir
from .adept import AdeptCobra, Workspace
from .errors import RigError
from .joystick import JoystickSensor, SensorMount
from .plan_file import (DEFAULT_STIFFNESS_N_PER_MM, PlanError, TrackingPlan, emulated_world, track_curves,
                        write_tracking_plan)
from .timing import tracking_time
from .tracker import ContactLog, ContourTracker, TrackerConfig, best_yaw, error_text, load_contact_log, sigint_ignored
from .transport import Transport, open_transport

SESSION_FORMAT = "touchpatch-session-1"
CSV_HEADER = ("curve", "x_mm", "y_mm", "z_mm", "normal_x", "normal_y", "normal_z",
              "approach_x", "approach_y", "approach_z")
WIRE_LOGGERS = {"adept": "touchpatch.rig.adept", "joystick": "touchpatch.rig.joystick",
                "barrett": "touchpatch.rig.barrett"}
"""The logger of each device's wire trace (children of ``touchpatch.rig``)."""
TARE_SAMPLES = 20
FILES = ("plan.toml", "curves.csv", "session.json", "contacts.jsonl", "wire.log", "summary.txt")


class DeviceCheckFailed(RigError):
    """A device answered but is not fit to start (controller not idle, joystick not at zero)."""


class WireTap(Transport):
    """A transport that logs every byte it sends and receives to ``logger`` (DEBUG), then
    passes them on; everything else is the wrapped transport's.

    Records: ``open <url>``, ``> <bytes sent>``, ``< <bytes received>`` (escaped as Python
    string literals, ``\\r\\n`` visible), ``close``. :attr:`first_line` keeps the first line
    received after opening (the Adept's ``HELLO`` reply).
    """

    def __init__(self, inner: Transport, logger: str) -> None:  # noqa: D107 (no Transport.__init__: delegated)
        self.inner = inner
        self.log = logging.getLogger(logger)
        self._head = b""

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    url = property(lambda self: self.inner.url)
    timeout = property(lambda self: self.inner.timeout)
    is_open = property(lambda self: self.inner.is_open)

    @property
    def first_line(self) -> str | None:
        line, nl, _ = self._head.partition(b"\n")
        return line.rstrip(b"\r").decode("ascii", "backslashreplace") if nl else None

    def open(self) -> None:
        self.log.debug("open %s", self.inner.url)
        self.inner.open()

    def close(self) -> None:
        if self.inner.is_open:
            self.log.debug("close")
        self.inner.close()

    def write(self, data: bytes) -> None:
        self.log.debug("> %s", _text(data))
        self.inner.write(data)

    def read_some(self, timeout: float) -> bytes:
        data = self.inner.read_some(timeout)
        if data:
            self.log.debug("< %s", _text(data))
            if b"\n" not in self._head:
                self._head += data
        return data

    def discard_input(self) -> None:
        self.inner.discard_input()



#: The controller's watchdog period during a session (protocol v2, ``WATCHDOG``): the driver
#: sends BEAT every quarter of it; a host that stops sending lets the controller stop the arm.
WATCHDOG_S = 1.0

def _text(data: bytes) -> str:
    return data.decode("latin-1").encode("unicode_escape").decode("ascii")


class _UtcFormatter(logging.Formatter):
    def formatTime(self, record: logging.LogRecord, datefmt: str | None = None) -> str:  # noqa: N802
        return datetime.fromtimestamp(record.created, timezone.utc).isoformat(timespec="microseconds")


# ----------------------------------------------------------------------------- the plan check


def plan_points(plan: TrackingPlan, config: TrackerConfig) -> list[tuple[str, str, np.ndarray]]:
    """The pin-tip points a curves plan visits by design: per curve ``(curve, what, (3,) mm)``:
    the approach start (``standoff_mm`` outside ``p``), the deepest approach
    (``max_approach_mm`` further, in whole steps: :attr:`TrackerConfig.approach_steps`), both
    curve ends (``+-half_length_mm`` along the tracking direction) and the lift-off above each
    end. Robot frame, mm."""
    p = np.asarray(plan.reference_mm, dtype=np.float64)
    out = []
    for pl in plan.sampling_planes():
        a, t = pl.approach, np.cross(pl.normal, pl.approach)
        up = -config.standoff_mm * a
        out += [(pl.name, "approach start", p + up),
                (pl.name, "deepest approach", p + up + config.approach_steps * config.approach_step_mm * a)]
        for sign, end in ((1, "+"), (-1, "-")):
            q = p + sign * plan.half_length_mm * t
            out += [(pl.name, f"end {end}{plan.half_length_mm:g} mm", q), (pl.name, f"lift-off over end {end}", q + up)]
    return out


def check_workspace(plan: TrackingPlan, config: TrackerConfig, mount: SensorMount, arm: Workspace,
                    where: str = "plan") -> None:
    """Refuse a plan that leaves its ``[workspace]`` box or the arm's reach, before any move.

    Raises
    ------
    PlanError
        The plan has no ``[workspace]`` box, is not a curves plan, or one of
        :func:`plan_points` is outside the box, or its flange pose (at the curve's yaw) outside
        ``arm`` (:meth:`toolkit.rig.adept.Workspace.violation`); the message names the curve,
        the point and why.
    """
    if plan.strategy != "curves":
        raise PlanError(f"{where}: rig touch runs curves plans; this one is a {plan.strategy} plan")
    if plan.workspace_min_mm is None:
        raise PlanError(f"{where}: rig touch needs a [workspace] box (min_mm, max_mm: where the pin "
                        "may go, robot frame, mm)")
    lo, hi = np.asarray(plan.workspace_min_mm), np.asarray(plan.workspace_max_mm)
    yaws = {pl.name: best_yaw(mount, pl.normal) for pl in plan.sampling_planes()}
    for curve, what, tip in plan_points(plan, config):
        at = f"{where}: {curve} {what} at {np.round(tip, 3).tolist()} mm"
        if np.any(tip < lo) or np.any(tip > hi):
            raise PlanError(f"{at} is outside the [workspace] box {lo.tolist()} .. {hi.tolist()} mm")
        why = arm.violation(mount.flange_for_tip(tip, yaws[curve]), config.speed_mm_s)
        if why is not None:
            raise PlanError(f"{at} is beyond the arm: flange {why}")


# ----------------------------------------------------------------------------- devices


def tare_joystick(sensor: JoystickSensor, samples: int = TARE_SAMPLES) -> tuple[np.ndarray, str]:
    """Zero the joystick with the pin in free air: its offsets ``(2,)`` N and how.

    Uses ``sensor.tare(samples)`` when the driver has one; otherwise takes the mean of
    ``samples`` readings as the offset and moves the calibration's zero by it.
    """
    tare = getattr(sensor, "tare", None)
    if callable(tare):
        return np.asarray(tare(samples), dtype=np.float64), f"JoystickSensor.tare({samples})"
    offset = np.mean([sensor.read().force_n for _ in range(samples)], axis=0)
    cal = sensor.calibration
    zero = np.asarray(cal.zero) + np.asarray(cal.sign) * offset * np.asarray(cal.counts_per_newton)
    sensor.calibration = replace(cal, zero=(float(zero[0]), float(zero[1])))
    return offset, f"mean of {samples} readings (the driver has no tare method)"


def _check_devices(robot: AdeptCobra, sensor: JoystickSensor, config: TrackerConfig, reset: bool,
                   taps: dict[str, WireTap]) -> dict:
    """HELLO (done by ``robot.open``), STATUS and the joystick tare; the devices record."""
    status = robot.status()
    if status.state == "STOPPED" and reset:
        robot.reset()
        status = robot.status()
    if status.state != "IDLE":
        raise DeviceCheckFailed(f"{robot.transport.url}: the controller is {status.state} (code {status.code}) "
                                "before the session" + (" (rerun with --reset to clear STOPPED)"
                                                        if status.state == "STOPPED" else ""))
    offset, how = tare_joystick(sensor)
    if float(np.hypot(*offset)) > config.contact_threshold_n:
        raise DeviceCheckFailed(f"{sensor.transport.url}: the joystick reads {np.round(offset, 3).tolist()} N "
                                f"with the pin in free air, above the contact threshold "
                                f"{config.contact_threshold_n} N: the pin may touch something, or the "
                                "sensor needs calibrating")
    return {"adept": {"url": taps["adept"].url, "hello": taps["adept"].first_line,
                      "status": f"{status.state} {status.code}", "pose": list(robot.last_pose.fields())},
            "joystick": {"url": taps["joystick"].url, "tare_n": offset.tolist(), "tare": how}}


# ----------------------------------------------------------------------------- the session


def default_session_dir() -> Path:
    """``./reports/sessions/<UTC timestamp>-touch`` under the current directory, named as every
    output folder (:func:`~toolkit.execution.tasks.new_dir`: a second session started in the
    same second gets ``-1-touch``, not a taken folder)."""
    return new_dir(Path.cwd() / "reports" / "sessions", "touch")


def run_session(plan: TrackingPlan, out_dir: str | Path, *, emulate: bool = False, base_dir: str | Path | None = None,
                real_time: bool = False, reset: bool = False, plan_name: str = "plan") -> dict:
    """Run ``plan`` on the devices of its ``[devices]`` (or the emulators) into ``out_dir``.

    Parameters
    ----------
    plan : TrackingPlan
        A curves plan with a ``[workspace]`` box (and ``[devices]`` unless ``emulate``).
    out_dir : path
        The session folder; made, and refused when it exists and is not empty.
    emulate : bool
        Run against the emulators on the plan's ``[emulate]`` object instead of ``[devices]``.
    base_dir : path, optional
        The folder a relative ``[emulate]`` mesh path is relative to (the plan file's).
    real_time : bool
        With ``emulate``: every MOVE and reading takes its modelled duration in wall time.
    reset : bool
        Clear a STOPPED controller (``RESET``) after the STATUS check instead of refusing.
    plan_name : str
        The plan's name in messages (its file).

    Returns
    -------
    dict
        The ``session.json`` record (``docs/rig.md``, "Touch sessions").

    Raises
    ------
    PlanError
        Before anything is opened or written: the plan leaves the workspace
        (:func:`check_workspace`), has no ``[devices]`` (without ``emulate``), or ``out_dir``
        is not empty.
    RigError
        A device fault before tracking (no connection, a bad HELLO, a controller not idle, a
        joystick not at zero); the session folder holds what there is (``stopped_by``).
    KeyboardInterrupt
        Ctrl-C; the arm was sent STOP and the session folder written first.
    """
    cfg = plan.tracker_config()
    mount, arm = SensorMount(), Workspace()
    check_workspace(plan, cfg, mount, arm, plan_name)
    if not emulate and (plan.adept_url is None or plan.joystick_url is None):
        raise PlanError(f"{plan_name}: rig touch needs [devices] adept and joystick URLs (or --emulate)")
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise PlanError(f"{out}: the session folder exists and is not empty; give a new --out")
    world = None
    if emulate:  # before the session folder is made: a bad [emulate] object leaves nothing behind
        try:
            _, world = emulated_world(plan, base_dir)
        except (OSError, ValueError) as err:
            raise PlanError(f"{plan_name}: [emulate] mesh = {plan.emulate_mesh!r}: {err}") from None
    out.mkdir(parents=True, exist_ok=True)
    write_tracking_plan(plan, out / "plan.toml")
    stiffness = plan.stiffness_n_per_mm or DEFAULT_STIFFNESS_N_PER_MM
    session: dict[str, Any] = {
        "format": SESSION_FORMAT, "reference_point_mm": list(plan.reference_mm), "approach": plan.unit_approach.tolist(),
        "curves": [], "devices": {"emulated": emulate}, "started_utc": datetime.now(timezone.utc).isoformat(),
        "wall_s": 0.0, "robot_time": None, "complete": False, "stopped_by": None}
    wire = logging.FileHandler(out / "wire.log", encoding="utf-8")
    wire.setFormatter(_UtcFormatter("%(asctime)s %(name)s %(message)s"))
    rig_log = logging.getLogger("touchpatch.rig")
    old_level = rig_log.level
    rig_log.setLevel(logging.DEBUG)
    rig_log.addHandler(wire)
    t0 = time.perf_counter()
    results: list = []
    try:
        with ExitStack() as stack:
            urls = {"adept": plan.adept_url, "joystick": plan.joystick_url, "barrett": plan.barrett_url}
            emu = None
            if emulate:
                from .demo import start_emulators

                emu = stack.enter_context(start_emulators(world, stiffness_n_per_mm=stiffness, real_time=real_time,
                                                          barrett=plan.barrett_url is not None))
                urls = {**dict.fromkeys(urls), **emu.urls}
            taps = {k: WireTap(open_transport(u, timeout=1.0 if k == "adept" else 0.5), WIRE_LOGGERS[k])
                    for k, u in urls.items() if u is not None}
            robot = stack.enter_context(AdeptCobra(taps["adept"], watchdog_s=WATCHDOG_S))
            try:
                _track(session, plan, robot, stack, taps, emu, cfg, mount, reset, out, results)
            except BaseException:  # Ctrl-C or a fault between curves or before them: nothing stopped the arm
                with sigint_ignored():
                    _try_stop(robot)
                raise
    except KeyboardInterrupt:
        with sigint_ignored():
            session["stopped_by"] = "ctrl-c"
            _finish(session, plan, results, out, t0, "KeyboardInterrupt: interrupted by Ctrl-C")
        raise
    except BaseException as exc:
        session["stopped_by"] = error_text(exc) if isinstance(exc, RigError) else f"{type(exc).__name__}: {exc}"
        _finish(session, plan, results, out, t0, session["stopped_by"])
        raise
    else:
        stop = next((r for r in results if r.safety_stop or r.error is not None), None)
        session["stopped_by"] = None if stop is None else error_text(stop.error)
        _finish(session, plan, results, out, t0, None)
    finally:
        rig_log.removeHandler(wire)
        rig_log.setLevel(old_level)
        wire.close()
    return session


def _track(session: dict, plan: TrackingPlan, robot: AdeptCobra, stack: ExitStack, taps: dict, emu,
           cfg: TrackerConfig, mount: SensorMount, reset: bool, out: Path, results: list) -> None:
    """The device checks, then the curves (appended to ``results`` as they end); the devices
    and ``session["robot_time"]`` recorded in ``session``."""
    sensor = stack.enter_context(JoystickSensor(taps["joystick"]))
    session["devices"].update(_check_devices(robot, sensor, cfg, reset, taps))
    if "barrett" in taps:
        from .barrett import BarrettHand

        hand = stack.enter_context(BarrettHand(taps["barrett"]))
        session["devices"]["barrett"] = {"url": taps["barrett"].url, "positions": hand.positions()}
    log = stack.enter_context(ContactLog(out / "contacts.jsonl"))
    tracker = ContourTracker(robot, sensor, mount, cfg, log=log, monitor=True)
    p = np.asarray(plan.reference_mm, dtype=np.float64)
    start = p - cfg.standoff_mm * plan.sampling_planes()[0].approach
    predicted = tracking_time(
        cfg, len(plan.azimuths_deg), plan.half_length_mm, plan.spacing_mm,
        stiffness_n_per_mm=plan.stiffness_n_per_mm or DEFAULT_STIFFNESS_N_PER_MM,
        compliance_mm_per_n=mount.compliance_mm_per_n,
        from_mm=float(np.linalg.norm(mount.tip_at_rest(robot.last_pose) - start)))
    clock = (lambda: emu.rig.clock_s) if emu is not None else time.perf_counter
    t0, commands0, frames0 = clock(), robot.commands_sent, sensor.stats.frames
    try:
        for r in track_curves(tracker, plan):
            results.append(r)
    finally:
        # The monitor reads while each guarded MOVE is in flight: on the rig (and in real-time
        # emulation) those readings overlap the move; the instantly modelled emulator adds
        # every one to its clock (as many as the host manages), so they are taken out there.
        monitored = 0 if tracker.monitor is None else tracker.monitor.readings
        overlap_s = monitored * emu.rig.timing.read_s if emu is not None and not emu.rig.real_time else 0.0
        session["robot_time"] = {
            "robot_s": clock() - t0 - overlap_s, "clock": "emulator" if emu is not None else "wall",
            "predicted": predicted.as_dict(), "adept_commands": robot.commands_sent - commands0,
            "readings": sensor.stats.frames - frames0, "monitor_readings": monitored,
            "monitor_overlap_s": overlap_s}


def _try_stop(robot: AdeptCobra) -> None:
    try:
        robot.stop()
    except RigError:
        pass


def _curve_records(plan: TrackingPlan, results: list, log_path: Path, interrupted: str | None) -> list[dict]:
    """One record per curve started: the finished ones from their results, an interrupted one
    from the contact log (the tracker returns no result for it)."""
    logged = load_contact_log(log_path) if log_path.exists() else {}
    done = {r.name: r for r in results}
    out = []
    for pl in plan.sampling_planes():
        r = done.get(pl.name)
        if r is None and (interrupted is None or not _started(log_path, pl.name)):
            continue
        curve = r.curve if r is not None else logged.get(pl.name)
        ferr = r.force_errors_n if r is not None else np.zeros(0)
        out.append({
            "name": pl.name,
            "plane_normal": (curve.plane_normal if curve is not None else unit(pl.normal)).tolist(),
            "approach": (curve.approach if curve is not None else unit(pl.approach)).tolist(),
            "points_mm": [] if curve is None else curve.points.tolist(),
            "n_contacts": 0 if curve is None else len(curve),
            "error": error_text(r.error) if r is not None else interrupted,
            "max_force_error_n": float(np.max(np.abs(ferr))) if len(ferr) else None,
            "stop_reason": r.stop_reason if r is not None else "interrupted",
        })
    return out


def _started(log_path: Path, name: str) -> bool:
    """The contact log has the start record of curve ``name``."""
    if not log_path.exists():
        return False
    for line in log_path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:  # a line cut short by the interrupt
            continue
        if rec.get("type") == "curve" and rec.get("name") == name:
            return True
    return False


def _finish(session: dict, plan: TrackingPlan, results: list, out: Path, t0: float, interrupted: str | None) -> None:
    """Write ``curves.csv``, ``session.json`` and ``summary.txt`` from what there is."""
    session["curves"] = _curve_records(plan, results, out / "contacts.jsonl", interrupted)
    session["wall_s"] = time.perf_counter() - t0
    session["complete"] = (interrupted is None and session["stopped_by"] is None
                           and len(results) == len(plan.azimuths_deg) and all(r.complete for r in results))
    with open(out / "curves.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(CSV_HEADER)
        for c in session["curves"]:
            for x in c["points_mm"]:
                w.writerow([c["name"], *map(repr, x), *map(repr, c["plane_normal"]), *map(repr, c["approach"])])
    public = {**session, "curves": [{k: v for k, v in c.items() if k != "stop_reason"} for c in session["curves"]]}
    (out / "session.json").write_text(json.dumps(public, indent=1), encoding="utf-8")
    (out / "summary.txt").write_text("\n".join(summary_lines(session, plan, out)) + "\n", encoding="utf-8")
    if not (out / "contacts.jsonl").exists():
        (out / "contacts.jsonl").touch()


def summary_lines(session: dict, plan: TrackingPlan, out: Path) -> list[str]:
    """What ``rig touch`` prints for a session: curves, contacts, robot seconds, errors."""
    dev = session["devices"]
    where = "the emulators" if dev.get("emulated") else dev.get("adept", {}).get("url", "the devices")
    lines = [f"rig touch on {where}, p = {[round(v, 3) for v in session['reference_point_mm']]} mm, "
             f"{plan.speed_mm_s} mm/s, {plan.stiffness_n_per_mm or DEFAULT_STIFFNESS_N_PER_MM} N/mm"
             + ("" if plan.stiffness_n_per_mm else " (assumed)")]
    for c in session["curves"]:
        ferr = "" if c["max_force_error_n"] is None else f", max force error {c['max_force_error_n']:.3f} N"
        lines.append(f"  {c['name']}: {c['n_contacts']} contacts, stop: {c['stop_reason']}{ferr}"
                     + (f" ({c['error']})" if c["error"] else ""))
    t = session["robot_time"]
    if t is not None:
        p = t["predicted"]
        overlap = (f"; the protective stop's {t['monitor_readings']} readings during moves overlap them"
                   if t.get("monitor_readings") else "")
        lines.append(f"  robot time: {t['robot_s']:.2f} s ({t['clock']} clock{overlap}), {p['total_s']:.2f} s predicted "
                     f"({100 * (t['robot_s'] / p['total_s'] - 1):+.1f} %); {t['adept_commands']} Adept commands, "
                     f"{t['readings']} readings; {session['wall_s']:.2f} s wall")
        lines.append("    the prediction assumes a flat object (its shape is not known to the host) along the "
                     "approach: a curved one's higher lifts and longer arcs, and a normal off the approach, are left out")
    lines.append("  complete" if session["complete"] else
                 f"  incomplete: {len(session['curves'])} of {len(plan.azimuths_deg)} curves started"
                 + (f", stopped by {session['stopped_by']}" if session["stopped_by"] else ""))
    lines.append(f"  session: {out}")
    return lines
