"""The pilot operator in the in-process harness with scripted inputs."""

import dataclasses
import json
import logging
import re

import numpy as np
import pytest

from oboat.harness import Harness
from oboat.messages import GpsFix, Heading, MissionCommand, Route, ThrusterStatus, Waypoint
from oboat.operator import MissionContext, ParamError
from operators.control.pilot import PilotParams
from operators.control.pilot_op import PilotOperator, geofence_of
from operators.domain.area import area_from_geojson
from operators.geodesy import LocalFrame

ORIGIN = (59.91, 10.75)
#: A square of about 200 m around the origin, the dock 50 m south of it ([lon, lat]).
SQUARE = [[ORIGIN[1] + de / 55_600, ORIGIN[0] + dn / 111_000]
          for de, dn in [(-100, -100), (100, -100), (100, 100), (-100, 100), (-100, -100)]]
AREA = MissionContext(area="square.geojson")


@pytest.fixture(autouse=True)
def square_area(tmp_path, monkeypatch):
    """``square.geojson`` in the working directory: the mission's area of these tests."""
    (tmp_path / "square.geojson").write_text(json.dumps({
        "type": "Feature", "geometry": {"type": "Polygon", "coordinates": [SQUARE]},
        "properties": {"origin": [ORIGIN[1], ORIGIN[0]],
                       "dock": [ORIGIN[1], ORIGIN[0] - 50 / 111_000]}}))
    monkeypatch.chdir(tmp_path)


def make(**extra):
    return Harness(PilotOperator, params=extra, mission=AREA).start()


def ll(frame, e, n):
    lat, lon = frame.to_geodetic(e, n)
    return float(lat), float(lon)


def feed_pose(h, frame, e=0.0, n=0.0, hdg=0.0):
    lat, lon = ll(frame, e, n)
    h.feed("gps", GpsFix(boat="b1", t=h.now(), lat_deg=lat, lon_deg=lon, speed_mps=0.0))
    h.feed("heading", Heading(boat="b1", t=h.now(), heading_deg=hdg, rate_dps=0.0))


def following():
    """A pilot with a pose, following a route 60 m north: (harness, frame)."""
    h = make()
    frame = LocalFrame(*ORIGIN)
    feed_pose(h, frame)
    h.feed("route", Route(boat="b1", t=0.0, route_id=1, stage=1,
                          waypoints=[Waypoint(*ll(frame, 0.0, 60.0))]))
    return h, frame


def test_operator_follows_and_publishes():
    h = make()
    frame = LocalFrame(*ORIGIN)
    feed_pose(h, frame)
    n_cmd = len(h.published["thrust"])
    assert n_cmd == 1  # one thruster command right after the heading message (none after GPS)
    wps = [Waypoint(*ll(frame, 0.0, 40.0)), Waypoint(*ll(frame, 30.0, 40.0))]
    h.feed("route", Route(boat="b1", t=0.0, route_id=1, stage=1, waypoints=wps))
    assert any(e.kind == "route_accepted" for e in h.published["event"])
    h.advance(1.0)
    navs = h.published["nav"]
    # The heading message's step at 0 (idle); with no heading since, the timer
    # steps once FALLBACK_STEP_S has passed (the ticks at 0.4 and 0.8), and
    # NavState goes out at once when following starts; then one per
    # nav_period_s (0.5 s), at the first step after it (1.2, after this second).
    assert [round(n.t, 3) for n in navs] == [0.0, 0.4]
    assert navs[0].mode == "idle"
    assert navs[-1].mode == "follow" and navs[-1].route_id == 1
    assert navs[-1].distance_to_go_m == pytest.approx(70.0, abs=1.0)
    thrust = h.published["thrust"][-1].thrust_n
    assert len(thrust) == 3 and thrust[2] == 0.0 and thrust[0] > 0 > thrust[1]  # surge ahead
    h.stop()
    assert h.published["thrust"][-1].thrust_n == [0.0, 0.0, 0.0]


def test_nav_period_sets_the_nav_rate_and_the_timer_steps_only_without_heading():
    h = make(nav_period_s=0.1)
    frame = LocalFrame(*ORIGIN)
    feed_pose(h, frame)
    h.advance(1.0)
    # No heading after t = 0: the timer steps every FALLBACK_STEP_S (on its 0.1 s
    # ticks: 0.4 s), NavState goes out at every step, and the motors get a command
    # at the first step FALLBACK_COMMAND_S after the last one.
    assert [round(n.t, 3) for n in h.published["nav"]] == [0.0, 0.4, 0.8]
    assert [round(c.t, 3) for c in h.published["thrust"]] == [0.0, 0.8]
    with pytest.raises(Exception, match="nav_period_s"):
        PilotOperator.decode_params({"nav_period_s": -1})


