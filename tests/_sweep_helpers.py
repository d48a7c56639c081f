"""Task functions with injected faults for the sweep tests (importable by spawned workers).

The fault and the record of every execution live in the folder named by
``$TOUCHPATCH_SWEEP_FAULTS``: ``calls/<scene id>.<pid>.<n>`` is written at the start of each
execution; ``die-<scene id>`` makes the first execution of that scene kill its process.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

ENV = "TOUCHPATCH_SWEEP_FAULTS"


def counting_task(job: dict[str, Any]) -> dict[str, Any]:
    """:func:`evaluate_job`, recording each execution; dies once where asked."""
    folder = Path(os.environ[ENV])
    calls = folder / "calls"
    calls.mkdir(exist_ok=True)
    n = len(list(calls.glob(f"{job['id']}.*")))
    (calls / f"{job['id']}.{os.getpid()}.{n}").write_text("")
    die = folder / f"die-{job['id']}"
    if die.exists():
        die.unlink()
        os._exit(17)  # a worker process dying mid-scene (no cleanup, like a kill -9)
    from toolkit.sweep.worker import evaluate_job  # here: echo_task's workers start without it

    return evaluate_job(job)


def raising_task(job: dict[str, Any]) -> dict[str, Any]:
    """Raises a bug-like error for scenes of point 1, runs the others."""
    if job["columns"]["point"] == 1:
        raise RuntimeError(f"injected bug in {job['id']}")
    from toolkit.sweep.worker import evaluate_job  # here: echo_task's workers start without it

    return evaluate_job(job)


def echo_task(job: dict[str, Any]) -> dict[str, Any]:
    """A cheap job, ``{"scene_id": id, "y": x * x}``, after sleeping ``job["sleep"]`` s (default 0).

    With ``$TOUCHPATCH_SWEEP_FAULTS`` set it records each execution like :func:`counting_task`
    and its process id as ``pids/<pid>``; ``die-<id>`` kills the process at the first execution
    of that job, ``always-die-<id>`` at every execution.
    """
    if os.environ.get(ENV):
        folder = Path(os.environ[ENV])
        for sub in ("calls", "pids"):
            (folder / sub).mkdir(exist_ok=True)
        n = len(list((folder / "calls").glob(f"{job['id']}.*")))
        (folder / "calls" / f"{job['id']}.{os.getpid()}.{n}").write_text("")
        (folder / "pids" / str(os.getpid())).write_text("")
        die = folder / f"die-{job['id']}"
        if die.exists() or (folder / f"always-die-{job['id']}").exists():
            die.unlink(missing_ok=True)
            time.sleep(0.2)  # dying mid-job, once the worker has reported what it finished before
            os._exit(17)
    time.sleep(float(job.get("sleep", 0.0)))
    return {"scene_id": job["id"], "y": float(job["x"]) ** 2}
