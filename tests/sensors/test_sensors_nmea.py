"""NMEA framing, parsers and the fix merger, including gpsd's real captures."""

from __future__ import annotations

import random

import pytest

from operators.sensors.nmea import (
    Dbt, Dpt, FixMerger, Gga, Gll, Hdg, Hdm, Hdt, Mtw, NmeaDecoder, NmeaFramer, Rmc, Rot,
    Vtg, epoch_to_fix, format_latlon, nmea_checksum, parse_latlon,
)
from tests.sensors.gpsd_chk import (
    DATA_DIR, read_capture, read_reference, read_reports, require_shared, tod_seconds,
)


def with_checksum(body: str) -> bytes:
    return f"${body}*{nmea_checksum(body.encode()):02X}\r\n".encode()


def decode_one(line: bytes):
    d = NmeaDecoder()
    out = d.feed(line)
    assert len(out) == 1, (out, d.dropped)
    return out[0]


# ------------------------------------------------------------------ framing


def test_checksum_reference_value():
    assert nmea_checksum(b"SDDBT,8.1,f,2.4,M,1.3,F") == 0x0B
    rec = decode_one(b"$SDDBT,8.1,f,2.4,M,1.3,F*0B\r\n")
    assert rec == Dbt(talker="SD", depth_ft=8.1, depth_m=2.4, depth_fathom=1.3)


def test_empty_fields_are_none():
    assert decode_one(b"$SDDBT,,f,,M,,F*28\r\n") == Dbt(talker="SD", depth_ft=None,
                                                        depth_m=None, depth_fathom=None)
    assert decode_one(b"$SDMTW,,C*1A\n") == Mtw(talker="SD", temp_c=None)


@pytest.mark.parametrize("eol", [b"\r\n", b"\n", b"\r", b"\n\r", b"\r\r\n"])
def test_line_endings(eol):
    lines = [b"$SDDBT,8.1,f,2.4,M,1.3,F*0B", b"$SDMTW,,C*1A", b"$SDDBT,,f,,M,,F*28"]
    d = NmeaDecoder()
    out = d.feed(eol.join(lines) + eol)
    assert len(out) == 3
    assert sum(d.dropped.values()) == 0


def test_any_chunking_gives_the_same_sentences():
    data = read_capture_or_skip("humminbird-M37.log")
    whole = NmeaFramer().feed(data + b"\n")
    rng = random.Random(7)
    for _ in range(20):
        f = NmeaFramer()
        got, i = [], 0
        while i < len(data):
            n = rng.randint(1, 40)
            got += f.feed(data[i:i + n])
            i += n
        got += f.feed(b"\n")
        assert got == whole
    assert len(whole) == 98  # every sentence of the capture


def test_checksum_is_the_xor_of_every_byte():
    rng = random.Random(3)
    for n in list(range(0, 40)) + [81, 255, 256]:
        body = bytes(rng.randrange(256) for _ in range(n))
        want = 0
        for b in body:
            want ^= b
        assert nmea_checksum(body) == want, body


def test_drops_and_sentences_do_not_depend_on_the_chunking():
    # Good, corrupt, over-long, binary and cut lines with every line ending, fed
    # whole, byte by byte and in random pieces: the same sentences and counts.
    rng = random.Random(11)
    pieces = [with_checksum("GPHDT,123.4,T"), b"$GPHDT,123.4,T*00\r\n", b"$GPHDT,1\xff3.4,T*00\n",
              b"$GPXXX," + b"1," * 200 + b"*00\r\n", b"junk\r", b"$GPHDT,12", b"\r\n\r\n",
              with_checksum("PGRME,15.0,M,45.0,M,25.0,M"), b"$" * 3, b"x" * 300 + b"\n"]
    data = b"".join(rng.choice(pieces) for _ in range(400))
    whole = NmeaFramer()
    want = whole.feed(data) + whole.feed(b"\n")
    one = NmeaFramer()
    got = [s for i in range(len(data)) for s in one.feed(data[i:i + 1])] + one.feed(b"\n")
    assert got == want and one.dropped == whole.dropped
    assert whole.accepted == len(want) > 0
    assert all(whole.dropped[r] > 0 for r in ("bad_checksum", "no_checksum", "too_long",
                                                 "binary", "junk"))
    for _ in range(5):
        f, out, i = NmeaFramer(), [], 0
        while i < len(data):
            n = rng.randint(1, 90)
            out += f.feed(data[i:i + n])
            i += n
        out += f.feed(b"\n")
        assert out == want and f.dropped == whole.dropped


def test_a_line_of_the_cap_is_framed_one_byte_more_is_too_long():
    f = NmeaFramer(max_line_bytes=64)
    f.feed(b"$" + b"A" * 63 + b"\r\n")
    assert f.dropped["too_long"] == 0 and f.dropped["no_checksum"] == 1
    f.feed(b"$" + b"A" * 64 + b"\r\n" + with_checksum("GPHDT,1.0,T"))
    assert f.dropped["too_long"] == 1 and f.accepted == 1


