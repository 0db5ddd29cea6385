"""Pure control algorithms: allocation, LOS, PID, redundancy, failsafes."""

import math

import numpy as np
import pytest
from shapely.geometry import Point

from operators.control.allocation import ThrustAllocator, allocate_thrust, facing_direction, yaw_range
from operators.control.failsafe import Geofence, Watchdog, battery_low
from operators.control.los import LosGuidance, LosParams
from operators.control.pid import HeadingController, HeadingGains, SpeedController, SpeedGains, wrap_pi
from operators.control.redundancy import (EscFailureDetector, EscParams, MotionFailureDetector,
                                          MotionParams, choose_active_set)
from operators.domain.boat import default_boat, thrust_matrix
from operators.sim.dynamics import BoatState, ground_velocity_ne, pair_direction_deg, step_boat

BOAT = default_boat()
B3 = thrust_matrix(BOAT.thrusters)


def random_config(rng, n):
    ang = rng.uniform(0, 2 * np.pi, n)
    pos = rng.uniform(-0.5, 0.5, (n, 2))
    B = np.vstack([np.cos(ang), np.sin(ang), pos[:, 0] * np.sin(ang) - pos[:, 1] * np.cos(ang)])
    lo = -rng.uniform(2, 15, n)
    hi = rng.uniform(5, 30, n)
    return B, lo, hi


# ------------------------------------------------------------------ allocation
@pytest.mark.parametrize("seed", range(5))
def test_a_kept_allocator_answers_as_a_fresh_allocation_whatever_came_before(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 6))
    B, lo, hi = random_config(rng, n)
    alloc = ThrustAllocator(B, lo, hi)
    for _ in range(60):
        active = None if rng.random() < 0.3 else sorted(
            rng.choice(n, size=int(rng.integers(1, n + 1)), replace=False).tolist())
        # Feasible demands, demands past the yaw limit and plain random ones.
        tau = rng.choice([B @ rng.uniform(lo, hi), rng.uniform(-60, 60, 3) * [1, 1, 10]])
        want = allocate_thrust(B, tau, lo, hi, active)
        assert np.array_equal(alloc.allocate(tau, active), want)
        assert alloc.reach(active) == (*yaw_range(B, lo, hi, active),
                                       facing_direction(B, lo, hi, active)[1])


@pytest.mark.parametrize("seed", range(20))
def test_allocation_limits_and_exact_when_feasible(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 7))
    B, lo, hi = random_config(rng, n)
    t_true = rng.uniform(lo, hi)  # a feasible demand by construction
    tau = B @ t_true
    t = allocate_thrust(B, tau, lo, hi)
    assert np.all(t >= lo - 1e-9) and np.all(t <= hi + 1e-9)
    assert np.allclose(B @ t, tau, atol=1e-4 * max(1.0, np.abs(tau).max()))


@pytest.mark.parametrize("seed", range(20))
def test_allocation_yaw_priority_when_saturated(seed):
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(2, 6))
    B, lo, hi = random_config(rng, n)
    ylo, yhi = yaw_range(B, lo, hi)
    # Demands far beyond what the thrusters can make.
    tau = np.array([rng.uniform(-1, 1) * 500, rng.uniform(-1, 1) * 500,
                    rng.uniform(ylo, yhi) * 0.9])
    t = allocate_thrust(B, tau, lo, hi)
    assert np.all(t >= lo - 1e-9) and np.all(t <= hi + 1e-9)
    # Yaw is met exactly even though the force cannot be.
    assert abs(B[2] @ t - tau[2]) <= 1e-3 * max(1.0, abs(tau[2]))
    # A yaw demand beyond the range gives the extreme.
    t2 = allocate_thrust(B, [0.0, 0.0, 10 * yhi + 1], lo, hi)
    assert B[2] @ t2 == pytest.approx(yhi, rel=1e-3, abs=1e-6)


