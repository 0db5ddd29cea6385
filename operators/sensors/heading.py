"""Heading operator: NMEA HDT / HDG / HDM / THS / $PASHR (+ ROT, VHW) -> Heading.

Inputs:  (none)
Outputs: sensor/heading (Heading), one per heading sentence, with the latest
         rate of turn (ROT, deg/min -> deg/s) and speed through the water
         (VHW) when received. THS whose mode is not A (autonomous) or E
         (estimated) is dropped and counted in ``invalid``
Parameters: HeadingParams (port URL or replay file, baud, speed factor,
            variation_deg to make magnetic headings true when the sentence lacks it)
"""

from __future__ import annotations

import math
from typing import Optional

from oboat.messages import Heading
from oboat.operator import Output

from .nmea import Hdg, Hdm, Hdt, Pashr, Rot, Ths, Vhw
from .stream import NmeaPortOperator, NmeaPortParams


class HeadingParams(NmeaPortParams, frozen=True, forbid_unknown_fields=True):
    port: str = "socket://127.0.0.1:5602"
    baud: int = 4800
    variation_deg: Optional[float] = None  # + east; applied to HDM and to HDG without variation

    def __post_init__(self):
        super().__post_init__()
        if self.variation_deg is not None and not (
                math.isfinite(self.variation_deg) and abs(self.variation_deg) <= 90.0):
            raise ValueError(f"variation_deg must be within +-90, got {self.variation_deg}")


class HeadingReader:
    """Heading sentences -> ``Heading`` messages (pure; the operator and ``oboat decode``).

    ``variation_deg`` (+ east) makes HDM, and HDG without variation, true.
    ``invalid`` counts THS not A/E and $PASHR without a true heading.
    """

    def __init__(self, variation_deg: Optional[float] = None):
        self.variation_deg = variation_deg
        self.rate_dps: Optional[float] = None
        self.water_speed_mps: Optional[float] = None
        self.invalid = 0

    def feed(self, rec, boat: str, t: float) -> Optional[Heading]:
        """The Heading a record gives, or None (rate/speed records update the state)."""
        var = self.variation_deg
        if isinstance(rec, Rot):
            self.rate_dps = rec.rate_dpm / 60.0 if rec.valid and rec.rate_dpm is not None else None
            return None
        if isinstance(rec, Vhw):
            self.water_speed_mps = rec.speed_mps
            return None
        if isinstance(rec, Hdt):
            heading, true = rec.heading_deg, True
        elif isinstance(rec, Ths):
            if rec.mode not in ("A", "E"):
                self.invalid += 1  # manual, simulator or not valid
                return None
            heading, true = rec.heading_deg, True
        elif isinstance(rec, Pashr):
            if not rec.true:
                self.invalid += 1
                return None
            heading, true = rec.heading_deg, True
        elif isinstance(rec, Hdg):
            if rec.true_heading_deg is not None:
                heading, true = rec.true_heading_deg, True
            elif rec.heading_deg is not None and var is not None:
                heading, true = rec.heading_deg + (rec.deviation_deg or 0.0) + var, True
            elif rec.heading_deg is not None:
                heading, true = rec.heading_deg + (rec.deviation_deg or 0.0), False
            else:
                return None
        elif isinstance(rec, Hdm):
            if rec.heading_deg is None:
                return None
            heading, true = (rec.heading_deg + var, True) if var is not None else (rec.heading_deg, False)
        else:
            return None
        if heading is None:
            return None
        return Heading(boat=boat, t=t, heading_deg=heading % 360.0, rate_dps=self.rate_dps,
                       true=true, water_speed_mps=self.water_speed_mps)


class HeadingOp(NmeaPortOperator):
    Params = HeadingParams
    outputs = {"heading": Output("sensor/heading", Heading)}

    def start(self) -> None:
        self.reader = HeadingReader(self.params.variation_deg)
        super().start()

    @property
    def invalid(self) -> int:
        return self.reader.invalid

    def handle(self, rec) -> None:
        msg = self.reader.feed(rec, self.boat, self.now())
        if msg is not None:
            self.publish("heading", msg)


OPERATOR = HeadingOp
