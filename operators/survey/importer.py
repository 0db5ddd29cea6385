"""Survey files -> the messages a mission would have recorded -> a mission store.

:func:`read_survey_file` reads one file (by its content: GPX, NMEA, or a
delimited table, see :mod:`.tables` and :mod:`.tracks`) into messages on
their mission keys:

- a sonde row -> ``WaterSample`` on ``sensor/water`` (the six named fields,
  every other variable in ``extra``), and a ``GpsFix`` on ``sensor/gps`` when
  the row has a position (no separate track needed);
- a station row -> ``GpsFix``, ``WaterSample`` and, when fish were caught,
  ``FishEvent(source="station")`` on ``sensor/sonar`` at the same time, so
  the habitat labels (an event within the label tolerance of the sample)
  read presence and absence; a station whose presence is not given keeps
  its fix but gives no sample (a missing label is not an absence), and one
  without a position gives nothing (a position interpolated between
  stations means nothing);
- a marks row -> ``FishEvent(source="manual")`` (times on the reference
  clock, as the habitat operator reads marks);
- a GPX point or NMEA fix -> ``GpsFix``; an NMEA depth -> ``Depth``.

Times are UTC epoch seconds: ``t`` is the field clock's. Values are stored
as measured, in canonical units; implausible ones are counted here and left
out of fits by ``oboat analyze``. :func:`write_store` writes everything into
one store with the mission row (a new store whole with ``write_new``, an
existing one with ``insert_many``).
"""

from __future__ import annotations

import contextlib
import gc
import math
from pathlib import Path
from typing import Mapping, Optional

import msgspec
import numpy as np

from oboat import keys
from oboat.messages import FishEvent, GpsFix, WaterSample

from .quality import count_flags, flag_implausible
from .tables import Issue, Table, decode_text, read_table
from .tracks import read_gpx, read_nmea
from .units import SAMPLE_FIELDS


class FileResult(msgspec.Struct):
    """One file's import: its kind, messages as (message, key), and what was left out."""

    path: str
    kind: str
    messages: list = []
    issues: list[Issue] = []
    warnings: list[str] = []
    derived: list[str] = []
    counts: dict[str, int] = {}
    implausible: dict[str, int] = {}
    variables: list[str] = []


