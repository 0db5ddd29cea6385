"""The coarse-to-fine mission as a pure state machine (no runtime, no Zenoh).

:class:`Mission` takes the planner's inputs (start, NavState, SitePredictions,
Battery, MissionCommand) and returns the messages to publish as
``(output name, message)`` pairs; its whole state is a msgspec
:class:`PlannerState`, so a standby planner restores it and carries on.

Stages (``MissionStatus.stage`` / ``state``): 0 "idle" -> 1 "survey" ->
1 "survey_done" -> 2 "fine_survey" -> 3 "returning" (every planned ROI
passed) -> 4 "done" (the stage-2 route ended at the dock).

With ``mode: lawnmower`` (the baseline of ``bench/mission.py``) there is no
stage 2: once a Battery reading is known, one fine zig-zag over the whole
area cut to the same budget (:mod:`.baseline`) is flown as the stage-1
route, ending at the dock; then 1 "survey_done" (the habitat model fits on
every sample), an empty RoiSet and 4 "done".

Route ids grow with every plan and are stored with the route before it is
published. An instance that takes over sends the plans, route and status in
force again, unchanged (:meth:`Mission.in_force`): the route reaches the
pilot even if the previous instance died before sending it, and late
joiners get it from the new instance's caches. The pilot ignores a route id
it already has, so no route is lost and none is duplicated.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import msgspec
import numpy as np
import shapely
from shapely.geometry import Polygon

from oboat.messages import (Battery, MissionCommand, MissionStatus, NavState, Roi, RoiSet,
                            Route, SitePredictions, StagePlan, Waypoint)
from operators.domain.area import Area
from operators.domain.boat import Boat, load_boat
from operators.geodesy import LocalFrame

from .baseline import plan_lawnmower
from .coverage import plan_coverage_within, plan_turning_points
from .energy import EnergyModel, budget_wh, cumulative_energy_wh
from .fine import plan_fine_survey
from .roi import RegionOfInterest, extract_rois
from .water import WaterMap

class PlannerParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Planner parameters (the dataflow's ``with:``).

    The water, its islands and the dock are the mission's ``mission.area``
    (:class:`operators.domain.area.Area`), not a parameter. ``area`` is a
    polygon of [lat, lon] *inside* it: survey only that part (default: the
    whole water); the routes still go around the whole water's islands and
    end at its dock. ``turning_points`` ([lat, lon] list) replaces the
    zig-zag by the user's route.
    """

    area: list[tuple[float, float]] = []
    turning_points: list[tuple[float, float]] = []
    spacing_m: float = 20.0
    margin_m: float = 5.0
    direction_deg: Optional[float] = None
    speed_mps: float = 1.5
    k: int = 5  # 0 = choose automatically (silhouette over 2..8)
    threshold: float = 0.5
    value_mode: str = "sum"
    min_roi_radius_m: float = 10.0
    strips: int = 8
    max_passes: int = 1  # passes a ROI may get from energy left over (docs/planner.md)
    energy: EnergyModel = EnergyModel()
    reserve_fraction: float = 0.2
    #: The energy until a Battery message arrives, Wh; None: the boat's full battery.
    assumed_energy_wh: Optional[float] = None
    autostart_s: Optional[float] = 0.0  # start at this mission time; None = wait for "start"
    replan_drop_fraction: float = 0.1
    mode: str = "coarse_to_fine"  # or "lawnmower": the baseline (see the module docstring)
    lawnmower_spacing_m: float = 10.0  # about the stage-2 strip spacing (2 r / strips)
    #: Stage 1 may use this fraction of the energy budget; wider lanes if it would not fit.
    stage1_budget_fraction: float = 0.5
    #: At autostart, wait this long (mission s) for a first Battery reading, so
    #: stage 1 is fitted to the real battery rather than ``assumed_energy_wh``.
    battery_wait_s: float = 10.0

    def __post_init__(self):
        if not self.spacing_m > 0:
            raise ValueError(f"spacing_m must be > 0, got {self.spacing_m}")
        if not self.margin_m >= 0:
            raise ValueError(f"margin_m must be >= 0, got {self.margin_m}")
        if not self.speed_mps > 0:
            raise ValueError(f"speed_mps must be > 0, got {self.speed_mps}")
        if self.k < 0:
            raise ValueError(f"k must be >= 0 (0 = automatic), got {self.k}")
        if self.strips < 1:
            raise ValueError(f"strips must be >= 1, got {self.strips}")
        if self.max_passes < 1:
            raise ValueError(f"max_passes must be >= 1, got {self.max_passes}")
        if not 0.0 <= self.threshold < 1.0:
            raise ValueError(f"threshold must be in [0, 1) (a fish probability), got {self.threshold}")
        if not 0.0 <= self.reserve_fraction < 1.0:
            raise ValueError(f"reserve_fraction must be in [0, 1), got {self.reserve_fraction}")
        if self.value_mode not in ("sum", "mean"):
            raise ValueError(f"value_mode must be 'sum' or 'mean', got {self.value_mode!r}")
        if self.mode not in ("coarse_to_fine", "lawnmower"):
            raise ValueError(f"mode must be 'coarse_to_fine' or 'lawnmower', got {self.mode!r}")
        if not self.lawnmower_spacing_m > 0:
            raise ValueError(f"lawnmower_spacing_m must be > 0, got {self.lawnmower_spacing_m}")
        if not 0.0 < self.stage1_budget_fraction <= 1.0:
            raise ValueError(f"stage1_budget_fraction must be in (0, 1], got "
                             f"{self.stage1_budget_fraction}")
        if not self.battery_wait_s >= 0:
            raise ValueError(f"battery_wait_s must be >= 0 s, got {self.battery_wait_s}")
        if not 0.0 < self.replan_drop_fraction < 1.0:
            raise ValueError("replan_drop_fraction must be in (0, 1)")
        if self.turning_points and len(self.turning_points) < 2:
            raise ValueError("turning_points needs at least two [lat, lon] points")
        if self.area and len(self.area) < 3:
            raise ValueError("area needs at least three [lat, lon] points")


