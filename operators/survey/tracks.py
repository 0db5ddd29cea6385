"""GPS tracks from files: GPX 1.0/1.1 and NMEA 0183 logs -> GpsFix (and Depth) messages.

- **GPX**: every ``trkpt`` (and ``rtept``) with ``lat``/``lon`` and a
  ``time``; a point without a time or with a bad position is reported by
  its line and left out; waypoints (``wpt``) are counted, not imported
  (marks go in a marks CSV, where a time says when).
- **NMEA**: the project's own framer, decoder and epoch merger
  (:mod:`operators.sensors.nmea`); a fix needs a date (RMC or ZDA) to have
  a UTC time, so epochs before the first date are reported. Depth
  sentences (DBT, DPT) become ``Depth`` messages at the time of their
  epoch, with MTW's water temperature. Lines the framer drops are
  reported by line number and reason.

Messages are stamped ``t`` = UTC epoch seconds (the field clock).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from datetime import datetime, timezone

from oboat.messages import Depth, GpsFix

from .tables import Issue


def _gpx_time(text: str) -> float:
    s = text.strip()
    if s.endswith(("Z", "z")):
        s = s[:-1] + "+00:00"
    dt = datetime.fromisoformat(s)
    if dt.tzinfo is None:  # GPX times are UTC by the schema
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.timestamp()


def read_gpx(path: str, boat: str) -> tuple[list[GpsFix], list[Issue], dict[str, int]]:
    """Fixes of a GPX file, the points left out, and counts (points, waypoints)."""
    fixes: list[GpsFix] = []
    issues: list[Issue] = []
    counts = {"points": 0, "waypoints": 0}
    parser = ET.XMLPullParser(events=("start", "end"))
    line_of: dict[int, int] = {}
    with open(path, "rb") as fh:
        data = fh.read()
    # Line numbers: ElementTree's pull parser gives none, so feed line by line.
    try:
        for lineno, line in enumerate(data.splitlines(keepends=True), start=1):
            parser.feed(line)
            for ev, el in parser.read_events():
                tag = el.tag.rsplit("}", 1)[-1]
                if ev == "start":
                    line_of[id(el)] = lineno
                    continue
                if tag == "wpt":
                    counts["waypoints"] += 1
                elif tag in ("trkpt", "rtept"):
                    counts["points"] += 1
                    fix = _gpx_point(path, line_of.pop(id(el), lineno), el, boat, issues)
                    if fix is not None:
                        fixes.append(fix)
                    el.clear()
        parser.close()
    except ET.ParseError as exc:
        issues.append(Issue(path, exc.position[0], f"XML ends or breaks here: {exc}"))
    return fixes, issues, counts


def _gpx_point(path, lineno, el, boat, issues):
    try:
        lat, lon = float(el.get("lat", "nan")), float(el.get("lon", "nan"))
    except ValueError:
        issues.append(Issue(path, lineno, f"lat/lon {el.get('lat')!r}, {el.get('lon')!r} "
                            "are not numbers"))
        return None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        issues.append(Issue(path, lineno, f"position {lat}, {lon} out of range"))
        return None
    t = ele = None
    for child in el:
        tag = child.tag.rsplit("}", 1)[-1]
        if tag == "time" and child.text:
            try:
                t = _gpx_time(child.text)
            except ValueError:
                issues.append(Issue(path, lineno, f"time {child.text!r} is not ISO 8601"))
                return None
        elif tag == "ele" and child.text:
            try:
                ele = float(child.text)
            except ValueError:
                ele = None
    if t is None:
        issues.append(Issue(path, lineno, "track point without a time"))
        return None
    alt = ele if ele is not None and math.isfinite(ele) else None
    return GpsFix(boat=boat, t=t, lat_deg=lat, lon_deg=lon, fix_quality=1,
                  mode=3 if alt is not None else 2, alt_m=alt, utc_s=t)


def read_nmea(path: str, boat: str) -> tuple[list, list[Issue], dict[str, int]]:
    """Fixes and depths of an NMEA log, the lines left out, and counts."""
    from operators.sensors.nmea import Dbt, Dpt, FixMerger, Mtw, NmeaDecoder, epoch_to_fix

    dec = NmeaDecoder(keep_proprietary=False)
    merger = FixMerger()
    out: list = []
    issues: list[Issue] = []
    counts = {"sentences": 0, "fixes": 0, "depths": 0, "no_date": 0}
    last_t = None
    water_temp = None
    pending_depths: list[float] = []

    def take(epochs, lineno):
        nonlocal last_t
        for ep in epochs:
            if ep.utc_s is None:
                if ep.mode >= 2:
                    counts["no_date"] += 1
                    issues.append(Issue(path, lineno, "fix before any date (RMC/ZDA): no UTC time"))
                continue
            last_t = ep.utc_s
            fix = epoch_to_fix(ep, boat, ep.utc_s)
            if fix is not None:
                out.append(fix)
                counts["fixes"] += 1

    with open(path, "rb") as fh:
        lines = fh.read().splitlines()
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        before = dict(dec.dropped)
        recs = dec.feed(line + b"\r\n")
        for reason, n in dec.dropped.items():
            if n > before.get(reason, 0):
                issues.append(Issue(path, lineno, f"NMEA line dropped: {reason}"))
        for rec in recs:
            counts["sentences"] += 1
            take(merger.add(rec), lineno)
            if isinstance(rec, Mtw) and rec.temp_c is not None:
                water_temp = rec.temp_c
            elif isinstance(rec, (Dbt, Dpt)) and rec.depth_m is not None:
                pending_depths.append(rec.depth_m)
            if pending_depths and last_t is not None:
                for d in pending_depths:
                    out.append(Depth(boat=boat, t=last_t, depth_m=d, water_temp_c=water_temp))
                    counts["depths"] += 1
                pending_depths = []
    take(merger.flush(), len(lines))
    return out, issues, counts
