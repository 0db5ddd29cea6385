"""Battery and ESC telemetry models of the simulated boat.

The battery is a 4S lithium pack: open-circuit voltage from the state of
charge (a piecewise-linear cell curve), minus an internal-resistance sag at
the present current. The ESC model gives rpm ~ sign(T) sqrt(|T|) and the
current from each thruster's electrical power; a failed thruster shows 0 rpm
and only the ESC's idle current while it is commanded.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from operators.domain.boat import BatteryPack, Boat

from .dynamics import effective_thrust_n

#: Cell open-circuit voltage (V) at these states of charge (LiPo, typical curve).
_SOC = np.array([0.0, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 0.9, 1.0])
_CELL_V = np.array([3.3, 3.5, 3.6, 3.7, 3.78, 3.85, 3.97, 4.06, 4.2])


class Battery(msgspec.Struct):
    """State of the boat's battery pack (its figures: ``BatteryPack`` of the boat description).

    Parameters
    ----------
    capacity_wh : float
        Usable energy when full, Wh.
    cells : int
        Cells in series.
    resistance_ohm : float
        Pack internal resistance, ohm.
    energy_wh : float
        Energy left, Wh (starts full when negative/omitted).
    drawn_wh : float
        Energy drawn so far, Wh.
    """

    capacity_wh: float
    cells: int
    resistance_ohm: float
    energy_wh: float = -1.0
    drawn_wh: float = 0.0

    @classmethod
    def full(cls, pack: BatteryPack, capacity_wh: float | None = None) -> "Battery":
        """A full battery of ``pack``; ``capacity_wh`` overrides the pack's capacity."""
        return cls(capacity_wh=pack.capacity_wh if capacity_wh is None else capacity_wh,
                   cells=pack.cells, resistance_ohm=pack.resistance_ohm)

    def __post_init__(self):
        if not self.capacity_wh > 0:
            raise ValueError(f"capacity_wh must be > 0, got {self.capacity_wh}")
        if self.cells < 1:
            raise ValueError(f"cells must be >= 1, got {self.cells}")
        if self.energy_wh < 0:
            self.energy_wh = self.capacity_wh
        self.energy_wh = min(self.energy_wh, self.capacity_wh)

    @property
    def soc(self) -> float:
        """State of charge, 0..1."""
        return self.energy_wh / self.capacity_wh

    def open_circuit_v(self) -> float:
        """Pack voltage at rest, V."""
        return float(self.cells * np.interp(self.soc, _SOC, _CELL_V))

    def voltage_v(self, power_w: float = 0.0) -> float:
        """Terminal voltage while delivering ``power_w``, V (resistive sag)."""
        v0 = self.open_circuit_v()
        i = current_a(power_w, v0)
        return max(0.0, v0 - i * self.resistance_ohm)

    def drain(self, power_w: float, dt_s: float) -> float:
        """Draw ``power_w`` for ``dt_s`` s; returns the energy actually taken, Wh.

        An empty battery delivers nothing more (energy never goes negative).
        """
        want = max(0.0, power_w) * dt_s / 3600.0
        got = min(want, self.energy_wh)
        self.energy_wh -= got
        self.drawn_wh += got
        return got

    @property
    def empty(self) -> bool:
        return self.energy_wh <= 0.0


def current_a(power_w: float, voltage_v: float) -> float:
    """Current for a power at a voltage, A (0 when there is no voltage)."""
    return power_w / voltage_v if voltage_v > 1e-6 else 0.0


class EscModel(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """ESC telemetry model.

    Parameters
    ----------
    rpm_per_sqrt_n : float
        rpm = this * sign(T) * sqrt(|T|) (about 2500 rpm at 20 N).
    idle_current_a : float
        Current an armed ESC draws with its motor stopped, A.
    """

    rpm_per_sqrt_n: float = 560.0
    idle_current_a: float = 0.05


def esc_telemetry(thrust_cmd_n, boat: Boat, failed, voltage_v: float,
                  esc: EscModel = EscModel()) -> tuple[np.ndarray, np.ndarray]:
    """rpm and current per thruster for a command.

    Parameters
    ----------
    thrust_cmd_n : array-like
        Commanded thrust per thruster, N.
    boat : Boat
        Thrusters, their limits and power figures.
    failed : iterable of int
        Failed thrusters (0 rpm, idle current, whatever the command).
    voltage_v : float
        Battery voltage, V.

    Returns
    -------
    rpm, current_a : ndarray
    """
    # Plain floats: a few thrusters, every ESC report (numpy's per-call overhead
    # dominated); the same operations as thruster_power_w and the array form.
    t = effective_thrust_n(thrust_cmd_n, boat, failed).tolist()
    k_fwd = boat.power.coeff_w_per_n15
    k_rev = k_fwd * boat.power.reverse_factor
    rpm = [esc.rpm_per_sqrt_n * (1.0 if x > 0 else -1.0 if x < 0 else 0.0) * math.sqrt(abs(x))
           for x in t]
    amps = [current_a((k_rev if x < 0 else k_fwd) * abs(x) ** 1.5, voltage_v)
            + esc.idle_current_a for x in t]
    return np.array(rpm), np.array(amps)
