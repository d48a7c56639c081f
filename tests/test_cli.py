"""The command line's start-up: the parser is built without importing any command's module or
heavy library (``touchpatch --help`` took 2.1 s when every module was imported up front), and
still lists every command, parses every command and prints every command's help."""

from __future__ import annotations

import argparse
import importlib
import json
import subprocess
import sys
import types
from pathlib import Path

import pytest

from toolkit import cli

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("open3d", "trimesh", "matplotlib", "scipy")


def _imported_after(code: str) -> list[str]:
    """Top-level packages and toolkit modules imported by ``code`` in a fresh interpreter."""
    probe = code + "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    proc = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.splitlines()[-1])


def test_building_the_parser_imports_no_heavy_library_nor_command_module():
    modules = _imported_after("import toolkit.cli\ntoolkit.cli.build_parser().format_help()")
    heavy = [m for m in modules if m.split(".")[0] in HEAVY]
    assert heavy == []
    commands = {c.module for c in cli.COMMANDS}
    assert [m for m in modules if m in commands] == []


def test_help_lists_every_command_with_its_help_line(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--help"])
    assert exit_.value.code == 0
    listing = "".join(capsys.readouterr().out.split())  # argparse wraps the help lines (also at hyphens)
    for command in cli.COMMANDS:
        assert "".join(f"{command.name} {command.help}".split()) in listing


def test_the_table_matches_what_the_modules_register():
    """COMMANDS' names, order and help lines are those of the modules' own ``add_cli``."""
    parser = argparse.ArgumentParser(prog="touchpatch")
    sub = parser.add_subparsers(dest="command", required=True)
    for module in dict.fromkeys(c.module for c in cli.COMMANDS):
        importlib.import_module(module).add_cli(sub)
    registered = [(a.dest, a.help) for a in sub._choices_actions]
    assert registered == [(c.name, c.help) for c in cli.COMMANDS]


@pytest.mark.parametrize("name", [c.name for c in cli.COMMANDS])
def test_every_command_prints_its_help(name, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main([name, "--help"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: touchpatch {name} ")


def test_a_parsed_command_carries_its_arguments_and_function():
    from toolkit import scene

    args = cli.build_parser().parse_args(["run", "s.toml", "--json", "out.json"])
    assert (args.command, args.scene, args.json, args.meshes) == ("run", "s.toml", "out.json", None)
    assert args.func is scene._cmd_run
    args = cli.build_parser().parse_args(["rig", "emulate"])
    assert (args.command, args.rig_command) == ("rig", "emulate")


def test_bad_usage_still_exits_with_argparse_messages(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["run"])
    assert exit_.value.code == 2
    assert "touchpatch run: error: the following arguments are required: scene" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["bogus"])
    assert "invalid choice: 'bogus'" in capsys.readouterr().err


def _fake_module(monkeypatch, add_cli) -> None:
    module = types.ModuleType("fake_commands")
    module.add_cli = add_cli
    monkeypatch.setitem(sys.modules, "fake_commands", module)
    monkeypatch.setattr(cli, "COMMANDS", (cli.Command("fake", "fake_commands", "a fake command"),))


def test_a_module_registering_an_unlisted_command_is_named(monkeypatch):
    _fake_module(monkeypatch, lambda sub: sub.add_parser("other", help="not in the table"))
    with pytest.raises(RuntimeError, match="fake_commands.add_cli registers the command 'other', which"):
        cli.build_parser().parse_args(["fake"])


def test_a_module_not_registering_its_command_is_named(monkeypatch):
    _fake_module(monkeypatch, lambda sub: None)
    with pytest.raises(RuntimeError, match="fake_commands.add_cli did not register the command 'fake'"):
        cli.build_parser().parse_args(["fake"])


def test_unsupported_parser_options_are_refused_not_ignored(monkeypatch):
    _fake_module(monkeypatch, lambda sub: sub.add_parser("fake", help="a fake command", aliases=["f"]))
    with pytest.raises(TypeError, match=r"add_parser\('fake'\) options \['aliases'\] are not supported"):
        cli.build_parser().parse_args(["fake"])


def test_description_and_epilog_reach_the_command(monkeypatch, capsys):
    def add_cli(sub):
        p = sub.add_parser("fake", help="a fake command", description="What fake does.", epilog="See docs.")
        p.add_argument("--level", type=int, default=3)
        p.set_defaults(func=lambda args: args.level)

    _fake_module(monkeypatch, add_cli)
    assert cli.main(["fake", "--level", "7"]) == 7
    with pytest.raises(SystemExit):
        cli.main(["fake", "--help"])
    out = capsys.readouterr().out
    assert "What fake does." in out and "See docs." in out and "--level" in out


@pytest.mark.parametrize("argv", [
    ["run", "scene.toml"],
    ["plan", "scene.toml", "--target", "0.05"],
    ["sweep", "spec.toml"],
    ["explore", "explore.toml"],
])
def test_a_meshes_folder_that_does_not_exist_is_refused(argv, tmp_path, capsys):
    """``--meshes /typo`` was passed over silently (the mesh was found elsewhere, or the error
    named every other place), where ``reproduce`` refuses it."""
    missing = tmp_path / "no-such-folder"
    with pytest.raises(SystemExit) as exit_:
        cli.main([*argv, "--meshes", str(missing)])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"touchpatch {argv[0]}: error: argument --meshes: not a folder: {missing}")


def _options(name: str, parser: argparse.ArgumentParser):
    """``(command, action)`` of every option of ``parser`` and its subcommands."""
    parser.format_help()  # a command's parser is filled in when first used
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub, p in action.choices.items():
                yield from _options(f"{name} {sub}", p)
        elif action.option_strings and not isinstance(action, argparse._HelpAction):
            yield name, action


def test_every_option_with_a_default_states_it_in_its_help():
    """rig demo's --seed, rig emulate's --port, plan's --standoff and sweep's --format did not."""
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    silent = [(name, a.option_strings[0], a.default) for n, p in sub.choices.items() for name, a in _options(n, p)
              if a.default is not None and a.default is not False and a.default is not argparse.SUPPRESS
              and "default" not in (a.help or "")]
    assert silent == []
    plan = sub.choices["plan"]
    assert "default: the mesh's extent" in next(a.help for a in plan._actions if "--standoff" in a.option_strings)


@pytest.mark.parametrize("argv", [
    ["run", "scene.toml"],
    ["plan", "scene.toml", "--target", "0.05"],
    ["stability", "--case", "case.toml"],
    ["rig", "demo"],
])
def test_a_json_output_that_is_a_folder_is_refused_before_the_run(argv, tmp_path, capsys):
    """It was an IsADirectoryError traceback once the run had finished."""
    with pytest.raises(SystemExit) as exit_:
        cli.main([*argv, "--json", str(tmp_path)])
    assert exit_.value.code == 2
    name = " ".join(argv[:2]) if argv[0] == "rig" else argv[0]
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"touchpatch {name}: error: argument --json: {tmp_path} is a folder; give the JSON file's name")


def test_plan_out_that_is_a_file_is_refused_before_simulating(tmp_path, capsys):
    """It was a FileExistsError traceback after every candidate had been simulated."""
    out = tmp_path / "afile"
    out.write_text("")
    assert cli.main(["plan", "--mesh", "builtin:ellipsoid", "--point", "8", "5", "25", "--approach", "0", "0", "-1",
                     "--target", "0.05", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == f"touchpatch plan: error: --out {out} is a file; give a folder"


@pytest.mark.parametrize("argv", [["sweep", "spec.toml", "--jobs", "0"], ["explore", "explore.toml", "--jobs", "0"]])
def test_sweep_and_explore_out_that_is_a_file_is_one_plain_line(argv, tmp_path, capsys):
    """It was "[Errno 17] File exists: 'af'"."""
    out = tmp_path / "afile"
    out.write_text("")
    assert cli.main([*argv, "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == f"touchpatch {argv[0]}: error: --out {out} is a file; give a folder"


def test_error_text_names_an_os_errors_file_and_reason():
    assert cli.error_text(FileExistsError(17, "File exists", "af")) == "af: File exists"
    assert cli.error_text(ValueError("bad value")) == "bad value"
