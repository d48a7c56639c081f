"""Durable, idempotent storage of result rows (one per key), and the table made from them.

The store: one SQLite database per folder
-----------------------------------------
:class:`ResultStore` keeps every finished row in ``<folder>/results.sqlite`` (the standard
library's :mod:`sqlite3`), one record per key, each committed as it arrives. Why SQLite and not
one JSON file per scene:

- a commit is atomic (write-ahead log): a run killed at any moment keeps every row committed
  before and cannot leave half a record, so a damaged record can only come from outside (a
  disk fault, a hand edit, a file copied half way);
- the key is the primary key: a second row for a stored key is refused by construction, so
  duplicates cannot arise whatever an engine retried;
- the done set is one indexed column (key, status, versions) read without parsing any row,
  so a resume costs what is left to do, not what is done; at a million scenes it is one file,
  not a million inodes in one folder;
- one record stays inspectable with one command (``python -m toolkit.execution.store OUT ID``
  prints it as JSON; or ``sqlite3 OUT/results.sqlite "select row from rows where id='ID'"``).

Every row is checked when it is stored and again whenever it is read back (a JSON object,
holding its own key in ``id_column`` and every ``required`` column). A record that fails
is damaged: it is moved aside (out of ``rows`` into the ``damaged`` table of the same
database, kept for inspection, never deleted), listed in :attr:`ResultStore.damaged`, and its
key counts as not done, so it runs again. A database that SQLite cannot read is moved
whole to ``<folder>/damaged/`` and a fresh one started (listed the same way). Opening costs
what the database's state asks for (:attr:`ResultStore.checked`): nothing when this class
closed it cleanly and its size and mtime are unchanged since (``results.sqlite.closed``);
SQLite's structural check (``PRAGMA quick_check``, one read of the file) after a killed run;
that and every row checked after any other change; and a database shorter than at its last
close is moved aside whole.

Folders of the older layout (``<folder>/results/<key>.json``, one file per row) are migrated
on opening: every valid file becomes a record (with unknown versions, so stale: see below)
and is then removed; a damaged file (truncated, not JSON, not a row, another key) is moved to
``<folder>/damaged/`` (as ``<key>.json``, or ``<key>.json.1``, ``.2``, ... beside one kept
earlier) and reported.

Versions
--------
Every record carries the versions of what made it (:func:`result_versions`: the toolkit and
numpy, scipy, open3d, libigl, trimesh, the libraries that change results), those of the
process that stores it. A record whose versions differ from the current ones in any entry is
*stale*: it does not count as done (it is recomputed and replaced) unless the caller accepts
stale rows (``reuse_stale=True``); either way stale records are counted. Records migrated
from the older layout have unknown versions, so they are stale.

The table
---------
:func:`sync_table` writes the rows of a plan (a set of keys) into ``<stem>.parquet/``, a
folder of Parquet parts (pyarrow; row groups of :data:`BATCH` rows, a new part per run or
when the columns change), or ``<stem>.csv`` where pyarrow is not installed. A later run
appends only the rows stored since (tracked in the database, so a crash between writing a
part and recording it leaves an orphan part that the next run removes); the table is
rewritten whole only when the plan, the accepted versions or the format change, or when a
published row was replaced. :func:`read_columns` reads only the columns asked for, from
either layout. Neither the table nor any other file repeats every row in JSON.
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import shutil
import sqlite3
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Collection, Iterable, Iterator, Literal, Sequence

Format = Literal["auto", "parquet", "csv"]


def folder_stamp() -> str:
    """The current UTC time as every output folder and file of the toolkit is named by it,
    ``20261217-004500Z``: sortable, and the same on every machine of a cluster. (Here, at
    the bottom of the layers, because a damaged store's kept copy is named by it too.)"""
    return time.strftime("%Y%m%d-%H%M%SZ", time.gmtime())


#: Columns first in the table, in this order (the rest follow, sorted; the versions last).
LEADING = ("scene_id", "mesh", "point", "setting", "status", "reason")

#: The database's file name inside the store's folder.
DB_NAME = "results.sqlite"

#: Libraries whose versions can change a result (distribution names), besides the toolkit.
RESULT_LIBRARIES = ("numpy", "scipy", "open3d", "libigl", "trimesh")

#: Prefix of the version columns of the table (``version.toolkit``, ``version.numpy``, ...).
VERSION_PREFIX = "version."

#: Rows per Parquet row group and per CSV write (the table writer's memory bound).
BATCH = 5000

#: Parquet parts of a table (one is added per run) beyond which it is rewritten as one.
MAX_PARTS = 64

_SCHEMA = """
CREATE TABLE IF NOT EXISTS rows (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    status TEXT,
    versions TEXT NOT NULL,
    stored_at REAL NOT NULL,
    row TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS damaged (
    id TEXT,
    reason TEXT NOT NULL,
    found_at REAL NOT NULL,
    row TEXT
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


class StoreDamaged(RuntimeError):
    """The database of a store failed while being read (a damaged file); the message names
    it and what to do."""


def have_pyarrow() -> bool:
    """True when ``pyarrow`` (with Parquet support) can be imported."""
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


# ----------------------------------------------------------------------------- versions


def toolkit_version() -> str:
    """The installed toolkit's version (``importlib.metadata``), else ``pyproject.toml``'s,
    else ``"unknown"``."""
    from importlib import metadata

    try:
        return metadata.version("touchpatch")
    except metadata.PackageNotFoundError:
        pass
    import tomllib

    try:
        with open(Path(__file__).resolve().parents[2] / "pyproject.toml", "rb") as fh:
            return str(tomllib.load(fh)["project"]["version"])
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return "unknown"


@functools.lru_cache(maxsize=1)
def result_versions() -> dict[str, str]:
    """``{"toolkit": ..., "numpy": ..., ...}``: the versions that can change a result
    (:data:`RESULT_LIBRARIES`; ``"absent"`` for one not installed)."""
    from importlib import metadata

    out = {"toolkit": toolkit_version()}
    for lib in RESULT_LIBRARIES:
        try:
            out[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            out[lib] = "absent"
    return out


def _versions_text(versions: dict[str, Any] | None) -> str:
    return json.dumps(versions, sort_keys=True) if versions is not None else "null"


# ----------------------------------------------------------------------------- store


@dataclass(frozen=True)
class Damaged:
    """A damaged record found by a store: its key (None when unknown), where it was (the
    file, or ``results.sqlite``), where it is kept now, and why it is damaged."""

    key: str | None
    where: str
    kept: str
    reason: str

    def __str__(self) -> str:
        return f"{self.where} ({self.reason}; kept in {self.kept})"


def _safe_key(key: Any) -> bool:
    return isinstance(key, str) and bool(key) and "/" not in key and "\\" not in key and not key.startswith(".")


class ResultStore:
    """The result records of one folder (see the module docstring).

    Parameters
    ----------
    folder : path
        The store's folder (created): ``folder/results.sqlite``.
    id_column : str
        Column of a row that holds its key (a row given without a key is stored under it; a
        row read back whose value there differs from its key is damaged).
    required : sequence of str
        Columns every row must have (a row without one is refused, and damaged when read).
    legacy : path, optional
        Folder of the older one-file-per-row layout (``<key>.json``) to migrate; default
        ``folder/results``. ``*.error.json`` and dot files there are left alone.
    versions : dict, optional
        The current versions (default :func:`result_versions`).

    Attributes
    ----------
    duplicates : int
        Rows refused because a current row was already stored under their key.
    damaged : list of Damaged
        Damaged records found by this instance (moved aside; their keys run again).
    migrated : int
        Rows imported from the older layout when opening.
    checked : str
        What opening found: ``"new"``, ``"trusted"`` (closed cleanly by this class, unchanged
        since: not read), ``"truncated"`` (shorter than at that close: moved aside whole),
        ``"crashed"`` (a run was killed: SQLite's structural check run) or ``"changed"`` (changed by something else: the structural check and every row
        checked). Only a clean close makes the next opening cheap.
    """

    def __init__(self, folder: str | Path, *, id_column: str = "scene_id", required: Sequence[str] = (),
                 legacy: str | Path | None = None, versions: dict[str, str] | None = None) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / DB_NAME
        self.id_column = id_column
        self.required = tuple(required)
        self.versions = dict(versions) if versions is not None else result_versions()
        self._vtext = _versions_text(self.versions)
        self.duplicates = 0
        self.damaged: list[Damaged] = []
        self.migrated = 0
        self.checked = self._closed_state()
        self._stamp.unlink(missing_ok=True)  # until this instance closes cleanly
        if self.checked == "truncated":
            size = self.path.stat().st_size
            kept = self._quarantine_db()
            self.damaged.append(Damaged(None, str(self.path), str(kept), f"truncated database ({size} bytes, "
                                        "shorter than when it was last closed)"))
        self._db = self._open()
        if self.checked in ("crashed", "changed"):
            self._verify(full=self.checked == "changed")
        self._migrate(Path(legacy) if legacy is not None else self.folder / "results")

    # -- trusting what is on disk

    @property
    def _stamp(self) -> Path:
        return self.folder / f"{DB_NAME}.closed"

    def _closed_state(self) -> str:
        """How far the database on disk can be trusted: ``"trusted"`` (as this class closed it:
        same size and mtime, no write-ahead log with frames left), ``"new"`` (none yet), ``"crashed"`` (a
        write-ahead log is left: a run was killed) or ``"changed"`` (touched by something else
        since, or never closed by this class)."""
        if not self.path.exists():
            return "new"
        wal = Path(f"{self.path}-wal")
        if wal.exists() and wal.stat().st_size > 0:  # (a reader, such as main() below, may leave an empty one)
            return "crashed"
        try:
            size, mtime = (int(x) for x in self._stamp.read_text(encoding="utf-8").split())
        except (OSError, ValueError):
            return "changed"
        st = self.path.stat()
        if st.st_size < size:  # SQLite never shrinks the file here (no VACUUM): cut short
            return "truncated"
        return "trusted" if (st.st_size, st.st_mtime_ns) == (size, mtime) else "changed"

    def _verify(self, full: bool) -> None:
        """After a crash, SQLite's own structural check (``PRAGMA quick_check``, reads the whole
        file once); after an outside change, also every row checked (damaged ones moved aside).
        A database that fails is moved aside whole."""
        why = ""
        try:
            result = [r[0] for r in self._db.execute("PRAGMA quick_check(5)").fetchall()]
            if result != ["ok"]:
                why = "; ".join(result)
        except sqlite3.DatabaseError as err:
            why = str(err)
        if why:
            self._db.close()
            kept = self._quarantine_db()
            self.damaged.append(Damaged(None, str(self.path), str(kept), f"damaged database: {why}"))
            self._db = self._connect()
            return
        if full:
            for _ in self.records():
                pass

    # -- opening

    def _connect(self) -> sqlite3.Connection:
        db = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        db.execute("PRAGMA journal_mode=WAL")  # a commit survives the process being killed
        db.execute("PRAGMA synchronous=NORMAL")
        db.executescript(_SCHEMA)
        db.execute("SELECT count(*) FROM rows").fetchone()  # reads the key index: a damaged file fails here
        return db

    def _open(self) -> sqlite3.Connection:
        try:
            return self._connect()
        except sqlite3.DatabaseError as err:
            kept = self._quarantine_db()
            self.damaged.append(Damaged(None, str(self.path), str(kept), f"unreadable database: {err}"))
            return self._connect()

    def _quarantine_db(self) -> Path:
        dest = self.folder / "damaged"
        dest.mkdir(exist_ok=True)
        stamp = folder_stamp()
        base = kept = dest / f"{DB_NAME}.{stamp}.{os.getpid()}"
        n = 1
        while any(Path(f"{kept}{s}").exists() for s in ("", "-wal", "-shm")):  # a second one this second
            kept, n = Path(f"{base}.{n}"), n + 1
        for suffix in ("", "-wal", "-shm"):
            src = Path(f"{self.path}{suffix}")
            if src.exists():
                os.replace(src, Path(f"{kept}{suffix}"))
        return kept

    def _migrate(self, legacy: Path) -> None:
        """Import ``legacy/<key>.json`` files (the older layout), then remove them; damaged
        ones go to ``folder/damaged/``."""
        if not legacy.is_dir():
            return
        files = [f for f in legacy.iterdir() if f.is_file() and f.suffix == ".json"
                 and not f.name.startswith(".") and not f.name.endswith(".error.json")]
        if not files:
            return
        dest = self.folder / "damaged"
        for f in sorted(files):
            key = f.name[: -len(".json")]
            try:
                text = f.read_text(encoding="utf-8")
                row, why = self._parse(key, text)
            except (OSError, UnicodeDecodeError) as err:
                row, why = None, f"unreadable: {err}"
            if row is None:
                kept = _free_name(dest, f.name)
                os.replace(f, kept)
                self.damaged.append(Damaged(key, str(f), str(kept), why))
                continue
            with self._db:
                self._db.execute("BEGIN")
                exists = self._db.execute("SELECT 1 FROM rows WHERE id = ?", (key,)).fetchone()
                if not exists:
                    self._db.execute("INSERT INTO rows (id, status, versions, stored_at, row) VALUES (?, ?, ?, ?, ?)",
                                     (key, _status(row), "null", f.stat().st_mtime, text))
                    self.migrated += 1
            if exists:  # two records of one key: the stored one stands, the file is kept aside
                kept = _free_name(dest, f.name)
                os.replace(f, kept)
                self.damaged.append(Damaged(key, str(f), str(kept), "a record of this key is already stored"))
            else:
                f.unlink()
        if not any(legacy.iterdir()):
            legacy.rmdir()

    # -- checking

    def _parse(self, key: str, text: str) -> tuple[dict[str, Any] | None, str]:
        """``(row, "")`` for a valid record of ``key``, else ``(None, why)``."""
        try:
            row = json.loads(text)
        except (json.JSONDecodeError, TypeError) as err:
            return None, f"not JSON ({err})"
        return self._check(key, row)

    def _check(self, key: str, row: Any) -> tuple[dict[str, Any] | None, str]:
        if not isinstance(row, dict):
            return None, f"not a row: a JSON {type(row).__name__}"
        if self.id_column in row and row[self.id_column] != key:
            return None, f"{self.id_column} {row[self.id_column]!r} is not the key {key!r}"
        missing = [c for c in self.required if c not in row]
        if missing:
            return None, f"no {', '.join(missing)}"
        return row, ""

    def _set_damaged(self, key: str, text: str | None, why: str) -> None:
        with self._db:
            self._db.execute("BEGIN")
            self._db.execute("INSERT INTO damaged (id, reason, found_at, row) VALUES (?, ?, ?, ?)", (key, why, time.time(), text))
            self._db.execute("DELETE FROM rows WHERE id = ?", (key,))
            self._bump("removals")
        self.damaged.append(Damaged(key, f"{self.path} (row {key})", f"{self.path} (table damaged)", why))

    def _bump(self, name: str) -> None:
        self._db.execute("INSERT INTO meta (key, value) VALUES (?, '1') ON CONFLICT(key) DO UPDATE SET value = value + 1",
                         (name,))

    # -- writing

    def put(self, row: dict[str, Any], key: str | None = None) -> bool:
        """Store one result row under ``key`` (default: its ``id_column``), committed at once.

        Returns False (counted in :attr:`duplicates`) when a current row is already stored
        under that key; a stale one (other versions) is replaced.

        Raises
        ------
        ValueError
            No file-safe string key, the row's own key differs, or a required column is
            missing (nothing is stored).
        """
        if not isinstance(row, dict):
            raise ValueError(f"a result row must be a dict, got {type(row).__name__}")
        key = row.get(self.id_column) if key is None else key
        if not _safe_key(key):
            raise ValueError(f"a result row needs a file-safe string {self.id_column}, got {key!r}")
        checked, why = self._check(key, row)
        if checked is None:
            raise ValueError(f"result row {key}: {why}")
        try:
            text = json.dumps(row, allow_nan=False)
        except ValueError as err:  # JSON has no NaN or inf: another reader could not read the row
            where = _non_finite(row) or ["a value"]
            verb = "is" if len(where) == 1 else "are"
            raise ValueError(f"result row {key}: {', '.join(where)} {verb} not finite ({err})") from None
        with self._db:
            self._db.execute("BEGIN IMMEDIATE")
            old = self._db.execute("SELECT versions FROM rows WHERE id = ?", (key,)).fetchone()
            if old is not None and old[0] == self._vtext:
                self.duplicates += 1
                return False
            if old is not None:
                self._db.execute("DELETE FROM rows WHERE id = ?", (key,))
                self._bump("removals")
            self._db.execute("INSERT INTO rows (id, status, versions, stored_at, row) VALUES (?, ?, ?, ?, ?)",
                             (key, _status(row), self._vtext, time.time(), text))
        return True

    # -- reading

    def scan(self) -> Iterator[tuple[str, str | None, bool]]:
        """``(key, status, current)`` of every record, without parsing any row (``current``:
        made with the current versions)."""
        vt = self._vtext
        for key, status, versions in self._db.execute("SELECT id, status, versions FROM rows"):
            yield key, status, versions == vt

    def done(self, ids: Collection[str] | None = None, *, reuse_stale: bool = False) -> set[str]:
        """Keys stored (all, or those among ``ids``): current ones, and stale ones too with
        ``reuse_stale``."""
        wanted = ids if ids is None or isinstance(ids, (set, frozenset, dict)) else set(ids)
        return {k for k, _, cur in self.scan() if (cur or reuse_stale) and (wanted is None or k in wanted)}

    def __contains__(self, key: str) -> bool:
        hit = self._db.execute("SELECT versions FROM rows WHERE id = ?", (key,)).fetchone()
        return hit is not None and hit[0] == self._vtext

    def __len__(self) -> int:
        return int(self._db.execute("SELECT count(*) FROM rows WHERE versions = ?", (self._vtext,)).fetchone()[0])

    def index(self) -> dict[str, int]:
        """Key -> storage sequence number of every record (a record rewritten gets a new one)."""
        return dict(self._db.execute("SELECT id, seq FROM rows"))

    def get(self, key: str) -> dict[str, Any] | None:
        """The row stored under ``key`` (current or stale), None when there is none (or it was
        damaged: then moved aside and reported)."""
        for _, _, _, row in self.records(ids={key}):
            return row
        return None

    def records(self, ids: Collection[str] | None = None, *, since: int = 0,
                reuse_stale: bool = True) -> Iterator[tuple[int, str, dict[str, Any] | None, dict[str, Any]]]:
        """``(seq, key, versions, row)`` of the records stored after sequence number
        ``since`` (among ``ids`` when given), in storage order, read one at a time (bounded
        memory). Damaged records are moved aside after the scan and reported in
        :attr:`damaged`; stale ones are skipped unless ``reuse_stale``."""
        bad: list[tuple[str, str, str]] = []
        vt = self._vtext
        decoded: dict[str, Any] = {}
        cur = self._db.cursor()
        try:
            cur.execute("SELECT seq, id, versions, row FROM rows WHERE seq > ? ORDER BY seq", (int(since),))
            while True:
                chunk = cur.fetchmany(1000)
                if not chunk:
                    break
                for seq, key, versions, text in chunk:
                    if ids is not None and key not in ids:
                        continue
                    if versions != vt and not reuse_stale:
                        continue
                    row, why = self._parse(key, text)
                    if row is None:
                        bad.append((key, text, why))
                        continue
                    if versions not in decoded:
                        decoded[versions] = json.loads(versions)
                    yield seq, key, decoded[versions], row
        except sqlite3.DatabaseError as err:
            raise StoreDamaged(f"{self.path} is damaged ({err}); move it aside and run again (what SQLite can still "
                               f"read: sqlite3 {self.path} .recover)") from None
        finally:
            cur.close()
            for key, text, why in bad:
                self._set_damaged(key, text, why)

    def rows(self, ids: Collection[str] | None = None) -> list[dict[str, Any]]:
        """Stored rows (all, or those of ``ids``), current and stale, sorted by key. Small
        stores only: this holds every row in memory (see :meth:`records`)."""
        return [r for _, _, r in sorted(((k, s, r) for s, k, _, r in self.records(ids)), key=lambda t: t[0])]

    def meta(self, name: str) -> Any:
        """A JSON value kept in the database under ``name`` (None when unset)."""
        hit = self._db.execute("SELECT value FROM meta WHERE key = ?", (name,)).fetchone()
        return None if hit is None else json.loads(hit[0])

    def set_meta(self, name: str, value: Any) -> None:
        """Keep a JSON value under ``name`` (committed at once)."""
        with self._db:
            self._db.execute("INSERT INTO meta (key, value) VALUES (?, ?) ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                             (name, json.dumps(value)))

    def close(self) -> None:
        """Close the database (the store is unusable after) and record its size and mtime,
        so the next opening can trust it without reading it (see :attr:`checked`)."""
        self._db.close()
        if self.path.exists() and not Path(f"{self.path}-wal").exists():  # the last connection: checkpointed
            st = self.path.stat()
            tmp = self._stamp.with_name(f".{self._stamp.name}.{os.getpid()}.tmp")
            tmp.write_text(f"{st.st_size} {st.st_mtime_ns}\n", encoding="utf-8")
            os.replace(tmp, self._stamp)

    def __enter__(self) -> "ResultStore":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _free_name(folder: Path, name: str) -> Path:
    """``folder/name`` (the folder made), or ``name.1``, ``name.2``, ... when that is taken: a
    file kept there earlier is never replaced."""
    folder.mkdir(exist_ok=True)
    path, n = folder / name, 1
    while path.exists():
        path, n = folder / f"{name}.{n}", n + 1
    return path


def _non_finite(value: Any, path: str = "") -> list[str]:
    """Where ``value`` (a row's JSON-like content) holds NaN or inf: ``key.sub[2]`` paths."""
    if isinstance(value, float):
        return [] if math.isfinite(value) else [path or "the row"]
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in _non_finite(v, f"{path}.{k}" if path else str(k))]
    if isinstance(value, (list, tuple)):
        return [p for i, v in enumerate(value) for p in _non_finite(v, f"{path}[{i}]")]
    return []


