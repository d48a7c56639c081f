"""The exploration file: every shipped file parses, defaults, and each bad input's message."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from tests._explore_helpers import exact_site, spread_points
from toolkit.explore.merge import DENSITY_QUANTILE, merge_patches
from toolkit.explore.spec import DEFAULT_SITES, ExploreSpecError, parse_explore, validate_explore
from toolkit.explore.touch import explore_mesh, site_scene
from toolkit.mesh import MeshFileError, builtin_mesh
from toolkit.scene import validate_scene

ROOT = Path(__file__).resolve().parents[1]
EXPLORE = ROOT / "experiments" / "explore"
SCENES = ROOT / "experiments" / "scenes"

BASE = """
[mesh]
path = "builtin:ellipsoid"
[sampling]
half_length_mm = 8.0
spacing_mm = 0.5
[sensor]
noise_mm = 0.02
seed = 3
[budget]
sites = 12
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "obj.toml"
    path.write_text(text)
    return path


def test_shipped_files_parse_and_scans_use_the_scene_files_meshes():
    files = sorted(EXPLORE.glob("*.toml"))
    assert [f.stem for f in files] == ["bottle", "ellipsoid", "flake", "pear", "pebble"]
    specs = {f.stem: parse_explore(f) for f in files}
    for name, spec in specs.items():
        assert spec.name == name and spec.strategy == "both"
        assert spec.sensor["noise_mm"] == 0.02  # the targets are at 0.02 mm
        assert spec.budget["sites"] >= 3 and spec.robot is not None
    for name in ("pear", "flake"):  # the same mesh sections as the scene files
        scene_mesh = tomllib.loads((SCENES / f"{name}.toml").read_text())["mesh"]
        assert {k: specs[name].mesh[k] for k in scene_mesh} == scene_mesh
    assert specs["pear"].approach["mode"] == "directions" and specs["bottle"].approach["mode"] == "cone"


def test_defaults(tmp_path):
    spec = parse_explore(write(tmp_path, "[mesh]\npath = \"builtin:pebble\"\n"))
    assert spec.name == "obj" and spec.strategy == "both" and spec.strategies == ("uniform", "active")
    assert spec.approach == {"mode": "normal", "directions": None, "max_angle_deg": None, "cone_axis": None,
                             "cone_half_angle_deg": None, "boundary_margin_mm": 10.0}  # the default half length
    assert spec.budget == {"sites": DEFAULT_SITES, "robot_s": None} and spec.robot is None
    assert spec.sampling == {"half_length_mm": 10.0, "spacing_mm": 0.5, "n_curves": 3, "verify_curves": 0}
    assert spec.merge == {"spacing_mm": 1.0, "poisson_depth": 8, "density_quantile": 0.05, "max_gap_mm": 2.0,
                          "covered_within_mm": 2.0}
    # the scene sections have every key, the scene format's defaults filled in (None: not modelled)
    assert spec.mesh == {"path": "builtin:pebble", "units": "mm", "resolution_mm": 1.5, "noise_mm": 0.0, "noise_seed": 0}
    assert spec.sensor["seed"] == 0 and spec.sensor["noise_mm"] is None and spec.patch["degree"] == 4
    assert "noise_mm" not in spec.scene_sections()["sensor"]


def test_the_merge_defaults_are_merge_patches_own(tmp_path):
    """One default for each merge setting: the spec's ``max_gap_mm`` follows its spacing as
    ``merge_patches``' does, and a ``merge_patches`` call with the spec's spacing alone trims as
    the exploration does."""
    spec = parse_explore(write(tmp_path, "[mesh]\npath = \"builtin:pebble\"\n[merge]\nspacing_mm = 0.75\n"))
    assert spec.merge["max_gap_mm"] == 1.5 and spec.merge["density_quantile"] == DENSITY_QUANTILE
    surface = builtin_mesh("ellipsoid", resolution_mm=1.0).surface
    model = merge_patches([exact_site(surface, p, order=k) for k, p in enumerate(spread_points(surface, 12))],
                          spacing_mm=0.75)
    assert {k: model.params[k] for k in ("spacing_mm", "max_gap_mm", "poisson_depth", "density_quantile")} == \
        {k: spec.merge[k] for k in ("spacing_mm", "max_gap_mm", "poisson_depth", "density_quantile")}
    given = parse_explore(write(tmp_path, "[mesh]\npath = \"builtin:pebble\"\n[merge]\nmax_gap_mm = 3.5\n"))
    assert given.merge["max_gap_mm"] == 3.5


