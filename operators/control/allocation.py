"""Thrust allocation: generalised force [X, Y, Nz] -> thrust per thruster.

Conventions (shared with ``operators.domain.boat.thrust_matrix``): the
thrust matrix ``B`` is 3 x N with rows X (surge, body +x, N), Y (sway, body
+y starboard, N) and Nz (yaw moment, N·m, + clockwise seen from above); a
thrust vector ``t`` (N,) in newtons makes the generalised force ``B @ t``.

Everything here is generic in the number of thrusters; a thruster is *active*
when it may be used (failed and standby thrusters are removed by passing an
``active`` index list). Inactive thrusters always get 0 N.
"""

from __future__ import annotations

import itertools
import math
from typing import Optional, Sequence

import daqp
import numpy as np

#: DAQP's constraint type "equality".
_EQUALITY = 5
#: Tiny thrust regulariser: picks the least-thrust solution when the thrusters
#: are redundant, while keeping feasible demands exact to ~1e-6.
_REG = 1.0e-4
#: The regulariser of a second try when the solver fails on the first: with
#: 3 or more thrusters the Hessian is nearly singular (the forces have rank 2),
#: and near the yaw limit DAQP then calls some feasible problems infeasible.
_REG_RETRY = 1.0e-2
#: DAQP's exit flags for a solution (1 optimal, 2 optimal with soft constraints).
_SOLVED = (1, 2)


def _check(B, t_min_n, t_max_n, active):
    B = np.asarray(B, dtype=float)
    if B.ndim != 2 or B.shape[0] != 3 or B.shape[1] < 1:
        raise ValueError(f"thrust matrix must be 3 x N, got shape {B.shape}")
    n = B.shape[1]
    lo = np.broadcast_to(np.asarray(t_min_n, dtype=float), (n,)).copy()
    hi = np.broadcast_to(np.asarray(t_max_n, dtype=float), (n,)).copy()
    if np.any(lo > hi):
        raise ValueError("thrust limits: min must be <= max for every thruster")
    if active is None:
        idx = np.arange(n)
    else:
        idx = np.asarray(sorted(set(int(i) for i in active)), dtype=int)
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise ValueError(f"active thruster index out of range 0..{n - 1}: {list(idx)}")
    return B, lo, hi, idx


def yaw_range(B, t_min_n, t_max_n, active: Optional[Sequence[int]] = None) -> tuple[float, float]:
    """The yaw moments (N·m) the active thrusters can make, ignoring surge/sway.

    Returns
    -------
    (lo_nm, hi_nm) : tuple of float
        ``lo_nm <= 0 <= hi_nm`` when 0 thrust is within the limits.
    """
    B, lo, hi, idx = _check(B, t_min_n, t_max_n, active)
    return _yaw_span(B[2, idx], lo[idx], hi[idx])


def _yaw_span(b, lo, hi) -> tuple[float, float]:
    a, c = b * lo, b * hi
    return float(np.minimum(a, c).sum()), float(np.maximum(a, c).sum())


def allocate_thrust(B, tau, t_min_n, t_max_n, active: Optional[Sequence[int]] = None,
                    force_weights=(1.0, 1.0)) -> np.ndarray:
    """Allocate a generalised force to thrusters, yaw first.

    Stage 1 clips the yaw demand to what the active thrusters can make; stage
    2 finds the thrusts, within limits, that make exactly that yaw moment and
    the best weighted least-squares fit of [X, Y]. When the demand is feasible
    the result makes it exactly; when it is not, yaw is met first and surge
    and sway get what is left. A controller that allocates at every step
    keeps a :class:`ThrustAllocator` instead (the same result).

    Parameters
    ----------
    B : array (3, N)
        Thrust matrix (rows X N, Y N, Nz N·m per newton of thrust).
    tau : array (3,)
        Desired [X_n, Y_n, Nz_nm].
    t_min_n, t_max_n : float or array (N,)
        Thrust limits, newtons.
    active : sequence of int, optional
        Thrusters that may be used (default all).
    force_weights : (float, float)
        Relative weights of X and Y errors when they cannot both be met.

    Returns
    -------
    thrust_n : array (N,)
        Thrust per thruster, newtons; 0 for inactive ones.
    """
    return ThrustAllocator(B, t_min_n, t_max_n, force_weights).allocate(tau, active)


