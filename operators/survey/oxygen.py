"""Dissolved oxygen: saturation concentration, % saturation <-> mg/L.

Two published fits of the oxygen solubility of water in equilibrium with
water-saturated air at 1 atm:

- ``"benson_krause"``: Benson & Krause (1984), in mg/L, with the salinity
  term of the USGS (DOTABLES, Office of Water Quality Technical Memorandum
  2011.03) and the same memo's pressure correction (water vapour from
  Green & Carritt 1967). It reproduces the APHA Standard Methods table
  (4500-O) and what sondes use.
- ``"garcia_gordon"``: Garcia & Gordon (1992), their fit of Benson &
  Krause's data in mL/L, times 1.42905 mg/mL (the oxygen density the USGS
  uses); the Garcia & Gordon check value is 6.315 mL/L at 10 °C, S = 35.

Valid for 0-40 °C, salinity 0-40, pressure 0.5-1.1 atm.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Method = Literal["benson_krause", "garcia_gordon"]

#: mg of O2 per mL at STP (USGS).
O2_MG_PER_ML = 1.42905

# Garcia & Gordon (1992), Table 1, fit to Benson & Krause (1984), mL/L.
_GG_A = (2.00907, 3.22014, 4.05010, 4.94457, -2.56847e-1, 3.88767)
_GG_B = (-6.24523e-3, -7.37614e-3, -1.03410e-2, -8.17083e-3)
_GG_C0 = -4.88682e-7
# The same fit in umol/kg (check value 274.610 at 10 °C, S = 35).
_GG_A_UMOLKG = (5.80871, 3.20291, 4.17887, 5.10006, -9.86643e-2, 3.80369)
_GG_B_UMOLKG = (-7.01577e-3, -7.70028e-3, -1.13864e-2, -9.51519e-3)
_GG_C0_UMOLKG = -2.75915e-7


def _garcia_gordon(temp_c, salinity, a, b, c0):
    ts = np.log((298.15 - temp_c) / (273.15 + temp_c))
    lnc = (a[0] + ts * (a[1] + ts * (a[2] + ts * (a[3] + ts * (a[4] + ts * a[5]))))
           + salinity * (b[0] + ts * (b[1] + ts * (b[2] + ts * b[3]))) + c0 * salinity ** 2)
    return np.exp(lnc)


def solubility_gg_ml_l(temp_c, salinity_psu=0.0) -> np.ndarray:
    """Garcia & Gordon (1992) O2 solubility at 1 atm, mL/L."""
    t = np.asarray(temp_c, float)
    return _garcia_gordon(t, np.asarray(salinity_psu, float), _GG_A, _GG_B, _GG_C0)


def solubility_gg_umol_kg(temp_c, salinity_psu=0.0) -> np.ndarray:
    """Garcia & Gordon (1992) O2 solubility at 1 atm, µmol/kg."""
    t = np.asarray(temp_c, float)
    return _garcia_gordon(t, np.asarray(salinity_psu, float), _GG_A_UMOLKG, _GG_B_UMOLKG,
                          _GG_C0_UMOLKG)


def _benson_krause_mgl(temp_c, salinity):
    tk = temp_c + 273.15
    lnc = (-139.34411 + 1.575701e5 / tk - 6.642308e7 / tk**2 + 1.243800e10 / tk**3
           - 8.621949e11 / tk**4 - salinity * (0.017674 - 10.754 / tk + 2140.7 / tk**2))
    return np.exp(lnc)


def _pressure_factor(temp_c, salinity, pressure_atm):
    """USGS/Benson & Krause correction from 1 atm to ``pressure_atm``."""
    tk = temp_c + 273.15
    # Water vapour pressure over (salt) water, atm (Green & Carritt 1967).
    pwv = (1 - 5.37e-4 * salinity) * np.exp(
        18.1973 * (1 - 373.16 / tk) + 3.1813e-7 * (1 - np.exp(26.1205 * (1 - tk / 373.16)))
        - 1.8726e-2 * (1 - np.exp(8.03945 * (1 - 373.16 / tk))) + 5.02802 * np.log(373.16 / tk))
    theta = 9.75e-4 - 1.426e-5 * temp_c + 6.436e-8 * temp_c**2
    p = pressure_atm
    return p * (1 - pwv / p) * (1 - theta * p) / ((1 - pwv) * (1 - theta))


def saturation_mgl(temp_c, salinity_psu=0.0, pressure_atm=1.0,
                   method: Method = "benson_krause") -> np.ndarray:
    """O2 concentration at 100 % saturation, mg/L.

    Parameters
    ----------
    temp_c : array_like
        Water temperature, °C.
    salinity_psu : array_like
        Practical salinity (0 for fresh water).
    pressure_atm : array_like
        Barometric pressure, atm (1 at sea level).
    method : "benson_krause" | "garcia_gordon"
    """
    t = np.asarray(temp_c, float)
    s = np.asarray(salinity_psu, float)
    if method == "benson_krause":
        c = _benson_krause_mgl(t, s)
    elif method == "garcia_gordon":
        c = solubility_gg_ml_l(t, s) * O2_MG_PER_ML
    else:
        raise ValueError(f"unknown method {method!r}")
    p = np.asarray(pressure_atm, float)
    if np.any(p != 1.0):
        c = c * _pressure_factor(t, s, p)
    return c


def mgl_from_pct(do_sat_pct, temp_c, salinity_psu=0.0, pressure_atm=1.0,
                 method: Method = "benson_krause") -> np.ndarray:
    """Dissolved oxygen mg/L from % saturation (NaN where any input is NaN)."""
    return np.asarray(do_sat_pct, float) / 100.0 * saturation_mgl(
        temp_c, salinity_psu, pressure_atm, method)


def pct_from_mgl(do_mgl, temp_c, salinity_psu=0.0, pressure_atm=1.0,
                 method: Method = "benson_krause") -> np.ndarray:
    """Dissolved oxygen % saturation from mg/L."""
    return 100.0 * np.asarray(do_mgl, float) / saturation_mgl(
        temp_c, salinity_psu, pressure_atm, method)
