"""The fleet planner with scripted inputs: split, finish, a boat lost in stage 1 or 2."""

import msgspec
import numpy as np
import pytest
import shapely
from shapely.geometry import LineString

from oboat.harness import Harness
from oboat.messages import Battery, NavState, SitePredictions
from operators.domain.area import make_lake
from operators.planner.fleet_mission import FleetMission, FleetParams
from operators.planner.fleet_op import FleetPlanner

from .lakes import on_demo


BOATS = ["b1", "b2", "b3"]
PARAMS = {"boats": BOATS, "lost_after_s": 30.0, "vrp_time_limit_s": 0.3,
          "planner": {"spacing_m": 25.0, "k": 4, "threshold": 0.5}}


def _start(seed=3):
    h = Harness(FleetPlanner, PARAMS, boat="fleet", seed=seed, mission=on_demo(seed)).start()
    h.advance(1.0)
    return h


def _last(h, output, boat):
    msgs = [m for m in h.published[output] if m.boat == boat]
    return msgs[-1] if msgs else None


def _route_m(h, route):
    m = h.op.logic.missions[route.boat]
    return m.to_local([(w.lat_deg, w.lon_deg) for w in route.waypoints])


def _nav(h, boat, t, *, leg=0, done=False, mode="follow"):
    """The boat on the waypoint it approaches (the last one when done)."""
    r = _last(h, "route", boat)
    w = r.waypoints[-1] if done else r.waypoints[min(leg, len(r.waypoints) - 1)]
    return NavState(boat=boat, t=t, lat_deg=w.lat_deg, lon_deg=w.lon_deg, heading_deg=0.0,
                    speed_mps=1.0, mode=mode, route_id=r.route_id, leg_index=leg,
                    route_done=done)


def _sites(h, rng, boats):
    """Each boat's sites: its stage-1 waypoints and points along them; hot spots near three."""
    fm = h.op.logic
    hot = [np.array(c) for c in ([60.0, 60.0], [-120.0, 0.0], [120.0, -40.0])]
    out = []
    for b in boats:
        pts = _route_m(h, _last(h, "stage1", b))
        line = LineString(pts)
        along = np.array([line.interpolate(d).coords[0]
                          for d in np.linspace(0, line.length, 120)])
        p = np.full(len(along), 0.05)
        for c in hot:
            p[np.hypot(*(along - c).T) < 35.0] = 0.9
        lat, lon = fm.frame.to_geodetic(along[:, 0], along[:, 1])
        out.append(SitePredictions(boat=b, t=0.0, model_version=1, stage=1,
                                   lat_deg=lat.tolist(), lon_deg=lon.tolist(),
                                   p_fish=(p + rng.uniform(0, 0.01, len(p))).tolist()))
    return out


def _through_stage1(h):
    h.advance(5.0)  # less than lost_after_s: nobody is lost
    t = h.now()
    for b in BOATS:
        h.feed("nav", _nav(h, b, t, done=True, mode="hold"))
        h.feed("battery", Battery(boat=b, t=t, voltage_v=25.0, energy_wh=200.0,
                                  capacity_wh=250.0))
    for sp in _sites(h, np.random.default_rng(0), BOATS):
        h.feed("sites", sp)


def test_three_boats_split_the_area_and_finish():
    h = _start()
    fm = h.op.logic
    plan = h.published["plan"][-1]
    assert plan.stage == 1 and [s.boat for s in plan.shares] == BOATS
    strips = [shapely.from_wkt(fm.s.strips_wkt[b]) for b in BOATS]
    target = shapely.intersection(fm.region, fm.water.safe)
    # Equal areas, no overlap, the whole safe area covered.
    areas = np.array([s.area for s in strips])
    assert np.allclose(areas, target.area / 3, rtol=1e-3)
    for i in range(3):
        for j in range(i + 1, 3):
            assert strips[i].intersection(strips[j]).area < 1e-3 * target.area
    assert shapely.union_all(strips).symmetric_difference(target).area < 1e-3 * target.area
    # Each boat's stage-1 route flies its own strip (transits around islands may cross others).
    for b, strip in zip(BOATS, strips):
        r = _last(h, "route", b)
        assert r.stage == 1 and r.end == "hold"
        line = LineString(_route_m(h, r))
        inside = line.intersection(strip.buffer(1.0)).length / line.length
        assert inside > 0.8, (b, inside)

    _through_stage1(h)
    assert {_last(h, "status", b).state for b in BOATS} == {"fine_survey"}
    plan = h.published["plan"][-1]
    assert plan.stage == 2 and len(plan.rois) >= 3
    # Every boat has the whole ROI set; each ROI has one boat (or none could afford it).
    ids = sorted(r.roi_id for r in plan.rois)
    for b in BOATS:
        assert sorted(r.roi_id for r in _last(h, "rois", b).rois) == ids
    owned = [i for s in plan.shares for i in s.roi_ids]
    assert len(owned) == len(set(owned))
    assert sorted(owned + plan.unassigned_rois) == ids
    # Shared out, not all on one boat: at least two boats have ROIs.
    assert sum(1 for s in plan.shares if s.roi_ids) >= 2
    for s in plan.shares:
        st2 = _last(h, "stage2", s.boat)
        assert sorted(r.roi_id for r in st2.rois) == sorted(s.roi_ids)
        assert _last(h, "route", s.boat).route_id == st2.route_id

    for b in BOATS:
        h.feed("nav", _nav(h, b, 900.0, done=True, mode="docked"))
    assert {_last(h, "status", b).state for b in BOATS} == {"done"}
    assert h.published["plan"][-1].stage == 4


