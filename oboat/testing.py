"""Test support: an in-process router, operators against it, deadline waits.

Used by ``tests/conftest.py``; importable by any project's tests.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator, Optional

import zenoh

from . import codec
from .clock import UtcClock
from .harness import seed_of
from .operator import MissionContext
from .runtime import Node
from .session import open_client, open_router, router_locators


def wait_until(condition: Callable[[], Any], timeout_s: float = 10.0, interval_s: float = 0.02,
               what: str = "condition") -> Any:
    """Poll ``condition`` until it returns a truthy value; raise TimeoutError at the deadline."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise TimeoutError(f"{what} not met within {timeout_s} s")
        time.sleep(interval_s)


class Router:
    """A Zenoh router in this process on an ephemeral loopback port, multicast off."""

    def __init__(self):
        self.session = open_router(["tcp/127.0.0.1:0"])
        self.endpoints = router_locators(self.session)
        self._clients: list[zenoh.Session] = []

    @property
    def endpoint(self) -> str:
        return self.endpoints[0]

    def client(self) -> zenoh.Session:
        """A client session connected to this router (closed with the router)."""
        s = open_client(self.endpoints)
        self._clients.append(s)
        return s

    def close(self) -> None:
        for s in self._clients:
            s.close()
        self.session.close()


@contextmanager
def running(router: Router, cls, *, name: str = "", boat: str = "b1", host: str = "test",
            params: Optional[dict] = None, clock=None, placement=None, seed: Optional[int] = None,
            mission: Optional[MissionContext] = None) -> Iterator[Node]:
    """Run an operator on its own session against ``router`` for the ``with`` block."""
    session = open_client(router.endpoints)
    node = Node(session, cls, name=name or cls.__name__.lower(), boat=boat, host=host,
                params=params, seed=seed_of(seed, mission), clock=clock or UtcClock(),
                placement=placement,
                mission=mission)
    try:
        node.start()
        yield node
    finally:
        node.close()
        session.close()


class Collector:
    """Subscribe to a key and keep decoded messages (and undecodable payloads)."""

    def __init__(self, session: zenoh.Session, key: str, typ: Any = None):
        self.messages: list[Any] = []
        self.raw: list[bytes] = []
        dec = codec.decoder(typ) if typ is not None else codec.decoder()

        def cb(sample):
            data = sample.payload.to_bytes()
            self.raw.append(data)
            try:
                self.messages.append(dec.decode(data))
            except Exception:
                pass

        self._sub = session.declare_subscriber(key, cb)

    def close(self):
        self._sub.undeclare()
