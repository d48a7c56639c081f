"""The result store and the sweep's resume path: damaged records are detected, kept aside and
recomputed; rows are restricted to the plan; versions are recorded and a version change is
explicit; the table grows by parts; Ctrl-C and a lost engine keep what finished.

The scenes here are evaluated by a fake task (deterministic rows from the scene id, no ray
casting), so that these tests exercise the store and the resume path in seconds.
"""

from __future__ import annotations

import hashlib
import json
import re
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from test_sweep import N_SCENES, SPEC
from toolkit.execution.tasks import write_json
from toolkit.sweep import plan_sweep, run_sweep, validate_sweep_spec
from toolkit.execution.engine import EngineLost, InlineEngine, Outcome
from toolkit.execution.store import (BATCH, DB_NAME, ResultStore, read_columns, read_table, result_versions, sync_table,
                                 take_rows, toolkit_version, write_table)

ROOT = Path(__file__).resolve().parents[1]

# the sweep tests' tiny spec (2 meshes x 3 points x 2 settings; its scenes computed only by
# fake_row here)
N = N_SCENES


def _spec(text: str = SPEC):
    import tomllib

    return validate_sweep_spec(tomllib.loads(text), "store.toml")


def fake_row(job: dict) -> dict:
    """A plausible result row, a deterministic function of the scene id (no ray casting)."""
    h = int(hashlib.sha1(job["id"].encode()).hexdigest()[:8], 16)
    err = 1e-5 * (1 + h % 997)
    k1, k2 = -0.05 - 1e-4 * (h % 13), -0.02
    status = ("ok", "ok", "flagged", "failed")[h % 4]
    row = {"scene_id": job["id"], **job["columns"], "status": status, "reason": "" if status == "ok" else "umbilic",
           "message": "", "truth": "exact", "true_k1": k1, "true_k2": k2, "curvature_mm": abs(k1),
           "anisotropy_mm": abs(k1 - k2), "t_total_s": 1e-3}
    if status != "failed":
        row.update(est_k1=k1 + err, est_k2=k2 - err, err_abs=err, err_rel=err / abs(k1), err_normal_deg=0.1,
                   err_sigmas=1.0, verdict="accurate", verdict_truth="exact", verdict_why="")
    return row


def _run(out: Path, spec=None, **kw):
    kw.setdefault("engine", InlineEngine())
    kw.setdefault("task", fake_row)
    kw.setdefault("progress", False)
    kw.setdefault("report", False)
    return run_sweep(spec if spec is not None else _spec(), out, **kw)


def _ids(res) -> list:
    return [r["scene_id"] for r in res.rows]


def _legacy_folder(out: Path) -> list[str]:
    """A sweep folder as the older code left it: every row in ``results/<id>.json``."""
    plan = plan_sweep(_spec(), out)
    for job in plan.jobs:
        write_json(out / "results" / f"{job['id']}.json", fake_row(job))
    return plan.ids


# ----------------------------------------------------------------------------- damaged records


def test_truncated_result_file_is_moved_aside_and_recomputed(tmp_path):
    """Issue 17, fault 1: a truncated ``results/<id>.json`` was never computed again."""
    ids = _legacy_folder(tmp_path)
    victim = tmp_path / "results" / f"{ids[4]}.json"
    cut = victim.read_text()[:25]
    victim.write_text(cut)
    res = _run(tmp_path)
    assert res.complete and res.stored == N
    assert _ids(res) == sorted(ids)
    assert [d.key for d in res.damaged] == [ids[4]] and "not JSON" in res.damaged[0].reason
    kept = tmp_path / "damaged" / victim.name
    assert kept.read_text() == cut  # kept for inspection, never deleted
    again = _run(tmp_path)  # and the next run has nothing left to do
    assert again.complete and again.ran == 0 and again.damaged == []


def test_older_layout_resumes_its_rows_when_stale_rows_are_accepted(tmp_path):
    ids = _legacy_folder(tmp_path)
    (tmp_path / "results" / f"{ids[0]}.json").write_text("{\"scene_id\": ")
    res = _run(tmp_path, reuse_stale=True)
    assert res.ran == 1 and res.skipped == N - 1 and res.stale == N - 1 and res.complete
    rows = {r["scene_id"]: r for r in res.rows}
    jobs = {j["id"]: j for j in res.plan.jobs}
    for sid, r in rows.items():
        want = fake_row(jobs[sid])
        assert {k: r[k] for k in want} == want
        # migrated rows have no version record; the recomputed one has this run's
        assert r["version.toolkit"] == (toolkit_version() if sid == ids[0] else None)
    assert not (tmp_path / "results").exists()  # migrated into the store


