"""Labels from sonar: align fish events with the track and the water samples.

Every water sample gets label 1 when a fish event lies within a tolerance of
it (seconds, and optionally metres along the track), 0 otherwise — the
paper's reading of the fish-finder screen against the sample log, done with
``searchsorted`` instead of by eye.

Clock convention: ``offset_s`` is *sonar clock minus reference clock* (the
GPS/water clock), so an event stamped ``t_sonar`` happened at reference time
``t_sonar - offset_s``. :func:`estimate_offset_signals` estimates it from one
quantity seen on both clocks (the sounder's water temperature against the
temperature probe, or paired depth readings); :func:`estimate_offset_events`
from two event streams (manual marks against sonar detections).

Pure numpy; positions via :class:`operators.geodesy.LocalFrame`.
"""

from __future__ import annotations

import csv
import io
import math
from datetime import datetime, timezone
from typing import Iterable, Optional, Sequence

import numpy as np

from oboat.messages import FishEvent, GpsFix
from operators.geodesy import LocalFrame


# ------------------------------------------------------------------- the track


class Track:
    """A boat track in local metres, sorted by time, for interpolation.

    Parameters
    ----------
    t_s : array (n,)
        Fix times, s (any order; duplicates keep the last fix).
    east_m, north_m : array (n,)
        Positions in a :class:`LocalFrame`, m.
    """

    def __init__(self, t_s, east_m, north_m):
        t = np.asarray(t_s, dtype=float)
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        if not (t.shape == e.shape == n.shape) or t.ndim != 1:
            raise ValueError("track arrays must be 1-D and of equal length")
        ok = np.isfinite(t) & np.isfinite(e) & np.isfinite(n)
        t, e, n = t[ok], e[ok], n[ok]
        order = np.argsort(t, kind="stable")
        t, e, n = t[order], e[order], n[order]
        # np.interp needs strictly increasing x: keep the last fix of a tie.
        keep = np.append(t[1:] != t[:-1], True) if t.size else np.zeros(0, bool)
        self.t_s, self.east_m, self.north_m = t[keep], e[keep], n[keep]
        step = np.hypot(np.diff(self.east_m), np.diff(self.north_m))
        #: Distance travelled along the track at each fix, m.
        self.along_m = np.concatenate([[0.0], np.cumsum(step)]) if self.t_s.size else self.t_s

    def __len__(self) -> int:
        return int(self.t_s.size)

    @classmethod
    def from_fixes(cls, fixes: Iterable[GpsFix], frame: LocalFrame) -> "Track":
        """A track from GPS fixes; fixes without a position (quality 0) are skipped."""
        rows = [(f.t, f.lat_deg, f.lon_deg) for f in fixes if f.fix_quality > 0]
        arr = np.array(rows, dtype=float).reshape(-1, 3)
        e, n = frame.to_local(arr[:, 1], arr[:, 2])
        return cls(arr[:, 0], e, n)

    def position_at(self, t_s):
        """Interpolate the position at times ``t_s`` (linear in local metres).

        Returns
        -------
        east_m, north_m : arrays like ``t_s``
            NaN outside the track's time span (no extrapolation: a sample
            taken before the first fix has no trustworthy position).
        """
        t = np.asarray(t_s, dtype=float)
        if len(self) == 0:
            nan = np.full(t.shape, np.nan)
            return nan, nan.copy()
        e = np.interp(t, self.t_s, self.east_m)
        n = np.interp(t, self.t_s, self.north_m)
        out = ~((t >= self.t_s[0]) & (t <= self.t_s[-1]))
        e[out] = np.nan
        n[out] = np.nan
        return e, n

    def along_at(self, t_s):
        """Distance along the track at times ``t_s``, m (NaN outside the span)."""
        t = np.asarray(t_s, dtype=float)
        if len(self) == 0:
            return np.full(t.shape, np.nan)
        s = np.interp(t, self.t_s, self.along_m)
        s[~((t >= self.t_s[0]) & (t <= self.t_s[-1]))] = np.nan
        return s


# ---------------------------------------------------------------------- labels


