"""``touchpatch rig touch``: a plan with [devices] run against the emulators (``--emulate``) into a
session folder; the workspace check before any MOVE; Ctrl-C half way; no temporary folders left."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import toolkit.rig.session as session_mod
from toolkit.cli import main
from toolkit.rig.joystick import JoystickSensor
from toolkit.rig.plan_file import PlanError, read_tracking_plan, write_tracking_plan
from toolkit.rig.session import CSV_HEADER, FILES, SESSION_FORMAT

ROOT = Path(__file__).resolve().parents[1]

PLAN = """
[plan]
reference_mm = [350.0, 0.0, 60.0]   # the top of the built-in ellipsoid placed at (350, 0, 40)
approach = [0.0, 0.0, -1.0]
speed_mm_s = 20.0
stiffness_n_per_mm = 50.0

[curves]
azimuths_deg = [0.0, 60.0, 120.0]
half_length_mm = {half}
spacing_mm = 0.5

[devices]
adept = "tcp://192.168.0.10:7000"
joystick = "/dev/ttyUSB0?baudrate=115200&rtscts=1&xonxoff=0"

[workspace]
min_mm = [300.0, -50.0, {zmin}]
max_mm = [400.0, 50.0, 90.0]

[tracker]
force_n = 1.0

[emulate]
mesh = "builtin:ellipsoid"
"""


def _plan(tmp_path: Path, half: float = 3.0, zmin: float = 30.0, azimuths=None) -> Path:
    text = PLAN.format(half=half, zmin=zmin)
    if azimuths is not None:
        text = text.replace("[0.0, 60.0, 120.0]", str(list(azimuths)))
    path = tmp_path / "plan.toml"
    path.write_text(text)
    return path


@pytest.fixture
def emulators(monkeypatch):
    """The emulator sets the sessions start, kept for inspection after the run."""
    import toolkit.rig.demo as demo

    started = []
    real = demo.start_emulators

    def recording(*a, **kw):
        emu = real(*a, **kw)
        started.append(emu)
        return emu

    monkeypatch.setattr(demo, "start_emulators", recording)
    return started


def test_an_emulated_session_writes_every_file_in_the_session_format(tmp_path, emulators, capsys):
    plan = _plan(tmp_path)
    out = tmp_path / "session"
    assert main(["rig", "touch", str(plan), "--emulate", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
    s = json.loads((out / "session.json").read_text())
    assert s["format"] == SESSION_FORMAT and s["complete"] is True and s["stopped_by"] is None
    assert s["reference_point_mm"] == [350.0, 0.0, 60.0] and s["approach"] == [0.0, 0.0, -1.0]
    assert [c["name"] for c in s["curves"]] == ["curve0", "curve1", "curve2"]
    datetime_ok = re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d+\+00:00", s["started_utc"])
    assert datetime_ok and s["wall_s"] > 0
    assert s["robot_time"]["clock"] == "emulator" and s["robot_time"]["robot_s"] > 0
    assert s["robot_time"]["adept_commands"] > 100 and s["robot_time"]["readings"] > 100
    assert s["devices"]["emulated"] is True
    assert s["devices"]["adept"]["hello"].endswith("OK TOUCHPATCH-VPLUS 2")
    assert s["devices"]["adept"]["status"] == "IDLE 0" and s["devices"]["adept"]["url"] == emulators[0].adept.url
    assert s["devices"]["joystick"]["tare_n"] == [0.0, 0.0]
    for c in s["curves"]:
        assert set(c) == {"name", "plane_normal", "approach", "points_mm", "n_contacts", "error", "max_force_error_n"}
        assert c["n_contacts"] == len(c["points_mm"]) >= 10 and c["error"] is None
        assert 0 < c["max_force_error_n"] < 0.3
        pts = np.array(c["points_mm"])
        # in its plane, to the emulator's 0.1 um poses
        assert np.allclose((pts - [350.0, 0.0, 60.0]) @ c["plane_normal"], 0.0, atol=1e-3)
        assert abs(np.linalg.norm(c["plane_normal"]) - 1) < 1e-12 and abs(np.linalg.norm(c["approach"]) - 1) < 1e-12
    # the CSV and the JSON agree, row for row
    rows = list(csv.reader((out / "curves.csv").open()))
    assert tuple(rows[0]) == CSV_HEADER
    for c in s["curves"]:
        mine = [r for r in rows[1:] if r[0] == c["name"]]
        assert np.array([[float(v) for v in r[1:4]] for r in mine]).tolist() == c["points_mm"]
        assert all([float(v) for v in r[4:7]] == c["plane_normal"] for r in mine)
        assert all([float(v) for v in r[7:10]] == c["approach"] for r in mine)
    assert len(rows) - 1 == sum(c["n_contacts"] for c in s["curves"])
    # the plan as run reads back equal; the contact log is the tracker's
    assert read_tracking_plan(out / "plan.toml") == read_tracking_plan(plan)
    log = [json.loads(line) for line in (out / "contacts.jsonl").open()]
    assert sum(r["type"] == "contact" for r in log) == len(rows) - 1
    # the session's curves are data curves: they give the ellipsoid's curvature at its top
    from toolkit.curves import DataCurve
    from toolkit.estimate import estimate_curvature

    est = estimate_curvature([DataCurve(np.array(c["points_mm"]), c["plane_normal"], c["approach"], name=c["name"])
                              for c in s["curves"]], np.array(s["reference_point_mm"]))
    exact = (-20.0 / 40.0**2, -20.0 / 30.0**2)  # semi-axes 40, 30, 20 mm: k = -c / a^2 (convex negative)
    assert abs(est.k1 / exact[0] - 1) < 0.05 and abs(est.k2 / exact[1] - 1) < 0.05
    # the summary is what was printed
    printed = capsys.readouterr().out
    assert (out / "summary.txt").read_text() == printed
    assert "curve0:" in printed and "robot time" in printed and "complete" in printed


def test_the_wire_log_holds_every_command_and_reply_with_timestamps(tmp_path, emulators):
    out = tmp_path / "s"
    assert main(["rig", "touch", str(_plan(tmp_path, half=1.0, azimuths=[0.0])), "--emulate", "--out", str(out)]) == 0
    lines = (out / "wire.log").read_text().splitlines()
    stamp = r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{6}\+00:00"
    assert all(re.match(stamp + r" touchpatch\.rig\.(adept|joystick) ", line) for line in lines)
    adept = [line.split(" ", 2)[2] for line in lines if " touchpatch.rig.adept " in line]
    assert adept[1:3] == [r"> 1 HELLO\r\n", r"< 1 OK TOUCHPATCH-VPLUS 2\r\n"]
    assert r"> 2 WATCHDOG 1000.0000\r\n" in adept and any(re.fullmatch(r"> \d+ STATUS\\r\\n", a) for a in adept)
    moves = [a for a in adept if re.match(r"> \d+ MOVE ", a)]
    assert len(moves) == emulators[0].adept.moves  # every MOVE the emulator served
    joystick = [line for line in lines if " touchpatch.rig.joystick " in line]
    assert sum(r"> R\r\n" in line for line in joystick) == emulators[0].joystick.requests
    assert any(re.search(r"< \$JS,\d+,\d+,\d+\*[0-9A-F]{2}", line) for line in joystick)


def test_a_point_outside_the_workspace_box_is_refused_before_any_move(tmp_path, emulators, capsys):
    # the deepest approach of every curve goes 4 mm below p (z = 60): a box floor at z = 57 refuses it
    out = tmp_path / "s"
    assert main(["rig", "touch", str(_plan(tmp_path, zmin=57.0)), "--emulate", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert ("curve0 deepest approach at [350.0, 0.0, 56.0] mm is outside the [workspace] box "
            "[300.0, -50.0, 57.0] .. [400.0, 50.0, 90.0] mm") in err
    assert str(tmp_path / "plan.toml") in err and "Traceback" not in err
    assert emulators == [] and not out.exists()  # nothing started, nothing moved, nothing written


def test_the_deepest_approach_checked_is_the_one_the_tracker_makes(tmp_path):
    # max_approach_mm of 4.02 mm in 0.05 mm steps: the approach reads and stops 81 steps in
    # (4.05 mm), the point the plan check must refuse or accept, not 4.02 mm in
    from toolkit.rig.tracker import TrackerConfig

    plan = read_tracking_plan(_plan(tmp_path))
    config = TrackerConfig(max_approach_mm=4.02, approach_step_mm=0.05)
    assert config.approach_steps == 81
    points = dict(((c, what), q) for c, what, q in session_mod.plan_points(plan, config))
    start, deepest = points["curve0", "approach start"], points["curve0", "deepest approach"]
    assert np.linalg.norm(deepest - start) == pytest.approx(81 * 0.05, abs=1e-9)


def test_a_point_beyond_the_arm_is_refused_naming_it(tmp_path, emulators):
    plan = read_tracking_plan(_plan(tmp_path))
    from dataclasses import replace

    far = replace(plan, reference_mm=(598.0, 0.0, 60.0), workspace_min_mm=(0.0, -700.0, 0.0),
                  workspace_max_mm=(700.0, 700.0, 300.0))
    with pytest.raises(PlanError, match=r"curve0 end \+3 mm at \[601.0, 0.0, 60.0\] mm is beyond the arm: "
                                        r"flange radius 601.00 mm outside \[160.0, 600.0\] mm"):
        session_mod.run_session(far, tmp_path / "s", emulate=True)
    assert emulators == []


def test_real_devices_need_the_devices_table_and_a_workspace(tmp_path, capsys):
    text = PLAN.format(half=3.0, zmin=30.0)
    bare = tmp_path / "bare.toml"
    bare.write_text(text.split("[devices]")[0] + "[emulate]\nmesh = \"builtin:ellipsoid\"\n")
    assert main(["rig", "touch", str(bare), "--out", str(tmp_path / "s")]) == 2
    assert "needs a [workspace] box" in capsys.readouterr().err
    no_dev = tmp_path / "nodev.toml"
    no_dev.write_text(text.replace('adept = "tcp://192.168.0.10:7000"\n', ""))
    assert main(["rig", "touch", str(no_dev)]) == 2
    assert "missing required key devices.adept" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("rtscts=1", "rtscts=maybe"))
    assert main(["rig", "touch", str(bad)]) == 2
    assert "devices.joystick must be a serial device URL" in capsys.readouterr().err


def test_an_unreachable_controller_is_a_clear_error_with_the_session_record(tmp_path, capsys):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    plan = _plan(tmp_path)
    plan.write_text(plan.read_text().replace("tcp://192.168.0.10:7000", f"tcp://127.0.0.1:{port}?connect_timeout=0.2"))
    out = tmp_path / "s"
    assert main(["rig", "touch", str(plan), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "device check failed: ConnectionLost" in err and "cannot connect" in err and str(out) in err
    s = json.loads((out / "session.json").read_text())
    assert s["complete"] is False and s["stopped_by"].startswith("ConnectionLost") and s["curves"] == []


def test_ctrl_c_half_way_stops_the_arm_and_keeps_the_partial_session(tmp_path, emulators, monkeypatch, capsys):
    from toolkit.rig.tracker import ContactLog

    contacts = {"curve1": 0}
    real_write, real_read = ContactLog.write, JoystickSensor.read

    def write(self, record):
        real_write(self, record)
        if record.get("curve") == "curve1" and record["type"] == "contact":
            contacts["curve1"] += 1

    def read(self):  # Ctrl-C in the middle of the second curve, after its 5th contact (Python
        # delivers it to the main thread only, never to the force monitor's)
        if contacts["curve1"] >= 5 and threading.current_thread() is threading.main_thread():
            raise KeyboardInterrupt
        return real_read(self)

    monkeypatch.setattr(ContactLog, "write", write)
    monkeypatch.setattr(JoystickSensor, "read", read)
    out = tmp_path / "s"
    assert main(["rig", "touch", str(_plan(tmp_path)), "--emulate", "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "interrupted by Ctrl-C" in err[0] and str(out) in err[0]
    # it says how to go on (a session folder is never continued; the real controller stays STOPPED)
    assert err[0].endswith(f"the session so far is in {out}; a new session needs a new --out")
    emu = emulators[0]
    assert emu.adept.state == "STOPPED" and emu.adept.received[-1].endswith(" STOP")
    s = json.loads((out / "session.json").read_text())
    assert s["complete"] is False and s["stopped_by"] == "ctrl-c"
    assert [c["name"] for c in s["curves"]] == ["curve0", "curve1"]
    assert s["curves"][0]["error"] is None and s["curves"][0]["n_contacts"] >= 10
    assert s["curves"][1]["error"].startswith("KeyboardInterrupt") and s["curves"][1]["n_contacts"] == 5
    rows = list(csv.reader((out / "curves.csv").open()))[1:]
    assert len(rows) == s["curves"][0]["n_contacts"] + s["curves"][1]["n_contacts"]
    adept = [line.split(" ", 2)[2] for line in (out / "wire.log").read_text().splitlines() if ".adept " in line]
    stop = re.fullmatch(r"> (\d+) STOP\\r\\n", adept[-3])  # protocol v2: STOP replies with the pose
    assert stop and re.fullmatch(rf"< {stop.group(1)} OK [-0-9. ]+\\r\\n", adept[-2])
    assert adept[-1] == "close"  # the STOP and its reply, then nothing but the close


def test_sigint_to_a_running_session_exits_130_with_the_data(tmp_path):
    """A stranger's Ctrl-C: SIGINT to the command, run from another folder, in real time."""
    plan = _plan(tmp_path, half=4.0)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "toolkit.cli", "rig", "touch", str(plan), "--emulate",
                             "--real-time"], cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 60
        wire = None
        while time.monotonic() < deadline:
            found = list((tmp_path / "reports" / "sessions").glob("*-touch/contacts.jsonl"))
            if found and found[0].read_text().count('"type": "contact"') >= 3:  # tracking curve0
                wire = found[0].parent / "wire.log"
                break
            time.sleep(0.1)
        assert wire is not None, "the session did not start moving"
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert stderr.strip().count("\n") == 0 and "interrupted by Ctrl-C" in stderr and "Traceback" not in stderr
    out = wire.parent
    assert re.fullmatch(r"\d{8}-\d{6}Z-touch", out.name) and str(out) in stderr
    s = json.loads((out / "session.json").read_text())
    assert s["complete"] is False and s["stopped_by"] == "ctrl-c" and s["curves"][0]["n_contacts"] > 0
    assert re.search(r"> \d+ STOP", wire.read_text())


