"""The whole mission on the small lake, as a user runs it: `oboat run FILE`.

One run, then: it ends by itself with exit 0; the ROIs it found overlap the
simulator's true fish hotspots; every sample published on the boat's sensor
keys (as seen by a subscriber of this test) is in the shore store; the report
has all its sections; the Rerun recording loads back.
"""

import re
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage
import yaml
from rerun.chunk import RrdReader
from shapely.geometry import Point

from oboat.messages import GpsFix, WaterSample
from oboat.session import open_client
from oboat.testing import Collector, wait_until
from operators.domain.area import make_lake
from operators.recorder.store import MissionStore
from operators.sim.sonar import schools_in_beam
from operators.sim.world import World, WorldParams
from operators.sim.missions import write_mission


pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    d = tmp_path_factory.mktemp("mission")
    m = write_mission(d, name="mission", speedup=40.0, timeout_s=480.0)
    flow = yaml.safe_load(m.path.read_text())
    flow["operators"]["viz"] = {"run": "operators.viz.viz_op", "on": "shore",
                                "with": {"save": str(d / "mission.rrd")}}
    flow["mission"]["report"] = {"store": str(m.shore_store), "out": str(d / "report")}
    m.path.write_text(yaml.safe_dump(flow, sort_keys=False))
    proc = subprocess.Popen([sys.executable, "-m", "oboat.cli", "run", str(m.path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    # Follow the boat's sensor keys from the mission's own router.
    session = wait_until(lambda: _try_open(m.shore_endpoint), 60, what="mission router")
    seen_gps = Collector(session, "oboat/b1/sensor/gps", GpsFix)
    seen_water = Collector(session, "oboat/b1/sensor/water", WaterSample)
    try:
        out, _ = proc.communicate(timeout=540)
    finally:
        if proc.poll() is None:
            proc.kill()
    seen = {"gps": list(seen_gps.messages), "water": list(seen_water.messages)}
    session.close()
    return {"dir": d, "mission": m, "code": proc.returncode, "out": out, "seen": seen}


def _try_open(endpoint):
    try:
        s = open_client([endpoint])
    except Exception:
        return None
    return s


def test_mission_ends_by_itself_with_a_summary(mission):
    assert mission["code"] == 0, mission["out"][-3000:]
    assert re.search(r"boat b1: stage 4 done", mission["out"])
    assert "x real time" in mission["out"]


def test_rois_overlap_the_true_hotspots(mission):
    store = MissionStore(mission["mission"].shore_store, readonly=True)
    rois = store.last("RoiSet")
    store.close()
    assert rois is not None and rois.rois
    world = World(make_lake("small", 7), WorldParams(), 7, ["b1"])
    lake = world.area
    frame = lake.frame
    # The true fish probability on a 2 m grid over the water.
    minx, miny, maxx, maxy = lake.polygon.bounds
    ee, nn = np.meshgrid(np.arange(minx, maxx, 2.0), np.arange(miny, maxy, 2.0))
    inside = np.array([lake.polygon.contains(Point(e, n))
                       for e, n in zip(ee.ravel(), nn.ravel())]).reshape(ee.shape)
    p = np.where(inside, world.truth.probability(world.fields.sample(ee, nn, 0.0)), 0.0)
    in_roi = np.zeros(ee.shape, bool)
    for r in rois.rois:
        re_, rn = frame.to_local(r.lat_deg, r.lon_deg)
        in_roi |= np.hypot(ee - re_, nn - rn) <= r.radius_m
    in_roi &= inside
    assert 0 < in_roi.sum() < inside.sum()
    # Fish are likelier inside the regions of interest than in the rest of the lake.
    assert p[in_roi].mean() > 2 * p[inside & ~in_roi].mean()
    # The hotspots are areas (p > 0.5, 100 m2 or more): the largest and at
    # least half of them overlap a region of interest.
    labels, k = ndimage.label(p > 0.5)
    spots = sorted((labels == i for i in range(1, k + 1)), key=lambda m: -m.sum())
    spots = [m for m in spots if m.sum() * 4.0 >= 100.0]
    hit = [bool((m & in_roi).any()) for m in spots]
    assert spots and hit[0] and sum(hit) >= len(spots) / 2, hit


def test_fish_events_arrive_on_the_pings_with_a_school_in_the_beam(mission):
    # FishEvent has no rate of its own: the sounder reports one on each ping
    # (sonar_period_s) that has a school in its cone, with probability
    # p_detect. Through the emulated sounder, the driver and the router, the
    # store's events must match the simulator's beam at the true pose.
    store = MissionStore(mission["mission"].shore_store, readonly=True)
    poses = list(store.messages(type="TruePose"))
    pings = np.array([d.t for d in store.messages(type="Depth")])
    events = np.sort([f.t for f in store.messages(type="FishEvent")])
    store.close()
    world = World(make_lake("small", 7), WorldParams(), 7, ["b1"])
    pt = np.array([q.t for q in poses])
    pe, pn = np.array([q.east_m for q in poses]), np.array([q.north_m for q in poses])
    in_beam = np.array([bool(schools_in_beam(float(np.interp(t, pt, pe)), float(np.interp(t, pt, pn)),
                                             float(t), world.schools, world.bathymetry,
                                             world.params.sonar)) for t in pings])
    near = np.array([np.any(np.abs(events - t) <= 0.3) for t in pings])
    assert in_beam.sum() >= 50 and len(events) >= 50
    p_detect = world.params.sonar.p_detect
    assert near[in_beam].mean() >= p_detect - 0.2, near[in_beam].mean()
    # Off the beam: a few, when a node's clock ran ahead of a stalled
    # simulator for a moment and stamped an event seconds late (0.054 under
    # the whole suite's load; 0.012 alone). Before the clock fix: 0.139.
    assert near[~in_beam].mean() <= 0.10, near[~in_beam].mean()


def test_every_published_sample_is_in_the_store(mission):
    store = MissionStore(mission["mission"].shore_store, readonly=True)
    for kind, typ in (("gps", "GpsFix"), ("water", "WaterSample")):
        stored = {(m.t, m.boat) for m in store.messages(type=typ)}
        seen = mission["seen"][kind]
        assert len(seen) > 20, kind
        missing = [m for m in seen if (m.t, m.boat) not in stored]
        assert not missing, f"{len(missing)} of {len(seen)} {kind} samples not stored"
    store.close()


def test_report_has_all_its_sections(mission):
    html = (mission["dir"] / "report" / "report.html").read_text()
    for section in ("route", "water", "fish", "rois", "maps", "metrics"):
        assert f'<section id="{section}"' in html, section
    assert "survey area: small," in html  # oboat run hands the mission's area to the report
    pngs = list((mission["dir"] / "report").glob("*.png"))
    assert len(pngs) >= 4
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rerun_recording_loads_back(mission):
    entities = set()
    for chunk in RrdReader(str(mission["dir"] / "mission.rrd")).stream():
        entities.add(chunk.entity_path)
    for want in ("/area/shoreline", "/boat/pose", "/boat/track", "/plan/stage1", "/plan/stage2",
                 "/rois"):
        assert any(e.startswith(want) for e in entities), (want, sorted(entities)[:20])
