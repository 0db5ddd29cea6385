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

import numpy as np
from scipy.optimize import lsq_linear

#: Weight of the yaw row relative to the force rows in the second stage: large
#: enough that the surge/sway fit never trades away the yaw moment chosen in
#: stage one.
_YAW_WEIGHT = 1.0e3
#: Tiny thrust regulariser: picks the least-thrust solution when the thrusters
#: are redundant, while keeping feasible demands exact to ~1e-6.
_REG = 1.0e-4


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
    b = B[2, idx]
    a, c = b * lo[idx], b * hi[idx]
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
    n_lo, n_hi = yaw_range(Ba, la, ha)
    yaw = float(np.clip(tau[2], n_lo, n_hi))
    w = np.asarray(force_weights, dtype=float)
    scale = max(1.0, float(np.abs(Ba[:2]).max(initial=0.0)))
    # Yaw rows are scaled by the force scale so the weight is unit-free.
    yaw_scale = _YAW_WEIGHT * scale / max(1e-9, float(np.abs(Ba[2]).max(initial=0.0)))
    A = np.vstack([yaw_scale * Ba[2:3], w[:, None] * Ba[:2], _REG * np.eye(idx.size)])
    b = np.concatenate([[yaw_scale * yaw], w * tau[:2], np.zeros(idx.size)])
    if np.all(la == ha):
        t = la.copy()
    else:
        # bvls needs strictly ordered bounds; fixed thrusters get a hair of room.
        res = lsq_linear(A, b, bounds=(la, np.maximum(ha, la + 1e-12)), method="bvls")
        t = np.clip(res.x, la, ha)
    out[idx] = t
    return out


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
