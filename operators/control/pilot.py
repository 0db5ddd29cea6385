"""The pilot: guidance, control, allocation, redundancy and failsafes in one pure class.

Inputs are ``oboat.messages`` types fed with ``on_gps``, ``on_heading``,
``on_route``, ``on_thrusters``, ``on_battery`` and ``on_mission`` (each takes
the mission time it was received, default the message's ``t``); ``step(t_s)``
returns the thrust per thruster, the ``NavState`` and the events since the
last step. No I/O, no clock: the operator (``pilot_op``) does the wiring.

Modes (``NavState.mode``): ``idle`` (no route), ``follow``, ``hold`` (keep
station after a route that ends with ``hold``, or at a refused/finished
route), ``paused`` (mission pause: keep station), ``return`` (to the dock:
``return_home``, low battery, or the end of a route with ``end="dock"``),
``docked``, ``stopped`` (abort: thrusters off until a new route or
``start``), ``failsafe`` (a watchdog, the geofence or the loss of thrusters
overrides the mode above; ``reason`` says which, and the mode underneath
resumes when the cause clears).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Optional

import msgspec
import numpy as np

from oboat.messages import (Battery, GpsFix, Heading, MissionCommand, NavState, Route,
                            ThrusterStatus)
from operators.domain.boat import Boat, thrust_matrix
from operators.geodesy import LocalFrame

from .allocation import ThrustAllocator, facing_direction
from .failsafe import Geofence, Latch, Watchdog, battery_low
from .los import LosGuidance, LosParams
from .pid import HeadingController, HeadingGains, SpeedController, SpeedGains, wrap_pi
from .redundancy import (EscFailureDetector, EscParams, MotionFailureDetector, MotionParams,
                         choose_active_set)


class PilotParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Everything the pilot can be tuned with (see docs/control.md).

    Speeds m/s, distances m, times s of mission time.
    """

    los: LosParams = LosParams()
    heading: HeadingGains = HeadingGains()
    speed: SpeedGains = SpeedGains()
    esc: EscParams = EscParams()
    motion: MotionParams = MotionParams()
    active_thrusters: list[int] = msgspec.field(default_factory=lambda: [0, 1])
    max_speed_mps: float = 2.0
    return_speed_mps: float = 1.2
    hold_radius_m: float = 3.0
    hold_speed_mps: float = 0.5
    dock_radius_m: float = 2.5
    turn_full_speed_deg: float = 20.0
    turn_no_speed_deg: float = 90.0
    gps_hold_after_s: float = 2.0
    gps_stop_after_s: float = 5.0
    heading_hold_after_s: float = 1.0
    heading_stop_after_s: float = 1.0
    command_stop_after_s: float = 120.0
    telemetry_timeout_s: float = 2.0
    retry_after_s: float = 20.0
    low_battery_fraction: float = 0.2
    fence_horizon_s: float = 3.0
    fence_margin_m: float = 3.0
    #: A geofence hold lasts at least this long, and clears only after the track
    #: ahead has been in the water this long (mission s): one hold, one event.
    fence_min_hold_s: float = 5.0
    fence_clear_after_s: float = 2.0
    brake_below_mps: float = 0.1

    def __post_init__(self):
        if not self.active_thrusters or len(set(self.active_thrusters)) != len(
                self.active_thrusters) or min(self.active_thrusters) < 0:
            raise ValueError("active_thrusters: distinct indices >= 0, at least one")
        for name in ("max_speed_mps", "return_speed_mps", "hold_radius_m", "hold_speed_mps",
                     "dock_radius_m", "command_stop_after_s", "telemetry_timeout_s",
                     "fence_horizon_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.turn_full_speed_deg < self.turn_no_speed_deg <= 180:
            raise ValueError("need 0 <= turn_full_speed_deg < turn_no_speed_deg <= 180")
        if not (0 < self.gps_hold_after_s <= self.gps_stop_after_s):
            raise ValueError("need 0 < gps_hold_after_s <= gps_stop_after_s")
        if not (0 < self.heading_hold_after_s <= self.heading_stop_after_s):
            raise ValueError("need 0 < heading_hold_after_s <= heading_stop_after_s")
        if not 0 <= self.low_battery_fraction < 1:
            raise ValueError("low_battery_fraction must be in [0, 1)")
        if not self.fence_margin_m >= 0:
            raise ValueError("fence_margin_m must be >= 0")
        if not (self.fence_min_hold_s >= 0 and self.fence_clear_after_s >= 0):
            raise ValueError("fence_min_hold_s and fence_clear_after_s must be >= 0")
        if not (self.retry_after_s >= 0 and math.isfinite(self.retry_after_s)):
            raise ValueError(f"retry_after_s must be >= 0 (0 = never), got {self.retry_after_s}")


class PilotOutput(msgspec.Struct, frozen=True):
    """One pilot step: thrust per thruster (N), the nav state, events (kind, text)."""

    thrust_n: np.ndarray
    nav: NavState
    events: list[tuple[str, str]]


class Pilot:
    """The boat's pilot (pure; see the module docstring).

    Parameters
    ----------
    params : PilotParams
    frame : LocalFrame
        Local east/north frame for routes, the geofence and the dock.
    description : Boat
        The boat description (``operators.domain.boat``): its thrusters give
        the thrust matrix and limits, its hull the motion test's model.
    boat : str
    fence : Geofence, optional
    dock_en : (east_m, north_m), optional
    """

    def __init__(self, params: PilotParams, frame: LocalFrame, description: Boat, *,
                 boat: str = "b1", fence: Optional[Geofence] = None,
                 dock_en: Optional[tuple[float, float]] = None):
        self.params = params
        self.frame = frame
        self.B = thrust_matrix(description.thrusters)
        n = self.B.shape[1]
        self.t_min = np.array([t.min_thrust_n for t in description.thrusters], dtype=float)
        self.t_max = np.array([t.max_thrust_n for t in description.thrusters], dtype=float)
        self.allocator = ThrustAllocator(self.B, self.t_min, self.t_max)
        if max(params.active_thrusters) >= n:
            raise ValueError(f"active_thrusters {params.active_thrusters} but only {n} thrusters")
        self.boat = boat
        self.fence = fence
        self.dock_en = None if dock_en is None else (float(dock_en[0]), float(dock_en[1]))
        self.heading_ctl = HeadingController(params.heading)
        self.speed_ctl = SpeedController(params.speed)
        self.esc = EscFailureDetector(n, params.esc)
        self.motion = MotionFailureDetector(self.B, params.motion, description.hull)
        self.gps_wd = Watchdog(params.gps_hold_after_s, params.gps_stop_after_s)
        self.heading_wd = Watchdog(params.heading_hold_after_s, params.heading_stop_after_s)
        self.command_wd = Watchdog(params.command_stop_after_s, params.command_stop_after_s)
        self.failed: set[int] = set()
        self.active: Optional[list[int]] = sorted(params.active_thrusters)
        self._no_set_since: Optional[float] = None
        self.offset_rad = self._facing(self.active, 0.0)
        # Pose
        self.pos_en: Optional[np.ndarray] = None
        self.lat_deg = float("nan")
        self.lon_deg = float("nan")
        self.speed_mps = 0.0
        self.heading_rad: Optional[float] = None
        self.rate_radps: Optional[float] = None
        self.cog_rad: Optional[float] = None
        self._headings: deque = deque()  # (t, heading rad) for a rate when the compass has none
        self._last_fix: Optional[tuple[float, np.ndarray]] = None
        # Mission
        self.mode = "idle"
        self.route: Optional[Route] = None
        #: Highest route id received: route ids only grow, so a lower one is stale.
        self.last_route_id = 0
        self.guidance: Optional[LosGuidance] = None
        self.route_wps_en: Optional[np.ndarray] = None
        self.route_done = False
        self.hold_en: Optional[np.ndarray] = None
        self._holding_drive = False
        self.heading_ref_rad: Optional[float] = None
        self._paused_from = "follow"
        self.low_battery = False
        self._fence_hold: Optional[np.ndarray] = None
        self._fence_latch = Latch(params.fence_min_hold_s, params.fence_clear_after_s)
        self._overlay = ""
        self._last_step_t: Optional[float] = None
        self._last_telemetry_t: Optional[float] = None
        self.last_thrust = np.zeros(n)
        self.leg_index = 0
        self.cross_track_m = 0.0
        self.distance_to_go_m = 0.0
        self.dropped: dict[str, int] = {}
        self._events: list[tuple[str, str]] = []

    def take_events(self) -> list[tuple[str, str]]:
        """Events raised outside ``step`` (e.g. by ``on_route``), and clear them."""
        events, self._events = self._events, []
        return events

    # ------------------------------------------------------------------ helpers
    def _event(self, kind: str, text: str) -> None:
        self._events.append((kind, text))

    def _drop(self, what: str) -> None:
        self.dropped[what] = self.dropped.get(what, 0) + 1

    def _facing(self, active, prefer_rad: float) -> float:
        return facing_direction(self.B, self.t_min, self.t_max, active, prefer_rad)[0]

    def _set_mode(self, mode: str, why: str = "") -> None:
        if mode != self.mode:
            self._event("mode", f"{self.mode} -> {mode}" + (f": {why}" if why else ""))
            self.mode = mode

    def _start_hold(self, at_en, mode: str = "hold", why: str = "") -> None:
        self.hold_en = np.asarray(at_en, dtype=float).copy()
        if self._last_step_t is not None:
            # "No route for a set time" counts from when the boat was left
            # without one: a route that took longer than the limit must not
            # stop the thrusters the moment it ends.
            self.command_wd.feed(self._last_step_t)
        self._holding_drive = False
        self._set_mode(mode, why)

    def _start_return(self, why: str, route_done: bool = False) -> None:
        """Drive to the dock. A failsafe return drops the route; the last leg
        of a finished ``end: dock`` route (``route_done``) keeps it, so NavState
        still says which route is ending."""
        if self.dock_en is None:
            self._event("failsafe", f"cannot return ({why}): no dock position; holding")
            if self.pos_en is not None:
                self._start_hold(self.pos_en, why="no dock")
            return
        self.guidance = None  # built at the next step from the boat's position
        if not route_done:
            self.route = None
        self._set_mode("return", why)

    # ------------------------------------------------------------------- inputs
    def on_gps(self, fix: GpsFix, t_s: Optional[float] = None) -> None:
        """A position fix; invalid fixes (quality 0, mode 1, not navigable, non-finite) are dropped."""
        t = fix.t if t_s is None else t_s
        if fix.fix_quality == 0 or fix.mode < 2 or not fix.navigable or not (
                math.isfinite(fix.lat_deg) and math.isfinite(fix.lon_deg)):
            self._drop("gps")
            return
        e, n = self.frame.to_local(fix.lat_deg, fix.lon_deg)
        p = np.array([float(e), float(n)])
        if fix.speed_mps is not None and math.isfinite(fix.speed_mps):
            self.speed_mps = float(fix.speed_mps)
        elif self._last_fix is not None and t > self._last_fix[0]:
            self.speed_mps = float(np.hypot(*(p - self._last_fix[1])) / (t - self._last_fix[0]))
        cog = fix.course_deg
        self.cog_rad = math.radians(cog) if cog is not None and math.isfinite(cog) else None
        if self.cog_rad is not None and fix.speed_mps is not None and math.isfinite(fix.speed_mps):
            # SOG/COG (Doppler) for the motion test: differenced fixes are far too noisy.
            self.motion.velocity(t, (fix.speed_mps * math.sin(self.cog_rad),
                                     fix.speed_mps * math.cos(self.cog_rad)))
        self._last_fix = (t, p)
        self.pos_en = p
        self.lat_deg, self.lon_deg = float(fix.lat_deg), float(fix.lon_deg)
        self.gps_wd.feed(t)

    def on_heading(self, msg: Heading, t_s: Optional[float] = None) -> None:
        """A compass heading (degrees) and optional rate of turn (deg/s)."""
        t = msg.t if t_s is None else t_s
        if not math.isfinite(msg.heading_deg):
            self._drop("heading")
            return
        heading = math.radians(msg.heading_deg) % (2 * math.pi)
        rate = msg.rate_dps
        self.rate_radps = math.radians(rate) if rate is not None and math.isfinite(rate) else None
        if self.rate_radps is not None:
            self.motion.rate(t, self.rate_radps)
        else:
            self._rate_from_headings(t, heading)
        self.heading_rad = heading
        self.heading_wd.feed(t)

    def _rate_from_headings(self, t: float, heading: float) -> None:
        """No rate of turn: the motion test gets the mean rate over the newest
        ``motion.heading_baseline_s`` of headings, at its midpoint (over one
        compass period the differenced noise would swamp it)."""
        m = self.params.motion
        hist = self._headings
        hist.append((t, heading))
        while len(hist) > 1 and t - hist[1][0] >= m.heading_baseline_s - 1e-9:
            hist.popleft()
        t0, h0 = hist[0]
        if t0 < t <= t0 + m.heading_baseline_s + m.max_gap_s:
            self.motion.rate(0.5 * (t0 + t), wrap_pi(heading - h0) / (t - t0))

    def on_route(self, route: Route, t_s: Optional[float] = None) -> None:
        """A new route: accepted (follow), or refused with an event saying why."""
        t = route.t if t_s is None else t_s
        self.command_wd.feed(t)
        if route.route_id <= self.last_route_id:
            return  # the same plan again (a re-send), or an older one from a cache: keep going
        self.last_route_id = route.route_id
        wps = np.array([[w.lat_deg, w.lon_deg] for w in route.waypoints], dtype=float)
        if wps.size == 0 or not np.all(np.isfinite(wps)):
            self._event("route_refused", f"route {route.route_id} refused: no valid waypoints")
            return
        if not (math.isfinite(route.speed_mps) and route.speed_mps > 0):
            self._event("route_refused",
                        f"route {route.route_id} refused: speed {route.speed_mps} m/s")
            return
        e, n = self.frame.to_local(wps[:, 0], wps[:, 1])
        en = np.column_stack([np.atleast_1d(e), np.atleast_1d(n)])
        if self.fence is not None:
            bad = self.fence.outside(en)
            if bad:
                self._event("route_refused", f"route {route.route_id} refused: waypoints "
                            f"{bad} are outside the geofence")
                return
        if self.low_battery and route.end != "dock":
            self._event("route_refused",
                        f"route {route.route_id} refused: battery low, returning to dock")
            return
        self.route = route
        self.route_wps_en = en
        self.guidance = None  # built from the boat's position at the next step
        self.route_done = False
        self._fence_hold = None
        self._fence_latch.reset()
        self.speed_ctl.reset()
        self._event("route_accepted", f"route {route.route_id} (stage {route.stage}): "
                    f"{len(en)} waypoints at {route.speed_mps:.2f} m/s, end {route.end}")
        self._set_mode("follow", f"route {route.route_id}")

    def on_thrusters(self, status: ThrusterStatus, t_s: Optional[float] = None) -> None:
        """ESC telemetry: judged against the command it answers (else the last one)."""
        t = status.t if t_s is None else t_s
        self._last_telemetry_t = t
        cmd = status.commanded_n if len(status.commanded_n) == len(self.last_thrust) \
            else self.last_thrust
        for k in self.esc.update(t, cmd, status.rpm, status.current_a):
            self._thruster_failed(k, "ESC telemetry: no rpm/current for the command")

    def on_battery(self, msg: Battery, t_s: Optional[float] = None) -> None:
        if self.low_battery or not battery_low(msg.energy_wh, msg.capacity_wh,
                                               self.params.low_battery_fraction):
            return
        self.low_battery = True
        at_dock = self.mode == "docked" or (
            self.mode == "idle" and self.dock_en is not None and self.pos_en is not None
            and np.hypot(*(self.pos_en - self.dock_en)) <= self.params.dock_radius_m)
        if at_dock:
            action = "at the dock: staying there"
        elif self.mode == "stopped":
            action = "stopped: thrusters stay off"
        else:
            action = "returning to dock"
        self._event("low_battery", f"battery low: {msg.energy_wh:.1f} of "
                    f"{msg.capacity_wh:.1f} Wh; {action}")
        if action == "returning to dock":
            self._start_return("battery low")

    def on_mission(self, cmd: MissionCommand, t_s: Optional[float] = None) -> None:
        """pause / resume / start / abort / return_home (migrate is not the pilot's)."""
        t = cmd.t if t_s is None else t_s
        self.command_wd.feed(t)
        act = cmd.action
        if act == "pause":
            if self.mode in ("follow", "return") and self.pos_en is not None:
                self._paused_from = self.mode
                self._start_hold(self.pos_en, "paused", "mission pause")
        elif act in ("resume", "start"):
            if self.mode == "paused":
                self._set_mode(self._paused_from, f"mission {act}")
            elif act == "start" and self.mode in ("stopped", "hold", "idle") and \
                    self.route is not None and not self.route_done:
                self._set_mode("follow", "mission start")
        elif act == "abort":
            self.route = None
            self.guidance = None
            self._set_mode("stopped", "mission abort")
        elif act == "return_home":
            self._start_return("mission return_home")

    # ---------------------------------------------------------------- redundancy
    def _thruster_failed(self, k: int, why: str) -> None:
        if k in self.failed:
            return
        self.failed.add(k)
        self._event("thruster_failure", f"thruster {k} failed ({why})")
        n = self.B.shape[1]
        healthy = [i for i in range(n) if i not in self.failed]
        new = choose_active_set(self.B, self.t_min, self.t_max, healthy, self.active or [],
                                self.offset_rad)
        if new is None:
            self.active = None
            self._event("failsafe", f"no working thruster set left (failed {sorted(self.failed)})")
            return
        if new != self.active:
            self.active = new
            self.offset_rad = self._facing(new, self.offset_rad)
            self.heading_ctl.reset()
            self.motion.reset()
            self._event("reconfigured", f"active thrusters {new}; they face "
                        f"{math.degrees(self.offset_rad):.0f} deg from the bow")

    def _retry_thrusters(self, t_s: float) -> bool:
        """With no working set left, re-admit every failed thruster after ``retry_after_s``.

        A stopped boat has nothing to lose by trying, and the verdicts may be
        wrong: a motor link outage or late data look like dead thrusters to
        the motion test, and a fouled propeller can clear. A thruster that is
        really dead is declared failed again by the detectors.
        """
        if self._no_set_since is None:
            self._no_set_since = t_s
        if not self.params.retry_after_s > 0 or \
                t_s - self._no_set_since < self.params.retry_after_s:
            return False
        failed = sorted(self.failed)
        self.failed.clear()
        self.esc.failed.clear()
        self.esc.score_s[:] = 0.0
        self.motion.reset()
        self.heading_ctl.reset()
        self._no_set_since = None
        self.active = sorted(self.params.active_thrusters)
        self.offset_rad = self._facing(self.active, 0.0)
        self._event("reconfigured", f"no working set for {self.params.retry_after_s:.0f} s: "
                    f"thrusters {failed} re-admitted, active thrusters {self.active}")
        return True

    # --------------------------------------------------------------------- step
    def step(self, t_s: float) -> PilotOutput:
        """One control step at mission time ``t_s``."""
        dt = 0.0 if self._last_step_t is None else min(max(t_s - self._last_step_t, 0.0), 0.5)
        self._last_step_t = t_s
        if self.gps_wd.last_s is None:
            self.gps_wd.arm(t_s)
            self.heading_wd.arm(t_s)
            self.command_wd.arm(t_s)
        thrust, overlay = self._control(t_s, dt)
        self._motion_test(t_s, thrust)
        if overlay != self._overlay:
            if overlay:
                self._event("failsafe", overlay)
            else:
                self._event("failsafe_cleared", f"{self._overlay}: cleared")
            self._overlay = overlay
        self.last_thrust = thrust
        nav = self._nav(t_s, overlay)
        events, self._events = self._events, []
        return PilotOutput(thrust_n=thrust, nav=nav, events=events)

    def _nav(self, t_s: float, overlay: str) -> NavState:
        return NavState(
            boat=self.boat, t=t_s, lat_deg=self.lat_deg, lon_deg=self.lon_deg,
            heading_deg=math.degrees(self.heading_rad) if self.heading_rad is not None else 0.0,
            speed_mps=self.speed_mps, mode="failsafe" if overlay else self.mode,
            route_id=self.route.route_id if self.route is not None else -1,
            leg_index=self.leg_index, cross_track_m=self.cross_track_m,
            distance_to_go_m=self.distance_to_go_m,
            active_thrusters=list(self.active or []), route_done=self.route_done,
            reason=overlay)

    def _control(self, t_s: float, dt: float) -> tuple[np.ndarray, str]:
        n = self.B.shape[1]
        zero = np.zeros(n)
        p = self.params
        if self.active is None and not self._retry_thrusters(t_s):
            return zero, "no working thruster set"
        hdg_lvl = self.heading_wd.level(t_s)
        gps_lvl = self.gps_wd.level(t_s)
        if hdg_lvl != Watchdog.OK:
            return zero, "heading lost: thrusters stopped"
        if gps_lvl == Watchdog.STOP:
            return zero, "gps lost: thrusters stopped"
        if self.pos_en is None or self.heading_rad is None:
            return zero, ""
        if gps_lvl == Watchdog.HOLD:
            # No position: keep the bow steady, no drive.
            ref = self.heading_ref_rad if self.heading_ref_rad is not None else self.heading_rad
            return self._actuate(ref, 0.0, dt, t_s, drive=False), "gps lost: holding heading"
        if self.mode in ("hold", "paused") and \
                self.command_wd.level(t_s) == Watchdog.STOP:
            return zero, "no route or command: thrusters stopped"
        if self.mode in ("idle", "docked", "stopped"):
            self.heading_ref_rad = self.heading_rad
            self.heading_ctl.reset()
            self.speed_ctl.reset()
            return zero, ""

        overlay = ""
        course, speed_ref = None, 0.0
        if self.mode in ("follow", "return"):
            course, speed_ref = self._guide(dt)
            if course is not None and self.fence is not None:
                # The reach uses the speed the boat would run, not the current one, so
                # a boat slowed by the hold does not clear it and bolt again.
                reach = min(max(self.speed_mps, speed_ref, 0.5) * p.fence_horizon_s,
                            self.distance_to_go_m if self.distance_to_go_m > 0 else math.inf)
                if self._fence_hold is not None:
                    reach *= 2.0  # hysteresis: clear only with room to spare
                hold = self.fence.guard(self.pos_en[0], self.pos_en[1], course, reach)
                if hold is not None and self._fence_hold is None:
                    self._fence_hold = np.array(hold)
                    self._holding_drive = False
                if self._fence_latch.update(t_s, hold is not None):
                    overlay = "geofence: the track ahead leaves the water; holding"
                    course, speed_ref = self._station(self._fence_hold)
                else:
                    self._fence_hold = None
        if self.mode in ("hold", "paused"):
            course, speed_ref = self._station(self.hold_en)
        if self.mode in ("idle", "docked", "stopped"):  # reached in _guide this step
            return zero, overlay
        if course is None:
            ref = self.heading_ref_rad if self.heading_ref_rad is not None else self.heading_rad
            return self._actuate(ref, 0.0, dt, t_s, drive=False), overlay
        ref = wrap_pi(course - self.offset_rad)
        return self._actuate(ref, speed_ref, dt, t_s, drive=True), overlay

    def _guide(self, dt: float) -> tuple[Optional[float], float]:
        """Route or return guidance: (course rad or None, speed m/s)."""
        p = self.params
        if self.guidance is None:
            if self.mode == "return":
                wps = np.array([self.dock_en])
            elif self.route_wps_en is not None:
                wps = self.route_wps_en
            else:
                self._start_hold(self.pos_en, why="no route")
                return None, 0.0
            self.guidance = LosGuidance(self.pos_en, wps, p.los)
        out = self.guidance.update(self.pos_en[0], self.pos_en[1], dt,
                                   integrate=self._fence_hold is None)
        self.leg_index, self.cross_track_m = out.leg_index, out.cross_track_m
        self.distance_to_go_m = out.distance_to_go_m
        if out.done:
            self._finish_leg()
            return None, 0.0
        if self.mode == "return":
            v = p.return_speed_mps
        else:
            v = min(self.route.speed_mps, p.max_speed_mps)
        return out.course_rad, v * out.speed_scale

    def _finish_leg(self) -> None:
        self.guidance = None
        if self.mode == "return":
            self._event("docked", "at the dock")
            self._set_mode("docked", "reached the dock")
            return
        self.route_done = True
        self._event("route_done", f"route {self.route.route_id} done")
        if self.route.end == "dock":
            if self.dock_en is not None and \
                    np.hypot(*(self.pos_en - self.dock_en)) > self.params.dock_radius_m:
                self._start_return(f"route {self.route.route_id} ends at the dock", route_done=True)
            else:
                self._set_mode("docked", f"route {self.route.route_id} ended at the dock")
        else:
            self._start_hold(self.route_wps_en[-1], why=f"route {self.route.route_id} done")

    def _station(self, target) -> tuple[Optional[float], float]:
        """Keep station near ``target``: drive back when drifted out of the hold circle."""
        p = self.params
        d = np.asarray(target) - self.pos_en
        dist = float(np.hypot(d[0], d[1]))
        self.distance_to_go_m = dist
        if self._holding_drive and dist < 0.4 * p.hold_radius_m:
            self._holding_drive = False
        elif not self._holding_drive and dist > p.hold_radius_m:
            self._holding_drive = True
        if not self._holding_drive:
            return None, 0.0
        return math.atan2(d[0], d[1]), min(p.hold_speed_mps, 0.3 * dist)

    def _forward_speed_mps(self) -> float:
        """Speed over ground along the facing direction (signed), from SOG and COG."""
        if self.cog_rad is None:
            return self.speed_mps
        return self.speed_mps * math.cos(self.cog_rad - self.heading_rad - self.offset_rad)

    def _actuate(self, heading_ref_rad: float, speed_ref_mps: float, dt: float, t_s: float,
                 drive: bool) -> np.ndarray:
        """Heading PID + speed PI -> generalised force -> thrusts (yaw first)."""
        p = self.params
        self.heading_ref_rad = heading_ref_rad
        err = abs(wrap_pi(heading_ref_rad - self.heading_rad))
        # Turn before driving: full speed within turn_full_speed_deg, none past turn_no_speed_deg.
        lo_r, hi_r = math.radians(p.turn_full_speed_deg), math.radians(p.turn_no_speed_deg)
        turn_scale = min(1.0, max(0.0, (hi_r - err) / (hi_r - lo_r)))
        yaw_lo, yaw_hi, f_max = self.allocator.reach(self.active)
        yaw = self.heading_ctl.update(heading_ref_rad, self.heading_rad, dt, self.rate_radps,
                                      (yaw_lo, yaw_hi))
        fwd = self._forward_speed_mps()
        if drive and speed_ref_mps > 0:
            surge = self.speed_ctl.update(speed_ref_mps * turn_scale, fwd, dt, (-f_max, f_max))
        elif abs(fwd) > p.brake_below_mps:
            # Not driving: brake actively (drag alone lets the hull coast for metres).
            surge = self.speed_ctl.update(0.0, fwd, dt, (-f_max, f_max))
        else:
            self.speed_ctl.reset()
            surge = 0.0
        tau = [surge * math.cos(self.offset_rad), surge * math.sin(self.offset_rad), yaw]
        return self.allocator.allocate(tau, self.active)

    def _motion_test(self, t_s: float, thrust: np.ndarray) -> None:
        """Log the command for the motion test; run the test while ESC telemetry is stale."""
        if self.heading_rad is None:
            return
        # The test runs before the new command is logged: it applies from t_s on.
        telemetry_fresh = self._last_telemetry_t is not None and \
            t_s - self._last_telemetry_t <= self.params.telemetry_timeout_s
        if not telemetry_fresh and self.active:
            k = self.motion.update(t_s, self.active)
            if k is not None:
                self._thruster_failed(
                    k, f"motion: lost {100 * self.motion.loss[k]:.0f} % of its thrust")
        self.motion.command(t_s, self.heading_rad, thrust)
