import msgspec
import numpy as np
import pytest
from shapely.geometry import LineString

from oboat.harness import Harness
from oboat.messages import Battery, MissionCommand, NavState, SitePredictions
from oboat.operator import MissionContext, ParamError
from operators.domain.area import make_lake
from operators.planner.mission import Mission, PlannerParams
from operators.planner.planner_op import Planner

from .lakes import on_demo

# battery_wait_s 0: these missions start at once, on the assumed battery.
PARAMS = {"spacing_m": 25.0, "k": 3, "threshold": 0.5, "battery_wait_s": 0.0}


def _nav(h, t, route_id, *, done=False, mode="follow", leg=0, pos=None):
    lat, lon = pos if pos is not None else (h.op.logic.frame.lat0_deg, h.op.logic.frame.lon0_deg)
    return NavState(boat="b1", t=t, lat_deg=lat, lon_deg=lon, heading_deg=0.0, speed_mps=1.0,
                    mode=mode, route_id=route_id, leg_index=leg, route_done=done)


def _sites(mission, rng, stage=1):
    """Three hot spots of sites in the lake's water, the rest cold."""
    water = mission.water
    centres = []
    while len(centres) < 3:
        c = rng.uniform(*np.array(water.safe.bounds).reshape(2, 2))
        if water.contains_point(c) and all(np.hypot(*(c - d)) > 60 for d in centres):
            centres.append(c)
    hot = np.vstack([c + rng.normal(0, 6, (20, 2)) for c in centres])
    cold = rng.uniform(*np.array(water.safe.bounds).reshape(2, 2), size=(100, 2))
    pts = np.vstack([hot, cold])
    p = np.r_[np.full(len(hot), 0.9), np.full(len(cold), 0.1)]
    lat, lon = mission.frame.to_geodetic(pts[:, 0], pts[:, 1])
    return SitePredictions(boat="b1", t=0.0, model_version=1, stage=stage, lat_deg=list(lat),
                           lon_deg=list(lon), p_fish=list(p)), centres


def _route_m(mission, route):
    ll = np.array([[w.lat_deg, w.lon_deg] for w in route.waypoints])
    return mission.to_local(ll)


def test_full_mission_protocol():
    h = Harness(Planner, PARAMS, seed=3, mission=on_demo(3)).start()
    m = h.op.logic
    # Stage 1 at start (autostart at t >= 0).
    assert [s.state for s in h.published["status"]] == ["survey"]
    r1 = h.published["route"][0]
    assert r1.stage == 1 and r1.end == "hold" and h.published["stage1"][0].route_id == r1.route_id
    line = LineString(_route_m(m, r1))
    assert line.within(m.water.water)
    # Progress on another route id does not end the survey; route_done on ours does.
    h.feed("nav", _nav(h, 10.0, r1.route_id + 7, done=True))
    assert len(h.published["status"]) == 1
    h.feed("nav", _nav(h, 20.0, r1.route_id, done=True, mode="hold"))
    assert h.published["status"][-1].state == "survey_done"
    # Stage 2 on the first stage-1 predictions.
    h.feed("battery", Battery(boat="b1", t=21.0, voltage_v=25.0, energy_wh=400.0, capacity_wh=500.0))
    sp, centres = _sites(m, np.random.default_rng(0))
    h.feed("sites", sp)
    h.feed("sites", sp)  # a repeat changes nothing
    assert len(h.published["rois"]) == 1 and len(h.published["rois"][0].rois) == 3
    plan2 = h.published["stage2"][0]
    r2 = h.published["route"][-1]
    assert r2.stage == 2 and r2.end == "dock" and r2.route_id > r1.route_id
    assert plan2.route_id == r2.route_id
    assert plan2.energy_wh <= 400.0 * 0.8
    assert sorted([r.roi_id for r in plan2.rois] + plan2.dropped_rois) == [0, 1, 2]
    assert h.published["status"][-1].stage == 2 and h.published["status"][-1].state == "fine_survey"
    # Returning once every planned ROI is behind the boat, done at the dock.
    h.feed("nav", _nav(h, 800.0, r2.route_id, leg=len(r2.waypoints) - 1))
    assert h.published["status"][-1].stage == 3 and h.published["status"][-1].state == "returning"
    assert sorted(h.op.logic.s.roi_done) == sorted(r.roi_id for r in plan2.rois)
    h.feed("nav", _nav(h, 900.0, r2.route_id, mode="docked", done=True, leg=len(r2.waypoints)))
    assert h.published["status"][-1].stage == 4 and h.published["status"][-1].state == "done"
    # State saved on every change (stage 1, survey done, stage 2, returning,
    # done), before what it sends, and it round-trips through msgspec.
    assert [st.state for st in h.states] == ["survey", "survey_done", "fine_survey",
                                             "returning", "done"]
    import msgspec
    blob = msgspec.msgpack.encode(h.states[-1])
    assert msgspec.msgpack.decode(blob, type=Planner.State).stage == 4
    h.stop()


