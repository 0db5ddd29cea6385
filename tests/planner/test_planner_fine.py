import itertools

import numpy as np
import pytest
from shapely.geometry import LineString, Polygon

from operators.planner.energy import (EnergyModel, budget_wh, cumulative_energy_wh,
                                      dock_reserve_slack_wh, route_energy_wh)
from operators.planner.fine import (multipass_patterns, pass_order, plan_fine_survey,
                                    strip_patterns)
from operators.planner.roi import RegionOfInterest
from operators.planner.selection import path_energy_wh, select_by_value
from operators.planner.water import WaterMap

from .lakes import island_lake

MODEL = EnergyModel(hotel_w=6.0)


def test_energy_model_terms():
    m = EnergyModel(speed_mps=2.0, wh_per_m=0.01, wh_per_turn_deg=0.1, hotel_w=36.0)
    assert m.wh_per_m_total == pytest.approx(0.01 + 36.0 / 7200.0)
    square = np.array([(0, 0), (100, 0), (100, 100), (0, 100)], float)
    # 300 m plus two 90 degree turns.
    assert route_energy_wh(square, m) == pytest.approx(300 * m.wh_per_m_total + 2 * 90 * 0.1)
    c = cumulative_energy_wh(square, m)
    assert np.all(np.diff(c) > 0) and c[0] == 0
    assert budget_wh(100.0, 0.2) == pytest.approx(80.0)
    # The reserve is a fraction of the capacity: the same 50 Wh at any charge.
    assert budget_wh(250.0, 0.2, capacity_wh=250.0) == pytest.approx(200.0)
    assert budget_wh(104.0, 0.2, capacity_wh=250.0) == pytest.approx(54.0)
    assert budget_wh(40.0, 0.2, capacity_wh=250.0) == 0.0
    assert budget_wh(100.0, 0.2, capacity_wh=0.0) == pytest.approx(80.0)  # capacity unknown
    with pytest.raises(ValueError):
        budget_wh(100.0, 1.0)
    with pytest.raises(ValueError):
        EnergyModel(speed_mps=0.0)


def _roi(i, x, y, r=30.0, v=1.0):
    return RegionOfInterest(i, np.array([x, y], float), r, v, 5)


def test_strip_pattern_shape():
    lake = Polygon([(0, 0), (500, 0), (500, 500), (0, 500)])
    water = WaterMap(lake, 5.0)
    pats = strip_patterns(_roi(0, 250, 250, 40.0), water, MODEL, n_strips=8, n_orientations=4)
    assert len(pats) == 16
    for p in pats:
        assert p.lane.sum() == 8
        assert np.all(np.hypot(*(p.points_m - (250, 250)).T) <= 40.0 + 1e-6)
        lanes = np.diff(p.points_m, axis=0)[p.lane]
        ang = np.degrees(np.arctan2(lanes[:, 1], lanes[:, 0])) % 180
        assert np.allclose(ang, ang[0], atol=1e-6)
    # A ROI half on land keeps only its strips in water.
    pats = strip_patterns(_roi(0, 10, 250, 40.0), water, MODEL)
    assert pats and all(LineString(p.points_m).within(lake) for p in pats)


def _brute_value(edge, node, value, budget, start, end):
    inner = [i for i in range(len(edge)) if i not in (start, end)]
    best = (0.0, -path_energy_wh(edge, node, [start, end]))
    for k in range(1, len(inner) + 1):
        for sub in itertools.combinations(inner, k):
            v = value[list(sub)].sum()
            if v < best[0] - 1e-12:
                continue
            cost = min(path_energy_wh(edge, node, [start, *p, end]) for p in itertools.permutations(sub))
            if cost <= budget + 1e-9 and (v, -cost) > best:
                best = (v, -cost)
    return best


@pytest.mark.parametrize("seed", range(8))
def test_selection_exact_is_optimal(seed):
    rng = np.random.default_rng(seed)
    n = 6
    pts = rng.uniform(0, 1000, (n + 2, 2))
    edge = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1)) * 0.02
    node = np.r_[0, rng.uniform(5, 20, n), 0]
    value = np.r_[0, rng.uniform(0, 10, n), 0]
    budget = rng.uniform(20, 80)
    path = select_by_value(edge, node, value, budget, 0, n + 1)
    v, negc = _brute_value(edge, node, value, budget, 0, n + 1)
    assert path_energy_wh(edge, node, path) <= budget + 1e-9
    assert value[path[1:-1]].sum() == pytest.approx(v)


