"""Scene files: validation messages, the full pipeline, units, and the `run` command."""

from __future__ import annotations

import argparse
import copy
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from toolkit import analytic, estimate_curvature, fit_patch
from toolkit.mesh import builtin_mesh
from toolkit.patch import error_in_domain, in_domain
from toolkit.execution.tasks import execute
from toolkit.scene import (SceneError, add_cli, curves_line, longest_jump_mm, parse_scene, patch_summary, run_scene,
                           scene_toml)
from toolkit.studies import common

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "experiments" / "scenes"

BASE = """
[mesh]
path = "{path}"
units = {units}
[reference]
point = {point}
approach = [0, 0, -1]
[sampling]
azimuths_deg = [0, 60, 120]
tilts_deg = [0, 10, -10]
half_length_mm = 10.0
spacing_mm = 0.5
verify_curves = 3
[sensor]
noise_mm = 0.01
seed = 4
"""


def write(tmp_path: Path, text: str, name: str = "scene.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("edit, message", [
    (("units = \"mm\"", "units = \"furlong\""), r"mesh.units must be .*'furlong'"),
    (("spacing_mm = 0.5", "spacing_mm = -0.5"), r"sampling.spacing_mm must be a positive number \(mm\), got -0.5"),
    (("seed = 4", "seed = 4\nnoise_sigma = 1"), r"unknown key sensor.noise_sigma = 1"),
    (("tilts_deg = [0, 10, -10]", "tilts_deg = [0, 10]"), r"sampling.tilts_deg has 2 entries"),
    (("approach = [0, 0, -1]", "approach = [0, 0]"), r"reference.approach must be three numbers.*\[0, 0\]"),
    (("approach = [0, 0, -1]", "approach = [0, 0, 0]"), r"reference.approach must be a non-zero direction"),
    (("[sensor]", "[sensr]"), r"unknown section \[sensr\]"),
    (("verify_curves = 3", "verify_curves = 2.5"), r"sampling.verify_curves must be an integer >= 0, got 2.5"),
    (("half_length_mm = 10.0\n", ""), r"missing required key sampling.half_length_mm"),
    (("seed = 4", "seed = 4\n[patch]\nmethod = \"newton\""), r"patch.method must be 'fast', 'thesis' or 'powell', got 'newton'"),
    (("seed = 4", "seed = 4\n[patch]\ngrid_points = 0"), r"patch.grid_points must be an integer from 1 to 5000000, got 0"),
    (("seed = 4", "seed = 4\n[patch]\ngrid_points = 500\ngrid_spacing_mm = 0.5"), r"patch.grid_points = 500 and patch.grid_spacing_mm = 0.5 both"),
    (("seed = 4", "seed = 4\n[patch]\ntol = 0"), r"patch.tol must be a number in \(0, 1\), got 0"),
    (("seed = 4", "seed = 4\n[patch]\nmax_iter = 2.5"), r"patch.max_iter must be an integer >= 1, got 2.5"),
    (("seed = 4", "seed = 4\n[estimate]\nfit_degree = 9"), r"estimate.fit_degree must be an integer from 2 to 8, got 9"),
    (("seed = 4", "seed = 4\n[estimate]\nfit_half_window_mm = -1"), r"estimate.fit_half_window_mm must be a positive number"),
    (("seed = 4", "seed = 4\n[estimate]\nmethod = \"euler\""), r"estimate.method must be 'auto', 'linear' or 'thesis'"),
])
def test_validation_names_key_and_value(tmp_path, edit, message):
    text = BASE.format(path="builtin:ellipsoid", units='"mm"', point="[5.0, 3.0, 30.0]").replace(*edit)
    with pytest.raises(SceneError, match=message):
        parse_scene(write(tmp_path, text))


def test_bad_toml_and_missing_file(tmp_path):
    with pytest.raises(SceneError, match="not valid TOML"):
        parse_scene(write(tmp_path, "[mesh\npath = 1"))
    with pytest.raises(SceneError, match="not found"):
        parse_scene(tmp_path / "none.toml")


