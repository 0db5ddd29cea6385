"""Stage 2: the energy-bounded fine survey of the regions of interest.

1. Every ROI gets strip patterns: ``n_strips`` parallel lanes filling its
   disc (lane ``i`` at ``-r + (i + 1/2) 2r/n`` from the centre, ends on the
   circle), clipped to safe water, in ``n_orientations`` directions and the
   four ways to enter each (first or last lane, from either end).
2. ROIs are chosen by value within the budget and ordered as an open path
   start -> ROIs -> dock over their centres (:mod:`.selection`,
   :mod:`.routing`), with transit energy from shortest safe-water distances.
3. For that order, the pattern variant of every ROI is chosen by dynamic
   programming (Viterbi) so that each entry is near the previous exit.
4. The real route (with turns) is priced by :mod:`.energy`; while it exceeds
   the budget, the ROI with the least value per Wh it costs is dropped. ROIs
   left out that fit the priced route after all are then inserted where they
   cost least, the most valuable first.
5. With ``max_passes`` > 1, energy left over is spent on more passes over
   the visited ROIs, each across the previous ones (90 degrees, then 45 and
   135), in order of value per Wh of the pass, as long as the whole route
   still fits. The same water is then sampled on a finer grid and later in
   time, where the fish were expected.

Coordinates are east/north metres; directions degrees at the edges.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import shapely

from .energy import EnergyModel, route_energy_wh
from .roi import RegionOfInterest
from .selection import select_by_value
from .water import WaterMap, polyline_length_m


@dataclass(frozen=True)
class Pattern:
    """One way to fly a ROI: its points (m, 2), lane flags (m - 1,), energy (Wh)."""

    points_m: np.ndarray
    lane: np.ndarray
    energy_wh: float
    orientation: int = 0  # index of the strip direction, pi * orientation / n_orientations


@dataclass(frozen=True)
class FinePlan:
    """A stage-2 plan.

    Attributes
    ----------
    waypoints_m : ndarray (n, 2)
        Start -> ROI patterns -> dock, metres.
    lane : ndarray (n - 1,) of bool
        True for legs that are strips inside a ROI.
    visited : list of int
        ROI ids in visiting order.
    dropped : list of int
        ROI ids not visited (over budget or not surveyable).
    energy_wh, length_m, budget_wh : float
    fits : bool
    passes : dict of int -> int, optional
        Passes flown over each visited ROI (None from :func:`realise_route`).
    dropped_why : dict of int -> str, optional
        Why each dropped ROI was (``NO_STRIPS`` or ``OVER_BUDGET``).
    """

    waypoints_m: np.ndarray
    lane: np.ndarray
    visited: list[int]
    dropped: list[int]
    energy_wh: float
    length_m: float
    budget_wh: float
    fits: bool = True
    passes: Optional[dict[int, int]] = None  # ROI id -> passes over it (None: one each)
    dropped_why: Optional[dict[int, str]] = None


#: Why a ROI was left out of a stage-2 plan.
NO_STRIPS = "no strip of it lies in safe water"
OVER_BUDGET = "over the energy budget"


def strip_patterns(roi: RegionOfInterest, water: WaterMap, model: EnergyModel,
                   n_strips: int = 8, n_orientations: int = 4) -> list[Pattern]:
    """Every variant of the ROI's strip pattern (empty when no strip is in safe water)."""
    if n_strips < 1 or n_orientations < 1:
        raise ValueError("n_strips and n_orientations must be >= 1")
    r = float(roi.radius_m)
    c = np.asarray(roi.centre_m, float)
    w = 2.0 * r / n_strips
    ys = -r + w * (np.arange(n_strips) + 0.5)
    hs = np.sqrt(np.maximum(r * r - ys * ys, 0.0))
    out = []
    for k in range(n_orientations):
        th = np.pi * k / n_orientations
        u = np.array([np.cos(th), np.sin(th)])   # along the strips
        nrm = np.array([-u[1], u[0]])            # across them
        ends = np.stack([c + ys[:, None] * nrm - hs[:, None] * u,
                         c + ys[:, None] * nrm + hs[:, None] * u], axis=1)
        clipped = shapely.intersection(shapely.linestrings(ends), water.safe)
        lanes = []
        for geom in clipped:
            pieces = []
            for part in getattr(geom, "geoms", [geom]):
                if part.geom_type != "LineString" or part.is_empty or part.length < 1e-6:
                    continue
                xy = np.asarray(part.coords)[[0, -1]]
                s = (xy - c) @ u
                pieces.append(xy[np.argsort(s)])
            pieces.sort(key=lambda ab: float((ab[0] - c) @ u))
            if pieces:
                lanes.append(pieces)
        if not lanes:
            continue
        for order in (lanes, lanes[::-1]):
            for first_back in (False, True):
                pts, flags = _fly(order, first_back, water)
                out.append(Pattern(pts, flags, route_energy_wh(pts, model), k))
    return out


