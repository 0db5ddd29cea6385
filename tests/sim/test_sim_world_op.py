"""World operator end to end: the emulated devices over real socket:// connections,
read with the project's own drivers and parsers; the paced clock; commands and injections."""

import math
import threading
import time

import numpy as np
import pytest
import serial

from oboat import messages as m
from oboat.harness import Harness
from oboat.testing import wait_until
from oboat.operator import MissionContext, ParamError
from operators.domain.area import make_lake
from operators.domain.boat import load_boat
from operators.sensors.ezo import EzoFramer
from operators.sensors.modbus import TurbidityProbe
from operators.sensors.nmea import Dbt, Gga, Hdt, NmeaDecoder, Rmc, Rot
from operators.sensors.proprietary import BatteryTelemetry, EscTelemetry, Ping, \
    build_pothr, decode_proprietary
from operators.sim.world_op import DEFAULT_PORTS, WorldOp

EPHEMERAL = {k: 0 for k in DEFAULT_PORTS}


def start(**params):
    base = {"devices": EPHEMERAL, "paced": False}
    base.update(params)
    return Harness(WorldOp, base, seed=11, mission=MissionContext(seed=11, area="small")).start()


def open_url(url):
    return serial.serial_for_url(url, timeout=0.2)


def read_records(port, want, max_reads=100):
    """Decode NMEA from a port until every type in ``want`` was seen (bounded reads)."""
    dec = NmeaDecoder()
    seen = []
    for _ in range(max_reads):
        for rec in dec.feed(port.read(4096)):
            rec = decode_proprietary(rec) if hasattr(rec, "kind") else rec
            if rec is not None:
                seen.append(rec)
        if all(any(isinstance(r, t) for r in seen) for t in want):
            return seen
    raise AssertionError(f"only saw {sorted({type(r).__name__ for r in seen})}")


@pytest.fixture
def world():
    h = start()
    yield h
    h.stop()


def test_streams_gps_heading_sonar_over_sockets(world):
    urls = world.op.device_urls["b1"]
    assert set(urls) == set(DEFAULT_PORTS)
    gps, hdg, snr = open_url(urls["gps"]), open_url(urls["heading"]), open_url(urls["sonar"])
    try:
        world.op.run_for(0.05)  # let the servers accept the clients
        for _ in range(10):
            world.op.run_for(1.0)
            if all(s.in_waiting for s in (gps, hdg, snr)):
                break
        recs = read_records(gps, [Gga, Rmc])
        w = world.op.world
        pose = w.pose("b1")
        gga = [r for r in recs if isinstance(r, Gga)][-1]
        e, n = w.frame.to_local(gga.lat_deg, gga.lon_deg)
        assert gga.quality == 1 and math.hypot(e - pose.east_m, n - pose.north_m) < 12.0
        h = [r for r in read_records(hdg, [Hdt, Rot]) if isinstance(r, Hdt)][-1]
        assert abs((h.heading_deg - pose.heading_deg + 180) % 360 - 180) < 0.2
        recs = read_records(snr, [Dbt, Ping])
        dbt = [r for r in recs if isinstance(r, Dbt)][-1]
        assert abs(dbt.depth_m - w.depth_below_transducer_m("b1")) < 0.3
        ping = [r for r in recs if isinstance(r, Ping)][-1]
        k = int(np.argmax(ping.amplitude_db))
        assert abs((k + 0.5) * ping.bin_m - w.bottom_depth_m("b1")) < 0.3
    finally:
        for s in (gps, hdg, snr):
            s.close()


def test_probes_answer_with_the_water_at_the_boat(world):
    urls = world.op.device_urls["b1"]
    w = world.op.world
    truth = w.water("b1")
    for kind, key, tol in (("ph", "ph", 0.1), ("do", "do_mgl", 0.3), ("rtd", "temp_c", 0.3),
                           ("ec", "ec_us_cm", 0.1 * truth["ec_us_cm"])):
        with open_url(urls[kind]) as port:
            port.write(b"C,0\r")
            port.write(b"R\r")
            fr = EzoFramer()
            values = []
            for _ in range(20):
                values += [r for r in fr.feed(port.read(64)) if r.values]
                if values:
                    break
            assert values, kind
            assert abs(values[-1].values[0] - truth[key]) < tol, kind
    probe = TurbidityProbe(urls["turbidity"], timeout_s=0.5)
    try:
        r = probe.read()
        assert r is not None and abs(r.turbidity_ntu - truth["turbidity_ntu"]) < 0.1 * truth["turbidity_ntu"] + 0.2
    finally:
        probe.close()


