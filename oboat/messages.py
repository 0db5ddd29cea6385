"""The catalogue of every message Oboat sends over Zenoh.

Rules (see docs/messages.md):

- every message is a frozen, tagged msgspec Struct; the tag (field ``type``)
  is the class name, so a key that carries several types decodes into the
  right one;
- every message carries ``boat`` (the boat id) and ``t`` (mission time, s);
- MessagePack on the wire, Zenoh encoding ``application/msgpack;<Type>``;
- schema evolution: a new field gets a default and goes last; a field is
  never renamed or re-typed; decoders ignore fields they do not know, so an
  old operator reads a newer message.

Units are in the field names; angles are degrees at this edge.
"""

from __future__ import annotations

import math

from typing import Literal, Optional, Union

import msgspec


class Message(msgspec.Struct, frozen=True, tag=True, kw_only=True):
    """Base of every message: the boat it is about and its mission time."""

    boat: str
    t: float


# --------------------------------------------------------------------- sensors


class GpsFix(Message, frozen=True):
    """A position fix merged from GGA/RMC/GLL/VTG.

    ``fix_quality`` is GGA's (0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK
    float, 6 dead reckoning, 8 simulated); ``mode`` is gpsd's (1 no fix, 2 2D,
    3 3D).
    """

    lat_deg: float
    lon_deg: float
    fix_quality: int = 1
    mode: int = 3
    hdop: Optional[float] = None
    sats: Optional[int] = None
    speed_mps: Optional[float] = None
    course_deg: Optional[float] = None
    alt_m: Optional[float] = None
    utc_s: Optional[float] = None  # UTC epoch seconds from the receiver, when known
    #: False for simulator/manual-input fixes and unknown qualities: never steer on these.
    navigable: bool = True
    dead_reckoning: bool = False  # GGA quality 6 / mode E: an estimate, flagged
    herr_m: Optional[float] = None  # receiver's horizontal error estimate (GST, PGRME), m


class Heading(Message, frozen=True):
    """Heading from a compass/IMU (HDT true or HDG/HDM magnetic corrected)."""

    heading_deg: float
    rate_dps: Optional[float] = None  # rate of turn, deg/s, + to starboard
    true: bool = True
    water_speed_mps: Optional[float] = None  # speed through the water (VHW), latest


class WaterSample(Message, frozen=True):
    """One water-quality sample; a value is None when its probe gave none."""

    ph: Optional[float] = None
    temp_c: Optional[float] = None
    do_mgl: Optional[float] = None
    turbidity_ntu: Optional[float] = None
    tds_ppm: Optional[float] = None
    ec_us_cm: Optional[float] = None
    #: Any other named variable, in the canonical unit its name ends with
    #: (``salinity_psu``, ``chlorophyll_ugl``, ``depth_m``; the list is
    #: ``operators.survey.units.VARIABLES``). A dict rather than more fields:
    #: a sonde carries variables no one listed, and one name per value
    #: survives the wire, the store's JSON column and the model's feature list.
    extra: dict[str, float] = {}


class Depth(Message, frozen=True):
    """Depth below the transducer, and water temperature when the sounder has it."""

    depth_m: float
    water_temp_c: Optional[float] = None
    confidence_pct: Optional[float] = None  # the sounder's own confidence (Ping2), %


class FishEvent(Message, frozen=True):
    """A fish detection: from sonar processing or a person's mark."""

    depth_m: Optional[float] = None
    strength_db: Optional[float] = None
    source: str = "sonar"
    note: str = ""


class EchoPing(Message, frozen=True):
    """One echogram column: echo strength per range bin from the surface."""

    bin_m: float
    amplitude_db: list[float]


class ThrusterStatus(Message, frozen=True):
    """ESC telemetry, one entry per thruster (same order as the hull's config)."""

    rpm: list[float]
    current_a: list[float]
    voltage_v: Optional[float] = None
    #: The command (N per thruster) this telemetry answers, when the motor
    #: controller says so: failure detection compares like with like however
    #: late the telemetry arrives.
    commanded_n: list[float] = []