def _finite(obj) -> bool:
    if isinstance(obj, dict):
        return all(_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite(v) for v in obj)
    return not isinstance(obj, float) or math.isfinite(obj)


def test_run_builtin_scene_structure_and_truth(tmp_path):
    path = write(tmp_path, BASE.format(path="builtin:ellipsoid", units='"mm"', point="[5.0, 3.0, 30.0]"))
    r = run_scene(path)
    json.dumps(r, allow_nan=False)
    assert _finite(r)
    for key in ("k1", "k2", "normal", "d1"):
        assert key in r["estimate"]
    assert r["estimate"]["estimator"] == "joint" and r["estimate"]["fits"] == []
    assert r["estimate"]["notes"][0].startswith("joint fit of ")
    assert r["estimate"]["joint"]["n_used"] > 0 and r["estimate"]["normal_std_deg"] > 0
    assert [c["jump_mm"] for c in r["curves"]] == [None] * len(r["curves"])  # a smooth convex section never jumps
    ex, lg = r["truth"]["exact"], r["truth"]["libigl"]
    assert ex is not None and lg is not None
    # Estimate, libigl and exact agree on a smooth ellipsoid (k1 -0.013, k2 -0.023 1/mm).
    # Measured (seed 4): the estimate off by 1.7e-4 and 3.5e-4, libigl by 1.0e-4 and 1.4e-4;
    # the bounds are about twice that.
    for k in ("k1", "k2"):
        assert abs(r["estimate"][k] - ex[k]) < 7e-4
        assert abs(lg[k] - ex[k]) < 3e-4
    assert r["errors"]["libigl_vs_exact"]["dk1"] == pytest.approx(lg["k1"] - ex["k1"])
    plain, reg = r["patches"]["plain"], r["patches"]["regularised"]
    for q in (plain, reg):
        # the patch follows its data to their noise (0.01 mm: a mean |error| of 0.8 sigma);
        # measured 0.0084 plain, 0.0097 regularised
        assert 0.004 < q["err_data"] < 0.02
        # nine free coefficients, all determined; the design's condition measured 706
        assert q["free_coefficients"] == 9 and q["rank"] == 9 and 300 < q["condition"] < 1500
    # between the curves the regularised patch folds less and follows the surface better:
    # measured TAGC 0.354 plain, 0.033 regularised; verification error 0.23 and 0.11 mm
    assert reg["tagc"] < plain["tagc"] / 5 and reg["err_verify"] < 0.2 < plain["err_verify"] < 0.5
    assert 0.004 < r["validation"]["error_data_mm"] < 0.017  # measured 0.0083
    assert set(r["timing_s"]) >= {"load_mesh", "sense", "estimate", "patch_plain", "patch_regularised", "truth_libigl", "mesh_validation"}
    p = np.array(r["reference_point"])
    assert np.abs(builtin_mesh("ellipsoid").surface.value(p[None]))[0] < 1e-3  # snapped onto the surface
    # the summary says the point it prints is not the scene's own but that one snapped
    from toolkit.scene import summary

    assert f"{'patch':18s} {'TAGC':>9s}  data err (mm)  verify err (mm)" in summary(r).splitlines()
    assert summary(r).splitlines()[1] == (f"reference point (mesh units) {np.round(p, 6).tolist()} (the scene's point "
                                          f"snapped onto the mesh along the approach {np.round(r['approach'], 6).tolist()})")