@pytest.mark.parametrize("content, why", [
    ("{}", "no scene_id, status"),
    ("[1, 2]", "not a row: a JSON list"),
    ("null", "not a row: a JSON NoneType"),
    ("\"text\"", "not a row: a JSON str"),
    ("OTHER", "is not the key"),
    ("NOSTATUS", "no status"),
])
def test_valid_json_that_is_not_a_row_is_damaged(tmp_path, content, why):
    """Issue 17, fault 2: ``{}`` gave a row with a null id, ``[1, 2]`` a TypeError, a row of
    another id a duplicate id in a sweep called complete."""
    ids = _legacy_folder(tmp_path)
    victim = tmp_path / "results" / f"{ids[7]}.json"
    if content == "OTHER":
        content = json.dumps({**json.loads(victim.read_text()), "scene_id": ids[8]})
    elif content == "NOSTATUS":
        content = json.dumps({k: v for k, v in json.loads(victim.read_text()).items() if k != "status"})
    victim.write_text(content)
    res = _run(tmp_path)
    assert _ids(res) == sorted(ids)  # every id once, none null
    assert res.complete and sum(res.counts.values()) == N and None not in {r["status"] for r in res.rows}
    assert len(res.damaged) == 1 and res.damaged[0].key == ids[7] and why in res.damaged[0].reason
    assert (tmp_path / "damaged" / victim.name).read_text() == content


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_damaged_database_is_moved_aside_and_recomputed(tmp_path, damage):
    first = _run(tmp_path)
    assert first.complete
    db = tmp_path / DB_NAME
    data = db.read_bytes()
    db.write_bytes({"truncate": data[: len(data) // 2], "garbage": b"\x00garbage" * 64 + data[512:], "empty": b""}[damage])
    res = _run(tmp_path)
    assert res.complete and res.ran == N and _ids(res) == sorted(first.plan.ids)
    assert len(res.damaged) == 1 and res.damaged[0].key is None and DB_NAME in res.damaged[0].where
    kept = Path(res.damaged[0].kept)
    assert kept.parent == tmp_path / "damaged" and kept.is_file()


def test_database_damaged_inside_is_found_by_sqlites_check_and_moved_aside(tmp_path, monkeypatch):
    """A page in the middle overwritten (the header intact, so the file opens): SQLite's
    structural check finds it after the outside change, and the database is moved aside."""
    first = _run(tmp_path)
    db = tmp_path / DB_NAME
    data = bytearray(db.read_bytes())
    page = int.from_bytes(data[16:18], "big")  # the page size, from the SQLite header
    mid = (len(data) // page // 2) * page
    data[mid + 8: mid + page - 8] = b"\xa5" * (page - 16)
    db.write_bytes(bytes(data))
    res = _run(tmp_path)
    assert res.complete and res.ran == N and _ids(res) == sorted(first.plan.ids)
    assert len(res.damaged) == 1
    bad = res.damaged[0]
    assert bad.key is None and bad.where == str(db)
    assert bad.reason.startswith("damaged database: ") and "tree page" in bad.reason
    assert Path(bad.kept).parent == tmp_path / "damaged" and Path(bad.kept).read_bytes() == bytes(data)
    # damaged again within the same second (the kept copy's name has a one-second stamp):
    # kept beside the first one, which is not overwritten
    import toolkit.execution.store as store

    monkeypatch.setattr(store, "folder_stamp", lambda: "20260101-000000Z")
    _run(tmp_path)
    db.write_bytes(b"")
    again = _run(tmp_path)
    db.write_bytes(b"")
    third = _run(tmp_path)
    assert again.complete and third.complete and len(list((tmp_path / "damaged").iterdir())) == 3


def test_row_edited_into_garbage_is_moved_aside_and_recomputed(tmp_path):
    first = _run(tmp_path)
    victim = first.plan.ids[3]
    with sqlite3.connect(tmp_path / DB_NAME) as con:  # changed behind the store's back
        con.execute("UPDATE rows SET row = ? WHERE id = ?", ('{"scene_id": "', victim))
    con.close()
    res = _run(tmp_path)
    assert res.ran == 1 and res.complete and _ids(res) == sorted(first.plan.ids)
    assert [d.key for d in res.damaged] == [victim] and "not JSON" in res.damaged[0].reason
    db = tmp_path / DB_NAME
    assert (res.damaged[0].where, res.damaged[0].kept) == (f"{db} (row {victim})", f"{db} (table damaged)")
    with sqlite3.connect(tmp_path / DB_NAME) as con:  # kept for inspection
        assert con.execute("SELECT id, row FROM damaged").fetchall() == [(victim, '{"scene_id": "')]
    con.close()


def test_a_cleanly_closed_store_is_trusted_without_reading_it(tmp_path):
    ResultStore(tmp_path).close()
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "a", "status": "ok"})
    with ResultStore(tmp_path) as s:
        assert s.checked == "trusted"
    s = ResultStore(tmp_path)  # not closed: as after a kill
    s.put({"scene_id": "b", "status": "ok"})
    with ResultStore(tmp_path) as again:
        assert again.checked == "crashed" and again.done() == {"a", "b"}
    s.close()


# ----------------------------------------------------------------------------- the plan's rows only


def test_rows_are_restricted_to_the_plan(tmp_path):
    """Issue 19: spec B with limit 0 in spec A's folder is not complete and has no row of A."""
    a = _run(tmp_path, limit=3)
    assert a.stored == 3 and not a.complete
    spec_b = _spec(SPEC.replace('"sensor.noise_mm" = [0.0, 0.02]', '"sensor.noise_mm" = [0.01]'))
    b = _run(tmp_path, spec_b, limit=0)
    assert not set(b.plan.ids) & set(a.plan.ids)
    assert not b.complete and b.stored == 0 and b.skipped == 0 and b.rows == [] and b.table is None
    assert b.counts == {}
    again = _run(tmp_path, limit=0)  # A's rows are still stored, and its table is A's alone
    assert again.skipped == 3 and again.stored == 3 and set(_ids(again)) == set(_ids(a))


# ----------------------------------------------------------------------------- versions


def test_every_row_records_its_versions(tmp_path):
    import numpy
    import scipy

    res = _run(tmp_path)
    cols = read_columns(res.table, ["version.toolkit", "version.numpy", "version.scipy", "version.open3d",
                                    "version.libigl", "version.trimesh"])
    assert set(cols["version.toolkit"]) == {toolkit_version()}
    assert set(cols["version.numpy"]) == {numpy.__version__} and set(cols["version.scipy"]) == {scipy.__version__}
    assert all(len(set(v)) == 1 and None not in v for v in cols.values())


def test_rows_of_other_versions_are_stale(tmp_path, monkeypatch):
    import toolkit.execution.store as store

    first = _run(tmp_path)
    assert first.stale == 0 and first.complete
    upgraded = {**result_versions(), "toolkit": "99.0"}
    monkeypatch.setattr(store, "result_versions", lambda: upgraded)
    res = _run(tmp_path, limit=5)  # recomputed by default, and counted
    assert res.stale == N and res.ran == 5 and res.skipped == 0 and not res.complete and res.stored == 5
    assert set(read_columns(res.table, ["version.toolkit"])["version.toolkit"]) == {"99.0"}
    kept = _run(tmp_path, reuse_stale=True, limit=0)  # the old rows kept on request
    assert kept.complete and kept.ran == 0 and kept.stale == N - 5
    assert sorted(read_columns(kept.table, ["version.toolkit"])["version.toolkit"]) == [toolkit_version()] * (N - 5) + ["99.0"] * 5
    done = _run(tmp_path)
    assert done.ran == N - 5 and done.complete and done.duplicates == 0
    assert _ids(done) == sorted(first.plan.ids)


# ----------------------------------------------------------------------------- the table


def test_a_resume_appends_a_part_and_leaves_the_earlier_ones(tmp_path):
    first = _run(tmp_path, limit=5)
    parts = {p.name: p.stat().st_mtime_ns for p in first.table.iterdir()}
    assert first.table.name == "results.parquet" and len(parts) == 1
    (first.table / "part-99999-0000.parquet").write_bytes(b"a part written by a run killed before recording it")
    second = _run(tmp_path)
    after = {p.name: p.stat().st_mtime_ns for p in second.table.iterdir()}
    assert all(after[name] == stamp for name, stamp in parts.items())  # never rewritten
    assert len(after) == 2 and "part-99999-0000.parquet" not in after
    ids = read_columns(second.table, ["scene_id"])["scene_id"]
    assert sorted(ids) == sorted(second.plan.ids)


def test_csv_table_is_appended(tmp_path):
    first = _run(tmp_path, limit=5, fmt="csv")
    head = first.table.read_bytes()
    with open(first.table, "ab") as fh:  # a half-written line, as after a kill mid-append
        fh.write(b"half a li")
    second = _run(tmp_path, fmt="csv")
    assert second.table.read_bytes().startswith(head)
    assert sorted(_ids(second)) == sorted(second.plan.ids) and len(second.rows) == N
    assert not (tmp_path / "results.parquet").exists()


def test_csv_table_reads_back_each_kind_of_cell(tmp_path):
    row = {"b": True, "f": False, "none": None, "i": 2, "x": 1.5, "s": "text, quoted"}
    path = write_table([row], tmp_path / "t", fmt="csv")
    assert read_columns(path, list(row)) == {k: [v] for k, v in row.items()}


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_read_table_sorts_by_scene_id_and_reads_one_row(tmp_path, fmt):
    rows = [{"scene_id": "b", "v": 2}, {"scene_id": "a", "v": 1}]
    assert read_table(write_table(rows, tmp_path / "two", fmt=fmt)) == sorted(rows, key=lambda r: r["scene_id"])
    assert read_table(write_table(rows[:1], tmp_path / "one", fmt=fmt)) == rows[:1]


def test_read_table_names_a_missing_or_unknown_table(tmp_path):
    with pytest.raises(ValueError, match="results table not found: .*nope.csv"):
        read_table(tmp_path / "nope.csv")
    (tmp_path / "t.txt").write_text("x")
    with pytest.raises(ValueError, match="results table must be .parquet or .csv, got .*t.txt"):
        read_table(tmp_path / "t.txt")


def test_toolkit_version_falls_back_to_pyproject_then_unknown(monkeypatch):
    import builtins
    import tomllib
    from importlib import metadata

    def not_installed(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "version", not_installed)
    with open(ROOT / "pyproject.toml", "rb") as fh:
        assert toolkit_version() == tomllib.load(fh)["project"]["version"] == "0.1.0"
    real_open = builtins.open

    def no_pyproject(file, *a, **k):
        if str(file).endswith("pyproject.toml"):
            raise OSError("gone")
        return real_open(file, *a, **k)

    monkeypatch.setattr(builtins, "open", no_pyproject)
    assert toolkit_version() == "unknown"


def test_write_table_streams_rows_whose_columns_change(tmp_path):
    n = 2 * BATCH + 7
    pulled = []

    def rows():
        for i in range(n):
            pulled.append(i)
            r = {"scene_id": f"s{i:06d}", "status": "ok", "x": i if i < BATCH else i + 0.5, "note": None}
            if i >= BATCH + 3:
                r.update(late=f"v{i}", note="n")
            yield r

    for fmt in ("parquet", "csv"):
        pulled.clear()
        path = write_table(rows(), tmp_path / f"t_{fmt}", fmt)
        cols = read_columns(path, ["scene_id", "x", "late", "note", "absent"])
        assert len(pulled) == n and cols["scene_id"] == [f"s{i:06d}" for i in range(n)]
        assert cols["x"] == [i if i < BATCH else i + 0.5 for i in range(n)]
        assert cols["late"] == [None] * (BATCH + 3) + [f"v{i}" for i in range(BATCH + 3, n)]
        assert cols["note"] == [None] * (BATCH + 3) + ["n"] * (n - BATCH - 3)
        assert cols["absent"] == [None] * n
    empty = write_table(iter(()), tmp_path / "empty", "parquet")
    assert read_columns(empty, ["scene_id"]) == {"scene_id": []} and read_table(empty) == []


def test_sync_table_rewrites_when_a_published_row_is_replaced(tmp_path):
    with ResultStore(tmp_path, required=("status",)) as s:
        for i in range(4):
            s.put({"scene_id": f"k{i}", "status": "ok", "v": i})
        ids = [f"k{i}" for i in range(4)]
        t = sync_table(s, ids, tmp_path / "results")
        assert read_columns(t, ["v"])["v"] == [0, 1, 2, 3]
    with ResultStore(tmp_path, required=("status",), versions={**result_versions(), "numpy": "0.0"}) as s:
        assert s.put({"scene_id": "k2", "status": "ok", "v": 20})  # stale: replaced
        t = sync_table(s, ids, tmp_path / "results", reuse_stale=True)
        assert sorted(read_columns(t, ["v"])["v"]) == [0, 1, 3, 20]


# ----------------------------------------------------------------------------- interruptions


class _Interrupt:
    """A task function that is interrupted (Ctrl-C) on its fourth call."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, job: dict) -> dict:
        self.calls += 1
        if self.calls == 4:
            raise KeyboardInterrupt
        return fake_row(job)


def test_ctrl_c_keeps_what_finished_in_the_table_and_the_report(tmp_path):
    try:
        res = _run(tmp_path, task=_Interrupt(), report=True)
    except KeyboardInterrupt:
        pytest.fail("Ctrl-C escaped run_sweep: no table, no report")
    assert res.interrupted and res.ran == 3 and not res.complete and res.stored == 3
    assert len(read_columns(res.table, ["scene_id"])["scene_id"]) == 3
    assert res.report is not None and "3 scenes" in res.report.read_text(encoding="utf-8")
    rest = _run(tmp_path)
    assert rest.ran == N - 3 and rest.complete and not rest.interrupted


class _LosingEngine:
    """An engine whose scheduler dies after three scenes (the plan's few point-choosing jobs,
    one per mesh, run to the end)."""

    name = "lost"
    workers = 1

    def run(self, fn, jobs):
        for job in jobs[:3]:
            yield Outcome(job, fn(job), None)
        if len(jobs) > 3:
            raise EngineLost("scheduler tcp://10.0.0.1:8786 is gone")


def test_a_lost_engine_keeps_what_finished_then_raises(tmp_path):
    with pytest.raises(EngineLost, match="is gone"):
        _run(tmp_path, engine=_LosingEngine(), report=True)
    cols = read_columns(tmp_path / "results.parquet", ["scene_id"])
    assert len(cols["scene_id"]) == 3
    assert (tmp_path / "report" / "index.html").is_file()
    assert _run(tmp_path).ran == N - 3


# ----------------------------------------------------------------------------- the store's own API


def test_store_api_keys_done_rows_and_an_older_flat_folder(tmp_path):
    """What the studies' runner needs: a row under a key, what is done, rows back, damaged
    files found, in a folder of ``<key>.json`` files of the older layout."""
    write_json(tmp_path / "old-a.json", {"value": 1.0})
    (tmp_path / "old-b.json").write_text("{\"value\": ")
    write_json(tmp_path / "old-c.error.json", {"type": "RuntimeError"})
    s = ResultStore(tmp_path, id_column="key", legacy=tmp_path)
    assert s.migrated == 1 and [d.key for d in s.damaged] == ["old-b"]
    assert (tmp_path / "old-c.error.json").is_file()  # error records are not results
    assert s.put({"value": 2.0}, key="new-a")
    assert not s.put({"value": 3.0}, key="new-a") and s.duplicates == 1
    assert s.done() == {"new-a"} and s.done(reuse_stale=True) == {"new-a", "old-a"}
    assert s.get("old-a") == {"value": 1.0} and s.get("nope") is None
    assert s.rows() == [{"value": 2.0}, {"value": 1.0}]  # sorted by key: new-a, old-a
    assert s.done(["new-a", "zzz"]) == {"new-a"} and s.done(["old-a"]) == set()  # a list, not a set
    assert s.done({"old-a"}, reuse_stale=True) == {"old-a"}
    assert s.rows(["old-a"]) == [{"value": 1.0}]
    assert "new-a" in s and "old-a" not in s and "nope" not in s  # only current records count
    assert len(s) == 1 and sorted(s.index()) == ["new-a", "old-a"]
    assert s.index()["new-a"] > s.index()["old-a"]  # stored after the migrated record
    with pytest.raises(ValueError, match="key 'x' is not the key 'y'"):
        s.put({"key": "x"}, key="y")
    with pytest.raises(ValueError, match="file-safe string key, got '../up'"):
        s.put({}, key="../up")
    s.close()


def test_one_record_is_inspectable_with_one_command(tmp_path):
    res = _run(tmp_path)
    sid = res.plan.ids[0]
    out = subprocess.run([sys.executable, "-m", "toolkit.execution.store", str(tmp_path), sid], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    record = json.loads(out.stdout)
    assert record["row"]["scene_id"] == sid and record["versions"] == result_versions()
    miss = subprocess.run([sys.executable, "-m", "toolkit.execution.store", str(tmp_path), "nope"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert miss.returncode == 1 and "no record 'nope'" in miss.stderr
    with ResultStore(tmp_path) as s:  # looking does not cost the next start a check
        assert s.checked == "trusted"


def test_the_inspection_command_in_process(tmp_path, capsys):
    """The same command as a function (what the subprocess test runs): records as JSON, counts
    without keys, exit 1 for a missing key and 2 for a folder without a store."""
    from toolkit.execution.store import main

    res = _run(tmp_path)
    sid = res.plan.ids[0]
    assert main([str(tmp_path), sid]) == 0
    record = json.loads(capsys.readouterr().out)
    with ResultStore(tmp_path) as store:
        stored = store.get(sid)
    assert record == {"key": sid, "versions": result_versions(), "row": stored} and stored["scene_id"] == sid
    assert main([str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    counts = {}
    for line in lines[:-1]:
        n, status, versions = line.split("\t")
        assert json.loads(versions) == result_versions()
        counts[status] = counts.get(status, 0) + int(n)
    assert counts == {st: sum(r["status"] == st for r in res.rows) for st in {r["status"] for r in res.rows}}
    assert lines[-1] == "0\tdamaged (moved aside)"
    assert main([str(tmp_path), "nope", sid]) == 1  # a missing key does not stop the others
    out = capsys.readouterr()
    assert json.loads(out.out)["key"] == sid and out.err == f"error: no record 'nope' in {tmp_path / DB_NAME}\n"
    assert main([str(tmp_path / "empty")]) == 2
    assert capsys.readouterr().err == f"error: no result store in {tmp_path / 'empty'} (no {DB_NAME})\n"


def test_no_file_repeats_every_row(tmp_path):
    res = _run(tmp_path)
    sweep = (tmp_path / "sweep.json").read_text(encoding="utf-8")
    assert not any(sid in sweep for sid in res.plan.ids)
    assert not list(tmp_path.glob("results/*.json")) and sorted(p.name for p in tmp_path.glob("*.json")) == ["sweep.json"]


def test_a_table_of_many_parts_is_rewritten_as_one(tmp_path, monkeypatch):
    import toolkit.execution.store as store

    monkeypatch.setattr(store, "MAX_PARTS", 2)
    for _ in range(3):
        res = _run(tmp_path, limit=3)
    assert len(list(res.table.iterdir())) == 1  # the third run found two parts: one table again
    res = _run(tmp_path)
    assert len(list(res.table.iterdir())) == 2 and sorted(read_columns(res.table, ["scene_id"])["scene_id"]) == sorted(res.plan.ids)


# ----------------------------------------------------------------------------- damaged databases, in detail


def _closed_store(folder: Path, n: int = 2) -> None:
    with ResultStore(folder) as s:
        for i in range(n):
            s.put({"scene_id": f"k{i}", "status": "ok"})


def _check_fails_with(monkeypatch, result=None, error=None):
    """Make SQLite's structural check report ``result`` (a list of lines) or raise ``error``."""
    import toolkit.execution.store as store

    class Checked(sqlite3.Connection):
        def execute(self, sql, *args):
            if "quick_check" in sql.lower():
                if error is not None:
                    raise error
                return super().execute(" UNION ALL ".join(["SELECT ?"] * len(result)), result)
            return super().execute(sql, *args)

    real = sqlite3.connect
    monkeypatch.setattr(store.sqlite3, "connect", lambda *a, **k: real(*a, factory=Checked, **k))


@pytest.mark.parametrize("result, error, why", [
    (["*** in database main ***", "Page 3: btreeInitPage() returns error code 11"], None,
     "*** in database main ***; Page 3: btreeInitPage() returns error code 11"),
    (None, sqlite3.DatabaseError("database disk image is malformed"), "database disk image is malformed"),
])
def test_a_failed_structural_check_moves_the_database_aside(tmp_path, monkeypatch, result, error, why):
    """The check's report (its lines joined by "; "), or the error it raised, is the reason;
    the database is moved aside and a fresh one started."""
    _closed_store(tmp_path)
    (tmp_path / f"{DB_NAME}.closed").unlink()  # changed behind the store's back: checked
    data = (tmp_path / DB_NAME).read_bytes()
    _check_fails_with(monkeypatch, result, error)
    with ResultStore(tmp_path) as s:
        assert s.checked == "changed" and len(s.damaged) == 1
        bad = s.damaged[0]
        assert (bad.key, bad.where, bad.reason) == (None, str(tmp_path / DB_NAME), f"damaged database: {why}")
        assert Path(bad.kept).parent == tmp_path / "damaged" and Path(bad.kept).read_bytes() == data
        assert s.done() == set() and len(s) == 0  # a fresh database
        assert s.put({"scene_id": "k0", "status": "ok"})


def test_a_passed_structural_check_keeps_the_database(tmp_path, monkeypatch):
    _closed_store(tmp_path)
    (tmp_path / f"{DB_NAME}.closed").unlink()
    _check_fails_with(monkeypatch, ["ok"])
    with ResultStore(tmp_path) as s:
        assert s.checked == "changed" and s.damaged == [] and s.done() == {"k0", "k1"}


def test_a_database_moved_aside_takes_its_log_files_and_never_replaces_a_kept_file(tmp_path, monkeypatch):
    """The kept copy is ``damaged/results.sqlite.<time stamp>.<pid>``, with its ``-wal`` and
    ``-shm`` beside it; a name already taken (by the database or either file, within the
    same second) gets the next free number ``.1``, ``.2``, ..."""
    import os

    import toolkit.execution.store as store

    calls = []
    monkeypatch.setattr(store, "folder_stamp", lambda: calls.append(1) or "19700101-000000Z")
    base = f"{DB_NAME}.19700101-000000Z.{os.getpid()}"
    db = tmp_path / DB_NAME
    kept = tmp_path / "damaged"

    def truncate_and_open(extra=()):
        _closed_store(tmp_path)
        db.write_bytes(b"")  # shorter than at the clean close: moved aside whole
        for suffix, data in extra:
            Path(f"{db}{suffix}").write_bytes(data)
        s = ResultStore(tmp_path)
        assert s.checked == "truncated" and len(s.damaged) == 1 and s.done() == set()
        s.close()
        return s.damaged[0]

    first = truncate_and_open([("-wal", b""), ("-shm", b"shared memory")])
    assert calls == [1] and first.kept == str(kept / base)
    assert first.reason == "truncated database (0 bytes, shorter than when it was last closed)"
    assert (kept / f"{base}-wal").read_bytes() == b"" and (kept / f"{base}-shm").read_bytes() == b"shared memory"
    assert truncate_and_open().kept == str(kept / f"{base}.1")
    (kept / f"{base}.2-wal").write_bytes(b"wal")  # kept files whose database is gone
    (kept / f"{base}.3-shm").write_bytes(b"shm")
    assert truncate_and_open().kept == str(kept / f"{base}.4")
    assert (kept / f"{base}.2-wal").read_bytes() == b"wal" and (kept / f"{base}.3-shm").read_bytes() == b"shm"
    assert sorted(p.name for p in kept.iterdir()) == sorted([base, f"{base}-wal", f"{base}-shm", f"{base}.1", f"{base}.4",
                                                             f"{base}.2-wal", f"{base}.3-shm"])


# ----------------------------------------------------------------------------- versions, in detail


def test_toolkit_version_is_the_installed_one_else_the_repositorys_pyproject(monkeypatch):
    """Installed: ``importlib.metadata``'s version, without reading any file; not installed:
    the ``pyproject.toml`` of the repository holding the package (the one beside tests/)."""
    import builtins
    from importlib import metadata

    installed = metadata.version("touchpatch")
    real_open = builtins.open
    opened = []

    def watched(file, *a, **k):
        if str(file).endswith("pyproject.toml"):
            opened.append(Path(file))
            raise OSError("not to be read")
        return real_open(file, *a, **k)

    monkeypatch.setattr(builtins, "open", watched)
    assert toolkit_version() == installed and opened == []

    def not_installed(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "version", not_installed)
    assert toolkit_version() == "unknown" and opened == [ROOT / "pyproject.toml"]


# ----------------------------------------------------------------------------- tables, in detail


def test_a_table_given_as_one_parquet_file_and_stray_files_in_a_folder(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = [{"scene_id": "b", "v": 2.5}, {"scene_id": "a", "v": 1.5}]
    one = tmp_path / "one.parquet"
    pq.write_table(pa.Table.from_pylist(rows), one)
    assert read_table(one) == sorted(rows, key=lambda r: r["scene_id"])
    assert read_columns(one, ["v", "absent"]) == {"v": [2.5, 1.5], "absent": [None, None]}
    folder = write_table(rows, tmp_path / "t", fmt="parquet")
    (folder / "notes.txt").write_text("not a part")  # neither is read
    (folder / ".part-00001-0000.parquet").write_bytes(b"hidden: a part being written")
    assert read_table(folder) == sorted(rows, key=lambda r: r["scene_id"])
    assert read_columns(folder, ["v"]) == {"v": [2.5, 1.5]}
    with pytest.raises(ValueError, match="results table not found: .*nope.parquet"):
        read_columns(tmp_path / "nope.parquet", ["v"])
    (tmp_path / "t.txt").write_text("x")
    with pytest.raises(ValueError, match="results table must be .parquet or .csv, got .*t.txt"):
        read_columns(tmp_path / "t.txt", ["v"])


def test_csv_cells_and_names_holding_line_breaks_survive_appends_and_rewrites(tmp_path):
    """A cell (or a column name) holding ``\\r``, ``\\n`` or ``\\r\\n`` reads back as written,
    also after the CSV was appended to and rewritten with a wider header."""
    name = "two\r\nlines"
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "a", "status": "ok", "note": "cr\rhere", name: 1})
        s.put({"scene_id": "b", "status": "ok", "note": "crlf\r\nhere", name: 2})
        ids = ["a", "b", "c", "d"]
        t = sync_table(s, ids, tmp_path / "results", "csv")
        s.put({"scene_id": "c", "status": "ok", "note": "lf\nhere", name: 3})
        assert sync_table(s, ids, tmp_path / "results", "csv") == t  # appended
        s.put({"scene_id": "d", "status": "ok", "note": "end\r", name: 4, "late": "x"})
        assert sync_table(s, ids, tmp_path / "results", "csv") == t  # rewritten with the new column
    got = read_table(t)
    assert all(sorted(r) == sorted(["scene_id", "status", "note", name, "late", "version.toolkit", *[
        f"version.{lib}" for lib in ("numpy", "scipy", "open3d", "libigl", "trimesh")]]) for r in got)
    assert [(r["scene_id"], r["note"], r[name], r["late"]) for r in got] == [
        ("a", "cr\rhere", 1, None), ("b", "crlf\r\nhere", 2, None), ("c", "lf\nhere", 3, None), ("d", "end\r", 4, "x")]
    assert read_columns(t, ["note", name]) == {"note": ["cr\rhere", "crlf\r\nhere", "lf\nhere", "end\r"], name: [1, 2, 3, 4]}


def test_sync_table_switched_to_the_other_format_removes_the_old_table(tmp_path):
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "a", "status": "ok", "v": 1})
        parquet = sync_table(s, ["a"], tmp_path / "results", "parquet")
        csv_table = sync_table(s, ["a"], tmp_path / "results", "csv")
        assert csv_table == tmp_path / "results.csv" and not parquet.exists() and read_table(csv_table)[0]["v"] == 1
        again = sync_table(s, ["a"], tmp_path / "results", "parquet")
        assert again == parquet and not csv_table.exists() and read_table(again)[0]["v"] == 1


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_sync_table_rewrites_when_a_row_is_replaced_under_the_same_accepted_versions(tmp_path, fmt):
    """With stale rows accepted in both calls only the count of rows removed from the store
    tells the table that a row it holds is gone (here a second replacement after a first)."""
    ids = [f"k{i}" for i in range(4)]
    with ResultStore(tmp_path) as s:
        for i in range(4):
            s.put({"scene_id": f"k{i}", "status": "ok", "v": i})
    with ResultStore(tmp_path, versions={**result_versions(), "numpy": "0.0"}) as s:
        assert s.put({"scene_id": "k1", "status": "ok", "v": 10})  # stale: replaced
        sync_table(s, ids, tmp_path / "results", fmt, reuse_stale=True)
        assert s.put({"scene_id": "k2", "status": "ok", "v": 20})
        t = sync_table(s, ids, tmp_path / "results", fmt, reuse_stale=True)
        assert s.meta("table")["rows"] == 4 and s.meta("removals") == 2
    assert read_columns(t, ["scene_id", "v"]) == {"scene_id": ["k0", "k3", "k1", "k2"], "v": [0, 3, 10, 20]}



