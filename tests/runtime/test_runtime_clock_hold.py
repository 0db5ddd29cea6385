"""Process mode: a long declared job holds the simulator's clock at 1x while it runs."""

from __future__ import annotations

import time

import pytest

from oboat import codec
from oboat.clock import SimClock, UtcClock
from oboat.harness import Harness
from oboat.messages import ClockHold, Ping
from oboat.node_outputs import NodeOutputs
from oboat.operator import Input, MissionContext, Operator, Output
from oboat.testing import Collector, running, wait_until
from operators.sim.world_op import OPERATOR as WorldOp


class Fitter(Operator):
    """On test/ping, a declared job that works ``seq`` ms of wall time."""

    own_thread = True
    inputs = {"ping": Input("test/ping", Ping)}
    outputs = {"done": Output("test/done", Ping)}

    def on_ping(self, msg: Ping):
        with self.job("habitat-fit") as job:
            time.sleep(msg.seq / 1000.0)  # the job's work
            job.charge(samples=1)
        self.publish("done", msg)


def _ping(pub, seq):
    pub.put(codec.encode(Ping(boat="b1", t=0.0, seq=seq, sent_ns=0)))


def _run_jobs(router, clock, durations_ms, holds_at_least):
    """Run Fitter on ``clock``, one job per duration; the ClockHolds it sent."""
    watch = router.client()
    holds = Collector(watch, "oboat/*/sim/hold", ClockHold)
    done = Collector(watch, "oboat/b1/test/done", Ping)
    pub = watch.declare_publisher("oboat/b1/test/ping")
    with running(router, Fitter, clock=clock) as node:
        wait_until(lambda: node.role == "active", 5.0, what="active")
        wait_until(lambda: pub.matching_status.matching, 5.0, what="subscriber matched")
        for ms in durations_ms:
            _ping(pub, ms)
        # Each job's hold and release are sent before its "done": once all are
        # done, every hold there was to be has been sent.
        wait_until(lambda: len(done.messages) == len(durations_ms)
                   and len(holds.messages) >= holds_at_least, 5.0, what="the jobs done")
    return holds.messages


def _sim_clock() -> SimClock:
    clock = SimClock()
    clock.tick(0.0, 60.0)
    return clock


def test_a_long_job_holds_the_clock_and_releases_it_a_short_one_does_not(router):
    # 5 ms: shorter than HOLD_AFTER_S; 400 ms: held.
    holds = _run_jobs(router, _sim_clock(), [5, 400], holds_at_least=2)
    assert [(h.held, h.holder) for h in holds] == [
        (True, "fitter@test:habitat-fit"), (False, "fitter@test:habitat-fit")]


def test_a_hold_sent_late_is_still_released_after_it(router, monkeypatch):
    # The timer thread that sends a hold can lose its core between deciding to
    # hold and sending; a job ending meanwhile must not send its release first,
    # or the world runs at 1x until the hold lapses (300 s of wall time).
    send = NodeOutputs._send_hold

    def slow_hold(self, holder, held):
        if held:
            time.sleep(0.3)
        send(self, holder, held)

    monkeypatch.setattr(NodeOutputs, "_send_hold", slow_hold)
    holds = _run_jobs(router, _sim_clock(), [80], holds_at_least=2)  # ends while its hold is on the way
    assert [h.held for h in holds] == [True, False]


def test_without_the_simulators_clock_a_job_holds_nothing(router):
    # 200 ms: a hold would be sent 150 ms before the job ends.
    assert _run_jobs(router, UtcClock(), [200], holds_at_least=0) == []


def test_the_world_runs_at_1x_while_held_and_a_forgotten_hold_lapses():
    h = Harness(WorldOp, {"speedup": 50, "paced": False,
                          "devices": {k: -1 for k in ("gps", "heading", "sonar", "motor", "ph",
                                                      "do", "ec", "rtd", "turbidity")}},
                mission=MissionContext(area="small")).start()
    try:
        world = h.op
        now = time.monotonic()
        assert world.speed(now) == 50
        h.feed("hold", ClockHold(boat="b1", t=0.0, holder="habitat@shore:fit", held=True))
        h.feed("hold", ClockHold(boat="b2", t=0.0, holder="planner@shore:plan", held=True,
                                 max_wall_s=1.0))
        assert world.speed(now) == 1.0
        h.feed("hold", ClockHold(boat="b1", t=0.0, holder="habitat@shore:fit", held=False))
        assert world.speed(now) == 1.0  # the planner still holds
        assert world.speed(now + 2.0) == 50  # ... until its hold lapses
        assert (world.holds_n, world.lapsed_n) == (2, 1)
        assert world.held_wall_s == pytest.approx(2.0)
    finally:
        h.stop()
