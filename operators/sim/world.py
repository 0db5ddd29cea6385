"""The simulated world: lake, water, fish, weather and boats, stepped in sim time.

:class:`World` is pure (no I/O, no wall clock): it owns the lake, the water
fields, the bathymetry, the hidden fish truth and schools, current and wind,
and one or more boats (state, battery, thruster failures, the last thrust
command). ``step(dt_s, commands)`` advances it; query methods give what the
emulated devices report (true and noisy position, heading, water values,
depth, fish detections, echogram pings, ESC and battery telemetry).

Deterministic for a seed: the same seed gives the same lake, the same truth
and, for the same sequence of calls, the same noise. Each boat and each
noise source has its own random stream, so adding a query for one device
does not change another's noise.
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping, Optional

import msgspec
import numpy as np

from operators.domain.area import Area
from operators.domain.boat import Boat, default_boat, mount_offset_en

from .bathymetry import Bathymetry, BathymetryParams
from .disturbances import Current, CurrentParams, Wind, WindParams

from .dynamics import BoatState, effective_thrust_n, ground_velocity_ne, step_boat, thrust_power_w
from .fields import FieldParams, WaterFields
from .fish import FishParams, FishSchools, make_truth
from .gnss import GpsNoise, GpsNoiseParams
from .power import Battery, EscModel, esc_telemetry
from .sonar import Detection, SonarParams, detect_fish, echogram_ping, schools_in_beam

#: 2024-06-01T09:00:00Z: the UTC time of mission time 0 (GPS sentences need a date).
DEFAULT_START_UTC_S = 1717232400.0


class FailureSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A thruster failure to inject: thruster index, mission time, boat ("" = every boat)."""

    thruster: int
    t_s: float
    boat: str = ""

    def __post_init__(self):
        if self.thruster < 0:
            raise ValueError(f"failure: thruster index must be >= 0, got {self.thruster}")
        if not math.isfinite(self.t_s) or self.t_s < 0:
            raise ValueError(f"failure: t_s must be a finite time >= 0, got {self.t_s}")


class WorldParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the simulated world.

    Parameters
    ----------
    physics_dt_s : float
        Physics step, s (<= 0.05 keeps RK4 accurate).
    battery_wh : float or None
        Battery capacity of each boat, Wh; None: the boat description's. A
        number is a deliberate override (a bigger pack on the same boat).
    start_utc_s : float
        UTC epoch seconds at mission time 0.
    failures : list of FailureSpec
    current, wind, gps, sonar : sub-parameters
    fish : FishParams or None
        None scales the truth's grid and hotspot size to the lake.
    field_length_m : float
        Length scale of the water fields, m (0 = about a fifth of the lake's size).
    """

    physics_dt_s: float = 0.05
    battery_wh: Optional[float] = None
    start_utc_s: float = DEFAULT_START_UTC_S
    failures: list[FailureSpec] = []
    current: CurrentParams = CurrentParams()
    wind: WindParams = WindParams()
    gps: GpsNoiseParams = GpsNoiseParams()
    sonar: SonarParams = SonarParams()
    fish: Optional[FishParams] = None
    field_length_m: float = 0.0

    def __post_init__(self):
        if not (0 < self.physics_dt_s <= 0.1):
            raise ValueError(f"physics_dt_s must be in (0, 0.1] s, got {self.physics_dt_s}")
        if self.battery_wh is not None and not self.battery_wh > 0:
            raise ValueError(f"battery_wh must be > 0, got {self.battery_wh}")
        if self.field_length_m < 0:
            raise ValueError("field_length_m must be >= 0 (0 = automatic)")


class Pose(msgspec.Struct, frozen=True):
    """True pose and motion of a boat."""

    lat_deg: float
    lon_deg: float
    east_m: float
    north_m: float
    heading_deg: float
    rate_dps: float
    speed_mps: float
    course_deg: float
    grounded: bool


class GnssFix(msgspec.Struct, frozen=True):
    """What the receiver reports (noisy), for the NMEA emulator."""

    lat_deg: float
    lon_deg: float
    speed_mps: float
    course_deg: float
    hdop: float
    sats: int
    utc_s: float


class SonarPing(msgspec.Struct, frozen=True):
    """One ping of the sounder: depth below the transducer, detections, echogram (dB)."""

    depth_m: float
    fish: list[Detection]
    amplitude_db: Optional[np.ndarray]


class _Boat:
    def __init__(self, state: BoatState, battery: Battery, n_thrusters: int,
                 gps: GpsNoise, rng: np.random.Generator):
        self.state = state
        self.battery = battery
        self.cmd = np.zeros(n_thrusters)
        self.failed: set[int] = set()
        self.gps = gps
        self.rng = rng
        self.power_w = 0.0
        self.groundings = 0
        self.grounded = False
        self.odometer_m = 0.0
        # (east_m, north_m, t_s, values): the water at the boat, kept while the
        # boat and the time stand still (every probe reads it at each poll).
        self.water_at: Optional[tuple] = None


def _auto(lake: Area, params: WorldParams):
    size = math.sqrt(lake.area_m2)
    length = params.field_length_m or float(np.clip(0.2 * size, 15.0, 150.0))
    cell = float(max(2.0, size / 150.0))
    bathy = BathymetryParams(cell_m=cell, shelf_m=float(np.clip(0.1 * size, 10.0, 40.0)),
                             length_m=1.5 * length)
    fish = params.fish or FishParams(cell_m=cell, min_hotspot_m2=max(100.0, 0.005 * lake.area_m2))
    return FieldParams(length_m=length), bathy, fish


class World:
    """The simulated lake and its boats.

    Parameters
    ----------
    area : operators.domain.area.Area
        The water (the mission's ``mission.area``): the fields, depth and fish
        are built on it.
    params : WorldParams
    seed : int
    boats : iterable of str
        Boat ids; boats start at the dock, side by side, facing the lake.
    boat : Boat, optional
        The description of every boat here (hull, thrusters, power, battery);
        default the shipped boat (``operators.domain.boat.default_boat``).
    """

    def __init__(self, area: Area, params: WorldParams = WorldParams(), seed: int = 0,
                 boats: Iterable[str] = ("b1",), boat: Optional[Boat] = None):
        self.params = params
        self.seed = int(seed)
        self.description = boat if boat is not None else default_boat()
        #: Where the GPS antenna and the sounder sit on this boat (its description).
        self.antenna = self.description.sensors.gps_antenna
        self.sounder = self.description.sensors.sounder
        n = len(self.description.thrusters)
        for f in params.failures:
            if f.thruster >= n:
                raise ValueError(f"failure: thruster {f.thruster} does not exist "
                                 f"(boat {self.description.name} has {n})")
        self.area = area
        self.frame = area.frame
        fparams, bparams, self.fish_params = _auto(area, params)
        self.fields = WaterFields(fparams, self.seed)
        self.bathymetry = Bathymetry(area, bparams, self.seed)
        self.truth, self.truth_grid = make_truth(area, self.fields, self.fish_params, self.seed)
        self.schools = FishSchools(self.truth_grid, self.bathymetry, self.fish_params, self.seed)
        self.current = Current(params.current, self.seed)
        self.wind = Wind(params.wind, self.seed)
        self.esc_model = EscModel()
        self.t_s = 0.0
        self._pending = sorted(params.failures, key=lambda f: f.t_s)
        self.boats: dict[str, _Boat] = {}
        for k, boat in enumerate(boats):
            self._add_boat(boat, k)
        if not self.boats:
            raise ValueError("a world needs at least one boat")

    # --------------------------------------------------------------- set-up
    def _add_boat(self, boat: str, k: int) -> None:
        if boat in self.boats:
            raise ValueError(f"duplicate boat id {boat!r}")
        de, dn = self.area.dock_en
        c = np.asarray(self.area.polygon.representative_point().coords[0])
        d = c - np.array([de, dn])
        d /= max(float(np.linalg.norm(d)), 1e-9)
        side = np.array([d[1], -d[0]])
        # Boats side by side along the shore, 3 m apart, alternating sides.
        off = side * 3.0 * ((k + 1) // 2) * (1 if k % 2 else -1)
        pos = np.array([de, dn]) + off
        if not self.area.contains(*pos):
            pos = np.array([de, dn]) + d * 3.0 * k
        heading = math.atan2(d[0], d[1]) % (2 * math.pi)
        state = BoatState(north_m=float(pos[1]), east_m=float(pos[0]), heading_rad=heading)
        idx = len(self.boats)
        self.boats[boat] = _Boat(
            state, Battery.full(self.description.battery, self.params.battery_wh),
            len(self.description.thrusters),
            GpsNoise(self.params.gps, np.random.default_rng([self.seed, idx, 0x6E55])),
            np.random.default_rng([self.seed, idx, 0x5E45]))

    def _boat(self, boat: str) -> _Boat:
        try:
            return self.boats[boat]
        except KeyError:
            raise KeyError(f"no boat {boat!r} in this world (have {', '.join(self.boats)})") from None

    # ------------------------------------------------------------- commands
    def command(self, boat: str, thrust_n) -> None:
        """Set a boat's thrust command (held until the next one, as an ESC holds its PWM)."""
        b = self._boat(boat)
        b.cmd = effective_thrust_n(thrust_n, self.description)

    def fail_thruster(self, boat: str, thruster: int) -> None:
        """Make a thruster fail now (it gives no thrust, 0 rpm, idle current)."""
        b = self._boat(boat)
        if not 0 <= thruster < len(self.description.thrusters):
            raise ValueError(f"no thruster {thruster}")
        b.failed.add(int(thruster))

    def failed(self, boat: str) -> frozenset[int]:
        return frozenset(self._boat(boat).failed)

    # ----------------------------------------------------------------- step
    def step(self, dt_s: float, commands: Optional[Mapping[str, object]] = None) -> None:
        """Advance the world by ``dt_s`` seconds of mission time.

        ``commands`` (boat -> thrust per thruster, N) replace the held
        commands first. The time is split into physics steps of at most
        ``physics_dt_s``.
        """
        if not (dt_s >= 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a finite time >= 0, got {dt_s}")
        for boat, thrust in (commands or {}).items():
            self.command(boat, thrust)
        if dt_s == 0:
            return
        n = max(1, math.ceil(dt_s / self.params.physics_dt_s - 1e-9))
        h = dt_s / n
        hull = self.description
        for _ in range(n):
            self._apply_failures()
            wind = self.wind.at(self.t_s)
            for b in self.boats.values():
                s = b.state
                thrust = effective_thrust_n(b.cmd, hull, b.failed)
                if b.battery.empty:
                    thrust[:] = 0.0
                cn, ce = self.current.at(s.east_m, s.north_m)
                new = step_boat(s, thrust, hull, h, (float(cn), float(ce)), wind, b.failed)
                if self.area.contains_point(new.east_m, new.north_m):
                    b.odometer_m += math.hypot(new.east_m - s.east_m, new.north_m - s.north_m)
                    b.grounded = False
                    b.state = new
                else:
                    # Ran aground: the hull stops at the shore (kept heading).
                    if not b.grounded:
                        b.groundings += 1
                    b.grounded = True
                    b.state = BoatState(north_m=s.north_m, east_m=s.east_m,
                                        heading_rad=new.heading_rad, r_radps=new.r_radps)
                b.power_w = thrust_power_w(thrust, hull)
                b.battery.drain(b.power_w, h)
            self.t_s += h

    def _apply_failures(self) -> None:
        while self._pending and self._pending[0].t_s <= self.t_s:
            f = self._pending.pop(0)
            for name, b in self.boats.items():
                if f.boat in ("", name):
                    b.failed.add(f.thruster)

    # -------------------------------------------------------------- queries
    @property
    def utc_s(self) -> float:
        """UTC epoch seconds now."""
        return self.params.start_utc_s + self.t_s

    def state(self, boat: str) -> BoatState:
        return self._boat(boat).state

    def pose(self, boat: str) -> Pose:
        """True pose (degrees at the edge)."""
        b = self._boat(boat)
        s = b.state
        lat, lon = self.frame.to_geodetic(s.east_m, s.north_m)
        vn, ve = ground_velocity_ne(s)
        speed = math.hypot(vn, ve)
        course = math.degrees(math.atan2(ve, vn)) % 360.0 if speed > 1e-6 else math.degrees(
            s.heading_rad) % 360.0
        return Pose(lat_deg=float(lat), lon_deg=float(lon), east_m=s.east_m, north_m=s.north_m,
                    heading_deg=math.degrees(s.heading_rad) % 360.0,
                    rate_dps=math.degrees(s.r_radps), speed_mps=speed, course_deg=course,
                    grounded=b.grounded)

    def gnss_fix(self, boat: str) -> Optional[GnssFix]:
        """A noisy receiver fix now, or None during a drop-out."""
        b = self._boat(boat)
        err = b.gps.error_en(self.t_s)
        if err is None:
            return None
        s = b.state
        de, dn = mount_offset_en(self.antenna.x_m, self.antenna.y_m, s.heading_rad)
        lat, lon = self.frame.to_geodetic(s.east_m + de + err[0], s.north_m + dn + err[1])
        # The antenna's velocity: the hull's plus its swing as the boat turns (r x offset).
        vn, ve = ground_velocity_ne(s)
        vn, ve = vn - s.r_radps * de, ve + s.r_radps * dn
        vn += b.rng.normal(0, 0.05)
        ve += b.rng.normal(0, 0.05)
        speed = math.hypot(vn, ve)
        course = math.degrees(math.atan2(ve, vn)) % 360.0
        return GnssFix(lat_deg=float(lat), lon_deg=float(lon), speed_mps=speed,
                       course_deg=course, hdop=self.params.gps.hdop, sats=self.params.gps.sats,
                       utc_s=self.utc_s)

    def water(self, boat: str) -> dict[str, float]:
        """True water values at the boat (ph, temp_c, do_mgl, turbidity_ntu, tds_ppm, ec_us_cm)."""
        b = self._boat(boat)
        s = b.state
        key = (s.east_m, s.north_m, self.t_s)
        if b.water_at is None or b.water_at[:3] != key:
            values = {k: float(v) for k, v in self.fields.sample(*key).items()}
            b.water_at = key + (values,)
        return dict(b.water_at[3])

    def water_reading(self, boat: str) -> dict[str, float]:
        """Water values as the probes read them: truth plus each probe's noise."""
        b = self._boat(boat)
        w = self.water(boat)
        sd = {"ph": 0.01, "temp_c": 0.05, "do_mgl": 0.05}
        out = {k: v + b.rng.normal(0.0, sd[k]) for k, v in w.items() if k in sd}
        for k in ("turbidity_ntu", "tds_ppm", "ec_us_cm"):
            out[k] = max(0.0, w[k] * (1.0 + b.rng.normal(0.0, 0.02)))
        return out

    def sounder_en(self, boat: str) -> tuple[float, float]:
        """Where the boat's sounder transducer is now, (east, north) m."""
        s = self._boat(boat).state
        de, dn = mount_offset_en(self.sounder.x_m, self.sounder.y_m, s.heading_rad)
        return s.east_m + de, s.north_m + dn

    def bottom_depth_m(self, boat: str) -> float:
        """True water depth under the sounder, metres from the surface."""
        return self.bathymetry.depth_at_m(*self.sounder_en(boat))

    def depth_below_transducer_m(self, boat: str) -> float:
        """What the sounder reports (DBT), metres: depth minus transducer depth, with noise."""
        b = self._boat(boat)
        d = (self.bottom_depth_m(boat) - self.sounder.depth_m
             + b.rng.normal(0, self.params.sonar.depth_noise_m))
        return max(0.0, d)

    def sonar_ping(self, boat: str, echogram: bool = True) -> SonarPing:
        """One sonar ping now: depth below the transducer, detections and (optionally) the echogram.

        Cheaper than :meth:`depth_below_transducer_m`, :meth:`fish` and
        :meth:`echogram` apart: the beam and the bottom are computed once.
        """
        b = self._boat(boat)
        sp, tx = self.params.sonar, self.sounder.depth_m
        e, n = self.sounder_en(boat)
        bottom = self.bathymetry.depth_at_m(e, n)
        hits = schools_in_beam(e, n, self.t_s, self.schools, self.bathymetry, sp, bottom, tx)
        fish = detect_fish(e, n, self.t_s, self.schools, self.bathymetry, b.rng, sp, hits, tx)
        amp = (echogram_ping(e, n, self.t_s, self.schools, self.bathymetry, b.rng, sp, hits,
                             bottom, tx) if echogram else None)
        depth = max(0.0, bottom - tx + b.rng.normal(0, sp.depth_noise_m))
        return SonarPing(depth_m=depth, fish=fish, amplitude_db=amp)

    def heading(self, boat: str) -> tuple[float, float]:
        """True (heading_deg, rate_dps + to starboard): what the compass reports."""
        s = self._boat(boat).state
        return (math.degrees(s.heading_rad) % 360.0, math.degrees(s.r_radps))

    def fish(self, boat: str) -> list[Detection]:
        """Schools the sonar reports on a ping now."""
        b = self._boat(boat)
        return detect_fish(*self.sounder_en(boat), self.t_s, self.schools, self.bathymetry, b.rng,
                           self.params.sonar, transducer_depth_m=self.sounder.depth_m)

    def echogram(self, boat: str) -> np.ndarray:
        """One echogram column under the sounder (dB per ``sonar.bin_m`` bin from the surface)."""
        b = self._boat(boat)
        return echogram_ping(*self.sounder_en(boat), self.t_s, self.schools, self.bathymetry,
                             b.rng, self.params.sonar, transducer_depth_m=self.sounder.depth_m)

    def battery(self, boat: str) -> tuple[float, float, float]:
        """(voltage_v under the present load, energy_wh left, capacity_wh)."""
        b = self._boat(boat)
        return (b.battery.voltage_v(b.power_w), b.battery.energy_wh, b.battery.capacity_wh)

    def esc(self, boat: str) -> tuple[np.ndarray, np.ndarray]:
        """ESC telemetry (rpm, current_a per thruster) for the held command."""
        b = self._boat(boat)
        volts = b.battery.voltage_v(b.power_w)
        cmd = b.cmd if not b.battery.empty else np.zeros_like(b.cmd)
        return esc_telemetry(cmd, self.description, b.failed, volts, self.esc_model)

    def command_held(self, boat: str) -> np.ndarray:
        return self._boat(boat).cmd.copy()

    def energy_used_wh(self, boat: str) -> float:
        return self._boat(boat).battery.drawn_wh
