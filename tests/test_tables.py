"""Tables 3.1 and 3.2 (toolkit.studies.tables): the verification split, the "other" row's own
scene, the scans' libigl disagreements and the overview figure."""

from __future__ import annotations

import io

import numpy as np
import pytest

from toolkit.report import Report
from toolkit.execution.tasks import jsonable, resolve
from toolkit.scene import run_scene, scene_toml, verify_azimuths
from toolkit.studies import Config, Shape, scene_for, simulate
from toolkit.studies import tables


def _task(tasks, key):
    return next(t for t in tasks if t.key == key)


def _run(task) -> dict:
    """A task run here, its result through JSON as the runner stores it."""
    return jsonable(resolve(task.func)(**task.params))


def test_verify_split_counts_the_points_in_the_hexagon():
    # Ellipsoid top: the normal is the approach, so a point at track distance u projects to
    # radius |u|. Data planes 60 deg apart make the domain a hexagon of circumradius 10 mm;
    # the verification planes halfway between them reach its edge at 10 cos 30 = 8.66 mm, so
    # of each verification curve's 41 points (0.5 mm apart) |u| <= 8.5 (35) are inside and
    # |u| = 9, 9.5, 10 (6) outside.
    top = Shape("ellipsoid top", "builtin:ellipsoid", point_mm=(0.0, 0.0, 25.0), approach=(0, 0, -1))
    scene = scene_for(top, None, azimuths=(0.0, 60.0, 120.0), tilts=None, half_length_mm=10.0, verify_curves=3,
                      noise_mm=0.0)
    out = simulate(scene, {"jets": False, "libigl": False, "validation": False, "truth_curves": False})
    for row in ("plain", "regularised"):
        p = out["patches"][row]
        assert (p["n_verify"], p["n_verify_inside"], p["n_verify_outside"]) == (123, 105, 18), row
        # the two parts make up the error over all points
        whole = (p["n_verify_inside"] * p["err_verify_inside"] + p["n_verify_outside"] * p["err_verify_outside"]) / 123
        assert whole == pytest.approx(p["err_verify"], rel=1e-12), row
    # the exact patch extrapolates worse than it interpolates
    assert out["patches"]["plain"]["err_verify_outside"] > out["patches"]["plain"]["err_verify_inside"]


def test_other_row_is_its_own_scene_and_reruns_from_its_file(tmp_path):
    cfg = Config(quick=True)
    tasks = tables.table31_tasks(cfg)
    keys = [t.key for t in tasks]
    assert keys == [f"t31-bottle-neck{part}-s{s}" for s in (1, 2) for part in ("", "-other")]
    main, other = _task(tasks, "t31-bottle-neck-s1"), _task(tasks, "t31-bottle-neck-other-s1")
    assert "other_from_verify" not in main.params["options"]
    # its data planes are the main scene's verification planes 1, 4, 7, untilted
    ver = verify_azimuths(main.params["scene"]["sampling"]["azimuths_deg"], 9)
    smp = other.params["scene"]["sampling"]
    assert smp["azimuths_deg"] == [ver[1], ver[4], ver[7]] == [40.0, 100.0, 160.0]
    assert "tilts_deg" not in smp and smp["verify_curves"] == 9
    assert other.params["scene"]["sensor"] == main.params["scene"]["sensor"]  # same noise and seed

    stored = _run(other)
    path = tmp_path / f"{other.key}.toml"
    path.write_text(scene_toml(other.params["scene"]), encoding="utf-8")
    rerun = run_scene(path)
    a, b = _numbers_of_result(stored), _numbers_of_result(rerun)  # one result schema
    assert a.keys() == b.keys()
    for k in a:
        assert b[k] == pytest.approx(a[k], rel=1e-12, abs=1e-15), k


def _numbers_of_result(r: dict) -> dict[str, float]:
    """Estimate and regularised-patch numbers of a result (a report's stored result or ``touchpatch run``'s)."""
    e, p = r["estimate"], r["patches"]["regularised"]
    return {"k1": e["k1"], "k2": e["k2"], "k1_std": e["k1_std"], "k2_std": e["k2_std"],
            "tagc": p["tagc"], "err_data": p["err_data"], "err_verify": p["err_verify"]}


def test_table31_rows_split_the_verification_error_and_say_what_they_show(tmp_path):
    cfg = Config(quick=True)
    results = {t.key: _run(t) for t in tables.table31_tasks(cfg)}
    report = Report("t", tmp_path)
    summary = tables.build_table31(report, results, cfg)
    t = report.tables["table31_bottle-neck"]
    plain, reg, other = t["rows"]
    headers = {c.key: c.header for c in t["columns"]}
    assert headers["err_verify"] == "err. verify, all 171 pts (mm)"
    assert headers["err_verify_inside"].endswith("(mm)") and headers["k1_std"] == "k1 std (1/mm)"
    assert all(h.endswith(")") for k, h in headers.items() if k != "patch"), headers
    for row in (plain, reg, other):
        assert row["n_verify_inside"] + row["n_verify_outside"] == 171
        assert row["err_verify_inside"] < row["err_verify"] < row["err_verify_outside"]
        assert 0 < row["k1_std"] < 0.01 and 0 < row["k2_std"] < 0.01
    # the "other" row is the other scenes' regularised patch and estimate, median over seeds
    others = [results[f"t31-bottle-neck-other-s{s}"] for s in (1, 2)]
    assert other["err_verify"] == pytest.approx(np.median([r["patches"]["regularised"]["err_verify"] for r in others]))
    assert other["k2"] == pytest.approx(np.median([r["estimate"]["k2"] for r in others]))
    # thesis values in our order k1 >= k2, and the caption says so
    assert (plain["thesis_k1"], plain["thesis_k2"]) == (0.0172, -0.0424)
    assert "other way round" in t["caption"] and "compares with our 'all pts' column" in t["caption"]
    spread = report.tables["table31_bottle-neck_spread"]["rows"][0]
    assert spread["k2_min"] <= plain["k2"] <= spread["k2_max"] and spread["seeds"] == 2
    assert all("seed 1 of 2" in value[1] for kind, value in report.blocks if kind == "figure")
    assert summary["findings"] and "0.0826" in summary["findings"][0] and "inside the patch domain" in summary["findings"][0]


