"""Water fields and bathymetry: ranges, smoothness, correlations, determinism, drift."""

import numpy as np
import pytest

from operators.sim.bathymetry import Bathymetry
from operators.sim.fields import RANGES, FieldParams, WaterFields, do_saturation_mgl
from operators.domain.area import grid_points, make_lake
from operators.sim.randomfield import RandomField


@pytest.mark.parametrize("seed", range(5))
def test_fields_stay_in_range_and_vary(seed):
    f = WaterFields(FieldParams(length_m=40.0), seed)
    rng = np.random.default_rng(seed)
    e, n = rng.uniform(-500, 500, (2, 4000))
    t = rng.uniform(0, 86400, 4000)
    v = f.sample(e, n, t)
    for k, (lo, hi) in RANGES.items():
        assert np.all((v[k] >= lo) & (v[k] <= hi)), k
        # Not a constant: uses a good part of its range.
        assert np.ptp(v[k]) > 0.25 * (hi - lo), k
    assert np.allclose(v["ec_us_cm"] * 0.54, v["tds_ppm"])


def test_fields_are_smooth_at_the_length_scale():
    f = WaterFields(FieldParams(length_m=50.0), 1)
    e = np.linspace(-200, 200, 4001)  # 0.1 m steps
    v = f.sample(e, np.zeros_like(e), 0.0)
    for k, (lo, hi) in RANGES.items():
        step = np.abs(np.diff(v[k])).max()
        # A field of length 50 m changes far less than 1 % of its range per 10 cm.
        assert step < 0.01 * (hi - lo), (k, step)


def test_same_seed_same_fields_different_seed_different():
    e, n = np.meshgrid(np.linspace(-100, 100, 30), np.linspace(-80, 80, 20))
    a = WaterFields(seed=5).sample(e, n, 100.0)
    b = WaterFields(seed=5).sample(e, n, 100.0)
    c = WaterFields(seed=6).sample(e, n, 100.0)
    for k in RANGES:
        assert np.array_equal(a[k], b[k])
        assert not np.allclose(a[k], c[k])


def test_do_falls_with_temperature():
    assert do_saturation_mgl(10) > do_saturation_mgl(20) > do_saturation_mgl(30)
    assert abs(do_saturation_mgl(20.0) - 9.09) < 0.1
    f = WaterFields(seed=2)
    rng = np.random.default_rng(0)
    e, n = rng.uniform(-1000, 1000, (2, 5000))
    v = f.sample(e, n, 0.0)
    assert np.corrcoef(v["temp_c"], v["do_mgl"])[0, 1] < -0.1
    assert np.corrcoef(v["do_mgl"], v["ph"])[0, 1] > 0.1  # photosynthesis


def test_drift_is_slow_but_real():
    f = WaterFields(seed=3)
    rng = np.random.default_rng(1)
    e, n = rng.uniform(-200, 200, (2, 500))
    v0, v1, v6 = (f.sample(e, n, t) for t in (0.0, 60.0, 6 * 3600.0))
    for k, (lo, hi) in RANGES.items():
        assert np.abs(v1[k] - v0[k]).max() < 0.03 * (hi - lo), k   # a minute: almost frozen
        assert np.abs(v6[k] - v0[k]).mean() > 0.01 * (hi - lo), k  # hours: it moved


def test_a_survey_sees_a_nearly_frozen_pattern():
    # The fish truth is placed on the t = 0 pattern; an hour-long survey must
    # measure nearly that pattern for the habitat model to find it.
    f = WaterFields(seed=3)
    rng = np.random.default_rng(2)
    e, n = rng.uniform(-200, 200, (2, 2000))
    v0, v1 = f.sample(e, n, 0.0), f.sample(e, n, 3600.0)
    for k in ("ph", "temp_c", "do_mgl", "turbidity_ntu"):
        assert np.corrcoef(v0[k], v1[k])[0, 1] > 0.9, k


def test_random_field_is_about_unit_variance():
    rf = RandomField(np.random.default_rng(0), 30.0, n_features=256)
    x = np.random.default_rng(1).uniform(-3000, 3000, (2, 20000))
    v = rf(x[0], x[1])
    assert abs(v.mean()) < 0.1 and 0.8 < v.std() < 1.2


@pytest.mark.parametrize("seed", range(3))
def test_bathymetry_range_shallow_at_shore_and_zero_on_land(seed):
    lake = make_lake("demo", seed)
    b = Bathymetry(lake, seed=seed)
    ee, nn, water = grid_points(lake, 3.0)
    d = b.depth_m(ee, nn)
    assert np.all(d[~water] == 0.0)
    assert d[water].min() >= 1.0 and d[water].max() <= 12.0
    dist = lake.shore_distance_m(ee[water], nn[water])
    near, far = d[water][dist < 3.0], d[water][dist > 40.0]
    assert near.max() < 3.0 and far.mean() > 6.0
    # Smooth: no step steeper than the shelf slope (11 m over 30 m) plus the modulation.
    both = water[:, 1:] & water[:, :-1]
    slope = np.abs(np.diff(d, axis=1))[both] / 3.0
    assert slope.max() < 1.3 * 11.0 / 30.0
    assert np.median(slope) < 0.1


@pytest.mark.parametrize("seed", range(3))
def test_depth_at_one_point_is_the_arrays_value_there(seed):
    # On land, in open water and across the shore's cells (grid corners on land).
    lake = make_lake("demo", seed)
    b = Bathymetry(lake, seed=seed)
    e0, n0, e1, n1 = lake.bounds_en
    rng = np.random.default_rng(seed)
    e, n = rng.uniform(e0 - 20, e1 + 20, 3000), rng.uniform(n0 - 20, n1 + 20, 3000)
    at_once = b.depth_m(e, n)
    one_by_one = np.array([b.depth_at_m(float(x), float(y)) for x, y in zip(e, n)])
    assert np.array_equal(at_once, one_by_one)
    assert 0.2 < np.mean(at_once > 0) < 0.9
    shore = lake.shore_distance_m(e, n) < b.params.cell_m
    assert np.count_nonzero(shore & (at_once > 0)) > 10


@pytest.mark.parametrize("seed", range(3))
def test_a_field_at_one_point_is_the_arrays_value_there(seed):
    rng = np.random.default_rng(seed)
    rf = RandomField(rng, rng.uniform(10, 200), drift_period_s=rng.uniform(60, 3600))
    pts = rng.uniform(-500, 500, (40, 3))
    at_once = rf(pts[:, 0], pts[:, 1], pts[:, 2])
    one_by_one = np.array([rf(float(e), float(n), float(t)) for e, n, t in pts])
    assert np.array_equal(at_once, one_by_one)
