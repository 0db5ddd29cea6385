"""Boat dynamics, thrusters, power and battery."""

import math

import msgspec
import numpy as np
import pytest

from operators.domain.boat import Hull, Thruster, default_boat, thrust_matrix
from operators.sim.dynamics import (BoatState, effective_thrust_n, ground_velocity_ne,
                                    pair_direction_deg, step_boat, thrust_power_w)
from operators.sim.power import Battery, esc_telemetry

HULL = default_boat()
PACK = HULL.battery


def run(thrust, t_s, dt=0.05, state=None, **kw):
    s = state or BoatState()
    for _ in range(int(round(t_s / dt))):
        s = step_boat(s, thrust, HULL, dt, **kw)
    return s


def test_thrusters_have_120_degree_symmetry_and_pair_directions():
    th = HULL.thrusters
    assert len(th) == 3
    for a, b in zip(th, th[1:] + th[:1]):
        assert math.isclose((b.angle_deg - a.angle_deg) % 360.0, 120.0)
        ang = math.atan2(b.y_m, b.x_m) - math.atan2(a.y_m, a.x_m)
        assert math.isclose(ang % (2 * math.pi), math.radians(120.0), abs_tol=1e-12)
        assert math.isclose(math.hypot(a.x_m, a.y_m), HULL.hull.diameter_m / 2 - 0.05)
    assert math.isclose(pair_direction_deg(th, (0, 1)), 0.0, abs_tol=1e-9)
    assert math.isclose(pair_direction_deg(th, (1, 2)), 120.0, abs_tol=1e-9)
    assert math.isclose(pair_direction_deg(th, (2, 0)), 240.0, abs_tol=1e-9)


def test_thrust_matrix_rows_and_signs():
    b = thrust_matrix(HULL.thrusters)
    assert b.shape == (3, 3)
    # Opposite thrusts on the working pair: pure surge along the bow.
    x, y, nz = b @ np.array([10.0, -10.0, 0.0])
    assert x > 17.0 and abs(y) < 1e-9 and abs(nz) < 1e-9
    # Equal thrusts: yaw moment to starboard (clockwise) with a sideways force.
    x, y, nz = b @ np.array([5.0, 5.0, 0.0])
    assert abs(x) < 1e-9 and nz > 0
    # A thruster at +y (starboard) pushing forward turns the boat to port.
    single = thrust_matrix([Thruster(x_m=0.0, y_m=0.3, angle_deg=0.0, max_thrust_n=20.0,
                                     min_thrust_n=-10.0)])
    assert np.allclose(single[:, 0], [1.0, 0.0, -0.3])


def test_straight_line_terminal_speed():
    s = run([10.0, -10.0, 0.0], 120.0)
    assert 1.5 <= s.u_mps <= 2.0
    assert abs(s.v_mps) < 1e-6 and abs(s.r_radps) < 1e-6
    assert s.north_m > 150 and abs(s.east_m) < 1e-6
    # Swapping the pair's signs backs up just as fast; a clipped reverse turns the boat.
    b = run([-10.0, 10.0, 0.0], 120.0)
    assert math.isclose(b.u_mps, -s.u_mps, rel_tol=1e-9) and abs(b.r_radps) < 1e-6
    c = run([-20.0, 20.0, 0.0], 30.0)
    assert abs(c.r_radps) > 0.1


@pytest.mark.parametrize("heading_deg", [0.0, 37.0, 200.0])
def test_pair_direction_becomes_the_course(heading_deg):
    psi = math.radians(heading_deg)
    s = run([10.0, -10.0, 0.0], 30.0, state=BoatState(heading_rad=psi))
    vn, ve = ground_velocity_ne(s)
    assert math.isclose(math.degrees(math.atan2(ve, vn)) % 360, heading_deg, abs_tol=1e-6)
    # Pair (1, 2) pushes along 120 deg body: with the boat turned -120 deg it keeps the course.
    s2 = run([0.0, 10.0, -10.0], 30.0, state=BoatState(heading_rad=psi - math.radians(120)))
    vn2, ve2 = ground_velocity_ne(s2)
    assert math.isclose(math.atan2(ve2, vn2), math.atan2(ve, vn), abs_tol=1e-6)


def test_turning_with_differential_thrust():
    s = run([10.0, -4.0, 0.0], 20.0)
    assert s.r_radps > 0.2  # clockwise: to starboard
    p = run([4.0, -10.0, 0.0], 20.0)  # the mirror image: within limits
    assert p.r_radps < -0.2
    assert math.isclose(s.r_radps, -p.r_radps, rel_tol=1e-9)
    # Turn rate is bounded by the yaw damping (a reasonable round hull, not a top).
    spin = run([20.0, 20.0, 20.0], 20.0)
    assert 0.5 < spin.r_radps < 3.0


