"""EZO and Modbus parsers/drivers, emulators, the serial server and the sensor operators."""

from __future__ import annotations

import math
import random
import time

import pytest
import serial

from oboat.harness import Harness
from oboat.messages import Depth, EchoPing, FishEvent, ThrusterCommand
from operators.sensors import gps, heading, sonar, thrusters, water
from operators.sensors.ezo import (
    EzoFramer, EzoProbe, cmd_output, cmd_read_compensated, parse_reply, reading_from_values,
)
from operators.sensors.modbus import (
    ModbusError, ModbusException, TurbidityProbe, build_read_request, crc16_modbus,
    parse_read_response, with_crc,
)
from operators.sensors.nmea import NmeaDecoder
from operators.sensors.proprietary import decode_amplitudes, decode_proprietary
from operators.sensors.stream import replay_schedule
from operators.sim.devices import (
    EzoEmulator, HeadingEmulator, ModbusTurbidityEmulator, MotorControllerEmulator,
    NmeaGpsEmulator, SonarEmulator, encode_amplitudes,
)
from operators.sim.serial_server import SerialServer
from tests.sensors.gpsd_chk import DATA_DIR


class EmulatedPort:
    """A pyserial-like port wired to an emulator's ``handle`` (no sockets)."""

    def __init__(self, handle):
        self.handle, self.rx = handle, bytearray()
        self.in_waiting = 0
        self.timeout = 0.1  # pyserial's attribute; reads here never wait

    def write(self, data):
        self.rx += self.handle(data)
        self.in_waiting = len(self.rx)

    def read(self, n=1):
        out = bytes(self.rx[:n])
        del self.rx[:n]
        self.in_waiting = len(self.rx)
        return out

    def reset_input_buffer(self):
        self.rx.clear()
        self.in_waiting = 0

    def close(self):
        pass


def probe_on(emulator, kind, **kw):
    return EzoProbe("emulated://", kind, open_port=lambda *a: EmulatedPort(emulator.handle),
                    reply_timeout_s=0.3, **kw)


# ------------------------------------------------------------------ EZO


def test_ezo_reply_kinds():
    assert parse_reply("7.82") .values == (7.82,)
    assert parse_reply("1413,765,0.70,1.000").values == (1413, 765, 0.70, 1.0)
    for text, kind in [("*OK", "ok"), ("*ER", "error"), ("*OV", "overvolt"), ("*UV", "undervolt"),
                       ("*RS", "reset"), ("*RE", "ready"), ("*SL", "sleep"), ("*WA", "wake"),
                       ("*DONE", "done"), ("?I,pH,2.16", "info"), ("7.x", "invalid"),
                       ("", "invalid"), ("nan", "invalid")]:
        assert parse_reply(text).kind == kind, text
    f = EzoFramer()
    assert [r.kind for r in f.feed(b"7.8") + f.feed(b"2\r*OK\r")] == ["value", "ok"]


def test_ezo_commands_and_values():
    assert cmd_read_compensated(19.5) == b"RT,19.50\r"
    assert cmd_output("TDS", True) == b"O,TDS,1\r"
    with pytest.raises(ValueError):
        cmd_read_compensated(float("nan"))
    r = reading_from_values("ec", (1413.0, 765.0, 0.7, 1.0))
    assert (r.ec_us_cm, r.tds_ppm, r.salinity_psu, r.specific_gravity) == (1413.0, 765.0, 0.7, 1.0)
    with pytest.raises(ValueError):
        reading_from_values("ph", (15.0,))
    with pytest.raises(ValueError):
        reading_from_values("rtd", (-1023.0,))


@pytest.mark.parametrize("kind,value,field", [("ph", 7.25, "ph"), ("do", 8.4, "do_mgl"),
                                              ("ec", 850.0, "ec_us_cm"), ("rtd", 17.3, "temp_c")])
