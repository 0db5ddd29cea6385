"""The lockstep scheduler, its in-memory serial links and its bindings, on scripted operators."""

from __future__ import annotations

import os
import random
import signal
import sqlite3

import msgspec
import pytest
import serial

from oboat import dataflow as df
from oboat import memports
from oboat.lockstep import LockstepError, LockstepRun, RemoteNode, Scheduler, check_runnable
from oboat.messages import Event, Heading
from oboat.operator import Input, Operator, Output, timer
from operators.sim.serial_server import SerialServer


# ------------------------------------------------------------------ scheduler
def test_events_run_in_time_then_scheduling_order_for_random_schedules():
    rng = random.Random(3)
    for _ in range(20):
        sched = Scheduler()
        ran = []
        wanted = []
        for i in range(200):
            t = rng.choice([0.0, 0.5, 1.0, 2.5, rng.uniform(0, 10)])
            sched.at(t, lambda t=t, i=i: ran.append((sched.t, t, i)))
            wanted.append((t, i))
        while sched.step():
            pass
        assert [(t, i) for _, t, i in ran] == sorted(wanted)  # by time, ties in order given
        assert all(now == t for now, t, _ in ran)  # each ran at its own time


def test_a_task_sleeps_in_mission_time_and_interleaves_with_events():
    sched = Scheduler()
    seen = []

    def task():
        for _ in range(3):
            seen.append(("task", sched.t))
            sched.sleep(1.0)

    sched.spawn(task, "t")
    sched.at(1.5, lambda: seen.append(("event", sched.t)))
    while sched.step():
        if sched.t > 5:
            break
    assert seen == [("task", 0.0), ("task", 1.0), ("event", 1.5), ("task", 2.0)]


def test_stop_ends_a_task_parked_forever():
    sched = Scheduler()
    ended = []

    def task():
        while sched.sleep(1e9):
            pass
        ended.append(sched.t)

    sched.spawn(task, "forever")
    sched.step()  # starts it: it parks
    sched.stop_tasks()
    assert ended == [0.0] and all(t.done for t in sched.tasks)


def test_a_task_that_fails_is_counted_with_its_operators_errors():
    from collections import Counter

    sched, errors = Scheduler(), Counter()

    def task():
        sched.sleep(1.0)
        raise RuntimeError("driver bug")

    sched.spawn(task, "gps-read_loop", errors)
    while sched.step():
        pass
    assert errors == {"gps-read_loop": 1} and sched.t == 1.0


def test_sleep_in_a_callback_is_refused():
    with pytest.raises(LockstepError, match="outside a background task"):
        Scheduler().sleep(1.0)


# -------------------------------------------------------- in-memory serial
@pytest.fixture
def net():
    sched = Scheduler()
    n = memports.MemoryNet(sched)
    memports.install(n)
    yield sched, n
    memports.install(None)


def test_a_socket_url_opens_the_emulated_device_and_gets_its_reply_at_once(net):
    sched, _ = net
    srv = SerialServer(lambda data: b"echo " + data, port=5601).start()
    port = serial.serial_for_url("socket://127.0.0.1:5601", timeout=0.5)
    port.write(b"R\r")
    assert port.in_waiting == 7 and port.read(7) == b"echo R\r"
    srv.write(b"$GPGGA\r\n")  # a stream reaches every client
    assert port.read(100) == b"$GPGGA\r\n"
    assert srv.connections == 1 and sched.t == 0.0
    port.close()
    srv.close()


def test_a_read_on_an_empty_port_waits_in_mission_time_until_data_or_timeout(net):
    sched, _ = net
    srv = SerialServer(None, port=0).start()
    got = []

    def reader():
        port = serial.serial_for_url(srv.url, timeout=2.0)
        got.append((port.read(5), sched.t))  # nothing comes: times out at 2 s
        got.append((port.read(5), sched.t))  # the device writes at 3 s

    sched.spawn(reader, "reader")
    sched.at(3.0, srv.write, b"hello")
    while sched.step():
        pass
    assert got == [(b"", 2.0), (b"hello", 3.0)]


def test_no_device_at_the_address_is_a_clear_error(net):
    with pytest.raises(serial.SerialException, match="no emulated device at 127.0.0.1:5999"):
        serial.serial_for_url("socket://127.0.0.1:5999")


# ------------------------------------------------------- scripted operators
class Pinger(Operator):
    """Publishes a Heading every second; its job at t = 3 costs mission time."""

    outputs = {"out": Output("sensor/heading", Heading)}

    @timer(period_s=1.0)
    def tick(self):
        t = self.now()
        if t == 3.0:
            with self.job("plan") as job:
                job.charge(samples=10)
        self.publish("out", Heading(boat=self.boat, t=self.now(), heading_deg=t))


class Listener(Operator):
    inputs = {"h": Input("sensor/heading", Heading), "ev": Input("sim/inject", Event)}
    outputs = {"ev": Output("sim/inject", Event)}

    def start(self):
        self.heard = []

    def on_h(self, msg):
        self.heard.append((self.now(), msg.heading_deg, msg.t))

    def on_ev(self, msg):
        self.heard.append((self.now(), msg.kind, msg.t))


