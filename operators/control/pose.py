"""The pilot's pose: position, speed and course from the GPS, heading and rate from the compass.

:class:`Pose` is pure: fed with ``GpsFix`` and ``Heading`` messages and the
mission time they were received, it keeps the latest valid pose in the
pilot's local east/north frame and says what each message gave the
motion-failure test (a velocity over ground from SOG/COG, a yaw rate).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Optional

import numpy as np

from oboat.messages import GpsFix, Heading
from operators.domain.boat import mount_offset_en
from operators.geodesy import LocalFrame

from .pid import wrap_pi


class Pose:
    """The latest valid pose.

    Parameters
    ----------
    frame : LocalFrame
        Local east/north frame (m).
    heading_baseline_s, max_gap_s : float
        Without a rate of turn from the compass, the rate is the mean over at
        least ``heading_baseline_s`` of headings, given only when the span is
        at most ``heading_baseline_s + max_gap_s`` (s; ``MotionParams``).
    antenna_xy_m : (x_m, y_m)
        Where the GPS antenna sits, forward and starboard of the hull centre, m
        (the boat's ``sensors.gps_antenna``): a fix is moved to the hull centre
        with the latest heading (as received while no heading is known), and
        its velocity with the latest rate of turn.

    Attributes
    ----------
    pos_en : array (2,) or None
        East/north position, m.
    lat_deg, lon_deg : float
        The position of the hull centre (NaN before the first fix).
    speed_mps : float
        Speed over ground, m/s.
    cog_rad, heading_rad, rate_radps : float or None
        Course over ground, heading (clockwise from north), rate of turn.
    velocity_en : (east_mps, north_mps) or None
        The velocity over ground of the last accepted fix, from SOG/COG
        (None when the fix had no course or speed).
    rate_sample : (t_s, rate_radps) or None
        The yaw rate the last accepted heading gave the motion test.
    """

    def __init__(self, frame: LocalFrame, heading_baseline_s: float, max_gap_s: float,
                 antenna_xy_m: tuple[float, float] = (0.0, 0.0)):
        self.frame = frame
        self.antenna_xy_m = (float(antenna_xy_m[0]), float(antenna_xy_m[1]))
        self.heading_baseline_s = heading_baseline_s
        self.max_gap_s = max_gap_s
        self.pos_en: Optional[np.ndarray] = None
        self.lat_deg = float("nan")
        self.lon_deg = float("nan")
        self.speed_mps = 0.0
        self.heading_rad: Optional[float] = None
        self.rate_radps: Optional[float] = None
        self.cog_rad: Optional[float] = None
        self.velocity_en: Optional[tuple[float, float]] = None
        self.rate_sample: Optional[tuple[float, float]] = None
        self._headings: deque = deque()  # (t, heading rad) for a rate when the compass has none
        self._last_fix: Optional[tuple[float, np.ndarray]] = None

    def update_gps(self, fix: GpsFix, t: float) -> bool:
        """Take a fix received at ``t`` (s); False for an invalid one (quality 0,
        mode 1, not navigable, non-finite), which changes nothing."""
        if fix.fix_quality == 0 or fix.mode < 2 or not fix.navigable or not (
                math.isfinite(fix.lat_deg) and math.isfinite(fix.lon_deg)):
            return False
        e, n = self.frame.to_local(fix.lat_deg, fix.lon_deg)
        p = np.array([float(e), float(n)])
        # Without an offset the fix is kept as received, to the bit (a round trip
        # through the local frame would move the last digits of lat/lon).
        lever = self.antenna_xy_m != (0.0, 0.0) and self.heading_rad is not None
        if lever:
            de, dn = mount_offset_en(*self.antenna_xy_m, self.heading_rad)
            p -= (de, dn)
        if fix.speed_mps is not None and math.isfinite(fix.speed_mps):
            self.speed_mps = float(fix.speed_mps)
        elif self._last_fix is not None and t > self._last_fix[0]:
            self.speed_mps = float(np.hypot(*(p - self._last_fix[1])) / (t - self._last_fix[0]))
        cog = fix.course_deg
        self.cog_rad = math.radians(cog) if cog is not None and math.isfinite(cog) else None
        self.velocity_en = None
        if self.cog_rad is not None and fix.speed_mps is not None and math.isfinite(fix.speed_mps):
            # SOG/COG (Doppler) for the motion test: differenced fixes are far too noisy.
            ve, vn = (fix.speed_mps * math.sin(self.cog_rad),
                      fix.speed_mps * math.cos(self.cog_rad))
            if lever and self.rate_radps is not None:
                ve, vn = ve - self.rate_radps * dn, vn + self.rate_radps * de  # less r x offset
            self.velocity_en = (ve, vn)
        self._last_fix = (t, p)
        self.pos_en = p
        if lever:
            lat, lon = self.frame.to_geodetic(p[0], p[1])
            self.lat_deg, self.lon_deg = float(lat), float(lon)
        else:
            self.lat_deg, self.lon_deg = float(fix.lat_deg), float(fix.lon_deg)
        return True

    def update_heading(self, msg: Heading, t: float) -> bool:
        """Take a compass heading (deg) and optional rate of turn (deg/s) received
        at ``t``; False for a non-finite heading, which changes nothing."""
        if not math.isfinite(msg.heading_deg):
            return False
        heading = math.radians(msg.heading_deg) % (2 * math.pi)
        rate = msg.rate_dps
        self.rate_radps = math.radians(rate) if rate is not None and math.isfinite(rate) else None
        if self.rate_radps is not None:
            self.rate_sample = (t, self.rate_radps)
        else:
            self.rate_sample = self._rate_from_headings(t, heading)
        self.heading_rad = heading
        return True

    def _rate_from_headings(self, t: float, heading: float) -> Optional[tuple[float, float]]:
        """No rate of turn: the mean rate over the newest ``heading_baseline_s``
        of headings, at its midpoint (over one compass period the differenced
        noise would swamp it)."""
        hist = self._headings
        hist.append((t, heading))
        while len(hist) > 1 and t - hist[1][0] >= self.heading_baseline_s - 1e-9:
            hist.popleft()
        t0, h0 = hist[0]
        if t0 < t <= t0 + self.heading_baseline_s + self.max_gap_s:
            return 0.5 * (t0 + t), wrap_pi(heading - h0) / (t - t0)
        return None