def test_ezo_probe_reads_each_kind_with_compensation(kind, value, field):
    emu = EzoEmulator(kind, lambda: value)
    probe = probe_on(emu, kind)
    r = probe.read(temp_c=15.5)
    assert getattr(r, field) == pytest.approx(value, abs=0.01)
    assert not emu.continuous_on and emu.response_codes
    if kind == "rtd":
        assert emu.commands[-1] == "R"
    else:
        assert emu.commands[-1] == "RT,15.50" and emu.compensation_c == 15.5
    if kind == "ec":
        assert r.tds_ppm == pytest.approx(0.54 * value, abs=0.01)
    assert probe.counts["readings"] == 1


def test_ezo_probe_counts_errors_faults_timeouts_and_reconnects():
    emu = EzoEmulator("ph", lambda: 7.0)
    probe = probe_on(emu, "ph")
    emu.fault = "*OV"
    assert probe.read() is None and probe.counts["faults"] == 1
    emu.fault = None
    emu.silent = True
    assert probe.read() is None and probe.counts["timeouts"] == 1
    emu.silent = False
    assert probe.read().ph == 7.0
    # an unknown command answer (*ER) is counted as an error
    p2 = EzoProbe("x", "ph", open_port=lambda *a: EmulatedPort(lambda d: b"*ER\r"),
                  reply_timeout_s=0.2)
    assert p2.read() is None and p2.counts["errors"] == 1

    def refuse(*a):
        raise serial.SerialException("no such port")

    p3 = EzoProbe("/dev/nothing", "ph", open_port=refuse)
    assert p3.read() is None and p3.read() is None
    assert p3.counts["reconnects"] == 2


def test_ezo_emulator_protocol():
    emu = EzoEmulator("do", lambda: 9.0)
    assert emu.handle(b"C,0\r") == b"*OK\r"
    assert emu.continuous() == b""
    assert emu.handle(b"C,1\r") == b"*OK\r" and emu.continuous() == b"9.00\r"
    assert emu.handle(b"*OK,0\r") == b""
    assert emu.handle(b"R\r") == b"9.00\r"
    assert emu.handle(b"XYZ\r") == b"*ER\r"
    assert emu.handle(b"O,%,1\r") == b"" and emu.handle(b"R\r").startswith(b"9.00,")


# ------------------------------------------------------------------ Modbus


def test_crc_reference_value():
    assert crc16_modbus(bytes.fromhex("010300000001")).to_bytes(2, "little") == b"\x84\x0a"
    assert build_read_request(1, 3, 0, 1) == bytes.fromhex("010300000001840a")


def test_modbus_response_parsing():
    good = with_crc(bytes([1, 3, 4, 0x00, 0x7B, 0xFF, 0xF1]))
    assert parse_read_response(good, 1, 3, 2) == [123, 0xFFF1]
    with pytest.raises(ModbusError):
        parse_read_response(good[:-1] + bytes([good[-1] ^ 1]), 1, 3, 2)
    with pytest.raises(ModbusError):
        parse_read_response(good, 2, 3, 2)
    with pytest.raises(ModbusException) as ei:
        parse_read_response(with_crc(bytes([1, 0x83, 2])), 1, 3, 2)
    assert ei.value.code == 2


def test_modbus_emulator_and_driver():
    emu = ModbusTurbidityEmulator(lambda: 4.56, lambda: -2.34)
    probe = TurbidityProbe("x", open_port=lambda *a: EmulatedPort(emu.handle), timeout_s=0.05)
    r = probe.read()
    assert r.turbidity_ntu == pytest.approx(4.6) and r.temp_c == pytest.approx(-2.3)
    # exception replies
    assert emu.handle(build_read_request(1, 4, 1, 2))[1] == 0x84
    bad_func = with_crc(bytes([1, 6, 0, 0, 0, 1]))
    assert emu.handle(bad_func)[1:3] == bytes([0x86, 1])
    assert emu.handle(build_read_request(2, 3, 0, 2)) == b""   # not our address
    # a silent slave: retries then None, each attempt counted
    emu.silent = True
    assert probe.read() is None and probe.counts["timeouts"] == probe.retries + 1
    exc_probe = TurbidityProbe("x", function=4, address=1, open_port=lambda *a: EmulatedPort(
        lambda d: with_crc(bytes([1, 0x84, 4]))), timeout_s=0.05)
    assert exc_probe.read() is None and exc_probe.counts["exceptions"] == 1


