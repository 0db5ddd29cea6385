"""Viz operator: the mission in Rerun (a headless ``.rrd`` by default, a live viewer on request).

Inputs (each with its key, dispatched by message type):
    sensor/gps (GpsFix), state/nav (NavState; its heading draws the boat's arrow),
    sim/truth (TruePose), sensor/battery (Battery), sensor/water
    (WaterSample), sensor/sonar and habitat/fish (FishEvent; depths and
    pings are ignored), plan/* (StagePlan, RoiSet), cmd/route (Route),
    habitat/map (ProbabilityMap), state/event (Event). Only the keys drawn
    are subscribed: thruster commands and telemetry, clock ticks and the
    rest would cost a decode each and be thrown away. The compass (5-10 Hz)
    is not either: the arrow is drawn once per ``pose_period_s``, and the
    NavState's heading is at most ``nav_period_s`` old.
Outputs: (none)
Parameters: VizParams
    ``save`` (``.rrd`` path, "" = none), ``live`` (also stream to a viewer),
    ``live_mode`` (``spawn`` a local viewer or ``serve`` gRPC for one to
    connect), ``grpc_port``, ``origin_lat_deg`` / ``origin_lon_deg`` (map
    origin; default the area's, else the first fix), ``track_max_points``,
    ``redraw_growth``, ``max_gap_s``, ``pose_period_s``.
The shoreline drawn is the mission's ``mission.area`` (a simulator lake or a
GeoJSON file, islands included); a mission that declares none gets no
shoreline, and the map's origin is the first fix.

Entity tree (east/north metres, timeline ``mission`` = mission time, s):
``area/shoreline`` (the outer shore, one strip, static), ``area/islands``
(one strip per island, static), ``boat/pose`` (heading arrow from the
position; a point until a heading is known),
``boat/track``, ``truth/pose``, ``truth/track``, ``plan/stage1``,
``plan/stage2``, ``plan/route``, ``samples/<param>`` (points coloured by
value), ``fish``, ``rois``, ``habitat/map/<roi>`` (cells coloured by fish
probability), ``events`` (text log) and scalars ``water/<param>``,
``battery/energy_wh``, ``nav/cross_track_m``.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Literal, Optional, Union

import msgspec
import numpy as np
import rerun as rr

from oboat import messages as m
from oboat.operator import Input, MissionContext, Operator
from operators.geodesy import LocalFrame
from operators.declared import area_of

from . import scene

SHORE_RGBA = (90, 140, 200, 255)
BOAT_RGBA = (230, 80, 30, 255)
TRUTH_RGBA = (40, 180, 90, 255)
STAGE_RGBA = {1: (60, 120, 220, 255), 2: (200, 60, 200, 255)}
FISH_RGBA = (250, 200, 0, 255)
ROI_RGBA = (220, 30, 30, 255)


@functools.lru_cache(maxsize=None)
def _colors(rgba: tuple[int, int, int, int]) -> np.ndarray:
    """``[rgba]`` as the (1, 4) uint8 array Rerun takes without a Python loop: the same
    colour component, at half the cost of an archetype from a list of tuples (the arrows
    drawn every second above all)."""
    a = np.array([rgba], dtype=np.uint8)
    a.setflags(write=False)
    return a


class VizParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the viz operator.

    Parameters
    ----------
    save : str
        Where the recording is written (``.rrd``); "" = not saved.
    live : bool
        Also stream to a viewer.
    live_mode : {"spawn", "serve"}
        ``spawn`` starts a local viewer and connects to it; ``serve`` opens
        a gRPC server (``grpc_port``) that a viewer connects to.
    grpc_port : int
    origin_lat_deg, origin_lon_deg : float, optional
        Map origin; default the area's origin, else the first position seen.
    track_max_points : int
        Longest track strip drawn (decimated beyond).
    redraw_growth : float
        A growing cloud/track is re-logged after growing by this fraction.
    max_gap_s : float
        A sample farther than this from a fix (mission s) is not placed.
    pose_period_s : float
        Mission seconds between drawings of the boat and true poses and of
        the cross-track and battery scalars (the tracks keep every fix):
        at every fix, drawing cost more than the rest of the viewer.
    """

    save: str = "out/mission.rrd"
    live: bool = False
    live_mode: Literal["spawn", "serve"] = "spawn"
    grpc_port: int = 9876
    origin_lat_deg: Optional[float] = None
    origin_lon_deg: Optional[float] = None
    track_max_points: int = 20000
    redraw_growth: float = 0.05
    max_gap_s: float = 10.0
    pose_period_s: float = 1.0

    def __post_init__(self):
        if not (self.save or self.live):
            raise ValueError("nothing to do: set save to a .rrd path or live: true")
        if (self.origin_lat_deg is None) != (self.origin_lon_deg is None):
            raise ValueError("give both origin_lat_deg and origin_lon_deg, or neither")
        if self.origin_lat_deg is not None and not (-90 < self.origin_lat_deg < 90
                                                    and -180 <= self.origin_lon_deg <= 180):
            raise ValueError(f"origin out of range: {self.origin_lat_deg}, {self.origin_lon_deg}")
        if not 0 < self.grpc_port < 65536:
            raise ValueError(f"grpc_port must be 1..65535, got {self.grpc_port}")
        if self.track_max_points < 2:
            raise ValueError("track_max_points must be >= 2")
        if not self.redraw_growth >= 0:
            raise ValueError("redraw_growth must be >= 0")
        if not self.max_gap_s > 0:
            raise ValueError("max_gap_s must be > 0 s")
        if not self.pose_period_s >= 0:
            raise ValueError("pose_period_s must be >= 0 s")


