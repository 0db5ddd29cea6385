"""The fleet's coarse-to-fine mission as a pure state machine (no runtime, no Zenoh).

One :class:`FleetMission` plans for several boats. Each boat keeps its own
single-boat :class:`~operators.planner.mission.Mission` (its routes, ids,
progress, battery replans); the fleet decides what each one is given:

- **Stage 1**: the survey area is cut into one equal-area strip per boat,
  lanes all in one direction (:func:`.fleet.assign_strips`); each boat
  zig-zags its strip. Each boat's habitat model fits on its own samples
  when its stage 1 ends and sends its site predictions.
- **Stage 2**, once every boat still in the mission has ended stage 1 and
  sent its sites (or ``sites_wait_s`` after the last one ended it: a
  habitat model that saw no fish cannot fit and sends none): ROIs are extracted from all boats' sites together and
  shared by a prize-collecting VRP (:func:`.fleet.assign_rois`); each boat
  then plans its own fine survey of its share (ordering, strips, energy).
  Every boat (lost ones too: their habitat models still evaluate) gets the
  whole ROI set on ``plan/rois``.
- **A lost boat** (no NavState for ``lost_after_s`` of mission time, not
  counting time this planner itself stalled): in
  stage 1 its unfinished lanes are cut into pieces appended to the other
  surveying boats' routes (:func:`.fleet.share_lanes`); in stage 2 every
  ROI not yet surveyed by anyone is shared again between the boats still
  surveying, from where they are, with the energy they have left. Its
  status becomes stage 4 "lost" (after a "survey_done" in stage 1, so its
  habitat model fits on what it sampled). A boat once lost stays lost: if
  it reports again, its own pilot takes it home on the route it has.

Outputs are ``(output name, message)`` pairs: the per-boat names of the
single-boat planner (``stage1``, ``stage2``, ``rois``, ``route``,
``status``; the message's ``boat`` says whose) and ``plan`` (the
:class:`~oboat.messages.FleetPlan`, boat ``fleet``).
"""

from __future__ import annotations

from typing import Any, Optional

import msgspec
import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from oboat.keys import FLEET, check_id
from oboat.messages import (Battery, BoatShare, FleetPlan, MissionCommand, MissionStatus,
                            NavState, Roi, RoiSet, SitePredictions, Waypoint)
from operators.domain.area import Area
from operators.domain.boat import Boat

from .fleet import BoatTask, assign_rois, assign_strips, share_lanes
from .mission import HELD_MESSAGES, Mission, PlannerParams, PlannerState, stamp_published
from .roi import RegionOfInterest, extract_rois


class FleetParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Fleet planner parameters (the dataflow's ``with:``).

    ``planner`` holds everything the single-boat planner takes (the part of
    the mission's water to survey, spacing, k, threshold, strips, energy, reserve, autostart); it applies
    to every boat.
    """

    boats: list[str]
    planner: PlannerParams = PlannerParams()
    lost_after_s: float = 60.0  # mission s without a NavState before a boat is lost
    sites_wait_s: float = 120.0  # mission s to wait for sites once every boat ended stage 1
    vrp_time_limit_s: float = 1.0

    def __post_init__(self):
        if not self.boats:
            raise ValueError("boats: give at least one boat id")
        for b in self.boats:
            check_id(b, "boat id")
        if len(set(self.boats)) != len(self.boats):
            raise ValueError(f"boats must be distinct, got {self.boats}")
        if FLEET in self.boats:
            raise ValueError(f"boats: {FLEET!r} is reserved for fleet-wide keys")
        if not self.lost_after_s > 0:
            raise ValueError(f"lost_after_s must be > 0, got {self.lost_after_s}")
        if not self.sites_wait_s >= 0:
            raise ValueError(f"sites_wait_s must be >= 0, got {self.sites_wait_s}")
        if not self.vrp_time_limit_s > 0:
            raise ValueError(f"vrp_time_limit_s must be > 0, got {self.vrp_time_limit_s}")
        if self.planner.mode != "coarse_to_fine":
            raise ValueError("the fleet planner flies the coarse-to-fine mission only "
                             f"(planner.mode {self.planner.mode!r})")
        if self.planner.turning_points:
            raise ValueError("planner.turning_points: a fleet divides a survey area, "
                             "not one user route")


class FleetState(msgspec.Struct, kw_only=True):
    """Everything a standby fleet planner needs to take over."""

    stage: int = 0
    boats: dict[str, PlannerState] = {}
    strips_wkt: dict[str, str] = {}  # each boat's stage-1 strip, local metres
    last_nav_t: dict[str, float] = {}  # per boat, less any time this planner stalled
    last_check_t: float = -1.0
    lost: dict[str, float] = {}  # boat -> mission time it was declared lost
    sites: dict[str, SitePredictions] = {}
    stage1_end_t: float = -1.0  # when every boat still in the mission had ended stage 1
    rois: Optional[RoiSet] = None  # the fleet's ROI set (boat "fleet")
    owner: dict[int, str] = {}  # roi id -> the boat that has it
    unassigned: list[int] = []  # ROIs no boat could afford
    plan: Optional[FleetPlan] = None  # the last one published


class FleetMission:
    """The fleet planner's logic.

    Parameters
    ----------
    params : FleetParams
    area : operators.domain.area.Area
        The mission's water (``mission.area``), shared by every boat.
    seed : int
        The mission seed.
    rank, n_instances : int
        This instance's place among the fleet planner's placements (route ids).
    """

    def __init__(self, params: FleetParams, area: Area, seed: int = 0, rank: int = 0,
                 n_instances: int = 1, description: Optional[Boat] = None):
        self.p = params
        self.seed = int(seed)
        # One boat description for the fleet (mission.boat): the boats are alike.
        self.missions = {b: Mission(params.planner, b, area, seed, rank, n_instances,
                                    description)
                         for b in params.boats}
        first = self.missions[params.boats[0]]
        # Every boat's mission has the same area: one frame, one water map.
        self.frame, self.water, self.region = first.frame, first.water, first.region
        self.to_local = first.to_local
        self.s = FleetState(boats={b: m.s for b, m in self.missions.items()})

    # ------------------------------------------------------------- state
    def restore(self, state: FleetState) -> None:
        missing = set(self.p.boats) - set(state.boats)
        if missing:
            raise ValueError(f"fleet state has no plan for boats {sorted(missing)}")
        self.s = state
        for b, m in self.missions.items():
            m.s = state.boats[b]

    @property
    def autostart_s(self) -> Optional[float]:
        return self.p.planner.autostart_s

    @staticmethod
    def progress(state: FleetState) -> tuple:
        """How far a state got: (route ids issued over all boats, stage)."""
        return sum(s.next_route_id for s in state.boats.values()), state.stage

    # ------------------------------------------------------------ inputs
    @property
    def started(self) -> bool:
        return self.s.stage > 0

    def start(self, t: float) -> list[tuple[str, Any]]:
        """Cut the area into strips and send every boat its stage 1 (once)."""
        if self.started:
            return []
        pp = self.p.planner
        boats = self.p.boats
        here = np.array([self.missions[b].position_m() for b in boats])
        direction, strips = assign_strips(self.region, self.water, here, pp.spacing_m,
                                          pp.direction_deg)
        out: list[tuple[str, Any]] = []
        for b, strip in zip(boats, strips):
            self.s.strips_wkt[b] = strip.wkt
            out += self.missions[b].start(t, region=strip, direction_deg=direction)
        self.s.stage = 1
        out.append(self._plan(t, f"stage 1: {len(boats)} strips at {direction:.0f} deg"))
        return out

    def on_command(self, cmd: MissionCommand) -> list[tuple[str, Any]]:
        return self.start(cmd.t) if cmd.action == "start" else []

    def on_nav(self, nav: NavState) -> list[tuple[str, Any]]:
        m = self.missions.get(nav.boat)
        if m is None or nav.boat in self.s.lost:
            return []
        self.s.last_nav_t[nav.boat] = max(nav.t, self.s.last_nav_t.get(nav.boat, nav.t))
        out = m.on_nav(nav)
        return out + self._maybe_stage2(nav.t) + self._maybe_done(nav.t)

    def on_battery(self, b: Battery) -> list[tuple[str, Any]]:
        m = self.missions.get(b.boat)
        if m is None or b.boat in self.s.lost:
            return []
        return m.on_battery(b)

    def on_sites(self, sp: SitePredictions) -> list[tuple[str, Any]]:
        if sp.stage != 1 or sp.boat not in self.missions or not self.started:
            return []
        n = len(sp.lat_deg)
        if len(sp.lon_deg) != n or len(sp.p_fish) != n:
            raise ValueError(f"SitePredictions of {sp.boat} differ in length: {n}, "
                             f"{len(sp.lon_deg)}, {len(sp.p_fish)}")
        old = self.s.sites.get(sp.boat)
        if old is None or sp.t >= old.t:
            self.s.sites[sp.boat] = sp
        # Stamped now, not at the fit's time: a fit that took long would date
        # the stage-2 plan before the losses it already accounts for.
        return self._maybe_stage2(max(sp.t, self.s.last_check_t))

    def check_lost(self, t: float, period_s: float = 1.0) -> list[tuple[str, Any]]:
        """Declare lost every boat in the mission silent for ``lost_after_s``.

        Called every ``period_s`` of mission time. When a call comes late
        (this planner was busy planning, or starved of CPU), the boats'
        NavStates of that time are still queued behind it: the delay is not
        counted as their silence.
        """
        if not self.started:
            return []
        late = t - self.s.last_check_t - period_s if self.s.last_check_t >= 0 else 0.0
        self.s.last_check_t = t
        if late > 0:
            for b in self.s.last_nav_t:
                self.s.last_nav_t[b] += late
        out: list[tuple[str, Any]] = []
        for b in self.p.boats:
            if b in self.s.lost or self.missions[b].s.state == "done":
                continue
            # A boat not heard yet is timed from the first look: the
            # planner's clock may jump ahead at start (its first tick).
            last = self.s.last_nav_t.setdefault(b, t)
            if t - last > self.p.lost_after_s:
                out += self._lose(b, t, f"no NavState for {t - last:.0f} s")
        return out + self._maybe_stage2(t) + self._maybe_done(t)

    # ---------------------------------------------------------- losing a boat
    def _active(self, states: tuple[str, ...]) -> list[str]:
        return [b for b in self.p.boats
                if b not in self.s.lost and self.missions[b].s.state in states]

    def _lose(self, b: str, t: float, why: str) -> list[tuple[str, Any]]:
        m = self.missions[b]
        self.s.lost[b] = t
        out: list[tuple[str, Any]] = []
        detail = f"boat {b} lost at {t:.0f} s ({why})"
        if m.s.state == "survey":
            out += self._share_lanes_of(b, t)
            # Its habitat model fits on what it sampled; the sites count if
            # they come before stage 2 is planned.
            out.append(("status", MissionStatus(boat=b, t=t, stage=1, state="survey_done",
                                                detail="lost: stage 1 ends here")))
        elif m.s.state in ("fine_survey", "returning"):
            if m.s.nav is not None and m.s.nav.route_id == m.s.stage2_route_id:
                m.mark_rois_done(m.s.nav.leg_index)
            out += self._reshare_rois(t, f"re-shared after {b} was lost")
        out += m.mark_lost(t, detail)
        out.append(self._plan(t, detail))
        return out

    def _share_lanes_of(self, lost: str, t: float) -> list[tuple[str, Any]]:
        m = self.missions[lost]
        route = m.s.route
        if route is None:
            return []
        leg = m.s.nav.leg_index if (m.s.nav is not None
                                    and m.s.nav.route_id == route.route_id) else 0
        pts = [(w.lat_deg, w.lon_deg) for w in route.waypoints[max(leg, 0):]]
        takers = self._active(("survey", "survey_done"))
        if len(pts) < 2 or not takers:
            return []
        rest = self.to_local(pts)
        ends = []
        for b in takers:
            mb = self.missions[b]
            if mb.s.state == "survey" and mb.s.route is not None:
                last = mb.s.route.waypoints[-1]
                ends.append(self.to_local([(last.lat_deg, last.lon_deg)])[0])
            else:
                ends.append(self.water.nearest_safe(mb.position_m()))
        out: list[tuple[str, Any]] = []
        for b, extra in zip(takers, share_lanes(rest, np.array(ends), self.water)):
            if len(extra):
                out += self.missions[b].extend_stage1(t, extra, f"lanes of lost boat {lost}")
        return out

    def _tasks(self, boats: list[str]) -> list[BoatTask]:
        tasks = []
        for b in boats:
            m = self.missions[b]
            tasks.append(BoatTask(b, m.position_m(), m.dock_m,
                                  m.survey_budget_wh()))
        return tasks

    def _regions(self, ids: list[int]) -> list[RegionOfInterest]:
        by_id = {r.roi_id: r for r in self.s.rois.rois}
        out = []
        for i in ids:
            r = by_id[i]
            c = self.to_local([(r.lat_deg, r.lon_deg)])[0]
            out.append(RegionOfInterest(r.roi_id, c, r.radius_m, r.value, r.n_sites))
        return out

    def _share(self, t: float, boats: list[str], ids: list[int], detail: str
               ) -> list[tuple[str, Any]]:
        """Share ROIs ``ids`` between ``boats`` (VRP) and have each plan its part."""
        pp = self.p.planner
        model = self.missions[boats[0]].energy_model()
        plans = assign_rois(self._tasks(boats), self._regions(ids), self.water, model,
                            n_strips=pp.strips, time_limit_s=self.p.vrp_time_limit_s,
                            seed=self.seed)
        by_id = {r.roi_id: r for r in self.s.rois.rois}
        out: list[tuple[str, Any]] = []
        taken: set[int] = set()
        for b in boats:
            mine = list(plans[b].visited)
            taken.update(mine)
            for i in mine:
                self.s.owner[i] = b
            out += self.missions[b].plan_share(t, [by_id[i] for i in mine], detail)
        self.s.unassigned = sorted(set(self.s.unassigned) | (set(ids) - taken))
        for i in set(ids) - taken:
            self.s.owner.pop(i, None)
        return out

    def _reshare_rois(self, t: float, detail: str) -> list[tuple[str, Any]]:
        boats = self._active(("fine_survey", "returning"))
        if not boats or self.s.rois is None:
            return []
        done = {i for m in self.missions.values() for i in m.s.roi_done}
        # The boats' unfinished shares and the lost boat's; not what no boat could afford.
        ids = sorted(i for i, owner in self.s.owner.items() if i not in done)
        return self._share(t, boats, ids, detail) if ids else []

    # ------------------------------------------------------------ stage 2
    def _maybe_stage2(self, t: float) -> list[tuple[str, Any]]:
        if self.s.stage != 1 or self.s.rois is not None:
            return []
        live = [b for b in self.p.boats if b not in self.s.lost]
        if not live or any(self.missions[b].s.state != "survey_done" for b in live):
            self.s.stage1_end_t = -1.0  # (a boat given a lost boat's lanes is surveying again)
            return []
        if self.s.stage1_end_t < 0:
            self.s.stage1_end_t = t
        # A habitat model that cannot fit (a strip without fish) sends no sites:
        # plan without them after sites_wait_s.
        waiting = [b for b in live if b not in self.s.sites]
        if waiting and t - self.s.stage1_end_t < self.p.sites_wait_s:
            return []
        sites = [sp for sp in (self.s.sites.get(b) for b in self.p.boats) if sp is not None]
        ll = np.array([(a, o) for sp in sites for a, o in zip(sp.lat_deg, sp.lon_deg)],
                      float).reshape(-1, 2)
        p_fish = np.array([p for sp in sites for p in sp.p_fish], float)
        pp = self.p.planner
        pts = self.to_local(ll) if len(ll) else np.zeros((0, 2))
        found = extract_rois(pts, p_fish, pp.threshold, pp.k or None, self.water, seed=self.seed,
                             value_mode=pp.value_mode, min_radius_m=pp.min_roi_radius_m)
        rois = []
        for r in found:
            lat, lon = self.frame.to_geodetic(r.centre_m[0], r.centre_m[1])
            rois.append(Roi(roi_id=r.roi_id, lat_deg=float(lat), lon_deg=float(lon),
                            radius_m=r.radius_m, value=r.value, n_sites=r.n_sites))
        self.s.rois = RoiSet(boat=FLEET, t=t, rois=rois, threshold=pp.threshold, k=len(rois))
        self.s.stage = 2
        out: list[tuple[str, Any]] = [("rois", self._rois_for(b)) for b in self.p.boats]
        detail = f"{len(rois)} ROIs from {len(ll)} sites of {len(sites)} boats"
        if waiting:
            detail += f" (no sites from {', '.join(waiting)} after {self.p.sites_wait_s:.0f} s)"
        if rois:
            out += self._share(t, live, [r.roi_id for r in rois], detail)
        else:
            for b in live:
                out += self.missions[b].plan_share(t, [], detail)
        out.append(self._plan(t, f"stage 2: {detail}"))
        return out

    def _rois_for(self, boat: str) -> RoiSet:
        return msgspec.structs.replace(self.s.rois, boat=boat)

    def _maybe_done(self, t: float) -> list[tuple[str, Any]]:
        if self.s.stage != 2:
            return []
        if all(b in self.s.lost or self.missions[b].s.state == "done" for b in self.p.boats):
            self.s.stage = 4
            return [self._plan(t, "every boat is done or lost")]
        return []

    # -------------------------------------------------------- publication
    def _plan(self, t: float, detail: str) -> tuple[str, FleetPlan]:
        shares = []
        for b in self.p.boats:
            rings = []
            wkt = self.s.strips_wkt.get(b)
            if wkt:
                geom: BaseGeometry = shapely.from_wkt(wkt)
                for poly in getattr(geom, "geoms", [geom]):
                    if isinstance(poly, Polygon) and not poly.is_empty:
                        xy = np.asarray(poly.exterior.coords)
                        lat, lon = self.frame.to_geodetic(xy[:, 0], xy[:, 1])
                        rings.append([Waypoint(float(a), float(o)) for a, o in zip(lat, lon)])
            shares.append(BoatShare(boat=b, strip=rings,
                                    roi_ids=sorted(i for i, o in self.s.owner.items() if o == b),
                                    lost=b in self.s.lost, lost_t=self.s.lost.get(b, -1.0)))
        plan = FleetPlan(boat=FLEET, t=t, stage=self.s.stage, shares=shares,
                         rois=list(self.s.rois.rois) if self.s.rois else [],
                         unassigned_rois=list(self.s.unassigned), detail=detail)
        self.s.plan = plan
        return ("plan", plan)

    def published_at(self, out: list[tuple[str, Any]], t_s: float) -> list[tuple[str, Any]]:
        """``out`` stamped with its publication time, as :meth:`Mission.published_at`."""
        if self.s.rois is not None and any(name == "rois" and msg.t < t_s for name, msg in out):
            # Each boat is sent its copy of the fleet's set: in_force derives it anew.
            self.s.rois = msgspec.structs.replace(self.s.rois, t=t_s)
        holders = [(m.s, HELD_MESSAGES) for m in self.missions.values()] + [(self.s, ("plan",))]
        return stamp_published(out, t_s, holders)

    def in_force(self) -> list[tuple[str, Any]]:
        """Every boat's plans, route and status, and the fleet plan, as last published."""
        out: list[tuple[str, Any]] = []
        for b, m in self.missions.items():
            for name, msg in m.in_force():
                if name == "rois":  # a boat's own planner holds its share; it was sent the whole set
                    msg = self._rois_for(b) if self.s.rois is not None else None
                if msg is not None:
                    out.append((name, msg))
        if self.s.plan is not None:
            out.append(("plan", self.s.plan))
        return out