def test_drop_reasons_are_counted():
    d = NmeaDecoder()
    good = with_checksum("GPHDT,123.4,T")
    bad_sum = b"$GPHDT,123.4,T*00\r\n"
    no_sum = b"$GPHDT,123.4,T\r\n"
    binary = b"$GPHDT,1\xff3.4,T*00\r\n"
    too_long = b"$GPXXX," + b"1," * 200 + b"*00\r\n"
    malformed = with_checksum("GPHDT,12x.4,T")
    bad_address = with_checksum("gphdt,1,T")
    junk = b"hello\r\n"
    unknown = with_checksum("GPGSV,1,1,00")
    out = d.feed(good + bad_sum + no_sum + binary + too_long + malformed + bad_address
                 + junk + unknown + good)
    assert out == [Hdt(talker="GP", heading_deg=123.4)] * 2
    assert d.dropped == {"bad_checksum": 1, "no_checksum": 1, "too_long": 1, "binary": 1,
                         "malformed": 2, "junk": 1}
    assert d.unknown == 1


def test_a_dollar_restarts_a_cut_sentence():
    d = NmeaDecoder()
    out = d.feed(b"$GPHDT,12" + with_checksum("GPHDT,45.0,T"))
    assert out == [Hdt(talker="GP", heading_deg=45.0)]
    assert d.dropped["no_checksum"] == 1


def test_long_sentences_below_the_cap_are_kept():
    body = "GPGGA,120000.00,4404.1306024,N,12118.8446777,W,2,12,0.49,1129.913,M,-21.350,M,,0278"
    body += "," * 20  # > 82 characters, still well below the cap
    rec = decode_one(with_checksum(body))
    assert isinstance(rec, Gga) and rec.sats == 12


def test_proprietary_sentences_pass_through():
    d = NmeaDecoder()
    out = d.feed(with_checksum("POFSH,120000.00,3.2,-41.5"))
    assert len(out) == 1 and out[0].talker == "P" and out[0].kind == "OFSH"
    assert out[0].fields == ("120000.00", "3.2", "-41.5")


# ------------------------------------------------------------------ parsers


def test_gga_fields():
    rec = decode_one(with_checksum(
        "GNGGA,132827.20,4134.49941239,N,09345.03495785,W,4,10,0.9,280.340,M,-31.442,M,13.2,0133"))
    assert rec.tod_s == pytest.approx(13 * 3600 + 28 * 60 + 27.2)
    assert rec.lat_deg == pytest.approx(41 + 34.49941239 / 60, abs=1e-12)
    assert rec.lon_deg == pytest.approx(-(93 + 45.03495785 / 60), abs=1e-12)
    assert (rec.quality, rec.sats, rec.hdop, rec.alt_m, rec.geoid_sep_m) == (4, 10, 0.9, 280.34, -31.442)


def test_rmc_fields():
    rec = decode_one(with_checksum("GPRMC,235959,A,3747.0873,S,17518.8938,E,10.0,181.4,311214,4.2,W,D"))
    assert isinstance(rec, Rmc) and rec.valid
    assert rec.speed_mps == pytest.approx(10.0 * 1852 / 3600)
    assert rec.course_deg == 181.4 and rec.magvar_deg == -4.2 and rec.faa_mode == "D"
    assert rec.day * 86400 == 1419984000  # 2014-12-31
    assert rec.lat_deg < 0 < rec.lon_deg


def test_gll_vtg_heading_rot_depth():
    assert decode_one(with_checksum("ECGLL,5119.881,N,00125.169,E,164326,A,D")) == Gll(
        talker="EC", lat_deg=pytest.approx(51 + 19.881 / 60), lon_deg=pytest.approx(1 + 25.169 / 60),
        tod_s=16 * 3600 + 43 * 60 + 26, valid=True, faa_mode="D")
    vtg = decode_one(with_checksum("GNVTG,,T,,M,0.013,N,0.024,K,D"))
    assert isinstance(vtg, Vtg) and vtg.course_deg is None
    assert vtg.speed_mps == pytest.approx(0.013 * 1852 / 3600)
    assert decode_one(with_checksum("HCHDM,218.6,M")) == Hdm(talker="HC", heading_deg=218.6)
    hdg = decode_one(with_checksum("HCHDG,100.0,2.0,W,5.0,E"))
    assert isinstance(hdg, Hdg) and hdg.true_heading_deg == pytest.approx(103.0)
    assert decode_one(with_checksum("HCHDG,100.0,,,,")).true_heading_deg is None
    assert decode_one(with_checksum("APROT,-12.5,A")) == Rot(talker="AP", rate_dpm=-12.5, valid=True)
    assert decode_one(with_checksum("SDDPT,2.2,-0.3,100")) == Dpt(
        talker="SD", depth_m=2.2, offset_m=-0.3, max_range_m=100.0)


