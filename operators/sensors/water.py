"""Water-quality operator: polls the EZO probes and the Modbus turbidity probe.

Inputs:  (none)
Outputs: sensor/water (WaterSample), one per poll with at least one value
Parameters: WaterParams (a URL per probe, "" = not fitted; poll period;
            turbidity Modbus address; or a replay CSV and speed factor)

Each poll reads the RTD temperature first, then pH, DO and EC with
``RT,<temp>`` compensation (no RTD reading: plain ``R``), then turbidity.
Water temperature is the RTD's, else the turbidity probe's. Driver counters
(errors, timeouts, reconnects) are in ``self.probes[...].counts``.

Replay CSV: a header naming ``t_s`` and some of ``ph, temp_c, do_mgl,
turbidity_ntu, tds_ppm, ec_us_cm`` or any other water variable by its
canonical name (into ``WaterSample.extra``), then one row per sample (blank
or NA = None; a bad cell is None and logged with its line; other columns
are logged and ignored); rows are paced by ``t_s`` / speed.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Optional

import msgspec

from oboat.messages import WaterSample
from oboat.operator import MissionContext, Operator, Output

from .ezo import EzoProbe
from .modbus import TurbidityProbe
from .serialport import check_sources

SAMPLE_FIELDS = ("ph", "temp_c", "do_mgl", "turbidity_ntu", "tds_ppm", "ec_us_cm")


class WaterParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    ph_url: str = "socket://127.0.0.1:5610"
    do_url: str = "socket://127.0.0.1:5611"
    ec_url: str = "socket://127.0.0.1:5612"
    rtd_url: str = "socket://127.0.0.1:5613"
    turbidity_url: str = "socket://127.0.0.1:5614"
    ezo_baud: int = 9600
    turbidity_baud: int = 4800
    turbidity_address: int = 1
    period_s: float = 2.0  # mission time between polls
    replay: str = ""
    speed: float = 1.0

    def __post_init__(self):
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"period_s must be > 0, got {self.period_s}")
        if self.ezo_baud <= 0 or self.turbidity_baud <= 0:
            raise ValueError("baud rates must be > 0")
        if not 1 <= self.turbidity_address <= 247:
            raise ValueError(f"turbidity_address must be 1..247, got {self.turbidity_address}")
        if not self.speed > 0:
            raise ValueError(f"speed must be > 0, got {self.speed}")
        if not self.replay and not any((self.ph_url, self.do_url, self.ec_url, self.rtd_url,
                                        self.turbidity_url)):
            raise ValueError("no probe URL and no replay file: nothing to read")


def read_replay_csv(path: str) -> tuple[list[dict[str, Optional[float]]], list[str]]:
    """Rows of a water replay CSV, and one sentence per problem (never raises on a row).

    Blank, ``NA``, ``N/A``, ``NaN``, ``null`` and ``-`` cells are None; a cell
    that is no number is None and reported with its line; a column named
    after another water variable (``salinity_psu``, ``depth_m``: the
    catalogue of :mod:`operators.survey.units`) is kept for
    ``WaterSample.extra``; any other column (``lat``, ``lon``, ...) is
    reported and ignored.
    """
    from operators.survey.tables import MISSING
    from operators.survey.units import VARIABLES

    problems: list[str] = []
    with open(Path(path), newline="") as fh:
        reader = csv.DictReader(fh)
        names = list(reader.fieldnames or ())
        keep = [n for n in names if n == "t_s" or n in SAMPLE_FIELDS or n in VARIABLES]
        ignored = [n for n in names if n not in keep]
        if ignored:
            problems.append(f"{path}: columns {ignored} ignored (not t_s or a water variable)")
        rows = []
        for lineno, row in enumerate(reader, start=2):
            out: dict[str, Optional[float]] = {}
            for k in keep:
                v = row.get(k)
                if v is None or v.strip().lower() in MISSING:
                    out[k] = None
                    continue
                try:
                    out[k] = float(v)
                except ValueError:
                    problems.append(f"{path}:{lineno}: {k} {v!r} is not a number (left missing)")
                    out[k] = None
            rows.append(out)
        return rows, problems


class WaterOp(Operator):
    Params = WaterParams
    outputs = {"water": Output("sensor/water", WaterSample)}

    @classmethod
    def check(cls, params: WaterParams, mission: MissionContext) -> None:
        check_sources(params, ("ph_url", "do_url", "ec_url", "rtd_url", "turbidity_url"))

    def start(self) -> None:
        p = self.params
        self.probes = {}
        for kind in ("rtd", "ph", "do", "ec"):
            url = getattr(p, f"{kind}_url")
            if url:
                self.probes[kind] = EzoProbe(url, kind, baudrate=p.ezo_baud)
        self.turbidity = (TurbidityProbe(p.turbidity_url, address=p.turbidity_address,
                                         baudrate=p.turbidity_baud)
                          if p.turbidity_url else None)
        self.background(self._replay if p.replay else self._poll_loop)

    def poll(self) -> Optional[WaterSample]:
        """Read every fitted probe once (blocking serial I/O)."""
        temp_c = None
        values: dict[str, Optional[float]] = {}
        rtd = self.probes.get("rtd")
        if rtd is not None:
            r = rtd.read()
            temp_c = r.temp_c if r is not None else None
        for kind in ("ph", "do", "ec"):
            probe = self.probes.get(kind)
            r = probe.read(temp_c) if probe is not None else None
            if r is None:
                continue
            if kind == "ph":
                values["ph"] = r.ph
            elif kind == "do":
                values["do_mgl"] = r.do_mgl
            else:
                values["ec_us_cm"], values["tds_ppm"] = r.ec_us_cm, r.tds_ppm
        if self.turbidity is not None:
            t = self.turbidity.read()
            if t is not None:
                values["turbidity_ntu"] = t.turbidity_ntu
                if temp_c is None:
                    temp_c = t.temp_c
        values["temp_c"] = temp_c
        if all(v is None for v in values.values()):
            return None
        return WaterSample(boat=self.boat, t=self.now(), **values)

    def _poll_loop(self) -> None:
        while not self.stopping:
            sample = self.poll()
            if sample is not None:
                self.publish("water", sample)
            if not self.sleep(self.params.period_s):
                return

    def _replay(self) -> None:
        last_t = None
        rows, problems = read_replay_csv(self.params.replay)
        for line in problems:
            self.log.warning("replay: %s", line)
        for row in rows:
            t = row.pop("t_s", None)
            if last_t is not None and t is not None and t > last_t:
                if not self.sleep((t - last_t) / self.params.speed):
                    return
            last_t = t if t is not None else last_t
            if self.stopping:
                return
            values = {k: row.get(k) for k in SAMPLE_FIELDS}
            extra = {k: v for k, v in row.items() if k not in SAMPLE_FIELDS and v is not None}
            if extra or any(v is not None for v in values.values()):
                self.publish("water", WaterSample(boat=self.boat, t=self.now(), extra=extra,
                                                  **values))

    def stop(self) -> None:
        for probe in self.probes.values():
            probe.close()
        if self.turbidity is not None:
            self.turbidity.close()


OPERATOR = WaterOp