def test_estimate_and_patch_settings_are_honoured(tmp_path):
    base = BASE.format(path="builtin:ellipsoid", units='"mm"', point="[5.0, 3.0, 30.0]")
    default = run_scene(write(tmp_path, base, "default.toml"))
    text = base + "[estimate]\nfit_degree = 2\nfit_half_window_mm = 4.0\n[patch]\nmethod = \"thesis\"\nmax_iter = 7\ngrid_points = 300\n"
    r = run_scene(write(tmp_path, text, "set.toml"))
    reg, plain = r["patches"]["regularised"], r["patches"]["plain"]
    assert reg["method"] == "thesis" and reg["iterations"] <= 7
    assert default["patches"]["regularised"]["method"] == "fast" and default["patches"]["regularised"]["converged"]
    # both patches share the grid: about 300 points over the domain instead of 1500 (within 15 %)
    assert reg["grid_points"] == plain["grid_points"] == pytest.approx(300, rel=0.15)
    assert default["patches"]["plain"]["grid_points"] == pytest.approx(1500, rel=0.15)
    # a forced quadratic fit over +-4 mm is another estimate (differences well above rounding)
    assert abs(r["estimate"]["k1"] - default["estimate"]["k1"]) > 1e-6
    spaced = run_scene(write(tmp_path, base + "[patch]\ngrid_spacing_mm = 2.0\n", "spaced.toml"))
    # 2 mm apart: far fewer points than the default's about 1500 (some 0.5 mm apart here)
    assert spaced["patches"]["plain"]["grid_points"] < default["patches"]["plain"]["grid_points"] / 3


def test_metres_and_millimetres_give_the_same_answer(tmp_path):
    mesh = builtin_mesh("ellipsoid")
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(str(tmp_path / "e_mm.ply"))
    trimesh.Trimesh(mesh.vertices / 1000.0, mesh.faces, process=False).export(str(tmp_path / "e_m.ply"))
    mm = run_scene(write(tmp_path, BASE.format(path="e_mm.ply", units='"mm"', point="[5.0, 3.0, 30.0]"), "mm.toml"))
    m = run_scene(write(tmp_path, BASE.format(path="e_m.ply", units='"m"', point="[0.005, 0.003, 0.030]"), "m.toml"))
    np.testing.assert_allclose(np.array(m["reference_point"]) * 1000.0, mm["reference_point"], atol=1e-6)
    for k in ("k1", "k2"):
        assert m["estimate"][k] == pytest.approx(mm["estimate"][k], rel=1e-4)
        # PLY stores float32: 1e-9 m of rounding in metres is 1e-6 mm, ~1e-5 of these values
        assert m["truth"]["libigl"][k] == pytest.approx(mm["truth"]["libigl"][k], rel=1e-4)
    # a file: exact curvature unknown, so no exact truth and no error against it
    assert m["truth"]["exact"] is None and m["errors"]["vs_exact"] is None and m["errors"]["libigl_vs_exact"] is None


def test_missing_mesh_names_file_and_places(tmp_path):
    path = write(tmp_path, BASE.format(path="nowhere.ply", units='"mm"', point="[0, 0, 0]"))
    from toolkit.mesh import MeshFileError

    with pytest.raises(MeshFileError, match="nowhere.ply.*tried"):
        run_scene(path)


