"""The recorder operator: with the harness, then end to end on the in-process router."""

import numpy as np
import pytest

from oboat import codec
from oboat.harness import Harness
from oboat.messages import ClockTick, Depth, FishEvent, GpsFix, Heading, ThrusterCommand, WaterSample
from oboat.testing import running, wait_until
from operators.recorder.recorder_op import Recorder
from operators.recorder.store import MissionStore
from tests.recorder.synth_messages import random_message


def test_recorder_stores_what_it_receives_and_skips_excluded_keys(tmp_path):
    path = tmp_path / "out" / "lake.db"
    h = Harness(Recorder, {"path": str(path), "flush_s": 0.05}, seed=7).start()
    rng = np.random.default_rng(11)
    sent = []
    for i in range(60):
        m = random_message(rng, boat="b1")
        key = f"oboat/b1/sensor/k{i % 5}"
        h.feed("all", m, key)
        sent.append((key, m))
    h.feed("all", ClockTick(boat="b1", t=1.0, speedup=30.0), "oboat/b1/sim/clock")
    h.feed("all", random_message(rng), "oboat/b1/op/planner/shore")
    h.feed("all", sent[0][1], sent[0][0])  # re-delivered
    h.stop()
    st = MissionStore(path, readonly=True)
    assert st.count() == 60
    assert st.count("ClockTick", key="oboat/b1/sim/clock") == 0
    assert st.count(key_glob="oboat/b1/op/*") == 0
    for key, m in sent:
        assert m in st.messages(type(m).__name__, key=key)
    assert st.mission()["name"] == "lake" and st.mission()["seed"] == 7
    op = h.op
    assert sum(op.counts.values()) == 61 and op.skipped == 2
    assert op.writer.duplicates == 1 and op.writer.committed == 60


def test_include_and_exclude_params_choose_keys(tmp_path):
    path = tmp_path / "m.db"
    h = Harness(Recorder, {"path": str(path), "include": ["sensor/**"], "exclude": ["sensor/sonar"]}).start()
    h.feed("all", GpsFix(boat="b1", t=1.0, lat_deg=1.0, lon_deg=2.0), "oboat/b1/sensor/gps")
    h.feed("all", Depth(boat="b1", t=1.0, depth_m=3.0), "oboat/b1/sensor/sonar")
    h.feed("all", WaterSample(boat="b1", t=1.0, ph=7.0), "oboat/b1/state/water")
    h.stop()
    assert MissionStore(path).counts_by_type() == {"GpsFix": 1}


def test_types_keep_only_the_named_message_types_on_the_included_keys(tmp_path):
    path = tmp_path / "m.db"
    h = Harness(Recorder, {"path": str(path), "include": ["sensor/**"],
                           "types": ["FishEvent", "GpsFix"]}).start()
    h.feed("all", GpsFix(boat="b1", t=1.0, lat_deg=1.0, lon_deg=2.0), "oboat/b1/sensor/gps")
    h.feed("all", Depth(boat="b1", t=1.0, depth_m=3.0), "oboat/b1/sensor/sonar")
    h.feed("all", FishEvent(boat="b1", t=2.0, depth_m=2.0), "oboat/b1/sensor/sonar")
    h.feed("all", FishEvent(boat="b1", t=3.0, depth_m=2.0), "oboat/b1/habitat/fish")
    h.stop()
    assert MissionStore(path).counts_by_type() == {"GpsFix": 1, "FishEvent": 1}
    assert h.op.skipped == 2


@pytest.mark.parametrize("bad,match", [
    ({"types": ["WaterSample", "Nope"]}, "types: not catalogue message types: Nope"),
    ({"flush_s": 0}, "flush_s"), ({"max_rows": 0}, "max_rows"), ({"path": ""}, "path"),
    ({"lockstep_flush_s": 0}, "lockstep_flush_s"), ({"lockstep_max_rows": 0}, "lockstep_max_rows"),
    ({"include": []}, "include"), ({"exclude": ["Bad Key"]}, "bad key pattern"),
])
def test_bad_params_are_rejected_with_the_field_named(bad, match):
    with pytest.raises(Exception, match=match):
        Recorder.decode_params(bad)


