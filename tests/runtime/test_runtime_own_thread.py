"""A handler that takes seconds (a model fit) on an ``own_thread`` operator:
the Zenoh session keeps reading, so the link is not dropped and the standby
does not take over from the live instance."""

import time

import zenoh

from oboat import codec
from oboat.clock import UtcClock
from oboat.messages import Ping
from oboat.operator import Input, Operator, Output
from oboat.runtime import Node
from oboat.session import _set, base_config, open_client, open_router, router_locators
from oboat.testing import Collector, wait_until

PLACEMENT = ["shore", "boat-1"]
#: The router closes a link whose blocking (reliable, BLOCK) traffic has waited this long (us).
WAIT_BEFORE_CLOSE_US = 500_000
#: The sessions' lease (ms), shorter than the launcher's 2 s default to keep the test short.
LEASE_MS = 1000


class SlowFit(Operator):
    """Echoes test/ping to test/pong after ``seq`` ms of work (the "fit")."""

    State = Ping
    own_thread = True
    inputs = {"ping": Input("test/ping", Ping)}
    outputs = {"pong": Output("test/pong", Ping)}

    def snapshot(self):
        return Ping(boat=self.boat, t=0.0, seq=0, sent_ns=0)

    def restore(self, state):
        pass

    def on_ping(self, msg: Ping):
        time.sleep(msg.seq / 1000.0)
        self.publish("pong", Ping(boat=self.boat, t=0.0, seq=msg.seq, sent_ns=msg.sent_ns,
                                  data=self.host.encode()))


def _router():
    conf = base_config(lease_ms=LEASE_MS)
    _set(conf, "mode", "router")
    _set(conf, "listen/endpoints", ["tcp/127.0.0.1:0"])
    _set(conf, "adminspace/enabled", True)
    _set(conf, "transport/link/tx/queue/congestion_control/block/wait_before_close",
         WAIT_BEFORE_CLOSE_US)
    return open_router([], conf=conf)


def test_a_two_second_handler_on_its_own_thread_keeps_the_link_and_the_placement():
    router = _router()
    endpoints = router_locators(router)
    sessions, nodes = [], []
    try:
        for host in PLACEMENT:
            s = open_client(endpoints, lease_ms=LEASE_MS)
            sessions.append(s)
            nodes.append(Node(s, SlowFit, name="fit", boat="b1", host=host, params={}, seed=0,
                              clock=UtcClock(), placement=PLACEMENT).start())
        shore, boat = nodes
        wait_until(lambda: shore.role == "active" and boat.role == "standby", 15,
                   what="shore active, boat standby")
        client = open_client(endpoints, lease_ms=LEASE_MS)
        sessions.append(client)
        pongs = Collector(client, "oboat/b1/test/pong", Ping)
        pub = client.declare_publisher("oboat/b1/test/ping",
                                       congestion_control=zenoh.CongestionControl.BLOCK)
        pad = b"x" * 2000
        pub.put(codec.encode(Ping(boat="b1", t=0.0, seq=2000, sent_ns=0)))  # 2 s of "fitting"
        sent = 1
        end = time.monotonic() + 3.0
        while time.monotonic() < end:  # steady traffic meanwhile, as sensors send
            pub.put(codec.encode(Ping(boat="b1", t=0.0, seq=0, sent_ns=sent, data=pad)))
            sent += 1
            time.sleep(0.002)
        wait_until(lambda: len(pongs.messages) >= sent, 20, what=f"{sent} pongs")
        assert boat.activations == 0 and boat.role == "standby"
        assert shore.role == "active" and shore.activations == 1
        # Every message answered once, by the shore, in the order sent.
        assert [p.sent_ns for p in pongs.messages] == list(range(sent))
        assert {p.data for p in pongs.messages} == {b"shore"}
    finally:
        for n in nodes:
            n.close()
        for s in sessions:
            s.close()
        router.close()
