"""How well a simulated mission did, judged against the simulator's hidden truth.

:func:`evaluate_mission` reads a mission's shore store and the
:class:`~operators.sim.world.World` that made it (same lake and seed) and
returns a :class:`MissionResult`: distance and energy from the true pose,
water samples and fish-positive ones (a sample within the habitat label
tolerance of a FishEvent), the habitat map's error against the truth at the
mission's own samples, over the whole lake grid and inside the true hotspots
(p > 0.5), and the regions of interest found, visited and dropped. Used by
``bench/mission.py`` and ``oboat sweep``. :func:`model_rmse` judges any one
habitat model message the same way, and inside given ROI circles as well
(:func:`grid_rmse`: the lake cells within the circles the planner chose);
``bench/refined_map.py`` compares the stage-1 model with the refined one so.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Optional, Union

import msgspec
import numpy as np

from operators.habitat.features import SQUARED, features_matrix, sample_columns
from operators.habitat.labels import label_samples
from operators.habitat.model import HabitatClassifier
from operators.recorder.store import MissionStore

from .world import World

#: The habitat operator's default label tolerance, s.
LABEL_TOLERANCE_S = 5.0
#: Where the truth counts as a hotspot.
HOTSPOT_P = 0.5
#: The keys (recorder patterns, relative to ``oboat/<boat>/``) of every message
#: :func:`evaluate_mission` reads: TruePose, WaterSample, FishEvent (from the
#: habitat operator's detector, or from an NMEA sounder on ``sensor/sonar``),
#: HabitatModel, RoiSet, StagePlan, MissionStatus. A store that keeps these is
#: enough to judge.
EVALUATED_KEYS = ("sim/truth", "sensor/water", "sensor/sonar", "habitat/**", "plan/**",
                  "state/mission")
#: The message types :func:`evaluate_mission` reads (a recorder's ``types``): on
#: those keys the rest (a Ping2's echo profiles and depths on ``sensor/sonar``,
#: the habitat's maps) is most of the rows and bytes and judges nothing.
EVALUATED_TYPES = ("ClockTick", "TruePose", "WaterSample", "FishEvent", "HabitatModel",
                   "RoiSet", "StagePlan", "MissionStatus")


#: What a mission is made of, for judging two runs the same (issue #17): every
#: stored message on these keys (wall-clock fields there are none).
MISSION_KEYS = ("sensor/", "cmd/", "state/", "plan/", "habitat/")


def mission_content(db: Union[str, Path]) -> list[tuple[str, str, bytes]]:
    """(key, type, payload) of every message of the store ``db`` on :data:`MISSION_KEYS`,
    in store order: two runs are the same mission when these lists are equal."""
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as c:
        rows = c.execute("SELECT key, type, payload FROM messages ORDER BY id").fetchall()
    return [r for r in rows if any(f"/{k}" in r[0] for k in MISSION_KEYS)]


class MissionResult(msgspec.Struct, frozen=True):
    """The figures of one mission (NaN where a figure cannot be had)."""

    mission_s: float
    distance_km: float
    energy_wh: float
    n_samples: int
    n_fish_positive: int
    n_model_samples: int
    rmse_samples: float
    rmse_lake: float
    rmse_hotspots: float
    rois_found: int
    rois_visited: int
    rois_dropped: int
    model_note: str

    @property
    def fish_per_km(self) -> float:
        return self.n_fish_positive / self.distance_km if self.distance_km > 0 else float("nan")


def evaluate_mission(db: Union[str, Path], world: World) -> MissionResult:
    """The figures of the mission stored in ``db`` (a shore store), against ``world``'s truth."""
    store = MissionStore(db, readonly=True)
    try:
        ticks = store.messages("ClockTick")
        truth = store.messages("TruePose")
        samples = store.messages("WaterSample")
        fish = store.messages("FishEvent")
        model_msg = store.last("HabitatModel")
        roi_sets = store.messages("RoiSet")
        plans = [p for p in store.messages("StagePlan") if p.stage == 2]
        status = store.messages("MissionStatus")
    finally:
        store.close()
    frame = world.frame
    # The recorder keeps no clock ticks; the simulator's true pose runs to the end.
    mission_s = max([m.t for m in ticks] + [p.t for p in truth], default=0.0)
    tt = np.array([p.t for p in truth])
    order = np.argsort(tt, kind="stable")
    tt = tt[order]
    lat = np.array([p.lat_deg for p in truth])[order]
    lon = np.array([p.lon_deg for p in truth])[order]
    e, n = frame.to_local(lat, lon)
    distance_km = float(np.sum(np.hypot(np.diff(e), np.diff(n)))) / 1000.0
    energy_wh = float(truth[order[0]].energy_wh - truth[order[-1]].energy_wh) if truth else 0.0

    ts = np.array([s.t for s in samples])
    labels = label_samples(ts, np.array([f.t for f in fish]), LABEL_TOLERANCE_S)

    rmse_s = rmse_l = rmse_h = float("nan")
    n_model = 0
    note = "no model"
    if model_msg is not None and len(samples) and len(truth) >= 2:
        model = HabitatClassifier.from_message(model_msg)
        # A feature from WaterSample.extra that no sample has is missing (NaN) everywhere.
        cols = sample_columns(samples)
        for name in model_msg.feature_names:
            cols.setdefault(name.removesuffix(SQUARED), np.full(len(samples), np.nan))
        X = features_matrix(cols, model_msg.feature_names)
        # Where the boat truly was at each sample (true pose, interpolated).
        se, sn = frame.to_local(np.interp(ts, tt, lat), np.interp(ts, tt, lon))
        ok = np.all(np.isfinite(X), axis=1) & (ts >= tt[0]) & (ts <= tt[-1])
        p_true = truth_p(world, se[ok], sn[ok])
        p_model = model.p_fish(X[ok])
        n_model = int(ok.sum())
        rmse_s = float(np.sqrt(np.mean((p_model - p_true) ** 2))) if n_model else float("nan")
        rmse_l, rmse_h = lake_rmse(world, model, model_msg.feature_names)
        note = f"v{model_msg.version}: {model_msg.trained_on}"
    visited = max((len(st.rois_done) for st in status), default=0)
    dropped = {int(r) for p in plans for r in p.dropped_rois}
    return MissionResult(mission_s, distance_km, energy_wh, len(samples), int(labels.sum()),
                         n_model, rmse_s, rmse_l, rmse_h,
                         len(roi_sets[-1].rois) if roi_sets else 0, visited, len(dropped), note)