def _status(row: dict[str, Any]) -> str | None:
    s = row.get("status")
    return s if isinstance(s, str) else None


# ----------------------------------------------------------------------------- table


def columns_of(rows: Iterable[dict[str, Any]]) -> list[str]:
    """Column order of a table of ``rows``: :data:`LEADING`, the others sorted, then the
    version columns."""
    keys = {k for r in rows for k in r}
    vers = sorted(k for k in keys if k.startswith(VERSION_PREFIX))
    rest = keys - set(LEADING) - set(vers)
    return [k for k in LEADING if k in keys] + sorted(rest) + vers


def _batches(rows: Iterable[dict[str, Any]], n: int = BATCH) -> Iterator[list[dict[str, Any]]]:
    batch: list[dict[str, Any]] = []
    for r in rows:
        batch.append(r)
        if len(batch) >= n:
            yield batch
            batch = []
    if batch:
        yield batch


def _resolve_format(fmt: str) -> str:
    if fmt not in ("auto", "parquet", "csv"):
        raise ValueError(f"table format must be 'auto', 'parquet' or 'csv', got {fmt!r}")
    if fmt == "auto":
        return "parquet" if have_pyarrow() else "csv"
    if fmt == "parquet" and not have_pyarrow():
        raise ValueError("table format 'parquet' needs pyarrow (pip install pyarrow), which is not installed")
    return fmt


