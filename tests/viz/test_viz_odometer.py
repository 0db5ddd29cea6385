"""The dead-band odometer: GPS noise is not distance."""

import numpy as np
import pytest

from operators.viz.odometer import odometer_m, smooth_track
from operators.viz.scene import track_length_m


def _gps_noise(rng, n, dt_s=0.5, bias_sd_m=1.5, bias_tau_s=60.0, white_sd_m=0.6):
    """The simulator's GNSS error: a wandering bias (Gauss-Markov) plus white jitter, per axis."""
    a = np.exp(-dt_s / bias_tau_s)
    bias = np.zeros((n, 2))
    bias[0] = rng.normal(0, bias_sd_m, 2)
    for k in range(1, n):
        bias[k] = a * bias[k - 1] + rng.normal(0, bias_sd_m * np.sqrt(1 - a * a), 2)
    return bias + rng.normal(0, white_sd_m, (n, 2))


@pytest.mark.parametrize("seed", range(5))
def test_a_boat_waiting_an_hour_at_the_dock_drives_almost_nothing(seed):
    rng = np.random.default_rng(seed)
    track = _gps_noise(rng, 7200)  # 1 h at 2 Hz, standing still
    t = np.arange(len(track)) * 0.5
    raw = track_length_m(track)
    assert raw > 7000  # the plain sum: kilometres of noise
    # What is left is the receiver's wander out of the dead band (13-74 m in these seeds).
    assert odometer_m(t, track) < 100


@pytest.mark.parametrize("seed", range(5))
def test_a_survey_zigzag_is_measured_within_a_few_percent(seed):
    rng = np.random.default_rng(seed)
    # Five 200 m lanes 30 m apart at 1.5 m/s, 2 Hz fixes: 1120 m of true path.
    corners = [(0, 0), (200, 0), (200, 30), (0, 30), (0, 60), (200, 60), (200, 90), (0, 90),
               (0, 120), (200, 120)]
    pts = [np.asarray(corners[0], float)]
    for a, b in zip(corners[:-1], corners[1:]):
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = int(np.hypot(*(b - a)) / 0.75)
        pts += [a + (b - a) * (k + 1) / n for k in range(n)]
    truth = np.asarray(pts)
    true_m = track_length_m(truth)
    noisy = truth + _gps_noise(rng, len(truth))
    t = np.arange(len(truth)) * 0.5
    assert abs(odometer_m(t, noisy) - true_m) / true_m < 0.05
    assert track_length_m(noisy) / true_m > 1.3  # what the report used to print


def test_nan_rows_are_skipped_and_the_deadband_must_be_positive():
    assert odometer_m([0, 1, 2], [[0, 0], [np.nan, np.nan], [10, 0]], window_s=0) == 10.0
    with pytest.raises(ValueError):
        odometer_m([0, 1], [[0, 0], [10, 0]], deadband_m=0)


def test_smoothing_averages_within_the_time_window():
    p = smooth_track([0, 1, 2, 10], [[0, 0], [3, 0], [6, 0], [100, 0]], window_s=2.0)
    assert np.allclose(p[:, 0], [1.5, 3.0, 4.5, 100.0])
