"""The boat description: hull, thrusters, power, battery and sensor mounts, from a YAML file.

One file describes the boat (docs/boat.md); the dataflow names it once,
``mission: {boat: boats/oboat-round.yaml}``, and every operator that needs
it reads it from ``self.mission.boat`` with :func:`load_boat`: the
simulator's dynamics and battery, the pilot's thrust allocation and its
motion-failure detector's hull model, the motor driver's thruster count,
the sounder driver's transducer depth and the pilot's GPS lever arm.

Frames and signs (those of ``operators.sim.dynamics``): body ``x`` forward
(bow), ``y`` starboard; angles in degrees clockwise from the bow; a yaw
moment > 0 turns to starboard (clockwise seen from above).

Sensor mounts: where the GPS antenna and the sounder's transducer sit
(body frame) and how deep the transducer is. The water probes are not
placed: the simulated water is a surface field, and a probe's few
decimetres from the centre change nothing a survey resolves.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Optional, Sequence

import msgspec
import msgspec.yaml
import numpy as np

#: Where relative boat paths are looked up after the working directory.
DOMAIN_DIR = Path(__file__).resolve().parent
#: The boat a dataflow gets when its mission names none.
SHIPPED_BOAT = "boats/oboat-round.yaml"


class BoatError(ValueError):
    """A boat description that cannot be found, read or used (names the file and the field)."""


class Thruster(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One thruster: position in the body frame, thrust direction and limits.

    Parameters
    ----------
    x_m, y_m : float
        Position relative to the hull centre, body frame (x forward, y starboard), m.
    angle_deg : float
        Direction of positive thrust, degrees clockwise from the bow.
    max_thrust_n, min_thrust_n : float
        Thrust limits, N: forward > 0, reverse <= 0 (usually weaker).
    """

    x_m: float
    y_m: float
    angle_deg: float
    max_thrust_n: float
    min_thrust_n: float

    def __post_init__(self):
        for name in ("x_m", "y_m", "angle_deg", "max_thrust_n", "min_thrust_n"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")
        if not self.max_thrust_n > 0:
            raise ValueError(f"max_thrust_n must be > 0 N, got {self.max_thrust_n}")
        if not self.min_thrust_n <= 0:
            raise ValueError(f"min_thrust_n must be <= 0 N (reverse), got {self.min_thrust_n}")


class Hull(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Rigid-body and hydrodynamic figures of the hull (Fossen's 3-DOF model).

    Damping is ``lin * u + quad * u * |V|`` in surge (``|V|`` the speed
    through the water), the same form in sway, and ``lin * r + quad * r * |r|``
    in yaw.

    Parameters
    ----------
    mass_kg : float
        Mass, kg (> 0).
    diameter_m : float
        Hull diameter, m: every thruster sits within it.
    inertia_kgm2 : float
        Yaw inertia, kg m^2 (> 0).
    added_mass_surge_kg, added_mass_sway_kg, added_mass_yaw_kgm2 : float
        Hydrodynamic added mass (kg) and added yaw inertia (kg m^2).
    damp_lin_surge_nspm, damp_quad_surge_ns2pm2 : float
        Surge damping, N/(m/s) and N/(m/s)^2.
    damp_lin_sway_nspm, damp_quad_sway_ns2pm2 : float
        Sway damping, N/(m/s) and N/(m/s)^2.
    damp_lin_yaw_nms, damp_quad_yaw_nms2 : float
        Yaw damping, N m/(rad/s) and N m/(rad/s)^2.
    windage_area_m2 : float
        Area above the water facing the wind, m^2 (the same from every side).
    wind_drag_coeff : float
        Drag coefficient of that area (dimensionless).
    """

    mass_kg: float
    diameter_m: float
    inertia_kgm2: float
    added_mass_surge_kg: float
    added_mass_sway_kg: float
    added_mass_yaw_kgm2: float
    damp_lin_surge_nspm: float
    damp_quad_surge_ns2pm2: float
    damp_lin_sway_nspm: float
    damp_quad_sway_ns2pm2: float
    damp_lin_yaw_nms: float
    damp_quad_yaw_nms2: float
    windage_area_m2: float
    wind_drag_coeff: float

    def __post_init__(self):
        for name in ("mass_kg", "diameter_m", "inertia_kgm2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("added_mass_surge_kg", "added_mass_sway_kg", "added_mass_yaw_kgm2",
                     "damp_lin_surge_nspm", "damp_quad_surge_ns2pm2", "damp_lin_sway_nspm",
                     "damp_quad_sway_ns2pm2", "damp_lin_yaw_nms", "damp_quad_yaw_nms2",
                     "windage_area_m2", "wind_drag_coeff"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")


class Power(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Electrical power the boat draws.

    Parameters
    ----------
    coeff_w_per_n15 : float
        Power of one thruster = ``coeff * |T|^1.5`` W for a thrust ``T`` in N.
    reverse_factor : float
        Reverse thrust costs this many times more (propellers are less
        efficient backwards), >= 1.
    hotel_load_w : float
        Electronics, sensors and radio, W.
    """

    coeff_w_per_n15: float
    reverse_factor: float
    hotel_load_w: float

    def __post_init__(self):
        if not (self.coeff_w_per_n15 >= 0 and self.hotel_load_w >= 0):
            raise ValueError("coeff_w_per_n15 and hotel_load_w must be >= 0")
        if not self.reverse_factor >= 1.0:
            raise ValueError(f"reverse_factor must be >= 1, got {self.reverse_factor}")


class BatteryPack(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The battery pack.

    Parameters
    ----------
    capacity_wh : float
        Usable energy when full, Wh.
    cells : int
        Lithium cells in series.
    resistance_ohm : float
        Internal resistance of the pack, ohm (voltage sag under load).
    """

    capacity_wh: float
    cells: int
    resistance_ohm: float

    def __post_init__(self):
        if not (self.capacity_wh > 0 and math.isfinite(self.capacity_wh)):
            raise ValueError(f"capacity_wh must be > 0, got {self.capacity_wh}")
        if self.cells < 1:
            raise ValueError(f"cells must be >= 1, got {self.cells}")
        if not self.resistance_ohm >= 0:
            raise ValueError(f"resistance_ohm must be >= 0, got {self.resistance_ohm}")


class GpsAntenna(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Where the GPS antenna sits: ``x_m`` forward, ``y_m`` starboard of the hull centre, m."""

    x_m: float
    y_m: float


class Sounder(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The sounder's transducer: ``x_m``, ``y_m`` from the hull centre (m) and
    ``depth_m`` below the waterline (m), what a depth below the transducer
    lacks to be a depth below the surface."""

    x_m: float
    y_m: float
    depth_m: float

    def __post_init__(self):
        if not (0 <= self.depth_m <= 5 and math.isfinite(self.depth_m)):
            raise ValueError(f"depth_m must be in [0, 5] m, got {self.depth_m}")


class Sensors(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Where the sensors are mounted."""

    gps_antenna: GpsAntenna
    sounder: Sounder


class Boat(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One boat: what the simulator, the pilot and the drivers share (docs/boat.md)."""

    name: str
    hull: Hull
    thrusters: list[Thruster]
    power: Power
    battery: BatteryPack
    sensors: Sensors

    def __post_init__(self):
        if not self.thrusters:
            raise ValueError("thrusters: at least one")
        for k, th in enumerate(self.thrusters):
            if math.hypot(th.x_m, th.y_m) > 0.5 * self.hull.diameter_m:
                raise ValueError(f"thrusters[{k}] at {math.hypot(th.x_m, th.y_m):.3f} m from "
                                 f"the centre is outside the hull ({self.hull.diameter_m} m wide)")
        for what, m in (("sensors.gps_antenna", self.sensors.gps_antenna),
                        ("sensors.sounder", self.sensors.sounder)):
            r = math.hypot(m.x_m, m.y_m)
            if not r <= 0.5 * self.hull.diameter_m:
                raise ValueError(f"{what} at {r:.3f} m from the centre is off the hull "
                                 f"({self.hull.diameter_m} m wide)")
        b = thrust_matrix(self.thrusters)
        if not np.any(np.abs(b[2]) > 1e-9):
            raise ValueError("thrusters: every thrust line passes through the hull centre "
                             "(collinear): the boat could not turn")


def mount_offset_en(x_m: float, y_m: float, heading_rad: float) -> tuple[float, float]:
    """A point ``x_m`` forward and ``y_m`` starboard of the hull centre, as (east, north) m
    from it when the bow points ``heading_rad`` (clockwise from north)."""
    sin_h, cos_h = math.sin(heading_rad), math.cos(heading_rad)
    return x_m * sin_h + y_m * cos_h, x_m * cos_h - y_m * sin_h


def thrust_matrix(thrusters: Sequence[Thruster]) -> np.ndarray:
    """Map thrust per thruster (N) to the body wrench.

    Returns
    -------
    ndarray, shape (3, N)
        Rows: X surge force (N), Y sway force (N, + starboard), Nz yaw moment
        (N m, + clockwise seen from above).
    """
    b = np.empty((3, len(thrusters)))
    for j, th in enumerate(thrusters):
        a = math.radians(th.angle_deg)
        fx, fy = math.cos(a), math.sin(a)
        b[0, j] = fx
        b[1, j] = fy
        b[2, j] = th.x_m * fy - th.y_m * fx
    return b


def resolve_boat_path(path: Optional[str]) -> Path:
    """The file a mission's ``boat:`` names.

    None is the shipped boat. A relative path is looked up in the working
    directory first, then beside this module, so ``boats/oboat-round.yaml``
    names the shipped file from anywhere.

    Raises
    ------
    BoatError
        When no such file exists.
    """
    name = SHIPPED_BOAT if path is None else path
    p = Path(name).expanduser()
    if p.is_absolute():
        candidates = [p]
    else:
        candidates = [Path.cwd() / p, DOMAIN_DIR / p]
    for c in candidates:
        if c.is_file():
            return c
    raise BoatError(f"boat file {name!r} not found (looked in "
                    f"{', '.join(str(c.parent) for c in candidates)})")


def load_boat(path: Optional[str] = None) -> Boat:
    """Read and check a boat description (YAML, docs/boat.md).

    Parameters
    ----------
    path : str or None
        The file (see :func:`resolve_boat_path`); None: the shipped boat.

    Raises
    ------
    BoatError
        The file is missing or unreadable, or a field is unknown, missing or
        out of range; the message names the file and the field.
    """
    file = resolve_boat_path(path)
    if path is None:
        return _shipped(str(file))
    return _read(file)


@functools.lru_cache(maxsize=1)
def _shipped(file: str) -> Boat:
    # Frozen structs: one parse of the shipped file serves every caller.
    return _read(Path(file))


def _read(file: Path) -> Boat:
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise BoatError(f"{file}: cannot read: {exc.strerror}") from None
    try:
        return msgspec.yaml.decode(data, type=Boat)
    except msgspec.ValidationError as exc:
        raise BoatError(f"{file}: {exc}") from None
    except msgspec.DecodeError as exc:
        raise BoatError(f"{file}: not YAML: {exc}") from None


def default_boat() -> Boat:
    """The shipped boat (``boats/oboat-round.yaml``)."""
    return load_boat(None)