def test_allocation_is_as_good_as_a_general_solver_and_makes_the_yaw_exactly():
    # Reference: SciPy's SLSQP on the same problem (limits as bounds, the
    # clipped yaw moment as an equality), demands feasible or far beyond.
    from scipy.optimize import minimize

    rng = np.random.default_rng(300)
    compared = 0
    for _ in range(200):
        n = int(rng.integers(2, 7))
        B, lo, hi = random_config(rng, n)
        tau = np.array([rng.uniform(-1, 1) * rng.choice([10, 100, 500]),
                        rng.uniform(-1, 1) * rng.choice([10, 100, 500]),
                        rng.uniform(-1, 1) * rng.choice([1, 10, 100])])
        ylo, yhi = yaw_range(B, lo, hi)
        yaw = float(np.clip(tau[2], ylo, yhi))
        t = allocate_thrust(B, tau, lo, hi)
        assert np.all(t >= lo - 1e-9) and np.all(t <= hi + 1e-9)
        assert abs(B[2] @ t - yaw) <= 1e-6 * max(1.0, abs(yaw))

        def cost(x):
            return float(np.sum((B[:2] @ x - tau[:2]) ** 2))

        ref = minimize(cost, np.clip(np.zeros(n), lo, hi), method="SLSQP",
                       bounds=list(zip(lo, hi)),
                       constraints=[{"type": "eq", "fun": lambda x: B[2] @ x - yaw}],
                       options={"ftol": 1e-12, "maxiter": 500})
        if ref.success and abs(B[2] @ ref.x - yaw) <= 1e-6 * max(1.0, abs(yaw)):
            compared += 1
            assert cost(t) <= ref.fun + 1e-6 * max(1.0, ref.fun)
    assert compared >= 100  # SLSQP fails on some vertex optima


@pytest.mark.parametrize("seed", range(4))
def test_allocation_near_the_yaw_limit_always_answers_with_the_yaw_exact(seed):
    # Yaw demands just inside a limit make near-degenerate QPs, some of which
    # the solver calls infeasible; the allocation must still answer.
    rng = np.random.default_rng(500 + seed)
    for _ in range(1000):
        n = int(rng.integers(2, 7))
        B, lo, hi = random_config(rng, n)
        ylo, yhi = yaw_range(B, lo, hi)
        gap = float(rng.choice([1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2])) * (yhi - ylo)
        yaw = yhi - gap if rng.random() < 0.5 else ylo + gap
        t = allocate_thrust(B, [rng.uniform(-500, 500), rng.uniform(-500, 500), yaw], lo, hi)
        assert np.all(t >= lo - 1e-9) and np.all(t <= hi + 1e-9)
        assert abs(B[2] @ t - yaw) <= 1e-6 * max(1.0, abs(yaw))


def test_allocation_pair_surge_with_yaw_keeps_yaw():
    t = allocate_thrust(B3, [40.0, 0.0, 3.0], -10, 20, active=[0, 1])
    assert t[2] == 0.0
    assert B3[2] @ t == pytest.approx(3.0, abs=1e-3)
    assert np.all(t >= -10 - 1e-9) and np.all(t <= 20 + 1e-9)


def test_allocation_failed_columns_get_zero_and_bad_input_raises():
    t = allocate_thrust(B3, [5.0, 0.0, 0.0], -10, 20, active=[0, 2])
    assert t[1] == 0.0
    with pytest.raises(ValueError):
        allocate_thrust(B3, [np.nan, 0, 0], -10, 20)
    with pytest.raises(ValueError):
        allocate_thrust(B3, [1, 0, 0], -10, 20, active=[5])


@pytest.mark.parametrize("pair", [(0, 1), (1, 2), (0, 2)])
def test_facing_direction_matches_dynamics_pair_direction(pair):
    ang, force = facing_direction(B3, -10, 20, pair, prefer_rad=0.0)
    ref = pair_direction_deg(BOAT.thrusters, pair)
    d = math.degrees(ang) % 360
    # The pair pushes equally both ways (reverse-limited): either sense is valid.
    assert abs(math.remainder(d - ref, 180.0)) < 1e-6
    assert force == pytest.approx(math.sqrt(3) * 10, rel=1e-9)


def test_facing_direction_prefers_least_rotation():
    ang, _ = facing_direction(B3, -10, 20, [0, 2], prefer_rad=0.0)
    assert math.degrees(ang) == pytest.approx(60.0, abs=1e-6)
    ang, _ = facing_direction(B3, -10, 20, [1, 2], prefer_rad=0.0)
    assert math.degrees(ang) == pytest.approx(-60.0, abs=1e-6)