def test_stage2_done_when_the_pilot_docks_on_its_own_return():
    h = Harness(Planner, PARAMS, seed=3, mission=on_demo(3)).start()
    r1 = h.published["route"][0]
    h.feed("nav", _nav(h, 20.0, r1.route_id, done=True, mode="hold"))
    h.feed("battery", Battery(boat="b1", t=21.0, voltage_v=25.0, energy_wh=400.0, capacity_wh=500.0))
    h.feed("sites", _sites(h.op.logic, np.random.default_rng(0))[0])
    r2 = h.published["route"][-1]
    h.feed("nav", _nav(h, 300.0, r2.route_id, leg=1))
    h.feed("nav", _nav(h, 310.0, -1, mode="return"))  # battery low: the pilot heads home
    assert h.published["status"][-1].state == "fine_survey"
    h.feed("nav", _nav(h, 400.0, -1, mode="docked"))
    last = h.published["status"][-1]
    assert last.stage == 4 and last.state == "done" and "docked by the pilot" in last.detail
    h.stop()


def test_wait_for_start_command_and_bad_input_is_counted():
    h = Harness(Planner, {**PARAMS, "autostart_s": None}, mission=on_demo()).start()
    h.advance(5.0)
    assert h.published["route"] == []
    h.feed("sites", _sites(h.op.logic, np.random.default_rng(1))[0])  # before start: ignored
    assert h.published["rois"] == []
    h.feed("command", MissionCommand(boat="b1", t=6.0, action="start"))
    h.feed("command", MissionCommand(boat="b1", t=7.0, action="start"))
    assert len(h.published["route"]) == 1
    h.feed("battery", Battery(boat="b1", t=8.0, voltage_v=1.0, energy_wh=float("nan"), capacity_wh=1.0))
    bad = SitePredictions(boat="b1", t=9.0, model_version=1, stage=1, lat_deg=[1.0, 2.0],
                          lon_deg=[1.0], p_fish=[0.5, 0.5])
    h.feed("sites", bad)
    assert h.op.rejected == {"battery": 1, "sites": 1}
    assert h.published["rois"] == []
    h.stop()


def test_a_navstate_before_the_pilots_first_fix_plans_stage1_from_the_dock():
    # The pilot's NavStates say NaN until its first fix; the planner once
    # planned from NaN, and shapely's nearest point refused the start.
    h = Harness(Planner, {**PARAMS, "autostart_s": None}, mission=on_demo()).start()
    h.feed("nav", _nav(h, 1.0, -1, mode="idle", pos=(float("nan"), float("nan"))))
    h.feed("command", MissionCommand(boat="b1", t=2.0, action="start"))
    assert h.op.rejected == {}
    route = h.published["route"]
    assert len(route) == 1 and route[0].stage == 1
    m = h.op.logic
    first = _route_m(m, route[0])[0]
    assert np.all(np.isfinite(first))
    assert np.hypot(*(first - m.dock_m)) < 60.0  # the zig-zag starts near the dock
    h.stop()


def test_autostart_later():
    h = Harness(Planner, {**PARAMS, "autostart_s": 30.0}, mission=on_demo()).start()
    h.advance(29.0)
    assert h.published["route"] == []
    h.advance(2.0)
    assert len(h.published["route"]) == 1
    h.stop()


