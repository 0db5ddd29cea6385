"""Seeded synthetic data for the habitat tests and the benchmark.

- :func:`make_echogram`: noise floor, surface clutter, a bottom echo at a
  slowly varying depth with a sediment tail, and fish echoes of varying
  strength, height and duration (the truth is returned).
- :func:`make_survey`: smooth random water fields over a 300 x 200 m area,
  a zig-zag track sampled every few seconds, fish presence drawn from a known
  logistic truth of the standardised fields.
"""

from __future__ import annotations

import numpy as np
from scipy.special import expit

from operators.geodesy import LocalFrame

FEATURES = ("ph", "temp_c", "do_mgl", "turbidity_ntu")


# ------------------------------------------------------------------ echograms


def make_echogram(seed: int, n_pings: int = 2000, bin_m: float = 0.05, range_m: float = 20.0,
                  n_fish: int = 250, noise_sd_db: float = 2.0, blanking_m: float = 0.5):
    """An echogram with known fish echoes.

    Returns
    -------
    t_s : (n_pings,) ping times (0.2 s apart)
    echogram_db : (n_pings, n_bins)
    fish : list of dicts ``ping0, ping1`` (inclusive), ``depth_m``, ``height_bins``,
        ``excess_db``
    bottom_m : (n_pings,) bottom depth
    """
    rng = np.random.default_rng(seed)
    n_bins = int(round(range_m / bin_m))
    depth = (np.arange(n_bins) + 0.5) * bin_m
    p = np.arange(n_pings)
    phase = rng.uniform(0, 2 * np.pi, 3)
    bottom_m = 10.0 + 3.0 * np.sin(2 * np.pi * p / 1500 + phase[0]) \
        + 1.5 * np.sin(2 * np.pi * p / 400 + phase[1]) + 0.3 * np.sin(2 * np.pi * p / 60 + phase[2])
    # Imperfect time-varied gain leaves a slow trend in the floor with range.
    floor = -75.0 + 4.0 * depth / range_m
    amp = floor[None, :] + rng.normal(0, noise_sd_db, (n_pings, n_bins))
    amp += rng.normal(0, 1.0, (n_pings, 1))  # per-ping gain jitter
    amp[:, depth < 0.4] += 35.0  # ring-down and bubbles under the transducer
    bottom_bin = (bottom_m / bin_m).astype(int)
    for i in range(n_pings):
        b = bottom_bin[i]
        tail = np.arange(n_bins - b)
        amp[i, b:] = np.maximum(amp[i, b:], -20.0 - 0.6 * tail + rng.normal(0, 2, tail.size))
        amp[i, b - 1] = max(amp[i, b - 1], -40.0)
    fish = []
    tries = 0
    while len(fish) < n_fish and tries < 50 * n_fish:
        tries += 1
        dur = int(rng.integers(1, 5))
        p0 = int(rng.integers(0, n_pings - dur))
        p1 = p0 + dur - 1
        height = int(rng.integers(2, 6))
        lo_m = blanking_m + 0.3
        hi_m = bottom_m[p0:p1 + 1].min() - 0.7
        if hi_m <= lo_m:
            continue
        d = rng.uniform(lo_m, hi_m)
        if any(abs(f["ping0"] - p0) < 8 and abs(f["depth_m"] - d) < 1.0 for f in fish):
            continue
        excess = rng.uniform(13.0, 30.0)
        c = int(d / bin_m)
        for k, i in enumerate(range(p0, p1 + 1)):
            # A fish crossing the beam is strongest in its middle ping.
            taper = 3.0 * abs(k - (dur - 1) / 2) / max(1, dur)
            lo = c - height // 2
            prof = excess - taper - 2.0 * np.abs(np.arange(height) - (height - 1) / 2)
            amp[i, lo:lo + height] = np.maximum(amp[i, lo:lo + height],
                                                floor[lo:lo + height] + prof)
        fish.append(dict(ping0=p0, ping1=p1, depth_m=(c + 0.5) * bin_m, height_bins=height,
                         excess_db=excess))
    return 0.2 * p.astype(float), amp, fish, bottom_m


def match_detections(detections, fish, t_s, bin_m: float):
    """Match detections to true fish; returns (n_found, n_false)."""
    ping_of = {float(t): i for i, t in enumerate(t_s)}
    found = set()
    n_false = 0
    for d in detections:
        i = ping_of[d.t_s]
        hit = None
        for j, f in enumerate(fish):
            if f["ping0"] - 1 <= i <= f["ping1"] + 1 and \
                    abs(d.depth_m - f["depth_m"]) <= (f["height_bins"] / 2 + 2) * bin_m:
                hit = j
                break
        if hit is None or hit in found:
            n_false += 1  # a duplicate of a fish already found is false too
        else:
            found.add(hit)
    return len(found), n_false


# --------------------------------------------------------------------- surveys


def smooth_field(rng, east_m, north_m, length_m: float, n_waves: int = 12):
    """A smooth random field: sum of random plane waves (zero mean, unit-ish sd)."""
    k = rng.normal(0, 1.0 / length_m, (n_waves, 2))
    ph = rng.uniform(0, 2 * np.pi, n_waves)
    z = np.cos(np.outer(east_m, k[:, 0]) + np.outer(north_m, k[:, 1]) + ph).sum(1)
    return z * np.sqrt(2.0 / n_waves)


class Lake:
    """Smooth water fields over a 300 x 200 m area and a logistic fish truth.

    ``value(name, e, n)`` gives a field; ``p_fish(e, n)`` the true probability
    ``sigmoid(w . z + b)`` with ``z`` the fields standardised by their
    generating mean/sd.
    """

    MEAN = np.array([7.5, 18.0, 8.0, 10.0])
    SD = np.array([0.4, 2.0, 1.5, 4.0])

    def __init__(self, seed: int, w=(1.5, -1.0, 2.0, -0.8), b: float = -1.5,
                 length_m: float = 60.0):
        self.rng = np.random.default_rng(seed)
        self.w = np.asarray(w, float)
        self.b = float(b)
        self._seeds = self.rng.integers(0, 2**31, 4)
        self.length_m = length_m

    def fields(self, east_m, north_m):
        """(n, 4) water parameters at points."""
        z = np.column_stack([
            smooth_field(np.random.default_rng(int(s)), east_m, north_m, self.length_m)
            for s in self._seeds
        ])
        return self.MEAN + self.SD * z

    def p_fish(self, east_m, north_m):
        z = (self.fields(east_m, north_m) - self.MEAN) / self.SD
        return expit(z @ self.w + self.b)


def zigzag(x0, y0, x1, y1, n_strips: int):
    """Waypoints of a boustrophedon over a rectangle, strips along east."""
    ys = np.linspace(y0, y1, n_strips)
    pts = []
    for i, y in enumerate(ys):
        xs = (x0, x1) if i % 2 == 0 else (x1, x0)
        pts += [(xs[0], y), (xs[1], y)]
    return np.array(pts)


def sample_route(waypoints, speed_mps: float, dt_s: float, t0_s: float = 0.0):
    """Positions every ``dt_s`` along a polyline at constant speed."""
    seg = np.diff(waypoints, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    s_wp = np.concatenate([[0.0], np.cumsum(length)])
    t = np.arange(0.0, s_wp[-1] / speed_mps, dt_s)
    s = t * speed_mps
    e = np.interp(s, s_wp, waypoints[:, 0])
    n = np.interp(s, s_wp, waypoints[:, 1])
    return t0_s + t, e, n


FRAME = LocalFrame(59.9, 10.7)
