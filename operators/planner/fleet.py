"""Fleets: split the work of a mission between several boats.

- Stage 1: the survey area is cut into N strips of equal area by lines
  parallel to the lanes (so every boat flies whole lanes), strips are given
  to boats by a minimum-distance assignment (Hungarian), and each boat
  covers its strip; transits may cross other strips, never land.
- Stage 2: ROIs are shared by a prize-collecting vehicle routing problem —
  each boat has its own start, dock and energy budget (capacity), a ROI that
  is left out costs its value — solved by OR-Tools routing (path cheapest
  arc, then guided local search for a bounded time). Each boat's share is
  then realised as a real route (strip patterns, Viterbi entries, energy
  check) by :func:`operators.planner.fine.realise_route`.
- A lost boat: its unfinished stage-1 lanes are cut into pieces of equal
  length appended to the survivors' routes; its unvisited ROIs go back into
  the pool and the VRP is solved again for the survivors from where they are,
  with the energy they have left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.optimize import linear_sum_assignment
from shapely import affinity
from shapely.geometry import box
from shapely.geometry.base import BaseGeometry

from .coverage import CoveragePlan, best_direction_deg, plan_coverage
from .energy import EnergyModel
from .fine import FinePlan, realise_route, strip_patterns
from .roi import RegionOfInterest
from .routing import OrToolsRouting
from .water import WaterMap


def split_equal_area(region: BaseGeometry, n: int, direction_deg: float) -> list[BaseGeometry]:
    """Cut ``region`` into ``n`` parts of equal area by lines at ``direction_deg``.

    Parts are ordered across the direction (the first is the one on the
    right-hand side of a boat heading along ``direction_deg``).
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    rot = affinity.rotate(region, -direction_deg, origin=(0.0, 0.0))
    minx, miny, maxx, maxy = rot.bounds
    total = rot.area

    def below(y):
        return shapely.intersection(rot, box(minx - 1, miny - 1, maxx + 1, y)).area

    cuts = [miny - 1.0]
    for k in range(1, n):
        lo, hi = cuts[-1], maxy
        for _ in range(60):  # bisection to well below a millimetre
            mid = (lo + hi) / 2.0
            if below(mid) < total * k / n:
                lo = mid
            else:
                hi = mid
        cuts.append((lo + hi) / 2.0)
    cuts.append(maxy + 1.0)
    parts = []
    for y0, y1 in zip(cuts[:-1], cuts[1:]):
        part = shapely.intersection(rot, box(minx - 1, y0, maxx + 1, y1))
        parts.append(affinity.rotate(part, direction_deg, origin=(0.0, 0.0)))
    return parts


def assign_strips(region: BaseGeometry, water: WaterMap, starts_m, spacing_m: float = 20.0,
                  direction_deg: float | None = None) -> tuple[float, list[BaseGeometry]]:
    """Cut the safe part of ``region`` into one equal-area strip per boat.

    Strips go to boats by the minimum total distance from each boat's start
    to its strip's centroid (Hungarian). Returns the lane direction (deg)
    and the strips in the order of ``starts_m``.
    """
    starts = np.asarray(starts_m, float).reshape(-1, 2)
    n = len(starts)
    target = shapely.intersection(region, water.safe)
    if direction_deg is None:
        direction_deg = best_direction_deg(target, spacing_m)
    parts = split_equal_area(target, n, direction_deg)
    cents = np.array([[p.centroid.x, p.centroid.y] if not p.is_empty else [np.inf, np.inf]
                      for p in parts])
    cost = np.hypot(*(starts[:, None, :] - cents[None, :, :]).transpose(2, 0, 1))
    rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e12))
    out: list[BaseGeometry] = [None] * n  # type: ignore[list-item]
    for b, k in zip(rows, cols):
        out[b] = parts[k]
    return float(direction_deg), out


def plan_fleet_coverage(region: BaseGeometry, water: WaterMap, starts_m, spacing_m: float = 20.0,
                        direction_deg: float | None = None) -> list[CoveragePlan]:
    """Stage-1 routes for ``len(starts_m)`` boats, one equal-area strip each.

    Returns the plans in the order of ``starts_m``.
    """
    starts = np.asarray(starts_m, float).reshape(-1, 2)
    direction, strips = assign_strips(region, water, starts, spacing_m, direction_deg)
    return [plan_coverage(strip, water, spacing_m, direction, start_m=start)
            for strip, start in zip(strips, starts)]


def share_lanes(rest_m: np.ndarray, positions_m, water: WaterMap) -> list[np.ndarray]:
    """Cut unfinished lanes into pieces of about equal length, one per boat at ``positions_m``.

    Pieces are cut at waypoints and given by the minimum total transit
    (Hungarian). Returns, per position, the extra waypoints (a safe-water
    path starting at that position) or an empty (0, 2) array.
    """
    rest = np.asarray(rest_m, float).reshape(-1, 2)
    pos = np.asarray(positions_m, float).reshape(-1, 2)
    extra = [np.zeros((0, 2)) for _ in range(len(pos))]
    if len(rest) < 2 or len(pos) == 0:
        return extra
    seg = np.hypot(*np.diff(rest, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    k = min(len(pos), len(rest) - 1)
    edges = [int(np.searchsorted(cum, cum[-1] * i / k)) for i in range(k + 1)]
    edges[0], edges[-1] = 0, len(rest) - 1
    pieces = [rest[a:b + 1] for a, b in zip(edges[:-1], edges[1:]) if b > a]
    cost = np.array([[water.distance(p0, piece[0]) for piece in pieces] for p0 in pos])
    rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e12))
    for r, c in zip(rows, cols):
        extra[r] = water.route_path(np.vstack([pos[r], pieces[c]]))
    return extra