def test_unknown_param_is_rejected():
    with pytest.raises(Exception, match="nope"):
        Recorder.decode_params({"nope": 1})


def test_end_to_end_every_published_message_is_stored(tmp_path, router):
    path = tmp_path / "e2e.db"
    client = router.client()
    pubs = {k: client.declare_publisher(f"oboat/b1/{k}") for k in
            ("sensor/gps", "sensor/water", "sensor/sonar", "sim/clock")}
    with running(router, Recorder, name="recorder", params={"path": str(path), "flush_s": 0.05}):
        reader = MissionStore(path, readonly=True)
        probe = FishEvent(boat="b1", t=-1.0, note="probe")
        # Re-publish the probe until it lands: identical copies are stored once.
        wait_until(lambda: (pubs["sensor/sonar"].put(codec.encode(probe)), reader.count() == 1)[1],
                   10, interval_s=0.05, what="subscription live")
        n = 300
        for i in range(n):
            t = float(i)
            pubs["sensor/gps"].put(codec.encode(GpsFix(boat="b1", t=t, lat_deg=59.9 + i * 1e-5, lon_deg=10.7)))
            pubs["sensor/water"].put(codec.encode(WaterSample(boat="b1", t=t, ph=7.0 + i / 1000)))
            pubs["sensor/sonar"].put(codec.encode(Depth(boat="b1", t=t, depth_m=2.0)))
            pubs["sim/clock"].put(codec.encode(ClockTick(boat="b1", t=t, speedup=1.0)))
        pubs["sensor/water"].put(b"\xc1 not msgpack")  # dropped by the runtime, never a crash
        # Live: readers see the rows while the recorder still runs (WAL).
        wait_until(lambda: reader.count() == 1 + 3 * n, 20, what="all messages committed")
    st = MissionStore(path, readonly=True)
    assert st.counts_by_type() == {"Depth": n, "FishEvent": 1, "GpsFix": n, "WaterSample": n}
    assert [m.t for m in st.messages("WaterSample")] == [float(i) for i in range(n)]
    assert st.last("GpsFix").t == n - 1


def test_include_patterns_are_the_subscriptions(tmp_path, router):
    # Without "**" among the patterns, keys outside them never reach the
    # recorder's process: the runtime counts nothing received on them.
    path = tmp_path / "shore.db"
    client = router.client()
    pubs = {k: client.declare_publisher(f"oboat/b1/{k}") for k in
            ("sensor/gps", "sensor/heading", "plan/stage1", "cmd/thrusters")}
    params = {"path": str(path), "flush_s": 0.05, "include": ["sensor/gps", "plan/**"]}
    assert set(Recorder.inputs_for(Recorder.decode_params(params))) == {"all", "all_1"}
    with running(router, Recorder, name="recorder", params=params) as node:
        reader = MissionStore(path, readonly=True)

        def put_all(t):
            pubs["sensor/gps"].put(codec.encode(GpsFix(boat="b1", t=t, lat_deg=1.0, lon_deg=2.0)))
            pubs["sensor/heading"].put(codec.encode(Heading(boat="b1", t=t, heading_deg=9.0)))
            pubs["plan/stage1"].put(codec.encode(FishEvent(boat="b1", t=t, note="plan-key")))
            pubs["cmd/thrusters"].put(codec.encode(ThrusterCommand(boat="b1", t=t, thrust_n=[1.0])))

        wait_until(lambda: (put_all(-1.0), reader.count() >= 2)[1], 10, interval_s=0.05,
                   what="subscriptions live")
        for i in range(50):
            put_all(float(i))
        wait_until(lambda: reader.count() >= 102, 10, what="every fix and plan stored")
        received = dict(node.received)
    assert received.get("oboat/b1/sensor/heading", 0) == 0
    assert received.get("oboat/b1/cmd/thrusters", 0) == 0
    assert received["oboat/b1/sensor/gps"] >= 51 and received["oboat/b1/plan/stage1"] >= 51
    assert MissionStore(path, readonly=True).counts_by_type() == {"GpsFix": 51, "FishEvent": 51}
