"""Inputs and queries of a node (a part of :class:`~oboat.runtime.Node`).

An input with history is subscribed from the start: heard while standing
by, its newest message per key is held and delivered on activation. One
without history is subscribed only while active (``_live_inputs``, declared
by the activation). Callbacks run on Zenoh's thread, or in arrival order on
the operator's own thread (``Operator.own_thread``: the inbox).
"""

from __future__ import annotations

import logging
import queue
import threading
from typing import Any, Callable

import msgspec
import zenoh

from . import codec, keys
from .operator import Operator

log = logging.getLogger("oboat.runtime")


class NodeInputs:
    """Subscribers, queryables and the inbox; uses ``_op`` (the active
    operator, None while standing by), the counters and ``_declared``."""

    def _init_inputs(self) -> None:
        #: Inputs without history: (key, callback), subscribed while active (``_live``).
        self._live_inputs: list[tuple[str, Callable]] = []
        self._live: list[Any] = []
        #: History inputs heard while not active: the newest message per (input, key).
        self._held: dict[tuple[str, str], Any] = {}
        self._held_lock = threading.Lock()
        #: Work for the operator's own thread (``Operator.own_thread``): (function, args).
        self._inbox = queue.SimpleQueue() if self.cls.own_thread else None

    def _declare_inputs(self) -> None:
        s = self.session
        self._inputs = self.cls.inputs_for(self.params)
        for iname, inp in self._inputs.items():
            key = keys.resolve(self.boat, inp.key)
            if inp.history:
                import zenoh.ext as zext

                self._declared.append(zext.declare_advanced_subscriber(
                    s, key, self._input_callback(iname, inp),
                    history=zext.HistoryConfig(detect_late_publishers=True),
                    recovery=zext.RecoveryConfig(heartbeat=True), subscriber_detection=True))
            else:
                # Declared while active only: a standby drops these anyway, and
                # each would still wake its process (a boat's standbys took the
                # 5 Hz GPS, the sonar and the NavStates for nothing).
                self._live_inputs.append((key, self._input_callback(iname, inp)))

        for qname, q in self.cls.queryables.items():
            self._declared.append(s.declare_queryable(
                keys.resolve(self.boat, q.key), self._query_callback(qname)))

    def _input_callback(self, iname: str, inp: Any) -> Callable:
        dec = codec.decoder(inp.type)

        def callback(sample: zenoh.Sample) -> None:
            if self._op is None and not inp.history:
                return  # standby: the active instance serves this input
            key = str(sample.key_expr)
            try:
                msg = dec.decode(sample.payload.to_bytes())
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                self.dropped[key] += 1
                self._log_drop(key, exc)
                return
            self.received[key] += 1
            self._dispatch(self._take_input, iname, key, msg)

        return callback

    def _take_input(self, iname: str, key: str, msg: Any) -> None:
        op = self._op
        if op is None:
            self._hold(iname, key, msg)
            return
        with op.lock:
            if self._op is not op:
                self._hold(iname, key, msg)
                return
            self._deliver(op, iname, key, msg)

    def _dispatch(self, fn: Callable, *args) -> None:
        """Run ``fn(*args)`` now, or on the operator's own thread (``Operator.own_thread``)."""
        if self._inbox is None:
            fn(*args)
        else:
            self._inbox.put((fn, args))

    def _inbox_loop(self) -> None:
        """The operator's own thread: inputs, merges and queries in arrival order."""
        while not self._stop.is_set():
            try:
                fn, args = self._inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                fn(*args)
            except Exception:  # the thread must outlive one bad message
                self.errors[fn.__name__] += 1
                log.exception("%s: error in %s", self.name, fn.__name__)

    def _hold(self, iname: str, key: str, msg: Any) -> None:
        with self._held_lock:
            held = self._held.get((iname, key))
            if held is None or getattr(msg, "t", 0.0) >= getattr(held, "t", 0.0):
                self._held[(iname, key)] = msg

    def _deliver(self, op: Operator, iname: str, key: str, msg: Any) -> None:
        inp = self._inputs[iname]
        handler_name = f"on_{inp.handler or iname}"
        try:
            if inp.with_key:
                getattr(op, handler_name)(msg, key)
            else:
                getattr(op, handler_name)(msg)
        except Exception:
            self.errors[handler_name] += 1
            log.exception("%s: error in %s on %s", self.name, handler_name, key)

    def _query_callback(self, qname: str) -> Callable:
        def callback(query: zenoh.Query) -> None:
            self._dispatch(self._answer_query, qname, query)  # a Query can be answered later

        return callback

    def _answer_query(self, qname: str, query: zenoh.Query) -> None:
        handler_name = f"on_query_{qname}"
        op = self._op
        if op is None:
            return  # standby: the active instance answers
        params = {k: v for k, v in query.selector.parameters}
        try:
            with op.lock:
                replies = getattr(op, handler_name)(str(query.key_expr), params)
            for rkey, payload in replies:
                query.reply(rkey, payload)
        except Exception:
            self.errors[handler_name] += 1
            log.exception("%s: error in %s", self.name, handler_name)

    def query(self, key: str, params: dict, timeout_s: float) -> list:
        sel = keys.resolve(self.boat, key)
        if params:
            sel += "?" + ";".join(f"{k}={v}" for k, v in params.items())
        out = []
        for reply in self.session.get(sel, timeout=timeout_s):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