def test_a_boat_lost_in_stage2_has_its_rois_reassigned():
    h = _start()
    _through_stage1(h)
    before = {s.boat: list(s.roi_ids) for s in h.published["plan"][-1].shares}
    lost = max(before, key=lambda b: len(before[b]))
    assert before[lost], "the boat to lose has ROIs"
    survivors = [b for b in BOATS if b != lost]
    routes_before = {b: _last(h, "route", b).route_id for b in survivors}
    # Survivors report every second; the lost boat is silent.
    for _ in range(40):
        h.advance(1.0)
        for b in survivors:
            h.feed("nav", _nav(h, b, h.now()))
    assert _last(h, "status", lost).state == "lost"
    plan = h.published["plan"][-1]
    shares = {s.boat: s for s in plan.shares}
    assert shares[lost].lost and not shares[lost].roi_ids
    # Its ROIs now belong to survivors and are on their new stage-2 routes.
    now_owned = {i for b in survivors for i in shares[b].roi_ids}
    assert set(before[lost]) <= now_owned | set(plan.unassigned_rois)
    assert set(before[lost]) & now_owned, "at least one of its ROIs is taken over"
    for b in survivors:
        st2 = _last(h, "stage2", b)
        assert sorted(r.roi_id for r in st2.rois) == sorted(shares[b].roi_ids)
        assert _last(h, "route", b).route_id == st2.route_id
        if shares[b].roi_ids != before[b]:
            assert st2.route_id > routes_before[b]
    # A lost boat that reports again stays lost and gets nothing new.
    n_routes = len(h.published["route"])
    h.feed("nav", NavState(boat=lost, t=h.now(), lat_deg=59.91, lon_deg=10.75, heading_deg=0.0,
                           speed_mps=0.0, mode="follow", route_id=99))
    assert len(h.published["route"]) == n_routes and _last(h, "status", lost).state == "lost"


def test_a_boat_lost_in_stage1_has_its_lanes_shared():
    h = _start()
    lost, survivors = "b2", ["b1", "b3"]
    rest = _route_m(h, _last(h, "route", lost))
    old_ids = {b: _last(h, "route", b).route_id for b in survivors}
    for _ in range(40):
        h.advance(1.0)
        for b in survivors:
            h.feed("nav", _nav(h, b, h.now()))
    states = [s.state for s in h.published["status"] if s.boat == lost]
    assert states[-2:] == ["survey_done", "lost"]
    new = {b: _last(h, "route", b) for b in survivors}
    assert all(new[b].route_id > old_ids[b] and new[b].stage == 1 for b in survivors)
    # Every waypoint of the lost boat's route is on a survivor's new route.
    pts = np.vstack([_route_m(h, new[b]) for b in survivors])
    gap = np.min(np.hypot(*(rest[:, None, :] - pts[None, :, :]).transpose(2, 0, 1)), axis=1)
    assert gap.max() < 1e-3, gap
    # Stage 2 waits for the survivors only (the lost boat's sites count if they came).
    for b in survivors:
        h.feed("nav", _nav(h, b, h.now(), done=True, mode="hold"))
    rng = np.random.default_rng(1)
    for sp in _sites(h, rng, survivors):
        h.feed("sites", sp)
    plan = h.published["plan"][-1]
    assert plan.stage == 2 and plan.rois
    assert not {s.boat: s for s in plan.shares}[lost].roi_ids
    assert all(_last(h, "route", b).stage == 2 for b in survivors)


def test_a_standby_takes_over_with_the_plan_in_force():
    h = _start()
    _through_stage1(h)
    state = msgspec.msgpack.decode(msgspec.msgpack.encode(h.op.snapshot()),
                                   type=FleetPlanner.State)
    h2 = Harness(FleetPlanner, PARAMS, boat="fleet", seed=3, host="standby", mission=on_demo(3))
    h2.op.restore(state)
    h2.start()
    for b in BOATS:
        assert _last(h2, "route", b) == _last(h, "route", b)
        assert _last(h2, "rois", b) == _last(h, "rois", b)
    assert h2.published["plan"][-1] == h.published["plan"][-1]