class ThrustAllocator:
    """:func:`allocate_thrust` for one thrust matrix and its limits.

    What depends only on the active set (its columns, yaw range, the QP's
    Hessian and constraint rows) is computed once per set and kept: at every
    control step it cost more than the solve.

    Parameters
    ----------
    B, t_min_n, t_max_n, force_weights
        As for :func:`allocate_thrust`.
    """

    def __init__(self, B, t_min_n, t_max_n, force_weights=(1.0, 1.0)):
        self.B, self.lo, self.hi, _ = _check(B, t_min_n, t_max_n, None)
        self.w = np.asarray(force_weights, dtype=float)
        self._sets: dict[Optional[tuple], "_ActiveSet"] = {}

    def _set(self, active: Optional[Sequence[int]]) -> "_ActiveSet":
        key = None if active is None else tuple(sorted(set(int(i) for i in active)))
        s = self._sets.get(key)
        if s is None:
            _, _, _, idx = _check(self.B, self.lo, self.hi, key)
            s = self._sets[key] = _ActiveSet(self.B, self.lo, self.hi, idx, self.w)
        return s

    def reach(self, active: Optional[Sequence[int]] = None) -> tuple[float, float, float]:
        """The active set's yaw range (lo, hi, N·m) and its largest zero-yaw force
        (N): :func:`yaw_range` and :func:`facing_direction`'s force, kept per set."""
        return self._set(active).reach

    def allocate(self, tau, active: Optional[Sequence[int]] = None) -> np.ndarray:
        """Thrust per thruster (N) for ``tau`` [X_n, Y_n, Nz_nm]; 0 for inactive ones."""
        s = self._set(active)
        tau = np.asarray(tau, dtype=float).reshape(-1)
        if tau.shape != (3,) or not np.all(np.isfinite(tau)):
            raise ValueError(f"tau must be 3 finite numbers [X, Y, Nz], got {tau!r}")
        out = np.zeros(self.B.shape[1])
        if s.idx.size:
            out[s.idx] = s.allocate(tau, self.w)
        return out


class _ActiveSet:
    """One active set's part of the allocation (see :func:`allocate_thrust`)."""

    def __init__(self, B, lo, hi, idx, w):
        self.idx = idx
        if idx.size == 0:
            self.reach = (0.0, 0.0, 0.0)
            return
        self.Ba, self.la, self.ha = B[:, idx], lo[idx], hi[idx]
        self.by = self.Ba[2]
        self.n_lo, self.n_hi = _yaw_span(self.by, self.la, self.ha)
        self.reach = (self.n_lo, self.n_hi, facing_direction(self.Ba, self.la, self.ha)[1])
        self.arm = np.abs(self.by) > 1e-12 * max(1.0, float(np.abs(self.by).max()))
        self.tol = 1e-9 * max(1.0, self.n_hi - self.n_lo)
        self.qp = _ForceQP(self.Ba[:2], self.la, self.ha, w, yaw_row=self.by)

    def allocate(self, tau: np.ndarray, w: np.ndarray) -> np.ndarray:
        yaw = min(max(float(tau[2]), self.n_lo), self.n_hi)
        t = None
        if self.n_lo + self.tol < yaw < self.n_hi - self.tol:
            try:
                t = self.qp.solve(tau[:2], yaw)
            except ArithmeticError:
                pass  # DAQP calls a few near-degenerate problems infeasible: below
        if t is None:
            # At the yaw limit the one point that makes it is a vertex: every
            # thruster with a yaw arm at the bound that turns hardest that way.
            # Between the limits, the point on the segment joining the two
            # vertices makes the yaw exactly (the QP's degenerate cases, rare).
            # Thrusters without a yaw arm are left for the forces.
            by, la, ha, arm = self.by, self.la, self.ha, self.arm
            v_hi, v_lo = _yaw_vertex(by, la, ha, arm, True), _yaw_vertex(by, la, ha, arm, False)
            a = (yaw - self.n_lo) / (self.n_hi - self.n_lo) if self.n_hi > self.n_lo else 1.0
            t = a * v_hi + (1.0 - a) * v_lo
            if not arm.all():
                free = ~arm
                t[free] = _ForceQP(self.Ba[:2, free], la[free], ha[free], w).solve(
                    tau[:2] - self.Ba[:2, arm] @ t[arm])
        return np.clip(t, self.la, self.ha)


def _yaw_vertex(by, lo, hi, arm, upper: bool) -> np.ndarray:
    """Thrusts making the largest (``upper``) or smallest yaw moment: each
    thruster with a yaw arm at the bound that turns that way, others at 0 N
    within their limits."""
    toward_hi = (by > 0) == upper
    return np.where(arm, np.where(toward_hi, hi, lo), np.clip(0.0, lo, hi))


