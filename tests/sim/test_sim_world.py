"""The pure World: determinism, stepping, failures, grounding, device queries."""

import math

import numpy as np
import pytest

from operators.domain.area import make_lake
from operators.sim.disturbances import Current, CurrentParams, Wind, WindParams
from operators.sim.gnss import GpsNoise, GpsNoiseParams
from operators.sim.world import FailureSpec, World, WorldParams


def small(**kw):
    return World(make_lake("small", 4), WorldParams(**kw), seed=4)


def test_same_seed_same_world_and_noise_different_seed_different():
    a, b, c = small(), small(), World(make_lake("small", 5), seed=5)
    for w in (a, b, c):
        w.step(5.0, {"b1": [10.0, -10.0, 0.0]})
    assert a.pose("b1") == b.pose("b1")
    assert a.gnss_fix("b1") == b.gnss_fix("b1")
    assert a.water_reading("b1") == b.water_reading("b1")
    assert a.truth == b.truth and a.truth != c.truth
    assert not a.area.polygon.equals(c.area.polygon)


def test_boats_start_at_the_dock_facing_the_lake_and_apart():
    w = World(make_lake("demo", 1), seed=1, boats=["b1", "b2", "b3"])
    poses = [w.pose(b) for b in ("b1", "b2", "b3")]
    de, dn = w.area.dock_en
    assert math.hypot(poses[0].east_m - de, poses[0].north_m - dn) < 1e-9
    for i in range(3):
        for j in range(i + 1, 3):
            assert math.hypot(poses[i].east_m - poses[j].east_m,
                              poses[i].north_m - poses[j].north_m) >= 2.9
    # Driving the pair straight ahead goes into the lake, not onto the shore.
    w.step(20.0, {b: [10.0, -10.0, 0.0] for b in ("b1", "b2", "b3")})
    for b in ("b1", "b2", "b3"):
        assert w.area.shore_distance_m(w.pose(b).east_m, w.pose(b).north_m) > 15.0
        assert not w.pose(b).grounded


def test_step_splits_into_physics_steps_and_holds_commands():
    a, b = small(), small()
    a.step(2.0, {"b1": [10.0, -10.0, 0.0]})
    b.command("b1", [10.0, -10.0, 0.0])
    for _ in range(40):
        b.step(0.05)
    assert math.isclose(a.t_s, 2.0) and math.isclose(b.t_s, 2.0)
    assert math.isclose(a.pose("b1").north_m, b.pose("b1").north_m, rel_tol=1e-9, abs_tol=1e-9)
    with pytest.raises(ValueError, match="dt_s"):
        a.step(-1.0)
    with pytest.raises(KeyError, match="no boat 'zz'"):
        a.command("zz", [0, 0, 0])


def test_scheduled_failure_stops_that_thruster_and_shows_in_esc_telemetry():
    w = small(failures=[FailureSpec(thruster=0, t_s=3.0)])
    w.step(2.0, {"b1": [10.0, -10.0, 0.0]})
    rpm, amps = w.esc("b1")
    assert rpm[0] > 1000 and amps[0] > 1.0 and w.failed("b1") == frozenset()
    w.step(2.0)
    rpm, amps = w.esc("b1")
    assert w.failed("b1") == frozenset({0})
    assert rpm[0] == 0.0 and amps[0] < 0.1 and rpm[1] < -1000
    # With only thruster 1 pushing, the boat turns (thruster 1 alone makes a moment).
    w.step(5.0)
    assert abs(w.state("b1").r_radps) > 0.1


def test_failure_by_command_and_bad_failure_specs():
    w = small()
    w.fail_thruster("b1", 2)
    assert w.failed("b1") == frozenset({2})
    with pytest.raises(ValueError, match="no thruster 7"):
        w.fail_thruster("b1", 7)
    with pytest.raises(ValueError, match="does not exist"):  # the boat has three
        World(make_lake("small", 4), WorldParams(failures=[FailureSpec(thruster=5, t_s=1.0)]), seed=4)
    with pytest.raises(TypeError, match="lake"):  # the lake is the mission's area
        WorldParams(lake="demo")


def test_energy_drains_with_thrust_and_battery_voltage_follows():
    idle, busy = small(), small()
    idle.step(60.0)
    busy.step(60.0, {"b1": [10.0, -10.0, 0.0]})
    e_idle, e_busy = idle.battery("b1")[1], busy.battery("b1")[1]
    full_wh = idle.description.battery.capacity_wh
    assert e_busy < e_idle < full_wh
    hotel_w = idle.description.power.hotel_load_w
    assert math.isclose(full_wh - e_idle, hotel_w * 60 / 3600, rel_tol=1e-6)
    assert busy.battery("b1")[0] < idle.battery("b1")[0]


def test_empty_battery_stops_the_boat():
    w = small(battery_wh=0.2)
    w.step(30.0, {"b1": [10.0, -10.0, 0.0]})
    assert w.battery("b1")[1] == 0.0
    w.step(60.0)
    assert w.pose("b1").speed_mps < 0.05
    rpm, _ = w.esc("b1")
    assert np.all(rpm == 0)


def test_grounding_keeps_the_boat_in_the_water():
    w = small()
    # Reverse away from the lake: towards the shore behind the dock.
    w.step(30.0, {"b1": [-10.0, 10.0, 0.0]})
    p = w.pose("b1")
    assert w.area.contains(p.east_m, p.north_m)
    assert w.boats["b1"].groundings >= 1 and p.grounded


