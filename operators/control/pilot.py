"""The pilot: guidance, control, allocation, redundancy and failsafes composed in one pure class.

Inputs are ``oboat.messages`` types fed with ``on_gps``, ``on_heading``,
``on_route``, ``on_thrusters``, ``on_battery`` and ``on_mission`` (each takes
the mission time it was received, default the message's ``t``); ``step(t_s)``
returns the thrust per thruster, the ``NavState`` and the events since the
last step. No I/O, no clock: the operator (``pilot_op``) does the wiring.

Parts, each pure: ``pose`` (position, speed, heading from the sensors),
``navigator`` (modes, routes, holds, return, geofence hold: the course to
steer), ``thruster_set`` (failure verdicts, the active set and its facing
direction), and here the sensor watchdogs, the failsafe arbitration and the
actuation (heading PID, speed PI, thrust allocation).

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
from typing import Optional

import msgspec
import numpy as np

from oboat.messages import (Battery, GpsFix, Heading, MissionCommand, NavState, Route,
                            ThrusterStatus)
from operators.domain.boat import Boat
from operators.geodesy import LocalFrame

from .events import Events
from .failsafe import Geofence, Watchdog
from .los import LosParams
from .navigator import Navigator
from .pid import HeadingController, HeadingGains, SpeedController, SpeedGains, wrap_pi
from .pose import Pose
from .redundancy import EscParams, MotionParams
from .thruster_set import ThrusterSet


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
    #: A heading or fix that arrives more than this after its own ``t`` (mission
    #: s) is stale: it updates the pose, but neither proves the sensor alive to
    #: its watchdog nor is judged by the motion test.
    stale_after_s: float = 1.0
    #: A step more than this after the previous one (mission s) means the pilot
    #: itself did not run (its process waited, its host stalled): the time past
    #: it is not counted as the sensors' silence. The 10 Hz timer steps at least
    #: every 0.4 s.
    own_gap_s: float = 0.5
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
                     "fence_horizon_s", "stale_after_s", "own_gap_s"):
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
        the thrust matrix and limits, its hull the motion test's model, its
        GPS antenna's mount the lever arm from the fix to the hull centre.
    boat : str
    fence : Geofence, optional
    dock_en : (east_m, north_m), optional
    """

    def __init__(self, params: PilotParams, frame: LocalFrame, description: Boat, *,
                 boat: str = "b1", fence: Optional[Geofence] = None,
                 dock_en: Optional[tuple[float, float]] = None):
        self.params = params
        self.frame = frame
        self.boat = boat
        self.events = Events()
        self.thrusters = ThrusterSet(description, params.active_thrusters, params.esc,
                                     params.motion, params.retry_after_s, self.events)
        antenna = description.sensors.gps_antenna
        self.pose = Pose(frame, params.motion.heading_baseline_s, params.motion.max_gap_s,
                         antenna_xy_m=(antenna.x_m, antenna.y_m))
        self.gps_wd = Watchdog(params.gps_hold_after_s, params.gps_stop_after_s)
        self.heading_wd = Watchdog(params.heading_hold_after_s, params.heading_stop_after_s)
        self.command_wd = Watchdog(params.command_stop_after_s, params.command_stop_after_s)
        self.nav = Navigator(params, frame, self.pose, self.command_wd, self.events,
                             fence=fence, dock_en=dock_en)
        self.heading_ctl = HeadingController(params.heading)
        self.speed_ctl = SpeedController(params.speed)
        self.heading_ref_rad: Optional[float] = None
        self._overlay = ""
        self.last_thrust = np.zeros(self.B.shape[1])
        self.dropped: dict[str, int] = {}
        #: Stale headings and fixes (``stale_after_s``), and the pilot's own gaps left
        #: out of the watchdogs' silence (count, mission s).
        self.stale: dict[str, int] = {}
        #: Whether a route or mission command came: until then the boat drives
        #: nothing, and a sensor whose driver comes up after the pilot is not lost.
        self.tasked = False
        self.own_gaps, self.own_gap_total_s = 0, 0.0
        #: The ``t`` (mission s) of the last heading and fix taken, stale or not.
        self.last_t: dict[str, float] = {}

    # The parts' state, as the pilot's (tests, benches and the operator read it).
    B = property(lambda self: self.thrusters.B)
    allocator = property(lambda self: self.thrusters.allocator)
    motion = property(lambda self: self.thrusters.motion)
    esc = property(lambda self: self.thrusters.esc)
    failed = property(lambda self: self.thrusters.failed)
    active = property(lambda self: self.thrusters.active)
    offset_rad = property(lambda self: self.thrusters.offset_rad)
    mode = property(lambda self: self.nav.mode)
    route = property(lambda self: self.nav.route)
    route_done = property(lambda self: self.nav.route_done)
    dock_en = property(lambda self: self.nav.dock_en)

    @property
    def fence(self) -> Optional[Geofence]:
        return self.nav.fence

    @fence.setter
    def fence(self, fence: Optional[Geofence]) -> None:
        self.nav.fence = fence

    def take_events(self) -> list[tuple[str, str]]:
        """Events raised outside ``step`` (e.g. by ``on_route``), and clear them."""
        return self.events.take()

    def _drop(self, what: str) -> None:
        self.dropped[what] = self.dropped.get(what, 0) + 1

    def _set_mode(self, mode: str, why: str = "") -> None:
        self.nav.set_mode(mode, why)

    # ------------------------------------------------------------------- inputs
    def on_gps(self, fix: GpsFix, t_s: Optional[float] = None) -> None:
        """A position fix; invalid fixes (quality 0, mode 1, not navigable, non-finite) are dropped."""
        t = fix.t if t_s is None else t_s
        if not self.pose.update_gps(fix, t):
            self._drop("gps")
            return
        self.last_t["gps"] = fix.t
        if self._is_stale("gps", fix.t, t):
            return
        if self.pose.velocity_en is not None:
            self.thrusters.motion.velocity(t, self.pose.velocity_en)
        self.gps_wd.feed(t)

    def _is_stale(self, what: str, measured_s: float, received_s: float) -> bool:
        if received_s - measured_s <= self.params.stale_after_s:
            return False
        self.stale[what] = self.stale.get(what, 0) + 1
        return True

    def on_heading(self, msg: Heading, t_s: Optional[float] = None) -> None:
        """A compass heading (degrees) and optional rate of turn (deg/s)."""
        t = msg.t if t_s is None else t_s
        if not self.pose.update_heading(msg, t):
            self._drop("heading")
            return
        self.last_t["heading"] = msg.t
        if self._is_stale("heading", msg.t, t):
            return
        if self.pose.rate_sample is not None:
            self.thrusters.motion.rate(*self.pose.rate_sample)
        self.heading_wd.feed(t)

    def on_route(self, route: Route, t_s: Optional[float] = None) -> None:
        """A new route: accepted (follow), or refused with an event saying why."""
        t = route.t if t_s is None else t_s
        self.command_wd.feed(t)
        self.tasked = True
        if self.nav.on_route(route):
            self.speed_ctl.reset()

    def on_thrusters(self, status: ThrusterStatus, t_s: Optional[float] = None) -> None:
        """ESC telemetry: judged against the command it answers (else the last one)."""
        t = status.t if t_s is None else t_s
        if self.thrusters.on_telemetry(status, t, self.last_thrust):
            self.heading_ctl.reset()

    def on_battery(self, msg: Battery, t_s: Optional[float] = None) -> None:
        self.nav.on_battery(msg)

    def on_mission(self, cmd: MissionCommand, t_s: Optional[float] = None) -> None:
        """pause / resume / start / abort / return_home (migrate is not the pilot's)."""
        t = cmd.t if t_s is None else t_s
        self.command_wd.feed(t)
        self.tasked = True
        self.nav.on_mission(cmd.action)

    def describe_watchdogs(self, t_s: float) -> str:
        """The sensors' silences at ``t_s`` as the watchdogs count them, and how old
        their last readings were when measured (mission s): what a failsafe was
        judged on."""
        parts = []
        for what, wd in (("heading", self.heading_wd), ("gps", self.gps_wd)):
            last = self.last_t.get(what)
            parts.append(f"{what} silent {wd.silence_s(t_s):.2f} s, the last one stamped "
                         + (f"{t_s - last:.2f} s before" if last is not None else "never")
                         + f", {self.stale.get(what, 0)} stale")
        return "; ".join(parts)

    # --------------------------------------------------------------------- step
    def step(self, t_s: float) -> PilotOutput:
        """One control step at mission time ``t_s``."""
        last = self.nav.last_step_t
        dt = 0.0 if last is None else min(max(t_s - last, 0.0), 0.5)
        self.nav.last_step_t = t_s
        if last is not None and t_s - last > self.params.own_gap_s:
            gap_s = t_s - last - self.params.own_gap_s
            for wd in (self.gps_wd, self.heading_wd, self.command_wd):
                wd.excuse(gap_s)
            self.own_gaps += 1
            self.own_gap_total_s += gap_s
        if self.gps_wd.last_s is None:
            self.command_wd.arm(t_s)
        if not self.tasked or self.gps_wd.last_s is None:
            self.gps_wd.arm(t_s)
            self.heading_wd.arm(t_s)
        thrust, overlay = self._control(t_s, dt)
        if self.pose.heading_rad is not None and self.thrusters.motion_test(
                t_s, self.pose.heading_rad, thrust, self.params.telemetry_timeout_s):
            self.heading_ctl.reset()
        if overlay != self._overlay:
            if overlay:
                self.events.add("failsafe", overlay)
            else:
                self.events.add("failsafe_cleared", f"{self._overlay}: cleared")
            self._overlay = overlay
        self.last_thrust = thrust
        nav = self._nav(t_s, overlay)
        return PilotOutput(thrust_n=thrust, nav=nav, events=self.events.take())

    def _nav(self, t_s: float, overlay: str) -> NavState:
        pose, nav = self.pose, self.nav
        return NavState(
            boat=self.boat, t=t_s, lat_deg=pose.lat_deg, lon_deg=pose.lon_deg,
            heading_deg=math.degrees(pose.heading_rad) if pose.heading_rad is not None else 0.0,
            speed_mps=pose.speed_mps, mode="failsafe" if overlay else nav.mode,
            route_id=nav.route.route_id if nav.route is not None else -1,
            leg_index=nav.leg_index, cross_track_m=nav.cross_track_m,
            distance_to_go_m=nav.distance_to_go_m,
            active_thrusters=list(self.thrusters.active or []), route_done=nav.route_done,
            reason=overlay)

    def _control(self, t_s: float, dt: float) -> tuple[np.ndarray, str]:
        """The watchdogs and the mode arbitrate; then the navigator's course is steered."""
        zero = np.zeros(self.B.shape[1])
        pose, nav = self.pose, self.nav
        if self.thrusters.active is None:
            if not self.thrusters.retry(t_s):
                return zero, "no working thruster set"
            self.heading_ctl.reset()
        hdg_lvl = self.heading_wd.level(t_s)
        gps_lvl = self.gps_wd.level(t_s)
        if hdg_lvl != Watchdog.OK:
            return zero, "heading lost: thrusters stopped"
        if gps_lvl == Watchdog.STOP:
            return zero, "gps lost: thrusters stopped"
        if pose.pos_en is None or pose.heading_rad is None:
            return zero, ""
        if gps_lvl == Watchdog.HOLD:
            # No position: keep the bow steady, no drive.
            ref = self.heading_ref_rad if self.heading_ref_rad is not None else pose.heading_rad
            return self._actuate(ref, 0.0, dt, drive=False), "gps lost: holding heading"
        if nav.mode in ("hold", "paused") and \
                self.command_wd.level(t_s) == Watchdog.STOP:
            return zero, "no route or command: thrusters stopped"
        if nav.mode in ("idle", "docked", "stopped"):
            self.heading_ref_rad = pose.heading_rad
            self.heading_ctl.reset()
            self.speed_ctl.reset()
            return zero, ""
        course, speed_ref, overlay = nav.course(t_s, dt)
        if nav.mode in ("idle", "docked", "stopped"):  # reached in the course's guidance
            return zero, overlay
        if course is None:
            ref = self.heading_ref_rad if self.heading_ref_rad is not None else pose.heading_rad
            return self._actuate(ref, 0.0, dt, drive=False), overlay
        ref = wrap_pi(course - self.thrusters.offset_rad)
        return self._actuate(ref, speed_ref, dt, drive=True), overlay

    def _forward_speed_mps(self) -> float:
        """Speed over ground along the facing direction (signed), from SOG and COG."""
        pose = self.pose
        if pose.cog_rad is None:
            return pose.speed_mps
        return pose.speed_mps * math.cos(pose.cog_rad - pose.heading_rad
                                         - self.thrusters.offset_rad)

    def _actuate(self, heading_ref_rad: float, speed_ref_mps: float, dt: float,
                 drive: bool) -> np.ndarray:
        """Heading PID + speed PI -> generalised force -> thrusts (yaw first)."""
        p = self.params
        heading_rad, offset_rad = self.pose.heading_rad, self.thrusters.offset_rad
        active, allocator = self.thrusters.active, self.thrusters.allocator
        self.heading_ref_rad = heading_ref_rad
        err = abs(wrap_pi(heading_ref_rad - heading_rad))
        # Turn before driving: full speed within turn_full_speed_deg, none past turn_no_speed_deg.
        lo_r, hi_r = math.radians(p.turn_full_speed_deg), math.radians(p.turn_no_speed_deg)
        turn_scale = min(1.0, max(0.0, (hi_r - err) / (hi_r - lo_r)))
        yaw_lo, yaw_hi, f_max = allocator.reach(active)
        yaw = self.heading_ctl.update(heading_ref_rad, heading_rad, dt, self.pose.rate_radps,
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
        tau = [surge * math.cos(offset_rad), surge * math.sin(offset_rad), yaw]
        return allocator.allocate(tau, active)
