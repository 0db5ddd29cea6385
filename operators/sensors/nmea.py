"""NMEA 0183: framing, checksums, sentence parsers and the GPS fix merger.

Pure code: bytes in, msgspec Structs out. No serial, no zenoh.

- :class:`NmeaFramer` cuts an arbitrary byte stream into checksummed
  :class:`Sentence` objects and counts every line it drops, by reason.
- :func:`decode_sentence` turns a sentence into a typed record (``Gga``,
  ``Rmc``, ...) or ``None`` for types it does not know (normal traffic).
- :class:`NmeaDecoder` is framer + decoder with one set of counters.
- :class:`FixMerger` merges GGA/RMC/GLL/VTG/GSA/ZDA of one receiver epoch into
  an :class:`Epoch`, mirroring how gpsd builds its TPV reports (see
  docs/sensors.md), and :func:`epoch_to_fix` makes the ``GpsFix`` message.

Units: degrees, metres, seconds, m/s; ``tod_s`` is UTC seconds of the day,
``utc_s`` UTC epoch seconds.
"""

from __future__ import annotations

import datetime as _dt
import re
from typing import Optional, Union

import msgspec

from oboat.messages import GpsFix

#: Longest line kept, bytes (the nominal limit is 82; real receivers exceed it).
MAX_LINE_BYTES = 256

KNOT_MPS = 1852.0 / 3600.0
KMH_MPS = 1000.0 / 3600.0

DROP_REASONS = ("bad_checksum", "no_checksum", "too_long", "binary", "malformed", "junk")


class NmeaError(ValueError):
    """A sentence whose fields cannot be decoded (counted as ``malformed``)."""


class Sentence(msgspec.Struct, frozen=True):
    """One checksummed sentence.

    ``talker`` is the 2-letter talker (``"GP"``) or ``"P"`` for proprietary
    sentences, whose ``kind`` is then the rest of the address (``"GRME"``,
    ``"OFSH"``). ``fields`` are the comma-separated fields after the address.
    """

    talker: str
    kind: str
    fields: tuple[str, ...]

    @property
    def address(self) -> str:
        return self.talker + self.kind


def nmea_checksum(body: bytes) -> int:
    """XOR of every byte of ``body`` (the text strictly between ``$`` and ``*``)."""
    # Fold the bytes as one integer, halving its width each time: log2(n) big-integer
    # operations instead of a Python loop over every byte.
    x = int.from_bytes(body, "little")
    width = len(body)
    while width > 1:
        half = width // 2
        x = (x & ((1 << (8 * half)) - 1)) ^ (x >> (8 * half))
        width -= half
    return x


#: Bytes of a sentence's text (CR and LF end a line and never reach a line).
_PRINTABLE = bytes(range(32, 127))
#: Where a line ends or a sentence starts.
_DELIMITER = re.compile(rb"[\r\n$]")


def _is_printable(line: bytes) -> bool:
    return not line.translate(None, _PRINTABLE)