def pass_order(n_orientations: int, passes: int) -> list[int]:
    """Orientation offsets of successive passes: 0, then across, then between.

    The offsets follow the van der Corput sequence (0, 1/2, 1/4, 3/4, ... of
    half a turn), so each pass bisects the widest angle the earlier ones left:
    0, 90, 45 and 135 degrees for four orientations. At most
    ``n_orientations`` offsets.
    """
    out: list[int] = []
    k = 0
    while len(out) < min(passes, n_orientations):
        frac, denom, i = 0.0, 1.0, k
        while i:
            denom *= 2.0
            frac += (i & 1) / denom
            i >>= 1
        off = int(round(n_orientations * frac)) % n_orientations
        if off not in out:
            out.append(off)
        k += 1
    return out


def multipass_patterns(pats: list[Pattern], passes: int, n_orientations: int,
                       water: WaterMap, model: EnergyModel) -> list[Pattern]:
    """Patterns that fly a ROI ``passes`` times, each pass across the last.

    Every single-pass variant starts one chain; each further pass takes the
    variant of its orientation whose entry is nearest the chain's exit.
    Orientations with no strip in safe water are skipped.
    """
    if passes <= 1:
        return pats
    by_orient: dict[int, list[Pattern]] = {}
    for p in pats:
        by_orient.setdefault(p.orientation, []).append(p)
    offsets = pass_order(n_orientations, passes)[1:]
    out = []
    for first in pats:
        pts, flags = [first.points_m], [first.lane]
        here = first.points_m[-1]
        for off in offsets:
            options = by_orient.get((first.orientation + off) % n_orientations)
            if not options:
                continue
            nxt = min(options, key=lambda p: float(np.hypot(*(p.points_m[0] - here))))
            link = water.path(here, nxt.points_m[0])
            pts += [link[1:], nxt.points_m[1:]]
            flags += [np.zeros(len(link) - 1, bool), nxt.lane]
            here = nxt.points_m[-1]
        wps, fl = np.vstack(pts), np.concatenate(flags)
        out.append(Pattern(wps, fl, route_energy_wh(wps, model), first.orientation))
    return out


def _fly(lanes, first_back: bool, water: WaterMap):
    pts: list[np.ndarray] = []
    flags: list[bool] = []
    back = first_back
    for pieces in lanes:
        seq = [ab[::-1] for ab in pieces[::-1]] if back else pieces
        for ab in seq:
            if pts:
                link = water.path(pts[-1], ab[0])
                pts.extend(link[1:])
                flags.extend([False] * (len(link) - 1))
            else:
                pts.append(ab[0])
            pts.append(ab[1])
            flags.append(True)
        back = not back
    return np.asarray(pts), np.asarray(flags, bool)


def _choose_variants(start, dock, seq_patterns, water: WaterMap, per_m: float):
    """Viterbi over pattern variants for a fixed ROI order; returns variant indices."""
    if not seq_patterns:
        return []
    prev_pts = np.asarray(start, float)[None, :]
    cost = np.zeros(1)
    back: list[np.ndarray] = []
    for pats in seq_patterns:
        entry = np.array([p.points_m[0] for p in pats])
        a = np.repeat(prev_pts, len(entry), axis=0)
        b = np.tile(entry, (len(prev_pts), 1))
        t = water.distances(a, b).reshape(len(prev_pts), len(entry)) * per_m
        total = cost[:, None] + t
        arg = np.argmin(total, axis=0)
        back.append(arg)
        cost = total[arg, np.arange(len(entry))] + np.array([p.energy_wh for p in pats])
        prev_pts = np.array([p.points_m[-1] for p in pats])
    home = water.distances(prev_pts, np.repeat(np.asarray(dock, float)[None, :],
                                               len(prev_pts), axis=0)) * per_m
    j = int(np.argmin(cost + home))
    choice = [j]
    for arg in back[:0:-1]:
        j = int(arg[j])
        choice.append(j)
    return choice[::-1]


