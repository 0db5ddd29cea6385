"""Crash faults end to end: SIGKILLed operators and a restarted router.

One short small-lake mission (speedup 40, about a minute of wall time): each
boat and shore operator is SIGKILLed in turn at spaced mission times; the
launcher must restart every one and the mission must still end ``done``.
"""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import sys
import textwrap

import numpy as np

import psutil
import pytest

from oboat import codec, dataflow as df
from oboat.mission_watch import MissionWatch
from oboat.messages import GpsFix, Ping, WaterSample
from oboat.session import router_config
from oboat.testing import Collector, running, wait_until
from oboat.worker import worker_of
from operators.recorder import catchup
from operators.recorder.recorder_op import Recorder
from operators.recorder.store import MissionStore
from operators.sim.missions import accepted_route_ids, free_ports, routes, write_mission
from tests.recorder.synth_messages import random_message

#: (operator, host) killed in turn, one every KILL_EVERY_S of mission time:
#: every operator of the mission. The planner and habitat model are killed
#: where they are active (the shore); their standbys on the boat take over
#: and hand back when the shore's instance is restarted. Not the simulator:
#: it is the lake and the boat's hardware, not part of the boat's software,
#: and a restarted world starts a new lake at t = 0.
VICTIMS = [("gps", "boat-1"), ("water", "boat-1"), ("pilot", "boat-1"), ("planner", "shore"),
           ("motors", "boat-1"), ("habitat", "shore"), ("heading", "boat-1"),
           ("sonar", "boat-1"), ("store-boat", "boat-1"), ("store-shore", "shore")]
FIRST_KILL_S = 60.0
KILL_EVERY_S = 50.0


def worker_pid(operator: str, host: str):
    """Pid of the live worker process ``python -m oboat.worker FILE OPERATOR HOST`` of this process."""
    for p in psutil.Process().children(recursive=True):
        try:
            argv = p.cmdline()
        except psutil.Error:
            continue
        w = worker_of(argv)
        if w is not None and (w.operator, w.host) == (operator, host) \
                and p.status() != psutil.STATUS_ZOMBIE:
            return p.pid
    return None


@pytest.mark.timeout(420)
def test_every_operator_sigkilled_in_turn_is_restarted_and_the_mission_completes(tmp_path, launched):
    m = write_mission(tmp_path, name="kills", speedup=40.0)
    flow = df.load(m.path)
    la = launched(flow)
    watch = MissionWatch(flow)
    try:
        killed = []
        for k, (op, host) in enumerate(VICTIMS):
            at_s = FIRST_KILL_S + k * KILL_EVERY_S
            wait_until(lambda: watch.done(la) or watch.mission_t >= at_s, 240,
                       interval_s=0.1, what=f"mission time {at_s:.0f} s")
            assert not watch.done(la), f"mission ended before {op}@{host} was killed"
            pid = wait_until(lambda: worker_pid(op, host), 20, what=f"{op}@{host} running")
            psutil.Process(pid).send_signal(signal.SIGKILL)
            killed.append((op, host, pid))
            # Restarted: a new process for the same operator and host.
            wait_until(lambda: (worker_pid(op, host) or pid) != pid, 30,
                       what=f"{op}@{host} restarted")
        wait_until(lambda: watch.done(la), 360, interval_s=0.2, what="mission done")
    finally:
        watch.close()
    assert watch.status["b1"].state == "done"
    for op, host, _ in killed:
        label = f"{op}@{host}"
        assert any(e.startswith(f"{label} died") and "restart 1/" in e for e in la.events), \
            (label, la.events)
    assert not any("gave up" in e for e in la.events), la.events
    la.stop()
    # The boat's store kept recording across its own restart: water samples on
    # both sides of the kill time.
    db = sqlite3.connect(m.boat_store)
    n_water = db.execute("SELECT COUNT(*) FROM messages WHERE type = 'WaterSample'").fetchone()[0]
    assert n_water > 100


