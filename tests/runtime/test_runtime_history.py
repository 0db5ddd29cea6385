"""History inputs (late joiners get the newest state) and merging after a partition."""

from __future__ import annotations

from oboat import codec, keys
from oboat.messages import Ping, Snapshot
from oboat.testing import Collector, running, wait_until
from tests.runtime.ops import Announcer, Follower, Merger, Relay


def test_a_late_history_input_gets_the_newest_cached_message(router):
    with running(router, Announcer, name="announcer", host="shore"):
        with running(router, Follower, name="follower", host="boat-1") as node:
            op = node._op
            wait_until(lambda: op.seen, 10, what="the cached message")
            assert op.seen == [3]  # the newest only, not the whole history


def test_a_standby_hands_its_newest_history_message_to_the_instance_it_becomes(router):
    client = router.client()
    place = ["shore", "boat-1"]
    with running(router, Follower, name="follower", host="shore", placement=place) as shore, \
            running(router, Follower, name="follower", host="boat-1", placement=place) as boat:
        wait_until(lambda: shore.role == "active" and boat.role == "standby", 10)
        pub = client.declare_publisher("oboat/b1/test/state")
        for seq, t in ((7, 7.0), (9, 9.0), (8, 8.0)):  # the last one arrives late and is older
            pub.put(codec.encode(Ping(boat="b1", t=t, seq=seq, sent_ns=0)))
        wait_until(lambda: len(shore._op.seen) == 3, 10, what="the active instance's inputs")
        shore.close()
        wait_until(lambda: boat.role == "active", 15, what="takeover")
        wait_until(lambda: boat._op.seen, 5, what="the held message")
        assert boat._op.seen == [9]


def test_an_active_instance_merges_a_snapshot_from_another_host(router):
    client = router.client()
    ticks = Collector(client, "oboat/b1/test/tick", Ping)
    with running(router, Merger, name="ticker", host="shore", placement=["shore", "boat-1"]) as shore:
        wait_until(lambda: shore.role == "active" and len(ticks.messages) >= 3, 10)
        other = Ping(boat="b1", t=0.0, seq=1000, sent_ns=0)
        client.put(keys.snapshot("b1", "ticker"), codec.encode(Snapshot(
            boat="b1", t=0.0, operator="ticker", host="boat-1", seq=1, state=codec.encode(other))))
        wait_until(lambda: shore._op.merged == [1000], 10, what="merge")
        wait_until(lambda: ticks.messages[-1].seq > 1000, 10, what="count carried on")
        # Its own snapshots are not merged.
        assert shore._op.merged == [1000]


def test_a_standby_subscribes_to_its_live_inputs_only_once_active(router):
    client = router.client()
    pongs = Collector(client, "oboat/b1/test/pong", Ping)
    place = ["shore", "boat-1"]
    with running(router, Relay, name="relay", host="shore", placement=place) as shore, \
            running(router, Relay, name="relay", host="boat-1", placement=place) as boat:
        wait_until(lambda: shore.role == "active" and boat.role == "standby", 10)
        # A standby throws live inputs away: it does not take them from the link either.
        assert len(shore._live) == 1 and boat._live == []
        pub = client.declare_publisher("oboat/b1/test/ping")
        shore.close()
        wait_until(lambda: boat.role == "active", 15, what="takeover")
        assert len(boat._live) == 1 and shore._live == []
        wait_until(lambda: (pub.put(codec.encode(Ping(boat="b1", t=0.0, seq=5, sent_ns=0))),
                            pongs.messages)[1], 10, interval_s=0.05, what="the new instance's answer")
        assert {m.seq for m in pongs.messages} == {5}


class DeafRelay(Relay):
    """A relay whose parameters leave its input out (``Operator.inputs_for``)."""

    @classmethod
    def inputs_for(cls, params):
        return {}


def test_an_input_left_out_by_inputs_for_is_not_subscribed(router):
    client = router.client()
    pongs = Collector(client, "oboat/b1/test/pong", Ping)
    with running(router, DeafRelay, name="deaf") as deaf, running(router, Relay, name="relay"):
        pub = client.declare_publisher("oboat/b1/test/ping")
        # The plain relay's answer shows the pings get through.
        wait_until(lambda: (pub.put(codec.encode(Ping(boat="b1", t=0.0, seq=1, sent_ns=0))),
                            pongs.messages)[1], 10, interval_s=0.05, what="the plain relay's answer")
        assert deaf._live == [] and not deaf.received