def test_motor_controller_drives_the_boat_and_reports_a_failure(world):
    w = world.op.world
    with open_url(world.op.device_urls["b1"]["motor"]) as port:
        port.write(build_pothr(1, [10.0, -10.0, 0.0]))
        recs = read_records(port, [EscTelemetry, BatteryTelemetry])
        esc = {r.index: r for r in recs if isinstance(r, EscTelemetry)}
        assert esc[0].rpm > 1000 and esc[1].rpm < -1000 and esc[2].rpm == 0
        world.op.run_for(10.0)
        assert w.pose("b1").speed_mps > 1.4
        world.feed("inject", m.Event(boat="b1", t=10.0, kind="fail_thruster", text="0"))
        port.write(build_pothr(2, [10.0, -10.0, 0.0]))
        recs = read_records(port, [EscTelemetry])
        esc = {r.index: r for r in recs if isinstance(r, EscTelemetry)}
        assert esc[0].rpm == 0 and esc[0].current_a < 0.1 and esc[1].rpm < -1000


def test_with_an_emulated_motor_controller_commands_come_only_through_it():
    h = start(devices={**{k: -1 for k in DEFAULT_PORTS}, "motor": 0})
    try:
        assert "thrusters" not in WorldOp.inputs_for(h.op.params)
        with pytest.raises(KeyError, match="no input 'thrusters'"):
            h.feed("thrusters", m.ThrusterCommand(boat="b1", t=0.0, thrust_n=[10.0, -10.0, 0.0]))
    finally:
        h.stop()
    assert "thrusters" in WorldOp.inputs_for(
        WorldOp.decode_params({"devices": {"motor": -1}}))


def test_zenoh_thruster_commands_truth_and_bad_input():
    h = start(devices={k: -1 for k in DEFAULT_PORTS})
    try:
        assert h.op.device_urls["b1"] == {}
        h.feed("thrusters", m.ThrusterCommand(boat="b1", t=0.0, thrust_n=[10.0, -10.0, 0.0]))
        h.feed("thrusters", m.ThrusterCommand(boat="b9", t=0.0, thrust_n=[20.0, 20.0, 20.0]))
        h.feed("thrusters", m.ThrusterCommand(boat="b1", t=0.0, thrust_n=[1.0]))
        h.feed("inject", m.Event(boat="b1", t=0.0, kind="sink", text=""))
        h.feed("inject", m.Event(boat="b1", t=0.0, kind="fail_thruster", text="x"))
        assert h.op.dropped == {"cmd/thrusters": 1, "sim/inject": 2}
        h.op.run_for(20.0)
        truth = h.published["truth"]
        assert len(truth) == 41 and all(isinstance(t, m.TruePose) for t in truth)
        full_wh = load_boat().battery.capacity_wh
        assert truth[-1].speed_mps > 1.4 and truth[-1].energy_wh < full_wh
        assert [round(t.t, 6) for t in truth[:3]] == [0.0, 0.5, 1.0]
        clock = h.published["clock"]
        assert clock[0].t == 0.0 and math.isclose(clock[-1].t, 20.0)
    finally:
        h.stop()
    assert h.published["clock"][-1].running is False


def test_paced_loop_advances_mission_time_at_speedup():
    h = start(paced=True, speedup=200.0, devices={k: -1 for k in DEFAULT_PORTS})
    try:
        ticks = h.wait_published("clock", 30, timeout_s=20.0)
        ts = [t.t for t in ticks]
        assert all(b >= a for a, b in zip(ts, ts[1:]))  # never backwards
        assert ts[-1] > 1.0 and ticks[-1].speedup == 200.0 and ticks[-1].running
    finally:
        h.stop()
    assert h.published["clock"][-1].running is False


def test_paced_world_waits_for_a_late_stream_and_lets_a_silent_one_go():
    h = start(paced=True, speedup=100.0, devices={k: -1 for k in DEFAULT_PORTS},
              wait_for={"sensor/heading": 0.5}, release_wall_s=1.5)
    world = h.op
    try:
        heading = lambda t: m.Heading(boat="b1", t=t, heading_deg=0.0)  # noqa: E731
        wait_until(lambda: world.world.t_s > 2.0, 10.0, what="the world running")
        h.feed("follow:sensor/heading", heading(world.world.t_s), key="oboat/b1/sensor/heading")
        # Not fed again: the world stops 0.5 s after it, and says so with a speed-0 tick.
        wait_until(lambda: world._stalled, 5.0, what="the world waiting")
        held_at = world.world.t_s
        wait_until(lambda: h.published["clock"][-1].speedup == 0.0, 5.0, what="a speed-0 tick")
        assert world.late_stream(time.monotonic()) == "b1/sensor/heading"
        assert world.world.t_s == held_at
        # Another boat's stream, or one the world does not follow, changes nothing.
        h.feed("follow:sensor/heading", heading(held_at), key="oboat/b7/sensor/heading")
        assert world._stalled and world.world.t_s == held_at
        # The stream speaks while the world waits: caught up, even stamped by a
        # clock that lagged (the world sends nothing newer while it waits).
        n = len(h.published["clock"])
        h.feed("follow:sensor/heading", heading(held_at - 3.0), key="oboat/b1/sensor/heading")
        wait_until(lambda: world.world.t_s >= held_at + 0.5, 5.0, what="the world running again")
        assert any(c.speedup == 100.0 and c.t >= held_at for c in h.published["clock"][n:])
        # Silent from now on: waited for, then let go after release_wall_s of wall time.
        wait_until(lambda: world.released, 10.0, what="the silent stream let go")
        assert world.released == {"b1/sensor/heading": 1}
        assert world.waits == {"b1/sensor/heading": 2}
        t_released = world.world.t_s
        wait_until(lambda: world.world.t_s > t_released + 5.0, 5.0, what="running without it")
        assert world.late_stream(time.monotonic()) is None
    finally:
        h.stop()
    assert world.wait_wall_s > 1.5


