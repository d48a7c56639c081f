"""``touchpatch rig ...`` subcommands: ``rig emulate``, ``rig demo`` (also ``--plan PLAN.toml``) and
``rig touch PLAN.toml`` (a session on the devices, or ``--emulate``).

Wire into the main parser with ``toolkit.rig.cli.add_cli(subparsers)``; each registered
parser sets ``func`` (``args.func(args) -> int``).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path

from ..cli import json_file_option
from ..execution.store import folder_stamp


def add_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``rig`` with its ``emulate``, ``demo`` and ``touch`` subcommands on ``subparsers``."""
    rig = subparsers.add_parser("rig", help="physical rig: device emulators and the end-to-end demo")
    sub = rig.add_subparsers(dest="rig_command", required=True)

    emu = sub.add_parser("emulate", help="serve emulated Adept (TCP) and joystick (pty) devices on a built-in shape")
    _scene_args(emu)
    emu.add_argument("--port", type=int, default=0, help="loopback TCP port of the Adept emulator (default 0: any free)")
    emu.add_argument("--barrett", action="store_true", help="also emulate a Barrett BH8 hand on a second pty")
    emu.add_argument("--duration", type=float, default=None,
                     help="serve this many seconds, then exit (default: until Ctrl-C)")
    emu.set_defaults(func=_emulate)

    demo = sub.add_parser("demo", help="track three curves on emulated devices and compare with simulation")
    _scene_args(demo)
    demo.add_argument("--half-length", type=float, default=12.0, help="half curve length, mm (default 12)")
    demo.add_argument("--spacing", type=float, default=0.5, help="control step along the curve, mm (default 0.5)")
    demo.add_argument("--log", default=None,
                      help="contact log (JSON lines), default reports/rig-contacts-<time>.jsonl under the current directory")
    demo.add_argument("--json", type=json_file_option, default=None, metavar="OUT.json", help="write the full result here")
    demo.add_argument("--real-time", action="store_true",
                      help="the emulators take every MOVE's and reading's modelled duration in wall time")
    demo.add_argument("--plan", default=None, metavar="PLAN.toml",
                      help="execute this tracking plan (docs/rig.md) on the emulators instead of the demo's "
                           "three curves; its object, reference, speed and stiffness replace the scene options")
    demo.add_argument("--dynamics", action="store_true",
                      help="emulate contact dynamics (joystick lag, damping, friction; docs/rig.md), as the "
                           "planner's data quality was measured")
    demo.set_defaults(func=_demo, scene_defaults={k: demo.get_default(k) for k in PLAN_REPLACES})

    touch = sub.add_parser("touch", help="run a tracking plan on the rig's devices ([devices]) into a session folder")
    touch.add_argument("plan", metavar="PLAN.toml", help="tracking plan with [devices] and [workspace] (docs/rig.md)")
    touch.add_argument("--out", default=None, metavar="DIR",
                       help="session folder (default ./reports/sessions/<UTC time>-touch); must be new or empty")
    touch.add_argument("--emulate", action="store_true",
                       help="run the same plan against the emulators on its [emulate] object")
    touch.add_argument("--real-time", action="store_true",
                       help="with --emulate: every MOVE and reading takes its modelled duration in wall time")
    touch.add_argument("--reset", action="store_true",
                       help="clear a STOPPED controller (RESET) after the STATUS check instead of refusing")
    touch.set_defaults(func=_touch)
    return rig


PLAN_REPLACES = ("shape", "world", "stiffness", "half_length", "spacing", "point", "approach")
"""``rig demo`` options that a tracking plan's own settings replace (refused with ``--plan``)."""


def _scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--shape", default="ellipsoid", help="built-in shape (default ellipsoid)")
    p.add_argument("--world", choices=("mesh", "analytic"), default="mesh",
                   help="emulate contact on the built-in triangle mesh (default) or the exact surface")
    p.add_argument("--stiffness", type=float, default=50.0, help="object contact stiffness, N/mm (default 50)")
    p.add_argument("--noise", type=float, default=0.0, help="joystick force noise per axis, N (default 0)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--point", type=float, nargs=3, metavar=("X", "Y", "Z"), default=None,
                   help="a point near the surface, robot base frame, mm: p is where the line through it along "
                        "the approach meets the surface (default: per shape, docs/rig.md)")
    p.add_argument("--approach", type=float, nargs=3, metavar=("AX", "AY", "AZ"), default=None,
                   help="pressing direction (default: per shape; 0 0 -1, the bottle -1 0 0)")


