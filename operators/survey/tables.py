"""Delimited survey tables (CSV/TSV, sonde exports, marks, station tables) -> columns.

:func:`read_table` reads one file's text and returns a :class:`Table`: times
(UTC epoch s), positions, water variables in canonical units, fish
presence, notes, and every row it could not use with its line number and
reason. Nothing here raises on a bad row.

- **Layout**: the delimiter is the one among ``,``, tab and ``;`` that splits
  the header row most (or given); lines before the header row (KorEXO's
  preamble) are skipped and counted; the header row is the first whose
  cells name a time or position and a variable, presence or note.
- **Kind**: a table with a presence or count column and positions is a
  *station* table (seine hauls, fyke nets); one with water variables a
  *sonde* table; one with times and no variables a *marks* table (fish
  events).
- **Cells**: blank, ``NA``, ``N/A``, ``NaN``, ``null``, ``-`` are missing;
  with ``;`` as delimiter a decimal comma is read as a point. A cell that
  is no number is reported and left missing; a row with no readable time
  (or more or fewer cells than the header) is reported and dropped; exact
  duplicate rows are dropped and counted.
- **Time**: one time column, or a date and a time of day, plus KorEXO's
  fraction-of-second column (:mod:`.times`). Runs of equal times in a sonde
  table (several rows a second stamped to the second) are spread evenly
  over one second, in file order; station rows that share a time (a date
  only) are put :data:`STATION_STEP_S` apart, so a haul's fish cannot label
  its neighbour; a station table without times gets them the same way
  from 0. Each is counted and reported.
- **Units**: converted to canonical ones (:mod:`.units`); DO in %
  saturation gives ``do_mgl`` from temperature and salinity when the file
  has no mg/L column; conductivity and temperature give ``salinity_psu``
  (TEOS-10) when the file has no salinity. What was derived is listed.
"""

from __future__ import annotations

import csv
import itertools
import math
from typing import Mapping, Optional

import msgspec
import numpy as np

from .columns import Column, resolve_columns
from .times import TimeParser, parse_zone, spread_repeats
from .units import convert

#: Station rows sharing a time are put this far apart (s).
STATION_STEP_S = 600.0
#: Cells that mean "no value".
MISSING = frozenset({"", "na", "n/a", "nan", "null", "none", "-", "--", "#n/a", "#value!"})

_PRESENT = {"1": 1, "0": 0, "yes": 1, "no": 0, "y": 1, "n": 0, "true": 1, "false": 0,
            "present": 1, "absent": 0, "p": 1, "a": 0}


class Issue(msgspec.Struct, frozen=True):
    """A row or cell that could not be used: where and why."""

    file: str
    line: int
    reason: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.reason}"


class Table(msgspec.Struct):
    """What a table held, row-aligned lists (NaN where missing)."""

    path: str
    kind: str  # "sonde" | "stations" | "marks"
    columns: list[Column]
    t_s: list[float] = []
    lat_deg: list[float] = []
    lon_deg: list[float] = []
    values: dict[str, list[float]] = {}
    presence: list[int] = []  # 1, 0, or -1 unknown
    count: list[float] = []
    note: list[str] = []
    lines: list[int] = []
    issues: list[Issue] = []
    warnings: list[str] = []
    derived: list[str] = []
    n_rows: int = 0
    n_preamble: int = 0
    n_duplicates: int = 0
    n_spread: int = 0


def decode_text(data: bytes) -> str:
    """Text of a file: UTF-16/UTF-8 by BOM, else UTF-8, else Latin-1 (older Windows exports)."""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        return data.decode("utf-16")
    if data[:3] == b"\xef\xbb\xbf":
        return data[3:].decode("utf-8")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def _delimiter(line: str) -> str:
    return max((",", "\t", ";"), key=line.count)


def _find_header(lines: list[str], delimiter: Optional[str], mapping, units):
    for i, line in enumerate(lines[:200]):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        d = delimiter or _delimiter(line)
        cells = next(csv.reader([line], delimiter=d))
        cols, problems = resolve_columns(cells, mapping, units)
        roles = {c.role for c in cols}
        anchor = roles & {"time", "date", "lat", "station"}
        body = roles & {"variable", "presence", "count", "note", "lon", "tod"}
        if anchor and body:
            return i, d, cols, problems
    return None


