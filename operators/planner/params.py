"""The planner's parameters and snapshot state.

Kept apart from the mission logic, and light (msgspec and the message
catalogue only): a standby planner on the boat loads only this until it
takes over, so scikit-learn, SciPy and shapely are not resident there.
"""

from __future__ import annotations

from typing import Optional

import msgspec

from oboat.messages import Battery, MissionStatus, NavState, RoiSet, Route, StagePlan

from .energy import EnergyModel

#: Default geographic origin when no lake gives one (the simulator's default).
DEFAULT_ORIGIN_DEG = (59.91, 10.75)


class PlannerParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Planner parameters (the dataflow's ``with:``).

    The survey area is, in order of precedence: ``geojson`` (a lake file),
    ``lake`` (a simulator lake name, built with the mission seed unless
    ``lake_seed`` >= 0), and ``area`` (a polygon of [lat, lon] inside the
    lake; default: the whole lake). ``turning_points`` ([lat, lon] list)
    replaces the zig-zag by the user's route. Without any lake, the water is
    the convex hull of ``area`` / ``turning_points`` grown by twice the
    margin.
    """

    lake: str = "demo"
    lake_seed: int = -1
    geojson: str = ""
    origin_lat_deg: float = DEFAULT_ORIGIN_DEG[0]
    origin_lon_deg: float = DEFAULT_ORIGIN_DEG[1]
    area: list[tuple[float, float]] = []
    turning_points: list[tuple[float, float]] = []
    dock: Optional[tuple[float, float]] = None  # lat, lon; default the lake's
    spacing_m: float = 20.0
    margin_m: float = 5.0
    direction_deg: Optional[float] = None
    speed_mps: float = 1.5
    k: int = 5  # 0 = choose automatically (silhouette over 2..8)
    threshold: float = 0.5
    value_mode: str = "sum"
    min_roi_radius_m: float = 10.0
    strips: int = 8
    energy: EnergyModel = EnergyModel()
    reserve_fraction: float = 0.2
    assumed_energy_wh: float = 100.0  # until a Battery message arrives (the simulator's battery)
    autostart_s: Optional[float] = 0.0  # start at this mission time; None = wait for "start"
    replan_drop_fraction: float = 0.1
    mode: str = "coarse_to_fine"  # or "lawnmower": the baseline (see the module docstring)
    lawnmower_spacing_m: float = 10.0  # about the stage-2 strip spacing (2 r / strips)

    def __post_init__(self):
        if not self.spacing_m > 0:
            raise ValueError(f"spacing_m must be > 0, got {self.spacing_m}")
        if not self.margin_m >= 0:
            raise ValueError(f"margin_m must be >= 0, got {self.margin_m}")
        if not self.speed_mps > 0:
            raise ValueError(f"speed_mps must be > 0, got {self.speed_mps}")
        if self.k < 0:
            raise ValueError(f"k must be >= 0 (0 = automatic), got {self.k}")
        if self.strips < 1:
            raise ValueError(f"strips must be >= 1, got {self.strips}")
        if not 0.0 <= self.reserve_fraction < 1.0:
            raise ValueError(f"reserve_fraction must be in [0, 1), got {self.reserve_fraction}")
        if self.value_mode not in ("sum", "mean"):
            raise ValueError(f"value_mode must be 'sum' or 'mean', got {self.value_mode!r}")
        if self.mode not in ("coarse_to_fine", "lawnmower"):
            raise ValueError(f"mode must be 'coarse_to_fine' or 'lawnmower', got {self.mode!r}")
        if not self.lawnmower_spacing_m > 0:
            raise ValueError(f"lawnmower_spacing_m must be > 0, got {self.lawnmower_spacing_m}")
        if not 0.0 < self.replan_drop_fraction < 1.0:
            raise ValueError("replan_drop_fraction must be in (0, 1)")
        if self.turning_points and len(self.turning_points) < 2:
            raise ValueError("turning_points needs at least two [lat, lon] points")
        if self.area and len(self.area) < 3:
            raise ValueError("area needs at least three [lat, lon] points")
        if not self.lake and not self.geojson and not self.area and not self.turning_points:
            raise ValueError("give a lake, a geojson file, an area or turning points")


class PlannerState(msgspec.Struct, kw_only=True):
    """Everything a standby planner needs to take over."""

    stage: int = 0
    state: str = "idle"
    next_route_id: int = 1
    stage1_route_id: int = -1
    stage2_route_id: int = -1
    route: Optional[Route] = None  # the route in force
    stage1: Optional[StagePlan] = None
    stage2: Optional[StagePlan] = None
    roi_set: Optional[RoiSet] = None
    roi_done: list[int] = []  # ROI ids already surveyed in stage 2
    roi_end_leg: list[tuple[int, int]] = []  # (roi id, last waypoint index) in the stage-2 route
    plan_energy_wh: float = 0.0  # battery when the stage-2 plan was made
    plan_cum_wh: list[float] = []  # planned energy used on reaching each waypoint
    nav: Optional[NavState] = None
    battery: Optional[Battery] = None
    replans: int = 0
    status: Optional[MissionStatus] = None  # the one in force (the last one sent)
