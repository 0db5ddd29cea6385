"""Mission clocks: UTC in the field, the simulator's clock in simulation.

Operators never read the wall clock; the runtime hands them one of these.
"""

from __future__ import annotations

import math
import threading
import time


class UtcClock:
    """Mission time = UTC epoch seconds; runs at wall speed."""

    speedup = 1.0

    def now(self) -> float:
        return time.time()

    def wall_delay(self, dt_mission_s: float) -> float:
        """Wall seconds until ``dt_mission_s`` of mission time has passed."""
        return max(0.0, dt_mission_s)

    @property
    def started(self) -> bool:
        return True


class SimClock:
    """Follows the simulator's ``ClockTick``s and interpolates between them.

    Between ticks, time advances at ``speedup`` x wall speed, but never more
    than the tick's ``lead_s`` past it: a process that waited for a core, or
    whose ticks were late, does not run ahead of the simulator (which may be
    waiting for it). It never goes backwards. Before the first tick it reads
    0 and ``started`` is False.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._t0 = 0.0
        self._wall0 = time.monotonic()
        self._speedup = 0.0
        self._last = 0.0
        self._lead_s = math.inf
        self._started = threading.Event()

    def tick(self, t_s: float, speedup: float, running: bool = True,
             lead_s: float = math.inf) -> None:
        with self._lock:
            # Re-anchor on the simulator's time even when the interpolation ran
            # ahead of it (a simulator slower than its nominal speedup): now()
            # then holds at the time already read until the simulator catches
            # up. Anchoring on the time read instead would keep every overshoot
            # and let this clock run away from the simulator's.
            self._t0 = float(t_s)
            self._wall0 = time.monotonic()
            self._speedup = float(speedup) if running else 0.0
            self._lead_s = float(lead_s)
        self._started.set()

    @property
    def speedup(self) -> float:
        return self._speedup

    @property
    def started(self) -> bool:
        return self._started.is_set()

    def wait_started(self, timeout_s: float) -> bool:
        return self._started.wait(timeout_s)

    def now(self) -> float:
        with self._lock:
            t = self._t0 + min((time.monotonic() - self._wall0) * self._speedup, self._lead_s)
            self._last = max(self._last, t)
            return self._last

    def wall_delay(self, dt_mission_s: float) -> float:
        sp = self._speedup
        if sp <= 0:
            return 0.05  # paused or not started: look again soon
        return max(0.0, dt_mission_s / sp)