@pytest.mark.parametrize("seed", range(4))
def test_stable_and_consistent_up_to_dt_005(seed):
    rng = np.random.default_rng(seed)
    cmds = rng.uniform(-10, 20, (8, 3))
    fine = coarse = BoatState()
    for c in cmds:
        fine = run(c, 2.0, dt=0.005, state=fine)
        coarse = run(c, 2.0, dt=0.05, state=coarse)
    for a, b in [(fine.north_m, coarse.north_m), (fine.east_m, coarse.east_m),
                 (fine.u_mps, coarse.u_mps), (fine.r_radps, coarse.r_radps)]:
        assert math.isfinite(b) and abs(a - b) < 0.05 * (1 + abs(a))
    assert 0 <= coarse.heading_rad < 2 * math.pi


def test_failed_thruster_gives_no_force():
    assert np.array_equal(effective_thrust_n([10, -10, 5], HULL, {0}), [0.0, -10.0, 5.0])
    s = run([20.0, 0.0, 0.0], 10.0, failed=frozenset({0}))
    assert s == BoatState()
    ok = run([20.0, 0.0, 0.0], 10.0)
    assert ok != BoatState()


def test_thrust_clipped_and_non_finite_ignored():
    assert np.array_equal(effective_thrust_n([100, -100, float("nan")], HULL), [20, -10, 0])
    assert np.array_equal(effective_thrust_n([5.0], HULL), [5.0, 0.0, 0.0])
    s = run([1e6, -1e6, 0.0], 120.0)
    assert s.u_mps < 2.0


def test_current_carries_the_boat_and_damping_uses_water_speed():
    s = run([0.0, 0.0, 0.0], 120.0, current_ne_mps=(0.0, 0.3))
    vn, ve = ground_velocity_ne(s)
    assert abs(ve - 0.3) < 0.01 and abs(vn) < 1e-6  # air drag holds it back a little
    # Into a 0.5 m/s head current the ground speed drops by about 0.5 m/s.
    still = run([10.0, -10.0, 0.0], 120.0)
    head = run([10.0, -10.0, 0.0], 120.0, current_ne_mps=(-0.5, 0.0))
    assert abs((still.u_mps - head.u_mps) - 0.5) < 0.02


def test_wind_pushes_the_boat_downwind():
    s = run([0.0, 0.0, 0.0], 120.0, wind_ne_mps=(8.0, 0.0))
    vn, ve = ground_velocity_ne(s)
    assert 0.1 < vn < 8.0 and abs(ve) < 1e-6


def test_power_grows_with_thrust_and_hotel_load_at_rest():
    assert thrust_power_w([0, 0, 0], HULL) == HULL.power.hotel_load_w
    p = [thrust_power_w([t, -t, 0], HULL) for t in (2.0, 5.0, 10.0)]
    assert p[0] < p[1] < p[2]
    assert thrust_power_w([10, 0, 0], HULL) < thrust_power_w([-10, 0, 0], HULL)


def test_battery_energy_decreases_with_thrust_and_voltage_with_charge():
    hard, soft = Battery.full(PACK), Battery.full(PACK)
    for _ in range(600):
        hard.drain(thrust_power_w([10, -10, 0], HULL), 1.0)
        soft.drain(thrust_power_w([2, -2, 0], HULL), 1.0)
    assert hard.energy_wh < soft.energy_wh < PACK.capacity_wh
    assert math.isclose(hard.energy_wh + hard.drawn_wh, PACK.capacity_wh)
    assert hard.open_circuit_v() < soft.open_circuit_v() <= 16.8
    assert hard.voltage_v(200.0) < hard.voltage_v(0.0)
    empty = Battery.full(PACK, capacity_wh=1.0)
    assert empty.drain(1e6, 1.0) == 1.0 and empty.empty and empty.drain(10.0, 1.0) == 0.0
    with pytest.raises(ValueError, match="capacity_wh"):
        Battery.full(PACK, capacity_wh=0.0)


def test_esc_telemetry_of_failed_thruster_is_zero_rpm_idle_current():
    rpm, amps = esc_telemetry([10.0, -10.0, 0.0], HULL, {1}, 16.0)
    assert rpm[0] > 1000 and rpm[1] == 0.0 and rpm[2] == 0.0
    assert amps[0] > 1.0 and amps[1] < 0.1
    rpm2, _ = esc_telemetry([-10.0, 2.5, 0.0], HULL, set(), 16.0)
    assert rpm2[0] < 0 and math.isclose(abs(rpm2[0]) / rpm2[1], 2.0)  # rpm ~ sqrt(|T|)


def test_bad_parameters_rejected():
    with pytest.raises(ValueError, match="mass_kg"):
        msgspec.convert({**msgspec.to_builtins(HULL.hull), "mass_kg": 0.0}, Hull)
    with pytest.raises(ValueError, match="min_thrust_n"):
        Thruster(x_m=0, y_m=0, angle_deg=0, max_thrust_n=20.0, min_thrust_n=1.0)
    with pytest.raises(ValueError, match="dt_s"):
        step_boat(BoatState(), [0, 0, 0], HULL, 0.0)
    with pytest.raises(ValueError, match="no yaw moment"):
        pair_direction_deg([Thruster(x_m=1, y_m=0, angle_deg=0, max_thrust_n=20.0,
                                     min_thrust_n=-10.0)] * 2, (0, 1))
