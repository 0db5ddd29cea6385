"""The habitat operator's logic, without the runtime: buffers, stages, outputs.

:class:`HabitatMission` takes the messages the operator receives and returns
the messages to publish as ``(output, message)`` pairs. It keeps raw
samples only (fixes, water samples, fish events, sounder temperatures) and
derives positions and labels when a model is fitted, so a water sample that
arrives before the GPS fix after it still gets an interpolated position.

Stages (from ``MissionStatus``):

- a water sample belongs to the stage in force when it arrived;
- ``stage == 1, state == "survey_done"``: fit on stage-1 samples, publish the
  model (version 1), the stage-1 site predictions and grouped/random CV;
- ``stage >= 3`` once a RoiSet is known (either order): score the stage-1
  model on stage-2 samples inside the ROIs ("heldout_rois"), refit on all
  samples (version + 1; weighted against stage 2's preferential sampling
  when ``refit_weights`` says so), publish it, one ProbabilityMap per ROI
  and the refined model's grouped CV ("final").

Clocks: a fish event from the sonar is on the sonar clock (``offset_s`` is
sonar minus reference); a ``source == "manual"`` event is on the reference
clock. ``clock_offset_s = "estimate"`` estimates the offset by
cross-correlating the sounder's water temperature (Depth.water_temp_c)
with the probe's (WaterSample.temp_c); with too little data or a weak
correlation it falls back to 0 and says so in the log and in the metrics
(``clock_offset_s``, ``clock_offset_r``).
"""

from __future__ import annotations

import logging
import math
import typing
from collections import Counter
from typing import TYPE_CHECKING, Any, Callable, Literal, Optional, Union

import msgspec
import numpy as np

from oboat.messages import (Depth, EchoPing, FishEvent, GpsFix, HabitatModel, Metrics,
                            MissionStatus, ProbabilityMap, RoiSet, SitePredictions,
                            WaterSample)
from operators.geodesy import LocalFrame

from .detect import DetectParams, FishDetector
from .features import DEFAULT_FEATURES, SAMPLE_FIELDS
from .labels import Track, estimate_offset_signals, label_samples

# .model, .surface and .validate bring scikit-learn, and pandas through it.
# They are imported in the methods that fit: the boat's standby process
# imports this module but builds no instance until it takes over, and an
# instance needs them only at its first fit.
if TYPE_CHECKING:
    from .model import HabitatClassifier

#: The WaterSample fields buffered (the model may use any of them).
WATER_FIELDS = SAMPLE_FIELDS
#: Corrections of the refined fit for preferential sampling (HabitatParams.refit_weights).
RefitWeights = Literal["none", "density", "sqrt_density", "capped_density", "decluster",
                       "stage2_capped_density"]
REFIT_WEIGHTS = typing.get_args(RefitWeights)
#: Event clock column values.
SONAR_CLOCK, REFERENCE_CLOCK = 0.0, 1.0


def known_features() -> list[str]:
    """The names a feature may take: the WaterSample fields, then the variables Oboat
    knows (``operators.survey.units.VARIABLES``), which travel in ``WaterSample.extra``."""
    from operators.survey.units import VARIABLES

    return list(WATER_FIELDS) + [v for v in VARIABLES if v not in WATER_FIELDS]


def unknown_features(features) -> list[str]:
    """The names of ``features`` that are neither a WaterSample field nor a known variable."""
    known = set(known_features())
    return [f for f in features if f not in known]


class HabitatParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the habitat operator (seconds, metres)."""

    #: The model's features: WaterSample fields or variables of WaterSample.extra
    #: (salinity_psu, chlorophyll_ugl, ...: known_features()). A sample without
    #: one of them is left out of the fits and counted (dropped["missing_<name>"]).
    features: tuple[str, ...] = DEFAULT_FEATURES
    c: float = 1.0
    class_weight: Literal["balanced", "none"] = "balanced"
    label_tolerance_s: float = 5.0
    label_tolerance_m: Optional[float] = None
    clock_offset_s: Union[float, Literal["estimate"]] = 0.0
    offset_max_s: float = 30.0
    grid_cell_m: float = 5.0
    map_margin_m: float = 0.0
    n_draws: int = 64
    map_max_points: int = 300
    detect_from_pings: bool = False
    detect: DetectParams = msgspec.field(default_factory=DetectParams)
    cv_folds: int = 5
    #: Spatial block of grouped CV, m; "auto": from the stage-1 survey's extent and
    #: the features' correlation range (validate.block_size_m), logged and in the metrics.
    block_m: Union[float, Literal["auto"]] = 50.0
    min_train: int = 20
    save_every: int = 50
    marks_csv: str = ""
    marks_time_shift_s: float = 0.0
    #: "prior" makes p_fish a probability at the observed prevalence (see
    #: operators/habitat/model.py); "none" keeps the balanced fit's scale,
    #: on which the default mission's planner threshold (0.5) was tuned.
    calibration: Literal["prior", "none"] = "none"
    #: Correction of the refined (all-stages) fit for stage 2's preferential
    #: sampling: "stage2_capped_density" (the default: the stage-1 samples weigh 1,
    #: each density_cell_m square's later-stage samples together at most the
    #: survey's density), "decluster" (each square keeps its first samples up to
    #: that density, the rest weigh 0), "capped_density" (every square down-weighted
    #: to it), "density" (each square weighs the same), "sqrt_density" (their
    #: square root) or "none". bench/refined_map.py measured them on simulated
    #: missions against the issue's target (docs/habitat.md).
    refit_weights: RefitWeights = "stage2_capped_density"
    density_cell_m: float = 20.0

    def __post_init__(self):
        if not self.features:
            raise ValueError("features must name at least one water variable")
        if len(set(self.features)) != len(self.features):
            raise ValueError(f"features repeat a name: {list(self.features)}")
        if not self.c > 0:
            raise ValueError(f"c must be > 0, got {self.c}")
        if not self.label_tolerance_s >= 0:
            raise ValueError(f"label_tolerance_s must be >= 0, got {self.label_tolerance_s}")
        if self.label_tolerance_m is not None and not self.label_tolerance_m >= 0:
            raise ValueError(f"label_tolerance_m must be >= 0, got {self.label_tolerance_m}")
        if isinstance(self.clock_offset_s, float) and not math.isfinite(self.clock_offset_s):
            raise ValueError("clock_offset_s must be finite or 'estimate'")
        if self.block_m != "auto" and not self.block_m > 0:
            raise ValueError(f"block_m must be > 0 or 'auto', got {self.block_m}")
        for name in ("offset_max_s", "grid_cell_m", "density_cell_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.map_margin_m < 0:
            raise ValueError(f"map_margin_m must be >= 0, got {self.map_margin_m}")
        if self.cv_folds < 2:
            raise ValueError(f"cv_folds must be >= 2, got {self.cv_folds}")
        if self.min_train < 2 or self.save_every < 1 or self.n_draws < 0:
            raise ValueError("min_train >= 2, save_every >= 1 and n_draws >= 0 required")
        if self.map_max_points < 3:
            raise ValueError(f"map_max_points must be >= 3, got {self.map_max_points}")


class State(msgspec.Struct, frozen=True):
    """Everything a standby needs to take over: raw buffers (float64 bytes) and models.

    ``gps`` rows: t, lat, lon; ``water``: t, stage, then ``water_columns``
    (WATER_FIELDS and the extra features, NaN = none; empty: WATER_FIELDS, as
    snapshots made before extra features were buffered);
    ``events``: t, depth, strength, clock (0 sonar, 1 reference);
    ``sonar_temp``: t, temp_c (sonar clock).
    """

    features: list[str]
    stage: int = 0
    gps: bytes = b""
    water: bytes = b""
    events: bytes = b""
    sonar_temp: bytes = b""
    rois: Optional[RoiSet] = None
    model1: Optional[HabitatModel] = None
    model: Optional[HabitatModel] = None
    stage1_done: bool = False
    final_done: bool = False
    dropped: dict[str, int] = {}
    events_loaded: bool = False
    water_columns: list[str] = []


_WIDTH = {"gps": 3, "events": 4, "sonar_temp": 2}


def _pack(rows: list, width: int) -> bytes:
    return np.asarray(rows, dtype="<f8").reshape(-1, width).tobytes()


def _unpack(data: bytes, width: int) -> list:
    a = np.frombuffer(data, dtype="<f8")
    if a.size % width:
        raise ValueError(f"snapshot buffer of {a.size} values is not a multiple of {width}")
    return [tuple(r) for r in a.reshape(-1, width).tolist()]


def _f(v) -> float:
    return float("nan") if v is None else float(v)


def _identity(row: tuple) -> tuple:
    """A buffered row as a dict key: NaN (a value not measured) equal to NaN."""
    return tuple(None if v != v else v for v in row)


def _water_identity(row: tuple) -> tuple:
    # (t, stage, values...): the stage is this instance's tag, not part of the sample.
    return _identity(row[:1] + row[2:])


def merge_rows(mine: list, theirs: list, identity: Callable[[tuple], tuple] = _identity) -> list:
    """Multiset union of two instances' buffered rows, in time order.

    A row is identified by its content (``identity``), not its time: four
    samples a second that share one timestamp stay four. Each distinct row
    is kept as many times as the instance that holds it more often has it,
    so merging a state twice, or an instance's own, adds nothing, and a row
    both heard is kept once. (Two identical samples that only one side each
    heard are indistinguishable from one both heard: kept once.) The sort
    is stable, this instance's rows first among equal times.
    """
    have = Counter(identity(r) for r in mine)
    seen: Counter = Counter()
    extra = []
    for r in theirs:
        k = identity(r)
        seen[k] += 1
        if seen[k] > have[k]:
            extra.append(r)
    return sorted(list(mine) + extra, key=lambda r: r[0])


class HabitatMission:
    """Pure habitat logic.

    Parameters
    ----------
    params : HabitatParams
    boat : str
    seed : int
        For CV shuffling and Monte Carlo draws.
    log : logging.Logger, optional
    """

    def __init__(self, params: HabitatParams, boat: str, seed: int = 0,
                 log: Optional[logging.Logger] = None):
        bad = unknown_features(params.features)
        if bad:
            raise ValueError(f"unknown feature(s) {bad}: a feature is a WaterSample field or "
                             f"a variable of its extra, one of {known_features()}")
        self.params = params
        #: Buffered water columns: every WaterSample field, then the extra features.
        self.water_columns = list(WATER_FIELDS) + [f for f in params.features
                                                   if f not in WATER_FIELDS]
        self.boat = boat
        self.seed = seed
        self.log = log or logging.getLogger("oboat.habitat")
        self.stage = 0
        self.gps: list[tuple] = []
        self.water: list[tuple] = []
        self.events: list[tuple] = []
        self.sonar_temp: list[tuple] = []
        self.rois: Optional[RoiSet] = None
        self.model1: Optional[HabitatModel] = None
        self.model: Optional[HabitatModel] = None
        self.stage1_done = False
        self.final_done = False
        #: Manual marks from ``marks_csv`` are in ``events`` (not loaded twice).
        self.events_loaded = False
        #: Inputs dropped or not usable, by reason.
        self.dropped: dict[str, int] = {}
        self.detector = FishDetector(params.detect)
        #: The offset used in the last labelling and its correlation (NaN if given).
        self.offset_s = 0.0
        self.offset_r = float("nan")
        #: The grouped-CV block in use, m (None until the first fit chooses it).
        self.block_m: Optional[float] = None

    # ------------------------------------------------------------------ inputs
    def _drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def add_fix(self, msg: GpsFix) -> None:
        """Buffer a fix; fixes without a position or with bad numbers are dropped."""
        if msg.fix_quality <= 0 or msg.mode == 1:
            return self._drop("gps_no_fix")
        if not (math.isfinite(msg.t) and -90 < msg.lat_deg < 90 and -180 <= msg.lon_deg <= 180):
            return self._drop("gps_bad")
        self.gps.append((msg.t, msg.lat_deg, msg.lon_deg))

    def add_water(self, msg: WaterSample) -> None:
        """Buffer a water sample, tagged with the current stage."""
        if not math.isfinite(msg.t):
            return self._drop("water_bad_time")
        vals = tuple(_f(getattr(msg, f)) for f in WATER_FIELDS) \
            + tuple(_f(msg.extra.get(f)) for f in self.water_columns[len(WATER_FIELDS):])
        if all(math.isnan(v) for v in vals):
            return self._drop("water_empty")
        self.water.append((msg.t, float(self.stage)) + vals)

    def add_sonar(self, msg: Union[Depth, FishEvent, EchoPing]) -> list[FishEvent]:
        """Buffer a sonar message; returns fish events detected from a ping."""
        if not math.isfinite(msg.t):
            self._drop("sonar_bad_time")
            return []
        if isinstance(msg, FishEvent):
            clock = REFERENCE_CLOCK if msg.source == "manual" else SONAR_CLOCK
            self.events.append((msg.t, _f(msg.depth_m), _f(msg.strength_db), clock))
            return []
        if isinstance(msg, Depth):
            if msg.water_temp_c is not None and math.isfinite(msg.water_temp_c):
                self.sonar_temp.append((msg.t, float(msg.water_temp_c)))
            return []
        if isinstance(msg, EchoPing):
            if not self.params.detect_from_pings:
                return []
            before = self.detector.rejected
            found = self.detector.process(msg.t, msg.amplitude_db, msg.bin_m)
            if self.detector.rejected > before:
                self._drop("ping_bad")
            out = []
            for d in found:
                self.events.append((d.t_s, d.depth_m, d.strength_db, SONAR_CLOCK))
                out.append(FishEvent(boat=self.boat, t=d.t_s, depth_m=d.depth_m,
                                     strength_db=d.strength_db, source="echogram"))
            return out
        self._drop("sonar_unknown")
        return []

    def set_rois(self, msg: RoiSet, now_s: float) -> list[tuple[str, Any]]:
        """Remember the ROIs; runs the final evaluation if the mission is past stage 2."""
        if self.rois is not None and msg.t < self.rois.t:
            return []  # an older set (another planner's cache) than the one in hand
        self.rois = msg
        if self.stage >= 3 and not self.final_done:
            return self._final(now_s)
        return []

    def on_status(self, msg: MissionStatus, now_s: float) -> list[tuple[str, Any]]:
        """Follow the mission's stage; fit and publish at stage ends.

        Stages only advance, so a status of an earlier stage (from a cache,
        arriving late) is ignored.
        """
        if msg.stage < self.stage:
            return []
        self.stage = int(msg.stage)
        out: list[tuple[str, Any]] = []
        if msg.stage == 1 and msg.state == "survey_done" and not self.stage1_done:
            out += self._stage1(now_s)
        if msg.stage >= 3 and self.rois is not None and not self.final_done:
            out += self._final(now_s)
        return out

    # ---------------------------------------------------------------- datasets
    def frame(self) -> Optional[LocalFrame]:
        """The local frame at the first fix (None before any fix)."""
        if not self.gps:
            return None
        return LocalFrame(self.gps[0][1], self.gps[0][2])

    def dataset(self) -> dict[str, np.ndarray]:
        """Every water sample with position, label, stage and features.

        Keys: ``t, stage, east, north, lat, lon, label, X`` (X is (n, f) of
        ``params.features``); rows without a position are left out (counted).
        """
        frame = self.frame()
        W = np.asarray(self.water, float).reshape(-1, 2 + len(self.water_columns))
        if frame is None or W.shape[0] == 0:
            empty = np.zeros(0)
            return dict(t=empty, stage=empty, east=empty, north=empty, lat=empty, lon=empty,
                        label=np.zeros(0, np.int8), X=np.zeros((0, len(self.params.features))))
        G = np.asarray(self.gps, float)
        ge, gn = frame.to_local(G[:, 1], G[:, 2])
        track = Track(G[:, 0], ge, gn)
        t = W[:, 0]
        e, n = track.position_at(t)
        ok = np.isfinite(e)
        if (~ok).sum():
            self.dropped["water_no_position"] = int((~ok).sum())
        W, t, e, n = W[ok], t[ok], e[ok], n[ok]
        lat, lon = frame.to_geodetic(e, n)
        label = self._labels(t, W, track)
        cols = [2 + self.water_columns.index(f) for f in self.params.features]
        return dict(t=t, stage=W[:, 1], east=e, north=n, lat=lat, lon=lon, label=label,
                    X=W[:, cols])

    def _labels(self, t, W, track: Track) -> np.ndarray:
        E = np.asarray(self.events, float).reshape(-1, _WIDTH["events"])
        self.offset_s, self.offset_r = self._offset(W)
        # Reference-clock events are moved onto the sonar clock so one offset applies.
        ev_t = np.where(E[:, 3] == REFERENCE_CLOCK, E[:, 0] + self.offset_s, E[:, 0])
        return label_samples(t, ev_t, self.params.label_tolerance_s, offset_s=self.offset_s,
                             track=track, tolerance_m=self.params.label_tolerance_m)

    def _offset(self, W) -> tuple[float, float]:
        if self.params.clock_offset_s != "estimate":
            return float(self.params.clock_offset_s), float("nan")
        temp = W[:, 2 + WATER_FIELDS.index("temp_c")]
        ok = np.isfinite(temp)
        S = np.asarray(self.sonar_temp, float).reshape(-1, 2)
        if ok.sum() < 10 or S.shape[0] < 10:
            self.log.warning("clock offset: too few temperature pairs (%d probe, %d sonar); "
                             "using 0 s", int(ok.sum()), S.shape[0])
            return 0.0, float("nan")
        try:
            off, r = estimate_offset_signals(W[ok, 0], temp[ok], S[:, 0], S[:, 1],
                                             max_offset_s=self.params.offset_max_s,
                                             step_s=0.1)
        except ValueError as exc:
            self.log.warning("clock offset: %s; using 0 s", exc)
            return 0.0, float("nan")
        if r < 0.5:
            self.log.warning("clock offset: weak correlation %.2f; using 0 s", r)
            return 0.0, r
        self.log.info("clock offset: sonar - reference = %.2f s (r = %.3f)", off, r)
        return off, r

    def _complete(self, ds, sel) -> np.ndarray:
        """``sel`` without the samples that lack a feature; those are counted by feature
        (``dropped["missing_<name>"]``, the count of the last fit) and logged."""
        lack = np.isnan(ds["X"]) & sel[:, None]
        for j, name in enumerate(self.params.features):
            n = int(lack[:, j].sum())
            if n:
                self.dropped[f"missing_{name}"] = n
        n_out = int(lack.any(axis=1).sum())
        if n_out:
            self.log.warning("%d of %d samples lack a feature and are left out of the fit (%s)",
                             n_out, int(sel.sum()), ", ".join(
                                 f"{name}: {int(lack[:, j].sum())}"
                                 for j, name in enumerate(self.params.features)
                                 if lack[:, j].any()))
        return sel & ~lack.any(axis=1)

    def _fit(self, X, y, what: str, sample_weight=None) -> Optional[HabitatClassifier]:
        if len(y) < self.params.min_train or np.unique(y).size < 2:
            self.log.warning("cannot fit on %s: %d samples, %d with fish", what, len(y),
                             int(np.sum(y)))
            self._drop("fit_skipped")
            return None
        from .model import HabitatClassifier

        cw = None if self.params.class_weight == "none" else "balanced"
        return HabitatClassifier(feature_names=list(self.params.features), C=self.params.c,
                                 class_weight=cw, calibration=self.params.calibration
                                 ).fit(X, y, sample_weight=sample_weight)

    def _metrics(self, name: str, now_s: float, result, extra=None) -> Metrics:
        values, cm = result
        values = dict(values)
        values.update(extra or {})
        return Metrics(boat=self.boat, t=now_s, name=name, values=values, confusion=cm)

    # ------------------------------------------------------------------ stages
    def _stage1(self, now_s: float) -> list[tuple[str, Any]]:
        from .validate import compare_cv, spatial_blocks

        ds = self.dataset()
        sel = self._complete(ds, ds["stage"] == 1)
        X, y = ds["X"][sel], ds["label"][sel]
        model = self._fit(X, y, "stage 1")
        self.stage1_done = True
        if model is None:
            # No model (too few samples, or no fish seen): the planner still needs
            # an answer to go on. With no sites it plans no ROIs and sends the boat
            # home, instead of holding it on the lake for ever.
            return [("sites", SitePredictions(boat=self.boat, t=now_s, model_version=0, stage=1,
                                              lat_deg=[], lon_deg=[], p_fish=[], observed=[]))]
        self.model1 = self.model = model.to_message(
            boat=self.boat, t=now_s, version=1,
            trained_on=f"stage 1: {len(y)} samples, {int(y.sum())} with fish")
        sites = SitePredictions(
            boat=self.boat, t=now_s, model_version=1, stage=1,
            lat_deg=ds["lat"][sel].tolist(), lon_deg=ds["lon"][sel].tolist(),
            p_fish=model.p_fish(X).tolist(), observed=[int(v) for v in y])
        self.block_m = self._block_m(ds["east"][sel], ds["north"][sel], X)
        groups = spatial_blocks(ds["east"][sel], ds["north"][sel], self.block_m)
        cv = compare_cv(X, y, groups, n_splits=self.params.cv_folds, seed=self.seed,
                        estimator=model)
        extra = {"clock_offset_s": self.offset_s, "clock_offset_r": self.offset_r,
                 "block_m": self.block_m}
        return [("model", self.model), ("sites", sites),
                ("metrics", self._metrics("cv_grouped", now_s, cv["cv_grouped"], extra)),
                ("metrics", self._metrics("cv_random", now_s, cv["cv_random"], extra))]

    def _block_m(self, east, north, X) -> float:
        if self.params.block_m != "auto":
            return float(self.params.block_m)
        from .validate import block_size_m

        block, how = block_size_m(east, north, X, n_splits=self.params.cv_folds, seed=self.seed)
        self.log.info("grouped CV blocks: %.0f m (%s)", block, how)
        return block

    def _roi_of(self, ds, frame: LocalFrame) -> np.ndarray:
        """ROI id of each sample (nearest containing centre), -1 outside every ROI."""
        rid = np.full(len(ds["t"]), -1, np.int64)
        best = np.full(len(ds["t"]), np.inf)
        for roi in self.rois.rois:
            ce, cn = frame.to_local(roi.lat_deg, roi.lon_deg)
            d = np.hypot(ds["east"] - ce, ds["north"] - cn)
            take = (d <= roi.radius_m) & (d < best)
            rid[take] = roi.roi_id
            best[take] = d[take]
        return rid

    def _final(self, now_s: float) -> list[tuple[str, Any]]:
        from .model import HabitatClassifier
        from .validate import cross_validate, evaluate_heldout, spatial_blocks

        out: list[tuple[str, Any]] = []
        if self.model1 is None:
            out += self._stage1(now_s)
            if self.model1 is None:
                return out
        ds = self.dataset()
        frame = self.frame()
        rid = self._roi_of(ds, frame)
        complete = self._complete(ds, np.ones(len(rid), bool))
        held = complete & (ds["stage"] == 2) & (rid >= 0)
        m1 = HabitatClassifier.from_message(self.model1)
        if held.any():
            res = evaluate_heldout(m1, ds["X"][held], ds["label"][held], rid[held])
            out.append(("metrics", self._metrics("heldout_rois", now_s, res,
                                                 {"model_version": float(self.model1.version)})))
            out.append(("sites", SitePredictions(
                boat=self.boat, t=now_s, model_version=self.model1.version, stage=2,
                lat_deg=ds["lat"][held].tolist(), lon_deg=ds["lon"][held].tolist(),
                p_fish=m1.p_fish(ds["X"][held]).tolist(),
                observed=[int(v) for v in ds["label"][held]])))
        else:
            self.log.warning("no stage-2 samples inside the ROIs: nothing held out to score")
        train = complete & (ds["stage"] >= 1)
        X, y = ds["X"][train], ds["label"][train]
        refined = self._fit(X, y, "all stages",
                            self._refit_weights(ds, train, self.params.refit_weights))
        self.final_done = True
        if refined is None:
            return out
        version = self.model1.version + 1
        self.model = refined.to_message(
            boat=self.boat, t=now_s, version=version,
            trained_on=f"stages 1-2: {len(y)} samples, {int(y.sum())} with fish, "
                       f"ROIs {[r.roi_id for r in self.rois.rois]}")
        out.append(("model", self.model))
        # Groups: each ROI is one group; the rest are spatial blocks (ids after the ROIs').
        if self.block_m is None:  # restored from a snapshot made before the stage-1 fit
            self.block_m = self._block_m(ds["east"][train], ds["north"][train], X)
        blocks = spatial_blocks(ds["east"][train], ds["north"][train], self.block_m)
        r = rid[train]
        groups = np.where(r >= 0, r, blocks + (int(rid.max()) + 1 if rid.size else 0))
        res = cross_validate(X, y, groups=groups, n_splits=self.params.cv_folds,
                             seed=self.seed, estimator=refined)
        out.append(("metrics", self._metrics("final", now_s, res, {
            "model_version": float(version), "n_train": float(len(y)),
            "n_positive": float(y.sum())})))
        for roi in self.rois.rois:
            pm = self._map(refined, frame, roi, ds, complete, now_s)
            if pm is not None:
                out.append(("map", pm))
        return out

    def fit_refined(self, refit_weights: Optional[str] = None) -> Optional[HabitatClassifier]:
        """The refined (all-stages) model on the samples held, as :meth:`_final` fits it.

        ``refit_weights`` overrides the parameter of that name (a bench compares
        the corrections on one mission's samples); None keeps it.
        """
        ds = self.dataset()
        train = self._complete(ds, ds["stage"] >= 1)
        method = self.params.refit_weights if refit_weights is None else refit_weights
        return self._fit(ds["X"][train], ds["label"][train], "all stages",
                         self._refit_weights(ds, train, method))

    def _refit_weights(self, ds, train, method: str) -> Optional[np.ndarray]:
        """Sample weights of the refined fit (``refit_weights``), mean 1; None for "none".

        "capped_density" and "decluster" cap each ``density_cell_m`` square at the
        stage-1 survey's own density (mean samples per occupied square);
        "stage2_capped_density" caps only what the later stages added there.
        """
        if method not in REFIT_WEIGHTS:
            raise ValueError(f"unknown refit_weights {method!r}; choose from {REFIT_WEIGHTS}")
        if method == "none":
            return None
        from .validate import (capped_density_weights, decluster_weights, density_weights,
                               stage2_capped_weights, stage_density)

        e, n, cell = ds["east"][train], ds["north"][train], self.params.density_cell_m
        if method in ("density", "sqrt_density"):
            w = density_weights(e, n, cell)
            if method == "sqrt_density":
                w = np.sqrt(w)
                w = w / w.mean()
            return w
        s1 = ds["stage"][train] == 1
        cap = stage_density(e[s1], n[s1], cell) if s1.any() else 1.0
        if method == "capped_density":
            return capped_density_weights(e, n, cell, cap)
        if method == "stage2_capped_density":
            return stage2_capped_weights(e, n, ds["stage"][train], cell, cap)
        return decluster_weights(e, n, ds["t"][train], cell, max(1, int(round(cap))))

    def _map(self, model, frame, roi, ds, complete, now_s) -> Optional[ProbabilityMap]:
        from .surface import fit_probability_map, inside_circle

        ce, cn = frame.to_local(roi.lat_deg, roi.lon_deg)
        # Samples a little beyond the circle still inform its edge.
        near = complete & inside_circle(ds["east"], ds["north"], float(ce), float(cn),
                                        1.5 * roi.radius_m + self.params.map_margin_m)
        try:
            return fit_probability_map(
                model, frame, roi, ds["east"][near], ds["north"][near], ds["X"][near],
                cell_m=self.params.grid_cell_m, boat=self.boat, t=now_s,
                n_draws=self.params.n_draws, seed=self.seed + roi.roi_id,
                max_points=self.params.map_max_points,
                margin_m=self.params.map_margin_m)
        except ValueError as exc:
            self.log.warning("no map for ROI %d: %s", roi.roi_id, exc)
            self._drop("map_skipped")
            return None

    # -------------------------------------------------------------- migration
    def n_samples(self) -> int:
        return len(self.water)

    def snapshot(self) -> State:
        return State(features=list(self.params.features), stage=self.stage,
                     gps=_pack(self.gps, 3),
                     water=_pack(self.water, 2 + len(self.water_columns)),
                     events=_pack(self.events, 4), sonar_temp=_pack(self.sonar_temp, 2),
                     rois=self.rois, model1=self.model1, model=self.model,
                     stage1_done=self.stage1_done, final_done=self.final_done,
                     dropped=dict(self.dropped), events_loaded=self.events_loaded,
                     water_columns=list(self.water_columns))

    def merge(self, state: State) -> None:
        """Add what another instance gathered while this one could not hear it.

        Rows are merged by identity (:func:`merge_rows`); the stage, fits and
        flags take the further of the two.
        """
        self.gps = merge_rows(self.gps, _unpack(state.gps, _WIDTH["gps"]))
        self.water = merge_rows(self.water, self._water_rows(state), _water_identity)
        self.events = merge_rows(self.events, _unpack(state.events, _WIDTH["events"]))
        self.sonar_temp = merge_rows(self.sonar_temp, _unpack(state.sonar_temp, _WIDTH["sonar_temp"]))
        self.stage = max(self.stage, state.stage)
        if state.rois is not None and (self.rois is None or state.rois.t > self.rois.t):
            self.rois = state.rois
        if state.stage1_done and not self.stage1_done:
            self.stage1_done, self.model1 = True, state.model1
        if state.final_done and not self.final_done:
            self.final_done, self.model = True, state.model
        elif self.model is None:
            self.model = state.model
        self.events_loaded = self.events_loaded or state.events_loaded

    def _water_rows(self, state: State) -> list:
        """A snapshot's water rows in this instance's columns (NaN where it has none)."""
        theirs = list(state.water_columns) or list(WATER_FIELDS)
        rows = _unpack(state.water, 2 + len(theirs))
        if theirs == self.water_columns:
            return rows
        idx = [theirs.index(c) + 2 if c in theirs else -1 for c in self.water_columns]
        nan = float("nan")
        return [r[:2] + tuple(r[i] if i >= 0 else nan for i in idx) for r in rows]

    def restore(self, state: State) -> None:
        if list(state.features) != list(self.params.features):
            # Buffers hold every field (and the snapshot's extra features): a feature
            # the snapshot did not buffer is missing (NaN) in the samples before it.
            self.log.warning("snapshot was made with features %s, now %s",
                             state.features, list(self.params.features))
        self.stage = state.stage
        self.gps = _unpack(state.gps, 3)
        self.water = self._water_rows(state)
        self.events = _unpack(state.events, 4)
        self.sonar_temp = _unpack(state.sonar_temp, 2)
        self.rois = state.rois
        self.model1, self.model = state.model1, state.model
        self.stage1_done, self.final_done = state.stage1_done, state.final_done
        self.dropped = dict(state.dropped)
        self.events_loaded = state.events_loaded