class PlannerState(msgspec.Struct, kw_only=True):
    """Everything a standby planner needs to take over."""

    stage: int = 0
    state: str = "idle"
    next_route_id: int = 1
    stage1_route_id: int = -1
    stage2_route_id: int = -1
    route: Optional[Route] = None  # the route in force
    stage1: Optional[StagePlan] = None
    stage2: Optional[StagePlan] = None
    roi_set: Optional[RoiSet] = None
    roi_done: list[int] = []  # ROI ids already surveyed in stage 2
    roi_end_leg: list[tuple[int, int]] = []  # (roi id, last waypoint index) in the stage-2 route
    plan_energy_wh: float = 0.0  # battery when the stage-2 plan was made
    plan_cum_wh: list[float] = []  # planned energy used on reaching each waypoint
    nav: Optional[NavState] = None
    battery: Optional[Battery] = None
    replans: int = 0
    status: Optional[MissionStatus] = None  # the one in force (the last one sent)


class Mission:
    """The planner's mission logic.

    Parameters
    ----------
    params : PlannerParams
    boat : str
    area : operators.domain.area.Area
        The mission's water (``mission.area``).
    seed : int
        The mission seed (clustering).

    Notes
    -----
    Besides the inputs (``on_*``) and stages, the fleet mission drives each
    boat's Mission through :meth:`to_local`, :meth:`position_m`,
    :meth:`survey_budget_wh`, :meth:`energy_model` and :meth:`mark_rois_done`.
    """

    def __init__(self, params: PlannerParams, boat: str, area: Area, seed: int = 0,
                 rank: int = 0, n_instances: int = 1, description: Optional[Boat] = None):
        self.p = params
        self.boat = boat
        #: The boat's description (``mission.boat``; None: the shipped one, as
        #: for the dataflow): its hotel load and battery, unless the params say.
        self.description = description if description is not None else load_boat()
        self.seed = int(seed)
        if not 0 <= rank < n_instances:
            raise ValueError(f"rank {rank} not in 0..{n_instances - 1}")
        self.rank, self.n_instances = rank, n_instances
        self.s = PlannerState()
        self._load_area(area)

    # ------------------------------------------------------------- state
    @property
    def autostart_s(self) -> Optional[float]:
        """When to start on its own (None: on "start"); later while no battery reading is known."""
        at = self.p.autostart_s
        if at is None or self.s.battery is not None or self.p.mode == "lawnmower":
            return at  # the lawnmower waits for the battery however long it takes
        return at + self.p.battery_wait_s

    def restore(self, state: PlannerState) -> None:
        self.s = state

    @staticmethod
    def progress(state: PlannerState) -> tuple:
        """How far a state got: the instance that issued more routes (or got
        further with the same ones) planned what the boat now follows."""
        return state.next_route_id, state.stage, state.replans

    # ------------------------------------------------------------ the area
    def _load_area(self, area: Area) -> None:
        self.frame: LocalFrame = area.frame
        self.dock_m = np.asarray(area.dock_en, float)
        self.water = WaterMap(area.polygon, self.p.margin_m)
        self.region = Polygon(self.to_local(self.p.area)) if self.p.area else area.polygon
        if not self.region.is_valid:
            raise ValueError(f"area polygon is invalid: {shapely.is_valid_reason(self.region)}")
        if not self.region.intersects(area.polygon):
            raise ValueError(f"area: the polygon is not on the water of {area.name!r}")

    def to_local(self, latlon) -> np.ndarray:
        """``(lat_deg, lon_deg)`` pairs -> ``(east_m, north_m)`` rows in the mission's frame."""
        ll = np.asarray(latlon, float).reshape(-1, 2)
        e, n = self.frame.to_local(ll[:, 0], ll[:, 1])
        return np.column_stack([np.atleast_1d(e), np.atleast_1d(n)])

    def _waypoints(self, pts_m: np.ndarray) -> list[Waypoint]:
        lat, lon = self.frame.to_geodetic(pts_m[:, 0], pts_m[:, 1])
        return [Waypoint(float(a), float(b)) for a, b in zip(np.atleast_1d(lat), np.atleast_1d(lon))]

    def position_m(self) -> np.ndarray:
        """The boat's last known position (east, north) m; the dock before any NavState
        with a position (a pilot without a fix yet says NaN: the pilot keeps its last
        fix after that, so NaN means "not yet")."""
        nav = self.s.nav
        if nav is None or not (math.isfinite(nav.lat_deg) and math.isfinite(nav.lon_deg)):
            return self.dock_m
        return self.to_local([(nav.lat_deg, nav.lon_deg)])[0]

    def _energy_wh(self) -> float:
        if self.s.battery is not None:
            return self.s.battery.energy_wh
        if self.p.assumed_energy_wh is not None:
            return self.p.assumed_energy_wh
        return self.description.battery.capacity_wh

    def survey_budget_wh(self) -> float:
        """The battery's energy less the reserve (a fraction of its capacity), Wh.

        Before the first reading, the capacity is the boat file's."""
        cap = (self.s.battery.capacity_wh if self.s.battery is not None
               else self.description.battery.capacity_wh)
        return budget_wh(self._energy_wh(), self.p.reserve_fraction, cap)

    def _status(self, t: float, detail: str = ""):
        # Kept as the status in force: a new instance re-sends it (in_force).
        self.s.status = MissionStatus(boat=self.boat, t=t, stage=self.s.stage,
                                      state=self.s.state, detail=detail,
                                      rois_done=list(self.s.roi_done))
        return ("status", self.s.status)

    # ------------------------------------------------------------- inputs
    @property
    def started(self) -> bool:
        return self.s.stage > 0

    def start(self, t: float, region=None, direction_deg: Optional[float] = None
              ) -> list[tuple[str, Any]]:
        """Plan and send stage 1 (does nothing once started).

        ``region`` (local metres; default the survey area) and
        ``direction_deg`` (default ``params.direction_deg``) are a fleet
        planner's: this boat's strip and the fleet's lane direction.
        """
        if self.started:
            return []
        if self.p.mode == "lawnmower":
            return self._start_lawnmower(t)
        here = self.position_m()
        model = self.energy_model()

        def energy_of(wps_m):
            return cumulative_energy_wh(wps_m, model)[-1]

        reason = ""
        if self.p.turning_points:  # the user's own route, flown as given
            plan = plan_turning_points(self.to_local(self.p.turning_points), self.water)
            energy = float(energy_of(plan.waypoints_m))
        else:
            allowed = self.p.stage1_budget_fraction * self.survey_budget_wh()
            plan, energy, spacing = plan_coverage_within(
                self.region if region is None else region, self.water, self.p.spacing_m,
                energy_of, allowed,
                self.p.direction_deg if direction_deg is None else direction_deg,
                start_m=self.water.nearest_safe(here))
            if spacing != self.p.spacing_m:
                reason = (f"lanes {spacing:.0f} m apart, not {self.p.spacing_m:g} m, to fit "
                          f"{allowed:.1f} Wh ({self.p.stage1_budget_fraction:g} of the budget)")
                if energy > allowed:
                    reason += "; still over it"
        wps = self._waypoints(plan.waypoints_m)
        rid = self._new_route_id()
        route = Route(boat=self.boat, t=t, route_id=rid, stage=1, waypoints=wps,
                      speed_mps=self.p.speed_mps, end="hold")
        self.s.stage1 = StagePlan(boat=self.boat, t=t, stage=1, route_id=rid, waypoints=wps,
                                  length_m=plan.length_m, energy_wh=energy, reason=reason)
        self.s.stage1_route_id = rid
        self.s.route = route
        self.s.stage, self.s.state = 1, "survey"
        detail = f"{plan.n_lanes} lanes, {plan.length_m:.0f} m, {energy:.1f} Wh"
        return [("stage1", self.s.stage1), ("route", route),
                self._status(t, f"{detail}; {reason}" if reason else detail)]

    def on_command(self, cmd: MissionCommand) -> list[tuple[str, Any]]:
        if cmd.action == "start":
            return self.start(cmd.t)
        return []

    def on_battery(self, b: Battery) -> list[tuple[str, Any]]:
        if not (np.isfinite(b.energy_wh) and b.energy_wh >= 0):
            raise ValueError(f"battery energy {b.energy_wh} Wh is not a valid reading")
        self.s.battery = b
        if self.s.state not in ("fine_survey", "returning") or not self.s.plan_cum_wh:
            return []
        leg = self.s.nav.leg_index if (self.s.nav is not None
                                       and self.s.nav.route_id == self.s.stage2_route_id) else 0
        leg = min(max(leg, 0), len(self.s.plan_cum_wh) - 1)
        expected = self.s.plan_energy_wh - self.s.plan_cum_wh[leg]
        if b.energy_wh < expected - self.p.replan_drop_fraction * self.s.plan_energy_wh:
            self.mark_rois_done(leg)
            self.s.replans += 1
            return self._plan_stage2(b.t, f"replan {self.s.replans}: battery {b.energy_wh:.1f} "
                                          f"Wh, plan expected {expected:.1f} Wh")
        return []

    def on_nav(self, nav: NavState) -> list[tuple[str, Any]]:
        self.s.nav = nav
        out: list[tuple[str, Any]] = []
        # The pilot docked on its own return (a low battery, a lost link):
        # no route of ours will be flown any more, so the mission is over.
        home = nav.mode == "docked" and nav.route_id == -1
        if self.p.mode == "lawnmower":
            return self._lawnmower_nav(nav, home)
        if self.s.state in ("fine_survey", "returning") and home and not nav.route_done:
            self.s.stage, self.s.state = 4, "done"
            out.append(self._status(nav.t, f"docked by the pilot before the end of the route; "
                                           f"visited ROIs {self.s.roi_done}"))
        elif self.s.state == "survey" and nav.route_id == self.s.stage1_route_id and nav.route_done:
            self.s.state = "survey_done"
            out.append(self._status(nav.t))
        elif self.s.state in ("fine_survey", "returning") and nav.route_id == self.s.stage2_route_id:
            self.mark_rois_done(nav.leg_index)
            if nav.route_done or nav.mode == "docked":
                self.s.stage, self.s.state = 4, "done"
                out.append(self._status(nav.t, f"visited ROIs {self.s.roi_done}"))
            elif self.s.state == "fine_survey" and all(
                    rid in self.s.roi_done for rid, _ in self.s.roi_end_leg):
                # Every planned ROI is behind the boat: it is on its way home.
                self.s.stage, self.s.state = 3, "returning"
                out.append(self._status(nav.t, f"visited ROIs {self.s.roi_done}"))
        return out

    def on_sites(self, sp: SitePredictions) -> list[tuple[str, Any]]:
        if (sp.stage != 1 or self.s.roi_set is not None or not self.started
                or self.p.mode == "lawnmower"):
            return []
        n = len(sp.lat_deg)
        if len(sp.lon_deg) != n or len(sp.p_fish) != n:
            raise ValueError(f"SitePredictions arrays differ in length: {n}, "
                             f"{len(sp.lon_deg)}, {len(sp.p_fish)}")
        sites = self.to_local(np.column_stack([sp.lat_deg, sp.lon_deg])) if n else np.zeros((0, 2))
        rois = extract_rois(sites, np.asarray(sp.p_fish, float), self.p.threshold,
                            self.p.k or None, self.water, seed=self.seed,
                            value_mode=self.p.value_mode, min_radius_m=self.p.min_roi_radius_m)
        msgs = []
        for r in rois:
            lat, lon = self.frame.to_geodetic(r.centre_m[0], r.centre_m[1])
            msgs.append(Roi(roi_id=r.roi_id, lat_deg=float(lat), lon_deg=float(lon),
                            radius_m=r.radius_m, value=r.value, n_sites=r.n_sites))
        self.s.roi_set = RoiSet(boat=self.boat, t=sp.t, rois=msgs, threshold=self.p.threshold,
                                k=len(rois), sites_t=sp.t)
        return [("rois", self.s.roi_set), *self._plan_stage2(sp.t, f"{len(rois)} ROIs")]

    # -------------------------------------------------- a fleet's orders
    def extend_stage1(self, t: float, extra_m: np.ndarray, detail: str) -> list[tuple[str, Any]]:
        """Add lanes to stage 1 (a lost boat's): a new route of what is left plus ``extra_m``.

        ``extra_m`` (local metres, safe-water path) starts with the transit
        from the end of the current route, or from where the boat is when it
        already ended stage 1.
        """
        if self.s.state not in ("survey", "survey_done") or len(extra_m) == 0:
            return []
        nav = self.s.nav
        old = self.s.route
        rest = np.zeros((0, 2))
        if self.s.state == "survey" and old is not None:
            leg = nav.leg_index if nav is not None and nav.route_id == old.route_id else 0
            pts = np.array([[w.lat_deg, w.lon_deg] for w in old.waypoints[max(leg, 0):]])
            rest = self.to_local(pts) if len(pts) else rest
        extra = np.asarray(extra_m, float).reshape(-1, 2)
        if len(rest) and np.hypot(*(extra[0] - rest[-1])) < 1e-6:
            extra = extra[1:]  # the transit starts where the route ends
        wps_m = np.vstack([rest, extra])
        wps = self._waypoints(wps_m)
        rid = self._new_route_id()
        route = Route(boat=self.boat, t=t, route_id=rid, stage=1, waypoints=wps,
                      speed_mps=self.p.speed_mps, end="hold")
        length = float(np.hypot(*np.diff(wps_m, axis=0).T).sum())
        energy = float(cumulative_energy_wh(wps_m, self.energy_model())[-1])
        self.s.stage1 = StagePlan(boat=self.boat, t=t, stage=1, route_id=rid, waypoints=wps,
                                  length_m=length, energy_wh=energy)
        self.s.stage1_route_id = rid
        self.s.route = route
        self.s.stage, self.s.state = 1, "survey"
        return [("stage1", self.s.stage1), ("route", route),
                self._status(t, f"{detail}: {length:.0f} m, {energy:.1f} Wh")]

    def plan_share(self, t: float, rois: list[Roi], detail: str) -> list[tuple[str, Any]]:
        """Plan (or re-plan) stage 2 over the ROIs a fleet planner gave this boat.

        ROIs this boat already surveyed stay done; the route starts where
        the boat is, with the energy it has left.
        """
        self.s.roi_set = RoiSet(boat=self.boat, t=t, rois=list(rois), threshold=self.p.threshold,
                                k=len(rois))
        if self.s.state in ("fine_survey", "returning") and self.s.nav is not None \
                and self.s.nav.route_id == self.s.stage2_route_id:
            self.mark_rois_done(self.s.nav.leg_index)
        if self.s.stage2 is not None:
            self.s.replans += 1
        return self._plan_stage2(t, detail)

    def mark_lost(self, t: float, detail: str) -> list[tuple[str, Any]]:
        """This boat no longer reports: its mission ends here (stage 4, "lost")."""
        if self.s.state == "lost":
            return []
        self.s.stage, self.s.state = 4, "lost"
        return [self._status(t, detail)]

    # ------------------------------------------------------- the baseline
    def _start_lawnmower(self, t: float) -> list[tuple[str, Any]]:
        if self.s.battery is None:
            # The budget must be the real battery's, as stage 2's is: wait for it.
            return []
        energy = self._energy_wh()
        budget = self.survey_budget_wh()
        plan = plan_lawnmower(self.region, self.water, self.position_m(), self.dock_m,
                              self.p.lawnmower_spacing_m, self.energy_model(), budget,
                              self.p.direction_deg)
        wps = self._waypoints(plan.waypoints_m)
        rid = self._new_route_id()
        route = Route(boat=self.boat, t=t, route_id=rid, stage=1, waypoints=wps,
                      speed_mps=self.p.speed_mps, end="dock")
        self.s.stage1 = StagePlan(boat=self.boat, t=t, stage=1, route_id=rid, waypoints=wps,
                                  length_m=plan.length_m, energy_wh=plan.energy_wh)
        self.s.stage1_route_id = rid
        self.s.route = route
        self.s.plan_energy_wh = energy
        self.s.stage, self.s.state = 1, "survey"
        note = (f"lawnmower at {self.p.lawnmower_spacing_m:g} m: {plan.length_m:.0f} m, "
                f"{plan.energy_wh:.1f} of {budget:.1f} Wh, "
                f"{100.0 * plan.covered_fraction:.0f} % of the zig-zag")
        if not plan.fits:
            note += "; even the way home exceeds the budget"
        return [("stage1", self.s.stage1), ("route", route), self._status(t, note)]

    def _lawnmower_nav(self, nav: NavState, home: bool) -> list[tuple[str, Any]]:
        if not (self.s.state == "survey" and (home or (
                nav.route_id == self.s.stage1_route_id
                and (nav.route_done or nav.mode == "docked")))):
            return []
        # survey_done makes the habitat model fit on every sample; the empty
        # RoiSet then lets it finish its "final" evaluation at stage 4.
        self.s.state = "survey_done"
        out = [self._status(nav.t)]
        self.s.roi_set = RoiSet(boat=self.boat, t=nav.t, rois=[], threshold=self.p.threshold, k=0)
        out.append(("rois", self.s.roi_set))
        self.s.stage, self.s.state = 4, "done"
        out.append(self._status(nav.t, "lawnmower route ended at the dock"))
        return out

    # ------------------------------------------------------------ stage 2
    def energy_model(self) -> EnergyModel:
        """The planning energy model of this boat's parameters (hotel load: the boat's, unless set)."""
        m = self.p.energy
        hotel_w = m.hotel_w if m.hotel_w is not None else self.description.power.hotel_load_w
        return EnergyModel(speed_mps=self.p.speed_mps, wh_per_m=m.wh_per_m,
                           wh_per_turn_deg=m.wh_per_turn_deg, hotel_w=hotel_w)

    def _rois_m(self) -> list[RegionOfInterest]:
        out = []
        for r in self.s.roi_set.rois if self.s.roi_set else []:
            if r.roi_id in self.s.roi_done:
                continue
            c = self.to_local([(r.lat_deg, r.lon_deg)])[0]
            out.append(RegionOfInterest(r.roi_id, c, r.radius_m, r.value, r.n_sites))
        return out

    def mark_rois_done(self, leg_index: int) -> None:
        """Count as surveyed every ROI whose last leg is before ``leg_index``."""
        for roi_id, end in self.s.roi_end_leg:
            if leg_index > end and roi_id not in self.s.roi_done:
                self.s.roi_done.append(roi_id)

    def _plan_stage2(self, t: float, detail: str) -> list[tuple[str, Any]]:
        model = self.energy_model()
        energy = self._energy_wh()
        budget = self.survey_budget_wh()
        rois = self._rois_m()
        plan = plan_fine_survey(self.position_m(), self.dock_m, rois, self.water, model, budget,
                                n_strips=self.p.strips, seed=self.seed,
                                max_passes=self.p.max_passes)
        wps_m = plan.waypoints_m
        if np.hypot(*(wps_m[-1] - self.dock_m)) > 1e-6:
            # The dock sits inside the margin: the last leg is the approach.
            wps_m = np.vstack([wps_m, self.dock_m])
        wps = self._waypoints(wps_m)
        rid = self._new_route_id()
        route = Route(boat=self.boat, t=t, route_id=rid, stage=2, waypoints=wps,
                      speed_mps=self.p.speed_mps, end="dock")
        by_id = {r.roi_id: r for r in self.s.roi_set.rois}
        self.s.stage2 = StagePlan(boat=self.boat, t=t, stage=2, route_id=rid, waypoints=wps,
                                  length_m=plan.length_m, energy_wh=plan.energy_wh,
                                  rois=[by_id[i] for i in plan.visited],
                                  dropped_rois=plan.dropped, reason=detail,
                                  done_rois=list(self.s.roi_done),
                                  dropped_why=[(plan.dropped_why or {}).get(i, "")
                                               for i in plan.dropped])
        self.s.stage2_route_id = rid
        self.s.route = route
        self.s.plan_energy_wh = energy
        self.s.plan_cum_wh = cumulative_energy_wh(wps_m, model).tolist()
        self.s.roi_end_leg = _roi_end_legs(wps_m, plan.visited, self._rois_m())
        self.s.stage, self.s.state = 2, "fine_survey"
        note = (f"{detail}; visiting {plan.visited}, dropped {plan.dropped}, "
                f"{plan.energy_wh:.1f} of {budget:.1f} Wh")
        if plan.passes and max(plan.passes.values()) > 1:
            note += f"; passes {[plan.passes[i] for i in plan.visited]}"
        if not plan.fits:
            note += "; even the way home exceeds the budget"
        return [("stage2", self.s.stage2), ("route", route), self._status(t, note)]

    def _new_route_id(self) -> int:
        """The next route id of this instance: >= ``next_route_id``, in this instance's residue.

        Each placement of the planner draws ids from its own residue class
        (rank r of n: ids r+1, r+1+n, ...), so two instances that both plan
        while they cannot hear each other (a cut link, or the moment it comes
        back) never send two different routes under one id; the pilot follows
        the higher id.
        """
        n = self.n_instances
        rid = self.s.next_route_id + (self.rank - (self.s.next_route_id - 1)) % n
        self.s.next_route_id = rid + 1
        return rid

    # ------------------------------------------------------- publication
    def published_at(self, out: list[tuple[str, Any]], t_s: float) -> list[tuple[str, Any]]:
        """``out`` stamped with its publication time ``t_s`` (mission s).

        A handler stamps what it makes with its input's time; the plan can be
        published later (a plan charged to mission time, a fit's predictions
        that came late), and a message's ``t`` is when it was sent. The
        state's copies are stamped too, so that :meth:`in_force` re-sends
        exactly what was published.
        """
        return stamp_published(out, t_s, [(self.s, HELD_MESSAGES)])

    def in_force(self) -> list[tuple[str, Any]]:
        """The plans, route and status last published, as they were (for a new instance to re-send)."""
        s = self.s
        out = [("stage1", s.stage1), ("stage2", s.stage2), ("rois", s.roi_set),
               ("route", s.route), ("status", s.status)]
        return [(name, msg) for name, msg in out if msg is not None]


