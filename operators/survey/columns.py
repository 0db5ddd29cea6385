"""What a table's columns are: time, position, fish, or a water variable with its unit.

Headers are read as instruments and people write them: ``Temp °C``, ``ODO %
sat``, ``Turbidity FNU``, ``Cond µS/cm``, ``DO (mg/L)``, ``Date
(MM/DD/YYYY)``, ``lat``, ``presence``, or a canonical name (``do_mgl``).
A header is split into a name and a unit (in brackets, or the last words
when they name a unit); the name is looked up among aliases; the variable
is the one of that family whose unit measures the same thing (``ODO %
sat`` -> ``do_sat_pct``, ``ODO mg/L`` -> ``do_mgl``). ``--map COL=variable``
and ``--units COL=UNIT`` override both. A variable column without a unit
(``temp``) is an error that says which option to give: no unit is assumed.
"""

from __future__ import annotations

import re
from typing import Mapping, Optional, Sequence

import msgspec

from .units import VARIABLES, check_name, dimensionality, is_unit, normalise_unit

ROLES = ("time", "date", "tod", "frac", "lat", "lon", "presence", "count", "note",
         "station", "variable", "ignored")

_ROLE_ALIASES = {
    "time": ("time", "timestamp", "datetime", "date time", "date_time", "utc", "t", "t s",
             "time utc", "gmt", "sample time", "iso time", "datetime utc", "date and time"),
    "date": ("date", "sample date", "day", "date utc"),
    "frac": ("time fract sec", "fract sec", "fractional seconds", "time fract  sec"),
    "lat": ("lat", "latitude", "lat deg", "gps latitude", "decimal latitude", "lat dd", "y lat"),
    "lon": ("lon", "long", "longitude", "lng", "lon deg", "gps longitude", "decimal longitude",
            "lon dd", "x lon"),
    "presence": ("presence", "present", "pa", "presence absence", "fish present", "occurrence",
                 "detected", "fish", "detection"),
    "count": ("count", "catch", "n fish", "fish count", "abundance", "total catch", "n caught"),
    "note": ("note", "notes", "comment", "comments", "remark", "remarks", "species"),
    "station": ("station", "site", "site name", "station id", "haul", "haul id", "sample id",
                "site id"),
}

_FAMILY_ALIASES = {
    "ph": ("ph",),
    "temperature": ("temp", "temperature", "water temp", "wtemp", "water temperature", "wt"),
    "oxygen": ("do", "odo", "dissolved oxygen", "oxygen", "o2", "odo sat", "do sat",
               "odo saturation", "do saturation", "dox"),
    "turbidity": ("turbidity", "turb"),
    "conductivity": ("cond", "conductivity", "ec", "electrical conductivity"),
    "spcond": ("spcond", "sp cond", "specific conductance", "spc", "specific conductivity",
               "sc", "sp cond 25"),
    "salinity": ("sal", "salinity", "practical salinity"),
    "tds": ("tds", "total dissolved solids"),
    "chlorophyll": ("chlorophyll", "chl", "chla", "chl a", "chlorophyll a", "chlorophyll_a"),
    "phycocyanin": ("bga pc", "bga-pc", "bgapc", "phycocyanin", "pc", "tal pc", "bga"),
    "fdom": ("fdom",),
    "orp": ("orp", "redox"),
    "depth": ("depth", "water depth", "sonde depth"),
    "pressure": ("pressure", "press"),
}

_ROLE_OF = {a: r for r, aliases in _ROLE_ALIASES.items() for a in aliases}
_FAMILY_OF = {a: f for f, aliases in _FAMILY_ALIASES.items() for a in aliases}
_TIME_FMT = re.compile(r"(MM|DD|YYYY|YY|HH|hh|mm|ss)")


class Column(msgspec.Struct, frozen=True):
    """One column: its index, header and role; for a variable, its name and unit.

    ``fmt`` is a strptime format read from a date/time header
    (``Date (MM/DD/YYYY)`` -> ``%m/%d/%Y``); ``note`` says why a column is
    ignored.
    """

    index: int
    header: str
    role: str
    variable: str = ""
    unit: str = ""
    fmt: str = ""
    note: str = ""


def _norm(text: str) -> str:
    s = text.strip().lower().replace("_", " ").replace("-", " ")
    s = re.sub(r"[^a-z0-9 ]+", " ", s)
    return re.sub(r"\s+", " ", s).strip()


def _strptime_format(text: str) -> str:
    """``MM/DD/YYYY`` -> ``%m/%d/%Y``; ``HH:mm:ss`` -> ``%H:%M:%S``."""
    table = {"MM": "%m", "DD": "%d", "YYYY": "%Y", "YY": "%y", "HH": "%H", "hh": "%H",
             "mm": "%M", "ss": "%S"}
    return _TIME_FMT.sub(lambda m: table[m.group(1)], text)


