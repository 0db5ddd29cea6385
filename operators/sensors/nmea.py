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
import math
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
    encapsulated: bool = False  # '!' sentence (AIS VDM/VDO): six-bit payload, not decoded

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
_DELIMITER = re.compile(rb"[\r\n$!]")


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
            if data[at] in (36, 33):  # '$' or '!' starts a sentence, whatever came before
                if self._buf or self._overflow:
                    self._end_line(out)
                self._buf.append(data[at])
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
        if line[0] not in (36, 33):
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
        if address[0] == "P" and line[0] == 36:
            talker, kind = "P", address[1:]
        elif len(address) == 5:
            talker, kind = address[:2], address[2:]
        else:
            self.dropped["malformed"] += 1
            return None
        return Sentence(talker, kind, tuple(parts[1:]), encapsulated=line[0] == 33)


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


def format_latlon(value_deg: Optional[float], is_lat: bool) -> tuple[str, str]:
    """Signed degrees -> (``ddmm.mmmmmmm`` or ``dddmm.mmmmmmm``, hemisphere);
    None -> ``("", "")``. The inverse of :func:`parse_latlon`."""
    if value_deg is None:
        return "", ""
    a = abs(value_deg)
    deg = int(a)
    minutes = round((a - deg) * 60.0, 7)
    if minutes >= 60.0:  # rounding carried into the next degree
        deg, minutes = deg + 1, 0.0
    positive, negative = ("N", "S") if is_lat else ("E", "W")
    width = 2 if is_lat else 3
    return f"{deg:0{width}d}{minutes:010.7f}", positive if value_deg >= 0 else negative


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
    nav_status: str = ""  # NMEA 4.1 navigational status (S safe, C caution, U unsafe, V not given)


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


class Gns(Record, frozen=True):
    """GNSS fix data: ``modes`` has one FAA mode letter per constellation
    (GPS, GLONASS, Galileo, BeiDou, QZSS, NavIC)."""

    tod_s: Optional[float]
    lat_deg: Optional[float]
    lon_deg: Optional[float]
    modes: str
    sats: Optional[int]
    hdop: Optional[float]
    alt_m: Optional[float]
    geoid_sep_m: Optional[float]
    nav_status: str = ""


class Gst(Record, frozen=True):
    """Pseudorange noise statistics: 1-sigma errors of the fix of ``tod_s`` (m)."""

    tod_s: Optional[float]
    rms_m: Optional[float]
    lat_err_m: Optional[float]
    lon_err_m: Optional[float]
    alt_err_m: Optional[float]


class Pgrme(Record, frozen=True):
    """Garmin's estimated position errors (m): horizontal, vertical, spherical."""

    hpe_m: Optional[float]
    vpe_m: Optional[float]
    epe_m: Optional[float]


class Ths(Record, frozen=True):
    """True heading with its mode (A autonomous, E estimated, M manual, S simulator, V invalid)."""

    heading_deg: Optional[float]
    mode: str


class Pashr(Record, frozen=True):
    """Attitude from an INS ($PASHR): heading (true when ``true``), roll and pitch (deg)."""

    tod_s: Optional[float]
    heading_deg: Optional[float]
    true: bool
    roll_deg: Optional[float]
    pitch_deg: Optional[float]


class Vhw(Record, frozen=True):
    """Water speed and heading: ``speed_mps`` is speed through the water."""

    heading_true_deg: Optional[float]
    heading_mag_deg: Optional[float]
    speed_mps: Optional[float]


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


AnyRecord = Union[Gga, Rmc, Gll, Vtg, Gsa, Gns, Gst, Pgrme, Zda, Hdt, Hdm, Hdg, Ths, Pashr, Vhw,
                  Rot, Dbt, Dpt, Mtw]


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
               faa_mode=_f(f, 11), nav_status=_f(f, 12))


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