@pytest.mark.parametrize("body", [
    "GPGGA,1200,4404.13,N,12118.84,W,1,5,1.0,1,M,,M,,",      # short time
    "GPGGA,120000,4404.13,X,12118.84,W,1,5,1.0,1,M,,M,,",    # bad hemisphere
    "GPGGA,120000,4474.13,N,12118.84,W,1,5,1.0,1,M,,M,,",    # 74 minutes
    "GPRMC,120000,Q,4404.13,N,12118.84,W,1,5,311214,,",      # bad status
    "GPRMC,120000,A,4404.13,N,12118.84,W,1,5,321214,,",      # 32nd of December
    "GPGSA,A,7,,,,,,,,,,,,,1,1,1",                            # mode 7
])
def test_malformed_fields_are_dropped_and_counted(body):
    d = NmeaDecoder()
    assert d.feed(with_checksum(body)) == []
    assert d.dropped["malformed"] == 1


# ------------------------------------------------------------------- merger


def feed_merger(data: bytes):
    dec, m, epochs = NmeaDecoder(), FixMerger(), []
    for rec in dec.feed(data):
        epochs += m.add(rec)
    return epochs + m.flush(), dec


def test_midnight_rollover_advances_the_date():
    data = (with_checksum("GPRMC,235959.5,A,5213.1439,N,02100.6511,E,0,0,311214,,")
            + with_checksum("GPGGA,000000.5,5213.1439,N,02100.6511,E,1,8,1.0,10,M,,M,,"))
    a, b = feed_merger(data)[0]
    assert b.utc_s - a.utc_s == pytest.approx(1.0)


def test_epoch_is_emitted_at_the_learned_cycle_ender():
    def cycle(s):
        return (with_checksum(f"GPGGA,1200{s:02d},5213.1,N,02100.6,E,1,8,1.0,10,M,,M,,")
                + with_checksum(f"GPRMC,1200{s:02d},A,5213.1,N,02100.6,E,0,0,160305,,"))
    m, dec = FixMerger(), NmeaDecoder()
    emitted_after = []
    for s in range(4):
        for rec in dec.feed(cycle(s)):
            if m.add(rec):
                emitted_after.append((s, type(rec).__name__))
    # epochs 0 and 1 close when the next time arrives; RMC ended both, so it
    # is the learned ender and epochs 2 and 3 go out at their RMC
    assert emitted_after == [(1, "Gga"), (2, "Gga"), (2, "Rmc"), (3, "Rmc")]


def test_no_fix_epochs_give_no_gps_fix():
    (e,), _ = feed_merger(with_checksum("GPGGA,001901.00,,,,,0,00,99.99,,,,,,"))
    assert e.mode == 1 and e.lat_deg is None
    assert epoch_to_fix(e, "b1", 0.0) is None


# ------------------------------------------------------- gpsd's real captures

#: Every capture of both directories; the list is fixed so that a missing
#: shared directory fails under CI instead of collecting nothing.
CAPTURES = [("nmea", n) for n in (
    "bu353s4.log", "garmin17n.log", "humminbird-M37.log", "nmea-fuzzy-cases.log", "pypilot.log",
    "sounder.log", "ublox-f9p-hpnmea.log", "ublox-lea-5q.log")] + [("nmea-field", n) for n in (
    "ais-nmea.log", "furuno_gl_ga.log", "garmin-geko201.log", "skytraq-dgps.log",
    "telit-pls83-w.log", "ublox-neo-m9n-nmea.log")]

#: Epochs we report and gpsd does not, with the reason (docs/sensors.md).
EXTRA_EPOCHS = {
    # while gpsd learns this receiver's irregular cycle (one position sentence
    # per epoch, rotating RMC / GLL+VTG / GGA+ZDA) it reports neither the
    # 19:41:03 RMC nor the 19:41:04 GGA epoch; both are real fixes.
    "humminbird-M37.log": ["194103", "194104"],
    # gpsd's cycle detector sends no TPV for three epochs of this receiver
    # (RMC VTG GGA GSA GSV GLL, an AIS line before the RMC); complete fixes.
    "ais-nmea.log": ["214013.00", "214148.00", "214150.00"],
}
#: Epochs whose speed gpsd derives from successive positions (a GLL or GGA
#: epoch of humminbird-M37 without RMC/VTG, or before its VTG): we do not
#: invent a speed the receiver did not send (docs/sensors.md).
DERIVED_SPEED = {"humminbird-M37.log": ["194102", "194108", "194112", "194114", "194116",
                                        "194118", "194120", "194124"]}