def test_approach_forms_are_normalised(tmp_path):
    spec = parse_explore(write(tmp_path, BASE + "[approach]\ndirections = [[0, 0, -2], [3, 0, 4]]\n"
                               "max_angle_deg = [45, 30]\nboundary_margin_mm = 0\n"))
    assert spec.approach["mode"] == "directions"
    assert np.allclose(spec.approach["directions"], [[0, 0, -1], [0.6, 0, 0.8]])
    assert spec.approach["max_angle_deg"] == [45.0, 30.0] and spec.approach["boundary_margin_mm"] == 0.0
    spec = parse_explore(write(tmp_path, BASE + "[approach]\ncone = {axis = [0, 0, -5], half_angle_deg = 40}\n"))
    assert spec.approach["cone_axis"] == [0.0, 0.0, -1.0] and spec.approach["cone_half_angle_deg"] == 40.0
    assert spec.approach["max_angle_deg"] == [60.0]
    spec = parse_explore(write(tmp_path, BASE + "[robot]\n[explore]\nstrategy = \"active\"\n"))
    assert spec.robot == {"stiffness_n_per_mm": 50.0, "speed_mm_s": 20.0} and spec.strategies == ("active",)


@pytest.mark.parametrize("edit, message", [
    (("[sensor]", "[sensr]"), r"obj.toml: unknown section \[sensr\] \(did you mean 'sensor'\?\)"),
    (("seed = 3", "seed = 3\nnoise_mn = 1"), r"unknown key sensor.noise_mn = 1 \(did you mean 'noise_mm'\?\)"),
    (("sites = 12", "site = 12"), r"unknown key budget.site = 12 \(did you mean 'sites'\?\)"),
    (("spacing_mm = 0.5", "spacing_mm = 0.5\nazimuths_deg = [0, 60, 120]"),
     r"unknown key sampling.azimuths_deg .*\(chosen per site\)"),
    (("[mesh]", "[reference]\npoint = [0, 0, 0]\n[mesh]"), r"unknown section \[reference\].*chosen per site"),
    (("sites = 12", "sites = 2"), r"budget.sites must be an integer >= 3 \(a merged model needs three sites\), got 2"),
    (("sites = 12", "robot_s = 600"), r"budget.robot_s = 600 needs the robot-time model: add a \[robot\] section"),
    (("sites = 12", "robot_s = -1\n[robot]"), r"budget.robot_s must be a positive number \(robot seconds\), got -1"),
    (("spacing_mm = 0.5", "spacing_mm = 9"), r"sampling.spacing_mm = 9 exceeds sampling.half_length_mm = 8.0"),
    (("spacing_mm = 0.5", "spacing_mm = 0.5\nn_curves = 2"), r"sampling.n_curves must be an integer from 3 to 8, got 2"),
    (("seed = 3", "seed = 3\nbending_force_n = 1"), r"sensor.bending_force_n and sensor.bending_error_mm_per_n go together"),
    (("seed = 3", "seed = -3"), r"sensor.seed must be an integer >= 0, got -3"),
    (("path = \"builtin:ellipsoid\"", "units = \"mm\""), r"missing required key mesh.path"),
    (("[budget]", "[approach]\ndirections = [[0, 0, 0]]\n[budget]"), r"approach.directions must be a non-empty list"),
    (("[budget]", "[approach]\ndirections = [[0, 0, -1]]\ncone = {axis = [0, 0, -1], half_angle_deg = 30}\n[budget]"),
     r"approach.directions and approach.cone both set the approaches; give one"),
    (("[budget]", "[approach]\ndirections = [[0, 0, -1]]\nmax_angle_deg = [30, 40]\n[budget]"),
     r"approach.max_angle_deg has 2 entries but approach has 1 directions"),
    (("[budget]", "[approach]\nmax_angle_deg = 30\n[budget]"), r"approach.max_angle_deg = 30 needs approach.directions or"),
    (("[budget]", "[approach]\ncone = {axis = [0, 0, -1]}\n[budget]"), r"approach.cone must be a table \{axis"),
    (("[budget]", "[approach]\nmax_angle_deg = 120\n[budget]"), r"approach.max_angle_deg must be a number in \(0, 90\]"),
    (("[budget]", "[explore]\nstrategy = \"greedy\"\n[budget]"), r"explore.strategy must be 'uniform', 'active' or 'both', got 'greedy'"),
    (("[budget]", "[merge]\npoisson_depth = 20\n[budget]"), r"merge.poisson_depth must be an integer from 4 to 12, got 20"),
    (("[mesh]", "explore = 3\n[mesh]"), r"explore must be a table \[explore\], got 3"),
])
def test_bad_input_messages(tmp_path, edit, message):
    old, new = edit
    assert old in BASE
    with pytest.raises(ExploreSpecError, match=message):
        parse_explore(write(tmp_path, BASE.replace(old, new, 1)))