def test_modbus_emulator_resynchronises_after_noise():
    emu = ModbusTurbidityEmulator(lambda: 1.0, lambda: 20.0)
    rng = random.Random(3)
    noise = bytes(rng.randrange(256) for _ in range(5))
    reply = emu.handle(noise + build_read_request(1, 3, 0, 2))
    assert parse_read_response(reply, 1, 3, 2) == [10, 200]


# --------------------------------------------------------- NMEA emulators


def test_gps_emulator_round_trips_through_the_merger():
    rng = random.Random(11)
    emu = NmeaGpsEmulator()
    from operators.sensors.nmea import FixMerger, epoch_to_fix
    dec, m = NmeaDecoder(), FixMerger()
    truth, fixes = [], []
    for k in range(50):
        lat, lon = rng.uniform(-80, 80), rng.uniform(-179, 179)
        spd, crs = rng.uniform(0, 5), rng.uniform(0, 359.9)
        utc = 1.7e9 + k
        truth.append((lat, lon, spd, crs, utc))
        for rec in dec.feed(emu.sentences(utc, lat, lon, spd, crs)):
            fixes += [epoch_to_fix(e, "b1", 0.0) for e in m.add(rec)]
    assert sum(dec.dropped.values()) == 0
    # the first epoch closes when the second starts; from then on GGA (the
    # learned cycle ender) emits each epoch at once, so nothing waits for a flush
    assert len(fixes) == 50 and m.flush() == []
    for (lat, lon, spd, crs, utc), f in zip(truth, fixes):
        assert abs(f.lat_deg - lat) < 1e-8 and abs(f.lon_deg - lon) < 1e-8
        assert f.speed_mps == pytest.approx(spd, abs=1e-3) and f.course_deg == pytest.approx(crs, abs=0.01)
        assert f.utc_s == pytest.approx(utc) and f.mode == 3


def test_sonar_sentences_and_amplitude_encoding():
    amps = [0.0, -0.5, -33.2, -127.5, -300.0]
    assert decode_amplitudes(encode_amplitudes(amps), 5) == [0.0, -0.5, -33.0, -127.5, -127.5]
    data = SonarEmulator().sentences(4.2, 18.5, 1.7e9, fish=[(2.5, -38.0)],
                                     ping=(0.05, [-10.0] * 150))
    assert all(len(ln) <= 256 for ln in data.splitlines())
    recs = NmeaDecoder().feed(data)
    assert [type(r).__name__ for r in recs[:3]] == ["Dpt", "Dbt", "Mtw"]
    fish = decode_proprietary(recs[3])
    assert (fish.depth_m, fish.strength_db) == (2.5, -38.0)
    ping = decode_proprietary(recs[4])
    assert ping.bin_m == 0.05 and ping.amplitude_db == [-10.0] * 150


def test_replay_schedule_paces_by_sentence_time():
    emu = NmeaGpsEmulator()
    data = b"# comment\n" + emu.sentences(100.0, 1, 1, 0, 0) + emu.sentences(102.5, 1, 1, 0, 0)
    sched = list(replay_schedule(data))
    assert [d for d, _ in sched] == [0.0, 0.0, 0.0, 2.5, 0.0, 0.0]
    untimed = list(replay_schedule(b"$HCHDT,1.0,T*00\n$HCHDT,2.0,T*00\n", period_s=0.2))
    assert [d for d, _ in untimed] == [0.2, 0.2]


