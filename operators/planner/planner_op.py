"""Planner operator: the coarse-to-fine mission (stage 1 zig-zag, ROIs, stage 2).

Inputs:
    state/nav (NavState)             boat position, route progress, route_done
    habitat/sites (SitePredictions)  fish probability at the stage-1 sites
    sensor/battery (Battery)         energy left, for the stage-2 budget and replans
    cmd/mission (MissionCommand)     "start" when ``autostart_s`` is None
Outputs:
    plan/stage1 (StagePlan), plan/stage2 (StagePlan), plan/rois (RoiSet)
    cmd/route (Route)                stage 1 (end "hold"), stage 2 (end "dock")
    state/mission (MissionStatus)
Parameters: :class:`operators.planner.mission.PlannerParams` (survey area, lane
spacing, margin, speed, k, threshold, strips, energy model, reserve, autostart;
``mode: lawnmower`` with ``lawnmower_spacing_m`` flies the baseline instead:
one budget-cut fine zig-zag, see :mod:`operators.planner.baseline`).

All mission logic is in :mod:`operators.planner.mission`; this module only
wires messages to it, publishes what it returns and saves the state after
every change. Bad input (an invalid reading, inconsistent arrays) is logged
and counted in ``self.rejected``, never raised.
"""

from __future__ import annotations

import msgspec

from oboat.messages import (Battery, MissionCommand, MissionStatus, NavState, RoiSet, Route,
                            SitePredictions, StagePlan)
from oboat.operator import Input, MissionContext, Operator, Output, ParamError, timer
from operators.declared import area_of, boat_of

from .mission import Mission, PlannerParams, PlannerState


class MissionOperator(Operator):
    """What the planner and the fleet planner share: the wiring of a mission
    state machine (``Mission`` or ``FleetMission``) to messages.

    Subclasses declare the keys and make the mission in ``new_mission``.
    """

    own_thread = True  # planning stage 2 (ROIs, routing, passes) can take seconds

    def __init__(self, **kw):
        super().__init__(**kw)
        self.area = area_of(self.mission)
        #: The mission's logic (a state machine); ``self.mission`` is its declarations.
        self.logic = self.new_mission(rank=self.placement.index(self.host),
                                        n_instances=len(self.placement))
        self.rejected: dict[str, int] = {}

    def new_mission(self, rank: int, n_instances: int):  # pragma: no cover - interface
        raise NotImplementedError

    # ------------------------------------------------------------ state
    def snapshot(self):
        # A deep copy: the mission keeps mutating its own state afterwards.
        return msgspec.msgpack.decode(msgspec.msgpack.encode(self.logic.s), type=self.State)

    def restore(self, state) -> None:
        self.logic.restore(state)

    def merge(self, state) -> None:
        # The instance that got further planned what the boats now follow: adopt its plan.
        if self.logic.progress(state) > self.logic.progress(self.logic.s):
            self.log.info("%s: adopting the other instance's plan (stage %d)", self.name,
                          state.stage)
            self.logic.restore(state)

    # -------------------------------------------------------- lifecycle
    def start(self) -> None:
        # Taking over: send the plan in force again, unchanged. The previous
        # instance may have died before sending its route, and late joiners
        # (a restarted pilot or habitat model) get their history from this
        # instance's caches from now on. Same payloads, same ids: receivers
        # and stores drop the repeats.
        again = self.logic.in_force()
        if again:
            self._emit(again)
        self._maybe_autostart()

    @timer(period_s=1.0)
    def tick(self) -> None:
        self._maybe_autostart()

    def _maybe_autostart(self) -> None:
        at = self.logic.autostart_s
        if at is not None and not self.logic.started and self.now() >= at:
            self._run("start", self.logic.start, self.now())

    # ----------------------------------------------------------- inputs
    def on_nav(self, msg: NavState) -> None:
        self._run("nav", self.logic.on_nav, msg)

    def on_sites(self, msg: SitePredictions) -> None:
        self._run("sites", self.logic.on_sites, msg)

    def on_battery(self, msg: Battery) -> None:
        self._run("battery", self.logic.on_battery, msg)
        self._maybe_autostart()  # the first reading ends the wait for it (battery_wait_s)

    def on_command(self, msg: MissionCommand) -> None:
        self._run("command", self.logic.on_command, msg)

    # ---------------------------------------------------------- helpers
    def _run(self, what: str, fn, arg) -> None:
        # Planning a stage (ROIs, routing, passes) is the long work: a declared job.
        with self.job("plan") as job:
            try:
                out = fn(arg)
            except ValueError as exc:
                self.rejected[what] = self.rejected.get(what, 0) + 1
                self.log.warning("%s: %s rejected: %s", self.name, what, exc)
                return
            if any(isinstance(msg, StagePlan) for _, msg in out or ()):
                job.charge()
        if out:
            # Stamped when sent, after the job's charge: not with the input's time.
            self._emit(self.logic.published_at(out, self.now()))

    def _emit(self, out) -> None:
        # Save first: the state then holds any new route, so a standby that
        # takes over from it re-sends the route if this instance dies here.
        self.save_state()
        for name, msg in out:
            self.publish(name, msg)


class Planner(MissionOperator):
    Params = PlannerParams
    State = PlannerState
    inputs = {
        "nav": Input("state/nav", NavState),
        "sites": Input("habitat/sites", SitePredictions, history=True),
        "battery": Input("sensor/battery", Battery),
        "command": Input("cmd/mission", MissionCommand),
    }
    outputs = {
        "stage1": Output("plan/stage1", StagePlan, history=1),
        "stage2": Output("plan/stage2", StagePlan, history=1),
        "rois": Output("plan/rois", RoiSet, history=1),
        "route": Output("cmd/route", Route, history=1),
        "status": Output("state/mission", MissionStatus, history=1),
    }

    @classmethod
    def check(cls, params: PlannerParams, mission: MissionContext) -> None:
        # The water as the mission will load it, then the part of it to survey.
        area = area_of(mission)
        description = boat_of(mission)
        try:
            Mission(params, "b1", area, mission.seed, description=description)
        except ValueError as exc:
            raise ParamError("area", str(exc)) from None

    def new_mission(self, rank: int, n_instances: int) -> Mission:
        return Mission(self.params, self.boat, self.area, self.seed, rank=rank,
                       n_instances=n_instances, description=boat_of(self.mission))


OPERATOR = Planner
