"""GPS driver operator: NMEA GGA/RMC/GLL/GNS/VTG/GSA/ZDA/GST/PGRME -> merged fixes.

Inputs:  (none)
Outputs: sensor/gps (GpsFix), one per receiver epoch with a position (again
         when late data amends an epoch); ``navigable`` False for simulator
         or manual fixes
Parameters: GpsParams (port URL or replay file, baud, speed factor, conflict_m)

Epochs without a fix (mode 1) are counted in ``no_fix``, not published. An
epoch is published at the learned cycle ender, when a later time arrives, or
when the line stays quiet for one read timeout (``read_timeout_s``).
"""

from __future__ import annotations

from oboat.messages import GpsFix
from oboat.operator import Output

from .nmea import FixMerger, epoch_to_fix
from .stream import NmeaPortOperator, NmeaPortParams


class GpsParams(NmeaPortParams, frozen=True, forbid_unknown_fields=True):
    port: str = "socket://127.0.0.1:5601"
    baud: int = 4800
    conflict_m: float = 1.0  # positions of one epoch further apart are counted as a conflict

    def __post_init__(self):
        super().__post_init__()
        if not self.conflict_m > 0:
            raise ValueError(f"conflict_m must be > 0, got {self.conflict_m}")


class Gps(NmeaPortOperator):
    Params = GpsParams
    outputs = {"fix": Output("sensor/gps", GpsFix, history=10)}

    def start(self) -> None:
        self.merger = FixMerger(self.params.conflict_m)
        self.no_fix = 0
        super().start()

    def handle(self, record) -> None:
        self._publish(self.merger.add(record))

    def end_of_replay(self) -> None:
        self._publish(self.merger.flush())

    def line_idle(self) -> None:
        self._publish(self.merger.flush())

    def _publish(self, epochs) -> None:
        for e in epochs:
            fix = epoch_to_fix(e, self.boat, self.now())
            if fix is None:
                self.no_fix += 1
            else:
                self.publish("fix", fix)


OPERATOR = Gps