class NmeaFramer:
    """Cut a byte stream into checksummed sentences.

    Any chunking is accepted; CR, LF and CRLF all end a line, and a ``$``
    always starts a new sentence (a line cut short by lost bytes is dropped,
    not glued to the next). Lines longer than ``max_line_bytes`` are dropped.

    Attributes
    ----------
    dropped : dict[str, int]
        Lines dropped, by reason: ``bad_checksum``, ``no_checksum``,
        ``too_long``, ``binary`` (non-printable bytes), ``malformed`` (bad
        address), ``junk`` (bytes outside any sentence).
    accepted : int
        Sentences returned.
    """

    def __init__(self, max_line_bytes: int = MAX_LINE_BYTES):
        if max_line_bytes < 16:
            raise ValueError(f"max_line_bytes must be >= 16, got {max_line_bytes}")
        self.max_line_bytes = max_line_bytes
        self.dropped: dict[str, int] = {r: 0 for r in DROP_REASONS}
        self.accepted = 0
        self._buf = bytearray()
        self._overflow = False  # discarding the rest of an over-long line

    def feed(self, data: bytes) -> list[Sentence]:
        """Add bytes; return the sentences completed by them."""
        out: list[Sentence] = []
        start = 0
        # The text between delimiters goes to the line in one piece; only the
        # delimiters (CR, LF, '$') are looked at one by one.
        for m in _DELIMITER.finditer(data):
            at = m.start()
            if at > start:
                self._add(data, start, at)
            if data[at] == 36:  # '$' starts a sentence, whatever came before
                if self._buf or self._overflow:
                    self._end_line(out)
                self._buf.append(36)
            else:
                self._end_line(out)
            start = at + 1
        if start < len(data):
            self._add(data, start, len(data))
        return out

    def _add(self, data: bytes, start: int, end: int) -> None:
        if self._overflow:
            return
        if len(self._buf) + end - start > self.max_line_bytes:
            self.dropped["too_long"] += 1
            self._buf.clear()
            self._overflow = True
            return
        self._buf += data[start:end]

    def _end_line(self, out: list[Sentence]) -> None:
        if self._overflow:
            self._overflow = False
            self._buf.clear()
            return
        if not self._buf:
            return
        line = bytes(self._buf)
        self._buf.clear()
        s = self._frame(line)
        if s is not None:
            self.accepted += 1
            out.append(s)

    def _frame(self, line: bytes) -> Optional[Sentence]:
        if line[0] != 36:
            if line.strip():
                self.dropped["junk"] += 1
            return None
        if not _is_printable(line):
            self.dropped["binary"] += 1
            return None
        star = line.rfind(b"*")
        if star < 0 or len(line) - star - 1 < 2:
            self.dropped["no_checksum"] += 1
            return None
        tail = line[star + 1:].rstrip(b" ")
        try:
            want = int(tail, 16) if len(tail) == 2 else -1
        except ValueError:
            want = -1
        body = line[1:star]
        if want < 0:
            self.dropped["no_checksum"] += 1
            return None
        if nmea_checksum(body) != want:
            self.dropped["bad_checksum"] += 1
            return None
        parts = body.decode("ascii").split(",")
        address = parts[0]
        if not (2 <= len(address) <= 10 and address.isalnum() and address.upper() == address):
            self.dropped["malformed"] += 1
            return None
        if address[0] == "P":
            talker, kind = "P", address[1:]
        elif len(address) == 5:
            talker, kind = address[:2], address[2:]
        else:
            self.dropped["malformed"] += 1
            return None
        return Sentence(talker, kind, tuple(parts[1:]))


# ------------------------------------------------------------------ fields


def _f(fields: tuple[str, ...], i: int) -> str:
    return fields[i].strip() if i < len(fields) else ""


def parse_float(text: str) -> Optional[float]:
    """A number field; empty -> None; garbage raises :class:`NmeaError`."""
    if text == "":
        return None
    try:
        v = float(text)
    except ValueError:
        raise NmeaError(f"not a number: {text!r}") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise NmeaError(f"not a finite number: {text!r}")
    return v


def parse_int(text: str) -> Optional[int]:
    if text == "":
        return None
    if not text.isdigit():
        raise NmeaError(f"not an integer: {text!r}")
    return int(text)


def parse_tod(text: str) -> Optional[float]:
    """``hhmmss[.ss]`` UTC -> seconds of the day; empty -> None."""
    if text == "":
        return None
    if len(text) < 6 or not text[:6].isdigit():
        raise NmeaError(f"bad time: {text!r}")
    hh, mm = int(text[:2]), int(text[2:4])
    try:
        ss = float(text[4:])
    except ValueError:
        raise NmeaError(f"bad time: {text!r}") from None
    if hh > 23 or mm > 59 or not 0.0 <= ss < 61.0:
        raise NmeaError(f"time out of range: {text!r}")
    return hh * 3600.0 + mm * 60.0 + ss


def parse_date(text: str) -> Optional[int]:
    """RMC ``ddmmyy`` -> days since 1970-01-01; empty -> None.

    Two-digit years 80..99 are 19xx, the rest 20xx (GPS started in 1980).
    """
    if text == "":
        return None
    if len(text) != 6 or not text.isdigit():
        raise NmeaError(f"bad date: {text!r}")
    d, m, y = int(text[:2]), int(text[2:4]), int(text[4:])
    return _days(1900 + y if y >= 80 else 2000 + y, m, d)


def _days(year: int, month: int, day: int) -> int:
    try:
        return (_dt.date(year, month, day) - _dt.date(1970, 1, 1)).days
    except ValueError:
        raise NmeaError(f"bad date {year:04d}-{month:02d}-{day:02d}") from None


