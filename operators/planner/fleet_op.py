"""Fleet planner operator: one coarse-to-fine mission shared by several boats.

Run it with ``boat: fleet`` (its own keys are ``oboat/fleet/...``) in place of
the boats' own planners; each boat keeps its pilot, drivers, habitat model and
store.

Inputs:
    oboat/*/state/nav (NavState)             every boat's position and route progress
    oboat/*/habitat/sites (SitePredictions)  each boat's fish probability at its stage-1 sites
    oboat/*/sensor/battery (Battery)         each boat's energy left
    cmd/mission (MissionCommand)             "start" when ``planner.autostart_s`` is None
Outputs (per boat, under ``oboat/<boat>/``, as the single-boat planner's):
    plan/stage1, plan/stage2 (StagePlan), plan/rois (RoiSet: the fleet's whole set),
    cmd/route (Route), state/mission (MissionStatus; a lost boat's is stage 4 "lost")
Outputs (fleet):
    plan (FleetPlan)                         strips, ROI shares, lost boats
Parameters: :class:`operators.planner.fleet_mission.FleetParams` (boats, the
single-boat planner's parameters, lost_after_s, vrp_time_limit_s).

The logic is in :mod:`operators.planner.fleet_mission`; this module wires
messages to it and saves the state after every change. Bad input is logged
and counted in ``self.rejected``, never raised.
"""

from __future__ import annotations

import msgspec

from oboat.messages import (Battery, FleetPlan, MissionCommand, MissionStatus, NavState, RoiSet,
                            Route, SitePredictions, StagePlan)
from oboat.operator import Input, Operator, Output, timer

from .fleet_mission import FleetMission, FleetParams, FleetState

#: Mission seconds between looks for lost boats.
LOST_CHECK_PERIOD_S = 1.0


class FleetPlanner(Operator):
    Params = FleetParams
    State = FleetState
    inputs = {
        "nav": Input("oboat/*/state/nav", NavState),
        "sites": Input("oboat/*/habitat/sites", SitePredictions, history=True),
        "battery": Input("oboat/*/sensor/battery", Battery),
        "command": Input("cmd/mission", MissionCommand),
    }
    outputs = {
        "stage1": Output("plan/stage1", StagePlan, history=1, per_boat=True),
        "stage2": Output("plan/stage2", StagePlan, history=1, per_boat=True),
        "rois": Output("plan/rois", RoiSet, history=1, per_boat=True),
        "route": Output("cmd/route", Route, history=1, per_boat=True),
        "status": Output("state/mission", MissionStatus, history=1, per_boat=True),
        "plan": Output("plan", FleetPlan, history=1),
    }

    def __init__(self, **kw):
        super().__init__(**kw)
        self.mission = FleetMission(self.params, self.seed,
                                    rank=self.placement.index(self.host),
                                    n_instances=len(self.placement))
        self.rejected: dict[str, int] = {}

    # ------------------------------------------------------------ state
    def snapshot(self) -> FleetState:
        return msgspec.msgpack.decode(msgspec.msgpack.encode(self.mission.s), type=FleetState)

    def restore(self, state: FleetState) -> None:
        self.mission.restore(state)

    def merge(self, state: FleetState) -> None:
        mine = self.mission.progress()
        other = FleetMission(self.params, self.seed)
        other.restore(state)
        if other.progress() > mine:
            self.log.info("adopting the other instance's fleet plan (stage %d)", state.stage)
            self.mission.restore(state)

    # -------------------------------------------------------- lifecycle
    def start(self) -> None:
        # Taking over: the plans in force again, unchanged (see the planner).
        again = self.mission.in_force()
        if again:
            self._emit(again)
        self._maybe_autostart()

    @timer(period_s=LOST_CHECK_PERIOD_S)
    def tick(self) -> None:
        self._maybe_autostart()
        self._run("lost", lambda t: self.mission.check_lost(t, LOST_CHECK_PERIOD_S), self.now())

    def _maybe_autostart(self) -> None:
        at = self.params.planner.autostart_s
        if at is not None and not self.mission.started and self.now() >= at:
            self._run("start", self.mission.start, self.now())

    # ----------------------------------------------------------- inputs
    def on_nav(self, msg: NavState) -> None:
        self._run("nav", self.mission.on_nav, msg)

    def on_sites(self, msg: SitePredictions) -> None:
        self._run("sites", self.mission.on_sites, msg)

    def on_battery(self, msg: Battery) -> None:
        self._run("battery", self.mission.on_battery, msg)

    def on_command(self, msg: MissionCommand) -> None:
        self._run("command", self.mission.on_command, msg)

    # ---------------------------------------------------------- helpers
    def _run(self, what: str, fn, arg) -> None:
        try:
            out = fn(arg)
        except ValueError as exc:
            self.rejected[what] = self.rejected.get(what, 0) + 1
            self.log.warning("fleet planner: %s rejected: %s", what, exc)
            return
        if out:
            self._emit(out)

    def _emit(self, out) -> None:
        self.save_state()
        for name, msg in out:
            self.publish(name, msg)
            if name == "status":
                self.mission.missions[msg.boat].s.status = msg
        self.save_state()


OPERATOR = FleetPlanner