def test_cli_run_writes_json(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="touchpatch")
    add_cli(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "out.json"
    args = parser.parse_args(["run", str(SCENES / "bottle_neck.toml"), "--json", str(out)])
    assert args.func(args) == 0
    result = json.loads(out.read_text())
    assert result["truth"]["exact"]["k2"] == pytest.approx(-0.0424, abs=1e-3)
    printed = capsys.readouterr().out
    assert "timing (s)" in printed and "  its std" in printed and "estimate note: joint fit of" in printed


def test_cli_run_exits_1_on_a_silently_wrong_answer_only(tmp_path, capsys, monkeypatch):
    # As the stability study: FAILURE against the truth (the exact one, else libigl's on a scan)
    # exits 1 and says so; a flagged or overconfident one is reported and exits 0.
    import toolkit.scene as scene_mod

    parser = argparse.ArgumentParser(prog="touchpatch")
    add_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["run", str(SCENES / "bottle_neck.toml")])
    real = run_scene(SCENES / "bottle_neck.toml")
    assert real["verdict"]["exact"]["outcome"] == "accurate"

    def verdict(exact, libigl):
        r = copy.deepcopy(real)
        r["verdict"] = {side: None if o is None else {**real["verdict"]["exact"], "outcome": o}
                        for side, o in (("exact", exact), ("libigl", libigl))}
        return r

    for exact, libigl, status in (("FAILURE", None, 1), ("FAILURE", "accurate", 1), ("accurate", "FAILURE", 0),
                                  (None, "FAILURE", 1), ("flagged", None, 0), ("overconfident", None, 0),
                                  (None, "overconfident", 0)):
        monkeypatch.setattr(scene_mod, "run_scene", lambda *a, r=verdict(exact, libigl), **k: r)
        capsys.readouterr()
        assert args.func(args) == status, (exact, libigl)
        err = capsys.readouterr().err
        side = "exact" if exact is not None else "libigl"
        assert err == ("" if status == 0 else
                       f"touchpatch run: the estimate is a silently wrong answer against the {side} truth (FAILURE): exit 1\n")


def test_cli_reports_errors(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="touchpatch")
    add_cli(parser.add_subparsers(dest="command", required=True))
    bad = write(tmp_path, BASE.format(path="builtin:ellipsoid", units='"mm"', point="[500.0, 0.0, 0.0]"))
    args = parser.parse_args(["run", str(bad)])
    assert args.func(args) == 2
    assert "no surface" in capsys.readouterr().err


def test_example_scene_on_real_scan(scan_path, tmp_path):
    scan = scan_path("016_pear_nontextured.ply")
    r = run_scene(SCENES / "pear.toml", meshes_dir=scan.parent)
    assert r["timing_s"]["total"] < 5.0
    assert r["estimate"]["k1"] < 0 and r["truth"]["libigl"]["k1"] < 0  # a convex pear


# ----------------------------------------------------------------------------- result schema


def _cli(args: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="touchpatch")
    add_cli(parser.add_subparsers(dest="command", required=True))
    parsed = parser.parse_args(args)
    return parsed.func(parsed)


def _nodes(value, prefix: str = "") -> dict[str, object]:
    """Every dotted path of a result (``[i]`` for the elements of a list of dicts) and its
    value; ``scene`` (a scene dict, the schema of the first table) is one value."""
    out = {prefix: value} if prefix else {}
    if isinstance(value, dict) and prefix != "scene":
        for k, v in value.items():
            out.update(_nodes(v, f"{prefix}.{k}" if prefix else k))
    elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        for i, v in enumerate(value):
            out.update(_nodes(v, f"{prefix}[{i}]"))
    return out


def _leaves(value) -> set[str]:
    nodes = _nodes(value)
    return {k for k, v in nodes.items() if not any(o.startswith(k + ".") or o.startswith(k + "[") for o in nodes)}


def _schema(paths) -> set[str]:
    """Paths as the doc names them: ``curves[3].name`` -> ``curves[].name``."""
    return {re.sub(r"\[\d+\]", "[]", p) for p in paths}


def _expand(key: str) -> list[str]:
    """``a.{b, c}.d`` -> ``[a.b.d, a.c.d]`` (any number of brace groups)."""
    head, brace, rest = key.partition("{")
    if not brace:
        return [key]
    inner, _, tail = rest.partition("}")
    return [e for alt in inner.split(",") for e in _expand(head + alt.strip() + tail)]


def _documented() -> dict[str, str]:
    """Key -> its "from" column, from the "Result schema" table of docs/scene_format.md."""
    text = (ROOT / "docs" / "scene_format.md").read_text(encoding="utf-8")
    section = text.split("## Result schema", 1)[1].split("\n## ", 1)[0]
    out: dict[str, str] = {}
    for line in section.splitlines():
        if not line.startswith("| `"):
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert len(cells) == 5 and cells[2] in ("", "mm", "1/mm", "deg", "rad", "s", "mm^2", "mesh units", "mm^(1-i-j)"), line
        for key in re.findall(r"`([^`]+)`", cells[0]):
            for k in _expand(key):
                assert k not in out, f"documented twice: {k}"
                out[k] = cells[3]
    return out


