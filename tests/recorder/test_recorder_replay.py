"""Replay: the pure schedule, then the operator on the in-process router."""

import threading
import time
from collections import Counter

import numpy as np
import pytest

from oboat import codec
from oboat.messages import (Battery, ClockTick, Depth, EchoPing, FishEvent, GpsFix, Heading,
                            Metrics, MissionStatus, NavState, Route, StagePlan, ThrusterStatus,
                            WaterSample)
from oboat.testing import running, wait_until
from operators.recorder import replay
from operators.recorder.replay_op import Replay, ReplayParams
from operators.recorder.store import MissionStore
from tests.recorder.synth_messages import random_message

#: Recorded keys and the types they carry; the first group is replayed by default.
REPLAYED = [("sensor/gps", GpsFix), ("sensor/heading", Heading), ("sensor/water", WaterSample),
            ("sensor/sonar", Depth), ("sensor/sonar", FishEvent), ("sensor/sonar", EchoPing),
            ("sensor/battery", Battery), ("sensor/thrusters", ThrusterStatus),
            ("state/nav", NavState)]
PRODUCED = [("cmd/route", Route), ("habitat/metrics", Metrics), ("state/mission", MissionStatus),
            ("plan/stage1", StagePlan), ("sim/clock", ClockTick)]


def _make_store(path, seed: int, n: int = 300, span_s: float = 40.0):
    """A store of ``n`` random b1 messages over ``span_s`` s (some produced keys), plus b2 noise.

    Returns the store path and the (relative key, message) pairs of b1 in time order.
    """
    rng = np.random.default_rng(seed)
    st = MissionStore(path)
    st.set_mission("lake", seed=7, started_t=0.0, boat="b1")
    ts = np.sort(np.round(rng.uniform(0.0, span_s, n), 3))
    written = []
    kinds = REPLAYED + PRODUCED
    for i, t in enumerate(ts):
        key, cls = kinds[i % len(kinds)] if i < len(kinds) else kinds[rng.integers(len(kinds))]
        msg = random_message(rng, cls, boat="b1", t=float(t))
        assert st.insert(msg, f"oboat/b1/{key}")
        written.append((key, msg))
        if i % 10 == 0:
            st.insert(random_message(rng, GpsFix, boat="b2", t=float(t)), "oboat/b2/sensor/gps")
    st.close()
    return path, written


# ------------------------------------------------------------------- pure


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_schedule_is_time_ordered_and_never_holds_produced_keys(tmp_path, seed):
    path, written = _make_store(tmp_path / "m.db", seed)
    st = MissionStore(path, readonly=True)
    skipped = Counter()
    items = replay.read_schedule(st, "b1", replay.DEFAULT_KEYS, skipped)
    st.close()
    want = [(k, msg) for k, msg in written if k.startswith("sensor/") or k == "state/nav"]
    assert [(it.key, it.msg) for it in items] == want
    assert [it.t for it in items] == sorted(it.t for it in items)
    assert all(it.t == it.msg.t for it in items)
    assert sum(skipped.values()) == len(written) - len(want)
    assert set(skipped) <= {k for k, _ in PRODUCED}


def test_schedule_refuses_produced_keys_even_when_asked_and_checks_patterns(tmp_path):
    path, written = _make_store(tmp_path / "m.db", 4)
    st = MissionStore(path, readonly=True)
    items = replay.read_schedule(st, "b1", ("**",))
    assert items and not any(replay.is_produced(it.key) for it in items)
    assert len(items) == sum(1 for k, _ in written if not replay.is_produced(k))
    assert {it.key for it in replay.read_schedule(st, "b1", ("sensor/gps",))} == {"sensor/gps"}
    assert len(replay.read_schedule(st, "b2")) == sum(1 for _ in range(0, 300, 10))
    st.close()
    for bad in [(), ("oboat/b1/sensor/**",), ("Sensor/GPS",)]:
        with pytest.raises(ValueError):
            replay.check_patterns(bad)
    with pytest.raises(ValueError, match="store"):
        ReplayParams()
    with pytest.raises(ValueError, match="speedup"):
        ReplayParams(store="x.db", speedup=0)


def test_pacing_arithmetic_round_trips():
    rng = np.random.default_rng(5)
    for _ in range(50):
        t0, wall0, sp = rng.uniform(0, 1e6), rng.uniform(0, 1e3), rng.uniform(0.5, 500)
        t = t0 + rng.uniform(0, 1e4)
        wall = replay.wall_until_s(t0, wall0, t, sp)
        assert replay.mission_time_s(t0, wall0, wall, sp) == pytest.approx(t, rel=1e-12, abs=1e-6)
    assert replay.mission_time_s(10.0, 5.0, 4.0, 30.0) == 10.0  # never before the start


# --------------------------------------------------------------- operator


def test_replay_publishes_every_recorded_message_in_order_and_drives_the_clock(tmp_path, router):
    path, written = _make_store(tmp_path / "m.db", 6, n=300, span_s=40.0)
    want = [(k, msg) for k, msg in written if not replay.is_produced(k)]
    client = router.client()
    lock = threading.Lock()
    arrivals = []  # (key, decoded message), in arrival order, from one subscriber

    def on_sample(sample):
        try:
            msg = codec.decode(sample.payload.to_bytes())
        except Exception:  # not a catalogue message: keep it visible to the key checks
            msg = None
        with lock:
            arrivals.append((str(sample.key_expr), msg, time.monotonic()))

    sub = client.declare_subscriber("oboat/**", on_sample)
    speedup = 20.0

    def ticks():
        with lock:
            return [(m, w) for k, m, w in arrivals if isinstance(m, ClockTick)]

    with running(router, Replay, name="replay", params={
            "store": str(path), "speedup": speedup, "tail_s": 5.0, "lead_wall_s": 0.3}):
        end_t = want[-1][1].t + 5.0  # the last message, then tail_s
        wait_until(lambda: any(not m.running and m.t >= end_t - 1e-9 for m, _ in ticks()),
                   25, what="replay done")
    sub.undeclare()
    with lock:
        got = list(arrivals)
    data = [(k, m) for k, m, _ in got if not isinstance(m, ClockTick)]
    assert [(k[len("oboat/b1/"):], m) for k, m in data] == want  # all, in order, unchanged
    assert not any(k.startswith(("oboat/b1/cmd/", "oboat/b1/habitat/", "oboat/b1/plan/",
                                 "oboat/b1/state/mission", "oboat/b2/")) for k, _ in data)
    tk = [(m, w) for m, w in ticks()]
    assert all(m.speedup == speedup and m.boat == "b1" for m, _ in tk)
    assert [m.t for m, _ in tk] == sorted(m.t for m, _ in tk)
    # Each message goes out once the clock has reached its time and before it passes it.
    seen_t = -np.inf
    for k, m, _ in got:
        if isinstance(m, ClockTick):
            seen_t = max(seen_t, m.t)
        else:
            assert m.t >= seen_t
    assert tk[-1][0].t == pytest.approx(end_t)
    # The running clock advances at the speedup (loose: the machine is shared).
    run = [(m.t, w) for m, w in tk if m.running]
    slope = np.polyfit([w for _, w in run], [t for t, _ in run], 1)[0]
    assert 0.5 * speedup < slope < 1.5 * speedup
