"""A survey's samples as arrays: positions from the track, labels from fish events, variables.

Pure: messages in, numpy arrays out. The same alignment the habitat
operator uses (:class:`operators.habitat.labels.Track` interpolates a sample's
position between fixes by time; :func:`label_samples` gives label 1 when a
fish event lies within the tolerance of it), without the operator's stages,
so a store from ``oboat import`` or from a mission reads the same way. The
local frame sits at the mean of the fixes, so it does not depend on the
order the messages came in.
"""

from __future__ import annotations

from typing import Optional, Sequence

import msgspec
import numpy as np

from oboat.messages import FishEvent, GpsFix, WaterSample
from operators.geodesy import LocalFrame
from operators.habitat.features import sample_columns
from operators.habitat.labels import Track, label_samples

from .quality import without_implausible
from .units import VARIABLES

#: A variable is a default feature when at least this share of samples has it.
MIN_COVERAGE = 0.8


class Dataset(msgspec.Struct):
    """Positioned water samples with labels and variables (arrays of equal length)."""

    frame: LocalFrame
    t_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    label: np.ndarray
    columns: dict[str, np.ndarray]
    implausible: dict[str, int]
    n_samples: int  # before the ones without a position were left out
    n_no_position: int
    n_events: int
    track_e_m: np.ndarray
    track_n_m: np.ndarray


def frame_of(fixes: Sequence[GpsFix]) -> LocalFrame:
    """The local frame at the mean fix (order-independent)."""
    if not fixes:
        raise ValueError("no GPS fixes: samples have no position (import a GPX/NMEA track, "
                         "or a table with lat/lon columns)")
    lat = float(np.mean([f.lat_deg for f in fixes]))
    lon = float(np.mean([f.lon_deg for f in fixes]))
    return LocalFrame(lat, lon)


def build_dataset(fixes: Sequence[GpsFix], samples: Sequence[WaterSample],
                  events: Sequence[FishEvent], *, tolerance_s: float = 5.0,
                  frame: Optional[LocalFrame] = None, keep_implausible: bool = False) -> Dataset:
    """Samples with a position, their labels and their variables (see the module doc).

    Implausible values (:mod:`.quality`) become NaN unless ``keep_implausible``;
    their counts are in ``implausible`` either way.
    """
    fixes = [f for f in fixes if f.fix_quality > 0]
    frame = frame or frame_of(fixes)
    ft = np.array([f.t for f in fixes], float)
    fe, fn = frame.to_local(np.array([f.lat_deg for f in fixes]),
                            np.array([f.lon_deg for f in fixes]))
    track = Track(ft, fe, fn)
    samples = sorted(samples, key=lambda s: s.t)
    cols = sample_columns(samples)
    t = cols.pop("t")
    e, n = track.position_at(t)
    ok = np.isfinite(e)
    cols = {k: v[ok] for k, v in cols.items() if np.isfinite(v[ok]).any()}
    clean, counts = without_implausible(cols)
    if keep_implausible:
        clean = cols
    t, e, n = t[ok], e[ok], n[ok]
    lat, lon = frame.to_geodetic(e, n)
    ev_t = np.array([ev.t for ev in events], float)
    label = label_samples(t, ev_t, tolerance_s)
    return Dataset(frame=frame, t_s=t, east_m=np.asarray(e), north_m=np.asarray(n),
                   lat_deg=np.asarray(lat), lon_deg=np.asarray(lon), label=label, columns=clean,
                   implausible=counts, n_samples=len(samples), n_no_position=int((~ok).sum()),
                   n_events=len(events), track_e_m=track.east_m, track_n_m=track.north_m)


def default_features(ds: Dataset) -> list[str]:
    """Variables at least :data:`MIN_COVERAGE` of the samples have, less redundant ones.

    ``do_sat_pct`` is left out when ``do_mgl`` is in (one is the other at the
    sample's temperature), and ``salinity_psu`` when a conductivity is in (it
    is computed from it); ``depth_m`` and ``pressure_dbar`` are where the
    sensor was, not the water, and are left to ``--features``.
    """
    n = max(len(ds.t_s), 1)
    have = [k for k, v in ds.columns.items() if np.isfinite(v).sum() >= MIN_COVERAGE * n
            and np.nanstd(v) > 0]
    out = [k for k in have if k not in ("depth_m", "pressure_dbar")]
    if "do_mgl" in out and "do_sat_pct" in out:
        out.remove("do_sat_pct")
    if "salinity_psu" in out and ({"ec_us_cm", "spcond_us_cm"} & set(out)):
        out.remove("salinity_psu")
    # Canonical order first, then the rest by name: the same features in any store.
    known = [k for k in VARIABLES if k in out]
    return known + sorted(k for k in out if k not in VARIABLES)