class Battery(Message, frozen=True):
    voltage_v: float
    energy_wh: float
    capacity_wh: float


# -------------------------------------------------------------------- commands


class Waypoint(msgspec.Struct, frozen=True, array_like=True):
    """A route point, degrees."""

    lat_deg: float
    lon_deg: float


class Route(Message, frozen=True):
    """A route for the pilot. ``route_id`` grows with every new plan."""

    route_id: int
    stage: int
    waypoints: list[Waypoint]
    speed_mps: float = 1.5
    end: Literal["hold", "dock"] = "hold"


class ThrusterCommand(Message, frozen=True):
    """Thrust per thruster, newtons (negative = reverse)."""

    thrust_n: list[float]


MissionAction = Literal["start", "pause", "resume", "abort", "return_home", "migrate"]


class MissionCommand(Message, frozen=True):
    action: MissionAction
    operator: str = ""  # for migrate
    to_host: str = ""  # for migrate
    sender: str = ""  # the host that sent it


# ----------------------------------------------------------------------- state


class NavState(Message, frozen=True):
    """The pilot's view of the boat and the route."""

    lat_deg: float
    lon_deg: float
    heading_deg: float
    speed_mps: float
    mode: Literal[
        "idle", "follow", "hold", "paused", "return", "docked", "stopped", "failsafe"
    ]
    route_id: int = -1
    leg_index: int = 0
    cross_track_m: float = 0.0
    distance_to_go_m: float = 0.0
    active_thrusters: list[int] = []
    route_done: bool = False
    reason: str = ""


class Event(Message, frozen=True):
    """Something worth a line in the log and the report (thruster failure, failsafe, ...)."""

    kind: str
    text: str
    source: str = ""


class MissionStatus(Message, frozen=True):
    """Where the mission stands; ``stage`` 0 = not started, 3 = returning, 4 = done."""

    stage: int
    state: str
    detail: str = ""
    #: ROI ids surveyed in stage 2 so far (the planner's record).
    rois_done: list[int] = []


# ------------------------------------------------------------------ plan/model


class Roi(msgspec.Struct, frozen=True):
    """A region of interest: a circle, degrees and metres."""

    roi_id: int
    lat_deg: float
    lon_deg: float
    radius_m: float
    value: float = 0.0
    n_sites: int = 0


class StagePlan(Message, frozen=True):
    """A stage's plan: its route and, for stage 2, the ROIs it visits."""

    stage: int
    route_id: int
    waypoints: list[Waypoint]
    length_m: float
    energy_wh: float
    rois: list[Roi] = []
    dropped_rois: list[int] = []
    #: Why this plan was made ("8 ROIs", "replan 1: battery 40.2 Wh, plan expected 55.0 Wh").
    reason: str = ""
    #: ROI ids already surveyed when this plan was made (a replan's).
    done_rois: list[int] = []
    #: Why each of ``dropped_rois`` was left out (same order).
    dropped_why: list[str] = []


class RoiSet(Message, frozen=True):
    """The ROIs of a boat; ``t`` is when they were published."""

    rois: list[Roi]
    threshold: float
    k: int
    #: Mission time of the site predictions they were extracted from (-1: none).
    sites_t: float = -1.0


class BoatShare(msgspec.Struct, frozen=True):
    """One boat's part of a fleet plan: its stage-1 strip and its stage-2 ROIs."""

    boat: str
    strip: list[list[Waypoint]] = []  # outer rings of the strip's polygons, degrees
    roi_ids: list[int] = []
    lost: bool = False
    lost_t: float = -1.0  # mission time it was declared lost


class FleetPlan(Message, frozen=True):
    """How the fleet planner divides the mission (``oboat/fleet/plan``, boat ``fleet``)."""

    stage: int
    shares: list[BoatShare]
    rois: list[Roi] = []
    unassigned_rois: list[int] = []
    detail: str = ""