def parse_latlon(value: str, hemi: str, is_lat: bool) -> Optional[float]:
    """``ddmm.mmmm``/``dddmm.mmmm`` + hemisphere -> signed degrees; empty -> None."""
    if value == "":
        return None
    ok_hemi = ("N", "S") if is_lat else ("E", "W")
    if hemi not in ok_hemi:
        raise NmeaError(f"bad hemisphere {hemi!r}")
    dot = value.find(".")
    split = (dot if dot >= 0 else len(value)) - 2
    if split < 0 or (split > 0 and not value[:split].isdigit()):
        raise NmeaError(f"bad coordinate {value!r}")
    deg = int(value[:split]) if split > 0 else 0
    minutes = parse_float(value[split:])
    if minutes is None or not 0.0 <= minutes < 60.0:
        raise NmeaError(f"bad minutes in {value!r}")
    out = deg + minutes / 60.0
    if out > (90.0 if is_lat else 180.0):
        raise NmeaError(f"coordinate out of range {value!r}")
    return -out if hemi in ("S", "W") else out


def _signed(value: Optional[float], hemi: str, neg: str) -> Optional[float]:
    if value is None:
        return None
    return -value if hemi == neg else value


# ----------------------------------------------------------------- records


class Record(msgspec.Struct, frozen=True, kw_only=True):
    talker: str = ""


class Gga(Record, frozen=True):
    tod_s: Optional[float]
    lat_deg: Optional[float]
    lon_deg: Optional[float]
    quality: int
    sats: Optional[int]
    hdop: Optional[float]
    alt_m: Optional[float]
    geoid_sep_m: Optional[float]


class Rmc(Record, frozen=True):
    tod_s: Optional[float]
    valid: bool
    lat_deg: Optional[float]
    lon_deg: Optional[float]
    speed_mps: Optional[float]
    course_deg: Optional[float]
    day: Optional[int]  # days since 1970-01-01
    magvar_deg: Optional[float]  # + east
    faa_mode: str


class Gll(Record, frozen=True):
    lat_deg: Optional[float]
    lon_deg: Optional[float]
    tod_s: Optional[float]
    valid: bool
    faa_mode: str


class Vtg(Record, frozen=True):
    course_deg: Optional[float]
    course_mag_deg: Optional[float]
    speed_mps: Optional[float]
    faa_mode: str


class Gsa(Record, frozen=True):
    mode: Optional[int]  # 1 no fix, 2 2D, 3 3D
    pdop: Optional[float]
    hdop: Optional[float]
    vdop: Optional[float]


class Zda(Record, frozen=True):
    tod_s: Optional[float]
    day: Optional[int]  # days since 1970-01-01


class Hdt(Record, frozen=True):
    heading_deg: Optional[float]


class Hdm(Record, frozen=True):
    heading_deg: Optional[float]


class Hdg(Record, frozen=True):
    heading_deg: Optional[float]  # magnetic sensor heading
    deviation_deg: Optional[float]  # + east
    variation_deg: Optional[float]  # + east

    @property
    def true_heading_deg(self) -> Optional[float]:
        """Sensor heading + deviation + variation, when variation is known."""
        if self.heading_deg is None or self.variation_deg is None:
            return None
        return (self.heading_deg + (self.deviation_deg or 0.0) + self.variation_deg) % 360.0


class Rot(Record, frozen=True):
    rate_dpm: Optional[float]  # deg/min, + to starboard
    valid: bool


class Dbt(Record, frozen=True):
    depth_ft: Optional[float]
    depth_m: Optional[float]
    depth_fathom: Optional[float]


class Dpt(Record, frozen=True):
    depth_m: Optional[float]  # below transducer
    offset_m: Optional[float]
    max_range_m: Optional[float]


class Mtw(Record, frozen=True):
    temp_c: Optional[float]


AnyRecord = Union[Gga, Rmc, Gll, Vtg, Gsa, Zda, Hdt, Hdm, Hdg, Rot, Dbt, Dpt, Mtw]


def _valid(flag: str) -> bool:
    if flag not in ("A", "V", ""):
        raise NmeaError(f"bad status {flag!r}")
    return flag == "A"


