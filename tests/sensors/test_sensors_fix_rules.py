"""One hand-written case per fix rule of docs/sensors.md ("Fix rules"): each
fails without its rule."""

from __future__ import annotations

import math

import pytest

from oboat.harness import Harness
from oboat.messages import GpsFix
from operators.sensors import heading
from operators.sensors.nmea import FixMerger, NmeaDecoder, epoch_to_fix, nmea_checksum


def s(body: str) -> bytes:
    return f"${body}*{nmea_checksum(body.encode()):02X}\r\n".encode()


def run(data: bytes, flush: bool = True):
    dec, m, out = NmeaDecoder(), FixMerger(), []
    for rec in dec.feed(data):
        out += m.add(rec)
    if flush:
        out += m.flush()
    return out, m, dec


def one(data: bytes):
    epochs, m, _ = run(data)
    assert len(epochs) == 1, epochs
    return epochs[0], m


POS = "5213.1439,N,02100.6511,E"


def gga(t="120000.00", q=1, sats=8, hdop="1.0", alt="10.0", pos=POS):
    return s(f"GPGGA,{t},{pos},{q},{sats:02d},{hdop},{alt},M,,M,,")


def rmc(t="120000.00", status="A", mode="A", pos=POS, kn="5.0", crs="90.0"):
    return s(f"GPRMC,{t},{status},{pos},{kn},{crs},160305,,,{mode}")


def test_late_rmc_of_a_10hz_receiver_is_not_lost():
    # GGA at 10 Hz, RMC at 1 Hz after the GGA of the same second.
    data = b""
    for k in range(30):
        t = f"1200{k // 10:02d}.{k % 10}0"
        data += gga(t)
        if k % 10 == 0:
            data += rmc(t)
    epochs, m, _ = run(data)
    final = {}
    for e in epochs:
        final[e.tod_s] = e  # an amended epoch replaces the first version
    whole = [e for tod, e in final.items() if tod == int(tod)]
    assert len(final) == 30 and len(whole) == 3
    assert all(e.speed_mps == pytest.approx(5.0 * 1852 / 3600) for e in whole)
    assert all(e.course_deg == 90.0 for e in whole)


def test_a_sentence_for_an_emitted_time_amends_that_epoch():
    first, m, _ = run(gga(), flush=True)
    assert first[0].speed_mps is None
    again = m.add(NmeaDecoder().feed(rmc())[0]) + m.flush()
    assert len(again) == 1 and m.amended == 1
    assert again[0].tod_s == first[0].tod_s and again[0].speed_mps is not None


def test_epoch_is_published_when_the_line_goes_quiet():
    # One cycle, no next time: flush() (the operator's line_idle) publishes it.
    epochs, _, _ = run(rmc() + gga(), flush=False)
    assert epochs == []
    epochs, _, _ = run(rmc() + gga(), flush=True)
    assert len(epochs) == 1 and epochs[0].mode == 3


def test_gga_with_zero_satellites_alone_is_no_fix():
    e, _ = one(gga(sats=0))
    assert e.mode == 1 and epoch_to_fix(e, "b1", 0.0) is None
    e, _ = one(gga(sats=2))
    assert e.mode == 1


def test_zero_satellite_gga_with_rmc_and_gsa_saying_fix_is_3d():
    # furuno_gl_ga.log: DGPS GGAs with 00 satellites, RMC/GSA say fix.
    e, _ = one(rmc(mode="D") + gga(q=2, sats=0) + s("GNGSA,A,3,68,69,70,78,84,85,,,,,,,1.5,1.3,1.0,2"))
    assert e.mode == 3 and e.navigable and e.fix_quality == 2


@pytest.mark.parametrize("q,navigable,dr", [(1, True, False), (2, True, False), (4, True, False),
                                             (6, True, True), (7, False, False),
                                             (8, False, False), (9, False, False)])
def test_gga_quality_decides_navigability(q, navigable, dr):
    e, _ = one(gga(q=q))
    fix = epoch_to_fix(e, "b1", 0.0)
    assert fix is not None and fix.fix_quality == q
    assert fix.navigable is navigable and fix.dead_reckoning is dr


def test_simulator_gga_after_an_invalid_rmc_is_no_fix():
    # garmin-geko201.log without its GLL: RMC status V, GGA quality 8.
    e, _ = one(rmc(status="V", mode="S") + gga(q=8))
    assert e.mode == 1 and epoch_to_fix(e, "b1", 0.0) is None


@pytest.mark.parametrize("mode,fix,navigable,dr", [("A", True, True, False), ("D", True, True, False),
                                                   ("N", False, None, None), ("E", True, True, True),
                                                   ("M", True, False, False), ("S", True, False, False)])
def test_rmc_and_gll_mode_indicators(mode, fix, navigable, dr):
    for data in (rmc(mode=mode), s(f"GPGLL,{POS},120000.00,A,{mode}")):
        e, _ = one(data)
        if not fix:
            assert e.mode == 1
            continue
        assert e.mode >= 2 and e.navigable is navigable and e.dead_reckoning is dr