def _assemble(start, dock, seq_patterns, choice, water: WaterMap):
    pts = [np.asarray(start, float)[None, :]]
    flags: list[bool] = []
    here = np.asarray(start, float)
    for pats, j in zip(seq_patterns, choice):
        p = pats[j]
        link = water.path(here, p.points_m[0])
        pts.append(link[1:])
        flags.extend([False] * (len(link) - 1))
        pts.append(p.points_m[1:])
        flags.extend(p.lane.tolist())
        here = p.points_m[-1]
    link = water.path(here, np.asarray(dock, float))
    pts.append(link[1:])
    flags.extend([False] * (len(link) - 1))
    wps = np.vstack(pts)
    fl = np.asarray(flags, bool)
    keep = np.hypot(*np.diff(wps, axis=0).T) > 1e-6
    return wps[np.concatenate([[True], keep])], fl[keep]


def plan_fine_survey(start_m, dock_m, rois: list[RegionOfInterest], water: WaterMap,
                     model: EnergyModel, budget_wh: float, n_strips: int = 8,
                     n_orientations: int = 4, seed: int = 0, max_passes: int = 1) -> FinePlan:
    """Plan the stage-2 route start -> chosen ROIs -> dock within ``budget_wh``.

    Parameters
    ----------
    start_m, dock_m : (2,) arrays
        Boat position and dock, east/north metres (moved into safe water if needed).
    rois : list of RegionOfInterest
    water : WaterMap
    model : EnergyModel
    budget_wh : float
        Energy the whole route may use (battery less the reserve), Wh.
    n_strips : int
        Strips per ROI (the paper uses 8).
    max_passes : int
        Passes a visited ROI may get when energy is left (1: one pass each).

    Returns
    -------
    FinePlan. ``fits`` is False only when even going straight to the dock
    exceeds the budget (the plan then is just that).
    """
    if max_passes < 1:
        raise ValueError(f"max_passes must be >= 1, got {max_passes}")
    start = water.nearest_safe(start_m)
    dock = water.nearest_safe(dock_m)
    per_m = model.wh_per_m_total
    pats = {roi.roi_id: strip_patterns(roi, water, model, n_strips, n_orientations) for roi in rois}
    usable = [roi for roi in rois if pats[roi.roi_id]]
    dropped = [roi.roi_id for roi in rois if not pats[roi.roi_id]]
    n = len(usable)
    pts = np.vstack([start[None, :], *[roi.centre_m[None, :] for roi in usable], dock[None, :]])
    edge = water.distance_matrix(pts) * per_m
    node = np.array([0.0, *[min(p.energy_wh for p in pats[r.roi_id]) for r in usable], 0.0])
    value = np.array([0.0, *[max(r.value, 0.0) for r in usable], 0.0])
    path = select_by_value(edge, node, value, budget_wh, 0, n + 1, seed=seed)
    chosen = [usable[i - 1] for i in path[1:-1]]
    plan = realise_route(start, dock, chosen, pats, water, model, budget_wh)
    if plan.fits:
        plan = _insert_left_out(start, dock, usable, plan, pats, water, model, budget_wh)
    dropped += [r.roi_id for r in usable if r.roi_id not in plan.visited]
    passes = {i: 1 for i in plan.visited}
    if max_passes > 1 and plan.visited and plan.fits:
        plan, passes = _add_passes(start, dock, usable, plan, pats, water, model, budget_wh,
                                   max_passes, n_orientations)
    why = {rid: NO_STRIPS if not pats[rid] else OVER_BUDGET for rid in dropped}
    return FinePlan(plan.waypoints_m, plan.lane, plan.visited, sorted(dropped), plan.energy_wh,
                    plan.length_m, plan.budget_wh, plan.fits, passes, why)