def test_a_second_session_in_the_same_second_gets_its_own_folder(tmp_path, monkeypatch):
    import toolkit.execution.tasks as tasks
    from toolkit.rig.session import default_session_dir

    monkeypatch.setattr(tasks, "folder_stamp", lambda: "20261217-004500Z")
    monkeypatch.chdir(tmp_path)
    first = default_session_dir()
    assert first == tmp_path / "reports" / "sessions" / "20261217-004500Z-touch"
    first.mkdir(parents=True)
    assert default_session_dir() == first.with_name("20261217-004500Z-1-touch")


def test_tracker_settings_and_devices_round_trip_and_are_checked(tmp_path):
    plan = read_tracking_plan(_plan(tmp_path))
    assert plan.adept_url == "tcp://192.168.0.10:7000" and plan.joystick_url.endswith("rtscts=1&xonxoff=0")
    assert plan.workspace_min_mm == (300.0, -50.0, 30.0) and plan.tracker == {"force_n": 1.0}
    write_tracking_plan(plan, tmp_path / "again.toml")
    assert read_tracking_plan(tmp_path / "again.toml") == plan
    text = (tmp_path / "plan.toml").read_text()
    for bad, message in [("force_n = 1.0", "unknown key tracker.force"),
                         ("lost_steps = 2.5", "tracker.lost_steps must be an integer"),
                         ("force_n = 9.0", "force_limit_n")]:
        p = tmp_path / "bad.toml"
        p.write_text(text.replace("force_n = 1.0", bad.replace("force_n = 1.0", "force = 1.0")))
        with pytest.raises(PlanError, match=message):
            read_tracking_plan(p)


