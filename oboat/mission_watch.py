"""The launcher's view of the mission: when it is done, and its summary.

It listens to every boat's ``state/mission`` and ``habitat/metrics`` and ends
``oboat run`` once each boat of the hosts being run reports ``done`` (or
``lost``, from a fleet planner) and its habitat model has published its
``final`` metrics (or the mission's ``final_wait_s`` of wall time have
passed since ``done``: a mission whose model cannot be fitted still ends; a
lost boat's model is not waited for).
"""

from __future__ import annotations

import threading
import time
from typing import Optional

from . import codec
from .dataflow import Dataflow
from .messages import (Battery, ClockTick, Depth, FishEvent, Metrics, MissionStatus, NavState,
                       RoiSet, StagePlan, TruePose, WaterSample)
from .mission_outcome import outcome_lines, stage2_outcome

#: Wall seconds between progress lines.
PROGRESS_EVERY_S = 5.0


class MissionWatch:
    """Parameters
    ----------
    flow : Dataflow
    hosts : list of str, optional
        The hosts being run (their boats are watched).
    clock : callable, optional
        What ``final_wait_s`` is counted in: wall time (the default), or
        mission time in lockstep.
    """

    def __init__(self, flow: Dataflow, hosts: Optional[list[str]] = None,
                 clock=time.monotonic):
        self.flow = flow
        self._clock = clock
        names = hosts or list(flow.hosts)
        self.boats = sorted({flow.hosts[h].boat for h in names if flow.hosts[h].boat}) or flow.boats()
        self.status: dict[str, MissionStatus] = {}
        self.metrics: dict[str, dict[str, Metrics]] = {}
        self.plans: dict[str, dict[int, StagePlan]] = {}
        #: Every plan per boat, by route id (stage 2 is replanned), and every status.
        self.all_plans: dict[str, dict[int, StagePlan]] = {}
        self.statuses: dict[str, list[MissionStatus]] = {}
        self.roisets: dict[str, RoiSet] = {}
        self.truth: dict[str, TruePose] = {}
        self.first_truth: dict[str, TruePose] = {}
        self.mission_t = 0.0
        #: The first clock tick's mission time: a replayed field store's clock is
        #: UTC epoch seconds, so durations count from here, not from 0.
        self.mission_t0: Optional[float] = None
        self.done_at: dict[str, float] = {}
        self.wall0 = time.monotonic()
        self.wall_end: Optional[float] = None
        self.nav: dict[str, NavState] = {}
        self.battery: dict[str, Battery] = {}
        self.samples: dict[str, int] = {}
        self.fish: dict[str, int] = {}
        self.speedup = 0.0
        self._last_progress = time.monotonic()
        self._session = None
        self._subs: list = []
        self._attached = False
        self._lock = threading.Lock()

    def inputs(self) -> list[tuple[str, object, object]]:
        """(key, message type, handler) of everything the watch follows."""
        return [
            ("oboat/*/state/mission", MissionStatus, self._on_status),
            ("oboat/*/habitat/metrics", Metrics, self._on_metrics),
            ("oboat/*/plan/*", StagePlan, self._on_plan),
            ("oboat/*/plan/rois", RoiSet, self._on_roiset),
            ("oboat/*/sim/truth", TruePose, self._on_truth),
            ("oboat/*/sim/clock", ClockTick, self._on_clock),
            ("oboat/*/state/nav", NavState, self._on_nav),
            ("oboat/*/sensor/battery", Battery, self._on_battery),
            ("oboat/*/sensor/water", WaterSample, self._on_water),
            ("oboat/*/sensor/sonar", Depth | FishEvent, self._on_sonar),
            # fish the habitat operator detects from echogram pings (a Ping2 sends no fish)
            ("oboat/*/habitat/fish", FishEvent, self._on_sonar),
        ]

    def attach(self, observe) -> None:
        """Follow the mission through ``observe(key, type, handler)`` (a lockstep run's bus)."""
        for key, typ, handler in self.inputs():
            observe(key, typ, handler)
        self._attached = True

    def _open(self, launcher) -> None:
        import zenoh

        from .session import client_config

        host = next(iter(launcher.routers), None) or launcher.hosts[0]
        self._session = zenoh.open(client_config(self.flow, host, launcher.endpoints.get(host)))
        s = self._session
        self._subs = [s.declare_subscriber(key, self._cb(typ, handler))
                      for key, typ, handler in self.inputs()]
        self._attached = True

    @staticmethod
    def _cb(typ, handler):
        dec = codec.decoder(typ)

        def cb(sample):
            try:
                msg = dec.decode(sample.payload.to_bytes())
            except Exception:  # another type on a wildcard key, or garbage: not ours
                return
            handler(msg)

        return cb

    def _on_status(self, st: MissionStatus) -> None:
        with self._lock:
            self.statuses.setdefault(st.boat, []).append(st)
            self.status[st.boat] = st
            if st.state in ("done", "lost"):  # lost: the fleet planner gave up on it
                self.done_at.setdefault(st.boat, self._clock())

    def _on_metrics(self, m: Metrics) -> None:
        with self._lock:
            self.metrics.setdefault(m.boat, {})[m.name] = m

    def _on_plan(self, p: StagePlan) -> None:
        with self._lock:
            self.plans.setdefault(p.boat, {})[p.stage] = p
            self.all_plans.setdefault(p.boat, {})[p.route_id] = p

    def _on_roiset(self, r: RoiSet) -> None:
        with self._lock:
            if r.boat not in self.roisets or r.t >= self.roisets[r.boat].t:
                self.roisets[r.boat] = r

    def _on_truth(self, p: TruePose) -> None:
        with self._lock:
            self.first_truth.setdefault(p.boat, p)
            self.truth[p.boat] = p

    def _on_clock(self, tick: ClockTick) -> None:
        if self.mission_t0 is None:
            self.mission_t0 = tick.t
        self.mission_t0 = min(self.mission_t0, tick.t)
        self.mission_t = max(self.mission_t, tick.t)
        self.speedup = tick.speedup

    def _on_nav(self, nav: NavState) -> None:
        self.nav[nav.boat] = nav

    def _on_battery(self, b: Battery) -> None:
        self.battery[b.boat] = b

    def _on_water(self, w: WaterSample) -> None:
        with self._lock:
            self.samples[w.boat] = self.samples.get(w.boat, 0) + 1

    def _on_sonar(self, m) -> None:
        if isinstance(m, FishEvent):
            with self._lock:
                self.fish[m.boat] = self.fish.get(m.boat, 0) + 1

    def progress_lines(self) -> list[str]:
        """One line per boat: stage, route done, samples, fish, energy, time left."""
        out = []
        with self._lock:
            for b in self.boats:
                st, nav, bat = self.status.get(b), self.nav.get(b), self.battery.get(b)
                parts = [f"t {self.elapsed_s():6.0f} s", f"stage {st.stage} {st.state}" if st else "waiting"]
                plan = self.plans.get(b, {}).get(st.stage if st else 0)
                if nav is not None and plan is not None and plan.length_m > 0:
                    done = max(0.0, 1.0 - nav.distance_to_go_m / plan.length_m)
                    parts.append(f"route {100 * done:3.0f} %")
                    # Time left on this route at the planned speed, in wall seconds.
                    left_s = nav.distance_to_go_m / max(nav.speed_mps, 0.5)
                    if self.speedup > 0:
                        parts.append(f"~{left_s / self.speedup:.0f} s left on it")
                parts.append(f"{self.samples.get(b, 0)} samples")
                parts.append(f"{self.fish.get(b, 0)} fish events")
                if bat is not None:
                    parts.append(f"{bat.energy_wh:.0f}/{bat.capacity_wh:.0f} Wh")
                out.append(f"boat {b}: " + ", ".join(parts))
        return out

    def progress(self, launcher) -> None:
        """Print the progress lines every PROGRESS_EVERY_S (called by the launcher's loop)."""
        now = time.monotonic()
        if not self._attached or now - self._last_progress < PROGRESS_EVERY_S:
            return
        self._last_progress = now
        launcher.say("\n".join(f"{'mission':<22}| {line}" for line in self.progress_lines()))

    def done(self, launcher=None) -> bool:
        if not self._attached:
            self._open(launcher)
        now = self._clock()
        with self._lock:
            if not self.boats:
                return False
            for b in self.boats:
                if b not in self.done_at:
                    return False
                final = ("final" in self.metrics.get(b, {})
                         or self.status[b].state == "lost")
                if not final and now - self.done_at[b] < self.flow.mission.final_wait_s:
                    return False
        self.wall_end = time.monotonic()
        return True

    def close(self) -> None:
        if self._session is not None:
            for s in self._subs:
                s.undeclare()
            self._session.close()
            self._session = None

    def elapsed_s(self) -> float:
        """Mission seconds since the first clock tick (0 before any)."""
        return 0.0 if self.mission_t0 is None else self.mission_t - self.mission_t0

    def summary_lines(self) -> list[str]:
        wall = (self.wall_end or time.monotonic()) - self.wall0
        run = self.elapsed_s()
        lines = [f"mission {self.flow.mission.name}: {run:.0f} s of mission time in "
                 f"{wall:.0f} s of wall time ({run / max(wall, 1e-9):.1f}x real time)"]
        for b in self.boats:
            st = self.status.get(b)
            outcome = stage2_outcome(self.all_plans.get(b, {}).values(), self.statuses.get(b, []),
                                     self.roisets.get(b))
            state = "DEGRADED (planner: done)" if outcome.degraded else st.state if st else ""
            lines.append(f"boat {b}: " + (f"stage {st.stage} {state} — {st.detail}" if st
                                          else "no mission status"))
            if outcome.degraded:
                lines.append(f"  degraded: {outcome.degraded}")
            t0, t1 = self.first_truth.get(b), self.truth.get(b)
            if t0 and t1:
                lines.append(f"  energy used {t0.energy_wh - t1.energy_wh:.1f} Wh, "
                             f"{t1.energy_wh:.1f} Wh left")
            p1 = self.plans.get(b, {}).get(1)
            if p1 is not None:
                lines.append(f"  stage 1 plan: {p1.length_m:.0f} m, {p1.energy_wh:.1f} Wh")
            if p1 is not None or outcome.plans:
                lines += [f"  {line}" for line in outcome_lines(outcome)]
            for name, m in sorted(self.metrics.get(b, {}).items()):
                v = m.values
                lines.append(f"  model {name}: " + ", ".join(
                    f"{k} {v[k]:.3f}" for k in ("auc", "accuracy", "precision", "recall", "tss", "brier")
                    if isinstance(v.get(k), float)))
        return lines

    def print_summary(self) -> None:
        for line in self.summary_lines():
            print(line)
