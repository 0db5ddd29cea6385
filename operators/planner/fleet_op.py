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
single-boat planner's parameters, lost_after_s, vrp_time_limit_s). The water
is the mission's ``mission.area``, shared by every boat.

The logic is in :mod:`operators.planner.fleet_mission`; the wiring (state
saved after every change, the plan in force re-sent on taking over, bad
input logged and counted in ``self.rejected``) is the planner's
(:class:`operators.planner.planner_op.MissionOperator`).
"""

from __future__ import annotations

from oboat.messages import (Battery, FleetPlan, MissionCommand, MissionStatus, NavState, RoiSet,
                            Route, SitePredictions, StagePlan)
from oboat.operator import Input, MissionContext, Output, ParamError, timer
from operators.declared import area_of, boat_of

from .fleet_mission import FleetMission, FleetParams, FleetState
from .planner_op import MissionOperator

#: Mission seconds between looks for lost boats.
LOST_CHECK_PERIOD_S = 1.0


class FleetPlanner(MissionOperator):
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

    @classmethod
    def check(cls, params: FleetParams, mission: MissionContext) -> None:
        area = area_of(mission)
        description = boat_of(mission)
        try:
            FleetMission(params, area, mission.seed, description=description)
        except ValueError as exc:
            raise ParamError("planner.area", str(exc)) from None

    def new_mission(self, rank: int, n_instances: int) -> FleetMission:
        return FleetMission(self.params, self.area, self.seed, rank=rank, n_instances=n_instances,
                            description=boat_of(self.mission))

    @timer(period_s=LOST_CHECK_PERIOD_S)
    def tick(self) -> None:
        self._maybe_autostart()
        self._run("lost", lambda t: self.logic.check_lost(t, LOST_CHECK_PERIOD_S), self.now())


OPERATOR = FleetPlanner