#: Lines of a capture that are really broken (so dropped), by reason.
KNOWN_DROPS = {"garmin-geko201.log": {"no_checksum": 1}}  # "$GPBOD,,T,,M,,*": no checksum digits


def read_capture_or_skip(name: str, folder: str = "nmea") -> bytes:
    return read_capture(require_shared(DATA_DIR.parent / folder / name))


def final_epochs(epochs):
    """Our epochs with each amended one replaced by its last version."""
    out = []
    for e in epochs:
        if out and out[-1].tod_s == e.tod_s:
            out[-1] = e
        else:
            out.append(e)
    return out


@pytest.mark.parametrize("folder,name", CAPTURES)
def test_capture_decodes_like_gpsd(folder, name):
    data = read_capture_or_skip(name, folder)
    ref = read_reference(DATA_DIR.parent / folder / (name + ".chk"))
    epochs, dec = feed_merger(data)
    epochs = final_epochs(epochs)
    assert {k: v for k, v in dec.dropped.items() if v} == KNOWN_DROPS.get(name, {})
    want_extra = [tod_seconds(k) for k in EXTRA_EPOCHS.get(name, [])]
    extra, j = [], 0
    for r in ref:
        tod = tod_seconds(r.key)
        while j < len(epochs) and epochs[j].tod_s != tod:
            extra.append(epochs[j].tod_s)
            j += 1
        assert j < len(epochs), f"{name}: gpsd epoch {r.key} not reported"
        e = epochs[j]
        j += 1
        assert e.mode == r.mode, (r.key, e.mode, r.mode)
        if r.utc_s is None:
            assert e.utc_s is None, r.key
        else:
            assert e.utc_s == pytest.approx(r.utc_s, abs=1e-3), r.key
        if r.speed_mps is not None and r.key not in DERIVED_SPEED.get(name, []):
            assert e.speed_mps == pytest.approx(r.speed_mps, abs=1e-3), r.key
        if r.course_deg is not None:
            assert e.course_deg == pytest.approx(r.course_deg, abs=1e-3), r.key
        if r.lat_deg is None:
            assert epoch_to_fix(e, "b1", 0.0) is None
        else:
            assert abs(e.lat_deg - r.lat_deg) <= 1e-6 and abs(e.lon_deg - r.lon_deg) <= 1e-6, r.key
            fix = epoch_to_fix(e, "b1", 0.0)
            assert fix is not None and fix.mode == r.mode and fix.utc_s == e.utc_s
    extra += [e.tod_s for e in epochs[j:]]
    assert extra == want_extra


def test_pypilot_heading_and_rate_of_turn_match_gpsd():
    data = read_capture_or_skip("pypilot.log")
    att = read_reports(DATA_DIR / "pypilot.log.chk", "ATT")
    recs = NmeaDecoder().feed(data)
    hdm = [r.heading_deg for r in recs if isinstance(r, Hdm)]
    rot = [r.rate_dpm for r in recs if isinstance(r, Rot)]
    want_hdm = [a["mheading"] for a in att if "mheading" in a]
    want_rot = [a["rot"] for a in att if "rot" in a]
    # gpsd repeats the latest value in every ATT; compare the distinct updates in order
    dedup = lambda xs: [x for i, x in enumerate(xs) if i == 0 or xs[i - 1] != x]  # noqa: E731
    assert dedup(hdm) == dedup(want_hdm) and len(hdm) == 7
    assert dedup(rot) == dedup(want_rot) and len(rot) == 7


def test_sounder_depths_are_consistent_in_all_units():
    data = read_capture_or_skip("sounder.log")
    dbt = [r for r in NmeaDecoder().feed(data) if isinstance(r, Dbt)]
    assert len(dbt) == 122
    for r in dbt:
        assert r.depth_m == pytest.approx(r.depth_ft * 0.3048, abs=0.06)
        assert r.depth_m == pytest.approx(r.depth_fathom * 1.8288, abs=0.1)


def test_format_latlon_round_trips_through_parse_latlon():
    rng = random.Random(5)
    cases = [(rng.uniform(-90.0, 90.0), True) for _ in range(300)]
    cases += [(rng.uniform(-180.0, 180.0), False) for _ in range(300)]
    cases += [(47.99999999999, True), (-0.0000000001, False), (0.0, True)]  # rounding carry, signs
    for value_deg, is_lat in cases:
        text, hemi = format_latlon(value_deg, is_lat)
        assert len(text.split(".")[0]) == (4 if is_lat else 5)
        assert hemi in (("N", "S") if is_lat else ("E", "W"))
        assert parse_latlon(text, hemi, is_lat) == pytest.approx(value_deg, abs=1e-8)
    assert format_latlon(None, True) == ("", "")