def test_unreadable_files(tmp_path):
    with pytest.raises(ExploreSpecError, match=r"exploration file not found: .*missing.toml"):
        parse_explore(tmp_path / "missing.toml")
    with pytest.raises(ExploreSpecError, match=r"obj.toml: not valid TOML"):
        parse_explore(write(tmp_path, "[mesh\npath = 1"))


def test_site_scene_is_a_valid_scene_with_its_own_noise_seed(tmp_path):
    spec = validate_explore(tomllib.loads(BASE + "[patch]\ndegree = 5\n[truth]\nlibigl_radius = 3\n"), tmp_path / "x.toml")
    mesh = builtin_mesh("ellipsoid")
    scenes = [validate_scene(site_scene(spec, mesh, np.array([1.0, 2.0, 20.0]), np.array([0, 0, -1.0]),
                                        [0.0, 60.0, 120.0], [0.0, 5.0, -5.0], order), "site")
              for order in (0, 4)]
    assert [s["sensor"]["seed"] for s in scenes] == [3, 7]  # sensor.seed + order
    s = scenes[0]
    assert s["reference"]["point"] == [1.0, 2.0, 20.0] and s["sampling"]["tilts_deg"] == [0.0, 5.0, -5.0]
    assert s["sampling"]["half_length_mm"] == 8.0 and s["patch"]["degree"] == 5 and s["truth"]["libigl_radius"] == 3
    assert s["sensor"]["noise_mm"] == 0.02 and spec.sensor["seed"] == 3  # the spec itself is untouched


def test_the_mesh_is_found_as_a_scene_finds_its_own(tmp_path, scan_path):
    mesh, where = explore_mesh(parse_explore(EXPLORE / "pebble.toml"))
    assert where == "builtin:pebble" and mesh.surface is not None
    pear = scan_path("016_pear_nontextured.ply")
    mesh, where = explore_mesh(parse_explore(EXPLORE / "pear.toml"), meshes_dir=pear.parent)
    assert where == str(pear) and mesh.mm_per_unit == 1000.0
    lost = parse_explore(write(tmp_path, "[mesh]\npath = \"nowhere.ply\"\n"))
    with pytest.raises(MeshFileError, match=r"mesh file 'nowhere.ply' \(mesh.path in .*obj.toml\) not found; tried"):
        explore_mesh(lost, meshes_dir=tmp_path / "meshes")
