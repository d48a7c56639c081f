"""``touchpatch demo``'s command line: bad values are refused by the parser, one line, exit 2,
before any table is printed (a negative noise printed the header, then numpy's "scale < 0")."""

from __future__ import annotations

import pytest

from toolkit.cli import main


@pytest.mark.parametrize("args, message", [
    (["--noise", "-1"], "argument --noise: must be a number of mm >= 0, got -1"),
    (["--noise", "nan"], "argument --noise: must be a number of mm >= 0, got nan"),
    (["--noise", "abc"], "argument --noise: expected a number of mm, got 'abc'"),
    (["--points", "2"], "argument --points: must be an integer >= 5 (the joint fit's minimum per curve), got 2"),
    (["--points", "-3"], "argument --points: must be an integer >= 5 (the joint fit's minimum per curve), got -3"),
    (["--points", "x"], "argument --points: expected an integer, got 'x'"),
])
def test_bad_values_are_one_line_and_exit_2(capsys, args, message):
    with pytest.raises(SystemExit) as exit_:
        main(["demo", *args])
    assert exit_.value.code == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.strip().splitlines()[-1] == f"touchpatch demo: error: {message}"


def test_the_fewest_points_run(capsys):
    assert main(["demo", "--points", "5"]) == 0
    assert "Three exact data curves of 5 points" in capsys.readouterr().out


def test_the_tables_state_their_units(capsys):
    """The normal error was printed as '0.00e+00d' under 'normal err', the curvatures without a unit."""
    assert main(["demo"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "k1, k2 in 1/mm (convex negative); normal error in degrees." in lines
    assert any(ln.startswith("surface ") and "normal (deg)" in ln for ln in lines)
    assert any(ln.startswith("patch ") and ln.endswith("data err (mm)  verify err (mm)") for ln in lines)
    sphere = next(ln for ln in lines if ln.startswith("sphere r=25"))
    assert "     0.00e+00  (degree " in sphere and "e+00d" not in sphere