@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_take_rows_reads_columns_of_later_parts_and_promotes_their_ints(tmp_path, fmt):
    """A table appended to in runs is several Parquet parts whose columns differ: rows failing
    only in the second run bring their ``reason`` and ``message``, and a value that was an int
    in the first part is a float in the second. The worst and failed rows a sweep report lists
    (``take_rows``) read them as the whole table does, not as the first part's schema."""
    ids = ["a", "b", "c"]
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "a", "status": "ok", "v": 1})
        t = sync_table(s, ids, tmp_path / "results", fmt)
        s.put({"scene_id": "b", "status": "ok", "v": 2.5})
        s.put({"scene_id": "c", "status": "fail", "reason": "SensingError", "message": "no contact"})
        assert sync_table(s, ids, tmp_path / "results", fmt) == t
        parts = s.meta("table")["parts"]
    assert fmt == "csv" or len(parts) == 2  # appended: the case under test
    assert take_rows(t, [2, 1], ["c", "b"], ["v", "reason", "message", "absent"]) == [
        {"scene_id": "c", "v": None, "reason": "SensingError", "message": "no contact", "absent": None},
        {"scene_id": "b", "v": 2.5, "reason": None, "message": None, "absent": None}]
    assert take_rows(t, [], [], ["v"]) == []
    with pytest.raises(ValueError, match="rows changed while the report read them"):
        take_rows(t, [0], ["z"], ["v"])
    if fmt == "parquet":
        # rows not at the positions given (parts read in another order) are looked up by their ids
        assert take_rows(t, [0, 1], ["b", "a"], ["v"]) == [{"scene_id": "b", "v": 2.5}, {"scene_id": "a", "v": 1}]
        empty = tmp_path / "empty.parquet"
        empty.mkdir()
        with pytest.raises(ValueError, match="rows changed while the report read them"):
            take_rows(empty, [0], ["a"], ["v"])