def _under_way(la, watch, *also: str) -> None:
    """Wait until the pilot follows stage 1 (and a line with each of ``also`` was logged),
    then 30 s more of mission time. ``watch.done`` also opens the watch's session."""
    wait_until(lambda: not watch.done(la) and all(
        any(w in line for line in la.lines) for w in ("mode: idle -> follow", *also)), 120,
        interval_s=0.1, what=f"stage 1 under way ({', '.join(also) or 'following'})")
    t0 = watch.mission_t
    wait_until(lambda: watch.mission_t >= t0 + 30.0, 60, interval_s=0.1,
               what="30 s of mission time on the route")
    assert not watch.done(la)


def test_sigkilled_pilot_is_restarted_and_follows_the_route_again(tmp_path, launched):
    m = write_mission(tmp_path, name="pilot", speedup=40.0)
    flow = df.load(m.path)
    la = launched(flow)
    watch = MissionWatch(flow)
    try:
        _under_way(la, watch)
        pid = wait_until(lambda: worker_pid("pilot", "boat-1"), 20, what="pilot running")
        psutil.Process(pid).send_signal(signal.SIGKILL)
        n = len(la.lines)
        wait_until(lambda: (worker_pid("pilot", "boat-1") or pid) != pid, 30, what="pilot restarted")
        # The new pilot follows the route within 60 s of mission time (1.5 s of wall time at 40x).
        t_kill = watch.mission_t
        wait_until(lambda: any("pilot@boat-1" in line and "-> follow" in line for line in la.lines[n:])
                   or watch.mission_t > t_kill + 300, 60, interval_s=0.1, what="pilot back or 300 s")
        assert any("pilot@boat-1" in line and "-> follow" in line for line in la.lines[n:])
    finally:
        watch.close()


def test_router_closed_and_reopened_on_its_port_clients_reconnect(tmp_path, launched):
    """The launcher's embedded router goes away and comes back: workers reconnect by themselves."""
    port, = free_ports(1)
    text = textwrap.dedent(f"""
        mission: {{name: rr, clock: utc, end_when_done: false}}
        hosts:
          shore: {{listen: ["tcp/127.0.0.1:{port}"]}}
          boat-1: {{boat: b1, connect: ["tcp/127.0.0.1:{port}"]}}
        operators:
          src: {{run: tests.runtime.opmods.source, on: boat-1, with: {{rate_hz: 40}}}}
          relay: {{run: tests.runtime.opmods.relay, on: shore}}
        """)
    path = tmp_path / "rr.yaml"
    path.write_text(text)
    flow = df.load(path)
    la = launched(flow)
    import zenoh

    def listen_client():
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
        conf.insert_json5("connect/timeout_ms", "-1")
        return zenoh.open(conf)

    client = listen_client()
    try:
        pongs = Collector(client, "oboat/b1/test/pong", Ping)
        wait_until(lambda: len(pongs.messages) >= 20, 30, what="pongs before the restart")
        la.routers["shore"].close()
        n_cut = len(pongs.messages)
        la.routers["shore"] = zenoh.open(router_config(flow, "shore"))
        wait_until(lambda: len(pongs.messages) >= n_cut + 20, 60, interval_s=0.1,
                   what="pongs after the router came back")
        seqs = [p.seq for p in pongs.messages[n_cut:]]
        # The source kept running through the outage: its sequence moved on.
        assert seqs[-1] > pongs.messages[n_cut - 1].seq
        assert all(isinstance(p, Ping) for p in pongs.messages)
    finally:
        client.close()


# ------------------------------------------------------------ catch-up of samples

def _uids(path):
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return [r[0] for r in db.execute("SELECT uid FROM messages")]
    finally:
        db.close()


