"""Failsafes: watchdogs, the geofence and the low-battery test.

- :class:`Watchdog`: time since a signal was last seen, in mission time.
  Past ``hold_after_s`` it asks for *hold*, past ``stop_after_s`` for *stop*
  (thrusters off). It is polled at every pilot step (10 Hz), so the stop
  comes within one step of the limit.
- :class:`Geofence`: a shapely polygon (holes = islands) in local east/north
  metres. :meth:`Geofence.outside` lists waypoints outside the water (the
  pilot refuses such a route); :meth:`Geofence.guard` checks the stretch the
  boat is about to run (from its position along its course, as far as the
  brake horizon or the next waypoint, whichever is nearer) and, when that
  leaves the water, gives a hold point ``margin_m`` inside the shore.
- :class:`Latch`: one failsafe episode from a flickering condition (set at
  once, cleared only after a minimum hold and a quiet spell).
- :func:`battery_low`: energy left below a fraction of capacity.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import nearest_points


class Watchdog:
    """Hold, then stop, when a signal goes quiet.

    Parameters
    ----------
    hold_after_s, stop_after_s : float
        Silence (s of mission time) after which to hold, then to stop;
        ``hold_after_s <= stop_after_s``.
    """

    OK, HOLD, STOP = 0, 1, 2

    def __init__(self, hold_after_s: float, stop_after_s: float):
        if not (0 < hold_after_s <= stop_after_s):
            raise ValueError(f"watchdog: need 0 < hold_after_s <= stop_after_s, got "
                             f"{hold_after_s}, {stop_after_s}")
        self.hold_after_s = float(hold_after_s)
        self.stop_after_s = float(stop_after_s)
        self.last_s: Optional[float] = None

    def feed(self, t_s: float) -> None:
        if self.last_s is None or t_s > self.last_s:
            self.last_s = float(t_s)

    def arm(self, t_s: float) -> None:
        """Start counting from ``t_s`` (e.g. at start, before the first sample)."""
        self.last_s = float(t_s)

    def excuse(self, dt_s: float) -> None:
        """Leave ``dt_s`` out of the silence: time the judge itself was not running."""
        if self.last_s is not None and dt_s > 0:
            self.last_s += dt_s

    def silence_s(self, t_s: float) -> float:
        return math.inf if self.last_s is None else t_s - self.last_s

    def level(self, t_s: float) -> int:
        quiet = self.silence_s(t_s)
        if quiet >= self.stop_after_s:
            return self.STOP
        if quiet >= self.hold_after_s:
            return self.HOLD
        return self.OK


class Geofence:
    """The water the boat may use.

    Parameters
    ----------
    polygon : shapely Polygon or (K, 2) array of east/north metres
    margin_m : float
        Hold points are placed at least this far inside the shore.
    """

    def __init__(self, polygon, margin_m: float = 3.0):
        if not isinstance(polygon, Polygon):
            pts = np.asarray(polygon, dtype=float)
            if pts.ndim != 2 or pts.shape[0] < 3 or pts.shape[1] != 2:
                raise ValueError("geofence needs at least 3 east/north points")
            polygon = Polygon(pts)
        if not polygon.is_valid or polygon.is_empty or polygon.area <= 0:
            raise ValueError("geofence polygon is not a valid area")
        if not margin_m >= 0:
            raise ValueError("geofence margin_m must be >= 0")
        self.polygon = polygon
        self.margin_m = float(margin_m)
        inner = polygon.buffer(-margin_m) if margin_m > 0 else polygon
        if inner.is_empty:
            inner = polygon
        if inner.geom_type == "MultiPolygon":
            inner = max(inner.geoms, key=lambda g: g.area)
        self.inner = inner
        shapely.prepare(self.polygon)
        self._boundary = self.polygon.boundary  # the shores, islands' included
        shapely.prepare(self._boundary)
        # A point inside the fence and its distance to the nearest shore: any
        # stretch within that disc is in the water (see ``guard``).
        self._clear: Optional[tuple[float, float, float]] = None

    def contains(self, east_m: float, north_m: float) -> bool:
        return bool(shapely.contains_xy(self.polygon, east_m, north_m))

    def outside(self, points_en: Sequence[Sequence[float]]) -> list[int]:
        """Indices of the points that are not inside the fence."""
        pts = np.asarray(points_en, dtype=float).reshape(-1, 2)
        inside = shapely.contains_xy(self.polygon, pts[:, 0], pts[:, 1])
        return [int(i) for i in np.flatnonzero(~inside)]

    def safe_point(self, east_m: float, north_m: float) -> tuple[float, float]:
        """The point itself when it is ``margin_m`` inside, else the nearest such point."""
        p = Point(east_m, north_m)
        if self.inner.contains(p):
            return (float(east_m), float(north_m))
        q = nearest_points(self.inner, p)[0]
        return (float(q.x), float(q.y))

    def _in_clear_water(self, east_m: float, north_m: float, reach_m: float) -> bool:
        """Whether every point within ``reach_m`` of the boat is surely inside.

        Exact, not an estimate: a disc around an inside point whose radius is
        that point's distance to the shore holds only water, and the boat's
        reach lies in it when ``|boat - centre| + reach < radius``. The centre
        moves to the boat (one distance query) only once the boat is 1 m away
        from it, so near the shore the exact test runs without a query per step.
        """
        c = self._clear
        if c is not None:
            moved = math.hypot(east_m - c[0], north_m - c[1])
            if moved + reach_m < c[2]:
                return True
            if moved < 1.0:
                return False
        if not self.contains(east_m, north_m):
            self._clear = None
            return False
        d = float(shapely.distance(self._boundary, Point(east_m, north_m)))
        self._clear = (float(east_m), float(north_m), d)
        return reach_m < d

    def guard(self, east_m: float, north_m: float, course_rad: float, reach_m: float
              ) -> Optional[tuple[float, float]]:
        """Check the stretch ahead; None when it is in the water, else a hold point.

        Parameters
        ----------
        east_m, north_m : boat position, m
        course_rad : course the boat is about to run, rad clockwise from north
        reach_m : how far ahead to check, m
        """
        reach = max(0.0, float(reach_m))
        if self._in_clear_water(east_m, north_m, reach):
            return None
        end = (east_m + reach * math.sin(course_rad), north_m + reach * math.cos(course_rad))
        if reach > 1e-6:
            ahead = LineString([(east_m, north_m), end])
            ok = self.polygon.contains(ahead)
        else:
            ok = self.contains(east_m, north_m)
        if ok:
            return None
        return self.safe_point(east_m, north_m)


class Latch:
    """One episode of a failsafe whose condition flickers.

    Set as soon as the condition is true; cleared only when the episode has
    lasted ``min_hold_s`` and the condition has been false for
    ``clear_after_s`` without a break. A geofence hold whose test flipped
    with every step near the shore (8 holds and clears in 10 s of a mission)
    is then one hold, and one event.

    Parameters
    ----------
    min_hold_s, clear_after_s : float
        Mission seconds, >= 0.
    """

    def __init__(self, min_hold_s: float, clear_after_s: float):
        if not (min_hold_s >= 0 and clear_after_s >= 0):
            raise ValueError(f"latch: need min_hold_s, clear_after_s >= 0, got "
                             f"{min_hold_s}, {clear_after_s}")
        self.min_hold_s = float(min_hold_s)
        self.clear_after_s = float(clear_after_s)
        self.since_s: Optional[float] = None
        self._false_since_s: Optional[float] = None

    @property
    def on(self) -> bool:
        return self.since_s is not None

    def update(self, t_s: float, condition: bool) -> bool:
        """Feed the condition at mission time ``t_s``; returns whether the latch is on."""
        if condition:
            if self.since_s is None:
                self.since_s = float(t_s)
            self._false_since_s = None
            return True
        if self.since_s is None:
            return False
        if self._false_since_s is None:
            self._false_since_s = float(t_s)
        if t_s - self.since_s >= self.min_hold_s and t_s - self._false_since_s >= self.clear_after_s:
            self.reset()
            return False
        return True

    def reset(self) -> None:
        self.since_s = None
        self._false_since_s = None


def battery_low(energy_wh: float, capacity_wh: float, fraction: float) -> bool:
    """True when less than ``fraction`` of the capacity is left (bad readings: False)."""
    if not (math.isfinite(energy_wh) and math.isfinite(capacity_wh) and capacity_wh > 0):
        return False
    return energy_wh < fraction * capacity_wh
