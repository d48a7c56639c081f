"""Ctrl-C of a command run in a subprocess, as a terminal sends it, once the test is ready."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from typing import Callable


def ctrl_c_when(cmd: list[str], ready: Callable[[], bool], *, env: dict[str, str], cwd: str | os.PathLike,
                timeout: float = 180.0) -> tuple[int, str, str]:
    """Run ``cmd`` in a process group of its own and, once ``ready()`` holds, send SIGINT to
    the whole group (a terminal's Ctrl-C); return its exit code, stdout and stderr.

    Fails (AssertionError with its output) if the command ends before it is ready, or if
    ``ready`` takes longer than ``timeout`` seconds; the command is killed if it outlives this.
    """
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + timeout
        while not ready():
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, stdout, stderr