def _gga(f, t):
    q = parse_int(_f(f, 5))
    return Gga(talker=t, tod_s=parse_tod(_f(f, 0)),
               lat_deg=parse_latlon(_f(f, 1), _f(f, 2), True),
               lon_deg=parse_latlon(_f(f, 3), _f(f, 4), False),
               quality=0 if q is None else q, sats=parse_int(_f(f, 6)),
               hdop=parse_float(_f(f, 7)), alt_m=parse_float(_f(f, 8)),
               geoid_sep_m=parse_float(_f(f, 10)))


def _rmc(f, t):
    kn = parse_float(_f(f, 6))
    return Rmc(talker=t, tod_s=parse_tod(_f(f, 0)), valid=_valid(_f(f, 1)),
               lat_deg=parse_latlon(_f(f, 2), _f(f, 3), True),
               lon_deg=parse_latlon(_f(f, 4), _f(f, 5), False),
               speed_mps=None if kn is None else kn * KNOT_MPS,
               course_deg=parse_float(_f(f, 7)), day=parse_date(_f(f, 8)),
               magvar_deg=_signed(parse_float(_f(f, 9)), _f(f, 10), "W"),
               faa_mode=_f(f, 11))


def _gll(f, t):
    return Gll(talker=t, lat_deg=parse_latlon(_f(f, 0), _f(f, 1), True),
               lon_deg=parse_latlon(_f(f, 2), _f(f, 3), False),
               tod_s=parse_tod(_f(f, 4)), valid=_valid(_f(f, 5)), faa_mode=_f(f, 6))


def _vtg(f, t):
    kn, kmh = parse_float(_f(f, 4)), parse_float(_f(f, 6))
    speed = kn * KNOT_MPS if kn is not None else (kmh * KMH_MPS if kmh is not None else None)
    # Very old receivers omit the unit letters: "VTG,track,mag,knots,kmh".
    if _f(f, 1) not in ("T", "") and len(f) <= 5:
        kn = parse_float(_f(f, 2))
        speed = None if kn is None else kn * KNOT_MPS
        return Vtg(talker=t, course_deg=parse_float(_f(f, 0)),
                   course_mag_deg=parse_float(_f(f, 1)), speed_mps=speed, faa_mode="")
    return Vtg(talker=t, course_deg=parse_float(_f(f, 0)),
               course_mag_deg=parse_float(_f(f, 2)), speed_mps=speed, faa_mode=_f(f, 8))


def _gsa(f, t):
    mode = parse_int(_f(f, 1))
    if mode is not None and mode not in (1, 2, 3):
        raise NmeaError(f"bad GSA mode {mode}")
    return Gsa(talker=t, mode=mode, pdop=parse_float(_f(f, 14)),
               hdop=parse_float(_f(f, 15)), vdop=parse_float(_f(f, 16)))


def _zda(f, t):
    d, m, y = parse_int(_f(f, 1)), parse_int(_f(f, 2)), parse_int(_f(f, 3))
    day = _days(y, m, d) if None not in (d, m, y) else None
    return Zda(talker=t, tod_s=parse_tod(_f(f, 0)), day=day)


def _hdg(f, t):
    return Hdg(talker=t, heading_deg=parse_float(_f(f, 0)),
               deviation_deg=_signed(parse_float(_f(f, 1)), _f(f, 2), "W"),
               variation_deg=_signed(parse_float(_f(f, 3)), _f(f, 4), "W"))


def _dpt(f, t):
    return Dpt(talker=t, depth_m=parse_float(_f(f, 0)), offset_m=parse_float(_f(f, 1)),
               max_range_m=parse_float(_f(f, 2)))


_PARSERS = {
    "GGA": _gga,
    "RMC": _rmc,
    "GLL": _gll,
    "VTG": _vtg,
    "GSA": _gsa,
    "ZDA": _zda,
    "HDT": lambda f, t: Hdt(talker=t, heading_deg=parse_float(_f(f, 0))),
    "HDM": lambda f, t: Hdm(talker=t, heading_deg=parse_float(_f(f, 0))),
    "HDG": _hdg,
    "ROT": lambda f, t: Rot(talker=t, rate_dpm=parse_float(_f(f, 0)), valid=_valid(_f(f, 1))),
    "DBT": lambda f, t: Dbt(talker=t, depth_ft=parse_float(_f(f, 0)),
                            depth_m=parse_float(_f(f, 2)), depth_fathom=parse_float(_f(f, 4))),
    "DPT": _dpt,
    "MTW": lambda f, t: Mtw(talker=t, temp_c=parse_float(_f(f, 0))),
}


