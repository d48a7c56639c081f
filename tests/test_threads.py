"""The one-thread limits of the numerical libraries (toolkit.execution.threads): the command
line bounds every BLAS it loads, and a limit reaches the libraries loaded before it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import pytest

from toolkit.execution import threads

ROOT = Path(__file__).resolve().parents[1]

#: A command of the command line that loads numpy and scipy's BLAS and prints their threads.
PROBE = textwrap.dedent("""
    import argparse, json
    import toolkit.cli as cli

    def probe(args):
        import numpy, scipy.linalg  # (their OpenBLAS libraries load here, after main began)
        from threadpoolctl import threadpool_info
        print(json.dumps(sorted({d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"})))
        return 0

    class Parser:
        def parse_args(self, argv):
            return argparse.Namespace(func=probe)

    cli.build_parser = Parser
    raise SystemExit(cli.main([]))
""")


def _probe(**env: str) -> list[int]:
    clean = {k: v for k, v in os.environ.items() if k not in (*threads.BLAS_ENV, "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, env={**clean, "PYTHONPATH": str(ROOT), **env},
                         capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: one thread either way")
def test_the_command_line_runs_the_blas_libraries_it_loads_with_one_thread():
    # a limit entered when main starts reaches no library (none is loaded yet): the variables
    # BLAS libraries read when they load do; one the user set is kept
    assert _probe() == [1]
    assert _probe(OPENBLAS_NUM_THREADS="2") == [2]


def test_a_controller_is_made_again_once_modules_were_imported(monkeypatch):
    first = threads._controller()
    assert threads._controller() is first  # kept while nothing new is imported
    monkeypatch.setitem(sys.modules, "_touchpatch_probe_module", types.ModuleType("_touchpatch_probe_module"))
    again = threads._controller()
    assert again is not first and threads._controller() is again