#: Parquet field metadata of a column written as JSON text (:class:`_Parts`): its values mix
#: kinds that no one Arrow type holds (numbers and text, lists and text, booleans and numbers),
#: in one batch or across the parts of a table.
JSON_FIELD = {b"touchpatch.encoding": b"json"}


def _json_text(v: Any) -> str | None:
    """``v`` as JSON text (numpy scalars and arrays as their values, anything else JSON has no
    form for as its ``str``, as a CSV cell holds it); None stays None."""
    return None if v is None else json.dumps(v, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))


def _is_json(field: Any) -> bool:
    return all((field.metadata or {}).get(k) == v for k, v in JSON_FIELD.items())


def _parts_in(folder: Path) -> list[Path]:
    """The Parquet parts of a table folder, in the order the table reads them."""
    return sorted(p for p in folder.iterdir() if p.suffix == ".parquet" and not p.name.startswith("."))


class _Parts:
    """Writes batches of rows as Parquet parts into a folder: one part while the columns
    stay the same and every value fits their types (a row group per batch), a new part otherwise.

    A column whose values no one Arrow type holds, within a batch or against a part already in
    the folder (an int column there, text now), is written as JSON text (field metadata
    :data:`JSON_FIELD`) in every part, the parts already written rewritten so; the readers
    decode it, so every value reads back as it was given."""

    def __init__(self, folder: Path, prefix: str) -> None:
        self.folder = folder
        self.prefix = prefix
        self.names: list[str] = []
        self._writer = None
        self._schema = None
        self._tmp: Path | None = None
        self._schemas: dict[Path, Any] | None = None  # every closed part's schema, read when first needed
        self.json_columns: set[str] = set()

    def _closed_schemas(self) -> dict[Path, Any]:
        import pyarrow.parquet as pq

        if self._schemas is None:
            self._schemas = {p: pq.read_schema(p) for p in _parts_in(self.folder)}
            self.json_columns |= {f.name for sch in self._schemas.values() for f in sch if _is_json(f)}
        return self._schemas

    def _encoded(self, batch: list[dict[str, Any]]) -> list[dict[str, Any]]:
        cols = self.json_columns
        if not cols:
            return batch
        return [{k: (_json_text(v) if k in cols else v) for k, v in r.items()} for r in batch]

    def _to_json(self, columns: set[str]) -> None:
        """Write ``columns`` as JSON text from now on, and in every closed part that holds
        one of them as another type (rewritten batch by batch, atomically)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.json_columns |= columns
        for path, schema in list(self._closed_schemas().items()):
            convert = [f.name for f in schema if f.name in columns and not _is_json(f)]
            if not convert:
                continue
            fields = [pa.field(f.name, pa.string(), metadata=JSON_FIELD) if f.name in convert else f for f in schema]
            target = pa.schema(fields, metadata=schema.metadata)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.json.tmp")
            with pq.ParquetWriter(tmp, target) as writer:
                for rb in pq.ParquetFile(path).iter_batches(batch_size=BATCH):
                    arrays = [pa.array([_json_text(v) for v in rb.column(f.name).to_pylist()], pa.string())
                              if f.name in convert else rb.column(f.name) for f in schema]
                    writer.write_table(pa.Table.from_arrays(arrays, schema=target))
            os.replace(tmp, path)
            self._schemas[path] = target

    def _new_table(self, batch: list[dict[str, Any]]) -> Any:
        """The table of ``batch`` for a new part: its columns typed by pyarrow, those that
        mix kinds, or whose type no closed part's type promotes to, as JSON text."""
        import pyarrow as pa

        cols = columns_of(batch)
        closed = self._closed_schemas()  # (and the columns they hold as JSON text)
        while True:
            rows = [{c: r.get(c) for c in cols} for r in self._encoded(batch)]
            try:
                table = pa.Table.from_pylist(rows)
            except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError, TypeError):
                mixed = {c for c in cols if c not in self.json_columns and not _arrow_typed([r[c] for r in rows])}
                if not mixed:
                    raise
                self._to_json(mixed)
                continue
            conflicts = {f.name for f in table.schema if f.name not in self.json_columns for sch in closed.values()
                         if f.name in sch.names and not _promotable(sch.field(f.name), f)}
            if not conflicts:
                break
            self._to_json(conflicts)
        if self.json_columns & set(cols):
            table = table.cast(pa.schema([pa.field(f.name, pa.string(), metadata=JSON_FIELD) if f.name in self.json_columns
                                          else f for f in table.schema]))
        return table

    def write(self, batch: list[dict[str, Any]]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = None
        keys = {k for r in batch for k in r}
        if self._writer is not None and keys <= set(self._schema.names):
            names = self._schema.names
            rows = self._encoded(batch)
            # pyarrow takes the columns from the first row: rows lacking one are filled first
            whole = len(keys) == len(names) and all(len(r) == len(names) for r in rows)
            try:  # a safe cast: a value the part's types would change (0.5 in an int column) starts a new part
                table = pa.Table.from_pylist(rows if whole else [{c: r.get(c) for c in names} for r in rows])
                table = table.select(names)
                if table.schema != self._schema:
                    table = table.cast(self._schema)
            except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError, TypeError):
                table = None
        if table is None:
            self.close()
            table = self._new_table(batch)
            self._schema = table.schema
            name = f"{self.prefix}-{len(self.names):04d}.parquet"
            self._tmp = self.folder / f".{name}.{os.getpid()}.tmp"
            self._writer = pq.ParquetWriter(self._tmp, self._schema)
            self.names.append(name)
        self._writer.write_table(table)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            path = self.folder / self.names[-1]
            os.replace(self._tmp, path)
            self._writer = None
            if self._schemas is not None:
                self._schemas[path] = self._schema


