"""PID heading control and surge speed control.

Heading: PID on the wrapped heading error, derivative on the measurement
(the measured yaw rate when the compass gives one, else the wrapped
difference of headings) so a step in the reference does not kick the
thrusters, and anti-windup by clamping (conditional integration: the
integral does not grow while the output is saturated in the direction of the
error) plus a hard bound on the integral's contribution.

Speed: feed-forward from a drag model (linear + quadratic in speed) plus PI
with the same anti-windup.

Radians and SI units inside; the pilot converts degrees at its edge.
"""

from __future__ import annotations

import math
from typing import Optional

import msgspec


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


class HeadingGains(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Heading PID gains; output is a yaw moment.

    kp_nm_per_rad, ki_nm_per_rad_s, kd_nm_s_per_rad : float
        Proportional, integral and derivative gains.
    i_limit_nm : float
        Bound on the integral term's contribution, N·m.
    """

    kp_nm_per_rad: float = 12.0
    ki_nm_per_rad_s: float = 1.0
    kd_nm_s_per_rad: float = 6.0
    i_limit_nm: float = 2.0

    def __post_init__(self):
        for name in ("kp_nm_per_rad", "ki_nm_per_rad_s", "kd_nm_s_per_rad", "i_limit_nm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"heading gain {name} must be finite and >= 0, got {v}")


class SpeedGains(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Surge speed controller: feed-forward drag model + PI.

    ff_lin_n_s_per_m, ff_quad_n_s2_per_m2 : float
        Feed-forward force ``a*u + b*u*|u|`` for the reference speed u.
    kp_n_s_per_m, ki_n_per_m : float
        PI gains on the speed error.
    i_limit_n : float
        Bound on the integral term, N.
    """

    ff_lin_n_s_per_m: float = 2.0
    ff_quad_n_s2_per_m2: float = 5.0
    kp_n_s_per_m: float = 15.0
    ki_n_per_m: float = 4.0
    i_limit_n: float = 10.0

    def __post_init__(self):
        for name in ("ff_lin_n_s_per_m", "ff_quad_n_s2_per_m2", "kp_n_s_per_m",
                     "ki_n_per_m", "i_limit_n"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"speed gain {name} must be finite and >= 0, got {v}")


def _integrate(integral, ki, error, dt_s, unsat_out, limit_lo, limit_hi, i_limit):
    """Conditional integration: skip when saturated and the error pushes further out."""
    candidate = integral + ki * error * dt_s
    candidate = min(max(candidate, -i_limit), i_limit)
    out = unsat_out + candidate
    if (out > limit_hi and error > 0) or (out < limit_lo and error < 0):
        return integral
    return candidate


class HeadingController:
    """PID heading controller (yaw moment out)."""

    def __init__(self, gains: HeadingGains):
        self.gains = gains
        self.integral_nm = 0.0
        self._last_heading: Optional[float] = None

    def reset(self) -> None:
        self.integral_nm = 0.0
        self._last_heading = None

    def update(self, heading_ref_rad: float, heading_rad: float, dt_s: float,
               rate_radps: Optional[float] = None,
               limits_nm: tuple[float, float] = (-math.inf, math.inf)) -> float:
        """One control step.

        Parameters
        ----------
        heading_ref_rad, heading_rad : float
            Desired and measured heading, radians clockwise from north.
        dt_s : float
            Time since the last step, s (<= 0: no integration, no derivative
            from heading differences).
        rate_radps : float, optional
            Measured yaw rate, rad/s, + clockwise.
        limits_nm : (lo, hi)
            What the thrusters can deliver; the output is clipped to it.

        Returns
        -------
        yaw_moment_nm : float
        """
        g = self.gains
        err = wrap_pi(heading_ref_rad - heading_rad)
        if rate_radps is None or not math.isfinite(rate_radps):
            if self._last_heading is not None and dt_s > 0:
                rate_radps = wrap_pi(heading_rad - self._last_heading) / dt_s
            else:
                rate_radps = 0.0
        self._last_heading = heading_rad
        lo, hi = limits_nm
        unsat = g.kp_nm_per_rad * err - g.kd_nm_s_per_rad * rate_radps
        if dt_s > 0:
            self.integral_nm = _integrate(self.integral_nm, g.ki_nm_per_rad_s, err, dt_s,
                                          unsat, lo, hi, g.i_limit_nm)
        return float(min(max(unsat + self.integral_nm, lo), hi))


class SpeedController:
    """Surge speed controller (force along the facing direction out)."""

    def __init__(self, gains: SpeedGains):
        self.gains = gains
        self.integral_n = 0.0

    def reset(self) -> None:
        self.integral_n = 0.0

    def feed_forward_n(self, speed_ref_mps: float) -> float:
        g = self.gains
        u = speed_ref_mps
        return g.ff_lin_n_s_per_m * u + g.ff_quad_n_s2_per_m2 * u * abs(u)

    def update(self, speed_ref_mps: float, speed_mps: float, dt_s: float,
               limits_n: tuple[float, float] = (-math.inf, math.inf)) -> float:
        """One step: force (N) to hold ``speed_ref_mps`` given the measured ``speed_mps``."""
        g = self.gains
        err = speed_ref_mps - speed_mps
        unsat = self.feed_forward_n(speed_ref_mps) + g.kp_n_s_per_m * err
        lo, hi = limits_n
        if dt_s > 0:
            self.integral_n = _integrate(self.integral_n, g.ki_n_per_m, err, dt_s, unsat,
                                         lo, hi, g.i_limit_n)
        return float(min(max(unsat + self.integral_n, lo), hi))