@pytest.fixture(scope="module")
def both_ways(tmp_path_factory):
    """One small built-in scene run by ``touchpatch run --json`` (from another folder, relative
    paths) and as a study task (what a report's result store holds for it)."""
    scene = common.scene_for(common.BUILTIN_SHAPES[0], None, points_per_curve=21, verify_curves=3)
    work = tmp_path_factory.mktemp("elsewhere")
    (work / "scenes").mkdir()
    (work / "scenes" / "e.toml").write_text(scene_toml(scene))
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(work)
        assert _cli(["run", "scenes/e.toml", "--json", "out/e.json"]) == 0
    run = json.loads((work / "out" / "e.json").read_text())
    key, study, error = execute(common.study_task("e", scene, {"geometry": True}))
    assert error is None and study["status"] == "ok"
    study = json.loads(json.dumps(study, allow_nan=False))  # as stored in a report's result store
    far = dict(scene, reference={"point": [500.0, 0.0, 0.0], "approach": [0.0, 0.0, -1.0]})
    _, failed, _ = execute(common.study_task("bad", far))
    return run, study, failed


@pytest.fixture(scope="module")
def per_curve_study():
    """The same scene with ``estimate.estimator = "per-curve"`` as a study task: the result
    with ``estimate.fits[]`` filled in and ``estimate.joint`` null."""
    scene = common.scene_for(common.BUILTIN_SHAPES[0], None, points_per_curve=21, verify_curves=3)
    scene = dict(scene, estimate={**scene.get("estimate", {}), "estimator": "per-curve"})
    _, study, error = execute(common.study_task("e-per-curve", scene))
    assert error is None and study["status"] == "ok"
    return json.loads(json.dumps(study, allow_nan=False))


def test_touchpatch_run_and_a_report_result_agree_key_by_key(both_ways):
    run, study, _ = both_ways
    doc = _documented()
    a, b = _nodes(run), _nodes(study)
    # one schema: what only one side has is what the doc says only that side adds
    only_run, only_study = _schema(set(a) - set(b)), _schema(_leaves(study) - set(a))
    assert only_run == {k for k, w in doc.items() if w == "run"} == {"timing_s.parse", "timing_s.total"}
    assert {doc[k] for k in only_study} == {"simulate", "task"}
    assert {"patches.plain.err_truth", "jets.jet4.k1", "geometry.frame", "status", "scene"} <= only_study
    assert not {k for k, w in doc.items() if w in ("simulate", "task")} & _schema(a)
    # the same values for everything both compute (a deterministic pipeline: bit for bit)
    shared = _leaves(run) & _leaves(study)
    assert shared == _leaves(run) - {"timing_s.parse", "timing_s.total"} and len(shared) > 150
    assert "curves[5].contacts" in shared and "estimate.joint.noise_std" in shared
    differ = {k for k in shared if k != "scene_file" and not k.startswith("timing_s.") and a[k] != b[k]}
    assert differ == set()
    assert run["scene_file"] == "scenes/e.toml" and study["scene_file"] is None
    assert run["mesh"]["file"] == study["mesh"]["file"] == "builtin:ellipsoid"
    assert run["patches"]["plain"]["err_verify"] == study["patches"]["plain"]["err_verify"] > 0
    assert set(run["timing_s"]) - set(study["timing_s"]) == {"parse", "total"}


