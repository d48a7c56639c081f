"""The regularisation study: the true surface's TAGC against closed forms, the study's task on
the bottle neck (lambda 0 is the plain fit, the TAGC falls with lambda, a cell re-runs from its
scene file) and its report section."""

from __future__ import annotations

import json

import numpy as np
import pytest

from toolkit import analytic
from toolkit.estimate import estimate_curvature
from toolkit.geometry import orthonormal_basis
from toolkit.mesh import builtin_surface
from toolkit.patch import fit_patch
from toolkit.report import Report
from toolkit.scene import run_scene, scene_toml
from toolkit.studies import Config, simulate
from toolkit.studies.common import BOTTLE
from toolkit.studies.regularisation import (
    MONOTONE_RTOL, REG_DEGREES, REG_WEIGHTS, build_regularisation, graph_over_frame, outside_ring, regularisation_scene,
    regularisation_task, regularisation_tasks, tagc_rise, true_tagc,
)


def _frame(point: np.ndarray, normal: np.ndarray) -> np.ndarray:
    e1, e2 = orthonormal_basis(normal)
    f = np.eye(4)
    f[:3, 0], f[:3, 1], f[:3, 2], f[:3, 3] = e1, e2, normal, point
    return f


def _disk(radius: float, h: float) -> np.ndarray:
    n = int(np.ceil(radius / h))
    g = np.arange(-n, n + 1) * h
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    return xy[np.hypot(xy[:, 0], xy[:, 1]) <= radius]


def test_true_tagc_of_a_sphere_cap_and_a_paraboloid_disk_match_closed_forms():
    # Over a disk of radius a in the tangent plane, the integral of |K| dA is the area of the
    # Gauss image: sphere of radius R: 2 pi (1 - sqrt(1 - a^2 / R^2)); paraboloid
    # z = k r^2 / 2: 2 pi (1 - 1 / sqrt(1 + k^2 a^2)). The lattice's boundary error at
    # h = a / 120 is below 0.3 % (measured -0.05 % and -0.04 %).
    R, a, h = 30.0, 12.0, 0.1
    normal = analytic.unit(np.array([0.3, -0.55, 0.78]))  # an odd tilt, not the pole
    frame = _frame(R * normal, normal)
    sphere = analytic.Sphere(R)
    xy = _disk(a, h)
    assert true_tagc(sphere, frame, xy, h) == pytest.approx(2 * np.pi * (1 - np.sqrt(1 - a**2 / R**2)), rel=3e-3)
    z, _ = graph_over_frame(sphere, frame, xy)
    np.testing.assert_allclose(z, np.sqrt(R**2 - np.sum(xy**2, axis=1)) - R, atol=1e-9)

    k = 0.05
    paraboloid = analytic.PolynomialGraph({(2, 0): k / 2, (0, 2): k / 2})
    assert true_tagc(paraboloid, np.eye(4), xy, h) == pytest.approx(2 * np.pi * (1 - 1 / np.sqrt(1 + k**2 * a**2)), rel=3e-3)


def test_true_tagc_sums_what_the_patch_tagc_sums():
    # A surface equal to a fitted patch (its polynomial, posed in the patch's frame): heights
    # and TAGC on the patch's own grid are the patch's, to rounding.
    surface = builtin_surface("saddle")
    p = analytic.project_to_surface(surface, np.array([[2.0, 1.0, 0.0]]), direction=np.array([0, 0, 1.0]))[0]
    curves = analytic.exact_curves(surface, p, (10.0, 70.0, 130.0), (4.0, -6.0, 8.0), half_length=10.0, n_points=19)
    patch = fit_patch(curves, estimate_curvature(curves, p), degree=5, tagc_weight=0.3)
    same = analytic.Posed(analytic.PolynomialGraph(patch.coefficients), patch.frame[:3, :3], patch.frame[:3, 3])
    z, _ = graph_over_frame(same, patch.frame, patch.grid)
    np.testing.assert_allclose(z, patch.height(patch.grid[:, 0], patch.grid[:, 1]), atol=1e-10)
    assert true_tagc(same, patch.frame, patch.grid, patch.grid_spacing) == pytest.approx(patch.tagc, rel=1e-9)


def test_graph_over_frame_rejects_bad_input_and_lines_that_miss_the_surface():
    sphere = analytic.Sphere(10.0)
    frame = _frame(np.array([0, 0, 10.0]), np.array([0, 0, 1.0]))
    with pytest.raises(ValueError, match=r"\(n, 2\) points"):
        graph_over_frame(sphere, frame, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="did not converge"):
        graph_over_frame(sphere, frame, np.array([[0.0, 0.0], [15.0, 0.0]]))  # 15 mm off: no sphere below


def test_outside_ring_lies_between_the_domain_and_its_scaled_copy():
    square = np.array([[-1.0, -1], [1, -1], [1, 1], [-1, 1]]) * 10
    ring = outside_ring(square, 0.5, 1.3)
    m = np.max(np.abs(ring), axis=1)  # the square's "radius"; its edges may count either way
    assert np.all(m >= 10.0) and np.all(m <= 13.0)
    assert len(ring) == pytest.approx((26.0**2 - 20.0**2) / 0.5**2, rel=0.05)
    with pytest.raises(ValueError, match="scale must be > 1"):
        outside_ring(square, 0.5, 1.0)


