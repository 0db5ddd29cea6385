"""Blue Robotics Ping1D (Ping2 echosounder) binary protocol, through ``bluerobotics-ping``.

Pure code: bytes in, msgspec Structs out (the package's ``brping`` module
imports pyserial on import, but nothing here opens a port).

A message is ``'B' 'R'``, payload length (u16), message id (u16), source and
destination device ids (u8 each), the payload, and a u16 checksum: the sum
of every byte before it, mod 2**16; little-endian. :class:`Ping1dFramer`
feeds a stream to the package's ``PingParser`` and counts what it drops:
``bad_checksum``, ``too_long`` (a length over :data:`MAX_PAYLOAD_BYTES`:
garbage taken for a header), ``unknown_id`` and ``malformed`` (a payload of
the wrong length for its id). Messages are built with the package's
``PingMessage`` (:func:`build_message`).

:func:`profile_to_ping` turns a ``profile`` (1300) into an echogram column
from the transducer: the 200 bins span ``scan_start`` .. ``scan_start +
scan_length``; the protocol gives samples no unit, so sample ``b`` is taken as
a log amplitude, ``(b - 255) * db_per_count`` dB re full scale (0.5 dB a
count by default, as Oboat's ``$POECH``), minus the receiver gain of
``gain_setting`` (docs/sensors.md).
"""

from __future__ import annotations

import math
import struct
from typing import Optional

import msgspec
from brping import definitions as d
from brping.pingmessage import PingMessage, PingParser

from .echogram import samples_to_column

#: Longest payload accepted, bytes (a profile is 26 + 200; firmware allows up to ~1200 bins).
MAX_PAYLOAD_BYTES = 2048
DROP_REASONS = ("bad_checksum", "too_long", "unknown_id", "malformed")

#: Ping1D ``gain_setting`` 0..6 -> receiver gain factor (the protocol's table),
#: taken as an amplitude factor: gain in dB is 20 log10(factor).
GAIN_FACTORS = (0.6, 1.8, 5.5, 12.9, 30.2, 66.1, 144.0)
#: dB per profile count (the protocol leaves the scale to the device; see the module docstring).
DB_PER_COUNT = 0.5

PROFILE, DISTANCE, DISTANCE_SIMPLE = d.PING1D_PROFILE, d.PING1D_DISTANCE, d.PING1D_DISTANCE_SIMPLE
#: The Ping1D messages and the common ones (the package's table of every device
#: reuses ids: S500's altitude is 1211, Ping1D's distance_simple).
PING1D_MESSAGES = {**d.payload_dict_common, **d.payload_dict_ping1d}


def gain_db(setting: int) -> float:
    """Receiver gain (dB) of a Ping1D ``gain_setting``; ValueError outside 0..6."""
    if not 0 <= setting < len(GAIN_FACTORS):
        raise ValueError(f"gain_setting must be 0..6, got {setting}")
    return 20.0 * math.log10(GAIN_FACTORS[setting])


class Ping1dMessage(msgspec.Struct, frozen=True):
    """A checksummed message: its id, name (the package's) and payload fields.

    ``fields`` maps the package's field names to values; a profile's
    ``profile_data`` is bytes.
    """

    message_id: int
    name: str
    src_device_id: int
    dst_device_id: int
    fields: dict


def _checksum(frame: bytes) -> int:
    return sum(frame) & 0xFFFF


class Ping1dFramer:
    """Cut a byte stream into checksummed Ping1D messages (any chunking).

    Attributes
    ----------
    dropped : dict[str, int]
        Frames dropped, by reason (see the module docstring).
    accepted : int
        Messages returned.
    """

    def __init__(self):
        self.parser = PingParser(PING1D_MESSAGES)
        self.dropped: dict[str, int] = {r: 0 for r in DROP_REASONS}
        self.accepted = 0

    def feed(self, data: bytes) -> list[Ping1dMessage]:
        out: list[Ping1dMessage] = []
        p = self.parser
        i, end = 0, len(data)
        while i < end:
            state = p.state
            if state == PingParser.WAIT_PAYLOAD:
                # The payload in one slice: what the package's byte-by-byte
                # wait_payload does, without a Python call per byte (a profile is 200).
                take = data[i:i + p.payload_length]
                p.buf += take
                p.payload_length -= len(take)
                if p.payload_length == 0:
                    p.state += 1
                i += len(take)
                continue
            b = data[i]
            i += 1
            if state == PingParser.WAIT_CHECKSUM_H:
                # Judge the frame before the package does: it prints on unknown ids
                # and on payloads that do not unpack.
                frame = bytes(p.buf) + bytes((b,))
                self._reset()
                msg = self._judge(frame)
                if msg is not None:
                    out.append(msg)
                continue
            if state == PingParser.WAIT_HEADER and b == 66:
                continue  # "BBR": the second 'B' may start the message (the package drops it)
            p.parse_byte(b)
            if state == PingParser.WAIT_LENGTH_H and p.payload_length > MAX_PAYLOAD_BYTES:
                # garbage taken for a header: look for a start in its last 3 bytes
                self.dropped["too_long"] += 1
                rest = bytes(p.buf[1:])
                self._reset()
                out += self.feed(rest)
        return out

    def _reset(self) -> None:
        p = self.parser
        p.state, p.payload_length, p.message_id = PingParser.WAIT_START, 0, 0
        p.buf = bytearray()

    def _judge(self, frame: bytes) -> Optional[Ping1dMessage]:
        n, mid = struct.unpack_from("<HH", frame, 2)
        if struct.unpack_from("<H", frame, 8 + n)[0] != _checksum(frame[:8 + n]):
            self.dropped["bad_checksum"] += 1
            return None
        spec = PING1D_MESSAGES.get(mid)
        if spec is None:
            self.dropped["unknown_id"] += 1
            return None
        fixed = spec["payload_length"]
        variable = mid == PROFILE or mid in (d.COMMON_NACK, d.COMMON_ASCII_TEXT)
        if n < fixed or (not variable and n != fixed):
            self.dropped["malformed"] += 1
            return None
        m = PingMessage(msg_data=bytearray(frame), payload_dict=PING1D_MESSAGES)
        fields = {k: getattr(m, k) for k in spec["field_names"]}
        if mid == PROFILE:
            data = bytes(fields.get("profile_data") or b"")
            if fields["profile_data_length"] != len(data):
                self.dropped["malformed"] += 1
                return None
            fields["profile_data"] = data
        self.accepted += 1
        return Ping1dMessage(mid, spec["name"], m.src_device_id, m.dst_device_id, fields)


