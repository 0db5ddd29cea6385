"""Sonar operator: DBT/DPT depth, MTW water temperature, Oboat's $POFSH fish
detections and $POECH echogram pings.

Inputs:  (none)
Outputs: sensor/sonar (Depth | FishEvent | EchoPing)
Parameters: SonarParams (port URL or replay file, baud, speed factor)

Depth is below the transducer. When the sounder sends DPT, DBT is ignored
(both describe the same ping); MTW's temperature rides on the next Depth.
"""

from __future__ import annotations

from typing import Optional, Union

from oboat.messages import Depth, EchoPing, FishEvent
from oboat.operator import Output

from .nmea import Dbt, Dpt, Mtw
from .proprietary import FishMark, Ping
from .stream import NmeaPortOperator, NmeaPortParams


class SonarParams(NmeaPortParams, frozen=True, forbid_unknown_fields=True):
    port: str = "socket://127.0.0.1:5603"
    baud: int = 4800


class SonarReader:
    """Sounder sentences -> ``Depth`` / ``FishEvent`` / ``EchoPing`` (pure; the
    operator and ``oboat decode``)."""

    def __init__(self):
        self.water_temp_c: Optional[float] = None
        self.seen_dpt = False

    def feed(self, rec, boat: str, t: float):
        """The message a record gives, or None."""
        if isinstance(rec, Mtw):
            self.water_temp_c = rec.temp_c
        elif isinstance(rec, Dpt):
            self.seen_dpt = True
            return self._depth(rec.depth_m, boat, t)
        elif isinstance(rec, Dbt) and not self.seen_dpt:
            depth = rec.depth_m
            if depth is None and rec.depth_ft is not None:
                depth = rec.depth_ft * 0.3048
            return self._depth(depth, boat, t)
        elif isinstance(rec, FishMark):
            return FishEvent(boat=boat, t=t, depth_m=rec.depth_m, strength_db=rec.strength_db,
                             source="sonar")
        elif isinstance(rec, Ping):
            return EchoPing(boat=boat, t=t, bin_m=rec.bin_m, amplitude_db=rec.amplitude_db)
        return None

    def _depth(self, depth_m: Optional[float], boat: str, t: float) -> Optional[Depth]:
        if depth_m is None or depth_m < 0:
            return None  # no bottom lock
        return Depth(boat=boat, t=t, depth_m=depth_m, water_temp_c=self.water_temp_c)


class Sonar(NmeaPortOperator):
    Params = SonarParams
    outputs = {"sonar": Output("sensor/sonar", Union[Depth, FishEvent, EchoPing])}

    def start(self) -> None:
        self.reader = SonarReader()
        super().start()

    def handle(self, rec) -> None:
        msg = self.reader.feed(rec, self.boat, self.now())
        if msg is not None:
            self.publish("sonar", msg)


OPERATOR = Sonar