def decode_sentence(s: Sentence) -> Optional[AnyRecord]:
    """Decode a standard sentence into its record; ``None`` for unknown types.

    Raises
    ------
    NmeaError
        When a known sentence has a field that cannot be decoded.
    """
    if s.talker == "P":
        return None
    parse = _PARSERS.get(s.kind)
    return None if parse is None else parse(s.fields, s.talker)


class NmeaDecoder:
    """Framer + decoder: bytes in, records out (proprietary sentences as
    :class:`Sentence` when ``keep_proprietary``).

    ``dropped`` counts framing drops and ``malformed`` fields; ``unknown``
    counts sentence types skipped (normal traffic, not an error).
    """

    def __init__(self, max_line_bytes: int = MAX_LINE_BYTES, keep_proprietary: bool = True):
        self.framer = NmeaFramer(max_line_bytes)
        self.keep_proprietary = keep_proprietary
        self.unknown = 0

    @property
    def dropped(self) -> dict[str, int]:
        return self.framer.dropped

    def feed(self, data: bytes) -> list[Union[AnyRecord, Sentence]]:
        out: list = []
        for s in self.framer.feed(data):
            try:
                rec = decode_sentence(s)
            except NmeaError:
                self.framer.dropped["malformed"] += 1
                continue
            if rec is not None:
                out.append(rec)
            elif s.talker == "P" and self.keep_proprietary:
                out.append(s)
            else:
                self.unknown += 1
        return out


# -------------------------------------------------------------- fix merger


class Epoch(msgspec.Struct, kw_only=True):
    """Everything one receiver epoch said about the fix.

    ``mode`` follows gpsd (1 no fix, 2 2D, 3 3D); ``lat_deg``/``lon_deg`` are
    None without a fix; ``utc_s`` is None until a date is known (RMC/ZDA).
    """

    tod_s: Optional[float] = None
    utc_s: Optional[float] = None
    mode: int = 0
    fix_quality: Optional[int] = None
    lat_deg: Optional[float] = None
    lon_deg: Optional[float] = None
    hdop: Optional[float] = None
    sats: Optional[int] = None
    speed_mps: Optional[float] = None
    course_deg: Optional[float] = None
    alt_m: Optional[float] = None
    faa_mode: str = ""
    kinds: list[str] = []


_FIX_KINDS = (Gga, Rmc, Gll, Vtg, Gsa, Zda)