def read_table(path: str, text: str, *, mapping: Mapping[str, str] = {},
               units: Mapping[str, str] = {}, delimiter: Optional[str] = None,
               time_format: str = "", tz: str = "") -> Table:
    """Read one delimited table (see the module doc). Raises ValueError only for a
    file that has no usable header at all."""
    lines = text.splitlines()
    found = _find_header(lines, delimiter, mapping, units)
    if found is None:
        raise ValueError(f"{path}: no header row naming a time or position and a variable, "
                         "presence or note (see docs/surveys.md for the names read)")
    h, d, cols, problems = found
    by_role: dict[str, Column] = {}
    for c in cols:
        if c.role not in ("variable", "ignored"):
            by_role.setdefault(c.role, c)
    var_cols = [c for c in cols if c.role == "variable"]
    has_pos = "lat" in by_role and "lon" in by_role
    if ("presence" in by_role or "count" in by_role) and has_pos:
        kind = "stations"
    elif var_cols:
        kind = "sonde"
    else:
        kind = "marks"
    tab = Table(path=path, kind=kind, columns=cols, n_preamble=h,
                values={c.variable: [] for c in var_cols})
    tab.warnings.extend(problems)
    for c in cols:
        if c.role == "ignored" and c.note and "again" not in c.note and "no unit" not in c.note:
            tab.warnings.append(f"column {c.header!r} ignored: {c.note}")
    zone = parse_zone(tz)
    decimal_comma = d == ";"
    width = len(next(csv.reader([lines[h]], delimiter=d)))
    linenos, rows = [], []
    seen: set = set()
    n_rows = n_duplicates = 0
    body = lines[h + 1:]
    # One line is one row (a cell with a line break in it is not read).
    for lineno, line, row in zip(itertools.count(h + 2), body, csv.reader(body, delimiter=d)):
        if not row:
            continue
        first = row[0].lstrip()
        if first.startswith("#") or (not first and not "".join(row).strip()):
            continue
        n_rows += 1
        if line in seen:  # an exact duplicate of an earlier line
            n_duplicates += 1
            continue
        seen.add(line)
        if len(row) != width:
            tab.issues.append(Issue(path, lineno, f"{len(row)} cells, the header has {width}"))
            continue
        linenos.append(lineno)
        rows.append(row)
    tab.n_rows, tab.n_duplicates = n_rows, n_duplicates
    # From here column by column: one list comprehension (or numpy call) a column.
    columns = list(zip(*rows)) if rows else [() for _ in range(width)]
    time_text = _time_texts(by_role)
    texts = time_text(columns) if time_text is not None else []
    parser = None
    if time_text is not None:
        samples = [s for s in texts[:200] if s.strip().lower() not in MISSING]
        fmt = time_format or _header_format(by_role)
        try:
            parser = TimeParser(samples, fmt, zone)
        except ValueError as exc:
            tab.warnings.append(f"times not read: {exc}")
        if parser is not None and parser.ambiguous:
            tab.warnings.append(f"dates read as {parser.kind} (day-first reads them too); "
                                "give --time-format if that is wrong")
    elif kind != "stations":
        tab.warnings.append("no time column: every row is dropped (give --map COLUMN=time)")
    frac = by_role.get("frac")
    keep = None  # the indexes of the rows kept (with a time, or stations); None: all
    t_s = [math.nan] * len(rows)
    if parser is not None:
        given = [k for k, txt in enumerate(texts) if txt.strip().lower() not in MISSING]
        times, errors = parser.parse_many(texts if len(given) == len(texts)
                                          else [texts[k] for k in given])
        if errors or len(given) != len(texts):
            failed = {given[i]: reason for i, reason in errors}
            t_of = dict(zip(given, times.tolist()))
            keep = []
            for k, lineno in enumerate(linenos):
                if k in failed:
                    tab.issues.append(Issue(path, lineno, failed[k]))
                elif k in t_of or kind == "stations":
                    keep.append(k)
                else:
                    tab.issues.append(Issue(path, lineno, "no time"))
            t_s = [t_of.get(k, math.nan) for k in keep]
        else:
            t_s = times.tolist()
    elif kind != "stations":
        tab.issues.extend(Issue(path, lineno, "no time") for lineno in linenos)
        keep, t_s = [], []
    if keep is None:
        tab.lines, cells = linenos, columns
    else:
        tab.lines = [linenos[k] for k in keep]
        cells = list(zip(*[rows[k] for k in keep])) if keep else [() for _ in range(width)]
    tab.t_s = t_s
    if frac is not None:
        f = _floats(path, tab.lines, cells[frac.index], frac.header, decimal_comma, tab.issues)
        tab.t_s = (np.asarray(tab.t_s, float) + np.where(np.isnan(f), 0.0, f)).tolist()
    for c in var_cols:
        tab.values[c.variable] = _floats(path, tab.lines, cells[c.index], c.header,
                                         decimal_comma, tab.issues)
    tab.lat_deg, tab.lon_deg = _positions(path, tab.lines, cells, by_role, decimal_comma,
                                          tab.issues)
    tab.presence, tab.count = _fish(path, tab.lines, cells, by_role, decimal_comma, tab.issues)
    note_col = by_role.get("note") or by_role.get("station")
    tab.note = [v.strip() for v in cells[note_col.index]] if note_col is not None \
        else [""] * len(tab.lines)
    if parser is not None and parser.naive and zone is None:
        tab.warnings.append("times have no zone: read as UTC (give --tz)")
    _fix_times(tab)
    _convert(tab, var_cols)
    return tab


