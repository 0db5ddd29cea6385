"""Oboat's proprietary NMEA sentences (docs/sensors.md): sonar and motor controller.

Pure parsers/builders on :class:`operators.sensors.nmea.Sentence`.

- ``$POFSH,<hhmmss.ss>,<depth_m>,<strength_db>`` fish detection
- ``$POECH,<hhmmss.ss>,<bin_m>,<n>,<base64>`` echogram ping, one byte per bin,
  byte b = -b/2 dB (0.5 dB steps, 0 .. -127.5 dB)
- ``$POTHR,<seq>,<n>,<thrust_n>*n`` thrust command (bridge -> controller)
- ``$POESC,<i>,<rpm>,<current_a>,<voltage_v>`` ESC telemetry (controller -> bridge)
- ``$POBAT,<voltage_v>,<energy_wh>,<capacity_wh>[,<seq>]`` battery (controller -> bridge);
  ``seq`` is that of the ``$POTHR`` the batch answers
"""

from __future__ import annotations

import base64
import binascii
import math
from typing import Optional, Sequence

import msgspec

from .nmea import NmeaError, Sentence, nmea_checksum, parse_float, parse_tod


class FishMark(msgspec.Struct, frozen=True):
    tod_s: Optional[float]
    depth_m: Optional[float]
    strength_db: Optional[float]


class Ping(msgspec.Struct, frozen=True):
    tod_s: Optional[float]
    bin_m: float
    amplitude_db: list[float]


class EscTelemetry(msgspec.Struct, frozen=True):
    index: int
    rpm: float
    current_a: float
    voltage_v: float


class BatteryTelemetry(msgspec.Struct, frozen=True):
    voltage_v: float
    energy_wh: float
    capacity_wh: float
    seq: Optional[int] = None  # the $POTHR this telemetry batch answers


def _need(s: Sentence, n: int) -> None:
    if len(s.fields) != n:
        raise NmeaError(f"${s.address} has {len(s.fields)} fields, expected {n}")


def _finite(text: str) -> float:
    v = parse_float(text)
    if v is None:
        raise NmeaError("empty required field")
    return v


def parse_pofsh(s: Sentence) -> FishMark:
    _need(s, 3)
    return FishMark(parse_tod(s.fields[0]), parse_float(s.fields[1]), parse_float(s.fields[2]))


def decode_amplitudes(text: str, n: int) -> list[float]:
    try:
        raw = base64.b64decode(text.encode("ascii"), validate=True)
    except (binascii.Error, ValueError):
        raise NmeaError("bad base64 in $POECH") from None
    if len(raw) != n:
        raise NmeaError(f"$POECH says {n} bins, carries {len(raw)}")
    return [-b / 2.0 for b in raw]


def parse_poech(s: Sentence) -> Ping:
    _need(s, 4)
    bin_m = _finite(s.fields[1])
    n = int(s.fields[2]) if s.fields[2].isdigit() else -1
    if not bin_m > 0 or n < 1:
        raise NmeaError("bad $POECH bin size or count")
    return Ping(parse_tod(s.fields[0]), bin_m, decode_amplitudes(s.fields[3], n))


def parse_poesc(s: Sentence) -> EscTelemetry:
    _need(s, 4)
    if not s.fields[0].isdigit():
        raise NmeaError(f"bad thruster index {s.fields[0]!r}")
    return EscTelemetry(int(s.fields[0]), _finite(s.fields[1]), _finite(s.fields[2]),
                        _finite(s.fields[3]))


def parse_pobat(s: Sentence) -> BatteryTelemetry:
    if len(s.fields) not in (3, 4):
        raise NmeaError(f"${s.address} has {len(s.fields)} fields, expected 3 or 4")
    seq = None
    if len(s.fields) == 4 and s.fields[3]:
        if not s.fields[3].isdigit():
            raise NmeaError(f"bad command sequence {s.fields[3]!r}")
        seq = int(s.fields[3])
    return BatteryTelemetry(_finite(s.fields[0]), _finite(s.fields[1]), _finite(s.fields[2]), seq)


def build_pothr(seq: int, thrust_n: Sequence[float]) -> bytes:
    """The thrust command line, newtons with 0.01 N resolution."""
    if not thrust_n or not all(math.isfinite(t) for t in thrust_n):
        raise ValueError(f"thrust must be a non-empty list of finite numbers: {thrust_n!r}")
    body = f"POTHR,{seq % 100000},{len(thrust_n)}," + ",".join(f"{t:.2f}" for t in thrust_n)
    return f"${body}*{nmea_checksum(body.encode()):02X}\r\n".encode()


PARSERS = {"OFSH": parse_pofsh, "OECH": parse_poech, "OESC": parse_poesc, "OBAT": parse_pobat}


def decode_proprietary(s: Sentence):
    """Decode an Oboat ``$PO...`` sentence; None for other proprietary sentences."""
    parse = PARSERS.get(s.kind) if s.talker == "P" else None
    return None if parse is None else parse(s)