def test_replan_when_battery_drops():
    h = Harness(Planner, PARAMS, mission=on_demo()).start()
    m = h.op.logic
    r1 = h.published["route"][0]
    h.feed("nav", _nav(h, 20.0, r1.route_id, done=True, mode="hold"))
    h.feed("battery", Battery(boat="b1", t=21.0, voltage_v=25.0, energy_wh=300.0, capacity_wh=500.0))
    h.feed("sites", _sites(m, np.random.default_rng(2))[0])
    r2 = h.published["route"][-1]
    n_routes = len(h.published["route"])
    # A small drop, as planned: no replan.
    h.feed("battery", Battery(boat="b1", t=30.0, voltage_v=25.0, energy_wh=299.0, capacity_wh=500.0))
    assert len(h.published["route"]) == n_routes
    # Far below the plan: replan from the current position with what is left.
    h.feed("nav", _nav(h, 40.0, r2.route_id, leg=1))
    h.feed("battery", Battery(boat="b1", t=41.0, voltage_v=22.0, energy_wh=40.0, capacity_wh=500.0))
    assert len(h.published["route"]) == n_routes + 1
    r3 = h.published["route"][-1]
    assert r3.route_id > r2.route_id and r3.stage == 2
    assert h.published["stage2"][-1].energy_wh <= 40.0 * 0.8 + 1e-9
    assert "replan" in h.published["status"][-1].detail
    h.stop()


def test_standby_takes_over_without_duplicate_or_missing_route():
    a = Harness(Planner, PARAMS, seed=3, mission=on_demo(3)).start()
    r1 = a.published["route"][0]
    # The active dies right after saving the planned route, before publishing it:
    # the first saved state already holds the route and its status.
    first_saved = a.states[0]
    assert first_saved.route == r1 and first_saved.status == a.published["status"][0]
    b = Harness(Planner, PARAMS, seed=3, mission=on_demo(3))
    b.op.restore(first_saved)
    b.start()
    assert b.published["route"] == [r1]  # sent by the new instance, the same message
    # Taking over from the final state sends the plan in force again, unchanged
    # (for late joiners), and does not re-plan stage 1.
    c = Harness(Planner, PARAMS, seed=3, mission=on_demo(3))
    c.op.restore(a.states[-1])
    c.start()
    assert c.published["route"] == [r1] and c.published["stage1"] == a.published["stage1"]
    assert c.published["status"] == a.published["status"][-1:]
    c.feed("nav", _nav(c, 20.0, r1.route_id, done=True, mode="hold"))
    assert c.published["status"][-1].state == "survey_done"
    assert [r.route_id for r in c.published["route"]] == [r1.route_id]
    for h in (a, b, c):
        h.stop()


def test_turning_points_and_params_validation():
    demo = make_lake("demo", 0)
    m = Mission(PlannerParams(), "b1", demo, seed=0)
    pts_m = [m.water.nearest_safe(p) for p in [(-60, -30), (60, -30), (60, 30)]]
    ll = [tuple(float(v) for v in m.frame.to_geodetic(*p)) for p in pts_m]
    m2 = Mission(PlannerParams(turning_points=ll), "b1", demo, seed=0)
    out = dict(m2.start(0.0))
    assert np.allclose(_route_m(m2, out["route"]), pts_m, atol=1e-3)
    with pytest.raises(ValueError):
        PlannerParams(spacing_m=0)
    with pytest.raises(ValueError):
        PlannerParams(reserve_fraction=1.0)
    with pytest.raises(ValueError, match="turning_points"):
        PlannerParams(turning_points=[(59.91, 10.75)])


def test_the_water_is_the_missions_area_and_area_is_a_part_of_it():
    demo = make_lake("demo", 0)
    m = Mission(PlannerParams(), "b1", demo, seed=0)
    assert m.region.equals(demo.polygon) and np.allclose(m.dock_m, demo.dock_en)
    # ``area``: survey only the eastern half; routes still keep to the whole water.
    e0, n0, e1, n1 = demo.bounds_en
    half = [(0.0, n0), (e1, n0), (e1, n1), (0.0, n1)]
    ll = [tuple(float(v) for v in demo.frame.to_geodetic(*p)) for p in half]
    east = Mission(PlannerParams(area=ll), "b1", demo, seed=0)
    route = _route_m(east, dict(east.start(0.0))["route"])
    assert np.all(route[1:-1, 0] > -east.p.spacing_m)  # the lanes are in the eastern half
    far = [(lat + 1.0, lon) for lat, lon in ll]  # a degree north: not on this lake
    with pytest.raises(ValueError, match="not on the water"):
        Mission(PlannerParams(area=far), "b1", demo, seed=0)
    with pytest.raises(ParamError, match="no survey area declared"):
        Planner.check(Planner.decode_params({}), MissionContext(seed=0))
    with pytest.raises(Exception, match="unknown field `lake`"):
        Planner.decode_params({"lake": "demo"})


