"""The runtime end to end: operator processes on the in-process router."""

import json
import signal
import subprocess
import sys
import textwrap
import time

import psutil
import pytest
import zenoh

from oboat import codec, dataflow as df, keys
from oboat.clock import SimClock
from oboat.messages import ClockTick, Ping
from oboat.testing import Collector, running, wait_until
from tests.runtime.ops import Relay, Ticker


def _flow(tmp_path, router, operators: str, name="t"):
    text = textwrap.dedent(f"""
        mission: {{name: {name}, clock: utc, end_when_done: false}}
        hosts:
          shore: {{connect: ["{router.endpoint}"]}}
          boat-1: {{boat: b1, connect: ["{router.endpoint}"]}}
        operators:
        """) + textwrap.indent(textwrap.dedent(operators), "  ")
    path = tmp_path / "flow.yaml"
    path.write_text(text)
    return df.load(path)


def _stats(session, boat, op, host):
    for r in session.get(keys.op_service(boat, op, host, "stats"), timeout=2.0):
        if r.ok is not None:
            return json.loads(r.ok.payload.to_string())
    return None


def test_two_operator_processes_exchange_typed_messages(tmp_path, router, launched):
    flow = _flow(tmp_path, router, """
        src: {run: tests.runtime.opmods.source, on: boat-1, with: {rate_hz: 40}}
        relay: {run: tests.runtime.opmods.relay, on: shore}
        """)
    client = router.client()
    pongs = Collector(client, "oboat/b1/test/pong", Ping)
    la = launched(flow)
    wait_until(lambda: len(pongs.messages) >= 20, 20, what="20 pongs")
    seqs = [p.seq for p in pongs.messages]
    assert all(isinstance(p, Ping) and p.boat == "b1" for p in pongs.messages)
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert len(la.pids()) == 2


def _thread_nices(pid):
    """Niceness of every thread of a process (Linux keeps it per thread)."""
    nices = []
    for task in psutil.Process(pid).threads():
        stat = open(f"/proc/{pid}/task/{task.id}/stat").read()
        nices.append(int(stat[stat.rindex(")") + 2:].split()[16]))
    return nices


def test_an_operator_runs_at_its_niceness_with_one_blas_thread(tmp_path, router, launched):
    flow = _flow(tmp_path, router, """
        src: {run: tests.runtime.opmods.source, on: boat-1, with: {rate_hz: 40}}
        relay: {run: tests.runtime.opmods.relay, on: shore, nice: 7}
        """)
    client = router.client()
    pongs = Collector(client, "oboat/b1/test/pong", Ping)
    la = launched(flow)
    wait_until(lambda: len(pongs.messages) >= 5, 20, what="5 pongs")  # sessions open, threads up
    by_op = {c.operator: c.proc.pid for c in la.children}
    relay, src = _thread_nices(by_op["relay"]), _thread_nices(by_op["src"])
    assert len(relay) > 3 and set(relay) == {7}, relay  # Zenoh's threads too
    assert set(src) == {0}, src
    assert psutil.Process(by_op["relay"]).environ().get("OPENBLAS_NUM_THREADS") == "1"


def test_malformed_payload_is_dropped_counted_and_operator_keeps_serving(tmp_path, router, launched):
    flow = _flow(tmp_path, router, "relay: {run: tests.runtime.opmods.relay, on: shore}")
    client = router.client()
    pongs = Collector(client, "oboat/b1/test/pong", Ping)
    launched(flow)
    pub = client.declare_publisher("oboat/b1/test/ping")
    wait_until(lambda: (_stats(client, "b1", "relay", "shore") or {}).get("role") == "active", 15)
    pub.put(b"\xc1\xc1 not msgpack")
    pub.put(codec.encode(ClockTick(boat="b1", t=1.0, speedup=1.0)))  # the wrong type
    good = Ping(boat="b1", t=2.0, seq=42, sent_ns=0)
    wait_until(lambda: (pub.put(codec.encode(good)), any(p.seq == 42 for p in pongs.messages))[1], 10)
    stats = wait_until(lambda: (s := _stats(client, "b1", "relay", "shore")) and
                       s["dropped"].get("oboat/b1/test/ping") == 2 and s, 10)
    assert stats["received"]["oboat/b1/test/ping"] >= 1
    assert stats["errors"] == {}