def test_choose_active_set_replaces_failed():
    assert choose_active_set(B3, -10, 20, healthy=[0, 2], current=[0, 1]) == [0, 2]
    assert choose_active_set(B3, -10, 20, healthy=[1, 2], current=[0, 1]) == [1, 2]
    assert choose_active_set(B3, -10, 20, healthy=[2], current=[0, 1]) is None


# ------------------------------------------------------------------------ LOS
def test_los_geometry_and_switching():
    g = LosGuidance((0, 0), [(0, 50), (50, 50)], LosParams(integral_gain_mps=0.0))
    out = g.update(3.0, 10.0, 0.1)  # 3 m right (east) of a northbound leg
    assert out.cross_track_m == pytest.approx(3.0)
    assert out.along_track_m == pytest.approx(10.0)
    assert out.course_rad < 0  # steer left (west) back to the leg
    assert out.course_rad == pytest.approx(-math.atan(3.0 / 5.0))
    assert out.distance_to_go_m == pytest.approx(40 + 50)
    out = g.update(-1.0, 50.5, 0.1)  # past the normal line of waypoint 0
    assert out.leg_index == 1 and out.reached == (0,)
    out = g.update(49.0, 50.0, 0.1)  # within acceptance of the last
    assert out.done and out.reached == (1,)


@pytest.mark.parametrize("seed", range(5))
def test_ilos_integral_cancels_a_steady_offset(seed):
    """Kinematic check: a boat that moves along its commanded course plus a cross drift."""
    rng = np.random.default_rng(seed)
    drift = rng.uniform(0.15, 0.4)
    for sigma, expect_small in ((0.0, False), (0.4, True)):
        g = LosGuidance((0, 0), [(0, 2000)], LosParams(integral_gain_mps=sigma))
        p = np.array([0.0, 0.0])
        for _ in range(6000):
            out = g.update(p[0], p[1], 0.1)
            p += 0.1 * (1.5 * np.array([math.sin(out.course_rad), math.cos(out.course_rad)])
                        + np.array([drift, 0.0]))
        e = out.cross_track_m
        if expect_small:
            assert abs(e) < 0.05
        else:
            assert abs(e) > 0.5  # plain LOS keeps a steady offset


def test_ilos_carries_drift_across_reversed_legs():
    g = LosGuidance((0, 0), [(0, 100), (10, 100), (10, 0)], LosParams(integral_gain_mps=0.4))
    g.y_int = 2.0  # learned on the northbound leg
    g.update(0.0, 100.5, 0.1, integrate=False)  # -> connector (east), perpendicular
    g.update(10.5, 100.0, 0.1, integrate=False)  # -> southbound
    assert g.leg == 2
    assert g.y_int == pytest.approx(-2.0, rel=1e-6)


def test_los_corner_slowdown():
    g = LosGuidance((0, 0), [(0, 100), (10, 100)], LosParams())
    far = g.update(0.0, 10.0, 0.1).speed_scale
    near = g.update(0.0, 97.0, 0.1).speed_scale
    assert far == 1.0 and near < 0.9


# ------------------------------------------------------------------------ PID
def test_heading_pid_wraps_and_clamps():
    c = HeadingController(HeadingGains(kp_nm_per_rad=10, ki_nm_per_rad_s=0, kd_nm_s_per_rad=0))
    # 350 deg -> 10 deg is a 20 deg turn to starboard, not 340 to port.
    out = c.update(math.radians(10), math.radians(350), 0.1, 0.0)
    assert out == pytest.approx(10 * math.radians(20))
    assert c.update(math.radians(170), math.radians(-170), 0.1, 0.0, (-1, 1)) == -1.0
    assert wrap_pi(3 * math.pi) == pytest.approx(-math.pi)


def test_heading_pid_anti_windup_and_derivative_on_measurement():
    g = HeadingGains(kp_nm_per_rad=1, ki_nm_per_rad_s=5, kd_nm_s_per_rad=2, i_limit_nm=100)
    c = HeadingController(g)
    for _ in range(200):  # saturated for 20 s
        c.update(1.0, 0.0, 0.1, 0.0, (-1.0, 1.0))
    assert c.integral_nm < 1.0  # clamped: does not wind up to 100
    c2 = HeadingController(HeadingGains(kp_nm_per_rad=0, ki_nm_per_rad_s=0, kd_nm_s_per_rad=2))
    assert c2.update(1.0, 0.0, 0.1, 0.0) == 0.0  # reference step: no derivative kick
    assert c2.update(1.0, 0.0, 0.1, 0.5) == pytest.approx(-1.0)


