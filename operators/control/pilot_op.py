"""Pilot operator: wires sensors, routes and mission commands to the pure ``Pilot``.

Inputs:
    sensor/gps       GpsFix          -> position, speed
    sensor/heading   Heading         -> heading, rate of turn (and a thruster command at once)
    cmd/route        Route           -> a route to follow (refused ones give an Event)
    sensor/thrusters ThrusterStatus  -> ESC telemetry for failure detection
    sensor/battery   Battery         -> low battery: return to the dock
    cmd/mission      MissionCommand  -> pause, resume, start, abort, return_home
Outputs:
    cmd/thrusters    ThrusterCommand (after every heading message; on the timer only
                     when no heading came for FALLBACK_COMMAND_S)
    state/nav        NavState        (every ``nav_period_s``, and at once when the
                     mode, route, leg, route_done or active thrusters change)
    state/event      Event           (thruster failure, failsafes, refused routes, ...)
The boat: the mission's description (``mission.boat``, docs/boat.md) gives the
thrusters (thrust matrix, limits) and the motion test's hull model.
Parameters: PilotOpParams — the water (``lake`` name, ``lake_geojson`` path, or an
explicit ``geofence`` [[lat, lon], ...] and ``dock`` [lat, lon]), ``pilot`` (PilotParams: gains, look-ahead, acceptance
radius, watchdogs, low-battery threshold), ``nav_period_s``. The pilot steps at
every heading message, and on a 10 Hz timer (mission time) when no heading came
for FALLBACK_STEP_S.
"""

from __future__ import annotations

import math
from typing import Optional

import msgspec
import numpy as np

from oboat.messages import (Battery, Event, GpsFix, Heading, MissionCommand, NavState, Route,
                            ThrusterCommand, ThrusterStatus)
from oboat.operator import Input, MissionContext, Operator, Output, ParamError, timer
from operators.geodesy import LocalFrame
from operators.domain.boat import Boat, BoatError, load_boat

from .failsafe import Geofence
from .pilot import Pilot, PilotParams

#: Control period (s of mission time); the timer decorator needs a constant.
CONTROL_PERIOD_S = 0.1
#: The timer steps the pilot only when no heading update has for this long
#: (mission time, 1.75 periods of a 5 Hz compass): a step between two headings
#: would only repeat the allocation, for a command that is not sent. At 50x a
#: compass message 1 ms late in wall time is 0.05 s late in mission time; with
#: 0.25 s the timer stepped between many pairs of headings in the default mission.
FALLBACK_STEP_S = 0.35
#: The timer sends a thruster command itself only when no heading update has
#: for this long (mission time): watchdogs and lost sensors still reach the motors.
FALLBACK_COMMAND_S = 0.5
#: Slack on the periods above: ticks 0.1 s apart must not look 0.09999 s apart.
TIME_SLACK_S = 1e-6


class PilotOpParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Pilot operator parameters.

    lake : str
        Named test lake (``operators.sim.lake.make_lake``, seeded by the mission
        seed) used when neither ``geofence`` nor ``lake_geojson`` is given; ""
        for no geofence.
    lake_geojson : str
        Path of a lake GeoJSON (``operators.sim.lake.lake_from_geojson``).
    geofence : list of [lat_deg, lon_deg]
        Explicit fence polygon (wins over the lake).
    dock : [lat_deg, lon_deg]
        Dock position (wins over the lake's).
    pilot : PilotParams
    nav_period_s : float
        Mission seconds between NavStates. Every operator of the mission
        listens to them (planner, stores, viewer, launcher, standbys), and
        nothing needs the control rate: the planner follows legs, the shore
        draws a track.
    """

    lake: str = "demo"
    lake_geojson: str = ""
    geofence: list[list[float]] = []
    dock: list[float] = []
    pilot: PilotParams = PilotParams()
    nav_period_s: float = 0.5

    def __post_init__(self):
        if not self.nav_period_s >= 0:
            raise ValueError(f"nav_period_s must be >= 0, got {self.nav_period_s}")
        if self.geofence and (len(self.geofence) < 3 or any(len(p) != 2 for p in self.geofence)):
            raise ValueError("geofence: at least 3 [lat_deg, lon_deg] points")
        if self.dock and len(self.dock) != 2:
            raise ValueError("dock: [lat_deg, lon_deg]")


def _resolve_water(params: PilotOpParams, seed: int):
    """(frame, fence or None, dock_en or None) from the parameters."""
    lake = None
    if not params.geofence:
        from operators.sim.lake import lake_from_geojson, load_lake
        if params.lake_geojson:
            lake = lake_from_geojson(params.lake_geojson)
        elif params.lake:
            lake = load_lake(params.lake, seed=seed)
    if lake is not None:
        frame = lake.frame
        fence = Geofence(lake.polygon, params.pilot.fence_margin_m)
        dock_en = lake.dock_en
    else:
        pts = np.asarray(params.geofence, dtype=float)
        ref = pts[0] if pts.size else (np.asarray(params.dock) if params.dock else None)
        frame = LocalFrame(float(ref[0]), float(ref[1])) if ref is not None else None
        fence, dock_en = None, None
        if pts.size:
            e, n = frame.to_local(pts[:, 0], pts[:, 1])
            fence = Geofence(np.column_stack([e, n]), params.pilot.fence_margin_m)
    if params.dock and frame is not None:
        e, n = frame.to_local(params.dock[0], params.dock[1])
        dock_en = (float(e), float(n))
    return frame, fence, dock_en


def _load_description(params: PilotOpParams, mission: MissionContext) -> Boat:
    """The mission's boat (its thrusters and hull), checked against ``pilot.active_thrusters``."""
    try:
        boat = load_boat(mission.boat)
    except BoatError as exc:
        raise ParamError("mission.boat", str(exc)) from None
    if max(params.pilot.active_thrusters) >= len(boat.thrusters):
        raise ParamError("pilot.active_thrusters",
                         f"{params.pilot.active_thrusters}: boat {boat.name} has "
                         f"{len(boat.thrusters)} thrusters")
    return boat


class PilotOperator(Operator):
    Params = PilotOpParams
    inputs = {
        "gps": Input("sensor/gps", GpsFix),
        "heading": Input("sensor/heading", Heading),
        "route": Input("cmd/route", Route, history=True),
        "thrusters": Input("sensor/thrusters", ThrusterStatus),
        "battery": Input("sensor/battery", Battery),
        "mission": Input("cmd/mission", MissionCommand),
    }
    outputs = {
        "thrust": Output("cmd/thrusters", ThrusterCommand),
        "nav": Output("state/nav", NavState, history=1),
        "event": Output("state/event", Event, history=50),
    }

    @classmethod
    def check(cls, params: PilotOpParams, mission: MissionContext) -> None:
        field = "geofence" if params.geofence else "lake_geojson" if params.lake_geojson else "lake"
        try:
            _resolve_water(params, mission.seed)
        except ValueError as exc:
            raise ParamError(field, str(exc)) from None
        _load_description(params, mission)

    def start(self):
        prm = self.params
        self._description = _load_description(prm, self.mission)
        frame, fence, dock_en = _resolve_water(prm, self.seed)
        self._fence, self._dock_en = fence, dock_en
        self.pilot: Optional[Pilot] = None
        if frame is not None:
            self._make_pilot(frame)
        self._pending: list = []  # messages before a frame exists (no lake, no dock)
        self._last_cmd_t = -math.inf
        self._last_step_t = -math.inf
        self._last_nav_t = -math.inf
        self._last_nav_key: Optional[tuple] = None

    def _make_pilot(self, frame: LocalFrame) -> None:
        self.pilot = Pilot(self.params.pilot, frame, self._description,
                           boat=self.boat, fence=self._fence, dock_en=self._dock_en)

    # ------------------------------------------------------------------ inputs
    def on_gps(self, msg: GpsFix):
        if self.pilot is None:
            if not (msg.fix_quality and msg.navigable and math.isfinite(msg.lat_deg)
                    and math.isfinite(msg.lon_deg)):
                return
            # No lake or fence given: the first fix is the frame origin.
            self._make_pilot(LocalFrame(msg.lat_deg, msg.lon_deg))
            for name, m in self._pending:
                getattr(self.pilot, f"on_{name}")(m, self.now())
            self._pending.clear()
        # Position updates the guidance; the heading update that follows
        # drives the next command (one command per control cycle, not two).
        self.pilot.on_gps(msg, self.now())

    def on_heading(self, msg: Heading):
        if self._feed("heading", msg):
            self._step(from_timer=False)

    def on_route(self, msg: Route):
        self._feed("route", msg)
        self._flush_events()

    def on_thrusters(self, msg: ThrusterStatus):
        self._feed("thrusters", msg)

    def on_battery(self, msg: Battery):
        self._feed("battery", msg)

    def on_mission(self, msg: MissionCommand):
        if self._feed("mission", msg):
            self._step(from_timer=False)  # pause/abort reach the motors at once
        self._flush_events()

    def _feed(self, name: str, msg) -> bool:
        if self.pilot is None:
            if name != "thrusters":
                self._pending.append((name, msg))
            return False
        getattr(self.pilot, f"on_{name}")(msg, self.now())
        return True

    # ---------------------------------------------------------------- outputs
    @timer(period_s=CONTROL_PERIOD_S)
    def tick(self):
        # A heading message's recent step has already run the watchdogs.
        if self.pilot is None or self.now() - self._last_step_t < FALLBACK_STEP_S - TIME_SLACK_S:
            return
        self._step(from_timer=True)

    def _step(self, from_timer: bool) -> None:
        t = self.now()
        out = self.pilot.step(t)
        self._last_step_t = t
        # Heading updates drive the commands; the timer sends one only when none
        # did for a while (watchdogs, lost sensors), so the motor link and the
        # simulator are not fed twice per control cycle.
        if not from_timer or t - self._last_cmd_t >= FALLBACK_COMMAND_S - TIME_SLACK_S:
            self._last_cmd_t = t
            self.publish("thrust", ThrusterCommand(boat=self.boat, t=t,
                                                   thrust_n=[float(x) for x in out.thrust_n]))
        nav = out.nav
        # What the planner and the shore act on goes out at once; the rest is a pose stream.
        key = (nav.mode, nav.route_id, nav.leg_index, nav.route_done, tuple(nav.active_thrusters),
               nav.reason)
        if key != self._last_nav_key or not 0.0 <= t - self._last_nav_t < (
                self.params.nav_period_s - TIME_SLACK_S):
            self._last_nav_t, self._last_nav_key = t, key
            self.publish("nav", nav)
        self._publish_events(t, out.events)

    def _flush_events(self) -> None:
        if self.pilot is not None:
            self._publish_events(self.now(), self.pilot.take_events())

    def _publish_events(self, t: float, events) -> None:
        for kind, text in events:
            self.log.info("%s: %s", kind, text)
            self.publish("event", Event(boat=self.boat, t=t, kind=kind, text=text,
                                        source=self.name))

    def stop(self):
        if self.pilot is not None:
            # Leave the thrusters off when the pilot goes away.
            n = len(self._description.thrusters)
            self.publish("thrust", ThrusterCommand(boat=self.boat, t=self.now(),
                                                   thrust_n=[0.0] * n))


OPERATOR = PilotOperator
