"""Thruster failure detection and reconfiguration to the remaining thrusters.

Two detectors, both with persistence so noise does not trip them:

- :class:`EscFailureDetector` compares each thruster's command with its ESC
  telemetry: a thruster commanded at least ``min_cmd_n`` that shows less
  than ``min_rpm`` or draws less than ``min_current_a`` is faulty. A leaky
  timer per thruster rises with faulty samples and falls with healthy ones;
  the thruster is declared failed when it reaches ``persist_s``.
- :class:`MotionFailureDetector` works without telemetry, from the motion
  response: a model of the hull (the boat description's thrust matrix,
  mass, inertia and damping, ``operators.domain.boat``) turns the measured
  yaw rate and velocity over ground into the generalised force that acted; the residual against the commanded one
  is fitted, over a sliding window, by a loss of one thruster's thrust
  from some onset time (and an unknown current). The thruster whose loss
  explains the window best, by a clear margin, and is large enough, is
  declared failed after ``persist_s``.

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

from operators.domain.boat import Hull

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
    """Motion-response failure test: the decision rule (the hull model is the boat's).

    window_s : float
        Span of the sliding window the fit uses, s.
    rate_noise_radps, velocity_noise_mps : float
        Noise of one yaw-rate sample and of one velocity-over-ground
        component, rad/s and m/s: they weight the yaw and force rows.
    loss_threshold : float
        Fraction of its thrust (0..1] a thruster must have lost to count as failed.
    min_evidence : float
        How much better (in weighted squared residual, noise units) the
        failure must explain the window than a healthy boat in an unknown current.
    persist_s : float
        Time (net of the time it did not) the same thruster must stay the
        verdict to be declared failed, s.
    max_gap_s : float
        Samples further apart than this make no interval (a sensor dropout), s.
    max_current_mps : float
        Bound on the current estimate, m/s.
    actuator_lag_s : float
        Time from a command to its thrust (link, ESC, propeller spin-up), s:
        the model pairs each motion with the commands this much older.
    heading_baseline_s : float
        Without a rate of turn from the compass, the pilot gives the mean
        rate over at least this span of headings, s.
    """

    window_s: float = 2.0
    rate_noise_radps: float = 0.01
    velocity_noise_mps: float = 0.05
    loss_threshold: float = 0.7
    min_evidence: float = 100.0
    persist_s: float = 0.5
    max_gap_s: float = 0.5
    max_current_mps: float = 1.5
    actuator_lag_s: float = 0.0
    heading_baseline_s: float = 0.2

    def __post_init__(self):
        for name in ("window_s", "rate_noise_radps",
                     "velocity_noise_mps", "persist_s", "max_gap_s", "max_current_mps",
                     "heading_baseline_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"motion detector: {name} must be > 0, got {getattr(self, name)}")
        for name in ("min_evidence", "actuator_lag_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"motion detector: {name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.loss_threshold <= 1:
            raise ValueError("motion detector: loss_threshold must be in (0, 1]")


class MotionFailureDetector:
    """Detect a failed thruster from the motion response (no ESC telemetry).

    The model (forces in the lake frame, where a uniform current is constant;
    with equal surge and sway mass this is the body-frame model rotated)::

        m dv/dt  = F_act - (dl + dq |v - c|)(v - c)
        Iz dr/dt = N_act - (yl + yq |r|) r
        tau_act  = sum_k (1 - loss_k) b_k T_k

    with ``v`` the velocity over ground, ``c`` the current, ``r`` the yaw
    rate, ``T`` the commanded thrust and ``b_k`` the thrust matrix columns.
    Integrated over each interval between two samples (of the yaw rate, or
    of the velocity from SOG/COG), momentum change plus damping impulse
    minus commanded impulse is the residual: linear in the losses and,
    linearised around the running estimate, in the current. Integrating
    avoids differentiating noisy rates, and a current fitted per window
    absorbs steady currents (and steady wind) instead of tripping the test.

    Hypotheses over the window: healthy (current free), and for each active
    thruster "lost a fraction ``loss`` in [0, 1] of its thrust from onset
    time t0 on" (current free, t0 any row end). A failed thruster is seen
    mostly through the yaw rows: every rim thruster makes a moment, and its
    sign says which one is missing; the force rows tell the two apart when
    both push the same way (in a turn). A thruster's evidence is how much
    better (weighted sum of squares, in units of the fit's residual
    variance, at least the noise) its hypothesis explains the window than
    the best rival (healthy or another thruster). Evidence at least
    ``min_evidence`` with a loss at least ``loss_threshold`` raises its
    leaky timer, anything else lowers it; at ``persist_s`` it is declared
    failed.

    Feed :meth:`rate`, :meth:`velocity` and :meth:`command` as the data
    come; :meth:`update` runs the test.

    Parameters
    ----------
    B : array (3, N)
        Thrust matrix (rows X N, Y N, Nz N·m per newton of thrust).
    params : MotionParams
    hull : Hull
        The boat's hull: the model takes its surge mass and damping for both
        horizontal axes (a round hull: surge and sway alike), and its yaw
        inertia and damping; added mass and inertia included.
    """

    def __init__(self, B, params: MotionParams, hull: Hull):
        self.B = np.asarray(B, dtype=float)
        if self.B.ndim != 2 or self.B.shape[0] != 3 or self.B.shape[1] < 1:
            raise ValueError(f"thrust matrix must be 3 x N, got shape {self.B.shape}")
        self.params = params
        #: Mass plus added mass, kg; yaw inertia plus added inertia, kg·m².
        self.mass_kg = hull.mass_kg + hull.added_mass_surge_kg
        self.yaw_inertia_kgm2 = hull.inertia_kgm2 + hull.added_mass_yaw_kgm2
        #: Damping ``(lin + quad |v|) v`` on the velocity through the water, and
        #: ``(lin + quad |r|) r`` in yaw.
        self.damp_lin_nspm = hull.damp_lin_surge_nspm
        self.damp_quad_ns2pm2 = hull.damp_quad_surge_ns2pm2
        self.yaw_damp_lin_nms = hull.damp_lin_yaw_nms
        self.yaw_damp_quad_nms2 = hull.damp_quad_yaw_nms2
        n = self.B.shape[1]
        self._bx, self._by, self._bz = (self.B[k].tolist() for k in range(3))
        self.score_s = np.zeros(n)
        #: Current estimate (east, north) m/s: the point the damping is linearised around.
        self.current_en = np.zeros(2)
        #: Last fit per thruster: loss of its single-fault hypothesis and its evidence.
        self.loss = np.zeros(n)
        self.evidence = np.zeros(n)
        self._cmds: deque = deque()  # (t_s, thrust [N floats], heading_rad), each held until the next
        self._rate: Optional[tuple[float, float]] = None
        self._vel: Optional[tuple[float, np.ndarray]] = None
        self._yaw_rows: deque = deque()  # (t_end_s, dt_s, r_a, r_b, yaw impulse per thruster)
        self._force_rows: deque = deque()  # (t_end_s, dt_s, v_a, v_b, force impulse (N, 2))
        self._last_update_t: Optional[float] = None

    def reset(self) -> None:
        """Forget the fitted window and the timers (after a reconfiguration)."""
        self._yaw_rows.clear()
        self._force_rows.clear()
        self.score_s[:] = 0.0
        self.loss[:] = 0.0
        self.evidence[:] = 0.0
        self._last_update_t = None

    # ------------------------------------------------------------------ data
    def command(self, t_s: float, heading_rad: float, thrust_n) -> None:
        """The thrust (N per thruster) commanded from ``t_s`` on, at this heading (rad)."""
        thrust = np.zeros(self.B.shape[1])
        c = np.asarray(thrust_n, dtype=float).ravel()[: thrust.size]
        thrust[: c.size] = np.where(np.isfinite(c), c, 0.0)
        while self._cmds and self._cmds[-1][0] >= t_s:
            self._cmds.pop()  # a second step at the same time replaces the first
        self._cmds.append((t_s, thrust.tolist(), float(heading_rad)))
        # Keep the command in force where the next interval can start: no
        # earlier than one max_gap_s before now (older samples make no interval).
        keep_from = t_s - self.params.max_gap_s - self.params.actuator_lag_s
        while len(self._cmds) > 1 and self._cmds[1][0] <= keep_from:
            self._cmds.popleft()

    def rate(self, t_s: float, rate_radps: float) -> None:
        """A yaw-rate sample, rad/s (+ clockwise)."""
        if not math.isfinite(rate_radps):
            return
        prev, self._rate = self._rate, (t_s, float(rate_radps))
        if prev is None or not 0 < t_s - prev[0] <= self.params.max_gap_s:
            return
        imp = self._impulses(prev[0], t_s)
        if imp is not None:
            self._yaw_rows.append((t_s, t_s - prev[0], prev[1], float(rate_radps), imp[0]))
        self._prune(t_s)

    def velocity(self, t_s: float, v_en) -> None:
        """A velocity over ground (east, north) m/s."""
        v = np.asarray(v_en, dtype=float).reshape(2)
        if not np.all(np.isfinite(v)):
            return
        prev, self._vel = self._vel, (t_s, v)
        if prev is None or not 0 < t_s - prev[0] <= self.params.max_gap_s:
            return
        imp = self._impulses(prev[0], t_s)
        if imp is not None:
            self._force_rows.append((t_s, t_s - prev[0], prev[1], v, imp[1]))
        self._prune(t_s)

    def _impulses(self, a: float, b: float):
        """Impulse per thruster over [a, b] of the commands then in effect (``actuator_lag_s``
        earlier): yaw (N,) N·m·s, force (N, 2) N·s (east, north)."""
        a -= self.params.actuator_lag_s
        b -= self.params.actuator_lag_s
        if not self._cmds or self._cmds[0][0] > a + 1e-9:
            return None  # the command at the start of the interval is not known
        # Plain floats: a few segments of a few thrusters, 7 times a second; numpy's
        # per-call overhead cost more than the arithmetic. Same operations in the
        # same order as the array form (segments summed first to last).
        # Sums start at +0.0, as numpy's do (the sign of a zero impulse included).
        bx, by = self._bx, self._by
        cmds = self._cmds
        last = len(cmds) - 1
        yaw = [0.0] * len(bx)
        force_e, force_n = yaw[:], yaw[:]
        for i, (t0, thrust, heading) in enumerate(cmds):
            t1 = cmds[i + 1][0] if i < last else math.inf
            overlap = max(min(t1, b) - max(t0, a), 0.0)
            s, c = math.sin(heading), math.cos(heading)
            w = [overlap * x for x in thrust]  # N·s per thruster
            yaw = [u + v for u, v in zip(yaw, w)]
            # Body (bow, starboard) to the lake's (east, north) at the segment's heading.
            force_e = [u + (bxj * s + byj * c) * wj for u, bxj, byj, wj in zip(force_e, bx, by, w)]
            force_n = [u + (bxj * c - byj * s) * wj for u, bxj, byj, wj in zip(force_n, bx, by, w)]
        return (np.array([bz * x for bz, x in zip(self._bz, yaw)]),
                np.array([force_e, force_n]).T.copy())

    def _prune(self, t_s: float) -> None:
        start = t_s - self.params.window_s
        for rows in (self._yaw_rows, self._force_rows):
            while rows and rows[0][0] - rows[0][1] < start - 1e-9:
                rows.popleft()

    def _window_full(self, t_s: float) -> bool:
        """Do the rows span the window (to one sample gap)?"""
        starts = [rows[0][0] - rows[0][1] for rows in (self._yaw_rows, self._force_rows) if rows]
        return bool(starts) and t_s - min(starts) >= self.params.window_s - self.params.max_gap_s

    # ------------------------------------------------------------------- fit
    def _damping(self, v):
        """Damping force (m, 2) and its Jacobian (m, 2, 2) at water velocities ``v`` (m, 2)."""
        sp = np.hypot(v[:, 0], v[:, 1])
        k = self.damp_lin_nspm + self.damp_quad_ns2pm2 * sp
        f = k[:, None] * v
        outer = v[:, :, None] * v[:, None, :] / np.maximum(sp, 1e-9)[:, None, None]
        jac = k[:, None, None] * np.eye(2)[None] + self.damp_quad_ns2pm2 * outer
        return f, jac

    def _system(self):
        """Weighted rows: residual y, loss regressors (rows x N), current regressors
        (rows x 2) and each row's end time."""
        p = self.params
        n = self.B.shape[1]
        ys, phis, psis, ends = [], [], [], []
        if self._yaw_rows:
            t_end = np.array([r[0] for r in self._yaw_rows])
            dt = np.array([r[1] for r in self._yaw_rows])
            ra = np.array([r[2] for r in self._yaw_rows])
            rb = np.array([r[3] for r in self._yaw_rows])
            iz = np.array([r[4] for r in self._yaw_rows])
            damp = 0.5 * dt * sum((self.yaw_damp_lin_nms + self.yaw_damp_quad_nms2 * np.abs(r)) * r
                                  for r in (ra, rb))
            w = 1.0 / (math.sqrt(2.0) * self.yaw_inertia_kgm2 * p.rate_noise_radps)
            ys.append(w * (self.yaw_inertia_kgm2 * (rb - ra) + damp - iz.sum(axis=1)))
            phis.append(-w * iz)
            psis.append(np.zeros((dt.size, 2)))
            ends.append(t_end)
        if self._force_rows:
            t_end = np.array([r[0] for r in self._force_rows])
            dt = np.array([r[1] for r in self._force_rows])
            va = np.array([r[2] for r in self._force_rows])
            vb = np.array([r[3] for r in self._force_rows])
            iw = np.array([r[4] for r in self._force_rows])  # (m, N, 2)
            fa, ja = self._damping(va - self.current_en)
            fb, jb = self._damping(vb - self.current_en)
            w = 1.0 / (math.sqrt(2.0) * self.mass_kg * p.velocity_noise_mps)
            y = self.mass_kg * (vb - va) + 0.5 * dt[:, None] * (fa + fb) - iw.sum(axis=1)
            ys.append(w * y.reshape(-1))
            phis.append(-w * iw.transpose(0, 2, 1).reshape(-1, n))
            psis.append(w * (0.5 * dt[:, None, None] * (ja + jb)).reshape(-1, 2))
            ends.append(np.repeat(t_end, 2))
        return np.concatenate(ys), np.vstack(phis), np.vstack(psis), np.concatenate(ends)

    def update(self, t_s: float, active: Sequence[int]) -> Optional[int]:
        """Run the test at ``t_s``; return the thruster newly declared failed, or None.

        For each active thruster and each onset time in the window (row ends),
        the loss (from the onset on, in [0, 1]) and the current are fitted in
        closed form: with the current profiled out, the weighted sum of
        squares is ``S0 - 2 l beta + l^2 alpha``, so the best loss is
        ``beta / alpha`` clipped to [0, 1].
        """
        p = self.params
        dt = 0.0 if self._last_update_t is None else \
            min(max(t_s - self._last_update_t, 0.0), p.max_gap_s)
        self._last_update_t = t_s
        act = [int(k) for k in active]
        self._prune(t_s)
        # A part-filled window (after a start, a reconfiguration or a sensor
        # gap) has too few rows: a turn's transient could pass for a failure.
        if not act or not self._window_full(t_s):
            return None
        y, phi, psi, ends = self._system()
        P = psi.T @ psi + 1e-9 * np.eye(2)  # no force rows: no current to fit
        q = psi.T @ y
        Pq = np.linalg.solve(P, q)
        ssr0 = float(y @ y - q @ Pq)
        onsets = np.unique(ends) - 1e-9
        after = ends[None, :] > onsets[:, None]  # (onsets, rows)
        fits = {}
        for k in act:
            mphi = after * phi[:, k][None, :]
            b = mphi @ psi
            Pb = np.linalg.solve(P, b.T).T
            alpha = (mphi * mphi).sum(axis=1) - (b * Pb).sum(axis=1)
            beta = mphi @ y - b @ Pq
            loss = np.clip(beta / np.maximum(alpha, 1e-12), 0.0, 1.0)
            ssr = ssr0 - 2.0 * loss * beta + loss * loss * alpha
            j = int(np.argmin(ssr))
            fits[k] = (float(loss[j]), float(ssr[j]), Pq - loss[j] * Pb[j])
        best = min(fits, key=lambda k: fits[k][1])
        c = self.current_en + fits[best][2]
        speed = float(np.hypot(*c))
        self.current_en = c * min(1.0, p.max_current_mps / speed) if speed > 0 else c
        s2 = max(1.0, fits[best][1] / max(1, y.size - 4))
        for k in act:
            rival = min([ssr0] + [fits[j][1] for j in act if j != k])
            self.loss[k] = fits[k][0]
            self.evidence[k] = (rival - fits[k][1]) / s2
            verdict = self.loss[k] >= p.loss_threshold and self.evidence[k] >= p.min_evidence
            self.score_s[k] = max(0.0, self.score_s[k] + (dt if verdict else -dt))
            if self.score_s[k] >= p.persist_s:
                return k
        return None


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
