"""Fish detection on seeded synthetic echograms (acceptance: recall >= 90 %, false <= 5 %)."""

import numpy as np
import pytest

from operators.habitat.detect import DetectParams, FishDetector, detect_fish
from operators.sim.synthetic_habitat import make_echogram, match_detections

BIN_M = 0.05


@pytest.mark.parametrize("seed,noise_sd", [(0, 2.0), (1, 2.5), (2, 3.0), (3, 3.0)])
def test_recall_and_false_detections(seed, noise_sd):
    t, amp, fish, bottom = make_echogram(seed, noise_sd_db=noise_sd)
    det = detect_fish(t, amp, BIN_M)
    found, false = match_detections(det, fish, t, BIN_M)
    assert found / len(fish) >= 0.90
    assert false / max(1, len(det)) <= 0.05
    # Nothing is reported at or below the bottom, nor in the blanking zone.
    ping = {float(x): i for i, x in enumerate(t)}
    for d in det:
        assert 0.5 <= d.depth_m < bottom[ping[d.t_s]]


def test_without_bottom_margin_the_bottom_is_detected_as_fish():
    t, amp, fish, _ = make_echogram(4, n_pings=400, n_fish=40)
    good = detect_fish(t, amp, BIN_M)
    naive = detect_fish(t, amp, BIN_M, DetectParams(bottom_margin_m=0.0, bottom_min_db=200.0))
    _, false_good = match_detections(good, fish, t, BIN_M)
    _, false_naive = match_detections(naive, fish, t, BIN_M)
    assert false_naive > false_good + 3


def test_noise_only_gives_almost_nothing():
    rng = np.random.default_rng(5)
    amp = -75 + rng.normal(0, 2.0, (1000, 300))
    assert len(detect_fish(np.arange(1000) * 0.2, amp, BIN_M)) <= 2


def test_a_strong_fish_is_not_taken_for_the_bottom():
    t, amp, _, bottom = make_echogram(6, n_pings=60, n_fish=0)
    # One fish nearly as strong as the bottom, in one ping.
    k = int(4.0 / BIN_M)
    amp[30, k:k + 3] = -22.0
    det = detect_fish(t, amp, BIN_M)
    assert any(abs(d.depth_m - 4.1) < 0.2 and d.t_s == t[30] for d in det)


def test_echo_spanning_pings_is_one_detection_at_its_peak():
    rng = np.random.default_rng(7)
    amp = -75 + rng.normal(0, 1.0, (10, 200))
    amp[:, 150:] = -20  # bottom at 7.5 m
    for i, s in zip(range(3, 7), (-55, -45, -50, -60)):
        amp[i, 80:83] = s
    det = detect_fish(np.arange(10.0), amp, BIN_M)
    assert len(det) == 1
    d = det[0]
    assert d.t_s == 4.0 and d.n_pings == 4 and d.strength_db == -45
    assert 80.5 * BIN_M - 1e-9 <= d.depth_m <= 82.5 * BIN_M + 1e-9


def test_bad_pings_are_counted_not_fatal():
    det = FishDetector()
    assert det.process(0.0, [], BIN_M) == []
    assert det.process(1.0, [1.0, 2.0, 3.0, 4.0], 0.0) == []
    assert det.process(float("nan"), np.zeros(50), BIN_M) == []
    assert det.process(2.0, np.full(50, np.nan), BIN_M) == []
    assert det.rejected == 4
    with pytest.raises(ValueError):
        DetectParams(threshold_db=0)
