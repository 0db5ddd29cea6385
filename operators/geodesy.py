"""Geodesy: WGS-84 latitude/longitude <-> local east/north metres.

The mission area is small (a lake, a few km at most), so Oboat works in a
local tangent plane (ENU) around a fixed origin. The conversion is the exact
geodetic -> ECEF -> ENU rotation on the WGS-84 ellipsoid (altitude 0), and its
inverse uses Bowring's iteration, which converges to machine precision in a
few steps. No approximation depends on the area's size.

Pure numpy; shared by the simulator, the planner, the pilot and the habitat
model. One point at a time (every fix, in the simulator, the pilot and the
viewer) goes through the same formulas in plain floats: numpy's per-call
overhead made a scalar conversion cost more than the rest of a fix.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

#: WGS-84 semi-major axis, metres.
A_M = 6378137.0
#: WGS-84 flattening.
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)
B_M = A_M * (1.0 - F)
EP2 = (A_M**2 - B_M**2) / B_M**2


#: The functions the conversions use, on arrays and on plain floats.
_NUMPY = SimpleNamespace(sin=np.sin, cos=np.cos, atan2=np.arctan2, hypot=np.hypot, sqrt=np.sqrt)
_FLOAT = SimpleNamespace(sin=math.sin, cos=math.cos, atan2=math.atan2, hypot=math.hypot,
                         sqrt=math.sqrt)


def _geodetic_to_ecef(lat_rad, lon_rad, alt_m=0.0, f=_NUMPY):
    sin_lat = f.sin(lat_rad)
    n = A_M / f.sqrt(1.0 - E2 * sin_lat**2)
    x = (n + alt_m) * f.cos(lat_rad) * f.cos(lon_rad)
    y = (n + alt_m) * f.cos(lat_rad) * f.sin(lon_rad)
    z = (n * (1.0 - E2) + alt_m) * sin_lat
    return x, y, z


class LocalFrame:
    """A local east/north frame (metres) tangent to WGS-84 at an origin.

    Parameters
    ----------
    lat0_deg, lon0_deg : float
        Origin of the frame, degrees.
    """

    def __init__(self, lat0_deg: float, lon0_deg: float):
        if not (-90.0 < lat0_deg < 90.0) or not (-180.0 <= lon0_deg <= 180.0):
            raise ValueError(f"origin out of range: lat {lat0_deg}, lon {lon0_deg}")
        self.lat0_deg = float(lat0_deg)
        self.lon0_deg = float(lon0_deg)
        lat0 = np.radians(lat0_deg)
        lon0 = np.radians(lon0_deg)
        self._origin = np.array(_geodetic_to_ecef(lat0, lon0))
        sl, cl = np.sin(lat0), np.cos(lat0)
        so, co = np.sin(lon0), np.cos(lon0)
        # Rows: east, north, up unit vectors in ECEF.
        self._rot = np.array(
            [[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]]
        )
        self._rot_f = tuple(tuple(float(v) for v in row) for row in self._rot)
        self._origin_f = tuple(float(v) for v in self._origin)

    def to_local(self, lat_deg, lon_deg):
        """Convert latitude/longitude (degrees) to east/north (metres).

        Accepts scalars or arrays; returns ``(east_m, north_m)`` of the same
        shape.
        """
        if np.ndim(lat_deg) == 0 and np.ndim(lon_deg) == 0:
            return self._to_local_1(float(lat_deg), float(lon_deg))
        lat = np.radians(np.asarray(lat_deg, dtype=float))
        lon = np.radians(np.asarray(lon_deg, dtype=float))
        x, y, z = _geodetic_to_ecef(lat, lon)
        d = np.stack([x - self._origin[0], y - self._origin[1], z - self._origin[2]])
        enu = np.tensordot(self._rot, d, axes=1)
        return enu[0], enu[1]

    def to_geodetic(self, east_m, north_m):
        """Convert east/north (metres, on the ellipsoid surface) to lat/lon (degrees).

        The point is taken on the ellipsoid below the tangent-plane point,
        which inverts :meth:`to_local` exactly for points at altitude 0.
        """
        if np.ndim(east_m) == 0 and np.ndim(north_m) == 0:
            return self._to_geodetic_1(float(east_m), float(north_m))
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        # Iterate: guess the up component so that the ECEF point lies on the
        # ellipsoid (altitude 0); converges in a few rounds at lake scale.
        u = -(e**2 + n**2) / (2.0 * A_M)
        for _ in range(4):
            enu = np.stack([e, n, u])
            x, y, z = np.tensordot(self._rot.T, enu, axes=1) + self._origin.reshape(
                (3,) + (1,) * e.ndim
            )
            lat, lon, alt = _ecef_to_geodetic(x, y, z)
            u = u - alt
        return np.degrees(lat), np.degrees(lon)

    def _to_local_1(self, lat_deg: float, lon_deg: float):
        """:meth:`to_local` of one point, in floats."""
        x, y, z = _geodetic_to_ecef(math.radians(lat_deg), math.radians(lon_deg), f=_FLOAT)
        ox, oy, oz = self._origin_f
        dx, dy, dz = x - ox, y - oy, z - oz
        (r00, r01, r02), (r10, r11, r12), _ = self._rot_f
        return (np.float64(r00 * dx + r01 * dy + r02 * dz),
                np.float64(r10 * dx + r11 * dy + r12 * dz))

    def _to_geodetic_1(self, e: float, n: float):
        """:meth:`to_geodetic` of one point, in floats (the same iteration)."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._rot_f
        ox, oy, oz = self._origin_f
        u = -(e * e + n * n) / (2.0 * A_M)
        for _ in range(4):
            lat, lon, alt = _ecef_to_geodetic(r00 * e + r10 * n + r20 * u + ox,
                                              r01 * e + r11 * n + r21 * u + oy,
                                              r02 * e + r12 * n + r22 * u + oz, f=_FLOAT)
            u = u - alt
        return np.float64(math.degrees(lat)), np.float64(math.degrees(lon))


def _ecef_to_geodetic(x, y, z, f=_NUMPY):
    """ECEF -> geodetic (radians, metres) by Bowring's method with two refinements."""
    p = f.hypot(x, y)
    lon = f.atan2(y, x)
    theta = f.atan2(z * A_M, p * B_M)
    lat = f.atan2(z + EP2 * B_M * f.sin(theta) ** 3, p - E2 * A_M * f.cos(theta) ** 3)
    for _ in range(2):
        n = A_M / f.sqrt(1.0 - E2 * f.sin(lat) ** 2)
        alt = p / f.cos(lat) - n
        lat = f.atan2(z, p * (1.0 - E2 * n / (n + alt)))
    n = A_M / f.sqrt(1.0 - E2 * f.sin(lat) ** 2)
    alt = p / f.cos(lat) - n
    return lat, lon, alt
