"""Provenance of a run: which code, on which machine, when, how it was started and on what.

:func:`collect` returns a JSON-ready dict (``numbers.json`` key ``provenance``);
:func:`describe` turns it into short ``(label, text)`` lines for the HTML and Markdown.
Nothing here imports the libraries it reports on (their versions come from
:mod:`importlib.metadata`), and a missing git or a folder that is not a checkout is recorded
as such, never an error.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata as _md
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any, Sequence

#: Distributions whose versions are recorded: label -> distribution name.
LIBRARIES = {"numpy": "numpy", "scipy": "scipy", "Open3D": "open3d", "libigl": "libigl", "trimesh": "trimesh",
             "matplotlib": "matplotlib"}
NOT_A_CHECKOUT = "not a git checkout"
GIT_TIMEOUT_S = 5.0
PACKAGE_DIR = Path(__file__).resolve().parent


def _version(dist: str) -> str | None:
    try:
        return _md.version(dist)
    except _md.PackageNotFoundError:
        return None


def _git(*args: str, folder: Path) -> str | None:
    """``git args`` in ``folder``: its stripped output, or None when git is missing, fails or hangs."""
    try:
        out = subprocess.run(["git", *args], cwd=folder, capture_output=True, text=True, timeout=GIT_TIMEOUT_S)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def git_state(folder: str | Path = PACKAGE_DIR) -> dict[str, Any]:
    """The git commit of the checkout holding ``folder`` and whether it differs from it.

    Returns
    -------
    dict
        ``commit`` (40 hex digits, or :data:`NOT_A_CHECKOUT` when ``folder`` is not in a git
        work tree or git is missing), ``dirty`` (bool: tracked files differ from the commit;
        None when not a checkout), ``changed_files`` (int or None) and ``root`` (the work tree,
        or None).
    """
    folder = Path(folder)
    root = _git("rev-parse", "--show-toplevel", folder=folder)
    commit = _git("rev-parse", "HEAD", folder=folder) if root else None
    status = _git("status", "--porcelain", "--untracked-files=no", folder=folder) if commit else None
    if commit is None or status is None:
        return {"commit": NOT_A_CHECKOUT, "dirty": None, "changed_files": None, "root": None}
    changed = [line for line in status.splitlines() if line.strip()]
    return {"commit": commit, "dirty": bool(changed), "changed_files": len(changed), "root": root}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _memory_gb() -> float | None:
    try:
        return round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 1e9, 1)
    except (AttributeError, ValueError, OSError):
        return None


def touchpatch_version() -> str:
    """``toolkit.__version__`` if defined, else the installed ``touchpatch`` metadata, else ``"unknown"``."""
    import toolkit

    return getattr(toolkit, "__version__", None) or _version("touchpatch") or "unknown"


def collect(
    argv: Sequence[str] | None,
    started: _dt.datetime,
    meshes: tuple[str | Path | None, str] = (None, "none"),
) -> dict[str, Any]:
    """Everything that identifies a run, as a JSON-ready dict.

    Parameters
    ----------
    argv : sequence of str or None
        The command line (``sys.argv`` when None).
    started : datetime
        When the run started (naive times are taken as local time); stored in UTC, ISO 8601.
    meshes : (folder, source)
        The real-scan folder used (None: built-in meshes only) and where it came from, as
        returned by :func:`toolkit.studies.common.find_meshes`.

    Returns
    -------
    dict
        ``touchpatch`` (``version``, ``commit``, ``dirty``, ``changed_files``, ``source``: the
        package's folder), ``python``, ``libraries`` (label -> version or None when not
        installed), ``machine`` (``hostname``, ``os``, ``cpu``, ``logical_cores``,
        ``memory_gb``), ``started_utc``, ``command`` (``argv`` list and ``line``, shell-quoted),
        ``cwd``, ``meshes`` (``folder``, ``source``) and ``wall_s`` (None here: the caller
        fills it at the end of the run).
    """
    argv = list(sys.argv if argv is None else argv)
    git = git_state(PACKAGE_DIR)
    folder, source = meshes
    return {
        "touchpatch": {"version": touchpatch_version(), "commit": git["commit"], "dirty": git["dirty"],
                       "changed_files": git["changed_files"], "source": str(PACKAGE_DIR)},
        "python": platform.python_version(),
        "libraries": {label: _version(dist) for label, dist in LIBRARIES.items()},
        "machine": {"hostname": platform.node(), "os": platform.platform(), "cpu": _cpu_model(),
                    "logical_cores": os.cpu_count(), "memory_gb": _memory_gb()},
        "started_utc": started.astimezone(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": {"argv": argv, "line": shlex.join(argv)},
        "cwd": os.getcwd(),
        "meshes": {"folder": str(folder) if folder else None, "source": source},
        "wall_s": None,
    }


def code_label(prov: dict[str, Any]) -> str:
    """``"touchpatch 0.1.0, commit 1a2b3c4d5e6f (dirty)"``: the code in one phrase."""
    tp = prov["touchpatch"]
    if tp["commit"] == NOT_A_CHECKOUT:
        return f"touchpatch {tp['version']} ({NOT_A_CHECKOUT})"
    dirty = f" (dirty: {tp['changed_files']} changed file(s))" if tp["dirty"] else " (clean)"
    return f"touchpatch {tp['version']}, commit {tp['commit'][:12]}{dirty}"


def describe(prov: dict[str, Any]) -> list[tuple[str, str]]:
    """Short ``(label, text)`` lines of a :func:`collect` dict, for reports."""
    m = prov["machine"]
    libs = ", ".join(f"{k} {v or 'not installed'}" for k, v in prov["libraries"].items())
    mem = f", {m['memory_gb']:g} GB" if m["memory_gb"] is not None else ""
    wall = f"; wall time {prov['wall_s']:.1f} s" if prov.get("wall_s") is not None else ""
    scans = prov["meshes"]
    return [
        ("code", f"{code_label(prov)}, from {prov['touchpatch']['source']}"),
        ("libraries", f"Python {prov['python']}, {libs}"),
        ("machine", f"{m['hostname']}: {m['os']}, {m['cpu']}, {m['logical_cores']} logical cores{mem}"),
        ("run", f"started {prov['started_utc']}{wall}"),
        ("command", prov["command"]["line"]),
        ("working directory", prov["cwd"]),
        ("real scans", f"{scans['folder']} (from {scans['source']})" if scans["folder"]
         else "none: built-in meshes only (no --meshes, no $TOUCHPATCH_MESHES, no development fallback)"),
    ]
