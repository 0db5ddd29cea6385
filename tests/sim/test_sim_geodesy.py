"""Geodesy: the local frame's conversions, on arrays and one point at a time."""

import math

import numpy as np
import pytest

from operators.geodesy import A_M, E2, LocalFrame


@pytest.mark.parametrize("seed", range(5))
def test_round_trip_and_one_point_at_a_time_agree_with_the_arrays(seed):
    rng = np.random.default_rng(seed)
    frame = LocalFrame(rng.uniform(-70, 70), rng.uniform(-180, 180))
    e, n = rng.uniform(-5000, 5000, 50), rng.uniform(-5000, 5000, 50)
    lat, lon = frame.to_geodetic(e, n)
    e2, n2 = frame.to_local(lat, lon)
    assert np.max(np.hypot(e2 - e, n2 - n)) < 1e-6
    for k in range(e.size):
        la, lo = frame.to_geodetic(float(e[k]), float(n[k]))
        assert isinstance(la, np.float64) and isinstance(lo, np.float64)
        assert abs(la - lat[k]) < 1e-11 and abs(lo - lon[k]) < 1e-11
        ee, nn = frame.to_local(la, lo)
        assert isinstance(ee, np.float64)
        assert math.hypot(ee - e2[k], nn - n2[k]) < 1e-6


def test_a_kilometre_north_is_a_meridian_arc():
    frame = LocalFrame(59.91, 10.75)
    assert frame.to_local(59.91, 10.75) == pytest.approx((0.0, 0.0), abs=1e-9)
    lat, lon = frame.to_geodetic(0.0, 1000.0)
    # Meridional radius of curvature at the origin's latitude.
    phi = math.radians(59.91)
    m = A_M * (1 - E2) / (1 - E2 * math.sin(phi) ** 2) ** 1.5
    assert math.radians(lat - 59.91) * m == pytest.approx(1000.0, abs=0.01)
    assert lon == pytest.approx(10.75, abs=1e-12)