def truth_p(world: World, east_m, north_m) -> np.ndarray:
    """The hidden fish probability at points: the truth of the water at t = 0, where the
    simulator places the fish (``make_truth`` / ``FishSchools`` use the t = 0 fields)."""
    return world.truth.probability(world.fields.sample(east_m, north_m, 0.0))


def lake_p(world: World, model: HabitatClassifier, feature_names) -> Optional[np.ndarray]:
    """The model's p_fish on the truth's lake cells (``truth_grid`` where ``water``, in
    that order), fed the noise-free t = 0 water there; None for a model with a feature
    the simulator does not make (a variable of WaterSample.extra)."""
    g = world.truth_grid
    w = g["water"]
    vals = world.fields.sample(g["east_m"][w], g["north_m"][w], 0.0)
    if any(n.removesuffix(SQUARED) not in vals for n in feature_names):
        return None
    return model.p_fish(features_matrix(vals, list(feature_names)))


def in_circles(east_m, north_m, centres_en, radii_m) -> np.ndarray:
    """Which points lie in (or on the edge of) any of the circles.

    Parameters
    ----------
    east_m, north_m : arrays (n,), the points, m.
    centres_en : array (k, 2), the circles' centres (east, north), m.
    radii_m : array (k,), their radii, m.

    Returns
    -------
    inside : bool array (n,); all False when there is no circle.
    """
    e = np.asarray(east_m, float)
    n = np.asarray(north_m, float)
    c = np.asarray(centres_en, float).reshape(-1, 2)
    r = np.asarray(radii_m, float).reshape(-1)
    if c.shape[0] != r.size:
        raise ValueError(f"{c.shape[0]} centres but {r.size} radii")
    inside = np.zeros(e.shape, bool)
    for (ce, cn), rad in zip(c, r):
        inside |= np.hypot(e - ce, n - cn) <= rad
    return inside