def _header_format(by_role) -> str:
    if "time" in by_role:
        return by_role["time"].fmt
    if "date" in by_role:
        fd, ft = by_role["date"].fmt, by_role["tod"].fmt if "tod" in by_role else ""
        return (fd + " " + ft).strip() if fd else ""
    return ""


def _time_texts(by_role):
    """The function of the columns giving each row's time text; None without a time column."""
    if "time" in by_role:
        i = by_role["time"].index
        if "date" in by_role and "tod" not in by_role:
            j = by_role["date"].index  # "date" and "time": a date and a time of day
            return lambda cols: _joined(cols[j], cols[i])
        return lambda cols: list(cols[i])
    if "date" in by_role:
        j = by_role["date"].index
        if "tod" in by_role:
            i = by_role["tod"].index
            return lambda cols: _joined(cols[j], cols[i])
        return lambda cols: list(cols[j])
    return None


def _joined(dates, tods) -> list[str]:
    return [(d.strip() + " " + t.strip()).strip() for d, t in zip(dates, tods)]


def _floats(path, lines, cells, header, decimal_comma, issues) -> np.ndarray:
    """A column of cells as floats, NaN where missing; a cell that is no number is reported."""
    if decimal_comma:
        cells = [c.replace(",", ".") for c in cells]
    try:  # the whole column at C speed when every cell is a number
        return np.asarray(cells, dtype=float)
    except ValueError:
        pass
    out = []
    for lineno, cell in zip(lines, cells):
        v = math.nan
        if cell.strip().lower() not in MISSING:
            try:
                v = float(cell)
            except ValueError:
                issues.append(Issue(path, lineno, f"{header!r}: {cell!r} is not a number "
                                    "(left missing)"))
        out.append(v)
    return np.asarray(out, dtype=float)


def _positions(path, lines, cells, by_role, decimal_comma, issues):
    n = len(lines)
    if "lat" not in by_role or "lon" not in by_role:
        return [math.nan] * n, [math.nan] * n
    lat = _floats(path, lines, cells[by_role["lat"].index], by_role["lat"].header,
                  decimal_comma, issues)
    lon = _floats(path, lines, cells[by_role["lon"].index], by_role["lon"].header,
                  decimal_comma, issues)
    with np.errstate(invalid="ignore"):
        bad = ~((np.abs(lat) <= 90) & (np.abs(lon) <= 180)) | ((lat == 0) & (lon == 0))
    bad &= np.isfinite(lat) & np.isfinite(lon)
    for i in np.flatnonzero(bad):
        issues.append(Issue(path, lines[i], f"position {lat[i]}, {lon[i]} is not on Earth's "
                            "surface or is (0, 0) (no position)"))
    lat[bad] = np.nan
    lon[bad] = np.nan
    half = np.isnan(lat) != np.isnan(lon)
    for i in np.flatnonzero(half):
        issues.append(Issue(path, lines[i], "latitude or longitude missing (no position)"))
    lat[half] = np.nan
    lon[half] = np.nan
    return lat.tolist(), lon.tolist()