class HabitatModel(Message, frozen=True):
    """A fitted logistic model as data: reloads with identical predictions."""

    feature_names: list[str]
    mean: list[float]
    scale: list[float]
    coef: list[float]
    intercept: float
    n_train: int
    n_positive: int
    c: float
    trained_on: str = ""  # what the training set was (stage, ROIs)
    version: int = 0


class Prediction(Message, frozen=True):
    """The model's fish probability at one sample."""

    lat_deg: float
    lon_deg: float
    p_fish: float
    sample_t: float
    observed: Optional[int] = None


class SitePredictions(Message, frozen=True):
    """The model's fish probability at a batch of sites (e.g. every stage-1 sample).

    Arrays are parallel; ``observed`` is the sonar label (1/0) or -1 when unknown.
    """

    model_version: int
    stage: int
    lat_deg: list[float]
    lon_deg: list[float]
    p_fish: list[float]
    observed: list[int] = []


class ProbabilityMap(Message, frozen=True):
    """A probability surface on a regular east/north grid around a ROI.

    ``p_fish`` and ``sd`` are row-major (north index major), ``ny`` x ``nx``.
    """

    roi_id: int
    lat0_deg: float
    lon0_deg: float
    cell_m: float
    nx: int
    ny: int
    east0_m: float
    north0_m: float
    p_fish: list[float]
    sd: list[float]


class Metrics(Message, frozen=True):
    """Validation of the habitat model."""

    name: str
    values: dict[str, float]
    confusion: list[list[int]] = []


# ------------------------------------------------------------------- simulator


class ClockTick(Message, frozen=True):
    """The simulator's clock: mission time ``t`` advances ``speedup`` x wall time.

    ``lead_s``: a follower's clock runs on from ``t`` for at most this long
    (mission s) until the next tick: the world ticks more often than that, and
    a follower that waits for a core does not run ahead of the world.
    """

    speedup: float
    running: bool = True
    lead_s: float = math.inf


class TruePose(Message, frozen=True):
    """Ground truth from the simulator (tests and viz only, never the pilot)."""

    lat_deg: float
    lon_deg: float
    heading_deg: float
    speed_mps: float
    energy_wh: float
    east_m: float = 0.0
    north_m: float = 0.0


# ---------------------------------------------------------------- runtime/test


class Snapshot(Message, frozen=True):
    """An operator's state for a standby instance to take over from."""

    operator: str
    host: str
    seq: int
    state: bytes


class Ping(Message, frozen=True):
    """Benchmarks and tests: a sequence number, a monotonic send time and filler."""

    seq: int
    sent_ns: int
    data: bytes = b""


class ClockHold(Message, frozen=True):
    """A long job (a fit, a plan) holds the simulator's clock at 1x while it runs.

    ``holder`` names the job (``operator@host:kind``); ``held`` False releases
    it. A hold not released within ``max_wall_s`` (a holder that died) lapses.
    """

    holder: str
    held: bool
    max_wall_s: float = 300.0


class Header(msgspec.Struct, frozen=True):
    """The boat and mission time of any message, decoded without the rest of it
    (the simulator follows how far behind its streams are)."""

    boat: str
    t: float


ALL_TYPES: tuple[type[Message], ...] = (
    GpsFix, Heading, WaterSample, Depth, FishEvent, EchoPing, ThrusterStatus,
    Battery, Route, ThrusterCommand, MissionCommand, NavState, Event,
    MissionStatus, StagePlan, RoiSet, FleetPlan, HabitatModel, Prediction, SitePredictions, ProbabilityMap,
    Metrics, ClockTick, TruePose, Snapshot, Ping, ClockHold,
)  # fmt: skip

#: Any message: decoding with this picks the type from the tag.
AnyMessage = Union[ALL_TYPES]  # type: ignore[valid-type]

BY_NAME: dict[str, type[Message]] = {cls.__name__: cls for cls in ALL_TYPES}
