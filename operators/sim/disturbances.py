"""Environmental disturbances: water current and wind.

- Current: a uniform part plus an optional spatially varying, divergence-free
  part (the curl of a smooth random stream function), so eddies neither
  create nor swallow water.
- Wind: a uniform mean plus gusts, an Ornstein-Uhlenbeck process per
  component, advanced exactly for any time step.

Vectors are (north, east) m/s; the wind vector is where the air moves *to*.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from .randomfield import RandomField


class CurrentParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Current over the lake.

    Parameters
    ----------
    uniform_ne_mps : (float, float)
        Uniform current, north/east m/s.
    eddy_mps : float
        Typical speed of the spatially varying part, m/s (0 = none).
    eddy_length_m : float
        Size of the eddies, metres.
    """

    uniform_ne_mps: tuple[float, float] = (0.0, 0.0)
    eddy_mps: float = 0.0
    eddy_length_m: float = 60.0

    def __post_init__(self):
        if self.eddy_mps < 0 or not self.eddy_length_m > 0:
            raise ValueError("eddy_mps must be >= 0 and eddy_length_m > 0")
        if math.hypot(*self.uniform_ne_mps) > 3.0:
            raise ValueError("uniform current faster than 3 m/s is not a lake")


class WindParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Wind over the lake.

    Parameters
    ----------
    mean_ne_mps : (float, float)
        Mean wind, north/east m/s (towards).
    gust_sd_mps : float
        Standard deviation of the gusts per component, m/s.
    gust_tau_s : float
        Correlation time of the gusts, s.
    """

    mean_ne_mps: tuple[float, float] = (0.0, 0.0)
    gust_sd_mps: float = 0.0
    gust_tau_s: float = 20.0

    def __post_init__(self):
        if self.gust_sd_mps < 0 or not self.gust_tau_s > 0:
            raise ValueError("gust_sd_mps must be >= 0 and gust_tau_s > 0")


class Current:
    """Water current field (north/east m/s at points)."""

    def __init__(self, params: CurrentParams = CurrentParams(), seed: int = 0):
        self.params = params
        self._psi = (RandomField(np.random.default_rng([seed, 0xC0]), params.eddy_length_m, 32)
                     if params.eddy_mps > 0 else None)

    def at(self, east_m, north_m) -> tuple[np.ndarray, np.ndarray]:
        """Current (north, east) m/s at points."""
        un, ue = self.params.uniform_ne_mps
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        if self._psi is None:
            return np.full(e.shape, un), np.full(e.shape, ue)
        h = 0.5
        k = self.params.eddy_mps * self.params.eddy_length_m
        # v = curl(psi): north = -d psi/d east, east = d psi/d north (divergence-free).
        dpsi_de = (self._psi(e + h, n) - self._psi(e - h, n)) / (2 * h)
        dpsi_dn = (self._psi(e, n + h) - self._psi(e, n - h)) / (2 * h)
        return un - k * dpsi_de, ue + k * dpsi_dn


class Wind:
    """Gusty wind; :meth:`at` advances the gust process to the asked time."""

    def __init__(self, params: WindParams = WindParams(), seed: int = 0):
        self.params = params
        self._rng = np.random.default_rng([seed, 0x1D])
        self._t = 0.0
        self._gust = self._rng.normal(0.0, params.gust_sd_mps, 2) if params.gust_sd_mps else np.zeros(2)

    def at(self, t_s: float) -> tuple[float, float]:
        """Wind (north, east) m/s at mission time ``t_s`` (never steps backwards)."""
        p = self.params
        dt = t_s - self._t
        if dt > 0 and p.gust_sd_mps > 0:
            a = math.exp(-dt / p.gust_tau_s)
            self._gust = a * self._gust + math.sqrt(1 - a * a) * self._rng.normal(0, p.gust_sd_mps, 2)
        self._t = max(self._t, t_s)
        return (p.mean_ne_mps[0] + float(self._gust[0]), p.mean_ne_mps[1] + float(self._gust[1]))