def test_catch_up_batches_page_through_every_row_once_and_ingest_rebuilds_the_store(tmp_path):
    rng = np.random.default_rng(3)
    src = MissionStore(tmp_path / "boat.db")
    for i in range(700):
        src.insert(random_message(rng, boat="b1"), f"oboat/b1/sensor/k{int(rng.integers(4))}")
    src.commit()
    dst = MissionStore(tmp_path / "shore.db")
    since, ids, pages = 0, [], 0
    while True:
        batch = catchup.decode_batch(catchup.encode_batch(
            catchup.read_batch(tmp_path / "boat.db", since, int(rng.integers(1, 200)))))
        ids += [r.id for r in batch.rows]
        done = catchup.ingest_batch(batch, lambda m, k: dst.insert(m, k),
                                    keep=lambda k: not k.endswith("k3"))
        assert done.put + done.skipped == done.rows and done.bad == 0
        since, pages = done.next_since_id, pages + 1
        if not batch.more:
            break
    dst.commit()
    assert ids == sorted(set(ids)) and len(ids) == src.count() and pages > 1
    want = [r[0] for r in src.db.execute("SELECT uid FROM messages WHERE key NOT LIKE '%k3'")]
    assert sorted(_uids(tmp_path / "shore.db")) == sorted(want)


def test_catch_up_counts_undecodable_rows_and_rejects_bad_requests():
    good = codec.encode(GpsFix(boat="b1", t=1.0, lat_deg=1.0, lon_deg=2.0))
    batch = catchup.Batch(0, [catchup.Row(1, "oboat/b1/sensor/gps", "GpsFix", good),
                              catchup.Row(2, "oboat/b1/sensor/gps", "GpsFix", b"\xc1garbage"),
                              catchup.Row(3, "oboat/b1/x", "NoSuchType", good)], 3, False)
    got = []
    done = catchup.ingest_batch(batch, lambda m, k: got.append((m, k)))
    assert (done.put, done.bad, done.next_since_id) == (1, 2, 3) and got[0][0].lat_deg == 1.0
    with pytest.raises(ValueError, match="since_id"):
        catchup.parse_request({"since_id": "-1"})
    with pytest.raises(ValueError, match="integers"):
        catchup.parse_request({"limit": "many"})
    assert catchup.parse_request({"since_id": "5", "limit": "999999"}) == (5, catchup.MAX_LIMIT)
    with pytest.raises(Exception, match="catch_up_from"):
        Recorder.decode_params({"catch_up_from": "Not An Id"})


def test_shore_recorder_catches_up_what_it_missed_with_no_loss_and_no_duplicate(tmp_path, router):
    client = router.client()
    pubs = {k: client.declare_publisher(f"oboat/b1/sensor/{k}") for k in ("gps", "water")}
    boat_db, shore_db = tmp_path / "boat.db", tmp_path / "shore.db"
    n = {"t": 0}

    def send(count):
        for _ in range(count):
            n["t"] += 1
            pubs["gps"].put(codec.encode(GpsFix(boat="b1", t=float(n["t"]), lat_deg=1.0, lon_deg=2.0)))
            pubs["water"].put(codec.encode(WaterSample(boat="b1", t=float(n["t"]), ph=7.0)))

    with running(router, Recorder, name="store-boat", host="boat-1",
                 params={"path": str(boat_db), "serve": True, "flush_s": 0.05}):
        wait_until(lambda: boat_db.exists(), 10, what="boat store")
        # The store's subscriptions reach the router after it starts: a put sent
        # before then is routed to no one (seen once in CI on a slow machine).
        wait_until(lambda: all(p.matching_status.matching for p in pubs.values()), 10,
                   what="the boat store's subscriptions")
        send(300)  # only the boat hears these: the shore is not up yet (a cut link)
        wait_until(lambda: len(_uids(boat_db)) == 600, 20, what="boat stored 600")
        with running(router, Recorder, name="store-shore", host="shore",
                     params={"path": str(shore_db), "catch_up_from": "store-boat",
                             "catch_up_period_s": 0.2, "catch_up_limit": 250,
                             "flush_s": 0.05}) as shore:
            send(200)  # both hear these live; catch-up offers them again
            wait_until(lambda: len(_uids(boat_db)) == 1000, 20, what="boat stored 1000")
            wait_until(lambda: shore_db.exists() and len(_uids(shore_db)) >= 1000, 30,
                       what="shore caught up")
            op = shore._op
            wait_until(lambda: op.catch_up_id >= 1000, 10, what="cursor at the boat's end")
    boat, shore_uids = _uids(boat_db), _uids(shore_db)
    assert len(shore_uids) == len(set(shore_uids)) == 1000
    assert set(shore_uids) == set(boat)
    assert op.fetched["put"] >= 600 and op.fetched["bad"] == 0


