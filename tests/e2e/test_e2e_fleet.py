"""Three boats, one shore, one host each: the fleet splits the mission; one boat is
stopped in stage 2 and its ROIs are reassigned and visited by the others.

One launcher per host (as on four machines); the stopped boat's launcher and
every operator of it are killed with SIGKILL. A boat is lost after 30 s of
silence: ``bench/fleet.py`` printed gaps of up to 1.3 s of mission time
between a boat's NavStates at 15x on 2 cores, with every launcher in one
session (up to 44.4 s with a session per launcher: ``docs/dataflow.md``).
"""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union

from operators.geodesy import LocalFrame
from operators.sim.missions import (boat_messages, closest_approach_m, fleet_plans,
                                run_fleet_with_a_boat_stopped)

BOATS = ("b1", "b2", "b3")

# Over the fixture's own deadlines (240 s to the stage-2 plan, 120 s, then the
# mission's 420 s), so that a stuck run fails on one of them, with the shore's
# last lines, and not on pytest's timeout, with none.
pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    return run_fleet_with_a_boat_stopped(tmp_path_factory.mktemp("fleet"), stage2_within_s=240.0)


def test_the_fleet_finishes_with_one_boat_stopped(fleet):
    assert fleet.shore_code == 0, fleet.logs
    for host, code in fleet.boat_codes.items():
        if code != -9:  # the killed host's launcher
            assert code == 0, (host, fleet.logs)
    last = {b: boat_messages(fleet.store, b, "MissionStatus")[-1] for b in BOATS}
    for b in BOATS:
        assert last[b].state == ("lost" if b == fleet.stopped else "done"), (b, last[b])
    assert fleet.final.stage == 4


def test_stage1_is_split_into_one_strip_per_boat(fleet):
    plans = [p for p in fleet_plans(fleet.store) if p.stage == 1]
    assert plans and all(len(s.strip) >= 1 for s in plans[0].shares)
    firsts = {b: boat_messages(fleet.store, b, "StagePlan")[0] for b in BOATS}
    assert all(p.stage == 1 for p in firsts.values())
    frame = LocalFrame(firsts["b1"].waypoints[0].lat_deg, firsts["b1"].waypoints[0].lon_deg)

    def local(wps):
        e, n = frame.to_local(np.array([w.lat_deg for w in wps]), np.array([w.lon_deg for w in wps]))
        return np.column_stack([e, n])

    strips = {s.boat: unary_union([Polygon(local(ring)) for ring in s.strip]).buffer(2.0)
              for s in plans[0].shares}
    # Each boat flew its own strip: its waypoints are in it, hardly any in the others'.
    for b, p in firsts.items():
        pts = [Point(xy) for xy in local(p.waypoints)]
        own = np.mean([strips[b].contains(q) for q in pts])
        assert own >= 0.8, (b, own)
        for other in BOATS:
            if other != b:
                assert np.mean([strips[other].contains(q) and not strips[b].contains(q)
                                for q in pts]) <= 0.2, (b, other)


def test_the_stopped_boats_rois_are_reassigned_and_visited(fleet):
    lost = fleet.stopped
    share = {s.boat: s for s in fleet.before.shares}[lost]
    assert share.roi_ids and not share.lost, "the boat was stopped with ROIs to survey"
    final = {s.boat: s for s in fleet.final.shares}
    assert final[lost].lost and not final[lost].roi_ids
    assert final[lost].lost_t >= fleet.stopped_at_s
    survivors = [b for b in BOATS if b != lost]
    taken = {i: b for b in survivors for i in final[b].roi_ids}
    assert set(share.roi_ids) <= set(taken) | set(fleet.final.unassigned_rois)
    assert set(share.roi_ids) & set(taken), "at least one of its ROIs was taken over"
    # Visited: the survivor's GPS track after the loss passes inside each ROI it took.
    rois = {r.roi_id: r for r in fleet.final.rois}
    for i in sorted(set(share.roi_ids) & set(taken)):
        r, b = rois[i], taken[i]
        closest = closest_approach_m(fleet.store, b, r, since_t=final[lost].lost_t)
        assert closest < 0.5 * r.radius_m, (i, b, closest, r.radius_m)