def _emulate(args: argparse.Namespace) -> int:
    import errno

    from .demo import make_scene, start_emulators

    try:
        scene = make_scene(args.shape, args.world, point_mm=args.point, approach=args.approach)
    except ValueError as exc:
        print(f"touchpatch rig emulate: error: {exc}", file=sys.stderr)
        return 2
    if not 0 <= args.port <= 65535:
        print(f"touchpatch rig emulate: error: --port must be a TCP port 0..65535 (0: any free), got {args.port}",
              file=sys.stderr)
        return 2
    stop = threading.Event()
    try:
        emu = start_emulators(scene.world, port=args.port, stiffness_n_per_mm=args.stiffness,
                              noise_n=args.noise, seed=args.seed, barrett=args.barrett)
    except ValueError as exc:
        print(f"touchpatch rig emulate: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        why = (f"port {args.port} is in use (another emulator or program listens there); pick another "
               "with --port, or --port 0 for any free one" if exc.errno == errno.EADDRINUSE else
               f"cannot serve on port {args.port}: {exc}")
        print(f"touchpatch rig emulate: error: {why}", file=sys.stderr)
        return 2
    with emu:
        print(json.dumps({"urls": emu.urls, "shape": args.shape, "world": args.world,
                          "reference_mm": scene.reference.tolist(), "approach": scene.approach.tolist()}),
              flush=True)
        try:
            stop.wait(args.duration)
        except KeyboardInterrupt:
            pass
    return 0


def _default_log() -> str:
    """A new contact log name, ``reports/rig-contacts-<UTC time>.jsonl`` under the current directory."""
    return str(Path("reports") / f"rig-contacts-{folder_stamp()}.jsonl")


def print_time(t: dict) -> None:
    """Print a run's robot time (modelled against predicted, by phase) and host time."""
    p = t["predicted"]
    mode = "real time" if t["real_time"] else "instant"
    print(f"  robot time ({mode} emulation): {t['robot_s']:.2f} s modelled, {p['total_s']:.2f} s predicted "
          f"({100 * t['predicted_error']:+.1f} %); {t['moves']} MOVEs (predicted {p['moves']}), "
          f"{t['readings']} readings (predicted {p['readings']})")
    from .timing import PHASES

    print("    predicted by phase: " + ", ".join(f"{k} {p[k + '_s']:.2f} s" for k in PHASES))
    print(f"  host time: {t['host_cpu_s']:.2f} s CPU (tracker thread; {t['process_cpu_s']:.2f} s whole process), "
          f"{t['wall_s']:.2f} s wall")


def _demo(args: argparse.Namespace) -> int:
    from .dynamics import ContactDynamics

    dynamics = ContactDynamics() if args.dynamics else None
    log = args.log or _default_log()
    try:
        for path in (log, args.json):
            if path:
                Path(path).parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        print(f"touchpatch rig demo: error: cannot make the folder of {err.filename}: {err.strerror}", file=sys.stderr)
        return 2
    try:
        return _run_plan(args, dynamics, log) if args.plan is not None else _run_demo(args, dynamics, log)
    except KeyboardInterrupt:  # the tracker has sent the arm STOP and closed the log's record
        print(f"touchpatch rig demo: interrupted; the pin was backed off the surface and the arm sent STOP, "
              f"the contacts so far are in {log}",
              file=sys.stderr)
        return 130


