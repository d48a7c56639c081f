"""``rig demo`` and ``rig emulate`` end to end: real drivers, real transports, emulated devices."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.rig.cli import add_cli

KEYS = {"tracked", "raycast", "curves", "max_force_error", "safety_stops", "exact", "agreement"}


def test_add_cli_registers_rig_emulate_and_demo():
    parser = argparse.ArgumentParser()
    add_cli(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["rig", "demo", "--json", "out.json", "--world", "analytic"])
    assert args.json == "out.json" and args.world == "analytic" and callable(args.func)
    args = parser.parse_args(["rig", "emulate", "--barrett", "--duration", "0"])
    assert args.barrett and args.duration == 0 and callable(args.func)


@pytest.mark.parametrize("world", ["analytic", "mesh"])
def test_rig_demo_tracks_three_curves_that_match_the_simulation(world, tmp_path, capsys):
    out_path = tmp_path / "demo.json"
    log = tmp_path / "contacts.jsonl"
    assert main(["rig", "demo", "--world", world, "--json", str(out_path), "--log", str(log)]) == 0
    out = json.loads(out_path.read_text())
    assert KEYS <= set(out)
    for k in ("k1", "k2", "normal"):
        assert k in out["tracked"] and k in out["raycast"]
    assert len(out["curves"]) == 3 and out["safety_stops"] == 0 and out["complete"]
    for c in out["curves"]:
        pts = np.array(c["points_mm"])
        assert pts.shape[1] == 3 and len(pts) >= 40 and c["stop_reason"] == "length"
        # within the controller's force error of the ray-cast / exact section
        assert c["max_distance_to_reference_mm"] <= out["force_error_distance_bound_mm"] + 0.005
    a = out["agreement"]
    assert a["k1_rel"] < 0.03 and a["k2_rel"] < 0.03 and a["normal_angle_deg"] < 0.5
    assert abs(out["tracked"]["k1"] - out["exact"]["k1"]) < 0.03 * abs(out["exact"]["k1"])
    assert out["max_force_error"] < 0.3
    # the contact log holds each curve's record, its contacts (the points the JSON reports)
    # and its end with the same stop reason
    records = [json.loads(line) for line in log.open()]
    for c in out["curves"]:
        mine = [r for r in records if r.get("curve") == c["name"] or r.get("name") == c["name"]]
        assert [r["type"] for r in mine][0] == "curve" and mine[-1] == {**mine[-1], "type": "end", "reason": c["stop_reason"]}
        logged = np.array([r["point_mm"] for r in mine if r["type"] == "contact"])
        pts = np.array(c["points_mm"])
        assert logged.shape == pts.shape
        np.testing.assert_allclose(np.sort(logged, axis=0), np.sort(pts, axis=0), atol=1e-9)
    assert "agreement" in capsys.readouterr().out


def test_rig_emulate_serves_until_its_duration(capsys):
    assert main(["rig", "emulate", "--world", "analytic", "--barrett", "--duration", "0"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["urls"]["adept"].startswith("tcp://127.0.0.1:")
    assert info["urls"]["joystick"].startswith("/dev/") and info["urls"]["barrett"].startswith("/dev/")


def test_ctrl_c_in_rig_demo_says_where_the_contacts_are(tmp_path, capsys, monkeypatch):
    import toolkit.rig.demo as demo

    def interrupted(**kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(demo, "run_demo", interrupted)
    log = tmp_path / "contacts.jsonl"
    assert main(["rig", "demo", "--log", str(log)]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "sent STOP" in err and str(log) in err and "Traceback" not in err


# ----------------------------------------------------------------------------- issue 15 faults


def test_noisy_demo_stops_the_session_after_a_safety_stop_and_names_each_error(tmp_path, capsys):
    """Issue 15: --noise 0.3 crashed on a curve without contacts and tracked on against the
    stopped arm (ERR 30); the error text was only in the contact log."""
    out_path, log = tmp_path / "demo.json", tmp_path / "contacts.jsonl"
    rc = main(["rig", "demo", "--noise", "0.3", "--json", str(out_path), "--log", str(log)])
    cap = capsys.readouterr()
    assert rc == 1 and "Traceback" not in cap.err
    out = json.loads(out_path.read_text())
    reasons = [c["stop_reason"] for c in out["curves"]]
    assert reasons[1] == "saturation" and reasons[2] == "skipped", reasons
    assert "joystick saturated" in out["curves"][1]["error"]
    assert out["curves"][2]["error"] == "not tracked: the session stopped after curve1's saturation"
    assert out["curves"][2]["max_force_error"] is None and out["curves"][2]["points_mm"] == []
    assert not any("device error 30" in (c["error"] or "") for c in out["curves"])
    assert "device error 30" not in log.read_text()
    assert not out["complete"] and out["tracked"] is None
    assert any("the session stopped after curve1" in w for w in out["warnings"])
    assert "curve2: 0 contacts, stop: skipped (not tracked" in cap.out
    assert "tracking incomplete" in cap.err and "warning: the session stopped" in cap.err


def test_a_run_without_contacts_has_no_force_error(tmp_path, capsys):
    """Issue 15: max_force_error was 0.0 in a run with no contacts (and the summary crashed)."""
    out_path = tmp_path / "demo.json"
    rc = main(["rig", "demo", "--noise", "3", "--world", "analytic", "--json", str(out_path),
               "--log", str(tmp_path / "c.jsonl")])  # noise at the rail: saturated before any contact
    assert rc == 1 and "Traceback" not in capsys.readouterr().err
    out = json.loads(out_path.read_text())
    assert [c["n_contacts"] for c in out["curves"]] == [0, 0, 0]
    assert out["max_force_error"] is None and out["force_error_distance_bound_mm"] is None
    assert all(c["max_force_error"] is None and c["force_error_rms"] is None for c in out["curves"])
    assert out["curves"][0]["stop_reason"] == "saturation" and "saturated" in out["curves"][0]["error"]


def test_soft_object_is_tracked_with_matched_gains(tmp_path, capsys):
    """Issue 15: on a 5 N/mm object the curvatures were 33-64 % off and the run said complete."""
    out_path = tmp_path / "demo.json"
    assert main(["rig", "demo", "--stiffness", "5", "--world", "analytic", "--json", str(out_path),
                 "--log", str(tmp_path / "c.jsonl")]) == 0
    out = json.loads(out_path.read_text())
    assert out["complete"] and out["warnings"] == [] and out["gains"]["matched_to_stiffness"]
    assert out["agreement"]["k1_rel"] < 0.05 and out["agreement"]["k2_rel"] < 0.05
    assert all(c["force_error_rms"] < 0.1 and not c["flagged"] for c in out["curves"])


def test_soft_object_with_stiff_object_gains_is_flagged(tmp_path):
    from toolkit.rig.demo import DEPTH_ERROR_FLAG_MM, run_demo
    from toolkit.rig.tracker import TrackerConfig

    out = run_demo(world="analytic", stiffness_n_per_mm=5.0, config=TrackerConfig(), log_path=tmp_path / "c.jsonl")
    assert out["complete"]  # tracked to length: but the force was not held
    assert all(c["flagged"] and c["depth_error_rms_mm"] > DEPTH_ERROR_FLAG_MM for c in out["curves"])
    assert len(out["warnings"]) == 3 and "the force was not held" in out["warnings"][0]


@pytest.mark.parametrize("shape", ["ellipsoid", "torus", "bottle", "pebble", "saddle"])
def test_every_built_in_shape_runs_the_demo(shape, tmp_path):
    """Issue 15: torus and bottle exited with 'projection onto the surface did not converge'."""
    out_path = tmp_path / "demo.json"
    assert main(["rig", "demo", "--shape", shape, "--world", "analytic", "--json", str(out_path),
                 "--log", str(tmp_path / "c.jsonl")]) == 0
    out = json.loads(out_path.read_text())
    assert out["complete"] and out["warnings"] == []
    t, e = out["tracked"], out["exact"]
    scale = max(abs(e["k1"]), abs(e["k2"]))
    assert abs(t["k1"] - e["k1"]) < 0.03 * scale and abs(t["k2"] - e["k2"]) < 0.03 * scale


def test_point_and_approach_options_move_the_reference(tmp_path, capsys):
    out_path = tmp_path / "demo.json"
    assert main(["rig", "demo", "--world", "analytic", "--point", "340", "-5", "100", "--approach", "0", "0", "-1",
                 "--half-length", "6", "--json", str(out_path), "--log", str(tmp_path / "c.jsonl")]) == 0
    out = json.loads(out_path.read_text())
    assert out["reference_mm"][:2] == pytest.approx([340.0, -5.0]) and out["approach"] == [0.0, 0.0, -1.0]
    assert out["complete"]


@pytest.mark.parametrize("argv, message", [
    (["--shape", "toru"], "unknown shape 'toru'; expected one of"),
    (["--point", "600", "0", "100"], "the line through the point [600.0, 0.0, 100.0] mm along the approach"),
    (["--approach", "0", "0", "0"], "approach"),
    (["--noise", "-1"], "the joystick noise must be >= 0 N per axis, got -1.0"),
    (["--stiffness", "0"], "the object stiffness must be > 0 N/mm, got 0.0"),
])
def test_bad_scene_options_are_clear_errors(argv, message, tmp_path, capsys):
    for cmd in (["rig", "demo", "--log", str(tmp_path / "c.jsonl")], ["rig", "emulate", "--duration", "0"]):
        assert main(cmd + argv) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err


@pytest.mark.parametrize("argv, message", [
    (["--spacing", "50"], "spacing_mm must be in (0, half_length_mm = 12], got 50.0"),
    (["--half-length", "0"], "half_length_mm must be > 0, got 0.0"),
])
def test_bad_curve_options_are_refused_before_tracking_or_a_log(argv, message, tmp_path, capsys):
    """--spacing 50 tracked all three curves, then failed on the ray-cast reference naming its
    half, 25.0; a zero half length left an empty contact log."""
    log = tmp_path / "c.jsonl"
    assert main(["rig", "demo", "--log", str(log), *argv]) == 2
    assert capsys.readouterr().err.strip() == f"touchpatch rig demo: error: {message}"
    assert not log.exists()


def test_demo_says_where_its_contact_log_is_and_makes_the_folders(tmp_path, capsys):
    """The demo wrote rig-contacts-<time>.jsonl without saying so; a --json or --log in a
    folder that did not exist was a FileNotFoundError traceback."""
    log, out = tmp_path / "logs" / "c.jsonl", tmp_path / "out" / "demo.json"
    assert main(["rig", "demo", "--log", str(log), "--json", str(out), "--half-length", "5"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert f"  contact log: {log}" in lines and f"  wrote {out}" in lines
    assert log.stat().st_size > 0 and json.loads(out.read_text())["contact_log"] == str(log)


def test_rig_emulate_on_a_port_in_use_is_a_clear_error(capsys):
    """Issue 15: a port in use gave a raw OSError traceback."""
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        assert main(["rig", "emulate", "--world", "analytic", "--port", str(port), "--duration", "0"]) == 2
    err = capsys.readouterr().err
    assert f"touchpatch rig emulate: error: port {port} is in use" in err and "--port 0" in err


def test_rig_emulate_refuses_a_port_out_of_range(capsys):
    assert main(["rig", "emulate", "--world", "analytic", "--port", "99999", "--duration", "0"]) == 2
    assert "--port must be a TCP port 0..65535 (0: any free), got 99999" in capsys.readouterr().err
