"""Thruster failure detection and reconfiguration to the remaining thrusters.

Two detectors, both with persistence so noise does not trip them:

- :class:`EscFailureDetector` compares each thruster's command with its ESC
  telemetry: a thruster commanded at least ``min_cmd_n`` that shows less
  than ``min_rpm`` or draws less than ``min_current_a`` is faulty. A leaky
  timer per thruster rises with faulty samples and falls with healthy ones;
  the thruster is declared failed when it reaches ``persist_s``.
- :class:`MotionFailureDetector` works without telemetry, from the motion
  response: when the heading controller demands a (nearly) saturated yaw
  moment of sign s for a whole window, a healthy boat must accelerate its
  yaw rate in direction s (thrust and damping both help once it turns the
  wrong way). If s times the rate change over the window is not positive,
  the thruster that was to give most of that moment is declared failed.

:func:`choose_active_set` picks the thrusters to use after a failure and
:func:`heading_offset_rad` the heading offset that makes their facing
direction (``allocation.facing_direction``) point along the track.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Optional, Sequence

import msgspec
import numpy as np

from .allocation import facing_direction, yaw_range


class EscParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """ESC telemetry failure test.

    min_cmd_n : float
        Only commands at least this large (N) are judged.
    min_rpm, min_current_a : float
        A judged thruster below either is faulty.
    persist_s : float
        Faulty time (net of healthy time) that declares a failure, s.
    max_gap_s : float
        Longest telemetry gap counted as faulty/healthy time, s.
    settle_s : float
        A thruster is judged only when every command of the last
        ``settle_s`` asked it for at least ``min_cmd_n`` in the same
        direction: telemetry lags the command (serial round trip, and the
        simulator running many times faster than the wall), so a thruster
        just commanded from rest or through zero must not look dead.
    """

    min_cmd_n: float = 3.0
    min_rpm: float = 200.0
    min_current_a: float = 0.1
    persist_s: float = 0.6
    max_gap_s: float = 0.5
    settle_s: float = 1.0

    def __post_init__(self):
        if not (self.min_cmd_n > 0 and self.min_rpm >= 0 and self.min_current_a >= 0):
            raise ValueError("ESC thresholds: min_cmd_n > 0, min_rpm and min_current_a >= 0")
        if not (self.persist_s > 0 and self.max_gap_s > 0 and self.settle_s >= 0):
            raise ValueError("ESC persist_s and max_gap_s must be > 0, settle_s >= 0")


class EscFailureDetector:
    """Per-thruster leaky fault timers fed with commands and telemetry."""

    def __init__(self, n_thrusters: int, params: EscParams):
        if n_thrusters < 1:
            raise ValueError("need at least one thruster")
        self.params = params
        self.score_s = np.zeros(n_thrusters)
        self.failed: set[int] = set()
        self._last_t: Optional[float] = None
        self._history: deque = deque()  # (t_s, command array) of the last settle_s

    def update(self, t_s: float, commanded_n, rpm, current_a) -> list[int]:
        """Feed one telemetry sample; return thrusters newly declared failed.

        Short or non-finite telemetry entries are treated as missing (not judged).
        """
        p = self.params
        n = self.score_s.size
        cmd = np.zeros(n)
        c = np.asarray(commanded_n, dtype=float).ravel()[:n]
        cmd[: c.size] = c
        rpm_a = np.full(n, np.nan)
        r = np.asarray(rpm, dtype=float).ravel()[:n]
        rpm_a[: r.size] = r
        cur_a = np.full(n, np.nan)
        i = np.asarray(current_a, dtype=float).ravel()[:n]
        cur_a[: i.size] = i
        dt = 0.0 if self._last_t is None else min(max(t_s - self._last_t, 0.0), p.max_gap_s)
        self._last_t = t_s
        self._history.append((t_s, cmd))
        # Keep the newest command older than the window: it was in force at its start.
        while len(self._history) > 1 and self._history[1][0] <= t_s - p.settle_s:
            self._history.popleft()
        span_s = t_s - self._history[0][0]
        past = np.array([c for _, c in self._history])
        # Held: the same direction, at least min_cmd_n, over the whole settle window.
        held = (np.all(past >= p.min_cmd_n, axis=0) | np.all(past <= -p.min_cmd_n, axis=0))
        settled = span_s >= p.settle_s - 1e-9 or p.settle_s == 0
        new = []
        for k in range(n):
            if k in self.failed or not (np.isfinite(rpm_a[k]) and np.isfinite(cur_a[k])):
                continue
            if not (settled and held[k]):
                continue
            faulty = abs(rpm_a[k]) < p.min_rpm or cur_a[k] < p.min_current_a
            self.score_s[k] = max(0.0, self.score_s[k] + (dt if faulty else -dt))
            if self.score_s[k] >= p.persist_s:
                self.failed.add(k)
                new.append(k)
        return new


class MotionParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Motion-response failure test.

    window_s : float
        Saturated-yaw window, s.
    saturation_ratio : float
        |commanded yaw| / its limit above which the demand counts as saturated.
    min_rate_gain_radps : float
        The rate change (in the commanded direction) a healthy boat exceeds
        over the window, rad/s.
    max_rate_age_s : float
        The pilot runs the test only when its yaw rate is at most this old, s.
    """

    window_s: float = 1.0
    saturation_ratio: float = 0.8
    min_rate_gain_radps: float = 0.02
    max_rate_age_s: float = 0.5

    def __post_init__(self):
        if not (self.window_s > 0 and 0 < self.saturation_ratio <= 1
                and self.min_rate_gain_radps >= 0):
            raise ValueError("motion detector: window_s > 0, saturation_ratio in (0, 1], "
                             "min_rate_gain_radps >= 0")