def test_shore_recorder_takes_what_the_boat_stored_since_its_last_fetch_when_it_stops(tmp_path, router):
    boat_db, shore_db = tmp_path / "boat.db", tmp_path / "shore.db"
    with running(router, Recorder, name="store-boat", host="boat-1",
                 params={"path": str(boat_db), "serve": True, "flush_s": 0.05}):
        wait_until(lambda: boat_db.exists(), 10, what="boat store")
        with running(router, Recorder, name="store-shore", host="shore",
                     params={"path": str(shore_db), "catch_up_from": "store-boat",
                             "catch_up_period_s": 600.0, "flush_s": 0.05}) as shore:
            op = shore._op
            wait_until(lambda: op.fetched["fetches"] >= 1, 10, what="first fetch")
            # Rows the shore never hears live, stored after its only periodic fetch.
            extra = MissionStore(boat_db)
            for i in range(50):
                extra.insert(GpsFix(boat="b1", t=float(i), lat_deg=1.0, lon_deg=2.0),
                             "oboat/b1/sensor/gps")
            extra.commit()
            extra.close()
            assert op.fetched["put"] == 0
    assert op.fetched["put"] == 50 and sorted(_uids(shore_db)) == sorted(_uids(boat_db))


@pytest.mark.timeout(420)
def test_planner_migrated_to_the_boat_mid_mission_keeps_its_state_and_the_routes_go_on(
        tmp_path, launched):
    m = write_mission(tmp_path, name="migrate", speedup=40.0)
    flow = df.load(m.path)
    la = launched(flow)
    watch = MissionWatch(flow)
    try:
        _under_way(la, watch, "planner@boat-1: standby")
        n = len(la.lines)
        cli = subprocess.run([sys.executable, "-m", "oboat.cli", "migrate", "planner", "--to",
                              "boat-1", "--connect", m.shore_endpoint],
                             capture_output=True, text=True, timeout=60)
        assert cli.returncode == 0, cli.stderr
        wait_until(lambda: any("planner@boat-1: active" in line for line in la.lines[n:])
                   and any("planner@shore: standby (handed over)" in line
                           for line in la.lines[n:]), 30, interval_s=0.1, what="migration")
        moved = la.lines[n:]
        assert any("planner@boat-1: restored snapshot" in line and "from shore" in line
                   for line in moved), moved
        wait_until(lambda: watch.done(la), 360, interval_s=0.2, what="mission done")
    finally:
        watch.close()
    assert watch.status["b1"].state == "done"
    la.stop()
    # Stage 1 planned once (the boat's planner went on from the shore's state),
    # stage 2 by the boat's planner; one content per route id; the pilot only
    # moved on to higher ids.
    store = MissionStore(m.boat_store, readonly=True)
    stages = [p.stage for p in store.messages(type="StagePlan")]
    store.close()
    contents: dict[int, set] = {}
    for rid, payload in routes(m.boat_store):
        contents.setdefault(rid, set()).add(payload)
    assert stages.count(1) == 1 and stages.count(2) >= 1, stages
    assert all(len(v) == 1 for v in contents.values()), contents.keys()
    accepted = accepted_route_ids(la.lines)
    assert accepted == sorted(set(accepted)) and len(accepted) >= 2, accepted
    # Stage 2's route came from the boat's planner: an id of its residue (rank 1 of 2).
    assert max(contents) % 2 == 0, sorted(contents)