class FixMerger:
    """Merge the GGA/RMC/GLL/VTG/GSA/ZDA of one epoch into an :class:`Epoch`.

    An epoch is the run of sentences sharing one UTC time of day (sentences
    without a time, VTG and GSA, join the current epoch). It is emitted as
    soon as the sentence type that ended the previous epoch arrives (the
    learned cycle ender, as gpsd does), or else when the time changes, or on
    :meth:`flush`. Mode is gpsd's: GGA quality 0 -> 1, with altitude 3 else
    2; GSA's mode field; a valid RMC/GLL keeps the previous epoch's 2D/3D
    mode, else 2; an invalid RMC/GLL -> 1. The date comes from the latest
    valid RMC or ZDA and rolls over at midnight.
    """

    def __init__(self):
        self._cur: Optional[Epoch] = None
        self._emitted = False
        self._ender: Optional[str] = None
        self._last_kind: Optional[str] = None
        self._prev_mode = 0
        self._day: Optional[int] = None
        self._day_tod_s = 0.0

    def add(self, rec) -> list[Epoch]:
        """Merge one record; return the epochs it completed (0, 1 or 2)."""
        if not isinstance(rec, _FIX_KINDS):
            return []
        out: list[Epoch] = []
        tod = getattr(rec, "tod_s", None)
        cur = self._cur
        if cur is not None and tod is not None and cur.tod_s is not None and tod != cur.tod_s:
            self._close(out)
            cur = None
        if cur is None:
            cur = self._cur = Epoch()
            self._emitted = False
        if tod is not None and cur.tod_s is None:
            cur.tod_s = tod
        kind = type(rec).__name__.upper()
        self._merge(cur, rec)
        cur.kinds.append(kind)
        self._last_kind = kind
        if not self._emitted and kind == self._ender:
            out.append(self._finish(cur))
            self._emitted = True
        return out

    def flush(self) -> list[Epoch]:
        """Close the current epoch (end of stream)."""
        out: list[Epoch] = []
        if self._cur is not None:
            self._close(out)
        return out

    # ----------------------------------------------------------- internals
    def _close(self, out: list[Epoch]) -> None:
        cur = self._cur
        assert cur is not None
        if not self._emitted:
            out.append(self._finish(cur))
        self._ender = self._last_kind
        self._prev_mode = cur.mode
        self._cur = None

    def _finish(self, cur: Epoch) -> Epoch:
        day = self._day
        if cur.mode >= 2 and day is not None and cur.tod_s is not None:
            # A stored date followed by a much earlier time of day: midnight passed.
            if cur.tod_s < self._day_tod_s - 43200.0:
                day += 1
            cur.utc_s = day * 86400.0 + cur.tod_s
        return msgspec.structs.replace(cur, kinds=list(cur.kinds))

    def _set_mode_from_status(self, cur: Epoch, valid: bool) -> None:
        if not valid:
            cur.mode = 1
        elif cur.mode < 2:
            cur.mode = self._prev_mode if self._prev_mode >= 2 else 2

    def _set_pos(self, cur: Epoch, lat, lon) -> None:
        if lat is not None and lon is not None:
            cur.lat_deg, cur.lon_deg = lat, lon

    def _learn_day(self, day: Optional[int], tod: Optional[float]) -> None:
        if day is not None:
            self._day = day
            self._day_tod_s = tod if tod is not None else 0.0

    def _merge(self, cur: Epoch, rec) -> None:
        if isinstance(rec, Gga):
            cur.fix_quality = rec.quality
            if rec.quality == 0:
                cur.mode = 1
            else:
                cur.mode = 3 if rec.alt_m is not None else 2
                self._set_pos(cur, rec.lat_deg, rec.lon_deg)
                cur.alt_m = rec.alt_m
            cur.sats = rec.sats
            if rec.hdop is not None:
                cur.hdop = rec.hdop
        elif isinstance(rec, Rmc):
            self._set_mode_from_status(cur, rec.valid)
            if rec.valid:
                self._set_pos(cur, rec.lat_deg, rec.lon_deg)
                self._learn_day(rec.day, rec.tod_s)
                cur.speed_mps = rec.speed_mps
                cur.course_deg = rec.course_deg
                cur.faa_mode = rec.faa_mode or cur.faa_mode
        elif isinstance(rec, Gll):
            self._set_mode_from_status(cur, rec.valid)
            if rec.valid:
                self._set_pos(cur, rec.lat_deg, rec.lon_deg)
                cur.faa_mode = rec.faa_mode or cur.faa_mode
        elif isinstance(rec, Vtg):
            if rec.speed_mps is not None:
                cur.speed_mps = rec.speed_mps
            if rec.course_deg is not None:
                cur.course_deg = rec.course_deg
        elif isinstance(rec, Gsa):
            if rec.mode is not None:
                cur.mode = rec.mode
            if rec.hdop is not None:
                cur.hdop = rec.hdop
        elif isinstance(rec, Zda):
            self._learn_day(rec.day, rec.tod_s)


def epoch_to_fix(epoch: Epoch, boat: str, t: float) -> Optional[GpsFix]:
    """The ``GpsFix`` message of an epoch, or None when it has no position."""
    if epoch.mode < 2 or epoch.lat_deg is None or epoch.lon_deg is None:
        return None
    quality = epoch.fix_quality
    if not quality:
        quality = 2 if epoch.faa_mode == "D" else 1
    return GpsFix(boat=boat, t=t, lat_deg=epoch.lat_deg, lon_deg=epoch.lon_deg,
                  fix_quality=quality, mode=epoch.mode, hdop=epoch.hdop, sats=epoch.sats,
                  speed_mps=epoch.speed_mps, course_deg=epoch.course_deg, alt_m=epoch.alt_m,
                  utc_s=epoch.utc_s)
