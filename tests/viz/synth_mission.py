"""A small synthetic mission (keys + messages) on the simulator's ``small`` lake."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from oboat import messages as m
from operators.domain.area import make_lake
from operators.geodesy import LocalFrame
from operators.recorder.store import MissionStore

LAKE = "small"


def write_two_island_lake(path: Path) -> Path:
    """A GeoJSON lake of about 220 m x 220 m with two islands (a triangle and a square)."""
    shore = [[10.748, 59.909], [10.752, 59.909], [10.752, 59.911], [10.748, 59.911], [10.748, 59.909]]
    tri = [[10.7490, 59.9095], [10.7495, 59.9095], [10.7490, 59.9098], [10.7490, 59.9095]]
    sq = [[10.7505, 59.9102], [10.7510, 59.9102], [10.7510, 59.9105], [10.7505, 59.9105],
          [10.7505, 59.9102]]
    path.write_text(json.dumps({"type": "Feature", "properties": {"name": "two-islands"},
                                "geometry": {"type": "Polygon", "coordinates": [shore, tri, sq]}}))
    return path


def _wps(frame: LocalFrame, en) -> list[m.Waypoint]:
    lat, lon = frame.to_geodetic(np.asarray(en)[:, 0], np.asarray(en)[:, 1])
    return [m.Waypoint(float(a), float(b)) for a, b in zip(lat, lon)]


def make_mission(seed: int = 0, boat: str = "b1", n_fix: int = 200) -> list[tuple[str, m.Message]]:
    """Messages of a mission in time order: stage-1 zig-zag, samples, fish, ROIs, maps, metrics.

    Fixes every 1 s along a zig-zag; a water sample every 2 s, a fish event
    every 25 s, battery every 10 s; one RoiSet, two ProbabilityMaps, one
    Metrics and stage-1/stage-2 plans.
    """
    rng = np.random.default_rng(seed)
    lake = make_lake(LAKE, 0)
    fr = lake.frame
    k = lambda s: f"oboat/{boat}/{s}"  # noqa: E731
    legs = np.array([[-40, -20], [40, -20], [40, 0], [-40, 0], [-40, 20], [40, 20]], float)
    out: list[tuple[str, m.Message]] = []
    out.append((k("plan/stage1"), m.StagePlan(boat=boat, t=0.0, stage=1, route_id=1,
                                              waypoints=_wps(fr, legs), length_m=280.0, energy_wh=3.5)))
    # Driven track: along the legs, with noise.
    seg = np.linspace(0, 1, n_fix)
    path = np.array([np.interp(seg * (len(legs) - 1), np.arange(len(legs)), legs[:, i]) for i in (0, 1)]).T
    path = path + rng.normal(0, 0.5, path.shape)
    energy = 100.0
    for i, (e, n) in enumerate(path):
        t = float(i)
        lat, lon = fr.to_geodetic(e, n)
        hdg = float(np.degrees(np.arctan2(*(path[min(i + 1, n_fix - 1)] - path[max(i - 1, 0)]))) % 360)
        out.append((k("sensor/gps"), m.GpsFix(boat=boat, t=t, lat_deg=float(lat), lon_deg=float(lon))))
        out.append((k("state/nav"), m.NavState(boat=boat, t=t, lat_deg=float(lat), lon_deg=float(lon),
                                               heading_deg=hdg, speed_mps=1.0, mode="follow",
                                               cross_track_m=float(rng.normal(0, 0.5)))))
        out.append((k("sim/truth"), m.TruePose(boat=boat, t=t, lat_deg=float(lat), lon_deg=float(lon),
                                               heading_deg=hdg, speed_mps=1.0, energy_wh=energy,
                                               east_m=float(e), north_m=float(n))))
        if i % 2 == 1:
            out.append((k("sensor/water"), m.WaterSample(
                boat=boat, t=t + 0.5, ph=float(7.0 + 0.01 * e), temp_c=float(15 + 0.05 * n),
                do_mgl=float(8 + rng.normal(0, 0.2)),
                turbidity_ntu=None if i % 10 == 1 else float(5 + 0.1 * abs(e)))))
        if i % 25 == 12:
            out.append((k("sensor/sonar"), m.FishEvent(boat=boat, t=t + 0.3, depth_m=2.0, strength_db=-40.0)))
        if i % 10 == 0:
            energy -= 0.2
            out.append((k("sensor/battery"), m.Battery(boat=boat, t=t, voltage_v=12.0, energy_wh=energy,
                                                       capacity_wh=100.0)))
        out.append((k("sim/clock"), m.ClockTick(boat=boat, t=t, speedup=30.0)))
    t_end = float(n_fix)
    rois = []
    for rid, (e, n, r) in enumerate([(-20.0, -10.0, 8.0), (25.0, 10.0, 6.0)]):
        lat, lon = fr.to_geodetic(e, n)
        rois.append(m.Roi(roi_id=rid, lat_deg=float(lat), lon_deg=float(lon), radius_m=r, value=1.0, n_sites=5))
    out.append((k("plan/rois"), m.RoiSet(boat=boat, t=t_end, rois=rois, threshold=0.5, k=2)))
    out.append((k("plan/stage2"), m.StagePlan(
        boat=boat, t=t_end, stage=2, route_id=2, rois=rois, length_m=120.0, energy_wh=1.5,
        waypoints=_wps(fr, [[-28, -10], [-12, -10], [19, 10], [31, 10]]))))
    for roi, (e0, n0) in zip(rois, [(-28.0, -18.0), (19.0, 4.0)]):
        nx = ny = 6
        p = 1 / (1 + np.exp(-rng.normal(0, 2, nx * ny)))
        out.append((k("habitat/map"), m.ProbabilityMap(
            boat=boat, t=t_end + 1, roi_id=roi.roi_id, lat0_deg=fr.lat0_deg, lon0_deg=fr.lon0_deg,
            cell_m=2.0, nx=nx, ny=ny, east0_m=e0, north0_m=n0, p_fish=[float(x) for x in p],
            sd=[0.1] * (nx * ny))))
    out.append((k("habitat/metrics"), m.Metrics(boat=boat, t=t_end + 2, name="stage2",
                                                values={"accuracy": 0.8, "precision": 0.75, "auc": 0.85},
                                                confusion=[[10, 2], [3, 9]])))
    out.append((k("state/event"), m.Event(boat=boat, t=50.0, kind="thruster", text="thruster 2 failed")))
    out.sort(key=lambda km: km[1].t)
    return out


def write_store(path, seed: int = 0) -> list[tuple[str, m.Message]]:
    """Write :func:`make_mission` into a mission store; returns the messages."""
    msgs = make_mission(seed)
    st = MissionStore(path)
    st.set_mission("synthetic", seed, 0.0, "b1")
    for key, msg in msgs:
        st.insert(msg, key)
    st.close()
    return msgs
