"""Distance driven from a noisy GPS track: a smoothed dead-band odometer.

Summing the segments of a GPS track sums its noise too: a boat waiting at
the dock for an hour at 2 Hz, with fixes jittering by half a metre, "drives"
kilometres (the default mission's report once said 23.9 km for 5.0 km
driven). The odometer first averages the fixes over a short time window
(the jitter from fix to fix), then counts distance only once the averaged
position has moved ``deadband_m`` from the last counted point (the anchor),
and moves the anchor there: the receiver's slow wander inside the dead band
adds nothing, and a boat under way is measured by chords ``deadband_m`` or
more long, within a few per cent of a survey's lanes and turns. What is
left is the wander that leaves the dead band: tens of metres per hour at
rest with the simulator's GNSS errors (tests/viz/test_viz_odometer.py).
Pure numpy.
"""

from __future__ import annotations

import numpy as np

#: Averaging window, s: ten fixes at 2 Hz, 7.5 m of a lane at 1.5 m/s.
WINDOW_S = 5.0
#: Dead band, m: over three times the simulator's (and a consumer
#: receiver's) wandering error of 1.5 m per axis.
DEADBAND_M = 5.0


def smooth_track(t_s, points_en, window_s: float = WINDOW_S) -> np.ndarray:
    """Each point replaced by the mean of the points within ``window_s`` / 2 of its time.

    ``t_s`` must be non-decreasing; rows with NaN are dropped first.
    """
    t = np.asarray(t_s, float).ravel()
    p = np.asarray(points_en, float).reshape(-1, 2)
    ok = np.isfinite(p).all(axis=1) & np.isfinite(t)
    t, p = t[ok], p[ok]
    if len(p) == 0 or window_s <= 0:
        return p
    c = np.vstack([np.zeros((1, 2)), np.cumsum(p, axis=0)])
    lo = np.searchsorted(t, t - window_s / 2, side="left")
    hi = np.searchsorted(t, t + window_s / 2, side="right")
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def odometer_m(t_s, points_en, window_s: float = WINDOW_S, deadband_m: float = DEADBAND_M) -> float:
    """Distance driven along a GPS track (m), its noise filtered.

    Parameters
    ----------
    t_s : array (n,)
        Fix times, s, non-decreasing.
    points_en : array (n, 2)
        East/north positions, metres; NaN rows are skipped.
    window_s : float
        Averaging window (s; 0 = none), see :func:`smooth_track`.
    deadband_m : float
        Movement from the last counted point below which nothing is counted, m.

    Returns
    -------
    float
        The sum of the chords between successive anchor points and from
        the last one to the end, m.
    """
    if not deadband_m > 0:
        raise ValueError(f"deadband_m must be > 0, got {deadband_m}")
    p = smooth_track(t_s, points_en, window_s)
    if len(p) < 2:
        return 0.0
    total = 0.0
    anchor = p[0]
    for q in p[1:]:
        d = float(np.hypot(q[0] - anchor[0], q[1] - anchor[1]))
        if d >= deadband_m:
            total += d
            anchor = q
    # The way from the last anchor to the end: under one dead band, noise or not.
    return total + float(np.hypot(*(p[-1] - anchor)))
