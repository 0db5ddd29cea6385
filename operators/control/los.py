"""Line-of-sight (LOS) and integral LOS guidance along route legs.

Local east/north metres; courses in radians clockwise from north. A route of
K waypoints W0..W(K-1) is followed from a start point S (where the boat was
when the route came): legs S->W0, W0->W1, ...; ``leg_index`` is the index of
the waypoint being approached.

For a leg from P to W with direction alpha, the along-track distance s and
the cross-track error e (+ when the boat is to the right/starboard of the
leg) give the desired course (Børhaug, Pavlov & Pettersen 2008, integral LOS):

    chi_d = alpha - atan((e + sigma * y) / Delta)
    dy/dt = Delta * e / ((e + sigma * y)^2 + Delta^2)

with look-ahead Delta (m) and integral gain sigma (m/s). The integrator's
rate fades for large errors (a built-in anti-windup) and ``sigma * y`` is
also clamped, and it only integrates while |e| is inside ``integral_band_m``
(corner transients are not a current). With sigma = 0 this is plain LOS. The
integral lives on as a world-frame drift vector: on a leg switch the old
leg's normal component is written into it and the new leg starts from its
projection on the new normal, so a zig-zag's reversed legs start with the
right sign even through a perpendicular connector.

The leg switches when the boat passes the normal line through W (s >= leg
length) or comes within the acceptance radius. Near a waypoint with a sharp
turn, speed and look-ahead are reduced (``speed_scale``), so the boat turns
tightly and does not overshoot the next leg.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np


class LosParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Guidance parameters.

    lookahead_m : float
        Look-ahead distance Delta on a straight leg, m.
    lookahead_min_m : float
        Shortest look-ahead, used at the sharpest corner, m.
    acceptance_radius_m : float
        A waypoint is reached inside this circle (or past its normal line), m.
    integral_gain_mps : float
        ILOS gain sigma, m/s; 0 gives plain LOS.
    integral_limit_m : float
        Bound on sigma * y, m (limits the crab angle to atan(limit / Delta)).
    integral_band_m : float
        The integral only runs while |cross-track error| is below this, m.
    corner_zone_m : float
        Distance before a waypoint where corner slow-down starts, m.
    corner_min_speed_ratio : float
        Speed (and look-ahead) ratio at a 180-degree turn, in (0, 1].
    """

    lookahead_m: float = 5.0
    lookahead_min_m: float = 2.5
    acceptance_radius_m: float = 2.0
    integral_gain_mps: float = 0.4
    integral_limit_m: float = 3.5
    integral_band_m: float = 2.0
    corner_zone_m: float = 6.0
    corner_min_speed_ratio: float = 0.35

    def __post_init__(self):
        if not (self.lookahead_m > 0 and 0 < self.lookahead_min_m <= self.lookahead_m):
            raise ValueError("need 0 < lookahead_min_m <= lookahead_m")
        if not self.acceptance_radius_m > 0:
            raise ValueError("acceptance_radius_m must be > 0")
        if not (self.integral_gain_mps >= 0 and self.integral_limit_m >= 0
                and self.integral_band_m > 0):
            raise ValueError("integral_gain_mps, integral_limit_m >= 0, integral_band_m > 0")
        if not self.corner_zone_m >= 0:
            raise ValueError("corner_zone_m must be >= 0")
        if not 0 < self.corner_min_speed_ratio <= 1:
            raise ValueError("corner_min_speed_ratio must be in (0, 1]")


class LosOutput(msgspec.Struct, frozen=True):
    """One guidance step.

    course_rad : desired course, radians clockwise from north.
    cross_track_m : e, + right of the leg.
    along_track_m : s along the current leg from its start.
    leg_index : index of the waypoint being approached (== K when done).
    distance_to_go_m : rest of the current leg plus all later legs.
    speed_scale : corner slow-down factor in (0, 1].
    done : the last waypoint has been reached.
    reached : indices of waypoints reached during this step.
    """

    course_rad: float
    cross_track_m: float
    along_track_m: float
    leg_index: int
    distance_to_go_m: float
    speed_scale: float
    done: bool
    reached: tuple[int, ...] = ()


def _turn_angle(d_in: np.ndarray, d_out: np.ndarray) -> float:
    """Unsigned turn between two unit directions, radians in [0, pi]."""
    return float(math.acos(max(-1.0, min(1.0, float(d_in @ d_out)))))


