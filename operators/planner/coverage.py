"""Stage 1 coverage: a boustrophedon (zig-zag) route over a survey area.

The area may be non-convex and hold islands. Lanes are parallel lines
``spacing_m`` apart, clipped to the safe water (the lake shrunk by the
margin, islands grown by it), so every lane stays in water. Lane pieces are
grouped into *boustrophedon cells* (runs of consecutive lanes where each
piece overlaps exactly one piece of the next lane and vice versa); each cell
is flown as one zig-zag, cells are chained greedily from the start, choosing
each cell's entry corner, and every connection that would cross land follows
the shortest safe-water path (:class:`operators.planner.water.WaterMap`).

All coordinates are local east/north metres; directions are degrees
counter-clockwise from east at this edge, radians inside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry.base import BaseGeometry

from .water import WaterMap, polyline_length_m


@dataclass(frozen=True)
class CoveragePlan:
    """A coverage route.

    Attributes
    ----------
    waypoints_m : ndarray (n, 2)
        East/north of every turning point, metres.
    lane : ndarray (n - 1,) of bool
        True for legs that are survey lanes, False for turns and transits.
    direction_deg : float
        Lane direction, degrees counter-clockwise from east (0..180).
    n_lanes : int
        Number of lane pieces flown.
    length_m : float
        Route length, metres.
    skipped_cells : int
        Cells that could not be reached in safe water from the start.
    """

    waypoints_m: np.ndarray
    lane: np.ndarray
    direction_deg: float
    n_lanes: int
    length_m: float
    skipped_cells: int = 0


def _lane_offsets(lo: float, hi: float, spacing_m: float) -> np.ndarray:
    """Lane positions across [lo, hi], centred so both edges get equal slack."""
    width = hi - lo
    n = max(1, int(np.ceil(width / spacing_m - 1e-9)))
    first = lo + (width - (n - 1) * spacing_m) / 2.0
    return first + spacing_m * np.arange(n)


def _cut_lanes(rotated: BaseGeometry, spacing_m: float):
    """Clip horizontal lanes to ``rotated``; returns per lane a list of (x0, x1) and the ys."""
    minx, miny, maxx, maxy = rotated.bounds
    ys = _lane_offsets(miny, maxy, spacing_m)
    coords = np.zeros((len(ys), 2, 2))
    coords[:, 0, 0] = minx - 1.0
    coords[:, 1, 0] = maxx + 1.0
    coords[:, :, 1] = ys[:, None]
    pieces = shapely.intersection(shapely.linestrings(coords), rotated)
    lanes = []
    for geom in pieces:
        segs = []
        for part in getattr(geom, "geoms", [geom]):
            if part.geom_type != "LineString" or part.is_empty:
                continue
            xs = np.asarray(part.coords)[:, 0]
            if xs.max() - xs.min() > 1e-6:
                segs.append((float(xs.min()), float(xs.max())))
        segs.sort()
        lanes.append(segs)
    return lanes, ys


def _direction_cost(rotated: BaseGeometry, spacing_m: float, turn_cost_m: float) -> float:
    """Estimated route length for horizontal lanes: lanes, the links between
    consecutive lanes of each cell, and ``turn_cost_m`` per turn and per cell."""
    lanes, ys = _cut_lanes(rotated, spacing_m)
    cost = 0.0
    for cell in _cells(lanes):
        cost += 2.0 * turn_cost_m
        right = False
        for (l0, a0, a1), (l1, b0, b1) in zip(cell[:-1], cell[1:]):
            dx = (a0 - b0) if right else (a1 - b1)
            cost += np.hypot(dx, ys[l1] - ys[l0]) + 2.0 * turn_cost_m
            right = not right
        cost += sum(x1 - x0 for _, x0, x1 in cell)
    return cost


def candidate_directions_deg(area: BaseGeometry, step_deg: float = 10.0,
                             n_edges: int = 8) -> np.ndarray:
    """Directions worth trying: a sweep every ``step_deg`` plus the ``n_edges``
    longest edges of the area's convex hull (a lake's long shores)."""
    sweep = np.arange(0.0, 180.0, step_deg)
    xy = np.asarray(area.convex_hull.exterior.coords)
    d = np.diff(xy, axis=0)
    ln = np.hypot(d[:, 0], d[:, 1])
    longest = np.argsort(-ln)[:n_edges]
    edges = np.degrees(np.arctan2(d[longest, 1], d[longest, 0])) % 180.0
    return np.unique(np.round(np.concatenate([sweep, edges]) % 180.0, 1))


def best_direction_deg(area: BaseGeometry, spacing_m: float, turn_cost_m: float = 20.0,
                       step_deg: float = 10.0) -> float:
    """The lane direction minimising the estimated route length (lanes, links, turns).

    Coarse candidates (:func:`candidate_directions_deg`), then, when a sweep
    direction is best, a 1-degree refinement around it.

    Parameters
    ----------
    area : shapely geometry
        The area the lanes cover (already clipped to safe water), metres.
    spacing_m : float
        Lane spacing, metres.
    turn_cost_m : float
        The cost of one turn expressed as metres of straight travel.
    """
    tried: dict[float, float] = {}

    def cost(deg: float) -> float:
        key = round(float(deg) % 180.0, 1)
        if key not in tried:
            rot = affinity.rotate(area, -key, origin=(0.0, 0.0))
            tried[key] = _direction_cost(rot, spacing_m, turn_cost_m)
        return tried[key]

    best = min(candidate_directions_deg(area, step_deg), key=cost)
    if abs(best / step_deg - round(best / step_deg)) < 1e-9:
        # A sweep direction won: refine it. A shore's own direction is kept
        # as it is (lanes parallel to a straight shore need no ragged ends).
        fine = best + np.arange(-step_deg / 2, step_deg / 2 + 1e-9, 1.0)
        best = min([best, *fine], key=cost)
    return float(round(best % 180.0, 1))


def _cells(lanes):
    """Group lane pieces into boustrophedon cells: lists of (lane index, x0, x1)."""
    cells: list[list[tuple[int, float, float]]] = []
    open_cell: dict[int, int] = {}  # piece index in previous lane -> cell index
    prev: list[tuple[float, float]] = []
    for li, segs in enumerate(lanes):
        overlaps = [[k for k, (p0, p1) in enumerate(prev) if min(p1, s1) > max(p0, s0)]
                    for s0, s1 in segs]
        back = [[i for i, ov in enumerate(overlaps) if k in ov] for k in range(len(prev))]
        now: dict[int, int] = {}
        for i, (s0, s1) in enumerate(segs):
            ov = overlaps[i]
            if len(ov) == 1 and len(back[ov[0]]) == 1 and ov[0] in open_cell:
                c = open_cell[ov[0]]
            else:
                c = len(cells)
                cells.append([])
            cells[c].append((li, s0, s1))
            now[i] = c
        open_cell, prev = now, segs
    return cells


def _cell_variants(cell, ys):
    """The four ways to fly a cell: (points (m, 2) in the rotated frame)."""
    out = []
    for order in (cell, cell[::-1]):
        for first_right in (False, True):
            pts = []
            right = first_right
            for li, x0, x1 in order:
                a, b = (x1, x0) if right else (x0, x1)
                pts.append((a, ys[li]))
                pts.append((b, ys[li]))
                right = not right
            out.append(np.asarray(pts))
    return out


def plan_coverage(region: BaseGeometry, water: WaterMap, spacing_m: float = 20.0,
                  direction_deg: float | None = None, start_m=None,
                  turn_cost_m: float = 20.0) -> CoveragePlan:
    """Plan a boustrophedon route covering ``region`` inside ``water``'s safe area.

    Parameters
    ----------
    region : shapely geometry
        The area to survey, east/north metres (the whole lake, or one boat's strip).
    water : WaterMap
        Where the boat may go (transits use it, so they may leave ``region``).
    spacing_m : float
        Distance between lanes, metres (> 0).
    direction_deg : float, optional
        Lane direction, degrees CCW from east; by default the one with the
        lowest lane length + turn cost.
    start_m : (2,) array, optional
        Where the boat starts; the first cell is the one nearest to it.
    turn_cost_m : float
        Cost of a turn in metres of travel, for the direction choice.

    Returns
    -------
    CoveragePlan
    """
    if not spacing_m > 0:
        raise ValueError(f"spacing_m must be > 0, got {spacing_m}")
    target = shapely.intersection(region, water.safe)
    if target.is_empty or target.area <= 0:
        raise ValueError("the survey area has no water farther than the margin from land")
    if direction_deg is None:
        direction_deg = best_direction_deg(target, spacing_m, turn_cost_m)
    theta = np.radians(direction_deg)
    rot = affinity.rotate(target, -direction_deg, origin=(0.0, 0.0))
    lanes, ys = _cut_lanes(rot, spacing_m)
    cells = _cells(lanes)
    c, s = np.cos(theta), np.sin(theta)
    back = np.array([[c, -s], [s, c]])  # rotated frame -> east/north
    variants = [[v @ back.T for v in _cell_variants(cell, ys)] for cell in cells]

    here = None if start_m is None else np.asarray(start_m, float)
    todo = set(range(len(cells)))
    pts: list[np.ndarray] = []
    lane_flags: list[bool] = []
    skipped = 0
    n_lanes = 0
    while todo:
        if here is None:
            ci, vi = min(todo), 0
        else:
            ci, vi = min(((ci, vi) for ci in todo for vi in range(4)),
                         key=lambda cv: float(np.hypot(*(variants[cv[0]][cv[1]][0] - here))))
        todo.discard(ci)
        seq = variants[ci][vi]
        if here is not None:
            try:
                link = water.path(here, seq[0])
            except ValueError:
                skipped += 1
                continue
            if not pts:
                pts.append(here[None, :])
            pts.append(link[1:])
            lane_flags.extend([False] * (len(link) - 1))
        else:
            pts.append(seq[:1])
        for k in range(0, len(seq), 2):
            if k > 0:
                link = water.path(seq[k - 1], seq[k])
                pts.append(link[1:])
                lane_flags.extend([False] * (len(link) - 1))
            pts.append(seq[k + 1:k + 2])
            lane_flags.append(True)
            n_lanes += 1
        here = seq[-1]
    wps = np.vstack(pts) if pts else np.zeros((0, 2))
    flags = np.asarray(lane_flags, dtype=bool)
    wps, flags = _drop_repeats(wps, flags)
    return CoveragePlan(wps, flags, float(direction_deg) % 180.0, n_lanes,
                        polyline_length_m(wps), skipped)


def plan_coverage_within(region: BaseGeometry, water: WaterMap, spacing_m: float,
                         energy_wh_of, budget_wh: float, direction_deg: float | None = None,
                         start_m=None, max_tries: int = 8) -> tuple[CoveragePlan, float, float]:
    """A coverage route whose energy fits a budget, widening the lanes if it must.

    The zig-zag at ``spacing_m`` when its energy is within ``budget_wh``;
    otherwise the spacing grows by the energy's excess (lane length goes
    about as 1 / spacing) until the route fits, a single lane is left, or
    ``max_tries`` plans were tried.

    Parameters
    ----------
    region, water, direction_deg, start_m
        As :func:`plan_coverage`.
    spacing_m : float
        The spacing asked for, metres; the narrowest one tried.
    energy_wh_of : callable
        Waypoints (n, 2) in metres -> energy of the route, Wh.
    budget_wh : float
        Energy the route may use, Wh.

    Returns
    -------
    (CoveragePlan, float, float)
        The plan, its energy (Wh; above ``budget_wh`` only when even the
        last try did not fit) and the spacing it was planned at (metres).
    """
    spacing = float(spacing_m)
    tries = 0
    while True:
        plan = plan_coverage(region, water, spacing, direction_deg, start_m=start_m)
        energy_wh = float(energy_wh_of(plan.waypoints_m))
        tries += 1
        if energy_wh <= budget_wh or plan.n_lanes <= 1 or tries >= max_tries:
            return plan, energy_wh, spacing
        # 5 % beyond the estimate, and at least 10 %, so it converges in a few tries.
        spacing *= min(4.0, max(1.1, 1.05 * energy_wh / max(budget_wh, 1e-9)))


def _drop_repeats(wps: np.ndarray, flags: np.ndarray, tol_m: float = 1e-6):
    """Remove zero-length legs (a lane end that is also the next link's start)."""
    if len(wps) < 2:
        return wps, flags
    keep_leg = np.hypot(*np.diff(wps, axis=0).T) > tol_m
    keep_pt = np.concatenate([[True], keep_leg])
    return wps[keep_pt], flags[keep_leg]


def plan_turning_points(points_m, water: WaterMap) -> CoveragePlan:
    """The user's turning points as a route, in their order, validated.

    Every point must lie in safe water (else ``ValueError`` naming it). A leg
    whose straight line would cross land or the margin is replaced by the
    shortest safe-water path and flagged as a transit; the others are lanes.
    """
    pts = np.asarray(points_m, float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
        raise ValueError("turning points must be at least two (east, north) pairs")
    if not np.all(np.isfinite(pts)):
        raise ValueError("turning points must be finite numbers")
    for i, p in enumerate(pts):
        if not water.contains_point(p):
            raise ValueError(
                f"turning point {i} ({p[0]:.1f}, {p[1]:.1f}) m is on land or within "
                f"the {water.margin_m} m margin"
            )
    out = [pts[:1]]
    flags: list[bool] = []
    for a, b in zip(pts[:-1], pts[1:]):
        link = water.path(a, b)
        out.append(link[1:])
        flags.extend([len(link) == 2] * (len(link) - 1))
    wps, fl = _drop_repeats(np.vstack(out), np.asarray(flags, bool))
    return CoveragePlan(wps, fl, float("nan"), int(fl.sum()), polyline_length_m(wps))
