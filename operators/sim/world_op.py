"""World operator: runs the simulated lake and boats, and is the mission clock.

Inputs:
    ``oboat/*/cmd/thrusters`` (ThrusterCommand): thrust per thruster for a
    boat of this world (other boats' commands are ignored); subscribed only
    when the motor controller is not emulated (``devices.motor: -1``). With
    it, commands reach the hull the way they do on a real boat, through the
    motors driver and the serial link: what the driver or the link loses never
    arrives (the controller's 1 s command timeout is not emulated; it holds
    the last command).
    ``sim/inject`` (Event): ``kind="fail_thruster"``, ``text="<index>"`` makes
    a thruster of ``msg.boat`` fail now.
    ``oboat/*/sim/hold`` (ClockHold): an operator's long job (a fit, a plan) is
    running; while any is held the world runs at 1x, so that the job costs the
    mission the time it would cost a real boat's computer (not ``speedup``
    times more). Holds lapse after their ``max_wall_s``.
    ``oboat/*/<key>`` for each key of ``wait_for`` (any message, only its
    boat and ``t`` are read; not in lockstep): how far behind the world each
    boat's heading, fixes, ESC telemetry and thruster commands are. While one
    is more than its lag behind, the world waits for it (see Time).
Outputs:
    ``sim/clock`` (ClockTick, ~20 Hz wall): the mission clock every operator follows.
    ``sim/truth`` (TruePose, every ``truth_period_s`` of mission time, one per boat;
    ``msg.boat`` says which): ground truth for tests and viz, never for the pilot.
Parameters: WorldOpParams (world, speedup, boats, device ports, rates, and
``boat``: a boat description for the simulator only, unlike the mission's).

The lake is the mission's ``mission.area`` (a simulator lake name, shaped by
the mission seed, or a GeoJSON file): the world builds its water, depth and
fish on it, and has no lake parameter of its own. The simulated hull,
thrusters and battery are the mission's boat (``mission.boat``,
docs/boat.md), the pilot's too. ``boat:`` gives the simulator a different
one, deliberately (a heavier hull, weaker thrusters: how robust is the pilot
to a boat unlike its model?); the mismatch is logged at start.

Emulated devices (``operators.sim.devices`` behind ``serial_server``), one
set per boat on 127.0.0.1 (port 0 = ephemeral, -1 = off; boat ``k`` of a
fleet adds ``100 k`` to fixed ports): GPS RMC/VTG/GGA, heading HDT/ROT,
sonar DBT/DPT/MTW/$POFSH/$POECH or a Ping2 (``sonar_device: ping2``), EZO pH/DO/EC/RTD, Modbus turbidity and the
motor controller ($POTHR in, $POESC/$POBAT out). The bound URLs are in
``self.device_urls`` and logged at start.

Time: in lockstep (``self.clock_driven``) the runtime owns mission time and
the world steps physics every ``physics_dt_s`` of it. Otherwise the world
advances its own sim time by stepping physics in a
``background`` loop paced against the wall clock: ``physics_dt_s`` of sim
time every ``physics_dt_s / speedup`` s of wall time. This loop is the one
place in Oboat that reads the wall clock (``time.monotonic``), because it
*is* the clock source: the runtime derives everyone's mission clock from its
``ClockTick``s. With ``paced: false`` nothing runs by itself and a test
drives the world with :meth:`World.run_for`.

A process that waits for a core must cost the mission wall time, not
``speedup`` times as much mission time: at 60x a driver that waits 50 ms
for a core would leave the pilot 3 s without a heading. So the paced world
follows the newest ``t`` of its boats' streams in ``wait_for`` and does not
step while one of them is more than its lag behind; it says so with a
``ClockTick`` of speed 0, which stops every follower's clock until it
steps again. A stream is followed from its first message, and let go while
it has been silent for ``release_wall_s`` of wall time (a stopped driver, a
cut link, a sensor that really failed must not stop the lake); its next
message takes it up again. A late stream fed by a device the world emulates
(the GPS, the compass, the sounder) that has spoken since the world last
wrote to that device has answered every byte it was sent, stamped by a clock
that lagged its ticks (by 8 ms of wall time, the heading's lag at 60x):
nothing newer can come until the world writes again. So the world steps,
each step followed by a speed-0 tick, at most the stream's lag, until it
does; the answer to that comes while it waits, and catches the stream up.
Waiting instead, it let such streams go after ``release_wall_s``, and the
pilot lost its heading (docs/simulator.md, "A slower machine").
"""

