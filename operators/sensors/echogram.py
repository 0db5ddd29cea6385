"""Echogram columns from a sounder's raw samples (Ping2 profiles, Lowrance SL2 pings).

Pure numpy. A sounder sends unsigned 8-bit samples spanning a range window
that changes from ping to ping; Oboat's ``EchoPing`` is dB per fixed range
bin from the surface, so that the fish detector can follow echoes and the
bottom from ping to ping by bin.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np


def samples_to_column(samples: bytes, top_m: float, step_m: float, db_per_count: float,
                      gain_db: float = 0.0, bin_m: Optional[float] = None) -> tuple[float, list[float]]:
    """8-bit samples -> ``(bin_m, amplitude_db)`` from the surface.

    Parameters
    ----------
    samples : bytes
        One sample per ``step_m`` of range, the first centred at ``top_m + step_m / 2``.
    top_m : float
        Range of the first sample's upper edge below the surface (scan start
        plus transducer depth), m.
    step_m : float
        Range per sample, m (> 0).
    db_per_count : float
        Sample scale: ``(b - 255) * db_per_count`` dB re full scale.
    gain_db : float
        Receiver gain, removed from every sample (dB).
    bin_m : float, optional
        Output bin size, m: each bin is the mean of the samples centred in it,
        interpolated where it holds none. None keeps the samples' own bins.

    Bins above ``top_m`` get the value of a zero sample (not sampled).
    """
    if not samples or not step_m > 0 or top_m < 0:
        raise ValueError("need samples, step_m > 0 and top_m >= 0")
    db = (np.frombuffer(samples, np.uint8).astype(float) - 255.0) * db_per_count - gain_db
    floor = -255.0 * db_per_count - gain_db
    if bin_m is None:
        return step_m, np.concatenate([np.full(int(round(top_m / step_m)), floor), db]).tolist()
    if not bin_m > 0:
        raise ValueError(f"bin_m must be > 0, got {bin_m}")
    centres = top_m + (np.arange(len(db)) + 0.5) * step_m
    n_out = int(math.ceil((top_m + len(db) * step_m) / bin_m - 1e-9))
    idx = np.minimum((centres // bin_m).astype(int), n_out - 1)
    count = np.bincount(idx, minlength=n_out)
    total = np.bincount(idx, weights=db, minlength=n_out)
    out_c = (np.arange(n_out) + 0.5) * bin_m
    amps = np.where(count > 0, total / np.maximum(count, 1), np.interp(out_c, centres, db, left=floor))
    return float(bin_m), amps.tolist()
