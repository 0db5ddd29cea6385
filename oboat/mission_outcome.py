"""What stage 2 of a mission did, as a whole, and whether the mission is degraded.

The planner sends a new stage-2 ``StagePlan`` at every replan, each naming
the ROIs it visits, those it drops and why, and those already surveyed; its
``MissionStatus`` names the ROIs surveyed so far. The last plan alone says
too little ("62 m, ROIs [], dropped [3, 4, 5, 7]" when ROIs 0, 6, 1 and 2
had been surveyed): :func:`stage2_outcome` puts every plan together, and
says when a mission that ends "done" is degraded (stage 2 never planned, or
it surveyed no ROI although there were some). Pure: messages in, text out;
used by the launcher's summary (``oboat.mission_watch``) and the report.
"""

from __future__ import annotations

from typing import Iterable, Optional

import msgspec

from .messages import MissionStatus, RoiSet, StagePlan


class Stage2Outcome(msgspec.Struct, frozen=True):
    """Stage 2 of one boat's mission.

    Attributes
    ----------
    plans : list of StagePlan
        Every stage-2 plan, in route order (the first, then each replan).
    visited : list of int
        ROI ids surveyed.
    dropped : dict of int -> str
        ROI ids left out and why ("over the energy budget (plan 2: replan 1: …)").
    not_reached : list of int
        ROIs of the last plan still to survey when the mission ended.
    n_rois : int
        ROIs found after stage 1 (-1: no ROI set seen).
    wait_s : float
        Mission seconds from the end of stage 1 to the first stage-2 plan (NaN: unknown).
    degraded : str
        Why the mission did not do what it was meant to ("" = it did).
    """

    plans: list[StagePlan]
    visited: list[int]
    dropped: dict[int, str]
    not_reached: list[int]
    n_rois: int
    wait_s: float
    degraded: str


def stage2_outcome(plans: Iterable[StagePlan], statuses: Iterable[MissionStatus],
                   roiset: Optional[RoiSet] = None) -> Stage2Outcome:
    """Put a boat's stage-2 plans and mission statuses together.

    Parameters
    ----------
    plans : StagePlan messages (any stage; stage 2's are used, one per route id)
    statuses : the boat's MissionStatus messages
    roiset : the last RoiSet, if any
    """
    by_route = {p.route_id: p for p in plans if p.stage == 2}
    plans2 = [by_route[r] for r in sorted(by_route)]
    sts = sorted(statuses, key=lambda s: s.t)
    final = sts[-1] if sts else None
    visited = list(final.rois_done) if final is not None else []
    if not visited and plans2:
        visited = list(plans2[-1].done_rois)
    dropped: dict[int, str] = {}
    for k, p in enumerate(plans2, 1):
        why = list(p.dropped_why) + [""] * (len(p.dropped_rois) - len(p.dropped_why))
        for rid, w in zip(p.dropped_rois, why):
            if rid not in visited:
                dropped[rid] = f"{w or 'left out'} (plan {k}: {p.reason or 'no reason given'})"
        for r in p.rois:  # visited again by a later plan: no longer dropped
            dropped.pop(r.roi_id, None)
    last = plans2[-1] if plans2 else None
    not_reached = [r.roi_id for r in last.rois if r.roi_id not in visited] if last else []
    stage1_end = next((s.t for s in sts if s.stage == 1 and s.state == "survey_done"), None)
    wait_s = plans2[0].t - stage1_end if plans2 and stage1_end is not None else float("nan")
    n_rois = len(roiset.rois) if roiset is not None else -1
    known = {r.roi_id for p in plans2 for r in p.rois} | {i for p in plans2 for i in p.dropped_rois}
    total = n_rois if n_rois >= 0 else len(known | set(visited))
    over = final is not None and final.stage >= 4
    degraded = ""
    if over and final.state == "done":
        if stage1_end is None:
            degraded = "stage 1 did not finish"
        elif not plans2:
            degraded = "stage 2 was never planned (no ROIs came from the habitat model)"
        elif total > 0 and not visited:
            late = f", planned {wait_s:.0f} s after stage 1 ended" if wait_s == wait_s else ""
            degraded = (f"stage 2 surveyed no ROI of {total}"
                        f"{late}: " + "; ".join(f"ROI {i} {w}" for i, w in sorted(dropped.items())))
    return Stage2Outcome(plans2, visited, dropped, not_reached, n_rois, wait_s, degraded)


def outcome_lines(o: Stage2Outcome) -> list[str]:
    """The outcome as summary lines (no indentation)."""
    if not o.plans:
        return ["stage 2: not planned" + (f" ({o.n_rois} ROIs)" if o.n_rois >= 0 else "")]
    wait = f", first planned {o.wait_s:.0f} s after stage 1 ended" if o.wait_s == o.wait_s else ""
    lines = [f"stage 2: {o.n_rois if o.n_rois >= 0 else '?'} ROIs, {len(o.plans)} plan(s) "
             f"({len(o.plans) - 1} replans){wait}; surveyed {o.visited}"
             + (f", not reached {o.not_reached}" if o.not_reached else "")]
    for k, p in enumerate(o.plans, 1):
        lines.append(f"stage 2 plan {k} (route {p.route_id}, t {p.t:.0f} s): {p.length_m:.0f} m, "
                     f"{p.energy_wh:.1f} Wh, ROIs {[r.roi_id for r in p.rois]}, dropped "
                     f"{p.dropped_rois}; {p.reason}")
    for rid, why in sorted(o.dropped.items()):
        lines.append(f"stage 2 dropped ROI {rid}: {why}")
    return lines