def test_a_stream_that_answered_its_device_gets_the_next_bytes_while_the_world_waits():
    # A heading driver whose clock lags its ticks by 3 s: it answers every sentence
    # the world sends, stamped 3 s behind, before the world looks again (at 5x the
    # world steps every 20 ms). Judged by stamps alone the world would wait for a
    # message that cannot come (it sends nothing while it waits) until it let the
    # heading go; here release_wall_s is far past the test's deadline.
    ports = {k: -1 for k in DEFAULT_PORTS} | {"heading": 0}
    h = start(paced=True, speedup=5.0, devices=ports,
              wait_for={"sensor/heading": 0.5}, release_wall_s=600.0)
    world = h.op
    port = open_url(world.device_urls["b1"]["heading"])
    answering = True

    def driver():
        while answering:
            if port.read(4096):
                h.feed("follow:sensor/heading",
                       m.Heading(boat="b1", t=max(0.0, world.world.t_s - 3.0), heading_deg=0.0),
                       key="oboat/b1/sensor/heading")

    reader = threading.Thread(target=driver, daemon=True)
    try:
        reader.start()
        wait_until(lambda: world._followed, 10.0, what="the heading followed")
        t0 = world.world.t_s
        wait_until(lambda: world.world.t_s > t0 + 10.0, 20.0, what="the world running on")
        assert world.released == {} and world.creeps > 0
        # A driver that stops answering is still waited for.
        answering = False
        reader.join(5.0)
        wait_until(lambda: world._stalled and world.late_stream(time.monotonic())
                   == "b1/sensor/heading", 10.0, what="the world waiting for the silent driver")
        held_at, n = world.world.t_s, len(h.published["clock"])
        wait_until(lambda: len(h.published["clock"]) > n + 3, 5.0, what="ticks while waiting")
        assert world.world.t_s == held_at and h.published["clock"][-1].speedup == 0.0
        assert world.released == {}
    finally:
        answering = False
        port.close()
        h.stop()


def test_wait_for_streams_are_not_followed_unpaced_or_in_lockstep():
    paced = WorldOp.inputs_for(WorldOp.decode_params({}))
    follow = {k: i for k, i in paced.items() if k.startswith("follow:")}
    assert {i.key for i in follow.values()} == {
        "oboat/*/sensor/heading", "oboat/*/sensor/gps", "oboat/*/sensor/thrusters",
        "oboat/*/cmd/thrusters"}
    assert all(i.pacing and i.type is m.Header for i in follow.values())
    assert not any(k.startswith("follow:") for k in WorldOp.inputs_for(
        WorldOp.decode_params({"paced": False})))


@pytest.mark.parametrize("bad, match", [
    ({"wait_for": {"oboat/b1/sensor/gps": 1.0}}, "not one key under"),
    ({"wait_for": {"sensor/*": 1.0}}, "not one key under"),
    ({"wait_for": {"Sensor/GPS": 1.0}}, "bad key"),
    ({"wait_for": {"sensor/gps": 0.0}}, "wait_for.sensor/gps: lag must be > 0"),
    ({"release_wall_s": -1.0}, "release_wall_s must be > 0"),
])
def test_bad_wait_for_is_specific(bad, match):
    with pytest.raises(Exception, match=match):
        Harness(WorldOp, bad)


def test_fleet_world_serves_each_boat():
    h = start(boats=["b1", "b2"], devices={**{k: -1 for k in DEFAULT_PORTS}, "gps": 0})
    try:
        urls = h.op.device_urls
        assert set(urls) == {"b1", "b2"} and urls["b1"]["gps"] != urls["b2"]["gps"]
        h.op.run_for(1.0)
        assert {t.boat for t in h.published["truth"]} == {"b1", "b2"}
    finally:
        h.stop()


def test_bad_params_are_specific():
    with pytest.raises(Exception, match="speedup"):
        Harness(WorldOp, {"speedup": 0})
    with pytest.raises(Exception, match="port"):
        Harness(WorldOp, {"devices": {"gps": 70000}})
    with pytest.raises(Exception, match="unknown field `lake`"):  # the lake is mission.area
        Harness(WorldOp, {"lake": "small"})


def test_the_lake_is_the_missions_area():
    h = start()
    try:
        assert h.op.world.area.name == "small" and h.op.world.area.polygon.equals(
            make_lake("small", 11).polygon)
    finally:
        h.stop()
    with pytest.raises(ParamError, match="no survey area declared"):
        WorldOp.check(WorldOp.decode_params({}), MissionContext(seed=11))
