#!/usr/bin/env python3
"""Set up and run touchpatch on a fresh machine that has only ``python3``.

    python3 dev.py demo     # create .venv if missing, install, run the main job (touchpatch reproduce,
                            # its report under ./reports of the folder it is run from)
    python3 dev.py test     # create .venv if missing, install, run the test suite

Extra arguments after the command are passed on (to ``touchpatch`` or ``pytest``).
The virtual environment is (re)installed whenever ``pyproject.toml`` changes.
Open3D needs the shared library ``libusb-1.0.so.0``; the ``libusb-package`` wheel
(a dependency) ships it and ``toolkit`` loads it before Open3D, so no system package
is required.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PYTHON = BIN / "python"
STAMP = VENV / ".touchpatch-installed"


def _run(*cmd: str | os.PathLike) -> None:
    print("+", " ".join(str(c) for c in cmd), flush=True)
    subprocess.run([str(c) for c in cmd], check=True, cwd=ROOT)


def _create_venv() -> None:
    try:
        _run(sys.executable, "-m", "venv", VENV)
        return
    except subprocess.CalledProcessError:
        shutil.rmtree(VENV, ignore_errors=True)
    # Debian splits ensurepip into python3-venv; install it when we are allowed to.
    if shutil.which("apt-get") and hasattr(os, "geteuid") and os.geteuid() == 0:
        version = f"python{sys.version_info.major}.{sys.version_info.minor}-venv"
        _run("apt-get", "update", "-qq")
        _run("apt-get", "install", "-y", "-qq", "python3-venv", version)
        _run(sys.executable, "-m", "venv", VENV)
        return
    sys.exit(
        "dev.py: 'python3 -m venv' failed and apt-get is not available as root; "
        "install the python3-venv package and run again."
    )


def ensure_environment() -> None:
    """Create ``.venv`` and install touchpatch with its test extras when missing or stale."""
    wanted = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if PYTHON.exists() and STAMP.exists() and STAMP.read_text().strip() == wanted:
        return
    if not PYTHON.exists():
        _create_venv()
    _run(PYTHON, "-m", "pip", "install", "-q", "--upgrade", "pip")
    _run(PYTHON, "-m", "pip", "install", "-q", "-e", f"{ROOT}[test]")
    STAMP.write_text(wanted)


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in {"demo", "test"}:
        print(__doc__)
        return 2
    ensure_environment()
    command, rest = argv[0], argv[1:]
    if command == "demo":  # in the folder it is run from: its reports go under ./reports there
        return subprocess.run([str(BIN / "touchpatch"), "reproduce", *rest]).returncode
    # the tests from the checkout (pytest's settings and the test paths are relative to it)
    return subprocess.run([str(PYTHON), "-m", "pytest", "-q", *rest], cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
