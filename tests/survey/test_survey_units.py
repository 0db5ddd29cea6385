"""Units, oxygen solubility, practical salinity and plausibility flags, on published values."""

import os

import msgspec
import numpy as np
import pytest

from oboat.messages import WaterSample
from operators.survey import oxygen, quality, salinity, units


def test_conversions_to_canonical_units():
    assert np.allclose(units.convert([1.0, 2.5], "mS/cm", "ec_us_cm"), [1000.0, 2500.0])
    assert np.allclose(units.convert([0.1], "S/m", "ec_us_cm"), [1000.0])
    assert np.allclose(units.convert([32.0, 212.0], "°F", "temp_c"), [0.0, 100.0], atol=1e-9)
    assert np.allclose(units.convert([10.0], "ft", "depth_m"), [3.048])
    assert np.allclose(units.convert([7.0], "ppm", "do_mgl"), [7.0])
    assert np.allclose(units.convert([2.0], "mg/m3", "chlorophyll_ugl"), [2.0])
    nan = units.convert([np.nan, 5.0], "µS/cm", "ec_us_cm")
    assert np.isnan(nan[0]) and nan[1] == 5.0


@pytest.mark.parametrize("unit, var", [("FNU", "turbidity_ntu"), ("NTU", "turbidity_fnu"),
                                       ("FTU", "turbidity_ntu"), ("%", "do_mgl"),
                                       ("RFU", "chlorophyll_ugl"), ("mg/L", "temp_c"),
                                       ("bogons", "ec_us_cm")])
def test_units_that_measure_something_else_are_refused(unit, var):
    with pytest.raises(ValueError, match="cannot convert"):
        units.convert([1.0], unit, var)


def test_every_variable_name_carries_a_parseable_unit():
    for name, var in units.VARIABLES.items():
        units.check_name(name)
        assert var.low < var.high
        if var.unit:
            units.registry().parse_units(var.unit)
    with pytest.raises(ValueError, match="bad variable name"):
        units.check_name("Chl a")


# APHA Standard Methods 4500-O table (also USGS DOTABLES): fresh water, 1 atm, mg/L.
APHA_FRESH = [(0.0, 14.621), (5.0, 12.770), (10.0, 11.288), (15.0, 10.084), (20.0, 9.092),
              (25.0, 8.263), (30.0, 7.559), (35.0, 6.950)]


@pytest.mark.parametrize("t, want", APHA_FRESH)
def test_do_saturation_matches_the_published_table(t, want):
    assert oxygen.saturation_mgl(t) == pytest.approx(want, abs=0.002)
    assert oxygen.saturation_mgl(t, method="garcia_gordon") == pytest.approx(want, abs=0.01)


def test_garcia_gordon_check_values_and_pressure():
    # Garcia & Gordon (1992): 10 °C, S = 35 -> 6.315 mL/L and 274.610 umol/kg.
    assert oxygen.solubility_gg_ml_l(10.0, 35.0) == pytest.approx(6.315, abs=5e-4)
    assert oxygen.solubility_gg_umol_kg(10.0, 35.0) == pytest.approx(274.610, abs=5e-3)
    # Less air pressure, less oxygen: USGS table, 20 °C at 0.9 atm (684 mm Hg): 8.16 mg/L.
    assert oxygen.saturation_mgl(20.0, 0.0, 0.9) == pytest.approx(8.16, abs=0.01)
    assert oxygen.saturation_mgl(20.0, 35.0) < oxygen.saturation_mgl(20.0, 0.0)


def test_percent_saturation_round_trip():
    rng = np.random.default_rng(0)
    t, s, pct = rng.uniform(0, 35, 200), rng.uniform(0, 36, 200), rng.uniform(20, 150, 200)
    mgl = oxygen.mgl_from_pct(pct, t, s)
    assert np.allclose(oxygen.pct_from_mgl(mgl, t, s), pct)
    # The reading: 103.4 % at 20 °C in fresh water is 9.40 mg/L, not 103.4 mg/L.
    assert oxygen.mgl_from_pct(103.4, 20.0) == pytest.approx(9.401, abs=0.002)