def _gns(f, t):
    modes = _f(f, 5)
    if not modes.isalpha() and modes != "":
        raise NmeaError(f"bad GNS mode {modes!r}")
    return Gns(talker=t, tod_s=parse_tod(_f(f, 0)),
               lat_deg=parse_latlon(_f(f, 1), _f(f, 2), True),
               lon_deg=parse_latlon(_f(f, 3), _f(f, 4), False),
               modes=modes, sats=parse_int(_f(f, 6)), hdop=parse_float(_f(f, 7)),
               alt_m=parse_float(_f(f, 8)), geoid_sep_m=parse_float(_f(f, 9)),
               nav_status=_f(f, 12))


def _gst(f, t):
    return Gst(talker=t, tod_s=parse_tod(_f(f, 0)), rms_m=parse_float(_f(f, 1)),
               lat_err_m=parse_float(_f(f, 5)), lon_err_m=parse_float(_f(f, 6)),
               alt_err_m=parse_float(_f(f, 7)))


def _vhw(f, t):
    kn, kmh = parse_float(_f(f, 4)), parse_float(_f(f, 6))
    speed = kn * KNOT_MPS if kn is not None else (kmh * KMH_MPS if kmh is not None else None)
    return Vhw(talker=t, heading_true_deg=parse_float(_f(f, 0)),
               heading_mag_deg=parse_float(_f(f, 2)), speed_mps=speed)


def _pashr(f, t):
    if _f(f, 2) not in ("T", ""):
        raise NmeaError(f"bad PASHR heading flag {_f(f, 2)!r}")
    return Pashr(talker=t, tod_s=parse_tod(_f(f, 0)), heading_deg=parse_float(_f(f, 1)),
                 true=_f(f, 2) == "T", roll_deg=parse_float(_f(f, 3)),
                 pitch_deg=parse_float(_f(f, 4)))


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
    "GNS": _gns,
    "GST": _gst,
    "VHW": _vhw,
    "THS": lambda f, t: Ths(talker=t, heading_deg=parse_float(_f(f, 0)), mode=_f(f, 1)),
    "HDT": lambda f, t: Hdt(talker=t, heading_deg=parse_float(_f(f, 0))),
    "HDM": lambda f, t: Hdm(talker=t, heading_deg=parse_float(_f(f, 0))),
    "HDG": _hdg,
    "ROT": lambda f, t: Rot(talker=t, rate_dpm=parse_float(_f(f, 0)), valid=_valid(_f(f, 1))),
    "DBT": lambda f, t: Dbt(talker=t, depth_ft=parse_float(_f(f, 0)),
                            depth_m=parse_float(_f(f, 2)), depth_fathom=parse_float(_f(f, 4))),
    "DPT": _dpt,
    "MTW": lambda f, t: Mtw(talker=t, temp_c=parse_float(_f(f, 0))),
}


#: Third-party proprietary sentences decoded here (Oboat's own are in proprietary.py).
_PROPRIETARY_PARSERS = {
    "GRME": lambda f, t: Pgrme(talker=t, hpe_m=parse_float(_f(f, 0)), vpe_m=parse_float(_f(f, 2)),
                               epe_m=parse_float(_f(f, 4))),
    "ASHR": _pashr,
}


def decode_sentence(s: Sentence) -> Optional[AnyRecord]:
    """Decode a standard sentence into its record; ``None`` for unknown types.

    Raises
    ------
    NmeaError
        When a known sentence has a field that cannot be decoded.
    """
    if s.encapsulated:
        return None
    parse = (_PROPRIETARY_PARSERS if s.talker == "P" else _PARSERS).get(s.kind)
    return None if parse is None else parse(s.fields, s.talker)


