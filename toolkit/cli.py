"""The ``touchpatch`` command line.

Each command lives in its own module, which registers its arguments with
``add_cli(subparsers)``. This module knows only the commands' names, modules and help lines
(:data:`COMMANDS`): a command's module, and with it the heavy libraries it needs (Open3D,
trimesh, matplotlib, scipy), is imported when that command is parsed, so ``touchpatch --help``
imports none of them and ``touchpatch run`` only what a run uses.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from dataclasses import dataclass
from typing import Any, Callable, Sequence


@dataclass(frozen=True)
class Command:
    """One ``touchpatch`` command: its name, the module whose ``add_cli`` registers it, its help line."""

    name: str
    module: str
    help: str


#: Every command, in the order ``touchpatch --help`` lists them. The help lines are the ones the
#: modules' ``add_cli`` register (tests/test_cli.py checks they agree).
COMMANDS: tuple[Command, ...] = (
    Command("demo", "toolkit.demo", "estimator and patch on exact analytic curves"),
    Command("run", "toolkit.scene", "run one experiment from a TOML scene file"),
    Command("fit", "toolkit.fit", "estimate and patches on recorded curves (a session folder, session.json or CSV)"),
    Command("plan", "toolkit.plan", "the cheapest sensing plan reaching a target accuracy, simulated on the mesh"),
    Command("reproduce", "toolkit.studies.run",
            "run every study (Tables 3.1-3.3, comparison, trade-off, stability) and write the report"),
    Command("tradeoff", "toolkit.studies.run",
            "speed against accuracy: compute time and sensing strategies' robot seconds"),
    Command("stability", "toolkit.studies.run",
            "extreme cases: accurate / flagged / overconfident / clear error / FAILURE (exit 1 on a FAILURE or crash)"),
    Command("sweep", "toolkit.sweep.cli", "validate over meshes x reference points x settings (local or Dask)"),
    Command("explore", "toolkit.explore.cli",
            "touch an object at many sites, merge the patches into one surface and measure it against the mesh"),
    Command("rig", "toolkit.rig.cli", "physical rig: device emulators and the end-to-end demo"),
)


# ----------------------------------------------------------------------------- option types
# Shared by the commands' modules; here, where importing them costs nothing.


def json_file_option(text: str) -> str:
    """``--json OUT.json`` of ``run``, ``plan``, ``stability --case`` and ``rig demo``: not an
    existing folder, refused by the parser (it was an IsADirectoryError traceback after the run)."""
    if os.path.isdir(os.path.expanduser(text)):
        raise argparse.ArgumentTypeError(f"{text} is a folder; give the JSON file's name")
    return text


def meshes_dir_option(text: str) -> str:
    """``--meshes DIR`` of ``run``, ``plan``, ``sweep`` and ``explore``: an existing folder,
    refused by the parser otherwise (a typo'd folder was silently passed over, as ``reproduce``
    does not)."""
    if not os.path.isdir(os.path.expanduser(text)):
        raise argparse.ArgumentTypeError(f"not a folder: {text}")
    return text


def check_out_folder(out: str | os.PathLike | None, hint: str = "") -> None:
    """``ValueError`` when ``--out`` (of ``plan``, ``sweep``, ``explore``, the studies) names an
    existing file: it must be a folder, new or one to continue (it was a FileExistsError once
    the run had begun); ``hint`` follows the message."""
    if out and os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"--out {out} is a file; give a folder{hint}")


def int_option(least: int, why: str = "") -> Callable[[str], int]:
    """An option type: an integer of at least ``least`` (``why`` in brackets after it in the
    error), refused by the parser before anything runs."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if n < least:
            raise argparse.ArgumentTypeError(f"must be an integer >= {least}{f' ({why})' if why else ''}, got {n}")
        return n
    return parse


def error_text(err: BaseException) -> str:
    """An error's one line: an OSError as its file and reason (``af: File exists``, not
    ``[Errno 17] File exists: 'af'``), anything else as its message."""
    if isinstance(err, OSError) and err.filename is not None and err.strerror:
        return f"{err.filename}: {err.strerror}"
    return str(err)


class _CommandParser(argparse.ArgumentParser):
    """A command's parser, filled in by its module's ``add_cli`` when it first parses or prints help."""

    def __init__(self, *args: Any, command: Command, parsers: dict[str, _CommandParser], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.command = command
        self.loaded = False
        self._parsers = parsers  # every command's parser, by name, shared

    def load(self) -> None:
        """Import the command's module and let its ``add_cli`` add the arguments (once)."""
        if self.loaded:
            return
        module = importlib.import_module(self.command.module)
        module.add_cli(_Registrar(self._parsers, self.command.module))
        if not self.loaded:
            raise RuntimeError(f"{self.command.module}.add_cli did not register the command {self.command.name!r}")

    def parse_known_args(self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None):
        self.load()
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:
        self.load()
        return super().format_usage()

    def format_help(self) -> str:
        self.load()
        return super().format_help()

    def add_subparsers(self, **kwargs: Any) -> argparse._SubParsersAction:
        # A command's own subcommands (``rig emulate``) are ordinary parsers.
        kwargs.setdefault("parser_class", argparse.ArgumentParser)
        return super().add_subparsers(**kwargs)


class _Registrar:
    """What a module's ``add_cli`` sees as the subparsers: it hands out the command parsers
    :data:`COMMANDS` already made, so the module fills them in instead of adding new ones."""

    _SETTABLE = ("description", "epilog", "formatter_class")

    def __init__(self, parsers: dict[str, _CommandParser], module: str) -> None:
        self._parsers = parsers
        self._module = module

    def add_parser(self, name: str, **kwargs: Any) -> _CommandParser:
        parser = self._parsers.get(name)
        if parser is None or parser.command.module != self._module:
            raise RuntimeError(f"{self._module}.add_cli registers the command {name!r}, "
                               f"which toolkit.cli.COMMANDS does not list for that module")
        kwargs.pop("help", None)  # the listing uses COMMANDS' help line (the same text, tested)
        unknown = sorted(set(kwargs) - set(self._SETTABLE))
        if unknown:
            raise TypeError(f"{self._module}.add_cli: add_parser({name!r}) options {unknown} are not "
                            f"supported by toolkit.cli (only help, {', '.join(self._SETTABLE)})")
        for key, value in kwargs.items():
            setattr(parser, key, value)
        parser.loaded = True
        return parser


def build_parser() -> argparse.ArgumentParser:
    """The ``touchpatch`` parser. Building it imports no command module: a command's module is
    imported when the command is parsed (or its help printed)."""
    parser = argparse.ArgumentParser(prog="touchpatch", description="The touchpatch command line.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_CommandParser)
    parsers: dict[str, _CommandParser] = {}
    for command in COMMANDS:
        parsers[command.name] = sub.add_parser(command.name, help=command.help, command=command, parsers=parsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from .execution.threads import blas_threads_from_the_start, one_blas_thread

    blas_threads_from_the_start()  # small matrices on shared cores (toolkit.execution.threads)
    args = build_parser().parse_args(argv)
    try:
        with one_blas_thread():  # and the libraries loaded already, if any
            return args.func(args)
    except ValueError as err:
        print(f"touchpatch: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # the commands keep what finished (results, logs) on their way out
        print(f"touchpatch {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
