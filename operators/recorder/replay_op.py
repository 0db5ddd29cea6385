"""Replay operator: a recorded mission store played back as live messages, and the clock.

Inputs:
    ``state/mission`` (MissionStatus): with ``wait_for_status``, the clock is
    held at the first recorded time until the (re-run) planner reports.
Outputs:
    ``sim/clock`` (ClockTick, ~20 Hz wall): the mission clock every operator
    of the dataflow follows (``mission.clock: sim``).
    The recorded messages on their original keys and types:
    ``sensor/gps`` (GpsFix), ``sensor/heading`` (Heading), ``sensor/water``
    (WaterSample), ``sensor/sonar`` (Depth | FishEvent | EchoPing),
    ``sensor/battery`` (Battery), ``sensor/thrusters`` (ThrusterStatus),
    ``state/nav`` (NavState), ``state/event`` (Event).
Parameters: ReplayParams
    ``store`` (the recorded mission file), ``speedup`` (mission s per wall s,
    default 30), ``keys`` (recorded keys to publish, relative to the boat;
    default ``sensor/**`` and ``state/nav``; ``state/mission``, ``plan/**``,
    ``habitat/**``, ``cmd/**``, ``sim/**`` and ``op/**`` are never replayed:
    the re-run operators produce them), ``boat`` (the recorded boat; "" = the
    store's mission boat, else this operator's boat), ``tail_s`` (mission
    time the clock keeps running after the last message), hold options.

Time: like ``operators.sim.world_op``, this operator *is* the clock source,
so its pacing loop is the one place here that reads the wall clock
(``time.monotonic``): recorded message ``k`` is published when
``t0 + wall_elapsed * speedup`` reaches its recorded ``t``, and a ClockTick
with that mission time goes out every ``tick_period_wall_s``. Mission time is
the recorded time, so every re-run operator sees the same timestamps as in
the original mission. When publishing falls more than ``max_lag_s`` behind,
the loop re-anchors (mission time slows) rather than dropping messages.
After the last message the clock runs ``tail_s`` more, then ticks with
``running=False`` at the end time until the operator stops ("replay done").

The store is read lazily in the pacing thread (SQLite connections belong to
their thread), so a long mission is never held in memory at once.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from typing import Optional, Union

import msgspec

from oboat import messages as m
from oboat.operator import Input, Operator, Output

from . import replay
from .store import MissionStore


class ReplayParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the replay.

    Parameters
    ----------
    store : str
        The recorded mission's SQLite file (opened read-only).
    speedup : float
        Mission seconds replayed per wall second.
    keys : tuple of str
        Recorded keys to publish (patterns relative to ``oboat/<boat>/``).
    boat : str
        The recorded boat ("" = the store's mission boat, else this operator's).
    tail_s : float
        Mission time (s) the clock keeps running after the last message.
    wait_for_status : bool
        Hold the clock at the first recorded time until a MissionStatus arrives.
    wait_wall_s : float
        Longest hold (wall s) for that status; the replay then starts anyway.
    lead_wall_s : float
        Extra hold (wall s) before the first message, for subscribers to join.
    max_lag_s : float
        Mission time (s) publishing may fall behind before the loop re-anchors.
    tick_period_wall_s : float
        Wall period (s) of the ClockTicks.
    """

    store: str = ""
    speedup: float = 30.0
    keys: tuple[str, ...] = replay.DEFAULT_KEYS
    boat: str = ""
    tail_s: float = 120.0
    wait_for_status: bool = False
    wait_wall_s: float = 60.0
    lead_wall_s: float = 0.0
    max_lag_s: float = 10.0
    tick_period_wall_s: float = 0.05

    def __post_init__(self):
        if not self.store:
            raise ValueError("store must name the recorded mission file")
        if not (0 < self.speedup <= 1000 and math.isfinite(self.speedup)):
            raise ValueError(f"speedup must be in (0, 1000], got {self.speedup}")
        replay.check_patterns(self.keys)
        for k in ("tail_s", "wait_wall_s", "lead_wall_s"):
            if not getattr(self, k) >= 0:
                raise ValueError(f"{k} must be >= 0, got {getattr(self, k)}")
        for k in ("max_lag_s", "tick_period_wall_s"):
            if not getattr(self, k) > 0:
                raise ValueError(f"{k} must be > 0, got {getattr(self, k)}")


