"""Recorded data curves: touch sessions and CSV files of curves, read and checked.

:func:`read_recorded` turns what the rig recorded into the :class:`~toolkit.curves.DataCurve`
list the estimator takes, with the reference point and the approach; :func:`write_curves_csv`
writes the CSV format back. Formats (``docs/fit.md``):

- **curves CSV**: one row per contact, header ``curve,x_mm,y_mm,z_mm,normal_x,normal_y,
  normal_z,approach_x,approach_y,approach_z`` (positions may be ``x_m,y_m,z_m``, metres);
  a curve's rows are consecutive, in order along it, and repeat its sampling-plane normal and
  approach;
- **session.json** (``"format": "touchpatch-session-1"``, written by ``touchpatch rig touch``);
- a **session folder** holding ``session.json`` and/or ``curves.csv``.

Every error is a :class:`RecordedDataError` naming the file, the line (CSV) or JSON path
(session) and the curve. Positions are in mm in the recording's (robot) frame.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.spatial import cKDTree

from .curves import AUTO_DEGREES, JUMP_FACTOR, WINDOW_SPARE_POINTS, DataCurve, jumps
from .geometry import unit
from .tolerances import TOL

SESSION_FORMAT = "touchpatch-session-1"
SESSION_FILE = "session.json"
CURVES_FILE = "curves.csv"
DIRECTION_COLUMNS = ("normal_x", "normal_y", "normal_z", "approach_x", "approach_y", "approach_z")
#: Position columns per unit and mm per that unit.
POSITION_UNITS = {"mm": 1.0, "m": 1000.0}
#: The fewest points of a curve: what :func:`toolkit.curves.fit_curve` needs for its lowest degree.
MIN_CURVE_POINTS = min(AUTO_DEGREES) + 1 + WINDOW_SPARE_POINTS
#: The fewest curves :func:`toolkit.estimate.estimate_curvature` takes.
MIN_CURVES = 3
#: The longest curve shorter than this (mm, end to end) is a units mistake: positions in metres
#: in mm columns (the pebble session's 24 mm curves read as 0.026 "mm" were fitted to -18 1/mm).
MIN_CURVE_EXTENT_MM = 0.5
#: A curve's plane normal or approach "changes from row to row" beyond this (unit vectors).
DIRECTION_ATOL = 1e-9
#: session.json and curves.csv of one session must agree to this, mm (and on the unit vectors).
SESSION_MATCH_MM = 1e-6
#: Meeting point: iterations and the step (mm) below which they stop.
MEET_ITERATIONS = 50
MEET_STEP_MM = 1e-9


class RecordedDataError(ValueError):
    """Recorded data is unreadable or invalid; the message names the file, line and curve."""


@dataclass(frozen=True)
class Recorded:
    """Data curves as recorded, ready for the estimate.

    Attributes
    ----------
    curves : list of DataCurve
        The curves to fit (mm), in recorded order; curves a session marks with an error are
        not among them (see ``skipped``).
    reference_mm : (3,) float
        The reference point p, mm: ``--reference``, else the session's
        ``reference_point_mm``, else where the curves meet (:func:`meeting_point`).
    approach : (3,) float
        Unit approach (the session's; for a CSV the normalised mean of the curves' approaches).
    source : str
        The file or folder read.
    session : dict or None
        The session.json contents (None for a CSV alone).
    reference_from : str
        ``"--reference"``, ``"session"`` or ``"meeting point"``.
    notes : tuple of str
        What the reader noticed and the user must know (an incomplete session, skipped
        curves, ignored columns, how far the curves pass from the meeting point).
    skipped : tuple of dict
        Session curves not fitted: ``{"name", "error", "n_contacts"}``.
    """

    curves: list[DataCurve]
    reference_mm: np.ndarray
    approach: np.ndarray
    source: str
    session: dict[str, Any] | None = None
    reference_from: str = "session"
    notes: tuple[str, ...] = field(default=())
    skipped: tuple[dict[str, Any], ...] = field(default=())


@dataclass(frozen=True)
class _Raw:
    """One curve as read, before its checks: points (n, 3) mm, where each point came from."""

    name: str
    points: np.ndarray
    normal: np.ndarray
    approach: np.ndarray
    where: list[str]  # per point: "line 7" or "curves[1].points_mm[4]"
    file: Path

    def at(self, i: int) -> str:
        return f"{self.file}, {self.where[i]}, curve {self.name!r}"

    @property
    def span(self) -> str:
        return f"{self.file}, {self.where[0]} to {self.where[-1]}, curve {self.name!r}"


# ----------------------------------------------------------------------------- reading


def read_recorded(path: str | Path, reference: Sequence[float] | None = None) -> Recorded:
    """Read recorded data curves from a session folder, a session.json or a curves CSV.

    Parameters
    ----------
    path : str or Path
        A session folder (``session.json`` and/or ``curves.csv``; when both are there they
        must hold the same curves, to :data:`SESSION_MATCH_MM`), a session ``.json`` file,
        or a curves ``.csv`` file (module docstring; ``docs/fit.md``).
    reference : (3,) float, optional
        The reference point p, mm (``--reference``); overrides the session's. Without it
        and without a session, p is where the curves meet (:func:`meeting_point`).

    Returns
    -------
    Recorded

    Raises
    ------
    RecordedDataError
        Naming the file, the line (CSV) or JSON path (session) and the curve: a missing
        file or column, a non-numeric or non-finite value, mixed position units, a curve
        with fewer than :data:`MIN_CURVE_POINTS` points or split over the file, a plane
        normal or approach changing from row to row, a curve off its plane (largest offset
        beyond ``TOL.plane_offset_rtol`` of the curve's extent), fewer than
        :data:`MIN_CURVES` curves, a session whose curves.csv disagrees with its
        session.json, or curves that do not meet (:func:`meeting_point`).
    """
    p = Path(path)
    given = None if reference is None else _vector(reference, "--reference", str(p))
    if p.is_dir():
        js, cs = p / SESSION_FILE, p / CURVES_FILE
        if not js.is_file() and not cs.is_file():
            raise RecordedDataError(f"{p}: a session folder holds {SESSION_FILE} and/or {CURVES_FILE}; found neither")
        if not js.is_file():
            return _from_csv(cs, given, source=str(p))
        rec = _from_session(js, given, source=str(p))
        if cs.is_file():
            _compare(rec, js, _parse_csv(cs)[0])
        return rec
    if not p.is_file():
        raise RecordedDataError(f"recorded data not found: {p}")
    if p.suffix.lower() == ".json":
        return _from_session(p, given, source=str(p))
    if p.suffix.lower() == ".csv":
        return _from_csv(p, given, source=str(p))
    raise RecordedDataError(f"{p}: expected a session folder, a .json session file or a .csv file of curves")


def _vector(value: Any, name: str, where: str, unit_length: bool = False) -> np.ndarray:
    """``value`` as a finite (3,) vector (unit when asked), or a RecordedDataError at ``where``."""
    if not (isinstance(value, (list, tuple, np.ndarray)) and len(value) == 3
            and all(isinstance(x, (int, float, np.number)) and not isinstance(x, bool) and math.isfinite(x) for x in value)):
        raise RecordedDataError(f"{where}: {name} must be three finite numbers, got {value!r}")
    v = np.asarray(value, dtype=np.float64)
    if unit_length:
        if np.linalg.norm(v) <= TOL.zero_vector:
            raise RecordedDataError(f"{where}: {name} must be a non-zero direction, got {value!r}")
        v = unit(v)
    return v


def _parse_csv(path: Path) -> tuple[list[_Raw], list[str]]:
    """The curves of a CSV file, unchecked but for numbers and directions; and notes."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordedDataError(f"{path}: cannot read: {exc}") from None
    reader = csv.reader(text.splitlines())
    header = [h.strip() for h in next(reader, [])]
    if not any(header):
        raise RecordedDataError(f"{path}, line 1: empty file; expected the header curve,x_mm,y_mm,z_mm,{','.join(DIRECTION_COLUMNS)}")
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise RecordedDataError(f"{path}, line 1: column(s) {', '.join(dup)} given twice")
    units = {}
    for axis in "xyz":
        found = [u for u in POSITION_UNITS if f"{axis}_{u}" in header]
        if len(found) > 1:
            raise RecordedDataError(f"{path}, line 1: both {axis}_mm and {axis}_m: give the positions in one unit")
        if found:
            units[axis] = found[0]
    if len(set(units.values())) > 1:
        groups = [", ".join(f"{a}_{u}" for a, v in units.items() if v == u) for u in POSITION_UNITS]
        raise RecordedDataError(f"{path}, line 1: mixed units: {groups[0]} in mm with {groups[1]} in metres; "
                                "give x, y and z all in mm (x_mm, ...) or all in metres (x_m, ...)")
    u = next(iter(units.values()), "mm")
    positions = [f"{a}_{u}" for a in "xyz"]
    missing = [c for c in ("curve", *positions, *DIRECTION_COLUMNS) if c not in header]
    if missing:
        raise RecordedDataError(f"{path}, line 1: missing column(s) {', '.join(missing)} (header: {','.join(header)})")
    notes = []
    extra = [h for h in header if h not in ("curve", *positions, *DIRECTION_COLUMNS)]
    if extra:
        notes.append(f"{path}: column(s) {', '.join(extra)} not used")
    col = {h: i for i, h in enumerate(header)}
    numeric = positions + list(DIRECTION_COLUMNS)
    scale = POSITION_UNITS[u]

    rows: dict[str, list[tuple[int, list[float]]]] = {}
    last = None
    for fields in reader:
        line = reader.line_num
        if not any(f.strip() for f in fields):
            continue
        if len(fields) != len(header):
            curve = f", curve {fields[col['curve']].strip()!r}" if len(fields) > col["curve"] else ""
            raise RecordedDataError(f"{path}, line {line}{curve}: {len(fields)} fields, the header has {len(header)}")
        name = fields[col["curve"]].strip()
        if not name:
            raise RecordedDataError(f"{path}, line {line}: empty curve name")
        values = []
        for c in numeric:
            text_value = fields[col[c]].strip()
            try:
                v = float(text_value)
            except ValueError:
                raise RecordedDataError(f"{path}, line {line}, curve {name!r}: {c} = {text_value!r} is not a number") from None
            if not math.isfinite(v):
                raise RecordedDataError(f"{path}, line {line}, curve {name!r}: {c} = {text_value!r} is not finite")
            values.append(v)
        if name in rows and name != last:
            raise RecordedDataError(f"{path}, line {line}, curve {name!r}: the curve's rows must be consecutive, but it "
                                    f"started at line {rows[name][0][0]} and another curve came between")
        rows.setdefault(name, []).append((line, values))
        last = name

    curves = []
    for name, entries in rows.items():
        lines = [ln for ln, _ in entries]
        v = np.array([vals for _, vals in entries])
        first = f"{path}, line {lines[0]}, curve {name!r}"
        normal = _vector(v[0, 3:6], "plane normal (normal_x, normal_y, normal_z)", first, unit_length=True)
        approach = _vector(v[0, 6:9], "approach (approach_x, approach_y, approach_z)", first, unit_length=True)
        for what, cols, ref in (("plane normal", slice(3, 6), normal), ("approach", slice(6, 9), approach)):
            rows_unit = unit(v[:, cols]) if np.all(np.linalg.norm(v[:, cols], axis=1) > TOL.zero_vector) else v[:, cols]
            changed = np.flatnonzero(np.any(np.abs(rows_unit - ref) > DIRECTION_ATOL, axis=1))
            if changed.size:
                i = int(changed[0])
                raise RecordedDataError(
                    f"{path}, line {lines[i]}, curve {name!r}: the {what} changes from {v[0, cols].tolist()} "
                    f"(line {lines[0]}) to {v[i, cols].tolist()}; a curve has one sampling plane and approach")
        curves.append(_Raw(name, v[:, :3] * scale, normal, approach, [f"line {ln}" for ln in lines], path))
    if u == "m":
        notes.append(f"{path}: positions in metres (x_m, y_m, z_m), converted to mm")
    return curves, notes


def _from_csv(path: Path, reference: np.ndarray | None, source: str) -> Recorded:
    raw, notes = _parse_csv(path)
    curves = _checked(raw, path)
    notes += _jump_notes(raw)
    approach = unit(np.mean([c.approach for c in curves], axis=0))
    if reference is not None:
        return Recorded(curves, reference, approach, source, None, "--reference", tuple(notes))
    p, dist = meeting_point(curves, where=str(path))
    notes.append("reference point: where the curves meet, " + np.array2string(p, precision=4, separator=", ")
                 + " mm (curves pass " + ", ".join(f"{c.name} {d:.3g}" for c, d in zip(curves, dist)) + " mm from it)")
    return Recorded(curves, p, approach, source, None, "meeting point", tuple(notes))


def _from_session(path: Path, reference: np.ndarray | None, source: str) -> Recorded:
    try:
        session = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordedDataError(f"{path}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise RecordedDataError(f"{path}, line {exc.lineno}: not valid JSON: {exc.msg}") from None
    if not isinstance(session, dict):
        raise RecordedDataError(f"{path}: a session is a JSON object, got {type(session).__name__}")
    if session.get("format") != SESSION_FORMAT:
        raise RecordedDataError(f"{path}: format must be {SESSION_FORMAT!r}, got {session.get('format')!r}")
    missing = [k for k in ("reference_point_mm", "approach", "curves", "complete") if k not in session]
    if missing:
        raise RecordedDataError(f"{path}: missing key(s) {', '.join(missing)}")
    if not isinstance(session["curves"], list):
        raise RecordedDataError(f"{path}: curves must be a list, got {session['curves']!r}")
    if not isinstance(session["complete"], bool):
        raise RecordedDataError(f"{path}: complete must be true or false, got {session['complete']!r}")
    p = _vector(session["reference_point_mm"], "reference_point_mm", str(path))
    approach = _vector(session["approach"], "approach", str(path), unit_length=True)
    notes: list[str] = []
    if not session["complete"]:
        notes.append(f"WARNING: the session did not complete (stopped by {session.get('stopped_by')!r}): "
                     "its curves are fitted as they are")
    raw, skipped = [], []
    for i, c in enumerate(session["curves"]):
        key = f"curves[{i}]"
        if not isinstance(c, dict):
            raise RecordedDataError(f"{path}, {key}: a curve is a JSON object, got {c!r}")
        absent = [k for k in ("name", "plane_normal", "approach", "points_mm", "error") if k not in c]
        if absent:
            raise RecordedDataError(f"{path}, {key} (curve {c.get('name')!r}): missing key(s) {', '.join(absent)}")
        name = c["name"]
        if not isinstance(name, str) or not name:
            raise RecordedDataError(f"{path}, {key}: name must be a non-empty string, got {name!r}")
        where = f"{path}, {key}, curve {name!r}"
        pts = c["points_mm"]
        if not isinstance(pts, list):
            raise RecordedDataError(f"{where}: points_mm must be a list of [x, y, z], got {pts!r}")
        if c["error"] is not None:
            skipped.append({"name": name, "error": str(c["error"]), "n_contacts": len(pts)})
            notes.append(f"curve {name!r} skipped: its recording ended with an error ({c['error']}); "
                         f"{len(pts)} contact(s) not fitted")
            continue
        if c.get("n_contacts") is not None and c["n_contacts"] != len(pts):
            notes.append(f"curve {name!r}: n_contacts is {c['n_contacts']!r} but points_mm holds {len(pts)} points")
        points = np.array([_vector(q, f"points_mm[{j}]", where) for j, q in enumerate(pts)]).reshape(-1, 3)
        raw.append(_Raw(name, points, _vector(c["plane_normal"], "plane_normal", where, unit_length=True),
                        _vector(c["approach"], "approach", where, unit_length=True),
                        [f"{key}.points_mm[{j}]" for j in range(len(pts))], path))
    curves = _checked(raw, path, skipped=[s["name"] for s in skipped])
    notes += _jump_notes(raw)
    if reference is not None:
        notes.append(f"reference point from --reference, not the session's {p.tolist()}")
    return Recorded(curves, p if reference is None else reference, approach, source, session,
                    "session" if reference is None else "--reference", tuple(notes), tuple(skipped))


def _jump_notes(raw: Sequence[_Raw]) -> list[str]:
    """A warning for each curve that jumps (:func:`toolkit.curves.jumps`, relative to its own
    median step): where, how far, and that it is fitted as it is."""
    notes = []
    for r in raw:
        index, length = jumps(r.points)
        if len(index):
            i = int(index[np.argmax(length)])
            more = f" (and {len(index) - 1} more)" if len(index) > 1 else ""
            notes.append(f"WARNING: {r.at(i + 1)}: the curve jumps {length.max():.3g} mm from the contact before"
                         f"{more}, over {JUMP_FACTOR:g} times its median step: it may have left the local surface "
                         "(slid off an edge, or onto another part of the object); it is fitted as it is")
    return notes


def _checked(raw: list[_Raw], path: Path, skipped: Sequence[str] = ()) -> list[DataCurve]:
    """Each raw curve checked and made a DataCurve; at least :data:`MIN_CURVES` of them."""
    names = set()
    curves = []
    for r in raw:
        if r.name in names:
            raise RecordedDataError(f"{r.span}: a second curve named {r.name!r}")
        names.add(r.name)
        if len(r.points) < MIN_CURVE_POINTS:
            where = r.span if len(r.points) else f"{path}, curve {r.name!r}"
            raise RecordedDataError(f"{where}: {len(r.points)} point(s), the estimate needs at least {MIN_CURVE_POINTS} per curve")
        try:
            curve = DataCurve(r.points, r.normal, r.approach, name=r.name)
        except ValueError as exc:
            raise RecordedDataError(f"{r.span}: {exc}") from None
        offset = (r.points - r.points.mean(axis=0)) @ curve.plane_normal
        extent = float(np.linalg.norm(np.ptp(r.points, axis=0)))
        worst = int(np.argmax(np.abs(offset)))
        if abs(offset[worst]) > TOL.plane_offset_rtol * extent:
            raise RecordedDataError(
                f"{r.at(worst)}: the curve is off its plane: a point lies {abs(offset[worst]):.3g} mm from the plane "
                f"through its points (normal {np.round(curve.plane_normal, 4).tolist()}), more than "
                f"{TOL.plane_offset_rtol:g} of its extent {extent:.3g} mm; check the plane normal")
        curves.append(curve)
    if len(curves) < MIN_CURVES:
        also = f" ({len(skipped)} skipped for errors: {', '.join(skipped)})" if skipped else ""
        raise RecordedDataError(f"{path}: {len(curves)} curve(s) to fit{also}; the estimate needs at least {MIN_CURVES}")
    longest = max(float(np.linalg.norm(np.ptp(c.points, axis=0))) for c in curves)
    if longest < MIN_CURVE_EXTENT_MM:
        raise RecordedDataError(
            f"{path}: the longest curve spans {longest:.3g} mm, implausible for touched curves (at least "
            f"{MIN_CURVE_EXTENT_MM:g} mm): are the positions in metres? (a CSV says so with columns x_m, y_m, z_m)")
    return curves


def _compare(rec: Recorded, js: Path, csv_raw: list[_Raw]) -> None:
    """Refuse a session folder whose curves.csv and session.json disagree."""
    cs = csv_raw[0].file if csv_raw else js.with_name(CURVES_FILE)
    in_csv = {r.name: r for r in csv_raw}
    session_names = [c["name"] for c in rec.session["curves"]]
    for name in in_csv:
        if name not in session_names:
            raise RecordedDataError(f"{cs}, {in_csv[name].where[0]}, curve {name!r}: not a curve of {js}")
    for c in rec.curves:  # a skipped curve may or may not be in curves.csv: its rows are not fitted
        r = in_csv.get(c.name)
        if r is None:
            raise RecordedDataError(f"{cs}: curve {c.name!r} of {js} is missing")
        if len(r.points) != len(c.points):
            raise RecordedDataError(f"{r.span}: {len(r.points)} points, {js} has {len(c.points)}")
        bad = np.flatnonzero(np.any(np.abs(r.points - c.points) > SESSION_MATCH_MM, axis=1))
        if bad.size:
            i = int(bad[0])
            raise RecordedDataError(f"{r.at(i)}: point {r.points[i].tolist()} differs from {js}'s {c.points[i].tolist()}")
        for what, a, b in (("plane normal", r.normal, c.plane_normal), ("approach", r.approach, c.approach)):
            if np.any(np.abs(a - b) > SESSION_MATCH_MM):
                raise RecordedDataError(f"{r.at(0)}: {what} {a.tolist()} differs from {js}'s {b.tolist()}")


# ----------------------------------------------------------------------------- meeting point


def meeting_point(curves: Sequence[DataCurve], where: str = "curves") -> tuple[np.ndarray, np.ndarray]:
    """The point where the curves meet: least-squares nearest to every curve near their crossing.

    Each curve is taken as the polyline through its points. Starting from the mean of the
    closest pairs of points between every two curves, the point is moved, until it moves less
    than :data:`MEET_STEP_MM`, to the least-squares point of the lines through each curve's
    nearest polyline point along that polyline segment (Gauss-Newton on the sum of squared
    distances to the curves). On exact data it lies within the chords' sagitta, about
    ``k s^2 / 8`` for spacing ``s`` (0.002 mm at 0.6 mm and 0.05 1/mm), of the true crossing.

    Parameters
    ----------
    curves : sequence of DataCurve
        Two or more curves, mm.
    where : str
        Names the data in error messages.

    Returns
    -------
    point : (3,) float
        The meeting point, mm.
    distances : (m,) float
        Distance from it to each curve's polyline, mm.

    Raises
    ------
    RecordedDataError
        A curve passes farther from the point than ``TOL.reference_offset_rtol`` of its half
        extent (half its bounding-box diagonal): the curves do not meet (the estimator's own
        check, against its fit window, is not looser).
    """
    pts = [c.points for c in curves]
    mids = []
    for i in range(len(pts)):
        for j in range(i + 1, len(pts)):
            d, b = cKDTree(pts[j]).query(pts[i])
            a = int(np.argmin(d))
            mids.append(0.5 * (pts[i][a] + pts[j][b[a]]))
    p = np.mean(mids, axis=0)
    for _ in range(MEET_ITERATIONS):
        lhs, rhs = np.zeros((3, 3)), np.zeros(3)
        for q in pts:
            foot, t = _nearest_on_polyline(q, p)
            proj = np.eye(3) - np.outer(t, t)
            lhs += proj
            rhs += proj @ foot
        new = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
        step = float(np.linalg.norm(new - p))
        p = new
        if step < MEET_STEP_MM:
            break
    dist = np.array([np.linalg.norm(_nearest_on_polyline(q, p)[0] - p) for q in pts])
    halves = np.array([0.5 * float(np.linalg.norm(np.ptp(c.points, axis=0))) for c in curves])
    worst = int(np.argmax(dist / halves))
    c, d, half = curves[worst], dist[worst], halves[worst]
    if d > TOL.reference_offset_rtol * half:
        raise RecordedDataError(
            f"{where}, curve {c.name!r}: the curves do not meet: it passes {d:.3g} mm from the point nearest to all "
            f"curves {np.round(p, 4).tolist()} mm, more than {TOL.reference_offset_rtol:g} of its half extent "
            f"{half:.3g} mm; give the reference point with --reference X Y Z")
    return p, dist


def _nearest_on_polyline(q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The point of the polyline through ``q`` (n, 3) nearest ``p`` (3,), and its unit segment direction."""
    a, d = q[:-1], np.diff(q, axis=0)
    length2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / length2, 0.0, 1.0)
    feet = a + t[:, None] * d
    k = int(np.argmin(np.linalg.norm(feet - p, axis=1)))
    return feet[k], d[k] / np.sqrt(length2[k])


# ----------------------------------------------------------------------------- writing


def write_curves_csv(path: str | Path, curves: Sequence[DataCurve], units: str = "mm") -> Path:
    """Write data curves in the curves CSV format (the inverse of reading one).

    Parameters
    ----------
    path : str or Path
        The CSV file (its folder is created).
    curves : sequence of DataCurve
        Points in mm; one row per point, with the curve's unit plane normal and approach.
    units : {"mm", "m"}
        Unit of the position columns (``x_mm``... or ``x_m``...).

    Returns
    -------
    Path
        The file written. Numbers are written with ``repr``: they read back bit for bit (mm).
    """
    if units not in POSITION_UNITS:
        raise ValueError(f"units must be 'mm' or 'm', got {units!r}")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["curve", *(f"{a}_{units}" for a in "xyz"), *DIRECTION_COLUMNS])
        for c in curves:
            for q in c.points / POSITION_UNITS[units]:
                w.writerow([c.name, *map(repr, q.tolist()), *map(repr, c.plane_normal.tolist()), *map(repr, c.approach.tolist())])
    return out
