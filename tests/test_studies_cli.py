"""``touchpatch tradeoff / stability / reproduce`` on Ctrl-C: exit 130 with a line that says
where the finished tasks are and that the same command continues (it said only
"touchpatch tradeoff: interrupted"), and a continued run says how many tasks it found."""

from __future__ import annotations

import json

import pytest

from toolkit.cli import main
from toolkit.studies import run as studies_run


def test_ctrl_c_says_where_the_finished_tasks_are_and_how_to_continue(tmp_path, monkeypatch, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(studies_run, "run_tasks", interrupted)
    out = tmp_path / "rep"
    assert main(["tradeoff", "--quick", "--no-progress", "--jobs", "1", "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"touchpatch tradeoff: interrupted; the finished tasks are kept in {out / 'results'}; "
                       "the same command continues there (--fresh starts over)")


def test_a_continued_run_says_how_many_tasks_it_found(tmp_path, monkeypatch, capsys):
    real = studies_run.run_tasks

    def half_finished(tasks, *args, **kwargs):
        outcome = real(tasks, *args, **kwargs)
        outcome.skipped, outcome.ran = 3, outcome.ran - 3
        return outcome

    monkeypatch.setattr(studies_run, "run_tasks", half_finished)
    out = tmp_path / "rep"
    assert main(["stability", "--quick", "--no-progress", "--jobs", "1", "--out", str(out)]) == 0
    n = json.loads((out / "numbers.json").read_text())["tasks"]["total"]
    assert f"continued: 3 of {n} tasks were finished by an earlier run in {out}" in capsys.readouterr().err


def _case_file(tmp_path, **change) -> str:
    from toolkit.studies.stability import case_toml, stability_cases

    case = next(c for c in stability_cases(True) if c["name"] == "bottle neck, 5-point curves")
    path = tmp_path / "case.toml"
    text = case_toml({**case, "seeds": 1})
    for old, new in change.items():
        text = text.replace(old, new)
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("old, new, message", [
    ("points = 5", "points = -5", "stability_case.points must be an integer >= 1 (points per curve), got -5"),
    ("points = 5", "points = 0", "stability_case.points must be an integer >= 1 (points per curve), got 0"),
    ("noise_rel = 0.0", "noise_rel = -0.1", "stability_case.noise_rel must be >= 0, got -0.1"),
    ("points = 5", "pionts = 5", "unknown key stability_case.pionts = 5; expected one of ['estimator', 'group', "
     "'in_plane', 'key', 'name', 'noise_rel', 'points', 'seeds', 'stray', 'surface'] (surface 'bottle')"),
])
def test_a_bad_case_file_is_one_line_exit_2(tmp_path, capsys, old, new, message):
    """A negative point count or noise was run, and reported as the case's 'clear error' with
    numpy's message ("Number of samples, -5, must be non-negative.") and exit 0."""
    path = _case_file(tmp_path, **{old: new})
    assert main(["stability", "--case", path]) == 2
    assert capsys.readouterr().err.strip() == f"touchpatch stability: error: {path}: {message}"


def test_json_without_case_is_refused(tmp_path, capsys):
    assert main(["stability", "--quick", "--json", str(tmp_path / "x.json"), "--out", str(tmp_path / "rep")]) == 2
    assert capsys.readouterr().err.strip() == ("touchpatch stability: error: --json needs --case (the whole study's "
                                               "numbers are in its report's numbers.json)")
    assert not (tmp_path / "rep").exists()


def test_whole_study_options_with_a_case_are_refused(tmp_path, capsys):
    # --quick with --case was ignored without a word: the case file runs as it is written
    path = _case_file(tmp_path)
    assert main(["stability", "--case", path, "--quick", "--out", str(tmp_path / "rep")]) == 2
    assert capsys.readouterr().err.strip() == ("touchpatch stability: error: --quick, --out apply to the whole study; "
                                               "--case runs its file as it is written (its seeds and settings are in "
                                               "the file)")
    assert not (tmp_path / "rep").exists()
    assert main(["stability", "--case", path]) == 0  # the same file alone runs


def test_the_stability_study_prints_its_counts(tmp_path, capsys):
    assert main(["stability", "--quick", "--no-progress", "--jobs", "1", "--out", str(tmp_path / "rep")]) == 0
    counts = json.loads((tmp_path / "rep" / "numbers.json").read_text())["summary"]["stability"]["counts"]
    line = f"stability: {sum(counts.values())} cases: " + ", ".join(f"{v} {k}" for k, v in counts.items() if v)
    assert line in capsys.readouterr().out.splitlines()


@pytest.mark.parametrize("jobs", ["0", "-2"])
def test_jobs_below_one_is_refused_before_a_folder_is_made(tmp_path, monkeypatch, capsys, jobs):
    """``--jobs 0`` made an empty reports/<timestamp>-stability-quick before its error."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_:
        main(["stability", "--quick", "--jobs", jobs])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"touchpatch stability: error: argument --jobs: must be an integer >= 1, got {jobs}")
    assert list(tmp_path.iterdir()) == []


def test_out_that_is_a_file_is_one_line(tmp_path, capsys):
    """It was a FileExistsError traceback, exit 1."""
    (tmp_path / "afile").write_text("")
    assert main(["tradeoff", "--quick", "--out", str(tmp_path / "afile")]) == 2
    assert capsys.readouterr().err.strip() == (
        f"touchpatch: error: --out {tmp_path / 'afile'} is a file; give a folder (new, or a report folder to continue)")