def _run_demo(args: argparse.Namespace, dynamics, log: str) -> int:
    """``rig demo``: three curves on the emulated built-in shape."""
    from .demo import run_demo

    try:
        out = run_demo(shape=args.shape, world=args.world, half_length_mm=args.half_length,
                       spacing_mm=args.spacing, noise_n=args.noise, stiffness_n_per_mm=args.stiffness,
                       seed=args.seed, log_path=log, real_time=args.real_time, dynamics=dynamics,
                       point_mm=args.point, approach=args.approach)
    except ValueError as exc:  # a bad shape, point, approach, stiffness, ...
        print(f"touchpatch rig demo: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=1)
    t, r, e = out["tracked"], out["raycast"], out["exact"]
    print(f"rig demo on {out['shape']} ({out['world']} world), p = {[round(v, 3) for v in out['reference_mm']]} mm")
    for c in out["curves"]:
        d = c["max_distance_to_reference_mm"]
        print(f"  {c['name']}: {c['n_contacts']} contacts, stop: {c['stop_reason']}"
              + ("" if d is None else f", max distance to {out['reference_kind']}: {d:.4f} mm")
              + ("" if c["force_error_rms"] is None else f", force error {c['force_error_rms']:.3f} N RMS")
              + ("" if c["error"] is None else f" ({c['error']})"))
    print_time(out["time"])
    print(f"    and {out['estimate_cpu_s']:.3f} s CPU for the curvature estimate")
    for w in out["warnings"]:
        print(f"  warning: {w}", file=sys.stderr)
    if t is None:
        print(f"  tracking incomplete: no estimate; contact log {out['contact_log']}", file=sys.stderr)
        return 1
    print(f"  tracked: k1 = {t['k1']:.6f}, k2 = {t['k2']:.6f} 1/mm")
    print(f"  {out['reference_kind']}: k1 = {r['k1']:.6f}, k2 = {r['k2']:.6f} 1/mm")
    print(f"  exact:   k1 = {e['k1']:.6f}, k2 = {e['k2']:.6f} 1/mm")
    a = out["agreement"]
    print(f"  agreement: k1 {100 * a['k1_rel']:.2f} %, k2 {100 * a['k2_rel']:.2f} %, "
          f"normal {a['normal_angle_deg']:.4f} deg; max force error {out['max_force_error']:.3f} N; "
          f"safety stops {out['safety_stops']}")
    print(f"  contact log: {out['contact_log']}")
    if args.json:
        print(f"  wrote {args.json}")
    return 1 if out["warnings"] else 0


def _run_plan(args: argparse.Namespace, dynamics, log: str) -> int:
    """``rig demo --plan``: the plan file on the emulators, with ``dynamics`` (a
    :class:`~toolkit.rig.dynamics.ContactDynamics` or None) and the contact log ``log``."""
    from .plan_file import PlanError, execute_plan, read_tracking_plan

    given = [k for k, v in args.scene_defaults.items() if getattr(args, k) != v]
    if given:
        print("touchpatch rig demo: error: --plan sets the object and the tracking itself; drop "
              + ", ".join("--" + k.replace("_", "-") for k in given), file=sys.stderr)
        return 2
    try:
        plan = read_tracking_plan(args.plan)
        out = execute_plan(plan, real_time=args.real_time, log_path=log, dynamics=dynamics,
                           base_dir=Path(args.plan).parent,
                           noise_n=args.noise, seed=args.seed)
    except (PlanError, ValueError, OSError) as exc:
        print(f"touchpatch rig demo: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=1)
    print(f"rig plan {args.plan} ({plan.strategy}) on {plan.emulate_mesh}, "
          f"p = {[round(v, 3) for v in out['reference_mm']]} mm, {plan.speed_mm_s} mm/s, "
          f"{out['stiffness_n_per_mm']} N/mm{' (assumed)' if out['stiffness_assumed'] else ''}")
    for c in out.get("curves", []):
        print(f"  {c['name']}: {c['n_contacts']} contacts, stop: {c['stop_reason']}"
              + (f" ({c['error']})" if c["error"] else ""))
    if "grid" in out:
        g = out["grid"]
        print(f"  grid: {g['n_contacts']} of {g['n_probes']} probes, stop: {g['stop_reason']}"
              + (f" ({g['error']})" if g["error"] else ""))
    print_time(out["time"])
    e = out.get("estimate")
    if e is not None:
        print(f"  tracked estimate: k1 = {e['k1']:.6f} +- {e['k1_std']:.6f}, k2 = {e['k2']:.6f} +- {e['k2_std']:.6f} 1/mm"
              + ("" if e["exact"] is None else
                 f"; exact {e['exact']['k1']:.6f}, {e['exact']['k2']:.6f}: relative error {100 * e['rel_error']:.2f} %"))
    if plan.predicted:
        print("  planner predicted: " + ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                                                  for k, v in plan.predicted.items()))
        print(f"    the planner's robot_s starts the arm at the first approach start; this run's starts it at "
              f"the emulator's home pose, {out['start_distance_mm']:.1f} mm from there (that move is in the "
              f"run's transit)")
    print(f"  contact log: {out['contact_log']}")
    if args.json:
        print(f"  wrote {args.json}")
    if not out["complete"]:
        print("  plan incomplete (see the stop reasons)", file=sys.stderr)
        return 1
    return 0


def _touch(args: argparse.Namespace) -> int:
    """``rig touch``: the plan on its devices (or the emulators) into a session folder."""
    from ..recorded import MIN_CURVES
    from .errors import RigError
    from .plan_file import PlanError, read_tracking_plan
    from .session import default_session_dir, run_session, summary_lines

    out = Path(args.out) if args.out else default_session_dir()
    if args.real_time and not args.emulate:
        print("touchpatch rig touch: error: --real-time needs --emulate", file=sys.stderr)
        return 2
    try:
        plan = read_tracking_plan(args.plan)
        if plan.strategy == "curves" and len(plan.azimuths_deg) < MIN_CURVES:
            print(f"touchpatch rig touch: note: {args.plan} has {len(plan.azimuths_deg)} curve(s) (curves.azimuths_deg); "
                  f"touchpatch fit needs at least {MIN_CURVES} to estimate", file=sys.stderr)
        session = run_session(plan, out, emulate=args.emulate, base_dir=Path(args.plan).parent,
                              real_time=args.real_time, reset=args.reset, plan_name=args.plan)
    except KeyboardInterrupt:
        again = "a new session needs a new --out" + ("" if args.emulate else " and --reset (the controller is STOPPED)")
        print(f"touchpatch rig touch: interrupted by Ctrl-C; the pin was backed off the surface and the arm sent STOP, "
              f"the session so far is in {out}; {again}",
              file=sys.stderr)
        return 130
    except (PlanError, ValueError, OSError) as exc:
        print(f"touchpatch rig touch: error: {exc}", file=sys.stderr)
        return 2
    except RigError as exc:
        where = f"; the session record is in {out}" if (out / "session.json").exists() else ""
        print(f"touchpatch rig touch: error: device check failed: {type(exc).__name__}: {exc}{where}", file=sys.stderr)
        return 1
    print("\n".join(summary_lines(session, plan, out)))
    if not session["complete"]:
        print("  session incomplete (see the stop reasons)", file=sys.stderr)
        return 1
    return 0