class Replay(Operator):
    Params = ReplayParams
    inputs = {"mission": Input("state/mission", m.MissionStatus)}
    outputs = {
        "clock": Output("sim/clock", m.ClockTick),
        "gps": Output("sensor/gps", m.GpsFix),
        "heading": Output("sensor/heading", m.Heading),
        "water": Output("sensor/water", m.WaterSample),
        "sonar": Output("sensor/sonar", Union[m.Depth, m.FishEvent, m.EchoPing]),
        "battery": Output("sensor/battery", m.Battery),
        "thrusters": Output("sensor/thrusters", m.ThrusterStatus),
        "nav": Output("state/nav", m.NavState),
        "event": Output("state/event", m.Event),
    }

    def start(self) -> None:
        p = self.params
        store = MissionStore(p.store, readonly=True)  # raises clearly when missing
        try:
            info = store.mission() or {}
            span = store.time_range()
        finally:
            store.close()
        self.source_boat = p.boat or info.get("boat") or self.boat
        if self.source_boat in ("", "*"):
            self.source_boat = self.boat
        self.routes = [(name, out.key) for name, out in self.outputs.items() if name != "clock"]
        self.sent: Counter = Counter()
        self.skipped: Counter = Counter()  # not asked for, or produced by the re-run
        self.undeclared: Counter = Counter()  # asked for, but no output declared for the key
        self.lag_events = 0
        self.t_s = span[0] if span else 0.0
        self.done = False
        self._status = threading.Event()
        self._wake = threading.Event()
        self.log.info("replay: %s (mission %r, seed %s), boat %s, keys %s, speedup %.0fx, "
                      "recorded t %s", p.store, info.get("name"), info.get("seed"),
                      self.source_boat, ", ".join(p.keys), p.speedup,
                      f"{span[0]:.1f}..{span[1]:.1f} s" if span else "empty")
        self.background(self._pace_loop, "replay-pacing")

    def on_mission(self, msg: m.MissionStatus) -> None:
        self._status.set()

    # ------------------------------------------------------------- pacing
    def _tick(self, running: bool = True) -> None:
        self.publish("clock", m.ClockTick(boat=self.boat, t=self.t_s, speedup=self.params.speedup,
                                          running=running))

    def _send(self, item: replay.ReplayItem) -> None:
        name = replay.output_for(item.key, self.routes)
        if name is None:
            self.undeclared[item.key] += 1
            return
        try:
            self.publish(name, item.msg)
        except TypeError as exc:  # a type the key does not carry: drop and count
            self.dropped[item.key] = self.dropped.get(item.key, 0) + 1
            self.log.warning("replay: dropped a message on %s: %s", item.key, exc)
            return
        self.sent[item.key] += 1

    def _hold(self, until_wall: float, status: bool) -> None:
        """Tick at the start time (clock stopped) until ``until_wall`` or, if ``status``, a status."""
        p = self.params
        while not self.stopping and time.monotonic() < until_wall:
            if status and self._status.is_set():
                return
            self._tick(running=False)
            self._wake.wait(p.tick_period_wall_s)

    def _pace_loop(self) -> None:
        p = self.params
        store = MissionStore(p.store, readonly=True)
        try:
            self._replay(store)
        finally:
            store.close()

    def _replay(self, store: MissionStore) -> None:
        p = self.params
        items = replay.iter_schedule(store, self.source_boat, p.keys, self.skipped)
        pending: Optional[replay.ReplayItem] = next(items, None)
        if pending is None:
            self.log.warning("replay: no recorded message of boat %s on %s in %s",
                             self.source_boat, ", ".join(p.keys), p.store)
        else:
            self.t_s = pending.t
        # The clock source: the wall-clock reads of Oboat's replay (see the module docstring).
        if p.wait_for_status:
            self._hold(time.monotonic() + p.wait_wall_s, status=True)
            if not self._status.is_set() and not self.stopping:
                self.log.warning("replay: no mission status after %.0f s: starting anyway",
                                 p.wait_wall_s)
        self._hold(time.monotonic() + p.lead_wall_s, status=False)
        wall0, t0 = time.monotonic(), self.t_s
        end_t: Optional[float] = None
        last_tick = -math.inf
        while not self.stopping:
            now = time.monotonic()
            target = replay.mission_time_s(t0, wall0, now, p.speedup)
            sent = 0
            while pending is not None and pending.t <= target and sent < 500:
                self._send(pending)
                self.t_s = max(self.t_s, pending.t)
                pending = next(items, None)
                sent += 1
            if pending is not None and target - pending.t > p.max_lag_s:
                # Cannot keep up: re-anchor (mission time slows) instead of skipping messages.
                self.lag_events += 1
                wall0, t0 = now, pending.t
                target = pending.t
            if pending is None and end_t is None:
                end_t = self.t_s
                self.log.info("replay: last recorded message at t=%.1f s (%d sent); clock runs "
                              "%.0f s more", end_t, sum(self.sent.values()), p.tail_s)
            if end_t is not None:
                target = min(target, end_t + p.tail_s)
            self.t_s = max(self.t_s, target)
            if now - last_tick >= p.tick_period_wall_s:
                self._tick()
                last_tick = now
            if end_t is not None and self.t_s >= end_t + p.tail_s:
                break
            next_t = pending.t if pending is not None else end_t + p.tail_s
            wait = min(replay.wall_until_s(t0, wall0, next_t, p.speedup) - time.monotonic(),
                       p.tick_period_wall_s)
            if wait > 0:
                self._wake.wait(wait)
        if self.stopping:
            return
        self.done = True
        self.log.info("replay done: %d messages (%s) up to t=%.1f s; skipped %d (%s)%s%s",
                      sum(self.sent.values()), _counts(self.sent), self.t_s,
                      sum(self.skipped.values()), _counts(self.skipped),
                      f"; no output for {_counts(self.undeclared)}" if self.undeclared else "",
                      f"; fell behind {self.lag_events} times" if self.lag_events else "")
        # Keep the (stopped) clock visible so late subscribers still learn the end time.
        while not self.stopping:
            self._tick(running=False)
            self._wake.wait(p.tick_period_wall_s)

    def stop(self) -> None:
        self._wake.set()


def _counts(c: Counter) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(c.items())) or "none"


OPERATOR = Replay
