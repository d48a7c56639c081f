"""The site record of an exploration: its patch is the fitted patch, and it stores exactly."""

from pathlib import Path

import numpy as np
import pytest

from toolkit.explore.site import SitePatch
from toolkit.scene import configured_sensor, load_scene_mesh, parse_scene, resolve_mesh_path, run_pipeline

SCENE = Path(__file__).resolve().parents[1] / "experiments" / "scenes" / "bottle_neck.toml"


@pytest.fixture(scope="module")
def fitted():
    scene = parse_scene(SCENE)
    mesh = load_scene_mesh(scene["mesh"], resolve_mesh_path(scene))
    run = run_pipeline(scene, mesh, configured_sensor(scene, mesh), libigl=False, validation=False)
    e, p = run.estimate, run.regularised
    pts = np.vstack([c.points for c in run.data])
    site = SitePatch("s0", 0, "uniform", e.reference, run.approach, p.frame, e.k1, e.k2, e.k1_std, e.k2_std,
                     e.normal_std, p.coefficients, p.domain, tuple(c.points for c in run.data),
                     float(np.sqrt(np.mean(p.residuals(pts) ** 2))))
    return site, p


def test_site_patch_is_the_fitted_patch(fitted):
    site, patch = fitted
    xy = np.random.default_rng(0).uniform(-8, 8, (200, 2))
    assert np.max(np.abs(site.height(xy[:, 0], xy[:, 1]) - patch.height(xy[:, 0], xy[:, 1]))) < 1e-12
    points, normals = site.surface_points(xy)
    assert np.max(np.abs(patch.residuals(points))) < 1e-12  # world points lie on the patch
    # the normal is the gradient's: a small step along the surface stays orthogonal to it
    eps = 1e-5
    step, _ = site.surface_points(xy + [eps, 0])
    assert np.max(np.abs(np.sum((step - points) * normals, axis=1))) < 1e-8
    assert np.allclose(site.surface_points([[0.0, 0.0]])[1][0], site.normal, atol=1e-12)
    assert site.normal @ site.approach < -0.99  # outward: against the approach


def test_site_patch_round_trips_and_names_a_bad_row(fitted):
    site, _ = fitted
    back = SitePatch.from_row(site.to_row())
    assert back.coefficients == site.coefficients
    assert all(np.array_equal(a, b) for a, b in zip(back.curves, site.curves))
    assert np.array_equal(back.frame, site.frame) and back.k1_std == site.k1_std
    row = site.to_row()
    row["frame"] = row["frame"][:3]
    with pytest.raises(ValueError, match="site 's0'.*frame"):
        SitePatch.from_row(row)
    del row["k1"]
    with pytest.raises(ValueError, match="site 's0': not a site row"):
        SitePatch.from_row(row)
