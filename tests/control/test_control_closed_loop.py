"""The pure pilot driving operators.sim.dynamics with noisy simulated sensors."""

import math

import numpy as np
import pytest
from shapely.geometry import Point

from oboat.messages import Battery, MissionCommand
from operators.control.failsafe import Geofence
from operators.control.pilot import PilotParams
from operators.control.redundancy import MotionParams
from operators.sim.closed_loop import (ClosedLoop, SimConfig, cross_track_stats,
                                       min_pass_distance, zigzag_en)

START = (-5.0, -5.0)


def follow_zigzag(cfg: SimConfig, hook=None, limit_s=900.0):
    wps = zigzag_en()
    cl = ClosedLoop(cfg=cfg, start_en=START)
    cl.pilot.on_route(cl.route(wps), 0.0)
    cl.run(limit_s, until=lambda c: c.pilot.route_done, hook=hook)
    return cl, wps


@pytest.mark.parametrize("seed", [0, 1])
def test_zigzag_every_waypoint_within_3m(seed):
    cl, wps = follow_zigzag(SimConfig(seed=seed))
    assert cl.pilot.route_done
    assert cl.trace.nav[-1].route_done and cl.trace.nav[-1].mode == "hold"
    assert np.all(min_pass_distance(cl.trace, wps) <= 3.0)


def test_ilos_cross_current_rms_at_most_1m():
    cl, wps = follow_zigzag(SimConfig(current_ne_mps=(0.3, 0.0), seed=4))
    assert cl.pilot.route_done
    rms, _ = cross_track_stats(cl.trace, wps, START)
    assert rms <= 1.0
    # Going at about the route speed on the legs.
    nav_speed = np.median([n.speed_mps for n in cl.trace.nav if n.mode == "follow"])
    assert nav_speed > 1.2


#: The pair the pilot moves to when a thruster of [0, 1] fails, and the body angle it faces.
NEW_PAIR = {0: ([1, 2], -60.0), 1: ([0, 2], 60.0)}


def fail_mid_route(thruster: int, cfg: SimConfig, fail_t: float = 60.0,
                   params: PilotParams = PilotParams()):
    """Follow the zig-zag; ``thruster`` gives no thrust from ``fail_t`` on."""
    def hook(c):
        if c.t >= fail_t and not c.failed:
            c.failed.add(thruster)

    wps = zigzag_en()
    cl = ClosedLoop(params=params, cfg=cfg, start_en=START)
    cl.pilot.on_route(cl.route(wps), 0.0)
    cl.run(900.0, until=lambda c: c.pilot.route_done, hook=hook)
    return cl, wps


def assert_failure_handled(cl, wps, thruster: int, fail_t: float) -> float:
    """One failure, the right one, reconfigured and rotated, route done; returns the delay (s)."""
    ev = [(t, text) for t, k, text in cl.trace.events if k == "thruster_failure"]
    assert len(ev) == 1 and ev[0][1].startswith(f"thruster {thruster} failed"), ev
    det = ev[0][0]
    pair, facing_deg = NEW_PAIR[thruster]
    assert cl.pilot.active == pair
    offset = cl.pilot.offset_rad
    assert math.degrees(offset) == pytest.approx(facing_deg, abs=1e-6)
    # Heading recovered: within 10 s of detection the hull points (course - offset) within 15 deg
    # and stays there, measured against the track direction.
    t, en, hdg, _ = cl.trace.arrays()
    sel = (t > det + 10.0) & (t < det + 20.0)
    vel = np.gradient(en[sel], axis=0)
    course = np.arctan2(vel[:, 0], vel[:, 1])
    err = np.degrees(np.abs(np.angle(np.exp(1j * (hdg[sel] + offset - course)))))
    assert np.median(err) < 15.0
    assert cl.pilot.route_done
    assert np.all(min_pass_distance(cl.trace, wps) <= 3.0)
    assert all(n.active_thrusters == pair for n in cl.trace.nav if n.t > det + 0.01)
    return det - fail_t


