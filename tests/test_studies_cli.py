"""``touchpatch tradeoff / stability / reproduce`` on Ctrl-C: exit 130 with a line that says
where the finished tasks are and that the same command continues (it said only
"touchpatch tradeoff: interrupted"), and a continued run says how many tasks it found."""

from __future__ import annotations

import json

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
