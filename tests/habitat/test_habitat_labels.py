"""Label alignment, track interpolation, clock offsets, manual marks."""

import io

import numpy as np
import pytest

from oboat.messages import GpsFix
from operators.habitat.labels import (Track, count_events_near, estimate_offset_events,
                                      estimate_offset_signals, label_samples, parse_time_s,
                                      read_marks_csv)
from operators.sim.synthetic_habitat import FRAME


def brute_labels(ts, te, tol, offset):
    return np.array([int(np.any(np.abs(te - offset - t) <= tol)) for t in ts])


@pytest.mark.parametrize("seed", range(10))
def test_labels_match_brute_force_with_offset_and_jitter(seed):
    rng = np.random.default_rng(seed)
    ts = np.sort(rng.uniform(0, 1000, 400))
    offset = rng.uniform(-20, 20)
    truth_t = rng.uniform(0, 1000, 30)
    # Events seen on the sonar clock with timing jitter.
    te = truth_t + offset + rng.normal(0, 0.3, truth_t.size)
    tol = float(rng.uniform(0.5, 5))
    got = label_samples(ts, te, tol, offset_s=offset)
    assert np.array_equal(got, brute_labels(ts, te, tol, offset))
    # Ignoring the offset gives different labels (the test can fail).
    if abs(offset) > 2 * tol + 1:
        assert not np.array_equal(label_samples(ts, te, tol), got)


def test_labels_exact_on_known_stream():
    # Samples every 2 s; fish at reference times 10 and 31; sonar clock 7.5 s ahead.
    ts = np.arange(0, 50, 2.0)
    te = np.array([10.0, 31.0]) + 7.5
    lab = label_samples(ts, te, 1.0, offset_s=7.5)
    want = np.isin(ts, [10.0, 30.0, 32.0]).astype(int)
    assert np.array_equal(lab, want)


def test_counts_and_empty_inputs():
    ts = np.array([0.0, 10.0, 20.0])
    assert count_events_near(ts, [9.5, 10.5, 10.9], 1.0).tolist() == [0, 3, 0]
    assert label_samples(ts, [], 1.0).tolist() == [0, 0, 0]
    assert label_samples([], [1.0], 1.0).size == 0
    with pytest.raises(ValueError):
        label_samples(ts, [1.0], -1.0)


def test_metre_tolerance_needs_both_time_and_distance():
    # Boat moves 1 m/s for 100 s, then stays put for 100 s.
    tt = np.arange(0, 201.0)
    e = np.minimum(tt, 100.0)
    track = Track(tt, e, np.zeros_like(e))
    ts = np.arange(0, 201.0, 5.0)
    te = np.array([50.0, 150.0])
    got = label_samples(ts, te, 30.0, track=track, tolerance_m=4.0)
    d_t = np.abs(ts[:, None] - te[None])
    d_s = np.abs(track.along_at(ts)[:, None] - track.along_at(te)[None])
    want = ((d_t <= 30.0) & (d_s <= 4.0)).any(axis=1).astype(int)
    assert np.array_equal(got, want)
    # While stopped every sample within 30 s of the event counts, not the whole pause.
    assert got[ts >= 100].sum() == np.sum(np.abs(ts[ts >= 100] - 150) <= 30)
    assert got[(ts > 60) & (ts < 100)].sum() == 0


@pytest.mark.parametrize("seed", range(5))
def test_track_interpolation_is_linear_in_metres(seed):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 600, 100))
    e, n = rng.uniform(-300, 300, (2, 100))
    lat, lon = FRAME.to_geodetic(e, n)
    fixes = [GpsFix(boat="b1", t=float(a), lat_deg=float(b), lon_deg=float(c))
             for a, b, c in zip(t, lat, lon)]
    fixes.append(GpsFix(boat="b1", t=5.0, lat_deg=0.0, lon_deg=0.0, fix_quality=0))
    track = Track.from_fixes(fixes, FRAME)
    assert len(track) == 100
    q = rng.uniform(t[0], t[-1], 50)
    qe, qn = track.position_at(q)
    k = np.searchsorted(t, q) - 1
    w = (q - t[k]) / (t[k + 1] - t[k])
    assert np.allclose(qe, e[k] + w * (e[k + 1] - e[k]), atol=1e-6)
    assert np.allclose(qn, n[k] + w * (n[k + 1] - n[k]), atol=1e-6)
    oe, _ = track.position_at([t[0] - 1, t[-1] + 1])
    assert np.isnan(oe).all()


@pytest.mark.parametrize("seed", range(5))
def test_offset_from_paired_signals(seed):
    rng = np.random.default_rng(seed)
    true = rng.uniform(-20, 20)
    t_ref = np.arange(0, 1200, 1.0)

    def temp(t):  # a temperature record along a track: a few smooth wiggles
        return 18 + np.sin(t / 37.0) + 0.5 * np.sin(t / 11.0 + 1.0) + 0.3 * np.sin(t / 5.3)

    x_ref = temp(t_ref) + rng.normal(0, 0.02, t_ref.size)
    t_son = np.sort(rng.uniform(0, 1200, 900))
    x_son = temp(t_son) + rng.normal(0, 0.05, t_son.size)
    # The sonar stamps its readings on its own clock: t_sonar = t_ref + offset.
    off, r = estimate_offset_signals(t_ref, x_ref, t_son + true, x_son, max_offset_s=30)
    assert abs(off - true) < 0.1
    assert r > 0.9


def test_offset_from_flat_signal_has_low_correlation():
    rng = np.random.default_rng(0)
    t = np.arange(0, 300.0)
    _, r = estimate_offset_signals(t, rng.normal(size=t.size), t, rng.normal(size=t.size))
    assert r < 0.5


@pytest.mark.parametrize("seed", range(5))
def test_offset_from_event_streams(seed):
    rng = np.random.default_rng(seed)
    true = rng.uniform(-15, 15)
    marks = np.sort(rng.uniform(0, 2000, 40))
    sonar = np.concatenate([marks[:32] + true + rng.normal(0, 0.3, 32),
                            rng.uniform(0, 2000, 20)])  # missed marks, extra detections
    off, n = estimate_offset_events(marks, sonar, max_offset_s=30, tolerance_s=1.0)
    assert abs(off - true) < 0.3
    assert n >= 28


def test_marks_csv_seconds_iso_header_and_bad_rows():
    text = ("time,note\n"
            "12.5,big school\n"
            "2024-06-01T10:00:00Z,\n"
            "2024-06-01T12:00:00+02:00,same instant\n"
            "not-a-time,oops\n"
            "\n"
            "# a comment\n"
            "30\n")
    events, errors = read_marks_csv(io.StringIO(text), boat="b1")
    assert [e.t for e in events] == [12.5, 1717236000.0, 1717236000.0, 30.0]
    assert events[0].note == "big school" and events[0].source == "manual"
    assert len(errors) == 1 and errors[0].startswith("line 5:")
    no_header, errs = read_marks_csv(io.StringIO("5,a\n6,b\n"), boat="b1", time_shift_s=1)
    assert [(e.t, e.note) for e in no_header] == [(4.0, "a"), (5.0, "b")] and not errs
    with pytest.raises(ValueError):
        parse_time_s("nan")