class NmeaDecoder:
    """Framer + decoder: bytes in, records out (proprietary sentences as
    :class:`Sentence` when ``keep_proprietary``).

    ``dropped`` counts framing drops and ``malformed`` fields; ``unknown``
    counts sentence types skipped (normal traffic, not an error); ``ais``
    counts AIS sentences (``!AIVDM``/``!AIVDO``, passed over: a boat's AIS
    traffic, not its own fix); ``sentences`` counts accepted sentences by
    address.
    """

    def __init__(self, max_line_bytes: int = MAX_LINE_BYTES, keep_proprietary: bool = True):
        self.framer = NmeaFramer(max_line_bytes)
        self.keep_proprietary = keep_proprietary
        self.unknown = 0
        self.ais = 0
        self.sentences: dict[str, int] = {}

    @property
    def dropped(self) -> dict[str, int]:
        return self.framer.dropped

    def feed(self, data: bytes) -> list[Union[AnyRecord, Sentence]]:
        out: list = []
        for s in self.framer.feed(data):
            address = ("!" if s.encapsulated else "") + s.address
            self.sentences[address] = self.sentences.get(address, 0) + 1
            if s.encapsulated:
                if s.kind in ("VDM", "VDO"):
                    self.ais += 1
                else:
                    self.unknown += 1
                continue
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

#: GGA quality: 1..5 fix, 6 dead reckoning, 7 manual input and 8 simulator
#: (> 5 but 6: never navigable, as an unknown quality); 0 no fix.
_GGA_DEAD_RECKONING = 6
#: FAA mode letter -> GGA-like quality (NMEA 2.3+: A autonomous, D differential,
#: P precise, R RTK fixed, F RTK float, E estimated, M manual, S simulator).
_FAA_QUALITY = {"A": 1, "D": 2, "P": 3, "R": 4, "F": 5, "E": 6, "M": 7, "S": 8}
#: HDOP values outside this range are receivers' "unknown" (99.0, 99.99, 0).
HDOP_RANGE = (0.01, 89.99)
#: Which position wins when the sentences of one time disagree (lower first).
POSITION_PRIORITY = {"Gga": 0, "Gns": 1, "Rmc": 2, "Gll": 3}


