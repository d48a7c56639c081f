"""Recorded curves (toolkit.recorded) and ``touchpatch fit`` (toolkit.fit) on exact ellipsoid sections."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from toolkit import analytic
from toolkit.cli import main
from toolkit.fit import fit_recorded, recorded_result, summary as fit_summary
from toolkit.mesh import builtin_mesh
from toolkit.recorded import MIN_CURVE_POINTS, RecordedDataError, meeting_point, read_recorded, write_curves_csv
from toolkit.scene import patch_summary
from toolkit.truth import exact_truth

SURFACE = analytic.Ellipsoid(30.0, 40.0, 50.0)
P = np.array([8.0, 5.0, 50.0 * np.sqrt(1.0 - (8.0 / 30.0) ** 2 - (5.0 / 40.0) ** 2)])
EXACT = analytic.exact_curvature(SURFACE, P[None])
APPROACH = -EXACT.normal[0]
#: Exact sections, 41 points over +-10 mm, planes 60 deg apart, tilted 0/10/-10 deg: the
#: estimate is within this fraction of the exact principal curvatures (measured: 3e-7 at p,
#: 7e-6 at the meeting point of 40-point curves, 0.0013 mm from p).
EXACT_RTOL = 1e-5
#: Result keys of toolkit.scene.scene_result (docs/scene_format.md, "Result schema"), plus fit's own.
RESULT_KEYS = {"scene_file", "mesh", "reference_point", "reference_point_mm", "approach", "noise_mm", "curves",
               "estimate", "truth", "errors", "verdict", "patches", "validation", "timing_s", "recorded"}


def exact_curves(n_points: int = 41, noise: float = 0.0, seed: int = 0):
    curves = analytic.exact_curves(SURFACE, P, (0, 60, 120), (0, 10, -10), 10.0, n_points, approach=APPROACH,
                                   prefix="data")
    rng = np.random.default_rng(seed)
    return [c.with_points(c.points + rng.normal(0.0, noise, c.points.shape)) for c in curves] if noise else curves


def write_session(folder: Path, curves, *, complete: bool = True, errors: dict[str, str] | None = None,
                  csv: bool = True) -> Path:
    """A session folder in the touchpatch-session-1 format of ``touchpatch rig touch``."""
    errors = errors or {}
    folder.mkdir(parents=True, exist_ok=True)
    session = {
        "format": "touchpatch-session-1", "reference_point_mm": P.tolist(), "approach": APPROACH.tolist(),
        "curves": [{"name": c.name, "plane_normal": c.plane_normal.tolist(), "approach": c.approach.tolist(),
                    "points_mm": c.points.tolist(), "n_contacts": len(c), "error": errors.get(c.name),
                    "max_force_error_n": 0.1} for c in curves],
        "devices": {"adept": "tcp://127.0.0.1:1"}, "started_utc": "2026-12-16T05:00:00+00:00", "wall_s": 12.0,
        "robot_time": 10.0, "complete": complete, "stopped_by": None if complete else "ctrl-c",
    }
    (folder / "session.json").write_text(json.dumps(session, indent=1), encoding="utf-8")
    if csv:
        write_curves_csv(folder / "curves.csv", curves)
    return folder


def fitted(data, **kw):
    rec = read_recorded(data, **kw)
    return rec, recorded_result(rec, fit_recorded(rec))


def assert_exact(result):
    e = result["estimate"]
    for k in ("k1", "k2"):
        exact = getattr(EXACT, k)[0]
        assert abs(e[k] - exact) <= EXACT_RTOL * abs(exact), (k, e[k], exact)


# ----------------------------------------------------------------------------- good input


def test_csv_and_session_fit_the_exact_curvatures_identically(tmp_path):
    curves = exact_curves()
    csv_file = write_curves_csv(tmp_path / "c.csv", curves)
    folder = write_session(tmp_path / "session", curves)
    _, from_csv = fitted(csv_file, reference=P)
    rec, from_folder = fitted(folder)
    _, from_json = fitted(folder / "session.json")
    assert rec.reference_from == "session" and rec.notes == () and len(rec.curves) == 3
    assert_exact(from_csv)
    for other in (from_folder, from_json):
        assert other["estimate"] == from_csv["estimate"]
        assert other["patches"] == from_csv["patches"]
    assert from_folder["recorded"]["kind"] == "session" and from_csv["recorded"]["kind"] == "csv"
    # --reference overrides the session's, saying so; a folder with curves.csv alone is read as a CSV
    rec = read_recorded(folder, reference=P + 0.001)
    assert rec.reference_from == "--reference" and any("not the session's" in n for n in rec.notes)
    (folder / "session.json").unlink()
    rec = read_recorded(folder)
    assert rec.session is None and rec.reference_from == "meeting point"


def test_noisy_curves_within_their_reported_error(tmp_path):
    rec, result = fitted(write_curves_csv(tmp_path / "c.csv", exact_curves(noise=0.01, seed=3)))
    e = result["estimate"]
    for k in ("k1", "k2"):
        assert abs(e[k] - getattr(EXACT, k)[0]) <= 3 * e[f"{k}_std"] + 1e-4, (k, e[k], e[f"{k}_std"])


def test_metres_give_the_same_curvatures_in_per_mm(tmp_path):
    curves = exact_curves()
    _, mm = fitted(write_curves_csv(tmp_path / "mm.csv", curves))
    rec, m = fitted(write_curves_csv(tmp_path / "m.csv", curves, units="m"))
    assert "x_m" in (tmp_path / "m.csv").read_text().splitlines()[0]
    assert any("metres" in n for n in rec.notes)
    np.testing.assert_allclose(rec.curves[0].points, curves[0].points, rtol=1e-12, atol=1e-12)
    for k in ("k1", "k2", "k1_std", "k2_std"):
        assert m["estimate"][k] == pytest.approx(mm["estimate"][k], rel=1e-6, abs=1e-12)
    assert_exact(m)


#: With 40 points per curve p is not a sample, and 0.01 mm noise: the meeting point is within
#: this distance of the true point, mm (three times the noise).
MEET_ATOL_MM = 0.03


def test_meeting_point_is_near_the_true_point(tmp_path):
    for noise, seed in ((0.0, 0), (0.01, 1), (0.01, 2)):
        curves = exact_curves(n_points=40, noise=noise, seed=seed)
        rec = read_recorded(write_curves_csv(tmp_path / f"c{seed}.csv", curves))
        assert rec.reference_from == "meeting point"
        assert np.linalg.norm(rec.reference_mm - P) <= (MEET_ATOL_MM if noise else 2e-3)
        assert any("where the curves meet" in n for n in rec.notes)
    p, dist = meeting_point(exact_curves())
    assert np.linalg.norm(p - P) < 1e-9 and dist.max() < 1e-9


def test_curves_that_do_not_meet_are_refused(tmp_path):
    curves = exact_curves()
    curves[1] = curves[1].with_points(curves[1].points + 3.0 * curves[1].approach)  # along its plane, off p
    path = write_curves_csv(tmp_path / "apart.csv", curves)
    with pytest.raises(RecordedDataError, match=r"apart\.csv, curve 'data 1': the curves do not meet.*--reference"):
        read_recorded(path)


def test_incomplete_session_is_read_with_a_warning(tmp_path):
    rec, result = fitted(write_session(tmp_path / "s", exact_curves(), complete=False))
    assert any(n.startswith("WARNING: the session did not complete") for n in rec.notes)
    assert result["recorded"]["complete"] is False and result["recorded"]["stopped_by"] == "ctrl-c"
    assert_exact(result)


def test_a_curve_that_jumps_is_fitted_with_a_warning_naming_where(tmp_path):
    curves = exact_curves()
    assert not any("jumps" in n for n in read_recorded(write_session(tmp_path / "ok", curves)).notes)
    # the last five contacts of curve 1 lie 6 mm deeper along the approach: it slid onto another part
    pts = curves[1].points.copy()
    pts[36:] += 6.0 * APPROACH
    jumped = [curves[0], curves[1].with_points(pts), curves[2]]
    warning = (r"WARNING: {where}, curve 'data 1': the curve jumps 6\.\d+ mm from the contact before, over 4 times its "
               r"median step: it may have left the local surface \(slid off an edge, or onto another part of the "
               r"object\); it is fitted as it is")
    rec = read_recorded(write_session(tmp_path / "s", jumped, csv=False))
    hits = [n for n in rec.notes if "jumps" in n]
    assert len(hits) == 1 and re.fullmatch(warning.format(where=re.escape(f"{tmp_path / 's' / 'session.json'}, "
                                                                            "curves[1].points_mm[36]")), hits[0]), hits
    result = recorded_result(rec, fit_recorded(rec))
    jump = np.linalg.norm(pts[36] - pts[35])
    assert [c["jump_mm"] for c in result["curves"]] == [None, pytest.approx(jump, rel=1e-12), None] and jump > 6.0
    assert (f"curves: data 0 41 points, data 1 41 points (jumps {jump:.3g} mm: it may have left the local surface), "
            "data 2 41 points\n") in fit_summary(result)
    write_curves_csv(tmp_path / "c.csv", jumped)
    hits = [n for n in read_recorded(tmp_path / "c.csv").notes if "jumps" in n]
    line = 2 + 41 + 36  # the header, curve 0's 41 rows, then curve 1's 37th
    assert len(hits) == 1 and re.fullmatch(warning.format(where=re.escape(f"{tmp_path / 'c.csv'}, line {line}")),
                                           hits[0]), hits


def test_session_curve_with_an_error_is_skipped_with_a_note(tmp_path):
    curves = exact_curves()
    extra = analytic.exact_curves(SURFACE, P, (90,), None, 10.0, 41, approach=APPROACH, prefix="late")[0]
    rec, result = fitted(write_session(tmp_path / "s", curves + [extra], errors={"late 0": "ERR 30 arm stopped"}))
    assert [c.name for c in rec.curves] == ["data 0", "data 1", "data 2"]
    assert rec.skipped == ({"name": "late 0", "error": "ERR 30 arm stopped", "n_contacts": 41},)
    assert any("'late 0' skipped" in n and "ERR 30" in n for n in rec.notes)
    assert result["recorded"]["skipped"][0]["name"] == "late 0"
    # with only two good curves left the session is refused, saying why
    with pytest.raises(RecordedDataError, match=r"2 curve\(s\) to fit \(1 skipped for errors: data 2\)"):
        read_recorded(write_session(tmp_path / "s2", curves, errors={"data 2": "ERR 30"}))


def test_session_csv_disagreeing_with_its_json_is_refused(tmp_path):
    curves = exact_curves()
    folder = write_session(tmp_path / "s", curves)
    moved = list(curves)
    moved[2] = moved[2].with_points(moved[2].points + np.array([0.0, 0.0, 1e-3]))
    write_curves_csv(folder / "curves.csv", moved)
    with pytest.raises(RecordedDataError, match=r"curves\.csv, line 84, curve 'data 2': point .* differs from .*session\.json"):
        read_recorded(folder)
    write_curves_csv(folder / "curves.csv", curves[:2])
    with pytest.raises(RecordedDataError, match=r"curves\.csv: curve 'data 2' of .*session\.json is missing"):
        read_recorded(folder)


# ----------------------------------------------------------------------------- bad input


def _edit(lines: list[str], line: int, column: str, value: str) -> None:
    """Set ``column`` of file line ``line`` (1-based, header is line 1)."""
    header = lines[0].split(",")
    fields = lines[line - 1].split(",")
    fields[header.index(column)] = value
    lines[line - 1] = ",".join(fields)


def _rename(lines: list[str], old: str, new: str) -> None:
    lines[0] = ",".join(new if h == old else h for h in lines[0].split(","))


def _drop_column(lines: list[str], column: str) -> None:
    i = lines[0].split(",").index(column)
    lines[:] = [",".join(f for j, f in enumerate(ln.split(",")) if j != i) for ln in lines]


def _add_column(lines: list[str], column: str, value: str) -> None:
    lines[:] = [lines[0] + "," + column] + [ln + "," + value for ln in lines[1:]]


def _tilt_normal(lines: list[str], first: int, last: int, deg: float) -> None:
    """Rotate curve rows' plane normal by ``deg`` about the z axis (off its plane)."""
    header = lines[0].split(",")
    cols = [header.index(f"normal_{a}") for a in "xyz"]
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    for i in range(first - 1, last):
        f = lines[i].split(",")
        x, y = float(f[cols[0]]), float(f[cols[1]])
        f[cols[0]], f[cols[1]] = repr(float(c * x - s * y)), repr(float(s * x + c * y))
        lines[i] = ",".join(f)


