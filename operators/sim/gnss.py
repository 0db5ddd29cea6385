"""GNSS error model of the simulated receiver.

Position error = a slowly wandering bias (first-order Gauss-Markov per axis,
``bias_sd_m``, correlation time ``bias_tau_s``: the multipath/ionosphere error
of a consumer receiver) + white jitter (``white_sd_m``). Drop-outs start at a
Poisson rate and last ``dropout_s``; during one the receiver reports no fix.
The process advances exactly for whatever time passed since the last query.
"""

from __future__ import annotations

import math
from typing import Optional

import msgspec
import numpy as np


class GpsNoiseParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """GNSS error parameters.

    Parameters
    ----------
    bias_sd_m, bias_tau_s : float
        Wandering error per axis (m) and its correlation time (s).
    white_sd_m : float
        Fix-to-fix jitter per axis, m.
    dropouts_per_h : float
        Rate at which outages start, per hour of mission time (0 = never).
    dropout_s : float
        Length of an outage, s.
    hdop : float
        Reported HDOP with a good fix.
    sats : int
        Reported satellites in use.
    """

    bias_sd_m: float = 1.5
    bias_tau_s: float = 60.0
    white_sd_m: float = 0.6
    dropouts_per_h: float = 0.0
    dropout_s: float = 5.0
    hdop: float = 0.9
    sats: int = 11

    def __post_init__(self):
        for k in ("bias_sd_m", "white_sd_m", "dropouts_per_h"):
            if getattr(self, k) < 0:
                raise ValueError(f"GpsNoiseParams.{k} must be >= 0")
        if not (self.bias_tau_s > 0 and self.dropout_s > 0 and self.hdop > 0):
            raise ValueError("bias_tau_s, dropout_s and hdop must be > 0")


class GpsNoise:
    """Error process of one receiver."""

    def __init__(self, params: GpsNoiseParams, rng: np.random.Generator):
        self.params = params
        self._rng = rng
        self._t = 0.0
        self._bias = rng.normal(0.0, params.bias_sd_m, 2)
        self._outage_until = -math.inf
        self._next_outage = self._draw_gap(0.0)

    def _draw_gap(self, t: float) -> float:
        rate = self.params.dropouts_per_h / 3600.0
        return t + self._rng.exponential(1.0 / rate) if rate > 0 else math.inf

    def error_en(self, t_s: float) -> Optional[tuple[float, float]]:
        """Position error (east, north) metres at ``t_s``; None during a drop-out."""
        p = self.params
        dt = t_s - self._t
        if dt > 0:
            a = math.exp(-dt / p.bias_tau_s)
            self._bias = a * self._bias + math.sqrt(1 - a * a) * self._rng.normal(0, p.bias_sd_m, 2)
            self._t = t_s
        while t_s >= self._next_outage:
            self._outage_until = self._next_outage + p.dropout_s
            self._next_outage = self._draw_gap(self._outage_until)
        if t_s < self._outage_until:
            return None
        w = self._rng.normal(0.0, p.white_sd_m, 2)
        return (float(self._bias[0] + w[0]), float(self._bias[1] + w[1]))