# --------------------------------------------------------------- operators


def advance_until(h, cond, timeout_s=10.0, step_s=0.5):
    """Advance mission time until ``cond()`` holds (wall-clock deadline)."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError("condition not met")
        h.advance(step_s)
        with h._cv:
            h._cv.wait(0.01)


def replayed(op, params, output: str, n: int, **kw) -> list:
    """The first ``n`` messages a replaying operator publishes on ``output``."""
    h = Harness(op, params, **kw).start()
    try:
        advance_until(h, lambda: len(h.published[output]) >= n)
    finally:
        h.stop()
    return h.published[output]


def test_gps_operator_replays_a_real_capture():
    path = DATA_DIR / "bu353s4.log"
    if not path.exists():
        pytest.skip(f"capture {path} not found")
    h = Harness(gps.Gps, {"replay": str(path), "speed": 10.0}, boat="b7").start()
    try:
        advance_until(h, lambda: len(h.published["fix"]) >= 25)
    finally:
        h.stop()
    fixes = h.published["fix"]
    assert len(fixes) == 25 and all(f.boat == "b7" for f in fixes)
    assert fixes[0].lat_deg == pytest.approx(-37.784788333, abs=1e-6)
    assert fixes[-1].utc_s == pytest.approx(1419995263.0)  # 2014-12-31T03:07:43Z
    assert h.now() >= 24 / 10.0  # paced: 24 s of capture at 10x


def wait_connections(h, srv, n, timeout_s=10.0):
    """Advance mission time (reconnect back-off) until the server saw ``n`` connections."""
    deadline = time.monotonic() + timeout_s
    while srv.connections < n:
        if time.monotonic() > deadline:
            raise TimeoutError(f"{srv.connections} of {n} connections")
        h.advance(0.1)
        with h._cv:
            h._cv.wait(0.02)


def wait_for(h, cond, what, timeout_s=10.0):
    """Wait (wall clock, mission time held) until ``cond()``; raise on the deadline."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        with h._cv:
            h._cv.wait(0.01)


def test_gps_operator_over_a_socket_and_reconnects():
    with SerialServer() as srv:
        h = Harness(gps.Gps, {"port": srv.url, "reconnect_s": 0.1}).start()
        try:
            emu = NmeaGpsEmulator()
            wait_connections(h, srv, 1)
            for k in range(3):
                srv.write(emu.sentences(1.7e9 + k, 10.0, 20.0, 1.0, 45.0))
            h.wait_published("fix", 3, timeout_s=10)
            srv.disconnect_clients()
            wait_connections(h, srv, 2)
            for k in range(3, 6):
                srv.write(emu.sentences(1.7e9 + k, 10.0, 20.0, 1.0, 45.0))
            h.wait_published("fix", 6, timeout_s=10)
        finally:
            h.stop()
    assert h.op.counts["reconnects"] >= 1
    assert [f.utc_s for f in h.published["fix"]] == [1.7e9 + k for k in range(6)]


def test_heading_operator_on_pypilot_capture_and_emulator():
    path = DATA_DIR / "pypilot.log"
    if not path.exists():
        pytest.skip(f"capture {path} not found")
    hs = replayed(heading.HeadingOp, {"replay": str(path), "speed": 100.0}, "heading", 7)
    assert hs[0].heading_deg == pytest.approx(218.634) and not hs[0].true
    assert hs[1].rate_dps == pytest.approx(0.013 / 60)
    with SerialServer() as srv:
        h = Harness(heading.HeadingOp, {"port": srv.url, "variation_deg": 3.0}).start()
        try:
            wait_connections(h, srv, 1)
            srv.write(HeadingEmulator(magnetic=True).sentences(90.0, 2.0, variation_deg=-4.0))
            srv.write(HeadingEmulator().sentences(359.5, -1.0))
            got = h.wait_published("heading", 2)
        finally:
            h.stop()
    assert got[0].heading_deg == pytest.approx(90.0) and got[0].true
    assert got[1].heading_deg == pytest.approx(359.5) and got[1].rate_dps == pytest.approx(2.0)