def test_scallop_shell_disagreement_is_discussed_with_mesh_jets(scan_path, tmp_path):
    folder = scan_path("scallopPLY.ply").parent
    cfg = Config(quick=True, meshes=str(folder))
    task = _task(tables.table32_tasks(cfg), "t32-scallop-shell")
    res = _run(task)
    jets = res["mesh_jets"]
    assert [j["radius_mm"] for j in jets] == [8.0, 4.0] and all(j["n_vertices"] > 100 for j in jets)
    est, lg = res["estimate"], res["truth"]["libigl"]
    assert abs(est["k2"] - lg["k2"]) > 0.2 * abs(lg["k2"])  # the case the paragraph is about
    report = Report("t", tmp_path)
    summary = tables.build_table32(report, {task.key: res}, cfg)
    paras = [v for kind, v in report.blocks if kind == "p" and v.startswith("**scallop shell**")]
    assert len(paras) == 1
    text = paras[0]
    assert f"{est['k2']:.4f} +- {est['k2_std']:.4f}" in text and f"{lg['k2']:.4f}" in text
    assert "within 8 mm" in text and "within 4 mm" in text and f"{jets[0]['k2']:.4f}" in text
    assert "For k2" in text and "For k1" not in text
    headers = [c.header for c in report.tables["table32"]["columns"]]
    assert "libigl k1 (1/mm)" in headers and not any("true k" in h for h in headers)
    assert "overview_t32" in report.figures
    assert any("1 of them" in f for f in summary["findings"])


def test_overview_figure_draws_every_object_small_and_fast(tmp_path):
    from toolkit import report as rp

    cfg = Config(quick=True)
    names = ["ellipsoid", "torus (inner)", "saddle"]
    tasks = [t for t in tables.table32_tasks(cfg) if t.params["label"] in names]
    runs = [_run(t) for t in tasks]
    panels = [tables._overview_panel(r) for r in runs]
    p0 = panels[0]
    # the curves drawn are the data curves in world coordinates: through the reference point
    assert min(np.linalg.norm(np.asarray(c) - p0["point"], axis=1).min() for c in p0["curves"]) < 0.6
    fig = rp.fig_object_overview(panels)
    assert [a.get_title().rsplit(" (", 1)[0] for a in fig.axes[:3]] == names
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=rp.DPI, bbox_inches="tight")
    assert 5_000 < len(buf.getvalue()) < 150_000


def _scan_record(est, lg, jets):
    return {"label": "scan", "truth": {"exact": None, "libigl": {"k1": lg[0], "k2": lg[1]}},
            "estimate": {"k1": est[0], "k2": est[1], "k1_std": est[2], "k2_std": est[3]},
            "mesh": {"edge_mm": 0.5}, "mesh_jets": [{"radius_mm": r, "n_vertices": n, "k1": a, "k2": b} for r, n, a, b in jets]}


def test_scan_disagreement_paragraph_says_which_scale_each_measures():
    big, small = (8.0, 900, -0.030, -0.047), (4.0, 300, -0.030, -0.052)
    # agreement within 20 % in both curvatures: nothing to discuss; a built-in: never
    assert tables.scan_disagreement(_scan_record((-0.03, -0.05, 0.001, 0.001), (-0.031, -0.055), [big, small])) is None
    rec = _scan_record((-0.03, -0.05, 0.001, 0.001), (-0.031, -0.195), [big, small])
    assert tables.scan_disagreement({**rec, "truth": {**rec["truth"], "exact": {"k1": 0, "k2": 0}}}) is None
    text = tables.scan_disagreement(rec)
    assert "k2 74 % off" in text and "For k1" not in text
    assert "For k2 the mesh agrees with the estimate at both radii" in text and "about 2.5 mm" in text
    # the mesh's curvature changes with the scale: which jet each is nearest
    text = tables.scan_disagreement(_scan_record((-0.03, -0.012, 0.001, 0.001), (-0.031, -0.03), [
        (5.0, 600, -0.03, -0.011), (2.5, 150, -0.03, -0.0305)]))
    assert "the estimate is nearest the jet within 5 mm" in text and "libigl the one within 2.5 mm" in text
    # a difference within twice the estimate's own standard error is not significant
    text = tables.scan_disagreement(_scan_record((-0.0025, -0.05, 0.0057, 0.001), (0.0018, -0.05), [big, small]))
    assert "For k1 the difference (-0.0043) is within twice" in text
    # a neighbourhood with too few vertices has no jet, and says so
    text = tables.scan_disagreement(_scan_record((-0.03, -0.02, 0.001, 0.001), (-0.031, -0.056), [
        (7.0, 42, -0.028, -0.043), (3.5, 7, None, None)]))
    assert "within 3.5 mm, 7 vertices, cannot be fitted" in text and "not resolved here" in text