class LosGuidance:
    """Follow a polyline with (integral) LOS.

    Parameters
    ----------
    start_en : (2,) east/north of the boat when the route starts, m.
    waypoints_en : (K, 2) east/north of the waypoints, m.
    params : LosParams
    """

    def __init__(self, start_en, waypoints_en, params: LosParams):
        wps = np.asarray(waypoints_en, dtype=float).reshape(-1, 2)
        if wps.shape[0] == 0 or not np.all(np.isfinite(wps)):
            raise ValueError("a route needs at least one finite waypoint")
        start = np.asarray(start_en, dtype=float).reshape(2)
        self.params = params
        self.points = np.vstack([start, wps])  # points[k+1] is waypoint k
        seg = np.diff(self.points, axis=0)
        self.lengths = np.hypot(seg[:, 0], seg[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            dirs = seg / self.lengths[:, None]
        # A zero-length leg takes the previous leg's direction (or north).
        for k in range(len(dirs)):
            if not self.lengths[k] > 1e-9:
                dirs[k] = dirs[k - 1] if k > 0 else np.array([0.0, 1.0])
        self.dirs = dirs
        self.n_waypoints = wps.shape[0]
        self.leg = 0
        self.y_int = 0.0  # ILOS state y (s); sigma * y is metres
        self.drift_en = np.zeros(2)  # world-frame sigma * y, carried across legs
        self.done = False

    # ------------------------------------------------------------------ geometry
    def _leg_geometry(self, p: np.ndarray, k: int):
        a = self.points[k]
        d = self.dirs[k]
        r = p - a
        s = float(r @ d)
        e = float(r[0] * d[1] - r[1] * d[0])  # + to the right of the direction
        return s, e

    def _right_normal(self, k: int) -> np.ndarray:
        d = self.dirs[k]
        return np.array([d[1], -d[0]])

    def _corner_scale(self, dist_to_wp_m: float) -> float:
        """Slow-down factor near the current target waypoint."""
        p = self.params
        if p.corner_zone_m <= 0:
            return 1.0
        k = self.leg
        # The last waypoint counts as a full stop so the boat arrives slowly.
        last = k + 1 >= len(self.dirs)
        turn = math.pi if last else _turn_angle(self.dirs[k], self.dirs[k + 1])
        target = 1.0 - (1.0 - p.corner_min_speed_ratio) * (turn / math.pi)
        frac = min(1.0, max(0.0, dist_to_wp_m / p.corner_zone_m))
        return target + (1.0 - target) * frac

    def _switch_leg(self) -> None:
        """Next leg, carrying the ILOS integral over as a world-frame drift vector."""
        sigma = self.params.integral_gain_mps
        n_old = self._right_normal(self.leg)
        self.drift_en = self.drift_en - float(self.drift_en @ n_old) * n_old \
            + sigma * self.y_int * n_old
        self.leg += 1
        if sigma > 0:
            self.y_int = float(self.drift_en @ self._right_normal(self.leg)) / sigma

    # --------------------------------------------------------------------- step
    def update(self, east_m: float, north_m: float, dt_s: float,
               integrate: bool = True) -> LosOutput:
        """One guidance step from the boat's position.

        ``integrate=False`` freezes the ILOS state (e.g. while holding).
        """
        p = np.array([east_m, north_m], dtype=float)
        prm = self.params
        reached = []
        while not self.done:
            s, e = self._leg_geometry(p, self.leg)
            to_wp = float(np.hypot(*(self.points[self.leg + 1] - p)))
            if s >= self.lengths[self.leg] or to_wp <= prm.acceptance_radius_m:
                reached.append(self.leg)
                if self.leg + 1 >= len(self.dirs):
                    self.done = True
                    break
                self._switch_leg()
            else:
                break
        k = min(self.leg, len(self.dirs) - 1)
        s, e = self._leg_geometry(p, k)
        target = self.points[k + 1]
        to_wp = float(np.hypot(*(target - p)))
        remaining = max(0.0, float(self.lengths[k]) - s) + float(self.lengths[k + 1:].sum())
        if self.done:
            return LosOutput(course_rad=math.atan2(self.dirs[k][0], self.dirs[k][1]),
                             cross_track_m=e, along_track_m=s, leg_index=self.n_waypoints,
                             distance_to_go_m=0.0, speed_scale=0.0, done=True,
                             reached=tuple(reached))
        scale = self._corner_scale(to_wp)
        delta = max(prm.lookahead_min_m, prm.lookahead_m * scale)
        sigma = prm.integral_gain_mps
        if sigma > 0 and integrate and dt_s > 0 and abs(e) < prm.integral_band_m:
            z = e + sigma * self.y_int
            self.y_int += dt_s * delta * e / (z * z + delta * delta)
            lim = prm.integral_limit_m / sigma
            self.y_int = min(max(self.y_int, -lim), lim)
        alpha = math.atan2(self.dirs[k][0], self.dirs[k][1])
        course = alpha - math.atan((e + sigma * self.y_int) / delta)
        return LosOutput(course_rad=course, cross_track_m=e, along_track_m=s, leg_index=k,
                         distance_to_go_m=remaining, speed_scale=scale, done=False,
                         reached=tuple(reached))