def count_events_near(sample_t_s, event_t_s, tolerance_s: float, *, offset_s: float = 0.0,
                      track: Optional[Track] = None,
                      tolerance_m: Optional[float] = None) -> np.ndarray:
    """Count the fish events within tolerance of each sample.

    Parameters
    ----------
    sample_t_s : array (n,)
        Water-sample times, reference clock, s.
    event_t_s : array (m,)
        Fish-event times, sonar clock, s.
    tolerance_s : float
        An event counts when ``|t_event - t_sample| <= tolerance_s``.
    offset_s : float
        Sonar clock minus reference clock, s.
    track : Track, optional
        Needed with ``tolerance_m``.
    tolerance_m : float, optional
        Also require the distance along the track between sample and event to
        be ``<= tolerance_m`` (a boat that is stopped still covers no ground,
        so a purely spatial tolerance would label a whole pause as fish).

    Returns
    -------
    counts : int array (n,)
    """
    if not tolerance_s >= 0:
        raise ValueError(f"tolerance_s must be >= 0, got {tolerance_s}")
    ts = np.asarray(sample_t_s, dtype=float)
    te = np.sort(np.asarray(event_t_s, dtype=float) - offset_s)
    te = te[np.isfinite(te)]
    lo = np.searchsorted(te, ts - tolerance_s, side="left")
    hi = np.searchsorted(te, ts + tolerance_s, side="right")
    if tolerance_m is not None:
        if track is None:
            raise ValueError("tolerance_m needs a track")
        if not tolerance_m >= 0:
            raise ValueError(f"tolerance_m must be >= 0, got {tolerance_m}")
        # Along-track distance is non-decreasing in time, so the events within
        # tolerance_m of a sample are a contiguous run of the time-sorted events
        # and intersect the time window as one run too.
        se = track.along_at(te)
        ss = track.along_at(ts)
        valid_e = np.isfinite(se)
        te_v, se_v = te[valid_e], se[valid_e]
        # Re-index into the valid events only; events off the track never count.
        lo = np.searchsorted(te_v, ts - tolerance_s, side="left")
        hi = np.searchsorted(te_v, ts + tolerance_s, side="right")
        lo_m = np.searchsorted(se_v, ss - tolerance_m, side="left")
        hi_m = np.searchsorted(se_v, ss + tolerance_m, side="right")
        lo = np.maximum(lo, lo_m)
        hi = np.minimum(hi, hi_m)
        hi[~np.isfinite(ss)] = 0
    counts = np.maximum(hi - lo, 0)
    counts[~np.isfinite(ts)] = 0
    return counts.astype(np.int64)


def label_samples(sample_t_s, event_t_s, tolerance_s: float, **kw) -> np.ndarray:
    """Label 1 for samples with a fish event within tolerance, else 0.

    Same parameters as :func:`count_events_near`; returns an int8 array.
    """
    return (count_events_near(sample_t_s, event_t_s, tolerance_s, **kw) > 0).astype(np.int8)


# --------------------------------------------------------------- clock offsets


