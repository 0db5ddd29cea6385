"""The habitat operator's parameters and snapshot state.

Kept apart from the model code, and light (msgspec and the message
catalogue only): a standby habitat model on the boat loads only this until
it takes over, so scikit-learn and SciPy are not resident there.
"""

from __future__ import annotations

import math
from typing import Literal, Optional, Union

import msgspec

from oboat.messages import HabitatModel, RoiSet

#: The WaterSample fields buffered (the model may use any of them).
WATER_FIELDS = ("ph", "temp_c", "do_mgl", "turbidity_ntu", "tds_ppm", "ec_us_cm")
#: The model's features unless the parameters name others.
DEFAULT_FEATURES = ("ph", "temp_c", "do_mgl", "turbidity_ntu")


class DetectParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Fish-detector settings (metres and dB)."""

    threshold_db: float = 10.0
    blanking_m: float = 0.5
    bottom_margin_m: float = 0.3
    noise_window_m: float = 2.0
    bottom_window_pings: int = 7
    bottom_min_db: float = 20.0
    min_bins: int = 2

    def __post_init__(self):
        if not self.threshold_db > 0:
            raise ValueError(f"threshold_db must be > 0, got {self.threshold_db}")
        if self.blanking_m < 0 or self.bottom_margin_m < 0:
            raise ValueError("blanking_m and bottom_margin_m must be >= 0")
        if not self.noise_window_m > 0:
            raise ValueError(f"noise_window_m must be > 0, got {self.noise_window_m}")
        if self.bottom_window_pings < 1 or self.min_bins < 1:
            raise ValueError("bottom_window_pings and min_bins must be >= 1")


class HabitatParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the habitat operator (seconds, metres)."""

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
    block_m: float = 50.0
    min_train: int = 20
    save_every: int = 50
    marks_csv: str = ""
    marks_time_shift_s: float = 0.0

    def __post_init__(self):
        if not self.features:
            raise ValueError("features must name at least one WaterSample field")
        bad = [f for f in self.features if f not in WATER_FIELDS]
        if bad:
            raise ValueError(f"unknown features {bad}; choose from {list(WATER_FIELDS)}")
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
        for name in ("offset_max_s", "grid_cell_m", "block_m"):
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

    ``gps`` rows: t, lat, lon; ``water``: t, stage, WATER_FIELDS (NaN = none);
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
