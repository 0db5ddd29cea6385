"""Ping2 echosounder driver (Blue Robotics, Ping1D protocol): profiles -> Depth + EchoPing.

Inputs:  (none)
Outputs: sensor/sonar (Depth | EchoPing): per profile, the distance (m below
         the transducer, with the device's confidence) when its confidence
         is at least ``min_confidence_pct``, and the 200-bin profile as an
         echogram column from the surface (dB re full scale, receiver gain
         removed; operators.sensors.ping1d). Fish are detected from these
         pings by the habitat operator's detector (operators.habitat.detect).
Parameters: Ping2Params (port URL, baud, min_confidence_pct, db_per_count,
            transducer_depth_m, bin_m, restart_s, read_timeout_s, reconnect_s);
            the transducer's depth is the mission's boat's (``mission.boat``,
            ``sensors.sounder.depth_m``) unless ``transducer_depth_m`` says.

On connect the driver sends ``continuous_start`` for ``profile`` (1300);
when no profile came for ``restart_s`` of mission time it sends it again
(``counts["restarts"]``). Frames with bad checksums etc. are dropped and
counted (``framer.dropped``).
"""

from __future__ import annotations

from typing import Optional, Union

import msgspec

from oboat.messages import Depth, EchoPing
from oboat.operator import MissionContext, Operator, Output
from operators.declared import boat_of

from . import ping1d
from .serialport import open_serial
from .stream import PortOwner


class Ping2Params(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    port: str = "socket://127.0.0.1:5603"
    baud: int = 115200
    min_confidence_pct: float = 50.0
    db_per_count: float = ping1d.DB_PER_COUNT
    #: The transducer's depth below the waterline, m; None: the mission's boat's
    #: (``sensors.sounder.depth_m``, docs/boat.md).
    transducer_depth_m: Optional[float] = None
    #: Echogram bins of the published pings, m (each profile is resampled onto them:
    #: its own bins change with the range).
    bin_m: float = 0.1
    restart_s: float = 5.0  # mission s without a profile before continuous_start is resent
    read_timeout_s: float = 0.1
    reconnect_s: float = 1.0

    def __post_init__(self):
        if not self.port:
            raise ValueError("set `port` (a serial URL)")
        if self.baud <= 0:
            raise ValueError(f"baud must be > 0, got {self.baud}")
        if not 0 <= self.min_confidence_pct <= 100:
            raise ValueError(f"min_confidence_pct must be in [0, 100], got {self.min_confidence_pct}")
        if not self.db_per_count > 0:
            raise ValueError(f"db_per_count must be > 0, got {self.db_per_count}")
        if not self.bin_m > 0:
            raise ValueError(f"bin_m must be > 0, got {self.bin_m}")
        if self.transducer_depth_m is not None and self.transducer_depth_m < 0:
            raise ValueError("transducer_depth_m must be >= 0")
        if not (self.restart_s > 0 and self.reconnect_s > 0):
            raise ValueError("restart_s and reconnect_s must be > 0")
        if not 0 < self.read_timeout_s <= 0.2:
            raise ValueError("read_timeout_s must be in (0, 0.2] so that stop is noticed")


class Ping2Reader:
    """Ping1D messages -> ``Depth`` / ``EchoPing`` (pure; the operator and ``oboat decode``).

    ``counts``: ``low_confidence`` (distance not published), ``bad_profile``
    (no samples, zero range, unknown gain), ``nack`` (the device refused a request).
    A ``distance`` message gives a Depth only until a profile has been seen
    (both describe the same ping).
    """

    def __init__(self, min_confidence_pct: float = 50.0, db_per_count: float = ping1d.DB_PER_COUNT,
                 transducer_depth_m: float = 0.0, bin_m: float = 0.1):
        self.min_confidence_pct = min_confidence_pct
        self.db_per_count = db_per_count
        self.transducer_depth_m = transducer_depth_m
        self.bin_m = bin_m
        self.seen_profile = False
        self.counts = {"low_confidence": 0, "bad_profile": 0, "nack": 0}

    def feed(self, msg: ping1d.Ping1dMessage, boat: str, t: float) -> list:
        f = msg.fields
        if msg.message_id == ping1d.PROFILE:
            try:
                p = ping1d.profile_to_ping(f, self.db_per_count, self.transducer_depth_m, self.bin_m)
            except ValueError:
                self.counts["bad_profile"] += 1
                return []
            self.seen_profile = True
            out = self._depth(p.distance_m, p.confidence_pct, boat, t)
            return out + [EchoPing(boat=boat, t=t, bin_m=p.bin_m, amplitude_db=p.amplitude_db)]
        if msg.message_id in (ping1d.DISTANCE, ping1d.DISTANCE_SIMPLE) and not self.seen_profile:
            return self._depth(f["distance"] / 1000.0, f["confidence"], boat, t)
        if msg.name == "nack":
            self.counts["nack"] += 1
        return []

    def _depth(self, distance_m: float, confidence: float, boat: str, t: float) -> list:
        if confidence < self.min_confidence_pct or distance_m <= 0:
            self.counts["low_confidence"] += 1
            return []
        return [Depth(boat=boat, t=t, depth_m=distance_m, confidence_pct=float(confidence))]


class Ping2(PortOwner, Operator):
    Params = Ping2Params
    outputs = {"sonar": Output("sensor/sonar", Union[Depth, EchoPing])}

    @classmethod
    def check(cls, params: Ping2Params, mission: MissionContext) -> None:
        if params.transducer_depth_m is None:
            boat_of(mission)  # the boat file gives the depth: it must load

    def start(self) -> None:
        p = self.params
        self.framer = ping1d.Ping1dFramer()
        depth_m = p.transducer_depth_m
        if depth_m is None:
            depth_m = boat_of(self.mission).sensors.sounder.depth_m
        self.reader = Ping2Reader(p.min_confidence_pct, p.db_per_count, depth_m, p.bin_m)
        self.counts = {"reconnects": 0, "restarts": 0}
        self.port = None
        self._last_profile_s = self.now()
        self.background(self.read_loop)

    def read_loop(self) -> None:
        p = self.params
        while not self.stopping:
            if self.port is None and not self._open():
                if not self.sleep(p.reconnect_s):
                    return
                continue
            if self.now() - self._last_profile_s > p.restart_s:
                self.counts["restarts"] += 1
                if not self._start_stream():
                    continue
            data = self._read()
            if data:
                self._feed(data)

    def _open(self) -> bool:
        try:
            port = open_serial(self.params.port, self.params.baud, self.params.read_timeout_s)
        except Exception as exc:  # noqa: BLE001 - serial raises many types
            self.counts["reconnects"] += 1
            self.log.warning("cannot open %s: %s", self.params.port, exc)
            return False
        with self.lock:
            self.port = port
        return self._start_stream()

    def _start_stream(self) -> bool:
        """Ask for profiles after every ping; False when the link was lost."""
        self._last_profile_s = self.now()
        try:
            self.port.write(ping1d.build_continuous_start(ping1d.PROFILE))
        except Exception as exc:  # noqa: BLE001 - link lost: reopen
            self.log.warning("%s: %s; reconnecting", self.params.port, exc)
            self.counts["reconnects"] += 1
            self._close_port()
            return False
        return True

    def _feed(self, data: bytes) -> None:
        with self.lock:
            for m in self.framer.feed(data):
                if m.message_id == ping1d.PROFILE:
                    self._last_profile_s = self.now()
                for msg in self.reader.feed(m, self.boat, self.now()):
                    self.publish("sonar", msg)


OPERATOR = Ping2