def _fish(path, lines, cells, by_role, decimal_comma, issues) -> tuple[list[int], list[float]]:
    n = len(lines)
    pres = [-1] * n
    cnt = [math.nan] * n
    if "count" in by_role:
        cnt = _floats(path, lines, cells[by_role["count"].index], by_role["count"].header,
                      decimal_comma, issues).tolist()
        pres = [-1 if v != v else int(v > 0) for v in cnt]
    if "presence" in by_role:
        for i, (lineno, raw) in enumerate(zip(lines, cells[by_role["presence"].index])):
            cell = raw.strip().lower()
            if cell in MISSING:
                continue
            if cell in _PRESENT:
                pres[i] = _PRESENT[cell]
                continue
            try:
                pres[i] = int(float(cell.replace(",", ".") if decimal_comma else cell) > 0)
            except ValueError:
                issues.append(Issue(path, lineno, f"presence {raw!r} is not 1/0/yes/no"))
    return pres, cnt


def _fix_times(tab: Table) -> None:
    t = tab.t_s
    if tab.kind == "stations":
        if t and all(math.isnan(v) for v in t):
            tab.t_s = [i * STATION_STEP_S for i in range(len(t))]
            tab.warnings.append(f"no times: stations put {STATION_STEP_S:.0f} s apart from 0 "
                                "in file order")
            return
        moved = 0
        i = 0
        while i < len(t):
            j = i + 1
            while j < len(t) and t[j] == t[i]:
                j += 1
            for k in range(1, j - i):
                t[i + k] = t[i] + k * STATION_STEP_S
                moved += 1
            i = j
        tab.n_spread = moved
        if any(math.isnan(v) for v in t):
            tab.warnings.append("station rows without a time are dropped")
    else:
        tab.n_spread = spread_repeats(t, 1.0)
    if tab.n_spread:
        how = "over 1 s" if tab.kind != "stations" else f"{STATION_STEP_S:.0f} s apart"
        tab.warnings.append(f"{tab.n_spread} rows shared a time with the row before: spread {how}")


def _convert(tab: Table, var_cols: list[Column]) -> None:
    from .units import VARIABLES

    for c in var_cols:
        if c.variable not in VARIABLES:
            tab.values[c.variable] = np.asarray(tab.values[c.variable], float)
            continue
        try:
            tab.values[c.variable] = convert(tab.values[c.variable], c.unit, c.variable)
        except ValueError as exc:
            tab.warnings.append(f"column {c.header!r} dropped: {exc}")
            del tab.values[c.variable]
    _derive(tab)


def _derive(tab: Table) -> None:
    from .oxygen import mgl_from_pct
    from .salinity import salinity_from_conductivity, salinity_from_spcond

    v = tab.values
    if "salinity_psu" not in v:
        if "ec_us_cm" in v and "temp_c" in v:
            v["salinity_psu"] = salinity_from_conductivity(v["ec_us_cm"], v["temp_c"])
            tab.derived.append("salinity_psu from ec_us_cm and temp_c (TEOS-10)")
        elif "spcond_us_cm" in v:
            v["salinity_psu"] = salinity_from_spcond(v["spcond_us_cm"])
            tab.derived.append("salinity_psu from spcond_us_cm at 25 °C (TEOS-10)")
    if "do_mgl" not in v and "do_sat_pct" in v and "temp_c" in v:
        sal = v.get("salinity_psu")
        v["do_mgl"] = mgl_from_pct(v["do_sat_pct"], v["temp_c"], 0.0 if sal is None else sal)
        tab.derived.append("do_mgl from do_sat_pct and temp_c (Benson & Krause, 1 atm, "
                           + ("salinity_psu" if sal is not None else "fresh water") + ")")


def read_table_file(path: str, **kw) -> Table:
    """:func:`read_table` on a file's bytes (encoding by :func:`decode_text`)."""
    with open(path, "rb") as fh:
        return read_table(path, decode_text(fh.read()), **kw)