def test_thruster_failure_detected_rotated_and_route_completed():
    cl, wps = fail_mid_route(1, SimConfig(current_ne_mps=(0.1, 0.0), seed=2))
    assert assert_failure_handled(cl, wps, 1, 60.0) <= 2.0


@pytest.mark.parametrize("thruster", [0, 1])
def test_motion_detects_either_thruster_without_telemetry(thruster):
    cl, wps = fail_mid_route(thruster, SimConfig(current_ne_mps=(0.2, 0.0), seed=2,
                                                 telemetry_hz=0.0))
    assert 0.0 < assert_failure_handled(cl, wps, thruster, 60.0) <= 1.0
    assert "motion" in [text for _, k, text in cl.trace.events if k == "thruster_failure"][0]


def test_motion_detector_with_a_known_command_lag():
    params = PilotParams(motion=MotionParams(actuator_lag_s=0.2))
    cl, wps = fail_mid_route(1, SimConfig(current_ne_mps=(0.2, 0.0), seed=3, telemetry_hz=0.0,
                                          command_lag_s=0.2), params=params)
    assert 0.0 < assert_failure_handled(cl, wps, 1, 60.0) <= 1.2


def test_motion_detector_from_heading_differences():
    # No rate of turn from the compass: the rate is differenced headings (0.2 s apart), noisier.
    cl, wps = fail_mid_route(1, SimConfig(current_ne_mps=(0.2, 0.0), seed=2, telemetry_hz=0.0,
                                          rate_of_turn=False))
    assert 0.0 < assert_failure_handled(cl, wps, 1, 60.0) <= 2.5


def healthy_motion_watch():
    """A hook recording, every step, the strongest failure case the motion test made."""
    worst = {"evidence": 0.0}

    def hook(c):
        m = c.pilot.motion
        strong = m.loss >= m.params.loss_threshold
        if strong.any():
            worst["evidence"] = max(worst["evidence"], float(m.evidence[strong].max()))
    return worst, hook