def test_bad_input_is_counted_not_raised():
    h = _start()
    sp = _sites(h, np.random.default_rng(0), ["b1"])[0]
    h.feed("sites", msgspec.structs.replace(sp, p_fish=sp.p_fish[:-1]))
    assert h.op.rejected == {"sites": 1}
    n = len(h.published["route"])
    h.feed("nav", NavState(boat="b9", t=5.0, lat_deg=59.91, lon_deg=10.75, heading_deg=0.0,
                           speed_mps=0.0, mode="follow"))
    assert len(h.published["route"]) == n


@pytest.mark.parametrize("bad, match", [
    ({"boats": []}, "at least one"),
    ({"boats": ["b1", "b1"]}, "distinct"),
    ({"boats": ["fleet"]}, "reserved"),
    ({"boats": ["B1"]}, "boat id"),
    ({"boats": ["b1"], "lost_after_s": 0}, "lost_after_s"),
    ({"boats": ["b1"], "planner": {"mode": "lawnmower"}}, "coarse-to-fine"),
])
def test_params_are_checked(bad, match):
    with pytest.raises((ValueError, msgspec.ValidationError), match=match):
        msgspec.convert(bad, FleetParams)


def test_restore_needs_every_boat():
    demo = make_lake("demo", 0)
    fm = FleetMission(msgspec.convert(PARAMS, FleetParams), demo)
    other = FleetMission(msgspec.convert({**PARAMS, "boats": ["b1"]}, FleetParams), demo)
    with pytest.raises(ValueError, match="b2"):
        fm.restore(other.s)


def test_stage2_goes_ahead_without_a_boat_that_sends_no_sites():
    h = _start()
    h.advance(5.0)
    for b in BOATS:
        h.feed("nav", _nav(h, b, h.now(), done=True, mode="hold"))
    for sp in _sites(h, np.random.default_rng(0), ["b1", "b2"]):  # b3's model could not fit
        h.feed("sites", sp)
    assert h.published["plan"][-1].stage == 1
    wait = h.op.params.sites_wait_s
    for _ in range(int(wait) + 2):
        h.advance(1.0)
        for b in BOATS:  # holding at the end of stage 1
            h.feed("nav", _nav(h, b, h.now(), leg=10 ** 6, mode="hold"))
    plan = h.published["plan"][-1]
    assert plan.stage == 2 and "no sites from b3" in plan.detail
    assert all(_last(h, "route", b).stage == 2 for b in BOATS)


def test_a_boat_not_heard_yet_is_timed_from_the_first_look():
    # The planner's clock reads 0 until its first tick, then jumps to the
    # simulator's time: that jump alone must not lose a boat.
    h = Harness(FleetPlanner, PARAMS, boat="fleet", seed=3, mission=on_demo(3)).start()
    h.jump(80.0)
    h.advance(1.0)
    assert not any(s.state == "lost" for s in h.published["status"])
    for _ in range(int(PARAMS["lost_after_s"]) + 2):
        h.advance(1.0)
        for b in ("b1", "b3"):
            h.feed("nav", _nav(h, b, h.now()))
    assert [s.boat for s in h.published["status"] if s.state == "lost"] == ["b2"]


def test_a_planner_that_stalled_does_not_count_its_stall_as_the_boats_silence():
    h = _start()
    for _ in range(5):
        h.advance(1.0)
        for b in BOATS:
            h.feed("nav", _nav(h, b, h.now()))
    # Busy for 45 s of mission time (planning, or starved of CPU): the boats'
    # NavStates of that time are queued and arrive after the next look.
    h.jump(h.now() + 45.0)
    h.advance(1.0)
    assert not any(s.state == "lost" for s in h.published["status"])
    for b in BOATS:
        h.feed("nav", _nav(h, b, h.now()))
    # A boat that then really goes silent is still lost after lost_after_s.
    for _ in range(int(PARAMS["lost_after_s"]) + 2):
        h.advance(1.0)
        for b in ("b1", "b2"):
            h.feed("nav", _nav(h, b, h.now()))
    assert [s.boat for s in h.published["status"] if s.state == "lost"] == ["b3"]


def test_the_stage2_plan_is_stamped_when_made_not_when_the_sites_were_fitted():
    h = _start()
    _through_stage1(h)  # the sites are stamped 0 s, the planner's clock is past 5 s
    plan = h.published["plan"][-1]
    assert plan.stage == 2
    assert plan.t >= h.now() - 1.0, (plan.t, h.now())