@pytest.fixture(scope="module")
def bottle_runs() -> dict[str, dict]:
    """The study's bottle-neck tasks of the quick settings (noise 0 and 0.05 mm), run here."""
    return {t.key: regularisation_task(**t.params) for t in regularisation_tasks(Config(quick=True))
            if t.key.startswith("reg-bottle-neck-")}


def _fit(run: dict, degree: int, lam: float) -> dict:
    return next(f for f in run["fits"] if f["degree"] == degree and f["lambda"] == lam)


def test_the_task_fits_every_degree_and_lambda_to_one_sensing(bottle_runs):
    assert sorted(bottle_runs) == ["reg-bottle-neck-n0-s1", "reg-bottle-neck-n0.05-s1"]
    for run in bottle_runs.values():
        assert run["status"] == "ok"
        assert [(f["degree"], f["lambda"]) for f in run["fits"]] == [(d, w) for d in REG_DEGREES for w in REG_WEIGHTS]
        assert all(f["status"] == "ok" and f["converged"] and f["cpu_s"] > 0 for f in run["fits"])
        assert run["grid_points"] > 1000 and run["ring_points"] > 500


def test_lambda_zero_is_the_plain_fit_and_lambda_03_the_scenes_own_patch(bottle_runs):
    run = bottle_runs["reg-bottle-neck-n0.05-s1"]
    sim = simulate(run["scene"], {"jets": False, "libigl": False, "validation": False, "truth_curves": False})
    for lam, row in ((0.0, "plain"), (0.3, "regularised")):
        cell, ref = _fit(run, 4, lam), sim["patches"][row]
        assert (cell["tagc"], cell["err_data"], cell["err_verify"]) == (ref["tagc"], ref["err_data"], ref["err_verify"])
    assert all(_fit(run, d, 0.0)["method"] == "lstsq" and _fit(run, d, 0.0)["iterations"] == 0 for d in REG_DEGREES)


def test_tagc_does_not_increase_with_lambda(bottle_runs):
    # Exact for global minima (see tagc_rise); on the bottle every local minimum keeps it too,
    # within the minimiser's relative tolerance (1e-7 on the objective; slack 1e-6). (In the
    # full study 3 of 132 sequences, all on the ellipsoid, rise: the report says so.)
    for run in bottle_runs.values():
        assert all(rise <= MONOTONE_RTOL for rise in tagc_rise(run["fits"]).values())
    assert tagc_rise([{"degree": 4, "lambda": 0.0, "tagc": 1.0, "status": "ok"},
                      {"degree": 4, "lambda": 0.1, "tagc": 1.01, "status": "ok"}]) == {4: pytest.approx(0.01)}


def test_noise_free_errors_against_the_true_surface(bottle_runs):
    run = bottle_runs["reg-bottle-neck-n0-s1"]
    # The bottle's true TAGC over the Table 3.1 domain: about 0.25 (issue 14).
    assert run["tagc_true"] == pytest.approx(0.25, abs=0.01)
    # The plain degree-4 patch is within 0.05 mm of the exact surface over its domain on
    # average (measured 0.023 mm: the estimate's curvature and frame error and the terms
    # beyond degree 4 over +-12 mm); every regularised cell within 0.25 mm (2 % of the
    # half length), and outside the domain each is further off than inside.
    assert _fit(run, 4, 0.0)["err_inside"] < 0.05
    for f in run["fits"]:
        if f["lambda"] > 0:
            assert f["err_inside"] < 0.25 and f["err_outside"] > f["err_inside"]


def test_one_cell_reruns_from_its_scene_file(bottle_runs, tmp_path):
    run = bottle_runs["reg-bottle-neck-n0.05-s1"]
    cell = _fit(run, 5, 1.0)
    scene = json.loads(json.dumps(run["scene"]))
    scene["patch"].update(degree=5, tagc_weight=1.0)
    path = tmp_path / "cell.toml"
    path.write_text(scene_toml(scene), encoding="utf-8")
    got = run_scene(path)["patches"]["regularised"]
    assert (got["tagc"], got["err_data"], got["err_verify"]) == (cell["tagc"], cell["err_data"], cell["err_verify"])


def test_a_scene_without_an_exact_surface_is_a_recorded_error(tmp_path):
    scene = regularisation_scene(BOTTLE, 0.0, 1)
    scene["mesh"] = {"path": str(tmp_path / "missing.ply")}
    out = regularisation_task(scene, "missing")
    assert out["status"] == "error" and "missing.ply" in out["error"]


def test_report_section_states_the_best_lambda(bottle_runs, tmp_path):
    report = Report("regularisation", tmp_path)
    summary = build_regularisation(report, bottle_runs, Config(quick=True))
    run = bottle_runs["reg-bottle-neck-n0.05-s1"]
    best = min(REG_WEIGHTS, key=lambda w: _fit(run, 4, w)["err_inside"])
    assert summary["best"]["bottle neck@0.05@d4"]["inside"] == best
    text = " ".join(summary["findings"])
    assert f"lambda {best:g} ({_fit(run, 4, best)['err_inside']:.4f} mm) at noise 0.05 mm" in text
    assert "lambda = 0.3 gives" in text and f"{run['tagc_true']:.3f}" in text
    for name in ("regularisation_bottle-neck", "regularisation_best"):
        for col in report.tables[name]["columns"]:
            if col.key.startswith(("in", "out", "err", "spread")):
                assert col.header.endswith("(mm)"), col.header
    assert {"regularisation_errors", "regularisation_tagc"} <= set(report.figures)
    report.write()
    assert (tmp_path / "tables" / "regularisation_cells.csv").is_file()
