"""Thrust allocation: generalised force [X, Y, Nz] -> thrust per thruster.

Conventions (shared with ``operators.sim.dynamics.thrust_matrix``): the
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
    and sway get what is left.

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
    B, lo, hi, idx = _check(B, t_min_n, t_max_n, active)
    tau = np.asarray(tau, dtype=float).reshape(-1)
    if tau.shape != (3,) or not np.all(np.isfinite(tau)):
        raise ValueError(f"tau must be 3 finite numbers [X, Y, Nz], got {tau!r}")
    out = np.zeros(B.shape[1])
    if idx.size == 0:
        return out
    Ba, la, ha = B[:, idx], lo[idx], hi[idx]
    n_lo, n_hi = _yaw_span(Ba[2], la, ha)
    yaw = float(np.clip(tau[2], n_lo, n_hi))
    w = np.asarray(force_weights, dtype=float)
    by = Ba[2]
    arm = np.abs(by) > 1e-12 * max(1.0, float(np.abs(by).max()))
    tol = 1e-9 * max(1.0, n_hi - n_lo)
    t = None
    if n_lo + tol < yaw < n_hi - tol:
        try:
            t = _fit_forces(Ba[:2], tau[:2], la, ha, w, yaw_row=by, yaw_nm=yaw)
        except ArithmeticError:
            pass  # DAQP calls a few near-degenerate problems infeasible: below
    if t is None:
        # At the yaw limit the one point that makes it is a vertex: every
        # thruster with a yaw arm at the bound that turns hardest that way.
        # Between the limits, the point on the segment joining the two
        # vertices makes the yaw exactly (the QP's degenerate cases, rare).
        # Thrusters without a yaw arm are left for the forces.
        v_hi, v_lo = _yaw_vertex(by, la, ha, arm, True), _yaw_vertex(by, la, ha, arm, False)
        a = (yaw - n_lo) / (n_hi - n_lo) if n_hi > n_lo else 1.0
        t = a * v_hi + (1.0 - a) * v_lo
        if not arm.all():
            free = ~arm
            t[free] = _fit_forces(Ba[:2, free], tau[:2] - Ba[:2, arm] @ t[arm],
                                  la[free], ha[free], w)
    out[idx] = np.clip(t, la, ha)
    return out


def _yaw_vertex(by, lo, hi, arm, upper: bool) -> np.ndarray:
    """Thrusts making the largest (``upper``) or smallest yaw moment: each
    thruster with a yaw arm at the bound that turns that way, others at 0 N
    within their limits."""
    toward_hi = (by > 0) == upper
    return np.where(arm, np.where(toward_hi, hi, lo), np.clip(0.0, lo, hi))


def _fit_forces(Bxy, target, lo, hi, w, yaw_row=None, yaw_nm=0.0) -> np.ndarray:
    """Thrusts within [lo, hi] that best make ``target`` [X, Y] (weights ``w``),
    making exactly ``yaw_nm`` with ``yaw_row`` when given.

    min |W (Bxy t - target)|^2 + reg^2 |t|^2 as 0.5 t'Ht + f't, a small dense
    QP for DAQP, a dual active-set solver made for embedded control.
    """
    n = Bxy.shape[1]
    if np.all(lo == hi):
        return lo.copy()
    Bw = w[:, None] * Bxy
    if yaw_row is None:
        A, upper, lower = np.zeros((0, n)), hi, lo
        sense = np.zeros(n, dtype=np.int32)
    else:
        A = np.ascontiguousarray(yaw_row.reshape(1, n))
        upper, lower = np.append(hi, yaw_nm), np.append(lo, yaw_nm)
        sense = np.zeros(n + 1, dtype=np.int32)
        sense[n] = _EQUALITY
    for reg in (_REG, _REG_RETRY):
        H = 2.0 * (Bw.T @ Bw + reg ** 2 * np.eye(n))
        f = -2.0 * Bw.T @ (w * target)
        t, _, flag, _ = daqp.solve(H, f, A, upper, lower, sense)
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