from __future__ import annotations

import math
import threading
import time
from typing import Callable, Optional

import msgspec

from oboat import keys, messages as m
from oboat.operator import Input, MissionContext, Operator, Output
from operators.declared import area_of, boat_of
from operators.domain.boat import Boat

from . import devices
from .serial_server import SerialServer
from .world import World, WorldParams

#: Fixed ports of boat 0's devices (boat k adds 100 k); the drivers' defaults.
DEFAULT_PORTS = {"gps": 5601, "heading": 5602, "sonar": 5603, "motor": 5604,
                 "ph": 5610, "do": 5611, "ec": 5612, "rtd": 5613, "turbidity": 5614}


class DevicePorts(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """TCP ports of the emulated devices (0 = ephemeral, -1 = not served)."""

    gps: int = DEFAULT_PORTS["gps"]
    heading: int = DEFAULT_PORTS["heading"]
    sonar: int = DEFAULT_PORTS["sonar"]
    motor: int = DEFAULT_PORTS["motor"]
    ph: int = DEFAULT_PORTS["ph"]
    do: int = DEFAULT_PORTS["do"]
    ec: int = DEFAULT_PORTS["ec"]
    rtd: int = DEFAULT_PORTS["rtd"]
    turbidity: int = DEFAULT_PORTS["turbidity"]

    def __post_init__(self):
        for k in DEFAULT_PORTS:
            p = getattr(self, k)
            if not -1 <= p <= 65535:
                raise ValueError(f"devices.{k}: port must be -1 (off), 0 (ephemeral) or 1..65535")


class WorldOpParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the world operator.

    Parameters
    ----------
    world : WorldParams
        Physics, disturbances, failures (see ``world.py``).
    speedup : float
        Mission time runs this many times faster than wall time.
    boats : list of str
        Boats of this world ([] = the operator's own boat).
    devices : DevicePorts
    paced : bool
        False: no background loop (tests drive ``run_for``).
    gps_period_s, heading_period_s, sonar_period_s, probe_period_s, truth_period_s : float
        Mission-time periods of the GPS epochs (5 Hz), heading (10 Hz), sonar
        pings, EZO continuous readings (1 s) and ground truth.
    echogram : bool
        Send a $POECH echogram with every sonar ping.
    tick_period_wall_s : float
        Wall period of ClockTick messages.
    boat : str
        "" (the default): the simulated boat is the mission's (``mission.boat``).
        A boat file (looked up like ``mission.boat``): the simulator runs it
        instead, while the pilot keeps the mission's: a deliberate mismatch.
    wait_for : dict of str to float
        Streams of each boat (keys under ``oboat/<boat>/``) the paced world
        waits for, and how far (s of mission time) each may fall behind it
        before it does: more than the stream's period, less than the
        watchdog that judges it. {} = never wait.
    release_wall_s : float
        A followed stream silent this long (wall s) is not waited for until
        it speaks again.
    clock_lead_s : float
        How far (mission s) a follower's clock may run past the last tick it
        got (``ClockTick.lead_s``); the paced world ticks every half of it
        (and at least every ``tick_period_wall_s``).
    """

    world: WorldParams = WorldParams()
    speedup: float = 30.0
    boats: list[str] = []
    devices: DevicePorts = DevicePorts()
    paced: bool = True
    gps_period_s: float = 0.2
    heading_period_s: float = 0.1
    sonar_period_s: float = 0.2
    probe_period_s: float = 1.0
    truth_period_s: float = 0.5
    echogram: bool = True
    tick_period_wall_s: float = 0.05
    sonar_device: str = "nmea"  # "nmea" (DBT/DPT/MTW/$POFSH/$POECH) or "ping2" (Ping1D binary)
    boat: str = ""
    # The pilot's field watchdogs hold after 1 s without a heading and 2 s
    # without a fix; telemetry older than 2 s hands over to the motion test.
    wait_for: dict[str, float] = msgspec.field(default_factory=lambda: {
        "sensor/heading": 0.5, "sensor/gps": 1.0, "sensor/thrusters": 1.0,
        "cmd/thrusters": 1.0})
    release_wall_s: float = 1.0
    clock_lead_s: float = 0.5

    def __post_init__(self):
        if not (0 < self.speedup <= 1000 and math.isfinite(self.speedup)):
            raise ValueError(f"speedup must be in (0, 1000], got {self.speedup}")
        for k in ("gps_period_s", "heading_period_s", "sonar_period_s", "probe_period_s",
                  "truth_period_s", "tick_period_wall_s"):
            if not getattr(self, k) > 0:
                raise ValueError(f"{k} must be > 0, got {getattr(self, k)}")
        if self.sonar_device not in ("nmea", "ping2"):
            raise ValueError(f"sonar_device must be 'nmea' or 'ping2', got {self.sonar_device!r}")
        if len(set(self.boats)) != len(self.boats):
            raise ValueError(f"boats must be distinct, got {self.boats}")
        for key, lag_s in self.wait_for.items():
            try:
                keys.check_suffix(key)
            except ValueError as exc:
                raise ValueError(f"wait_for: {exc}") from None
            if "*" in key or key.startswith(f"{keys.ROOT}/"):
                raise ValueError(f"wait_for: {key!r} is not one key under oboat/<boat>/ "
                                 f"(e.g. sensor/heading)")
            if not (lag_s > 0 and math.isfinite(lag_s)):
                raise ValueError(f"wait_for.{key}: lag must be > 0 s, got {lag_s}")
        for k in ("release_wall_s", "clock_lead_s"):
            if not (getattr(self, k) > 0 and math.isfinite(getattr(self, k))):
                raise ValueError(f"{k} must be > 0, got {getattr(self, k)}")


#: The stream each emulated device feeds through its driver (see ``answered``).
_DEVICE_STREAMS = {"gps": "sensor/gps", "heading": "sensor/heading", "sonar": "sensor/sonar"}


class _BoatDevices:
    """The emulators and servers of one boat."""

    def __init__(self):
        self.gps = devices.NmeaGpsEmulator()
        self.heading = devices.HeadingEmulator()
        self.sonar: Optional[devices.SonarEmulator | devices.Ping2Emulator] = None
        self.ezo: dict[str, devices.EzoEmulator] = {}
        self.servers: dict[str, SerialServer] = {}


class WorldOp(Operator):
    Params = WorldOpParams
    inputs = {"thrusters": Input("oboat/*/cmd/thrusters", m.ThrusterCommand),
              "inject": Input("sim/inject", m.Event),
              "hold": Input("oboat/*/sim/hold", m.ClockHold)}
    outputs = {"clock": Output("sim/clock", m.ClockTick),
               "truth": Output("sim/truth", m.TruePose)}

    @classmethod
    def inputs_for(cls, params: WorldOpParams) -> dict[str, Input]:
        inputs = dict(cls.inputs)
        if params.devices.motor != -1:
            del inputs["thrusters"]
        if params.paced:
            for key in params.wait_for:
                inputs[f"follow:{key}"] = Input(f"oboat/*/{key}", m.Header, with_key=True,
                                                handler="followed", pacing=True)
        return inputs

    @classmethod
    def check(cls, params: WorldOpParams, mission: MissionContext) -> None:
        area_of(mission)
        cls._simulated_boat(params, mission)

    @staticmethod
    def _simulated_boat(params: WorldOpParams, mission: MissionContext) -> Boat:
        """The boat the simulator runs: ``boat`` if given, else the mission's."""
        from oboat.operator import ParamError

        boat = boat_of(mission, params.boat)
        n = len(boat.thrusters)
        for k, f in enumerate(params.world.failures):
            if f.thruster >= n:
                raise ParamError(f"world.failures.{k}.thruster",
                                 f"thruster {f.thruster} does not exist (boat {boat.name} has {n})")
        return boat

    @classmethod
    def wall_limit_s(cls, params: WorldOpParams, mission: MissionContext) -> float:
        # No mission outlasts the battery: drained by the hotel load alone, at the speedup.
        boat = cls._simulated_boat(params, mission)
        capacity_wh = params.world.battery_wh
        if capacity_wh is None:
            capacity_wh = boat.battery.capacity_wh
        return capacity_wh * 3600.0 / max(boat.power.hotel_load_w, 1.0) / params.speedup

    def start(self) -> None:
        p = self.params
        self.boats = list(p.boats) or [self.boat]
        sim_boat = self._simulated_boat(p, self.mission)
        if p.boat:
            self.log.warning("world: simulating boat %s from %s, not the mission's %s: a "
                             "deliberate mismatch (the pilot keeps the mission's boat)",
                             sim_boat.name, p.boat, boat_of(self.mission).name)
        if p.world.battery_wh is not None:
            self.log.info("world: battery %.0f Wh (world.battery_wh), the boat file says %.0f Wh",
                          p.world.battery_wh, sim_boat.battery.capacity_wh)
        self.world = World(area_of(self.mission), p.world, self.seed, self.boats, boat=sim_boat)
        self.lag_events = 0
        self._holds: dict[str, float] = {}  # holder -> wall deadline (monotonic)
        #: Holds begun and lapsed, and the wall time (s) the world ran at 1x for them.
        self.holds_n = self.lapsed_n = 0
        self.held_wall_s = 0.0
        self._held_since: Optional[float] = None
        #: (boat, key) -> [newest t (mission s), when it came (wall s)]: see ``wait_for``.
        self._followed: dict[tuple[str, str], list[float]] = {}
        self._stalled = False
        #: (boat, stream key) -> when (wall s) the world last wrote to the device feeding it.
        self._wrote: dict[tuple[str, str], float] = {}
        #: Only the paced world judges streams (not in lockstep, not unpaced).
        self._follows = p.paced and not self.clock_driven and bool(p.wait_for)
        #: How often and how long the world waited, and for which streams.
        self.waits: dict[str, int] = {}
        self.wait_wall_s = 0.0
        self.released: dict[str, int] = {}
        #: Steps taken while waiting for a stream that had answered (see _pace_loop).
        self.creeps = 0
        self._wake = threading.Event()
        self._due: dict[tuple[str, str], float] = {}
        self.devices: dict[str, _BoatDevices] = {}
        self.device_urls: dict[str, dict[str, str]] = {}
        try:
            for k, boat in enumerate(self.boats):
                self._serve_boat(boat, k)
        except OSError:
            self._close_servers()
            raise
        t = self.world.truth
        self.log.info("world: lake %s (%.0f m^2, seed %d), %d schools, hotspots %d, boats %s",
                      self.world.area.name, self.world.area.area_m2, self.seed,
                      len(self.world.schools), len(t.hotspots_en), ", ".join(self.boats))
        for boat, urls in self.device_urls.items():
            self.log.info("world: devices of %s: %s", boat,
                          ", ".join(f"{k}={u}" for k, u in urls.items()))
        with self.lock:
            self._emit_devices()  # the t = 0 epoch of every stream
        self._publish_tick()
        if p.paced:
            self.background(self._step_loop if self.clock_driven else self._pace_loop,
                            "world-pacing")

    # ------------------------------------------------------------- devices
    def _serve_boat(self, boat: str, k: int) -> None:
        world, ports = self.world, self.params.devices
        dev = _BoatDevices()
        self.devices[boat] = dev
        urls: dict[str, str] = {}

        def serve(name: str, handler: Optional[Callable[[bytes], bytes]]) -> None:
            port = getattr(ports, name)
            if port < 0:
                return
            srv = SerialServer(handler, port=port + 100 * k if port > 0 else 0).start()
            dev.servers[name] = srv
            urls[name] = srv.url

        def locked(fn):
            def call(*a):
                with self.lock:
                    return fn(*a)
            return call

        serve("gps", None)
        serve("heading", None)
        if self.params.sonar_device == "ping2":
            dev.sonar = devices.Ping2Emulator(offset_m=world.sounder.depth_m)
            serve("sonar", locked(dev.sonar.handle))
        else:
            dev.sonar = devices.SonarEmulator(offset_m=world.sounder.depth_m)
            serve("sonar", None)
        reading = locked(lambda key: world.water_reading(boat)[key])
        for kind, key in (("ph", "ph"), ("do", "do_mgl"), ("ec", "ec_us_cm"), ("rtd", "temp_c")):
            dev.ezo[kind] = devices.EzoEmulator(kind, lambda key=key: reading(key))
            serve(kind, locked(dev.ezo[kind].handle))
        turb = devices.ModbusTurbidityEmulator(lambda: reading("turbidity_ntu"),
                                               lambda: reading("temp_c"))
        serve("turbidity", locked(turb.handle))

        def read_esc():
            rpm, amps = world.esc(boat)
            volts = world.battery(boat)[0]
            return [(float(r), float(a), volts) for r, a in zip(rpm, amps)]

        motor = devices.MotorControllerEmulator(
            len(world.description.thrusters), lambda thrust: world.command(boat, thrust),
            read_esc, lambda: world.battery(boat))
        serve("motor", locked(motor.handle))
        self.device_urls[boat] = urls

    def _emit_devices(self) -> None:
        """Push every stream whose mission-time period has come (caller holds the lock)."""
        p, world, t = self.params, self.world, self.world.t_s
        for boat, dev in self.devices.items():
            if self._due_now(boat, "gps", p.gps_period_s) and "gps" in dev.servers:
                fix = world.gnss_fix(boat)
                if fix is None:
                    data = dev.gps.sentences(t, None, None, None, None, 0, None, world.utc_s)
                else:
                    data = dev.gps.sentences(t, fix.lat_deg, fix.lon_deg, fix.speed_mps,
                                             fix.course_deg, 1, fix.hdop, fix.utc_s)
                self._write(boat, dev, "gps", data)
            if self._due_now(boat, "heading", p.heading_period_s) and "heading" in dev.servers:
                self._write(boat, dev, "heading", dev.heading.sentences(*world.heading(boat)))
            if self._due_now(boat, "sonar", p.sonar_period_s) and "sonar" in dev.servers:
                sp = world.sonar_ping(boat, p.echogram)
                fish = [(d.depth_m, d.strength_db) for d in sp.fish]
                ping = ((world.params.sonar.bin_m, sp.amplitude_db.tolist())
                        if sp.amplitude_db is not None else None)
                # The water is sampled only for a sounder that reports it (the Ping2 does not).
                temp_c = world.water(boat)["temp_c"] if dev.sonar.has_thermometer else None
                data = dev.sonar.sentences(sp.depth_m, temp_c, world.utc_s, fish, ping)
                self._write(boat, dev, "sonar", data)
            if self._due_now(boat, "probes", p.probe_period_s):
                for kind, ezo in dev.ezo.items():
                    if kind in dev.servers:
                        line = ezo.continuous()
                        if line:
                            dev.servers[kind].write(line)
            if self._due_now(boat, "truth", p.truth_period_s):
                self.publish("truth", self._true_pose(boat))

    def _write(self, boat: str, dev: _BoatDevices, name: str, data: bytes) -> None:
        dev.servers[name].write(data)
        if self._follows:
            self._wrote[(boat, _DEVICE_STREAMS[name])] = time.monotonic()

    def _due_now(self, boat: str, stream: str, period_s: float) -> bool:
        t = self.world.t_s
        due = self._due.get((boat, stream), 0.0)
        if t + 1e-9 < due:
            return False
        nxt = due + period_s
        if nxt <= t:  # after a stall, skip the missed epochs rather than burst
            nxt = t - (t % period_s) + period_s
        self._due[(boat, stream)] = nxt
        return True

    def _true_pose(self, boat: str) -> m.TruePose:
        pose = self.world.pose(boat)
        return m.TruePose(boat=boat, t=self.world.t_s, lat_deg=pose.lat_deg,
                          lon_deg=pose.lon_deg, heading_deg=pose.heading_deg,
                          speed_mps=pose.speed_mps,
                          energy_wh=self.world.battery(boat)[1],
                          east_m=pose.east_m, north_m=pose.north_m)

    # ------------------------------------------------------------- running
    def run_for(self, dt_s: float) -> None:
        """Step the world ``dt_s`` of mission time, emitting devices and truth (tests, ``paced: false``)."""
        dt = self.world.params.physics_dt_s
        n = max(1, int(round(dt_s / dt)))
        with self.lock:
            for _ in range(n):
                self.world.step(dt)
                self._emit_devices()
        self._publish_tick()

    def speed(self, now_wall_s: float) -> float:
        """The pace now: 1x while a job holds the clock, else ``speedup``."""
        with self.lock:
            for holder, until in list(self._holds.items()):
                if until < now_wall_s:
                    del self._holds[holder]
                    self.lapsed_n += 1
                    self.log.warning("world: hold of %s lapsed", holder)
            if self._holds and self._held_since is None:
                self._held_since = now_wall_s
            elif not self._holds and self._held_since is not None:
                self.held_wall_s += now_wall_s - self._held_since
                self._held_since = None
            return 1.0 if self._holds else self.params.speedup

    def _publish_tick(self, running: bool = True, speedup: Optional[float] = None,
                      lead_s: float = math.inf) -> None:
        self.publish("clock", m.ClockTick(boat=self.boat, t=self.world.t_s,
                                          speedup=self.params.speedup if speedup is None
                                          else speedup, running=running, lead_s=lead_s))

    def _step_loop(self) -> None:
        """Lockstep: the runtime owns mission time; step physics every ``physics_dt_s`` of it."""
        dt = self.world.params.physics_dt_s
        next_tick = self.world.t_s
        while self.sleep(dt):
            with self.lock:
                self.world.step(dt)
                self._emit_devices()
            if self.world.t_s >= next_tick:  # a tick per mission second: progress, not the clock
                self._publish_tick()
                next_tick += 1.0

    def late_stream(self, now_wall_s: float) -> Optional[str]:
        """The first followed stream more than its lag behind the world, or None."""
        t, release = self.world.t_s, self.params.release_wall_s
        with self.lock:
            for (boat, key), entry in self._followed.items():
                newest_t, heard_wall = entry
                if t - newest_t <= self.params.wait_for[key]:
                    continue
                if now_wall_s - heard_wall < release:
                    return f"{boat}/{key}"
                if entry[1] != -math.inf:  # silent: let it go until it speaks again
                    entry[1] = -math.inf
                    name = f"{boat}/{key}"
                    self.released[name] = self.released.get(name, 0) + 1
                    self.log.warning("world: %s silent for %.1f s of wall time (at t=%.1f s): "
                                     "not waiting for it", name, release, t)
        return None

    def answered(self, boat: str, key: str) -> bool:
        """Whether a boat's stream ``key`` has spoken since the world last wrote to
        the device that feeds it (never, for a stream no device feeds)."""
        wrote = self._wrote.get((boat, key))
        entry = self._followed.get((boat, key))
        return wrote is not None and entry is not None and entry[1] >= wrote

    def _pace_loop(self) -> None:
        dt = self.world.params.physics_dt_s
        # The clock source: the one wall-clock read in Oboat (see the module docstring).
        wall0, sim0 = time.monotonic(), self.world.t_s
        speed = self.speed(wall0)
        last_tick = -math.inf
        max_lag_s = max(1.0, 10 * dt)
        stall_wall0 = stall_t0 = 0.0
        lead_s = self.params.clock_lead_s
        while not self.stopping:
            now = time.monotonic()
            late = self.late_stream(now)
            if late is not None:
                if not self._stalled:
                    # Stop every follower's clock until the late stream has caught up.
                    self._stalled, stall_wall0, last_tick = True, now, -math.inf
                    stall_t0 = self.world.t_s
                    self.waits[late] = self.waits.get(late, 0) + 1
                boat, key = late.split("/", 1)
                if (self.answered(boat, key) and self.world.t_s + dt
                        <= stall_t0 + self.params.wait_for[key] + 1e-9):
                    # It answered every byte it was sent, stamped by a clock that lagged:
                    # nothing can come until the device sends more. Step until it does,
                    # the followers' clocks held at each step by a speed-0 tick, so that
                    # its answer comes while the world waits (caught up, see on_followed).
                    with self.lock:
                        self.world.step(dt)
                        self._emit_devices()
                    self.creeps += 1
                    self._publish_tick(speedup=0.0)
                    last_tick = now
                    continue
                if now - last_tick >= self.params.tick_period_wall_s:
                    self._publish_tick(speedup=0.0)
                    last_tick = now
                self._wake.wait(self.params.tick_period_wall_s)
                self._wake.clear()
                continue
            pace = self.speed(now)
            if self._stalled or pace != speed:
                # A wait or a hold ended, or a hold began: re-anchor, and say so at once.
                if self._stalled:
                    self._stalled = False
                    self.wait_wall_s += now - stall_wall0
                wall0, sim0, speed, last_tick = now, self.world.t_s, pace, -math.inf
            target = sim0 + (now - wall0) * speed
            steps = 0
            while self.world.t_s + dt <= target + 1e-9 and steps < 20 and (
                    steps == 0 or self.late_stream(now) is None):
                # One step per lock hold, then yield: the device servers (motor
                # commands above all) must not starve behind a burst of steps.
                # A burst (the world catching up after waiting for a core itself)
                # must not run past a late stream either.
                with self.lock:
                    self.world.step(dt)
                    self._emit_devices()
                steps += 1
                time.sleep(0)
            behind = target - self.world.t_s
            if behind > max_lag_s:
                # Cannot keep up: re-anchor (mission time slows) instead of bursting.
                self.lag_events += 1
                wall0, sim0 = now, self.world.t_s
            tick_wall_s = min(self.params.tick_period_wall_s, lead_s / 2 / speed)
            if now - last_tick >= tick_wall_s:
                self._publish_tick(speedup=speed, lead_s=lead_s)
                last_tick = now
            next_step_wall = wall0 + (self.world.t_s + dt - sim0) / speed
            wait = min(next_step_wall - time.monotonic(), tick_wall_s)
            if wait > 0:
                # Cleared after each wait: a hold's wake-up left set made every later
                # wait return at once, and the loop spun on a core.
                self._wake.wait(wait)
                self._wake.clear()

    # -------------------------------------------------------------- inputs
    def on_thrusters(self, msg: m.ThrusterCommand) -> None:
        if msg.boat not in self.world.boats:
            return
        n = len(self.world.description.thrusters)
        if len(msg.thrust_n) != n:
            self._reject("cmd/thrusters", f"{len(msg.thrust_n)} thrusts for {n} thrusters")
            return
        self.world.command(msg.boat, msg.thrust_n)

    def on_followed(self, msg: m.Header, key: str) -> None:
        if msg.boat not in self.world.boats:
            return
        stream = (msg.boat, key.split("/", 2)[2])  # oboat/<boat>/<suffix>
        # A stream that speaks while the world waits has read what the world
        # sent so far: caught up, whatever its stamp. A driver whose clock
        # lagged stamps its backlog behind the world, and the world, not
        # stepping, sends it nothing newer to stamp (the fleet's headings hung
        # like this until let go, 136 times in one run).
        t = max(msg.t, self.world.t_s) if self._stalled else msg.t
        entry = self._followed.get(stream)
        if entry is None:
            self._followed[stream] = [t, time.monotonic()]
        else:
            entry[0] = max(entry[0], t)
            entry[1] = time.monotonic()
        if self._stalled:
            self._wake.set()

    def on_hold(self, msg: m.ClockHold) -> None:
        if msg.held:
            if msg.holder not in self._holds:
                self.holds_n += 1
            self._holds[msg.holder] = time.monotonic() + msg.max_wall_s
        else:
            self._holds.pop(msg.holder, None)
        self._wake.set()

    def on_inject(self, msg: m.Event) -> None:
        if msg.kind != "fail_thruster":
            self._reject("sim/inject", f"unknown injection {msg.kind!r}")
            return
        try:
            self.world.fail_thruster(msg.boat, int(msg.text))
        except (ValueError, KeyError) as exc:
            self._reject("sim/inject", str(exc))
            return
        self.log.info("world: thruster %s of %s failed (injected at t=%.1f s)",
                      msg.text, msg.boat, self.world.t_s)

    def _reject(self, key: str, why: str) -> None:
        self.dropped[key] = self.dropped.get(key, 0) + 1
        self.log.warning("world: dropped %s (%d so far): %s", key, self.dropped[key], why)

    # ---------------------------------------------------------------- stop
    def _close_servers(self) -> None:
        for dev in self.devices.values():
            for srv in dev.servers.values():
                srv.close()

    def stop(self) -> None:
        if self.waits or self.released:
            self.log.info("world: waited %d times, %.1f s of wall time, for late streams (%s)%s",
                          sum(self.waits.values()), self.wait_wall_s,
                          ", ".join(f"{k} {n}" for k, n in sorted(self.waits.items())),
                          "; let go of silent ones: " + ", ".join(
                              f"{k} {n}" for k, n in sorted(self.released.items()))
                          if self.released else "")
        if self.creeps:
            self.log.info("world: stepped %d times while waiting for a stream that had "
                          "answered its device's last bytes", self.creeps)
        if self.holds_n:
            on = time.monotonic() - self._held_since if self._held_since is not None else 0.0
            self.log.info("world: held at 1x by %d jobs, %.1f s of wall time; %d lapsed",
                          self.holds_n, self.held_wall_s + on, self.lapsed_n)
        self._wake.set()
        self._publish_tick(running=False)
        self._close_servers()


OPERATOR = WorldOp