def build_message(message_id: int, src_device_id: int = 0, dst_device_id: int = 0,
                  **fields) -> bytes:
    """One framed message (the package's ``PingMessage``); missing fields are 0.

    A profile's ``profile_data`` (bytes) sets ``profile_data_length`` too.
    """
    if message_id not in PING1D_MESSAGES:
        raise ValueError(f"no Ping1D message {message_id}")
    if message_id in (d.COMMON_NACK, d.COMMON_ASCII_TEXT):
        return _build_text(message_id, src_device_id, dst_device_id, **fields)
    m = PingMessage(message_id, payload_dict=PING1D_MESSAGES)
    m.src_device_id, m.dst_device_id = src_device_id, dst_device_id
    for k, v in fields.items():
        if k not in m.payload_field_names:
            raise ValueError(f"message {message_id} has no field {k!r}")
        setattr(m, k, bytearray(v) if k == "profile_data" else v)
    if message_id == PROFILE:
        m.profile_data_length = len(m.profile_data)
    return bytes(m.pack_msg_data())


def _build_text(message_id: int, src: int, dst: int, **fields) -> bytes:
    # The package cannot construct its text messages (NACK, ASCII): it takes
    # the length of their text field before it is set. Same layout, by hand.
    spec = PING1D_MESSAGES[message_id]
    *head, text_name = spec["field_names"]
    text = bytes(fields.get(text_name, b""))
    payload = struct.pack("<" + spec["format"], *(fields.get(k, 0) for k in head)) + text
    frame = struct.pack("<BBHHBB", 66, 82, len(payload), message_id, src, dst) + payload
    return frame + struct.pack("<H", _checksum(frame))


def build_request(requested_id: int) -> bytes:
    """``general_request`` (6): ask the device to send message ``requested_id`` once."""
    return build_message(d.COMMON_GENERAL_REQUEST, requested_id=requested_id)


def build_continuous_start(message_id: int = PROFILE) -> bytes:
    """``continuous_start`` (1400): the device sends ``message_id`` after every ping."""
    return build_message(d.PING1D_CONTINUOUS_START, id=message_id)


class Ping1dPing(msgspec.Struct, frozen=True):
    """A profile as an echogram column from the surface, and its distance.

    ``amplitude_db`` has bins of ``bin_m`` from the surface: bins above the
    scan start are at the floor (the device did not sample them).
    """

    distance_m: float
    confidence_pct: int
    bin_m: float
    amplitude_db: list[float]
    gain_db: float
    ping_number: int


def profile_to_ping(fields: dict, db_per_count: float = DB_PER_COUNT,
                    transducer_depth_m: float = 0.0, bin_m: Optional[float] = None) -> Ping1dPing:
    """A ``profile`` message's fields -> :class:`Ping1dPing` (bins from the surface).

    Bins above ``scan_start`` (and the ``transducer_depth_m`` above the
    transducer) get the value of a zero sample: the device did not sample them.
    With ``bin_m`` the column is resampled onto bins of that size (the mean of
    the samples in a bin, interpolated where a bin holds none), so that pings
    of different ranges line up (the fish detector follows echoes and the
    bottom from ping to ping by bin).

    Raises
    ------
    ValueError
        Empty profile, zero scan length or an unknown gain setting.
    """
    data = fields["profile_data"]
    if not data or fields["scan_length"] <= 0:
        raise ValueError("profile without samples or scan length")
    g = gain_db(fields["gain_setting"])
    bin_m, amps = samples_to_column(data, fields["scan_start"] / 1000.0 + transducer_depth_m,
                                    fields["scan_length"] / 1000.0 / len(data), db_per_count, g,
                                    bin_m)
    return Ping1dPing(fields["distance"] / 1000.0, int(fields["confidence"]), bin_m, amps, g,
                      int(fields["ping_number"]))