def _insert_left_out(start, dock, usable: list[RegionOfInterest], plan: FinePlan, pats: dict,
                     water: WaterMap, model: EnergyModel, budget_wh: float) -> FinePlan:
    """Insert ROIs the selection left out, most valuable first, where they cost least.

    The selection prices ROIs from their centres; the real route enters and
    leaves them at strip ends, so a left-out ROI may still fit.
    """
    by_id = {r.roi_id: r for r in usable}
    order = [by_id[i] for i in plan.visited]
    for roi in sorted((r for r in usable if r.roi_id not in plan.visited),
                      key=lambda r: r.value, reverse=True):
        best = None
        for k in range(len(order) + 1):
            trial = order[:k] + [roi] + order[k:]
            wps, flags, energy = _route_through(start, dock, trial, pats, water, model)
            if energy <= budget_wh + 1e-9 and (best is None or energy < best[3]):
                best = (trial, wps, flags, energy)
        if best is not None:
            order, wps, flags, energy = best
            plan = FinePlan(wps, flags, [r.roi_id for r in order], [], energy,
                            polyline_length_m(wps), float(budget_wh), True)
    return plan


def _add_passes(start, dock, usable: list[RegionOfInterest], plan: FinePlan, pats: dict,
                water: WaterMap, model: EnergyModel, budget_wh: float, max_passes: int,
                n_orientations: int):
    """Spend what the plan leaves of the budget on more passes (see the module docstring)."""
    by_id = {r.roi_id: r for r in usable}
    order = [by_id[i] for i in plan.visited]
    passes = {r.roi_id: 1 for r in order}
    current = dict(pats)
    for level in range(2, max_passes + 1):
        extra = {r.roi_id: multipass_patterns(pats[r.roi_id], level, n_orientations, water, model)
                 for r in order}
        # Best value per Wh of the added pass first.
        def density(r):
            added = min(p.energy_wh for p in extra[r.roi_id]) - \
                min(p.energy_wh for p in current[r.roi_id])
            return max(r.value, 0.0) / max(added, 1e-9)
        for roi in sorted(order, key=density, reverse=True):
            trial = dict(current)
            trial[roi.roi_id] = extra[roi.roi_id]
            wps, flags, energy = _route_through(start, dock, order, trial, water, model)
            if energy <= budget_wh + 1e-9:
                current, passes[roi.roi_id] = trial, level
                plan = FinePlan(wps, flags, plan.visited, [], energy, polyline_length_m(wps),
                                float(budget_wh), True)
    return plan, passes


def _route_through(start, dock, chosen: list[RegionOfInterest], pats: dict, water: WaterMap,
                   model: EnergyModel):
    """Waypoints, lane flags and energy (Wh) of ``chosen`` in order, best variants."""
    seq = [pats[r.roi_id] for r in chosen]
    choice = _choose_variants(start, dock, seq, water, model.wh_per_m_total)
    wps, flags = _assemble(start, dock, seq, choice, water)
    return wps, flags, route_energy_wh(wps, model)


def realise_route(start_m, dock_m, chosen: list[RegionOfInterest], pats: dict, water: WaterMap,
                  model: EnergyModel, budget_wh: float) -> FinePlan:
    """The real route through ``chosen`` in that order, within ``budget_wh``.

    Pattern variants are chosen by Viterbi; while the priced route exceeds
    the budget, the ROI whose removal saves the most Wh per unit of value is
    dropped. ``pats`` maps ROI id -> its patterns (:func:`strip_patterns`).
    """
    start = np.asarray(start_m, float)
    dock = np.asarray(dock_m, float)
    per_m = model.wh_per_m_total
    chosen = list(chosen)
    while True:
        wps, flags, energy = _route_through(start, dock, chosen, pats, water, model)
        if energy <= budget_wh + 1e-9 or not chosen:
            break
        # The estimate from centres was optimistic: drop the ROI whose
        # removal saves the most Wh per unit of value lost.
        stops = [start, *[r.centre_m for r in chosen], dock]
        def saving(k):
            a, b, c = stops[k], stops[k + 1], stops[k + 2]
            via = water.distance(a, b) + water.distance(b, c) - water.distance(a, c)
            node = min(p.energy_wh for p in pats[chosen[k].roi_id])
            return (node + via * per_m) / max(chosen[k].value, 1e-12)
        chosen.pop(max(range(len(chosen)), key=saving))
    return FinePlan(wps, flags, [r.roi_id for r in chosen], [], energy, polyline_length_m(wps),
                    float(budget_wh), energy <= budget_wh + 1e-9)
