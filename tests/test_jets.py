"""Osculating jets against exact geometry."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit import analytic
from toolkit.jets import osculating_jet


@pytest.mark.parametrize(("degree", "rtol"), [(2, 3e-2), (4, 2e-3)])  # a quadric over +-8 mm of r = 30 is biased
def test_osculating_jet_on_exact_sphere(degree: int, rtol: float):
    sphere = analytic.Sphere(30.0)
    p = analytic.project_to_surface(sphere, np.array([[5.0, 3.0, 30.0]]))[0]
    curves = analytic.exact_curves(sphere, p, (0, 60, 120), None, 8.0, 41)
    jet = osculating_jet(np.vstack([c.points for c in curves]), p, p / np.linalg.norm(p), degree)
    assert jet["k1"] == pytest.approx(-1 / 30, rel=rtol) and jet["k2"] == pytest.approx(-1 / 30, rel=rtol)
    assert jet["k1"] >= jet["k2"]
    normal_err = np.degrees(np.arccos(np.clip(jet["normal"] @ p / np.linalg.norm(p), -1, 1)))
    assert normal_err < 0.05