@pytest.mark.parametrize("seed", [0, 1])
def test_motion_no_false_detection_zigzag_in_cross_current(seed):
    wps = zigzag_en()
    cl = ClosedLoop(cfg=SimConfig(current_ne_mps=(0.3, 0.0), seed=seed, telemetry_hz=0.0),
                    start_en=START)
    cl.pilot.on_route(cl.route(wps), 0.0)
    worst, hook = healthy_motion_watch()
    currents = []

    def watch(c):
        hook(c)
        currents.append(c.pilot.motion.current_en.copy())

    cl.run(900.0, until=lambda c: c.pilot.route_done, hook=watch)
    assert cl.pilot.route_done and cl.pilot.active == [0, 1]
    assert not [k for _, k, _ in cl.trace.events if k == "thruster_failure"]
    # Far from the threshold (measured under 10 against 100), not just under it.
    assert worst["evidence"] < cl.pilot.params.motion.min_evidence / 4
    # The current it fitted is the one that flows (north, 0.3 m/s).
    assert np.mean(currents[len(currents) // 4:], axis=0) == pytest.approx([0.0, 0.3], abs=0.05)


def test_motion_no_false_detection_through_speed_changes():
    wps = zigzag_en()
    cl = ClosedLoop(cfg=SimConfig(current_ne_mps=(0.4, 0.0), seed=3, telemetry_hz=0.0),
                    start_en=START)
    worst, hook = healthy_motion_watch()
    for route_id, speed in enumerate((1.5, 0.6, 2.0, 1.0, 1.8), start=1):
        cl.pilot.on_route(cl.route(wps, route_id=route_id, speed_mps=speed), cl.t)
        cl.run(25.0, hook=hook)
    assert cl.pilot.active == [0, 1]
    assert not [k for _, k, _ in cl.trace.events if k == "thruster_failure"]
    assert worst["evidence"] < cl.pilot.params.motion.min_evidence / 4


@pytest.mark.parametrize("signal", ["gps", "heading"])
def test_sensor_loss_stops_thrusters_within_half_a_second(signal):
    cl = ClosedLoop(cfg=SimConfig(seed=5), start_en=START)
    cl.pilot.on_route(cl.route(zigzag_en()), 0.0)
    cl.run(20.0)
    lost_at = cl.t
    setattr(cl, f"{signal}_on", False)
    limit = cl.pilot.params.gps_stop_after_s if signal == "gps" else \
        cl.pilot.params.heading_stop_after_s
    cl.run(limit + 2.0)
    t, _, _, thrust = cl.trace.arrays()
    stopped = t[(np.abs(thrust).sum(axis=1) == 0) & (t > lost_at)]
    assert stopped.size and stopped[0] - (lost_at + limit) <= 0.5
    # Until the limit (minus the sensor's own period) thrusters still ran.
    assert np.abs(thrust[(t > lost_at) & (t < lost_at + limit - 0.3)]).sum() > 0
    assert cl.trace.nav[-1].mode == "failsafe"
    # The signal comes back: the route continues.
    setattr(cl, f"{signal}_on", True)
    cl.run(5.0)
    assert cl.trace.nav[-1].mode == "follow"


def test_thrusters_retried_after_a_motor_link_outage_left_no_working_set():
    # Without telemetry the motion test cannot tell a dead link from dead thrusters.
    cl = ClosedLoop(cfg=SimConfig(current_ne_mps=(0.2, 0.0), seed=0), start_en=START)
    cl.pilot.on_route(cl.route(zigzag_en()), 0.0)
    down = (50.0, 110.0)

    def hook(c):
        c.link_on = not down[0] <= c.t < down[1]

    cl.run(900.0, until=lambda c: c.pilot.route_done, hook=hook)
    kinds = [(t, k, text) for t, k, text in cl.trace.events]
    no_set = [t for t, k, text in kinds if k == "failsafe" and "no working thruster set" in text]
    assert no_set and down[0] < no_set[0] < down[1], "the outage left no working set"
    retries = [t for t, k, text in kinds if k == "reconfigured" and "re-admitted" in text]
    assert retries and retries[0] - no_set[0] >= cl.pilot.params.retry_after_s - 0.2
    assert cl.pilot.route_done and cl.pilot.active == [0, 1]
    assert not cl.pilot.failed


def test_no_command_after_route_end_stops_thrusters():
    cl = ClosedLoop(cfg=SimConfig(seed=6), start_en=(0.0, 0.0))
    limit = cl.pilot.params.command_stop_after_s
    # A route that takes longer than the limit: the boat still holds at its end.
    cl.pilot.on_route(cl.route(np.array([[0.0, 15.0], [0.0, -15.0], [0.0, 15.0], [0.0, -15.0],
                                         [0.0, 15.0], [0.0, -15.0], [0.0, 0.0]])), 0.0)
    cl.run(3 * limit, until=lambda c: c.pilot.route_done)
    assert cl.pilot.mode == "hold"
    done_s = cl.t
    assert done_s > limit
    cl.run(done_s + limit + 2.0 - cl.t)
    stops = [t for t, k, txt in cl.trace.events if k == "failsafe" and "no route" in txt]
    # Counted from the route's end, not from the route message at t = 0.
    assert stops and done_s + limit - 0.5 <= stops[0] <= done_s + limit + 0.5
    t, _, _, thrust = cl.trace.arrays()
    assert np.all(np.abs(thrust[t >= stops[0] + 0.5]).sum(axis=1) == 0)


def test_geofence_refuses_outside_waypoints_and_holds_inside():
    # A U-shaped lake: a leg between the arms crosses land.
    lake = [(0, 0), (100, 0), (100, 100), (70, 100), (70, 30), (30, 30), (30, 100), (0, 100)]
    fence = Geofence(lake, margin_m=3.0)
    cl = ClosedLoop(cfg=SimConfig(seed=7), start_en=(15.0, 60.0), fence=fence)
    cl.pilot.on_route(cl.route(np.array([[15.0, 80.0], [150.0, 80.0]]), route_id=1), 0.0)
    kinds = cl.pilot.take_events()
    assert any(k == "route_refused" and "[1]" in txt for k, txt in kinds)
    cl.pilot.on_route(cl.route(np.array([[15.0, 80.0], [85.0, 80.0]]), route_id=2), 0.0)
    cl.run(120.0)
    en = np.array(cl.trace.en)
    assert all(fence.contains(e, n) for e, n in en)
    assert min(fence.polygon.exterior.distance(Point(p)) for p in en) > 1.5
    assert cl.trace.nav[-1].mode == "failsafe" and "geofence" in cl.trace.nav[-1].reason
    assert not cl.pilot.route_done


def test_low_battery_returns_to_dock():
    dock = (0.0, -20.0)
    cl = ClosedLoop(cfg=SimConfig(seed=8), start_en=START, dock_en=dock)
    cl.pilot.on_route(cl.route(zigzag_en()), 0.0)
    cl.run(30.0)
    cl.pilot.on_battery(Battery(boat="b1", t=cl.t, voltage_v=13.0, energy_wh=10.0,
                                capacity_wh=100.0), cl.t)
    cl.run(300.0, until=lambda c: c.pilot.mode == "docked")
    assert cl.pilot.mode == "docked"
    assert math.hypot(cl.state.east_m - dock[0], cl.state.north_m - dock[1]) < 3.5
    kinds = [k for _, k, _ in cl.trace.events]
    assert "low_battery" in kinds and "docked" in kinds
    assert np.all(cl.thrust == 0)
    # A failsafe return abandons the route: NavState names none and it is not done.
    assert cl.trace.nav[-1].route_id == -1 and not cl.trace.nav[-1].route_done


def test_pause_resume_abort():
    cl = ClosedLoop(cfg=SimConfig(seed=9), start_en=START)
    cl.pilot.on_route(cl.route(zigzag_en()), 0.0)
    cl.run(20.0)
    cl.pilot.on_mission(MissionCommand(boat="b1", t=cl.t, action="pause"), cl.t)
    at = np.array([cl.state.east_m, cl.state.north_m])
    cl.run(30.0)
    assert cl.trace.nav[-1].mode == "paused"
    assert np.hypot(*(np.array([cl.state.east_m, cl.state.north_m]) - at)) < 6.0
    cl.pilot.on_mission(MissionCommand(boat="b1", t=cl.t, action="resume"), cl.t)
    cl.run(5.0)
    assert cl.trace.nav[-1].mode == "follow"
    cl.pilot.on_mission(MissionCommand(boat="b1", t=cl.t, action="abort"), cl.t)
    cl.run(1.0)
    assert cl.trace.nav[-1].mode == "stopped" and np.all(cl.thrust == 0)


def test_route_ending_short_of_the_dock_keeps_its_id_on_the_way_in():
    dock = (30.0, -25.0)
    cl = ClosedLoop(cfg=SimConfig(seed=10), start_en=(0.0, 0.0), dock_en=dock)
    route = cl.route(np.array([[0.0, 20.0], [30.0, 20.0], [30.0, 0.0]]), end="dock")
    cl.pilot.on_route(route, 0.0)
    cl.run(300.0, until=lambda c: c.pilot.mode == "docked")
    assert cl.pilot.mode == "docked"
    assert math.hypot(cl.state.east_m - dock[0], cl.state.north_m - dock[1]) < 3.5
    returning = [n for n in cl.trace.nav if n.mode == "return"]
    # The last 25 m to the dock are the pilot's own return, still under the route's id.
    assert returning and all(n.route_id == route.route_id and n.route_done for n in returning)
    assert cl.trace.nav[-1].route_id == route.route_id and cl.trace.nav[-1].route_done


def test_route_ending_at_dock_docks():
    dock = (30.0, 0.0)
    cl = ClosedLoop(cfg=SimConfig(seed=10), start_en=(0.0, 0.0), dock_en=dock)
    cl.pilot.on_route(cl.route(np.array([[0.0, 20.0], [30.0, 20.0], [30.0, 0.0]]), end="dock"), 0.0)
    cl.run(200.0, until=lambda c: c.pilot.mode == "docked")
    assert cl.pilot.mode == "docked" and cl.pilot.route_done
    assert cl.trace.nav[-1].route_done


class FlickeringFence(Geofence):
    """A fence whose check of the stretch ahead flips at every call between t0 and t1,
    as it did along a shore in the default mission (8 holds and clears in 10 s)."""

    def __init__(self, polygon, t0: float, t1: float, clock):
        super().__init__(polygon, margin_m=3.0)
        self.t0, self.t1, self.clock, self.calls = t0, t1, clock, 0

    def guard(self, east_m, north_m, course_rad, reach_m):
        self.calls += 1
        if self.t0 <= self.clock() < self.t1 and self.calls % 2:
            return self.safe_point(east_m, north_m)
        return None


def _flicker(t0, t1, run_s):
    """Follow the zig-zag on open water whose fence check flickers from t0 to t1;
    the closed loop and its failsafe events (t, kind)."""
    lake = [(-200, -200), (200, -200), (200, 200), (-200, 200)]
    cl = ClosedLoop(cfg=SimConfig(seed=3), start_en=START)
    cl.pilot.fence = FlickeringFence(lake, t0, t1, lambda: cl.t)
    cl.pilot.on_route(cl.route(zigzag_en()), 0.0)
    cl.run(run_s)
    return cl, [(t, k) for t, k, txt in cl.trace.events if k.startswith("failsafe")]


def test_a_flickering_geofence_check_is_one_hold_and_one_event():
    cl, ev = _flicker(20.0, 30.0, 60.0)
    assert [k for _, k in ev] == ["failsafe", "failsafe_cleared"], ev
    start, end = ev[0][0], ev[1][0]
    assert 20.0 <= start < 20.5 and 31.5 <= end < 32.5  # held until 2 s after the last flicker
    modes = [n.mode for n in cl.trace.nav if start + 0.2 < n.t < end - 0.2]
    assert set(modes) == {"failsafe"}


def test_a_short_geofence_alarm_still_holds_the_minimum_time():
    _, ev = _flicker(20.0, 20.15, 40.0)
    assert [k for _, k in ev] == ["failsafe", "failsafe_cleared"], ev
    assert ev[1][0] - ev[0][0] >= PilotParams().fence_min_hold_s


@pytest.mark.parametrize("mode", ["docked", "idle"])
def test_low_battery_at_the_dock_does_not_return_and_says_so(mode):
    dock = (0.0, -20.0)
    cl = ClosedLoop(cfg=SimConfig(seed=8), start_en=dock, dock_en=dock)
    cl.run(5.0)  # fixes arrive: the pilot knows where it is
    if mode == "docked":
        cl.pilot._set_mode("docked", "test")
    cl.pilot.on_battery(Battery(boat="b1", t=cl.t, voltage_v=13.0, energy_wh=10.0,
                                capacity_wh=100.0), cl.t)
    cl.run(10.0)
    events = cl.pilot.take_events() + [(k, txt) for _, k, txt in cl.trace.events]
    low = [txt for k, txt in events if k == "low_battery"]
    assert len(low) == 1 and "at the dock: staying there" in low[0] and "returning" not in low[0]
    assert cl.pilot.mode == mode
    assert all(n.mode != "return" for n in cl.trace.nav)