#: The PlannerState fields that hold a published message (:meth:`Mission.in_force`).
HELD_MESSAGES = ("stage1", "stage2", "roi_set", "route", "status")


def stamp_published(out: list[tuple[str, Any]], t_s: float,
                    holders: list[tuple[Any, tuple[str, ...]]]) -> list[tuple[str, Any]]:
    """Messages of ``out`` older than ``t_s`` (mission s) re-stamped ``t_s``; each
    holder's fields (``(state, field names)``) that held one now hold its new copy."""
    stamped = []
    for name, msg in out:
        if msg.t < t_s:
            new = msgspec.structs.replace(msg, t=t_s)
            for state, fields in holders:
                for field in fields:
                    if getattr(state, field) is msg:
                        setattr(state, field, new)
            msg = new
        stamped.append((name, msg))
    return stamped


def _roi_end_legs(wps_m: np.ndarray, visited: list[int], rois: list[RegionOfInterest]):
    """For each visited ROI, the index of the last waypoint inside its disc."""
    by_id = {r.roi_id: r for r in rois}
    out = []
    lo = 0
    for rid in visited:
        r = by_id[rid]
        inside = np.hypot(*(wps_m - r.centre_m).T) <= r.radius_m + 1e-6
        first = np.flatnonzero(inside[lo:])
        if len(first):
            end = lo + int(first[0])
            while end + 1 < len(inside) and inside[end + 1]:
                end += 1
            out.append((rid, end))
            lo = end
    return out