def test_device_queries_are_plausible():
    w = World(make_lake("demo", 2), seed=2)
    w.step(30.0, {"b1": [10.0, -10.0, 0.0]})
    p = w.pose("b1")
    fix = w.gnss_fix("b1")
    e, n = w.frame.to_local(fix.lat_deg, fix.lon_deg)
    assert math.hypot(e - p.east_m, n - p.north_m) < 10.0
    assert abs(fix.speed_mps - p.speed_mps) < 0.3 and math.isclose(fix.utc_s, w.utc_s)
    truth, read = w.water("b1"), w.water_reading("b1")
    assert abs(truth["ph"] - read["ph"]) < 0.1 and abs(truth["temp_c"] - read["temp_c"]) < 0.5
    d = w.depth_below_transducer_m("b1")
    assert abs(d - (w.bottom_depth_m("b1") - w.sounder.depth_m)) < 0.2
    assert w.echogram("b1").shape == (150,)


def test_gps_noise_is_a_few_metres_and_correlated():
    g = GpsNoise(GpsNoiseParams(), np.random.default_rng(0))
    err = np.array([g.error_en(t) for t in np.arange(0, 3600, 0.2)])
    rms = np.sqrt(np.mean(np.sum(err**2, axis=1)))
    assert 1.0 < rms < 5.0
    lag1 = np.corrcoef(err[1:, 0], err[:-1, 0])[0, 1]
    assert lag1 > 0.5  # consecutive fixes share the slow bias


def test_gps_dropouts_happen_at_the_configured_rate():
    g = GpsNoise(GpsNoiseParams(dropouts_per_h=30.0, dropout_s=10.0), np.random.default_rng(1))
    out = np.array([g.error_en(t) is None for t in np.arange(0, 3600, 1.0)])
    assert 0.03 < out.mean() < 0.16  # 30/h x 10 s = 8 % of the time
    none = GpsNoise(GpsNoiseParams(), np.random.default_rng(1))
    assert all(none.error_en(t) is not None for t in np.arange(0, 600, 1.0))


def test_current_field_is_divergence_free_and_wind_gusts_are_bounded():
    c = Current(CurrentParams(uniform_ne_mps=(0.1, 0.0), eddy_mps=0.2, eddy_length_m=40.0), 3)
    rng = np.random.default_rng(0)
    e, n = rng.uniform(-200, 200, (2, 200))
    h = 0.5
    div = ((c.at(e, n + h)[0] - c.at(e, n - h)[0]) + (c.at(e + h, n)[1] - c.at(e - h, n)[1])) / (2 * h)
    vort = ((c.at(e, n + h)[1] - c.at(e, n - h)[1]) - (c.at(e + h, n)[0] - c.at(e - h, n)[0])) / (2 * h)
    vn, ve = c.at(e, n)
    speed = np.hypot(vn - 0.1, ve)
    assert np.abs(div).max() < 1e-3 * np.abs(vort).max()
    assert 0.05 < speed.mean() < 0.6
    w = Wind(WindParams(mean_ne_mps=(3.0, 0.0), gust_sd_mps=1.0), 0)
    v = np.array([w.at(t) for t in np.arange(0, 3600, 1.0)])
    assert abs(v[:, 0].mean() - 3.0) < 0.6 and 0.5 < v[:, 1].std() < 1.5


def test_the_gps_antenna_and_the_sounder_sit_where_the_boat_file_says():
    from msgspec.structs import replace

    from operators.domain.boat import GpsAntenna, Sounder, default_boat
    shipped = default_boat()
    moved = replace(shipped, sensors=replace(shipped.sensors, gps_antenna=GpsAntenna(0.3, 0.0),
                                             sounder=Sounder(-0.2, 0.0, 0.4)))
    exact = dict(gps=GpsNoiseParams(bias_sd_m=0.0, white_sd_m=0.0, dropouts_per_h=0.0))
    plain = World(make_lake("small", 4), WorldParams(**exact), seed=4)
    w = World(make_lake("small", 4), WorldParams(**exact), seed=4, boat=moved)
    for world in (plain, w):
        world.step(20.0, {"b1": [10.0, -10.0, 0.0]})
    s = w.state("b1")
    e, n = w.frame.to_local(w.gnss_fix("b1").lat_deg, w.gnss_fix("b1").lon_deg)
    h = s.heading_rad
    assert (e, n) == pytest.approx((s.east_m + 0.3 * math.sin(h), s.north_m + 0.3 * math.cos(h)),
                                   abs=1e-6)
    pe, pn = plain.frame.to_local(plain.gnss_fix("b1").lat_deg, plain.gnss_fix("b1").lon_deg)
    assert (pe, pn) == pytest.approx((s.east_m, s.north_m), abs=1e-6)
    assert w.sounder_en("b1") == pytest.approx((s.east_m - 0.2 * math.sin(h),
                                                s.north_m - 0.2 * math.cos(h)))
    assert w.bottom_depth_m("b1") == pytest.approx(w.bathymetry.depth_at_m(*w.sounder_en("b1")))
    assert w.sounder.depth_m == 0.4 and plain.sounder.depth_m == 0.1
