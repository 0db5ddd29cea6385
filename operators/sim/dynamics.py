"""3-DOF dynamics of the round hull with three rim thrusters.

The hull, the thrusters and the power figures come from the boat
description (``operators.domain.boat``, docs/boat.md); this module is the
physics only.

Frames and signs
----------------
- World: north/east metres (``LocalFrame``); heading ``psi`` in radians,
  clockwise from north, kept in ``[0, 2 pi)``.
- Body: ``x`` forward (bow), ``y`` starboard, ``z`` down. ``u``/``v`` are
  surge/sway over ground in the body frame (m/s), ``r`` the yaw rate (rad/s,
  + clockwise seen from above). A yaw moment ``Nz`` > 0 turns to starboard.

Thrusters
---------
Three identical thrusters sit on the rim with 120 deg rotational symmetry and
push *tangentially* (each one alone gives a force plus a yaw moment
``+radius * T``). With every thruster's moment arm equal, a pair's moment is
``radius * (Ti + Tj)``; the only zero-moment combination is ``Ti = -Tj``,
which pushes along ``di - dj`` (``sqrt(3) * T``). So a working pair drives

- *surge* along its pair direction with opposite thrusts (differential mode),
- *yaw* (with an equal sideways force) with equal thrusts (common mode).

Thrusters 0 and 1 point at 30 and 150 deg body (clockwise from the bow), so
their pair direction is body +x. Pair (1, 2) faces 120 deg, pair (2, 0) 240
deg: after a failure the boat turns so that the new pair faces the old
course. See :func:`pair_direction_deg`.

Model
-----
Fossen's manoeuvring model in water-relative velocity ``nu_r = nu - nu_c``
for an irrotational, locally uniform current::

    M nu_r' + C(nu_r) nu_r + D(nu_r) nu_r = tau_thrust + tau_wind
    eta' = R(psi) nu_r + V_current

with ``M = diag(m + Xu', m + Yv', Iz + Nr')``, the added-mass Coriolis/
centripetal terms of a diagonal ``M`` and linear plus quadratic damping
(quadratic in the speed through the water for surge/sway, isotropic for the
round hull). Integrated with classical RK4 (stable well beyond ``dt = 0.05 s``).
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import msgspec
import numpy as np

from operators.domain.boat import Boat, Thruster, thrust_matrix

#: Air density, kg/m^3 (for wind drag on the freeboard).
RHO_AIR_KGM3 = 1.225


class BoatState(msgspec.Struct):
    """Pose and body velocities of one boat (see the module docstring for signs)."""

    north_m: float = 0.0
    east_m: float = 0.0
    heading_rad: float = 0.0
    u_mps: float = 0.0
    v_mps: float = 0.0
    r_radps: float = 0.0


def pair_direction_deg(thrusters: Sequence[Thruster], pair: tuple[int, int]) -> float:
    """Body direction (deg clockwise from the bow) a pair pushes with zero yaw moment.

    The zero-moment thrust combination of the pair is normalised so that the
    first thruster of the pair runs forward.

    Raises
    ------
    ValueError
        When the pair cannot make a force without a moment and a moment.
    """
    i, j = pair
    b = thrust_matrix(thrusters)
    mi, mj = b[2, i], b[2, j]
    if abs(mi) < 1e-9 and abs(mj) < 1e-9:
        raise ValueError(f"thrusters {pair} make no yaw moment")
    # Thrusts (mj, -mi) cancel the moment; scale so thruster i pushes forward.
    ti, tj = (mj, -mi) if mj >= 0 else (-mj, mi)
    fx = b[0, i] * ti + b[0, j] * tj
    fy = b[1, i] * ti + b[1, j] * tj
    if math.hypot(fx, fy) < 1e-9:
        raise ValueError(f"thrusters {pair} cannot push without turning")
    return math.degrees(math.atan2(fy, fx)) % 360.0


def effective_thrust_n(thrust_n, boat: Boat,
                       failed: Iterable[int] = frozenset()) -> np.ndarray:
    """Thrust actually produced: commanded thrust clipped to limits, 0 for failed thrusters.

    Non-finite commands count as 0 N (a driver must never make the boat bolt).
    Missing entries are 0 N; extra entries are ignored.
    """
    raw = np.asarray(thrust_n, dtype=float).ravel().tolist()
    # Plain floats: a few thrusters, every physics step (numpy's per-call overhead dominated).
    out = []
    for k, th in enumerate(boat.thrusters):
        x = raw[k] if k < len(raw) else 0.0
        if k in failed or not math.isfinite(x):
            x = 0.0
        out.append(min(max(x, th.min_thrust_n), th.max_thrust_n))
    return np.array(out)


def thrust_power_w(thrust_n, boat: Boat) -> float:
    """Electrical power drawn for the given (effective) thrust, W, hotel load included.

    ``P = hotel + sum(k * |T|^1.5)``, reverse thrust times ``power.reverse_factor``.
    """
    k_fwd = boat.power.coeff_w_per_n15
    k_rev = k_fwd * boat.power.reverse_factor
    return float(boat.power.hotel_load_w + sum(
        (k_rev if x < 0 else k_fwd) * abs(x) ** 1.5
        for x in np.asarray(thrust_n, dtype=float).ravel().tolist()))


def thruster_power_w(thrust_n, boat: Boat) -> np.ndarray:
    """Electrical power per thruster (no hotel load), W."""
    t = np.asarray(thrust_n, dtype=float).ravel()
    k = np.where(t < 0, boat.power.coeff_w_per_n15 * boat.power.reverse_factor,
                 boat.power.coeff_w_per_n15)
    return k * np.abs(t) ** 1.5


def _wrap_2pi(a: float) -> float:
    return float(a % (2.0 * math.pi))


def step_boat(state: BoatState, thrust_n, boat: Boat, dt_s: float,
              current_ne_mps=(0.0, 0.0), wind_ne_mps=(0.0, 0.0),
              failed: set[int] | frozenset = frozenset()) -> BoatState:
    """Advance one boat by ``dt_s`` seconds (RK4), returning a new state.

    Parameters
    ----------
    state : BoatState
    thrust_n : array-like
        Commanded thrust per thruster, N (clipped to limits; failed ones give 0).
    boat : Boat
        The hull, thrusters and limits (``operators.domain.boat``).
    dt_s : float
        Time step, s (> 0; accurate and stable up to at least 0.05 s).
    current_ne_mps : (float, float)
        Water current over ground, north/east m/s.
    wind_ne_mps : (float, float)
        Wind over ground (the direction the air moves *to*), north/east m/s.
    failed : set of int
        Indices of failed thrusters.
    """
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise ValueError(f"dt_s must be a finite time > 0 s, got {dt_s}")
    t_eff = effective_thrust_n(thrust_n, boat, failed)
    tau = [float(x) for x in thrust_matrix(boat.thrusters) @ t_eff]
    hull = boat.hull
    cn, ce = float(current_ne_mps[0]), float(current_ne_mps[1])
    wn, we = float(wind_ne_mps[0]), float(wind_ne_mps[1])

    m11 = hull.mass_kg + hull.added_mass_surge_kg
    m22 = hull.mass_kg + hull.added_mass_sway_kg
    m33 = hull.inertia_kgm2 + hull.added_mass_yaw_kgm2
    wind_k = 0.5 * RHO_AIR_KGM3 * hull.windage_area_m2 * hull.wind_drag_coeff

    def deriv(y):
        n, e, psi, ur, vr, r = y
        c, s = math.cos(psi), math.sin(psi)
        # Ground velocity of the hull (north/east), for wind drag.
        vn = c * ur - s * vr + cn
        ve = s * ur + c * vr + ce
        an, ae = wn - vn, we - ve
        wmag = math.hypot(an, ae)
        fwn, fwe = wind_k * wmag * an, wind_k * wmag * ae
        fwx = c * fwn + s * fwe
        fwy = -s * fwn + c * fwe
        # Quadratic drag on the speed through the water, not per axis: a round
        # hull drags the same in every direction.
        sp = math.hypot(ur, vr)
        x = (tau[0] + fwx + m22 * vr * r
             - (hull.damp_lin_surge_nspm + hull.damp_quad_surge_ns2pm2 * sp) * ur)
        yy = (tau[1] + fwy - m11 * ur * r
              - (hull.damp_lin_sway_nspm + hull.damp_quad_sway_ns2pm2 * sp) * vr)
        nz = (tau[2] - (m22 - m11) * ur * vr
              - (hull.damp_lin_yaw_nms + hull.damp_quad_yaw_nms2 * abs(r)) * r)
        return (vn, ve, r, x / m11, yy / m22, nz / m33)

    def axpy(a, k, y):
        return tuple(yi + a * ki for yi, ki in zip(y, k))

    psi0 = state.heading_rad
    c0, s0 = math.cos(psi0), math.sin(psi0)
    # Body-frame current at the start; relative velocity is the dynamic state.
    ucur, vcur = c0 * cn + s0 * ce, -s0 * cn + c0 * ce
    y0 = (state.north_m, state.east_m, psi0,
          state.u_mps - ucur, state.v_mps - vcur, state.r_radps)
    # Plain floats: this runs 20 times per sim second per boat; numpy's
    # per-call overhead would dominate a 6-element state.
    k1 = deriv(y0)
    k2 = deriv(axpy(0.5 * dt_s, k1, y0))
    k3 = deriv(axpy(0.5 * dt_s, k2, y0))
    k4 = deriv(axpy(dt_s, k3, y0))
    y = tuple(yi + dt_s / 6.0 * (a + 2.0 * b + 2.0 * c + d)
              for yi, a, b, c, d in zip(y0, k1, k2, k3, k4))
    psi = y[2]
    c, s = math.cos(psi), math.sin(psi)
    ucur, vcur = c * cn + s * ce, -s * cn + c * ce
    return BoatState(north_m=float(y[0]), east_m=float(y[1]), heading_rad=_wrap_2pi(psi),
                     u_mps=float(y[3] + ucur), v_mps=float(y[4] + vcur), r_radps=float(y[5]))


def ground_velocity_ne(state: BoatState) -> tuple[float, float]:
    """Velocity over ground, north/east m/s."""
    c, s = math.cos(state.heading_rad), math.sin(state.heading_rad)
    return (c * state.u_mps - s * state.v_mps, s * state.u_mps + c * state.v_mps)
