"""Incremental, idempotent storage of sweep results, merged into one columnar file.

Every finished scene is written at once as ``<out>/results/<scene_id>.json`` (atomically:
a temporary file, then a rename), so a sweep killed at any moment keeps every scene that had
finished, and a restarted sweep skips them. A scene id is written at most once (a second
result for an id already stored is dropped and counted, never appended), so duplicates
cannot arise, whatever the engine retried. :func:`merge` gathers the rows, sorted by id, into
``results.parquet`` (pyarrow) or ``results.csv`` where pyarrow is not installed.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any, Iterable, Literal, Sequence

from .runner import write_json

Format = Literal["auto", "parquet", "csv"]

#: Columns first in the merged table, in this order (the rest follow, sorted).
LEADING = ("scene_id", "mesh", "point", "setting", "status", "reason")


def have_pyarrow() -> bool:
    """True when ``pyarrow`` (with Parquet support) can be imported."""
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


class ResultStore:
    """The per-scene result files of one sweep folder.

    Parameters
    ----------
    folder : path
        The sweep's output folder; results go to ``folder/results/`` (created).
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.results = self.folder / "results"
        self.results.mkdir(parents=True, exist_ok=True)
        self.duplicates = 0
        self._done: set[str] = {f.name[:-5] for f in self.results.glob("*.json") if not f.name.startswith(".")}

    def done(self) -> set[str]:
        """Ids of the scenes already stored."""
        return set(self._done)

    def __contains__(self, scene_id: str) -> bool:
        return scene_id in self._done

    def __len__(self) -> int:
        return len(self._done)

    def put(self, row: dict[str, Any]) -> bool:
        """Store one result row (needs ``scene_id``); False (and counted in ``duplicates``)
        when that id is already stored."""
        sid = row.get("scene_id")
        if not isinstance(sid, str) or not sid or "/" in sid:
            raise ValueError(f"a result row needs a file-safe string scene_id, got {sid!r}")
        if sid in self._done or (self.results / f"{sid}.json").exists():
            self.duplicates += 1
            self._done.add(sid)
            return False
        write_json(self.results / f"{sid}.json", row)
        self._done.add(sid)
        return True

    def rows(self, ids: Iterable[str] | None = None) -> list[dict[str, Any]]:
        """Stored rows (all, or those of ``ids``), sorted by scene id. A damaged file (a
        crash cannot leave one, but a full disk might) is skipped and its scene forgotten, so
        it runs again."""
        wanted = sorted(self._done if ids is None else set(ids) & self._done)
        out = []
        for sid in wanted:
            try:
                out.append(json.loads((self.results / f"{sid}.json").read_text(encoding="utf-8")))
            except (OSError, json.JSONDecodeError):
                self._done.discard(sid)
        return out


def columns_of(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Column order of a table of ``rows``: :data:`LEADING`, then the others sorted."""
    keys = {k for r in rows for k in r}
    return [k for k in LEADING if k in keys] + sorted(keys - set(LEADING))


def write_table(rows: Sequence[dict[str, Any]], stem: str | Path, fmt: Format = "auto") -> Path:
    """Write ``rows`` as ``<stem>.parquet`` (pyarrow) or ``<stem>.csv``; return the path.

    ``fmt="auto"`` picks Parquet when pyarrow is installed, CSV otherwise. Missing values are
    nulls (empty cells in CSV). The file is written atomically.
    """
    if fmt not in ("auto", "parquet", "csv"):
        raise ValueError(f"table format must be 'auto', 'parquet' or 'csv', got {fmt!r}")
    if fmt == "auto":
        fmt = "parquet" if have_pyarrow() else "csv"
    if fmt == "parquet" and not have_pyarrow():
        raise ValueError("table format 'parquet' needs pyarrow (pip install pyarrow), which is not installed")
    cols = columns_of(rows)
    path = Path(f"{stem}.{fmt}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist([{c: r.get(c) for c in cols} for r in rows]) if rows else pa.table({})
        pq.write_table(table, tmp)
    else:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=cols)
            w.writeheader()
            for r in rows:
                w.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in cols})
    os.replace(tmp, path)
    return path


def read_table(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a table written by :func:`write_table` (CSV values converted back to numbers
    and booleans where they parse; empty cells to None)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"results table not found: {path}")
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return pq.read_table(path).to_pylist()
    if path.suffix != ".csv":
        raise ValueError(f"results table must be .parquet or .csv, got {path}")
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: _parse(v) for k, v in r.items()} for r in csv.DictReader(fh)]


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
    """Only ``columns`` of a table written by :func:`write_table` (a Parquet file, a folder of
    Parquet parts, or a CSV file), as lists in row order; a column the table lacks is a list of
    None. Reads Parquet column by column, so memory grows with the columns asked for, not
    with the table's width."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"results table not found: {path}")
    if path.is_dir() or path.suffix == ".parquet":
        import pyarrow.dataset as ds

        data = ds.dataset(path, format="parquet")
        have = [c for c in columns if c in data.schema.names]
        table = data.to_table(columns=have)
        n = table.num_rows
        return {c: (table.column(c).to_pylist() if c in have else [None] * n) for c in columns}
    if path.suffix != ".csv":
        raise ValueError(f"results table must be .parquet or .csv, got {path}")
    out: dict[str, list[Any]] = {c: [] for c in columns}
    with open(path, newline="", encoding="utf-8") as fh:
        for r in csv.DictReader(fh):
            for c in columns:
                out[c].append(_parse(r.get(c) or ""))
    return out