def split_header(header: str) -> tuple[str, str, str]:
    """``(name, unit, time_format)`` of a header; unit and format ``""`` when absent."""
    h = header.strip().lstrip("\ufeff")
    m = re.match(r"^(.*?)[\s_]*[\(\[]([^)\]]*)[\)\]]\s*$", h)
    if m:
        name, inner = m.group(1), m.group(2).strip()
        if _TIME_FMT.search(inner) and not is_unit(inner):
            return name, "", _strptime_format(inner)
        return name, inner, ""
    words = h.split()
    for k in (2, 1):
        if len(words) > k:
            tail = " ".join(words[-k:])
            if is_unit(tail) and _norm(" ".join(words[:-k])):
                return " ".join(words[:-k]), tail, ""
    return h, "", ""


def _pick_variable(family: str, unit: str) -> Optional[str]:
    """The variable of ``family`` whose canonical unit has ``unit``'s dimensionality."""
    cands = [v for v in VARIABLES.values() if v.family == family]
    try:
        dim = dimensionality(unit)
    except Exception:  # pint cannot parse it: no variable
        return None
    for v in cands:
        if dimensionality(v.unit) == dim:
            return v.name
    return None


def resolve_columns(headers: Sequence[str], mapping: Mapping[str, str] = {},
                    units: Mapping[str, str] = {}) -> tuple[list[Column], list[str]]:
    """The columns of a header row, and the problems found (one sentence each).

    Parameters
    ----------
    headers : the header cells.
    mapping : header -> variable or role name (``--map``); a role name
        (``time``, ``lat``, ``presence``, ...) sets the role, ``ignore``
        drops the column, anything else is a variable name.
    units : header -> unit (``--units``), overriding the header's.
    """
    cols: list[Column] = []
    problems: list[str] = []
    for i, raw in enumerate(headers):
        header = raw.strip().lstrip("\ufeff")
        name, unit, fmt = split_header(header)
        unit = units.get(header, unit)
        target = mapping.get(header)
        if target == "ignore":
            cols.append(Column(i, header, "ignored", note="--map ignore"))
            continue
        if target in ROLES and target != "variable":
            cols.append(Column(i, header, target, fmt=fmt))
            continue
        if target is not None:
            cols.append(_mapped(i, header, target, unit, problems))
            continue
        key = header.strip()
        if key in VARIABLES:  # a canonical name: its unit is in the name
            cols.append(Column(i, header, "variable", key, units.get(header, VARIABLES[key].unit)))
            continue
        n = _norm(name)
        role = _ROLE_OF.get(_norm(header)) or _ROLE_OF.get(n)
        if role is not None:
            if role == "time" and n == "time" and fmt and "%Y" not in fmt and "%d" not in fmt:
                role = "tod"  # "Time (HH:mm:ss)": a time of day beside a date column
            cols.append(Column(i, header, role, fmt=fmt))
            continue
        family = _FAMILY_OF.get(n)
        if family is None:
            cols.append(Column(i, header, "ignored", note="not a known variable (use --map)"))
            continue
        if family == "ph":
            if unit and normalise_unit(unit) not in ("", "pH"):
                cols.append(Column(i, header, "ignored", note=f"pH in {unit!r} is not pH"))
            else:
                cols.append(Column(i, header, "variable", "ph", ""))
            continue
        if not unit:
            problems.append(f"column {header!r}: no unit; give --units '{header}=UNIT'")
            cols.append(Column(i, header, "ignored", note="no unit"))
            continue
        var = _pick_variable(family, unit)
        if var is None:
            known = ", ".join(v.unit for v in VARIABLES.values() if v.family == family)
            problems.append(f"column {header!r}: unit {unit!r} is not one of {family}'s ({known})")
            cols.append(Column(i, header, "ignored", note=f"unit {unit!r} unknown for {family}"))
            continue
        cols.append(Column(i, header, "variable", var, unit))
    return _first_of_each(cols, problems), problems


def _first_of_each(cols: list[Column], problems: list[str]) -> list[Column]:
    """A variable or a role other than note/ignored is taken by its first column only."""
    seen: dict[str, str] = {}
    out = []
    for c in cols:
        what = c.variable if c.role == "variable" else c.role
        if c.role in ("ignored", "note"):
            out.append(c)
        elif what in seen:
            problems.append(f"column {c.header!r} is {what} again (first: {seen[what]!r}); "
                            "ignored (use --map to choose)")
            out.append(Column(c.index, c.header, "ignored", note=f"{what} again"))
        else:
            seen[what] = c.header
            out.append(c)
    return out


def _mapped(i: int, header: str, target: str, unit: str, problems: list[str]) -> Column:
    try:
        check_name(target)
    except ValueError as exc:
        problems.append(f"--map {header}={target}: {exc}")
        return Column(i, header, "ignored", note="bad --map name")
    var = VARIABLES.get(target)
    if var is None:
        return Column(i, header, "variable", target, unit,
                      note="not a known variable: values kept as given")
    if not unit and var.unit:
        return Column(i, header, "variable", target, var.unit, note="unit from the name")
    return Column(i, header, "variable", target, unit)
