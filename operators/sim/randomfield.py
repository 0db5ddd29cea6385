"""Smooth seeded random fields in the plane: random Fourier features.

``f(x) = sqrt(2 / K) * sum_k cos(w_k . x + phi_k + rate_k * t)`` with
``w_k ~ N(0, I / length_m^2)`` approximates a stationary Gaussian process with
a squared-exponential covariance of length scale ``length_m`` and unit
variance. Each feature's phase drifts at its own slow rate, so the field
changes smoothly in time (``drift_period_s`` is the typical period).
"""

from __future__ import annotations

import numpy as np


class RandomField:
    """A unit-variance smooth random field in east/north metres.

    Parameters
    ----------
    rng : numpy Generator
        Source of the field's randomness (seeded by the caller).
    length_m : float
        Correlation length, metres.
    n_features : int
        Number of Fourier features (more = closer to Gaussian).
    drift_period_s : float
        Typical period of the phase drift, seconds (``inf`` = static).
    """

    def __init__(self, rng: np.random.Generator, length_m: float, n_features: int = 64,
                 drift_period_s: float = np.inf):
        if not length_m > 0:
            raise ValueError(f"length_m must be > 0, got {length_m}")
        if n_features < 1:
            raise ValueError(f"n_features must be >= 1, got {n_features}")
        self.length_m = float(length_m)
        self.omega = rng.normal(0.0, 1.0 / length_m, size=(n_features, 2))
        self.phase = rng.uniform(0.0, 2.0 * np.pi, size=n_features)
        if np.isfinite(drift_period_s):
            self.rate = rng.normal(0.0, 2.0 * np.pi / drift_period_s, size=n_features)
        else:
            self.rate = np.zeros(n_features)
        self.norm = np.sqrt(2.0 / n_features)
        self._omega_e = np.ascontiguousarray(self.omega[:, 0])
        self._omega_n = np.ascontiguousarray(self.omega[:, 1])

    def __call__(self, east_m, north_m, t_s=0.0) -> np.ndarray:
        """Field value (about N(0, 1)) at points and time; broadcasts like numpy."""
        if np.ndim(east_m) == 0 and np.ndim(north_m) == 0 and np.ndim(t_s) == 0:
            # One point (every probe reading): the same sum without the broadcasting,
            # whose overhead cost more than the 64 cosines.
            arg = (float(east_m) * self._omega_e + float(north_m) * self._omega_n
                   + self.phase + float(t_s) * self.rate)
            return self.norm * np.cos(arg).sum()
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        t = np.asarray(t_s, dtype=float)
        shape = np.broadcast_shapes(e.shape, n.shape, t.shape)
        e, n, t = (np.broadcast_to(a, shape).ravel() for a in (e, n, t))
        arg = (np.outer(e, self.omega[:, 0]) + np.outer(n, self.omega[:, 1])
               + self.phase + np.outer(t, self.rate))
        return (self.norm * np.cos(arg).sum(axis=1)).reshape(shape)
