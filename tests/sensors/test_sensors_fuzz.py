"""Hypothesis fuzzing of the NMEA, EZO and Modbus parsers: no exception escapes,
and what is accepted satisfies the protocol's invariants."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from operators.sensors.ezo import EzoFramer, parse_reply
from operators.sensors.modbus import (
    ModbusError, ModbusException, check_crc, parse_read_response, with_crc,
)
from operators.sensors.nmea import (
    NmeaDecoder, NmeaFramer, Sentence, decode_sentence, nmea_checksum, NmeaError,
)
from operators.sensors.proprietary import decode_proprietary

FUZZ = settings(max_examples=10000, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])

# Noise mostly made of NMEA's own characters (so checksums and fields get exercised).
_ALPHABET = b"$*,.-0123456789ABCDEFGNPRSTVWMf\r\n\xff\x00 "
nmea_noise = st.binary(max_size=120).map(lambda b: bytes(_ALPHABET[x % len(_ALPHABET)] for x in b))


def _sentence_like(draw_fields, kind):
    body = kind + "," + ",".join(draw_fields)
    return f"${body}*{nmea_checksum(body.encode()):02X}\r\n".encode()


valid_shaped = st.builds(
    _sentence_like,
    st.binary(max_size=60).map(lambda b: bytes(b"0123456789.-NSEWAVTMKfFC,"[x % 25] for x in b)
                               .decode().split(",")),
    st.sampled_from(["GPGGA", "GNRMC", "ECGLL", "GPVTG", "HCHDT", "HCHDG", "APHDM", "APROT",
                     "SDDBT", "SDDPT", "YXMTW", "GPGSA", "GPZDA", "POFSH", "POECH", "POESC",
                     "POBAT"]),
)


@FUZZ
@given(st.one_of(nmea_noise, valid_shaped), st.integers(min_value=1, max_value=50))
def test_nmea_never_raises_and_accepts_only_valid_checksums(data, chunk):
    framer = NmeaFramer()
    out = []
    for i in range(0, len(data), chunk):
        out += framer.feed(data[i:i + chunk])
    out += framer.feed(b"\n")
    for s in out:
        assert isinstance(s, Sentence)
        body = (s.talker + s.kind + "".join("," + f for f in s.fields)).encode()
        assert body in data  # nothing invented
        star = data.find(b"*", data.find(body) + len(body))
        assert int(data[star + 1:star + 3], 16) == nmea_checksum(body)
        try:
            decode_sentence(s) if s.talker != "P" else decode_proprietary(s)
        except NmeaError:
            pass  # malformed fields: the decoder counts these
    dec = NmeaDecoder()
    dec.feed(data + b"\n")
    assert all(v >= 0 for v in dec.dropped.values())


@FUZZ
@given(st.binary(max_size=80).map(lambda b: bytes(b"0123456789.,-*OKERVUSDNA?I\r\n\xfe"[x % 29]
                                                  for x in b)))
def test_ezo_never_raises_and_values_are_finite(data):
    for r in EzoFramer().feed(data):
        assert r.kind in ("value", "ok", "error", "overvolt", "undervolt", "reset", "ready",
                          "sleep", "wake", "done", "info", "invalid")
        if r.kind == "value":
            assert r.values and all(v == v and abs(v) != float("inf") for v in r.values)
    parse_reply(data.decode("latin-1"))


@FUZZ
@given(st.binary(max_size=12), st.booleans(), st.integers(1, 3))
def test_modbus_never_raises_unexpectedly_and_checks_crc(body, add_crc, count):
    frame = with_crc(body) if add_crc else body
    try:
        regs = parse_read_response(frame, 1, 3, count)
    except (ModbusError, ModbusException):
        return
    assert check_crc(frame) and frame[0] == 1 and frame[1] == 3
    assert len(regs) == count and all(0 <= r <= 0xFFFF for r in regs)
