"""The pilot's navigation: the mission mode, routes, holds, the return to the dock.

:class:`Navigator` is pure: it accepts or refuses routes, follows them with
LOS guidance, keeps station, returns to the dock, obeys mission commands
and the low-battery rule, and holds off the shore when the track ahead
leaves the water (the geofence). Each step it gives the course and speed
to steer; the pilot turns them into thrust. Modes: see ``pilot``.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from oboat.messages import Battery, Route
from operators.geodesy import LocalFrame

from .events import Events
from .failsafe import Geofence, Latch, Watchdog, battery_low
from .los import LosGuidance
from .pose import Pose


class Navigator:
    """Mode, route and guidance state of one boat.

    Parameters
    ----------
    params : PilotParams
    frame : LocalFrame
    pose : Pose
        The pilot's pose (read, never written).
    command_wd : Watchdog
        "No route or command": fed when the boat is left without one.
    events : Events
    fence : Geofence, optional
    dock_en : (east_m, north_m), optional
    """

    def __init__(self, params, frame: LocalFrame, pose: Pose, command_wd: Watchdog,
                 events: Events, fence: Optional[Geofence] = None,
                 dock_en: Optional[tuple[float, float]] = None):
        self.params = params
        self.frame = frame
        self.pose = pose
        self.command_wd = command_wd
        self.events = events
        self.fence = fence
        self.dock_en = None if dock_en is None else (float(dock_en[0]), float(dock_en[1]))
        self.mode = "idle"
        self.route: Optional[Route] = None
        #: Highest route id received: route ids only grow, so a lower one is stale.
        self.last_route_id = 0
        self.guidance: Optional[LosGuidance] = None
        self.route_wps_en: Optional[np.ndarray] = None
        self.route_done = False
        self.hold_en: Optional[np.ndarray] = None
        self._holding_drive = False
        self._paused_from = "follow"
        self.low_battery = False
        self._fence_hold: Optional[np.ndarray] = None
        self._fence_latch = Latch(params.fence_min_hold_s, params.fence_clear_after_s)
        #: Mission time of the pilot's last step (None before the first).
        self.last_step_t: Optional[float] = None
        self.leg_index = 0
        self.cross_track_m = 0.0
        self.distance_to_go_m = 0.0

    # ------------------------------------------------------------------- modes
    def set_mode(self, mode: str, why: str = "") -> None:
        if mode != self.mode:
            self.events.add("mode", f"{self.mode} -> {mode}" + (f": {why}" if why else ""))
            self.mode = mode

    def start_hold(self, at_en, mode: str = "hold", why: str = "") -> None:
        self.hold_en = np.asarray(at_en, dtype=float).copy()
        if self.last_step_t is not None:
            # "No route for a set time" counts from when the boat was left
            # without one: a route that took longer than the limit must not
            # stop the thrusters the moment it ends.
            self.command_wd.feed(self.last_step_t)
        self._holding_drive = False
        self.set_mode(mode, why)

    def start_return(self, why: str, route_done: bool = False) -> None:
        """Drive to the dock. A failsafe return drops the route; the last leg
        of a finished ``end: dock`` route (``route_done``) keeps it, so NavState
        still says which route is ending."""
        if self.dock_en is None:
            self.events.add("failsafe", f"cannot return ({why}): no dock position; holding")
            if self.pose.pos_en is not None:
                self.start_hold(self.pose.pos_en, why="no dock")
            return
        self.guidance = None  # built at the next step from the boat's position
        if not route_done:
            self.route = None
        self.set_mode("return", why)

    # ------------------------------------------------------------------ inputs
    def on_route(self, route: Route) -> bool:
        """A new route: accepted (follow; True), or refused with an event saying why."""
        if route.route_id <= self.last_route_id:
            return False  # the same plan again (a re-send), or an older one from a cache
        self.last_route_id = route.route_id
        wps = np.array([[w.lat_deg, w.lon_deg] for w in route.waypoints], dtype=float)
        if wps.size == 0 or not np.all(np.isfinite(wps)):
            self.events.add("route_refused", f"route {route.route_id} refused: no valid waypoints")
            return False
        if not (math.isfinite(route.speed_mps) and route.speed_mps > 0):
            self.events.add("route_refused",
                            f"route {route.route_id} refused: speed {route.speed_mps} m/s")
            return False
        e, n = self.frame.to_local(wps[:, 0], wps[:, 1])
        en = np.column_stack([np.atleast_1d(e), np.atleast_1d(n)])
        if self.fence is not None:
            bad = self.fence.outside(en)
            if bad:
                self.events.add("route_refused", f"route {route.route_id} refused: waypoints "
                                f"{bad} are outside the geofence")
                return False
        if self.low_battery and route.end != "dock":
            self.events.add("route_refused",
                            f"route {route.route_id} refused: battery low, returning to dock")
            return False
        self.route = route
        self.route_wps_en = en
        self.guidance = None  # built from the boat's position at the next step
        self.route_done = False
        self._fence_hold = None
        self._fence_latch.reset()
        self.events.add("route_accepted", f"route {route.route_id} (stage {route.stage}): "
                        f"{len(en)} waypoints at {route.speed_mps:.2f} m/s, end {route.end}")
        self.set_mode("follow", f"route {route.route_id}")
        return True

    def on_battery(self, msg: Battery) -> None:
        """Low battery (once): return to the dock unless there or stopped."""
        if self.low_battery or not battery_low(msg.energy_wh, msg.capacity_wh,
                                               self.params.low_battery_fraction):
            return
        self.low_battery = True
        pos_en = self.pose.pos_en
        at_dock = self.mode == "docked" or (
            self.mode == "idle" and self.dock_en is not None and pos_en is not None
            and np.hypot(*(pos_en - self.dock_en)) <= self.params.dock_radius_m)
        if at_dock:
            action = "at the dock: staying there"
        elif self.mode == "stopped":
            action = "stopped: thrusters stay off"
        else:
            action = "returning to dock"
        self.events.add("low_battery", f"battery low: {msg.energy_wh:.1f} of "
                        f"{msg.capacity_wh:.1f} Wh; {action}")
        if action == "returning to dock":
            self.start_return("battery low")

    def on_mission(self, act: str) -> None:
        """pause / resume / start / abort / return_home (migrate is not the pilot's)."""
        if act == "pause":
            if self.mode in ("follow", "return") and self.pose.pos_en is not None:
                self._paused_from = self.mode
                self.start_hold(self.pose.pos_en, "paused", "mission pause")
        elif act in ("resume", "start"):
            if self.mode == "paused":
                self.set_mode(self._paused_from, f"mission {act}")
            elif act == "start" and self.mode in ("stopped", "hold", "idle") and \
                    self.route is not None and not self.route_done:
                self.set_mode("follow", "mission start")
        elif act == "abort":
            self.route = None
            self.guidance = None
            self.set_mode("stopped", "mission abort")
        elif act == "return_home":
            self.start_return("mission return_home")

    # -------------------------------------------------------------------- step
    def course(self, t_s: float, dt: float) -> tuple[Optional[float], float, str]:
        """(course rad or None, speed m/s, geofence overlay or "") for this step."""
        p = self.params
        overlay = ""
        course, speed_ref = None, 0.0
        if self.mode in ("follow", "return"):
            course, speed_ref = self._guide(dt)
            if course is not None and self.fence is not None:
                pos_en = self.pose.pos_en
                # The reach uses the speed the boat would run, not the current one, so
                # a boat slowed by the hold does not clear it and bolt again.
                reach = min(max(self.pose.speed_mps, speed_ref, 0.5) * p.fence_horizon_s,
                            self.distance_to_go_m if self.distance_to_go_m > 0 else math.inf)
                if self._fence_hold is not None:
                    reach *= 2.0  # hysteresis: clear only with room to spare
                hold = self.fence.guard(pos_en[0], pos_en[1], course, reach)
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
        return course, speed_ref, overlay

    def _guide(self, dt: float) -> tuple[Optional[float], float]:
        """Route or return guidance: (course rad or None, speed m/s)."""
        p = self.params
        pos_en = self.pose.pos_en
        if self.guidance is None:
            if self.mode == "return":
                wps = np.array([self.dock_en])
            elif self.route_wps_en is not None:
                wps = self.route_wps_en
            else:
                self.start_hold(pos_en, why="no route")
                return None, 0.0
            self.guidance = LosGuidance(pos_en, wps, p.los)
        out = self.guidance.update(pos_en[0], pos_en[1], dt, integrate=self._fence_hold is None)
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
            self.events.add("docked", "at the dock")
            self.set_mode("docked", "reached the dock")
            return
        self.route_done = True
        self.events.add("route_done", f"route {self.route.route_id} done")
        if self.route.end == "dock":
            if self.dock_en is not None and \
                    np.hypot(*(self.pose.pos_en - self.dock_en)) > self.params.dock_radius_m:
                self.start_return(f"route {self.route.route_id} ends at the dock", route_done=True)
            else:
                self.set_mode("docked", f"route {self.route.route_id} ended at the dock")
        else:
            self.start_hold(self.route_wps_en[-1], why=f"route {self.route.route_id} done")

    def _station(self, target) -> tuple[Optional[float], float]:
        """Keep station near ``target``: drive back when drifted out of the hold circle."""
        p = self.params
        d = np.asarray(target) - self.pose.pos_en
        dist = float(np.hypot(d[0], d[1]))
        self.distance_to_go_m = dist
        if self._holding_drive and dist < 0.4 * p.hold_radius_m:
            self._holding_drive = False
        elif not self._holding_drive and dist > p.hold_radius_m:
            self._holding_drive = True
        if not self._holding_drive:
            return None, 0.0
        return math.atan2(d[0], d[1]), min(p.hold_speed_mps, 0.3 * dist)
