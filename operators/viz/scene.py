"""Scene conversions: messages -> plain arrays and colours for the map views.

Shared by the Rerun operator (``viz_op``) and the report. Everything is in a
local east/north frame (metres, :class:`operators.geodesy.LocalFrame`); a
heading is a compass angle in degrees (0 = north, clockwise) at the edges.
No rerun import here.

Conventions
-----------
- Point arrays are ``(n, 2)`` float arrays of ``[east_m, north_m]``.
- Colours are ``(n, 4)`` uint8 RGBA; a NaN value is drawn grey.
- Water samples and fish events carry no position: they are placed on the
  boat's track interpolated at their mission time (:func:`interpolate_positions`),
  and dropped when no fix lies within ``max_gap_s`` on both sides.
"""

from __future__ import annotations

import bisect
import math
from typing import Iterable, Optional, Sequence

import numpy as np

from oboat.messages import ProbabilityMap, Roi, WaterSample, Waypoint
from operators.geodesy import LocalFrame

#: Water parameters drawn as maps and time series: field name -> (label, unit).
WATER_PARAMS: dict[str, tuple[str, str]] = {
    "ph": ("pH", ""),
    "temp_c": ("temperature", "°C"),
    "do_mgl": ("dissolved oxygen", "mg/L"),
    "turbidity_ntu": ("turbidity", "NTU"),
}

GREY = np.array([128, 128, 128, 255], dtype=np.uint8)


def to_local(frame: LocalFrame, lat_deg, lon_deg) -> np.ndarray:
    """Latitudes/longitudes (degrees) -> ``(n, 2)`` east/north metres."""
    e, n = frame.to_local(np.atleast_1d(np.asarray(lat_deg, float)),
                          np.atleast_1d(np.asarray(lon_deg, float)))
    return np.column_stack([e, n])


def route_points(frame: LocalFrame, waypoints: Sequence[Waypoint]) -> np.ndarray:
    """A route's waypoints as an ``(n, 2)`` east/north strip (empty route -> ``(0, 2)``)."""
    if not waypoints:
        return np.zeros((0, 2))
    return to_local(frame, [w.lat_deg for w in waypoints], [w.lon_deg for w in waypoints])


def heading_vector(heading_deg: float, length_m: float = 1.0) -> np.ndarray:
    """The east/north vector of a compass heading (0 = north, 90 = east)."""
    h = math.radians(heading_deg)
    return np.array([math.sin(h), math.cos(h)]) * length_m


def circle_points(center_en, radius_m: float, n_seg: int = 64) -> np.ndarray:
    """A closed ``(n_seg + 1, 2)`` polyline around a circle (first point repeated)."""
    if not radius_m >= 0:
        raise ValueError(f"radius must be >= 0 m, got {radius_m}")
    a = np.linspace(0.0, 2.0 * np.pi, n_seg + 1)
    a[-1] = 0.0  # close exactly
    c = np.asarray(center_en, float)
    return np.column_stack([c[0] + radius_m * np.cos(a), c[1] + radius_m * np.sin(a)])


def roi_strips(frame: LocalFrame, rois: Iterable[Roi], n_seg: int = 64) -> tuple[list[np.ndarray], list[str]]:
    """Circles of ROIs as closed strips, with labels ``roi <id>``."""
    strips, labels = [], []
    for r in rois:
        c = to_local(frame, r.lat_deg, r.lon_deg)[0]
        strips.append(circle_points(c, r.radius_m, n_seg))
        labels.append(f"roi {r.roi_id}")
    return strips, labels


def area_strips(frame: LocalFrame, rings_deg: Sequence[Sequence[tuple[float, float]]]) -> list[np.ndarray]:
    """Shoreline then island rings given as (lat, lon) lists (an Area's ``rings_deg()``) as strips."""
    out = []
    for ring in rings_deg:
        arr = np.asarray(ring, float).reshape(-1, 2)
        out.append(to_local(frame, arr[:, 0], arr[:, 1]))
    return out


