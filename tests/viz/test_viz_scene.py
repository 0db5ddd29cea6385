"""Scene conversions: frames, headings, circles, colours, track interpolation, clouds."""

import math

import numpy as np
import pytest

from oboat.messages import ProbabilityMap, Roi, WaterSample, Waypoint
from operators.geodesy import LocalFrame
from operators.viz import scene

FR = LocalFrame(59.91, 10.75)


@pytest.mark.parametrize("seed", range(3))
def test_route_points_invert_the_frame(seed):
    rng = np.random.default_rng(seed)
    en = rng.uniform(-500, 500, (20, 2))
    lat, lon = FR.to_geodetic(en[:, 0], en[:, 1])
    pts = scene.route_points(FR, [Waypoint(float(a), float(b)) for a, b in zip(lat, lon)])
    assert np.allclose(pts, en, atol=1e-6)
    assert scene.route_points(FR, []).shape == (0, 2)


@pytest.mark.parametrize("hdg,want", [(0, (0, 1)), (90, (1, 0)), (180, (0, -1)), (270, (-1, 0)), (45, (0.7071, 0.7071))])
def test_heading_vector_is_compass(hdg, want):
    assert np.allclose(scene.heading_vector(hdg, 2.0), np.array(want) * 2.0, atol=1e-4)


@pytest.mark.parametrize("seed", range(3))
def test_circle_points_lie_on_the_circle_and_close(seed):
    rng = np.random.default_rng(seed)
    c, r = rng.uniform(-100, 100, 2), rng.uniform(0.5, 50)
    pts = scene.circle_points(c, r, 48)
    assert pts.shape == (49, 2)
    assert np.allclose(np.hypot(*(pts - c).T), r)
    assert np.array_equal(pts[0], pts[-1])
    with pytest.raises(ValueError):
        scene.circle_points(c, -1.0)


def test_roi_strips_are_centred_on_their_roi():
    lat, lon = FR.to_geodetic(30.0, -20.0)
    strips, labels = scene.roi_strips(FR, [Roi(roi_id=4, lat_deg=float(lat), lon_deg=float(lon), radius_m=5.0)])
    assert labels == ["roi 4"]
    assert np.allclose(strips[0][:-1].mean(axis=0), [30.0, -20.0], atol=1e-6)


def test_colors_map_the_range_and_grey_nan():
    c = scene.colors_for([0.0, 0.5, 1.0, float("nan")], cmap="viridis")
    assert c.dtype == np.uint8 and c.shape == (4, 4)
    assert tuple(c[3]) == (128, 128, 128, 255)
    from matplotlib import colormaps
    assert np.allclose(c[0, :3], np.array(colormaps["viridis"](0.0)[:3]) * 255, atol=1)
    assert np.allclose(c[2, :3], np.array(colormaps["viridis"](1.0)[:3]) * 255, atol=1)
    # Fixed limits clip; a constant input is the middle colour.
    assert np.array_equal(scene.colors_for([5.0], 0, 1)[0], c[2])
    assert np.array_equal(scene.colors_for([3.0, 3.0])[0], scene.colors_for([0.5], 0, 1)[0])
    assert np.array_equal(scene.colors_for([float("nan")])[0], scene.GREY)


def test_water_value_reads_none_as_nan_and_rejects_unknown_params():
    s = WaterSample(boat="b1", t=0.0, ph=7.5)
    assert scene.water_value(s, "ph") == 7.5 and math.isnan(scene.water_value(s, "do_mgl"))
    with pytest.raises(KeyError, match="unknown water parameter"):
        scene.water_value(s, "salinity")


@pytest.mark.parametrize("seed", range(4))
def test_interpolation_is_exact_on_a_straight_constant_speed_track(seed):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 100, 40))
    v, p0 = rng.normal(0, 2, 2), rng.normal(0, 50, 2)
    en = p0 + t[:, None] * v
    perm = rng.permutation(len(t))  # fixes may arrive out of order
    tq = rng.uniform(t[0], t[-1], 30)
    got = scene.interpolate_positions(t[perm], en[perm], tq, max_gap_s=1e9)
    assert np.allclose(got, p0 + tq[:, None] * v)