def estimate_offset_signals(ref_t_s, ref_x, other_t_s, other_x, *, max_offset_s: float = 30.0,
                            step_s: float = 0.1) -> tuple[float, float]:
    """Estimate ``offset = other clock - reference clock`` from one quantity seen on both.

    For each candidate offset the other series is interpolated at
    ``ref_t + offset`` and its Pearson correlation with the reference is
    computed; the best candidate is refined by a parabola through its
    neighbours.

    Parameters
    ----------
    ref_t_s, ref_x : arrays
        The reference series (e.g. probe temperature on the water clock).
    other_t_s, other_x : arrays
        The same quantity on the other clock (e.g. the sounder's water
        temperature on the sonar clock).
    max_offset_s, step_s : float
        Search range ``[-max, +max]`` and grid step, s.

    Returns
    -------
    offset_s, correlation : float
        The estimate and its correlation. Limits: the signal must vary on a
        time scale longer than ``step_s`` and shorter than the record (a flat
        field gives no information: correlation near 0 — check it); the
        estimate is resolved to a fraction of ``step_s``; periodic signals
        (regular zig-zag legs) can alias by a leg period, so keep
        ``max_offset_s`` below half of it.
    """
    if not (max_offset_s > 0 and step_s > 0):
        raise ValueError("max_offset_s and step_s must be > 0")
    rt, rx = _clean_series(ref_t_s, ref_x)
    ot, ox = _clean_series(other_t_s, other_x)
    if rt.size < 3 or ot.size < 3:
        raise ValueError("need at least 3 finite points in each series")
    offsets = np.arange(-max_offset_s, max_offset_s + step_s / 2, step_s)
    q = rt[None, :] + offsets[:, None]
    inside = (q >= ot[0]) & (q <= ot[-1])
    y = np.interp(q, ot, ox)
    x = np.broadcast_to(rx, q.shape)
    n = inside.sum(axis=1)
    w = inside.astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx = (x * w).sum(1) / n
        my = (y * w).sum(1) / n
        dx = (x - mx[:, None]) * w
        dy = (y - my[:, None]) * w
        r = (dx * dy).sum(1) / np.sqrt((dx**2).sum(1) * (dy**2).sum(1))
    # Too little overlap makes a correlation meaningless.
    r[n < max(3, rt.size // 4)] = np.nan
    if not np.isfinite(r).any():
        raise ValueError("series do not overlap within the offset range")
    k = int(np.nanargmax(r))
    best = offsets[k]
    if 0 < k < offsets.size - 1 and np.isfinite(r[k - 1]) and np.isfinite(r[k + 1]):
        denom = r[k - 1] - 2 * r[k] + r[k + 1]
        if denom < 0:
            best += 0.5 * step_s * (r[k - 1] - r[k + 1]) / denom
    return float(best), float(r[k])


def estimate_offset_events(ref_t_s, other_t_s, *, max_offset_s: float = 30.0,
                           tolerance_s: float = 1.0) -> tuple[float, int]:
    """Estimate ``offset = other clock - reference clock`` from two event streams.

    Every pair (ref, other) whose difference lies within ``max_offset_s`` votes
    for its difference; the offset is the median of the differences in the
    densest window of width ``2 * tolerance_s``. Used for manual marks against
    sonar detections of the same fish.

    Returns
    -------
    offset_s : float
    n_matched : int
        Pairs in the densest window (0 when nothing matched: the offset is then
        0 and meaningless).
    """
    r = np.sort(np.asarray(ref_t_s, float))
    o = np.sort(np.asarray(other_t_s, float))
    r, o = r[np.isfinite(r)], o[np.isfinite(o)]
    lo = np.searchsorted(o, r - max_offset_s, side="left")
    hi = np.searchsorted(o, r + max_offset_s, side="right")
    counts = hi - lo
    if counts.sum() == 0:
        return 0.0, 0
    idx = np.repeat(np.arange(r.size), counts)
    start = np.repeat(lo, counts)
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    d = np.sort(o[start + within] - r[idx])
    # Densest window: for each difference, how many lie in [d, d + 2 tol].
    end = np.searchsorted(d, d + 2 * tolerance_s, side="right")
    k = int(np.argmax(end - np.arange(d.size)))
    window = d[k:end[k]]
    return float(np.median(window)), int(window.size)


def _clean_series(t, x):
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    ok = np.isfinite(t) & np.isfinite(x)
    order = np.argsort(t[ok], kind="stable")
    t, x = t[ok][order], x[ok][order]
    keep = np.append(t[1:] != t[:-1], True) if t.size else np.zeros(0, bool)
    return t[keep], x[keep]


# ---------------------------------------------------------------- manual marks


def parse_time_s(text: str) -> float:
    """Seconds from a float string or an ISO-8601 timestamp (naive = UTC) -> epoch s."""
    s = text.strip()
    try:
        v = float(s)
    except ValueError:
        pass
    else:
        if not math.isfinite(v):
            raise ValueError(f"time is not finite: {text!r}")
        return v
    if s.endswith(("Z", "z")):
        s = s[:-1] + "+00:00"
    dt = datetime.fromisoformat(s)  # raises ValueError with the text
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.timestamp()


def read_marks_csv(source, *, boat: str, time_shift_s: float = 0.0
                   ) -> tuple[list[FishEvent], list[str]]:
    """Read manual fish marks from CSV: ``time[,note]``, an optional header.

    Parameters
    ----------
    source : str | os.PathLike | file-like
        A path, or an open text stream.
    boat : str
        The boat id the events are stamped with.
    time_shift_s : float
        Subtracted from every time (e.g. the mission's start epoch when
        mission time is not UTC).

    Returns
    -------
    events : list[FishEvent]
        ``source="manual"``, in file order.
    errors : list[str]
        One line per skipped row (``"line 7: ..."``); bad rows never abort.
    """
    if hasattr(source, "read"):
        text = source.read()
    else:
        with open(source, newline="", encoding="utf-8") as fh:
            text = fh.read()
    events: list[FishEvent] = []
    errors: list[str] = []
    time_col, note_col = 0, 1
    first = True
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if first:
            first = False
            if _is_header(row):
                names = [c.strip().lower() for c in row]
                time_col = next((i for i, c in enumerate(names) if c in _TIME_NAMES), 0)
                note_col = names.index("note") if "note" in names else -1
                continue
        try:
            t = parse_time_s(row[time_col]) - time_shift_s
        except (ValueError, IndexError) as exc:
            errors.append(f"line {lineno}: {exc}")
            continue
        note = row[note_col].strip() if 0 <= note_col < len(row) and note_col != time_col else ""
        events.append(FishEvent(boat=boat, t=t, source="manual", note=note))
    return events, errors


_TIME_NAMES = ("time", "t", "t_s", "timestamp", "utc")


def _is_header(row: Sequence[str]) -> bool:
    return any(c.strip().lower() in _TIME_NAMES for c in row)