# rows: line 1 header; curve 'data 0' lines 2-42, 'data 1' 43-83, 'data 2' 84-124
BAD = {
    "missing column": (lambda ls: _drop_column(ls, "approach_z"), r"line 1: missing column\(s\) approach_z"),
    "non-numeric": (lambda ls: _edit(ls, 5, "y_mm", "abc"), r"line 5, curve 'data 0': y_mm = 'abc' is not a number"),
    "non-finite": (lambda ls: _edit(ls, 50, "z_mm", "inf"), r"line 50, curve 'data 1': z_mm = 'inf' is not finite"),
    "NaN direction": (lambda ls: _edit(ls, 90, "normal_y", "nan"), r"line 90, curve 'data 2': normal_y = 'nan' is not finite"),
    "mixed units": (lambda ls: _rename(ls, "y_mm", "y_m"), r"line 1: mixed units: x_mm, z_mm in mm with y_m in metres"),
    "both units": (lambda ls: _add_column(ls, "x_m", "1.0"), r"line 1: both x_mm and x_m"),
    "normal changes": (lambda ls: _edit(ls, 60, "normal_x", "0.5"), r"line 60, curve 'data 1': the plane normal changes"),
    "approach changes": (lambda ls: _edit(ls, 100, "approach_z", "0.3"), r"line 100, curve 'data 2': the approach changes"),
    "off its plane": (lambda ls: _tilt_normal(ls, 43, 83, 30.0), r"line \d+, curve 'data 1': the curve is off its plane: a point lies [\d.]+ mm"),
    "split curve": (lambda ls: ls.insert(60, ls[10]), r"line 61, curve 'data 0': the curve's rows must be consecutive"),
    "short row": (lambda ls: ls.__setitem__(29, ls[29].rsplit(",", 2)[0]), r"line 30, curve 'data 0': 8 fields, the header has 10"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_csv_names_file_line_and_curve(tmp_path, case):
    edit, message = BAD[case]
    path = write_curves_csv(tmp_path / "bad.csv", exact_curves())
    lines = path.read_text().splitlines()
    edit(lines)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordedDataError, match=re.escape(str(path)) + r", " + message):
        read_recorded(path, reference=P)


def test_too_few_points_is_what_the_estimator_needs(tmp_path):
    curves = exact_curves()
    path = write_curves_csv(tmp_path / "few.csv", [curves[0], curves[1].with_points(curves[1].points[18:22]), curves[2]])
    with pytest.raises(RecordedDataError, match=rf"few\.csv, line 43 to line 46, curve 'data 1': 4 point\(s\), "
                                                rf"the estimate needs at least {MIN_CURVE_POINTS} per curve"):
        read_recorded(path, reference=P)


def test_bad_session_names_file_path_and_curve(tmp_path):
    folder = write_session(tmp_path / "s", exact_curves(), csv=False)
    js = folder / "session.json"
    s = json.loads(js.read_text())
    s["curves"][1]["points_mm"][7] = [1.0, "x", 2.0]
    js.write_text(json.dumps(s))
    with pytest.raises(RecordedDataError, match=r"session\.json, curves\[1\], curve 'data 1': points_mm\[7\] must be three finite numbers"):
        read_recorded(folder)
    s = json.loads(js.read_text())
    del s["complete"]
    js.write_text(json.dumps(s))
    with pytest.raises(RecordedDataError, match=r"session\.json: missing key\(s\) complete"):
        read_recorded(js)
    js.write_text("{\n\"format\": \n")
    with pytest.raises(RecordedDataError, match=r"session\.json, line 3: not valid JSON"):
        read_recorded(js)
    with pytest.raises(RecordedDataError, match=r"a session folder holds session\.json and/or curves\.csv; found neither"):
        read_recorded(tmp_path)
    with pytest.raises(RecordedDataError, match=r"recorded data not found: .*nothing\.csv"):
        read_recorded(tmp_path / "nothing.csv")


# ----------------------------------------------------------------------------- the command


def test_fit_command_writes_json_and_report(tmp_path, monkeypatch, capsys):
    csv_file = write_curves_csv(tmp_path / "data" / "c.csv", exact_curves())
    monkeypatch.chdir(tmp_path)
    assert main(["fit", str(csv_file), "--json", "out/r.json"]) == 0
    out = capsys.readouterr().out
    assert "estimate" in out and "regularised" in out and "from meeting point" in out
    assert "libigl" not in out and "mesh validation" not in out
    result = json.loads((tmp_path / "out" / "r.json").read_text())
    assert set(result) == RESULT_KEYS
    assert result["mesh"] is None and result["truth"] == {"exact": None, "libigl": None} and result["validation"] is None
    assert_exact(result)
    reports = list((tmp_path / "reports").glob("*-fit/index.html"))
    assert len(reports) == 1, reports
    page = reports[0].read_text()
    assert page.count("<img") == 1 and "data:image/png;base64," in page and "TAGC" in page
    assert (reports[0].parent / "figures" / "patches.png").stat().st_size > 10_000
    numbers = json.loads((reports[0].parent / "numbers.json").read_text())
    assert numbers["result"]["estimate"] == result["estimate"]


def test_fit_command_patch_keys_match_the_scene_schema(tmp_path, capsys):
    """Every per-patch key touchpatch run writes, fit writes too (same function)."""
    rec, result = fitted(write_session(tmp_path / "s", exact_curves()))
    run = fit_recorded(rec)
    data_pts = np.vstack([c.points for c in run.data])
    assert set(result["patches"]["regularised"]) == set(patch_summary(run.regularised, data_pts, data_pts))


def test_fit_command_errors_exit_2_with_one_line(tmp_path, capsys):
    path = write_curves_csv(tmp_path / "c.csv", exact_curves())
    lines = path.read_text().splitlines()
    _rename(lines, "z_mm", "z_m")
    path.write_text("\n".join(lines) + "\n")
    assert main(["fit", str(path), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("touchpatch fit: error: ") and "mixed units" in err[0]
    assert main(["fit", str(tmp_path / "typo.csv")]) == 2
    assert "recorded data not found" in capsys.readouterr().err
    assert main(["fit", str(path), "--reference", "nan", "0", "0"]) == 2
    assert "--reference must be three finite numbers" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:  # refused by the parser, before any work
        main(["fit", str(path), "--json", str(tmp_path)])
    assert stop.value.code == 2
    assert f"argument --json: {tmp_path} is a folder; give the JSON file's name" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_fit_exits_1_when_its_scan_verdict_is_a_silently_wrong_answer(tmp_path, capsys, monkeypatch):
    # As run: FAILURE against the truth (libigl's on the registered scan) exits 1 and says so;
    # recorded data without a scan have no verdict and exit 0.
    import toolkit.fit as fit_mod

    path = write_curves_csv(tmp_path / "c.csv", exact_curves())
    assert main(["fit", str(path), "--out", str(tmp_path / "plain")]) == 0
    assert "FAILURE" not in capsys.readouterr().err
    real = fit_mod.recorded_result

    def failed(rec, run):
        result = real(rec, run)
        result["verdict"]["libigl"] = {"outcome": "FAILURE", "why": "k1 off (a test's verdict)"}
        return result

    monkeypatch.setattr(fit_mod, "recorded_result", failed)
    assert main(["fit", str(path), "--out", str(tmp_path / "failed")]) == 1
    assert capsys.readouterr().err == ("touchpatch fit: the estimate is a silently wrong answer against the libigl "
                                       "truth (FAILURE): exit 1\n")
    assert (tmp_path / "failed" / "index.html").is_file()  # the report is written all the same


def test_fit_command_ctrl_c_exits_130(tmp_path, monkeypatch, capsys):
    import toolkit.fit

    def interrupted(rec):
        raise KeyboardInterrupt

    monkeypatch.setattr(toolkit.fit, "fit_recorded", interrupted)
    assert main(["fit", str(write_curves_csv(tmp_path / "c.csv", exact_curves()))]) == 130
    assert "touchpatch fit: interrupted" in capsys.readouterr().err


def test_worked_example_from_an_emulated_session_to_a_scan_validated_patch(tmp_path, capsys):
    """The README's example: rig touch on the emulated pebble, then fit --scan with the pebble's
    mesh in its own frame, registered from a rough pose 2 mm and 2 deg off."""
    from toolkit import cli

    docs = Path(__file__).resolve().parents[1] / "docs"
    session, out = tmp_path / "session", tmp_path / "fit.json"
    assert cli.main(["rig", "touch", str(docs / "touch-plan-pebble.toml"), "--emulate", "--out", str(session)]) == 0
    assert json.loads((session / "session.json").read_text())["complete"]  # no curve runs down the pebble's side
    assert cli.main(["fit", str(session), "--scan", "builtin:pebble", "--rough-pose", str(docs / "pebble-rough-pose.txt"),
                     "--json", str(out), "--out", str(tmp_path / "report")]) == 0
    r = json.loads(out.read_text())
    reg = r["registration"]
    # the registration is printed and reported, not only in the JSON
    u = reg["uncertainty"]
    line = (f"registration of the scan to the curves: RMSE {reg['rmse_mm']:.4f} mm, fitness {reg['fitness']:.3f}, "
            f"translation std {u['translation_std_mm']:.3g} mm, rotation std {u['rotation_std_deg']:.3g} deg, converged")
    assert line in capsys.readouterr().out.splitlines()
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## Scan" in md and line.split(": ", 1)[1] in md and "Agreement with libigl" in md and "Mesh validation" in md
    # ... and the registered scan is drawn under the patch (docs/fit.md: "only with a registered scan")
    assert {f.name for f in (tmp_path / "report" / "figures").iterdir()} >= {"tangent_projection.png",
                                                                              "patch_over_mesh.png"}
    with open(tmp_path / "report" / "tables" / "registration.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert np.allclose([[float(row[f"c{j}"]) for j in range(4)] for row in rows], reg["transform"], atol=5e-7)
    # the emulated placement is a translation by (350, 0, 40) mm: recovered to 0.1 mm and 0.2 deg
    t = np.array(reg["transform"])
    assert np.allclose(t[:3, 3], [350.0, 0.0, 40.0], atol=0.1)
    assert np.degrees(np.arccos(np.clip((np.trace(t[:3, :3]) - 1) / 2, -1, 1))) < 0.2
    assert reg["rmse_mm"] < 0.02 and reg["fitness"] == 1.0
    # Section 3.4.1 in the registered frame: the contacts lie on the scan, the patch near it
    assert r["validation"]["error_data_mm"] < 0.01 and r["validation"]["error_height_mm"] < 0.5
    # libigl on the scan is the only reference `fit` has, and it is not a truth: its k2 is 2.6 %
    # off the pebble's exact surface, farther than the estimate's reported error, so the
    # agreement may be called overconfident. Against the exact surface (the emulated pebble is
    # the analytic one, placed at (350, 0, 40) mm) the estimate is within 3 of its stds.
    assert r["verdict"]["libigl"]["outcome"] in ("accurate", "flagged", "overconfident")
    assert r["truth"]["libigl"]["k1"] == pytest.approx(r["estimate"]["k1"], abs=0.003)
    exact = exact_truth(builtin_mesh("pebble", 1.5).surface, np.array(r["reference_point_mm"]) - [350.0, 0.0, 40.0])
    e = r["estimate"]
    assert abs(e["k1"] - exact.k1) <= 3 * e["k1_std"] and abs(e["k2"] - exact.k2) <= 3 * e["k2_std"], (e, exact)


def test_positions_in_metres_in_mm_columns_are_refused_as_a_units_mistake(tmp_path, capsys):
    """The pebble session's curves written in metres under x_mm were fitted (k1 -18 1/mm, a
    0.05 mm radius) without a word; in x_m columns the same numbers fit."""
    metres = [c.with_points(c.points / 1000.0) for c in exact_curves()]
    wrong = write_curves_csv(tmp_path / "wrong.csv", metres)  # metres under x_mm
    assert main(["fit", str(wrong), "--out", str(tmp_path / "r1")]) == 2
    longest = max(float(np.linalg.norm(np.ptp(c.points, axis=0))) for c in metres)
    assert capsys.readouterr().err.strip() == (
        f"touchpatch fit: error: {wrong}: the longest curve spans {longest:.3g} mm, implausible for touched curves "
        "(at least 0.5 mm): are the positions in metres? (a CSV says so with columns x_m, y_m, z_m)")
    right = tmp_path / "right.csv"
    right.write_text(wrong.read_text().replace("x_mm,y_mm,z_mm", "x_m,y_m,z_m", 1))
    _, result = fitted(right, reference=P)
    assert_exact(result)


@pytest.mark.parametrize("scan", ["builtin:pebble", "scan.ply"])
def test_bad_scan_units_are_named_also_for_a_built_in_scan(tmp_path, capsys, scan):
    """--scan-units inch was ignored on a built-in scan (the run went on), and on a file the
    error did not say which units."""
    folder = write_session(tmp_path / "session", exact_curves())
    if scan == "scan.ply":
        from toolkit.mesh import export_builtin

        scan = str(export_builtin("pebble", tmp_path))
    assert main(["fit", str(folder), "--scan", scan, "--scan-units", "inch", "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip() == (
        "touchpatch fit: error: scan units must be one of ['cm', 'm', 'mm'] or a number of mm per unit, got 'inch'")


def test_the_default_report_folder_is_named_as_every_output_folder(tmp_path, monkeypatch):
    # reports/<UTC time>-fit, and within the same second -1, -2, ... before -fit, as the
    # studies' and plan's folders (toolkit.execution.tasks.new_dir)
    import toolkit.execution.tasks as tasks
    from toolkit.fit import default_folder

    monkeypatch.setattr(tasks, "folder_stamp", lambda: "20261217-004500Z")
    first = default_folder(tmp_path)
    assert first == tmp_path / "20261217-004500Z-fit" and not first.exists()
    first.mkdir()
    second = default_folder(tmp_path)
    assert second == tmp_path / "20261217-004500Z-1-fit"
    second.mkdir()
    assert default_folder(tmp_path) == tmp_path / "20261217-004500Z-2-fit"
    monkeypatch.chdir(tmp_path)
    assert default_folder() == tmp_path / "reports" / "20261217-004500Z-fit"
