"""Timestamps of survey files -> UTC epoch seconds.

Accepted: epoch seconds (a number), ISO 8601 (``2021-06-01T10:20:30.5Z``,
with or without an offset), and day/month/year forms with a time of day
(``06/01/2021 10:20:30``, ``01.06.2021 10:20``), with fractions of a second.
A format read from a header (``Date (MM/DD/YYYY)``) or given (``--time-format``)
is used as is; otherwise the first candidate format that reads every one of
the first values is chosen, and when both month-first and day-first read
them all the choice is reported as ambiguous (month-first, as KorEXO and
US instruments write; give ``--time-format`` to settle it).

Time zones: a timestamp with an offset keeps it; a naive one is in the zone
given (``--tz Europe/Oslo`` or ``--tz +02:00``, daylight saving included) and
in UTC when none is given, which the import reports.
"""

from __future__ import annotations

import math
import re
from datetime import datetime, timedelta, timezone, tzinfo
from typing import Optional, Sequence

import numpy as np

_CANDIDATES = (
    "%m/%d/%Y %H:%M:%S", "%d/%m/%Y %H:%M:%S", "%m/%d/%Y %H:%M", "%d/%m/%Y %H:%M",
    "%d.%m.%Y %H:%M:%S", "%d.%m.%Y %H:%M", "%Y/%m/%d %H:%M:%S", "%Y/%m/%d %H:%M",
    "%m/%d/%y %H:%M:%S", "%d/%m/%y %H:%M:%S", "%m/%d/%Y", "%d/%m/%Y", "%d.%m.%Y", "%Y/%m/%d",
)


def parse_zone(text: Optional[str]) -> Optional[tzinfo]:
    """A zone from ``"UTC"``, ``"+02:00"``/``"-0530"`` or an IANA name; None for ``None``/``""``."""
    if not text:
        return None
    m = re.fullmatch(r"([+-])(\d{2}):?(\d{2})", text.strip())
    if m:
        sign = 1 if m.group(1) == "+" else -1
        return timezone(sign * timedelta(hours=int(m.group(2)), minutes=int(m.group(3))))
    if text.strip().upper() in ("UTC", "Z", "GMT"):
        return timezone.utc
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    try:
        return ZoneInfo(text.strip())
    except (ZoneInfoNotFoundError, ValueError) as exc:
        raise ValueError(f"unknown time zone {text!r}: {exc}") from None


def _with_fraction(fmt: str) -> str:
    return fmt.replace("%S", "%S.%f") if "%S" in fmt else fmt