def sniff_kind(path: str, head: bytes) -> str:
    """``"gpx"``, ``"nmea"`` or ``"table"`` from a file's first bytes."""
    text = head.lstrip(b"\xef\xbb\xbf").lstrip()
    if text.startswith(b"<?xml") or text.startswith(b"<gpx") or b"<gpx" in head[:2000]:
        return "gpx"
    lines = [ln.strip() for ln in head.splitlines()[:20] if ln.strip()]
    if lines and sum(ln.startswith((b"$", b"!")) for ln in lines) >= max(1, len(lines) // 2):
        return "nmea"
    return "table"


@contextlib.contextmanager
def _gc_paused():
    """The cyclic garbage collector off for a bulk step, back as it was after.

    A 100k-row file makes millions of cells, rows and messages, none in a
    cycle; the collector's passes over them were half of the read's time.
    """
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def read_survey_file(path: str, *, boat: str = "b1", mapping: Mapping[str, str] = {},
                     units: Mapping[str, str] = {}, tz: str = "", time_format: str = "",
                     delimiter: Optional[str] = None) -> FileResult:
    """Read one survey file into messages (see the module doc)."""
    with _gc_paused():
        return _read_survey_file(path, boat, mapping, units, tz, time_format, delimiter)


def _read_survey_file(path, boat, mapping, units, tz, time_format, delimiter) -> FileResult:
    with open(path, "rb") as fh:
        data = fh.read()
    kind = sniff_kind(path, data[:4096])
    water, gps, sonar = (keys.sensor(boat, n) for n in ("water", "gps", "sonar"))
    if kind == "gpx":
        fixes, issues, counts = read_gpx(path, boat)
        res = FileResult(path, "gpx", [(f, gps) for f in fixes], issues, counts=counts)
        if counts["waypoints"]:
            res.warnings.append(f"{counts['waypoints']} waypoints not imported (a marks CSV "
                                "says when a fish was seen)")
        return res
    if kind == "nmea":
        msgs, issues, counts = read_nmea(path, boat)
        return FileResult(path, "nmea", [(m, gps if isinstance(m, GpsFix) else sonar)
                                         for m in msgs], issues, counts=counts)
    tab = read_table(path, decode_text(data), mapping=mapping, units=units,
                     delimiter=delimiter, time_format=time_format, tz=tz)
    return _table_messages(tab, boat, water, gps, sonar)


def _table_messages(tab: Table, boat: str, water: str, gps: str, sonar: str) -> FileResult:
    res = FileResult(tab.path, tab.kind, issues=list(tab.issues), warnings=list(tab.warnings),
                     derived=list(tab.derived), variables=sorted(tab.values))
    res.implausible = count_flags(flag_implausible(tab.values))
    out = res.messages
    n = len(tab.t_s)
    kind, lines, lat, lon = tab.kind, tab.lines, tab.lat_deg, tab.lon_deg
    # Column lists, indexed per row (a numpy element costs more than the rest): the
    # named fields with None where missing (their default, so every one is given and
    # no dict is made per row), the other variables as one dict per row without NaNs.
    named = {}
    any_value = np.zeros(n, bool)
    for k in SAMPLE_FIELDS:
        a = np.asarray(tab.values[k], float) if k in tab.values else np.full(n, np.nan)
        missing = np.isnan(a)
        any_value |= ~missing
        named[k] = [None if v != v else v for v in a.tolist()] if missing.any() else a.tolist()
    xnames = sorted(k for k in tab.values if k not in SAMPLE_FIELDS)
    E = np.column_stack([np.asarray(tab.values[k], float) for k in xnames]) if xnames \
        else np.zeros((n, 0))
    any_value |= (~np.isnan(E)).any(axis=1)
    x_full = (~np.isnan(E)).all(axis=1).tolist()
    extras = [dict(zip(xnames, x)) if full else {k: v for k, v in zip(xnames, x) if v == v}
              for x, full in zip(E.tolist(), x_full)]
    ph, temp_c, do_mgl, turbidity_ntu, tds_ppm, ec_us_cm = (named[k] for k in SAMPLE_FIELDS)
    any_value = any_value.tolist()
    t_s = np.asarray(tab.t_s, float).tolist()
    no_pos = np.isnan(np.asarray(lat, float)).tolist()
    n_water = n_fix = n_fish = 0
    for i in range(n):
        t = t_s[i]
        if t != t:  # NaN
            res.issues.append(Issue(tab.path, lines[i], "no time"))
            continue
        if not no_pos[i]:
            out.append((GpsFix(boat=boat, t=t, lat_deg=lat[i], lon_deg=lon[i],
                               fix_quality=1, mode=2, utc_s=t), gps))
            n_fix += 1
        if kind == "marks":
            if tab.presence[i] != 0:
                out.append((FishEvent(boat=boat, t=t, source="manual", note=tab.note[i]), sonar))
                n_fish += 1
            continue
        if kind == "stations" and no_pos[i]:
            # Between stations a position interpolated in time means nothing.
            res.issues.append(Issue(tab.path, lines[i],
                                    "no position: station not used for the model"))
            continue
        if kind == "stations" and tab.presence[i] < 0:
            res.issues.append(Issue(tab.path, lines[i],
                                    "presence not given: station not used for the model"))
            continue
        if any_value[i]:
            out.append((WaterSample(boat=boat, t=t, ph=ph[i], temp_c=temp_c[i], do_mgl=do_mgl[i],
                                    turbidity_ntu=turbidity_ntu[i], tds_ppm=tds_ppm[i],
                                    ec_us_cm=ec_us_cm[i], extra=extras[i]), water))
            n_water += 1
        elif kind == "sonde":
            res.issues.append(Issue(tab.path, lines[i], "no value in any variable column"))
        if kind == "stations" and tab.presence[i] == 1:
            c = tab.count[i]
            note = " ".join(s for s in (tab.note[i], "" if math.isnan(c) else f"count {c:g}") if s)
            out.append((FishEvent(boat=boat, t=t, source="station", note=note), sonar))
            n_fish += 1
    res.counts = {"rows": tab.n_rows, "preamble_lines": tab.n_preamble,
                  "duplicates_dropped": tab.n_duplicates, "times_spread": tab.n_spread,
                  "water_samples": n_water, "fixes": n_fix, "fish_events": n_fish}
    res.issues.sort(key=lambda i: i.line)
    return res


def write_store(results: list[FileResult], out: str, *, name: str, boat: str,
                append: bool = False) -> dict[str, int]:
    """Write every file's messages into the store ``out``; returns counts (new, repeated).

    Raises FileExistsError when ``out`` exists and ``append`` is False (an
    import never mixes into an earlier store by accident). A new store is
    written whole and renamed into place (:func:`write_new`: a failed import
    leaves none); an append goes into the existing one in one transaction.
    """
    from operators.recorder.store import MissionStore, write_new

    path = Path(out)
    if path.exists() and not append:
        raise FileExistsError(f"{out} exists: give --append to add to it, or another --out")
    items = [m for r in results for m in r.messages]
    first_t = min((m.t for m, _ in items), default=0.0)
    mission = dict(name=name, seed=0, started_t=first_t, boat=boat)
    if not path.exists():
        with _gc_paused():
            new = write_new(path, items, mission=mission)
        return {"messages": len(items), "new": new, "already_stored": len(items) - new}
    store = MissionStore(path)
    try:
        # A bulk load: a big page cache keeps the uid index in memory.
        store.db.execute("PRAGMA cache_size=-262144")
        store.set_mission(**mission)
        with _gc_paused():
            new = store.insert_many(items)
        store.commit()
    finally:
        store.close()
    return {"messages": len(items), "new": new, "already_stored": len(items) - new}