MIXED = [1, "x", [0, 0, -1], True, 2.5, None, "3", {"k": [1, "a"]}]


@pytest.mark.parametrize("values", [MIXED, [[0, 0, -1], "normal"], [True, 2], [None, "x", 3]])
def test_a_column_mixing_kinds_in_one_batch_reads_back_as_written(tmp_path, values):
    """pyarrow holds no column of numbers and text (nor lists and text, booleans and
    numbers): such a column is written as JSON text and read back value for value."""
    rows = [{"scene_id": f"k{i}", "v": v} for i, v in enumerate(values)]
    t = write_table(rows, tmp_path / "t", fmt="parquet")
    assert read_table(t) == rows
    assert read_columns(t, ["v"]) == {"v": values}
    assert take_rows(t, [1, 0], ["k1", "k0"], ["v"]) == [{"scene_id": "k1", "v": values[1]}, {"scene_id": "k0", "v": values[0]}]


def test_numpy_values_and_other_objects_in_a_mixed_column(tmp_path):
    """numpy scalars and arrays read back as their values, an object JSON has no form for as
    its text (as a CSV cell holds it)."""
    values = [np.int64(3), np.float64(2.5), np.bool_(True), np.array([1, 2]), Path("a/b"), "text"]
    t = write_table([{"v": v} for v in values], tmp_path / "t", fmt="parquet")
    got = read_columns(t, ["v"])["v"]
    assert got == [3, 2.5, True, [1, 2], "a/b", "text"]
    assert [type(v) for v in got[:3]] == [int, float, bool]


