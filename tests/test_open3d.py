"""The Open3D import (toolkit._open3d): libusb loaded first, and Open3D's plotly viewer (plotly
and Dash, about 40% of Open3D's import time) loaded only when it is used."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import json, sys
from toolkit._open3d import o3d
before = sorted(m for m in sys.modules if m.split(".")[0] in ("dash", "plotly"))
raycast = o3d.t.geometry.RaycastingScene()  # what the toolkit uses Open3D for still works
cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
fig = o3d.visualization.get_plotly_fig([cloud])  # the viewer, loaded now
viewer = sys.modules["open3d.visualization.draw_plotly"]
print(json.dumps({"before": before, "figure": type(fig).__name__, "traces": len(fig.data),
                  "viewer_file": getattr(viewer, "__file__", None), "dash": "dash" in sys.modules}))
"""


def test_open3d_imports_without_its_plotly_viewer_which_still_works_on_first_use():
    proc = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True, text=True, check=True)
    result = json.loads(proc.stdout.splitlines()[-1])
    assert result["before"] == []  # no plotly nor Dash at import
    assert result["figure"] == "Figure" and result["traces"] == 1
    assert result["viewer_file"].endswith("open3d/visualization/draw_plotly.py") and result["dash"]
