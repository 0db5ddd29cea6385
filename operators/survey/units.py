"""Water variables, their canonical units and conversion to them (pint).

Every variable Oboat knows has one canonical name that ends with its unit
(house style: ``do_mgl``, ``ec_us_cm``, ``chlorophyll_ugl``) and a plausible
range. :func:`convert` turns values in any unit pint can convert into the
canonical one; units that measure different things are kept apart as
different pint dimensions, so a conversion between them is an error rather
than a silent 1:1:

- turbidity: **NTU** (white light, 90 degrees, EPA 180.1), **FNU** (infrared
  860 nm, 90 degrees, ISO 7027: what YSI EXO and most sondes report) and
  **FTU** (formazin units of no stated optics) are all calibrated on
  formazin, but read differently on real water: three variables,
  ``turbidity_ntu``, ``turbidity_fnu``, ``turbidity_ftu``;
- fluorescence in **RFU** (relative to the sensor's own scale) is not a
  concentration: ``chlorophyll_rfu`` beside ``chlorophyll_ugl``;
- dissolved oxygen in **% saturation** is ``do_sat_pct``; mg/L comes from
  it only with temperature and salinity (:mod:`.oxygen`).

Spellings of instruments' headers (``°C``, ``µS/cm``, ``% sat``, ``ppm``)
are normalised by :func:`normalise_unit` before pint parses them; ``pH`` is
never given to pint (it would read picohenry).
"""

from __future__ import annotations

import functools
import re
from typing import Optional

import msgspec
import numpy as np


class Variable(msgspec.Struct, frozen=True):
    """A water variable: canonical name and unit, plausible range, what it is.

    ``unit`` is a pint expression (``""`` = dimensionless); ``low``/``high``
    bound the plausible values in that unit (outside: flagged, see
    :mod:`.quality`).
    """

    name: str
    unit: str
    low: float
    high: float
    family: str
    label: str


def _v(name, unit, low, high, family, label) -> Variable:
    return Variable(name, unit, float(low), float(high), family, label)


#: Every variable Oboat knows, by canonical name. The first six are
#: ``WaterSample``'s own fields; the rest travel in ``WaterSample.extra``.
VARIABLES: dict[str, Variable] = {v.name: v for v in (
    _v("ph", "", 0, 14, "ph", "pH"),
    _v("temp_c", "degC", -5, 45, "temperature", "temperature (°C)"),
    _v("do_mgl", "mg/L", 0, 25, "oxygen", "dissolved oxygen (mg/L)"),
    _v("turbidity_ntu", "NTU", 0, 4000, "turbidity", "turbidity (NTU)"),
    _v("tds_ppm", "mg/L", 0, 100000, "tds", "total dissolved solids (mg/L)"),
    _v("ec_us_cm", "uS/cm", 0, 200000, "conductivity", "conductivity (µS/cm)"),
    _v("do_sat_pct", "percent", 0, 500, "oxygen", "dissolved oxygen (% saturation)"),
    _v("turbidity_fnu", "FNU", 0, 4000, "turbidity", "turbidity (FNU)"),
    _v("turbidity_ftu", "FTU", 0, 4000, "turbidity", "turbidity (FTU)"),
    _v("spcond_us_cm", "uS/cm", 0, 200000, "spcond", "specific conductance at 25 °C (µS/cm)"),
    _v("salinity_psu", "PSU", 0, 42, "salinity", "practical salinity"),
    _v("chlorophyll_ugl", "ug/L", 0, 1000, "chlorophyll", "chlorophyll a (µg/L)"),
    _v("chlorophyll_rfu", "RFU", 0, 100, "chlorophyll", "chlorophyll a (RFU)"),
    _v("phycocyanin_ugl", "ug/L", 0, 1000, "phycocyanin", "phycocyanin (µg/L)"),
    _v("phycocyanin_rfu", "RFU", 0, 100, "phycocyanin", "phycocyanin (RFU)"),
    _v("fdom_qsu", "QSU", 0, 1000, "fdom", "fDOM (QSU)"),
    _v("fdom_rfu", "RFU", 0, 100, "fdom", "fDOM (RFU)"),
    _v("orp_mv", "mV", -1000, 1000, "orp", "ORP (mV)"),
    _v("depth_m", "m", 0, 11000, "depth", "depth (m)"),
    _v("pressure_dbar", "dbar", 0, 11000, "pressure", "sea pressure (dbar)"),
)}

#: The ``WaterSample`` fields; every other variable goes in ``extra``.
SAMPLE_FIELDS = ("ph", "temp_c", "do_mgl", "turbidity_ntu", "tds_ppm", "ec_us_cm")

_NAME_RE = re.compile(r"^[a-z][a-z0-9_]{0,63}$")