class MotionFailureDetector:
    """Detect a failed thruster from the yaw response to a saturated demand."""

    def __init__(self, params: MotionParams):
        self.params = params
        self._hist: deque = deque()  # (t_s, sign, rate_radps, thrust contribution)

    def reset(self) -> None:
        self._hist.clear()

    def update(self, t_s: float, yaw_cmd_nm: float, yaw_limit_nm: float, rate_radps: float,
               B, thrust_cmd_n, active: Sequence[int]) -> Optional[int]:
        """Feed one control step; return the failed thruster index, or None.

        Parameters
        ----------
        yaw_cmd_nm, yaw_limit_nm : float
            Commanded yaw moment and the (positive) limit it is judged against.
        rate_radps : float
            Measured yaw rate.
        B : array (3, N), thrust_cmd_n : array (N,), active : indices
        """
        p = self.params
        if not (yaw_limit_nm > 0 and math.isfinite(rate_radps)) or \
                abs(yaw_cmd_nm) < p.saturation_ratio * yaw_limit_nm:
            self._hist.clear()
            return None
        s = 1.0 if yaw_cmd_nm > 0 else -1.0
        if self._hist and self._hist[0][1] != s:
            self._hist.clear()
        contrib = s * np.asarray(B, dtype=float)[2] * np.asarray(thrust_cmd_n, dtype=float)
        self._hist.append((t_s, s, rate_radps, contrib))
        while self._hist and t_s - self._hist[0][0] > p.window_s:
            self._hist.popleft()
        t0, _, r0, _ = self._hist[0]
        if t_s - t0 < p.window_s * 0.999 - 1e-9:
            return None
        # Under a sustained saturated demand a healthy boat's rate moves towards s.
        if s * (rate_radps - r0) > p.min_rate_gain_radps:
            return None
        total = np.mean([h[3] for h in self._hist], axis=0)
        act = list(active)
        culprit = act[int(np.argmax(total[act]))]
        self._hist.clear()
        return int(culprit)


def set_capability(B, t_min_n, t_max_n, active: Sequence[int], prefer_rad: float = 0.0
                   ) -> tuple[float, float, float]:
    """(facing angle rad, zero-yaw force N, symmetric yaw authority N·m) of a thruster set."""
    ang, force = facing_direction(B, t_min_n, t_max_n, active, prefer_rad)
    lo, hi = yaw_range(B, t_min_n, t_max_n, active)
    return ang, force, min(-lo, hi)


def choose_active_set(B, t_min_n, t_max_n, healthy: Sequence[int], current: Sequence[int],
                      prefer_rad: float = 0.0) -> Optional[list[int]]:
    """The thrusters to use after a change in health.

    Keeps the healthy members of ``current`` and adds healthy spares, one at
    a time, until the set can both push (zero-yaw force > 0) and turn (yaw
    authority > 0 both ways); among the spares, the one giving the largest
    zero-yaw force wins. Returns None when no healthy set can do both.
    """
    healthy_set = set(int(k) for k in healthy)
    chosen = [k for k in current if k in healthy_set]
    spares = [k for k in sorted(healthy_set) if k not in chosen]

    def ok(sel):
        if not sel:
            return False
        _, f, yaw = set_capability(B, t_min_n, t_max_n, sel, prefer_rad)
        return f > 1e-6 and yaw > 1e-6

    while not ok(chosen):
        if not spares:
            return None
        best = max(spares, key=lambda k: set_capability(B, t_min_n, t_max_n,
                                                        chosen + [k], prefer_rad)[1])
        chosen.append(best)
        spares.remove(best)
    return sorted(chosen)


def heading_offset_rad(B, t_min_n, t_max_n, active: Sequence[int], prefer_rad: float = 0.0
                       ) -> float:
    """Body angle of the set's facing direction: hull heading = course - offset."""
    return facing_direction(B, t_min_n, t_max_n, active, prefer_rad)[0]