@pytest.mark.parametrize("seed", range(4))
def test_selection_heuristic_respects_budget_and_beats_tail_cut(seed):
    rng = np.random.default_rng(100 + seed)
    n = 30
    pts = rng.uniform(0, 2000, (n + 2, 2))
    edge = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1)) * 0.02
    node = np.r_[0, rng.uniform(5, 20, n), 0]
    value = np.r_[0, rng.exponential(5, n), 0]
    budget = 150.0
    path = select_by_value(edge, node, value, budget, 0, n + 1, seed=seed)
    assert path[0] == 0 and path[-1] == n + 1 and len(set(path)) == len(path)
    assert path_energy_wh(edge, node, path) <= budget + 1e-9
    # Tail cut: the full tour in TSP order, truncated where the budget would break.
    full = select_by_value(edge, node, value, 1e9, 0, n + 1, seed=seed)
    tail = [0]
    for i in full[1:-1]:
        if path_energy_wh(edge, node, tail + [i, n + 1]) <= budget:
            tail.append(i)
        else:
            break
    assert value[path[1:-1]].sum() >= value[tail[1:]].sum()


def test_value_beats_tail_on_constructed_case():
    # ROIs along a line east of the dock; the valuable one is the farthest.
    lake = Polygon([(-50, -100), (1700, -100), (1700, 100), (-50, 100)])
    water = WaterMap(lake, 5.0)
    xs = [100, 150, 200, 250, 1500]
    rois = [_roi(i, x, 0, 10, v) for i, (x, v) in enumerate(zip(xs, [1, 1, 1, 1, 10]))]
    dock = (0.0, 0.0)
    plan_all = plan_fine_survey(dock, dock, rois, water, MODEL, 1e6)
    assert sorted(plan_all.visited) == [0, 1, 2, 3, 4]
    only_far = plan_fine_survey(dock, dock, rois[4:], water, MODEL, 1e6).energy_wh
    budget = only_far * 1.01
    plan = plan_fine_survey(dock, dock, rois, water, MODEL, budget)
    assert 4 in plan.visited and plan.energy_wh <= budget
    # Cutting the tail of the outbound tour keeps the four cheap ROIs (value 4)
    # and loses the far one (value 10).
    near = plan_fine_survey(dock, dock, rois[:4], water, MODEL, 1e6).energy_wh
    assert near <= budget
    assert sum(rois[i].value for i in plan.visited) >= 10


def _island_case(rng, n_rois: int, max_radius_m: float):
    """A 600 m island lake and ``n_rois`` ROIs centred in its water."""
    lake = island_lake(rng, 600.0)
    water = WaterMap(lake, 5.0)
    rois = []
    while len(rois) < n_rois:
        c = rng.uniform(20, [580, 400])
        if water.contains_point(c):
            rois.append(_roi(len(rois), *c, rng.uniform(15, max_radius_m), rng.uniform(0.1, 5)))
    return lake, water, rois


@pytest.mark.parametrize("seed", range(6))
def test_fine_plan_budget_reserve_and_water(seed):
    rng = np.random.default_rng(seed)
    lake, water, rois = _island_case(rng, 7, 50.0)
    dock = water.nearest_safe((10, 10))
    start = water.nearest_safe(rng.uniform(20, [580, 400]))
    full = plan_fine_survey(start, dock, rois, water, MODEL, 1e6, seed=seed)
    budget = full.energy_wh * rng.uniform(0.2, 0.9)
    plan = plan_fine_survey(start, dock, rois, water, MODEL, budget, seed=seed)
    assert plan.fits and plan.energy_wh <= budget + 1e-9
    assert plan.energy_wh == pytest.approx(route_energy_wh(plan.waypoints_m, MODEL))
    assert dock_reserve_slack_wh(plan.waypoints_m, dock, MODEL, budget, water) >= -1e-6
    assert sorted(plan.visited + plan.dropped) == list(range(7))
    line = LineString(plan.waypoints_m)
    assert line.within(lake) and line.distance(lake.boundary) >= 5.0 - 1e-6
    assert np.allclose(plan.waypoints_m[0], start) and np.allclose(plan.waypoints_m[-1], dock)
    # Every strip lies in a visited ROI (strips on land or split by an island vary their count).
    mids = (plan.waypoints_m[:-1] + plan.waypoints_m[1:])[plan.lane] / 2
    for m in mids:
        assert any(np.hypot(*(m - rois[i].centre_m)) <= rois[i].radius_m + 1e-6 for i in plan.visited)
    assert len(mids) >= len(plan.visited)