def colors_for(values, vmin: Optional[float] = None, vmax: Optional[float] = None,
               cmap: str = "viridis") -> np.ndarray:
    """RGBA colours (uint8) of values on a colormap; NaN -> grey.

    ``vmin``/``vmax`` default to the finite values' range; a constant input
    maps to the colormap's middle.
    """
    from matplotlib import colormaps

    v = np.asarray(values, float).reshape(-1)
    ok = np.isfinite(v)
    out = np.tile(GREY, (v.size, 1))
    if not ok.any():
        return out
    lo = float(np.min(v[ok])) if vmin is None else float(vmin)
    hi = float(np.max(v[ok])) if vmax is None else float(vmax)
    x = np.full(v.size, 0.5) if hi <= lo else (v - lo) / (hi - lo)
    rgba = colormaps[cmap](np.clip(x[ok], 0.0, 1.0))
    out[ok] = np.round(np.asarray(rgba) * 255).astype(np.uint8)
    return out


def water_value(sample: WaterSample, param: str) -> float:
    """A sample's value of ``param`` (NaN when its probe gave none)."""
    if param not in WATER_PARAMS:
        raise KeyError(f"unknown water parameter {param!r}: one of {', '.join(WATER_PARAMS)}")
    v = getattr(sample, param)
    return float("nan") if v is None else float(v)


def interpolate_positions(track_t, track_en, t_query, max_gap_s: float = 10.0) -> np.ndarray:
    """Positions on a track at query times, linear between fixes.

    Parameters
    ----------
    track_t : (m,) mission times of the fixes, s (any order)
    track_en : (m, 2) east/north of the fixes, m
    t_query : (n,) times to place, s
    max_gap_s : float
        A query farther than this from the nearest fix on either side (or
        outside the track) gets NaN.

    Returns
    -------
    (n, 2) east/north, NaN rows where unknown.
    """
    tq = np.atleast_1d(np.asarray(t_query, float))
    out = np.full((tq.size, 2), np.nan)
    tt = np.asarray(track_t, float).reshape(-1)
    if tt.size == 0 or tq.size == 0:
        return out
    order = np.argsort(tt, kind="stable")
    tt = tt[order]
    en = np.asarray(track_en, float).reshape(-1, 2)[order]
    i = np.searchsorted(tt, tq, side="right")  # tt[i-1] <= tq < tt[i]
    lo = np.clip(i - 1, 0, tt.size - 1)
    hi = np.clip(i, 0, tt.size - 1)
    exact = tt[lo] == tq
    inside = (i > 0) & ((i < tt.size) | exact)
    gap_ok = (tq - tt[lo] <= max_gap_s) & ((tt[hi] - tq <= max_gap_s) | exact)
    good = inside & gap_ok
    span = tt[hi] - tt[lo]
    w = np.where(span > 0, (tq - tt[lo]) / np.where(span > 0, span, 1.0), 0.0)
    pos = en[lo] + (en[hi] - en[lo]) * w[:, None]
    out[good] = pos[good]
    return out


def probability_map_points(pm: ProbabilityMap, frame: LocalFrame) -> tuple[np.ndarray, np.ndarray]:
    """A ProbabilityMap's cell centres in ``frame`` and their probabilities.

    The map's grid is in its own frame at ``(lat0_deg, lon0_deg)``: cell
    ``(iy, ix)`` is centred at ``east0 + ix * cell, north0 + iy * cell``,
    ``p_fish`` row-major with the north index major.
    """
    if pm.nx < 1 or pm.ny < 1 or len(pm.p_fish) != pm.nx * pm.ny:
        raise ValueError(f"probability map of roi {pm.roi_id}: {len(pm.p_fish)} values for "
                         f"{pm.ny} x {pm.nx} cells")
    e = pm.east0_m + pm.cell_m * np.arange(pm.nx)
    n = pm.north0_m + pm.cell_m * np.arange(pm.ny)
    ee, nn = np.meshgrid(e, n)  # (ny, nx), north index major like p_fish
    if (pm.lat0_deg, pm.lon0_deg) == (frame.lat0_deg, frame.lon0_deg):
        pts = np.column_stack([ee.ravel(), nn.ravel()])
    else:
        lat, lon = LocalFrame(pm.lat0_deg, pm.lon0_deg).to_geodetic(ee.ravel(), nn.ravel())
        pts = to_local(frame, lat, lon)
    return pts, np.asarray(pm.p_fish, float)


