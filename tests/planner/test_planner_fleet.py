import numpy as np
import pytest
import shapely
from shapely.geometry import LineString

from operators.planner.energy import EnergyModel, route_energy_wh
from operators.planner.fleet import (BoatTask, assign_rois, plan_fleet_coverage,
                                     reassign_coverage, reassign_rois, split_equal_area)
from operators.planner.roi import RegionOfInterest
from operators.planner.water import WaterMap

from .lakes import island_lake, star_lake

MODEL = EnergyModel(hotel_w=6.0)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n", [2, 3])
def test_split_equal_area(seed, n):
    rng = np.random.default_rng(seed)
    lake = star_lake(rng) if seed % 2 else island_lake(rng)
    parts = split_equal_area(lake, n, float(rng.uniform(0, 180)))
    areas = np.array([p.area for p in parts])
    assert np.allclose(areas, lake.area / n, rtol=1e-6)
    assert shapely.union_all(parts).symmetric_difference(lake).area < 1e-6 * lake.area


def test_fleet_coverage_covers_lake_and_stays_in_water():
    rng = np.random.default_rng(1)
    lake = island_lake(rng, 500.0)
    water = WaterMap(lake, 5.0)
    starts = [water.nearest_safe(p) for p in [(10, 10), (490, 10), (250, 340)]]
    plans = plan_fleet_coverage(lake, water, starts, 20.0)
    assert len(plans) == 3
    lengths = [p.length_m for p in plans]
    assert max(lengths) < 1.6 * min(lengths)  # balanced work
    union = shapely.union_all([LineString(p.waypoints_m).buffer(15.0) for p in plans])
    assert union.intersection(water.safe).area / water.safe.area >= 0.98
    for p in plans:
        assert LineString(p.waypoints_m).within(lake)
    # Boat 2 is lost half way: the others take its remaining lanes.
    lost, leg = 2, len(plans[2].waypoints_m) // 2
    ends = [p.waypoints_m[-1] for p in plans]
    extra = reassign_coverage(plans, lost, leg, ends, water)
    assert len(extra[lost]) == 0
    rest = plans[lost].waypoints_m[leg:]
    got = np.vstack([e for e in extra if len(e)])
    for q in rest:  # every unfinished waypoint is flown by someone
        assert np.min(np.hypot(*(got - q).T)) < 1e-6
    for b, e in enumerate(extra):
        if len(e):
            assert np.allclose(e[0], ends[b])
            assert LineString(e).within(lake)


def _rois(rng, water, n):
    out = []
    while len(out) < n:
        c = rng.uniform(20, [480, 330])
        if water.contains_point(c):
            out.append(RegionOfInterest(len(out), c, float(rng.uniform(10, 25)),
                                        float(rng.uniform(0.5, 5)), 5))
    return out


def test_vrp_shares_rois_within_each_budget_and_reassigns_lost_boat():
    rng = np.random.default_rng(2)
    lake = island_lake(rng, 500.0)
    water = WaterMap(lake, 5.0)
    rois = _rois(rng, water, 12)
    dock = water.nearest_safe((10, 10))
    boats = [BoatTask("b1", dock, dock, 40.0), BoatTask("b2", water.nearest_safe((490, 10)), dock, 25.0),
             BoatTask("b3", water.nearest_safe((250, 330)), dock, 60.0)]
    plans = assign_rois(boats, rois, water, MODEL, time_limit_s=0.5)
    seen = []
    for b in boats:
        p = plans[b.boat]
        assert p.energy_wh <= b.budget_wh + 1e-9
        assert p.energy_wh == pytest.approx(route_energy_wh(p.waypoints_m, MODEL))
        assert np.allclose(p.waypoints_m[0], b.start_m) and np.allclose(p.waypoints_m[-1], b.dock_m)
        assert LineString(p.waypoints_m).within(lake)
        seen += p.visited
    assert len(seen) == len(set(seen)) and len(seen) >= 3
    dropped = plans["b1"].dropped
    assert sorted(seen + dropped) == list(range(12))
    # b3 is lost after visiting its first ROI; the others re-share the rest.
    done = set(plans["b3"].visited[:1])
    now = [BoatTask(b.boat, b.start_m, b.dock_m, b.budget_wh * 0.8) for b in boats]
    again = reassign_rois(now, rois, done, "b3", water, MODEL, time_limit_s=0.5)
    assert set(again) == {"b1", "b2"}
    redo = [i for p in again.values() for i in p.visited]
    assert not set(redo) & done
    lost_rest = set(plans["b3"].visited[1:])
    if lost_rest:
        # With more budget for survivors, everything of the lost boat gets picked up.
        rich = [BoatTask(b.boat, b.start_m, b.dock_m, 1e4) for b in boats]
        full = reassign_rois(rich, rois, done, "b3", water, MODEL, time_limit_s=0.5)
        assert lost_rest <= {i for p in full.values() for i in p.visited}
