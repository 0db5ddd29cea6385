"""Water-quality fields of the simulated lake: smooth, seeded, slowly drifting.

Each parameter is built from unit random fields (:class:`RandomField`, a
length scale of tens of metres) with physically plausible couplings, then
squashed smoothly into its range (``mid + half * tanh(x / half)``: smooth,
monotonic, never outside the range):

- temperature 14-24 C: a field plus a small diurnal swing (peak 15:00);
- dissolved oxygen 4-12 mg/L: the saturation value at the local temperature
  (falls with temperature, Benson-Krause fit) times a saturation-fraction field;
- pH 6.5-8.5: a field plus a photosynthesis term that rises with the oxygen
  anomaly (algae raise both DO and pH);
- turbidity 1-50 NTU: log-normal field;
- TDS 50-500 ppm: a field partly correlated with turbidity; EC = TDS / 0.54
  (the Atlas Scientific EZO-EC default TDS factor).

Time ``t_s`` is mission seconds; ``t = 0`` is taken as 09:00 local time for
the diurnal term.
"""

from __future__ import annotations

import msgspec
import numpy as np

from .randomfield import RandomField

#: Ranges of the fields, (low, high), in their units.
RANGES = {
    "ph": (6.5, 8.5),
    "temp_c": (14.0, 24.0),
    "do_mgl": (4.0, 12.0),
    "turbidity_ntu": (1.0, 50.0),
    "tds_ppm": (50.0, 500.0),
}
#: TDS (ppm) = EC (uS/cm) * this (Atlas EZO-EC default).
TDS_FACTOR = 0.54
_DAY_S = 86400.0
_T0_HOUR = 9.0


def _squash(x, lo: float, hi: float):
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return mid + half * np.tanh((x - mid) / half)


def do_saturation_mgl(temp_c):
    """Oxygen solubility in fresh water at sea level, mg/L (polynomial fit, 0-30 C)."""
    t = np.asarray(temp_c, dtype=float)
    return 14.62 - 0.3898 * t + 0.006969 * t**2 - 5.897e-5 * t**3


class FieldParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the water fields.

    Parameters
    ----------
    length_m : float
        Correlation length of the spatial fields, metres.
    drift_period_s : float
        Typical period of the slow drift, seconds. Each Fourier feature's phase
        moves at a rate drawn from N(0, 2 pi / period), so the spatial pattern
        at t keeps a correlation of about exp(-(2 pi t / period)^2 / 2) with
        the one at 0: with 24 h, 0.97 after an hour (a survey sees a nearly
        frozen pattern) and 0.6 after six. (3 h, the first default, left
        -0.15 for temperature after 40 min: the fish, placed on the t = 0
        pattern, no longer matched what the boat measured.)
    diurnal_amp_c : float
        Half the day/night temperature swing, C.
    """

    length_m: float = 45.0
    drift_period_s: float = 24 * 3600.0
    diurnal_amp_c: float = 0.8

    def __post_init__(self):
        if not self.length_m > 0:
            raise ValueError(f"length_m must be > 0, got {self.length_m}")
        if not self.drift_period_s > 0:
            raise ValueError(f"drift_period_s must be > 0, got {self.drift_period_s}")


class WaterFields:
    """The lake's water-quality fields.

    Parameters
    ----------
    params : FieldParams
    seed : int
    """

    names = ("ph", "temp_c", "do_mgl", "turbidity_ntu", "tds_ppm")

    def __init__(self, params: FieldParams = FieldParams(), seed: int = 0):
        self.params = params
        rng = np.random.default_rng([seed, 0xF1E1D])
        mk = lambda scale=1.0: RandomField(rng, params.length_m * scale,  # noqa: E731
                                           drift_period_s=params.drift_period_s)
        self._temp = mk(1.3)
        self._dosat = mk(0.8)
        self._ph = mk(1.0)
        self._turb = mk(0.7)
        self._tds = mk(1.5)

    def sample(self, east_m, north_m, t_s=0.0) -> dict[str, np.ndarray]:
        """Water values at points (east/north metres) and mission time (s).

        Returns
        -------
        dict
            ``ph``, ``temp_c``, ``do_mgl``, ``turbidity_ntu``, ``tds_ppm``,
            ``ec_us_cm``: arrays of the broadcast shape of the inputs.
        """
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        t = np.asarray(t_s, dtype=float)
        hour = _T0_HOUR + t / 3600.0
        diurnal = self.params.diurnal_amp_c * np.cos(2 * np.pi * (hour - 15.0) / 24.0)
        temp = _squash(19.0 + 2.0 * self._temp(e, n, t) + diurnal, *RANGES["temp_c"])
        sat_frac = 0.88 + 0.12 * self._dosat(e, n, t)
        do = _squash(do_saturation_mgl(temp) * sat_frac, *RANGES["do_mgl"])
        do_anom = (sat_frac - 0.88) / 0.12
        ph = _squash(7.45 + 0.3 * self._ph(e, n, t) + 0.2 * do_anom, *RANGES["ph"])
        zt = self._turb(e, n, t)
        turb = _squash(np.exp(np.log(8.0) + 0.75 * zt), *RANGES["turbidity_ntu"])
        tds = _squash(260.0 + 70.0 * self._tds(e, n, t) + 30.0 * zt, *RANGES["tds_ppm"])
        out = {"ph": ph, "temp_c": temp, "do_mgl": do, "turbidity_ntu": turb, "tds_ppm": tds,
               "ec_us_cm": tds / TDS_FACTOR}
        shape = np.broadcast_shapes(e.shape, n.shape, t.shape)
        return {k: np.broadcast_to(v, shape).copy() if np.shape(v) != shape else v
                for k, v in out.items()}