def test_operator_refuses_outside_route_and_reports_failures():
    h = make()
    frame = LocalFrame(*ORIGIN)
    feed_pose(h, frame)
    bad = [Waypoint(*ll(frame, 0.0, 40.0)), Waypoint(*ll(frame, 0.0, 400.0))]
    h.feed("route", Route(boat="b1", t=0.0, route_id=1, stage=1, waypoints=bad))
    ev = [e for e in h.published["event"] if e.kind == "route_refused"]
    assert ev and "[1]" in ev[0].text
    good = [Waypoint(*ll(frame, 0.0, 40.0))]
    h.feed("route", Route(boat="b1", t=0.0, route_id=2, stage=1, waypoints=good))
    for _ in range(20):  # thruster 1 gives no rpm while commanded
        h.advance(0.1)
        feed_pose(h, frame)
        cmd = h.published["thrust"][-1].thrust_n
        rpm = [560.0 * np.sign(c) * np.sqrt(abs(c)) for c in cmd]
        rpm[1] = 0.0
        h.feed("thrusters", ThrusterStatus(boat="b1", t=h.now(), rpm=rpm,
                                           current_a=[2.0, 0.05, 2.0]))
    kinds = [e.kind for e in h.published["event"]]
    assert "thruster_failure" in kinds and "reconfigured" in kinds
    assert h.published["nav"][-1].active_thrusters == [0, 2]
    h.feed("mission", MissionCommand(boat="b1", t=h.now(), action="abort"))
    h.advance(0.2)
    assert h.published["nav"][-1].mode == "stopped"
    assert h.published["thrust"][-1].thrust_n == [0.0, 0.0, 0.0]
    h.stop()


def test_operator_watchdog_stops_without_gps():
    h, frame = following()
    limit = h.op.params.pilot.gps_stop_after_s
    for _ in range(int(limit / 0.1) + 15):  # heading keeps coming, GPS does not
        h.advance(0.1)
        h.feed("heading", Heading(boat="b1", t=h.now(), heading_deg=0.0, rate_dps=0.0))
    late = [m for m in h.published["thrust"] if m.t >= limit + 0.5]
    assert late and all(m.thrust_n == [0.0, 0.0, 0.0] for m in late)
    assert h.published["nav"][-1].mode == "failsafe"
    h.stop()


def test_the_fence_and_dock_are_the_mission_area_and_bad_params_are_refused():
    h = make()
    assert h.op.pilot.dock_en == pytest.approx((0.0, -50.0), abs=0.5)
    assert h.op.pilot.fence.polygon.area == pytest.approx(200 * 200, rel=0.02)
    assert h.op.pilot.fence.margin_m == h.op.params.pilot.fence_margin_m == 3.0
    h.stop()
    h = Harness(PilotOperator, params={}, mission=MissionContext(area="demo", seed=3)).start()
    assert h.op.pilot.fence.polygon.interiors  # the demo lake's island is outside the fence
    h.stop()
    with pytest.raises(ParamError, match="no survey area declared"):
        Harness(PilotOperator, params={}).start()
    with pytest.raises(Exception, match="unknown field"):
        PilotOperator.decode_params({"geofence": [[1.0, 2.0]]})
    with pytest.raises(Exception):
        Harness(PilotOperator, params={"pilot": {"los": {"lookahead_m": -1}}})
    with pytest.raises(Exception):
        Harness(PilotOperator, params={"no_such": 1})


def test_the_fence_keeps_the_larger_margin_the_pilots_or_the_waters():
    square = area_from_geojson("square.geojson")
    wide = dataclasses.replace(square, fence_margin_m=8.0)
    assert geofence_of(square, PilotParams()).margin_m == 3.0
    assert geofence_of(wide, PilotParams()).margin_m == 8.0
    assert geofence_of(wide, PilotParams(fence_margin_m=12.0)).margin_m == 12.0


def test_an_older_route_arriving_late_is_ignored():
    h = make()
    frame = LocalFrame(*ORIGIN)
    feed_pose(h, frame)
    a = [Waypoint(*ll(frame, 0.0, 40.0))]
    b = [Waypoint(*ll(frame, 30.0, -40.0))]
    h.feed("route", Route(boat="b1", t=5.0, route_id=2, stage=2, waypoints=b))
    h.feed("route", Route(boat="b1", t=1.0, route_id=1, stage=1, waypoints=a))  # another cache
    h.feed("route", Route(boat="b1", t=5.0, route_id=2, stage=2, waypoints=b))  # a re-send
    accepted = [e for e in h.published["event"] if e.kind == "route_accepted"]
    assert len(accepted) == 1 and "route 2" in accepted[0].text
    h.advance(0.5)
    assert h.published["nav"][-1].route_id == 2


