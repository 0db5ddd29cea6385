"""Ping2 (Ping1D) framing through bluerobotics-ping, the emulator, the driver, and fish
detected from its profiles on the simulator's small lake."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from oboat.harness import Harness
from oboat.messages import Depth, EchoPing
from oboat.operator import MissionContext
from oboat.testing import wait_until
from operators.habitat.detect import DetectParams, FishDetector
from operators.sensors import ping1d, ping2
from operators.sim.devices import Ping2Emulator
from operators.sim.serial_server import SerialServer
from operators.sim.sonar import schools_in_beam
from operators.sim.world_op import DEFAULT_PORTS, WorldOp
from tests.sensors.test_sensors_fuzz import FUZZ


def profile(**kw) -> bytes:
    fields = dict(distance=4200, confidence=93, transmit_duration=50, ping_number=7,
                  scan_start=0, scan_length=6000, gain_setting=3, profile_data=bytes(range(200)))
    fields.update(kw)
    return ping1d.build_message(ping1d.PROFILE, **fields)


def test_frame_layout_and_checksum():
    msg = ping1d.build_request(ping1d.PROFILE)
    # 'B' 'R', payload 2, id 6 (general_request), src 0, dst 0, payload 1300, checksum
    assert msg[:8] == b"BR\x02\x00\x06\x00\x00\x00" and msg[8:10] == (1300).to_bytes(2, "little")
    assert int.from_bytes(msg[10:], "little") == sum(msg[:10]) & 0xFFFF


def test_any_chunking_and_resynchronisation():
    good = profile()
    stream = b"junkBR\x00" + good + b"\x00B" + good + good[:-1] + bytes([good[-1] ^ 1]) + good
    whole = ping1d.Ping1dFramer()
    want = whole.feed(stream)
    assert [m.name for m in want] == ["profile"] * 3
    assert whole.dropped == {"bad_checksum": 1, "too_long": 1, "unknown_id": 0, "malformed": 0}
    rng = np.random.default_rng(3)
    for _ in range(10):
        f, got, i = ping1d.Ping1dFramer(), [], 0
        while i < len(stream):
            n = int(rng.integers(1, 40))
            got += f.feed(stream[i:i + n])
            i += n
        assert got == want and f.dropped == whole.dropped


def test_unknown_ids_and_bad_lengths_are_counted_not_printed(capsys):
    f = ping1d.Ping1dFramer()
    frame = b"BR\x01\x00\x0f\x27\x00\x00\x05"  # id 9999
    bad_len = b"BR\x01\x00\xbb\x04\x00\x00\x05"  # distance_simple (1211) needs 5 bytes
    out = [frame + (sum(frame) & 0xFFFF).to_bytes(2, "little"),
           bad_len + (sum(bad_len) & 0xFFFF).to_bytes(2, "little")]
    assert f.feed(b"".join(out)) == []
    assert f.dropped["unknown_id"] == 1 and f.dropped["malformed"] == 1
    assert capsys.readouterr().out == ""


def test_profile_to_ping_handles_range_and_gain():
    fields = ping1d.Ping1dFramer().feed(profile(scan_start=1000, scan_length=4000))[0].fields
    p = ping1d.profile_to_ping(fields)
    assert p.bin_m == pytest.approx(0.02) and len(p.amplitude_db) == 50 + 200
    assert p.amplitude_db[50 + 255 - 255] == pytest.approx(-127.5 - ping1d.gain_db(3))
    assert p.amplitude_db[-1] == pytest.approx((199 - 255) * 0.5 - ping1d.gain_db(3))
    # the same echo at two gains: the same dB once the gain is removed
    e = Ping2Emulator()
    e.handle(ping1d.build_continuous_start())
    amp = [-80.0] * 100 + [-45.0] * 3 + [-80.0] * 20 + [-15.0] * 2 + [-80.0] * 25
    got = []
    for g in (2, 5):
        e.handle(ping1d.build_message(1005, gain_setting=g) + ping1d.build_message(1001, scan_start=0,
                                                                                  scan_length=15000))
        m = ping1d.Ping1dFramer().feed(e.sentences(12.3, ping=(0.1, amp)))[0]
        assert m.fields["gain_setting"] == g
        got.append(np.array(ping1d.profile_to_ping(m.fields).amplitude_db))
    unclipped = (got[0] > -120) & (got[1] > -120) & (got[0] < -ping1d.gain_db(5)) \
        & (got[1] < -ping1d.gain_db(5))
    assert unclipped.sum() > 150
    assert np.abs(got[0] - got[1])[unclipped].max() <= 0.5  # one count


def test_emulator_answers_requests_and_refuses_what_it_cannot():
    e, f = Ping2Emulator(), ping1d.Ping1dFramer()
    assert e.sentences(3.0, ping=(0.1, [-80.0] * 150)) == b""  # not streaming yet
    got = f.feed(e.handle(ping1d.build_request(ping1d.PROFILE) + ping1d.build_request(4)
                          + ping1d.build_request(9999) + b"BR\x00\x00\x06\x00\x00\x00\x00\x00"))
    assert [m.name for m in got] == ["profile", "device_information", "nack"]
    assert got[0].fields["distance"] == 3000 and got[0].fields["profile_data_length"] == 200


def test_driver_publishes_depth_and_pings_over_a_socket():
    emu = Ping2Emulator(offset_m=0.0)
    with SerialServer(emu.handle) as srv:
        h = Harness(ping2.Ping2, {"port": srv.url, "min_confidence_pct": 50}).start()
        try:
            wait_until(lambda: emu.streaming, what="the sounder streaming")
            amp = [-80.0] * 40 + [-10.0] * 2 + [-80.0] * 108
            srv.write(emu.sentences(4.05, ping=(0.1, amp)) + emu.sentences(None, ping=(0.1, amp)))
            got = h.wait_published("sonar", 3, timeout_s=10)
        finally:
            h.stop()
    depth, ping, ping2_ = got[:3]
    assert isinstance(depth, Depth) and depth.depth_m == pytest.approx(4.05)
    assert depth.confidence_pct == 100.0
    assert isinstance(ping, EchoPing) and isinstance(ping2_, EchoPing)
    k = int(np.argmax(ping.amplitude_db))
    assert (k + 0.5) * ping.bin_m == pytest.approx(4.1, abs=0.1)
    assert h.op.reader.counts["low_confidence"] == 1  # the ping without a bottom


@FUZZ
@given(st.binary(max_size=300), st.integers(min_value=1, max_value=64), st.booleans())
def test_ping1d_never_raises_and_accepts_only_valid_checksums(data, chunk, with_profile):
    if with_profile:
        data = data[:100] + profile() + data[100:]
    f = ping1d.Ping1dFramer()
    out = []
    for i in range(0, len(data), chunk):
        out += f.feed(data[i:i + chunk])
    for m in out:
        assert m.message_id in ping1d.PING1D_MESSAGES
    if with_profile:
        assert any(m.name == "profile" for m in out) or sum(f.dropped.values()) > 0
    reader = ping2.Ping2Reader()
    for m in out:
        reader.feed(m, "b1", 0.0)


# ------------------------------------------------- fish on the small lake


def test_fish_are_detected_from_ping2_profiles_on_the_small_lake():
    """The world's Ping2 emulation, the driver over a socket, the habitat detector."""
    params = {"devices": {k: 0 for k in DEFAULT_PORTS}, "paced": False,
              "sonar_device": "ping2", "echogram": True, "sonar_period_s": 0.2}
    world = Harness(WorldOp, params, seed=11, mission=MissionContext(seed=11, area="small")).start()
    w = world.op.world
    try:
        url = world.op.device_urls["b1"]["sonar"]
        # The transducer's depth is the (shipped) boat's, as the world's.
        drv = Harness(ping2.Ping2, {"port": url}).start()
        assert drv.op.reader.transducer_depth_m == w.sounder.depth_m
        try:
            dev = world.op.devices["b1"].sonar
            wait_until(lambda: dev.streaming, what="the sounder streaming")
            # Drive over the schools the lake has: 12 m transects at 1 m/s through
            # each school's centre, 5 pings a second.
            n_pings, truth = 0, []
            for i in range(len(w.schools)):
                se, sn = w.schools.positions(w.t_s)
                for x in np.arange(-6.0, 6.0, 0.2):
                    boat = w._boat("b1").state  # the world replaces it every step
                    boat.east_m, boat.north_m = float(se[i] + x), float(sn[i])
                    world.op.run_for(0.2)
                    boat = w._boat("b1").state
                    n_pings += 1
                    hits = schools_in_beam(*w.sounder_en("b1"), w.t_s, w.schools, w.bathymetry,
                                           w.params.sonar, transducer_depth_m=w.sounder.depth_m)
                    truth += [(w.t_s, h.depth_m) for h in hits]
            deadline = time.monotonic() + 60
            while (sum(isinstance(m, EchoPing) for m in drv.published["sonar"]) < n_pings
                   and time.monotonic() < deadline):
                time.sleep(0.05)
            pings = list(drv.published["sonar"])
        finally:
            drv.stop()
    finally:
        world.stop()
    echo = [m for m in pings if isinstance(m, EchoPing)]
    assert len(echo) == n_pings and {m.bin_m for m in echo} == {0.1}
    # the default dataflow's detector settings (the simulator's ring-down reaches 0.9 m)
    det = FishDetector(DetectParams(blanking_m=1.0, noise_window_m=4.0))
    found = []
    for k, m in enumerate(echo):
        found += det.process(float(k), m.amplitude_db, m.bin_m)
    found += det.flush()
    depths = sorted({d for _, d in truth})
    # most detections are at the depth of a school that was in the beam
    at_a_school = [min(abs(f.depth_m - d) for d in depths) < 0.4 for f in found]
    assert sum(at_a_school) >= 8, found
    assert sum(at_a_school) >= 2 * (len(found) - sum(at_a_school))