def _run(specs, charge="model", until_t=6.5):
    costs = {"plan": df.ComputeCost(job_s=1.0, per_sample_s=0.05), "default": df.ComputeCost()}
    run = LockstepRun(specs, seed=1, charge=charge, costs=costs).start()
    run.run(max_mission_s=until_t)
    run.stop()
    return run


def _specs(*classes):
    return [{"cls": c, "name": c.__name__.lower(), "boat": "b1", "host": "h",
             "params": c.Params(), "placement": ["h"]} for c in classes]


def test_a_charged_job_delays_what_follows_by_the_modelled_cost():
    run = _run(_specs(Pinger, Listener))
    heard = run.nodes[1].op.heard
    # 1.0 + 0.05 * 10 = 1.5 s: the t = 3 message is sent and stamped at 4.5;
    # the timer due at 4 waits for the busy operator (4.5), then keeps its period.
    assert heard[:5] == [(1.0, 1.0, 1.0), (2.0, 2.0, 2.0), (4.5, 3.0, 4.5), (4.5, 4.5, 4.5),
                         (5.0, 5.0, 5.0)]
    assert run.jobs == [{"operator": "pinger", "kind": "plan", "samples": 10, "t_s": 3.0,
                         "wall_s": run.jobs[0]["wall_s"], "charged_s": 1.5}]


def test_what_a_charged_job_sends_as_the_run_ends_still_reaches_every_subscriber():
    # The mission watch observes a message when it is sent; its subscribers get it
    # at the end of the publisher's charged job (t = 4.5), after the run has ended.
    costs = {"plan": df.ComputeCost(job_s=1.0, per_sample_s=0.05), "default": df.ComputeCost()}
    run = LockstepRun(_specs(Pinger, Listener), seed=1, costs=costs).start()
    seen = []
    run.bus.observe("oboat/b1/sensor/heading", Heading, seen.append)
    assert run.run(until=lambda: any(m.heading_deg == 3.0 for m in seen)) == "done"
    assert run.sched.t < 4.5
    run.stop()
    assert [h[1] for h in run.nodes[1].op.heard] == [1.0, 2.0, 3.0]


def test_free_compute_charges_nothing():
    run = _run(_specs(Pinger, Listener), charge="free")
    assert [h[0] for h in run.nodes[1].op.heard[:4]] == [1.0, 2.0, 3.0, 4.0]


def test_a_message_that_does_not_decode_is_dropped_and_counted():
    class Bad(Operator):
        outputs = {"ev": Output("sim/inject", Event)}

        def start(self):
            self._binding.run.publish(f"oboat/{self.boat}/sim/inject", b"\xc1garbage", 0.0)
            self.publish("ev", Event(boat=self.boat, t=0.0, kind="k", text=""))

    run = _run(_specs(Bad, Listener), until_t=1.0)
    listener = run.nodes[1]
    assert listener.dropped == {"oboat/b1/sim/inject": 1}
    assert listener.op.heard == [(0.0, "k", 0.0)]


def test_an_operators_wall_time_counts_its_callbacks_and_its_tasks():
    import time

    class Busy(Operator):
        def start(self):
            self.background(self.loop, "loop")

        def loop(self):
            while self.sleep(1.0):
                end = time.perf_counter() + 0.002  # 2 ms of work per mission second
                while time.perf_counter() < end:
                    pass

    run = _run(_specs(Pinger, Busy), until_t=6.5)
    busy = next(n for n in run.nodes if n.name == "busy")
    assert busy.task_names == ["busy-loop"]
    assert busy.busy_s == 0.0  # no callback, no timer: all of it is the task's
    assert busy.wall_s() >= 0.012  # six wake-ups of 2 ms each


def test_a_recorder_in_lockstep_commits_in_its_lockstep_batches_and_keeps_everything(tmp_path):
    from operators.recorder.recorder_op import Recorder, RecorderParams
    from operators.recorder.store import MissionStore

    params = RecorderParams(path=str(tmp_path / "m.db"), lockstep_flush_s=30.0,
                            lockstep_max_rows=4)
    specs = _specs(Pinger) + [{"cls": Recorder, "name": "store", "boat": "b1", "host": "h",
                               "params": params, "placement": ["h"]}]
    run = _run(specs, until_t=9.5)
    writer = run.nodes[1].op.writer
    assert (writer.flush_s, writer.max_rows) == (30.0, 4)  # not flush_s / max_rows
    stored = MissionStore(tmp_path / "m.db").messages("Heading")
    assert len(stored) == run.nodes[0].sent["out"] >= 8  # all of it, once, at the stop


def _recorder_spec(path, **kw):
    from operators.recorder.recorder_op import Recorder, RecorderParams

    return {"cls": Recorder, "name": "store", "boat": "b1", "host": "h",
            "params": RecorderParams(path=str(path), **kw), "placement": ["h"]}


