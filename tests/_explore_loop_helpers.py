"""A slow exploration job for the Ctrl-C tests (importable by spawned workers): each touch
marks its start in the folder ``$MARKS`` and sleeps first, so that the interrupt arrives
while sites are being touched."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from toolkit.explore import run

_real = run.touch_site


def _slow_touch(*args: Any, **kwargs: Any):
    marks = Path(os.environ["MARKS"])
    (marks / f"start-{os.getpid()}-{time.monotonic_ns()}").write_text("")
    time.sleep(0.4)
    return _real(*args, **kwargs)


def slow_job(job: dict[str, Any]) -> dict[str, Any]:
    """:func:`toolkit.explore.run.explore_job` with every touch slowed and marked."""
    run.touch_site = _slow_touch
    return run.explore_job(job)
