"""The baseline mission: one fine zig-zag over the whole lake, cut to the energy budget.

The comparison for the coarse-to-fine mission (issue #7): no stage 1, no
regions of interest; the boat flies a boustrophedon over the whole survey
area at a fine lane spacing (about the stage-2 strip spacing) from where it
is, for as long as the budget allows, then goes home to the dock. The cut
point is the farthest point along the coverage route from which the route
so far plus the shortest safe-water way to the dock still fits the budget,
so the dock reserve holds by construction (the route ends at the dock).

Coordinates are east/north metres; the lane direction is degrees CCW from east.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry.base import BaseGeometry

from .coverage import plan_coverage
from .energy import EnergyModel, route_energy_wh
from .water import WaterMap, polyline_length_m

#: Bisection steps on the cut point inside the last leg (2^-30 of a leg).
_CUT_STEPS = 30


@dataclass(frozen=True)
class LawnmowerPlan:
    """A baseline route.

    Attributes
    ----------
    waypoints_m : ndarray (n, 2)
        Start -> zig-zag (possibly cut) -> dock, metres.
    energy_wh : float
        Planned energy of the whole route, Wh.
    length_m : float
        Route length, metres.
    coverage_length_m : float
        Length of the uncut zig-zag (start to its last lane end), metres.
    flown_length_m : float
        Length of the zig-zag part that is flown, metres.
    direction_deg : float
        Lane direction, degrees CCW from east.
    fits : bool
        False when even going straight home exceeds the budget (the route is
        then only the way home).
    """

    waypoints_m: np.ndarray
    energy_wh: float
    length_m: float
    coverage_length_m: float
    flown_length_m: float
    direction_deg: float
    fits: bool

    @property
    def covered_fraction(self) -> float:
        """Share of the zig-zag flown before turning home (0..1)."""
        if self.coverage_length_m <= 0:
            return 1.0
        return min(1.0, self.flown_length_m / self.coverage_length_m)


def _home_route(prefix: np.ndarray, dock_m: np.ndarray, water: WaterMap) -> np.ndarray:
    """``prefix`` then the shortest safe-water path to the dock (the dock may sit in the margin)."""
    here = prefix[-1]
    safe_dock = water.nearest_safe(dock_m)
    link = water.path(here, safe_dock)
    pts = [prefix, link[1:]]
    if np.hypot(*(safe_dock - dock_m)) > 1e-6:
        pts.append(dock_m[None, :])
    wps = np.vstack(pts)
    keep = np.concatenate([[True], np.hypot(*np.diff(wps, axis=0).T) > 1e-6])
    return wps[keep]


def cut_route_to_budget(route_m, dock_m, water: WaterMap, model: EnergyModel,
                        budget_wh: float) -> tuple[np.ndarray, float, bool]:
    """The longest prefix of ``route_m`` that, with the way home, fits ``budget_wh``.

    Parameters
    ----------
    route_m : ndarray (n, 2)
        The route to fly, metres (its first point is the start).
    dock_m : (2,) array
        The dock, metres.
    water : WaterMap
    model : EnergyModel
    budget_wh : float
        Energy the whole route (including the way home) may use, Wh.

    Returns
    -------
    waypoints_m : ndarray (m, 2)
        Prefix, then the way home, ending at the dock.
    flown_m : float
        Length of the prefix of ``route_m`` that is kept, metres.
    fits : bool
        False when even the way home from the start exceeds the budget.
    """
    pts = np.asarray(route_m, float).reshape(-1, 2)
    dock = np.asarray(dock_m, float)
    if len(pts) == 0:
        raise ValueError("the route has no points")
    if not np.all(np.isfinite(pts)) or not np.all(np.isfinite(dock)):
        raise ValueError("route and dock must be finite")

    def energy(prefix: np.ndarray) -> tuple[np.ndarray, float]:
        wps = _home_route(prefix, dock, water)
        return wps, route_energy_wh(wps, model)

    whole, e_whole = energy(pts)
    if e_whole <= budget_wh:
        return whole, polyline_length_m(pts), True
    home, e_home = energy(pts[:1])
    if e_home > budget_wh:
        return home, 0.0, False
    # Largest waypoint index k whose prefix fits. Energy is not strictly
    # monotone in k (the way home varies), so bisection finds a feasible k,
    # not necessarily the last one; every result is checked against the budget.
    lo, hi = 0, len(pts) - 1  # prefix pts[:lo + 1] fits, pts[:hi + 1] does not
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if energy(pts[:mid + 1])[1] <= budget_wh:
            lo = mid
        else:
            hi = mid
    a, b = pts[lo], pts[hi]
    f_lo, f_hi = 0.0, 1.0
    for _ in range(_CUT_STEPS):
        f = 0.5 * (f_lo + f_hi)
        if energy(np.vstack([pts[:lo + 1], a + f * (b - a)]))[1] <= budget_wh:
            f_lo = f
        else:
            f_hi = f
    prefix = np.vstack([pts[:lo + 1], a + f_lo * (b - a)]) if f_lo > 0 else pts[:lo + 1]
    wps, _ = energy(prefix)
    return wps, polyline_length_m(prefix), True


def plan_lawnmower(region: BaseGeometry, water: WaterMap, start_m, dock_m,
                   spacing_m: float, model: EnergyModel, budget_wh: float,
                   direction_deg: float | None = None) -> LawnmowerPlan:
    """One zig-zag over ``region`` at ``spacing_m``, cut to ``budget_wh``, ending at the dock.

    Parameters
    ----------
    region : shapely geometry
        The area to survey, east/north metres.
    water : WaterMap
        Where the boat may go.
    start_m, dock_m : (2,) arrays
        Where the boat is and where it must end, metres.
    spacing_m : float
        Lane spacing, metres (> 0).
    model : EnergyModel
    budget_wh : float
        Energy the route may use, Wh (the battery less the reserve).
    direction_deg : float, optional
        Lane direction; by default the cheapest (see :func:`plan_coverage`).

    Returns
    -------
    LawnmowerPlan
    """
    if not budget_wh >= 0:
        raise ValueError(f"budget_wh must be >= 0, got {budget_wh}")
    start = water.nearest_safe(np.asarray(start_m, float))
    cov = plan_coverage(region, water, spacing_m, direction_deg, start_m=start)
    wps, flown_m, fits = cut_route_to_budget(cov.waypoints_m, dock_m, water, model, budget_wh)
    return LawnmowerPlan(waypoints_m=wps, energy_wh=route_energy_wh(wps, model),
                         length_m=polyline_length_m(wps), coverage_length_m=cov.length_m,
                         flown_length_m=flown_m, direction_deg=cov.direction_deg, fits=fits)
