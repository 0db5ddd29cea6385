"""3-DOF dynamics of the round hull with three rim thrusters.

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

#: Air density, kg/m^3 (for wind drag on the freeboard).
RHO_AIR_KGM3 = 1.225


class Thruster(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One thruster: position in the body frame and thrust direction.

    Parameters
    ----------
    x_m, y_m : float
        Position, body frame (x forward, y starboard), metres.
    angle_deg : float
        Direction of positive thrust, degrees clockwise from the bow.
    max_thrust_n, min_thrust_n : float
        Thrust limits, newtons (reverse is negative and weaker).
    """

    x_m: float
    y_m: float
    angle_deg: float
    max_thrust_n: float = 20.0
    min_thrust_n: float = -10.0

    def __post_init__(self):
        if not (self.min_thrust_n <= 0.0 <= self.max_thrust_n):
            raise ValueError(
                f"thrust limits must bracket 0 N, got [{self.min_thrust_n}, {self.max_thrust_n}]"
            )


#: Rim radius of the thruster mounts, metres (hull diameter 0.8 m).
THRUSTER_RADIUS_M = 0.35


def default_thrusters(radius_m: float = THRUSTER_RADIUS_M) -> list[Thruster]:
    """The three tangential rim thrusters (120 deg symmetry).

    Thruster ``i`` pushes at ``30 + 120 i`` deg body and sits at
    ``-60 + 120 i`` deg on the rim (90 deg behind its thrust direction), so
    each gives a moment ``+radius * T``. Pair (0, 1) drives along the bow.

    Parameters
    ----------
    radius_m : float
        Mount radius, metres.
    """
    out = []
    for i in range(3):
        thrust_deg = 30.0 + 120.0 * i
        pos = math.radians(thrust_deg - 90.0)
        out.append(Thruster(x_m=radius_m * math.cos(pos), y_m=radius_m * math.sin(pos),
                            angle_deg=thrust_deg))
    return out


class HullParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Rigid-body, hydrodynamic and power parameters of the hull.

    Damping is ``lin * u + quad * u * |V|`` in surge (``|V|`` the speed
    through the water), the same in sway, and ``lin * r + quad * r * |r|`` in
    yaw. The defaults give about 1.65 m/s with the working pair at ``+/-10 N``
    (the reverse limit bounds the differential mode); surge and sway are equal
    because the hull is round, so every pair drives the same.

    Parameters
    ----------
    mass_kg, diameter_m, inertia_kgm2 : float
        Mass, hull diameter, yaw inertia (``0.5 m r^2`` of a disc = 1.2).
    added_mass_surge_kg, added_mass_sway_kg, added_mass_yaw_kgm2 : float
        Hydrodynamic added mass/inertia.
    damp_lin_surge_nspm, damp_quad_surge_ns2pm2 : float
        Surge damping, N/(m/s) and N/(m/s)^2.
    damp_lin_sway_nspm, damp_quad_sway_ns2pm2 : float
        Sway damping.
    damp_lin_yaw_nms, damp_quad_yaw_nms2 : float
        Yaw damping, N m/(rad/s) and N m/(rad/s)^2.
    windage_area_m2, wind_drag_coeff : float
        Frontal area above water and drag coefficient (same from every side).
    power_coeff_w_per_n15 : float
        Electrical power per thruster = ``coeff * |T|^1.5`` W.
    reverse_power_factor : float
        Reverse thrust costs this much more power (propellers are less efficient backwards).
    hotel_load_w : float
        Electronics, sensors and radio, W.
    thrusters : list of Thruster
    """

    mass_kg: float = 15.0
    diameter_m: float = 0.8
    inertia_kgm2: float = 1.2
    added_mass_surge_kg: float = 5.0
    added_mass_sway_kg: float = 5.0
    added_mass_yaw_kgm2: float = 0.1
    damp_lin_surge_nspm: float = 2.0
    damp_quad_surge_ns2pm2: float = 5.0
    damp_lin_sway_nspm: float = 2.0
    damp_quad_sway_ns2pm2: float = 5.0
    damp_lin_yaw_nms: float = 2.0
    damp_quad_yaw_nms2: float = 3.0
    windage_area_m2: float = 0.2
    wind_drag_coeff: float = 1.0
    power_coeff_w_per_n15: float = 1.1
    reverse_power_factor: float = 1.3
    hotel_load_w: float = 6.0
    thrusters: list[Thruster] = msgspec.field(default_factory=default_thrusters)

    def __post_init__(self):
        positive = ("mass_kg", "diameter_m", "inertia_kgm2")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"HullParams.{name} must be > 0, got {getattr(self, name)}")
        nonneg = ("added_mass_surge_kg", "added_mass_sway_kg", "added_mass_yaw_kgm2",
                  "damp_lin_surge_nspm", "damp_quad_surge_ns2pm2", "damp_lin_sway_nspm",
                  "damp_quad_sway_ns2pm2", "damp_lin_yaw_nms", "damp_quad_yaw_nms2",
                  "windage_area_m2", "wind_drag_coeff", "power_coeff_w_per_n15",
                  "hotel_load_w")
        for name in nonneg:
            if not getattr(self, name) >= 0:
                raise ValueError(f"HullParams.{name} must be >= 0, got {getattr(self, name)}")
        if not self.reverse_power_factor >= 1.0:
            raise ValueError("HullParams.reverse_power_factor must be >= 1")
        if not self.thrusters:
            raise ValueError("HullParams.thrusters must not be empty")


class BoatState(msgspec.Struct):
    """Pose and body velocities of one boat (see the module docstring for signs)."""

    north_m: float = 0.0
    east_m: float = 0.0
    heading_rad: float = 0.0
    u_mps: float = 0.0
    v_mps: float = 0.0
    r_radps: float = 0.0


def thrust_matrix(thrusters: Sequence[Thruster]) -> np.ndarray:
    """Map thrust per thruster (N) to the body wrench.

    Returns
    -------
    ndarray, shape (3, N)
        Rows: X surge force (N), Y sway force (N, + starboard), Nz yaw moment
        (N m, + clockwise seen from above).
    """
    b = np.empty((3, len(thrusters)))
    for j, th in enumerate(thrusters):
        a = math.radians(th.angle_deg)
        fx, fy = math.cos(a), math.sin(a)
        b[0, j] = fx
        b[1, j] = fy
        b[2, j] = th.x_m * fy - th.y_m * fx
    return b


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


def effective_thrust_n(thrust_n, hull: HullParams,
                       failed: Iterable[int] = frozenset()) -> np.ndarray:
    """Thrust actually produced: commanded thrust clipped to limits, 0 for failed thrusters.

    Non-finite commands count as 0 N (a driver must never make the boat bolt).
    Missing entries are 0 N; extra entries are ignored.
    """
    raw = np.asarray(thrust_n, dtype=float).ravel().tolist()
    # Plain floats: a few thrusters, every physics step (numpy's per-call overhead dominated).
    out = []
    for k, th in enumerate(hull.thrusters):
        x = raw[k] if k < len(raw) else 0.0
        if k in failed or not math.isfinite(x):
            x = 0.0
        out.append(min(max(x, th.min_thrust_n), th.max_thrust_n))
    return np.array(out)


def thrust_power_w(thrust_n, hull: HullParams) -> float:
    """Electrical power drawn for the given (effective) thrust, W, hotel load included.

    ``P = hotel + sum(k * |T|^1.5)``, reverse thrust times ``reverse_power_factor``.
    """
    k_fwd = hull.power_coeff_w_per_n15
    k_rev = k_fwd * hull.reverse_power_factor
    return float(hull.hotel_load_w + sum(
        (k_rev if x < 0 else k_fwd) * abs(x) ** 1.5
        for x in np.asarray(thrust_n, dtype=float).ravel().tolist()))


def thruster_power_w(thrust_n, hull: HullParams) -> np.ndarray:
    """Electrical power per thruster (no hotel load), W."""
    t = np.asarray(thrust_n, dtype=float).ravel()
    k = np.where(t < 0, hull.power_coeff_w_per_n15 * hull.reverse_power_factor,
                 hull.power_coeff_w_per_n15)
    return k * np.abs(t) ** 1.5


def _wrap_2pi(a: float) -> float:
    return float(a % (2.0 * math.pi))


def step_boat(state: BoatState, thrust_n, hull: HullParams, dt_s: float,
              current_ne_mps=(0.0, 0.0), wind_ne_mps=(0.0, 0.0),
              failed: set[int] | frozenset = frozenset()) -> BoatState:
    """Advance one boat by ``dt_s`` seconds (RK4), returning a new state.

    Parameters
    ----------
    state : BoatState
    thrust_n : array-like
        Commanded thrust per thruster, N (clipped to limits; failed ones give 0).
    hull : HullParams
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
    t_eff = effective_thrust_n(thrust_n, hull, failed)
    tau = [float(x) for x in thrust_matrix(hull.thrusters) @ t_eff]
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
