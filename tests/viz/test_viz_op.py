"""The viz operator writes a Rerun recording that loads back with the mission's entities."""

import socket

import pytest
from rerun.chunk import RrdReader

from oboat import codec
from oboat.harness import Harness
from oboat.messages import GpsFix, StagePlan, WaterSample, Waypoint
from oboat.operator import MissionContext, ParamError
from oboat.testing import running, wait_until
from operators.viz.viz_op import Viz
from tests.viz.synth_mission import make_mission


def input_for(key: str):
    """The viz input that subscribes to ``key`` (oboat/<boat>/...), or None."""
    rel = key.split("/", 2)[2].split("/")
    for name, inp in Viz.inputs.items():
        pat = inp.key.split("/")
        if len(pat) == len(rel) and all(a in ("*", b) for a, b in zip(pat, rel)):
            return name
    return None


def _entities(path):
    rows: dict[str, int] = {}
    timelines: set[str] = set()
    for chunk in RrdReader(path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        timelines.update(chunk.timeline_names)
    return rows, timelines


def _strips(path, entity: str) -> list[int]:
    """Points of each strip of ``entity``'s LineStrips2D rows in a recording."""
    out = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity:
            for row in chunk.to_record_batch().column("LineStrips2D:strips").to_pylist():
                out += [len(strip) for strip in row]
    return out


def test_a_geojson_area_is_drawn_with_each_of_its_islands(tmp_path):
    from tests.viz.synth_mission import write_two_island_lake

    geo = write_two_island_lake(tmp_path / "farm.geojson")
    path = tmp_path / "m.rrd"
    h = Harness(Viz, {"save": str(path)}, mission=MissionContext(area=str(geo))).start()
    h.stop()
    assert _strips(path, "/area/shoreline") == [5]  # the outer shore: 4 corners, closed
    assert _strips(path, "/area/islands") == [4, 5]  # a triangle and a square island


def test_a_mission_without_an_area_gets_no_shoreline_and_a_bad_one_is_refused(tmp_path):
    path = tmp_path / "m.rrd"
    h = Harness(Viz, {"save": str(path)}).start()
    h.feed("gps", GpsFix(boat="b1", t=0.0, lat_deg=59.91, lon_deg=10.75), "oboat/b1/sensor/gps")
    h.stop()
    assert not any(e.startswith("/area") for e in _entities(path)[0])
    with pytest.raises(ParamError, match="no lake 'smal'"):
        Viz.check(Viz.decode_params({}), MissionContext(area="smal"))
    with pytest.raises(Exception, match="unknown field `lake`"):
        Viz.decode_params({"lake": "small"})


def test_recording_has_every_entity_of_the_tree(tmp_path):
    path = tmp_path / "out" / "m.rrd"
    msgs = make_mission(seed=1)
    h = Harness(Viz, {"save": str(path)}, mission=MissionContext(area="small")).start()
    fed = 0
    for key, msg in msgs:
        if input_for(key) is not None:  # what the runtime would deliver
            h.feed(input_for(key), msg, key)
            fed += 1
    assert fed == len(msgs) - sum(k.endswith(("/sim/clock", "/habitat/metrics")) for k, _ in msgs)
    h.stop()
    assert path.stat().st_size > 10_000
    rows, timelines = _entities(path)
    want = {"/area/shoreline", "/boat/pose", "/boat/track", "/truth/pose", "/truth/track", "/plan/stage1",
            "/plan/stage2", "/fish", "/rois", "/habitat/map/0", "/habitat/map/1", "/events",
            "/water/ph", "/water/temp_c", "/water/do_mgl", "/water/turbidity_ntu",
            "/battery/energy_wh", "/nav/cross_track_m",
            "/samples/ph", "/samples/temp_c", "/samples/do_mgl", "/samples/turbidity_ntu"}
    assert want <= set(rows), sorted(want - set(rows))
    assert "mission" in timelines
    n_water = sum(type(m).__name__ == "WaterSample" for _, m in msgs)
    assert rows["/water/ph"] == n_water  # one scalar per sample
    assert h.op.unplaced_dropped == 0
    # Every sample was placed on the track; the last redraw holds them all.
    assert len(h.op.samples["ph"]) == n_water


def test_a_sample_before_its_fixes_waits_and_is_placed(tmp_path):
    h = Harness(Viz, {"save": str(tmp_path / "m.rrd"), "origin_lat_deg": 59.91, "origin_lon_deg": 10.75}).start()
    h.feed("gps", GpsFix(boat="b1", t=0.0, lat_deg=59.91, lon_deg=10.75), "oboat/b1/sensor/gps")
    h.feed("water", WaterSample(boat="b1", t=1.0, ph=7.0), "oboat/b1/sensor/water")  # newer than any fix
    assert len(h.op.samples["ph"]) == 0 and len(h.op.unplaced) == 1
    h.feed("gps", GpsFix(boat="b1", t=2.0, lat_deg=59.91 + 2e-5, lon_deg=10.75), "oboat/b1/sensor/gps")
    assert len(h.op.samples["ph"]) == 1 and not h.op.unplaced
    pt = h.op.samples["ph"].points[0]
    assert pt[0] == pytest.approx(0.0, abs=1e-6) and pt[1] == pytest.approx(1.113, abs=0.01)  # half way
    h.feed("gps", GpsFix(boat="b2", t=3.0, lat_deg=0.0, lon_deg=0.0), "oboat/b2/sensor/gps")  # other boat
    assert h.op.counts["GpsFix"] == 2
    h.stop()


@pytest.mark.parametrize("bad,match", [
    ({"save": "", "live": False}, "nothing to do"), ({"origin_lat_deg": 59.0}, "both"),
    ({"origin_lat_deg": 95.0, "origin_lon_deg": 0.0}, "out of range"), ({"track_max_points": 1}, "track_max_points"),
    ({"live_mode": "tv"}, "live_mode"), ({"max_gap_s": 0}, "max_gap_s"),
    ({"pose_period_s": -1}, "pose_period_s"),
])
def test_bad_params_are_rejected(bad, match):
    with pytest.raises(Exception, match=match):
        Viz.decode_params(bad)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_live_serve_mode_also_saves(tmp_path):
    path = tmp_path / "live.rrd"
    h = Harness(Viz, {"save": str(path), "live": True, "live_mode": "serve", "grpc_port": _free_port(),
                      "origin_lat_deg": 59.91, "origin_lon_deg": 10.75}).start()
    h.feed("gps", GpsFix(boat="b1", t=0.0, lat_deg=59.91, lon_deg=10.75), "oboat/b1/sensor/gps")
    h.stop()
    assert "/boat/pose" in _entities(path)[0]


def test_end_to_end_on_the_router(tmp_path, router):
    path = tmp_path / "e2e.rrd"
    client = router.client()
    pub = client.declare_publisher("oboat/b1/sensor/water")
    with running(router, Viz, name="viz", params={"save": str(path)}) as node:
        # Re-publish until the subscription is live (the node counts what it received).
        wait_until(lambda: (pub.put(codec.encode(WaterSample(boat="b1", t=0.0, ph=7.0))),
                            node.received.get("oboat/b1/sensor/water", 0) > 0)[1], 10, interval_s=0.05)
        for i in range(1, 50):
            pub.put(codec.encode(WaterSample(boat="b1", t=float(i), ph=7.0 + i / 100)))
        wait_until(lambda: node.received.get("oboat/b1/sensor/water", 0) >= 50, 10)
    rows, _ = _entities(path)
    assert rows.get("/water/ph", 0) >= 50


@pytest.mark.parametrize("period_s,drawn", [(1.0, 3), (0.0, 11)])
def test_poses_are_drawn_once_per_pose_period(tmp_path, period_s, drawn):
    path = tmp_path / "p.rrd"
    h = Harness(Viz, {"save": str(path), "origin_lat_deg": 59.91, "origin_lon_deg": 10.75,
                      "pose_period_s": period_s}).start()
    for i in range(11):  # 5 Hz for 2 s
        h.feed("gps", GpsFix(boat="b1", t=0.2 * i, lat_deg=59.91 + i * 1e-6, lon_deg=10.75),
               "oboat/b1/sensor/gps")
    h.stop()
    rows, _ = _entities(path)
    assert rows["/boat/pose"] == drawn
    assert len(h.op.history._t) == 11  # the track keeps every fix


def test_only_the_drawn_keys_are_subscribed():
    assert input_for("oboat/b1/cmd/thrusters") is None
    assert input_for("oboat/b1/sensor/thrusters") is None
    assert input_for("oboat/b1/sim/clock") is None
    assert input_for("oboat/b1/plan/stage2") == "plans"


def test_a_viewer_started_late_still_draws_the_plan(tmp_path, router):
    import zenoh.ext as zext

    path = tmp_path / "late.rrd"
    client = router.client()
    # The runtime's publisher of an Output(history=1): the last plan is kept for late joiners.
    pub = zext.declare_advanced_publisher(client, "oboat/b1/plan/stage1",
                                          cache=zext.CacheConfig(max_samples=1),
                                          sample_miss_detection=zext.MissDetectionConfig(heartbeat=0.5),
                                          publisher_detection=True)
    wps = [Waypoint(59.91, 10.75), Waypoint(59.9102, 10.75)]
    pub.put(codec.encode(StagePlan(boat="b1", t=5.0, stage=1, route_id=1, waypoints=wps,
                                   length_m=22.0, energy_wh=0.5)))
    with running(router, Viz, name="viz", params={"save": str(path), "origin_lat_deg": 59.91,
                                                  "origin_lon_deg": 10.75}) as node:
        wait_until(lambda: node.received.get("oboat/b1/plan/stage1", 0) >= 1, 10)
    assert "/plan/stage1" in _entities(path)[0]