def test_practical_salinity_against_gsw_check_values():
    import gsw

    path = os.path.join(os.path.dirname(gsw.__file__), "tests", "gsw_cv_v3_0.npz")
    cv = np.load(path)
    got = salinity.salinity_from_conductivity(cv["C_from_SP"] * 1000.0, cv["t_chck_cast"],
                                              cv["p_chck_cast"])
    ok = np.isfinite(cv["SP_from_C"])
    assert ok.sum() > 90
    assert np.max(np.abs(got[ok] - cv["SP_from_C"][ok])) <= cv["SP_from_C_ca"]
    # PSS-78's definition: 42.914 mS/cm at 15 °C (IPTS-68), 0 dbar is S = 35.
    assert salinity.salinity_from_conductivity(42914.0, 15.0) == pytest.approx(35.0, abs=0.005)
    assert salinity.salinity_from_spcond(1000.0) == pytest.approx(0.49, abs=0.01)


def test_implausible_values_are_flagged_counted_and_left_out():
    cols = {"turbidity_fnu": np.array([-1.2, 0.0, 3.0, -0.1, np.nan]),
            "ph": np.array([7.0, 14.5, -0.2, 7.1, 7.2]),
            "do_mgl": np.array([9.0, 26.0, 8.0, 7.0, 6.0]),
            "mystery_x": np.array([-5.0, 1, 2, 3, 4])}
    clean, counts = quality.without_implausible(cols)
    assert counts == {"do_mgl above 25": 1, "ph above 14": 1, "ph below 0": 1,
                      "turbidity_fnu below 0": 2}
    assert np.isnan(clean["turbidity_fnu"][[0, 3, 4]]).all() and clean["turbidity_fnu"][2] == 3
    assert np.isnan(clean["ph"][[1, 2]]).all() and np.isnan(clean["do_mgl"][1])
    assert np.array_equal(clean["mystery_x"], cols["mystery_x"])  # no range known: kept
    assert cols["ph"][1] == 14.5  # the input is not changed


def test_water_sample_carries_extra_variables_and_old_readers_ignore_them():
    w = WaterSample(boat="b1", t=1.0, temp_c=12.0, extra={"salinity_psu": 0.2, "depth_m": 1.5})
    back = msgspec.msgpack.decode(msgspec.msgpack.encode(w), type=WaterSample)
    assert back.extra == {"salinity_psu": 0.2, "depth_m": 1.5}

    class OldWaterSample(msgspec.Struct, frozen=True, tag="WaterSample", kw_only=True):
        boat: str
        t: float
        temp_c: float = None

    old = msgspec.msgpack.decode(msgspec.msgpack.encode(w), type=OldWaterSample)
    assert old.temp_c == 12.0
    assert WaterSample(boat="b1", t=0.0).extra == {}


def test_instrument_headers_resolve_to_variables_and_roles():
    from operators.survey.columns import resolve_columns

    heads = ["Date (MM/DD/YYYY)", "Time (HH:mm:ss)", "Time (Fract. Sec)", "Site Name",
             "Cond µS/cm", "SpCond µS/cm", "ODO % sat", "ODO mg/L", "Sal psu", "Turbidity FNU",
             "BGA PC RFU", "BGA-PC µg/L", "Chlorophyll µg/L", "pH", "pH mV", "Temp °C",
             "Temp °F", "GPS Latitude °", "GPS Longitude °", "TSS mg/L", "temp", "DO (mg/L)"]
    cols, problems = resolve_columns(heads)
    got = {c.header: (c.role, c.variable) for c in cols}
    assert got["Date (MM/DD/YYYY)"] == ("date", "") and cols[0].fmt == "%m/%d/%Y"
    assert got["Time (HH:mm:ss)"] == ("tod", "") and got["Time (Fract. Sec)"] == ("frac", "")
    assert got["Site Name"] == ("station", "")
    for header, var in (("Cond µS/cm", "ec_us_cm"), ("SpCond µS/cm", "spcond_us_cm"),
                        ("ODO % sat", "do_sat_pct"), ("ODO mg/L", "do_mgl"),
                        ("Sal psu", "salinity_psu"), ("Turbidity FNU", "turbidity_fnu"),
                        ("BGA PC RFU", "phycocyanin_rfu"), ("BGA-PC µg/L", "phycocyanin_ugl"),
                        ("Chlorophyll µg/L", "chlorophyll_ugl"), ("pH", "ph"),
                        ("Temp °C", "temp_c")):
        assert got[header] == ("variable", var), header
    assert got["GPS Latitude °"] == ("lat", "") and got["GPS Longitude °"] == ("lon", "")
    for header in ("pH mV", "Temp °F", "TSS mg/L", "temp", "DO (mg/L)"):
        assert got[header][0] == "ignored", header  # not pH; a second temp_c; unknown; no unit
    assert any("'temp': no unit" in p for p in problems)
    assert any("'Temp °F' is temp_c again" in p for p in problems)
    assert any("'DO (mg/L)' is do_mgl again" in p for p in problems)