def test_interpolation_refuses_outside_and_across_gaps():
    t = np.array([0.0, 1.0, 2.0, 20.0, 21.0])
    en = np.column_stack([t, -t])
    got = scene.interpolate_positions(t, en, [-0.5, 0.0, 1.5, 10.0, 21.0, 21.5], max_gap_s=5.0)
    assert np.isnan(got[0]).all() and np.isnan(got[3]).all() and np.isnan(got[5]).all()
    assert np.allclose(got[[1, 2, 4]], [[0, 0], [1.5, -1.5], [21, -21]])
    assert np.isnan(scene.interpolate_positions([], np.zeros((0, 2)), [1.0])).all()


def test_position_history_keeps_order_and_bounds():
    h = scene.PositionHistory(max_len=5, max_gap_s=2.0)
    assert h.at(0.0) is None
    for t in [0.0, 2.0, 1.0, 3.0, 4.0, 5.0]:  # 1.0 arrives late
        h.add(t, t * 10, 0.0)
    assert h.last_t == 5.0
    assert np.allclose(h.at(1.5), [15.0, 0.0])
    assert h.at(0.5) is None  # t=0 was dropped by max_len
    assert h.at(9.0) is None


def test_probability_map_points_follow_the_grid_convention():
    lat0, lon0 = FR.to_geodetic(100.0, 50.0)  # a map in its own frame, 100 m E / 50 m N of ours
    pm = ProbabilityMap(boat="b1", t=0.0, roi_id=1, lat0_deg=float(lat0), lon0_deg=float(lon0), cell_m=2.0,
                        nx=3, ny=2, east0_m=-2.0, north0_m=4.0, p_fish=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
                        sd=[0.0] * 6)
    pts, p = scene.probability_map_points(pm, FR)
    want = np.array([[98, 54], [100, 54], [102, 54], [98, 56], [100, 56], [102, 56]], float)
    assert np.allclose(pts, want, atol=1e-3)
    assert np.allclose(p, pm.p_fish)
    same = scene.probability_map_points(pm, LocalFrame(float(lat0), float(lon0)))[0]
    assert np.allclose(same, want - [100, 50])
    bad = ProbabilityMap(boat="b1", t=0.0, roi_id=2, lat0_deg=59.0, lon0_deg=10.0, cell_m=1.0, nx=2, ny=2,
                         east0_m=0.0, north0_m=0.0, p_fish=[0.5], sd=[])
    with pytest.raises(ValueError, match="roi 2"):
        scene.probability_map_points(bad, FR)


@pytest.mark.parametrize("growth", [0.0, 0.05, 0.5])
def test_point_cloud_redraws_bounded_by_growth(growth):
    c = scene.PointCloud(growth)
    logged = 0
    for i in range(2000):
        c.add((i, 0.0), float(i))
        if c.due():
            pts, vals = c.take()
            assert len(pts) == i + 1 and vals[-1] == i  # every redraw is the whole cloud
            logged += len(pts)
    n = 2000
    if growth == 0.0:
        assert logged == n * (n + 1) // 2
    else:
        assert logged <= n * (1 + 1 / growth) + n  # geometric: about 1/growth x the final size


def test_decimate_and_track_length():
    pts = np.column_stack([np.arange(1000.0), np.zeros(1000)])
    d = scene.decimate(pts, 50)
    assert len(d) <= 50 and np.array_equal(d[0], pts[0]) and np.array_equal(d[-1], pts[-1])
    assert scene.track_length_m(pts) == pytest.approx(999.0)
    assert scene.track_length_m(d) == pytest.approx(999.0)  # collinear: length kept
    with_nan = np.vstack([pts[:2], [np.nan, np.nan], pts[2:3]])
    assert scene.track_length_m(with_nan) == pytest.approx(2.0)


def test_area_strips_match_the_area_polygon():
    from operators.domain.area import make_lake

    lake = make_lake("small", 0)
    strips = scene.area_strips(lake.frame, lake.rings_deg())
    assert len(strips) == 1
    assert np.allclose(strips[0], np.asarray(lake.polygon.exterior.coords), atol=1e-6)


def test_hold_last_only_just_after_the_last_fix():
    h = scene.PositionHistory(max_gap_s=2.0)
    assert h.hold_last(1.0) is None
    h.add(10.0, 1.0, 2.0)
    assert np.array_equal(h.hold_last(11.5), [1.0, 2.0])
    assert h.hold_last(12.5) is None and h.hold_last(9.0) is None
