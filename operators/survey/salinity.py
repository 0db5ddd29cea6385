"""Practical salinity from conductivity (TEOS-10 through gsw).

``gsw.SP_from_C`` is PSS-78 as TEOS-10 defines it: in-situ conductivity
(mS/cm), in-situ temperature (ITS-90, °C) and sea pressure (dbar). A
sonde's *specific conductance* is conductivity already compensated to 25 °C,
so :func:`salinity_from_spcond` evaluates PSS-78 at 25 °C; the sonde's own
compensation is not PSS-78's, so that is an approximation (documented in
docs/surveys.md), kept apart from the exact in-situ form.
"""

from __future__ import annotations

import numpy as np


def salinity_from_conductivity(ec_us_cm, temp_c, pressure_dbar=0.0) -> np.ndarray:
    """Practical salinity (PSS-78) from in-situ conductivity (µS/cm), °C and dbar."""
    import gsw

    c_ms_cm = np.asarray(ec_us_cm, float) / 1000.0
    return np.asarray(gsw.SP_from_C(c_ms_cm, np.asarray(temp_c, float),
                                    np.asarray(pressure_dbar, float)), float)


def salinity_from_spcond(spcond_us_cm) -> np.ndarray:
    """Practical salinity from specific conductance (µS/cm at 25 °C), at the surface."""
    return salinity_from_conductivity(spcond_us_cm, 25.0, 0.0)