class PositionHistory:
    """Recent fixes (mission time, east/north) to place position-less messages.

    Parameters
    ----------
    max_len : int
        Fixes kept (oldest dropped first).
    max_gap_s : float
        See :func:`interpolate_positions`.
    """

    def __init__(self, max_len: int = 2000, max_gap_s: float = 10.0):
        self.max_len = int(max_len)
        self.max_gap_s = float(max_gap_s)
        self._t: list[float] = []
        self._en: list[tuple[float, float]] = []

    def add(self, t_s: float, east_m: float, north_m: float) -> None:
        k = bisect.bisect_right(self._t, t_s)  # late arrivals go to their place
        self._t.insert(k, float(t_s))
        self._en.insert(k, (float(east_m), float(north_m)))
        if len(self._t) > self.max_len:
            del self._t[0], self._en[0]

    def at(self, t_s: float) -> Optional[np.ndarray]:
        """East/north at ``t_s`` or None when no fix is close enough."""
        if not self._t:
            return None
        # The fixes are kept sorted: only the two around t_s matter.
        k = bisect.bisect_right(self._t, t_s)
        lo, hi = max(0, k - 1), k + 1
        p = interpolate_positions(self._t[lo:hi], np.asarray(self._en[lo:hi]), [t_s], self.max_gap_s)[0]
        return None if np.isnan(p[0]) else p

    @property
    def last_t(self) -> Optional[float]:
        return self._t[-1] if self._t else None

    def hold_last(self, t_s: float) -> Optional[np.ndarray]:
        """The last fix's position for a time at most ``max_gap_s`` after it, else None."""
        if not self._t or not 0 <= t_s - self._t[-1] <= self.max_gap_s:
            return None
        return np.asarray(self._en[-1], float)


class PointCloud:
    """A growing set of points with values, re-drawn when it has grown enough.

    Rerun shows the latest logged cloud of an entity, so a growing cloud is
    logged again as a whole; re-logging only after ``growth`` x more points
    bounds the total logged data to about ``1 / growth`` x the final size.
    """

    def __init__(self, growth: float = 0.05):
        if not growth >= 0:
            raise ValueError(f"growth must be >= 0, got {growth}")
        self.growth = float(growth)
        self.points: list[tuple[float, float]] = []
        self.values: list[float] = []
        self._drawn = 0

    def add(self, point_en, value: float = float("nan")) -> None:
        self.points.append((float(point_en[0]), float(point_en[1])))
        self.values.append(float(value))

    def __len__(self) -> int:
        return len(self.points)

    def due(self) -> bool:
        """True when the cloud should be drawn again."""
        n = len(self.points)
        return n > self._drawn and n - self._drawn >= max(1.0, self.growth * self._drawn)

    def take(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole cloud (``(n, 2)`` points, ``(n,)`` values); marks it drawn."""
        self._drawn = len(self.points)
        return np.asarray(self.points, float).reshape(-1, 2), np.asarray(self.values, float)


def decimate(points: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` rows of a strip, evenly spaced, first and last kept."""
    n = len(points)
    if n <= max_points or max_points < 2:
        return points
    idx = np.unique(np.round(np.linspace(0, n - 1, max_points)).astype(int))
    return points[idx]


def track_length_m(points_en: np.ndarray) -> float:
    """Length of a polyline, metres (NaN rows skipped)."""
    p = np.asarray(points_en, float).reshape(-1, 2)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T)))