@FUZZ
@given(st.integers(min_value=8, max_value=235), st.integers(min_value=1, max_value=255),
       st.integers(min_value=1, max_value=64))
def test_a_corrupted_payload_or_checksum_is_dropped_and_counted(at, flip, chunk):
    frame = bytearray(profile())
    frame[at] ^= flip  # payload or checksum bytes: the sum no longer matches
    data = bytes(frame) + profile()
    f = ping1d.Ping1dFramer()
    out = [m for i in range(0, len(data), chunk) for m in f.feed(data[i:i + chunk])]
    assert [m.name for m in out] == ["profile"] and out[0].fields["profile_data"] == bytes(range(200))
    assert f.dropped == {"bad_checksum": 1, "too_long": 0, "unknown_id": 0, "malformed": 0}


def test_the_transducer_depth_is_the_missions_boats_unless_given(tmp_path):
    from operators.domain.boat import resolve_boat_path

    deep = tmp_path / "deep.yaml"
    deep.write_text(resolve_boat_path(None).read_text().replace("depth_m: 0.1", "depth_m: 0.45"))
    mission = MissionContext(boat=str(deep))
    drv = Harness(ping2.Ping2, {"port": "loop://"}, mission=mission).start()
    try:
        assert drv.op.reader.transducer_depth_m == 0.45
    finally:
        drv.stop()
    drv = Harness(ping2.Ping2, {"port": "loop://", "transducer_depth_m": 0.2}, mission=mission).start()
    try:
        assert drv.op.reader.transducer_depth_m == 0.2
    finally:
        drv.stop()
