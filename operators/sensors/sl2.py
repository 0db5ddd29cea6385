"""Lowrance fish-finder logs (SLG, SL2, SL3) through the ``sllib`` package.

Pure reading: a log file in, Oboat messages out. Each ping (frame) of one
channel (0 primary, 1 secondary, 2 downscan; 3-5 are side-scan, not
echograms from the surface) gives

- ``GpsFix`` when the frame has a position (Lowrance's spherical Mercator
  coordinates, decoded by sllib; speed knots -> m/s, course rad -> deg);
- ``Depth`` (feet -> m below the transducer, with the water temperature
  when the frame has one);
- ``EchoPing``: the frame's samples span ``upper_limit`` .. ``lower_limit``
  (feet); sample ``b`` is ``(b - 255) * db_per_count`` dB re full scale, as
  Ping2 profiles (operators.sensors.echogram), resampled onto ``bin_m`` bins
  from the surface.

``t`` of every message is the frame's ``time1`` (ms in the log, as s). sllib
prints and raises on a truncated frame: :func:`read_log` stops there and
counts it in ``counts["truncated"]``; a file that is not such a log is an
:class:`Sl2Error`.
"""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path
from typing import Iterator

import sllib

from oboat.messages import Depth, EchoPing, GpsFix

from .echogram import samples_to_column

FEET_M = 0.3048
KNOT_MPS = 1852.0 / 3600.0
#: Suffixes of the logs this module reads.
SUFFIXES = (".sl2", ".sl3", ".slg")


class Sl2Error(ValueError):
    """Not a Lowrance log, or unreadable."""


class Sl2Log:
    """A Lowrance log read frame by frame.

    Parameters
    ----------
    path : Path
    channel : int
        Which channel's pings to read (0 primary).
    bin_m : float
        EchoPing bin size, m.
    db_per_count : float
        Sample scale, dB per count.
    boat : str

    Attributes
    ----------
    counts : dict[str, int]
        ``frames`` read, ``other_channel`` skipped, ``no_samples`` (pings
        without samples or range), ``truncated`` (1 when the file ends inside a frame).
    """

    def __init__(self, path: Path, channel: int = 0, bin_m: float = 0.1,
                 db_per_count: float = 0.5, boat: str = "decode"):
        if not bin_m > 0 or not db_per_count > 0:
            raise ValueError("bin_m and db_per_count must be > 0")
        self.path, self.channel, self.bin_m = Path(path), channel, bin_m
        self.db_per_count, self.boat = db_per_count, boat
        self.counts = {"frames": 0, "other_channel": 0, "no_samples": 0, "truncated": 0}

    def messages(self) -> Iterator:
        """Every message of the log, in file order."""
        try:
            f = open(self.path, "rb")
        except OSError as exc:
            raise Sl2Error(f"cannot read {self.path}: {exc.strerror or exc}") from None
        with f:
            try:
                reader = self._quiet(lambda: sllib.Reader(f))
            except Exception:  # noqa: BLE001 - struct errors on a file too short for a header
                raise Sl2Error(f"{self.path}: not a Lowrance log (no header)") from None
            if reader.header.format not in (1, 2, 3):
                raise Sl2Error(f"{self.path}: not a Lowrance log (format {reader.header.format})")
            while True:
                try:
                    frame = self._quiet(lambda: next(reader))
                except StopIteration:
                    return
                except Exception:  # noqa: BLE001 - sllib raises bare Exception on a cut frame
                    self.counts["truncated"] += 1
                    return
                self.counts["frames"] += 1
                if getattr(frame, "channel", 0) != self.channel:
                    self.counts["other_channel"] += 1
                    continue
                yield from self._frame(frame)

    @staticmethod
    def _quiet(fn):
        # sllib prints to stdout on a short read; keep stdout for our messages
        with contextlib.redirect_stdout(io.StringIO()):
            return fn()

    def _frame(self, fr) -> Iterator:
        t = getattr(fr, "time1", 0) / 1000.0
        if getattr(fr, "has_position", False):
            course = getattr(fr, "course", None)
            yield GpsFix(boat=self.boat, t=t, lat_deg=fr.latitude, lon_deg=fr.longitude,
                         mode=2, speed_mps=(fr.gps_speed * KNOT_MPS
                                            if getattr(fr, "has_gps_speed", False) else None),
                         course_deg=(math.degrees(course) % 360.0
                                     if getattr(fr, "has_track", False) and course is not None
                                     else None))
        depth_m = getattr(fr, "water_depth", 0.0) * FEET_M
        if depth_m > 0:
            temp = fr.temperature if getattr(fr, "has_temperature", False) else None
            yield Depth(boat=self.boat, t=t, depth_m=depth_m, water_temp_c=temp)
        packet = getattr(fr, "packet", b"")
        top_m = getattr(fr, "upper_limit", 0.0) * FEET_M
        bottom_m = getattr(fr, "lower_limit", 0.0) * FEET_M
        if not packet or not bottom_m > top_m or top_m < 0:
            self.counts["no_samples"] += 1
            return
        bin_m, amps = samples_to_column(packet, top_m, (bottom_m - top_m) / len(packet),
                                        self.db_per_count, 0.0, self.bin_m)
        yield EchoPing(boat=self.boat, t=t, bin_m=bin_m, amplitude_db=amps)
