"""Scan registration to touch data (toolkit.registration) on simulated scenes of built-in meshes.

A scene is sensed on a built-in mesh (the robot frame), the mesh is moved by a seeded random
rigid motion G (the "scan" in its scanner frame), and registered back: the true transform
mesh -> robot is G^-1. Tolerances, stated once:

* pose: the error (motion of the contacts' centroid, and rotation) is within 3 reported
  sigma, and within POSE_MM / POSE_DEG;
* validation: every Section 3.4.1 error in the registered frame equals the unmoved one within
  the registration's RMS residual, and the vertex count within SELECTED_RTOL;
* libigl truth at the reference point: within CURVATURE_ATOL 1/mm and NORMAL_DEG.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from toolkit.geometry import rotation_about, to_global, unit
from toolkit.mesh import Mesh, builtin_mesh
from toolkit.registration import (
    Registration, RegistrationError, RegistrationSettings, as_transform, pose_difference, read_pose,
    register_scan, rigid, scan_validation, validate_registered,
)
from toolkit.scene import configured_sensor, run_pipeline, validate_scene
from toolkit.truth import angle_between_deg, libigl_curvature, mesh_validation

POSE_MM, POSE_DEG = 0.25, 0.6
SELECTED_RTOL = 0.02
CURVATURE_ATOL, NORMAL_DEG = 2e-4, 0.5

# the pebble where it bends unevenly, curves of +-15 mm: the pose is determined (condition ~2e3)
PEBBLE = ("pebble", (20.0, 10.0, 10.0), (-1.0, 0.0, -1.0), 15.0)


def _scene(name: str, point, approach, half_length: float, seed: int = 1):
    scene = validate_scene({
        "mesh": {"path": f"builtin:{name}"},
        "reference": {"point": list(point), "approach": list(approach)},
        "sampling": {"azimuths_deg": [0, 60, 120], "tilts_deg": [0, 10, -10], "half_length_mm": half_length,
                     "spacing_mm": 0.5},
        "sensor": {"noise_mm": 0.02, "seed": seed},
    })
    mesh = builtin_mesh(name)
    run = run_pipeline(scene, mesh, configured_sensor(scene, mesh, 1), libigl=False, validation=False)
    return mesh, run


def _motion(seed: int, max_deg: float = 30.0, max_mm: float = 50.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rigid(rotation_about(unit(rng.normal(size=3)), np.radians(rng.uniform(0.3, 1.0) * max_deg)),
                 rng.uniform(-max_mm, max_mm, 3))


def _off(seed: int, deg: float, mm: float) -> np.ndarray:
    """A rigid error of ``deg`` about a random axis and ``mm`` along a random direction."""
    rng = np.random.default_rng(1000 + seed)
    return rigid(rotation_about(unit(rng.normal(size=3)), np.radians(deg)), mm * unit(rng.normal(size=3)))


def _contacts(run) -> np.ndarray:
    return np.vstack([c.points for c in run.data])


@pytest.fixture(scope="module")
def pebble():
    mesh, run = _scene(*PEBBLE)
    unmoved = mesh_validation(mesh, run.data, run.estimate, height=run.regularised).as_dict()
    truth = libigl_curvature(mesh, run.estimate.reference, outward=run.estimate.normal)
    return mesh, run, unmoved, truth


def _check_pose(reg: Registration, motion: np.ndarray, contacts: np.ndarray) -> None:
    err_mm, err_deg = pose_difference(np.linalg.inv(reg.transform), motion, contacts.mean(axis=0))
    assert reg.converged and reg.fitness >= 0.95 and reg.rmse_mm < 0.03  # sensor noise 0.02 mm
    assert err_mm <= 3 * reg.translation_std_mm and err_deg <= 3 * reg.rotation_std_deg, (err_mm, err_deg, reg)
    assert err_mm <= POSE_MM and err_deg <= POSE_DEG


def _check_validation(out: dict, unmoved: dict, truth, reg: Registration) -> None:
    v = out["validation"]
    assert v["n_data_points"] == unmoved["n_data_points"]
    assert v["n_selected"] == pytest.approx(unmoved["n_selected"], rel=SELECTED_RTOL)
    for key in ("error_data_mm", "max_error_data_mm", "error_height_mm", "max_error_height_mm"):
        assert v[key] == pytest.approx(unmoved[key], abs=reg.rmse_mm), key
    lg = out["libigl"]
    assert lg["k1"] == pytest.approx(truth.k1, abs=CURVATURE_ATOL)
    assert lg["k2"] == pytest.approx(truth.k2, abs=CURVATURE_ATOL)
    assert angle_between_deg(lg["normal"], truth.normal) <= NORMAL_DEG
    assert out["registration"]["transform"] == reg.transform.tolist()
    json.dumps(out)  # JSON-ready


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rough_pose_registers_a_moved_scan_back(pebble, seed):
    mesh, run, unmoved, truth = pebble
    motion = _motion(seed)
    scan = Mesh(to_global(motion, mesh.vertices), mesh.faces, name="moved pebble")
    rough = _off(seed, 4.0, 3.0) @ np.linalg.inv(motion)  # a few deg and mm off the truth
    reg = register_scan(scan, _contacts(run), rough_pose=rough)
    _check_pose(reg, motion, _contacts(run))
    assert reg.n_accepted == reg.n_starts == 13 and reg.spread_mm < 0.05 and reg.spread_deg < 0.1
    _check_validation(validate_registered(scan, reg, run.data, run.estimate, run.regularised), unmoved, truth, reg)


@pytest.mark.parametrize("noise_seed", [2, 3])
def test_uncertainty_covers_the_error_under_other_noise(noise_seed):
    mesh, run = _scene(*PEBBLE, seed=noise_seed)
    motion = _motion(10 + noise_seed)
    scan = Mesh(to_global(motion, mesh.vertices), mesh.faces)
    reg = register_scan(scan, _contacts(run), rough_pose=_off(noise_seed, 3.0, 2.0) @ np.linalg.inv(motion))
    _check_pose(reg, motion, _contacts(run))


def test_global_search_registers_without_a_rough_pose(pebble):
    mesh, run, unmoved, truth = pebble
    motion = _motion(7)
    scan = Mesh(to_global(motion, mesh.vertices), mesh.faces)
    reg = register_scan(scan, _contacts(run))
    _check_pose(reg, motion, _contacts(run))
    assert "global search" in reg.why
    _check_validation(validate_registered(scan, reg, run.data, run.estimate, run.regularised), unmoved, truth, reg)
    # the pebble's mirror placements fit at 0.097 mm against the true 0.021 mm: within a looser ratio, they compete
    with pytest.raises(RegistrationError, match=r"ambiguous: \d+ ICP starts fit within 6 x the best residual"):
        register_scan(scan, _contacts(run), settings=RegistrationSettings(ambiguity_ratio=6.0))
    with pytest.raises(RegistrationError, match="too uncertain: RMS pose error .* mm .* deg expected"):
        register_scan(scan, _contacts(run), rough_pose=np.linalg.inv(motion),
                      settings=RegistrationSettings(max_std_mm=0.01))


@pytest.mark.parametrize("case", [
    ("bottle", (30.0, 0.0, 0.0), (-1.0, 0.0, 0.0), 12.0),  # a surface of revolution: spins about its axis
    ("torus", (60.0, 0.0, 4.0), (-1.0, 0.0, 0.0), 15.0),  # the same
    ("pebble", (6.0, -4.0, 20.0), (0.0, 0.0, -1.0), 10.0),  # the studies' point: too gently curved for +-10 mm
])
def test_a_patch_that_slides_along_the_scan_is_degenerate(case):
    mesh, run = _scene(*case)
    motion = _motion(3)
    scan = Mesh(to_global(motion, mesh.vertices), mesh.faces)
    with pytest.raises(RegistrationError, match=r"degenerate: .* condition .* slides along the scan"):
        register_scan(scan, _contacts(run), rough_pose=_off(3, 2.0, 1.0) @ np.linalg.inv(motion))


def test_contacts_of_another_object_do_not_register(pebble):
    mesh, _, _, _ = pebble
    _, saddle = _scene("saddle", (2.0, 1.0, 10.0), (0.0, 0.0, -1.0), 15.0)  # hyperbolic: nowhere on the pebble
    for rough in (np.eye(4), None):
        with pytest.raises(RegistrationError, match="did not converge: .*(not on this scan|do not match this scan)"):
            register_scan(mesh, _contacts(saddle), rough_pose=rough)
    # an ellipsoid's convex patch fits the convex pebble somewhere, but no pose is determined there
    _, ellipsoid = _scene("ellipsoid", (8.0, 5.0, 25.0), (0.0, 0.0, -1.0), 15.0)
    with pytest.raises(RegistrationError, match="degenerate|ambiguous|did not converge"):
        register_scan(mesh, _contacts(ellipsoid), rough_pose=np.eye(4))


def test_a_far_off_rough_pose_is_an_error_not_a_shifted_validation(pebble):
    mesh, run, _, _ = pebble
    motion = _motion(4)
    scan = Mesh(to_global(motion, mesh.vertices), mesh.faces)
    far = _off(4, 90.0, 20.0) @ np.linalg.inv(motion)
    with pytest.raises(RegistrationError, match="rough pose"):
        register_scan(scan, _contacts(run), rough_pose=far)


def test_scan_validation_reads_a_scan_in_metres_and_a_pose_file(pebble, tmp_path):
    mesh, run, unmoved, truth = pebble
    motion = _motion(5)
    path = tmp_path / "scan.ply"
    Mesh(to_global(motion, mesh.vertices) / 1000.0, mesh.faces).trimesh.export(str(path))
    pose_file = tmp_path / "rough.txt"
    rough = _off(5, 3.0, 2.0) @ np.linalg.inv(motion)
    pose_file.write_text("# mesh (mm) -> robot (mm)\n" + "\n".join(" ".join(f"{x:.12g}" for x in row) for row in rough))
    out = scan_validation(str(path), "m", run.data, run.estimate, run.regularised, rough_pose=str(pose_file))
    assert set(out) == {"scan", "rough_pose", "validation", "libigl", "vs_libigl", "registration"}
    assert out["scan"]["mm_per_unit"] == 1000.0 and np.allclose(out["rough_pose"], rough, atol=1e-9)
    reg = out["registration"]
    assert reg["converged"] and reg["rmse_mm"] < 0.03
    assert set(reg["uncertainty"]) == {"translation_std_mm", "rotation_std_deg", "source"}
    for key in ("error_data_mm", "error_height_mm"):
        assert out["validation"][key] == pytest.approx(unmoved[key], abs=reg["rmse_mm"])
    assert out["vs_libigl"]["dk1"] == pytest.approx(run.estimate.k1 - truth.k1, abs=CURVATURE_ATOL)
    # the registration's own output is a valid rough pose file (JSON)
    again = tmp_path / "registration.json"
    again.write_text(json.dumps(reg))
    assert np.allclose(read_pose(again), np.asarray(reg["transform"]))


def test_bad_pose_files_and_transforms_are_named(tmp_path):
    with pytest.raises(ValueError, match="rough pose file .*missing.txt: cannot read"):
        read_pose(tmp_path / "missing.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text("1 0 0 0\n0 1 0 0\n0 0 1 x\n0 0 0 1\n")
    with pytest.raises(ValueError, match=r"bad.txt, line 3: not numbers"):
        read_pose(bad)
    bad.write_text("1 0 0 0\n0 1 0 0\n0 0 0 1\n")
    with pytest.raises(ValueError, match=r"bad.txt must be a \(4, 4\) matrix, got shape \(3, 4\)"):
        read_pose(bad)
    bad.write_text("1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(ValueError, match="bad.txt: expected 4 rows of 4 numbers"):
        read_pose(bad)
    bad.write_text("[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]")
    with pytest.raises(ValueError, match="must be a rotation"):
        read_pose(bad)
    bad.write_text('{"pose": []}')
    with pytest.raises(ValueError, match="without a 'transform' key"):
        read_pose(bad)
    with pytest.raises(ValueError, match=r"rough_pose must be a \(4, 4\) matrix"):
        as_transform(np.eye(3), "rough_pose")
    with pytest.raises(ValueError, match="contacts_mm has NaN"):
        register_scan(builtin_mesh("pebble"), np.full((20, 3), np.nan), rough_pose=np.eye(4))
    with pytest.raises(ValueError, match="RegistrationSettings.noise_mm must be a positive number"):
        RegistrationSettings(noise_mm=0.0)