def test_nothing_fits():
    lake = Polygon([(0, 0), (500, 0), (500, 500), (0, 500)])
    water = WaterMap(lake, 5.0)
    plan = plan_fine_survey((400, 400), (20, 20), [_roi(0, 250, 250)], water, MODEL, 0.5)
    assert plan.visited == [] and plan.dropped == [0] and not plan.fits


def test_pass_order_bisects_and_never_repeats():
    assert pass_order(4, 1) == [0]
    assert pass_order(4, 2) == [0, 2]        # then across: 90 degrees
    assert pass_order(4, 3) == [0, 2, 1]     # then 45 degrees
    assert pass_order(4, 9) == [0, 2, 1, 3]  # no more passes than directions
    for n in range(1, 9):
        for k in range(1, 10):
            out = pass_order(n, k)
            assert len(out) == min(n, k) and len(set(out)) == len(out)
            assert all(0 <= o < n for o in out)


def test_multipass_patterns_cross_the_first_pass():
    lake = Polygon([(0, 0), (500, 0), (500, 500), (0, 500)])
    water = WaterMap(lake, 5.0)
    single = strip_patterns(_roi(0, 250, 250, 40.0), water, MODEL, n_strips=8, n_orientations=4)
    double = multipass_patterns(single, 2, 4, water, MODEL)
    assert len(double) == len(single)
    for one, two in zip(single, double):
        assert two.lane.sum() == 16 and two.orientation == one.orientation
        assert np.allclose(two.points_m[:len(one.points_m)], one.points_m)
        assert two.energy_wh == pytest.approx(route_energy_wh(two.points_m, MODEL))
        assert two.energy_wh > one.energy_wh
        assert np.all(np.hypot(*(two.points_m - (250, 250)).T) <= 40.0 + 1e-6)
        lanes = np.diff(two.points_m, axis=0)[two.lane]
        ang = np.degrees(np.arctan2(lanes[:, 1], lanes[:, 0])) % 180
        # The first eight strips one way, the next eight at 90 degrees to them.
        assert np.allclose(ang[:8], ang[0], atol=1e-6)
        assert np.allclose((ang[8:] - ang[0]) % 180, 90.0, atol=1e-6)
    assert multipass_patterns(single, 1, 4, water, MODEL) is single


@pytest.mark.parametrize("seed", range(4))
def test_extra_passes_spend_the_budget_left(seed):
    rng = np.random.default_rng(100 + seed)
    lake, water, rois = _island_case(rng, 5, 40.0)
    dock = water.nearest_safe((10, 10))
    one = plan_fine_survey(dock, dock, rois, water, MODEL, 1e6, seed=seed)
    assert one.passes == {i: 1 for i in one.visited}
    # Room for about one more pass over each ROI: every visited ROI stays
    # visited, the route grows, and the budget still holds.
    budget = one.energy_wh * rng.uniform(1.3, 1.8)
    more = plan_fine_survey(dock, dock, rois, water, MODEL, budget, seed=seed, max_passes=3)
    assert more.visited == one.visited
    assert one.energy_wh < more.energy_wh <= budget + 1e-9
    assert more.energy_wh == pytest.approx(route_energy_wh(more.waypoints_m, MODEL))
    assert dock_reserve_slack_wh(more.waypoints_m, dock, MODEL, budget, water) >= -1e-6
    assert set(more.passes) == set(more.visited)
    assert all(1 <= k <= 3 for k in more.passes.values()) and max(more.passes.values()) >= 2
    assert more.lane.sum() > one.lane.sum()
    line = LineString(more.waypoints_m)
    assert line.within(lake) and line.distance(lake.boundary) >= 5.0 - 1e-6
    # With no limit on energy every ROI gets three passes; with none left, one.
    full = plan_fine_survey(dock, dock, rois, water, MODEL, 1e6, seed=seed, max_passes=3)
    assert set(full.passes.values()) == {3}
    tight = plan_fine_survey(dock, dock, rois, water, MODEL, one.energy_wh + 1e-6, seed=seed,
                             max_passes=3)
    # The selection prices ROIs from their centres and may leave one out at
    # this budget; the priced route then takes it back, before any extra pass.
    assert sorted(tight.visited) == sorted(one.visited)
    assert set(tight.passes.values()) == {1} and tight.energy_wh <= one.energy_wh + 1e-6
    with pytest.raises(ValueError):
        plan_fine_survey(dock, dock, rois, water, MODEL, 1e6, max_passes=0)
