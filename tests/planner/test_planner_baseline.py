import numpy as np
import pytest
import shapely
from shapely.geometry import LineString

from oboat.harness import Harness
from oboat.messages import Battery, NavState
from operators.planner.baseline import cut_route_to_budget, plan_lawnmower
from operators.planner.energy import EnergyModel, budget_wh, dock_reserve_slack_wh, route_energy_wh
from operators.planner.mission import PlannerParams
from operators.planner.planner_op import Planner
from operators.planner.water import WaterMap

from .lakes import convex_lake, island_lake, on_demo, star_lake


MODEL = EnergyModel(wh_per_m=0.03, hotel_w=6.0)
SPACING_M = 10.0


def _lake(kind, seed):
    rng = np.random.default_rng(seed)
    poly = {"convex": convex_lake, "star": star_lake, "island": island_lake}[kind](rng)
    water = WaterMap(poly, 5.0)
    # Start and dock on the safe water's boundary (a jetty at the shore).
    dock = np.asarray(water.safe.exterior.interpolate(rng.uniform(0, 1), normalized=True).coords[0]
                      if water.safe.geom_type == "Polygon"
                      else water.safe.geoms[0].exterior.coords[0])
    return poly, water, water.nearest_safe(dock)


def _lane_gaps(plan, water):
    """Distance from a grid of safe-water points to the flown route, metres."""
    minx, miny, maxx, maxy = water.safe.bounds
    xs, ys = np.meshgrid(np.arange(minx, maxx, 4.0), np.arange(miny, maxy, 4.0))
    pts = shapely.points(xs.ravel(), ys.ravel())
    inside = shapely.contains(water.safe.buffer(-SPACING_M), pts)
    return shapely.distance(LineString(plan.waypoints_m), pts[inside])


@pytest.mark.parametrize("kind,seed", [("convex", 1), ("star", 2), ("island", 3), ("star", 4)])
def test_unlimited_budget_covers_the_lake_uniformly_and_ends_at_dock(kind, seed):
    poly, water, dock = _lake(kind, seed)
    plan = plan_lawnmower(water.water, water, dock, dock, SPACING_M, MODEL, 1e9)
    assert plan.fits and plan.covered_fraction == 1.0
    assert np.allclose(plan.waypoints_m[0], dock) and np.allclose(plan.waypoints_m[-1], dock)
    assert LineString(plan.waypoints_m).within(water.water)
    # Uniform coverage: no point of the interior is farther than about half a
    # lane spacing from the route (lanes are spacing_m apart).
    gaps = _lane_gaps(plan, water)
    assert gaps.max() <= 0.5 * SPACING_M + 1.0
    assert plan.energy_wh == pytest.approx(route_energy_wh(plan.waypoints_m, MODEL))


@pytest.mark.parametrize("seed", range(6))
def test_tight_budget_cuts_route_within_budget_and_ends_at_dock(seed):
    kind = ["convex", "star", "island"][seed % 3]
    poly, water, dock = _lake(kind, seed + 10)
    full = plan_lawnmower(water.water, water, dock, dock, SPACING_M, MODEL, 1e9)
    rng = np.random.default_rng(seed)
    budget = full.energy_wh * rng.uniform(0.2, 0.8)
    plan = plan_lawnmower(water.water, water, dock, dock, SPACING_M, MODEL, budget)
    assert plan.fits
    assert plan.energy_wh <= budget + 1e-9
    assert 0.0 < plan.covered_fraction < 1.0
    assert np.allclose(plan.waypoints_m[-1], dock)
    assert LineString(plan.waypoints_m).within(water.water)
    # From anywhere on the route the dock stays reachable within the budget.
    assert dock_reserve_slack_wh(plan.waypoints_m, dock, MODEL, budget, water) >= -1e-6
    # The cut is not wasteful: the budget is nearly used up.
    assert plan.energy_wh >= 0.9 * budget
    assert plan.flown_length_m < full.flown_length_m
    # A larger budget never flies less of the zig-zag.
    more = plan_lawnmower(water.water, water, dock, dock, SPACING_M, MODEL, budget * 1.2)
    assert more.flown_length_m >= plan.flown_length_m - 1e-6


