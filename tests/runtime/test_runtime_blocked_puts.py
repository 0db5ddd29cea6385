"""A put that blocks (a reliable subscriber downstream not reading) is counted and shown."""

from __future__ import annotations

import time

from oboat import runtime
from oboat.messages import Ping
from oboat.testing import Collector, running, wait_until
from tests.runtime.ops import Relay


class _SlowPublisher:
    """A publisher whose puts take ``delay_s`` before they go out (as a blocked BLOCK put)."""

    def __init__(self, pub, delay_s: float):
        self.pub, self.delay_s = pub, delay_s

    def put(self, payload, **kw):
        time.sleep(self.delay_s)
        self.pub.put(payload, **kw)


def test_a_put_that_blocked_is_counted_and_the_fast_ones_are_not(router):
    client = router.client()
    got = Collector(client, "oboat/b1/test/pong", Ping)
    with running(router, Relay, name="relay") as node:
        wait_until(lambda: node.role == "active", 10)
        pub, types, per_type = node._publishers["pong"]
        wait_until(lambda: pub.matching_status.matching, 10, what="the collector's subscription")
        node.publish("pong", Ping(boat="b1", t=1.0, seq=1, sent_ns=0))
        node._publishers["pong"] = (_SlowPublisher(pub, runtime.PUT_BLOCKED_S + 0.1),
                                    types, per_type)
        node.publish("pong", Ping(boat="b1", t=2.0, seq=2, sent_ns=0))
        wait_until(lambda: len(got.messages) == 2, 10, what="both pongs")
        stats = node.stats()
    got.close()
    assert stats["sent"] == {"pong": 2}
    assert stats["blocked"] == {"pong": 1}
    assert stats["blocked_s"] >= runtime.PUT_BLOCKED_S + 0.1