def test_a_column_whose_kind_changes_between_batches_and_runs_reads_back_as_written(tmp_path):
    """The ints of a first batch (a part written already) and then text: the part already
    written is rewritten as JSON text too, in a table written whole and in one appended to
    run by run (where later runs' ints are then JSON text as well, and a column no later part
    has stays as it was)."""
    import pyarrow.parquet as pq

    from toolkit.execution import store as store_module

    rows = [{"scene_id": f"k{i:05d}", "v": i, "w": 0.5} for i in range(BATCH)] + [{"scene_id": "z", "v": "last", "w": 1}]
    t = write_table(rows, tmp_path / "whole", fmt="parquet")
    assert read_table(t) == rows
    parts = sorted(t.iterdir())
    assert len(parts) == 2 and all(pq.read_schema(p).field("v").metadata == store_module.JSON_FIELD for p in parts)
    assert pq.read_schema(parts[0]).field("w").type == "double"  # a column that did not mix stays typed

    ids = [f"k{i}" for i in range(7)]
    with ResultStore(tmp_path / "store") as s:
        for i in range(2):
            s.put({"scene_id": f"k{i}", "status": "ok", "v": i})
        t = sync_table(s, ids, tmp_path / "results", "parquet")
        s.put({"scene_id": "k2", "status": "ok", "v": "two"})
        assert sync_table(s, ids, tmp_path / "results", "parquet") == t  # appended: a part of text
        s.put({"scene_id": "k3", "status": "ok", "v": 3})
        s.put({"scene_id": "k4", "status": "ok", "v": [4]})
        s.put({"scene_id": "k5", "status": "ok"})
        assert sync_table(s, ids, tmp_path / "results", "parquet") == t
        s.put({"scene_id": "k6", "status": "ok", "v": "six"})  # text alone: JSON text too, as the parts before say
        assert sync_table(s, ids, tmp_path / "results", "parquet") == t
        assert len(s.meta("table")["parts"]) == 4  # appended each time, not rewritten
    values = [0, 1, "two", 3, [4], None, "six"]
    assert read_columns(t, ["scene_id", "v"]) == {"scene_id": ids, "v": values}
    assert [r["v"] for r in read_table(t)] == values
    assert take_rows(t, [2, 0], ["k2", "k0"], ["v", "status"]) == [
        {"scene_id": "k2", "v": "two", "status": "ok"}, {"scene_id": "k0", "v": 0, "status": "ok"}]