def test_after_a_partition_the_planner_adopts_the_plan_that_got_further():
    shore = Harness(Planner, PARAMS, seed=3, mission=on_demo(3)).start()
    r1 = shore.published["route"][0]
    # Cut: the boat's planner takes over from the shore's state, ends the
    # survey and plans stage 2; the shore hears none of it.
    boat = Harness(Planner, PARAMS, seed=3, host="boat", mission=on_demo(3))
    boat.op.restore(shore.states[-1])
    boat.start()
    boat.feed("nav", _nav(boat, 20.0, r1.route_id, done=True, mode="hold"))
    boat.feed("battery", Battery(boat="b1", t=21.0, voltage_v=25.0, energy_wh=400.0,
                                 capacity_wh=500.0))
    boat.feed("sites", _sites(boat.op.logic, np.random.default_rng(0))[0])
    r2 = boat.published["route"][-1]
    assert r2.stage == 2
    # Link back: the shore merges the boat's final state (its own is older), twice.
    final = boat.op.snapshot()
    shore.op.merge(final)
    shore.op.merge(final)
    assert shore.op.logic.s.stage2_route_id == r2.route_id
    # ...and a merge of an older state changes nothing.
    shore.op.merge(shore.states[0])
    assert shore.op.logic.s.stage2_route_id == r2.route_id
    # Then it carries on from the adopted plan: the stage-2 route done ends at the dock.
    shore.feed("nav", _nav(shore, 500.0, r2.route_id, done=True, mode="docked"))
    assert shore.published["status"][-1].stage >= 3
    assert [r.route_id for r in shore.published["route"]] == [r1.route_id]  # no new id


def test_two_instances_planning_at_once_never_share_a_route_id():
    place = ["shore", "boat-1"]
    shore = Harness(Planner, PARAMS, seed=3, host="shore", placement=place, mission=on_demo(3)).start()
    r1 = shore.published["route"][0]
    boat = Harness(Planner, PARAMS, seed=3, host="boat-1", placement=place, mission=on_demo(3))
    boat.op.restore(shore.states[-1])
    boat.start()
    # Both hear the survey end and the sites before they hear each other.
    for h in (shore, boat):
        h.feed("nav", _nav(h, 20.0, r1.route_id, done=True, mode="hold"))
        h.feed("battery", Battery(boat="b1", t=21.0, voltage_v=25.0, energy_wh=400.0,
                                  capacity_wh=500.0))
        h.feed("sites", _sites(h.op.logic, np.random.default_rng(0))[0])
    ids_shore = [r.route_id for r in shore.published["route"]]
    ids_boat = [r.route_id for r in boat.published["route"]]
    assert ids_shore == [1, 3] and ids_boat == [1, 2]  # the boat re-sent route 1 on taking over
    assert shore.published["route"][-1] != boat.published["route"][-1]


def test_what_the_planner_sends_is_stamped_when_sent_and_resent_unchanged():
    # Predictions fitted at t = 100 s reach the planner at t = 500 s (a fit that
    # came late): the ROIs, the stage-2 plan and route say 500, the ROIs keep 100.
    a = Harness(Planner, PARAMS, seed=3, mission=on_demo(3)).start()
    r1 = a.published["route"][0]
    a.jump(20.0)
    a.feed("nav", _nav(a, 20.0, r1.route_id, done=True, mode="hold"))
    a.feed("battery", Battery(boat="b1", t=20.0, voltage_v=25.0, energy_wh=400.0, capacity_wh=500.0))
    sp, _ = _sites(a.op.logic, np.random.default_rng(0))
    a.jump(500.0)
    a.feed("sites", msgspec.structs.replace(sp, t=100.0))
    rois, plan2, r2 = a.published["rois"][-1], a.published["stage2"][-1], a.published["route"][-1]
    assert (rois.t, rois.sites_t) == (500.0, 100.0)
    assert plan2.t == 500.0 and r2.t == 500.0 and a.published["status"][-1].t == 500.0
    # A new instance re-sends exactly what was published (same payloads: stores drop the repeats).
    b = Harness(Planner, PARAMS, seed=3, mission=on_demo(3))
    b.op.restore(a.states[-1])
    b.start()
    assert b.published["rois"] == [rois] and b.published["stage2"] == [plan2]
    assert b.published["route"] == [r2] and b.published["status"] == a.published["status"][-1:]
    for h in (a, b):
        h.stop()


