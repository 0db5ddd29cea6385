import numpy as np
import pytest
from shapely.geometry import LineString, Polygon

from operators.planner.coverage import plan_coverage, plan_coverage_within, plan_turning_points
from operators.planner.water import WaterMap

from .lakes import convex_lake, island_lake, star_lake

SPACING = 20.0
MARGIN = 5.0


def _check_route(lake, water, plan, spacing=SPACING):
    line = LineString(plan.waypoints_m)
    # Never on land, and never closer to land than the margin.
    assert line.within(lake)
    assert line.distance(lake.boundary) >= MARGIN - 1e-6
    covered = line.buffer(spacing / 2 + MARGIN).intersection(water.safe).area
    return covered / water.safe.area


@pytest.mark.parametrize("shape", ["convex", "star", "islands"])
@pytest.mark.parametrize("seed", range(4))
def test_coverage_covers_and_stays_in_water(shape, seed):
    rng = np.random.default_rng(seed)
    lake = {"convex": convex_lake, "star": star_lake, "islands": island_lake}[shape](rng)
    water = WaterMap(lake, MARGIN)
    start = water.nearest_safe(np.asarray(lake.exterior.coords[0]))
    plan = plan_coverage(lake, water, SPACING, start_m=start)
    assert plan.skipped_cells == 0
    assert len(plan.lane) == len(plan.waypoints_m) - 1
    assert plan.lane.any()
    assert _check_route(lake, water, plan) >= 0.98
    assert plan.length_m == pytest.approx(LineString(plan.waypoints_m).length)


def test_lanes_are_parallel_and_spaced():
    lake = Polygon([(0, 0), (300, 0), (300, 200), (0, 200)])
    water = WaterMap(lake, MARGIN)
    plan = plan_coverage(lake, water, SPACING, direction_deg=0.0)
    legs = np.diff(plan.waypoints_m, axis=0)[plan.lane]
    assert np.allclose(legs[:, 1], 0.0)  # east-west lanes
    ys = np.unique(np.round(plan.waypoints_m[1:][plan.lane][:, 1], 6))
    assert np.allclose(np.diff(ys), SPACING)
    assert len(ys) == int(np.ceil((200 - 2 * MARGIN) / SPACING))


def test_default_direction_follows_the_long_side():
    # A long thin lake tilted by 30 degrees: lanes along it need the fewest turns.
    base = np.array([(0, 0), (1000, 0), (1000, 120), (0, 120)], float)
    th = np.radians(30)
    rot = base @ np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
    lake = Polygon(rot)
    plan = plan_coverage(lake, WaterMap(lake, MARGIN), SPACING)
    # Along the lake (a lane across it would make ~50 lanes); the estimate may
    # tilt a degree when ragged lane ends shorten the route.
    assert plan.direction_deg == pytest.approx(30.0, abs=1.5)
    assert plan.n_lanes <= 7


def test_transit_around_an_island_stays_in_water():
    # Two survey blocks either side of a long island force transits around it.
    lake = Polygon([(0, 0), (400, 0), (400, 300), (0, 300)], [[(150, 40), (250, 40), (250, 260), (150, 260)]])
    water = WaterMap(lake, MARGIN)
    plan = plan_coverage(lake, water, SPACING, direction_deg=90.0, start_m=(10, 10))
    assert _check_route(lake, water, plan) >= 0.98
    assert (~plan.lane).any()


def test_turning_points_validated():
    lake = Polygon([(0, 0), (300, 0), (300, 300), (0, 300)], [[(100, 100), (200, 100), (200, 200), (100, 200)]])
    water = WaterMap(lake, MARGIN)
    pts = [(20, 20), (280, 20), (280, 280), (20, 280), (20, 20)]
    plan = plan_turning_points(pts, water)
    assert np.allclose(plan.waypoints_m, pts)
    assert plan.lane.all()
    # A leg across the island is detoured around it, in water.
    plan = plan_turning_points([(50, 150), (250, 150)], water)
    assert len(plan.waypoints_m) > 2 and not plan.lane.any()
    assert LineString(plan.waypoints_m).within(lake)
    with pytest.raises(ValueError, match="turning point 1"):
        plan_turning_points([(20, 20), (150, 150)], water)
    with pytest.raises(ValueError, match="turning point 0"):
        plan_turning_points([(1, 1), (20, 20)], water)
    with pytest.raises(ValueError):
        plan_turning_points([(20, 20)], water)


def test_bad_spacing_and_margin():
    lake = Polygon([(0, 0), (30, 0), (30, 30), (0, 30)])
    with pytest.raises(ValueError, match="spacing_m"):
        plan_coverage(lake, WaterMap(lake, 1.0), 0.0)
    with pytest.raises(ValueError, match="margin"):
        WaterMap(lake, 20.0)


@pytest.mark.parametrize("shape", ["convex", "star", "islands"])
@pytest.mark.parametrize("seed", range(3))
def test_coverage_within_a_budget_widens_the_lanes_only_as_much_as_it_must(shape, seed):
    rng = np.random.default_rng(100 + seed)
    lake = {"convex": convex_lake, "star": star_lake, "islands": island_lake}[shape](rng)
    water = WaterMap(lake, MARGIN)
    start = water.nearest_safe(np.asarray(lake.exterior.coords[0]))

    def length_of(wps):  # 1 "Wh" per metre, so the budget is a length
        return LineString(wps).length

    full = plan_coverage(lake, water, SPACING, start_m=start)
    # Enough energy: the plan asked for, unchanged.
    plan, used, spacing = plan_coverage_within(lake, water, SPACING, length_of, full.length_m + 1,
                                               start_m=start)
    assert spacing == SPACING and np.array_equal(plan.waypoints_m, full.waypoints_m)
    # A third of it: wider lanes, within the budget, still in the water, still covering the lake.
    budget = full.length_m / 3
    plan, used, spacing = plan_coverage_within(lake, water, SPACING, length_of, budget,
                                               start_m=start)
    assert used <= budget and used == pytest.approx(plan.length_m)
    assert spacing > SPACING
    assert used > budget / 3  # not widened far beyond what the budget asked
    assert _check_route(lake, water, plan, spacing) > 0.9