def reassign_coverage(plans: list[CoveragePlan], lost: int, leg_index: int,
                      positions_m, water: WaterMap) -> list[np.ndarray]:
    """Append a lost boat's unfinished lanes to the other boats' routes.

    Parameters
    ----------
    plans : list of CoveragePlan
        The boats' current stage-1 plans.
    lost : int
        Index of the lost boat.
    leg_index : int
        The lost boat's current leg (waypoints after it are unfinished).
    positions_m : array (n, 2)
        Where each boat's route currently ends (its last waypoint, usually).

    Returns
    -------
    list of (m, 2) arrays: the extra waypoints for each boat (empty for the
    lost one and for boats that get nothing), starting with the transit
    from that boat's position.
    """
    n = len(plans)
    survivors = [b for b in range(n) if b != lost]
    if not survivors:
        raise ValueError("no boat left to take over")
    rest = plans[lost].waypoints_m[max(0, leg_index):]
    pos = np.asarray(positions_m, float)
    extra = [np.zeros((0, 2)) for _ in range(n)]
    for b, e in zip(survivors, share_lanes(rest, pos[survivors], water)):
        extra[b] = e
    return extra


@dataclass(frozen=True)
class BoatTask:
    """A boat available for stage 2: where it is, where it docks, what it may spend (Wh)."""

    boat: str
    start_m: np.ndarray
    dock_m: np.ndarray
    budget_wh: float


def assign_rois(boats: list[BoatTask], rois: list[RegionOfInterest], water: WaterMap,
                model: EnergyModel, n_strips: int = 8, time_limit_s: float = 1.0,
                seed: int = 0, balance: int = 4) -> dict[str, FinePlan]:
    """Share ROIs between boats by prize-collecting VRP (OR-Tools), one FinePlan per boat.

    The objective is first the value of the ROIs left out (each costs its
    value times a weight larger than any route's energy), then the energy
    of all routes plus ``balance`` times the largest one's. Without that
    term one boat takes every ROI it can afford (the least energy overall)
    while the others go home: the fleet would take as long as one boat.
    """
    if not boats:
        raise ValueError("no boats")
    pats = {r.roi_id: strip_patterns(r, water, model, n_strips) for r in rois}
    usable = [r for r in rois if pats[r.roi_id]]
    nb, nr = len(boats), len(usable)
    # Starts and docks may lie in the margin or on the shore (a docked
    # boat): route from the nearest safe water, as realise_route does.
    starts_m = [water.nearest_safe(b.start_m) for b in boats]
    docks_m = [water.nearest_safe(b.dock_m) for b in boats]
    pts = np.vstack([*[r.centre_m[None, :] for r in usable],
                     *[s[None, :] for s in starts_m], *[d[None, :] for d in docks_m]])
    per_m = model.wh_per_m_total
    edge = water.distance_matrix(pts) * per_m
    node = np.zeros(len(pts))
    node[:nr] = [min(p.energy_wh for p in pats[r.roi_id]) for r in usable]
    # Arc i -> j costs the transit plus surveying i (milli-Wh integers).
    arc = np.rint((edge + node[:, None]) * 1000.0)
    arc = np.where(np.isfinite(arc), arc, 1e12).astype(np.int64)
    starts = [nr + b for b in range(nb)]
    ends = [nr + nb + b for b in range(nb)]
    routing = OrToolsRouting(arc.tolist(), starts, ends)
    caps = [max(0, int(b.budget_wh * 1000.0)) for b in boats]
    routing.model.AddDimensionWithVehicleCapacity(routing.transit, 0, caps, True, "energy")
    routing.model.GetDimensionOrDie("energy").SetGlobalSpanCostCoefficient(int(balance))
    weight = (1 + int(balance)) * int(arc[arc < 10 ** 11].sum()) + 1
    for i, r in enumerate(usable):
        penalty = int(max(r.value, 1e-6) * 1e6) * weight // 10 ** 6 + 1
        routing.model.AddDisjunction([routing.manager.NodeToIndex(i)], penalty)
    sol = routing.solve(guided=True, time_limit_s=time_limit_s)
    orders: list[list[RegionOfInterest]] = [[] for _ in boats]
    if sol is not None:
        for b in range(nb):
            orders[b] = [usable[k] for k in routing.visits(sol, b)]
    out = {}
    visited: set[int] = set()
    for b, task in enumerate(boats):
        plan = realise_route(starts_m[b], docks_m[b], orders[b], pats, water, model,
                             task.budget_wh)
        visited.update(plan.visited)
        out[task.boat] = plan
    dropped = sorted(r.roi_id for r in rois if r.roi_id not in visited)
    return {k: FinePlan(p.waypoints_m, p.lane, p.visited, dropped, p.energy_wh, p.length_m,
                        p.budget_wh, p.fits) for k, p in out.items()}


def reassign_rois(boats: list[BoatTask], rois: list[RegionOfInterest], done: set[int],
                  lost: str, water: WaterMap, model: EnergyModel, **kw) -> dict[str, FinePlan]:
    """Re-share every unvisited ROI between the boats that are left.

    ``boats`` carry each survivor's *current* position and remaining budget;
    ``done`` holds the ROI ids already surveyed by anyone.
    """
    survivors = [b for b in boats if b.boat != lost]
    if not survivors:
        raise ValueError("no boat left to take over")
    todo = [r for r in rois if r.roi_id not in done]
    return assign_rois(survivors, todo, water, model, **kw)