def roi_circles(world: World, rois) -> tuple[np.ndarray, np.ndarray]:
    """The ROIs (``Roi`` messages, degrees) as circles in the world's frame:
    centres (k, 2) east/north, m, and radii (k,), m."""
    rois = list(rois)
    lat = np.array([r.lat_deg for r in rois], float)
    lon = np.array([r.lon_deg for r in rois], float)
    e, n = world.frame.to_local(lat, lon) if rois else (np.zeros(0), np.zeros(0))
    return (np.column_stack([np.asarray(e, float), np.asarray(n, float)]),
            np.array([r.radius_m for r in rois], float))


def grid_rmse(world: World, p_fish, rois=()) -> tuple[float, float, float]:
    """RMSE of a map against the truth over the lake cells, in the true hotspots
    (truth p > HOTSPOT_P) and inside the ROIs (the lake cells within any of the
    ``rois`` circles: ``Roi`` messages, those the planner chose).

    ``p_fish`` is the map on the lake cells, in :func:`lake_p`'s order. A region
    without cells (no hotspot, no ROI, ROIs off the lake) gives NaN.
    """
    return _by_region(world, p_fish, rois, lambda err: float(np.sqrt(np.mean(err ** 2))))


def grid_bias(world: World, p_fish, rois=()) -> tuple[float, float, float]:
    """Mean signed error (map minus truth) over the regions of :func:`grid_rmse`:
    > 0 where the map says more fish than the truth."""
    return _by_region(world, p_fish, rois, lambda err: float(np.mean(err)))


def _by_region(world: World, p_fish, rois, stat) -> tuple[float, float, float]:
    g = world.truth_grid
    w = g["water"]
    p = np.asarray(p_fish, float)
    if p.shape != (int(w.sum()),):
        raise ValueError(f"p_fish has shape {p.shape}, the lake has {int(w.sum())} cells")
    err = p - g["p"][w]
    hot = g["p"][w] > HOTSPOT_P
    centres, radii = roi_circles(world, rois)
    roi = in_circles(g["east_m"][w], g["north_m"][w], centres, radii)
    return tuple(stat(err[sel]) if sel.any() else float("nan")
                 for sel in (np.ones(err.shape, bool), hot, roi))


def lake_rmse(world: World, model: HabitatClassifier, feature_names) -> tuple[float, float]:
    """RMSE of the model over the truth's lake grid and over its hotspot cells
    (truth p > HOTSPOT_P), fed the noise-free t = 0 water there; NaN for a model
    with a feature the simulator does not make (a variable of WaterSample.extra)."""
    p = lake_p(world, model, feature_names)
    if p is None:
        return float("nan"), float("nan")
    return grid_rmse(world, p)[:2]


def roi_rmse(world: World, model: HabitatClassifier, feature_names, rois) -> float:
    """RMSE of the model against the truth on the lake cells inside the ``rois``
    circles (``Roi`` messages); NaN without such cells or for a model with a feature
    the simulator does not make."""
    p = lake_p(world, model, feature_names)
    return float("nan") if p is None else grid_rmse(world, p, rois)[2]


def model_rmse(world: World, model_msg, rois=()) -> tuple[float, float, float]:
    """:func:`grid_rmse` of a ``HabitatModel`` message: over the lake, in the
    hotspots, inside the ``rois`` (NaN without ROIs)."""
    p = lake_p(world, HabitatClassifier.from_message(model_msg), model_msg.feature_names)
    return (float("nan"),) * 3 if p is None else grid_rmse(world, p, rois)
