"""Motor bridge operator: thrust commands to the motor controller, its telemetry back.

Inputs:  cmd/thrusters (ThrusterCommand) -> ``$POTHR`` line on the serial port
Outputs: sensor/thrusters (ThrusterStatus) from ``$POESC`` lines, at most every
         status_period_s (0: every batch),
         sensor/battery (Battery) from ``$POBAT`` lines, at most every battery_period_s
Parameters: ThrustersParams (port URL or replay file, baud, n_thrusters,
            max_thrust_n: commands are clamped to +-max, status_period_s,
            battery_period_s: mission seconds). ``n_thrusters`` and
            ``max_thrust_n`` default to the mission's boat (``mission.boat``:
            its thruster count and strongest limit); set them only for a rig
            that is not the boat (a bench with one motor).

The controller answers every command with one ``$POESC`` per thruster and
one ``$POBAT`` naming the command; a status is published for the newest batch
of each read from the port.
Commands of the wrong length or with non-finite values are dropped and
counted (``rejected``); commands while the port is down are counted (``unsent``).
"""

from __future__ import annotations

import math
from typing import Optional

from oboat.messages import Battery, ThrusterCommand, ThrusterStatus
from oboat.operator import Input, MissionContext, Output
from operators.declared import boat_of

from .proprietary import BatteryTelemetry, EscTelemetry, build_pothr
from .stream import NmeaPortOperator, NmeaPortParams


class ThrustersParams(NmeaPortParams, frozen=True, forbid_unknown_fields=True):
    port: str = "socket://127.0.0.1:5604"
    baud: int = 115200
    # None: the mission's boat (operators.domain.boat).
    n_thrusters: Optional[int] = None
    max_thrust_n: Optional[float] = None
    battery_period_s: float = 1.0  # mission time between Battery messages
    #: Mission time between ThrusterStatus messages; 0 publishes the answer to every command.
    status_period_s: float = 0.0

    def __post_init__(self):
        super().__post_init__()
        for k in ("battery_period_s", "status_period_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be a time >= 0 s, got {v}")
        if self.n_thrusters is not None and not 1 <= self.n_thrusters <= 16:
            raise ValueError(f"n_thrusters must be 1..16, got {self.n_thrusters}")
        if self.max_thrust_n is not None and not (math.isfinite(self.max_thrust_n)
                                                  and self.max_thrust_n > 0):
            raise ValueError(f"max_thrust_n must be > 0, got {self.max_thrust_n}")


def _thrusters_of(params: ThrustersParams, mission: MissionContext) -> tuple[int, float]:
    """(thruster count, clamp N): the parameters, else the mission's boat."""
    if params.n_thrusters is not None and params.max_thrust_n is not None:
        return params.n_thrusters, params.max_thrust_n
    boat = boat_of(mission)
    n = params.n_thrusters if params.n_thrusters is not None else len(boat.thrusters)
    limit = params.max_thrust_n if params.max_thrust_n is not None else max(
        max(t.max_thrust_n, -t.min_thrust_n) for t in boat.thrusters)
    return n, limit


class Thrusters(NmeaPortOperator):
    Params = ThrustersParams
    inputs = {"cmd": Input("cmd/thrusters", ThrusterCommand)}
    outputs = {"status": Output("sensor/thrusters", ThrusterStatus),
               "battery": Output("sensor/battery", Battery)}

    @classmethod
    def check(cls, params: ThrustersParams, mission: MissionContext) -> None:
        super().check(params, mission)
        _thrusters_of(params, mission)

    def start(self) -> None:
        self.n_thrusters, self.max_thrust_n = _thrusters_of(self.params, self.mission)
        n = self.n_thrusters
        self.rpm = [math.nan] * n
        self.current_a = [math.nan] * n
        self.voltage_v = [math.nan] * n
        self.seq = 0
        self.rejected = 0
        self.unsent = 0
        # Recent commands by sequence number: a telemetry batch names the
        # command it answers, so failure detection compares like with like.
        self.sent: dict[int, list[float]] = {}
        self.last_battery_t = -math.inf
        self.last_status_t = -math.inf
        self.pending = None  # (BatteryTelemetry, ThrusterStatus) of the newest batch
        self.unmatched = 0  # telemetry naming a command we do not know
        super().start()

    def on_cmd(self, msg: ThrusterCommand) -> None:
        n, limit = self.n_thrusters, self.max_thrust_n
        if len(msg.thrust_n) != n or not all(math.isfinite(t) for t in msg.thrust_n):
            self.rejected += 1
            self.log.warning("dropped thruster command %s (expected %d finite values)",
                             msg.thrust_n, n)
            return
        thrust = [max(-limit, min(limit, t)) for t in msg.thrust_n]
        if self.port is None:
            self.unsent += 1
            return
        self.seq += 1
        try:
            self.port.write(build_pothr(self.seq, thrust))
            self.sent[self.seq] = thrust
            self.sent.pop(self.seq - 256, None)
        except Exception as exc:  # noqa: BLE001 - the read loop reconnects
            self.unsent += 1
            self.log.warning("cannot send thrust: %s", exc)

    def handle(self, rec) -> None:
        if isinstance(rec, EscTelemetry):
            if rec.index < self.n_thrusters:
                self.rpm[rec.index] = rec.rpm
                self.current_a[rec.index] = rec.current_a
                self.voltage_v[rec.index] = rec.voltage_v
            else:
                self.rejected += 1
        elif isinstance(rec, BatteryTelemetry):
            volts = [v for v in self.voltage_v if not math.isnan(v)]
            answered = self.sent.get(rec.seq, []) if rec.seq is not None else []
            if rec.seq is not None and not answered:
                self.unmatched += 1
                if self.unmatched % 100 == 1:
                    self.log.warning("telemetry answers command %d, not among the last sent "
                                     "(now %d); %d so far", rec.seq, self.seq, self.unmatched)
            # Only the newest batch of a read chunk is published: when the link
            # delivers a backlog, older telemetry is stale news.
            self.pending = (rec, ThrusterStatus(
                boat=self.boat, t=self.now(), rpm=list(self.rpm), current_a=list(self.current_a),
                voltage_v=sum(volts) / len(volts) if volts else None, commanded_n=answered))

    def end_of_chunk(self) -> None:
        if self.pending is None:
            return
        rec, status = self.pending
        self.pending = None
        if status.t - self.last_status_t >= self.params.status_period_s:
            self.last_status_t = status.t
            self.publish("status", status)
        # The pack changes slowly: one Battery a second is plenty.
        if status.t - self.last_battery_t >= self.params.battery_period_s:
            self.last_battery_t = status.t
            self.publish("battery", Battery(boat=self.boat, t=status.t, voltage_v=rec.voltage_v,
                                            energy_wh=rec.energy_wh, capacity_wh=rec.capacity_wh))


OPERATOR = Thrusters