def test_columns_turning_mixed_in_different_parts_are_all_kept_as_written(tmp_path):
    """Text in a first run's part, ints in a second run's part that lacks that column, then a
    run that mixes the first column within its batch and brings text for the second: both
    columns become JSON text, in every part that holds them (the text part's values encoded,
    not left raw), and every value reads back as stored."""
    import pyarrow.parquet as pq

    from toolkit.execution import store as store_module

    ids = ["r1", "r2", "r3", "r4"]
    runs = [[{"scene_id": "r1", "status": "ok", "a": "text"}],
            [{"scene_id": "r2", "status": "ok", "b": 1}],
            [{"scene_id": "r3", "status": "ok", "a": 5, "b": "x"}, {"scene_id": "r4", "status": "ok", "a": "y", "b": "z"}]]
    with ResultStore(tmp_path / "store") as s:
        for rows in runs:
            for r in rows:
                s.put(r)
            t = sync_table(s, ids, tmp_path / "results", "parquet")
        assert len(s.meta("table")["parts"]) == 3  # appended each run
    assert read_columns(t, ["scene_id", "a", "b"]) == {"scene_id": ids, "a": ["text", None, 5, "y"], "b": [None, 1, "x", "z"]}
    for part in sorted(t.iterdir()):
        schema = pq.read_schema(part)
        assert all(schema.field(c).metadata == store_module.JSON_FIELD for c in ("a", "b") if c in schema.names)


