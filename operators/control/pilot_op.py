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
The water is the mission's ``mission.area`` (docs/control.md, "The geofence"):
the frame, the dock, and the geofence (the area's water, islands excluded,
shrunk by the larger of ``pilot.fence_margin_m`` and the area's own
``fence_margin_m``). The boat is the mission's description (``mission.boat``,
docs/boat.md): the thrusters (thrust matrix, limits) and the motion test's
hull model.
Parameters: PilotOpParams — ``pilot`` (PilotParams: gains, look-ahead,
acceptance radius, watchdogs, low-battery threshold, fence margin),
``nav_period_s``. The pilot steps at
every heading message, and on a 10 Hz timer (mission time) when no heading came
for FALLBACK_STEP_S.
"""

from __future__ import annotations

import math
from typing import Optional

import msgspec

from oboat.messages import (Battery, Event, GpsFix, Heading, MissionCommand, NavState, Route,
                            ThrusterCommand, ThrusterStatus)
from oboat.operator import Input, MissionContext, Operator, Output, ParamError, timer
from operators.declared import area_of, boat_of
from operators.domain.area import Area
from operators.domain.boat import Boat
from operators.geodesy import LocalFrame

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

    pilot : PilotParams
    nav_period_s : float
        Mission seconds between NavStates. Every operator of the mission
        listens to them (planner, stores, viewer, launcher, standbys), and
        nothing needs the control rate: the planner follows legs, the shore
        draws a track.
    """

    pilot: PilotParams = PilotParams()
    nav_period_s: float = 0.5

    def __post_init__(self):
        if not self.nav_period_s >= 0:
            raise ValueError(f"nav_period_s must be >= 0, got {self.nav_period_s}")


def geofence_of(area: Area, params: PilotParams) -> Geofence:
    """The fence of ``area``: its water shrunk by the larger margin, the pilot's or the water's."""
    return Geofence(area.polygon, max(params.fence_margin_m, area.fence_margin_m))


def _load_description(params: PilotOpParams, mission: MissionContext) -> Boat:
    """The mission's boat (its thrusters and hull), checked against ``pilot.active_thrusters``."""
    boat = boat_of(mission)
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
        area_of(mission)
        _load_description(params, mission)

    def start(self):
        prm = self.params
        self._description = _load_description(prm, self.mission)
        area = area_of(self.mission)
        self._fence, self._dock_en = geofence_of(area, prm.pilot), area.dock_en
        self._make_pilot(area.frame)
        self._last_cmd_t = -math.inf
        self._last_step_t = -math.inf
        #: When (mission s) any handler last ran, and the gap before the latest one.
        self._last_ran_t, self._ran_gap_s = -math.inf, 0.0
        self._last_nav_t = -math.inf
        self._last_nav_key: Optional[tuple] = None

    def _make_pilot(self, frame: LocalFrame) -> None:
        self.pilot = Pilot(self.params.pilot, frame, self._description,
                           boat=self.boat, fence=self._fence, dock_en=self._dock_en)

    # ------------------------------------------------------------------ inputs
    def on_gps(self, msg: GpsFix):
        # Position updates the guidance; the heading update that follows
        # drives the next command (one command per control cycle, not two).
        self._feed("gps", msg)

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
        getattr(self.pilot, f"on_{name}")(msg, self._ran())
        return True

    def _ran(self) -> float:
        """Now (mission s), noting how long no handler of this operator had run."""
        t = self.now()
        self._ran_gap_s, self._last_ran_t = t - self._last_ran_t, t
        return t

    # ---------------------------------------------------------------- outputs
    @timer(period_s=CONTROL_PERIOD_S)
    def tick(self):
        # A heading message's recent step has already run the watchdogs.
        if self._ran() - self._last_step_t < FALLBACK_STEP_S - TIME_SLACK_S:
            return
        self._step(from_timer=True)

    def _step(self, from_timer: bool) -> None:
        t = self.now()
        out = self.pilot.step(t)
        if any(kind == "failsafe" for kind, _ in out.events):
            # What it was judged on: with the simulator, whether a sensor, the
            # pilot's own process or the clock was late.
            self.log.info("pilot: failsafe at t=%.2f s: %s; previous step %.2f s before, "
                          "a handler ran %.2f s before this one; own gaps so far %d", t,
                          self.pilot.describe_watchdogs(t), t - self._last_step_t,
                          self._ran_gap_s, self.pilot.own_gaps)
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
        self._publish_events(self.now(), self.pilot.take_events())

    def _publish_events(self, t: float, events) -> None:
        for kind, text in events:
            self.log.info("%s: %s", kind, text)
            self.publish("event", Event(boat=self.boat, t=t, kind=kind, text=text,
                                        source=self.name))

    def stop(self):
        pilot = self.pilot
        if pilot.stale or pilot.own_gaps:
            # What the watchdogs left out: a false failsafe is read against these.
            self.log.info("pilot: stale %s; its own gaps %d (%.1f s)",
                          ", ".join(f"{k} {n}" for k, n in sorted(pilot.stale.items())) or "none",
                          pilot.own_gaps, pilot.own_gap_total_s)
        # Leave the thrusters off when the pilot goes away.
        self.publish("thrust", ThrusterCommand(boat=self.boat, t=self.now(),
                                               thrust_n=[0.0] * len(self._description.thrusters)))


OPERATOR = PilotOperator