def test_every_result_key_is_documented_and_every_documented_key_exists(both_ways, per_curve_study):
    run, study, failed = both_ways
    assert failed["status"] == "error" and "no surface" in failed["error"]
    # the default fills estimate.joint, the per-curve estimator estimate.fits[]
    assert study["estimate"]["fits"] == [] and study["estimate"]["joint"] is not None
    assert len(per_curve_study["estimate"]["fits"]) == 3 and per_curve_study["estimate"]["joint"] is None
    doc = _documented()
    results = (*both_ways, per_curve_study)
    emitted = _schema(set().union(*(_leaves(r) for r in results)))
    nodes = _schema(set().union(*(_nodes(r) for r in results)))
    assert emitted - set(doc) == set(), "result keys missing from docs/scene_format.md"
    assert set(doc) - nodes == set(), "documented keys no result has"


def test_verification_error_inside_and_outside_the_patch_domain():
    """A paraboloid's exact sections; points scaled from the (convex) domain's boundary by
    t < 1 are inside and by t > 1 outside, and sit a known height off the patch."""
    surface = analytic.PolynomialGraph({(2, 0): -0.02, (0, 2): 0.01})
    curves = analytic.exact_curves(surface, [0, 0, 0], (0, 60, 120), None, 10.0, 21)
    est = estimate_curvature(curves, [0, 0, 0])
    patch = fit_patch(curves, est, tagc_weight=0.0)
    corners = patch.domain
    mids = 0.5 * (corners + np.roll(corners, -1, axis=0))
    inside_xy = np.vstack([0.5 * corners, 0.98 * mids, [[0.0, 0.0]]])
    outside_xy = np.vstack([1.5 * corners, 1.02 * mids])

    def at(xy, dz):
        return patch.to_world(np.column_stack([xy, patch.height(xy[:, 0], xy[:, 1]) + dz]))

    pts = np.vstack([at(inside_xy, 0.1), at(outside_xy, -0.3)])
    mask = in_domain(patch, pts)
    assert mask.tolist() == [True] * len(inside_xy) + [False] * len(outside_xy)
    assert common.in_domain is in_domain and common.error_in_domain is error_in_domain  # old names still work
    assert error_in_domain(patch, pts) == pytest.approx(0.1, abs=1e-9)
    data = np.vstack([c.points for c in curves])
    q = patch_summary(patch, data, pts)
    assert (q["n_verify_inside"], q["n_verify_outside"], q["n_verify"]) == (len(inside_xy), len(outside_xy), len(pts))
    assert q["err_verify_inside"] == pytest.approx(0.1, abs=1e-9)
    assert q["err_verify_outside"] == pytest.approx(0.3, abs=1e-9)
    assert q["err_verify"] == pytest.approx((0.1 * len(inside_xy) + 0.3 * len(outside_xy)) / len(pts), abs=1e-9)
    assert q["err_data"] < 1e-9  # the exact sections of a quadric: the plain patch is the quadric
    # no point on one side: None, never 0.0
    only_inside = patch_summary(patch, data, at(inside_xy, 0.1))
    assert only_inside["err_verify_outside"] is None and only_inside["n_verify_outside"] == 0
    none = patch_summary(patch, data, None)
    assert none["err_verify"] is None and none["err_verify_inside"] is None and none["n_verify"] == 0


def test_a_jumping_curve_is_named_in_the_summary():
    x = np.arange(11) * 0.5
    pts = np.column_stack([x, np.zeros_like(x), np.where(x > 3.2, 20.0, 0.0)])
    assert longest_jump_mm(pts) == np.hypot(0.5, 20.0)
    assert longest_jump_mm(pts * [1, 1, 0]) is None and longest_jump_mm(pts, spacing_mm=6.0) is None
    curves = [{"name": "data0", "contacts": 11, "requested": 11, "jump_mm": None},
              {"name": "data1", "contacts": 9, "requested": 11, "jump_mm": 20.006}]
    assert curves_line(curves, lambda c: f"{c['contacts']}/{c['requested']}") == (
        "curves: data0 11/11, data1 9/11 (jumps 20 mm: it may have left the local surface)")
