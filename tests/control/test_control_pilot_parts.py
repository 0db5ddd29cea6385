"""The pilot's parts on their own: pose, thruster set, navigator."""

import math

import numpy as np
import pytest

from oboat.messages import GpsFix, Heading, Route, Waypoint
from operators.control.events import Events
from operators.control.failsafe import Geofence, Watchdog
from operators.control.navigator import Navigator
from operators.control.pilot import PilotParams
from operators.control.pose import Pose
from operators.control.thruster_set import ThrusterSet
from operators.domain.boat import default_boat
from operators.geodesy import LocalFrame

FRAME = LocalFrame(59.91, 10.75)


def fix(t, e=0.0, n=0.0, **kw):
    lat, lon = FRAME.to_geodetic(e, n)
    return GpsFix(boat="b1", t=t, lat_deg=float(lat), lon_deg=float(lon), **kw)


def test_pose_keeps_the_last_valid_fix_and_gives_the_motion_test_sog_cog():
    pose = Pose(FRAME, heading_baseline_s=0.2, max_gap_s=0.5)
    assert pose.update_gps(fix(0.0, 10.0, 20.0, speed_mps=1.0, course_deg=90.0), 0.0)
    assert pose.pos_en == pytest.approx([10.0, 20.0], abs=1e-6)
    assert pose.velocity_en == pytest.approx((1.0, 0.0), abs=1e-12)  # east
    assert not pose.update_gps(fix(1.0, 50.0, 50.0, fix_quality=0), 1.0)
    assert pose.pos_en == pytest.approx([10.0, 20.0], abs=1e-6)  # unchanged
    assert pose.update_gps(fix(2.0, 12.0, 20.0), 2.0)  # no SOG/COG: speed from the fixes
    assert pose.velocity_en is None and pose.speed_mps == pytest.approx(1.0, abs=1e-6)


def test_pose_rate_from_headings_is_the_mean_over_the_baseline_at_its_midpoint():
    pose = Pose(FRAME, heading_baseline_s=0.2, max_gap_s=0.5)
    samples = []
    for k in range(6):  # 10 deg/s, a compass at 10 Hz without rate of turn
        t = 0.1 * k
        assert pose.update_heading(Heading(boat="b1", t=t, heading_deg=1.0 * k), t)
        samples.append(pose.rate_sample)
    assert samples[0] is None
    t_mid, rate = samples[-1]
    assert t_mid == pytest.approx(0.4) and rate == pytest.approx(math.radians(10.0))
    assert not pose.update_heading(Heading(boat="b1", t=1.0, heading_deg=math.nan), 1.0)
    assert pose.heading_rad == pytest.approx(math.radians(5.0))


def test_thruster_set_reconfigures_then_gives_up_then_readmits():
    events = Events()
    p = PilotParams()
    ts = ThrusterSet(default_boat(), p.active_thrusters, p.esc, p.motion, 20.0, events)
    assert ts.active == [0, 1] and ts.offset_rad == pytest.approx(0.0, abs=1e-9)
    assert ts.fail(1, "test") and ts.active == [0, 2]
    # Pair (0, 2) pushes along 240 deg; run backwards, 60 deg: the nearer to the old facing.
    assert math.degrees(ts.offset_rad) == pytest.approx(60.0, abs=1e-6)
    assert not ts.fail(1, "again")  # already failed: nothing new
    assert not ts.fail(0, "test") and ts.active is None
    assert [k for k, _ in events.take()] == ["thruster_failure", "reconfigured",
                                             "thruster_failure", "failsafe"]
    assert not ts.retry(100.0) and not ts.retry(119.0)
    assert ts.retry(120.0) and ts.active == [0, 1] and not ts.failed
    assert [k for k, _ in events.take()] == ["reconfigured"]
    with pytest.raises(ValueError, match="only 3 thrusters"):
        ThrusterSet(default_boat(), [0, 3], p.esc, p.motion, 20.0, events)


def test_navigator_refuses_a_route_off_the_water_and_pauses_where_it_is():
    events = Events()
    pose = Pose(FRAME, 0.2, 0.5)
    pose.update_gps(fix(0.0, 0.0, 0.0), 0.0)
    fence = Geofence(np.array([[-50, -50], [50, -50], [50, 50], [-50, 50]], float), 3.0)
    nav = Navigator(PilotParams(), FRAME, pose, Watchdog(120.0, 120.0), events, fence=fence)

    def route(rid, *en):
        wps = [Waypoint(*map(float, FRAME.to_geodetic(e, n))) for e, n in en]
        return Route(boat="b1", t=0.0, route_id=rid, stage=1, waypoints=wps)

    assert not nav.on_route(route(1, (0, 40), (0, 200)))
    assert events.take()[0][0] == "route_refused" and nav.mode == "idle"
    assert nav.on_route(route(2, (0, 40)))
    assert nav.mode == "follow" and not nav.on_route(route(2, (0, 40)))  # a re-send
    course, speed, overlay = nav.course(0.0, 0.1)
    assert course == pytest.approx(0.0, abs=0.05) and speed > 0 and overlay == ""
    nav.on_mission("pause")
    assert nav.mode == "paused" and nav.hold_en == pytest.approx([0.0, 0.0], abs=1e-6)
    nav.on_mission("resume")
    assert nav.mode == "follow"


def test_pose_moves_a_fix_from_the_gps_antenna_to_the_hull_centre():
    # Antenna 0.3 m forward and 0.2 m to starboard; the bow points east.
    pose = Pose(FRAME, 0.2, 0.5, antenna_xy_m=(0.3, 0.2))
    assert pose.update_gps(fix(0.0, 10.3, 19.8), 0.0)  # no heading yet: as received
    assert pose.pos_en == pytest.approx([10.3, 19.8], abs=1e-6)
    pose.update_heading(Heading(boat="b1", t=0.1, heading_deg=90.0, rate_dps=10.0), 0.1)
    # Turning at 10 deg/s, the antenna swings r x offset: its SOG/COG is the hull's plus that.
    r = math.radians(10.0)
    swing_en = (r * -0.2, -r * 0.3)  # (r * dn, -r * de) with (de, dn) = (0.3, -0.2)
    ve, vn = 1.0 + swing_en[0], 0.0 + swing_en[1]
    assert pose.update_gps(fix(0.2, 10.3, 19.8, speed_mps=math.hypot(ve, vn),
                               course_deg=math.degrees(math.atan2(ve, vn))), 0.2)
    assert pose.pos_en == pytest.approx([10.0, 20.0], abs=1e-6)
    assert pose.velocity_en == pytest.approx((1.0, 0.0), abs=1e-9)
    lat, lon = FRAME.to_geodetic(10.0, 20.0)
    assert (pose.lat_deg, pose.lon_deg) == pytest.approx((lat, lon), abs=1e-9)