def test_budget_below_the_way_home_only_goes_home():
    poly, water, dock = _lake("convex", 5)
    far = water.nearest_safe(np.array(poly.centroid.coords[0]))
    route = np.vstack([far, far + [30.0, 0.0]])
    wps, flown, fits = cut_route_to_budget(route, dock, water, MODEL, 1e-3)
    assert not fits and flown == 0.0
    assert np.allclose(wps[0], far) and np.allclose(wps[-1], dock)
    with pytest.raises(ValueError):
        cut_route_to_budget(np.zeros((0, 2)), dock, water, MODEL, 10.0)
    with pytest.raises(ValueError):
        plan_lawnmower(water.water, water, dock, dock, SPACING_M, MODEL, -1.0)


def _nav(h, t, route_id, *, done=False, mode="follow"):
    f = h.op.logic.frame
    return NavState(boat="b1", t=t, lat_deg=f.lat0_deg, lon_deg=f.lon0_deg, heading_deg=0.0,
                    speed_mps=1.0, mode=mode, route_id=route_id, leg_index=0, route_done=done)


def test_lawnmower_mode_protocol():
    h = Harness(Planner, {"mode": "lawnmower", "lawnmower_spacing_m": 10.0,
                          "energy": {"wh_per_m": 0.03}}, seed=7, mission=on_demo(7)).start()
    h.advance(3.0)
    # No battery reading yet: the budget would be a guess, so nothing is planned.
    assert not h.published["route"]
    h.feed("battery", Battery(boat="b1", t=3.0, voltage_v=25.0, energy_wh=100.0, capacity_wh=250.0))
    h.advance(2.0)
    (route,) = h.published["route"]
    plan = h.published["stage1"][0]
    assert route.stage == 1 and route.end == "dock" and plan.route_id == route.route_id
    assert plan.energy_wh <= budget_wh(100.0, 0.2) + 1e-9
    m = h.op.logic
    last = m.to_local([(route.waypoints[-1].lat_deg, route.waypoints[-1].lon_deg)])[0]
    assert np.hypot(*(last - m.dock_m)) < 1e-3
    assert [s.state for s in h.published["status"]] == ["survey"]
    # Stage-1 predictions never start a stage 2 in this mode.
    h.feed("nav", _nav(h, 50.0, route.route_id))
    assert len(h.published["status"]) == 1
    h.feed("nav", _nav(h, 900.0, route.route_id, done=True, mode="docked"))
    st = [(s.stage, s.state) for s in h.published["status"]]
    assert st == [(1, "survey"), (1, "survey_done"), (4, "done")]
    assert h.published["rois"][0].rois == [] and not h.published["stage2"]
    h.feed("nav", _nav(h, 901.0, route.route_id, done=True, mode="docked"))
    assert len(h.published["status"]) == 3
    h.stop()


def test_lawnmower_done_when_the_pilot_docks_on_a_low_battery():
    h = Harness(Planner, {"mode": "lawnmower", "lawnmower_spacing_m": 10.0,
                          "energy": {"wh_per_m": 0.03}}, seed=7, mission=on_demo(7)).start()
    h.feed("battery", Battery(boat="b1", t=3.0, voltage_v=25.0, energy_wh=100.0, capacity_wh=250.0))
    h.advance(2.0)
    (route,) = h.published["route"]
    h.feed("nav", _nav(h, 50.0, route.route_id))
    h.feed("nav", _nav(h, 60.0, -1, mode="return"))
    h.feed("nav", _nav(h, 90.0, -1, mode="docked"))
    assert [(s.stage, s.state) for s in h.published["status"]][-1] == (4, "done")
    assert h.published["rois"][0].rois == []  # the habitat model still gets its final step
    h.stop()


def test_default_mode_is_coarse_to_fine_and_mode_is_validated():
    assert PlannerParams().mode == "coarse_to_fine"
    with pytest.raises(ValueError):
        PlannerParams(mode="spiral")
    with pytest.raises(ValueError):
        PlannerParams(lawnmower_spacing_m=0.0)
    # Default behaviour: stage 1 waits battery_wait_s for a battery reading, then
    # starts on the assumed energy; a reading ends the wait at once.
    h = Harness(Planner, {"spacing_m": 25.0}, mission=on_demo()).start()
    h.advance(9.0)
    assert h.published["route"] == []
    h.advance(2.0)
    assert h.published["route"][0].end == "hold"
    h.stop()
    h = Harness(Planner, {"spacing_m": 25.0}, mission=on_demo()).start()
    h.jump(2.0)
    h.feed("battery", Battery(boat="b1", t=2.0, voltage_v=25.0, energy_wh=250.0, capacity_wh=250.0))
    assert [r.end for r in h.published["route"]] == ["hold"]
    h.stop()
