"""Start-up of the ``touchpatch`` command line (issue 17 targets), printed.

Wall times of fresh interpreters, each running the console script's entry point
(``toolkit.cli.main``) as ``touchpatch`` does:

- ``touchpatch --help``: target under 0.3 s;
- ``touchpatch run experiments/scenes/bottle_neck.toml`` (the built-in bottle's neck, thesis
  Table 3.1): target under 1.3 s, of which the pipeline itself (the scene's own ``timing``
  total) is about 0.14 s;
- and, for scale, an interpreter that does nothing (``python -c pass``) and one that imports
  numpy only.

Medians of ``--runs`` runs (at least 5), the commands interleaved so that a noisy spell on the
shared machine slows them alike. With ``--against DIR`` the same commands run, interleaved,
with ``DIR``'s ``toolkit`` (another checkout, e.g. the code before the change) and the ratios
are printed. Then the top offenders of ``python -X importtime`` for each command: the
packages whose own import time is largest, summed over their modules.

    python benchmarks/bench_startup.py [--runs N] [--against DIR] [--top N]
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "experiments" / "scenes" / "bottle_neck.toml"
TARGETS_S = {"touchpatch --help": 0.3, "touchpatch run bottle_neck": 1.3}
#: What the console script ``touchpatch`` runs (pyproject's ``toolkit.cli:main``).
ENTRY = "import sys; from toolkit.cli import main; sys.exit(main(sys.argv[1:]))"
COMMANDS = {
    "python -c pass": ["-c", "pass"],
    "python -c 'import numpy'": ["-c", "import numpy"],
    "touchpatch --help": ["-c", ENTRY, "--help"],
    "touchpatch run bottle_neck": ["-c", ENTRY, "run", str(SCENE)],
}
IMPORTTIME = re.compile(r"import time:\s+(\d+) \|\s+\d+ \|\s*(\S+)")


def _env(code_root: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(code_root), *filter(None, [env.get("PYTHONPATH")])])
    return env


def wall_s(argv: list[str], env: dict[str, str], cwd: str) -> float:
    """Wall time of one fresh interpreter running ``argv``, s; a failed command is an error."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, *argv], env=env, cwd=cwd, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{argv} exited {proc.returncode}: {proc.stderr.strip()[-500:]}")
    return elapsed


def top_imports(argv: list[str], env: dict[str, str], cwd: str, top: int) -> tuple[list[tuple[str, float]], float]:
    """The ``top`` packages by own import time (summed over their modules), ms, and the total, ms."""
    proc = subprocess.run([sys.executable, "-X", "importtime", *argv], env=env, cwd=cwd,
                          capture_output=True, text=True)
    own: collections.Counter[str] = collections.Counter()
    for line in proc.stderr.splitlines():
        m = IMPORTTIME.match(line)
        if m:
            own[m.group(2).split(".")[0]] += int(m.group(1))
    return [(name, us / 1e3) for name, us in own.most_common(top)], sum(own.values()) / 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7, help="runs per command (at least 5; default 7)")
    ap.add_argument("--against", metavar="DIR", default=None,
                    help="also time the commands with DIR's toolkit (a checkout root), side by side")
    ap.add_argument("--top", type=int, default=8, help="packages listed per command from -X importtime (default 8)")
    args = ap.parse_args()
    if args.runs < 5:
        ap.error("--runs must be at least 5")
    roots = {"this": ROOT}
    if args.against:
        against = Path(args.against).resolve()
        if not (against / "toolkit" / "cli.py").is_file():
            ap.error(f"--against {against}: no toolkit/cli.py there")
        roots["against"] = against

    times: dict[tuple[str, str], list[float]] = collections.defaultdict(list)
    with tempfile.TemporaryDirectory(prefix="bench_startup-") as cwd:  # commands write where they run
        for name, argv in COMMANDS.items():  # one warm-up each: the file cache, not the code, is cold
            for root in roots.values():
                wall_s(argv, _env(root), cwd)
        for _ in range(args.runs):
            for name, argv in COMMANDS.items():
                for label, root in roots.items():
                    times[name, label].append(wall_s(argv, _env(root), cwd))

        print(f"Start-up wall times, s: medians of {args.runs} runs (min-max), {sys.executable}")
        header = f"{'command':30s} {'this':>20s} {'target':>7s}"
        if "against" in roots:
            header += f" {'against':>20s} {'ratio':>6s}"
        print(header)
        print("-" * len(header))
        ok = True
        for name in COMMANDS:
            this = times[name, "this"]
            med = statistics.median(this)
            target = TARGETS_S.get(name)
            line = f"{name:30s} {med:8.3f} ({min(this):.2f}-{max(this):.2f})"
            line += f" {target:7.2f}" if target else f" {'':7s}"
            if target:
                ok &= med < target
            if "against" in roots:
                other = times[name, "against"]
                line += f" {statistics.median(other):8.3f} ({min(other):.2f}-{max(other):.2f})"
                line += f" {statistics.median(other) / med:5.1f}x"
            print(line)
        print(f"targets {'met' if ok else 'NOT met'} (medians)")
        if "against" in roots:
            print(f"against = {roots['against']}; ratio = against / this")

        for name in ("touchpatch --help", "touchpatch run bottle_neck"):
            for label, root in roots.items():
                ranked, total = top_imports(COMMANDS[name], _env(root), cwd, args.top)
                print(f"\n{name} ({label}): python -X importtime, own time by package, ms (all imports {total:.0f} ms)")
                for package, ms in ranked:
                    print(f"  {package:24s} {ms:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