def _arrow_typed(values: list[Any]) -> bool:
    """Whether pyarrow gives ``values`` one type."""
    import pyarrow as pa

    try:
        pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError, TypeError):
        return False
    return True


def _promotable(a: Any, b: Any) -> bool:
    """Whether Parquet fields ``a`` and ``b`` of two parts read as one column (the readers'
    permissive unification: int and float promote, nulls take any type)."""
    import pyarrow as pa

    if a.type == b.type:
        return True
    try:
        pa.unify_schemas([pa.schema([a.with_name("c")]), pa.schema([b.with_name("c")])], promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError):
        return False
    return True


def _csv_cell(v: Any) -> Any:
    return "" if v is None else v


def _csv_append(path: Path, batch: list[dict[str, Any]], columns: list[str]) -> list[str]:
    """Append ``batch`` to the CSV ``path`` whose header is ``columns`` (empty: a new file);
    when the batch brings new columns the file is rewritten once with the wider header,
    streaming. Returns the header now in the file."""
    keys = {k for r in batch for k in r}
    if columns and not keys <= set(columns):
        wider = columns_of([{c: None for c in set(columns) | keys}])
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(path, newline="", encoding="utf-8") as src, open(tmp, "w", newline="", encoding="utf-8") as dst:
            w = csv.DictWriter(dst, fieldnames=wider)
            w.writeheader()
            for r in csv.DictReader(src):
                w.writerow(r)
        os.replace(tmp, path)
        columns = wider
    new = not columns
    if new:
        columns = columns_of(batch)
    with open(path, "a" if not new else "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        if new:
            w.writeheader()
        for r in batch:
            w.writerow({c: _csv_cell(r.get(c)) for c in columns})
    return columns


def write_table(rows: Iterable[dict[str, Any]], stem: str | Path, fmt: Format = "auto") -> Path:
    """Write ``rows`` (any iterable, consumed once, :data:`BATCH` rows at a time: memory does
    not grow with the table) as ``<stem>.parquet/`` (a folder of Parquet parts, pyarrow) or
    ``<stem>.csv``; return the path. An existing table there is replaced whole, atomically.

    ``fmt="auto"`` picks Parquet when pyarrow is installed, CSV otherwise. Missing values are
    nulls (empty cells in CSV).
    """
    fmt = _resolve_format(fmt)
    path = Path(f"{stem}.{fmt}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "parquet":
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        parts = _Parts(tmp, "part-00000")
        for batch in _batches(rows):
            parts.write(batch)
        parts.close()
        _swap_folder(tmp, path)
    else:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.unlink(missing_ok=True)
        columns: list[str] = []
        for batch in _batches(rows):
            columns = _csv_append(tmp, batch, columns)
        if not columns:
            tmp.write_text("", encoding="utf-8")
        os.replace(tmp, path)
    return path


def _swap_folder(new: Path, path: Path) -> None:
    """Put folder ``new`` at ``path`` (replacing a file or folder there)."""
    if path.is_dir():
        old = path.with_name(f".{path.name}.{os.getpid()}.old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(path, old)
        os.replace(new, path)
        shutil.rmtree(old, ignore_errors=True)
    else:
        if path.exists():
            path.unlink()
        os.replace(new, path)


def plan_digest(ids: Iterable[str]) -> str:
    """Digest of a plan's keys, in order (the table is for one plan)."""
    import hashlib

    h = hashlib.sha1()
    for i in ids:
        h.update(i.encode())
        h.update(b"\n")
    return h.hexdigest()


def _table_rows(store: ResultStore, ids: Collection[str], since: int, reuse_stale: bool, last: list[int]) -> Iterator[dict[str, Any]]:
    for seq, _, versions, row in store.records(ids, since=since, reuse_stale=reuse_stale):
        last[0] = max(last[0], seq)
        vcols = {f"{VERSION_PREFIX}{k}": v for k, v in (versions or {}).items()} if versions else {f"{VERSION_PREFIX}toolkit": None}
        yield {**row, **vcols}


def sync_table(store: ResultStore, ids: Sequence[str], stem: str | Path, fmt: Format = "auto", *,
               reuse_stale: bool = False) -> Path | None:
    """Bring the table of the plan ``ids`` up to date with ``store``; return its path (None
    when no row of the plan is stored; a table of another plan there is then removed).

    Appends the rows stored since the last call for the same plan, format and accepted
    versions (a new Parquet part, or rows appended to the CSV); otherwise (another plan,
    another format, other versions accepted, a published row replaced or moved aside, a
    CSV shorter than written, or :data:`MAX_PARTS` parts) rewrites it from the store,
    streaming. Every row
    gets its versions as ``version.<name>`` columns. Stale rows are included only with
    ``reuse_stale``.

    Parameters
    ----------
    store : ResultStore
    ids : sequence of str
        The plan's keys (only their rows go into the table).
    stem : path
        ``<stem>.parquet/`` or ``<stem>.csv``.
    fmt : {"auto", "parquet", "csv"}
    reuse_stale : bool
    """
    fmt = _resolve_format(fmt)
    path = Path(f"{stem}.{fmt}")
    other = Path(f"{stem}.{'csv' if fmt == 'parquet' else 'parquet'}")
    wanted = set(ids)
    want = {"plan": plan_digest(ids), "format": fmt, "accept": "any" if reuse_stale else store._vtext,
            "removals": store.meta("removals") or 0, "path": str(path.name)}
    state = store.meta("table") or {}
    fresh = all(state.get(k) == v for k, v in want.items()) and path.exists() and len(state.get("parts", [])) < MAX_PARTS
    if fresh and fmt == "csv" and path.stat().st_size < state.get("bytes", 0):
        fresh = False  # the CSV lost rows behind our back
    last = [int(state.get("upto", 0)) if fresh else 0]
    if not fresh:
        # rewrite whole, from the store
        if other.exists():
            shutil.rmtree(other) if other.is_dir() else other.unlink()
        rows = _table_rows(store, wanted, 0, reuse_stale, last)
        first = next(rows, None)
        if first is None:
            if path.exists():
                shutil.rmtree(path) if path.is_dir() else path.unlink()
            store.set_meta("table", {**want, "upto": 0, "parts": [], "bytes": 0, "columns": [], "rows": 0})
            return None
        count = [0]

        def counted():
            for r in _chain(first, rows):
                count[0] += 1
                yield r

        write_table(counted(), stem, fmt)
        parts = sorted(p.name for p in path.iterdir()) if fmt == "parquet" else []
        cols = _csv_header(path) if fmt == "csv" else []
        store.set_meta("table", {**want, "upto": last[0], "parts": parts, "bytes": path.stat().st_size if fmt == "csv" else 0,
                                 "columns": cols, "rows": count[0]})
        return path
    n = int(state.get("rows", 0))
    if fmt == "parquet":
        known = set(state.get("parts", []))
        for p in path.iterdir():  # a part written but not recorded (a crash in between) goes
            if p.name not in known:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
        parts = _Parts(path, f"part-{len(known):05d}")
        for batch in _batches(_table_rows(store, wanted, last[0], reuse_stale, last)):
            parts.write(batch)
            n += len(batch)
        parts.close()
        state.update(upto=last[0], parts=sorted(known | set(parts.names)), rows=n)
    else:
        with open(path, "r+b") as fh:  # rows appended but not recorded (a crash in between) go
            fh.truncate(int(state.get("bytes", 0)))
        columns = list(state.get("columns", []))
        for batch in _batches(_table_rows(store, wanted, last[0], reuse_stale, last)):
            columns = _csv_append(path, batch, columns)
            n += len(batch)
        state.update(upto=last[0], bytes=path.stat().st_size, columns=columns, rows=n)
    store.set_meta("table", state)
    return path if n else None


def _chain(first: dict[str, Any], rest: Iterator[dict[str, Any]]) -> Iterator[dict[str, Any]]:
    yield first
    yield from rest


def _csv_header(path: Path) -> list[str]:
    with open(path, newline="", encoding="utf-8") as fh:
        return next(csv.reader(fh), [])


# ----------------------------------------------------------------------------- reading


def _parquet_dataset(path: Path):
    """A pyarrow dataset of a Parquet file or folder of parts, with the parts' schemas
    unified (a column missing from a part reads as nulls; int and float promote), and the
    names of its columns held as JSON text (:class:`_Parts`; :func:`_decoded`)."""
    import pyarrow as pa
    import pyarrow.dataset as ds
    import pyarrow.parquet as pq

    files = [str(p) for p in _parts_in(path)] if path.is_dir() else [str(path)]
    if not files:
        return None, set()
    schemas = [pq.read_schema(f) for f in files]
    as_json = {f.name for sch in schemas for f in sch if _is_json(f)}
    try:
        schema = pa.unify_schemas(schemas, promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError) as err:
        raise ValueError(f"results table {path}: its parts disagree on a column's type ({err}); delete it and "
                         "run the same command again, which writes it afresh from its result store") from None
    return ds.dataset(files, schema=schema, format="parquet"), as_json


def _from_json(v: str | None) -> Any:
    return None if v is None else json.loads(v)


def _decoded(name: str, values: list[Any], as_json: set[str]) -> list[Any]:
    """Column ``name``'s ``values`` as written: JSON text decoded where ``as_json`` has it."""
    return [_from_json(v) for v in values] if name in as_json else values


def _decoded_rows(rows: list[dict[str, Any]], as_json: set[str]) -> list[dict[str, Any]]:
    """``rows`` as written: the JSON text of the columns ``as_json`` has decoded."""
    if not as_json:
        return rows
    return [{k: (_from_json(v) if k in as_json else v) for k, v in r.items()} for r in rows]


def read_table(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a table written by :func:`write_table` or :func:`sync_table` (CSV values
    converted back to numbers and booleans where they parse; empty cells to None), sorted by
    ``scene_id`` when the table has one. Small tables only: every row is held in memory (the
    report reads columns with :func:`read_columns`)."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"results table not found: {path}")
    if path.is_dir() or path.suffix == ".parquet":
        data, as_json = _parquet_dataset(path)
        rows = _decoded_rows(data.to_table().to_pylist(), as_json) if data is not None else []
    elif path.suffix == ".csv":
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [{k: _parse(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    else:
        raise ValueError(f"results table must be .parquet or .csv, got {path}")
    if rows and "scene_id" in rows[0]:
        rows.sort(key=lambda r: str(r["scene_id"]))
    return rows


def _parse(text: str) -> Any:
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_columns(path: str | Path, columns: Sequence[str]) -> dict[str, list[Any]]:
    """Only ``columns`` of a table written by :func:`write_table` or :func:`sync_table` (a
    Parquet file, a folder of Parquet parts, or a CSV file), as lists in row order; a column
    the table lacks is a list of None. Reads Parquet column by column, so memory grows with
    the columns asked for, not with the table's width."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"results table not found: {path}")
    if path.is_dir() or path.suffix == ".parquet":
        data, as_json = _parquet_dataset(path)
        if data is None:
            return {c: [] for c in columns}
        have = [c for c in columns if c in data.schema.names]
        table = data.to_table(columns=have)
        n = table.num_rows
        return {c: (_decoded(c, table.column(c).to_pylist(), as_json) if c in have else [None] * n) for c in columns}
    if path.suffix != ".csv":
        raise ValueError(f"results table must be .parquet or .csv, got {path}")
    out: dict[str, list[Any]] = {c: [] for c in columns}
    with open(path, newline="", encoding="utf-8") as fh:
        for r in csv.DictReader(fh):
            for c in columns:
                out[c].append(_parse(r.get(c) or ""))
    return out


def take_rows(table: str | Path, indices: Sequence[int], ids: Sequence[str], columns: Sequence[str]) -> list[dict[str, Any]]:
    """``columns`` of the few rows at ``indices`` of ``table`` (whose scene ids are ``ids``),
    in that order; a column the table lacks is None. From Parquet only those rows are read
    (``pyarrow.dataset.Dataset.take``, over the parts' unified schema: a column of later
    parts only is read, an int column of one part promoted to another's floats); a CSV table
    is read whole (it has no index).

    Raises
    ------
    ValueError
        The rows at ``indices`` are not those of ``ids`` (the table changed meanwhile).
    """
    table = Path(table)
    want = ["scene_id", *dict.fromkeys(c for c in columns if c != "scene_id")]
    if not len(indices):
        return []
    if table.suffix == ".csv":
        data = read_columns(table, want)
        rows = [{c: data[c][i] for c in want} for i in indices]
    else:
        import pyarrow.compute as pc

        dataset, as_json = _parquet_dataset(table)
        rows = []
        if dataset is not None:
            have = [c for c in want if c in dataset.schema.names]
            rows = dataset.take(list(map(int, indices)), columns=have).to_pylist()
            if [r["scene_id"] for r in rows] != list(ids):  # parts listed in another order: look the ids up
                found = {r["scene_id"]: r for r in dataset.to_table(columns=have, filter=pc.field("scene_id").isin(list(ids))).to_pylist()}
                rows = [found[i] for i in ids if i in found]
        rows = _decoded_rows([{c: r.get(c) for c in want} for r in rows], as_json)
    if [r["scene_id"] for r in rows] != list(ids):
        raise ValueError(f"results table {table}: rows changed while the report read them")
    return rows


# ----------------------------------------------------------------------------- inspection


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m toolkit.execution.store FOLDER [KEY ...]``: print the records of ``KEY`` as
    JSON (with their versions), or, without keys, the counts per status and version."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m toolkit.execution.store", description="inspect a result store")
    p.add_argument("folder", help="the store's folder (a sweep's output folder)")
    p.add_argument("keys", nargs="*", help="keys (scene ids) to print")
    args = p.parse_args(argv)
    db_path = Path(args.folder) / DB_NAME
    if not db_path.is_file():
        print(f"error: no result store in {args.folder} (no {DB_NAME})", file=sys.stderr)
        return 2
    db = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
    try:
        if not args.keys:
            for status, versions, n in db.execute("SELECT status, versions, count(*) FROM rows GROUP BY status, versions"):
                print(f"{n}\t{status}\t{versions}")
            for n, in db.execute("SELECT count(*) FROM damaged"):
                print(f"{n}\tdamaged (moved aside)")
            return 0
        missing = 0
        for key in args.keys:
            hit = db.execute("SELECT versions, row FROM rows WHERE id = ?", (key,)).fetchone()
            if hit is None:
                print(f"error: no record {key!r} in {db_path}", file=sys.stderr)
                missing += 1
                continue
            print(json.dumps({"key": key, "versions": json.loads(hit[0]), "row": json.loads(hit[1])}, indent=1))
        return 1 if missing else 0
    finally:
        db.close()


if __name__ == "__main__":
    raise SystemExit(main())