def test_speed_pi_feed_forward_and_integral():
    s = SpeedController(SpeedGains(ff_lin_n_s_per_m=2, ff_quad_n_s2_per_m2=5, kp_n_s_per_m=0,
                                   ki_n_per_m=1, i_limit_n=3))
    assert s.update(1.5, 1.5, 0.1) == pytest.approx(2 * 1.5 + 5 * 2.25)
    for _ in range(100):
        s.update(1.5, 1.0, 0.1)
    assert s.integral_n == pytest.approx(3.0)  # bounded


# ---------------------------------------------------------------- redundancy
def test_esc_detector_persistence_and_noise():
    rng = np.random.default_rng(3)
    det = EscFailureDetector(3, EscParams(persist_s=0.6))
    cmd = np.array([10.0, -8.0, 0.0])
    t = 0.0
    for _ in range(500):  # healthy, noisy telemetry, with short dropouts
        rpm = 560 * np.sign(cmd) * np.sqrt(np.abs(cmd)) + rng.normal(0, 30, 3)
        amps = np.array([2.0, 2.0, 0.05]) + rng.normal(0, 0.02, 3)
        if rng.random() < 0.05:
            rpm[0] = 0.0  # a single bad sample
        assert det.update(t, cmd, rpm, amps) == []
        t += 0.2
    found_at = None
    for _ in range(20):
        rpm = np.array([0.0, -1580.0, 0.0])
        amps = np.array([0.05, 2.0, 0.05])
        new = det.update(t, cmd, rpm, amps)
        if new:
            found_at = t
            assert new == [0]
            break
        t += 0.2
    assert found_at is not None


def motion_open_loop(fail=None, fail_t=10.0, current_ne=(0.3, 0.2), duration_s=20.0,
                     params=MotionParams(), seed=0):
    """The simulated hull driven open loop (pair [0, 1] pushing ahead and a slow
    weave) with the compass at 10 Hz and SOG/COG at 5 Hz feeding the detector.

    Returns the detector, (t, thruster) of the first failure declared (or None)
    and the current estimates (t, east, north) after each update."""
    rng = np.random.default_rng(seed)
    hull = BOAT
    det = MotionFailureDetector(B3, params, BOAT.hull)
    state = BoatState()
    dt = 0.05
    currents = []
    for i in range(int(round(duration_s / dt))):
        t = i * dt
        if i % 2 == 0:
            det.rate(t, state.r_radps + rng.normal(0, 0.0087))
        if i % 4 == 0:
            vn, ve = ground_velocity_ne(state)
            det.velocity(t, (ve + rng.normal(0, 0.04), vn + rng.normal(0, 0.04)))
        if i % 2 == 0:
            k = det.update(t, [0, 1])
            currents.append((t, *det.current_en))
            if k is not None:
                return det, (t, k), np.array(currents)
        common = 3.0 * math.sin(0.6 * t)
        thrust = [7.0 + common, -7.0 + common, 0.0]  # within the limits [-10, 20] N
        det.command(t, state.heading_rad + rng.normal(0, 0.0087), thrust)
        failed = {fail} if fail is not None and t >= fail_t else set()
        state = step_boat(state, thrust, hull, dt, current_ne_mps=current_ne, failed=failed)
    return det, None, np.array(currents)


def test_motion_detector_healthy_hull_in_a_current_learns_the_current():
    _, found, currents = motion_open_loop()
    assert found is None
    # One window's estimate is noisy (~0.06 m/s); its mean over the last 10 s is not.
    late = currents[currents[:, 0] > 10.0, 1:]
    assert late.mean(axis=0) == pytest.approx([0.2, 0.3], abs=0.03)  # (east, north)


@pytest.mark.parametrize("thruster", [0, 1])
def test_motion_detector_names_the_failed_thruster_quickly(thruster):
    det, found, _ = motion_open_loop(fail=thruster, fail_t=10.0)
    assert found is not None and found[1] == thruster
    assert 0.0 < found[0] - 10.0 <= 1.0
    assert det.loss[thruster] >= 0.9


