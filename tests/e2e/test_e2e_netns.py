"""Boat and shore apart: two network namespaces joined by a veth pair, the link cut once.

The boat namespace runs ``oboat run FILE --host boat-1`` (its own router, the
world, drivers, pilot, boat recorder serving catch-up, standby planner and
habitat); the shore namespace runs ``--host shore`` (router, active planner
and habitat, shore recorder catching up from the boat's). Root only.
"""

from __future__ import annotations

import pytest

from operators.sim.missions import netns_available, run_link_cut

#: The standbys take over once the shore's liveliness tokens vanish: one
#: lease (HostSpec.lease_ms, 2 s) after the link goes silent, plus the time
#: to elect and restore a snapshot; the issue's bound, wall time. Measured
#: 2.3-2.6 s since puts to the other host drop instead of blocking on a dead
#: link (6.8 s before, when the boat's router stalled on it).
FAILOVER_LIMIT_S = 3.0

_why = netns_available()
pytestmark = pytest.mark.skipif(bool(_why), reason=_why or "ok")


@pytest.mark.timeout(480)
def test_link_cut_boat_completes_standbys_take_over_and_shore_ends_with_every_sample(tmp_path):
    r = run_link_cut(tmp_path, speedup=10.0, cut_at_s=150.0, cut_mission_s=60.0, cut_min_wall_s=14.0)
    logs = f"logs: {r.logs[0]}, {r.logs[1]}"
    assert r.boat_code == 0 and r.boat_done, f"the boat did not complete its route ({logs})"
    assert r.cut_mission_s >= 60.0 and r.cut_wall_s >= 14.0
    # The planner and habitat take over on the boat once the shore's tokens vanish.
    limit_s = FAILOVER_LIMIT_S
    assert r.planner_failover_s is not None and r.planner_failover_s <= limit_s, (r, logs)
    assert r.habitat_failover_s is not None and r.habitat_failover_s <= limit_s, (r, logs)
    assert r.reconnect_s is not None, f"the boat never saw the shore again ({logs})"
    # The boat's own control loop never waited on the dead link: before puts
    # to the shore dropped, the pilot lost heading and GPS for seconds (until
    # the lease expired); under CPU load a failsafe of a few tenths of a
    # second can still happen at 10x speed.
    assert r.failsafe_s_in_cut < 1.0, (r, logs)
    # Catch-up: every sensor sample the boat recorded up to the mission's end
    # is on shore, once (the recorder drains the boat's store as it stops).
    assert r.boat_sensor_rows > 1000
    assert r.lost == 0 and r.duplicated == 0, (r, logs)
    # No two routes under one id (planners that plan during the cut, or at the
    # moment it heals, draw ids from their own residues), and the pilot only
    # ever moved on to a higher id.
    assert len(r.route_ids) == len(set(r.route_ids)) and r.conflicting_routes == 0, (r, logs)
    acc = r.accepted_route_ids
    assert acc and acc == sorted(set(acc)), (r, logs)
