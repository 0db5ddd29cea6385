"""Habitat operator: labels from sonar, the logistic habitat model, validation and maps.

Inputs:
    gps     sensor/gps      GpsFix
    water   sensor/water    WaterSample
    sonar   sensor/sonar    Depth | FishEvent | EchoPing
    mission state/mission   MissionStatus
    rois    plan/rois       RoiSet
Outputs:
    model   habitat/model   HabitatModel     (stage-1 fit v1, refined fit v2)
    sites   habitat/sites   SitePredictions  (stage 1: every sample; stage 2: held-out ROI samples)
    metrics habitat/metrics Metrics          (cv_grouped, cv_random, heldout_rois, final)
    map     habitat/map     ProbabilityMap   (one per ROI; the message carries roi_id)
    fish    habitat/fish    FishEvent        (detected from echogram pings, when enabled)
Parameters: HabitatParams (features: WaterSample fields or variables of its
    extra, e.g. salinity_psu, checked at start; c, class_weight, label_tolerance_s/_m,
    clock_offset_s or "estimate", grid_cell_m, n_draws, detect_from_pings +
    detect, cv_folds, block_m, min_train, save_every, marks_csv: a CSV of
    manual marks loaded at start; marks may also arrive as
    FishEvent(source="manual") on sensor/sonar; calibration; refit_weights
    (default "stage2_capped_density": the refined fit's correction for stage
    2's preferential sampling) and density_cell_m)
State: operators.habitat.mission.State (raw buffers and models), saved every
    ``save_every`` water samples and on each stage change.

The logic lives in :class:`operators.habitat.mission.HabitatMission`.
"""

from __future__ import annotations

from typing import Union

import msgspec

from oboat.messages import (Depth, EchoPing, FishEvent, GpsFix, HabitatModel, Metrics,
                            MissionStatus, ProbabilityMap, RoiSet, SitePredictions,
                            WaterSample)
from oboat.operator import Input, MissionContext, Operator, Output, ParamError

from .labels import read_marks_csv
from .mission import HabitatMission, HabitatParams, State, known_features, unknown_features


class Habitat(Operator):
    Params = HabitatParams
    State = State
    own_thread = True  # the fits at the end of each stage take seconds
    inputs = {
        "gps": Input("sensor/gps", GpsFix),
        "water": Input("sensor/water", WaterSample),
        "sonar": Input("sensor/sonar", Union[Depth, FishEvent, EchoPing]),
        "mission": Input("state/mission", MissionStatus, history=True),
        "rois": Input("plan/rois", RoiSet, history=True),
    }
    outputs = {
        "model": Output("habitat/model", HabitatModel, history=2),
        "sites": Output("habitat/sites", SitePredictions, history=2),
        "metrics": Output("habitat/metrics", Metrics, history=8),
        "map": Output("habitat/map", ProbabilityMap, history=16),
        "fish": Output("habitat/fish", FishEvent),
    }

    @classmethod
    def check(cls, params: HabitatParams, mission: MissionContext) -> None:
        bad = unknown_features(params.features)
        if bad:
            raise ParamError("features", f"unknown feature(s) {', '.join(bad)}: a feature is a "
                             f"WaterSample field or a variable of its extra, one of "
                             f"{', '.join(known_features())}")

    def __init__(self, **kw):
        super().__init__(**kw)
        # Built here, not in start(), so that restore() may come first.
        self.logic = HabitatMission(self.params, self.boat, seed=self.seed, log=self.log)
        self._since_save = 0

    def start(self):
        if self.params.marks_csv and not self.logic.events_loaded:
            try:
                marks, errors = read_marks_csv(self.params.marks_csv, boat=self.boat,
                                               time_shift_s=self.params.marks_time_shift_s)
            except OSError as exc:
                self.log.error("cannot read marks_csv: %s", exc)
                return
            for line in errors:
                self.log.warning("marks_csv %s", line)
            for ev in marks:
                self.logic.add_sonar(ev)
            self.logic.events_loaded = True
            self.log.info("loaded %d manual marks (%d bad rows)", len(marks), len(errors))

    def _emit(self, pairs):
        # Stamped when sent: a fit charged to mission time can take minutes of it at a
        # high speedup, and a model stamped when its fit began (t = 4548 s, published
        # some 3300 s later) said its ROIs and the stage-2 plan were older than they were.
        t = self.now()
        for output, msg in pairs:
            self.publish(output, msgspec.structs.replace(msg, t=max(msg.t, t)))

    def on_gps(self, msg: GpsFix):
        self.logic.add_fix(msg)

    def on_water(self, msg: WaterSample):
        self.logic.add_water(msg)
        self._since_save += 1
        if self._since_save >= self.params.save_every:
            self._save()

    def on_sonar(self, msg):
        for ev in self.logic.add_sonar(msg):
            self.publish("fish", ev)

    def _fit(self, step, msg):
        """Run a mission step that may fit models, as a declared job (lockstep charges it)."""
        with self.job("habitat-fit") as job:
            out = step(msg, self.now())
            if any(name == "model" for name, _ in out):
                job.charge(samples=self.logic.n_samples())
        self._emit(out)

    def on_mission(self, msg: MissionStatus):
        changed = msg.stage != self.logic.stage
        self._fit(self.logic.on_status, msg)
        if changed or msg.state in ("survey_done", "done"):
            self._save()

    def on_rois(self, msg: RoiSet):
        self._fit(self.logic.set_rois, msg)
        self._save()

    def _save(self):
        self._since_save = 0
        self.save_state()

    def snapshot(self) -> State:
        return self.logic.snapshot()

    def restore(self, state: State) -> None:
        self.logic.restore(state)

    def merge(self, state: State) -> None:
        self.logic.merge(state)

    def stop(self):
        self._save()


OPERATOR = Habitat
