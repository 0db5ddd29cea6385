"""Energy model of a route and the budget it must fit.

A route's energy is propulsion per metre at the cruise speed, plus a cost
per degree of heading change at each turning point, plus the hotel load
(electronics, sensors, radio) for the time under way::

    E = L * (wh_per_m + hotel_w / (3600 * speed_mps)) + sum |turn| * wh_per_turn_deg

The budget is the battery's energy less a reserve fraction. The dock reserve
("from anywhere on the route the boat can still reach the dock") is checked
with :func:`dock_reserve_slack_wh`; for a route that ends at the dock it holds
whenever the whole route fits, because the shortest way home from any point
is never longer than the rest of the route.
"""

from __future__ import annotations

from typing import Optional

import msgspec
import numpy as np


class EnergyModel(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Energy use of the boat under way.

    Attributes
    ----------
    speed_mps : float
        Cruise speed, m/s.
    wh_per_m : float
        Propulsion energy per metre at the cruise speed, Wh/m. The default
        (about 49 W at 1.5 m/s) is the simulator's 0.8 m hull (drag
        2 v + 5 v^2 N, two thrusters at 1.1 W/N^1.5, about 42 W) plus 15 %
        for currents, wind and heading control.
    wh_per_turn_deg : float
        Extra energy per degree of heading change at a turning point, Wh/deg
        (slowing, turning and accelerating again; a U-turn ~ 0.27 Wh, about
        25 m of cruising).
    hotel_w : float or None
        Electronics and sensors, W. None: the boat's (``power.hotel_load_w``
        of the mission's boat description, docs/boat.md), which the planner
        fills in (``Mission.energy_model``); a route's energy needs a figure.
    """

    speed_mps: float = 1.5
    wh_per_m: float = 0.009
    wh_per_turn_deg: float = 0.0015
    hotel_w: Optional[float] = None

    def __post_init__(self):
        if not self.speed_mps > 0:
            raise ValueError(f"speed_mps must be > 0, got {self.speed_mps}")
        for name in ("wh_per_m", "wh_per_turn_deg", "hotel_w"):
            value = getattr(self, name)
            if value is not None and not value >= 0:
                raise ValueError(f"{name} must be >= 0, got {value}")

    @property
    def wh_per_m_total(self) -> float:
        """Energy per metre including the hotel load, Wh/m."""
        if self.hotel_w is None:
            raise ValueError("the energy model has no hotel load: give hotel_w, or take "
                             "the boat's (Mission.energy_model)")
        return self.wh_per_m + self.hotel_w / (3600.0 * self.speed_mps)


def cumulative_energy_wh(points: np.ndarray, model: EnergyModel) -> np.ndarray:
    """Energy used on arrival at each point of the route, Wh (first is 0).

    The turn at a point is charged on arrival at that point.
    """
    pts = np.asarray(points, float).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0)
    seg = np.hypot(*np.diff(pts, axis=0).T) if len(pts) > 1 else np.zeros(0)
    e = seg * model.wh_per_m_total
    if len(pts) >= 3:
        d = np.diff(pts, axis=0)
        h = np.arctan2(d[:, 1], d[:, 0])
        turn = np.abs((np.diff(h) + np.pi) % (2.0 * np.pi) - np.pi)
        # A zero-length leg has no heading; it adds no turn.
        turn[(seg[:-1] <= 1e-9) | (seg[1:] <= 1e-9)] = 0.0
        e[:-1] += np.degrees(turn) * model.wh_per_turn_deg
    return np.concatenate([[0.0], np.cumsum(e)])


def route_energy_wh(points: np.ndarray, model: EnergyModel) -> float:
    """Energy of flying the polyline ``points`` (n, 2) metres, Wh."""
    c = cumulative_energy_wh(points, model)
    return float(c[-1]) if len(c) else 0.0


def budget_wh(energy_wh: float, reserve_fraction: float,
              capacity_wh: Optional[float] = None) -> float:
    """Energy a plan may use: the battery's energy less the reserve, Wh.

    The reserve is ``reserve_fraction`` of the battery's capacity (of
    ``energy_wh`` when the capacity is not known), so it stays the same
    energy however far the battery has run down: a replan late in the
    mission keeps the same reserve as the first plan, and the reserve
    matches the pilot's low-battery return, which is also a fraction of the
    capacity.
    """
    if not 0.0 <= reserve_fraction < 1.0:
        raise ValueError(f"reserve_fraction must be in [0, 1), got {reserve_fraction}")
    energy = max(0.0, float(energy_wh))
    base = energy if capacity_wh is None or not capacity_wh > 0 else float(capacity_wh)
    return max(0.0, energy - reserve_fraction * base)


def dock_reserve_slack_wh(points: np.ndarray, dock_m, model: EnergyModel, budget: float,
                          water=None) -> float:
    """Smallest slack over the route of ``budget - (used so far + energy home)``, Wh.

    Energy home is the shortest safe-water distance to the dock (straight
    line without ``water``) at the per-metre rate. Checking at the turning
    points is enough: along a leg the energy used grows at the per-metre
    rate and the way home shrinks at most as fast. Negative slack means the
    reserve is broken somewhere.
    """
    pts = np.asarray(points, float).reshape(-1, 2)
    used = cumulative_energy_wh(pts, model)
    dock = np.broadcast_to(np.asarray(dock_m, float), pts.shape)
    home = water.distances(pts, dock) if water is not None else np.hypot(*(pts - dock).T)
    return float(np.min(budget - (used + home * model.wh_per_m_total)))
