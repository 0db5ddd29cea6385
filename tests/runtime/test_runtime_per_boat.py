"""Per-boat outputs: a fleet-wide operator publishes under each message's boat."""

from __future__ import annotations

import zenoh.ext as zext

from oboat import codec
from oboat.messages import Ping
from oboat.testing import Collector, running, wait_until
from tests.runtime.ops import Dispatcher


def test_per_boat_outputs_go_under_each_messages_boat(router):
    client = router.client()
    got = Collector(client, "oboat/*/test/order", Ping)
    keys_seen = []
    sub = client.declare_subscriber("oboat/*/test/order", lambda s: keys_seen.append(str(s.key_expr)))
    with running(router, Dispatcher, name="dispatch", boat="fleet", host="shore") as node:
        wait_until(lambda: node.role == "active", 10)
        pub = client.declare_publisher("oboat/fleet/test/ping")
        # The node's subscription reaches this client through the router a moment later.
        wait_until(lambda: pub.matching_status.matching, 10, what="the node's subscription")
        # Published from the input callback: the first message to a boat declares its publisher.
        for seq in (1, 2, 1, 3):
            pub.put(codec.encode(Ping(boat="fleet", t=float(seq), seq=seq, sent_ns=0)))
        wait_until(lambda: len(got.messages) == 4, 10, what="four orders")
        assert sorted(set(keys_seen)) == ["oboat/b1/test/order", "oboat/b2/test/order",
                                          "oboat/b3/test/order"]
        assert all(k.split("/")[1] == m.boat for k, m in zip(keys_seen, got.messages))
        # A message whose boat is not a valid id is refused (the callback's error is counted).
        pub.put(codec.encode(Ping(boat="fleet", t=9.0, seq=0, sent_ns=0)))
        wait_until(lambda: sum(node.errors.values()) == 1, 10, what="the refused order")
        # A late joiner on one boat gets that boat's newest order from the cache.
        late = []
        adv = zext.declare_advanced_subscriber(
            client, "oboat/b1/test/order", lambda s: late.append(codec.decode(s.payload.to_bytes())),
            history=zext.HistoryConfig(detect_late_publishers=True))
        wait_until(lambda: late, 10, what="the cached order")
        assert [m.boat for m in late] == ["b1"]
        adv.undeclare()
    sub.undeclare()
    got.close()