def test_crashing_operator_is_restarted_and_the_restart_logged(tmp_path, router, launched):
    flow = _flow(tmp_path, router,
                 "src: {run: tests.runtime.opmods.source, on: boat-1, with: {rate_hz: 50, crash_after: 5}, max_restarts: 2}")
    client = router.client()
    pings = Collector(client, "oboat/b1/test/ping", Ping)
    la = launched(flow)
    wait_until(lambda: any("restart 1/2" in e for e in la.events), 20, what="first restart")
    # The restarted process publishes again from seq 1.
    wait_until(lambda: [p.seq for p in pings.messages].count(1) >= 2, 20, what="second life")
    wait_until(lambda: any("gave up after 2 restarts" in e for e in la.events), 30, what="give up")
    assert any("died (exit code 3)" in line for line in la.lines)


def test_a_burst_of_sigterms_stops_the_launcher_and_its_operators(tmp_path, router):
    # ``timeout`` sends SIGTERM to the launcher and to its group: two signals at
    # once. The handler once took a lock (Event.set), and a launcher hung with a
    # second handler waiting on the first one's lock. That window is too narrow
    # for this burst to hit reliably (it passed on the old handler too); it checks
    # that any number of signals ends the launcher and leaves no operator behind.
    flow = _flow(tmp_path, router, "src: {run: tests.runtime.opmods.source, on: boat-1}")
    proc = subprocess.Popen([sys.executable, "-m", "oboat.cli", "run", flow.source, "--no-end"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    me = psutil.Process(proc.pid)
    kids = wait_until(lambda: len(me.children(recursive=True)) == 1 and me.children(recursive=True),
                      20, what="the operator process")
    try:
        end = time.monotonic() + 1.5
        while time.monotonic() < end and proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
            pytest.fail("the launcher hung after a burst of SIGTERMs")
    # 0, or killed by a SIGTERM of the burst after it restored the default handler.
    assert proc.returncode in (0, -signal.SIGTERM)
    gone, alive = psutil.wait_procs(kids, timeout=5)
    assert not alive, f"orphans left: {alive}"


def test_ctrl_c_stops_everything_within_2s(tmp_path, router):
    flow = _flow(tmp_path, router, """
        src: {run: tests.runtime.opmods.source, on: boat-1}
        relay: {run: tests.runtime.opmods.relay, on: shore}
        ticker: {run: tests.runtime.opmods.ticker, on: shore}
        """)
    proc = subprocess.Popen([sys.executable, "-m", "oboat.cli", "run", flow.source, "--no-end"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    me = psutil.Process(proc.pid)
    kids = wait_until(lambda: len(me.children(recursive=True)) == 3 and me.children(recursive=True), 20,
                      what="3 operator processes")
    client = router.client()
    wait_until(lambda: len(list(client.liveliness().get("oboat/b1/op/*/*", timeout=0.5))) == 3, 20)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=5)
    gone, alive = psutil.wait_procs(kids, timeout=max(0.0, 2.0 - (time.monotonic() - t0)))
    elapsed = time.monotonic() - t0
    assert not alive, f"orphans left: {alive}"
    assert elapsed < 2.0, f"took {elapsed:.2f} s"
    assert proc.returncode == 0


def test_liveliness_shows_operators_appear_and_disappear(router):
    client = router.client()
    seen = []
    sub = client.liveliness().declare_subscriber("oboat/*/op/**", lambda s: seen.append(("PUT" if s.kind == zenoh.SampleKind.PUT else "DELETE", str(s.key_expr))))
    with running(router, Relay, name="relay", host="shore"):
        wait_until(lambda: ("PUT", "oboat/b1/op/relay/shore") in seen, 10)
        assert [str(r.ok.key_expr) for r in client.liveliness().get("oboat/b1/op/*/*", timeout=1.0)] == [
            "oboat/b1/op/relay/shore"]
    wait_until(lambda: ("DELETE", "oboat/b1/op/relay/shore") in seen, 10)
    assert list(client.liveliness().get("oboat/b1/op/*/*", timeout=1.0)) == []
    sub.undeclare()


def test_timers_follow_the_simulator_clock(router):
    client = router.client()
    clock_pub = client.declare_publisher("oboat/b1/sim/clock")
    ticks = Collector(client, "oboat/b1/test/tick", Ping)
    with running(router, Ticker, name="ticker", clock=SimClock()):
        time.sleep(0.3)  # no clock yet: a timer must not fire (checked just below)
        assert ticks.messages == []
        # Mission time runs 20x wall: 0.1 s mission-time ticks come every 5 ms.
        clock_pub.put(codec.encode(ClockTick(boat="b1", t=100.0, speedup=20.0)))
        wait_until(lambda: len(ticks.messages) >= 40, 10)
        ts = [m.t for m in ticks.messages[:40]]
        assert ts[0] >= 100.0
        gaps = [b - a for a, b in zip(ts, ts[1:])]
        assert 0.09 < sorted(gaps)[len(gaps) // 2] < 0.13  # median period ~0.1 s of mission time
        clock_pub.put(codec.encode(ClockTick(boat="b1", t=ts[-1] + 1, speedup=0.0, running=False)))
        time.sleep(0.2)
        n = len(ticks.messages)
        time.sleep(0.3)
        assert len(ticks.messages) <= n + 1  # paused clock: timers stop


def test_standby_takes_over_from_the_last_snapshot(router):
    client = router.client()
    ticks = Collector(client, "oboat/b1/test/tick", Ping)
    with running(router, Ticker, name="ticker", host="shore", placement=["shore", "boat-1"]) as shore:
        with running(router, Ticker, name="ticker", host="boat-1", placement=["shore", "boat-1"]) as boat:
            wait_until(lambda: boat.role == "standby" and shore.role == "active", 10)
            wait_until(lambda: len(ticks.messages) >= 10, 10)
            assert {m.data for m in ticks.messages} == {b"shore"}
            shore.close()  # the shore host dies
            wait_until(lambda: boat.role == "active", 10)
            wait_until(lambda: any(m.data == b"boat-1" for m in ticks.messages), 10)
            shore_last = max(m.seq for m in ticks.messages if m.data == b"shore")
            boat_first = min(m.seq for m in ticks.messages if m.data == b"boat-1")
            assert boat_first == shore_last + 1  # the count carried over: no state lost


def test_migrate_moves_the_operator_with_its_state(router):
    from oboat.messages import MissionCommand

    client = router.client()
    ticks = Collector(client, "oboat/b1/test/tick", Ping)
    with running(router, Ticker, name="ticker", host="shore", placement=["shore", "boat-1"]) as shore, \
            running(router, Ticker, name="ticker", host="boat-1", placement=["shore", "boat-1"]) as boat:
        wait_until(lambda: shore.role == "active" and boat.role == "standby", 10)
        wait_until(lambda: len(ticks.messages) >= 5, 10)
        client.put("oboat/b1/cmd/mission", codec.encode(
            MissionCommand(boat="b1", t=0.0, action="migrate", operator="ticker", to_host="boat-1")))
        wait_until(lambda: boat.role == "active" and shore.role == "standby", 10)
        wait_until(lambda: sum(m.data == b"boat-1" for m in ticks.messages) >= 5, 10)
        seqs = [m.seq for m in ticks.messages]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # no gap, no duplicate
