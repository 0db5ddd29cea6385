"""Outputs and declared jobs of a node (a part of :class:`~oboat.runtime.Node`).

A per-boat output is declared on its first message for each boat; a put
that blocks over :data:`PUT_BLOCKED_S` is counted. Under the simulator's
clock a declared job that runs long holds the world at 1x (``sim/hold``).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Optional

import zenoh

from . import codec, keys
from .clock import SimClock
from .messages import ClockHold
from .operator import Job

log = logging.getLogger("oboat.runtime")

#: A put that takes longer than this (wall s) is counted and logged as
#: blocked: a reliable (BLOCK) subscriber downstream is not reading.
PUT_BLOCKED_S = 0.25
#: A declared job still running after this (wall s) holds the simulator's
#: clock at 1x until it ends (``Operator.job``); shorter ones never do, so the
#: planner's many quick steps do not make the world change pace.
HOLD_AFTER_S = 0.05


class NodeOutputs:
    """Publishers (``_publishers``: output or ``output@boat`` -> (publisher,
    types, per-type encodings)) and the clock-hold publisher."""

    def _init_outputs(self) -> None:
        self._publishers: dict[str, tuple[Any, tuple[type, ...], Any]] = {}
        self._hold_pub = None
        # Its own lock, not the role lock: a job's timer thread takes it while
        # holding the job's lock, and a role change can wait on that job.
        self._hold_pub_lock = threading.Lock()

    def _declare_outputs(self) -> None:
        for oname, out in self.cls.outputs.items():
            if out.per_boat:
                keys.check_suffix(out.key)  # declared on first use, one per boat
            else:
                self._publishers[oname] = self._declare_output(keys.resolve(self.boat, out.key), out)

    def _declare_output(self, key: str, out) -> tuple[Any, tuple[type, ...], Any]:
        s = self.session
        types = out.types
        enc = zenoh.Encoding(codec.encoding_name(types[0])) if len(types) == 1 else None
        if out.history > 0:
            import zenoh.ext as zext

            pub = zext.declare_advanced_publisher(
                s, key, encoding=enc,
                cache=zext.CacheConfig(max_samples=out.history),
                sample_miss_detection=zext.MissDetectionConfig(heartbeat=0.5),
                publisher_detection=True,
            )
        else:
            pub = s.declare_publisher(
                key, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
        self._declared.append(pub)
        per_type = {t: zenoh.Encoding(codec.encoding_name(t)) for t in types} if enc is None else None
        return pub, types, per_type

    def publish(self, output: str, msg: Any) -> None:
        out = self.cls.outputs.get(output)
        if out is None:
            raise KeyError(f"{self.cls.__name__} has no output {output!r}")
        if out.per_boat:
            boat = keys.check_id(getattr(msg, "boat", None), "boat id")
            with self._lock:
                entry = self._publishers.get(f"{output}@{boat}")
                if entry is None:
                    entry = self._declare_output(keys.boat_key(boat, out.key), out)
                    self._publishers[f"{output}@{boat}"] = entry
        else:
            entry = self._publishers[output]
        pub, types, per_type = entry
        if not isinstance(msg, types):
            raise TypeError(f"output {output!r} takes {[t.__name__ for t in types]}, "
                            f"got {type(msg).__name__}")
        payload = codec.encode(msg)
        t0 = time.monotonic()
        if per_type is None:
            pub.put(payload)
        else:
            pub.put(payload, encoding=per_type[type(msg)])
        took = time.monotonic() - t0
        self.sent[output] += 1
        if took > PUT_BLOCKED_S:
            self.blocked[output] += 1
            self.blocked_s += took
            log.warning("%s: a put on %s blocked for %.2f s (%d so far)", self.name, output,
                        took, sum(self.blocked.values()))

    def job(self, kind: str):
        return _HoldJob(self, kind)

    def _send_hold(self, holder: str, held: bool) -> None:
        with self._hold_pub_lock:  # one publisher for every job's timer thread
            if self._hold_pub is None:
                self._hold_pub = self.session.declare_publisher(
                    keys.boat_key(self.boat if self.boat != "*" else keys.FLEET, "sim/hold"),
                    encoding=zenoh.Encoding(codec.encoding_name(ClockHold)),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE)
                self._declared.append(self._hold_pub)
        self._hold_pub.put(codec.encode(ClockHold(boat=self.boat, t=self.clock.now(),
                                                  holder=holder, held=held)))


class _HoldJob:
    """A declared job in process mode: under the simulator's clock, one that lasts
    over HOLD_AFTER_S of wall time holds the world at 1x until it ends, so that
    it costs the mission what it would cost a real boat (docs/simulator.md)."""

    def __init__(self, node: "NodeOutputs", kind: str):
        self.node, self.job = node, Job(kind)
        self.holder = f"{node.name}@{node.host}:{kind}"
        self._timer: Optional[threading.Timer] = None
        self._held = False
        self._lock = threading.Lock()

    def _begin(self) -> None:
        # Sent under the lock: a job ending while this thread waits for a core
        # between deciding and sending would otherwise send its release first,
        # and the world would run at 1x until the hold lapsed.
        with self._lock:
            if self._timer is None:
                return  # ended meanwhile
            self._held = True
            try:
                self.node._send_hold(self.holder, True)
            except zenoh.ZError as err:  # session closing
                log.debug("hold not sent: %s", err)

    def __enter__(self) -> Job:
        if isinstance(self.node.clock, SimClock):
            self._timer = threading.Timer(HOLD_AFTER_S, self._begin)
            self._timer.daemon = True
            self._timer.start()
        return self.job

    def __exit__(self, *exc) -> None:
        with self._lock:
            timer, self._timer = self._timer, None
            held = self._held
        if timer is not None:
            timer.cancel()
        if held:
            try:
                self.node._send_hold(self.holder, False)
            except zenoh.ZError as err:
                log.debug("hold release not sent: %s", err)