def test_a_table_whose_parts_disagree_on_a_type_is_a_clear_error(tmp_path):
    """Parts written by another program (or by an older toolkit, which started a new part
    of text after one of ints) that no reader can unify: one line saying what to do."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder = tmp_path / "t.parquet"
    folder.mkdir()
    pq.write_table(pa.Table.from_pylist([{"scene_id": "a", "v": 1}]), folder / "part-00000-0000.parquet")
    pq.write_table(pa.Table.from_pylist([{"scene_id": "b", "v": "x"}]), folder / "part-00000-0001.parquet")
    for read in (read_table, lambda t: read_columns(t, ["v"])):
        with pytest.raises(ValueError, match=r"t.parquet: its parts disagree on a column's type .*delete it and run the same command again"):
            read(folder)

# ----------------------------------------------------------------------------- the inspection command, in detail


def test_the_inspection_commands_help_and_record_layout(tmp_path, capsys):
    from toolkit.execution.store import main

    with pytest.raises(SystemExit) as stop:
        main(["-h"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: python -m toolkit.execution.store [-h] folder [keys ...]\n")
    assert "\n\ninspect a result store\n\n" in out
    words = " ".join(out.split())
    for text in ("folder the store's folder (a sweep's output folder)", "keys keys (scene ids) to print"):
        assert text in words
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "a", "status": "ok", "v": [1, 2]})
    assert main([str(tmp_path), "a"]) == 0  # one field per line, indented by one
    want = {"key": "a", "versions": dict(sorted(result_versions().items())), "row": {"scene_id": "a", "status": "ok", "v": [1, 2]}}
    assert capsys.readouterr().out == json.dumps(want, indent=1) + "\n"


def test_sync_table_leaves_stale_rows_out_by_default_and_gives_unknown_versions_a_column(tmp_path):
    """Rows of other versions go into the table only with ``reuse_stale``; a row migrated
    from the older layout (no versions known) still has a ``version.toolkit`` cell, null."""
    write_json(tmp_path / "results" / "old.json", {"scene_id": "old", "status": "ok", "v": 0})
    with ResultStore(tmp_path) as s:
        assert s.migrated == 1
        t = sync_table(s, ["old"], tmp_path / "results", "parquet", reuse_stale=True)
        assert read_table(t) == [{"scene_id": "old", "status": "ok", "v": 0, "version.toolkit": None}]
        assert sync_table(s, ["old"], tmp_path / "mine", "parquet") is None  # stale: left out
        s.put({"scene_id": "new", "status": "ok", "v": 1})
        mine = sync_table(s, ["old", "new"], tmp_path / "mine", "parquet")
        assert [r["scene_id"] for r in read_table(mine)] == ["new"]


def test_a_csv_table_is_appended_in_place_and_rewritten_when_cut_short(tmp_path):
    import os

    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "a", "status": "ok", "v": 1})
        t = sync_table(s, ["a", "b", "c"], tmp_path / "results", "csv")
        inode = os.stat(t).st_ino
        s.put({"scene_id": "b", "status": "ok", "v": 2})
        assert sync_table(s, ["a", "b", "c"], tmp_path / "results", "csv") == t
        assert os.stat(t).st_ino == inode and read_columns(t, ["v"]) == {"v": [1, 2]}  # appended, not rewritten
        t.write_bytes(t.read_bytes()[:-5])  # cut short behind the store's back
        s.put({"scene_id": "c", "status": "ok", "v": 3})
        assert sync_table(s, ["a", "b", "c"], tmp_path / "results", "csv") == t
        assert read_columns(t, ["scene_id", "v"]) == {"scene_id": ["a", "b", "c"], "v": [1, 2, 3]}  # rewritten whole


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_two_tables_of_one_store_kept_in_turn(tmp_path, fmt):
    """The store records the state of the last table written: a table at another path is
    rewritten, not appended from where the other one stood."""
    ids = ["a", "b", "c"]
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "a", "status": "ok"})
        one = sync_table(s, ids, tmp_path / "one", fmt)
        s.put({"scene_id": "b", "status": "ok"})
        two = sync_table(s, ids, tmp_path / "two", fmt)
        s.put({"scene_id": "c", "status": "ok"})
        assert sync_table(s, ids, tmp_path / "one", fmt) == one
        assert sorted(read_columns(one, ["scene_id"])["scene_id"]) == ids
        assert sorted(read_columns(two, ["scene_id"])["scene_id"]) == ["a", "b"]


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_a_plan_without_stored_rows_removes_the_table_of_another_plan(tmp_path, fmt):
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "a", "status": "ok"})
        t = sync_table(s, ["a"], tmp_path / "results", fmt)
        assert t.exists()
        assert sync_table(s, ["b"], tmp_path / "results", fmt) is None and not t.exists()
        assert sync_table(s, ["a"], tmp_path / "results", fmt) == t and read_columns(t, ["scene_id"]) == {"scene_id": ["a"]}
        assert sync_table(s, ["a"], tmp_path / "results", fmt) == t  # nothing new: still the table's path


def test_a_table_rewritten_over_one_leaves_no_old_folder_even_after_a_crashed_rewrite(tmp_path):
    import os

    rows = [{"scene_id": "a", "v": 1}]
    t = write_table(rows, tmp_path / "t", "parquet")
    leftover = tmp_path / f".t.parquet.{os.getpid()}.old"  # as a rewrite killed mid-swap leaves it
    leftover.mkdir()
    (leftover / "part-00000-0000.parquet").write_bytes(b"old part")
    assert write_table([{"scene_id": "b", "v": 2}], tmp_path / "t", "parquet") == t
    assert read_table(t) == [{"scene_id": "b", "v": 2}] and sorted(p.name for p in tmp_path.iterdir()) == ["t.parquet"]


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_three_appends_keep_every_row_once_and_count_them(tmp_path, fmt):
    ids = ["a", "b", "c"]
    with ResultStore(tmp_path) as s:
        for n, key in enumerate(ids, 1):
            s.put({"scene_id": key, "status": "ok", "v": n})
            t = sync_table(s, ids, tmp_path / "results", fmt)
            state = s.meta("table")
            assert state["rows"] == n and state["upto"] == 2 * n - 1  # the sequence numbers are 1, 3, 5
            s.put({"scene_id": f"{key}-other", "status": "ok", "v": 0})  # outside the plan: never in its table
        assert read_columns(t, ["scene_id", "v"]) == {"scene_id": ids, "v": [1, 2, 3]}
        if fmt == "parquet":
            assert state["parts"] == sorted(p.name for p in t.iterdir()) == [
                "part-00000-0000.parquet", "part-00001-0000.parquet", "part-00002-0000.parquet"]
        else:
            assert state["bytes"] == t.stat().st_size and state["columns"] == _csv_header_of(t)


def _csv_header_of(path: Path) -> list:
    import csv

    with open(path, newline="", encoding="utf-8") as fh:
        return next(csv.reader(fh))


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_an_append_with_stale_rows_accepted_takes_a_stale_row_stored_since(tmp_path, fmt):
    """A row stored by other versions after the last call (and a stray folder in a Parquet
    table, removed like an unrecorded part)."""
    old = {**result_versions(), "numpy": "0.0"}
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "a", "status": "ok"})
        t = sync_table(s, ["a", "b"], tmp_path / "results", fmt, reuse_stale=True)
        size = t.stat().st_size
    with ResultStore(tmp_path, versions=old) as s:
        s.put({"scene_id": "b", "status": "ok"})
    if fmt == "parquet":
        (t / "stray").mkdir()
    with ResultStore(tmp_path) as s:
        assert sync_table(s, ["a", "b"], tmp_path / "results", fmt, reuse_stale=True) == t
        state = s.meta("table")
        assert len(state["parts"]) == 2 if fmt == "parquet" else state["bytes"] > size  # appended
    cols = read_columns(t, ["scene_id", "version.numpy"])
    assert cols["scene_id"] == ["a", "b"] and [str(v) for v in cols["version.numpy"]] == [result_versions()["numpy"], "0.0"]
    assert not (t / "stray").exists()


@pytest.mark.parametrize("key", ["a/b", "a\\b", ".hidden", "", 5, None])
def test_a_key_that_is_not_a_file_safe_string_is_refused(tmp_path, key):
    """Keys name files of the older layout and of ``damaged/``: no separator, no dot file."""
    with ResultStore(tmp_path) as s:
        with pytest.raises(ValueError, match=f"a result row needs a file-safe string scene_id, got {re.escape(repr(key))}$"):
            s.put({"status": "ok"}, key=key)
        assert len(s) == 0 and s.put({"status": "ok"}, key="a.b-c_d")  # dots and dashes inside are fine


def test_parquet_row_groups_hold_batch_rows(tmp_path):
    import pyarrow.parquet as pq

    t = write_table(({"scene_id": f"s{i:05d}", "v": i} for i in range(BATCH + 1)), tmp_path / "t", "parquet")
    (part,) = t.iterdir()
    meta = pq.ParquetFile(part).metadata
    assert [meta.row_group(i).num_rows for i in range(meta.num_row_groups)] == [BATCH, 1]


def test_a_status_that_is_not_text_is_recorded_as_none(tmp_path):
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "a", "status": 3})
        s.put({"scene_id": "b", "status": "ok"})
        assert sorted(s.scan()) == [("a", None, True), ("b", "ok", True)] and s.get("a")["status"] == 3


def _without_pyarrow(monkeypatch) -> None:
    """Make every import of pyarrow fail from here on in the test, as where it is not installed."""
    import builtins

    real_import = builtins.__import__

    def no_pyarrow(name, *a, **k):
        if name == "pyarrow" or name.startswith("pyarrow."):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)


def test_without_pyarrow_tables_are_csv(tmp_path, monkeypatch):
    import toolkit.execution.store as store

    _without_pyarrow(monkeypatch)
    assert not store.have_pyarrow()
    assert write_table([{"scene_id": "a"}], tmp_path / "t") == tmp_path / "t.csv"
    with pytest.raises(ValueError, match=r"table format 'parquet' needs pyarrow \(pip install pyarrow\), which is not installed"):
        write_table([{"scene_id": "a"}], tmp_path / "t", "parquet")


def test_a_csv_table_widened_by_two_appends_in_turn(tmp_path):
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "a", "status": "ok", "v": 1})
        t = sync_table(s, ["a", "b", "c"], tmp_path / "results", "csv")
        s.put({"scene_id": "b", "status": "ok", "v": 2, "x": 20})
        sync_table(s, ["a", "b", "c"], tmp_path / "results", "csv")
        s.put({"scene_id": "c", "status": "ok", "v": 3, "y": 30})
        sync_table(s, ["a", "b", "c"], tmp_path / "results", "csv")
        assert s.meta("table")["columns"] == _csv_header_of(t)
    assert read_columns(t, ["scene_id", "x", "y"]) == {"scene_id": ["a", "b", "c"], "x": [None, 20, None], "y": [None, None, 30]}


def test_records_go_on_past_a_damaged_row_and_name_a_database_failing_mid_read(tmp_path, monkeypatch):
    import toolkit.execution.store as store

    with ResultStore(tmp_path) as s:
        for key in ("a", "b", "c", "d"):
            s.put({"scene_id": key, "status": "ok"})
        for key in ("b", "c"):
            s._db.execute("UPDATE rows SET row = ? WHERE id = ?", ("{", key))
        assert [k for _, k, _, _ in s.records()] == ["a", "d"] and [d.key for d in s.damaged] == ["b", "c"]

    class Failing(sqlite3.Cursor):
        def fetchmany(self, *a):
            raise sqlite3.DatabaseError("database disk image is malformed")

    class Connection(sqlite3.Connection):
        def cursor(self, *a):
            return super().cursor(Failing)

    real = sqlite3.connect
    monkeypatch.setattr(store.sqlite3, "connect", lambda *a, **k: real(*a, factory=Connection, **k))
    with ResultStore(tmp_path) as s:
        db = tmp_path / DB_NAME
        with pytest.raises(store.StoreDamaged) as err:
            list(s.records())
        assert str(err.value) == (f"{db} is damaged (database disk image is malformed); move it aside and run again "
                                  f"(what SQLite can still read: sqlite3 {db} .recover)")


# ----------------------------------------------------------------------------- opening, migrating and writing, in detail


def test_a_store_and_a_table_in_folders_not_yet_made(tmp_path):
    with ResultStore(tmp_path / "a" / "b") as s:
        assert s.checked == "new" and (tmp_path / "a" / "b" / DB_NAME).is_file()
        assert s.put({"scene_id": "k", "status": "ok"})
    for fmt in ("csv", "parquet"):
        t = write_table([{"scene_id": "k", "v": 1}], tmp_path / fmt / "deep" / "t", fmt)
        assert t == tmp_path / fmt / "deep" / f"t.{fmt}" and read_table(t) == [{"scene_id": "k", "v": 1}]


def test_after_a_killed_run_the_structural_check_runs(tmp_path, monkeypatch):
    """A write-ahead log left with frames (a run killed): SQLite's check runs, and a failing
    one moves the database aside (the rows are not read one by one: only ``"changed"`` does)."""
    killed = ResultStore(tmp_path)
    killed.put({"scene_id": "a", "status": "ok"})  # still open: its log holds the commit
    _check_fails_with(monkeypatch, ["Page 2: btreeInitPage() returns error code 11"])
    with ResultStore(tmp_path) as s:
        assert s.checked == "crashed" and len(s.damaged) == 1
        assert s.damaged[0].reason == "damaged database: Page 2: btreeInitPage() returns error code 11"
        assert s.done() == set()
    killed._db.close()


def test_an_unreadable_database_is_named_with_sqlites_reason(tmp_path):
    (tmp_path / DB_NAME).write_bytes(b"not a database " * 64)
    with ResultStore(tmp_path) as s:
        (bad,) = s.damaged
        assert (bad.key, bad.where, bad.reason) == (None, str(tmp_path / DB_NAME), "unreadable database: file is not a database")
        assert Path(bad.kept).read_bytes() == b"not a database " * 64 and s.done() == set()


def test_the_connection_waits_30_s_for_another_writers_lock(tmp_path):
    """Two processes writing one store (two sweeps, a sweep and the inspection command) wait
    for each other's commits rather than failing at once: SQLite's busy timeout, in ms."""
    with ResultStore(tmp_path) as s:
        assert s._db.execute("PRAGMA busy_timeout").fetchone() == (30000,)


def test_migration_in_detail(tmp_path):
    """Every valid file migrated (counted), dot files left alone, damaged and unreadable files
    kept with their key, place and reason, and a file whose key is already stored kept aside
    while the stored record stands."""
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "e", "status": "ok", "v": "stored"})
    legacy, kept = tmp_path / "results", tmp_path / "damaged"
    legacy.mkdir()
    for key in ("a", "b", "e"):
        write_json(legacy / f"{key}.json", {"scene_id": key, "status": "ok", "v": "legacy"})
    write_json(legacy / ".hidden.json", {"scene_id": ".hidden", "status": "ok"})
    (legacy / "c.json").write_text("{\"scene_id\": ")
    (legacy / "d.json").write_bytes(b"\xff\xfe{}")
    e_text = (legacy / "e.json").read_text()
    with ResultStore(tmp_path) as s:
        assert s.migrated == 2 and s.done(reuse_stale=True) == {"a", "b", "e"}
        assert s.damaged == [
            store_mod().Damaged("c", str(legacy / "c.json"), str(kept / "c.json"),
                                "not JSON (Expecting value: line 1 column 14 (char 13))"),
            store_mod().Damaged("d", str(legacy / "d.json"), str(kept / "d.json"),
                                "unreadable: 'utf-8' codec can't decode byte 0xff in position 0: invalid start byte"),
            store_mod().Damaged("e", str(legacy / "e.json"), str(kept / "e.json"), "a record of this key is already stored"),
        ]
        assert s.get("e")["v"] == "stored" and "e" in s and s.get("a")["v"] == "legacy"
    assert (kept / "e.json").read_text() == e_text and (kept / "d.json").read_bytes() == b"\xff\xfe{}"
    assert sorted(p.name for p in legacy.iterdir()) == [".hidden.json"]  # left alone, so the folder stays


def test_a_migrated_file_never_replaces_one_kept_earlier(tmp_path):
    """Found by this review: a damaged legacy file, or one of a key already stored, was moved
    to ``damaged/<key>.json`` over a file kept there by an earlier migration (the older layout
    written again, or another ``legacy`` folder), which was lost."""
    kept = tmp_path / "damaged"
    kept.mkdir()
    (kept / "a.json").write_text("kept first")
    (kept / "a.json.1").write_text("kept second")
    (kept / "b.json").write_text("kept b")
    with ResultStore(tmp_path) as s:
        s.put({"scene_id": "b", "status": "ok"})
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "a.json").write_text("damaged again")
    write_json(tmp_path / "results" / "b.json", {"scene_id": "b", "status": "ok", "v": 1})
    with ResultStore(tmp_path) as s:
        assert [d.kept for d in s.damaged] == [str(kept / "a.json.2"), str(kept / "b.json.1")]
    assert [(kept / n).read_text() for n in ("a.json", "a.json.1", "a.json.2", "b.json")] == [
        "kept first", "kept second", "damaged again", "kept b"]
    assert json.loads((kept / "b.json.1").read_text())["v"] == 1


def store_mod():
    import toolkit.execution.store as store

    return store


def test_put_refuses_what_is_not_a_row_or_not_strict_json_and_counts_duplicates(tmp_path):
    with ResultStore(tmp_path) as s:
        with pytest.raises(ValueError, match=r"^a result row must be a dict, got list$"):
            s.put([("scene_id", "a")])
        for bad in (float("nan"), float("inf")):  # JSON has no NaN: another reader could not read the row
            with pytest.raises(ValueError, match=r"^result row a: v is not finite \(Out of range float values"):
                s.put({"scene_id": "a", "status": "ok", "v": bad})
        with pytest.raises(ValueError, match=r"^result row a: errors\.k1\[1\], errors\.k2\[0\] are not finite "):
            s.put({"scene_id": "a", "status": "ok", "errors": {"k1": [0.1, float("nan")], "k2": [float("-inf")]}})
        assert len(s) == 0 and s.get("a") is None
        assert s.put({"scene_id": "a", "status": "ok"})
        assert not s.put({"scene_id": "a", "status": "ok"}) and not s.put({"scene_id": "a", "status": "ok"})
        assert s.duplicates == 2


def test_only_the_last_connection_closing_records_the_clean_close(tmp_path):
    stamp = tmp_path / f"{DB_NAME}.closed"
    first, second = ResultStore(tmp_path), ResultStore(tmp_path)
    first.put({"scene_id": "a", "status": "ok"})
    first.close()
    assert not stamp.exists()  # the other one is open: its log is not checkpointed yet
    second.close()
    st = (tmp_path / DB_NAME).stat()
    assert stamp.read_text(encoding="utf-8") == f"{st.st_size} {st.st_mtime_ns}\n"
    with ResultStore(tmp_path) as s:
        assert s.checked == "trusted" and s.done() == {"a"}
    gone = ResultStore(tmp_path)
    for suffix in ("", "-wal", "-shm"):
        Path(f"{tmp_path / DB_NAME}{suffix}").unlink(missing_ok=True)
    gone.close()  # its database deleted behind its back: nothing to record, no error
    assert not stamp.exists()


def test_table_format_errors_are_exact(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match=r"^table format must be 'auto', 'parquet' or 'csv', got 'xlsx'$"):
        write_table([{"scene_id": "a"}], tmp_path / "t", "xlsx")
    _without_pyarrow(monkeypatch)
    with pytest.raises(ValueError, match=r"^table format 'parquet' needs pyarrow \(pip install pyarrow\), which is not installed$"):
        write_table([{"scene_id": "a"}], tmp_path / "t", "parquet")


def test_a_value_that_does_not_fit_the_parts_types_starts_a_new_part(tmp_path):
    """Found by this review: a column of integers in the first :data:`BATCH` rows and a float
    (0.5) in a later batch: the float was cast into the part's integer column, **silently
    truncated** to 0. Now that batch starts a new part and reads back exactly."""
    rows = [{"scene_id": f"s{i:05d}", "v": i} for i in range(BATCH)] + [{"scene_id": "t0", "v": 0.5}, {"scene_id": "t1", "v": 2}]
    t = write_table(iter(rows), tmp_path / "t", "parquet")
    assert sorted(p.name for p in t.iterdir()) == ["part-00000-0000.parquet", "part-00000-0001.parquet"]
    cols = read_columns(t, ["scene_id", "v"])
    got = dict(zip(cols["scene_id"], cols["v"]))
    assert got["t0"] == 0.5 and got["t1"] == 2 and all(got[f"s{i:05d}"] == i for i in range(BATCH))


def test_a_later_batch_that_fits_the_part_stays_in_it_with_every_value(tmp_path):
    # the part's columns from a first batch of floats; the second batch's rows lack columns
    # (none has all three, its first row lacks one), hold them in another order, and hold
    # integers where the part has floats (cast exactly, no new part): one part, every value read back
    first = [{"scene_id": f"s{i:05d}", "v": i + 0.25, "w": "x"} for i in range(BATCH)]
    second = [{"scene_id": "t0", "w": "y"}, {"v": 3, "scene_id": "t1"}, {"scene_id": "t2", "v": 4}]
    t = write_table(iter(first + second), tmp_path / "t", "parquet")
    assert [p.name for p in t.iterdir()] == ["part-00000-0000.parquet"]
    cols = read_columns(t, ["scene_id", "v", "w"])
    got = {k: (v, w) for k, v, w in zip(cols["scene_id"], cols["v"], cols["w"])}
    assert got["t0"] == (None, "y") and got["t1"] == (3.0, None) and got["t2"] == (4.0, None)
    assert all(got[f"s{i:05d}"] == (i + 0.25, "x") for i in range(BATCH))


def test_write_table_over_the_leftover_of_a_crashed_write(tmp_path):
    import os

    left = tmp_path / f".t.parquet.{os.getpid()}.tmp"
    left.mkdir()
    (left / "part-00000-0007.parquet").write_bytes(b"half a part")
    t = write_table([{"scene_id": "a"}], tmp_path / "t", "parquet")
    assert [p.name for p in t.iterdir()] == ["part-00000-0000.parquet"] and not left.exists()
    assert read_table(t) == [{"scene_id": "a"}]


def test_an_empty_csv_table_is_an_empty_file(tmp_path):
    t = write_table(iter(()), tmp_path / "t", "csv")
    assert t == tmp_path / "t.csv" and t.read_bytes() == b""
    assert read_table(t) == [] and read_columns(t, ["scene_id"]) == {"scene_id": []}