class TimeParser:
    """Text -> UTC epoch seconds with one format chosen for a whole column.

    Parameters
    ----------
    samples : the first values of the column (to choose the format).
    fmt : a strptime format to use as is, or ``""`` to choose.
    zone : the zone of naive timestamps (None: UTC).

    Attributes
    ----------
    kind : "epoch" | "iso" | the strptime format chosen
    ambiguous : True when month-first and day-first both read the samples.
    naive : True once a timestamp without an offset was read.
    """

    def __init__(self, samples: Sequence[str], fmt: str = "", zone: Optional[tzinfo] = None):
        self.zone = zone
        self.ambiguous = False
        self.naive = False
        vals = [s.strip() for s in samples if s and s.strip()]
        if fmt:
            self.kind = fmt
        else:
            self.kind = self._choose(vals)
        self._fmts = (self.kind, _with_fraction(self.kind)) if self.kind not in ("epoch", "iso") \
            else ()
        self._regex = _compile(self.kind) if self._fmts else None
        # "<date> %H:%M:%S": the date parsed once per day, the time of day by hand.
        head, sep, tail = self.kind.partition(" ")
        self._split = bool(self._fmts) and sep == " " and tail in ("%H:%M:%S", "%H:%M")
        self._date_fmts = (head,)
        self._days: dict[str, int] = {}
        self._offsets: dict[tuple[int, int], float] = {}

    def _choose(self, vals: list[str]) -> str:
        """The form that reads the most samples (bad rows among them are reported later)."""
        reads = {"epoch": sum(_is_number(v) for v in vals),
                 "iso": sum(_iso(v) is not None for v in vals)}
        for f in _CANDIDATES:
            reads[f] = sum(_strptime(v, (f, _with_fraction(f))) is not None for v in vals)
        best = max(reads, key=reads.get)  # the first of equals: epoch, iso, then _CANDIDATES
        if reads[best] == 0:
            raise ValueError(f"no known time format reads {vals[:3]!r}; give --time-format")
        swapped = best.replace("%m/%d", "%d/%m") if "%m/%d" in best else \
            best.replace("%d/%m", "%m/%d")
        self.ambiguous = swapped != best and reads.get(swapped) == reads[best]
        return best

    def _split_time(self, s: str) -> Optional[float]:
        """Epoch s of ``"<date> HH:MM[:SS[.f]]"``, or None to take the general path."""
        date, _, tod = s.partition(" ")
        day = self._days.get(date)
        if day is None:
            dt = _strptime(date, self._date_fmts)
            if dt is None:
                return None
            day = self._days[date] = dt.toordinal() - _EPOCH_ORDINAL
        secs = _split_time_of_day(tod.strip())
        if secs is None:
            return None
        self.naive = True
        return day * 86400.0 + secs - self._offset(day, int(secs // 3600))

    def parse_many(self, texts: Sequence[str]) -> tuple[np.ndarray, list[tuple[int, str]]]:
        """Epoch s of many texts (NaN where one fails) and ``(index, reason)`` of each failure.

        The same values and reasons as calling the parser on each text; the
        common "<date> HH:MM:SS" form is read with numpy (dates once per day,
        offsets once per local hour), any other text one by one.
        """
        n = len(texts)
        out = np.full(n, np.nan)
        todo = range(n)
        if self._split and n:
            todo = self._split_many(texts, out)
        errors = []
        for i in todo:
            try:
                out[i] = self(texts[i])
            except ValueError as exc:
                errors.append((i, str(exc)))
        return out, errors

    def _split_many(self, texts: Sequence[str], out: np.ndarray) -> list[int]:
        """Fill ``out`` where a text is "<date> HH:MM:SS" with a known date; the other indexes."""
        parts = [s.strip().partition(" ") for s in texts]
        tods = [p[2].strip() for p in parts]
        dates = [p[0] for p in parts]
        day_of = {}  # each date text once: its day, or -1 when it is no date
        for date in dict.fromkeys(dates):
            day = self._days.get(date)
            if day is None:
                dt = _strptime(date, self._date_fmts)
                if dt is not None:
                    day = self._days[date] = dt.toordinal() - _EPOCH_ORDINAL
            day_of[date] = -1 if day is None else day
        days = np.fromiter(map(day_of.__getitem__, dates), np.int64, len(dates))
        # Fixed-width "HH:MM:SS" as bytes -> digits; anything else goes one by one.
        fixed = np.array([len(t) == 8 and t.isascii() for t in tods], bool)
        some = tods if fixed.all() else [t for t, f in zip(tods, fixed.tolist()) if f]
        raw = np.frombuffer("".join(some).encode("ascii"),
                            np.uint8).reshape(-1, 8).astype(np.int64) - ord("0")
        idx = np.flatnonzero(fixed)
        digits = raw[:, [0, 1, 3, 4, 6, 7]]
        colons = (raw[:, 2] == ord(":") - ord("0")) & (raw[:, 5] == ord(":") - ord("0"))
        h = digits[:, 0] * 10 + digits[:, 1]
        mi = digits[:, 2] * 10 + digits[:, 3]
        sec = digits[:, 4] * 10 + digits[:, 5]
        good = colons & np.all((digits >= 0) & (digits <= 9), axis=1) & (h <= 23) & (mi <= 59) \
            & (sec < 61) \
            & (days[idx] >= 0)
        idx, h, secs = idx[good], h[good], (h * 3600 + mi * 60 + sec)[good].astype(float)
        if idx.size:
            self.naive = True
            day = days[idx]
            keys, inv = np.unique(day * 24 + h, return_inverse=True)
            offs = np.array([self._offset(int(k // 24), int(k % 24)) for k in keys])
            out[idx] = day * 86400.0 + secs - offs[inv.reshape(-1)]
        done = np.zeros(len(texts), bool)
        done[idx] = True
        return np.flatnonzero(~done).tolist()

    def _offset(self, day: int, hour: int) -> float:
        """The zone's offset (s) at a local hour of a day (daylight saving changes on the hour)."""
        off = self._offsets.get((day, hour))
        if off is None:
            local = datetime.fromordinal(day + _EPOCH_ORDINAL).replace(hour=hour)
            zone = self.zone or timezone.utc
            off = local.replace(tzinfo=zone).utcoffset().total_seconds()
            self._offsets[(day, hour)] = off
        return off

    def __call__(self, text: str) -> float:
        """UTC epoch seconds; ValueError with the text when it does not parse."""
        s = text.strip()
        if self.kind == "epoch":
            v = float(s)
            if not math.isfinite(v):
                raise ValueError(f"time is not finite: {text!r}")
            return v
        if self._split:
            t = self._split_time(s)
            if t is not None:
                return t
        if self.kind == "iso":
            dt = _iso(s)
        else:
            dt = _fast(self._regex, s) if self._regex is not None else None
            if dt is None:
                dt = _strptime(s, self._fmts)
        if dt is None:
            raise ValueError(f"time {text!r} does not match {self.kind}")
        if dt.tzinfo is None:
            self.naive = True
            dt = dt.replace(tzinfo=self.zone or timezone.utc)
        return dt.timestamp()


_DIRECTIVES = {"%Y": r"(?P<Y>\d{4})", "%y": r"(?P<y>\d{2})", "%m": r"(?P<m>\d{1,2})",
               "%d": r"(?P<d>\d{1,2})", "%H": r"(?P<H>\d{1,2})", "%M": r"(?P<M>\d{1,2})",
               "%S": r"(?P<S>\d{1,2})(?:\.(?P<f>\d{1,6}))?"}


def _compile(fmt: str):
    """A regex for a format of the directives above only (strptime's speed is the
    import's bottleneck), or None to leave it to strptime."""
    parts = re.split(r"(%.)", fmt)
    out = []
    for p in parts:
        if p.startswith("%"):
            if p not in _DIRECTIVES:
                return None
            out.append(_DIRECTIVES[p])
        else:
            out.append(re.escape(p))
    return re.compile("".join(out) + r"$")


def _fast(regex, s: str) -> Optional[datetime]:
    m = regex.match(s)
    if m is None:
        return None
    g = m.groupdict()
    if g.get("Y"):
        year = int(g["Y"])
    else:  # strptime's %y: 69-99 are the 1900s, 00-68 the 2000s
        yy = int(g.get("y") or 0)
        year = 1900 + yy if yy >= 69 else 2000 + yy
    frac = g.get("f")
    try:
        return datetime(year, int(g.get("m") or 1), int(g.get("d") or 1), int(g.get("H") or 0),
                        int(g.get("M") or 0), int(g.get("S") or 0),
                        int(frac.ljust(6, "0")) if frac else 0)
    except ValueError:  # month 13, day 32: not this format
        return None


_EPOCH_ORDINAL = datetime(1970, 1, 1).toordinal()


_TOD = re.compile(r"(\d{1,2}):(\d{1,2})(?::(\d{1,2}(?:\.\d*)?))?$")


def _split_time_of_day(text: str) -> Optional[float]:
    m = _TOD.match(text)
    if m is None:
        return None
    h, mi, sec = int(m.group(1)), int(m.group(2)), float(m.group(3) or 0.0)
    if h > 23 or mi > 59 or sec >= 61:
        return None
    return h * 3600 + mi * 60 + sec


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _iso(s: str) -> Optional[datetime]:
    if len(s) < 10 or s[4] != "-":
        return None
    try:
        return datetime.fromisoformat(s)
    except ValueError:
        return None


def _strptime(s: str, fmts: Sequence[str]) -> Optional[datetime]:
    for f in fmts:
        try:
            return datetime.strptime(s, f)
        except ValueError:
            continue
    return None


def spread_repeats(t_s: list[float], step_s: float) -> int:
    """Spread runs of equal times evenly over ``step_s`` (in place); returns rows moved.

    A logger that stamps whole seconds but writes several rows a second
    gives runs of one time: row ``k`` of a run of ``n`` gets ``+ k * step_s / n``.
    """
    moved = 0
    i = 0
    n = len(t_s)
    while i < n:
        j = i + 1
        while j < n and t_s[j] == t_s[i]:
            j += 1
        run = j - i
        if run > 1:
            for k in range(1, run):
                t_s[i + k] = t_s[i] + k * step_s / run
            moved += run - 1
        i = j
    return moved