# ----------------------------------------------------------------------------- temporary folders


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    assert tempfile.gettempdir() == str(d)
    return d


def test_a_demo_run_leaves_nothing_in_the_temporary_folder(private_tmp):
    from toolkit.rig.demo import run_demo

    out = run_demo(world="analytic", half_length_mm=2.0)
    assert out["complete"] and out["contact_log"] is None
    assert list(private_tmp.iterdir()) == []


def test_a_plan_run_leaves_nothing_in_the_temporary_folder_also_on_ctrl_c(private_tmp, tmp_path, monkeypatch):
    from toolkit.rig.plan_file import execute_plan

    plan = read_tracking_plan(_plan(tmp_path, half=2.0))
    assert execute_plan(plan)["contact_log"] is None
    monkeypatch.setattr(JoystickSensor, "read", lambda self: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(KeyboardInterrupt):
        execute_plan(plan)
    assert list(private_tmp.iterdir()) == []


def test_a_device_fault_mid_curve_ends_the_session_there_with_its_error(tmp_path, emulators, monkeypatch):
    # The tracker retracts and STOPs on a sensor fault; the later curves are not tracked against
    # the stopped arm (they would all fail with ERR 30), and the session says what stopped it.
    from toolkit.rig.errors import RigTimeout

    real_read, reads = JoystickSensor.read, {"n": 0}

    def read(self):
        reads["n"] += 1
        if reads["n"] > 80:
            raise RigTimeout("/dev/pts/9: no joystick frame within 0.5 s")
        return real_read(self)

    monkeypatch.setattr(JoystickSensor, "read", read)
    out = tmp_path / "s"
    assert main(["rig", "touch", str(_plan(tmp_path)), "--emulate", "--out", str(out)]) == 1
    s = json.loads((out / "session.json").read_text())
    assert s["complete"] is False and s["stopped_by"] == "RigTimeout: /dev/pts/9: no joystick frame within 0.5 s"
    assert [c["name"] for c in s["curves"]] == ["curve0"] and s["curves"][0]["error"] == s["stopped_by"]
    assert emulators[0].adept.state == "STOPPED"
    adept = [line.split(" ", 2)[2] for line in (out / "wire.log").read_text().splitlines() if ".adept " in line]
    # the monitor may STOP the arm before the step's MOVE reaches it (its first reading failed):
    # that MOVE's ERR 30 is followed by the RESET before the retraction, and nothing else is refused
    refused = [i for i, a in enumerate(adept) if " ERR 30 " in a]
    assert len(refused) <= 1 and all(re.fullmatch(r"> \d+ RESET\\r\\n", adept[i + 1]) for i in refused)


def test_a_bh8_in_the_devices_is_opened_and_its_positions_recorded(tmp_path, emulators):
    plan = _plan(tmp_path, half=1.0, azimuths=[0.0])
    plan.write_text(plan.read_text().replace("[workspace]", 'barrett = "/dev/ttyUSB1?baudrate=9600"\n\n[workspace]'))
    out = tmp_path / "s"
    assert main(["rig", "touch", str(plan), "--emulate", "--out", str(out)]) == 0
    s = json.loads((out / "session.json").read_text())
    assert s["devices"]["barrett"] == {"url": emulators[0].barrett.url, "positions": {"1": 0, "2": 0, "3": 0, "S": 0}}
    assert " touchpatch.rig.barrett > " in (out / "wire.log").read_text()


def test_the_tare_uses_the_drivers_method_when_there_is_one():
    from toolkit.rig.session import tare_joystick

    class Tared:
        def tare(self, samples: int = 20):
            self.samples = samples
            return (0.02, -0.01)

    sensor = Tared()
    offset, how = tare_joystick(sensor)
    assert offset.tolist() == [0.02, -0.01] and sensor.samples == 20 and how == "JoystickSensor.tare(20)"


@pytest.mark.parametrize("reset", [False, True])
def test_a_stopped_controller_is_refused_unless_reset(tmp_path, monkeypatch, capsys, reset):
    import toolkit.rig.demo as demo

    real = demo.start_emulators
    started = []

    def stopped(*a, **kw):
        emu = real(*a, **kw)
        emu.adept.state = "STOPPED"  # left so by an earlier session's Ctrl-C
        started.append(emu)
        return emu

    monkeypatch.setattr(demo, "start_emulators", stopped)
    out = tmp_path / "s"
    args = ["rig", "touch", str(_plan(tmp_path, half=1.0, azimuths=[0.0])), "--emulate", "--out", str(out)]
    rc = main(args + (["--reset"] if reset else []))
    if reset:
        assert rc == 0 and json.loads((out / "session.json").read_text())["complete"]
        assert any(line.endswith(" RESET") for line in started[0].adept.received)
    else:
        assert rc == 1 and started[0].adept.moves == 0
        assert "the controller is STOPPED (code 0) before the session (rerun with --reset" in capsys.readouterr().err


def test_the_documented_example_plan_passes_the_workspace_check():
    from toolkit.rig.adept import Workspace
    from toolkit.rig.joystick import SensorMount
    from toolkit.rig.session import check_workspace

    plan = read_tracking_plan(ROOT / "docs" / "touch-plan.toml")
    check_workspace(plan, plan.tracker_config(), SensorMount(), Workspace())
    assert plan.joystick_url.startswith("/dev/ttyUSB0?") and plan.emulate_mesh == "builtin:ellipsoid"


def test_a_plan_of_fewer_curves_than_fit_needs_says_so_before_touching(tmp_path, capsys):
    """A two-curve plan ran to a 'complete' session that touchpatch fit then refused."""
    from toolkit.recorded import MIN_CURVES

    assert MIN_CURVES == 3
    plan = _plan(tmp_path, azimuths=(0.0, 90.0))
    assert main(["rig", "touch", str(plan), "--emulate", "--out", str(tmp_path / "s")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0] == (f"touchpatch rig touch: note: {plan} has 2 curve(s) (curves.azimuths_deg); "
                      f"touchpatch fit needs at least {MIN_CURVES} to estimate")


def test_a_bad_emulated_object_is_named_and_leaves_no_session_folder(tmp_path, capsys):
    """It left a session folder (plan.toml, wire.log, session.json) and did not name the key."""
    plan = tmp_path / "plan.toml"
    plan.write_text(_plan(tmp_path).read_text().replace('"builtin:ellipsoid"', '"builtin:elipsoid"'))
    assert '"builtin:elipsoid"' in plan.read_text()
    out = tmp_path / "s"
    assert main(["rig", "touch", str(plan), "--emulate", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"touchpatch rig touch: error: {plan}: [emulate] mesh = 'builtin:elipsoid': unknown built-in mesh 'elipsoid'; "
        "expected one of ['ellipsoid', 'torus', 'bottle', 'pebble', 'saddle']")
    assert not out.exists()


def test_errors_read_like_every_other_command_s(tmp_path, capsys):
    """rig touch and rig demo --plan printed "touchpatch rig touch: FILE: ..." without the
    "error:" every other command's one-line error has."""
    plan = tmp_path / "plan.toml"
    plan.write_text(_plan(tmp_path).read_text().replace("speed_mm_s", "sped_mm_s", 1))
    for cmd in (["rig", "touch", str(plan), "--emulate", "--out", str(tmp_path / "s")], ["rig", "demo", "--plan", str(plan)]):
        assert main(cmd) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"touchpatch rig {cmd[1]}: error: {plan}: unknown key plan.sped_mm_s"), err
    assert main(["rig", "touch", str(plan), "--real-time"]) == 2
    assert capsys.readouterr().err.strip() == "touchpatch rig touch: error: --real-time needs --emulate"