class Viz(Operator):
    Params = VizParams
    inputs = {
        "gps": Input("sensor/gps", m.GpsFix, with_key=True),
        "nav": Input("state/nav", m.NavState, with_key=True),
        "truth": Input("sim/truth", m.TruePose, with_key=True),
        "battery": Input("sensor/battery", m.Battery, with_key=True),
        "water": Input("sensor/water", m.WaterSample, with_key=True),
        "sonar": Input("sensor/sonar", Union[m.Depth, m.FishEvent, m.EchoPing], with_key=True),
        "fish": Input("habitat/fish", m.FishEvent, with_key=True),
        # Plans and maps are sent once: a viewer that starts late gets them from the caches.
        "plans": Input("plan/*", Union[m.StagePlan, m.RoiSet], with_key=True, history=True),
        "route": Input("cmd/route", m.Route, with_key=True, history=True),
        "map": Input("habitat/map", m.ProbabilityMap, with_key=True, history=True),
        "event": Input("state/event", m.Event, with_key=True),
    }
    outputs = {}

    @classmethod
    def check(cls, params: VizParams, mission: MissionContext) -> None:
        if mission.area is not None:  # drawn when declared; the viewer runs without one
            area_of(mission)

    def start(self):
        p = self.params
        self.rec = rr.RecordingStream("oboat", recording_id=f"oboat-{self.boat}-{self.seed}")
        sinks = []
        if p.save:
            Path(p.save).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(p.save))
        if p.live and p.live_mode == "spawn":
            rr.spawn(port=p.grpc_port, connect=False, recording=self.rec)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{p.grpc_port}/proxy"))
        elif p.live:
            server = rr.RelayServerSink(port=p.grpc_port)
            sinks.append(server)
            self.log.info("viz: viewers connect to %s", server.uri)
        self.rec.set_sinks(*sinks)
        self.frame: Optional[LocalFrame] = None
        self.area = area_of(self.mission) if self.mission.area is not None else None
        if self.area is not None:
            self.frame = self.area.frame
        if p.origin_lat_deg is not None:
            self.frame = LocalFrame(p.origin_lat_deg, p.origin_lon_deg)
        self.heading_deg: Optional[float] = None
        self.history = scene.PositionHistory(max_gap_s=p.max_gap_s)
        self.track = scene.PointCloud(p.redraw_growth)
        self.truth_track = scene.PointCloud(p.redraw_growth)
        self.fish = scene.PointCloud(p.redraw_growth)
        self.samples = {k: scene.PointCloud(p.redraw_growth) for k in scene.WATER_PARAMS}
        # Samples/fish that arrived before a fix covering their time.
        self.unplaced: list[m.Message] = []
        self.counts: dict[str, int] = {}
        self.unplaced_dropped = 0
        self._static_done = False
        self.t_last = 0.0
        self._drawn_t: dict[str, float] = {}  # entity -> mission time of its last throttled drawing
        self._draw_static()

    # ---------------------------------------------------------------- helpers
    def _ensure_frame(self, lat_deg: float, lon_deg: float) -> LocalFrame:
        if self.frame is None:
            self.frame = LocalFrame(lat_deg, lon_deg)
            self._draw_static()
        return self.frame

    def _draw_static(self):
        if self._static_done or self.frame is None:
            return
        self._static_done = True
        if self.area is not None:
            shore, *islands = scene.area_strips(self.frame, self.area.rings_deg())
            self.rec.log("area/shoreline", rr.LineStrips2D([shore], colors=_colors(SHORE_RGBA), radii=0.5),
                         static=True)
            if islands:
                self.rec.log("area/islands", rr.LineStrips2D(islands, colors=_colors(SHORE_RGBA),
                                                             radii=0.5), static=True)

    def _at(self, t: float):
        self.t_last = float(t)
        self.rec.set_time("mission", duration=self.t_last)

    def _due(self, path: str, t: float) -> bool:
        """Whether the throttled entity ``path`` is to be drawn at mission time ``t``."""
        last = self._drawn_t.get(path)
        if last is not None and 0.0 <= t - last < self.params.pose_period_s:
            return False
        self._drawn_t[path] = t
        return True

    def _strip(self, cloud: scene.PointCloud, path: str, rgba, radius: float):
        pts, _ = cloud.take()
        self.rec.log(path, rr.LineStrips2D([scene.decimate(pts, self.params.track_max_points)],
                                           colors=_colors(rgba), radii=radius))

    # -------------------------------------------------------------- dispatch
    def on_all(self, msg, key: str):
        handler = getattr(self, f"_on_{type(msg).__name__}", None)
        if handler is None:
            return
        if msg.boat != self.boat and self.boat != "*":
            return  # e.g. the simulator's truth of another boat on a shared key
        name = type(msg).__name__
        self.counts[name] = self.counts.get(name, 0) + 1
        self._at(msg.t)
        handler(msg)

    on_gps = on_nav = on_truth = on_battery = on_water = on_all
    on_sonar = on_fish = on_plans = on_route = on_map = on_event = on_all

    def _pose(self, path: str, t: float, lat: float, lon: float, heading_deg: Optional[float], rgba):
        e, n = self._ensure_frame(lat, lon).to_local(lat, lon)
        if not self._due(path, t):
            return e, n
        # One archetype per drawing (each log costs about as much as the rest of a
        # fix): the heading arrow starts at the position, a point until a heading is known.
        if heading_deg is None:
            self.rec.log(path, rr.Points2D([[e, n]], colors=_colors(rgba), radii=1.5))
        else:
            self.rec.log(path, rr.Arrows2D(vectors=[scene.heading_vector(heading_deg, 6.0)],
                                           origins=[[e, n]], colors=_colors(rgba), radii=0.5))
        return e, n

    def _on_GpsFix(self, msg: m.GpsFix):
        if msg.fix_quality == 0:
            return  # no fix: its position means nothing
        e, n = self._pose("boat/pose", msg.t, msg.lat_deg, msg.lon_deg, self.heading_deg, BOAT_RGBA)
        self.history.add(msg.t, e, n)
        self.track.add((e, n))
        if self.track.due():
            self._strip(self.track, "boat/track", BOAT_RGBA, 0.4)
        self._place_pending()

    def _on_NavState(self, msg: m.NavState):
        self.heading_deg = msg.heading_deg
        if self._due("nav/cross_track_m", msg.t):
            self.rec.log("nav/cross_track_m", rr.Scalars([msg.cross_track_m]))

    def _on_TruePose(self, msg: m.TruePose):
        e, n = self._pose("truth/pose", msg.t, msg.lat_deg, msg.lon_deg, msg.heading_deg, TRUTH_RGBA)
        self.truth_track.add((e, n))
        if self.truth_track.due():
            self._strip(self.truth_track, "truth/track", TRUTH_RGBA, 0.25)

    def _on_Battery(self, msg: m.Battery):
        if self._due("battery/energy_wh", msg.t):
            self.rec.log("battery/energy_wh", rr.Scalars([msg.energy_wh]))

    def _on_WaterSample(self, msg: m.WaterSample):
        for param in scene.WATER_PARAMS:
            v = scene.water_value(msg, param)
            if np.isfinite(v):
                self.rec.log(f"water/{param}", rr.Scalars([v]))
        self._place(msg)

    def _on_FishEvent(self, msg: m.FishEvent):
        self._place(msg)

    def _place(self, msg, final: bool = False) -> None:
        pos = self.history.at(msg.t)
        last = self.history.last_t
        if pos is None and final:
            pos = self.history.hold_last(msg.t)  # no later fix will come
        elif pos is None and (last is None or last < msg.t):
            # The fix after it may still come: keep it a little while.
            self.unplaced.append(msg)
            if len(self.unplaced) > 1000:
                self.unplaced.pop(0)
                self.unplaced_dropped += 1
            return
        if pos is None:
            self.unplaced_dropped += 1
            return
        if isinstance(msg, m.FishEvent):
            self.fish.add(pos)
            if self.fish.due():
                pts, _ = self.fish.take()
                self.rec.log("fish", rr.Points2D(pts, colors=_colors(FISH_RGBA), radii=1.2))
            return
        for param, cloud in self.samples.items():
            v = scene.water_value(msg, param)
            if np.isfinite(v):
                cloud.add(pos, v)
                if cloud.due():
                    self._draw_samples(param)

    def _draw_samples(self, param: str):
        pts, vals = self.samples[param].take()
        self.rec.log(f"samples/{param}", rr.Points2D(pts, colors=scene.colors_for(vals), radii=1.0))

    def _place_pending(self):
        if not self.unplaced:
            return
        last = self.history.last_t
        waiting = []
        for msg in self.unplaced:
            if msg.t > last:
                waiting.append(msg)
            else:
                self._at(msg.t)
                self._place(msg)
        self.unplaced = waiting

    def _on_StagePlan(self, msg: m.StagePlan):
        if not msg.waypoints:
            return
        frame = self._ensure_frame(msg.waypoints[0].lat_deg, msg.waypoints[0].lon_deg)
        pts = scene.route_points(frame, msg.waypoints)
        rgba = STAGE_RGBA.get(msg.stage, (120, 120, 120, 255))
        self.rec.log(f"plan/stage{msg.stage}", rr.LineStrips2D([pts], colors=_colors(rgba), radii=0.3))
        if msg.rois:
            self._draw_rois(msg.rois)

    def _on_Route(self, msg: m.Route):
        if not msg.waypoints:
            return
        frame = self._ensure_frame(msg.waypoints[0].lat_deg, msg.waypoints[0].lon_deg)
        pts = scene.route_points(frame, msg.waypoints)
        self.rec.log("plan/route", rr.LineStrips2D([pts], colors=_colors((150, 150, 150, 255)), radii=0.15))

    def _on_RoiSet(self, msg: m.RoiSet):
        self._draw_rois(msg.rois)

    def _draw_rois(self, rois):
        if not rois:
            self.rec.log("rois", rr.Clear(recursive=False))
            return
        frame = self._ensure_frame(rois[0].lat_deg, rois[0].lon_deg)
        strips, labels = scene.roi_strips(frame, rois)
        self.rec.log("rois", rr.LineStrips2D(strips, colors=_colors(ROI_RGBA), radii=0.4, labels=labels))

    def _on_ProbabilityMap(self, msg: m.ProbabilityMap):
        frame = self._ensure_frame(msg.lat0_deg, msg.lon0_deg)
        try:
            pts, p = scene.probability_map_points(msg, frame)
        except ValueError as exc:
            self.dropped[f"map {msg.roi_id}"] = self.dropped.get(f"map {msg.roi_id}", 0) + 1
            self.log.warning("viz: %s", exc)
            return
        self.rec.log(f"habitat/map/{msg.roi_id}",
                     rr.Points2D(pts, colors=scene.colors_for(p, 0.0, 1.0, "magma"), radii=msg.cell_m / 2))

    def _on_Event(self, msg: m.Event):
        self.rec.log("events", rr.TextLog(f"[{msg.kind}] {msg.text}", level="INFO"))

    # ------------------------------------------------------------------ stop
    def stop(self):
        # The last, not yet re-drawn, growth of every cloud (this may be another thread: set its time).
        self._at(self.t_last)
        for msg in self.unplaced:
            self._place(msg, final=True)
        self.unplaced = []
        if len(self.track):
            self._strip(self.track, "boat/track", BOAT_RGBA, 0.4)
        if len(self.truth_track):
            self._strip(self.truth_track, "truth/track", TRUTH_RGBA, 0.25)
        if len(self.fish):
            pts, _ = self.fish.take()
            self.rec.log("fish", rr.Points2D(pts, colors=_colors(FISH_RGBA), radii=1.2))
        for param, cloud in self.samples.items():
            if len(cloud):
                self._draw_samples(param)
        self.rec.flush()
        self.rec.disconnect()
        self.log.info("viz: %s; by type: %s; %d samples could not be placed", self.params.save or "live",
                      ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())) or "nothing",
                      self.unplaced_dropped)


OPERATOR = Viz