def test_sonar_operator_publishes_depth_fish_and_pings(tmp_path):
    cap = tmp_path / "sonar.log"
    emu = SonarEmulator()
    cap.write_bytes(emu.sentences(3.5, 19.0, 100.0, fish=[(1.5, -40.0)], ping=(0.1, [-20.0] * 10))
                    + emu.sentences(3.6, 19.1, 101.0))
    got = replayed(sonar.Sonar, {"replay": str(cap), "speed": 50.0}, "sonar", 4)
    kinds = [type(m) for m in got]
    assert kinds == [Depth, FishEvent, EchoPing, Depth]  # DPT wins over DBT: one Depth per ping
    d0, f, p, d1 = got
    assert d0.depth_m == 3.5 and d0.water_temp_c is None and d1.water_temp_c == 19.0
    assert f.depth_m == 1.5 and p.amplitude_db == [-20.0] * 10


def test_water_operator_polls_probes_over_sockets():
    temp = {"c": 12.5}
    emus = {"ph": EzoEmulator("ph", lambda: 7.4), "do": EzoEmulator("do", lambda: 8.8),
            "ec": EzoEmulator("ec", lambda: 500.0), "rtd": EzoEmulator("rtd", lambda: temp["c"])}
    turb = ModbusTurbidityEmulator(lambda: 3.3, lambda: 99.0)
    servers = {k: SerialServer(e.handle).start() for k, e in emus.items()}
    servers["turbidity"] = SerialServer(turb.handle).start()
    try:
        params = {f"{k}_url": s.url for k, s in servers.items()}
        h = Harness(water.WaterOp, params).start()
        try:
            got = h.wait_published("water", 1, timeout_s=10)
        finally:
            h.stop()
    finally:
        for s in servers.values():
            s.close()
    w = got[0]
    assert (w.ph, w.do_mgl, w.ec_us_cm, w.temp_c, w.turbidity_ntu) == (7.4, 8.8, 500.0, 12.5, 3.3)
    assert w.tds_ppm == pytest.approx(270.0)
    assert emus["ph"].compensation_c == 12.5 and emus["do"].commands[-1] == "RT,12.50"


def test_water_operator_rejects_bad_params_and_replays_csv(tmp_path):
    with pytest.raises(Exception, match="period_s"):
        Harness(water.WaterOp, {"period_s": 0})
    csv_path = tmp_path / "w.csv"
    csv_path.write_text("t_s,ph,temp_c\n0,7.0,10\n5,7.1,\n")
    a, b = replayed(water.WaterOp, {"replay": str(csv_path)}, "water", 2)
    assert (a.ph, a.temp_c, b.ph, b.temp_c) == (7.0, 10.0, 7.1, None)
    assert b.t - a.t >= 5.0


def test_water_replay_csv_reads_na_cells_extra_variables_and_reports_bad_ones(tmp_path):
    csv_path = tmp_path / "w.csv"
    csv_path.write_text("t_s,ph,temp_c,salinity_psu,lat,lon\n0,7.0,NA,0.2,59.9,10.7\n"
                        "1,x,10,N/A,59.9,10.7\n2,,11,0.3,,\n")
    rows, problems = water.read_replay_csv(str(csv_path))
    assert [r["ph"] for r in rows] == [7.0, None, None]
    assert [r["temp_c"] for r in rows] == [None, 10.0, 11.0]
    assert [r["salinity_psu"] for r in rows] == [0.2, None, 0.3]
    assert "lat" not in rows[0]
    assert any("['lat', 'lon'] ignored" in p for p in problems)
    assert any(p.endswith("w.csv:3: ph 'x' is not a number (left missing)") for p in problems)
    got = replayed(water.WaterOp, {"replay": str(csv_path), "speed": 100.0}, "water", 3)
    assert got[0].extra == {"salinity_psu": 0.2} and got[1].extra == {} and got[1].temp_c == 10.0