def test_gsa_mode_1_cancels_a_gga_fix():
    e, _ = one(gga() + s("GPGSA,A,1,,,,,,,,,,,,,99.9,99.9,99.9"))
    assert e.mode == 1


def test_gsa_mode_decides_2d_or_3d():
    assert one(gga(alt="") + s("GPGSA,A,3,01,02,03,04,,,,,,,,,2.0,1.0,1.5"))[0].mode == 3
    assert one(gga(alt=""))[0].mode == 2
    assert one(gga())[0].mode == 3


def test_conflicting_positions_take_the_gga_and_are_counted():
    # ~3 m apart (0.0016' of latitude); GLL first, then RMC, then GGA.
    data = (s("GPGLL,5213.1455,N,02100.6511,E,120000.00,A,A") + rmc(pos="5213.1423,N,02100.6511,E")
            + gga())
    e, m = one(data)
    assert e.lat_deg == pytest.approx(52 + 13.1439 / 60, abs=1e-9)
    assert m.conflicts == 1 and e.conflict_m == pytest.approx(5.9, abs=0.2)
    # agreeing to the receivers' precision (0.0001' ~ 0.2 m): no conflict
    e, m = one(rmc(pos="5213.1440,N,02100.6511,E") + gga())
    assert m.conflicts == 0 and e.conflict_m == 0.0


@pytest.mark.parametrize("text,want", [("99.0", None), ("99.99", None), ("0.0", None),
                                       ("90.0", None), ("89.99", 89.99), ("0.01", 0.01),
                                       ("1.2", 1.2)])
def test_hdop_outside_the_valid_range_is_unknown(text, want):
    assert one(gga(hdop=text))[0].hdop == want


def test_position_error_from_gst_and_pgrme():
    e, _ = one(gga() + s("GPGST,120000.00,16.1,22.2,10.2,2.0,3.0,4.0,1.4"))
    assert e.herr_m == pytest.approx(5.0)
    e, _ = one(gga() + s("PGRME,15.0,M,22.5,M,27.0,M"))
    assert epoch_to_fix(e, "b1", 0.0).herr_m == 15.0
    assert one(gga())[0].herr_m is None


def test_ais_is_counted_as_ais_not_junk():
    dec = NmeaDecoder()
    out = dec.feed(b"!AIVDM,1,1,,B,13aDp<PP000IwSlN?Wm@0?wN2<1T,0*29\r\n"
                   + s("AIVDO,1,1,,,B5NJ;PP005l4ot5Isbl03wsUkP06,0").replace(b"$", b"!") + gga())
    assert len(out) == 1 and dec.ais == 2
    assert sum(dec.dropped.values()) == 0
    assert dec.sentences == {"!AIVDM": 1, "!AIVDO": 1, "GPGGA": 1}


def test_heading_from_ths_and_pashr_and_water_speed_from_vhw(tmp_path):
    cap = tmp_path / "hdg.log"
    cap.write_bytes(s("IIVHW,,T,,M,4.0,N,7.4,K") + s("GPTHS,123.4,A") + s("GPTHS,200.0,V")
                    + s("PASHR,120000.000,271.5,T,1.2,-0.5,0.01,0.1,0.1,0.2,1,1")
                    + s("GPTHS,10.0,S"))
    h = Harness(heading.HeadingOp, {"replay": str(cap), "speed": 100.0}).start()
    try:
        got = h.wait_published("heading", 2)
        h.advance(1.0)
    finally:
        h.stop()
    assert [g.heading_deg for g in got] == [123.4, 271.5] and all(g.true for g in got)
    assert got[0].water_speed_mps == pytest.approx(4.0 * 1852 / 3600)
    assert h.op.invalid == 2


def test_pilot_navigates_only_on_navigable_fixes():
    from operators.control.pilot import Pilot, PilotParams
    from operators.domain.boat import default_boat
    from operators.geodesy import LocalFrame

    p = Pilot(PilotParams(), LocalFrame(59.91, 10.75), default_boat())
    p.on_gps(GpsFix(boat="b1", t=0.0, lat_deg=59.9101, lon_deg=10.75, navigable=False), 0.0)
    assert p.dropped == {"gps": 1} and math.isnan(p.pose.lat_deg)
    p.on_gps(GpsFix(boat="b1", t=0.0, lat_deg=59.9101, lon_deg=10.75), 0.0)
    assert p.pose.lat_deg == pytest.approx(59.9101) and math.isfinite(p.pose.pos_en[1])


def test_gps_driver_publishes_a_cycle_when_the_line_goes_quiet():
    # One cycle and then silence: no later time, no learned ender; the read
    # timeout without a byte publishes it.
    from operators.sensors import gps
    from operators.sim.serial_server import SerialServer
    from tests.sensors.test_sensors_drivers import wait_connections

    with SerialServer() as srv:
        h = Harness(gps.Gps, {"port": srv.url}).start()
        try:
            wait_connections(h, srv, 1)
            srv.write(rmc() + gga())
            got = h.wait_published("fix", 1, timeout_s=10)
        finally:
            h.stop()
    assert got[0].speed_mps == pytest.approx(5.0 * 1852 / 3600) and got[0].mode == 3
