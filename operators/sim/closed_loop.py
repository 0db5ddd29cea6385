"""Closed-loop simulation of the pure pilot on ``operators.sim.dynamics`` (tests and bench).

Sensors are made from the true state with seeded noise: GPS (position,
speed over ground) at ``gps_hz``, compass heading and rate of turn at
``heading_hz``, ESC telemetry at ``telemetry_hz`` from
``operators.sim.power.esc_telemetry``. The pilot steps at ``control_hz``
and after every GPS and heading message, like the operator. A command
reaches the thrusters ``command_lag_s`` after the pilot made it; while
``link_on`` is False (the motor link is down) commands are lost, the
thrusters hold the last one they got and no telemetry comes back.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from oboat.messages import GpsFix, Heading, Route, ThrusterStatus, Waypoint
from operators.control.failsafe import Geofence
from operators.control.pilot import Pilot, PilotParams
from operators.geodesy import LocalFrame
from operators.domain.boat import Boat, default_boat
from operators.sim.dynamics import BoatState, ground_velocity_ne, step_boat
from operators.sim.power import esc_telemetry

ORIGIN = (59.91, 10.75)


@dataclass
class SimConfig:
    dt_s: float = 0.05
    control_hz: float = 10.0
    gps_hz: float = 5.0
    heading_hz: float = 10.0
    telemetry_hz: float = 5.0  # 0 = no ESC telemetry
    gps_noise_m: float = 0.3
    speed_noise_mps: float = 0.05
    course_noise_deg: float = 1.5  # at 1.5 m/s
    heading_noise_deg: float = 0.5
    rate_noise_dps: float = 0.5
    rate_of_turn: bool = True  # False: the compass gives headings only
    command_lag_s: float = 0.0
    current_ne_mps: tuple = (0.0, 0.0)
    seed: int = 0


@dataclass
class Trace:
    t: list = field(default_factory=list)
    en: list = field(default_factory=list)
    heading: list = field(default_factory=list)
    thrust: list = field(default_factory=list)
    nav: list = field(default_factory=list)
    events: list = field(default_factory=list)  # (t, kind, text)

    def arrays(self):
        return np.array(self.t), np.array(self.en), np.array(self.heading), np.array(self.thrust)


class ClosedLoop:
    """A pilot driving the simulated hull.

    ``boat`` is the boat description the pilot is given (default the
    shipped boat); ``sim_boat`` the one simulated (default the same): a
    different one tests the pilot on a boat unlike its model.
    """

    def __init__(self, params: PilotParams = PilotParams(), cfg: SimConfig = SimConfig(),
                 start_en=(0.0, 0.0), start_heading_rad: float = 0.0,
                 fence: Optional[Geofence] = None, dock_en=None,
                 boat: Optional[Boat] = None, sim_boat: Optional[Boat] = None):
        self.cfg = cfg
        boat = boat if boat is not None else default_boat()
        self.hull = sim_boat if sim_boat is not None else boat
        self.frame = LocalFrame(*ORIGIN)
        self.pilot = Pilot(params, self.frame, boat, fence=fence, dock_en=dock_en)
        self.state = BoatState(east_m=start_en[0], north_m=start_en[1],
                               heading_rad=start_heading_rad)
        self.rng = np.random.default_rng(cfg.seed)
        self.t = 0.0
        self.failed: set[int] = set()
        self.thrust = np.zeros(len(self.hull.thrusters))
        self._sent: deque = deque()  # (t, command) not yet at the thrusters
        self._applied = self.thrust
        self.trace = Trace()
        self.gps_on = True
        self.heading_on = True
        self.link_on = True
        self._next = {"ctl": 0.0, "gps": 0.0, "hdg": 0.0, "esc": 0.0}

    def waypoints(self, en) -> list[Waypoint]:
        lat, lon = self.frame.to_geodetic(np.asarray(en)[:, 0], np.asarray(en)[:, 1])
        return [Waypoint(float(a), float(b)) for a, b in zip(lat, lon)]

    def route(self, en, route_id=1, speed_mps=1.5, end="hold") -> Route:
        return Route(boat="b1", t=self.t, route_id=route_id, stage=1,
                     waypoints=self.waypoints(en), speed_mps=speed_mps, end=end)

    def _pilot_step(self):
        out = self.pilot.step(self.t)
        self.thrust = out.thrust_n
        if self.link_on:
            self._sent.append((self.t, self.thrust))
        self.trace.nav.append(out.nav)
        for kind, text in out.events:
            self.trace.events.append((self.t, kind, text))

    def _sense(self):
        c = self.cfg
        s = self.state
        stepped = False
        if self.gps_on and self.t >= self._next["gps"]:
            self._next["gps"] += 1.0 / c.gps_hz
            e = s.east_m + self.rng.normal(0, c.gps_noise_m)
            n = s.north_m + self.rng.normal(0, c.gps_noise_m)
            lat, lon = self.frame.to_geodetic(e, n)
            vn, ve = ground_velocity_ne(s)
            sog = abs(math.hypot(vn, ve) + self.rng.normal(0, c.speed_noise_mps))
            # Doppler course over ground: noise grows as speed falls.
            cog = math.degrees(math.atan2(ve, vn)) + self.rng.normal(
                0, min(90.0, c.course_noise_deg * 1.5 / max(sog, 0.05)))
            self.pilot.on_gps(GpsFix(boat="b1", t=self.t, lat_deg=float(lat), lon_deg=float(lon),
                                     speed_mps=sog, course_deg=cog % 360.0), self.t)
            stepped = True
        if self.heading_on and self.t >= self._next["hdg"]:
            self._next["hdg"] += 1.0 / c.heading_hz
            h = math.degrees(s.heading_rad) + self.rng.normal(0, c.heading_noise_deg)
            r = math.degrees(s.r_radps) + self.rng.normal(0, c.rate_noise_dps)
            self.pilot.on_heading(Heading(boat="b1", t=self.t, heading_deg=h % 360.0,
                                          rate_dps=r if c.rate_of_turn else None), self.t)
            stepped = True
        if c.telemetry_hz > 0 and self.t >= self._next["esc"]:
            self._next["esc"] += 1.0 / c.telemetry_hz
            if self.link_on:
                rpm, amps = esc_telemetry(self._applied, self.hull, self.failed, 14.8)
                rpm = rpm + self.rng.normal(0, 20.0, rpm.shape)
                amps = np.maximum(0.0, amps + self.rng.normal(0, 0.02, amps.shape))
                self.pilot.on_thrusters(ThrusterStatus(boat="b1", t=self.t, rpm=list(rpm),
                                                       current_a=list(amps)), self.t)
        if stepped or self.t >= self._next["ctl"]:
            if self.t >= self._next["ctl"]:
                self._next["ctl"] += 1.0 / c.control_hz
            self._pilot_step()

    def run(self, duration_s: float, until: Optional[Callable[["ClosedLoop"], bool]] = None,
            hook: Optional[Callable[["ClosedLoop"], None]] = None) -> "ClosedLoop":
        """Simulate ``duration_s`` (or until ``until(self)``); ``hook`` runs every sim step."""
        end = self.t + duration_s
        eps = 1e-9
        while self.t < end - eps:
            if hook is not None:
                hook(self)
            self._sense()
            self.trace.t.append(self.t)
            self.trace.en.append((self.state.east_m, self.state.north_m))
            self.trace.heading.append(self.state.heading_rad)
            self.trace.thrust.append(np.array(self.thrust))
            while self._sent and self._sent[0][0] <= self.t - self.cfg.command_lag_s + eps:
                self._applied = self._sent.popleft()[1]
            self.state = step_boat(self.state, self._applied, self.hull, self.cfg.dt_s,
                                   current_ne_mps=self.cfg.current_ne_mps, failed=self.failed)
            self.t = round(self.t + self.cfg.dt_s, 9)
            if until is not None and until(self):
                break
        return self


def zigzag_en(width_m=60.0, height_m=40.0, spacing_m=10.0, x0=0.0, y0=0.0) -> np.ndarray:
    """A boustrophedon over a rectangle: legs along east, spacing along north."""
    pts = []
    n_strips = int(round(height_m / spacing_m)) + 1
    for i in range(n_strips):
        y = y0 + i * spacing_m
        xs = (x0, x0 + width_m) if i % 2 == 0 else (x0 + width_m, x0)
        pts += [(xs[0], y), (xs[1], y)]
    return np.array(pts)


def min_pass_distance(trace: Trace, wps_en) -> np.ndarray:
    """Closest approach of the true track to each waypoint, m."""
    en = np.array(trace.en)
    w = np.asarray(wps_en)
    return np.array([float(np.min(np.hypot(*(en - p).T))) for p in w])


def cross_track_stats(trace: Trace, wps_en, start_en, skip_m: float = 8.0):
    """RMS and max distance (m) of the true track from the route's straight legs.

    Points within ``skip_m`` of a waypoint (the corners) are left out: the
    figure is about tracking a straight leg.
    """
    en = np.array(trace.en)
    pts = np.vstack([np.asarray(start_en)[None, :], np.asarray(wps_en)])
    d_all = np.full(len(en), np.inf)
    for a, b in zip(pts[:-1], pts[1:]):
        ab = b - a
        L = float(np.hypot(*ab))
        if L < 1e-9:
            continue
        u = ab / L
        s = (en - a) @ u
        inside = (s > skip_m) & (s < L - skip_m)
        d = np.abs((en - a) @ np.array([u[1], -u[0]]))
        d_all = np.where(inside, np.minimum(d_all, d), d_all)
    d = d_all[np.isfinite(d_all)]
    return float(np.sqrt(np.mean(d**2))), float(np.max(d))