class Epoch(msgspec.Struct, kw_only=True):
    """Everything one receiver epoch said about the fix.

    ``mode`` follows gpsd (1 no fix, 2 2D, 3 3D); ``lat_deg``/``lon_deg`` are
    None without a fix; ``utc_s`` is None until a date is known (RMC/ZDA).
    ``navigable`` is False for simulator or manual-input fixes and for an
    unknown GGA quality; ``dead_reckoning`` flags estimated fixes; ``herr_m``
    is the receiver's horizontal error estimate (GST, PGRME); ``conflict_m``
    is the spread of the positions sent for this time (m, 0 when one).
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
    navigable: bool = False
    dead_reckoning: bool = False
    herr_m: Optional[float] = None
    conflict_m: float = 0.0


_FIX_KINDS = (Gga, Rmc, Gll, Vtg, Gsa, Gns, Gst, Pgrme, Zda)


def valid_hdop(hdop: Optional[float]) -> Optional[float]:
    """HDOP, or None when outside :data:`HDOP_RANGE` (the receivers' "unknown")."""
    if hdop is None or not HDOP_RANGE[0] <= hdop <= HDOP_RANGE[1]:
        return None
    return hdop


def _spread_m(points: list[tuple[float, float]]) -> float:
    """Largest distance (m, equirectangular) between any two of ``points`` (lat, lon deg)."""
    out = 0.0
    for i, (la1, lo1) in enumerate(points):
        for la2, lo2 in points[i + 1:]:
            k = math.cos(math.radians((la1 + la2) / 2.0))
            d_lon = (lo2 - lo1 + 180.0) % 360.0 - 180.0
            out = max(out, 111_320.0 * math.hypot(la2 - la1, d_lon * k))
    return out


class _Evidence:
    """What the sentences of one epoch say, gathered before they decide together."""

    def __init__(self):
        self.says_fix = False      # a sentence positively reports a fix
        self.says_no_fix = False   # a status field says invalid / no fix
        self.gga_quality: Optional[int] = None    # the first GGA's, when it had one
        self.letter_quality: Optional[int] = None  # from the first FAA mode letter
        self.dead_reckoning = False
        self.not_navigable = False
        self.positions: list[tuple[int, float, float]] = []  # (priority, lat, lon)
        self.alt_m: Optional[float] = None
        self.gsa_mode: Optional[int] = None
        self.sats: Optional[int] = None
        self.gns_sats: Optional[int] = None

    def quality_says(self, q: int) -> None:
        if q == _GGA_DEAD_RECKONING:
            self.dead_reckoning = True
        elif q > 5:
            self.not_navigable = True  # manual, simulator or an unknown quality

    def mode_letter(self, letter: str) -> bool:
        """An FAA mode letter; False when it says "not valid"."""
        if letter == "N":
            return False
        if letter in _FAA_QUALITY:
            q = _FAA_QUALITY[letter]
            self.quality_says(q)
            if self.letter_quality is None:
                self.letter_quality = q
        return True

    @property
    def quality(self) -> int:
        for q in (self.gga_quality, self.letter_quality):
            if q is not None:
                return q
        return 1


def judge_epoch(recs: list, prev_mode: int, conflict_m: float = 1.0) -> Epoch:
    """Decide the fix of one epoch from all of its sentences together.

    Rules (docs/sensors.md "Fix rules"): a fix needs one sentence reporting
    it (GGA quality 1-8 with 3+ satellites or no count, RMC/GLL status A
    with a mode letter other than N, GNS with a constellation not N, GSA
    mode 2/3) and no status saying the contrary (GGA quality 0, RMC/GLL V
    or mode N, GNS all N, GSA mode 1 on every GSA). A GGA with fewer than 3
    satellites is a fix only when another sentence of the epoch reports one.
    Quality/mode 6 / E flags dead reckoning; 7 / M (manual), 8 / S
    (simulator) and unknown qualities are never navigable. Mode 3 when a
    GSA says 3, or an altitude came with 4+ satellites (or no count); else 2;
    an epoch with neither GSA nor altitude-bearing sentence keeps the
    previous epoch's 2D/3D. Position: from the sentence first in
    :data:`POSITION_PRIORITY` (GGA, GNS, RMC, GLL), the earliest of its kind.
    """
    ev = _Evidence()
    e = Epoch()
    herr = None
    gsa_modes: list[int] = []
    for rec in recs:
        kind = type(rec).__name__
        e.kinds.append(kind.upper())
        if e.tod_s is None and getattr(rec, "tod_s", None) is not None and kind != "Gst":
            e.tod_s = rec.tod_s
        if isinstance(rec, Gga):
            if rec.quality == 0:
                ev.says_no_fix = True
                continue
            ev.quality_says(rec.quality)
            if ev.gga_quality is None:
                ev.gga_quality = rec.quality
            if rec.sats is not None:
                ev.sats = rec.sats if ev.sats is None else max(ev.sats, rec.sats)
            if rec.sats is None or rec.sats >= 3:
                ev.says_fix = True  # with fewer, a fix only when another sentence reports one
            if rec.lat_deg is not None and rec.lon_deg is not None:
                ev.positions.append((POSITION_PRIORITY["Gga"], rec.lat_deg, rec.lon_deg))
            if rec.alt_m is not None and ev.alt_m is None:
                ev.alt_m = rec.alt_m
            e.hdop = valid_hdop(rec.hdop) or e.hdop
        elif isinstance(rec, Gns):
            letters = [c for c in rec.modes if c != "N"]
            if not letters:
                ev.says_no_fix = True
                continue
            for c in letters:
                ev.mode_letter(c)
            ev.says_fix = True
            if rec.sats is not None:
                ev.gns_sats = rec.sats
            if rec.lat_deg is not None and rec.lon_deg is not None:
                ev.positions.append((POSITION_PRIORITY["Gns"], rec.lat_deg, rec.lon_deg))
            if rec.alt_m is not None and ev.alt_m is None:
                ev.alt_m = rec.alt_m
            e.hdop = valid_hdop(rec.hdop) or e.hdop
        elif isinstance(rec, (Rmc, Gll)):
            if not rec.valid or not ev.mode_letter(rec.faa_mode):
                ev.says_no_fix = True
                continue
            ev.says_fix = True
            e.faa_mode = rec.faa_mode or e.faa_mode
            if rec.lat_deg is not None and rec.lon_deg is not None:
                ev.positions.append((POSITION_PRIORITY[kind], rec.lat_deg, rec.lon_deg))
            if isinstance(rec, Rmc):
                e.speed_mps = rec.speed_mps if rec.speed_mps is not None else e.speed_mps
                e.course_deg = rec.course_deg if rec.course_deg is not None else e.course_deg
        elif isinstance(rec, Vtg):
            if rec.faa_mode in ("N", "E"):
                continue  # not valid, or a dead-reckoning estimate of the track
            e.speed_mps = rec.speed_mps if rec.speed_mps is not None else e.speed_mps
            e.course_deg = rec.course_deg if rec.course_deg is not None else e.course_deg
        elif isinstance(rec, Gsa):
            if rec.mode is not None:
                gsa_modes.append(rec.mode)
            e.hdop = valid_hdop(rec.hdop) or e.hdop
        elif isinstance(rec, Gst):
            if rec.lat_err_m is not None and rec.lon_err_m is not None:
                herr = (rec.lat_err_m ** 2 + rec.lon_err_m ** 2) ** 0.5
        elif isinstance(rec, Pgrme):
            if rec.hpe_m is not None:
                herr = rec.hpe_m
    if gsa_modes:
        ev.gsa_mode = max(gsa_modes)
        if ev.gsa_mode >= 2:
            ev.says_fix = True
        else:
            ev.says_no_fix = True
    fix = ev.says_fix and not ev.says_no_fix and bool(ev.positions)
    if not fix:
        e.mode = 1
        return e
    sats = ev.gns_sats if ev.gns_sats is not None else ev.sats
    if ev.gsa_mode == 3 or (ev.alt_m is not None and (sats is None or sats >= 4)):
        e.mode = 3
    elif ev.gsa_mode == 2 or ev.alt_m is not None:
        e.mode = 2
    else:
        e.mode = prev_mode if prev_mode >= 2 else 2
    best = min(ev.positions, key=lambda p: p[0])
    e.lat_deg, e.lon_deg = best[1], best[2]
    spread = _spread_m([(la, lo) for _, la, lo in ev.positions])
    e.conflict_m = spread if spread > conflict_m else 0.0
    e.sats = sats
    e.alt_m = ev.alt_m if e.mode == 3 else None
    e.fix_quality = ev.quality
    e.dead_reckoning = ev.dead_reckoning
    e.navigable = not ev.not_navigable
    e.herr_m = herr
    return e


class FixMerger:
    """Assemble receiver epochs by UTC time of day and judge each one whole.

    Every sentence carrying a time of day (GGA, RMC, GLL, GNS, ZDA, GST)
    belongs to the epoch of that time; sentences without one (VTG, GSA,
    PGRME) join the open epoch. An epoch is emitted when the sentence type
    that ended each of the last two epochs arrives (the learned cycle
    ender), when a later time arrives, on :meth:`flush` (the line went
    quiet, or the stream ended). A sentence for the time just emitted
    reopens that epoch, and it is emitted again with the new data (counted
    in ``amended``): a late RMC/VTG is never lost. ``conflicts`` counts
    epochs whose positions disagreed by more than ``conflict_m`` metres.
    """

    def __init__(self, conflict_m: float = 1.0):
        if not conflict_m > 0:
            raise ValueError(f"conflict_m must be > 0, got {conflict_m}")
        self.conflict_m = conflict_m
        self.amended = 0
        self.conflicts = 0
        self._recs: list = []
        self._tod: Optional[float] = None
        self._emitted = False
        self._stale = False  # a record arrived after the open epoch was emitted
        self._last_recs: list = []
        self._last_tod: Optional[float] = None
        self._enders: list[Optional[str]] = [None, None]
        self._prev_mode = 0
        self._day: Optional[int] = None
        self._day_tod_s = 0.0

    def add(self, rec) -> list[Epoch]:
        """Merge one record; return the epochs it completed or amended (0, 1 or 2)."""
        if not isinstance(rec, _FIX_KINDS):
            return []
        out: list[Epoch] = []
        tod = None if isinstance(rec, Gst) else getattr(rec, "tod_s", None)
        if tod is not None and self._tod is not None and tod != self._tod:
            self._close(out)
        if tod is not None and not self._recs and tod == self._last_tod:
            # late data for the epoch just closed: reopen it
            self._recs, self._emitted = list(self._last_recs), True
        if tod is not None and self._tod is None:
            self._tod = tod
        if isinstance(rec, (Rmc, Zda)) and (isinstance(rec, Zda) or rec.valid):
            self._learn_day(rec.day, rec.tod_s)
        self._recs.append(rec)
        self._stale = self._emitted  # what was emitted lacks this record
        kind = type(rec).__name__
        if self._tod is not None and self._enders[0] == kind and self._enders[1] == kind:
            self._emit(out)
        return out

    def flush(self) -> list[Epoch]:
        """Close the open epoch: the line went quiet, or the stream ended."""
        out: list[Epoch] = []
        if self._recs:
            self._close(out)
        return out

    # ----------------------------------------------------------- internals
    def _emit(self, out: list[Epoch]) -> None:
        if self._emitted and not self._stale:
            return
        if self._stale:
            self.amended += 1
        out.append(self._judge())
        self._emitted, self._stale = True, False

    def _close(self, out: list[Epoch]) -> None:
        self._emit(out)
        self._enders = [self._enders[1], type(self._recs[-1]).__name__]
        self._last_recs, self._last_tod = self._recs, self._tod
        self._recs, self._tod, self._emitted, self._stale = [], None, False, False

    def _judge(self) -> Epoch:
        e = judge_epoch(self._recs, self._prev_mode, self.conflict_m)
        self._prev_mode = e.mode
        if e.conflict_m > 0:
            self.conflicts += 1
        day = self._day
        if e.mode >= 2 and day is not None and e.tod_s is not None:
            # A stored date followed by a much earlier time of day: midnight passed.
            if e.tod_s < self._day_tod_s - 43200.0:
                day += 1
            e.utc_s = day * 86400.0 + e.tod_s
        return e

    def _learn_day(self, day: Optional[int], tod: Optional[float]) -> None:
        if day is not None:
            self._day = day
            self._day_tod_s = tod if tod is not None else 0.0


def epoch_to_fix(epoch: Epoch, boat: str, t: float) -> Optional[GpsFix]:
    """The ``GpsFix`` message of an epoch, or None when it has no position."""
    if epoch.mode < 2 or epoch.lat_deg is None or epoch.lon_deg is None:
        return None
    return GpsFix(boat=boat, t=t, lat_deg=epoch.lat_deg, lon_deg=epoch.lon_deg,
                  fix_quality=epoch.fix_quality or 1, mode=epoch.mode, hdop=epoch.hdop,
                  sats=epoch.sats, speed_mps=epoch.speed_mps, course_deg=epoch.course_deg,
                  alt_m=epoch.alt_m, utc_s=epoch.utc_s, navigable=epoch.navigable,
                  dead_reckoning=epoch.dead_reckoning, herr_m=epoch.herr_m)
