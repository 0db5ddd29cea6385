"""The Zenoh binding of an operator: subscribers, publishers, timers,
liveliness, active/standby placement, state snapshots and statistics.

One :class:`Node` runs one operator instance on one Zenoh session. Its
concerns live in parts it is composed of, one module each:
:mod:`~oboat.node_inputs` (subscribers, queryables, the inbox),
:mod:`~oboat.node_outputs` (publishers, blocked puts, clock holds),
:mod:`~oboat.node_snapshots`, :mod:`~oboat.node_election` (who is active),
:mod:`~oboat.node_timers`, :mod:`~oboat.node_stats` and
:mod:`~oboat.node_activation` (an operator instance made, restored, started,
handed over). This module holds the node's life: its parts made and
declared, the services it gives the operator (time, sleep, threads), stop.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Callable, Optional

import zenoh

from . import keys
from .clock import UtcClock
from .node_activation import HANDOVER_WAIT_S, NodeActivation, undeclare_all
from .node_election import ELECTION_GRACE_S, NodeElection
from .node_inputs import NodeInputs
from .node_outputs import HOLD_AFTER_S, PUT_BLOCKED_S, NodeOutputs
from .node_snapshots import NodeSnapshots
from .node_stats import NodeStats
from .node_timers import NodeTimers
from .operator import Binding, MissionContext, Operator

__all__ = ["ELECTION_GRACE_S", "HANDOVER_WAIT_S", "HOLD_AFTER_S", "PUT_BLOCKED_S", "Node"]

log = logging.getLogger("oboat.runtime")


class Node(NodeActivation, NodeInputs, NodeOutputs, NodeSnapshots, NodeElection, NodeTimers,
           NodeStats, Binding):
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
        self._instance = None  # the activation's Binding (node_activation._Instance)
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
        undeclare_all(reversed(self._declared))
        undeclare_all([self._token])
