"""Shared fixtures: the real-scan folder and a few built-in meshes (built once per session)."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
from hypothesis import settings
from threadpoolctl import threadpool_limits

from toolkit.mesh import Mesh, builtin_mesh

# Hypothesis's per-example deadline (200 ms) measures the machine's load, not the code: on
# the shared 2-core machines a framing example went over it once under a mutation run. The
# example counts stay as each test sets them.
settings.register_profile("touchpatch", deadline=None)
settings.load_profile("touchpatch")

# A shell without job control starts a background job (``pytest ... &``, some CI runners) with
# SIGINT ignored, and the commands the Ctrl-C tests start would inherit that and never see
# their Ctrl-C: give this process Python's own handler, which an exec resets to the default.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# As the CLI does: single-threaded BLAS (small matrices; threads only contend on 2 cores).
threadpool_limits(limits=1, user_api="blas")

MESHES_DIR = Path(os.environ.get("TOUCHPATCH_MESHES", Path(__file__).resolve().parents[2] / "shared" / "meshes"))


@pytest.fixture(scope="session")
def scan_path():
    """Path of a real scan in the shared meshes folder; skips when the folder or file is missing."""

    def get(name: str) -> Path:
        path = MESHES_DIR / name
        if not path.is_file():
            pytest.skip(f"real scan {name} not found in {MESHES_DIR} (set TOUCHPATCH_MESHES to the shared meshes folder)")
        return path

    return get


@pytest.fixture(scope="session")
def ellipsoid() -> Mesh:
    return builtin_mesh("ellipsoid")


@pytest.fixture(scope="session")
def fine_ellipsoid() -> Mesh:
    return builtin_mesh("ellipsoid", resolution_mm=0.75)


@pytest.fixture(scope="session")
def fine_torus() -> Mesh:
    return builtin_mesh("torus", resolution_mm=0.75)
