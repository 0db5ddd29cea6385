"""Fish echoes from echogram pings.

A ping is one column of echo strength (dB) per range bin from the surface.
Per ping:

1. the **noise floor** is a running median over ``noise_window_m`` of range
   (fish echoes are a few bins tall, so the median ignores them);
2. the **bottom** is the strongest echo below the blanking zone (its leading
   edge: where it first comes within 10 dB of its peak), made
   *persistent* by the median of the last ``bottom_window_pings`` picks, so a
   single strong fish is not taken for the bottom; no bottom when the
   strongest echo is less than ``bottom_min_db`` above the column's median
   (deep water);
3. bins in ``[blanking_m, bottom - bottom_margin_m)`` that exceed the floor by
   ``threshold_db`` are candidates; contiguous candidate bins form a run.

Runs of consecutive pings that overlap in range (within one bin) are joined
into one echo (a fish passing through the beam shows as a short arc), closed
when a ping does not continue it. A closed echo with at least ``min_bins``
candidate bins becomes a :class:`Detection` at its strongest bin.

Pure numpy/scipy; streaming (:class:`FishDetector`) and batch
(:func:`detect_fish`) share the same code.
"""

from __future__ import annotations

from collections import deque
from typing import Optional

import msgspec
import numpy as np
from scipy.ndimage import median_filter


class DetectParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Fish-detector settings (metres and dB)."""

    threshold_db: float = 10.0
    blanking_m: float = 0.5
    bottom_margin_m: float = 0.3
    noise_window_m: float = 2.0
    bottom_window_pings: int = 7
    bottom_min_db: float = 20.0
    min_bins: int = 2

    def __post_init__(self):
        if not self.threshold_db > 0:
            raise ValueError(f"threshold_db must be > 0, got {self.threshold_db}")
        if self.blanking_m < 0 or self.bottom_margin_m < 0:
            raise ValueError("blanking_m and bottom_margin_m must be >= 0")
        if not self.noise_window_m > 0:
            raise ValueError(f"noise_window_m must be > 0, got {self.noise_window_m}")
        if self.bottom_window_pings < 1 or self.min_bins < 1:
            raise ValueError("bottom_window_pings and min_bins must be >= 1")


class Detection(msgspec.Struct, frozen=True):
    """One fish echo: time of its strongest ping, depth and strength of its peak."""

    t_s: float
    depth_m: float
    strength_db: float
    excess_db: float
    n_pings: int
    n_bins: int


class _Echo:
    """An echo under construction: its extent in the last ping and its peak."""

    __slots__ = ("lo", "hi", "cur_lo", "cur_hi", "n_pings", "n_bins", "peak_excess", "peak")

    def __init__(self, lo: int, hi: int):
        self.lo, self.hi = lo, hi
        self.cur_lo, self.cur_hi = lo, hi
        self.n_pings = self.n_bins = 0
        self.peak_excess = -np.inf
        self.peak = (0.0, 0.0, 0.0)  # t, depth, strength


class FishDetector:
    """Streaming fish detector; feed pings in time order.

    Parameters
    ----------
    params : DetectParams
    """

    def __init__(self, params: DetectParams = DetectParams()):
        self.params = params
        self._bottoms: deque[int] = deque(maxlen=params.bottom_window_pings)
        self._open: list[_Echo] = []
        #: Pings rejected as malformed (empty, non-finite, bad bin size).
        self.rejected = 0
        #: Bottom depth of the last ping, m (None: no bottom in range).
        self.bottom_m: Optional[float] = None

    def process(self, t_s: float, amplitude_db, bin_m: float) -> list[Detection]:
        """Process one ping; returns the echoes this ping closed."""
        a = np.asarray(amplitude_db, dtype=float)
        if a.ndim != 1 or a.size < 3 or not (bin_m > 0) or not np.isfinite(t_s):
            self.rejected += 1
            return []
        if not np.isfinite(a).all():
            # A few dropped bins are tolerable; set them to the floor.
            good = np.isfinite(a)
            if good.sum() < a.size // 2:
                self.rejected += 1
                return []
            a = np.where(good, a, np.median(a[good]))
        p = self.params
        win = max(3, int(round(p.noise_window_m / bin_m)) | 1)
        floor = median_filter(a, size=win, mode="nearest")
        excess = a - floor
        blank = min(a.size, int(np.ceil(p.blanking_m / bin_m)))
        bottom = self._bottom_bin(a, blank)
        self.bottom_m = None if bottom is None else bottom * bin_m
        top = a.size if bottom is None else max(blank, bottom - int(np.ceil(p.bottom_margin_m / bin_m)))
        mask = np.zeros(a.size, bool)
        mask[blank:top] = excess[blank:top] > p.threshold_db
        # Open echoes all appeared in the previous ping; a run continues every
        # echo whose extent there overlaps it (bins touching count).
        touched: list[_Echo] = []
        for lo, hi in _runs(mask):
            hits = [e for e in self._open if e.lo <= hi and lo <= e.hi]
            if not hits:
                echo = _Echo(lo, hi)
            else:
                echo = hits[0]
                if echo not in touched:
                    echo.cur_lo, echo.cur_hi = lo, hi
                for other in hits[1:]:  # a run bridging two echoes merges them
                    if other in touched:
                        touched.remove(other)
                        echo.cur_lo = min(echo.cur_lo, other.cur_lo)
                        echo.cur_hi = max(echo.cur_hi, other.cur_hi)
                    _merge(echo, other)
                    self._open.remove(other)
            echo.cur_lo, echo.cur_hi = min(echo.cur_lo, lo), max(echo.cur_hi, hi)
            echo.n_bins += hi - lo
            k = lo + int(np.argmax(excess[lo:hi]))
            if excess[k] > echo.peak_excess:
                echo.peak_excess = float(excess[k])
                echo.peak = (float(t_s), (k + 0.5) * bin_m, float(a[k]))
            if echo not in touched:
                touched.append(echo)
        for e in touched:
            e.lo, e.hi = e.cur_lo, e.cur_hi
            e.n_pings += 1
        closed = [e for e in self._open if e not in touched]
        self._open = touched
        return self._emit(closed)

    def flush(self) -> list[Detection]:
        """Close every open echo (end of the record)."""
        closed, self._open = self._open, []
        return self._emit(closed)

    def _emit(self, echoes) -> list[Detection]:
        return [
            Detection(t_s=e.peak[0], depth_m=e.peak[1], strength_db=e.peak[2],
                      excess_db=e.peak_excess, n_pings=e.n_pings, n_bins=e.n_bins)
            for e in echoes if e.n_bins >= self.params.min_bins
        ]

    def _bottom_bin(self, a: np.ndarray, blank: int) -> Optional[int]:
        """The bottom's leading edge (bin), persistent over recent pings."""
        if blank >= a.size:
            return None
        col = a[blank:]
        k = int(np.argmax(col))
        if col[k] - np.median(col) < self.params.bottom_min_db:
            self._bottoms.append(-1)
        else:
            # The echo rises over a few bins; the edge is where it first comes
            # within 10 dB of its peak.
            weak = np.flatnonzero(col[: k + 1] < col[k] - 10.0)
            self._bottoms.append(blank + (int(weak[-1]) + 1 if weak.size else 0))
        picks = [b for b in self._bottoms if b >= 0]
        # A bottom only when most recent pings saw one.
        if 2 * len(picks) <= len(self._bottoms):
            return None
        return int(np.median(picks))


def _merge(into: _Echo, other: _Echo) -> None:
    into.n_bins += other.n_bins
    into.n_pings = max(into.n_pings, other.n_pings)
    # Later runs of this ping may overlap the other echo's last extent.
    into.lo, into.hi = min(into.lo, other.lo), max(into.hi, other.hi)
    if other.peak_excess > into.peak_excess:
        into.peak_excess, into.peak = other.peak_excess, other.peak


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open ``[lo, hi)`` runs of True."""
    d = np.diff(np.concatenate([[0], mask.view(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    return list(zip(starts.tolist(), ends.tolist()))


def detect_fish(t_s, echogram_db, bin_m: float, params: DetectParams = DetectParams()
                ) -> list[Detection]:
    """Batch detection over an echogram.

    Parameters
    ----------
    t_s : array (n_pings,)
        Ping times, s, increasing.
    echogram_db : array (n_pings, n_bins)
        Echo strength, dB, bin 0 at the surface.
    bin_m : float
        Range-bin size, m.
    """
    det = FishDetector(params)
    out: list[Detection] = []
    for t, col in zip(np.asarray(t_s, float), np.asarray(echogram_db, float)):
        out.extend(det.process(t, col, bin_m))
    out.extend(det.flush())
    out.sort(key=lambda d: d.t_s)
    return out
