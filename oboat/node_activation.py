"""Activation and hand-over of an operator (a part of :class:`~oboat.runtime.Node`).

When the election makes a node active, ``_activate`` makes the operator
instance, restores the latest snapshot (waiting briefly for the old active
one's last), subscribes its live inputs, starts it and delivers what was
held meanwhile; ``_deactivate`` saves its state and stops it when another
host takes over. Each activation gets its own :class:`_Instance`, the
Binding the operator sees, so that a stepped-down instance goes quiet.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Callable, Optional

import msgspec

from . import codec
from .operator import Binding

log = logging.getLogger("oboat.runtime")

#: How long a new active instance waits for the old one's final snapshot.
HANDOVER_WAIT_S = 2.0


class NodeActivation:
    """Making, starting and stopping the operator instance as the election decides."""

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
        undeclare_all(live)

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


def undeclare_all(entities) -> None:
    """Undeclare each Zenoh entity; one already gone with the session is no error."""
    for entity in entities:
        try:
            entity.undeclare()
        except Exception:  # already gone with the session
            pass


class _Instance(Binding):
    """One activation of an operator: the node's services plus its own stop flag,
    so a stepped-down instance's background threads end while a new one runs."""

    def __init__(self, node):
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