def test_stage1_is_fitted_to_its_share_of_the_battery():
    # The big lake at 30 m lanes needs about 1100 Wh; the battery has 250 Wh.
    params = msgspec.convert({"spacing_m": 30.0, "energy": {"wh_per_m": 0.03}}, PlannerParams)
    m = Mission(params, "b1", make_lake("big", 7), seed=7)
    m.on_battery(Battery(boat="b1", t=0.0, voltage_v=25.0, energy_wh=250.0, capacity_wh=250.0))
    out = dict(m.start(0.0))
    allowed = 0.5 * (250.0 - 0.2 * 250.0)
    assert allowed * 0.5 < out["stage1"].energy_wh <= allowed
    assert "lanes" in out["stage1"].reason and "not 30 m" in out["stage1"].reason
    assert out["status"].detail.endswith(out["stage1"].reason)
    # The demo lake fits as asked: no reason, the spacing asked for.
    m = Mission(params, "b1", make_lake("demo", 7), seed=7)
    m.on_battery(Battery(boat="b1", t=0.0, voltage_v=25.0, energy_wh=250.0, capacity_wh=250.0))
    assert dict(m.start(0.0))["stage1"].reason == ""


def test_the_hotel_load_and_the_battery_before_a_reading_are_the_boats():
    from msgspec.structs import replace

    from operators.domain.boat import load_boat
    from operators.planner.energy import EnergyModel
    demo = make_lake("demo", 0)
    shipped = load_boat()
    big = replace(shipped, power=replace(shipped.power, hotel_load_w=14.0),
                  battery=replace(shipped.battery, capacity_wh=900.0))
    m = Mission(PlannerParams(), "b1", demo, seed=0, description=big)
    assert m.energy_model().hotel_w == 14.0
    assert m.survey_budget_wh() == pytest.approx(900.0 * 0.8)
    # Without a description, the shipped boat's, as mission.boat's default.
    d = Mission(PlannerParams(), "b1", demo, seed=0)
    assert d.energy_model().hotel_w == shipped.power.hotel_load_w
    assert d.survey_budget_wh() == pytest.approx(shipped.battery.capacity_wh * 0.8)
    # Set in the params, they win over the boat's; the reserve is still the
    # boat's capacity's 20 %.
    p = PlannerParams(energy=EnergyModel(hotel_w=3.0), assumed_energy_wh=500.0)
    o = Mission(p, "b1", demo, seed=0, description=big)
    assert o.energy_model().hotel_w == 3.0
    assert o.survey_budget_wh() == pytest.approx(500.0 - 0.2 * 900.0)
    # A reading replaces the assumption.
    m.on_battery(Battery(boat="b1", t=0.0, voltage_v=15.0, energy_wh=500.0, capacity_wh=900.0))
    assert m.survey_budget_wh() == pytest.approx(500.0 - 0.2 * 900.0)


def test_the_planner_operator_plans_for_the_missions_boat(tmp_path):
    from operators.domain.boat import resolve_boat_path
    shipped = resolve_boat_path(None).read_text()
    boat_file = tmp_path / "light.yaml"
    boat_file.write_text(shipped.replace("capacity_wh: 250.0", "capacity_wh: 40.0"))
    mission = MissionContext(name="t", seed=0, area="demo", boat=str(boat_file))
    h = Harness(Planner, params=PARAMS, mission=mission)
    assert h.op.logic.description.battery.capacity_wh == 40.0
    assert h.op.logic.survey_budget_wh() == pytest.approx(32.0)