def test_motion_detector_judges_only_a_full_window():
    # Failed from the start: nothing is said before the window is full.
    det, found, _ = motion_open_loop(fail=1, fail_t=0.0, duration_s=5.0)
    assert found is not None and found[1] == 1
    assert det.params.window_s - det.params.max_gap_s <= found[0] <= det.params.window_s + 1.0


def test_motion_params_validation():
    with pytest.raises(ValueError):
        MotionParams(window_s=0.0)
    with pytest.raises(ValueError):
        MotionParams(loss_threshold=1.5)
    with pytest.raises(ValueError):
        MotionParams(actuator_lag_s=-0.1)


# ----------------------------------------------------------------- failsafes
def test_watchdog_levels():
    w = Watchdog(2.0, 5.0)
    w.feed(10.0)
    assert w.level(11.9) == Watchdog.OK
    assert w.level(12.0) == Watchdog.HOLD
    assert w.level(15.0) == Watchdog.STOP
    with pytest.raises(ValueError):
        Watchdog(3.0, 1.0)


@pytest.mark.parametrize("seed", range(3))
def test_geofence_guard_agrees_with_shapely_along_a_random_track(seed):
    # The clear-water shortcut is exact: along a wandering track (open water,
    # the shore, an island, outside), every verdict is the polygon's own.
    from shapely.geometry import LineString, Polygon

    from operators.domain.area import make_lake

    lake = make_lake("demo", seed)
    fence = Geofence(lake.polygon, margin_m=3.0)
    poly = Polygon(lake.polygon)
    rng = np.random.default_rng(seed)
    e0, n0, e1, n1 = lake.bounds_en
    e, n = lake.dock_en
    held = 0
    for _ in range(3000):
        if rng.random() < 0.01:  # a jump anywhere, land included
            e, n = rng.uniform(e0 - 10, e1 + 10), rng.uniform(n0 - 10, n1 + 10)
        e, n = e + rng.normal(0, 0.6), n + rng.normal(0, 0.6)
        course, reach = rng.uniform(0, 2 * np.pi), rng.choice([0.0, rng.uniform(0, 25)])
        end = (e + reach * np.sin(course), n + reach * np.cos(course))
        want = poly.contains(LineString([(e, n), end])) if reach > 1e-6 else fence.contains(e, n)
        got = fence.guard(e, n, course, reach)
        assert (got is None) == want, (e, n, course, reach)
        held += got is not None
    assert 0 < held < 3000


def test_geofence_outside_and_guard():
    fence = Geofence([(0, 0), (100, 0), (100, 100), (0, 100)], margin_m=3.0)
    assert fence.outside([(50, 50), (150, 50), (-1, 5)]) == [1, 2]
    assert fence.guard(50, 50, 0.0, 10.0) is None
    hold = fence.guard(50, 98, 0.0, 5.0)  # heading north, out of the water
    assert hold is not None and fence.inner.buffer(1e-6).contains(Point(hold))
    assert battery_low(10, 100, 0.2) and not battery_low(30, 100, 0.2)
    assert not battery_low(float("nan"), 100, 0.2)


@pytest.mark.parametrize("seed", range(10))
def test_latch_makes_one_episode_of_a_flicker_and_holds_the_minimum(seed):
    from operators.control.failsafe import Latch

    rng = np.random.default_rng(seed)
    latch = Latch(min_hold_s=5.0, clear_after_s=2.0)
    t = np.arange(0, 60, 0.1)
    cond = (t >= 10) & (t < 10 + rng.uniform(0.1, 20)) & (rng.random(len(t)) < 0.5)
    out = np.array([latch.update(float(x), bool(c)) for x, c in zip(t, cond)])
    on = np.flatnonzero(out)
    assert len(on) and np.all(np.diff(on) == 1)  # one episode, no gap
    first, last_true = t[np.flatnonzero(cond)[0]], t[np.flatnonzero(cond)[-1]]
    assert t[on[0]] == first
    end = t[on[-1]] + 0.1  # first step off
    assert end - first >= 5.0 - 1e-9 and end - last_true >= 2.0 - 1e-9
    assert end - max(first + 5.0, last_true + 2.0) < 0.2