def _stored(path):
    with sqlite3.connect(path) as c:
        return c.execute("SELECT key, type, t, payload FROM messages ORDER BY id").fetchall()


class Relay(Operator):
    """Answers every Heading with an Event at once."""

    inputs = {"h": Input("sensor/heading", Heading)}
    outputs = {"ev": Output("state/event", Event)}

    def on_h(self, msg):
        self.publish("ev", Event(boat=self.boat, t=self.now(), kind="heard",
                                 text=f"{msg.heading_deg:.0f}"))


def test_sinks_in_a_second_process_store_what_they_store_in_one(tmp_path):
    costs = {"plan": df.ComputeCost(job_s=1.0, per_sample_s=0.05), "default": df.ComputeCost()}
    rows = {}
    for two in (False, True):
        db = tmp_path / f"{two}.db"
        # The store subscribes first: at each instant it gets a heading before the
        # relay answers it, also the one the pinger's job sends later (t = 4.5).
        # Four rows a commit: the store's commits and the pipe's batches cut the
        # run at other places than one process does.
        specs = [_recorder_spec(db, lockstep_max_rows=4)] + _specs(Pinger, Relay)
        run = LockstepRun(specs, seed=1, costs=costs, sink_process=two).start()
        assert (run.sinks is not None) == two
        run.run(max_mission_s=30.5)
        run.stop()
        store = next(n for n in run.nodes if n.name == "store")
        assert isinstance(store, RemoteNode) == two
        sent = next(n for n in run.nodes if n.name == "pinger").sent["out"]
        assert sent >= 30 and store.received == {"oboat/b1/sensor/heading": sent,
                                                 "oboat/b1/state/event": sent}
        assert store.wall_s() > 0 and not store.errors
        rows[two] = _stored(db)
        assert len(rows[two]) == 2 * sent
        assert [r[1] for r in rows[two][:6]] == ["Heading", "Event"] * 3
    assert rows[True] == rows[False]  # key, type, mission time and payload, in order


def test_a_sink_that_cannot_start_stops_the_run_before_anything_starts(tmp_path):
    class Broken(Operator):
        def start(self):
            raise ValueError("no disk for the store")

    started = []

    class Watch(Pinger):
        def start(self):
            started.append(self.name)

    with pytest.raises(LockstepError, match="sink process could not start its operators: "
                                            "ValueError: no disk for the store"):
        LockstepRun(_specs(Watch, Broken), seed=1, sink_process=True).start()
    assert started == []


def test_a_sink_process_that_ends_while_starting_says_so():
    class Vanishing(Operator):
        def start(self):
            os._exit(3)  # runs in the sink process only

    with pytest.raises(LockstepError, match=r"could not start its operators: it ended \(EOFError\)"):
        LockstepRun(_specs(Pinger, Vanishing), seed=1, sink_process=True).start()


def test_a_sink_process_that_dies_is_reported_and_the_run_still_ends(tmp_path):
    run = LockstepRun(_specs(Pinger) + [_recorder_spec(tmp_path / "m.db")], seed=1,
                      costs={"default": df.ComputeCost()}, sink_process=True).start()
    run.run(max_mission_s=2.5)
    os.kill(run.sinks.proc.pid, signal.SIGKILL)
    run.sinks.proc.join(10)
    run.run(max_mission_s=5.5)
    run.stop()
    store = run.nodes[-1]
    assert isinstance(store, RemoteNode)
    assert [k for k in store.errors if k.startswith("sink process lost")], store.errors
    assert run.sched.t >= 5.5 and not run.sinks.proc.is_alive()


# ---------------------------------------------------------------- dataflows
def _flow(ops: dict, clock: str = "lockstep") -> df.Dataflow:
    raw = {"mission": {"name": "m", "clock": clock}, "hosts": {"shore": {"listen": ["tcp/127.0.0.1:0"]}},
           "operators": ops}
    return msgspec.convert(raw, df.Dataflow)


@pytest.mark.parametrize("ops,clock,match", [
    ({"w": {"run": "operators.sim.world_op", "on": "shore"}}, "utc", "clock is utc"),
    ({"g": {"run": "operators.sensors.gps", "on": "shore", "with": {"port": "loop://"}}},
     "lockstep", "no operator runs the simulator"),
    ({"w": {"run": "operators.sim.world_op", "on": "shore"},
      "g": {"run": "operators.sensors.gps", "on": "shore", "with": {"port": "/dev/ttyUSB0"}}},
     "lockstep", r"operators.g.with.port: '/dev/ttyUSB0' is not an emulated device"),
    ({"w": {"run": "operators.sim.world_op", "on": "shore"},
      "g": {"run": "operators.sensors.gps", "on": "shore",
            "with": {"port": "socket://10.0.0.5:5601"}}},
     "lockstep", "is not an emulated device"),
])
def test_a_dataflow_that_cannot_run_in_lockstep_is_refused_before_it_starts(ops, clock, match):
    with pytest.raises(LockstepError, match=match):
        check_runnable(_flow(ops, clock))
