"""Sessions and routers made by the runtime use no Zenoh shared memory: a
message over Zenoh's 3 KB threshold goes over the link, and no 16 MB pool is
created or mapped (docs/runtime.md, "Shared memory")."""

from oboat.testing import Router, wait_until


def _zenoh_shm_mappings() -> set[str]:
    with open("/proc/self/maps") as f:
        return {line.split()[-1] for line in f
                if "/dev/shm/" in line and line.rstrip().endswith(".zenoh")}


def test_a_36_kb_message_crosses_without_a_shared_memory_pool():
    before = _zenoh_shm_mappings()
    router = Router()
    try:
        sender, receiver = router.client(), router.client()
        got = []
        receiver.declare_subscriber("oboat/test/big", lambda s: got.append(s.payload.to_bytes()))
        pub = sender.declare_publisher("oboat/test/big")
        payload = bytes(range(256)) * 144  # 36 KB, the size of a SitePredictions
        # Until the subscription has reached the publisher through the router.
        wait_until(lambda: got or pub.put(payload), 10, what="the message delivered")
        assert got[-1] == payload
        assert _zenoh_shm_mappings() - before == set()
    finally:
        router.close()
