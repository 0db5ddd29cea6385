"""The Zenoh binding of an operator: subscribers, publishers, timers,
liveliness, active/standby placement, state snapshots and statistics.

One :class:`Node` runs one operator instance on one Zenoh session. Its
concerns live in parts it is composed of, one module each:
:mod:`~oboat.node_inputs` (subscribers, queryables, the inbox),
:mod:`~oboat.node_outputs` (publishers, blocked puts, clock holds),
:mod:`~oboat.node_snapshots`, :mod:`~oboat.node_election` (who is active),
:mod:`~oboat.node_timers` and :mod:`~oboat.node_stats`. This module holds
the node's life: start, activation and hand-over of the operator, stop.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Callable, Optional

import msgspec
import zenoh

from . import codec, keys
from .clock import UtcClock
from .node_election import ELECTION_GRACE_S, NodeElection
from .node_inputs import NodeInputs
from .node_outputs import HOLD_AFTER_S, PUT_BLOCKED_S, NodeOutputs
from .node_snapshots import NodeSnapshots
from .node_stats import NodeStats
from .node_timers import NodeTimers
from .operator import Binding, MissionContext, Operator

__all__ = ["ELECTION_GRACE_S", "HANDOVER_WAIT_S", "HOLD_AFTER_S", "PUT_BLOCKED_S", "Node"]

log = logging.getLogger("oboat.runtime")

#: How long a new active instance waits for the old one's final snapshot.
HANDOVER_WAIT_S = 2.0


class Node(NodeInputs, NodeOutputs, NodeSnapshots, NodeElection, NodeTimers, NodeStats, Binding):
    """Run ``cls`` on ``session``.

    Parameters
    ----------
    session : zenoh.Session
    cls : Operator subclass
    name, boat, host : str
        Operator id, the boat it serves, the host it runs on.
    params : Params instance, or a dict to decode
    seed : int
    clock : UtcClock | SimClock
    placement : list of str
        Hosts the operator is placed on, in preference order; ``[host]`` when
        it runs in one place.
    """

    def __init__(self, session: zenoh.Session, cls: type[Operator], *, name: str, boat: str,
                 host: str, params: Any = None, seed: int = 0,
                 clock: Optional[Any] = None, placement: Optional[list[str]] = None,
                 mission: Optional[MissionContext] = None):
        cls.check_declarations()
        keys.check_id(name, "operator id")
        keys.check_boat(boat)
        keys.check_id(host, "host name")
        self.session = session
        self.cls = cls
        self.name, self.boat, self.host = name, boat, host
        self.params = params if isinstance(params, cls.Params) else cls.decode_params(params)
        self.seed = seed
        self.mission = mission if mission is not None else MissionContext(seed=seed)
        self.clock = clock or UtcClock()
        self.placement = list(placement or [host])
        if host not in self.placement:
            raise ValueError(f"host {host!r} not in placement {self.placement}")

        self.role = "starting"
        self.activations = 0
        #: The exception of a failed ``Operator.start()``; the node then stays "failed".
        self.start_error: Optional[BaseException] = None
        #: Whether the last activation took over from another host (it had stood by).
        self.start_was_takeover = False

        self._stop = threading.Event()
        self._lock = threading.RLock()  # guards role changes; op.lock guards callbacks
        self._op: Optional[Operator] = None
        self._instance: Optional[_Instance] = None
        self._declared: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._init_stats()
        self._init_inputs()
        self._init_outputs()
        self._init_snapshots()
        self._init_election()
        self._init_timers()

    # ------------------------------------------------------------------ start
    def start(self) -> "Node":
        self._declare_outputs()
        self._declare_inputs()
        self._declare_timers()
        self._declare_election()
        self._declare_snapshots()
        self._declare_stats()
        self._announce()

        th = threading.Thread(target=self._timer_loop, name=f"{self.name}-timers", daemon=True)
        th.start()
        self._threads.append(th)
        if self._inbox is not None:
            th = threading.Thread(target=self._inbox_loop, name=f"{self.name}-inbox", daemon=True)
            th.start()
            self._threads.append(th)
        self._first_election()
        return self

    # ------------------------------------------------------------ activation
    def _activate(self, snapshot_after: Optional[float]) -> None:
        self.start_was_takeover = self.role == "standby"
        if snapshot_after is not None and self.cls.State is not None:
            with self._snapshot_cv:
                self._snapshot_cv.wait_for(
                    lambda: self._snapshot_arrival >= snapshot_after, HANDOVER_WAIT_S)
        instance = _Instance(self)
        try:
            op = self.cls(name=self.name, boat=self.boat, host=self.host, params=self.params,
                          seed=self.seed, binding=instance, placement=self.placement,
                          mission=self.mission)
        except Exception as exc:  # a constructor that fails is a start that fails
            self._failed(exc)
            return
        with op.lock:
            snap = self._latest_snapshot
            if snap is not None and self.cls.State is not None:
                try:
                    op.restore(codec.decode(snap.state, self.cls.State))
                    log.info("%s@%s: restored snapshot %d from %s", self.name, self.host,
                             snap.seq, snap.host)
                except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                    log.error("%s: snapshot from %s unusable: %s", self.name, snap.host, exc)
            self._op = op
            self._instance = instance
            # Subscribed before the role says active: whoever waits for the role
            # may publish at once.
            self._live = [self.session.declare_subscriber(key, cb) for key, cb in self._live_inputs]
            self.role = "active"
            self.activations += 1
            log.info("%s@%s: active", self.name, self.host)
            try:
                op.start()
            except Exception as exc:
                # A half-started operator gets no input, timer, query or stop().
                self._op = None
                self._instance = None
                instance.stop_event.set()
                self._failed(exc)
            else:
                with self._held_lock:
                    held, self._held = self._held, {}
                for (iname, key), msg in sorted(held.items(), key=lambda kv: getattr(kv[1], "t", 0.0)):
                    self._deliver(op, iname, key, msg)
        if self.start_error is not None:
            self._undeclare_live()  # not under op.lock: a callback in flight may wait for it
            return
        self._timer_wake.set()

    def _failed(self, exc: BaseException) -> None:
        """The operator could not start: the node stays failed and the worker exits."""
        self.errors["start"] += 1
        self.role = "failed"
        self.start_error = exc

    def _undeclare_live(self) -> None:
        live, self._live = self._live, []
        _undeclare(live)

    def _deactivate(self) -> None:
        op = self._op
        self._undeclare_live()  # not under op.lock: a callback in flight may wait for it
        with op.lock:
            if self.cls.State is not None:
                self.save_state(op.snapshot())
            self._op = None
            self._instance.stop_event.set()
            try:
                op.stop()
            except Exception:
                log.exception("%s: error in stop", self.name)
        self.role = "standby"
        log.info("%s@%s: standby (handed over)", self.name, self.host)

    # -------------------------------------------------------------- Binding
    # -------------------------------------------------------------- Binding
    def now(self) -> float:
        return self.clock.now()

    def sleep(self, dt_s: float, stop_event: Optional[threading.Event] = None) -> bool:
        until = self.clock.now() + dt_s
        ev = stop_event or self._stop
        while not (self._stop.is_set() or ev.is_set()):
            left = until - self.clock.now()
            if left <= 0:
                return True
            ev.wait(min(self.clock.wall_delay(left), 0.05))
        return False

    def background(self, fn: Callable[[], None], name: str) -> None:
        def run():
            try:
                fn()
            except Exception:
                self.errors[name] += 1
                log.exception("%s: background %s failed", self.name, name)

        th = threading.Thread(target=run, name=f"{self.name}-{name}", daemon=True)
        self._threads.append(th)
        th.start()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    @property
    def operator(self) -> Optional[Operator]:
        """The active operator instance; None on a standby, failed or closed node."""
        return self._op

    # ------------------------------------------------------------------ stop
    # ------------------------------------------------------------------ stop
    def close(self) -> None:
        """Stop the operator (``stop()`` callback) and undeclare everything."""
        if self._stop.is_set():
            return
        with self._lock:
            op = self._op
            self._stop.set()
            self._timer_wake.set()
            if op is not None:
                self._instance.stop_event.set()
                with op.lock:
                    try:
                        op.stop()
                    except Exception:
                        log.exception("%s: error in stop", self.name)
            self._op = None
            self.role = "stopped"
        self._undeclare_live()
        for th in self._threads:
            th.join(timeout=0.5)
        _undeclare(reversed(self._declared))
        _undeclare([self._token])



def _undeclare(entities) -> None:
    """Undeclare each Zenoh entity; one already gone with the session is no error."""
    for entity in entities:
        try:
            entity.undeclare()
        except Exception:  # already gone with the session
            pass


class _Instance(Binding):
    """One activation of an operator: the node's services plus its own stop flag,
    so a stepped-down instance's background threads end while a new one runs."""

    def __init__(self, node: Node):
        self.node = node
        self.stop_event = threading.Event()

    def now(self) -> float:
        return self.node.clock.now()

    def sleep(self, dt_s: float) -> bool:
        return self.node.sleep(dt_s, self.stop_event)

    def publish(self, output: str, msg: Any) -> None:
        if self.stop_event.is_set():
            return  # a stepped-down instance must not publish beside the new active one
        self.node.publish(output, msg)

    def save_state(self, state: Any) -> None:
        self.node.save_state(state)

    def background(self, fn: Callable[[], None], name: str) -> None:
        self.node.background(fn, name)

    def query(self, key: str, params: dict, timeout_s: float) -> list:
        return self.node.query(key, params, timeout_s)

    def job(self, kind: str):
        return self.node.job(kind)

    @property
    def stopping(self) -> bool:
        return self.stop_event.is_set() or self.node._stop.is_set()
