"""Timers and the simulator's clock of a node (a part of :class:`~oboat.runtime.Node`).

The operator's timers (``Operator.timers``) run on one thread while it is
active, re-armed at each activation; under the simulator's clock they wait
for it to start and follow its ticks.
"""

from __future__ import annotations

import heapq
import logging
import threading
from typing import Optional

import zenoh

from .clock import SimClock
from .messages import ClockTick
from .operator import Operator

log = logging.getLogger("oboat.runtime")


class NodeTimers:
    """The timer thread's loop; ``_timer_wake`` wakes it (a tick, an activation, the stop)."""

    def _init_timers(self) -> None:
        self._timer_wake = threading.Event()

    def _declare_timers(self) -> None:
        if isinstance(self.clock, SimClock):
            self._declared.append(self.session.declare_subscriber("oboat/*/sim/clock", self._on_clock))

    def _on_clock(self, sample: zenoh.Sample) -> None:
        tick = self._decode_or_drop(sample, ClockTick)
        if tick is None:
            return
        self.clock.tick(tick.t, tick.speedup, tick.running, tick.lead_s)
        self._timer_wake.set()

    def _timer_loop(self) -> None:
        periods = self.cls.timers()
        if not periods:
            return
        heap: list[tuple[float, str]] = []
        armed_for: Optional[Operator] = None
        while not self._stop.is_set():
            op = self._op
            if op is None or (isinstance(self.clock, SimClock) and not self.clock.started):
                armed_for = None
                self._timer_wake.wait(0.05)
                self._timer_wake.clear()
                continue
            now = self.clock.now()
            if armed_for is not op:
                heap = [(now + p, m) for m, p in periods.items()]
                heapq.heapify(heap)
                armed_for = op
            due, method = heap[0]
            if due <= now:
                heapq.heapreplace(heap, (max(due + periods[method], now), method))
                with op.lock:
                    if self._op is op:
                        try:
                            getattr(op, method)()
                        except Exception:
                            self.errors[method] += 1
                            log.exception("%s: error in timer %s", self.name, method)
                continue
            self._timer_wake.wait(min(self.clock.wall_delay(due - now), 0.05))
            self._timer_wake.clear()