def test_thruster_status_goes_out_at_most_every_status_period():
    applied = []
    emu = MotorControllerEmulator(1, applied.append, lambda: [(1000.0, 2.0, 15.0)],
                                  lambda: (15.0, 100.0, 200.0))
    with SerialServer(emu.handle) as srv:
        h = Harness(thrusters.Thrusters, {"port": srv.url, "n_thrusters": 1,
                                          "status_period_s": 1.0}).start()
        try:
            wait_connections(h, srv, 1)
            wait_for(h, lambda: h.op.port is not None, "the port open")
            for i in range(8):  # a command every 0.25 s of mission time, each answered
                h.feed("cmd", ThrusterCommand(boat="b1", t=h.now(), thrust_n=[float(i)]))
                wait_for(h, lambda: len(applied) == i + 1, f"command {i} applied", 5.0)
                h.advance(0.25)
            h.wait_published("battery", 2)
        finally:
            h.stop()
    assert len(applied) == 8
    ts = [st.t for st in h.published["status"]]
    assert 2 <= len(ts) <= 3  # 2 s of answers 0.25 s apart, at most one a second
    assert all(b - a >= 1.0 - 1e-9 for a, b in zip(ts, ts[1:]))


def test_thruster_bridge_round_trip():
    applied = []
    emu = MotorControllerEmulator(
        2, applied.append, lambda: [(1200.0, 3.5, 15.9), (1100.0, 3.1, 15.7)],
        lambda: (15.8, 420.0, 500.0))
    with SerialServer(emu.handle) as srv:
        h = Harness(thrusters.Thrusters, {"port": srv.url, "n_thrusters": 2,
                                          "max_thrust_n": 30.0}).start()
        try:
            wait_connections(h, srv, 1)
            wait_for(h, lambda: h.op.port is not None, "the port open")
            h.feed("cmd", ThrusterCommand(boat="b1", t=0.0, thrust_n=[10.0, -50.0]))
            h.feed("cmd", ThrusterCommand(boat="b1", t=0.0, thrust_n=[1.0]))          # wrong size
            h.feed("cmd", ThrusterCommand(boat="b1", t=0.0, thrust_n=[math.nan, 1.0]))  # not finite
            st = h.wait_published("status", 1)[0]
            bat = h.wait_published("battery", 1)[0]
        finally:
            h.stop()
    assert applied == [[10.0, -30.0]]  # clamped to max_thrust_n
    assert h.op.rejected == 2
    assert st.rpm == [1200.0, 1100.0] and st.current_a == [3.5, 3.1]
    assert st.commanded_n == [10.0, -30.0]  # the batch names the command it answers
    assert st.voltage_v == pytest.approx(15.8)
    assert (bat.voltage_v, bat.energy_wh, bat.capacity_wh) == (15.8, 420.0, 500.0)


def test_a_driver_stopped_mid_read_logs_nothing(caplog):
    # The runtime's order (oboat.runtime.Node.close): the stop flag, stop() closing the
    # port under the read loop, then the threads. The read then failed on the closed
    # socket and logged "'NoneType' object has no attribute 'recv'; reconnecting".
    import logging

    caplog.set_level(logging.WARNING)
    for _ in range(5):
        with SerialServer() as srv:
            h = Harness(gps.Gps, {"port": srv.url}).start()
            wait_connections(h, srv, 1)
            h._stop.set()
            with h.op.lock:
                h.op.stop()
            for th in h._threads:
                th.join(timeout=2.0)
            assert not any(th.is_alive() for th in h._threads)
    assert [r.getMessage() for r in caplog.records] == []
    assert h.op.counts["reconnects"] == 0