def _follow_for(h, frame, seconds, heading_t=lambda now: now):
    """Advance ``seconds`` feeding a 5 Hz heading (stamped ``heading_t(now)``) and a 2 Hz fix."""
    for k in range(int(round(seconds / 0.1))):
        h.advance(0.1)
        if k % 2 == 0:
            h.feed("heading", Heading(boat="b1", t=heading_t(h.now()), heading_deg=0.0,
                                      rate_dps=0.0))
        if k % 5 == 0:
            lat, lon = ll(frame, 0.0, 0.0)
            h.feed("gps", GpsFix(boat="b1", t=h.now(), lat_deg=lat, lon_deg=lon, speed_mps=0.0))


def test_the_pilots_own_gap_is_not_the_sensors_silence():
    h, frame = following()
    _follow_for(h, frame, 2.0)
    assert h.published["nav"][-1].mode == "follow"
    # The pilot's process waited 3 s for a core: its timer runs before the
    # headings that came meanwhile are handed to it.
    h.jump(h.now() + 3.0)
    h.advance(0.1)
    assert h.published["nav"][-1].mode == "follow", h.published["nav"][-1].reason
    assert h.op.pilot.own_gaps == 1 and h.op.pilot.own_gap_total_s == pytest.approx(2.5, abs=0.15)
    _follow_for(h, frame, 1.0)
    # A heading that really stops is still found, within the field limit (1 s).
    stopped_at = h.now()
    for _ in range(15):
        h.advance(0.1)
    assert h.published["nav"][-1].mode == "failsafe"
    assert h.published["nav"][-1].reason == "heading lost: thrusters stopped"
    lost = [n for n in h.published["nav"] if n.reason.startswith("heading lost")]
    assert lost[0].t - stopped_at <= h.op.params.pilot.heading_stop_after_s + 0.5
    assert h.op.pilot.own_gaps == 1
    h.stop()


def test_stale_headings_keep_no_watchdog_alive_and_feed_no_failure_detector(caplog):
    h, frame = following()
    _follow_for(h, frame, 2.0)
    motion = h.op.pilot.thrusters.motion
    rate_before = motion._rate
    # Every heading from now on was measured 3 s before it arrives.
    with caplog.at_level(logging.INFO):
        _follow_for(h, frame, 2.0, heading_t=lambda now: now - 3.0)
    assert h.op.pilot.stale == {"heading": 10}
    # The failsafe's log says what it was judged on: a heading that came, but old.
    said = re.search(r"pilot: failsafe at t=[\d.]+ s: heading silent ([\d.]+) s, the last "
                     r"one stamped ([\d.]+) s before, (\d+) stale; gps silent ([\d.]+) s", caplog.text)
    assert said, caplog.text
    silent, age, stale, gps = float(said[1]), float(said[2]), int(said[3]), float(said[4])
    assert h.op.params.pilot.heading_stop_after_s <= silent < 1.2
    assert 2.9 <= age <= 3.3 and stale >= 4 and gps < 1.0
    ran = re.search(r"a handler ran ([\d.]+) s before this one", caplog.text)
    assert ran and float(ran[1]) <= 0.1 + 1e-6, caplog.text  # the pilot itself kept running
    assert motion._rate == rate_before  # no rate sample reached the motion test
    assert h.published["nav"][-1].reason == "heading lost: thrusters stopped"
    assert h.published["thrust"][-1].thrust_n == [0.0, 0.0, 0.0]
    # Fresh ones again: the route goes on.
    _follow_for(h, frame, 1.0)
    assert h.published["nav"][-1].mode == "follow"
    with caplog.at_level(logging.INFO):
        h.stop()
    assert "pilot: stale heading 10; its own gaps 0 (0.0 s)" in caplog.text


def test_sensors_that_come_up_after_the_pilot_are_not_lost_before_it_has_a_task():
    h = make()
    frame = LocalFrame(*ORIGIN)
    for _ in range(50):  # 5 s with no sensor at all: the boat drives nothing
        h.advance(0.1)
    assert not [e for e in h.published["event"] if e.kind == "failsafe"]
    assert h.published["thrust"][-1].thrust_n == [0.0, 0.0, 0.0]
    # A route, and still no compass: now it is lost, within the field limit.
    h.feed("route", Route(boat="b1", t=h.now(), route_id=1, stage=1,
                          waypoints=[Waypoint(*ll(frame, 0.0, 60.0))]))
    routed_at = h.now()
    for _ in range(15):
        h.advance(0.1)
    lost = [e for e in h.published["event"] if e.kind == "failsafe"]
    assert lost and lost[0].text == "heading lost: thrusters stopped"
    assert lost[0].t - routed_at <= h.op.params.pilot.heading_stop_after_s + 0.15
    h.stop()