class _ForceQP:
    """Thrusts within [lo, hi] that best make a target [X, Y] (weights ``w``),
    making exactly a yaw moment ``yaw_nm`` with ``yaw_row`` when one is given.

    min |W (Bxy t - target)|^2 + reg^2 |t|^2 as 0.5 t'Ht + f't, a small dense
    QP for DAQP, a dual active-set solver made for embedded control. The
    Hessian and constraints are built once; a solve sets the target and yaw.
    """

    def __init__(self, Bxy, lo, hi, w, yaw_row=None):
        n = Bxy.shape[1]
        self.lo, self.w = lo, w
        self.fixed = bool(np.all(lo == hi))
        self.Bw = w[:, None] * Bxy
        self.H = {reg: 2.0 * (self.Bw.T @ self.Bw + reg ** 2 * np.eye(n))
                  for reg in (_REG, _REG_RETRY)}
        if yaw_row is None:
            self.A = np.zeros((0, n))
            self.upper, self.lower = hi.copy(), lo.copy()
            self.sense = np.zeros(n, dtype=np.int32)
        else:
            self.A = np.ascontiguousarray(yaw_row.reshape(1, n))
            self.upper, self.lower = np.append(hi, 0.0), np.append(lo, 0.0)
            self.sense = np.zeros(n + 1, dtype=np.int32)
            self.sense[n] = _EQUALITY

    def solve(self, target, yaw_nm: float = 0.0) -> np.ndarray:
        if self.fixed:
            return self.lo.copy()
        if self.A.shape[0]:
            self.upper[-1] = self.lower[-1] = yaw_nm
        f = -2.0 * self.Bw.T @ (self.w * target)
        for reg in (_REG, _REG_RETRY):
            t, _, flag, _ = daqp.solve(self.H[reg], f, self.A, self.upper, self.lower, self.sense)
            if flag in _SOLVED:
                return np.asarray(t, dtype=float)
        raise ArithmeticError(f"thrust allocation: DAQP exit flag {flag}")


def facing_direction(B, t_min_n, t_max_n, active: Optional[Sequence[int]] = None,
                     prefer_rad: float = 0.0) -> tuple[float, float]:
    """The body direction of the largest zero-yaw force the active thrusters make.

    This is the direction a thruster set should "face" the track: it is where
    the set pushes hardest while the yaw moment balances. The maximum of the
    (convex) force norm over the polytope {limits, Nz = 0} is at a vertex;
    vertices lie on box edges, so every edge (one thruster free, the others at
    a limit) is intersected with the zero-yaw plane. Where several directions
    tie (a pair bounded by its reverse limit pushes equally both ways), the
    one closest to ``prefer_rad`` wins, so a reconfigured boat turns least.

    Returns
    -------
    (angle_rad, force_n) : (float, float)
        Direction in the body frame, radians clockwise from +x (bow) towards
        +y (starboard), and the force there, newtons. ``force_n`` is 0 when
        the set can make no zero-yaw force.
    """
    B, lo, hi, idx = _check(B, t_min_n, t_max_n, active)
    if idx.size == 0:
        return 0.0, 0.0
    Ba, la, ha = B[:, idx], lo[idx], hi[idx]
    n = idx.size
    bn = Ba[2]
    tol = 1e-9 * max(1.0, float(np.abs(bn).max()))
    candidates = []
    if np.all(np.abs(bn) <= tol):
        for corner in itertools.product(*zip(la, ha)):
            candidates.append(np.array(corner))
    else:
        for j in range(n):
            if abs(bn[j]) <= tol:
                continue
            others = [i for i in range(n) if i != j]
            for corner in itertools.product(*[(la[i], ha[i]) for i in others]):
                t = np.empty(n)
                t[others] = corner
                tj = -float(bn[others] @ t[others]) / bn[j]
                if la[j] - 1e-9 <= tj <= ha[j] + 1e-9:
                    t[j] = np.clip(tj, la[j], ha[j])
                    candidates.append(t)
    forces = [Ba[:2] @ t for t in candidates]
    norms = np.array([float(np.hypot(f[0], f[1])) for f in forces] or [0.0])
    best_f = float(norms.max())
    if best_f <= 1e-9:
        return 0.0, 0.0
    angles = [math.atan2(f[1], f[0]) for f, nm in zip(forces, norms)
              if nm >= best_f * (1.0 - 1e-6)]
    best = min(angles, key=lambda a: abs(math.remainder(a - prefer_rad, 2.0 * math.pi)))
    return float(best), best_f