def check_name(name: str) -> str:
    """A variable name: lower-case letters, digits and ``_``, starting with a letter."""
    if not _NAME_RE.match(name):
        raise ValueError(f"bad variable name {name!r}: use lower-case letters, digits and _ "
                         "(the unit last, e.g. nitrate_mgl)")
    return name


@functools.lru_cache(maxsize=1)
def registry():
    """The pint registry with the water-quality units defined (one per process)."""
    import pint

    ureg = pint.UnitRegistry()
    # Each its own dimension: no conversion between them exists.
    for unit, dim in (("NTU", "turbidity_ntu"), ("FNU", "turbidity_fnu"),
                      ("FTU", "turbidity_ftu"), ("RFU", "relative_fluorescence"),
                      ("QSU", "quinine_sulfate_units")):
        ureg.define(f"{unit} = [{dim}]")
    # Practical salinity is a ratio (PSS-78); "ppt" on sondes means the same scale.
    ureg.define("PSU = [] = psu = pss")
    return ureg


#: Header spellings -> pint expressions (keys compared lower-case, spaces removed).
_UNIT_SPELLINGS = {
    "°c": "degC", "degc": "degC", "c": "degC", "celsius": "degC", "deg_c": "degC",
    "°f": "degF", "degf": "degF", "f": "degF", "fahrenheit": "degF", "k": "kelvin",
    "µs/cm": "uS/cm", "us/cm": "uS/cm", "μs/cm": "uS/cm", "ms/cm": "mS/cm", "s/m": "S/m",
    "ms/m": "mS/m", "mg/l": "mg/L", "mgl": "mg/L", "mg/m3": "mg/m**3", "g/m3": "g/m**3",
    "ppm": "mg/L", "g/l": "g/L", "µg/l": "ug/L", "ug/l": "ug/L", "μg/l": "ug/L", "ugl": "ug/L",
    "%": "percent", "%sat": "percent", "sat%": "percent", "%saturation": "percent",
    "percent": "percent", "ntu": "NTU", "fnu": "FNU", "ftu": "FTU", "rfu": "RFU", "qsu": "QSU",
    "psu": "PSU", "pss": "PSU", "ppt": "PSU", "‰": "PSU", "m": "m", "ft": "ft", "feet": "ft",
    "mv": "mV", "dbar": "dbar", "psi": "psi", "psia": "psi", "kpa": "kPa", "": "",
}


def normalise_unit(text: Optional[str]) -> str:
    """A pint expression for a unit as instruments write it (``"µS/cm"`` -> ``"uS/cm"``).

    Unknown spellings are returned as given, for pint to parse or reject.
    """
    if text is None:
        return ""
    s = text.strip().strip("()[]{}").strip()
    key = s.lower().replace(" ", "")
    return _UNIT_SPELLINGS.get(key, s)


def is_unit(text: str) -> bool:
    """True when ``text`` names a unit (a known spelling, or one pint parses)."""
    key = text.strip().strip("()[]").strip().lower().replace(" ", "")
    if key in _UNIT_SPELLINGS:
        return key != ""
    # Beyond the known spellings only one word, or pint reads "PC RFU" as parsec RFU.
    if not re.match(r"^[a-zA-Zµμ°%/0-9*^._-]+$", text.strip()):
        return False
    try:
        registry().parse_units(normalise_unit(text))
    except Exception:  # pint raises several types for unparseable text
        return False
    return True


def dimensionality(unit: str) -> str:
    """pint's dimensionality of a unit expression, as a string (``""`` for none)."""
    if unit == "":
        return ""
    d = registry().parse_units(normalise_unit(unit)).dimensionality
    return str(d) if d else ""


def convert(values, from_unit: str, variable: str) -> np.ndarray:
    """Values in ``from_unit`` -> the canonical unit of ``variable`` (float64 array).

    Parameters
    ----------
    values : array_like
        NaN stays NaN.
    from_unit : str
        Any spelling :func:`normalise_unit` knows or pint parses; ``""``
        means "already canonical".
    variable : str
        A key of :data:`VARIABLES`.

    Raises
    ------
    KeyError
        Unknown variable.
    ValueError
        The unit cannot be parsed, or measures something else (NTU as FNU,
        % saturation as mg/L, RFU as µg/L).
    """
    var = VARIABLES[variable]
    x = np.asarray(values, dtype=np.float64)
    src = normalise_unit(from_unit)
    if src == "" or src == var.unit:
        return x.copy()
    if var.unit == "":
        raise ValueError(f"{variable} has no unit; got {from_unit!r}")
    ureg = registry()
    try:
        q = ureg.Quantity(x, src)
        return np.asarray(q.to(var.unit).magnitude, dtype=np.float64)
    except Exception as exc:  # pint's UndefinedUnitError, DimensionalityError, ...
        raise ValueError(f"cannot convert {from_unit!r} to {variable} ({var.unit}): "
                         f"{type(exc).__name__}: {exc}") from None
